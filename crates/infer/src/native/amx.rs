//! Intel AMX bf16 matrix multiply: one of the two `unsafe` modules of the workspace (with
//! [`super::simd`]).
//!
//! `C[M×N] (f32) = A[M×K] (bf16) · B[K×N] (bf16)` on the tile unit of Sapphire Rapids and
//! later x86-64 CPUs (`TDPBF16PS`: 16×16 f32 += 16×32 bf16 · 32×16 bf16 per instruction).
//! Blocks of 32×32 outputs use all eight tile registers: C in `tmm0..3`, two A row-tiles in
//! `tmm4..5`, two B column-tiles in `tmm6..7`.
//!
//! Layouts (all padded with zeros by the caller):
//! - `a`: `mp × kp` bf16, row-major, `mp % 32 == 0`, `kp % 32 == 0`.
//! - `b`: the packed layout of [`pack_b`]: for each 16-column tile `t` and each 32-deep
//!   K chunk `q`, a 16×32 bf16 block (1 KiB) whose row `r`, pair `n` holds
//!   `B[32q + 2r + j][16t + n]` at position `2n + j` (the "VNNI" pairing TDPBF16PS reads).
//! - `c`: `mp × np` f32, row-major, `np % 32 == 0`.
//!
//! Safety rests on three facts checked before any tile instruction runs: the CPU reports
//! AMX-TILE and AMX-BF16 (CPUID leaf 7), the kernel granted this process the tile data state
//! (`arch_prctl(ARCH_REQ_XCOMP_PERM)`), and every pointer a tile load or store touches lies
//! inside the slices, whose lengths are asserted against the geometry first.
#![allow(unsafe_code)]

/// Rounds an f32 to the nearest bf16 (ties to even), as its raw 16 bits.
#[inline]
pub(crate) fn bf16(x: f32) -> u16 {
    let bits = x.to_bits();
    if x.is_nan() {
        return ((bits >> 16) | 0x40) as u16;
    }
    ((bits + 0x7fff + ((bits >> 16) & 1)) >> 16) as u16
}

/// Packs `w` (`k × n` f32, row-major) into the tile layout described in the module docs,
/// padded to `kp × np`.
pub(crate) fn pack_b(w: &[f32], k: usize, n: usize, kp: usize, np: usize) -> Vec<u16> {
    let (tiles, chunks) = (np / 16, kp / 32);
    let mut packed = vec![0u16; kp * np];
    for t in 0..tiles {
        for q in 0..chunks {
            let block = (t * chunks + q) * 512;
            for r in 0..16 {
                for col in 0..16 {
                    for j in 0..2 {
                        let (row, column) = (32 * q + 2 * r + j, 16 * t + col);
                        if row < k && column < n {
                            packed[block + r * 32 + col * 2 + j] = bf16(w[row * n + column]);
                        }
                    }
                }
            }
        }
    }
    packed
}

/// Set (to anything) to run as if the CPU had no AMX: the fallback paths are then measured and
/// tested on an AMX machine too.
pub const NO_AMX_ENV: &str = "PIH_NO_AMX";

/// Whether this CPU and OS can run the AMX kernel (and [`NO_AMX_ENV`] is unset). Asks the
/// kernel for the tile state once.
#[cfg(all(target_arch = "x86_64", target_os = "linux"))]
pub(crate) fn available() -> bool {
    use std::sync::OnceLock;
    static AVAILABLE: OnceLock<bool> = OnceLock::new();
    *AVAILABLE.get_or_init(|| {
        if std::env::var_os(NO_AMX_ENV).is_some() {
            return false;
        }
        // CPUID.(EAX=7, ECX=0): EDX bit 22 = AMX-BF16, bit 24 = AMX-TILE.
        #[allow(unused_unsafe)]
        // SAFETY: CPUID is available on every x86-64 CPU.
        let leaf = unsafe { std::arch::x86_64::__cpuid_count(7, 0) };
        let has_amx = leaf.edx & (1 << 22) != 0 && leaf.edx & (1 << 24) != 0;
        has_amx && request_tile_permission()
    })
}

