//! The native inference engine: a trained [`PihModel`] compiled into plain loops for one
//! frame at a time, on the CPU, without Burn at run time.
//!
//! Inference-only transformations, each kept within a stated tolerance of the training-time
//! model (the tests measure them):
//! - batch norm folded into the convolution before it (exact up to f32 rounding);
//! - NHWC activations, every convolution one im2col + GEMM with bias, residual and ReLU
//!   fused into its epilogue;
//! - the GEMM on Intel AMX tiles with bf16 inputs and f32 accumulation ([`Kernel::AmxBf16`]),
//!   else in f32 on AVX-512 ([`Kernel::Avx512F32`]) or AVX2 + FMA ([`Kernel::Avx2F32`])
//!   micro-kernels, else portable f32 loops ([`Kernel::F32`]), chosen by the CPU's features
//!   ([`Kernel::best`]);
//! - on the AVX-512 and AVX2 f32 kernels, the 3x3 stride-1 convolutions by Winograd's
//!   F(4x4, 3x3) or F(2x2, 3x3), 4x or 2.25x fewer multiply-adds (exact up to f32 rounding;
//!   [`NativeModel::with_winograd`] turns it off), the filters of layers with few tiles
//!   transformed as they stream;
//! - the two streams of `late` and `parallel` on two threads, a single stream's GEMMs split
//!   over both cores;
//! - opt-in, int8 on AVX2 ([`Kernel::Avx2Int8`]): every convolution on 7-bit activations
//!   (the stem's signed input about a zero point) and per-channel 8-bit weights, the
//!   activation scales measured on calibration frames ([`NativeModel::calibrate`],
//!   [`NativeModel::quantized`]).
//!
//! [`NativeModel::with_profile`] times every step of a frame ([`NativeModel::profile`]): where
//! the time goes on the CPU at hand (the `latency` bench prints it).

mod amx;
mod int8;
mod layers;
mod simd;
mod winograd;

use std::collections::BTreeMap;

use burn::module::Param;
use burn::nn::BatchNorm;
use burn::nn::Linear;
use burn::nn::conv::Conv2d;
use burn::prelude::*;
use model::resnet::{BasicBlock, ResNet18};
use model::{Network, SingleStream};
use model::{Objective, PihModel};

pub use amx::NO_AMX_ENV;
pub use cpu::CpuInfo;
use layers::{Act, Conv, Dense, Scratch, global_avg_pool, log_softmax, max_pool_3x3_s2};
pub use layers::{KERNEL_ENV, Kernel, UnknownKernel};

/// Errors building the native engine from a model.
#[derive(Debug, thiserror::Error)]
#[non_exhaustive]
pub enum NativeError {
    /// A tensor could not be read back from the backend.
    #[error("reading tensor {name}: {reason}")]
    Read {
        /// Which tensor.
        name: String,
        /// Why.
        reason: String,
    },
    /// The model has a layer this engine does not implement.
    #[error("unsupported layer {name}: {reason}")]
    Unsupported {
        /// Which layer.
        name: String,
        /// Why.
        reason: String,
    },
    /// The requested kernel does not run on this machine.
    #[error("the {0} kernel is not available on this CPU/OS")]
    KernelUnavailable(&'static str),
    /// The kernel runs only with activation scales measured on calibration frames.
    #[error(
        "the {0} kernel needs a calibration: build the model with NativeModel::quantized \
         (Estimator: `infer --run RUN --dataset DATA --calibrate` writes RUN/int8.json)"
    )]
    NeedsCalibration(&'static str),
    /// The calibration does not fit the model.
    #[error("calibration: {0}")]
    Calibration(String),
    /// The input has the wrong length.
    #[error("input of {found} values, expected {expected} (4 planes of {size}x{size})")]
    Input {
        /// Values given.
        found: usize,
        /// Values expected.
        expected: usize,
        /// The model's input size.
        size: usize,
    },
}

