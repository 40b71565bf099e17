//! `train reproduce TABLE`: the thesis's Tables 6.1–6.5 regenerated on pih's synthetic data.
//!
//! A table is a grid of runs in the thesis's layout (rows × columns). Each cell is a config
//! under `configs/` (the thesis's recipe: 240x240, full width, 2,500 scenes, 25 epochs) with at
//! most its variant changed. [`Scale::Cpu`] shrinks every cell the way the quick start does,
//! so that all five tables train in hours on two CPU cores; [`Scale::Paper`] runs the configs
//! unchanged (for a GPU). Runs go to `<runs_dir>/tables-<scale>/`; cells whose resolved
//! configs are equal share one run (Table 6.4's medical-pipe row is Table 6.1's stereo row).
//! A finished run is skipped and an interrupted one resumed from its last checkpoint, so a
//! set continues where it stopped.
//!
//! Each table is written as Markdown with the thesis's figures beside pih's and which column
//! (row) wins in each; the best medical-pipe model gets the plots of Figs 6.1–6.3 and a
//! confidence-calibration table (does the decoder's confidence, which the controller trusts,
//! predict the error?).

use std::collections::BTreeMap;
use std::fmt::Write as _;
use std::path::{Path, PathBuf};

use data::Task;
use model::{Objective, Variant};

use crate::TrainError;
use crate::config::{LoadedConfig, LrSchedule};
use crate::eval::Record;
use crate::labels::LabelConfig;
use crate::matrix::run_all;
use crate::report::{FinishedRun, read_estimates};
use crate::trainer::RunOptions;

/// One of the thesis's result tables.
#[derive(Debug, Clone, Copy, PartialEq, Eq, PartialOrd, Ord, clap::ValueEnum)]
pub enum Table {
    /// Table 6.1: stereo vs LiDAR camera, medical pipe, five variants.
    #[value(name = "6.1")]
    T61,
    /// Table 6.2: background filter off vs on (LiDAR; trained on flat, tested on cluttered).
    #[value(name = "6.2")]
    T62,
    /// Table 6.3: 4 / 8 / 16 / 32 bins.
    #[value(name = "6.3")]
    T63,
    /// Table 6.4: three tasks × five variants.
    #[value(name = "6.4")]
    T64,
    /// Table 6.5: classification (ours) vs regression, five variants.
    #[value(name = "6.5")]
    T65,
}

impl Table {
    /// All five, in the thesis's order.
    pub const ALL: [Table; 5] = [Table::T61, Table::T62, Table::T63, Table::T64, Table::T65];

    /// "6.1" … "6.5".
    pub fn number(self) -> &'static str {
        match self {
            Table::T61 => "6.1",
            Table::T62 => "6.2",
            Table::T63 => "6.3",
            Table::T64 => "6.4",
            Table::T65 => "6.5",
        }
    }

    /// The Markdown file the table is written to.
    pub fn file_name(self) -> String {
        format!("table_{}.md", self.number().replace('.', "_"))
    }
}

/// How large each run of a table is.
#[derive(Debug, Clone, Copy, PartialEq, Eq, clap::ValueEnum)]
pub enum Scale {
    /// The quick start's recipe with fewer scenes, patches and epochs (1,000 × 2, 5 epochs).
    Cpu,
    /// The configs unchanged: the thesis's recipe, for a GPU.
    Paper,
}

/// Scenes per CPU-scale training set (80/10/10 train/val/test split).
pub const CPU_SCENES: usize = 1000;
/// Scenes of the separate CPU-scale test set.
pub const CPU_TEST_SCENES: usize = 400;
/// Epochs at CPU scale.
pub const CPU_EPOCHS: usize = 5;
/// Patches per training scene at CPU scale (the thesis: 3).
pub const CPU_PATCHES: usize = 2;

/// The frames, window and input of the 1 mm wire's cells at CPU scale: those of the wire recipe
/// (`configs/wire.toml`, checked equal by a test). In the other tasks' 320x240 frames and 0.4
/// window the wire is about 2 px wide in a 64x64 input and every variant reads near chance
/// (57–69°); at the camera's native 640x480 a 128-px window around the unbent tip keeps it
/// about 5 px wide in a 96x96 input (#42).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct NativeWindow {
    /// Frame width, pixels.
    pub width: u32,
    /// Frame height, pixels.
    pub height: u32,
    /// The window's side as a fraction of the frame's height.
    pub size_frac: f32,
    /// The network's input side, pixels.
    pub input_size: u32,
}

/// The wire recipe's [`NativeWindow`].
pub const WIRE_WINDOW: NativeWindow = NativeWindow {
    width: 640,
    height: 480,
    size_frac: 0.2667,
    input_size: 96,
};

