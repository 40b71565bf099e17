//! Sphere tracing, shading and the colour camera's image pipeline.
//!
//! Light is linear RGB; point lights fall off with the square of distance; shadows are soft
//! (the distance field's penumbra), ambient light is occluded by the geometry near the point.
//! The camera applies auto exposure, vignetting, lens blur, shot and read noise and the sRGB
//! curve, in that order.

use crate::sdf::{V, World};
use rand::Rng;

/// A surface texture, evaluated on the 3-D point (a solid texture).
#[derive(Clone, Copy, Debug)]
pub(crate) enum Texture {
    Plain,
    /// Fractal value noise modulating the albedo by up to `amp`.
    Mottled {
        scale_mm: f32,
        amp: f32,
        seed: u32,
    },
    /// Wood-like grain: rings of period `period_mm` along `dir`, warped by noise, mixed toward
    /// `c2`.
    Grain {
        period_mm: f32,
        dir: [f32; 2],
        c2: [f32; 3],
        seed: u32,
    },
    /// Fine dark speckles, a fraction `density` of the surface.
    Speckle {
        scale_mm: f32,
        density: f32,
        seed: u32,
    },
}

/// What a surface looks like.
#[derive(Clone, Copy, Debug)]
pub(crate) struct Material {
    pub albedo: [f32; 3],
    /// Specular reflectance at normal incidence.
    pub spec: f32,
    /// Blinn–Phong exponent.
    pub shine: f32,
    /// Light wrapping past the terminator (0 = Lambert; a translucent tube scatters some).
    pub wrap: f32,
    pub tex: Texture,
}

impl Material {
    pub(crate) fn plain(albedo: [f32; 3], spec: f32, shine: f32) -> Material {
        Material {
            albedo,
            spec,
            shine,
            wrap: 0.0,
            tex: Texture::Plain,
        }
    }

    fn albedo_at(&self, p: &V) -> [f32; 3] {
        let a = self.albedo;
        match self.tex {
            Texture::Plain => a,
            Texture::Mottled {
                scale_mm,
                amp,
                seed,
            } => {
                let k = 1.0 + amp * (2.0 * fbm(&(p / scale_mm), seed) - 1.0);
                a.map(|c| (c * k).clamp(0.0, 1.0))
            }
            Texture::Grain {
                period_mm,
                dir,
                c2,
                seed,
            } => {
                let s = (p.x * dir[0] + p.y * dir[1]) / period_mm
                    + 1.5 * fbm(&(p / (3.0 * period_mm)), seed);
                let t = 0.5 + 0.5 * (std::f32::consts::TAU * s).sin();
                let t = t * t;
                [0, 1, 2].map(|i| a[i] + (c2[i] - a[i]) * t)
            }
            Texture::Speckle {
                scale_mm,
                density,
                seed,
            } => {
                if value_noise(&(p / scale_mm), seed) < density {
                    a.map(|c| c * 0.35)
                } else {
                    a
                }
            }
        }
    }
}

fn hash(i: i32, j: i32, k: i32, seed: u32) -> f32 {
    let mut h = (i as u32).wrapping_mul(0x8da6_b343)
        ^ (j as u32).wrapping_mul(0xd816_3841)
        ^ (k as u32).wrapping_mul(0xcb1a_b31f)
        ^ seed.wrapping_mul(0x9e37_79b9);
    h ^= h >> 13;
    h = h.wrapping_mul(0x5bd1_e995);
    h ^= h >> 15;
    (h & 0x00ff_ffff) as f32 / 16_777_216.0
}

/// Trilinear value noise in [0, 1) with a smooth fade.
fn value_noise(p: &V, seed: u32) -> f32 {
    let f = p.map(f32::floor);
    let (i, j, k) = (f.x as i32, f.y as i32, f.z as i32);
    let t = (p - f).map(|x| x * x * (3.0 - 2.0 * x));
    let lerp = |a: f32, b: f32, t: f32| a + (b - a) * t;
    let c = |di: i32, dj: i32, dk: i32| hash(i + di, j + dj, k + dk, seed);
    let x00 = lerp(c(0, 0, 0), c(1, 0, 0), t.x);
    let x10 = lerp(c(0, 1, 0), c(1, 1, 0), t.x);
    let x01 = lerp(c(0, 0, 1), c(1, 0, 1), t.x);
    let x11 = lerp(c(0, 1, 1), c(1, 1, 1), t.x);
    lerp(lerp(x00, x10, t.y), lerp(x01, x11, t.y), t.z)
}

