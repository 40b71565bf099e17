//! One scene of the cell laid out as meshes: the part with its opening, the peg (its tip at
//! the label, bent along its own curvature profile), the gripper, the table and clutter;
//! the surfaces, the light, the camera's mount and its settings — all drawn from a seeded
//! generator and the config.
//!
//! Coordinates are the insertion frame in mm: z into the part, the hole's axis the z axis,
//! its rim at z = 0 (`frames`' convention).

use crate::mesh::{self, Mesh, V3};
use crate::optics::Colour;
use crate::shade::{Light, Pattern, Surface};
use data::{Background, CameraKind, Colours, SynthConfig, Task};
use frames::{HandEye, Mount};
use nalgebra::{Isometry3, Translation3, UnitQuaternion, Vector3};
use rand::Rng;
use std::f32::consts::TAU;

pub(crate) const M_TABLE: u8 = 0;
pub(crate) const M_PLATE: u8 = 1;
pub(crate) const M_CONNECTOR: u8 = 2;
pub(crate) const M_BORE: u8 = 3;
pub(crate) const M_FLOOR: u8 = 4;
pub(crate) const M_PEG: u8 = 5;
pub(crate) const M_TIP: u8 = 6;
pub(crate) const M_LUMEN: u8 = 7;
pub(crate) const M_GRIPPER: u8 = 8;
pub(crate) const M_PAD: u8 = 9;

/// Points of the peg's centre line between grip and tip.
const STATIONS: usize = 24;

/// The opening as drawn, for checks: the bore's radius, the chamfer's width at the rim, and
/// how far the flat top around it reaches from the axis (mm).
#[derive(Clone, Copy, Debug)]
#[cfg_attr(not(test), allow(dead_code))]
pub(crate) struct Opening {
    pub r_mm: f32,
    pub chamfer_mm: f32,
    pub flat_to_mm: f32,
}

/// A laid-out scene.
pub(crate) struct Scene {
    pub mesh: Mesh,
    pub surfaces: Vec<Surface>,
    pub light: Light,
    /// `hole_from_camera`, mm.
    pub camera: Isometry3<f32>,
    pub colour: Colour,
    pub sensor: CameraKind,
    /// Seed of the depth sensor's noise.
    pub sensor_seed: u64,
    /// Centre of the peg's tip face, and the tip's unit tangent (insertion frame).
    #[cfg_attr(not(test), allow(dead_code))]
    pub tip: V3,
    #[cfg_attr(not(test), allow(dead_code))]
    pub tip_axis: V3,
    #[cfg_attr(not(test), allow(dead_code))]
    pub opening: Opening,
}

fn uni<R: Rng + ?Sized>(rng: &mut R, lo: f32, hi: f32) -> f32 {
    lo + (hi - lo) * rng.random::<f32>()
}

fn sym<R: Rng + ?Sized>(rng: &mut R, x: f32) -> f32 {
    uni(rng, -x, x)
}

fn pick<R: Rng + ?Sized>(rng: &mut R, list: &[[f32; 3]]) -> [f32; 3] {
    list[rng.random_range(0..list.len())]
}

fn jitter<R: Rng + ?Sized>(rng: &mut R, c: [f32; 3]) -> [f32; 3] {
    let k = uni(rng, 0.85, 1.15);
    c.map(|x| (x * k * uni(rng, 0.95, 1.05)).clamp(0.005, 0.95))
}

fn anything<R: Rng + ?Sized>(rng: &mut R) -> [f32; 3] {
    [(); 3].map(|_| uni(rng, 0.02, 0.9))
}

