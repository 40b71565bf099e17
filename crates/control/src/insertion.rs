//! One insertion on any [`Robot`], real or simulated: bias zeroing, the controller ticked on
//! every sample, vision estimates from any [`EstimateSource`], and loop-timing figures.

use std::time::Instant;

use nalgebra::Isometry3;

use crate::config::ControlConfig;
use crate::controller::{InsertionController, TickInput, TickOutput};
use crate::robot::{Robot, RobotState};
use crate::state_machine::{Phase, TransitionReason};
use crate::vision::{EstimateSource, VisionEstimate};
use crate::{CommandKind, ControlError, LateralSource, Wrench};

/// Readings averaged to zero the sensor bias before each insertion (0.2 s at 500 Hz).
pub const BIAS_SAMPLES: u32 = 100;

/// Errors of an insertion run: the robot's own, or the controller's (exhaustive, so a robot
/// that cannot fail, `E = Infallible`, leaves only the controller's).
#[derive(Debug, thiserror::Error)]
pub enum InsertionError<E: std::error::Error + 'static> {
    /// The robot link failed or the robot stopped.
    #[error("robot: {0}")]
    Robot(#[source] E),
    /// The controller refused its inputs.
    #[error(transparent)]
    Control(#[from] ControlError),
}

/// How an insertion run went, as the controller saw it.
#[derive(Debug, Clone, PartialEq)]
pub struct InsertionRun {
    /// Final phase (`Done`, `Failed`, or the phase at the time limit).
    pub phase: Phase,
    /// Reason of the last transition.
    pub last_reason: Option<TransitionReason>,
    /// Controller time from start to the end (s, robot clock).
    pub time_s: f64,
    /// Control cycles run.
    pub ticks: u64,
    /// Cycles whose lateral input was the visual friction.
    pub visual_ticks: u64,
    /// Cycles spent searching (in contact, moving toward the hole).
    pub search_ticks: u64,
    /// Search cycles that had a fresh vision estimate.
    pub fresh_search_ticks: u64,
    /// Why the insertion started, if it did: the vision gate
    /// ([`TransitionReason::VisionGate`]) or the peg found the hole by itself
    /// ([`TransitionReason::EnteredHole`]).
    pub insert_reason: Option<TransitionReason>,
    /// The in/out threshold the gate used (mm): the config's, else the estimate source's.
    pub in_threshold_mm: Option<f64>,
    /// Wall-clock period between consecutive samples (s), one per cycle.
    pub periods_s: Vec<f64>,
    /// Cycles whose sample came more than 1.5 periods after the previous one (robot clock):
    /// the guard picked up from the measured pose.
    pub sample_gaps: u64,
}

/// One control cycle of an insertion, as [`run_insertion_observed`] hands it to its observer:
/// what the robot reported, what the controller was given and what it commanded.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct InsertionTick {
    /// Robot time since the insertion started (s): the controller's clock.
    pub t_s: f64,
    /// The cycle's number, from 0.
    pub tick: u64,
    /// The sample the cycle read (measured TCP, raw wrench, the robot's own clock).
    pub state: RobotState,
    /// The vision estimate the controller was given, if any (fresh or not).
    pub estimate: Option<VisionEstimate>,
    /// What the controller made of it: the command, phase, transition, compensated wrench.
    pub output: TickOutput,
    /// The run of consecutive new "in" estimates toward the vision gate after this cycle.
    pub gate_run: u32,
}

/// Runs one insertion: zeroes the sensor bias over [`BIAS_SAMPLES`] samples holding still,
/// takes the in/out threshold from `config` or else from `vision`
/// ([`EstimateSource::in_threshold_mm`]), starts the controller toward `world_from_hole`, and ticks it on every sample until it
/// finishes or `timeout_s` of robot time pass. The robot holds at the end. On any error
/// (a stop reported by the robot, a robot that stops answering, a controller fault) the
/// robot is told to stop before the error is returned.
pub fn run_insertion<R: Robot + ?Sized>(
    robot: &mut R,
    config: &ControlConfig,
    vision: &mut dyn EstimateSource,
    world_from_hole: &Isometry3<f64>,
    timeout_s: f64,
) -> Result<InsertionRun, InsertionError<R::Error>> {
    run_insertion_observed(
        robot,
        config,
        vision,
        world_from_hole,
        timeout_s,
        &mut |_| {},
    )
}

