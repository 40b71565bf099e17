//! The network's convolutions on the flex backend, forward and backward, as three GEMMs over one
//! im2col matrix of the whole batch.
//!
//! burn-flex 0.22.1 runs a convolution's backward pass through burn-backend's defaults: the input
//! gradient as a transposed convolution and the weight gradient as a convolution of the input
//! (batch as channels) with the output gradient as its kernel, which lands in GEMMs of 9 or 49
//! rows (a kernel's taps) per input plane — the narrow micro-kernel that took a fifth of a
//! training step in the profile of issue #38. [`PihConv`], a Burn backend extension for `Flex`
//! and `Autodiff<Flex>`, computes all three products of a bias-free, ungrouped, undilated
//! convolution over one patch matrix `col[B·L, K]` (`K = C_in·kh·kw`, `L = H_out·W_out`: a
//! row per output pixel of the whole batch, holding its patch in the order `(i, j, c)` of a
//! channels-last image, so that each kernel row of a patch is one contiguous run) instead:
//!
//! ```text
//! forward        Y[C_out, B·L]  = W'[C_out, K] · colᵀ     (as Yᵀ = col · W'ᵀ for ≤ 64 planes)
//! weight grad   dW'[C_out, K]   = dY[C_out, B·L] · col
//! input grad  dcol[B·L, K]      = dYᵀ · W'[C_out, K],  then col2im
//! ```
//!
//! (`W'` is the weight with its taps before its planes, `[C_out, kh, kw, C_in]`.) The layout
//! is chosen for the `gemm` crate's micro-kernels: the weight gradient walks `col` front to
//! back, and the forward product reads six patches at a time where they lie, where a
//! `[K, B·L]` matrix had the micro-kernel stride across `K` rows `B·L` values apart.
//!
//! Every product has the batch in its long dimension, so even the last stage of a 64x64 input
//! (2x2 outputs) is a GEMM of `B·4` columns. The GEMMs are the `gemm` crate called as flex's own
//! `float_matmul` calls it (strided, threaded by rayon; the same bits), into one fresh output
//! buffer where flex allocates two and copies between them (`src/gemm.rs`, for products of
//! 2^20 values and more); im2col and col2im are here, in safe Rust, over rayon. A recorded
//! convolution keeps its `col` for the backward pass when it is at most 32 MiB; a larger one is
//! rebuilt there from the checkpointed input.
//!
//! [`conv2d`] is what the network calls: while [`use_engine`] has chosen [`ConvEngine::Pih`] on
//! the calling thread (training's `train.conv = "pih"`; Burn's by default, so runs keep their
//! digits; the same choice fuses the training batch norms, [`crate::norm`]), it takes this
//! path on a flex
//! device (with or without autodiff) for f32 tensors and the convolutions ResNet-18 has, and
//! Burn's own `Conv2d::forward` everywhere else (wgpu, ndarray, CUDA, other dtypes, bias,
//! groups, dilation). The two are tested against each other; they agree to float rounding,
//! not bit for bit.

use std::cell::Cell;

use burn::backend::flex::FlexTensor;
use burn::backend::ops::FloatTensorOps;
use burn::backend::tensor::FloatTensor;
use burn::backend::{Backend as BurnBackend, Dispatch, DispatchDevice, Flex, backend_extension};
use burn::nn::PaddingConfig2d;
use burn::nn::conv::Conv2d;
use burn::prelude::*;
use burn::tensor::{DType, TensorData};
use rayon::prelude::*;

use crate::gemm;

thread_local! {
    /// Where [`conv2d`] runs the convolutions of the networks run on this thread.
    static ENGINE: Cell<ConvEngine> = const { Cell::new(ConvEngine::Burn) };
}

/// Where a network's convolutions run on the flex backend (`[train] conv`).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, serde::Serialize, serde::Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum ConvEngine {
    /// Burn flex's own convolution (the default).
    #[default]
    Burn,
    /// pih's batch-wide GEMM path of this module.
    Pih,
}

impl ConvEngine {
    /// Whether this is the default, Burn's (configs leave it unwritten).
    pub fn is_burn(&self) -> bool {
        *self == ConvEngine::Burn
    }
}

/// Where [`conv2d`] runs on this thread (see [`use_engine`]).
pub fn engine() -> ConvEngine {
    ENGINE.with(Cell::get)
}

/// Chooses where [`conv2d`] runs the convolutions of the networks run on the calling thread,
/// until the returned guard is dropped (the thread's previous choice then comes back). Training
/// takes its config's `train.conv` so, on its thread and its replicas'; other threads keep
/// theirs, so two trainings in one process stay apart.
#[must_use = "the choice lasts while the guard lives"]
pub fn use_engine(engine: ConvEngine) -> EngineGuard {
    EngineGuard {
        previous: ENGINE.with(|e| e.replace(engine)),
    }
}

