//! Sampling one scene: part, peg (rigid or bent), camera pose, light, materials, clutter.
//!
//! World frame = insertion frame: origin at the hole centre on the part's top surface, z up
//! (out of the part, towards the gripper). The label `(alpha, r)` is the position of the
//! peg's *tip* centre in the xy plane: `(r cos alpha, r sin alpha)`.

use super::Resolved;
use super::camera::Camera;
use super::geom::{Prim, V3};
use super::texture::{Material, Texture};
use crate::kinds::{Background, CameraKind};
use crate::synth::config::Colours;
use frames::{HandEye, Mount};
use nalgebra::{Isometry3, Translation3, UnitQuaternion, Vector3};
use rand::Rng;
use std::f32::consts::TAU;

/// A directional light plus a hemispherical ambient term.
#[derive(Clone, Copy, Debug)]
pub(crate) struct Light {
    /// Unit vector towards the light.
    pub dir: V3,
    pub intensity: f32,
    pub ambient: f32,
    pub colour: [f32; 3],
}

/// Everything the renderer needs for one frame.
#[derive(Clone, Debug)]
pub(crate) struct Scene {
    pub camera: Camera,
    pub light: Light,
    pub materials: Vec<Material>,
    pub prims: Vec<Prim>,
    pub exposure: f32,
    /// Gain on the image sensor's read and shot noise (1 = the nominal sensor).
    pub noise_gain: f32,
    /// The depth sensor model this scene's depth goes through.
    pub sensor: CameraKind,
    pub noise_seed: u64,
    /// Centre of the peg's tip face (the label point), part frame, mm.
    #[cfg_attr(not(test), allow(dead_code))]
    pub tip: V3,
}

/// The random part of a scene that does not depend on the peg's pose.
#[derive(Clone, Debug)]
pub(crate) struct Look {
    pub materials: Vec<Material>,
    /// Ground, part, hole, boss and clutter (the peg is added by [`compose`]).
    pub prims: Vec<Prim>,
    pub light: Light,
    pub exposure: f32,
    /// Gain on the image sensor's noise.
    pub noise_gain: f32,
    /// The depth sensor model (the config's camera, or the other one for a mixed set).
    pub sensor: CameraKind,
    /// Hover height of a dataset scene's tip above the surface (mm).
    pub tip_h: f32,
    /// Bend of a dataset scene's flexible peg: (tangent turn, direction in the part frame).
    pub bend: (f32, f32),
    /// The camera's actual mount on the tool (nominal, jittered, plus any hand-eye error).
    pub hand_eye: HandEye,
}

/// Where the peg and the tool are, in the part frame (mm).
#[derive(Clone, Copy, Debug)]
pub(crate) struct PegPose {
    /// The tool (TCP) frame: the camera's mount point. Its z points into the part.
    pub part_from_tool: Isometry3<f64>,
    /// Centre of the peg's tip face.
    pub tip: V3,
    /// Unit direction of the peg axis at the tip, from the tip toward the gripper.
    pub axis: V3,
    /// Bend of a flexible peg: tangent turn between grip and tip (rad) and the unit direction
    /// the tip is displaced toward (⊥ `axis`); `None` for a rigid peg.
    pub bend: Option<(f32, V3)>,
}

/// A renderer vector from a nalgebra one (same unit).
pub(crate) fn v3(v: &Vector3<f64>) -> V3 {
    V3::new(v.x as f32, v.y as f32, v.z as f32)
}

/// `part_from_tool` of a tool at `point` (mm, part frame) aligned with the hole: z into the part.
pub(crate) fn aligned_tool(point: V3) -> Isometry3<f64> {
    Isometry3::from_parts(
        Translation3::new(f64::from(point.x), f64::from(point.y), f64::from(point.z)),
        frames::part_from_insertion().rotation,
    )
}

