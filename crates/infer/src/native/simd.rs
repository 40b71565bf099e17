//! f32 matrix multiply on AVX-512 or AVX2 + FMA, for the convolutions of the native engine.
//!
//! `C[m × n] = A[m × k] · B[k × n]`, all row-major: `A` the patches of a convolution's
//! output pixels, read in place from the (padded) NHWC input — an implicit im2col — `B` the
//! folded weights, packed once when the model is built into panels of `nr` columns
//! ([`Packed`]), `C` the output pixels, channels fastest. Register tiles of `MR` pixels ×
//! `nr` channels: on AVX-512, 6 × 64 (24 of the 32 zmm registers accumulate; 5 or 4 pixels
//! where that divides the output width), 12 × 32 or 14 × 16; on AVX2, 6 × 16 or 12 × 8 of
//! the 16 ymm registers. Each step of `k` loads `nr` weights (one row of the panel) and
//! broadcasts one input value for each of the `MR` pixels. `k` is walked per row of the
//! window (its `kernel × channels` values are contiguous in NHWC), in blocks [`depth`] deep,
//! and the output pixels in blocks of about 16 tiles, so that a panel's block stays in L1
//! and a pixel block's inputs and outputs in L2 while the panels and blocks run over them.
//! The last block adds bias and residual and applies ReLU before it stores ([`Epilogue`]).
//!
//! Why not the `gemm` crate, which Burn's flex backend uses: on one GEMM in isolation it is
//! faster (it packs both operands on every call; the `gflops` test below times both on the
//! same operands), but it needs the patches as an explicit im2col matrix — nine times a 3x3
//! convolution's input, written and read back — and the epilogue as a separate pass, which
//! these kernels avoid. And it picks the instruction set itself, always the widest, so an
//! AVX-512 machine could not run or test the AVX2 path most robot PCs take.
//!
//! Safety rests on two facts checked before any SIMD instruction runs: the CPU reports the
//! instruction set (`is_x86_feature_detected!`, in [`Isa::available`], re-checked by
//! [`conv`]), and the slices hold what the shapes address (asserted by length first; every
//! pointer offset below stays inside them).
#![allow(unsafe_code)]

/// An x86-64 instruction set the f32 GEMM has micro-kernels for.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub(crate) enum Isa {
    /// AVX-512F, 16 f32 lanes (Skylake-SP and later Xeons, Zen 4 and later).
    Avx512,
    /// AVX2 + FMA, 8 f32 lanes (Haswell and later, every Zen).
    Avx2,
}

/// Floats of one panel's block of `k` rows: 24 KiB, half of a recent core's L1D (48 KiB;
/// 32 KiB on Skylake), the rest for the rows of `a` and `c` the tiles touch.
const PANEL_BLOCK: usize = 6144;

/// The depth of the equal blocks `k` (or a tap's channels) is cut into for panels `nr`
/// wide: none deeper than fits [`PANEL_BLOCK`], and no thin last block that would cost a
/// pass over `c`.
pub(crate) fn depth(k: usize, nr: usize) -> usize {
    let most = (PANEL_BLOCK / nr).max(8);
    k.div_ceil(k.div_ceil(most).max(1))
}

impl Isa {
    /// Whether this CPU runs the instruction set (CPUID, asked once by `std`).
    pub(crate) fn available(self) -> bool {
        #[cfg(target_arch = "x86_64")]
        {
            match self {
                Isa::Avx512 => std::arch::is_x86_feature_detected!("avx512f"),
                Isa::Avx2 => {
                    std::arch::is_x86_feature_detected!("avx2")
                        && std::arch::is_x86_feature_detected!("fma")
                }
            }
        }
        #[cfg(not(target_arch = "x86_64"))]
        {
            false
        }
    }

    /// f32 lanes of one vector register.
    fn lanes(self) -> usize {
        match self {
            Isa::Avx512 => 16,
            Isa::Avx2 => 8,
        }
    }

    /// The widest panel that divides `np` (a multiple of the lanes).
    fn panel(self, np: usize) -> usize {
        let widths: &[usize] = match self {
            Isa::Avx512 => &[64, 32, 16],
            Isa::Avx2 => &[16, 8],
        };
        widths
            .iter()
            .copied()
            .find(|&w| np.is_multiple_of(w))
            .unwrap_or(self.lanes())
    }
}

/// `B` (`k × n` row-major) in panels of `nr` columns, each `k × nr` row-major, columns
/// past `n` (up to `np`, a multiple of the ISA's lanes) zero.
#[derive(Debug, Clone)]
pub(crate) struct Packed {
    pub isa: Isa,
    pub k: usize,
    /// `n` rounded up to the lanes: the row stride of the output the kernels write.
    pub np: usize,
    nr: usize,
    data: Vec<f32>,
}

impl Packed {
    /// Panels of `nr` columns.
    pub(crate) fn panels(&self) -> usize {
        self.np / self.nr
    }

    /// Columns of one panel.
    pub(crate) fn nr(&self) -> usize {
        self.nr
    }

    /// Panel `j`'s `k × nr` values (empty past the last panel).
    pub(crate) fn panel(&self, j: usize) -> &[f32] {
        let size = self.k * self.nr;
        self.data.get(j * size..(j + 1) * size).unwrap_or(&[])
    }

    /// Panels laid out as [`Packed::new`] lays them out, `np` columns in panels of `nr` (as
    /// another `Packed` of the same instruction set and `np` has them); `None` unless `data`
    /// holds exactly `k × np` values.
    pub(crate) fn from_panels(
        isa: Isa,
        k: usize,
        np: usize,
        nr: usize,
        data: Vec<f32>,
    ) -> Option<Packed> {
        (nr > 0 && np.is_multiple_of(nr) && data.len() == k * np && isa.panel(np) == nr).then_some(
            Packed {
                isa,
                k,
                np,
                nr,
                data,
            },
        )
    }

