//! Vision estimates, as the controller sees them. Any estimator (or none) can feed the loop.

/// One estimate of the peg's position relative to the hole (`docs/SPEC.md` §1), from a camera frame.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct VisionEstimate {
    /// Capture time of the frame the estimate comes from (s, same clock as the control ticks).
    pub stamp_s: f64,
    /// Angle of the vector from the hole centre to the peg tip centre (rad, [`frames`]'
    /// convention: insertion frame, from +x toward +y, in `[0, 2π)`).
    pub alpha_rad: f64,
    /// Radial distance between the centres (mm).
    pub r_mm: f64,
    /// The estimator's confidence in its *angle*, in `[0, 1]`. Below the configured minimum
    /// the estimate does not steer (its direction is not used), but its `r` still counts for
    /// the in/out gate.
    pub confidence: f64,
}

impl VisionEstimate {
    /// True when every field is finite.
    pub fn is_finite(&self) -> bool {
        self.stamp_s.is_finite()
            && self.alpha_rad.is_finite()
            && self.r_mm.is_finite()
            && self.confidence.is_finite()
    }
}

/// Something that provides the latest vision estimate: a network running on camera frames, a
/// replay, a simulated camera. Called once per control tick, so implementations must be cheap
/// (return the latest result of an estimator running elsewhere).
pub trait EstimateSource {
    /// The most recent estimate available at `now_s`, if any. Returning the same estimate on
    /// several ticks is expected; the controller de-duplicates by `stamp_s` and ignores
    /// estimates older than its staleness limit.
    fn latest(&mut self, now_s: f64) -> Option<VisionEstimate>;

    /// The in/out threshold on r (mm) of the model behind the estimates (its run's task
    /// threshold), used when the controller's config sets none. `None`: not known.
    fn in_threshold_mm(&self) -> Option<f64> {
        None
    }
}

/// The source for a loop without a camera: never has an estimate (virtual friction only).
#[derive(Clone, Copy, Debug, Default)]
pub struct NoVision;

impl EstimateSource for NoVision {
    fn latest(&mut self, _now_s: f64) -> Option<VisionEstimate> {
        None
    }
}
