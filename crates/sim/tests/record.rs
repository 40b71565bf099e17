//! `trials --record` (feature `rerun`): a recording of blind trials in the simulated cell, read
//! back with the SDK's decoder, holds each trial's every control cycle, its phases and the
//! simulator's truth.
#![cfg(feature = "rerun")]
#![allow(clippy::unwrap_used, clippy::expect_used)]

use std::process::Command;

#[test]
fn trials_record_every_cycle_of_every_trial() {
    let dir = tempfile::tempdir().unwrap();
    let rrd = dir.path().join("t.rrd");
    let out = Command::new(env!("CARGO_BIN_EXE_trials"))
        .current_dir(concat!(env!("CARGO_MANIFEST_DIR"), "/../.."))
        .args([
            "--case",
            "8/10",
            "--trials",
            "2",
            "--vision",
            "off",
            "--no-wide-off",
        ])
        .arg("--record")
        .arg(&rrd)
        .output()
        .unwrap();
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert!(out.status.success(), "{stderr}");
    let c = recording::read(&rrd).unwrap();
    assert_eq!(c.application.as_deref(), Some("pih_trials"));
    for seed in [1, 2] {
        let p = format!("trial/no_vision/{seed}");
        let cycles = c.rows(&format!("{p}/world/tcp"));
        assert!(cycles > 100, "{p}: {cycles} cycles");
        // The wrench's one row per cycle and its static row naming the lines.
        assert_eq!(c.rows(&format!("{p}/wrench/force_n")), cycles + 1, "{p}");
        for e in ["gate_run", "phase_index", "truth/r_mm", "world/true_hole"] {
            assert_eq!(c.rows(&format!("{p}/{e}")), cycles, "{p}/{e}");
        }
        // Its start, at least the approach's end, and its outcome.
        assert!(c.rows(&format!("{p}/phase")) >= 3, "{p}");
        assert_eq!(c.rows(&format!("{p}/world/hole")), 1);
        // Blind: no camera, no estimates.
        assert_eq!(c.under(&format!("{p}/camera")).count(), 0);
        assert_eq!(c.under(&format!("{p}/estimate")).count(), 0);
    }
}
