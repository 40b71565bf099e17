//! Vision estimates as noise around the truth, for the tuner and the in-process episodes.

use control::friction::alpha_rad;
use control::{EstimateSource, VisionEstimate};
use nalgebra::Vector2;
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use rand_distr::{Distribution, Normal};

/// The noise of a simulated estimator: how often, how late and how wrong it reports the
/// true offset. No image is rendered (that is the cell's camera port).
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct EstimateNoise {
    /// Time between frames (s). 1/30 s.
    pub period_s: f64,
    /// Capture-to-estimate latency (s). Typical 0.03 s.
    pub latency_s: f64,
    /// Standard deviation of the alpha error (rad). About 6° (Appendix D §IV-C: MAE 5.98°).
    pub alpha_noise_rad: f64,
    /// Standard deviation of the r error (mm). About 0.6 mm (`docs/SPEC.md` §9).
    pub r_noise_mm: f64,
    /// Probability that a frame gives no estimate.
    pub dropout_probability: f64,
    /// Standard deviation of an error in alpha drawn once per episode and kept for all its
    /// frames (rad): a real camera's errors are correlated over a trial (the same scene, the
    /// same mount), so they do not average out. 0 = frame-to-frame noise only.
    pub alpha_bias_rad: f64,
    /// Standard deviation of the per-episode r error (mm).
    pub r_bias_mm: f64,
}

/// Estimates of the true offset with [`EstimateNoise`]: an [`EstimateSource`] that stands
/// in for camera and network where only their error statistics matter (tuning, episodes).
#[derive(Clone, Debug)]
pub struct NoisyEstimates {
    model: EstimateNoise,
    rng: ChaCha8Rng,
    /// This episode's (alpha, r) errors.
    bias: (f64, f64),
    in_threshold_mm: Option<f64>,
    next_capture_s: f64,
    pending: Option<(f64, VisionEstimate)>,
    latest: Option<VisionEstimate>,
}

impl NoisyEstimates {
    /// Estimates with `model`'s noise, drawn from `seed`.
    pub fn new(model: EstimateNoise, seed: u64) -> Self {
        let mut rng = ChaCha8Rng::seed_from_u64(seed);
        // No draw for a zero spread, so episodes without bias keep their noise sequence.
        let mut normal = |sd: f64| {
            if sd > 0.0 {
                Normal::new(0.0, sd).map_or(0.0, |d| d.sample(&mut rng))
            } else {
                0.0
            }
        };
        let bias = (normal(model.alpha_bias_rad), normal(model.r_bias_mm));
        Self {
            model,
            rng,
            bias,
            in_threshold_mm: None,
            next_capture_s: 0.0,
            pending: None,
            latest: None,
        }
    }

    /// The same, reporting `in_threshold_mm` as the threshold of the (simulated) model.
    pub fn with_in_threshold_mm(mut self, in_threshold_mm: f64) -> Self {
        self.in_threshold_mm = Some(in_threshold_mm);
        self
    }

    /// Advances to `now_s` with the true offset of the peg from the hole (m).
    pub fn observe(&mut self, now_s: f64, true_offset_m: &Vector2<f64>) {
        if let Some((ready_s, estimate)) = self.pending
            && now_s >= ready_s
        {
            self.latest = Some(estimate);
            self.pending = None;
        }
        if now_s >= self.next_capture_s {
            self.next_capture_s += self.model.period_s;
            if self.rng.random::<f64>() >= self.model.dropout_probability {
                let alpha_noise = Normal::new(0.0, self.model.alpha_noise_rad)
                    .map_or(0.0, |d| d.sample(&mut self.rng));
                let r_noise = Normal::new(0.0, self.model.r_noise_mm)
                    .map_or(0.0, |d| d.sample(&mut self.rng));
                let alpha = (alpha_rad(true_offset_m) + self.bias.0 + alpha_noise)
                    .rem_euclid(std::f64::consts::TAU);
                let estimate = VisionEstimate {
                    stamp_s: now_s,
                    alpha_rad: alpha,
                    r_mm: (true_offset_m.norm() * 1000.0 + self.bias.1 + r_noise).max(0.0),
                    confidence: 1.0,
                };
                if let Some((_, older)) = self
                    .pending
                    .replace((now_s + self.model.latency_s, estimate))
                {
                    self.latest = Some(older);
                }
            }
        }
    }
}

impl EstimateSource for NoisyEstimates {
    fn latest(&mut self, _now_s: f64) -> Option<VisionEstimate> {
        self.latest
    }

    fn in_threshold_mm(&self) -> Option<f64> {
        self.in_threshold_mm
    }
}
