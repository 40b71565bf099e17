#![allow(clippy::unwrap_used, clippy::expect_used)]
//! The dependency rules of ARCHITECTURE.md, checked on the real dependency graph
//! (`cargo tree`, normal dependencies, default features of the crate alone): the robot's
//! inference binary links no training code, the controller no Burn, data or rand, and the UR
//! driver no other workspace crate.

use std::process::Command;

/// The lines `cargo tree --offline --prefix none ARGS` prints.
fn cargo_tree(args: &[&str]) -> Vec<String> {
    let out = Command::new(env!("CARGO"))
        .current_dir(env!("CARGO_MANIFEST_DIR"))
        .args(["tree", "--offline", "--prefix", "none"])
        .args(args)
        .output()
        .unwrap();
    assert!(
        out.status.success(),
        "cargo tree {args:?}: {}",
        String::from_utf8_lossy(&out.stderr)
    );
    String::from_utf8_lossy(&out.stdout)
        .lines()
        .map(str::to_owned)
        .collect()
}

/// The names of every package in `package`'s normal dependency tree.
fn tree(package: &str, features: &[&str]) -> Vec<String> {
    let mut args = vec!["-e", "normal", "-p", package];
    for f in features {
        args.extend(["--features", f]);
    }
    cargo_tree(&args)
        .iter()
        .filter_map(|l| l.split_whitespace().next().map(str::to_owned))
        .collect()
}

fn assert_absent(package: &str, features: &[&str], forbidden: &[&str]) {
    let deps = tree(package, features);
    assert!(
        deps.iter().any(|d| d == package),
        "{package} not in its own tree: {deps:?}"
    );
    for f in forbidden {
        assert!(
            !deps.iter().any(|d| d == f),
            "{package} (features {features:?}) depends on {f}"
        );
    }
}

#[test]
fn infer_links_no_training_code() {
    assert_absent(
        "infer",
        &[],
        &[
            "train",
            "plotters",
            "indicatif",
            "burn-autodiff",
            "burn-optim",
            "control",
            "sim",
        ],
    );
}

#[test]
fn control_knows_nothing_of_burn_data_or_rand() {
    for features in [&[][..], &["ur"][..]] {
        assert_absent(
            "control",
            features,
            &[
                "burn",
                "data",
                "model",
                "infer",
                "rand",
                "rand_chacha",
                "sim",
            ],
        );
    }
}

#[test]
fn the_ur_driver_depends_on_no_workspace_crate() {
    assert_absent(
        "ur",
        &[],
        &[
            "control", "data", "model", "rundir", "train", "infer", "sim", "nalgebra",
        ],
    );
}

#[test]
fn data_and_model_know_nothing_of_the_crates_above_them() {
    for package in ["data", "model"] {
        assert_absent(
            package,
            &[],
            &["rundir", "train", "infer", "control", "ur", "sim"],
        );
    }
}

#[test]
fn the_camera_and_the_cell_workflow_link_no_burn() {
    // Collecting on the robot PC needs no network code: a cold build in a minute.
    assert_absent(
        "camera",
        &[],
        &[
            "burn", "model", "rundir", "train", "infer", "control", "ur", "sim",
        ],
    );
    assert_absent(
        "cell",
        &[],
        &["burn", "model", "rundir", "train", "infer", "sim"],
    );
}

#[test]
fn the_main_command_builds_only_the_backends_it_runs() {
    // `cargo run --release -p train` builds flex and wgpu (its default feature: the same Burn
    // as the test command's, so the two README commands share one build), not the deprecated
    // ndarray backend (427 s of one core here) nor CUDA; the robot's `infer` builds flex only.
    assert_absent("train", &[], &["burn-ndarray", "burn-cuda", "ndarray"]);
    let deps = tree("train", &[]);
    assert!(deps.iter().any(|d| d == "burn-wgpu"), "{deps:?}");
    assert_absent(
        "infer",
        &[],
        &["burn-ndarray", "burn-wgpu", "burn-cuda", "ndarray"],
    );
    // The feature `ndarray` still brings it in (CI's ndarray step).
    let deps = tree("model", &["ndarray"]);
    assert!(deps.iter().any(|d| d == "burn-ndarray"), "{deps:?}");
}

/// Every crate of a build, with its features, as `cargo tree` resolves them.
fn build_units(args: &[&str]) -> std::collections::BTreeSet<String> {
    let mut all = vec!["-f", "{p} [{f}]"];
    all.extend(args);
    cargo_tree(&all)
        .into_iter()
        .map(|l| l.trim_end_matches(" (*)").to_owned())
        .collect()
}

#[test]
fn the_test_command_reuses_the_main_commands_build() {
    // README's two commands share one build: every crate `cargo run --release -p train` compiles
    // must be compiled by `scripts/test` (`cargo test --workspace --features model/wgpu`, dev-
    // dependencies included, the recordings left out) with the very same features, or cargo
    // builds it, and everything
    // above it, a second time (a changed libc feature alone rebuilds all of Burn). The fix for
    // a failure here is in crates/train/Cargo.toml's feature-unification block.
    let main = build_units(&["-p", "train", "-e", "normal,build"]);
    let tests = build_units(&[
        "--workspace",
        "--exclude",
        "recording",
        "--features",
        "model/wgpu",
        "-e",
        "normal,build,dev",
    ]);
    assert!(main.iter().any(|u| u.starts_with("burn-flex ")), "{main:?}");
    let rebuilt: Vec<_> = main.difference(&tests).collect();
    assert!(
        rebuilt.is_empty(),
        "built by the main command with other features than by scripts/test: {rebuilt:?}"
    );
}

#[test]
fn recordings_are_only_in_the_builds_that_ask_for_them() {
    // Rerun's SDK is the `rerun` feature of the commands that record, nowhere else: the
    // default builds of every crate are without it, and the controller and the UR driver never
    // link it.
    for package in ["train", "sim", "data", "insert", "infer", "control", "ur"] {
        assert_absent(package, &[], &["recording", "rerun"]);
    }
    for package in ["train", "sim", "data", "insert"] {
        let deps = tree(package, &["rerun"]);
        for needed in ["recording", "rerun"] {
            assert!(
                deps.iter().any(|d| d == needed),
                "{package} --features rerun: no {needed}"
            );
        }
    }
}