impl Scale {
    /// The name used in folders ("cpu", "paper").
    pub fn name(self) -> &'static str {
        match self {
            Scale::Cpu => "cpu",
            Scale::Paper => "paper",
        }
    }

    /// One sentence for the table headers.
    pub fn describe(self) -> String {
        match self {
            Scale::Cpu => format!(
                "CPU scale — the quick start's recipe with fewer scenes and epochs: {CPU_SCENES} \
                 synthetic scenes of 320x240 ({CPU_PATCHES} patches each, 80/10/10 split), 64x64 input from \
                 a window of 0.4 of the frame (the electric wire: the wire recipe's 640x480 \
                 frames, 128-px window and 96x96 input, configs/wire.toml), ResNet-18 at width \
                 0.25, {CPU_EPOCHS} epochs of \
                 Adam from 2e-3 down a cosine to 0, soft bin labels (κ 40, σ 0.75 bin); \
                 tested on {CPU_TEST_SCENES} separate scenes of the test generator (the cell's \
                 test set, or the training generator with seed + 1)"
            ),
            Scale::Paper => "paper scale — the configs under `configs/` unchanged: 2,500 scenes \
                 of 640x480, 240x240 input, full-width ResNet-18, 25 epochs of Adam 1e-4 \
                 (plateau x0.1 after 3), one-hot labels; tested on the 250-scene test split (or \
                 the config's separate test set)"
                .to_owned(),
        }
    }

    /// Shrinks a paper-scale config to this scale.
    fn apply(self, c: &mut crate::TrainConfig) {
        if self == Scale::Paper {
            return;
        }
        let Some(synth) = c.data.synth.as_mut() else {
            return;
        };
        let (width, height, size_frac, input) = if synth.task == Task::ElectricWire {
            let w = WIRE_WINDOW;
            (w.width, w.height, w.size_frac, w.input_size)
        } else {
            (320, 240, 0.4, 64)
        };
        synth.n = CPU_SCENES;
        synth.width = Some(width);
        synth.height = Some(height);
        if c.data.test_path.is_none() {
            let mut test = c.data.test_synth.clone().unwrap_or_else(|| {
                let mut t = synth.clone();
                t.seed = synth.seed + 1;
                t
            });
            test.n = CPU_TEST_SCENES;
            test.width = Some(width);
            test.height = Some(height);
            c.data.test_synth = Some(test);
        }
        c.preprocess.input_size = input;
        c.preprocess.roi.size_frac = size_frac;
        c.model.input_size = input as usize;
        c.model.width = 0.25;
        c.train.epochs = CPU_EPOCHS;
        c.train.batch_size = 32;
        c.train.patches_per_scene = CPU_PATCHES;
        c.train.lr = 2e-3;
        // Five epochs are too few for the plateau schedule to act: the rate would stay high
        // and each run end wherever its noise left it (one cell: 19.0° with the plateau,
        // 12.1° with the cosine, same cost).
        c.train.schedule = LrSchedule::Cosine;
        c.train.labels = LabelConfig {
            angle_kappa: Some(40.0),
            radius_sigma_bins: Some(0.75),
        };
    }
}

/// One cell of a table: a config (relative to the configs folder), optionally with another
/// variant, and the thesis's figures for it.
#[derive(Debug, Clone)]
pub struct Cell {
    /// Row label, as the thesis writes it.
    pub row: &'static str,
    /// Column label.
    pub column: String,
    /// The config, relative to the configs folder.
    pub config: PathBuf,
    /// Variant override (the run is then named `<config name>_<variant>`).
    pub variant: Option<Variant>,
    /// The thesis's angle MAE, degrees.
    pub thesis_angle_deg: f64,
    /// The thesis's radius MAE, mm (Table 6.3 gives none).
    pub thesis_radius_mm: Option<f64>,
}

/// A table: its caption, layout and cells.
#[derive(Debug, Clone)]
pub struct TableSpec {
    /// Which table.
    pub table: Table,
    /// The thesis's caption.
    pub caption: &'static str,
    /// Header of the row-label column.
    pub row_header: &'static str,
    /// The cells (row-major).
    pub cells: Vec<Cell>,
    /// What pih's version of the table keeps or changes against the thesis's.
    pub setup: &'static str,
}

const VARIANT_COLUMNS: [&str; 5] = [
    "RGB",
    "Depth",
    "Early fusion",
    "Late fusion",
    "Parallel fusion",
];

