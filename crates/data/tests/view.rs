//! `data view` (feature `rerun`): a dataset recorded for the Rerun viewer, read back with the
//! SDK's decoder, holds every recorded scene with its label drawn.
#![cfg(feature = "rerun")]
#![allow(clippy::expect_used, clippy::unwrap_used)]

use std::process::Command;

#[test]
fn view_records_each_scene_with_its_label_and_split() {
    let dir = tempfile::tempdir().expect("tmp");
    let ds = dir.path().join("ds");
    let synth = Command::new(env!("CARGO_BIN_EXE_data"))
        .args(["synth", "--task", "classic_pih", "--n", "6", "--seed", "3"])
        .args(["--width", "64", "--height", "48", "--out"])
        .arg(&ds)
        .output()
        .unwrap();
    assert!(
        synth.status.success(),
        "{}",
        String::from_utf8_lossy(&synth.stderr)
    );
    let rrd = dir.path().join("ds.rrd");
    let view = Command::new(env!("CARGO_BIN_EXE_data"))
        .arg("view")
        .arg(&ds)
        .arg("--record")
        .arg(&rrd)
        .args(["--first", "1", "--count", "4"])
        .output()
        .unwrap();
    assert!(
        view.status.success(),
        "{}",
        String::from_utf8_lossy(&view.stderr)
    );
    let c = recording::read(&rrd).unwrap();
    assert_eq!(c.application.as_deref(), Some("pih_data_view"));
    for entity in [
        "dataset/rgb",
        "dataset/depth",
        "dataset/rgb/hole",
        "dataset/rgb/tip",
        "dataset/rgb/offset",
        "dataset/label/alpha_deg",
        "dataset/label/r_mm",
        "dataset/scene",
    ] {
        assert_eq!(c.rows(entity), 4, "{entity}: {:?}", c.entities.get(entity));
    }
    // No window without a run.
    assert_eq!(c.rows("dataset/rgb/window"), 0);

    // A split with no scenes in range is an error that says so, and writes nothing.
    let none = Command::new(env!("CARGO_BIN_EXE_data"))
        .arg("view")
        .arg(&ds)
        .arg("--record")
        .arg(dir.path().join("none.rrd"))
        .args(["--first", "100"])
        .output()
        .unwrap();
    assert!(!none.status.success());
    assert!(String::from_utf8_lossy(&none.stderr).contains("no scenes to record"));
    assert!(!dir.path().join("none.rrd").exists());
}
