//! pih's recordings for [Rerun](https://rerun.io): what a dataset holds, what the robot saw
//! and did in a trial or an insertion, and where an evaluation went wrong, as one `.rrd` file
//! a person can scrub through in the Rerun viewer (and, when asked, streamed to a running
//! viewer as it happens).
//!
//! The crate takes plain values (pixels, millimetres, seconds, phase names), so nothing in
//! `control`, `ur` or `data` depends on it or on Rerun: the commands that record (`data view`,
//! `trials --record`, `insert --record`, `train eval --record`) turn their libraries'
//! callbacks into these calls behind their `rerun` cargo feature.
//!
//! | entity | what | timeline |
//! |---|---|---|
//! | `dataset/rgb`, `dataset/depth` | a scene's colour and depth | `scene` |
//! | `dataset/rgb/hole`, `…/tip`, `…/offset`, `…/window` | the label drawn on the image: the hole where the nominal mount projects it, the tip, the offset between them, the network's window | `scene` |
//! | `dataset/label/alpha_deg`, `…/r_mm`, `dataset/scene` | the label, and the scene's id, split and camera | `scene` |
//! | `trial/<seed>/world/{tcp,path,hole,true_hole}` | the measured TCP and its path, the hole the controller goes for and (simulator) where the hole is, in metres in the robot's base frame | `robot_time`, `tick` |
//! | `trial/<seed>/wrench/force_n`, `…/torque_nm` | the compensated wrench at the tip: `fx fy fz` (N) and `tx ty tz` (N·m), one plot each | `robot_time`, `tick` |
//! | `trial/<seed>/phase`, `…/phase_index`, `…/gate_run` | each phase change with its reason, the phase as a number; the run of "in" estimates toward the gate | `robot_time`, `tick` |
//! | `trial/<seed>/estimate/{alpha_deg,r_mm,confidence}`, `…/truth/{alpha_deg,r_mm}` | each new estimate; the simulator's truth | `robot_time`, `tick` |
//! | `trial/<seed>/camera/rgb` (+ `…/window`), `…/depth` | each camera frame at its capture time, the estimate (and truth) written on the network's window | `robot_time` |
//! | `eval/<list>/rgb` (+ annotations), `…/depth`, `…/error/*` | the worst test frames by angle or radius error, estimate beside label | `rank` |
//!
//! [`read`] decodes a recording with the SDK's own decoder and lists its entities, rows and
//! timelines: the tests check recordings with it.

use std::collections::{BTreeMap, BTreeSet};
use std::path::{Path, PathBuf};

use rerun::{
    Arrows2D, Boxes2D, ChannelDatatype, DepthImage, Image, LineStrips3D, Points2D, Points3D,
    RecordingStream, RecordingStreamBuilder, Scalars, TextLog,
};

/// Errors of a recording.
#[derive(Debug, thiserror::Error)]
#[non_exhaustive]
pub enum RecordingError {
    /// The Rerun SDK refused to start the recording (the file sink could not open, the viewer
    /// address is not a proxy address).
    #[error("starting the recording {path}: {source}")]
    Start {
        /// The recording's file.
        path: PathBuf,
        /// The SDK's error.
        #[source]
        source: Box<rerun::RecordingStreamError>,
    },
    /// Logging to the recording failed.
    #[error("recording {entity}: {source}")]
    Log {
        /// The entity being logged.
        entity: String,
        /// The SDK's error.
        #[source]
        source: Box<rerun::RecordingStreamError>,
    },
    /// The recording could not be flushed to its file.
    #[error("flushing the recording {path}: {message}")]
    Flush {
        /// The recording's file.
        path: PathBuf,
        /// What the sink said.
        message: String,
    },
    /// A file operation failed.
    #[error("{path}: {source}")]
    Io {
        /// The file.
        path: PathBuf,
        /// The OS error.
        #[source]
        source: std::io::Error,
    },
    /// A recording file could not be decoded.
    #[error("reading the recording {path}: {message}")]
    Decode {
        /// The file.
        path: PathBuf,
        /// The decoder's error.
        message: String,
    },
    /// An image's buffer does not match its size.
    #[error("{entity}: {what} has {got} values, {width}x{height} needs {expected}")]
    ImageSize {
        /// The entity.
        entity: String,
        /// Colour or depth.
        what: &'static str,
        /// Values given.
        got: usize,
        /// Values needed.
        expected: usize,
        /// Width in pixels.
        width: u32,
        /// Height in pixels.
        height: u32,
    },
}

