//! `cargo run --release -p model --example gemm_probe`: the three GEMMs of a convolution
//! (`model::conv`) through flex's `float_matmul`, as they are called, with the patch matrix
//! `col` in each of its two layouts — `[K, B·L]` (a row per tap, the layout before `a6d8c43`)
//! and `[B·L, K]` (a row per output pixel, today's) — on the quick start's shapes (batch 16,
//! one replica's share) and the paper shape's (batch 16, 240x240, full width). Best of 5, ms.
use std::time::Instant;

use burn::backend::Flex;
use burn::backend::flex::FlexTensor;
use burn::backend::ops::FloatTensorOps;
use burn::tensor::TensorData;

fn tensor(len: usize, shape: [usize; 2]) -> FlexTensor {
    let values: Vec<f32> = (0..len).map(|i| (i % 13) as f32 * 0.01).collect();
    FlexTensor::from_data(TensorData::new(values, shape))
}

fn best(f: &dyn Fn() -> FlexTensor) -> f64 {
    (0..5)
        .map(|_| {
            let start = Instant::now();
            std::hint::black_box(f());
            start.elapsed().as_secs_f64() * 1e3
        })
        .fold(f64::MAX, f64::min)
}

fn main() {
    println!("CPU: {}", cpu::CpuInfo::detect());
    println!(
        "C_out | K | B·L | forward W·col [K,N] | forward W·colᵀ [N,K] | forward (col·Wᵀ)ᵀ [N,K] | weight grad dY·colᵀ [K,N] | weight grad dY·col [N,K]"
    );
    // (C_out, K = C_in·kh·kw, B·L): the layers of a late-fusion ResNet-18 backbone.
    let shapes = [
        (16, 147, 16 * 32 * 32),
        (16, 144, 16 * 16 * 16),
        (32, 288, 16 * 8 * 8),
        (64, 576, 16 * 4 * 4),
        (128, 1152, 16 * 2 * 2),
        (64, 147, 16 * 120 * 120),
        (64, 576, 16 * 60 * 60),
        (128, 1152, 16 * 30 * 30),
        (256, 2304, 16 * 15 * 15),
        (512, 4608, 16 * 8 * 8),
    ];
    for (m, k, n) in shapes {
        let w = tensor(m * k, [m, k]);
        let dy = tensor(m * n, [m, n]);
        let col_kn = tensor(k * n, [k, n]);
        let col_nk = tensor(k * n, [n, k]);
        let times = [
            best(&|| Flex::float_matmul(w.clone(), col_kn.clone())),
            best(&|| Flex::float_matmul(w.clone(), col_nk.clone().transpose(0, 1))),
            best(&|| Flex::float_matmul(col_nk.clone(), w.clone().transpose(0, 1))),
            best(&|| Flex::float_matmul(dy.clone(), col_kn.clone().transpose(0, 1))),
            best(&|| Flex::float_matmul(dy.clone(), col_nk.clone())),
        ];
        println!(
            "{m} | {k} | {n} | {}",
            times.map(|t| format!("{t:.3}")).join(" | ")
        );
    }
}