/// Four octaves of value noise, in [0, 1).
fn fbm(p: &V, seed: u32) -> f32 {
    let (mut sum, mut amp, mut q) = (0.0, 0.5, *p);
    for o in 0..4u32 {
        sum += amp * value_noise(&q, seed.wrapping_add(o));
        q *= 2.03;
        amp *= 0.5;
    }
    sum / 0.9375
}

/// A point light.
#[derive(Clone, Copy, Debug)]
pub(crate) struct Lamp {
    pub pos: V,
    /// Irradiance at 100 mm, per channel.
    pub power: [f32; 3],
    /// Penumbra sharpness of its shadows (larger: a smaller lamp).
    pub hardness: f32,
}

/// Everything one frame is rendered from.
#[derive(Clone, Debug)]
pub(crate) struct Stage {
    pub world: World,
    pub materials: Vec<Material>,
    pub lamps: Vec<Lamp>,
    /// Ambient (sky) irradiance, per channel.
    pub ambient: [f32; 3],
}

/// The pinhole camera: position (mm, insertion frame), rotation columns (image x, image y,
/// optical axis) and intrinsics at the rendered size.
#[derive(Clone, Copy, Debug)]
pub(crate) struct Pinhole {
    pub pos: V,
    pub axes: [V; 3],
    pub fx: f32,
    pub fy: f32,
    pub cx: f32,
    pub cy: f32,
}

impl Pinhole {
    /// The camera at `hole_from_camera` (mm) with intrinsics `intr`.
    pub(crate) fn new(
        hole_from_camera: &nalgebra::Isometry3<f32>,
        intr: &data::Intrinsics,
    ) -> Pinhole {
        let rot = hole_from_camera.rotation;
        Pinhole {
            pos: hole_from_camera.translation.vector,
            axes: [rot * V::x(), rot * V::y(), rot * V::z()],
            fx: intr.fx,
            fy: intr.fy,
            cx: intr.cx,
            cy: intr.cy,
        }
    }
}

/// What the render gives the sensors, per pixel.
pub(crate) struct Render {
    /// Linear radiance, 3 per pixel.
    pub radiance: Vec<f32>,
    /// Depth along the optical axis, mm (`f32::INFINITY`: nothing within range).
    pub z_mm: Vec<f32>,
    /// Albedo luminance of the surface seen.
    pub albedo: Vec<f32>,
    /// Cosine between the surface normal and the view ray.
    pub facing: Vec<f32>,
}

const MAX_STEPS: usize = 160;
const FAR_MM: f32 = 600.0;

/// The first surface along `o + t d` (unit `d`): `(t, material)`.
fn trace(world: &World, o: &V, d: &V) -> Option<(f32, u8)> {
    let mut t = 1.0;
    for _ in 0..MAX_STEPS {
        let p = o + d * t;
        let (dist, mat) = world.nearest(&p);
        if dist < 2e-4 * t {
            return Some((t, mat));
        }
        t += dist;
        if t > FAR_MM {
            return None;
        }
    }
    None
}

fn normal(world: &World, p: &V) -> V {
    let h = 0.01;
    let k = [
        V::new(1.0, -1.0, -1.0),
        V::new(-1.0, -1.0, 1.0),
        V::new(-1.0, 1.0, -1.0),
        V::new(1.0, 1.0, 1.0),
    ];
    let n = k
        .iter()
        .fold(V::zeros(), |acc, e| acc + e * world.distance(&(p + e * h)));
    let len = n.norm();
    if len > 1e-12 {
        n / len
    } else {
        V::new(0.0, 0.0, -1.0)
    }
}

