//! The renderer's end-to-end checks: format, determinism, the label's geometry, the
//! opening, the camera's optics, the config's reach, and its difference from the others.

use super::*;
use crate::layout::{M_BORE, M_CONNECTOR, M_FLOOR, M_LUMEN, M_PEG, M_PLATE, M_TIP};
use crate::raster::NONE;
use data::{Background, Colours, Task};

fn small(task: Task, camera: CameraKind) -> SynthConfig {
    let mut cfg = SynthConfig::for_task(task, camera);
    cfg.width = 160;
    cfg.height = 120;
    cfg
}

/// `r`'s value, or a test failure naming `what` failed and why.
fn ok<T, E: std::fmt::Display>(r: Result<T, E>, what: &str) -> T {
    match r {
        Ok(v) => v,
        Err(e) => panic!("{what}: {e}"),
    }
}

fn cell(cfg: SynthConfig) -> RasterCell {
    ok(RasterCell::new(cfg), "RasterCell::new")
}

/// Renders scene `index` of `c` as `scene` would, keeping the materials `keep` accepts.
fn rendered(c: &RasterCell, index: u64, keep: impl Fn(u8) -> bool) -> (Rendered, Label) {
    let mut rng = c.rng(index);
    let label = c.draw_label(&mut rng);
    (c.render(label, &mut rng, keep), label)
}

fn material(r: &Rendered, i: usize) -> Option<u8> {
    let t = r.g.tri[i];
    (t != NONE).then(|| r.scene.mesh.mat[t as usize])
}

fn mean_abs_diff(a: &[u8], b: &[u8]) -> f64 {
    a.iter()
        .zip(b)
        .map(|(x, y)| f64::from(x.abs_diff(*y)))
        .sum::<f64>()
        / a.len() as f64
}

#[test]
fn scenes_are_deterministic_labelled_and_in_the_datasets_format() {
    for task in Task::ALL {
        for camera in [CameraKind::Stereo, CameraKind::Lidar] {
            let c = cell(small(task, camera));
            let (lo, hi) = c.config().r_range_mm();
            for i in 0..3u64 {
                let (a, la) = c.scene(i);
                let (b, lb) = c.scene(i);
                assert_eq!((&a, la), (&b, lb), "{task} {camera} #{i} not deterministic");
                assert!(a.validate().is_ok());
                assert_eq!((a.width, a.height), (160, 120));
                assert_eq!(a.depth_scale_m, SceneSource::meta(&c).depth_scale_m);
                assert!((0.0..360.0).contains(&la.alpha_deg) && (lo..=hi).contains(&la.r_mm));
                let depth = a.depth.as_deref().unwrap_or(&[]);
                let mut mm: Vec<f32> = depth
                    .iter()
                    .filter(|&&d| d > 0)
                    .map(|&d| f32::from(d) * a.depth_scale_m * 1000.0)
                    .collect();
                assert!(mm.len() > depth.len() / 2, "{task} {camera}: few depths");
                mm.sort_by(f32::total_cmp);
                let median = mm[mm.len() / 2];
                assert!(
                    (50.0..250.0).contains(&median),
                    "{task} {camera}: {median} mm"
                );
                // A picture, not a flat field.
                let mean = a.rgb.iter().map(|&v| f64::from(v)).sum::<f64>() / a.rgb.len() as f64;
                assert!(
                    (15.0..240.0).contains(&mean),
                    "{task} {camera}: mean {mean}"
                );
            }
            assert_ne!(c.scene(0).0, c.scene(1).0);
        }
    }
}

