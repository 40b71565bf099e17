//! A second renderer of pih's cell, written apart from the data crate's generator.
//!
//! A model trained on pih's synthetic cell has only ever been graded by images of that same
//! generator. This crate renders the *same documented cell* — the task's peg and hole sizes
//! and label range, the camera's intrinsics and its mount on the tool ([`frames::Mount`]),
//! the dataset format, and the generator config's ranges of light, exposure, noise, mount
//! jitter and sensors — with none of the generator's code: geometry is sphere-traced signed
//! distances with rounded edges (not analytic ray casting); the connector, part, gripper and
//! table are its own shapes and palettes; light comes from point lamps with inverse-square
//! fall-off, soft shadows and ambient occlusion; the colour camera has auto exposure,
//! vignetting, lens blur and shot noise; a flexible peg bends along a blend of a uniform
//! bend and an end-loaded cantilever; and each depth sensor is modelled from how it
//! measures ([`sensor`](crate)'s docs). `train generalise` evaluates a run on a set of it
//! (the row "renderer"), and `altcell --out DIR` writes one for `train eval --data DIR`.
//!
//! What it is not: a real camera. Two renderers that disagree show how much a model leans
//! on one renderer's habits; agreeing says nothing about a real cell.

mod look;
mod sdf;
mod sensor;
mod shade;

use data::{
    CameraKind, DataError, DatasetMeta, Label, RgbdFrame, SceneSource, SynthConfig, SyntheticCell,
};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;

/// The renderer's version: raised whenever a change alters its scenes, so that sets cached
/// by an earlier version are not taken for this one's.
pub const VERSION: u32 = 1;

/// Stream salt of this renderer's generator, so that its scene `i` shares no random draw
/// with pih's.
const SALT: u64 = 0x0A17_CE11_50F1_CE55;

/// The cell of a [`SynthConfig`], rendered by this crate.
#[derive(Clone, Debug)]
pub struct AltCell {
    cfg: SynthConfig,
    meta: DatasetMeta,
}

impl AltCell {
    /// Validates `cfg` (as pih's generator does) and prepares the renderer.
    pub fn new(cfg: SynthConfig) -> Result<AltCell, DataError> {
        // The dataset's metadata (depth unit, intrinsics, label range) is the documented
        // format's, whoever renders it.
        let mut meta = SyntheticCell::new(cfg.clone())?.meta();
        meta.description = Some(format!(
            "altcell (a renderer written apart from pih's generator): task {}, camera {}, \
             background {}, seed {}",
            cfg.task,
            cfg.camera,
            format!("{:?}", cfg.background).to_lowercase(),
            cfg.seed
        ));
        Ok(AltCell { cfg, meta })
    }

    /// The configuration.
    pub fn config(&self) -> &SynthConfig {
        &self.cfg
    }

    /// The label of scene `index`: alpha uniform on [0, 360), r uniform on the task's range.
    fn draw_label(&self, rng: &mut ChaCha8Rng) -> Label {
        let (lo, hi) = self.cfg.r_range_mm();
        let alpha_deg = (rng.random::<f32>() * 360.0).rem_euclid(360.0);
        let r_mm = (lo + (hi - lo) * rng.random::<f32>()).clamp(lo, hi);
        Label { alpha_deg, r_mm }
    }

    /// Scene `index`: deterministic in `(seed, index)`.
    pub fn scene(&self, index: u64) -> (RgbdFrame, Label) {
        let mut rng = ChaCha8Rng::seed_from_u64(self.cfg.seed ^ SALT);
        rng.set_stream(index);
        let label = self.draw_label(&mut rng);
        (self.render(label, &mut rng), label)
    }

    fn render(&self, label: Label, rng: &mut ChaCha8Rng) -> RgbdFrame {
        let (w, h) = (self.cfg.width as usize, self.cfg.height as usize);
        let drawn = look::draw(&self.cfg, label.alpha_deg, label.r_mm, rng);
        let intr = self.meta.intrinsics;
        let cam = shade::Pinhole::new(&drawn.camera, &intr);
        let img = shade::render(&drawn.stage, &cam, w, h);
        let rgb = shade::expose(&img.radiance, w, h, &drawn.optics, rng);
        let depth_mm = match drawn.sensor {
            CameraKind::Stereo => sensor::stereo(&img.z_mm, &img.albedo, w, h, intr.fx, rng),
            CameraKind::Lidar => sensor::lidar(&img.z_mm, &img.albedo, &img.facing, w, h, rng),
        };
        let unit_mm = self.meta.depth_scale_m * 1000.0;
        let depth = depth_mm
            .iter()
            .map(|&d| {
                if d > 0.0 {
                    (d / unit_mm).round().clamp(1.0, f32::from(u16::MAX)) as u16
                } else {
                    0
                }
            })
            .collect();
        RgbdFrame {
            width: self.cfg.width,
            height: self.cfg.height,
            rgb,
            depth: Some(depth),
            depth_scale_m: self.meta.depth_scale_m,
        }
    }
}

