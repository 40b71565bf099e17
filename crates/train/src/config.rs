//! The training config: one TOML file, parsed into serde structs with unknown keys refused.
//!
//! Every table and its defaults are documented in `configs/quickstart.toml`.

use std::path::{Path, PathBuf};

use data::{AugmentSpec, Background, CameraKind, PreprocessSpec, SynthConfig, Task};
use model::conv::ConvEngine;
use model::{Backend, ModelConfig};
pub use rundir::EvalConfig;
use serde::{Deserialize, Serialize};

use crate::TrainError;
use crate::labels::LabelConfig;
use crate::plateau::PlateauConfig;

/// A complete training run: data, preprocessing, model, loop and evaluation.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct TrainConfig {
    /// Run name: the run directory is `<runs_dir>/<name>`.
    pub name: String,
    /// Seed of model initialisation, shuffling, patches and augmentation.
    #[serde(default)]
    pub seed: u64,
    /// Compute backend (`flex`, `ndarray`, `wgpu`, `cuda`); `--backend` overrides it.
    #[serde(default)]
    pub backend: Backend,
    /// Where the data comes from.
    pub data: DataConfig,
    /// The preprocessing (saved with the model; `infer` applies exactly this).
    #[serde(default)]
    pub preprocess: PreprocessSpec,
    /// Training-split augmentation.
    #[serde(default)]
    pub augment: AugmentConfig,
    /// The network.
    pub model: ModelConfig,
    /// The optimisation loop.
    pub train: LoopConfig,
    /// Evaluation and decoding.
    #[serde(default)]
    pub eval: EvalConfig,
    /// Start from this finished run's weights (fine-tuning, e.g. on data collected on a
    /// cell) instead of a fresh initialisation: `init = "runs/NAME"`, relative to the working
    /// directory. Its network config and preprocessing must equal this config's.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub init: Option<std::path::PathBuf>,
}

/// The `[data]` table: an existing dataset, or a synthetic one made (and cached) on first use.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct DataConfig {
    /// A dataset folder in the data crate's format (relative to the config file).
    #[serde(default)]
    pub path: Option<PathBuf>,
    /// Or a synthetic dataset.
    #[serde(default)]
    pub synth: Option<SynthSection>,
    /// An optional separate test set (e.g. new backgrounds, Table 6.2): a folder ...
    #[serde(default)]
    pub test_path: Option<PathBuf>,
    /// ... or a synthetic one.
    #[serde(default)]
    pub test_synth: Option<SynthSection>,
    /// The task the dataset must be of (checked against its `dataset.toml`).
    #[serde(default)]
    pub task: Option<Task>,
    /// Loader worker threads.
    #[serde(default = "default_workers")]
    pub workers: usize,
    /// Decoded frames each loader keeps in memory across epochs, in MiB (absent: 2048;
    /// 0 decodes every PNG every epoch). It changes no batch, only the time.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub cache_mb: Option<usize>,
    /// Rehearsal: scenes of another dataset (by default the `init` run's own training data)
    /// mixed into every epoch's training split, so that fine-tuning on a few hundred scenes
    /// of a new cell does not forget the old one. Validation and test stay this data's own.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub rehearse: Option<RehearseSection>,
}

/// The `[data.rehearse]` table: where the rehearsed scenes come from and how many.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct RehearseSection {
    /// A dataset folder (relative to the config file) ...
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub path: Option<PathBuf>,
    /// ... or a synthetic one; neither: the `init` run's `[data.synth]` (synthesised, or
    /// found in the runs folder's cache, exactly as that run trained on it).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub synth: Option<SynthSection>,
    /// How many of its training-split scenes, drawn without replacement by the run's seed;
    /// each is cut into `train.patches_per_scene` patches like the new data's scenes.
    pub scenes: usize,
}

fn default_workers() -> usize {
    2
}

