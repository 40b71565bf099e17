//! The network's training-mode batch norms on the flex backend, fused with the ReLU (and the
//! residual sum) that follow them, forward and backward in two passes over NCHW memory.
//!
//! burn-backend 0.22.1's default `batch_norm_train` builds the statistics out of tensor
//! operations: each of the two reductions swaps the batch and channel axes (a full copy), and
//! the normalisation is four more element-wise passes; its backward pass is two more copies and
//! about ten passes, and the ReLU after it two more each way (issue #38's profile: the batch
//! norms' transposes were a third of a training step's copies). [`PihNorm`], a Burn backend
//! extension for `Flex` and `Autodiff<Flex>` like [`crate::conv::PihConv`], computes
//!
//! ```text
//! y = act(γ · (x − μ) / √(σ² + ε) + β [+ residual])        act: ReLU or none
//! ```
//!
//! with the batch's mean `μ` and biased variance `σ²` per channel (returned, for the running
//! statistics), reading each channel's planes where they lie: statistics in one pass over `x`
//! (a second for the centred squares), the output in one more. Its backward pass recomputes the
//! ReLU's mask from `x` (no output kept), sums `dy` and `dy · x̂` per channel in one pass and
//! writes `dx` (and the residual's gradient) in one more.
//!
//! [`batch_norm`], [`batch_norm_relu`] and [`batch_norm_add_relu`] are what the network calls:
//! where [`crate::conv::use_engine`] has chosen [`crate::conv::ConvEngine::Pih`] on the calling
//! thread and the layer trains (an autodiff flex device, f32, training enabled), they take this
//! path and update the running statistics as Burn's `BatchNorm` does; everywhere else they are
//! Burn's `BatchNorm::forward` and `relu`. The two are tested against each other; they agree to
//! float rounding, not bit for bit (the statistics are summed in `f64` here).

use burn::backend::flex::FlexTensor;
use burn::backend::tensor::FloatTensor;
use burn::backend::{Backend as BurnBackend, Dispatch, Flex, backend_extension};
use burn::nn::BatchNorm;
use burn::prelude::*;
use burn::tensor::activation::relu;
use burn::tensor::{DType, TensorData};
use rayon::prelude::*;

use crate::conv::{ConvEngine, engine, flex, is_flex};

/// What follows the normalisation in [`PihNorm::pih_batch_norm_train`].
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct NormParams {
    /// Added to the variance before its square root (Burn's `BatchNorm::epsilon`).
    pub epsilon: f64,
    /// A ReLU on the output (after the residual, where there is one).
    pub relu: bool,
}

/// pih's training-mode batch norm as a Burn backend extension (see the module documentation).
/// Call it through [`batch_norm`] and its siblings, which check the device: the extension has
/// no route to other backends.
#[backend_extension(Flex, Autodiff: cfg(feature = "autodiff"))]
pub trait PihNorm: BurnBackend {
    /// `act(bn(x))` for `x` `[B, C, H, W]` f32 and per-channel `gamma`, `beta`; returns the
    /// output, the batch's mean and its biased variance (`[C]`, not tracked).
    fn pih_batch_norm_train(
        x: FloatTensor<Self>,
        gamma: FloatTensor<Self>,
        beta: FloatTensor<Self>,
        params: NormParams,
    ) -> (FloatTensor<Self>, FloatTensor<Self>, FloatTensor<Self>);

    /// As [`PihNorm::pih_batch_norm_train`], `act(bn(x) + residual)`.
    fn pih_batch_norm_add_train(
        x: FloatTensor<Self>,
        gamma: FloatTensor<Self>,
        beta: FloatTensor<Self>,
        residual: FloatTensor<Self>,
        params: NormParams,
    ) -> (FloatTensor<Self>, FloatTensor<Self>, FloatTensor<Self>);
}

impl PihNorm for Flex {
    fn pih_batch_norm_train(
        x: FlexTensor,
        gamma: FlexTensor,
        beta: FlexTensor,
        params: NormParams,
    ) -> (FlexTensor, FlexTensor, FlexTensor) {
        forward(&x, &gamma, &beta, None, params)
    }

    fn pih_batch_norm_add_train(
        x: FlexTensor,
        gamma: FlexTensor,
        beta: FlexTensor,
        residual: FlexTensor,
        params: NormParams,
    ) -> (FlexTensor, FlexTensor, FlexTensor) {
        forward(&x, &gamma, &beta, Some(&residual), params)
    }
}

