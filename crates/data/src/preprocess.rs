//! THE preprocessing path, shared bit for bit by training and inference (`docs/SPEC.md` §3).
//!
//! One [`PreprocessSpec`] configures it; [`preprocess`] / [`preprocess_into`] run it. The
//! training loader calls the same inner function, with an identity augmentation when
//! augmentation is off, so the tensors are byte-identical (tested).
//!
//! Steps, per output pixel `(u, v)` of the `S x S` output (`S = input_size`):
//! 1. **180° rotation** (`rotate_180`): the output pixel `(u, v)` reads patch position
//!    `(S-1-u, S-1-v)`. It is a fixed transform applied identically in training and at
//!    deployment, so labels stay as recorded in the insertion frame: the network learns
//!    the mapping from rotated images, nothing is relabelled.
//! 2. **Region of interest / patch**: the patch ([`Patch`], source-pixel coordinates) is
//!    mapped onto the output square. [`Patch::nominal`] is the square window of
//!    [`RoiSpec`] (the camera is rigid on the gripper, so the region around the peg tip is a
//!    fixed window of the image); [`training_patches`] draws the 3 patches per scene of
//!    varied size and shape around it. A non-square patch is stretched to the square.
//! 3. **Resampling**: RGB bilinear (with `n x n` supersampling when the patch is more than
//!    1.5x larger than the output), depth nearest-neighbour (depth is never interpolated
//!    across edges or invalid pixels). Outside the frame: black RGB and invalid depth.
//! 4. **Background filter** (`background_filter`): RGB is set to black where the depth is
//!    invalid or outside the band `[near_m, far_m]` (thesis Appendix B).
//! 5. **Normalisation**: RGB `(c/255 - mean)/std` per channel; depth
//!    `d = clamp((far - z)/(far - near), 0, 1)` (near = 1, far = 0), invalid depth = 0, then
//!    `(d - depth_mean)/depth_std`. With `depth_reference = "patch_median"` the band is
//!    centred on the patch's median valid depth instead of fixed at `[near, far]`. With
//!    `invalid_depth = "apart"` an invalid pixel is `d = -1` instead of 0, a value of its own
//!    rather than the far end of the band (a stereo camera's pixels nearer than its minimum
//!    range are invalid: with the default they read as far away).
//!
//! Output: `4 * S * S` f32, CHW planes R, G, B, D.

use crate::augment::AugmentParams;
use crate::error::DataError;
use crate::frame::RgbdFrame;
use crate::meta::Intrinsics;
use rand::Rng;
use serde::{Deserialize, Serialize};
use sha2::{Digest, Sha256};
use std::path::Path;

/// A depth band in metres, `near_m < far_m`.
#[derive(Serialize, Deserialize, Clone, Copy, PartialEq, Debug)]
#[serde(deny_unknown_fields)]
pub struct DepthBand {
    /// Nearest depth kept, metres.
    pub near_m: f32,
    /// Farthest depth kept, metres.
    pub far_m: f32,
}

/// The region of interest: a square window around where the peg tip sits in the image.
#[derive(Serialize, Deserialize, Clone, Copy, PartialEq, Debug)]
#[serde(deny_unknown_fields, default)]
pub struct RoiSpec {
    /// Centre x as a fraction of the frame width (0.5 = middle).
    pub x_frac: f32,
    /// Centre y as a fraction of the frame height.
    pub y_frac: f32,
    /// Side of the square window as a fraction of `min(width, height)`; with `size_mm`, the
    /// probe window whose depths measure the distance.
    pub size_frac: f32,
    /// The window's side in millimetres at the measured distance (optional; `None`: the
    /// window is `size_frac` of the frame). Each frame's window is then
    /// `fx · size_mm / z` by `fy · size_mm / z` pixels, `z` the median valid depth inside the
    /// `size_frac` window, so a millimetre is the same number of input pixels at any camera
    /// distance and focal length ([`Patch::window`]; issue #39).
    #[serde(skip_serializing_if = "Option::is_none")]
    pub size_mm: Option<f32>,
}

impl Default for RoiSpec {
    fn default() -> Self {
        RoiSpec {
            x_frac: 0.5,
            y_frac: 0.5,
            size_frac: 1.0,
            size_mm: None,
        }
    }
}

/// How the training patches vary around the nominal window (the "3 patches per scene").
#[derive(Serialize, Deserialize, Clone, Copy, PartialEq, Debug)]
#[serde(deny_unknown_fields, default)]
pub struct PatchSpec {
    /// Range of the patch size relative to the nominal window (stratified over the patches).
    pub scale: [f32; 2],
    /// Range of the aspect ratio width/height (log-uniform).
    pub aspect: [f32; 2],
    /// Largest shift of the patch centre, as a fraction of the nominal side, per axis.
    pub shift_frac: f32,
}

impl Default for PatchSpec {
    fn default() -> Self {
        PatchSpec {
            scale: [0.8, 1.2],
            aspect: [0.87, 1.15],
            shift_frac: 0.05,
        }
    }
}

/// What the depth channel is measured from.
#[derive(Serialize, Deserialize, Clone, Copy, PartialEq, Eq, Debug, Default)]
#[serde(rename_all = "snake_case")]
pub enum DepthReference {
    /// `d = clamp((far - z)/(far - near), 0, 1)`: absolute depth in the band (the thesis).
    #[default]
    Absolute,
    /// `d = clamp(½ + (m - z)/(far - near), 0, 1)` with `m` the median of the patch's valid
    /// depths: depth relative to the scene (a camera mounted nearer or farther shifts `m`, not
    /// `d`); the band keeps its width `far - near`.
    PatchMedian,
}

impl DepthReference {
    fn is_absolute(&self) -> bool {
        *self == DepthReference::Absolute
    }
}

/// What an invalid depth pixel (no return, out of the sensor's range, occluded) becomes in
/// the normalised depth `d` (before `depth_mean` / `depth_std`).
#[derive(Serialize, Deserialize, Clone, Copy, PartialEq, Eq, Debug, Default)]
#[serde(rename_all = "snake_case")]
pub enum InvalidDepth {
    /// `d = 0`: the far end of the band, like the background (the thesis).
    #[default]
    Far,
    /// `d = -1`: a value no valid depth takes, one band's width beyond the far end.
    Apart,
}

impl InvalidDepth {
    fn is_far(&self) -> bool {
        *self == InvalidDepth::Far
    }

    /// The normalised depth `d` of an invalid pixel.
    pub fn value(self) -> f32 {
        match self {
            InvalidDepth::Far => 0.0,
            InvalidDepth::Apart => -1.0,
        }
    }
}

