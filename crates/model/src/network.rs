//! The five networks of `docs/SPEC.md` §4 as one enum module.

use burn::prelude::*;
use burn::tensor::activation::log_softmax;

use crate::heads::{HeadOutputs, Heads};
use crate::resnet::{ResNet18, ResNet18Config};
use crate::{ModelConfig, Objective, Variant};

/// Index of the first depth plane in the RGB-D input `[R, G, B, D]`.
const DEPTH_PLANE: usize = 3;

/// Which targets a network predicts.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub(crate) struct Targets {
    pub angle: bool,
    pub radius: bool,
}

fn heads(config: &ModelConfig, features: usize, targets: Targets, device: &Device) -> Heads {
    Heads::new(
        features,
        targets.angle.then(|| config.angle_outputs()),
        targets.radius.then(|| config.radius_outputs()),
        device,
    )
}

/// One backbone on a contiguous range of input planes (`rgb`, `depth`, `early`).
#[derive(Module, Debug)]
pub struct SingleStream {
    /// The ResNet-18 feature extractor.
    pub backbone: ResNet18,
    /// Heads on its pooled features.
    pub heads: Heads,
    /// First input plane read.
    pub first_plane: usize,
    /// Number of input planes read.
    pub planes: usize,
}

impl SingleStream {
    fn new(
        config: &ModelConfig,
        first_plane: usize,
        planes: usize,
        targets: Targets,
        device: &Device,
    ) -> Self {
        let backbone = ResNet18Config::new(planes, config.stage_widths()).init(device);
        let heads = heads(config, backbone.features(), targets, device);
        Self {
            backbone,
            heads,
            first_plane,
            planes,
        }
    }

    /// Raw head outputs. `x` is the full RGB-D tensor `[batch, 4, h, w]`.
    pub fn forward(&self, x: Tensor<4>) -> HeadOutputs {
        let x = x.narrow(1, self.first_plane, self.planes);
        self.heads.forward(self.backbone.forward(x))
    }
}

/// RGB and depth backbones whose pooled features are concatenated before the heads (`late`).
#[derive(Module, Debug)]
pub struct LateFusion {
    /// Backbone on the RGB planes.
    pub rgb: ResNet18,
    /// Backbone on the depth plane.
    pub depth: ResNet18,
    /// Heads on the concatenated features.
    pub heads: Heads,
}

impl LateFusion {
    fn new(config: &ModelConfig, targets: Targets, device: &Device) -> Self {
        let rgb = ResNet18Config::new(3, config.stage_widths()).init(device);
        let depth = ResNet18Config::new(1, config.stage_widths()).init(device);
        let heads = heads(config, rgb.features() + depth.features(), targets, device);
        Self { rgb, depth, heads }
    }

    /// Raw head outputs. `x` is the full RGB-D tensor `[batch, 4, h, w]`.
    pub fn forward(&self, x: Tensor<4>) -> HeadOutputs {
        let rgb = self.rgb.forward(x.clone().narrow(1, 0, 3));
        let depth = self.depth.forward(x.narrow(1, DEPTH_PLANE, 1));
        self.heads.forward(Tensor::cat(vec![rgb, depth], 1))
    }
}

/// Two complete networks whose outputs are combined (`parallel`): the mean of their
/// probability vectors for classification, the mean of their values for regression.
#[derive(Module, Debug)]
pub struct ParallelFusion {
    /// The RGB network.
    pub rgb: SingleStream,
    /// The depth network.
    pub depth: SingleStream,
}

/// `log((exp(a) + exp(b)) / 2)`, computed stably: the log of the mean of two
/// probability vectors given as log-probabilities.
fn log_mean_exp(a: Tensor<2>, b: Tensor<2>) -> Tensor<2> {
    let max = a.clone().max_pair(b.clone());
    let sum = (a - max.clone()).exp() + (b - max.clone()).exp();
    max + sum.log() - std::f32::consts::LN_2
}

/// A relative-position network: one of the five variants.
#[derive(Module, Debug)]
#[allow(clippy::large_enum_variant)]
pub enum Network {
    /// `rgb`, `depth` or `early`.
    Single(SingleStream),
    /// `late`.
    Late(LateFusion),
    /// `parallel`.
    Parallel(ParallelFusion),
}

impl Network {
    pub(crate) fn new(config: &ModelConfig, targets: Targets, device: &Device) -> Self {
        match config.variant {
            Variant::Rgb => Network::Single(SingleStream::new(config, 0, 3, targets, device)),
            Variant::Depth => {
                Network::Single(SingleStream::new(config, DEPTH_PLANE, 1, targets, device))
            }
            Variant::Early => Network::Single(SingleStream::new(config, 0, 4, targets, device)),
            Variant::Late => Network::Late(LateFusion::new(config, targets, device)),
            Variant::Parallel => Network::Parallel(ParallelFusion {
                rgb: SingleStream::new(config, 0, 3, targets, device),
                depth: SingleStream::new(config, DEPTH_PLANE, 1, targets, device),
            }),
        }
    }

    /// Normalised outputs: log-probabilities for classification, values for regression.
    ///
    /// # Shapes
    /// - x: `[batch, 4, h, w]` (R, G, B, D planes)
    /// - output: `[batch, outputs]` per present head
    pub fn forward(&self, x: Tensor<4>, objective: Objective) -> HeadOutputs {
        let classify = objective == Objective::Classification;
        let normalise = |out: HeadOutputs| {
            if classify {
                out.map(|logits| log_softmax(logits, 1))
            } else {
                out
            }
        };
        match self {
            Network::Single(net) => normalise(net.forward(x)),
            Network::Late(net) => normalise(net.forward(x)),
            Network::Parallel(net) => {
                let rgb = normalise(net.rgb.forward(x.clone()));
                let depth = normalise(net.depth.forward(x));
                let combine = |a: Option<Tensor<2>>, b: Option<Tensor<2>>| match (a, b) {
                    (Some(a), Some(b)) if classify => Some(log_mean_exp(a, b)),
                    (Some(a), Some(b)) => Some((a + b) / 2.0),
                    _ => None,
                };
                HeadOutputs {
                    angle: combine(rgb.angle, depth.angle),
                    radius: combine(rgb.radius, depth.radius),
                }
            }
        }
    }

    /// The RGB backbone, for networks that have one.
    pub fn rgb_backbone_mut(&mut self) -> Option<&mut ResNet18> {
        match self {
            Network::Single(net) if net.first_plane == 0 && net.planes == 3 => {
                Some(&mut net.backbone)
            }
            Network::Single(_) => None,
            Network::Late(net) => Some(&mut net.rgb),
            Network::Parallel(net) => Some(&mut net.rgb.backbone),
        }
    }
}
