//! The native engine against the training-time Burn model, every variant, both head
//! layouts and both objectives, with batch-norm statistics far from their initial values so
//! that folding is exercised.
#![allow(clippy::unwrap_used, clippy::expect_used)]

use burn::module::{Module, ModuleMapper, Param};
use burn::prelude::*;
use burn::tensor::Distribution;
use infer::native::{Calibration, Kernel, NativeError, NativeModel};
use model::{HeadLayout, ModelConfig, Objective, PihModel, Prediction, Variant};

/// Replaces every 1-D float (batch-norm γ, β, running mean and variance; biases) with
/// values in [0.5, 1.5].
struct Jitter;

impl ModuleMapper for Jitter {
    fn map_float<const D: usize>(&mut self, p: Param<Tensor<D>>) -> Param<Tensor<D>> {
        if D != 1 {
            return p;
        }
        p.map(|t| {
            let device = t.device();
            Tensor::random(t.dims(), Distribution::Uniform(0.5, 1.5), &device)
        })
    }
}

/// Tiny test models: a quarter of ResNet-18's width, 32x32 inputs.
const TINY: (f32, usize) = (0.25, 32);

/// The paper's shape: full-width ResNet-18, 240x240.
const FULL: (f32, usize) = (1.0, 240);

fn model(variant: Variant, heads: HeadLayout, objective: Objective) -> PihModel {
    model_at(TINY, variant, heads, objective)
}

fn model_at(
    (width, size): (f32, usize),
    variant: Variant,
    heads: HeadLayout,
    objective: Objective,
) -> PihModel {
    let device = Device::flex();
    device.seed(7);
    let config = ModelConfig::new(variant)
        .with_width(width)
        .with_input_size(size)
        .with_heads(heads)
        .with_objective(objective);
    PihModel::new(&config, &device).unwrap().map(&mut Jitter)
}

fn input(seed: usize) -> Vec<f32> {
    input_at(32, seed)
}

fn input_at(size: usize, seed: usize) -> Vec<f32> {
    (0..4 * size * size)
        .map(|i| (((i * 7919 + seed * 104_729) % 1000) as f32 / 500.0) - 1.0)
        .collect()
}

/// Burn's outputs for one input, flattened: angle then radius.
fn burn_outputs(model: &PihModel, x: &[f32]) -> (Vec<f32>, Vec<f32>) {
    let size = model.config().input_size;
    let t = Tensor::<4>::from_data(
        TensorData::new(x.to_vec(), [1, 4, size, size]),
        &Device::flex(),
    );
    let read = |t: Tensor<2>| t.into_data().try_to_vec::<f32>().unwrap();
    match model.forward(t).unwrap() {
        Prediction::Bins {
            angle_log_probs,
            radius_log_probs,
        } => (read(angle_log_probs), read(radius_log_probs)),
        Prediction::Values {
            angle_cos_sin,
            radius_norm,
        } => (read(angle_cos_sin), read(radius_norm)),
    }
}

fn max_abs_diff(a: &[f32], b: &[f32]) -> f32 {
    assert_eq!(a.len(), b.len());
    a.iter()
        .zip(b)
        .map(|(x, y)| (x - y).abs())
        .fold(0.0, f32::max)
}

/// Checks that an unavailable kernel is refused and never picked; false when `kernel`
/// runs here (the caller then compares it).
fn refused_here(kernel: Kernel) -> bool {
    if kernel.is_available() {
        return false;
    }
    {
        // This CPU lacks the kernel: check the fallback instead of passing silently — the
        // engine refuses the kernel with a typed error and auto-selection never picks it.
        eprintln!(
            "{} not available on this CPU: checking the refusal and the fallback",
            kernel.name()
        );
        let m = model(Variant::Rgb, HeadLayout::Shared, Objective::Classification);
        match NativeModel::new(&m, kernel) {
            Err(NativeError::KernelUnavailable(name)) => assert_eq!(name, kernel.name()),
            Err(other) => panic!("wrong error for an unavailable kernel: {other}"),
            Ok(_) => panic!("{} built on a CPU without it", kernel.name()),
        }
        assert_ne!(Kernel::best(), kernel);
        assert_ne!(infer::Engine::auto(), infer::Engine::Native(kernel));
    }
    true
}

