//! 3x3, stride-1 convolutions by Winograd's minimal filtering F(m x m, 3x3) (Lavin & Gray,
//! "Fast Algorithms for Convolutional Neural Networks", 2016), on the f32 GEMM of
//! [`simd`](super::simd), for tiles of `m` = 2 or 4 ([`Form`]).
//!
//! Each `m x m` block of output pixels (a *tile*) is `Aᵀ [ (G g Gᵀ) ⊙ (Bᵀ d B) ] A`, with `d`
//! the `(m + 2)²` input patch under it and `g` the 3x3 filter: `(m + 2)²` multiplies per tile,
//! input channel and output channel where the direct convolution does `9 m²` — 2.25x fewer
//! for F(2x2, 3x3), 4x fewer for F(4x4, 3x3). Summed over the input channels, the products
//! become `(m + 2)²` independent matrix products, one per position `p` of the transformed
//! tile: `M_p[tiles × cout] = V_p[tiles × cin] · U_p[cin × cout]`, run on the same packed
//! micro-kernels as the direct convolution. The filters' transforms `U_p` are computed and
//! packed once, when the model is built ([`Winograd::new`]), or, where a layer has few tiles
//! for its channels, again as the products read them, from the direct weights
//! ([`Winograd::streams`]); per frame, a block of tiles has its inputs transformed (`V`),
//! multiplied, and transformed back (`Aᵀ M A`) with the bias, residual and ReLU applied as
//! the outputs are stored.
//!
//! Numerics: F2's transforms have coefficients 0, ±1 and ±½, F4's up to 8 and 1/24, so the
//! values differ from the direct sum only in rounding, F4's a few times more (up to 2.4e-6
//! of the outputs' size against 4.1e-7 in the tests, which compare all three). The filters grow
//! from 9 to 16 or 36 values; where they stream, threads share out the output channels
//! ([`Winograd::split_channels`]), each transforming only its part of them.
#![allow(unsafe_code)]

use super::simd::{self, Epilogue, Image, Isa, Packed};

/// One cache line of floats.
const SKEW: usize = 16;

/// Floats of one block's `V` and `M` together: 1.5 MiB. More than a Zen 3 core's 512 KiB of
/// L2, but faster than 0.375 and 0.75 MiB in `winograd_probe` (every block reads all of the
/// transformed filters once, and each of the 16 products is longer); 3 MiB was slower.
const BLOCK_FLOATS: usize = 384 * 1024;

/// A 3x3 convolution's filters in the Winograd domain: for each of the 16 or 36 positions,
/// the `cin × cout` matrix `U_p` packed for the GEMM (or none, [`Winograd::streams`]).
#[derive(Debug, Clone)]
pub(crate) struct Winograd {
    form: Form,
    /// The transformed filters, one packed `cin × cout` matrix per position; empty when
    /// they are transformed as the products read them ([`Winograd::streams`]).
    u: Vec<Packed>,
    isa: Isa,
    cin: usize,
    cout: usize,
    /// The output's row stride (`cout` rounded up to the lanes) and the panels' width, as
    /// the direct weights have them.
    np: usize,
    nr: usize,
}

/// Floats of the block of transformed filters that [`Winograd::streams`]'s products read:
/// `positions × kc × nr`, 512 KiB, all of a 512-channel input by F(2x2, 3x3) on AVX2, so that
/// the products make one pass over their rows. One 8x8x512 F2 layer on one thread (AVX2, two
/// rounds; the block size set by a switch not in the tree, the layer timed as
/// `streamed_layer_probe` times it): 2.24-2.26 ms at 512 KiB, 2.25-2.29 at 256, 2.43-2.46 at
/// 128, 2.51-2.55 at 64, 2.99-3.00 at 32.
const STREAM_FLOATS: usize = 128 * 1024;

/// The tile size: F(m x m, 3x3) computes `m x m` output pixels from a `(m + 2)²` patch with
/// `(m + 2)²` products per input and output channel pair, where the direct convolution does
/// `9 m²`.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub(crate) enum Form {
    /// F(2x2, 3x3): 16 products a tile, 2.25x fewer than direct; transforms of 0, ±1, ±½.
    F2,
    /// F(4x4, 3x3): 36 products a tile, 4x fewer; transforms up to 8 and 1/24 (points 0,
    /// ±1, ±2), so its rounding is a few times F2's.
    F4,
}

impl Form {
    /// Output pixels a tile is wide.
    pub(crate) const fn tile(self) -> usize {
        match self {
            Form::F2 => 2,
            Form::F4 => 4,
        }
    }

    /// Input pixels a patch is wide.
    const fn alpha(self) -> usize {
        self.tile() + 2
    }

    /// Products a tile (per channel pair): the positions of the transformed tile.
    pub(crate) const fn positions(self) -> usize {
        self.alpha() * self.alpha()
    }

