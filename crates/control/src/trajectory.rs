//! Desired trajectory (minimum jerk, Appendix D §III-A) and the compliant pose built on it.

use nalgebra::{Isometry3, Translation3, UnitQuaternion, Vector3};

use crate::ControlError;

/// Minimum-jerk time scaling `s(τ) = 10τ³ − 15τ⁴ + 6τ⁵` on `τ ∈ [0, 1]` (clamped outside),
/// with its first and second derivatives with respect to `τ`.
pub fn min_jerk_scaling(tau: f64) -> (f64, f64, f64) {
    if tau <= 0.0 {
        return (0.0, 0.0, 0.0);
    }
    if tau >= 1.0 {
        return (1.0, 0.0, 0.0);
    }
    let t2 = tau * tau;
    let t3 = t2 * tau;
    let s = t3 * (10.0 - 15.0 * tau + 6.0 * t2);
    let ds = 30.0 * t2 * (1.0 - 2.0 * tau + t2);
    let dds = 60.0 * tau * (1.0 - 3.0 * tau + 2.0 * t2);
    (s, ds, dds)
}

/// A minimum-jerk move of a frame from `start` to `goal` in `duration_s`: position along the
/// straight line, orientation about the fixed axis of `start⁻¹·goal` (slerp), both with the
/// minimum-jerk scaling, so position, velocity and acceleration are continuous and the velocity
/// and acceleration are zero at both ends.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct MinJerk {
    start: Isometry3<f64>,
    goal: Isometry3<f64>,
    duration_s: f64,
    /// Rotation vector of `start⁻¹·goal`, in the start frame (rad).
    rotation_vector_start: Vector3<f64>,
}

impl MinJerk {
    /// A move from `start` to `goal` over `duration_s` (≥ 0; 0 jumps to the goal).
    pub fn new(
        start: Isometry3<f64>,
        goal: Isometry3<f64>,
        duration_s: f64,
    ) -> Result<Self, ControlError> {
        crate::error::non_negative("duration_s", duration_s)?;
        if !(is_finite_pose(&start) && is_finite_pose(&goal)) {
            return Err(ControlError::NonFinite {
                what: "trajectory start or goal pose",
            });
        }
        Ok(Self {
            start,
            goal,
            duration_s,
            rotation_vector_start: (start.rotation.inverse() * goal.rotation).scaled_axis(),
        })
    }

    /// A trajectory that stays at `pose`.
    pub fn hold(pose: Isometry3<f64>) -> Self {
        Self {
            start: pose,
            goal: pose,
            duration_s: 0.0,
            rotation_vector_start: Vector3::zeros(),
        }
    }

    /// The start pose.
    pub fn start(&self) -> &Isometry3<f64> {
        &self.start
    }

    /// The goal pose.
    pub fn goal(&self) -> &Isometry3<f64> {
        &self.goal
    }

    /// The duration (s).
    pub fn duration_s(&self) -> f64 {
        self.duration_s
    }

    fn scaling(&self, t_s: f64) -> (f64, f64, f64) {
        if self.duration_s <= 0.0 {
            return (1.0, 0.0, 0.0);
        }
        let (s, ds, dds) = min_jerk_scaling(t_s / self.duration_s);
        (
            s,
            ds / self.duration_s,
            dds / (self.duration_s * self.duration_s),
        )
    }

    /// The pose at `t_s` seconds after the start (clamped to `[0, duration]`).
    pub fn pose_at(&self, t_s: f64) -> Isometry3<f64> {
        let (s, _, _) = self.scaling(t_s);
        let p = self.start.translation.vector
            + (self.goal.translation.vector - self.start.translation.vector) * s;
        let r =
            self.start.rotation * UnitQuaternion::from_scaled_axis(self.rotation_vector_start * s);
        Isometry3::from_parts(Translation3::from(p), r)
    }