/// A colour image: RGB8, interleaved, row-major (`3 * width * height` bytes).
#[derive(Debug, Clone, Copy)]
pub struct Colour<'a> {
    /// Width in pixels.
    pub width: u32,
    /// Height in pixels.
    pub height: u32,
    /// The pixels.
    pub rgb: &'a [u8],
}

/// A depth image: raw units, row-major (`width * height` values, 0 = no depth).
#[derive(Debug, Clone, Copy)]
pub struct Depth<'a> {
    /// Width in pixels.
    pub width: u32,
    /// Height in pixels.
    pub height: u32,
    /// The raw values.
    pub raw: &'a [u16],
    /// Metres per raw unit.
    pub scale_m: f32,
}

/// The colour and depth images of one RGB-D frame's buffers (`depth`: raw units, `None` for a
/// colour-only camera), as a camera or a dataset hands them over.
pub fn rgbd<'a>(
    width: u32,
    height: u32,
    rgb: &'a [u8],
    depth: Option<&'a [u16]>,
    depth_scale_m: f32,
) -> (Colour<'a>, Option<Depth<'a>>) {
    (
        Colour { width, height, rgb },
        depth.map(|raw| Depth {
            width,
            height,
            raw,
            scale_m: depth_scale_m,
        }),
    )
}

/// A relative position in the insertion frame: the label's or an estimate's.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Polar {
    /// Angle of hole → tip from the insertion frame's +x axis, degrees.
    pub alpha_deg: f64,
    /// Distance, mm.
    pub r_mm: f64,
}

impl Polar {
    /// From the `f32` degrees and millimetres of labels and estimates.
    pub fn of(alpha_deg: f32, r_mm: f32) -> Self {
        Self {
            alpha_deg: f64::from(alpha_deg),
            r_mm: f64::from(r_mm),
        }
    }
}

/// A rectangle in pixels: the network's window on a frame.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Rect {
    /// Left edge.
    pub x: f32,
    /// Top edge.
    pub y: f32,
    /// Width.
    pub width: f32,
    /// Height.
    pub height: f32,
}

/// Where a label lands on its image: the hole and the tip in pixels, the hole's radius in
/// pixels (for the nominal camera mount: drawn, not measured).
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Projection {
    /// The hole's centre.
    pub hole_px: [f32; 2],
    /// The peg tip's centre.
    pub tip_px: [f32; 2],
    /// The hole's radius.
    pub hole_radius_px: f32,
}

/// One dataset scene ([`Recorder::scene`]).
#[derive(Debug, Clone, Copy)]
pub struct Scene<'a> {
    /// Row of the dataset (the `scene` timeline).
    pub index: u64,
    /// The scene's id.
    pub id: &'a str,
    /// Its split (`train`, `val`, `test`).
    pub split: &'a str,
    /// The camera that captured (or was simulated).
    pub camera: &'a str,
    /// Colour.
    pub colour: Colour<'a>,
    /// Depth, if the camera has it.
    pub depth: Option<Depth<'a>>,
    /// The label.
    pub label: Polar,
    /// Where the label lands on the image, if known.
    pub projection: Option<Projection>,
    /// The network's window, if known.
    pub window: Option<Rect>,
}

