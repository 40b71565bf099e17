#![doc = include_str!("../README.md")]
#![warn(missing_docs)]

//! The run directory: everything `infer` needs, and the checkpoints `--resume` continues from.
//!
//! ```text
//! runs/<name>/
//!   run.json          manifest: model config, preprocessing spec and its SHA-256, task,
//!                     r_max, in/out threshold, decoding settings, epochs trained
//!   model.bpk         final weights (Burn's record format)
//!   config.toml       the fully resolved training config
//!   metrics.jsonl     one line per epoch
//!   report.md         evaluation report (tables, plots/)
//!   plots/*.svg
//!   checkpoint/       state.json + epoch-NNNN.{model.bpk,optim.bin}
//! ```
//! Every file is written atomically (temporary file, fsync, rename): a crash leaves the
//! previous version intact.

use std::path::{Path, PathBuf};

use burn::prelude::*;
use data::{PreprocessSpec, Task, write_atomic};
use model::decode::AngleDecoder;
use model::{Backend, ModelConfig, PihModel};
use serde::{Deserialize, Serialize};

/// Errors of reading or writing a run directory.
#[derive(Debug, thiserror::Error)]
#[non_exhaustive]
pub enum RunError {
    /// A run directory is missing something or is inconsistent.
    #[error("run {}: {reason}", dir.display())]
    Invalid {
        /// The run directory.
        dir: PathBuf,
        /// What is wrong.
        reason: String,
    },
    /// Another process is writing this run.
    #[error(
        "run {} is being written by process {holder} (lock file {}); wait for it, or \
         remove the lock file if no such process runs",
        dir.display(),
        dir.join(LOCK_FILE).display()
    )]
    Locked {
        /// The run directory.
        dir: PathBuf,
        /// The holder's process id.
        holder: u32,
    },
    /// An I/O error on a file.
    #[error("{}: {source}", path.display())]
    Io {
        /// The file.
        path: PathBuf,
        /// The underlying error.
        source: std::io::Error,
    },
    /// A data-crate error (writing a file, the synthetic cell's defaults).
    #[error(transparent)]
    Data(#[from] data::DataError),
    /// A model-crate error (building the network, its weights).
    #[error(transparent)]
    Model(#[from] model::ModelError),
}

impl RunError {
    fn io(path: impl Into<PathBuf>, source: std::io::Error) -> Self {
        RunError::Io {
            path: path.into(),
            source,
        }
    }
}

/// Decoding and gate settings: the training config's `[eval]` table, saved with the run.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct EvalConfig {
    /// The angle decoder reported as the headline (both are always in the report).
    #[serde(default)]
    pub angle_decoder: AngleDecoder,
    /// Probability threshold of Eq 5.1 (and of the circular decoder).
    #[serde(default = "default_threshold")]
    pub threshold: f32,
    /// Consecutive "in" estimates before insertion (`docs/SPEC.md` §7: 2).
    #[serde(default = "default_gate")]
    pub gate: usize,
}

fn default_threshold() -> f32 {
    0.05
}
fn default_gate() -> usize {
    2
}

impl Default for EvalConfig {
    fn default() -> Self {
        Self {
            angle_decoder: AngleDecoder::default(),
            threshold: default_threshold(),
            gate: default_gate(),
        }
    }
}

/// Version of the run-directory layout.
pub const RUN_FORMAT: u32 = 1;
/// The manifest's file name.
pub const MANIFEST_FILE: &str = "run.json";
/// The final weights' file name.
pub const MODEL_FILE: &str = "model.bpk";
/// The lock file of a run being written.
pub const LOCK_FILE: &str = "lock";

