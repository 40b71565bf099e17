//! [`check`]: validate a whole dataset and list every problem in one pass.

use crate::dataset::{META_FILE, load_row_frame, parse_samples};
use crate::error::DataError;
use crate::meta::DatasetMeta;
use rayon::prelude::*;
use std::path::Path;

/// Validates the dataset in `dir` and returns every problem found, in file order: the
/// metadata, each malformed or out-of-range row, and for every readable row its two PNGs
/// (missing, unreadable, truncated, depth not 16-bit, sizes that disagree). An empty list
/// means the dataset is good.
pub fn check(dir: &Path) -> Vec<DataError> {
    let mut found: Vec<(u64, DataError)> = Vec::new();
    let meta = match DatasetMeta::read(&dir.join(META_FILE)) {
        Ok(m) => Some(m),
        Err(e) => {
            found.push((0, e));
            None
        }
    };
    let rows = match parse_samples(dir, meta.as_ref()) {
        Ok(rows) => rows,
        Err(e) => {
            found.push((1, e));
            return found.into_iter().map(|(_, e)| e).collect();
        }
    };
    for e in rows.errors {
        let line = match &e {
            DataError::Row { line, .. } | DataError::Csv { line, .. } => *line,
            _ => 0,
        };
        found.push((line, e));
    }
    if rows.rows.is_empty() {
        found.push((
            1,
            DataError::Csv {
                dataset: dir.to_path_buf(),
                line: 1,
                message: "no valid samples".into(),
            },
        ));
    }
    let size = meta.as_ref().and_then(|m| m.width.zip(m.height));
    let scale = meta.as_ref().map_or(0.001, |m| m.depth_scale_m);
    let file_errors: Vec<(u64, DataError)> = rows
        .rows
        .par_iter()
        .filter_map(|(line, sample)| {
            load_row_frame(dir, sample, size, scale).err().map(|error| {
                (
                    *line,
                    DataError::InRow {
                        dataset: dir.to_path_buf(),
                        line: *line,
                        id: sample.id.clone(),
                        error: Box::new(error),
                    },
                )
            })
        })
        .collect();
    found.extend(file_errors);
    found.sort_by_key(|(line, _)| *line);
    found.into_iter().map(|(_, e)| e).collect()
}