/// Where a row's five variants come from.
enum Source {
    /// One config per variant: `<stem>_<variant>.toml`.
    PerVariant(&'static str),
    /// One config, the variant overridden.
    WithVariant(&'static str),
}

fn variant_row(row: &'static str, source: Source, angle: [f64; 5], radius: [f64; 5]) -> Vec<Cell> {
    Variant::ALL
        .iter()
        .enumerate()
        .map(|(i, &v)| {
            let (config, variant) = match source {
                Source::PerVariant(stem) => (PathBuf::from(format!("{stem}_{v}.toml")), None),
                Source::WithVariant(stem) => (PathBuf::from(format!("{stem}.toml")), Some(v)),
            };
            Cell {
                row,
                column: VARIANT_COLUMNS[i].to_owned(),
                config,
                variant,
                thesis_angle_deg: angle[i],
                thesis_radius_mm: Some(radius[i]),
            }
        })
        .collect()
}

/// The thesis's medical-pipe row of Tables 6.1 (LiDAR), 6.4 and 6.5.
const MEDICAL_ANGLE: [f64; 5] = [5.43, 10.86, 5.37, 4.75, 6.96];
const MEDICAL_RADIUS: [f64; 5] = [0.56, 0.78, 0.45, 0.49, 0.57];

impl TableSpec {
    /// Row labels, in the cells' order.
    pub fn rows(&self) -> Vec<&'static str> {
        let mut rows: Vec<&'static str> = Vec::new();
        for c in &self.cells {
            if !rows.contains(&c.row) {
                rows.push(c.row);
            }
        }
        rows
    }

    /// Column labels, in the cells' order.
    pub fn columns(&self) -> Vec<&str> {
        let mut columns: Vec<&str> = Vec::new();
        for c in &self.cells {
            if !columns.contains(&c.column.as_str()) {
                columns.push(&c.column);
            }
        }
        columns
    }

    /// The spec of `table`, with the thesis's figures (Chapter 6).
    pub fn of(table: Table) -> TableSpec {
        match table {
            Table::T61 => TableSpec {
                table,
                caption: "Performance of the models trained on datasets captured by both \
                          cameras for the Medical Pipe Task.",
                row_header: "Camera",
                cells: [
                    variant_row(
                        "LiDAR camera",
                        Source::WithVariant("experiments/camera_lidar"),
                        MEDICAL_ANGLE,
                        MEDICAL_RADIUS,
                    ),
                    variant_row(
                        "Stereo camera",
                        Source::PerVariant("paper/medical_pipe"),
                        [5.18, 12.37, 5.62, 4.73, 6.98],
                        [0.47, 0.77, 0.46, 0.49, 0.50],
                    ),
                ]
                .concat(),
                setup: "Medical pipe; pih's synthetic L515-like LiDAR and D405-like stereo \
                        depth models (SPEC §3). The thesis's LiDAR row equals its Table 6.4 \
                        medical-pipe row; pih's Table 6.4 uses the stereo camera.",
            },
            Table::T62 => TableSpec {
                table,
                caption: "Performance of the models trained on datasets of the Medical Pipe \
                          task with and without background.",
                row_header: "Background",
                cells: [
                    variant_row(
                        "Noise",
                        Source::WithVariant("experiments/background_filter_off"),
                        [32.26, 14.30, 12.84, 24.01, 16.63],
                        [1.20, 1.19, 1.23, 0.74, 0.65],
                    ),
                    variant_row(
                        "Filtered",
                        Source::WithVariant("experiments/background_filter_on"),
                        [10.02, 16.12, 5.87, 5.95, 10.44],
                        [0.50, 0.95, 0.76, 0.45, 0.60],
                    ),
                ]
                .concat(),
                setup: "LiDAR camera; trained on flat backgrounds, tested on cluttered ones \
                        (objects, textures and colours the training set never shows). \
                        'Filtered' blacks out RGB outside the 0.04–0.12 m depth band \
                        (Appendix B) in training and test alike.",
            },
            Table::T63 => TableSpec {
                table,
                caption: "Performance of model trained with different scene division \
                          parameters.",
                row_header: "No' of sub areas",
                cells: [(4, 20.46), (8, 10.19), (16, 5.43), (32, 6.01)]
                    .into_iter()
                    .map(|(bins, angle)| Cell {
                        row: "MAE [deg]",
                        column: bins.to_string(),
                        config: PathBuf::from(format!("experiments/bins_{bins}.toml")),
                        variant: None,
                        thesis_angle_deg: angle,
                        thesis_radius_mm: None,
                    })
                    .collect(),
                setup: "Medical pipe, stereo camera, the RGB network (the thesis does not \
                        name it; its 16-bin figure, 5.43°, is its RGB model's in Tables 6.1 \
                        and 6.4), the same number of angle and radius bins.",
            },
            Table::T64 => TableSpec {
                table,
                caption: "Relative position estimation with different architectures for the \
                          various tasks.",
                row_header: "Task",
                cells: [
                    variant_row(
                        "Classical PIH",
                        Source::PerVariant("paper/classic_pih"),
                        [6.65, 25.38, 8.43, 5.30, 11.78],
                        [0.59, 1.03, 0.64, 0.61, 0.63],
                    ),
                    variant_row(
                        "Electric wire",
                        Source::PerVariant("paper/electric_wire"),
                        [25.13, 22.72, 11.04, 6.88, 12.09],
                        [0.36, 0.39, 0.31, 0.32, 0.35],
                    ),
                    variant_row(
                        "Medical pipe",
                        Source::PerVariant("paper/medical_pipe"),
                        MEDICAL_ANGLE,
                        MEDICAL_RADIUS,
                    ),
                ]
                .concat(),
                setup: "Stereo camera, flat background; each task's label ranges of SPEC §2.",
            },
            Table::T65 => TableSpec {
                table,
                caption: "Performance of Regression models vs. our approach.",
                row_header: "method",
                cells: [
                    variant_row(
                        "Our approach",
                        Source::PerVariant("paper/medical_pipe"),
                        MEDICAL_ANGLE,
                        MEDICAL_RADIUS,
                    ),
                    variant_row(
                        "Regression",
                        Source::PerVariant("experiments/regression"),
                        [17.16, 27.38, 28.93, 17.59, 16.80],
                        [0.31, 1.01, 0.39, 0.29, 0.53],
                    ),
                ]
                .concat(),
                setup: "Medical pipe, stereo camera; regression heads predict (cos α, sin α, \
                        r / r_max) with the same backbones.",
            },
        }
    }
}

/// A cell resolved to the run that answers it.
#[derive(Debug, Clone)]
struct Resolved {
    cell: Cell,
    run: String,
}

/// Each table's cells with their runs, and the distinct runs (configs) in training order.
type Resolution = (BTreeMap<Table, Vec<Resolved>>, Vec<LoadedConfig>);

/// Loads every cell's config at `scale` (with `overrides`), and names each cell's run: cells
/// with equal resolved configs (name aside) share the run of the first one in the thesis's
/// order, whichever tables are asked for.
fn resolve_all(
    configs_dir: &Path,
    scale: Scale,
    overrides: &[String],
) -> Result<Resolution, TrainError> {
    let mut by_content: BTreeMap<String, String> = BTreeMap::new();
    let mut runs: Vec<LoadedConfig> = Vec::new();
    let mut tables = BTreeMap::new();
    for table in Table::ALL {
        let spec = TableSpec::of(table);
        let mut resolved = Vec::with_capacity(spec.cells.len());
        for cell in spec.cells {
            let path = configs_dir.join(&cell.config);
            let mut loaded = LoadedConfig::load(&path, &[])?;
            if let Some(v) = cell.variant {
                loaded.config.model.variant = v;
                loaded.config.name = format!("{}_{v}", loaded.config.name);
            }
            scale.apply(&mut loaded.config);
            loaded.validate()?;
            let loaded = loaded.with_overrides(overrides)?;
            let key = {
                let mut anonymous = loaded.config.clone();
                anonymous.name.clear();
                toml::to_string(&anonymous).map_err(|e| TrainError::InvalidConfig {
                    path: path.clone(),
                    key: String::new(),
                    reason: e.to_string(),
                })?
            };
            let run = match by_content.get(&key) {
                Some(name) => name.clone(),
                None => {
                    let name = loaded.config.name.clone();
                    if runs.iter().any(|r| r.config.name == name) {
                        return Err(TrainError::InvalidConfig {
                            path,
                            key: "name".into(),
                            reason: format!(
                                "another table's config of the same name `{name}` differs \
                                 from this one: give one of them another name"
                            ),
                        });
                    }
                    by_content.insert(key, name.clone());
                    runs.push(loaded);
                    name
                }
            };
            resolved.push(Resolved { cell, run });
        }
        tables.insert(table, resolved);
    }
    Ok((tables, runs))
}

/// What `train reproduce` was asked.
#[derive(Debug, Clone)]
pub struct ReproduceRequest {
    /// The tables, in any order (written in the thesis's order).
    pub tables: Vec<Table>,
    /// How large each run is.
    pub scale: Scale,
    /// The folder holding `paper/` and `experiments/` (the repository's `configs/`).
    pub configs_dir: PathBuf,
    /// `--set KEY=VALUE` overrides applied to every cell after the scale.
    pub overrides: Vec<String>,
    /// Where the tables, plots and the index go.
    pub out: PathBuf,
    /// The command line, written into the tables.
    pub command: String,
}

/// Trains what the requested tables need (resuming where a previous invocation stopped),
/// then writes each table, the best model's figures and `README.md` into `request.out`.
/// `options.runs_dir` is the parent folder: runs go to `<runs_dir>/tables-<scale>/`.
/// Returns the paths written.
pub fn reproduce(
    request: &ReproduceRequest,
    options: &RunOptions,
) -> Result<Vec<PathBuf>, TrainError> {
    let (tables, all_runs) = resolve_all(&request.configs_dir, request.scale, &request.overrides)?;
    let mut wanted: Vec<Table> = request.tables.clone();
    wanted.sort();
    wanted.dedup();
    let needed: Vec<String> = wanted
        .iter()
        .flat_map(|t| tables[t].iter().map(|r| r.run.clone()))
        .collect();
    let to_train: Vec<LoadedConfig> = all_runs
        .into_iter()
        .filter(|l| needed.contains(&l.config.name))
        .collect();
    let runs_dir = options
        .runs_dir
        .join(format!("tables-{}", request.scale.name()));
    let options = RunOptions {
        runs_dir: runs_dir.clone(),
        ..options.clone()
    };
    log::info!(
        "tables {}: {} runs at {} scale in {}",
        wanted
            .iter()
            .map(|t| t.number())
            .collect::<Vec<_>>()
            .join(", "),
        to_train.len(),
        request.scale.name(),
        runs_dir.display()
    );
    run_all(&to_train, &options)?;

    std::fs::create_dir_all(&request.out).map_err(|e| TrainError::io(&request.out, e))?;
    let provenance = Provenance::now(&request.command);
    let mut written = Vec::new();
    let mut results: BTreeMap<String, FinishedRun> = BTreeMap::new();
    for l in &to_train {
        let name = &l.config.name;
        results.insert(name.clone(), FinishedRun::read(&runs_dir.join(name))?);
    }
    for &table in &wanted {
        let spec = TableSpec::of(table);
        let text = render_table(&spec, &tables[&table], &results, request.scale, &provenance);
        let path = request.out.join(table.file_name());
        data::write_atomic(&path, text.as_bytes())?;
        written.push(path);
    }
    // The best medical-pipe classification model of the tables run, tested on its own
    // generator (Table 6.2's runs are tested on other backgrounds): Figs 6.1–6.3 and the
    // confidence calibration. "Best" by the last epoch's validation angle MAE, so that the
    // test set that the figures and the calibration come from did not pick the model.
    let shifted: Vec<&str> = if wanted.iter().any(|&t| t != Table::T62) {
        tables[&Table::T62].iter().map(|r| r.run.as_str()).collect()
    } else {
        Vec::new()
    };
    let best = results
        .iter()
        .filter(|(name, r)| {
            r.manifest.model.objective == Objective::Classification
                && !shifted.contains(&name.as_str())
        })
        .min_by(|a, b| {
            let key = |r: &FinishedRun| {
                let val = r
                    .history
                    .last()
                    .map_or(f64::INFINITY, |m| m.val_angle_mae_deg);
                (r.manifest.task != Task::MedicalPipe, val)
            };
            key(a.1)
                .partial_cmp(&key(b.1))
                .unwrap_or(std::cmp::Ordering::Equal)
        });
    if let Some((name, result)) = best {
        written.extend(best_model_figures(
            &runs_dir.join(name),
            name,
            result,
            &request.out,
            &provenance,
        )?);
    }
    Ok(written)
}

pub use cpu::{Provenance, cpu_description};

/// Index of the smallest value (first on ties); `None` for an empty or all-NaN slice.
fn argmin(values: &[f64]) -> Option<usize> {
    values
        .iter()
        .enumerate()
        .filter(|(_, v)| v.is_finite())
        .min_by(|a, b| a.1.partial_cmp(b.1).unwrap_or(std::cmp::Ordering::Equal))
        .map(|(i, _)| i)
}

/// Indices of the lowest values, ties at `digits` decimals included (the table shows no
/// difference between them).
fn lowest(values: &[f64], digits: usize) -> Vec<usize> {
    let Some(best) = argmin(values) else {
        return Vec::new();
    };
    let shown = |v: f64| format!("{v:.digits$}");
    (0..values.len())
        .filter(|&i| values[i].is_finite() && shown(values[i]) == shown(values[best]))
        .collect()
}

/// One line of the orderings: which of `names` is lowest in pih and in the thesis.
fn ordering_line(
    out: &mut String,
    label: &str,
    ours: &[f64],
    theirs: &[f64],
    names: &[&str],
    digits: usize,
) {
    let (o, t) = (lowest(ours, digits), lowest(theirs, digits));
    let join = |v: &[usize]| match v {
        [] => "–".to_owned(),
        [k] => names[*k].to_owned(),
        many => format!(
            "a tie of {}",
            many.iter()
                .map(|&k| names[k])
                .collect::<Vec<_>>()
                .join(" and ")
        ),
    };
    let verdict = if o == t {
        "agrees"
    } else if o.iter().any(|k| t.contains(k)) {
        "agrees up to a tie"
    } else {
        "differs"
    };
    let _ = writeln!(
        out,
        "- {label}: lowest is {} in pih, {} in the thesis — {verdict}.",
        join(&o),
        join(&t)
    );
}

/// Decimals of the tables' figures (the thesis's own precision).
const DIGITS: usize = 2;

/// The Markdown of one table.
fn render_table(
    spec: &TableSpec,
    cells: &[Resolved],
    results: &BTreeMap<String, FinishedRun>,
    scale: Scale,
    provenance: &Provenance,
) -> String {
    let (rows, columns) = (spec.rows(), spec.columns());
    let mut s = String::new();
    let _ = writeln!(s, "# Table {}: {}\n", spec.table.number(), spec.caption);
    let _ = writeln!(s, "- **Scale**: {}.", scale.describe());
    let _ = writeln!(s, "- **Setup**: {}", spec.setup);
    let _ = writeln!(
        s,
        "- **Made by** `{}` at commit `{}` on {}.",
        provenance.command, provenance.commit, provenance.cpu
    );
    let n: Vec<usize> = cells
        .iter()
        .filter_map(|c| results.get(&c.run).map(|r| r.metrics.n))
        .collect();
    let (n_min, n_max) = (
        n.iter().min().copied().unwrap_or(0),
        n.iter().max().copied().unwrap_or(0),
    );
    let _ = writeln!(
        s,
        "- Cells: **pih** (thesis). pih's figures are MAEs on {} test scenes per run \
         (circular angle decoder); the thesis's are on its real captures, at paper scale.\n",
        if n_min == n_max {
            n_min.to_string()
        } else {
            format!("{n_min}–{n_max}")
        }
    );
    let lookup = |row: &str, column: &str| {
        cells
            .iter()
            .find(|c| c.cell.row == row && c.cell.column == column)
    };
    type Pick = fn(&FinishedRun) -> f64;
    type Thesis = fn(&Cell) -> Option<f64>;
    let metrics: Vec<(&str, Pick, Thesis)> = {
        let mut m: Vec<(&str, Pick, Thesis)> = vec![(
            "Angle Estimation MAE [deg]",
            |r| r.metrics.angle_mae_deg,
            |c| Some(c.thesis_angle_deg),
        )];
        if cells.iter().any(|c| c.cell.thesis_radius_mm.is_some()) {
            m.push((
                "Radius Estimation MAE [mm]",
                |r| r.metrics.radius_mae_mm,
                |c| c.thesis_radius_mm,
            ));
        }
        m
    };
    let mut orderings = String::new();
    for (title, pick, thesis) in &metrics {
        let _ = writeln!(s, "**{title}**\n");
        let _ = write!(s, "| {} |", spec.row_header);
        for c in &columns {
            let _ = write!(s, " {c} |");
        }
        s.push_str("\n|---|");
        for _ in &columns {
            s.push_str("---|");
        }
        s.push('\n');
        // pih's and the thesis's values, rows × columns.
        let grid = |f: &dyn Fn(&Resolved) -> Option<f64>| -> Vec<Vec<f64>> {
            rows.iter()
                .map(|row| {
                    columns
                        .iter()
                        .map(|col| lookup(row, col).and_then(f).unwrap_or(f64::NAN))
                        .collect()
                })
                .collect()
        };
        let ours = grid(&|c: &Resolved| results.get(&c.run).map(pick));
        let theirs = grid(&|c: &Resolved| thesis(&c.cell));
        for (i, row) in rows.iter().enumerate() {
            let best = argmin(&ours[i]);
            let _ = write!(s, "| {row} |");
            for j in 0..columns.len() {
                let (o, t) = (ours[i][j], theirs[i][j]);
                let value = if o.is_finite() {
                    let v = format!("{o:.digits$}", digits = DIGITS);
                    if Some(j) == best && columns.len() > 1 {
                        format!("**{v}**")
                    } else {
                        v
                    }
                } else {
                    "–".into()
                };
                let _ = write!(s, " {value} ({t:.digits$}) |", digits = DIGITS);
            }
            s.push('\n');
        }
        s.push('\n');
        // Which column wins per row, and which row per column, pih vs thesis.
        let metric = title.split(' ').next().unwrap_or("").to_lowercase();
        if columns.len() > 1 {
            for (i, row) in rows.iter().enumerate() {
                let label = format!("{metric}, {row}");
                ordering_line(
                    &mut orderings,
                    &label,
                    &ours[i],
                    &theirs[i],
                    &columns,
                    DIGITS,
                );
            }
        }
        if rows.len() > 1 {
            for (j, col) in columns.iter().enumerate() {
                let column = |g: &Vec<Vec<f64>>| g.iter().map(|r| r[j]).collect::<Vec<_>>();
                let label = format!("{metric}, {col}");
                let (o, t) = (column(&ours), column(&theirs));
                ordering_line(&mut orderings, &label, &o, &t, &rows, DIGITS);
            }
        }
        if spec.table == Table::T63 {
            let row = &ours[0];
            let best = argmin(row);
            let u_shape = best.is_some_and(|b| b > 0 && b + 1 < row.len());
            let _ = writeln!(
                orderings,
                "- angle over the bin counts: pih's minimum is at {} bins ({}); the thesis's \
                 at 16 (a U: 4 and 32 both worse).",
                best.map_or("–", |b| columns[b]),
                if u_shape {
                    "a U, as in the thesis"
                } else {
                    "at an end of the sweep: no U"
                }
            );
        }
    }
    let _ = writeln!(s, "**Orderings** (computed from the cells above)\n");
    s.push_str(&orderings);
    let _ = writeln!(s, "\n**Runs**\n");
    let _ = writeln!(
        s,
        "| cell | run | task | variant | objective | test scenes | in/out accuracy | training time |"
    );
    let _ = writeln!(s, "|---|---|---|---|---|---|---|---|");
    for c in cells {
        if let Some(r) = results.get(&c.run) {
            let _ = writeln!(
                s,
                "| {} / {} | `{}` | {:?} | {} | {:?} | {} | {:.1} % | {:.0} s |",
                c.cell.row,
                c.cell.column,
                c.run,
                r.manifest.task,
                r.manifest.model.variant,
                r.manifest.model.objective,
                r.metrics.n,
                100.0 * r.metrics.inout.accuracy(),
                r.train_seconds()
            );
        }
    }
    s
}

/// One confidence bin of the calibration table.
#[derive(Debug, Clone, PartialEq)]
pub struct CalibrationBin {
    /// Confidence range [lo, hi].
    pub lo: f64,
    /// Upper end.
    pub hi: f64,
    /// Estimates in the bin.
    pub n: usize,
    /// Their mean confidence.
    pub mean_confidence: f64,
    /// Their angle MAE, degrees.
    pub angle_mae_deg: f64,
    /// Share with an angle error within `tolerance_deg`.
    pub within: f64,
}

/// Does the decoder's confidence (the resultant length of the angle distribution) predict
/// the angle error? Estimates sorted by confidence into `bins` equal-count bins; per bin the
/// mean confidence, the angle MAE and the share within `tolerance_deg`. Also returns the
/// Spearman rank correlation between confidence and angle error (negative = higher confidence,
/// smaller error).
pub fn calibration(
    records: &[Record],
    bins: usize,
    tolerance_deg: f64,
) -> (Vec<CalibrationBin>, f64) {
    let mut sorted: Vec<&Record> = records.iter().collect();
    sorted.sort_by(|a, b| a.confidence.total_cmp(&b.confidence));
    let bins = bins.clamp(1, sorted.len().max(1));
    let mut out = Vec::with_capacity(bins);
    for b in 0..bins {
        let (start, end) = (b * sorted.len() / bins, (b + 1) * sorted.len() / bins);
        let chunk = &sorted[start..end];
        if chunk.is_empty() {
            continue;
        }
        let n = chunk.len() as f64;
        let errors: Vec<f64> = chunk.iter().map(|r| r.angle_error_deg() as f64).collect();
        out.push(CalibrationBin {
            lo: chunk[0].confidence as f64,
            hi: chunk[chunk.len() - 1].confidence as f64,
            n: chunk.len(),
            mean_confidence: chunk.iter().map(|r| r.confidence as f64).sum::<f64>() / n,
            angle_mae_deg: errors.iter().sum::<f64>() / n,
            within: errors.iter().filter(|&&e| e <= tolerance_deg).count() as f64 / n,
        });
    }
    let confidence: Vec<f64> = records.iter().map(|r| r.confidence as f64).collect();
    let error: Vec<f64> = records.iter().map(|r| r.angle_error_deg() as f64).collect();
    (out, spearman(&confidence, &error))
}

/// Ranks with ties averaged.
fn ranks(v: &[f64]) -> Vec<f64> {
    let mut idx: Vec<usize> = (0..v.len()).collect();
    idx.sort_by(|&a, &b| v[a].total_cmp(&v[b]));
    let mut r = vec![0.0; v.len()];
    let mut i = 0;
    while i < idx.len() {
        let mut j = i;
        while j + 1 < idx.len() && v[idx[j + 1]] == v[idx[i]] {
            j += 1;
        }
        let rank = (i + j) as f64 / 2.0;
        for &k in &idx[i..=j] {
            r[k] = rank;
        }
        i = j + 1;
    }
    r
}

/// Spearman's rank correlation (NaN for fewer than two points or a constant input).
pub fn spearman(a: &[f64], b: &[f64]) -> f64 {
    let n = a.len().min(b.len());
    if n < 2 {
        return f64::NAN;
    }
    let (ra, rb) = (ranks(&a[..n]), ranks(&b[..n]));
    let mean = (n - 1) as f64 / 2.0;
    let (mut cov, mut va, mut vb) = (0.0, 0.0, 0.0);
    for i in 0..n {
        let (x, y) = (ra[i] - mean, rb[i] - mean);
        cov += x * y;
        va += x * x;
        vb += y * y;
    }
    cov / (va * vb).sqrt()
}

/// The angle error within which an estimate counts as right in the calibration table.
pub const TOLERANCE_DEG: f64 = 10.0;
/// The controller's default `min_estimate_confidence` (control's `SafetyLimits`): below it the
/// angle is not trusted and virtual friction steers.
pub const CONTROLLER_MIN_CONFIDENCE: f64 = 0.5;

/// The calibration table of `records` as Markdown (ten equal-count confidence bins, Spearman
/// correlation, the estimates the controller's `min_confidence` would distrust), and its bins.
pub fn calibration_markdown(
    records: &[Record],
    min_confidence: f64,
) -> (String, Vec<CalibrationBin>) {
    let (bins, rho) = calibration(records, 10, TOLERANCE_DEG);
    let (low, high): (Vec<&Record>, Vec<&Record>) = records
        .iter()
        .partition(|r| (r.confidence as f64) < min_confidence);
    let mae = |v: &[&Record]| {
        if v.is_empty() {
            f64::NAN
        } else {
            v.iter().map(|r| r.angle_error_deg() as f64).sum::<f64>() / v.len() as f64
        }
    };
    let mut s = String::new();
    let _ = writeln!(
        s,
        "The decoder's confidence is the resultant length of the angle bins' probabilities \
         (1 = all mass on one direction). The controller trusts the angle only at or above \
         `min_estimate_confidence` = {min_confidence} (below it, virtual friction, SPEC §8). \
         {} estimates in ten equal-count bins of confidence:\n",
        records.len()
    );
    let _ = writeln!(
        s,
        "| confidence | n | mean confidence | angle MAE | within {TOLERANCE_DEG}° |\n|---|---|---|---|---|"
    );
    for b in &bins {
        let _ = writeln!(
            s,
            "| {:.3}–{:.3} | {} | {:.3} | {:.2}° | {:.0} % |",
            b.lo,
            b.hi,
            b.n,
            b.mean_confidence,
            b.angle_mae_deg,
            100.0 * b.within
        );
    }
    let _ = writeln!(
        s,
        "\nSpearman rank correlation of confidence and angle error: **{rho:.2}** (negative: \
         more confident, smaller error; 0: the confidence says nothing about the error). Below \
         {min_confidence}: {} estimates, angle MAE {:.2}°; at or above: {}, {:.2}°. Read as the \
         probability that the angle is within {TOLERANCE_DEG}°, a calibrated confidence puts \
         each bin's share on its mean confidence (the reliability diagram's diagonal).",
        low.len(),
        mae(&low),
        high.len(),
        mae(&high)
    );
    (s, bins)
}

/// Figs 6.1–6.3 and the calibration table of the best model, into `out/best/`.
fn best_model_figures(
    dir: &Path,
    name: &str,
    result: &FinishedRun,
    out: &Path,
    provenance: &Provenance,
) -> Result<Vec<PathBuf>, TrainError> {
    let records = read_estimates(&dir.join("estimates.csv"))?;
    let m = &result.manifest;
    let best = out.join("best");
    let files = crate::plots::thesis_figures(&best, &records, m.r_max_mm, m.in_threshold_mm)?;
    let (calibration_md, bins) = calibration_markdown(&records, CONTROLLER_MIN_CONFIDENCE);
    crate::plots::reliability(&best.join("reliability.svg"), &bins, TOLERANCE_DEG)?;
    let mut s = String::new();
    let _ = writeln!(
        s,
        "# The best model: `{name}` ({:?}, {})\n",
        m.task, m.model.variant
    );
    let _ = writeln!(
        s,
        "The lowest validation angle MAE ({:.2}°, last epoch) of the tables' classification \
         runs tested on their own generator; on its {} test scenes, which did not choose it: \
         {:.2}° / {:.3} mm. Made by `{}` at commit `{}` on {}.\n",
        result
            .history
            .last()
            .map_or(f64::NAN, |h| h.val_angle_mae_deg),
        result.metrics.n,
        result.metrics.angle_mae_deg,
        result.metrics.radius_mae_mm,
        provenance.command,
        provenance.commit,
        provenance.cpu
    );
    let _ = writeln!(
        s,
        "| thesis figure | pih |\n|---|---|\n\
         | Fig 6.1 left: estimated vs real angle | ![](angle.svg) |\n\
         | Fig 6.1 right: estimated vs real radius | ![](radius.svg) |\n\
         | Fig 6.2 left: angle error vs radius, in/out right or wrong | ![](angle_error_vs_radius.svg) |\n\
         | Fig 6.2 right: in/out prediction by true radius | ![](inout.svg) |\n\
         | Fig 6.3 left: angle error over the insertion plane | ![](plane_angle.svg) |\n\
         | Fig 6.3 right: radius error over the insertion plane | ![](plane_radius.svg) |\n"
    );
    debug_assert_eq!(files.len(), 6);
    let _ = writeln!(s, "## Confidence calibration\n");
    s.push_str(&calibration_md);
    let _ = writeln!(
        s,
        "\n![reliability: confidence vs share of estimates within {TOLERANCE_DEG}°](reliability.svg)"
    );
    let path = best.join("README.md");
    data::write_atomic(&path, s.as_bytes())?;
    let mut written: Vec<PathBuf> = files.into_iter().map(|f| best.join(f)).collect();
    written.push(best.join("reliability.svg"));
    written.push(path);
    Ok(written)
}

#[cfg(test)]
mod tests {
    use super::*;

