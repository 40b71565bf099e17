//! Partial fine-tuning: the stages of a network whose weights stay as they are.

use burn::module::{Module, ModuleVisitor, Param};
use burn::prelude::*;
use serde::{Deserialize, Serialize};

use crate::network::{Network, SingleStream};
use crate::pih::PihModel;
use crate::resnet::ResNet18;

/// A part of the network that [`PihModel::freeze`] can hold fixed. The stem and the four
/// stages name that part of *every* ResNet-18 backbone of the network (both streams of
/// `late` and `parallel`, and the radius network of separate heads); `heads` names every
/// head.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, PartialOrd, Ord, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum Stage {
    /// The 7x7 stem convolution and its batch norm.
    Stem,
    /// Stage 1 of the backbone (two blocks).
    Layer1,
    /// Stage 2.
    Layer2,
    /// Stage 3.
    Layer3,
    /// Stage 4.
    Layer4,
    /// The classification or regression heads.
    Heads,
}

impl Stage {
    /// Every stage, input to output.
    pub const ALL: [Stage; 6] = [
        Stage::Stem,
        Stage::Layer1,
        Stage::Layer2,
        Stage::Layer3,
        Stage::Layer4,
        Stage::Heads,
    ];
}

impl std::fmt::Display for Stage {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(match self {
            Stage::Stem => "stem",
            Stage::Layer1 => "layer1",
            Stage::Layer2 => "layer2",
            Stage::Layer3 => "layer3",
            Stage::Layer4 => "layer4",
            Stage::Heads => "heads",
        })
    }
}

impl ResNet18 {
    fn freeze(mut self, stages: &[Stage]) -> Self {
        for stage in stages {
            match stage {
                Stage::Stem => {
                    self.conv1 = self.conv1.no_grad();
                    self.bn1 = self.bn1.no_grad();
                }
                Stage::Layer1 => self.layer1 = self.layer1.no_grad(),
                Stage::Layer2 => self.layer2 = self.layer2.no_grad(),
                Stage::Layer3 => self.layer3 = self.layer3.no_grad(),
                Stage::Layer4 => self.layer4 = self.layer4.no_grad(),
                Stage::Heads => {}
            }
        }
        self
    }
}

impl SingleStream {
    fn freeze(mut self, stages: &[Stage]) -> Self {
        self.backbone = self.backbone.freeze(stages);
        if stages.contains(&Stage::Heads) {
            self.heads = self.heads.no_grad();
        }
        self
    }
}

impl Network {
    fn freeze(self, stages: &[Stage]) -> Self {
        match self {
            Network::Single(s) => Network::Single(s.freeze(stages)),
            Network::Late(mut l) => {
                l.rgb = l.rgb.freeze(stages);
                l.depth = l.depth.freeze(stages);
                if stages.contains(&Stage::Heads) {
                    l.heads = l.heads.no_grad();
                }
                Network::Late(l)
            }
            Network::Parallel(mut p) => {
                p.rgb = p.rgb.freeze(stages);
                p.depth = p.depth.freeze(stages);
                Network::Parallel(p)
            }
        }
    }
}

/// Counts the float parameters that track gradients.
struct Trainable(usize);

impl ModuleVisitor for Trainable {
    fn visit_float<const D: usize>(&mut self, param: &Param<Tensor<D>>) {
        if param.val().is_require_grad() {
            self.0 += param.lazy_shape().num_elements();
        }
    }
}

impl PihModel {
    /// Stops the gradients of `stages` (Burn's [`Module::no_grad`]): an optimiser step leaves
    /// their weights exactly as they are. Their batch norms still update their running
    /// statistics in training mode, so a frozen stage's normalisation follows the data it
    /// now sees. The setting survives [`Module::valid`] and [`Module::train`], not a save.
    pub fn freeze(mut self, stages: &[Stage]) -> Self {
        self.net = self.net.freeze(stages);
        self.radius_net = self.radius_net.map(|n| n.freeze(stages));
        self
    }

    /// The number of weights that take gradients (0 on a device without autodiff, where none
    /// does).
    pub fn num_trainable_params(&self) -> usize {
        let mut count = Trainable(0);
        self.visit(&mut count);
        count.0
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// The log's names are the config's: `Display` spells every stage as serde does.
    #[test]
    fn stage_names_are_the_config_spelling() {
        for stage in Stage::ALL {
            let value = toml::Value::try_from(stage).expect("a stage serialises");
            assert_eq!(
                value.as_str(),
                Some(stage.to_string().as_str()),
                "{stage:?}"
            );
        }
    }
}
