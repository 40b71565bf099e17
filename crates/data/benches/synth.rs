//! Generation benchmark (issue §2): the wall time to write 2,500 scenes of 320x240 with
//! `write_synthetic` (render + depth model + PNG encode + atomic writes, all cores), and the
//! render-only time per scene on one thread.
//!
//! `cargo bench -p data --bench synth` (set `PIH_BENCH_N` for another scene count).

use data::{Background, CameraKind, SynthConfig, SyntheticCell, Task, write_synthetic};
use std::time::Instant;

fn main() -> anyhow::Result<()> {
    let n: usize = std::env::var("PIH_BENCH_N")
        .ok()
        .and_then(|s| s.parse().ok())
        .unwrap_or(2500);
    println!(
        "threads: {} (rayon), scenes per run: {n}, 320x240",
        rayon::current_num_threads()
    );
    for (task, camera, background) in [
        (Task::MedicalPipe, CameraKind::Stereo, Background::Flat),
        (Task::ClassicPih, CameraKind::Lidar, Background::Cluttered),
    ] {
        let mut cfg = SynthConfig::for_task(task, camera);
        cfg.background = background;
        cfg.n = n;
        let dir = tempfile::tempdir()?;
        let t0 = Instant::now();
        let ds = write_synthetic(&cfg, dir.path(), &|_, _| {})?;
        let s = t0.elapsed().as_secs_f64();
        println!(
            "write_synthetic {task} {camera} {background}: {} scenes in {s:.1} s ({:.0} scenes/s)",
            ds.len(),
            ds.len() as f64 / s
        );
        let cell = SyntheticCell::new(cfg)?;
        let m = 100u64;
        let t0 = Instant::now();
        let mut checksum = 0u64;
        for i in 0..m {
            let (f, _) = cell.scene(i);
            checksum = checksum.wrapping_add(f.rgb[f.rgb.len() / 2] as u64);
        }
        let per = t0.elapsed().as_secs_f64() / m as f64;
        println!(
            "  render only, one thread: {:.1} ms/scene (checksum {checksum})",
            per * 1e3
        );
    }
    Ok(())
}
