//! The tables pih's README and results pages quote, generated from the committed JSON records,
//! and the checks that keep the pages true: every generated block equals what its records
//! give, every record comes from a clean tree, and every relative link resolves.
//!
//! A page holds a generated table between two markers:
//!
//! ```text
//! <!-- generated:trials -->
//! ...the table...
//! <!-- /generated -->
//! ```
//!
//! `cargo run -p docgen` rewrites every block from the records ([`records`]); `cargo run -p
//! docgen -- --check` (and the test `tests/docs.rs`) fails when a block, a record or a link is
//! not what it should be. A record is a JSON file written by the command that measured it
//! (`train`, `train generalise`, `trials`, the latency bench): it names the commit, the CPU and
//! the command, and the hashes of the config and the model where there is one.

use std::collections::BTreeMap;
use std::fmt::Write as _;
use std::path::{Component, Path, PathBuf};

use serde_json::Value;

/// The records the tables are made from, relative to the repository root.
pub mod records {
    /// The quick start's test split (`cargo run --release -p train` on a fresh clone): its
    /// `eval.json`, beside the run's `run.json` and `report.md`.
    pub const QUICKSTART: &str = "docs/results/quickstart/eval.json";
    /// `train generalise --run runs/quickstart --validation renderer` of that model.
    pub const GENERALISATION: &str = "docs/results/generalisation/quickstart/generalisation.json";
    /// `scripts/trial-table`: the closed-loop trials on the realistic simulated UR5e cell.
    pub const TRIALS: [(&str, &str); 4] = [
        ("8/10 mm peg", "docs/trials/realistic_8_10.json"),
        ("medical tube", "docs/trials/realistic_medical_tube.json"),
        ("16/20 mm peg", "docs/trials/realistic_16_20.json"),
        ("4.5/6 mm peg", "docs/trials/realistic_4_5_6.json"),
    ];
    /// `train generalise --run runs/wire`: the wire recipe's seed-0 model off its generator.
    pub const GENERALISATION_WIRE: &str = "docs/results/generalisation/wire/generalisation.json";
    /// The wire (#42): runs of `configs/wire.toml` and what was tried on the way, each a
    /// training run's `eval.json` beside its `run.json`, `metrics.jsonl`, `estimates.csv` and
    /// `config.toml`; (what the row is, its frames, the record). The README's headline reads
    /// entries 1 and 2 as the recipe's two seeds.
    pub const WIRE: [(&str, &str, &str); 10] = [
        (
            "tried: the quick start's input",
            "640x480",
            "docs/results/wire/tried-input64/eval.json",
        ),
        (
            "`configs/wire.toml`, seed 0",
            "640x480",
            "docs/results/wire/seed0/eval.json",
        ),
        (
            "`configs/wire.toml`, seed 1",
            "640x480",
            "docs/results/wire/seed1/eval.json",
        ),
        (
            "tried: a 128x128 input, pih's engine",
            "640x480",
            "docs/results/wire/tried-input128-pih/eval.json",
        ),
        (
            "tried: 28 epochs, pih's engine",
            "640x480",
            "docs/results/wire/tried-epochs28-pih/eval.json",
        ),
        (
            "tried: 28 epochs, pih's engine, seed 1",
            "640x480",
            "docs/results/wire/tried-epochs28-pih-seed1/eval.json",
        ),
        (
            "tried: 6,000 scenes, 1 patch each",
            "640x480",
            "docs/results/wire/tried-scenes6k/eval.json",
        ),
        (
            "tried: 6,000 scenes, 1 patch each, seed 1",
            "640x480",
            "docs/results/wire/tried-scenes6k-seed1/eval.json",
        ),
        (
            "tried: early fusion",
            "640x480",
            "docs/results/wire/tried-early/eval.json",
        ),
        (
            "tried: depth only",
            "640x480",
            "docs/results/wire/tried-depth/eval.json",
        ),
    ];
    /// The wire recipe's idea on the quick start's tube (#42): the quick start's record beside
    /// the same config with its frames rendered at 640x480; (what, frames, the record).
    pub const NATIVE_TUBE: [(&str, &str, &str); 2] = [
        (
            "the quick start",
            "320x240",
            "docs/results/quickstart/eval.json",
        ),
        (
            "the quick start at native resolution",
            "640x480",
            "docs/results/wire/tube-native/eval.json",
        ),
    ];
    /// `train generalise` of the quick start's recipe and the mixed one (`altcell_fraction =
    /// 0.2`), two training seeds each, read for the third renderer's rows (issue #39):
    /// (the column, the record). The first is the headline's row.
    pub const THIRD_RENDERER: [(&str, &str); 4] = [
        (
            "today, seed 0",
            "docs/results/generalisation/rastercell/quickstart/generalisation.json",
        ),
        (
            "today, seed 1",
            "docs/results/generalisation/rastercell/quickstart_seed1/generalisation.json",
        ),
        (
            "today + 20 % altcell, seed 0",
            "docs/results/generalisation/rastercell/quickstart_mix20/generalisation.json",
        ),
        (
            "today + 20 % altcell, seed 1",
            "docs/results/generalisation/placement/quickstart_mix20_seed1/generalisation.json",
        ),
    ];
    /// `PIH_BENCH_ORT=1 PIH_BENCH_RECORD=... cargo bench --bench latency`.
    pub const LATENCY: &str = "docs/results/latency/latency.json";
    /// The same bench on a CPU with AVX-512 and no AMX (#38's AVX-512 column), where
    /// `Engine::auto()` picks the AVX-512 f32 kernel.
    pub const LATENCY_AVX512: &str = "docs/results/latency/latency-avx512.json";
    /// `PIH_TRIALS_PREFIX=realistic_ scripts/real-cell-demo`: the collected model, the same
    /// recipe on synthetic scenes, and no vision, in lock-step trials.
    pub const REAL_CELL: [(&str, &str, &str); 5] = [
        (
            "collected on the cell (scene 21)",
            "scene 21, the collection's",
            "docs/trials/realistic_cell_8_10_scene21.json",
        ),
        (
            "collected on the cell (scene 21)",
            "a new scene per trial",
            "docs/trials/realistic_cell_8_10.json",
        ),
        (
            "the same recipe on 300 synthetic scenes",
            "scene 21, the collection's",
            "docs/trials/realistic_synth300_8_10_scene21.json",
        ),
        (
            "the same recipe on 300 synthetic scenes",
            "a new scene per trial",
            "docs/trials/realistic_synth300_8_10.json",
        ),
        (
            "no vision",
            "a new scene per trial",
            "docs/trials/realistic_cell_8_10_no_vision.json",
        ),
    ];
}

const OPEN: &str = "<!-- generated:";
const CLOSE: &str = "<!-- /generated -->";

/// What is wrong with the docs.
#[derive(Debug)]
#[non_exhaustive]
pub enum DocError {
    /// A file could not be read or written.
    Io {
        /// The file.
        path: PathBuf,
        /// The error.
        error: std::io::Error,
    },
    /// A page could not be rewritten (the error names the file).
    Write(data::DataError),
    /// A record is malformed, lacks a field, or comes from a dirty tree.
    Record {
        /// The record.
        path: PathBuf,
        /// What is wrong.
        reason: String,
    },
    /// A page's markers are malformed or name no table.
    Marker {
        /// The page.
        path: PathBuf,
        /// Its line (1-based).
        line: usize,
        /// What is wrong.
        reason: String,
    },
}

impl std::fmt::Display for DocError {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        match self {
            DocError::Io { path, error } => write!(f, "{}: {error}", path.display()),
            DocError::Write(e) => write!(f, "{e}"),
            DocError::Record { path, reason } => write!(f, "record {}: {reason}", path.display()),
            DocError::Marker { path, line, reason } => {
                write!(f, "{}:{line}: {reason}", path.display())
            }
        }
    }
}

impl std::error::Error for DocError {}

fn read(path: &Path) -> Result<String, DocError> {
    std::fs::read_to_string(path).map_err(|error| DocError::Io {
        path: path.to_path_buf(),
        error,
    })
}

/// A record, read and checked: valid JSON whose provenance names a clean commit and a CPU.
struct Record {
    rel: &'static str,
    path: PathBuf,
    json: Value,
}

impl Record {
    fn open(root: &Path, rel: &'static str) -> Result<Record, DocError> {
        let path = root.join(rel);
        let json: Value = serde_json::from_str(&read(&path)?).map_err(|e| DocError::Record {
            path: path.clone(),
            reason: format!("not JSON: {e}"),
        })?;
        let record = Record { rel, path, json };
        let commit = record.provenance("commit")?;
        if commit.ends_with("-dirty") || commit == "unknown" || commit.is_empty() {
            return Err(record.bad(&format!(
                "made at commit `{commit}`: a quoted figure must come from a clean, committed \
                 tree (rerun its command on a clean checkout)"
            )));
        }
        record.provenance("cpu")?;
        record.provenance("command")?;
        Ok(record)
    }

