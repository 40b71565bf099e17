//! A UR e-Series robot as a [`Robot`] (feature `ur`): the `ur` crate's driver, with UR's pose
//! vectors converted to and from [`Isometry3`].

use nalgebra::{Isometry3, Translation3, UnitQuaternion, Vector3};

use crate::robot::{Robot, RobotState};
use crate::{CommandKind, SafeCommand, Wrench};

/// UR's pose vector `[x, y, z, rx, ry, rz]` (m, rotation vector in rad) of `pose`.
pub fn pose_to_vector(pose: &Isometry3<f64>) -> [f64; 6] {
    let t = pose.translation.vector;
    let r = pose.rotation.scaled_axis();
    [t.x, t.y, t.z, r.x, r.y, r.z]
}

/// The pose of UR's pose vector `[x, y, z, rx, ry, rz]`.
pub fn pose_from_vector(v: &[f64; 6]) -> Isometry3<f64> {
    Isometry3::from_parts(
        Translation3::new(v[0], v[1], v[2]),
        UnitQuaternion::from_scaled_axis(Vector3::new(v[3], v[4], v[5])),
    )
}

impl Robot for ::ur::UrRobot {
    type Error = ::ur::RobotError;

    fn read(&mut self) -> Result<RobotState, Self::Error> {
        let s = ::ur::UrRobot::read(self)?;
        Ok(RobotState {
            time_s: s.time_s,
            world_from_tip: pose_from_vector(&s.tcp_pose),
            wrench_sensor: Wrench::from_array(s.ft_raw_wrench),
        })
    }

    fn servo(&mut self, command: &SafeCommand) -> Result<(), Self::Error> {
        match command.kind() {
            CommandKind::Stop => ::ur::UrRobot::stop(self),
            _ => ::ur::UrRobot::servo(self, pose_to_vector(command.world_from_tip())),
        }
    }

    fn hold(&mut self) -> Result<(), Self::Error> {
        ::ur::UrRobot::hold(self)
    }

    fn stop(&mut self) -> Result<(), Self::Error> {
        ::ur::UrRobot::stop(self)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn pose_vectors_round_trip() {
        let pose = Isometry3::from_parts(
            Translation3::new(0.4, -0.1, 0.3),
            UnitQuaternion::from_euler_angles(0.3, -1.2, 2.0),
        );
        let back = pose_from_vector(&pose_to_vector(&pose));
        assert!((back.translation.vector - pose.translation.vector).norm() < 1e-12);
        assert!(back.rotation.angle_to(&pose.rotation) < 1e-12);
    }
}
