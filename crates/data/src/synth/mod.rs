//! The synthetic robotic cell: a deterministic generator of labelled RGB-D scenes as a wrist
//! camera on the gripper sees them (issue §2).
//!
//! * [`config`]: [`SynthConfig`] and its per-task defaults.
//! * `scene`: sampling the part, the (rigid or bent) peg, camera pose, light and clutter.
//! * `render`: analytic ray casting and shading; `noise`: the depth-sensor models.
//! * [`writer`]: [`write_synthetic`], the parallel dataset writer.

mod camera;
pub(crate) mod config;
mod geom;
pub(crate) mod noise;
mod render;
mod scene;
mod task;
mod texture;
pub(crate) mod writer;

pub use camera::intrinsics_for;
pub use config::SynthConfig;

use crate::error::DataError;
use crate::frame::RgbdFrame;
use crate::kinds::{Background, CameraKind, Task};
use crate::meta::{DatasetMeta, FORMAT_VERSION, Intrinsics};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use task::PartGeometry;

/// The true relative position of a scene (`docs/SPEC.md` §1).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Label {
    /// Angle of the vector hole centre → peg tip centre, from the insertion frame's +x axis,
    /// counter-clockwise, degrees in [0, 360).
    pub alpha_deg: f32,
    /// Radial distance, millimetres.
    pub r_mm: f32,
}

/// A [`SynthConfig`] resolved into the numbers the generator uses (radians, mm).
#[derive(Clone, Copy, Debug)]
pub(crate) struct Resolved {
    pub task: Task,
    pub background: Background,
    pub camera: CameraKind,
    pub intr: Intrinsics,
    pub geom: PartGeometry,
    pub flexible: bool,
    pub r_min_mm: f32,
    pub r_max_mm: f32,
    pub in_threshold_mm: f32,
    pub camera_distance_mm: f32,
    pub tilt_rad: f32,
    pub jitter_rad: f32,
    pub jitter_mm: f32,
    pub free_length_mm: f32,
    pub max_bend_rad: f32,
    pub depth_scale_m: f32,
}

/// The synthetic cell: renders scene `index` of a seeded sequence, or any pose on demand.
#[derive(Clone, Debug)]
pub struct SyntheticCell {
    cfg: SynthConfig,
    p: Resolved,
}

/// Stream used by [`SyntheticCell::render_at`], apart from every scene index.
const RENDER_AT_STREAM: u64 = u64::MAX;

impl SyntheticCell {
    /// Validates `cfg` and prepares the generator.
    pub fn new(cfg: SynthConfig) -> Result<SyntheticCell, DataError> {
        let p = cfg.resolve()?;
        Ok(SyntheticCell { cfg, p })
    }

    /// The configuration.
    pub fn config(&self) -> &SynthConfig {
        &self.cfg
    }

    /// The `dataset.toml` of the datasets this cell writes.
    pub fn meta(&self) -> DatasetMeta {
        let p = &self.p;
        DatasetMeta {
            format: FORMAT_VERSION,
            task: p.task,
            camera: p.camera,
            background: Some(p.background),
            width: Some(self.cfg.width),
            height: Some(self.cfg.height),
            depth_scale_m: p.depth_scale_m,
            peg_diameter_mm: self.cfg.peg_diameter_mm,
            hole_diameter_mm: self.cfg.hole_diameter_mm,
            r_min_mm: p.r_min_mm,
            r_max_mm: p.r_max_mm,
            in_threshold_mm: p.in_threshold_mm,
            description: Some(format!(
                "pih synthetic cell: task {}, camera {}, background {}, seed {}",
                p.task, p.camera, p.background, self.cfg.seed
            )),
            intrinsics: p.intr,
        }
    }

    fn rng(seed: u64, stream: u64) -> ChaCha8Rng {
        let mut rng = ChaCha8Rng::seed_from_u64(seed);
        rng.set_stream(stream);
        rng
    }

