//! The on-disk description of a network: variant, heads, width and input size.

use serde::{Deserialize, Serialize};

use crate::ModelError;

/// Which inputs a network sees and where RGB and depth are fused (`docs/SPEC.md` §4).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Serialize, Deserialize, clap::ValueEnum)]
#[serde(rename_all = "snake_case")]
pub enum Variant {
    /// RGB only, 3 input channels.
    Rgb,
    /// Depth only, 1 input channel.
    Depth,
    /// RGB-D concatenated before the input, 4 channels.
    Early,
    /// Two backbones (RGB, depth); pooled features concatenated, one FC layer per head.
    Late,
    /// Two full networks (RGB, depth); their per-head probability vectors averaged.
    Parallel,
}

impl Variant {
    /// All five variants, in the order of the thesis's tables.
    pub const ALL: [Variant; 5] = [
        Variant::Rgb,
        Variant::Depth,
        Variant::Early,
        Variant::Late,
        Variant::Parallel,
    ];

    /// The name used in configs and reports (`"rgb"`, `"late"`, ...).
    pub fn name(self) -> &'static str {
        match self {
            Variant::Rgb => "rgb",
            Variant::Depth => "depth",
            Variant::Early => "early",
            Variant::Late => "late",
            Variant::Parallel => "parallel",
        }
    }
}

impl std::fmt::Display for Variant {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(self.name())
    }
}

/// What the heads predict.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Default, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Objective {
    /// Bins over the angle and the radius, trained with cross-entropy (`docs/SPEC.md` §5).
    #[default]
    Classification,
    /// The regression baseline of Table 6.5: `(cos α, sin α)` and `r / r_max`, trained with MSE.
    Regression,
}

/// Whether one network carries both heads or each target gets its own network.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, Default, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum HeadLayout {
    /// One network, two heads (the default).
    #[default]
    Shared,
    /// One network for the angle and another for the radius.
    Separate,
}

/// Configuration of a relative-position network.
///
/// ```
/// use model::{ModelConfig, Variant};
/// let config: ModelConfig = toml::from_str(r#"
///     variant = "late"
///     width = 0.25
///     input_size = 64
/// "#)?;
/// assert_eq!(config.variant, Variant::Late);
/// assert_eq!(config.angle_bins, 16);
/// config.validate()?;
/// # Ok::<(), Box<dyn std::error::Error>>(())
/// ```
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct ModelConfig {
    /// Input modality and fusion point.
    pub variant: Variant,
    /// Width multiplier on the ResNet-18 stage widths 64-128-256-512 (1.0 = torchvision).
    #[serde(default = "default_width")]
    pub width: f32,
    /// Side of the square input image in pixels (240 in the thesis). At least 32.
    #[serde(default = "default_input_size")]
    pub input_size: usize,
    /// Classification into bins, or the regression baseline.
    #[serde(default)]
    pub objective: Objective,
    /// Number of angle bins over [0, 360°) (classification only).
    #[serde(default = "default_bins")]
    pub angle_bins: usize,
    /// Number of radius bins over [0, r_max] (classification only).
    #[serde(default = "default_bins")]
    pub radius_bins: usize,
    /// One network with two heads, or one network per target.
    #[serde(default)]
    pub heads: HeadLayout,
}

fn default_width() -> f32 {
    1.0
}
fn default_input_size() -> usize {
    240
}
fn default_bins() -> usize {
    16
}

impl ModelConfig {
    /// A config with the thesis's defaults (240x240, 16 bins, full width) for `variant`.
    pub fn new(variant: Variant) -> Self {
        Self {
            variant,
            width: default_width(),
            input_size: default_input_size(),
            objective: Objective::default(),
            angle_bins: default_bins(),
            radius_bins: default_bins(),
            heads: HeadLayout::default(),
        }
    }

    /// Sets the width multiplier.
    pub fn with_width(mut self, width: f32) -> Self {
        self.width = width;
        self
    }

    /// Sets the input size.
    pub fn with_input_size(mut self, input_size: usize) -> Self {
        self.input_size = input_size;
        self
    }

    /// Sets the objective.
    pub fn with_objective(mut self, objective: Objective) -> Self {
        self.objective = objective;
        self
    }

    /// Sets the number of angle and radius bins.
    pub fn with_bins(mut self, angle_bins: usize, radius_bins: usize) -> Self {
        self.angle_bins = angle_bins;
        self.radius_bins = radius_bins;
        self
    }

    /// Sets the head layout.
    pub fn with_heads(mut self, heads: HeadLayout) -> Self {
        self.heads = heads;
        self
    }

    /// The four stage widths after the multiplier, e.g. `[64, 128, 256, 512]` at 1.0.
    pub fn stage_widths(&self) -> [usize; 4] {
        [64.0, 128.0, 256.0, 512.0].map(|w: f32| (w * self.width).round().max(1.0) as usize)
    }

    /// Width of the stem convolution (the first stage's width).
    pub fn stem_width(&self) -> usize {
        self.stage_widths()[0]
    }

    /// Output size of the angle head: `angle_bins`, or 2 for `(cos, sin)` regression.
    pub fn angle_outputs(&self) -> usize {
        match self.objective {
            Objective::Classification => self.angle_bins,
            Objective::Regression => 2,
        }
    }

    /// Output size of the radius head: `radius_bins`, or 1 for regression.
    pub fn radius_outputs(&self) -> usize {
        match self.objective {
            Objective::Classification => self.radius_bins,
            Objective::Regression => 1,
        }
    }

    /// Number of input planes the variant reads from the RGB-D tensor.
    pub fn input_channels(&self) -> usize {
        match self.variant {
            Variant::Rgb => 3,
            Variant::Depth => 1,
            Variant::Early | Variant::Late | Variant::Parallel => 4,
        }
    }

    /// Checks every value; the error names the offending key.
    pub fn validate(&self) -> Result<(), ModelError> {
        let invalid = |key: &'static str, reason: String| ModelError::InvalidConfig { key, reason };
        if !(self.width.is_finite() && self.width > 0.0 && self.width <= 4.0) {
            return Err(invalid(
                "width",
                format!("must be in (0, 4], got {}", self.width),
            ));
        }
        if self.input_size < 32 {
            return Err(invalid(
                "input_size",
                format!(
                    "must be at least 32 (ResNet-18 downsamples by 32), got {}",
                    self.input_size
                ),
            ));
        }
        if self.objective == Objective::Classification {
            if self.angle_bins < 2 {
                return Err(invalid(
                    "angle_bins",
                    format!("must be at least 2, got {}", self.angle_bins),
                ));
            }
            if self.radius_bins < 2 {
                return Err(invalid(
                    "radius_bins",
                    format!("must be at least 2, got {}", self.radius_bins),
                ));
            }
        }
        Ok(())
    }
}
