//! A tiny training config for tests: a few synthetic scenes, 32x32 inputs, 1/8 width.
#![allow(dead_code)]

use std::path::{Path, PathBuf};

pub fn tiny_config(dir: &Path, name: &str, epochs: usize) -> PathBuf {
    let text = format!(
        r#"
name = "{name}"
seed = 3
[data]
task = "classic_pih"
workers = 1
[data.synth]
task = "classic_pih"
n = 60
seed = 1
[preprocess]
input_size = 32
roi = {{ x_frac = 0.5, y_frac = 0.5, size_frac = 0.4 }}
[model]
variant = "early"
width = 0.125
input_size = 32
[train]
epochs = {epochs}
batch_size = 8
lr = 2e-3
patches_per_scene = 2
[train.plateau]
patience = 0
factor = 0.5
"#
    );
    let path = dir.join(format!("{name}.toml"));
    std::fs::write(&path, text).unwrap();
    path
}