/// `bn.forward(x)`: pih's fused path where it applies (see the module documentation).
pub fn batch_norm(bn: &BatchNorm, x: Tensor<4>) -> Tensor<4> {
    match takes(bn, &x, None) {
        true => pih(bn, x, None, false),
        false => bn.forward(x),
    }
}

/// `relu(bn.forward(x))`: pih's fused path where it applies.
pub fn batch_norm_relu(bn: &BatchNorm, x: Tensor<4>) -> Tensor<4> {
    match takes(bn, &x, None) {
        true => pih(bn, x, None, true),
        false => relu(bn.forward(x)),
    }
}

/// `relu(bn.forward(x) + residual)` (a residual block's end): pih's fused path where it
/// applies.
pub fn batch_norm_add_relu(bn: &BatchNorm, x: Tensor<4>, residual: Tensor<4>) -> Tensor<4> {
    match takes(bn, &x, Some(&residual)) {
        true => pih(bn, x, Some(residual), true),
        false => relu(bn.forward(x) + residual),
    }
}

/// Whether the functions above take pih's path for `bn` on `x` on this thread: pih's engine,
/// a training layer on an autodiff flex device, f32, `x` with `bn`'s planes, a residual of
/// `x`'s shape and dtype.
pub fn takes(bn: &BatchNorm, x: &Tensor<4>, residual: Option<&Tensor<4>>) -> bool {
    if engine() != ConvEngine::Pih || !bn.training.is_enabled() {
        return false;
    }
    let (device, gamma) = (x.device(), bn.gamma.val());
    device.is_autodiff()
        && is_flex(&device)
        && x.dtype() == DType::F32
        && gamma.dtype() == DType::F32
        && bn.beta.val().dtype() == DType::F32
        && x.dims()[1] == gamma.dims()[0]
        && residual.is_none_or(|r| r.dims() == x.dims() && r.dtype() == DType::F32)
}

/// The fused op on `x`, and the running statistics updated as `BatchNorm::forward` updates
/// them in training.
fn pih(bn: &BatchNorm, x: Tensor<4>, residual: Option<Tensor<4>>, relu: bool) -> Tensor<4> {
    let device = x.device();
    let params = NormParams {
        epsilon: bn.epsilon,
        relu,
    };
    let (x, gamma, beta) = (
        x.into_dispatch(),
        bn.gamma.val().into_dispatch(),
        bn.beta.val().into_dispatch(),
    );
    let (y, mean, variance) = match residual {
        None => <Dispatch as PihNorm>::pih_batch_norm_train(x, gamma, beta, params),
        Some(r) => <Dispatch as PihNorm>::pih_batch_norm_add_train(
            x,
            gamma,
            beta,
            r.into_dispatch(),
            params,
        ),
    };
    let (mean, variance) = (
        Tensor::<1>::from_dispatch(mean),
        Tensor::<1>::from_dispatch(variance),
    );
    let running_mean = bn
        .running_mean
        .value_sync()
        .to_device(&device)
        .mul_scalar(1.0 - bn.momentum)
        .add(mean.detach().mul_scalar(bn.momentum));
    let running_var = bn
        .running_var
        .value_sync()
        .to_device(&device)
        .mul_scalar(1.0 - bn.momentum)
        .add(variance.detach().mul_scalar(bn.momentum));
    bn.running_mean.update(running_mean.detach());
    bn.running_var.update(running_var.detach());
    Tensor::from_dispatch(y)
}

/// `[B, C, H·W]` of a `[B, C, …]` shape.
fn planes(shape: &[usize]) -> (usize, usize, usize) {
    let (b, c) = (shape.first().copied().unwrap_or(0), shape.get(1).copied());
    let c = c.unwrap_or(0);
    let hw = shape.iter().skip(2).product();
    (b, c, hw)
}

/// Per channel: the normalisation as `(x − μ) · scale + β` (`scale = γ / √(σ² + ε)`), and
/// `1 / √(σ² + ε)`.
struct Affine {
    mean: Vec<f32>,
    scale: Vec<f32>,
    beta: Vec<f32>,
    inv_std: Vec<f32>,
}