    /// Linear (m/s) and angular (rad/s) velocity at `t_s`, both in the world frame.
    pub fn velocity_at(&self, t_s: f64) -> (Vector3<f64>, Vector3<f64>) {
        let (_, ds, _) = self.scaling(t_s);
        (
            (self.goal.translation.vector - self.start.translation.vector) * ds,
            self.start.rotation * self.rotation_vector_start * ds,
        )
    }

    /// Linear (m/s²) and angular (rad/s²) acceleration at `t_s`, both in the world frame.
    pub fn acceleration_at(&self, t_s: f64) -> (Vector3<f64>, Vector3<f64>) {
        let (_, _, dds) = self.scaling(t_s);
        (
            (self.goal.translation.vector - self.start.translation.vector) * dds,
            self.start.rotation * self.rotation_vector_start * dds,
        )
    }
}

/// The compliant pose `desired ⊕ deviation`: the deviation `[p (m); o (rad)]` is expressed in the
/// desired frame, `o` as a small rotation vector (Appendix D §III-A).
pub fn compliant_pose(desired: &Isometry3<f64>, deviation: &[f64; 6]) -> Isometry3<f64> {
    let p = Vector3::new(deviation[0], deviation[1], deviation[2]);
    let o = Vector3::new(deviation[3], deviation[4], deviation[5]);
    Isometry3::from_parts(
        Translation3::from(desired.translation.vector + desired.rotation * p),
        desired.rotation * UnitQuaternion::from_scaled_axis(o),
    )
}

/// Inverse of [`compliant_pose`]: the deviation of `compliant` from `desired`, in the desired frame.
pub fn deviation_between(desired: &Isometry3<f64>, compliant: &Isometry3<f64>) -> [f64; 6] {
    let p = desired
        .rotation
        .inverse_transform_vector(&(compliant.translation.vector - desired.translation.vector));
    let o = (desired.rotation.inverse() * compliant.rotation).scaled_axis();
    [p.x, p.y, p.z, o.x, o.y, o.z]
}

/// True when translation and rotation are all finite.
pub fn is_finite_pose(pose: &Isometry3<f64>) -> bool {
    pose.translation
        .vector
        .iter()
        .chain(pose.rotation.coords.iter())
        .all(|v| v.is_finite())
}

#[cfg(test)]
mod tests {
    use super::*;

    fn poses() -> (Isometry3<f64>, Isometry3<f64>) {
        let a = Isometry3::from_parts(
            Translation3::new(0.4, -0.1, 0.3),
            UnitQuaternion::from_euler_angles(0.1, 0.2, -0.3),
        );
        let b = Isometry3::from_parts(
            Translation3::new(0.5, 0.05, 0.2),
            UnitQuaternion::from_euler_angles(-0.2, 0.4, 0.5),
        );
        (a, b)
    }

    #[test]
    fn scaling_boundary_conditions() {
        assert_eq!(min_jerk_scaling(0.0), (0.0, 0.0, 0.0));
        assert_eq!(min_jerk_scaling(1.0), (1.0, 0.0, 0.0));
        // The polynomial itself also meets them at the ends (not just the clamp).
        let eps = 1e-6;
        let (s0, ds0, dds0) = min_jerk_scaling(eps);
        assert!(s0 < 1e-16 && ds0 < 1e-10 && dds0 < 1e-4);
        let (s1, ds1, dds1) = min_jerk_scaling(1.0 - eps);
        assert!((1.0 - s1) < 1e-16 && ds1 < 1e-10 && dds1.abs() < 1e-4);
        // Peak speed 1.875 at mid-way, s(½) = ½.
        let (sh, dsh, ddsh) = min_jerk_scaling(0.5);
        assert!((sh - 0.5).abs() < 1e-15 && (dsh - 1.875).abs() < 1e-12 && ddsh.abs() < 1e-12);
    }

