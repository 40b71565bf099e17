//! [`Loader`]: batches of preprocessed (and, for training, augmented) samples, built on
//! worker threads that prefetch ahead of the consumer.
//!
//! Determinism: the order of an epoch is a shuffle seeded by `(seed, epoch)`; the patches of
//! a scene are drawn from `(seed, scene)` (the same 3 patches every epoch, like the thesis's
//! fixed 7,500-sample expansion); each sample's augmentation is drawn from
//! `(seed, epoch, scene, patch)`. Batch `b` is always built from the same items by the same
//! code, so the batches are identical whatever the number of workers.

use crate::augment::{AugmentParams, AugmentSpec};
use crate::dataset::Dataset;
use crate::error::DataError;
use crate::frame::RgbdFrame;
use crate::preprocess::{Patch, PreprocessSpec, run, training_patch_around};
use rand::SeedableRng;
use rand::seq::SliceRandom;
use rand_chacha::ChaCha8Rng;
use sha2::{Digest, Sha256};
use std::sync::atomic::{AtomicUsize, Ordering};
use std::sync::mpsc::{Receiver, SyncSender, sync_channel};
use std::sync::{Arc, OnceLock};
use std::thread::JoinHandle;

/// One batch: images `[B, 4, S, S]` CHW contiguous, with their labels.
#[derive(Clone, Debug, PartialEq)]
pub struct Batch {
    /// `batch_size * 4 * input_size²` values: per sample planes R, G, B, D.
    pub images: Vec<f32>,
    /// Recorded alpha of each sample, degrees.
    pub alpha_deg: Vec<f32>,
    /// Recorded r of each sample, millimetres.
    pub r_mm: Vec<f32>,
    /// Dataset index of each sample.
    pub indices: Vec<usize>,
    /// Patch number of each sample within its scene (0 when one patch per scene).
    pub patches: Vec<usize>,
    /// Number of samples in this batch (the last one may be short unless `drop_last`).
    pub batch_size: usize,
    /// Side of each image, pixels.
    pub input_size: u32,
}

impl Batch {
    /// The `4 * S * S` values of sample `i`.
    pub fn image(&self, i: usize) -> Option<&[f32]> {
        let len = 4 * self.input_size as usize * self.input_size as usize;
        self.images.get(i * len..(i + 1) * len)
    }

    /// Samples `range` as a batch of their own (e.g. one data-parallel shard); `None` when
    /// the range reaches past any of the batch's vectors.
    pub fn samples(&self, range: std::ops::Range<usize>) -> Option<Batch> {
        let len = 4 * self.input_size as usize * self.input_size as usize;
        Some(Batch {
            images: self
                .images
                .get(range.start * len..range.end * len)?
                .to_vec(),
            alpha_deg: self.alpha_deg.get(range.clone())?.to_vec(),
            r_mm: self.r_mm.get(range.clone())?.to_vec(),
            indices: self.indices.get(range.clone())?.to_vec(),
            patches: self.patches.get(range.clone())?.to_vec(),
            batch_size: range.len(),
            input_size: self.input_size,
        })
    }
}

/// How a [`Loader`] batches and threads.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct LoaderConfig {
    /// Samples per batch (> 0).
    pub batch_size: usize,
    /// Worker threads; 0 builds batches on the calling thread.
    pub workers: usize,
    /// Seed of shuffling, patches and augmentation.
    pub seed: u64,
    /// Patches per scene: 3 for training (the thesis's expansion), 1 for evaluation
    /// (the nominal patch only).
    pub patches_per_scene: usize,
    /// Shuffle the samples each epoch.
    pub shuffle: bool,
    /// Drop a last, short batch.
    pub drop_last: bool,
    /// Decoded frames kept in memory for the loader's lifetime, at most this many bytes
    /// (RGB plus depth): an epoch after the first decodes no PNG that fits. 0 decodes every
    /// sample every time it is read. Cached or not, the batches are identical.
    pub cache_bytes: usize,
}

/// The frame cache of [`LoaderConfig::train`]: 2 GiB, which holds about 5,500 scenes of
/// 320x240 RGB-D (384 KB each). [`LoaderConfig::eval`] caches nothing (one pass); set it for a
/// loader read every epoch, as training's validation set is.
pub const DEFAULT_CACHE_BYTES: usize = 2 << 30;

