//! `train eval --record` (feature `rerun`): an evaluation's worst frames by angle error and by
//! radius error as a Rerun recording, each frame with its label drawn, the network's window
//! and the estimate beside the label.

use anyhow::{Context, Result};
use data::{Dataset, Label, LabelProjector, Patch, PreprocessSpec};
use recording::{EvalFrame, Finished, Polar, Projection, Recorder, Rect};
use train::eval::Record;

use crate::EvalRecording;

/// The indices of `records`' worst `n`, by `error` (largest first; ties by dataset row).
fn worst(records: &[Record], n: usize, error: impl Fn(&Record) -> f32) -> Vec<usize> {
    let mut order: Vec<usize> = (0..records.len()).collect();
    order.sort_by(|&a, &b| {
        error(&records[b])
            .total_cmp(&error(&records[a]))
            .then(records[a].index.cmp(&records[b].index))
    });
    order.truncate(n);
    order
}

/// Writes the recording.
pub fn record(
    ds: &Dataset,
    records: &[Record],
    spec: &PreprocessSpec,
    r: &EvalRecording<'_>,
) -> Result<Finished> {
    let recorder = Recorder::create("pih_eval", r.path, r.viewer)?;
    let mut projector: Option<((u32, u32), LabelProjector)> = None;
    for (list, error) in [
        ("worst_angle", Record::angle_error_deg as fn(&Record) -> f32),
        ("worst_radius", Record::radius_error_mm),
    ] {
        for (rank, &k) in worst(records, r.worst, error).iter().enumerate() {
            let rec = &records[k];
            let sample = &ds.samples()[rec.index];
            let frame = ds.load_frame(rec.index)?;
            let size = (frame.width, frame.height);
            if projector.as_ref().is_none_or(|(s, _)| *s != size) {
                let p = LabelProjector::new(ds.meta(), frame.width, frame.height)
                    .context("the task's nominal camera")?;
                projector = Some((size, p));
            }
            let projection = projector.as_ref().and_then(|(_, p)| {
                p.project(Label {
                    alpha_deg: rec.alpha_true_deg,
                    r_mm: rec.r_true_mm,
                })
                .map(|l| Projection {
                    hole_px: [l.hole.0, l.hole.1],
                    tip_px: [l.tip.0, l.tip.1],
                    hole_radius_px: l.hole_radius_px,
                })
            });
            // The window the network saw (a frame without a scale was not evaluated).
            let w = Patch::window(spec, &frame, Some(&ds.meta().intrinsics))
                .unwrap_or_else(|_| Patch::nominal(spec, frame.width, frame.height));
            let (colour, depth) = recording::rgbd(
                frame.width,
                frame.height,
                &frame.rgb,
                frame.depth.as_deref(),
                frame.depth_scale_m,
            );
            recorder.eval_frame(&EvalFrame {
                list,
                rank: rank as u64,
                id: &sample.id,
                colour,
                depth,
                window: Some(Rect {
                    x: w.x0,
                    y: w.y0,
                    width: w.width,
                    height: w.height,
                }),
                label: Polar::of(rec.alpha_true_deg, rec.r_true_mm),
                projection,
                estimate: (
                    Polar::of(rec.alpha_deg, rec.r_mm),
                    f64::from(rec.confidence),
                ),
                error: (
                    f64::from(rec.angle_error_deg()),
                    f64::from(rec.radius_error_mm()),
                ),
            })?;
        }
    }
    Ok(recorder.finish()?)
}

#[cfg(test)]
mod tests {
    use super::*;

    fn record(index: usize, alpha_deg: f32, r_mm: f32) -> Record {
        Record {
            index,
            patch: 0,
            alpha_true_deg: 0.0,
            r_true_mm: 1.0,
            alpha_deg,
            alpha_eq51_deg: alpha_deg,
            r_mm,
            confidence: 0.5,
        }
    }

    #[test]
    fn the_worst_come_first_ties_by_row() {
        let rs = [
            record(0, 10.0, 1.0),
            record(1, 170.0, 1.5),
            record(2, 350.0, 3.0),
            record(3, 10.0, 1.2),
        ];
        // Angle errors 10, 170, 10, 10: 170 first, then rows 0, 2, 3 in order.
        assert_eq!(worst(&rs, 3, Record::angle_error_deg), vec![1, 0, 2]);
        // Radius errors 0, 0.5, 2, 0.2.
        assert_eq!(worst(&rs, 10, Record::radius_error_mm), vec![2, 1, 3, 0]);
    }
}
