//! From bin probabilities to continuous values (`docs/SPEC.md` §5).
//!
//! Bins split a domain `D` (360° for the angle, `r_max` for the radius) into `n` equal bins;
//! bin `i` (0-based) covers `[i·D/n, (i+1)·D/n)` and has centre `c_i = (i + ½)·D/n`.
//!
//! - **Eq 5.1** (the thesis): zero every `P_i` below a threshold, renormalise, take the
//!   expectation `X = Σ_i c_i P_i`. Right on an interval, wrong on a circle: mass split between
//!   the first and the last angle bin averages to 180°.
//! - **Circular**: the argument of the resultant `z = Σ_i P_i e^{jθ_i}` with `θ_i` the bin
//!   centres in radians (after the same threshold and renormalisation), wrapped to `[0, 2π)`.
//!   Correct across 0°/360°. Its length `|z| ∈ [0, 1]` is a confidence: 1 when all mass is in
//!   one bin, 0 for a uniform distribution (where the angle is undefined and reported as 0).

use serde::{Deserialize, Serialize};
use std::f32::consts::TAU;

/// How the angle is decoded from its bins.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Default, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum AngleDecoder {
    /// The thesis's Eq 5.1 (expectation over bin centres); wrong across the seam.
    Eq51,
    /// The argument of the resultant vector (default).
    #[default]
    Circular,
}

/// Zeroes probabilities below `threshold` and renormalises, in place. When nothing survives
/// (or the input sums to zero) the input is left as it was, renormalised if possible.
pub fn threshold_renormalise(probs: &mut [f32], threshold: f32) {
    let kept: f32 = probs.iter().filter(|&&p| p >= threshold).sum();
    if kept > 0.0 {
        for p in probs.iter_mut() {
            *p = if *p >= threshold { *p / kept } else { 0.0 };
        }
        return;
    }
    let total: f32 = probs.iter().sum();
    if total > 0.0 {
        probs.iter_mut().for_each(|p| *p /= total);
    }
}

/// Eq 5.1: `X = Σ_i (D/n)(i + ½) P_i` after thresholding. `probs` is modified.
pub fn eq51(probs: &mut [f32], domain: f32, threshold: f32) -> f32 {
    threshold_renormalise(probs, threshold);
    let width = domain / probs.len().max(1) as f32;
    probs
        .iter()
        .enumerate()
        .map(|(i, p)| width * (i as f32 + 0.5) * p)
        .sum()
}

/// The circular decoder: `(angle in [0, 2π), resultant length in [0, 1])`. `probs` is modified.
pub fn circular(probs: &mut [f32], threshold: f32) -> (f32, f32) {
    threshold_renormalise(probs, threshold);
    let n = probs.len().max(1) as f32;
    let (mut re, mut im) = (0.0f32, 0.0f32);
    for (i, p) in probs.iter().enumerate() {
        let theta = TAU * (i as f32 + 0.5) / n;
        re += p * theta.cos();
        im += p * theta.sin();
    }
    let length = (re * re + im * im).sqrt();
    if length < 1e-6 {
        return (0.0, 0.0);
    }
    (im.atan2(re).rem_euclid(TAU) % TAU, length.min(1.0))
}

/// Decodes an angle in degrees with `decoder`; `probs` is modified.
pub fn angle_deg(probs: &mut [f32], decoder: AngleDecoder, threshold: f32) -> f32 {
    match decoder {
        AngleDecoder::Eq51 => eq51(probs, 360.0, threshold),
        AngleDecoder::Circular => circular(probs, threshold).0.to_degrees(),
    }
}

/// Absolute difference of two angles on the circle, in degrees, in `[0, 180]` (defined in
/// `data`, beside the labels, so that crates without Burn use the same metric).
pub use data::circular_error_deg;

/// The bin of `value` in `[0, domain)` split into `bins` (values outside are clamped;
/// `wrap` maps angles onto the circle first).
pub fn bin_of(value: f32, domain: f32, bins: usize, wrap: bool) -> usize {
    let v = if wrap {
        value.rem_euclid(domain)
    } else {
        value
    };
    let i = (v / domain * bins as f32).floor();
    (i.max(0.0) as usize).min(bins.saturating_sub(1))
}