/// Everything that defines the preprocessing; it travels inside every saved model.
#[derive(Serialize, Deserialize, Clone, PartialEq, Debug)]
#[serde(deny_unknown_fields, default)]
pub struct PreprocessSpec {
    /// Side of the square network input in pixels (240).
    pub input_size: u32,
    /// The region of interest (nominal patch).
    pub roi: RoiSpec,
    /// Depth band of the background filter; `None` = filter off.
    pub background_filter: Option<DepthBand>,
    /// Rotate the patch by 180° (thesis §5.2.1 deployment step).
    pub rotate_180: bool,
    /// Depth mapped to 1 (metres).
    pub depth_near_m: f32,
    /// Depth mapped to 0 (metres).
    pub depth_far_m: f32,
    /// What the depth channel is measured from: absolute (the band `[near, far]`, default)
    /// or the patch's median depth (optional in TOML).
    #[serde(skip_serializing_if = "DepthReference::is_absolute")]
    pub depth_reference: DepthReference,
    /// What an invalid depth becomes: the band's far end (default) or a value of its own
    /// (optional in TOML; not written when the default, so earlier runs keep their hashes).
    #[serde(skip_serializing_if = "InvalidDepth::is_far")]
    pub invalid_depth: InvalidDepth,
    /// Per-channel mean of RGB in [0, 1].
    pub rgb_mean: [f32; 3],
    /// Per-channel standard deviation of RGB in [0, 1].
    pub rgb_std: [f32; 3],
    /// Mean subtracted from the normalised depth.
    pub depth_mean: f32,
    /// Standard deviation dividing the normalised depth.
    pub depth_std: f32,
    /// The training-patch variation.
    pub patches: PatchSpec,
}

impl Default for PreprocessSpec {
    fn default() -> Self {
        PreprocessSpec {
            input_size: 240,
            roi: RoiSpec::default(),
            background_filter: None,
            rotate_180: true,
            depth_near_m: 0.04,
            depth_far_m: 0.16,
            depth_reference: DepthReference::Absolute,
            invalid_depth: InvalidDepth::Far,
            rgb_mean: [0.485, 0.456, 0.406],
            rgb_std: [0.229, 0.224, 0.225],
            depth_mean: 0.5,
            depth_std: 0.5,
            patches: PatchSpec::default(),
        }
    }
}

const SPEC: &str = "PreprocessSpec";

impl PreprocessSpec {
    /// SHA-256 (lowercase hex) of the canonical serialisation: compact JSON with the fields
    /// in declaration order and floats in their shortest round-trip form.
    pub fn hash(&self) -> String {
        let json = serde_json::to_string(self).unwrap_or_default();
        hex(&Sha256::digest(json.as_bytes()))
    }

    /// Checks every value's range.
    pub fn validate(&self) -> Result<(), DataError> {
        let bad = |key: &str, msg: String| Err(DataError::invalid(SPEC, key, msg));
        if !(8..=4096).contains(&self.input_size) {
            return bad(
                "input_size",
                format!("must be in 8..=4096, got {}", self.input_size),
            );
        }
        let r = self.roi;
        for (k, v) in [("roi.x_frac", r.x_frac), ("roi.y_frac", r.y_frac)] {
            if !(0.0..=1.0).contains(&v) {
                return bad(k, format!("must be in [0, 1], got {v}"));
            }
        }
        if !(r.size_frac > 0.0 && r.size_frac <= 4.0) {
            return bad(
                "roi.size_frac",
                format!("must be in (0, 4], got {}", r.size_frac),
            );
        }
        if let Some(b) = self.background_filter
            && !(b.near_m.is_finite()
                && b.near_m >= 0.0
                && b.far_m.is_finite()
                && b.far_m > b.near_m)
        {
            return bad(
                "background_filter",
                format!("needs 0 <= near_m < far_m, got {} .. {}", b.near_m, b.far_m),
            );
        }
        if !(self.depth_near_m.is_finite()
            && self.depth_near_m >= 0.0
            && self.depth_far_m.is_finite()
            && self.depth_far_m > self.depth_near_m)
        {
            return bad(
                "depth_near_m",
                format!(
                    "needs 0 <= depth_near_m < depth_far_m, got {} .. {}",
                    self.depth_near_m, self.depth_far_m
                ),
            );
        }
        for (i, (&m, &s)) in self.rgb_mean.iter().zip(&self.rgb_std).enumerate() {
            if !(m.is_finite() && crate::error::is_positive(s)) {
                return bad(
                    &format!("rgb_std[{i}]"),
                    format!("mean {m} / std {s}: std must be > 0, both finite"),
                );
            }
        }
        if !(self.depth_mean.is_finite() && crate::error::is_positive(self.depth_std)) {
            return bad("depth_std", format!("must be > 0, got {}", self.depth_std));
        }
        if let Some(mm) = r.size_mm
            && !(mm.is_finite() && (1.0..=500.0).contains(&mm))
        {
            return bad("roi.size_mm", format!("must be in [1, 500] mm, got {mm}"));
        }
        let p = self.patches;
        if !(p.scale[0] > 0.0 && p.scale[0] <= p.scale[1] && p.scale[1].is_finite()) {
            return bad(
                "patches.scale",
                format!("needs 0 < lo <= hi, got {:?}", p.scale),
            );
        }
        if !(p.aspect[0] > 0.0 && p.aspect[0] <= p.aspect[1] && p.aspect[1].is_finite()) {
            return bad(
                "patches.aspect",
                format!("needs 0 < lo <= hi, got {:?}", p.aspect),
            );
        }
        if !(p.shift_frac.is_finite() && (0.0..=1.0).contains(&p.shift_frac)) {
            return bad(
                "patches.shift_frac",
                format!("must be in [0, 1], got {}", p.shift_frac),
            );
        }
        Ok(())
    }

    /// Parses a TOML spec (missing keys take their defaults, unknown keys are errors) and
    /// validates it; `path` is only used in error messages.
    pub fn from_toml_str(text: &str, path: &Path) -> Result<PreprocessSpec, DataError> {
        let spec: PreprocessSpec =
            toml::from_str(text).map_err(|e| DataError::from_toml(path, text, &e))?;
        spec.validate()?;
        Ok(spec)
    }

    /// The spec as TOML text.
    pub fn to_toml(&self) -> String {
        toml::to_string(self).unwrap_or_default()
    }

    /// Number of f32 values of one preprocessed sample: `4 * input_size²`.
    pub fn tensor_len(&self) -> usize {
        4 * self.input_size as usize * self.input_size as usize
    }
}

pub(crate) fn hex(bytes: &[u8]) -> String {
    bytes.iter().map(|b| format!("{b:02x}")).collect()
}

