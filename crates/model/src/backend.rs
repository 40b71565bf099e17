//! Run-time choice of the compute backend, shared by every binary (`--backend`).

use burn::tensor::Device;
use serde::{Deserialize, Serialize};

use crate::ModelError;

/// A Burn backend that pih can run on.
///
/// All of them are one [`Device`] away in Burn 0.22: the device decides where tensors live.
#[derive(
    Debug, Clone, Copy, PartialEq, Eq, Hash, Default, Serialize, Deserialize, clap::ValueEnum,
)]
#[serde(rename_all = "snake_case")]
pub enum Backend {
    /// burn-flex: pure-Rust CPU backend with SIMD kernels and threads (the fastest CPU backend
    /// here, see the model crate's benchmark).
    #[default]
    Flex,
    /// burn-ndarray: the older pure-Rust CPU backend (deprecated upstream, kept selectable).
    /// Needs the `ndarray` cargo feature.
    Ndarray,
    /// burn-wgpu on the machine's Vulkan/Metal/WebGPU adapter (Mesa lavapipe on a CPU-only
    /// Linux box). Needs the `wgpu` cargo feature.
    Wgpu,
    /// burn-cuda on an NVIDIA GPU. Needs the `cuda` cargo feature.
    Cuda,
}

impl Backend {
    /// Every backend, compiled in or not.
    pub const ALL: [Backend; 4] = [
        Backend::Flex,
        Backend::Ndarray,
        Backend::Wgpu,
        Backend::Cuda,
    ];

    /// The name used on the command line and in configs.
    pub fn name(self) -> &'static str {
        match self {
            Backend::Flex => "flex",
            Backend::Ndarray => "ndarray",
            Backend::Wgpu => "wgpu",
            Backend::Cuda => "cuda",
        }
    }

    /// Whether this build contains the backend.
    pub fn is_compiled(self) -> bool {
        match self {
            Backend::Flex => true,
            Backend::Ndarray => cfg!(feature = "ndarray"),
            Backend::Wgpu => cfg!(feature = "wgpu"),
            Backend::Cuda => cfg!(feature = "cuda"),
        }
    }

    /// The backends this build contains.
    pub fn compiled() -> Vec<Backend> {
        Self::ALL.into_iter().filter(|b| b.is_compiled()).collect()
    }

    /// The device of this backend (inference: no autodiff).
    pub fn device(self) -> Result<Device, ModelError> {
        match self {
            Backend::Flex => Ok(Device::flex()),
            #[cfg(feature = "ndarray")]
            #[allow(deprecated)]
            Backend::Ndarray => Ok(Device::ndarray()),
            #[cfg(feature = "wgpu")]
            Backend::Wgpu => Ok(Device::wgpu(burn::tensor::DeviceKind::DefaultDevice)),
            #[cfg(feature = "cuda")]
            Backend::Cuda => Ok(Device::cuda(0)),
            #[allow(unreachable_patterns)]
            other => Err(ModelError::BackendUnavailable {
                backend: other.name(),
                feature: other.name(),
            }),
        }
    }

    /// The device of this backend with autodiff, for training (feature `autodiff`).
    #[cfg(feature = "autodiff")]
    pub fn training_device(self) -> Result<Device, ModelError> {
        Ok(self.device()?.autodiff())
    }
}

impl std::fmt::Display for Backend {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(self.name())
    }
}
