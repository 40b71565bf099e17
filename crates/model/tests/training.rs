#![allow(clippy::unwrap_used, clippy::expect_used)]
//! A few Adam steps on a tiny config make the loss fall, on every backend in this build.

mod common;

use burn::optim::{AdamConfig, GradientsParams};
use burn::prelude::*;
use model::loss::{cross_entropy, mse};
use model::{Backend, ModelConfig, Objective, PihModel, Prediction, Variant};

const BATCH: usize = 8;
const SIZE: usize = 32;

fn one_hot(classes: &[usize], bins: usize, device: &Device) -> Tensor<2> {
    let mut data = vec![0.0f32; classes.len() * bins];
    for (row, &class) in classes.iter().enumerate() {
        data[row * bins + class] = 1.0;
    }
    Tensor::from_data(TensorData::new(data, [classes.len(), bins]), device)
}

fn loss_of(prediction: Prediction, device: &Device) -> Tensor<1> {
    match prediction {
        Prediction::Bins {
            angle_log_probs,
            radius_log_probs,
        } => {
            let angle: Vec<usize> = (0..BATCH).map(|i| (i * 5) % 16).collect();
            let radius: Vec<usize> = (0..BATCH).map(|i| (i * 3) % 8).collect();
            cross_entropy(angle_log_probs, one_hot(&angle, 16, device))
                + cross_entropy(radius_log_probs, one_hot(&radius, 8, device))
        }
        Prediction::Values {
            angle_cos_sin,
            radius_norm,
        } => {
            let angles: Vec<f32> = (0..BATCH)
                .flat_map(|i| {
                    let a = i as f32 * 0.7;
                    [a.cos(), a.sin()]
                })
                .collect();
            let radii: Vec<f32> = (0..BATCH).map(|i| i as f32 / BATCH as f32).collect();
            mse(
                angle_cos_sin,
                Tensor::from_data(TensorData::new(angles, [BATCH, 2]), device),
            ) + mse(
                radius_norm,
                Tensor::from_data(TensorData::new(radii, [BATCH, 1]), device),
            )
        }
    }
}

/// Trains `steps` Adam steps on one fixed batch; returns the losses.
fn train(backend: Backend, variant: Variant, objective: Objective, steps: usize) -> Vec<f32> {
    let device = backend.device().map(|d| d.autodiff()).unwrap();
    device.seed(7);
    let config = ModelConfig::new(variant)
        .with_width(0.125)
        .with_input_size(SIZE)
        .with_bins(16, 8)
        .with_objective(objective);
    let mut model = PihModel::new(&config, &device).unwrap();
    let mut optim = AdamConfig::new().init();
    let x = common::input(BATCH, SIZE, 3, &device);
    let mut losses = Vec::new();
    for _ in 0..steps {
        let loss = loss_of(model.forward(x.clone()).unwrap(), &device);
        losses.push(common::to_vec(loss.clone())[0]);
        let grads = GradientsParams::from_grads(loss.backward(), &model);
        model = optim.step(3e-3, model, grads);
    }
    losses
}

fn assert_falls(losses: &[f32], what: &str) {
    let first = losses[0];
    let last = *losses.last().unwrap();
    assert!(losses.iter().all(|l| l.is_finite()), "{what}: {losses:?}");
    assert!(last < 0.8 * first, "{what}: loss did not fall: {losses:?}");
}

#[test]
fn loss_falls_on_flex_for_every_variant() {
    for variant in Variant::ALL {
        let losses = train(Backend::Flex, variant, Objective::Classification, 8);
        assert_falls(&losses, &format!("flex {variant}"));
    }
}

#[test]
fn regression_loss_falls_on_flex() {
    let losses = train(Backend::Flex, Variant::Late, Objective::Regression, 8);
    assert_falls(&losses, "flex late regression");
}

#[cfg(feature = "ndarray")]
#[test]
fn loss_falls_on_ndarray() {
    let losses = train(
        Backend::Ndarray,
        Variant::Early,
        Objective::Classification,
        8,
    );
    assert_falls(&losses, "ndarray early");
}

/// Polls a future that resolves without waiting (wgpu's native adapter enumeration).
#[cfg(feature = "wgpu")]
fn ready<F: std::future::Future>(future: F) -> F::Output {
    let mut future = std::pin::pin!(future);
    let mut cx = std::task::Context::from_waker(std::task::Waker::noop());
    loop {
        if let std::task::Poll::Ready(v) = future.as_mut().poll(&mut cx) {
            return v;
        }
        std::thread::yield_now();
    }
}

#[cfg(feature = "wgpu")]
#[test]
fn loss_falls_on_wgpu() {
    use burn::backend::wgpu::graphics::{AutoGraphicsApi, GraphicsApi};
    use burn::backend::wgpu::wgpu;
    // Regression: this passed on whatever adapter wgpu found, OpenGL's llvmpipe included, so
    // "trains on lavapipe" was never what it checked. The default device must come up on
    // Vulkan (on a CPU-only machine: Mesa's lavapipe, a CPU adapter named llvmpipe).
    let api = AutoGraphicsApi::backend();
    assert_eq!(
        api,
        wgpu::Backend::Vulkan,
        "the default wgpu device is not on Vulkan"
    );
    let instance = wgpu::Instance::new(wgpu::InstanceDescriptor {
        backends: api.into(),
        ..wgpu::InstanceDescriptor::new_without_display_handle()
    });
    let adapters = ready(instance.enumerate_adapters(api.into()));
    let info = adapters.first().expect("no Vulkan adapter").get_info();
    eprintln!(
        "wgpu trains on {:?} {} ({:?}, driver {})",
        info.backend, info.name, info.device_type, info.driver
    );
    if info.device_type == wgpu::DeviceType::Cpu {
        assert!(
            info.name.contains("llvmpipe"),
            "a CPU Vulkan adapter that is not lavapipe: {info:?}"
        );
    }
    let losses = train(Backend::Wgpu, Variant::Early, Objective::Classification, 8);
    assert_falls(&losses, "wgpu early");
}

#[test]
fn backends_not_compiled_in_say_which_feature_to_enable() {
    for backend in Backend::ALL {
        match backend.device() {
            Ok(_) => assert!(backend.is_compiled()),
            Err(err) => {
                assert!(!backend.is_compiled());
                assert!(err.to_string().contains("--features"), "{err}");
            }
        }
    }
}
