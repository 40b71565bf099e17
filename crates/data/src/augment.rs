//! Training-split augmentation (`docs/SPEC.md` §3): colour, lighting, translation, rotation, zoom and
//! depth-noise corruption.
//!
//! # Geometry: why every augmentation here leaves the label unchanged
//!
//! The label `(alpha, r)` is the peg's position relative to the hole *in the insertion
//! frame*. The camera is rigid on the gripper. An image operation preserves the label
//! exactly when it corresponds to changing only the camera, not the peg or the hole:
//!
//! * **Rotation** (`rotate_deg`) is a rotation of the image about the patch centre, i.e. a
//!   roll of the camera about (nearly) its optical axis. Peg and hole do not move, so the
//!   label is unchanged. It is *not* a rotation about the insertion axis: for a wrist camera
//!   tilted 20–35° from the peg axis, a rotation of the scene about the insertion axis is
//!   not an image rotation (it changes the perspective), so an alpha-changing rotation
//!   cannot be produced from one image and is not offered. Because the network reads alpha
//!   against the camera's fixed mounting, the roll range should stay below the alpha
//!   tolerance (default ±4°).
//! * **Translation** (`translate_frac`) shifts the whole patch, peg and hole together: a
//!   small pan/tilt of the camera (a pure camera rotation is, to first order, an image
//!   shift). Translating the hole alone would change `r` and `alpha`; that is not done.
//! * **Zoom** (`zoom`) scales the whole patch about its centre: a small change of camera
//!   distance. The relative position in millimetres is unchanged. With
//!   `depth_follows_zoom` the depths scale with it (a patch zoomed out by `s` shows the
//!   scene as from `s` times as far, so every depth is multiplied by `s`), which makes the
//!   zoom a consistent change of camera distance for the depth channel too; off, the depth
//!   keeps its absolute value (the default, and what every earlier run trained with).
//! * **Colour, lighting and noise** (brightness, contrast, saturation, channel gains, a
//!   linear lighting gradient, pixel noise) and **depth corruption** (Gaussian depth noise,
//!   random dropouts) change appearance only.
//! * **Erasing** (`erase_prob`, `erase_frac`; off by default) covers one random rectangle of
//!   the patch with a random colour and invalid depth, as something in front of the scene
//!   would hide part of it (a bent tube's end over the hole): it hides, it moves nothing.
//! * **Cast shadows** (`shadow_prob`, `shadow_strength`; off by default) darken the colour
//!   image on one side of a soft-edged line or inside a soft band across the patch, as the
//!   peg, the gripper or the arm would shade the scene from a lamp; depth is untouched.
//! * **Hue rotation** (`hue_deg`; off by default) turns every colour about the grey axis by
//!   one angle per sample: the same scene in other paints and plastics.
//! * **A blank colour image** (`rgb_blank_prob`; off by default) replaces a sample's whole
//!   colour image by the normalisation mean (zeros after normalising), so a fusion network
//!   must read the task from depth alone in that share of its samples (modality dropout).
//! * **A near-range cut** (`near_cut_prob`, `near_cut_m`; off by default) makes every depth
//!   nearer than one distance per sample invalid, as a depth camera whose minimum range lies
//!   farther into the scene sees it: a stereo camera (D405: 70 mm) mounted nearer loses the
//!   peg's upper part and then its tip, which stay in the colour image. It hides depth, it
//!   moves nothing.
//!
//! So no augmentation relabels a sample: [`crate::Batch`] labels are the recorded ones.

use crate::error::DataError;
use rand::Rng;
use serde::{Deserialize, Serialize};

