//! `data`: write a synthetic dataset, or check one.
//!
//! ```text
//! data synth --task medical_pipe --camera stereo --background flat --n 2500 --seed 0 --out DIR
//! data check DIR
//! data merge --out DIR A B [C ...]
//! data view DIR [--record FILE] [--viewer [URL]] [--split test] [--first 0] [--count 200]
//! ```
//!
//! `view` needs the `rerun` feature (`cargo run --release -p data --features rerun -- view`).

use anyhow::{Context, Result, bail};
use clap::{Parser, Subcommand};
use data::{Background, CameraKind, SynthConfig, Task, check, merge, write_synthetic};
use indicatif::{ProgressBar, ProgressStyle};
use std::path::PathBuf;
use std::time::Instant;

#[derive(Parser)]
#[command(
    name = "data",
    about = "pih RGB-D datasets: synthesise, check and merge"
)]
struct Cli {
    #[command(subcommand)]
    cmd: Cmd,
}

#[derive(Subcommand)]
enum Cmd {
    /// Render a labelled synthetic dataset of the robotic cell.
    Synth {
        /// A SynthConfig TOML file: `task` and the keys to change (the others take the task's
        /// defaults; --print-config shows them all); flags below override it.
        #[arg(long)]
        config: Option<PathBuf>,
        /// The insertion task (required without --config).
        #[arg(long, value_enum)]
        task: Option<Task>,
        /// The simulated depth camera [default: stereo].
        #[arg(long, value_enum)]
        camera: Option<CameraKind>,
        /// The background [default: flat].
        #[arg(long, value_enum)]
        background: Option<Background>,
        /// Number of scenes [default: 2500].
        #[arg(long)]
        n: Option<usize>,
        /// Seed; scene i depends only on (seed, i) [default: 0].
        #[arg(long)]
        seed: Option<u64>,
        /// Image width in pixels [default: 320].
        #[arg(long)]
        width: Option<u32>,
        /// Image height in pixels [default: 240].
        #[arg(long)]
        height: Option<u32>,
        /// Peg diameter in mm [default: the task's].
        #[arg(long)]
        peg_diameter_mm: Option<f32>,
        /// Hole diameter in mm [default: the task's].
        #[arg(long)]
        hole_diameter_mm: Option<f32>,
        /// Smallest r of the labels in mm [default: the task's].
        #[arg(long)]
        r_min_mm: Option<f32>,
        /// Largest r of the labels in mm [default: the task's].
        #[arg(long)]
        r_max_mm: Option<f32>,
        /// Output folder (not needed with --print-config).
        #[arg(long, required_unless_present = "print_config")]
        out: Option<PathBuf>,
        /// Print the resolved configuration as TOML and exit.
        #[arg(long)]
        print_config: bool,
    },
    /// Validate a dataset and list every problem; exits non-zero if there is any.
    Check {
        /// The dataset folder.
        dir: PathBuf,
    },
    /// Join datasets of the same task, camera and format (cell sessions, renders of several
    /// seeds) into one new folder: files copied under `p0/`, `p1/`, ..., every scene keeping
    /// its labels and its split.
    Merge {
        /// The new dataset's folder (must not exist, or be empty).
        #[arg(long)]
        out: PathBuf,
        /// The datasets to join, in order (at least two).
        #[arg(required = true, num_args = 2..)]
        sources: Vec<PathBuf>,
    },
    /// Record a dataset for the Rerun viewer: each scene's colour and depth, its label drawn
    /// on the image (the hole where the task's nominal camera mount projects it, the tip, the
    /// offset between them), its split and camera (needs the `rerun` feature).
    View {
        /// The dataset folder.
        dir: PathBuf,
        /// The recording to write [default: `<DIR's name>.rrd` in the current folder].
        #[arg(long)]
        record: Option<PathBuf>,
        /// Stream to a running Rerun viewer as well [default address:
        /// `rerun+http://127.0.0.1:9876/proxy`].
        #[arg(long, num_args = 0..=1, default_missing_value = "rerun+http://127.0.0.1:9876/proxy")]
        viewer: Option<String>,
        /// Only the scenes of this split.
        #[arg(long, value_enum)]
        split: Option<data::Split>,
        /// First scene (row of `samples.csv`, after the split filter).
        #[arg(long, default_value_t = 0)]
        first: usize,
        /// Scenes to record (a 640x480 scene is about 1.5 MB of recording).
        #[arg(long, default_value_t = 200)]
        count: usize,
    },
}

#[cfg(feature = "rerun")]
mod view;