/// A crop window in source-pixel coordinates (pixel `i` covers `[i, i+1)`).
///
/// The 3-patches expansion draws these ([`training_patches`]); inference uses
/// [`Patch::nominal`].
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct Patch {
    /// Left edge, pixels.
    pub x0: f32,
    /// Top edge, pixels.
    pub y0: f32,
    /// Width, pixels.
    pub width: f32,
    /// Height, pixels.
    pub height: f32,
}

impl Patch {
    /// The nominal window of `spec.roi` in a `frame_w x frame_h` frame.
    pub fn nominal(spec: &PreprocessSpec, frame_w: u32, frame_h: u32) -> Patch {
        let side = spec.roi.size_frac * frame_w.min(frame_h) as f32;
        let cx = spec.roi.x_frac * frame_w as f32;
        let cy = spec.roi.y_frac * frame_h as f32;
        Patch {
            x0: cx - 0.5 * side,
            y0: cy - 0.5 * side,
            width: side,
            height: side,
        }
    }

    /// Centre of the window, pixels.
    pub fn centre(&self) -> (f32, f32) {
        (self.x0 + 0.5 * self.width, self.y0 + 0.5 * self.height)
    }

    /// The window the network sees in `frame`, in training and on the cell alike: without
    /// `roi.size_mm` [`Patch::nominal`]; with it, a window of `size_mm` at the distance the
    /// frame's own depth measures — the median valid depth `z` inside the nominal window —
    /// centred where the nominal one is, `fx · size_mm / z` pixels wide and
    /// `fy · size_mm / z` high (`intrinsics` of the frame's camera). A frame whose nominal
    /// window has valid depth in fewer than [`MIN_SCALE_FRACTION`] of its pixels, or no
    /// intrinsics, is [`DataError::NoScale`]. The median is of the raw depth units, so the
    /// window is the same bits wherever it is computed.
    pub fn window(
        spec: &PreprocessSpec,
        frame: &RgbdFrame,
        intrinsics: Option<&Intrinsics>,
    ) -> Result<Patch, DataError> {
        let nominal = Patch::nominal(spec, frame.width, frame.height);
        let Some(size_mm) = spec.roi.size_mm else {
            return Ok(nominal);
        };
        let no = |reason: String| Err(DataError::NoScale { reason });
        let Some(intr) = intrinsics else {
            return no(format!(
                "roi.size_mm = {size_mm} needs the camera's intrinsics (fx, fy) and none were given"
            ));
        };
        if !(crate::error::is_positive(intr.fx) && crate::error::is_positive(intr.fy)) {
            return no(format!(
                "intrinsics fx {} / fy {} must be > 0",
                intr.fx, intr.fy
            ));
        }
        let Some(depth) = &frame.depth else {
            return no("the frame has no depth image".into());
        };
        let (w, h) = (frame.width as usize, frame.height as usize);
        let clip = |a: f32, n: usize| (a.max(0.0) as usize).min(n);
        let (x0, x1) = (clip(nominal.x0, w), clip(nominal.x0 + nominal.width, w));
        let (y0, y1) = (clip(nominal.y0, h), clip(nominal.y0 + nominal.height, h));
        let mut valid: Vec<u16> = Vec::with_capacity((x1 - x0) * (y1 - y0));
        for row in depth.chunks_exact(w.max(1)).take(y1).skip(y0) {
            valid.extend(row[x0..x1].iter().copied().filter(|&d| d > 0));
        }
        let total = (x1 - x0) * (y1 - y0);
        if total == 0 || (valid.len() as f32) < MIN_SCALE_FRACTION * total as f32 {
            return no(format!(
                "{} of the {total} pixels of the {:.0}x{:.0} probe window at ({:.0}, {:.0}) have \
                 depth; at least {:.0} % are needed",
                valid.len(),
                nominal.width,
                nominal.height,
                nominal.x0,
                nominal.y0,
                100.0 * MIN_SCALE_FRACTION
            ));
        }
        let mid = valid.len() / 2;
        let (_, &mut median, _) = valid.select_nth_unstable(mid);
        let z_mm = f32::from(median) * frame.depth_scale_m * 1e3;
        let (pw, ph) = (intr.fx * size_mm / z_mm, intr.fy * size_mm / z_mm);
        let (cx, cy) = nominal.centre();
        Ok(Patch {
            x0: cx - 0.5 * pw,
            y0: cy - 0.5 * ph,
            width: pw,
            height: ph,
        })
    }
}

/// The least share of the probe window's pixels that must have depth for [`Patch::window`]
/// to measure the distance: a tenth, nearly a thousand pixels of a 96x96 window (a stereo
/// camera loses the pixels nearer than its minimum range and in occlusion shadows: of the
/// quick start's 3,000 training scenes the emptiest window kept 17 %, 16 kept under 25 %).
pub const MIN_SCALE_FRACTION: f32 = 0.1;

/// The 3 training patches of one scene: sizes stratified over `spec.patches.scale` (one
/// small, one middle, one large), aspect log-uniform in `spec.patches.aspect`, centres
/// shifted by up to `shift_frac` of the nominal side. All keep the ROI centre inside.
pub fn training_patches(spec: &PreprocessSpec, w: u32, h: u32, rng: &mut impl Rng) -> [Patch; 3] {
    let mut out = [Patch::nominal(spec, w, h); 3];
    for (k, p) in out.iter_mut().enumerate() {
        *p = training_patch(spec, w, h, k, 3, rng);
    }
    out
}

/// Patch `k` of `n` stratified training patches (see [`training_patches`]).
pub fn training_patch(
    spec: &PreprocessSpec,
    w: u32,
    h: u32,
    k: usize,
    n: usize,
    rng: &mut impl Rng,
) -> Patch {
    training_patch_around(&Patch::nominal(spec, w, h), spec, k, n, rng)
}

/// Patch `k` of `n` stratified training patches around the frame's window `window`
/// ([`Patch::window`]; [`training_patch`] is this around the nominal one).
pub fn training_patch_around(
    window: &Patch,
    spec: &PreprocessSpec,
    k: usize,
    n: usize,
    rng: &mut impl Rng,
) -> Patch {
    let (sw, sh) = (window.width, window.height);
    let (cx, cy) = window.centre();
    let ps = spec.patches;
    let n = n.max(1) as f32;
    let u: f32 = rng.random();
    let scale = ps.scale[0] + (ps.scale[1] - ps.scale[0]) * ((k as f32 + u) / n);
    let (la, lb) = (ps.aspect[0].ln(), ps.aspect[1].ln());
    let aspect = (la + (lb - la) * rng.random::<f32>()).exp();
    let pw = sw * scale * aspect.sqrt();
    let ph = sh * scale / aspect.sqrt();
    let dx = (rng.random::<f32>() * 2.0 - 1.0) * ps.shift_frac * sw;
    let dy = (rng.random::<f32>() * 2.0 - 1.0) * ps.shift_frac * sh;
    Patch {
        x0: cx + dx - 0.5 * pw,
        y0: cy + dy - 0.5 * ph,
        width: pw,
        height: ph,
    }
}