fn compare(kernel: Kernel, tolerance: f32) {
    if refused_here(kernel) {
        return;
    }
    let cases = [
        (Variant::Rgb, HeadLayout::Shared, Objective::Classification),
        (
            Variant::Depth,
            HeadLayout::Shared,
            Objective::Classification,
        ),
        (
            Variant::Early,
            HeadLayout::Shared,
            Objective::Classification,
        ),
        (Variant::Late, HeadLayout::Shared, Objective::Classification),
        (
            Variant::Parallel,
            HeadLayout::Shared,
            Objective::Classification,
        ),
        (
            Variant::Late,
            HeadLayout::Separate,
            Objective::Classification,
        ),
        (Variant::Rgb, HeadLayout::Shared, Objective::Regression),
        (Variant::Parallel, HeadLayout::Shared, Objective::Regression),
    ];
    for (variant, heads, objective) in cases {
        let m = model(variant, heads, objective);
        let mut native = NativeModel::new(&m, kernel).unwrap();
        for seed in 0..2 {
            let x = input(seed);
            let (angle, radius) = burn_outputs(&m, &x);
            let out = native.forward(&x).unwrap();
            let (da, dr) = (
                max_abs_diff(&out.angle, &angle),
                max_abs_diff(&out.radius, &radius),
            );
            eprintln!(
                "{} {variant:?} {heads:?} {objective:?}: max |Δ| angle {da:.2e}, radius {dr:.2e}",
                kernel.name()
            );
            assert!(
                da <= tolerance && dr <= tolerance,
                "{variant:?} {heads:?} {objective:?} on {}: angle {da}, radius {dr} > {tolerance}",
                kernel.name()
            );
        }
    }
}

#[test]
fn f32_kernel_matches_burn_to_float_rounding() {
    // Folding and reordering sums: differences of float rounding only.
    compare(Kernel::F32, 2e-4);
}

#[test]
fn avx512_f32_kernel_matches_burn_to_float_rounding() {
    compare(Kernel::Avx512F32, 2e-4);
}

#[test]
fn avx2_f32_kernel_matches_burn_to_float_rounding() {
    compare(Kernel::Avx2F32, 2e-4);
}

/// Largest |value| of the reference outputs, for the relative tolerance at full width.
fn scale(a: &[f32], b: &[f32]) -> f32 {
    a.iter().chain(b).fold(1.0f32, |m, v| m.max(v.abs()))
}

