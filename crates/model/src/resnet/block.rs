//! The BasicBlock of ResNet-18/34 and its projection shortcut.

use burn::nn::conv::{Conv2d, Conv2dConfig};
use burn::nn::{BatchNorm, BatchNormConfig, Initializer, PaddingConfig2d};
use burn::prelude::*;

/// Kaiming-normal, fan-out, ReLU gain: torchvision's initialisation of ResNet convolutions.
pub(crate) fn conv_initializer() -> Initializer {
    Initializer::KaimingNormal {
        gain: std::f64::consts::SQRT_2,
        fan_out_only: true,
    }
}

/// A bias-free convolution with torchvision's initialisation.
pub(crate) fn conv(
    channels_in: usize,
    channels_out: usize,
    kernel: usize,
    stride: usize,
    padding: usize,
    device: &Device,
) -> Conv2d {
    Conv2dConfig::new([channels_in, channels_out], [kernel, kernel])
        .with_stride([stride, stride])
        .with_padding(PaddingConfig2d::Explicit(
            padding, padding, padding, padding,
        ))
        .with_bias(false)
        .with_initializer(conv_initializer())
        .init(device)
}

/// The 1x1 projection shortcut used when a block changes width or resolution
/// (torchvision's `downsample = Sequential(conv1x1, BatchNorm2d)`; imported keys
/// `downsample.0` and `downsample.1` map to `conv` and `bn`).
#[derive(Module, Debug)]
pub struct Downsample {
    /// 1x1 convolution with the block's stride.
    pub conv: Conv2d,
    /// Batch norm after it.
    pub bn: BatchNorm,
}

impl Downsample {
    /// # Shapes
    /// - input: `[batch, channels_in, h, w]`
    /// - output: `[batch, channels_out, h / stride, w / stride]`
    pub fn forward(&self, x: Tensor<4>) -> Tensor<4> {
        crate::norm::batch_norm(&self.bn, crate::conv::conv2d(&self.conv, x))
    }
}

/// Configuration of a [`BasicBlock`].
#[derive(Config, Debug)]
pub struct BasicBlockConfig {
    /// Input channels.
    pub channels_in: usize,
    /// Output channels.
    pub channels_out: usize,
    /// Stride of the first convolution (2 opens stages 2-4).
    pub stride: usize,
}

impl BasicBlockConfig {
    /// Builds the block; a projection shortcut is added when the shape changes.
    pub fn init(&self, device: &Device) -> BasicBlock {
        let downsample =
            (self.stride != 1 || self.channels_in != self.channels_out).then(|| Downsample {
                conv: conv(
                    self.channels_in,
                    self.channels_out,
                    1,
                    self.stride,
                    0,
                    device,
                ),
                bn: BatchNormConfig::new(self.channels_out).init(device),
            });
        BasicBlock {
            conv1: conv(
                self.channels_in,
                self.channels_out,
                3,
                self.stride,
                1,
                device,
            ),
            bn1: BatchNormConfig::new(self.channels_out).init(device),
            conv2: conv(self.channels_out, self.channels_out, 3, 1, 1, device),
            bn2: BatchNormConfig::new(self.channels_out).init(device),
            downsample,
        }
    }
}

/// Two 3x3 convolutions with batch norm and a residual connection (He et al. 2016).
#[derive(Module, Debug)]
pub struct BasicBlock {
    /// First 3x3 convolution (carries the stride).
    pub conv1: Conv2d,
    /// Batch norm after `conv1`.
    pub bn1: BatchNorm,
    /// Second 3x3 convolution.
    pub conv2: Conv2d,
    /// Batch norm after `conv2`.
    pub bn2: BatchNorm,
    /// Projection shortcut, when the block changes shape.
    pub downsample: Option<Downsample>,
}

impl BasicBlock {
    /// # Shapes
    /// - input: `[batch, channels_in, h, w]`
    /// - output: `[batch, channels_out, ceil(h / stride), ceil(w / stride)]`
    pub fn forward(&self, x: Tensor<4>) -> Tensor<4> {
        let identity = match &self.downsample {
            Some(downsample) => downsample.forward(x.clone()),
            None => x.clone(),
        };
        let out = crate::norm::batch_norm_relu(&self.bn1, crate::conv::conv2d(&self.conv1, x));
        crate::norm::batch_norm_add_relu(&self.bn2, crate::conv::conv2d(&self.conv2, out), identity)
    }
}
