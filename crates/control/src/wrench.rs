//! A force/torque pair.

use nalgebra::{Rotation3, Vector3};

/// A wrench: force (N) and torque (N·m) expressed in one frame, about that frame's origin.
///
/// Sign convention used throughout the crate: the wrench **exerted by the environment on the
/// tool**. Pressing the peg onto a plate along the tool's +z therefore reads `force_n.z < 0`.
#[derive(Clone, Copy, Debug, Default, PartialEq)]
pub struct Wrench {
    /// Force (N).
    pub force_n: Vector3<f64>,
    /// Torque about the frame origin (N·m).
    pub torque_nm: Vector3<f64>,
}

impl Wrench {
    /// The zero wrench.
    pub const ZERO: Wrench = Wrench {
        force_n: Vector3::new(0.0, 0.0, 0.0),
        torque_nm: Vector3::new(0.0, 0.0, 0.0),
    };

    /// Builds a wrench from its two parts.
    pub fn new(force_n: Vector3<f64>, torque_nm: Vector3<f64>) -> Self {
        Self { force_n, torque_nm }
    }

    /// Builds a wrench from `[fx, fy, fz, tx, ty, tz]`.
    pub fn from_array(v: [f64; 6]) -> Self {
        Self {
            force_n: Vector3::new(v[0], v[1], v[2]),
            torque_nm: Vector3::new(v[3], v[4], v[5]),
        }
    }

    /// `[fx, fy, fz, tx, ty, tz]`.
    pub fn to_array(&self) -> [f64; 6] {
        [
            self.force_n.x,
            self.force_n.y,
            self.force_n.z,
            self.torque_nm.x,
            self.torque_nm.y,
            self.torque_nm.z,
        ]
    }

    /// True when all six components are finite.
    pub fn is_finite(&self) -> bool {
        self.force_n
            .iter()
            .chain(self.torque_nm.iter())
            .all(|v| v.is_finite())
    }

    /// The same wrench with both vectors re-expressed by `b_from_a` (origin unchanged).
    pub fn rotated(&self, b_from_a: &Rotation3<f64>) -> Self {
        Self {
            force_n: b_from_a * self.force_n,
            torque_nm: b_from_a * self.torque_nm,
        }
    }
}

impl std::ops::Sub for Wrench {
    type Output = Wrench;
    fn sub(self, rhs: Wrench) -> Wrench {
        Wrench {
            force_n: self.force_n - rhs.force_n,
            torque_nm: self.torque_nm - rhs.torque_nm,
        }
    }
}

impl std::ops::Add for Wrench {
    type Output = Wrench;
    fn add(self, rhs: Wrench) -> Wrench {
        Wrench {
            force_n: self.force_n + rhs.force_n,
            torque_nm: self.torque_nm + rhs.torque_nm,
        }
    }
}