/// Every kernel this CPU runs against Burn on every variant at the paper's shape (full
/// width, 240x240), one input each: what the tiny models cannot show (channel counts past
/// the micro-kernels' blocks, 120x120 activations split over threads, K up to 4,608).
/// Tolerance relative to the outputs' magnitude: 1e-4 for the f32 kernels (float rounding
/// over sums of up to 4,608 terms), 5e-2 for AMX bf16. Kernels this CPU lacks are checked to
/// be refused and never picked (not skipped).
#[test]
fn every_kernel_matches_burn_at_full_width_and_240() {
    let kernels: Vec<Kernel> = Kernel::ALL
        .into_iter()
        .filter(|&k| !refused_here(k))
        .collect();
    eprintln!("kernels run here: {kernels:?}");
    assert!(kernels.contains(&Kernel::F32));
    let x = input_at(FULL.1, 3);
    for variant in Variant::ALL {
        let m = model_at(FULL, variant, HeadLayout::Shared, Objective::Classification);
        let (angle, radius) = burn_outputs(&m, &x);
        let s = scale(&angle, &radius);
        for &kernel in &kernels {
            let tolerance = kernel.tested_tolerance();
            // The SIMD f32 kernels run their 3x3, stride-1 convolutions by Winograd's
            // F(4x4, 3x3) or F(2x2, 3x3) unless told not to: both ways are checked.
            let simd = matches!(kernel, Kernel::Avx512F32 | Kernel::Avx2F32);
            for winograd in if simd {
                &[true, false][..]
            } else {
                &[false][..]
            } {
                let mut native = NativeModel::new(&m, kernel).unwrap();
                if simd {
                    native = native.with_winograd(*winograd);
                    // Per backbone: the 3x3, stride-1 convolutions, all but each stage's
                    // first of stages 2-4 (stride 2): 4 + 3 · 3.
                    let backbones = if matches!(variant, Variant::Late | Variant::Parallel) {
                        2
                    } else {
                        1
                    };
                    let expected = if *winograd { 13 * backbones } else { 0 };
                    assert_eq!(native.winograd_convs(), expected, "{variant:?}");
                    native = native.with_profile(true);
                }
                let out = native.forward(&x).unwrap();
                if simd {
                    // Stages 3 and 4 (16 tiles each) stream their filters, 3 layers each; the
                    // stages before them read theirs transformed.
                    let what: Vec<String> = native.profile().into_iter().map(|l| l.what).collect();
                    let count = |s: &str| what.iter().filter(|w| w.ends_with(s)).count();
                    let backbones = what.iter().filter(|w| w.ends_with("NHWC")).count();
                    let expected = |n: usize| if *winograd { n * backbones } else { 0 };
                    let direct = 20 * backbones - expected(13);
                    assert_eq!(
                        (
                            count("F(4x4,3x3)"),
                            count("F(4x4,3x3), filters streamed"),
                            count("F(2x2,3x3), filters streamed"),
                            count("direct"),
                        ),
                        (expected(7), expected(3), expected(3), direct),
                        "{variant:?}: {what:#?}"
                    );
                }
                let d = max_abs_diff(&out.angle, &angle).max(max_abs_diff(&out.radius, &radius));
                let form = if *winograd { " (Winograd)" } else { "" };
                eprintln!(
                    "{}{form} {variant:?} full width 240: max |Δ| {d:.2e}, outputs up to {s:.1}",
                    kernel.name()
                );
                assert!(
                    d <= tolerance * s,
                    "{variant:?} on {}{form}: {d} > {tolerance} x {s}",
                    kernel.name()
                );
            }
        }
    }
}

#[test]
fn conv_flops_of_resnet18_at_240() {
    // Counted by hand, layer by layer (2 × output pixels × k² × cin × cout): stem 7x7/2 to
    // 120x120, pool to 60x60, then per stage two basic blocks (and a 1x1/2 downsample).
    fn resnet18(cin: u64) -> u64 {
        let mut macs = 120 * 120 * 49 * cin * 64;
        let (mut h, mut c) = (60u64, 64u64);
        for (cout, stride) in [(64u64, 1u64), (128, 2), (256, 2), (512, 2)] {
            for block in 0..2 {
                let s = if block == 0 { stride } else { 1 };
                let ho = (h + 2 - 3) / s + 1;
                macs += ho * ho * 9 * c * cout + ho * ho * 9 * cout * cout;
                if s != 1 || c != cout {
                    macs += ho * ho * c * cout;
                }
                (h, c) = (ho, cout);
            }
        }
        2 * macs
    }
    assert_eq!(resnet18(3), 4_293_812_224);
    for (variant, expected) in [
        (Variant::Rgb, resnet18(3)),
        (Variant::Depth, resnet18(1)),
        (Variant::Early, resnet18(4)),
        (Variant::Late, resnet18(3) + resnet18(1)),
        (Variant::Parallel, resnet18(3) + resnet18(1)),
    ] {
        let m = model_at(FULL, variant, HeadLayout::Shared, Objective::Classification);
        let native = NativeModel::new(&m, Kernel::F32).unwrap();
        assert_eq!(native.conv_flops(), expected, "{variant:?}");
    }
}