    pub(crate) fn new(isa: Isa, b: &[f32], k: usize, n: usize) -> Packed {
        let np = n.div_ceil(isa.lanes()) * isa.lanes();
        let nr = isa.panel(np);
        let mut data = vec![0.0f32; k * np];
        for panel in 0..np / nr {
            for row in 0..k {
                for col in 0..nr {
                    let column = panel * nr + col;
                    if column < n {
                        data[(panel * k + row) * nr + col] = b[row * n + column];
                    }
                }
            }
        }
        Packed {
            isa,
            k,
            np,
            nr,
            data,
        }
    }
}

/// An NHWC image the GEMM reads its rows from in place: rows of `w` pixels of `c` channels,
/// already padded as the convolution needs.
#[derive(Debug, Clone, Copy)]
pub(crate) struct Image<'a> {
    pub data: &'a [f32],
    pub w: usize,
    pub c: usize,
}

/// Which pixels of an [`Image`] output pixel `(oy, ox)` reads: `(oy·stride + ky,
/// ox·stride + kx)` for `ky, kx < kernel`, its `k` index `(ky·kernel + kx)·c + channel`
/// (the weights' row order). An im2col matrix of `m` rows is the 1x1, stride-1 window over
/// an image of one row of `m` pixels of `k` channels (how the tests run a plain product).
#[derive(Debug, Clone, Copy)]
pub(crate) struct Window {
    pub kernel: usize,
    pub stride: usize,
    /// Output width.
    pub wo: usize,
}

/// One step of the convolution drivers' loop nest (f32 here, int8 in `int8.rs`): output rows
/// `y0..y1`, pixels `x0..x1` of each, times the `kc` values of `k` from `kb` — window row
/// `ky`, offset `c0` in that row's run of `kernel · c` contiguous NHWC values. `first` and
/// `last`: the pixel block's first and last block of `k` (start the sums, apply the epilogue).
#[derive(Debug, Clone, Copy)]
pub(crate) struct Block {
    pub y0: usize,
    pub y1: usize,
    pub x0: usize,
    pub x1: usize,
    pub ky: usize,
    pub c0: usize,
    pub kc: usize,
    pub kb: usize,
    pub first: bool,
    pub last: bool,
}

/// The [`Block`]s of output rows `oy0..oy1` of `win` for register tiles of `mr` pixels and
/// k blocks `step` deep: output pixels in blocks of about 16 tiles (whole rows, or a slice of
/// one long row), so a block's C stays in L2 over all its k blocks, and its input pixels too;
/// each pixel block visits every window row's run of `run` values cut into blocks of `step`.
pub(crate) fn blocks(
    (oy0, oy1): (usize, usize),
    win: Window,
    mr: usize,
    run: usize,
    step: usize,
) -> impl Iterator<Item = Block> {
    let (kw, wo, step) = (win.kernel, win.wo, step.max(1));
    let (block_rows, seg) = if wo >= 16 * mr {
        (1, 16 * mr)
    } else {
        ((16 * mr).div_ceil(wo.max(1)), wo.max(1))
    };
    let per_pixel_block = kw * run.div_ceil(step);
    (oy0..oy1).step_by(block_rows).flat_map(move |y0| {
        let y1 = (y0 + block_rows).min(oy1);
        (0..wo).step_by(seg).flat_map(move |x0| {
            let x1 = (x0 + seg).min(wo);
            (0..kw)
                .flat_map(move |ky| (0..run).step_by(step).map(move |c0| (ky, c0)))
                .enumerate()
                .map(move |(i, (ky, c0))| Block {
                    y0,
                    y1,
                    x0,
                    x1,
                    ky,
                    c0,
                    kc: step.min(run - c0),
                    kb: ky * run + c0,
                    first: i == 0,
                    last: i + 1 == per_pixel_block,
                })
        })
    })
}

/// Output rows (of `np` values as [`conv`] writes them, of `cout` as the Winograd output
/// transform does) of which one call writes only the columns of its panels: the parts [`split_columns`] cuts one output into, which
/// threads fill side by side (each its own share of the weights, instead of all of them for
/// its share of the rows). Holds the rows' pointer; the parts of one split never write the
/// same value.
#[derive(Debug)]
pub(crate) struct Columns<'a> {
    ptr: *mut f32,
    len: usize,
    panels: (usize, usize),
    _rows: std::marker::PhantomData<&'a mut [f32]>,
}

// SAFETY: the parts of one split write disjoint columns of the rows they borrow mutably
// together (and `conv_columns` and the Winograd output transform write nothing else), so
// moving one to another thread cannot race with its siblings.
unsafe impl Send for Columns<'_> {}

impl Columns<'_> {
    /// The panels (of the weights it was cut for) whose columns this part writes.
    pub(crate) fn panels(&self) -> (usize, usize) {
        self.panels
    }

    /// The rows' first value, and how many values they hold: what a writer outside this
    /// module (the Winograd output transform) addresses, in this part's columns only.
    pub(crate) fn rows(&self) -> (*mut f32, usize) {
        (self.ptr, self.len)
    }
}

/// `c` (rows of `panels` panels of weights) cut into `parts` runs of whole panels, as even as
/// the panel count allows (fewer parts when there are fewer panels).
pub(crate) fn split_columns<'a>(c: &'a mut [f32], panels: usize, parts: usize) -> Vec<Columns<'a>> {
    let parts = parts.clamp(1, panels.max(1));
    let (ptr, len) = (c.as_mut_ptr(), c.len());
    (0..parts)
        .map(|i| Columns {
            ptr,
            len,
            panels: (i * panels / parts, (i + 1) * panels / parts),
            _rows: std::marker::PhantomData,
        })
        .collect()
}