    /// `G` (`alpha × 3`), which transforms a filter: `U = G g Gᵀ` (in f64, what the tests
    /// check the f32 transforms against).
    #[cfg(test)]
    fn g(self) -> &'static [[f64; 3]] {
        match self {
            Form::F2 => &[
                [1.0, 0.0, 0.0],
                [0.5, 0.5, 0.5],
                [0.5, -0.5, 0.5],
                [0.0, 0.0, 1.0],
            ],
            Form::F4 => &[
                [1.0 / 4.0, 0.0, 0.0],
                [-1.0 / 6.0, -1.0 / 6.0, -1.0 / 6.0],
                [-1.0 / 6.0, 1.0 / 6.0, -1.0 / 6.0],
                [1.0 / 24.0, 1.0 / 12.0, 1.0 / 6.0],
                [1.0 / 24.0, -1.0 / 12.0, 1.0 / 6.0],
                [0.0, 0.0, 1.0],
            ],
        }
    }

    /// `Bᵀ` (`alpha × alpha`), which transforms an input patch: `V = Bᵀ d B`.
    fn bt(self) -> &'static [[f32; 6]] {
        match self {
            Form::F2 => &[
                [1.0, 0.0, -1.0, 0.0, 0.0, 0.0],
                [0.0, 1.0, 1.0, 0.0, 0.0, 0.0],
                [0.0, -1.0, 1.0, 0.0, 0.0, 0.0],
                [0.0, 1.0, 0.0, -1.0, 0.0, 0.0],
            ],
            Form::F4 => &[
                [4.0, 0.0, -5.0, 0.0, 1.0, 0.0],
                [0.0, -4.0, -4.0, 1.0, 1.0, 0.0],
                [0.0, 4.0, -4.0, -1.0, 1.0, 0.0],
                [0.0, -2.0, -1.0, 2.0, 1.0, 0.0],
                [0.0, 2.0, -1.0, -2.0, 1.0, 0.0],
                [0.0, 4.0, 0.0, -5.0, 0.0, 1.0],
            ],
        }
    }

    /// `Aᵀ` (`tile × alpha`), which transforms the products back: `Y = Aᵀ M A`.
    fn at(self) -> &'static [[f32; 6]] {
        match self {
            Form::F2 => &[
                [1.0, 1.0, 1.0, 0.0, 0.0, 0.0],
                [0.0, 1.0, -1.0, -1.0, 0.0, 0.0],
            ],
            Form::F4 => &[
                [1.0, 1.0, 1.0, 1.0, 1.0, 0.0],
                [0.0, 1.0, -1.0, 2.0, -2.0, 0.0],
                [0.0, 1.0, 1.0, 4.0, 4.0, 0.0],
                [0.0, 1.0, -1.0, 8.0, -8.0, 1.0],
            ],
        }
    }
}

impl Winograd {
    /// From the direct convolution's packed weights `g` (rows `(ky·3 + kx)·cin + c`, as
    /// [`Packed::new`] lays them out): the transformed filters packed for the products, or,
    /// with `streams`, none — each product then transforms its block of them from `g` as it
    /// reads it (see [`Winograd::streams`]). `None` unless the CPU runs AVX2 (the transforms'
    /// instruction set, which every AVX-512 CPU has) and `g` is `9·cin` rows deep.
    pub(crate) fn new(
        g: &Packed,
        cin: usize,
        cout: usize,
        form: Form,
        streams: bool,
    ) -> Option<Winograd> {
        let (np, nr) = (g.np, g.nr());
        if !Isa::Avx2.available() || g.k != 9 * cin || cout > np || nr == 0 || !nr.is_multiple_of(8)
        {
            return None;
        }
        let positions = form.positions();
        let mut u = Vec::new();
        if !streams {
            let mut data = vec![vec![0.0f32; cin * np]; positions];
            let mut block = vec![0.0f32; positions * cin * nr];
            for panel in 0..np / nr {
                if !filter_transform(
                    form,
                    g.panel(panel),
                    (cin * nr, nr),
                    nr,
                    (0, cin),
                    (&mut block, cin * nr),
                ) {
                    return None;
                }
                for (p, d) in data.iter_mut().enumerate() {
                    d[panel * cin * nr..(panel + 1) * cin * nr]
                        .copy_from_slice(&block[p * cin * nr..(p + 1) * cin * nr]);
                }
            }
            for d in data {
                u.push(Packed::from_panels(g.isa, cin, np, nr, d)?);
            }
        }
        Some(Winograd {
            form,
            u,
            isa: g.isa,
            cin,
            cout,
            np,
            nr,
        })
    }

    /// Whether the filters are transformed as the products read them, a block of input
    /// channels of one panel at a time, from the direct weights: 9 values a channel pair come
    /// from memory instead of 16 (F2) or 36 (F4), and none are kept transformed, for the cost
    /// of transforming them again for every block of tiles — worth it where a layer has few
    /// tiles for its channels, all in one block (stages 3 and 4 at 240x240, 16 tiles each).
    /// The threads then share out the output channels, each transforming its own.
    pub(crate) fn streams(&self) -> bool {
        self.u.is_empty()
    }

    /// Its tile size.
    pub(crate) fn form(&self) -> Form {
        self.form
    }

    /// Tiles of one block: as many as keep its `V` and `M` within [`BLOCK_FLOATS`], at
    /// least one register tile's worth.
    fn block_tiles(&self) -> usize {
        Self::block_tiles_of(self.form, self.cin, self.np)
    }

