//! `cargo bench --workspace --exclude recording --features model/wgpu --bench train_loop`: throughput of the real
//! training loop (loader workers, preprocessing, augmentation, forward, backward, Adam) in
//! samples/s for the quick-start config and the paper shape (`medical_pipe_late`, batch 16,
//! 240x240), on the flex backend with Burn flex's own kernels (`train.conv = "burn"`, the
//! default) and with pih's (`model::conv` and `model::norm`, `train.conv = "pih"`), and — with `PIH_BENCH_TORCH=1` — PyTorch eager on the same network shapes
//! (`scripts/torch_baseline.py`, a measuring stick, not part of pih; `pip install torch`).
//!
//! Each case synthesises a small dataset of its own (cached under the system temp folder),
//! trains two epochs cut to a fixed number of batches each, and reports the second's samples/s
//! (the training's steady state: the first epoch decodes the frames into the frame cache, which
//! every later epoch of a run reads; its rate is the `epoch 1` column) and the share of its time
//! spent waiting for data. `PIH_BENCH_CASES=quickstart` runs the cases whose label
//! starts with it.

use std::path::Path;

use train::config::LoadedConfig;
use train::{RunOptions, train};

/// The training binary's allocator (`crates/train/src/main.rs`), so the rows are its speed.
#[global_allocator]
static ALLOCATOR: heap::MiMalloc = heap::MiMalloc;

fn main() -> anyhow::Result<()> {
    heap::keep_freed_memory();
    // Cargo passes `--bench`; ignore arguments.
    let root = Path::new(env!("CARGO_MANIFEST_DIR")).join("../../configs");
    let runs = std::env::temp_dir().join("pih-bench-train-loop");
    // (label, config, batches, scenes, data-parallel replicas). Enough scenes for the batches:
    // 80 % of them train, each cut into `patches_per_scene` samples (quick start: 1,000 scenes,
    // 1,600 samples, 50 batches of 32; paper: 120 scenes, 288 samples, 18 batches of 16).
    let cases = [
        (
            "quickstart",
            root.join("quickstart.toml"),
            40usize,
            1000usize,
            None,
        ),
        (
            "quickstart, 1 replica",
            root.join("quickstart.toml"),
            40,
            1000,
            Some(1usize),
        ),
        (
            "paper medical_pipe_late",
            root.join("paper/medical_pipe_late.toml"),
            4,
            120,
            None,
        ),
    ];
    let only = std::env::var("PIH_BENCH_CASES").unwrap_or_default();
    // `PIH_BENCH_ENGINE=pih` or `=burn`: one engine's rows only (profiling one of them).
    let engines = std::env::var("PIH_BENCH_ENGINE").ok().map(|e| e == "pih");
    println!("CPU: {}", cpu::CpuInfo::detect());
    println!(
        "case | batch | input | engine | replicas | batches | samples/s | data wait | epoch 1 samples/s"
    );
    for ((label, config, batches, scenes, replicas), pih) in cases
        .into_iter()
        .flat_map(|case| [(case.clone(), true), (case, false)])
    {
        if !label.starts_with(only.as_str()) || engines.is_some_and(|e| e != pih) {
            continue;
        }
        let engine = if pih {
            "pih (flex + model::conv + model::norm)"
        } else {
            "burn flex"
        };
        let mut overrides = vec![
            format!("train.conv=\"{}\"", if pih { "pih" } else { "burn" }),
            "train.epochs=2".to_owned(),
            format!("data.synth.n={scenes}"),
            format!("name=bench_{}", label.replace([' ', ','], "_")),
        ];
        if label.starts_with("paper") {
            // The paper shape of issue #38: batch 16 (the config's 64 would not change the
            // per-sample figure much and takes four times as long a step).
            overrides.push("train.batch_size=16".to_owned());
        }
        if let Some(r) = replicas {
            overrides.push(format!("train.replicas={r}"));
        }
        let loaded = LoadedConfig::load(&config, &overrides)?;
        let options = RunOptions {
            runs_dir: runs.clone(),
            backend: Some(model::Backend::Flex),
            progress: false,
            verbose: false,
            max_train_batches: Some(batches),
            // A rerun trains afresh (the synthesised dataset stays cached).
            force: true,
        };
        let summary = train(&loaded, &options, false)?;
        let (Some(first), Some(m)) = (summary.history.first(), summary.history.last()) else {
            continue;
        };
        let train_s = m.seconds.max(1e-9);
        println!(
            "{label} | {} | {}x{} | {engine} | {} | {batches} | {:.2} | {:.1} % | {:.2}",
            loaded.config.train.batch_size,
            loaded.config.model.input_size,
            loaded.config.model.input_size,
            loaded.config.train.replicas,
            m.samples_per_s,
            100.0 * m.data_wait_s / train_s,
            first.samples_per_s
        );
    }
    if std::env::var("PIH_BENCH_TORCH").is_ok_and(|v| v == "1") {
        torch_rows(&only)?;
    }
    Ok(())
}

/// The PyTorch anchor's rows: `scripts/torch_baseline.py` on the same shapes, same threads.
fn torch_rows(only: &str) -> anyhow::Result<()> {
    let script = Path::new(env!("CARGO_MANIFEST_DIR")).join("../../scripts/torch_baseline.py");
    let threads = std::thread::available_parallelism().map_or(1, |n| n.get());
    let cases: Vec<&str> = [
        "quickstart:0.25:64:32:40",
        "paper medical_pipe_late:1.0:240:16:4",
    ]
    .into_iter()
    .filter(|case| case.starts_with(only))
    .collect();
    let output = std::process::Command::new("python3")
        .arg(&script)
        .arg(threads.to_string())
        .args(&cases)
        .output()?;
    if !output.status.success() {
        anyhow::bail!(
            "{} failed ({}): {}",
            script.display(),
            output.status,
            String::from_utf8_lossy(&output.stderr).trim()
        );
    }
    // The script prints `case | batch | input | engine | samples/s`; the table has replicas,
    // batches, data wait and epoch 1 columns besides (none for torch: one process, random
    // inputs).
    for line in String::from_utf8_lossy(&output.stdout).lines() {
        let cells: Vec<&str> = line.split(" | ").collect();
        if let [case, batch, input, engine, rate] = cells[..] {
            println!("{case} | {batch} | {input} | {engine} | - | - | {rate} | - | -");
        }
    }
    Ok(())
}
