//! Parameter search for the 12 impedance parameters.
//!
//! The article learned them with PPO in simulation (Appendix D §III-E). Here: the cross-entropy
//! method (CEM) over the parameters in log₁₀ space, against a pluggable [`Objective`]. The
//! shipped objective, [`SimObjective`], runs insertions in the in-crate contact simulation
//! ([`crate::run_episode`]) and scores success rate and time.

use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use rand_distr::{Distribution, StandardNormal};

use crate::{SimTask, run_episode};
use control::ControlConfig;
use control::ControlError;
use control::{Admittance, AdmittanceParams};

/// Result of evaluating one parameter set.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Evaluation {
    /// Episodes run.
    pub episodes: u32,
    /// Fraction of successful insertions, in `[0, 1]`.
    pub success_rate: f64,
    /// Mean time of the successful insertions (s); NaN when there were none.
    pub mean_success_time_s: f64,
    /// The score to maximise (objective-specific; `−∞` for parameters that cannot run).
    pub score: f64,
}

impl Evaluation {
    /// The evaluation of a parameter set that cannot even be built (e.g. unstable).
    pub fn rejected() -> Self {
        Self {
            episodes: 0,
            success_rate: 0.0,
            mean_success_time_s: f64::NAN,
            score: f64::NEG_INFINITY,
        }
    }
}

/// Something that scores impedance parameters. Higher is better.
pub trait Objective {
    /// Scores `params` on the episodes named by `seeds` (the same seeds for every candidate of
    /// a generation, so candidates are compared on the same draws).
    fn evaluate(
        &mut self,
        params: &AdmittanceParams,
        seeds: &[u64],
    ) -> Result<Evaluation, ControlError>;
}

/// Insertions in the simulated cell: `score = success_rate − time_weight · mean(tᵢ / T)`, with
/// `tᵢ` the time of episode `i` (the time limit `T` for a failure).
#[derive(Clone, Debug)]
pub struct SimObjective {
    /// Everything but the admittance parameters.
    pub base: ControlConfig,
    /// The simulated task.
    pub task: SimTask,
    /// Run with the simulated camera.
    pub vision: bool,
    /// Weight of time against success. Typical 0.1.
    pub time_weight: f64,
}

impl Objective for SimObjective {
    fn evaluate(
        &mut self,
        params: &AdmittanceParams,
        seeds: &[u64],
    ) -> Result<Evaluation, ControlError> {
        if Admittance::new(*params, self.base.timing.period_s).is_err() {
            return Ok(Evaluation::rejected());
        }
        let mut config = self.base.clone();
        config.admittance = *params;
        let (mut successes, mut success_time, mut time_cost) = (0_u32, 0.0, 0.0);
        let limit = self.task.episode_timeout_s;
        for &seed in seeds {
            let out = run_episode(&config, &self.task, seed, self.vision)?;
            if out.success {
                successes += 1;
                success_time += out.time_s;
                time_cost += out.time_s / limit;
            } else {
                time_cost += 1.0;
            }
        }
        let n = seeds.len().max(1) as f64;
        let success_rate = f64::from(successes) / n;
        Ok(Evaluation {
            episodes: seeds.len() as u32,
            success_rate,
            mean_success_time_s: if successes > 0 {
                success_time / f64::from(successes)
            } else {
                f64::NAN
            },
            score: success_rate - self.time_weight * time_cost / n,
        })
    }
}

