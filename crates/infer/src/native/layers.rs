//! The layers of the native engine on NHWC f32 activations: convolution with batch norm
//! folded in (im2col + one GEMM + a fused bias/residual/ReLU epilogue, or on the SIMD f32
//! kernels the 3x3 stride-1 ones by Winograd, [`super::winograd`]), 3x3/2 max-pool, global
//! average pool and the linear heads.

use super::amx;
use super::int8::{self, PackedI8};
use super::simd::{self, Isa, Packed};
use super::winograd::{Form, Tiles, Winograd};

/// The GEMM kernel a convolution runs on.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Hash, serde::Serialize)]
#[serde(rename_all = "snake_case")]
pub enum Kernel {
    /// Intel AMX tiles on bf16 inputs with f32 accumulation (Sapphire Rapids and later).
    AmxBf16,
    /// f32 on AVX-512F micro-kernels (Skylake-SP and later Xeons, Zen 4 and later).
    Avx512F32,
    /// f32 on AVX2 + FMA micro-kernels (Haswell and later, every Zen).
    Avx2F32,
    /// Portable f32 loops: the reference, slow.
    F32,
    /// int8 on AVX2 (`vpmaddubsw`): 7-bit activations, per-channel 8-bit weights, every
    /// convolution, the stem included (`native/int8.rs`). Needs a [`super::Calibration`],
    /// so it is never the [`best`](Kernel::best) and not in [`Kernel::ALL`]; opt in by name.
    Avx2Int8,
}

/// Set to a kernel's name (`amx-bf16`, `avx512-f32`, `avx2-f32`, `f32`) to make
/// [`Kernel::best`] (and so `Engine::auto()`) take that kernel, when this CPU runs it: the
/// paths a CPU without AMX or without AVX-512 takes are then measured on this one too.
pub const KERNEL_ENV: &str = "PIH_KERNEL";

impl Kernel {
    /// Every kernel that runs a model as it is (no calibration), fastest first.
    pub const ALL: [Kernel; 4] = [
        Kernel::AmxBf16,
        Kernel::Avx512F32,
        Kernel::Avx2F32,
        Kernel::F32,
    ];

    /// The fastest kernel this CPU and OS run, or the one [`KERNEL_ENV`] names (when it runs
    /// here; otherwise a warning, and the fastest).
    pub fn best() -> Kernel {
        if let Some(name) = std::env::var_os(KERNEL_ENV) {
            let name = name.to_string_lossy();
            match name.parse::<Kernel>() {
                Ok(Kernel::Avx2Int8) => log::warn!(
                    "{KERNEL_ENV}={name}: the int8 kernel needs a calibration; ask for it by \
                     name (`infer --kernel avx2-int8`)"
                ),
                Ok(k) if k.is_available() => return k,
                Ok(k) => log::warn!("{KERNEL_ENV}={name}: {k:?} does not run on this CPU"),
                Err(e) => log::warn!("{KERNEL_ENV}: {e}"),
            }
        }
        Kernel::ALL
            .into_iter()
            .find(|k| k.is_available())
            .unwrap_or(Kernel::F32)
    }

    /// Why the kernel does not run on this machine, in words; `None` when it does.
    pub fn refusal(self) -> Option<String> {
        if self.is_available() {
            return None;
        }
        let cpu = super::CpuInfo::detect();
        let missing = |flags: &[&str]| {
            let absent: Vec<&str> = flags.iter().copied().filter(|f| !cpu.has(f)).collect();
            format!("the CPU has no {}", absent.join(", no "))
        };
        Some(match self {
            Kernel::AmxBf16 if std::env::var_os(super::NO_AMX_ENV).is_some() => {
                format!("{} is set", super::NO_AMX_ENV)
            }
            Kernel::AmxBf16 if cpu.has("amx_tile") => {
                "the OS refused the AMX tile state (arch_prctl)".to_owned()
            }
            Kernel::AmxBf16 => missing(&["amx_tile", "amx_bf16"]),
            Kernel::Avx512F32 => missing(&["avx512f"]),
            Kernel::Avx2F32 | Kernel::Avx2Int8 => missing(&["avx2", "fma"]),
            Kernel::F32 => "never refused".to_owned(),
        })
    }

    /// Whether the kernel runs on this machine.
    pub fn is_available(self) -> bool {
        match self {
            Kernel::AmxBf16 => amx::available(),
            Kernel::Avx512F32 => Isa::Avx512.available(),
            Kernel::Avx2F32 => Isa::Avx2.available(),
            Kernel::F32 => true,
            Kernel::Avx2Int8 => int8::available(),
        }
    }

    /// How far `tests/native.rs` holds this kernel's outputs to Burn's at full width and
    /// 240x240, relative to the outputs' largest magnitude: 1e-4 for the f32 kernels (the
    /// portable one included), 5e-2 for AMX bf16, 4e-2 for int8.
    pub fn tested_tolerance(self) -> f32 {
        match self {
            Kernel::F32 | Kernel::Avx512F32 | Kernel::Avx2F32 => 1e-4,
            Kernel::AmxBf16 => 5e-2,
            Kernel::Avx2Int8 => 4e-2,
        }
    }

    /// How far this kernel's outputs may lie from the portable path's ([`Kernel::F32`]) on one
    /// input, relative to the outputs' largest magnitude: its [`Kernel::tested_tolerance`]
    /// plus the portable path's, since both are measured against Burn (0 for the portable
    /// path itself).
    pub fn tolerance(self) -> f32 {
        match self {
            Kernel::F32 => 0.0,
            kernel => kernel.tested_tolerance() + Kernel::F32.tested_tolerance(),
        }
    }

    /// Stable lower-case name.
    pub fn name(self) -> &'static str {
        match self {
            Kernel::AmxBf16 => "amx-bf16",
            Kernel::Avx512F32 => "avx512-f32",
            Kernel::Avx2F32 => "avx2-f32",
            Kernel::F32 => "f32",
            Kernel::Avx2Int8 => "avx2-int8",
        }
    }

    /// The SIMD instruction set of the f32 GEMM kernels (for int8, of the layers it leaves
    /// in f32).
    fn isa(self) -> Option<Isa> {
        match self {
            Kernel::Avx512F32 => Some(Isa::Avx512),
            Kernel::Avx2F32 | Kernel::Avx2Int8 => Some(Isa::Avx2),
            Kernel::AmxBf16 | Kernel::F32 => None,
        }
    }
}

impl std::fmt::Display for Kernel {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(self.name())
    }
}

/// A kernel name that is none of [`Kernel::ALL`]'s.
#[derive(Debug, Clone, PartialEq, Eq, thiserror::Error)]
#[error("unknown kernel {0:?}: expected one of amx-bf16, avx512-f32, avx2-f32, f32, avx2-int8")]
pub struct UnknownKernel(pub String);

impl std::str::FromStr for Kernel {
    type Err = UnknownKernel;

    fn from_str(s: &str) -> Result<Self, Self::Err> {
        Kernel::ALL
            .into_iter()
            .chain([Kernel::Avx2Int8])
            .find(|k| k.name() == s.trim())
            .ok_or_else(|| UnknownKernel(s.to_owned()))
    }
}

/// An activation map: `h × w × c`, channels fastest (NHWC without the batch), in f32 and,
/// for the AMX kernel, the same values rounded to bf16 (what the next convolution reads).
#[derive(Debug, Clone, Default)]
pub(crate) struct Act {
    pub h: usize,
    pub w: usize,
    pub c: usize,
    pub data: Vec<f32>,
    pub data16: Vec<u16>,
}

impl Act {
    /// Sets the shape, reusing the buffers (contents are to be overwritten).
    pub fn reshape(&mut self, h: usize, w: usize, c: usize, with16: bool) {
        (self.h, self.w, self.c) = (h, w, c);
        self.data.resize(h * w * c, 0.0);
        self.data16.resize(if with16 { h * w * c } else { 0 }, 0);
    }

    /// Refreshes `data16` from `data`.
    pub fn fill16(&mut self) {
        self.data16.resize(self.data.len(), 0);
        for (d, &s) in self.data16.iter_mut().zip(&self.data) {
            *d = amx::bf16(s);
        }
    }
}

/// Buffers one stream reuses from layer to layer and frame to frame.
#[derive(Debug, Default)]
pub(crate) struct Scratch {
    a16: Vec<u16>,
    a32: Vec<f32>,
    c: Vec<f32>,
    /// The input with its zero border, for the implicit im2col.
    padded: Vec<f32>,
    /// The same, quantised, for the int8 kernel.
    padded8: Vec<u8>,
    /// The int8 stem's patch rows (an explicit im2col, see [`Quantized::im2col`]).
    cols8: Vec<u8>,
    /// The max pool's reduced input row.
    pool: Vec<f32>,
    /// Each thread's blocks of transformed tiles for the Winograd convolutions.
    tiles: Vec<Vec<f32>>,
    /// While calibrating: the largest input value and the largest absolute input value of
    /// each convolution so far, in call order, and the next convolution's position (reset
    /// per frame by the caller).
    pub observed: Option<(Vec<[f32; 2]>, usize)>,
}

/// A convolution with its batch norm folded in: `y = W' * x + b'`, with
/// `W'[o] = W[o] · γ[o] / √(σ²[o] + ε)` and `b'[o] = β[o] − μ[o] · γ[o] / √(σ²[o] + ε)`.
#[derive(Debug, Clone)]
pub(crate) struct Conv {
    /// Its place in the model (e.g. `net.layer2.0.downsample`), what a calibration names.
    pub name: String,
    pub cin: usize,
    pub cout: usize,
    pub kernel: usize,
    pub stride: usize,
    pub pad: usize,
    /// `[kernel·kernel·cin][cout]`, row index `(ky·kernel + kx)·cin + c`.
    weights: Vec<f32>,
    bias: Vec<f32>,
    /// The weights in [`amx::pack_b`]'s layout, padded to `kp × np`.
    packed: Vec<u16>,
    /// The weights in panels for the AVX-512 or AVX2 kernel.
    panels: Option<Packed>,
    /// The Winograd form of a 3x3, stride-1 convolution on the AVX-512 or AVX2 kernel.
    winograd: Option<Winograd>,
    /// The int8 form, once [`Conv::quantize`]d.
    int8: Option<Quantized>,
}