/// THE one preprocessing function: 4 planes (R, G, B, D) of `input_size²`, CHW, f32,
/// normalised. See the module docs for the steps.
pub fn preprocess(
    spec: &PreprocessSpec,
    frame: &RgbdFrame,
    patch: &Patch,
) -> Result<Vec<f32>, DataError> {
    let mut out = vec![0.0; spec.tensor_len()];
    preprocess_into(spec, frame, patch, &mut out)?;
    Ok(out)
}

/// [`preprocess`] into a caller's buffer of `4 * input_size²` values; allocation-free.
pub fn preprocess_into(
    spec: &PreprocessSpec,
    frame: &RgbdFrame,
    patch: &Patch,
    out: &mut [f32],
) -> Result<(), DataError> {
    preprocess_into_split(spec, frame, patch, out, 1)
}

/// [`preprocess_into`] with the output rows split into `parts` (the first on this thread,
/// the others on rayon's pool): every pixel is computed alone, so the values are the same
/// bits for any `parts` (tested). For a single frame on an idle robot PC; training
/// preprocesses many samples at once on its loader threads instead.
pub fn preprocess_into_split(
    spec: &PreprocessSpec,
    frame: &RgbdFrame,
    patch: &Patch,
    out: &mut [f32],
    parts: usize,
) -> Result<(), DataError> {
    run(spec, frame, patch, &AugmentParams::identity(), out, parts)
}

/// The affine map from output-square coordinates `q ∈ [-½, ½]²` to source pixels:
/// `src = c + A q`.
#[derive(Clone, Copy, Debug)]
struct Warp {
    c: [f32; 2],
    a: [[f32; 2]; 2],
}

impl Warp {
    /// `frame_width`: the source's width in pixels, the axis of the mirror.
    fn new(spec: &PreprocessSpec, patch: &Patch, aug: &AugmentParams, frame_width: f32) -> Warp {
        let (pcx, pcy) = patch.centre();
        let flip = if spec.rotate_180 { -1.0 } else { 1.0 };
        let s = aug.zoom;
        let (sin, cos) = aug.roll_rad.sin_cos();
        // A = R(roll) * zoom * diag(w, h) * flip.
        let (w, h) = (patch.width * s * flip, patch.height * s * flip);
        let mut warp = Warp {
            c: [
                pcx + aug.shift_frac[0] * patch.width,
                pcy + aug.shift_frac[1] * patch.height,
            ],
            a: [[cos * w, -sin * h], [sin * w, cos * h]],
        };
        if aug.mirror {
            // The patch of the frame mirrored about its centre column (x -> width - x, the
            // principal point's column for a centred camera): source x = width - (c + A q).
            warp.c[0] = frame_width - warp.c[0];
            warp.a[0] = [-warp.a[0][0], -warp.a[0][1]];
        }
        warp
    }
}