impl DataConfig {
    /// The loaders' frame cache, bytes.
    pub fn cache_bytes(&self) -> usize {
        self.cache_mb
            .map_or(data::DEFAULT_CACHE_BYTES, |mb| mb.saturating_mul(1 << 20))
    }
}

/// A synthetic dataset: the task, camera and background of the synthetic cell, and how many
/// scenes; every other setting of `data::SynthConfig` keeps the task's default unless given.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct SynthSection {
    /// The task.
    pub task: Task,
    /// The simulated camera.
    #[serde(default = "default_camera")]
    pub camera: CameraKind,
    /// The background.
    #[serde(default = "default_background")]
    pub background: Background,
    /// Number of scenes.
    pub n: usize,
    /// Generator seed.
    #[serde(default)]
    pub seed: u64,
    /// Frame width in pixels.
    #[serde(default)]
    pub width: Option<u32>,
    /// Frame height in pixels.
    #[serde(default)]
    pub height: Option<u32>,
    /// Peg diameter, mm (classic_pih sizes 4.5/6, 8/10, 16/20).
    #[serde(default)]
    pub peg_diameter_mm: Option<f32>,
    /// Hole diameter, mm.
    #[serde(default)]
    pub hole_diameter_mm: Option<f32>,
    /// Lower end of the radius labels, mm.
    #[serde(default)]
    pub r_min_mm: Option<f32>,
    /// Upper end of the radius labels, mm.
    #[serde(default)]
    pub r_max_mm: Option<f32>,
    /// In/out threshold, mm.
    #[serde(default)]
    pub in_threshold_mm: Option<f32>,
    // The generator's domain-randomisation and mount settings, each optional (the task's
    // default when absent), as in `data::SynthConfig`.
    /// Camera distance from the peg tip, mm.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub camera_distance_mm: Option<f32>,
    /// Camera tilt from the peg axis, degrees.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub camera_tilt_deg: Option<f32>,
    /// Camera roll about its optical axis, degrees.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub camera_roll_deg: Option<f32>,
    /// Per-scene mount jitter (yaw, tilt, roll), degrees.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub pose_jitter_deg: Option<f32>,
    /// Per-scene aim jitter, mm.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub pose_jitter_mm: Option<f32>,
    /// Hand-eye error, mm.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub hand_eye_error_mm: Option<f32>,
    /// Hand-eye error, degrees.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub hand_eye_error_deg: Option<f32>,
    /// Key light intensity range.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub light_intensity: Option<[f32; 2]>,
    /// Exposure gain range.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub exposure: Option<[f32; 2]>,
    /// Image-noise gain range.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub image_noise: Option<[f32; 2]>,
    /// `task` or `random` part colours.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub colours: Option<data::Colours>,
    /// Largest bend of a flexible peg, degrees.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub max_bend_deg: Option<f32>,
    /// Share of scenes whose depth comes from the other sensor's model.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub other_sensor_fraction: Option<f32>,
    /// The lens's focal length against the camera kind's (a factor on fx, fy).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub focal_scale: Option<f32>,
    /// Share of the scenes drawn by the second renderer (`crates/altcell`) instead of pih's
    /// generator, 0–1 (absent: none). Training on both ways of drawing the cell; a run that
    /// does has no held-out renderer left in `train generalise` (issue #39).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub altcell_fraction: Option<f32>,
}

fn default_camera() -> CameraKind {
    CameraKind::Stereo
}
fn default_background() -> Background {
    Background::Flat
}