/// Batches each worker may build ahead of the consumer.
pub const PREFETCH_PER_WORKER: usize = 2;

impl LoaderConfig {
    /// Training: 3 patches per scene, shuffled, short last batch dropped, 2 workers.
    pub fn train(batch_size: usize, seed: u64) -> LoaderConfig {
        LoaderConfig {
            batch_size,
            workers: 2,
            seed,
            patches_per_scene: 3,
            shuffle: true,
            drop_last: true,
            cache_bytes: DEFAULT_CACHE_BYTES,
        }
    }

    /// Evaluation: the nominal patch, in order, every sample kept, 2 workers, no frame cache.
    pub fn eval(batch_size: usize) -> LoaderConfig {
        LoaderConfig {
            batch_size,
            workers: 2,
            seed: 0,
            patches_per_scene: 1,
            shuffle: false,
            drop_last: false,
            cache_bytes: 0,
        }
    }
}

impl Default for LoaderConfig {
    fn default() -> Self {
        LoaderConfig::eval(16)
    }
}

struct Inner {
    dataset: Arc<Dataset>,
    indices: Vec<usize>,
    spec: PreprocessSpec,
    augment: Option<AugmentSpec>,
    cfg: LoaderConfig,
    cache: FrameCache,
}

/// Decoded frames by dataset index (no slots when the budget is 0), filled on first read while
/// the byte budget lasts; shared
/// by the workers and by every epoch of one loader. A frame that fails to load is not cached,
/// so its error comes again each time.
struct FrameCache {
    slots: Vec<OnceLock<Arc<RgbdFrame>>>,
    budget: usize,
    used: AtomicUsize,
}

impl FrameCache {
    fn new(samples: usize, budget: usize) -> FrameCache {
        let slots = if budget == 0 { 0 } else { samples };
        FrameCache {
            slots: (0..slots).map(|_| OnceLock::new()).collect(),
            budget,
            used: AtomicUsize::new(0),
        }
    }

    /// Sample `idx`'s frame: from the cache, or decoded (and kept if the budget allows).
    fn frame(&self, dataset: &Dataset, idx: usize) -> Result<Arc<RgbdFrame>, DataError> {
        let Some(slot) = self.slots.get(idx) else {
            return dataset.load_frame(idx).map(Arc::new);
        };
        if let Some(frame) = slot.get() {
            return Ok(Arc::clone(frame));
        }
        let frame = Arc::new(dataset.load_frame(idx)?);
        let bytes = frame.rgb.len() + frame.depth.as_ref().map_or(0, |d| 2 * d.len());
        let reserved = self
            .used
            .fetch_update(Ordering::Relaxed, Ordering::Relaxed, |used| {
                (used + bytes <= self.budget).then_some(used + bytes)
            })
            .is_ok();
        // Two workers may decode the same scene at once (its patches are separate items):
        // the loser of `set` gives its reservation back, having cost one decode.
        if reserved && slot.set(Arc::clone(&frame)).is_err() {
            self.used.fetch_sub(bytes, Ordering::Relaxed);
        }
        Ok(frame)
    }

    /// Bytes of decoded frames held.
    fn used(&self) -> usize {
        self.used.load(Ordering::Relaxed)
    }
}

/// Decodes, preprocesses and augments samples on worker threads.
#[derive(Clone)]
pub struct Loader {
    inner: Arc<Inner>,
}

impl std::fmt::Debug for Loader {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("Loader")
            .field("root", &self.inner.dataset.root())
            .field("samples", &self.len_samples())
            .field("cfg", &self.inner.cfg)
            .finish()
    }
}

