#![allow(clippy::unwrap_used, clippy::expect_used)]
//! Importing a torchvision ResNet-18 state dict, checked against a forward pass computed
//! independently here (naive convolutions in plain Rust, batch norm in eval mode).

mod common;

use std::collections::HashMap;
use std::path::Path;

use burn::module::Module;
use burn::prelude::*;
use common::Rng;
use model::{ModelConfig, ModelError, Network, PihModel, Variant};
use safetensors::{Dtype, tensor::TensorView};

/// A torchvision-layout state dict: name → (shape, values).
type StateDict = Vec<(String, Vec<usize>, Vec<f32>)>;

fn torchvision_state_dict(seed: u64) -> StateDict {
    let mut rng = Rng(seed);
    let mut dict = StateDict::new();
    let mut conv = |dict: &mut StateDict, name: &str, out: usize, inp: usize, k: usize| {
        let bound = (6.0 / (inp * k * k) as f32).sqrt();
        let values = rng.vec(out * inp * k * k, -bound, bound);
        dict.push((format!("{name}.weight"), vec![out, inp, k, k], values));
    };
    let mut bn_rng = Rng(seed ^ 0xB0B0);
    let mut bn = |dict: &mut StateDict, name: &str, c: usize| {
        dict.push((format!("{name}.weight"), vec![c], bn_rng.vec(c, 0.5, 1.5)));
        dict.push((format!("{name}.bias"), vec![c], bn_rng.vec(c, -0.1, 0.1)));
        dict.push((
            format!("{name}.running_mean"),
            vec![c],
            bn_rng.vec(c, -0.1, 0.1),
        ));
        dict.push((
            format!("{name}.running_var"),
            vec![c],
            bn_rng.vec(c, 0.5, 1.5),
        ));
    };
    conv(&mut dict, "conv1", 64, 3, 7);
    bn(&mut dict, "bn1", 64);
    let widths = [64, 128, 256, 512];
    let mut channels_in = 64;
    for (stage, &width) in widths.iter().enumerate() {
        for block in 0..2 {
            let prefix = format!("layer{}.{block}", stage + 1);
            let inp = if block == 0 { channels_in } else { width };
            conv(&mut dict, &format!("{prefix}.conv1"), width, inp, 3);
            bn(&mut dict, &format!("{prefix}.bn1"), width);
            conv(&mut dict, &format!("{prefix}.conv2"), width, width, 3);
            bn(&mut dict, &format!("{prefix}.bn2"), width);
            if block == 0 && stage > 0 {
                conv(&mut dict, &format!("{prefix}.downsample.0"), width, inp, 1);
                bn(&mut dict, &format!("{prefix}.downsample.1"), width);
            }
        }
        channels_in = width;
    }
    let mut fc_rng = Rng(seed ^ 0xFC);
    dict.push((
        "fc.weight".into(),
        vec![1000, 512],
        fc_rng.vec(512_000, -0.04, 0.04),
    ));
    dict.push(("fc.bias".into(), vec![1000], fc_rng.vec(1000, -0.04, 0.04)));
    dict
}

