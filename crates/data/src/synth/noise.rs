//! Depth-sensor models: ideal z-depth in, raw depth units out (0 = invalid).
//!
//! # Stereo (RealSense D405-like)
//! Depth from disparity `d = f·B / z` (f in pixels, baseline B = 18 mm). The matcher's
//! sub-pixel error is Gaussian in disparity, σ_d = 0.15 px, so the depth error grows with
//! the square of the distance: `σ_z = z² σ_d / (f B)` (0.25 mm at 80 mm, 0.6 mm at
//! 120 mm, 6 mm at 400 mm for f = 223 px). Disparities are quantised to 1/8 px. Pixels are
//! invalid (0):
//! * outside the 70–500 mm range (D405: 7–50 cm);
//! * occluded in the right imager: pixel x is occluded when a pixel x' > x lands left of it
//!   in the right image, `min_{x'>x}(x' − d(x')) < x − d(x) − ½` (the shadow left of every
//!   foreground edge, as wide as the disparity jump);
//! * with probability 0.4 next to a depth edge (a 4-neighbour differs by > 2 mm + 2 %);
//! * on dark surfaces (diffuse radiance < 0.03: p = 0.85; < 0.06: p = 0.3) and on specular
//!   highlights (specular radiance > 0.45: p = 0.8): no texture for the matcher;
//! * at random, p = 0.3 %.
//!
//! # LiDAR (RealSense L515-like)
//! Time of flight, coaxial: no occlusion shadows, depth noise `σ_z = 0.08 mm + 0.0008 z`
//! (lower than stereo), quantised by the 0.25 mm depth unit. Valid range 50–1000 mm (the
//! real L515 starts at 250 mm; a wrist-mounted simulated sensor is allowed closer so that
//! it can see the tip). At depth edges (a 4-neighbour differs by > 3 mm) the return mixes
//! both surfaces: with probability 0.7 the pixel becomes a *flying pixel* at a uniformly
//! random depth between the two. Dark surfaces (radiance < 0.02) drop out with p = 0.6,
//! random dropouts p = 0.1 %.

use crate::augment::{gauss16, mix64};

/// Stereo baseline, mm.
pub const STEREO_BASELINE_MM: f32 = 18.0;
/// Stereo disparity noise, px.
pub const STEREO_SIGMA_DISPARITY_PX: f32 = 0.15;
/// Stereo disparity quantisation step, px.
pub const STEREO_DISPARITY_STEP_PX: f32 = 0.125;
/// Stereo valid depth range, mm.
pub const STEREO_RANGE_MM: [f32; 2] = [70.0, 500.0];
/// LiDAR valid depth range, mm.
pub const LIDAR_RANGE_MM: [f32; 2] = [50.0, 1000.0];

#[inline]
fn unit(h: u64, shift: u32) -> f32 {
    ((h >> shift) & 0xFF_FFFF) as f32 * (1.0 / (1u64 << 24) as f32)
}

#[inline]
fn to_raw(z_mm: f32, unit_mm: f32) -> u16 {
    (z_mm / unit_mm).round().clamp(1.0, 65535.0) as u16
}

/// The largest |Δz| to a 4-neighbour, and that neighbour's depth.
#[inline]
fn edge(z: &[f32], w: usize, h: usize, x: usize, y: usize) -> (f32, f32) {
    let c = z[y * w + x];
    let mut best = (0.0f32, c);
    let mut look = |i: usize| {
        let n = z[i];
        let dz = if n.is_finite() {
            (n - c).abs()
        } else {
            f32::INFINITY
        };
        if dz > best.0 {
            best = (dz, n);
        }
    };
    if x > 0 {
        look(y * w + x - 1);
    }
    if x + 1 < w {
        look(y * w + x + 1);
    }
    if y > 0 {
        look((y - 1) * w + x);
    }
    if y + 1 < h {
        look((y + 1) * w + x);
    }
    best
}

/// The stereo model (see the module docs).
pub(crate) fn stereo(
    z: &[f32],
    lum: &[f32],
    spec: &[f32],
    (w, h): (usize, usize),
    fx: f32,
    unit_mm: f32,
    seed: u64,
) -> Vec<u16> {
    let fb = fx * STEREO_BASELINE_MM;
    let mut out = vec![0u16; w * h];
    let mut occluded = vec![false; w];
    for y in 0..h {
        let row = &z[y * w..(y + 1) * w];
        let mut m = f32::INFINITY;
        for x in (0..w).rev() {
            let zx = row[x];
            let d = if zx.is_finite() && zx > 0.0 {
                fb / zx
            } else {
                0.0
            };
            let xr = x as f32 - d;
            occluded[x] = xr > m + 0.5;
            m = m.min(xr);
        }
        for (x, &occ) in occluded.iter().enumerate() {
            let i = y * w + x;
            let zi = z[i];
            if !(STEREO_RANGE_MM[0]..=STEREO_RANGE_MM[1]).contains(&zi) {
                continue;
            }
            if occ {
                continue;
            }
            let hsh = mix64(seed ^ (i as u64).wrapping_mul(0xD1B5_4A32_D192_ED03));
            let u = unit(hsh, 16);
            let u2 = unit(hsh, 40);
            let (dz, _) = edge(z, w, h, x, y);
            if dz > 2.0 + 0.02 * zi && u < 0.4 {
                continue;
            }
            let p_dark: f32 = if lum[i] < 0.03 {
                0.85
            } else if lum[i] < 0.06 {
                0.3
            } else {
                0.0
            };
            let p_spec = if spec[i] > 0.45 { 0.8 } else { 0.0 };
            if u2 < p_dark.max(p_spec) || u2 > 0.997 {
                continue;
            }
            let d = fb / zi + gauss16(hsh) * STEREO_SIGMA_DISPARITY_PX;
            let dq = (d / STEREO_DISPARITY_STEP_PX).round() * STEREO_DISPARITY_STEP_PX;
            if dq <= 0.0 {
                continue;
            }
            out[i] = to_raw(fb / dq, unit_mm);
        }
    }
    out
}