impl SynthSection {
    /// The data crate's full generator config.
    pub fn to_synth_config(&self) -> SynthConfig {
        let mut cfg = SynthConfig::for_task(self.task, self.camera);
        cfg.background = self.background;
        cfg.n = self.n;
        cfg.seed = self.seed;
        if let Some(w) = self.width {
            cfg.width = w;
        }
        if let Some(h) = self.height {
            cfg.height = h;
        }
        if let Some(d) = self.peg_diameter_mm {
            cfg.peg_diameter_mm = d;
        }
        if let Some(d) = self.hole_diameter_mm {
            cfg.hole_diameter_mm = d;
        }
        cfg.r_min_mm = self.r_min_mm.or(cfg.r_min_mm);
        cfg.r_max_mm = self.r_max_mm.or(cfg.r_max_mm);
        cfg.in_threshold_mm = self.in_threshold_mm.or(cfg.in_threshold_mm);
        fn set<T: Copy>(dst: &mut T, v: Option<T>) {
            if let Some(v) = v {
                *dst = v;
            }
        }
        set(&mut cfg.camera_distance_mm, self.camera_distance_mm);
        set(&mut cfg.camera_tilt_deg, self.camera_tilt_deg);
        set(&mut cfg.camera_roll_deg, self.camera_roll_deg);
        set(&mut cfg.pose_jitter_deg, self.pose_jitter_deg);
        set(&mut cfg.pose_jitter_mm, self.pose_jitter_mm);
        set(&mut cfg.hand_eye_error_mm, self.hand_eye_error_mm);
        set(&mut cfg.hand_eye_error_deg, self.hand_eye_error_deg);
        set(&mut cfg.light_intensity, self.light_intensity);
        set(&mut cfg.exposure, self.exposure);
        set(&mut cfg.image_noise, self.image_noise);
        set(&mut cfg.colours, self.colours);
        set(&mut cfg.max_bend_deg, self.max_bend_deg);
        set(&mut cfg.other_sensor_fraction, self.other_sensor_fraction);
        set(&mut cfg.focal_scale, self.focal_scale);
        cfg
    }

    /// Who draws the scenes: pih's generator, or with `altcell_fraction` both renderers.
    pub fn renderer(&self) -> crate::datasets::Renderer {
        crate::datasets::Renderer::with_altcell_fraction(self.altcell_fraction.unwrap_or(0.0))
    }
}

/// The `[augment]` table.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct AugmentConfig {
    /// Augment the training split.
    #[serde(default = "yes")]
    pub enabled: bool,
    /// The augmentation ranges (the data crate's `AugmentSpec`).
    #[serde(default)]
    pub spec: AugmentSpec,
}

fn yes() -> bool {
    true
}

impl Default for AugmentConfig {
    fn default() -> Self {
        Self {
            enabled: true,
            spec: AugmentSpec::default(),
        }
    }
}

/// The `[train]` table.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct LoopConfig {
    /// Number of epochs.
    pub epochs: usize,
    /// Batch size.
    pub batch_size: usize,
    /// Initial Adam learning rate (the thesis: 1e-4).
    pub lr: f64,
    /// Adam weight decay (L2), 0 = off.
    #[serde(default)]
    pub weight_decay: f64,
    /// Patches per training scene (the thesis: 3).
    #[serde(default = "default_patches")]
    pub patches_per_scene: usize,
    /// The plateau schedule.
    #[serde(default)]
    pub plateau: PlateauConfig,
    /// `plateau` (default: the rate falls when the validation loss stalls) or `cosine` (the
    /// rate falls from `lr` to 0 along a half cosine over all training steps; `[train.plateau]`
    /// is then unused) — short runs end at a low rate instead of wherever the noise of a
    /// high one left them.
    #[serde(default, skip_serializing_if = "LrSchedule::is_plateau")]
    pub schedule: LrSchedule,
    /// Data-parallel replicas per step (default 1): each batch is cut into this many shards
    /// whose forward and backward passes run on their own threads, on copies of the weights,
    /// and whose gradients are summed (each shard's loss weighted by its share of the batch)
    /// before one optimiser step. On a 2-core CPU, 2 keeps both cores busy through the
    /// serial parts of Burn's backward pass. Batch norm then normalises over each shard
    /// (shards of `batch_size / replicas`, "ghost" batches) and its running statistics follow
    /// the first shard, so a run's figures depend on this value, never on the machine's core
    /// count.
    #[serde(default = "default_replicas", skip_serializing_if = "is_one")]
    pub replicas: usize,
    /// Where the convolutions and batch norms run on the flex backend: `burn` (the default,
    /// Burn flex's own) or `pih` (`model::conv`: forward and both gradients as batch-wide
    /// GEMMs; `model::norm`: the training batch norms fused with the ReLU and residual sum
    /// after them; faster on a 2-core CPU, see `docs/results/training-speed.md`). The two agree
    /// to float rounding, not bit for bit, so a run's figures depend on it. Other backends
    /// ignore it.
    #[serde(default, skip_serializing_if = "ConvEngine::is_burn")]
    pub conv: ConvEngine,
    /// Keep an exponential moving average of the weights with this decay per step (0 = off,
    /// the default; e.g. 0.998: an average over the last ~500 steps, see [`crate::ema`]). The
    /// run's model, its test figures and its checkpoints' `ema.bpk` are the average's; the
    /// schedule still follows the optimiser's own weights, whose validation figures are
    /// logged beside the average's.
    #[serde(default, skip_serializing_if = "is_zero")]
    pub ema_decay: f64,
    /// Parts of the network whose weights stay as `init` left them (fine-tuning only; empty,
    /// the default, trains everything): any of `stem`, `layer1` … `layer4` (that stage of
    /// every backbone) and `heads`. Their batch norms still follow the new data's statistics.
    #[serde(default, skip_serializing_if = "Vec::is_empty")]
    pub freeze: Vec<model::Stage>,
    /// Hard or soft bin labels.
    #[serde(default)]
    pub labels: LabelConfig,
}