#[test]
fn kernel_names_round_trip_and_best_follows_the_cpus_features() {
    for k in Kernel::ALL {
        assert_eq!(k.name().parse::<Kernel>().unwrap(), k);
    }
    // The kernels' own feature checks agree with the CPU description the benches print.
    let cpu = infer::native::CpuInfo::detect();
    assert_eq!(
        cpu.has("avx512f"),
        Kernel::Avx512F32.is_available(),
        "{cpu}"
    );
    assert_eq!(
        cpu.has("avx2") && cpu.has("fma"),
        Kernel::Avx2F32.is_available(),
        "{cpu}"
    );
    if !cpu.has("amx_tile") {
        assert!(!Kernel::AmxBf16.is_available(), "{cpu}");
    }
    let err = "avx1".parse::<Kernel>().unwrap_err().to_string();
    assert!(err.contains("avx1") && err.contains("avx2-f32"), "{err}");
    // Without PIH_KERNEL (CI does not set it for this binary), the preference the latency
    // bench measured (AMX, then AVX-512, then AVX2, then the portable loops), derived here
    // from the CPU's flags, not from `Kernel::ALL`'s order: AMX where the OS grants it (and
    // `PIH_NO_AMX` does not refuse it).
    if std::env::var_os(infer::native::KERNEL_ENV).is_none() {
        let expected = if cpu.has("amx_tile") && Kernel::AmxBf16.is_available() {
            Kernel::AmxBf16
        } else if cpu.has("avx512f") {
            Kernel::Avx512F32
        } else if cpu.has("avx2") && cpu.has("fma") {
            Kernel::Avx2F32
        } else {
            Kernel::F32
        };
        eprintln!("{cpu}: best kernel {:?}", Kernel::best());
        assert_eq!(Kernel::best(), expected, "{cpu}");
        let engine = match expected {
            Kernel::F32 => infer::Engine::Burn(model::Backend::Flex),
            k => infer::Engine::Native(k),
        };
        assert_eq!(infer::Engine::auto(), engine);
    }
}

#[test]
fn amx_bf16_kernel_matches_burn_within_bf16_tolerance() {
    // bf16 keeps 8 bits of mantissa: ~0.4 % relative error per input, accumulated in f32
    // over 20 layers. Stated tolerance on log-probabilities and values: 0.05.
    compare(Kernel::AmxBf16, Kernel::AmxBf16.tested_tolerance());
}

#[test]
fn wrong_input_length_is_a_typed_error() {
    let m = model(Variant::Rgb, HeadLayout::Shared, Objective::Classification);
    let mut native = NativeModel::new(&m, Kernel::F32).unwrap();
    let err = native.forward(&[0.0; 10]).unwrap_err().to_string();
    assert!(err.contains("expected 4096"), "{err}");
}

/// The int8 model of `m`, calibrated on inputs of seeds 100.. (not those compared).
fn int8_model(m: &PihModel, size: usize) -> NativeModel {
    let inputs: Vec<Vec<f32>> = (100..104).map(|seed| input_at(size, seed)).collect();
    let calibration = NativeModel::calibrate(m, inputs.iter().map(Vec::as_slice)).unwrap();
    NativeModel::quantized(m, &calibration).unwrap()
}