impl Affine {
    fn new(gamma: &[f32], beta: &[f32], mean: &[f32], variance: &[f32], epsilon: f64) -> Affine {
        let inv_std: Vec<f32> = variance
            .iter()
            .map(|&v| (1.0 / (f64::from(v) + epsilon).sqrt()) as f32)
            .collect();
        let scale = gamma.iter().zip(&inv_std).map(|(g, s)| g * s).collect();
        Affine {
            mean: mean.to_vec(),
            scale,
            beta: beta.to_vec(),
            inv_std,
        }
    }
}

/// The sum of `values` (eight `f32` lanes, then `f64`).
fn sum(values: &[f32], f: impl Fn(f32) -> f32) -> f64 {
    let mut lanes = [0.0f32; 8];
    let chunks = values.chunks_exact(8);
    let tail: f32 = chunks.remainder().iter().map(|&v| f(v)).sum();
    for chunk in chunks {
        for (lane, &v) in lanes.iter_mut().zip(chunk) {
            *lane += f(v);
        }
    }
    lanes.iter().map(|&l| f64::from(l)).sum::<f64>() + f64::from(tail)
}

/// Channel `c`'s plane of image `b` in a `[B, C, HW]` buffer.
fn plane(values: &[f32], c_count: usize, hw: usize, b: usize, c: usize) -> &[f32] {
    &values[(b * c_count + c) * hw..][..hw]
}

/// The batch's mean and biased variance per channel of `x` `[B, C, HW]`.
fn statistics(x: &[f32], b: usize, c: usize, hw: usize) -> (Vec<f32>, Vec<f32>) {
    let count = (b * hw).max(1) as f64;
    (0..c)
        .into_par_iter()
        .map(|ch| {
            let mean = (0..b)
                .map(|i| sum(plane(x, c, hw, i, ch), |v| v))
                .sum::<f64>()
                / count;
            let m = mean as f32;
            let variance = (0..b)
                .map(|i| sum(plane(x, c, hw, i, ch), |v| (v - m) * (v - m)))
                .sum::<f64>()
                / count;
            (m, variance as f32)
        })
        .unzip()
}

/// The forward pass: output, mean, variance.
fn forward(
    x: &FlexTensor,
    gamma: &FlexTensor,
    beta: &FlexTensor,
    residual: Option<&FlexTensor>,
    params: NormParams,
) -> (FlexTensor, FlexTensor, FlexTensor) {
    let shape = x.layout().shape().clone();
    let (b, c, hw) = planes(&shape);
    let xv = crate::conv::values(x);
    let (mean, variance) = statistics(&xv, b, c, hw);
    let affine = Affine::new(
        &crate::conv::values(gamma),
        &crate::conv::values(beta),
        &mean,
        &variance,
        params.epsilon,
    );
    let residual = residual.map(crate::conv::values);
    let mut y = vec![0.0f32; xv.len()];
    if hw > 0 {
        y.par_chunks_mut(hw).enumerate().for_each(|(index, out)| {
            let ch = index % c;
            let (mean, scale, beta) = (affine.mean[ch], affine.scale[ch], affine.beta[ch]);
            let src = &xv[index * hw..][..hw];
            // `(v − μ) · scale + β`: the expression the backward pass's mask recomputes.
            match &residual {
                Some(r) => {
                    let r = &r[index * hw..][..hw];
                    for ((o, &v), &r) in out.iter_mut().zip(src).zip(r) {
                        *o = (v - mean) * scale + beta + r;
                    }
                }
                None => {
                    for (o, &v) in out.iter_mut().zip(src) {
                        *o = (v - mean) * scale + beta;
                    }
                }
            }
            if params.relu {
                for o in out.iter_mut() {
                    *o = o.max(0.0);
                }
            }
        });
    }
    (
        FlexTensor::from_data(TensorData::new(y, shape)),
        flex(mean, [c]),
        flex(variance, [c]),
    )
}

/// The backward pass's gradients: `dx`, `dγ`, `dβ`, and the residual's when it had one.
struct Grads {
    x: FlexTensor,
    gamma: FlexTensor,
    beta: FlexTensor,
    residual: Option<FlexTensor>,
}

