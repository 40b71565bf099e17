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
pub use config::{Colours, SynthConfig};

use crate::error::DataError;
use crate::frame::RgbdFrame;
use crate::kinds::{Background, CameraKind, Task};
use crate::meta::{DatasetMeta, FORMAT_VERSION, Intrinsics};
use nalgebra::{Isometry3, Vector3};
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
    pub hand_eye_error_mm: f32,
    pub hand_eye_error_rad: f32,
    pub light_intensity: [f32; 2],
    pub exposure: [f32; 2],
    pub image_noise: [f32; 2],
    pub roll_rad: f32,
    pub colours: config::Colours,
    pub other_sensor_fraction: f32,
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
/// Stream of a trial camera's look, and (xored with the frame number) of its frames' noise.
const TRIAL_STREAM: u64 = u64::MAX - 1;

/// Renders `scene` and passes it through the depth sensor's noise model.
fn render_scene(p: &Resolved, cfg: &SynthConfig, scene: &scene::Scene, seed: u64) -> RgbdFrame {
    let (w, h) = (cfg.width as usize, cfg.height as usize);
    let img = render::render(scene, cfg.width, cfg.height);
    let unit_mm = p.depth_scale_m * 1000.0;
    let depth = match scene.sensor {
        CameraKind::Stereo => noise::stereo(
            &img.z_mm,
            &img.lum,
            &img.spec,
            (w, h),
            p.intr.fx,
            unit_mm,
            seed,
        ),
        CameraKind::Lidar => noise::lidar(&img.z_mm, &img.lum, (w, h), unit_mm, seed),
    };
    RgbdFrame {
        width: cfg.width,
        height: cfg.height,
        rgb: img.rgb,
        depth: Some(depth),
        depth_scale_m: p.depth_scale_m,
    }
}

/// Where the tool and the peg are, in the insertion frame of [`frames`] (metres), as a
/// simulator knows it.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct PegState {
    /// The tool (TCP) frame, on which the camera is mounted.
    pub hole_from_tool: Isometry3<f64>,
    /// The peg's real tip: origin at the tip face's centre, z along the peg axis toward the
    /// hole. It differs from the tool by the grip's tilt and calibration error, and for a
    /// flexible peg by its bend.
    pub hole_from_tip: Isometry3<f64>,
}

/// The wrist camera of one simulated trial ([`SyntheticCell::trial_camera`]): the scene's look
/// is fixed; each frame changes only the pose, the sensor noise and a ±3 % exposure flicker.
#[derive(Clone, Debug)]
pub struct TrialCamera {
    cfg: SynthConfig,
    p: Resolved,
    look: scene::Look,
    seed: u64,
}

impl TrialCamera {
    /// The camera's actual mount on the tool (the nominal one jittered, plus the hand-eye error).
    pub fn hand_eye(&self) -> frames::HandEye {
        self.look.hand_eye
    }

    /// Where `point` (insertion frame, m) appears in this camera's image with the robot at
    /// `state`: pixel `(u, v)` and depth (mm); `None` behind the camera.
    pub fn project(&self, state: &PegState, point: &Vector3<f64>) -> Option<(f32, f32, f32)> {
        project(
            &self.p.intr,
            &self.look.hand_eye,
            &state.hole_from_tool,
            point,
        )
    }

    /// Frame `frame` of the trial with the robot at `state`. Deterministic in
    /// `(trial seed, frame, state)`.
    pub fn render(&self, state: &PegState, frame: u64) -> RgbdFrame {
        let part = frames::part_from_insertion();
        let mut part_from_tool = part * state.hole_from_tool;
        part_from_tool.translation.vector *= 1e3;
        let tip = scene::v3(&(part.rotation * state.hole_from_tip.translation.vector * 1e3));
        let tool_up = part_from_tool.rotation * Vector3::new(0.0, 0.0, -1.0);
        let pose = if self.p.flexible {
            // Bend the free length so the tip lands where the simulator put it.
            let d = part * state.hole_from_tip.translation.vector * 1e3
                - part_from_tool.translation.vector;
            let lateral = d - tool_up * d.dot(&tool_up);
            let theta = bend_for(f64::from(self.p.free_length_mm), lateral.norm());
            let b = if lateral.norm() > 1e-9 {
                lateral / lateral.norm()
            } else {
                Vector3::x()
            };
            scene::PegPose {
                part_from_tool,
                tip,
                axis: scene::v3(&tool_up),
                bend: Some((theta as f32, scene::v3(&b))),
            }
        } else {
            let axis = part.rotation * state.hole_from_tip.rotation * Vector3::new(0.0, 0.0, -1.0);
            scene::PegPose {
                part_from_tool,
                tip,
                axis: scene::v3(&axis),
                bend: None,
            }
        };
        let mut rng = SyntheticCell::rng(
            self.seed ^ frame.wrapping_mul(0x9E37_79B9_7F4A_7C15),
            TRIAL_STREAM,
        );
        let flicker = 1.0 + 0.03 * (2.0 * rng.random::<f32>() - 1.0);
        let scene = scene::compose(&self.p, &self.look, &pose, flicker, rng.random());
        render_scene(&self.p, &self.cfg, &scene, rng.random())
    }
}