/// The columns of panels `panels` of `c` (rows of `np` values), for one call of
/// [`conv_columns`] (which checks them against its weights).
pub(crate) fn columns(c: &mut [f32], panels: (usize, usize)) -> Columns<'_> {
    Columns {
        ptr: c.as_mut_ptr(),
        len: c.len(),
        panels,
        _rows: std::marker::PhantomData,
    }
}

/// `c = conv(x, b)` for output rows `oy0..oy1` (`wo` pixels each): the GEMM of the
/// convolution's patches with the packed weights, the patches read in place from `x` (an
/// implicit im2col). `c` is `(oy1 − oy0)·wo × b.np`, row-major; the columns past the weights'
/// `n` come out zero. Returns `false`, writing nothing, when the CPU lacks the ISA or a
/// slice is shorter than the shapes say.
pub(crate) fn conv(
    x: Image<'_>,
    win: Window,
    rows: (usize, usize),
    b: &Packed,
    epilogue: Option<Epilogue<'_>>,
    c: &mut [f32],
) -> bool {
    conv_columns(x, win, rows, b, epilogue, columns(c, (0, b.panels())))
}

/// [`conv`] for the columns of `c`'s panels only (all of them for a [`Columns`] of one part).
pub(crate) fn conv_columns(
    x: Image<'_>,
    win: Window,
    (oy0, oy1): (usize, usize),
    b: &Packed,
    epilogue: Option<Epilogue<'_>>,
    c: Columns<'_>,
) -> bool {
    let rows = oy1.saturating_sub(oy0) * win.wo;
    let epilogue_fits = epilogue
        .is_none_or(|e| e.bias.len() >= b.np && e.residual.is_none_or(|r| r.len() >= rows * b.np));
    // The last value any tile reads: pixel ((oy1−1)·s + kernel−1, (wo−1)·s + kernel−1),
    // channel c−1.
    let fits = win.kernel >= 1
        && win.stride >= 1
        && x.c >= 1
        && win.kernel * win.kernel * x.c == b.k
        && (rows == 0
            || ((win.wo - 1) * win.stride + win.kernel <= x.w
                && x.data.len()
                    >= (((oy1 - 1) * win.stride + win.kernel - 1) * x.w
                        + (win.wo - 1) * win.stride
                        + win.kernel)
                        * x.c))
        && c.len >= rows * b.np
        && c.panels.0 <= c.panels.1
        && c.panels.1 <= b.panels()
        && b.data.len() >= b.k * b.np
        && epilogue_fits;
    if !fits || !b.isa.available() {
        return false;
    }
    #[cfg(target_arch = "x86_64")]
    {
        let tail = match epilogue {
            Some(e) => Tail {
                bias: e.bias.as_ptr(),
                residual: e.residual.map_or(std::ptr::null(), <[f32]>::as_ptr),
                relu: e.relu,
                apply: true,
            },
            None => Tail::NONE,
        };
        let job = Job {
            x,
            win,
            oy0,
            oy1,
            b,
            panels: c.panels,
            tail,
        };
        let c = c.ptr;
        // Register tiles of 6 output pixels, or of 5 or 4 where that divides the output
        // width (15 and 8 at 240x240): tiles stay within an output row.
        let six = match win.wo {
            w if w.is_multiple_of(6) => 6,
            w if w.is_multiple_of(5) => 5,
            w if w.is_multiple_of(4) => 4,
            _ => 6,
        };
        // SAFETY: the ISA is available (checked above) and the lengths cover every access
        // (checked above: `x` up to the last pixel a tile reads, `b` k × np, `c` and the
        // residual rows × np, the bias np); the kernels write `c` only in the columns of
        // `job.panels`, which no other part of its split writes.
        unsafe {
            match (b.isa, b.nr, six) {
                (Isa::Avx512, 64, 5) => avx512::conv::<4, 5>(job, c),
                (Isa::Avx512, 64, 4) => avx512::conv::<4, 4>(job, c),
                (Isa::Avx512, 64, _) => avx512::conv::<4, 6>(job, c),
                (Isa::Avx512, 32, _) => avx512::conv::<2, 12>(job, c),
                (Isa::Avx512, _, _) => avx512::conv::<1, 14>(job, c),
                (Isa::Avx2, 16, 5) => avx2::conv::<2, 5>(job, c),
                (Isa::Avx2, 16, 4) => avx2::conv::<2, 4>(job, c),
                (Isa::Avx2, 16, _) => avx2::conv::<2, 6>(job, c),
                (Isa::Avx2, _, _) => avx2::conv::<1, 12>(job, c),
            }
        }
        true
    }
    #[cfg(not(target_arch = "x86_64"))]
    {
        let _ = c;
        false
    }
}

/// `c[rows × nr] (+)= a[rows × kc] · b[kc × nr]` for one panel `nr` wide (a width the
/// instruction set's [`Packed`] panels take): `a`'s rows `lda` apart, `c`'s `ldc` apart;
/// `accumulate` adds to `c` instead of overwriting it. The Winograd products whose filters
/// are transformed block by block as they are read ([`super::winograd`]). Returns `false`,
/// writing nothing, when the CPU lacks the ISA, `nr` is not a panel width of it or a slice is
/// shorter than the shapes say.
pub(crate) fn panel_product(
    isa: Isa,
    (a, lda): (&[f32], usize),
    (rows, kc, nr): (usize, usize, usize),
    b: &[f32],
    (c, ldc): (&mut [f32], usize),
    accumulate: bool,
) -> bool {
    if rows == 0 {
        return true;
    }
    let fits = isa.panel(nr) == nr
        && kc >= 1
        && lda >= kc
        && ldc >= nr
        && a.len() >= (rows - 1) * lda + kc
        && b.len() >= kc * nr
        && c.len() >= (rows - 1) * ldc + nr;
    if !fits || !isa.available() {
        return false;
    }
    #[cfg(target_arch = "x86_64")]
    {
        let (a, b, c) = ((a.as_ptr(), lda), b.as_ptr(), (c.as_mut_ptr(), ldc));
        // SAFETY: the ISA is available and the slices hold every row (checked above).
        unsafe {
            match (isa, nr) {
                (Isa::Avx512, 64) => avx512::panel::<4, 6>(rows, kc, a, b, c, accumulate),
                (Isa::Avx512, 32) => avx512::panel::<2, 12>(rows, kc, a, b, c, accumulate),
                (Isa::Avx512, _) => avx512::panel::<1, 14>(rows, kc, a, b, c, accumulate),
                (Isa::Avx2, 16) => avx2::panel::<2, 6>(rows, kc, a, b, c, accumulate),
                (Isa::Avx2, _) => avx2::panel::<1, 12>(rows, kc, a, b, c, accumulate),
            }
        }
        true
    }
    #[cfg(not(target_arch = "x86_64"))]
    {
        let _ = (a, b, c, accumulate);
        false
    }
}

