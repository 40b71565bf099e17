//! [`Dataset`]: a folder with `dataset.toml`, `samples.csv` and the PNGs they name.

use crate::error::DataError;
use crate::format::{read_depth_png, read_rgb_png};
use crate::frame::RgbdFrame;
use crate::kinds::Split;
use crate::meta::DatasetMeta;
use sha2::{Digest, Sha256};
use std::collections::HashMap;
use std::path::{Path, PathBuf};

/// File name of the metadata inside a dataset folder.
pub const META_FILE: &str = "dataset.toml";
/// File name of the sample table inside a dataset folder.
pub const SAMPLES_FILE: &str = "samples.csv";

const REQUIRED_COLUMNS: [&str; 5] = ["id", "rgb", "depth", "alpha_deg", "r_mm"];
const OPTIONAL_COLUMNS: [&str; 1] = ["split"];

/// Labels within this much of a configured bound (mm) are accepted: decimal rounding in CSV.
const R_TOLERANCE_MM: f32 = 1e-3;

/// One row of `samples.csv`.
#[derive(Clone, Debug, PartialEq)]
pub struct Sample {
    /// Unique id of the scene.
    pub id: String,
    /// Colour PNG, relative to the dataset folder.
    pub rgb: PathBuf,
    /// Depth PNG, relative to the dataset folder.
    pub depth: PathBuf,
    /// Angle of the vector hole centre → peg centre in the insertion frame, degrees in [0, 360).
    pub alpha_deg: f32,
    /// Radial distance hole centre → peg centre, millimetres.
    pub r_mm: f32,
    /// The split, when the row names one; otherwise [`split_for_id`] decides.
    pub split: Option<Split>,
}

impl Sample {
    /// The split this sample belongs to: its own, or the deterministic one of its id.
    pub fn effective_split(&self) -> Split {
        self.split.unwrap_or_else(|| split_for_id(&self.id))
    }
}

/// The deterministic 80/10/10 split of a row without a split: the first 8 bytes of the
/// SHA-256 of the id, as a big-endian integer modulo 100: < 80 train, < 90 val, else test.
pub fn split_for_id(id: &str) -> Split {
    let digest = Sha256::digest(id.as_bytes());
    let mut b = [0u8; 8];
    b.copy_from_slice(&digest[..8]);
    match u64::from_be_bytes(b) % 100 {
        0..80 => Split::Train,
        80..90 => Split::Val,
        _ => Split::Test,
    }
}

/// An opened dataset: validated metadata and rows; images are read on demand.
#[derive(Clone, Debug)]
pub struct Dataset {
    root: PathBuf,
    meta: DatasetMeta,
    samples: Vec<Sample>,
    lines: Vec<u64>,
    /// Rows mixed in from other datasets by [`Dataset::with_rehearsal`], in order: each
    /// covers the samples from its `start` to the next part's (or the end).
    parts: Vec<Part>,
}

/// Where a run of mixed-in samples came from: their files lie under `root`, read with that
/// dataset's depth scale and frame size.
#[derive(Clone, Debug)]
struct Part {
    start: usize,
    root: PathBuf,
    depth_scale_m: f32,
    size: Option<(u32, u32)>,
}

impl Dataset {
    /// Opens `dir`: reads and validates `dataset.toml` and every row of `samples.csv`
    /// (fields, label ranges, unique ids). Fails on the first problem; [`crate::check`]
    /// lists them all and also decodes the images.
    pub fn open(dir: &Path) -> Result<Dataset, DataError> {
        let meta = DatasetMeta::read(&dir.join(META_FILE))?;
        let rows = parse_samples(dir, Some(&meta))?;
        if let Some(e) = rows.errors.into_iter().next() {
            return Err(e);
        }
        let (lines, samples) = rows.rows.into_iter().unzip();
        Ok(Dataset {
            root: dir.to_path_buf(),
            meta,
            samples,
            lines,
            parts: Vec::new(),
        })
    }