/// Restores the calling thread's previous [`ConvEngine`] when dropped ([`use_engine`]).
#[derive(Debug)]
pub struct EngineGuard {
    previous: ConvEngine,
}

impl Drop for EngineGuard {
    fn drop(&mut self) {
        ENGINE.with(|e| e.set(self.previous));
    }
}

/// A convolution's shape parameters that pih's path takes: stride and symmetric padding per
/// axis (height, width); no bias, one group, no dilation.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct ConvParams {
    /// Stride along height and width.
    pub stride: [usize; 2],
    /// Zero padding on both sides of height and of width.
    pub padding: [usize; 2],
}

/// pih's convolution as a Burn backend extension (see the module documentation). Flex runs it
/// forward; `Autodiff<Flex>` records it with its own backward pass. Call it through
/// [`conv2d`], which checks the device: the extension has no route to other backends.
#[backend_extension(Flex, Autodiff: cfg(feature = "autodiff"))]
pub trait PihConv: BurnBackend {
    /// `x` `[B, C_in, H, W]` convolved with `weight` `[C_out, C_in, kh, kw]`, f32.
    fn pih_conv2d(
        x: FloatTensor<Self>,
        weight: FloatTensor<Self>,
        params: ConvParams,
    ) -> FloatTensor<Self>;
}

impl PihConv for Flex {
    fn pih_conv2d(x: FlexTensor, weight: FlexTensor, params: ConvParams) -> FlexTensor {
        forward(x, weight, params)
    }
}

/// The convolution `conv` applied to `x`: pih's path where it applies (a flex device, f32, no
/// bias, one group, no dilation, explicit symmetric padding), `conv.forward(x)` otherwise.
pub fn conv2d(conv: &Conv2d, x: Tensor<4>) -> Tensor<4> {
    conv2d_or(conv, x, Conv2d::forward)
}

/// As [`conv2d`], with `otherwise` where pih's path does not apply (the stem's own way round
/// burn-flex's slow small-channel kernel).
pub fn conv2d_or(
    conv: &Conv2d,
    x: Tensor<4>,
    otherwise: impl FnOnce(&Conv2d, Tensor<4>) -> Tensor<4>,
) -> Tensor<4> {
    if engine() != ConvEngine::Pih {
        return otherwise(conv, x);
    }
    let weight = conv.weight.val();
    match pih_params(conv, &x, &weight) {
        Some(params) => pih_conv2d(x, weight, params),
        None => otherwise(conv, x),
    }
}

/// [`PihConv::pih_conv2d`] on high-level tensors (flex devices only: see [`conv2d`]).
fn pih_conv2d(x: Tensor<4>, weight: Tensor<4>, params: ConvParams) -> Tensor<4> {
    Tensor::from_dispatch(<Dispatch as PihConv>::pih_conv2d(
        x.into_dispatch(),
        weight.into_dispatch(),
        params,
    ))
}

/// Whether [`conv2d`] takes pih's path for `conv` on `x` on this thread.
pub fn takes(conv: &Conv2d, x: &Tensor<4>) -> bool {
    engine() == ConvEngine::Pih && pih_params(conv, x, &conv.weight.val()).is_some()
}

/// The parameters of pih's path for `conv` (its weight `weight`) on `x`, or `None` where
/// Burn's convolution runs.
fn pih_params(conv: &Conv2d, x: &Tensor<4>, weight: &Tensor<4>) -> Option<ConvParams> {
    if conv.bias.is_some()
        || conv.groups != 1
        || conv.dilation != [1, 1]
        || x.dtype() != DType::F32
        || !is_flex(&x.device())
    {
        return None;
    }
    let padding = match conv.padding {
        PaddingConfig2d::Valid => [0, 0],
        PaddingConfig2d::Explicit(top, left, bottom, right) if top == bottom && left == right => {
            [top, left]
        }
        _ => return None,
    };
    // Shapes Burn's convolution would refuse (a kernel wider than the padded input, a zero
    // stride, a weight of another dtype or of other planes) go to it, for its error.
    let [_, c_in, h, w] = x.dims();
    let [_, weight_in, kh, kw] = weight.dims();
    if conv.stride.contains(&0)
        || weight_in != c_in
        || weight.dtype() != DType::F32
        || h + 2 * padding[0] < kh
        || w + 2 * padding[1] < kw
    {
        return None;
    }
    Some(ConvParams {
        stride: conv.stride,
        padding,
    })
}

/// Whether `device` is flex's, with or without autodiff.
pub(crate) fn is_flex(device: &Device) -> bool {
    matches!(
        device.clone().inner().as_dispatch(),
        DispatchDevice::Flex(_)
    )
}

