//! The loader: deterministic whatever the worker count, every sample once per epoch, labels
//! untouched by augmentation, bad rows surface as errors in their own batch.
#![allow(clippy::expect_used)] // test helpers outside #[test] fns

use data::{
    AugmentSpec, Batch, CameraKind, DataError, Dataset, Loader, LoaderConfig, PreprocessSpec,
    Split, SynthConfig, Task, write_synthetic,
};
use std::collections::BTreeSet;
use std::sync::Arc;

fn dataset(n: usize) -> (tempfile::TempDir, Arc<Dataset>) {
    let mut cfg = SynthConfig::for_task(Task::ClassicPih, CameraKind::Stereo);
    cfg.n = n;
    cfg.width = 160;
    cfg.height = 120;
    let dir = tempfile::tempdir().expect("tmp");
    let ds = write_synthetic(&cfg, dir.path(), &|_, _| {}).expect("write");
    (dir, Arc::new(ds))
}

fn small_spec() -> PreprocessSpec {
    PreprocessSpec {
        input_size: 48,
        ..PreprocessSpec::default()
    }
}

/// A training loader (augmentation on) over every scene of `ds`.
fn augmented(ds: &Arc<Dataset>, lc: LoaderConfig) -> Loader {
    let all = (0..ds.len()).collect();
    Loader::new(
        ds.clone(),
        all,
        small_spec(),
        Some(AugmentSpec::default()),
        lc,
    )
    .expect("loader")
}

fn collect(loader: &Loader, epoch: u64) -> Vec<Batch> {
    loader.epoch(epoch).map(|b| b.expect("batch")).collect()
}

#[test]
fn batches_are_identical_whatever_the_worker_count() {
    let (_dir, ds) = dataset(9);
    let make = |workers| {
        let mut lc = LoaderConfig::train(4, 11);
        lc.workers = workers;
        augmented(&ds, lc)
    };
    let reference = collect(&make(0), 3);
    assert_eq!(reference.len(), 27 / 4);
    for workers in [1, 2, 5] {
        assert!(
            collect(&make(workers), 3) == reference,
            "{workers} workers differ"
        );
    }
    // Another epoch: another order and other augmentations; the same epoch again: the same.
    let other = collect(&make(2), 4);
    assert!(other != reference);
    assert!(collect(&make(2), 4) == other);
}

#[test]
fn every_patch_of_every_scene_comes_once_with_its_label() {
    let (_dir, ds) = dataset(7);
    let indices = vec![0, 2, 3, 6];
    let mut lc = LoaderConfig::train(5, 1);
    lc.drop_last = false;
    let loader = Loader::new(
        ds.clone(),
        indices.clone(),
        small_spec(),
        Some(AugmentSpec::default()),
        lc,
    )
    .expect("loader");
    assert_eq!(loader.len_samples(), 12);
    assert_eq!(loader.len_batches(), 3);
    let batches = collect(&loader, 0);
    assert_eq!(
        batches.iter().map(|b| b.batch_size).collect::<Vec<_>>(),
        [5, 5, 2]
    );
    let mut seen = BTreeSet::new();
    for b in &batches {
        assert_eq!(b.images.len(), b.batch_size * 4 * 48 * 48);
        for i in 0..b.batch_size {
            assert!(seen.insert((b.indices[i], b.patches[i])));
            let s = &ds.samples()[b.indices[i]];
            assert_eq!(
                (b.alpha_deg[i], b.r_mm[i]),
                (s.alpha_deg, s.r_mm),
                "labels are never changed"
            );
        }
    }
    let expect: BTreeSet<(usize, usize)> = indices
        .iter()
        .flat_map(|&i| (0..3).map(move |k| (i, k)))
        .collect();
    assert_eq!(seen, expect);
    let mut lc = LoaderConfig::train(5, 1);
    lc.drop_last = true;
    let dropping = Loader::new(ds, indices, small_spec(), None, lc).expect("loader");
    assert_eq!(dropping.len_batches(), 2);
    assert_eq!(collect(&dropping, 0).len(), 2);
}

