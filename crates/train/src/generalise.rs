//! How far a model carries off its own generator: a trained run evaluated on fresh synthetic
//! test sets that each change **one** factor of the run's training data — depth camera,
//! background, lighting, exposure, image noise, part colours and geometry, peg bend, camera
//! mount (distance, tilt, roll, hand-eye error) — beside an in-domain set of the same size
//! drawn from the run's own settings (`train generalise`).
//!
//! Every set is drawn with the same seed ([`EVAL_SEED_OFFSET`] past the training seed, so no
//! scene of the training, validation or test split is reused) and evaluated with one patch per
//! scene (the nominal window, what `infer` sees).
//!
//! After the generator's rows come two renderers written apart from it: the second
//! ([`altcell`], the row `renderer`, which chose some of the quick start's steps and trains
//! in the mixed recipe) and the third ([`rastercell`], the row [`THIRD_RENDERER`], which no
//! recipe was chosen on and no run trains on), each with the camera's placement rows again.
//! `--only` evaluates a subset of the rows (e.g. `--only rastercell`) to the same figures.

use std::path::{Path, PathBuf};
use std::sync::Arc;

use data::{AugmentSpec, Colours, Dataset, SynthConfig};
use model::Backend;
use serde::{Deserialize, Serialize};

use crate::TrainError;
use crate::config::LoadedConfig;
use crate::datasets::Renderer;
use crate::eval::{Metrics, metrics, predict};
use crate::reproduce::Provenance;
use rundir::RunDir;

/// The evaluation sets' seed is the training seed plus this.
pub const EVAL_SEED_OFFSET: u64 = 7_000_001;

/// The goal of a held-out factor (issue #13): angle MAE at most this multiple of the
/// in-domain figure ...
pub const GOAL_ANGLE_RATIO: f64 = 1.5;
/// ... and at most this many degrees ...
pub const GOAL_ANGLE_DEG: f64 = 10.0;
/// ... and radius MAE at most this many mm.
pub const GOAL_RADIUS_MM: f64 = 1.0;

/// Resamples behind each row's interval of the angle ratio ([`ratio_interval`]).
pub const BOOTSTRAP_RESAMPLES: usize = 2000;

/// One evaluation setting: a factor and the generator config that shifts it.
#[derive(Debug, Clone)]
pub struct Shift {
    /// The factor, e.g. "depth camera".
    pub factor: &'static str,
    /// Its value in the training data, e.g. "stereo".
    pub trained: String,
    /// Its value in this evaluation set, e.g. "lidar".
    pub evaluated: String,
    /// Whether at least half of the evaluated range lies outside what the training data
    /// randomised over (a mixed-sensor set has seen lidar; a light range of 0.3–2.6 covers a
    /// dim light; a bend of up to 40° is half outside a training range of up to 20°).
    pub held_out: bool,
    /// The generator config of the evaluation set.
    pub config: SynthConfig,
    /// Who renders it: pih's generator, or for the row "renderer" the second renderer.
    pub renderer: Renderer,
}

/// Whether at least half of the uniform range `eval` lies outside `trained` (a point range
/// is either inside or outside).
fn outside(eval: [f32; 2], trained: [f32; 2]) -> bool {
    let width = eval[1] - eval[0];
    if width <= 0.0 {
        return eval[0] < trained[0] || eval[0] > trained[1];
    }
    let inside = (eval[1].min(trained[1]) - eval[0].max(trained[0])).max(0.0);
    inside <= 0.5 * width
}

fn range(r: [f32; 2]) -> String {
    if r[0] == r[1] {
        format!("{}", r[0])
    } else {
        format!("{}–{}", r[0], r[1])
    }
}

fn sensors(c: &SynthConfig) -> String {
    if c.other_sensor_fraction > 0.0 {
        format!(
            "{} + {:.0} % {}",
            c.camera.name(),
            100.0 * c.other_sensor_fraction,
            c.camera.other().name()
        )
    } else {
        c.camera.name().to_owned()
    }
}

/// The in-domain set and one set per factor shifted away from `base` (the run's training
/// generator), each of `scenes` scenes drawn with `seed` by pih's generator.
pub fn shifts(base: &SynthConfig, scenes: usize, seed: u64) -> Vec<Shift> {
    shifts_drawn_by(base, Renderer::Pih, scenes, seed)
}