// This renderer's palettes (linear albedo).
const STEELS: [[f32; 3]; 4] = [
    [0.56, 0.57, 0.58],
    [0.78, 0.60, 0.32],
    [0.32, 0.32, 0.34],
    [0.82, 0.82, 0.84],
];
const ANODISED: [[f32; 3]; 5] = [
    [0.035, 0.035, 0.04],
    [0.45, 0.06, 0.05],
    [0.06, 0.16, 0.45],
    [0.60, 0.60, 0.62],
    [0.25, 0.26, 0.27],
];
const INSULATION: [[f32; 3]; 6] = [
    [0.55, 0.04, 0.03],
    [0.03, 0.03, 0.03],
    [0.05, 0.15, 0.55],
    [0.75, 0.65, 0.05],
    [0.80, 0.80, 0.78],
    [0.20, 0.50, 0.10],
];
const CONDUCTORS: [[f32; 3]; 2] = [[0.90, 0.55, 0.38], [0.74, 0.74, 0.72]];
const PLASTICS: [[f32; 3]; 6] = [
    [0.80, 0.80, 0.76],
    [0.04, 0.04, 0.04],
    [0.70, 0.62, 0.48],
    [0.35, 0.35, 0.36],
    [0.10, 0.25, 0.55],
    [0.40, 0.20, 0.55],
];
const TUBING: [[f32; 3]; 4] = [
    [0.80, 0.85, 0.90],
    [0.75, 0.50, 0.15],
    [0.30, 0.50, 0.80],
    [0.88, 0.88, 0.85],
];
const WOOD: [[f32; 3]; 3] = [[0.50, 0.32, 0.16], [0.66, 0.50, 0.30], [0.32, 0.20, 0.10]];

fn table<R: Rng + ?Sized>(rng: &mut R, cluttered: bool) -> Surface {
    let seed = rng.random();
    let mut s = match rng.random_range(0..4u8) {
        0 => {
            let base = pick(rng, &WOOD);
            let base = jitter(rng, base);
            let a = uni(rng, 0.0, TAU);
            Surface {
                pattern: Pattern::Wood {
                    period_mm: uni(rng, 3.0, 12.0),
                    dir: [a.cos(), a.sin()],
                    dark: base.map(|c| c * 0.55),
                    seed,
                },
                ..Surface::plain(base, 0.6, 0.0)
            }
        }
        1 => Surface {
            pattern: Pattern::Noise {
                amp: uni(rng, 0.05, 0.25),
                scale_mm: uni(rng, 1.0, 6.0),
                seed,
            },
            ..Surface::plain(jitter(rng, [0.42, 0.43, 0.44]), 0.7, 0.0)
        },
        2 => Surface {
            pattern: Pattern::Noise {
                amp: 0.4,
                scale_mm: uni(rng, 0.3, 1.0),
                seed,
            },
            ..Surface::plain(jitter(rng, [0.05, 0.05, 0.055]), 0.9, 0.0)
        },
        _ => Surface {
            pattern: Pattern::Brushed {
                amp: 0.15,
                per_unit: 0.8,
                seed,
            },
            ..Surface::plain(jitter(rng, [0.62, 0.62, 0.63]), 0.45, 1.0)
        },
    };
    if cluttered {
        s.albedo = anything(rng);
    }
    s
}

/// The peg's centre line, from the grip to the tip, relative to the grip: (axial, lateral)
/// position and tangent turn at `STATIONS + 1` stations. The curvature falls off from the
/// clamp as `(1 − s/L)^p` (p = 0: an end moment, a circular arc; p = 1: a load at the tip;
/// p = 2: a load spread along it), scaled so that the tangent turns by `theta` at the tip.
/// The arc length is `len` by construction (unit-speed integration).
pub(crate) fn centre_line(len: f32, theta: f32, p: f32) -> Vec<(f32, f32, f32)> {
    let turn = |s: f32| theta * (1.0 - (1.0 - s / len).max(0.0).powf(p + 1.0));
    let sub = 8;
    let ds = len / (STATIONS * sub) as f32;
    let mut out = vec![(0.0, 0.0, 0.0)];
    let (mut a, mut l) = (0.0f32, 0.0f32);
    for k in 0..STATIONS * sub {
        let phi = turn((k as f32 + 0.5) * ds);
        a += phi.cos() * ds;
        l += phi.sin() * ds;
        if (k + 1) % sub == 0 {
            out.push((a, l, turn((k + 1) as f32 * ds)));
        }
    }
    out
}

/// The four side walls of the rectangle `[ox ± hx] x [oy ± hy]` from depth `z0` to `z1`.
fn sides(m: &mut Mesh, (ox, oy, hx, hy): (f32, f32, f32, f32), z0: f32, z1: f32, mat: u8) {
    let c = [
        (ox - hx, oy - hy),
        (ox + hx, oy - hy),
        (ox + hx, oy + hy),
        (ox - hx, oy + hy),
    ];
    for k in 0..4 {
        let (a, b) = (c[k], c[(k + 1) % 4]);
        let n = V3::new(b.1 - a.1, a.0 - b.0, 0.0).normalize();
        let v = |p: (f32, f32), z: f32| (V3::new(p.0, p.1, z), n, [p.0 + p.1, z]);
        m.sheet(
            &[vec![v(a, z0), v(b, z0)], vec![v(a, z1), v(b, z1)]],
            false,
            mat,
        );
    }
}