/// The share of a lamp at distance `dist` along `l` that reaches `p` (soft shadow).
fn shadow(world: &World, p: &V, l: &V, dist: f32, hardness: f32) -> f32 {
    let mut lit: f32 = 1.0;
    let mut t = 0.05;
    for _ in 0..48 {
        if t >= dist {
            break;
        }
        let h = world.distance(&(p + l * t));
        if h < 1e-3 {
            return 0.0;
        }
        lit = lit.min(hardness * h / t);
        t += h.clamp(0.05, 8.0);
    }
    lit.clamp(0.0, 1.0)
}

/// Ambient occlusion: how open the surface is along its normal.
fn openness(world: &World, p: &V, n: &V) -> f32 {
    let mut occ = 0.0;
    let mut w = 1.0;
    for i in 1..=5 {
        let h = 0.6 * i as f32;
        occ += w * (h - world.distance(&(p + n * h))).max(0.0) / h;
        w *= 0.6;
    }
    (1.0 - 0.45 * occ).clamp(0.0, 1.0)
}

/// Renders `stage` through `cam` at `w x h`.
pub(crate) fn render(stage: &Stage, cam: &Pinhole, w: usize, h: usize) -> Render {
    let n = w * h;
    let mut out = Render {
        radiance: vec![0.0; 3 * n],
        z_mm: vec![f32::INFINITY; n],
        albedo: vec![0.0; n],
        facing: vec![0.0; n],
    };
    for v in 0..h {
        for u in 0..w {
            let i = v * w + u;
            let c = V::new(
                (u as f32 + 0.5 - cam.cx) / cam.fx,
                (v as f32 + 0.5 - cam.cy) / cam.fy,
                1.0,
            );
            let len = c.norm();
            let d = (cam.axes[0] * c.x + cam.axes[1] * c.y + cam.axes[2]) / len;
            let Some((t, mat)) = trace(&stage.world, &cam.pos, &d) else {
                continue;
            };
            let p = cam.pos + d * t;
            let nrm = normal(&stage.world, &p);
            let m = stage
                .materials
                .get(mat as usize)
                .copied()
                .unwrap_or_else(|| Material::plain([0.5; 3], 0.0, 1.0));
            let alb = m.albedo_at(&p);
            let lifted = p + nrm * 0.02;
            let view = -d;
            let open = openness(&stage.world, &lifted, &nrm);
            let mut rad = [0, 1, 2].map(|k| stage.ambient[k] * alb[k] * open);
            for lamp in &stage.lamps {
                let to = lamp.pos - lifted;
                let dist = to.norm();
                let l = to / dist;
                let cos = nrm.dot(&l);
                let diffuse = ((cos + m.wrap) / (1.0 + m.wrap)).max(0.0);
                if diffuse <= 0.0 {
                    continue;
                }
                let lit = shadow(&stage.world, &lifted, &l, dist, lamp.hardness);
                if lit <= 0.0 {
                    continue;
                }
                let fall = (100.0 / dist).powi(2);
                let half = (l + view).normalize();
                let fresnel = m.spec + (1.0 - m.spec) * (1.0 - half.dot(&view).max(0.0)).powi(5);
                let spec = if cos > 0.0 {
                    fresnel
                        * m.spec.min(1.0)
                        * half.dot(&nrm).max(0.0).powf(m.shine)
                        * (m.shine + 2.0)
                        / 8.0
                } else {
                    0.0
                };
                for k in 0..3 {
                    rad[k] += lamp.power[k] * fall * lit * (alb[k] * diffuse + spec * cos.max(0.0));
                }
            }
            out.radiance[3 * i..3 * i + 3].copy_from_slice(&rad);
            out.z_mm[i] = t / len;
            out.albedo[i] = 0.2126 * alb[0] + 0.7152 * alb[1] + 0.0722 * alb[2];
            out.facing[i] = nrm.dot(&view).max(0.0);
        }
    }
    out
}

/// The colour camera's response.
#[derive(Clone, Copy, Debug)]
pub(crate) struct Optics {
    /// Gain on the auto exposure's choice.
    pub exposure: f32,
    /// Light lost at the image corners (0 = none).
    pub vignetting: f32,
    /// Standard deviation of the lens blur, pixels.
    pub blur_px: f32,
    /// Gain on the sensor's shot and read noise (1 = nominal).
    pub noise_gain: f32,
    /// White-balance error per channel.
    pub white: [f32; 3],
}

