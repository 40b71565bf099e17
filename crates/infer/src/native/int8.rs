//! int8 convolution on AVX2: unsigned 7-bit activations × signed 8-bit weights, 32-bit
//! integer sums, the epilogue in f32 — for the CPUs without AMX, where fp32 cannot reach 30
//! frames/s.
//!
//! Quantisation: each output channel `o` of the folded weights has its own scale
//! `sw[o] = max |W[·, o]| / 127` (weights in `−127..=127`), each convolution's input one
//! scale `sa = max / 127` measured on calibration frames ([`super::Calibration`]); inputs
//! are post-ReLU, so non-negative, and are rounded into `0..=127` ([`quantize_into`]).
//! `y = acc · (sa · sw[o]) + bias[o] (+ residual) (ReLU)`, computed in f32 as the tile
//! stores. The stem's input, the signed normalised image, is coded about a zero point
//! ([`SIGNED_ZERO`]: `round(x / sa) + 64`, `sa = max |x| / 63`), its channels padded to a
//! multiple of 4 at that point, and the zero point's share of each sum (`64 · Σ q[·, o]`,
//! exact in the integers) taken off its bias; one fused multiply-add keeps that subtraction
//! from losing the small result. Any layer whose shape the kernel does not take stays in
//! f32.
//!
//! The kernel: `vpmaddubsw` multiplies 32 pairs of u8 × i8 and adds neighbours into 16 i16
//! lanes, `vpmaddwd` against ones adds those pairs into 8 i32 lanes — 4 consecutive `k`
//! values of 8 output channels per register. Activations at most 127 keep the i16 step from
//! saturating (2 · 127 · 127 = 32,258 < 32,767), so the sums are exact integers and the
//! SIMD result equals the scalar reference bit for bit (tested). Weights are packed once in
//! panels of `nr` (16 or 8) channels, each panel row 4 `k` values of each channel
//! (`nr · 4` bytes); the patches are read in place from the padded NHWC u8 input, as the f32
//! kernels do ([`super::simd`]), `k` walked per window row in blocks that keep a panel
//! block in L1; partial sums between blocks stay in the output buffer as i32.
//!
//! Safety rests on the same two checks as the f32 kernels: the CPU reports AVX2 and FMA
//! (re-checked by [`conv`]), and the slices hold what the shapes address (asserted first).
#![allow(unsafe_code)]

/// The largest activation code: 7 bits, so `vpmaddubsw`'s pair sums cannot saturate.
pub(crate) const ACT_MAX: f32 = 127.0;

/// Whether this CPU runs the kernel: AVX2 and FMA, the f32 AVX2 kernel's features.
pub(crate) fn available() -> bool {
    super::simd::Isa::Avx2.available()
}

/// Whether a convolution of `cin` input and `cout` output channels has the kernel's shape:
/// whole groups of 4 input channels (so a window row is whole groups of `k`) and of 8
/// output channels (one register).
pub(crate) fn takes(cin: usize, cout: usize) -> bool {
    cin > 0 && cout > 0 && cin.is_multiple_of(4) && cout.is_multiple_of(8)
}

/// Folded weights `k × n` (row-major, f32) quantised per output channel and packed.
#[derive(Debug, Clone)]
pub(crate) struct PackedI8 {
    pub k: usize,
    pub n: usize,
    nr: usize,
    data: Vec<i8>,
    /// Per output channel: `max |W[·, o]| / 127` (1 for an all-zero channel).
    pub scale: Vec<f32>,
    /// Per output channel: the sum of its quantised weights (what a zero point adds to
    /// every integer sum).
    pub sums: Vec<i32>,
}