    /// [`Winograd::block_tiles`] for a layer of `cin` inputs and `np` (padded) outputs.
    fn block_tiles_of(form: Form, cin: usize, np: usize) -> usize {
        (BLOCK_FLOATS / (form.positions() * (cin + np))).max(6)
    }

    /// Whether a call over `tiles` tiles of a layer of `cin` inputs and `np` (padded)
    /// outputs runs them as one block, so that streamed filters are transformed once a
    /// frame: a condition for streaming them.
    pub(crate) fn one_block(form: Form, (cin, np): (usize, usize), tiles: usize) -> bool {
        tiles <= Self::block_tiles_of(form, cin, np)
    }

    /// Input channels of one block of streamed filters: equal blocks, none past
    /// [`STREAM_FLOATS`].
    fn stream_depth(&self) -> usize {
        let most = (STREAM_FLOATS / (self.form.positions() * self.nr)).max(1);
        self.cin.div_ceil(self.cin.div_ceil(most).max(1))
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
        self.v_len(block) + self.m_len(block) + self.u_len()
    }

    /// Floats of one block of streamed filters (none when they are read transformed).
    fn u_len(&self) -> usize {
        if self.streams() {
            self.form.positions() * self.stream_stride()
        } else {
            0
        }
    }

    /// Floats from one position's block of streamed filters to the next: one cache line more
    /// than they hold, for the reason of [`Winograd::skewed`] (the 16 or 36 stores of one
    /// filter's transform otherwise fall in one set of L1).
    fn stream_stride(&self) -> usize {
        self.stream_depth() * self.nr + SKEW
    }

    /// Floats of the transformed inputs `V` of `nt` tiles.
    fn v_len(&self, nt: usize) -> usize {
        self.form.positions() * Self::skewed(nt, self.cin)
    }

    /// Floats of the products `M` of `nt` tiles.
    fn m_len(&self, nt: usize) -> usize {
        self.form.positions() * Self::skewed(nt, self.np)
    }

