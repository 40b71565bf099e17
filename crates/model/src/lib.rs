#![doc = include_str!("../README.md")]

mod backend;
mod config;
pub mod config_file;
pub mod conv;
pub mod decode;
mod error;
mod freeze;
mod gemm;
mod heads;
mod io;
pub mod loss;
mod network;
pub mod norm;
mod pih;
pub mod resnet;
#[cfg(test)]
mod test_util;

pub use backend::Backend;
pub use config::{HeadLayout, ModelConfig, Objective, Variant};
pub use error::ModelError;
pub use freeze::Stage;
pub use heads::{HeadOutputs, Heads};
pub use io::accepts_torchvision;
pub use network::{LateFusion, Network, ParallelFusion, SingleStream};
pub use pih::{INPUT_PLANES, PihModel, Prediction};
