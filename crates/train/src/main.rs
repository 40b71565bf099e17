//! `cargo run --release -p train [-- --config configs/X.toml]`: train, evaluate, report.
//!
//! With no arguments it runs `configs/quickstart.toml`.

use std::path::PathBuf;
use std::sync::Arc;

use anyhow::{Context, Result, bail};
use clap::{Args, Parser, Subcommand};
use model::Backend;
use train::config::LoadedConfig;
use train::{RunDir, RunOptions};

/// mimalloc keeps freed tensor buffers for the next step (told so by `heap::keep_freed_memory`
/// in `main`); glibc returns each large one to the system and faults it in again page by page
/// (issue #38's profile).
#[global_allocator]
static ALLOCATOR: heap::MiMalloc = heap::MiMalloc;

#[derive(Parser, Debug)]
#[command(
    name = "train",
    version,
    about = "Train pih's relative-position networks"
)]
#[command(args_conflicts_with_subcommands = true)]
struct Cli {
    #[command(subcommand)]
    command: Option<Command>,
    #[command(flatten)]
    train: TrainArgs,
}

#[derive(Args, Debug)]
struct Common {
    /// Compute backend (overrides the config's `backend`).
    #[arg(long, value_enum)]
    backend: Option<Backend>,
    /// Folder of run directories (and of the synthetic-data cache).
    #[arg(long, default_value = "runs")]
    runs_dir: PathBuf,
    /// Force the progress bar off (it is on when stdout is a terminal).
    #[arg(long)]
    no_progress: bool,
    /// Start afresh over a run of the same name that already has results (a finished run or
    /// a checkpoint); without it such a run is refused.
    #[arg(long)]
    force: bool,
}

#[derive(Args, Debug)]
struct TrainArgs {
    /// The training config.
    #[arg(long, default_value = "configs/quickstart.toml")]
    config: PathBuf,
    /// Override a config value, e.g. `--set train.epochs=3 --set model.variant=late`.
    #[arg(long = "set", value_name = "KEY=VALUE")]
    overrides: Vec<String>,
    /// Print the fully resolved config and exit.
    #[arg(long)]
    print_config: bool,
    /// Continue the run in RUN_DIR from its last complete checkpoint (uses its config.toml).
    #[arg(long, value_name = "RUN_DIR")]
    resume: Option<PathBuf>,
    #[command(flatten)]
    common: Common,
}

