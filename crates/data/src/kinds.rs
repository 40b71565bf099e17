//! The small closed vocabularies: task, camera, background, split.

use serde::{Deserialize, Serialize};
use std::fmt;

/// The insertion task (`docs/SPEC.md` §2).
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash, Serialize, Deserialize, clap::ValueEnum)]
#[serde(rename_all = "snake_case")]
#[value(rename_all = "snake_case")]
pub enum Task {
    /// Rigid cylindrical peg into a plate with a chamfered hole.
    ClassicPih,
    /// 1 mm flexible electric wire into a rigid connector.
    ElectricWire,
    /// 8.5 mm flexible medical tube into a flexible connector.
    MedicalPipe,
}

impl Task {
    /// All tasks, in declaration order.
    pub const ALL: [Task; 3] = [Task::ClassicPih, Task::ElectricWire, Task::MedicalPipe];

    /// The snake_case name used on disk and on the command line.
    pub fn name(self) -> &'static str {
        match self {
            Task::ClassicPih => "classic_pih",
            Task::ElectricWire => "electric_wire",
            Task::MedicalPipe => "medical_pipe",
        }
    }

    /// Whether the peg bends (its tip is not where the gripper's kinematics put it).
    pub fn is_flexible(self) -> bool {
        !matches!(self, Task::ClassicPih)
    }
}

/// The depth camera technology (`docs/SPEC.md` §3).
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash, Serialize, Deserialize, clap::ValueEnum)]
#[serde(rename_all = "snake_case")]
#[value(rename_all = "snake_case")]
pub enum CameraKind {
    /// Active stereo, RealSense D405-like.
    Stereo,
    /// Solid-state LiDAR, RealSense L515-like.
    Lidar,
}

impl CameraKind {
    /// The snake_case name used on disk and on the command line.
    pub fn name(self) -> &'static str {
        match self {
            CameraKind::Stereo => "stereo",
            CameraKind::Lidar => "lidar",
        }
    }

    /// The other depth sensor.
    pub fn other(self) -> CameraKind {
        match self {
            CameraKind::Stereo => CameraKind::Lidar,
            CameraKind::Lidar => CameraKind::Stereo,
        }
    }
}

/// The scene background behind the hole part.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash, Serialize, Deserialize, clap::ValueEnum)]
#[serde(rename_all = "snake_case")]
#[value(rename_all = "snake_case")]
pub enum Background {
    /// A plain table of one random colour, no distractors.
    Flat,
    /// Random procedural textures and distractor shapes.
    Cluttered,
}

impl Background {
    /// The snake_case name used on disk and on the command line.
    pub fn name(self) -> &'static str {
        match self {
            Background::Flat => "flat",
            Background::Cluttered => "cluttered",
        }
    }
}

/// A dataset split.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash, Serialize, Deserialize, clap::ValueEnum)]
#[serde(rename_all = "snake_case")]
#[value(rename_all = "snake_case")]
pub enum Split {
    /// Training data (augmented).
    Train,
    /// Validation data (never augmented).
    Val,
    /// Held-out test data (never augmented).
    Test,
}

impl Split {
    /// The name used in `samples.csv`.
    pub fn name(self) -> &'static str {
        match self {
            Split::Train => "train",
            Split::Val => "val",
            Split::Test => "test",
        }
    }

    /// Parses the `samples.csv` spelling (`train`, `val`, `test`).
    pub fn parse(s: &str) -> Option<Split> {
        match s {
            "train" => Some(Split::Train),
            "val" => Some(Split::Val),
            "test" => Some(Split::Test),
            _ => None,
        }
    }
}

macro_rules! display_by_name {
    ($($t:ty),*) => {$(
        impl fmt::Display for $t {
            fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
                f.write_str(self.name())
            }
        }
    )*};
}
display_by_name!(Task, CameraKind, Background, Split);

/// Absolute difference of two angles on the circle, in degrees, in `[0, 180]`: pih's one angle
/// metric (labels' alpha against estimates), used by the evaluation, the trials and the docs.
pub fn circular_error_deg(a_deg: f32, b_deg: f32) -> f32 {
    let d = (a_deg - b_deg).rem_euclid(360.0);
    d.min(360.0 - d)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn names_round_trip_through_serde() {
        for t in Task::ALL {
            let s = serde_json::to_string(&t).unwrap_or_default();
            assert_eq!(s, format!("\"{}\"", t.name()));
        }
        for s in [Split::Train, Split::Val, Split::Test] {
            assert_eq!(Split::parse(s.name()), Some(s));
        }
        assert_eq!(Split::parse("training"), None);
    }
}
