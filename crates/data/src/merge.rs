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
    /// Scenes taken from each source, in the order of the sources.
    pub scenes: Vec<usize>,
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
/// that opens, and a failed one removes the folder if it made it.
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
        if let Some((key, mine, theirs)) = first_difference(first, ds.meta())? {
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
    let created = prepare_out(out)?;
    let written = write_merged(&opened, sources, out);
    if written.is_err() && created {
        // Only a folder this call made goes: an interrupted copy leaves nothing behind.
        let _ = fs::remove_dir_all(out);
    }
    let samples = written?;
    let count = |split: Split| samples.iter().filter(|s| s.split == Some(split)).count();
    Ok(MergeReport {
        scenes: opened.iter().map(Dataset::len).collect(),
        splits: [count(Split::Train), count(Split::Val), count(Split::Test)],
    })
}

/// Copies every source's files under `out/p{k}/` and writes `dataset.toml`, then
/// `samples.csv`; returns the rows written.
fn write_merged(
    opened: &[Dataset],
    sources: &[&Path],
    out: &Path,
) -> Result<Vec<Sample>, DataError> {
    let mut samples = Vec::new();
    let mut listed = Vec::new();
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
        let what = ds.meta().description.as_deref().unwrap_or("no description");
        listed.push(format!(
            "p{k}: {} ({} scenes; {what})",
            dir.display(),
            ds.len()
        ));
    }
    let mut meta = opened[0].meta().clone();
    meta.description = Some(format!("merged from {}", listed.join("; ")));
    write_atomic(&out.join(META_FILE), meta.to_toml().as_bytes())?;
    write_atomic(&out.join(SAMPLES_FILE), samples_csv(&samples).as_bytes())?;
    Ok(samples)
}

/// The first key of `dataset.toml` (but `description`) on which `b` differs from `a`, with
/// both values. Keys come from the serialised metadata, so a key added to [`DatasetMeta`] is
/// compared without this function knowing it.
fn first_difference(
    a: &DatasetMeta,
    b: &DatasetMeta,
) -> Result<Option<(String, String, String)>, DataError> {
    let table = |m: &DatasetMeta| {
        toml::Table::try_from(m)
            .map_err(|e| DataError::invalid("DatasetMeta", "dataset.toml", e.to_string()))
    };
    let (ta, tb) = (table(a)?, table(b)?);
    let mut keys: Vec<&String> = ta.keys().chain(tb.keys()).collect();
    keys.sort();
    keys.dedup();
    let shown = |v: Option<&toml::Value>| v.map_or_else(|| "absent".to_string(), |v| v.to_string());
    Ok(keys
        .into_iter()
        .filter(|k| k.as_str() != "description")
        .find(|k| ta.get(*k) != tb.get(*k))
        .map(|k| (k.clone(), shown(ta.get(k)), shown(tb.get(k)))))
}

/// Creates `out` (true), or accepts it when it is an empty folder (false).
fn prepare_out(out: &Path) -> Result<bool, DataError> {
    match fs::read_dir(out) {
        Ok(mut entries) => {
            if entries.next().is_some() {
                return Err(DataError::invalid(
                    out.display().to_string(),
                    "out",
                    "is a folder that is not empty: merge writes a new dataset",
                ));
            }
            Ok(false)
        }
        Err(e) if e.kind() == std::io::ErrorKind::NotFound => {
            fs::create_dir_all(out).map_err(|e| DataError::io(out, e))?;
            Ok(true)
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