    fn bad(&self, reason: &str) -> DocError {
        DocError::Record {
            path: self.path.clone(),
            reason: reason.to_owned(),
        }
    }

    /// The provenance field `key`: under `record.provenance` (train), `provenance` (bench) or
    /// at the top (trials).
    fn provenance(&self, key: &str) -> Result<&str, DocError> {
        let j = &self.json;
        [
            &j["record"]["provenance"][key],
            &j["provenance"][key],
            &j[key],
        ]
        .into_iter()
        .find_map(Value::as_str)
        .ok_or_else(|| self.bad(&format!("no provenance `{key}`")))
    }

    fn num(&self, v: &Value, what: &str) -> Result<f64, DocError> {
        v.as_f64()
            .ok_or_else(|| self.bad(&format!("`{what}` is not a number")))
    }

    fn str<'a>(&self, v: &'a Value, what: &str) -> Result<&'a str, DocError> {
        v.as_str()
            .ok_or_else(|| self.bad(&format!("`{what}` is not a string")))
    }

    /// `[file](relative link) (commit, CPU)` for a table's source line.
    fn cite(&self, from_dir: &Path) -> Result<String, DocError> {
        let name = Path::new(self.rel)
            .file_name()
            .map_or_else(String::new, |n| n.to_string_lossy().into_owned());
        Ok(format!(
            "[{name}]({}) (commit `{}`, {})",
            relative(from_dir, Path::new(self.rel)),
            self.provenance("commit")?,
            self.provenance("cpu")?
        ))
    }

    /// A short link to the record, for a table cell.
    fn link(&self, from_dir: &Path, text: &str) -> String {
        format!("[{text}]({})", relative(from_dir, Path::new(self.rel)))
    }
}

/// `to` (relative to the root) as seen from the folder `from_dir` (relative to the root).
fn relative(from_dir: &Path, to: &Path) -> String {
    let parts = |p: &Path| -> Vec<String> {
        p.components()
            .filter_map(|c| match c {
                Component::Normal(s) => Some(s.to_string_lossy().into_owned()),
                _ => None,
            })
            .collect()
    };
    let (from, to) = (parts(from_dir), parts(to));
    let common = from.iter().zip(&to).take_while(|(a, b)| a == b).count();
    let mut out: Vec<String> = vec!["..".into(); from.len() - common];
    out.extend(to[common..].iter().cloned());
    out.join("/")
}

fn pct(x: f64) -> String {
    format!("{:.0} %", 100.0 * x)
}

/// In/out accuracy of a `metrics.inout` object.
fn inout_accuracy(r: &Record, m: &Value) -> Result<f64, DocError> {
    let n = |k: &str| r.num(&m["inout"][k], &format!("metrics.inout.{k}"));
    let (ti, to, fi, fo) = (
        n("true_in")?,
        n("true_out")?,
        n("false_in")?,
        n("false_out")?,
    );
    let total = ti + to + fi + fo;
    if total <= 0.0 {
        return Err(r.bad("metrics.inout counts nothing"));
    }
    Ok((ti + to) / total)
}

/// One generalisation row as the table shows it.
struct GenRow<'a> {
    factor: &'a str,
    evaluated: &'a str,
    kind: &'static str,
    angle: f64,
    radius: f64,
    ratio: f64,
    radius_ratio: f64,
}

fn generalisation_rows(r: &Record) -> Result<Vec<GenRow<'_>>, DocError> {
    let rows = r.json["rows"]
        .as_array()
        .filter(|rows| !rows.is_empty())
        .ok_or_else(|| r.bad("no rows"))?;
    let base = r.num(&rows[0]["metrics"]["angle_mae_deg"], "rows[0] angle")?;
    let base_radius = r.num(&rows[0]["metrics"]["radius_mae_mm"], "rows[0] radius")?;
    rows.iter()
        .enumerate()
        .map(|(i, row)| {
            let kind = match (
                i,
                row["label"].as_str(),
                row["held_out"].as_bool(),
                row["emulated"].is_string(),
            ) {
                (0, ..) => "in domain",
                (_, Some("validation"), ..) => "validation",
                (_, Some("fine_tuned"), ..) => "in domain (fine-tuned)",
                (_, _, Some(true), true) => "emulated",
                (_, _, Some(true), false) => "held out",
                _ => "inside the training ranges",
            };
            let angle = r.num(&row["metrics"]["angle_mae_deg"], "angle_mae_deg")?;
            let radius = r.num(&row["metrics"]["radius_mae_mm"], "radius_mae_mm")?;
            Ok(GenRow {
                factor: r.str(&row["factor"], "factor")?,
                evaluated: r.str(&row["evaluated"], "evaluated")?,
                kind,
                angle,
                radius,
                ratio: angle / base.max(1e-9),
                radius_ratio: radius / base_radius.max(1e-9),
            })
        })
        .collect()
}

/// The realistic cell's rows of one trial record: (narrow blind, wide blind, wide vision).
fn trial_summaries(r: &Record) -> Result<Vec<&Value>, DocError> {
    r.json["summaries"]
        .as_array()
        .filter(|s| !s.is_empty())
        .map(|s| s.iter().collect())
        .ok_or_else(|| r.bad("no summaries"))
}

fn success(r: &Record, s: &Value) -> Result<(f64, f64, f64, f64), DocError> {
    let n = r.num(&s["n"], "n")?;
    let k = r.num(&s["successes"], "successes")?;
    let lo = r.num(&s["wilson_95"][0], "wilson_95")?;
    let hi = r.num(&s["wilson_95"][1], "wilson_95")?;
    Ok((k, n, lo, hi))
}

fn range(r: &Record, s: &Value) -> Result<String, DocError> {
    Ok(format!(
        "{}–{} mm",
        r.num(&s["radial_error_mm"][0], "radial_error_mm")?,
        r.num(&s["radial_error_mm"][1], "radial_error_mm")?
    ))
}

/// The names [`table`] renders, as a page's `<!-- generated:NAME -->` marker gives them.
pub const TABLES: [&str; 12] = [
    "headline",
    "quickstart",
    "generalisation",
    "third-renderer",
    "generalisation-wire",
    "wire",
    "wire-by-radius",
    "native-tube",
    "trials",
    "real-cell",
    "latency",
    "latency-avx512",
];

/// Renders the table `name` (one of [`TABLES`]) for a page in the folder `dir` (relative to
/// the root; links are relative to it); `None` for an unknown name.
pub fn table(root: &Path, name: &str, dir: &Path) -> Result<Option<String>, DocError> {
    Ok(Some(match name {
        "headline" => headline(root, dir)?,
        "quickstart" => quickstart(root, dir)?,
        "generalisation" => generalisation(root, records::GENERALISATION, dir)?,
        "third-renderer" => third_renderer(root, dir)?,
        "generalisation-wire" => generalisation(root, records::GENERALISATION_WIRE, dir)?,
        "wire" => wire(root, dir)?,
        "wire-by-radius" => wire_by_radius(root, dir)?,
        "native-tube" => native_tube(root, dir)?,
        "trials" => trials(root, dir)?,
        "real-cell" => real_cell(root, dir)?,
        "latency" => latency(root, records::LATENCY, dir)?,
        "latency-avx512" => latency(root, records::LATENCY_AVX512, dir)?,
        _ => return Ok(None),
    }))
}

fn quickstart(root: &Path, dir: &Path) -> Result<String, DocError> {
    let r = Record::open(root, records::QUICKSTART)?;
    let m = &r.json["metrics"];
    let mut s = String::from("| metric | quick start |\n|---|---|\n");
    let _ = writeln!(s, "| test frames | {} |", r.num(&m["n"], "metrics.n")?);
    let _ = writeln!(
        s,
        "| angle MAE, circular decoder | **{:.2}°** |",
        r.num(&m["angle_mae_deg"], "angle_mae_deg")?
    );
    let _ = writeln!(
        s,
        "| angle MAE, Eq 5.1 | {:.2}° |",
        r.num(&m["angle_mae_eq51_deg"], "angle_mae_eq51_deg")?
    );
    let _ = writeln!(
        s,
        "| radius MAE | **{:.3} mm** |",
        r.num(&m["radius_mae_mm"], "radius_mae_mm")?
    );
    let _ = writeln!(
        s,
        "| in/out accuracy | {:.1} % |",
        100.0 * inout_accuracy(&r, m)?
    );
    let _ = write!(
        s,
        "\nRecord: {}; config sha256 `{}`, model sha256 `{}`; `{}`.\n",
        r.cite(dir)?,
        short(r.str(&r.json["record"]["config_sha256"], "config_sha256")?),
        short(r.str(&r.json["record"]["model_sha256"], "model_sha256")?),
        r.provenance("command")?
    );
    Ok(s)
}

