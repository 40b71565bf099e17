//! `cargo run --release -p infer`: run a trained model on a stream of RGB-D frames and print
//! one JSON line per frame (estimate, ground truth when known, latency); `--tcp ADDR` also
//! serves the lines to subscribers (the controller).
//!
//! With no arguments: the most recent run in `runs/`, against live scenes of the synthetic
//! cell camera for the run's task, with a running summary on stderr.

use std::path::PathBuf;

use anyhow::{Context, Result};
use clap::{Parser, ValueEnum};
use data::{CameraKind, SynthConfig};
use infer::native::Kernel;
use infer::{
    CellCamera, DatasetReplay, Engine, Estimator, FrameSource, InsertGate, Publisher,
    SyntheticCamera,
};
use model::Backend;

/// Which engine runs the network.
#[derive(Debug, Clone, Copy, PartialEq, Eq, ValueEnum)]
enum EngineArg {
    /// The native engine on the CPU's fastest kernel (AMX, AVX-512, AVX2), else Burn on
    /// `--backend`.
    Auto,
    /// The training-time Burn model on `--backend`.
    Burn,
    /// The native engine on `--kernel` (default: the CPU's fastest).
    Native,
}

#[derive(Parser, Debug)]
#[command(
    name = "infer",
    version,
    about = "Estimate the peg's position relative to the hole"
)]
struct Cli {
    /// Print this CPU, which native kernels run on it and why the others are refused, then
    /// exit.
    #[arg(long)]
    kernels: bool,
    /// Run directory written by `train` (default: the most recent one in `runs/`).
    #[arg(long)]
    run: Option<PathBuf>,
    /// Engine for the network.
    #[arg(long, value_enum, default_value_t = EngineArg::Auto)]
    engine: EngineArg,
    /// Burn backend (for `--engine burn`, and `auto` on a CPU without AVX2).
    #[arg(long, value_enum, default_value_t = Backend::Flex)]
    backend: Backend,
    /// Kernel of the native engine: amx-bf16, avx512-f32, avx2-f32, f32 (portable loops) or
    /// avx2-int8 (needs the run calibrated: `--calibrate`). Implies `--engine native`.
    #[arg(long)]
    kernel: Option<Kernel>,
    /// Replay this dataset folder instead of the synthetic cell camera.
    #[arg(long)]
    dataset: Option<PathBuf>,
    /// Replay only this split of `--dataset`.
    #[arg(long, value_enum, requires = "dataset")]
    split: Option<data::Split>,
    /// Measure the int8 kernel's activation ranges on the frames (default 256; use frames
    /// like the training data, e.g. `--dataset DATA --split train`), write RUN/int8.json
    /// and exit.
    #[arg(long)]
    calibrate: bool,
    /// Read frames from a RealSense camera (build with `--features realsense`).
    #[arg(long, conflicts_with = "dataset")]
    realsense: bool,
    /// Read frames from a simulated cell's wrist camera on this port of `--host` (`sim-cell`
    /// serves it on 30010).
    #[arg(long, conflicts_with_all = ["dataset", "realsense"])]
    camera_port: Option<u16>,
    /// The cell's host, for `--camera-port`.
    #[arg(long, default_value = "127.0.0.1")]
    host: String,
    /// Camera of the synthetic cell.
    #[arg(long, value_enum, default_value_t = CameraKind::Stereo)]
    camera: CameraKind,
    /// Number of frames (default: 100 synthetic, or the whole dataset).
    #[arg(long)]
    frames: Option<usize>,
    /// Deliver frames at this rate, frames/s (default: as fast as they are estimated).
    #[arg(long)]
    rate: Option<f64>,
    /// Seed of the synthetic scenes (pick one the model was not trained on).
    #[arg(long, default_value_t = 1000)]
    seed: u64,
    /// Also serve the JSON lines over TCP on this address (e.g. 127.0.0.1:7878).
    #[arg(long)]
    tcp: Option<String>,
    /// Time each step of every frame (the preprocessing, each convolution of the native
    /// engine, the pools) and print their medians on stderr at the end: where the time goes
    /// on this CPU.
    #[arg(long)]
    profile: bool,
}

