//! Saving and loading weights: Burn's own record format, and torchvision state dicts.

use std::fs;
use std::path::{Path, PathBuf};

use burn::module::Module;
use burn::prelude::*;
use burn::store::ModuleRecord;
use burn::store::{ApplyResult, ModuleSnapshot, PytorchStore, SafetensorsStore};

use crate::{ModelConfig, ModelError, PihModel, Variant};

impl PihModel {
    /// The weights in Burn's record format (burnpack), as bytes.
    pub fn to_bytes(&self) -> Result<Vec<u8>, ModelError> {
        let record = self.clone().into_record();
        let bytes = record.into_bytes().map_err(|e| ModelError::Record {
            path: PathBuf::from("<memory>"),
            reason: e.to_string(),
        })?;
        Ok(bytes.to_vec())
    }

    /// Saves the weights atomically to `path` (Burn's record format).
    pub fn save(&self, path: &Path) -> Result<(), ModelError> {
        self.save_bytes(path).map(drop)
    }

    /// [`save`](Self::save), returning the bytes written (e.g. to hash them).
    pub fn save_bytes(&self, path: &Path) -> Result<Vec<u8>, ModelError> {
        let bytes = self.to_bytes().map_err(|e| e.at(path))?;
        data::write_atomic(path, &bytes)?;
        Ok(bytes)
    }

    /// Builds a model from `config` and loads its weights from `path`.
    pub fn load(config: &ModelConfig, path: &Path, device: &Device) -> Result<Self, ModelError> {
        let bytes = fs::read(path).map_err(|source| ModelError::Io {
            path: path.to_path_buf(),
            source,
        })?;
        Self::from_file_bytes(config, bytes, path, device)
    }

    /// [`from_bytes`](Self::from_bytes) of bytes read from `path`, which errors name.
    pub fn from_file_bytes(
        config: &ModelConfig,
        bytes: Vec<u8>,
        path: &Path,
        device: &Device,
    ) -> Result<Self, ModelError> {
        Self::from_bytes(config, bytes, device).map_err(|e| e.at(path))
    }

    /// Builds a model from `config` and loads weights from burnpack `bytes`.
    pub fn from_bytes(
        config: &ModelConfig,
        bytes: Vec<u8>,
        device: &Device,
    ) -> Result<Self, ModelError> {
        let record_error = |reason: String| ModelError::Record {
            path: PathBuf::from("<memory>"),
            reason,
        };
        let record = ModuleRecord::from_bytes(burn::tensor::Bytes::from_bytes_vec(bytes))
            .map_err(|e| record_error(e.to_string()))?;
        Self::new(config, device)?
            .try_load_record(record)
            .map_err(|e| record_error(e.to_string()))
    }

    /// Loads a torchvision ResNet-18 state dict (`.pt`/`.pth` or `.safetensors`) into the RGB
    /// backbone (`conv1` ... `layer4`; torchvision's `fc` is ignored, our heads keep their
    /// initialisation). Works for every variant with an RGB stream at width 1.0: `rgb`, `late`
    /// and `parallel`.
    ///
    /// Keys are remapped from torchvision's layout (`downsample.0` → `downsample.conv`,
    /// `downsample.1` → `downsample.bn`, `weight`/`bias` of batch norms → `gamma`/`beta`).
    /// A missing tensor or one with the wrong shape is an error that names it.
    pub fn import_torchvision(mut self, path: &Path) -> Result<Self, ModelError> {
        let config = self.config().clone();
        if config.stage_widths() != [64, 128, 256, 512] {
            return Err(ModelError::ImportUnsupported {
                reason: format!(
                    "width {} gives stages {:?}",
                    config.width,
                    config.stage_widths()
                ),
            });
        }
        let backbone = match self.net.rgb_backbone_mut() {
            Some(backbone) => backbone,
            None => {
                return Err(ModelError::ImportUnsupported {
                    reason: format!("variant `{}` has no RGB backbone", config.variant),
                });
            }
        };
        let extension = path
            .extension()
            .and_then(|e| e.to_str())
            .unwrap_or_default()
            .to_ascii_lowercase();
        let remap = [
            (r"downsample\.0\.", "downsample.conv."),
            (r"downsample\.1\.", "downsample.bn."),
        ];
        let record_error = |reason: String| ModelError::Record {
            path: path.to_path_buf(),
            reason,
        };
        let result: ApplyResult = match extension.as_str() {
            "safetensors" => {
                let mut store = SafetensorsStore::from_file(path)
                    .with_from_adapter(burn::store::PyTorchToBurnAdapter)
                    .allow_partial(true)
                    .validate(false);
                for (from, to) in remap {
                    store = store.with_key_remapping(from, to);
                }
                backbone
                    .load_from(&mut store)
                    .map_err(|e| record_error(e.to_string()))?
            }
            "pt" | "pth" | "bin" => {
                let mut store = PytorchStore::from_file(path)
                    .allow_partial(true)
                    .validate(false);
                for (from, to) in remap {
                    store = store.with_key_remapping(from, to);
                }
                backbone
                    .load_from(&mut store)
                    .map_err(|e| record_error(e.to_string()))?
            }
            other => {
                return Err(record_error(format!(
                    "unknown state-dict extension `{other}`: expected .pt, .pth or .safetensors"
                )));
            }
        };
        if let Some(error) = result.errors.first() {
            let (name, reason) = match error {
                burn::store::ApplyError::ShapeMismatch {
                    path,
                    expected,
                    found,
                } => (
                    path.clone(),
                    format!("expected shape {expected:?}, found {found:?}"),
                ),
                other => (String::new(), other.to_string()),
            };
            return Err(ModelError::BadTensor {
                path: path.to_path_buf(),
                name,
                reason,
            });
        }
        if !result.missing.is_empty() {
            return Err(ModelError::MissingTensors {
                path: path.to_path_buf(),
                names: result.missing.into_iter().map(|(name, _)| name).collect(),
            });
        }
        Ok(self)
    }
}

/// Whether `variant` has an RGB backbone torchvision weights can go into.
pub fn accepts_torchvision(variant: Variant) -> bool {
    matches!(variant, Variant::Rgb | Variant::Late | Variant::Parallel)
}
