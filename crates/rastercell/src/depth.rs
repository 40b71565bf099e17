//! The depth sensors, each modelled from how it measures.
//!
//! * Stereo (D405-like, 18 mm baseline): depth from disparity `fx B / z`, matched to 1/16
//!   px with noise that grows where the image has little texture (no match at all on a flat,
//!   dark patch); pixels the right imager cannot see (left of a nearer edge, or outside the
//!   full sensor of which the image is the centre crop) invalid; at depth edges the matching
//!   window fattens the foreground or lands between the two surfaces.
//! * Lidar (L515-like): range along the ray with noise growing with the range and on dark
//!   surfaces, drop-outs on dark or grazing surfaces, and mixed returns at depth edges (the
//!   beam's footprint straddles both surfaces: a range between them, or none).
//!
//! Both give camera depth in mm, 0 where invalid.

use crate::optics::gauss;
use crate::shade::hash01;

/// Stereo baseline, mm.
const BASELINE_MM: f32 = 18.0;
/// Disparity steps per pixel.
const SUBPIXEL: f32 = 16.0;
/// Share of the image width the full sensor extends beyond the crop on each side (the
/// 4:3 crop of an 848-pixel row: 104 of 640).
const CROP_MARGIN: f32 = 0.1625;

/// The nearest and farthest depths about pixel `(x, y)` (3x3) where they differ by more than
/// `rel` of the nearest: an edge pixel.
fn is_edge(z: &[f32], w: usize, h: usize, x: usize, y: usize, rel: f32) -> Option<(f32, f32)> {
    let (mut lo, mut hi) = (f32::INFINITY, 0.0f32);
    for yy in y.saturating_sub(1)..=(y + 1).min(h - 1) {
        for xx in x.saturating_sub(1)..=(x + 1).min(w - 1) {
            let v = z[yy * w + xx];
            if v > 0.0 {
                lo = lo.min(v);
                hi = hi.max(v);
            }
        }
    }
    (hi > 0.0 && hi - lo > rel * lo).then_some((lo, hi))
}

/// Stereo depth of camera depths `z` (0: nothing) and image luminance `lum`.
pub(crate) fn stereo(z: &[f32], lum: &[f32], w: usize, h: usize, fx: f32, seed: u64) -> Vec<f32> {
    let mut out = vec![0.0f32; w * h];
    let fb = fx * BASELINE_MM;
    let margin = CROP_MARGIN * w as f32;
    for y in 0..h {
        // Right to left: a pixel whose right-image position lies right of one already seen
        // further right is hidden from the right imager by that nearer surface.
        let mut min_xr = f32::INFINITY;
        for x in (0..w).rev() {
            let i = y * w + x;
            let zi = z[i];
            if zi.is_nan() || zi <= 0.0 {
                continue;
            }
            let d = fb / zi;
            let xr = x as f32 + 0.5 - d;
            let hidden = xr > min_xr + 0.5;
            min_xr = min_xr.min(xr);
            if hidden || xr < -margin {
                continue;
            }
            // Texture: relative contrast of the luminance in a 7x3 window.
            let (mut s, mut s2, mut n) = (0.0f32, 0.0f32, 0.0f32);
            for yy in y.saturating_sub(1)..=(y + 1).min(h - 1) {
                for xx in x.saturating_sub(3)..=(x + 3).min(w - 1) {
                    let v = lum[yy * w + xx];
                    s += v;
                    s2 += v * v;
                    n += 1.0;
                }
            }
            let mean = s / n;
            let contrast = (s2 / n - mean * mean).max(0.0).sqrt() / (mean + 0.02);
            let u = hash01(seed ^ (i as u64).wrapping_mul(0x51_7CC1_B727_220A));
            if contrast < 0.006 && u < 0.85 {
                continue;
            }
            let sigma = (0.05 * (1.0 + 0.03 / (contrast + 0.002))).min(1.5);
            let dn = d + sigma * gauss(seed ^ 0x57E7, i as u64);
            let dq = (dn * SUBPIXEL).round() / SUBPIXEL;
            if dq <= 0.0 {
                continue;
            }
            let mut zz = fb / dq;
            if let Some((lo, hi)) = is_edge(z, w, h, x, y, 0.04) {
                let v = hash01(seed ^ 0xED6E ^ (i as u64) << 1);
                zz = if v < 0.35 {
                    lo
                } else if v < 0.65 {
                    lo + (hi - lo) * hash01(seed ^ 0xF1 ^ (i as u64) << 2)
                } else if v < 0.85 {
                    0.0
                } else {
                    zz
                };
            }
            out[i] = if zz < 1000.0 { zz } else { 0.0 };
        }
    }
    out
}

