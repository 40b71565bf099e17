//! The generator: label distributions match their configured ranges, the same seed gives
//! byte-identical files whatever the thread count, and the sensors behave as documented.
#![allow(clippy::expect_used)] // test helpers outside #[test] fns

use data::{
    Background, CameraKind, Dataset, Split, SynthConfig, SyntheticCell, Task, check,
    write_synthetic,
};
use std::collections::BTreeMap;
use std::path::Path;

fn chi2(counts: &[usize]) -> f64 {
    let n: usize = counts.iter().sum();
    let e = n as f64 / counts.len() as f64;
    counts.iter().map(|&c| (c as f64 - e).powi(2) / e).sum()
}

fn label_stats(cfg: SynthConfig, lo: f32, hi: f32) {
    let cell = SyntheticCell::new(cfg.clone()).expect("config");
    let m = cell.meta();
    assert_eq!((m.r_min_mm, m.r_max_mm), (lo, hi), "{:?}", cfg.task);
    let n = 20_000u64;
    let (mut a_bins, mut r_bins) = (vec![0usize; 36], vec![0usize; 20]);
    let (mut r_lo, mut r_hi) = (f32::INFINITY, f32::NEG_INFINITY);
    let mut quad = [0usize; 4];
    for i in 0..n {
        let l = cell.label(i);
        assert!((0.0..360.0).contains(&l.alpha_deg), "{l:?}");
        assert!((lo..=hi).contains(&l.r_mm), "{l:?}");
        a_bins[((l.alpha_deg / 10.0) as usize).min(35)] += 1;
        r_bins[(((l.r_mm - lo) / (hi - lo) * 20.0) as usize).min(19)] += 1;
        quad[((l.alpha_deg / 90.0) as usize).min(3)] += 1;
        r_lo = r_lo.min(l.r_mm);
        r_hi = r_hi.max(l.r_mm);
    }
    // Chi-square critical values at p = 0.001: 35 dof 66.6, 19 dof 43.8.
    assert!(
        chi2(&a_bins) < 66.6,
        "alpha not uniform: chi2 {}",
        chi2(&a_bins)
    );
    assert!(
        chi2(&r_bins) < 43.8,
        "r not uniform: chi2 {}",
        chi2(&r_bins)
    );
    let span = hi - lo;
    assert!(
        r_lo < lo + 0.002 * span && r_hi > hi - 0.002 * span,
        "{r_lo} {r_hi}"
    );
    assert!(quad.iter().all(|&q| q > 4700 && q < 5300), "{quad:?}");
}

#[test]
fn labels_are_uniform_over_the_configured_ranges() {
    // `docs/SPEC.md` §2 defaults.
    label_stats(
        SynthConfig::for_task(Task::ClassicPih, CameraKind::Stereo),
        0.0,
        9.0,
    );
    label_stats(
        SynthConfig::for_task(Task::MedicalPipe, CameraKind::Lidar),
        1.5,
        6.0,
    );
    label_stats(
        SynthConfig::for_task(Task::ElectricWire, CameraKind::Stereo),
        0.0,
        3.0,
    );
    // Other peg sizes derive the classic range: 16/20 mm → (20 + 16)/2 = 18 mm.
    let mut big = SynthConfig::for_task(Task::ClassicPih, CameraKind::Lidar);
    big.peg_diameter_mm = 16.0;
    big.hole_diameter_mm = 20.0;
    label_stats(big.clone(), 0.0, 18.0);
    assert_eq!(
        SyntheticCell::new(big).expect("cfg").meta().in_threshold_mm,
        2.0
    );
    // Overrides.
    let mut wire = SynthConfig::for_task(Task::ElectricWire, CameraKind::Lidar);
    wire.r_min_mm = Some(0.5);
    wire.r_max_mm = Some(4.5);
    label_stats(wire, 0.5, 4.5);
}

#[test]
fn bad_configs_are_errors() {
    let mut c = SynthConfig::for_task(Task::ClassicPih, CameraKind::Stereo);
    c.r_min_mm = Some(5.0);
    c.r_max_mm = Some(4.0);
    assert!(SyntheticCell::new(c).is_err());
    let mut c = SynthConfig::for_task(Task::ClassicPih, CameraKind::Stereo);
    c.hole_diameter_mm = 6.0;
    let err = SyntheticCell::new(c).expect_err("hole smaller than peg");
    assert!(err.to_string().contains("hole_diameter_mm"), "{err}");
    let mut c = SynthConfig::for_task(Task::MedicalPipe, CameraKind::Stereo);
    c.width = 0;
    assert!(SyntheticCell::new(c).is_err());
}