/// One convolution's sizes.
#[derive(Debug, Clone, Copy)]
struct Geometry {
    batch: usize,
    c_in: usize,
    h: usize,
    w: usize,
    c_out: usize,
    kh: usize,
    kw: usize,
    stride: [usize; 2],
    padding: [usize; 2],
    ho: usize,
    wo: usize,
}

impl Geometry {
    fn new(x: &[usize], weight: &[usize], params: ConvParams) -> Geometry {
        let (batch, c_in, h, w) = (x[0], x[1], x[2], x[3]);
        let (c_out, kh, kw) = (weight[0], weight[2], weight[3]);
        let [sh, sw] = params.stride;
        let [ph, pw] = params.padding;
        Geometry {
            batch,
            c_in,
            h,
            w,
            c_out,
            kh,
            kw,
            stride: params.stride,
            padding: params.padding,
            ho: (h + 2 * ph).saturating_sub(kh) / sh.max(1) + 1,
            wo: (w + 2 * pw).saturating_sub(kw) / sw.max(1) + 1,
        }
    }

    /// Columns of `col`: one per input plane and kernel tap.
    fn k(&self) -> usize {
        self.c_in * self.kh * self.kw
    }

    /// Output pixels of one image.
    fn l(&self) -> usize {
        self.ho * self.wo
    }

    /// Rows of `col`: every output pixel of the batch.
    fn n(&self) -> usize {
        self.batch * self.l()
    }
}

/// One output pixel's taps along a kernel row that lie inside the image: the kernel columns
/// `j` with `ow·s + j − p` in `0..w`, as a range, and the input column of the first.
fn row_taps(g: &Geometry, ow: usize) -> (std::ops::Range<usize>, usize) {
    let start = ow * g.stride[1];
    // input column of tap j: start + j − p
    let lo = g.padding[1].saturating_sub(start).min(g.kw);
    let hi = (g.w + g.padding[1]).saturating_sub(start).min(g.kw).max(lo);
    (lo..hi, (start + lo).saturating_sub(g.padding[1]))
}

/// `x` `[B, C, H, W]` as `[B, H, W, C]` (channels last), contiguous.
fn channels_last(x: &FlexTensor) -> FlexTensor {
    let [b, c, h, w] = dims4(x.layout().shape());
    x.reshape(Shape::new([b, c, h * w]))
        .transpose(1, 2)
        .to_contiguous()
}

/// `x` `[B, H·W, C]` (channels last) as `[B, C, H, W]`, contiguous.
fn channels_first(x: FlexTensor, shape: Shape) -> FlexTensor {
    x.transpose(1, 2).to_contiguous().reshape(shape)
}

/// The four sizes of a rank-4 shape (zeros for any it lacks).
fn dims4(shape: &Shape) -> [usize; 4] {
    let d = |i: usize| shape.get(i).copied().unwrap_or(0);
    [d(0), d(1), d(2), d(3)]
}

/// The weight `[C_out, C_in, kh, kw]` as `[C_out, K]` in [`im2col`]'s patch order
/// `(i, j, c)` (its taps before its planes): [`channels_last`] of the weight.
fn taps_first(weight: &FlexTensor, g: &Geometry) -> FlexTensor {
    channels_last(weight).reshape(Shape::new([g.c_out, g.k()]))
}

/// `col[B·L, K]` of `x` `[B, H, W, C_in]` (channels last, contiguous): row `n = (b, oh, ow)`
/// holds output pixel `n`'s patch in the order `(i, j, c)`, zero where a tap falls in the
/// padding. Every element is written, so the buffer comes from [`COLS`] as it was left.
///
/// A patch row of a channels-last image is one run of `kw·C_in` values, copied at once, and
/// the patch-per-row layout is what the `gemm` crate streams well when the output has few
/// planes: its micro-kernel reads a handful of contiguous patches, where a `[K, B·L]` layout
/// made it walk `K` rows `B·L` values apart (the quick start's first-stage weight gradient
/// 3.4x faster by `examples/gemm_probe.rs`, `docs/results/training-speed/gemm_probe.txt`).
fn im2col(x: &[f32], g: &Geometry) -> Vec<f32> {
    let (k, c) = (g.k(), g.c_in);
    let mut col = COLS.take(k * g.n());
    if col.is_empty() || c == 0 {
        return col;
    }
    let image_len = g.h * g.w * c;
    let columns: Vec<_> = (0..g.wo).map(|ow| row_taps(g, ow)).collect();
    col.par_chunks_mut(g.wo * k)
        .enumerate()
        .for_each(|(row, out)| {
            let (b, oh) = (row / g.ho, row % g.ho);
            let image = &x[b * image_len..][..image_len];
            for (patch, (taps, iw0)) in out.chunks_exact_mut(k).zip(&columns) {
                for (i, dst) in patch.chunks_exact_mut(g.kw * c).enumerate() {
                    let ih = (oh * g.stride[0] + i).wrapping_sub(g.padding[0]);
                    if ih >= g.h || taps.is_empty() {
                        dst.fill(0.0);
                        continue;
                    }
                    let src = &image[(ih * g.w + iw0) * c..][..taps.len() * c];
                    dst[..taps.start * c].fill(0.0);
                    dst[taps.end * c..].fill(0.0);
                    dst[taps.start * c..taps.end * c].copy_from_slice(src);
                }
            }
        });
    col
}