/// A convolution's int8 form (see [`int8`]).
#[derive(Debug, Clone)]
struct Quantized {
    packed: PackedI8,
    /// `1 / sa`: the input's quantisation.
    inv_scale: f32,
    /// The input's code of real 0: 0 after a ReLU, [`int8::SIGNED_ZERO`] for the stem.
    zero: u8,
    /// `sa · sw[o]`: an output channel's integer sums back to real values.
    mult: Vec<f32>,
    /// The bias less what the zero point adds: `b[o] − mult[o] · zero · Σ q[·, o]`.
    bias: Vec<f32>,
    /// The patches copied into rows of `packed.k` bytes first (the stem: its 7 window rows
    /// of 7 pixels of 1–4 channels would be 7 short blocks of `k` each, every one a pass
    /// over the output tile, and 1 or 3 channels would need padding to 4), instead of read
    /// in place.
    im2col: bool,
}

/// Output pixels below which a convolution on AMX is not split over threads.
const MIN_ROWS_TO_SPLIT: usize = 512;

/// Multiply-adds below which a convolution on an f32 kernel is not split over threads
/// (about 30 µs of work on one AVX-512 core, the cost of a thread start).
const MIN_MACS_TO_SPLIT: usize = 1 << 22;

/// Depth `k` over output pixels from which a convolution on an f32 kernel shares its output
/// channels, not its rows, among threads.
const CHANNEL_SPLIT_DEPTH: usize = 16;

/// `x` into `buf` with a border of `p` pixels at `zero`, each row's pixels through `fill`
/// (a copy, or the int8 quantisation); every value written once: the border rows, then each
/// row's two border strips and its pixels. Returns the padded width.
fn pad_into<T: Copy>(
    x: &Act,
    p: usize,
    zero: T,
    buf: &mut Vec<T>,
    fill: impl Fn(&[f32], &mut [T]),
) -> usize {
    pad_into_sized(x, p, (x.h + 2 * p, x.w + 2 * p), zero, buf, fill)
}

/// [`pad_into`] with `p` pixels above and left and the rest of an `hp × wp` image (at least
/// `p` more) below and right.
fn pad_into_sized<T: Copy>(
    x: &Act,
    p: usize,
    (hp, wp): (usize, usize),
    zero: T,
    buf: &mut Vec<T>,
    fill: impl Fn(&[f32], &mut [T]),
) -> usize {
    let c = x.c;
    let (row, left, right) = (wp * c, p * c, (p + x.w) * c);
    buf.resize(hp * row, zero);
    buf[..p * row].fill(zero);
    buf[(p + x.h) * row..].fill(zero);
    for (y, dst) in buf[p * row..(p + x.h) * row]
        .chunks_exact_mut(row)
        .enumerate()
    {
        dst[..left].fill(zero);
        fill(
            &x.data[y * x.w * c..(y + 1) * x.w * c],
            &mut dst[left..right],
        );
        dst[right..].fill(zero);
    }
    wp
}

/// `run` on every job: the first on this thread, the others on rayon's pool (threads that
/// persist, instead of one started per convolution; `cargo test --release -p infer --lib --
/// --ignored thread_start --nocapture` times the difference).
fn on_threads<J: Send>(jobs: impl IntoIterator<Item = J>, run: &(impl Fn(J) + Sync)) {
    let mut jobs = jobs.into_iter();
    let first = jobs.next();
    rayon::in_place_scope(|s| {
        for job in jobs {
            s.spawn(move |_| run(job));
        }
        if let Some(job) = first {
            run(job);
        }
    });
}

/// [`on_threads`] for jobs that report whether they ran (`false`: a kernel refused its
/// operands): whether every one did.
fn on_threads_all<J: Send>(
    jobs: impl IntoIterator<Item = J>,
    run: &(impl Fn(J) -> bool + Sync),
) -> bool {
    let failed = std::sync::atomic::AtomicBool::new(false);
    on_threads(jobs, &|job| {
        if !run(job) {
            failed.store(true, std::sync::atomic::Ordering::Relaxed);
        }
    });
    !failed.into_inner()
}

/// `dst = src` (equal lengths): the stem's window rows (7 pixels of 1, 3 or 4 channels) as
/// copies of a constant size, a few moves each instead of a `memcpy` call.
fn copy_run<T: Copy>(src: &[T], dst: &mut [T]) {
    fn fixed<const N: usize, T: Copy>(src: &[T], dst: &mut [T]) {
        dst[..N].copy_from_slice(&src[..N]);
    }
    match src.len() {
        7 => fixed::<7, T>(src, dst),
        21 => fixed::<21, T>(src, dst),
        28 => fixed::<28, T>(src, dst),
        _ => dst.copy_from_slice(src),
    }
}

/// The Winograd tile size for a 3x3 convolution of `cin → cout` channels: F(4x4, 3x3),
/// except for filters larger than 256 × 256 channels (stage 4), where F4 has 36 values to
/// transform (or read) a channel pair for 4 tiles at 240x240, F2 16 for 16 tiles.
/// `winograd_probe` (AVX2, one thread, two runs): F4 1.49–1.50x, 1.26–1.28x and
/// 1.19–1.31x faster than F2 on stages 1–3 at 240x240, 0.77–0.81x on stage 4 with the
/// filters read transformed; with them streamed, F2 2.43–2.55 ms on stage 4 against F4's
/// 2.76–2.80.
fn winograd_form(cin: usize, cout: usize) -> Form {
    if cin * cout > 256 * 256 {
        Form::F2
    } else {
        Form::F4
    }
}

/// Whether a Winograd layer of `cout` output channels and `tiles` tiles transforms its
/// filters as the products stream them ([`Winograd::streams`]) instead of reading them
/// transformed: where the transformed filters outweigh the transformed tiles 4x or more
/// (`cout ≥ 4 · tiles`; at 240x240 stages 3 and 4, 16 tiles for 256 and 512 channels; not
/// stage 2, 64 tiles for 128 channels). `winograd_probe` (AVX2, one thread, two runs):
/// streamed 1.39-1.41 ms against 1.53-1.64 at 15x15x256 (F4), 2.43-2.55 against 2.76-2.82 at
/// 8x8x512 (F2), and 1.20-1.23 against 1.17-1.19 at 30x30x128, 1.06-1.07 against 1.04-1.06
/// at 60x60x64. The quick start's model (quarter width, 64x64) holds to it too (`infer
/// --profile`, two runs each, with a switch not in the tree for the other way): its stage 2
/// (8x8x32, 4 tiles) 0.020-0.027 ms streamed against 0.022-0.028, its stage 3 (4x4x64, one
/// tile) 0.046-0.057 against 0.051-0.069 (direct there, by another such switch, 0.039-0.043,
/// changed nothing in the frame's 1.6-1.8 ms). [`Conv::set_winograd`] streams only where the
/// tiles also fit one block ([`Winograd::one_block`]), as they do at 240x240 (16 tiles,
/// blocks of 21 and 24), so that the filters are transformed once a frame.
fn streams_filters(cout: usize, tiles: usize) -> bool {
    cout >= 4 * tiles
}

/// The longest window row (`kernel · cin` values) whose patches [`Conv::forward`] copies out
/// as rows on the SIMD kernels instead of reading them in place.
const PATCH_RUN: usize = 8;

fn round_up(x: usize, to: usize) -> usize {
    x.div_ceil(to) * to
}

impl Conv {
    /// Builds the layer from PyTorch/Burn-layout weights `[cout][cin][k][k]` and the batch
    /// norm's `(γ, β, μ, σ², ε)`, its weights packed for the `gemm` kernel; direct until
    /// [`Conv::set_winograd`] gives it a Winograd form for its output size.
    #[allow(clippy::too_many_arguments)]
    pub fn folded(
        weight: &[f32],
        [cout, cin, kernel]: [usize; 3],
        stride: usize,
        pad: usize,
        gamma: &[f32],
        beta: &[f32],
        mean: &[f32],
        var: &[f32],
        epsilon: f64,
        gemm: Kernel,
    ) -> Conv {
        let kdim = kernel * kernel * cin;
        let mut weights = vec![0.0f32; kdim * cout];
        let mut bias = vec![0.0f32; cout];
        for o in 0..cout {
            let scale = (f64::from(gamma[o]) / (f64::from(var[o]) + epsilon).sqrt()) as f32;
            bias[o] = beta[o] - mean[o] * scale;
            for c in 0..cin {
                for ky in 0..kernel {
                    for kx in 0..kernel {
                        let src = ((o * cin + c) * kernel + ky) * kernel + kx;
                        let row = (ky * kernel + kx) * cin + c;
                        weights[row * cout + o] = weight[src] * scale;
                    }
                }
            }
        }
        let packed = if gemm == Kernel::AmxBf16 {
            amx::pack_b(&weights, kdim, cout, round_up(kdim, 32), round_up(cout, 32))
        } else {
            Vec::new()
        };
        let panels = gemm.isa().map(|isa| Packed::new(isa, &weights, kdim, cout));
        Conv {
            name: String::new(),
            cin,
            cout,
            kernel,
            stride,
            pad,
            weights,
            bias,
            packed,
            panels,
            winograd: None,
            int8: None,
        }
    }

    /// Runs the layer on the int8 kernel from now on, its input quantised with scale
    /// `input_max / 127` (`input_max` the largest input value seen in calibration) and its
    /// weights per output channel. `false`, nothing changed, when the kernel does not take
    /// the shape ([`int8::takes`]) or `input_max` is not a finite value ≥ 0.
    pub fn quantize(&mut self, input_max: f32) -> bool {
        let kdim = self.kernel * self.kernel * self.cin;
        if !int8::takes(self.cin, self.cout) || !input_max.is_finite() || input_max < 0.0 {
            return false;
        }
        let Some(packed) = PackedI8::new(&self.weights, kdim, self.cout) else {
            return false;
        };
        let sa = if input_max > 0.0 {
            input_max / int8::ACT_MAX
        } else {
            1.0
        };
        let mult = packed.scale.iter().map(|&sw| sa * sw).collect();
        self.int8 = Some(Quantized {
            packed,
            inv_scale: 1.0 / sa,
            zero: 0,
            mult,
            bias: self.bias.clone(),
            im2col: false,
        });
        // The f32 panels and Winograd filters are not read again.
        (self.panels, self.winograd) = (None, None);
        true
    }