/// int8 on AVX2 against Burn on every variant (tiny) and on `rgb` and `late` at full width
/// and 240x240: every convolution quantised (the stem about a zero point), outputs within 4 % of their
/// magnitude (7-bit activations and 8-bit weights over 20 layers; measured 0.7-1.2 % tiny,
/// 1.0-2.1 % at full width with the stem in f32; 0.5-1.7 % and 0.6-1.1 % with it quantised).
/// On a CPU without AVX2 the kernel is checked to be refused
/// instead.
#[test]
fn avx2_int8_kernel_matches_burn_within_quantisation_tolerance() {
    let kernel = Kernel::Avx2Int8;
    if !kernel.is_available() {
        let m = model(Variant::Rgb, HeadLayout::Shared, Objective::Classification);
        let calibration = NativeModel::calibrate(&m, [input(0).as_slice()]).unwrap();
        assert!(matches!(
            NativeModel::quantized(&m, &calibration),
            Err(NativeError::KernelUnavailable("avx2-int8"))
        ));
        return;
    }
    let tiny = Variant::ALL.map(|v| (TINY, v));
    for (shape, variant) in tiny
        .into_iter()
        .chain([(FULL, Variant::Rgb), (FULL, Variant::Late)])
    {
        let m = model_at(
            shape,
            variant,
            HeadLayout::Shared,
            Objective::Classification,
        );
        let mut native = int8_model(&m, shape.1);
        let backbones = match variant {
            Variant::Late | Variant::Parallel => 2,
            _ => 1,
        };
        // 20 convolutions a backbone, the stem included; none keeps its f32 Winograd form.
        assert_eq!(native.quantized_convs(), 20 * backbones, "{variant:?}");
        assert_eq!(native.winograd_convs(), 0, "{variant:?}");
        for seed in 0..2 {
            let x = input_at(shape.1, seed);
            let (angle, radius) = burn_outputs(&m, &x);
            let s = scale(&angle, &radius);
            let out = native.forward(&x).unwrap();
            let d = max_abs_diff(&out.angle, &angle).max(max_abs_diff(&out.radius, &radius));
            eprintln!(
                "avx2-int8 {variant:?} {}x{}: max |Δ| {d:.2e} = {:.2} % of {s:.1}",
                shape.1,
                shape.1,
                100.0 * d / s
            );
            let tolerance = Kernel::Avx2Int8.tested_tolerance();
            assert!(
                d <= tolerance * s,
                "{variant:?} at {}: {d} > {tolerance} x {s}",
                shape.1
            );
        }
    }
}

#[test]
fn int8_needs_a_calibration_of_its_own_model() {
    let rgb = model(Variant::Rgb, HeadLayout::Shared, Objective::Classification);
    assert!(matches!(
        NativeModel::new(&rgb, Kernel::Avx2Int8),
        Err(NativeError::NeedsCalibration("avx2-int8"))
    ));
    let none: [&[f32]; 0] = [];
    let err = NativeModel::calibrate(&rgb, none).unwrap_err().to_string();
    assert!(err.contains("no calibration frames"), "{err}");
    let calibration = NativeModel::calibrate(&rgb, [input(0).as_slice()]).unwrap();
    assert_eq!(calibration.frames, 1);
    // Every convolution has a range, none negative (the stem's is measured too), and an
    // absolute range at least as large.
    assert_eq!(calibration.input_max.len(), 20);
    assert!(calibration.input_max.values().all(|&v| v >= 0.0));
    assert_eq!(
        calibration.input_abs_max.keys().collect::<Vec<_>>(),
        calibration.input_max.keys().collect::<Vec<_>>()
    );
    assert!(
        calibration
            .input_abs_max
            .iter()
            .all(|(name, &abs)| abs >= calibration.input_max[name])
    );
    // The stem's input is signed: its absolute range is larger than its largest value.
    assert!(calibration.input_abs_max["net.conv1"] > calibration.input_max["net.conv1"]);
    if Kernel::Avx2Int8.is_available() {
        // A calibration written before absolute ranges were recorded leaves the stem in
        // f32 and quantises the rest.
        let old = Calibration {
            input_abs_max: Default::default(),
            ..calibration.clone()
        };
        let native = NativeModel::quantized(&rgb, &old).unwrap();
        assert_eq!(native.quantized_convs(), 19);
        let json = serde_json::to_string(&old)
            .unwrap()
            .replace(",\"input_abs_max\":{}", "");
        assert!(!json.contains("input_abs_max"), "{json}");
        let back: Calibration = serde_json::from_str(&json).unwrap();
        assert_eq!(back, old);
    }
    assert!(
        calibration
            .input_max
            .contains_key("net.layer2.0.downsample")
    );
    if Kernel::Avx2Int8.is_available() {
        let late = model(Variant::Late, HeadLayout::Shared, Objective::Classification);
        let err = NativeModel::quantized(&late, &calibration)
            .unwrap_err()
            .to_string();
        assert!(err.contains("no input range for net.rgb."), "{err}");
    }
    // The kernel is opt-in: named, never picked.
    assert_eq!("avx2-int8".parse::<Kernel>().unwrap(), Kernel::Avx2Int8);
    assert_ne!(Kernel::best(), Kernel::Avx2Int8);
}