impl PackedI8 {
    /// `None` when `k` is not a multiple of 4 or `n` of 8, or `b` is shorter than `k × n`.
    pub(crate) fn new(b: &[f32], k: usize, n: usize) -> Option<PackedI8> {
        if !k.is_multiple_of(4) || !n.is_multiple_of(8) || k == 0 || b.len() < k * n {
            return None;
        }
        let nr = if n.is_multiple_of(16) { 16 } else { 8 };
        let scale: Vec<f32> = (0..n)
            .map(|o| {
                let max = (0..k)
                    .map(|row| b[row * n + o].abs())
                    .fold(0.0f32, f32::max);
                if max > 0.0 { max / 127.0 } else { 1.0 }
            })
            .collect();
        let mut data = vec![0i8; k * n];
        let mut sums = vec![0i32; n];
        for panel in 0..n / nr {
            for row in 0..k {
                for col in 0..nr {
                    let o = panel * nr + col;
                    let q = (b[row * n + o] / scale[o]).round().clamp(-127.0, 127.0) as i8;
                    data[((panel * (k / 4) + row / 4) * nr + col) * 4 + row % 4] = q;
                    sums[o] += i32::from(q);
                }
            }
        }
        Some(PackedI8 {
            k,
            n,
            nr,
            data,
            scale,
            sums,
        })
    }

    /// The quantised weight of row `row`, column `o`.
    #[cfg(test)]
    pub(crate) fn at(&self, row: usize, o: usize) -> i8 {
        let (panel, col) = (o / self.nr, o % self.nr);
        self.data[((panel * (self.k / 4) + row / 4) * self.nr + col) * 4 + row % 4]
    }
}

/// The zero point of a signed input (the stem's normalised image): real 0 is code 64, so
/// `−64..=63` steps of the scale fit the 7 bits.
pub(crate) const SIGNED_ZERO: u8 = 64;

/// `out[i] = round(x[i] / sa) + zero` clamped to `0..=127`, for `inv = 1 / sa` (`zero` 0
/// for the post-ReLU inputs, [`SIGNED_ZERO`] for a signed one); on AVX2 32 values at a
/// time, with the same result as [`quantize_scalar`] for every input (tested).
pub(crate) fn quantize_into(x: &[f32], inv: f32, zero: u8, out: &mut [u8]) {
    let n = x.len().min(out.len());
    #[allow(unused_mut)]
    let mut done = 0;
    #[cfg(target_arch = "x86_64")]
    if available() {
        done = n - n % 32;
        // SAFETY: AVX2 checked just above; both slices hold `done` values.
        unsafe { avx2::quantize(&x[..done], inv, zero, &mut out[..done]) };
    }
    quantize_scalar(&x[done..n], inv, zero, &mut out[done..n]);
}

/// [`quantize_into`] one value at a time.
fn quantize_scalar(x: &[f32], inv: f32, zero: u8, out: &mut [u8]) {
    let offset = f32::from(zero) + 0.5;
    for (q, &v) in out.iter_mut().zip(x) {
        // Values below the range clamp to 0, NaN stays NaN and `as` makes it 0.
        *q = (v * inv + offset).clamp(0.0, ACT_MAX) as u8;
    }
}

/// An NHWC u8 image, already padded as the convolution needs.
#[derive(Debug, Clone, Copy)]
pub(crate) struct Image<'a> {
    pub data: &'a [u8],
    pub w: usize,
    pub c: usize,
}

/// What every tile does as it stores: `c = relu?(acc · mult + bias + residual?)`.
#[derive(Debug, Clone, Copy)]
pub(crate) struct Epilogue<'a> {
    /// Per output channel, `sa · sw[o]`.
    pub mult: &'a [f32],
    pub bias: &'a [f32],
    /// Laid out as `c`.
    pub residual: Option<&'a [f32]>,
    pub relu: bool,
}