fn short(hash: &str) -> &str {
    hash.get(..12).unwrap_or(hash)
}

fn generalisation(root: &Path, rel: &'static str, dir: &Path) -> Result<String, DocError> {
    let r = Record::open(root, rel)?;
    let rows = generalisation_rows(&r)?;
    let mut s = String::from(
        "| factor | evaluated on | what the row is | angle MAE | x in domain | radius MAE | x in domain |\n\
         |---|---|---|---|---|---|---|\n",
    );
    for g in &rows {
        let _ = writeln!(
            s,
            "| {} | {} | {} | {:.2}° | {:.2} | {:.3} mm | {:.2} |",
            g.factor, g.evaluated, g.kind, g.angle, g.ratio, g.radius, g.radius_ratio
        );
    }
    let count = |kind: &str| rows.iter().filter(|g| g.kind == kind).count();
    let _ = write!(
        s,
        "\n{} held out + {} emulated by the training augmentation + {} validation + {} inside \
         the training ranges. Record: {}; model sha256 `{}`; `{}`.\n",
        count("held out"),
        count("emulated"),
        count("validation"),
        count("inside the training ranges"),
        r.cite(dir)?,
        short(r.str(&r.json["record"]["model_sha256"], "model_sha256")?),
        r.provenance("command")?
    );
    Ok(s)
}

/// A training run's figures beyond its `eval.json`, from the files beside it.
struct RunFiles {
    /// The angle MAE over the test frames whose true radius is at least the in/out threshold
    /// (inside it the peg is over the hole and its direction has no meaning), and how many.
    angle_outside_deg: f64,
    outside: usize,
    /// Seconds of the training epochs (`metrics.jsonl`).
    training_s: f64,
    /// Per band of the true radius ([`RADIUS_BANDS`]): frames, angle MAE, radius MAE.
    bands: Vec<(usize, f64, f64)>,
}

/// The bands of the true radius the wire's errors are shown in, mm (the last one closed).
const RADIUS_BANDS: [f64; 8] = [0.0, 0.3, 0.6, 1.0, 1.5, 2.0, 2.5, 3.0];

fn band_of(r: f64) -> Option<usize> {
    let last = RADIUS_BANDS.len() - 2;
    RADIUS_BANDS
        .windows(2)
        .position(|w| w[0] <= r && r < w[1])
        .or((r == RADIUS_BANDS[last + 1]).then_some(last))
}

/// The `run.json` beside a training run's `eval.json`.
fn run_json(root: &Path, r: &Record) -> Result<Value, DocError> {
    let dir = r.path.parent().unwrap_or(root);
    serde_json::from_str(&read(&dir.join("run.json"))?)
        .map_err(|e| r.bad(&format!("run.json beside it is not JSON: {e}")))
}

/// The height of a `WIDTHxHEIGHT` frame label, pixels (NaN if it is not one).
fn frame_height(frames: &str) -> f64 {
    frames
        .split('x')
        .nth(1)
        .and_then(|h| h.parse().ok())
        .unwrap_or(f64::NAN)
}

/// "`frames`, W px → NxN": the frame label, the window in pixels of its height and the
/// network's input, from the run's `run.json`.
fn window(r: &Record, run: &Value, frames: &str) -> Result<String, DocError> {
    let p = &run["preprocess"];
    let input = r.num(&p["input_size"], "run.json preprocess.input_size")?;
    let size_frac = r.num(&p["roi"]["size_frac"], "run.json preprocess.roi.size_frac")?;
    Ok(format!(
        "{frames}, {:.0} px → {input:.0}x{input:.0}",
        size_frac * frame_height(frames)
    ))
}

/// The figures of a training run's files beside its `eval.json` (`run` is its `run.json`).
fn run_files(root: &Path, r: &Record, run: &Value) -> Result<RunFiles, DocError> {
    let dir = r.path.parent().unwrap_or(root);
    let threshold = r.num(&run["in_threshold_mm"], "run.json in_threshold_mm")?;
    let csv = read(&dir.join("estimates.csv"))?;
    let mut lines = csv.lines();
    let header: Vec<&str> = lines.next().unwrap_or_default().split(',').collect();
    let col = |name: &str| {
        header
            .iter()
            .position(|h| *h == name)
            .ok_or_else(|| r.bad(&format!("estimates.csv has no column `{name}`")))
    };
    let (ta, tr, ea) = (col("alpha_true_deg")?, col("r_true_mm")?, col("alpha_deg")?);
    let er = col("r_mm")?;
    let (mut all, mut n_all, mut outside, mut n_out) = (0.0, 0usize, 0.0, 0usize);
    let mut bands = vec![(0usize, 0.0, 0.0); RADIUS_BANDS.len() - 1];
    for (i, line) in lines.enumerate() {
        let f: Vec<&str> = line.split(',').collect();
        let num = |c: usize| {
            f.get(c).and_then(|v| v.parse::<f64>().ok()).ok_or_else(|| {
                r.bad(&format!(
                    "estimates.csv line {}: no number in column {c}",
                    i + 2
                ))
            })
        };
        let e = f64::from(data::circular_error_deg(num(ea)? as f32, num(ta)? as f32));
        all += e;
        n_all += 1;
        if let Some(b) = band_of(num(tr)?) {
            bands[b].0 += 1;
            bands[b].1 += e;
            bands[b].2 += (num(er)? - num(tr)?).abs();
        }
        if num(tr)? >= threshold {
            outside += e;
            n_out += 1;
        }
    }
    let m = &r.json["metrics"];
    let quoted = r.num(&m["angle_mae_deg"], "angle_mae_deg")?;
    if n_all as f64 != r.num(&m["n"], "metrics.n")?
        || (all / n_all.max(1) as f64 - quoted).abs() > 1e-3
    {
        return Err(r.bad(&format!(
            "estimates.csv beside it ({n_all} frames, angle MAE {:.4}°) is not the run that \
             eval.json reports ({quoted:.4}°)",
            all / n_all.max(1) as f64
        )));
    }
    let mut training_s = 0.0;
    for (i, line) in read(&dir.join("metrics.jsonl"))?.lines().enumerate() {
        let epoch: Value = serde_json::from_str(line)
            .map_err(|e| r.bad(&format!("metrics.jsonl line {}: {e}", i + 1)))?;
        training_s += r.num(&epoch["seconds"], "metrics.jsonl seconds")?;
    }
    Ok(RunFiles {
        angle_outside_deg: outside / n_out.max(1) as f64,
        outside: n_out,
        training_s,
        bands: bands
            .into_iter()
            .map(|(n, a, e)| (n, a / n.max(1) as f64, e / n.max(1) as f64))
            .collect(),
    })
}

/// The quick start's tube at its own frames and at native resolution (same window fraction,
/// input and seeds).
fn native_tube(root: &Path, dir: &Path) -> Result<String, DocError> {
    let mut s = String::from(
        "| run | frames, window → input | test frames | angle MAE | radius MAE | in/out | CPU | record |\n\
         |---|---|---|---|---|---|---|---|\n",
    );
    for (what, frames, rel) in records::NATIVE_TUBE {
        let r = Record::open(root, rel)?;
        let window = window(&r, &run_json(root, &r)?, frames)?;
        let m = &r.json["metrics"];
        let _ = writeln!(
            s,
            "| {what} | {window} | {} | {:.2}° | {:.3} mm | {:.1} % | {} | {} |",
            r.num(&m["n"], "metrics.n")?,
            r.num(&m["angle_mae_deg"], "angle_mae_deg")?,
            r.num(&m["radius_mae_mm"], "radius_mae_mm")?,
            100.0 * inout_accuracy(&r, m)?,
            r.provenance("cpu")?,
            r.link(dir, "eval.json")
        );
    }
    Ok(s)
}

/// The wire's errors by the true radius, one column per run (the tried run and the seeds).
fn wire_by_radius(root: &Path, dir: &Path) -> Result<String, DocError> {
    let runs = records::WIRE
        .iter()
        .map(|(what, _, rel)| {
            let r = Record::open(root, rel)?;
            let f = run_files(root, &r, &run_json(root, &r)?)?;
            Ok((*what, r, f))
        })
        .collect::<Result<Vec<_>, DocError>>()?;
    let heads: Vec<String> = runs
        .iter()
        .map(|(what, ..)| format!("{what}: frames, angle MAE, radius MAE"))
        .collect();
    let mut s = table_head("true radius", &heads);
    for (b, w) in RADIUS_BANDS.windows(2).enumerate() {
        let _ = write!(s, "| {:.1}–{:.1} mm |", w[0], w[1]);
        for (_, _, f) in &runs {
            let (n, a, e) = f.bands[b];
            let _ = write!(s, " {n}, {a:.1}°, {e:.3} mm |");
        }
        s.push('\n');
    }
    let cites = runs
        .iter()
        .map(|(what, r, _)| Ok(format!("{what}: {}", r.cite(dir)?)))
        .collect::<Result<Vec<_>, DocError>>()?;
    s.push_str(&records_line(&cites));
    Ok(s)
}