/// One control cycle of a trial or an insertion ([`Recorder::tick`]).
#[derive(Debug, Clone, Copy)]
pub struct Tick<'a> {
    /// Robot time since the insertion started (s).
    pub t_s: f64,
    /// The cycle's number, from 0.
    pub tick: u64,
    /// The measured TCP in the base frame (m).
    pub tcp_m: [f64; 3],
    /// The compensated wrench at the tip, tip frame: force (N) then torque (N·m).
    pub wrench: [f64; 6],
    /// The controller's phase after the cycle.
    pub phase: &'a str,
    /// Its place in the controller's order of phases (`Idle` = 0), for a plot.
    pub phase_index: u32,
    /// The transition taken in the cycle, if any: `(from, to, reason)`.
    pub transition: Option<(&'a str, &'a str, &'a str)>,
    /// The run of "in" estimates toward the vision gate.
    pub gate_run: u32,
    /// The estimate the controller held, if any: its stamp (s), position and confidence.
    pub estimate: Option<(f64, Polar, f64)>,
    /// The simulator's truth of the cycle, if there is one: the tip relative to the hole.
    pub truth: Option<Polar>,
    /// The simulator's true hole in the base frame (m), if there is one.
    pub true_hole_m: Option<[f64; 3]>,
}

/// The name of a controller phase and its place in their order.
pub fn phase_name(phase: control::Phase) -> (&'static str, u32) {
    use control::Phase;
    match phase {
        Phase::Idle => ("Idle", 0),
        Phase::Approach => ("Approach", 1),
        Phase::Search => ("Search", 2),
        Phase::Insert => ("Insert", 3),
        Phase::Done => ("Done", 4),
        Phase::Failed => ("Failed", 5),
    }
}

impl Tick<'static> {
    /// The recording of one of `control`'s cycles ([`control::run_insertion_observed`]), with
    /// the simulator's truth where there is one.
    pub fn of_control(
        t: &control::InsertionTick,
        truth: Option<Polar>,
        true_hole_m: Option<[f64; 3]>,
    ) -> Self {
        let (phase, phase_index) = phase_name(t.output.phase);
        let p = t.state.world_from_tip.translation.vector;
        Tick {
            t_s: t.t_s,
            tick: t.tick,
            tcp_m: [p.x, p.y, p.z],
            wrench: t.output.tip_wrench.to_array(),
            phase,
            phase_index,
            transition: t
                .output
                .transition
                .map(|e| (phase_name(e.from).0, phase_name(e.to).0, e.reason.label())),
            gate_run: t.gate_run,
            estimate: t.estimate.map(|e| {
                (
                    e.stamp_s,
                    Polar {
                        alpha_deg: e.alpha_rad.to_degrees(),
                        r_mm: e.r_mm,
                    },
                    e.confidence,
                )
            }),
            truth,
            true_hole_m,
        }
    }
}

/// A camera frame of a trial or an insertion ([`Recorder::camera_frame`]).
#[derive(Debug, Clone, Copy)]
pub struct CameraFrame<'a> {
    /// When it was captured: robot time since the insertion started (s).
    pub capture_s: f64,
    /// Colour.
    pub colour: Colour<'a>,
    /// Depth, if any.
    pub depth: Option<Depth<'a>>,
    /// The network's window.
    pub window: Option<Rect>,
    /// The estimate of the frame and its confidence (`None`: the estimator rejected it).
    pub estimate: Option<(Polar, f64)>,
    /// The simulator's truth of the frame's instant, if there is one.
    pub truth: Option<Polar>,
}

/// A test frame of an evaluation ([`Recorder::eval_frame`]).
#[derive(Debug, Clone, Copy)]
pub struct EvalFrame<'a> {
    /// The list it belongs to (`worst_angle`, `worst_radius`): an entity of its own.
    pub list: &'a str,
    /// Its rank in the list, from 0 (the `rank` timeline).
    pub rank: u64,
    /// The scene's id.
    pub id: &'a str,
    /// Colour.
    pub colour: Colour<'a>,
    /// Depth, if any.
    pub depth: Option<Depth<'a>>,
    /// The network's window.
    pub window: Option<Rect>,
    /// The label and where it lands on the image.
    pub label: Polar,
    /// Where the label lands on the image, if known.
    pub projection: Option<Projection>,
    /// The estimate and its confidence.
    pub estimate: (Polar, f64),
    /// The angle error (deg, circular) and the radius error (mm).
    pub error: (f64, f64),
}

