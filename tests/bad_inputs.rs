#![allow(clippy::unwrap_used, clippy::expect_used)]
//! The bad-input corpus (`tests/bad_inputs/`, written by its `make.py`): every malformed PNG,
//! dataset, training config, checkpoint and RTDE package is refused with a typed error that
//! names the file and, where the format has one, the position — never a panic, and with
//! bounded memory (the PNG header bombs claim 60000x60000 pixels).

use std::panic::catch_unwind;
use std::path::{Path, PathBuf};

use pih::data::{self, DataError, Dataset};
use pih::model::{Backend, ModelConfig, ModelError, PihModel, Variant};
use pih::train::config::LoadedConfig;
use pih::ur::rtde::protocol::{Direction, MAX_PACKAGE_SIZE, decode, encode};

fn corpus(sub: &str) -> Vec<PathBuf> {
    let dir = Path::new(env!("CARGO_MANIFEST_DIR"))
        .join("tests/bad_inputs")
        .join(sub);
    let mut files: Vec<PathBuf> = std::fs::read_dir(&dir)
        .unwrap()
        .map(|e| e.unwrap().path())
        .collect();
    files.sort();
    assert!(!files.is_empty(), "{} is empty", dir.display());
    files
}

fn name(p: &Path) -> String {
    p.file_name().unwrap().to_string_lossy().into_owned()
}

/// Runs `f`, failing the test (not aborting it) on a panic, with the case named.
fn no_panic<T>(case: &str, f: impl FnOnce() -> T + std::panic::UnwindSafe) -> T {
    catch_unwind(f).unwrap_or_else(|_| panic!("{case}: panicked"))
}

#[test]
fn every_bad_png_is_a_typed_error_naming_its_file() {
    for path in corpus("png") {
        let file = name(&path);
        let result = no_panic(&file, || {
            if file.ends_with(".depth.png") {
                data::read_depth_png(&path).map(|_| ())
            } else {
                data::read_rgb_png(&path).map(|_| ())
            }
        });
        let err = result.expect_err(&file);
        assert!(
            matches!(err, DataError::Png { .. } | DataError::DepthNot16Bit { .. }),
            "{file}: {err:?}"
        );
        assert!(err.to_string().contains(&file), "{file}: {err}");
    }
}

#[test]
fn every_bad_dataset_is_refused_naming_the_line_or_the_file() {
    for dir in corpus("datasets") {
        let case = name(&dir);
        // `check` lists every problem; each names the dataset, and a row problem its line.
        let problems = no_panic(&case, || data::check(&dir));
        assert!(!problems.is_empty(), "{case}: check found nothing");
        let text: Vec<String> = problems.iter().map(ToString::to_string).collect();
        let expected = match case.as_str() {
            "shifted_row" | "bad_utf8" | "duplicate_id" | "dotdot_path" | "nan_label" => "line 3",
            "wrong_size" => "a.png",
            other => panic!("no expectation for {other}"),
        };
        assert!(
            text.iter().any(|t| t.contains(expected)),
            "{case}: {text:?} does not name {expected}"
        );
        // Opening for training refuses it or, for a frame-level problem, loading the frame
        // does, naming the file.
        let opened = no_panic(&case, || Dataset::open(&dir));
        match opened {
            Err(err) => assert!(err.to_string().contains("line 3"), "{case}: {err}"),
            Ok(ds) => {
                let err = ds.load_frame(0).expect_err(&case).to_string();
                assert!(err.contains("a.png"), "{case}: {err}");
            }
        }
    }
}

#[test]
fn every_bad_config_names_the_file_and_the_key_or_line() {
    for path in corpus("toml") {
        let file = name(&path);
        let err = no_panic(&file, || LoadedConfig::load(&path, &[]))
            .expect_err(&file)
            .to_string();
        assert!(err.contains(&file), "{file}: {err}");
        let position = match file.as_str() {
            "unknown_key.toml" => "epoch",
            "nan_lr.toml" => "lr",
            "wrong_type.toml" => "epochs",
            "not_toml.toml" => ":1:",
            other => panic!("no expectation for {other}"),
        };
        assert!(
            err.contains(position),
            "{file}: {err} does not name {position}"
        );
    }
}

#[test]
fn truncated_and_mismatched_weights_are_refused_naming_the_file() {
    let dir = tempfile::tempdir().unwrap();
    let device = Backend::Flex.device().unwrap();
    let rgb = ModelConfig::new(Variant::Rgb)
        .with_width(0.125)
        .with_input_size(32);
    let path = dir.path().join("model.bpk");
    PihModel::new(&rgb, &device).unwrap().save(&path).unwrap();
    let bytes = std::fs::read(&path).unwrap();
    // Truncated anywhere.
    let cut = dir.path().join("cut.bpk");
    for n in [0, 16, bytes.len() / 3, bytes.len() - 1] {
        std::fs::write(&cut, &bytes[..n]).unwrap();
        let err = no_panic("truncated", || PihModel::load(&rgb, &cut, &device))
            .map(|_| ())
            .expect_err("a truncated model loaded");
        assert!(err.to_string().contains("cut.bpk"), "{n} bytes: {err}");
    }
    // Weights of another network.
    let late = ModelConfig::new(Variant::Late)
        .with_width(0.125)
        .with_input_size(32);
    let err = no_panic("wrong model", || PihModel::load(&late, &path, &device))
        .map(|_| ())
        .expect_err("late fusion loaded rgb weights");
    assert!(matches!(err, ModelError::Record { .. }), "{err:?}");
    assert!(err.to_string().contains("model.bpk"), "{err}");
}

#[test]
fn every_rtde_package_type_truncated_or_oversized_is_a_typed_error() {
    for letter in *b"VvMOISPU" {
        for direction in [Direction::ToServer, Direction::ToClient] {
            // Oversized: the size field claims more than any package may be.
            let size = (MAX_PACKAGE_SIZE + 1) as u16;
            let mut big = size.to_be_bytes().to_vec();
            big.push(letter);
            let err = no_panic("oversized", || decode(&big, direction))
                .expect_err("an oversized package was accepted")
                .to_string();
            assert!(err.contains(&size.to_string()), "{}: {err}", letter as char);
            // Truncated: a whole package (by its size field) with no payload or one byte of
            // one. Where that is a valid package (an empty request, a one-byte answer) it
            // must round-trip; everywhere else a typed error naming the package type.
            for payload in [&[][..], &[1u8][..]] {
                let mut pkg = ((3 + payload.len()) as u16).to_be_bytes().to_vec();
                pkg.push(letter);
                pkg.extend_from_slice(payload);
                match no_panic("truncated", || decode(&pkg, direction)) {
                    Ok(Some((package, used))) => {
                        assert_eq!(used, pkg.len(), "{}", letter as char);
                        assert_eq!(encode(&package).unwrap(), pkg, "{}", letter as char);
                    }
                    Ok(None) => panic!(
                        "{}: a whole package by its size field was taken as incomplete",
                        letter as char
                    ),
                    Err(err) => {
                        let text = err.to_string();
                        assert!(
                            text.contains(&format!("package '{}'", letter as char)),
                            "{}: {text}",
                            letter as char
                        );
                    }
                }
            }
        }
    }
}
