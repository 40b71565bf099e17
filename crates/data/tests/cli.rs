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