fn files(dir: &Path) -> BTreeMap<String, Vec<u8>> {
    let mut out = BTreeMap::new();
    for sub in ["", "rgb", "depth"] {
        for e in std::fs::read_dir(dir.join(sub)).expect("read_dir") {
            let p = e.expect("entry").path();
            if p.is_file() {
                let key = p.strip_prefix(dir).expect("prefix").display().to_string();
                out.insert(key, std::fs::read(&p).expect("read"));
            }
        }
    }
    out
}

fn write_with_threads(cfg: &SynthConfig, dir: &Path, threads: usize) -> Dataset {
    let pool = rayon::ThreadPoolBuilder::new()
        .num_threads(threads)
        .build()
        .expect("pool");
    pool.install(|| write_synthetic(cfg, dir, &|_, _| {}).expect("write"))
}

#[test]
fn same_seed_gives_byte_identical_files_whatever_the_threads() {
    let mut cfg = SynthConfig::for_task(Task::MedicalPipe, CameraKind::Stereo);
    cfg.background = Background::Cluttered;
    cfg.n = 12;
    cfg.seed = 42;
    let (a, b, c) = (
        tempfile::tempdir().expect("tmp"),
        tempfile::tempdir().expect("tmp"),
        tempfile::tempdir().expect("tmp"),
    );
    write_with_threads(&cfg, a.path(), 1);
    let ds = write_with_threads(&cfg, b.path(), 3);
    let (fa, fb) = (files(a.path()), files(b.path()));
    assert_eq!(fa.len(), 2 + 2 * 12);
    assert!(fa == fb, "files differ between 1 and 3 threads");
    // Another seed changes the images (and the labels).
    cfg.seed = 43;
    write_with_threads(&cfg, c.path(), 2);
    let fc = files(c.path());
    assert_ne!(fa.get("rgb/s00000.png"), fc.get("rgb/s00000.png"));
    // What is on disk is exactly what the cell renders, and the labels round-trip.
    cfg.seed = 42;
    let cell = SyntheticCell::new(cfg).expect("cfg");
    for i in [0usize, 7, 11] {
        let (frame, label) = cell.scene(i as u64);
        assert_eq!(ds.load_frame(i).expect("frame"), frame);
        let s = &ds.samples()[i];
        assert_eq!((s.alpha_deg, s.r_mm), (label.alpha_deg, label.r_mm));
        assert!(s.split.is_some());
    }
    assert!(check(b.path()).is_empty());
    let m = ds.meta();
    assert_eq!(
        (m.task, m.camera, m.width, m.height),
        (Task::MedicalPipe, CameraKind::Stereo, Some(320), Some(240))
    );
    assert_eq!(m.depth_scale_m, 0.0001);
    let n_split: usize = [Split::Train, Split::Val, Split::Test]
        .iter()
        .map(|&s| ds.split_indices(s).len())
        .sum();
    assert_eq!(n_split, 12);
}

#[test]
fn render_at_is_deterministic_and_follows_the_label() {
    let cell = SyntheticCell::new(SynthConfig::for_task(Task::ClassicPih, CameraKind::Lidar))
        .expect("cfg");
    let a = cell.render_at(45.0, 3.0, 9);
    assert_eq!(a, cell.render_at(45.0, 3.0, 9));
    assert_eq!(a, cell.render_at(405.0, 3.0, 9), "alpha wraps at 360");
    let b = cell.render_at(225.0, 3.0, 9);
    let differing = a.rgb.iter().zip(&b.rgb).filter(|(x, y)| x != y).count();
    // Same light, colours and jitter; only the relative position changed.
    assert!(differing > 500, "{differing}");
}

fn invalid_fraction(task: Task, camera: CameraKind) -> f64 {
    let cell = SyntheticCell::new(SynthConfig::for_task(task, camera)).expect("cfg");
    let mut invalid = 0usize;
    let mut total = 0usize;
    for i in 0..8 {
        let (f, _) = cell.scene(i);
        let d = f.depth.expect("depth");
        invalid += d.iter().filter(|&&v| v == 0).count();
        total += d.len();
        // Valid depths lie in the sensor's range.
        let [lo, hi] = match camera {
            CameraKind::Stereo => data::STEREO_RANGE_MM,
            CameraKind::Lidar => data::LIDAR_RANGE_MM,
        };
        for &v in d.iter().filter(|&&v| v > 0) {
            let mm = v as f32 * f.depth_scale_m * 1000.0;
            assert!(mm >= lo - 10.0 && mm <= hi + 10.0, "{mm} mm");
        }
    }
    invalid as f64 / total as f64
}