impl SceneSource for AltCell {
    fn scene(&self, index: u64) -> (RgbdFrame, Label) {
        AltCell::scene(self, index)
    }

    fn meta(&self) -> DatasetMeta {
        self.meta.clone()
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use data::{Colours, Task};

    fn small(task: Task, camera: CameraKind) -> SynthConfig {
        let mut cfg = SynthConfig::for_task(task, camera);
        cfg.width = 160;
        cfg.height = 120;
        cfg
    }

    fn cell(cfg: SynthConfig) -> AltCell {
        match AltCell::new(cfg) {
            Ok(c) => c,
            Err(e) => panic!("{e}"),
        }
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
                let mut rng = ChaCha8Rng::seed_from_u64(99);
                rng.set_stream(i);
                let label = c.draw_label(&mut rng);
                let drawn = look::draw(&cfg, label.alpha_deg, label.r_mm, &mut rng);
                // The label is the tip's offset in the insertion frame (frames' convention).
                let polar = frames::polar(&nalgebra::Vector2::new(
                    f64::from(drawn.tip.x),
                    f64::from(drawn.tip.y),
                ));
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
                // Just inside the tip face, the first surface the camera meets is the peg's,
                // near the image centre (the camera aims at the tool's point).
                let q = drawn.camera.inverse_transform_point(&drawn.tip.into());
                let (u, v) = (intr.fx * q.x / q.z + intr.cx, intr.fy * q.y / q.z + intr.cy);
                assert!(
                    (u - intr.cx).abs() < 0.35 * cfg.width as f32
                        && (v - intr.cy).abs() < 0.35 * cfg.height as f32,
                    "{task} #{i}: tip at ({u}, {v})"
                );
                // Nothing nearer than the peg itself hides the tip (a ray at the camera's
                // tilt of about 30° crosses up to twice the peg's diameter of its body).
                let cam = shade::Pinhole::new(&drawn.camera, &intr);
                let (w, h) = (cfg.width as usize, cfg.height as usize);
                let img = shade::render(&drawn.stage, &cam, w, h);
                let seen = img.z_mm[v as usize * w + u as usize];
                let reach = 2.5 * cfg.peg_diameter_mm + 1.0;
                assert!(
                    seen > q.z - reach && seen < q.z + 7.0,
                    "{task} #{i}: depth {seen} mm at the tip ({} mm)",
                    q.z
                );
            }
        }
    }

    #[test]
    fn the_two_renderers_share_the_format_not_the_pictures() {
        let cfg = small(Task::MedicalPipe, CameraKind::Stereo);
        let alt = cell(cfg.clone());
        let pih = match SyntheticCell::new(cfg) {
            Ok(c) => c,
            Err(e) => panic!("{e}"),
        };
        let (ma, mp) = (SceneSource::meta(&alt), SceneSource::meta(&pih));
        assert_eq!(
            (
                ma.intrinsics,
                ma.depth_scale_m,
                ma.r_max_mm,
                ma.in_threshold_mm
            ),
            (
                mp.intrinsics,
                mp.depth_scale_m,
                mp.r_max_mm,
                mp.in_threshold_mm
            )
        );
        let (a, _) = alt.scene(0);
        let (p, _) = pih.scene(0);
        assert_eq!(
            (a.width, a.height, a.rgb.len()),
            (p.width, p.height, p.rgb.len())
        );
        let diff = a
            .rgb
            .iter()
            .zip(&p.rgb)
            .map(|(x, y)| f64::from(x.abs_diff(*y)))
            .sum::<f64>()
            / a.rgb.len() as f64;
        assert!(diff > 5.0, "mean |difference| {diff}");
    }
}