/// `c = epilogue(conv(x, b))` for output rows `oy0..oy1` (`win.wo` pixels each, `b.n`
/// channels, row-major). Returns `false`, writing nothing, when the CPU lacks AVX2 or a
/// slice is shorter than the shapes say.
pub(crate) fn conv(
    x: Image<'_>,
    win: super::simd::Window,
    (oy0, oy1): (usize, usize),
    b: &PackedI8,
    epi: Epilogue<'_>,
    c: &mut [f32],
) -> bool {
    let rows = oy1.saturating_sub(oy0) * win.wo;
    let n = b.n;
    let fits = win.kernel >= 1
        && win.stride >= 1
        && takes(x.c, n)
        && win.kernel * win.kernel * x.c == b.k
        && (rows == 0
            || ((win.wo - 1) * win.stride + win.kernel <= x.w
                && x.data.len()
                    >= (((oy1 - 1) * win.stride + win.kernel - 1) * x.w
                        + (win.wo - 1) * win.stride
                        + win.kernel)
                        * x.c))
        && c.len() >= rows * n
        && b.data.len() >= b.k * n
        && epi.mult.len() >= n
        && epi.bias.len() >= n
        && epi.residual.is_none_or(|r| r.len() >= rows * n);
    if !fits || !available() {
        return false;
    }
    #[cfg(target_arch = "x86_64")]
    {
        let job = avx2::Job {
            x,
            win,
            oy0,
            oy1,
            b,
            epi,
        };
        // Tiles of 5 pixels where that divides the output width (15 at 240x240), else 4;
        // with 2 vectors of channels that is 10 accumulators of the 16 ymm registers.
        let five = win.wo.is_multiple_of(5);
        // SAFETY: AVX2 and FMA are available and the lengths cover every access (both
        // checked above).
        unsafe {
            match (b.nr, five) {
                (16, true) => avx2::conv::<2, 5>(job, c),
                (16, false) => avx2::conv::<2, 4>(job, c),
                (_, true) => avx2::conv::<1, 5>(job, c),
                (_, false) => avx2::conv::<1, 4>(job, c),
            }
        }
        true
    }
    #[cfg(not(target_arch = "x86_64"))]
    {
        let _ = (epi, c);
        false
    }
}

/// [`conv`] in scalar code: the same integer sums, the same f32 epilogue (one fused
/// multiply-add, then the residual, then ReLU), so the same bits.
#[cfg(test)]
pub(crate) fn conv_reference(
    x: Image<'_>,
    win: super::simd::Window,
    (oy0, oy1): (usize, usize),
    b: &PackedI8,
    epi: Epilogue<'_>,
) -> Vec<f32> {
    let n = b.n;
    let mut out = vec![0.0f32; (oy1 - oy0) * win.wo * n];
    for oy in oy0..oy1 {
        for ox in 0..win.wo {
            let px = (oy - oy0) * win.wo + ox;
            for o in 0..n {
                let mut acc = 0i32;
                for ky in 0..win.kernel {
                    for kx in 0..win.kernel {
                        for ch in 0..x.c {
                            let iy = oy * win.stride + ky;
                            let ix = ox * win.stride + kx;
                            let a = i32::from(x.data[(iy * x.w + ix) * x.c + ch]);
                            let w = i32::from(b.at((ky * win.kernel + kx) * x.c + ch, o));
                            acc += a * w;
                        }
                    }
                }
                let mut y = (acc as f32).mul_add(epi.mult[o], epi.bias[o]);
                if let Some(r) = epi.residual {
                    y += r[px * n + o];
                }
                if epi.relu {
                    y = y.max(0.0);
                }
                out[px * n + o] = y;
            }
        }
    }
    out
}

#[cfg(target_arch = "x86_64")]
mod avx2 {
    use std::arch::x86_64::*;

    use super::super::simd;

