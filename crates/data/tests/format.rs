//! The on-disk format: round trips through PNGs from other encoder configurations, and every
//! kind of bad input yields an error naming the dataset, the line and the file.
#![allow(clippy::expect_used)] // test helpers outside #[test] fns

mod common;

use common::{be16, meta, png_bytes, write};
use data::{DataError, Dataset, Split, check, read_depth_png, read_rgb_png};
use png::{BitDepth, ColorType, Compression, Filter};
use std::path::Path;

const W: u32 = 16;
const H: u32 = 12;

fn depth_values() -> Vec<u16> {
    (0..W * H)
        .map(|i| {
            if i % 7 == 0 {
                0
            } else {
                (300 + i * 211) as u16
            }
        })
        .collect()
}

fn rgb_values() -> Vec<u8> {
    (0..W * H * 3).map(|i| (i * 37 % 251) as u8).collect()
}

/// One RGB PNG per encoder configuration, with the RGB8 the reader must produce.
fn rgb_variants() -> Vec<(&'static str, Vec<u8>, Vec<u8>)> {
    let n = (W * H) as usize;
    let rgb = rgb_values();
    let mut v = Vec::new();
    v.push((
        "rgb8-paeth-high",
        png_bytes(
            W,
            H,
            ColorType::Rgb,
            BitDepth::Eight,
            &rgb,
            None,
            Compression::High,
            Filter::Paeth,
        ),
        rgb.clone(),
    ));
    let rgba: Vec<u8> = rgb
        .chunks(3)
        .enumerate()
        .flat_map(|(i, c)| [c[0], c[1], c[2], (i * 13 % 256) as u8])
        .collect();
    v.push((
        "rgba8-stored",
        png_bytes(
            W,
            H,
            ColorType::Rgba,
            BitDepth::Eight,
            &rgba,
            None,
            Compression::NoCompression,
            Filter::NoFilter,
        ),
        rgb.clone(),
    ));
    // 8-bit palette with transparency.
    let palette: Vec<u8> = (0..16u8)
        .flat_map(|i| [i * 16, 255 - i * 16, i * 7])
        .collect();
    let trns: Vec<u8> = (0..16u8).map(|i| i * 15).collect();
    let idx: Vec<u8> = (0..n).map(|i| (i % 16) as u8).collect();
    let expect_pal: Vec<u8> = idx
        .iter()
        .flat_map(|&i| {
            [
                palette[3 * i as usize],
                palette[3 * i as usize + 1],
                palette[3 * i as usize + 2],
            ]
        })
        .collect();
    v.push((
        "palette8-trns-avg",
        png_bytes(
            W,
            H,
            ColorType::Indexed,
            BitDepth::Eight,
            &idx,
            Some((&palette, Some(&trns))),
            Compression::Fast,
            Filter::Avg,
        ),
        expect_pal,
    ));
    // 2-bit palette: four pixels per byte, rows padded to whole bytes.
    let pal4: Vec<u8> = vec![0, 0, 0, 255, 0, 0, 0, 255, 0, 10, 20, 250];
    let idx2: Vec<u8> = (0..n).map(|i| ((i / 3) % 4) as u8).collect();
    let mut packed = Vec::new();
    for row in idx2.chunks(W as usize) {
        for q in row.chunks(4) {
            let mut b = 0u8;
            for (k, &p) in q.iter().enumerate() {
                b |= p << (6 - 2 * k);
            }
            packed.push(b);
        }
    }
    let expect_pal2: Vec<u8> = idx2
        .iter()
        .flat_map(|&i| {
            [
                pal4[3 * i as usize],
                pal4[3 * i as usize + 1],
                pal4[3 * i as usize + 2],
            ]
        })
        .collect();
    v.push((
        "palette2-up",
        png_bytes(
            W,
            H,
            ColorType::Indexed,
            BitDepth::Two,
            &packed,
            Some((&pal4, None)),
            Compression::Balanced,
            Filter::Up,
        ),
        expect_pal2,
    ));
    let gray: Vec<u8> = (0..n).map(|i| (i * 5 % 256) as u8).collect();
    v.push((
        "gray8-sub",
        png_bytes(
            W,
            H,
            ColorType::Grayscale,
            BitDepth::Eight,
            &gray,
            None,
            Compression::Fastest,
            Filter::Sub,
        ),
        gray.iter().flat_map(|&g| [g, g, g]).collect(),
    ));
    let ga: Vec<u8> = gray.iter().flat_map(|&g| [g, 200]).collect();
    v.push((
        "gray-alpha8-adaptive",
        png_bytes(
            W,
            H,
            ColorType::GrayscaleAlpha,
            BitDepth::Eight,
            &ga,
            None,
            Compression::High,
            Filter::Adaptive,
        ),
        gray.iter().flat_map(|&g| [g, g, g]).collect(),
    ));
    // 16-bit RGB whose samples are exact multiples of 257 reduce to the 8-bit values.
    let rgb16: Vec<u16> = rgb.iter().map(|&c| c as u16 * 257).collect();
    v.push((
        "rgb16-minentropy",
        png_bytes(
            W,
            H,
            ColorType::Rgb,
            BitDepth::Sixteen,
            &be16(&rgb16),
            None,
            Compression::Fast,
            Filter::MinEntropy,
        ),
        rgb.clone(),
    ));
    // 1-bit gray: black and white.
    let bits: Vec<u8> = (0..n).map(|i| ((i / 5) % 2) as u8).collect();
    let mut packed1 = Vec::new();
    for row in bits.chunks(W as usize) {
        for q in row.chunks(8) {
            let mut b = 0u8;
            for (k, &p) in q.iter().enumerate() {
                b |= p << (7 - k);
            }
            packed1.push(b);
        }
    }
    v.push((
        "gray1",
        png_bytes(
            W,
            H,
            ColorType::Grayscale,
            BitDepth::One,
            &packed1,
            None,
            Compression::Fast,
            Filter::NoFilter,
        ),
        bits.iter().flat_map(|&b| [b * 255; 3]).collect(),
    ));
    v
}

