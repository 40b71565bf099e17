//! pih inside your own robot program: load a trained run, estimate where the peg is from an
//! RGB-D frame, and let `control::run_insertion` insert it through your own [`Robot`].
//!
//! ```sh
//! cargo run --release -p train                                   # a run to load
//! cargo run --release --example embed -- runs/quickstart         # insert with it
//! ```
//!
//! Three pieces are yours on a real cell, and each is marked below:
//!
//! * [`MyArm`] implements [`Robot`]: read the arm's state at its control rate, send it the
//!   pose `control` asks for, hold, stop. Here it wraps pih's in-process simulated cell
//!   ([`SimCell`]) so that the example runs anywhere; on your cell it calls your arm's driver
//!   (pih's own UR driver is `control::ur::UrRobot`).
//! * [`MyCamera`] gives an [`RgbdFrame`]: here pih's synthetic wrist camera renders the
//!   simulated arm's state; on your cell, your camera's SDK (pih's RealSense source is
//!   `camera::RealSense`, feature `realsense`).
//! * [`CameraVision`] implements [`EstimateSource`]: a frame every 1/30 s through the
//!   [`Estimator`], handed to the controller. Inline here, for clarity; on a real cell run it
//!   on its own thread, as `insert::ThreadedVision` does, so the control loop never waits.
//!
//! The docs' walk-through of this file: `docs/guide/embedding.md`.

use std::cell::RefCell;
use std::error::Error;
use std::path::Path;
use std::rc::Rc;

use pih::control::{
    CommandKind, ControlConfig, EstimateSource, InsertionRun, Phase, Robot, RobotState,
    SafeCommand, VisionEstimate, run_insertion,
};
use pih::data::{CameraKind, RgbdFrame, SynthConfig, SyntheticCell, Task, TrialCamera};
use pih::infer::{Engine, Estimator};
use pih::sim::{SimCell, TrialCase};

/// Your arm. Here: the simulated cell, shared with the simulated camera that films it.
pub struct MyArm {
    cell: Rc<RefCell<SimCell>>,
    target: Option<nalgebra::Isometry3<f64>>,
}

impl Robot for MyArm {
    // Your driver's error type (a lost link, a protective stop).
    type Error = std::convert::Infallible;

    /// Blocks until the arm's next state sample (a UR's 500 Hz clock); here, one step.
    fn read(&mut self) -> Result<RobotState, Self::Error> {
        let reading = self.cell.borrow_mut().step(self.target.as_ref());
        Ok(RobotState {
            time_s: reading.time_s,
            world_from_tip: reading.world_from_tip,
            wrench_sensor: reading.wrench_sensor,
        })
    }

    /// Moves toward the command's pose: only `control`'s safety layer makes a
    /// [`SafeCommand`], so the motion asked for is already limited.
    fn servo(&mut self, command: &SafeCommand) -> Result<(), Self::Error> {
        self.target = match command.kind() {
            CommandKind::Stop => None,
            _ => Some(*command.world_from_tip()),
        };
        Ok(())
    }

    fn hold(&mut self) -> Result<(), Self::Error> {
        Ok(())
    }

    fn stop(&mut self) -> Result<(), Self::Error> {
        self.target = None;
        Ok(())
    }
}

/// Your camera. Here: the synthetic wrist camera of one trial, rendering the arm's state.
pub struct MyCamera {
    camera: TrialCamera,
    cell: Rc<RefCell<SimCell>>,
    frame: u64,
}

impl MyCamera {
    /// The next frame.
    pub fn capture(&mut self) -> RgbdFrame {
        self.frame += 1;
        self.camera
            .render(&self.cell.borrow().peg_state(), self.frame)
    }
}

/// Vision for the controller: a frame every `period_s` of robot time through the estimator.
pub struct CameraVision {
    camera: MyCamera,
    estimator: Estimator,
    period_s: f64,
    next_s: f64,
    latest: Option<VisionEstimate>,
    /// Estimates made.
    pub estimates: usize,
    /// Frames the estimator refused (too little depth, a wrong size).
    pub refused: usize,
}

