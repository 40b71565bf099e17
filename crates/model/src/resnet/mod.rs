//! ResNet-18 (He et al. 2016) in torchvision's layout.

mod backbone;
mod block;

pub use backbone::{ResNet18, ResNet18Config};
pub use block::{BasicBlock, BasicBlockConfig, Downsample};

use burn::module::{Module, ModuleVisitor, Param};
use burn::prelude::*;

/// Number of trainable parameters of `module`, as PyTorch's `parameters()` counts them:
/// batch-norm running statistics (buffers in PyTorch) are left out.
pub fn trainable_params<M: Module>(module: &M) -> usize {
    #[derive(Default)]
    struct Count {
        path: Vec<String>,
        total: usize,
    }
    impl ModuleVisitor for Count {
        fn enter_module(&mut self, name: &str, _container_type: &str) {
            self.path.push(name.to_owned());
        }
        fn exit_module(&mut self, _name: &str, _container_type: &str) {
            self.path.pop();
        }
        fn visit_float<const D: usize>(&mut self, param: &Param<Tensor<D>>) {
            let buffer = self
                .path
                .last()
                .is_some_and(|name| name == "running_mean" || name == "running_var");
            if !buffer {
                self.total += param.lazy_shape().num_elements();
            }
        }
    }
    let mut count = Count::default();
    module.visit(&mut count);
    count.total
}
