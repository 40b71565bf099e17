//! Joining datasets: the scenes of several collections (cell sessions, renders of several
//! seeds) in one folder of the same format, each scene keeping its labels and its split.

use crate::atomic::write_atomic;
use crate::dataset::{Dataset, META_FILE, SAMPLES_FILE, Sample, samples_csv};
use crate::error::DataError;
use crate::kinds::Split;
use crate::meta::DatasetMeta;
use std::fs;
use std::path::{Path, PathBuf};

/// What [`merge`] wrote.
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct MergeReport {
    /// Per source, in order: its folder and its number of scenes.
    pub parts: Vec<(PathBuf, usize)>,
    /// Scenes in the training, validation and test splits of the result.
    pub splits: [usize; 3],
}

/// Writes to `out` one dataset holding every scene of `sources`, in order.
///
/// Source `k`'s files are copied under `out/p{k}/` (their paths inside it kept) and its ids
/// become `p{k}/ID`, so ids stay unique; every row names its split, the one it had in its
/// source (its own, or the one its id hashed to), so no scene moves between training and
/// test. The sources must agree on every key of `dataset.toml` but `description` (the same
/// task, camera, depth scale, frame size, part geometry, label domain and intrinsics); the
/// result's description lists them. `out` must not exist or be an empty folder;
/// `samples.csv` is written last and atomically, so an interrupted merge leaves no dataset
/// that opens.
pub fn merge(sources: &[&Path], out: &Path) -> Result<MergeReport, DataError> {
    if sources.len() < 2 {
        return Err(DataError::invalid(
            "data merge",
            "sources",
            format!("needs at least two datasets, got {}", sources.len()),
        ));
    }
    let opened = sources
        .iter()
        .map(|s| Dataset::open(s))
        .collect::<Result<Vec<_>, _>>()?;
    let first = opened[0].meta();
    for (ds, dir) in opened.iter().zip(sources).skip(1) {
        if let Some((key, mine, theirs)) = first_difference(first, ds.meta()) {
            return Err(DataError::invalid(
                dir.join(META_FILE).display().to_string(),
                key,
                format!(
                    "is {theirs} but {} has {mine}: merged datasets must agree on every key \
                     but `description`",
                    sources[0].display()
                ),
            ));
        }
    }
    prepare_out(out)?;
    let mut samples = Vec::new();
    let mut parts = Vec::new();
    for (k, (ds, dir)) in opened.iter().zip(sources).enumerate() {
        let prefix = PathBuf::from(format!("p{k}"));
        for s in ds.samples() {
            let rgb = prefix.join(&s.rgb);
            let depth = prefix.join(&s.depth);
            copy_file(&dir.join(&s.rgb), &out.join(&rgb))?;
            copy_file(&dir.join(&s.depth), &out.join(&depth))?;
            samples.push(Sample {
                id: format!("p{k}/{}", s.id),
                rgb,
                depth,
                alpha_deg: s.alpha_deg,
                r_mm: s.r_mm,
                split: Some(s.effective_split()),
            });
        }
        parts.push((dir.to_path_buf(), ds.len()));
    }
    let mut meta = first.clone();
    let listed: Vec<String> = parts
        .iter()
        .zip(&opened)
        .enumerate()
        .map(|(k, ((dir, n), ds))| {
            let what = ds.meta().description.as_deref().unwrap_or("no description");
            format!("p{k}: {} ({n} scenes; {what})", dir.display())
        })
        .collect();
    meta.description = Some(format!("merged from {}", listed.join("; ")));
    write_atomic(&out.join(META_FILE), meta.to_toml().as_bytes())?;
    write_atomic(&out.join(SAMPLES_FILE), samples_csv(&samples).as_bytes())?;
    let count = |split: Split| samples.iter().filter(|s| s.split == Some(split)).count();
    Ok(MergeReport {
        parts,
        splits: [count(Split::Train), count(Split::Val), count(Split::Test)],
    })
}

/// The first key of `dataset.toml` (but `description`) on which `b` differs from `a`, with
/// both values.
fn first_difference(a: &DatasetMeta, b: &DatasetMeta) -> Option<(&'static str, String, String)> {
    let pairs = [
        ("format", a.format.to_string(), b.format.to_string()),
        ("task", format!("{:?}", a.task), format!("{:?}", b.task)),
        (
            "camera",
            format!("{:?}", a.camera),
            format!("{:?}", b.camera),
        ),
        (
            "background",
            format!("{:?}", a.background),
            format!("{:?}", b.background),
        ),
        ("width", format!("{:?}", a.width), format!("{:?}", b.width)),
        (
            "height",
            format!("{:?}", a.height),
            format!("{:?}", b.height),
        ),
        (
            "depth_scale_m",
            a.depth_scale_m.to_string(),
            b.depth_scale_m.to_string(),
        ),
        (
            "peg_diameter_mm",
            a.peg_diameter_mm.to_string(),
            b.peg_diameter_mm.to_string(),
        ),
        (
            "hole_diameter_mm",
            a.hole_diameter_mm.to_string(),
            b.hole_diameter_mm.to_string(),
        ),
        ("r_min_mm", a.r_min_mm.to_string(), b.r_min_mm.to_string()),
        ("r_max_mm", a.r_max_mm.to_string(), b.r_max_mm.to_string()),
        (
            "in_threshold_mm",
            a.in_threshold_mm.to_string(),
            b.in_threshold_mm.to_string(),
        ),
        (
            "intrinsics",
            format!("{:?}", a.intrinsics),
            format!("{:?}", b.intrinsics),
        ),
    ];
    pairs.into_iter().find(|(_, x, y)| x != y)
}

/// Creates `out`, or accepts it when it is an empty folder.
fn prepare_out(out: &Path) -> Result<(), DataError> {
    match fs::read_dir(out) {
        Ok(mut entries) => {
            if entries.next().is_some() {
                return Err(DataError::invalid(
                    out.display().to_string(),
                    "out",
                    "is a folder that is not empty: merge writes a new dataset",
                ));
            }
            Ok(())
        }
        Err(e) if e.kind() == std::io::ErrorKind::NotFound => {
            fs::create_dir_all(out).map_err(|e| DataError::io(out, e))
        }
        Err(e) => Err(DataError::io(out, e)),
    }
}

fn copy_file(from: &Path, to: &Path) -> Result<(), DataError> {
    if let Some(dir) = to.parent() {
        fs::create_dir_all(dir).map_err(|e| DataError::io(dir, e))?;
    }
    fs::copy(from, to).map_err(|e| DataError::io(from, e))?;
    Ok(())
}
