//! The datasets a config trains on: synthesised into the cache or read from disk, checked
//! against the config.

use std::path::{Path, PathBuf};
use std::sync::Arc;
use std::time::Instant;

use data::{Dataset, SynthConfig};

use crate::TrainError;
use crate::config::{LoadedConfig, RehearseSection, SynthSection};
use crate::trainer::{progress_bar, sha256_hex};
use rundir::RunDir;

/// Synthesises (or reuses from the cache) the dataset of `section`.
pub fn synthetic_dataset(
    section: &SynthSection,
    runs_dir: &Path,
    progress: bool,
) -> Result<PathBuf, TrainError> {
    synthesise_with(
        &section.to_synth_config(),
        section.renderer(),
        runs_dir,
        progress,
    )
}

/// Which renderer draws a synthetic set.
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq, serde::Serialize, serde::Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Renderer {
    /// pih's own generator ([`data::SyntheticCell`]), the one runs train on.
    #[default]
    Pih,
    /// The second renderer of the same cell, written apart from it ([`altcell::AltCell`]).
    Altcell,
    /// Both: each scene drawn by the second renderer with this probability (in thousandths),
    /// by pih's generator otherwise, chosen by the scene's seed and index ([`Mixed`];
    /// `[data.synth] altcell_fraction`).
    Mixed {
        /// The second renderer's share of the scenes, ‰ (1..=999).
        altcell_per_mille: u16,
    },
    /// The third renderer, written apart from both ([`rastercell::RasterCell`]): no run
    /// trains on it and no recipe was chosen on it, so `train generalise`'s rows drawn by it
    /// are the held-out check of a renderer nothing here has seen.
    Rastercell,
}

impl Renderer {
    /// Its name in tables.
    pub fn name(self) -> String {
        match self {
            Renderer::Pih => "pih's generator".into(),
            Renderer::Altcell => "altcell (written apart)".into(),
            Renderer::Mixed { altcell_per_mille } => format!(
                "pih's generator + {} % altcell",
                f64::from(altcell_per_mille) / 10.0
            ),
            Renderer::Rastercell => "rastercell (written apart, chose nothing)".into(),
        }
    }

    /// Its one-word name, in a row that shifts another factor on this renderer.
    pub fn short_name(self) -> &'static str {
        match self {
            Renderer::Pih => "pih",
            Renderer::Altcell => "altcell",
            Renderer::Mixed { .. } => "mixed",
            Renderer::Rastercell => "rastercell",
        }
    }

    /// The renderer of a share `fraction` of scenes drawn by the second renderer: pih's
    /// generator at 0, the second renderer at 1, both between (rounded to thousandths).
    pub fn with_altcell_fraction(fraction: f32) -> Renderer {
        let per_mille = (f64::from(fraction.clamp(0.0, 1.0)) * 1000.0).round() as u16;
        match per_mille {
            0 => Renderer::Pih,
            1000.. => Renderer::Altcell,
            altcell_per_mille => Renderer::Mixed { altcell_per_mille },
        }
    }
}

/// Scenes of both renderers, one dataset: scene `i` is the second renderer's scene `i` with
/// probability `altcell_per_mille / 1000` — decided by a hash of the seed and `i`, so the
/// choice is the same whichever scenes are drawn and in whatever order — and pih's
/// generator's scene `i` otherwise. Its metadata is the documented format's (both renderers
/// write the same).
pub struct Mixed {
    pih: data::SyntheticCell,
    altcell: altcell::AltCell,
    seed: u64,
    altcell_per_mille: u16,
}

impl Mixed {
    /// Both renderers of `cfg`, the second drawing `altcell_per_mille` ‰ of the scenes.
    pub fn new(cfg: &SynthConfig, altcell_per_mille: u16) -> Result<Mixed, TrainError> {
        Ok(Mixed {
            pih: data::SyntheticCell::new(cfg.clone())?,
            altcell: altcell::AltCell::new(cfg.clone())?,
            seed: cfg.seed,
            altcell_per_mille,
        })
    }