    fn draw_label(&self, rng: &mut ChaCha8Rng) -> Label {
        let mut alpha_deg = rng.random::<f32>() * 360.0;
        if alpha_deg >= 360.0 {
            alpha_deg = 0.0;
        }
        let u: f32 = rng.random();
        let r_mm = (self.p.r_min_mm + (self.p.r_max_mm - self.p.r_min_mm) * u)
            .clamp(self.p.r_min_mm, self.p.r_max_mm);
        Label { alpha_deg, r_mm }
    }

    /// The label of scene `index` without rendering it: alpha uniform on [0, 360), r uniform
    /// on `[r_min_mm, r_max_mm]`.
    pub fn label(&self, index: u64) -> Label {
        self.draw_label(&mut Self::rng(self.cfg.seed, index))
    }

    /// Scene `index`: deterministic per `(seed, index)` (ChaCha8, seed `cfg.seed`, stream
    /// `index`), so scenes can be generated in any order or in parallel.
    pub fn scene(&self, index: u64) -> (RgbdFrame, Label) {
        let mut rng = Self::rng(self.cfg.seed, index);
        let label = self.draw_label(&mut rng);
        (self.render_with(label, &mut rng), label)
    }

    /// Renders the cell with the peg tip at `(alpha_deg, r_mm)` (for a simulator that knows
    /// the true pose); everything else (light, colours, bend, jitter, clutter) is drawn from
    /// `seed`. `r_mm` is taken as given (negative values are clamped to 0).
    pub fn render_at(&self, alpha_deg: f32, r_mm: f32, seed: u64) -> RgbdFrame {
        let mut rng = Self::rng(seed, RENDER_AT_STREAM);
        let alpha_deg = if alpha_deg.is_finite() {
            alpha_deg.rem_euclid(360.0)
        } else {
            0.0
        };
        let r_mm = if r_mm.is_finite() { r_mm.max(0.0) } else { 0.0 };
        self.render_with(Label { alpha_deg, r_mm }, &mut rng)
    }

    fn render_with(&self, label: Label, rng: &mut ChaCha8Rng) -> RgbdFrame {
        let scene = scene::build(&self.p, label.alpha_deg.to_radians(), label.r_mm, rng);
        let (w, h) = (self.cfg.width as usize, self.cfg.height as usize);
        let img = render::render(&scene, self.cfg.width, self.cfg.height);
        let unit_mm = self.p.depth_scale_m * 1000.0;
        let seed = rng.random::<u64>();
        let depth = match self.p.camera {
            CameraKind::Stereo => noise::stereo(
                &img.z_mm,
                &img.lum,
                &img.spec,
                (w, h),
                self.p.intr.fx,
                unit_mm,
                seed,
            ),
            CameraKind::Lidar => noise::lidar(&img.z_mm, &img.lum, (w, h), unit_mm, seed),
        };
        RgbdFrame {
            width: self.cfg.width,
            height: self.cfg.height,
            rgb: img.rgb,
            depth: Some(depth),
            depth_scale_m: self.p.depth_scale_m,
        }
    }