/// How the learning rate moves during training.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum LrSchedule {
    /// ReduceLROnPlateau on the validation loss (`[train.plateau]`).
    #[default]
    Plateau,
    /// Half cosine from `lr` to 0 over all steps.
    Cosine,
}

impl LrSchedule {
    fn is_plateau(&self) -> bool {
        *self == LrSchedule::Plateau
    }

    /// The rate at `step` of `total` steps, given the plateau's current rate `plateau_lr` and
    /// the initial rate `lr`.
    pub fn lr_at(self, plateau_lr: f64, lr: f64, step: usize, total: usize) -> f64 {
        match self {
            LrSchedule::Plateau => plateau_lr,
            LrSchedule::Cosine => {
                let t = step as f64 / total.max(1) as f64;
                0.5 * lr * (1.0 + (std::f64::consts::PI * t.min(1.0)).cos())
            }
        }
    }
}

fn default_patches() -> usize {
    3
}

fn default_replicas() -> usize {
    1
}

fn is_one(n: &usize) -> bool {
    *n == 1
}

fn is_zero(x: &f64) -> bool {
    *x == 0.0
}

/// A config as read from disk, with the file it came from.
#[derive(Debug, Clone)]
pub struct LoadedConfig {
    /// The config.
    pub config: TrainConfig,
    /// The file (relative paths inside it are relative to its folder).
    pub path: PathBuf,
}

impl LoadedConfig {
    /// Reads `path`, applies `--set key=value` overrides, and validates.
    pub fn load(path: &Path, overrides: &[String]) -> Result<Self, TrainError> {
        let text = std::fs::read_to_string(path).map_err(|e| TrainError::io(path, e))?;
        // Parse once as-is so schema errors point at lines of the file.
        let mut config: TrainConfig = model::config_file::parse_toml(&text, path)?;
        if !overrides.is_empty() {
            let mut value: toml::Value =
                toml::from_str(&text).map_err(|e| TrainError::InvalidConfig {
                    path: path.to_path_buf(),
                    key: String::new(),
                    reason: e.to_string(),
                })?;
            for item in overrides {
                apply_override(&mut value, item).map_err(|reason| TrainError::InvalidConfig {
                    path: path.to_path_buf(),
                    key: item.split('=').next().unwrap_or_default().to_owned(),
                    reason,
                })?;
            }
            let merged = toml::to_string(&value).map_err(|e| TrainError::InvalidConfig {
                path: path.to_path_buf(),
                key: String::new(),
                reason: e.to_string(),
            })?;
            let shown = PathBuf::from(format!("{} (with --set)", path.display()));
            config = model::config_file::parse_toml(&merged, &shown)?;
        }
        let loaded = Self {
            config,
            path: path.to_path_buf(),
        };
        loaded.validate()?;
        Ok(loaded)
    }