#[derive(Subcommand, Debug)]
enum Command {
    /// Evaluate a trained run on any dataset in the data crate's format.
    Eval {
        /// The run directory.
        #[arg(long)]
        run: PathBuf,
        /// The dataset folder.
        #[arg(long)]
        data: PathBuf,
        /// Evaluate only this split (default: every sample).
        #[arg(long, value_enum)]
        split: Option<data::Split>,
        /// Batch size.
        #[arg(long, default_value_t = 16)]
        batch_size: usize,
        /// Also write every sample's truth and estimates here (CSV with the columns of a
        /// run's `estimates.csv`; `index` is the dataset's row), e.g. to find the scenes of
        /// a cell's data it gets wrong.
        #[arg(long)]
        estimates: Option<PathBuf>,
        /// Record the worst frames by angle error and by radius error for the Rerun viewer to
        /// this `.rrd` file, estimate beside label (needs the `rerun` feature:
        /// `cargo run --release -p train --features rerun -- eval ...`).
        #[arg(long)]
        record: Option<PathBuf>,
        /// Frames per list in the recording.
        #[arg(long, default_value_t = 20, requires = "record")]
        worst: usize,
        /// Stream the recording to a running Rerun viewer as well [default address:
        /// `rerun+http://127.0.0.1:9876/proxy`].
        #[arg(long, requires = "record", num_args = 0..=1, default_missing_value = "rerun+http://127.0.0.1:9876/proxy")]
        viewer: Option<String>,
        #[command(flatten)]
        common: Common,
    },
    /// Run several configs one after another (resumable) and write one comparison table.
    Matrix {
        /// The configs, e.g. `configs/paper/*.toml`.
        #[arg(long, num_args = 1.., required = true)]
        configs: Vec<PathBuf>,
        /// Where the table goes.
        #[arg(long, default_value = "runs/matrix.md")]
        out: PathBuf,
        #[command(flatten)]
        common: Common,
    },
    /// Does a run's decoder confidence predict its angle error? Its test estimates
    /// (`estimates.csv`) in ten confidence bins, the rank correlation, and optionally the
    /// reliability diagram.
    Confidence {
        /// The run directory.
        #[arg(long)]
        run: PathBuf,
        /// The controller's trust threshold (control's `min_estimate_confidence`).
        #[arg(long, default_value_t = train::reproduce::CONTROLLER_MIN_CONFIDENCE)]
        min_confidence: f64,
        /// Write the reliability diagram (SVG) here.
        #[arg(long)]
        plot: Option<PathBuf>,
    },
    /// Regenerate the thesis's Tables 6.1–6.5 on pih's data: trains what a table needs
    /// (resuming an interrupted set where it stopped) and writes it beside the thesis's
    /// figures, with the best model's Figs 6.1–6.3 and its confidence calibration.
    Reproduce {
        /// The tables (6.1 … 6.5), or none for all five.
        #[arg(value_enum)]
        tables: Vec<train::reproduce::Table>,
        /// `cpu`: the quick start's recipe with fewer scenes and epochs (all five tables in
        /// hours on 2 cores); `paper`: the thesis's recipe, unchanged configs (for a GPU).
        #[arg(long, value_enum, default_value = "cpu")]
        scale: train::reproduce::Scale,
        /// The folder with `paper/` and `experiments/`.
        #[arg(long, default_value = "configs")]
        configs_dir: PathBuf,
        /// Where tables and figures go (default: `<runs-dir>/tables-<scale>/results`).
        #[arg(long)]
        out: Option<PathBuf>,
        /// Override a value of every cell's config after the scale, e.g. `--set train.epochs=8`.
        #[arg(long = "set", value_name = "KEY=VALUE")]
        overrides: Vec<String>,
        #[command(flatten)]
        common: Common,
    },
    /// How far a model carries off its own generator: train the config (or take a finished
    /// run) and evaluate it on new synthetic scenes that each change one factor of its
    /// training data (depth camera, background, light, exposure, noise, colours, geometry,
    /// bend, camera mount, hand-eye error), beside an in-domain set; one table.
    Generalise {
        /// The training config (trained first unless its run is finished).
        #[arg(long, default_value = "configs/quickstart.toml")]
        config: PathBuf,
        /// Override a config value, as for training.
        #[arg(long = "set", value_name = "KEY=VALUE")]
        overrides: Vec<String>,
        /// Evaluate this finished run instead of training `--config`.
        #[arg(long, conflicts_with_all = ["config", "overrides"])]
        run: Option<PathBuf>,
        /// Scenes per evaluation set.
        #[arg(long, default_value_t = 300)]
        scenes: usize,
        /// Shift this finished run's training data instead (e.g. evaluate a model fine-tuned
        /// on a shifted setting on the sets of the run it started from).
        #[arg(long, value_name = "RUN")]
        shifts_of: Option<PathBuf>,
        /// A factor (e.g. `renderer`) the evaluated run was fine-tuned on, for a run trained on
        /// a dataset on disk: its rows are marked in domain (fine-tuned), not held out.
        /// Repeatable; `none` when it covers no row. (A run fine-tuned on `[data.synth]` is
        /// compared with the shifts by itself.)
        #[arg(long = "fine-tuned-on", value_name = "FACTOR")]
        fine_tuned_on: Vec<String>,
        /// A factor whose rows were used to choose the recipe (e.g. `renderer` for the quick
        /// start): marked validation, not held out. Repeatable.
        #[arg(long = "validation", value_name = "FACTOR")]
        validation: Vec<String>,
        /// Evaluate only the in-domain set and the rows of this factor, or the rows drawn by
        /// this renderer (`rastercell`, `altcell`); repeatable. Each kept row's set, figures
        /// and interval are those of a full run.
        #[arg(long = "only", value_name = "FACTOR|RENDERER")]
        only: Vec<String>,
        /// Seed of the evaluation sets (default: the training seed + 7000001); another seed
        /// gives fresh sets, e.g. to measure a recipe chosen by its table.
        #[arg(long)]
        seed: Option<u64>,
        /// Where generalisation.md / .json go (default: the run directory).
        #[arg(long)]
        out: Option<PathBuf>,
        #[command(flatten)]
        common: Common,
    },
}