/// `c = epilogue?(a · b)` for `rows` rows of `k` values (patch rows, or one Winograd
/// position's tiles), in the columns of `c`'s panels: [`conv_columns`] over `a` as one row of
/// `rows` pixels of `k` channels, the 1x1 window.
pub(crate) fn rows_columns(
    a: &[f32],
    (rows, k): (usize, usize),
    b: &Packed,
    epilogue: Option<Epilogue<'_>>,
    c: Columns<'_>,
) -> bool {
    let x = Image {
        data: a,
        w: rows,
        c: k,
    };
    let win = Window {
        kernel: 1,
        stride: 1,
        wo: rows,
    };
    rows == 0 || conv_columns(x, win, (0, 1), b, epilogue, c)
}

/// `c = a · b` for `m` rows: `a` is `m × b.k` row-major (im2col rows), `c` is `m × b.np`:
/// the tests' and the probe's plain matrix product.
#[cfg(test)]
fn gemm(m: usize, a: &[f32], b: &Packed, c: &mut [f32]) -> bool {
    rows_columns(a, (m, b.k), b, None, columns(c, (0, b.panels())))
}

/// What the last block of `k` adds to the accumulators before it stores them:
/// `c = relu?(a · b + bias + residual?)`, the convolution's epilogue fused into the GEMM.
#[derive(Debug, Clone, Copy)]
pub(crate) struct Epilogue<'a> {
    /// Per output channel, `np` values.
    pub bias: &'a [f32],
    /// Laid out as `c`.
    pub residual: Option<&'a [f32]>,
    pub relu: bool,
}

/// [`Epilogue`] as the kernels read it, for one tile: raw pointers (the residual null when
/// there is none), offset as the tiles move.
#[derive(Clone, Copy)]
struct Tail {
    bias: *const f32,
    residual: *const f32,
    relu: bool,
    /// False on every block of `k` but the last (and without an epilogue).
    apply: bool,
}

impl Tail {
    /// No epilogue: the sums stored as they are.
    const NONE: Tail = Tail {
        bias: std::ptr::null(),
        residual: std::ptr::null(),
        relu: false,
        apply: false,
    };

    /// The residual `offset` values further on (no access happens here).
    fn at(self, offset: usize) -> Tail {
        Tail {
            residual: if self.residual.is_null() {
                self.residual
            } else {
                self.residual.wrapping_add(offset)
            },
            ..self
        }
    }
}

/// One call of a kernel's driver.
#[cfg(target_arch = "x86_64")]
#[derive(Clone, Copy)]
struct Job<'a> {
    x: Image<'a>,
    win: Window,
    oy0: usize,
    oy1: usize,
    b: &'a Packed,
    /// The panels of `b` (and columns of `c`) this call computes.
    panels: (usize, usize),
    tail: Tail,
}

