//! Shading: one directional key light (sun-like, shadowed by a shadow map, its softness a
//! filter width) and a hemispherical sky/ground ambient, Lambert diffuse plus a GGX
//! microfacet specular with Schlick's Fresnel, on procedural surface patterns (brushed or
//! turned metal, wood rings, value noise). Radiance is linear RGB, about 1 for a white
//! surface facing the key light at nominal intensity.

use crate::mesh::{Mesh, V3};
use crate::raster::{GBuffer, NONE, Pinhole, ShadowMap};
use rayon::prelude::*;

/// A surface pattern, evaluated from the mesh's texture coordinates or the world position.
#[derive(Clone, Copy, Debug)]
pub(crate) enum Pattern {
    /// Uniform.
    Plain,
    /// Fine streaks along the first texture coordinate (a drawn or brushed surface):
    /// `amp` of albedo contrast, streaks per unit of the second coordinate.
    Brushed { amp: f32, per_unit: f32, seed: u32 },
    /// Rings about the world point `(x, y)`, `period_mm` apart (a turned face).
    Turned {
        amp: f32,
        period_mm: f32,
        x: f32,
        y: f32,
    },
    /// Wood: bands of `dark` across the world x/y plane, warped by noise.
    Wood {
        period_mm: f32,
        dir: [f32; 2],
        dark: [f32; 3],
        seed: u32,
    },
    /// Two octaves of value noise of `scale_mm`, `amp` contrast.
    Noise { amp: f32, scale_mm: f32, seed: u32 },
}

/// A surface's optical properties.
#[derive(Clone, Copy, Debug)]
pub(crate) struct Surface {
    /// Linear diffuse albedo (or, for a metal, the specular colour).
    pub albedo: [f32; 3],
    /// GGX roughness (perceptual, squared inside), 0.05..1.
    pub rough: f32,
    /// 0 dielectric, 1 metal.
    pub metal: f32,
    /// How much of the ambient reaches it (less inside a bore or a tube).
    pub open: f32,
    pub pattern: Pattern,
}

impl Surface {
    pub fn plain(albedo: [f32; 3], rough: f32, metal: f32) -> Surface {
        Surface {
            albedo,
            rough,
            metal,
            open: 1.0,
            pattern: Pattern::Plain,
        }
    }
}

/// The light of a scene.
#[derive(Clone, Copy, Debug)]
pub(crate) struct Light {
    /// Unit vector from a surface toward the key light.
    pub to_light: V3,
    /// Key light's irradiance, linear RGB.
    pub key: [f32; 3],
    /// Sky (from −z) and ground (from +z) ambient radiance, linear RGB.
    pub sky: [f32; 3],
    pub ground: [f32; 3],
    /// The percentage-closer filter's half-width, texels (the key light's size).
    pub soft: i32,
}