/// Ranges of the training augmentations. `Default` = thesis-like augmentations,
/// [`AugmentSpec::none`] = all off. Each range is symmetric: a value `x` draws uniformly
/// from `[-x, x]` (or `[0, x]` for probabilities and noise levels).
#[derive(Serialize, Deserialize, Clone, Copy, PartialEq, Debug)]
#[serde(deny_unknown_fields, default)]
pub struct AugmentSpec {
    /// Additive brightness, fraction of full scale (0.1).
    pub brightness: f32,
    /// Contrast factor deviation about mid-grey (0.2 → ×[0.8, 1.2]).
    pub contrast: f32,
    /// Saturation factor deviation (0.2).
    pub saturation: f32,
    /// Per-channel gain deviation, a white-balance change (0.06).
    pub channel_gain: f32,
    /// Strength of a linear lighting gradient across the patch, in a random direction (0.2).
    pub light_gradient: f32,
    /// Largest standard deviation of per-pixel RGB noise, fraction of full scale (0.02).
    pub rgb_noise_std: f32,
    /// Largest shift of the patch, fraction of its size per axis (0.05).
    pub translate_frac: f32,
    /// Largest camera roll, degrees (4).
    pub rotate_deg: f32,
    /// Largest zoom deviation (0.05 → ×[0.95, 1.05]).
    pub zoom: f32,
    /// Largest standard deviation of added depth noise, metres (0.0005).
    pub depth_noise_std_m: f32,
    /// Largest fraction of depth pixels dropped to invalid (0.02).
    pub depth_dropout: f32,
    /// Multiply every depth by the zoom factor (see the module docs; default off, and not
    /// written when off, so earlier configs keep their hashes).
    #[serde(skip_serializing_if = "std::ops::Not::not")]
    pub depth_follows_zoom: bool,
    /// Probability that a sample has one rectangle erased (0 = off, the default; not written
    /// when 0, so earlier configs keep their hashes).
    #[serde(skip_serializing_if = "is_zero")]
    pub erase_prob: f32,
    /// Largest side of the erased rectangle, fraction of the patch side; each side draws
    /// from `[erase_frac / 4, erase_frac]` (needs `erase_prob > 0`; not written when 0).
    #[serde(skip_serializing_if = "is_zero")]
    pub erase_frac: f32,
    /// Probability that a sample has a cast shadow (0 = off, the default; not written when 0).
    #[serde(skip_serializing_if = "is_zero")]
    pub shadow_prob: f32,
    /// Largest share of the light a shadow takes away; each shadow draws from
    /// `[shadow_strength / 3, shadow_strength]` (needs `shadow_prob > 0`; not written when 0).
    #[serde(skip_serializing_if = "is_zero")]
    pub shadow_strength: f32,
    /// Largest hue rotation, degrees (0 = off, the default; not written when 0).
    #[serde(skip_serializing_if = "is_zero")]
    pub hue_deg: f32,
    /// Probability that a sample's colour image is blanked (0 = off, the default; not
    /// written when 0).
    #[serde(skip_serializing_if = "is_zero")]
    pub rgb_blank_prob: f32,
    /// Probability that a sample's depth is cut at a near range (0 = off, the default; not
    /// written when 0).
    #[serde(skip_serializing_if = "is_zero")]
    pub near_cut_prob: f32,
    /// The range `[lo, hi]` (m) the cut distance draws from uniformly: depths nearer than it
    /// (after the zoom's gain) become invalid (needs `near_cut_prob > 0`; not written when
    /// `[0, 0]`).
    #[serde(skip_serializing_if = "is_zero2")]
    pub near_cut_m: [f32; 2],
    /// Probability that a sample is mirrored left-right, its angle label mirrored with it
    /// about [`mirror_axis_deg`](Self::mirror_axis_deg) (0 = off, the default; not written
    /// when 0). The cell seen in a mirror is another cell of the same kind: the part, the
    /// peg, the lights and the mount's jitter are drawn symmetrically; a stereo camera's
    /// occlusions fall on the other side.
    #[serde(skip_serializing_if = "is_zero")]
    pub mirror_prob: f32,
    /// The insertion-frame direction (degrees from +x, counter-clockwise) of the plane
    /// through the tool axis and the camera, which a left-right mirror of the image leaves in
    /// place: the label `alpha` becomes `2 * mirror_axis_deg - alpha`. 90 (the default, not
    /// written) is pih's mount (`frames::Mount`, side 0: the camera on the tool's y axis).
    #[serde(default = "ninety", skip_serializing_if = "is_ninety")]
    pub mirror_axis_deg: f32,
}

fn ninety() -> f32 {
    90.0
}

fn is_ninety(x: &f32) -> bool {
    *x == 90.0
}

fn is_zero(x: &f32) -> bool {
    *x == 0.0
}

fn is_zero2(x: &[f32; 2]) -> bool {
    *x == [0.0; 2]
}

impl Default for AugmentSpec {
    fn default() -> Self {
        AugmentSpec {
            brightness: 0.1,
            contrast: 0.2,
            saturation: 0.2,
            channel_gain: 0.06,
            light_gradient: 0.2,
            rgb_noise_std: 0.02,
            translate_frac: 0.05,
            rotate_deg: 4.0,
            zoom: 0.05,
            depth_noise_std_m: 0.0005,
            depth_dropout: 0.02,
            depth_follows_zoom: false,
            erase_prob: 0.0,
            erase_frac: 0.0,
            shadow_prob: 0.0,
            shadow_strength: 0.0,
            hue_deg: 0.0,
            rgb_blank_prob: 0.0,
            near_cut_prob: 0.0,
            near_cut_m: [0.0; 2],
            mirror_prob: 0.0,
            mirror_axis_deg: 90.0,
        }
    }
}

