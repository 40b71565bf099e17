//! The 6-DoF impedance model `M ẍ + C ẋ + K x = F`, discretised exactly (`docs/SPEC.md` §8, Appendix D Eq 1–7).
//!
//! `x` is the deviation of the compliant from the desired trajectory, expressed in the desired
//! frame: `[p_x, p_y, p_z, o_x, o_y, o_z]` (m, m, m, rad, rad, rad; `o` is a small rotation vector).
//! M, C and K are diagonal and axisymmetric (Eq 14), so the 12-state system splits into six
//! independent 2-state systems, one per axis:
//!
//! ```text
//! A = [[0, 1], [-k/m, -c/m]],   B = [0, 1/m]ᵀ
//! A_d = e^{AΔT},                B_d = ∫₀^ΔT e^{Aτ} dτ · B    (= A⁻¹(A_d − I)B when A is invertible)
//! ```
//!
//! Both come from one exponential of the augmented matrix `[[A, B], [0, 0]]·ΔT`, whose top rows
//! are `[A_d | B_d]`; this is the zero-order-hold discretisation, and it stays correct when `A` is
//! singular (`K = 0` on an axis, where `A⁻¹` does not exist).

use serde::{Deserialize, Serialize};

use crate::ControlError;
use crate::expm::expm3;

/// One of the six axes of the deviation, in the desired frame.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash)]
pub enum Axis {
    /// Translation along x (m).
    X,
    /// Translation along y (m).
    Y,
    /// Translation along z, the insertion axis (m).
    Z,
    /// Rotation about x (rad).
    Rx,
    /// Rotation about y (rad).
    Ry,
    /// Rotation about z (rad).
    Rz,
}

impl Axis {
    /// All six axes, in state order.
    pub const ALL: [Axis; 6] = [Axis::X, Axis::Y, Axis::Z, Axis::Rx, Axis::Ry, Axis::Rz];

    /// Short name: `x`, `y`, `z`, `rx`, `ry`, `rz`.
    pub fn name(self) -> &'static str {
        match self {
            Axis::X => "x",
            Axis::Y => "y",
            Axis::Z => "z",
            Axis::Rx => "rx",
            Axis::Ry => "ry",
            Axis::Rz => "rz",
        }
    }
}

impl std::fmt::Display for Axis {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(self.name())
    }
}

/// The 12 impedance parameters of Eq 14: diag(xy, xy, z, θxy, θxy, θz) for each of M, C, K.
///
/// Typical values are those of `configs/control/classic_pih.toml` (tuned in simulation).
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct AdmittanceParams {
    /// Virtual mass along x and y (kg). Typical 1–5 kg.
    pub mass_xy_kg: f64,
    /// Virtual mass along z, the insertion axis (kg). Typical 1–5 kg.
    pub mass_z_kg: f64,
    /// Virtual inertia about x and y (kg·m²). Typical 0.01–0.1 kg·m².
    pub inertia_rxy_kg_m2: f64,
    /// Virtual inertia about z (kg·m²). Typical 0.01–0.1 kg·m².
    pub inertia_rz_kg_m2: f64,
    /// Damping along x and y (N·s/m). Typical 100–1000 N·s/m.
    pub damping_xy_n_s_per_m: f64,
    /// Damping along z (N·s/m). Typical 100–1000 N·s/m.
    pub damping_z_n_s_per_m: f64,
    /// Damping about x and y (N·m·s/rad). Typical 0.5–5 N·m·s/rad.
    pub damping_rxy_n_m_s_per_rad: f64,
    /// Damping about z (N·m·s/rad). Typical 0.5–5 N·m·s/rad.
    pub damping_rz_n_m_s_per_rad: f64,
    /// Stiffness along x and y (N/m). Typical 0–300 N/m (0 makes the lateral deviation integrate the friction force).
    pub stiffness_xy_n_per_m: f64,
    /// Stiffness along z (N/m). Typical 500–3000 N/m: sets the press force (≈ K_z × press depth).
    pub stiffness_z_n_per_m: f64,
    /// Stiffness about x and y (N·m/rad). Typical 1–20 N·m/rad.
    pub stiffness_rxy_n_m_per_rad: f64,
    /// Stiffness about z (N·m/rad). Typical 1–20 N·m/rad.
    pub stiffness_rz_n_m_per_rad: f64,
}