fn write_safetensors(dict: &StateDict, path: &Path) {
    let bytes: Vec<(String, Vec<usize>, Vec<u8>)> = dict
        .iter()
        .map(|(name, shape, values)| {
            let raw = values.iter().flat_map(|v| v.to_le_bytes()).collect();
            (name.clone(), shape.clone(), raw)
        })
        .collect();
    // torchvision also stores an int64 `num_batches_tracked` per batch norm; include them.
    let tracked: Vec<(String, Vec<u8>)> = dict
        .iter()
        .filter_map(|(name, _, _)| name.strip_suffix(".running_mean"))
        .map(|bn| {
            (
                format!("{bn}.num_batches_tracked"),
                7i64.to_le_bytes().to_vec(),
            )
        })
        .collect();
    let mut views: Vec<(String, TensorView<'_>)> = bytes
        .iter()
        .map(|(name, shape, raw)| {
            (
                name.clone(),
                TensorView::new(Dtype::F32, shape.clone(), raw).unwrap(),
            )
        })
        .collect();
    for (name, raw) in &tracked {
        views.push((
            name.clone(),
            TensorView::new(Dtype::I64, vec![], raw).unwrap(),
        ));
    }
    safetensors::serialize_to_file(views, None, path).unwrap();
}

/// Writes `dict` as `torch.save(state_dict)` does since PyTorch 1.6: a ZIP archive holding
/// `<root>/data.pkl` (a protocol-2 pickle of an `OrderedDict` of tensors rebuilt by
/// `torch._utils._rebuild_tensor_v2` from persistent storage ids), one little-endian storage
/// per tensor under `<root>/data/<key>`, and `<root>/version`. Batch norms also get their
/// int64 `num_batches_tracked` (a `LongStorage`), as torchvision's checkpoints have.
fn write_pt(dict: &StateDict, path: &Path) {
    use std::io::Write;
    enum Data<'a> {
        F32(&'a [f32]),
        I64(i64),
    }
    let mut tensors: Vec<(String, Vec<usize>, Data<'_>)> = Vec::new();
    for (name, shape, values) in dict {
        tensors.push((name.clone(), shape.clone(), Data::F32(values)));
        if let Some(bn) = name.strip_suffix(".running_var") {
            tensors.push((format!("{bn}.num_batches_tracked"), vec![], Data::I64(7)));
        }
    }
    let mut pkl: Vec<u8> = vec![0x80, 2]; // PROTO 2
    let global = |pkl: &mut Vec<u8>, module: &str, name: &str| {
        pkl.push(b'c');
        pkl.extend_from_slice(format!("{module}\n{name}\n").as_bytes());
    };
    let string = |pkl: &mut Vec<u8>, s: &str| {
        pkl.push(b'X'); // BINUNICODE
        pkl.extend_from_slice(&(s.len() as u32).to_le_bytes());
        pkl.extend_from_slice(s.as_bytes());
    };
    let int = |pkl: &mut Vec<u8>, v: usize| {
        pkl.push(b'J'); // BININT
        pkl.extend_from_slice(&(v as i32).to_le_bytes());
    };
    let tuple = |pkl: &mut Vec<u8>, items: &[usize]| {
        pkl.push(b'(');
        for &v in items {
            int(pkl, v);
        }
        pkl.push(b't');
    };
    global(&mut pkl, "collections", "OrderedDict");
    pkl.extend_from_slice(b")R"); // OrderedDict()
    pkl.push(b'('); // MARK for SETITEMS
    for (key, (name, shape, data)) in tensors.iter().enumerate() {
        string(&mut pkl, name);
        global(&mut pkl, "torch._utils", "_rebuild_tensor_v2");
        pkl.push(b'(');
        // Persistent id: ('storage', storage type, key, location, numel).
        pkl.push(b'(');
        string(&mut pkl, "storage");
        let (storage, numel) = match data {
            Data::F32(v) => ("FloatStorage", v.len()),
            Data::I64(_) => ("LongStorage", 1),
        };
        global(&mut pkl, "torch", storage);
        string(&mut pkl, &key.to_string());
        string(&mut pkl, "cpu");
        int(&mut pkl, numel);
        pkl.extend_from_slice(b"tQ"); // TUPLE, BINPERSID
        int(&mut pkl, 0); // storage offset
        tuple(&mut pkl, shape);
        let mut strides = vec![1usize; shape.len()];
        for i in (0..shape.len().saturating_sub(1)).rev() {
            strides[i] = strides[i + 1] * shape[i + 1];
        }
        tuple(&mut pkl, &strides);
        pkl.push(0x89); // NEWFALSE: requires_grad
        global(&mut pkl, "collections", "OrderedDict");
        pkl.extend_from_slice(b")R"); // backward hooks
        pkl.extend_from_slice(b"tR"); // TUPLE, REDUCE
    }
    pkl.extend_from_slice(b"u."); // SETITEMS, STOP

    let file = std::fs::File::create(path).unwrap();
    let mut zip = zip::ZipWriter::new(file);
    let options =
        zip::write::SimpleFileOptions::default().compression_method(zip::CompressionMethod::Stored);
    zip.start_file("resnet18/data.pkl", options).unwrap();
    zip.write_all(&pkl).unwrap();
    for (key, (_, _, data)) in tensors.iter().enumerate() {
        zip.start_file(format!("resnet18/data/{key}"), options)
            .unwrap();
        match data {
            Data::F32(v) => {
                for x in v.iter() {
                    zip.write_all(&x.to_le_bytes()).unwrap();
                }
            }
            Data::I64(v) => zip.write_all(&v.to_le_bytes()).unwrap(),
        }
    }
    zip.start_file("resnet18/version", options).unwrap();
    zip.write_all(b"3\n").unwrap();
    zip.start_file("resnet18/byteorder", options).unwrap();
    zip.write_all(b"little").unwrap();
    zip.finish().unwrap();
}

// ---- The independent reference: NCHW, batch 1, f64 accumulation. ----

struct Map {
    c: usize,
    h: usize,
    w: usize,
    v: Vec<f32>,
}

fn conv2d(x: &Map, weight: &[f32], out: usize, k: usize, stride: usize, pad: usize) -> Map {
    let h = (x.h + 2 * pad - k) / stride + 1;
    let w = (x.w + 2 * pad - k) / stride + 1;
    let mut v = vec![0.0f32; out * h * w];
    for o in 0..out {
        for oy in 0..h {
            for ox in 0..w {
                let mut acc = 0.0f64;
                for i in 0..x.c {
                    for ky in 0..k {
                        let iy = (oy * stride + ky) as isize - pad as isize;
                        if iy < 0 || iy >= x.h as isize {
                            continue;
                        }
                        for kx in 0..k {
                            let ix = (ox * stride + kx) as isize - pad as isize;
                            if ix < 0 || ix >= x.w as isize {
                                continue;
                            }
                            let xv = x.v[(i * x.h + iy as usize) * x.w + ix as usize];
                            let wv = weight[((o * x.c + i) * k + ky) * k + kx];
                            acc += xv as f64 * wv as f64;
                        }
                    }
                }
                v[(o * h + oy) * w + ox] = acc as f32;
            }
        }
    }
    Map { c: out, h, w, v }
}

fn batch_norm(x: &mut Map, dict: &HashMap<&str, &Vec<f32>>, name: &str) {
    let [g, b, m, var] = ["weight", "bias", "running_mean", "running_var"]
        .map(|p| dict[format!("{name}.{p}").as_str()]);
    let hw = x.h * x.w;
    for c in 0..x.c {
        let scale = g[c] / (var[c] + 1e-5).sqrt();
        for v in &mut x.v[c * hw..(c + 1) * hw] {
            *v = (*v - m[c]) * scale + b[c];
        }
    }
}

fn relu(x: &mut Map) {
    x.v.iter_mut().for_each(|v| *v = v.max(0.0));
}

fn max_pool_3x3_s2_p1(x: &Map) -> Map {
    let h = (x.h + 2 - 3) / 2 + 1;
    let w = (x.w + 2 - 3) / 2 + 1;
    let mut v = vec![f32::NEG_INFINITY; x.c * h * w];
    for c in 0..x.c {
        for oy in 0..h {
            for ox in 0..w {
                for ky in 0..3 {
                    for kx in 0..3 {
                        let iy = (oy * 2 + ky) as isize - 1;
                        let ix = (ox * 2 + kx) as isize - 1;
                        if iy >= 0 && ix >= 0 && (iy as usize) < x.h && (ix as usize) < x.w {
                            let val = x.v[(c * x.h + iy as usize) * x.w + ix as usize];
                            let slot = &mut v[(c * h + oy) * w + ox];
                            *slot = slot.max(val);
                        }
                    }
                }
            }
        }
    }
    Map { c: x.c, h, w, v }
}

fn reference_features(dict: &StateDict, image: &[f32], size: usize) -> Vec<f32> {
    let d: HashMap<&str, &Vec<f32>> = dict.iter().map(|(n, _, v)| (n.as_str(), v)).collect();
    let x = Map {
        c: 3,
        h: size,
        w: size,
        v: image.to_vec(),
    };
    let mut x = conv2d(&x, d["conv1.weight"], 64, 7, 2, 3);
    batch_norm(&mut x, &d, "bn1");
    relu(&mut x);
    let mut x = max_pool_3x3_s2_p1(&x);
    for (stage, width) in [64usize, 128, 256, 512].into_iter().enumerate() {
        for block in 0..2 {
            let p = format!("layer{}.{block}", stage + 1);
            let stride = if block == 0 && stage > 0 { 2 } else { 1 };
            let mut out = conv2d(
                &x,
                d[format!("{p}.conv1.weight").as_str()],
                width,
                3,
                stride,
                1,
            );
            batch_norm(&mut out, &d, &format!("{p}.bn1"));
            relu(&mut out);
            let mut out = conv2d(
                &out,
                d[format!("{p}.conv2.weight").as_str()],
                width,
                3,
                1,
                1,
            );
            batch_norm(&mut out, &d, &format!("{p}.bn2"));
            let identity = if stride != 1 {
                let mut s = conv2d(
                    &x,
                    d[format!("{p}.downsample.0.weight").as_str()],
                    width,
                    1,
                    2,
                    0,
                );
                batch_norm(&mut s, &d, &format!("{p}.downsample.1"));
                s
            } else {
                x
            };
            for (o, i) in out.v.iter_mut().zip(&identity.v) {
                *o += i;
            }
            relu(&mut out);
            x = out;
        }
    }
    let hw = (x.h * x.w) as f32;
    (0..x.c)
        .map(|c| x.v[c * x.h * x.w..(c + 1) * x.h * x.w].iter().sum::<f32>() / hw)
        .collect()
}

fn rgb_model(device: &Device) -> PihModel {
    let config = ModelConfig::new(Variant::Rgb).with_input_size(64);
    PihModel::new(&config, device).unwrap()
}

fn rgb_features(model: &PihModel, image: &[f32], size: usize, device: &Device) -> Vec<f32> {
    let Network::Single(net) = &model.net else {
        panic!("rgb is a single stream");
    };
    let x = Tensor::<4>::from_data(TensorData::new(image.to_vec(), [1, 3, size, size]), device);
    common::to_vec(net.backbone.forward(x))
}

#[test]
fn imported_state_dict_reproduces_an_independent_forward_pass() {
    let device = Device::flex();
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("resnet18.safetensors");
    let dict = torchvision_state_dict(42);
    write_safetensors(&dict, &path);

    let model = rgb_model(&device)
        .import_torchvision(&path)
        .unwrap()
        .valid();
    let size = 64;
    let image = Rng(9).vec(3 * size * size, -2.0, 2.0);
    let got = rgb_features(&model, &image, size, &device);
    let expected = reference_features(&dict, &image, size);
    assert_eq!(got.len(), 512);
    let scale = expected.iter().fold(0.0f32, |m, v| m.max(v.abs()));
    assert!(scale > 1e-2, "reference features are degenerate ({scale})");
    let worst = got
        .iter()
        .zip(&expected)
        .map(|(g, e)| (g - e).abs())
        .fold(0.0f32, f32::max);
    // Tolerance: 1e-4 relative to the largest feature (f32 kernels vs f64 accumulation).
    assert!(worst <= 1e-4 * scale, "max |diff| {worst} vs scale {scale}");

    // The import really changed the weights: a fresh model gives other features.
    let fresh = rgb_features(&rgb_model(&device).valid(), &image, size, &device);
    assert!(
        fresh
            .iter()
            .zip(&expected)
            .any(|(f, e)| (f - e).abs() > 1e-2 * scale)
    );
    // Round trip through Burn's own format keeps the imported weights.
    let saved = dir.path().join("imported.bpk");
    model.save(&saved).unwrap();
    let config = model.config().clone();
    let reloaded = PihModel::load(&config, &saved, &device).unwrap().valid();
    assert_eq!(rgb_features(&reloaded, &image, size, &device), got);
    assert!(model.num_params() > 11_176_512);
}

#[test]
fn imported_pt_state_dict_equals_the_safetensors_import() {
    // The same state dict as `torch.save` writes it (.pt) and as safetensors: both imports
    // give the same features, which the test above checks against the reference.
    let device = Device::flex();
    let dir = tempfile::tempdir().unwrap();
    let dict = torchvision_state_dict(42);
    let (pt, st) = (
        dir.path().join("resnet18.pt"),
        dir.path().join("resnet18.safetensors"),
    );
    write_pt(&dict, &pt);
    write_safetensors(&dict, &st);
    let size = 64;
    let image = Rng(9).vec(3 * size * size, -2.0, 2.0);
    let from_pt = rgb_model(&device).import_torchvision(&pt).unwrap().valid();
    let from_st = rgb_model(&device).import_torchvision(&st).unwrap().valid();
    let a = rgb_features(&from_pt, &image, size, &device);
    let b = rgb_features(&from_st, &image, size, &device);
    assert_eq!(a, b);
    let expected = reference_features(&dict, &image, size);
    let scale = expected.iter().fold(0.0f32, |m, v| m.max(v.abs()));
    let worst = a
        .iter()
        .zip(&expected)
        .map(|(g, e)| (g - e).abs())
        .fold(0.0f32, f32::max);
    assert!(worst <= 1e-4 * scale, "max |diff| {worst} vs scale {scale}");

    // A .pt missing a tensor is refused naming it and the file.
    let partial: StateDict = dict
        .into_iter()
        .filter(|(name, _, _)| name != "layer1.0.bn2.running_var")
        .collect();
    let bad = dir.path().join("partial.pt");
    write_pt(&partial, &bad);
    let err = rgb_model(&device).import_torchvision(&bad).unwrap_err();
    let shown = err.to_string();
    assert!(shown.contains("partial.pt"), "{shown}");
    assert!(shown.contains("layer1.0.bn2"), "{shown}");
}

#[test]
fn missing_tensor_is_named() {
    let device = Device::flex();
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("partial.safetensors");
    let dict: StateDict = torchvision_state_dict(1)
        .into_iter()
        .filter(|(name, _, _)| name != "layer3.1.conv2.weight")
        .collect();
    write_safetensors(&dict, &path);
    let err = rgb_model(&device).import_torchvision(&path).unwrap_err();
    match &err {
        ModelError::MissingTensors { names, .. } => {
            assert_eq!(names, &["layer3.1.conv2.weight".to_owned()], "{err}")
        }
        other => panic!("expected MissingTensors, got {other}"),
    }
    assert!(err.to_string().contains("partial.safetensors"), "{err}");
}

#[test]
fn misshaped_tensor_is_named() {
    let device = Device::flex();
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("bad.safetensors");
    let mut dict = torchvision_state_dict(2);
    for (name, shape, values) in &mut dict {
        if name == "layer2.0.downsample.0.weight" {
            *shape = vec![128, 64, 3, 3];
            *values = vec![0.0; 128 * 64 * 9];
        }
    }
    write_safetensors(&dict, &path);
    let err = rgb_model(&device).import_torchvision(&path).unwrap_err();
    let shown = err.to_string();
    assert!(matches!(err, ModelError::BadTensor { .. }), "{shown}");
    assert!(shown.contains("layer2.0.downsample.conv.weight"), "{shown}");
    assert!(shown.contains("bad.safetensors"), "{shown}");
}

#[test]
fn import_refuses_variants_without_an_rgb_backbone() {
    let device = Device::flex();
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("resnet18.safetensors");
    write_safetensors(&torchvision_state_dict(3), &path);
    let depth = PihModel::new(
        &ModelConfig::new(Variant::Depth).with_input_size(64),
        &device,
    )
    .unwrap();
    let err = depth.import_torchvision(&path).unwrap_err();
    assert!(matches!(err, ModelError::ImportUnsupported { .. }), "{err}");
    // Late fusion has an RGB backbone: the import goes into it.
    let late = PihModel::new(
        &ModelConfig::new(Variant::Late).with_input_size(64),
        &device,
    )
    .unwrap();
    late.import_torchvision(&path).unwrap();
}
