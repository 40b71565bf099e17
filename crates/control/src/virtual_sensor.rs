//! The virtual F/T sensor of Appendix D §III-B (Eq 12), with gravity/payload and bias compensation.
//!
//! The virtual sensor sits at the centre of the peg's tip face with its z-axis along the insertion
//! direction: the *tip frame*. Its pose in the real sensor's frame, `sensor_from_tip`, is a
//! calibrated parameter. With `P_S` the sensor origin and `P_V` the tip origin (both in the sensor
//! frame, so `P_S = 0` and `P_V` = translation of `sensor_from_tip`):
//!
//! ```text
//! F_V = F_S,    T_V = (P_S − P_V) × F_S + T_S          (Eq 12, in the sensor frame)
//! ```
//!
//! and the result is re-expressed in the tip frame. Before Eq 12 the raw reading is compensated:
//! `W = W_raw − bias − W_gravity(payload, orientation)`.

use nalgebra::{Isometry3, Rotation3, UnitQuaternion, Vector3};

use crate::{ControlError, Wrench};

/// Calibration of the virtual sensor and of the payload carried by the real sensor.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct VirtualSensorCalibration {
    /// Pose of the tip frame (virtual sensor) in the real sensor's frame.
    pub sensor_from_tip: Isometry3<f64>,
    /// Mass hanging on the sensor: gripper + peg (kg). Typical 0.5–1.5 kg for a UR5e gripper.
    pub payload_mass_kg: f64,
    /// Centre of mass of the payload in the sensor frame (m).
    pub payload_com_in_sensor_m: Vector3<f64>,
    /// Gravity in the world frame (m/s²), e.g. `[0, 0, −9.81]`.
    pub gravity_world_m_per_s2: Vector3<f64>,
}

/// Turns raw sensor readings into the compensated wrench at the peg tip (tip frame).
#[derive(Clone, Debug)]
pub struct VirtualSensor {
    calibration: VirtualSensorCalibration,
    tip_from_sensor_rotation: Rotation3<f64>,
    bias: Wrench,
}

impl VirtualSensor {
    /// Builds the sensor model; the bias starts at zero (see [`VirtualSensor::zero_bias`]).
    pub fn new(calibration: VirtualSensorCalibration) -> Result<Self, ControlError> {
        let finite = calibration
            .sensor_from_tip
            .translation
            .vector
            .iter()
            .chain(calibration.sensor_from_tip.rotation.coords.iter())
            .chain(calibration.payload_com_in_sensor_m.iter())
            .chain(calibration.gravity_world_m_per_s2.iter())
            .all(|v| v.is_finite());
        if !finite {
            return Err(ControlError::NonFinite {
                what: "virtual sensor calibration",
            });
        }
        crate::error::non_negative("payload_mass_kg", calibration.payload_mass_kg)?;
        Ok(Self {
            tip_from_sensor_rotation: calibration
                .sensor_from_tip
                .rotation
                .inverse()
                .to_rotation_matrix(),
            calibration,
            bias: Wrench::ZERO,
        })
    }

    /// The calibration in use.
    pub fn calibration(&self) -> &VirtualSensorCalibration {
        &self.calibration
    }

    /// The current bias (sensor frame).
    pub fn bias(&self) -> &Wrench {
        &self.bias
    }

    /// Wrench of the payload's weight in the sensor frame, for the sensor orientation
    /// `world_from_sensor`.
    pub fn gravity_wrench(&self, world_from_sensor: &UnitQuaternion<f64>) -> Wrench {
        let c = &self.calibration;
        let force_n = world_from_sensor.inverse_transform_vector(&c.gravity_world_m_per_s2)
            * c.payload_mass_kg;
        Wrench::new(force_n, c.payload_com_in_sensor_m.cross(&force_n))
    }

    /// Records the current reading as the bias. Call with no contact, e.g. at the start pose:
    /// the payload's weight at this orientation is modelled, so only the offset is stored.
    pub fn zero_bias(&mut self, raw: &Wrench, world_from_sensor: &UnitQuaternion<f64>) {
        self.bias = *raw - self.gravity_wrench(world_from_sensor);
    }

    /// Raw reading minus bias and payload weight (sensor frame).
    pub fn compensate(&self, raw: &Wrench, world_from_sensor: &UnitQuaternion<f64>) -> Wrench {
        *raw - self.bias - self.gravity_wrench(world_from_sensor)
    }

