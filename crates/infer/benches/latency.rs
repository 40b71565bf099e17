//! `cargo bench -p infer` (in CI's feature set: `cargo bench --workspace --features
//! model/wgpu,model/ndarray --bench latency`): end-to-end frame-to-estimate latency of [`Estimator`] —
//! preprocessing, network, decoding — for every variant at the paper's shape (ResNet-18,
//! width 1, 240x240, batch 1) on every engine this machine runs. Prints frames/s, p50 and p99
//! per case, one table, so that ratios come from one run.
//!
//! Frames are synthetic-cell scenes (320x240 stereo) of the medical-tube task; models are
//! freshly initialised (latency does not depend on the weights' values).
//!
//! The first line names the CPU and its features (AVX2, AVX-512, AMX): every figure is this
//! CPU's. The native engine runs on every kernel this CPU has (AMX bf16, AVX-512 f32, AVX2
//! f32, and AVX2 int8, calibrated on 8 other scenes), so an AMX machine measures the paths of
//! CPUs without AMX too; `PIH_NO_AMX=1` leaves AMX out (the engines `Engine::auto()` would
//! pick on such a CPU).
//!
//! Last, each step of the native engine's frame on the fastest kernel (`rgb`, and `late`'s
//! two streams), p50: where the time goes on this CPU.
//!
//! Environment: `PIH_BENCH_FRAMES` (default 40), `PIH_BENCH_SLOW=1` to include the slow
//! engines (ndarray and wgpu when compiled in; the native portable f32 kernel),
//! `PIH_BENCH_ORT=1` to run the ONNX Runtime anchor (`scripts/ort_baseline.py`, needs
//! `pip install onnxruntime onnx numpy`) in the same run, before and after the Rust cases,
//! `PIH_BENCH_RECORD=FILE` to write the table as a JSON record (commit, CPU, command, shape,
//! every row) — the record `docs/results/latency/latency.json` the docs' tables are made from.

use std::time::Instant;

use anyhow::Result;
use data::{CameraKind, PreprocessSpec, SynthConfig, SyntheticCell, Task};
use infer::native::Kernel;
use infer::stream::percentile;
use infer::{Engine, Estimator};
use model::{Backend, ModelConfig, Variant};

fn run_dir(root: &std::path::Path, variant: Variant) -> Result<std::path::PathBuf> {
    let dir = root.join(variant.name());
    let config = ModelConfig::new(variant).with_input_size(240);
    rundir::write_untrained(&dir, &config, &PreprocessSpec::default(), Task::MedicalPipe)?;
    if Kernel::Avx2Int8.is_available() {
        let mut cfg = SynthConfig::for_task(Task::MedicalPipe, CameraKind::Stereo);
        cfg.seed = 2000;
        let mut calibration = infer::SyntheticCamera::new(cfg, Some(8), None)?;
        Estimator::calibrate(&dir, &mut calibration, 8)?;
    }
    Ok(dir)
}

