//! `data::merge`: every scene of every source in one new dataset, with its labels, its images
//! and its split; sources that disagree on the format are refused, naming the key.
#![allow(clippy::expect_used)] // test helpers outside #[test] fns

use data::{
    CameraKind, DataError, Dataset, META_FILE, SAMPLES_FILE, Sample, Split, SynthConfig, Task,
    check, merge, samples_csv, write_synthetic,
};
use std::path::Path;

fn synth(n: usize, seed: u64, dir: &Path) -> Dataset {
    let mut cfg = SynthConfig::for_task(Task::MedicalPipe, CameraKind::Stereo);
    cfg.n = n;
    cfg.seed = seed;
    cfg.width = 96;
    cfg.height = 72;
    write_synthetic(&cfg, dir, &|_, _| {}).expect("write")
}

/// Two source folders and one for the output.
fn dirs() -> [tempfile::TempDir; 3] {
    [(); 3].map(|()| tempfile::tempdir().expect("tmp"))
}

fn key_of(e: &DataError) -> Option<&str> {
    match e {
        DataError::Invalid { key, .. } => Some(key),
        _ => None,
    }
}

#[test]
fn merged_scenes_keep_their_labels_images_and_splits() {
    let [a_dir, b_dir, out] = dirs();
    let a = synth(7, 1, a_dir.path());
    synth(5, 2, b_dir.path());
    // The second source names no splits: its ids decide them, and the merge must keep those
    // although it renames the ids.
    let b_csv = b_dir.path().join(SAMPLES_FILE);
    let rows: Vec<Sample> = Dataset::open(b_dir.path())
        .expect("open")
        .samples()
        .iter()
        .map(|s| Sample {
            split: None,
            ..s.clone()
        })
        .collect();
    std::fs::write(&b_csv, samples_csv(&rows)).expect("write");
    let b = Dataset::open(b_dir.path()).expect("open");
    assert!(b.samples().iter().all(|s| s.split.is_none()));

    let merged_dir = out.path().join("merged");
    let report = merge(&[a_dir.path(), b_dir.path()], &merged_dir).expect("merge");
    assert_eq!(report.scenes, vec![7, 5]);
    assert!(check(&merged_dir).is_empty(), "{:?}", check(&merged_dir));
    let m = Dataset::open(&merged_dir).expect("open merged");
    assert_eq!(m.len(), 12);
    for (k, src) in [&a, &b].into_iter().enumerate() {
        let offset = if k == 0 { 0 } else { a.len() };
        for (i, s) in src.samples().iter().enumerate() {
            let t = &m.samples()[offset + i];
            assert_eq!(t.id, format!("p{k}/{}", s.id));
            assert_eq!((t.alpha_deg, t.r_mm), (s.alpha_deg, s.r_mm));
            assert_eq!(t.split, Some(s.effective_split()), "{}", t.id);
            assert_eq!(
                m.load_frame(offset + i).expect("frame"),
                src.load_frame(i).expect("frame")
            );
        }
    }
    let count = |split| {
        m.samples()
            .iter()
            .filter(|s| s.split == Some(split))
            .count()
    };
    assert_eq!(
        report.splits,
        [count(Split::Train), count(Split::Val), count(Split::Test)]
    );
    assert_eq!(report.splits.iter().sum::<usize>(), 12);
    assert_eq!(m.meta().task, a.meta().task);
    let description = m.meta().description.clone().unwrap_or_default();
    assert!(
        description.contains("7 scenes") && description.contains("5 scenes"),
        "{description}"
    );
    // The result is a dataset of its own: the sources can go.
    drop((a_dir, b_dir));
    assert!(check(&merged_dir).is_empty());
}

#[test]
fn sources_that_disagree_or_an_occupied_folder_are_refused() {
    let [a_dir, b_dir, out] = dirs();
    synth(3, 1, a_dir.path());
    synth(3, 2, b_dir.path());

    let one = merge(&[a_dir.path()], &out.path().join("x")).expect_err("one source");
    assert_eq!(key_of(&one), Some("sources"));

    // The same dataset twice is fine (the ids are prefixed); into a folder with files, not.
    std::fs::write(out.path().join("keep.txt"), b"user's file").expect("write");
    let busy = merge(&[a_dir.path(), a_dir.path()], out.path()).expect_err("not empty");
    assert_eq!(key_of(&busy), Some("out"));
    assert!(out.path().join("keep.txt").exists());
    let twice = out.path().join("twice");
    merge(&[a_dir.path(), a_dir.path()], &twice).expect("the same dataset twice");
    assert_eq!(Dataset::open(&twice).expect("open").len(), 6);

    // Another depth scale: the key is named, and nothing is written.
    let meta_path = b_dir.path().join(META_FILE);
    let text = std::fs::read_to_string(&meta_path).expect("read");
    let mut meta: data::DatasetMeta = toml::from_str(&text).expect("parse");
    meta.depth_scale_m *= 2.0;
    std::fs::write(&meta_path, toml::to_string(&meta).expect("toml")).expect("write");
    let target = out.path().join("y");
    let e = merge(&[a_dir.path(), b_dir.path()], &target).expect_err("depth scale");
    assert_eq!(key_of(&e), Some("depth_scale_m"), "{e}");
    assert!(
        e.to_string().contains(&meta_path.display().to_string()),
        "{e}"
    );
    assert!(!target.exists());

    // An image missing (opening a dataset reads no image): the copy fails, and the folder the
    // merge made goes with it.
    let lost = Dataset::open(a_dir.path()).expect("open").samples()[2]
        .depth
        .clone();
    std::fs::remove_file(a_dir.path().join(&lost)).expect("remove");
    let e = merge(&[a_dir.path(), a_dir.path()], &target).expect_err("missing file");
    assert!(matches!(e, DataError::Io { .. }), "{e}");
    assert!(!target.exists());
}
