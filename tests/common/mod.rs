//! The end-to-end tests' one fixture: a tiny training config (synthetic scenes, 32x32 inputs,
//! 1/8 width) written to a temp dir and trained on the flex backend.
#![allow(dead_code, clippy::unwrap_used)]

use std::path::Path;

use pih::model::Backend;
use pih::train::config::LoadedConfig;
use pih::train::{RunOptions, RunSummary};

/// What varies between the end-to-end tests; everything else is shared.
#[derive(Debug, Clone)]
pub struct Tiny {
    /// Run name.
    pub name: &'static str,
    /// Training seed.
    pub seed: u64,
    /// The task (data and synthesis).
    pub task: &'static str,
    /// `camera = ...` of the synthetic cell (`None`: its default).
    pub camera: Option<&'static str>,
    /// Synthetic scenes.
    pub scenes: usize,
    /// Seed of the synthetic cell.
    pub synth_seed: u64,
    /// Network variant.
    pub variant: &'static str,
    /// Epochs.
    pub epochs: usize,
    /// Batch size.
    pub batch_size: usize,
    /// Adam's learning rate.
    pub lr: f64,
    /// Patches per scene.
    pub patches: usize,
}

impl Tiny {
    /// The config's TOML text.
    pub fn toml(&self) -> String {
        self.toml_with(None)
    }

    /// The config's TOML text, on the dataset folder `dataset` instead of synthetic scenes
    /// when given (`scenes`, `camera` and `synth_seed` are then unused).
    pub fn toml_with(&self, dataset: Option<&Path>) -> String {
        let camera = self
            .camera
            .map(|c| format!("camera = \"{c}\"\n"))
            .unwrap_or_default();
        let data = match dataset {
            Some(d) => format!("path = {:?}\n", d.display().to_string()),
            None => format!(
                "[data.synth]\ntask = \"{task}\"\n{camera}n = {scenes}\nseed = {synth_seed}\n",
                task = self.task,
                scenes = self.scenes,
                synth_seed = self.synth_seed,
            ),
        };
        format!(
            r#"
name = "{name}"
seed = {seed}
[data]
task = "{task}"
workers = 2
{data}[preprocess]
input_size = 32
roi = {{ x_frac = 0.5, y_frac = 0.5, size_frac = 0.4 }}
[model]
variant = "{variant}"
width = 0.125
input_size = 32
[train]
epochs = {epochs}
batch_size = {batch_size}
lr = {lr}
patches_per_scene = {patches}
"#,
            name = self.name,
            seed = self.seed,
            task = self.task,
            variant = self.variant,
            epochs = self.epochs,
            batch_size = self.batch_size,
            lr = self.lr,
            patches = self.patches,
        )
    }

    /// Writes the config under `dir`, trains it on flex (runs in `dir/runs`) and returns the
    /// summary.
    pub fn train(&self, dir: &Path) -> RunSummary {
        self.train_with(dir, None)
    }

    /// [`Tiny::train`] on the dataset folder `dataset` when given.
    pub fn train_with(&self, dir: &Path, dataset: Option<&Path>) -> RunSummary {
        self.train_text(dir, &self.toml_with(dataset))
    }

    /// [`Tiny::train`] on the config text `text` (this config's, edited).
    pub fn train_text(&self, dir: &Path, text: &str) -> RunSummary {
        let config = dir.join(format!("{}.toml", self.name));
        std::fs::write(&config, text).unwrap();
        let loaded = LoadedConfig::load(&config, &[]).unwrap();
        let options = RunOptions {
            runs_dir: dir.join("runs"),
            backend: Some(Backend::Flex),
            progress: false,
            verbose: false,
            max_train_batches: None,
            force: false,
        };
        pih::train::train(&loaded, &options, false).unwrap()
    }
}