/// Settings of the cross-entropy search.
#[derive(Clone, Debug, PartialEq)]
pub struct CemConfig {
    /// Generations.
    pub generations: u32,
    /// Candidates per generation.
    pub population: u32,
    /// Fraction of the population kept as the elite. Typical 0.25.
    pub elite_fraction: f64,
    /// Episodes per candidate.
    pub episodes_per_candidate: u32,
    /// Episodes of the final held-out evaluation.
    pub evaluation_episodes: u32,
    /// Initial standard deviation of each parameter (decades). Typical 0.3.
    pub initial_log_std: f64,
    /// Floor on the standard deviation (decades). Typical 0.02.
    pub min_log_std: f64,
    /// Weight of the new elite statistics in the update, in `(0, 1]`. Typical 0.7.
    pub smoothing: f64,
    /// Seed of the search.
    pub seed: u64,
    /// Bounds of each parameter `(lo, hi)`, in [`AdmittanceParams::to_array`] order; must be > 0.
    pub bounds: [(f64, f64); 12],
}

impl CemConfig {
    /// Search bounds that bracket the typical values of every parameter by a decade or more.
    pub const DEFAULT_BOUNDS: [(f64, f64); 12] = [
        (0.1, 20.0),      // mass_xy_kg
        (0.1, 20.0),      // mass_z_kg
        (0.001, 1.0),     // inertia_rxy_kg_m2
        (0.001, 1.0),     // inertia_rz_kg_m2
        (10.0, 5000.0),   // damping_xy_n_s_per_m
        (10.0, 5000.0),   // damping_z_n_s_per_m
        (0.05, 50.0),     // damping_rxy_n_m_s_per_rad
        (0.05, 50.0),     // damping_rz_n_m_s_per_rad
        (1.0, 2000.0),    // stiffness_xy_n_per_m
        (100.0, 10000.0), // stiffness_z_n_per_m
        (0.1, 200.0),     // stiffness_rxy_n_m_per_rad
        (0.1, 200.0),     // stiffness_rz_n_m_per_rad
    ];

    fn validate(&self) -> Result<(), ControlError> {
        let bad = |reason: &str| {
            Err(ControlError::Tuning {
                reason: reason.to_string(),
            })
        };
        if self.generations == 0 || self.population < 2 || self.episodes_per_candidate == 0 {
            return bad("generations, episodes must be >= 1 and population >= 2");
        }
        if !(self.elite_fraction > 0.0 && self.elite_fraction <= 1.0) {
            return bad("elite_fraction must be in (0, 1]");
        }
        if !(self.smoothing > 0.0 && self.smoothing <= 1.0) {
            return bad("smoothing must be in (0, 1]");
        }
        if !(self.initial_log_std > 0.0 && self.min_log_std >= 0.0) {
            return bad("initial_log_std must be > 0 and min_log_std >= 0");
        }
        for (i, (lo, hi)) in self.bounds.iter().enumerate() {
            if !(*lo > 0.0 && lo <= hi && hi.is_finite()) {
                return Err(ControlError::Tuning {
                    reason: format!(
                        "bounds of `{}` must satisfy 0 < lo <= hi < inf, got ({lo}, {hi})",
                        AdmittanceParams::NAMES[i]
                    ),
                });
            }
        }
        Ok(())
    }
}

impl Default for CemConfig {
    fn default() -> Self {
        Self {
            generations: 8,
            population: 16,
            elite_fraction: 0.25,
            episodes_per_candidate: 12,
            evaluation_episodes: 200,
            initial_log_std: 0.3,
            min_log_std: 0.02,
            smoothing: 0.7,
            seed: 1,
            bounds: Self::DEFAULT_BOUNDS,
        }
    }
}

/// Statistics of one generation.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct GenerationSummary {
    /// 0-based generation.
    pub generation: u32,
    /// Best candidate's evaluation this generation.
    pub best: Evaluation,
    /// Mean score of the elite.
    pub elite_mean_score: f64,
    /// Mean standard deviation of the search distribution after the update (decades).
    pub mean_log_std: f64,
}

/// Outcome of a search.
#[derive(Clone, Debug, PartialEq)]
pub struct TuningResult {
    /// The chosen parameters.
    pub best: AdmittanceParams,
    /// Their held-out evaluation (`evaluation_episodes` fresh episodes).
    pub evaluation: Evaluation,
    /// Held-out evaluation of the starting point, on the same episodes.
    pub start_evaluation: Evaluation,
    /// One entry per generation.
    pub history: Vec<GenerationSummary>,
}