/// One plane's `Σ g` and `Σ g · x̂` of the backward pass, `g` being `dy` behind the ReLU
/// (where `RELU`: `dy` where `(x − μ) · scale + β + r > 0`, else 0).
#[allow(clippy::too_many_arguments)]
fn plane_sums<const RELU: bool>(
    x: &[f32],
    dy: &[f32],
    r: &[f32],
    mean: f32,
    scale: f32,
    beta: f32,
    inv_std: f32,
) -> (f64, f64) {
    let (mut sg, mut sgx) = ([0.0f32; 8], [0.0f32; 8]);
    let step = |k: usize, x: f32, dy: f32, r: f32, sg: &mut [f32; 8], sgx: &mut [f32; 8]| {
        let centred = x - mean;
        let g = if !RELU || centred * scale + beta + r > 0.0 {
            dy
        } else {
            0.0
        };
        sg[k] += g;
        sgx[k] += g * (centred * inv_std);
    };
    let (xs, dys, rs) = (x.chunks_exact(8), dy.chunks_exact(8), r.chunks_exact(8));
    let tail = (xs.remainder(), dys.remainder(), rs.remainder());
    for ((x, dy), r) in xs.zip(dys).zip(rs) {
        for k in 0..8 {
            step(k, x[k], dy[k], r[k], &mut sg, &mut sgx);
        }
    }
    for (k, ((&x, &dy), &r)) in tail.0.iter().zip(tail.1).zip(tail.2).enumerate() {
        step(k, x, dy, r, &mut sg, &mut sgx);
    }
    let total = |lanes: [f32; 8]| lanes.iter().map(|&l| f64::from(l)).sum::<f64>();
    (total(sg), total(sgx))
}

/// One plane's `dx` (and the residual's gradient `g`, where `dres` is given).
#[allow(clippy::too_many_arguments)]
fn plane_grads<const RELU: bool>(
    x: &[f32],
    dy: &[f32],
    r: &[f32],
    dx: &mut [f32],
    mut dres: Option<&mut [f32]>,
    a: &Affine,
    ch: usize,
    means: (f32, f32),
    gamma: f32,
) {
    let (mean, scale, beta, inv) = (a.mean[ch], a.scale[ch], a.beta[ch], a.inv_std[ch]);
    let (mean_g, mean_gx) = means;
    let k = gamma * inv;
    for (i, (((o, &x), &dy), &r)) in dx.iter_mut().zip(x).zip(dy).zip(r).enumerate() {
        let centred = x - mean;
        let g = if !RELU || centred * scale + beta + r > 0.0 {
            dy
        } else {
            0.0
        };
        *o = k * (g - mean_g - centred * inv * mean_gx);
        if let Some(dres) = dres.as_deref_mut() {
            dres[i] = g;
        }
    }
}