    fn record(alpha_true: f32, alpha: f32, confidence: f32) -> Record {
        Record {
            index: 0,
            patch: 0,
            alpha_true_deg: alpha_true,
            r_true_mm: 3.0,
            alpha_deg: alpha,
            alpha_eq51_deg: alpha,
            r_mm: 3.0,
            confidence,
        }
    }

    #[test]
    fn orderings_name_ties_as_ties() {
        let names = ["a", "b", "c"];
        let mut out = String::new();
        ordering_line(&mut out, "x", &[2.0, 1.0, 3.0], &[5.0, 4.0, 6.0], &names, 2);
        ordering_line(
            &mut out,
            "y",
            &[1.001, 1.004, 3.0],
            &[1.0, 2.0, 3.0],
            &names,
            2,
        );
        ordering_line(&mut out, "z", &[2.0, 1.0, 3.0], &[1.0, 2.0, 3.0], &names, 2);
        let lines: Vec<&str> = out.lines().collect();
        assert_eq!(
            lines,
            [
                "- x: lowest is b in pih, b in the thesis — agrees.",
                "- y: lowest is a tie of a and b in pih, a in the thesis — agrees up to a tie.",
                "- z: lowest is b in pih, a in the thesis — differs.",
            ]
        );
    }

    #[test]
    fn spearman_by_hand() {
        assert!((spearman(&[1.0, 2.0, 3.0], &[10.0, 20.0, 30.0]) - 1.0).abs() < 1e-12);
        assert!((spearman(&[1.0, 2.0, 3.0], &[3.0, 2.0, 1.0]) + 1.0).abs() < 1e-12);
        // Ties share their mean rank: ranks (0.5, 0.5, 2) against (0, 1, 2).
        let rho = spearman(&[1.0, 1.0, 2.0], &[1.0, 2.0, 3.0]);
        assert!((rho - 0.866_025_403_784_438_6).abs() < 1e-9, "{rho}");
        assert!(spearman(&[1.0], &[1.0]).is_nan());
    }

