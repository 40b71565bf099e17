//! Arbitrary bytes into the RTDE codec: the property is `ur::rtde::fuzz::check` (nothing
//! panics; whatever decodes re-encodes to the same bytes; whatever unpacks packs back).

#![no_main]

use libfuzzer_sys::fuzz_target;

fuzz_target!(|data: &[u8]| {
    if let Err(violation) = ur::rtde::fuzz::check(data) {
        panic!("{violation}");
    }
});
