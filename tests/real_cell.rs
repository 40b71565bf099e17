#![allow(clippy::unwrap_used, clippy::expect_used)]
//! The real-cell path of docs/guide/real-cell.md, end to end against the simulated cell
//! and at tiny sizes: teach the hole by search → collect a labelled dataset with the robot
//! (each label checked against the simulator's truth at its frame) → train on it →
//! closed-loop trials with that model.

mod common;

use std::time::Duration;

use common::Tiny;
use pih::camera::{CellCamera, FrameSource};
use pih::cell::collect::CollectSettings;
use pih::control::ControlConfig;
use pih::data::{CameraKind, Dataset, Task};
use pih::infer::{Engine, Estimator};
use pih::model::Backend;
use pih::sim::trials::{TrialSettings, run_trials};
use pih::sim::{CameraSettings, CellOptions, CellServer, TrialCase};
use pih::ur::UrRobot;
use pih::ur::rtde::StreamMode;

#[test]
fn teach_collect_train_and_insert_on_the_simulated_cell() {
    let case = TrialCase::named("8/10").unwrap();
    let root = std::path::Path::new(env!("CARGO_MANIFEST_DIR"));
    let config = ControlConfig::load(&root.join(TrialCase::control_file("8/10"))).unwrap();
    let cell = CellServer::start(CellOptions {
        tcp_noise_m: 2e-5,
        seed: 21,
        ..CellOptions::ephemeral(case.clone(), StreamMode::LockStep)
    })
    .unwrap();
    let a = *cell.addresses();
    // No keep-alive on a lock-step cell: it steps on the routine's commands alone, so the run
    // is the same whatever the machine's load.
    let options = pih::ur::UrOptions {
        keepalive: None,
        ..pih::ur::UrOptions::with_timeout(Duration::from_secs(10))
    };
    let mut robot = UrRobot::connect_with(&a.robot(), options).unwrap();
    let report = pih::cell::teach_by_search(&mut robot, &config, 0.03, None).unwrap();
    let poses = pih::cell::teach::pose_file(&report.base_from_hole, None);

    let dir = tempfile::tempdir().unwrap();
    let data_dir = dir.path().join("collected");
    let camera = a.camera.to_string();
    let mut worst_label_mm = 0f64;
    let summary = pih::cell::collect(
        &mut robot,
        move || {
            Ok(Box::new(CellCamera::connect(
                &camera,
                None,
                None,
                Duration::from_secs(10),
            )?) as Box<dyn FrameSource>)
        },
        &poses,
        &data_dir,
        &CollectSettings::new(Task::ClassicPih, CameraKind::Stereo, 60),
        None,
        &mut |scene| {
            // The lock-step cell has not moved since the frame: its truth is the frame's.
            let tip = cell.status().lock().unwrap().trial.unwrap().tip_mm;
            let (a, r) = (
                f64::from(scene.sample.alpha_deg).to_radians(),
                f64::from(scene.sample.r_mm),
            );
            let off = (r * a.cos() - tip[0]).hypot(r * a.sin() - tip[1]);
            worst_label_mm = worst_label_mm.max(off);
        },
    )
    .unwrap();
    // Every label is where the peg really was (to the taught hole's error and the TCP noise).
    eprintln!("labels against the simulator's truth: worst {worst_label_mm:.3} mm");
    assert!(
        worst_label_mm < 0.3,
        "a label {worst_label_mm:.3} mm off the truth"
    );
    assert_eq!(summary.rows, 60);
    let dataset = Dataset::open(&data_dir).unwrap();
    assert_eq!(dataset.meta().in_threshold_mm, 1.0, "8/10: R_hole - R_peg");

    let run = Tiny {
        name: "collected",
        seed: 2,
        task: "classic_pih",
        camera: None,
        scenes: 0,
        synth_seed: 0,
        variant: "late",
        epochs: 2,
        batch_size: 16,
        lr: 3e-3,
        patches: 2,
    }
    .train_with(dir.path(), Some(&data_dir));
    let mut estimator = Estimator::from_run_with(&run.dir, Engine::Burn(Backend::Flex)).unwrap();
    assert_eq!(estimator.manifest().in_threshold_mm, 1.0);
    // On the scene it collected on (as the robot would be: one cell).
    let settings = TrialSettings {
        n: 3,
        first_seed: 40,
        wide_range: false,
        mode: StreamMode::LockStep,
        camera: CameraSettings {
            scene_of: Some(21),
            ..CameraSettings::default()
        },
        realistic: true,
    };
    let trials = run_trials(&case, &config, &settings, Some(&mut estimator), &mut |_| {}).unwrap();
    assert_eq!(trials.trials.len(), 3);
    assert_eq!(trials.in_threshold_mm, Some(1.0));
    for t in &trials.trials {
        assert!(t.estimates > 10 && t.estimator_failures == 0, "{t:?}");
    }
    // Every estimate of the trials was compared with the simulator's truth at its frame. (A
    // model of 200 collected scenes at 32x32 does not yet beat a constant guess; that the
    // camera and the network do is `tests/closed_loop.rs`'s check, on synthetic training.)
    let v = trials
        .vision_errors
        .expect("vision trials compare with the truth");
    eprintln!("vision against the truth: {v:?}");
    assert_eq!(v.frames, trials.estimates);
    assert!(
        v.angle_mae_deg.is_finite() && v.radius_mae_mm.is_finite(),
        "{v:?}"
    );
}