/// The backward pass from the forward's input, parameters and statistics.
#[allow(clippy::too_many_arguments)]
fn backward(
    x: &FlexTensor,
    gamma: &FlexTensor,
    beta: &FlexTensor,
    residual: Option<&FlexTensor>,
    mean: &FlexTensor,
    variance: &FlexTensor,
    dy: &FlexTensor,
    params: NormParams,
) -> Grads {
    let shape = x.layout().shape().clone();
    let (b, c, hw) = planes(&shape);
    let (xv, dyv) = (crate::conv::values(x), crate::conv::values(dy));
    let gammav = crate::conv::values(gamma);
    let affine = Affine::new(
        &gammav,
        &crate::conv::values(beta),
        &crate::conv::values(mean),
        &crate::conv::values(variance),
        params.epsilon,
    );
    let has_residual = residual.is_some();
    // Without a residual the mask reads zeros: one plane of them.
    let zeros = if has_residual {
        Vec::new()
    } else {
        vec![0.0f32; hw]
    };
    let residual = residual.map(crate::conv::values);
    let r_plane = |index: usize| -> &[f32] {
        match &residual {
            Some(r) => &r[index * hw..][..hw],
            None => &zeros,
        }
    };
    let plane_of = |index: usize| index * hw..(index + 1) * hw;
    // Per channel: Σ g and Σ g · x̂.
    let (sum_g, sum_gx): (Vec<f64>, Vec<f64>) = (0..c)
        .into_par_iter()
        .map(|ch| {
            let a = &affine;
            (0..b).fold((0.0f64, 0.0f64), |(sg, sgx), image| {
                let index = image * c + ch;
                let span = plane_of(index);
                let (x, dy, r) = (&xv[span.clone()], &dyv[span], r_plane(index));
                let args = (a.mean[ch], a.scale[ch], a.beta[ch], a.inv_std[ch]);
                let (g, gx) = match params.relu {
                    true => plane_sums::<true>(x, dy, r, args.0, args.1, args.2, args.3),
                    false => plane_sums::<false>(x, dy, r, args.0, args.1, args.2, args.3),
                };
                (sg + g, sgx + gx)
            })
        })
        .unzip();
    let count = (b * hw).max(1) as f64;
    let mut dx = vec![0.0f32; xv.len()];
    let mut dres = has_residual.then(|| vec![0.0f32; xv.len()]);
    if hw > 0 {
        let write = |index: usize, out: &mut [f32], res: Option<&mut [f32]>| {
            let ch = index % c;
            let span = plane_of(index);
            let (x, dy, r) = (&xv[span.clone()], &dyv[span], r_plane(index));
            let means = ((sum_g[ch] / count) as f32, (sum_gx[ch] / count) as f32);
            match params.relu {
                true => plane_grads::<true>(x, dy, r, out, res, &affine, ch, means, gammav[ch]),
                false => plane_grads::<false>(x, dy, r, out, res, &affine, ch, means, gammav[ch]),
            }
        };
        match dres.as_mut() {
            Some(dres) => dx
                .par_chunks_mut(hw)
                .zip(dres.par_chunks_mut(hw))
                .enumerate()
                .for_each(|(index, (out, res))| write(index, out, Some(res))),
            None => dx
                .par_chunks_mut(hw)
                .enumerate()
                .for_each(|(index, out)| write(index, out, None)),
        }
    }
    let to_f32 = |sums: Vec<f64>| sums.into_iter().map(|s| s as f32).collect::<Vec<_>>();
    Grads {
        x: FlexTensor::from_data(TensorData::new(dx, shape.clone())),
        gamma: flex(to_f32(sum_gx), [c]),
        beta: flex(to_f32(sum_g), [c]),
        residual: dres.map(|d| FlexTensor::from_data(TensorData::new(d, shape))),
    }
}

#[cfg(feature = "autodiff")]
mod autodiff {
    use burn::backend::Autodiff;
    use burn::backend::AutodiffBackend;
    use burn::backend::autodiff::NodeId;
    use burn::backend::autodiff::checkpoint::base::Checkpointer;
    use burn::backend::autodiff::checkpoint::strategy::CheckpointStrategy;
    use burn::backend::autodiff::grads::Gradients;
    use burn::backend::autodiff::ops::{Backward, Ops, OpsKind};
    use burn::backend::flex::FlexTensor;
    use burn::backend::tensor::FloatTensor;

    use super::{Flex, NormParams, PihNorm, backward, forward};

    /// The backward step of the fused batch norm: `N = 3` parents (`x`, `γ`, `β`), or 4 with
    /// the residual last. Its state: the parents' checkpoints, then the batch's mean and
    /// variance and the op's parameters.
    #[derive(Debug)]
    struct NormBackward<const N: usize>;

    impl<const N: usize> Backward<Flex, N> for NormBackward<N> {
        type State = ([NodeId; N], FlexTensor, FlexTensor, NormParams);

        fn backward(
            self,
            ops: Ops<Self::State, N>,
            grads: &mut Gradients,
            checkpointer: &mut Checkpointer,
        ) {
            let dy = grads.consume::<Flex>(&ops.node);
            let (ids, mean, variance, params) = ops.state;
            let inputs = ids.map(|id| checkpointer.retrieve_node_output::<FlexTensor>(id));
            let [x, gamma, beta, residual @ ..] = inputs.as_slice() else {
                return;
            };
            let g = backward(
                x,
                gamma,
                beta,
                residual.first(),
                &mean,
                &variance,
                &dy,
                params,
            );
            let computed = [Some(g.x), Some(g.gamma), Some(g.beta), g.residual];
            for (node, grad) in ops.parents.into_iter().zip(computed) {
                if let (Some(node), Some(grad)) = (node, grad) {
                    grads.register::<Flex>(node.id, grad);
                }
            }
        }
    }