    /// [`Conv::quantize`] for a signed input (the stem's normalised image): codes
    /// `round(x / sa) + 64` with `sa = abs_max / 63` (`abs_max` the largest absolute input
    /// seen in calibration), the zero point's share of every sum taken off the bias, the
    /// border at the zero point; the patches are copied into rows of `k` rounded up to 4
    /// ([`Quantized::im2col`]; the extra weights 0). `false`, nothing changed, when
    /// `abs_max` is not a finite value ≥ 0 or the output channels are not whole groups of 8.
    pub fn quantize_signed(&mut self, abs_max: f32) -> bool {
        let (k, n) = (self.kernel * self.kernel * self.cin, self.cout);
        let kp = round_up(k, 4);
        if !int8::takes(kp, n) || !abs_max.is_finite() || abs_max < 0.0 {
            return false;
        }
        let mut padded = vec![0.0f32; kp * n];
        padded[..k * n].copy_from_slice(&self.weights[..k * n]);
        let Some(packed) = PackedI8::new(&padded, kp, n) else {
            return false;
        };
        let zero = int8::SIGNED_ZERO;
        let levels = int8::ACT_MAX - f32::from(zero);
        let sa = if abs_max > 0.0 { abs_max / levels } else { 1.0 };
        let mult: Vec<f32> = packed.scale.iter().map(|&sw| sa * sw).collect();
        let bias = (0..n)
            .map(|o| {
                let shift = f64::from(mult[o]) * f64::from(zero) * f64::from(packed.sums[o]);
                (f64::from(self.bias[o]) - shift) as f32
            })
            .collect();
        self.int8 = Some(Quantized {
            packed,
            inv_scale: 1.0 / sa,
            zero,
            mult,
            bias,
            im2col: true,
        });
        (self.panels, self.winograd) = (None, None);
        true
    }

    /// Whether the layer runs on the int8 kernel.
    pub fn is_quantized(&self) -> bool {
        self.int8.is_some()
    }

    pub(crate) fn out_size(&self, size: usize) -> usize {
        (size + 2 * self.pad - self.kernel) / self.stride + 1
    }

    /// Whether the convolution's rows are split over threads: a thread start costs more
    /// than a small convolution's share of the work. On AMX (rows in 32-row blocks) the
    /// large outputs of stages 1-2; on the f32 kernels everything of at least
    /// [`MIN_MACS_TO_SPLIT`] multiply-adds.
    fn splits(&self, m: usize, kdim: usize, amx: bool) -> bool {
        if amx {
            m >= MIN_ROWS_TO_SPLIT
        } else {
            m >= 32 && m * kdim * self.cout >= MIN_MACS_TO_SPLIT
        }
    }

    /// Whether the weights far outweigh an output of `m` pixels (stage 4 at 240x240: 8x8
    /// pixels, `k` of 2304 or 4608), so that threads share out the output channels instead
    /// of the rows, each reading only its share of the weights.
    fn shares_channels(&self, m: usize) -> bool {
        self.kernel * self.kernel * self.cin >= CHANNEL_SPLIT_DEPTH * m
    }