/// One instruction set's kernels: a register tile of `R` rows × `NV` vectors and the loops
/// over `k` blocks, panels and row blocks of `MR` rows (then the remainder rows).
#[cfg(target_arch = "x86_64")]
macro_rules! kernels {
    ($module:ident, $features:literal, $lanes:expr, $vec:ty, $zero:ident, $load:ident,
     $store:ident, $set1:ident, $fma:ident, $add:ident, $max:ident) => {
        mod $module {
            use std::arch::x86_64::*;

            /// Asks for `floats` values from `p` on into L2 (one request per cache line).
            #[target_feature(enable = $features)]
            fn prefetch(p: *const f32, floats: usize) {
                for line in (0..floats).step_by(16) {
                    // A prefetch never faults and reads nothing architecturally; the caller
                    // keeps the range inside the weights.
                    _mm_prefetch::<_MM_HINT_T1>(p.wrapping_add(line).cast::<i8>());
                }
            }

            /// `c[R × NV·lanes] (+)= a[R × kc] · b[kc × NV·lanes]`, then the [`super::Tail`]
            /// when it applies; `a` rows `lda` apart, `c` (and the residual) rows `ldc`
            /// apart, `b` a panel block (rows `NV·lanes` apart).
            ///
            /// # Safety
            /// The CPU runs `$features`; `a` addresses `R` rows of `kc` values, `b` `kc`
            /// rows, `c`, the residual and the bias `R` rows of `NV·lanes` values.
            #[target_feature(enable = $features)]
            unsafe fn tile<const NV: usize, const R: usize>(
                kc: usize,
                (a, lda): (*const f32, usize),
                b: *const f32,
                (c, ldc): (*mut f32, usize),
                accumulate: bool,
                tail: super::Tail,
            ) {
                // SAFETY (every block below): offsets stay within the ranges the caller
                // guarantees.
                let mut acc: [[$vec; NV]; R] = [[$zero(); NV]; R];
                if accumulate {
                    for (r, row) in acc.iter_mut().enumerate() {
                        for (v, x) in row.iter_mut().enumerate() {
                            *x = unsafe { $load(c.add(r * ldc + v * $lanes)) };
                        }
                    }
                }
                for p in 0..kc {
                    let bp = unsafe { b.add(p * NV * $lanes) };
                    let mut bv: [$vec; NV] = [$zero(); NV];
                    for (v, x) in bv.iter_mut().enumerate() {
                        *x = unsafe { $load(bp.add(v * $lanes)) };
                    }
                    for (r, row) in acc.iter_mut().enumerate() {
                        let av = $set1(unsafe { *a.add(r * lda + p) });
                        for (x, &w) in row.iter_mut().zip(&bv) {
                            *x = $fma(av, w, *x);
                        }
                    }
                }
                if tail.apply {
                    for v in 0..NV {
                        let bias = unsafe { $load(tail.bias.add(v * $lanes)) };
                        for (r, row) in acc.iter_mut().enumerate() {
                            row[v] = $add(row[v], bias);
                            if !tail.residual.is_null() {
                                let res = unsafe { $load(tail.residual.add(r * ldc + v * $lanes)) };
                                row[v] = $add(row[v], res);
                            }
                            if tail.relu {
                                row[v] = $max(row[v], $zero());
                            }
                        }
                    }
                }
                for (r, row) in acc.iter().enumerate() {
                    for (v, &x) in row.iter().enumerate() {
                        unsafe { $store(c.add(r * ldc + v * $lanes), x) };
                    }
                }
            }

            /// # Safety
            /// As [`super::conv_columns`] checks: the CPU runs `$features`, `job.x` holds
            /// every pixel the window reads, `c` addresses `rows × b.np` values of which no
            /// other thread writes the columns of `job.panels`, `b.nr == NV · lanes`.
            #[target_feature(enable = $features)]
            pub(super) unsafe fn conv<const NV: usize, const MR: usize>(
                job: super::Job<'_>,
                cd: *mut f32,
            ) {
                let super::Job {
                    x,
                    win,
                    oy0,
                    oy1,
                    b,
                    panels: (p0, p1),
                    tail: epi,
                } = job;
                let (k, ldc, nr) = (b.k, b.np, NV * $lanes);
                let (s, kw, wo) = (win.stride, win.kernel, win.wo);
                let (xd, bd) = (x.data.as_ptr(), b.data.as_ptr());
                // k blocks: per row `ky` of the window, its `kernel · c` values are one
                // contiguous run of the NHWC input (pixels side by side), cut into blocks.
                let run = kw * x.c;
                let step = super::depth(run, nr);
                let lda = s * x.c;
                for blk in super::blocks((oy0, oy1), win, MR, run, step) {
                    let super::Block {
                        kc,
                        kb,
                        first,
                        last,
                        ..
                    } = blk;
                    for panel in p0..p1 {
                        // The next panel block (of this k block, else of the next one) on its
                        // way to L2 while this one runs: the weights come from memory once
                        // per frame.
                        let next = if panel + 1 < p1 {
                            ((panel + 1) * k + kb) * nr
                        } else {
                            (p0 * k + kb + kc) * nr
                        };
                        if next + kc * nr <= b.data.len() {
                            prefetch(bd.wrapping_add(next), kc * nr);
                        }
                        let ep = super::Tail {
                            bias: epi.bias.wrapping_add(panel * nr),
                            apply: last && epi.apply,
                            ..epi
                        };
                        // SAFETY: output pixels (y, x0..x1), y ∈ y0..y1 ⊂ oy0..oy1, read input
                        // pixels up to the last one `conv` checked; panel rows kb..kb+kc < k
                        // of `b`; output pixel (y − oy0)·wo + ox < rows of `c` (and of the
                        // residual).
                        unsafe {
                            let bp = bd.add((panel * k + kb) * nr);
                            for y in blk.y0..blk.y1 {
                                let arow = xd.add((y * s + blk.ky) * x.w * x.c + blk.c0);
                                let at = (y - oy0) * wo * ldc + panel * nr;
                                let crow = cd.add(at);
                                let ep = ep.at(at);
                                let mut ox = blk.x0;
                                while ox + MR <= blk.x1 {
                                    tile::<NV, MR>(
                                        kc,
                                        (arow.add(ox * lda), lda),
                                        bp,
                                        (crow.add(ox * ldc), ldc),
                                        !first,
                                        ep.at(ox * ldc),
                                    );
                                    ox += MR;
                                }
                                let rest = (
                                    kc,
                                    (arow.add(ox * lda), lda),
                                    bp,
                                    (crow.add(ox * ldc), ldc),
                                    !first,
                                    ep.at(ox * ldc),
                                );
                                remainder::<NV>(blk.x1 - ox, rest);
                            }
                        }
                    }
                }
            }

            /// `c[rows × NV·lanes] (+)= a[rows × kc] · b[kc × NV·lanes]` in register tiles
            /// of `MR` rows (then the remainder): [`super::panel_product`].
            ///
            /// # Safety
            /// As [`tile`] for `rows` rows (`rows - MR·⌊rows/MR⌋ < 14`).
            #[target_feature(enable = $features)]
            pub(super) unsafe fn panel<const NV: usize, const MR: usize>(
                rows: usize,
                kc: usize,
                (a, lda): (*const f32, usize),
                b: *const f32,
                (c, ldc): (*mut f32, usize),
                accumulate: bool,
            ) {
                let tail = super::Tail::NONE;
                let mut r = 0;
                // SAFETY: rows `r..r + MR` (then `r..rows`) lie inside the caller's ranges.
                unsafe {
                    while r + MR <= rows {
                        tile::<NV, MR>(
                            kc,
                            (a.add(r * lda), lda),
                            b,
                            (c.add(r * ldc), ldc),
                            accumulate,
                            tail,
                        );
                        r += MR;
                    }
                    if r < rows {
                        let rest = (
                            kc,
                            (a.add(r * lda), lda),
                            b,
                            (c.add(r * ldc), ldc),
                            accumulate,
                            tail,
                        );
                        remainder::<NV>(rows - r, rest);
                    }
                }
            }

            type Rest = (
                usize,
                (*const f32, usize),
                *const f32,
                (*mut f32, usize),
                bool,
                super::Tail,
            );

            /// The last `rows < MR` pixels of an output row.
            ///
            /// # Safety
            /// As [`tile`] for `rows` rows.
            #[target_feature(enable = $features)]
            unsafe fn remainder<const NV: usize>(rows: usize, (kc, a, b, c, acc, t): Rest) {
                // SAFETY: as the caller guarantees for `rows` rows.
                unsafe {
                    match rows {
                        0 => {}
                        1 => tile::<NV, 1>(kc, a, b, c, acc, t),
                        2 => tile::<NV, 2>(kc, a, b, c, acc, t),
                        3 => tile::<NV, 3>(kc, a, b, c, acc, t),
                        4 => tile::<NV, 4>(kc, a, b, c, acc, t),
                        5 => tile::<NV, 5>(kc, a, b, c, acc, t),
                        6 => tile::<NV, 6>(kc, a, b, c, acc, t),
                        7 => tile::<NV, 7>(kc, a, b, c, acc, t),
                        8 => tile::<NV, 8>(kc, a, b, c, acc, t),
                        9 => tile::<NV, 9>(kc, a, b, c, acc, t),
                        10 => tile::<NV, 10>(kc, a, b, c, acc, t),
                        11 => tile::<NV, 11>(kc, a, b, c, acc, t),
                        12 => tile::<NV, 12>(kc, a, b, c, acc, t),
                        _ => tile::<NV, 13>(kc, a, b, c, acc, t),
                    }
                }
            }
        }
    };
}

