//! The fuzzing property of the RTDE codec, shared by the cargo-fuzz target
//! (`fuzz/fuzz_targets/rtde_decode.rs`, nightly) and a bounded stable-toolchain run in the
//! tests (`tests/rtde_fuzz.rs`), so CI checks the same entry point without nightly.

use super::protocol::{Direction, FieldType, Recipe, decode, encode};

/// Arbitrary bytes into the decoder (both directions, as a stream) and into
/// [`Recipe::unpack`]. Nothing may panic; whatever decodes must re-encode and decode to the
/// same bytes again, and whatever unpacks must pack back to the same payload. `Err` describes
/// the first violation.
pub fn check(data: &[u8]) -> Result<(), String> {
    for direction in [Direction::ToServer, Direction::ToClient] {
        let mut rest = data;
        while let Ok(Some((package, used))) = decode(rest, direction) {
            if !(3..=rest.len()).contains(&used) {
                return Err(format!("decode used {used} of {} bytes", rest.len()));
            }
            if let Ok(bytes) = encode(&package) {
                let again = decode(&bytes, direction);
                let Ok(Some((package2, used2))) = again else {
                    return Err(format!("re-encoded {package:?} does not decode: {again:?}"));
                };
                if used2 != bytes.len() {
                    return Err(format!(
                        "{package:?}: re-decoded {used2} of {} bytes",
                        bytes.len()
                    ));
                }
                if encode(&package2).ok().as_deref() != Some(bytes.as_slice()) {
                    return Err(format!("{package:?} does not round-trip"));
                }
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
        if let Ok(recipe) = Recipe::new(1, names, types)
            && let Ok(values) = recipe.unpack(payload)
            && recipe.pack(&values).ok().as_deref() != Some(payload)
        {
            return Err(format!(
                "{recipe:?}: {values:?} does not pack back to its payload"
            ));
        }
    }
    Ok(())
}
