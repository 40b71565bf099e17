//! The evaluation report of a run: `report.md`, `eval.json`, `estimates.csv` and the plots.

use std::fmt::Write as _;
use std::sync::Arc;

use burn::prelude::*;
use data::Dataset;
use model::PihModel;
use serde::Serialize;

use crate::TrainError;
use crate::eval::{self, GateEffect, Metrics, Record};
use crate::plots;
use crate::trainer::EpochMetrics;
use rundir::{RunDir, RunManifest};

/// Everything the report states, also written as `eval.json`.
#[derive(Debug, Clone, Serialize)]
pub struct EvalReport {
    /// Where the figures came from: the commit, CPU and command of the training, and the
    /// hashes of the run's `config.toml` and `model.bpk` (the weights evaluated).
    pub record: RunRecord,
    /// The dataset evaluated.
    pub dataset: String,
    /// Metrics on the nominal patch (what `infer` sees).
    pub metrics: Metrics,
    /// The insertion gate on consecutive views.
    pub gate: GateEffect,
}

/// What a run's figures trace back to ([`EvalReport::record`]).
#[derive(Debug, Clone, PartialEq, Serialize, serde::Deserialize)]
pub struct RunRecord {
    /// Commit, CPU and command line of the process that trained and evaluated.
    pub provenance: crate::reproduce::Provenance,
    /// SHA-256 of the run's `config.toml`.
    pub config_sha256: String,
    /// SHA-256 of the run's `model.bpk`.
    pub model_sha256: String,
}

impl RunRecord {
    /// The record of the run in `run` now: this process's commit, CPU and command line, and
    /// the hashes of the run's config and weights as they are on disk.
    pub fn of(run: &RunDir) -> Result<RunRecord, TrainError> {
        let hash = |name: &str| -> Result<String, TrainError> {
            let path = run.file(name);
            let bytes = std::fs::read(&path).map_err(|e| TrainError::io(&path, e))?;
            Ok(crate::trainer::sha256_hex(&bytes))
        };
        let command: Vec<String> = std::env::args().collect();
        Ok(RunRecord {
            provenance: crate::reproduce::Provenance::now(&command.join(" ")),
            config_sha256: hash("config.toml")?,
            model_sha256: hash(rundir::MODEL_FILE)?,
        })
    }
}

/// Evaluates `model` on `indices` of `dataset` and writes the report files into `run`.
#[allow(clippy::too_many_arguments)]
pub fn evaluate_and_report(
    run: &RunDir,
    manifest: &RunManifest,
    model: &PihModel,
    dataset: Arc<Dataset>,
    indices: Vec<usize>,
    workers: usize,
    batch_size: usize,
    history: &[EpochMetrics],
    device: &Device,
) -> Result<Metrics, TrainError> {
    let threshold = manifest.eval.threshold;
    let records = eval::predict(
        model,
        dataset.clone(),
        indices.clone(),
        &manifest.preprocess,
        1,
        batch_size,
        workers,
        manifest.r_max_mm,
        threshold,
        device,
    )?;
    let metrics = eval::metrics(&records, manifest.in_threshold_mm);
    let frames = manifest.eval.gate.max(1);
    let views = if frames > 1 {
        eval::predict(
            model,
            dataset.clone(),
            indices,
            &manifest.preprocess,
            frames,
            batch_size,
            workers,
            manifest.r_max_mm,
            threshold,
            device,
        )?
    } else {
        records.clone()
    };
    let gate = eval::gate_effect(&views, frames, manifest.in_threshold_mm);
    let plot_files = plots::write_all(
        &run.plots_dir(),
        &records,
        history,
        manifest.r_max_mm,
        manifest.in_threshold_mm,
    )?;
    let report = EvalReport {
        record: RunRecord::of(run)?,
        dataset: dataset.root().display().to_string(),
        metrics,
        gate,
    };
    let json = serde_json::to_vec_pretty(&report).map_err(|e| TrainError::Run {
        dir: run.root().to_path_buf(),
        reason: format!("cannot serialise the report: {e}"),
    })?;
    run.write("eval.json", &json)?;
    run.write("estimates.csv", estimates_csv(&records).as_bytes())?;
    run.write(
        "report.md",
        markdown(manifest, &report, history, &plot_files).as_bytes(),
    )?;
    Ok(metrics)
}