    /// Whether scene `index` is the second renderer's.
    pub fn is_altcell(&self, index: u64) -> bool {
        let digest = sha256_hex(format!("mixed {} {index}", self.seed).as_bytes());
        let draw = u64::from_str_radix(&digest[..12], 16).unwrap_or(0) % 1000;
        draw < u64::from(self.altcell_per_mille)
    }
}

impl data::SceneSource for Mixed {
    fn scene(&self, index: u64) -> (data::RgbdFrame, data::Label) {
        if self.is_altcell(index) {
            self.altcell.scene(index)
        } else {
            self.pih.scene(index)
        }
    }

    fn meta(&self) -> data::DatasetMeta {
        let mut meta = self.pih.meta();
        meta.description = Some(format!(
            "{} of pih's synthetic cell and altcell: {}",
            Renderer::Mixed {
                altcell_per_mille: self.altcell_per_mille
            }
            .name(),
            meta.description.unwrap_or_default()
        ));
        meta
    }
}

/// Synthesises (or reuses from `<runs_dir>/datasets/`, keyed by the whole config) the
/// dataset of `cfg` with pih's generator.
pub fn synthesise(
    cfg: &SynthConfig,
    runs_dir: &Path,
    progress: bool,
) -> Result<PathBuf, TrainError> {
    synthesise_with(cfg, Renderer::Pih, runs_dir, progress)
}

/// [`synthesise`] with any renderer; the cache keys of pih's sets are those of
/// [`synthesise`], the other renderers' are their own (prefixed `altcell-`, `mixed-` or
/// `rastercell-`, and keyed by the renderer's `VERSION` too).
pub fn synthesise_with(
    cfg: &SynthConfig,
    renderer: Renderer,
    runs_dir: &Path,
    progress: bool,
) -> Result<PathBuf, TrainError> {
    let mut key = serde_json::to_vec(cfg).unwrap_or_default();
    let prefix = match renderer {
        Renderer::Pih => "",
        Renderer::Altcell => {
            key.extend_from_slice(format!("altcell v{}", altcell::VERSION).as_bytes());
            "altcell-"
        }
        Renderer::Mixed { altcell_per_mille } => {
            key.extend_from_slice(
                format!("mixed {altcell_per_mille} altcell v{}", altcell::VERSION).as_bytes(),
            );
            "mixed-"
        }
        Renderer::Rastercell => {
            key.extend_from_slice(format!("rastercell v{}", rastercell::VERSION).as_bytes());
            "rastercell-"
        }
    };
    let hash = sha256_hex(&key);
    let name = format!(
        "{prefix}{:?}-{:?}-{:?}-n{}-{}",
        cfg.task,
        cfg.camera,
        cfg.background,
        cfg.n,
        &hash[..12]
    )
    .to_lowercase();
    let cache = runs_dir.join("datasets");
    let dir = cache.join(&name);
    if let Ok(ds) = Dataset::open(&dir)
        && ds.len() == cfg.n
    {
        return Ok(dir);
    }
    std::fs::create_dir_all(&cache).map_err(|e| TrainError::io(&cache, e))?;
    let partial = cache.join(format!(".{name}.partial-{}", std::process::id()));
    let bar = progress_bar(progress, cfg.n as u64, "synth");
    let started = Instant::now();
    let report = |done: usize, _| bar.set_position(done as u64);
    match renderer {
        Renderer::Pih => data::write_synthetic(cfg, &partial, &report)?,
        Renderer::Altcell => data::write_scenes(
            &altcell::AltCell::new(cfg.clone())?,
            cfg.n,
            &partial,
            &report,
        )?,
        Renderer::Mixed { altcell_per_mille } => data::write_scenes(
            &Mixed::new(cfg, altcell_per_mille)?,
            cfg.n,
            &partial,
            &report,
        )?,
        Renderer::Rastercell => data::write_scenes(
            &rastercell::RasterCell::new(cfg.clone())?,
            cfg.n,
            &partial,
            &report,
        )?,
    };
    bar.finish_and_clear();
    if dir.exists() {
        std::fs::remove_dir_all(&dir).map_err(|e| TrainError::io(&dir, e))?;
    }
    std::fs::rename(&partial, &dir).map_err(|e| TrainError::io(&dir, e))?;
    log::info!(
        "synthesised {} scenes ({:?}, {:?}, {:?}, {}) into {} in {:.1} s",
        cfg.n,
        cfg.task,
        cfg.camera,
        cfg.background,
        renderer.name(),
        dir.display(),
        started.elapsed().as_secs_f64()
    );
    Ok(dir)
}