/// The peg pose of a dataset scene: tip at the label, `look`'s hover height and bend, the tool
/// where an unbent peg's tip would be.
pub(crate) fn dataset_pose(p: &Resolved, look: &Look, alpha_rad: f32, r_mm: f32) -> PegPose {
    label_pose(p, look.tip_h, look.bend, alpha_rad, r_mm)
}

/// The peg pose of label `(alpha_rad, r_mm)` at tip height `tip_h` (mm) with `bend` (tangent
/// turn, direction) for a flexible peg: the one mapping from labels to renderer geometry.
pub(crate) fn label_pose(
    p: &Resolved,
    tip_h: f32,
    bend: (f32, f32),
    alpha_rad: f32,
    r_mm: f32,
) -> PegPose {
    // The label is in the insertion frame; the part frame mirrors y.
    let (sa, ca) = alpha_rad.sin_cos();
    let (x, y) = (r_mm * ca, -r_mm * sa);
    let up = V3::new(0.0, 0.0, 1.0);
    if p.flexible {
        let (theta, phi) = bend;
        let b = V3::new(phi.cos(), phi.sin(), 0.0);
        // The tilted tip face's lowest rim point sits tip_h above the top surface.
        let tip = V3::new(x, y, tip_h + p.geom.peg_r * theta.sin());
        let grip = tip - arc(p.free_length_mm, theta, b, up * -1.0, p.free_length_mm);
        let tool = grip + V3::new(0.0, 0.0, -p.free_length_mm);
        PegPose {
            part_from_tool: aligned_tool(tool),
            tip,
            axis: up,
            bend: Some((theta, b)),
        }
    } else {
        let tip = V3::new(x, y, tip_h);
        PegPose {
            part_from_tool: aligned_tool(tip),
            tip,
            axis: up,
            bend: None,
        }
    }
}

/// A point `s` along a circular arc of length `len` that leaves the grip along `down` and turns
/// by `theta` toward `b`, relative to the grip.
fn arc(len: f32, theta: f32, b: V3, down: V3, s: f32) -> V3 {
    if theta < 1e-4 {
        down * s
    } else {
        let k = theta / len;
        b * ((1.0 - (k * s).cos()) / k) + down * ((k * s).sin() / k)
    }
}

fn uni(rng: &mut impl Rng, lo: f32, hi: f32) -> f32 {
    lo + (hi - lo) * rng.random::<f32>()
}

fn sym(rng: &mut impl Rng, x: f32) -> f32 {
    uni(rng, -x, x)
}

fn jitter_colour(rng: &mut impl Rng, c: [f32; 3], amount: f32) -> [f32; 3] {
    let k = 1.0 + sym(rng, amount);
    [
        (c[0] * k * (1.0 + sym(rng, 0.5 * amount))).clamp(0.005, 0.95),
        (c[1] * k * (1.0 + sym(rng, 0.5 * amount))).clamp(0.005, 0.95),
        (c[2] * k * (1.0 + sym(rng, 0.5 * amount))).clamp(0.005, 0.95),
    ]
}

fn pick(rng: &mut impl Rng, palette: &[[f32; 3]]) -> [f32; 3] {
    palette[rng.random_range(0..palette.len())]
}

fn random_colour(rng: &mut impl Rng) -> [f32; 3] {
    [
        uni(rng, 0.02, 0.85),
        uni(rng, 0.02, 0.85),
        uni(rng, 0.02, 0.85),
    ]
}

fn random_texture(rng: &mut impl Rng) -> Texture {
    let c2 = random_colour(rng);
    match rng.random_range(0..4u8) {
        0 => {
            let a = uni(rng, 0.0, TAU);
            Texture::Stripes {
                c2,
                period_mm: uni(rng, 3.0, 25.0),
                dir: [a.cos(), a.sin()],
                phase: uni(rng, 0.0, 1.0),
            }
        }
        1 => Texture::Checker {
            c2,
            size_mm: uni(rng, 4.0, 25.0),
        },
        2 => Texture::Blobs {
            c2,
            scale_mm: uni(rng, 4.0, 30.0),
            seed: rng.random(),
        },
        _ => Texture::Noise {
            amp: uni(rng, 0.3, 0.8),
            scale_mm: uni(rng, 1.5, 12.0),
            seed: rng.random(),
        },
    }
}

