//! Materials and procedural textures (evaluated at world points, no images, no allocation).

use super::geom::V3;
use crate::augment::mix64;

/// A procedural albedo pattern.
#[derive(Clone, Copy, Debug)]
pub(crate) enum Texture {
    /// One colour.
    Plain,
    /// Multiplicative value noise of amplitude `amp` and feature size `scale_mm`.
    Noise { amp: f32, scale_mm: f32, seed: u64 },
    /// Soft stripes towards colour `c2`: `period_mm`, direction angle `(cos, sin)`.
    Stripes {
        c2: [f32; 3],
        period_mm: f32,
        dir: [f32; 2],
        phase: f32,
    },
    /// A checkerboard of `size_mm` squares with colour `c2`.
    Checker { c2: [f32; 3], size_mm: f32 },
    /// Blobs of colour `c2` from thresholded two-octave value noise.
    Blobs {
        c2: [f32; 3],
        scale_mm: f32,
        seed: u64,
    },
}

/// A lambertian + Blinn–Phong surface.
#[derive(Clone, Copy, Debug)]
pub(crate) struct Material {
    /// Linear albedo.
    pub albedo: [f32; 3],
    /// Specular strength.
    pub spec: f32,
    /// Blinn–Phong exponent as a power of two: 2^shine_log2.
    pub shine_log2: u8,
    pub tex: Texture,
}

impl Material {
    pub fn plain(albedo: [f32; 3], spec: f32, shine_log2: u8) -> Material {
        Material {
            albedo,
            spec,
            shine_log2,
            tex: Texture::Plain,
        }
    }

    /// Albedo at world point `p`.
    #[inline]
    pub fn albedo_at(&self, p: V3) -> [f32; 3] {
        // Side faces use a mix of the vertical coordinate so they are textured too.
        let (x, y) = (p.x + 0.6 * p.z, p.y + 0.8 * p.z);
        let a = self.albedo;
        match self.tex {
            Texture::Plain => a,
            Texture::Noise {
                amp,
                scale_mm,
                seed,
            } => {
                let k = 1.0 + amp * (2.0 * value_noise(x / scale_mm, y / scale_mm, seed) - 1.0);
                [a[0] * k, a[1] * k, a[2] * k]
            }
            Texture::Stripes {
                c2,
                period_mm,
                dir,
                phase,
            } => {
                let s = (x * dir[0] + y * dir[1]) / period_mm + phase;
                let f = s - s.floor();
                let t = smooth(0.35, 0.5, f) - smooth(0.85, 1.0, f);
                mix(a, c2, t)
            }
            Texture::Checker { c2, size_mm } => {
                let i = (x / size_mm).floor() as i64 + (y / size_mm).floor() as i64;
                if i & 1 == 0 { a } else { c2 }
            }
            Texture::Blobs { c2, scale_mm, seed } => {
                let n = 0.65 * value_noise(x / scale_mm, y / scale_mm, seed)
                    + 0.35 * value_noise(2.3 * x / scale_mm, 2.3 * y / scale_mm, seed ^ 0x55);
                mix(a, c2, smooth(0.45, 0.55, n))
            }
        }
    }
}

#[inline]
fn mix(a: [f32; 3], b: [f32; 3], t: f32) -> [f32; 3] {
    [
        a[0] + (b[0] - a[0]) * t,
        a[1] + (b[1] - a[1]) * t,
        a[2] + (b[2] - a[2]) * t,
    ]
}

#[inline]
fn smooth(e0: f32, e1: f32, x: f32) -> f32 {
    let t = ((x - e0) / (e1 - e0)).clamp(0.0, 1.0);
    t * t * (3.0 - 2.0 * t)
}

#[inline]
fn lattice(ix: i32, iy: i32, seed: u64) -> f32 {
    let key = ((ix as u32 as u64) << 32) | iy as u32 as u64;
    (mix64(key ^ seed) >> 40) as f32 * (1.0 / (1u64 << 24) as f32)
}

/// Smooth value noise in [0, 1] with unit lattice spacing.
#[inline]
pub(crate) fn value_noise(x: f32, y: f32, seed: u64) -> f32 {
    let (fx, fy) = (x.floor(), y.floor());
    let (ix, iy) = (fx as i32, fy as i32);
    let (tx, ty) = (x - fx, y - fy);
    let (sx, sy) = (tx * tx * (3.0 - 2.0 * tx), ty * ty * (3.0 - 2.0 * ty));
    let a = lattice(ix, iy, seed);
    let b = lattice(ix + 1, iy, seed);
    let c = lattice(ix, iy + 1, seed);
    let d = lattice(ix + 1, iy + 1, seed);
    let top = a + (b - a) * sx;
    let bot = c + (d - c) * sx;
    top + (bot - top) * sy
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn value_noise_is_bounded_and_continuous() {
        let mut prev = value_noise(0.0, 0.3, 7);
        for i in 1..2000 {
            let x = i as f32 * 0.01;
            let v = value_noise(x, 0.3, 7);
            assert!((0.0..=1.0).contains(&v));
            assert!((v - prev).abs() < 0.05);
            prev = v;
        }
    }
}