impl AdmittanceParams {
    /// Names of the 12 parameters, in [`AdmittanceParams::to_array`] order.
    pub const NAMES: [&'static str; 12] = [
        "mass_xy_kg",
        "mass_z_kg",
        "inertia_rxy_kg_m2",
        "inertia_rz_kg_m2",
        "damping_xy_n_s_per_m",
        "damping_z_n_s_per_m",
        "damping_rxy_n_m_s_per_rad",
        "damping_rz_n_m_s_per_rad",
        "stiffness_xy_n_per_m",
        "stiffness_z_n_per_m",
        "stiffness_rxy_n_m_per_rad",
        "stiffness_rz_n_m_per_rad",
    ];

    /// The parameters as `[M(4), C(4), K(4)]`, each as (xy, z, θxy, θz).
    pub fn to_array(&self) -> [f64; 12] {
        [
            self.mass_xy_kg,
            self.mass_z_kg,
            self.inertia_rxy_kg_m2,
            self.inertia_rz_kg_m2,
            self.damping_xy_n_s_per_m,
            self.damping_z_n_s_per_m,
            self.damping_rxy_n_m_s_per_rad,
            self.damping_rz_n_m_s_per_rad,
            self.stiffness_xy_n_per_m,
            self.stiffness_z_n_per_m,
            self.stiffness_rxy_n_m_per_rad,
            self.stiffness_rz_n_m_per_rad,
        ]
    }

    /// Inverse of [`AdmittanceParams::to_array`].
    pub fn from_array(v: [f64; 12]) -> Self {
        Self {
            mass_xy_kg: v[0],
            mass_z_kg: v[1],
            inertia_rxy_kg_m2: v[2],
            inertia_rz_kg_m2: v[3],
            damping_xy_n_s_per_m: v[4],
            damping_z_n_s_per_m: v[5],
            damping_rxy_n_m_s_per_rad: v[6],
            damping_rz_n_m_s_per_rad: v[7],
            stiffness_xy_n_per_m: v[8],
            stiffness_z_n_per_m: v[9],
            stiffness_rxy_n_m_per_rad: v[10],
            stiffness_rz_n_m_per_rad: v[11],
        }
    }

    /// (mass, damping, stiffness) of one axis, expanding the axisymmetric structure of Eq 14.
    pub fn axis(&self, axis: Axis) -> (f64, f64, f64) {
        match axis {
            Axis::X | Axis::Y => (
                self.mass_xy_kg,
                self.damping_xy_n_s_per_m,
                self.stiffness_xy_n_per_m,
            ),
            Axis::Z => (
                self.mass_z_kg,
                self.damping_z_n_s_per_m,
                self.stiffness_z_n_per_m,
            ),
            Axis::Rx | Axis::Ry => (
                self.inertia_rxy_kg_m2,
                self.damping_rxy_n_m_s_per_rad,
                self.stiffness_rxy_n_m_per_rad,
            ),
            Axis::Rz => (
                self.inertia_rz_kg_m2,
                self.damping_rz_n_m_s_per_rad,
                self.stiffness_rz_n_m_per_rad,
            ),
        }
    }
}

impl Default for AdmittanceParams {
    /// A soft, well-damped hand-picked set (the tuner's starting point).
    fn default() -> Self {
        Self {
            mass_xy_kg: 2.0,
            mass_z_kg: 2.0,
            inertia_rxy_kg_m2: 0.05,
            inertia_rz_kg_m2: 0.05,
            damping_xy_n_s_per_m: 300.0,
            damping_z_n_s_per_m: 600.0,
            damping_rxy_n_m_s_per_rad: 2.0,
            damping_rz_n_m_s_per_rad: 2.0,
            stiffness_xy_n_per_m: 50.0,
            stiffness_z_n_per_m: 1500.0,
            stiffness_rxy_n_m_per_rad: 5.0,
            stiffness_rz_n_m_per_rad: 5.0,
        }
    }
}

