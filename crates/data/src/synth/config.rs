//! [`SynthConfig`]: what the synthetic cell generates.

use super::Resolved;
use super::camera::intrinsics_for;
use super::task::{defaults, part_geometry};
use crate::error::DataError;
use crate::kinds::{Background, CameraKind, Task};
use serde::{Deserialize, Serialize};

/// The configuration of the synthetic cell. Build it with [`SynthConfig::for_task`] and
/// change fields as needed.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct SynthConfig {
    /// The task.
    pub task: Task,
    /// The simulated depth camera.
    pub camera: CameraKind,
    /// Flat or cluttered background.
    pub background: Background,
    /// Number of scenes [`crate::write_synthetic`] writes.
    pub n: usize,
    /// Seed; scene `i` depends only on `(seed, i)`.
    pub seed: u64,
    /// Image width, pixels (320).
    pub width: u32,
    /// Image height, pixels (240).
    pub height: u32,
    /// Peg / wire / tube diameter, mm.
    pub peg_diameter_mm: f32,
    /// Hole / connector opening diameter, mm.
    pub hole_diameter_mm: f32,
    /// Smallest r of the labels, mm; `None` = the task's (`docs/SPEC.md` §2).
    pub r_min_mm: Option<f32>,
    /// Largest r of the labels, mm; `None` = the task's: classic (D_hole + D_peg)/2,
    /// electric_wire 3 mm, medical_pipe 6 mm.
    pub r_max_mm: Option<f32>,
    /// The in/out threshold written to dataset.toml, mm; `None` = the task's: classic and
    /// wire R_hole − R_peg (Eq 5.3), medical_pipe 2 mm.
    pub in_threshold_mm: Option<f32>,
    /// Camera distance from the (unbent) peg tip, mm.
    pub camera_distance_mm: f32,
    /// Camera tilt from the peg axis, degrees.
    pub camera_tilt_deg: f32,
    /// Per-scene camera pose jitter (yaw, tilt, roll), degrees (uniform ±).
    pub pose_jitter_deg: f32,
    /// Per-scene camera aim jitter, mm per axis (distance: 3×), uniform ±.
    pub pose_jitter_mm: f32,
    /// Free (bending) length of a flexible peg between gripper and tip, mm.
    pub free_length_mm: f32,
    /// Largest bend of a flexible peg (tangent turn gripper → tip), degrees; 0 for rigid.
    pub max_bend_deg: f32,
    /// Hand-eye error: every scene's camera is off its (jittered) mount by this distance, mm,
    /// in a random direction (0 = none; optional in TOML).
    #[serde(default)]
    pub hand_eye_error_mm: f32,
    /// Hand-eye error: and turned by this angle about a random axis, degrees (optional).
    #[serde(default)]
    pub hand_eye_error_deg: f32,
    /// Range of the key light's intensity, uniform (optional; default `[0.8, 1.3]`).
    #[serde(default = "default_light_intensity")]
    pub light_intensity: [f32; 2],
    /// Range of the camera's exposure gain, uniform (optional; default `[0.85, 1.15]`).
    #[serde(
        default = "default_exposure",
        skip_serializing_if = "is_default_exposure"
    )]
    pub exposure: [f32; 2],
    /// Range of the gain on the image sensor's read and shot noise, uniform (optional;
    /// default `[1, 1]`, the nominal sensor).
    #[serde(default = "unit_range", skip_serializing_if = "is_unit_range")]
    pub image_noise: [f32; 2],
    /// The camera mount's roll about its optical axis, degrees, before the jitter (optional;
    /// default 0).
    #[serde(default, skip_serializing_if = "is_zero")]
    pub camera_roll_deg: f32,
    /// The parts' colours: the task's palettes or any colour (optional; default `task`).
    #[serde(default, skip_serializing_if = "Colours::is_task")]
    pub colours: Colours,
    /// Share of the scenes whose depth goes through the *other* sensor's model (lidar for a
    /// stereo config and back), for mixed-sensor training; the depth unit and intrinsics stay
    /// `camera`'s (optional; default 0).
    #[serde(default, skip_serializing_if = "is_zero")]
    pub other_sensor_fraction: f32,
    /// The lens's focal length against the camera kind's, a factor on `fx` and `fy` (1.1: a
    /// 10 % longer lens, a narrower field of view); the dataset's intrinsics say it
    /// (optional; default 1).
    #[serde(default = "one", skip_serializing_if = "is_one")]
    pub focal_scale: f32,
}

/// The colours of the peg, part and connector.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Colours {
    /// The task's palettes (steel, aluminium, plastics, tubes), lightly jittered.
    #[default]
    Task,
    /// Any colour, uniformly drawn per part.
    Random,
}

