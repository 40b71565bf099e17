//! 3x3, stride-1 convolutions by Winograd's minimal filtering F(2x2, 3x3) (Lavin & Gray,
//! "Fast Algorithms for Convolutional Neural Networks", 2016), on the f32 GEMM of
//! [`simd`](super::simd).
//!
//! Each 2x2 block of output pixels (a *tile*) is `Aᵀ [ (G g Gᵀ) ⊙ (Bᵀ d B) ] A`, with `d` the
//! 4x4 input patch under it and `g` the 3x3 filter: 16 multiplies per tile, input channel and
//! output channel where the direct convolution does 36, so 2.25x fewer multiply-adds. Summed
//! over the input channels, the products become 16 independent matrix products, one per
//! position `p` of the 4x4 transformed tile: `M_p[tiles × cout] = V_p[tiles × cin] ·
//! U_p[cin × cout]`, run on the same packed micro-kernels as the direct convolution. The
//! filters' transforms `U_p` are computed and packed once, when the model is built
//! ([`Winograd::new`]); per frame, a block of tiles has its inputs transformed (`V`, adds
//! only), multiplied, and transformed back (`Aᵀ M A`, adds only) with the bias, residual and
//! ReLU applied as the outputs are stored.
//!
//! Numerics: the transforms' coefficients are 0, ±1 and ±½, so the values differ from the
//! direct sum only in rounding (a few ulps of the inputs' magnitude; the tests compare both).
//! The filters grow from 9 to 16 values; where they outweigh the output (stage 4 at 240x240,
//! 16 tiles), threads share out the output channels ([`Winograd::split_channels`]), each
//! reading only its part of them.
#![allow(unsafe_code)]

use super::simd::{self, Epilogue, Image, Isa, Packed, Window};

/// One cache line of floats.
const SKEW: usize = 16;

/// Floats of one block's `V` and `M` together: 1.5 MiB. More than a Zen 3 core's 512 KiB of
/// L2, but faster than 0.375 and 0.75 MiB in `winograd_probe` (every block reads all of the
/// transformed filters once, and each of the 16 products is longer); 3 MiB was slower.
const BLOCK_FLOATS: usize = 384 * 1024;

/// A 3x3 convolution's filters in the Winograd domain: for each of the 16 positions, the
/// `cin × cout` matrix `U_p` packed for the GEMM.
#[derive(Debug, Clone)]
pub(crate) struct Winograd {
    u: Vec<Packed>,
    cin: usize,
    cout: usize,
}

/// `G x Gᵀ` on the rows of a 3-value column: the 4 values of `G x` for `G = [1 0 0; ½ ½ ½;
/// ½ −½ ½; 0 0 1]`.
fn g3(x: [f32; 3]) -> [f32; 4] {
    [
        x[0],
        0.5 * (x[0] + x[1] + x[2]),
        0.5 * (x[0] - x[1] + x[2]),
        x[2],
    ]
}

impl Winograd {
    /// Positions of a transformed tile.
    const POSITIONS: usize = 16;

    /// From the folded weights `[(ky·3 + kx)·cin + c][cout]` (the direct kernels' row order).
    pub(crate) fn new(isa: Isa, weights: &[f32], cin: usize, cout: usize) -> Winograd {
        let mut u = vec![vec![0.0f32; cin * cout]; Self::POSITIONS];
        for c in 0..cin {
            for o in 0..cout {
                let g = |ky: usize, kx: usize| weights[((ky * 3 + kx) * cin + c) * cout + o];
                // G g: each of g's 3 columns through G, then each of the 4 rows through G.
                let cols: [[f32; 4]; 3] =
                    std::array::from_fn(|kx| g3([g(0, kx), g(1, kx), g(2, kx)]));
                for i in 0..4 {
                    let row = g3([cols[0][i], cols[1][i], cols[2][i]]);
                    for (j, &v) in row.iter().enumerate() {
                        u[i * 4 + j][c * cout + o] = v;
                    }
                }
            }
        }
        Winograd {
            u: u.iter().map(|m| Packed::new(isa, m, cin, cout)).collect(),
            cin,
            cout,
        }
    }

    /// The GEMMs' instruction set.
    fn isa(&self) -> Isa {
        self.u[0].isa
    }

    /// Tiles of one block: as many as keep its `V` and `M` within [`BLOCK_FLOATS`], at
    /// least one register tile's worth.
    fn block_tiles(&self) -> usize {
        let np = self.u[0].np;
        (BLOCK_FLOATS / (Self::POSITIONS * (self.cin + np))).max(6)
    }

