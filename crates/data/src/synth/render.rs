//! Ray casting and shading: one primary ray per pixel, nearest analytic hit, lambertian +
//! Blinn–Phong with one directional light and hemispherical ambient, sensor noise, sRGB.

use super::geom::Hit;
use super::scene::Scene;
use crate::augment::{gauss16, mix64};
use std::sync::OnceLock;

/// The renderer's output before the depth-sensor model.
pub(crate) struct Rendered {
    /// sRGB8 interleaved.
    pub rgb: Vec<u8>,
    /// Ideal z-depth (along the optical axis), mm; infinity where nothing is hit.
    pub z_mm: Vec<f32>,
    /// Diffuse radiance (albedo luminance × irradiance): dark surfaces lose depth.
    pub lum: Vec<f32>,
    /// Specular radiance: highlights lose stereo depth.
    pub spec: Vec<f32>,
}

const LUT_N: usize = 4096;

fn srgb_lut() -> &'static [u8; LUT_N] {
    static LUT: OnceLock<[u8; LUT_N]> = OnceLock::new();
    LUT.get_or_init(|| {
        let mut t = [0u8; LUT_N];
        for (i, v) in t.iter_mut().enumerate() {
            let l = i as f64 / (LUT_N - 1) as f64;
            let s = if l <= 0.003_130_8 {
                12.92 * l
            } else {
                1.055 * l.powf(1.0 / 2.4) - 0.055
            };
            *v = (s * 255.0).round().clamp(0.0, 255.0) as u8;
        }
        t
    })
}

#[inline]
fn pow2k(x: f32, k: u8) -> f32 {
    let mut y = x;
    for _ in 0..k {
        y *= y;
    }
    y
}

/// Renders `scene` at `w x h`.
pub(crate) fn render(scene: &Scene, w: u32, h: u32) -> Rendered {
    let (wu, hu) = (w as usize, h as usize);
    let n = wu * hu;
    let mut out = Rendered {
        rgb: vec![0; 3 * n],
        z_mm: vec![f32::INFINITY; n],
        lum: vec![0.0; n],
        spec: vec![0.0; n],
    };
    let cam = &scene.camera;
    let full = (
        f32::NEG_INFINITY,
        f32::INFINITY,
        f32::NEG_INFINITY,
        f32::INFINITY,
    );
    let boxes: Vec<(f32, f32, f32, f32)> = scene
        .prims
        .iter()
        .map(|p| {
            p.bound()
                .and_then(|(c, r)| cam.screen_box(c, r))
                .unwrap_or(full)
        })
        .collect();
    let mut active: Vec<usize> = Vec::with_capacity(scene.prims.len());
    let lut = srgb_lut();
    let light = scene.light;
    let half_diag2 = 0.25 * (w as f32 * w as f32 + h as f32 * h as f32);
    for v in 0..hu {
        let vf = v as f32;
        active.clear();
        active.extend(
            boxes
                .iter()
                .enumerate()
                .filter(|(_, b)| vf + 1.0 >= b.2 && vf <= b.3)
                .map(|(i, _)| i),
        );
        for u in 0..wu {
            let uf = u as f32;
            let d = cam.ray(uf + 0.5, vf + 0.5);
            let mut hit = Hit::none();
            for &i in &active {
                let b = boxes[i];
                if uf + 1.0 >= b.0 && uf <= b.1 {
                    scene.prims[i].intersect(cam.pos, d, &mut hit);
                }
            }
            let idx = v * wu + u;
            let lin;
            if hit.t.is_finite() {
                let p = cam.pos + d * hit.t;
                let m = &scene.materials[hit.mat as usize];
                let alb = m.albedo_at(p);
                let mut nrm = hit.n;
                if nrm.dot(d) > 0.0 {
                    nrm = -nrm;
                }
                let ndl = nrm.dot(light.dir).max(0.0);
                let hemi = 0.6 + 0.4 * nrm.z;
                let diff = (light.ambient * hemi + light.intensity * ndl) * hit.ao;
                let half = (light.dir - d).norm();
                let spec = if ndl > 0.0 {
                    m.spec * pow2k(nrm.dot(half).max(0.0), m.shine_log2) * light.intensity * hit.ao
                } else {
                    0.0
                };
                lin = [
                    (alb[0] * diff + spec) * light.colour[0],
                    (alb[1] * diff + spec) * light.colour[1],
                    (alb[2] * diff + spec) * light.colour[2],
                ];
                out.z_mm[idx] = hit.t * d.dot(cam.z);
                out.lum[idx] = (0.299 * alb[0] + 0.587 * alb[1] + 0.114 * alb[2]) * diff;
                out.spec[idx] = spec;
            } else {
                lin = [light.ambient * 0.3; 3];
            }
            // Vignetting, exposure, sensor noise (read + shot), then sRGB.
            let du = uf + 0.5 - 0.5 * w as f32;
            let dv = vf + 0.5 - 0.5 * h as f32;
            let vig = 1.0 - 0.25 * (du * du + dv * dv) / half_diag2;
            let hsh = mix64(scene.noise_seed ^ (idx as u64).wrapping_mul(0x9E37_79B9_7F4A_7C15));
            let g = [gauss16(hsh), gauss16(hsh >> 16), gauss16(hsh >> 32)];
            for k in 0..3 {
                let l = (lin[k] * vig * scene.exposure).max(0.0);
                let noisy = l + g[k] * scene.noise_gain * (0.003 + 0.01 * l.sqrt());
                let q = (noisy.clamp(0.0, 1.0) * (LUT_N - 1) as f32 + 0.5) as usize;
                out.rgb[3 * idx + k] = lut[q.min(LUT_N - 1)];
            }
        }
    }
    out
}