fn read<const D: usize>(t: Tensor<D>, name: &str) -> Result<Vec<f32>, NativeError> {
    t.into_data()
        .try_to_vec::<f32>()
        .map_err(|e| NativeError::Read {
            name: name.to_owned(),
            reason: format!("{e:?}"),
        })
}

fn param<const D: usize>(p: &Param<Tensor<D>>, name: &str) -> Result<Vec<f32>, NativeError> {
    read(p.val(), name)
}

fn conv_bn(conv: &Conv2d, bn: &BatchNorm, name: &str, kernel: Kernel) -> Result<Conv, NativeError> {
    let [cout, cin, kh, kw] = conv.weight.val().dims();
    let unsupported = |reason: &str| NativeError::Unsupported {
        name: name.to_owned(),
        reason: reason.to_owned(),
    };
    if kh != kw || conv.groups != 1 || conv.dilation != [1, 1] || conv.stride[0] != conv.stride[1] {
        return Err(unsupported(
            "only square, ungrouped, undilated convolutions",
        ));
    }
    let pad = match conv.padding {
        burn::nn::PaddingConfig2d::Explicit(a, b, c, d) if a == b && b == c && c == d => a,
        burn::nn::PaddingConfig2d::Valid => 0,
        _ => return Err(unsupported("only symmetric explicit padding")),
    };
    let weight = param(&conv.weight, name)?;
    let gamma = param(&bn.gamma, name)?;
    let mut beta = param(&bn.beta, name)?;
    let mean = read(bn.running_mean.value(), name)?;
    let var = read(bn.running_var.value(), name)?;
    if let Some(bias) = &conv.bias {
        // conv bias b feeds the batch norm: β' = β + γ·b/√(σ²+ε), i.e. shift μ by −b.
        let b = param(bias, name)?;
        for o in 0..cout {
            let scale = gamma[o] / (var[o] + bn.epsilon as f32).sqrt();
            beta[o] += b[o] * scale;
        }
    }
    if weight.len() != cout * cin * kh * kw || gamma.len() != cout || var.len() != cout {
        return Err(unsupported("weight and batch-norm sizes disagree"));
    }
    let mut folded = Conv::folded(
        &weight,
        [cout, cin, kh],
        conv.stride[0],
        pad,
        &gamma,
        &beta,
        &mean,
        &var,
        bn.epsilon,
        kernel,
    );
    folded.name = name.to_owned();
    Ok(folded)
}

fn dense(linear: &Linear, name: &str) -> Result<Dense, NativeError> {
    let [inputs, outputs] = linear.weight.val().dims();
    Ok(Dense {
        inputs,
        outputs,
        weight: param(&linear.weight, name)?,
        bias: match &linear.bias {
            Some(b) => param(b, name)?,
            None => vec![0.0; outputs],
        },
    })
}

#[derive(Debug)]
struct Block {
    conv1: Conv,
    conv2: Conv,
    down: Option<Conv>,
}

/// Threads a [`NativeModel`] runs a frame on unless [`NativeModel::with_threads`] says
/// otherwise: the two cores of the robot PCs the project targets.
pub const DEFAULT_THREADS: usize = 2;

/// One ResNet-18 backbone on a range of input planes, with its scratch buffers.
#[derive(Debug)]
struct Backbone {
    first_plane: usize,
    stem: Conv,
    blocks: Vec<Block>,
    scratch: Scratch,
    /// Activations reused from layer to layer: input, hidden, identity, output.
    acts: [Act; 4],
    /// While profiling ([`NativeModel::with_profile`]): each step's time in the last frame.
    profile: Option<Vec<LayerTime>>,
}

/// One step of a backbone and its wall time in the last frame run with profiling on
/// ([`NativeModel::with_profile`]).
#[derive(Debug, Clone, PartialEq)]
pub struct LayerTime {
    /// Its place in the model, e.g. `net.rgb.layer4.1.conv2` or `net.rgb.maxpool`.
    pub name: String,
    /// What ran, e.g. `3x3/1 256->256 at 15x15, winograd F(4x4,3x3)`.
    pub what: String,
    /// Wall time, on the thread that ran the step (with its helpers, where it splits).
    pub time: std::time::Duration,
}