/// Default control period of a UR e-Series arm (s): 500 Hz.
pub const DEFAULT_PERIOD_S: f64 = 0.002;

/// Discrete model of one axis: `[x, v](k+1) = A_d [x, v](k) + B_d u(k)`.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct AxisModel {
    /// `A_d` (row-major), dimensionless / s / 1/s.
    pub a_d: [[f64; 2]; 2],
    /// `B_d`: response of `[x, v]` to a unit input held for one period.
    pub b_d: [f64; 2],
}

impl AxisModel {
    /// Exact zero-order-hold discretisation of `m ẍ + c ẋ + k x = u` over `period_s`.
    ///
    /// Validates `m > 0` and that every eigenvalue of `A_d` lies strictly inside the unit
    /// circle. The one exception is the structural eigenvalue `1` of a `k = 0` axis (a position
    /// integrator: the deviation drifts under a constant force, bounded by the safety layer's
    /// deviation box); the other eigenvalue of such an axis, `e^{-cΔT/m}`, must still be `< 1`,
    /// which rejects `c = 0` (a free mass).
    pub fn discretise(
        axis: Axis,
        mass: f64,
        damping: f64,
        stiffness: f64,
        period_s: f64,
    ) -> Result<Self, ControlError> {
        for (name, value) in [
            ("admittance mass/inertia", mass),
            ("admittance damping", damping),
            ("admittance stiffness", stiffness),
        ] {
            if !value.is_finite() {
                return Err(ControlError::InvalidParameter {
                    name,
                    value,
                    reason: "must be finite",
                });
            }
        }
        crate::error::positive("period_s", period_s)?;
        if mass <= 0.0 {
            return Err(ControlError::NonPositiveMass { axis, mass });
        }
        let aug = nalgebra::Matrix3::new(
            0.0,
            1.0,
            0.0,
            -stiffness / mass,
            -damping / mass,
            1.0 / mass,
            0.0,
            0.0,
            0.0,
        ) * period_s;
        let e = expm3(&aug);
        let model = Self {
            a_d: [[e[(0, 0)], e[(0, 1)]], [e[(1, 0)], e[(1, 1)]]],
            b_d: [e[(0, 2)], e[(1, 2)]],
        };
        let radius = model.spectral_radius(stiffness == 0.0);
        if radius.is_nan() || radius >= 1.0 {
            return Err(ControlError::UnstableAxis {
                axis,
                spectral_radius: radius,
                mass,
                damping,
                stiffness,
            });
        }
        Ok(model)
    }

    /// Eigenvalues of `A_d` as `(re1, im1, re2, im2)`.
    pub fn eigenvalues(&self) -> (f64, f64, f64, f64) {
        let [[a, b], [c, d]] = self.a_d;
        let half_trace = 0.5 * (a + d);
        let det = a * d - b * c;
        let disc = half_trace * half_trace - det;
        if disc >= 0.0 {
            let s = disc.sqrt();
            (half_trace + s, 0.0, half_trace - s, 0.0)
        } else {
            let s = (-disc).sqrt();
            (half_trace, s, half_trace, -s)
        }
    }

    /// Largest eigenvalue modulus of `A_d`; with `exclude_integrator`, the modulus of the
    /// eigenvalue other than the structural `1` of a `K = 0` axis (= trace − 1).
    pub fn spectral_radius(&self, exclude_integrator: bool) -> f64 {
        if exclude_integrator {
            return (self.a_d[0][0] + self.a_d[1][1] - 1.0).abs();
        }
        let (r1, i1, r2, i2) = self.eigenvalues();
        r1.hypot(i1).max(r2.hypot(i2))
    }
}

