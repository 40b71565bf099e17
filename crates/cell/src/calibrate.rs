//! The hand-eye record and its check: with the tip hovering above the hole, the peg tip must
//! appear where the mount (`tool_from_camera`) and the intrinsics put it, at the depth they
//! predict, and the part's surface beside the hole at its predicted depth. A wrong mount puts
//! the tip's predicted pixel on the part or the background, whose depth differs by the hover
//! height or more.

use frames::HandEye;
use nalgebra::{Isometry3, Point3, Vector3};

use data::{Intrinsics, RgbdFrame};

/// One predicted point and what the depth image shows there.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct PointCheck {
    /// Predicted pixel `(u, v)`.
    pub pixel: (f64, f64),
    /// Predicted depth (camera z, mm).
    pub predicted_mm: f64,
    /// Median depth of the valid pixels in a 5x5 window around the pixel (mm; NaN: none).
    pub measured_mm: f64,
}

impl PointCheck {
    /// Measured minus predicted depth (mm).
    pub fn error_mm(&self) -> f64 {
        self.measured_mm - self.predicted_mm
    }
}

/// The result of [`check_mount`].
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct MountCheck {
    /// The peg tip (the TCP).
    pub tip: PointCheck,
    /// The part's surface at `2·r_peg + 3 mm` beside the hole, toward the camera's side.
    pub surface: PointCheck,
    /// Tolerance applied (mm).
    pub tolerance_mm: f64,
}

impl MountCheck {
    /// Both points within the tolerance.
    pub fn passed(&self) -> bool {
        [self.tip, self.surface]
            .iter()
            .all(|p| p.error_mm().abs() <= self.tolerance_mm)
    }
}

/// Where a point in the tool frame appears: pixel and camera depth (m), `None` behind the
/// camera.
fn project(
    hand_eye: &HandEye,
    intrinsics: &Intrinsics,
    point_tool: &Vector3<f64>,
) -> Option<((f64, f64), f64)> {
    let (x, y) = hand_eye.project_tool_point(point_tool)?;
    let depth = hand_eye.tool_point_in_camera(point_tool).z;
    Some((
        (
            f64::from(intrinsics.fx) * x + f64::from(intrinsics.cx),
            f64::from(intrinsics.fy) * y + f64::from(intrinsics.cy),
        ),
        depth,
    ))
}

/// Median depth (mm) of the valid pixels in a 5x5 window at `(u, v)`.
fn window_depth_mm(frame: &RgbdFrame, (u, v): (f64, f64)) -> f64 {
    let Some(depth) = &frame.depth else {
        return f64::NAN;
    };
    let (cu, cv) = (u.floor() as i64, v.floor() as i64);
    let mut values = Vec::new();
    for y in cv - 2..=cv + 2 {
        for x in cu - 2..=cu + 2 {
            if x < 0 || y < 0 || x >= i64::from(frame.width) || y >= i64::from(frame.height) {
                continue;
            }
            let d = depth[(y as usize) * frame.width as usize + x as usize];
            if d != 0 {
                values.push(f64::from(d) * f64::from(frame.depth_scale_m) * 1e3);
            }
        }
    }
    if values.is_empty() {
        return f64::NAN;
    }
    values.sort_by(f64::total_cmp);
    values[values.len() / 2]
}

/// Checks the mount `hand_eye` on `frame`, taken with the tool at `base_from_tool` above the
/// hole at `base_from_hole`, for a peg of radius `peg_radius_m`. The tolerance is half the
/// tip's height above the surface (at least 2 mm): a pixel that misses the peg sees the
/// surface that far behind it.
pub fn check_mount(
    frame: &RgbdFrame,
    intrinsics: &Intrinsics,
    hand_eye: &HandEye,
    base_from_hole: &Isometry3<f64>,
    base_from_tool: &Isometry3<f64>,
    peg_radius_m: f64,
) -> Option<MountCheck> {
    let tool_from_hole = base_from_tool.inverse() * base_from_hole;
    let check = |point_tool: Vector3<f64>| {
        let (pixel, z) = project(hand_eye, intrinsics, &point_tool)?;
        Some(PointCheck {
            pixel,
            predicted_mm: z * 1e3,
            measured_mm: window_depth_mm(frame, pixel),
        })
    };
    let tip = check(Vector3::zeros())?;
    // A surface point beside the hole, on the camera's side (clear of the peg's shadow).
    let camera_in_hole = tool_from_hole
        .inverse()
        .transform_point(&Point3::from(hand_eye.tool_from_camera.translation.vector))
        .coords;
    let side = Vector3::new(camera_in_hole.x, camera_in_hole.y, 0.0);
    let side = if side.norm() > 1e-9 {
        side.normalize()
    } else {
        Vector3::x()
    };
    let surface_hole = side * (2.0 * peg_radius_m + 0.003);
    let surface = check(
        tool_from_hole
            .transform_point(&Point3::from(surface_hole))
            .coords,
    )?;
    let height_mm = -tool_from_hole.inverse().translation.vector.z * 1e3;
    Some(MountCheck {
        tip,
        surface,
        tolerance_mm: (0.5 * height_mm).max(2.0),
    })
}