impl AugmentSpec {
    /// Every augmentation off: the loader's output equals plain preprocessing.
    pub fn none() -> AugmentSpec {
        AugmentSpec {
            brightness: 0.0,
            contrast: 0.0,
            saturation: 0.0,
            channel_gain: 0.0,
            light_gradient: 0.0,
            rgb_noise_std: 0.0,
            translate_frac: 0.0,
            rotate_deg: 0.0,
            zoom: 0.0,
            depth_noise_std_m: 0.0,
            depth_dropout: 0.0,
            depth_follows_zoom: false,
            erase_prob: 0.0,
            erase_frac: 0.0,
            shadow_prob: 0.0,
            shadow_strength: 0.0,
            hue_deg: 0.0,
            rgb_blank_prob: 0.0,
            near_cut_prob: 0.0,
            near_cut_m: [0.0; 2],
            mirror_prob: 0.0,
            mirror_axis_deg: 90.0,
        }
    }

    /// Checks every range.
    pub fn validate(&self) -> Result<(), DataError> {
        let fields = [
            ("brightness", self.brightness, 1.0),
            ("contrast", self.contrast, 0.95),
            ("saturation", self.saturation, 1.0),
            ("channel_gain", self.channel_gain, 0.95),
            ("light_gradient", self.light_gradient, 1.0),
            ("rgb_noise_std", self.rgb_noise_std, 1.0),
            ("translate_frac", self.translate_frac, 0.5),
            ("rotate_deg", self.rotate_deg, 180.0),
            ("zoom", self.zoom, 0.9),
            ("depth_noise_std_m", self.depth_noise_std_m, 0.1),
            ("depth_dropout", self.depth_dropout, 1.0),
            ("erase_prob", self.erase_prob, 1.0),
            ("erase_frac", self.erase_frac, 1.0),
            ("shadow_prob", self.shadow_prob, 1.0),
            ("shadow_strength", self.shadow_strength, 0.95),
            ("hue_deg", self.hue_deg, 180.0),
            ("rgb_blank_prob", self.rgb_blank_prob, 1.0),
            ("near_cut_prob", self.near_cut_prob, 1.0),
            ("mirror_prob", self.mirror_prob, 1.0),
            ("mirror_axis_deg", self.mirror_axis_deg, 360.0),
        ];
        for (key, v, max) in fields {
            if !(v.is_finite() && (0.0..=max).contains(&v)) {
                return Err(DataError::invalid(
                    "AugmentSpec",
                    key,
                    format!("must be in [0, {max}], got {v}"),
                ));
            }
        }
        if self.shadow_prob > 0.0 && self.shadow_strength <= 0.0 {
            return Err(DataError::invalid(
                "AugmentSpec",
                "shadow_strength",
                format!(
                    "must be > 0 when shadow_prob is {} (the largest share of the light a \
                     shadow takes)",
                    self.shadow_prob
                ),
            ));
        }
        let [lo, hi] = self.near_cut_m;
        if !(lo.is_finite() && hi.is_finite() && 0.0 <= lo && lo <= hi && hi <= 10.0) {
            return Err(DataError::invalid(
                "AugmentSpec",
                "near_cut_m",
                format!("needs 0 <= lo <= hi <= 10 (metres), got [{lo}, {hi}]"),
            ));
        }
        if self.near_cut_prob > 0.0 && hi <= 0.0 {
            return Err(DataError::invalid(
                "AugmentSpec",
                "near_cut_m",
                format!(
                    "must reach past 0 when near_cut_prob is {} (the range, in metres, the \
                     cut distance draws from)",
                    self.near_cut_prob
                ),
            ));
        }
        if self.erase_prob > 0.0 && self.erase_frac <= 0.0 {
            return Err(DataError::invalid(
                "AugmentSpec",
                "erase_frac",
                format!(
                    "must be > 0 when erase_prob is {} (the rectangle's largest side, a \
                     fraction of the patch)",
                    self.erase_prob
                ),
            ));
        }
        Ok(())
    }

