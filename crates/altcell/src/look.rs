//! One scene of the cell: the connector and its part, the (bent) peg and the gripper, the
//! table and its clutter, the lamps, the camera's mount and optics — drawn from a seeded
//! generator and the task's documented geometry.

use crate::sdf::{Shape, Solid, V, World};
use crate::shade::{Lamp, Material, Optics, Stage, Texture};
use data::{Background, CameraKind, Colours, SynthConfig, Task};
use frames::{HandEye, Mount};
use nalgebra::{Isometry3, Translation3, UnitQuaternion, Vector3};
use rand::Rng;
use std::f32::consts::TAU;

/// Segments of a flexible peg's centre line.
const SEGMENTS: usize = 12;
/// Length of the peg drawn above the grip, mm.
const ABOVE_GRIP_MM: f32 = 30.0;

/// A drawn scene: what to render, from where, and the sensor.
pub(crate) struct Drawn {
    pub stage: Stage,
    /// `hole_from_camera` (insertion frame, mm).
    pub camera: Isometry3<f32>,
    pub optics: Optics,
    pub sensor: CameraKind,
    /// Centre of the peg's tip face (insertion frame, mm).
    #[cfg_attr(not(test), allow(dead_code))]
    pub tip: V,
}

fn uni<R: Rng + ?Sized>(rng: &mut R, lo: f32, hi: f32) -> f32 {
    lo + (hi - lo) * rng.random::<f32>()
}

fn sym<R: Rng + ?Sized>(rng: &mut R, x: f32) -> f32 {
    uni(rng, -x, x)
}

fn tint<R: Rng + ?Sized>(rng: &mut R, c: [f32; 3], amount: f32) -> [f32; 3] {
    let k = 1.0 + sym(rng, amount);
    c.map(|x| (x * k * (1.0 + sym(rng, 0.4 * amount))).clamp(0.01, 0.95))
}

fn one_of<R: Rng + ?Sized>(rng: &mut R, list: &[[f32; 3]]) -> [f32; 3] {
    list[rng.random_range(0..list.len())]
}

fn any_colour<R: Rng + ?Sized>(rng: &mut R) -> [f32; 3] {
    [(); 3].map(|_| uni(rng, 0.03, 0.9))
}

// Linear albedos of this renderer's own palettes.
const TUBES: [[f32; 3]; 5] = [
    [0.72, 0.76, 0.80],
    [0.70, 0.46, 0.16],
    [0.34, 0.52, 0.78],
    [0.84, 0.84, 0.80],
    [0.48, 0.72, 0.52],
];
const CONNECTORS: [[f32; 3]; 7] = [
    [0.85, 0.85, 0.83],
    [0.10, 0.22, 0.60],
    [0.80, 0.62, 0.08],
    [0.62, 0.10, 0.08],
    [0.12, 0.45, 0.18],
    [0.40, 0.40, 0.42],
    [0.05, 0.05, 0.06],
];
const PLATES: [[f32; 3]; 5] = [
    [0.55, 0.56, 0.58],
    [0.20, 0.20, 0.22],
    [0.07, 0.07, 0.08],
    [0.70, 0.70, 0.67],
    [0.14, 0.24, 0.48],
];
const METALS: [[f32; 3]; 3] = [[0.62, 0.62, 0.64], [0.50, 0.48, 0.45], [0.70, 0.68, 0.62]];
const WOODS: [[f32; 3]; 3] = [[0.45, 0.28, 0.14], [0.62, 0.45, 0.27], [0.30, 0.18, 0.10]];

/// The material ids of the fixed parts.
const M_TABLE: u8 = 0;
const M_PLATE: u8 = 1;
const M_CONNECTOR: u8 = 2;
const M_PEG: u8 = 3;
const M_LUMEN: u8 = 4;
const M_GRIPPER: u8 = 5;
const M_BORE: u8 = 6;