/// The variant a timing probe measures: `PIH_PROBE_VARIANT` (default `rgb`).
fn probe_variant() -> Variant {
    match std::env::var("PIH_PROBE_VARIANT") {
        Ok(name) => *Variant::ALL
            .iter()
            .find(|v| v.name() == name)
            .unwrap_or_else(|| {
                panic!("PIH_PROBE_VARIANT={name}: rgb, depth, early, late or parallel")
            }),
        Err(_) => Variant::Rgb,
    }
}

/// Timing probe, run by hand (`cargo test --release --workspace --exclude recording --features
/// model/wgpu,model/ndarray --test native -- --ignored threads_probe --nocapture
/// --test-threads=1`): `rgb` at full width and 240x240, network only, on 1 and 2 threads for
/// the AVX2 f32 kernel with and without Winograd and the int8 kernel with its stem in int8
/// and in f32; the eight are timed in turn,
/// 40 rounds, so that a noisy
/// machine's drift reaches each alike; medians. `PIH_PROBE_VARIANT=late` (or another
/// variant) times that network instead of `rgb`.
#[test]
#[ignore = "a timing probe, run by hand"]
fn threads_probe() {
    let variant = probe_variant();
    println!("{variant:?}");
    let m = model_at(FULL, variant, HeadLayout::Shared, Objective::Classification);
    let x = input_at(240, 1);
    let mut cases: Vec<(String, NativeModel, Vec<f64>)> = Vec::new();
    // `PIH_PROBE_KERNEL=avx2-int8` times one kernel alone (e.g. under `perf record`).
    let only = std::env::var("PIH_PROBE_KERNEL").ok();
    // The f32 kernel with its 3x3 convolutions all direct (no Winograd), and int8 with its
    // stem left in f32 (a calibration without absolute ranges), beside the defaults: what
    // Winograd and quantising the stem buy, in the same rounds.
    for (kernel, form) in [
        (Kernel::Avx2F32, ""),
        (Kernel::Avx2F32, " (direct)"),
        (Kernel::Avx2Int8, ""),
        (Kernel::Avx2Int8, " (f32 stem)"),
    ] {
        if only.as_deref().is_some_and(|name| name != kernel.name()) {
            continue;
        }
        assert!(kernel.is_available(), "the probe needs {}", kernel.name());
        for threads in [1, 2] {
            let native = match (kernel, form) {
                (Kernel::Avx2Int8, "") => int8_model(&m, 240),
                (Kernel::Avx2Int8, _) => {
                    let inputs: Vec<Vec<f32>> = (100..104).map(|s| input_at(240, s)).collect();
                    let mut c =
                        NativeModel::calibrate(&m, inputs.iter().map(Vec::as_slice)).unwrap();
                    c.input_abs_max.clear();
                    NativeModel::quantized(&m, &c).unwrap()
                }
                (_, "") => NativeModel::new(&m, kernel).unwrap(),
                _ => NativeModel::new(&m, kernel).unwrap().with_winograd(false),
            };
            let name = format!("{}{form} on {threads} thread(s)", kernel.name());
            cases.push((name, native.with_threads(threads), Vec::new()));
        }
    }
    for round in 0..41 {
        for (_, native, ms) in &mut cases {
            let start = std::time::Instant::now();
            native.forward(&x).unwrap();
            if round > 0 {
                ms.push(start.elapsed().as_secs_f64() * 1e3);
            }
        }
    }
    let mut p50 = Vec::new();
    for (name, _, ms) in &mut cases {
        ms.sort_by(f64::total_cmp);
        p50.push(ms[ms.len() / 2]);
        println!(
            "{name}: p50 {:.1} ms (p10 {:.1})",
            ms[ms.len() / 2],
            ms[ms.len() / 10]
        );
    }
    for (pair, names) in p50.chunks(2).zip(cases.chunks(2)) {
        let kernel = names[0].0.split(" on ").next().unwrap_or_default();
        println!("{kernel}: 2 threads over 1: {:.2}x", pair[0] / pair[1]);
    }
    let by_name = |name: &str| cases.iter().position(|(n, _, _)| n == name).map(|i| p50[i]);
    for threads in [1, 2] {
        let at = |form: &str, kernel: Kernel| {
            by_name(&format!("{}{form} on {threads} thread(s)", kernel.name()))
        };
        if let (Some(fast), Some(direct)) =
            (at("", Kernel::Avx2F32), at(" (direct)", Kernel::Avx2F32))
        {
            println!(
                "f32 direct over Winograd on {threads} thread(s): {:.2}x",
                direct / fast
            );
        }
        if let (Some(int8), Some(stem)) = (
            at("", Kernel::Avx2Int8),
            at(" (f32 stem)", Kernel::Avx2Int8),
        ) {
            println!(
                "int8 stem over f32 stem on {threads} thread(s): {:.2}x",
                int8 / stem
            );
        }
    }
}

