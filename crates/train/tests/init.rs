#![allow(clippy::unwrap_used, clippy::expect_used)]
//! Fine-tuning from a finished run (`init = "runs/NAME"`): it starts from that run's weights
//! exactly (its validation loss before the first step is the source's final one), and refuses
//! a run whose network or preprocessing differs.

mod common;

use std::path::Path;

use train::{LoadedConfig, RunOptions, TrainError, train};

fn options(dir: &Path) -> RunOptions {
    RunOptions {
        runs_dir: dir.join("runs"),
        backend: None,
        progress: false,
        verbose: false,
        max_train_batches: None,
        force: false,
    }
}

fn load(config: &Path, sets: &[String]) -> LoadedConfig {
    LoadedConfig::load(config, sets).unwrap()
}

#[test]
fn fine_tuning_starts_from_the_source_weights_and_refuses_a_mismatch() {
    let dir = tempfile::tempdir().unwrap();
    let config = common::tiny_config(dir.path(), "source", 2);
    let opts = options(dir.path());
    let source = train(&load(&config, &[]), &opts, false).unwrap();
    assert!(
        source.initial_val_loss.is_none(),
        "a fresh run has no initial weights"
    );
    let init = format!("init={:?}", source.dir.display().to_string());

    let tuned = train(
        &load(
            &config,
            &[
                "name=\"tuned\"".into(),
                init.clone(),
                "train.epochs=1".into(),
            ],
        ),
        &opts,
        false,
    )
    .unwrap();
    let before = tuned.initial_val_loss.unwrap();
    let last = source.history.last().unwrap().val_loss;
    assert!(
        (before - last).abs() <= 1e-6 * last.abs().max(1.0),
        "step 0 of the fine-tuning {before} vs the source's final {last}"
    );

    for (set, what) in [
        ("model.variant=\"late\"", "network"),
        ("model.angle_bins=8", "network"),
        ("preprocess.rotate_180=false", "preprocessing"),
    ] {
        let err = train(
            &load(&config, &["name=\"bad\"".into(), init.clone(), set.into()]),
            &opts,
            false,
        )
        .unwrap_err();
        assert!(
            matches!(&err, TrainError::InvalidConfig { key, .. } if key == "init"),
            "{set}: {err}"
        );
        let msg = err.to_string();
        assert!(msg.contains(what) && msg.contains("source"), "{set}: {msg}");
    }

    // A folder that is not a finished run is named.
    let missing = dir.path().join("runs/never");
    let err = train(
        &load(
            &config,
            &[
                "name=\"bad\"".into(),
                format!("init={:?}", missing.display().to_string()),
            ],
        ),
        &opts,
        false,
    )
    .unwrap_err();
    assert!(err.to_string().contains("never"), "{err}");
}

/// A run that keeps a weight average (`train.ema_decay`) hands on the average: fine-tuning
/// from it starts at the average's final validation loss, not at its last step's weights'.
#[test]
fn fine_tuning_from_a_run_with_a_weight_average_starts_from_the_average() {
    let dir = tempfile::tempdir().unwrap();
    let config = common::tiny_config(dir.path(), "source", 2);
    let opts = options(dir.path());
    let source = train(
        &load(&config, &["train.ema_decay=0.9".into()]),
        &opts,
        false,
    )
    .unwrap();
    let last = source.history.last().unwrap();
    let average = last.ema.unwrap().val_loss;
    assert_ne!(average, last.val_loss, "the average is the last weights");
    let tuned = train(
        &load(
            &config,
            &[
                "name=\"tuned\"".into(),
                format!("init={:?}", source.dir.display().to_string()),
                "train.epochs=1".into(),
            ],
        ),
        &opts,
        false,
    )
    .unwrap();
    let before = tuned.initial_val_loss.unwrap();
    assert!(
        (before - average).abs() <= 1e-6 * average.abs().max(1.0),
        "step 0 of the fine-tuning {before} vs the source's average {average}"
    );
}