/// One decoded estimate.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct Decoded {
    /// Angle by the circular decoder, degrees in `[0, 360)`.
    pub alpha_deg: f32,
    /// Angle by Eq 5.1, degrees (regression: equal to `alpha_deg`).
    pub alpha_eq51_deg: f32,
    /// Radius, mm (Eq 5.1 over `[0, r_max]`, or the regression value times `r_max`).
    pub r_mm: f32,
    /// Resultant length of the angle distribution in `[0, 1]` (regression: the length of the
    /// predicted `(cos, sin)` vector, clamped to 1).
    pub confidence: f32,
}

/// Decodes a batch of predictions. `r_max_mm` is the radius domain, `threshold` the
/// probability threshold of Eq 5.1.
pub fn decode_prediction(
    prediction: crate::Prediction,
    r_max_mm: f32,
    threshold: f32,
) -> Result<Vec<Decoded>, crate::ModelError> {
    let read = |t: burn::tensor::Tensor<2>| {
        let [rows, cols] = t.dims();
        t.into_data()
            .try_to_vec::<f32>()
            .map(|v| (v, rows, cols))
            .map_err(|e| crate::ModelError::Record {
                path: std::path::PathBuf::from("<prediction>"),
                reason: format!("{e:?}"),
            })
    };
    match prediction {
        crate::Prediction::Bins {
            angle_log_probs,
            radius_log_probs,
        } => {
            let (angle, rows, n) = read(angle_log_probs.exp())?;
            let (radius, _, m) = read(radius_log_probs.exp())?;
            Ok((0..rows)
                .map(|row| {
                    decode_bins(
                        &angle[row * n..(row + 1) * n],
                        &radius[row * m..(row + 1) * m],
                        r_max_mm,
                        threshold,
                    )
                })
                .collect())
        }
        crate::Prediction::Values {
            angle_cos_sin,
            radius_norm,
        } => {
            let (angle, rows, _) = read(angle_cos_sin)?;
            let (radius, _, _) = read(radius_norm)?;
            Ok((0..rows)
                .map(|row| {
                    decode_values([angle[2 * row], angle[2 * row + 1]], radius[row], r_max_mm)
                })
                .collect())
        }
    }
}

/// Decodes one sample's bin probabilities (not log-probabilities): the angle by both
/// decoders, the radius by Eq 5.1 over `[0, r_max_mm]`, and the resultant length.
pub fn decode_bins(
    angle_probs: &[f32],
    radius_probs: &[f32],
    r_max_mm: f32,
    threshold: f32,
) -> Decoded {
    let mut a = angle_probs.to_vec();
    let (theta, confidence) = circular(&mut a, threshold);
    a.copy_from_slice(angle_probs);
    let alpha_eq51_deg = eq51(&mut a, 360.0, threshold);
    let mut r = radius_probs.to_vec();
    let r_mm = eq51(&mut r, r_max_mm, threshold);
    Decoded {
        alpha_deg: theta.to_degrees(),
        alpha_eq51_deg,
        r_mm,
        confidence,
    }
}