/// Two threads give the same bits as one on every variant and head layout (single streams
/// split rows or output channels; `late`, `parallel` and separate heads run two networks side
/// by side, each splitting its own convolutions, parts taken by either thread).
#[test]
fn two_threads_give_the_bits_of_one() {
    let x = input(5);
    for kernel in [Kernel::F32, Kernel::best()] {
        for variant in Variant::ALL {
            for heads in [HeadLayout::Shared, HeadLayout::Separate] {
                let m = model(variant, heads, Objective::Classification);
                let mut one = NativeModel::new(&m, kernel).unwrap().with_threads(1);
                let mut two = NativeModel::new(&m, kernel).unwrap().with_threads(2);
                for _ in 0..3 {
                    assert_eq!(
                        one.forward(&x).unwrap(),
                        two.forward(&x).unwrap(),
                        "{kernel} {variant:?} {heads:?}"
                    );
                }
            }
        }
    }
}

#[test]
fn profile_times_every_step_of_each_backbone() {
    let late = model(Variant::Late, HeadLayout::Shared, Objective::Classification);
    let x = input(3);
    let mut plain = NativeModel::new(&late, Kernel::F32).unwrap();
    plain.forward(&x).unwrap();
    assert!(plain.profile().is_empty(), "off unless asked for");
    for kernel in [Kernel::F32, Kernel::best()] {
        let mut native = NativeModel::new(&late, kernel)
            .unwrap()
            .with_threads(1)
            .with_profile(true);
        let start = std::time::Instant::now();
        let out = native.forward(&x).unwrap();
        let elapsed = start.elapsed();
        // Profiling changes nothing in the outputs.
        let reference = NativeModel::new(&late, kernel)
            .unwrap()
            .forward(&x)
            .unwrap();
        assert_eq!(out, reference, "{kernel}");
        let profile = native.profile();
        // Per backbone: the input copy, the stem, the pool, 16 block convolutions and 3
        // downsamples, the global pool.
        assert_eq!(profile.len(), 2 * 23, "{kernel}: {profile:#?}");
        for (half, stream) in profile.chunks(23).zip(["rgb", "depth"]) {
            let names: Vec<&str> = half.iter().map(|l| l.name.as_str()).collect();
            let prefix = format!("net.{stream}.");
            assert!(names.iter().all(|n| n.starts_with(&prefix)), "{names:?}");
            let tail = |i: usize| &names[i][prefix.len()..];
            assert_eq!(
                (tail(0), tail(1), tail(2), tail(3), tail(22)),
                ("input", "conv1", "maxpool", "layer1.0.conv1", "avgpool")
            );
            assert!(names.contains(&format!("{prefix}layer4.0.downsample").as_str()));
        }
        let what = |name: &str| &profile.iter().find(|l| l.name == name).unwrap().what;
        assert_eq!(
            what("net.rgb.conv1"),
            &format!(
                "7x7/2 3->16 at 16x16, {}",
                match kernel {
                    Kernel::F32 => "portable",
                    Kernel::AmxBf16 => "amx bf16",
                    _ => "direct",
                }
            )
        );
        let stage1 = what("net.rgb.layer1.0.conv1");
        assert!(stage1.starts_with("3x3/1 16->16 at 8x8, "), "{stage1}");
        let expected = match kernel {
            Kernel::F32 => "portable",
            Kernel::AmxBf16 => "amx bf16",
            // 16 output channels for 2 x 2 tiles: the filters stream.
            _ => "winograd F(4x4,3x3), filters streamed",
        };
        assert!(stage1.ends_with(expected), "{kernel}: {stage1}");
        // On one thread the steps follow each other: their times add up to no more than
        // the frame's.
        let total: std::time::Duration = profile.iter().map(|l| l.time).sum();
        assert!(total <= elapsed, "{total:?} > {elapsed:?}");
        assert!(profile.iter().any(|l| !l.time.is_zero()));
    }
}