/// The mirror (`mirror_prob`) is the one augmentation that changes a label: alpha mirrors
/// about the mount's plane (180° - alpha for pih's mount), r stays.
#[test]
fn mirrored_samples_carry_the_mirrored_angle() {
    let (_dir, ds) = dataset(7);
    let indices: Vec<usize> = (0..7).collect();
    let mut lc = LoaderConfig::train(7, 1);
    lc.drop_last = false;
    let batch = |spec: AugmentSpec| {
        let loader =
            Loader::new(ds.clone(), indices.clone(), small_spec(), Some(spec), lc).expect("loader");
        collect(&loader, 0)
    };
    let plain = batch(AugmentSpec {
        translate_frac: 0.01,
        ..AugmentSpec::none()
    });
    let mirrored = batch(AugmentSpec {
        translate_frac: 0.01,
        mirror_prob: 1.0,
        ..AugmentSpec::none()
    });
    for (p, m) in plain.iter().zip(&mirrored) {
        assert_eq!(p.indices, m.indices);
        for i in 0..m.batch_size {
            let s = &ds.samples()[m.indices[i]];
            let want = (180.0 - s.alpha_deg).rem_euclid(360.0);
            assert!(
                (m.alpha_deg[i] - want).abs() < 1e-4,
                "{} vs {want}",
                m.alpha_deg[i]
            );
            assert_eq!((p.alpha_deg[i], m.r_mm[i]), (s.alpha_deg, s.r_mm));
        }
        assert_ne!(p.images, m.images, "the mirrored patches are other images");
    }
}

#[test]
fn patches_are_fixed_per_scene_and_augmentation_changes_only_pixels() {
    let (_dir, ds) = dataset(3);
    let all: Vec<usize> = (0..ds.len()).collect();
    let mut lc = LoaderConfig::train(1, 5);
    lc.shuffle = false;
    lc.drop_last = false;
    let plain = Loader::new(ds.clone(), all.clone(), small_spec(), None, lc).expect("loader");
    let aug = Loader::new(
        ds.clone(),
        all,
        small_spec(),
        Some(AugmentSpec::default()),
        lc,
    )
    .expect("loader");
    let (p0, p1, a0) = (collect(&plain, 0), collect(&plain, 1), collect(&aug, 0));
    // Without augmentation the 3 patches of a scene are the same every epoch, and differ
    // from one another.
    assert!(p0 == p1);
    assert_ne!(p0[0].images, p0[1].images);
    for (p, a) in p0.iter().zip(&a0) {
        assert_eq!((p.indices[0], p.patches[0]), (a.indices[0], a.patches[0]));
        assert_eq!((p.alpha_deg[0], p.r_mm[0]), (a.alpha_deg[0], a.r_mm[0]));
        assert_ne!(p.images, a.images);
    }
}

#[test]
fn a_bad_file_fails_its_batch_and_names_the_row_without_shifting_others() {
    let (dir, ds) = dataset(6);
    // Corrupt scene 2's depth after opening: only its batch fails.
    std::fs::write(
        dir.path().join(&ds.samples()[2].depth),
        b"\x89PNG\r\n\x1a\nbroken",
    )
    .expect("write");
    let mut lc = LoaderConfig::eval(2);
    lc.workers = 2;
    let loader = Loader::new(ds.clone(), (0..6).collect(), small_spec(), None, lc).expect("loader");
    let results: Vec<Result<Batch, DataError>> = loader.epoch(0).collect();
    assert_eq!(results.len(), 3);
    assert!(results[0].is_ok() && results[2].is_ok());
    let err = results[1].as_ref().expect_err("batch with scene 2");
    let msg = err.to_string();
    assert!(
        msg.contains("line 4") && msg.contains("s00002") && msg.contains("depth/s00002.png"),
        "{msg}"
    );
    assert_eq!(
        results[2].as_ref().map(|b| b.indices.clone()).ok(),
        Some(vec![4, 5])
    );
}