    /// Draws the parameters of one sample's augmentation.
    pub fn sample(&self, rng: &mut impl Rng) -> AugmentParams {
        let mut sym = |x: f32| (rng.random::<f32>() * 2.0 - 1.0) * x;
        let brightness = sym(self.brightness);
        let contrast = 1.0 + sym(self.contrast);
        let saturation = 1.0 + sym(self.saturation);
        let gains = [
            1.0 + sym(self.channel_gain),
            1.0 + sym(self.channel_gain),
            1.0 + sym(self.channel_gain),
        ];
        let grad_strength = sym(self.light_gradient);
        let shift_frac = [sym(self.translate_frac), sym(self.translate_frac)];
        let roll_rad = sym(self.rotate_deg).to_radians();
        let zoom = 1.0 + sym(self.zoom);
        let grad_dir = rng.random::<f32>() * std::f32::consts::TAU;
        let rgb_noise_std = rng.random::<f32>() * self.rgb_noise_std;
        let depth_noise_std_m = rng.random::<f32>() * self.depth_noise_std_m;
        let depth_dropout = rng.random::<f32>() * self.depth_dropout;
        let noise_seed = rng.random::<u64>();
        // Drawn last and only when on: every other draw is what it was without erasing.
        let erase = if self.erase_prob > 0.0 && rng.random::<f32>() < self.erase_prob {
            let mut side = || self.erase_frac * (0.25 + 0.75 * rng.random::<f32>());
            let (w, h) = (side(), side());
            let (cu, cv) = (rng.random::<f32>() - 0.5, rng.random::<f32>() - 0.5);
            let colour = [
                rng.random::<f32>(),
                rng.random::<f32>(),
                rng.random::<f32>(),
            ];
            Some(Erase {
                rect: [cu - 0.5 * w, cv - 0.5 * h, cu + 0.5 * w, cv + 0.5 * h],
                colour,
            })
        } else {
            None
        };
        // Then shadows and hue, each drawn only when on (the same rule).
        let shadow = if self.shadow_prob > 0.0 && rng.random::<f32>() < self.shadow_prob {
            let a = rng.random::<f32>() * std::f32::consts::TAU;
            let offset = 0.6 * (rng.random::<f32>() - 0.5);
            // Half the shadows are bands (a peg's or a finger's), half a side in shade.
            let half_width = if rng.random::<f32>() < 0.5 {
                0.05 + 0.2 * rng.random::<f32>()
            } else {
                f32::INFINITY
            };
            Some(Shadow {
                normal: [a.cos(), a.sin()],
                offset,
                half_width,
                soft: 0.01 + 0.08 * rng.random::<f32>(),
                strength: self.shadow_strength * (1.0 + 2.0 * rng.random::<f32>()) / 3.0,
            })
        } else {
            None
        };
        let hue = if self.hue_deg > 0.0 {
            Some(hue_rotation(
                ((rng.random::<f32>() * 2.0 - 1.0) * self.hue_deg).to_radians(),
            ))
        } else {
            None
        };
        let blank_rgb = self.rgb_blank_prob > 0.0 && rng.random::<f32>() < self.rgb_blank_prob;
        let near_cut_m = if self.near_cut_prob > 0.0 && rng.random::<f32>() < self.near_cut_prob {
            let [lo, hi] = self.near_cut_m;
            lo + (hi - lo) * rng.random::<f32>()
        } else {
            0.0
        };
        let mirror = self.mirror_prob > 0.0 && rng.random::<f32>() < self.mirror_prob;
        let (s, c) = grad_dir.sin_cos();
        AugmentParams {
            active: true,
            brightness,
            contrast,
            saturation,
            gains,
            gradient: [grad_strength * c, grad_strength * s],
            rgb_noise_std,
            shift_frac,
            roll_rad,
            zoom,
            depth_gain: if self.depth_follows_zoom { zoom } else { 1.0 },
            depth_noise_std_m,
            depth_dropout,
            noise_seed,
            erase,
            shadow,
            hue,
            blank_rgb,
            near_cut_m,
            mirror,
            mirror_axis_deg: self.mirror_axis_deg,
        }
    }
}

/// The rotation by `angle` about the grey axis `(1, 1, 1) / √3` (Rodrigues), as rows.
fn hue_rotation(angle: f32) -> [[f32; 3]; 3] {
    let (s, c) = angle.sin_cos();
    let k = 1.0 / 3f32.sqrt();
    let t = (1.0 - c) / 3.0;
    let (d, p, m) = (c + t, t - k * s, t + k * s);
    [[d, p, m], [m, d, p], [p, m, d]]
}

/// One cast shadow: the light lost at output position `q` is `strength` where
/// `|normal · q − offset| < half_width` (a band; a half-plane when infinite, the side
/// `normal · q > offset`), faded over `soft`.
#[derive(Clone, Copy, Debug, PartialEq)]
pub(crate) struct Shadow {
    normal: [f32; 2],
    offset: f32,
    half_width: f32,
    soft: f32,
    strength: f32,
}

impl Shadow {
    /// The share of the light left at `q`.
    fn light(&self, qu: f32, qv: f32) -> f32 {
        let d = self.normal[0] * qu + self.normal[1] * qv - self.offset;
        let inside = if self.half_width.is_finite() {
            self.half_width - d.abs()
        } else {
            d
        };
        let t = (0.5 + inside / self.soft).clamp(0.0, 1.0);
        1.0 - self.strength * t * t * (3.0 - 2.0 * t)
    }
}

/// One erased rectangle: output positions `[u0, v0, u1, v1]` (in [-½, ½]², may reach past
/// the patch) and the colour (RGB in [0, 1]) that covers it.
#[derive(Clone, Copy, Debug, PartialEq)]
pub(crate) struct Erase {
    rect: [f32; 4],
    colour: [f32; 3],
}