fn table_material<R: Rng + ?Sized>(rng: &mut R, background: Background) -> Material {
    let kind = rng.random_range(0..4u8);
    let seed = rng.random();
    let mut m = match kind {
        0 => {
            let a = uni(rng, 0.0, TAU);
            let base = one_of(rng, &WOODS);
            Material {
                albedo: tint(rng, base, 0.15),
                spec: 0.04,
                shine: 12.0,
                wrap: 0.0,
                tex: Texture::Grain {
                    period_mm: uni(rng, 2.0, 9.0),
                    dir: [a.cos(), a.sin()],
                    c2: tint(rng, base, 0.15).map(|c| c * 0.6),
                    seed,
                },
            }
        }
        1 => Material {
            albedo: tint(rng, [0.45, 0.46, 0.47], 0.3),
            spec: 0.05,
            shine: 20.0,
            wrap: 0.0,
            tex: Texture::Mottled {
                scale_mm: uni(rng, 1.0, 8.0),
                amp: uni(rng, 0.05, 0.2),
                seed,
            },
        },
        2 => Material {
            albedo: tint(rng, [0.06, 0.06, 0.065], 0.3),
            spec: 0.02,
            shine: 6.0,
            wrap: 0.0,
            tex: Texture::Speckle {
                scale_mm: uni(rng, 0.4, 1.2),
                density: 0.15,
                seed,
            },
        },
        _ => Material {
            albedo: tint(rng, [0.78, 0.78, 0.75], 0.1),
            spec: 0.03,
            shine: 10.0,
            wrap: 0.0,
            tex: Texture::Mottled {
                scale_mm: uni(rng, 3.0, 15.0),
                amp: 0.06,
                seed,
            },
        },
    };
    if background == Background::Cluttered {
        m.albedo = any_colour(rng);
    }
    m
}

/// The peg's centre line from the grip: points at axial depths `0..=depth` below the grip and
/// the tip's depth and lateral offset. The shape blends a uniform bend (end moment) with an
/// end-loaded cantilever by `beta`; `theta` is the tip's tangent turn. Returns the points
/// (relative to the grip, in (axial, lateral) terms) and the tip slope.
fn centre_line(len: f32, theta: f32, beta: f32) -> (Vec<(f32, f32)>, f32) {
    let shape = |x: f32| (1.0 - beta) * x * x + beta * x * x * (3.0 - x) / 2.0;
    let slope = |x: f32| (1.0 - beta) * 2.0 * x + beta * (6.0 * x - 3.0 * x * x) / 2.0;
    let tan = theta.tan();
    // Axial depth `z` so that the curve's arc length is `len`.
    let mut z = len;
    for _ in 0..6 {
        let delta = z * tan / (2.0 - 0.5 * beta);
        let mut arc = 0.0;
        let steps = 64;
        for k in 0..steps {
            let x = (k as f32 + 0.5) / steps as f32;
            let d = delta / z * slope(x);
            arc += (1.0 + d * d).sqrt() * z / steps as f32;
        }
        z *= len / arc.max(1e-6);
    }
    let delta = z * tan / (2.0 - 0.5 * beta);
    let points = (0..=SEGMENTS)
        .map(|k| {
            let x = k as f32 / SEGMENTS as f32;
            (z * x, delta * shape(x))
        })
        .collect();
    (points, tan)
}