/// [`run_insertion`], handing every control cycle to `on_tick` after its command is sent (for
/// recordings and plots; it runs inside the control loop, so it must return quickly).
pub fn run_insertion_observed<R: Robot + ?Sized>(
    robot: &mut R,
    config: &ControlConfig,
    vision: &mut dyn EstimateSource,
    world_from_hole: &Isometry3<f64>,
    timeout_s: f64,
    on_tick: &mut dyn FnMut(&InsertionTick),
) -> Result<InsertionRun, InsertionError<R::Error>> {
    let result = insert(robot, config, vision, world_from_hole, timeout_s, on_tick);
    if result.is_err() {
        // Best effort: the link may be what failed.
        let _ = robot.stop();
    }
    result
}

fn insert<R: Robot + ?Sized>(
    robot: &mut R,
    config: &ControlConfig,
    vision: &mut dyn EstimateSource,
    world_from_hole: &Isometry3<f64>,
    timeout_s: f64,
    on_tick: &mut dyn FnMut(&InsertionTick),
) -> Result<InsertionRun, InsertionError<R::Error>> {
    let mut config = config.clone();
    config.insertion.in_threshold_mm = config
        .insertion
        .in_threshold_mm
        .or_else(|| vision.in_threshold_mm());
    let config = &config;
    let mut controller = InsertionController::new(config)?;
    let mut sum = [0.0f64; 6];
    let mut sample = robot.read().map_err(InsertionError::Robot)?;
    for _ in 0..BIAS_SAMPLES {
        robot.hold().map_err(InsertionError::Robot)?;
        sample = robot.read().map_err(InsertionError::Robot)?;
        for (s, v) in sum.iter_mut().zip(sample.wrench_sensor.to_array()) {
            *s += v;
        }
    }
    let bias = Wrench::from_array(sum.map(|s| s / f64::from(BIAS_SAMPLES)));
    controller.zero_sensor_bias(&bias, &sample.world_from_tip)?;
    let t0 = sample.time_s;
    controller.start(0.0, &sample.world_from_tip, world_from_hole)?;
    let mut run = InsertionRun {
        phase: controller.phase(),
        last_reason: None,
        time_s: 0.0,
        ticks: 0,
        visual_ticks: 0,
        search_ticks: 0,
        fresh_search_ticks: 0,
        insert_reason: None,
        in_threshold_mm: config.insertion.in_threshold_mm,
        // One entry per tick up to the time limit, allocated once (capped: a limit of hours
        // grows the vector instead).
        periods_s: Vec::with_capacity(
            ((timeout_s / config.timing.period_s).ceil() as usize)
                .saturating_add(1)
                .min(1 << 20),
        ),
        sample_gaps: 0,
    };
    robot.hold().map_err(InsertionError::Robot)?;
    let mut last = Instant::now();
    loop {
        let sample = robot.read().map_err(InsertionError::Robot)?;
        let now = Instant::now();
        run.periods_s.push((now - last).as_secs_f64());
        last = now;
        let t = sample.time_s - t0;
        let estimate = vision.latest(t);
        let out = controller.tick(&TickInput {
            stamp_s: t,
            wrench_sensor: sample.wrench_sensor,
            world_from_tip: sample.world_from_tip,
            estimate,
        });
        let tick = run.ticks;
        run.ticks += 1;
        run.sample_gaps += u64::from(out.sample_gap);
        if matches!(out.lateral_source, LateralSource::VisualFriction { .. }) {
            run.visual_ticks += 1;
        }
        if out.phase == Phase::Search {
            run.search_ticks += 1;
            run.fresh_search_ticks += u64::from(out.fresh_estimate);
        }
        if let Some(e) = out.transition
            && e.to == Phase::Insert
        {
            run.insert_reason = Some(e.reason);
        }
        match out.command.kind() {
            CommandKind::Stop => robot.stop(),
            CommandKind::Move | CommandKind::Hold | CommandKind::Retreat => {
                robot.servo(&out.command)
            }
        }
        .map_err(InsertionError::Robot)?;
        on_tick(&InsertionTick {
            t_s: t,
            tick,
            state: sample,
            estimate,
            output: out,
            gate_run: controller.state_machine().gate_run(),
        });
        run.phase = out.phase;
        run.time_s = t;
        if out.phase.is_terminal() || t >= timeout_s {
            break;
        }
    }
    robot.hold().map_err(InsertionError::Robot)?;
    run.last_reason = controller.transitions().last().map(|e| e.reason);
    Ok(run)
}