/// The tangent turn `theta` of a circular arc of length `len` whose end is `lateral` off its
/// start's tangent: `len (1 − cos θ) / θ = lateral`, by bisection on `[0, π]` (clamped there).
fn bend_for(len: f64, lateral: f64) -> f64 {
    if len <= 0.0 || lateral <= 0.0 {
        return 0.0;
    }
    let off = |t: f64| len * (1.0 - t.cos()) / t;
    let (mut lo, mut hi) = (1e-9, std::f64::consts::PI);
    if off(hi) <= lateral {
        return hi;
    }
    for _ in 0..60 {
        let mid = 0.5 * (lo + hi);
        if off(mid) < lateral {
            lo = mid;
        } else {
            hi = mid;
        }
    }
    0.5 * (lo + hi)
}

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
        let sensor_seed = rng.random::<u64>();
        render_scene(&self.p, &self.cfg, &scene, sensor_seed)
    }

    /// The camera of one simulated trial: one look (part, materials, clutter, light, camera
    /// mount with its jitter and hand-eye error, drawn from `seed`) kept for every frame, which
    /// [`TrialCamera::render`] composes with the simulated robot's pose.
    pub fn trial_camera(&self, seed: u64) -> TrialCamera {
        let mut rng = Self::rng(seed, TRIAL_STREAM);
        let look = scene::draw_look(&self.p, &mut rng);
        TrialCamera {
            cfg: self.cfg.clone(),
            p: self.p,
            look,
            seed,
        }
    }

    /// Where the peg tip of a scene with label `label` projects, and where the hole centre
    /// projects, for the nominal (unjittered) mount, an unbent peg touching the surface and the
    /// tool aligned with the hole: `((u, v), (u, v))`. Shows how many pixels a millimetre of
    /// offset moves the image, and which way.
    pub fn nominal_projection(&self, label: Label) -> ((f32, f32), (f32, f32)) {
        // The dataset's own label → geometry → camera path, with the nominal mount.
        let p = &self.p;
        let pose = scene::label_pose(p, 0.0, (0.0, 0.0), label.alpha_deg.to_radians(), label.r_mm);
        let camera = scene::tool_camera(p, &self.cfg.nominal_hand_eye(), &pose.part_from_tool);
        let proj = |q: geom::V3| {
            camera
                .project(q)
                .map_or((f32::NAN, f32::NAN), |(u, v, _)| (u, v))
        };
        (proj(pose.tip), proj(geom::V3::default()))
    }
}

/// Where a label lands in the images of a dataset's task and camera: the peg tip, the hole and
/// the hole's radius in pixels, for the task's nominal camera mount (the generator's, without
/// its jitter). A dataset rendered or captured with another mount is drawn as if it had this
/// one: for pictures (`data view`, `train eval --record`), not for measuring.
#[derive(Clone, Debug)]
pub struct LabelProjector {
    cell: SyntheticCell,
    hole_radius_px: f32,
}

/// A label's place in an image ([`LabelProjector::project`]), pixels.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct LabelPixels {
    /// The peg tip's centre.
    pub tip: (f32, f32),
    /// The hole's centre.
    pub hole: (f32, f32),
    /// The hole's radius.
    pub hole_radius_px: f32,
}

impl LabelProjector {
    /// The projector of `width x height` images of `meta`'s task and camera.
    pub fn new(meta: &DatasetMeta, width: u32, height: u32) -> Result<Self, DataError> {
        let mut cfg = SynthConfig::for_task(meta.task, meta.camera);
        cfg.width = width;
        cfg.height = height;
        let cell = SyntheticCell::new(cfg)?;
        // Pixels per millimetre at the hole: how far its image moves when the tool moves 1 mm
        // along the insertion frame's x (the tilted camera's scale differs with direction).
        let hole = |r_mm| {
            cell.nominal_projection(Label {
                alpha_deg: 0.0,
                r_mm,
            })
            .1
        };
        let (a, b) = (hole(0.0), hole(1.0));
        let px_per_mm = (a.0 - b.0).hypot(a.1 - b.1);
        let hole_radius_px = 0.5 * meta.hole_diameter_mm * px_per_mm;
        Ok(Self {
            cell,
            hole_radius_px: if hole_radius_px.is_finite() {
                hole_radius_px
            } else {
                0.0
            },
        })
    }