/// Rehearsal (`[data.rehearse]`): a fine-tuning run on new scenes mixes in scenes of the
/// source run's own training data (found through `init`), its training split grows by
/// exactly that many, the draw is deterministic, and impossible requests are typed errors.
#[test]
fn fine_tuning_rehearses_the_source_runs_training_data() {
    let dir = tempfile::tempdir().unwrap();
    let config = common::tiny_config(dir.path(), "source", 1);
    let opts = options(dir.path());
    let source = train(&load(&config, &[]), &opts, false).unwrap();
    let init = format!("init={:?}", source.dir.display().to_string());
    // The new cell: other scenes (another generator seed), fewer of them.
    let tune = |name: &str, extra: &[&str]| {
        let mut sets: Vec<String> = vec![
            format!("name={name:?}"),
            init.clone(),
            "data.synth.seed=2".into(),
            "data.synth.n=30".into(),
            "train.epochs=1".into(),
        ];
        sets.extend(extra.iter().map(|s| (*s).to_owned()));
        train(&load(&config, &sets), &opts, false)
    };
    let plain = tune("plain", &[]).unwrap();
    assert_eq!(plain.rehearsed_scenes, 0);
    let rehearsed = tune("rehearsed", &["data.rehearse.scenes=12"]).unwrap();
    assert_eq!(rehearsed.rehearsed_scenes, 12);
    assert_eq!(rehearsed.train_scenes, plain.train_scenes + 12);
    assert_ne!(
        rehearsed.history[0].train_loss, plain.history[0].train_loss,
        "the rehearsed scenes changed no batch"
    );
    // Same seed, same draw, same training; the test split is the new data's alone.
    let again = tune("again", &["data.rehearse.scenes=12"]).unwrap();
    assert_eq!(again.history[0].train_loss, rehearsed.history[0].train_loss);
    assert_eq!(rehearsed.test.n, plain.test.n);

    let err = tune("many", &["data.rehearse.scenes=1000"]).unwrap_err();
    assert!(
        matches!(&err, TrainError::InvalidConfig { key, .. } if key == "data.rehearse.scenes"),
        "{err}"
    );
    assert!(err.to_string().contains("training scenes"), "{err}");
    // Without `init` there is no source data to default to.
    let err = LoadedConfig::load(&config, &["data.rehearse.scenes=4".into()]).unwrap_err();
    assert!(
        matches!(&err, TrainError::InvalidConfig { key, .. } if key == "data.rehearse"),
        "{err}"
    );
    // An explicit synthetic set of another task is refused before any work, naming the key.
    let err = LoadedConfig::load(
        &config,
        &[
            init.clone(),
            "data.rehearse.synth={ task = \"medical_pipe\", n = 20 }".into(),
            "data.rehearse.scenes=4".into(),
        ],
    )
    .unwrap_err();
    assert!(
        matches!(&err, TrainError::InvalidConfig { key, .. } if key == "data.rehearse.synth.task"),
        "{err}"
    );
}

/// `[train] freeze`: the named stages keep the source run's weights bit for bit, the rest
/// train, a frozen stage's batch norm still follows the new data, and a freeze without
/// `init` or of every stage is refused.
#[test]
fn fine_tuning_with_frozen_stages_keeps_their_weights_and_trains_the_rest() {
    use burn::prelude::*;
    use model::PihModel;

    let dir = tempfile::tempdir().unwrap();
    let config = common::tiny_config(dir.path(), "source", 1);
    let opts = options(dir.path());
    let source = train(&load(&config, &[]), &opts, false).unwrap();
    let init = format!("init={:?}", source.dir.display().to_string());
    let freeze = "train.freeze=[\"stem\", \"layer1\", \"layer2\", \"layer3\"]";
    let tuned = train(
        &load(
            &config,
            &[
                "name=\"tuned\"".into(),
                init.clone(),
                freeze.into(),
                // Other scenes, so that the batch norms see other statistics.
                "data.synth.seed=2".into(),
                // As configs/finetune.toml: the shards' replicas of the weights keep the
                // freeze too.
                "train.replicas=2".into(),
            ],
        ),
        &opts,
        false,
    )
    .unwrap();

    let device = Device::flex();
    let model_config = load(&config, &[]).config.model;
    let read = |run: &Path| PihModel::load(&model_config, &run.join("model.bpk"), &device).unwrap();
    let (before, after) = (read(&source.dir), read(&tuned.dir));
    let (model::Network::Single(a), model::Network::Single(b)) = (&before.net, &after.net) else {
        panic!("the tiny config is a single stream");
    };
    let same = |x: Tensor<4>, y: Tensor<4>| x.into_data() == y.into_data();
    let (ba, bb) = (&a.backbone, &b.backbone);
    assert!(same(ba.conv1.weight.val(), bb.conv1.weight.val()), "stem");
    assert_eq!(
        ba.bn1.gamma.val().into_data(),
        bb.bn1.gamma.val().into_data()
    );
    for (name, x, y) in [
        ("layer1", &ba.layer1, &bb.layer1),
        ("layer2", &ba.layer2, &bb.layer2),
        ("layer3", &ba.layer3, &bb.layer3),
    ] {
        for (i, (p, q)) in x.iter().zip(y).enumerate() {
            assert!(
                same(p.conv1.weight.val(), q.conv1.weight.val()),
                "{name}[{i}].conv1"
            );
            assert!(
                same(p.conv2.weight.val(), q.conv2.weight.val()),
                "{name}[{i}].conv2"
            );
        }
    }
    assert!(
        !same(
            ba.layer4[1].conv2.weight.val(),
            bb.layer4[1].conv2.weight.val()
        ),
        "layer4 is not frozen and must train"
    );
    let head = |s: &model::SingleStream| s.heads.angle.as_ref().unwrap().weight.val().into_data();
    assert_ne!(head(a), head(b), "the heads are not frozen and must train");
    assert_ne!(
        ba.bn1.running_mean.value().into_data(),
        bb.bn1.running_mean.value().into_data(),
        "a frozen stage's batch norm follows the new data"
    );

    for (sets, what) in [
        (vec![freeze.to_owned()], "init"),
        (
            vec![
                init,
                "train.freeze=[\"stem\", \"layer1\", \"layer2\", \"layer3\", \"layer4\", \
                 \"heads\"]"
                    .to_owned(),
            ],
            "every stage",
        ),
    ] {
        let mut sets = sets;
        sets.push("name=\"bad\"".into());
        let err = LoadedConfig::load(&config, &sets).unwrap_err();
        assert!(
            matches!(&err, TrainError::InvalidConfig { key, .. } if key == "train.freeze"),
            "{err}"
        );
        assert!(err.to_string().contains(what), "{err}");
    }
}
