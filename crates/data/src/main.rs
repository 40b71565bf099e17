//! `data`: write a synthetic dataset, or check one.
//!
//! ```text
//! data synth --task medical_pipe --camera stereo --background flat --n 2500 --seed 0 --out DIR
//! data check DIR
//! ```

use anyhow::{Context, Result, bail};
use clap::{Parser, Subcommand};
use data::{Background, CameraKind, SynthConfig, Task, check, write_synthetic};
use indicatif::{ProgressBar, ProgressStyle};
use std::path::PathBuf;
use std::time::Instant;

#[derive(Parser)]
#[command(name = "data", about = "pih RGB-D datasets: synthesise and check")]
struct Cli {
    #[command(subcommand)]
    cmd: Cmd,
}

#[derive(Subcommand)]
enum Cmd {
    /// Render a labelled synthetic dataset of the robotic cell.
    Synth {
        /// The insertion task.
        #[arg(long, value_enum)]
        task: Task,
        /// The simulated depth camera.
        #[arg(long, value_enum, default_value = "stereo")]
        camera: CameraKind,
        /// The background.
        #[arg(long, value_enum, default_value = "flat")]
        background: Background,
        /// Number of scenes.
        #[arg(long, default_value_t = 2500)]
        n: usize,
        /// Seed; scene i depends only on (seed, i).
        #[arg(long, default_value_t = 0)]
        seed: u64,
        /// Image width in pixels.
        #[arg(long, default_value_t = 320)]
        width: u32,
        /// Image height in pixels.
        #[arg(long, default_value_t = 240)]
        height: u32,
        /// Peg diameter in mm (default: the task's).
        #[arg(long)]
        peg_diameter_mm: Option<f32>,
        /// Hole diameter in mm (default: the task's).
        #[arg(long)]
        hole_diameter_mm: Option<f32>,
        /// Smallest r of the labels in mm (default: the task's).
        #[arg(long)]
        r_min_mm: Option<f32>,
        /// Largest r of the labels in mm (default: the task's).
        #[arg(long)]
        r_max_mm: Option<f32>,
        /// Output folder.
        #[arg(long)]
        out: PathBuf,
        /// Print the resolved configuration as TOML and exit.
        #[arg(long)]
        print_config: bool,
    },
    /// Validate a dataset and list every problem; exits non-zero if there is any.
    Check {
        /// The dataset folder.
        dir: PathBuf,
    },
}

fn main() -> Result<()> {
    match Cli::parse().cmd {
        Cmd::Synth {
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
            let mut cfg = SynthConfig::for_task(task, camera);
            cfg.background = background;
            cfg.n = n;
            cfg.seed = seed;
            cfg.width = width;
            cfg.height = height;
            if let Some(d) = peg_diameter_mm {
                cfg.peg_diameter_mm = d;
            }
            if let Some(d) = hole_diameter_mm {
                cfg.hole_diameter_mm = d;
            }
            cfg.r_min_mm = r_min_mm;
            cfg.r_max_mm = r_max_mm;
            if print_config {
                print!("{}", toml::to_string(&cfg)?);
                return Ok(());
            }
            let bar = ProgressBar::new(n as u64);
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
    }
}
