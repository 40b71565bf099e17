#![doc = include_str!("../README.md")]

mod atomic;
mod augment;
mod check;
mod dataset;
mod error;
mod format;
mod frame;
mod kinds;
mod loader;
mod merge;
mod meta;
mod preprocess;
mod synth;

pub use atomic::{remove_file_if_exists, write_atomic};
pub use augment::{AugmentParams, AugmentSpec};
pub use check::check;
pub use dataset::{Dataset, META_FILE, SAMPLES_FILE, Sample, samples_csv, split_for_id};
pub use error::DataError;
pub use format::{
    MAX_PNG_SIDE, decode_depth_png, decode_rgb_png, encode_depth_png, encode_rgb_png,
    read_depth_png, read_rgb_png,
};
pub use frame::RgbdFrame;
pub use kinds::{Background, CameraKind, Split, Task, circular_error_deg};
pub use loader::{
    Batch, DEFAULT_CACHE_BYTES, EpochIter, Loader, LoaderConfig, PREFETCH_PER_WORKER,
};
pub use merge::{MergeReport, merge};
pub use meta::{DatasetMeta, Distortion, DistortionModel, FORMAT_VERSION, Intrinsics};
pub use preprocess::{
    DepthBand, DepthReference, InvalidDepth, MIN_SCALE_FRACTION, Patch, PatchSpec, PreprocessSpec,
    RoiSpec, preprocess, preprocess_into, preprocess_into_split, training_patch,
    training_patch_around, training_patches,
};
pub use synth::noise::{
    LIDAR_RANGE_MM, STEREO_BASELINE_MM, STEREO_DISPARITY_STEP_PX, STEREO_RANGE_MM,
    STEREO_SIGMA_DISPARITY_PX,
};
pub use synth::writer::{SceneSource, write_scenes, write_synthetic};
pub use synth::{
    Colours, Label, LabelPixels, LabelProjector, PegState, SynthConfig, SyntheticCell, TrialCamera,
    intrinsics_for,
};