fn main() -> Result<()> {
    match Cli::parse().cmd {
        Cmd::Synth {
            config,
            task,
            camera,
            background,
            n,
            seed,
            width,
            height,
            peg_diameter_mm,
            hole_diameter_mm,
            r_min_mm,
            r_max_mm,
            out,
            print_config,
        } => {
            let mut cfg = match (&config, task) {
                (Some(path), _) => {
                    let text = std::fs::read_to_string(path)
                        .with_context(|| format!("reading {}", path.display()))?;
                    let mut cfg = SynthConfig::from_toml_str(&text, path)?;
                    if let Some(t) = task
                        && t != cfg.task
                    {
                        let keep = cfg.clone();
                        cfg = SynthConfig::for_task(t, keep.camera);
                        cfg.background = keep.background;
                        cfg.n = keep.n;
                        cfg.seed = keep.seed;
                    }
                    cfg
                }
                (None, Some(t)) => SynthConfig::for_task(t, camera.unwrap_or(CameraKind::Stereo)),
                (None, None) => bail!("give --task or --config"),
            };
            if let Some(c) = camera {
                cfg.camera = c;
            }
            if let Some(b) = background {
                cfg.background = b;
            }
            if let Some(v) = n {
                cfg.n = v;
            }
            if let Some(v) = seed {
                cfg.seed = v;
            }
            if let Some(v) = width {
                cfg.width = v;
            }
            if let Some(v) = height {
                cfg.height = v;
            }
            if let Some(d) = peg_diameter_mm {
                cfg.peg_diameter_mm = d;
            }
            if let Some(d) = hole_diameter_mm {
                cfg.hole_diameter_mm = d;
            }
            if r_min_mm.is_some() {
                cfg.r_min_mm = r_min_mm;
            }
            if r_max_mm.is_some() {
                cfg.r_max_mm = r_max_mm;
            }
            if print_config {
                print!("{}", toml::to_string(&cfg)?);
                return Ok(());
            }
            let Some(out) = out else {
                bail!("--out is required")
            };
            let bar = ProgressBar::new(cfg.n as u64);
            bar.set_style(
                ProgressStyle::with_template(
                    "{elapsed_precise} [{bar:40}] {pos}/{len} scenes ({per_sec}, eta {eta})",
                )?
                .progress_chars("=> "),
            );
            let t0 = Instant::now();
            let ds = write_synthetic(&cfg, &out, &|done, _| bar.set_position(done as u64))
                .with_context(|| format!("writing {}", out.display()))?;
            bar.finish();
            eprintln!(
                "wrote {} scenes to {} in {:.1} s",
                ds.samples().len(),
                out.display(),
                t0.elapsed().as_secs_f64()
            );
            Ok(())
        }
        Cmd::Check { dir } => {
            let problems = check(&dir);
            if problems.is_empty() {
                println!("{}: ok", dir.display());
                return Ok(());
            }
            for p in &problems {
                println!("{p}");
            }
            bail!("{}: {} problem(s)", dir.display(), problems.len())
        }
        Cmd::View {
            dir,
            record,
            viewer,
            split,
            first,
            count,
        } => {
            let record = match record {
                Some(r) => r,
                None => {
                    let name = dir.file_name().with_context(|| {
                        format!(
                            "{}: no folder name to name the recording after; give --record",
                            dir.display()
                        )
                    })?;
                    PathBuf::from(format!("{}.rrd", name.to_string_lossy()))
                }
            };
            #[cfg(feature = "rerun")]
            {
                let options = view::Options {
                    split,
                    first,
                    count,
                    viewer,
                };
                view::record(&dir, &record, &options)
            }
            #[cfg(not(feature = "rerun"))]
            {
                let _ = (viewer, split, first, count);
                bail!(
                    "data view {}: this `data` was built without recordings; build it with the \
                     `rerun` feature: cargo run --release -p data --features rerun -- view {} --record {}",
                    dir.display(),
                    dir.display(),
                    record.display()
                )
            }
        }
        Cmd::Merge { out, sources } => {
            let refs: Vec<&std::path::Path> = sources.iter().map(PathBuf::as_path).collect();
            let report = merge(&refs, &out)?;
            for (k, (n, dir)) in report.scenes.iter().zip(&sources).enumerate() {
                eprintln!("p{k}: {n} scenes from {}", dir.display());
            }
            let [train, val, test] = report.splits;
            eprintln!(
                "wrote {} scenes to {} (train {train}, val {val}, test {test})",
                train + val + test,
                out.display()
            );
            Ok(())
        }
    }
}