    /// The convolution for `tiles` (whole tile rows of the output) into `out`'s channels:
    /// the output rows from `y0` (`cout` values a pixel), of which this call computes and
    /// writes the channels of `out`'s panels only (all of them from [`Winograd::whole`], a
    /// share of them from [`Winograd::split_channels`], where each thread then reads only its
    /// share of the transformed filters; every tile's inputs are transformed either way).
    /// Through `epilogue` (its residual laid out as the rows), in blocks of [`BLOCK_FLOATS`]
    /// of `V` and `M` in `buf`. `x` is the input with a zero border of one pixel above and
    /// left and of one to three (partial tiles) below and right, `m·⌈w/m⌉ + 2` pixels wide.
    /// `g` is the direct weights the layer was built from, which streamed filters are
    /// transformed from. Returns `false`, writing nothing, when the CPU lacks the instruction
    /// set, `g` is not the weights' shape or a slice is shorter than the shapes say.
    pub(crate) fn run(
        &self,
        g: &Packed,
        x: Image<'_>,
        tiles: Tiles,
        (epilogue, y0): (Epilogue<'_>, usize),
        buf: &mut Vec<f32>,
        out: simd::Columns<'_>,
    ) -> bool {
        let (ptr, len) = out.rows();
        let (p0, p1) = out.panels();
        let panels = self.np / self.nr;
        let same = g.k == 9 * self.cin && g.np == self.np && g.nr() == self.nr;
        if !self.reads(x, tiles) || !self.writes(tiles, epilogue, y0, len) || p1 > panels || !same {
            return false;
        }
        // The panels' channels, the last panel's past `cout` (padding) left out.
        let width = self.nr;
        let channels = ((p0 * width).min(self.cout), (p1 * width).min(self.cout));
        let mut outputs = |block, m: &[f32]| {
            // SAFETY: `writes` holds for the rows (checked above), and the parts of one split
            // write disjoint channels of them.
            unsafe { self.outputs_unchecked(block, m, (epilogue, y0), channels, ptr) };
        };
        // SAFETY: `reads` holds (checked above).
        unsafe { self.blocks(g, x, tiles, (p0, p1), buf, &mut outputs) }
    }

    /// All of `out`'s channels, for one [`Winograd::run`].
    pub(crate) fn whole<'a>(&self, out: &'a mut [f32]) -> simd::Columns<'a> {
        simd::columns(out, (0, self.np / self.nr))
    }

    /// `out` (the layer's output) cut into `parts` runs of whole panels of the output
    /// channels, one [`Winograd::run`] each.
    pub(crate) fn split_channels<'a>(
        &self,
        out: &'a mut [f32],
        parts: usize,
    ) -> Vec<simd::Columns<'a>> {
        simd::split_columns(out, self.np / self.nr, parts)
    }

    /// `M_p = V_p · U_p` for the positions of `nt` tiles, in the columns of `panels`
    /// only: `v` their `V`, `m` their `M` (laid out as in [`Winograd::v_len`] and
    /// [`Winograd::m_len`]); `u` the block of streamed filters ([`Winograd::u_len`]), which
    /// are transformed from `g`.
    fn products(
        &self,
        g: &Packed,
        nt: usize,
        panels: (usize, usize),
        (v, m, u): (&[f32], &mut [f32], &mut [f32]),
    ) -> bool {
        let (cin, np, nr) = (self.cin, self.np, self.nr);
        let (vs, ms) = (Self::skewed(nt, cin), Self::skewed(nt, np));
        if v.len() < self.form.positions() * vs || m.len() < self.form.positions() * ms {
            return false;
        }
        if self.streams() {
            let (depth, us) = (self.stream_depth(), self.stream_stride());
            for c0 in (0..cin).step_by(depth) {
                let kc = depth.min(cin - c0);
                for panel in panels.0..panels.1 {
                    let g = g.panel(panel);
                    if !filter_transform(self.form, g, (cin * nr, nr), nr, (c0, kc), (u, us)) {
                        return false;
                    }
                    for p in 0..self.form.positions() {
                        let a = (&v[p * vs + c0..p * vs + nt * cin], cin);
                        let c = (&mut m[p * ms + panel * nr..p * ms + nt * np], np);
                        let b = &u[p * us..p * us + kc * nr];
                        if !simd::panel_product(self.isa, a, (nt, kc, nr), b, c, c0 > 0) {
                            return false;
                        }
                    }
                }
            }
            return true;
        }
        self.u.iter().enumerate().all(|(p, u)| {
            let a = &v[p * vs..p * vs + nt * cin];
            let dst = simd::columns(&mut m[p * ms..p * ms + nt * np], panels);
            simd::rows_columns(a, (nt, cin), u, None, dst)
        })
    }

    /// Whether the CPU runs the kernels and every tile's `alpha²` patch lies inside `x`.
    fn reads(&self, x: Image<'_>, tiles: Tiles) -> bool {
        let m = self.form.tile();
        let tw = tiles.w.div_ceil(m);
        let last_row = tiles.rows().1;
        // The transforms run on AVX2 whatever the products' instruction set (every AVX-512
        // CPU has it; checked all the same).
        self.isa.available()
            && Isa::Avx2.available()
            && x.c == self.cin
            && tiles.m == m
            && x.w == m * tw + 2
            && tiles.first + tiles.count <= tiles.h.div_ceil(m) * tw
            && x.data.len() >= (m * last_row + 2) * x.w * x.c
    }

    /// Whether the pixels of `tiles` inside the output lie in `out` (`len` values of rows from
    /// `y0`), as the residual's, and the bias covers the channels.
    fn writes(&self, tiles: Tiles, e: Epilogue<'_>, y0: usize, len: usize) -> bool {
        let (m, (ty0, ty1)) = (tiles.m, tiles.rows());
        let pixels = ((m * ty1).min(tiles.h).saturating_sub(y0)) * tiles.w;
        m * ty0 >= y0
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
        unsafe { input_transform(self.form, x, (tiles.count, vs), &|i| tiles.at(i), v) };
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
        let np = self.np;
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
                self.form,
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

    /// Each block of `tiles`: its inputs transformed, multiplied (the products of `panels`
    /// only), and handed with its `M` to `outputs`.
    ///
    /// # Safety
    /// [`Winograd::reads`] holds for `x` and `tiles`.
    unsafe fn blocks(
        &self,
        g: &Packed,
        x: Image<'_>,
        tiles: Tiles,
        panels: (usize, usize),
        buf: &mut Vec<f32>,
        outputs: &mut dyn FnMut(Tiles, &[f32]),
    ) -> bool {
        let block = self.block_tiles();
        buf.resize(self.buffer_len(), 0.0);
        let (v, rest) = buf.split_at_mut(self.v_len(block));
        let (m, u) = rest.split_at_mut(self.m_len(block));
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
            if !self.products(g, part.count, panels, (v, m, u)) {
                return false;
            }
            outputs(part, m);
            first += part.count;
        }
        true
    }
}

/// A run of the tiles of an `h × w` output, in row-major order over its `⌈h/m⌉ × ⌈w/m⌉`
/// grid of `m x m` tiles: `first .. first + count`.
#[derive(Debug, Clone, Copy)]
pub(crate) struct Tiles {
    pub h: usize,
    pub w: usize,
    pub m: usize,
    pub first: usize,
    pub count: usize,
}

impl Tiles {
    /// The tiles of tile rows `ty0..ty1` of `m x m` tiles.
    pub(crate) fn rows_of(h: usize, w: usize, m: usize, (ty0, ty1): (usize, usize)) -> Tiles {
        let tw = w.div_ceil(m);
        Tiles {
            h,
            w,
            m,
            first: ty0 * tw,
            count: ty1.saturating_sub(ty0) * tw,
        }
    }

    /// Row and column of the `i`-th tile.
    fn at(&self, i: usize) -> (usize, usize) {
        let tw = self.w.div_ceil(self.m).max(1);
        ((self.first + i) / tw, (self.first + i) % tw)
    }