    /// Floats from one position's `V` (or `M`) to the next, for blocks of `nt` tiles of
    /// `width` values: one cache line more than they hold, so that the 16 positions a tile's
    /// transform reads or writes do not all fall in one set of L1 (as they would be when
    /// `nt · width` floats are a multiple of 4 KiB: 48 tiles of 64 channels, 12 KiB, ran the
    /// transforms several times slower).
    fn skewed(nt: usize, width: usize) -> usize {
        nt * width + SKEW
    }

    /// Floats of `buf` one call of [`Winograd::run`] uses.
    fn buffer_len(&self) -> usize {
        let block = self.block_tiles();
        self.v_len(block) + self.m_len(block)
    }

    /// Floats of the transformed inputs `V` of `nt` tiles.
    fn v_len(&self, nt: usize) -> usize {
        Self::POSITIONS * Self::skewed(nt, self.cin)
    }

    /// Floats of the products `M` of `nt` tiles.
    fn m_len(&self, nt: usize) -> usize {
        Self::POSITIONS * Self::skewed(nt, self.u[0].np)
    }

    /// The whole convolution for `tiles` (whole tile rows of the output), into `out`
    /// (output rows from `y0`, `cout` values a pixel), through `epilogue` (its residual laid
    /// out as `out`), in blocks of [`BLOCK_FLOATS`] of `V` and `M` in `buf`. `x` is the input
    /// with a zero border of one pixel above and left and of one or two (odd sizes) below and
    /// right, `2·⌈w/2⌉ + 2` pixels wide. Returns `false`, writing nothing, when the CPU lacks
    /// the instruction set or a slice is shorter than the shapes say.
    pub(crate) fn run(
        &self,
        x: Image<'_>,
        tiles: Tiles,
        (epilogue, y0): (Epilogue<'_>, usize),
        buf: &mut Vec<f32>,
        out: &mut [f32],
    ) -> bool {
        if !self.reads(x, tiles) || !self.writes(tiles, epilogue, y0, out.len()) {
            return false;
        }
        let (channels, ptr) = ((0, self.cout), out.as_mut_ptr());
        let mut outputs = |block, m: &[f32]| {
            // SAFETY: `writes` holds for `out` (checked above), which this call borrows
            // mutably.
            unsafe { self.outputs_unchecked(block, m, (epilogue, y0), channels, ptr) };
        };
        // SAFETY: `reads` holds (checked above).
        unsafe { self.blocks(x, tiles, (0, self.u[0].panels()), buf, &mut outputs) }
    }

    /// `M_p = V_p · U_p` for the 16 positions of `nt` tiles, in the columns of `panels`
    /// only: `v` their `V`, `m` their `M` (laid out as in [`Winograd::v_len`] and
    /// [`Winograd::m_len`]).
    fn products(&self, nt: usize, panels: (usize, usize), v: &[f32], m: &mut [f32]) -> bool {
        let (cin, np) = (self.cin, self.u[0].np);
        let (vs, ms) = (Self::skewed(nt, cin), Self::skewed(nt, np));
        if v.len() < Self::POSITIONS * vs || m.len() < Self::POSITIONS * ms {
            return false;
        }
        for (p, u) in self.u.iter().enumerate() {
            let a = Image {
                data: &v[p * vs..p * vs + nt * cin],
                w: nt,
                c: cin,
            };
            let win = Window {
                kernel: 1,
                stride: 1,
                wo: nt,
            };
            let dst = simd::columns(&mut m[p * ms..p * ms + nt * np], panels);
            if !simd::conv_columns(a, win, (0, 1), u, None, dst) {
                return false;
            }
        }
        true
    }

    /// Whether the CPU runs the kernels and every tile's 4x4 patch lies inside `x`.
    fn reads(&self, x: Image<'_>, tiles: Tiles) -> bool {
        let tw = tiles.w.div_ceil(2);
        let last_row = tiles.rows().1;
        // The transforms run on AVX2 whatever the products' instruction set (every AVX-512
        // CPU has it; checked all the same).
        self.isa().available()
            && Isa::Avx2.available()
            && x.c == self.cin
            && x.w == 2 * tw + 2
            && tiles.first + tiles.count <= tiles.h.div_ceil(2) * tw
            && x.data.len() >= (2 * last_row + 2) * x.w * x.c
    }

    /// Whether the pixels of `tiles` inside the output lie in `out` (`len` values of rows from
    /// `y0`), as the residual's, and the bias covers the channels.
    fn writes(&self, tiles: Tiles, e: Epilogue<'_>, y0: usize, len: usize) -> bool {
        let (ty0, ty1) = tiles.rows();
        let pixels = ((2 * ty1).min(tiles.h).saturating_sub(y0)) * tiles.w;
        2 * ty0 >= y0
            && len >= pixels * self.cout
            && e.bias.len() >= self.cout
            && e.residual.is_none_or(|r| r.len() >= pixels * self.cout)
    }

    /// # Safety
    /// [`Winograd::reads`] holds for `x` and `tiles`, and `v` holds `v_len(tiles.count)`
    /// values.
    unsafe fn inputs_unchecked(&self, x: Image<'_>, tiles: Tiles, v: &mut [f32]) {
        let vs = Self::skewed(tiles.count, self.cin);
        // SAFETY: the caller's guarantees.
        unsafe { input_transform(x, (tiles.count, vs), &|i| tiles.at(i), v) };
    }

    /// # Safety
    /// [`Winograd::writes`] holds for `out_len` values from `out`, `m` holds
    /// `m_len(tiles.count)` values, and no other thread accesses channels `channels` of
    /// those rows meanwhile.
    unsafe fn outputs_unchecked(
        &self,
        tiles: Tiles,
        m: &[f32],
        (epilogue, y0): (Epilogue<'_>, usize),
        channels: (usize, usize),
        out: *mut f32,
    ) {
        let np = self.u[0].np;
        let ms = Self::skewed(tiles.count, np);
        let geometry = Output {
            h: tiles.h,
            w: tiles.w,
            y0,
            cout: self.cout,
            np,
        };
        // SAFETY: the caller's guarantees; the instruction set was checked with `reads`.
        unsafe {
            output_transform(
                m,
                (tiles.count, ms),
                &|i| tiles.at(i),
                geometry,
                epilogue,
                channels,
                out,
            )
        };
    }

    /// `out` (the layer's output, rows of `cout` values) cut into `parts` runs of whole
    /// panels of its output channels, for threads that each run [`Winograd::run_channels`]
    /// on one: each then reads only its share of the transformed filters. `None` where the
    /// panels are wider than the channels (`cout` not a multiple of the lanes).
    pub(crate) fn split_channels<'a>(
        &self,
        out: &'a mut [f32],
        parts: usize,
    ) -> Option<Vec<Channels<'a>>> {
        let (u, n) = (&self.u[0], self.cout);
        if u.np != n {
            return None;
        }
        let (ptr, len) = (out.as_mut_ptr(), out.len());
        let (panels, width) = (u.panels(), n / u.panels().max(1));
        let parts = parts.clamp(1, panels.max(1));
        Some(
            (0..parts)
                .map(|i| {
                    let (p0, p1) = (i * panels / parts, (i + 1) * panels / parts);
                    Channels {
                        ptr,
                        len,
                        panels: (p0, p1),
                        channels: (p0 * width, p1 * width),
                        _rows: std::marker::PhantomData,
                    }
                })
                .collect(),
        )
    }