    /// This dataset with the samples `indices` of `other` appended to its training split
    /// (rehearsal: a fine-tuning run keeps seeing some of the data its source was trained on).
    /// The appended rows keep their labels and files (read from `other`'s folder, with its
    /// depth scale); their ids get the prefix `rehearsal/` and their split is forced to
    /// [`Split::Train`], so the validation and test splits stay this dataset's own. Both
    /// datasets must be of the same task and label domain (radius range and "in" threshold),
    /// since the labels are binned by this dataset's metadata.
    pub fn with_rehearsal(
        mut self,
        other: &Dataset,
        indices: &[usize],
    ) -> Result<Dataset, DataError> {
        let (a, b) = (&self.meta, &other.meta);
        let source_name = other.root.join(META_FILE).display().to_string();
        let differs = |key: &str, mine: String, theirs: String| {
            Err(DataError::invalid(
                source_name.clone(),
                key,
                format!(
                    "is {theirs} but the dataset it is mixed into ({}) has {mine}: rehearsal \
                     needs the same task and label domain",
                    self.root.display()
                ),
            ))
        };
        if a.task != b.task {
            return differs("task", format!("{:?}", a.task), format!("{:?}", b.task));
        }
        for (key, mine, theirs) in [
            ("r_min_mm", a.r_min_mm, b.r_min_mm),
            ("r_max_mm", a.r_max_mm, b.r_max_mm),
            ("in_threshold_mm", a.in_threshold_mm, b.in_threshold_mm),
        ] {
            if (mine - theirs).abs() > R_TOLERANCE_MM {
                return differs(key, mine.to_string(), theirs.to_string());
            }
        }
        if let Some(&index) = indices.iter().find(|&&i| i >= other.len()) {
            return Err(DataError::Index {
                index,
                len: other.len(),
            });
        }
        for &i in indices {
            // A row of `other` keeps the folder it came from (`other` may be mixed itself).
            let (root, depth_scale_m, size) = other.origin_of(i);
            let same = self.parts.last().is_some_and(|p| {
                p.root == root && p.depth_scale_m == depth_scale_m && p.size == size
            });
            if !same {
                self.parts.push(Part {
                    start: self.samples.len(),
                    root: root.to_path_buf(),
                    depth_scale_m,
                    size,
                });
            }
            let mut sample = other.samples[i].clone();
            sample.id = format!("rehearsal/{}", sample.id);
            sample.split = Some(Split::Train);
            self.samples.push(sample);
            self.lines.push(other.lines[i]);
        }
        Ok(self)
    }

    /// How many samples [`Dataset::with_rehearsal`] mixed in (0 for a dataset as opened).
    pub fn rehearsed(&self) -> usize {
        self.parts
            .first()
            .map_or(0, |p| self.samples.len() - p.start)
    }

    /// The folder that sample `index`'s files (and its `samples.csv` line) belong to: this
    /// dataset's, or that of the dataset it was mixed in from.
    pub fn root_of(&self, index: usize) -> &Path {
        self.origin_of(index).0
    }

    /// Sample `index`'s folder, depth scale and fixed frame size.
    fn origin_of(&self, index: usize) -> (&Path, f32, Option<(u32, u32)>) {
        match self.part_of(index) {
            Some(p) => (&p.root, p.depth_scale_m, p.size),
            None => (
                &self.root,
                self.meta.depth_scale_m,
                self.meta.width.zip(self.meta.height),
            ),
        }
    }

    fn part_of(&self, index: usize) -> Option<&Part> {
        let n = self.parts.partition_point(|p| p.start <= index);
        n.checked_sub(1).and_then(|k| self.parts.get(k))
    }

    /// The metadata from `dataset.toml`.
    pub fn meta(&self) -> &DatasetMeta {
        &self.meta
    }

    /// The rows of `samples.csv`, in file order.
    pub fn samples(&self) -> &[Sample] {
        &self.samples
    }

    /// The dataset folder.
    pub fn root(&self) -> &Path {
        &self.root
    }

    /// Number of samples.
    pub fn len(&self) -> usize {
        self.samples.len()
    }

    /// Whether the dataset has no samples.
    pub fn is_empty(&self) -> bool {
        self.samples.is_empty()
    }

    /// The 1-based line of sample `index` in `samples.csv`.
    pub fn line_of(&self, index: usize) -> Option<u64> {
        self.lines.get(index).copied()
    }