/// An open recording: logs go to a `.rrd` file (written beside its final name and moved there
/// by [`finish`](Self::finish), so an interrupted run leaves no half file under that name) and,
/// when asked, to a running viewer.
pub struct Recorder {
    stream: RecordingStream,
    partial: PathBuf,
    path: PathBuf,
    /// Streamed to a viewer as well.
    streamed: bool,
    /// Each trial's entities and what its recording keeps between cycles.
    trials: BTreeMap<String, TrialState>,
}

/// A finished recording ([`Recorder::finish`]).
#[derive(Debug, Clone, PartialEq)]
pub struct Finished {
    /// Where the file is.
    pub path: PathBuf,
    /// Why the viewer it was streamed to did not get everything, if it did not.
    pub viewer_error: Option<String>,
}

/// One TCP point is kept for the path every this many control cycles (25 Hz at 500 Hz).
pub const PATH_EVERY: u64 = 20;

/// The default address of a running viewer (`rerun` listens there).
pub const DEFAULT_VIEWER: &str = "rerun+http://127.0.0.1:9876/proxy";

/// A trial's entity paths, made once when it starts (not per control cycle), its TCP path so far
/// (decimated: one point in [`PATH_EVERY`] cycles) and the stamp of the last estimate logged
/// (an estimate is logged once, not on every cycle that holds it).
struct TrialState {
    tcp: rerun::EntityPath,
    path: rerun::EntityPath,
    true_hole: rerun::EntityPath,
    force: rerun::EntityPath,
    torque: rerun::EntityPath,
    gate_run: rerun::EntityPath,
    phase: rerun::EntityPath,
    phase_index: rerun::EntityPath,
    estimate: [rerun::EntityPath; 3],
    truth: [rerun::EntityPath; 2],
    points: Vec<[f32; 3]>,
    last_estimate_s: Option<f64>,
}

impl TrialState {
    fn new(name: &str) -> Self {
        let e = |leaf: &str| rerun::EntityPath::from(format!("trial/{name}/{leaf}"));
        Self {
            tcp: e("world/tcp"),
            path: e("world/path"),
            true_hole: e("world/true_hole"),
            force: e("wrench/force_n"),
            torque: e("wrench/torque_nm"),
            gate_run: e("gate_run"),
            phase: e("phase"),
            phase_index: e("phase_index"),
            estimate: [
                e("estimate/alpha_deg"),
                e("estimate/r_mm"),
                e("estimate/confidence"),
            ],
            truth: [e("truth/alpha_deg"), e("truth/r_mm")],
            points: Vec::new(),
            last_estimate_s: None,
        }
    }
}

fn log_error(entity: &str) -> impl FnOnce(rerun::RecordingStreamError) -> RecordingError + '_ {
    move |e| RecordingError::Log {
        entity: entity.to_owned(),
        source: Box::new(e),
    }
}

fn partial_path(path: &Path) -> PathBuf {
    let mut name = path
        .file_name()
        .map(|n| n.to_os_string())
        .unwrap_or_default();
    name.push(".partial");
    path.with_file_name(name)
}

impl Recorder {
    /// Starts a recording of application `app` to `path` (`.rrd`), streamed as well to the
    /// viewer at `viewer` (e.g. [`DEFAULT_VIEWER`]) when given.
    pub fn create(
        app: &'static str,
        path: &Path,
        viewer: Option<&str>,
    ) -> Result<Self, RecordingError> {
        let partial = partial_path(path);
        let start_error = |e: rerun::RecordingStreamError| RecordingError::Start {
            path: path.to_owned(),
            source: Box::new(e),
        };
        let builder = RecordingStreamBuilder::new(app);
        let stream = match viewer {
            None => builder.save(&partial).map_err(start_error)?,
            Some(url) => {
                let file = rerun::sink::FileSink::new(&partial)
                    .map_err(|e| start_error(rerun::RecordingStreamError::from(e)))?;
                let uri = url.parse().map_err(|e: rerun::external::re_uri::Error| {
                    start_error(rerun::RecordingStreamError::from(e))
                })?;
                builder
                    .set_sinks((file, rerun::sink::GrpcSink::new(uri)))
                    .map_err(start_error)?
            }
        };
        Ok(Self {
            stream,
            partial,
            path: path.to_owned(),
            streamed: viewer.is_some(),
            trials: BTreeMap::new(),
        })
    }