/// Spare `col` buffers: a training step builds the same matrices every step, and a fresh
/// allocation of tens of MiB is faulted in (and zeroed by the kernel) page by page each time.
static COLS: ColPool = ColPool::new();

/// Spare buffers, reused by size: at most [`ColPool::MAX_BUFFERS`] of them and
/// [`ColPool::MAX_BYTES`] in all (a late-fusion step keeps about 40 `col`s between its forward
/// and backward passes).
struct ColPool {
    spare: std::sync::Mutex<Vec<Vec<f32>>>,
}

impl ColPool {
    const MAX_BUFFERS: usize = 64;
    const MAX_BYTES: usize = 1 << 30;

    const fn new() -> ColPool {
        ColPool {
            spare: std::sync::Mutex::new(Vec::new()),
        }
    }

    /// A buffer of `len` values, contents unspecified (a spare one when one is large enough).
    fn take(&self, len: usize) -> Vec<f32> {
        let spare = self.spare.lock().ok().and_then(|mut spare| {
            // The smallest spare that holds `len`.
            let best = (0..spare.len())
                .filter(|&i| spare[i].capacity() >= len)
                .min_by_key(|&i| spare[i].capacity())?;
            Some(spare.swap_remove(best))
        });
        match spare {
            Some(mut buffer) => {
                buffer.resize(len, 0.0);
                buffer
            }
            None => vec![0.0; len],
        }
    }

    /// Returns `col`'s buffer to the pool when no other tensor shares it.
    fn give(&self, col: FlexTensor) {
        let data = col.data_arc();
        drop(col);
        let Ok(bytes) = std::sync::Arc::try_unwrap(data) else {
            return;
        };
        let Ok(buffer) = bytes.try_into_vec::<f32>() else {
            return;
        };
        if let Ok(mut spare) = self.spare.lock() {
            let held: usize = spare.iter().map(|b| b.capacity() * size_of::<f32>()).sum();
            if spare.len() < Self::MAX_BUFFERS
                && held + buffer.capacity() * size_of::<f32>() <= Self::MAX_BYTES
            {
                spare.push(buffer);
            }
        }
    }
}

/// `dx` `[B, H, W, C_in]` (channels last) from `dcol[B·L, K]` in [`im2col`]'s layout: every
/// tap's gradient added to the input pixel it read, output pixel by output pixel in
/// row-major order, each patch row's run of `kw·C_in` values at once.
fn col2im(dcol: &[f32], g: &Geometry) -> Vec<f32> {
    let (k, l, c) = (g.k(), g.l(), g.c_in);
    let image = g.h * g.w * c;
    let mut dx = vec![0.0f32; g.batch * image];
    if image == 0 || k == 0 {
        return dx;
    }
    let columns: Vec<_> = (0..g.wo).map(|ow| row_taps(g, ow)).collect();
    dx.par_chunks_mut(image).enumerate().for_each(|(b, dx)| {
        let rows = &dcol[b * l * k..][..l * k];
        for (p, patch) in rows.chunks_exact(k).enumerate() {
            let (oh, (taps, iw0)) = (p / g.wo, &columns[p % g.wo]);
            for (i, src) in patch.chunks_exact(g.kw * c).enumerate() {
                let ih = (oh * g.stride[0] + i).wrapping_sub(g.padding[0]);
                if ih >= g.h || taps.is_empty() {
                    continue;
                }
                let dst = &mut dx[(ih * g.w + iw0) * c..][..taps.len() * c];
                for (d, s) in dst.iter_mut().zip(&src[taps.start * c..taps.end * c]) {
                    *d += s;
                }
            }
        }
    });
    dx
}

/// A contiguous f32 flex tensor of `shape` holding `values`.
pub(crate) fn flex<const D: usize>(values: Vec<f32>, shape: [usize; D]) -> FlexTensor {
    FlexTensor::from_data(TensorData::new(values, shape))
}