fn main() -> Result<()> {
    // The library reports progress through `log`; RUST_LOG=warn quietens it.
    env_logger::Builder::from_env(env_logger::Env::default().default_filter_or("info"))
        .format(|f, record| {
            use std::io::Write;
            writeln!(f, "{}", record.args())
        })
        .target(env_logger::Target::Stderr)
        .init();
    let cli = Cli::parse();
    if cli.kernels {
        println!("CPU: {}", infer::native::CpuInfo::detect());
        let all = Kernel::ALL.into_iter().chain([Kernel::Avx2Int8]);
        for k in all {
            match k.refusal() {
                None => println!("  {:<11} runs here", k.name()),
                Some(why) => println!("  {:<11} refused here: {why}", k.name()),
            }
        }
        let auto = Engine::auto();
        println!("Engine::auto(): {auto}");
        return Ok(());
    }
    let run = match cli.run.clone() {
        Some(run) => run,
        None => rundir::latest_run(&PathBuf::from("runs"))?,
    };
    let engine = match (cli.engine, cli.kernel) {
        (EngineArg::Burn, Some(_)) => anyhow::bail!("--kernel is for the native engine"),
        (_, Some(kernel)) => Engine::Native(kernel),
        (EngineArg::Auto, None) => match Engine::auto() {
            Engine::Burn(_) => Engine::Burn(cli.backend),
            native => native,
        },
        (EngineArg::Burn, None) => Engine::Burn(cli.backend),
        (EngineArg::Native, None) => Engine::Native(Kernel::best()),
    };
    if cli.calibrate {
        let manifest = rundir::RunDir::at(&run).manifest()?;
        let frames = cli.frames.unwrap_or(256);
        let mut source = open_source(&cli, &manifest, Some(frames))?;
        eprintln!(
            "infer: calibrating {} for int8 on {}",
            run.display(),
            source.describe()
        );
        let calibration = Estimator::calibrate(&run, source.as_mut(), frames)?;
        eprintln!(
            "infer: wrote {} ({} convolutions, {} frames)",
            run.join(infer::CALIBRATION_FILE).display(),
            calibration.input_max.len(),
            calibration.frames
        );
        return Ok(());
    }
    let mut estimator = Estimator::from_run_with(&run, engine)
        .with_context(|| format!("loading {}", run.display()))?
        .with_profile(cli.profile);
    let manifest = estimator.manifest().clone();
    if let Some(check) = estimator.self_check() {
        match &check.failure {
            None => eprintln!(
                "infer: self-check: {} agrees with the portable path on a check frame \
                 (max |diff| {:.1e}, tolerance {:.0e} x {:.2})",
                check.kernel.name(),
                check.max_diff,
                check.tolerance,
                check.scale
            ),
            Some(why) => eprintln!(
                "infer: self-check: {} failed on this CPU: {why}; running {} instead",
                check.kernel.name(),
                estimator.engine()
            ),
        }
    }
    let engine = estimator.engine();
    let mut gate = InsertGate::new(manifest.eval.gate);
    let mut source = open_source(&cli, &manifest, cli.frames)?;
    let publisher = match &cli.tcp {
        Some(addr) => Some(Publisher::bind(addr)?),
        None => None,
    };
    eprintln!(
        "infer: {} ({}, task {:?}) on {engine}, frames from {}{}",
        run.display(),
        manifest.model.variant,
        manifest.task,
        source.describe(),
        publisher
            .as_ref()
            .map(|p| format!(", serving on tcp://{}", p.local_addr()))
            .unwrap_or_default()
    );

    let summary = infer::stream::run(
        &mut estimator,
        source.as_mut(),
        &mut gate,
        &mut std::io::stdout().lock(),
        publisher.as_ref(),
        true,
    )?;
    eprintln!("infer: done, {summary}");
    if cli.profile {
        print_profile(&estimator.profile());
    }
    Ok(())
}

/// The per-step table of `--profile`, on stderr.
fn print_profile(steps: &[infer::StepTime]) {
    let frames = steps.first().map_or(0, |s| s.frames);
    eprintln!("infer: per step over the last {frames} frame(s), ms (p50, mean):");
    let width = steps.iter().map(|s| s.name.len()).max().unwrap_or(0);
    for s in steps {
        eprintln!(
            "  {:<width$}  {:>7.3}  {:>7.3}  {}",
            s.name, s.p50_ms, s.mean_ms, s.what
        );
    }
    let sum: f64 = steps.iter().map(|s| s.p50_ms).sum();
    eprintln!("  (sum of the p50s {sum:.2} ms; two streams side by side overlap)");
}

/// The frames: a RealSense, the simulated cell's camera, a dataset (or one split) or the
/// synthetic cell (`frames` of them, default 100).
fn open_source(
    cli: &Cli,
    manifest: &rundir::RunManifest,
    frames: Option<usize>,
) -> Result<Box<dyn FrameSource>> {
    Ok(if cli.realsense {
        realsense_source()?
    } else if let Some(port) = cli.camera_port {
        Box::new(CellCamera::connect(
            &format!("{}:{port}", cli.host),
            frames.map(|n| n as u64),
            cli.rate,
            std::time::Duration::from_secs(10),
        )?)
    } else if let Some(dir) = &cli.dataset {
        Box::new(DatasetReplay::open_split(dir, cli.split, frames, cli.rate)?)
    } else {
        let mut cfg = SynthConfig::for_task(manifest.task, cli.camera);
        cfg.seed = cli.seed;
        let frames = frames.unwrap_or(100) as u64;
        Box::new(SyntheticCamera::new(cfg, Some(frames), cli.rate)?)
    })
}

#[cfg(feature = "realsense")]
fn realsense_source() -> Result<Box<dyn FrameSource>> {
    Ok(Box::new(infer::realsense::RealSense::open(
        infer::realsense::RealSenseConfig::default(),
    )?))
}

#[cfg(not(feature = "realsense"))]
fn realsense_source() -> Result<Box<dyn FrameSource>> {
    anyhow::bail!(
        "this infer was built without the `realsense` feature: install librealsense2 and run \
         `cargo run --release -p infer --features realsense -- --realsense` (see crates/infer/src/realsense.rs)"
    )
}