fn depth_variants() -> Vec<(&'static str, Vec<u8>)> {
    let d = be16(&depth_values());
    vec![
        (
            "d16-avg-fastest",
            png_bytes(
                W,
                H,
                ColorType::Grayscale,
                BitDepth::Sixteen,
                &d,
                None,
                Compression::Fastest,
                Filter::Avg,
            ),
        ),
        (
            "d16-stored",
            png_bytes(
                W,
                H,
                ColorType::Grayscale,
                BitDepth::Sixteen,
                &d,
                None,
                Compression::NoCompression,
                Filter::NoFilter,
            ),
        ),
        (
            "d16-paeth-high",
            png_bytes(
                W,
                H,
                ColorType::Grayscale,
                BitDepth::Sixteen,
                &d,
                None,
                Compression::High,
                Filter::Paeth,
            ),
        ),
    ]
}

#[test]
fn pngs_from_other_encoder_configurations_round_trip() {
    let dir = tempfile::tempdir().expect("tempdir");
    let root = dir.path();
    write(
        &root.join("dataset.toml"),
        meta(Some(W), Some(H)).to_toml().as_bytes(),
    );
    let rgb = rgb_variants();
    let depth = depth_variants();
    let mut csv = String::from("id,rgb,depth,alpha_deg,r_mm\n");
    for (i, (name, bytes, _)) in rgb.iter().enumerate() {
        write(&root.join(format!("rgb/{name}.png")), bytes);
        let (dname, dbytes) = &depth[i % depth.len()];
        write(&root.join(format!("depth/{dname}.png")), dbytes);
        csv.push_str(&format!(
            "{name},rgb/{name}.png,depth/{dname}.png,{},{}\n",
            i as f32 * 40.0,
            i as f32
        ));
    }
    write(&root.join("samples.csv"), csv.as_bytes());

    assert!(
        check(root).is_empty(),
        "{:?}",
        check(root)
            .iter()
            .map(|e| e.to_string())
            .collect::<Vec<_>>()
    );
    let ds = Dataset::open(root).expect("open");
    assert_eq!(ds.samples().len(), rgb.len());
    for (i, (name, _, expect)) in rgb.iter().enumerate() {
        let f = ds.load_frame(i).expect("frame");
        assert_eq!((f.width, f.height), (W, H), "{name}");
        assert_eq!(&f.rgb, expect, "{name}: decoded RGB differs");
        assert_eq!(
            f.depth.as_deref(),
            Some(depth_values().as_slice()),
            "{name}: depth differs"
        );
        assert_eq!(f.depth_scale_m, 0.00025);
        assert_eq!(ds.samples()[i].alpha_deg, i as f32 * 40.0);
    }
    // No split column: every row lands in exactly one split.
    let total: usize = [Split::Train, Split::Val, Split::Test]
        .iter()
        .map(|&s| ds.split_indices(s).len())
        .sum();
    assert_eq!(total, rgb.len());
}