    /// [`Winograd::run`] for one part of [`Winograd::split_channels`]: every tile's inputs
    /// (the same on every part), the products and outputs of the part's channels only.
    pub(crate) fn run_channels(
        &self,
        x: Image<'_>,
        tiles: Tiles,
        part: Channels<'_>,
        (epilogue, y0): (Epilogue<'_>, usize),
        buf: &mut Vec<f32>,
    ) -> bool {
        if !self.reads(x, tiles)
            || !self.writes(tiles, epilogue, y0, part.len)
            || part.panels.1 > self.u[0].panels()
        {
            return false;
        }
        let mut outputs = |block, m: &[f32]| {
            // SAFETY: `writes` holds for the part's rows (checked above), and the parts of
            // one split write disjoint channels of them.
            unsafe { self.outputs_unchecked(block, m, (epilogue, y0), part.channels, part.ptr) };
        };
        // SAFETY: `reads` holds (checked above).
        unsafe { self.blocks(x, tiles, part.panels, buf, &mut outputs) }
    }

    /// Each block of `tiles`: its inputs transformed, multiplied (the products of `panels`
    /// only), and handed with its `M` to `outputs`.
    ///
    /// # Safety
    /// [`Winograd::reads`] holds for `x` and `tiles`.
    unsafe fn blocks(
        &self,
        x: Image<'_>,
        tiles: Tiles,
        panels: (usize, usize),
        buf: &mut Vec<f32>,
        outputs: &mut dyn FnMut(Tiles, &[f32]),
    ) -> bool {
        let block = self.block_tiles();
        buf.resize(self.buffer_len(), 0.0);
        let (v, m) = buf.split_at_mut(self.v_len(block));
        let mut first = 0;
        while first < tiles.count {
            let part = Tiles {
                first: tiles.first + first,
                count: block.min(tiles.count - first),
                ..tiles
            };
            // SAFETY: `reads` holds for all of `tiles` (the caller's guarantee), so for each
            // block of them; `v` holds `v_len(block)` values.
            unsafe { self.inputs_unchecked(x, part, v) };
            if !self.products(part.count, panels, v, m) {
                return false;
            }
            outputs(part, m);
            first += part.count;
        }
        true
    }
}

/// One thread's share of a layer's output channels ([`Winograd::split_channels`]): the
/// output rows' pointer, the panels of the filters and the channels it computes.
#[derive(Debug)]
pub(crate) struct Channels<'a> {
    ptr: *mut f32,
    len: usize,
    panels: (usize, usize),
    channels: (usize, usize),
    _rows: std::marker::PhantomData<&'a mut [f32]>,
}