/// Lidar depth of camera depths `z`, reflectivities `reflect` and facing cosines `facing`.
#[allow(clippy::too_many_arguments)]
pub(crate) fn lidar(
    z: &[f32],
    reflect: &[f32],
    facing: &[f32],
    w: usize,
    h: usize,
    fx: f32,
    fy: f32,
    seed: u64,
) -> Vec<f32> {
    let mut out = vec![0.0f32; w * h];
    let (cx, cy) = (0.5 * w as f32, 0.5 * h as f32);
    for y in 0..h {
        for x in 0..w {
            let i = y * w + x;
            let zi = z[i];
            if zi.is_nan() || zi <= 0.0 {
                continue;
            }
            let (a, b) = ((x as f32 + 0.5 - cx) / fx, (y as f32 + 0.5 - cy) / fy);
            let stretch = (1.0 + a * a + b * b).sqrt();
            let range = zi * stretch;
            let refl = reflect[i];
            let drop = 0.7 * ((0.06 - refl) / 0.06).clamp(0.0, 1.0)
                + 0.8 * ((0.22 - facing[i]) / 0.22).clamp(0.0, 1.0)
                + 0.003;
            if hash01(seed ^ (i as u64).wrapping_mul(0xD6E8_FEB8_6659_FD93)) < drop {
                continue;
            }
            let sigma = (0.2 + 0.003 * range) * (1.0 + 0.15 / (refl + 0.05));
            let mut r = range + sigma * gauss(seed ^ 0x11DA, i as u64);
            if let Some((lo, hi)) = is_edge(z, w, h, x, y, 0.03) {
                let v = hash01(seed ^ 0xB3A7 ^ (i as u64) << 3);
                if v < 0.5 {
                    let t = hash01(seed ^ 0x3C ^ (i as u64) << 4);
                    r = (lo + (hi - lo) * t) * stretch;
                } else if v < 0.8 {
                    continue;
                }
            }
            out[i] = (r / stretch).max(0.0);
        }
    }
    out
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A textured wall at 100 mm with a box at 60 mm in front of its middle.
    fn wall_and_box(w: usize, h: usize) -> (Vec<f32>, Vec<f32>) {
        let mut z = vec![100.0f32; w * h];
        let lum: Vec<f32> = (0..w * h)
            .map(|i| 0.3 + 0.2 * hash01(i as u64 * 7))
            .collect();
        for y in h / 3..2 * h / 3 {
            for x in w / 3..2 * w / 3 {
                z[y * w + x] = 60.0;
            }
        }
        (z, lum)
    }

    #[test]
    fn stereo_hides_the_band_left_of_a_near_edge_and_quantises_disparity() {
        let (w, h, fx) = (160, 120, 110.0);
        let (z, lum) = wall_and_box(w, h);
        let d = stereo(&z, &lum, w, h, fx, 1);
        let y = h / 2;
        // The occluded band: the wall just left of the box, as wide as the disparity jump.
        let band = fx * BASELINE_MM * (1.0 / 60.0 - 1.0 / 100.0);
        let x0 = w / 3;
        let hidden = (x0 - (band as usize - 2)..x0 - 2)
            .filter(|&x| d[y * w + x] == 0.0)
            .count();
        assert!(hidden >= band as usize - 5, "{hidden} of {band}");
        // Away from edges, the wall is measured near 100 mm.
        let far: Vec<f32> = (5..w / 4)
            .map(|x| d[10 * w + x])
            .filter(|&v| v > 0.0)
            .collect();
        assert!(far.len() > 20);
        for v in far {
            assert!((v - 100.0).abs() < 3.0, "{v}");
            // Disparity steps of 1/16 px.
            let steps = fx * BASELINE_MM / v * SUBPIXEL;
            assert!((steps - steps.round()).abs() < 1e-2);
        }
    }

    #[test]
    fn lidar_drops_dark_and_grazing_surfaces_and_keeps_the_rest() {
        let (w, h) = (64, 48);
        let z = vec![120.0f32; w * h];
        let ok = lidar(
            &z,
            &vec![0.5; w * h],
            &vec![0.9; w * h],
            w,
            h,
            50.0,
            50.0,
            2,
        );
        let dark = lidar(
            &z,
            &vec![0.01; w * h],
            &vec![0.9; w * h],
            w,
            h,
            50.0,
            50.0,
            2,
        );
        let grazing = lidar(
            &z,
            &vec![0.5; w * h],
            &vec![0.05; w * h],
            w,
            h,
            50.0,
            50.0,
            2,
        );
        let valid = |d: &[f32]| d.iter().filter(|&&v| v > 0.0).count();
        assert!(valid(&ok) > w * h * 95 / 100);
        assert!(valid(&dark) < w * h * 50 / 100);
        assert!(valid(&grazing) < w * h * 40 / 100);
        let mean = ok.iter().filter(|&&v| v > 0.0).sum::<f32>() / valid(&ok) as f32;
        assert!((mean - 120.0).abs() < 0.2, "{mean}");
    }
}
