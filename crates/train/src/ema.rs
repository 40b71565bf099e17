//! An exponential moving average of the weights (`[train] ema_decay`): the model a run keeps
//! is the average of the weights the optimiser passed through over its last steps, not the
//! last step's, which with a high learning rate lands wherever the last batches pushed it.

use burn::module::{Module, ModuleMapper, ModuleVisitor, Param};
use burn::prelude::*;
use model::PihModel;

use crate::TrainError;

/// The moving average of a model's parameters and batch-norm statistics.
///
/// After step `t` (from 1) the average moves towards the weights by `1 - d_t`, with
/// `d_t = min(decay, (1 + t) / (10 + t))`: the average follows the fast-moving weights of
/// the first steps closely and settles to `decay` after `(10 decay - 1) / (1 - decay)` steps
/// (timm's `ModelEma` warm-up).
#[derive(Debug)]
pub struct Ema {
    decay: f64,
    steps: u64,
    model: PihModel,
}

impl Ema {
    /// Starts an average at `model`'s current weights (kept without autodiff).
    pub fn new(model: &PihModel, decay: f64) -> Self {
        Self::resume(model.valid(), decay, 0)
    }

    /// Continues an average `model` that has seen `steps` updates.
    pub fn resume(model: PihModel, decay: f64, steps: u64) -> Self {
        Self {
            decay,
            steps,
            model,
        }
    }

    /// The rate of the next update.
    fn next_decay(&self) -> f64 {
        let t = (self.steps + 1) as f64;
        self.decay.min((1.0 + t) / (10.0 + t))
    }

    /// Moves the average towards `model`'s weights (after an optimiser step).
    pub fn update(&mut self, model: &PihModel) -> Result<(), TrainError> {
        let mut current = Collect(Vec::new());
        model.valid().visit(&mut current);
        let mut blend = Blend {
            current: current.0.into_iter(),
            decay: self.next_decay(),
            visited: 0,
            mismatch: None,
        };
        // On a clone, so a refused update leaves the average as it was.
        let average = self.model.clone().map(&mut blend);
        let left = blend.current.len();
        if let Some(reason) = blend.mismatch.or_else(|| {
            (left > 0).then(|| format!("the model has {left} tensors more than the average"))
        }) {
            return Err(TrainError::Ema {
                reason: format!("the weight average and the model differ: {reason}"),
            });
        }
        self.model = average;
        self.steps += 1;
        Ok(())
    }

    /// The averaged model.
    pub fn model(&self) -> &PihModel {
        &self.model
    }

    /// Updates applied so far.
    pub fn steps(&self) -> u64 {
        self.steps
    }
}

/// Every float parameter and buffer of a model, flattened, in the order the module visits
/// them. The order, not the parameter ids, pairs the two models: a model loaded from a file
/// (a resumed run's weights and its average) gets fresh ids.
struct Collect(Vec<Tensor<1>>);

impl ModuleVisitor for Collect {
    fn visit_float<const D: usize>(&mut self, param: &Param<Tensor<D>>) {
        let value = param.val();
        let n = value.shape().num_elements();
        self.0.push(value.reshape([n]));
    }
}

/// `average = decay * average + (1 - decay) * current`, tensor by tensor in visit order.
struct Blend {
    current: std::vec::IntoIter<Tensor<1>>,
    decay: f64,
    visited: usize,
    /// The first tensor the two models disagree on.
    mismatch: Option<String>,
}

impl ModuleMapper for Blend {
    fn map_float<const D: usize>(&mut self, param: Param<Tensor<D>>) -> Param<Tensor<D>> {
        self.visited += 1;
        if self.mismatch.is_some() {
            return param;
        }
        let dims = param.val().dims();
        let size: usize = dims.iter().product();
        let current = match self.current.next() {
            Some(t) if t.dims() == [size] => t,
            Some(t) => {
                self.mismatch = Some(format!(
                    "tensor {} has {size} values in the average ({dims:?}), {} in the model",
                    self.visited,
                    t.dims()[0]
                ));
                return param;
            }
            None => {
                self.mismatch = Some(format!(
                    "the average has more tensors than the model's {}",
                    self.visited - 1
                ));
                return param;
            }
        };
        let decay = self.decay;
        param.map(|average| {
            average
                .mul_scalar(decay)
                .add(current.reshape(dims).mul_scalar(1.0 - decay))
        })
    }
}