impl Loader {
    /// A loader over `indices` of `dataset`. `augment: None` (or [`AugmentSpec::none`])
    /// gives exactly the tensors of [`crate::preprocess`] on each sample's patch.
    pub fn new(
        dataset: Arc<Dataset>,
        indices: Vec<usize>,
        spec: PreprocessSpec,
        augment: Option<AugmentSpec>,
        cfg: LoaderConfig,
    ) -> Result<Loader, DataError> {
        spec.validate()?;
        if let Some(a) = &augment {
            a.validate()?;
        }
        let bad = |key: &str, msg: String| Err(DataError::invalid("LoaderConfig", key, msg));
        if cfg.batch_size == 0 {
            return bad("batch_size", "must be > 0".into());
        }
        if cfg.patches_per_scene == 0 {
            return bad("patches_per_scene", "must be > 0".into());
        }
        if let Some(&i) = indices.iter().find(|&&i| i >= dataset.len()) {
            return Err(DataError::Index {
                index: i,
                len: dataset.len(),
            });
        }
        let cache = FrameCache::new(dataset.len(), cfg.cache_bytes);
        Ok(Loader {
            inner: Arc::new(Inner {
                dataset,
                indices,
                spec,
                augment,
                cfg,
                cache,
            }),
        })
    }

    /// Samples per epoch: scenes × patches per scene.
    pub fn len_samples(&self) -> usize {
        self.inner.indices.len() * self.inner.cfg.patches_per_scene
    }

    /// Batches per epoch.
    pub fn len_batches(&self) -> usize {
        let (n, b) = (self.len_samples(), self.inner.cfg.batch_size);
        if self.inner.cfg.drop_last {
            n / b
        } else {
            n.div_ceil(b)
        }
    }

    /// The preprocessing spec.
    pub fn spec(&self) -> &PreprocessSpec {
        &self.inner.spec
    }

    /// Bytes of decoded frames the loader holds (at most [`LoaderConfig::cache_bytes`]).
    pub fn cached_bytes(&self) -> usize {
        self.inner.cache.used()
    }

    /// The batches of epoch `epoch`, in order. Deterministic given `(seed, epoch)` whatever
    /// the number of workers. A sample that cannot be loaded makes its batch an error that
    /// names the dataset, the line and the file; the following batches still come.
    pub fn epoch(&self, epoch: u64) -> EpochIter {
        let items = Arc::new(epoch_items(&self.inner, epoch));
        let n_batches = self.len_batches();
        let workers = self.inner.cfg.workers;
        let mut receivers = Vec::with_capacity(workers);
        let mut handles = Vec::with_capacity(workers);
        for w in 0..workers {
            let (tx, rx) = sync_channel(PREFETCH_PER_WORKER);
            let inner = Arc::clone(&self.inner);
            let items = Arc::clone(&items);
            let spawned = std::thread::Builder::new()
                .name(format!("pih-loader-{w}"))
                .spawn(move || worker(&inner, &items, epoch, w, workers, n_batches, &tx));
            match spawned {
                Ok(h) => {
                    receivers.push(rx);
                    handles.push(h);
                }
                // Could not start a thread: fall back to building on the caller's thread.
                Err(_) => {
                    receivers.clear();
                    handles.clear();
                    break;
                }
            }
        }
        EpochIter {
            inner: Arc::clone(&self.inner),
            items,
            epoch,
            next: 0,
            n_batches,
            receivers,
            handles,
        }
    }
}

/// The (dataset index, patch) items of an epoch, in order.
fn epoch_items(inner: &Inner, epoch: u64) -> Vec<(usize, usize)> {
    let pps = inner.cfg.patches_per_scene;
    let mut items: Vec<(usize, usize)> = inner
        .indices
        .iter()
        .flat_map(|&i| (0..pps).map(move |k| (i, k)))
        .collect();
    if inner.cfg.shuffle {
        let mut rng = derive_rng(inner.cfg.seed, b"shuffle", &[epoch]);
        items.shuffle(&mut rng);
    }
    items
}

/// A ChaCha8 generator seeded from the SHA-256 of a tag and some numbers.
pub(crate) fn derive_rng(seed: u64, tag: &[u8], parts: &[u64]) -> ChaCha8Rng {
    let mut h = Sha256::new();
    h.update(tag);
    h.update(seed.to_le_bytes());
    for p in parts {
        h.update(p.to_le_bytes());
    }
    ChaCha8Rng::from_seed(h.finalize().into())
}

