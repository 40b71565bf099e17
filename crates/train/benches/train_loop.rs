//! `cargo bench --workspace --features model/wgpu,model/ndarray --bench train_loop`: throughput of the real
//! training loop (loader workers, preprocessing, augmentation, forward, backward, Adam) in
//! images/s for the quick-start config and a paper config, on the flex backend.
//!
//! Each case synthesises a small dataset of its own (cached under the system temp folder),
//! trains one epoch cut to a fixed number of batches, and reports the loop's samples/s and the
//! share of time spent waiting for data.

use std::path::Path;

use train::config::LoadedConfig;
use train::{RunOptions, train};

fn main() -> anyhow::Result<()> {
    // Cargo passes `--bench`; ignore arguments.
    let root = Path::new(env!("CARGO_MANIFEST_DIR")).join("../../configs");
    let runs = std::env::temp_dir().join("pih-bench-train-loop");
    // (label, config, batches, scenes, data-parallel replicas)
    let cases = [
        (
            "quickstart",
            root.join("quickstart.toml"),
            40usize,
            300usize,
            None,
        ),
        (
            "quickstart, 1 replica",
            root.join("quickstart.toml"),
            40,
            300,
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
    println!("CPU: {}", cpu::CpuInfo::detect());
    println!("case | batch | input | replicas | batches | images/s | data wait");
    for (label, config, batches, scenes, replicas) in cases {
        let mut overrides = vec![
            "train.epochs=1".to_owned(),
            format!("data.synth.n={scenes}"),
            format!("name=bench_{}", label.replace([' ', ','], "_")),
        ];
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
        let Some(m) = summary.history.first() else {
            continue;
        };
        let train_s = m.seconds.max(1e-9);
        println!(
            "{label} | {} | {}x{} | {} | {batches} | {:.2} | {:.1} %",
            loaded.config.train.batch_size,
            loaded.config.model.input_size,
            loaded.config.model.input_size,
            loaded.config.train.replicas,
            m.samples_per_s,
            100.0 * m.data_wait_s / train_s
        );
    }
    Ok(())
}
