//! Arbitrary bytes into the RTDE decoder (both directions, as a stream) and into
//! `Recipe::unpack`. Nothing may panic; whatever decodes must re-encode and decode to the
//! same bytes again, and whatever unpacks must pack back to the same payload.

#![no_main]

use ur::rtde::protocol::{Direction, FieldType, Recipe, decode, encode};
use libfuzzer_sys::fuzz_target;

fuzz_target!(|data: &[u8]| {
    for direction in [Direction::ToServer, Direction::ToClient] {
        let mut rest = data;
        while let Ok(Some((package, used))) = decode(rest, direction) {
            assert!(used >= 3 && used <= rest.len());
            if let Ok(bytes) = encode(&package) {
                let again = decode(&bytes, direction);
                let Ok(Some((package2, used2))) = again else {
                    panic!("re-encoded {package:?} does not decode: {again:?}");
                };
                assert_eq!(used2, bytes.len());
                assert_eq!(encode(&package2).ok(), Some(bytes));
            }
            rest = &rest[used..];
        }
    }

    // The first byte picks a recipe of up to 7 fields; the rest is its payload.
    if let Some((&head, payload)) = data.split_first() {
        let n = usize::from(head % 8);
        let types: Vec<FieldType> = (0..n)
            .map(|i| FieldType::ALL[(usize::from(head) / 8 + 3 * i) % FieldType::ALL.len()])
            .collect();
        let names = (0..n).map(|i| format!("f{i}")).collect();
        if let Ok(recipe) = Recipe::new(1, names, types) {
            if let Ok(values) = recipe.unpack(payload) {
                assert_eq!(recipe.pack(&values).ok().as_deref(), Some(payload));
            }
        }
    }
});