const STEEL: [[f32; 3]; 3] = [[0.55, 0.55, 0.57], [0.45, 0.46, 0.48], [0.65, 0.64, 0.62]];
const ALUMINIUM: [[f32; 3]; 5] = [
    [0.62, 0.63, 0.65],
    [0.50, 0.52, 0.55],
    [0.08, 0.15, 0.45],
    [0.45, 0.06, 0.05],
    [0.05, 0.05, 0.06],
];
const WIRE: [[f32; 3]; 6] = [
    [0.55, 0.04, 0.03],
    [0.03, 0.03, 0.035],
    [0.03, 0.10, 0.50],
    [0.70, 0.55, 0.04],
    [0.75, 0.75, 0.72],
    [0.05, 0.35, 0.06],
];
const PLASTIC: [[f32; 3]; 5] = [
    [0.80, 0.80, 0.78],
    [0.65, 0.58, 0.45],
    [0.04, 0.04, 0.045],
    [0.35, 0.36, 0.38],
    [0.06, 0.30, 0.10],
];
const TUBE: [[f32; 3]; 4] = [
    [0.82, 0.82, 0.80],
    [0.55, 0.70, 0.85],
    [0.70, 0.75, 0.72],
    [0.85, 0.80, 0.60],
];
const CONNECTOR: [[f32; 3]; 4] = [
    [0.85, 0.85, 0.85],
    [0.10, 0.30, 0.75],
    [0.80, 0.35, 0.08],
    [0.45, 0.70, 0.55],
];
const TABLE: [[f32; 3]; 5] = [
    [0.30, 0.30, 0.30],
    [0.55, 0.48, 0.38],
    [0.12, 0.16, 0.28],
    [0.20, 0.28, 0.18],
    [0.70, 0.70, 0.68],
];

/// Material slots.
const M_GROUND: u8 = 0;
const M_PART: u8 = 1;
const M_WALL: u8 = 2;
const M_BOTTOM: u8 = 3;
const M_BOSS: u8 = 4;
pub(crate) const M_PEG: u8 = 5;
const M_LUMEN: u8 = 6;

