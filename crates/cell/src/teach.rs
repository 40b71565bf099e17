//! Teaching the hole pose (`base_from_hole`, `frames`' insertion frame) and the cell's pose
//! file.
//!
//! Two ways, both ending in the TCP pose with the peg in the hole:
//! - [`teach_here`]: the operator has put the peg into the hole (freedrive or jog on the
//!   pendant); the mean TCP pose, moved back out by the depth the tip is in, is the hole.
//! - [`teach_by_search`]: the operator has jogged the tip roughly above the hole; the
//!   controller's blind force-guided search (`control::run_insertion`, no vision) finds it and
//!   inserts; then the tip touches the surface beside the hole (a flat spot, past any chamfer)
//!   for its height, and the peg is centred in the bore, shallow, by touching its wall on ±x
//!   and ±y.
//!
//! Either way the pose is the TCP's, so a tool-centre-point calibration error (the real tip
//! off the TCP the robot believes in) is absorbed: a label computed later from the TCP is the
//! real tip's offset from the hole for as long as the tool keeps its orientation.

use std::path::Path;
use std::sync::Arc;
use std::sync::atomic::AtomicBool;

use control::{ControlConfig, NoVision, Phase, Robot, SafetyLimits, run_insertion};
use frames::{PoseFile, PoseRecord};
use nalgebra::{Isometry3, Translation3, Vector3};

use crate::CellError;
use crate::motion::{Mover, Settle};

/// Reads and checks a cell pose file (`base_from_hole`, optional `tool_from_camera`): a NaN
/// or a rotation that is not one is an error naming the file and the element.
pub fn read_pose_file(path: &Path) -> Result<PoseFile, CellError> {
    let text = std::fs::read_to_string(path)
        .map_err(|e| CellError::file(path, format!("cannot read the pose file: {e}")))?;
    Ok(PoseFile::from_toml_str(&text, &path.display().to_string())?)
}

/// Writes a pose file atomically (a crash leaves the old file or the new one).
pub fn write_pose_file(path: &Path, file: &PoseFile, header: &str) -> Result<(), CellError> {
    let mut text = String::new();
    for line in header.lines() {
        text.push_str("# ");
        text.push_str(line);
        text.push('\n');
    }
    text.push_str(&file.to_toml());
    data::write_atomic(path, text.as_bytes())?;
    Ok(())
}

/// The hole pose of a peg placed in the hole by hand: the mean TCP pose over `samples`
/// control periods, moved back along the tool's −z by `depth_m` (how far the tip is in the
/// hole).
pub fn teach_here<R: Robot + ?Sized>(
    robot: &mut R,
    period_s: f64,
    depth_m: f64,
    samples: usize,
) -> Result<Isometry3<f64>, CellError> {
    if !(depth_m.is_finite() && (0.0..=0.1).contains(&depth_m)) {
        return Err(CellError::Setting {
            name: "depth_mm",
            value: (depth_m * 1e3).to_string(),
            reason: "must be in [0, 100] mm".into(),
        });
    }
    let mut mover = Mover::new(robot, SafetyLimits::default(), period_s, None)?;
    let here = mover.state().world_from_tip;
    let pose = mover.mean_pose(&here, samples)?;
    Ok(pose * Translation3::new(0.0, 0.0, -depth_m))
}

/// What [`teach_by_search`] found.
#[derive(Debug, Clone, PartialEq)]
pub struct TeachReport {
    /// The hole (insertion frame) in the base frame.
    pub base_from_hole: Isometry3<f64>,
    /// Where the hole is relative to where the operator left the tip (m, rough frame:
    /// x, y lateral, z the surface's depth below the tip's start).
    pub offset_m: Vector3<f64>,
    /// The bore's free play measured while centring, wall to wall along x and y (mm): the
    /// hole's diameter minus the peg's, for a rigid peg.
    pub play_mm: [f64; 2],
    /// Robot time of the search and insertion (s).
    pub search_time_s: f64,
}

/// Force against the motion (N) that counts as touching the surface or the bore's wall: on
/// the filtered wrench (0.37 N standard deviation of the simulated UR5e noise left, as the
/// teach probes read it in free air) re-zeroed just before, with margin for the bias's
/// drift over a probe of a few seconds.
const CONTACT_FORCE_N: f64 = 3.0;
/// How far beside the hole's axis the surface is touched (m): past the bore and a chamfer
/// for every task's hole (6 mm: the 16/20 peg still overlaps the surface beyond a 10 mm
/// bore radius).
const SURFACE_SIDE_M: f64 = 0.006;
/// Farthest a centring probe goes from the bore's centre estimate (m).
const MAX_PROBE_M: f64 = 0.004;
/// How deep below the surface the tip is while centring (m): past a chamfer, and shallow so
/// that a peg tilted in the gripper touches the wall near its tip (at 2 mm a 5° tilt moves
/// the centred tip by about 0.1 mm; at the 10 mm of a full insertion it would be 0.4 mm).
const CENTRE_DEPTH_M: f64 = 0.002;