/// A table's first two lines: `| first | columns… |` and its separator.
fn table_head(first: &str, columns: &[String]) -> String {
    let mut s = format!("| {first} |");
    for column in columns {
        let _ = write!(s, " {column} |");
    }
    s.push_str("\n|---|");
    s.push_str(&"---|".repeat(columns.len()));
    s.push('\n');
    s
}

/// The line under a table naming its records: `Records: a; b.`
fn records_line(cites: &[String]) -> String {
    format!("\nRecords: {}.\n", cites.join("; "))
}

fn wire(root: &Path, dir: &Path) -> Result<String, DocError> {
    let mut s = String::from(
        "| run | frames, window → input | test frames | angle MAE | angle MAE, r ≥ in/out threshold (frames) | radius MAE | in/out | training | CPU | record |\n\
         |---|---|---|---|---|---|---|---|---|---|\n",
    );
    for (what, frames, rel) in records::WIRE {
        let r = Record::open(root, rel)?;
        let run = run_json(root, &r)?;
        let f = run_files(root, &r, &run)?;
        let m = &r.json["metrics"];
        let _ = writeln!(
            s,
            "| {what} | {} | {} | **{:.2}°** | {:.2}° ({}) | **{:.3} mm** | {:.1} % | {:.1} min | {} | {} |",
            window(&r, &run, frames)?,
            r.num(&m["n"], "metrics.n")?,
            r.num(&m["angle_mae_deg"], "angle_mae_deg")?,
            f.angle_outside_deg,
            f.outside,
            r.num(&m["radius_mae_mm"], "radius_mae_mm")?,
            100.0 * inout_accuracy(&r, m)?,
            f.training_s / 60.0,
            r.provenance("cpu")?,
            r.link(dir, "eval.json")
        );
    }
    Ok(s)
}

fn trials(root: &Path, dir: &Path) -> Result<String, DocError> {
    let mut s = String::from(
        "| case | vision | radial error | success [Wilson 95 %] | mean time | estimates against the truth: angle / radius MAE (best constant) | record |\n\
         |---|---|---|---|---|---|---|\n",
    );
    let mut cpus = Vec::new();
    for (case, rel) in records::TRIALS {
        let r = Record::open(root, rel)?;
        cpus.push(r.cite(dir)?);
        for summary in trial_summaries(&r)? {
            let (k, n, lo, hi) = success(&r, summary)?;
            let vision = summary["vision"].as_bool().unwrap_or(false);
            let truth = truth_cell(&r, summary)?;
            let _ = writeln!(
                s,
                "| {case} | {} | {} | {k}/{n} = {} [{}, {}] | {:.2} s | {truth} | {} |",
                if vision { "on" } else { "off" },
                range(&r, summary)?,
                pct(k / n.max(1.0)),
                pct(lo),
                pct(hi),
                r.num(&summary["mean_time_s"], "mean_time_s")?,
                r.link(dir, "json")
            );
        }
    }
    s.push_str(&records_line(&cpus));
    Ok(s)
}

/// The estimates-against-the-truth cell of a trial summary.
fn truth_cell(r: &Record, summary: &Value) -> Result<String, DocError> {
    let errors = &summary["vision_errors"];
    if !errors.is_object() {
        return Ok("—".to_owned());
    }
    Ok(format!(
        "{:.1}° ({:.1}°) / {:.2} mm ({:.2} mm)",
        r.num(&errors["angle_mae_deg"], "angle_mae_deg")?,
        r.num(&errors["constant_angle_mae_deg"], "constant_angle_mae_deg")?,
        r.num(&errors["radius_mae_mm"], "radius_mae_mm")?,
        r.num(&errors["constant_radius_mae_mm"], "constant_radius_mae_mm")?
    ))
}

fn real_cell(root: &Path, dir: &Path) -> Result<String, DocError> {
    let mut s = String::from(
        "| camera model | trials on | success [Wilson 95 %] | estimates against the truth: angle / radius MAE (best constant) | record |\n\
         |---|---|---|---|---|\n",
    );
    let mut cites = Vec::new();
    for (model, scene, rel) in records::REAL_CELL {
        let r = Record::open(root, rel)?;
        cites.push(r.cite(dir)?);
        // A set of several rows (no vision: the narrow and the wide range): the widest, the
        // range the camera models ran on.
        let summaries = trial_summaries(&r)?;
        let widest = |s: &&Value| {
            s["radial_error_mm"][1]
                .as_f64()
                .unwrap_or(f64::NEG_INFINITY)
        };
        let summary = *summaries
            .iter()
            .max_by(|a, b| widest(a).total_cmp(&widest(b)))
            .ok_or_else(|| r.bad("no summaries"))?;
        let (k, n, lo, hi) = success(&r, summary)?;
        let _ = writeln!(
            s,
            "| {model} | {scene} ({}) | {k}/{n} = {} [{}, {}] | {} | {} |",
            range(&r, summary)?,
            pct(k / n.max(1.0)),
            pct(lo),
            pct(hi),
            truth_cell(&r, summary)?,
            r.link(dir, "json")
        );
    }
    s.push_str(&records_line(&cites));
    Ok(s)
}

fn latency_rows(r: &Record) -> Result<&Vec<Value>, DocError> {
    r.json["rows"]
        .as_array()
        .filter(|rows| !rows.is_empty())
        .ok_or_else(|| r.bad("no rows"))
}

/// The latency table of one record of the latency bench.
fn latency(root: &Path, record: &'static str, dir: &Path) -> Result<String, DocError> {
    let r = Record::open(root, record)?;
    let mut s = String::from(
        "| variant | engine | what is timed | frames/s | p50 | p99 |\n|---|---|---|---|---|---|\n",
    );
    for row in latency_rows(&r)? {
        let _ = writeln!(
            s,
            "| {} | {} | {} | {:.1} | {:.1} ms | {:.1} ms |",
            r.str(&row["variant"], "variant")?,
            r.str(&row["engine"], "engine")?,
            r.str(&row["scope"], "scope")?,
            r.num(&row["frames_per_s"], "frames_per_s")?,
            r.num(&row["p50_ms"], "p50_ms")?,
            r.num(&row["p99_ms"], "p99_ms")?
        );
    }
    let _ = write!(
        s,
        "\n{}. Record: {}; `{}`.\n",
        r.str(&r.json["shape"], "shape")?,
        r.cite(dir)?,
        r.provenance("command")?
    );
    Ok(s)
}

/// The lowest p50 of the rows of `variant` whose engine starts with `engine` and ends with
/// `suffix` (the bench runs ONNX Runtime before and after pih's rows: the comparison takes
/// its better run; pih's f32 rows, to compare like with like).
fn latency_of(r: &Record, variant: &str, engine: &str, suffix: &str) -> Result<f64, DocError> {
    latency_rows(r)?
        .iter()
        .filter(|row| {
            row["variant"] == variant
                && row["engine"]
                    .as_str()
                    .is_some_and(|e| e.starts_with(engine) && e.ends_with(suffix))
        })
        .map(|row| r.num(&row["p50_ms"], "p50_ms"))
        .try_fold(None, |best: Option<f64>, p| {
            p.map(|p| Some(best.map_or(p, |b| b.min(p))))
        })?
        .ok_or_else(|| r.bad(&format!("no `{variant}` row of an engine `{engine}…`")))
}

/// The headline's row of a generalisation record's held-out settings: how many, the worst
/// angle (by its ratio to the in-domain set's) and the worst radius.
fn held_out_row(
    s: &mut String,
    g: &Record,
    rows: &[GenRow],
    dir: &Path,
    who: &str,
) -> Result<(), DocError> {
    let held: Vec<&GenRow> = rows.iter().filter(|r| r.kind == "held out").collect();
    let worst = held
        .iter()
        .max_by(|a, b| a.ratio.total_cmp(&b.ratio))
        .ok_or_else(|| g.bad("no held-out row"))?;
    let worst_radius = held
        .iter()
        .map(|r| r.radius)
        .fold(f64::NEG_INFINITY, f64::max);
    let _ = writeln!(
        s,
        "| {who}{} settings held out (not trained on, not emulated, not used to choose): worst angle / worst radius | {:.2}° ({}: {}, {:.2}x) / {:.3} mm | {} | {} |",
        held.len(),
        worst.angle,
        worst.factor,
        worst.evaluated,
        worst.ratio,
        worst_radius,
        g.provenance("cpu")?,
        g.link(dir, "generalisation.json")
    );
    Ok(())
}