#[test]
fn the_tip_is_where_the_label_says_and_the_camera_sees_it() {
    for task in Task::ALL {
        let mut cfg = small(task, CameraKind::Lidar);
        cfg.colours = Colours::Random;
        let c = cell(cfg.clone());
        let intr = c.meta.intrinsics;
        for i in 0..6u64 {
            let (r, label) = rendered(&c, i, |_| true);
            let tip = r.scene.tip;
            // The label is the tip's offset in the insertion frame (frames' convention).
            let polar = frames::polar(&nalgebra::Vector2::new(f64::from(tip.x), f64::from(tip.y)));
            let da = (polar.alpha_rad.to_degrees() as f32 - label.alpha_deg + 540.0)
                .rem_euclid(360.0)
                - 180.0;
            assert!(
                da.abs() < 1e-2,
                "{task}: alpha {} vs {}",
                polar.alpha_rad,
                label.alpha_deg
            );
            assert!((polar.r as f32 - label.r_mm).abs() < 1e-3);
            // Above the rim, tilted by no more than the largest bend.
            assert!(tip.z <= 0.0);
            let turn = r.scene.tip_axis.z.clamp(-1.0, 1.0).acos().to_degrees();
            assert!(turn <= cfg.max_bend_deg + 1e-2 || !task.is_flexible());
            if !task.is_flexible() {
                assert!(turn < 1e-3);
            }
            // The mesh's tip face is centred there.
            let (u, v, z) = r.cam.project(&tip).unwrap_or((-1.0, -1.0, 0.0));
            assert!(
                (u - intr.cx).abs() < 0.35 * cfg.width as f32
                    && (v - intr.cy).abs() < 0.35 * cfg.height as f32,
                "{task} #{i}: tip at ({u}, {v})"
            );
            // The first surface on the tip's line of sight is the peg's own (a ray at the
            // camera's tilt crosses up to twice the peg's diameter of its body): at the
            // pixel the tip falls in, or for a peg a pixel or two wide (the wire), at one of
            // its neighbours, whose centres may fall either side of it.
            let w = cfg.width as usize;
            let reach = 2.5 * cfg.peg_diameter_mm + 1.0;
            let sees_peg = |px: usize| {
                let seen = r.g.z[px];
                seen > z - reach
                    && seen < z + 0.5
                    && matches!(material(&r, px), Some(M_PEG | M_TIP | M_LUMEN))
            };
            let px = v as usize * w + u as usize;
            let wide = intr.fx * cfg.peg_diameter_mm / z > 6.0;
            let near: Vec<usize> = if wide {
                vec![px]
            } else {
                (v as usize - 1..=v as usize + 1)
                    .flat_map(|y| (u as usize - 1..=u as usize + 1).map(move |x| y * w + x))
                    .collect()
            };
            assert!(
                near.iter().any(|&p| sees_peg(p)),
                "{task} #{i}: {:?} at depth {} mm at the tip ({z} mm)",
                material(&r, px),
                r.g.z[px]
            );
            let seen = r.g.z[px];
            // And the sensor's depth there is the peg's, where the peg is wide enough in the
            // image for the pixel not to be an edge's mixed one.
            let d = r.frame.depth_m(u as u32, v as u32);
            if let (Some(d), true) = (d, wide) {
                assert!(
                    (d * 1000.0 - seen).abs() < 0.15 * reach + 1.0,
                    "{task} #{i}: {d} m"
                );
            }
        }
    }
}

