//! Training targets for the bin heads: one-hot, or soft labels that spread the mass over
//! neighbouring bins (a von Mises kernel on the circle for the angle, a Gaussian for the radius).

use serde::{Deserialize, Serialize};
use std::f32::consts::TAU;

/// How the bin targets are built (the `[train.labels]` table).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize, Default)]
#[serde(deny_unknown_fields)]
pub struct LabelConfig {
    /// Concentration κ of the von Mises kernel over angle-bin centres (1/rad²); `None` or 0 =
    /// one-hot. Typical: 20–100 for 16 bins.
    #[serde(default)]
    pub angle_kappa: Option<f32>,
    /// Standard deviation of the Gaussian over radius-bin centres, in bins; `None` or 0 =
    /// one-hot. Typical: 0.5–1.
    #[serde(default)]
    pub radius_sigma_bins: Option<f32>,
}

/// Writes the angle target for `alpha_deg` over `bins` bins into `out` (length `bins`).
pub fn angle_target(alpha_deg: f32, bins: usize, kappa: Option<f32>, out: &mut [f32]) {
    let alpha = alpha_deg.to_radians().rem_euclid(TAU);
    match kappa.filter(|k| *k > 0.0) {
        None => one_hot(model::decode::bin_of(alpha_deg, 360.0, bins, true), out),
        Some(kappa) => {
            // exp(κ (cos(θ_i − α) − 1)), normalised: the maximum term is 1, so no overflow.
            for (i, o) in out.iter_mut().enumerate() {
                let theta = TAU * (i as f32 + 0.5) / bins as f32;
                *o = (kappa * ((theta - alpha).cos() - 1.0)).exp();
            }
            normalise(out);
        }
    }
}

/// Writes the radius target for `r_mm` over `bins` bins of `[0, r_max_mm]` into `out`.
pub fn radius_target(
    r_mm: f32,
    r_max_mm: f32,
    bins: usize,
    sigma_bins: Option<f32>,
    out: &mut [f32],
) {
    match sigma_bins.filter(|s| *s > 0.0) {
        None => one_hot(model::decode::bin_of(r_mm, r_max_mm, bins, false), out),
        Some(sigma) => {
            let position = (r_mm / r_max_mm * bins as f32 - 0.5).clamp(0.0, bins as f32 - 1.0);
            for (i, o) in out.iter_mut().enumerate() {
                let d = (i as f32 - position) / sigma;
                *o = (-0.5 * d * d).exp();
            }
            normalise(out);
        }
    }
}

fn one_hot(index: usize, out: &mut [f32]) {
    out.iter_mut().for_each(|o| *o = 0.0);
    if let Some(o) = out.get_mut(index) {
        *o = 1.0;
    }
}

fn normalise(out: &mut [f32]) {
    let total: f32 = out.iter().sum();
    if total > 0.0 {
        out.iter_mut().for_each(|o| *o /= total);
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use model::decode::{circular, circular_error_deg, eq51};

    #[test]
    fn hard_labels_are_one_hot() {
        let mut out = vec![9.0; 16];
        angle_target(100.0, 16, None, &mut out);
        assert_eq!(out.iter().sum::<f32>(), 1.0);
        assert_eq!(out[4], 1.0); // 100 / 22.5 = 4.44
        radius_target(8.99, 9.0, 16, Some(0.0), &mut out);
        assert_eq!(out[15], 1.0);
    }

    #[test]
    fn von_mises_targets_wrap_and_decode_back() {
        let mut out = vec![0.0; 16];
        angle_target(2.0, 16, Some(30.0), &mut out);
        assert!((out.iter().sum::<f32>() - 1.0).abs() < 1e-5);
        // Mass on both sides of the seam.
        assert!(out[15] > 0.1 && out[0] > 0.1);
        let (angle, _) = circular(&mut out, 0.0);
        assert!(circular_error_deg(angle.to_degrees(), 2.0) < 0.5);
    }

    #[test]
    fn gaussian_radius_targets_decode_back() {
        let mut out = vec![0.0; 16];
        radius_target(4.0, 9.0, 16, Some(0.7), &mut out);
        assert!((out.iter().sum::<f32>() - 1.0).abs() < 1e-5);
        let r = eq51(&mut out, 9.0, 0.0);
        assert!((r - 4.0).abs() < 0.05, "{r}");
    }
}