#[cfg(test)]
mod tests {
    use model::{ModelConfig, Variant};

    use super::*;

    fn values(model: &PihModel) -> Vec<Vec<f32>> {
        struct Values(Vec<Vec<f32>>);
        impl ModuleVisitor for Values {
            fn visit_float<const D: usize>(&mut self, param: &Param<Tensor<D>>) {
                self.0
                    .push(param.val().into_data().try_to_vec::<f32>().unwrap());
            }
        }
        let mut v = Values(Vec::new());
        model.visit(&mut v);
        v.0
    }

    /// Every value of `model` plus `delta` (a model the optimiser moved).
    fn shifted(model: &PihModel, delta: f32) -> PihModel {
        struct Shift(f32);
        impl ModuleMapper for Shift {
            fn map_float<const D: usize>(&mut self, param: Param<Tensor<D>>) -> Param<Tensor<D>> {
                let d = self.0;
                param.map(|t| t.add_scalar(d))
            }
        }
        model.valid().map(&mut Shift(delta))
    }

    #[test]
    fn the_average_follows_the_warm_up_then_the_decay() {
        let device = Device::flex();
        let config = ModelConfig::new(Variant::Late)
            .with_width(0.0625)
            .with_input_size(32);
        let start = PihModel::new(&config, &device).unwrap();
        let v0 = values(&start);
        let mut ema = Ema::new(&start, 0.9);
        // Step 1: d = min(0.9, 2 / 11), so the average moves 9/11 of the way to the weights.
        ema.update(&shifted(&start, 1.0)).unwrap();
        let d1 = 2.0f64 / 11.0;
        // Step 2 with the weights 3 above the start: d = min(0.9, 3 / 12).
        ema.update(&shifted(&start, 3.0)).unwrap();
        let d2 = 3.0f64 / 12.0;
        let expected_shift = ((1.0 - d1) * d2 + 3.0 * (1.0 - d2)) as f32;
        let v2 = values(ema.model());
        assert_eq!(v0.len(), v2.len());
        // Parameters and batch-norm statistics alike (the visit covers both).
        assert!(v0.len() > 20, "{}", v0.len());
        for (a, b) in v0.iter().zip(&v2) {
            for (x, y) in a.iter().zip(b) {
                assert!((y - x - expected_shift).abs() < 1e-5, "{x} -> {y}");
            }
        }
        assert_eq!(ema.steps(), 2);
        // After the warm-up the rate is the decay itself.
        let late = Ema::resume(start.valid(), 0.9, 1000);
        assert_eq!(late.next_decay(), 0.9);
        // The source model is not touched.
        assert_eq!(values(&start), v0);
    }

    #[test]
    fn a_model_of_another_shape_is_refused() {
        let device = Device::flex();
        let config = ModelConfig::new(Variant::Rgb)
            .with_width(0.0625)
            .with_input_size(32);
        let a = PihModel::new(&config, &device).unwrap();
        let mut ema = Ema::new(&a, 0.99);
        // Another model of the same config pairs tensor by tensor (as a resumed run's
        // weights and average, loaded with fresh ids, must).
        ema.update(&PihModel::new(&config, &device).unwrap())
            .unwrap();
        let before = values(ema.model());
        let wider = PihModel::new(&config.clone().with_width(0.125), &device).unwrap();
        let err = ema.update(&wider).unwrap_err().to_string();
        assert!(
            err.contains("differ: tensor ") && err.contains("values in the average"),
            "{err}"
        );
        let late = PihModel::new(
            &ModelConfig::new(Variant::Late)
                .with_width(0.0625)
                .with_input_size(32),
            &device,
        )
        .unwrap();
        let err = ema.update(&late).unwrap_err().to_string();
        assert!(
            err.contains("the weight average and the model differ"),
            "{err}"
        );
        assert_eq!(
            values(ema.model()),
            before,
            "a refused update changed the average"
        );
        assert_eq!(ema.steps(), 1);
    }
}