/// The discrete 6-DoF admittance with its state (deviation and its rate).
///
/// [`Admittance::step`] costs six 2×2 updates: the matrices are computed once, at construction.
#[derive(Clone, Debug)]
pub struct Admittance {
    params: AdmittanceParams,
    period_s: f64,
    axes: [AxisModel; 6],
    /// Per axis `[x, ẋ]`.
    state: [[f64; 2]; 6],
}

impl Admittance {
    /// Discretises and validates all six axes (see [`AxisModel::discretise`]).
    pub fn new(params: AdmittanceParams, period_s: f64) -> Result<Self, ControlError> {
        let mut axes = [AxisModel {
            a_d: [[1.0, 0.0], [0.0, 1.0]],
            b_d: [0.0, 0.0],
        }; 6];
        for (slot, axis) in axes.iter_mut().zip(Axis::ALL) {
            let (m, c, k) = params.axis(axis);
            *slot = AxisModel::discretise(axis, m, c, k, period_s)?;
        }
        Ok(Self {
            params,
            period_s,
            axes,
            state: [[0.0; 2]; 6],
        })
    }

    /// The parameters this model was built from.
    pub fn params(&self) -> &AdmittanceParams {
        &self.params
    }

    /// The control period ΔT (s).
    pub fn period_s(&self) -> f64 {
        self.period_s
    }

    /// The discrete model of one axis.
    pub fn axis_model(&self, axis: Axis) -> &AxisModel {
        &self.axes[axis as usize]
    }

    /// Advances one period under the input `q` (N and N·m, held over the period) and returns the
    /// new deviation `[p (m); o (rad)]`.
    pub fn step(&mut self, q: &[f64; 6]) -> [f64; 6] {
        let mut out = [0.0; 6];
        for ((s, m), (u, o)) in self
            .state
            .iter_mut()
            .zip(self.axes.iter())
            .zip(q.iter().zip(out.iter_mut()))
        {
            let x = m.a_d[0][0] * s[0] + m.a_d[0][1] * s[1] + m.b_d[0] * u;
            let v = m.a_d[1][0] * s[0] + m.a_d[1][1] * s[1] + m.b_d[1] * u;
            *s = [x, v];
            *o = x;
        }
        out
    }

    /// The current deviation `[p (m); o (rad)]`.
    pub fn deviation(&self) -> [f64; 6] {
        let mut out = [0.0; 6];
        for (o, s) in out.iter_mut().zip(self.state.iter()) {
            *o = s[0];
        }
        out
    }

    /// The current deviation rate `[ṗ (m/s); ȯ (rad/s)]`.
    pub fn deviation_rate(&self) -> [f64; 6] {
        let mut out = [0.0; 6];
        for (o, s) in out.iter_mut().zip(self.state.iter()) {
            *o = s[1];
        }
        out
    }

    /// Clamps the deviation of each axis to `±limit[axis]` (anti-windup: a clamped axis also
    /// loses any rate pointing further out). Returns true when any axis was clamped.
    pub fn clamp_deviation(&mut self, limit: &[f64; 6]) -> bool {
        let mut clamped = false;
        for (s, &l) in self.state.iter_mut().zip(limit.iter()) {
            if s[0] > l {
                s[0] = l;
                s[1] = s[1].min(0.0);
                clamped = true;
            } else if s[0] < -l {
                s[0] = -l;
                s[1] = s[1].max(0.0);
                clamped = true;
            }
        }
        clamped
    }

