//! `cargo run --release -p infer`: run a trained model on a stream of RGB-D frames and print
//! one JSON line per frame (estimate, ground truth when known, latency).
//!
//! With no arguments: the most recent run in `runs/`, against live scenes of the synthetic
//! cell camera for the run's task, with a running summary on stderr.

use std::path::PathBuf;
use std::time::Instant;

use anyhow::{Context, Result};
use clap::Parser;
use data::{CameraKind, Dataset, SynthConfig, SyntheticCell};
use infer::{Estimator, InsertGate};
use model::Backend;
use model::decode::circular_error_deg;

#[derive(Parser, Debug)]
#[command(
    name = "infer",
    version,
    about = "Estimate the peg's position relative to the hole"
)]
struct Cli {
    /// Run directory written by `train` (default: the most recent one in `runs/`).
    #[arg(long)]
    run: Option<PathBuf>,
    /// Compute backend.
    #[arg(long, value_enum, default_value_t = Backend::Flex)]
    backend: Backend,
    /// Replay this dataset folder instead of the synthetic cell camera.
    #[arg(long)]
    dataset: Option<PathBuf>,
    /// Camera of the synthetic cell.
    #[arg(long, value_enum, default_value_t = CameraKind::Stereo)]
    camera: CameraKind,
    /// Number of frames (default: 100 synthetic, or the whole dataset).
    #[arg(long)]
    frames: Option<usize>,
    /// Seed of the synthetic scenes (pick one the model was not trained on).
    #[arg(long, default_value_t = 1000)]
    seed: u64,
}

fn main() -> Result<()> {
    let cli = Cli::parse();
    let run = match cli.run {
        Some(run) => run,
        None => train::latest_run(&PathBuf::from("runs"))?,
    };
    let mut estimator = Estimator::from_run(&run, cli.backend)
        .with_context(|| format!("loading {}", run.display()))?;
    let manifest = estimator.manifest().clone();
    let mut gate = InsertGate::new(manifest.eval.gate);
    eprintln!(
        "infer: {} ({}, task {:?}) on {}",
        run.display(),
        manifest.model.variant,
        manifest.task,
        cli.backend
    );

    enum Source {
        Cell(SyntheticCell),
        Replay(Dataset),
    }
    let (source, frames) = match &cli.dataset {
        Some(dir) => {
            let ds = Dataset::open(dir)?;
            let n = cli.frames.unwrap_or(ds.len()).min(ds.len());
            (Source::Replay(ds), n)
        }
        None => {
            let mut cfg = SynthConfig::for_task(manifest.task, cli.camera);
            cfg.seed = cli.seed;
            (
                Source::Cell(SyntheticCell::new(cfg)?),
                cli.frames.unwrap_or(100),
            )
        }
    };
    let started = Instant::now();
    let (mut angle_err, mut radius_err, mut scored) = (0.0f64, 0.0f64, 0usize);
    let mut latencies = Vec::with_capacity(frames);
    for i in 0..frames {
        let (frame, truth) = match &source {
            Source::Cell(cell) => {
                let (frame, label) = cell.scene(i as u64);
                (frame, Some((label.alpha_deg, label.r_mm)))
            }
            Source::Replay(ds) => {
                let s = &ds.samples()[i];
                (ds.load_frame(i)?, Some((s.alpha_deg, s.r_mm)))
            }
        };
        let line = match estimator.estimate(&frame) {
            Ok(e) => {
                latencies.push(e.latency.as_secs_f64() * 1e3);
                let open = gate.update(e.inside);
                let mut json = serde_json::json!({ "frame": i, "estimate": e, "insert": open });
                if let Some((alpha, r)) = truth {
                    angle_err += f64::from(circular_error_deg(e.alpha_deg, alpha));
                    radius_err += f64::from((e.r_mm - r).abs());
                    scored += 1;
                    json["truth"] = serde_json::json!({ "alpha_deg": alpha, "r_mm": r });
                }
                json
            }
            Err(err) => {
                gate.update(false);
                serde_json::json!({ "frame": i, "error": err.to_string() })
            }
        };
        println!("{line}");
        if (i + 1) % 10 == 0 || i + 1 == frames {
            let fps = (i + 1) as f64 / started.elapsed().as_secs_f64().max(1e-9);
            eprintln!(
                "infer: {} frames, {fps:.1} frames/s, running MAE {:.2} deg / {:.3} mm",
                i + 1,
                angle_err / scored.max(1) as f64,
                radius_err / scored.max(1) as f64
            );
        }
    }
    latencies.sort_by(|a, b| a.total_cmp(b));
    if let Some(p50) = latencies.get(latencies.len() / 2) {
        let p99 = latencies[(latencies.len() * 99 / 100).min(latencies.len() - 1)];
        eprintln!("infer: latency p50 {p50:.1} ms, p99 {p99:.1} ms (preprocessing included)");
    }
    Ok(())
}