    /// Reads and decodes the RGB and depth PNGs of sample `index`. Errors name the dataset,
    /// the line and the file.
    pub fn load_frame(&self, index: usize) -> Result<RgbdFrame, DataError> {
        let sample = self.samples.get(index).ok_or(DataError::Index {
            index,
            len: self.samples.len(),
        })?;
        let line = self.lines.get(index).copied().unwrap_or(0);
        let (root, depth_scale_m, size) = self.origin_of(index);
        load_row_frame(root, sample, size, depth_scale_m).map_err(|error| DataError::InRow {
            dataset: root.to_path_buf(),
            line,
            id: sample.id.clone(),
            error: Box::new(error),
        })
    }

    /// Indices of the samples in `split`, ascending.
    pub fn split_indices(&self, split: Split) -> Vec<usize> {
        self.samples
            .iter()
            .enumerate()
            .filter(|(_, s)| s.effective_split() == split)
            .map(|(i, _)| i)
            .collect()
    }
}

/// Reads one row's frame, checking sizes against each other and against `size` (from
/// dataset.toml, when it fixes one).
pub(crate) fn load_row_frame(
    root: &Path,
    sample: &Sample,
    size: Option<(u32, u32)>,
    depth_scale_m: f32,
) -> Result<RgbdFrame, DataError> {
    let rgb_path = root.join(&sample.rgb);
    let depth_path = root.join(&sample.depth);
    let (w, h, rgb) = read_rgb_png(&rgb_path)?;
    let (dw, dh, depth) = read_depth_png(&depth_path)?;
    if (w, h) != (dw, dh) {
        return Err(DataError::SizeMismatch {
            rgb: rgb_path,
            rgb_width: w,
            rgb_height: h,
            depth: depth_path,
            depth_width: dw,
            depth_height: dh,
        });
    }
    if let Some((mw, mh)) = size
        && (mw, mh) != (w, h)
    {
        return Err(DataError::SizeMismatch {
            rgb: root.join(META_FILE),
            rgb_width: mw,
            rgb_height: mh,
            depth: depth_path,
            depth_width: dw,
            depth_height: dh,
        });
    }
    Ok(RgbdFrame {
        width: w,
        height: h,
        rgb,
        depth: Some(depth),
        depth_scale_m,
    })
}

/// The result of reading `samples.csv`: the good rows with their lines, and one error per bad
/// row (in file order).
pub(crate) struct ParsedRows {
    pub rows: Vec<(u64, Sample)>,
    pub errors: Vec<DataError>,
}

/// Reads `dir/samples.csv`. A header problem fails the whole file; a row problem is recorded
/// and the other rows are still read. With `meta`, `r_mm` is checked against its range.
pub(crate) fn parse_samples(
    dir: &Path,
    meta: Option<&DatasetMeta>,
) -> Result<ParsedRows, DataError> {
    let path = dir.join(SAMPLES_FILE);
    let bytes = std::fs::read(&path).map_err(|e| DataError::io(&path, e))?;
    parse_samples_bytes(dir, &bytes, meta)
}