    /// Where the peg tip of a scene with label `label` would project, and where the hole
    /// centre projects, for the *unjittered* camera and an unbent peg: `((u, v), (u, v))`.
    /// Shows how many pixels a millimetre of offset moves the image.
    pub fn nominal_projection(&self, label: Label) -> ((f32, f32), (f32, f32)) {
        let p = &self.p;
        let a = label.alpha_deg.to_radians();
        let tip = geom::V3::new(label.r_mm * a.cos(), label.r_mm * a.sin(), 0.0);
        let psi = -std::f32::consts::FRAC_PI_2;
        let offset = geom::V3::new(0.0, -p.tilt_rad.sin(), p.tilt_rad.cos());
        let cam = camera::Camera::look_at(
            tip + offset * p.camera_distance_mm,
            tip,
            geom::V3::new((psi + std::f32::consts::FRAC_PI_2).cos(), 0.0, 0.0),
            0.0,
            p.intr,
        );
        let proj = |q: geom::V3| {
            cam.project(q)
                .map_or((f32::NAN, f32::NAN), |(u, v, _)| (u, v))
        };
        (proj(tip), proj(geom::V3::default()))
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn one_millimetre_moves_the_hole_at_least_two_pixels() {
        for task in Task::ALL {
            for camera in [CameraKind::Stereo, CameraKind::Lidar] {
                let cell = SyntheticCell::new(SynthConfig::for_task(task, camera));
                let Ok(cell) = cell else {
                    panic!("default config of {task} rejected")
                };
                for alpha_deg in [0.0f32, 90.0, 180.0, 270.0] {
                    let (tip0, hole0) = cell.nominal_projection(Label {
                        alpha_deg,
                        r_mm: 2.0,
                    });
                    let (tip1, hole1) = cell.nominal_projection(Label {
                        alpha_deg,
                        r_mm: 3.0,
                    });
                    // The camera follows the tip: the tip stays put, the hole moves.
                    assert!((tip0.0 - tip1.0).abs() < 1e-3 && (tip0.1 - tip1.1).abs() < 1e-3);
                    let px = (hole1.0 - hole0.0).hypot(hole1.1 - hole0.1);
                    assert!(px >= 2.0, "{task} {camera} alpha {alpha_deg}: {px} px/mm");
                }
            }
        }
    }

    #[test]
    fn the_tip_is_where_the_label_says_and_the_depth_sees_it() {
        for task in Task::ALL {
            let mut cfg = SynthConfig::for_task(task, CameraKind::Lidar);
            cfg.pose_jitter_deg = 0.0;
            cfg.pose_jitter_mm = 0.0;
            let cell = match SyntheticCell::new(cfg) {
                Ok(c) => c,
                Err(e) => panic!("{e}"),
            };
            for index in 0..20u64 {
                let mut rng = SyntheticCell::rng(cell.cfg.seed, index);
                let label = cell.draw_label(&mut rng);
                let scene =
                    scene::build(&cell.p, label.alpha_deg.to_radians(), label.r_mm, &mut rng);
                let a = label.alpha_deg.to_radians();
                assert!((scene.tip.x - label.r_mm * a.cos()).abs() < 1e-4);
                assert!((scene.tip.y - label.r_mm * a.sin()).abs() < 1e-4);
                let img = render::render(&scene, cell.cfg.width, cell.cfg.height);
                // Just above the tip centre (into the peg), the ideal depth is the peg's.
                let Some((u, v, z)) = scene
                    .camera
                    .project(scene.tip + geom::V3::new(0.0, 0.0, 0.5))
                else {
                    panic!("tip behind the camera")
                };
                let (ui, vi) = (u as usize, v as usize);
                assert!(ui < 320 && vi < 240, "tip projects off-image at {u},{v}");
                // The ray through that pixel meets the peg, and nothing is in front of it.
                let d = scene.camera.ray(ui as f32 + 0.5, vi as f32 + 0.5);
                let mut peg = geom::Hit::none();
                for p in &scene.prims {
                    let is_peg = match *p {
                        geom::Prim::Segment { mat, .. } | geom::Prim::Sphere { mat, .. } => {
                            mat == scene::M_PEG
                        }
                        _ => false,
                    };
                    if is_peg {
                        p.intersect(scene.camera.pos, d, &mut peg);
                    }
                }
                let z_peg = peg.t * d.dot(scene.camera.z);
                let zr = img.z_mm[vi * 320 + ui];
                assert!(
                    z_peg <= z + 0.5,
                    "{task} #{index}: peg at {z_peg}, tip at {z}"
                );
                assert!(
                    (zr - z_peg).abs() < 1e-3,
                    "{task} #{index}: seen {zr}, peg {z_peg}"
                );
            }
        }
    }
}