/// The in-domain row and the third renderer's rows of a generalisation record (its own row,
/// `third renderer`, and the placement rows drawn by it, `…, rastercell`).
fn third_rows<'a>(r: &'a Record) -> Result<Vec<GenRow<'a>>, DocError> {
    let rows: Vec<GenRow> = generalisation_rows(r)?
        .into_iter()
        .enumerate()
        .filter(|(i, g)| {
            *i == 0 || g.factor == "third renderer" || g.evaluated.ends_with(", rastercell")
        })
        .map(|(_, g)| g)
        .collect();
    if !rows.iter().any(|g| g.factor == "third renderer") {
        return Err(r.bad("no `third renderer` row"));
    }
    Ok(rows)
}

/// `angle / radius (angle ratio / radius ratio to the in-domain set's)`.
fn with_ratios(g: &GenRow) -> String {
    format!(
        "{:.2}° / {:.3} mm ({:.2}x / {:.2}x)",
        g.angle, g.radius, g.ratio, g.radius_ratio
    )
}

/// The third renderer's rows of [`records::THIRD_RENDERER`], one column per record.
fn third_renderer(root: &Path, dir: &Path) -> Result<String, DocError> {
    let recs = records::THIRD_RENDERER
        .iter()
        .map(|(what, rel)| Ok((*what, Record::open(root, rel)?)))
        .collect::<Result<Vec<_>, DocError>>()?;
    let cols = recs
        .iter()
        .map(|(what, r)| Ok((*what, r, third_rows(r)?)))
        .collect::<Result<Vec<_>, DocError>>()?;
    let heads: Vec<String> = cols.iter().map(|(what, ..)| what.to_string()).collect();
    let mut s = table_head("set", &heads);
    let first = &cols[0].2;
    for (k, row) in first.iter().enumerate() {
        let name = match (k, row.factor) {
            (0, _) => "in domain (drawn as the run's training data)".to_owned(),
            (_, "third renderer") => "rastercell, the nominal mount".to_owned(),
            (_, factor) => format!("{factor}: {}", row.evaluated),
        };
        let _ = write!(s, "| {name} |");
        for (_, r, rows) in &cols {
            let g = rows
                .iter()
                .find(|g| g.factor == row.factor && g.evaluated == row.evaluated)
                .ok_or_else(|| r.bad(&format!("no row {} → {}", row.factor, row.evaluated)))?;
            let cell = if k == 0 {
                format!("{:.2}° / {:.3} mm", g.angle, g.radius)
            } else {
                // The renderer is held out for every run; a placement the zoom emulates
                // says so.
                let kind = match g.kind {
                    "emulated" => "renderer held out, placement emulated",
                    kind => kind,
                };
                format!("{} ({kind})", with_ratios(g))
            };
            let _ = write!(s, " {cell} |");
        }
        s.push('\n');
    }
    let cites = recs
        .iter()
        .map(|(what, r)| Ok(format!("{what}: {}", r.cite(dir)?)))
        .collect::<Result<Vec<_>, DocError>>()?;
    s.push_str(&records_line(&cites));
    Ok(s)
}

/// The factors of the camera-placement rows (issue #39: distance, tilt, focal length on both
/// renderers); a record with a `focal length` row has them.
const PLACEMENT: [&str; 3] = ["camera distance", "camera tilt", "focal length"];

/// The headline's row of a generalisation record's camera-placement rows, when it has them:
/// how many of each kind, and the worst angle and radius, each as its ratio to the in-domain
/// set's.
fn placement_row(s: &mut String, g: &Record, rows: &[GenRow], dir: &Path) -> Result<(), DocError> {
    if !rows.iter().any(|r| r.factor == "focal length") {
        return Ok(());
    }
    let placed: Vec<&GenRow> = rows
        .iter()
        .filter(|r| PLACEMENT.contains(&r.factor))
        .collect();
    let mut kinds: Vec<(&str, usize)> = Vec::new();
    for r in &placed {
        match kinds.iter_mut().find(|(k, _)| *k == r.kind) {
            Some((_, n)) => *n += 1,
            None => kinds.push((r.kind, 1)),
        }
    }
    let worst = |key: fn(&GenRow) -> f64| {
        placed
            .iter()
            .copied()
            .max_by(|a, b| key(a).total_cmp(&key(b)))
            .ok_or_else(|| g.bad("no placement row"))
    };
    let (a, r) = (worst(|r| r.ratio)?, worst(|r| r.radius_ratio)?);
    let _ = writeln!(
        s,
        "| camera placement on both renderers: distance 70 / 75 / 100 mm, tilt ±8°, lens ±10 % ({} rows: {}): worst angle / worst radius, x in domain | {:.2}° ({}: {}, {:.2}x) / {:.3} mm ({}: {}, {:.2}x) | {} | {} |",
        placed.len(),
        kinds
            .iter()
            .map(|(k, n)| format!("{n} {k}"))
            .collect::<Vec<_>>()
            .join(", "),
        a.angle,
        a.factor,
        a.evaluated,
        a.ratio,
        r.radius,
        r.factor,
        r.evaluated,
        r.radius_ratio,
        g.provenance("cpu")?,
        g.link(dir, "generalisation.json")
    );
    Ok(())
}

fn headline(root: &Path, dir: &Path) -> Result<String, DocError> {
    let q = Record::open(root, records::QUICKSTART)?;
    let g = Record::open(root, records::GENERALISATION)?;
    let t = Record::open(root, records::TRIALS[0].1)?;
    let l = Record::open(root, records::LATENCY)?;
    let mut s = String::from("| result | figure | CPU | record |\n|---|---|---|---|\n");
    let m = &q.json["metrics"];
    let _ = writeln!(
        s,
        "| quick start, its test split ({} frames): angle MAE / radius MAE / in-out | **{:.2}° / {:.3} mm** / {:.1} % | {} | {} |",
        q.num(&m["n"], "metrics.n")?,
        q.num(&m["angle_mae_deg"], "angle_mae_deg")?,
        q.num(&m["radius_mae_mm"], "radius_mae_mm")?,
        100.0 * inout_accuracy(&q, m)?,
        q.provenance("cpu")?,
        q.link(dir, "eval.json")
    );
    let rows = generalisation_rows(&g)?;
    held_out_row(&mut s, &g, &rows, dir, "")?;
    // The rows that are not placement rows and chose the recipe, one line each (the
    // placement rows have their line below).
    for v in rows
        .iter()
        .filter(|r| r.kind == "validation" && !PLACEMENT.contains(&r.factor))
    {
        let _ = writeln!(
            s,
            "| {} → {} (a validation set: it chose the recipe) | {:.2}° / {:.3} mm ({:.2}x) | {} | {} |",
            v.factor,
            v.evaluated,
            v.angle,
            v.radius,
            v.ratio,
            g.provenance("cpu")?,
            g.link(dir, "generalisation.json")
        );
    }
    placement_row(&mut s, &g, &rows, dir)?;
    let t3 = Record::open(root, records::THIRD_RENDERER[0].1)?;
    let third = third_rows(&t3)?;
    if let Some(nominal) = third.iter().find(|g| g.factor == "third renderer") {
        let _ = writeln!(
            s,
            "| renderer → rastercell, a third written apart (no recipe was chosen on it, no run trains on it: held out); the quick start's recipe trained on this CPU, its in-domain set {:.2}° / {:.3} mm | {} | {} | {} |",
            third[0].angle,
            third[0].radius,
            with_ratios(nominal),
            t3.provenance("cpu")?,
            t3.link(dir, "generalisation.json")
        );
    }
    let seeds = [records::WIRE[1].2, records::WIRE[2].2]
        .into_iter()
        .map(|rel| Record::open(root, rel))
        .collect::<Result<Vec<_>, _>>()?;
    let mut figures = Vec::new();
    for w in &seeds {
        let m = &w.json["metrics"];
        figures.push(format!(
            "{:.2}° / {:.3} mm",
            w.num(&m["angle_mae_deg"], "angle_mae_deg")?,
            w.num(&m["radius_mae_mm"], "radius_mae_mm")?
        ));
    }
    let _ = writeln!(
        s,
        "| the 1 mm wire (`configs/wire.toml`), its test split ({} frames), seeds 0 and 1: angle MAE / radius MAE | **{}** | {} | {}, {} |",
        seeds[0].num(&seeds[0].json["metrics"]["n"], "metrics.n")?,
        figures.join("; "),
        seeds[0].provenance("cpu")?,
        seeds[0].link(dir, "seed 0"),
        seeds[1].link(dir, "seed 1")
    );
    let gw = Record::open(root, records::GENERALISATION_WIRE)?;
    held_out_row(&mut s, &gw, &generalisation_rows(&gw)?, dir, "the wire: ")?;
    let summaries = trial_summaries(&t)?;
    let mut cells = Vec::new();
    for summary in &summaries {
        let (k, n, ..) = success(&t, summary)?;
        let vision = summary["vision"].as_bool().unwrap_or(false);
        cells.push(format!(
            "{} {} {}",
            pct(k / n.max(1.0)),
            if vision { "with the camera" } else { "blind" },
            range(&t, summary)?
        ));
    }
    let _ = writeln!(
        s,
        "| closed-loop trials, 8/10 mm peg, simulated UR5e as UR documents it ({} trials a row; the camera model trained on the generator the simulated camera renders with, so in distribution) | {} | {} | {} |",
        t.num(&summaries[0]["n"], "n")?,
        cells.join(", "),
        t.provenance("cpu")?,
        t.link(dir, "realistic_8_10.json")
    );
    let ours = latency_of(&l, "late", "native/", "-f32")?;
    let ort = latency_of(&l, "late", "onnxruntime", "")?;
    let _ = writeln!(
        s,
        "| latency, late fusion at the paper's shape (240x240, width 1): pih's f32 engine frame to estimate vs ONNX Runtime fp32 network only (its better of two runs), p50 | {ours:.1} ms vs {ort:.1} ms ({:.2}x) | {} | {} |",
        ours / ort,
        l.provenance("cpu")?,
        l.link(dir, "latency.json")
    );
    Ok(s)
}