    #[test]
    fn calibration_bins_sort_by_confidence() {
        // Confident estimates are right, unconfident ones 90° off.
        let records: Vec<Record> = (0..20)
            .map(|i| {
                let c = i as f32 / 20.0;
                record(100.0, if c < 0.5 { 10.0 } else { 101.0 }, c)
            })
            .collect();
        let (bins, rho) = calibration(&records, 4, 10.0);
        assert_eq!(bins.len(), 4);
        assert!(bins.iter().all(|b| b.n == 5));
        assert!((bins[0].angle_mae_deg - 90.0).abs() < 1e-4);
        assert!((bins[3].angle_mae_deg - 1.0).abs() < 1e-4);
        assert_eq!((bins[0].within, bins[3].within), (0.0, 1.0));
        assert!(bins.windows(2).all(|w| w[0].hi <= w[1].lo));
        assert!(rho < -0.8, "{rho}");
    }

    #[test]
    fn cpu_scale_shrinks_and_adds_a_separate_test_set() {
        let dir = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("../../configs");
        let mut l = LoadedConfig::load(&dir.join("paper/medical_pipe_late.toml"), &[]).unwrap();
        Scale::Cpu.apply(&mut l.config);
        l.validate().unwrap();
        let c = &l.config;
        assert_eq!((c.model.input_size, c.preprocess.input_size), (64, 64));
        assert_eq!(c.data.synth.as_ref().unwrap().n, CPU_SCENES);
        let test = c.data.test_synth.as_ref().unwrap();
        assert_eq!((test.n, test.seed), (CPU_TEST_SCENES, 1));
        assert_eq!(
            (c.train.epochs, c.train.patches_per_scene),
            (CPU_EPOCHS, CPU_PATCHES)
        );
        assert_eq!(test.width, Some(320));
        assert_eq!(c.preprocess.roi.size_frac, 0.4);
        let mut p = LoadedConfig::load(&dir.join("paper/medical_pipe_late.toml"), &[]).unwrap();
        let before = p.config.clone();
        Scale::Paper.apply(&mut p.config);
        assert_eq!(p.config, before);
    }

