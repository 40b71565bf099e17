//! The depth sensors, modelled from how each one measures rather than from pih's generator.
//!
//! * **Stereo** (active stereo, D405-like): depth comes from disparity `f B / z`. Matching
//!   noise is a fraction of a pixel of disparity, larger on dark and textureless surfaces, so
//!   depth error grows with `z²`; disparities are quantised to a sub-pixel step. Pixels the
//!   second camera cannot see (occluded by a nearer edge on its side) have no depth, nor do
//!   some pixels on steep edges, dark surfaces and nearer than the minimum range; a 3×3 median
//!   of the valid neighbours smooths what is left (the camera's own post-processing).
//! * **Lidar** (time of flight, L515-like): range noise falls with the returned signal (albedo
//!   × facing); edges mix the near and far returns into "flying pixels"; too weak a return
//!   gives no depth; no occlusion shadow (emitter and receiver share an axis).

use crate::shade::gaussian;
use rand::Rng;

/// Stereo baseline, mm (the D405's 18 mm).
const BASELINE_MM: f32 = 18.0;
/// Disparity quantisation, pixels (at the rendered resolution).
const DISPARITY_STEP_PX: f32 = 1.0 / 16.0;
/// Nearest depth a stereo pair matches, mm.
const STEREO_MIN_MM: f32 = 60.0;
/// Farthest depth either sensor reports, mm.
const MAX_MM: f32 = 500.0;

/// Depth in mm (0 = none) as the stereo camera reports it. `fx` is the focal length in
/// pixels at this image size; `albedo` the surface brightness per pixel.
pub(crate) fn stereo(
    z: &[f32],
    albedo: &[f32],
    w: usize,
    h: usize,
    fx: f32,
    rng: &mut impl Rng,
) -> Vec<f32> {
    let fb = fx * BASELINE_MM;
    let sigma_px = 0.04 + 0.05 * rng.random::<f32>();
    let mut out = vec![0.0f32; w * h];
    for v in 0..h {
        let row = &z[v * w..(v + 1) * w];
        // The second camera sits to the right (image +x): a pixel is hidden from it when a
        // pixel to its right is nearer by more than their separation in disparity terms.
        let disp: Vec<f32> = row
            .iter()
            .map(|&d| if d.is_finite() { fb / d } else { 0.0 })
            .collect();
        let mut hidden = vec![false; w];
        // Column u lands at u − disp[u] in the second image; a column u' > u covers it when
        // u' − disp[u'] ≤ u − disp[u], i.e. disp[u'] − u' ≥ disp[u] − u.
        let mut reach = f32::NEG_INFINITY;
        for u in (0..w).rev() {
            let key = disp[u] - u as f32;
            if key + 0.5 < reach {
                hidden[u] = true;
            }
            reach = reach.max(key);
        }
        for u in 0..w {
            let i = v * w + u;
            let d = row[u];
            if !d.is_finite() || hidden[u] || !(STEREO_MIN_MM..=MAX_MM).contains(&d) {
                continue;
            }
            // Matching fails on dark, textureless surfaces and on steep edges.
            let dark = (0.06 - albedo[i]).max(0.0) / 0.06;
            let steep = if u > 0 && u + 1 < w {
                (row[u + 1] - row[u - 1]).abs() > 0.08 * d
            } else {
                false
            };
            if rng.random::<f32>() < 0.7 * dark || (steep && rng.random::<f32>() < 0.5) {
                continue;
            }
            if rng.random::<f32>() < 0.005 {
                continue;
            }
            let sigma = sigma_px * (1.0 + 2.0 * dark);
            let dq =
                ((disp[u] + sigma * gaussian(rng)) / DISPARITY_STEP_PX).round() * DISPARITY_STEP_PX;
            if dq > 0.0 {
                out[i] = fb / dq;
            }
        }
    }
    median3(&out, w, h)
}

