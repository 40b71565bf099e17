//! The native engine against the training-time Burn model, every variant, both head
//! layouts and both objectives, with batch-norm statistics far from their initial values so
//! that folding is exercised.
#![allow(clippy::unwrap_used, clippy::expect_used)]

use burn::module::{Module, ModuleMapper, Param};
use burn::prelude::*;
use burn::tensor::Distribution;
use infer::native::{Kernel, NativeError, NativeModel};
use model::{HeadLayout, ModelConfig, Objective, PihModel, Prediction, Variant};

/// Replaces every 1-D float (batch-norm γ, β, running mean and variance; biases) with
/// values in [0.5, 1.5].
struct Jitter;

impl ModuleMapper for Jitter {
    fn map_float<const D: usize>(&mut self, p: Param<Tensor<D>>) -> Param<Tensor<D>> {
        if D != 1 {
            return p;
        }
        p.map(|t| {
            let device = t.device();
            Tensor::random(t.dims(), Distribution::Uniform(0.5, 1.5), &device)
        })
    }
}

fn model(variant: Variant, heads: HeadLayout, objective: Objective) -> PihModel {
    let device = Device::flex();
    device.seed(7);
    let config = ModelConfig::new(variant)
        .with_width(0.25)
        .with_input_size(32)
        .with_heads(heads)
        .with_objective(objective);
    PihModel::new(&config, &device).unwrap().map(&mut Jitter)
}

fn input(seed: usize) -> Vec<f32> {
    (0..4 * 32 * 32)
        .map(|i| (((i * 7919 + seed * 104_729) % 1000) as f32 / 500.0) - 1.0)
        .collect()
}

/// Burn's outputs for one input, flattened: angle then radius.
fn burn_outputs(model: &PihModel, x: &[f32]) -> (Vec<f32>, Vec<f32>) {
    let t = Tensor::<4>::from_data(TensorData::new(x.to_vec(), [1, 4, 32, 32]), &Device::flex());
    let read = |t: Tensor<2>| t.into_data().try_to_vec::<f32>().unwrap();
    match model.forward(t).unwrap() {
        Prediction::Bins {
            angle_log_probs,
            radius_log_probs,
        } => (read(angle_log_probs), read(radius_log_probs)),
        Prediction::Values {
            angle_cos_sin,
            radius_norm,
        } => (read(angle_cos_sin), read(radius_norm)),
    }
}

fn max_abs_diff(a: &[f32], b: &[f32]) -> f32 {
    assert_eq!(a.len(), b.len());
    a.iter()
        .zip(b)
        .map(|(x, y)| (x - y).abs())
        .fold(0.0, f32::max)
}

fn compare(kernel: Kernel, tolerance: f32) {
    if !kernel.is_available() {
        // This CPU lacks the kernel: check the fallback instead of passing silently — the
        // engine refuses the kernel with a typed error and auto-selection never picks it.
        eprintln!(
            "{} not available on this CPU: checking the refusal and the fallback",
            kernel.name()
        );
        let m = model(Variant::Rgb, HeadLayout::Shared, Objective::Classification);
        match NativeModel::new(&m, kernel) {
            Err(NativeError::KernelUnavailable(name)) => assert_eq!(name, kernel.name()),
            Err(other) => panic!("wrong error for an unavailable kernel: {other}"),
            Ok(_) => panic!("{} built on a CPU without it", kernel.name()),
        }
        assert_ne!(Kernel::best(), kernel);
        assert_ne!(infer::Engine::auto(), infer::Engine::Native(kernel));
        return;
    }
    let cases = [
        (Variant::Rgb, HeadLayout::Shared, Objective::Classification),
        (
            Variant::Depth,
            HeadLayout::Shared,
            Objective::Classification,
        ),
        (
            Variant::Early,
            HeadLayout::Shared,
            Objective::Classification,
        ),
        (Variant::Late, HeadLayout::Shared, Objective::Classification),
        (
            Variant::Parallel,
            HeadLayout::Shared,
            Objective::Classification,
        ),
        (
            Variant::Late,
            HeadLayout::Separate,
            Objective::Classification,
        ),
        (Variant::Rgb, HeadLayout::Shared, Objective::Regression),
        (Variant::Parallel, HeadLayout::Shared, Objective::Regression),
    ];
    for (variant, heads, objective) in cases {
        let m = model(variant, heads, objective);
        let mut native = NativeModel::new(&m, kernel).unwrap();
        for seed in 0..2 {
            let x = input(seed);
            let (angle, radius) = burn_outputs(&m, &x);
            let out = native.forward(&x).unwrap();
            let (da, dr) = (
                max_abs_diff(&out.angle, &angle),
                max_abs_diff(&out.radius, &radius),
            );
            eprintln!(
                "{} {variant:?} {heads:?} {objective:?}: max |Δ| angle {da:.2e}, radius {dr:.2e}",
                kernel.name()
            );
            assert!(
                da <= tolerance && dr <= tolerance,
                "{variant:?} {heads:?} {objective:?} on {}: angle {da}, radius {dr} > {tolerance}",
                kernel.name()
            );
        }
    }
}

#[test]
fn f32_kernel_matches_burn_to_float_rounding() {
    // Folding and reordering sums: differences of float rounding only.
    compare(Kernel::F32, 2e-4);
}

#[test]
fn amx_bf16_kernel_matches_burn_within_bf16_tolerance() {
    // bf16 keeps 8 bits of mantissa: ~0.4 % relative error per input, accumulated in f32
    // over 20 layers. Stated tolerance on log-probabilities and values: 0.05.
    compare(Kernel::AmxBf16, 5e-2);
}

#[test]
fn wrong_input_length_is_a_typed_error() {
    let m = model(Variant::Rgb, HeadLayout::Shared, Objective::Classification);
    let mut native = NativeModel::new(&m, Kernel::F32).unwrap();
    let err = native.forward(&[0.0; 10]).unwrap_err().to_string();
    assert!(err.contains("expected 4096"), "{err}");
}