// SAFETY: the parts of one split write disjoint channels of the rows they borrow mutably
// together (and `run_channels` writes nothing else), so moving one to another thread cannot
// race with its siblings.
unsafe impl Send for Channels<'_> {}

/// A run of the tiles of an `h × w` output, in row-major order over its `⌈h/2⌉ × ⌈w/2⌉`
/// grid of 2x2 tiles: `first .. first + count`.
#[derive(Debug, Clone, Copy)]
pub(crate) struct Tiles {
    pub h: usize,
    pub w: usize,
    pub first: usize,
    pub count: usize,
}

impl Tiles {
    /// The tiles of tile rows `ty0..ty1`.
    pub(crate) fn rows_of(h: usize, w: usize, (ty0, ty1): (usize, usize)) -> Tiles {
        let tw = w.div_ceil(2);
        Tiles {
            h,
            w,
            first: ty0 * tw,
            count: ty1.saturating_sub(ty0) * tw,
        }
    }

    /// Row and column of the `i`-th tile.
    fn at(&self, i: usize) -> (usize, usize) {
        let tw = self.w.div_ceil(2).max(1);
        ((self.first + i) / tw, (self.first + i) % tw)
    }

    /// The first tile row and one past the last that the run touches.
    fn rows(&self) -> (usize, usize) {
        let tw = self.w.div_ceil(2).max(1);
        if self.count == 0 {
            return (self.first / tw, self.first / tw);
        }
        (self.first / tw, (self.first + self.count - 1) / tw + 1)
    }
}

/// Where [`output_transform`] stores: an `h × w` output whose rows from `y0` on are `out`.
#[derive(Clone, Copy)]
struct Output {
    h: usize,
    w: usize,
    y0: usize,
    cout: usize,
    np: usize,
}

/// `V_p[t] = (Bᵀ d B)_p` for the block's `nt` tiles (`at(t)` the tile's row and column), `d`
/// the 4x4 input patch at pixel `(2·ty, 2·tx)` of the padded `x`; `v` is `16 × nt × cin`.
/// Eight channels at a time on AVX2 (the transforms are adds only and bound by memory, so
/// AVX-512 CPUs run the same code), the rest one by one.
///
/// # Safety
/// The CPU runs AVX2 (AVX-512F CPUs do); every tile's 4x4 patch lies inside `x`, and
/// `v` holds `16 · nt · x.c` values.
unsafe fn input_transform(
    x: Image<'_>,
    (nt, stride): (usize, usize),
    at: &dyn Fn(usize) -> (usize, usize),
    v: &mut [f32],
) {
    let (c, row) = (x.c, x.w * x.c);
    let vector = if cfg!(target_arch = "x86_64") {
        c / 8 * 8
    } else {
        0
    };
    for t in 0..nt {
        let (ty, tx) = at(t);
        let base = 2 * ty * row + 2 * tx * c;
        #[cfg(target_arch = "x86_64")]
        // SAFETY: the caller guarantees the ISA and the extents.
        unsafe {
            avx2::input_tile(
                x.data.as_ptr().add(base),
                row,
                c,
                vector,
                v.as_mut_ptr().add(t * c),
                stride,
            );
        }
        for ch in vector..c {
            let d = |i: usize, j: usize| x.data[base + i * row + j * c + ch];
            let mut s = [[0.0f32; 4]; 4];
            #[allow(
                clippy::needless_range_loop,
                reason = "column j of the 4x4 tile, as the formula reads"
            )]
            for j in 0..4 {
                let col = [d(0, j), d(1, j), d(2, j), d(3, j)];
                s[0][j] = col[0] - col[2];
                s[1][j] = col[1] + col[2];
                s[2][j] = col[2] - col[1];
                s[3][j] = col[1] - col[3];
            }
            for (i, r) in s.iter().enumerate() {
                let out = [r[0] - r[2], r[1] + r[2], r[2] - r[1], r[1] - r[3]];
                for (j, value) in out.into_iter().enumerate() {
                    v[(i * 4 + j) * stride + t * c + ch] = value;
                }
            }
        }
    }
}