    /// The SDK's stream, for anything this crate does not log.
    pub fn stream(&self) -> &RecordingStream {
        &self.stream
    }

    /// Flushes everything to the file and moves it to its name: where it is, and whether the
    /// viewer it was streamed to took it all (a viewer that went away, or never listened,
    /// costs the viewer its data, never the file).
    pub fn finish(self) -> Result<Finished, RecordingError> {
        let flushed = self.stream.flush_blocking();
        let Self {
            stream,
            partial,
            path,
            streamed,
            ..
        } = self;
        let viewer_error = match flushed {
            Ok(()) => None,
            // With a viewer, the sinks' flush fails when the viewer does; the file sink still
            // writes everything it was given when the stream closes.
            Err(e) if streamed => Some(e.to_string()),
            Err(e) => {
                return Err(RecordingError::Flush {
                    path,
                    message: e.to_string(),
                });
            }
        };
        // Dropping the stream closes the file sink; only then is the file complete.
        drop(stream);
        std::fs::rename(&partial, &path).map_err(|source| RecordingError::Io {
            path: path.clone(),
            source,
        })?;
        Ok(Finished { path, viewer_error })
    }

    fn log<A: rerun::AsComponents + ?Sized>(
        &self,
        entity: &str,
        what: &A,
    ) -> Result<(), RecordingError> {
        self.stream.log(entity, what).map_err(log_error(entity))
    }

    fn scalar(&self, entity: &str, value: f64) -> Result<(), RecordingError> {
        self.log(entity, &Scalars::single(value))
    }

    fn images(
        &self,
        prefix: &str,
        colour: &Colour<'_>,
        depth: Option<&Depth<'_>>,
    ) -> Result<(), RecordingError> {
        let entity = format!("{prefix}/rgb");
        let expected = 3 * colour.width as usize * colour.height as usize;
        if colour.rgb.len() != expected {
            return Err(RecordingError::ImageSize {
                entity,
                what: "colour",
                got: colour.rgb.len(),
                expected,
                width: colour.width,
                height: colour.height,
            });
        }
        self.log(
            &entity,
            &Image::from_rgb24(colour.rgb.to_vec(), [colour.width, colour.height]),
        )?;
        if let Some(d) = depth {
            let entity = format!("{prefix}/depth");
            let expected = d.width as usize * d.height as usize;
            if d.raw.len() != expected {
                return Err(RecordingError::ImageSize {
                    entity,
                    what: "depth",
                    got: d.raw.len(),
                    expected,
                    width: d.width,
                    height: d.height,
                });
            }
            let bytes: Vec<u8> = d.raw.iter().flat_map(|v| v.to_le_bytes()).collect();
            let image = DepthImage::from_data_type_and_bytes(
                bytes,
                [d.width, d.height],
                ChannelDatatype::U16,
            )
            .with_meter(1.0 / d.scale_m);
            self.log(&entity, &image)?;
        }
        Ok(())
    }

    fn window(&self, entity: &str, window: &Rect, label: &str) -> Result<(), RecordingError> {
        self.log(
            entity,
            &Boxes2D::from_mins_and_sizes([(window.x, window.y)], [(window.width, window.height)])
                .with_labels([label]),
        )
    }

    fn projection(&self, image: &str, p: &Projection, label: &str) -> Result<(), RecordingError> {
        self.log(
            &format!("{image}/hole"),
            &Points2D::new([(p.hole_px[0], p.hole_px[1])])
                .with_radii([p.hole_radius_px.max(1.0)])
                .with_colors([rerun::Color::from_unmultiplied_rgba(40, 160, 255, 110)])
                .with_labels(["hole"]),
        )?;
        self.log(
            &format!("{image}/tip"),
            &Points2D::new([(p.tip_px[0], p.tip_px[1])])
                .with_radii([2.0])
                .with_colors([rerun::Color::from_rgb(255, 80, 40)]),
        )?;
        self.log(
            &format!("{image}/offset"),
            &Arrows2D::from_vectors([(p.tip_px[0] - p.hole_px[0], p.tip_px[1] - p.hole_px[1])])
                .with_origins([(p.hole_px[0], p.hole_px[1])])
                .with_colors([rerun::Color::from_rgb(255, 80, 40)])
                .with_labels([label]),
        )
    }