pub(crate) fn parse_samples_bytes(
    dir: &Path,
    bytes: &[u8],
    meta: Option<&DatasetMeta>,
) -> Result<ParsedRows, DataError> {
    let csv_err = |line: u64, message: String| DataError::Csv {
        dataset: dir.to_path_buf(),
        line,
        message,
    };
    let mut reader = csv::ReaderBuilder::new()
        .has_headers(true)
        .flexible(true)
        .trim(csv::Trim::All)
        .from_reader(bytes);
    let header = reader
        .byte_headers()
        .map_err(|e| csv_err(1, format!("cannot read the header: {e}")))?
        .clone();
    let mut columns: HashMap<String, usize> = HashMap::new();
    for (i, raw) in header.iter().enumerate() {
        let name = std::str::from_utf8(raw)
            .map_err(|_| csv_err(1, format!("header column {} is not UTF-8", i + 1)))?;
        let name = name.trim_start_matches('\u{feff}').to_string();
        if !REQUIRED_COLUMNS.contains(&name.as_str()) && !OPTIONAL_COLUMNS.contains(&name.as_str())
        {
            return Err(csv_err(
                1,
                format!("unknown column `{name}` (columns: id,rgb,depth,alpha_deg,r_mm[,split])"),
            ));
        }
        if columns.insert(name.clone(), i).is_some() {
            return Err(csv_err(1, format!("column `{name}` appears twice")));
        }
    }
    for c in REQUIRED_COLUMNS {
        if !columns.contains_key(c) {
            return Err(csv_err(1, format!("missing column `{c}`")));
        }
    }
    let col = |name: &str| columns.get(name).copied().unwrap_or(usize::MAX);
    let (c_id, c_rgb, c_depth, c_alpha, c_r) = (
        col("id"),
        col("rgb"),
        col("depth"),
        col("alpha_deg"),
        col("r_mm"),
    );
    let c_split = columns.get("split").copied();
    let (r_lo, r_hi) = meta.map_or((0.0, f32::INFINITY), |m| (m.r_min_mm, m.r_max_mm));

    let mut out = ParsedRows {
        rows: Vec::new(),
        errors: Vec::new(),
    };
    let mut seen: HashMap<String, u64> = HashMap::new();
    let mut record = csv::ByteRecord::new();
    let mut last_line = 1u64;
    loop {
        match reader.read_byte_record(&mut record) {
            Ok(false) => break,
            Ok(true) => {}
            Err(e) => {
                let line = e.position().map_or(last_line + 1, |p| p.line());
                out.errors
                    .push(csv_err(line, format!("unreadable row: {e}")));
                // An I/O-level error would repeat forever; a parse error moves on.
                if matches!(e.kind(), csv::ErrorKind::Io(_)) {
                    break;
                }
                last_line = line;
                continue;
            }
        }
        let line = record.position().map_or(last_line + 1, |p| p.line());
        last_line = line;
        let field = |i: usize| record.get(i).map(std::str::from_utf8);
        let id = match field(c_id) {
            Some(Ok(s)) => s.to_string(),
            _ => String::new(),
        };
        let row_err = |column: &str, message: String| DataError::Row {
            dataset: dir.to_path_buf(),
            line,
            id: id.clone(),
            column: column.to_string(),
            message,
        };
        match parse_row(
            &record,
            &header,
            &id,
            RowColumns {
                id: c_id,
                rgb: c_rgb,
                depth: c_depth,
                alpha: c_alpha,
                r: c_r,
                split: c_split,
            },
            (r_lo, r_hi),
        ) {
            Err((column, message)) => out.errors.push(row_err(column, message)),
            Ok(sample) => {
                if let Some(first) = seen.get(&sample.id) {
                    out.errors.push(row_err(
                        "id",
                        format!("duplicate id, first used on line {first}"),
                    ));
                } else {
                    seen.insert(sample.id.clone(), line);
                    out.rows.push((line, sample));
                }
            }
        }
    }
    Ok(out)
}

struct RowColumns {
    id: usize,
    rgb: usize,
    depth: usize,
    alpha: usize,
    r: usize,
    split: Option<usize>,
}

