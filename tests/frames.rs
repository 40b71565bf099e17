#![allow(clippy::unwrap_used, clippy::expect_used)]
//! One frame convention end to end: a peg moved by a known physical offset in the robot's base
//! frame gets, from the simulated cell, the label that the training data gives the image its
//! camera sees, and the controller's visual friction for that label points at the hole. A
//! camera mounted the wrong way round, or a cell labelling in a mirrored frame, fails.

use nalgebra::{Isometry3, Matrix3, Rotation3, Translation3, UnitQuaternion, Vector3};
use pih::control::ControlConfig;
use pih::data::{CameraKind, Label, PegState, SynthConfig, SyntheticCell, Task, intrinsics_for};
use pih::frames::{self, HandEye, Mount};
use pih::sim::{ContactSim, SimTask, TaskErrors};

/// The two hole poses of the test: on a table (insertion along base −z) and the simulated
/// cell's wall (insertion along base +x).
fn holes() -> [(&'static str, Isometry3<f64>); 2] {
    let table = Isometry3::from_parts(
        Translation3::new(0.4, -0.2, 0.05),
        UnitQuaternion::from_rotation_matrix(&Rotation3::from_matrix_unchecked(Matrix3::new(
            1.0, 0.0, 0.0, //
            0.0, -1.0, 0.0, //
            0.0, 0.0, -1.0,
        ))),
    );
    [
        ("table", table),
        ("wall", SimTask::world_from_presumed_hole()),
    ]
}

/// Physical offsets in the base frame, in the plane of `hole` (3 mm: +a, +b and a diagonal,
/// where a and b are the first two base axes in that plane).
fn offsets(hole: &Isometry3<f64>) -> Vec<Vector3<f64>> {
    let n = hole.rotation * Vector3::z();
    let in_plane: Vec<Vector3<f64>> = [Vector3::x(), Vector3::y(), Vector3::z()]
        .into_iter()
        .filter(|a| a.dot(&n).abs() < 1e-9)
        .collect();
    let (a, b) = (in_plane[0], in_plane[1]);
    vec![a * 0.003, b * 0.003, (a + b) * 0.003 / 2f64.sqrt()]
}

struct Cell {
    /// The frame the cell writes labels in (the hole frame unless deliberately wrong).
    label_frame_from_hole: Isometry3<f64>,
    /// The cell camera's mount on the tool.
    hand_eye: HandEye,
}

/// Checks every offset for one hole; `Err` says which agreement broke.
fn check(hole_name: &str, base_from_hole: &Isometry3<f64>, cell: &Cell) -> Result<(), String> {
    let cfg = SynthConfig::for_task(Task::ClassicPih, CameraKind::Stereo);
    let training = SyntheticCell::new(cfg.clone()).unwrap();
    let intr = intrinsics_for(CameraKind::Stereo, cfg.width, cfg.height);
    for d in offsets(base_from_hole) {
        // The robot holds the peg aligned with the hole, on the surface (as while searching),
        // offset by d.
        let base_from_tip = Isometry3::from_parts(
            Translation3::from(base_from_hole.translation.vector + d),
            base_from_hole.rotation,
        );
        // 1. The label the cell writes.
        let (polar, height) = frames::label(
            &(base_from_hole * cell.label_frame_from_hole),
            &base_from_tip,
        );
        let label = Label {
            alpha_deg: polar.alpha_rad.to_degrees() as f32,
            r_mm: (polar.r * 1e3) as f32,
        };
        // 2. What the estimator must learn: where the training data puts the hole for it.
        let (_, hole_px_training) = training.nominal_projection(label);
        // 3. What the cell's camera sees: the hole centre through its mount, robot where it is.
        let hole_from_tool = base_from_hole.inverse() * base_from_tip;
        let c = cell
            .hand_eye
            .hole_from_camera(&hole_from_tool)
            .inverse_transform_point(&nalgebra::Point3::origin());
        let hole_px_cell = (
            intr.fx * (c.x / c.z) as f32 + intr.cx,
            intr.fy * (c.y / c.z) as f32 + intr.cy,
        );
        let px = (hole_px_cell.0 - hole_px_training.0).hypot(hole_px_cell.1 - hole_px_training.1);
        if px > 1.0 {
            return Err(format!(
                "{hole_name}, offset {d:?}: label {label:?}, height {height:.4} m: the camera sees \
                 the hole at {hole_px_cell:?}, the training data for that label at \
                 {hole_px_training:?} ({px:.1} px apart)"
            ));
        }
        // 4. The controller's visual friction for that label, in the base frame.
        let push = frames::toward_hole_in_base(base_from_hole, polar.alpha_rad);
        let toward = -d / d.norm();
        if push.dot(&toward) < 0.999 {
            return Err(format!(
                "{hole_name}, offset {d:?}: label {label:?} pushes along {push:?}, the hole is \
                 along {toward:?}"
            ));
        }
    }
    Ok(())
}

fn nominal_cell() -> Cell {
    let cfg = SynthConfig::for_task(Task::ClassicPih, CameraKind::Stereo);
    Cell {
        label_frame_from_hole: Isometry3::identity(),
        hand_eye: HandEye::from_mount(&Mount::nominal(
            f64::from(cfg.camera_distance_mm) * 1e-3,
            f64::from(cfg.camera_tilt_deg).to_radians(),
        )),
    }
}

#[test]
fn a_physical_offset_gets_one_label_one_image_and_a_push_toward_the_hole() {
    for (name, hole) in holes() {
        check(name, &hole, &nominal_cell()).unwrap();
    }
}

#[test]
fn the_simulated_cell_labels_and_renders_what_the_check_assumes() {
    // The contact simulation's truth is `frames::label` of the true tip, and the cell's trial
    // camera (no jitter) is the nominal mount and shows the hole where the check projects it.
    let config = ControlConfig::default();
    let mut task = SimTask::classic_pih();
    task.sensor_bias = [0.0; 6];
    let hole = SimTask::world_from_presumed_hole();
    let mut cfg = SynthConfig::for_task(Task::ClassicPih, CameraKind::Lidar);
    cfg.pose_jitter_deg = 0.0;
    cfg.pose_jitter_mm = 0.0;
    let camera = SyntheticCell::new(cfg).unwrap().trial_camera(1);
    let nominal = nominal_cell().hand_eye.tool_from_camera;
    let mount = camera.hand_eye().tool_from_camera;
    // (Within f32 rounding of the generator's settings.)
    assert!((mount.translation.vector - nominal.translation.vector).norm() < 1e-6);
    assert!(mount.rotation.angle_to(&nominal.rotation) < 1e-6);
    let mut looked = 0;
    for d in offsets(&hole) {
        let d = d * 3.0; // 9 mm, so the hole centre is clear of the 8 mm peg
        let lift = hole.rotation * Vector3::new(0.0, 0.0, -0.003);
        let tip = Isometry3::from_parts(
            Translation3::from(hole.translation.vector + d + lift),
            hole.rotation,
        );
        let sim = ContactSim::new(&task, &config, &hole, &TaskErrors::none(), &tip, 1);
        let (expected, _) = frames::label(&hole, &tip);
        let truth = frames::polar(&sim.true_offset_m());
        // (Compared on the circle: alpha 0 may come out as just under 2π.)
        let diff = (truth.alpha_rad - expected.alpha_rad).rem_euclid(std::f64::consts::TAU);
        assert!(diff.min(std::f64::consts::TAU - diff) < 1e-9, "{d:?}");
        assert!((truth.r - expected.r).abs() < 1e-12);
        // In the rendered depth, the hole centre's pixel looks into the hole: deeper than the
        // surface there.
        let state = PegState {
            hole_from_tool: sim.true_hole_from_tool(),
            hole_from_tip: sim.true_hole_from_true_tip(),
        };
        // Skip an offset whose hole centre is behind the peg, seen from the camera.
        let cam = (state.hole_from_tool * camera.hand_eye().tool_from_camera)
            .translation
            .vector;
        let tip_xy = state.hole_from_tip.translation.vector.xy();
        let behind = (0..=100).any(|k| {
            let p = cam * (1.0 - f64::from(k) / 100.0); // toward the hole centre
            p.z < 0.0 && (p.xy() - tip_xy).norm() < task.peg_radius_m + 5e-4
        });
        if behind {
            continue;
        }
        looked += 1;
        let frame = camera.render(&state, 0);
        let (u, v, z_surface) = camera.project(&state, &Vector3::zeros()).unwrap();
        let depth = frame.depth.as_deref().unwrap();
        let seen = f32::from(depth[v as usize * frame.width as usize + u as usize])
            * frame.depth_scale_m
            * 1e3;
        // Into the dark bore the lidar sees deep or nothing; never the surface.
        assert!(
            seen == 0.0 || seen > z_surface + 2.0,
            "{d:?}: {seen} mm at the hole, surface {z_surface}"
        );
        // And the surface 7 mm from the hole centre, on the far side from the peg, is where the
        // frames put it.
        let away = -tip_xy.normalize() * 0.007;
        let (u, v, z_far) = camera
            .project(&state, &Vector3::new(away.x, away.y, 0.0))
            .unwrap();
        let seen_far = f32::from(depth[v as usize * frame.width as usize + u as usize])
            * frame.depth_scale_m
            * 1e3;
        assert!(
            (seen_far - z_far).abs() < 1.0,
            "{d:?}: surface seen at {seen_far} mm, expected {z_far}"
        );
    }
    assert!(looked >= 2, "only {looked} offsets had the hole in view");
}

#[test]
fn a_camera_mounted_the_wrong_way_round_fails_the_check() {
    let cfg = SynthConfig::for_task(Task::ClassicPih, CameraKind::Stereo);
    let mut mount = Mount::nominal(
        f64::from(cfg.camera_distance_mm) * 1e-3,
        f64::from(cfg.camera_tilt_deg).to_radians(),
    );
    mount.side_rad = std::f64::consts::PI; // on the tool's −y side
    let cell = Cell {
        hand_eye: HandEye::from_mount(&mount),
        ..nominal_cell()
    };
    for (name, hole) in holes() {
        let err = check(name, &hole, &cell).unwrap_err();
        assert!(err.contains("px apart"), "{err}");
    }
}

#[test]
fn a_cell_labelling_in_a_mirrored_frame_fails_the_check() {
    // The old bug: labels in the renderer's z-up part frame (alpha → −alpha).
    let cell = Cell {
        label_frame_from_hole: frames::part_from_insertion().inverse(),
        ..nominal_cell()
    };
    for (name, hole) in holes() {
        let err = check(name, &hole, &cell).unwrap_err();
        assert!(err.contains("px apart") || err.contains("pushes"), "{err}");
    }
}