/// The LiDAR model (see the module docs).
pub(crate) fn lidar(
    z: &[f32],
    lum: &[f32],
    (w, h): (usize, usize),
    unit_mm: f32,
    seed: u64,
) -> Vec<u16> {
    let mut out = vec![0u16; w * h];
    for y in 0..h {
        for x in 0..w {
            let i = y * w + x;
            let mut zi = z[i];
            if !(LIDAR_RANGE_MM[0]..=LIDAR_RANGE_MM[1]).contains(&zi) {
                continue;
            }
            let hsh = mix64(seed ^ (i as u64).wrapping_mul(0xA076_1D64_78BD_642F));
            let u = unit(hsh, 16);
            let u2 = unit(hsh, 40);
            if (lum[i] < 0.02 && u2 < 0.6) || u2 > 0.999 {
                continue;
            }
            let (dz, zn) = edge(z, w, h, x, y);
            if dz > 3.0 && u < 0.7 {
                let far = if zn.is_finite() { zn } else { zi + 50.0 };
                zi += (far - zi) * unit(hsh, 20);
            }
            let sigma = 0.08 + 0.0008 * zi;
            out[i] = to_raw(zi + gauss16(hsh) * sigma, unit_mm);
        }
    }
    out
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn stereo_noise_grows_with_distance_squared() {
        let (w, h) = (64usize, 64usize);
        let fx = 223.0;
        let spread = |z0: f32| {
            let z = vec![z0; w * h];
            let ones = vec![0.5; w * h];
            let zeros = vec![0.0; w * h];
            let d = stereo(&z, &ones, &zeros, (w, h), fx, 0.1, 9);
            let vals: Vec<f32> = d
                .iter()
                .filter(|&&v| v > 0)
                .map(|&v| v as f32 * 0.1)
                .collect();
            let mean = vals.iter().sum::<f32>() / vals.len() as f32;
            let var = vals.iter().map(|v| (v - mean) * (v - mean)).sum::<f32>() / vals.len() as f32;
            (mean, var.sqrt(), vals.len())
        };
        let (m1, s1, n1) = spread(100.0);
        let (m2, s2, _) = spread(300.0);
        assert!(
            (m1 - 100.0).abs() < 0.2 && (m2 - 300.0).abs() < 1.5,
            "{m1} {m2}"
        );
        assert!(n1 > w * h * 9 / 10);
        // Expected sigma: z² σ_d / (f B), plus quantisation.
        let expect = |z: f32| z * z * STEREO_SIGMA_DISPARITY_PX / (fx * STEREO_BASELINE_MM);
        assert!(s1 > 0.6 * expect(100.0) && s1 < 2.0 * expect(100.0), "{s1}");
        assert!(s2 / s1 > 6.0, "{s1} {s2}");
        // Outside 7–50 cm nothing is valid.
        let z = vec![60.0; w * h];
        let l = vec![0.5; w * h];
        assert!(
            stereo(&z, &l, &vec![0.0; w * h], (w, h), fx, 0.1, 1)
                .iter()
                .all(|&v| v == 0)
        );
    }

    #[test]
    fn stereo_shadows_the_left_of_a_foreground_edge() {
        // A near strip (80 mm) on a far background (120 mm): d = 50 px vs 33 px, so about
        // 17 px left of the strip are occluded in the right imager.
        let (w, h) = (120usize, 4usize);
        let mut z = vec![120.0f32; w * h];
        for y in 0..h {
            for x in 70..90 {
                z[y * w + x] = 80.0;
            }
        }
        let l = vec![0.5; w * h];
        let d = stereo(&z, &l, &vec![0.0; w * h], (w, h), 223.0, 0.1, 3);
        let row = &d[w..2 * w];
        let invalid_left = (40..70).filter(|&x| row[x] == 0).count();
        let invalid_right = (91..120).filter(|&x| row[x] == 0).count();
        assert!((14..=20).contains(&invalid_left), "{invalid_left}");
        assert!(invalid_right <= 2, "{invalid_right}");
    }

    #[test]
    fn lidar_is_quieter_and_has_flying_pixels() {
        let (w, h) = (64usize, 64usize);
        let mut z = vec![100.0f32; w * h];
        for y in 0..h {
            for x in 32..w {
                z[y * w + x] = 150.0;
            }
        }
        let l = vec![0.5; w * h];
        let d = lidar(&z, &l, (w, h), 0.25, 5);
        let flat: Vec<f32> = (0..h)
            .flat_map(|y| (0..20).map(move |x| (y, x)))
            .map(|(y, x)| d[y * w + x] as f32 * 0.25)
            .filter(|&v| v > 0.0)
            .collect();
        let mean = flat.iter().sum::<f32>() / flat.len() as f32;
        let sd = (flat.iter().map(|v| (v - mean).powi(2)).sum::<f32>() / flat.len() as f32).sqrt();
        assert!(sd < 0.3, "{sd}");
        let flying = (0..h)
            .filter(|&y| {
                let v = d[y * w + 31] as f32 * 0.25;
                v > 102.0 && v < 148.0
            })
            .count();
        assert!(flying > h / 4, "{flying}");
    }
}