/// Draws the look of a scene: materials, part, clutter, light, the camera's mount (jittered by
/// the config's pose jitter, plus its hand-eye error), and a dataset scene's hover height and
/// bend.
pub(crate) fn draw_look(p: &Resolved, rng: &mut impl Rng) -> Look {
    let g = p.geom;
    use crate::kinds::Task;

    // --- Materials.
    let (peg_c, peg_spec, peg_shine, part_c, part_spec, boss_c) = match p.task {
        Task::ClassicPih => {
            let part = pick(rng, &ALUMINIUM);
            (
                pick(rng, &STEEL),
                uni(rng, 0.4, 0.9),
                5u8,
                part,
                uni(rng, 0.15, 0.5),
                part,
            )
        }
        Task::ElectricWire => {
            let housing = pick(rng, &PLASTIC);
            (
                pick(rng, &WIRE),
                uni(rng, 0.1, 0.35),
                4u8,
                housing,
                uni(rng, 0.05, 0.25),
                housing,
            )
        }
        Task::MedicalPipe => (
            pick(rng, &TUBE),
            uni(rng, 0.2, 0.5),
            5u8,
            pick(rng, &PLASTIC),
            uni(rng, 0.05, 0.3),
            pick(rng, &CONNECTOR),
        ),
    };
    let peg_c = jitter_colour(rng, peg_c, 0.12);
    let part_c = jitter_colour(rng, part_c, 0.12);
    let boss_c = jitter_colour(rng, boss_c, 0.12);
    // Any colour at all instead of the task's palettes (drawn after them, so the default
    // scenes' draws stay as they were).
    let (peg_c, part_c, boss_c) = match p.colours {
        Colours::Task => (peg_c, part_c, boss_c),
        Colours::Random => (random_colour(rng), random_colour(rng), random_colour(rng)),
    };
    let mut materials = vec![
        Material::plain([0.3; 3], 0.05, 2), // ground, set below
        Material {
            albedo: part_c,
            spec: part_spec,
            shine_log2: 4,
            tex: Texture::Noise {
                amp: uni(rng, 0.02, 0.12),
                scale_mm: uni(rng, 0.5, 4.0),
                seed: rng.random(),
            },
        },
        Material::plain(
            [part_c[0] * 0.8, part_c[1] * 0.8, part_c[2] * 0.8],
            part_spec * 0.5,
            3,
        ),
        Material::plain([0.02, 0.02, 0.02], 0.0, 1),
        Material::plain(boss_c, part_spec, 4),
        Material::plain(peg_c, peg_spec, peg_shine),
        Material::plain([0.015, 0.015, 0.015], 0.0, 1),
    ];
    let ground = match p.background {
        Background::Flat => {
            let base = pick(rng, &TABLE);
            Material::plain(jitter_colour(rng, base, 0.2), 0.03, 2)
        }
        Background::Cluttered => Material {
            albedo: random_colour(rng),
            spec: uni(rng, 0.0, 0.2),
            shine_log2: 3,
            tex: random_texture(rng),
        },
    };
    materials[M_GROUND as usize] = ground;

    // --- Part.
    let (z_top, boss_h) = match g.boss {
        Some((_, h)) => {
            let bh = uni(rng, h[0], h[1]);
            (-bh, bh)
        }
        None => (0.0, 0.0),
    };
    let block_h = uni(rng, 40.0, 80.0);
    let hs = uni(rng, g.block_half[0], g.block_half[1]);
    let keep = g.boss.map_or(g.hole_r + g.chamfer, |(ro, _)| ro) + 3.0;
    let slack = (hs - keep).max(0.0);
    let (ox, oy) = (sym(rng, slack), sym(rng, slack));
    let z_ground = z_top - block_h;
    let mut prims = vec![
        Prim::Ground {
            z: z_ground,
            mat: M_GROUND,
        },
        Prim::Block {
            min: V3::new(ox - hs, oy - hs, z_ground),
            max: V3::new(ox + hs, oy + hs, z_top),
            cut_r: if g.boss.is_some() {
                g.hole_r
            } else {
                g.hole_r + g.chamfer
            },
            mat: M_PART,
        },
        Prim::Hole {
            r: g.hole_r,
            chamfer: g.chamfer,
            depth: g.hole_depth.max(boss_h + 2.0),
            mat: M_WALL,
            mat_bottom: M_BOTTOM,
        },
    ];
    if let Some((r_out, _)) = g.boss {
        prims.push(Prim::Boss {
            r_out,
            r_in: g.hole_r + g.chamfer,
            z0: z_top,
            mat: M_BOSS,
        });
    }

    // --- A dataset scene's peg: hover height and bend.
    let tip_h = uni(rng, g.tip_height[0], g.tip_height[1]);
    let bend = if p.flexible {
        (uni(rng, 0.0, p.max_bend_rad), uni(rng, 0.0, TAU))
    } else {
        (0.0, 0.0)
    };

    // --- Camera mount on the tool: the nominal mount, jittered, plus the hand-eye error.
    let jd = p.jitter_rad;
    let jm = p.jitter_mm;
    let mount = Mount {
        distance_m: f64::from(p.camera_distance_mm + sym(rng, 3.0 * jm)) * 1e-3,
        tilt_rad: f64::from((p.tilt_rad + sym(rng, jd)).max(0.0)),
        side_rad: f64::from(sym(rng, jd)),
        roll_rad: f64::from(p.roll_rad + sym(rng, jd)),
        aim_m: [
            f64::from(sym(rng, jm)) * 1e-3,
            f64::from(sym(rng, jm)) * 1e-3,
            f64::from(sym(rng, jm)) * 1e-3,
        ],
    };
    let mut hand_eye = HandEye::from_mount(&mount);
    if p.hand_eye_error_mm > 0.0 || p.hand_eye_error_rad > 0.0 {
        // A fixed-size error in a random direction, in the camera frame.
        let t = random_unit(rng) * f64::from(p.hand_eye_error_mm) * 1e-3;
        let axis = random_unit(rng) * f64::from(p.hand_eye_error_rad);
        let error = Isometry3::from_parts(
            Translation3::from(t),
            UnitQuaternion::from_scaled_axis(axis),
        );
        hand_eye.tool_from_camera *= error;
    }

    // --- Clutter on the ground, kept off the part and below its top.
    if p.background == Background::Cluttered {
        let count = rng.random_range(4..=10);
        for _ in 0..count {
            let mat = materials.len() as u8;
            materials.push(Material {
                albedo: random_colour(rng),
                spec: uni(rng, 0.0, 0.6),
                shine_log2: rng.random_range(2..=6),
                tex: if rng.random::<f32>() < 0.6 {
                    random_texture(rng)
                } else {
                    Texture::Plain
                },
            });
            let size = uni(rng, 4.0, 20.0);
            let max_h = (block_h - 8.0).max(4.0);
            let mut pos = None;
            for _ in 0..12 {
                let x = uni(rng, -110.0, 110.0);
                let y = uni(rng, -70.0, 170.0);
                let clear = (x - ox).abs() > hs + size + 1.0 || (y - oy).abs() > hs + size + 1.0;
                if clear {
                    pos = Some((x, y));
                    break;
                }
            }
            let Some((x, y)) = pos else { continue };
            let prim = match rng.random_range(0..3u8) {
                0 => {
                    let r = size.min(0.5 * max_h);
                    Prim::Sphere {
                        c: V3::new(x, y, z_ground + r),
                        r,
                        mat,
                    }
                }
                1 => {
                    let h = uni(rng, 3.0, max_h);
                    let (hx, hy) = (size, uni(rng, 0.3, 1.0) * size);
                    Prim::Block {
                        min: V3::new(x - hx, y - hy, z_ground),
                        max: V3::new(x + hx, y + hy, z_ground + h),
                        cut_r: 0.0,
                        mat,
                    }
                }
                _ => Prim::Segment {
                    a: V3::new(x, y, z_ground),
                    u: V3::new(0.0, 0.0, 1.0),
                    len: uni(rng, 3.0, max_h),
                    r: 0.7 * size,
                    cap_start: false,
                    cap_end: true,
                    lumen_r: 0.0,
                    mat,
                    mat_lumen: mat,
                },
            };
            prims.push(prim);
        }
    }

    // --- Light.
    let el = uni(rng, 35f32.to_radians(), 85f32.to_radians());
    let az = uni(rng, 0.0, TAU);
    let light = Light {
        dir: V3::new(el.cos() * az.cos(), el.cos() * az.sin(), el.sin()),
        intensity: uni(rng, p.light_intensity[0], p.light_intensity[1]),
        ambient: uni(rng, 0.12, 0.3),
        colour: [
            1.0 + sym(rng, 0.05),
            1.0 + sym(rng, 0.05),
            1.0 + sym(rng, 0.05),
        ],
    };
    let exposure = uni(rng, p.exposure[0], p.exposure[1]);
    // Drawn last and only when they vary, so a default config's scenes are unchanged.
    let noise_gain = if p.image_noise[0] < p.image_noise[1] {
        uni(rng, p.image_noise[0], p.image_noise[1])
    } else {
        p.image_noise[0]
    };
    let sensor = if p.other_sensor_fraction > 0.0 && rng.random::<f32>() < p.other_sensor_fraction {
        p.camera.other()
    } else {
        p.camera
    };
    Look {
        materials,
        prims,
        light,
        exposure,
        noise_gain,
        sensor,
        tip_h,
        bend,
        hand_eye,
    }
}

