//! [`write_synthetic`]: render a whole dataset in parallel and write it atomically
//! ([`write_scenes`] for any [`SceneSource`], e.g. another renderer of the cell).

use super::{Label, SynthConfig, SyntheticCell};
use crate::atomic::{remove_file_if_exists, write_atomic};
use crate::dataset::{Dataset, META_FILE, SAMPLES_FILE, Sample, samples_csv, split_for_id};
use crate::error::DataError;
use crate::format::{encode_depth_png, encode_rgb_png};
use crate::frame::RgbdFrame;
use crate::meta::DatasetMeta;
use rayon::prelude::*;
use std::path::{Path, PathBuf};

/// Scenes rendered between two progress reports.
const CHUNK: usize = 64;

/// A generator of labelled scenes: scene `index` is a pure function of the source and the
/// index, so scenes can be rendered in any order and in parallel.
pub trait SceneSource: Sync {
    /// Scene `index` and its label.
    fn scene(&self, index: u64) -> (RgbdFrame, Label);
    /// The `dataset.toml` of the datasets it writes.
    fn meta(&self) -> DatasetMeta;
}

impl SceneSource for SyntheticCell {
    fn scene(&self, index: u64) -> (RgbdFrame, Label) {
        SyntheticCell::scene(self, index)
    }
    fn meta(&self) -> DatasetMeta {
        SyntheticCell::meta(self)
    }
}

/// Renders `cfg.n` scenes of pih's synthetic cell into `out` ([`write_scenes`]).
pub fn write_synthetic(
    cfg: &SynthConfig,
    out: &Path,
    progress: &dyn Fn(usize, usize),
) -> Result<Dataset, DataError> {
    let cell = SyntheticCell::new(cfg.clone())?;
    write_scenes(&cell, cfg.n, out, progress)
}

/// Renders scenes `0..n` of `source` into `out` (created if needed) in the dataset format:
/// `rgb/`, `depth/`, `samples.csv` (with a split column from [`split_for_id`]) and
/// `dataset.toml`. Scenes render in parallel (rayon); the files are identical whatever the
/// thread count. Every file is written atomically, `samples.csv` last. `progress(done,
/// total)` is called on the calling thread. Existing files of the same names are replaced; if
/// `out` already holds a dataset, its `samples.csv` (the dataset's commit point) is removed
/// before the first scene is written, so an interrupted run leaves a folder [`Dataset::open`]
/// refuses, never the old labels beside new images.
pub fn write_scenes(
    source: &dyn SceneSource,
    n: usize,
    out: &Path,
    progress: &dyn Fn(usize, usize),
) -> Result<Dataset, DataError> {
    let (rgb_dir, depth_dir) = (out.join("rgb"), out.join("depth"));
    for d in [out, rgb_dir.as_path(), depth_dir.as_path()] {
        std::fs::create_dir_all(d).map_err(|e| DataError::io(d, e))?;
    }
    let samples_path = out.join(SAMPLES_FILE);
    remove_file_if_exists(&samples_path)?;
    let digits = n.saturating_sub(1).to_string().len().max(5);
    let mut samples = Vec::with_capacity(n);
    progress(0, n);
    let mut start = 0;
    while start < n {
        let end = (start + CHUNK).min(n);
        let chunk: Vec<Result<Sample, DataError>> = (start..end)
            .into_par_iter()
            .map(|i| {
                let id = format!("s{i:0digits$}");
                let (frame, label) = source.scene(i as u64);
                let rgb_rel = PathBuf::from("rgb").join(format!("{id}.png"));
                let depth_rel = PathBuf::from("depth").join(format!("{id}.png"));
                let rgb_path = out.join(&rgb_rel);
                let depth_path = out.join(&depth_rel);
                let rgb = encode_rgb_png(frame.width, frame.height, &frame.rgb, &rgb_path)?;
                let depth = frame.depth.as_deref().unwrap_or(&[]);
                let depth = encode_depth_png(frame.width, frame.height, depth, &depth_path)?;
                write_atomic(&rgb_path, &rgb)?;
                write_atomic(&depth_path, &depth)?;
                let split = Some(split_for_id(&id));
                Ok(Sample {
                    id,
                    rgb: rgb_rel,
                    depth: depth_rel,
                    alpha_deg: label.alpha_deg,
                    r_mm: label.r_mm,
                    split,
                })
            })
            .collect();
        for s in chunk {
            samples.push(s?);
        }
        progress(end, n);
        start = end;
    }
    write_atomic(&out.join(META_FILE), source.meta().to_toml().as_bytes())?;
    write_atomic(&samples_path, samples_csv(&samples).as_bytes())?;
    Dataset::open(out)
}