#[cfg(target_arch = "x86_64")]
kernels!(
    avx512,
    "avx512f",
    16,
    __m512,
    _mm512_setzero_ps,
    _mm512_loadu_ps,
    _mm512_storeu_ps,
    _mm512_set1_ps,
    _mm512_fmadd_ps,
    _mm512_add_ps,
    _mm512_max_ps
);

#[cfg(target_arch = "x86_64")]
kernels!(
    avx2,
    "avx2,fma",
    8,
    __m256,
    _mm256_setzero_ps,
    _mm256_loadu_ps,
    _mm256_storeu_ps,
    _mm256_set1_ps,
    _mm256_fmadd_ps,
    _mm256_add_ps,
    _mm256_max_ps
);

#[cfg(test)]
mod tests {
    use super::*;

    fn naive(a: &[f32], b: &[f32], m: usize, k: usize, n: usize) -> Vec<f32> {
        let mut c = vec![0.0f32; m * n];
        for r in 0..m {
            for col in 0..n {
                c[r * n + col] = (0..k).map(|t| a[r * k + t] * b[t * n + col]).sum();
            }
        }
        c
    }

    /// Every panel width and remainder: `n` of 64, 32, 16 and 8 multiples and odd ones
    /// (padded), `m` not a multiple of any row block, `k` across several blocks of [`depth`].
    #[test]
    fn both_isas_match_a_naive_product() {
        for (m, k, n) in [
            (37, 19, 23),
            (29, 300, 64),
            (13, 130, 32),
            (31, 7, 16),
            (5, 2000, 8),
            (64, 40, 192),
        ] {
            let a: Vec<f32> = (0..m * k)
                .map(|i| ((i * 37 % 101) as f32) / 50.0 - 1.0)
                .collect();
            let b: Vec<f32> = (0..k * n)
                .map(|i| ((i * 53 % 97) as f32) / 48.0 - 1.0)
                .collect();
            let expected = naive(&a, &b, m, k, n);
            for isa in [Isa::Avx512, Isa::Avx2] {
                let packed = Packed::new(isa, &b, k, n);
                let mut c = vec![f32::NAN; m * packed.np];
                let ran = gemm(m, &a, &packed, &mut c);
                assert_eq!(ran, isa.available(), "{isa:?}");
                if !ran {
                    eprintln!("{isa:?} not on this CPU: checked that it refuses");
                    assert!(c.iter().all(|v| v.is_nan()), "{isa:?} wrote while refusing");
                    continue;
                }
                for r in 0..m {
                    for col in 0..packed.np {
                        let got = c[r * packed.np + col];
                        let want = if col < n { expected[r * n + col] } else { 0.0 };
                        let tol = 1e-5 * (k as f32);
                        assert!(
                            (got - want).abs() <= tol,
                            "{isa:?} m{m} k{k} n{n} [{r},{col}] {got} vs {want}"
                        );
                    }
                }
            }
        }
    }

    #[test]
    fn short_slices_are_refused() {
        let packed = Packed::new(Isa::Avx2, &[1.0; 16], 2, 8);
        let mut c = vec![0.0; 16];
        assert!(!gemm(2, &[1.0; 3], &packed, &mut c));
        assert!(!gemm(2, &[1.0; 4], &packed, &mut c[..15]));
    }