    /// Zeroes the deviation and its rate.
    pub fn reset(&mut self) {
        self.state = [[0.0; 2]; 6];
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn simulate_step(model: &AxisModel, force: f64, steps: usize) -> Vec<f64> {
        let mut s = [0.0_f64, 0.0];
        let mut out = Vec::with_capacity(steps);
        for _ in 0..steps {
            let x = model.a_d[0][0] * s[0] + model.a_d[0][1] * s[1] + model.b_d[0] * force;
            let v = model.a_d[1][0] * s[0] + model.a_d[1][1] * s[1] + model.b_d[1] * force;
            s = [x, v];
            out.push(x);
        }
        out
    }

    #[test]
    fn mass_spring_damper_step_matches_analytic_solution() {
        // Underdamped: m = 2 kg, c = 40 N·s/m, k = 2000 N/m → ω_n = 31.6 rad/s, ζ = 0.316.
        let (m, c, k, f) = (2.0_f64, 40.0, 2000.0, 5.0);
        let dt = DEFAULT_PERIOD_S;
        let model = AxisModel::discretise(Axis::Z, m, c, k, dt).unwrap();
        let wn = (k / m).sqrt();
        let zeta = c / (2.0 * (k * m).sqrt());
        let wd = wn * (1.0 - zeta * zeta).sqrt();
        let xs = simulate_step(&model, f, 1000);
        let mut max_err = 0.0_f64;
        for (i, x) in xs.iter().enumerate() {
            let t = (i + 1) as f64 * dt;
            let analytic = f / k
                * (1.0
                    - (-zeta * wn * t).exp()
                        * ((wd * t).cos() + zeta / (1.0 - zeta * zeta).sqrt() * (wd * t).sin()));
            max_err = max_err.max((x - analytic).abs());
        }
        // Exact discretisation: the samples are the continuous solution up to rounding.
        assert!(max_err < 1e-12, "max error {max_err} m");
        // And it settles at F/k.
        assert!((xs[999] - f / k).abs() < 1e-6);
    }

    #[test]
    fn overdamped_step_matches_analytic_solution() {
        // Two real poles: m = 1, c = 500, k = 1000.
        let (m, c, k, f) = (1.0_f64, 500.0, 1000.0, 2.0);
        let model = AxisModel::discretise(Axis::X, m, c, k, DEFAULT_PERIOD_S).unwrap();
        let disc = ((c / m).powi(2) - 4.0 * k / m).sqrt();
        let (p1, p2) = ((-c / m + disc) / 2.0, (-c / m - disc) / 2.0);
        let xs = simulate_step(&model, f, 2000);
        for (i, x) in xs.iter().enumerate() {
            let t = (i + 1) as f64 * DEFAULT_PERIOD_S;
            let analytic = f / k * (1.0 + (p2 * (p1 * t).exp() - p1 * (p2 * t).exp()) / (p1 - p2));
            assert!((x - analytic).abs() < 1e-12, "t = {t}: {x} vs {analytic}");
        }
    }

    #[test]
    fn zero_stiffness_axis_matches_damped_double_integrator() {
        // K = 0: m ẍ + c ẋ = F → x(t) = F/c (t − m/c (1 − e^{−ct/m})).
        let (m, c, f) = (2.0_f64, 300.0, 1.0);
        let model = AxisModel::discretise(Axis::Y, m, c, 0.0, DEFAULT_PERIOD_S).unwrap();
        let xs = simulate_step(&model, f, 3000);
        for (i, x) in xs.iter().enumerate() {
            let t = (i + 1) as f64 * DEFAULT_PERIOD_S;
            let analytic = f / c * (t - m / c * (1.0 - (-c * t / m).exp()));
            assert!((x - analytic).abs() < 1e-12, "t = {t}: {x} vs {analytic}");
        }
        // One eigenvalue at 1 (the integrator), the other e^{-cΔT/m}.
        let (r1, i1, r2, i2) = model.eigenvalues();
        assert_eq!((i1, i2), (0.0, 0.0));
        assert!((r1 - 1.0).abs() < 1e-12);
        assert!((r2 - (-c * DEFAULT_PERIOD_S / m).exp()).abs() < 1e-12);
    }

    #[test]
    fn b_d_equals_closed_form_when_a_is_invertible() {
        // B_d = A⁻¹(A_d − I)B when A is invertible (Eq 7).
        let (m, c, k, dt) = (1.5_f64, 80.0, 900.0, 0.002);
        let model = AxisModel::discretise(Axis::Rx, m, c, k, dt).unwrap();
        let a = nalgebra::Matrix2::new(0.0, 1.0, -k / m, -c / m);
        let ad = nalgebra::Matrix2::new(
            model.a_d[0][0],
            model.a_d[0][1],
            model.a_d[1][0],
            model.a_d[1][1],
        );
        let b = nalgebra::Vector2::new(0.0, 1.0 / m);
        let closed = a.try_inverse().unwrap() * (ad - nalgebra::Matrix2::identity()) * b;
        assert!((closed[0] - model.b_d[0]).abs() < 1e-15);
        assert!((closed[1] - model.b_d[1]).abs() < 1e-13);
        // And A_d matches nalgebra's own Padé exponential.
        let reference = (a * dt).exp();
        assert!((reference - ad).abs().max() < 1e-13);
    }

    #[test]
    fn unstable_parameters_are_rejected_naming_the_axis() {
        let p = AdmittanceParams {
            stiffness_z_n_per_m: -100.0,
            ..AdmittanceParams::default()
        }; // a negative spring: one real pole > 1
        match Admittance::new(p, DEFAULT_PERIOD_S) {
            Err(ControlError::UnstableAxis {
                axis,
                spectral_radius,
                ..
            }) => {
                assert_eq!(axis, Axis::Z);
                assert!(spectral_radius > 1.0);
            }
            other => panic!("expected UnstableAxis, got {other:?}"),
        }
        let p = AdmittanceParams {
            damping_rxy_n_m_s_per_rad: -1.0,
            ..AdmittanceParams::default()
        }; // negative damping: growing oscillation
        let err = Admittance::new(p, DEFAULT_PERIOD_S).unwrap_err();
        assert!(matches!(
            err,
            ControlError::UnstableAxis { axis: Axis::Rx, .. }
        ));
        assert!(err.to_string().contains("axis rx"), "{err}");
        // K = 0 and C = 0: a free mass, the second eigenvalue is 1 as well.
        let p = AdmittanceParams {
            stiffness_xy_n_per_m: 0.0,
            damping_xy_n_s_per_m: 0.0,
            ..AdmittanceParams::default()
        };
        assert!(matches!(
            Admittance::new(p, DEFAULT_PERIOD_S),
            Err(ControlError::UnstableAxis { axis: Axis::X, .. })
        ));
    }

    #[test]
    fn non_positive_mass_and_bad_period_are_rejected() {
        let p = AdmittanceParams {
            inertia_rz_kg_m2: 0.0,
            ..AdmittanceParams::default()
        };
        assert!(matches!(
            Admittance::new(p, DEFAULT_PERIOD_S),
            Err(ControlError::NonPositiveMass { axis: Axis::Rz, .. })
        ));
        assert!(matches!(
            Admittance::new(AdmittanceParams::default(), 0.0),
            Err(ControlError::InvalidParameter {
                name: "period_s",
                ..
            })
        ));
        let p = AdmittanceParams {
            mass_xy_kg: f64::NAN,
            ..AdmittanceParams::default()
        };
        assert!(Admittance::new(p, DEFAULT_PERIOD_S).is_err());
    }

    #[test]
    fn six_axis_step_uses_the_right_parameters_per_axis() {
        let p = AdmittanceParams::default();
        let mut adm = Admittance::new(p, DEFAULT_PERIOD_S).unwrap();
        let q = [1.0, -1.0, 3.0, 0.01, -0.02, 0.03];
        let mut dev = [0.0; 6];
        for _ in 0..100_000 {
            dev = adm.step(&q);
        }
        for (i, axis) in Axis::ALL.iter().enumerate() {
            let (_, _, k) = p.axis(*axis);
            assert!((dev[i] - q[i] / k).abs() < 1e-9, "axis {axis}");
        }
        assert!(adm.clamp_deviation(&[0.001; 6]));
        assert!(adm.deviation().iter().all(|d| d.abs() <= 0.001));
        adm.reset();
        assert_eq!(adm.deviation(), [0.0; 6]);
    }

    #[test]
    fn params_round_trip_through_array() {
        let p = AdmittanceParams::default();
        assert_eq!(AdmittanceParams::from_array(p.to_array()), p);
    }
}