/// The f32 values of `t` in row-major order (copied only when `t` is not contiguous).
pub(crate) fn values(t: &FlexTensor) -> std::borrow::Cow<'_, [f32]> {
    match t.as_slice::<f32>() {
        Some(slice) if t.is_contiguous() => std::borrow::Cow::Borrowed(slice),
        _ => std::borrow::Cow::Owned(t.to_contiguous().storage::<f32>().to_vec()),
    }
}

/// `[C_out, B·L]` (a GEMM's output) as `[B, C_out, H_out, W_out]`, contiguous.
fn to_nchw(y: FlexTensor, g: &Geometry) -> FlexTensor {
    let y = y.reshape(Shape::new([g.c_out, g.batch, g.l()]));
    y.transpose(0, 1)
        .to_contiguous()
        .reshape(Shape::new([g.batch, g.c_out, g.ho, g.wo]))
}

/// `[B, C_out, H_out, W_out]` as `[C_out, B·L]`, contiguous.
fn from_nchw(dy: &FlexTensor, g: &Geometry) -> FlexTensor {
    dy.reshape(Shape::new([g.batch, g.c_out, g.l()]))
        .transpose(0, 1)
        .to_contiguous()
        .reshape(Shape::new([g.c_out, g.n()]))
}

/// The forward convolution on flex tensors.
fn forward(x: FlexTensor, weight: FlexTensor, params: ConvParams) -> FlexTensor {
    forward_keeping(x, weight, params, false).0
}

/// The forward convolution, and its `col` matrix when `keep` asks for it and it fits
/// [`KEPT_COL_BYTES`] (the backward pass then skips its im2col).
fn forward_keeping(
    x: FlexTensor,
    weight: FlexTensor,
    params: ConvParams,
    keep: bool,
) -> (FlexTensor, Option<FlexTensor>) {
    let g = Geometry::new(x.layout().shape(), weight.layout().shape(), params);
    let col = flex(im2col(&values(&channels_last(&x)), &g), [g.n(), g.k()]);
    let w2 = taps_first(&weight, &g);
    let y = if g.c_out <= PIXELS_FIRST_MAX_PLANES {
        // Yᵀ[B·L, C_out] = col · W'ᵀ: the GEMM streams `col` unpacked.
        let y = gemm::matmul(&col, &w2.transpose(0, 1));
        channels_first(
            y.reshape(Shape::new([g.batch, g.l(), g.c_out])),
            Shape::new([g.batch, g.c_out, g.ho, g.wo]),
        )
    } else {
        to_nchw(gemm::matmul(&w2, &col.clone().transpose(0, 1)), &g)
    };
    if keep && g.k() * g.n() * size_of::<f32>() <= KEPT_COL_BYTES {
        (y, Some(col))
    } else {
        COLS.give(col);
        (y, None)
    }
}

/// The most output planes for which the forward GEMM computes `Yᵀ = col · W'ᵀ` (the `gemm`
/// crate then reads `col`'s patches where they lie, six at a time) rather than `W' · colᵀ`
/// (which packs all of `col` first but fills more of each micro-kernel tile when the planes
/// are many and the pixels few). By `examples/gemm_probe.rs` on the quick start's shapes
/// (`docs/results/training-speed/gemm_probe.txt`): the RGB stem's product 1.26x faster this
/// way, the 2x2 stage's (128 planes) 1.25x slower.
const PIXELS_FIRST_MAX_PLANES: usize = 64;

/// The largest `col` a recorded convolution keeps for its backward pass: 32 MiB (every
/// convolution of the quick start at batch 32; the paper shape's first stages rebuild theirs).
const KEPT_COL_BYTES: usize = 32 << 20;

/// The two gradients of the convolution (`dx`, `dW`), each only when asked for.
fn backward(
    x: &FlexTensor,
    weight: &FlexTensor,
    col: Option<FlexTensor>,
    dy: &FlexTensor,
    params: ConvParams,
    want_x: bool,
    want_weight: bool,
) -> (Option<FlexTensor>, Option<FlexTensor>) {
    let g = Geometry::new(x.layout().shape(), weight.layout().shape(), params);
    let dy2 = from_nchw(dy, &g);
    let dw = want_weight.then(|| {
        let dw = weight_grad(x, col, &dy2, &g);
        // Back from the taps-first order: [`channels_first`] of `[C_out, kh·kw, C_in]`.
        let taps = Shape::new([g.c_out, g.kh * g.kw, g.c_in]);
        channels_first(dw.reshape(taps), weight.layout().shape().clone())
    });
    let dx = want_x.then(|| input_grad(dy, weight, dy2, &g, x.layout().shape().clone()));
    (dx, dw)
}

/// The fewest output columns of a batch part in [`weight_grad`]'s split: below it the split
/// costs more than the idle core saves.
const SPLIT_COLUMNS: usize = 2048;

