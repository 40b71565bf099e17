//! The fuzz target's property (`ur::rtde::fuzz::check`) on the stable toolchain, bounded: every
//! corpus file, then seeded mutations of them (bit flips, truncations, splices, random bytes)
//! for a fixed count, so CI runs the same entry point as `cargo +nightly fuzz`.

#![allow(clippy::unwrap_used, clippy::expect_used)]

use std::path::Path;

/// xorshift64*: a fixed, dependency-free stream of test inputs.
struct Rng(u64);

impl Rng {
    fn next(&mut self) -> u64 {
        self.0 ^= self.0 >> 12;
        self.0 ^= self.0 << 25;
        self.0 ^= self.0 >> 27;
        self.0.wrapping_mul(0x2545_F491_4F6C_DD1D)
    }

    fn below(&mut self, n: usize) -> usize {
        (self.next() % n.max(1) as u64) as usize
    }
}

fn mutate(rng: &mut Rng, seeds: &[Vec<u8>]) -> Vec<u8> {
    let mut data = seeds[rng.below(seeds.len())].clone();
    for _ in 0..=rng.below(4) {
        match rng.below(5) {
            0 if !data.is_empty() => {
                let i = rng.below(data.len());
                data[i] ^= 1 << rng.below(8);
            }
            1 if !data.is_empty() => {
                let i = rng.below(data.len());
                data[i] = rng.next() as u8;
            }
            2 => data.truncate(rng.below(data.len() + 1)),
            3 => {
                let other = &seeds[rng.below(seeds.len())];
                let from = rng.below(other.len() + 1);
                data.extend_from_slice(&other[from..]);
            }
            _ => data.extend((0..rng.below(16)).map(|_| rng.next() as u8)),
        }
    }
    data
}

#[test]
fn the_fuzz_property_holds_on_the_corpus_and_200k_mutations_of_it() {
    let dir = Path::new(env!("CARGO_MANIFEST_DIR")).join("fuzz/corpus/rtde_decode");
    let mut seeds: Vec<Vec<u8>> = std::fs::read_dir(&dir)
        .unwrap()
        .map(|e| std::fs::read(e.unwrap().path()).unwrap())
        .collect();
    assert!(seeds.len() >= 20, "corpus has only {} files", seeds.len());
    for s in &seeds {
        ur::rtde::fuzz::check(s).unwrap();
    }
    seeds.push(Vec::new());
    let mut rng = Rng(0x5EED_1234_ABCD_0001);
    for i in 0..200_000 {
        let data = mutate(&mut rng, &seeds);
        if let Err(violation) = ur::rtde::fuzz::check(&data) {
            panic!("input {i} ({data:02x?}): {violation}");
        }
    }
}