/// The inner loop shared by inference (identity augmentation) and training, its output
/// rows in `parts` bands (see [`preprocess_into_split`]; training runs one).
pub(crate) fn run(
    spec: &PreprocessSpec,
    frame: &RgbdFrame,
    patch: &Patch,
    aug: &AugmentParams,
    out: &mut [f32],
    parts: usize,
) -> Result<(), DataError> {
    frame.validate()?;
    let n = spec.input_size as usize;
    let plane = n * n;
    if out.len() != 4 * plane {
        return Err(DataError::invalid(
            "preprocess_into",
            "out",
            format!("has {} values, needs 4 * {n}² = {}", out.len(), 4 * plane),
        ));
    }
    if !(patch.width.is_finite()
        && patch.height.is_finite()
        && patch.width > 0.0
        && patch.height > 0.0
        && patch.x0.is_finite()
        && patch.y0.is_finite())
    {
        return Err(DataError::invalid(
            "preprocess",
            "patch",
            format!("{patch:?} is empty or not finite"),
        ));
    }
    let warp = Warp::new(spec, patch, aug, frame.width as f32);
    let (fw, fh) = (frame.width as usize, frame.height as usize);
    let (wf, hf) = (frame.width as f32, frame.height as f32);
    let inv_n = 1.0 / n as f32;
    // Source pixels per output pixel along each output axis.
    let step_u = [warp.a[0][0] * inv_n, warp.a[1][0] * inv_n];
    let step_v = [warp.a[0][1] * inv_n, warp.a[1][1] * inv_n];
    let footprint = (step_u[0].hypot(step_u[1])).max(step_v[0].hypot(step_v[1]));
    let ss = if footprint > 1.5 {
        (footprint.ceil() as usize).min(4)
    } else {
        1
    };
    let inv_ss2 = 1.0 / (ss * ss) as f32;
    let rgb = &frame.rgb;
    let depth = frame.depth.as_deref();
    let scale_m = frame.depth_scale_m;
    let inv_range = 1.0 / (spec.depth_far_m - spec.depth_near_m);
    let inv_std = [
        1.0 / spec.rgb_std[0],
        1.0 / spec.rgb_std[1],
        1.0 / spec.rgb_std[2],
    ];
    let inv_dstd = 1.0 / spec.depth_std;
    let photometric = aug.photometric();

    let (r_out, rest) = out.split_at_mut(plane);
    let (g_out, rest) = rest.split_at_mut(plane);
    let (b_out, d_out) = rest.split_at_mut(plane);

    // Bilinear RGB at continuous source position (x, y) (pixel centres at i + 0.5).
    let bilinear = |x: f32, y: f32| -> [f32; 3] {
        if !(x >= 0.0 && y >= 0.0 && x < wf && y < hf) {
            return [0.0; 3];
        }
        let fx = (x - 0.5).max(0.0);
        let fy = (y - 0.5).max(0.0);
        let x0 = (fx as usize).min(fw - 1);
        let y0 = (fy as usize).min(fh - 1);
        let x1 = (x0 + 1).min(fw - 1);
        let y1 = (y0 + 1).min(fh - 1);
        let tx = fx - x0 as f32;
        let ty = fy - y0 as f32;
        let i00 = 3 * (y0 * fw + x0);
        let i01 = 3 * (y0 * fw + x1);
        let i10 = 3 * (y1 * fw + x0);
        let i11 = 3 * (y1 * fw + x1);
        let mut c = [0.0f32; 3];
        for (k, ck) in c.iter_mut().enumerate() {
            let p00 = rgb[i00 + k] as f32;
            let p01 = rgb[i01 + k] as f32;
            let p10 = rgb[i10 + k] as f32;
            let p11 = rgb[i11 + k] as f32;
            let top = p00 + (p01 - p00) * tx;
            let bot = p10 + (p11 - p10) * tx;
            *ck = top + (bot - top) * ty;
        }
        c
    };

    // The output rows from `v0` on, a slice of each plane (whole rows): every pixel on its
    // own.
    let rows = |v0: usize, [r_out, g_out, b_out, d_out]: [&mut [f32]; 4]| {
        for (row, at0) in (0..r_out.len()).step_by(n).enumerate() {
            let v = v0 + row;
            let qv = (v as f32 + 0.5) * inv_n - 0.5;
            for u in 0..n {
                let (at, idx) = (at0 + u, v * n + u);
                let qu = (u as f32 + 0.5) * inv_n - 0.5;
                let sx = warp.c[0] + warp.a[0][0] * qu + warp.a[0][1] * qv;
                let sy = warp.c[1] + warp.a[1][0] * qu + warp.a[1][1] * qv;
                let mut c = if ss == 1 {
                    bilinear(sx, sy)
                } else {
                    let mut acc = [0.0f32; 3];
                    for j in 0..ss {
                        let oj = (j as f32 + 0.5) / ss as f32 - 0.5;
                        for i in 0..ss {
                            let oi = (i as f32 + 0.5) / ss as f32 - 0.5;
                            let t = bilinear(
                                sx + step_u[0] * oi + step_v[0] * oj,
                                sy + step_u[1] * oi + step_v[1] * oj,
                            );
                            acc[0] += t[0];
                            acc[1] += t[1];
                            acc[2] += t[2];
                        }
                    }
                    [acc[0] * inv_ss2, acc[1] * inv_ss2, acc[2] * inv_ss2]
                };
                for ck in c.iter_mut() {
                    *ck *= 1.0 / 255.0;
                }
                if photometric {
                    aug.apply_rgb(&mut c, qu, qv, idx);
                }
                // Depth: nearest neighbour, metres; None = invalid.
                let mut z = None;
                if let Some(d) = depth
                    && sx >= 0.0
                    && sy >= 0.0
                    && sx < wf
                    && sy < hf
                {
                    let xi = (sx as usize).min(fw - 1);
                    let yi = (sy as usize).min(fh - 1);
                    let raw = d[yi * fw + xi];
                    if raw != 0 {
                        z = Some(raw as f32 * scale_m);
                    }
                }
                if photometric {
                    z = aug.apply_depth(z, idx);
                    if let Some(colour) = aug.erased(qu, qv) {
                        c = colour;
                        z = None;
                    }
                }
                if let Some(band) = spec.background_filter {
                    let keep = matches!(z, Some(zm) if zm >= band.near_m && zm <= band.far_m);
                    if !keep {
                        c = [0.0; 3];
                    }
                }
                if photometric && aug.blank_rgb() {
                    c = spec.rgb_mean;
                }
                r_out[at] = (c[0] - spec.rgb_mean[0]) * inv_std[0];
                g_out[at] = (c[1] - spec.rgb_mean[1]) * inv_std[1];
                b_out[at] = (c[2] - spec.rgb_mean[2]) * inv_std[2];
                d_out[at] = match spec.depth_reference {
                    // The default: normalised here, in the one pass over the pixels.
                    DepthReference::Absolute => {
                        normalise_depth(spec, spec.depth_far_m, z, inv_range, inv_dstd)
                    }
                    // Metres for now (NaN = invalid); normalised below, once the median is known.
                    DepthReference::PatchMedian => z.unwrap_or(f32::NAN),
                };
            }
        }
    };
    if parts <= 1 {
        // Training's case (one sample on each loader thread): no pool involved.
        rows(0, [r_out, g_out, b_out, d_out]);
    } else {
        split_rows(n, parts, [r_out, g_out, b_out, d_out], &rows);
    }
    if spec.depth_reference == DepthReference::PatchMedian {
        let mut valid: Vec<f32> = d_out.iter().copied().filter(|z| !z.is_nan()).collect();
        let reference = if valid.is_empty() {
            0.0
        } else {
            let mid = valid.len() / 2;
            *valid.select_nth_unstable_by(mid, f32::total_cmp).1
                + 0.5 * (spec.depth_far_m - spec.depth_near_m)
        };
        for d in d_out.iter_mut() {
            *d = normalise_depth(
                spec,
                reference,
                (!d.is_nan()).then_some(*d),
                inv_range,
                inv_dstd,
            );
        }
    }
    Ok(())
}

/// `rows` on the four planes of `n` rows of `n` pixels cut into `parts` bands of whole
/// rows: the first band on this thread, the others on rayon's pool.
fn split_rows(
    n: usize,
    parts: usize,
    [r, g, b, d]: [&mut [f32]; 4],
    rows: &(impl Fn(usize, [&mut [f32]; 4]) + Sync),
) {
    let per = n.div_ceil(parts).max(1) * n;
    let mut bands = r
        .chunks_mut(per)
        .zip(g.chunks_mut(per))
        .zip(b.chunks_mut(per).zip(d.chunks_mut(per)))
        .enumerate()
        .map(|(i, ((r, g), (b, d)))| (i * per / n, [r, g, b, d]));
    let first = bands.next();
    rayon::in_place_scope(|s| {
        for (v0, planes) in bands {
            s.spawn(move |_| rows(v0, planes));
        }
        if let Some((v0, planes)) = first {
            rows(v0, planes);
        }
    });
}