    #[test]
    fn the_wire_cells_at_cpu_scale_look_through_the_wire_recipe() {
        let dir = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("../../configs");
        let recipe = LoadedConfig::load(&dir.join("wire.toml"), &[])
            .unwrap()
            .config;
        let synth = recipe.data.synth.as_ref().unwrap();
        assert_eq!(
            WIRE_WINDOW,
            NativeWindow {
                width: synth.width.unwrap(),
                height: synth.height.unwrap(),
                size_frac: recipe.preprocess.roi.size_frac,
                input_size: recipe.preprocess.input_size,
            },
            "configs/wire.toml and reproduce's WIRE_WINDOW disagree"
        );
        let mut l = LoadedConfig::load(&dir.join("paper/electric_wire_late.toml"), &[]).unwrap();
        Scale::Cpu.apply(&mut l.config);
        l.validate().unwrap();
        let c = &l.config;
        let (s, t) = (
            c.data.synth.as_ref().unwrap(),
            c.data.test_synth.as_ref().unwrap(),
        );
        assert_eq!(
            (s.width, s.height, t.width, t.height),
            (Some(640), Some(480), Some(640), Some(480))
        );
        assert_eq!((c.preprocess.input_size, c.model.input_size), (96, 96));
        assert_eq!(c.preprocess.roi.size_frac, WIRE_WINDOW.size_frac);
        assert_eq!((s.n, c.train.epochs), (CPU_SCENES, CPU_EPOCHS));
    }