/// [`shifts`] of a run whose scenes `drawn_by` drew: the in-domain set and every factor's
/// set are drawn the same way; the renderer rows draw with each renderer alone (held out
/// when the run never saw it), and the placement rows are drawn again by the second
/// renderer (by pih's generator for a run of the second renderer alone).
pub fn shifts_drawn_by(
    base: &SynthConfig,
    drawn_by: Renderer,
    scenes: usize,
    seed: u64,
) -> Vec<Shift> {
    let mut own = base.clone();
    own.n = scenes;
    own.seed = seed;
    let mut out = vec![Shift {
        factor: "in domain",
        trained: "its own generator".into(),
        evaluated: "new scenes".into(),
        held_out: false,
        config: own.clone(),
        renderer: drawn_by,
    }];
    let mut push = |factor: &'static str,
                    trained: String,
                    evaluated: String,
                    held_out: bool,
                    edit: &dyn Fn(&mut SynthConfig)| {
        out.push(Shift::edited(
            &own, drawn_by, factor, trained, evaluated, held_out, edit,
        ));
    };
    let other = base.camera.other();
    if base.other_sensor_fraction > 0.0 {
        // A mixed set's in-domain figure mixes both sensors; each alone, too.
        push(
            "depth camera",
            sensors(base),
            format!("{} only", base.camera.name()),
            false,
            &|c| c.other_sensor_fraction = 0.0,
        );
    }
    push(
        "depth camera",
        sensors(base),
        other.name().into(),
        base.other_sensor_fraction == 0.0,
        &|c| {
            c.camera = other;
            c.other_sensor_fraction = 0.0;
        },
    );
    let bg = match base.background {
        data::Background::Flat => data::Background::Cluttered,
        data::Background::Cluttered => data::Background::Flat,
    };
    push(
        "background",
        format!("{:?}", base.background).to_lowercase(),
        format!("{bg:?}").to_lowercase(),
        true,
        &|c| c.background = bg,
    );
    for (what, light) in [("dim", [0.35, 0.55]), ("bright", [1.8, 2.6])] {
        push(
            "key light",
            range(base.light_intensity),
            format!("{} ({what})", range(light)),
            outside(light, base.light_intensity),
            &move |c| c.light_intensity = light,
        );
    }
    for (what, exposure) in [("under", [0.5, 0.7]), ("over", [1.35, 1.6])] {
        push(
            "exposure",
            range(base.exposure),
            format!("{} ({what})", range(exposure)),
            outside(exposure, base.exposure),
            &move |c| c.exposure = exposure,
        );
    }
    push(
        "image noise",
        format!("gain {}", range(base.image_noise)),
        "gain 4".into(),
        outside([4.0, 4.0], base.image_noise),
        &|c| c.image_noise = [4.0, 4.0],
    );
    if base.colours == Colours::Task {
        push(
            "part colours",
            "the task's palettes".into(),
            "any colour".into(),
            true,
            &|c| c.colours = Colours::Random,
        );
    }
    push(
        "part geometry",
        format!(
            "peg {} mm, hole {} mm",
            base.peg_diameter_mm, base.hole_diameter_mm
        ),
        "both 15 % larger".into(),
        true,
        &|c| {
            c.peg_diameter_mm *= 1.15;
            c.hole_diameter_mm *= 1.15;
        },
    );
    if base.task.is_flexible() {
        let bend = (2.0 * base.max_bend_deg).clamp(10.0, 80.0);
        push(
            "peg bend",
            format!("≤ {}°", base.max_bend_deg),
            format!("≤ {bend}°"),
            outside([0.0, bend], [0.0, base.max_bend_deg]),
            &move |c| c.max_bend_deg = bend,
        );
    }
    for p in placements(base) {
        push(p.factor, p.trained, p.evaluated, p.held_out, &*p.edit);
    }
    let roll = base.camera_roll_deg + 6.0;
    push(
        "camera roll",
        format!(
            "{}° ± {}° jitter",
            base.camera_roll_deg, base.pose_jitter_deg
        ),
        format!("{roll}°"),
        6.0 > base.pose_jitter_deg,
        &move |c| c.camera_roll_deg = roll,
    );
    let mm = base.hand_eye_error_mm + 1.5;
    push(
        "hand-eye error",
        format!(
            "{} mm (aim jitter ± {} mm)",
            base.hand_eye_error_mm, base.pose_jitter_mm
        ),
        format!("{mm} mm"),
        mm > base.hand_eye_error_mm.max(base.pose_jitter_mm),
        &move |c| c.hand_eye_error_mm = mm,
    );
    let deg = base.hand_eye_error_deg + 1.5;
    push(
        "hand-eye error",
        format!(
            "{}° (mount jitter ± {}°)",
            base.hand_eye_error_deg, base.pose_jitter_deg
        ),
        format!("{deg}°"),
        deg > base.hand_eye_error_deg.max(base.pose_jitter_deg),
        &move |c| c.hand_eye_error_deg = deg,
    );
    // Last, so the rows above keep their order (and their intervals' seeds): each renderer
    // alone that is not the run's own way of drawing.
    for alone in [Renderer::Altcell, Renderer::Pih] {
        if alone != drawn_by && (alone == Renderer::Altcell || drawn_by != Renderer::Pih) {
            out.push(Shift {
                factor: "renderer",
                trained: drawn_by.name(),
                evaluated: alone.name(),
                // A mixed run saw both.
                held_out: !matches!(drawn_by, Renderer::Mixed { .. }),
                config: own.clone(),
                renderer: alone,
            });
        }
    }
    // The camera's placement again, drawn by the other renderer (the second one, or pih's
    // generator for a run of the second alone): a placement the run never saw, by a
    // renderer it never saw unless it trained on both (issue #39).
    let again = if drawn_by == Renderer::Altcell {
        Renderer::Pih
    } else {
        Renderer::Altcell
    };
    let renderer_held_out = drawn_by == Renderer::Pih || drawn_by == Renderer::Altcell;
    out.extend(placements_drawn_by(base, &own, again, renderer_held_out));
    // Last of all, the third renderer: no run trains on it and no recipe was chosen on it,
    // so its nominal set and the camera's placement drawn by it are held out for every run
    // (issue #39's check of a renderer nothing here has seen).
    let third = Renderer::Rastercell;
    out.push(Shift {
        factor: THIRD_RENDERER,
        trained: drawn_by.name(),
        evaluated: third.name(),
        held_out: true,
        config: own.clone(),
        renderer: third,
    });
    out.extend(placements_drawn_by(base, &own, third, true));
    out
}

/// The placement rows of `base` ([`placements`]) on `own`, drawn by `renderer`; held out
/// where the placement is, and everywhere when `renderer_held_out`.
fn placements_drawn_by(
    base: &SynthConfig,
    own: &SynthConfig,
    renderer: Renderer,
    renderer_held_out: bool,
) -> Vec<Shift> {
    placements(base)
        .into_iter()
        .map(|p| {
            Shift::edited(
                own,
                renderer,
                p.factor,
                p.trained,
                format!("{}, {}", p.evaluated, renderer.short_name()),
                p.held_out || renderer_held_out,
                &*p.edit,
            )
        })
        .collect()
}

/// The factor of the third renderer's own row ([`Renderer::Rastercell`]).
pub const THIRD_RENDERER: &str = "third renderer";

impl Shift {
    /// The set `edit` makes of `own`, drawn by `renderer`.
    fn edited(
        own: &SynthConfig,
        renderer: Renderer,
        factor: &'static str,
        trained: String,
        evaluated: String,
        held_out: bool,
        edit: &dyn Fn(&mut SynthConfig),
    ) -> Shift {
        let mut config = own.clone();
        edit(&mut config);
        Shift {
            factor,
            trained,
            evaluated,
            held_out,
            config,
            renderer,
        }
    }
}

/// One row of the camera's placement: its factor, training and evaluated values, whether the
/// generator's draw holds it out, and the edit of the set's config.
struct Placement {
    factor: &'static str,
    trained: String,
    evaluated: String,
    held_out: bool,
    edit: Box<dyn Fn(&mut SynthConfig)>,
}

/// The placement rows of `base` (issue #39), in the tables' order: the distances, the tilts,
/// the lenses.
fn placements(base: &SynthConfig) -> Vec<Placement> {
    let mut out = Vec::new();
    for d in PLACEMENT_DISTANCES_MM {
        out.push(Placement {
            factor: "camera distance",
            trained: distance_trained(base),
            evaluated: format!("{d:.0} mm"),
            held_out: distance_held_out(base, d),
            edit: Box::new(move |c| c.camera_distance_mm = d),
        });
    }
    for t in PLACEMENT_TILTS_DEG {
        let tilt = (base.camera_tilt_deg + t).max(0.0);
        out.push(Placement {
            factor: "camera tilt",
            trained: tilt_trained(base),
            evaluated: format!("{tilt}°"),
            held_out: t.abs() > base.pose_jitter_deg,
            edit: Box::new(move |c| c.camera_tilt_deg = tilt),
        });
    }
    for f in PLACEMENT_FOCAL_SCALES {
        out.push(Placement {
            factor: "focal length",
            trained: focal_trained(base),
            evaluated: focal_evaluated(f),
            held_out: f != base.focal_scale,
            edit: Box::new(move |c| c.focal_scale = f),
        });
    }
    out
}

/// The camera distances of the placement rows, mm (issue #39: a mount nearer than the stereo
/// camera's 70 mm minimum range is not a usable one).
pub const PLACEMENT_DISTANCES_MM: [f32; 3] = [70.0, 75.0, 100.0];
/// The tilts of the placement rows, degrees from the run's nominal tilt.
pub const PLACEMENT_TILTS_DEG: [f32; 2] = [-8.0, 8.0];
/// The focal lengths of the placement rows, as factors on the camera kind's.
pub const PLACEMENT_FOCAL_SCALES: [f32; 2] = [0.9, 1.1];

fn distance_trained(base: &SynthConfig) -> String {
    format!(
        "{} ± {} mm",
        base.camera_distance_mm,
        3.0 * base.pose_jitter_mm
    )
}