/// A generated block that differs from what its records give.
#[derive(Debug, Clone, PartialEq, Eq)]
pub struct Stale {
    /// The page (relative to the root).
    pub page: PathBuf,
    /// The table.
    pub name: String,
}

/// The Markdown pages whose blocks and links are checked: the README, ARCHITECTURE.md,
/// everything under `docs/`, and the crates' READMEs (relative to `root`, sorted).
pub fn pages(root: &Path) -> Result<Vec<PathBuf>, DocError> {
    let mut out = Vec::new();
    for top in ["README.md", "ARCHITECTURE.md"] {
        if root.join(top).is_file() {
            out.push(PathBuf::from(top));
        }
    }
    fn walk(root: &Path, rel: &Path, out: &mut Vec<PathBuf>) -> Result<(), DocError> {
        let dir = root.join(rel);
        let entries = std::fs::read_dir(&dir).map_err(|error| DocError::Io {
            path: dir.clone(),
            error,
        })?;
        for entry in entries {
            let entry = entry.map_err(|error| DocError::Io {
                path: dir.clone(),
                error,
            })?;
            let rel = rel.join(entry.file_name());
            let path = root.join(&rel);
            if path.is_dir() {
                walk(root, &rel, out)?;
            } else if rel.extension().is_some_and(|e| e == "md") {
                out.push(rel);
            }
        }
        Ok(())
    }
    if root.join("docs").is_dir() {
        walk(root, Path::new("docs"), &mut out)?;
    }
    if let Ok(crates) = std::fs::read_dir(root.join("crates")) {
        for c in crates.flatten() {
            let readme = Path::new("crates").join(c.file_name()).join("README.md");
            if root.join(&readme).is_file() {
                out.push(readme);
            }
        }
    }
    out.sort();
    Ok(out)
}

/// The page's text with every generated block replaced by what the records give; the names
/// of the blocks that changed.
fn regenerate(root: &Path, page: &Path, text: &str) -> Result<(String, Vec<String>), DocError> {
    let dir = page.parent().unwrap_or(Path::new(""));
    let mut out = String::with_capacity(text.len());
    let mut changed = Vec::new();
    let mut lines = text.split_inclusive('\n').enumerate();
    let marker = |line: usize, reason: String| DocError::Marker {
        path: page.to_path_buf(),
        line,
        reason,
    };
    while let Some((i, line)) = lines.next() {
        out.push_str(line);
        let trimmed = line.trim();
        let Some(name) = trimmed
            .strip_prefix(OPEN)
            .and_then(|rest| rest.strip_suffix("-->"))
            .map(str::trim)
        else {
            if trimmed == CLOSE {
                return Err(marker(
                    i + 1,
                    "a closing marker without an opening one".into(),
                ));
            }
            continue;
        };
        let mut old = String::new();
        let mut closed = false;
        for (_, l) in lines.by_ref() {
            if l.trim() == CLOSE {
                closed = true;
                break;
            }
            old.push_str(l);
        }
        if !closed {
            return Err(marker(
                i + 1,
                format!("`{name}` is never closed by `{CLOSE}`"),
            ));
        }
        let Some(new) = table(root, name, dir)? else {
            return Err(marker(
                i + 1,
                format!("no table `{name}` (the tables: {})", TABLES.join(", ")),
            ));
        };
        if old != new {
            changed.push(name.to_owned());
        }
        out.push_str(&new);
        out.push_str(CLOSE);
        out.push('\n');
    }
    Ok((out, changed))
}

/// Every generated block of every page that differs from its records (nothing is written).
pub fn stale(root: &Path) -> Result<Vec<Stale>, DocError> {
    let mut out = Vec::new();
    for page in pages(root)? {
        let text = read(&root.join(&page))?;
        let (_, changed) = regenerate(root, &page, &text)?;
        out.extend(changed.into_iter().map(|name| Stale {
            page: page.clone(),
            name,
        }));
    }
    Ok(out)
}

/// Rewrites every page whose generated blocks differ from their records (through
/// `data::write_atomic`, as every file pih writes); the blocks rewritten.
pub fn write(root: &Path) -> Result<Vec<Stale>, DocError> {
    let mut out = Vec::new();
    for page in pages(root)? {
        let path = root.join(&page);
        let text = read(&path)?;
        let (new, changed) = regenerate(root, &page, &text)?;
        if changed.is_empty() {
            continue;
        }
        data::write_atomic(&path, new.as_bytes()).map_err(DocError::Write)?;
        out.extend(changed.into_iter().map(|name| Stale {
            page: page.clone(),
            name,
        }));
    }
    Ok(out)
}

/// GitHub's anchor of a heading's text: lower case, inline code and link markup dropped,
/// every character but letters, digits, `-`, `_` and spaces dropped, spaces as `-`.
pub fn slug(heading: &str) -> String {
    let mut text = String::new();
    let mut rest = heading;
    // [text](url) → text
    while let Some(open) = rest.find('[') {
        let Some(mid) = rest[open..].find("](").map(|m| open + m) else {
            break;
        };
        let Some(end) = rest[mid..].find(')').map(|e| mid + e) else {
            break;
        };
        text.push_str(&rest[..open]);
        text.push_str(&rest[open + 1..mid]);
        rest = &rest[end + 1..];
    }
    text.push_str(rest);
    text.to_lowercase()
        .chars()
        .filter_map(|c| match c {
            ' ' => Some('-'),
            c if c.is_alphanumeric() || c == '-' || c == '_' => Some(c),
            _ => None,
        })
        .collect()
}

/// The anchors of a page's headings (outside code fences), numbered as GitHub numbers
/// repeated ones (`x`, `x-1`, ...).
pub fn anchors(text: &str) -> Vec<String> {
    let mut seen: BTreeMap<String, usize> = BTreeMap::new();
    let mut out = Vec::new();
    let mut fence = false;
    for line in text.lines() {
        if line.trim_start().starts_with("```") {
            fence = !fence;
            continue;
        }
        if fence || !line.starts_with('#') {
            continue;
        }
        let heading = line.trim_start_matches('#');
        if !heading.starts_with(' ') {
            continue;
        }
        let base = slug(heading.trim().trim_end_matches('#').trim());
        let n = seen.entry(base.clone()).or_insert(0);
        out.push(if *n == 0 {
            base.clone()
        } else {
            format!("{base}-{n}")
        });
        *n += 1;
    }
    out
}

/// The targets of a page's inline links `[text](target)`, outside code fences and inline
/// code, with their lines (1-based).
pub fn links(text: &str) -> Vec<(usize, String)> {
    let mut out = Vec::new();
    let mut fence = false;
    for (i, line) in text.lines().enumerate() {
        if line.trim_start().starts_with("```") {
            fence = !fence;
            continue;
        }
        if fence {
            continue;
        }
        // Drop inline code spans.
        let mut plain = String::new();
        for (k, part) in line.split('`').enumerate() {
            if k % 2 == 0 {
                plain.push_str(part);
            }
        }
        let mut rest = plain.as_str();
        while let Some(at) = rest.find("](") {
            let after = &rest[at + 2..];
            let Some(end) = after.find(')') else { break };
            let target = after[..end].trim();
            // `[x](<path>)` and `[x](path "title")`.
            let target = target.split_whitespace().next().unwrap_or("");
            let target = target.trim_start_matches('<').trim_end_matches('>');
            out.push((i + 1, target.to_owned()));
            rest = &after[end..];
        }
    }
    out
}