    /// Logs one dataset scene at `scene = index`.
    pub fn scene(&self, s: &Scene<'_>) -> Result<(), RecordingError> {
        self.stream.set_time_sequence("scene", s.index as i64);
        self.images("dataset", &s.colour, s.depth.as_ref())?;
        let label = format!("α {:.1}°, r {:.2} mm", s.label.alpha_deg, s.label.r_mm);
        if let Some(p) = &s.projection {
            self.projection("dataset/rgb", p, &label)?;
        }
        if let Some(w) = &s.window {
            self.window("dataset/rgb/window", w, "network window")?;
        }
        self.scalar("dataset/label/alpha_deg", s.label.alpha_deg)?;
        self.scalar("dataset/label/r_mm", s.label.r_mm)?;
        self.log(
            "dataset/scene",
            &TextLog::new(format!("{} · {} · {} · {label}", s.id, s.split, s.camera)),
        )
    }

    /// Starts trial `name` (e.g. its seed): the hole the controller goes for, its axis (a unit
    /// vector into the part) and a description, logged once.
    pub fn trial_started(
        &mut self,
        name: &str,
        hole_m: [f64; 3],
        hole_axis: [f64; 3],
        description: &str,
    ) -> Result<(), RecordingError> {
        self.stream.set_duration_secs("robot_time", 0.0);
        let f = |v: [f64; 3]| [v[0] as f32, v[1] as f32, v[2] as f32];
        let axis = f(hole_axis);
        let hole = f(hole_m);
        self.log(
            &format!("trial/{name}/world/hole"),
            &Points3D::new([hole])
                .with_radii([0.0015])
                .with_colors([rerun::Color::from_rgb(40, 160, 255)])
                .with_labels(["hole (the controller's)"]),
        )?;
        self.log(
            &format!("trial/{name}/world/hole_axis"),
            &rerun::Arrows3D::from_vectors([[axis[0] * 0.02, axis[1] * 0.02, axis[2] * 0.02]])
                .with_origins([[
                    hole[0] - axis[0] * 0.02,
                    hole[1] - axis[1] * 0.02,
                    hole[2] - axis[2] * 0.02,
                ]]),
        )?;
        self.log(
            &format!("trial/{name}/phase"),
            &TextLog::new(description.to_owned()),
        )?;
        // The wrench's components as named lines of one plot each, force and torque.
        for (entity, names) in [
            ("force_n", ["fx", "fy", "fz"]),
            ("torque_nm", ["tx", "ty", "tz"]),
        ] {
            let entity = format!("trial/{name}/wrench/{entity}");
            self.stream
                .log_static(
                    entity.as_str(),
                    &rerun::SeriesLines::new().with_names(names),
                )
                .map_err(log_error(&entity))?;
        }
        self.trials.insert(name.to_owned(), TrialState::new(name));
        Ok(())
    }