/// What a run directory says about its model: enough to rebuild it and its preprocessing.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct RunManifest {
    /// Layout version ([`RUN_FORMAT`]).
    pub format: u32,
    /// Run name.
    pub name: String,
    /// The network.
    pub model: ModelConfig,
    /// The preprocessing applied in training, to be applied at inference.
    pub preprocess: PreprocessSpec,
    /// SHA-256 of `preprocess` (its canonical serialisation).
    pub preprocess_sha256: String,
    /// The task the model was trained for.
    pub task: Task,
    /// Upper end of the radius domain, mm (radius bins split `[0, r_max_mm]`).
    pub r_max_mm: f32,
    /// In/out threshold, mm.
    pub in_threshold_mm: f32,
    /// Decoding and gate settings.
    pub eval: EvalConfig,
    /// Epochs trained into `model.bpk`.
    pub epochs: usize,
    /// Backend it was trained on.
    pub backend: Backend,
}

impl RunManifest {
    /// Checks that the stored hash is the hash of the stored spec.
    pub fn verify(&self, dir: &Path) -> Result<(), RunError> {
        if self.format != RUN_FORMAT {
            return Err(RunError::Invalid {
                dir: dir.to_path_buf(),
                reason: format!("run format {} (this build reads {RUN_FORMAT})", self.format),
            });
        }
        let actual = self.preprocess.hash();
        if actual != self.preprocess_sha256 {
            return Err(RunError::Invalid {
                dir: dir.to_path_buf(),
                reason: format!(
                    "preprocessing spec hash mismatch: {MANIFEST_FILE} records {} but its spec \
                     hashes to {actual}; refusing to run with preprocessing that differs from \
                     training",
                    self.preprocess_sha256
                ),
            });
        }
        Ok(())
    }
}

/// A run directory on disk.
#[derive(Debug, Clone)]
pub struct RunDir {
    root: PathBuf,
}

impl RunDir {
    /// The directory `dir` (not checked).
    pub fn at(dir: impl Into<PathBuf>) -> Self {
        Self { root: dir.into() }
    }

    /// Creates (if needed) `dir` and its sub-folders.
    pub fn create(dir: impl Into<PathBuf>) -> Result<Self, RunError> {
        let run = Self::at(dir);
        for d in [run.root.clone(), run.checkpoint_dir(), run.plots_dir()] {
            std::fs::create_dir_all(&d).map_err(|e| RunError::io(&d, e))?;
        }
        Ok(run)
    }

    /// The folder.
    pub fn root(&self) -> &Path {
        &self.root
    }

    /// A file inside the run.
    pub fn file(&self, name: &str) -> PathBuf {
        self.root.join(name)
    }

    /// The checkpoint folder.
    pub fn checkpoint_dir(&self) -> PathBuf {
        self.root.join("checkpoint")
    }

    /// The plots folder.
    pub fn plots_dir(&self) -> PathBuf {
        self.root.join("plots")
    }

    /// Writes `bytes` atomically to `name` inside the run.
    pub fn write(&self, name: &str, bytes: &[u8]) -> Result<(), RunError> {
        Ok(write_atomic(&self.file(name), bytes)?)
    }

    /// Writes the manifest.
    pub fn write_manifest(&self, manifest: &RunManifest) -> Result<(), RunError> {
        let json = serde_json::to_vec_pretty(manifest).map_err(|e| RunError::Invalid {
            dir: self.root.clone(),
            reason: format!("cannot serialise the manifest: {e}"),
        })?;
        self.write(MANIFEST_FILE, &json)
    }

    /// Reads and verifies the manifest.
    pub fn manifest(&self) -> Result<RunManifest, RunError> {
        let path = self.file(MANIFEST_FILE);
        let bytes = std::fs::read(&path).map_err(|e| RunError::io(&path, e))?;
        let manifest: RunManifest =
            serde_json::from_slice(&bytes).map_err(|e| RunError::Invalid {
                dir: self.root.clone(),
                reason: format!("{}: {e}", path.display()),
            })?;
        manifest.verify(&self.root)?;
        Ok(manifest)
    }