/// The header line of `estimates.csv`.
pub const ESTIMATES_HEADER: &str =
    "index,alpha_true_deg,r_true_mm,alpha_deg,alpha_eq51_deg,r_mm,confidence";

/// `records` as the CSV of a run's `estimates.csv` (header [`ESTIMATES_HEADER`]).
pub fn estimates_csv(records: &[Record]) -> String {
    let mut s = format!("{ESTIMATES_HEADER}\n");
    for r in records {
        let _ = writeln!(
            s,
            "{},{},{},{},{},{},{}",
            r.index,
            r.alpha_true_deg,
            r.r_true_mm,
            r.alpha_deg,
            r.alpha_eq51_deg,
            r.r_mm,
            r.confidence
        );
    }
    s
}

fn pct(num: usize, den: usize) -> String {
    if den == 0 {
        "–".into()
    } else {
        format!("{:.1} % ({num}/{den})", 100.0 * num as f64 / den as f64)
    }
}

fn markdown(
    manifest: &RunManifest,
    report: &EvalReport,
    history: &[EpochMetrics],
    plots: &[&str],
) -> String {
    let m = &report.metrics;
    let g = &report.gate;
    let mut s = String::new();
    let _ = writeln!(s, "# Run `{}`\n", manifest.name);
    let _ = writeln!(
        s,
        "Task `{:?}`, variant `{}`, objective `{:?}`, {}x{} input, {} angle / {} radius bins, \
         width x{}, {} epochs on `{}`. Test set: `{}` ({} samples, nominal patch).\n",
        manifest.task,
        manifest.model.variant,
        manifest.model.objective,
        manifest.model.input_size,
        manifest.model.input_size,
        manifest.model.angle_bins,
        manifest.model.radius_bins,
        manifest.model.width,
        manifest.epochs,
        manifest.backend,
        report.dataset,
        m.n
    );
    let _ = writeln!(s, "## Accuracy\n");
    let _ = writeln!(s, "| metric | circular decoder | Eq 5.1 |");
    let _ = writeln!(s, "|---|---|---|");
    let _ = writeln!(
        s,
        "| angle MAE (deg, on the circle) | {:.2} | {:.2} |",
        m.angle_mae_deg, m.angle_mae_eq51_deg
    );
    let _ = writeln!(
        s,
        "| radius MAE (mm) | {:.3} | {:.3} |\n",
        m.radius_mae_mm, m.radius_mae_mm
    );
    let io = &m.inout;
    let _ = writeln!(
        s,
        "## In/out against {:.2} mm\n\n| | called in | called out |\n|---|---|---|\n| truly in | {} | {} (false out) |\n| truly out | {} (false in) | {} |\n\nAccuracy {:.1} %.\n",
        manifest.in_threshold_mm,
        io.true_in,
        io.false_out,
        io.false_in,
        io.true_out,
        100.0 * io.accuracy()
    );
    let _ = writeln!(
        s,
        "## The {}-consecutive-\"in\" rule\n\nEach test scene is seen through {} different \
         patches, standing in for consecutive frames.\n\n| decision | wrong insertions (truly out, \
         called in) | missed (truly in, not called in) |\n|---|---|---|\n| single estimate | {} | {} |\n| {} consecutive | {} | {} |\n",
        g.frames,
        g.frames,
        pct(g.false_in_single, g.scenes_out),
        pct(g.missed_single, g.scenes_in),
        g.frames,
        pct(g.false_in_gated, g.scenes_out),
        pct(g.missed_gated, g.scenes_in)
    );
    if let Some(last) = history.last() {
        let total: f64 = history.iter().map(|h| h.seconds).sum();
        let wait: f64 = history.iter().map(|h| h.data_wait_s).sum();
        let _ = writeln!(
            s,
            "## Training\n\n{} epochs, {:.0} s in all ({:.1} s waiting for data); last epoch: \
             train loss {:.4}, val loss {:.4}, {:.1} samples/s, lr {:.1e}.\n",
            history.len(),
            total,
            wait,
            last.train_loss,
            last.val_loss,
            last.samples_per_s,
            last.lr
        );
        if let Some(e) = &last.ema {
            let _ = writeln!(
                s,
                "The model is the moving average of the weights (`train.ema_decay`): last \
                 epoch's validation angle MAE {:.2}° and radius MAE {:.3} mm, against {:.2}° \
                 and {:.3} mm for the last step's weights.\n",
                e.val_angle_mae_deg,
                e.val_radius_mae_mm,
                last.val_angle_mae_deg,
                last.val_radius_mae_mm
            );
        }
    }
    let _ = writeln!(s, "## Plots\n");
    for p in plots {
        let _ = writeln!(s, "![{p}](plots/{p})");
    }
    s
}