impl Colours {
    fn is_task(&self) -> bool {
        *self == Colours::Task
    }
}

fn default_light_intensity() -> [f32; 2] {
    [0.8, 1.3]
}
fn default_exposure() -> [f32; 2] {
    [0.85, 1.15]
}
fn is_default_exposure(v: &[f32; 2]) -> bool {
    *v == default_exposure()
}
fn unit_range() -> [f32; 2] {
    [1.0, 1.0]
}
fn is_unit_range(v: &[f32; 2]) -> bool {
    *v == unit_range()
}
fn is_zero(v: &f32) -> bool {
    *v == 0.0
}
fn one() -> f32 {
    1.0
}
fn is_one(v: &f32) -> bool {
    *v == 1.0
}

impl SynthConfig {
    /// The defaults of `task` seen by `camera`: 2500 scenes, 320x240, flat background,
    /// seed 0, `docs/SPEC.md` §2 sizes and label ranges.
    pub fn for_task(task: Task, camera: CameraKind) -> SynthConfig {
        let d = defaults(task);
        SynthConfig {
            task,
            camera,
            background: Background::Flat,
            n: 2500,
            seed: 0,
            width: 320,
            height: 240,
            peg_diameter_mm: d.peg_diameter_mm,
            hole_diameter_mm: d.hole_diameter_mm,
            r_min_mm: None,
            r_max_mm: None,
            in_threshold_mm: None,
            camera_distance_mm: d.camera_distance_mm,
            camera_tilt_deg: d.camera_tilt_deg,
            pose_jitter_deg: 2.0,
            pose_jitter_mm: 1.0,
            free_length_mm: d.free_length_mm,
            max_bend_deg: d.max_bend_deg,
            hand_eye_error_mm: 0.0,
            hand_eye_error_deg: 0.0,
            light_intensity: default_light_intensity(),
            exposure: default_exposure(),
            image_noise: unit_range(),
            camera_roll_deg: 0.0,
            colours: Colours::Task,
            other_sensor_fraction: 0.0,
            focal_scale: 1.0,
        }
    }

    /// Parses a TOML config that may give only some keys: `task` is required, `camera`
    /// defaults to stereo, and every other absent key takes [`SynthConfig::for_task`]'s value
    /// (a complete file, e.g. `data synth --print-config`'s, gives every key itself).
    /// Unknown keys and bad values are errors with the `file:line:col` of this text
    /// (`path` is only used in messages); the result is validated.
    pub fn from_toml_str(text: &str, path: &std::path::Path) -> Result<SynthConfig, DataError> {
        let user: toml::Table =
            toml::from_str(text).map_err(|e| DataError::from_toml(path, text, &e))?;
        let task: Task = match user.get("task") {
            Some(v) => v
                .clone()
                .try_into()
                .map_err(|e| DataError::from_toml(path, text, &e))?,
            None => {
                return Err(DataError::invalid(
                    path.display().to_string(),
                    "task",
                    "is required (classic_pih, electric_wire or medical_pipe); the keys not \
                     given take that task's defaults",
                ));
            }
        };
        let camera: CameraKind = match user.get("camera") {
            Some(v) => v
                .clone()
                .try_into()
                .map_err(|e| DataError::from_toml(path, text, &e))?,
            None => CameraKind::Stereo,
        };
        let defaults = toml::Table::try_from(SynthConfig::for_task(task, camera)).map_err(|e| {
            DataError::invalid(path.display().to_string(), "task", format!("defaults: {e}"))
        })?;
        // The defaults of the keys not given, then the text itself: the parser then reports
        // positions in `text` once the prefix is taken off.
        let mut prefix = String::new();
        for (key, value) in defaults.iter().filter(|(k, _)| !user.contains_key(*k)) {
            prefix.push_str(&format!("{key} = {value}\n"));
        }
        let full = format!("{prefix}{text}");
        let cfg: SynthConfig = toml::from_str(&full).map_err(|e| {
            let mut err = DataError::from_toml(path, &full, &e);
            if let (DataError::Toml { line, .. }, Some(span)) = (&mut err, e.span()) {
                *line = if span.start >= prefix.len() {
                    *line - prefix.matches('\n').count()
                } else {
                    0
                };
            }
            err
        })?;
        cfg.resolve()?;
        Ok(cfg)
    }

    /// The camera's nominal mount on the tool (`camera_distance_mm`, `camera_tilt_deg`, on the
    /// tool's +y side, aimed at the tip): what a cell's mount is checked against before it is
    /// measured, and what the renderer jitters.
    pub fn nominal_hand_eye(&self) -> frames::HandEye {
        frames::HandEye::from_mount(&frames::Mount::nominal(
            f64::from(self.camera_distance_mm) * 1e-3,
            f64::from(self.camera_tilt_deg).to_radians(),
        ))
    }

