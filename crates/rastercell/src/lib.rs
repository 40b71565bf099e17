//! A third renderer of pih's cell, written apart from both the data crate's generator and
//! `altcell`.
//!
//! pih's generator ray-casts analytic shapes; `altcell` sphere-traces signed distances under
//! point lamps with soft shadows and ambient occlusion. A recipe chosen while looking at
//! either one may lean on its habits, so this crate renders the *same documented cell* a
//! third way, for a test on a look no recipe was ever chosen on. Shared with the others:
//! the conventions only — the task's peg and hole sizes and label range
//! ([`SynthConfig::r_range_mm`]), the label as the tip's offset from the hole's centre in
//! the insertion frame ([`frames::polar`]), the camera's mount on the tool
//! ([`frames::Mount`], jittered as the config says, with its hand-eye error), the
//! intrinsics, depth unit and the rest of the dataset's metadata (those of
//! [`SyntheticCell`] for the same config), and the dataset format.
//!
//! Its own, and different from both:
//! * geometry: triangle meshes in a z-buffer — triangles clipped at the camera's near plane,
//!   scanned at pixel centres with edge functions, depth and barycentric weights
//!   interpolated perspective-correctly. The peg is a tube swept along its centre line, the
//!   part a plate, connector block or boss with a real opening of the task's hole diameter
//!   (chamfer, bore, floor), the gripper two padded fingers and a palm, the table one quad,
//!   and clutter balls, boxes and cylinders;
//! * bending: the centre line integrates a curvature that falls off from the grip as
//!   `(1 − s/L)^p`, `p` drawn in [0, 2] (an end moment, a tip load, a spread load), so its
//!   length is the free length and its tip's tangent turns by the drawn bend; the tip sits
//!   exactly at the label and the grip (and with it the tool and camera) moves instead;
//! * light: one directional key light shadowed by a shadow map (a second rasterisation,
//!   from the light, filtered for a soft edge), a sky/ground hemispherical ambient, Lambert
//!   diffuse and GGX specular with Schlick's Fresnel, procedural brushed, turned, wood and
//!   noise patterns;
//! * colour camera: lateral chromatic aberration, an RGGB Bayer mosaic with shot and read
//!   noise (gain from `image_noise`) and a clipped full well, bilinear demosaicing, white
//!   balance, a filmic tone curve and sRGB encoding, exposure from `exposure`;
//! * depth sensors: stereo by quantised disparity with texture-dependent noise, left/right
//!   occlusion and crop-edge invalid pixels and edge fattening; lidar by range with noise
//!   growing with range, drop-outs on dark or grazing surfaces and mixed returns at edges
//!   (`depth`'s docs).
//!
//! Every [`SynthConfig`] field that shapes a scene is honoured: task sizes and r range,
//! width and height, intrinsics (focal scale included), camera kind and
//! `other_sensor_fraction`, flat or cluttered background, task or random colours, light
//! intensity, exposure, image noise, camera distance, tilt, roll, pose jitter (angles and
//! aim), hand-eye error, free length and largest bend. (`n` only counts scenes for a
//! writer.)
//!
//! What it is not: a real camera. A third renderer that a model survives says it does not
//! lean on one renderer's habits; it says nothing about a real cell.

mod depth;
mod layout;
mod mesh;
mod optics;
mod raster;
mod shade;

use data::{
    CameraKind, DataError, DatasetMeta, Label, RgbdFrame, SceneSource, SynthConfig, SyntheticCell,
};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;

/// The renderer's version: raised whenever a change alters its scenes, so that sets cached
/// by an earlier version are not taken for this one's.
pub const VERSION: u32 = 1;

/// Stream salt of this renderer's generator: its scene `i` shares no random draw with the
/// other renderers'.
const SALT: u64 = 0x7A57_E2CE_11B0_0C3D;

/// Half-size of the light's shadow map about the hole, mm, and its texels per side.
const SHADOW_HALF_MM: f32 = 110.0;
const SHADOW_TEXELS: usize = 640;

/// The cell of a [`SynthConfig`], rendered by rasterising triangle meshes.
#[derive(Clone, Debug)]
pub struct RasterCell {
    cfg: SynthConfig,
    meta: DatasetMeta,
}

/// What one scene rendered to before the sensors: for the tests.
#[cfg_attr(not(test), allow(dead_code))]
struct Rendered {
    scene: layout::Scene,
    cam: raster::Pinhole,
    g: raster::GBuffer,
    frame: RgbdFrame,
}