/// The 8-bit sRGB image of `radiance` through `optics`.
pub(crate) fn expose(
    radiance: &[f32],
    w: usize,
    h: usize,
    optics: &Optics,
    rng: &mut impl Rng,
) -> Vec<u8> {
    // Auto exposure: the centre's mean luminance to mid-grey (linear 0.18 → sRGB ≈ 118).
    let (mut sum, mut count) = (0.0f64, 0usize);
    for v in h / 4..3 * h / 4 {
        for u in w / 4..3 * w / 4 {
            let i = 3 * (v * w + u);
            sum += f64::from(
                0.2126 * radiance[i] + 0.7152 * radiance[i + 1] + 0.0722 * radiance[i + 2],
            );
            count += 1;
        }
    }
    let mean = (sum / count.max(1) as f64) as f32;
    let gain = optics.exposure * 0.18 / mean.max(1e-4);
    let (cx, cy) = (0.5 * w as f32, 0.5 * h as f32);
    let r2max = cx * cx + cy * cy;
    let mut lin = vec![0.0f32; 3 * w * h];
    for v in 0..h {
        for u in 0..w {
            let (du, dv) = (u as f32 + 0.5 - cx, v as f32 + 0.5 - cy);
            let fall = 1.0 - optics.vignetting * (du * du + dv * dv) / r2max;
            for k in 0..3 {
                let i = 3 * (v * w + u) + k;
                lin[i] = radiance[i] * gain * fall * optics.white[k];
            }
        }
    }
    let lin = blur(&lin, w, h, optics.blur_px);
    // Shot noise ∝ √signal and read noise, in linear units of full scale.
    let (shot, read) = (0.012 * optics.noise_gain, 0.003 * optics.noise_gain);
    lin.iter()
        .map(|&x| {
            let x = x.max(0.0);
            let sigma = (shot * shot * x + read * read).sqrt();
            let g = gaussian(rng);
            let y = (x + sigma * g).clamp(0.0, 1.0);
            let s = if y <= 0.003_130_8 {
                12.92 * y
            } else {
                1.055 * y.powf(1.0 / 2.4) - 0.055
            };
            (s * 255.0 + rng.random::<f32>()).floor().clamp(0.0, 255.0) as u8
        })
        .collect()
}

/// A standard normal draw (Box–Muller).
pub(crate) fn gaussian(rng: &mut impl Rng) -> f32 {
    let u1 = rng.random::<f32>().max(1e-7);
    let u2 = rng.random::<f32>();
    (-2.0 * u1.ln()).sqrt() * (std::f32::consts::TAU * u2).cos()
}

/// Separable Gaussian blur of an interleaved RGB image (clamped edges).
fn blur(img: &[f32], w: usize, h: usize, sigma: f32) -> Vec<f32> {
    if sigma < 0.05 {
        return img.to_vec();
    }
    let radius = (3.0 * sigma).ceil() as isize;
    let kernel: Vec<f32> = (-radius..=radius)
        .map(|x| (-(x * x) as f32 / (2.0 * sigma * sigma)).exp())
        .collect();
    let norm: f32 = kernel.iter().sum();
    let pass = |src: &[f32], horizontal: bool| {
        let mut dst = vec![0.0; src.len()];
        for v in 0..h {
            for u in 0..w {
                for k in 0..3 {
                    let mut acc = 0.0;
                    for (j, c) in kernel.iter().enumerate() {
                        let o = j as isize - radius;
                        let (uu, vv) = if horizontal {
                            ((u as isize + o).clamp(0, w as isize - 1) as usize, v)
                        } else {
                            (u, (v as isize + o).clamp(0, h as isize - 1) as usize)
                        };
                        acc += c * src[3 * (vv * w + uu) + k];
                    }
                    dst[3 * (v * w + u) + k] = acc / norm;
                }
            }
        }
        dst
    };
    pass(&pass(img, true), false)
}
