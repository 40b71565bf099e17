//! `data view`: a dataset as a Rerun recording (feature `rerun`).

use std::path::Path;

use anyhow::{Context, Result, bail};
use data::{Dataset, Label, LabelProjector, Split};
use indicatif::{ProgressBar, ProgressStyle};
use recording::{Polar, Projection, Recorder, Scene};

/// Which scenes, and where else the recording goes.
pub struct Options {
    /// Only this split's scenes.
    pub split: Option<Split>,
    /// First scene (after the split filter).
    pub first: usize,
    /// Scenes to record.
    pub count: usize,
    /// A running viewer to stream to.
    pub viewer: Option<String>,
}

/// The label of a scene as [`recording`] draws it.
pub fn projection(p: &LabelProjector, alpha_deg: f32, r_mm: f32) -> Option<Projection> {
    p.project(Label { alpha_deg, r_mm }).map(|l| Projection {
        hole_px: [l.hole.0, l.hole.1],
        tip_px: [l.tip.0, l.tip.1],
        hole_radius_px: l.hole_radius_px,
    })
}

/// Records `options.count` scenes of the dataset at `dir` to `record`.
pub fn record(dir: &Path, record: &Path, options: &Options) -> Result<()> {
    let ds = Dataset::open(dir)?;
    let rows: Vec<usize> = match options.split {
        Some(s) => ds.split_indices(s),
        None => (0..ds.len()).collect(),
    };
    let rows: Vec<usize> = rows
        .into_iter()
        .skip(options.first)
        .take(options.count)
        .collect();
    if rows.is_empty() {
        bail!(
            "{}: no scenes to record ({} in the dataset, split {:?}, from {})",
            dir.display(),
            ds.len(),
            options.split,
            options.first
        );
    }
    let recorder = Recorder::create("pih_data_view", record, options.viewer.as_deref())?;
    let bar = ProgressBar::new(rows.len() as u64);
    bar.set_style(
        ProgressStyle::with_template(
            "{elapsed_precise} [{bar:40}] {pos}/{len} scenes (eta {eta})",
        )?
        .progress_chars("=> "),
    );
    let camera = ds.meta().camera.name();
    let mut projector: Option<((u32, u32), LabelProjector)> = None;
    for &i in &rows {
        let sample = &ds.samples()[i];
        let frame = ds.load_frame(i)?;
        let size = (frame.width, frame.height);
        if projector.as_ref().is_none_or(|(s, _)| *s != size) {
            let p = LabelProjector::new(ds.meta(), frame.width, frame.height)
                .context("the task's nominal camera")?;
            projector = Some((size, p));
        }
        let projection = projector
            .as_ref()
            .and_then(|(_, p)| projection(p, sample.alpha_deg, sample.r_mm));
        let (colour, depth) = recording::rgbd(
            frame.width,
            frame.height,
            &frame.rgb,
            frame.depth.as_deref(),
            frame.depth_scale_m,
        );
        recorder.scene(&Scene {
            index: i as u64,
            id: &sample.id,
            split: sample.effective_split().name(),
            camera,
            colour,
            depth,
            label: Polar::of(sample.alpha_deg, sample.r_mm),
            projection,
            window: None,
        })?;
        bar.inc(1);
    }
    bar.finish();
    let finished = recorder.finish()?;
    if let Some(why) = &finished.viewer_error {
        eprintln!("data view: the viewer did not get everything: {why}");
    }
    let path = finished.path;
    eprintln!(
        "recorded {} scenes of {} to {} (open it with `rerun {}`)",
        rows.len(),
        dir.display(),
        path.display(),
        path.display()
    );
    Ok(())
}