impl RasterCell {
    /// Validates `cfg` (as pih's generator does: the same [`DataError`]s) and prepares the
    /// renderer.
    pub fn new(cfg: SynthConfig) -> Result<RasterCell, DataError> {
        // The metadata (depth unit, intrinsics, label range, threshold) is the format's,
        // whoever renders it.
        let mut meta = SyntheticCell::new(cfg.clone())?.meta();
        meta.description = Some(format!(
            "rastercell v{VERSION} (a z-buffer renderer written apart from pih's generator and \
             altcell): task {}, camera {}, background {}, seed {}",
            cfg.task,
            cfg.camera,
            format!("{:?}", cfg.background).to_lowercase(),
            cfg.seed
        ));
        Ok(RasterCell { cfg, meta })
    }

    /// The configuration.
    pub fn config(&self) -> &SynthConfig {
        &self.cfg
    }

    /// Scene `index`: deterministic in `(seed, index)`.
    pub fn scene(&self, index: u64) -> (RgbdFrame, Label) {
        let mut rng = self.rng(index);
        let label = self.draw_label(&mut rng);
        (self.render(label, &mut rng, |_| true).frame, label)
    }

    fn rng(&self, index: u64) -> ChaCha8Rng {
        let mut rng = ChaCha8Rng::seed_from_u64(self.cfg.seed ^ SALT);
        rng.set_stream(index);
        rng
    }

    /// The label: alpha uniform on [0, 360), r uniform on the task's range.
    fn draw_label(&self, rng: &mut ChaCha8Rng) -> Label {
        let (lo, hi) = self.cfg.r_range_mm();
        let alpha_deg = (rng.random::<f32>() * 360.0).rem_euclid(360.0);
        let r_mm = (lo + (hi - lo) * rng.random::<f32>()).clamp(lo, hi);
        Label { alpha_deg, r_mm }
    }

    /// Lays out and renders the scene of `label`, drawing only the materials `keep` accepts.
    fn render(&self, label: Label, rng: &mut ChaCha8Rng, keep: impl Fn(u8) -> bool) -> Rendered {
        let (w, h) = (self.cfg.width as usize, self.cfg.height as usize);
        let scene = layout::lay_out(&self.cfg, label.alpha_deg, label.r_mm, rng);
        let intr = self.meta.intrinsics;
        let cam = raster::Pinhole {
            world_from_camera: scene.camera,
            fx: intr.fx,
            fy: intr.fy,
            cx: intr.cx,
            cy: intr.cy,
        };
        let shadow = raster::ShadowMap::new(
            &scene.mesh,
            scene.light.to_light,
            mesh::V3::zeros(),
            SHADOW_HALF_MM,
            SHADOW_TEXELS,
            |m| m != layout::M_TABLE && keep(m),
        );
        let g = raster::render(&scene.mesh, &cam, w, h, &keep);
        let lit = shade::shade(
            &g,
            &scene.mesh,
            &scene.surfaces,
            &cam,
            &scene.light,
            &shadow,
        );
        let rgb = optics::capture(&lit.radiance, w, h, &scene.colour);
        let depth_mm = match scene.sensor {
            CameraKind::Stereo => {
                let lum: Vec<f32> = lit
                    .radiance
                    .chunks_exact(3)
                    .map(|c| 0.2126 * c[0] + 0.7152 * c[1] + 0.0722 * c[2])
                    .collect();
                depth::stereo(&lit.z_mm, &lum, w, h, intr.fx, scene.sensor_seed)
            }
            CameraKind::Lidar => depth::lidar(
                &lit.z_mm,
                &lit.reflect,
                &lit.facing,
                w,
                h,
                intr.fx,
                intr.fy,
                scene.sensor_seed,
            ),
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
        Rendered {
            scene,
            cam,
            g,
            frame: RgbdFrame {
                width: self.cfg.width,
                height: self.cfg.height,
                rgb,
                depth: Some(depth),
                depth_scale_m: self.meta.depth_scale_m,
            },
        }
    }
}

impl SceneSource for RasterCell {
    fn scene(&self, index: u64) -> (RgbdFrame, Label) {
        RasterCell::scene(self, index)
    }

    fn meta(&self) -> DatasetMeta {
        self.meta.clone()
    }
}

#[cfg(test)]
mod tests;
