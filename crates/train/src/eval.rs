//! Evaluation: per-sample estimates, the thesis's metrics, and the insertion gate's effect.

use std::sync::Arc;

use burn::prelude::*;
use data::{Dataset, Loader, LoaderConfig, PreprocessSpec};
use model::PihModel;
use model::decode::{circular_error_deg, decode_prediction};
use serde::{Deserialize, Serialize};

use crate::TrainError;
use crate::trainer::batch_tensor;

/// One test sample's truth and estimates.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct Record {
    /// Row of the dataset.
    pub index: usize,
    /// Patch of the scene (0 = the nominal window in a one-patch pass).
    pub patch: usize,
    /// True angle, degrees.
    pub alpha_true_deg: f32,
    /// True radius, mm.
    pub r_true_mm: f32,
    /// Angle by the circular decoder, degrees.
    pub alpha_deg: f32,
    /// Angle by Eq 5.1, degrees.
    pub alpha_eq51_deg: f32,
    /// Estimated radius, mm.
    pub r_mm: f32,
    /// Confidence (resultant length).
    pub confidence: f32,
}

impl Record {
    /// Circular angle error of the circular decoder, degrees.
    pub fn angle_error_deg(&self) -> f32 {
        circular_error_deg(self.alpha_deg, self.alpha_true_deg)
    }
    /// Circular angle error of Eq 5.1, degrees.
    pub fn angle_error_eq51_deg(&self) -> f32 {
        circular_error_deg(self.alpha_eq51_deg, self.alpha_true_deg)
    }
    /// Absolute radius error, mm.
    pub fn radius_error_mm(&self) -> f32 {
        (self.r_mm - self.r_true_mm).abs()
    }
}

/// Runs `model` over `indices` of `dataset` with `patches` patches per scene (1 = the nominal
/// window, exactly what `infer` sees) and decodes every estimate.
#[allow(clippy::too_many_arguments)]
pub fn predict(
    model: &PihModel,
    dataset: Arc<Dataset>,
    indices: Vec<usize>,
    spec: &PreprocessSpec,
    patches: usize,
    batch_size: usize,
    workers: usize,
    r_max_mm: f32,
    threshold: f32,
    device: &Device,
) -> Result<Vec<Record>, TrainError> {
    let config = LoaderConfig {
        batch_size,
        workers,
        seed: 0,
        patches_per_scene: patches,
        shuffle: false,
        drop_last: false,
        // One pass: a cache would be filled and never read.
        cache_bytes: 0,
    };
    let loader = Loader::new(dataset, indices, spec.clone(), None, config)?;
    let mut records = Vec::with_capacity(loader.len_samples());
    for batch in loader.epoch(0) {
        let batch = batch?;
        let x = batch_tensor(&batch, device);
        let decoded = decode_prediction(model.forward(x)?, r_max_mm, threshold)?;
        for (i, d) in decoded.into_iter().enumerate() {
            records.push(Record {
                index: batch.indices.get(i).copied().unwrap_or_default(),
                patch: batch.patches.get(i).copied().unwrap_or_default(),
                alpha_true_deg: batch.alpha_deg.get(i).copied().unwrap_or_default(),
                r_true_mm: batch.r_mm.get(i).copied().unwrap_or_default(),
                alpha_deg: d.alpha_deg,
                alpha_eq51_deg: d.alpha_eq51_deg,
                r_mm: d.r_mm,
                confidence: d.confidence,
            });
        }
    }
    Ok(records)
}

/// In/out decisions against the threshold.
#[derive(Debug, Clone, Copy, PartialEq, Default, Serialize, Deserialize)]
pub struct InOut {
    /// Samples truly in (r ≤ threshold) and called in.
    pub true_in: usize,
    /// Truly out, called out.
    pub true_out: usize,
    /// Truly out but called in: a wrong insertion attempt.
    pub false_in: usize,
    /// Truly in but called out: a missed chance, costs time.
    pub false_out: usize,
}

impl InOut {
    /// Fraction of correct decisions.
    pub fn accuracy(&self) -> f64 {
        let n = self.true_in + self.true_out + self.false_in + self.false_out;
        if n == 0 {
            return f64::NAN;
        }
        (self.true_in + self.true_out) as f64 / n as f64
    }
}

/// Metrics of one evaluation (`docs/SPEC.md` §6).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct Metrics {
    /// Number of samples.
    pub n: usize,
    /// Angle MAE on the circle, circular decoder, degrees.
    pub angle_mae_deg: f64,
    /// Angle MAE on the circle, Eq 5.1, degrees.
    pub angle_mae_eq51_deg: f64,
    /// Radius MAE, mm.
    pub radius_mae_mm: f64,
    /// In/out decisions of single estimates.
    pub inout: InOut,
}