    /// The fused op's output, mean and variance on `Autodiff<Flex, C>`.
    type Outputs<C> = (
        FloatTensor<Autodiff<Flex, C>>,
        FloatTensor<Autodiff<Flex, C>>,
        FloatTensor<Autodiff<Flex, C>>,
    );

    /// The fused op on `inputs` (`x`, `γ`, `β`[, residual]), recorded with its backward step
    /// where any of them is tracked.
    fn record<C: CheckpointStrategy, const N: usize>(
        inputs: [&FloatTensor<Autodiff<Flex, C>>; N],
        params: NormParams,
    ) -> Outputs<C> {
        let untracked = <Autodiff<Flex, C> as AutodiffBackend>::from_inner;
        // `N` is 3 or 4 (the two callers below): the first three are there.
        let run = || {
            forward(
                inputs[0].primitive(),
                inputs[1].primitive(),
                inputs[2].primitive(),
                inputs.get(3).map(|r| r.primitive()),
                params,
            )
        };
        match NormBackward::<N>
            .prepare::<C>(inputs.map(|t| t.node()))
            .compute_bound()
            .stateful()
        {
            OpsKind::Tracked(mut prep) => {
                let ids = inputs.map(|t| prep.checkpoint(t));
                let (y, mean, variance) = run();
                let state = (ids, mean.clone(), variance.clone(), params);
                (prep.finish(state, y), untracked(mean), untracked(variance))
            }
            OpsKind::UnTracked(prep) => {
                let (y, mean, variance) = run();
                (prep.finish(y), untracked(mean), untracked(variance))
            }
        }
    }

    impl<C: CheckpointStrategy> PihNorm for Autodiff<Flex, C> {
        fn pih_batch_norm_train(
            x: FloatTensor<Self>,
            gamma: FloatTensor<Self>,
            beta: FloatTensor<Self>,
            params: NormParams,
        ) -> (FloatTensor<Self>, FloatTensor<Self>, FloatTensor<Self>) {
            record::<C, 3>([&x, &gamma, &beta], params)
        }

        fn pih_batch_norm_add_train(
            x: FloatTensor<Self>,
            gamma: FloatTensor<Self>,
            beta: FloatTensor<Self>,
            residual: FloatTensor<Self>,
            params: NormParams,
        ) -> (FloatTensor<Self>, FloatTensor<Self>, FloatTensor<Self>) {
            record::<C, 4>([&x, &gamma, &beta, &residual], params)
        }
    }
}

#[cfg(test)]
#[cfg(feature = "autodiff")]
mod tests {
    use super::*;
    use crate::test_util::{rel_diff, values_of};
    use burn::nn::BatchNormConfig;
    use burn::tensor::Distribution;

    /// The gradient of `t` in `g`; a missing one is the test's failure, named.
    fn grad_of<const D: usize>(
        t: &Tensor<D>,
        g: &burn::tensor::Gradients,
        case: &str,
        what: &str,
    ) -> Result<Vec<f32>, String> {
        t.grad(g)
            .map(values_of)
            .ok_or_else(|| format!("{case}: no {what} gradient"))
    }

    /// A batch norm whose γ, β and running statistics are `stats` (not their initial values),
    /// fresh each call so the two paths start alike.
    fn layer(stats: &[Tensor<1>; 4], device: &Device) -> BatchNorm {
        let [gamma, beta, mean, var] = stats.clone();
        let mut bn = BatchNormConfig::new(gamma.dims()[0]).init(device);
        bn.gamma = burn::module::Param::from_tensor(gamma);
        bn.beta = burn::module::Param::from_tensor(beta);
        bn.running_mean = burn::module::RunningState::new(mean);
        bn.running_var = burn::module::RunningState::new(var);
        bn
    }