/// Not x86-64 Linux: never available.
#[cfg(not(all(target_arch = "x86_64", target_os = "linux")))]
pub(crate) fn available() -> bool {
    false
}

#[cfg(all(target_arch = "x86_64", target_os = "linux"))]
fn request_tile_permission() -> bool {
    const SYS_ARCH_PRCTL: i64 = 158;
    const ARCH_REQ_XCOMP_PERM: i64 = 0x1023;
    const XFEATURE_XTILEDATA: i64 = 18;
    let ret: i64;
    // SAFETY: arch_prctl(ARCH_REQ_XCOMP_PERM, XTILEDATA) only changes which extended states
    // this process may use; it reads and writes no memory. rcx and r11 are clobbered by
    // `syscall`.
    unsafe {
        std::arch::asm!(
            "syscall",
            inlateout("rax") SYS_ARCH_PRCTL => ret,
            in("rdi") ARCH_REQ_XCOMP_PERM,
            in("rsi") XFEATURE_XTILEDATA,
            lateout("rcx") _,
            lateout("r11") _,
            options(nostack),
        );
    }
    ret == 0
}

/// Tile configuration: palette 1, eight tiles of 16 rows × 64 bytes.
#[repr(C, align(64))]
struct TileConfig([u8; 64]);

impl TileConfig {
    fn full() -> Self {
        let mut cfg = [0u8; 64];
        cfg[0] = 1;
        for t in 0..8 {
            cfg[16 + 2 * t] = 64; // bytes per row (colsb, little-endian u16)
            cfg[48 + t] = 16; // rows
        }
        Self(cfg)
    }
}

/// `c[rows] = a[rows] · b` for the 32-row blocks `rows` of the full problem, on this thread.
///
/// `a` and `c` are the row blocks' slices (`a.len() == blocks·32·kp`,
/// `c.len() == blocks·32·np`). Returns `false` without touching `c` when AMX is unavailable.
#[cfg(all(target_arch = "x86_64", target_os = "linux"))]
pub(crate) fn gemm_rows(a: &[u16], b: &[u16], c: &mut [f32], kp: usize, np: usize) -> bool {
    if !available() || kp == 0 || np == 0 || !kp.is_multiple_of(32) || !np.is_multiple_of(32) {
        return false;
    }
    let blocks = a.len() / (32 * kp);
    if a.len() != blocks * 32 * kp || c.len() != blocks * 32 * np || b.len() != kp * np {
        return false;
    }
    let (chunks, a_stride, c_stride) = (kp / 32, kp * 2, np * 4);
    let cfg = TileConfig::full();
    // SAFETY: AMX is available and this process holds the tile permission (checked above).
    // Every tile load reads 16 rows of 64 bytes: A rows `32·mb + {0..16, 16..32}` from
    // column `32q` (inside `a`: mb < blocks, q < chunks, stride kp·2 bytes), B blocks of
    // 1 KiB at `(t·chunks + q)·512` with t < np/16 (inside `b`, len kp·np). Every store
    // writes 16 rows of 64 bytes at rows `32·mb + {0, 16}`, columns `32·nb + {0, 16}`
    // (inside `c`: nb < np/32, stride np·4 bytes). Tile registers are used by no other code.
    unsafe {
        std::arch::asm!("ldtilecfg [{}]", in(reg) cfg.0.as_ptr(), options(nostack, readonly));
        for mb in 0..blocks {
            let a0 = a.as_ptr().add(mb * 32 * kp);
            let a1 = a0.add(16 * kp);
            for nb in 0..np / 32 {
                std::arch::asm!(
                    "tilezero tmm0",
                    "tilezero tmm1",
                    "tilezero tmm2",
                    "tilezero tmm3",
                    options(nostack, nomem)
                );
                let b0 = b.as_ptr().add(2 * nb * chunks * 512);
                let b1 = b0.add(chunks * 512);
                for q in 0..chunks {
                    std::arch::asm!(
                        "tileloadd tmm4, [{a0} + {sa}*1]",
                        "tileloadd tmm5, [{a1} + {sa}*1]",
                        "tileloadd tmm6, [{b0} + {sb}*1]",
                        "tileloadd tmm7, [{b1} + {sb}*1]",
                        "tdpbf16ps tmm0, tmm4, tmm6",
                        "tdpbf16ps tmm1, tmm4, tmm7",
                        "tdpbf16ps tmm2, tmm5, tmm6",
                        "tdpbf16ps tmm3, tmm5, tmm7",
                        a0 = in(reg) a0.add(32 * q),
                        a1 = in(reg) a1.add(32 * q),
                        b0 = in(reg) b0.add(q * 512),
                        b1 = in(reg) b1.add(q * 512),
                        sa = in(reg) a_stride,
                        sb = in(reg) 64usize,
                        options(nostack, readonly)
                    );
                }
                let c0 = c.as_mut_ptr().add(mb * 32 * np + nb * 32);
                let c1 = c0.add(16 * np);
                std::arch::asm!(
                    "tilestored [{c0} + {sc}*1], tmm0",
                    "tilestored [{c0a} + {sc}*1], tmm1",
                    "tilestored [{c1} + {sc}*1], tmm2",
                    "tilestored [{c1a} + {sc}*1], tmm3",
                    c0 = in(reg) c0,
                    c0a = in(reg) c0.add(16),
                    c1 = in(reg) c1,
                    c1a = in(reg) c1.add(16),
                    sc = in(reg) c_stride,
                    options(nostack)
                );
            }
        }
        std::arch::asm!("tilerelease", options(nostack, nomem));
    }
    true
}