/// A hash of integers to [0, 1).
pub(crate) fn hash01(mut x: u64) -> f32 {
    x = x.wrapping_add(0x9E37_79B9_7F4A_7C15);
    x = (x ^ (x >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
    x = (x ^ (x >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
    x ^= x >> 31;
    (x >> 40) as f32 / (1u64 << 24) as f32
}

fn lattice(ix: i32, iy: i32, seed: u32) -> f32 {
    hash01((ix as u32 as u64) | ((iy as u32 as u64) << 32) ^ (u64::from(seed) << 17).rotate_left(7))
}

/// Smooth value noise in [0, 1).
pub(crate) fn value_noise(x: f32, y: f32, seed: u32) -> f32 {
    let (fx, fy) = (x.floor(), y.floor());
    let (tx, ty) = (x - fx, y - fy);
    let (sx, sy) = (tx * tx * (3.0 - 2.0 * tx), ty * ty * (3.0 - 2.0 * ty));
    let (ix, iy) = (fx as i32, fy as i32);
    let a = lattice(ix, iy, seed);
    let b = lattice(ix + 1, iy, seed);
    let c = lattice(ix, iy + 1, seed);
    let d = lattice(ix + 1, iy + 1, seed);
    let top = a + (b - a) * sx;
    let bottom = c + (d - c) * sx;
    top + (bottom - top) * sy
}

fn lerp3(a: [f32; 3], b: [f32; 3], t: f32) -> [f32; 3] {
    [0, 1, 2].map(|k| a[k] + (b[k] - a[k]) * t)
}

/// The albedo of `s` at texture coordinates `uv` and world point `p`.
fn albedo(s: &Surface, uv: [f32; 2], p: &V3) -> [f32; 3] {
    match s.pattern {
        Pattern::Plain => s.albedo,
        Pattern::Brushed {
            amp,
            per_unit,
            seed,
        } => {
            // Streaks: noise across (fast) and along (slow) the brushing direction.
            let n = value_noise(uv[1] * per_unit, uv[0] * 0.05, seed);
            s.albedo.map(|c| c * (1.0 + amp * (2.0 * n - 1.0)))
        }
        Pattern::Turned {
            amp,
            period_mm,
            x,
            y,
        } => {
            let r = (p.x - x).hypot(p.y - y) / period_mm;
            let n = value_noise(r, 0.5, 7);
            s.albedo.map(|c| c * (1.0 + amp * (2.0 * n - 1.0)))
        }
        Pattern::Wood {
            period_mm,
            dir,
            dark,
            seed,
        } => {
            let along = p.x * dir[0] + p.y * dir[1];
            let across = -p.x * dir[1] + p.y * dir[0];
            let warp = 2.5 * value_noise(along * 0.02, across * 0.15, seed);
            let t = ((across / period_mm + warp).fract() - 0.5).abs() * 2.0;
            let grain = value_noise(along * 0.8, across * 6.0, seed ^ 0x55);
            lerp3(s.albedo, dark, (t * t * 0.8 + 0.2 * grain).clamp(0.0, 1.0))
        }
        Pattern::Noise {
            amp,
            scale_mm,
            seed,
        } => {
            let n = 0.65 * value_noise(p.x / scale_mm, p.y / scale_mm + 0.37 * p.z, seed)
                + 0.35 * value_noise(p.x * 3.1 / scale_mm, p.y * 3.1 / scale_mm, seed ^ 0xA5);
            s.albedo.map(|c| c * (1.0 + amp * (2.0 * n - 1.0)))
        }
    }
    .map(|c| c.clamp(0.0, 1.0))
}

/// The shaded image and what the depth sensors need of each pixel.
pub(crate) struct Shaded {
    /// Linear RGB radiance, 3 per pixel.
    pub radiance: Vec<f32>,
    /// Camera depth, mm (0 where nothing was hit).
    pub z_mm: Vec<f32>,
    /// Mean albedo (a lidar's reflectivity).
    pub reflect: Vec<f32>,
    /// Cosine between the surface normal and the line of sight.
    pub facing: Vec<f32>,
}

/// Shades every pixel of `g`.
pub(crate) fn shade(
    g: &GBuffer,
    mesh: &Mesh,
    surfaces: &[Surface],
    cam: &Pinhole,
    light: &Light,
    shadow: &ShadowMap,
) -> Shaded {
    let n = g.w * g.h;
    let eye = cam.world_from_camera.translation.vector;
    let mut radiance = vec![0.0f32; 3 * n];
    let mut z_mm = vec![0.0f32; n];
    let mut reflect = vec![0.0f32; n];
    let mut facing = vec![0.0f32; n];
    let w = g.w;
    radiance
        .par_chunks_mut(3 * w)
        .zip(z_mm.par_chunks_mut(w))
        .zip(reflect.par_chunks_mut(w))
        .zip(facing.par_chunks_mut(w))
        .enumerate()
        .for_each(|(y, (((rad, zr), rr), fr))| {
            for x in 0..w {
                let i = y * w + x;
                let t = g.tri[i];
                if t == NONE {
                    // Beyond the table: the room, dim.
                    let c = light.sky.map(|c| 0.3 * c);
                    rad[3 * x..3 * x + 3].copy_from_slice(&c);
                    continue;
                }
                let ids = mesh.tris[t as usize].map(|k| k as usize);
                let [b0, b1] = g.bary[i];
                let bw = [b0, b1, 1.0 - b0 - b1];
                let p = cam.unproject(x as f32 + 0.5, y as f32 + 0.5, g.z[i]);
                let mut nrm = (mesh.nrm[ids[0]] * bw[0]
                    + mesh.nrm[ids[1]] * bw[1]
                    + mesh.nrm[ids[2]] * bw[2])
                    .try_normalize(1e-9)
                    .unwrap_or(V3::new(0.0, 0.0, -1.0));
                let uv = [0, 1].map(|k| {
                    mesh.uv[ids[0]][k] * bw[0]
                        + mesh.uv[ids[1]][k] * bw[1]
                        + mesh.uv[ids[2]][k] * bw[2]
                });
                let s = &surfaces[usize::from(mesh.mat[t as usize]).min(surfaces.len() - 1)];
                let view = (eye - p).try_normalize(1e-9).unwrap_or(V3::z());
                if nrm.dot(&view) < 0.0 {
                    nrm = -nrm;
                }
                let a = albedo(s, uv, &p);
                let nv = nrm.dot(&view).clamp(1e-4, 1.0);
                let l = light.to_light;
                let nl = nrm.dot(&l);
                let mut c = [0.0f32; 3];
                // The sky/ground ambient: up is −z.
                let up = 0.5 * (1.0 - nrm.z);
                for k in 0..3 {
                    let amb = light.ground[k] + (light.sky[k] - light.ground[k]) * up;
                    c[k] = amb * a[k] * (1.0 - s.metal * 0.7) * s.open;
                }
                if nl > 0.0 {
                    let bias =
                        0.25 + 1.5 * shadow.texel_mm() * (1.0 - nl * nl).sqrt() / nl.max(0.2);
                    let lit = shadow.lit(&p, bias, light.soft);
                    if lit > 0.0 {
                        let hv = (l + view).normalize();
                        let nh = nrm.dot(&hv).max(0.0);
                        let alpha = (s.rough * s.rough).max(2e-3);
                        let a2 = alpha * alpha;
                        let dd = nh * nh * (a2 - 1.0) + 1.0;
                        let d = a2 / (std::f32::consts::PI * dd * dd);
                        let kk = alpha * 0.5;
                        let vis = 1.0 / ((nl * (1.0 - kk) + kk) * (nv * (1.0 - kk) + kk));
                        let fresnel = (1.0 - l.dot(&hv).max(0.0)).powi(5);
                        for k in 0..3 {
                            let f0 = 0.04 + (a[k] - 0.04) * s.metal;
                            let f = f0 + (1.0 - f0) * fresnel;
                            let spec = d * vis * f * 0.25;
                            let diff = a[k] * (1.0 - s.metal);
                            c[k] += light.key[k] * lit * nl * (diff + spec);
                        }
                    }
                }
                rad[3 * x..3 * x + 3].copy_from_slice(&c);
                zr[x] = g.z[i];
                rr[x] = (a[0] + a[1] + a[2]) / 3.0;
                fr[x] = nv;
            }
        });
    Shaded {
        radiance,
        z_mm,
        reflect,
        facing,
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn noise_is_smooth_and_in_range() {
        let mut last = value_noise(0.0, 0.3, 5);
        for k in 1..2000 {
            let v = value_noise(k as f32 * 0.01, 0.3, 5);
            assert!((0.0..1.0).contains(&v));
            assert!((v - last).abs() < 0.05);
            last = v;
        }
        assert_ne!(value_noise(3.3, 1.1, 1), value_noise(3.3, 1.1, 2));
    }
}
