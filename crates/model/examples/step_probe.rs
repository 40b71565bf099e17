//! `cargo run --release -p model --features autodiff --example step_probe -- [BATCH] [STEPS]
//! [ENGINE] [INPUT] [WIDTH]`: one training step of the quick-start network (late fusion, width
//! 0.25, 64x64, 16 + 16 bins: forward, two cross-entropies, backward, Adam) on random inputs,
//! Burn flex's kernels against pih's (`model::conv` and `model::norm`), the two engines' steps
//! interleaved so a drift of the machine's speed touches both alike. Prints the best and the
//! median step of each in samples/s. Batch 16 (one replica's share of the quick start's 32) by
//! default; a third argument `burn` or `pih` times that engine alone (for a profile; `both`
//! times both), a fourth and fifth set the input size and the width multiplier (`240 1.0`: the
//! paper shape's network).
use std::time::Instant;

use burn::optim::{AdamConfig, GradientsParams};
use burn::prelude::*;
use burn::tensor::{Distribution, TensorData};
use model::conv::{ConvEngine, use_engine};
use model::loss::cross_entropy;
use model::{HeadLayout, ModelConfig, PihModel, Prediction, Variant};

/// The training binary's allocator (`crates/train/src/main.rs`).
#[global_allocator]
static ALLOCATOR: heap::MiMalloc = heap::MiMalloc;

fn main() -> Result<(), Box<dyn std::error::Error>> {
    heap::keep_freed_memory();
    let args: Vec<String> = std::env::args().skip(1).collect();
    let number = |i: usize, default: usize| {
        args.get(i)
            .and_then(|a| a.parse::<usize>().ok())
            .unwrap_or(default)
    };
    let (batch, steps) = (number(0, 16), number(1, 12));
    let only = args.get(2).map(String::as_str).filter(|e| *e != "both");
    let input = number(3, 64);
    let width = args
        .get(4)
        .and_then(|a| a.parse::<f32>().ok())
        .unwrap_or(0.25);
    let device = Device::flex().autodiff();
    device.seed(3);
    let config = ModelConfig::new(Variant::Late)
        .with_width(width)
        .with_input_size(input)
        .with_bins(16, 16)
        .with_heads(HeadLayout::Shared);
    let x = Tensor::<4>::random([batch, 4, input, input], Distribution::Default, &device);
    let mut target = vec![0.0f32; batch * 16];
    for row in 0..batch {
        target[row * 16 + row % 16] = 1.0;
    }
    let target = Tensor::<2>::from_data(TensorData::new(target, [batch, 16]), &device);
    let engines: Vec<_> = [("burn flex", ConvEngine::Burn), ("pih", ConvEngine::Pih)]
        .into_iter()
        .filter(|(name, _)| only.is_none_or(|o| name.starts_with(o)))
        .collect();
    let mut models = Vec::new();
    for _ in &engines {
        models.push(Some(PihModel::new(&config, &device)?));
    }
    let mut optims: Vec<_> = engines.iter().map(|_| AdamConfig::new().init()).collect();
    let mut times = vec![Vec::new(); engines.len()];
    println!("CPU: {}", cpu::CpuInfo::detect());
    // Two warm-up steps each, then `steps` timed, alternating engines.
    for step in 0..steps + 2 {
        for (e, (_, engine)) in engines.iter().enumerate() {
            let _engine = use_engine(*engine);
            let start = Instant::now();
            let Some(m) = models[e].take() else { continue };
            let Ok(Prediction::Bins {
                angle_log_probs,
                radius_log_probs,
            }) = m.forward(x.clone())
            else {
                return Err("the quick-start network classifies".into());
            };
            let loss = cross_entropy(angle_log_probs, target.clone())
                + cross_entropy(radius_log_probs, target.clone());
            let grads = GradientsParams::from_grads(loss.backward(), &m);
            let m = optims[e].step(1e-4, m, grads);
            models[e] = Some(m);
            if step >= 2 {
                times[e].push(start.elapsed().as_secs_f64());
            }
        }
    }
    println!("engine | batch | best samples/s | median samples/s");
    for ((name, _), t) in engines.iter().zip(&mut times) {
        t.sort_by(f64::total_cmp);
        let (Some(&best), Some(&median)) = (t.first(), t.get(t.len() / 2)) else {
            continue;
        };
        println!(
            "{name} | {batch} | {:.1} | {:.1}",
            batch as f64 / best,
            batch as f64 / median
        );
    }
    Ok(())
}