    #[test]
    fn every_table_resolves_and_shared_cells_share_runs() {
        let dir = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("../../configs");
        for scale in [Scale::Cpu, Scale::Paper] {
            let (tables, runs) = resolve_all(&dir, scale, &[]).unwrap();
            let spec_cells: usize = Table::ALL
                .iter()
                .map(|&t| TableSpec::of(t).cells.len())
                .sum();
            assert_eq!(spec_cells, 10 + 10 + 4 + 15 + 10);
            // 6.4's medical pipe and 6.5's "ours" are 6.1's stereo row; 6.3's 16 bins is
            // 6.1's stereo RGB.
            assert_eq!(runs.len(), 10 + 10 + 3 + 10 + 5, "{scale:?}");
            let run = |t: Table, row: &str, col: &str| {
                tables[&t]
                    .iter()
                    .find(|r| r.cell.row == row && r.cell.column == col)
                    .unwrap()
                    .run
                    .clone()
            };
            assert_eq!(
                run(Table::T64, "Medical pipe", "Late fusion"),
                "medical_pipe_late"
            );
            assert_eq!(
                run(Table::T61, "Stereo camera", "Late fusion"),
                "medical_pipe_late"
            );
            assert_eq!(run(Table::T63, "MAE [deg]", "16"), "medical_pipe_rgb");
            assert_eq!(
                run(Table::T61, "LiDAR camera", "Depth"),
                "camera_lidar_depth"
            );
            let lidar = runs
                .iter()
                .find(|l| l.config.name == "background_filter_on_early")
                .unwrap();
            assert_eq!(
                lidar.config.data.synth.as_ref().unwrap().camera,
                data::CameraKind::Lidar
            );
            assert!(lidar.config.preprocess.background_filter.is_some());
        }
    }
}