    /// The first tile row and one past the last that the run touches.
    fn rows(&self) -> (usize, usize) {
        let tw = self.w.div_ceil(self.m).max(1);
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
/// the `alpha²` input patch at pixel `(m·ty, m·tx)` of the padded `x`; `v` is `positions ×
/// nt × cin`, positions `stride` apart. Eight channels at a time on AVX2 (the transforms are
/// adds and a few multiplies by constants, bound by memory, so AVX-512 CPUs run the same
/// code), the rest one by one.
///
/// # Safety
/// The CPU runs AVX2 (AVX-512F CPUs do); every tile's patch lies inside `x`, and `v` holds
/// `positions` rows `stride` apart of `nt · x.c` values.
unsafe fn input_transform(
    form: Form,
    x: Image<'_>,
    (nt, stride): (usize, usize),
    at: &dyn Fn(usize) -> (usize, usize),
    v: &mut [f32],
) {
    let (c, row, m, a) = (x.c, x.w * x.c, form.tile(), form.alpha());
    let vector = if cfg!(target_arch = "x86_64") {
        c / 8 * 8
    } else {
        0
    };
    let bt = form.bt();
    for t in 0..nt {
        let (ty, tx) = at(t);
        let base = m * ty * row + m * tx * c;
        #[cfg(target_arch = "x86_64")]
        // SAFETY: the caller guarantees the ISA and the extents.
        unsafe {
            let (d, dst) = (x.data.as_ptr().add(base), v.as_mut_ptr().add(t * c));
            match form {
                Form::F2 => avx2::input_tile4(d, row, c, vector, dst, stride),
                Form::F4 => avx2::input_tile6(d, row, c, vector, dst, stride),
            }
        }
        for ch in vector..c {
            let d = |i: usize, j: usize| x.data[base + i * row + j * c + ch];
            // Bᵀ d, then (Bᵀ d) B.
            let mut s = [[0.0f32; 6]; 6];
            for (i, b) in bt.iter().enumerate() {
                for (j, value) in s[i].iter_mut().enumerate().take(a) {
                    *value = (0..a).map(|k| b[k] * d(k, j)).sum();
                }
            }
            for (i, r) in s.iter().enumerate().take(a) {
                for (j, b) in bt.iter().enumerate() {
                    v[(i * a + j) * stride + t * c + ch] = (0..a).map(|k| r[k] * b[k]).sum();
                }
            }
        }
    }
}

/// `U_p = (G g Gᵀ)_p` for input channels `c0..c0 + kc` of one panel of filters `nr` wide,
/// into `u`: for each position a panel of `kc` rows of `nr`, positions `stride` apart. Tap `t = ky·3 +
/// kx` of channel `c` is `g[t·tap + c·channel ..][..nr]` (the direct weights' panel: `tap =
/// cin·nr`, `channel = nr`). In f32, eight output channels at a time on AVX2, the same
/// operations whether the filters are transformed once when the model is built or as the
/// products stream them, so both give the same bits. `false`, writing nothing, when the CPU
/// lacks AVX2 or a slice is shorter than the shapes say.
fn filter_transform(
    form: Form,
    g: &[f32],
    (tap, channel): (usize, usize),
    nr: usize,
    (c0, kc): (usize, usize),
    (u, stride): (&mut [f32], usize),
) -> bool {
    let fits = nr.is_multiple_of(8)
        && kc >= 1
        && stride >= kc * nr
        && (8 * tap + (c0 + kc - 1) * channel + nr) <= g.len()
        && u.len() >= (form.positions() - 1) * stride + kc * nr;
    if !fits || !Isa::Avx2.available() {
        return false;
    }
    #[cfg(target_arch = "x86_64")]
    {
        // SAFETY: AVX2 is available; the nine taps `t·tap + c·channel + lane + 0..8` of the
        // channels `c0..c0 + kc` lie in `g` and the positions `p·stride + (c − c0)·nr + lane +
        // 0..8` in `u` (checked above, `lane + 8 ≤ nr`).
        unsafe {
            let src = g.as_ptr().add(c0 * channel);
            let shape = (nr, kc);
            match form {
                Form::F2 => avx2::filter_tile4(src, (tap, channel), shape, u.as_mut_ptr(), stride),
                Form::F4 => avx2::filter_tile6(src, (tap, channel), shape, u.as_mut_ptr(), stride),
            }
        }
        true
    }
    #[cfg(not(target_arch = "x86_64"))]
    {
        false
    }
}

/// `Y = Aᵀ M A` for the block's tiles (`m` is `positions × nt × np`, positions `stride`
/// apart), each of its pixels inside the output stored as `relu?(Y + bias + residual?)`, for
/// channels `c0..c1`; eight channels at a time as above.
///
/// # Safety
/// The CPU runs AVX2; `m` holds `positions` rows `stride` apart of `nt · np` values, `out`
/// (and the residual) every pixel of the tiles inside the output, `cout` values each, and
/// the bias `cout` values; `c0 ≤ c1 ≤ cout`, and no other thread accesses channels `c0..c1`
/// of `out` meanwhile.
#[allow(clippy::too_many_arguments)]
unsafe fn output_transform(
    form: Form,
    m: &[f32],
    (nt, stride): (usize, usize),
    at: &dyn Fn(usize) -> (usize, usize),
    g: Output,
    e: Epilogue<'_>,
    (c0, c1): (usize, usize),
    out: *mut f32,
) {
    let (n, np, tile, a) = (g.cout, g.np, form.tile(), form.alpha());
    let vector = if cfg!(target_arch = "x86_64") {
        (c1 - c0) / 8 * 8
    } else {
        0
    };
    let at_t = form.at();
    for t in 0..nt {
        let (ty, tx) = at(t);
        // The tile's pixels inside the output, row-major, as offsets into `out` (rows from
        // `y0`); a pixel past the edge has none.
        let mut pixels = [None; 16];
        for (q, px) in pixels.iter_mut().enumerate().take(tile * tile) {
            let (y, x) = (tile * ty + q / tile, tile * tx + q % tile);
            *px = (y < g.h && x < g.w).then(|| ((y - g.y0) * g.w + x) * n);
        }
        #[cfg(target_arch = "x86_64")]
        // SAFETY: the caller guarantees the ISA and the extents.
        unsafe {
            let src = m.as_ptr().add(t * np + c0);
            let tail = (
                out.add(c0),
                e.bias.as_ptr().add(c0),
                e.residual.map_or(std::ptr::null(), |r| r.as_ptr().add(c0)),
                e.relu,
            );
            match form {
                Form::F2 => avx2::output_tile4(src, stride, vector, &pixels, tail),
                Form::F4 => avx2::output_tile6(src, stride, vector, &pixels, tail),
            }
        }
        for o in c0 + vector..c1 {
            let mm = |p: usize| m[p * stride + t * np + o];
            // Aᵀ M, then (Aᵀ M) A.
            let mut s = [[0.0f32; 6]; 4];
            for (i, r) in at_t.iter().enumerate() {
                for (j, value) in s[i].iter_mut().enumerate().take(a) {
                    *value = (0..a).map(|k| r[k] * mm(k * a + j)).sum();
                }
            }
            for (q, px) in pixels.iter().enumerate().take(tile * tile) {
                if let Some(at) = *px {
                    let (r, col) = (&s[q / tile], &at_t[q % tile]);
                    let y: f32 = (0..a).map(|k| r[k] * col[k]).sum();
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

/// The transforms' eight-channel steps, one pair per [`Form`]: `input_tile{4,6}` and
/// `output_tile{4,6}` for patches of 4x4 and 6x6.
#[cfg(target_arch = "x86_64")]
mod avx2 {
    use std::arch::x86_64::*;

    /// Where an output tile's values go: the output (channel `c0` of pixel 0), the bias and
    /// the residual (null: none) from the same channel, and whether ReLU applies.
    pub(super) type Tail = (*mut f32, *const f32, *const f32, bool);

    /// `Bᵀ x` for F(2x2, 3x3).
    #[target_feature(enable = "avx2,fma")]
    fn bt4(d: [__m256; 4]) -> [__m256; 4] {
        [
            _mm256_sub_ps(d[0], d[2]),
            _mm256_add_ps(d[1], d[2]),
            _mm256_sub_ps(d[2], d[1]),
            _mm256_sub_ps(d[1], d[3]),
        ]
    }

    /// `Bᵀ x` for F(4x4, 3x3) (see [`super::Form::bt`]).
    #[target_feature(enable = "avx2,fma")]
    fn bt6(d: [__m256; 6]) -> [__m256; 6] {
        let (four, five, two) = (
            _mm256_set1_ps(4.0),
            _mm256_set1_ps(-5.0),
            _mm256_set1_ps(2.0),
        );
        let (d12, d34) = (_mm256_add_ps(d[1], d[2]), _mm256_add_ps(d[3], d[4]));
        let (d1m2, d4m3) = (_mm256_sub_ps(d[1], d[2]), _mm256_sub_ps(d[4], d[3]));
        let (d3m1, d4m2) = (_mm256_sub_ps(d[3], d[1]), _mm256_sub_ps(d[4], d[2]));
        [
            _mm256_fmadd_ps(four, d[0], _mm256_fmadd_ps(five, d[2], d[4])),
            _mm256_fnmadd_ps(four, d12, d34),
            _mm256_fmadd_ps(four, d1m2, d4m3),
            _mm256_fmadd_ps(two, d3m1, d4m2),
            _mm256_fnmadd_ps(two, d3m1, d4m2),
            _mm256_fmadd_ps(four, d[1], _mm256_fmadd_ps(five, d[3], d[5])),
        ]
    }

    /// `Aᵀ x` for F(2x2, 3x3).
    #[target_feature(enable = "avx2,fma")]
    fn at4(m: [__m256; 4]) -> [__m256; 2] {
        [
            _mm256_add_ps(_mm256_add_ps(m[0], m[1]), m[2]),
            _mm256_sub_ps(_mm256_sub_ps(m[1], m[2]), m[3]),
        ]
    }

    /// `Aᵀ x` for F(4x4, 3x3) (see [`super::Form::at`]).
    #[target_feature(enable = "avx2,fma")]
    fn at6(m: [__m256; 6]) -> [__m256; 4] {
        let (two, four, eight) = (
            _mm256_set1_ps(2.0),
            _mm256_set1_ps(4.0),
            _mm256_set1_ps(8.0),
        );
        let (p12, m12) = (_mm256_add_ps(m[1], m[2]), _mm256_sub_ps(m[1], m[2]));
        let (p34, m34) = (_mm256_add_ps(m[3], m[4]), _mm256_sub_ps(m[3], m[4]));
        [
            _mm256_add_ps(_mm256_add_ps(m[0], p12), p34),
            _mm256_fmadd_ps(two, m34, m12),
            _mm256_fmadd_ps(four, p34, p12),
            _mm256_add_ps(_mm256_fmadd_ps(eight, m34, m12), m[5]),
        ]
    }

    /// `G x` for F(2x2, 3x3): `x0, (x0 + x1 + x2)/2, (x0 − x1 + x2)/2, x2`.
    #[target_feature(enable = "avx2,fma")]
    fn g4(x: [__m256; 3]) -> [__m256; 4] {
        let half = _mm256_set1_ps(0.5);
        let s = _mm256_add_ps(x[0], x[2]);
        [
            x[0],
            _mm256_mul_ps(half, _mm256_add_ps(s, x[1])),
            _mm256_mul_ps(half, _mm256_sub_ps(s, x[1])),
            x[2],
        ]
    }

    /// `G x` for F(4x4, 3x3) (see [`super::Form::g`]).
    #[target_feature(enable = "avx2,fma")]
    fn g6(x: [__m256; 3]) -> [__m256; 6] {
        let (quarter, sixth) = (_mm256_set1_ps(0.25), _mm256_set1_ps(-1.0 / 6.0));
        let (twelfth, twentyfourth) = (_mm256_set1_ps(1.0 / 12.0), _mm256_set1_ps(1.0 / 24.0));
        let s = _mm256_add_ps(x[0], x[2]);
        // x0/24 + x2/6, and x1/12.
        let t = _mm256_fmadd_ps(
            twentyfourth,
            x[0],
            _mm256_mul_ps(_mm256_set1_ps(1.0 / 6.0), x[2]),
        );
        let o = _mm256_mul_ps(twelfth, x[1]);
        [
            _mm256_mul_ps(quarter, x[0]),
            _mm256_mul_ps(sixth, _mm256_add_ps(s, x[1])),
            _mm256_mul_ps(sixth, _mm256_sub_ps(s, x[1])),
            _mm256_add_ps(t, o),
            _mm256_sub_ps(t, o),
            x[2],
        ]
    }

    /// Filters' transforms `G g Gᵀ`, for a patch `$a` wide, eight output channels at a time.
    macro_rules! filters {
        ($name:ident, $a:literal, $g:ident) => {
            /// `kc` input channels of a panel `nr` wide: `g` the first channel's tap `(0, 0)`,
            /// taps `tap` apart (row-major over the 3x3 window), channels `channel` apart;
            /// `u` the first channel's position 0, channels `nr` apart, positions `stride`
            /// apart.
            ///
            /// # Safety
            /// The CPU runs AVX2; `nr` is a multiple of 8; `g` addresses `nr` values at each
            /// tap of each channel, `u` at each position of each channel.
            #[target_feature(enable = "avx2,fma")]
            pub(super) unsafe fn $name(
                g: *const f32,
                (tap, channel): (usize, usize),
                (nr, kc): (usize, usize),
                u: *mut f32,
                stride: usize,
            ) {
                // SAFETY (every access): inside the ranges the caller guarantees.
                unsafe {
                    for c in 0..kc {
                        for lane in (0..nr).step_by(8) {
                            let (g, u) = (g.add(c * channel + lane), u.add(c * nr + lane));
                            let w: [[__m256; 3]; 3] = std::array::from_fn(|ky| {
                                std::array::from_fn(|kx| {
                                    _mm256_loadu_ps(g.add((ky * 3 + kx) * tap))
                                })
                            });
                            // G g: column kx of the window, transformed over ky.
                            let mut gg = [[_mm256_setzero_ps(); 3]; $a];
                            for kx in 0..3 {
                                let col = $g([w[0][kx], w[1][kx], w[2][kx]]);
                                for (i, value) in col.into_iter().enumerate() {
                                    gg[i][kx] = value;
                                }
                            }
                            // (G g) Gᵀ: each row transformed over kx.
                            for (i, row) in gg.into_iter().enumerate() {
                                for (j, value) in $g(row).into_iter().enumerate() {
                                    _mm256_storeu_ps(u.add((i * $a + j) * stride), value);
                                }
                            }
                        }
                    }
                }
            }
        };
    }

    filters!(filter_tile4, 4, g4);
    filters!(filter_tile6, 6, g6);

    /// One tile's input and output transforms for a patch `$a` wide (`$m` outputs), on
    /// channels `0..vector` (a multiple of 8).
    macro_rules! tiles {
        ($input:ident, $output:ident, $a:literal, $m:literal, $bt:ident, $at:ident) => {
            /// One tile's input transform: `d` the patch's top-left value, rows `row`
            /// apart and pixels `c` apart; `v` the tile's first value of position 0,
            /// positions `stride` apart.
            ///
            /// # Safety
            /// The CPU runs AVX2; `d` addresses the patch's `vector` channels, `v` its
            /// positions.
            #[target_feature(enable = "avx2,fma")]
            pub(super) unsafe fn $input(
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
                        let mut s = [[_mm256_setzero_ps(); $a]; $a];
                        for j in 0..$a {
                            let col: [__m256; $a] = std::array::from_fn(|i| {
                                _mm256_loadu_ps(d.add(i * row + j * c + ch))
                            });
                            for (i, value) in $bt(col).into_iter().enumerate() {
                                s[i][j] = value;
                            }
                        }
                        for (i, r) in s.into_iter().enumerate() {
                            for (j, value) in $bt(r).into_iter().enumerate() {
                                _mm256_storeu_ps(v.add((i * $a + j) * stride + ch), value);
                            }
                        }
                    }
                }
            }

            /// One tile's output transform and epilogue: `m` the tile's first product of
            /// position 0, positions `stride` apart; `pixels` the offsets of its output
            /// pixels (row-major) from `tail`'s pointers, `None` past the edge.
            ///
            /// # Safety
            /// The CPU runs AVX2; `m` addresses its positions' `vector` values, the output,
            /// the residual (unless null) and the bias `vector` values at each offset.
            #[target_feature(enable = "avx2,fma")]
            pub(super) unsafe fn $output(
                m: *const f32,
                stride: usize,
                vector: usize,
                pixels: &[Option<usize>; 16],
                (out, bias, residual, relu): Tail,
            ) {
                // SAFETY (every access): inside the ranges the caller guarantees.
                unsafe {
                    let zero = _mm256_setzero_ps();
                    for o in (0..vector).step_by(8) {
                        let mut s = [[zero; $a]; $m];
                        for j in 0..$a {
                            let col: [__m256; $a] = std::array::from_fn(|i| {
                                _mm256_loadu_ps(m.add((i * $a + j) * stride + o))
                            });
                            for (i, value) in $at(col).into_iter().enumerate() {
                                s[i][j] = value;
                            }
                        }
                        let b = _mm256_loadu_ps(bias.add(o));
                        for (i, r) in s.into_iter().enumerate() {
                            for (j, mut y) in $at(r).into_iter().enumerate() {
                                let Some(at) = pixels[i * $m + j] else {
                                    continue;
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
        };
    }

    tiles!(input_tile4, output_tile4, 4, 2, bt4, at4);
    tiles!(input_tile6, output_tile6, 6, 4, bt6, at6);
}

#[cfg(test)]
mod tests {
    #![allow(clippy::unwrap_used)]
    use super::*;

    /// The f32 filter transform against `G g Gᵀ` in f64, for both forms, on two panels'
    /// channels (the second block of input channels starting mid-way).
    #[test]
    fn filter_transform_matches_g_g_gt_in_f64() {
        if !Isa::Avx2.available() {
            // The transforms run only where AVX2 does: check that nothing can reach them here
            // (the f32 kernels that use Winograd are refused; `best` falls back past them).
            eprintln!("no AVX2 on this CPU: checking that the Winograd kernels are refused");
            let best = crate::native::Kernel::best();
            assert!(!crate::native::Kernel::Avx2F32.is_available());
            assert!(
                matches!(
                    best,
                    crate::native::Kernel::F32 | crate::native::Kernel::AmxBf16
                ),
                "{best:?}"
            );
            return;
        }
        let (cin, cout) = (5, 16);
        let weights: Vec<f32> = (0..9 * cin * cout)
            .map(|i| ((i * 37 % 101) as f32 - 50.0) / 25.0)
            .collect();
        let g = Packed::new(Isa::Avx2, &weights, 9 * cin, cout);
        for form in [Form::F2, Form::F4] {
            let (a, nr, (c0, kc)) = (form.alpha(), g.nr(), (2, 3));
            let mut u = vec![f32::NAN; form.positions() * kc * nr];
            for panel in 0..g.panels() {
                let strides = (cin * nr, nr);
                assert!(filter_transform(
                    form,
                    g.panel(panel),
                    strides,
                    nr,
                    (c0, kc),
                    (&mut u, kc * nr)
                ));
                for c in c0..c0 + kc {
                    for lane in 0..nr {
                        let o = panel * nr + lane;
                        let w = |ky: usize, kx: usize| {
                            f64::from(weights[((ky * 3 + kx) * cin + c) * cout + o])
                        };
                        let gm = form.g();
                        for i in 0..a {
                            for j in 0..a {
                                let want: f64 = (0..3)
                                    .flat_map(|ky| (0..3).map(move |kx| (ky, kx)))
                                    .map(|(ky, kx)| gm[i][ky] * w(ky, kx) * gm[j][kx])
                                    .sum();
                                let got = u[((i * a + j) * kc + c - c0) * nr + lane];
                                assert!(
                                    (f64::from(got) - want).abs() <= 1e-6 * want.abs().max(1.0),
                                    "{form:?} c{c} o{o} ({i},{j}): {got} vs {want}"
                                );
                            }
                        }
                    }
                }
            }
            // A block past the channels, or a short buffer, is refused.
            let strides = (cin * nr, nr);
            assert!(!filter_transform(
                form,
                g.panel(0),
                strides,
                nr,
                (3, 3),
                (&mut u, kc * nr)
            ));
            assert!(!filter_transform(
                form,
                g.panel(0),
                strides,
                nr,
                (0, kc + 1),
                (&mut u, kc * nr)
            ));
        }
    }
}
