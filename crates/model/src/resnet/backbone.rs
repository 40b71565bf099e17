//! ResNet-18 without its classifier: the feature extractor every variant shares.

use burn::nn::pool::{AdaptiveAvgPool2d, AdaptiveAvgPool2dConfig, MaxPool2d, MaxPool2dConfig};
use burn::nn::{BatchNorm, BatchNormConfig, PaddingConfig2d};
use burn::prelude::*;
use burn::tensor::activation::relu;

use super::block::{BasicBlock, BasicBlockConfig, conv};

/// Configuration of a [`ResNet18`] backbone.
#[derive(Config, Debug)]
pub struct ResNet18Config {
    /// Input planes (3 for RGB, 1 for depth, 4 for early fusion).
    pub channels_in: usize,
    /// Stage widths; `[64, 128, 256, 512]` is torchvision's ResNet-18.
    pub widths: [usize; 4],
}

impl ResNet18Config {
    /// Builds the backbone.
    pub fn init(&self, device: &Device) -> ResNet18 {
        let [w1, w2, w3, w4] = self.widths;
        let stage = |channels_in: usize, channels_out: usize, stride: usize| {
            vec![
                BasicBlockConfig::new(channels_in, channels_out, stride).init(device),
                BasicBlockConfig::new(channels_out, channels_out, 1).init(device),
            ]
        };
        ResNet18 {
            conv1: conv(self.channels_in, w1, 7, 2, 3, device),
            bn1: BatchNormConfig::new(w1).init(device),
            maxpool: MaxPool2dConfig::new([3, 3])
                .with_strides([2, 2])
                .with_padding(PaddingConfig2d::Explicit(1, 1, 1, 1))
                .init(),
            layer1: stage(w1, w1, 1),
            layer2: stage(w1, w2, 2),
            layer3: stage(w2, w3, 2),
            layer4: stage(w3, w4, 2),
            avgpool: AdaptiveAvgPool2dConfig::new([1, 1]).init(),
        }
    }
}

/// ResNet-18 laid out as torchvision's `resnet18()` up to (and without) `fc`:
/// 7x7/2 stem, 3x3/2 max-pool, four stages of two [`BasicBlock`]s, global average pool.
/// Field names match torchvision's so state dicts import by key.
#[derive(Module, Debug)]
pub struct ResNet18 {
    /// 7x7 stride-2 stem convolution.
    pub conv1: Conv2d,
    /// Batch norm after the stem.
    pub bn1: BatchNorm,
    /// 3x3 stride-2 max-pool.
    pub maxpool: MaxPool2d,
    /// Stage 1 (stride 1).
    pub layer1: Vec<BasicBlock>,
    /// Stage 2 (stride 2).
    pub layer2: Vec<BasicBlock>,
    /// Stage 3 (stride 2).
    pub layer3: Vec<BasicBlock>,
    /// Stage 4 (stride 2).
    pub layer4: Vec<BasicBlock>,
    /// Global average pool.
    pub avgpool: AdaptiveAvgPool2d,
}

use burn::nn::conv::Conv2d;

impl ResNet18 {
    /// # Shapes
    /// - input: `[batch, channels_in, h, w]`
    /// - output: `[batch, widths[3]]`, the pooled features
    pub fn forward(&self, x: Tensor<4>) -> Tensor<2> {
        let x = relu(self.bn1.forward(self.conv1.forward(x)));
        let mut x = self.maxpool.forward(x);
        for block in self
            .layer1
            .iter()
            .chain(&self.layer2)
            .chain(&self.layer3)
            .chain(&self.layer4)
        {
            x = block.forward(x);
        }
        self.avgpool.forward(x).flatten(1, 3)
    }

    /// Width of the pooled feature vector.
    pub fn features(&self) -> usize {
        self.layer4
            .last()
            .map(|block| block.bn2.gamma.shape().dims::<1>()[0])
            .unwrap_or(0)
    }
}