/// The datasets of a config: (train/val source, test source).
pub fn datasets(
    loaded: &LoadedConfig,
    runs_dir: &Path,
    progress: bool,
) -> Result<(Arc<Dataset>, Option<Arc<Dataset>>), TrainError> {
    let c = &loaded.config;
    let main_dir = match (&c.data.path, &c.data.synth) {
        (Some(p), _) => loaded.resolve(p),
        (None, Some(s)) => synthetic_dataset(s, runs_dir, progress)?,
        (None, None) => {
            return Err(TrainError::InvalidConfig {
                path: loaded.path.clone(),
                key: "data".into(),
                reason: "needs `path` or a `[data.synth]` table".into(),
            });
        }
    };
    let mut main = Dataset::open(&main_dir)?;
    check_dataset(loaded, &main_dir, &main)?;
    if let Some(r) = &c.data.rehearse {
        main = rehearse(loaded, r, main, runs_dir, progress)?;
    }
    let main = Arc::new(main);
    let test = match (&c.data.test_path, &c.data.test_synth) {
        (Some(p), _) => Some(loaded.resolve(p)),
        (None, Some(s)) => Some(synthetic_dataset(s, runs_dir, progress)?),
        (None, None) => None,
    };
    let test = match test {
        Some(dir) => {
            let ds = Dataset::open(&dir)?;
            check_dataset(loaded, &dir, &ds)?;
            if ds.meta().task != main.meta().task {
                return Err(TrainError::Mismatch {
                    dataset: dir,
                    config: loaded.path.clone(),
                    reason: format!(
                        "test task {:?} differs from training task {:?}",
                        ds.meta().task,
                        main.meta().task
                    ),
                });
            }
            Some(Arc::new(ds))
        }
        None => None,
    };
    Ok((main, test))
}

/// `main` with `r.scenes` training-split scenes of the rehearsal data appended to its
/// training split (a draw without replacement, seeded by the config's seed).
fn rehearse(
    loaded: &LoadedConfig,
    r: &RehearseSection,
    main: Dataset,
    runs_dir: &Path,
    progress: bool,
) -> Result<Dataset, TrainError> {
    let c = &loaded.config;
    let invalid = |reason: String| TrainError::InvalidConfig {
        path: loaded.path.clone(),
        key: "data.rehearse".into(),
        reason,
    };
    let dir = match (&r.path, &r.synth, &c.init) {
        (Some(p), _, _) => loaded.resolve(p),
        (None, Some(s), _) => synthetic_dataset(s, runs_dir, progress)?,
        (None, None, Some(init)) => {
            let source = LoadedConfig::load(&RunDir::at(init).file("config.toml"), &[])?;
            match (&source.config.data.synth, &source.config.data.path) {
                (Some(s), _) => synthetic_dataset(s, runs_dir, progress)?,
                (None, Some(p)) if p.is_absolute() => p.clone(),
                (None, p) => {
                    return Err(invalid(format!(
                        "names no `path` or `synth`, and the `init` run {} trained on {}: \
                         give `data.rehearse.path`",
                        init.display(),
                        p.as_ref().map_or_else(
                            || "no recorded data".to_owned(),
                            |p| format!(
                                "`{}`, relative to a config file the run does not record",
                                p.display()
                            )
                        )
                    )));
                }
            }
        }
        (None, None, None) => {
            return Err(invalid(
                "names no `path` or `synth`, and there is no `init`".into(),
            ));
        }
    };
    let other = Dataset::open(&dir)?;
    check_dataset(loaded, &dir, &other)?;
    let pool = other.split_indices(data::Split::Train);
    if r.scenes > pool.len() {
        return Err(TrainError::InvalidConfig {
            path: loaded.path.clone(),
            key: "data.rehearse.scenes".into(),
            reason: format!(
                "is {} but {} has only {} training scenes",
                r.scenes,
                dir.display(),
                pool.len()
            ),
        });
    }
    let picked = pick(&pool, r.scenes, c.seed);
    main.with_rehearsal(&other, &picked)
        .map_err(TrainError::from)
}