    /// Eq 12: moves a compensated sensor-frame wrench to the virtual sensor and expresses it in
    /// the tip frame.
    pub fn to_tip(&self, sensor: &Wrench) -> Wrench {
        let p_v = self.calibration.sensor_from_tip.translation.vector;
        // (P_S − P_V) × F_S + T_S with P_S = 0.
        let torque_sensor_frame = (-p_v).cross(&sensor.force_n) + sensor.torque_nm;
        Wrench::new(
            self.tip_from_sensor_rotation * sensor.force_n,
            self.tip_from_sensor_rotation * torque_sensor_frame,
        )
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use nalgebra::Translation3;

    fn calibration(sensor_from_tip: Isometry3<f64>) -> VirtualSensorCalibration {
        VirtualSensorCalibration {
            sensor_from_tip,
            payload_mass_kg: 0.0,
            payload_com_in_sensor_m: Vector3::zeros(),
            gravity_world_m_per_s2: Vector3::new(0.0, 0.0, -9.81),
        }
    }

    #[test]
    fn eq12_co_aligned_sensor_hand_built() {
        // Tip 0.15 m along the sensor's z. A 10 N push along −z applied 3 mm off-axis at +x of the
        // tip: the real sensor reads T_S = p × F with p = (0.003, 0, 0.15).
        let tip = Translation3::new(0.0, 0.0, 0.15);
        let vs = VirtualSensor::new(calibration(Isometry3::from_parts(
            tip,
            UnitQuaternion::identity(),
        )))
        .unwrap();
        let f = Vector3::new(0.0, 0.0, -10.0);
        let p_ext = Vector3::new(0.003, 0.0, 0.15);
        let sensor = Wrench::new(f, p_ext.cross(&f));
        let v = vs.to_tip(&sensor);
        assert_eq!(v.force_n, f);
        // At the tip only the 3 mm lever remains: T = (0.003,0,0) × (0,0,−10) = (0, 0.03, 0).
        assert!((v.torque_nm - Vector3::new(0.0, 0.03, 0.0)).norm() < 1e-12);
    }

    #[test]
    fn eq12_perpendicular_sensor_with_lateral_force() {
        // The article's horizontal case: the insertion axis (tip z) is the sensor's +x.
        // sensor_from_tip rotates tip z onto sensor x: a +90° rotation about sensor y.
        let rot = UnitQuaternion::from_axis_angle(&Vector3::y_axis(), std::f64::consts::FRAC_PI_2);
        let p_v = Vector3::new(0.12, 0.0, 0.05);
        let vs = VirtualSensor::new(calibration(Isometry3::from_parts(p_v.into(), rot))).unwrap();
        // External force at a point 2 mm from the tip centre (along tip +y), plus a pure torque.
        let f_tip = Vector3::new(1.0, -0.5, -8.0);
        let t_ext_tip = Vector3::new(0.0, 0.0, 0.01);
        let r_tip = Vector3::new(0.0, 0.002, 0.0);
        let f_s = rot * f_tip;
        let p_ext_s = p_v + rot * r_tip;
        let sensor = Wrench::new(f_s, p_ext_s.cross(&f_s) + rot * t_ext_tip);
        let v = vs.to_tip(&sensor);
        assert!((v.force_n - f_tip).norm() < 1e-12);
        assert!((v.torque_nm - (r_tip.cross(&f_tip) + t_ext_tip)).norm() < 1e-12);
    }

    #[test]
    fn gravity_and_bias_compensation() {
        let mut cal = calibration(Isometry3::identity());
        cal.payload_mass_kg = 1.2;
        cal.payload_com_in_sensor_m = Vector3::new(0.0, 0.01, 0.06);
        let mut vs = VirtualSensor::new(cal).unwrap();
        let offset = Wrench::from_array([0.7, -0.3, 2.0, 0.01, 0.02, -0.03]);
        // Reading at orientation A: payload weight + offset. Zero the bias there.
        let a = UnitQuaternion::from_euler_angles(0.3, -0.2, 1.0);
        let raw_a = vs.gravity_wrench(&a) + offset;
        vs.zero_bias(&raw_a, &a);
        assert!((vs.bias().force_n - offset.force_n).norm() < 1e-12);
        // At a very different orientation B with no contact, the compensated wrench is zero.
        let b = UnitQuaternion::from_euler_angles(-1.2, 0.7, -2.0);
        let raw_b = vs.gravity_wrench(&b) + offset;
        let c = vs.compensate(&raw_b, &b);
        assert!(c.force_n.norm() < 1e-12 && c.torque_nm.norm() < 1e-12);
        // The weight itself is m·g in the sensor frame: hanging straight (identity) → −z.
        let g = vs.gravity_wrench(&UnitQuaternion::identity());
        assert!((g.force_n - Vector3::new(0.0, 0.0, -1.2 * 9.81)).norm() < 1e-12);
        assert!((g.torque_nm - Vector3::new(0.01 * -1.2 * 9.81, 0.0, 0.0)).norm() < 1e-12);
    }

    #[test]
    fn rejects_non_finite_calibration() {
        let mut cal = calibration(Isometry3::identity());
        cal.payload_com_in_sensor_m.x = f64::NAN;
        assert!(VirtualSensor::new(cal).is_err());
        let mut cal = calibration(Isometry3::identity());
        cal.payload_mass_kg = -1.0;
        assert!(VirtualSensor::new(cal).is_err());
    }
}