    /// Logs one control cycle of trial `name` (started by [`trial_started`](Self::trial_started);
    /// an unknown name starts it without a hole).
    pub fn tick(&mut self, name: &str, t: &Tick<'_>) -> Result<(), RecordingError> {
        self.stream.set_duration_secs("robot_time", t.t_s);
        self.stream.set_time_sequence("tick", t.tick as i64);
        if !self.trials.contains_key(name) {
            self.trials.insert(name.to_owned(), TrialState::new(name));
        }
        let Some(trial) = self.trials.get_mut(name) else {
            return Ok(());
        };
        let stream = &self.stream;
        let log = |entity: &rerun::EntityPath, what: &dyn rerun::AsComponents| {
            stream
                .log(entity.clone(), what)
                .map_err(|e| RecordingError::Log {
                    entity: entity.to_string(),
                    source: Box::new(e),
                })
        };
        let tcp = [t.tcp_m[0] as f32, t.tcp_m[1] as f32, t.tcp_m[2] as f32];
        log(
            &trial.tcp,
            &Points3D::new([tcp])
                .with_radii([0.001])
                .with_colors([rerun::Color::from_rgb(255, 80, 40)]),
        )?;
        if t.tick.is_multiple_of(PATH_EVERY) || t.transition.is_some() {
            trial.points.push(tcp);
            log(
                &trial.path,
                &LineStrips3D::new([trial.points.as_slice()]).with_radii([0.0003]),
            )?;
        }
        if let Some(h) = t.true_hole_m {
            log(
                &trial.true_hole,
                &Points3D::new([[h[0] as f32, h[1] as f32, h[2] as f32]])
                    .with_radii([0.0015])
                    .with_colors([rerun::Color::from_rgb(60, 220, 90)])
                    .with_labels(["hole (simulator's truth)"]),
            )?;
        }
        let w = t.wrench;
        log(&trial.force, &Scalars::new([w[0], w[1], w[2]]))?;
        log(&trial.torque, &Scalars::new([w[3], w[4], w[5]]))?;
        log(&trial.gate_run, &Scalars::single(f64::from(t.gate_run)))?;
        if let Some((from, to, reason)) = t.transition {
            log(
                &trial.phase,
                &TextLog::new(format!("{from} → {to}: {reason}")),
            )?;
        }
        log(
            &trial.phase_index,
            &Scalars::single(f64::from(t.phase_index)),
        )?;
        if let Some((stamp, e, confidence)) = t.estimate
            && trial.last_estimate_s != Some(stamp)
        {
            trial.last_estimate_s = Some(stamp);
            let [alpha, r, c] = &trial.estimate;
            log(alpha, &Scalars::single(e.alpha_deg))?;
            log(r, &Scalars::single(e.r_mm))?;
            log(c, &Scalars::single(confidence))?;
        }
        if let Some(truth) = t.truth {
            let [alpha, r] = &trial.truth;
            log(alpha, &Scalars::single(truth.alpha_deg))?;
            log(r, &Scalars::single(truth.r_mm))?;
        }
        Ok(())
    }

    /// Logs a camera frame of trial `name` at its capture time.
    pub fn camera_frame(&self, name: &str, f: &CameraFrame<'_>) -> Result<(), RecordingError> {
        self.stream.set_duration_secs("robot_time", f.capture_s);
        let p = format!("trial/{name}/camera");
        self.images(&p, &f.colour, f.depth.as_ref())?;
        if let Some(w) = &f.window {
            let mut label = match f.estimate {
                Some((e, c)) => format!(
                    "estimate α {:.1}°, r {:.2} mm (confidence {c:.2})",
                    e.alpha_deg, e.r_mm
                ),
                None => "estimator rejected the frame".to_owned(),
            };
            if let Some(t) = f.truth {
                label.push_str(&format!(
                    " · truth α {:.1}°, r {:.2} mm",
                    t.alpha_deg, t.r_mm
                ));
            }
            self.window(&format!("{p}/rgb/window"), w, &label)?;
        }
        Ok(())
    }

    /// Ends trial `name` with a line on how it went.
    pub fn trial_finished(&mut self, name: &str, outcome: &str) -> Result<(), RecordingError> {
        if let Some(trial) = self.trials.remove(name)
            && !trial.points.is_empty()
        {
            self.log(
                &format!("trial/{name}/world/path"),
                &LineStrips3D::new([trial.points]).with_radii([0.0003]),
            )?;
        }
        self.log(
            &format!("trial/{name}/phase"),
            &TextLog::new(outcome.to_owned()),
        )
    }