/// `n` of `pool`, without replacement, in the order drawn; deterministic in `seed`.
fn pick(pool: &[usize], n: usize, seed: u64) -> Vec<usize> {
    use rand::SeedableRng;
    let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(seed ^ 0x7265_6865_6172_7365);
    rand::seq::index::sample(&mut rng, pool.len(), n)
        .into_iter()
        .map(|i| pool[i])
        .collect()
}

/// Checks that a dataset fits the config (task, radius domain).
pub fn check_dataset(loaded: &LoadedConfig, dir: &Path, ds: &Dataset) -> Result<(), TrainError> {
    let meta = ds.meta();
    let mismatch = |reason: String| TrainError::Mismatch {
        dataset: dir.to_path_buf(),
        config: loaded.path.clone(),
        reason,
    };
    if let Some(task) = loaded.config.data.task
        && task != meta.task
    {
        return Err(mismatch(format!(
            "config data.task is {task:?}, dataset task is {:?}",
            meta.task
        )));
    }
    if meta.r_max_mm.is_nan() || meta.r_max_mm <= 0.0 {
        return Err(mismatch(format!(
            "dataset r_max_mm is {}, must be positive",
            meta.r_max_mm
        )));
    }
    if ds.is_empty() {
        return Err(mismatch("dataset has no samples".into()));
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    #![allow(clippy::unwrap_used)]
    use super::*;
    use data::SceneSource;

    /// A mixed set draws about its share of scenes with the second renderer, the same ones
    /// every time, and each scene is exactly that renderer's scene of the same index.
    #[test]
    fn a_mixed_set_draws_its_share_from_each_renderer() {
        let mut cfg = SynthConfig::for_task(data::Task::ClassicPih, data::CameraKind::Stereo);
        cfg.width = 64;
        cfg.height = 48;
        let mixed = Mixed::new(&cfg, 300).unwrap();
        let alt: Vec<u64> = (0..1000).filter(|&i| mixed.is_altcell(i)).collect();
        assert!((250..350).contains(&alt.len()), "{} of 1000", alt.len());
        let again = Mixed::new(&cfg, 300).unwrap();
        assert!((0..1000).all(|i| again.is_altcell(i) == mixed.is_altcell(i)));
        let pih = data::SyntheticCell::new(cfg.clone()).unwrap();
        let second = altcell::AltCell::new(cfg.clone()).unwrap();
        let first_pih = (0..1000).find(|&i| !mixed.is_altcell(i)).unwrap();
        assert_eq!(mixed.scene(alt[0]), second.scene(alt[0]));
        assert_eq!(mixed.scene(first_pih), pih.scene(first_pih));
        let meta = mixed.meta();
        assert_eq!(meta.intrinsics, pih.meta().intrinsics);
        assert!(
            meta.description
                .as_deref()
                .is_some_and(|d| d.contains("30 % altcell")),
            "{meta:?}"
        );
    }
}
