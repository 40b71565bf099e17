#![allow(clippy::unwrap_used, clippy::expect_used)]
//! `train generalise` on a tiny config, through the binary: it trains a lidar model with a
//! changed light range, evaluates it on a stereo set (and every other shift) and writes the
//! table.

mod common;

use std::process::Command;

fn train_bin() -> Command {
    Command::new(env!("CARGO_BIN_EXE_train"))
}

/// The `generalisation.json` that `train generalise` wrote into `dir`.
fn table(dir: &std::path::Path) -> serde_json::Value {
    serde_json::from_str(&std::fs::read_to_string(dir.join("generalisation.json")).unwrap())
        .unwrap()
}

#[test]
fn generalise_trains_on_one_setting_evaluates_on_the_others_and_writes_the_table() {
    let dir = tempfile::tempdir().unwrap();
    let base = common::tiny_config(dir.path(), "tiny_lidar", 1);
    let text = std::fs::read_to_string(&base).unwrap().replace(
        "n = 60\n",
        "n = 60\ncamera = \"lidar\"\nlight_intensity = [0.9, 1.1]\n",
    );
    std::fs::write(&base, text).unwrap();
    let runs = dir.path().join("runs");
    let generalise = |args: &[&str]| {
        let out = train_bin()
            .args(["generalise", "--no-progress", "--scenes", "8", "--runs-dir"])
            .arg(&runs)
            .args(args)
            .output()
            .unwrap();
        let stdout = String::from_utf8_lossy(&out.stdout).into_owned();
        let stderr = String::from_utf8_lossy(&out.stderr).into_owned();
        (out.status.success(), stdout, stderr)
    };
    let (ok, stdout, stderr) = generalise(&["--config", base.to_str().unwrap()]);
    assert!(ok, "{stdout}\n{stderr}");
    let run = runs.join("tiny_lidar");
    assert!(run.join("run.json").exists(), "the config was trained");

    let json = table(&run);
    let rows = json["rows"].as_array().unwrap();
    let row = |factor: &str, evaluated: &str| {
        rows.iter()
            .find(|r| r["factor"] == factor && r["evaluated"].as_str().unwrap().contains(evaluated))
            .unwrap_or_else(|| panic!("no row {factor} → {evaluated} in {rows:?}"))
    };
    assert_eq!(rows[0]["factor"], "in domain");
    // Trained on lidar, evaluated on stereo; the light range came from the config.
    let camera = row("depth camera", "stereo");
    assert_eq!(camera["trained"], "lidar");
    assert_eq!(row("key light", "dim")["trained"], "0.9–1.1");
    assert!(rows.iter().all(|r| r["metrics"]["n"] == 8), "{rows:?}");
    // A rigid task has no bend; every other factor of the issue is there.
    for f in [
        "background",
        "exposure",
        "image noise",
        "part colours",
        "part geometry",
        "camera distance",
        "camera tilt",
        "focal length",
        "camera roll",
        "hand-eye error",
    ] {
        assert!(rows.iter().any(|r| r["factor"] == f), "{f} missing");
    }
    // The placement rows again on the second renderer, after its own row; then the third
    // renderer's row and its placement rows, all held out.
    let at = rows.iter().position(|r| r["factor"] == "renderer").unwrap();
    let third = rows
        .iter()
        .position(|r| r["factor"] == "third renderer")
        .unwrap();
    assert_eq!(third - at - 1, 7, "3 distances, 2 tilts, 2 lenses");
    assert_eq!(rows.len() - third - 1, 7, "the same on the third renderer");
    assert!(
        rows[at + 1..third]
            .iter()
            .all(|r| r["evaluated"].as_str().unwrap().ends_with(", altcell")),
        "{:?}",
        &rows[at + 1..third]
    );
    assert!(
        rows[third + 1..].iter().all(|r| r["evaluated"]
            .as_str()
            .unwrap()
            .ends_with(", rastercell")
            && r["held_out"] == true),
        "{:?}",
        &rows[third + 1..]
    );
    let raster =
        data::Dataset::open(std::path::Path::new(rows[third]["data"].as_str().unwrap())).unwrap();
    assert!(
        raster
            .meta()
            .description
            .as_deref()
            .is_some_and(|d| d.contains("rastercell")),
        "{:?}",
        raster.meta()
    );
    assert_eq!(rows[third]["held_out"], true);
    let lens = row("focal length", "+10 %, altcell");
    let lens_set =
        data::Dataset::open(std::path::Path::new(lens["data"].as_str().unwrap())).unwrap();
    let nominal =
        data::Dataset::open(std::path::Path::new(rows[0]["data"].as_str().unwrap())).unwrap();
    let (f1, f0) = (lens_set.meta().intrinsics.fx, nominal.meta().intrinsics.fx);
    assert!((f1 / f0 - 1.1).abs() < 1e-4, "fx {f1} against {f0}");
    // The renderer row: the same settings drawn by the second renderer, from its own cache.
    let last = &rows[at];
    assert_eq!(
        (&last["factor"], &last["evaluated"], &last["held_out"]),
        (
            &serde_json::json!("renderer"),
            &serde_json::json!("altcell (written apart)"),
            &serde_json::json!(true)
        )
    );
    let alt = data::Dataset::open(std::path::Path::new(last["data"].as_str().unwrap())).unwrap();
    assert!(
        alt.meta()
            .description
            .as_deref()
            .is_some_and(|d| d.starts_with("altcell")),
        "{:?}",
        alt.meta()
    );
    // The stereo set really is a stereo dataset, of 8 scenes.
    let datasets: Vec<String> = std::fs::read_dir(runs.join("datasets"))
        .unwrap()
        .map(|e| e.unwrap().file_name().to_string_lossy().into_owned())
        .collect();
    assert!(
        datasets
            .iter()
            .any(|d| d.starts_with("classicpih-stereo-flat-n8-")),
        "{datasets:?}"
    );
    // The table holds the JSON's figures.
    let md = std::fs::read_to_string(run.join("generalisation.md")).unwrap();
    let angle = camera["metrics"]["angle_mae_deg"].as_f64().unwrap();
    let radius = camera["metrics"]["radius_mae_mm"].as_f64().unwrap();
    let line = format!("| depth camera | lidar | stereo | yes | {angle:.2}° |");
    assert!(md.contains(&line), "{line} not in\n{md}");
    assert!(md.contains(&format!("{radius:.3} mm")), "{md}");
    assert!(md.contains("held out: "), "{md}");
    // The record names the commit, the CPU, the command and the run's exact config and weights.
    let record = &json["record"];
    let sha = |name: &str| {
        use sha2::Digest;
        let digest = sha2::Sha256::digest(std::fs::read(run.join(name)).unwrap());
        digest
            .iter()
            .map(|b| format!("{b:02x}"))
            .collect::<String>()
    };
    assert_eq!(
        record["model_sha256"],
        sha("model.bpk").as_str(),
        "{record}"
    );
    assert_eq!(
        record["config_sha256"],
        sha("config.toml").as_str(),
        "{record}"
    );
    assert!(
        record["provenance"]["cpu"]
            .as_str()
            .is_some_and(|c| !c.is_empty())
            && record["provenance"]["command"]
                .as_str()
                .is_some_and(|c| c.contains("generalise")),
        "{record}"
    );
    // Every shifted row carries the bootstrap interval of its angle ratio; in domain none.
    assert!(rows[0]["angle_ratio_ci95"].is_null(), "{:?}", rows[0]);
    for r in &rows[1..] {
        let ci = r["angle_ratio_ci95"].as_array().expect("an interval");
        let (lo, hi) = (ci[0].as_f64().unwrap(), ci[1].as_f64().unwrap());
        assert!(lo.is_finite() && lo > 0.0 && lo <= hi, "{r:?}");
    }
    assert!(md.contains("x in domain (95 % interval)"), "{md}");
    assert!(stdout.contains(&line), "{stdout}");

    // A finished run is evaluated again without training (its commit point untouched), to
    // the same figures; so is the config of a finished run.
    let committed = std::fs::read(run.join("run.json")).unwrap();
    let (ok, _, stderr) = generalise(&["--run", run.to_str().unwrap()]);
    assert!(ok, "{stderr}");
    let (ok, stdout, stderr) = generalise(&["--config", base.to_str().unwrap()]);
    assert!(ok && stdout.contains("done, skipped"), "{stdout}\n{stderr}");
    assert_eq!(std::fs::read(run.join("run.json")).unwrap(), committed);
    let again = table(&run);
    assert_eq!(again["rows"], json["rows"]);

    // Another model (here a stereo one) on the same sets: `--shifts-of` the lidar run.
    // Its generator is the lidar run's but for the depth camera (stereo is the default).
    let stereo = common::tiny_config(dir.path(), "tiny_stereo", 1);
    let text = std::fs::read_to_string(&stereo)
        .unwrap()
        .replace("n = 60\n", "n = 60\nlight_intensity = [0.9, 1.1]\n");
    std::fs::write(&stereo, text).unwrap();
    let (ok, stdout, stderr) = generalise(&["--config", stereo.to_str().unwrap()]);
    assert!(ok, "{stdout}\n{stderr}");
    let out = dir.path().join("on_lidar_sets");
    let (ok, _, stderr) = generalise(&[
        "--run",
        runs.join("tiny_stereo").to_str().unwrap(),
        "--shifts-of",
        run.to_str().unwrap(),
        "--out",
        out.to_str().unwrap(),
    ]);
    assert!(ok, "{stderr}");
    let other = table(&out);
    let other_rows = other["rows"].as_array().unwrap();
    assert_eq!(other_rows.len(), rows.len());
    for (a, b) in rows.iter().zip(other_rows) {
        assert_eq!(
            (&a["factor"], &a["evaluated"], &a["data"]),
            (&b["factor"], &b["evaluated"], &b["data"])
        );
    }
    assert_ne!(
        other_rows[0]["metrics"], rows[0]["metrics"],
        "another model, other figures"
    );
    // The stereo run's own training generator is the lidar run's "depth camera → stereo"
    // set: in domain for it (fine-tuned), not held out; no other row is.
    for r in other_rows {
        let own = r["factor"] == "depth camera" && r["evaluated"] == "stereo";
        assert_eq!(r["label"] == "fine_tuned", own, "{r}");
    }
    let other_md = std::fs::read_to_string(out.join("generalisation.md")).unwrap();
    assert!(
        other_md.contains("| depth camera | lidar | stereo | no: in domain (fine-tuned) |"),
        "{other_md}"
    );
    // The rows that chose a recipe are named validation; an unknown factor is refused.
    let (ok, _, stderr) = generalise(&[
        "--run",
        run.to_str().unwrap(),
        "--validation",
        "renderer",
        "--out",
        out.to_str().unwrap(),
    ]);
    assert!(ok, "{stderr}");
    let v = table(&out);
    // `renderer` names every row the second renderer draws: its placement rows too.
    let by_altcell = |r: &serde_json::Value| {
        r["factor"] == "renderer" || r["evaluated"].as_str().unwrap().ends_with(", altcell")
    };
    let rows_v = v["rows"].as_array().unwrap();
    assert_eq!(rows_v.iter().filter(|r| by_altcell(r)).count(), 8);
    for r in rows_v {
        assert_eq!(r["label"] == "validation", by_altcell(r), "{r}");
    }
    let (ok, _, stderr) = generalise(&["--run", run.to_str().unwrap(), "--validation", "rendrer"]);
    assert!(
        !ok && stderr.contains("rendrer") && stderr.contains("renderer"),
        "{stderr}"
    );
    // `--only rastercell`: the in-domain set and the third renderer's rows, to the figures,
    // sets and intervals of the full run.
    let (ok, _, stderr) = generalise(&[
        "--run",
        run.to_str().unwrap(),
        "--only",
        "rastercell",
        "--out",
        out.to_str().unwrap(),
    ]);
    assert!(ok, "{stderr}");
    let o = table(&out);
    let only = o["rows"].as_array().unwrap();
    let expected: Vec<&serde_json::Value> =
        std::iter::once(&rows[0]).chain(&rows[third..]).collect();
    assert_eq!(only.len(), expected.len());
    for (a, b) in only.iter().zip(expected) {
        for key in ["factor", "evaluated", "data", "metrics", "angle_ratio_ci95"] {
            assert_eq!(a[key], b[key], "{key}");
        }
    }
    let (ok, _, stderr) = generalise(&["--run", run.to_str().unwrap(), "--only", "rastercel"]);
    assert!(
        !ok && stderr.contains("rastercel") && stderr.contains("rastercell (its rows)"),
        "{stderr}"
    );

    // A run trained on a dataset on disk has no generator to shift: a clear error.
    let ds = dir.path().join("disk");
    let cfg = data::SynthConfig {
        n: 20,
        ..data::SynthConfig::for_task(data::Task::ClassicPih, data::CameraKind::Stereo)
    };
    data::write_synthetic(&cfg, &ds, &|_, _| {}).unwrap();
    let disk = common::tiny_config(dir.path(), "tiny_disk", 1);
    let text = std::fs::read_to_string(&disk).unwrap();
    let start = text.find("[data.synth]").unwrap();
    let end = text.find("[preprocess]").unwrap();
    // The [data] table keeps its task and workers, and reads the folder instead.
    let text = format!("{}path = \"disk\"\n{}", &text[..start], &text[end..]);
    std::fs::write(&disk, text).unwrap();
    let (ok, stdout, stderr) = generalise(&["--config", disk.to_str().unwrap()]);
    assert!(!ok, "{stdout}");
    assert!(
        stderr.contains("tiny_disk") && stderr.contains("no generator to shift"),
        "{stderr}"
    );
    // On another run's shifts, a run trained on disk must say what it was fine-tuned on.
    let disk_run = runs.join("tiny_disk");
    let shifted = |extra: &[&str]| {
        let mut args = vec![
            "--run",
            disk_run.to_str().unwrap(),
            "--shifts-of",
            run.to_str().unwrap(),
            "--out",
            out.to_str().unwrap(),
        ];
        args.extend_from_slice(extra);
        generalise(&args)
    };
    let (ok, _, stderr) = shifted(&[]);
    assert!(!ok && stderr.contains("--fine-tuned-on"), "{stderr}");
    let (ok, _, stderr) = shifted(&["--fine-tuned-on", "renderer"]);
    assert!(ok, "{stderr}");
    let d = table(&out);
    for r in d["rows"].as_array().unwrap() {
        assert_eq!(r["label"] == "fine_tuned", by_altcell(r), "{r}");
    }
}
