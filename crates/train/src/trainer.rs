//! The training loop: Adam, the plateau schedule, checkpoints every epoch, resume.

use std::io::IsTerminal;
use std::path::{Path, PathBuf};
use std::time::Instant;

use burn::optim::{AdamConfig, GradientsAccumulator, GradientsParams, ModuleOptimizer};
use burn::prelude::*;
use data::{Batch, Loader, LoaderConfig, Split};
use indicatif::{ProgressBar, ProgressStyle};
use model::decode::decode_prediction;
use model::loss::{cross_entropy, mse};
use model::{Backend, ModelConfig, Objective, PihModel, Prediction};
use serde::{Deserialize, Serialize};

use crate::TrainError;
use crate::config::{LoadedConfig, TrainConfig};
use crate::datasets::datasets;
use crate::ema::Ema;
use crate::eval::{self, Metrics, Record};
use crate::labels::{LabelConfig, angle_target, radius_target};
use crate::plateau::Plateau;
use crate::report;
use rundir::{MODEL_FILE, RUN_FORMAT, RunDir, RunManifest};

/// The batch's images as a `[batch, 4, S, S]` tensor on `device`.
pub fn batch_tensor(batch: &Batch, device: &Device) -> Tensor<4> {
    let s = batch.input_size as usize;
    let n = batch.images.len() / (4 * s * s).max(1);
    Tensor::from_data(TensorData::new(batch.images.clone(), [n, 4, s, s]), device)
}

/// Training targets for a batch.
struct Targets {
    angle: Tensor<2>,
    radius: Tensor<2>,
}

fn targets(
    batch: &Batch,
    config: &ModelConfig,
    labels: &LabelConfig,
    r_max_mm: f32,
    device: &Device,
) -> Targets {
    let n = batch.alpha_deg.len();
    match config.objective {
        Objective::Classification => {
            let (a_bins, r_bins) = (config.angle_bins, config.radius_bins);
            let mut angle = vec![0.0f32; n * a_bins];
            let mut radius = vec![0.0f32; n * r_bins];
            for i in 0..n {
                angle_target(
                    batch.alpha_deg[i],
                    a_bins,
                    labels.angle_kappa,
                    &mut angle[i * a_bins..(i + 1) * a_bins],
                );
                radius_target(
                    batch.r_mm[i],
                    r_max_mm,
                    r_bins,
                    labels.radius_sigma_bins,
                    &mut radius[i * r_bins..(i + 1) * r_bins],
                );
            }
            Targets {
                angle: Tensor::from_data(TensorData::new(angle, [n, a_bins]), device),
                radius: Tensor::from_data(TensorData::new(radius, [n, r_bins]), device),
            }
        }
        Objective::Regression => {
            let angle: Vec<f32> = batch
                .alpha_deg
                .iter()
                .flat_map(|a| {
                    let t = a.to_radians();
                    [t.cos(), t.sin()]
                })
                .collect();
            let radius: Vec<f32> = batch.r_mm.iter().map(|r| r / r_max_mm).collect();
            Targets {
                angle: Tensor::from_data(TensorData::new(angle, [n, 2]), device),
                radius: Tensor::from_data(TensorData::new(radius, [n, 1]), device),
            }
        }
    }
}

fn loss(prediction: Prediction, targets: Targets) -> Tensor<1> {
    match prediction {
        Prediction::Bins {
            angle_log_probs,
            radius_log_probs,
        } => {
            cross_entropy(angle_log_probs, targets.angle)
                + cross_entropy(radius_log_probs, targets.radius)
        }
        Prediction::Values {
            angle_cos_sin,
            radius_norm,
        } => mse(angle_cos_sin, targets.angle) + mse(radius_norm, targets.radius),
    }
}

fn scalar(t: Tensor<1>) -> f64 {
    t.into_data()
        .try_to_vec::<f32>()
        .ok()
        .and_then(|v| v.first().copied())
        .map_or(f64::NAN, f64::from)
}

/// The loss of one shard of a batch, weighted by `weight`, and its gradients for `model`'s
/// parameters.
fn shard_gradients(
    model: &PihModel,
    shard: &Batch,
    weight: Option<f32>,
    c: &TrainConfig,
    r_max_mm: f32,
    device: &Device,
) -> Result<(f64, GradientsParams), TrainError> {
    let x = batch_tensor(shard, device);
    let t = targets(shard, &c.model, &c.train.labels, r_max_mm, device);
    let mut l = loss(model.forward(x)?, t);
    if let Some(w) = weight {
        l = l.mul_scalar(w);
    }
    let grads = GradientsParams::from_grads(l.backward(), model);
    Ok((scalar(l), grads))
}

/// The batch's mean loss and its gradients, over `train.replicas` data-parallel shards.
///
/// Shard 0 runs on this thread on `model` itself; each other shard on a thread of its own, on
/// a replica (`valid().train()`: the same parameter ids on fresh autodiff leaves and batch-norm
/// states, so the shards' graphs share no node and Burn records them under separate locks).
/// Shards are contiguous and their gradients are summed in shard order, each loss weighted by
/// its share of the batch: the result does not depend on thread timing.
fn step_gradients(
    model: &PihModel,
    batch: &Batch,
    c: &TrainConfig,
    r_max_mm: f32,
    device: &Device,
) -> Result<(f64, GradientsParams), TrainError> {
    step_gradients_on(model, batch, c, r_max_mm, device, Pools::PerShard)
}

/// Where the shards of [`step_gradients_on`] run their operations' parallel loops.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
enum Pools {
    /// Each shard in a rayon pool of its own ([`replica_pools`]).
    PerShard,
    /// Every shard in rayon's global pool.
    #[cfg_attr(not(test), allow(dead_code))]
    Shared,
}