/// Computes the metrics of `records` with in/out threshold `in_threshold_mm`.
pub fn metrics(records: &[Record], in_threshold_mm: f32) -> Metrics {
    let n = records.len();
    let mean = |f: &dyn Fn(&Record) -> f32| {
        if n == 0 {
            f64::NAN
        } else {
            records.iter().map(|r| f(r) as f64).sum::<f64>() / n as f64
        }
    };
    let mut inout = InOut::default();
    for r in records {
        match (r.r_true_mm <= in_threshold_mm, r.r_mm <= in_threshold_mm) {
            (true, true) => inout.true_in += 1,
            (false, false) => inout.true_out += 1,
            (false, true) => inout.false_in += 1,
            (true, false) => inout.false_out += 1,
        }
    }
    Metrics {
        n,
        angle_mae_deg: mean(&|r| r.angle_error_deg()),
        angle_mae_eq51_deg: mean(&|r| r.angle_error_eq51_deg()),
        radius_mae_mm: mean(&|r| r.radius_error_mm()),
        inout,
    }
}

/// The effect of requiring `frames` consecutive "in" estimates (`docs/SPEC.md` §7) on views of the same
/// scene: the patches of a multi-patch pass stand in for consecutive camera frames.
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct GateEffect {
    /// Consecutive estimates required.
    pub frames: usize,
    /// Scenes evaluated.
    pub scenes: usize,
    /// Truly-out scenes whose first estimate says "in" (single-frame wrong insertions).
    pub false_in_single: usize,
    /// Truly-out scenes where all `frames` estimates say "in" (gated wrong insertions).
    pub false_in_gated: usize,
    /// Truly-in scenes whose first estimate says "out".
    pub missed_single: usize,
    /// Truly-in scenes where not all `frames` estimates say "in".
    pub missed_gated: usize,
    /// Truly-out scenes.
    pub scenes_out: usize,
    /// Truly-in scenes.
    pub scenes_in: usize,
}

/// Groups a multi-patch pass by scene and counts single vs gated decisions.
pub fn gate_effect(records: &[Record], frames: usize, in_threshold_mm: f32) -> GateEffect {
    let mut by_scene: std::collections::BTreeMap<usize, Vec<&Record>> = Default::default();
    for r in records {
        by_scene.entry(r.index).or_default().push(r);
    }
    let mut g = GateEffect {
        frames,
        scenes: 0,
        false_in_single: 0,
        false_in_gated: 0,
        missed_single: 0,
        missed_gated: 0,
        scenes_out: 0,
        scenes_in: 0,
    };
    for views in by_scene.values_mut() {
        views.sort_by_key(|r| r.patch);
        if views.len() < frames {
            continue;
        }
        g.scenes += 1;
        let inside = |r: &&Record| r.r_mm <= in_threshold_mm;
        let first_in = inside(&views[0]);
        let all_in = views[..frames].iter().all(inside);
        if views[0].r_true_mm <= in_threshold_mm {
            g.scenes_in += 1;
            g.missed_single += usize::from(!first_in);
            g.missed_gated += usize::from(!all_in);
        } else {
            g.scenes_out += 1;
            g.false_in_single += usize::from(first_in);
            g.false_in_gated += usize::from(all_in);
        }
    }
    g
}

#[cfg(test)]
mod tests {
    use super::*;

    fn rec(index: usize, patch: usize, r_true: f32, r: f32, a_true: f32, a: f32) -> Record {
        Record {
            index,
            patch,
            alpha_true_deg: a_true,
            r_true_mm: r_true,
            alpha_deg: a,
            alpha_eq51_deg: a,
            r_mm: r,
            confidence: 1.0,
        }
    }

    #[test]
    fn metrics_by_hand() {
        let records = [
            rec(0, 0, 0.5, 0.7, 359.0, 1.0),   // in/in, 2° error
            rec(1, 0, 3.0, 0.9, 90.0, 100.0),  // out called in
            rec(2, 0, 0.8, 2.0, 180.0, 170.0), // in called out
            rec(3, 0, 4.0, 4.5, 10.0, 10.0),   // out/out
        ];
        let m = metrics(&records, 1.0);
        assert_eq!(m.n, 4);
        assert!((m.angle_mae_deg - 22.0 / 4.0).abs() < 1e-4);
        assert!((m.radius_mae_mm - (0.2 + 2.1 + 1.2 + 0.5) / 4.0).abs() < 1e-4);
        assert_eq!(
            m.inout,
            InOut {
                true_in: 1,
                true_out: 1,
                false_in: 1,
                false_out: 1
            }
        );
        assert_eq!(m.inout.accuracy(), 0.5);
    }

    #[test]
    fn gate_needs_all_views_in() {
        let records = [
            // Scene 0 truly out; first view says in, second out: gated is not a false in.
            rec(0, 0, 3.0, 0.5, 0.0, 0.0),
            rec(0, 1, 3.0, 2.5, 0.0, 0.0),
            // Scene 1 truly out, both views say in: a false in either way.
            rec(1, 0, 3.0, 0.5, 0.0, 0.0),
            rec(1, 1, 3.0, 0.6, 0.0, 0.0),
            // Scene 2 truly in, second view says out: missed by the gate only.
            rec(2, 1, 0.5, 1.5, 0.0, 0.0),
            rec(2, 0, 0.5, 0.5, 0.0, 0.0),
        ];
        let g = gate_effect(&records, 2, 1.0);
        assert_eq!((g.scenes, g.scenes_out, g.scenes_in), (3, 2, 1));
        assert_eq!((g.false_in_single, g.false_in_gated), (2, 1));
        assert_eq!((g.missed_single, g.missed_gated), (0, 1));
    }
}