/// Finds the hole below the tip with the controller's blind search and centres the peg in
/// it (see the module docs). `above_m` is about how high the tip is above the surface
/// (within `config.insertion.surface_uncertainty_m`); the tip must be within the search's
/// reach of the hole axis (the task's radial error range, a few mm). The peg ends lifted
/// back to where it started, above the hole's centre.
pub fn teach_by_search<R: Robot + ?Sized>(
    robot: &mut R,
    config: &ControlConfig,
    above_m: f64,
    interrupt: Option<Arc<AtomicBool>>,
) -> Result<TeachReport, CellError> {
    let period_s = config.timing.period_s;
    // The F/T bias out of contact, for the centring's wall forces later.
    let free_air = Mover::new(robot, SafetyLimits::default(), period_s, interrupt.clone())?;
    let (bias, start) = (free_air.bias(), free_air.state().world_from_tip);
    let robot = free_air.into_robot();
    let rough = start * Translation3::new(0.0, 0.0, above_m);
    let timeout_s = config.insertion.approach_duration_s
        + config.insertion.search_timeout_s
        + config.insertion.insert_timeout_s
        + 10.0;
    let run = run_insertion(robot, config, &mut NoVision, &rough, timeout_s)
        .map_err(|e| CellError::Teach(format!("the search failed: {e}")))?;
    if run.phase != Phase::Done {
        let _ = robot.stop();
        return Err(CellError::Teach(format!(
            "the blind search did not insert the peg (ended in {:?}, {} after {:.2} s, {} \
             ticks, {} sample gaps: {:?}); jog the tip closer above the hole and run again",
            run.phase,
            run.last_reason.map_or("no transition", |r| r.label()),
            run.time_s,
            run.ticks,
            run.sample_gaps,
            run.last_reason,
        )));
    }
    let slow = SafetyLimits {
        max_speed_m_per_s: 0.002,
        max_accel_m_per_s2: 0.05,
        ..SafetyLimits::default()
    };
    let sensor_from_tip = config.virtual_sensor.calibration().sensor_from_tip;
    let settle = Settle::default();
    let mut mover = Mover::new(robot, slow, period_s, interrupt.clone())?;
    mover.set_bias(bias);
    let mut probe = Probe {
        sensor_from_tip,
        settle,
    };
    // Where the peg went in, in the rough frame; the rotation the tool holds.
    let inserted =
        rough.inverse_transform_point(&mover.state().world_from_tip.translation.vector.into());
    let tool_rotation = rough.rotation.inverse() * mover.state().world_from_tip.rotation;
    let at = |x: f64, y: f64, z: f64| {
        rough * Isometry3::from_parts(Translation3::new(x, y, z), tool_rotation)
    };
    // The surface: out of the bore along its axis, well clear (the surface can be up to the
    // search's uncertainty above where the insertion counted from), aside by SURFACE_SIDE_M,
    // and down until the tip touches (a flat spot past any chamfer, unlike the search's first
    // contact, which may be on the chamfer).
    let clear_z = inserted.z
        - config.insertion.insertion_depth_m
        - 2.0 * config.insertion.surface_uncertainty_m
        - 0.003;
    mover.move_to(&at(inserted.x, inserted.y, clear_z), &settle)?;
    let beside = at(inserted.x - SURFACE_SIDE_M, inserted.y, clear_z);
    mover.move_to(&beside, &settle)?;
    // Re-zero in free air: the bias taken before the search has drifted since (in the
    // simulator's UR5e model by about half a newton over ten seconds), enough to read a
    // contact where there is none.
    mover.rebias()?;
    let down = rough.rotation * Vector3::z();
    let reach = inserted.z - clear_z + 0.005;
    let touched = probe
        .until_contact(&mut mover, &beside, &down, reach)?
        .ok_or_else(|| {
            CellError::Teach(format!(
                "no surface within {:.0} mm below the tip beside the hole",
                reach * 1e3
            ))
        })?;
    let surface_m = rough.inverse_transform_point(&touched.into()).z;
    // Back into the bore, shallow, and centred by touching its wall on -x/+x, then -y/+y.
    mover.move_to(
        &at(inserted.x - SURFACE_SIDE_M, inserted.y, surface_m - 0.003),
        &settle,
    )?;
    mover.move_to(&at(inserted.x, inserted.y, surface_m - 0.003), &settle)?;
    // Over the bore, in free air: the bias for the wall probes.
    mover.rebias()?;
    let mut centre = at(inserted.x, inserted.y, surface_m + CENTRE_DEPTH_M);
    mover.move_to(&centre, &settle)?;
    let mut play_mm = [0.0; 2];
    for (axis, play) in play_mm.iter_mut().enumerate() {
        let mut ends = [0.0; 2];
        for (end, sign) in ends.iter_mut().zip([-1.0, 1.0]) {
            let mut d = Vector3::zeros();
            d[axis] = sign;
            let dir_world = rough.rotation * d;
            let p = probe
                .until_contact(&mut mover, &centre, &dir_world, MAX_PROBE_M)?
                .ok_or_else(|| {
                    CellError::Teach(format!(
                        "no wall within {} mm along {}{} of the hole frame: is the peg in the hole?",
                        MAX_PROBE_M * 1e3,
                        if sign < 0.0 { '-' } else { '+' },
                        ['x', 'y'][axis],
                    ))
                })?;
            *end = rough.inverse_transform_point(&p.into())[axis];
            mover.move_to(&centre, &settle)?;
        }
        *play = (ends[1] - ends[0]) * 1e3;
        let mut c = rough.inverse_transform_point(&centre.translation.vector.into());
        c[axis] = 0.5 * (ends[0] + ends[1]);
        centre = at(c.x, c.y, c.z);
        mover.move_to(&centre, &settle)?;
    }
    let c = rough.inverse_transform_point(&centre.translation.vector.into());
    let offset_m = Vector3::new(c.x, c.y, surface_m);
    let base_from_hole = rough * Translation3::from(offset_m);
    // Out of the hole along its axis, back to the start height.
    let out = base_from_hole * Translation3::new(0.0, 0.0, -above_m);
    let mut mover = Mover::new(
        mover.into_robot(),
        SafetyLimits::default(),
        period_s,
        interrupt,
    )?;
    mover.move_to(&out, &settle)?;
    Ok(TeachReport {
        base_from_hole,
        offset_m,
        play_mm,
        search_time_s: run.time_s,
    })
}