/// Times the steps of a frame into a profile, when there is one.
struct Laps<'a>(Option<(&'a mut Vec<LayerTime>, std::time::Instant)>);

impl Laps<'_> {
    fn lap(&mut self, name: impl FnOnce() -> String, what: impl FnOnce() -> String) {
        if let Some((profile, since)) = &mut self.0 {
            let now = std::time::Instant::now();
            profile.push(LayerTime {
                name: name(),
                what: what(),
                time: now - *since,
            });
            *since = now;
        }
    }
}

impl Backbone {
    fn new(
        net: &ResNet18,
        first_plane: usize,
        name: &str,
        kernel: Kernel,
    ) -> Result<Self, NativeError> {
        let stem = conv_bn(&net.conv1, &net.bn1, &format!("{name}.conv1"), kernel)?;
        let block = |b: &BasicBlock, n: String| -> Result<Block, NativeError> {
            Ok(Block {
                conv1: conv_bn(&b.conv1, &b.bn1, &format!("{n}.conv1"), kernel)?,
                conv2: conv_bn(&b.conv2, &b.bn2, &format!("{n}.conv2"), kernel)?,
                down: match &b.downsample {
                    Some(d) => Some(conv_bn(&d.conv, &d.bn, &format!("{n}.downsample"), kernel)?),
                    None => None,
                },
            })
        };
        let mut blocks = Vec::new();
        for (stage, layer) in [&net.layer1, &net.layer2, &net.layer3, &net.layer4]
            .into_iter()
            .enumerate()
        {
            for (i, b) in layer.iter().enumerate() {
                blocks.push(block(b, format!("{name}.layer{}.{i}", stage + 1))?);
            }
        }
        Ok(Self {
            first_plane,
            stem,
            blocks,
            scratch: Scratch::default(),
            acts: Default::default(),
            profile: None,
        })
    }

    /// The input side of every convolution on a `size × size` input, in the order of
    /// [`Backbone::convs_mut`]: the one walk of the network's shapes that the FLOP count and
    /// the Winograd plan share.
    fn conv_inputs(&self, size: usize) -> Vec<usize> {
        let mut sizes = vec![size];
        let mut h = (self.stem.out_size(size) + 2 - 3) / 2 + 1;
        for b in &self.blocks {
            if b.down.is_some() {
                sizes.push(h);
            }
            sizes.push(h);
            let mid = b.conv1.out_size(h);
            sizes.push(mid);
            h = b.conv2.out_size(mid);
        }
        sizes
    }

    /// Floating-point operations of the convolutions on a `size × size` input: 2 per
    /// multiply-add, the count a fp32 floor divides by the CPU's peak.
    fn flops(&self, size: usize) -> u64 {
        let inputs = self.conv_inputs(size);
        self.convs()
            .zip(inputs)
            .map(|(c, h)| {
                let ho = c.out_size(h);
                2 * (ho * ho * c.kernel * c.kernel * c.cin * c.cout) as u64
            })
            .sum()
    }

    /// Gives every 3x3 stride-1 convolution the Winograd form for its output on a `size ×
    /// size` input ([`Conv::set_winograd`]), or drops them all (`on = false`).
    fn set_winograd(&mut self, on: bool, size: usize) {
        let inputs = self.conv_inputs(size);
        for (c, h) in self.convs_mut().zip(inputs) {
            let ho = c.out_size(h);
            c.set_winograd(on, (ho, ho));
        }
    }

    /// Every convolution, in the order `forward` runs them (as [`Backbone::convs_mut`]).
    fn convs(&self) -> impl Iterator<Item = &Conv> {
        std::iter::once(&self.stem).chain(
            self.blocks
                .iter()
                .flat_map(|b| b.down.iter().chain([&b.conv1, &b.conv2])),
        )
    }