    #[test]
    fn scaling_derivatives_match_finite_differences() {
        let h = 1e-6;
        for tau in [0.1, 0.3, 0.5, 0.77, 0.9] {
            let (s_m, ds_m, _) = min_jerk_scaling(tau - h);
            let (s_p, ds_p, _) = min_jerk_scaling(tau + h);
            let (_, ds, dds) = min_jerk_scaling(tau);
            assert!(((s_p - s_m) / (2.0 * h) - ds).abs() < 1e-6);
            assert!(((ds_p - ds_m) / (2.0 * h) - dds).abs() < 1e-5);
        }
    }

    #[test]
    fn min_jerk_pose_velocity_acceleration_at_both_ends() {
        let (a, b) = poses();
        let traj = MinJerk::new(a, b, 2.0).unwrap();
        let p0 = traj.pose_at(0.0);
        let p1 = traj.pose_at(2.0);
        assert!((p0.translation.vector - a.translation.vector).norm() < 1e-15);
        assert!(p0.rotation.angle_to(&a.rotation) < 1e-12);
        assert!((p1.translation.vector - b.translation.vector).norm() < 1e-15);
        assert!(p1.rotation.angle_to(&b.rotation) < 1e-12);
        for t in [0.0, 2.0] {
            let (v, w) = traj.velocity_at(t);
            let (acc, alpha) = traj.acceleration_at(t);
            assert!(v.norm() < 1e-15 && w.norm() < 1e-15, "velocity at {t}");
            assert!(
                acc.norm() < 1e-15 && alpha.norm() < 1e-15,
                "acceleration at {t}"
            );
        }
        // Beyond the end it holds the goal.
        assert!((traj.pose_at(5.0).translation.vector - b.translation.vector).norm() < 1e-15);
    }

    #[test]
    fn min_jerk_velocity_matches_finite_difference_of_pose() {
        let (a, b) = poses();
        let traj = MinJerk::new(a, b, 1.5).unwrap();
        let h = 1e-6;
        for t in [0.2, 0.75, 1.1] {
            let (v, w) = traj.velocity_at(t);
            let (pm, pp) = (traj.pose_at(t - h), traj.pose_at(t + h));
            let v_fd = (pp.translation.vector - pm.translation.vector) / (2.0 * h);
            let w_fd = (pp.rotation * pm.rotation.inverse()).scaled_axis() / (2.0 * h);
            assert!((v - v_fd).norm() < 1e-7);
            assert!((w - w_fd).norm() < 1e-6);
            let (acc, _) = traj.acceleration_at(t);
            let (vm, _) = traj.velocity_at(t - h);
            let (vp, _) = traj.velocity_at(t + h);
            assert!((acc - (vp - vm) / (2.0 * h)).norm() < 1e-6);
        }
    }

    #[test]
    fn compliant_pose_adds_the_deviation_in_the_desired_frame() {
        let (desired, _) = poses();
        let dev = [0.001, -0.002, 0.003, 0.01, -0.02, 0.005];
        let c = compliant_pose(&desired, &dev);
        let back = deviation_between(&desired, &c);
        for (x, y) in dev.iter().zip(back.iter()) {
            assert!((x - y).abs() < 1e-14);
        }
        // A pure +x deviation moves along the desired frame's x axis.
        let c = compliant_pose(&desired, &[0.01, 0.0, 0.0, 0.0, 0.0, 0.0]);
        let moved = c.translation.vector - desired.translation.vector;
        assert!((moved - desired.rotation * Vector3::new(0.01, 0.0, 0.0)).norm() < 1e-15);
    }

    #[test]
    fn rejects_bad_duration_and_poses() {
        let (a, b) = poses();
        assert!(MinJerk::new(a, b, -1.0).is_err());
        let mut bad = b;
        bad.translation.vector.x = f64::NAN;
        assert!(MinJerk::new(a, bad, 1.0).is_err());
        // Zero duration jumps straight to the goal.
        let j = MinJerk::new(a, b, 0.0).unwrap();
        assert!((j.pose_at(0.0).translation.vector - b.translation.vector).norm() < 1e-15);
    }
}