#[test]
fn dropping_an_epoch_early_stops_the_workers_and_bad_configs_are_errors() {
    let (_dir, ds) = dataset(8);
    let all: Vec<usize> = (0..ds.len()).collect();
    let mut lc = LoaderConfig::train(2, 0);
    lc.workers = 3;
    let loader = Loader::new(
        ds.clone(),
        all.clone(),
        small_spec(),
        Some(AugmentSpec::default()),
        lc,
    )
    .expect("loader");
    for epoch in 0..3 {
        let mut it = loader.epoch(epoch);
        assert!(it.next().is_some());
        drop(it);
    }
    let mut bad = LoaderConfig::train(0, 0);
    assert!(Loader::new(ds.clone(), all.clone(), small_spec(), None, bad).is_err());
    bad.batch_size = 2;
    bad.patches_per_scene = 0;
    assert!(Loader::new(ds.clone(), all, small_spec(), None, bad).is_err());
    assert!(matches!(
        Loader::new(ds, vec![99], small_spec(), None, LoaderConfig::eval(1)),
        Err(DataError::Index { index: 99, .. })
    ));
}

#[test]
fn the_frame_cache_changes_no_batch_keeps_its_budget_and_serves_later_epochs_from_memory() {
    let (dir, ds) = dataset(6);
    // 160x120 RGB-D: 57,600 bytes of RGB and 38,400 of depth per scene.
    let frame_bytes = 160 * 120 * 3 + 160 * 120 * 2;
    let make = |cache_bytes| {
        let mut lc = LoaderConfig::train(4, 3);
        lc.patches_per_scene = 2;
        lc.cache_bytes = cache_bytes;
        augmented(&ds, lc)
    };
    let uncached = make(0);
    let full = make(data::DEFAULT_CACHE_BYTES);
    let partial = make(2 * frame_bytes + 1);
    for epoch in 0..2 {
        let want = collect(&uncached, epoch);
        assert_eq!(collect(&full, epoch), want, "full cache, epoch {epoch}");
        assert_eq!(
            collect(&partial, epoch),
            want,
            "partial cache, epoch {epoch}"
        );
    }
    assert_eq!(uncached.cached_bytes(), 0);
    assert_eq!(full.cached_bytes(), 6 * frame_bytes);
    assert_eq!(partial.cached_bytes(), 2 * frame_bytes, "within its budget");

    // With every PNG gone, the full cache still builds the epoch; the uncached loader names
    // the missing file.
    for s in ds.samples() {
        std::fs::remove_file(dir.path().join(&s.rgb)).expect("remove");
    }
    assert_eq!(collect(&full, 2), collect(&full, 2));
    let err = uncached
        .epoch(2)
        .next()
        .expect("a batch")
        .expect_err("no PNG");
    assert!(err.to_string().contains("rgb/"), "{err}");
}

#[test]
fn samples_of_a_batch_are_a_batch_of_those_samples() {
    let (_dir, ds) = dataset(9);
    let batch = collect(&augmented(&ds, LoaderConfig::train(4, 11)), 0)
        .into_iter()
        .next()
        .expect("a batch");
    let part = batch.samples(1..3).expect("inside the batch");
    assert_eq!(part.batch_size, 2);
    assert_eq!(part.input_size, batch.input_size);
    assert_eq!(part.alpha_deg, batch.alpha_deg[1..3]);
    assert_eq!(part.r_mm, batch.r_mm[1..3]);
    assert_eq!(part.indices, batch.indices[1..3]);
    assert_eq!(part.patches, batch.patches[1..3]);
    for i in 0..2 {
        assert_eq!(part.image(i), batch.image(i + 1));
    }
    assert!(part.image(2).is_none());
    assert!(batch.samples(3..5).is_none(), "past the end");
}

