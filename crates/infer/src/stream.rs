//! The estimation loop of `infer`: frames from a [`FrameSource`] through an [`Estimator`]
//! into JSON lines (stdout, a file, a [`Publisher`]), with a running summary.

use std::io::Write;
use std::time::Instant;

use model::decode::circular_error_deg;
use serde::Serialize;

use crate::{Estimator, FrameSource, InferError, InsertGate, Publisher};

/// What a stream did, measured.
#[derive(Debug, Clone, Copy, PartialEq, Serialize)]
pub struct StreamSummary {
    /// Frames read from the source.
    pub frames: usize,
    /// Frames rejected (typed error in their line).
    pub rejected: usize,
    /// Frames with ground truth that were estimated.
    pub scored: usize,
    /// Mean angle error on the circle over `scored`, degrees.
    pub angle_mae_deg: f64,
    /// Mean radius error over `scored`, mm.
    pub radius_mae_mm: f64,
    /// Frames per second over the whole stream (source time included).
    pub frames_per_s: f64,
    /// Median frame-to-estimate latency, ms.
    pub latency_p50_ms: f64,
    /// 99th percentile latency, ms.
    pub latency_p99_ms: f64,
}

impl std::fmt::Display for StreamSummary {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(
            f,
            "{} frames ({} rejected), {:.1} frames/s, MAE {:.2} deg / {:.3} mm over {} with ground truth, latency p50 {:.1} ms p99 {:.1} ms",
            self.frames,
            self.rejected,
            self.frames_per_s,
            self.angle_mae_deg,
            self.radius_mae_mm,
            self.scored,
            self.latency_p50_ms,
            self.latency_p99_ms
        )
    }
}

/// The `p`-quantile (`0..=1`, nearest rank) of `sorted` (ascending); NaN when empty.
pub fn percentile(sorted: &[f64], p: f64) -> f64 {
    let i = ((sorted.len() as f64 - 1.0) * p).round().max(0.0) as usize;
    sorted.get(i).copied().unwrap_or(f64::NAN)
}

/// Runs `source` to its end: one JSON line per frame to `out` and `publisher`:
/// `{"frame", "estimate": {alpha_deg, r_mm, inside, confidence, latency}, "insert", "truth"?}`
/// or `{"frame", "error"}` for a rejected frame (the gate sees it as "out"). With
/// `progress`, a running summary every 10 frames goes to stderr.
pub fn run(
    estimator: &mut Estimator,
    source: &mut dyn FrameSource,
    gate: &mut InsertGate,
    out: &mut dyn Write,
    publisher: Option<&Publisher>,
    progress: bool,
) -> Result<StreamSummary, InferError> {
    let started = Instant::now();
    let (mut angle_err, mut radius_err) = (0.0f64, 0.0f64);
    let (mut frames, mut scored, mut rejected) = (0usize, 0usize, 0usize);
    let mut latencies = Vec::new();
    loop {
        // One unreadable frame is a rejected frame like any other: a line of its own, and the
        // stream goes on.
        let (index, estimate, truth) = match source.next_frame() {
            Ok(Some(item)) => {
                // A metric window needs the camera's intrinsics, which a port tells with
                // its frames.
                estimator.set_intrinsics(source.intrinsics());
                (item.index, estimator.estimate(&item.frame), item.truth)
            }
            Ok(None) => break,
            Err(err @ camera::CameraError::UnreadableFrame { index, .. }) => {
                (index, Err(InferError::Source(err)), None)
            }
            Err(err) => return Err(err.into()),
        };
        let line = match estimate {
            Ok(e) => {
                latencies.push(e.latency.as_secs_f64() * 1e3);
                let open = gate.update(e.inside);
                let mut json = serde_json::json!({ "frame": index, "estimate": e, "insert": open });
                if let Some(truth) = truth {
                    angle_err += f64::from(circular_error_deg(e.alpha_deg, truth.alpha_deg));
                    radius_err += f64::from((e.r_mm - truth.r_mm).abs());
                    scored += 1;
                    json["truth"] = serde_json::json!(truth);
                }
                json
            }
            Err(err) => {
                gate.update(false);
                rejected += 1;
                serde_json::json!({ "frame": index, "error": err.to_string() })
            }
        }
        .to_string();
        writeln!(out, "{line}").map_err(InferError::Output)?;
        if let Some(p) = publisher {
            p.publish(&line);
        }
        frames += 1;
        if progress && frames % 10 == 0 {
            let fps = frames as f64 / started.elapsed().as_secs_f64().max(1e-9);
            log::info!(
                "infer: {frames} frames, {fps:.1} frames/s, running MAE {:.2} deg / {:.3} mm",
                angle_err / scored.max(1) as f64,
                radius_err / scored.max(1) as f64
            );
        }
    }
    out.flush().map_err(InferError::Output)?;
    latencies.sort_by(f64::total_cmp);
    let pct = |p: f64| percentile(&latencies, p);
    Ok(StreamSummary {
        frames,
        rejected,
        scored,
        angle_mae_deg: angle_err / scored.max(1) as f64,
        radius_mae_mm: radius_err / scored.max(1) as f64,
        frames_per_s: frames as f64 / started.elapsed().as_secs_f64().max(1e-9),
        latency_p50_ms: pct(0.5),
        latency_p99_ms: pct(0.99),
    })
}
