//! Loader benchmark (issue §5): samples/s at 240x240 with augmentation on, 3 patches per
//! scene, batch 16, 2 worker threads, from PNGs on disk; and the same without augmentation
//! and on the calling thread, for comparison.
//!
//! `cargo bench -p data --bench loader`

use data::{
    AugmentSpec, CameraKind, Dataset, Loader, LoaderConfig, PreprocessSpec, SynthConfig, Task,
    write_synthetic,
};
use std::sync::Arc;
use std::time::Instant;

fn main() -> anyhow::Result<()> {
    let mut cfg = SynthConfig::for_task(Task::MedicalPipe, CameraKind::Stereo);
    cfg.n = 300;
    let dir = tempfile::tempdir()?;
    write_synthetic(&cfg, dir.path(), &|_, _| {})?;
    let ds = Arc::new(Dataset::open(dir.path())?);
    let all: Vec<usize> = (0..ds.len()).collect();
    let spec = PreprocessSpec::default();
    for (name, augment, workers) in [
        ("augment on, 2 workers", Some(AugmentSpec::default()), 2),
        ("augment on, 1 worker", Some(AugmentSpec::default()), 1),
        ("augment off, 2 workers", None, 2),
        ("augment on, caller thread", Some(AugmentSpec::default()), 0),
    ] {
        let mut lc = LoaderConfig::train(16, 7);
        lc.workers = workers;
        let loader = Loader::new(ds.clone(), all.clone(), spec.clone(), augment, lc)?;
        let t0 = Instant::now();
        let mut samples = 0usize;
        let mut sum = 0f64;
        for epoch in 0..2 {
            for batch in loader.epoch(epoch) {
                let b = batch?;
                samples += b.batch_size;
                sum += b.images[0] as f64;
            }
        }
        let s = t0.elapsed().as_secs_f64();
        println!(
            "loader {name}: {samples} samples of 4x240x240 in {s:.2} s = {:.0} samples/s (checksum {sum:.3})",
            samples as f64 / s
        );
    }
    Ok(())
}