    /// A 3x3 convolution (stride 1 and 2, padded input) read in place matches the naive
    /// convolution, for output rows split as the threads split them.
    #[test]
    fn implicit_im2col_matches_a_naive_convolution() {
        let (h, w, cin, cout, kernel) = (9, 11, 20, 24, 3);
        let x: Vec<f32> = (0..h * w * cin)
            .map(|i| ((i * 31 % 89) as f32) / 44.0 - 1.0)
            .collect();
        let k = kernel * kernel * cin;
        let b: Vec<f32> = (0..k * cout)
            .map(|i| ((i * 17 % 83) as f32) / 41.0 - 1.0)
            .collect();
        for stride in [1, 2] {
            let (ho, wo) = ((h - kernel) / stride + 1, (w - kernel) / stride + 1);
            let mut expected = vec![0.0f32; ho * wo * cout];
            for oy in 0..ho {
                for ox in 0..wo {
                    for o in 0..cout {
                        let mut sum = 0.0;
                        for ky in 0..kernel {
                            for kx in 0..kernel {
                                for c in 0..cin {
                                    let px = ((oy * stride + ky) * w + ox * stride + kx) * cin + c;
                                    let row = (ky * kernel + kx) * cin + c;
                                    sum += x[px] * b[row * cout + o];
                                }
                            }
                        }
                        expected[(oy * wo + ox) * cout + o] = sum;
                    }
                }
            }
            let image = Image {
                data: &x,
                w,
                c: cin,
            };
            let win = Window { kernel, stride, wo };
            for isa in [Isa::Avx512, Isa::Avx2] {
                let packed = Packed::new(isa, &b, k, cout);
                let np = packed.np;
                let mut c = vec![f32::NAN; ho * wo * np];
                let split = ho / 2;
                let (top, bottom) = c.split_at_mut(split * wo * np);
                let ran = conv(image, win, (0, split), &packed, None, top)
                    && conv(image, win, (split, ho), &packed, None, bottom);
                assert_eq!(ran, isa.available(), "{isa:?}");
                if !ran {
                    continue;
                }
                for px in 0..ho * wo {
                    for o in 0..cout {
                        let (got, want) = (c[px * np + o], expected[px * cout + o]);
                        assert!((got - want).abs() < 1e-3, "{isa:?} s{stride} {px},{o}");
                    }
                }
            }
            // A window past the image is refused.
            let packed = Packed::new(Isa::Avx2, &b, k, cout);
            let mut c = vec![0.0; (ho + 1) * wo * packed.np];
            assert!(!conv(image, win, (0, ho + 1), &packed, None, &mut c));
        }
    }

    /// The fastest of `reps` calls of `f`, in seconds.
    fn best_of(reps: u32, f: &mut dyn FnMut()) -> f64 {
        (0..reps)
            .map(|_| {
                let t = std::time::Instant::now();
                f();
                t.elapsed().as_secs_f64()
            })
            .fold(f64::MAX, f64::min)
    }

    /// `cargo test --release -p infer --lib -- --ignored split_probe --nocapture`: the 3x3
    /// convolutions of stages 3 and 4 at 240x240 with their weights cold, as in a frame
    /// (each call on the next of enough weight copies to overflow the caches), on one thread,
    /// their output rows halved over two, and their output channels halved over two (each
    /// thread its own half of the weights, a panel-aligned half of `n`). No assertion.
    #[test]
    #[ignore]
    fn split_probe() {
        for (size, c) in [(30, 128), (15, 256), (8, 512)] {
            let isa = if Isa::Avx512.available() {
                Isa::Avx512
            } else {
                Isa::Avx2
            };
            if !isa.available() {
                return;
            }
            let wp = size + 2;
            let x = vec![0.5f32; wp * wp * c];
            let image = Image { data: &x, w: wp, c };
            let win = Window {
                kernel: 3,
                stride: 1,
                wo: size,
            };
            let k = 9 * c;
            // 64 MB of weights in all: no copy is in a cache when its turn comes.
            let copies = (64 << 20) / (4 * k * c);
            let full: Vec<Packed> = (0..copies)
                .map(|i| Packed::new(isa, &vec![0.25 + i as f32 * 1e-3; k * c], k, c))
                .collect();
            let halves: Vec<[Packed; 2]> = (0..copies)
                .map(|i| {
                    let b = vec![0.25 + i as f32 * 1e-3; k * c / 2];
                    [
                        Packed::new(isa, &b, k, c / 2),
                        Packed::new(isa, &b, k, c / 2),
                    ]
                })
                .collect();
            let mut out = vec![0.0f32; size * size * c];
            let mut halves_out = vec![0.0f32; size * size * c];
            let rounds = 8 * copies;
            let timed = |f: &mut dyn FnMut(usize)| {
                let t = std::time::Instant::now();
                for r in 0..rounds {
                    f(r % copies);
                }
                t.elapsed().as_secs_f64() / rounds as f64
            };
            let one = timed(&mut |i| {
                conv(image, win, (0, size), &full[i], None, &mut out);
            });
            let half = size.div_ceil(2);
            let rows = timed(&mut |i| {
                let (top, bottom) = out.split_at_mut(half * size * c);
                rayon::join(
                    || conv(image, win, (0, half), &full[i], None, top),
                    || conv(image, win, (half, size), &full[i], None, bottom),
                );
            });
            let cols = timed(&mut |i| {
                let (left, right) = halves_out.split_at_mut(size * size * c / 2);
                let [a, b] = &halves[i];
                rayon::join(
                    || conv(image, win, (0, size), a, None, left),
                    || conv(image, win, (0, size), b, None, right),
                );
            });
            let flop = 2.0 * (size * size * k * c) as f64;
            let g = |s: f64| flop / s / 1e9;
            eprintln!(
                "{isa:?} 3x3 conv {size}x{size}x{c}, weights cold ({copies} copies of {:.1} MB): \
                 1 thread {:.1} GFLOP/s ({:.3} ms); rows halved {:.1} ({:.2}x); output \
                 channels halved {:.1} ({:.2}x)",
                (4 * k * c) as f64 / 1e6,
                g(one),
                one * 1e3,
                g(rows),
                one / rows,
                g(cols),
                one / cols
            );
        }
    }

