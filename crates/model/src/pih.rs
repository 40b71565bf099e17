//! The model the rest of pih uses: one or two [`Network`]s and their config.

use burn::prelude::*;

use crate::network::{Network, Targets};
use crate::{HeadLayout, ModelConfig, ModelError, Objective};

/// Number of planes in the network input: R, G, B and depth.
pub const INPUT_PLANES: usize = 4;

/// What the model predicts for a batch.
#[derive(Debug, Clone)]
pub enum Prediction {
    /// Log-probabilities over the bins.
    Bins {
        /// `[batch, angle_bins]`, log-probabilities over [0°, 360°).
        angle_log_probs: Tensor<2>,
        /// `[batch, radius_bins]`, log-probabilities over [0, r_max].
        radius_log_probs: Tensor<2>,
    },
    /// The regression baseline.
    Values {
        /// `[batch, 2]`: `(cos α, sin α)` (not normalised).
        angle_cos_sin: Tensor<2>,
        /// `[batch, 1]`: `r / r_max`.
        radius_norm: Tensor<2>,
    },
}

/// The relative-position estimator network of `docs/SPEC.md` §4 with its heads.
///
/// ```
/// use burn::prelude::*;
/// use model::{ModelConfig, PihModel, Prediction, Variant};
///
/// let device = Device::flex();
/// let config = ModelConfig::new(Variant::Late).with_width(0.125).with_input_size(32);
/// let model = PihModel::new(&config, &device)?;
/// let x = Tensor::<4>::zeros([2, 4, 32, 32], &device);
/// match model.forward(x)? {
///     Prediction::Bins { angle_log_probs, .. } => assert_eq!(angle_log_probs.dims(), [2, 16]),
///     Prediction::Values { .. } => unreachable!(),
/// }
/// # Ok::<(), model::ModelError>(())
/// ```
#[derive(Module, Debug)]
pub struct PihModel {
    /// The network predicting the angle (and the radius, with shared heads).
    pub net: Network,
    /// The network predicting the radius, with separate heads.
    pub radius_net: Option<Network>,
    #[module(skip)]
    config: ModelConfig,
}

impl PihModel {
    /// Builds a freshly initialised model.
    pub fn new(config: &ModelConfig, device: &Device) -> Result<Self, ModelError> {
        config.validate()?;
        let (net, radius_net) = match config.heads {
            HeadLayout::Shared => (
                Network::new(
                    config,
                    Targets {
                        angle: true,
                        radius: true,
                    },
                    device,
                ),
                None,
            ),
            HeadLayout::Separate => (
                Network::new(
                    config,
                    Targets {
                        angle: true,
                        radius: false,
                    },
                    device,
                ),
                Some(Network::new(
                    config,
                    Targets {
                        angle: false,
                        radius: true,
                    },
                    device,
                )),
            ),
        };
        Ok(Self {
            net,
            radius_net,
            config: config.clone(),
        })
    }

    /// The config the model was built from.
    pub fn config(&self) -> &ModelConfig {
        &self.config
    }

    /// Checks that `dims` is an RGB-D batch this model accepts.
    pub fn check_input(&self, dims: [usize; 4]) -> Result<(), ModelError> {
        let [batch, planes, h, w] = dims;
        let size = self.config.input_size;
        if batch == 0 || planes != INPUT_PLANES || h != size || w != size {
            return Err(ModelError::InputShape {
                found: dims.to_vec(),
                reason: format!("expected [batch >= 1, {INPUT_PLANES}, {size}, {size}]"),
            });
        }
        Ok(())
    }

    /// Runs the model on a batch `[batch, 4, input_size, input_size]`.
    pub fn forward(&self, x: Tensor<4>) -> Result<Prediction, ModelError> {
        self.check_input(x.dims())?;
        let objective = self.config.objective;
        let (angle, radius) = match &self.radius_net {
            None => {
                let out = self.net.forward(x, objective);
                (out.angle, out.radius)
            }
            Some(radius_net) => (
                self.net.forward(x.clone(), objective).angle,
                radius_net.forward(x, objective).radius,
            ),
        };
        let missing = |head: &str| ModelError::InvalidConfig {
            key: "heads",
            reason: format!("the network has no {head} head"),
        };
        let angle = angle.ok_or_else(|| missing("angle"))?;
        let radius = radius.ok_or_else(|| missing("radius"))?;
        Ok(match objective {
            Objective::Classification => Prediction::Bins {
                angle_log_probs: angle,
                radius_log_probs: radius,
            },
            Objective::Regression => Prediction::Values {
                angle_cos_sin: angle,
                radius_norm: radius,
            },
        })
    }
}
