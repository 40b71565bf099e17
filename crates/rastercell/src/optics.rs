//! The colour camera: lateral chromatic aberration (red and blue imaged at slightly
//! different magnifications), an RGGB Bayer mosaic with shot and read noise and a clipped
//! full well, bilinear demosaicing, white balance, a filmic tone curve and sRGB encoding.

use crate::shade::hash01;

/// One scene's camera settings.
#[derive(Clone, Copy, Debug)]
pub(crate) struct Colour {
    /// Gain from radiance to the sensor's full scale (the config's exposure range).
    pub gain: f32,
    /// Gain on the noise (the config's `image_noise` range): 1 nominal, 0 none.
    pub noise: f32,
    /// Red and blue magnification against green minus 1 (lateral chromatic aberration).
    pub ca: [f32; 2],
    /// White-balance gains (the camera's estimate of the light, slightly off).
    pub white: [f32; 3],
    /// Seed of the pixel noise.
    pub seed: u64,
}

/// Full-well electrons: shot noise of a full pixel is `1/sqrt(FULL_WELL)` of full scale.
const FULL_WELL: f32 = 6000.0;
/// Read noise, share of full scale.
const READ: f32 = 0.004;

fn bilinear(img: &[f32], w: usize, h: usize, ch: usize, x: f32, y: f32) -> f32 {
    let x = x.clamp(0.0, (w - 1) as f32);
    let y = y.clamp(0.0, (h - 1) as f32);
    let (x0, y0) = (x.floor() as usize, y.floor() as usize);
    let (x1, y1) = ((x0 + 1).min(w - 1), (y0 + 1).min(h - 1));
    let (tx, ty) = (x - x0 as f32, y - y0 as f32);
    let at = |xx: usize, yy: usize| img[3 * (yy * w + xx) + ch];
    let top = at(x0, y0) + (at(x1, y0) - at(x0, y0)) * tx;
    let bottom = at(x0, y1) + (at(x1, y1) - at(x0, y1)) * tx;
    top + (bottom - top) * ty
}

/// A standard normal draw from the hash of `(seed, i)`.
pub(crate) fn gauss(seed: u64, i: u64) -> f32 {
    let u1 = hash01(seed ^ i.wrapping_mul(0x2545_F491_4F6C_DD1D)).max(1e-7);
    let u2 = hash01(seed.rotate_left(23) ^ i.wrapping_mul(0x9E37_79B9_7F4A_7C15) ^ 0x5A5A);
    (-2.0 * u1.ln()).sqrt() * (std::f32::consts::TAU * u2).cos()
}

/// Bayer channel of pixel `(x, y)`: RGGB.
fn channel(x: usize, y: usize) -> usize {
    match (x & 1, y & 1) {
        (0, 0) => 0,
        (1, 1) => 2,
        _ => 1,
    }
}

/// The 8-bit sRGB image of linear `radiance` (3 per pixel).
pub(crate) fn capture(radiance: &[f32], w: usize, h: usize, c: &Colour) -> Vec<u8> {
    let (cx, cy) = (0.5 * w as f32, 0.5 * h as f32);
    // The mosaic: one channel per pixel, sampled through the lens's per-colour magnification.
    let mut raw = vec![0.0f32; w * h];
    for y in 0..h {
        for x in 0..w {
            let ch = channel(x, y);
            let m = match ch {
                0 => 1.0 + c.ca[0],
                2 => 1.0 + c.ca[1],
                _ => 1.0,
            };
            let (sx, sy) = (cx + (x as f32 - cx) * m, cy + (y as f32 - cy) * m);
            let e = bilinear(radiance, w, h, ch, sx, sy) * c.gain;
            let i = (y * w + x) as u64;
            let sigma = ((e.max(0.0) / FULL_WELL) + READ * READ).sqrt() * c.noise;
            raw[y * w + x] = (e + sigma * gauss(c.seed, i)).clamp(0.0, 1.0);
        }
    }
    // Bilinear demosaic: each missing channel the mean of its nearest samples.
    let mut out = vec![0u8; 3 * w * h];
    for y in 0..h {
        for x in 0..w {
            let mut sum = [0.0f32; 3];
            let mut cnt = [0.0f32; 3];
            let own = channel(x, y);
            sum[own] += 4.0 * raw[y * w + x];
            cnt[own] += 4.0;
            for (dx, dy, wt) in [
                (-1i32, 0i32, 1.0f32),
                (1, 0, 1.0),
                (0, -1, 1.0),
                (0, 1, 1.0),
                (-1, -1, 0.5),
                (1, -1, 0.5),
                (-1, 1, 0.5),
                (1, 1, 0.5),
            ] {
                let (xx, yy) = (x as i32 + dx, y as i32 + dy);
                if xx < 0 || yy < 0 || xx >= w as i32 || yy >= h as i32 {
                    continue;
                }
                let (xx, yy) = (xx as usize, yy as usize);
                let ch = channel(xx, yy);
                if ch == own {
                    continue;
                }
                sum[ch] += wt * raw[yy * w + xx];
                cnt[ch] += wt;
            }
            for k in 0..3 {
                let v = if cnt[k] > 0.0 { sum[k] / cnt[k] } else { 0.0 };
                let v = tone(v * c.white[k]);
                // Dithered 8-bit quantisation.
                let d = hash01(c.seed ^ 0xD1 ^ ((y * w + x) as u64 * 3 + k as u64)) - 0.5;
                out[3 * (y * w + x) + k] = (v * 255.0 + d).round().clamp(0.0, 255.0) as u8;
            }
        }
    }
    out
}

/// Linear sensor value to display sRGB in [0, 1]: a filmic shoulder, then sRGB's curve.
fn tone(x: f32) -> f32 {
    let x = x.max(0.0);
    // A rational shoulder (Narkowicz's fit of ACES) maps 0..∞ into 0..1.
    let f = (x * (2.51 * x + 0.03)) / (x * (2.43 * x + 0.59) + 0.14);
    let f = f.clamp(0.0, 1.0);
    if f <= 0.003_130_8 {
        12.92 * f
    } else {
        1.055 * f.powf(1.0 / 2.4) - 0.055
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_grey_card_stays_grey_and_noise_follows_its_gain() {
        let (w, h) = (32, 24);
        let grey = vec![0.3f32; 3 * w * h];
        let cam = |noise: f32| Colour {
            gain: 1.0,
            noise,
            ca: [0.0; 2],
            white: [1.0; 3],
            seed: 3,
        };
        let spread = |img: &[u8]| {
            let mean = img.iter().map(|&v| f64::from(v)).sum::<f64>() / img.len() as f64;
            let var = img
                .iter()
                .map(|&v| (f64::from(v) - mean).powi(2))
                .sum::<f64>()
                / img.len() as f64;
            (mean, var.sqrt())
        };
        let (m0, s0) = spread(&capture(&grey, w, h, &cam(0.0)));
        let (m1, s1) = spread(&capture(&grey, w, h, &cam(1.0)));
        let (_, s5) = spread(&capture(&grey, w, h, &cam(5.0)));
        assert!(
            (m0 - m1).abs() < 1.0 && m0 > 60.0 && m0 < 200.0,
            "{m0} {m1}"
        );
        assert!(s0 < 0.6 && s1 > s0 && s5 > 2.0 * s1, "{s0} {s1} {s5}");
    }
}