    /// The label range `[r_min_mm, r_max_mm]` in effect.
    pub fn r_range_mm(&self) -> (f32, f32) {
        let d = defaults(self.task);
        let lo = self.r_min_mm.unwrap_or(d.r_min_mm);
        let hi = self.r_max_mm.unwrap_or(
            d.r_max_mm
                .unwrap_or(0.5 * (self.hole_diameter_mm + self.peg_diameter_mm)),
        );
        (lo, hi)
    }

    /// The in/out threshold in effect, mm.
    pub fn in_threshold(&self) -> f32 {
        let d = defaults(self.task);
        self.in_threshold_mm.unwrap_or(
            d.in_threshold_mm
                .unwrap_or((0.5 * (self.hole_diameter_mm - self.peg_diameter_mm)).max(0.0)),
        )
    }

    pub(crate) fn resolve(&self) -> Result<Resolved, DataError> {
        let bad = |key: &str, msg: String| Err(DataError::invalid("SynthConfig", key, msg));
        if !(16..=4096).contains(&self.width) || !(16..=4096).contains(&self.height) {
            return bad(
                "width",
                format!(
                    "{}x{} must be within 16..=4096 each",
                    self.width, self.height
                ),
            );
        }
        for (k, v, lo, hi) in [
            ("peg_diameter_mm", self.peg_diameter_mm, 0.2, 40.0),
            ("hole_diameter_mm", self.hole_diameter_mm, 0.2, 50.0),
            ("camera_distance_mm", self.camera_distance_mm, 30.0, 400.0),
            ("camera_tilt_deg", self.camera_tilt_deg, 0.0, 60.0),
            ("pose_jitter_deg", self.pose_jitter_deg, 0.0, 10.0),
            ("pose_jitter_mm", self.pose_jitter_mm, 0.0, 10.0),
            ("max_bend_deg", self.max_bend_deg, 0.0, 80.0),
            ("free_length_mm", self.free_length_mm, 0.0, 200.0),
            ("hand_eye_error_mm", self.hand_eye_error_mm, 0.0, 50.0),
            ("hand_eye_error_deg", self.hand_eye_error_deg, 0.0, 30.0),
            ("light_intensity", self.light_intensity[0], 0.0, 5.0),
            ("light_intensity", self.light_intensity[1], 0.0, 5.0),
            ("exposure", self.exposure[0], 0.05, 5.0),
            ("exposure", self.exposure[1], 0.05, 5.0),
            ("image_noise", self.image_noise[0], 0.0, 20.0),
            ("image_noise", self.image_noise[1], 0.0, 20.0),
            ("camera_roll_deg", self.camera_roll_deg, -180.0, 180.0),
            ("focal_scale", self.focal_scale, 0.25, 4.0),
            (
                "other_sensor_fraction",
                self.other_sensor_fraction,
                0.0,
                1.0,
            ),
        ] {
            if !(v.is_finite() && v >= lo && v <= hi) {
                return bad(k, format!("must be in [{lo}, {hi}], got {v}"));
            }
        }
        if self.hole_diameter_mm < self.peg_diameter_mm {
            return bad(
                "hole_diameter_mm",
                format!(
                    "({}) must be at least peg_diameter_mm ({})",
                    self.hole_diameter_mm, self.peg_diameter_mm
                ),
            );
        }
        for (key, range) in [
            ("light_intensity", self.light_intensity),
            ("exposure", self.exposure),
            ("image_noise", self.image_noise),
        ] {
            if range[0] > range[1] {
                return bad(key, format!("needs low <= high, got {range:?}"));
            }
        }
        let flexible = self.task.is_flexible();
        if flexible && self.free_length_mm < 2.0 * self.peg_diameter_mm {
            return bad(
                "free_length_mm",
                format!(
                    "a flexible peg needs >= 2 diameters, got {}",
                    self.free_length_mm
                ),
            );
        }
        let (r_min_mm, r_max_mm) = self.r_range_mm();
        if !(r_min_mm.is_finite()
            && r_max_mm.is_finite()
            && r_min_mm >= 0.0
            && r_min_mm < r_max_mm
            && r_max_mm <= 50.0)
        {
            return bad(
                "r_max_mm",
                format!("needs 0 <= r_min_mm < r_max_mm <= 50, got {r_min_mm} .. {r_max_mm}"),
            );
        }
        let in_threshold_mm = self.in_threshold();
        if !(in_threshold_mm.is_finite() && in_threshold_mm >= 0.0) {
            return bad(
                "in_threshold_mm",
                format!("must be >= 0, got {in_threshold_mm}"),
            );
        }
        Ok(Resolved {
            task: self.task,
            background: self.background,
            camera: self.camera,
            intr: {
                let mut intr = intrinsics_for(self.camera, self.width, self.height);
                intr.fx *= self.focal_scale;
                intr.fy *= self.focal_scale;
                intr
            },
            geom: part_geometry(self.task, self.peg_diameter_mm, self.hole_diameter_mm),
            flexible,
            r_min_mm,
            r_max_mm,
            in_threshold_mm,
            camera_distance_mm: self.camera_distance_mm,
            tilt_rad: self.camera_tilt_deg.to_radians(),
            jitter_rad: self.pose_jitter_deg.to_radians(),
            jitter_mm: self.pose_jitter_mm,
            free_length_mm: self.free_length_mm,
            hand_eye_error_mm: self.hand_eye_error_mm,
            hand_eye_error_rad: self.hand_eye_error_deg.to_radians(),
            light_intensity: self.light_intensity,
            exposure: self.exposure,
            image_noise: self.image_noise,
            roll_rad: self.camera_roll_deg.to_radians(),
            colours: self.colours,
            other_sensor_fraction: self.other_sensor_fraction,
            max_bend_rad: if flexible {
                self.max_bend_deg.to_radians()
            } else {
                0.0
            },
            depth_scale_m: match self.camera {
                CameraKind::Stereo => 0.0001,
                CameraKind::Lidar => 0.00025,
            },
        })
    }
}