/// The hole itself: a chamfer from `r + c` at the rim (z = 0) to `r` at `z = c`, the bore
/// down to `depth`, and its floor.
fn bore(m: &mut Mesh, r: f32, c: f32, top_mat: u8, depth: f32) {
    mesh::ring(m, (0.0, 0.0), r, r + c, 0.0, c, top_mat);
    mesh::wall(m, 0.0, 0.0, r, c, depth, M_BORE);
    mesh::ring(m, (0.0, 0.0), 0.0, r, depth, depth, M_FLOOR);
}

/// Lays out the scene of label `(alpha_deg, r_mm)`.
pub(crate) fn lay_out(cfg: &SynthConfig, alpha_deg: f32, r_mm: f32, rng: &mut impl Rng) -> Scene {
    let peg_r = 0.5 * cfg.peg_diameter_mm;
    let hole_r = 0.5 * cfg.hole_diameter_mm;
    let random = cfg.colours == Colours::Random;
    let cluttered = cfg.background == Background::Cluttered;
    let colour = |rng: &mut dyn rand::RngCore, list: &[[f32; 3]]| {
        let c = pick(rng, list);
        let c = jitter(rng, c);
        if random { anything(rng) } else { c }
    };

    // --- Surfaces.
    let table = table(rng, cluttered);
    let (peg, tip, part, connector) = match cfg.task {
        Task::ClassicPih => {
            let steel = colour(rng, &STEELS);
            let peg = Surface {
                pattern: Pattern::Brushed {
                    amp: uni(rng, 0.05, 0.2),
                    per_unit: uni(rng, 20.0, 60.0),
                    seed: rng.random(),
                },
                ..Surface::plain(steel, uni(rng, 0.2, 0.45), 1.0)
            };
            let plate_c = colour(rng, &ANODISED);
            let plate = Surface {
                pattern: Pattern::Noise {
                    amp: uni(rng, 0.03, 0.1),
                    scale_mm: uni(rng, 0.5, 3.0),
                    seed: rng.random(),
                },
                ..Surface::plain(
                    plate_c,
                    uni(rng, 0.3, 0.7),
                    if rng.random::<f32>() < 0.5 { 1.0 } else { 0.0 },
                )
            };
            let face = Surface {
                pattern: Pattern::Turned {
                    amp: 0.12,
                    period_mm: uni(rng, 0.15, 0.5),
                    x: 0.0,
                    y: 0.0,
                },
                ..plate
            };
            (peg, peg, plate, face)
        }
        Task::ElectricWire => {
            let jacket = Surface::plain(colour(rng, &INSULATION), uni(rng, 0.35, 0.6), 0.0);
            let metal = Surface {
                pattern: Pattern::Brushed {
                    amp: 0.15,
                    per_unit: 30.0,
                    seed: rng.random(),
                },
                ..Surface::plain(colour(rng, &CONDUCTORS), uni(rng, 0.25, 0.5), 1.0)
            };
            let pcb = Surface {
                pattern: Pattern::Noise {
                    amp: 0.1,
                    scale_mm: 2.0,
                    seed: rng.random(),
                },
                ..Surface::plain(
                    colour(
                        rng,
                        &[[0.05, 0.25, 0.08], [0.03, 0.05, 0.25], [0.02, 0.02, 0.02]],
                    ),
                    0.5,
                    0.0,
                )
            };
            let block = Surface::plain(colour(rng, &PLASTICS), uni(rng, 0.3, 0.6), 0.0);
            (jacket, metal, pcb, block)
        }
        Task::MedicalPipe => {
            let tube = Surface::plain(colour(rng, &TUBING), uni(rng, 0.15, 0.4), 0.0);
            let base = Surface {
                pattern: Pattern::Noise {
                    amp: 0.06,
                    scale_mm: uni(rng, 1.0, 5.0),
                    seed: rng.random(),
                },
                ..Surface::plain(colour(rng, &ANODISED), 0.5, 0.0)
            };
            let luer = Surface::plain(colour(rng, &PLASTICS), uni(rng, 0.2, 0.5), 0.0);
            (tube, tube, base, luer)
        }
    };
    let dark = |s: Surface, k: f32, open: f32| Surface {
        albedo: s.albedo.map(|c| c * k),
        open,
        ..s
    };
    let bore_s = dark(connector, 0.8, 0.35);
    let floor_s = dark(connector, 0.6, 0.15);
    let lumen_s = dark(peg, 0.7, 0.3);
    let gripper = Surface::plain(
        pick(
            rng,
            &[[0.04, 0.04, 0.045], [0.62, 0.62, 0.64], [0.25, 0.25, 0.26]],
        ),
        0.5,
        if rng.random::<f32>() < 0.5 { 1.0 } else { 0.0 },
    );
    let pad = Surface::plain(
        pick(rng, &[[0.08, 0.08, 0.08], [0.1, 0.2, 0.5], [0.6, 0.3, 0.1]]),
        0.8,
        0.0,
    );
    let mut surfaces = vec![
        table, part, connector, bore_s, floor_s, peg, tip, lumen_s, gripper, pad,
    ];

    // --- The part and its opening (the rim at z = 0).
    let mut m = Mesh::default();
    let chamfer;
    let flat_to;
    let table_z;
    let footprint;
    match cfg.task {
        Task::ClassicPih => {
            chamfer = uni(rng, 0.3, 0.9);
            // Room for the opening whatever the config's sizes.
            let least = hole_r + chamfer + 6.0;
            let (hx, hy) = (
                uni(rng, 22.0, 50.0).max(least),
                uni(rng, 22.0, 50.0).max(least),
            );
            let room = |h: f32| (h - hole_r - chamfer - 4.0).max(0.0);
            let (ox, oy) = (sym(rng, room(hx)), sym(rng, room(hy)));
            let thick = uni(rng, 8.0, 22.0);
            let depth = (uni(rng, 1.2, 2.0) * cfg.hole_diameter_mm + 3.0).min(thick - 1.0);
            mesh::plate_top(&mut m, (ox, oy, hx, hy), hole_r + chamfer, 0.0, M_PLATE);
            sides(&mut m, (ox, oy, hx, hy), 0.0, thick, M_PLATE);
            bore(&mut m, hole_r, chamfer, M_CONNECTOR, depth);
            flat_to = (hx - ox.abs()).min(hy - oy.abs());
            table_z = thick;
            footprint = (ox, oy, hx, hy);
        }
        Task::ElectricWire => {
            chamfer = uni(rng, 0.1, 0.3);
            let least = hole_r + chamfer + 1.5;
            let (hx, hy) = (uni(rng, 3.5, 7.0).max(least), uni(rng, 3.0, 6.0).max(least));
            let room = |h: f32| (h - hole_r - chamfer - 1.2).max(0.0);
            let (ox, oy) = (sym(rng, room(hx)), sym(rng, room(hy)));
            let height = uni(rng, 5.0, 10.0);
            mesh::plate_top(&mut m, (ox, oy, hx, hy), hole_r + chamfer, 0.0, M_CONNECTOR);
            sides(&mut m, (ox, oy, hx, hy), 0.0, height, M_CONNECTOR);
            bore(
                &mut m,
                hole_r,
                chamfer,
                M_CONNECTOR,
                uni(rng, 3.0, height - 1.0),
            );
            // The board it sits on.
            let (bx, by) = (
                uni(rng, 18.0, 40.0).max(hx + 4.0),
                uni(rng, 18.0, 40.0).max(hy + 4.0),
            );
            let (px, py) = (ox + sym(rng, bx - hx - 2.0), oy + sym(rng, by - hy - 2.0));
            let t = uni(rng, 1.5, 6.0);
            mesh::cuboid(
                &mut m,
                V3::new(px, py, height + 0.5 * t),
                [V3::x(), V3::y(), V3::z()],
                [bx, by, 0.5 * t],
                M_PLATE,
            );
            flat_to = (hx - ox.abs()).min(hy - oy.abs());
            table_z = height + t;
            footprint = (px, py, bx, by);
        }
        Task::MedicalPipe => {
            chamfer = uni(rng, 0.2, 0.5);
            let r_out = hole_r + chamfer + uni(rng, 1.0, 2.5);
            let boss = uni(rng, 6.0, 16.0);
            mesh::ring(
                &mut m,
                (0.0, 0.0),
                hole_r + chamfer,
                r_out,
                0.0,
                0.0,
                M_CONNECTOR,
            );
            mesh::wall(&mut m, 0.0, 0.0, r_out, 0.0, boss, M_CONNECTOR);
            let least = r_out + 4.0;
            let (hx, hy) = (
                uni(rng, 18.0, 40.0).max(least),
                uni(rng, 18.0, 40.0).max(least),
            );
            let room = |h: f32| (h - r_out - 3.0).max(0.0);
            let (ox, oy) = (sym(rng, room(hx)), sym(rng, room(hy)));
            let thick = uni(rng, 6.0, 18.0);
            mesh::plate_top(&mut m, (ox, oy, hx, hy), hole_r, boss, M_PLATE);
            sides(&mut m, (ox, oy, hx, hy), boss, boss + thick, M_PLATE);
            bore(
                &mut m,
                hole_r,
                chamfer,
                M_CONNECTOR,
                boss + uni(rng, 2.0, thick - 1.0),
            );
            flat_to = r_out;
            table_z = boss + thick;
            footprint = (ox, oy, hx, hy);
        }
    }
    // The table: one large quad (clipped at the camera's near plane where it must be).
    {
        let up = V3::new(0.0, 0.0, -1.0);
        let c = |x: f32, y: f32| (V3::new(x, y, table_z), up, [x, y]);
        m.sheet(
            &[
                vec![c(-700.0, -700.0), c(700.0, -700.0)],
                vec![c(-700.0, 700.0), c(700.0, 700.0)],
            ],
            false,
            M_TABLE,
        );
    }

    // --- The peg: its tip at the label, hovering over the rim, bent about its grip.
    let (sa, ca) = alpha_deg.to_radians().sin_cos();
    let flexible = cfg.task.is_flexible() && cfg.max_bend_deg > 0.0 && cfg.free_length_mm > 0.0;
    let theta = if flexible {
        uni(rng, 0.0, cfg.max_bend_deg.to_radians())
    } else {
        0.0
    };
    let psi = uni(rng, 0.0, TAU);
    let profile = uni(rng, 0.0, 2.0);
    let hover = uni(rng, 0.0, 2.5);
    let len = if cfg.task.is_flexible() && cfg.free_length_mm > 0.0 {
        cfg.free_length_mm
    } else {
        uni(rng, 22.0, 40.0)
    };
    let down = V3::z();
    let bend = V3::new(psi.cos(), psi.sin(), 0.0);
    let side = down.cross(&bend);
    // The tilted tip face's lowest edge is `hover` above the rim.
    let tip = V3::new(r_mm * ca, r_mm * sa, -hover - peg_r * theta.sin());
    let line = centre_line(len, theta, profile);
    let (a_end, l_end, _) = line[STATIONS];
    let grip = tip - down * a_end - bend * l_end;
    // Up out of the view, but never up to the camera (whose height above the tip is about
    // `distance cos(tilt)`).
    let ceiling = cfg.camera_distance_mm * cfg.camera_tilt_deg.to_radians().cos() - len - 5.0;
    let above = uni(rng, 45.0, 60.0).min(ceiling).max(3.0);
    let mut path: Vec<(V3, V3)> = vec![(grip - down * above, down)];
    path.extend(line.iter().map(|&(a, l, phi)| {
        (
            grip + down * a + bend * l,
            down * phi.cos() + bend * phi.sin(),
        )
    }));
    if let Some(last) = path.last_mut() {
        last.0 = tip;
    }
    let tip_axis = path.last().map_or(down, |p| p.1);
    // The wire's conductor is bared for its last few mm.
    let bared = match cfg.task {
        Task::ElectricWire => uni(rng, 2.0, 6.0).min(0.8 * len),
        _ => 0.0,
    };
    let split = STATIONS + 1 - ((bared / len * STATIONS as f32).round() as usize).min(STATIONS);
    mesh::tube(&mut m, &path[..=split], side, peg_r, M_PEG);
    mesh::cap(&mut m, path[0].0, down, side, 0.0, peg_r, M_PEG);
    if split < path.len() - 1 {
        mesh::tube(&mut m, &path[split..], side, peg_r * 0.92, M_TIP);
        let (p, t) = path[split];
        mesh::cap(&mut m, p, t, side, peg_r * 0.9, peg_r, M_PEG);
    }
    let lumen_r = if cfg.task == Task::MedicalPipe {
        peg_r * uni(rng, 0.55, 0.75)
    } else {
        0.0
    };
    let tip_mat = if split < path.len() - 1 { M_TIP } else { M_PEG };
    mesh::cap(
        &mut m,
        tip,
        tip_axis,
        side,
        lumen_r,
        if split < path.len() - 1 {
            peg_r * 0.92
        } else {
            peg_r
        },
        tip_mat,
    );
    if lumen_r > 0.0 {
        mesh::tube(&mut m, &path, side, lumen_r, M_LUMEN);
    }

    // --- The gripper: two fingers closing across the peg at the grip, a palm above.
    let yaw = sym(rng, 0.3);
    let across = V3::new(yaw.cos(), yaw.sin(), 0.0);
    let along = down.cross(&across);
    // Fingers to the peg's scale: a wire's are small (and so keep off the line of sight to
    // its tip, which a bend may bring the grip toward).
    let scale = (cfg.peg_diameter_mm / 8.0).clamp(0.45, 1.0);
    let (ft, fw, fh) = (
        uni(rng, 2.0, 4.5),
        scale * uni(rng, 5.0, 10.0),
        uni(rng, 0.6, 1.0) * (6.0 + 8.0 * scale),
    );
    let pad_t = uni(rng, 0.5, 1.5);
    for s in [-1.0f32, 1.0] {
        let c = grip + across * (s * (peg_r + pad_t + 0.5 * ft)) - down * (0.5 * fh);
        mesh::cuboid(
            &mut m,
            c,
            [across, along, down],
            [0.5 * ft, 0.5 * fw, 0.5 * fh],
            M_GRIPPER,
        );
        let cp = grip + across * (s * (peg_r + 0.5 * pad_t)) - down * (0.3 * fh);
        mesh::cuboid(
            &mut m,
            cp,
            [across, along, down],
            [0.5 * pad_t, 0.4 * fw, 0.3 * fh],
            M_PAD,
        );
    }
    // Most grippers show a palm between the fingers' roots, above them.
    let ph = uni(rng, 4.0, 8.0);
    let palm = grip - down * (fh + 0.5 * ph);
    let reach = peg_r + pad_t + ft + uni(rng, 0.5, 2.5);
    let deep = 0.5 * fw + uni(rng, 0.5, 2.0);
    if rng.random::<f32>() < 0.6 {
        mesh::cuboid(
            &mut m,
            palm,
            [across, along, down],
            [reach, deep, 0.5 * ph],
            M_GRIPPER,
        );
    }

    // --- Clutter on the table, clear of the part.
    if cluttered {
        let (fx0, fy0, fhx, fhy) = footprint;
        for _ in 0..rng.random_range(5..=12) {
            let size = uni(rng, 4.0, 20.0);
            let (x, y) = (uni(rng, -120.0, 120.0), uni(rng, -120.0, 120.0));
            let s = Surface {
                pattern: if rng.random::<f32>() < 0.5 {
                    Pattern::Noise {
                        amp: uni(rng, 0.2, 0.6),
                        scale_mm: uni(rng, 1.0, 8.0),
                        seed: rng.random(),
                    }
                } else {
                    Pattern::Plain
                },
                ..Surface::plain(
                    anything(rng),
                    uni(rng, 0.2, 0.9),
                    if rng.random::<f32>() < 0.3 { 1.0 } else { 0.0 },
                )
            };
            let height = uni(rng, 3.0, 25.0);
            let kind = rng.random_range(0..3u8);
            let yaw = uni(rng, 0.0, TAU);
            if (x - fx0).abs() < fhx + size + 3.0 && (y - fy0).abs() < fhy + size + 3.0 {
                continue;
            }
            if x.hypot(y) < 35.0 || surfaces.len() >= 250 {
                continue;
            }
            let mat = surfaces.len() as u8;
            surfaces.push(s);
            match kind {
                0 => mesh::ball(&mut m, V3::new(x, y, table_z - 0.5 * size), 0.5 * size, mat),
                1 => {
                    let a = V3::new(yaw.cos(), yaw.sin(), 0.0);
                    mesh::cuboid(
                        &mut m,
                        V3::new(x, y, table_z - 0.5 * height),
                        [a, down.cross(&a), down],
                        [0.5 * size, 0.3 * size, 0.5 * height],
                        mat,
                    );
                }
                _ => {
                    let r = 0.4 * size;
                    mesh::wall(&mut m, x, y, r, table_z - height, table_z, mat);
                    mesh::ring(
                        &mut m,
                        (x, y),
                        0.0,
                        r,
                        table_z - height,
                        table_z - height,
                        mat,
                    );
                }
            }
        }
    }

    // --- The camera on the tool (at the unbent tip, aligned with the hole).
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
        let mut unit = || {
            let z = uni(rng, -1.0, 1.0);
            let a = uni(rng, 0.0, TAU);
            let s = (1.0 - z * z).max(0.0).sqrt();
            Vector3::new(f64::from(s * a.cos()), f64::from(s * a.sin()), f64::from(z))
        };
        let shift = unit() * f64::from(cfg.hand_eye_error_mm) * 1e-3;
        let turn = unit() * f64::from(cfg.hand_eye_error_deg).to_radians();
        hand_eye.tool_from_camera *= Isometry3::from_parts(
            Translation3::from(shift),
            UnitQuaternion::from_scaled_axis(turn),
        );
    }
    let hole_from_tool = Isometry3::from_parts(
        Translation3::from(
            Vector3::new(f64::from(tcp.x), f64::from(tcp.y), f64::from(tcp.z)) * 1e-3,
        ),
        UnitQuaternion::identity(),
    );
    let mut camera: Isometry3<f32> = nalgebra::convert(hand_eye.hole_from_camera(&hole_from_tool));
    camera.translation.vector *= 1e3;

    // --- Light: a key from high in the room, the sky, the table's bounce.
    let el = uni(rng, 35f32.to_radians(), 80f32.to_radians());
    let az = uni(rng, 0.0, TAU);
    let warm = sym(rng, 0.12);
    let key = 0.8 * uni(rng, cfg.light_intensity[0], cfg.light_intensity[1]);
    let sky = uni(rng, 0.12, 0.32) * key.max(0.2);
    let bounce = uni(rng, 0.1, 0.3) * key;
    let light = Light {
        to_light: V3::new(el.cos() * az.cos(), el.cos() * az.sin(), -el.sin()),
        key: [1.0 + warm, 1.0, 1.0 - warm].map(|c| c * key),
        sky: [0.92 * sky, sky, 1.1 * sky],
        ground: surfaces[usize::from(M_TABLE)].albedo.map(|c| c * bounce),
        soft: rng.random_range(1..=2),
    };
    let balance = uni(rng, 0.4, 1.0);
    let colour = Colour {
        gain: uni(rng, cfg.exposure[0], cfg.exposure[1]),
        noise: uni(rng, cfg.image_noise[0], cfg.image_noise[1]),
        ca: [0.002 + sym(rng, 0.003), -0.002 + sym(rng, 0.003)],
        white: [
            1.0 / (1.0 + warm * balance),
            1.0,
            1.0 / (1.0 - warm * balance),
        ],
        seed: rng.random(),
    };
    let sensor =
        if cfg.other_sensor_fraction > 0.0 && rng.random::<f32>() < cfg.other_sensor_fraction {
            cfg.camera.other()
        } else {
            cfg.camera
        };
    Scene {
        mesh: m,
        surfaces,
        light,
        camera,
        colour,
        sensor,
        sensor_seed: rng.random(),
        tip,
        tip_axis,
        opening: Opening {
            r_mm: hole_r,
            chamfer_mm: chamfer,
            flat_to_mm: flat_to,
        },
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_centre_line_keeps_its_length_and_turns_by_the_bend() {
        for p in [0.0f32, 1.0, 2.0] {
            for deg in [0.0f32, 15.0, 35.0, 60.0] {
                let theta = deg.to_radians();
                let line = centre_line(30.0, theta, p);
                assert_eq!(line.len(), STATIONS + 1);
                let len: f32 = line
                    .windows(2)
                    .map(|w| (w[1].0 - w[0].0).hypot(w[1].1 - w[0].1))
                    .sum();
                // The chords of a bent line are a little shorter than its arc.
                assert!(len <= 30.0 + 1e-3 && len > 29.9, "p {p} {deg}°: {len}");
                let (_, l, phi) = line[STATIONS];
                assert!((phi - theta).abs() < 1e-5);
                assert_eq!(line[0], (0.0, 0.0, 0.0));
                if deg == 0.0 {
                    assert!(l.abs() < 1e-6);
                } else {
                    assert!(l > 0.1 * theta * 30.0);
                }
            }
        }
    }
}
