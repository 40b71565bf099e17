//! Every shipped config under `configs/control/` parses and validates, and a typo in one is
//! reported with the file, the key and the line.

use std::path::PathBuf;

use control::{ControlConfig, ControlError, InsertionController};

fn config_dir() -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("../../configs/control")
}

#[test]
fn every_shipped_config_loads_and_builds_a_controller() {
    let mut n = 0;
    for entry in std::fs::read_dir(config_dir()).unwrap() {
        let path = entry.unwrap().path();
        if path.extension().is_some_and(|e| e == "toml") {
            let config = ControlConfig::load(&path).unwrap_or_else(|e| panic!("{e}"));
            InsertionController::new(&config).unwrap_or_else(|e| panic!("{}: {e}", path.display()));
            n += 1;
        }
    }
    assert!(n >= 1, "no config in {}", config_dir().display());
}

#[test]
fn the_classic_config_records_its_tuning() {
    let config = ControlConfig::load(&config_dir().join("classic_pih.toml")).unwrap();
    let tuning = config
        .tuning
        .expect("classic_pih.toml comes from a tuning run");
    assert_eq!(tuning.task, "classic_pih");
    assert_eq!(tuning.method, "cross_entropy");
    // Whether the recorded success rate is what the config does is checked where the
    // simulator is: `crates/sim/tests/episodes.rs` runs it on fresh episodes.
}

#[test]
fn unknown_key_in_a_file_names_the_file_the_key_and_the_line() {
    let text = std::fs::read_to_string(config_dir().join("classic_pih.toml")).unwrap();
    let line = text
        .lines()
        .position(|l| l.starts_with("max_force_n"))
        .unwrap()
        + 1;
    let bad = text.replace("max_force_n", "max_forse_n");
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("typo.toml");
    std::fs::write(&path, bad).unwrap();
    let err = ControlConfig::load(&path).unwrap_err();
    let msg = err.to_string();
    assert!(
        msg.starts_with(&format!("{}:{line}:1:", path.display())),
        "{msg}"
    );
    assert!(msg.contains("unknown field `max_forse_n`"), "{msg}");
    assert!(matches!(err, ControlError::ConfigParse { line: l, .. } if l == line));
}

#[test]
fn missing_file_names_the_file() {
    let err = ControlConfig::load(&config_dir().join("does_not_exist.toml")).unwrap_err();
    assert!(err.to_string().contains("does_not_exist.toml"), "{err}");
}
