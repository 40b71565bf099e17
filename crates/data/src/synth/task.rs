//! Per-task geometry of the synthetic cell (`docs/SPEC.md` §2).

use crate::kinds::Task;

/// Defaults of one task: sizes, label range, camera mount, flexibility.
#[derive(Clone, Copy, Debug, PartialEq)]
pub(crate) struct TaskDefaults {
    pub peg_diameter_mm: f32,
    pub hole_diameter_mm: f32,
    pub r_min_mm: f32,
    /// `None` = derived: (D_hole + D_peg) / 2 (classic peg-in-hole, `docs/SPEC.md` §2).
    pub r_max_mm: Option<f32>,
    /// `None` = derived: R_hole − R_peg (Eq 5.3).
    pub in_threshold_mm: Option<f32>,
    pub camera_distance_mm: f32,
    pub camera_tilt_deg: f32,
    pub free_length_mm: f32,
    pub max_bend_deg: f32,
}

pub(crate) fn defaults(task: Task) -> TaskDefaults {
    match task {
        Task::ClassicPih => TaskDefaults {
            peg_diameter_mm: 8.0,
            hole_diameter_mm: 10.0,
            r_min_mm: 0.0,
            r_max_mm: None,
            in_threshold_mm: None,
            camera_distance_mm: 85.0,
            camera_tilt_deg: 30.0,
            free_length_mm: 0.0,
            max_bend_deg: 0.0,
        },
        Task::ElectricWire => TaskDefaults {
            peg_diameter_mm: 1.0,
            hole_diameter_mm: 1.6,
            r_min_mm: 0.0,
            r_max_mm: Some(3.0),
            in_threshold_mm: None,
            camera_distance_mm: 72.0,
            camera_tilt_deg: 28.0,
            free_length_mm: 18.0,
            max_bend_deg: 35.0,
        },
        Task::MedicalPipe => TaskDefaults {
            peg_diameter_mm: 8.5,
            hole_diameter_mm: 8.5,
            r_min_mm: 1.5,
            r_max_mm: Some(6.0),
            in_threshold_mm: Some(2.0),
            camera_distance_mm: 88.0,
            camera_tilt_deg: 30.0,
            free_length_mm: 35.0,
            max_bend_deg: 20.0,
        },
    }
}

/// Resolved part geometry of a task (millimetres).
#[derive(Clone, Copy, Debug, PartialEq)]
pub(crate) struct PartGeometry {
    pub peg_r: f32,
    pub hole_r: f32,
    pub chamfer: f32,
    pub hole_depth: f32,
    /// Raised boss around the hole: (outer radius, height range) — connector housings.
    pub boss: Option<(f32, [f32; 2])>,
    /// Half-size range of the block that carries the hole (or the boss).
    pub block_half: [f32; 2],
    /// Height range of the tip above the part's top surface (mm), from touching it (0: where
    /// the peg is during a search) to hovering.
    pub tip_height: [f32; 2],
    /// Inner radius of the tube's bore (0 = solid).
    pub lumen_r: f32,
}

pub(crate) fn part_geometry(task: Task, peg_d: f32, hole_d: f32) -> PartGeometry {
    let (peg_r, hole_r) = (0.5 * peg_d, 0.5 * hole_d);
    match task {
        Task::ClassicPih => PartGeometry {
            peg_r,
            hole_r,
            chamfer: 0.1 * hole_d,
            hole_depth: 1.5 * hole_d + 5.0,
            boss: None,
            block_half: [30.0, 45.0],
            tip_height: [0.0, 3.0],
            lumen_r: 0.0,
        },
        Task::ElectricWire => PartGeometry {
            peg_r,
            hole_r,
            chamfer: 0.2 * hole_d,
            hole_depth: 8.0,
            boss: Some((hole_r + 1.5, [2.0, 4.0])),
            block_half: [8.0, 14.0],
            tip_height: [0.0, 1.5],
            lumen_r: 0.0,
        },
        Task::MedicalPipe => PartGeometry {
            peg_r,
            hole_r,
            chamfer: 0.4,
            hole_depth: 20.0,
            boss: Some((hole_r + 1.2, [10.0, 20.0])),
            block_half: [25.0, 40.0],
            tip_height: [0.0, 2.5],
            lumen_r: 0.6 * peg_r,
        },
    }
}