#[test]
fn stereo_loses_more_depth_than_lidar() {
    for task in Task::ALL {
        let s = invalid_fraction(task, CameraKind::Stereo);
        let l = invalid_fraction(task, CameraKind::Lidar);
        assert!(s > l + 0.03, "{task}: stereo {s:.3} vs lidar {l:.3}");
        assert!(l < 0.25 && s < 0.6, "{task}: stereo {s:.3}, lidar {l:.3}");
    }
}

/// Fractions of pixels whose depth lies in the band 4–12 cm: over the central 240x240 window
/// and over the 30x30 pixels around the tip (the image centre).
fn band_fractions(task: Task, camera: CameraKind) -> (f64, f64) {
    let mut cfg = SynthConfig::for_task(task, camera);
    cfg.background = Background::Cluttered;
    let cell = SyntheticCell::new(cfg).expect("cfg");
    let (mut kept, mut total, mut kept_c, mut total_c) = (0usize, 0usize, 0usize, 0usize);
    for i in 0..12 {
        let (f, _) = cell.scene(i);
        let d = f.depth.expect("depth");
        for y in 0..240usize {
            for x in 40..280usize {
                let raw = d[y * 320 + x];
                let z = raw as f32 * f.depth_scale_m;
                let ok = raw > 0 && (0.04..=0.12).contains(&z);
                total += 1;
                kept += ok as usize;
                if x.abs_diff(160) < 15 && y.abs_diff(120) < 15 {
                    total_c += 1;
                    kept_c += ok as usize;
                }
            }
        }
    }
    (kept as f64 / total as f64, kept_c as f64 / total_c as f64)
}

#[test]
fn a_depth_band_separates_the_part_from_a_cluttered_background() {
    for task in Task::ALL {
        let (all_l, centre_l) = band_fractions(task, CameraKind::Lidar);
        let (_, centre_s) = band_fractions(task, CameraKind::Stereo);
        // The band removes most of the frame (background, clutter) but keeps the tip region,
        // and noisy stereo depth loses more of the tip region than lidar (thesis Fig. 5.6).
        assert!(all_l < 0.6, "{task}: {all_l:.2} of the frame kept");
        assert!(
            centre_l > 0.8,
            "{task}: lidar keeps {centre_l:.2} of the tip region"
        );
        assert!(
            centre_s < centre_l,
            "{task}: stereo {centre_s:.2} vs lidar {centre_l:.2}"
        );
    }
}

#[test]
fn rewriting_a_dataset_interrupted_never_leaves_old_labels_beside_new_images() {
    // Regression: `synth --out` onto an existing dataset wrote in place, so a crash left the
    // old samples.csv describing new PNGs.
    let dir = tempfile::tempdir().expect("tempdir");
    let out = dir.path().join("ds");
    let mut cfg = SynthConfig::for_task(Task::ClassicPih, CameraKind::Stereo);
    (cfg.width, cfg.height, cfg.n, cfg.seed) = (64, 48, 70, 1);
    write_synthetic(&cfg, &out, &|_, _| {}).expect("first write");
    cfg.seed = 2;
    // "Crash" after the first chunk of 64 new scenes is on disk.
    let crashed = std::panic::catch_unwind(|| {
        write_synthetic(&cfg, &out, &|done, _| assert!(done < 64, "crash"))
    });
    assert!(crashed.is_err());
    assert!(
        !out.join("samples.csv").exists(),
        "old labels survived next to new images"
    );
    assert!(Dataset::open(&out).is_err());
    // Run again to the end: a whole, consistent dataset of the new seed.
    let ds = write_synthetic(&cfg, &out, &|_, _| {}).expect("rewrite");
    let fresh = dir.path().join("fresh");
    let reference = write_synthetic(&cfg, &fresh, &|_, _| {}).expect("reference");
    assert_eq!(ds.samples(), reference.samples());
    assert_eq!(files(&out), files(&fresh));
}