    /// [`super::quantize_into`] on whole groups of 32 values: `v · inv + (zero + 0.5)` (a
    /// multiply, then an add, unfused, as the scalar code rounds them), `max` with 0 first — `maxps`
    /// returns its second operand when the first is NaN, so NaN becomes 0 as `as u8` makes
    /// it —, `min` with 127, truncated to i32, packed to bytes (the packs work per 128-bit
    /// lane; one permute restores the order).
    ///
    /// # Safety
    /// The CPU runs AVX2; `x.len() == out.len()`, a multiple of 32.
    #[target_feature(enable = "avx2")]
    pub(super) unsafe fn quantize(x: &[f32], inv: f32, zero: u8, out: &mut [u8]) {
        assert!(x.len() == out.len() && x.len().is_multiple_of(32));
        let (scale, half) = (_mm256_set1_ps(inv), _mm256_set1_ps(f32::from(zero) + 0.5));
        let (zero, top) = (_mm256_setzero_ps(), _mm256_set1_ps(super::ACT_MAX));
        let order = _mm256_setr_epi32(0, 4, 1, 5, 2, 6, 3, 7);
        for (src, dst) in x.chunks_exact(32).zip(out.chunks_exact_mut(32)) {
            let mut codes = [_mm256_setzero_si256(); 4];
            for (code, eight) in codes.iter_mut().zip(src.chunks_exact(8)) {
                // SAFETY: `eight` holds 8 values.
                let v = unsafe { _mm256_loadu_ps(eight.as_ptr()) };
                let t = _mm256_add_ps(_mm256_mul_ps(v, scale), half);
                *code = _mm256_cvttps_epi32(_mm256_min_ps(_mm256_max_ps(t, zero), top));
            }
            let ab = _mm256_packs_epi32(codes[0], codes[1]);
            let cd = _mm256_packs_epi32(codes[2], codes[3]);
            let bytes = _mm256_permutevar8x32_epi32(_mm256_packus_epi16(ab, cd), order);
            // SAFETY: `dst` holds 32 bytes.
            unsafe { _mm256_storeu_si256(dst.as_mut_ptr().cast(), bytes) };
        }
    }

