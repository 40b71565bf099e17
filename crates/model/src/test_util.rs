//! Helpers of the unit tests that compare pih's kernels with Burn's.

use burn::prelude::*;

/// The f32 values of `t` in row-major order.
pub(crate) fn values_of<const D: usize>(t: Tensor<D>) -> Vec<f32> {
    t.into_data().try_to_vec::<f32>().unwrap_or_default()
}

/// Largest difference relative to the largest magnitude of `want`.
pub(crate) fn rel_diff(got: &[f32], want: &[f32]) -> f32 {
    assert_eq!(got.len(), want.len());
    let scale = want.iter().fold(1e-6f32, |m, v| m.max(v.abs()));
    got.iter()
        .zip(want)
        .map(|(a, b)| (a - b).abs())
        .fold(0.0, f32::max)
        / scale
}