    /// Every convolution, in the order `forward` runs them (stem; per block the
    /// downsample, conv1, conv2): the order of [`Scratch::observed`].
    fn convs_mut(&mut self) -> impl Iterator<Item = &mut Conv> {
        std::iter::once(&mut self.stem).chain(
            self.blocks
                .iter_mut()
                .flat_map(|b| b.down.iter_mut().chain([&mut b.conv1, &mut b.conv2])),
        )
    }

    /// Pooled features of the planar RGB-D input `[4][size][size]`.
    fn forward(&mut self, input: &[f32], size: usize, kernel: Kernel, threads: usize) -> Vec<f32> {
        let Backbone {
            first_plane,
            stem,
            blocks,
            scratch: s,
            acts: [x, h, id, y],
            profile,
        } = self;
        let mut laps = Laps(profile.as_mut().map(|p| {
            p.clear();
            (p, std::time::Instant::now())
        }));
        if let Some((_, next)) = &mut s.observed {
            *next = 0;
        }
        let (plane, planes) = (size * size, stem.cin);
        let amx = kernel == Kernel::AmxBf16;
        let prefix = stem.name.strip_suffix("conv1").unwrap_or(&stem.name);
        h.reshape(size, size, planes, false);
        for p in 0..planes {
            let src = &input[(*first_plane + p) * plane..(*first_plane + p + 1) * plane];
            for (i, &v) in src.iter().enumerate() {
                h.data[i * planes + p] = v;
            }
        }
        if amx {
            h.fill16();
        }
        laps.lap(
            || format!("{prefix}input"),
            || format!("{planes} planes to NHWC"),
        );
        let what = |c: &Conv, x: &Act| c.describe(kernel, x.h, x.w);
        stem.forward(h, None, true, kernel, threads, s, y);
        laps.lap(|| stem.name.clone(), || what(stem, h));
        max_pool_3x3_s2(y, x, s);
        if amx {
            x.fill16();
        }
        laps.lap(
            || format!("{prefix}maxpool"),
            || format!("3x3/2 at {}x{}", x.h, x.w),
        );
        for b in blocks.iter() {
            let identity = match &b.down {
                Some(d) => {
                    d.forward(x, None, false, kernel, threads, s, id);
                    laps.lap(|| d.name.clone(), || what(d, x));
                    &*id
                }
                None => &*x,
            };
            b.conv1.forward(x, None, true, kernel, threads, s, h);
            laps.lap(|| b.conv1.name.clone(), || what(&b.conv1, x));
            b.conv2
                .forward(h, Some(identity), true, kernel, threads, s, y);
            laps.lap(|| b.conv2.name.clone(), || what(&b.conv2, h));
            std::mem::swap(x, y);
        }
        let features = global_avg_pool(x);
        laps.lap(
            || format!("{prefix}avgpool"),
            || format!("global at {}x{}", x.h, x.w),
        );
        features
    }
}

#[derive(Debug)]
struct Heads {
    angle: Option<Dense>,
    radius: Option<Dense>,
}

impl Heads {
    fn new(heads: &model::Heads, name: &str) -> Result<Self, NativeError> {
        Ok(Self {
            angle: match &heads.angle {
                Some(l) => Some(dense(l, &format!("{name}.angle"))?),
                None => None,
            },
            radius: match &heads.radius {
                Some(l) => Some(dense(l, &format!("{name}.radius"))?),
                None => None,
            },
        })
    }

    /// Normalised outputs (log-probabilities for classification).
    fn forward(&self, features: &[f32], classify: bool) -> Outputs {
        let run = |d: &Option<Dense>| {
            d.as_ref().map(|d| {
                let mut out = d.forward(features);
                if classify {
                    log_softmax(&mut out);
                }
                out
            })
        };
        Outputs {
            angle: run(&self.angle),
            radius: run(&self.radius),
        }
    }
}

#[derive(Debug, Default)]
struct Outputs {
    angle: Option<Vec<f32>>,
    radius: Option<Vec<f32>>,
}