/// The depth channel's value of depth `z` (metres; `None` = invalid) against `reference`
/// (the depth mapped to 0): `clamp((reference - z)/(far - near), 0, 1)`, invalid = 0, then
/// the mean/std. `inv_range` and `inv_dstd` are the reciprocals of the band's width and of
/// the std (multiplied, as the saved models were trained with).
#[inline]
fn normalise_depth(
    spec: &PreprocessSpec,
    reference: f32,
    z: Option<f32>,
    inv_range: f32,
    inv_dstd: f32,
) -> f32 {
    let dn = match z {
        Some(zm) => ((reference - zm) * inv_range).clamp(0.0, 1.0),
        None => spec.invalid_depth.value(),
    };
    (dn - spec.depth_mean) * inv_dstd
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::SeedableRng;

    #[test]
    fn patch_median_depth_ignores_where_the_camera_sits() {
        // The same scene 30 mm farther: absolute depth moves, median-relative depth does not.
        let mut spec = PreprocessSpec {
            input_size: 8,
            rotate_180: false,
            ..PreprocessSpec::default()
        };
        let near = frame(8, 8);
        let mut far = near.clone();
        if let Some(d) = far.depth.as_mut() {
            for v in d.iter_mut().filter(|v| **v != 0) {
                *v += 300; // 0.1 mm units
            }
        }
        let plane = |spec: &PreprocessSpec, f: &RgbdFrame| -> Vec<f32> {
            let out = preprocess(spec, f, &Patch::nominal(spec, 8, 8)).unwrap_or_default();
            out[3 * 64..].to_vec()
        };
        assert_ne!(plane(&spec, &near), plane(&spec, &far));
        spec.depth_reference = DepthReference::PatchMedian;
        let (a, b) = (plane(&spec, &near), plane(&spec, &far));
        for (x, y) in a.iter().zip(&b) {
            assert!((x - y).abs() < 1e-4, "{x} vs {y}");
        }
        // Invalid depth stays 0 before the mean/std; the median pixel sits mid-band.
        let invalid = (0.0 - spec.depth_mean) / spec.depth_std;
        assert!(a.contains(&invalid));
        let mid = (0.5 - spec.depth_mean) / spec.depth_std;
        assert!(a.iter().any(|&v| (v - mid).abs() < 0.05), "{a:?}");
        // The spec's JSON (its hash is every saved model's) is unchanged at the default.
        let json = serde_json::to_string(&PreprocessSpec::default()).unwrap_or_default();
        assert!(!json.contains("depth_reference"), "{json}");
    }

    #[test]
    fn invalid_depth_apart_is_a_value_of_its_own_and_changes_nothing_else() {
        // The test frame: column 0 invalid, the others 51-57 mm; a band whose far end
        // (54 mm) lies inside them, so some valid pixels read as far too.
        let f = frame(8, 8);
        let far_spec = PreprocessSpec {
            depth_far_m: 0.054,
            ..plain_spec(8)
        };
        let apart_spec = PreprocessSpec {
            invalid_depth: InvalidDepth::Apart,
            ..far_spec.clone()
        };
        let depth = |spec: &PreprocessSpec| -> Vec<f32> {
            let out = preprocess(spec, &f, &Patch::nominal(spec, 8, 8)).unwrap_or_default();
            out[3 * 64..].to_vec()
        };
        let (far, apart) = (depth(&far_spec), depth(&apart_spec));
        assert_eq!(far.len(), 64);
        let mut invalid = 0;
        for (i, (&a, &b)) in far.iter().zip(&apart).enumerate() {
            // Plain spec: mean 0, std 1, so d itself; source column 0 is output column 0.
            if i % 8 == 0 {
                invalid += 1;
                assert_eq!((a, b), (0.0, -1.0), "pixel {i}");
            } else {
                assert_eq!(a, b, "pixel {i}");
            }
        }
        assert_eq!(invalid, 8);
        // With the default an invalid pixel equals a far one; apart, it does not.
        assert!(far[1..8].contains(&0.0), "{far:?}");
        assert!(
            !apart
                .iter()
                .enumerate()
                .any(|(i, &v)| i % 8 != 0 && v == -1.0)
        );
        // Relative to the patch median, too.
        let median = |spec: &PreprocessSpec| PreprocessSpec {
            depth_reference: DepthReference::PatchMedian,
            ..spec.clone()
        };
        assert!(
            depth(&median(&apart_spec))
                .iter()
                .step_by(8)
                .all(|&v| v == -1.0)
        );
        // Not written at the default: every earlier spec keeps its hash.
        let json = serde_json::to_string(&far_spec).unwrap_or_default();
        assert!(!json.contains("invalid_depth"), "{json}");
        assert_ne!(far_spec.hash(), apart_spec.hash());
        let toml_spec: PreprocessSpec =
            toml::from_str("invalid_depth = \"apart\"").unwrap_or_default();
        assert_eq!(toml_spec.invalid_depth, InvalidDepth::Apart);
    }

    #[test]
    fn a_d405_frame_and_its_4_3_centre_cut_give_the_wire_recipe_the_same_input() {
        // configs/wire.toml trains on 640x480 renders, the 4:3 centre of the D405's 848x480
        // stream (same focal length); on the cell the camera delivers 848x480. The window is a
        // fraction of the frame's height, centred, so both frames give the network one input.
        let spec = PreprocessSpec {
            input_size: 96,
            roi: RoiSpec {
                x_frac: 0.5,
                y_frac: 0.5,
                size_frac: 0.2667,
                size_mm: None,
            },
            ..PreprocessSpec::default()
        };
        let (w, h, x0, cw) = (848u32, 480u32, 104u32, 640u32);
        let mut wide = RgbdFrame {
            width: w,
            height: h,
            rgb: vec![0; (w * h * 3) as usize],
            depth: Some(vec![0; (w * h) as usize]),
            depth_scale_m: 0.0001,
        };
        for y in 0..h {
            for x in 0..w {
                let i = (y * w + x) as usize;
                let v = x
                    .wrapping_mul(2_654_435_761)
                    .wrapping_add(y.wrapping_mul(40_503));
                wide.rgb[3 * i..3 * i + 3].copy_from_slice(&[
                    v as u8,
                    (v >> 8) as u8,
                    (v >> 16) as u8,
                ]);
                if let Some(d) = wide.depth.as_mut() {
                    d[i] = if v % 7 == 0 {
                        0
                    } else {
                        500 + (v % 900) as u16
                    };
                }
            }
        }
        let mut centre = RgbdFrame {
            width: cw,
            height: h,
            rgb: Vec::new(),
            depth: Some(Vec::new()),
            depth_scale_m: 0.0001,
        };
        for y in 0..h {
            let row = (y * w + x0) as usize..(y * w + x0 + cw) as usize;
            centre
                .rgb
                .extend_from_slice(&wide.rgb[3 * row.start..3 * row.end]);
            if let (Some(c), Some(d)) = (centre.depth.as_mut(), wide.depth.as_ref()) {
                c.extend_from_slice(&d[row]);
            }
        }
        let a = preprocess(&spec, &wide, &Patch::nominal(&spec, w, h)).unwrap_or_default();
        let b = preprocess(&spec, &centre, &Patch::nominal(&spec, cw, h)).unwrap_or_default();
        assert_eq!(a.len(), spec.tensor_len());
        let worst = a
            .iter()
            .zip(&b)
            .map(|(x, y)| (x - y).abs())
            .fold(0.0f32, f32::max);
        // Equal up to the rounding of the window's edges (128.016 px at two offsets).
        assert!(worst < 1e-3, "inputs differ by up to {worst}");
        // ... and not trivially: a window 8 px to the side is another input.
        let shifted = Patch {
            x0: Patch::nominal(&spec, w, h).x0 + 8.0,
            ..Patch::nominal(&spec, w, h)
        };
        let c = preprocess(&spec, &wide, &shifted).unwrap_or_default();
        assert!(a.iter().zip(&c).any(|(x, y)| (x - y).abs() > 0.1));
    }

    fn frame(w: u32, h: u32) -> RgbdFrame {
        let mut rgb = Vec::new();
        let mut depth = Vec::new();
        for y in 0..h {
            for x in 0..w {
                rgb.extend_from_slice(&[(x * 10) as u8, (y * 10) as u8, 128]);
                depth.push(if x == 0 { 0 } else { 500 + 10 * x as u16 });
            }
        }
        RgbdFrame {
            width: w,
            height: h,
            rgb,
            depth: Some(depth),
            depth_scale_m: 0.0001,
        }
    }

    fn plain_spec(n: u32) -> PreprocessSpec {
        PreprocessSpec {
            input_size: n,
            rotate_180: false,
            rgb_mean: [0.0; 3],
            rgb_std: [1.0; 3],
            depth_mean: 0.0,
            depth_std: 1.0,
            depth_near_m: 0.0,
            depth_far_m: 0.1,
            ..PreprocessSpec::default()
        }
    }

    #[test]
    fn a_blanked_colour_image_is_zero_and_its_depth_unchanged() -> Result<(), DataError> {
        let n = 16usize;
        let spec = PreprocessSpec {
            rgb_mean: [0.4, 0.5, 0.6],
            rgb_std: [0.2, 0.3, 0.25],
            ..plain_spec(n as u32)
        };
        let f = frame(16, 16);
        let patch = Patch::nominal(&spec, 16, 16);
        let on = crate::AugmentSpec {
            rgb_blank_prob: 0.5,
            ..crate::AugmentSpec::none()
        };
        let plane = n * n;
        let mut blanked = 0;
        for seed in 0..40 {
            let mut a = rand_chacha::ChaCha8Rng::seed_from_u64(seed);
            let mut b = rand_chacha::ChaCha8Rng::seed_from_u64(seed);
            let (drawn, plain) = (on.sample(&mut a), crate::AugmentSpec::none().sample(&mut b));
            let mut with = vec![0.0; spec.tensor_len()];
            let mut without = vec![0.0; spec.tensor_len()];
            run(&spec, &f, &patch, &drawn, &mut with, 1)?;
            run(&spec, &f, &patch, &plain, &mut without, 1)?;
            assert_eq!(
                with[3 * plane..],
                without[3 * plane..],
                "seed {seed}: depth changed"
            );
            if drawn.blank_rgb() {
                blanked += 1;
                assert!(with[..3 * plane].iter().all(|&x| x == 0.0), "seed {seed}");
            } else {
                assert_eq!(with, without, "seed {seed}");
            }
        }
        assert!((10..=30).contains(&blanked), "{blanked} of 40");
        Ok(())
    }

    #[test]
    fn an_erased_rectangle_is_its_colour_with_invalid_depth_and_nothing_else_changes()
    -> Result<(), DataError> {
        let n = 16usize;
        let spec = plain_spec(n as u32);
        let f = frame(16, 16);
        let patch = Patch::nominal(&spec, 16, 16);
        let on = crate::AugmentSpec {
            erase_prob: 1.0,
            erase_frac: 0.6,
            ..crate::AugmentSpec::none()
        };
        let plane = n * n;
        for seed in 0..5 {
            let mut a = rand_chacha::ChaCha8Rng::seed_from_u64(seed);
            let mut b = rand_chacha::ChaCha8Rng::seed_from_u64(seed);
            let (erasing, plain) = (on.sample(&mut a), crate::AugmentSpec::none().sample(&mut b));
            let mut with = vec![0.0; spec.tensor_len()];
            let mut without = vec![0.0; spec.tensor_len()];
            run(&spec, &f, &patch, &erasing, &mut with, 1)?;
            run(&spec, &f, &patch, &plain, &mut without, 1)?;
            let mut hidden = 0;
            for v in 0..n {
                for u in 0..n {
                    let (qu, qv) = (
                        (u as f32 + 0.5) / n as f32 - 0.5,
                        (v as f32 + 0.5) / n as f32 - 0.5,
                    );
                    let i = v * n + u;
                    let px = |o: &[f32]| [o[i], o[plane + i], o[2 * plane + i], o[3 * plane + i]];
                    match erasing.erased(qu, qv) {
                        // Plain spec: mean 0, std 1, so the colour itself; invalid depth is 0.
                        Some(c) => {
                            hidden += 1;
                            assert_eq!(
                                px(&with),
                                [c[0], c[1], c[2], 0.0],
                                "seed {seed} ({u}, {v})"
                            );
                        }
                        None => assert_eq!(px(&with), px(&without), "seed {seed} ({u}, {v})"),
                    }
                }
            }
            // Sides of 0.15-0.6 of the patch centred inside it: at least a 2x2 block.
            assert!(
                (4..n * n).contains(&hidden),
                "seed {seed}: {hidden} pixels erased"
            );
        }
        Ok(())
    }

    #[test]
    fn split_preprocessing_gives_the_same_bits_for_any_split() -> Result<(), DataError> {
        // Default spec (rotation, normalisation), a patch larger than the output (the
        // supersampled path), the median-relative depth, the background filter; 29 rows so
        // no split divides them evenly.
        let f = frame(64, 48);
        let n = 29;
        let base = PreprocessSpec {
            input_size: n,
            ..PreprocessSpec::default()
        };
        let median = PreprocessSpec {
            depth_reference: DepthReference::PatchMedian,
            ..base.clone()
        };
        let filtered = PreprocessSpec {
            background_filter: Some(DepthBand {
                near_m: 0.05,
                far_m: 0.08,
            }),
            ..base.clone()
        };
        for spec in [base, median, filtered] {
            for patch in [
                Patch::nominal(&spec, 64, 48),
                Patch {
                    x0: -5.0,
                    y0: 2.0,
                    width: 70.0,
                    height: 60.0,
                },
            ] {
                let one = preprocess(&spec, &f, &patch)?;
                for parts in [0, 1, 2, 3, 7, 29, 40] {
                    let mut split = vec![f32::NAN; one.len()];
                    preprocess_into_split(&spec, &f, &patch, &mut split, parts)?;
                    let bits = |v: &[f32]| v.iter().map(|x| x.to_bits()).collect::<Vec<_>>();
                    assert_eq!(bits(&split), bits(&one), "{parts} parts, {patch:?}");
                }
            }
        }
        Ok(())
    }

    #[test]
    fn identity_patch_copies_pixels() -> Result<(), DataError> {
        let f = frame(8, 8);
        let spec = plain_spec(8);
        let out = preprocess(&spec, &f, &Patch::nominal(&spec, 8, 8))?;
        assert_eq!(out.len(), 4 * 64);
        // Pixel (3, 2): R = 30/255, G = 20/255, B = 128/255, depth (0.1 - 0.053)/0.1.
        let i = 2 * 8 + 3;
        assert!((out[i] - 30.0 / 255.0).abs() < 1e-6);
        assert!((out[64 + i] - 20.0 / 255.0).abs() < 1e-6);
        assert!((out[128 + i] - 128.0 / 255.0).abs() < 1e-6);
        assert!((out[192 + i] - 0.47).abs() < 1e-5, "{}", out[192 + i]);
        // Column 0 has no depth.
        assert_eq!(out[192 + 2 * 8], 0.0);
        Ok(())
    }

    /// A mirrored sample (`AugmentSpec::mirror_prob`) is the same patch of the frame mirrored
    /// left-right about its centre column, under every other warp.
    #[test]
    fn a_mirrored_sample_is_the_patch_of_the_mirrored_frame() -> Result<(), DataError> {
        let f = frame(12, 8);
        let mut flipped = f.clone();
        for y in 0..8 {
            for x in 0..12 {
                let (i, j) = (y * 12 + x, y * 12 + 11 - x);
                flipped.rgb[3 * i..3 * i + 3].copy_from_slice(&f.rgb[3 * j..3 * j + 3]);
                if let (Some(d), Some(src)) = (flipped.depth.as_mut(), f.depth.as_ref()) {
                    d[i] = src[j];
                }
            }
        }
        for rotate_180 in [false, true] {
            let spec = PreprocessSpec {
                rotate_180,
                ..plain_spec(8)
            };
            // An off-centre patch, zoomed and rolled.
            let p = Patch {
                x0: 1.5,
                ..Patch::nominal(&spec, 12, 8)
            };
            let warped = AugmentParams::geometric(0.9, 0.1, false);
            let mirrored = AugmentParams::geometric(0.9, 0.1, true);
            let mut a = vec![0.0; 4 * 64];
            let mut b = vec![0.0; 4 * 64];
            let mut c = vec![0.0; 4 * 64];
            run(&spec, &f, &p, &mirrored, &mut a, 1)?;
            run(&spec, &flipped, &p, &warped, &mut b, 1)?;
            run(&spec, &f, &p, &warped, &mut c, 1)?;
            for (i, (x, y)) in a.iter().zip(&b).enumerate() {
                assert!(
                    (x - y).abs() < 1e-4,
                    "rotate_180 {rotate_180}, value {i}: {x} vs {y}"
                );
            }
            assert!(
                a.iter().zip(&c).any(|(x, y)| (x - y).abs() > 0.01),
                "the mirror changes the patch"
            );
        }
        Ok(())
    }

    #[test]
    fn rotate_180_reverses_the_image() -> Result<(), DataError> {
        let f = frame(8, 8);
        let spec = plain_spec(8);
        let rot = PreprocessSpec {
            rotate_180: true,
            ..spec.clone()
        };
        let p = Patch::nominal(&spec, 8, 8);
        let a = preprocess(&spec, &f, &p)?;
        let b = preprocess(&rot, &f, &p)?;
        for c in 0..4 {
            for i in 0..64 {
                assert_eq!(a[c * 64 + i], b[c * 64 + 63 - i]);
            }
        }
        Ok(())
    }

    #[test]
    fn background_filter_blacks_out_of_band() -> Result<(), DataError> {
        let f = frame(8, 8);
        let spec = PreprocessSpec {
            background_filter: Some(DepthBand {
                near_m: 0.0,
                far_m: 0.0535,
            }),
            ..plain_spec(8)
        };
        let out = preprocess(&spec, &f, &Patch::nominal(&spec, 8, 8))?;
        // x = 0: invalid depth, black; x = 3: 0.053 m kept; x = 4: 0.054 m removed.
        assert_eq!(out[64 + 8], 0.0);
        assert!(out[64 + 8 + 3] > 0.0);
        assert_eq!(out[64 + 8 + 4], 0.0);
        Ok(())
    }

    #[test]
    fn outside_the_frame_is_black_and_invalid() -> Result<(), DataError> {
        let f = frame(8, 8);
        let spec = plain_spec(4);
        let p = Patch {
            x0: 100.0,
            y0: 100.0,
            width: 4.0,
            height: 4.0,
        };
        let out = preprocess(&spec, &f, &p)?;
        assert!(out.iter().all(|&v| v == 0.0));
        Ok(())
    }

    #[test]
    fn bad_buffers_are_errors_not_panics() {
        let spec = plain_spec(4);
        let mut f = frame(8, 8);
        let p = Patch::nominal(&spec, 8, 8);
        let mut short = vec![0.0; 10];
        assert!(preprocess_into(&spec, &f, &p, &mut short).is_err());
        f.rgb.truncate(5);
        assert!(matches!(
            preprocess(&spec, &f, &p),
            Err(DataError::Frame { .. })
        ));
    }

    #[test]
    fn hash_changes_with_any_field_and_toml_round_trips() -> Result<(), DataError> {
        let a = PreprocessSpec::default();
        let mut b = a.clone();
        b.background_filter = Some(DepthBand {
            near_m: 0.04,
            far_m: 0.11,
        });
        assert_ne!(a.hash(), b.hash());
        assert_eq!(a.hash().len(), 64);
        let back = PreprocessSpec::from_toml_str(&b.to_toml(), Path::new("spec.toml"))?;
        assert_eq!(back, b);
        assert_eq!(back.hash(), b.hash());
        let partial = PreprocessSpec::from_toml_str("input_size = 128\n", Path::new("s.toml"))?;
        assert_eq!(partial.input_size, 128);
        assert!(matches!(
            PreprocessSpec::from_toml_str("input_sise = 128\n", Path::new("s.toml")),
            Err(DataError::Toml { line: 1, .. })
        ));
        Ok(())
    }

    #[test]
    fn training_patches_vary_and_stay_near_the_roi() {
        let spec = PreprocessSpec::default();
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(3);
        let nominal = Patch::nominal(&spec, 320, 240);
        assert_eq!((nominal.x0, nominal.width), (40.0, 240.0));
        for _ in 0..100 {
            let ps = training_patches(&spec, 320, 240, &mut rng);
            assert!(ps[0].width * ps[0].height < ps[2].width * ps[2].height);
            for p in ps {
                let (cx, cy) = p.centre();
                assert!((cx - 160.0).abs() <= 12.0 + 1e-3 && (cy - 120.0).abs() <= 12.0 + 1e-3);
                let ar = p.width / p.height;
                assert!((0.86..1.16).contains(&ar), "{ar}");
            }
        }
    }
}
