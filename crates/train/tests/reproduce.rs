#![allow(clippy::unwrap_used, clippy::expect_used)]
//! `train reproduce` at a tiny scale, through the binary: interrupted with SIGKILL in the
//! middle of one of its runs, resumed (the finished runs skipped, the interrupted one
//! continued from its checkpoint, the rest started), and its table and figures checked.

use std::path::Path;
use std::process::Command;
use std::time::{Duration, Instant};

/// Tiny runs (40 scenes, 32x32, width 1/8, 3 epochs) on top of the CPU scale.
const TINY: [&str; 9] = [
    "data.synth.n=40",
    "data.test_synth.n=24",
    "preprocess.input_size=32",
    "model.input_size=32",
    "model.width=0.125",
    "train.epochs=3",
    "train.batch_size=8",
    "train.patches_per_scene=2",
    "data.workers=1",
];

fn reproduce(runs: &Path, out: &Path) -> Command {
    let mut c = Command::new(env!("CARGO_BIN_EXE_train"));
    c.args(["reproduce", "6.3", "--no-progress", "--configs-dir"])
        .arg(Path::new(env!("CARGO_MANIFEST_DIR")).join("../../configs"))
        .arg("--runs-dir")
        .arg(runs)
        .arg("--out")
        .arg(out);
    for s in TINY {
        c.args(["--set", s]);
    }
    c
}

fn epochs_logged(run: &Path) -> Vec<u64> {
    std::fs::read_to_string(run.join("metrics.jsonl"))
        .unwrap()
        .lines()
        .map(|l| {
            serde_json::from_str::<serde_json::Value>(l).unwrap()["epoch"]
                .as_u64()
                .unwrap()
        })
        .collect()
}

#[test]
fn reproduce_resumes_after_a_kill_and_writes_the_table_beside_the_thesis() {
    let dir = tempfile::tempdir().unwrap();
    let (runs, out) = (dir.path().join("runs"), dir.path().join("results"));
    let tables = runs.join("tables-cpu");

    // Table 6.3's runs train in the order medical_pipe_rgb (16 bins: Table 6.1's stereo RGB
    // cell), bins_4, bins_8, bins_32. Kill it once bins_8 has a checkpoint but no results.
    let mut child = reproduce(&runs, &out).spawn().unwrap();
    let started = Instant::now();
    let bins_8 = tables.join("bins_8");
    while !bins_8.join("checkpoint/state.json").exists() {
        assert!(
            child.try_wait().unwrap().is_none(),
            "reproduce ended before bins_8 checkpointed"
        );
        assert!(
            started.elapsed() < Duration::from_secs(600),
            "no checkpoint"
        );
        std::thread::sleep(Duration::from_millis(5));
    }
    child.kill().unwrap();
    child.wait().unwrap();
    assert!(tables.join("bins_4/run.json").exists(), "bins_4 finished");
    assert!(
        !bins_8.join("run.json").exists(),
        "the kill came after bins_8 finished: the test did not interrupt it"
    );
    assert!(!out.join("table_6_3.md").exists());

    let done = reproduce(&runs, &out).output().unwrap();
    let stdout = String::from_utf8_lossy(&done.stdout);
    assert!(
        done.status.success(),
        "{stdout}\n{}",
        String::from_utf8_lossy(&done.stderr)
    );
    assert!(
        stdout.contains("medical_pipe_rgb: done, skipped"),
        "{stdout}"
    );
    assert!(stdout.contains("bins_4: done, skipped"), "{stdout}");
    assert!(stdout.contains("bins_8: Partial"), "{stdout}");
    assert!(stdout.contains("bins_32: New"), "{stdout}");
    // Resumed, not restarted: each epoch trained once.
    assert_eq!(epochs_logged(&bins_8), vec![1, 2, 3]);

    let table = std::fs::read_to_string(out.join("table_6_3.md")).unwrap();
    assert!(
        table.contains("| No' of sub areas | 4 | 8 | 16 | 32 |"),
        "{table}"
    );
    // Every cell has pih's figure and the thesis's beside it.
    let row = table
        .lines()
        .find(|l| l.starts_with("| MAE [deg] |"))
        .unwrap();
    for thesis in ["(20.46)", "(10.19)", "(5.43)", "(6.01)"] {
        assert!(row.contains(thesis), "{row}");
    }
    let ours: Vec<f64> = row
        .split('|')
        .skip(2)
        .filter(|c| !c.trim().is_empty())
        .map(|c| {
            let v = c.trim().split(' ').next().unwrap().trim_matches('*');
            v.parse::<f64>().unwrap()
        })
        .collect();
    assert_eq!(ours.len(), 4, "{row}");
    assert!(ours.iter().all(|v| (0.0..=180.0).contains(v)), "{row}");
    // The figures are the runs' own test MAEs.
    let eval: serde_json::Value =
        serde_json::from_slice(&std::fs::read(tables.join("bins_32/eval.json")).unwrap()).unwrap();
    let mae = eval["metrics"]["angle_mae_deg"].as_f64().unwrap();
    assert_eq!(format!("{:.2}", ours[3]), format!("{mae:.2}"));
    assert!(table.contains("lowest is"), "{table}");
    assert!(
        table.contains("`medical_pipe_rgb`"),
        "16 bins is the RGB run: {table}"
    );
    assert!(table.contains("commit `"), "{table}");

    let best = std::fs::read_to_string(out.join("best/README.md")).unwrap();
    assert!(best.contains("## Confidence calibration"), "{best}");
    assert!(best.contains("Spearman"), "{best}");
    for svg in [
        "angle.svg",
        "radius.svg",
        "angle_error_vs_radius.svg",
        "inout.svg",
        "plane_angle.svg",
        "plane_radius.svg",
        "reliability.svg",
    ] {
        let text = std::fs::read_to_string(out.join("best").join(svg)).unwrap();
        assert!(text.contains("<svg") && text.len() > 1000, "{svg}");
    }

    // A third call trains nothing; another config under the same names is refused.
    let again = reproduce(&runs, &out).output().unwrap();
    let stdout = String::from_utf8_lossy(&again.stdout);
    assert!(again.status.success());
    assert_eq!(stdout.matches("done, skipped").count(), 4, "{stdout}");
    let changed = reproduce(&runs, &out)
        .args(["--set", "train.lr=1e-3"])
        .output()
        .unwrap();
    assert!(!changed.status.success());
    assert!(
        String::from_utf8_lossy(&changed.stderr).contains("another config"),
        "{}",
        String::from_utf8_lossy(&changed.stderr)
    );
}