#[derive(Debug)]
enum Net {
    Single(Backbone, Heads),
    Late(Backbone, Backbone, Heads),
    Parallel((Backbone, Heads), (Backbone, Heads)),
}

fn single(s: &SingleStream, name: &str, kernel: Kernel) -> Result<(Backbone, Heads), NativeError> {
    Ok((
        Backbone::new(&s.backbone, s.first_plane, name, kernel)?,
        Heads::new(&s.heads, name)?,
    ))
}

/// Runs two closures, side by side on rayon's pool when `parallel`. Each may split its own
/// work further (its convolutions on `threads` threads): a part neither thread has taken is
/// run by the one that made it, and a thread whose side is done takes the other side's
/// parts, so two streams of unequal cost (`late`'s `rgb` and depth stems) or a core slowed
/// by other load share the work out. A panic in either (a bug) is propagated, not swallowed.
fn both<A: Send, B: Send>(
    parallel: bool,
    a: impl FnOnce() -> A + Send,
    b: impl FnOnce() -> B + Send,
) -> (A, B) {
    if parallel {
        rayon::join(a, b)
    } else {
        (a(), b())
    }
}

impl Net {
    fn backbones_mut(&mut self) -> Vec<&mut Backbone> {
        match self {
            Net::Single(b, _) => vec![b],
            Net::Late(a, b, _) | Net::Parallel((a, _), (b, _)) => vec![a, b],
        }
    }

    fn backbones(&self) -> Vec<&Backbone> {
        match self {
            Net::Single(b, _) => vec![b],
            Net::Late(a, b, _) | Net::Parallel((a, _), (b, _)) => vec![a, b],
        }
    }

    fn flops(&self, size: usize) -> u64 {
        match self {
            Net::Single(b, _) => b.flops(size),
            Net::Late(a, b, _) | Net::Parallel((a, _), (b, _)) => a.flops(size) + b.flops(size),
        }
    }

    fn new(net: &Network, name: &str, kernel: Kernel) -> Result<Self, NativeError> {
        Ok(match net {
            Network::Single(s) => {
                let (b, h) = single(s, name, kernel)?;
                Net::Single(b, h)
            }
            Network::Late(l) => Net::Late(
                Backbone::new(&l.rgb, 0, &format!("{name}.rgb"), kernel)?,
                Backbone::new(&l.depth, 3, &format!("{name}.depth"), kernel)?,
                Heads::new(&l.heads, name)?,
            ),
            Network::Parallel(p) => Net::Parallel(
                single(&p.rgb, &format!("{name}.rgb"), kernel)?,
                single(&p.depth, &format!("{name}.depth"), kernel)?,
            ),
        })
    }

    fn forward(
        &mut self,
        input: &[f32],
        size: usize,
        kernel: Kernel,
        threads: usize,
        classify: bool,
    ) -> Outputs {
        let parallel = threads > 1;
        match self {
            Net::Single(b, h) => h.forward(&b.forward(input, size, kernel, threads), classify),
            Net::Late(rgb, depth, h) => {
                let (fr, fd) = both(
                    parallel,
                    || rgb.forward(input, size, kernel, threads),
                    || depth.forward(input, size, kernel, threads),
                );
                let features: Vec<f32> = fr.into_iter().chain(fd).collect();
                h.forward(&features, classify)
            }
            Net::Parallel((rb, rh), (db, dh)) => {
                let (fr, fd) = both(
                    parallel,
                    || rb.forward(input, size, kernel, threads),
                    || db.forward(input, size, kernel, threads),
                );
                let (a, b) = (rh.forward(&fr, classify), dh.forward(&fd, classify));
                let combine = |a: Option<Vec<f32>>, b: Option<Vec<f32>>| match (a, b) {
                    (Some(a), Some(b)) => Some(
                        a.iter()
                            .zip(&b)
                            .map(|(&x, &y)| {
                                if classify {
                                    // log of the mean of the two probability vectors
                                    let m = x.max(y);
                                    m + ((x - m).exp() + (y - m).exp()).ln()
                                        - std::f32::consts::LN_2
                                } else {
                                    (x + y) / 2.0
                                }
                            })
                            .collect(),
                    ),
                    _ => None,
                };
                Outputs {
                    angle: combine(a.angle, b.angle),
                    radius: combine(a.radius, b.radius),
                }
            }
        }
    }
}