    /// `out = relu?(conv(x) + residual?)`, the output rows split over `threads` threads,
    /// each running im2col, the GEMM and the epilogue on its own rows.
    #[allow(clippy::too_many_arguments)]
    pub fn forward(
        &self,
        x: &Act,
        residual: Option<&Act>,
        relu: bool,
        kernel: Kernel,
        threads: usize,
        scratch: &mut Scratch,
        out: &mut Act,
    ) {
        if let Some((maxima, next)) = &mut scratch.observed {
            let (max, abs) = x
                .data
                .iter()
                .fold((0.0f32, 0.0f32), |(m, a), &v| (m.max(v), a.max(v.abs())));
            match maxima.get_mut(*next) {
                Some([m, a]) => (*m, *a) = (m.max(max), a.max(abs)),
                None => maxima.push([max, abs]),
            }
            *next += 1;
        }
        let after = After {
            residual,
            relu,
            threads,
        };
        let (ho, wo) = (self.out_size(x.h), self.out_size(x.w));
        let path = self.path(kernel, ho, wo);
        match path {
            Path::Int8(q) => return self.forward_int8(q, x, after, scratch, out),
            Path::Winograd(w) => return self.forward_winograd(w, x, after, scratch, out),
            Path::Amx | Path::Simd(_) | Path::Portable => {}
        }
        let amx = matches!(path, Path::Amx);
        let panels = match path {
            Path::Simd(p) => Some(p),
            _ => None,
        };
        let (m, kdim, n) = (ho * wo, self.kernel * self.kernel * self.cin, self.cout);
        let (kp, np) = match (amx, panels) {
            (true, _) => (round_up(kdim, 32), round_up(n, 32)),
            (false, Some(p)) => (kdim, p.np),
            (false, None) => (kdim, n),
        };
        // Through the scratch C: AMX (32-row blocks) and SIMD kernels whose padded
        // columns differ from the output's.
        let via_c = amx || np != n;
        let mp = if amx { round_up(m, 32) } else { m };
        out.reshape(ho, wo, n, amx);
        let threads = if self.splits(m, kdim, amx) {
            threads.max(1)
        } else {
            1
        };
        // The SIMD kernels read the patches in place from the (padded) input: no im2col
        // matrix (nine times a 3x3 convolution's input) written and read back. They apply
        // the epilogue as they store, unless the output goes through the scratch C.
        let implicit = panels.is_some();
        let fused = implicit && !via_c;
        // Except for windows whose rows are a few values (the depth stem's 7x7 over one
        // channel: 7): their patches are copied out as rows, so that `k` is one block of 49
        // instead of seven thin ones (`layers_probe`, `late` on one thread, three runs each,
        // the other way by a switch not in the tree: the depth stem 1.55-1.57 ms against
        // 1.71-1.74 in place; the `rgb` stem's rows of 21 copied out took 4.5-4.9 ms against
        // 3.7-3.8, so they stay in place).
        let patches = implicit && self.kernel > 1 && self.kernel * self.cin <= PATCH_RUN;
        // Pixels per thread: whole output rows for the implicit im2col, a multiple of the
        // 32-row block on AMX, any share for the portable loops.
        let per = if implicit {
            ho.div_ceil(threads) * wo
        } else if amx {
            round_up(m.div_ceil(threads), 32).max(32)
        } else {
            m.div_ceil(threads).max(1)
        };
        if amx {
            scratch.a16.resize(mp * kp, 0);
        } else if !implicit || patches {
            scratch.a32.resize(m * kp, 0.0);
        }
        let image = panels.map(|_| self.padded_input(x, &mut scratch.padded));
        // Where the weights far outweigh the output ([`Conv::shares_channels`]), the threads
        // share out the output channels instead of the rows: stage 4's 9.4 MB, cold as in a frame, ran
        // 1.59-1.65x faster on two threads by rows and 1.91-1.94x by channels (AVX2,
        // `simd::tests::split_probe`). Stages 2-3 gained in that probe too (1.62-1.94x →
        // 1.73-1.98x) but not in the network, where each layer's input then comes half from
        // the other core: `rgb` on two threads was slower with them split by channels.
        if let (Some(p), Some(img), true) = (
            panels,
            image,
            fused && threads > 1 && self.shares_channels(m),
        ) {
            let win = simd::Window {
                kernel: self.kernel,
                stride: self.stride,
                wo,
            };
            let epilogue = simd::Epilogue {
                bias: &self.bias,
                residual: residual.map(|r| &r.data[..]),
                relu,
            };
            let parts = simd::split_columns(&mut out.data, p.panels(), threads);
            if !on_threads_all(parts, &|part| {
                simd::conv_columns(img, win, (0, ho), p, Some(epilogue), part)
            }) {
                // Not reachable: the kernel's CPU features were checked when the model was
                // built.
                out.data.fill(f32::NAN);
            }
            return;
        }
        if via_c {
            scratch.c.resize(mp * np, 0.0);
        }
        let geometry = Rows { wo, kp };
        let mut jobs = Vec::new();
        {
            let mut a16 = scratch.a16.as_mut_slice();
            let mut a32 = scratch.a32.as_mut_slice();
            let mut c = scratch.c.as_mut_slice();
            let mut o = out.data.as_mut_slice();
            let mut o16 = out.data16.as_mut_slice();
            let mut r0 = 0;
            while r0 < m {
                let rows = per.min(m - r0);
                let padded = if amx { round_up(rows, 32) } else { rows };
                let (a16_part, a16_rest) = a16.split_at_mut(if amx { padded * kp } else { 0 });
                let a32_len = if amx || (implicit && !patches) {
                    0
                } else {
                    rows * kp
                };
                let (a32_part, a32_rest) = a32.split_at_mut(a32_len);
                let (c_part, c_rest) = c.split_at_mut(if via_c { padded * np } else { 0 });
                let (o_part, o_rest) = o.split_at_mut(rows * n);
                let (o16_part, o16_rest) = o16.split_at_mut(if amx { rows * n } else { 0 });
                jobs.push((r0, rows, a16_part, a32_part, c_part, o_part, o16_part));
                (a16, a32, c, o, o16) = (a16_rest, a32_rest, c_rest, o_rest, o16_rest);
                r0 += rows;
            }
        }
        let run = |(r0, rows, a16, a32, c, o, o16): Job<'_>| {
            match (panels, image) {
                (Some(p), Some(img)) => {
                    let win = simd::Window {
                        kernel: self.kernel,
                        stride: self.stride,
                        wo,
                    };
                    let oy0 = r0 / wo;
                    let epilogue = fused.then(|| simd::Epilogue {
                        bias: &self.bias,
                        residual: residual.map(|r| &r.data[r0 * n..(r0 + rows) * n]),
                        relu,
                    });
                    let dst = if via_c { &mut *c } else { &mut *o };
                    let ran = if patches {
                        self.patch_rows((img.data, img.w, img.c), (oy0, rows / wo, wo), kp, a32);
                        let dst = simd::columns(dst, (0, p.panels()));
                        simd::rows_columns(a32, (rows, kp), p, epilogue, dst)
                    } else {
                        simd::conv(img, win, (oy0, oy0 + rows / wo), p, epilogue, dst)
                    };
                    if !ran {
                        // Not reachable: the kernel's CPU features were checked when the
                        // model was built.
                        dst.fill(f32::NAN);
                    }
                    if via_c {
                        copy_columns(c, np, o, n);
                    }
                }
                _ if amx => {
                    self.im2col(x, &x.data16, &geometry, r0, rows, a16);
                    if amx::gemm_rows(a16, &self.packed, c, kp, np) {
                        copy_columns(c, np, o, n);
                    } else {
                        // Not reachable: AMX availability was checked when the model was
                        // built.
                        o.fill(f32::NAN);
                    }
                }
                _ => {
                    self.im2col(x, &x.data, &geometry, r0, rows, a32);
                    o.fill(0.0);
                    gemm_f32(a32, &self.weights, o, kp, n);
                }
            }
            if !fused {
                self.epilogue(r0, rows, residual, relu, o, o16);
            }
        };
        on_threads(jobs, &run);
    }

    /// [`Conv::forward`] by Winograd's F(m x m, 3x3) ([`Winograd`]): the input padded to whole
    /// tiles, the tile rows split over `threads` threads, each transforming, multiplying and
    /// transforming back its own blocks of tiles, the epilogue fused into the last step.
    fn forward_winograd(
        &self,
        wg: &Winograd,
        x: &Act,
        After {
            residual,
            relu,
            threads,
        }: After<'_>,
        scratch: &mut Scratch,
        out: &mut Act,
    ) {
        let (h, w, n, m) = (x.h, x.w, self.cout, wg.form().tile());
        out.reshape(h, w, n, false);
        let (th, tw) = (h.div_ceil(m), w.div_ceil(m));
        let wp = pad_into_sized(
            x,
            1,
            (m * th + 2, m * tw + 2),
            0.0,
            &mut scratch.padded,
            |src, dst| dst.copy_from_slice(src),
        );
        let image = simd::Image {
            data: &scratch.padded,
            w: wp,
            c: x.c,
        };
        let Some(g) = &self.panels else {
            // Not reachable: a Winograd form is built from the direct panels.
            out.data.fill(f32::NAN);
            return;
        };
        let threads = if self.splits(h * w, 9 * self.cin, false) {
            threads.clamp(1, th.max(1))
        } else {
            1
        };
        if scratch.tiles.len() < threads {
            scratch.tiles.resize_with(threads, Vec::new);
        }
        // Where the filters stream (stages 3 and 4 at 240x240: 16 tiles) or the weights far
        // outweigh the output, the threads share out the output channels, as the direct
        // convolution does on stage 4, each reading (and transforming) its share of the
        // filters; elsewhere each takes its tile rows (and its rows of the output and the
        // residual), reading all of them.
        // (Tried for stage 3, whose 4.2 MB of F2 filters outweigh a thread's 32 tiles: the
        // threads transforming their own tiles, then sharing out the 16 products by position
        // so that each reads half of the filters, then transforming back — three joins
        // instead of one. `winograd_probe` gave 1.08x and 1.10x over direct on two threads,
        // against 1.22x and 1.60x by tile rows, in turn in the same runs; that code is not in
        // the tree.)
        let ran = if threads > 1 && (wg.streams() || self.shares_channels(h * w)) {
            let tiles = Tiles::rows_of(h, w, m, (0, th));
            let epilogue = simd::Epilogue {
                bias: &self.bias,
                residual: residual.map(|r| &r.data[..]),
                relu,
            };
            let parts = wg.split_channels(&mut out.data, threads);
            on_threads_all(parts.into_iter().zip(&mut scratch.tiles), &|(part, buf)| {
                wg.run(g, image, tiles, (epilogue, 0), buf, part)
            })
        } else {
            let mut parts = Vec::with_capacity(threads);
            let mut rest = out.data.as_mut_slice();
            for i in 0..threads {
                let (ty0, ty1) = (i * th / threads, (i + 1) * th / threads);
                let (y0, y1) = ((m * ty0).min(h), (m * ty1).min(h));
                let (part, tail) = rest.split_at_mut((y1 - y0) * w * n);
                rest = tail;
                let epilogue = simd::Epilogue {
                    bias: &self.bias,
                    residual: residual.map(|r| &r.data[y0 * w * n..y1 * w * n]),
                    relu,
                };
                parts.push((Tiles::rows_of(h, w, m, (ty0, ty1)), epilogue, y0, part));
            }
            on_threads_all(parts.into_iter().zip(&mut scratch.tiles), &|(
                (tiles, e, y0, out),
                buf,
            )| {
                wg.run(g, image, tiles, (e, y0), buf, wg.whole(out))
            })
        };
        if !ran {
            // Not reachable: the kernel's CPU features were checked when the model was built.
            out.data.fill(f32::NAN);
        }
    }

    /// How [`Conv::forward`] runs the layer on `kernel` for an `ho × wo` output (and what
    /// [`Conv::describe`] names).
    fn path(&self, kernel: Kernel, ho: usize, wo: usize) -> Path<'_> {
        if let (Kernel::Avx2Int8, Some(q)) = (kernel, &self.int8) {
            return Path::Int8(q);
        }
        let panels = self.panels.as_ref().filter(|_| kernel.isa().is_some());
        if let Some(w) = self.winograd_at(ho, wo).filter(|_| panels.is_some()) {
            return Path::Winograd(w);
        }
        if kernel == Kernel::AmxBf16 && !self.packed.is_empty() {
            return Path::Amx;
        }
        panels.map_or(Path::Portable, Path::Simd)
    }

    /// The Winograd form, when the layer has one and its `ho × wo` output takes fewer
    /// multiplies by it (16 a 2x2 tile or 36 a 4x4 one, partial tiles included) than direct
    /// (9 a pixel): by F(2x2, 3x3) everything but 1x1 outputs.
    fn winograd_at(&self, ho: usize, wo: usize) -> Option<&Winograd> {
        self.winograd.as_ref().filter(|w| {
            let m = w.form().tile();
            w.form().positions() * ho.div_ceil(m) * wo.div_ceil(m) < 9 * ho * wo
        })
    }

    /// What [`Conv::forward`] runs on an `h × w` input with `kernel`, e.g.
    /// `3x3/1 64->64 at 60x60, winograd F(4x4,3x3)`: a profile's label.
    pub(crate) fn describe(&self, kernel: Kernel, h: usize, w: usize) -> String {
        let (ho, wo) = (self.out_size(h), self.out_size(w));
        let how = match self.path(kernel, ho, wo) {
            Path::Int8(_) => "int8",
            Path::Amx => "amx bf16",
            Path::Winograd(w) => match (w.form(), w.streams()) {
                (Form::F2, false) => "winograd F(2x2,3x3)",
                (Form::F4, false) => "winograd F(4x4,3x3)",
                (Form::F2, true) => "winograd F(2x2,3x3), filters streamed",
                (Form::F4, true) => "winograd F(4x4,3x3), filters streamed",
            },
            Path::Simd(_) => "direct",
            Path::Portable => "portable",
        };
        let (k, s, cin, cout) = (self.kernel, self.stride, self.cin, self.cout);
        format!("{k}x{k}/{s} {cin}->{cout} at {ho}x{wo}, {how}")
    }

    /// Whether the layer has a Winograd form (3x3, stride 1, on an f32 SIMD kernel).
    pub fn has_winograd(&self) -> bool {
        self.winograd.is_some()
    }

    /// Drops the Winograd form (`false`: the layer then runs the direct convolution, as a
    /// reference or to time one against the other) or builds the one for an output of
    /// `ho × wo` pixels where it applies (3x3, stride 1, an f32 SIMD kernel): its tile size
    /// by [`winograd_form`], its filters streamed where the layer has few tiles for its
    /// output channels ([`streams_filters`]) and they fit one block.
    pub fn set_winograd(&mut self, on: bool, (ho, wo): (usize, usize)) {
        let form = winograd_form(self.cin, self.cout);
        let m = form.tile();
        let tiles = ho.div_ceil(m) * wo.div_ceil(m);
        let np = self.panels.as_ref().map_or(self.cout, |p| p.np);
        let streams =
            streams_filters(self.cout, tiles) && Winograd::one_block(form, (self.cin, np), tiles);
        self.set_winograd_form(on.then_some(form), streams);
    }

    /// [`Conv::set_winograd`] with the tile size given (`None`: direct), and whether the
    /// filters are transformed as they stream ([`Winograd::streams`]).
    pub(crate) fn set_winograd_form(&mut self, form: Option<Form>, streams: bool) {
        self.winograd = match (&self.panels, form) {
            (Some(p), Some(form)) if self.kernel == 3 && self.stride == 1 && self.pad == 1 => {
                Winograd::new(p, self.cin, self.cout, form, streams)
            }
            _ => None,
        };
    }

    /// [`Conv::forward`] on the int8 kernel: the input quantised into its padded copy, the
    /// output rows split over `threads` threads, the epilogue fused; the patches read in
    /// place, or copied first ([`Quantized::im2col`]).
    fn forward_int8(
        &self,
        q: &Quantized,
        x: &Act,
        After {
            residual,
            relu,
            threads,
        }: After<'_>,
        scratch: &mut Scratch,
        out: &mut Act,
    ) {
        let (ho, wo) = (self.out_size(x.h), self.out_size(x.w));
        let (m, kdim, n) = (ho * wo, q.packed.k, self.cout);
        out.reshape(ho, wo, n, false);
        let threads = if self.splits(m, kdim, false) {
            threads.max(1)
        } else {
            1
        };
        if q.im2col {
            // Each thread copies its output rows' patches into its share of `cols8`, rows
            // of `q.packed.k` bytes, and runs the kernel on them as a 1x1 convolution.
            let Scratch { padded8, cols8, .. } = scratch;
            let image = self.quantized_input(x, q, padded8);
            cols8.resize(m * kdim, 0);
            let rows_per = ho.div_ceil(threads).max(1);
            let jobs = out
                .data
                .chunks_mut(rows_per * wo * n)
                .zip(cols8.chunks_mut(rows_per * wo * kdim))
                .enumerate();
            let run = |(i, (o, cols)): (usize, (&mut [f32], &mut [u8]))| {
                let (oy0, rows) = (i * rows_per, o.len() / (wo * n));
                self.patch_rows((image.data, image.w, image.c), (oy0, rows, wo), kdim, cols);
                let epi = int8::Epilogue {
                    mult: &q.mult,
                    bias: &q.bias,
                    residual: residual.map(|r| &r.data[oy0 * wo * n..(oy0 + rows) * wo * n]),
                    relu,
                };
                let patches = int8::Image {
                    data: cols,
                    w: wo,
                    c: kdim,
                };
                let win = simd::Window {
                    kernel: 1,
                    stride: 1,
                    wo,
                };
                if !int8::conv(patches, win, (0, rows), &q.packed, epi, o) {
                    // Not reachable: the shape and AVX2 were checked when the layer was
                    // quantised and the model built.
                    o.fill(f32::NAN);
                }
            };
            on_threads(jobs, &run);
            return;
        }
        let image = self.quantized_input(x, q, &mut scratch.padded8);
        let win = simd::Window {
            kernel: self.kernel,
            stride: self.stride,
            wo,
        };
        let per = ho.div_ceil(threads).max(1) * wo * n;
        let run = |(i, o): (usize, &mut [f32])| {
            let (r0, rows) = (i * per, o.len());
            let oy0 = r0 / (wo * n);
            let epi = int8::Epilogue {
                mult: &q.mult,
                bias: &q.bias,
                residual: residual.map(|r| &r.data[r0..r0 + rows]),
                relu,
            };
            if !int8::conv(image, win, (oy0, oy0 + rows / (wo * n)), &q.packed, epi, o) {
                // Not reachable: the shape and AVX2 were checked when the layer was
                // quantised and the model built.
                o.fill(f32::NAN);
            }
        };
        on_threads(out.data.chunks_mut(per).enumerate(), &run);
    }

    /// `x` quantised as `q` says (see [`int8::quantize_into`]) into `buf`, with a border of
    /// `pad` pixels at the zero point: what the int8 kernel (or the stem's im2col) reads.
    fn quantized_input<'a>(&self, x: &Act, q: &Quantized, buf: &'a mut Vec<u8>) -> int8::Image<'a> {
        let (inv, zero) = (q.inv_scale, q.zero);
        let w = pad_into(x, self.pad, zero, buf, |src, dst| {
            int8::quantize_into(src, inv, zero, dst);
        });
        int8::Image {
            data: buf,
            w,
            c: x.c,
        }
    }

    /// The patches of output rows `oy0..oy0 + rows` (`wo` pixels each) of a padded input
    /// (`data`, `w` pixels of `c` values a row: the quantised bytes of the int8 stem, the f32
    /// values of the depth stem) into `cols`, one row of `kp` values a pixel: per window row
    /// its `kernel · c` contiguous values, then zeros up to `kp`.
    fn patch_rows<T: Copy + Default>(
        &self,
        (data, w, c): (&[T], usize, usize),
        (oy0, rows, wo): (usize, usize, usize),
        kp: usize,
        cols: &mut [T],
    ) {
        let (k, s) = (self.kernel, self.stride);
        let run = k * c;
        for (i, dst) in cols.chunks_exact_mut(kp).take(rows * wo).enumerate() {
            let (oy, ox) = (oy0 + i / wo, i % wo);
            for (ky, d) in dst[..k * run].chunks_exact_mut(run).enumerate() {
                let at = ((oy * s + ky) * w + ox * s) * c;
                copy_run(&data[at..at + run], d);
            }
            dst[k * run..].fill(T::default());
        }
    }

    /// In place, for the chunk's rows: `out[r] = relu?(out[r] + bias + residual[r])`, and
    /// its bf16 copy when the next layer reads one.
    fn epilogue(
        &self,
        r0: usize,
        rows: usize,
        residual: Option<&Act>,
        relu: bool,
        out: &mut [f32],
        out16: &mut [u16],
    ) {
        let n = self.cout;
        for row in 0..rows {
            let dst = &mut out[row * n..(row + 1) * n];
            for (d, &b) in dst.iter_mut().zip(&self.bias) {
                *d += b;
            }
            if let Some(res) = residual {
                let res = &res.data[(r0 + row) * n..(r0 + row + 1) * n];
                for (d, &r) in dst.iter_mut().zip(res) {
                    *d += r;
                }
            }
            if relu {
                for d in dst.iter_mut() {
                    *d = d.max(0.0);
                }
            }
            if !out16.is_empty() {
                for (d16, &d) in out16[row * n..(row + 1) * n].iter_mut().zip(dst.iter()) {
                    *d16 = amx::bf16(d);
                }
            }
        }
    }

    /// `x` as the [`simd::Image`] the implicit im2col reads: with a zero border of `pad`
    /// pixels, copied into `buf` (or `x` itself without padding).
    fn padded_input<'a>(&self, x: &'a Act, buf: &'a mut Vec<f32>) -> simd::Image<'a> {
        let (p, c) = (self.pad, x.c);
        if p == 0 {
            return simd::Image {
                data: &x.data,
                w: x.w,
                c,
            };
        }
        let w = pad_into(x, p, 0.0, buf, |src, dst| dst.copy_from_slice(src));
        simd::Image { data: buf, w, c }
    }

    /// The patch rows `r0..r0+rows` of `src` (the input's f32 or bf16 values) into `a` (row
    /// stride `kp`), every element written: out-of-image taps, K padding and the padding rows
    /// after `rows` (up to the 32-row AMX block) are zeros.
    fn im2col<T: Copy + Default>(
        &self,
        x: &Act,
        src: &[T],
        g: &Rows,
        r0: usize,
        rows: usize,
        a: &mut [T],
    ) {
        let (k, cin, zero) = (self.kernel, self.cin, T::default());
        for (i, row) in a.chunks_exact_mut(g.kp).enumerate() {
            if i >= rows {
                row.fill(zero);
                continue;
            }
            let (oy, ox) = ((r0 + i) / g.wo, (r0 + i) % g.wo);
            for ky in 0..k {
                let iy = (oy * self.stride + ky) as isize - self.pad as isize;
                for kx in 0..k {
                    let ix = (ox * self.stride + kx) as isize - self.pad as isize;
                    let dst = &mut row[(ky * k + kx) * cin..(ky * k + kx + 1) * cin];
                    if iy < 0 || iy >= x.h as isize || ix < 0 || ix >= x.w as isize {
                        dst.fill(zero);
                    } else {
                        let at = (iy as usize * x.w + ix as usize) * cin;
                        dst.copy_from_slice(&src[at..at + cin]);
                    }
                }
            }
            row[k * k * cin..].fill(zero);
        }
    }
}

