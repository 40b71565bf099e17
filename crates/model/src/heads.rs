//! Fully connected heads on pooled features.

use burn::nn::{Linear, LinearConfig};
use burn::prelude::*;

/// Raw head outputs of one network: logits (classification) or values (regression).
#[derive(Debug, Clone)]
pub struct HeadOutputs {
    /// `[batch, angle_outputs]`, when this network predicts the angle.
    pub angle: Option<Tensor<2>>,
    /// `[batch, radius_outputs]`, when this network predicts the radius.
    pub radius: Option<Tensor<2>>,
}

impl HeadOutputs {
    /// Applies `f` to every present output.
    pub fn map(self, mut f: impl FnMut(Tensor<2>) -> Tensor<2>) -> Self {
        Self {
            angle: self.angle.map(&mut f),
            radius: self.radius.map(&mut f),
        }
    }
}

/// The angle head and the radius head; either may be absent when targets have separate networks.
#[derive(Module, Debug)]
pub struct Heads {
    /// Angle head: `features -> angle_outputs`.
    pub angle: Option<Linear>,
    /// Radius head: `features -> radius_outputs`.
    pub radius: Option<Linear>,
}

impl Heads {
    /// Builds heads with the given output sizes on `features` inputs.
    pub fn new(
        features: usize,
        angle_outputs: Option<usize>,
        radius_outputs: Option<usize>,
        device: &Device,
    ) -> Self {
        let linear = |outputs: usize| LinearConfig::new(features, outputs).init(device);
        Self {
            angle: angle_outputs.map(linear),
            radius: radius_outputs.map(linear),
        }
    }

    /// # Shapes
    /// - features: `[batch, features]`
    /// - output: `[batch, angle_outputs]` and `[batch, radius_outputs]`
    pub fn forward(&self, features: Tensor<2>) -> HeadOutputs {
        HeadOutputs {
            angle: self.angle.as_ref().map(|l| l.forward(features.clone())),
            radius: self.radius.as_ref().map(|l| l.forward(features)),
        }
    }
}