/// The robot at `height_mm` above the surface, `(x, y)` mm off the hole in the insertion
/// frame, tool aligned with the hole, the peg tip exactly at the tool.
fn state_at(x_mm: f64, y_mm: f64, height_mm: f64) -> data::PegState {
    let pose = nalgebra::Isometry3::translation(x_mm * 1e-3, y_mm * 1e-3, -height_mm * 1e-3);
    data::PegState {
        hole_from_tool: pose,
        hole_from_tip: pose,
    }
}

fn mean_abs_diff(a: &[u8], b: &[u8]) -> f64 {
    a.iter()
        .zip(b)
        .map(|(&x, &y)| f64::from(x.abs_diff(y)))
        .sum::<f64>()
        / a.len() as f64
}

fn median_depth_mm(f: &data::RgbdFrame) -> f64 {
    let mut d: Vec<u16> = f
        .depth
        .as_deref()
        .expect("depth")
        .iter()
        .copied()
        .filter(|&v| v > 0)
        .collect();
    d.sort_unstable();
    f64::from(d[d.len() / 2]) * f64::from(f.depth_scale_m) * 1e3
}

#[test]
fn a_trial_keeps_one_scene_and_frames_differ_by_noise_and_pose_only() {
    for task in [Task::ClassicPih, Task::MedicalPipe] {
        let mut cfg = SynthConfig::for_task(task, CameraKind::Stereo);
        cfg.background = Background::Cluttered;
        let cell = SyntheticCell::new(cfg).expect("cfg");
        let trial = cell.trial_camera(5);
        let here = state_at(2.0, -1.0, 0.0);
        let (f0, f1) = (trial.render(&here, 0), trial.render(&here, 1));
        assert_eq!(f0, trial.render(&here, 0), "deterministic per frame");
        assert_ne!(f0.rgb, f1.rgb, "every frame has its own sensor noise");
        // Consecutive frames: noise and a ±3 % exposure flicker only.
        let same_scene = mean_abs_diff(&f0.rgb, &f1.rgb);
        // Another trial: another part, light, colours, clutter and mount.
        let other = mean_abs_diff(&f0.rgb, &cell.trial_camera(6).render(&here, 0).rgb);
        assert!(
            same_scene < 6.0,
            "{task}: consecutive frames differ by {same_scene}"
        );
        assert!(
            other > 4.0 * same_scene,
            "{task}: another trial {other} vs the same {same_scene}"
        );
        // A 1 mm move of the robot changes the image more than the noise does.
        let moved = mean_abs_diff(&f0.rgb, &trial.render(&state_at(3.0, -1.0, 0.0), 1).rgb);
        assert!(moved > same_scene, "{task}: moved {moved} vs {same_scene}");
    }
}

#[test]
fn the_rendered_tip_height_follows_the_robot() {
    let mut cfg = SynthConfig::for_task(Task::ClassicPih, CameraKind::Lidar);
    cfg.pose_jitter_deg = 0.0;
    cfg.pose_jitter_mm = 0.0;
    let tilt = f64::from(cfg.camera_tilt_deg).to_radians();
    let cell = SyntheticCell::new(cfg).expect("cfg");
    let trial = cell.trial_camera(3);
    let low = state_at(3.0, 1.0, 0.5);
    let high = state_at(3.0, 1.0, 5.5);
    // The camera rides on the tool: raising the robot 5 mm moves the part and the table (most
    // of the image) farther. A pixel whose ray meets them at an angle φ from their normal sees
    // them 5 / cos φ mm deeper: 5 / cos(tilt) = 5.8 mm on the optical axis, within 5..6.5 mm
    // over the frame.
    let rise = median_depth_mm(&trial.render(&high, 0)) - median_depth_mm(&trial.render(&low, 0));
    assert!((5.0..6.5).contains(&rise), "rise {rise} mm");
    // The surface point under the tip is 0.5 mm resp. 5.5 mm below it, seen as such.
    for (state, h) in [(low, 0.5), (high, 5.5)] {
        let tip = state.hole_from_tip.translation.vector;
        let (_, _, z_tip) = trial.project(&state, &tip).expect("tip in view");
        let below = nalgebra::Vector3::new(tip.x, tip.y, 0.0);
        let (_, _, z_surface) = trial.project(&state, &below).expect("surface in view");
        assert!(
            (f64::from(z_surface - z_tip) - h * tilt.cos()).abs() < 0.05,
            "{h} mm: {z_tip} → {z_surface}"
        );
    }
}