    /// Loads the final model on `device` (the manifest is read and verified first).
    pub fn load_model(&self, device: &Device) -> Result<(RunManifest, PihModel), RunError> {
        let manifest = self.manifest()?;
        let model = PihModel::load(&manifest.model, &self.file(MODEL_FILE), device)?;
        Ok((manifest, model))
    }
}

/// The exclusive right to write one run directory, held from [`RunDir::lock`] until dropped
/// (the lock file is removed then). A lock left by a process that no longer runs (killed, a
/// crashed machine) is taken over.
#[derive(Debug)]
pub struct RunLock {
    path: PathBuf,
}

impl Drop for RunLock {
    fn drop(&mut self) {
        let _ = std::fs::remove_file(&self.path);
    }
}

/// Whether process `pid` runs (Linux: `/proc`; elsewhere every holder is taken as alive and
/// the error says how to clear a stale lock).
fn process_alive(pid: u32) -> bool {
    let proc = Path::new("/proc");
    if proc.is_dir() {
        proc.join(pid.to_string()).exists()
    } else {
        true
    }
}

impl RunDir {
    /// Takes the run's lock: fails at once with [`RunError::Locked`], naming the holder, when
    /// another live process (or this one) writes the run.
    pub fn lock(&self) -> Result<RunLock, RunError> {
        std::fs::create_dir_all(&self.root).map_err(|e| RunError::io(&self.root, e))?;
        let path = self.file(LOCK_FILE);
        let me = std::process::id();
        for _ in 0..2 {
            match std::fs::OpenOptions::new()
                .write(true)
                .create_new(true)
                .open(&path)
            {
                Ok(mut file) => {
                    use std::io::Write;
                    writeln!(file, "{me}")
                        .and_then(|()| file.sync_all())
                        .map_err(|e| RunError::io(&path, e))?;
                    return Ok(RunLock { path });
                }
                Err(e) if e.kind() == std::io::ErrorKind::AlreadyExists => {
                    let holder = std::fs::read_to_string(&path)
                        .ok()
                        .and_then(|t| t.trim().parse::<u32>().ok());
                    match holder {
                        Some(pid) if pid == me || process_alive(pid) => {
                            return Err(RunError::Locked {
                                dir: self.root.clone(),
                                holder: pid,
                            });
                        }
                        // Stale (or half-written by a process killed while taking it).
                        _ => {
                            let _ = std::fs::remove_file(&path);
                        }
                    }
                }
                Err(e) => return Err(RunError::io(&path, e)),
            }
        }
        Err(RunError::Invalid {
            dir: self.root.clone(),
            reason: format!("cannot take the lock {}", path.display()),
        })
    }

    /// Whether the run holds results that a fresh start would destroy: a finished run's
    /// manifest, or a checkpoint to resume.
    pub fn has_results(&self) -> bool {
        self.file(MANIFEST_FILE).exists() || self.checkpoint_dir().join("state.json").exists()
    }

    /// Empties the run directory for a fresh start (everything but the lock), then recreates
    /// its sub-folders. Only with the lock held.
    pub fn clear(&self, _lock: &RunLock) -> Result<(), RunError> {
        let entries = std::fs::read_dir(&self.root).map_err(|e| RunError::io(&self.root, e))?;
        for entry in entries.flatten() {
            let path = entry.path();
            if entry.file_name() == LOCK_FILE {
                continue;
            }
            let result = if path.is_dir() {
                std::fs::remove_dir_all(&path)
            } else {
                std::fs::remove_file(&path)
            };
            result.map_err(|e| RunError::io(&path, e))?;
        }
        for d in [self.checkpoint_dir(), self.plots_dir()] {
            std::fs::create_dir_all(&d).map_err(|e| RunError::io(&d, e))?;
        }
        Ok(())
    }