#[test]
fn the_opening_has_the_tasks_diameter_and_the_camera_sees_into_it() {
    // Without the peg and the gripper, every line of sight through the rim's plane inside the
    // bore's radius goes deeper; just outside the chamfer, it ends on the top.
    let part = |m: u8| matches!(m, 0..=4);
    for task in Task::ALL {
        let mut cfg = SynthConfig::for_task(task, CameraKind::Stereo);
        cfg.background = Background::Cluttered;
        let c = cell(cfg.clone());
        for i in 0..4u64 {
            let (r, _) = rendered(&c, i, part);
            let o = r.scene.opening;
            let eye = r.scene.camera.translation.vector;
            let (mut inside, mut deep, mut top) = (0, 0, 0);
            for y in 0..cfg.height as usize {
                for x in 0..cfg.width as usize {
                    let far = r.cam.unproject(x as f32 + 0.5, y as f32 + 0.5, 1.0);
                    let dir = far - eye;
                    if dir.z <= 1e-6 {
                        continue;
                    }
                    // Where the line of sight crosses the rim's plane (z = 0), at camera
                    // depth `zc`.
                    let t = -eye.z / dir.z;
                    let cross = eye + dir * t;
                    let (rc, zc) = (cross.xy().norm(), t);
                    let px = y * cfg.width as usize + x;
                    let seen = r.g.z[px];
                    if rc < o.r_mm - 0.05 {
                        inside += 1;
                        assert!(seen > zc + 1e-3, "{task} #{i}: ({x}, {y}) {seen} vs {zc}");
                        if rc < 0.5 * o.r_mm {
                            deep += 1;
                            assert!(seen > zc + 0.3, "{task} #{i}: ({x}, {y}) {seen} vs {zc}");
                            assert!(matches!(material(&r, px), Some(M_BORE | M_FLOOR)));
                        }
                    } else if rc > o.r_mm + o.chamfer_mm + 0.05 && rc < o.flat_to_mm - 0.3 {
                        top += 1;
                        assert!((seen - zc).abs() < 0.02, "{task} #{i}: {seen} vs {zc}");
                        assert!(matches!(material(&r, px), Some(M_PLATE | M_CONNECTOR)));
                    }
                }
            }
            assert!(
                inside >= 8 && deep >= 2 && top >= 20,
                "{task} #{i}: {inside} {deep} {top}"
            );
        }
    }
}

#[test]
fn the_pictures_differ_from_both_other_renderers_but_the_format_does_not() {
    for (task, camera) in [
        (Task::MedicalPipe, CameraKind::Stereo),
        (Task::ClassicPih, CameraKind::Lidar),
        (Task::ElectricWire, CameraKind::Stereo),
    ] {
        let cfg = small(task, camera);
        let ours = cell(cfg.clone());
        let pih = ok(SyntheticCell::new(cfg.clone()), "SyntheticCell::new");
        let alt = ok(altcell::AltCell::new(cfg), "AltCell::new");
        let key = |m: DatasetMeta| (m.intrinsics, m.depth_scale_m, m.r_max_mm, m.in_threshold_mm);
        let m = SceneSource::meta(&ours);
        assert_eq!(key(m.clone()), key(SceneSource::meta(&pih)));
        assert_eq!(key(m), key(SceneSource::meta(&alt)));
        for i in 0..2 {
            let (a, _) = ours.scene(i);
            let (p, _) = SceneSource::scene(&pih, i);
            let (b, _) = SceneSource::scene(&alt, i);
            assert_eq!(a.rgb.len(), p.rgb.len());
            let (dp, db) = (mean_abs_diff(&a.rgb, &p.rgb), mean_abs_diff(&a.rgb, &b.rgb));
            assert!(dp > 5.0 && db > 5.0, "{task} #{i}: {dp} {db}");
        }
    }
}

/// The peg's mean width in pixels on the nine image rows about a point 8 mm up its axis
/// from the tip, and the width `fx D / z` a pinhole gives it there.
fn peg_width(cfg: &SynthConfig) -> (f32, f32) {
    let c = cell(cfg.clone());
    let (r, _) = rendered(&c, 0, |_| true);
    let p = r.scene.tip - r.scene.tip_axis * 8.0;
    let (u, v, z) = r.cam.project(&p).unwrap_or((0.0, 0.0, 1.0));
    let w = cfg.width as usize;
    let mut sum = 0.0;
    for y in v as usize - 4..=v as usize + 4 {
        let is_peg = |x: usize| material(&r, y * w + x) == Some(M_PEG);
        assert!(is_peg(u as usize), "{cfg:?}");
        let (mut lo, mut hi) = (u as usize, u as usize);
        while lo > 0 && is_peg(lo - 1) {
            lo -= 1;
        }
        while hi + 1 < w && is_peg(hi + 1) {
            hi += 1;
        }
        sum += (hi - lo + 1) as f32;
    }
    (sum / 9.0, c.meta.intrinsics.fx * cfg.peg_diameter_mm / z)
}

