//! `cargo bench -p model [--features wgpu]`: batch-1 240x240 forward latency of every variant on
//! every backend in the build, and ResNet-18 training steps (forward + backward + Adam) in
//! images/s at batch 16 240x240 and batch 64 64x64.
//!
//! Environment: `PIH_BENCH_BACKENDS=flex,ndarray,wgpu` and `PIH_BENCH_VARIANTS=rgb,late`
//! restrict the grid; `PIH_BENCH_TRAIN=0` skips the training steps.

use std::time::Duration;

use burn::optim::{AdamConfig, GradientsParams};
use burn::prelude::*;
use criterion::{BenchmarkId, Criterion, Throughput, criterion_group, criterion_main};
use model::loss::cross_entropy;
use model::{Backend, ModelConfig, PihModel, Prediction, Variant};

fn selected<T: Copy>(all: &[T], name: impl Fn(T) -> &'static str, var: &str) -> Vec<T> {
    match std::env::var(var) {
        Ok(list) => all
            .iter()
            .copied()
            .filter(|x| list.split(',').any(|n| n.trim() == name(*x)))
            .collect(),
        Err(_) => all.to_vec(),
    }
}

fn backends() -> Vec<Backend> {
    selected(&Backend::compiled(), Backend::name, "PIH_BENCH_BACKENDS")
}

fn input(batch: usize, size: usize, device: &Device) -> Tensor<4> {
    let n = batch * 4 * size * size;
    let data: Vec<f32> = (0..n)
        .map(|i| ((i * 7919) % 255) as f32 / 127.5 - 1.0)
        .collect();
    Tensor::from_data(TensorData::new(data, [batch, 4, size, size]), device)
}

fn sync(prediction: Prediction) {
    let tensor = match prediction {
        Prediction::Bins {
            angle_log_probs, ..
        } => angle_log_probs,
        Prediction::Values { angle_cos_sin, .. } => angle_cos_sin,
    };
    // Reading the result back waits for the backend to finish.
    let _ = tensor.into_data();
}

fn forward(c: &mut Criterion) {
    // Every figure is this CPU's: say which it is.
    println!("CPU: {}", cpu::CpuInfo::detect());
    let variants = selected(&Variant::ALL, Variant::name, "PIH_BENCH_VARIANTS");
    let mut group = c.benchmark_group("forward_b1_240");
    group.sample_size(10);
    group.warm_up_time(Duration::from_secs(2));
    group.measurement_time(Duration::from_secs(5));
    for backend in backends() {
        let Ok(device) = backend.device() else {
            continue;
        };
        for &variant in &variants {
            let config = ModelConfig::new(variant);
            let Ok(model) = PihModel::new(&config, &device) else {
                continue;
            };
            let model = model.valid();
            let x = input(1, 240, &device);
            // First call: kernel selection / shader compilation.
            if let Ok(p) = model.forward(x.clone()) {
                sync(p);
            }
            group.bench_function(BenchmarkId::new(backend.name(), variant.name()), |b| {
                b.iter(|| {
                    if let Ok(p) = model.forward(x.clone()) {
                        sync(p);
                    }
                })
            });
        }
    }
    group.finish();
}

fn train_step(c: &mut Criterion) {
    if std::env::var("PIH_BENCH_TRAIN").is_ok_and(|v| v == "0") {
        return;
    }
    let mut group = c.benchmark_group("train_step_rgb");
    group.sample_size(10);
    group.warm_up_time(Duration::from_secs(1));
    group.measurement_time(Duration::from_secs(20));
    for backend in backends() {
        let Ok(device) = backend.device().map(|d| d.autodiff()) else {
            continue;
        };
        for (batch, size) in [(16usize, 240usize), (64, 64)] {
            let config = ModelConfig::new(Variant::Rgb).with_input_size(size);
            let Ok(model) = PihModel::new(&config, &device) else {
                continue;
            };
            let mut model = Some(model);
            let mut optim = AdamConfig::new().init();
            let x = input(batch, size, &device);
            let mut target = vec![0.0f32; batch * 16];
            for row in 0..batch {
                target[row * 16 + row % 16] = 1.0;
            }
            let target = Tensor::<2>::from_data(TensorData::new(target, [batch, 16]), &device);
            group.throughput(Throughput::Elements(batch as u64));
            let id = BenchmarkId::new(backend.name(), format!("b{batch}_{size}"));
            group.bench_function(id, |b| {
                b.iter(|| {
                    let Some(m) = model.take() else { return };
                    let Ok(Prediction::Bins {
                        angle_log_probs,
                        radius_log_probs,
                    }) = m.forward(x.clone())
                    else {
                        return;
                    };
                    let loss = cross_entropy(angle_log_probs, target.clone())
                        + cross_entropy(radius_log_probs, target.clone());
                    let grads = GradientsParams::from_grads(loss.backward(), &m);
                    let m = optim.step(1e-4, m, grads);
                    // Waiting for one parameter makes the step complete on async backends.
                    if let model::Network::Single(net) = &m.net {
                        let _ = net.backbone.conv1.weight.val().into_data();
                    }
                    model = Some(m);
                })
            });
        }
    }
    group.finish();
}

#[allow(missing_docs)]
mod harness {
    use super::*;
    criterion_group!(benches, forward, train_step);
}
criterion_main!(harness::benches);