/// The 3×3 median of each valid pixel's valid neighbours (invalid pixels stay invalid).
fn median3(depth: &[f32], w: usize, h: usize) -> Vec<f32> {
    let mut out = depth.to_vec();
    let mut window = Vec::with_capacity(9);
    for v in 1..h.saturating_sub(1) {
        for u in 1..w.saturating_sub(1) {
            if depth[v * w + u] <= 0.0 {
                continue;
            }
            window.clear();
            for dv in 0..3 {
                for du in 0..3 {
                    let x = depth[(v + dv - 1) * w + u + du - 1];
                    if x > 0.0 {
                        window.push(x);
                    }
                }
            }
            window.sort_by(f32::total_cmp);
            out[v * w + u] = window[window.len() / 2];
        }
    }
    out
}

/// Depth in mm (0 = none) as the time-of-flight camera reports it.
pub(crate) fn lidar(
    z: &[f32],
    albedo: &[f32],
    facing: &[f32],
    w: usize,
    h: usize,
    rng: &mut impl Rng,
) -> Vec<f32> {
    let base_sigma = 0.3 + 0.4 * rng.random::<f32>();
    let mut out = vec![0.0f32; w * h];
    for v in 0..h {
        for u in 0..w {
            let i = v * w + u;
            let d = z[i];
            if !d.is_finite() || d > MAX_MM {
                continue;
            }
            let signal = albedo[i] * facing[i];
            if signal < 0.01 && rng.random::<f32>() < 0.8 {
                continue;
            }
            // A pixel over a depth edge returns a mix of the two surfaces.
            let mut far = d;
            for (du, dv) in [(1isize, 0isize), (-1, 0), (0, 1), (0, -1)] {
                let (uu, vv) = (u as isize + du, v as isize + dv);
                if uu < 0 || vv < 0 || uu >= w as isize || vv >= h as isize {
                    continue;
                }
                let n = z[vv as usize * w + uu as usize];
                if n.is_finite() && n > far {
                    far = n;
                }
            }
            let mut range = d;
            if far - d > 3.0 && rng.random::<f32>() < 0.6 {
                let t = rng.random::<f32>();
                range = d + t * (far - d);
            }
            let sigma = base_sigma / signal.max(0.05).sqrt();
            out[i] = (range + sigma * gaussian(rng)).max(0.0);
        }
    }
    out
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::SeedableRng;

    /// A flat wall at 100 mm with a post 30 mm nearer in the middle columns.
    fn step(w: usize, h: usize) -> Vec<f32> {
        (0..w * h)
            .map(|i| {
                let u = i % w;
                if (w / 2 - 4..w / 2 + 4).contains(&u) {
                    70.0
                } else {
                    100.0
                }
            })
            .collect()
    }

    #[test]
    fn stereo_hides_what_the_second_camera_cannot_see_and_keeps_the_rest_close() {
        let (w, h) = (64, 8);
        let z = step(w, h);
        let albedo = vec![0.5; w * h];
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(1);
        let d = stereo(&z, &albedo, w, h, 50.0, &mut rng);
        // Disparities 9 px (100 mm) and 12.9 px (70 mm): the 3-4 columns left of the post
        // are hidden from the camera on the right.
        let row = &d[3 * w..4 * w];
        let holes_left = (w / 2 - 9..w / 2 - 4).filter(|&u| row[u] == 0.0).count();
        assert!(holes_left >= 3, "{row:?}");
        assert!(row[w / 2 + 8] > 0.0 && row[5] > 0.0);
        let valid: Vec<(f32, f32)> = d
            .iter()
            .zip(&z)
            .filter(|(x, _)| **x > 0.0)
            .map(|(x, t)| (*x, *t))
            .collect();
        let err = valid.iter().map(|(x, t)| (x - t).abs()).sum::<f32>() / valid.len() as f32;
        assert!(err < 1.5, "mean error {err} mm");
    }

    #[test]
    fn lidar_flies_pixels_at_edges_but_not_on_flat_ground() {
        let (w, h) = (64, 8);
        let z = step(w, h);
        let albedo = vec![0.5; w * h];
        let facing = vec![1.0; w * h];
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(2);
        let d = lidar(&z, &albedo, &facing, w, h, &mut rng);
        let between = d.iter().filter(|&&x| (75.0..95.0).contains(&x)).count();
        assert!(between > 0, "no flying pixels");
        let flat = &d[2 * w..2 * w + 20];
        assert!(flat.iter().all(|&x| (x - 100.0).abs() < 5.0), "{flat:?}");
    }
}