fn to_log(params: &AdmittanceParams, bounds: &[(f64, f64); 12]) -> [f64; 12] {
    let mut out = [0.0; 12];
    for ((o, v), (lo, hi)) in out.iter_mut().zip(params.to_array()).zip(bounds) {
        *o = v.clamp(*lo, *hi).log10();
    }
    out
}

fn from_log(x: &[f64; 12], bounds: &[(f64, f64); 12]) -> AdmittanceParams {
    let mut v = [0.0; 12];
    for ((o, l), (lo, hi)) in v.iter_mut().zip(x).zip(bounds) {
        *o = 10_f64.powf(*l).clamp(*lo, *hi);
    }
    AdmittanceParams::from_array(v)
}

/// Runs the cross-entropy method from `start`; calls `progress` after each generation.
///
/// Each generation draws `population` candidates from a diagonal Gaussian in log₁₀ space
/// (clipped to the bounds), scores them all on the same fresh seeds, and moves the mean and
/// standard deviation toward the elite's. At the end the final mean and the best candidate seen
/// are re-scored on `evaluation_episodes` held-out episodes, and the better one is returned.
pub fn cross_entropy(
    objective: &mut dyn Objective,
    start: &AdmittanceParams,
    config: &CemConfig,
    progress: &mut dyn FnMut(&GenerationSummary),
) -> Result<TuningResult, ControlError> {
    config.validate()?;
    let mut rng = ChaCha8Rng::seed_from_u64(config.seed);
    let bounds = &config.bounds;
    let mut mean = to_log(start, bounds);
    let mut std = [config.initial_log_std; 12];
    let elite_n = ((f64::from(config.population) * config.elite_fraction).round() as usize).max(1);
    let mut best: Option<(f64, AdmittanceParams)> = None;
    let mut history = Vec::with_capacity(config.generations as usize);
    for generation in 0..config.generations {
        let seeds: Vec<u64> = (0..config.episodes_per_candidate)
            .map(|_| rng.random())
            .collect();
        let mut scored: Vec<([f64; 12], Evaluation)> =
            Vec::with_capacity(config.population as usize);
        for i in 0..config.population {
            let mut x = mean;
            // Candidate 0 of each generation is the current mean itself.
            if i > 0 {
                for ((xi, s), (lo, hi)) in x.iter_mut().zip(std).zip(bounds) {
                    let z: f64 = StandardNormal.sample(&mut rng);
                    *xi = (*xi + s * z).clamp(lo.log10(), hi.log10());
                }
            }
            let eval = objective.evaluate(&from_log(&x, bounds), &seeds)?;
            scored.push((x, eval));
        }
        scored.sort_by(|a, b| b.1.score.total_cmp(&a.1.score));
        let elite = scored.get(..elite_n).unwrap_or(&scored);
        let finite: Vec<&([f64; 12], Evaluation)> =
            elite.iter().filter(|e| e.1.score.is_finite()).collect();
        if !finite.is_empty() {
            let k = finite.len() as f64;
            for j in 0..12 {
                let m = finite.iter().map(|e| e.0[j]).sum::<f64>() / k;
                let var = finite.iter().map(|e| (e.0[j] - m).powi(2)).sum::<f64>() / k;
                mean[j] = config.smoothing * m + (1.0 - config.smoothing) * mean[j];
                std[j] = (config.smoothing * var.sqrt() + (1.0 - config.smoothing) * std[j])
                    .max(config.min_log_std);
            }
        }
        let Some(top) = scored.first() else {
            return Err(ControlError::Tuning {
                reason: "empty population".to_string(),
            });
        };
        if best.as_ref().is_none_or(|(s, _)| top.1.score > *s) {
            best = Some((top.1.score, from_log(&top.0, bounds)));
        }
        let summary = GenerationSummary {
            generation,
            best: top.1,
            elite_mean_score: finite.iter().map(|e| e.1.score).sum::<f64>()
                / finite.len().max(1) as f64,
            mean_log_std: std.iter().sum::<f64>() / 12.0,
        };
        progress(&summary);
        history.push(summary);
    }
    // Held-out comparison of the final mean, the best candidate seen and the start.
    let seeds: Vec<u64> = (0..config.evaluation_episodes)
        .map(|_| rng.random())
        .collect();
    let final_mean = from_log(&mean, bounds);
    let mean_eval = objective.evaluate(&final_mean, &seeds)?;
    let start_evaluation = objective.evaluate(start, &seeds)?;
    let (mut chosen, mut evaluation) = (final_mean, mean_eval);
    if let Some((_, candidate)) = best {
        let e = objective.evaluate(&candidate, &seeds)?;
        if e.score > evaluation.score {
            chosen = candidate;
            evaluation = e;
        }
    }
    Ok(TuningResult {
        best: chosen,
        evaluation,
        start_evaluation,
        history,
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A smooth objective with a known optimum, to check the search itself.
    struct Bowl {
        target: [f64; 12],
        calls: usize,
    }

    impl Objective for Bowl {
        fn evaluate(
            &mut self,
            p: &AdmittanceParams,
            _seeds: &[u64],
        ) -> Result<Evaluation, ControlError> {
            self.calls += 1;
            let d: f64 = p
                .to_array()
                .iter()
                .zip(self.target)
                .map(|(v, t)| (v.log10() - t.log10()).powi(2))
                .sum();
            Ok(Evaluation {
                episodes: 1,
                success_rate: 1.0,
                mean_success_time_s: 1.0,
                score: -d,
            })
        }
    }

    #[test]
    fn cem_finds_the_optimum_of_a_bowl() {
        let target = AdmittanceParams {
            mass_xy_kg: 5.0,
            stiffness_xy_n_per_m: 20.0,
            damping_z_n_s_per_m: 1500.0,
            ..AdmittanceParams::default()
        };
        let mut bowl = Bowl {
            target: target.to_array(),
            calls: 0,
        };
        let cfg = CemConfig {
            generations: 40,
            population: 24,
            episodes_per_candidate: 1,
            evaluation_episodes: 1,
            ..CemConfig::default()
        };
        let mut generations = 0;
        let result = cross_entropy(&mut bowl, &AdmittanceParams::default(), &cfg, &mut |_| {
            generations += 1
        })
        .unwrap();
        assert_eq!(generations, 40);
        assert_eq!(bowl.calls, 40 * 24 + 3);
        for (got, want) in result.best.to_array().iter().zip(target.to_array()) {
            assert!((got.log10() - want.log10()).abs() < 0.05, "{got} vs {want}");
        }
        assert!(result.evaluation.score >= result.start_evaluation.score);
    }

    #[test]
    fn unstable_candidates_are_rejected_not_fatal() {
        let mut objective = SimObjective {
            base: ControlConfig::default(),
            task: SimTask::classic_pih(),
            vision: false,
            time_weight: 0.1,
        };
        let p = AdmittanceParams {
            stiffness_z_n_per_m: -5.0,
            ..AdmittanceParams::default()
        };
        let e = objective.evaluate(&p, &[1, 2]).unwrap();
        assert_eq!(e.score, f64::NEG_INFINITY);
    }

    #[test]
    fn bad_search_settings_are_rejected() {
        let mut bowl = Bowl {
            target: AdmittanceParams::default().to_array(),
            calls: 0,
        };
        let mut cfg = CemConfig::default();
        cfg.bounds[3] = (0.0, 1.0);
        let err =
            cross_entropy(&mut bowl, &AdmittanceParams::default(), &cfg, &mut |_| {}).unwrap_err();
        assert!(err.to_string().contains("inertia_rz_kg_m2"), "{err}");
    }
}
