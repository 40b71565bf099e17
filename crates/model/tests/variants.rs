#![allow(clippy::unwrap_used, clippy::expect_used)]
//! Shapes, parameter counts and normalisation of every variant and head layout.

mod common;

use burn::module::Module;
use burn::prelude::*;
use model::resnet::{ResNet18Config, trainable_params};
use model::{HeadLayout, ModelConfig, Objective, PihModel, Prediction, Variant};

fn tiny(variant: Variant) -> ModelConfig {
    ModelConfig::new(variant)
        .with_width(0.125)
        .with_input_size(32)
        .with_bins(16, 8)
}

#[test]
fn every_variant_head_layout_and_objective_has_the_right_output_shapes() {
    let device = Device::flex();
    for variant in Variant::ALL {
        for heads in [HeadLayout::Shared, HeadLayout::Separate] {
            for objective in [Objective::Classification, Objective::Regression] {
                let config = tiny(variant).with_heads(heads).with_objective(objective);
                let model = PihModel::new(&config, &device).unwrap();
                let prediction = model.forward(common::input(3, 32, 1, &device)).unwrap();
                let what = format!("{variant} {heads:?} {objective:?}");
                match prediction {
                    Prediction::Bins {
                        angle_log_probs,
                        radius_log_probs,
                    } => {
                        assert_eq!(objective, Objective::Classification, "{what}");
                        assert_eq!(angle_log_probs.dims(), [3, 16], "{what}");
                        assert_eq!(radius_log_probs.dims(), [3, 8], "{what}");
                    }
                    Prediction::Values {
                        angle_cos_sin,
                        radius_norm,
                    } => {
                        assert_eq!(objective, Objective::Regression, "{what}");
                        assert_eq!(angle_cos_sin.dims(), [3, 2], "{what}");
                        assert_eq!(radius_norm.dims(), [3, 1], "{what}");
                    }
                }
            }
        }
    }
}

#[test]
fn separate_heads_have_two_networks() {
    let device = Device::flex();
    let shared = PihModel::new(&tiny(Variant::Rgb), &device).unwrap();
    let separate = PihModel::new(
        &tiny(Variant::Rgb).with_heads(HeadLayout::Separate),
        &device,
    )
    .unwrap();
    assert!(shared.radius_net.is_none());
    assert!(separate.radius_net.is_some());
    // Two backbones, and each network keeps only its own head.
    assert!(separate.num_params() > shared.num_params() * 19 / 10);
}

#[test]
fn rgb_backbone_has_torchvision_parameter_count() {
    // torchvision.models.resnet18() without fc: 11,689,512 - (512 * 1000 + 1000).
    let device = Device::flex();
    let backbone = ResNet18Config::new(3, [64, 128, 256, 512]).init(&device);
    assert_eq!(trainable_params(&backbone), 11_176_512);
    // Burn also counts the 2 x 4,800 batch-norm running statistics PyTorch keeps as buffers.
    assert_eq!(backbone.num_params(), 11_176_512 + 9_600);
}

#[test]
fn depth_stem_differs_only_in_conv1() {
    let device = Device::flex();
    let rgb = ResNet18Config::new(3, [64, 128, 256, 512]).init(&device);
    let depth = ResNet18Config::new(1, [64, 128, 256, 512]).init(&device);
    assert_eq!(rgb.conv1.weight.dims(), [64, 3, 7, 7]);
    assert_eq!(depth.conv1.weight.dims(), [64, 1, 7, 7]);
    let conv1_difference = 64 * 7 * 7 * (3 - 1);
    assert_eq!(
        trainable_params(&rgb) - trainable_params(&depth),
        conv1_difference
    );
    assert_eq!(trainable_params(&depth), 11_170_240);
    assert_eq!(
        rgb.num_params() - rgb.conv1.num_params(),
        depth.num_params() - depth.conv1.num_params()
    );
}

#[test]
fn backbone_downsamples_by_32_to_pooled_features() {
    let device = Device::flex();
    let backbone = ResNet18Config::new(4, [8, 16, 32, 64]).init(&device);
    let features = backbone.forward(common::input(2, 64, 3, &device));
    assert_eq!(features.dims(), [2, 64]);
    assert_eq!(backbone.features(), 64);
    assert_eq!(backbone.layer1.len(), 2);
    assert!(backbone.layer1[0].downsample.is_none());
    assert!(backbone.layer2[0].downsample.is_some());
    assert_eq!(backbone.conv1.weight.dims(), [8, 4, 7, 7]);
}