#[test]
fn eight_bit_or_colour_depth_is_rejected_with_the_file_named() {
    let dir = tempfile::tempdir().expect("tempdir");
    let n = (W * H) as usize;
    let p8 = dir.path().join("d8.png");
    write(
        &p8,
        &png_bytes(
            W,
            H,
            ColorType::Grayscale,
            BitDepth::Eight,
            &vec![9; n],
            None,
            Compression::Fast,
            Filter::Sub,
        ),
    );
    match read_depth_png(&p8) {
        Err(DataError::DepthNot16Bit { file, found }) => {
            assert_eq!(file, p8);
            assert_eq!(found, "8-bit gray");
        }
        other => panic!("expected DepthNot16Bit, got {other:?}"),
    }
    let p16rgb = dir.path().join("d16rgb.png");
    write(
        &p16rgb,
        &png_bytes(
            W,
            H,
            ColorType::Rgb,
            BitDepth::Sixteen,
            &vec![1; 6 * n],
            None,
            Compression::Fast,
            Filter::Sub,
        ),
    );
    let err = read_depth_png(&p16rgb).expect_err("16-bit RGB is not depth");
    assert!(
        err.to_string().contains("d16rgb.png") && err.to_string().contains("16-bit RGB"),
        "{err}"
    );
    // An RGB reader reads 16-bit gray depth too (as gray): what the format allows.
    let pd = dir.path().join("d16.png");
    write(&pd, &depth_variants()[0].1);
    assert!(read_rgb_png(&pd).is_ok());
}

/// Builds a dataset with one row per kind of problem; returns the root.
fn bad_dataset(root: &Path) {
    let n = (W * H) as usize;
    let good_rgb = png_bytes(
        W,
        H,
        ColorType::Rgb,
        BitDepth::Eight,
        &rgb_values(),
        None,
        Compression::Fast,
        Filter::Sub,
    );
    let good_depth = depth_variants()[0].1.clone();
    write(
        &root.join("dataset.toml"),
        meta(None, None).to_toml().as_bytes(),
    );
    for id in ["a", "c", "d", "e", "f", "z"] {
        write(&root.join(format!("rgb/{id}.png")), &good_rgb);
        write(&root.join(format!("depth/{id}.png")), &good_depth);
    }
    // b: rgb missing. c: truncated rgb. d: depth of another size. e: 8-bit depth.
    std::fs::remove_file(root.join("rgb/a.png")).ok();
    write(&root.join("rgb/a.png"), &good_rgb);
    write(&root.join("depth/b.png"), &good_depth);
    write(&root.join("rgb/c.png"), &good_rgb[..good_rgb.len() / 2]);
    write(
        &root.join("depth/d.png"),
        &png_bytes(
            W + 1,
            H,
            ColorType::Grayscale,
            BitDepth::Sixteen,
            &vec![0; 2 * (n + H as usize)],
            None,
            Compression::Fast,
            Filter::Sub,
        ),
    );
    write(
        &root.join("depth/e.png"),
        &png_bytes(
            W,
            H,
            ColorType::Grayscale,
            BitDepth::Eight,
            &vec![3; n],
            None,
            Compression::Fast,
            Filter::Sub,
        ),
    );
    let csv = "id,rgb,depth,alpha_deg,r_mm,split\n\
               a,rgb/a.png,depth/a.png,10,1,train\n\
               b,rgb/b.png,depth/b.png,20,1,train\n\
               c,rgb/c.png,depth/c.png,30,1,val\n\
               d,rgb/d.png,depth/d.png,40,1,val\n\
               e,rgb/e.png,depth/e.png,50,1,test\n\
               f,rgb/f.png,depth/f.png,60,9.5,test\n\
               g,rgb/g.png,depth/g.png,70\n\
               h,rgb/h.png,depth/h.png,north,1,train\n\
               z,rgb/z.png,depth/z.png,90,2,train\n";
    write(&root.join("samples.csv"), csv.as_bytes());
}