fn main() -> Result<()> {
    let frames: usize = std::env::var("PIH_BENCH_FRAMES")
        .ok()
        .and_then(|v| v.parse().ok())
        .unwrap_or(40);
    let slow = std::env::var("PIH_BENCH_SLOW").is_ok_and(|v| v == "1");
    let root = tempfile::tempdir()?;
    let cell = SyntheticCell::new(SynthConfig::for_task(Task::MedicalPipe, CameraKind::Stereo))?;
    let scenes: Vec<_> = (0..8).map(|i| cell.scene(1000 + i).0).collect();

    println!("CPU: {}", infer::native::CpuInfo::detect());
    println!("Engine::auto() here: {}", Engine::auto());
    println!();
    let fast = fast_kernels();
    let mut engines: Vec<Engine> = fast.iter().map(|&k| Engine::Native(k)).collect();
    if Kernel::Avx2Int8.is_available() {
        engines.push(Engine::Native(Kernel::Avx2Int8));
    }
    engines.push(Engine::Burn(Backend::Flex));
    if slow {
        engines.push(Engine::Native(Kernel::F32));
        if Backend::Ndarray.is_compiled() {
            engines.push(Engine::Burn(Backend::Ndarray));
        }
        if Backend::Wgpu.is_compiled() {
            engines.push(Engine::Burn(Backend::Wgpu));
        }
    }
    let ort = std::env::var("PIH_BENCH_ORT").is_ok_and(|v| v == "1");
    println!("variant | engine | frames | frames/s | p50 ms | p99 ms");
    println!("---|---|---|---|---|---");
    let mut rows: Vec<serde_json::Value> = Vec::new();
    if ort {
        rows.extend(ort_anchor(frames)?);
    }
    for variant in Variant::ALL {
        let dir = run_dir(root.path(), variant)?;
        for &engine in &engines {
            let mut estimator = Estimator::from_run_with(&dir, engine)?;
            let n = match engine {
                Engine::Native(Kernel::F32) | Engine::Burn(Backend::Ndarray | Backend::Wgpu) => {
                    frames.min(5)
                }
                _ => frames,
            };
            // Warm-up: first-call allocations, shader compilation on wgpu.
            for frame in scenes.iter().take(2) {
                estimator.estimate(frame)?;
            }
            let mut ms = Vec::with_capacity(n);
            let started = Instant::now();
            for i in 0..n {
                let t = Instant::now();
                estimator.estimate(&scenes[i % scenes.len()])?;
                ms.push(t.elapsed().as_secs_f64() * 1e3);
            }
            let fps = n as f64 / started.elapsed().as_secs_f64();
            ms.sort_by(f64::total_cmp);
            let (p50, p99) = (percentile(&ms, 0.5), percentile(&ms, 0.99));
            println!(
                "{} | {engine} | {n} | {fps:.1} | {p50:.1} | {p99:.1}",
                variant.name(),
            );
            rows.push(serde_json::json!({
                "variant": variant.name(),
                "engine": engine.to_string(),
                "scope": "frame to estimate",
                "frames": n,
                "frames_per_s": fps,
                "p50_ms": p50,
                "p99_ms": p99,
            }));
        }
    }
    if ort {
        rows.extend(ort_anchor(frames)?);
    }
    if let Some(path) = std::env::var_os("PIH_BENCH_RECORD") {
        let provenance = cpu::Provenance::now(&format!(
            "PIH_BENCH_FRAMES={frames} PIH_BENCH_ORT={} cargo bench --bench latency",
            u8::from(ort)
        ));
        let record = serde_json::json!({
            "provenance": provenance,
            "shape": "ResNet-18 at width 1, 240x240, batch 1; 320x240 stereo frames of the medical-tube task",
            "rows": rows,
        });
        data::write_atomic(
            std::path::Path::new(&path),
            &serde_json::to_vec_pretty(&record)?,
        )?;
        println!(
            "record written to {}",
            std::path::Path::new(&path).display()
        );
    }
    steps(&scenes, frames)?;
    profile(&scenes, frames)?;
    Ok(())
}