/// [`step_gradients`], its shards' parallel loops run as `pools` says.
fn step_gradients_on(
    model: &PihModel,
    batch: &Batch,
    c: &TrainConfig,
    r_max_mm: f32,
    device: &Device,
    pools: Pools,
) -> Result<(f64, GradientsParams), TrainError> {
    let n = batch.alpha_deg.len();
    let len = 4 * batch.input_size as usize * batch.input_size as usize;
    let inconsistent = || -> TrainError {
        data::DataError::Frame {
            message: format!(
                "a batch of {n} labels holds {} image values (expected {}), {} radii, {} \
                 indices and {} patch numbers",
                batch.images.len(),
                n * len,
                batch.r_mm.len(),
                batch.indices.len(),
                batch.patches.len()
            ),
        }
        .into()
    };
    if batch.images.len() != n * len
        || [batch.r_mm.len(), batch.indices.len(), batch.patches.len()] != [n; 3]
    {
        return Err(inconsistent());
    }
    let k = c.train.replicas.min(n / 2).max(1);
    if k == 1 {
        return shard_gradients(model, batch, None, c, r_max_mm, device);
    }
    let shards: Vec<Batch> = (0..k)
        .map(|i| batch.samples(i * n / k..(i + 1) * n / k))
        .collect::<Option<_>>()
        .ok_or_else(inconsistent)?;
    let weight = |b: &Batch| Some(b.alpha_deg.len() as f32 / n as f32);
    let replicas: Vec<PihModel> = (1..k).map(|_| model.valid().train()).collect();
    // The replicas' threads run the convolutions where this thread does.
    let engine = model::conv::engine();
    let pools = match pools {
        Pools::PerShard => replica_pools(k),
        Pools::Shared => Vec::new(),
    };
    let run = |i: usize, replica: &PihModel, shard: &Batch| {
        let work = || {
            let _engine = model::conv::use_engine(engine);
            shard_gradients(replica, shard, weight(shard), c, r_max_mm, device)
        };
        match pools.get(i) {
            Some(pool) => pool.install(work),
            None => work(),
        }
    };
    let results = std::thread::scope(|scope| {
        let handles: Vec<_> = replicas
            .iter()
            .zip(&shards[1..])
            .enumerate()
            .map(|(i, (replica, shard))| scope.spawn(move || run(i + 1, replica, shard)))
            .collect();
        let mut results = vec![run(0, model, &shards[0])];
        for handle in handles {
            results.push(
                handle
                    .join()
                    .unwrap_or_else(|panic| std::panic::resume_unwind(panic)),
            );
        }
        results
    });
    let mut total = 0.0;
    let mut sum = GradientsAccumulator::<PihModel>::new();
    for result in results {
        let (value, grads) = result?;
        total += value;
        sum.accumulate(model, grads);
    }
    Ok((total, sum.grads()))
}

/// A rayon pool per data-parallel shard, each of an equal share of the global pool's threads
/// (at least one), built on first use and kept for the process; empty when a pool cannot be
/// built (the shards then share rayon's global pool).
///
/// With one replica per core (the default on two cores), each shard's operations run on a
/// thread of their own: the parallel loops inside Burn's kernels and pih's (im2col, the
/// GEMMs, the batch-norm passes) run in line instead of handing each op's pieces to the
/// global pool's workers, which both shards fill at once and whose idle workers spin between
/// the pieces. The pieces' arithmetic does not depend on the thread count, so the gradients
/// are the global pool's to the bit (test `replica_pools_give_the_shared_pools_gradients`).
fn replica_pools(k: usize) -> Vec<std::sync::Arc<rayon::ThreadPool>> {
    static POOLS: std::sync::Mutex<Vec<std::sync::Arc<rayon::ThreadPool>>> =
        std::sync::Mutex::new(Vec::new());
    let Ok(mut pools) = POOLS.lock() else {
        return Vec::new();
    };
    while pools.len() < k {
        let i = pools.len();
        match rayon::ThreadPoolBuilder::new()
            .num_threads((rayon::current_num_threads() / k).max(1))
            .thread_name(move |_| format!("pih-replica-{i}"))
            .build()
        {
            Ok(pool) => pools.push(std::sync::Arc::new(pool)),
            Err(e) => {
                log::warn!(
                    "replica {i}: no thread pool of its own ({e}); the shards share rayon's"
                );
                return Vec::new();
            }
        }
    }
    pools.iter().take(k).cloned().collect()
}

/// One epoch's record in `metrics.jsonl`.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct EpochMetrics {
    /// 1-based epoch.
    pub epoch: usize,
    /// Learning rate used in this epoch.
    pub lr: f64,
    /// Mean training loss.
    pub train_loss: f64,
    /// Mean validation loss.
    pub val_loss: f64,
    /// Validation angle MAE (circular decoder), degrees.
    pub val_angle_mae_deg: f64,
    /// Validation radius MAE, mm.
    pub val_radius_mae_mm: f64,
    /// With `train.ema_decay`: the weight average's validation figures (the model the run
    /// keeps); the fields above are the optimiser's own weights', which the schedule follows.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub ema: Option<EmaMetrics>,
    /// Training samples per second (data loading included).
    pub samples_per_s: f64,
    /// Wall time of the epoch (training + validation), seconds.
    pub seconds: f64,
    /// Time the training loop waited for the loader, seconds.
    pub data_wait_s: f64,
}

/// The validation figures of the weight average in one epoch's record.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct EmaMetrics {
    /// Validation loss.
    pub val_loss: f64,
    /// Validation angle MAE (circular decoder), degrees.
    pub val_angle_mae_deg: f64,
    /// Validation radius MAE, mm.
    pub val_radius_mae_mm: f64,
}