/// The most parts [`weight_grad`] splits the batch into. A constant, not the thread count, so
/// that the gradient's summation order (and every digit of a run) is the same on any machine.
const MAX_PARTS: usize = 4;

/// `dW'[C_out, K] = dY[C_out, B·L] · col[B·L, K]`. The product's output is small and its inner
/// dimension long, which one GEMM call runs on one core: the batch is split into parts whose
/// products run side by side and are added in order.
fn weight_grad(
    x: &FlexTensor,
    col: Option<FlexTensor>,
    dy2: &FlexTensor,
    g: &Geometry,
) -> FlexTensor {
    let col = col.unwrap_or_else(|| flex(im2col(&values(&channels_last(x)), g), [g.n(), g.k()]));
    let parts = (g.n() / SPLIT_COLUMNS).clamp(1, MAX_PARTS.min(g.batch.max(1)));
    let per = g.batch.div_ceil(parts) * g.l();
    let products: Vec<FlexTensor> = (0..parts)
        .into_par_iter()
        .filter_map(|part| {
            let start = part * per;
            let len = per.min(g.n().saturating_sub(start));
            (len > 0).then(|| gemm::matmul(&dy2.narrow(1, start, len), &col.narrow(0, start, len)))
        })
        .collect();
    COLS.give(col);
    products
        .into_iter()
        .reduce(Flex::float_add)
        .unwrap_or_else(|| flex(vec![0.0; g.c_out * g.k()], [g.c_out, g.k()]))
}

/// `W'[C_in, C_out, kh, kw]` with `W'[i, o, a, b] = W[o, i, kh − 1 − a, kw − 1 − b]`.
fn turn(weight: &[f32], g: &Geometry) -> Vec<f32> {
    let taps = g.kh * g.kw;
    let mut turned = vec![0.0f32; weight.len()];
    for (o, filter) in weight.chunks_exact(g.c_in * taps).enumerate() {
        for (i, plane) in filter.chunks_exact(taps).enumerate() {
            let dst = &mut turned[(i * g.c_out + o) * taps..][..taps];
            for (d, s) in dst.iter_mut().zip(plane.iter().rev()) {
                *d = *s;
            }
        }
    }
    turned
}

/// `dx`: for stride 1, the forward convolution of `dY` with the weight turned round (planes
/// swapped, taps mirrored) and padding `k − 1 − p`; otherwise `dcol = Wᵀ · dY` and col2im.
fn input_grad(
    dy: &FlexTensor,
    weight: &FlexTensor,
    dy2: FlexTensor,
    g: &Geometry,
    x_shape: Shape,
) -> FlexTensor {
    // On small images (the last stages) the col2im route is the faster one.
    if g.stride == [1, 1] && g.padding[0] < g.kh && g.padding[1] < g.kw && g.l() >= 64 {
        let turned = flex(turn(&values(weight), g), [g.c_in * g.c_out, g.kh * g.kw])
            .reshape(Shape::new([g.c_in, g.c_out, g.kh, g.kw]));
        let params = ConvParams {
            stride: [1, 1],
            padding: [g.kh - 1 - g.padding[0], g.kw - 1 - g.padding[1]],
        };
        return forward(dy.to_contiguous(), turned, params);
    }
    let w2 = taps_first(weight, g);
    let dcol = gemm::matmul(&dy2.transpose(0, 1), &w2);
    let dx = flex(col2im(&values(&dcol), g), [g.batch, g.h * g.w, g.c_in]);
    channels_first(dx, x_shape)
}

#[cfg(feature = "autodiff")]
mod autodiff {
    use burn::backend::Autodiff;
    use burn::backend::autodiff::NodeId;
    use burn::backend::autodiff::checkpoint::base::Checkpointer;
    use burn::backend::autodiff::checkpoint::strategy::CheckpointStrategy;
    use burn::backend::autodiff::grads::Gradients;
    use burn::backend::autodiff::ops::{Backward, Ops, OpsKind};
    use burn::backend::flex::FlexTensor;
    use burn::backend::tensor::FloatTensor;

    use super::{ConvParams, Flex, PihConv, backward, forward, forward_keeping};

    /// The backward step of [`PihConv::pih_conv2d`]: both gradients from the checkpointed
    /// input and weight.
    #[derive(Debug)]
    struct PihConvBackward;

    impl Backward<Flex, 2> for PihConvBackward {
        /// Input, weight, shape, and the forward pass's `col` where it was kept.
        type State = (NodeId, NodeId, ConvParams, Option<FlexTensor>);