/// The drawn augmentation of one sample. [`AugmentParams::identity`] changes nothing.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct AugmentParams {
    active: bool,
    brightness: f32,
    contrast: f32,
    saturation: f32,
    gains: [f32; 3],
    gradient: [f32; 2],
    rgb_noise_std: f32,
    pub(crate) shift_frac: [f32; 2],
    pub(crate) roll_rad: f32,
    pub(crate) zoom: f32,
    /// Every depth times this: the zoom with `depth_follows_zoom`, else 1.
    depth_gain: f32,
    depth_noise_std_m: f32,
    depth_dropout: f32,
    noise_seed: u64,
    erase: Option<Erase>,
    shadow: Option<Shadow>,
    /// Hue rotation matrix (rows).
    hue: Option<[[f32; 3]; 3]>,
    /// The colour image is replaced by the normalisation mean.
    blank_rgb: bool,
    /// Depths nearer than this (m, after the gain) are invalid; 0 = no cut.
    near_cut_m: f32,
    /// The frame is mirrored left-right about its centre before the patch is cut.
    pub(crate) mirror: bool,
    /// See [`AugmentSpec::mirror_axis_deg`].
    mirror_axis_deg: f32,
}

impl AugmentParams {
    /// No augmentation at all.
    pub fn identity() -> AugmentParams {
        AugmentParams {
            active: false,
            brightness: 0.0,
            contrast: 1.0,
            saturation: 1.0,
            gains: [1.0; 3],
            gradient: [0.0; 2],
            rgb_noise_std: 0.0,
            shift_frac: [0.0; 2],
            roll_rad: 0.0,
            zoom: 1.0,
            depth_gain: 1.0,
            depth_noise_std_m: 0.0,
            depth_dropout: 0.0,
            noise_seed: 0,
            erase: None,
            shadow: None,
            hue: None,
            blank_rgb: false,
            near_cut_m: 0.0,
            mirror: false,
            mirror_axis_deg: 90.0,
        }
    }

    /// Only a zoom, a roll and (optionally) the mirror: the geometric steps, for tests of the
    /// warp.
    #[cfg(test)]
    pub(crate) fn geometric(zoom: f32, roll_rad: f32, mirror: bool) -> AugmentParams {
        AugmentParams {
            zoom,
            roll_rad,
            mirror,
            ..AugmentParams::identity()
        }
    }

    /// The angle label of the augmented sample, degrees in [0, 360): `alpha_deg` itself, or
    /// mirrored about the mount's plane (`2 * mirror_axis_deg - alpha_deg`) when the sample
    /// is mirrored.
    pub fn alpha_deg(&self, alpha_deg: f32) -> f32 {
        if !self.mirror {
            return alpha_deg;
        }
        let a = (2.0 * self.mirror_axis_deg - alpha_deg).rem_euclid(360.0);
        // rem_euclid of a tiny negative value rounds to 360.0 itself.
        if a >= 360.0 { 0.0 } else { a }
    }

    /// The erased rectangle's colour if output position `q` (in [-½, ½]²) lies in it: that
    /// pixel is then this colour with invalid depth.
    #[inline]
    pub(crate) fn erased(&self, qu: f32, qv: f32) -> Option<[f32; 3]> {
        let e = self.erase?;
        let [u0, v0, u1, v1] = e.rect;
        (qu >= u0 && qu < u1 && qv >= v0 && qv < v1).then_some(e.colour)
    }

    /// Whether this sample's colour image is blanked (the normalisation mean everywhere).
    #[inline]
    pub(crate) fn blank_rgb(&self) -> bool {
        self.blank_rgb
    }

    /// Whether the per-pixel (photometric and depth) steps run.
    pub(crate) fn photometric(&self) -> bool {
        self.active
    }

    /// Applies the colour steps to RGB in [0, 1] at output position `q` (in [-½, ½]²).
    #[inline]
    pub(crate) fn apply_rgb(&self, c: &mut [f32; 3], qu: f32, qv: f32, idx: usize) {
        if let Some(m) = &self.hue {
            let x = *c;
            for (k, row) in m.iter().enumerate() {
                c[k] = (row[0] * x[0] + row[1] * x[1] + row[2] * x[2]).clamp(0.0, 1.0);
            }
        }
        let mut light = 1.0 + self.gradient[0] * qu + self.gradient[1] * qv;
        if let Some(sh) = &self.shadow {
            light *= sh.light(qu, qv);
        }
        let grey = 0.299 * c[0] + 0.587 * c[1] + 0.114 * c[2];
        let (n0, n1, n2) = if self.rgb_noise_std > 0.0 {
            let h = mix64(self.noise_seed ^ (idx as u64).wrapping_mul(0x9E37_79B9_7F4A_7C15));
            (gauss16(h), gauss16(h >> 16), gauss16(h >> 32))
        } else {
            (0.0, 0.0, 0.0)
        };
        let noise = [n0, n1, n2];
        for k in 0..3 {
            let sat = grey + (c[k] - grey) * self.saturation;
            let v = ((sat * self.gains[k] * light - 0.5) * self.contrast + 0.5)
                + self.brightness
                + noise[k] * self.rgb_noise_std;
            c[k] = v.clamp(0.0, 1.0);
        }
    }