fn random_unit(rng: &mut impl Rng) -> Vector3<f64> {
    loop {
        let v = Vector3::new(
            rng.random::<f64>() * 2.0 - 1.0,
            rng.random::<f64>() * 2.0 - 1.0,
            rng.random::<f64>() * 2.0 - 1.0,
        );
        let n = v.norm();
        if (1e-3..=1.0).contains(&n) {
            return v / n;
        }
    }
}

/// The scene of `look` with the peg at `pose`; `exposure` scales the look's exposure (frame
/// to frame flicker), `noise_seed` seeds the image noise.
pub(crate) fn compose(
    p: &Resolved,
    look: &Look,
    pose: &PegPose,
    exposure: f32,
    noise_seed: u64,
) -> Scene {
    let g = p.geom;
    let mut prims = look.prims.clone();
    let axis = pose.axis.norm();
    match pose.bend {
        Some((theta, b)) => {
            let len = p.free_length_mm;
            let down = axis * -1.0;
            let grip = pose.tip - arc(len, theta, b, down, len);
            const K: usize = 8;
            let mut prev = grip;
            for i in 1..=K {
                let next = grip + arc(len, theta, b, down, len * i as f32 / K as f32);
                let seg = next - prev;
                let l = seg.len();
                prims.push(Prim::Segment {
                    a: prev,
                    u: seg.norm(),
                    len: l,
                    r: g.peg_r,
                    cap_start: false,
                    cap_end: i == K,
                    lumen_r: g.lumen_r,
                    mat: M_PEG,
                    mat_lumen: M_LUMEN,
                });
                if i < K {
                    prims.push(Prim::Sphere {
                        c: next,
                        r: g.peg_r,
                        mat: M_PEG,
                    });
                }
                prev = next;
            }
            prims.push(Prim::Sphere {
                c: grip,
                r: g.peg_r,
                mat: M_PEG,
            });
            prims.push(Prim::Segment {
                a: grip,
                u: axis,
                len: 150.0,
                r: g.peg_r,
                cap_start: false,
                cap_end: false,
                lumen_r: 0.0,
                mat: M_PEG,
                mat_lumen: M_PEG,
            });
        }
        None => prims.push(Prim::Segment {
            a: pose.tip,
            u: axis,
            len: 150.0,
            r: g.peg_r,
            cap_start: true,
            cap_end: false,
            lumen_r: 0.0,
            mat: M_PEG,
            mat_lumen: M_PEG,
        }),
    }
    Scene {
        camera: tool_camera(p, &look.hand_eye, &pose.part_from_tool),
        light: look.light,
        materials: look.materials.clone(),
        prims,
        exposure: look.exposure * exposure,
        noise_gain: look.noise_gain,
        sensor: look.sensor,
        noise_seed,
        tip: pose.tip,
    }
}

/// The camera mounted by `hand_eye` on the tool at `part_from_tool` (mm): part_from_camera =
/// part_from_tool · tool_from_camera.
pub(crate) fn tool_camera(
    p: &Resolved,
    hand_eye: &HandEye,
    part_from_tool: &Isometry3<f64>,
) -> Camera {
    let mut tool_from_camera = hand_eye.tool_from_camera;
    tool_from_camera.translation.vector *= 1e3;
    let c = part_from_tool * tool_from_camera;
    let r = c.rotation.to_rotation_matrix();
    Camera {
        pos: v3(&c.translation.vector),
        x: v3(&r.matrix().column(0).into_owned()),
        y: v3(&r.matrix().column(1).into_owned()),
        z: v3(&r.matrix().column(2).into_owned()),
        intr: p.intr,
    }
}

/// Samples the scene of label `(alpha_rad, r_mm)` (insertion frame); all other randomness comes
/// from `rng`.
pub(crate) fn build(p: &Resolved, alpha_rad: f32, r_mm: f32, rng: &mut impl Rng) -> Scene {
    let look = draw_look(p, rng);
    let pose = dataset_pose(p, &look, alpha_rad, r_mm);
    compose(p, &look, &pose, 1.0, rng.random())
}