        fn backward(
            self,
            ops: Ops<Self::State, 2>,
            grads: &mut Gradients,
            checkpointer: &mut Checkpointer,
        ) {
            let [node_x, node_weight] = ops.parents;
            let dy = grads.consume::<Flex>(&ops.node);
            let (x_state, weight_state, params, col) = ops.state;
            let x = checkpointer.retrieve_node_output::<FlexTensor>(x_state);
            let weight = checkpointer.retrieve_node_output::<FlexTensor>(weight_state);
            let (dx, dw) = backward(
                &x,
                &weight,
                col,
                &dy,
                params,
                node_x.is_some(),
                node_weight.is_some(),
            );
            if let (Some(node), Some(dx)) = (node_x, dx) {
                grads.register::<Flex>(node.id, dx);
            }
            if let (Some(node), Some(dw)) = (node_weight, dw) {
                grads.register::<Flex>(node.id, dw);
            }
        }
    }

    impl<C: CheckpointStrategy> PihConv for Autodiff<Flex, C> {
        fn pih_conv2d(
            x: FloatTensor<Self>,
            weight: FloatTensor<Self>,
            params: ConvParams,
        ) -> FloatTensor<Self> {
            match PihConvBackward
                .prepare::<C>([x.node(), weight.node()])
                .compute_bound()
                .stateful()
            {
                OpsKind::Tracked(mut prep) => {
                    let x_state = prep.checkpoint(&x);
                    let weight_state = prep.checkpoint(&weight);
                    let wants_weight_grad = weight.is_tracked();
                    let (y, col) = forward_keeping(
                        x.into_primitive(),
                        weight.into_primitive(),
                        params,
                        wants_weight_grad,
                    );
                    prep.finish((x_state, weight_state, params, col), y)
                }
                OpsKind::UnTracked(prep) => {
                    prep.finish(forward(x.into_primitive(), weight.into_primitive(), params))
                }
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::test_util::{rel_diff, values_of};
    use burn::nn::conv::Conv2dConfig;
    use burn::tensor::Distribution;

    /// pih's path for `conv`, whatever the thread's [`engine`].
    fn pih(conv: &Conv2d, x: Tensor<4>) -> Tensor<4> {
        let [stride, padding] = match conv.padding {
            PaddingConfig2d::Explicit(p, q, _, _) => [conv.stride, [p, q]],
            _ => [conv.stride, [0, 0]],
        };
        pih_conv2d(x, conv.weight.val(), ConvParams { stride, padding })
    }

    #[test]
    fn row_taps_keep_exactly_the_taps_inside_the_image() {
        // (width, stride, padding, kernel)
        for (w, s, p, k) in [
            (7, 1, 1, 3),
            (8, 2, 3, 7),
            (5, 2, 0, 1),
            (4, 2, 1, 3),
            (3, 1, 2, 3),
        ] {
            let g = Geometry::new(
                &[1, 1, 1, w],
                &[1, 1, 1, k],
                ConvParams {
                    stride: [1, s],
                    padding: [0, p],
                },
            );
            for ow in 0..g.wo {
                let (taps, first) = row_taps(&g, ow);
                let want: Vec<usize> = (0..k)
                    .filter(|j| (0..w as isize).contains(&((ow * s + j) as isize - p as isize)))
                    .collect();
                assert_eq!(
                    taps.clone().collect::<Vec<_>>(),
                    want,
                    "{w} {s} {p} {k} {ow}"
                );
                if let Some(&j) = want.first() {
                    assert_eq!(first, ow * s + j - p, "{w} {s} {p} {k} {ow}");
                }
            }
        }
    }

    /// pih's path against Burn flex's convolution, forward and both gradients, on the shapes
    /// ResNet-18 has (7x7/2 stem, 3x3/1, 3x3/2, 1x1/2 projection) and odd sizes.
    #[test]
    fn the_gemm_path_matches_burn_flex_forward_and_backward() {
        let device = Device::flex().autodiff();
        device.seed(7);
        // (batch, c_in, c_out, h, w, kernel, stride, padding)
        let cases = [
            (3, 3, 16, 22, 18, 7, 2, 3),
            (2, 1, 8, 17, 17, 7, 2, 3),
            (4, 16, 16, 9, 9, 3, 1, 1),
            (2, 16, 32, 9, 8, 3, 2, 1),
            (2, 16, 32, 9, 8, 1, 2, 0),
            (5, 32, 64, 2, 2, 3, 1, 1),
            // More planes than PIXELS_FIRST_MAX_PLANES: the forward as W' · colᵀ.
            (3, 24, 80, 4, 5, 3, 1, 1),
            (2, 72, 96, 9, 9, 3, 2, 1),
            (1, 4, 5, 6, 7, 3, 1, 0),
            // 6,400 output columns: the weight gradient split into parts.
            (4, 3, 8, 40, 40, 3, 1, 1),
            (2, 8, 8, 70, 64, 7, 2, 3),
        ];
        for (batch, c_in, c_out, h, w, k, s, p) in cases {
            let conv = Conv2dConfig::new([c_in, c_out], [k, k])
                .with_stride([s, s])
                .with_padding(PaddingConfig2d::Explicit(p, p, p, p))
                .with_bias(false)
                .init(&device);
            let x =
                Tensor::<4>::random([batch, c_in, h, w], Distribution::Normal(0.0, 1.0), &device)
                    .require_grad();
            let y_burn = conv.forward(x.clone());
            let y_pih = pih(&conv, x.clone());
            let mix = Tensor::<4>::random(y_burn.dims(), Distribution::Default, &device);
            assert_eq!(y_pih.dims(), y_burn.dims());
            let fwd = rel_diff(&values_of(y_pih.clone()), &values_of(y_burn.clone()));
            assert!(fwd < 1e-5, "{batch}x{c_in}x{h}x{w} k{k}/{s}: forward {fwd}");
            let grads = |y: Tensor<4>| {
                let g = (y * mix.clone()).sum().backward();
                (
                    values_of(x.grad(&g).expect("input gradient")),
                    values_of(conv.weight.val().grad(&g).expect("weight gradient")),
                )
            };
            let (dx_burn, dw_burn) = grads(y_burn);
            let (dx_pih, dw_pih) = grads(y_pih);
            let dx = rel_diff(&dx_pih, &dx_burn);
            let dw = rel_diff(&dw_pih, &dw_burn);
            assert!(
                dx < 1e-5,
                "{batch}x{c_in}x{h}x{w} k{k}/{s}: input grad {dx}"
            );
            assert!(
                dw < 1e-5,
                "{batch}x{c_in}x{h}x{w} k{k}/{s}: weight grad {dw}"
            );
        }
    }

    /// A pooled `col` buffer comes back holding the last convolution's values: the next
    /// im2col must overwrite all of them, padding included.
    #[test]
    fn a_reused_col_buffer_leaves_nothing_behind() {
        let device = Device::flex();
        device.seed(11);
        let conv = Conv2dConfig::new([6, 4], [3, 3])
            .with_padding(PaddingConfig2d::Explicit(1, 1, 1, 1))
            .with_bias(false)
            .init(&device);
        // Narrow outputs and wide ones.
        for (scale, w) in [(1e3, 9), (1.0, 20), (-7.0, 9), (3.0, 20)] {
            let x = Tensor::<4>::random([3, 6, 11, w], Distribution::Normal(0.0, scale), &device);
            let want = values_of(conv.forward(x.clone()));
            let got = values_of(pih(&conv, x));
            assert!(rel_diff(&got, &want) < 1e-5, "scale {scale}, width {w}");
        }
    }

    /// `conv2d` takes pih's path exactly where it applies, once turned on for the thread.
    #[test]
    fn conv2d_takes_the_pih_path_only_where_it_applies() {
        let flex = Device::flex();
        let x = Tensor::<4>::zeros([1, 3, 8, 8], &flex);
        let plain = Conv2dConfig::new([3, 4], [3, 3])
            .with_padding(PaddingConfig2d::Explicit(1, 1, 1, 1))
            .with_bias(false);
        assert!(
            !takes(&plain.init(&flex), &x),
            "by default: Burn's convolution"
        );
        let guard = use_engine(ConvEngine::Pih);
        assert!(takes(&plain.init(&flex), &x));
        assert!(takes(&plain.init(&flex.clone().autodiff()), &x.clone()));
        assert!(!takes(&plain.clone().with_bias(true).init(&flex), &x));
        assert!(!takes(&plain.clone().with_dilation([2, 2]).init(&flex), &x));
        let asymmetric = plain
            .clone()
            .with_padding(PaddingConfig2d::Explicit(1, 0, 0, 1));
        assert!(!takes(&asymmetric.init(&flex), &x));
        assert!(!takes(&plain.init(&flex), &x.clone().cast(DType::F64)));
        // A kernel wider than the padded input, or planes that do not match: Burn's error.
        let wide = Conv2dConfig::new([3, 4], [11, 11]).with_bias(false);
        assert!(!takes(&wide.init(&flex), &x));
        let other = Conv2dConfig::new([5, 4], [3, 3]).with_bias(false);
        assert!(!takes(&other.init(&flex), &x));
        // Another thread has its own switch, off.
        let conv = plain.init(&flex);
        std::thread::scope(|s| {
            s.spawn(|| assert!(!takes(&conv, &x)));
        });
        // The guard gone, the thread's previous choice is back.
        drop(guard);
        assert!(!takes(&conv, &x));
    }
}