#[test]
fn check_lists_every_problem_with_dataset_line_and_file() {
    let dir = tempfile::tempdir().expect("tempdir");
    let root = dir.path();
    bad_dataset(root);
    let problems = check(root);
    let text: Vec<String> = problems.iter().map(|e| e.to_string()).collect();
    assert_eq!(problems.len(), 7, "{text:#?}");
    let root_s = root.display().to_string();
    let expect = [
        (3, "b", "rgb/b.png"),
        (4, "c", "rgb/c.png"),
        (5, "d", "depth/d.png"),
        (6, "e", "depth/e.png"),
        (7, "f", "r_mm"),
        (8, "g", "fields"),
        (9, "h", "alpha_deg"),
    ];
    for ((line, id, what), msg) in expect.iter().zip(&text) {
        assert!(msg.contains(&root_s), "{msg}");
        assert!(msg.contains(&format!("line {line}")), "{msg}");
        assert!(msg.contains(&format!("`{id}`")), "{msg}");
        assert!(msg.contains(what), "{msg}");
    }
    // Structured fields, not only text.
    assert!(
        matches!(problems[0].root_cause(), DataError::Io { path, .. } if path.ends_with("rgb/b.png"))
    );
    assert!(
        matches!(problems[1].root_cause(), DataError::Png { file, .. } if file.ends_with("rgb/c.png"))
    );
    assert!(matches!(
        problems[2].root_cause(),
        DataError::SizeMismatch {
            rgb_width: 16,
            depth_width: 17,
            ..
        }
    ));
    assert!(matches!(
        problems[3].root_cause(),
        DataError::DepthNot16Bit { .. }
    ));
    assert!(matches!(&problems[4], DataError::Row { line: 7, column, .. } if column == "r_mm"));
}

#[test]
fn open_stops_at_a_bad_row_and_load_frame_names_the_row() {
    let dir = tempfile::tempdir().expect("tempdir");
    let root = dir.path();
    bad_dataset(root);
    match Dataset::open(root) {
        Err(DataError::Row { line: 7, id, .. }) => assert_eq!(id, "f"),
        other => panic!("expected the r_mm error of line 7, got {other:?}"),
    }
    // Remove the malformed rows: the file-level problems show up at load time, per row,
    // and never shift the good rows.
    let csv = std::fs::read_to_string(root.join("samples.csv")).expect("csv");
    let kept: Vec<&str> = csv
        .lines()
        .filter(|l| !l.starts_with(['f', 'g', 'h']))
        .collect();
    write(
        &root.join("samples.csv"),
        (kept.join("\n") + "\n").as_bytes(),
    );
    let ds = Dataset::open(root).expect("open");
    let ids: Vec<&str> = ds.samples().iter().map(|s| s.id.as_str()).collect();
    assert_eq!(ids, ["a", "b", "c", "d", "e", "z"]);
    assert!(ds.load_frame(0).is_ok());
    for (i, file) in [
        (1, "rgb/b.png"),
        (2, "rgb/c.png"),
        (3, "depth/d.png"),
        (4, "depth/e.png"),
    ] {
        let err = ds.load_frame(i).expect_err("bad row loads");
        let msg = err.to_string();
        assert!(
            msg.contains(&format!("line {}", i + 2)) && msg.contains(file),
            "{msg}"
        );
    }
    let z = ds.load_frame(5).expect("the last good row");
    assert_eq!(z.rgb, rgb_values());
    assert_eq!(ds.samples()[5].r_mm, 2.0);
    assert!(matches!(
        ds.load_frame(6),
        Err(DataError::Index { index: 6, len: 6 })
    ));
}

#[test]
fn garbage_and_truncated_pngs_are_errors_not_panics() {
    let dir = tempfile::tempdir().expect("tempdir");
    let good = png_bytes(
        W,
        H,
        ColorType::Rgb,
        BitDepth::Eight,
        &rgb_values(),
        None,
        Compression::High,
        Filter::Paeth,
    );
    let gd = depth_variants()[2].1.clone();
    let p = dir.path().join("x.png");
    // A file cut anywhere before its final IEND chunk (12 bytes) has lost image data. (Only
    // IEND missing, with every pixel present, is read: decoders are lenient there.)
    for cut in (0..good.len() - 12).step_by(7) {
        write(&p, &good[..cut]);
        assert!(read_rgb_png(&p).is_err(), "cut at {cut} accepted");
    }
    for cut in (0..gd.len() - 12).step_by(5) {
        write(&p, &gd[..cut]);
        assert!(read_depth_png(&p).is_err(), "cut at {cut} accepted");
    }
    let mut bytes = good.clone();
    for i in (40..bytes.len()).step_by(3) {
        bytes[i] ^= 0x5A;
    }
    write(&p, &bytes);
    let _ = read_rgb_png(&p); // any answer but a panic
    assert!(matches!(
        read_rgb_png(&dir.path().join("missing.png")),
        Err(DataError::Io { .. })
    ));
}