/// Draws scene `rng` with the label `(alpha_deg, r_mm)`.
pub(crate) fn draw(cfg: &SynthConfig, alpha_deg: f32, r_mm: f32, rng: &mut impl Rng) -> Drawn {
    let peg_r = 0.5 * cfg.peg_diameter_mm;
    let hole_r = 0.5 * cfg.hole_diameter_mm;
    let random = cfg.colours == Colours::Random;
    let colour = |rng: &mut dyn rand::RngCore, list: &[[f32; 3]]| {
        let c = one_of(rng, list);
        if random {
            any_colour(rng)
        } else {
            tint(rng, c, 0.1)
        }
    };

    // --- Materials.
    let table = table_material(rng, cfg.background);
    let (peg, connector) = match cfg.task {
        Task::MedicalPipe => (
            Material {
                albedo: colour(rng, &TUBES),
                spec: uni(rng, 0.03, 0.08),
                shine: uni(rng, 30.0, 120.0),
                wrap: uni(rng, 0.2, 0.6),
                tex: Texture::Plain,
            },
            Material::plain(colour(rng, &CONNECTORS), uni(rng, 0.03, 0.06), 40.0),
        ),
        Task::ElectricWire => (
            Material::plain(colour(rng, &METALS), uni(rng, 0.3, 0.7), 60.0),
            Material::plain(colour(rng, &CONNECTORS), 0.04, 30.0),
        ),
        Task::ClassicPih => (
            Material::plain(colour(rng, &METALS), uni(rng, 0.4, 0.8), 80.0),
            Material::plain(colour(rng, &PLATES), uni(rng, 0.1, 0.4), 30.0),
        ),
    };
    let plate_c = colour(rng, &PLATES);
    let plate = Material {
        albedo: plate_c,
        spec: uni(rng, 0.03, 0.3),
        shine: 25.0,
        wrap: 0.0,
        tex: Texture::Mottled {
            scale_mm: uni(rng, 0.3, 2.0),
            amp: uni(rng, 0.02, 0.08),
            seed: rng.random(),
        },
    };
    let gripper = Material::plain(
        one_of(rng, &[[0.05; 3], [0.5, 0.5, 0.52], [0.2, 0.2, 0.2]]),
        0.2,
        30.0,
    );
    let mut materials = vec![
        table,
        plate,
        connector,
        peg,
        Material::plain([0.01; 3], 0.0, 1.0),
        gripper,
        Material::plain(connector.albedo.map(|c| 0.5 * c), 0.0, 1.0),
    ];

    // --- The connector and its part (z into the part; the rim at z = 0).
    let mut solids = Vec::new();
    let (top, keep) = match cfg.task {
        Task::MedicalPipe => {
            let height = uni(rng, 8.0, 20.0);
            let r_out = hole_r + uni(rng, 1.0, 2.6);
            solids.push(Solid::new(
                Shape::Ring {
                    r_in: hole_r,
                    r_out,
                    z0: 0.0,
                    z1: height + 0.5,
                    round: uni(rng, 0.2, 0.6),
                },
                None,
                M_CONNECTOR,
            ));
            let mut keep = r_out;
            if rng.random::<f32>() < 0.5 {
                let flange = r_out + uni(rng, 1.5, 4.0);
                solids.push(Solid::new(
                    Shape::Ring {
                        r_in: hole_r,
                        r_out: flange,
                        z0: height - uni(rng, 1.5, 3.0),
                        z1: height + 0.5,
                        round: 0.4,
                    },
                    None,
                    M_CONNECTOR,
                ));
                keep = flange;
            }
            (height, keep)
        }
        Task::ElectricWire => {
            let (hx, hy, depth) = (uni(rng, 5.0, 9.0), uni(rng, 4.0, 7.0), uni(rng, 6.0, 12.0));
            solids.push(Solid::new(
                Shape::RoundBox {
                    c: V::new(
                        sym(rng, hx - hole_r - 2.0),
                        sym(rng, hy - hole_r - 2.0),
                        0.5 * depth,
                    ),
                    half: V::new(hx, hy, 0.5 * depth),
                    round: 0.6,
                },
                Some(Shape::Cylinder {
                    a: V::new(0.0, 0.0, -1.0),
                    b: V::new(0.0, 0.0, 8.0),
                    r: hole_r,
                }),
                M_CONNECTOR,
            ));
            (depth, hx.max(hy))
        }
        Task::ClassicPih => (0.0, hole_r + 2.0),
    };
    let thickness = uni(rng, 6.0, 25.0);
    let (hx, hy) = (uni(rng, 20.0, 45.0), uni(rng, 20.0, 45.0));
    let (ox, oy) = (
        sym(rng, (hx - keep - 3.0).max(0.0)),
        sym(rng, (hy - keep - 3.0).max(0.0)),
    );
    let bore_depth = if cfg.task == Task::ClassicPih {
        1.5 * cfg.hole_diameter_mm + 5.0
    } else {
        uni(rng, 3.0, 8.0)
    };
    solids.push(Solid::new(
        Shape::RoundBox {
            c: V::new(ox, oy, top + 0.5 * thickness),
            half: V::new(hx, hy, 0.5 * thickness),
            round: uni(rng, 0.5, 2.0),
        },
        Some(Shape::Cylinder {
            a: V::new(0.0, 0.0, top - 1.0),
            b: V::new(0.0, 0.0, top + bore_depth),
            r: hole_r,
        }),
        M_PLATE,
    ));
    // The bore's floor, darker than the part.
    solids.push(Solid::new(
        Shape::Cylinder {
            a: V::new(0.0, 0.0, top + bore_depth - 0.2),
            b: V::new(0.0, 0.0, top + bore_depth + 0.5),
            r: hole_r + 0.01,
        },
        None,
        M_BORE,
    ));
    let table_z = top + thickness;

    // --- The peg: tip at the label, hovering, bent.
    let (sa, ca) = alpha_deg.to_radians().sin_cos();
    let hover = uni(rng, 0.0, 3.0);
    let flexible = cfg.max_bend_deg > 0.0 && cfg.free_length_mm > 0.0;
    let theta = if flexible {
        uni(rng, 0.0, cfg.max_bend_deg.to_radians())
    } else {
        0.0
    };
    let phi = uni(rng, 0.0, TAU);
    let beta = rng.random::<f32>();
    let b = V::new(phi.cos(), phi.sin(), 0.0);
    let down = V::new(0.0, 0.0, 1.0);
    let tip = V::new(r_mm * ca, r_mm * sa, -hover - peg_r * theta.sin());
    let len = if flexible { cfg.free_length_mm } else { 40.0 };
    let (line, tip_slope) = centre_line(len, theta, beta);
    let (z_end, w_end) = line[SEGMENTS];
    let grip = tip - down * z_end - b * w_end;
    let points: Vec<V> = line.iter().map(|&(z, w)| grip + down * z + b * w).collect();
    let axis = (down + b * tip_slope).normalize();
    let lumen_r = if cfg.task == Task::MedicalPipe {
        peg_r * uni(rng, 0.55, 0.72)
    } else {
        0.0
    };
    let lumen = (lumen_r > 0.0).then_some(Shape::Cylinder {
        a: tip - axis * 6.0,
        b: tip + axis,
        r: lumen_r,
    });
    for k in 0..SEGMENTS {
        let (a, c) = (points[k], points[k + 1]);
        // The last segment ends flat at the tip face, along the tip's tangent.
        let c = if k + 1 == SEGMENTS { tip } else { c };
        solids.push(Solid::new(
            Shape::Cylinder { a, b: c, r: peg_r },
            lumen,
            M_PEG,
        ));
        if k > 0 {
            solids.push(Solid::new(Shape::Ball { c: a, r: peg_r }, lumen, M_PEG));
        }
    }
    if lumen_r > 0.0 {
        solids.push(Solid::new(
            Shape::Cylinder {
                a: tip - axis * 6.0,
                b: tip - axis * 5.5,
                r: lumen_r + 0.01,
            },
            None,
            M_LUMEN,
        ));
    }
    solids.push(Solid::new(
        Shape::Cylinder {
            a: grip - down * ABOVE_GRIP_MM,
            b: grip,
            r: peg_r,
        },
        None,
        M_PEG,
    ));
    // Gripper fingers either side of the grip, most of the time: they close along the tool's
    // x axis, across the camera's line of sight (which comes from the +y side).
    if rng.random::<f32>() < 0.7 {
        let yaw = sym(rng, 0.25);
        let side = V::new(yaw.cos(), yaw.sin(), 0.0);
        let (fw, fd, fh) = (uni(rng, 1.5, 3.0), uni(rng, 3.0, 6.0), uni(rng, 5.0, 10.0));
        for s in [-1.0f32, 1.0] {
            // The fingers end 1 mm above the grip.
            let c = grip + side * (s * (peg_r + fw)) - down * (fh + 1.0);
            let half = V::new(
                (fw * side.x).abs() + (fd * side.y).abs(),
                (fw * side.y).abs() + (fd * side.x).abs(),
                fh,
            );
            solids.push(Solid::new(
                Shape::RoundBox {
                    c,
                    half,
                    round: 0.5,
                },
                None,
                M_GRIPPER,
            ));
        }
    }

    // --- Clutter on the table, clear of the part.
    if cfg.background == Background::Cluttered {
        for _ in 0..rng.random_range(4..=10) {
            let size = uni(rng, 4.0, 18.0);
            let (x, y) = (uni(rng, -120.0, 120.0), uni(rng, -120.0, 120.0));
            if (x - ox).abs() < hx + size + 2.0 && (y - oy).abs() < hy + size + 2.0 {
                continue;
            }
            let mat = materials.len() as u8;
            let seed = rng.random();
            materials.push(Material {
                albedo: any_colour(rng),
                spec: uni(rng, 0.0, 0.5),
                shine: uni(rng, 5.0, 80.0),
                wrap: 0.0,
                tex: if rng.random::<f32>() < 0.5 {
                    Texture::Mottled {
                        scale_mm: uni(rng, 1.0, 10.0),
                        amp: uni(rng, 0.2, 0.6),
                        seed,
                    }
                } else {
                    Texture::Plain
                },
            });
            let height = uni(rng, 3.0, thickness.max(6.0) + 10.0);
            let shape = match rng.random_range(0..3u8) {
                0 => Shape::Ball {
                    c: V::new(x, y, table_z - 0.5 * size),
                    r: 0.5 * size,
                },
                1 => Shape::RoundBox {
                    c: V::new(x, y, table_z - 0.5 * height),
                    half: V::new(size, uni(rng, 0.3, 1.0) * size, 0.5 * height),
                    round: 1.0,
                },
                _ => Shape::Cylinder {
                    a: V::new(x, y, table_z - height),
                    b: V::new(x, y, table_z),
                    r: 0.6 * size,
                },
            };
            solids.push(Solid::new(shape, None, mat));
        }
    }

    // --- The camera's mount on the tool (the tool at the unbent tip, aligned with the hole).
    let tcp = grip + down * len;
    let jd = cfg.pose_jitter_deg.to_radians();
    let jm = cfg.pose_jitter_mm;
    let mount = Mount {
        distance_m: f64::from(cfg.camera_distance_mm + sym(rng, 3.0 * jm)) * 1e-3,
        tilt_rad: f64::from((cfg.camera_tilt_deg.to_radians() + sym(rng, jd)).max(0.0)),
        side_rad: f64::from(sym(rng, jd)),
        roll_rad: f64::from(cfg.camera_roll_deg.to_radians() + sym(rng, jd)),
        aim_m: [(); 3].map(|_| f64::from(sym(rng, jm)) * 1e-3),
    };
    let mut hand_eye = HandEye::from_mount(&mount);
    if cfg.hand_eye_error_mm > 0.0 || cfg.hand_eye_error_deg > 0.0 {
        let dir = |rng: &mut dyn rand::RngCore| {
            let z = uni(rng, -1.0, 1.0);
            let a = uni(rng, 0.0, TAU);
            let s = (1.0 - z * z).max(0.0).sqrt();
            Vector3::new(f64::from(s * a.cos()), f64::from(s * a.sin()), f64::from(z))
        };
        let t = dir(rng) * f64::from(cfg.hand_eye_error_mm) * 1e-3;
        let axis = dir(rng) * f64::from(cfg.hand_eye_error_deg.to_radians());
        hand_eye.tool_from_camera *= Isometry3::from_parts(
            Translation3::from(t),
            UnitQuaternion::from_scaled_axis(axis),
        );
    }
    let hole_from_tool = Isometry3::from_parts(
        Translation3::new(
            f64::from(tcp.x) * 1e-3,
            f64::from(tcp.y) * 1e-3,
            f64::from(tcp.z) * 1e-3,
        ),
        UnitQuaternion::identity(),
    );
    let cam = hand_eye.hole_from_camera(&hole_from_tool);
    let mut camera: Isometry3<f32> = nalgebra::convert(cam);
    camera.translation.vector *= 1e3;

    // --- Lamps: a key lamp in the room, sometimes a ring light at the lens, the sky.
    let el = uni(rng, 30f32.to_radians(), 80f32.to_radians());
    let az = uni(rng, 0.0, TAU);
    let dist = uni(rng, 250.0, 700.0);
    let key = uni(rng, cfg.light_intensity[0], cfg.light_intensity[1]);
    let warm = sym(rng, 0.08);
    let mut lamps = vec![Lamp {
        pos: V::new(el.cos() * az.cos(), el.cos() * az.sin(), -el.sin()) * dist,
        power: [1.0 + warm, 1.0, 1.0 - warm].map(|c| c * key * (dist / 100.0).powi(2)),
        hardness: uni(rng, 6.0, 32.0),
    }];
    if rng.random::<f32>() < 0.5 {
        let p = camera.translation.vector;
        let ring = uni(rng, 0.1, 0.5) * (p.norm() / 100.0).powi(2);
        lamps.push(Lamp {
            pos: p + camera.rotation * V::new(0.0, -6.0, 0.0),
            power: [ring; 3],
            hardness: 16.0,
        });
    }
    let sky = uni(rng, 0.04, 0.25);
    let optics = Optics {
        exposure: uni(rng, cfg.exposure[0], cfg.exposure[1]),
        vignetting: uni(rng, 0.0, 0.35),
        blur_px: uni(rng, 0.25, 0.8) * cfg.width as f32 / 320.0,
        noise_gain: uni(rng, cfg.image_noise[0], cfg.image_noise[1]),
        white: [(); 3].map(|_| 1.0 + sym(rng, 0.06)),
    };
    let sensor =
        if cfg.other_sensor_fraction > 0.0 && rng.random::<f32>() < cfg.other_sensor_fraction {
            cfg.camera.other()
        } else {
            cfg.camera
        };
    materials.shrink_to_fit();
    Drawn {
        stage: Stage {
            world: World {
                table_z,
                table_mat: M_TABLE,
                solids,
            },
            materials,
            lamps,
            ambient: [sky * 0.95, sky, sky * 1.08],
        },
        camera,
        optics,
        sensor,
        tip,
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_centre_line_keeps_its_length_and_ends_at_the_bend() {
        for beta in [0.0f32, 0.5, 1.0] {
            for deg in [0.0f32, 10.0, 25.0, 40.0] {
                let theta = deg.to_radians();
                let (pts, slope) = centre_line(35.0, theta, beta);
                let len: f32 = pts
                    .windows(2)
                    .map(|w| (w[1].0 - w[0].0).hypot(w[1].1 - w[0].1))
                    .sum();
                assert!((len - 35.0).abs() < 0.15, "beta {beta} {deg}°: {len}");
                assert!((slope.atan() - theta).abs() < 1e-4);
                assert_eq!(pts[0], (0.0, 0.0));
                // More bend, more lateral offset; none without.
                if deg == 0.0 {
                    assert!(pts[SEGMENTS].1.abs() < 1e-6);
                } else {
                    assert!(pts[SEGMENTS].1 > 0.1 * deg.to_radians() * 35.0);
                }
            }
        }
    }
}