/// Decodes one sample of the regression baseline: `(cos α, sin α)` and `r / r_max`.
pub fn decode_values(cos_sin: [f32; 2], radius_norm: f32, r_max_mm: f32) -> Decoded {
    let [c, s] = cos_sin;
    let alpha_deg = s.atan2(c).to_degrees().rem_euclid(360.0) % 360.0;
    Decoded {
        alpha_deg,
        alpha_eq51_deg: alpha_deg,
        r_mm: (radius_norm * r_max_mm).clamp(0.0, r_max_mm),
        confidence: (c * c + s * s).sqrt().min(1.0),
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn close(a: f32, b: f32, tol: f32) -> bool {
        (a - b).abs() <= tol
    }

    #[test]
    fn eq51_one_hot_gives_the_bin_centre() {
        let mut p = vec![0.0; 16];
        p[3] = 1.0;
        // 360/16 = 22.5° bins; centre of bin 3 = 3.5 · 22.5 = 78.75°.
        assert!(close(eq51(&mut p, 360.0, 0.0), 78.75, 1e-4));
    }

    #[test]
    fn eq51_threshold_and_renormalise_by_hand() {
        // Bins of 1 mm over 4 mm; 0.05 is below the 0.1 threshold and dropped.
        let mut p = vec![0.05, 0.6, 0.35, 0.0];
        // Kept mass 0.95: (1.5 · 0.6 + 2.5 · 0.35) / 0.95 = 1.775 / 0.95.
        assert!(close(eq51(&mut p, 4.0, 0.1), 1.775 / 0.95, 1e-5));
        assert!(close(p.iter().sum::<f32>(), 1.0, 1e-6));
        assert_eq!(p[0], 0.0);
    }

    #[test]
    fn seam_split_breaks_eq51_but_not_the_circular_decoder() {
        // Half the mass in the first bin (centre 11.25°), half in the last (348.75°):
        // the true angle is 0°.
        let mut p = vec![0.0; 16];
        p[0] = 0.5;
        p[15] = 0.5;
        let eq = eq51(&mut p.clone(), 360.0, 0.0);
        assert!(close(eq, 180.0, 1e-3), "Eq 5.1 gives {eq}");
        let (angle, length) = circular(&mut p, 0.0);
        let deg = angle.to_degrees();
        assert!(circular_error_deg(deg, 0.0) < 1e-3, "circular gives {deg}");
        // |z| = cos(11.25°).
        assert!(close(length, 11.25f32.to_radians().cos(), 1e-5));
    }

    #[test]
    fn circular_uneven_split_across_the_seam() {
        // 0.75 at 348.75° and 0.25 at 11.25°: z = 0.75 e^{-j·11.25°} + 0.25 e^{j·11.25°}.
        let mut p = vec![0.0; 16];
        p[15] = 0.75;
        p[0] = 0.25;
        let t = 11.25f32.to_radians();
        let expected = (-(0.5 * t.sin()))
            .atan2(t.cos())
            .to_degrees()
            .rem_euclid(360.0);
        let deg = angle_deg(&mut p, AngleDecoder::Circular, 0.0);
        assert!(close(deg, expected, 1e-3), "{deg} vs {expected}");
        assert!(deg > 350.0 && deg < 360.0);
    }

    #[test]
    fn uniform_distribution_has_zero_confidence() {
        let mut p = vec![1.0 / 8.0; 8];
        let (angle, length) = circular(&mut p, 0.0);
        assert_eq!((angle, length), (0.0, 0.0));
        // Eq 5.1 on a uniform radius distribution gives the middle of the domain.
        let mut p = vec![0.25; 4];
        assert!(close(eq51(&mut p, 8.0, 0.0), 4.0, 1e-5));
    }

    #[test]
    fn threshold_that_removes_everything_keeps_the_distribution() {
        let mut p = vec![0.25; 4];
        threshold_renormalise(&mut p, 0.5);
        assert_eq!(p, vec![0.25; 4]);
    }

    #[test]
    fn circular_error_wraps() {
        assert!(close(circular_error_deg(359.0, 1.0), 2.0, 1e-4));
        assert!(close(circular_error_deg(10.0, 190.0), 180.0, 1e-4));
        assert!(close(circular_error_deg(-30.0, 30.0), 60.0, 1e-4));
    }

    #[test]
    fn bins_of_values() {
        assert_eq!(bin_of(0.0, 360.0, 16, true), 0);
        assert_eq!(bin_of(359.9, 360.0, 16, true), 15);
        assert_eq!(bin_of(-0.1, 360.0, 16, true), 15);
        assert_eq!(bin_of(360.0, 360.0, 16, true), 0);
        assert_eq!(bin_of(9.0, 9.0, 16, false), 15);
        assert_eq!(bin_of(-1.0, 9.0, 16, false), 0);
    }
}