fn parse_row(
    record: &csv::ByteRecord,
    header: &csv::ByteRecord,
    id: &str,
    c: RowColumns,
    (r_lo, r_hi): (f32, f32),
) -> Result<Sample, (&'static str, String)> {
    if record.len() != header.len() {
        return Err((
            "*",
            format!(
                "has {} fields, the header has {}",
                record.len(),
                header.len()
            ),
        ));
    }
    let text = |i: usize, name: &'static str| -> Result<&str, (&'static str, String)> {
        match record.get(i).map(std::str::from_utf8) {
            Some(Ok(s)) => Ok(s),
            Some(Err(_)) => Err((name, "is not valid UTF-8".to_string())),
            None => Err((name, "is missing".to_string())),
        }
    };
    if text(c.id, "id")?.is_empty() {
        return Err(("id", "is empty".into()));
    }
    let path = |i: usize, name: &'static str| -> Result<PathBuf, (&'static str, String)> {
        let s = text(i, name)?;
        if s.is_empty() {
            return Err((name, "is empty".into()));
        }
        let p = PathBuf::from(s);
        if p.is_absolute() {
            return Err((
                name,
                format!("`{s}` is absolute; paths are relative to the dataset folder"),
            ));
        }
        // Only plain names below the dataset folder: no `..`, no Windows prefix, so a row can
        // never point outside it.
        if !p.components().all(|c| {
            matches!(
                c,
                std::path::Component::Normal(_) | std::path::Component::CurDir
            )
        }) {
            return Err((
                name,
                format!("`{s}` leaves the dataset folder; paths must stay inside it (no `..`)"),
            ));
        }
        Ok(p)
    };
    let rgb = path(c.rgb, "rgb")?;
    let depth = path(c.depth, "depth")?;
    let number = |i: usize, name: &'static str| -> Result<f32, (&'static str, String)> {
        let s = text(i, name)?;
        match s.parse::<f32>() {
            Ok(v) if v.is_finite() => Ok(v),
            _ => Err((name, format!("`{s}` is not a finite number"))),
        }
    };
    let alpha_deg = number(c.alpha, "alpha_deg")?;
    if !(0.0..360.0).contains(&alpha_deg) {
        return Err(("alpha_deg", format!("{alpha_deg} is outside [0, 360)")));
    }
    let r_mm = number(c.r, "r_mm")?;
    if r_mm < 0.0 || r_mm < r_lo - R_TOLERANCE_MM || r_mm > r_hi + R_TOLERANCE_MM {
        return Err((
            "r_mm",
            format!("{r_mm} is outside the dataset's range [{r_lo}, {r_hi}]"),
        ));
    }
    let split = match c.split {
        None => None,
        Some(i) => {
            let s = text(i, "split")?;
            if s.is_empty() {
                None
            } else {
                Some(
                    Split::parse(s)
                        .ok_or(("split", format!("`{s}` is not one of train, val, test")))?,
                )
            }
        }
    };
    Ok(Sample {
        id: id.to_string(),
        rgb,
        depth,
        alpha_deg,
        r_mm,
        split,
    })
}

/// The `samples.csv` text for `samples` (with a split column when any sample has a split).
pub fn samples_csv(samples: &[Sample]) -> String {
    let with_split = samples.iter().any(|s| s.split.is_some());
    let mut out = String::from("id,rgb,depth,alpha_deg,r_mm");
    if with_split {
        out.push_str(",split");
    }
    out.push('\n');
    for s in samples {
        let quote = |p: &Path| csv_field(&p.to_string_lossy());
        out.push_str(&format!(
            "{},{},{},{},{}",
            csv_field(&s.id),
            quote(&s.rgb),
            quote(&s.depth),
            s.alpha_deg,
            s.r_mm
        ));
        if with_split {
            out.push(',');
            out.push_str(s.split.map_or("", Split::name));
        }
        out.push('\n');
    }
    out
}