/// Not x86-64 Linux: the AMX kernel never runs.
#[cfg(not(all(target_arch = "x86_64", target_os = "linux")))]
pub(crate) fn gemm_rows(_a: &[u16], _b: &[u16], _c: &mut [f32], _kp: usize, _np: usize) -> bool {
    false
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn bf16_rounds_to_nearest_even() {
        assert_eq!(bf16(1.0), 0x3f80);
        // 1 + 2^-8 is halfway between 1 and 1 + 2^-7: ties to even (1.0).
        assert_eq!(bf16(1.0 + 1.0 / 256.0), 0x3f80);
        // 1 + 3·2^-8 is halfway between 1 + 2^-7 and 1 + 2^-6: ties to even (1 + 2^-6).
        assert_eq!(bf16(1.0 + 3.0 / 256.0), 0x3f82);
        assert_eq!(bf16(-2.0), 0xc000);
        assert_eq!(bf16(0.0), 0);
    }

    #[test]
    fn amx_matches_a_scalar_product_on_bf16_inputs() {
        let (m, k, n) = (64, 70, 48);
        let (kp, np) = (96, 64);
        let value = |i: usize, j: usize, s: usize| ((i * 31 + j * 17 + s) % 23) as f32 / 8.0 - 1.0;
        let w: Vec<f32> = (0..k * n).map(|i| value(i / n, i % n, 3)).collect();
        let mut a = vec![0u16; m * kp];
        for i in 0..m {
            for j in 0..k {
                a[i * kp + j] = bf16(value(i, j, 0));
            }
        }
        let b = pack_b(&w, k, n, kp, np);
        let mut c = vec![f32::NAN; m * np];
        if !available() {
            // No AMX on this CPU: what is checked here is the refusal — the kernel reports
            // it did not run and leaves `c` untouched, so callers fall back to f32.
            eprintln!("no AMX on this CPU: checked that the kernel refuses to run");
            assert!(!gemm_rows(&a, &b, &mut c, kp, np));
            assert!(c.iter().all(|v| v.is_nan()));
            return;
        }
        assert!(gemm_rows(&a, &b, &mut c, kp, np));
        for i in 0..m {
            for j in 0..n {
                // Inputs are multiples of 1/8 in [-1, 2): exact in bf16 and in f32 sums.
                let want: f32 = (0..k).map(|t| value(i, t, 0) * w[t * n + j]).sum();
                assert_eq!(c[i * np + j], want, "c[{i}][{j}]");
            }
            for j in n..np {
                assert_eq!(c[i * np + j], 0.0, "padding column {j}");
            }
        }
    }
}