/// What `--resume` needs besides the weights and the optimiser.
#[derive(Debug, Clone, Serialize, Deserialize)]
struct CheckpointState {
    /// Epochs completed.
    epoch: usize,
    plateau: Plateau,
    history: Vec<EpochMetrics>,
    /// SHA-256 of the resolved config the run started with.
    config_sha256: String,
    /// SHA-256 of the checkpoint's files by name (`epoch-NNNN.model.bpk`, `...optim.bin`,
    /// `...ema.bpk`), checked before resuming from them.
    #[serde(default)]
    files: std::collections::BTreeMap<String, String>,
    /// Updates the weight average (`epoch-NNNN.ema.bpk`) has had, when the run keeps one.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    ema_steps: Option<u64>,
}

/// Checks a checkpoint file against the hash its state recorded.
fn verify_checkpoint_file(
    run: &RunDir,
    path: &Path,
    bytes: &[u8],
    state: &CheckpointState,
) -> Result<(), TrainError> {
    let name = path
        .file_name()
        .map(|n| n.to_string_lossy().into_owned())
        .unwrap_or_default();
    match state.files.get(&name) {
        Some(expected) if *expected != sha256_hex(bytes) => Err(TrainError::Run {
            dir: run.root().to_path_buf(),
            reason: format!(
                "checkpoint {} is truncated or corrupt ({} bytes; its SHA-256 differs from the \
                 one state.json recorded): this run cannot resume from it; start it again with \
                 --force",
                path.display(),
                bytes.len()
            ),
        }),
        _ => Ok(()),
    }
}

const STATE_FILE: &str = "state.json";

pub(crate) fn sha256_hex(bytes: &[u8]) -> String {
    use sha2::{Digest, Sha256};
    Sha256::digest(bytes)
        .iter()
        .map(|b| format!("{b:02x}"))
        .collect()
}

/// Options of a training run that are not part of its config.
#[derive(Debug, Clone)]
pub struct RunOptions {
    /// Folder holding run directories and the synthetic-data cache.
    pub runs_dir: PathBuf,
    /// Backend override (`--backend`).
    pub backend: Option<Backend>,
    /// Show a progress bar (default: when stdout is a terminal).
    pub progress: bool,
    /// Print per-epoch lines and summaries.
    pub verbose: bool,
    /// End each training epoch after this many batches (benchmarks and smoke runs; `None` =
    /// the whole split).
    pub max_train_batches: Option<usize>,
    /// Start afresh over a run of the same name that has results (`--force`); without it such
    /// a run is refused.
    pub force: bool,
}

impl Default for RunOptions {
    fn default() -> Self {
        Self {
            runs_dir: PathBuf::from("runs"),
            backend: None,
            progress: std::io::stdout().is_terminal(),
            verbose: true,
            max_train_batches: None,
            force: false,
        }
    }
}

/// The outcome of a finished run.
#[derive(Debug, Clone)]
pub struct RunSummary {
    /// The run directory.
    pub dir: PathBuf,
    /// Test metrics.
    pub test: Metrics,
    /// Per-epoch history.
    pub history: Vec<EpochMetrics>,
    /// Wall time of this invocation, seconds.
    pub seconds: f64,
    /// With `init`: the validation loss of the initial weights, before any step.
    pub initial_val_loss: Option<f64>,
    /// Scenes of the training split, the rehearsed ones included.
    pub train_scenes: usize,
    /// Of those, scenes mixed in from `[data.rehearse]`.
    pub rehearsed_scenes: usize,
}

/// Validation loss and metrics of `model` on the validation split (nominal patch).
fn validate(
    model: &PihModel,
    val_loader: &Loader,
    c: &TrainConfig,
    r_max_mm: f32,
    in_threshold_mm: f32,
    eval_device: &Device,
) -> Result<(f64, eval::Metrics), TrainError> {
    let valid = model.valid();
    let mut val_loss_sum = 0.0;
    let mut val_n = 0usize;
    let mut records = Vec::new();
    for batch in val_loader.epoch(0) {
        let batch = batch?;
        let x = batch_tensor(&batch, eval_device);
        let t = targets(&batch, &c.model, &c.train.labels, r_max_mm, eval_device);
        let prediction = valid.forward(x)?;
        let n = batch.alpha_deg.len();
        val_loss_sum += scalar(loss(prediction.clone(), t)) * n as f64;
        val_n += n;
        for (i, d) in decode_prediction(prediction, r_max_mm, c.eval.threshold)?
            .into_iter()
            .enumerate()
        {
            records.push(Record {
                index: batch.indices.get(i).copied().unwrap_or_default(),
                patch: 0,
                alpha_true_deg: batch.alpha_deg[i],
                r_true_mm: batch.r_mm[i],
                alpha_deg: d.alpha_deg,
                alpha_eq51_deg: d.alpha_eq51_deg,
                r_mm: d.r_mm,
                confidence: d.confidence,
            });
        }
    }
    Ok((
        val_loss_sum / val_n.max(1) as f64,
        eval::metrics(&records, in_threshold_mm),
    ))
}

/// The weights of the finished run `source` for config `c`, after checking that its network
/// and preprocessing are `c`'s (`config` names the config file in errors).
fn initial_weights(
    source: &std::path::Path,
    c: &TrainConfig,
    config: &std::path::Path,
    device: &Device,
) -> Result<PihModel, TrainError> {
    let from = RunDir::at(source);
    let manifest = from.manifest()?;
    let refuse = |reason: String| TrainError::InvalidConfig {
        path: config.to_path_buf(),
        key: "init".into(),
        reason: format!("{}: {reason}", source.display()),
    };
    if manifest.model != c.model {
        return Err(refuse(format!(
            "its network ({}, width {}, {}x{} input, {} / {} bins) is not this config's ({}, width {}, {}x{} input, {} / {} bins)",
            manifest.model.variant,
            manifest.model.width,
            manifest.model.input_size,
            manifest.model.input_size,
            manifest.model.angle_bins,
            manifest.model.radius_bins,
            c.model.variant,
            c.model.width,
            c.model.input_size,
            c.model.input_size,
            c.model.angle_bins,
            c.model.radius_bins,
        )));
    }
    if manifest.preprocess_sha256 != c.preprocess.hash() {
        return Err(refuse(format!(
            "its preprocessing (hash {}) is not this config's ({}): the weights were trained on \
             other inputs",
            manifest.preprocess_sha256,
            c.preprocess.hash()
        )));
    }
    let path = from.file(MODEL_FILE);
    let bytes = std::fs::read(&path).map_err(|e| TrainError::io(&path, e))?;
    Ok(PihModel::from_file_bytes(&c.model, bytes, &path, device)?)
}

