//! ReduceLROnPlateau: lower the learning rate when the validation loss stops improving.
//!
//! Burn ships no such schedule. Semantics follow PyTorch's `ReduceLROnPlateau(mode="min",
//! threshold_mode="rel")`: an epoch improves when `loss < best · (1 − threshold)`; after more
//! than `patience` epochs without improvement the rate is multiplied by `factor` (never below
//! `min_lr`), then `cooldown` epochs pass before counting again.

use serde::{Deserialize, Serialize};

/// Settings of the schedule (the `[train.plateau]` table).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct PlateauConfig {
    /// Multiplier applied on a plateau, in (0, 1). Typical: 0.1–0.5.
    #[serde(default = "default_factor")]
    pub factor: f64,
    /// Epochs without improvement tolerated before lowering the rate. Typical: 2–10.
    #[serde(default = "default_patience")]
    pub patience: usize,
    /// Relative improvement that counts, e.g. 1e-4.
    #[serde(default = "default_threshold")]
    pub threshold: f64,
    /// Epochs to wait after a reduction before counting again.
    #[serde(default)]
    pub cooldown: usize,
    /// Lower bound of the learning rate.
    #[serde(default)]
    pub min_lr: f64,
}

fn default_factor() -> f64 {
    0.5
}
fn default_patience() -> usize {
    3
}
fn default_threshold() -> f64 {
    1e-4
}

impl Default for PlateauConfig {
    fn default() -> Self {
        Self {
            factor: default_factor(),
            patience: default_patience(),
            threshold: default_threshold(),
            cooldown: 0,
            min_lr: 0.0,
        }
    }
}

/// The schedule's state; serialisable so a resumed run continues it exactly.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Plateau {
    config: PlateauConfig,
    lr: f64,
    best: f64,
    bad_epochs: usize,
    cooldown_left: usize,
}

impl Plateau {
    /// Starts at learning rate `lr`.
    pub fn new(config: PlateauConfig, lr: f64) -> Self {
        Self {
            config,
            lr,
            best: f64::INFINITY,
            bad_epochs: 0,
            cooldown_left: 0,
        }
    }

    /// The current learning rate.
    pub fn lr(&self) -> f64 {
        self.lr
    }

    /// Records one epoch's validation loss; returns the learning rate for the next epoch.
    pub fn step(&mut self, loss: f64) -> f64 {
        if loss < self.best * (1.0 - self.config.threshold) || self.best.is_infinite() {
            self.best = loss;
            self.bad_epochs = 0;
        } else {
            self.bad_epochs += 1;
        }
        if self.cooldown_left > 0 {
            self.cooldown_left -= 1;
            self.bad_epochs = 0;
        }
        if self.bad_epochs > self.config.patience {
            self.lr = (self.lr * self.config.factor).max(self.config.min_lr);
            self.cooldown_left = self.config.cooldown;
            self.bad_epochs = 0;
        }
        self.lr
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn reduces_after_patience_epochs_without_improvement() {
        let config = PlateauConfig {
            factor: 0.1,
            patience: 2,
            ..Default::default()
        };
        let mut s = Plateau::new(config, 1e-3);
        assert_eq!(s.step(1.0), 1e-3);
        assert_eq!(s.step(0.9), 1e-3);
        // Three epochs without improvement: the third exceeds patience 2.
        assert_eq!(s.step(0.95), 1e-3);
        assert_eq!(s.step(0.9), 1e-3);
        assert!((s.step(0.91) - 1e-4).abs() < 1e-12);
        // Counting starts again.
        assert!((s.step(0.92) - 1e-4).abs() < 1e-12);
    }

    #[test]
    fn tiny_improvements_below_threshold_do_not_count() {
        let config = PlateauConfig {
            factor: 0.5,
            patience: 0,
            threshold: 0.01,
            ..Default::default()
        };
        let mut s = Plateau::new(config, 1.0);
        s.step(1.0);
        // 0.995 is not 1 % better than 1.0.
        assert_eq!(s.step(0.995), 0.5);
    }

    #[test]
    fn respects_min_lr_and_cooldown() {
        let config = PlateauConfig {
            factor: 0.1,
            patience: 0,
            cooldown: 1,
            min_lr: 0.05,
            threshold: 0.0,
        };
        let mut s = Plateau::new(config, 1.0);
        s.step(1.0);
        assert!((s.step(1.0) - 0.1).abs() < 1e-12);
        // Cooldown epoch: no reduction.
        assert!((s.step(1.0) - 0.1).abs() < 1e-12);
        assert!((s.step(1.0) - 0.05).abs() < 1e-12);
        assert!((s.step(1.0) - 0.05).abs() < 1e-12);
    }
}