    /// Applies `--set key=value` overrides to the config as it stands now (after edits made
    /// in code, e.g. a table's scale), and validates the result.
    pub fn with_overrides(mut self, overrides: &[String]) -> Result<Self, TrainError> {
        if overrides.is_empty() {
            return Ok(self);
        }
        let shown = PathBuf::from(format!("{} (with --set)", self.path.display()));
        let invalid = |key: &str, reason: String| TrainError::InvalidConfig {
            path: shown.clone(),
            key: key.to_owned(),
            reason,
        };
        let mut value =
            toml::Value::try_from(&self.config).map_err(|e| invalid("", e.to_string()))?;
        for item in overrides {
            apply_override(&mut value, item)
                .map_err(|reason| invalid(item.split('=').next().unwrap_or_default(), reason))?;
        }
        let merged = toml::to_string(&value).map_err(|e| invalid("", e.to_string()))?;
        self.config = model::config_file::parse_toml(&merged, &shown)?;
        self.validate()?;
        Ok(self)
    }

    /// Resolves a path from the config against the config file's folder.
    pub fn resolve(&self, p: &Path) -> PathBuf {
        if p.is_absolute() {
            return p.to_path_buf();
        }
        match self.path.parent() {
            Some(dir) => dir.join(p),
            None => p.to_path_buf(),
        }
    }

