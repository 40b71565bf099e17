#![allow(clippy::expect_used)] // test helpers outside #[test] fns
//! The `altcell` command: writes a dataset the data crate reads, and says what is wrong with
//! bad input.

use std::process::Command;

fn altcell(args: &[&str]) -> (bool, String, String) {
    let out = Command::new(env!("CARGO_BIN_EXE_altcell"))
        .args(args)
        .output()
        .expect("run altcell");
    (
        out.status.success(),
        String::from_utf8_lossy(&out.stdout).into_owned(),
        String::from_utf8_lossy(&out.stderr).into_owned(),
    )
}

#[test]
fn writes_a_dataset_in_the_data_crates_format() {
    let dir = tempfile::tempdir().expect("tempdir");
    let cfg = dir.path().join("synth.toml");
    std::fs::write(
        &cfg,
        "task = \"medical_pipe\"\nwidth = 96\nheight = 72\nother_sensor_fraction = 0.5\n",
    )
    .expect("write config");
    let out = dir.path().join("set");
    let (ok, stdout, stderr) = altcell(&[
        "--config",
        cfg.to_str().unwrap(),
        "--n",
        "3",
        "--seed",
        "5",
        "--out",
        out.to_str().unwrap(),
    ]);
    assert!(ok, "{stderr}");
    assert!(stdout.contains("wrote 3 scenes"), "{stdout}");
    let ds = data::Dataset::open(&out).expect("open");
    assert_eq!(ds.len(), 3);
    let meta = ds.meta();
    assert_eq!((meta.width, meta.height), (Some(96), Some(72)));
    assert!(
        meta.description
            .as_deref()
            .is_some_and(|d| d.contains("altcell"))
    );
    let frame = ds.load_frame(0).expect("frame");
    assert_eq!(frame.rgb.len(), 3 * 96 * 72);
    assert!(frame.depth.is_some_and(|d| d.iter().any(|&v| v > 0)));
}

#[test]
fn bad_input_says_what_and_where() {
    let dir = tempfile::tempdir().expect("tempdir");
    let missing = dir.path().join("nope.toml");
    let (ok, _, stderr) = altcell(&[
        "--config",
        missing.to_str().unwrap(),
        "--out",
        dir.path().join("x").to_str().unwrap(),
    ]);
    assert!(!ok);
    assert!(stderr.contains("nope.toml"), "{stderr}");
    let bad = dir.path().join("bad.toml");
    std::fs::write(&bad, "task = \"medical_pipe\"\nexposure = [1.5, 0.5]\n").expect("write");
    let (ok, _, stderr) = altcell(&[
        "--config",
        bad.to_str().unwrap(),
        "--out",
        dir.path().join("y").to_str().unwrap(),
    ]);
    assert!(!ok);
    assert!(stderr.contains("exposure"), "{stderr}");
}
