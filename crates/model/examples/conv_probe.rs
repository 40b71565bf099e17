//! `cargo run --release -p model --features autodiff --example conv_probe -- [BATCH] [paper]`:
//! one convolution's forward and forward + backward time, Burn flex's path against pih's
//! (`model::conv`), on the quick-start network's shapes (batch 16, one replica's share of 32),
//! or with `paper` on the paper network's (full width, 240x240) first stages.
use std::time::Instant;

use burn::nn::PaddingConfig2d;
use burn::nn::conv::Conv2dConfig;
use burn::prelude::*;
use burn::tensor::Distribution;

/// The training binary's allocator (`crates/train/src/main.rs`).
#[global_allocator]
static ALLOCATOR: heap::MiMalloc = heap::MiMalloc;

fn main() {
    heap::keep_freed_memory();
    let device = Device::flex().autodiff();
    let batch: usize = std::env::args()
        .nth(1)
        .and_then(|a| a.parse().ok())
        .unwrap_or(16);
    // (c_in, c_out, size, kernel, stride, padding)
    let quickstart = [
        (3, 16, 64, 7, 2, 3),
        (1, 16, 64, 7, 2, 3),
        (16, 16, 16, 3, 1, 1),
        (16, 32, 16, 3, 2, 1),
        (16, 32, 16, 1, 2, 0),
        (32, 32, 8, 3, 1, 1),
        (32, 64, 8, 3, 2, 1),
        (64, 64, 4, 3, 1, 1),
        (64, 128, 4, 3, 2, 1),
        (128, 128, 2, 3, 1, 1),
    ];
    let paper = [
        (3, 64, 240, 7, 2, 3),
        (64, 64, 60, 3, 1, 1),
        (64, 128, 60, 3, 2, 1),
        (128, 128, 30, 3, 1, 1),
    ];
    let shapes: &[_] = if std::env::args().nth(2).as_deref() == Some("paper") {
        &paper
    } else {
        &quickstart
    };
    println!("shape | burn fwd ms | pih fwd ms | burn fwd+bwd ms | pih fwd+bwd ms");
    for &(c_in, c_out, size, k, s, p) in shapes {
        let conv = Conv2dConfig::new([c_in, c_out], [k, k])
            .with_stride([s, s])
            .with_padding(PaddingConfig2d::Explicit(p, p, p, p))
            .with_bias(false)
            .init(&device);
        let x = Tensor::<4>::random([batch, c_in, size, size], Distribution::Default, &device)
            .require_grad();
        let time = |pih: bool, backward: bool| {
            let _engine = model::conv::use_engine(if pih {
                model::conv::ConvEngine::Pih
            } else {
                model::conv::ConvEngine::Burn
            });
            let reps = if size > 64 { 5 } else { 20 };
            let reps = std::env::var("PIH_PROBE_REPS")
                .ok()
                .and_then(|r| r.parse().ok())
                .unwrap_or(reps);
            let mut best = f64::MAX;
            for _ in 0..reps {
                let start = Instant::now();
                let y = model::conv::conv2d(&conv, x.clone());
                if backward {
                    let g = y.sum().backward();
                    let _ = conv.weight.val().grad(&g);
                } else {
                    let _ = y.into_data();
                }
                best = best.min(start.elapsed().as_secs_f64() * 1e3);
            }
            best
        };
        println!(
            "{c_in}->{c_out} {size}px k{k}/{s} | {:.3} | {:.3} | {:.3} | {:.3}",
            time(false, false),
            time(true, false),
            time(false, true),
            time(true, true)
        );
    }
}
