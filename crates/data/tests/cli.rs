//! The `data` binary: `synth` writes a dataset that `check` accepts; `check` lists problems
//! and exits non-zero.
#![allow(clippy::expect_used)] // test helpers outside #[test] fns

use std::process::Command;

fn data() -> Command {
    Command::new(env!("CARGO_BIN_EXE_data"))
}

#[test]
fn synth_then_check_then_break_it() {
    let dir = tempfile::tempdir().expect("tmp");
    let out = dir.path().join("ds");
    let status = data()
        .args([
            "synth",
            "--task",
            "medical_pipe",
            "--camera",
            "stereo",
            "--background",
            "cluttered",
        ])
        .args(["--n", "3", "--seed", "5", "--out"])
        .arg(&out)
        .output()
        .expect("run synth");
    assert!(
        status.status.success(),
        "{}",
        String::from_utf8_lossy(&status.stderr)
    );
    let ok = data().arg("check").arg(&out).output().expect("run check");
    assert!(ok.status.success());
    assert!(String::from_utf8_lossy(&ok.stdout).contains("ok"));

    std::fs::write(out.join("depth/s00001.png"), b"not a png").expect("corrupt");
    let csv = std::fs::read_to_string(out.join("samples.csv")).expect("csv");
    std::fs::write(
        out.join("samples.csv"),
        csv.replacen(",train", ",training", 1),
    )
    .expect("csv");
    let bad = data().arg("check").arg(&out).output().expect("run check");
    assert!(!bad.status.success());
    let listing = String::from_utf8_lossy(&bad.stdout);
    assert!(
        listing.contains("depth/s00001.png") && listing.contains("line 3"),
        "{listing}"
    );
    assert!(listing.contains("`training` is not one of"), "{listing}");

    let help = data()
        .args(["synth", "--task", "classic_pih", "--print-config"])
        .output()
        .expect("run");
    assert!(String::from_utf8_lossy(&help.stdout).contains("task = \"classic_pih\""));
    let bad_task = data()
        .args(["synth", "--task", "tennis", "--out", "x"])
        .output()
        .expect("run");
    assert!(!bad_task.status.success());
}

#[test]
fn synth_reads_a_partial_config_and_names_a_typo_by_line() {
    let dir = tempfile::tempdir().expect("tmp");
    let config = dir.path().join("bent.toml");
    std::fs::write(
        &config,
        "task = \"medical_pipe\"\nn = 2\nmax_bend_deg = 40.0\n",
    )
    .expect("write");
    // The resolved config: the given keys, the task's defaults for the rest.
    let shown = data()
        .args(["synth", "--print-config", "--config"])
        .arg(&config)
        .output()
        .expect("run");
    let text = String::from_utf8_lossy(&shown.stdout);
    assert!(
        shown.status.success(),
        "{}",
        String::from_utf8_lossy(&shown.stderr)
    );
    for line in [
        "n = 2",
        "max_bend_deg = 40.0",
        "camera = \"stereo\"",
        "peg_diameter_mm = 8.5",
    ] {
        assert!(text.lines().any(|l| l == line), "no {line:?} in\n{text}");
    }
    let out = dir.path().join("ds");
    let written = data()
        .args(["synth", "--config"])
        .arg(&config)
        .arg("--out")
        .arg(&out)
        .output()
        .expect("run");
    assert!(
        written.status.success(),
        "{}",
        String::from_utf8_lossy(&written.stderr)
    );
    let csv = std::fs::read_to_string(out.join("samples.csv")).expect("csv");
    assert_eq!(csv.lines().count(), 3, "{csv}");

    std::fs::write(&config, "task = \"medical_pipe\"\nn = 2\nmax_bend = 40.0\n").expect("write");
    let typo = data()
        .args(["synth", "--config"])
        .arg(&config)
        .arg("--out")
        .arg(dir.path().join("never"))
        .output()
        .expect("run");
    assert!(!typo.status.success());
    let stderr = String::from_utf8_lossy(&typo.stderr);
    assert!(
        stderr.contains("bent.toml:3:") && stderr.contains("unknown field `max_bend`"),
        "{stderr}"
    );
}

/// `merge` joins two datasets into one that `check` accepts; one source, or sources of
/// another camera, are refused with a message naming what is wrong.
#[test]
fn merge_joins_two_datasets_that_check_accepts() {
    let dir = tempfile::tempdir().expect("tmp");
    let synth = |name: &str, seed: &str, camera: &str| {
        let out = dir.path().join(name);
        let run = data()
            .args(["synth", "--task", "medical_pipe", "--camera", camera])
            .args([
                "--n", "3", "--seed", seed, "--width", "96", "--height", "72", "--out",
            ])
            .arg(&out)
            .output()
            .expect("run synth");
        assert!(
            run.status.success(),
            "{}",
            String::from_utf8_lossy(&run.stderr)
        );
        out
    };
    let (a, b) = (synth("a", "1", "stereo"), synth("b", "2", "stereo"));
    let merged = dir.path().join("ab");
    let run = data()
        .args(["merge", "--out"])
        .arg(&merged)
        .args([&a, &b])
        .output()
        .expect("run merge");
    assert!(
        run.status.success(),
        "{}",
        String::from_utf8_lossy(&run.stderr)
    );
    assert!(String::from_utf8_lossy(&run.stderr).contains("wrote 6 scenes"));
    let ok = data()
        .arg("check")
        .arg(&merged)
        .output()
        .expect("run check");
    assert!(
        ok.status.success(),
        "{}",
        String::from_utf8_lossy(&ok.stdout)
    );
    let csv = std::fs::read_to_string(merged.join("samples.csv")).expect("csv");
    assert_eq!(csv.lines().count(), 7, "{csv}");
    assert!(
        csv.lines()
            .skip(1)
            .all(|l| l.starts_with("p0/") || l.starts_with("p1/"))
    );

    let one = data()
        .args(["merge", "--out"])
        .arg(dir.path().join("one"))
        .arg(&a)
        .output()
        .expect("run merge");
    assert!(!one.status.success());

    let lidar = synth("c", "3", "lidar");
    let mixed = data()
        .args(["merge", "--out"])
        .arg(dir.path().join("ac"))
        .args([&a, &lidar])
        .output()
        .expect("run merge");
    assert!(!mixed.status.success());
    let stderr = String::from_utf8_lossy(&mixed.stderr);
    assert!(stderr.contains("`camera`"), "{stderr}");
}

/// Without the `rerun` feature, `data view` says how to get it instead of failing obscurely.
#[cfg(not(feature = "rerun"))]
#[test]
fn view_without_the_rerun_feature_says_how_to_build_it() {
    let dir = tempfile::tempdir().expect("tmp");
    let out = data()
        .arg("view")
        .arg(dir.path())
        .args(["--record", "x.rrd"])
        .output()
        .expect("run view");
    assert!(!out.status.success());
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(err.contains("--features rerun"), "{err}");
}
