//! `train matrix`: several configs one after another, resumable, and one comparison table.

use std::collections::BTreeMap;
use std::fmt::Write as _;
use std::path::{Path, PathBuf};

use crate::TrainError;
use crate::config::LoadedConfig;
use crate::report::FinishedRun;
use crate::trainer::{RunOptions, train};
use rundir::RunDir;

/// The state of one config's run.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum RunState {
    /// Finished with this very config: its manifest (written last) is valid and its
    /// `config.toml` is the config's resolved text.
    Done,
    /// Finished, but with another config than this one.
    Stale,
    /// Started: a checkpoint exists, resume it.
    Partial,
    /// Not started.
    New,
}

/// Where `loaded`'s run stands in `runs_dir`.
pub fn run_state(runs_dir: &Path, loaded: &LoadedConfig) -> RunState {
    let run = RunDir::at(runs_dir.join(&loaded.config.name));
    if run.manifest().is_ok() {
        let saved = std::fs::read_to_string(run.file("config.toml")).ok();
        let current = toml::to_string_pretty(&loaded.config).ok();
        if saved.is_some() && saved == current {
            RunState::Done
        } else {
            RunState::Stale
        }
    } else if run.checkpoint_dir().join("state.json").exists() {
        RunState::Partial
    } else {
        RunState::New
    }
}

/// Runs every config (skipping finished runs, resuming partial ones) and writes the table to
/// `out`. Returns the table.
pub fn run_matrix(
    configs: &[PathBuf],
    options: &RunOptions,
    out: &Path,
) -> Result<String, TrainError> {
    // Parse everything first: a typo in the tenth file should fail before hours of work.
    let loaded: Vec<LoadedConfig> = configs
        .iter()
        .map(|p| LoadedConfig::load(p, &[]))
        .collect::<Result<_, _>>()?;
    run_all(&loaded, options)?;
    let runs: Vec<PathBuf> = loaded
        .iter()
        .map(|l| options.runs_dir.join(&l.config.name))
        .collect();
    let table = table(&runs)?;
    data::write_atomic(out, table.as_bytes())?;
    Ok(table)
}

/// Trains every config in turn into `options.runs_dir`: a finished run with the same config
/// is skipped, a partial one resumed from its last checkpoint, one finished with another config
/// refused unless `options.force`.
pub fn run_all(loaded: &[LoadedConfig], options: &RunOptions) -> Result<(), TrainError> {
    for (i, l) in loaded.iter().enumerate() {
        let name = &l.config.name;
        match run_state(&options.runs_dir, l) {
            RunState::Done => log::info!("[{}/{}] {name}: done, skipped", i + 1, loaded.len()),
            RunState::Stale if !options.force => {
                return Err(TrainError::Run {
                    dir: options.runs_dir.join(name),
                    reason: format!(
                        "was trained with another config than {}: pass --force to retrain it, \
                         or give the config another name",
                        l.path.display()
                    ),
                });
            }
            state => {
                log::info!("[{}/{}] {name}: {state:?}", i + 1, loaded.len());
                train(l, options, state == RunState::Partial)?;
            }
        }
    }
    Ok(())
}

/// A Table-6.4-style comparison: rows task, columns variant, cells angle MAE / radius MAE.
pub fn table(runs: &[PathBuf]) -> Result<String, TrainError> {
    let mut cells: BTreeMap<String, BTreeMap<String, String>> = BTreeMap::new();
    let mut columns: Vec<String> = Vec::new();
    for dir in runs {
        let FinishedRun {
            manifest, metrics, ..
        } = FinishedRun::read(dir)?;
        let column = format!("{}", manifest.model.variant);
        if !columns.contains(&column) {
            columns.push(column.clone());
        }
        cells
            .entry(format!("{:?}", manifest.task))
            .or_default()
            .insert(
                column,
                format!(
                    "{:.2}° / {:.2} mm",
                    metrics.angle_mae_deg, metrics.radius_mae_mm
                ),
            );
    }
    let mut s = String::from("| task |");
    for c in &columns {
        let _ = write!(s, " {c} |");
    }
    s.push_str("\n|---|");
    for _ in &columns {
        s.push_str("---|");
    }
    s.push('\n');
    for (task, row) in &cells {
        let _ = write!(s, "| {task} |");
        for c in &columns {
            let _ = write!(s, " {} |", row.get(c).map_or("–", |v| v.as_str()));
        }
        s.push('\n');
    }
    s.push_str("\nCells: angle MAE (circular decoder) / radius MAE on each run's test set.\n");
    Ok(s)
}