fn build_batch(
    inner: &Inner,
    items: &[(usize, usize)],
    epoch: u64,
    b: usize,
) -> Result<Batch, DataError> {
    let bs = inner.cfg.batch_size;
    let start = b * bs;
    let end = (start + bs).min(items.len());
    let chunk = items.get(start..end).unwrap_or(&[]);
    let len = inner.spec.tensor_len();
    let mut batch = Batch {
        images: vec![0.0; chunk.len() * len],
        alpha_deg: Vec::with_capacity(chunk.len()),
        r_mm: Vec::with_capacity(chunk.len()),
        indices: Vec::with_capacity(chunk.len()),
        patches: Vec::with_capacity(chunk.len()),
        batch_size: chunk.len(),
        input_size: inner.spec.input_size,
    };
    let pps = inner.cfg.patches_per_scene;
    for (slot, &(idx, k)) in batch.images.chunks_exact_mut(len).zip(chunk) {
        let frame = inner.cache.frame(&inner.dataset, idx)?;
        let in_row = |error: DataError| {
            let s = &inner.dataset.samples()[idx];
            DataError::InRow {
                dataset: inner.dataset.root_of(idx).to_path_buf(),
                line: inner.dataset.line_of(idx).unwrap_or(0),
                id: s.id.clone(),
                error: Box::new(error),
            }
        };
        let window = Patch::window(&inner.spec, &frame, Some(&inner.dataset.meta().intrinsics))
            .map_err(in_row)?;
        let patch = if pps == 1 {
            window
        } else {
            let mut rng = derive_rng(inner.cfg.seed, b"patch", &[idx as u64]);
            // Draw all patches of the scene so patch k is the same whichever k is asked.
            let mut p = window;
            for j in 0..=k {
                p = training_patch_around(&window, &inner.spec, j, pps, &mut rng);
            }
            p
        };
        let params = match &inner.augment {
            Some(a) if *a != AugmentSpec::none() => {
                let mut rng =
                    derive_rng(inner.cfg.seed, b"augment", &[epoch, idx as u64, k as u64]);
                a.sample(&mut rng)
            }
            _ => AugmentParams::identity(),
        };
        run(&inner.spec, &frame, &patch, &params, slot, 1).map_err(in_row)?;
        let s = &inner.dataset.samples()[idx];
        batch.alpha_deg.push(params.alpha_deg(s.alpha_deg));
        batch.r_mm.push(s.r_mm);
        batch.indices.push(idx);
        batch.patches.push(k);
    }
    Ok(batch)
}

fn worker(
    inner: &Inner,
    items: &[(usize, usize)],
    epoch: u64,
    w: usize,
    workers: usize,
    n_batches: usize,
    tx: &SyncSender<Result<Batch, DataError>>,
) {
    let mut b = w;
    while b < n_batches {
        if tx.send(build_batch(inner, items, epoch, b)).is_err() {
            return; // the consumer went away
        }
        b += workers;
    }
}

/// The batches of one epoch; dropping it stops the workers.
pub struct EpochIter {
    inner: Arc<Inner>,
    items: Arc<Vec<(usize, usize)>>,
    epoch: u64,
    next: usize,
    n_batches: usize,
    receivers: Vec<Receiver<Result<Batch, DataError>>>,
    handles: Vec<JoinHandle<()>>,
}

impl Iterator for EpochIter {
    type Item = Result<Batch, DataError>;

    fn next(&mut self) -> Option<Self::Item> {
        if self.next >= self.n_batches {
            return None;
        }
        let b = self.next;
        self.next += 1;
        if self.receivers.is_empty() {
            return Some(build_batch(&self.inner, &self.items, self.epoch, b));
        }
        let w = b % self.receivers.len();
        Some(match self.receivers[w].recv() {
            Ok(r) => r,
            Err(_) => Err(DataError::Worker {
                worker: w,
                message: format!("batch {b} never arrived (the thread panicked)"),
            }),
        })
    }

    fn size_hint(&self) -> (usize, Option<usize>) {
        let left = self.n_batches - self.next;
        (left, Some(left))
    }
}

impl ExactSizeIterator for EpochIter {}

impl Drop for EpochIter {
    fn drop(&mut self) {
        self.receivers.clear();
        for h in self.handles.drain(..) {
            let _ = h.join();
        }
    }
}