    /// Checks every value before any work starts; errors name the file and the key.
    pub fn validate(&self) -> Result<(), TrainError> {
        let c = &self.config;
        let bad = |key: &str, reason: String| TrainError::InvalidConfig {
            path: self.path.clone(),
            key: key.to_owned(),
            reason,
        };
        if c.name.is_empty() || c.name.contains(['/', '\\']) || c.name.starts_with('.') {
            return Err(bad(
                "name",
                format!("must be a plain folder name, got {:?}", c.name),
            ));
        }
        let t = &c.train;
        if t.epochs == 0 {
            return Err(bad("train.epochs", "must be at least 1, got 0".into()));
        }
        if t.batch_size == 0 {
            return Err(bad("train.batch_size", "must be at least 1, got 0".into()));
        }
        if !(t.lr.is_finite() && t.lr > 0.0) {
            return Err(bad("train.lr", format!("must be positive, got {}", t.lr)));
        }
        if !(t.weight_decay.is_finite() && t.weight_decay >= 0.0) {
            return Err(bad(
                "train.weight_decay",
                format!("must be >= 0, got {}", t.weight_decay),
            ));
        }
        if t.patches_per_scene == 0 {
            return Err(bad("train.patches_per_scene", "must be at least 1".into()));
        }
        if t.replicas == 0 || 2 * t.replicas > t.batch_size {
            return Err(bad(
                "train.replicas",
                format!(
                    "must be at least 1 and leave each shard at least 2 samples (batch_size {}), \
                     got {}",
                    t.batch_size, t.replicas
                ),
            ));
        }
        if !(t.ema_decay.is_finite() && (0.0..1.0).contains(&t.ema_decay)) {
            return Err(bad(
                "train.ema_decay",
                format!("must be in [0, 1) (0 = off), got {}", t.ema_decay),
            ));
        }
        if !t.freeze.is_empty() {
            if c.init.is_none() {
                return Err(bad(
                    "train.freeze",
                    "freezes weights that `init` did not set: a fresh network's frozen stages \
                     would stay random; set `init` to a trained run or leave freeze empty"
                        .into(),
                ));
            }
            if model::Stage::ALL.iter().all(|s| t.freeze.contains(s)) {
                return Err(bad(
                    "train.freeze",
                    "freezes every stage: nothing would train".into(),
                ));
            }
        }
        let p = &t.plateau;
        if !(p.factor > 0.0 && p.factor < 1.0) {
            return Err(bad(
                "train.plateau.factor",
                format!("must be in (0, 1), got {}", p.factor),
            ));
        }
        if !(p.min_lr >= 0.0 && p.threshold >= 0.0) {
            return Err(bad(
                "train.plateau",
                "min_lr and threshold must be >= 0".into(),
            ));
        }
        if let Some(k) = t.labels.angle_kappa
            && !(k.is_finite() && k >= 0.0)
        {
            return Err(bad(
                "train.labels.angle_kappa",
                format!("must be >= 0, got {k}"),
            ));
        }
        if let Some(s) = t.labels.radius_sigma_bins
            && !(s.is_finite() && s >= 0.0)
        {
            return Err(bad(
                "train.labels.radius_sigma_bins",
                format!("must be >= 0, got {s}"),
            ));
        }
        c.model.validate().map_err(|e| match e {
            model::ModelError::InvalidConfig { key, reason } => {
                bad(&format!("model.{key}"), reason)
            }
            other => bad("model", other.to_string()),
        })?;
        c.preprocess
            .validate()
            .map_err(|e| bad("preprocess", e.to_string()))?;
        if c.preprocess.input_size as usize != c.model.input_size {
            return Err(bad(
                "model.input_size",
                format!(
                    "is {} but preprocess.input_size is {}: they must be equal",
                    c.model.input_size, c.preprocess.input_size
                ),
            ));
        }
        if c.augment.enabled {
            c.augment
                .spec
                .validate()
                .map_err(|e| bad("augment.spec", e.to_string()))?;
        }
        match (&c.data.path, &c.data.synth) {
            (None, None) => {
                return Err(bad("data", "needs `path` or a `[data.synth]` table".into()));
            }
            (Some(_), Some(_)) => {
                return Err(bad(
                    "data",
                    "has both `path` and `[data.synth]`: pick one".into(),
                ));
            }
            _ => {}
        }
        if c.data.test_path.is_some() && c.data.test_synth.is_some() {
            return Err(bad(
                "data",
                "has both `test_path` and `[data.test_synth]`: pick one".into(),
            ));
        }
        let rehearse_synth = c.data.rehearse.as_ref().and_then(|r| r.synth.as_ref());
        for (key, synth) in [
            ("data.synth", c.data.synth.as_ref()),
            ("data.test_synth", c.data.test_synth.as_ref()),
            ("data.rehearse.synth", rehearse_synth),
        ] {
            if let Some(s) = synth {
                if s.n == 0 {
                    return Err(bad(&format!("{key}.n"), "must be at least 1".into()));
                }
                data::SyntheticCell::new(s.to_synth_config())
                    .map_err(|e| bad(key, e.to_string()))?;
                if let Some(f) = s.altcell_fraction
                    && !(0.0..=1.0).contains(&f)
                {
                    return Err(bad(
                        &format!("{key}.altcell_fraction"),
                        format!("must be in [0, 1], got {f}"),
                    ));
                }
                if let Some(task) = c.data.task
                    && task != s.task
                {
                    return Err(bad(
                        &format!("{key}.task"),
                        format!("is {:?} but data.task is {:?}", s.task, task),
                    ));
                }
            }
        }
        if let Some(r) = &c.data.rehearse {
            if r.scenes == 0 {
                return Err(bad("data.rehearse.scenes", "must be at least 1".into()));
            }
            match (&r.path, &r.synth) {
                (Some(_), Some(_)) => {
                    return Err(bad(
                        "data.rehearse",
                        "has both `path` and `synth`: pick one".into(),
                    ));
                }
                (None, None) if c.init.is_none() => {
                    return Err(bad(
                        "data.rehearse",
                        "names no `path` or `synth`, and there is no `init` run whose \
                         training data it could rehearse"
                            .into(),
                    ));
                }
                _ => {}
            }
        }
        if c.data.workers == 0 {
            return Err(bad("data.workers", "must be at least 1".into()));
        }
        if !(c.eval.threshold >= 0.0 && c.eval.threshold < 1.0) {
            return Err(bad(
                "eval.threshold",
                format!("must be in [0, 1), got {}", c.eval.threshold),
            ));
        }
        if c.eval.gate == 0 {
            return Err(bad("eval.gate", "must be at least 1".into()));
        }
        Ok(())
    }
}