/// `Y = Aᵀ M A` for the block's tiles (`m` is `16 × nt × np`), each of its 4 pixels inside
/// the output stored as `relu?(Y + bias + residual?)`, for channels `c0..c1`; eight
/// channels at a time as above.
///
/// # Safety
/// The CPU runs AVX2; `m` holds `16 · nt · np` values, `out` (and the residual) every
/// pixel of the tiles inside the output, `cout` values each, and the bias `cout` values;
/// `c0 ≤ c1 ≤ cout`, and no other thread accesses channels `c0..c1` of `out` meanwhile.
#[allow(clippy::too_many_arguments)]
unsafe fn output_transform(
    m: &[f32],
    (nt, stride): (usize, usize),
    at: &dyn Fn(usize) -> (usize, usize),
    g: Output,
    e: Epilogue<'_>,
    (c0, c1): (usize, usize),
    out: *mut f32,
) {
    let (n, np) = (g.cout, g.np);
    let vector = if cfg!(target_arch = "x86_64") {
        (c1 - c0) / 8 * 8
    } else {
        0
    };
    for t in 0..nt {
        let (ty, tx) = at(t);
        // The tile's pixels inside the output, as offsets into `out` (rows from `y0`); a
        // pixel past the edge has none.
        let inside = |q: usize| 2 * ty + q / 2 < g.h && 2 * tx + q % 2 < g.w;
        let offset = |q: usize| ((2 * ty + q / 2 - g.y0) * g.w + 2 * tx + q % 2) * n;
        let pixels: [Option<usize>; 4] = std::array::from_fn(|q| inside(q).then(|| offset(q)));
        #[cfg(target_arch = "x86_64")]
        // SAFETY: the caller guarantees the ISA and the extents.
        unsafe {
            avx2::output_tile(
                m.as_ptr().add(t * np + c0),
                stride,
                vector,
                pixels,
                out.add(c0),
                e.bias.as_ptr().add(c0),
                e.residual.map_or(std::ptr::null(), |r| r.as_ptr().add(c0)),
                e.relu,
            );
        }
        for o in c0 + vector..c1 {
            let mm = |p: usize| m[p * stride + t * np + o];
            let mut s = [[0.0f32; 4]; 2];
            #[allow(
                clippy::needless_range_loop,
                reason = "column j of the 4x4 tile, as the formula reads"
            )]
            for j in 0..4 {
                let col = [mm(j), mm(4 + j), mm(8 + j), mm(12 + j)];
                s[0][j] = col[0] + col[1] + col[2];
                s[1][j] = col[1] - col[2] - col[3];
            }
            for (q, px) in pixels.iter().enumerate() {
                if let Some(at) = *px {
                    let r = s[q / 2];
                    let y = if q % 2 == 0 {
                        r[0] + r[1] + r[2]
                    } else {
                        r[1] - r[2] - r[3]
                    };
                    let mut value = y + e.bias[o];
                    if let Some(res) = e.residual {
                        value += res[at + o];
                    }
                    if e.relu {
                        value = value.max(0.0);
                    }
                    // SAFETY: inside `out` (the caller's guarantee).
                    unsafe { *out.add(at + o) = value };
                }
            }
        }
    }
}

/// The transforms' eight-channel steps.
#[cfg(target_arch = "x86_64")]
mod avx2 {
    use std::arch::x86_64::*;