/// Rehearsal: another dataset's scenes appended to the training split keep their labels,
/// files and depth scale; validation and test stay the first dataset's; a dataset of another
/// task or label domain is refused, naming the key.
#[test]
fn rehearsed_scenes_join_the_training_split_with_their_own_files_and_depth_scale() {
    let (_a_dir, a) = dataset(12);
    let mut cfg = SynthConfig::for_task(Task::ClassicPih, CameraKind::Stereo);
    cfg.n = 10;
    cfg.width = 160;
    cfg.height = 120;
    cfg.seed = 2;
    let b_dir = tempfile::tempdir().expect("tmp");
    write_synthetic(&cfg, b_dir.path(), &|_, _| {}).expect("write");
    // Another depth scale, so reading a rehearsed frame with the first dataset's would show.
    let meta_path = b_dir.path().join(data::META_FILE);
    let text = std::fs::read_to_string(&meta_path).expect("read");
    let mut meta: data::DatasetMeta = toml::from_str(&text).expect("parse");
    meta.depth_scale_m *= 2.0;
    std::fs::write(&meta_path, toml::to_string(&meta).expect("toml")).expect("write");
    let b = Dataset::open(b_dir.path()).expect("open");

    let picked = [7, 0, 3];
    let mixed = (*a).clone().with_rehearsal(&b, &picked).expect("mix");
    assert_eq!(mixed.len(), a.len() + picked.len());
    assert_eq!(mixed.rehearsed(), picked.len());
    assert_eq!(a.rehearsed(), 0);
    let mut train = a.split_indices(Split::Train);
    train.extend(a.len()..a.len() + picked.len());
    assert_eq!(mixed.split_indices(Split::Train), train);
    for split in [Split::Val, Split::Test] {
        assert_eq!(mixed.split_indices(split), a.split_indices(split));
    }
    for i in 0..a.len() {
        assert_eq!(mixed.samples()[i], a.samples()[i]);
        assert_eq!(mixed.root_of(i), a.root());
        assert_eq!(
            mixed.load_frame(i).expect("frame"),
            a.load_frame(i).expect("frame")
        );
    }
    for (k, &j) in picked.iter().enumerate() {
        let (s, o) = (&mixed.samples()[a.len() + k], &b.samples()[j]);
        assert_eq!(s.id, format!("rehearsal/{}", o.id));
        assert_eq!((s.alpha_deg, s.r_mm), (o.alpha_deg, o.r_mm));
        assert_eq!(s.split, Some(Split::Train));
        assert_eq!(mixed.root_of(a.len() + k), b.root());
        let frame = mixed.load_frame(a.len() + k).expect("frame");
        assert_eq!(frame, b.load_frame(j).expect("frame"));
        assert_eq!(frame.depth_scale_m, meta.depth_scale_m);
    }
    // Rows rehearsed from a mixed dataset keep the folder each came from.
    let nested = (*a)
        .clone()
        .with_rehearsal(&mixed, &[a.len(), 0])
        .expect("nested");
    assert_eq!(
        nested.load_frame(a.len()).expect("frame"),
        b.load_frame(picked[0]).expect("frame")
    );
    assert_eq!(
        nested.load_frame(a.len() + 1).expect("frame"),
        a.load_frame(0).expect("frame")
    );
    assert_eq!(nested.rehearsed(), 2);
    // A loader over the mixed training split sees every rehearsed label.
    let loader = Loader::new(
        Arc::new(mixed),
        train.clone(),
        small_spec(),
        None,
        LoaderConfig::train(4, 5),
    )
    .expect("loader");
    let seen: Vec<f32> = collect(&loader, 0)
        .iter()
        .flat_map(|b| b.alpha_deg.clone())
        .collect();
    for &j in &picked {
        assert!(
            seen.contains(&b.samples()[j].alpha_deg),
            "rehearsed scene {j} never batched"
        );
    }

    // Another task, another label domain, an index past the end: typed errors.
    let mut other = SynthConfig::for_task(Task::MedicalPipe, CameraKind::Stereo);
    other.n = 3;
    other.width = 160;
    other.height = 120;
    let c_dir = tempfile::tempdir().expect("tmp");
    let c = write_synthetic(&other, c_dir.path(), &|_, _| {}).expect("write");
    let err = (*a).clone().with_rehearsal(&c, &[0]).expect_err("task");
    assert!(
        matches!(&err, DataError::Invalid { key, .. } if key == "task"),
        "{err}"
    );
    assert!(
        err.to_string()
            .contains(&c_dir.path().display().to_string()),
        "{err}"
    );
    meta.r_max_mm += 1.0;
    std::fs::write(&meta_path, toml::to_string(&meta).expect("toml")).expect("write");
    let wider = Dataset::open(b_dir.path()).expect("open");
    let err = (*a)
        .clone()
        .with_rehearsal(&wider, &[0])
        .expect_err("domain");
    assert!(
        matches!(&err, DataError::Invalid { key, .. } if key == "r_max_mm"),
        "{err}"
    );
    let err = (*a).clone().with_rehearsal(&b, &[10]).expect_err("index");
    assert!(
        matches!(err, DataError::Index { index: 10, len: 10 }),
        "{err}"
    );
}
