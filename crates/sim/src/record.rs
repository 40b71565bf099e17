//! Trials as a Rerun recording (feature `rerun`): a [`TrialObserver`] that hands every trial's
//! control cycles, camera frames and outcome to a [`recording::Recorder`], with the
//! simulator's truth beside the estimates.

use nalgebra::{Isometry3, Vector2, Vector3};
use recording::{CameraFrame, Polar, Recorder, RecordingError, Rect, Tick};

use crate::trials::{CapturedFrame, TickTruth, TrialObserver, TrialResult};

/// Records trials to a [`Recorder`]; each trial is the entity `trial/<set>/<seed>` (`set`:
/// [`Self::set`]'s name for the trials that follow).
pub struct TrialRecording {
    recorder: Recorder,
    set: String,
    window: Option<data::PreprocessSpec>,
    hole: Isometry3<f64>,
    name: String,
    error: Option<RecordingError>,
}

impl TrialRecording {
    /// Records to `recorder`; camera frames get the network's window of `preprocess` drawn
    /// on them.
    pub fn new(recorder: Recorder, preprocess: Option<data::PreprocessSpec>) -> Self {
        Self {
            recorder,
            set: "trials".into(),
            window: preprocess,
            hole: Isometry3::identity(),
            name: String::new(),
            error: None,
        }
    }

    /// The name of the set the next trials belong to (`vision`, `no_vision`, ...).
    pub fn set(&mut self, set: &str) {
        set.clone_into(&mut self.set);
    }

    /// The network's window of the frames that follow.
    pub fn set_preprocess(&mut self, preprocess: Option<data::PreprocessSpec>) {
        self.window = preprocess;
    }

    /// Ends the recording: the first error any callback met, else the file's path.
    pub fn finish(self) -> Result<recording::Finished, RecordingError> {
        match self.error {
            Some(e) => Err(e),
            None => self.recorder.finish(),
        }
    }

    fn keep(&mut self, r: Result<(), RecordingError>) {
        if let Err(e) = r {
            self.error.get_or_insert(e);
        }
    }
}

/// The tip's offset from the hole as a label: alpha (deg, `[0, 360)`) and r (mm).
fn polar(x_mm: f64, y_mm: f64) -> Polar {
    let offset = Vector2::new(x_mm, y_mm);
    Polar {
        alpha_deg: control::friction::alpha_rad(&offset).to_degrees(),
        r_mm: offset.norm(),
    }
}

impl TrialObserver for TrialRecording {
    fn trial_started(
        &mut self,
        seed: u64,
        vision: bool,
        world_from_presumed_hole: &Isometry3<f64>,
    ) {
        self.hole = *world_from_presumed_hole;
        self.name = format!("{}/{seed}", self.set);
        let p = world_from_presumed_hole.translation.vector;
        let axis = world_from_presumed_hole.rotation * Vector3::z();
        let description = format!(
            "trial {seed}, {}",
            if vision { "vision" } else { "no vision" }
        );
        let name = self.name.clone();
        let r = self.recorder.trial_started(
            &name,
            [p.x, p.y, p.z],
            [axis.x, axis.y, axis.z],
            &description,
        );
        self.keep(r);
    }

    fn tick(
        &mut self,
        _seed: u64,
        tick: &control::InsertionTick,
        truth: &dyn Fn() -> Option<TickTruth>,
    ) {
        let truth = truth();
        // The true hole, placed from the measured TCP and the simulator's tip offset (the
        // hole frame's axes taken as the presumed hole's).
        let true_hole = truth.map(|t| {
            let offset = Vector3::from(t.tip_in_hole_mm) * 1e-3;
            let h = tick.state.world_from_tip.translation.vector - self.hole.rotation * offset;
            [h.x, h.y, h.z]
        });
        let truth = truth.map(|t| polar(t.tip_in_hole_mm[0], t.tip_in_hole_mm[1]));
        let row = Tick::of_control(tick, truth, true_hole);
        if let Err(e) = self.recorder.tick(&self.name, &row) {
            self.error.get_or_insert(e);
        }
    }

    fn frame(&mut self, _seed: u64, f: &CapturedFrame<'_>) {
        let frame = f.frame;
        let window = self.window.as_ref().map(|_| {
            let p = f.window;
            Rect {
                x: p.x0,
                y: p.y0,
                width: p.width,
                height: p.height,
            }
        });
        let (colour, depth) = recording::rgbd(
            frame.width,
            frame.height,
            &frame.rgb,
            frame.depth.as_deref(),
            frame.depth_scale_m,
        );
        let row = CameraFrame {
            capture_s: f.capture_s,
            colour,
            depth,
            window,
            estimate: f
                .estimate
                .map(|e| (Polar::of(e.alpha_deg, e.r_mm), f64::from(e.confidence))),
            truth: f.truth.map(|(alpha_deg, r_mm)| Polar { alpha_deg, r_mm }),
        };
        let r = self.recorder.camera_frame(&self.name, &row);
        self.keep(r);
    }

    fn trial_finished(&mut self, result: &TrialResult) {
        let outcome = format!(
            "trial {}: {} in {:.2} s, peak {:.1} N, start error {:.2} mm, insertion started by {:?}",
            result.seed,
            if result.success { "inserted" } else { "FAILED" },
            result.time_s,
            result.peak_force_n,
            result.radial_error_mm,
            result.insert_trigger
        );
        let name = self.name.clone();
        let r = self.recorder.trial_finished(&name, &outcome);
        self.keep(r);
    }
}