fn distance_held_out(base: &SynthConfig, d: f32) -> bool {
    let j = 3.0 * base.pose_jitter_mm;
    outside(
        [d, d],
        [base.camera_distance_mm - j, base.camera_distance_mm + j],
    )
}

fn tilt_trained(base: &SynthConfig) -> String {
    format!("{}° ± {}°", base.camera_tilt_deg, base.pose_jitter_deg)
}

fn focal_trained(base: &SynthConfig) -> String {
    focal_evaluated(base.focal_scale)
}

fn focal_evaluated(f: f32) -> String {
    let pct = (100.0 * (f - 1.0)).round();
    if pct == 0.0 {
        "the camera's own".into()
    } else {
        format!("{pct:+.0} %")
    }
}

/// One row of the report.
#[derive(Debug, Clone, Serialize, Deserialize)]
pub struct Row {
    /// The factor.
    pub factor: String,
    /// Its training value.
    pub trained: String,
    /// Its evaluation value.
    pub evaluated: String,
    /// Outside the training data's randomisation.
    pub held_out: bool,
    /// The evaluation set (in the synthetic-data cache; `train eval --data` takes it).
    pub data: PathBuf,
    /// The figures.
    pub metrics: Metrics,
    /// 95 % interval of the angle MAE's ratio to the in-domain set's, over scenes
    /// resampled with replacement ([`ratio_interval`]); `None` on the in-domain row (and in
    /// reports written before it existed).
    #[serde(default)]
    pub angle_ratio_ci95: Option<[f64; 2]>,
    /// Held out from the generator, but inside what the run's training augmentation
    /// emulates, in words ([`emulated_by`]); such a row does not show generalisation to an
    /// unseen setting.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub emulated: Option<String>,
    /// What else the row is to this run: a validation set (it chose the recipe), or in domain
    /// because the run was fine-tuned on it. Neither counts as held out.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub label: Option<RowLabel>,
}

/// What a row is to the run besides the generator's shift ([`Row::label`]).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum RowLabel {
    /// The setting was used to choose the recipe (`generalise --validation FACTOR`): a
    /// validation set, not a held-out one.
    Validation,
    /// The run was fine-tuned on this setting (`--shifts-of` with the run's own training
    /// generator, or `--fine-tuned-on FACTOR`): in domain.
    FineTuned,
}

/// Whether the training augmentation `aug` (on when `enabled`) emulates a held-out `shift`
/// of `base` with a geometric change the row's factor names — a zoom with the depths
/// following it is a camera `s` times as far (so the jittered distances times
/// `[1 − zoom, 1 + zoom]`), an image rotation a camera roll (the jitter plus `rotate_deg`) —
/// and if so, what it emulates, in words. Photometric augmentations are not matched
/// against the light, exposure and noise rows: they change the picture, not the generator's
/// factor.
pub fn emulated_by(
    aug: &AugmentSpec,
    enabled: bool,
    base: &SynthConfig,
    shift: &Shift,
) -> Option<String> {
    if !enabled || !shift.held_out {
        return None;
    }
    match shift.factor {
        "camera distance" if aug.depth_follows_zoom && aug.zoom > 0.0 => {
            let d = shift.config.camera_distance_mm;
            let j = 3.0 * base.pose_jitter_mm;
            let lo = (base.camera_distance_mm - j) * (1.0 - aug.zoom);
            let hi = (base.camera_distance_mm + j) * (1.0 + aug.zoom);
            (lo..=hi).contains(&d).then(|| {
                format!(
                    "the zoom of ± {:.0} % with the depths following it emulates {lo:.0}–{hi:.0} mm",
                    100.0 * aug.zoom
                )
            })
        }
        "focal length" if aug.zoom > 0.0 => {
            // A zoom scales the image as a longer or shorter lens does (with the depths
            // following it, it adds a distance change, but the pixel scale is the lens's).
            let f = shift.config.focal_scale / base.focal_scale;
            ((f - 1.0).abs() <= aug.zoom).then(|| {
                format!(
                    "the zoom of ± {:.0} % scales the image as a lens up to {:.0} % longer or \
                     shorter does",
                    100.0 * aug.zoom,
                    100.0 * aug.zoom
                )
            })
        }
        "camera roll" if aug.rotate_deg > 0.0 => {
            let reach = base.pose_jitter_deg + aug.rotate_deg;
            let roll = (shift.config.camera_roll_deg - base.camera_roll_deg).abs();
            (roll <= reach).then(|| {
                format!(
                    "the image rotation of ± {}° on the jitter's ± {}° emulates ± {reach}°",
                    aug.rotate_deg, base.pose_jitter_deg
                )
            })
        }
        _ => None,
    }
}

/// The 95 % bootstrap interval of `mean(shifted) / mean(base)`: [`BOOTSTRAP_RESAMPLES`]
/// resamples of the scenes with replacement, percentiles 2.5 and 97.5. The sets are paired
/// — every set draws scene `i`'s pose from the same seed — so one resample takes the same
/// scenes from both, and the interval shows how far the ratio moves with the draw of scenes
/// alone (not with the training seed). Deterministic in `seed`. `None` when the sets differ
/// in length, are empty, or the base's resampled mean can be 0.
pub fn ratio_interval(base: &[f32], shifted: &[f32], seed: u64) -> Option<[f64; 2]> {
    use rand::{Rng, SeedableRng};
    let n = base.len();
    if n == 0 || shifted.len() != n {
        return None;
    }
    let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(seed);
    let mut ratios = Vec::with_capacity(BOOTSTRAP_RESAMPLES);
    for _ in 0..BOOTSTRAP_RESAMPLES {
        let (mut b, mut s) = (0.0f64, 0.0f64);
        for _ in 0..n {
            let i = rng.random_range(0..n);
            b += f64::from(base[i]);
            s += f64::from(shifted[i]);
        }
        if b <= 0.0 || !b.is_finite() || !s.is_finite() {
            return None;
        }
        ratios.push(s / b);
    }
    ratios.sort_by(f64::total_cmp);
    let at =
        |q: f64| ratios[((q * (ratios.len() - 1) as f64).round() as usize).min(ratios.len() - 1)];
    Some([at(0.025), at(0.975)])
}

impl Row {
    /// Whether this row meets the held-out goal against the in-domain figure.
    pub fn meets_goal(&self, in_domain: &Metrics) -> bool {
        let m = &self.metrics;
        m.angle_mae_deg <= GOAL_ANGLE_RATIO * in_domain.angle_mae_deg
            && m.angle_mae_deg <= GOAL_ANGLE_DEG
            && m.radius_mae_mm <= GOAL_RADIUS_MM
    }
}

/// A generalisation report: the in-domain row first, then one row per shift.
#[derive(Debug, Clone, Serialize, Deserialize)]
pub struct Report {
    /// The run evaluated.
    pub run: PathBuf,
    /// Its task, variant and training data, in words.
    pub trained_on: String,
    /// Scenes per evaluation set.
    pub scenes: usize,
    /// The evaluation sets' seed.
    pub seed: u64,
    /// The rows, in-domain first.
    pub rows: Vec<Row>,
    /// Where it came from: the commit, CPU and command of this evaluation, the hashes of the
    /// run's config and weights (absent in reports written before it existed).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub record: Option<crate::report::RunRecord>,
}