/// What the native engine returns for one frame, as [`model::Prediction`] holds it for a
/// batch: log-probabilities over the bins, or the regression values.
#[derive(Debug, Clone, PartialEq)]
pub struct NativeOutput {
    /// Angle log-probabilities `[angle_bins]`, or `(cos α, sin α)`.
    pub angle: Vec<f32>,
    /// Radius log-probabilities `[radius_bins]`, or `[r / r_max]`.
    pub radius: Vec<f32>,
    /// Classification (bins) or regression (values).
    pub objective: Objective,
}

impl NativeOutput {
    /// Decodes the output as [`model::decode::decode_prediction`] does.
    pub fn decode(&self, r_max_mm: f32, threshold: f32) -> model::decode::Decoded {
        match self.objective {
            Objective::Classification => {
                let angle: Vec<f32> = self.angle.iter().map(|v| v.exp()).collect();
                let radius: Vec<f32> = self.radius.iter().map(|v| v.exp()).collect();
                model::decode::decode_bins(&angle, &radius, r_max_mm, threshold)
            }
            Objective::Regression => model::decode::decode_values(
                [
                    self.angle.first().copied().unwrap_or(0.0),
                    self.angle.get(1).copied().unwrap_or(0.0),
                ],
                self.radius.first().copied().unwrap_or(0.0),
                r_max_mm,
            ),
        }
    }
}

/// A [`PihModel`] compiled for batch-1 CPU inference. See the module docs.
#[derive(Debug)]
pub struct NativeModel {
    net: Net,
    radius_net: Option<Net>,
    objective: Objective,
    input_size: usize,
    kernel: Kernel,
    threads: usize,
}

impl NativeModel {
    /// Compiles `model` (read once from its backend) for `kernel`. [`Kernel::Avx2Int8`]
    /// needs a calibration: see [`NativeModel::quantized`].
    pub fn new(model: &PihModel, kernel: Kernel) -> Result<Self, NativeError> {
        if kernel == Kernel::Avx2Int8 {
            return Err(NativeError::NeedsCalibration(kernel.name()));
        }
        Self::build(model, kernel)
    }