/// How a layer runs ([`Conv::path`]): the int8 kernel, Winograd, AMX bf16 tiles, the SIMD f32
/// kernels on their packed panels, or the portable loops.
enum Path<'a> {
    Int8(&'a Quantized),
    Winograd(&'a Winograd),
    Amx,
    Simd(&'a Packed),
    Portable,
}

/// What [`Conv::forward`] applies after the convolution, and on how many threads: its
/// arguments as the int8 and Winograd paths take them.
#[derive(Clone, Copy)]
struct After<'a> {
    residual: Option<&'a Act>,
    relu: bool,
    threads: usize,
}

/// The first `n` of every `np` values of `c` (a padded scratch output) into `o`'s rows of `n`.
fn copy_columns(c: &[f32], np: usize, o: &mut [f32], n: usize) {
    for (dst, src) in o.chunks_exact_mut(n).zip(c.chunks_exact(np)) {
        dst.copy_from_slice(&src[..n]);
    }
}

/// Output geometry of one convolution call: output width, patch-row stride.
struct Rows {
    wo: usize,
    kp: usize,
}

/// One thread's share of a convolution: first row, rows, and its slices of the buffers.
type Job<'a> = (
    usize,
    usize,
    &'a mut [u16],
    &'a mut [f32],
    &'a mut [f32],
    &'a mut [f32],
    &'a mut [u16],
);

/// `c (rows × n) = a (rows × k) · w (k × n)`, row by row; zero activations (after ReLU,
/// often half of them) are skipped.
fn gemm_f32(a: &[f32], w: &[f32], c: &mut [f32], k: usize, n: usize) {
    for (row, out) in c.chunks_exact_mut(n).enumerate() {
        let a = &a[row * k..(row + 1) * k];
        for (t, &v) in a.iter().enumerate() {
            if v != 0.0 {
                for (o, &wv) in out.iter_mut().zip(&w[t * n..(t + 1) * n]) {
                    *o += v * wv;
                }
            }
        }
    }
}

/// 3x3 max pool, stride 2, padding 1 (padding never wins), NHWC. Separable: each output
/// row's three input rows reduced to one first (in `scratch`), then each output pixel's
/// three columns of it. One thread: split over two it was no faster (`pool_probe`).
pub(crate) fn max_pool_3x3_s2(x: &Act, out: &mut Act, scratch: &mut Scratch) {
    if x.h == 0 || x.w == 0 || x.c == 0 {
        out.reshape(0, 0, x.c, false);
        return;
    }
    let (ho, wo) = ((x.h - 1) / 2 + 1, (x.w - 1) / 2 + 1);
    out.reshape(ho, wo, x.c, false);
    let (w, c) = (x.w, x.c);
    let row = w * c;
    let col = &mut scratch.pool;
    col.resize(row, 0.0);
    for (oy, dst) in out.data.chunks_exact_mut(wo * c).enumerate() {
        let (y0, y1) = ((2 * oy).saturating_sub(1), (2 * oy + 1).min(x.h - 1));
        col.copy_from_slice(&x.data[y0 * row..(y0 + 1) * row]);
        for src in x.data[(y0 + 1) * row..(y1 + 1) * row].chunks_exact(row) {
            for (m, &v) in col.iter_mut().zip(src) {
                *m = max(*m, v);
            }
        }
        for (ox, d) in dst.chunks_exact_mut(c).enumerate() {
            let (x0, x1) = ((2 * ox).saturating_sub(1), (2 * ox + 1).min(w - 1));
            d.copy_from_slice(&col[x0 * c..(x0 + 1) * c]);
            for src in col[(x0 + 1) * c..(x1 + 1) * c].chunks_exact(c) {
                for (m, &v) in d.iter_mut().zip(src) {
                    *m = max(*m, v);
                }
            }
        }
    }
}

