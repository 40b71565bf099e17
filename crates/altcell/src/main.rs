//! `altcell`: writes a dataset of pih's cell rendered by this crate's renderer.

use anyhow::{Context, Result};
use clap::Parser;
use data::{CameraKind, SynthConfig, Task};
use std::path::PathBuf;

/// Render a dataset of the cell with the second renderer (written apart from pih's
/// generator), in the data crate's format, for `train eval --data DIR`
#[derive(Parser, Debug)]
#[command(version)]
struct Args {
    /// A SynthConfig TOML file (as for `data synth --config`); default: the task's defaults
    #[arg(long)]
    config: Option<PathBuf>,
    /// The task, when no config is given
    #[arg(long, value_enum, default_value = "medical_pipe")]
    task: Task,
    /// The depth camera (overrides the config's)
    #[arg(long, value_enum)]
    camera: Option<CameraKind>,
    /// Scenes to write (overrides the config's)
    #[arg(long)]
    n: Option<usize>,
    /// Seed (overrides the config's)
    #[arg(long)]
    seed: Option<u64>,
    /// Output folder
    #[arg(long)]
    out: PathBuf,
}

fn main() -> Result<()> {
    let args = Args::parse();
    let mut cfg = match &args.config {
        Some(path) => {
            let text = std::fs::read_to_string(path)
                .with_context(|| format!("reading {}", path.display()))?;
            SynthConfig::from_toml_str(&text, path)?
        }
        None => SynthConfig::for_task(args.task, args.camera.unwrap_or(CameraKind::Stereo)),
    };
    if let Some(c) = args.camera {
        cfg.camera = c;
    }
    if let Some(n) = args.n {
        cfg.n = n;
    }
    if let Some(s) = args.seed {
        cfg.seed = s;
    }
    let cell = altcell::AltCell::new(cfg.clone())?;
    let start = std::time::Instant::now();
    let ds = data::write_scenes(&cell, cfg.n, &args.out, &|done, total| {
        eprint!("\rrendered {done}/{total}");
    })?;
    eprintln!();
    println!(
        "wrote {} scenes to {} in {:.1} s",
        ds.len(),
        args.out.display(),
        start.elapsed().as_secs_f64()
    );
    Ok(())
}