/// A slow guarded move that stops at the first contact.
struct Probe {
    sensor_from_tip: Isometry3<f64>,
    settle: Settle,
}

impl Probe {
    /// Moves from `from` along `dir_world` (unit, base frame) for at most `max_m` until the
    /// contact force against the motion exceeds [`CONTACT_FORCE_N`] (the mover's bias taken
    /// out of contact); returns the TCP position at contact, the arm stopped there and
    /// settled, or `None` when nothing was touched.
    fn until_contact<R: Robot + ?Sized>(
        &mut self,
        mover: &mut Mover<'_, R>,
        from: &Isometry3<f64>,
        dir_world: &Vector3<f64>,
        max_m: f64,
    ) -> Result<Option<Vector3<f64>>, CellError> {
        let goal = Isometry3::from_parts(
            Translation3::from(from.translation.vector + dir_world * max_m),
            from.rotation,
        );
        while !mover.tick(&goal)? {
            let s = *mover.state();
            let sensor_rotation =
                s.world_from_tip.rotation * self.sensor_from_tip.rotation.inverse();
            let force_world = sensor_rotation * mover.wrench_change().force_n;

            // The obstacle pushes the peg back, against the motion.
            if -force_world.dot(dir_world) > CONTACT_FORCE_N {
                let p = s.world_from_tip.translation.vector;
                let hold = Isometry3::from_parts(Translation3::from(p), from.rotation);
                mover.settle(&hold, &self.settle)?;
                return Ok(Some(p));
            }
        }
        Ok(None)
    }
}

/// The pose file of a taught hole, keeping a `tool_from_camera` already recorded in `old`.
pub fn pose_file(base_from_hole: &Isometry3<f64>, old: Option<&PoseFile>) -> PoseFile {
    PoseFile {
        base_from_hole: PoseRecord::of(base_from_hole),
        tool_from_camera: old.and_then(|f| f.tool_from_camera),
        ft_check: old.and_then(|f| f.ft_check),
    }
}