/// CRC-32 (ISO-HDLC), as PNG chunks carry it.
fn crc32(bytes: &[u8]) -> u32 {
    let mut crc = 0xFFFF_FFFFu32;
    for &b in bytes {
        crc ^= u32::from(b);
        for _ in 0..8 {
            crc = if crc & 1 != 0 {
                (crc >> 1) ^ 0xEDB8_8320
            } else {
                crc >> 1
            };
        }
    }
    !crc
}

fn chunk(kind: &[u8; 4], data: &[u8]) -> Vec<u8> {
    let mut out = (data.len() as u32).to_be_bytes().to_vec();
    let mut body = kind.to_vec();
    body.extend_from_slice(data);
    out.extend_from_slice(&body);
    out.extend_from_slice(&crc32(&body).to_be_bytes());
    out
}

/// A few dozen bytes whose IHDR claims `w`x`h` pixels of `color` (2 RGB, 0 gray) at `depth`
/// bits, with an empty stored zlib stream as its only image data.
fn header_bomb(w: u32, h: u32, color: u8, depth: u8) -> Vec<u8> {
    let mut ihdr = w.to_be_bytes().to_vec();
    ihdr.extend_from_slice(&h.to_be_bytes());
    ihdr.extend_from_slice(&[depth, color, 0, 0, 0]);
    let mut out = b"\x89PNG\r\n\x1a\n".to_vec();
    out.extend(chunk(b"IHDR", &ihdr));
    out.extend(chunk(
        b"IDAT",
        &[
            0x78, 0x01, 0x01, 0x00, 0x00, 0xFF, 0xFF, 0x00, 0x00, 0x00, 0x01,
        ],
    ));
    out.extend(chunk(b"IEND", &[]));
    out
}

#[test]
fn a_png_declaring_huge_dimensions_is_refused_before_allocating() {
    // Regression: the decoder ran without limits, so a 60000x60000 header made it allocate
    // until the process was killed.
    let dir = tempfile::tempdir().expect("tempdir");
    let p = dir.path().join("bomb.png");
    write(&p, &header_bomb(60_000, 60_000, 2, 8));
    let err = read_rgb_png(&p).expect_err("a header bomb decoded");
    assert!(matches!(err, DataError::Png { .. }), "{err:?}");
    assert!(err.to_string().contains("bomb.png"), "{err}");
    write(&p, &header_bomb(60_000, 60_000, 0, 16));
    let err = read_depth_png(&p).expect_err("a depth header bomb decoded");
    assert!(err.to_string().contains("bomb.png"), "{err}");
    // Just inside the side limit, but truncated: an error, and no 8K x 8K buffer is kept.
    write(&p, &header_bomb(data::MAX_PNG_SIDE, 16, 2, 8));
    assert!(read_rgb_png(&p).is_err());
}

#[test]
fn dataset_toml_errors_name_file_line_and_key() {
    let dir = tempfile::tempdir().expect("tempdir");
    let root = dir.path();
    let text = meta(None, None)
        .to_toml()
        .replace("camera = \"lidar\"", "camera = \"sonar\"");
    write(&root.join("dataset.toml"), text.as_bytes());
    write(&root.join("samples.csv"), b"id,rgb,depth,alpha_deg,r_mm\n");
    let err = Dataset::open(root).expect_err("bad camera accepted");
    let msg = err.to_string();
    let line = text
        .lines()
        .position(|l| l.starts_with("camera"))
        .expect("camera line")
        + 1;
    assert!(
        msg.contains("dataset.toml") && msg.contains(&format!(":{line}:")),
        "{msg}"
    );
    assert!(msg.contains("sonar"), "{msg}");
    // check() reports it too, and still reads the CSV (which has no rows).
    let problems = check(root);
    assert_eq!(problems.len(), 2, "{problems:?}");
}