pub(crate) fn progress_bar(enabled: bool, len: u64, prefix: &str) -> ProgressBar {
    if !enabled {
        return ProgressBar::hidden();
    }
    let bar = ProgressBar::new(len);
    if let Ok(style) =
        ProgressStyle::with_template("{prefix:>9} [{bar:30}] {pos}/{len} {msg} ({elapsed} < {eta})")
    {
        bar.set_style(style.progress_chars("=> "));
    }
    bar.set_prefix(prefix.to_owned());
    bar
}

/// Trains `loaded` into `<runs_dir>/<name>`, or continues the run in `resume`.
pub fn train(
    loaded: &LoadedConfig,
    options: &RunOptions,
    resume: bool,
) -> Result<RunSummary, TrainError> {
    let started = Instant::now();
    let c: &TrainConfig = &loaded.config;
    let run = RunDir::create(options.runs_dir.join(&c.name))?;
    // One writer per run; a second training of the same name fails here, naming the holder.
    let lock = run.lock()?;
    if !resume && run.has_results() {
        if !options.force {
            return Err(TrainError::RunExists {
                dir: run.root().to_path_buf(),
                finished: run.file(rundir::MANIFEST_FILE).exists(),
            });
        }
        run.clear(&lock)?;
    }
    // The manifest is the commit point: gone before anything new is written, back last.
    run.uncommit()?;
    let resolved = toml::to_string_pretty(c).map_err(|e| TrainError::Run {
        dir: run.root().to_path_buf(),
        reason: format!("cannot serialise the config: {e}"),
    })?;
    let config_sha256 = sha256_hex(resolved.as_bytes());
    let backend = options.backend.unwrap_or(c.backend);
    let device = backend.training_device()?;
    // On this thread (and the replicas'), until the run returns: its convolutions, its
    // evaluation's included.
    let _engine = model::conv::use_engine(c.train.conv);
    let (dataset, test_dataset) = datasets(loaded, &options.runs_dir, options.progress)?;
    let meta = dataset.meta().clone();
    let r_max_mm = meta.r_max_mm;

    let train_idx = dataset.split_indices(Split::Train);
    let rehearsed_scenes = dataset.rehearsed();
    let val_idx = dataset.split_indices(Split::Val);
    let test_idx = match &test_dataset {
        Some(ds) => (0..ds.len()).collect(),
        None => dataset.split_indices(Split::Test),
    };
    let train_samples = train_idx.len() * c.train.patches_per_scene;
    if c.train.batch_size > train_samples {
        return Err(TrainError::InvalidConfig {
            path: loaded.path.clone(),
            key: "train.batch_size".into(),
            reason: format!(
                "is {} but the training split has only {train_samples} samples ({} scenes x {} \
                 patches)",
                c.train.batch_size,
                train_idx.len(),
                c.train.patches_per_scene
            ),
        });
    }
    if val_idx.is_empty() || test_idx.is_empty() {
        return Err(TrainError::Mismatch {
            dataset: dataset.root().to_path_buf(),
            config: loaded.path.clone(),
            reason: format!(
                "needs validation and test samples, has {} and {}",
                val_idx.len(),
                test_idx.len()
            ),
        });
    }

    let train_loader = Loader::new(
        dataset.clone(),
        train_idx.clone(),
        c.preprocess.clone(),
        c.augment.enabled.then_some(c.augment.spec),
        LoaderConfig {
            batch_size: c.train.batch_size,
            workers: c.data.workers,
            seed: c.seed,
            patches_per_scene: c.train.patches_per_scene,
            shuffle: true,
            drop_last: true,
            cache_bytes: c.data.cache_bytes(),
        },
    )?;
    let val_loader = Loader::new(
        dataset.clone(),
        val_idx,
        c.preprocess.clone(),
        None,
        LoaderConfig {
            batch_size: c.train.batch_size,
            workers: c.data.workers,
            seed: 0,
            patches_per_scene: 1,
            shuffle: false,
            drop_last: false,
            cache_bytes: c.data.cache_bytes(),
        },
    )?;

    device.seed(c.seed);
    let mut model = PihModel::new(&c.model, &device)?;
    let mut adam = AdamConfig::new();
    if c.train.weight_decay > 0.0 {
        adam = adam.with_weight_decay(Some(burn::optim::decay::WeightDecayConfig::new(
            c.train.weight_decay as f32,
        )));
    }
    let mut optim: ModuleOptimizer = adam.init();
    let mut plateau = Plateau::new(c.train.plateau, c.train.lr);
    let mut history: Vec<EpochMetrics> = Vec::new();
    let mut start_epoch = 0;
    // The weight average: the checkpoint's on resume, else started below from the weights
    // training starts with (fresh or `init`).
    let keeps_average = c.train.ema_decay > 0.0;
    let mut ema: Option<Ema> = None;

    let eval_device = device.clone().without_autodiff();
    let state_path = run.checkpoint_dir().join(STATE_FILE);
    if resume {
        let bytes = std::fs::read(&state_path).map_err(|e| TrainError::io(&state_path, e))?;
        let state: CheckpointState =
            serde_json::from_slice(&bytes).map_err(|e| TrainError::Run {
                dir: run.root().to_path_buf(),
                reason: format!("{}: {e}", state_path.display()),
            })?;
        if state.config_sha256 != config_sha256 {
            return Err(TrainError::Run {
                dir: run.root().to_path_buf(),
                reason: "the config differs from the one the run started with; resume with \
                         the run's own config.toml"
                    .into(),
            });
        }
        let stem = run
            .checkpoint_dir()
            .join(format!("epoch-{:04}", state.epoch));
        let model_path = stem.with_extension("model.bpk");
        let model_bytes = std::fs::read(&model_path).map_err(|e| TrainError::io(&model_path, e))?;
        verify_checkpoint_file(&run, &model_path, &model_bytes, &state)?;
        model = PihModel::from_file_bytes(&c.model, model_bytes, &model_path, &device)?;
        let optim_path = stem.with_extension("optim.bin");
        let optim_bytes = std::fs::read(&optim_path).map_err(|e| TrainError::io(&optim_path, e))?;
        verify_checkpoint_file(&run, &optim_path, &optim_bytes, &state)?;
        optim = optim
            .from_bytes(burn::tensor::Bytes::from_bytes_vec(optim_bytes))
            .map_err(|e| TrainError::Run {
                dir: run.root().to_path_buf(),
                reason: format!("{}: {e}", optim_path.display()),
            })?;
        if keeps_average {
            let path = stem.with_extension("ema.bpk");
            let (Some(steps), Ok(bytes)) = (state.ema_steps, std::fs::read(&path)) else {
                return Err(TrainError::Run {
                    dir: run.root().to_path_buf(),
                    reason: format!(
                        "the config keeps a weight average (train.ema_decay) but the checkpoint \
                         has none readable at {}",
                        path.display()
                    ),
                });
            };
            verify_checkpoint_file(&run, &path, &bytes, &state)?;
            let average = PihModel::from_file_bytes(&c.model, bytes, &path, &eval_device)?;
            ema = Some(Ema::resume(average, c.train.ema_decay, steps));
        }
        plateau = state.plateau;
        history = state.history;
        start_epoch = state.epoch;
        if options.verbose {
            log::info!(
                "resuming {} after epoch {start_epoch}/{}",
                run.root().display(),
                c.train.epochs
            );
        }
    } else {
        run.write("config.toml", resolved.as_bytes())?;
    }
    let mut initial_val_loss = None;
    if let (Some(source), false) = (&c.init, resume) {
        model = initial_weights(source, c, &loaded.path, &device)?;
        let (val_loss, _) = validate(
            &model,
            &val_loader,
            c,
            r_max_mm,
            meta.in_threshold_mm,
            &eval_device,
        )?;
        if options.verbose {
            log::info!(
                "fine-tuning from {}: validation loss {val_loss:.4} before the first step",
                source.display()
            );
        }
        initial_val_loss = Some(val_loss);
    }
    if !c.train.freeze.is_empty() {
        // After `init` or a resumed checkpoint: a saved model does not keep the setting.
        model = model.freeze(&c.train.freeze);
        if options.verbose {
            let stages: Vec<String> = c.train.freeze.iter().map(|s| s.to_string()).collect();
            log::info!(
                "frozen: {} ({} of {} weights train)",
                stages.join(", "),
                model.num_trainable_params(),
                model.num_params()
            );
        }
    }
    if keeps_average && ema.is_none() {
        ema = Some(Ema::new(&model, c.train.ema_decay));
    }
    if options.verbose && !resume {
        let rehearsed = match rehearsed_scenes {
            0 => String::new(),
            n => format!(
                " ({n} of them rehearsed from {})",
                dataset.root_of(dataset.len() - 1).display()
            ),
        };
        log::info!(
            "training {} ({}, {} scenes: {} train{rehearsed} x {} patches, {} val, {} test) on \
             {backend} for {} epochs -> {}",
            c.name,
            c.model.variant,
            dataset.len(),
            train_idx.len(),
            c.train.patches_per_scene,
            val_loader.len_samples(),
            test_idx.len(),
            c.train.epochs,
            run.root().display()
        );
    }

    for epoch in start_epoch..c.train.epochs {
        let epoch_start = Instant::now();
        let epoch_lr = plateau.lr();
        let steps_per_epoch = options
            .max_train_batches
            .map_or(train_loader.len_batches(), |m| {
                m.min(train_loader.len_batches())
            });
        let mut lr = epoch_lr;
        let bar = progress_bar(
            options.progress,
            train_loader.len_batches() as u64,
            &format!("epoch {}", epoch + 1),
        );
        let mut loss_sum = 0.0;
        let mut batches = 0usize;
        let mut samples = 0usize;
        let mut data_wait = 0.0;
        let mut iter = train_loader.epoch(epoch as u64);
        loop {
            if options.max_train_batches.is_some_and(|max| batches >= max) {
                break;
            }
            let wait = Instant::now();
            let Some(batch) = iter.next() else { break };
            data_wait += wait.elapsed().as_secs_f64();
            let batch = batch?;
            let (value, grads) = step_gradients(&model, &batch, c, r_max_mm, &device)?;
            lr = c.train.schedule.lr_at(
                epoch_lr,
                c.train.lr,
                epoch * steps_per_epoch + batches,
                c.train.epochs * steps_per_epoch,
            );
            if !value.is_finite() {
                // Diverged: stop before the step, so no NaN weight is ever checkpointed; the
                // last complete epoch's checkpoint stays the one `--resume` continues from.
                return Err(TrainError::NonFiniteLoss {
                    epoch: epoch + 1,
                    batch: batches + 1,
                    value,
                });
            }
            model = optim.step(lr, model, grads);
            if let Some(ema) = &mut ema {
                ema.update(&model)?;
            }
            loss_sum += value;
            batches += 1;
            samples += batch.alpha_deg.len();
            bar.inc(1);
            let rate = samples as f64 / epoch_start.elapsed().as_secs_f64().max(1e-9);
            bar.set_message(format!(
                "loss {:.4} lr {lr:.1e} {rate:.1} samples/s",
                loss_sum / batches as f64
            ));
        }
        bar.finish_and_clear();
        let train_seconds = epoch_start.elapsed().as_secs_f64();

        // Validation on the nominal patch, the deployment view.
        let (val_loss, val) = validate(
            &model,
            &val_loader,
            c,
            r_max_mm,
            meta.in_threshold_mm,
            &eval_device,
        )?;
        plateau.step(val_loss);
        let ema_metrics = match &ema {
            Some(ema) => {
                let (val_loss, val) = validate(
                    ema.model(),
                    &val_loader,
                    c,
                    r_max_mm,
                    meta.in_threshold_mm,
                    &eval_device,
                )?;
                Some(EmaMetrics {
                    val_loss,
                    val_angle_mae_deg: val.angle_mae_deg,
                    val_radius_mae_mm: val.radius_mae_mm,
                })
            }
            None => None,
        };
        let m = EpochMetrics {
            epoch: epoch + 1,
            lr,
            train_loss: loss_sum / batches.max(1) as f64,
            val_loss,
            val_angle_mae_deg: val.angle_mae_deg,
            val_radius_mae_mm: val.radius_mae_mm,
            ema: ema_metrics,
            samples_per_s: samples as f64 / train_seconds.max(1e-9),
            seconds: epoch_start.elapsed().as_secs_f64(),
            data_wait_s: data_wait,
        };
        if options.verbose {
            log::info!(
                "epoch {:>3}/{} train_loss {:.4} val_loss {:.4} val_angle_mae {:.2} deg \
                 val_radius_mae {:.3} mm lr {:.1e} {:.1} samples/s ({:.0} s, data wait {:.1} s)",
                m.epoch,
                c.train.epochs,
                m.train_loss,
                m.val_loss,
                m.val_angle_mae_deg,
                m.val_radius_mae_mm,
                m.lr,
                m.samples_per_s,
                m.seconds,
                m.data_wait_s
            );
            if let Some(e) = &m.ema {
                log::info!(
                    "          weight average: val_loss {:.4} val_angle_mae {:.2} deg \
                     val_radius_mae {:.3} mm",
                    e.val_loss,
                    e.val_angle_mae_deg,
                    e.val_radius_mae_mm
                );
            }
        }
        history.push(m);
        write_metrics(&run, &history)?;
        checkpoint(
            &run,
            &model,
            ema.as_ref(),
            &optim,
            epoch + 1,
            &plateau,
            &history,
            &config_sha256,
        )?;
    }

    // Final model (the weight average, when the run keeps one), evaluation, and the manifest
    // last: a run without one never finished.
    let valid = match &ema {
        Some(ema) => ema.model().clone(),
        None => model.valid(),
    };
    valid.save(&run.file(MODEL_FILE))?;
    let manifest = RunManifest {
        format: RUN_FORMAT,
        name: c.name.clone(),
        model: c.model.clone(),
        preprocess: c.preprocess.clone(),
        preprocess_sha256: c.preprocess.hash(),
        task: meta.task,
        r_max_mm,
        in_threshold_mm: meta.in_threshold_mm,
        eval: c.eval,
        epochs: c.train.epochs,
        backend,
    };

    let test_ds = test_dataset.unwrap_or_else(|| dataset.clone());
    let report = report::evaluate_and_report(
        &run,
        &manifest,
        &valid,
        test_ds,
        test_idx,
        c.data.workers,
        c.train.batch_size,
        &history,
        &eval_device,
    )?;
    run.write_manifest(&manifest)?;
    drop(lock);
    let seconds = started.elapsed().as_secs_f64();
    if options.verbose {
        log::info!(
            "test ({} samples): angle MAE {:.2} deg (Eq 5.1: {:.2} deg), radius MAE {:.3} mm, \
             in/out accuracy {:.1} %  [{:.0} s] -> {}",
            report.n,
            report.angle_mae_deg,
            report.angle_mae_eq51_deg,
            report.radius_mae_mm,
            100.0 * report.inout.accuracy(),
            seconds,
            run.file("report.md").display()
        );
    }
    Ok(RunSummary {
        dir: run.root().to_path_buf(),
        test: report,
        history,
        seconds,
        initial_val_loss,
        train_scenes: train_idx.len(),
        rehearsed_scenes,
    })
}