/// A finished run as its files state it: the manifest, the test metrics of `eval.json` and the
/// per-epoch history of `metrics.jsonl`.
#[derive(Debug, Clone)]
pub struct FinishedRun {
    /// `run.json`.
    pub manifest: RunManifest,
    /// The test metrics (nominal patch).
    pub metrics: Metrics,
    /// One record per epoch.
    pub history: Vec<EpochMetrics>,
}

impl FinishedRun {
    /// Reads the finished run in `dir`; a missing or malformed file is an error naming it.
    pub fn read(dir: &std::path::Path) -> Result<FinishedRun, TrainError> {
        #[derive(serde::Deserialize)]
        struct Saved {
            metrics: Metrics,
        }
        let run = RunDir::at(dir);
        let manifest: RunManifest = run.manifest()?;
        let bad = |path: &std::path::Path, e: &dyn std::fmt::Display| TrainError::Run {
            dir: dir.to_path_buf(),
            reason: format!("{}: {e}", path.display()),
        };
        let path = run.file("eval.json");
        let bytes = std::fs::read(&path).map_err(|e| TrainError::io(&path, e))?;
        let saved: Saved = serde_json::from_slice(&bytes).map_err(|e| bad(&path, &e))?;
        let path = run.file("metrics.jsonl");
        let history = std::fs::read_to_string(&path)
            .map_err(|e| TrainError::io(&path, e))?
            .lines()
            .filter(|l| !l.trim().is_empty())
            .map(|l| serde_json::from_str(l).map_err(|e| bad(&path, &e)))
            .collect::<Result<_, _>>()?;
        Ok(FinishedRun {
            manifest,
            metrics: saved.metrics,
            history,
        })
    }

    /// Wall time of the training epochs, seconds.
    pub fn train_seconds(&self) -> f64 {
        self.history.iter().map(|m| m.seconds).sum()
    }
}

/// Reads a run's `estimates.csv` (written by the report) back into records.
pub fn read_estimates(path: &std::path::Path) -> Result<Vec<Record>, TrainError> {
    let text = std::fs::read_to_string(path).map_err(|e| TrainError::io(path, e))?;
    let mut lines = text.lines();
    let bad = |line: usize, reason: String| TrainError::Run {
        dir: path.to_path_buf(),
        reason: format!("line {line}: {reason}"),
    };
    if lines.next() != Some(ESTIMATES_HEADER) {
        return Err(bad(1, format!("expected the header `{ESTIMATES_HEADER}`")));
    }
    lines
        .enumerate()
        .filter(|(_, l)| !l.trim().is_empty())
        .map(|(i, l)| {
            let f: Vec<&str> = l.split(',').collect();
            if f.len() != 7 {
                return Err(bad(i + 2, format!("{} fields, expected 7", f.len())));
            }
            let num = |k: usize| {
                f[k].trim()
                    .parse::<f32>()
                    .map_err(|e| bad(i + 2, format!("field {}: {e}", k + 1)))
            };
            Ok(Record {
                index: f[0]
                    .trim()
                    .parse()
                    .map_err(|e| bad(i + 2, format!("field 1: {e}")))?,
                patch: 0,
                alpha_true_deg: num(1)?,
                r_true_mm: num(2)?,
                alpha_deg: num(3)?,
                alpha_eq51_deg: num(4)?,
                r_mm: num(5)?,
                confidence: num(6)?,
            })
        })
        .collect()
}