    /// One tile's input transform for channels `0..vector` (a multiple of 8): `d` the
    /// patch's top-left value, rows `row` apart and pixels `c` apart; `v` the tile's first
    /// value of position 0, positions `stride` apart.
    ///
    /// # Safety
    /// The CPU runs AVX2; `d` addresses the 4x4 patch's `vector` channels, `v` 16 positions.
    #[target_feature(enable = "avx2,fma")]
    pub(super) unsafe fn input_tile(
        d: *const f32,
        row: usize,
        c: usize,
        vector: usize,
        v: *mut f32,
        stride: usize,
    ) {
        // SAFETY (every access): inside the ranges the caller guarantees.
        unsafe {
            for ch in (0..vector).step_by(8) {
                let mut s = [[_mm256_setzero_ps(); 4]; 4];
                #[allow(
                    clippy::needless_range_loop,
                    reason = "column j of the 4x4 tile, as the formula reads"
                )]
                for j in 0..4 {
                    let at = |i: usize| d.add(i * row + j * c + ch);
                    let (d0, d1, d2, d3) = (
                        _mm256_loadu_ps(at(0)),
                        _mm256_loadu_ps(at(1)),
                        _mm256_loadu_ps(at(2)),
                        _mm256_loadu_ps(at(3)),
                    );
                    s[0][j] = _mm256_sub_ps(d0, d2);
                    s[1][j] = _mm256_add_ps(d1, d2);
                    s[2][j] = _mm256_sub_ps(d2, d1);
                    s[3][j] = _mm256_sub_ps(d1, d3);
                }
                for (i, r) in s.iter().enumerate() {
                    let out = [
                        _mm256_sub_ps(r[0], r[2]),
                        _mm256_add_ps(r[1], r[2]),
                        _mm256_sub_ps(r[2], r[1]),
                        _mm256_sub_ps(r[1], r[3]),
                    ];
                    for (j, value) in out.into_iter().enumerate() {
                        _mm256_storeu_ps(v.add((i * 4 + j) * stride + ch), value);
                    }
                }
            }
        }
    }

    /// One tile's output transform and epilogue for channels `0..vector` (a multiple of
    /// 8): `m` the tile's first product of position 0, positions `stride` apart; `pixels`
    /// the offsets of its 4 output pixels in `out` (and the residual), `None` past the edge.
    ///
    /// # Safety
    /// The CPU runs AVX2; `m` addresses 16 positions of `vector` values, `out`, the
    /// residual (unless null) and the bias `vector` values at each offset.
    #[target_feature(enable = "avx2,fma")]
    #[allow(clippy::too_many_arguments)]
    pub(super) unsafe fn output_tile(
        m: *const f32,
        stride: usize,
        vector: usize,
        pixels: [Option<usize>; 4],
        out: *mut f32,
        bias: *const f32,
        residual: *const f32,
        relu: bool,
    ) {
        // SAFETY (every access): inside the ranges the caller guarantees.
        unsafe {
            let zero = _mm256_setzero_ps();
            for o in (0..vector).step_by(8) {
                let mut s = [[zero; 4]; 2];
                #[allow(
                    clippy::needless_range_loop,
                    reason = "column j of the 4x4 tile, as the formula reads"
                )]
                for j in 0..4 {
                    let at = |i: usize| m.add((i * 4 + j) * stride + o);
                    let (m0, m1, m2, m3) = (
                        _mm256_loadu_ps(at(0)),
                        _mm256_loadu_ps(at(1)),
                        _mm256_loadu_ps(at(2)),
                        _mm256_loadu_ps(at(3)),
                    );
                    s[0][j] = _mm256_add_ps(_mm256_add_ps(m0, m1), m2);
                    s[1][j] = _mm256_sub_ps(_mm256_sub_ps(m1, m2), m3);
                }
                let b = _mm256_loadu_ps(bias.add(o));
                for (q, px) in pixels.iter().enumerate() {
                    let Some(at) = *px else { continue };
                    let r = s[q / 2];
                    let mut y = if q % 2 == 0 {
                        _mm256_add_ps(_mm256_add_ps(r[0], r[1]), r[2])
                    } else {
                        _mm256_sub_ps(_mm256_sub_ps(r[1], r[2]), r[3])
                    };
                    y = _mm256_add_ps(y, b);
                    if !residual.is_null() {
                        y = _mm256_add_ps(y, _mm256_loadu_ps(residual.add(at + o)));
                    }
                    if relu {
                        y = _mm256_max_ps(y, zero);
                    }
                    _mm256_storeu_ps(out.add(at + o), y);
                }
            }
        }
    }
}