fn csv_field(s: &str) -> String {
    if s.contains([',', '"', '\n', '\r']) || s.trim() != s {
        format!("\"{}\"", s.replace('"', "\"\""))
    } else {
        s.to_string()
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn parse(text: &str) -> Result<ParsedRows, DataError> {
        parse_samples_bytes(Path::new("ds"), text.as_bytes(), None)
    }

    #[test]
    fn split_by_hash_is_roughly_80_10_10() {
        let mut counts = [0usize; 3];
        for i in 0..10_000 {
            match split_for_id(&format!("s{i:05}")) {
                Split::Train => counts[0] += 1,
                Split::Val => counts[1] += 1,
                Split::Test => counts[2] += 1,
            }
        }
        assert!((7700..8300).contains(&counts[0]), "{counts:?}");
        assert!((800..1200).contains(&counts[1]), "{counts:?}");
        assert!((800..1200).contains(&counts[2]), "{counts:?}");
        assert_eq!(split_for_id("abc"), split_for_id("abc"));
    }

    #[test]
    fn bad_rows_do_not_shift_good_ones() -> Result<(), DataError> {
        let text = "id,rgb,depth,alpha_deg,r_mm,split\n\
                    a,rgb/a.png,depth/a.png,10,1,train\n\
                    b,rgb/b.png,depth/b.png,400,1,train\n\
                    c,rgb/c.png,depth/c.png,20\n\
                    d,rgb/d.png,depth/d.png,30,2,\n\
                    a,rgb/e.png,depth/e.png,30,2,val\n\
                    f,rgb/f.png,depth/f.png,x,2,val\n\
                    g,rgb/g.png,depth/g.png,5,2,holdout\n";
        let rows = parse(text)?;
        let ids: Vec<_> = rows.rows.iter().map(|(l, s)| (*l, s.id.as_str())).collect();
        assert_eq!(ids, vec![(2, "a"), (5, "d")]);
        assert_eq!(rows.rows[1].1.split, None);
        let summary: Vec<(u64, String)> = rows
            .errors
            .iter()
            .map(|e| match e {
                DataError::Row { line, column, .. } => (*line, column.clone()),
                other => (0, other.to_string()),
            })
            .collect();
        assert_eq!(
            summary,
            vec![
                (3, "alpha_deg".to_string()),
                (4, "*".to_string()),
                (6, "id".to_string()),
                (7, "alpha_deg".to_string()),
                (8, "split".to_string()),
            ]
        );
        let msg = rows.errors[0].to_string();
        assert!(
            msg.contains("ds") && msg.contains("line 3") && msg.contains("`b`"),
            "{msg}"
        );
        Ok(())
    }

    #[test]
    fn paths_that_leave_the_dataset_folder_are_rejected() -> Result<(), DataError> {
        // Regression: `..` was accepted, so a row could read any file on the machine.
        let text = "id,rgb,depth,alpha_deg,r_mm\n\
                    a,../secret/a.png,depth/a.png,10,1\n\
                    b,rgb/b.png,depth/../../b.png,10,1\n\
                    c,./rgb/c.png,depth/c.png,10,1\n";
        let rows = parse(text)?;
        let ids: Vec<_> = rows.rows.iter().map(|(_, s)| s.id.as_str()).collect();
        assert_eq!(ids, vec!["c"]);
        let columns: Vec<String> = rows
            .errors
            .iter()
            .map(|e| match e {
                DataError::Row { line, column, .. } => format!("{line}:{column}"),
                other => other.to_string(),
            })
            .collect();
        assert_eq!(columns, vec!["2:rgb", "3:depth"]);
        assert!(
            rows.errors[0]
                .to_string()
                .contains("leaves the dataset folder")
        );
        Ok(())
    }

    #[test]
    fn header_problems_fail_the_file() {
        assert!(matches!(
            parse("id,rgb,depth,alpha_deg\n"),
            Err(DataError::Csv { .. })
        ));
        assert!(matches!(
            parse("id,rgb,depth,alpha_deg,r_mm,extra\n"),
            Err(DataError::Csv { .. })
        ));
    }

    #[test]
    fn column_order_bom_quotes_and_crlf_are_accepted() -> Result<(), DataError> {
        let text =
            "\u{feff}r_mm,alpha_deg,depth,rgb,id\r\n1.5,90,\"depth/a b.png\",rgb/a.png, a \r\n";
        let rows = parse(text)?;
        assert!(
            rows.errors.is_empty(),
            "{:?}",
            rows.errors.first().map(|e| e.to_string())
        );
        let s = &rows.rows[0].1;
        assert_eq!(s.id, "a");
        assert_eq!(s.depth, PathBuf::from("depth/a b.png"));
        assert_eq!((s.alpha_deg, s.r_mm), (90.0, 1.5));
        Ok(())
    }

    #[test]
    fn samples_csv_round_trips() -> Result<(), DataError> {
        let samples = vec![
            Sample {
                id: "x,1".into(),
                rgb: "rgb/x.png".into(),
                depth: "depth/x.png".into(),
                alpha_deg: 359.99,
                r_mm: 0.125,
                split: Some(Split::Test),
            },
            Sample {
                id: "y".into(),
                rgb: "rgb/y.png".into(),
                depth: "depth/y.png".into(),
                alpha_deg: 0.0,
                r_mm: 3.0,
                split: None,
            },
        ];
        let rows = parse(&samples_csv(&samples))?;
        let back: Vec<Sample> = rows.rows.into_iter().map(|(_, s)| s).collect();
        assert_eq!(back, samples);
        Ok(())
    }
}
