//! ResNet-18 without its classifier: the feature extractor every variant shares.

use burn::nn::pool::{AdaptiveAvgPool2d, AdaptiveAvgPool2dConfig, MaxPool2d, MaxPool2dConfig};
use burn::nn::{BatchNorm, BatchNormConfig, PaddingConfig2d};
use burn::prelude::*;
use burn::tensor::module::conv2d;
use burn::tensor::ops::ConvOptions;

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
            conv1: conv(
                self.channels_in,
                w1,
                STEM_KERNEL,
                STEM_STRIDE,
                STEM_PADDING,
                device,
            ),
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

/// The stem: 7x7, stride 2, padding 3 (torchvision's).
const STEM_KERNEL: usize = 7;
const STEM_STRIDE: usize = 2;
const STEM_PADDING: usize = 3;

/// burn-flex 0.22.1 runs a convolution with at most 4 input and 16 output planes on a direct
/// kernel (`conv3d_small_channel_impl`) instead of its im2col + GEMM path. On a quarter-width
/// RGB stem (3 planes to 16) in a training batch that kernel is 2.6x slower, and the stem with
/// batch norm, ReLU and max-pool takes 62 ms a step instead of 41; on a depth stem (1 plane)
/// the direct kernel is the faster one (`cargo run --release -p train --example stem_probe`
/// times them). So a stem of 2 to 4 planes in and at most 16 out runs with one zero filter
/// more and drops its plane: the same output and gradients up to summation order, the
/// parameter still `[16, c, 7, 7]`. Any other stem is the plain convolution. Where pih's own
/// path applies ([`crate::conv`], `train.conv = "pih"` on flex) it takes the stem as it is.
fn stem(conv: &Conv2d, x: Tensor<4>) -> Tensor<4> {
    crate::conv::conv2d_or(conv, x, padded_stem)
}

/// Burn's convolution of a stem, with the zero filter where it is the faster (see [`stem`]).
fn padded_stem(conv: &Conv2d, x: Tensor<4>) -> Tensor<4> {
    let [planes, channels_in, kh, kw] = conv.weight.dims();
    if !(2..=4).contains(&channels_in) || planes > 16 || conv.bias.is_some() {
        return conv.forward(x);
    }
    let device = x.device();
    let weight = Tensor::cat(
        vec![
            conv.weight.val(),
            Tensor::zeros([1, channels_in, kh, kw], &device),
        ],
        0,
    );
    let options = ConvOptions::new(conv.stride, [STEM_PADDING; 2], conv.dilation, conv.groups);
    conv2d(x, weight, None, options).narrow(1, 0, planes)
}

impl ResNet18 {
    /// # Shapes
    /// - input: `[batch, channels_in, h, w]`
    /// - output: `[batch, widths[3]]`, the pooled features
    pub fn forward(&self, x: Tensor<4>) -> Tensor<2> {
        let x = crate::norm::batch_norm_relu(&self.bn1, stem(&self.conv1, x));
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

#[cfg(test)]
mod tests {
    use super::*;
    use burn::tensor::Distribution;

    fn values<const D: usize>(t: Tensor<D>) -> Vec<f32> {
        t.into_data().try_to_vec::<f32>().unwrap_or_default()
    }

    fn max_diff(a: &[f32], b: &[f32]) -> f32 {
        assert_eq!(a.len(), b.len());
        a.iter()
            .zip(b)
            .map(|(x, y)| (x - y).abs())
            .fold(0.0, f32::max)
    }

    /// The padded stem gives the plain convolution's output and weight gradient, for the
    /// small shapes it takes over (3 and 4 planes in) and for those it leaves alone.
    #[test]
    fn the_padded_stem_matches_the_plain_convolution_forward_and_backward() {
        let device = Device::flex().autodiff();
        device.seed(3);
        for (channels_in, planes) in [(1, 16), (3, 16), (4, 8), (5, 16), (3, 24)] {
            let conv = conv(
                channels_in,
                planes,
                STEM_KERNEL,
                STEM_STRIDE,
                STEM_PADDING,
                &device,
            );
            let x = Tensor::<4>::random(
                [3, channels_in, 22, 18],
                Distribution::Normal(0.0, 1.0),
                &device,
            );
            let mix =
                Tensor::<4>::random([3, planes, 11, 9], Distribution::Normal(0.0, 1.0), &device);
            let plain = conv.forward(x.clone());
            let padded = stem(&conv, x);
            assert_eq!(padded.dims(), plain.dims());
            let forward = max_diff(&values(plain.clone()), &values(padded.clone()));
            assert!(
                forward < 1e-5,
                "{channels_in}->{planes}: forward differs by {forward}"
            );
            let grad = |y: Tensor<4>| {
                let g = (y * mix.clone()).sum().backward();
                values(conv.weight.val().grad(&g).expect("weight gradient"))
            };
            let backward = max_diff(&grad(plain), &grad(padded));
            assert!(
                backward < 1e-3,
                "{channels_in}->{planes}: weight grad differs by {backward}"
            );
        }
    }
}