#[test]
fn focal_length_and_camera_distance_scale_the_peg_in_the_image() {
    let mut base = SynthConfig::for_task(Task::ClassicPih, CameraKind::Stereo);
    (base.width, base.height) = (640, 480);
    base.pose_jitter_deg = 0.0;
    base.pose_jitter_mm = 0.0;
    let mut widths = Vec::new();
    for (focal, distance) in [
        (1.0, 85.0),
        (1.1, 85.0),
        (0.9, 85.0),
        (1.0, 70.0),
        (1.0, 75.0),
        (1.0, 100.0),
    ] {
        let cfg = SynthConfig {
            focal_scale: focal,
            camera_distance_mm: distance,
            ..base.clone()
        };
        let (seen, pinhole) = peg_width(&cfg);
        assert!(
            (seen - pinhole).abs() < 1.0 + 0.03 * pinhole,
            "focal {focal}, {distance} mm: {seen} px vs {pinhole}"
        );
        widths.push(seen);
    }
    let ratio = |a: usize, b: usize| widths[a] / widths[b];
    assert!((ratio(1, 0) - 1.1).abs() < 0.04, "{widths:?}");
    assert!((ratio(2, 0) - 0.9).abs() < 0.04, "{widths:?}");
    // Nearer, larger: about as the distance (the point is a little nearer than the aim).
    assert!(ratio(3, 5) > 1.3 && ratio(3, 5) < 1.55, "{widths:?}");
    assert!(ratio(4, 3) < 1.0 && ratio(5, 0) < 1.0, "{widths:?}");
}

#[test]
fn the_config_reaches_the_pictures() {
    let base = small(Task::ClassicPih, CameraKind::Stereo);
    let mean = |cfg: &SynthConfig| {
        let (f, _) = cell(cfg.clone()).scene(3);
        f.rgb.iter().map(|&v| f64::from(v)).sum::<f64>() / f.rgb.len() as f64
    };
    let at = |f: &dyn Fn(&mut SynthConfig)| {
        let mut cfg = base.clone();
        f(&mut cfg);
        cfg
    };
    // Light and exposure brighten, by the same draws.
    let m0 = mean(&base);
    assert!(mean(&at(&|c| c.light_intensity = [2.0, 2.0])) > m0 + 5.0);
    assert!(mean(&at(&|c| c.exposure = [2.0, 2.0])) > m0 + 5.0);
    assert!(mean(&at(&|c| c.exposure = [0.3, 0.3])) < m0 - 5.0);
    // Noise: the same scene, rougher.
    let rough = |cfg: &SynthConfig| {
        let (f, _) = cell(cfg.clone()).scene(3);
        let w = 3 * f.width as usize;
        f.rgb
            .chunks_exact(w)
            .flat_map(|row| row.windows(4).map(|p| f64::from(p[0].abs_diff(p[3]))))
            .sum::<f64>()
    };
    assert!(
        rough(&at(&|c| c.image_noise = [6.0, 6.0]))
            > 1.2 * rough(&at(&|c| c.image_noise = [0.0, 0.0]))
    );
    // Colours, clutter and the camera's tilt and roll change the picture.
    let (f0, _) = cell(base.clone()).scene(3);
    for cfg in [
        at(&|c| c.colours = Colours::Random),
        at(&|c| c.background = Background::Cluttered),
        at(&|c| c.camera_tilt_deg = 38.0),
        at(&|c| c.camera_roll_deg = 10.0),
        at(&|c| c.hand_eye_error_mm = 3.0),
    ] {
        let (f, _) = cell(cfg.clone()).scene(3);
        assert!(mean_abs_diff(&f.rgb, &f0.rgb) > 3.0, "{cfg:?}");
    }
    // The tilt is the camera's angle off the hole's axis (no jitter).
    for tilt in [22.0f32, 30.0, 38.0] {
        let cfg = at(&|c| {
            c.camera_tilt_deg = tilt;
            c.pose_jitter_deg = 0.0;
        });
        let (r, _) = rendered(&cell(cfg), 0, |_| true);
        let axis = r.scene.camera.rotation * nalgebra::Vector3::z();
        assert!((axis.z.acos().to_degrees() - tilt).abs() < 1e-2);
    }
    // The other sensor: every scene with fraction 1.
    let cfg = at(&|c| c.other_sensor_fraction = 1.0);
    let (r, _) = rendered(&cell(cfg), 0, |_| true);
    assert_eq!(r.scene.sensor, CameraKind::Lidar);
    // A bend: the flexible tip turns; without one, it does not.
    let turn = |max: f32| {
        let mut cfg = small(Task::MedicalPipe, CameraKind::Stereo);
        cfg.max_bend_deg = max;
        (0..4)
            .map(|i| {
                let (r, _) = rendered(&cell(cfg.clone()), i, |_| true);
                r.scene.tip_axis.z.acos().to_degrees()
            })
            .fold(0.0f32, f32::max)
    };
    assert!(turn(0.0) < 1e-3 && turn(40.0) > 5.0);
}