impl Report {
    /// The in-domain row's figures.
    pub fn in_domain(&self) -> Option<&Metrics> {
        self.rows.first().map(|r| &r.metrics)
    }

    /// The report as Markdown: one table, the goal checked per row.
    pub fn markdown(&self, provenance: &Provenance) -> String {
        let mut s = format!(
            "# Generalisation of `{}`\n\n\
             Trained on: {}. Each row evaluates it on {} new synthetic scenes (seed {}) that \
             differ from its training data in one factor; *in domain* changes none. One patch \
             per scene (the nominal window, as `infer` sees). *Held out*: at least half of the \
             evaluated range lies outside what the training data randomised over. Goal of a held-out factor: \
             angle MAE ≤ {GOAL_ANGLE_RATIO}x in domain and ≤ {GOAL_ANGLE_DEG}°, radius MAE ≤ \
             {GOAL_RADIUS_MM} mm. In brackets: the 95 % bootstrap interval of the ratio \
             ({BOOTSTRAP_RESAMPLES} resamples of the scenes, paired across sets) — how far \
             the draw of scenes alone moves it; the training seed moves it further.\n\n\
             Commit `{}`, CPU {}; `{}`.\n\n",
            self.run.display(),
            self.trained_on,
            self.scenes,
            self.seed,
            provenance.commit,
            provenance.cpu,
            provenance.command,
        );
        s.push_str(
            "| factor | trained on | evaluated on | held out | angle MAE | x in domain (95 % interval) | radius MAE \
             | in/out | goal |\n|---|---|---|---|---|---|---|---|---|\n",
        );
        let Some(base) = self.in_domain().copied() else {
            return s;
        };
        // [inside the training ranges, held out] x [missed, met]; held-out rows the
        // augmentation emulates, validation rows and fine-tuned rows counted apart.
        let mut counts = [[0usize; 2]; 2];
        let mut undecided = 0usize;
        let mut emulated = [0usize; 2];
        let mut validation = [0usize; 2];
        let mut fine_tuned = 0usize;
        for (i, r) in self.rows.iter().enumerate() {
            let m = &r.metrics;
            let met = r.meets_goal(&base);
            let held_out = r.held_out && r.label.is_none() && r.emulated.is_none();
            if i > 0 {
                match (r.label, &r.emulated) {
                    (Some(RowLabel::FineTuned), _) => fine_tuned += 1,
                    (Some(RowLabel::Validation), _) => validation[usize::from(met)] += 1,
                    (None, Some(_)) if r.held_out => emulated[usize::from(met)] += 1,
                    _ => counts[usize::from(r.held_out)][usize::from(met)] += 1,
                }
            }
            // Whether the draw of scenes alone could move the ratio across the goal.
            let unsure = r
                .angle_ratio_ci95
                .is_some_and(|[lo, hi]| lo <= GOAL_ANGLE_RATIO && GOAL_ANGLE_RATIO <= hi);
            if i > 0 && held_out && unsure {
                undecided += 1;
            }
            let goal = match (i, r.label, met, unsure) {
                (0, _, _, _) | (_, Some(RowLabel::FineTuned), _, _) => "—",
                (_, _, true, false) => "met",
                (_, _, true, true) => "met (1.5x in the interval)",
                (_, _, false, false) => "**missed**",
                (_, _, false, true) => "**missed** (1.5x in the interval)",
            };
            let ratio = m.angle_mae_deg / base.angle_mae_deg.max(1e-9);
            let ratio = match (i, r.angle_ratio_ci95) {
                (0, _) | (_, None) => format!("{ratio:.2}"),
                (_, Some([lo, hi])) => format!("{ratio:.2} ({lo:.2}–{hi:.2})"),
            };
            let held = match (i, r.label, r.held_out, &r.emulated) {
                (0, _, _, _) => "—".to_owned(),
                (_, Some(RowLabel::FineTuned), _, _) => "no: in domain (fine-tuned)".to_owned(),
                (_, Some(RowLabel::Validation), _, _) => {
                    "no: validation (chose the recipe)".to_owned()
                }
                (_, None, true, None) => "yes".to_owned(),
                (_, None, true, Some(how)) => format!("by the generator; {how}"),
                (_, None, false, _) => "no (in range)".to_owned(),
            };
            s.push_str(&format!(
                "| {} | {} | {} | {held} | {:.2}° | {ratio} | {:.3} mm | {:.1} % | {goal} |\n",
                r.factor,
                r.trained,
                r.evaluated,
                m.angle_mae_deg,
                m.radius_mae_mm,
                100.0 * m.inout.accuracy(),
            ));
        }
        let worst = self
            .rows
            .iter()
            .skip(1)
            .filter(|r| r.held_out && r.label.is_none() && r.emulated.is_none())
            .max_by(|a, b| a.metrics.angle_mae_deg.total_cmp(&b.metrics.angle_mae_deg));
        let [inside, held] = counts;
        let of = |[missed, met]: [usize; 2], what: &str| {
            format!("{what}: {met} of {} meet the goal", missed + met)
        };
        let mut parts = vec![of(held, "held out")];
        if emulated[0] + emulated[1] > 0 {
            parts.push(of(
                emulated,
                "emulated by the training augmentation (not held out)",
            ));
        }
        if validation[0] + validation[1] > 0 {
            parts.push(of(
                validation,
                "validation (chose the recipe, not held out)",
            ));
        }
        if fine_tuned > 0 {
            parts.push(format!("in domain (fine-tuned): {fine_tuned}"));
        }
        if inside[0] + inside[1] > 0 {
            parts.push(of(inside, "inside the training ranges"));
        }
        s.push('\n');
        s.push_str(&parts.join("; "));
        if undecided > 0 {
            s.push_str(&format!(
                "; for {undecided} of the {} held out, {GOAL_ANGLE_RATIO}x lies inside the 95 % \
                 interval of the ratio, so another draw of scenes could turn the verdict",
                held[0] + held[1]
            ));
        }
        if let Some(w) = worst {
            s.push_str(&format!(
                "; the worst held out is {} → {} ({:.2}°, {:.1}x in domain)",
                w.factor,
                w.evaluated,
                w.metrics.angle_mae_deg,
                w.metrics.angle_mae_deg / base.angle_mae_deg.max(1e-9)
            ));
        }
        s.push_str(".\n");
        s
    }
}

/// Whether the factor `name` of `--validation` / `--fine-tuned-on` names `shift`'s row: its
/// own factor, `renderer` for every row the second renderer (or, for a run of the second
/// renderer, pih's generator) draws and the run did not train on (`own`; the placement rows
/// too: a renderer that chose a recipe is not held out at any placement), and
/// [`THIRD_RENDERER`] for every row the third renderer draws.
fn names(name: &str, shift: &Shift, own: Renderer) -> bool {
    let third = shift.renderer == Renderer::Rastercell;
    name == shift.factor
        || (name == "renderer" && shift.renderer != own && !third)
        || (name == THIRD_RENDERER && third)
}

/// Whether `--only NAME` keeps `shift`'s row: its factor, or the short name of the renderer
/// that draws it (`altcell`, `rastercell`, `pih`).
fn keeps(name: &str, shift: &Shift) -> bool {
    name == shift.factor || name == shift.renderer.short_name()
}