    /// Applies depth corruption to a depth in metres (`None` = invalid).
    #[inline]
    pub(crate) fn apply_depth(&self, z: Option<f32>, idx: usize) -> Option<f32> {
        let z = z? * self.depth_gain;
        if z < self.near_cut_m {
            return None;
        }
        if self.depth_dropout <= 0.0 && self.depth_noise_std_m <= 0.0 {
            return Some(z);
        }
        let h = mix64(
            self.noise_seed.rotate_left(17) ^ (idx as u64).wrapping_mul(0xD1B5_4A32_D192_ED03),
        );
        let u = (h >> 40) as f32 * (1.0 / (1u64 << 24) as f32);
        if u < self.depth_dropout {
            return None;
        }
        Some(z + gauss16(h) * self.depth_noise_std_m)
    }
}

/// SplitMix64 finaliser: a fast, well-mixed 64-bit hash.
#[inline]
pub(crate) fn mix64(mut x: u64) -> u64 {
    x = (x ^ (x >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
    x = (x ^ (x >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
    x ^ (x >> 31)
}

/// An approximately standard-normal value from the low 16 bits of `h`: the sum of four
/// 4-bit uniforms (Irwin–Hall), centred and scaled to unit variance.
#[inline]
pub(crate) fn gauss16(h: u64) -> f32 {
    let s = (h & 0xF) + ((h >> 4) & 0xF) + ((h >> 8) & 0xF) + ((h >> 12) & 0xF);
    // Each nibble: mean 7.5, variance 255/12 = 21.25; four: mean 30, variance 85.
    (s as f32 - 30.0) * (1.0 / 85f32.sqrt())
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::SeedableRng;

    /// Both specs' draws from the same seed.
    fn same_seed(a: &AugmentSpec, b: &AugmentSpec, seed: u64) -> (AugmentParams, AugmentParams) {
        let mut ra = rand_chacha::ChaCha8Rng::seed_from_u64(seed);
        let mut rb = rand_chacha::ChaCha8Rng::seed_from_u64(seed);
        (a.sample(&mut ra), b.sample(&mut rb))
    }

    #[test]
    fn gauss16_has_unit_variance() {
        let n = 100_000u64;
        let (mut s, mut s2) = (0.0f64, 0.0f64);
        for i in 0..n {
            let g = gauss16(mix64(i)) as f64;
            s += g;
            s2 += g * g;
        }
        let mean = s / n as f64;
        let var = s2 / n as f64 - mean * mean;
        assert!(mean.abs() < 0.02, "{mean}");
        assert!((var - 1.0).abs() < 0.03, "{var}");
    }

    #[test]
    fn none_is_valid_and_default_is_valid() {
        assert!(AugmentSpec::none().validate().is_ok());
        assert!(AugmentSpec::default().validate().is_ok());
        let bad = AugmentSpec {
            zoom: -1.0,
            ..AugmentSpec::none()
        };
        assert!(matches!(bad.validate(), Err(DataError::Invalid { key, .. }) if key == "zoom"));
    }

    #[test]
    fn drawn_parameters_stay_in_range() {
        let spec = AugmentSpec::default();
        let mut rng = rand_chacha::ChaCha8Rng::seed_from_u64(1);
        for _ in 0..1000 {
            let p = spec.sample(&mut rng);
            assert!(p.roll_rad.abs() <= 4f32.to_radians() + 1e-6);
            assert!((0.95..=1.05).contains(&p.zoom));
            assert!(p.shift_frac.iter().all(|s| s.abs() <= 0.05));
            let mut c = [0.5, 0.2, 0.9];
            p.apply_rgb(&mut c, 0.3, -0.2, 7);
            assert!(c.iter().all(|v| (0.0..=1.0).contains(v)));
        }
    }

    #[test]
    fn depth_follows_the_zoom_only_when_asked() {
        let quiet = AugmentSpec {
            depth_noise_std_m: 0.0,
            depth_dropout: 0.0,
            zoom: 0.1,
            ..AugmentSpec::default()
        };
        let follows = AugmentSpec {
            depth_follows_zoom: true,
            ..quiet
        };
        for seed in 0..20 {
            let (off, on) = same_seed(&quiet, &follows, seed);
            // The same draws: only the depth changes.
            assert_eq!(off.zoom, on.zoom);
            assert_eq!(off.apply_depth(Some(0.1), 5), Some(0.1));
            let z = on.apply_depth(Some(0.1), 5).unwrap();
            assert!((z - 0.1 * on.zoom).abs() < 1e-7, "{z} vs {}", on.zoom);
            assert!((0.09..=0.11).contains(&z), "{z}");
            assert_eq!(on.apply_depth(None, 5), None);
        }
        // Off is not written: configs from before the option keep their text and hash.
        let json = serde_json::to_string(&quiet).unwrap();
        assert!(!json.contains("depth_follows_zoom"), "{json}");
        let json = serde_json::to_string(&follows).unwrap();
        assert!(json.contains("\"depth_follows_zoom\":true"), "{json}");
    }

    #[test]
    fn the_mirror_maps_the_label_about_its_axis_and_changes_no_other_draw() {
        let quiet = AugmentSpec::default();
        let spec = AugmentSpec {
            mirror_prob: 0.5,
            ..quiet
        };
        let mut mirrored = 0;
        for seed in 0..40 {
            let (off, on) = same_seed(&quiet, &spec, seed);
            assert_eq!(
                AugmentParams {
                    mirror: false,
                    ..on
                },
                off,
                "seed {seed}"
            );
            if on.mirror {
                mirrored += 1;
                assert_eq!(on.alpha_deg(30.0), 150.0);
                assert_eq!(on.alpha_deg(200.0), 340.0);
                assert_eq!(on.alpha_deg(180.0), 0.0);
            } else {
                assert_eq!(on.alpha_deg(30.0), 30.0);
            }
        }
        assert!((10..=30).contains(&mirrored), "{mirrored} of 40");
        // Another mount's plane: alpha -> 2 * axis - alpha, in [0, 360).
        let other = AugmentParams {
            mirror: true,
            mirror_axis_deg: 0.0,
            ..AugmentParams::identity()
        };
        assert_eq!(other.alpha_deg(30.0), 330.0);
        assert_eq!(other.alpha_deg(0.0), 0.0);
        assert!((0.0..360.0).contains(&other.alpha_deg(1e-7)));
        // Off and the default axis are not written (earlier configs keep their hashes).
        let json = serde_json::to_string(&quiet).unwrap();
        assert!(!json.contains("mirror"), "{json}");
        let text: AugmentSpec = toml::from_str("mirror_prob = 0.5").unwrap();
        assert_eq!(text, spec);
        for (bad, key) in [
            (
                AugmentSpec {
                    mirror_prob: 1.5,
                    ..spec
                },
                "mirror_prob",
            ),
            (
                AugmentSpec {
                    mirror_axis_deg: f32::NAN,
                    ..spec
                },
                "mirror_axis_deg",
            ),
        ] {
            let e = bad.validate().unwrap_err();
            assert!(e.to_string().contains(key), "{e}");
        }
    }

    #[test]
    fn the_near_cut_hides_only_nearer_depths_and_changes_no_other_draw() {
        let quiet = AugmentSpec {
            depth_noise_std_m: 0.0,
            depth_dropout: 0.0,
            ..AugmentSpec::default()
        };
        let cut = AugmentSpec {
            near_cut_prob: 0.5,
            near_cut_m: [0.07, 0.09],
            ..quiet
        };
        let mut cuts = 0;
        for seed in 0..40 {
            let (off, on) = same_seed(&quiet, &cut, seed);
            // Drawn last: every other parameter is the same.
            assert_eq!(
                AugmentParams {
                    near_cut_m: 0.0,
                    ..on
                },
                off,
                "seed {seed}"
            );
            assert!(on.near_cut_m == 0.0 || (0.07..=0.09).contains(&on.near_cut_m));
            if on.near_cut_m > 0.0 {
                cuts += 1;
                assert_eq!(on.apply_depth(Some(0.069), 3), None, "seed {seed}");
                assert_eq!(on.apply_depth(Some(0.091), 3), Some(0.091), "seed {seed}");
            }
            for z in [0.05, 0.08, 0.1] {
                if z >= on.near_cut_m {
                    assert_eq!(on.apply_depth(Some(z), 3), off.apply_depth(Some(z), 3));
                }
            }
        }
        assert!((10..=30).contains(&cuts), "{cuts} of 40");
        // The cut applies to the depth the zoom scaled: a zoomed-in patch (camera nearer)
        // loses what falls under the cut after scaling.
        let scaled = AugmentParams {
            depth_gain: 0.9,
            near_cut_m: 0.08,
            ..AugmentParams::identity()
        };
        assert_eq!(scaled.apply_depth(Some(0.085), 0), None);
        assert_eq!(scaled.apply_depth(Some(0.1), 0), Some(0.1 * 0.9));
        // Off is not written (earlier configs keep their hashes); bad ranges are refused.
        let json = serde_json::to_string(&quiet).unwrap();
        assert!(!json.contains("near_cut"), "{json}");
        assert!(cut.validate().is_ok());
        for bad in [[0.09, 0.07], [-0.01, 0.05], [0.0, f32::NAN], [0.0, 0.0]] {
            let e = AugmentSpec {
                near_cut_m: bad,
                ..cut
            }
            .validate()
            .unwrap_err();
            assert!(e.to_string().contains("near_cut_m"), "{bad:?}: {e}");
        }
    }

    #[test]
    fn erasing_hides_one_rectangle_and_changes_no_other_draw() {
        let off = AugmentSpec::default();
        let on = AugmentSpec {
            erase_prob: 0.5,
            erase_frac: 0.4,
            ..off
        };
        let mut erased = 0;
        for seed in 0..400 {
            let (p, q) = same_seed(&off, &on, seed);
            assert_eq!(p.erase, None);
            // Every draw but the rectangle is the same.
            assert_eq!(AugmentParams { erase: None, ..q }, p);
            let Some(e) = q.erase else { continue };
            erased += 1;
            let [u0, v0, u1, v1] = e.rect;
            for side in [u1 - u0, v1 - v0] {
                assert!((0.1 - 1e-6..=0.4 + 1e-6).contains(&side), "{side}");
            }
            let (cu, cv) = (0.5 * (u0 + u1), 0.5 * (v0 + v1));
            assert!((-0.5..=0.5).contains(&cu) && (-0.5..=0.5).contains(&cv));
            assert_eq!(q.erased(cu, cv), Some(e.colour));
            assert_eq!(q.erased(u1 + 1e-3, cv), None);
            assert_eq!(q.erased(cu, v0 - 1e-3), None);
            assert!(e.colour.iter().all(|c| (0.0..=1.0).contains(c)));
        }
        // About half the samples (binomial, n = 400: 4 sigma is 40).
        assert!((160..=240).contains(&erased), "{erased}");
        // Off is not written (earlier configs keep their hashes); on needs a size.
        let json = serde_json::to_string(&off).unwrap();
        assert!(!json.contains("erase"), "{json}");
        assert!(on.validate().is_ok());
        let sizeless = AugmentSpec {
            erase_frac: 0.0,
            ..on
        };
        assert!(
            matches!(sizeless.validate(), Err(DataError::Invalid { key, .. }) if key == "erase_frac")
        );
    }

    #[test]
    fn shadows_and_hue_change_the_colour_alone_and_no_other_draw() {
        let off = AugmentSpec::default();
        let on = AugmentSpec {
            shadow_prob: 0.5,
            shadow_strength: 0.6,
            hue_deg: 180.0,
            ..off
        };
        let mut shaded = 0;
        for seed in 0..400 {
            let (p, q) = same_seed(&off, &on, seed);
            assert_eq!(
                AugmentParams {
                    shadow: None,
                    hue: None,
                    ..q
                },
                p
            );
            assert!(!q.blank_rgb);
            // Depth is never touched.
            assert_eq!(q.apply_depth(Some(0.1), 7), p.apply_depth(Some(0.1), 7));
            // A hue rotation keeps grey grey and keeps the brightness of a colour's mean.
            let m = q.hue.unwrap();
            let rotate =
                |c: [f32; 3]| [0, 1, 2].map(|k| m[k][0] * c[0] + m[k][1] * c[1] + m[k][2] * c[2]);
            let g = rotate([0.4; 3]);
            assert!(g.iter().all(|x| (x - 0.4).abs() < 1e-5), "{g:?}");
            let c = rotate([0.6, 0.3, 0.1]);
            assert!(((c[0] + c[1] + c[2]) - 1.0).abs() < 1e-5, "{c:?}");
            let Some(sh) = q.shadow else { continue };
            shaded += 1;
            let lights: Vec<f32> = (0..21)
                .flat_map(|i| (0..21).map(move |j| (i as f32 / 20.0 - 0.5, j as f32 / 20.0 - 0.5)))
                .map(|(u, v)| sh.light(u, v))
                .collect();
            let darkest = lights.iter().copied().fold(1.0, f32::min);
            assert!(lights.iter().all(|l| (0.0..=1.0).contains(l)));
            assert!(darkest >= 1.0 - 0.6 - 1e-6, "{darkest}");
            // Some of the patch stays lit.
            assert!(lights.iter().any(|&l| l > 0.999), "all shaded: {sh:?}");
        }
        assert!((160..=240).contains(&shaded), "{shaded}");
        // A hue turn of 120° maps red to green.
        let m = hue_rotation(120f32.to_radians());
        let g = [0, 1, 2].map(|k| m[k][0]);
        assert!(
            g[1] > 0.99 && g[0].abs() < 1e-5 && g[2].abs() < 1e-5,
            "{g:?}"
        );
        // Off is not written (earlier configs keep their hashes); on needs a strength.
        let json = serde_json::to_string(&off).unwrap();
        assert!(!json.contains("shadow") && !json.contains("hue"), "{json}");
        assert!(on.validate().is_ok());
        let weak = AugmentSpec {
            shadow_strength: 0.0,
            ..on
        };
        assert!(
            matches!(weak.validate(), Err(DataError::Invalid { key, .. }) if key == "shadow_strength")
        );
    }

    #[test]
    fn identity_changes_nothing() {
        let p = AugmentParams::identity();
        assert!(!p.photometric());
        assert_eq!(p.apply_depth(Some(0.1), 3), Some(0.1));
        assert_eq!(p.apply_depth(None, 3), None);
    }
}