    /// pih's fused path against Burn's `BatchNorm` (and ReLU, and the residual sum): output,
    /// the gradients of the input, γ, β and the residual, and the running statistics, on the
    /// quick start's shapes (a stem's 32x32 planes to the last stage's 2x2) and odd ones.
    #[test]
    fn the_fused_path_matches_burn_forward_backward_and_running_statistics() -> Result<(), String> {
        let device = Device::flex().autodiff();
        device.seed(5);
        // (batch, channels, h, w)
        let shapes = [
            (16, 16, 32, 32),
            (16, 32, 8, 8),
            (16, 128, 2, 2),
            (3, 5, 7, 3),
            (1, 4, 1, 1),
        ];
        for (b, c, h, w) in shapes {
            for kind in ["bn", "bn_relu", "bn_add_relu"] {
                let x = Tensor::<4>::random([b, c, h, w], Distribution::Normal(0.7, 2.0), &device)
                    .require_grad();
                let residual =
                    Tensor::<4>::random([b, c, h, w], Distribution::Normal(0.0, 1.0), &device)
                        .require_grad();
                let mix = Tensor::<4>::random([b, c, h, w], Distribution::Default, &device);
                let random =
                    |mean: f64| Tensor::<1>::random([c], Distribution::Normal(mean, 0.5), &device);
                let stats = [random(1.0), random(0.0), random(0.0), random(2.0).abs()];
                let run = |pih: bool| {
                    let bn = layer(&stats, &device);
                    let _engine = crate::conv::use_engine(match pih {
                        true => ConvEngine::Pih,
                        false => ConvEngine::Burn,
                    });
                    let r = (kind == "bn_add_relu").then(|| residual.clone());
                    assert_eq!(takes(&bn, &x, r.as_ref()), pih);
                    let y = match kind {
                        "bn" => batch_norm(&bn, x.clone()),
                        "bn_relu" => batch_norm_relu(&bn, x.clone()),
                        _ => batch_norm_add_relu(&bn, x.clone(), residual.clone()),
                    };
                    let g = (y.clone() * mix.clone()).sum().backward();
                    let case = format!("{b}x{c}x{h}x{w} {kind}");
                    let dres = match kind {
                        "bn_add_relu" => Some(grad_of(&residual, &g, &case, "residual")?),
                        _ => None,
                    };
                    Ok::<_, String>((
                        values_of(y),
                        grad_of(&x, &g, &case, "input")?,
                        grad_of(&bn.gamma.val(), &g, &case, "gamma")?,
                        grad_of(&bn.beta.val(), &g, &case, "beta")?,
                        dres,
                        values_of(bn.running_mean.value()),
                        values_of(bn.running_var.value()),
                    ))
                };
                let (burn, pih) = (run(false)?, run(true)?);
                let case = format!("{b}x{c}x{h}x{w} {kind}");
                let close = |what: &str, got: &[f32], want: &[f32], tol: f32| {
                    let d = rel_diff(got, want);
                    assert!(d < tol, "{case}: {what} differs by {d}");
                };
                close("output", &pih.0, &burn.0, 1e-5);
                close("input gradient", &pih.1, &burn.1, 1e-4);
                close("gamma gradient", &pih.2, &burn.2, 1e-4);
                close("beta gradient", &pih.3, &burn.3, 1e-5);
                if let (Some(got), Some(want)) = (&pih.4, &burn.4) {
                    close("residual gradient", got, want, 1e-6);
                }
                close("running mean", &pih.5, &burn.5, 1e-5);
                close("running variance", &pih.6, &burn.6, 1e-5);
            }
        }
        Ok(())
    }

    /// Inference, a frozen layer, Burn's engine, or a residual of another shape: Burn's path.
    #[test]
    fn the_fused_path_is_taken_only_where_it_applies() {
        let train = Device::flex().autodiff();
        let x = Tensor::<4>::zeros([2, 4, 3, 3], &train);
        let bn = BatchNormConfig::new(4).init(&train);
        assert!(!takes(&bn, &x, None), "by default: Burn's batch norm");
        let _engine = crate::conv::use_engine(ConvEngine::Pih);
        assert!(takes(&bn, &x, None));
        assert!(takes(&bn, &x, Some(&x)));
        let other = Tensor::<4>::zeros([2, 4, 3, 2], &train);
        assert!(!takes(&bn, &x, Some(&other)));
        let infer = Device::flex();
        let bn_infer = BatchNormConfig::new(4).init(&infer);
        assert!(!takes(
            &bn_infer,
            &Tensor::<4>::zeros([2, 4, 3, 3], &infer),
            None
        ));
        let mut frozen = bn.clone();
        frozen.training = burn::module::Param::from_bool(false);
        assert!(!takes(&frozen, &x, None));
        let wide = BatchNormConfig::new(5).init(&train);
        assert!(!takes(&wide, &x, None));
        assert!(!takes(&bn, &x.clone().cast(DType::F64), None));
    }
}
