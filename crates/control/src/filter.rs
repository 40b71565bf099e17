//! First-order low-pass filter for the wrench.

use crate::error::positive;
use crate::{ControlError, Wrench};

/// Discrete first-order low-pass `y += a (u − y)` with `a = 1 − e^{−2π f_c ΔT}`: the exact
/// discretisation of `τ ẏ + y = u` with `τ = 1/(2π f_c)` under a held input.
///
/// The first sample seeds the state, so there is no start-up transient from zero.
#[derive(Clone, Debug)]
pub struct LowPassFilter {
    cutoff_hz: f64,
    gain: f64,
    state: [f64; 6],
    seeded: bool,
}

impl LowPassFilter {
    /// A filter with cutoff `cutoff_hz` (typical 20–50 Hz for an F/T sensor at 500 Hz) sampled
    /// every `period_s`.
    pub fn new(cutoff_hz: f64, period_s: f64) -> Result<Self, ControlError> {
        positive("cutoff_hz", cutoff_hz)?;
        positive("period_s", period_s)?;
        Ok(Self {
            cutoff_hz,
            gain: 1.0 - (-2.0 * std::f64::consts::PI * cutoff_hz * period_s).exp(),
            state: [0.0; 6],
            seeded: false,
        })
    }

    /// The cutoff frequency (Hz).
    pub fn cutoff_hz(&self) -> f64 {
        self.cutoff_hz
    }

    /// The per-sample gain `a` (dimensionless, in (0, 1)).
    pub fn gain(&self) -> f64 {
        self.gain
    }

    /// Filters one sample.
    pub fn apply(&mut self, input: &Wrench) -> Wrench {
        let u = input.to_array();
        if !self.seeded {
            self.state = u;
            self.seeded = true;
        } else {
            for (s, x) in self.state.iter_mut().zip(u) {
                *s += self.gain * (x - *s);
            }
        }
        Wrench::from_array(self.state)
    }

    /// Forgets the state; the next sample seeds it again.
    pub fn reset(&mut self) {
        self.seeded = false;
        self.state = [0.0; 6];
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn step_response_is_first_order_with_the_right_time_constant() {
        let (fc, dt) = (10.0, 0.002);
        let mut f = LowPassFilter::new(fc, dt).unwrap();
        f.apply(&Wrench::ZERO);
        let tau = 1.0 / (2.0 * std::f64::consts::PI * fc);
        let step = Wrench::from_array([1.0, 0.0, -2.0, 0.0, 0.0, 0.5]);
        let mut y = Wrench::ZERO;
        for k in 1..=200 {
            y = f.apply(&step);
            let t = k as f64 * dt;
            let expected = 1.0 - (-t / tau).exp();
            assert!((y.force_n.x - expected).abs() < 1e-12);
            assert!((y.force_n.z + 2.0 * expected).abs() < 1e-12);
        }
        assert!((y.torque_nm.z - 0.5).abs() < 1e-6);
    }

    #[test]
    fn first_sample_seeds_and_reset_forgets() {
        let mut f = LowPassFilter::new(30.0, 0.002).unwrap();
        let w = Wrench::from_array([3.0, 2.0, 1.0, 0.1, 0.2, 0.3]);
        assert_eq!(f.apply(&w), w);
        f.reset();
        let w2 = Wrench::from_array([-1.0; 6]);
        assert_eq!(f.apply(&w2), w2);
    }

    #[test]
    fn rejects_bad_cutoff() {
        assert!(LowPassFilter::new(0.0, 0.002).is_err());
        assert!(LowPassFilter::new(f64::INFINITY, 0.002).is_err());
    }
}