    /// Removes the manifest (the commit point) before anything of a new result is written,
    /// so a crash never pairs new weights with an old manifest.
    pub fn uncommit(&self) -> Result<(), RunError> {
        Ok(data::remove_file_if_exists(&self.file(MANIFEST_FILE))?)
    }
}

/// Writes a run directory for a freshly initialised `model` (no training): the serving path's
/// benchmarks and tests use it where the weights' values do not matter. The radius domain
/// and in/out threshold are the task's defaults for the synthetic cell.
pub fn write_untrained(
    dir: &Path,
    model: &ModelConfig,
    preprocess: &PreprocessSpec,
    task: Task,
) -> Result<RunDir, RunError> {
    let run = RunDir::create(dir)?;
    let device = Backend::Flex.device()?;
    PihModel::new(model, &device)?.save(&run.file(MODEL_FILE))?;
    let cell = data::SynthConfig::for_task(task, data::CameraKind::Stereo);
    run.write_manifest(&RunManifest {
        format: RUN_FORMAT,
        name: format!("untrained-{}", model.variant.name()),
        model: model.clone(),
        preprocess: preprocess.clone(),
        preprocess_sha256: preprocess.hash(),
        task,
        r_max_mm: cell.r_range_mm().1,
        in_threshold_mm: cell.in_threshold(),
        eval: EvalConfig::default(),
        epochs: 0,
        backend: Backend::Flex,
    })?;
    Ok(run)
}

/// The most recently modified run directory under `runs_dir` that has a model.
pub fn latest_run(runs_dir: &Path) -> Result<PathBuf, RunError> {
    let entries = std::fs::read_dir(runs_dir).map_err(|e| RunError::io(runs_dir, e))?;
    let mut best: Option<(std::time::SystemTime, PathBuf)> = None;
    for entry in entries.flatten() {
        let dir = entry.path();
        // The manifest is written last: a run without one never finished.
        let manifest = dir.join(MANIFEST_FILE);
        if dir.join(MODEL_FILE).exists()
            && let Ok(meta) = std::fs::metadata(&manifest)
            && let Ok(time) = meta.modified()
            && best.as_ref().is_none_or(|(t, _)| time > *t)
        {
            best = Some((time, dir));
        }
    }
    best.map(|(_, dir)| dir).ok_or_else(|| RunError::Invalid {
        dir: runs_dir.to_path_buf(),
        reason: "no finished run (run.json and model.bpk) here: train one first (`cargo run --release -p train`)"
            .into(),
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_second_lock_fails_naming_the_holder_and_a_stale_one_is_taken_over() {
        let dir = tempfile::tempdir().unwrap();
        let run = RunDir::at(dir.path().join("r"));
        let lock = run.lock().unwrap();
        match run.lock() {
            Err(RunError::Locked { holder, .. }) => assert_eq!(holder, std::process::id()),
            other => panic!("{other:?}"),
        }
        drop(lock);
        assert!(!run.file(LOCK_FILE).exists());
        // A lock of a process that is gone (pid beyond Linux's pid_max) is stale.
        std::fs::write(run.file(LOCK_FILE), "4194305\n").unwrap();
        let _lock = run.lock().unwrap();
        let text = std::fs::read_to_string(run.file(LOCK_FILE)).unwrap();
        assert_eq!(text.trim(), std::process::id().to_string());
    }

    #[test]
    fn only_a_manifest_or_a_checkpoint_counts_as_results() {
        let dir = tempfile::tempdir().unwrap();
        let run = RunDir::create(dir.path().join("r")).unwrap();
        assert!(!run.has_results());
        run.write("config.toml", b"x").unwrap();
        assert!(!run.has_results());
        run.write(MANIFEST_FILE, b"{}").unwrap();
        assert!(run.has_results());
        let lock = run.lock().unwrap();
        run.clear(&lock).unwrap();
        assert!(!run.has_results() && run.file(LOCK_FILE).exists());
        assert!(run.checkpoint_dir().is_dir());
    }
}