/// The larger of two values, as one `maxps` lane (a NaN `v` loses; `f32::max`'s NaN
/// rules cost three instructions a vector, a third of the pool's time).
#[inline(always)]
fn max(m: f32, v: f32) -> f32 {
    if v > m { v } else { m }
}

/// Mean over all pixels: `[c]`.
pub(crate) fn global_avg_pool(x: &Act) -> Vec<f32> {
    let mut sum = vec![0.0f64; x.c];
    for px in x.data.chunks_exact(x.c.max(1)) {
        for (s, &v) in sum.iter_mut().zip(px) {
            *s += f64::from(v);
        }
    }
    let n = (x.h * x.w).max(1) as f64;
    sum.into_iter().map(|s| (s / n) as f32).collect()
}

/// A fully connected layer, Burn's layout: `weight [inputs][outputs]`, `bias [outputs]`.
#[derive(Debug, Clone)]
pub(crate) struct Dense {
    pub inputs: usize,
    pub outputs: usize,
    pub weight: Vec<f32>,
    pub bias: Vec<f32>,
}

impl Dense {
    pub fn forward(&self, x: &[f32]) -> Vec<f32> {
        let mut out = self.bias.clone();
        for (i, &v) in x.iter().enumerate().take(self.inputs) {
            for (o, &w) in out
                .iter_mut()
                .zip(&self.weight[i * self.outputs..(i + 1) * self.outputs])
            {
                *o += v * w;
            }
        }
        out
    }
}