fn write_metrics(run: &RunDir, history: &[EpochMetrics]) -> Result<(), TrainError> {
    let mut text = String::new();
    for m in history {
        let line = serde_json::to_string(m).map_err(|e| TrainError::Run {
            dir: run.root().to_path_buf(),
            reason: format!("cannot serialise metrics: {e}"),
        })?;
        text.push_str(&line);
        text.push('\n');
    }
    Ok(run.write("metrics.jsonl", text.as_bytes())?)
}

/// Writes the epoch's weights and optimiser state, then the state file that points at them.
/// Older checkpoints are removed only after the new state file is in place.
#[allow(clippy::too_many_arguments)]
fn checkpoint(
    run: &RunDir,
    model: &PihModel,
    ema: Option<&Ema>,
    optim: &ModuleOptimizer,
    epoch: usize,
    plateau: &Plateau,
    history: &[EpochMetrics],
    config_sha256: &str,
) -> Result<(), TrainError> {
    let dir = run.checkpoint_dir();
    let stem = dir.join(format!("epoch-{epoch:04}"));
    let model_path = stem.with_extension("model.bpk");
    let model_bytes = model.save_bytes(&model_path)?;
    let optim_bytes = optim.into_bytes().map_err(|e| TrainError::Run {
        dir: run.root().to_path_buf(),
        reason: format!("cannot serialise the optimiser: {e}"),
    })?;
    data::write_atomic(&stem.with_extension("optim.bin"), &optim_bytes)?;
    let mut files: std::collections::BTreeMap<String, String> = [
        (
            format!("epoch-{epoch:04}.model.bpk"),
            sha256_hex(&model_bytes),
        ),
        (
            format!("epoch-{epoch:04}.optim.bin"),
            sha256_hex(&optim_bytes),
        ),
    ]
    .into_iter()
    .collect();
    if let Some(ema) = ema {
        let bytes = ema.model().save_bytes(&stem.with_extension("ema.bpk"))?;
        files.insert(format!("epoch-{epoch:04}.ema.bpk"), sha256_hex(&bytes));
    }
    let state = CheckpointState {
        epoch,
        plateau: plateau.clone(),
        history: history.to_vec(),
        config_sha256: config_sha256.to_owned(),
        files,
        ema_steps: ema.map(Ema::steps),
    };
    let json = serde_json::to_vec_pretty(&state).map_err(|e| TrainError::Run {
        dir: run.root().to_path_buf(),
        reason: format!("cannot serialise the checkpoint state: {e}"),
    })?;
    data::write_atomic(&dir.join(STATE_FILE), &json)?;
    // The state now points at this epoch: drop older ones.
    if let Ok(entries) = std::fs::read_dir(&dir) {
        let keep = format!("epoch-{epoch:04}.");
        for entry in entries.flatten() {
            let name = entry.file_name().to_string_lossy().into_owned();
            if name.starts_with("epoch-") && !name.starts_with(&keep) {
                let _ = std::fs::remove_file(entry.path());
            }
        }
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use burn::module::{ModuleVisitor, Param};

    use super::*;

    /// The quick-start config at tiny sizes (width 1/16, 32x32), batch 8.
    fn tiny(replicas: usize) -> TrainConfig {
        let path = Path::new(env!("CARGO_MANIFEST_DIR")).join("../../configs/quickstart.toml");
        let overrides = [
            "model.width=0.0625",
            "model.input_size=32",
            "preprocess.input_size=32",
            "train.batch_size=8",
        ]
        .iter()
        .map(|s| (*s).to_owned())
        .chain([format!("train.replicas={replicas}")])
        .collect::<Vec<_>>();
        LoadedConfig::load(&path, &overrides).unwrap().config
    }

    /// `n` samples of 32x32 pseudo-random RGB-D and labels; with `twice`, the first half
    /// repeated, so both halves are the same samples.
    fn batch(n: usize, twice: bool) -> Batch {
        batch_of(n, 32, twice)
    }

    /// [`batch`] of `s`x`s` images.
    fn batch_of(n: usize, s: usize, twice: bool) -> Batch {
        let mut state = 0x2545_f491_u32;
        let mut next = move || {
            state ^= state << 13;
            state ^= state >> 17;
            state ^= state << 5;
            state as f32 / u32::MAX as f32
        };
        let unique = if twice { n / 2 } else { n };
        let mut images: Vec<f32> = (0..unique * 4 * s * s)
            .map(|_| next() * 2.0 - 1.0)
            .collect();
        let mut alpha_deg: Vec<f32> = (0..unique).map(|_| next() * 360.0).collect();
        let mut r_mm: Vec<f32> = (0..unique).map(|_| 1.5 + next() * 4.5).collect();
        if twice {
            images.extend_from_within(..);
            alpha_deg.extend_from_within(..);
            r_mm.extend_from_within(..);
        }
        Batch {
            images,
            alpha_deg,
            r_mm,
            indices: (0..n).collect(),
            patches: vec![0; n],
            batch_size: n,
            input_size: s as u32,
        }
    }

    /// Every parameter's gradient, in the module's visiting order.
    fn gradients(model: &PihModel, grads: &GradientsParams) -> Vec<Vec<f32>> {
        struct Collect<'a>(&'a GradientsParams, Vec<Vec<f32>>);
        impl ModuleVisitor for Collect<'_> {
            fn visit_float<const D: usize>(&mut self, param: &Param<Tensor<D>>) {
                if let Some(g) = self.0.get::<D>(param.id) {
                    self.1.push(g.into_data().try_to_vec::<f32>().unwrap());
                }
            }
        }
        let mut collect = Collect(grads, Vec::new());
        model.visit(&mut collect);
        collect.1
    }

    fn model(config: &TrainConfig, device: &Device) -> PihModel {
        PihModel::new(&config.model, device).unwrap()
    }

    /// The largest difference between `a` and `b` relative to `b`'s largest magnitude.
    fn relative(a: &[Vec<f32>], b: &[Vec<f32>]) -> f32 {
        assert_eq!(a.len(), b.len());
        let scale = b.iter().flatten().fold(0.0f32, |m, v| m.max(v.abs()));
        let diff = a
            .iter()
            .zip(b)
            .flat_map(|(x, y)| {
                assert_eq!(x.len(), y.len());
                x.iter().zip(y).map(|(p, q)| (p - q).abs())
            })
            .fold(0.0f32, f32::max);
        diff / scale
    }

    /// When both halves of a batch are the same samples, each shard's batch statistics are the
    /// whole batch's, so two replicas must give one replica's loss, gradients and running
    /// statistics: this checks the sharding, the weighting and the sum.
    #[test]
    fn two_replicas_on_two_equal_halves_equal_one() {
        let device = model::Backend::Flex.training_device().unwrap();
        // Fixed weights: the comparison is then the same computation on every run.
        device.seed(7);
        let (one, two) = (tiny(1), tiny(2));
        let b = batch(8, true);
        let m1 = model(&one, &device);
        // The same weights with batch-norm running statistics of their own.
        let m2 = m1.valid().train();
        let (loss1, g1) = step_gradients(&m1, &b, &one, 6.0, &device).unwrap();
        let (loss2, g2) = step_gradients(&m2, &b, &two, 6.0, &device).unwrap();
        assert!(loss1.is_finite() && loss1 > 0.0);
        assert!((loss1 - loss2).abs() <= 1e-5 * loss1, "{loss1} vs {loss2}");
        let (g1, g2) = (gradients(&m1, &g1), gradients(&m2, &g2));
        assert!(!g1.is_empty());
        let err = relative(&g2, &g1);
        assert!(err < 1e-4, "gradients differ by {err} of their size");
        // Batch norm's running statistics (shard 0's) equal the whole batch's.
        let x = batch_tensor(&batch(2, false), &device.clone().inner());
        let out = |m: &PihModel| match m.valid().forward(x.clone()).unwrap() {
            Prediction::Bins {
                angle_log_probs, ..
            } => angle_log_probs.into_data().try_to_vec::<f32>().unwrap(),
            Prediction::Values { .. } => unreachable!("classification config"),
        };
        let err = relative(&[out(&m2)], &[out(&m1)]);
        assert!(err < 1e-4, "running statistics differ: {err}");
    }

    /// Different halves: the shards differ, the result does not depend on thread timing, and
    /// it differs from one replica's (each shard normalises over its own samples).
    #[test]
    fn replicas_are_deterministic_and_shard_batch_norm() {
        let device = model::Backend::Flex.training_device().unwrap();
        let b = batch(8, false);
        let one = tiny(1);
        let m = model(&one, &device);
        let (_, g1) = step_gradients(&m, &b, &one, 6.0, &device).unwrap();
        let g1 = gradients(&m, &g1);
        for replicas in [2, 3] {
            let c = tiny(replicas);
            let runs: Vec<(f64, Vec<Vec<f32>>)> = (0..3)
                .map(|_| {
                    let (loss, g) = step_gradients(&m, &b, &c, 6.0, &device).unwrap();
                    (loss, gradients(&m, &g))
                })
                .collect();
            for run in &runs[1..] {
                assert_eq!(run.0.to_bits(), runs[0].0.to_bits(), "{replicas} replicas");
                assert_eq!(
                    run.1, runs[0].1,
                    "{replicas} replicas: gradients not bit-identical"
                );
            }
            assert!(relative(&runs[0].1, &g1) > 1e-3, "{replicas} replicas");
        }
        // An inconsistent batch is a typed error, not a panic.
        let mut short = batch(8, false);
        short.images.truncate(100);
        let err = step_gradients(&m, &short, &tiny(2), 6.0, &device).unwrap_err();
        assert!(err.to_string().contains("100 image values"), "{err}");
        // A batch too short to give each replica two samples runs on fewer.
        let (loss, _) = step_gradients(&m, &batch(3, false), &tiny(2), 6.0, &device).unwrap();
        let (reference, _) = step_gradients(&m, &batch(3, false), &one, 6.0, &device).unwrap();
        assert_eq!(loss.to_bits(), reference.to_bits());
    }

    /// A step on pih's convolutions (`train.conv = "pih"`), on two replicas, gives Burn's loss
    /// and gradients to float rounding and is deterministic.
    #[test]
    fn pih_convolutions_give_burns_step_to_rounding_deterministically() {
        let device = model::Backend::Flex.training_device().unwrap();
        let b = batch(8, false);
        let c = tiny(2);
        let m = model(&c, &device);
        let (burn_loss, g) = step_gradients(&m, &b, &c, 6.0, &device).unwrap();
        let burn = gradients(&m, &g);
        let engine = model::conv::use_engine(model::conv::ConvEngine::Pih);
        let runs: Vec<(f64, Vec<Vec<f32>>)> = (0..2)
            .map(|_| {
                let (loss, g) = step_gradients(&m, &b, &c, 6.0, &device).unwrap();
                (loss, gradients(&m, &g))
            })
            .collect();
        drop(engine);
        assert_eq!(runs[1].0.to_bits(), runs[0].0.to_bits());
        assert_eq!(runs[1].1, runs[0].1, "pih's step is not deterministic");
        assert!((runs[0].0 - burn_loss).abs() < 1e-4 * burn_loss.abs().max(1.0));
        let d = relative(&runs[0].1, &burn);
        assert!(d < 1e-3, "gradients differ from Burn's by {d}");
        assert!(
            runs[0].1 != burn,
            "the pih path ran (Burn's digits differ in the last bits)"
        );
    }

    /// Each shard in a pool of its own gives the shared pool's loss and gradients to the bit,
    /// on both engines, at the quick start's shape (whose GEMMs and copies are large enough
    /// for Burn's and pih's parallel loops to split them).
    #[test]
    fn replica_pools_give_the_shared_pools_gradients() {
        let device = model::Backend::Flex.training_device().unwrap();
        let path = Path::new(env!("CARGO_MANIFEST_DIR")).join("../../configs/quickstart.toml");
        let overrides = [
            "train.batch_size=16".to_owned(),
            "train.replicas=2".to_owned(),
        ];
        let c = LoadedConfig::load(&path, &overrides).unwrap().config;
        assert_eq!((c.model.input_size, c.train.replicas), (64, 2));
        let b = batch_of(16, 64, false);
        let m = model(&c, &device);
        let pools = replica_pools(2);
        assert_eq!(pools.len(), 2);
        for pool in &pools {
            assert_eq!(
                pool.current_num_threads(),
                (rayon::current_num_threads() / 2).max(1)
            );
        }
        for engine in [model::conv::ConvEngine::Burn, model::conv::ConvEngine::Pih] {
            let _engine = model::conv::use_engine(engine);
            let step = |pools| {
                let (loss, g) = step_gradients_on(&m, &b, &c, 6.0, &device, pools).unwrap();
                (loss.to_bits(), gradients(&m, &g))
            };
            let (own, shared) = (step(Pools::PerShard), step(Pools::Shared));
            assert_eq!(own.0, shared.0, "{engine:?}: the loss differs");
            assert!(!own.1.is_empty());
            assert_eq!(own.1, shared.1, "{engine:?}: the gradients differ");
        }
    }
}