impl EstimateSource for CameraVision {
    fn latest(&mut self, now_s: f64) -> Option<VisionEstimate> {
        if now_s >= self.next_s {
            self.next_s = now_s + self.period_s;
            let frame = self.camera.capture();
            match self.estimator.estimate(&frame) {
                Ok(e) => {
                    self.estimates += 1;
                    self.latest = Some(VisionEstimate {
                        stamp_s: now_s,
                        alpha_rad: f64::from(e.alpha_deg).to_radians(),
                        r_mm: f64::from(e.r_mm),
                        confidence: f64::from(e.confidence),
                    });
                }
                // Keep the last estimate; the controller judges its age.
                Err(_) => self.refused += 1,
            }
        }
        self.latest
    }

    /// The run's in/out threshold: the gate that starts the insertion uses it.
    fn in_threshold_mm(&self) -> Option<f64> {
        Some(f64::from(self.estimator.manifest().in_threshold_mm))
    }
}

/// What one insertion did.
#[derive(Debug)]
pub struct Outcome {
    /// The controller's account.
    pub run: InsertionRun,
    /// Estimates the controller was given.
    pub estimates: usize,
    /// Frames the estimator refused.
    pub refused: usize,
    /// The simulator's truth: the peg is in the bore.
    pub inserted: bool,
    /// The simulator's truth: how far off the hole the peg started (mm).
    pub start_offset_mm: f64,
}

/// Loads the run in `run`, builds the arm, camera and vision of a simulated cell of the run's
/// task (trial `seed`), and inserts once.
pub fn insert_once(run: &Path, seed: u64) -> Result<Outcome, Box<dyn Error>> {
    // 1. The estimator: the run's weights and preprocessing (checked against its hash), on
    //    the fastest engine this CPU runs.
    let estimator = Estimator::from_run_with(run, Engine::auto())?;
    let task = estimator.manifest().task;
    // 2. The controller's config for that task (admittance, search, gate, safety limits).
    let case_name = match task {
        Task::MedicalPipe => "medical_tube",
        Task::ClassicPih => "8/10",
        other => return Err(format!("no simulated case for a {other:?} run").into()),
    };
    let case = TrialCase::parse(case_name)?;
    let root = Path::new(env!("CARGO_MANIFEST_DIR"));
    let config = ControlConfig::load(&root.join(TrialCase::control_file(case_name)))?;
    // 3. Your arm and camera (here simulated: one trial's errors and scene from `seed`).
    let cell = Rc::new(RefCell::new(SimCell::new(&case.task(true), &config, seed)));
    let start_offset_mm = cell.borrow().truth().1 * 1e3;
    let mut look = SynthConfig::for_task(task, CameraKind::Stereo);
    if task == Task::ClassicPih {
        (look.peg_diameter_mm, look.hole_diameter_mm) = case.camera_sizes_mm;
    }
    let camera = MyCamera {
        camera: SyntheticCell::new(look)?.trial_camera(seed),
        cell: cell.clone(),
        frame: 0,
    };
    let mut arm = MyArm {
        cell: cell.clone(),
        target: None,
    };
    let mut vision = CameraVision {
        camera,
        estimator,
        period_s: 1.0 / 30.0,
        next_s: 0.0,
        latest: None,
        estimates: 0,
        refused: 0,
    };
    // 4. One insertion toward where you believe the hole is (a taught pose on a real cell).
    let hole = *cell.borrow().world_from_presumed_hole();
    let timeout_s = case.task(true).episode_timeout_s;
    let run = run_insertion(&mut arm, &config, &mut vision, &hole, timeout_s)?;
    let inserted = run.phase == Phase::Done && cell.borrow().inserted();
    Ok(Outcome {
        run,
        estimates: vision.estimates,
        refused: vision.refused,
        inserted,
        start_offset_mm,
    })
}

fn main() -> Result<(), Box<dyn Error>> {
    let mut args = std::env::args().skip(1);
    let run = args.next().unwrap_or_else(|| "runs/quickstart".into());
    let seed = match args.next() {
        Some(s) => s.parse().map_err(|e| format!("seed {s:?}: {e}"))?,
        None => 1,
    };
    let o = insert_once(Path::new(&run), seed)?;
    println!(
        "{:?} after {:.2} s ({} estimates, {} refused frames; the peg started {:.1} mm off the \
         hole); in the bore: {}",
        o.run.phase, o.run.time_s, o.estimates, o.refused, o.start_offset_mm, o.inserted
    );
    Ok(())
}