    /// `cargo test --release -p infer --lib -- --ignored gflops --nocapture`: one core's
    /// throughput on the ResNet-18 shapes at 240x240 (im2col rows × weights), best of 30
    /// calls, these kernels against the `gemm` crate on the same operands (row-major, one
    /// thread). No assertion: a measurement.
    #[test]
    #[ignore]
    fn gflops() {
        for (m, k, n) in [
            (14400, 147, 64),
            (3600, 576, 64),
            (900, 1152, 128),
            (225, 2304, 256),
            (64, 4608, 512),
            // In L1 and L2: the kernels' own ceiling.
            (96, 128, 64),
        ] {
            let a = vec![0.5f32; m * k];
            let b = vec![0.25f32; k * n];
            for isa in [Isa::Avx512, Isa::Avx2] {
                let packed = Packed::new(isa, &b, k, n);
                let mut c = vec![0.0f32; m * packed.np];
                if !gemm(m, &a, &packed, &mut c) {
                    continue;
                }
                let reps = if m * k < 20_000 { 2000 } else { 30 };
                let flop = 2.0 * (m * k * n) as f64;
                let best = |f: &mut dyn FnMut()| flop / best_of(reps, f) / 1e9;
                let ours = best(&mut || {
                    gemm(m, &a, &packed, &mut c);
                });
                let mut d = vec![0.0f32; m * n];
                // SAFETY: a is m × k, b k × n, d m × n, all row-major and as long as that.
                let theirs = best(&mut || unsafe {
                    ::gemm::gemm(
                        m,
                        n,
                        k,
                        d.as_mut_ptr(),
                        1,
                        n as isize,
                        false,
                        a.as_ptr(),
                        1,
                        k as isize,
                        b.as_ptr(),
                        1,
                        n as isize,
                        0.0,
                        1.0,
                        false,
                        false,
                        false,
                        ::gemm::Parallelism::None,
                    )
                });
                eprintln!(
                    "{isa:?} m{m} k{k} n{n}: {ours:.1} GFLOP/s; gemm crate, its own ISA \
                     choice: {theirs:.1} GFLOP/s"
                );
            }
        }
        // The ceiling of both cores at once: the L1-resident shape on two threads.
        for isa in [Isa::Avx512, Isa::Avx2] {
            let (m, k, n) = (96, 128, 64);
            let (a, b) = (vec![0.5f32; m * k], vec![0.25f32; k * n]);
            let packed = Packed::new(isa, &b, k, n);
            if !isa.available() {
                continue;
            }
            let reps = 20_000;
            let t = std::time::Instant::now();
            std::thread::scope(|scope| {
                for _ in 0..2 {
                    scope.spawn(|| {
                        let mut c = vec![0.0f32; m * packed.np];
                        for _ in 0..reps {
                            gemm(m, &a, &packed, &mut c);
                        }
                    });
                }
            });
            let flop = 2.0 * 2.0 * f64::from(reps) * (m * k * n) as f64;
            let gflops = flop / t.elapsed().as_secs_f64() / 1e9;
            eprintln!("{isa:?} two threads, L1-resident m{m} k{k} n{n}: {gflops:.1} GFLOP/s");
        }
        // The stem as the network runs it: 7x7 stride 2 over the padded 240x240 image, 1
        // or 3 channels, its 7 window rows of 7·c values read in place.
        for c in [1, 3] {
            let (wp, wo) = (246, 120);
            let x = vec![0.5f32; wp * wp * c];
            let b = vec![0.25f32; 49 * c * 64];
            let image = Image { data: &x, w: wp, c };
            let win = Window {
                kernel: 7,
                stride: 2,
                wo,
            };
            for isa in [Isa::Avx512, Isa::Avx2] {
                let packed = Packed::new(isa, &b, 49 * c, 64);
                let mut out = vec![0.0f32; wo * wo * packed.np];
                if !conv(image, win, (0, wo), &packed, None, &mut out) {
                    continue;
                }
                let s = best_of(30, &mut || {
                    conv(image, win, (0, wo), &packed, None, &mut out);
                });
                let gflops = 2.0 * (wo * wo * 49 * c * 64) as f64 / s / 1e9;
                eprintln!(
                    "{isa:?} 7x7/2 stem conv {wo}x{wo}x64 from {c} channel(s), in place: \
                     {gflops:.1} GFLOP/s ({:.2} ms)",
                    s * 1e3
                );
            }
        }
        // The same layers as the network runs them: 3x3 stride 1, patches read in place.
        for (size, c) in [(60, 64), (30, 128), (15, 256), (8, 512)] {
            let wp = size + 2;
            let x = vec![0.5f32; wp * wp * c];
            let b = vec![0.25f32; 9 * c * c];
            let image = Image { data: &x, w: wp, c };
            let win = Window {
                kernel: 3,
                stride: 1,
                wo: size,
            };
            for isa in [Isa::Avx512, Isa::Avx2] {
                let packed = Packed::new(isa, &b, 9 * c, c);
                let mut out = vec![0.0f32; size * size * packed.np];
                if !conv(image, win, (0, size), &packed, None, &mut out) {
                    continue;
                }
                let s = best_of(30, &mut || {
                    conv(image, win, (0, size), &packed, None, &mut out);
                });
                // Its output rows halved over two threads of rayon's pool, as
                // `Conv::forward` splits them.
                let half = size.div_ceil(2);
                let (top, bottom) = out.split_at_mut(half * size * packed.np);
                let s2 = best_of(30, &mut || {
                    rayon::join(
                        || conv(image, win, (0, half), &packed, None, &mut *top),
                        || conv(image, win, (half, size), &packed, None, &mut *bottom),
                    );
                });
                let flop = 2.0 * (size * size * 9 * c * c) as f64;
                eprintln!(
                    "{isa:?} 3x3 conv {size}x{size}x{c}, in place: {:.1} GFLOP/s; rows halved \
                     over 2 threads {:.1} GFLOP/s ({:.2}x)",
                    flop / s / 1e9,
                    flop / s2 / 1e9,
                    s / s2
                );
            }
        }
    }
}