#[test]
fn bad_config_is_a_typed_error() {
    let ok = SynthConfig::for_task(Task::ElectricWire, CameraKind::Stereo);
    for (bad, key) in [
        (
            SynthConfig {
                width: 4,
                ..ok.clone()
            },
            "width",
        ),
        (
            SynthConfig {
                hole_diameter_mm: 0.5,
                ..ok.clone()
            },
            "hole_diameter_mm",
        ),
        (
            SynthConfig {
                camera_distance_mm: 10.0,
                ..ok.clone()
            },
            "camera_distance_mm",
        ),
        (
            SynthConfig {
                focal_scale: 9.0,
                ..ok.clone()
            },
            "focal_scale",
        ),
        (
            SynthConfig {
                exposure: [1.2, 0.8],
                ..ok.clone()
            },
            "exposure",
        ),
    ] {
        match RasterCell::new(bad) {
            Err(DataError::Invalid { key: k, .. }) => assert_eq!(k, key),
            other => panic!("{key}: expected an Invalid error, got {other:?}"),
        }
    }
    assert!(RasterCell::new(ok).is_ok());
}

/// Not a check: `cargo test --release -p rastercell -- --ignored --nocapture` prints the
/// time of a 320x240 scene.
#[test]
#[ignore]
fn time_a_320x240_scene() {
    for task in Task::ALL {
        for camera in [CameraKind::Stereo, CameraKind::Lidar] {
            let c = cell(SynthConfig::for_task(task, camera));
            let _ = c.scene(0);
            let t = std::time::Instant::now();
            let n = 20;
            for i in 0..n {
                let _ = c.scene(i);
            }
            println!(
                "{task} {camera}: {:.1} ms a scene",
                t.elapsed().as_secs_f64() * 1e3 / n as f64
            );
        }
    }
}

/// Not a check: writes PPM pictures (colour, and depth as grey) of a few scenes of each
/// task to `$RASTERCELL_DUMP` for a look.
#[test]
#[ignore]
fn dump_pictures() {
    let Ok(dir) = std::env::var("RASTERCELL_DUMP") else {
        return;
    };
    for task in Task::ALL {
        for (camera, background) in [
            (CameraKind::Stereo, Background::Flat),
            (CameraKind::Lidar, Background::Cluttered),
        ] {
            let mut cfg = SynthConfig::for_task(task, camera);
            cfg.background = background;
            let c = cell(cfg);
            for i in 0..2u64 {
                let (f, _) = c.scene(i);
                let (w, h) = (f.width, f.height);
                let mut ppm = format!("P6\n{w} {h}\n255\n").into_bytes();
                ppm.extend_from_slice(&f.rgb);
                let name = format!("{dir}/{task}-{camera}-{i}");
                ok(std::fs::write(format!("{name}.ppm"), &ppm), &name);
                let d = f.depth.unwrap_or_default();
                let mut pgm = format!("P5\n{w} {h}\n255\n").into_bytes();
                pgm.extend(d.iter().map(|&v| {
                    let mm = f32::from(v) * f.depth_scale_m * 1000.0;
                    if v == 0 {
                        0
                    } else {
                        (255.0 - (mm - 40.0) * 2.0).clamp(1.0, 255.0) as u8
                    }
                }));
                ok(std::fs::write(format!("{name}-depth.pgm"), &pgm), &name);
            }
        }
    }
}