/// Every relative link of every page that does not resolve: `page:line: target (why)`.
pub fn broken_links(root: &Path) -> Result<Vec<String>, DocError> {
    let mut out = Vec::new();
    let mut cache: BTreeMap<PathBuf, Vec<String>> = BTreeMap::new();
    for page in pages(root)? {
        let text = read(&root.join(&page))?;
        let dir = page.parent().unwrap_or(Path::new("")).to_path_buf();
        for (line, target) in links(&text) {
            if target.is_empty()
                || target.contains("://")
                || target.starts_with("mailto:")
                || target.starts_with('/')
            {
                if target.starts_with('/') {
                    out.push(format!(
                        "{}:{line}: {target} (an absolute path: link within the repository)",
                        page.display()
                    ));
                }
                continue;
            }
            let (path, anchor) = match target.split_once('#') {
                Some((p, a)) => (p, Some(a)),
                None => (target.as_str(), None),
            };
            let file = if path.is_empty() {
                page.clone()
            } else {
                normalise(&dir.join(path))
            };
            let full = root.join(&file);
            if !full.exists() {
                out.push(format!(
                    "{}:{line}: {target} (no {})",
                    page.display(),
                    file.display()
                ));
                continue;
            }
            let Some(anchor) = anchor else { continue };
            if file.extension().is_none_or(|e| e != "md") {
                continue;
            }
            let known = match cache.get(&file) {
                Some(a) => a,
                None => {
                    let a = anchors(&read(&full)?);
                    cache.entry(file.clone()).or_insert(a)
                }
            };
            if !known.iter().any(|a| a == anchor) {
                out.push(format!(
                    "{}:{line}: {target} (no heading #{anchor} in {})",
                    page.display(),
                    file.display()
                ));
            }
        }
    }
    Ok(out)
}

/// `a/b/../c` → `a/c` (lexically; the path is relative to the root).
fn normalise(path: &Path) -> PathBuf {
    let mut out: Vec<std::ffi::OsString> = Vec::new();
    for c in path.components() {
        match c {
            Component::ParentDir => {
                if out.pop().is_none() {
                    out.push("..".into());
                }
            }
            Component::CurDir => {}
            c => out.push(c.as_os_str().to_owned()),
        }
    }
    out.iter().collect()
}

/// Everything wrong with the docs, as lines: stale blocks, broken links; and an error for a
/// record that cannot be read or is not from a clean tree.
pub fn check(root: &Path) -> Result<Vec<String>, DocError> {
    let mut problems: Vec<String> = stale(root)?
        .into_iter()
        .map(|s| {
            format!(
                "{}: the table `{}` differs from its records (run `cargo run -p docgen`)",
                s.page.display(),
                s.name
            )
        })
        .collect();
    problems.extend(broken_links(root)?);
    Ok(problems)
}

#[cfg(test)]
mod tests {
    #![allow(clippy::unwrap_used)]
    use super::*;

    #[test]
    fn slugs_follow_github() {
        assert_eq!(slug("Quick start"), "quick-start");
        assert_eq!(
            slug("On the controller as UR documents it, with a UR5e's F/T sensor (issue 36)"),
            "on-the-controller-as-ur-documents-it-with-a-ur5es-ft-sensor-issue-36"
        );
        assert_eq!(slug("`train generalise` rows"), "train-generalise-rows");
        assert_eq!(slug("See [the guide](docs/x.md)"), "see-the-guide");
        let text = "# A\n## B\n```\n# not a heading\n```\n## B\n#nospace\n";
        assert_eq!(anchors(text), ["a", "b", "b-1"]);
    }

    #[test]
    fn links_skip_code_and_read_titles() {
        let text = "see [a](x.md#y) and `[b](nope.md)`\n```\n[c](fence.md)\n```\n[d](<z.md> \"t\")";
        assert_eq!(
            links(text),
            [(1, "x.md#y".to_owned()), (5, "z.md".to_owned())]
        );
    }

    #[test]
    fn relative_paths_between_folders() {
        assert_eq!(
            relative(Path::new(""), Path::new("docs/a.json")),
            "docs/a.json"
        );
        assert_eq!(
            relative(Path::new("docs/results"), Path::new("docs/trials/t.json")),
            "../trials/t.json"
        );
        assert_eq!(
            normalise(Path::new("docs/results/../trials/t.json")),
            PathBuf::from("docs/trials/t.json")
        );
    }