#[test]
fn classification_outputs_are_normalised_for_every_variant() {
    let device = Device::flex();
    for variant in Variant::ALL {
        let model = PihModel::new(&tiny(variant), &device).unwrap().valid();
        let Prediction::Bins {
            angle_log_probs,
            radius_log_probs,
        } = model.forward(common::input(4, 32, 7, &device)).unwrap()
        else {
            panic!("classification config gave regression output");
        };
        for log_probs in [angle_log_probs, radius_log_probs] {
            let sums = common::to_vec(log_probs.exp().sum_dim(1));
            for sum in sums {
                assert!((sum - 1.0).abs() < 1e-5, "{variant}: row sums to {sum}");
            }
        }
    }
}

#[test]
fn parallel_probabilities_are_the_mean_of_its_two_networks() {
    let device = Device::flex();
    let model = PihModel::new(&tiny(Variant::Parallel), &device)
        .unwrap()
        .valid();
    let x = common::input(2, 32, 11, &device);
    let Prediction::Bins {
        angle_log_probs, ..
    } = model.forward(x.clone()).unwrap()
    else {
        panic!("expected bins");
    };
    let model::Network::Parallel(net) = &model.net else {
        panic!("expected the parallel network");
    };
    let softmax = |logits: Tensor<2>| burn::tensor::activation::softmax(logits, 1);
    let rgb = softmax(net.rgb.forward(x.clone()).angle.unwrap());
    let depth = softmax(net.depth.forward(x).angle.unwrap());
    let expected = common::to_vec((rgb + depth) / 2.0);
    let got = common::to_vec(angle_log_probs.exp());
    for (g, e) in got.iter().zip(&expected) {
        assert!((g - e).abs() < 1e-6, "{g} vs {e}");
    }
}

#[test]
fn saved_and_reloaded_model_gives_identical_outputs() {
    let device = Device::flex();
    let dir = tempfile::tempdir().unwrap();
    for variant in [Variant::Early, Variant::Late] {
        let config = tiny(variant).with_heads(HeadLayout::Separate);
        let model = PihModel::new(&config, &device).unwrap().valid();
        let path = dir.path().join(format!("{variant}.bpk"));
        model.save(&path).unwrap();
        let reloaded = PihModel::load(&config, &path, &device).unwrap().valid();
        let x = common::input(2, 32, 5, &device);
        let outputs = |m: &PihModel| match m.forward(x.clone()).unwrap() {
            Prediction::Bins {
                angle_log_probs,
                radius_log_probs,
            } => [
                common::to_vec(angle_log_probs),
                common::to_vec(radius_log_probs),
            ],
            Prediction::Values { .. } => unreachable!(),
        };
        assert_eq!(outputs(&model), outputs(&reloaded), "{variant}");
        // A freshly initialised model differs, so the comparison means something.
        let fresh = PihModel::new(&config, &device).unwrap().valid();
        assert_ne!(outputs(&model), outputs(&fresh), "{variant}");
    }
}

#[test]
fn loading_a_corrupt_or_missing_file_names_it() {
    let device = Device::flex();
    let dir = tempfile::tempdir().unwrap();
    let config = tiny(Variant::Rgb);
    let missing = dir.path().join("nope.bpk");
    let err = PihModel::load(&config, &missing, &device).unwrap_err();
    assert!(err.to_string().contains("nope.bpk"), "{err}");
    let corrupt = dir.path().join("corrupt.bpk");
    std::fs::write(&corrupt, b"not a burnpack").unwrap();
    let err = PihModel::load(&config, &corrupt, &device).unwrap_err();
    assert!(err.to_string().contains("corrupt.bpk"), "{err}");
}

#[test]
fn wrong_input_shape_is_a_typed_error() {
    let device = Device::flex();
    let model = PihModel::new(&tiny(Variant::Rgb), &device).unwrap();
    let err = model
        .forward(Tensor::<4>::zeros([1, 3, 32, 32], &device))
        .unwrap_err();
    assert!(matches!(err, model::ModelError::InputShape { .. }), "{err}");
    let err = model
        .forward(Tensor::<4>::zeros([1, 4, 48, 48], &device))
        .unwrap_err();
    assert!(err.to_string().contains("[batch >= 1, 4, 32, 32]"), "{err}");
}

#[test]
fn invalid_configs_name_the_key() {
    let device = Device::flex();
    let err = PihModel::new(&tiny(Variant::Rgb).with_bins(0, 8), &device).unwrap_err();
    assert!(err.to_string().contains("angle_bins"), "{err}");
    let err = PihModel::new(&tiny(Variant::Rgb).with_input_size(16), &device).unwrap_err();
    assert!(err.to_string().contains("input_size"), "{err}");
    let err = PihModel::new(&tiny(Variant::Rgb).with_width(-1.0), &device).unwrap_err();
    assert!(err.to_string().contains("width"), "{err}");
}