fn options(common: &Common) -> RunOptions {
    let mut o = RunOptions {
        runs_dir: common.runs_dir.clone(),
        backend: common.backend,
        force: common.force,
        ..RunOptions::default()
    };
    if common.no_progress {
        o.progress = false;
    }
    o
}

fn main() -> Result<()> {
    heap::keep_freed_memory();
    // The library reports progress through `log`; RUST_LOG=warn quietens it.
    env_logger::Builder::from_env(env_logger::Env::default().default_filter_or("info"))
        .format(|f, record| {
            use std::io::Write;
            writeln!(f, "{}", record.args())
        })
        .target(env_logger::Target::Stdout)
        .init();
    let cli = Cli::parse();
    match cli.command {
        None => train_cmd(cli.train),
        Some(Command::Eval {
            run,
            data,
            split,
            batch_size,
            estimates,
            record,
            worst,
            viewer,
            common,
        }) => eval_cmd(
            &run,
            &data,
            split,
            batch_size,
            estimates.as_deref(),
            record.as_deref().map(|path| EvalRecording {
                path,
                worst,
                viewer: viewer.as_deref(),
            }),
            &common,
        ),
        Some(Command::Matrix {
            configs,
            out,
            common,
        }) => {
            let table = train::matrix::run_matrix(&configs, &options(&common), &out)?;
            println!("{table}\nwritten to {}", out.display());
            Ok(())
        }
        Some(Command::Confidence {
            run,
            min_confidence,
            plot,
        }) => {
            let records = train::report::read_estimates(&run.join("estimates.csv"))?;
            let (text, bins) = train::reproduce::calibration_markdown(&records, min_confidence);
            println!("# Confidence calibration of {}\n\n{text}", run.display());
            if let Some(plot) = plot {
                train::plots::reliability(&plot, &bins, train::reproduce::TOLERANCE_DEG)?;
                println!("\nreliability diagram: {}", plot.display());
            }
            Ok(())
        }
        Some(Command::Reproduce {
            tables,
            scale,
            configs_dir,
            out,
            overrides,
            common,
        }) => {
            let tables = if tables.is_empty() {
                train::reproduce::Table::ALL.to_vec()
            } else {
                tables
            };
            let out = out.unwrap_or_else(|| {
                common
                    .runs_dir
                    .join(format!("tables-{}", scale.name()))
                    .join("results")
            });
            let command = command_line();
            let request = train::reproduce::ReproduceRequest {
                tables,
                scale,
                configs_dir,
                overrides,
                out,
                command,
            };
            for path in train::reproduce::reproduce(&request, &options(&common))? {
                println!("written {}", path.display());
            }
            Ok(())
        }
        Some(Command::Generalise {
            config,
            overrides,
            run,
            scenes,
            shifts_of,
            fine_tuned_on,
            validation,
            only,
            seed,
            out,
            common,
        }) => {
            let options = options(&common);
            let run = match run {
                Some(run) => run,
                None => {
                    let loaded = LoadedConfig::load(&config, &overrides)?;
                    train::matrix::run_all(std::slice::from_ref(&loaded), &options)?;
                    options.runs_dir.join(&loaded.config.name)
                }
            };
            let provenance = train::reproduce::Provenance::now(&command_line());
            let report = train::generalise::generalise(
                &run,
                &train::generalise::GeneraliseOptions {
                    scenes,
                    runs_dir: options.runs_dir.clone(),
                    backend: common.backend.unwrap_or(Backend::Flex),
                    progress: options.progress,
                    batch_size: 64,
                    shifts_of,
                    fine_tuned_on,
                    validation,
                    only,
                    seed,
                    provenance: provenance.clone(),
                },
            )?;
            let out = out.unwrap_or_else(|| run.clone());
            let path = train::generalise::write(&report, &provenance, &out)?;
            println!(
                "{}\nwritten {}",
                report.markdown(&provenance),
                path.display()
            );
            Ok(())
        }
    }
}

/// The command line as typed, with the binary called `train`.
fn command_line() -> String {
    std::iter::once("train".to_owned())
        .chain(std::env::args().skip(1))
        .collect::<Vec<_>>()
        .join(" ")
}