/// Log-softmax, stable.
pub(crate) fn log_softmax(x: &mut [f32]) {
    let max = x.iter().copied().fold(f32::NEG_INFINITY, f32::max);
    let sum: f32 = x.iter().map(|v| (v - max).exp()).sum();
    let log = max + sum.ln();
    x.iter_mut().for_each(|v| *v -= log);
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn max_pool_of_a_ramp_by_hand() {
        // 4x4 single channel, value = y·4 + x; output 2x2: windows centred on (0,0), (0,2)...
        let x = Act {
            h: 4,
            w: 4,
            c: 1,
            data: (0..16).map(|v| v as f32).collect(),
            data16: Vec::new(),
        };
        let mut y = Act::default();
        max_pool_3x3_s2(&x, &mut y, &mut Scratch::default());
        assert_eq!((y.h, y.w), (2, 2));
        assert_eq!(y.data, vec![5.0, 7.0, 13.0, 15.0]);
    }

    /// The window by its definition: every in-bounds tap of each output pixel.
    fn naive_pool(x: &Act) -> Vec<f32> {
        let (ho, wo) = ((x.h - 1) / 2 + 1, (x.w - 1) / 2 + 1);
        let mut out = vec![f32::NEG_INFINITY; ho * wo * x.c];
        for oy in 0..ho {
            for ox in 0..wo {
                for iy in (2 * oy).saturating_sub(1)..(2 * oy + 2).min(x.h) {
                    for ix in (2 * ox).saturating_sub(1)..(2 * ox + 2).min(x.w) {
                        for ch in 0..x.c {
                            let o = &mut out[(oy * wo + ox) * x.c + ch];
                            *o = o.max(x.data[(iy * x.w + ix) * x.c + ch]);
                        }
                    }
                }
            }
        }
        out
    }

    #[test]
    fn max_pool_matches_its_definition_on_every_shape() {
        // Odd and even sides, one channel to the stem's 64, the network's 120x120x64, signed
        // values.
        for (h, w, c) in [(1, 1, 1), (2, 3, 2), (5, 4, 3), (7, 9, 8), (120, 120, 64)] {
            let x = Act {
                h,
                w,
                c,
                data: (0..h * w * c)
                    .map(|i| ((i * 7919 % 1013) as f32 - 500.0) * 0.01)
                    .collect(),
                data16: Vec::new(),
            };
            // A scratch left holding another shape's values.
            let mut scratch = Scratch {
                pool: vec![f32::NAN; 3],
                ..Default::default()
            };
            let mut y = Act::default();
            max_pool_3x3_s2(&x, &mut y, &mut scratch);
            assert_eq!((y.h, y.w, y.c), ((h - 1) / 2 + 1, (w - 1) / 2 + 1, c));
            assert_eq!(y.data, naive_pool(&x), "{h}x{w}x{c}");
        }
    }

    /// `cargo test --release --workspace --features model/wgpu,model/ndarray --lib --
    /// --ignored pad_probe --nocapture`: the padded copies one `rgb` frame's f32 convolutions
    /// make of their inputs at 240x240 (the stem and the 16 3x3 convolutions, each stage's
    /// first reading the previous stage's output; the 1x1 ones read in place), on one thread
    /// as `Conv::forward` does, 200 rounds, median. No assertion: a measurement.
    #[test]
    #[ignore]
    fn pad_probe() {
        let shapes = [
            (240, 3, 3, 1),
            (60, 64, 1, 5),
            (30, 128, 1, 4),
            (15, 256, 1, 4),
            (8, 512, 1, 3),
        ];
        let acts: Vec<(Act, usize, usize)> = shapes
            .iter()
            .map(|&(s, c, p, n)| {
                let data = (0..s * s * c).map(|i| (i % 977) as f32).collect();
                let x = Act {
                    h: s,
                    w: s,
                    c,
                    data,
                    data16: Vec::new(),
                };
                (x, p, n)
            })
            .collect();
        let mut buf = Vec::new();
        let mut ms = Vec::new();
        for _ in 0..200 {
            let t = std::time::Instant::now();
            for (x, p, n) in &acts {
                for _ in 0..*n {
                    pad_into(x, *p, 0.0, &mut buf, |src, dst| dst.copy_from_slice(src));
                    std::hint::black_box(&buf);
                }
            }
            ms.push(t.elapsed().as_secs_f64() * 1e3);
        }
        ms.sort_by(f64::total_cmp);
        eprintln!(
            "padded input copies of one rgb frame (240x240, f32): {:.3} ms",
            ms[ms.len() / 2]
        );
    }

    /// `cargo test --release --workspace --features model/wgpu,model/ndarray --lib --
    /// --ignored pool_probe --nocapture`: the stem's 120x120x64 output pooled by the window's
    /// definition (every tap through `f32::max`, as the pool was before it was separable)
    /// against [`max_pool_3x3_s2`], and the latter's rows halved over two threads, timed in
    /// turn, 200 rounds, medians.
    /// No assertion: a measurement.
    #[test]
    #[ignore]
    fn pool_probe() {
        let (h, w, c) = (120, 120, 64);
        let x = Act {
            h,
            w,
            c,
            data: (0..h * w * c).map(|i| (i % 977) as f32 * 0.01).collect(),
            data16: Vec::new(),
        };
        let (mut y, mut scratch) = (Act::default(), Scratch::default());
        let mut ms = [Vec::new(), Vec::new(), Vec::new()];
        // Two halves of the rows, each pooled alone (the top one with the row below it).
        let half = |rows: std::ops::Range<usize>| Act {
            h: rows.len(),
            w,
            c,
            data: x.data[rows.start * w * c..rows.end * w * c].to_vec(),
            data16: Vec::new(),
        };
        let (top, bottom) = (half(0..61), half(59..120));
        let (mut ya, mut sa, mut yb, mut sb) = Default::default();
        for _ in 0..200 {
            let t = std::time::Instant::now();
            std::hint::black_box(naive_pool(&x));
            ms[0].push(t.elapsed().as_secs_f64() * 1e3);
            let t = std::time::Instant::now();
            max_pool_3x3_s2(&x, &mut y, &mut scratch);
            ms[1].push(t.elapsed().as_secs_f64() * 1e3);
            let t = std::time::Instant::now();
            rayon::join(
                || max_pool_3x3_s2(&top, &mut ya, &mut sa),
                || max_pool_3x3_s2(&bottom, &mut yb, &mut sb),
            );
            ms[2].push(t.elapsed().as_secs_f64() * 1e3);
        }
        let p50 = medians(&mut ms);
        eprintln!(
            "max pool 120x120x64: by definition {:.3} ms; separable {:.3} ms, its rows halved \
             over 2 threads {:.3} ms",
            p50[0], p50[1], p50[2]
        );
    }

    #[test]
    fn folded_3x3_conv_by_hand() {
        // One input channel, one output, weights all 1, γ = 2, σ² = 1 − ε, μ = 1, β = 0.5:
        // y = 2·(Σ window) − 2 + 0.5. Centre pixel of a 3x3 image of ones: 2·9 − 1.5.
        let eps = 1e-5;
        let conv = Conv::folded(
            &[1.0; 9],
            [1, 1, 3],
            1,
            1,
            &[2.0],
            &[0.5],
            &[1.0],
            &[1.0 - eps as f32],
            eps,
            Kernel::F32,
        );
        let x = Act {
            h: 3,
            w: 3,
            c: 1,
            data: vec![1.0; 9],
            data16: Vec::new(),
        };
        let mut y = Act::default();
        conv.forward(
            &x,
            None,
            false,
            Kernel::F32,
            2,
            &mut Scratch::default(),
            &mut y,
        );
        assert!((y.data[4] - 16.5).abs() < 1e-4, "{}", y.data[4]);
        // Corner: 4 taps inside the image.
        assert!((y.data[0] - 6.5).abs() < 1e-4, "{}", y.data[0]);
    }

    /// The stem on int8 (signed input about the zero point, its patches copied into rows of
    /// 148, 52 or 196 bytes for 3, 1 and 4 channels, the border at the zero point): its
    /// output equals, to f32 rounding, the sum of its dequantised codes times its
    /// dequantised weights plus the bias — so the zero point's share is taken off exactly —
    /// and stays within quantisation error of the f32 layer.
    #[test]
    fn signed_int8_stem_is_its_dequantised_sum() {
        assert!(
            int8::available() || !cfg!(target_arch = "x86_64"),
            "every x86-64 CPU this project targets has AVX2"
        );
        if !int8::available() {
            return;
        }
        let (cout, k, size) = (16, 7, 21);
        for cin in [3, 1, 4] {
            let weight: Vec<f32> = (0..cout * cin * k * k)
                .map(|i| ((i * 37 % 101) as f32) / 50.0 - 1.0)
                .collect();
            let bias: Vec<f32> = (0..cout).map(|o| o as f32 / 10.0 - 0.7).collect();
            let ones = vec![1.0f32; cout];
            let zeros = vec![0.0f32; cout];
            let mut conv = Conv::folded(
                &weight,
                [cout, cin, k],
                2,
                3,
                &ones,
                &bias,
                &zeros,
                &vec![1.0 - 1e-5; cout],
                1e-5,
                Kernel::Avx2Int8,
            );
            let f32_conv = conv.clone();
            let data: Vec<f32> = (0..size * size * cin)
                .map(|i| ((i * 53 % 97) as f32) / 21.0 - 2.1)
                .collect();
            let abs_max = data.iter().fold(0.0f32, |a, v| a.max(v.abs()));
            assert!(conv.quantize_signed(abs_max));
            // The patch rows: k·k·cin rounded up to whole groups of 4.
            assert_eq!(
                conv.int8.as_ref().map(|q| q.packed.k),
                Some((k * k * cin).next_multiple_of(4))
            );
            let x = Act {
                h: size,
                w: size,
                c: cin,
                data: data.clone(),
                data16: Vec::new(),
            };
            let mut y = Act::default();
            conv.forward(
                &x,
                None,
                false,
                Kernel::Avx2Int8,
                2,
                &mut Scratch::default(),
                &mut y,
            );
            let q = conv.int8.as_ref().unwrap();
            let sa = 1.0 / q.inv_scale;
            let ho = conv.out_size(size);
            assert_eq!((y.h, y.w, y.c), (ho, ho, cout));
            let code = |v: f32| {
                let mut c = [0u8];
                int8::quantize_into(&[v], q.inv_scale, int8::SIGNED_ZERO, &mut c);
                f64::from(i32::from(c[0]) - 64)
            };
            let mut f32_out = Act::default();
            f32_conv.forward(
                &x,
                None,
                false,
                Kernel::Avx2F32,
                1,
                &mut Scratch::default(),
                &mut f32_out,
            );
            let scale = f32_out.data.iter().fold(0.0f32, |a, v| a.max(v.abs()));
            for oy in 0..ho {
                for ox in 0..ho {
                    for (o, &b) in bias.iter().enumerate() {
                        let mut acc = f64::from(b);
                        for ky in 0..k {
                            for kx in 0..k {
                                let (iy, ix) =
                                    ((oy * 2 + ky) as isize - 3, (ox * 2 + kx) as isize - 3);
                                if iy < 0 || ix < 0 || iy >= size as isize || ix >= size as isize {
                                    continue;
                                }
                                for c in 0..cin {
                                    let v = data[(iy as usize * size + ix as usize) * cin + c];
                                    let w = q.packed.at((ky * k + kx) * cin + c, o);
                                    acc += code(v)
                                        * f64::from(sa)
                                        * f64::from(w)
                                        * f64::from(q.packed.scale[o]);
                                }
                            }
                        }
                        let at = (oy * ho + ox) * cout + o;
                        let got = y.data[at];
                        assert!(
                            (f64::from(got) - acc).abs() <= 1e-5 * f64::from(scale),
                            "cin {cin} ({oy},{ox},{o}): {got} vs {acc}"
                        );
                        let real = f32_out.data[at];
                        assert!(
                            (got - real).abs() <= 0.03 * scale,
                            "cin {cin}: int8 {got} vs f32 {real} (scale {scale})"
                        );
                    }
                }
            }
        }
    }

    /// The median of each probe case's timings (sorted in place).
    fn medians(samples: &mut [Vec<f64>]) -> Vec<f64> {
        samples
            .iter_mut()
            .map(|v| {
                v.sort_by(f64::total_cmp);
                v[v.len() / 2]
            })
            .collect()
    }

    /// A 3x3 convolution (`pad` 1) of `cin` → `cout` channels with fixed weights about 0,
    /// `scale` wide, and fixed biases; batch norm the identity.
    fn test_conv(cin: usize, cout: usize, stride: usize, scale: f32, kernel: Kernel) -> Conv {
        let weight: Vec<f32> = (0..cout * cin * 9)
            .map(|i| scale * (((i * 37 % 101) as f32) / 50.0 - 1.0))
            .collect();
        let ones = vec![1.0f32; cout];
        let bias: Vec<f32> = (0..cout).map(|o| scale * (o as f32 / 10.0 - 1.0)).collect();
        Conv::folded(
            &weight,
            [cout, cin, 3],
            stride,
            1,
            &ones,
            &bias,
            &bias,
            &ones,
            0.0,
            kernel,
        )
    }

    /// A `size × size × c` activation of fixed values: `input` in [-1, 1), else small
    /// integers (a residual).
    fn test_act(size: usize, c: usize, input: bool) -> Act {
        Act {
            h: size,
            w: size,
            c,
            data: (0..size * size * c)
                .map(|i| {
                    if input {
                        ((i * 53 % 97) as f32) / 48.0 - 1.0
                    } else {
                        (i % 7) as f32 - 3.0
                    }
                })
                .collect(),
            data16: Vec::new(),
        }
    }

    /// `conv` on `kernel` and `threads`, with `residual` and ReLU.
    fn run_conv(conv: &Conv, x: &Act, residual: &Act, kernel: Kernel, threads: usize) -> Act {
        let (mut out, mut scratch) = (Act::default(), Scratch::default());
        conv.forward(
            x,
            Some(residual),
            true,
            kernel,
            threads,
            &mut scratch,
            &mut out,
        );
        out
    }

    /// Channel counts that are no multiple of the SIMD lanes (the output then goes through
    /// the scratch C, its epilogue applied after), strides 1 and 2, with a residual: every
    /// SIMD kernel this CPU runs against the portable loops.
    #[test]
    fn simd_kernels_match_the_portable_loops_on_odd_shapes() {
        let (cin, cout, size) = (5, 20, 13);
        let x = test_act(size, cin, true);
        for stride in [1, 2] {
            let reference = test_conv(cin, cout, stride, 1.0, Kernel::F32);
            let residual = test_act(reference.out_size(size), cout, false);
            let want = run_conv(&reference, &x, &residual, Kernel::F32, 1);
            for kernel in [Kernel::Avx512F32, Kernel::Avx2F32] {
                if !kernel.is_available() {
                    eprintln!("{kernel} not on this CPU (tests/native.rs checks its refusal)");
                    continue;
                }
                let conv = test_conv(cin, cout, stride, 1.0, kernel);
                for threads in [1, 2] {
                    let got = run_conv(&conv, &x, &residual, kernel, threads);
                    assert_eq!((got.h, got.w, got.c), (want.h, want.w, want.c));
                    for (i, (g, w)) in got.data.iter().zip(&want.data).enumerate() {
                        assert!(
                            (g - w).abs() < 1e-4,
                            "{kernel} s{stride} t{threads} [{i}] {g} vs {w}"
                        );
                    }
                }
            }
        }
    }

    /// Winograd's F(2x2, 3x3) and F(4x4, 3x3), their filters read transformed and streamed
    /// (the same bits), against the direct convolution of the same kernel and the portable
    /// loops, with a residual and ReLU, on one and two threads: odd and even sizes (partial
    /// tiles at the bottom and right), channel counts on and off the SIMD lanes, 1x1 and 2x2
    /// outputs (one tile).
    #[test]
    fn winograd_matches_the_direct_convolution() {
        for (cin, cout, size, scale) in [
            (5, 20, 13, 1.0),
            (3, 8, 2, 1.0),
            (8, 16, 1, 1.0),
            (12, 40, 7, 1.0),
            (16, 24, 15, 0.5),
            (64, 64, 16, 0.1),
            (32, 72, 30, 0.1),
            // Weights that outweigh the output, split over two threads by output channels:
            // 13 panels of 8 on AVX2, odd size; and channels off the lanes (20 of 24 padded
            // columns: the last part stops at the 20th).
            (128, 104, 7, 0.05),
            (400, 20, 8, 0.02),
        ] {
            let (x, residual) = (test_act(size, cin, true), test_act(size, cout, false));
            let reference = test_conv(cin, cout, 1, scale, Kernel::F32);
            let want = run_conv(&reference, &x, &residual, Kernel::F32, 1);
            let magnitude = want.data.iter().fold(1.0f32, |m, v| m.max(v.abs()));
            for kernel in [Kernel::Avx512F32, Kernel::Avx2F32] {
                if !kernel.is_available() {
                    eprintln!("{kernel} not on this CPU (tests/native.rs checks its refusal)");
                    continue;
                }
                let forms = [Some(Form::F2), Some(Form::F4), None];
                let mut errors = [0.0f32; 3];
                for (form, error) in forms.into_iter().zip(&mut errors) {
                    // The filters read transformed, then transformed as they stream: the
                    // same operations, so the same bits.
                    let mut transformed: Vec<Vec<f32>> = Vec::new();
                    for streams in [false, true] {
                        let mut conv = test_conv(cin, cout, 1, scale, kernel);
                        conv.set_winograd_form(form, streams);
                        assert_eq!(conv.has_winograd(), form.is_some());
                        // Taken wherever it saves multiplies: by F2 all but 1x1 outputs, by
                        // F4 all from 3x3 on.
                        let min = match form {
                            Some(Form::F2) => 2,
                            _ => 3,
                        };
                        let taken = conv.winograd_at(size, size).is_some();
                        assert_eq!(taken, form.is_some() && size >= min, "{form:?} at {size}");
                        for threads in [1, 2] {
                            let got = run_conv(&conv, &x, &residual, kernel, threads);
                            assert_eq!((got.h, got.w, got.c), (size, size, cout));
                            for (i, (g, w)) in got.data.iter().zip(&want.data).enumerate() {
                                *error = error.max((g - w).abs() / magnitude);
                                assert!(
                                    (g - w).abs() <= 2e-6 * magnitude * (9 * cin) as f32,
                                    "{form:?} streams {streams} {kernel} {cin}->{cout} at \
                                     {size} t{threads} [{i}]: {g} vs {w}"
                                );
                            }
                            if streams {
                                assert!(
                                    got.data == transformed[threads - 1],
                                    "{form:?} {kernel} {cin}->{cout} at {size} t{threads}: \
                                     streamed filters differ from transformed ones"
                                );
                            } else {
                                transformed.push(got.data);
                            }
                        }
                    }
                }
                eprintln!(
                    "{kernel} {cin}->{cout} at {size}: largest error over the outputs' size \
                     F2 {:.1e}, F4 {:.1e}, direct {:.1e}",
                    errors[0], errors[1], errors[2]
                );
            }
        }
    }

    /// `cargo test --release -p infer --lib -- --ignored winograd_probe --nocapture`: each
    /// of ResNet-18's 3x3, stride-1 shapes at 240x240 by F(2x2, 3x3) and F(4x4, 3x3), their
    /// filters read transformed and streamed, and direct, on one and two threads, timed in
    /// turn over 30 rounds (medians), each call on the next of 8 copies of the layer so that
    /// its weights come from memory as in a frame (`PIH_PROBE_WARM=1`: the same copy, warm).
    /// No assertion: a measurement.
    #[test]
    #[ignore = "a timing probe, run by hand"]
    fn winograd_probe() {
        let kernel = Kernel::best();
        eprintln!("{kernel} on {}", crate::native::CpuInfo::detect());
        let forms = [
            (Some(Form::F2), false),
            (Some(Form::F4), false),
            (Some(Form::F2), true),
            (Some(Form::F4), true),
            (None, false),
        ];
        let names = ["F2", "F4", "F2 streamed", "F4 streamed", "direct"];
        // `PIH_PROBE_WARM=1`: the same copy every call, its weights warm in the caches.
        let copies = if std::env::var_os("PIH_PROBE_WARM").is_some() {
            1
        } else {
            8
        };
        for (c, size) in [(64, 60), (128, 30), (256, 15), (512, 8)] {
            let (x, residual) = (test_act(size, c, true), test_act(size, c, false));
            let layers: Vec<Vec<Conv>> = forms
                .iter()
                .map(|&(form, streams)| {
                    (0..8)
                        .map(|i| {
                            let mut conv = test_conv(c, c, 1, 0.05 + 0.001 * i as f32, kernel);
                            conv.set_winograd_form(form, streams);
                            conv
                        })
                        .collect()
                })
                .collect();
            let cases: Vec<(usize, usize)> = [1, 2]
                .into_iter()
                .flat_map(|t| (0..forms.len()).map(move |f| (f, t)))
                .collect();
            let mut ms = vec![Vec::new(); cases.len()];
            let (mut out, mut scratch) = (Act::default(), Scratch::default());
            for round in 0..31 {
                for (i, &(form, threads)) in cases.iter().enumerate() {
                    let conv = &layers[form][(round * cases.len() + i) % copies];
                    let t = std::time::Instant::now();
                    conv.forward(
                        &x,
                        Some(&residual),
                        true,
                        kernel,
                        threads,
                        &mut scratch,
                        &mut out,
                    );
                    if round > 0 {
                        ms[i].push(t.elapsed().as_secs_f64() * 1e3);
                    }
                }
            }
            let p50 = medians(&mut ms);
            let gflop = 2.0 * (size * size * 9 * c * c) as f64 / 1e9;
            let direct = forms.len() - 1;
            let row = |threads: usize| {
                names
                    .iter()
                    .enumerate()
                    .map(|(f, name)| format!("{name} {:.3}", p50[(threads - 1) * forms.len() + f]))
                    .collect::<Vec<_>>()
                    .join(", ")
            };
            eprintln!(
                "{size}x{size}x{c}: 1 thread {} ms (direct {:.0} GFLOP/s); 2 threads {}",
                row(1),
                gflop / p50[direct] * 1e3,
                row(2),
            );
        }
    }

    /// `cargo test --release -p infer --lib -- --ignored streamed_layer_probe --nocapture`:
    /// stage 4's 3x3 layer (8x8x512, F(2x2, 3x3)) on one thread, its filters streamed and read
    /// transformed in turn, 400 calls each on the same layer (weights warm, as far as 9.4 or
    /// 16.8 MB stay in the caches); p10 and p50. A single layer, so that `perf record` sees
    /// it alone. No assertion: a measurement.
    #[test]
    #[ignore = "a timing probe, run by hand"]
    fn streamed_layer_probe() {
        let kernel = Kernel::best();
        eprintln!("{kernel} on {}", crate::native::CpuInfo::detect());
        let (c, size) = (512, 8);
        let (x, residual) = (test_act(size, c, true), test_act(size, c, false));
        let mut layers = [true, false].map(|streams| {
            let mut conv = test_conv(c, c, 1, 0.05, kernel);
            conv.set_winograd_form(Some(Form::F2), streams);
            (streams, conv, Vec::new())
        });
        let (mut out, mut scratch) = (Act::default(), Scratch::default());
        for round in 0..401 {
            for (_, conv, ms) in &mut layers {
                let t = std::time::Instant::now();
                conv.forward(&x, Some(&residual), true, kernel, 1, &mut scratch, &mut out);
                if round > 0 {
                    ms.push(t.elapsed().as_secs_f64() * 1e3);
                }
            }
        }
        for (streams, _, ms) in &mut layers {
            ms.sort_by(f64::total_cmp);
            let name = if *streams {
                "streamed"
            } else {
                "read transformed"
            };
            eprintln!(
                "8x8x512 F2, filters {name}: p10 {:.3} ms, p50 {:.3} ms",
                ms[ms.len() / 10],
                ms[ms.len() / 2]
            );
        }
    }

    /// A convolution whose weights far outweigh its output (8x8 pixels, 128 → 128
    /// channels), as stage 4's do: on two threads its output channels are shared out, a run
    /// of whole panels each, by Winograd and direct alike; every value must equal the
    /// one-thread result bit for bit (each is the same sum in the same order) and the
    /// portable loops' within rounding.
    #[test]
    fn output_channels_split_over_threads_match_one_thread() {
        let (cin, cout, size) = (128, 128, 8);
        let (x, residual) = (test_act(size, cin, true), test_act(size, cout, false));
        let reference = test_conv(cin, cout, 1, 0.1, Kernel::F32);
        let want = run_conv(&reference, &x, &residual, Kernel::F32, 1);
        let (m, kdim) = (size * size, 9 * cin);
        assert!(
            kdim >= CHANNEL_SPLIT_DEPTH * m && reference.splits(m, kdim, false),
            "not a channel split"
        );
        for kernel in [Kernel::Avx512F32, Kernel::Avx2F32] {
            if !kernel.is_available() {
                eprintln!("{kernel} not on this CPU (tests/native.rs checks its refusal)");
                continue;
            }
            let mut winograd = test_conv(cin, cout, 1, 0.1, kernel);
            winograd.set_winograd_form(Some(Form::F2), false);
            let direct = test_conv(cin, cout, 1, 0.1, kernel);
            let mut streamed = winograd.clone();
            streamed.set_winograd_form(Some(Form::F2), true);
            assert!(winograd.winograd_at(size, size).is_some());
            for (name, conv) in [
                ("winograd", &winograd),
                ("winograd, filters streamed", &streamed),
                ("direct", &direct),
            ] {
                let one = run_conv(conv, &x, &residual, kernel, 1);
                let two = run_conv(conv, &x, &residual, kernel, 2);
                assert_eq!((two.h, two.w, two.c), (size, size, cout));
                assert_eq!(
                    one.data, two.data,
                    "{name} {kernel}: two threads differ from one"
                );
                for (i, (g, w)) in two.data.iter().zip(&want.data).enumerate() {
                    assert!((g - w).abs() < 1e-3, "{name} {kernel} [{i}] {g} vs {w}");
                }
            }
        }
    }

    /// `cargo test --release -p infer --lib -- --ignored wake_latency --nocapture`: how long
    /// rayon's pool takes to start a job after this thread has worked alone for a while (the
    /// serial gap between two split convolutions): median µs from the spawn to the job's
    /// start, by gap. No assertion: a measurement.
    #[test]
    #[ignore]
    fn wake_latency() {
        for gap_us in [0u64, 20, 100, 300, 1000, 3000] {
            let mut lat = Vec::new();
            for _ in 0..300 {
                let t = std::time::Instant::now();
                while t.elapsed() < std::time::Duration::from_micros(gap_us) {
                    std::hint::spin_loop();
                }
                let spawned = std::time::Instant::now();
                let started = std::sync::Mutex::new(None);
                rayon::in_place_scope(|s| {
                    s.spawn(|_| *started.lock().unwrap() = Some(spawned.elapsed()));
                });
                lat.push(started.into_inner().unwrap().unwrap().as_secs_f64() * 1e6);
            }
            lat.sort_by(f64::total_cmp);
            eprintln!(
                "gap {gap_us} us: wake p50 {:.1} us, p90 {:.1} us",
                lat[lat.len() / 2],
                lat[lat.len() * 9 / 10]
            );
        }
    }

    /// `cargo test --release -p infer --lib -- --ignored thread_start --nocapture`: what one
    /// hand-off of a job to a second thread costs, a thread started per call (as
    /// `std::thread::scope`) against rayon's persistent pool (as `Conv::forward`). No
    /// assertion: a measurement.
    #[test]
    #[ignore]
    fn thread_start_cost() {
        let calls: u32 = 2000;
        let mut v = [0u64; 2];
        let time = |v: &mut [u64; 2], pool: bool| {
            let t = std::time::Instant::now();
            for i in 0..calls {
                let (a, b) = v.split_at_mut(1);
                if pool {
                    rayon::in_place_scope(|s| {
                        s.spawn(|_| a[0] += u64::from(i));
                        b[0] += u64::from(i);
                    });
                } else {
                    std::thread::scope(|s| {
                        s.spawn(|| a[0] += u64::from(i));
                        b[0] += u64::from(i);
                    });
                }
            }
            t.elapsed().as_secs_f64() * 1e6 / f64::from(calls)
        };
        let (spawned, pooled) = (time(&mut v, false), time(&mut v, true));
        eprintln!("a thread per call: {spawned:.1} us, rayon's pool: {pooled:.1} us ({v:?})");
    }
}