    /// One call of the driver.
    #[derive(Clone, Copy)]
    pub(super) struct Job<'a> {
        pub x: super::Image<'a>,
        pub win: simd::Window,
        pub oy0: usize,
        pub oy1: usize,
        pub b: &'a super::PackedI8,
        pub epi: super::Epilogue<'a>,
    }

    /// The epilogue as a tile reads it; `apply` only on the last block of `k`.
    #[derive(Clone, Copy)]
    struct Tail {
        mult: *const f32,
        bias: *const f32,
        /// Null without a residual.
        residual: *const f32,
        relu: bool,
        apply: bool,
    }

    /// `c[R × NV·8] (+)= a[R × kc] · b[kc × NV·8]` in i32, then, on the last block, the
    /// f32 epilogue; `a` rows `lda` bytes apart, `c` (and the residual) rows `ldc` values
    /// apart, `b` a panel block (`kc / 4` rows of `NV · 32` bytes). Between blocks `c` holds
    /// the i32 partial sums.
    ///
    /// # Safety
    /// The CPU runs AVX2 and FMA; `a` addresses `R` rows of `kc` bytes, `b` `kc · NV · 8`
    /// bytes, `c`, the residual `R` rows of `NV · 8` values, mult and bias `NV · 8`.
    #[target_feature(enable = "avx2,fma")]
    unsafe fn tile<const NV: usize, const R: usize>(
        kc: usize,
        (a, lda): (*const u8, usize),
        b: *const i8,
        (c, ldc): (*mut f32, usize),
        accumulate: bool,
        tail: Tail,
    ) {
        // SAFETY (every block below): offsets stay within the ranges the caller guarantees.
        let mut acc: [[__m256i; NV]; R] = [[_mm256_setzero_si256(); NV]; R];
        if accumulate {
            for (r, row) in acc.iter_mut().enumerate() {
                for (v, x) in row.iter_mut().enumerate() {
                    *x = unsafe { _mm256_loadu_si256(c.add(r * ldc + v * 8).cast()) };
                }
            }
        }
        let ones = _mm256_set1_epi16(1);
        for g in 0..kc / 4 {
            let bp = unsafe { b.add(g * NV * 32) };
            let mut bv: [__m256i; NV] = [_mm256_setzero_si256(); NV];
            for (v, x) in bv.iter_mut().enumerate() {
                *x = unsafe { _mm256_loadu_si256(bp.add(v * 32).cast()) };
            }
            for (r, row) in acc.iter_mut().enumerate() {
                let four = unsafe { a.add(r * lda + 4 * g).cast::<i32>().read_unaligned() };
                let av = _mm256_set1_epi32(four);
                for (x, &w) in row.iter_mut().zip(&bv) {
                    let pairs = _mm256_maddubs_epi16(av, w);
                    *x = _mm256_add_epi32(*x, _mm256_madd_epi16(pairs, ones));
                }
            }
        }
        if !tail.apply {
            for (r, row) in acc.iter().enumerate() {
                for (v, &x) in row.iter().enumerate() {
                    unsafe { _mm256_storeu_si256(c.add(r * ldc + v * 8).cast(), x) };
                }
            }
            return;
        }
        for v in 0..NV {
            let mult = unsafe { _mm256_loadu_ps(tail.mult.add(v * 8)) };
            let bias = unsafe { _mm256_loadu_ps(tail.bias.add(v * 8)) };
            for (r, row) in acc.iter().enumerate() {
                let mut y = _mm256_fmadd_ps(_mm256_cvtepi32_ps(row[v]), mult, bias);
                if !tail.residual.is_null() {
                    let res = unsafe { _mm256_loadu_ps(tail.residual.add(r * ldc + v * 8)) };
                    y = _mm256_add_ps(y, res);
                }
                if tail.relu {
                    y = _mm256_max_ps(y, _mm256_setzero_ps());
                }
                unsafe { _mm256_storeu_ps(c.add(r * ldc + v * 8), y) };
            }
        }
    }

    type Rest = (
        usize,
        (*const u8, usize),
        *const i8,
        (*mut f32, usize),
        bool,
        Tail,
    );

    /// The last `rows < 5` pixels of a row segment.
    ///
    /// # Safety
    /// As [`tile`] for `rows` rows.
    #[target_feature(enable = "avx2,fma")]
    unsafe fn remainder<const NV: usize>(rows: usize, (kc, a, b, c, acc, t): Rest) {
        // SAFETY: as the caller guarantees for `rows` rows.
        unsafe {
            match rows {
                0 => {}
                1 => tile::<NV, 1>(kc, a, b, c, acc, t),
                2 => tile::<NV, 2>(kc, a, b, c, acc, t),
                3 => tile::<NV, 3>(kc, a, b, c, acc, t),
                _ => tile::<NV, 4>(kc, a, b, c, acc, t),
            }
        }
    }

    /// # Safety
    /// As [`super::conv`] checks: the CPU runs AVX2 and FMA, `job.x` holds every pixel the
    /// window reads, `c` `rows × b.n` values, `b.nr == NV · 8`, `MR ≤ 5`.
    #[target_feature(enable = "avx2,fma")]
    pub(super) unsafe fn conv<const NV: usize, const MR: usize>(job: Job<'_>, c: &mut [f32]) {
        let Job {
            x,
            win,
            oy0,
            oy1,
            b,
            epi,
        } = job;
        let (k, ldc, nr) = (b.k, b.n, NV * 8);
        let (s, kw, wo) = (win.stride, win.kernel, win.wo);
        let (xd, cd, bd) = (x.data.as_ptr(), c.as_mut_ptr(), b.data.as_ptr());
        // Per window row its `kernel · c` bytes are contiguous (a multiple of 4): blocks of
        // whole groups of 4, a panel block the f32 kernels' size in bytes (a row of `nr`
        // bytes here is a quarter of an f32 panel row of `nr / 4` floats).
        let run = kw * x.c;
        let step = simd::depth(run, nr / 4).next_multiple_of(4);
        let lda = s * x.c;
        let residual = epi.residual.map_or(std::ptr::null(), <[f32]>::as_ptr);
        for blk in simd::blocks((oy0, oy1), win, MR, run, step) {
            let simd::Block {
                kc,
                kb,
                first,
                last,
                ..
            } = blk;
            for panel in 0..ldc / nr {
                // SAFETY: output pixels (y, x0..x1), y ∈ y0..y1 ⊂ oy0..oy1, read input pixels
                // up to the last one `conv` checked; panel rows kb..kb+kc < k; output pixel
                // (y − oy0)·wo + ox < rows of `c` and of the residual; channels panel·nr.. < n.
                unsafe {
                    let bp = bd.add((panel * k + kb) * nr);
                    for y in blk.y0..blk.y1 {
                        let arow = xd.add((y * s + blk.ky) * x.w * x.c + blk.c0);
                        let at = (y - oy0) * wo * ldc + panel * nr;
                        let crow = cd.add(at);
                        let mut ox = blk.x0;
                        let tail = |ox: usize| Tail {
                            mult: epi.mult.as_ptr().add(panel * nr),
                            bias: epi.bias.as_ptr().add(panel * nr),
                            residual: if residual.is_null() {
                                residual
                            } else {
                                residual.add(at + ox * ldc)
                            },
                            relu: epi.relu,
                            apply: last,
                        };
                        while ox + MR <= blk.x1 {
                            tile::<NV, MR>(
                                kc,
                                (arow.add(ox * lda), lda),
                                bp,
                                (crow.add(ox * ldc), ldc),
                                !first,
                                tail(ox),
                            );
                            ox += MR;
                        }
                        let rest = (
                            kc,
                            (arow.add(ox * lda), lda),
                            bp,
                            (crow.add(ox * ldc), ldc),
                            !first,
                            tail(ox),
                        );
                        remainder::<NV>(blk.x1 - ox, rest);
                    }
                }
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::super::simd::Window;
    use super::*;

    /// A deterministic pseudo-random sequence in `0..1`.
    fn noise(seed: u64, len: usize) -> Vec<f32> {
        let mut s = seed.wrapping_mul(0x9E37_79B9_7F4A_7C15) | 1;
        (0..len)
            .map(|_| {
                s ^= s << 13;
                s ^= s >> 7;
                s ^= s << 17;
                (s >> 40) as f32 / (1u64 << 24) as f32
            })
            .collect()
    }

    /// The AVX2 quantisation equals the scalar one on every kind of value: ties, negatives,
    /// NaN, infinities, denormals, the 127 cap, and a length that leaves a scalar tail.
    #[test]
    fn quantisation_on_avx2_equals_the_scalar_code() {
        let mut x: Vec<f32> = noise(3, 1000).iter().map(|v| (v - 0.2) * 80.0).collect();
        let special = [
            f32::NAN,
            -f32::NAN,
            f32::INFINITY,
            f32::NEG_INFINITY,
            -0.0,
            0.0,
            f32::MIN_POSITIVE / 4.0,
            0.25,
            0.75,
            31.25,
            63.5,
            63.75,
            126.75,
            127.0,
            1e9,
        ];
        for (i, v) in special.into_iter().enumerate() {
            x[i * 37] = v;
        }
        for (len, inv) in [(1000, 2.0), (999, 1.0), (32, 0.37), (31, 4.0)] {
            let (mut fast, mut slow) = (vec![1u8; len], vec![2u8; len]);
            for zero in [0, SIGNED_ZERO] {
                quantize_into(&x[..len], inv, zero, &mut fast);
                quantize_scalar(&x[..len], inv, zero, &mut slow);
                assert_eq!(fast, slow, "{len} values at {inv}, zero point {zero}");
            }
        }
        // Ties (x · inv + 0.5 an integer) round up.
        let mut q = [0u8; 32];
        quantize_into(&[0.25f32; 32], 2.0, 0, &mut q);
        assert_eq!(q, [1u8; 32]);
        quantize_into(&[-0.25f32; 32], 2.0, SIGNED_ZERO, &mut q);
        assert_eq!(q, [64u8; 32]);
        #[cfg(target_arch = "x86_64")]
        assert_eq!(
            available(),
            std::is_x86_feature_detected!("avx2") && std::is_x86_feature_detected!("fma")
        );
    }

    #[test]
    fn weights_are_quantised_per_channel_within_half_a_step() {
        let (k, n) = (36, 24);
        let w: Vec<f32> = noise(1, k * n)
            .iter()
            .enumerate()
            .map(|(i, v)| (v - 0.5) * (1.0 + (i % n) as f32))
            .collect();
        let p = PackedI8::new(&w, k, n).expect("shape");
        for o in 0..n {
            let max = (0..k).map(|r| w[r * n + o].abs()).fold(0.0, f32::max);
            assert!((p.scale[o] - max / 127.0).abs() <= 1e-6 * max);
            for r in 0..k {
                let back = f32::from(p.at(r, o)) * p.scale[o];
                assert!((back - w[r * n + o]).abs() <= 0.5 * p.scale[o] * 1.0001);
            }
        }
        assert!(PackedI8::new(&w, 35, n).is_none(), "k not a multiple of 4");
        assert!(PackedI8::new(&w, k, 20).is_none(), "n not a multiple of 8");
    }

    #[test]
    fn activations_round_into_seven_bits() {
        let mut q = [0u8; 6];
        quantize_into(&[-1.0, 0.0, 0.24, 0.26, 12.6, f32::NAN], 2.0, 0, &mut q);
        assert_eq!(q, [0, 0, 0, 1, 25, 0]);
        quantize_into(&[100.0; 6], 2.0, 0, &mut q);
        assert_eq!(q, [127; 6]);
        // Signed: real 0 is code 64; −64 … 63 steps fit, beyond clamps.
        quantize_into(
            &[-40.0, -32.0, -0.26, 0.0, 31.4, 40.0],
            2.0,
            SIGNED_ZERO,
            &mut q,
        );
        assert_eq!(q, [0, 0, 63, 64, 127, 127]);
    }

    /// Every tile shape, remainder, panel width, stride, residual, several k blocks and a
    /// row range not starting at 0: the AVX2 kernel gives the scalar reference's bits.
    #[test]
    fn the_avx2_kernel_equals_the_scalar_reference_bit_for_bit() {
        assert!(
            available() || !cfg!(target_arch = "x86_64"),
            "every x86-64 CPU this project targets has AVX2"
        );
        if !available() {
            return;
        }
        // (cin, cout, kernel, stride, h = w of the padded input)
        let cases = [
            (4, 8, 3, 1, 9),
            (8, 16, 3, 2, 13),
            (16, 24, 1, 1, 7),
            (12, 32, 3, 1, 12),
            // a window row of 3 · 1024 bytes: two k blocks per row
            (1024, 16, 3, 1, 5),
            (64, 16, 1, 2, 11),
        ];
        for (case, &(cin, cout, kernel, stride, size)) in cases.iter().enumerate() {
            let k = kernel * kernel * cin;
            let w: Vec<f32> = noise(10 + case as u64, k * cout)
                .iter()
                .map(|v| v - 0.5)
                .collect();
            let p = PackedI8::new(&w, k, cout).expect("shape");
            let x: Vec<u8> = noise(20 + case as u64, size * size * cin)
                .iter()
                .map(|v| (v * 128.0).min(127.0) as u8)
                .collect();
            let image = Image {
                data: &x,
                w: size,
                c: cin,
            };
            let wo = (size - kernel) / stride + 1;
            let win = Window { kernel, stride, wo };
            let mult: Vec<f32> = noise(30, cout).iter().map(|v| v * 1e-3).collect();
            let bias: Vec<f32> = noise(40, cout).iter().map(|v| v - 0.5).collect();
            for (oy0, oy1) in [(0, wo), (1, wo.min(3))] {
                let rows = (oy1 - oy0) * wo;
                let res: Vec<f32> = noise(50, rows * cout).iter().map(|v| v - 0.5).collect();
                for (residual, relu) in [(None, false), (Some(res.as_slice()), true)] {
                    let epi = Epilogue {
                        mult: &mult,
                        bias: &bias,
                        residual,
                        relu,
                    };
                    let want = conv_reference(image, win, (oy0, oy1), &p, epi);
                    let mut got = vec![f32::NAN; rows * cout];
                    assert!(conv(image, win, (oy0, oy1), &p, epi, &mut got));
                    assert_eq!(
                        got.iter().map(|v| v.to_bits()).collect::<Vec<_>>(),
                        want.iter().map(|v| v.to_bits()).collect::<Vec<_>>(),
                        "case {case} rows {oy0}..{oy1} residual {}",
                        residual.is_some()
                    );
                }
            }
            // A short output buffer is refused, nothing written.
            let mut short = vec![7.0f32; wo * cout];
            let epi = Epilogue {
                mult: &mult,
                bias: &bias,
                residual: None,
                relu: false,
            };
            assert!(!conv(image, win, (0, wo), &p, epi, &mut short));
            assert!(short.iter().all(|&v| v == 7.0));
        }
    }

    /// The kernel's throughput on the 3x3 convolutions of ResNet-18 at 240x240 (stages 1-4
    /// and the first strided one), one core, best of 30, 2 operations per multiply-add — the
    /// int8 counterpart of the f32 `gflops` probe: `cargo test --release -p infer --lib --
    /// --ignored int8_gops --nocapture`.
    /// `cargo test --release --workspace --features model/wgpu,model/ndarray --lib --
    /// --ignored quantize_probe --nocapture`: one stage-1 input of ResNet-18 at 240x240
    /// (60x60x64), scalar against AVX2, best of 50 each, timed in turn.
    #[test]
    #[ignore = "a timing probe, run by hand"]
    fn quantize_probe() {
        let x: Vec<f32> = noise(4, 60 * 60 * 64).iter().map(|v| v * 3.0).collect();
        let mut out = vec![0u8; x.len()];
        let (mut scalar, mut simd) = (f64::MAX, f64::MAX);
        for _ in 0..50 {
            let t = std::time::Instant::now();
            quantize_scalar(&x, 40.0, 0, &mut out);
            scalar = scalar.min(t.elapsed().as_secs_f64());
            let t = std::time::Instant::now();
            quantize_into(&x, 40.0, 0, &mut out);
            simd = simd.min(t.elapsed().as_secs_f64());
        }
        println!(
            "quantise 60x60x64: scalar {:.1} us, quantize_into {:.1} us ({:.1}x)",
            scalar * 1e6,
            simd * 1e6,
            scalar / simd
        );
    }

    #[test]
    #[ignore = "a timing probe, run by hand"]
    fn int8_gops() {
        assert!(available(), "the probe needs AVX2");
        let shapes = [
            (64, 64, 60, 1),
            (64, 128, 60, 2),
            (128, 128, 30, 1),
            (256, 256, 15, 1),
            (512, 512, 8, 1),
        ];
        for (c, n, h, stride) in shapes {
            let k = 9 * c;
            let w: Vec<f32> = noise(1, k * n).iter().map(|v| v - 0.5).collect();
            let p = PackedI8::new(&w, k, n).expect("shape");
            let hp = h + 2;
            let x: Vec<u8> = noise(2, hp * hp * c)
                .iter()
                .map(|v| (v * 127.0) as u8)
                .collect();
            let image = Image { data: &x, w: hp, c };
            let wo = (hp - 3) / stride + 1;
            let win = Window {
                kernel: 3,
                stride,
                wo,
            };
            let (mult, bias) = (vec![1e-3f32; n], vec![0.1f32; n]);
            let epi = Epilogue {
                mult: &mult,
                bias: &bias,
                residual: None,
                relu: true,
            };
            let mut out = vec![0f32; wo * wo * n];
            let mut best = f64::MAX;
            for _ in 0..30 {
                let t = std::time::Instant::now();
                assert!(conv(image, win, (0, wo), &p, epi, &mut out));
                best = best.min(t.elapsed().as_secs_f64());
            }
            // The same convolution, its output rows halved over two threads of rayon's pool,
            // as `Conv::forward` splits them.
            let half = wo.div_ceil(2);
            let mut best2 = f64::MAX;
            for _ in 0..30 {
                let (top, bottom) = out.split_at_mut(half * wo * n);
                let t = std::time::Instant::now();
                let (a, b) = rayon::join(
                    || conv(image, win, (0, half), &p, epi, top),
                    || conv(image, win, (half, wo), &p, epi, bottom),
                );
                assert!(a && b);
                best2 = best2.min(t.elapsed().as_secs_f64());
            }
            let ops = 2.0 * (wo * wo * k * n) as f64;
            println!(
                "3x3/{stride} {c}->{n} at {wo}x{wo}: {:.3} ms, {:.1} GOP/s on 1 thread; {:.3} ms, \
                 {:.1} GOP/s on 2 ({:.2}x)",
                best * 1e3,
                ops / best / 1e9,
                best2 * 1e3,
                ops / best2 / 1e9,
                best / best2
            );
        }
    }
}