/// Applies one `key.path=value` override to a TOML document. The value is parsed as TOML
/// (`3`, `1e-4`, `true`, `"late"`, `[1, 2]`); anything else is taken as a string.
fn apply_override(doc: &mut toml::Value, item: &str) -> Result<(), String> {
    let (key, raw) = item
        .split_once('=')
        .ok_or_else(|| format!("`--set {item}`: expected key=value"))?;
    let key = key.trim();
    let value = toml::from_str::<toml::Table>(&format!("v = {}", raw.trim()))
        .ok()
        .and_then(|mut t| t.remove("v"))
        .unwrap_or_else(|| toml::Value::String(raw.trim().to_owned()));
    let mut node = doc;
    let parts: Vec<&str> = key.split('.').collect();
    for (i, part) in parts.iter().enumerate() {
        let table = node
            .as_table_mut()
            .ok_or_else(|| format!("`{}` is not a table", parts[..i].join(".")))?;
        if i + 1 == parts.len() {
            table.insert((*part).to_owned(), value);
            return Ok(());
        }
        node = table
            .entry((*part).to_owned())
            .or_insert_with(|| toml::Value::Table(toml::Table::new()));
    }
    Err(format!("`--set {item}`: empty key"))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn cosine_falls_from_lr_to_zero_and_plateau_passes_through() {
        let c = LrSchedule::Cosine;
        assert_eq!(c.lr_at(9.0, 2e-3, 0, 100), 2e-3);
        assert!((c.lr_at(9.0, 2e-3, 50, 100) - 1e-3).abs() < 1e-15);
        assert!(c.lr_at(9.0, 2e-3, 100, 100).abs() < 1e-15);
        assert!(c.lr_at(9.0, 2e-3, 30, 100) > c.lr_at(9.0, 2e-3, 31, 100));
        assert_eq!(LrSchedule::Plateau.lr_at(9.0, 2e-3, 50, 100), 9.0);
        // The default is not written, so configs saved before the option stay equal.
        let text = toml::to_string(&LoopConfig {
            epochs: 1,
            batch_size: 1,
            lr: 1e-3,
            weight_decay: 0.0,
            patches_per_scene: 3,
            plateau: PlateauConfig::default(),
            schedule: LrSchedule::Plateau,
            replicas: 1,
            conv: ConvEngine::Burn,
            ema_decay: 0.0,
            freeze: Vec::new(),
            labels: LabelConfig::default(),
        })
        .unwrap();
        assert!(!text.contains("schedule"), "{text}");
        assert!(!text.contains("replicas"), "{text}");
        assert!(!text.contains("conv"), "{text}");
        assert!(!text.contains("ema"), "{text}");
        assert!(!text.contains("freeze"), "{text}");
    }

    #[test]
    fn overrides_set_nested_keys_with_toml_values() {
        let mut doc: toml::Value = toml::from_str("[train]\nlr = 0.1\n").unwrap();
        apply_override(&mut doc, "train.lr=1e-4").unwrap();
        apply_override(&mut doc, "model.variant=late").unwrap();
        apply_override(&mut doc, "train.plateau.patience=7").unwrap();
        assert_eq!(doc["train"]["lr"].as_float(), Some(1e-4));
        assert_eq!(doc["model"]["variant"].as_str(), Some("late"));
        assert_eq!(doc["train"]["plateau"]["patience"].as_integer(), Some(7));
        assert!(apply_override(&mut doc, "novalue").is_err());
    }
}