/// How `generalise` runs.
#[derive(Debug, Clone)]
pub struct GeneraliseOptions {
    /// Scenes per evaluation set.
    pub scenes: usize,
    /// Folder of the synthetic-data cache's `datasets/`.
    pub runs_dir: PathBuf,
    /// Backend of the evaluation.
    pub backend: Backend,
    /// Show progress bars.
    pub progress: bool,
    /// Evaluation batch size.
    pub batch_size: usize,
    /// The evaluation sets' seed; `None` = the training seed + [`EVAL_SEED_OFFSET`]. Give
    /// another to measure a model on sets that did not choose it (a recipe picked by its
    /// table is measured again on fresh sets).
    pub seed: Option<u64>,
    /// Shift this run's training generator instead of the evaluated run's: e.g. a model
    /// fine-tuned on a shifted setting, measured on the sets of the run it started from.
    /// Rows whose set the evaluated run's own `[data.synth]` generator draws (up to the
    /// scene count and seed) are marked in domain (fine-tuned).
    pub shifts_of: Option<PathBuf>,
    /// Factors (`renderer`, `camera distance`, ...) the evaluated run was fine-tuned on, for
    /// a run that trained on a dataset on disk (which records no generator to compare): their
    /// rows are marked in domain (fine-tuned). Needed with `shifts_of` for such a run.
    pub fine_tuned_on: Vec<String>,
    /// Factors whose rows were used to choose the recipe: marked validation, not held out.
    pub validation: Vec<String>,
    /// Evaluate only the in-domain set and the rows of these factors or drawn by these
    /// renderers (`rastercell`, `altcell`); empty = every row. A kept row's figures, set and
    /// interval are those of a full run.
    pub only: Vec<String>,
    /// The commit, CPU and command, recorded in the report.
    pub provenance: Provenance,
}

/// Evaluates the finished run at `run` on its in-domain set and every shift of
/// [`shifts`]. The run must have trained on synthetic data (`[data.synth]`).
pub fn generalise(run: &Path, options: &GeneraliseOptions) -> Result<Report, TrainError> {
    let run_dir = RunDir::at(run);
    let loaded = LoadedConfig::load(&run_dir.file("config.toml"), &[])?;
    let reference = options.shifts_of.as_deref().unwrap_or(run);
    let reference_config = RunDir::at(reference).file("config.toml");
    let shifted = LoadedConfig::load(&reference_config, &[])?;
    let Some(section) = shifted.config.data.synth.as_ref() else {
        return Err(TrainError::Run {
            dir: reference.to_path_buf(),
            reason: "trained on a dataset on disk, not on `[data.synth]`: there is no generator \
                     to shift (evaluate it on other data with `train eval --data DIR`)"
                .into(),
        });
    };
    if options.scenes == 0 {
        return Err(TrainError::InvalidConfig {
            path: run_dir.file("config.toml"),
            key: "--scenes".into(),
            reason: "must be at least 1".into(),
        });
    }
    let base = section.to_synth_config();
    let device = options.backend.device()?;
    let (manifest, model) = run_dir.load_model(&device)?;
    if manifest.task != base.task {
        return Err(TrainError::Run {
            dir: run.to_path_buf(),
            reason: format!(
                "is a {:?} model; the shifts of {} are {:?} scenes",
                manifest.task,
                reference.display(),
                base.task
            ),
        });
    }
    let c = &loaded.config;
    let mut trained_on = format!(
        "{:?} task, `{}` network, {} scenes of {} depth, {} background (`{}`)",
        base.task,
        c.model.variant.name(),
        base.n,
        sensors(&base),
        format!("{:?}", base.background).to_lowercase(),
        reference_config.display()
    );
    if section.renderer() != Renderer::Pih {
        trained_on = format!("{trained_on}, drawn by {}", section.renderer().name());
    }
    if options.shifts_of.is_some() {
        trained_on = format!(
            "`{}` (its own training data: `{}`), on the shifts of another run's training \
             data: {trained_on}",
            run.display(),
            run_dir.file("config.toml").display()
        );
    }
    let mut rows = Vec::new();
    let seed = options
        .seed
        .unwrap_or_else(|| base.seed.wrapping_add(EVAL_SEED_OFFSET));
    let all = shifts_drawn_by(&base, section.renderer(), options.scenes, seed);
    let factors: Vec<&str> = all.iter().skip(1).map(|s| s.factor).collect();
    let mut drawn_by: Vec<&str> = Vec::new();
    for s in &all[1..] {
        if !drawn_by.contains(&s.renderer.short_name()) {
            drawn_by.push(s.renderer.short_name());
        }
    }
    for (flag, names, renderers) in [
        ("--validation", &options.validation, &[][..]),
        ("--fine-tuned-on", &options.fine_tuned_on, &[][..]),
        ("--only", &options.only, &drawn_by[..]),
    ] {
        if let Some(bad) = names.iter().find(|n| {
            (n.as_str() != "none" || flag == "--only")
                && !factors.contains(&n.as_str())
                && !renderers.contains(&n.as_str())
        }) {
            let mut known: Vec<String> = Vec::new();
            for f in &factors {
                if !known.iter().any(|k| k == f) {
                    known.push((*f).to_owned());
                }
            }
            known.extend(renderers.iter().map(|r| format!("{r} (its rows)")));
            return Err(TrainError::InvalidConfig {
                path: run_dir.file("config.toml"),
                key: flag.into(),
                reason: format!(
                    "no row has the factor {bad:?}; the factors: {}",
                    known.join(", ")
                ),
            });
        }
    }
    // What the evaluated run itself trained on, when it is not the generator shifted.
    let own_generator = match (&options.shifts_of, &c.data.synth) {
        (None, _) => None,
        (Some(_), Some(own)) => Some(own.to_synth_config()),
        (Some(_), None) if options.fine_tuned_on.is_empty() => {
            return Err(TrainError::Run {
                dir: run.to_path_buf(),
                reason: format!(
                    "trained on a dataset on disk ({}), which records no generator to compare \
                     with the shifts of {}: name the factors it was fine-tuned on with \
                     `--fine-tuned-on FACTOR` (e.g. renderer), or `--fine-tuned-on none`",
                    c.data
                        .path
                        .as_ref()
                        .map_or_else(|| "?".into(), |p| p.display().to_string()),
                    reference.display()
                ),
            });
        }
        (Some(_), None) => None,
    };
    let same_generator = |a: &SynthConfig, b: &SynthConfig| {
        SynthConfig {
            n: 0,
            seed: 0,
            ..a.clone()
        } == SynthConfig {
            n: 0,
            seed: 0,
            ..b.clone()
        }
    };
    let mut base_errors: Option<Vec<(usize, f32)>> = None;
    for (i, shift) in all.iter().enumerate() {
        if i > 0 && !options.only.is_empty() && !options.only.iter().any(|n| keeps(n, shift)) {
            continue;
        }
        let dir = crate::datasets::synthesise_with(
            &shift.config,
            shift.renderer,
            &options.runs_dir,
            options.progress,
        )?;
        let ds = Arc::new(Dataset::open(&dir)?);
        let indices = (0..ds.len()).collect();
        let records = predict(
            &model,
            ds,
            indices,
            &manifest.preprocess,
            1,
            options.batch_size,
            2,
            manifest.r_max_mm,
            manifest.eval.threshold,
            &device,
        )?;
        let m = metrics(&records, manifest.in_threshold_mm);
        // Angle errors in scene order, for the paired interval of the ratio.
        let mut errors: Vec<(usize, f32)> = records
            .iter()
            .map(|r| (r.index, r.angle_error_deg()))
            .collect();
        errors.sort_by_key(|e| e.0);
        let angle_ratio_ci95 = match &base_errors {
            None => {
                base_errors = Some(errors);
                None
            }
            Some(base) if base.iter().map(|e| e.0).eq(errors.iter().map(|e| e.0)) => {
                let pick = |v: &[(usize, f32)]| v.iter().map(|e| e.1).collect::<Vec<f32>>();
                ratio_interval(&pick(base), &pick(&errors), seed ^ i as u64)
            }
            Some(_) => None,
        };
        log::info!(
            "[{}/{}] {} {} → {}: angle {:.2} deg, radius {:.3} mm, in/out {:.1} %",
            i + 1,
            all.len(),
            shift.factor,
            shift.trained,
            shift.evaluated,
            m.angle_mae_deg,
            m.radius_mae_mm,
            100.0 * m.inout.accuracy()
        );
        rows.push(Row {
            factor: shift.factor.into(),
            trained: shift.trained.clone(),
            evaluated: shift.evaluated.clone(),
            held_out: shift.held_out,
            data: dir,
            metrics: m,
            angle_ratio_ci95,
            emulated: emulated_by(&c.augment.spec, c.augment.enabled, &base, shift),
            label: if i == 0 {
                None
            } else if options
                .fine_tuned_on
                .iter()
                .any(|f| names(f, shift, all[0].renderer))
                || own_generator.as_ref().is_some_and(|own| {
                    shift.renderer == Renderer::Pih && same_generator(own, &shift.config)
                })
            {
                Some(RowLabel::FineTuned)
            } else if options
                .validation
                .iter()
                .any(|f| names(f, shift, all[0].renderer))
            {
                Some(RowLabel::Validation)
            } else {
                None
            },
        });
    }
    Ok(Report {
        run: run.to_path_buf(),
        trained_on,
        scenes: options.scenes,
        seed,
        rows,
        record: Some(crate::report::RunRecord {
            provenance: options.provenance.clone(),
            ..crate::report::RunRecord::of(&run_dir)?
        }),
    })
}