    fn repo() -> tempfile::TempDir {
        let dir = tempfile::tempdir().unwrap();
        let results = dir.path().join("docs/results/quickstart");
        std::fs::create_dir_all(&results).unwrap();
        std::fs::write(
            results.join("eval.json"),
            r#"{"record": {"provenance": {"commit": "abc1234", "cpu": "AMD EPYC, 2 logical CPUs, avx2",
                "command": "train"}, "config_sha256": "00112233445566778899", "model_sha256": "ffeeddccbbaa99887766"},
                "metrics": {"n": 10, "angle_mae_deg": 5.714, "angle_mae_eq51_deg": 11.0, "radius_mae_mm": 0.3091,
                "inout": {"true_in": 2, "true_out": 7, "false_in": 1, "false_out": 0}}}"#,
        )
        .unwrap();
        dir
    }

    /// The third renderer's table: the in-domain row and the rows drawn by rastercell, one
    /// column per record, each with its ratios and kind; a record without the rows is refused.
    #[test]
    fn the_third_renderers_table_reads_its_rows_from_every_record() {
        let dir = tempfile::tempdir().unwrap();
        let write = |rel: &str, scale: f64, third: bool| {
            let row = |factor: &str, evaluated: &str, emulated: bool, a: f64, r: f64| {
                let mut v = serde_json::json!({
                    "factor": factor, "evaluated": evaluated, "held_out": factor != "in domain",
                    "metrics": {"angle_mae_deg": a * scale, "radius_mae_mm": r}
                });
                if emulated {
                    v["emulated"] = "the zoom".into();
                }
                v
            };
            let mut rows = vec![
                row("in domain", "new scenes", false, 5.0, 0.3),
                row("camera tilt", "38°", false, 6.0, 0.4),
            ];
            if third {
                rows.push(row(
                    "third renderer",
                    "rastercell (written apart, chose nothing)",
                    false,
                    15.0,
                    0.6,
                ));
                rows.push(row("camera distance", "70 mm, rastercell", true, 20.0, 0.9));
            }
            let json = serde_json::json!({
                "rows": rows,
                "record": {"provenance": {"commit": "abc1234", "cpu": "AMD EPYC", "command": "train generalise"}}
            });
            let path = dir.path().join(rel);
            std::fs::create_dir_all(path.parent().unwrap()).unwrap();
            std::fs::write(path, json.to_string()).unwrap();
        };
        for (i, (_, rel)) in records::THIRD_RENDERER.iter().enumerate() {
            write(rel, 1.0 + i as f64, true);
        }
        let t = third_renderer(dir.path(), Path::new("docs/results")).unwrap();
        let lines: Vec<&str> = t.lines().collect();
        assert!(lines[0].starts_with("| set | today, seed 0 |"), "{t}");
        assert!(lines[2].starts_with("| in domain"), "{t}");
        assert!(
            lines[2].contains("| 5.00° / 0.300 mm | 10.00° / 0.300 mm |"),
            "{t}"
        );
        assert!(
            lines[3].starts_with(
                "| rastercell, the nominal mount | 15.00° / 0.600 mm (3.00x / 2.00x) (held out) |"
            ),
            "{t}"
        );
        assert!(
            lines[4].starts_with("| camera distance: 70 mm, rastercell | 20.00° / 0.900 mm (4.00x / 3.00x) (renderer held out, placement emulated) |"),
            "{t}"
        );
        assert!(!t.contains("camera tilt"), "not a rastercell row: {t}");
        assert!(t.contains("Records: today, seed 0: [generalisation.json](generalisation/rastercell/quickstart/generalisation.json) (commit `abc1234`, AMD EPYC)"), "{t}");
        // A record without the third renderer's rows is an error that names it.
        write(records::THIRD_RENDERER[1].1, 1.0, false);
        let err = third_renderer(dir.path(), Path::new("docs/results"))
            .unwrap_err()
            .to_string();
        assert!(
            err.contains("quickstart_seed1") && err.contains("third renderer"),
            "{err}"
        );
    }

    /// The headline's placement line: its rows counted by kind, the worst angle and radius
    /// each as a ratio to the in-domain row's, other factors left out; none without the rows.
    #[test]
    fn the_placement_line_counts_its_rows_and_names_the_worst_ratios() {
        let dir = tempfile::tempdir().unwrap();
        let rel = "g/generalisation.json";
        let row = |factor: &str,
                   evaluated: &str,
                   emulated: Option<&str>,
                   label: Option<&str>,
                   a: f64,
                   r: f64| {
            let mut v = serde_json::json!({
                "factor": factor, "evaluated": evaluated, "held_out": true,
                "metrics": {"angle_mae_deg": a, "radius_mae_mm": r}
            });
            if let Some(e) = emulated {
                v["emulated"] = e.into();
            }
            if let Some(l) = label {
                v["label"] = l.into();
            }
            v
        };
        let write = |rows: Vec<Value>| {
            let json = serde_json::json!({
                "rows": rows,
                "record": {"provenance": {"commit": "abc1234", "cpu": "AMD EPYC", "command": "train generalise"}}
            });
            std::fs::create_dir_all(dir.path().join("g")).unwrap();
            std::fs::write(dir.path().join(rel), json.to_string()).unwrap();
            let r = Record::open(dir.path(), rel).unwrap();
            let mut s = String::new();
            placement_row(&mut s, &r, &generalisation_rows(&r).unwrap(), Path::new("")).unwrap();
            s
        };
        let line = write(vec![
            row("in domain", "new scenes", None, None, 5.0, 0.3),
            row("camera distance", "70 mm", None, None, 7.5, 0.45),
            row("camera tilt", "38°", None, None, 6.0, 0.6),
            row("focal length", "+10 %", Some("the zoom"), None, 5.5, 0.31),
            row(
                "focal length",
                "+10 %, altcell",
                None,
                Some("validation"),
                9.0,
                0.5,
            ),
            row("background", "cluttered", None, None, 20.0, 2.0),
        ]);
        assert!(
            line.contains("(4 rows: 2 held out, 1 emulated, 1 validation)"),
            "{line}"
        );
        assert!(
            line.contains("9.00° (focal length: +10 %, altcell, 1.80x)"),
            "{line}"
        );
        assert!(
            line.contains("0.600 mm (camera tilt: 38°, 2.00x)"),
            "{line}"
        );
        let older = write(vec![
            row("in domain", "new scenes", None, None, 5.0, 0.3),
            row("camera distance", "75 mm", None, None, 7.5, 0.45),
        ]);
        assert_eq!(older, "");
    }

    #[test]
    fn every_listed_table_is_rendered_and_no_other() {
        // An empty root: a known table fails on its missing record, an unknown one is `None`.
        let dir = tempfile::tempdir().unwrap();
        for name in TABLES {
            assert!(
                !matches!(table(dir.path(), name, Path::new("docs")), Ok(None)),
                "`{name}` is in TABLES but `table` does not know it"
            );
        }
        assert!(matches!(
            table(dir.path(), "nope", Path::new("docs")),
            Ok(None)
        ));
    }

    #[test]
    fn blocks_are_written_checked_and_refused_from_a_dirty_record() {
        let dir = repo();
        let root = dir.path();
        let page = root.join("docs/results/quickstart.md");
        std::fs::write(
            &page,
            "# Q\n\n<!-- generated:quickstart -->\nold\n<!-- /generated -->\n\n[up](../../README.md)\n",
        )
        .unwrap();
        std::fs::write(
            root.join("README.md"),
            "# R\n[q](docs/results/quickstart.md#q)\n",
        )
        .unwrap();
        // Stale until written; then the block holds the record's figures and checks clean.
        assert_eq!(stale(root).unwrap().len(), 1);
        assert_eq!(write(root).unwrap().len(), 1);
        let text = std::fs::read_to_string(&page).unwrap();
        assert!(
            text.contains("| angle MAE, circular decoder | **5.71°** |"),
            "{text}"
        );
        assert!(text.contains("| in/out accuracy | 90.0 % |"), "{text}");
        assert!(
            text.contains("[eval.json](quickstart/eval.json) (commit `abc1234`"),
            "{text}"
        );
        assert!(check(root).unwrap().is_empty(), "{:?}", check(root));
        // A hand edit of a figure is caught.
        std::fs::write(&page, text.replace("5.71°", "4.71°")).unwrap();
        let problems = check(root).unwrap();
        assert!(
            problems[0].contains("quickstart") && problems[0].contains("differs"),
            "{problems:?}"
        );
        // A record from a dirty tree is refused, naming it.
        let record = root.join("docs/results/quickstart/eval.json");
        let json = std::fs::read_to_string(&record).unwrap();
        std::fs::write(&record, json.replace("abc1234", "abc1234-dirty")).unwrap();
        let err = check(root).unwrap_err().to_string();
        assert!(err.contains("eval.json") && err.contains("dirty"), "{err}");
    }

    #[test]
    fn a_wire_run_is_read_with_its_estimates_and_refused_when_they_disagree() {
        let dir = tempfile::tempdir().unwrap();
        let root = dir.path();
        let run = root.join("docs/results/wire/seed0");
        std::fs::create_dir_all(&run).unwrap();
        // Three frames: 10° off at r 2 mm, 30° off across 0°/360° at r 1 mm, 170° off inside
        // the 0.3 mm threshold. All: 70°; at r >= 0.3 mm: 20° over two.
        let eval = r#"{"record": {"provenance": {"commit": "abc1234", "cpu": "AMD EPYC, 2 logical CPUs, avx2",
            "command": "train"}}, "metrics": {"n": 3, "angle_mae_deg": 70.0, "radius_mae_mm": 0.3,
            "inout": {"true_in": 1, "true_out": 2, "false_in": 0, "false_out": 0}}}"#;
        std::fs::write(run.join("eval.json"), eval).unwrap();
        std::fs::write(
            run.join("run.json"),
            r#"{"in_threshold_mm": 0.3, "preprocess": {"input_size": 96, "roi": {"size_frac": 0.2667}}}"#,
        )
        .unwrap();
        std::fs::write(
            run.join("estimates.csv"),
            "index,alpha_true_deg,r_true_mm,alpha_deg,alpha_eq51_deg,r_mm,confidence\n\
             0,100,2.0,110,110,2.0,0.9\n1,350,1.0,20,20,1.0,0.9\n2,0,0.1,170,170,0.1,0.9\n",
        )
        .unwrap();
        std::fs::write(
            run.join("metrics.jsonl"),
            "{\"epoch\":1,\"seconds\":60.0}\n{\"epoch\":2,\"seconds\":30.0}\n",
        )
        .unwrap();
        let record = Record::open(root, "docs/results/wire/seed0/eval.json").unwrap();
        let meta = run_json(root, &record).unwrap();
        let f = run_files(root, &record, &meta).unwrap();
        assert!(
            (f.angle_outside_deg - 20.0).abs() < 1e-9,
            "{}",
            f.angle_outside_deg
        );
        assert_eq!(f.outside, 2);
        assert!((f.training_s - 90.0).abs() < 1e-9);
        assert_eq!(
            window(&record, &meta, "640x480").unwrap(),
            "640x480, 128 px → 96x96"
        );
        // Bands: 0.1 mm falls in the first (170°), 1.0 in 1.0–1.5 (30°), 2.0 in 2.0–2.5.
        assert_eq!((f.bands[0].0, f.bands[0].1), (1, 170.0));
        assert_eq!((f.bands[3].0, f.bands[3].1), (1, 30.0));
        assert_eq!((f.bands[5].0, f.bands[5].1), (1, 10.0));
        assert_eq!(f.bands.iter().map(|b| b.0).sum::<usize>(), 3);
        assert_eq!(
            (band_of(3.0), band_of(3.01), band_of(-0.1)),
            (Some(6), None, None)
        );
        // Estimates of another run than the one eval.json reports are refused.
        std::fs::write(run.join("eval.json"), eval.replace("70.0", "60.0")).unwrap();
        let record = Record::open(root, "docs/results/wire/seed0/eval.json").unwrap();
        let err = run_files(root, &record, &meta)
            .err()
            .map(|e| e.to_string())
            .unwrap_or_default();
        assert!(
            err.contains("estimates.csv") && err.contains("70.0000"),
            "{err}"
        );
    }

    #[test]
    fn broken_links_and_bad_markers_are_named() {
        let dir = repo();
        let root = dir.path();
        std::fs::write(
            root.join("README.md"),
            "# Top\n[ok](#top) [gone](docs/none.md) [anchor](README.md#nowhere) [web](https://x.y/z)\n",
        )
        .unwrap();
        let broken = broken_links(root).unwrap();
        assert_eq!(broken.len(), 2, "{broken:?}");
        assert!(
            broken[0].starts_with("README.md:2: docs/none.md"),
            "{broken:?}"
        );
        assert!(broken[1].contains("#nowhere"), "{broken:?}");
        std::fs::write(
            root.join("docs/x.md"),
            "<!-- generated:nothing -->\n<!-- /generated -->\n",
        )
        .unwrap();
        let err = check(root).unwrap_err().to_string();
        assert!(
            err.contains("docs/x.md:1") && err.contains("no table `nothing`"),
            "{err}"
        );
        std::fs::write(root.join("docs/x.md"), "<!-- generated:quickstart -->\n").unwrap();
        let err = check(root).unwrap_err().to_string();
        assert!(err.contains("never closed"), "{err}");
    }
}