fn train_cmd(args: TrainArgs) -> Result<()> {
    let options = options(&args.common);
    if let Some(run_dir) = &args.resume {
        let config = run_dir.join("config.toml");
        let loaded = LoadedConfig::load(&config, &args.overrides)?;
        let runs_dir = run_dir
            .parent()
            .map(PathBuf::from)
            .context("--resume needs a run directory inside a runs folder")?;
        if run_dir.file_name().and_then(|n| n.to_str()) != Some(loaded.config.name.as_str()) {
            bail!(
                "{}: its config names the run `{}`; resume the directory of that name",
                run_dir.display(),
                loaded.config.name
            );
        }
        let options = RunOptions {
            runs_dir,
            ..options
        };
        train::train(&loaded, &options, true)?;
        return Ok(());
    }
    let loaded = LoadedConfig::load(&args.config, &args.overrides)?;
    if args.print_config {
        print!("{}", toml::to_string_pretty(&loaded.config)?);
        return Ok(());
    }
    train::train(&loaded, &options, false)?;
    Ok(())
}

/// `train eval --record`: where the recording goes and how many frames per list.
#[cfg_attr(not(feature = "rerun"), allow(dead_code))]
struct EvalRecording<'a> {
    path: &'a std::path::Path,
    worst: usize,
    viewer: Option<&'a str>,
}

#[cfg(feature = "rerun")]
mod eval_record;

fn eval_cmd(
    run: &std::path::Path,
    dataset: &std::path::Path,
    split: Option<data::Split>,
    batch_size: usize,
    estimates: Option<&std::path::Path>,
    recording: Option<EvalRecording<'_>>,
    common: &Common,
) -> Result<()> {
    #[cfg(not(feature = "rerun"))]
    if let Some(r) = &recording {
        bail!(
            "--record {}: this `train` was built without recordings; build it with the `rerun` \
             feature: cargo run --release -p train --features rerun -- eval ...",
            r.path.display()
        );
    }
    let run_dir = RunDir::at(run);
    let manifest = run_dir.manifest()?;
    let backend = common.backend.unwrap_or(Backend::Flex);
    let device = backend.device()?;
    let (manifest, model) = {
        let (m, model) = run_dir.load_model(&device)?;
        debug_assert_eq!(m, manifest);
        (m, model)
    };
    let ds = Arc::new(data::Dataset::open(dataset)?);
    if ds.meta().task != manifest.task {
        bail!(
            "dataset {} is task {:?} but run {} was trained for {:?}",
            dataset.display(),
            ds.meta().task,
            run.display(),
            manifest.task
        );
    }
    let indices = match split {
        Some(s) => ds.split_indices(s),
        None => (0..ds.len()).collect(),
    };
    let records = train::eval::predict(
        &model,
        ds.clone(),
        indices,
        &manifest.preprocess,
        1,
        batch_size,
        2,
        manifest.r_max_mm,
        manifest.eval.threshold,
        &device,
    )?;
    let m = train::eval::metrics(&records, manifest.in_threshold_mm);
    println!(
        "{} on {} ({} samples): angle MAE {:.2} deg (circular) / {:.2} deg (Eq 5.1), radius MAE \
         {:.3} mm, in/out accuracy {:.1} % (false in {}, false out {})",
        run.display(),
        dataset.display(),
        m.n,
        m.angle_mae_deg,
        m.angle_mae_eq51_deg,
        m.radius_mae_mm,
        100.0 * m.inout.accuracy(),
        m.inout.false_in,
        m.inout.false_out
    );
    if let Some(path) = estimates {
        data::write_atomic(path, train::report::estimates_csv(&records).as_bytes())?;
        println!("estimates of {} samples: {}", records.len(), path.display());
    }
    #[cfg(feature = "rerun")]
    if let Some(r) = recording {
        let finished = eval_record::record(&ds, &records, &manifest.preprocess, &r)?;
        if let Some(why) = &finished.viewer_error {
            eprintln!("eval: the viewer did not get everything: {why}");
        }
        let path = finished.path;
        println!(
            "the worst {} frames by angle and by radius: {} (open it with `rerun {}`)",
            r.worst,
            path.display(),
            path.display()
        );
    }
    Ok(())
}