/// Writes `generalisation.md` and `generalisation.json` into `out` (atomically).
pub fn write(report: &Report, provenance: &Provenance, out: &Path) -> Result<PathBuf, TrainError> {
    std::fs::create_dir_all(out).map_err(|e| TrainError::io(out, e))?;
    let md = out.join("generalisation.md");
    data::write_atomic(&md, report.markdown(provenance).as_bytes())?;
    let json = serde_json::to_vec_pretty(report).map_err(|e| TrainError::Run {
        dir: out.to_path_buf(),
        reason: format!("serialising the report: {e}"),
    })?;
    data::write_atomic(&out.join("generalisation.json"), &json)?;
    Ok(md)
}

#[cfg(test)]
mod tests {
    use super::*;
    use data::{CameraKind, Task};

    #[test]
    fn every_shift_changes_exactly_its_factor() {
        let base = SynthConfig::for_task(Task::MedicalPipe, CameraKind::Stereo);
        let all = shifts(&base, 300, EVAL_SEED_OFFSET);
        let own = &all[0].config;
        assert_eq!(own.n, 300);
        assert_eq!(own.seed, EVAL_SEED_OFFSET);
        // The in-domain set differs from training only in size and seed.
        assert_eq!(
            SynthConfig {
                n: base.n,
                seed: base.seed,
                ..own.clone()
            },
            base
        );
        // The renderer row changes the renderer alone; the rows after it are the placement
        // rows again on that renderer, each changing its placement factor alone.
        let r = all.iter().position(|s| s.factor == "renderer").unwrap();
        assert_eq!(
            (all[r].renderer, &all[r].config, all[r].held_out),
            (Renderer::Altcell, own, true)
        );
        let placement = |renderer: Renderer| -> Vec<(&str, f32, f32, f32)> {
            all.iter()
                .filter(|s| s.renderer == renderer && s.factor != "renderer")
                .filter(|s| ["camera distance", "camera tilt", "focal length"].contains(&s.factor))
                .map(|s| {
                    (
                        s.factor,
                        s.config.camera_distance_mm,
                        s.config.camera_tilt_deg,
                        s.config.focal_scale,
                    )
                })
                .collect()
        };
        let (d, t) = (base.camera_distance_mm, base.camera_tilt_deg);
        let expected = vec![
            ("camera distance", 70.0, t, 1.0),
            ("camera distance", 75.0, t, 1.0),
            ("camera distance", 100.0, t, 1.0),
            ("camera tilt", d, t - 8.0, 1.0),
            ("camera tilt", d, t + 8.0, 1.0),
            ("focal length", d, t, 0.9),
            ("focal length", d, t, 1.1),
        ];
        assert_eq!(placement(Renderer::Pih), expected);
        assert_eq!(placement(Renderer::Altcell), expected);
        assert_eq!(placement(Renderer::Rastercell), expected);
        // Then the third renderer, its nominal set and the placements, every row held out.
        let t = all.iter().position(|s| s.factor == THIRD_RENDERER).unwrap();
        assert_eq!((t, all.len()), (r + 8, r + 16));
        assert_eq!(
            (all[t].renderer, &all[t].config, all[t].held_out),
            (Renderer::Rastercell, own, true)
        );
        for s in &all[t + 1..] {
            assert_eq!(s.renderer, Renderer::Rastercell);
            assert!(s.held_out && s.evaluated.ends_with(", rastercell"));
            assert_ne!(&s.config, own, "{} changes nothing", s.factor);
        }
        for s in &all[r + 1..t] {
            assert_eq!(s.renderer, Renderer::Altcell);
            assert!(
                s.held_out && s.evaluated.ends_with("altcell"),
                "{}",
                s.evaluated
            );
            assert_ne!(&s.config, own, "{} changes nothing", s.factor);
        }
        for s in &all[1..r] {
            assert_eq!(s.renderer, Renderer::Pih);
            assert_ne!(&s.config, own, "{} changes nothing", s.factor);
            assert_eq!((s.config.n, s.config.seed), (own.n, own.seed));
            assert!(
                data::SyntheticCell::new(s.config.clone()).is_ok(),
                "{}",
                s.factor
            );
        }
        let factors: Vec<&str> = all.iter().map(|s| s.factor).collect();
        for f in [
            "depth camera",
            "background",
            "key light",
            "exposure",
            "image noise",
            "part colours",
            "part geometry",
            "peg bend",
            "camera distance",
            "camera tilt",
            "camera roll",
            "hand-eye error",
        ] {
            assert!(factors.contains(&f), "{f} missing from {factors:?}");
        }
        let cam = all.iter().find(|s| s.factor == "depth camera");
        assert!(cam.is_some_and(|s| s.config.camera == CameraKind::Lidar));
        assert!(
            all[1..]
                .iter()
                .all(|s| s.held_out || s.factor == "hand-eye error")
        );
        // What the training data randomised over is not held out.
        let mixed = SynthConfig {
            other_sensor_fraction: 0.5,
            light_intensity: [0.3, 2.6],
            ..base.clone()
        };
        let mixed = shifts(&mixed, 300, 5);
        let cams: Vec<&Shift> = mixed
            .iter()
            .filter(|s| s.factor == "depth camera")
            .collect();
        assert_eq!(cams.len(), 2, "stereo only and lidar only");
        assert!(
            cams.iter()
                .all(|s| !s.held_out && s.config.other_sensor_fraction == 0.0)
        );
        assert!(
            mixed
                .iter()
                .filter(|s| s.factor == "key light")
                .all(|s| !s.held_out)
        );
        assert!(
            mixed
                .iter()
                .filter(|s| s.factor == "exposure")
                .all(|s| s.held_out)
        );
        // A rigid task has no bend to shift.
        let rigid = shifts(
            &SynthConfig::for_task(Task::ClassicPih, CameraKind::Lidar),
            10,
            5,
        );
        assert!(rigid.iter().all(|s| s.factor != "peg bend"));
        assert!(
            rigid
                .iter()
                .any(|s| s.factor == "depth camera" && s.config.camera == CameraKind::Stereo)
        );
    }

