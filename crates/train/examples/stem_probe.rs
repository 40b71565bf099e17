//! Why the quarter-width stem runs with a zero 17th filter (`model::resnet` backbone): times
//! the quick start's stem convolution (batch 32, 64x64, 7x7 stride 2, 3 or 1 planes in) on
//! burn-flex with autodiff, forward and backward, with 16 filters (flex's small-channel
//! direct kernel) and with 17 (its im2col + GEMM path); then the stem as the backbone runs it,
//! followed by batch norm, ReLU and max-pool, plain and padded (the 17th plane dropped).
//!
//! `cargo run --release -p train --example stem_probe`
#![allow(clippy::unwrap_used, clippy::expect_used)]

use burn::module::Param;
use burn::nn::pool::MaxPool2dConfig;
use burn::nn::{BatchNormConfig, PaddingConfig2d};
use burn::prelude::*;
use burn::tensor::Distribution;
use burn::tensor::activation::relu;
use burn::tensor::module::conv2d;
use burn::tensor::ops::ConvOptions;
use std::time::Instant;

const RUNS: usize = 20;

/// Best of [`RUNS`] seconds of `forward` (to a scalar) and of its backward pass to `w`.
fn best_times(w: &Param<Tensor<4>>, forward: impl Fn() -> Tensor<1>) -> (f64, f64) {
    let (mut best_forward, mut best_backward) = (f64::MAX, f64::MAX);
    for _ in 0..RUNS {
        let t = Instant::now();
        let s = forward();
        let _: f32 = s.clone().into_scalar();
        best_forward = best_forward.min(t.elapsed().as_secs_f64());
        let t = Instant::now();
        let grads = s.backward();
        let _ = w.val().grad(&grads).expect("weight gradient").into_data();
        best_backward = best_backward.min(t.elapsed().as_secs_f64());
    }
    (best_forward, best_backward)
}

fn main() {
    println!("CPU: {}", cpu::CpuInfo::detect());
    let device = Device::flex().autodiff();
    device.seed(0);
    for channels_in in [3usize, 1] {
        let x = Tensor::<4>::random(
            [32, channels_in, 64, 64],
            Distribution::Normal(0.0, 1.0),
            &device,
        );
        for filters in [16usize, 17] {
            let w = Param::from_tensor(Tensor::<4>::random(
                [filters, channels_in, 7, 7],
                Distribution::Normal(0.0, 0.1),
                &device,
            ));
            let (forward, backward) = best_times(&w, || {
                let options = ConvOptions::new([2, 2], [3, 3], [1, 1], 1);
                conv2d(x.clone(), w.val(), None, options).sum()
            });
            println!(
                "{channels_in} -> {filters} planes: forward {:.2} ms, backward {:.2} ms (best of {RUNS})",
                forward * 1e3,
                backward * 1e3
            );
        }
        let w = Param::from_tensor(Tensor::<4>::random(
            [16, channels_in, 7, 7],
            Distribution::Normal(0.0, 0.1),
            &device,
        ));
        let bn = BatchNormConfig::new(16).init(&device);
        let pool = MaxPool2dConfig::new([3, 3])
            .with_strides([2, 2])
            .with_padding(PaddingConfig2d::Explicit(1, 1, 1, 1))
            .init();
        for padded in [false, true] {
            let (forward, backward) = best_times(&w, || {
                let options = ConvOptions::new([2, 2], [3, 3], [1, 1], 1);
                let y = if padded {
                    let zero = Tensor::zeros([1, channels_in, 7, 7], &device);
                    conv2d(
                        x.clone(),
                        Tensor::cat(vec![w.val(), zero], 0),
                        None,
                        options,
                    )
                    .narrow(1, 0, 16)
                } else {
                    conv2d(x.clone(), w.val(), None, options)
                };
                pool.forward(relu(bn.forward(y))).sum()
            });
            println!(
                "{channels_in} planes, stem + bn + relu + max-pool, {}: forward {:.2} ms, backward {:.2} ms",
                if padded { "padded" } else { "plain" },
                forward * 1e3,
                backward * 1e3
            );
        }
    }
}