/// Per-step timing probe, run by hand (`cargo test --release --workspace --exclude recording --features
/// model/wgpu,model/ndarray --test native -- --ignored layers_probe --nocapture
/// --test-threads=1`): the full-width network at 240x240 with the best kernel on two
/// threads (`PIH_PROBE_VARIANT`, `PIH_PROBE_KERNEL`, `PIH_PROBE_THREADS` choose others), 30
/// frames after a warm-up; each step's p50, and the frame's.
#[test]
#[ignore = "a timing probe, run by hand"]
fn layers_probe() {
    let env = |name: &str| std::env::var(name).ok();
    let variant = probe_variant();
    let kernel: Kernel = env("PIH_PROBE_KERNEL").map_or(Kernel::best(), |k| k.parse().unwrap());
    let threads: usize = env("PIH_PROBE_THREADS").map_or(2, |t| t.parse().unwrap());
    let m = model_at(FULL, variant, HeadLayout::Shared, Objective::Classification);
    let mut native = match kernel {
        Kernel::Avx2Int8 => int8_model(&m, 240),
        _ => NativeModel::new(&m, kernel).unwrap(),
    }
    .with_threads(threads)
    .with_profile(true);
    let x = input_at(240, 1);
    let (mut frames, mut steps) = (Vec::new(), Vec::<Vec<f64>>::new());
    for round in 0..31 {
        let start = std::time::Instant::now();
        native.forward(&x).unwrap();
        let ms = start.elapsed().as_secs_f64() * 1e3;
        let profile = native.profile();
        if round == 0 {
            steps = vec![Vec::new(); profile.len()];
            continue;
        }
        frames.push(ms);
        for (s, l) in steps.iter_mut().zip(&profile) {
            s.push(l.time.as_secs_f64() * 1e3);
        }
    }
    let p50 = |v: &mut Vec<f64>| {
        v.sort_by(f64::total_cmp);
        v[v.len() / 2]
    };
    println!(
        "{variant:?}, {kernel}, {threads} thread(s): frame p50 {:.2} ms",
        p50(&mut frames)
    );
    let mut sum = 0.0;
    for (l, s) in native.profile().iter().zip(&mut steps) {
        let t = p50(s);
        sum += t;
        println!("{:>8.3} ms  {:<28} {}", t, l.name, l.what);
    }
    println!("sum of the steps' p50: {sum:.2} ms");
}