    /// Where `label` lands; `None` when a point falls behind the camera.
    pub fn project(&self, label: Label) -> Option<LabelPixels> {
        let (tip, hole) = self.cell.nominal_projection(label);
        [tip.0, tip.1, hole.0, hole.1]
            .iter()
            .all(|v| v.is_finite())
            .then_some(LabelPixels {
                tip,
                hole,
                hole_radius_px: self.hole_radius_px,
            })
    }
}

/// Pixel `(u, v)` and depth (mm) of `point` (insertion frame, m) seen by a camera mounted by
/// `hand_eye` on the tool at `hole_from_tool`.
fn project(
    intr: &Intrinsics,
    hand_eye: &frames::HandEye,
    hole_from_tool: &Isometry3<f64>,
    point: &Vector3<f64>,
) -> Option<(f32, f32, f32)> {
    let c = hand_eye
        .hole_from_camera(hole_from_tool)
        .inverse_transform_point(&(*point).into());
    (c.z > 1e-6).then(|| {
        (
            intr.fx * (c.x / c.z) as f32 + intr.cx,
            intr.fy * (c.y / c.z) as f32 + intr.cy,
            (c.z * 1e3) as f32,
        )
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    /// The projector's hole moves in proportion to the offset along a direction, the other
    /// way across it, and its radius is the task's hole's at that scale.
    #[test]
    fn a_projected_label_moves_the_hole_by_its_radius_in_pixels() {
        for task in Task::ALL {
            let cfg = SynthConfig::for_task(task, CameraKind::Stereo);
            let meta = SyntheticCell::new(cfg.clone()).unwrap().meta();
            let p = LabelProjector::new(&meta, cfg.width, cfg.height).unwrap();
            let at = |alpha_deg, r_mm| p.project(Label { alpha_deg, r_mm }).unwrap().hole;
            let r = meta.r_max_mm;
            let (near, mid, far) = (at(0.0, r - 2.0), at(0.0, r - 1.0), at(0.0, r));
            let px_per_mm = (mid.0 - near.0).hypot(mid.1 - near.1);
            assert!(px_per_mm > 1.0, "{task:?}: {px_per_mm}");
            let radius = p
                .project(Label {
                    alpha_deg: 0.0,
                    r_mm: r,
                })
                .unwrap()
                .hole_radius_px;
            let ratio = radius / (0.5 * meta.hole_diameter_mm * px_per_mm);
            assert!((ratio - 1.0).abs() < 0.02, "{task:?}: {ratio}");
            // Two millimetres along the same direction move the hole twice as far.
            let d = (far.0 - near.0).hypot(far.1 - near.1) / px_per_mm;
            assert!((d - 2.0).abs() < 0.05, "{task:?}: {d}");
            // One millimetre across it, (r - 2, 1) mm, moves it the other way, at a scale
            // within a fifth (the camera is tilted: its scale differs with direction).
            let across = at(1.0f32.atan2(r - 2.0).to_degrees(), (r - 2.0).hypot(1.0));
            let (dx, dy) = (across.0 - near.0, across.1 - near.1);
            let (ax, ay) = (mid.0 - near.0, mid.1 - near.1);
            let cos = (dx * ax + dy * ay) / (dx.hypot(dy) * ax.hypot(ay));
            assert!(cos.abs() < 0.3, "{task:?}: cos {cos}");
            let scale = dx.hypot(dy) / px_per_mm;
            assert!((0.8..1.25).contains(&scale), "{task:?}: {scale}");
        }
    }

    #[test]
    fn a_left_right_mirror_of_the_image_mirrors_the_label_about_the_mount_plane() {
        use rand::SeedableRng;
        let spec = crate::augment::AugmentSpec {
            mirror_prob: 1.0,
            ..crate::augment::AugmentSpec::none()
        };
        let params = spec.sample(&mut rand_chacha::ChaCha8Rng::seed_from_u64(0));
        for task in Task::ALL {
            let cfg = SynthConfig::for_task(task, CameraKind::Stereo);
            let width = cfg.width as f32;
            let cell = SyntheticCell::new(cfg).unwrap();
            for alpha_deg in [0.0f32, 20.0, 75.0, 130.0, 200.0, 290.0, 345.0] {
                let hole = |alpha_deg: f32| {
                    cell.nominal_projection(Label {
                        alpha_deg,
                        r_mm: 4.0,
                    })
                    .1
                };
                let (u, v) = hole(alpha_deg);
                let (mu, mv) = hole(params.alpha_deg(alpha_deg));
                assert!(
                    (u - (width - mu)).abs() < 1e-2 && (v - mv).abs() < 1e-2,
                    "{task} alpha {alpha_deg}: hole at ({u}, {v}), mirrored label's at ({mu}, {mv})"
                );
                // Mirroring about the other axis (alpha -> -alpha) does not match.
                let (wu, wv) = hole(360.0 - alpha_deg);
                if alpha_deg % 180.0 != 0.0 {
                    assert!(
                        (u - (width - wu)).abs() + (v - wv).abs() > 1.0,
                        "{task} alpha {alpha_deg}"
                    );
                }
            }
        }
    }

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

    fn cell(cfg: SynthConfig) -> SyntheticCell {
        match SyntheticCell::new(cfg) {
            Ok(c) => c,
            Err(e) => panic!("{e}"),
        }
    }

    #[test]
    fn a_default_config_serialises_without_the_optional_generator_keys() {
        // The dataset cache is keyed by this JSON: the keys added for domain randomisation
        // must not appear at their defaults, or every cached dataset would be remade.
        let cfg = SynthConfig::for_task(Task::MedicalPipe, CameraKind::Stereo);
        let json = serde_json::to_string(&cfg).unwrap_or_default();
        for key in [
            "exposure",
            "image_noise",
            "camera_roll_deg",
            "colours",
            "other_sensor_fraction",
        ] {
            assert!(!json.contains(key), "{key} in {json}");
        }
        let mut bad = cfg.clone();
        bad.exposure = [1.2, 0.8];
        let err = SyntheticCell::new(bad).err().map(|e| e.to_string());
        assert!(
            err.as_deref().is_some_and(|e| e.contains("exposure")),
            "{err:?}"
        );
        bad = cfg;
        bad.other_sensor_fraction = 1.5;
        let err = SyntheticCell::new(bad).err().map(|e| e.to_string());
        assert!(
            err.as_deref()
                .is_some_and(|e| e.contains("other_sensor_fraction")),
            "{err:?}"
        );
    }

    #[test]
    fn image_noise_changes_only_the_colour_image_and_mixed_sensors_mix() {
        let mut cfg = SynthConfig::for_task(Task::MedicalPipe, CameraKind::Stereo);
        cfg.width = 96;
        cfg.height = 72;
        let quiet = cell(SynthConfig {
            image_noise: [0.0, 0.0],
            ..cfg.clone()
        });
        let loud = cell(SynthConfig {
            image_noise: [6.0, 6.0],
            ..cfg.clone()
        });
        let (a, la) = quiet.scene(3);
        let (b, lb) = loud.scene(3);
        assert_eq!(la, lb);
        assert_eq!(a.depth, b.depth, "the depth sensor is not the image sensor");
        let diff: f64 = a
            .rgb
            .iter()
            .zip(&b.rgb)
            .map(|(x, y)| f64::from((i16::from(*x) - i16::from(*y)).abs()))
            .sum::<f64>()
            / a.rgb.len() as f64;
        assert!(diff > 2.0, "mean |difference| {diff} of 255");

        // The depth model of each scene: the config's camera, the other one, or a mix.
        let sensors = |fraction: f32| {
            let c = cell(SynthConfig {
                other_sensor_fraction: fraction,
                ..cfg.clone()
            });
            (0..200u64)
                .filter(|&i| {
                    let mut rng = SyntheticCell::rng(0, i);
                    scene::draw_look(&c.p, &mut rng).sensor == CameraKind::Lidar
                })
                .count()
        };
        assert_eq!(sensors(0.0), 0);
        assert_eq!(sensors(1.0), 200);
        let half = sensors(0.5);
        assert!((70..=130).contains(&half), "{half} of 200 lidar");
        // A lidar scene in a stereo set has no stereo occlusion shadows: fewer holes.
        let holes = |fraction: f32| {
            let c = cell(SynthConfig {
                other_sensor_fraction: fraction,
                ..cfg.clone()
            });
            (0..6u64)
                .map(|i| {
                    let (f, _) = c.scene(i);
                    f.depth.map_or(0, |d| d.iter().filter(|&&v| v == 0).count())
                })
                .sum::<usize>()
        };
        let (stereo, lidar) = (holes(0.0), holes(1.0));
        assert!(lidar < stereo, "holes: lidar {lidar}, stereo {stereo}");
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
                // The label lives in the insertion frame, the renderer in the part frame.
                let a = f64::from(label.alpha_deg).to_radians();
                let r = f64::from(label.r_mm);
                let expected =
                    frames::part_from_insertion() * Vector3::new(r * a.cos(), r * a.sin(), 0.0);
                assert!((f64::from(scene.tip.x) - expected.x).abs() < 1e-4);
                assert!((f64::from(scene.tip.y) - expected.y).abs() < 1e-4);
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
