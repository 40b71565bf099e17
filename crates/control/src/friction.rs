//! Virtual friction (Appendix D §III-C, Eq 13) and visual friction (§III-F, `docs/SPEC.md` §7).
//!
//! The alpha convention is [`frames`]'s (`docs/SPEC.md` §1): `alpha` is the angle of the vector
//! from the hole centre to the peg tip centre in the insertion frame (z into the hole), from +x
//! toward +y, in `[0, 2π)`; the visual friction force `F̂ = −[cos alpha, sin alpha]` is the unit
//! vector from the peg toward the hole.
//!
//! Both friction forces are unit directions; the controller scales them by
//! [`FrictionConfig::gain_n`] before they enter the admittance model in place of the measured
//! lateral forces.

use nalgebra::Vector2;

use crate::Wrench;

/// Gains and dead-bands of the friction forces.
#[derive(Clone, Copy, Debug, PartialEq, serde::Serialize, serde::Deserialize)]
#[serde(deny_unknown_fields)]
pub struct FrictionConfig {
    /// Magnitude of the friction force fed to the x-y admittance (N). Typical 1 N (the
    /// article's unit vector).
    pub gain_n: f64,
    /// Dead-band on the axial force: below this `|F_Vz|` (N) the lever `R` of Eq 13 is
    /// undefined and the virtual friction is zero. Typical 0.5–1 N (a few times the sensor noise).
    pub min_axial_force_n: f64,
    /// Dead-band on the lever: below this `|R|` (m) its direction is noise and the virtual
    /// friction is zero. Typical 0.2 mm.
    pub min_lever_m: f64,
}

impl Default for FrictionConfig {
    fn default() -> Self {
        Self {
            gain_n: 1.0,
            min_axial_force_n: 0.8,
            min_lever_m: 0.0002,
        }
    }
}

pub use frames::alpha_rad;

/// The visual friction direction `−[cos alpha, sin alpha]`: unit, from the peg toward the hole
/// ([`frames::toward_hole`]).
pub fn visual_friction(alpha_rad: f64) -> Vector2<f64> {
    frames::toward_hole(alpha_rad)
}

/// The lever `R = [−T_Vy/F_Vz, T_Vx/F_Vz]` of Eq 13 (m): where, relative to the tip centre, the
/// equivalent axial reaction force acts. `None` inside the axial-force dead-band.
pub fn contact_lever_m(tip: &Wrench, config: &FrictionConfig) -> Option<Vector2<f64>> {
    let fz = tip.force_n.z;
    if !fz.is_finite() || fz.abs() < config.min_axial_force_n {
        return None;
    }
    Some(Vector2::new(-tip.torque_nm.y / fz, tip.torque_nm.x / fz))
}

/// The virtual friction direction `F̂ = −R/|R|` of Eq 13 (unit, tip frame x-y), or `None` inside
/// either dead-band.
pub fn virtual_friction(tip: &Wrench, config: &FrictionConfig) -> Option<Vector2<f64>> {
    let r = contact_lever_m(tip, config)?;
    let n = r.norm();
    if !n.is_finite() || n < config.min_lever_m {
        return None;
    }
    Some(-r / n)
}

#[cfg(test)]
mod tests {
    use super::*;
    use nalgebra::Vector3;

    /// The wrench at the tip of an axial reaction `fz` acting at `lever` from the tip centre.
    fn contact_at(angle_rad: f64, lever_m: f64, fz: f64) -> Wrench {
        let r = Vector3::new(lever_m * angle_rad.cos(), lever_m * angle_rad.sin(), 0.0);
        let f = Vector3::new(0.0, 0.0, fz);
        Wrench::new(f, r.cross(&f))
    }

    #[test]
    fn eq13_direction_for_contacts_around_the_circle() {
        let cfg = FrictionConfig::default();
        for deg in [0.0_f64, 90.0, 180.0, 270.0, 359.9] {
            let a = deg.to_radians();
            // The plate pushes back (F_z < 0) at the contact side, opposite the hole.
            let w = contact_at(a, 0.003, -6.0);
            let r = contact_lever_m(&w, &cfg).unwrap();
            assert!(
                (r - Vector2::new(0.003 * a.cos(), 0.003 * a.sin())).norm() < 1e-12,
                "{deg}°"
            );
            let f = virtual_friction(&w, &cfg).unwrap();
            let expected = Vector2::new(-a.cos(), -a.sin());
            assert!(
                (f - expected).norm() < 1e-12,
                "{deg}°: {f:?} vs {expected:?}"
            );
            assert!((f.norm() - 1.0).abs() < 1e-12);
            // R is a lever, independent of the sign of F_z.
            let f_pull = virtual_friction(&contact_at(a, 0.003, 6.0), &cfg).unwrap();
            assert!((f_pull - expected).norm() < 1e-12);
        }
    }

    #[test]
    fn eq13_near_the_seam_is_continuous() {
        let cfg = FrictionConfig::default();
        let just_below =
            virtual_friction(&contact_at(359.99_f64.to_radians(), 0.002, -5.0), &cfg).unwrap();
        let just_above =
            virtual_friction(&contact_at(0.01_f64.to_radians(), 0.002, -5.0), &cfg).unwrap();
        assert!((just_below - just_above).norm() < 1e-3);
        assert!((just_below - Vector2::new(-1.0, 0.0)).norm() < 1e-3);
    }

    #[test]
    fn dead_bands_silence_the_virtual_friction() {
        let cfg = FrictionConfig::default();
        // Too little axial force to define R.
        assert!(virtual_friction(&contact_at(1.0, 0.003, -0.5), &cfg).is_none());
        // Centred contact: |R| below the lever dead-band.
        assert!(virtual_friction(&contact_at(1.0, 0.0001, -5.0), &cfg).is_none());
        // NaN never passes.
        let mut w = contact_at(1.0, 0.003, -5.0);
        w.force_n.z = f64::NAN;
        assert!(virtual_friction(&w, &cfg).is_none());
    }

    #[test]
    fn alpha_convention_and_visual_friction_point_at_the_hole() {
        for deg in [0.0_f64, 30.0, 90.0, 135.0, 180.0, 270.0, 359.0] {
            let a = deg.to_radians();
            let peg = Vector2::new(2.0 * a.cos(), 2.0 * a.sin()); // hole at the origin
            assert!((alpha_rad(&peg) - a).abs() < 1e-12);
            let f = visual_friction(alpha_rad(&peg));
            // Unit vector along hole − peg.
            assert!((f - (-peg / peg.norm())).norm() < 1e-12);
        }
        assert!(alpha_rad(&Vector2::new(1.0, -1e-9)) < std::f64::consts::TAU);
        assert!(alpha_rad(&Vector2::new(1.0, -1e-9)) > std::f64::consts::TAU - 1e-6);
    }
}