    /// Logs a frame of an evaluation's list at `rank`.
    pub fn eval_frame(&self, f: &EvalFrame<'_>) -> Result<(), RecordingError> {
        self.stream.set_time_sequence("rank", f.rank as i64);
        let p = format!("eval/{}", f.list);
        self.images(&p, &f.colour, f.depth.as_ref())?;
        let (e, confidence) = f.estimate;
        let label = format!(
            "{}: label α {:.1}°, r {:.2} mm · estimate α {:.1}°, r {:.2} mm (confidence {confidence:.2}) · error {:.1}°, {:.2} mm",
            f.id, f.label.alpha_deg, f.label.r_mm, e.alpha_deg, e.r_mm, f.error.0, f.error.1
        );
        if let Some(proj) = &f.projection {
            self.projection(
                &format!("{p}/rgb"),
                proj,
                &format!(
                    "label α {:.1}°, r {:.2} mm",
                    f.label.alpha_deg, f.label.r_mm
                ),
            )?;
        }
        if let Some(w) = &f.window {
            self.window(&format!("{p}/rgb/window"), w, &label)?;
        }
        self.scalar(&format!("{p}/error/angle_deg"), f.error.0)?;
        self.scalar(&format!("{p}/error/radius_mm"), f.error.1)?;
        self.log(&format!("{p}/frame"), &TextLog::new(label))
    }
}

/// What a recording holds, per entity path.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct Contents {
    /// Each entity: its rows and the timelines and components they were logged with.
    pub entities: BTreeMap<String, EntityContents>,
    /// The application id of the recording.
    pub application: Option<String>,
}

/// What one entity holds.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct EntityContents {
    /// Rows logged (one per `log` call).
    pub rows: usize,
    /// Timelines the rows carry (none: static).
    pub timelines: BTreeSet<String>,
    /// Components logged (`Image:buffer`, `Points3D:positions`, ...).
    pub components: BTreeSet<String>,
}

impl Contents {
    /// The rows of `entity` (0 when absent).
    pub fn rows(&self, entity: &str) -> usize {
        self.entities.get(entity).map_or(0, |e| e.rows)
    }

    /// Entities whose path starts with `prefix`.
    pub fn under<'a>(&'a self, prefix: &'a str) -> impl Iterator<Item = &'a str> + 'a {
        self.entities
            .keys()
            .map(String::as_str)
            .filter(move |k| k.starts_with(prefix))
    }
}

/// Decodes the recording at `path` with the SDK's decoder and lists what it holds.
pub fn read(path: &Path) -> Result<Contents, RecordingError> {
    let file = std::fs::File::open(path).map_err(|source| RecordingError::Io {
        path: path.to_owned(),
        source,
    })?;
    let decode_error = |message: String| RecordingError::Decode {
        path: path.to_owned(),
        message,
    };
    let messages = re_log_encoding::DecoderApp::decode_eager(std::io::BufReader::new(file))
        .map_err(|e| decode_error(e.to_string()))?;
    let mut contents = Contents::default();
    for msg in messages {
        match msg.map_err(|e| decode_error(e.to_string()))? {
            re_log_types::LogMsg::SetStoreInfo(info) => {
                contents.application = Some(info.info.application_id().to_string());
            }
            re_log_types::LogMsg::ArrowMsg(_, arrow) => {
                let chunk = re_chunk::Chunk::from_arrow_msg(&arrow)
                    .map_err(|e| decode_error(e.to_string()))?;
                let entry = contents
                    .entities
                    .entry(
                        chunk
                            .entity_path()
                            .to_string()
                            .trim_start_matches('/')
                            .to_owned(),
                    )
                    .or_default();
                entry.rows += chunk.num_rows();
                entry
                    .timelines
                    .extend(chunk.timelines().keys().map(|t| t.to_string()));
                entry.components.extend(
                    chunk
                        .component_descriptors()
                        .map(|d| d.component.to_string()),
                );
            }
            re_log_types::LogMsg::BlueprintActivationCommand(_) => {}
        }
    }
    Ok(contents)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_partial_file_sits_beside_the_final_one() {
        assert_eq!(
            partial_path(Path::new("/tmp/a/t.rrd")),
            PathBuf::from("/tmp/a/t.rrd.partial")
        );
    }
}