    #[test]
    fn a_run_on_both_renderers_has_no_held_out_renderer_but_its_placements() {
        let base = SynthConfig::for_task(Task::MedicalPipe, CameraKind::Stereo);
        let mixed = Renderer::with_altcell_fraction(0.5);
        assert_eq!(
            mixed,
            Renderer::Mixed {
                altcell_per_mille: 500
            }
        );
        assert_eq!(Renderer::with_altcell_fraction(0.0), Renderer::Pih);
        assert_eq!(Renderer::with_altcell_fraction(1.0), Renderer::Altcell);
        let all = shifts_drawn_by(&base, mixed, 50, 3);
        // In domain and every factor's set: drawn as the run's own data was.
        let r = all.iter().position(|s| s.factor == "renderer").unwrap();
        assert!(all[..r].iter().all(|s| s.renderer == mixed));
        // Each renderer alone, neither held out: the run saw both.
        let alone: Vec<(Renderer, bool)> = all
            .iter()
            .filter(|s| s.factor == "renderer")
            .map(|s| (s.renderer, s.held_out))
            .collect();
        assert_eq!(alone, [(Renderer::Altcell, false), (Renderer::Pih, false)]);
        // The placements again on the second renderer, held out by their placement alone.
        let t = all.iter().position(|s| s.factor == THIRD_RENDERER).unwrap();
        let again: Vec<&Shift> = all[r + 2..t].iter().collect();
        assert_eq!(again.len(), 7);
        assert!(again.iter().all(|s| s.renderer == Renderer::Altcell));
        assert!(
            again.iter().all(|s| s.held_out),
            "70/75/100 mm, ±8°, ±10 % are outside"
        );
        // A run of the second renderer alone: pih's generator is its held-out renderer.
        let alt = shifts_drawn_by(&base, Renderer::Altcell, 50, 3);
        let rows: Vec<(Renderer, bool)> = alt
            .iter()
            .filter(|s| s.factor == "renderer")
            .map(|s| (s.renderer, s.held_out))
            .collect();
        assert_eq!(rows, [(Renderer::Pih, true)]);
        let t = alt.iter().position(|s| s.factor == THIRD_RENDERER).unwrap();
        assert_eq!(alt[t - 1].renderer, Renderer::Pih);
        // The third renderer is held out for both runs: neither trained on it.
        for run in [&all, &alt] {
            let third: Vec<&Shift> = run
                .iter()
                .filter(|s| s.renderer == Renderer::Rastercell)
                .collect();
            assert_eq!(third.len(), 8);
            assert!(third.iter().all(|s| s.held_out));
        }
    }

    #[test]
    fn only_keeps_a_factor_or_a_renderer_and_validation_keeps_the_renderers_apart() {
        let base = SynthConfig::for_task(Task::MedicalPipe, CameraKind::Stereo);
        let all = shifts(&base, 20, 3);
        let own = all[0].renderer;
        let kept = |name: &str| all.iter().filter(|s| keeps(name, s)).count();
        assert_eq!(kept("rastercell"), 8);
        assert_eq!(kept("altcell"), 8);
        assert_eq!(kept(THIRD_RENDERER), 1);
        assert_eq!(kept("camera tilt"), 6, "on each of the three renderers");
        // `renderer` (the second renderer, which chose recipes) never names the third's rows;
        // `third renderer` names all of them and nothing else.
        for s in &all[1..] {
            let third = s.renderer == Renderer::Rastercell;
            assert_eq!(names(THIRD_RENDERER, s, own), third, "{}", s.evaluated);
            assert_eq!(
                names("renderer", s, own),
                s.renderer == Renderer::Altcell,
                "{}",
                s.evaluated
            );
        }
    }

    #[test]
    fn rows_the_augmentation_emulates_are_named_and_counted_apart() {
        let mut base = SynthConfig::for_task(Task::MedicalPipe, CameraKind::Stereo);
        base.pose_jitter_mm = 2.0;
        base.pose_jitter_deg = 4.0;
        let all = shifts(&base, 10, 1);
        let find = |f: &str, e: &str| {
            all.iter()
                .find(|s| s.factor == f && s.evaluated == e)
                .unwrap_or_else(|| panic!("no {f} {e}"))
        };
        let (near, far, roll) = (
            find("camera distance", "75 mm"),
            find("camera distance", "100 mm"),
            find("camera roll", "6°"),
        );
        // The 88 mm mount, ± 6 mm: a ± 5 % zoom reaches 78.9–98.7 mm, ± 15 % 69.7–108.1 mm.
        let zoom = |zoom, follows| AugmentSpec {
            zoom,
            depth_follows_zoom: follows,
            rotate_deg: 0.0,
            ..AugmentSpec::default()
        };
        assert_eq!(emulated_by(&zoom(0.05, true), true, &base, near), None);
        assert_eq!(emulated_by(&zoom(0.05, true), true, &base, far), None);
        let wide = zoom(0.15, true);
        for s in [near, far] {
            let how = emulated_by(&wide, true, &base, s).unwrap_or_default();
            assert!(how.contains("± 15 %") && how.contains("70–108 mm"), "{how}");
            // A zoom that leaves the depths absolute is no camera-distance change; nor is an
            // augmentation that is off.
            assert_eq!(emulated_by(&zoom(0.15, false), true, &base, s), None);
            assert_eq!(emulated_by(&wide, false, &base, s), None);
        }
        assert_eq!(emulated_by(&wide, true, &base, roll), None);
        // The default ± 4° rotation on the ± 4° jitter reaches a 6° roll; ± 1° does not.
        let rot = |rotate_deg| AugmentSpec {
            rotate_deg,
            ..AugmentSpec::default()
        };
        assert!(emulated_by(&rot(4.0), true, &base, roll).is_some());
        assert_eq!(emulated_by(&rot(1.0), true, &base, roll), None);
        // A zoom of ± 15 % scales the image as a lens 10 % longer or shorter does, with the
        // depths following it or not; ± 5 % does not reach it.
        for e in ["-10 %", "+10 %"] {
            let lens = find("focal length", e);
            assert!(emulated_by(&wide, true, &base, lens).is_some(), "{e}");
            assert!(emulated_by(&zoom(0.15, false), true, &base, lens).is_some());
            assert_eq!(emulated_by(&zoom(0.05, true), true, &base, lens), None);
        }
        // Only held-out rows are matched, and only geometric factors.
        assert!(
            all.iter()
                .filter(|s| !matches!(s.factor, "camera distance" | "camera roll" | "focal length"))
                .all(|s| emulated_by(&wide, true, &base, s).is_none())
        );
        // The table says so in the row and counts those rows apart.
        let rows = vec![
            table_row("in domain", 6.0, None, None),
            table_row("near", 6.5, None, Some("the zoom emulates it")),
            table_row("far", 9.5, None, Some("the zoom emulates it too")),
            table_row("bend", 7.0, None, None),
        ];
        let json = serde_json::to_string(&rows[3]).unwrap_or_default();
        assert!(!json.contains("emulated"), "{json}");
        let md = table_markdown(rows);
        assert!(
            md.contains("| near | a | b | by the generator; the zoom emulates it | 6.50° |"),
            "{md}"
        );
        assert!(
            md.contains(
                "held out: 1 of 1 meet the goal; emulated by the training augmentation (not \
                 held out): 1 of 2 meet the goal"
            ),
            "{md}"
        );
        // A validation row and a fine-tuned row are named so and not counted as held out; the
        // worst held-out row is not one of them.
        let mut chose = table_row("renderer", 9.4, None, None);
        chose.label = Some(RowLabel::Validation);
        let mut own = table_row("camera distance", 5.0, None, None);
        own.label = Some(RowLabel::FineTuned);
        let md = table_markdown(vec![
            table_row("in domain", 6.0, None, None),
            chose,
            own,
            table_row("bend", 7.0, None, None),
        ]);
        assert!(
            md.contains("| renderer | a | b | no: validation (chose the recipe) | 9.40° |"),
            "{md}"
        );
        assert!(
            md.contains("| camera distance | a | b | no: in domain (fine-tuned) | 5.00° |"),
            "{md}"
        );
        assert!(
            md.contains(
                "held out: 1 of 1 meet the goal; validation (chose the recipe, not held \
                 out): 0 of 1 meet the goal; in domain (fine-tuned): 1; the worst held out \
                 is bend"
            ),
            "{md}"
        );
    }

