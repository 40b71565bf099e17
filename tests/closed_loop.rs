#![allow(clippy::unwrap_used, clippy::expect_used)]
//! The closed loop.
//!
//! * Full stack: a tiny estimator trained here sees the simulated cell's wrist camera — which
//!   renders the simulated robot's state with one scene per trial, never the label — and
//!   `control` inserts the peg over RTDE in the lock-step simulated UR5e; the trials report
//!   what happened (estimates, failures, fresh-estimate coverage, what started the insertion)
//!   and the gate uses the run's threshold; the estimates, compared with the simulator's
//!   truth at each frame, beat the best constant guess on the same frames (a constant or
//!   blind estimator cannot).
//! * A *noisy oracle* (not vision: the truth plus Gaussian errors, no camera, no network)
//!   against no estimate on the same radial range, in the in-process contact simulation with
//!   errors that are *correlated over a trial* (a per-trial bias as large as the
//!   frame-to-frame noise), over enough trials that the Wilson 95 % intervals separate: what
//!   the controller makes of estimates of that quality.

mod common;

use common::Tiny;
use pih::control::ControlConfig;
use pih::infer::{Engine, Estimator};
use pih::model::Backend;
use pih::sim::trials::{InsertTrigger, TrialSettings, run_trials, wilson_95};
use pih::sim::{CameraSettings, TrialCase, evaluation_seeds, run_episode};
use pih::ur::rtde::StreamMode;

fn case_config(case: &str) -> ControlConfig {
    let path = std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join(TrialCase::control_file(case));
    ControlConfig::load(&path).unwrap()
}

#[test]
fn full_stack_trials_see_the_robot_and_say_what_happened() {
    let dir = tempfile::tempdir().unwrap();
    let summary = Tiny {
        name: "loop",
        seed: 1,
        task: "classic_pih",
        camera: None,
        scenes: 240,
        synth_seed: 4,
        variant: "late",
        epochs: 6,
        batch_size: 16,
        lr: 3e-3,
        patches: 2,
    }
    .train(dir.path());
    let mut estimator =
        Estimator::from_run_with(&summary.dir, Engine::Burn(Backend::Flex)).unwrap();
    let run_threshold = f64::from(estimator.manifest().in_threshold_mm);
    let case = TrialCase::named("8/10").unwrap();
    let config = case_config("8/10");
    assert_eq!(
        config.insertion.in_threshold_mm, None,
        "the case config defers to the run"
    );
    let settings = TrialSettings {
        n: 6,
        first_seed: 11,
        wide_range: false,
        mode: StreamMode::LockStep,
        camera: CameraSettings::default(),
        realistic: true,
    };
    let mut log = |t: &pih::sim::trials::TrialResult| eprintln!("trial {t:?}");
    let result = run_trials(&case, &config, &settings, Some(&mut estimator), &mut log).unwrap();
    assert_eq!(result.trials.len(), 6);
    assert_eq!(result.in_threshold_mm, Some(run_threshold));
    assert_eq!(result.camera, "nominal");
    // The camera and the network, not a constant: against the truth of the frames the robot
    // saw, the estimates beat the best constant guess on those very frames.
    let v = result
        .vision_errors
        .expect("vision trials compare with the truth");
    eprintln!("vision against the truth: {v:?}");
    assert_eq!(v.frames, result.estimates, "every estimate compared");
    assert!(
        v.angle_mae_deg < 0.9 * v.constant_angle_mae_deg,
        "angle {:.1} deg vs the best constant's {:.1} deg",
        v.angle_mae_deg,
        v.constant_angle_mae_deg
    );
    for t in &result.trials {
        assert!(t.estimates > 10, "{t:?}");
        assert_eq!(t.estimator_failures, 0, "{t:?}");
        assert!(t.peak_force_n.is_finite());
        // The camera (30 Hz, estimator inline) covers the search; a trial without one is a
        // peg that went in on the way down.
        if t.fresh_search_fraction.is_finite() {
            assert!(t.fresh_search_fraction > 0.5, "{t:?}");
        } else {
            assert_eq!(t.insert_trigger, InsertTrigger::FellIn, "{t:?}");
        }
        if t.success {
            assert_ne!(t.insert_trigger, InsertTrigger::Never, "{t:?}");
        }
    }
    assert_eq!(
        result.gate_inserts + result.fell_in_inserts,
        result
            .trials
            .iter()
            .filter(|t| t.insert_trigger != InsertTrigger::Never)
            .count()
    );
    // A shifted camera is reported as such.
    let shifted = TrialSettings {
        n: 1,
        camera: CameraSettings {
            hand_eye_error_mm: 2.0,
            ..CameraSettings::default()
        },
        ..settings
    };
    let r = run_trials(&case, &config, &shifted, Some(&mut estimator), &mut |_| {}).unwrap();
    assert_eq!(r.camera, "hand-eye 2 mm 0°");
}

#[test]
fn a_noisy_oracle_beats_no_estimate_on_the_same_range_with_correlated_errors() {
    let case = TrialCase::named("8/10").unwrap();
    let config = case_config("8/10");
    // The wide (with-vision) range for both arms, 1.5–10 mm.
    let mut task = case.task(true);
    let deg = 1f64.to_radians();
    // Per frame 15° and 0.6 mm; per trial another 15° and 0.3 mm that do not average out —
    // worse than the thesis's 6° test-split MAE, as a camera off its generator would be.
    task.estimates.alpha_noise_rad = 15.0 * deg;
    task.estimates.alpha_bias_rad = 15.0 * deg;
    task.estimates.r_noise_mm = 0.6;
    task.estimates.r_bias_mm = 0.3;
    task.estimates.dropout_probability = 0.1;
    let n = 150;
    let seeds = evaluation_seeds(7, n);
    let count = |vision: bool| {
        seeds
            .iter()
            .filter(|&&s| run_episode(&config, &task, s, vision).unwrap().success)
            .count()
    };
    let (with, without) = (count(true), count(false));
    let (w, wo) = (wilson_95(with, n as usize), wilson_95(without, n as usize));
    eprintln!(
        "noisy oracle {with}/{n} [{:.2}, {:.2}], no estimate {without}/{n} [{:.2}, {:.2}]",
        w.0, w.1, wo.0, wo.1
    );
    // The intervals do not overlap: the oracle's lower bound above no estimate's upper bound.
    assert!(w.0 > wo.1, "noisy oracle {w:?} vs no estimate {wo:?}");
}