/// Where a frame's time goes: each step of the native engine on the CPU's fastest kernel
/// ([`Kernel::best`], [`NativeModel::with_profile`]), p50 over the frames, for `rgb` and for
/// `late`'s two streams (side by side, each splitting its convolutions over both threads).
fn profile(scenes: &[data::RgbdFrame], frames: usize) -> Result<()> {
    use infer::native::NativeModel;
    let kernel = Kernel::best();
    if kernel == Kernel::F32 {
        // No SIMD kernel: the engine `auto` picks here is Burn's, which has no steps.
        return Ok(());
    }
    let spec = PreprocessSpec::default();
    let mut input = vec![0.0f32; spec.tensor_len()];
    let patch = data::Patch::nominal(&spec, scenes[0].width, scenes[0].height);
    data::preprocess_into_split(&spec, &scenes[0], &patch, &mut input, 1)?;
    let device = Backend::Flex.device()?;
    // Per variant, per step (name without the stream's prefix): what ran and its times.
    let mut columns: Vec<Vec<(String, String, Vec<f64>)>> = Vec::new();
    for variant in [Variant::Rgb, Variant::Late] {
        let model = model::PihModel::new(&ModelConfig::new(variant).with_input_size(240), &device)?;
        let mut native = NativeModel::new(&model, kernel)?.with_profile(true);
        native.forward(&input)?;
        let mut steps: Vec<(String, String, Vec<f64>)> = native
            .profile()
            .into_iter()
            .map(|l| (l.name, l.what, Vec::with_capacity(frames)))
            .collect();
        for _ in 0..frames {
            native.forward(&input)?;
            for (step, l) in steps.iter_mut().zip(native.profile()) {
                step.2.push(l.time.as_secs_f64() * 1e3);
            }
        }
        columns.push(steps);
    }
    let p50 = |v: &[f64]| {
        let mut v = v.to_vec();
        v.sort_by(f64::total_cmp);
        percentile(&v, 0.5)
    };
    println!();
    println!(
        "per step, native {} (p50 ms; `late`'s streams run side by side) | rgb, 2 threads | late, \
         rgb stream | late, depth stream",
        kernel.name()
    );
    println!("---|---|---|---");
    let late = &columns[1];
    let in_late = |stream: &str, step: &str| {
        late.iter()
            .find(|(n, _, _)| n.strip_prefix(stream) == Some(step))
            .map_or(f64::NAN, |(_, _, v)| p50(v))
    };
    let mut sums = [0.0f64; 3];
    for (name, what, v) in &columns[0] {
        let step = name.strip_prefix("net.").unwrap_or(name);
        let row = [
            p50(v),
            in_late("net.rgb.", step),
            in_late("net.depth.", step),
        ];
        for (s, r) in sums.iter_mut().zip(row) {
            *s += r;
        }
        println!(
            "{step} ({what}) | {:.2} | {:.2} | {:.2}",
            row[0], row[1], row[2]
        );
    }
    println!(
        "sum of the steps | {:.1} | {:.1} | {:.1}",
        sums[0], sums[1], sums[2]
    );
    Ok(())
}

/// The native engine's SIMD kernels this CPU runs (the portable loops are `PIH_BENCH_SLOW`).
fn fast_kernels() -> Vec<Kernel> {
    let fast: Vec<Kernel> = Kernel::ALL
        .into_iter()
        .filter(|&k| k != Kernel::F32 && k.is_available())
        .collect();
    for k in Kernel::ALL {
        if k != Kernel::F32 && !fast.contains(&k) {
            println!("(kernel {k} does not run on this CPU)");
        }
    }
    fast
}

/// One timed case: runs frame `i`.
type Case = Box<dyn FnMut(usize) -> Result<()>>;