    /// A held-out row of the given angle MAE (radius 0.3 mm) for the table's tests.
    fn table_row(factor: &str, angle: f64, ci: Option<[f64; 2]>, emulated: Option<&str>) -> Row {
        Row {
            factor: factor.into(),
            trained: "a".into(),
            evaluated: "b".into(),
            held_out: true,
            data: PathBuf::new(),
            metrics: Metrics {
                n: 300,
                angle_mae_deg: angle,
                angle_mae_eq51_deg: angle,
                radius_mae_mm: 0.3,
                inout: Default::default(),
            },
            angle_ratio_ci95: ci,
            emulated: emulated.map(str::to_owned),
            label: None,
        }
    }

    /// The Markdown of a report with these rows (the first is in domain).
    fn table_markdown(rows: Vec<Row>) -> String {
        let report = Report {
            run: PathBuf::from("runs/x"),
            trained_on: "t".into(),
            scenes: 300,
            seed: 1,
            rows,
            record: None,
        };
        report.markdown(&Provenance {
            commit: "c".into(),
            cpu: "cpu".into(),
            command: "cmd".into(),
        })
    }

    #[test]
    fn goal_needs_ratio_degrees_and_radius() {
        let m = |a: f64, r: f64| Metrics {
            n: 1,
            angle_mae_deg: a,
            angle_mae_eq51_deg: a,
            radius_mae_mm: r,
            inout: Default::default(),
        };
        let row = |a, r| Row {
            factor: "f".into(),
            trained: "a".into(),
            evaluated: "b".into(),
            held_out: true,
            data: PathBuf::new(),
            metrics: m(a, r),
            angle_ratio_ci95: None,
            emulated: None,
            label: None,
        };
        let base = m(6.0, 0.3);
        assert!(row(9.0, 0.9).meets_goal(&base));
        assert!(!row(9.1, 0.3).meets_goal(&base)); // > 1.5x
        assert!(!row(8.0, 1.1).meets_goal(&base)); // radius
        assert!(!row(10.5, 0.3).meets_goal(&m(8.0, 0.3))); // > 10 degrees
    }

    #[test]
    fn ratio_interval_is_paired_deterministic_and_covers_the_ratio() {
        let base: Vec<f32> = (0..300).map(|i| 2.0 + (i % 17) as f32).collect();
        // The same scenes: every resample's ratio is exactly 1.
        assert_eq!(ratio_interval(&base, &base, 1), Some([1.0, 1.0]));
        // Every error doubled: paired resamples keep the ratio at 2 exactly; unpaired ones
        // would not.
        let twice: Vec<f32> = base.iter().map(|e| 2.0 * e).collect();
        assert_eq!(ratio_interval(&base, &twice, 1), Some([2.0, 2.0]));
        // Noisy shifted errors: the interval holds the point ratio, has width, and repeats.
        let noisy: Vec<f32> = base
            .iter()
            .enumerate()
            .map(|(i, e)| e * 1.5 + ((i * 7919) % 13) as f32 - 6.0)
            .collect();
        let point = noisy.iter().sum::<f32>() / base.iter().sum::<f32>();
        let [lo, hi] = ratio_interval(&base, &noisy, 7).unwrap();
        assert!(
            lo < f64::from(point) && f64::from(point) < hi,
            "{lo} {point} {hi}"
        );
        assert!(hi - lo > 0.01 && hi - lo < 0.5, "{lo} {hi}");
        assert_eq!(ratio_interval(&base, &noisy, 7), Some([lo, hi]));
        assert_ne!(ratio_interval(&base, &noisy, 8), Some([lo, hi]));
        // Unpairable or degenerate sets have no interval.
        assert_eq!(ratio_interval(&base, &noisy[1..], 7), None);
        assert_eq!(ratio_interval(&[], &[], 7), None);
        assert_eq!(ratio_interval(&[0.0; 5], &[1.0; 5], 7), None);
    }

    #[test]
    fn the_table_flags_verdicts_the_draw_of_scenes_could_turn() {
        let md = table_markdown(vec![
            table_row("in domain", 6.0, None, None),
            table_row("near", 8.7, Some([1.36, 1.55]), None),
            table_row("far", 9.6, Some([1.51, 1.70]), None),
            table_row("sure", 6.6, Some([1.02, 1.18]), None),
        ]);
        assert!(md.contains("| 1.45 (1.36–1.55) |"), "{md}");
        assert!(md.contains("met (1.5x in the interval)"), "{md}");
        let line = |f: &str| md.lines().find(|l| l.starts_with(&format!("| {f} |")));
        assert!(
            line("far").is_some_and(
                |l| l.contains("| 1.60 (1.51–1.70) |") && l.ends_with("| **missed** |")
            ),
            "{md}"
        );
        assert!(
            line("sure")
                .is_some_and(|l| l.contains("| 1.10 (1.02–1.18) |") && l.ends_with("| met |")),
            "{md}"
        );
        assert!(
            md.contains("held out: 2 of 3 meet the goal; for 1 of the 3 held out, 1.5x lies"),
            "{md}"
        );
    }
}