impl Default for SynthConfig {
    fn default() -> Self {
        SynthConfig::for_task(Task::ClassicPih, CameraKind::Stereo)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn toml_round_trip_and_errors_with_line() {
        let cfg = SynthConfig::for_task(Task::ElectricWire, CameraKind::Lidar);
        let text = toml::to_string(&cfg).unwrap_or_default();
        let back = SynthConfig::from_toml_str(&text, std::path::Path::new("s.toml"));
        assert!(matches!(back, Ok(ref b) if *b == cfg), "{back:?}");
        let bad = text.replace("seed = 0", "seed = 0\nsed = 1");
        match SynthConfig::from_toml_str(&bad, std::path::Path::new("s.toml")) {
            Err(DataError::Toml { line, message, .. }) => {
                assert!(message.contains("sed"), "{message}");
                assert!(line > 1);
            }
            other => panic!("expected a TOML error, got {other:?}"),
        }
    }

    #[test]
    fn a_partial_file_takes_the_tasks_defaults_and_errors_keep_its_lines() {
        let path = std::path::Path::new("s.toml");
        let text = "task = \"medical_pipe\"\ncamera = \"lidar\"\nn = 300\nmax_bend_deg = 40.0\n";
        let cfg = SynthConfig::from_toml_str(text, path).unwrap();
        let expected = SynthConfig {
            n: 300,
            max_bend_deg: 40.0,
            ..SynthConfig::for_task(Task::MedicalPipe, CameraKind::Lidar)
        };
        assert_eq!(cfg, expected);
        // Only the task: its defaults, stereo.
        let cfg = SynthConfig::from_toml_str("task = \"electric_wire\"\n", path).unwrap();
        assert_eq!(
            cfg,
            SynthConfig::for_task(Task::ElectricWire, CameraKind::Stereo)
        );
        // A complete file reads as before.
        let full = SynthConfig {
            r_max_mm: Some(2.5),
            ..SynthConfig::for_task(Task::ElectricWire, CameraKind::Lidar)
        };
        let text = toml::to_string(&full).unwrap();
        assert_eq!(SynthConfig::from_toml_str(&text, path).unwrap(), full);
        // A typo and a bad value are reported at their line of this text.
        for (bad, says, at) in [
            (
                "task = \"medical_pipe\"\nn = 10\nmax_bend = 3.0\n",
                "unknown field `max_bend`",
                3,
            ),
            (
                "task = \"medical_pipe\"\n\nseed = \"x\"\n",
                "expected u64",
                3,
            ),
        ] {
            match SynthConfig::from_toml_str(bad, path) {
                Err(DataError::Toml { line, message, .. }) => {
                    assert_eq!(line, at, "{message}");
                    assert!(message.contains(says), "{message}");
                }
                other => panic!("expected a TOML error, got {other:?}"),
            }
        }
        // Without a task: which key is missing.
        assert!(matches!(
            SynthConfig::from_toml_str("n = 10\n", path),
            Err(DataError::Invalid { key, .. }) if key == "task"
        ));
        // Out of range: validated.
        assert!(SynthConfig::from_toml_str("task = \"medical_pipe\"\nwidth = 1\n", path).is_err());
    }
}