/// What each inference-only step buys, network only (plus the preprocessing alone), for
/// `rgb` and `late`.
fn steps(scenes: &[data::RgbdFrame], frames: usize) -> Result<()> {
    use burn::prelude::*;
    use infer::native::NativeModel;
    let spec = PreprocessSpec::default();
    let mut input = vec![0.0f32; spec.tensor_len()];
    let time = |n: usize, f: &mut dyn FnMut(usize) -> Result<()>| -> Result<f64> {
        f(0)?;
        let mut ms = Vec::with_capacity(n);
        for i in 0..n {
            let t = Instant::now();
            f(i)?;
            ms.push(t.elapsed().as_secs_f64() * 1e3);
        }
        ms.sort_by(f64::total_cmp);
        Ok(percentile(&ms, 0.5))
    };
    let patch = data::Patch::nominal(&spec, scenes[0].width, scenes[0].height);
    let mut pre = [0.0f64; 2];
    for (parts, p) in [1, infer::native::DEFAULT_THREADS]
        .into_iter()
        .zip(&mut pre)
    {
        *p = time(frames, &mut |i| {
            let frame = &scenes[i % scenes.len()];
            data::preprocess_into_split(&spec, frame, &patch, &mut input, parts)?;
            Ok(())
        })?;
    }
    println!();
    println!("step (network only, p50 ms) | rgb | late");
    println!("---|---|---");
    for (parts, p) in [1, infer::native::DEFAULT_THREADS].into_iter().zip(pre) {
        println!(
            "preprocessing alone (320x240 frame to 4x240x240), rows in {parts} part(s) | {p:.1} \
             | {p:.1}"
        );
    }
    let device = Backend::Flex.device()?;
    let mut rows: Vec<(String, [f64; 2])> = Vec::new();
    // The convolutions' GFLOP per frame: a fp32 floor is these over the CPU's peak.
    let mut flops = [0.0f64; 2];
    for (col, variant) in [Variant::Rgb, Variant::Late].into_iter().enumerate() {
        let model = model::PihModel::new(&ModelConfig::new(variant).with_input_size(240), &device)?;
        let mut cases: Vec<(String, Case)> = Vec::new();
        let x = input.clone();
        let (m, d) = (model.clone(), device.clone());
        cases.push((
            "burn/flex (training-time model)".into(),
            Box::new(move |_| {
                let t = Tensor::<4>::from_data(TensorData::new(x.clone(), [1, 4, 240, 240]), &d);
                m.forward(t)?;
                Ok(())
            }),
        ));
        let kernels = Kernel::ALL
            .into_iter()
            .filter(|&k| k != Kernel::F32 && k.is_available())
            .flat_map(|k| [(k, 1), (k, 2)]);
        flops[col] = NativeModel::new(&model, Kernel::F32)?.conv_flops() as f64 / 1e9;
        let int8 = Kernel::Avx2Int8
            .is_available()
            .then_some([(Kernel::Avx2Int8, 1), (Kernel::Avx2Int8, 2)]);
        for (kernel, threads) in kernels.chain(int8.into_iter().flatten()) {
            let native = match kernel {
                Kernel::Avx2Int8 => NativeModel::quantized(
                    &model,
                    &NativeModel::calibrate(&model, [input.as_slice()])?,
                )?,
                _ => NativeModel::new(&model, kernel)?,
            };
            let mut native = native.with_threads(threads);
            let x = input.clone();
            cases.push((
                format!(
                    "native {} (BN folded, NHWC, fused), {threads} thread(s)",
                    kernel.name()
                ),
                Box::new(move |_| {
                    native.forward(&x)?;
                    Ok(())
                }),
            ));
        }
        for (name, mut f) in cases {
            let ms = time(frames, &mut *f)?;
            match rows.iter_mut().find(|(n, _)| *n == name) {
                Some((_, v)) => v[col] = ms,
                None => {
                    let mut v = [f64::NAN; 2];
                    v[col] = ms;
                    rows.push((name, v));
                }
            }
        }
    }
    for (name, [rgb, late]) in rows {
        println!("{name} | {rgb:.1} | {late:.1}");
    }
    println!(
        "convolutions, GFLOP per frame (the fp32 floor is this over the CPU's peak) | {:.2} | {:.2}",
        flops[0], flops[1]
    );
    Ok(())
}

/// Runs the ONNX Runtime anchor script; its rows join the table.
/// Runs the ONNX Runtime script and prints its rows; returns them as records.
fn ort_anchor(frames: usize) -> Result<Vec<serde_json::Value>> {
    let script =
        std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("../../scripts/ort_baseline.py");
    let out = std::process::Command::new("python3")
        .arg(&script)
        .arg(frames.to_string())
        .output()?;
    if !out.status.success() {
        anyhow::bail!(
            "{} failed: {}",
            script.display(),
            String::from_utf8_lossy(&out.stderr)
        );
    }
    let text = String::from_utf8_lossy(&out.stdout);
    print!("{text}");
    let mut rows = Vec::new();
    for line in text.lines() {
        let cells: Vec<&str> = line.split(" | ").map(str::trim).collect();
        let [variant, engine, n, fps, p50, p99] = cells[..] else {
            anyhow::bail!("{}: unexpected line {line:?}", script.display());
        };
        let number = |v: &str| -> Result<f64> {
            v.parse()
                .map_err(|e| anyhow::anyhow!("{}: {v:?} in {line:?}: {e}", script.display()))
        };
        rows.push(serde_json::json!({
            "variant": variant,
            "engine": engine,
            "scope": "network only",
            "frames": number(n)? as usize,
            "frames_per_s": number(fps)?,
            "p50_ms": number(p50)?,
            "p99_ms": number(p99)?,
        }));
    }
    Ok(rows)
}
