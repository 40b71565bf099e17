//! Training losses: cross-entropy on bins (hard or soft labels) and MSE for regression.

use burn::prelude::*;

/// Cross-entropy `−Σ_i q_i log p_i`, averaged over the batch.
///
/// # Shapes
/// - log_probs: `[batch, bins]` (log-probabilities, e.g. from [`crate::Prediction::Bins`])
/// - target: `[batch, bins]`, a probability vector per row (one-hot for hard labels)
/// - output: `[1]`
pub fn cross_entropy(log_probs: Tensor<2>, target: Tensor<2>) -> Tensor<1> {
    let [batch, _] = log_probs.dims();
    (log_probs * target).sum().neg() / batch.max(1) as f32
}

/// Mean squared error over all elements.
///
/// # Shapes
/// - prediction, target: same shape `[batch, n]`
/// - output: `[1]`
pub fn mse(prediction: Tensor<2>, target: Tensor<2>) -> Tensor<1> {
    let diff = prediction - target;
    (diff.clone() * diff).mean()
}