    /// The largest input value of every convolution of `model` over `inputs` (planar
    /// RGB-D inputs, as [`NativeModel::forward`] takes), run in f32: what
    /// [`NativeModel::quantized`] sets the activation scales from. Use frames like those
    /// the model will see, e.g. a few hundred of its training split.
    pub fn calibrate<'a>(
        model: &PihModel,
        inputs: impl IntoIterator<Item = &'a [f32]>,
    ) -> Result<Calibration, NativeError> {
        let kernel = if Kernel::Avx2F32.is_available() {
            Kernel::Avx2F32
        } else {
            Kernel::F32
        };
        let mut native = Self::build(model, kernel)?;
        for b in native.backbones_mut() {
            b.scratch.observed = Some((Vec::new(), 0));
        }
        let mut frames = 0;
        for input in inputs {
            native.forward(input)?;
            frames += 1;
        }
        if frames == 0 {
            return Err(NativeError::Calibration("no calibration frames".into()));
        }
        let (mut input_max, mut input_abs_max) = (BTreeMap::new(), BTreeMap::new());
        for b in native.backbones_mut() {
            let observed = b
                .scratch
                .observed
                .take()
                .map(|(m, _)| m)
                .unwrap_or_default();
            for (conv, [max, abs]) in b.convs_mut().zip(observed) {
                input_max.insert(conv.name.clone(), max);
                input_abs_max.insert(conv.name.clone(), abs);
            }
        }
        Ok(Calibration {
            frames,
            input_max,
            input_abs_max,
        })
    }

    /// Compiles `model` for [`Kernel::Avx2Int8`]: every convolution the int8 kernel takes
    /// quantised, its input scale from `calibration`, the rest in f32 on AVX2. The stem,
    /// whose input is the signed normalised image, is quantised about a zero point from the
    /// largest absolute input; a calibration written before those were recorded leaves it
    /// in f32.
    pub fn quantized(model: &PihModel, calibration: &Calibration) -> Result<Self, NativeError> {
        let kernel = Kernel::Avx2Int8;
        let mut native = Self::build(model, kernel)?;
        let mut quantized = 0;
        for b in native.backbones_mut() {
            let stem = &mut b.stem;
            match calibration.input_abs_max.get(&stem.name) {
                Some(&abs) if stem.quantize_signed(abs) => quantized += 1,
                Some(_) => {}
                None => log::info!(
                    "int8: {} stays in f32 (its calibration predates signed inputs; \
                     recalibrate to quantise it)",
                    stem.name
                ),
            }
            for conv in b.convs_mut().skip(1) {
                let max = calibration
                    .input_max
                    .get(&conv.name)
                    .copied()
                    .ok_or_else(|| {
                        NativeError::Calibration(format!(
                            "no input range for {} (a calibration of another model?)",
                            conv.name
                        ))
                    })?;
                if conv.quantize(max) {
                    quantized += 1;
                }
            }
        }
        log::debug!("int8: {quantized} convolutions quantised");
        Ok(native)
    }

    fn build(model: &PihModel, kernel: Kernel) -> Result<Self, NativeError> {
        if !kernel.is_available() {
            return Err(NativeError::KernelUnavailable(kernel.name()));
        }
        let native = Self {
            net: Net::new(&model.net, "net", kernel)?,
            radius_net: match &model.radius_net {
                Some(n) => Some(Net::new(n, "radius_net", kernel)?),
                None => None,
            },
            objective: model.config().objective,
            input_size: model.config().input_size,
            kernel,
            threads: DEFAULT_THREADS,
        };
        Ok(native.with_winograd(true))
    }

    /// Every backbone, of the network and of the radius network.
    fn backbones_mut(&mut self) -> Vec<&mut Backbone> {
        let mut all = self.net.backbones_mut();
        if let Some(r) = &mut self.radius_net {
            all.extend(r.backbones_mut());
        }
        all
    }

    /// [`NativeModel::backbones_mut`], to read.
    fn backbones(&self) -> Vec<&Backbone> {
        let mut all = self.net.backbones();
        if let Some(r) = &self.radius_net {
            all.extend(r.backbones());
        }
        all
    }

    /// Convolutions that run on the int8 kernel.
    pub fn quantized_convs(&self) -> usize {
        self.backbones()
            .into_iter()
            .map(|b| b.convs().filter(|c| c.is_quantized()).count())
            .sum()
    }

    /// The kernel the convolutions run on.
    pub fn kernel(&self) -> Kernel {
        self.kernel
    }

    /// Floating-point operations of one frame's convolutions, 2 per multiply-add (pools and
    /// heads not counted): what a fp32 floor divides by a CPU's peak.
    pub fn conv_flops(&self) -> u64 {
        let size = self.input_size;
        self.net.flops(size) + self.radius_net.as_ref().map_or(0, |n| n.flops(size))
    }

    /// Threads per frame ([`DEFAULT_THREADS`] unless set).
    pub fn threads(&self) -> usize {
        self.threads
    }

    /// Threads per frame (default 2, this machine's cores): single streams split each
    /// convolution's rows (or output channels, where its weights outweigh its output) over
    /// them; `late` and `parallel` run their two streams side by side, each splitting its
    /// convolutions the same way, so that a thread done with its stream takes over parts of
    /// the other's. 1 runs everything on the calling thread.
    pub fn with_threads(mut self, threads: usize) -> Self {
        self.threads = threads.clamp(1, 2);
        self
    }

    /// Whether the 3x3, stride-1 convolutions may run by Winograd's F(4x4, 3x3) or
    /// F(2x2, 3x3) (the default on the AVX-512 and AVX2 f32 kernels, where it saves
    /// multiplies): `false` runs every layer as a direct convolution, the reference to compare
    /// or time it against.
    pub fn with_winograd(mut self, on: bool) -> Self {
        let size = self.input_size;
        for b in self.backbones_mut() {
            b.set_winograd(on, size);
        }
        self
    }

    /// Times every step of each frame (`true`) or none (`false`, the default): see
    /// [`NativeModel::profile`].
    pub fn with_profile(mut self, on: bool) -> Self {
        self.set_profile(on);
        self
    }

    /// [`NativeModel::with_profile`] in place.
    pub fn set_profile(&mut self, on: bool) {
        for b in self.backbones_mut() {
            b.profile = on.then(Vec::new);
        }
    }

    /// Each backbone step's wall time in the last frame, in the order they ran (backbone by
    /// backbone: `late`'s and `parallel`'s two run side by side, so their times overlap, and
    /// a thread waiting for a part of its own step may run a part of the other stream's
    /// meanwhile, which then counts in both); empty unless [`NativeModel::with_profile`]
    /// turned it on. A step's time is the wall time from the end of the step before, so they
    /// add up to the backbone's.
    pub fn profile(&self) -> Vec<LayerTime> {
        self.backbones()
            .into_iter()
            .flat_map(|b| b.profile.iter().flatten().cloned())
            .collect()
    }

    /// Convolutions that have a Winograd form (they take it where their output is large
    /// enough next to their weights).
    pub fn winograd_convs(&self) -> usize {
        self.backbones()
            .into_iter()
            .map(|b| b.convs().filter(|c| c.has_winograd()).count())
            .sum()
    }

    /// Runs one planar RGB-D input `[4][input_size][input_size]` (what
    /// [`data::preprocess_into`] writes).
    pub fn forward(&mut self, input: &[f32]) -> Result<NativeOutput, NativeError> {
        let size = self.input_size;
        let expected = model::INPUT_PLANES * size * size;
        if input.len() != expected {
            return Err(NativeError::Input {
                found: input.len(),
                expected,
                size,
            });
        }
        let classify = self.objective == Objective::Classification;
        let (kernel, threads) = (self.kernel, self.threads);
        let (out, radius_out) = match &mut self.radius_net {
            None => (
                self.net.forward(input, size, kernel, threads, classify),
                None,
            ),
            Some(radius_net) => {
                let net = &mut self.net;
                let (a, r) = both(
                    threads > 1,
                    || net.forward(input, size, kernel, threads, classify),
                    || radius_net.forward(input, size, kernel, threads, classify),
                );
                (a, Some(r))
            }
        };
        let missing = |head: &str| NativeError::Unsupported {
            name: head.to_owned(),
            reason: "the network has no such head".into(),
        };
        let angle = out.angle.ok_or_else(|| missing("angle"))?;
        let radius = match radius_out {
            Some(r) => r.radius,
            None => out.radius,
        }
        .ok_or_else(|| missing("radius"))?;
        Ok(NativeOutput {
            angle,
            radius,
            objective: self.objective,
        })
    }
}

/// The activation ranges [`NativeModel::quantized`] needs: per convolution (by its name in
/// the model, e.g. `net.layer2.0.conv1`), the largest input value seen on the calibration
/// frames. Saved as JSON next to a run (`int8.json`).
#[derive(Debug, Clone, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct Calibration {
    /// Frames it was measured on.
    pub frames: usize,
    /// Largest input value, per convolution.
    pub input_max: BTreeMap<String, f32>,
    /// Largest absolute input value, per convolution: the signed stem's range (empty in
    /// calibrations written before it was recorded).
    #[serde(default)]
    pub input_abs_max: BTreeMap<String, f32>,
}
