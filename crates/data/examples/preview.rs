//! Writes a contact sheet of a dataset: for each of the first N samples its RGB image and its
//! depth (near = bright, invalid = red), side by side.
//!
//! `cargo run -p data --release --example preview -- DATASET OUT.png [N]`

use anyhow::{Context, Result};
use data::{Dataset, encode_rgb_png, write_atomic};
use std::path::PathBuf;

fn main() -> Result<()> {
    let mut args = std::env::args().skip(1);
    let dir = PathBuf::from(args.next().context("usage: preview DATASET OUT.png [N]")?);
    let out = PathBuf::from(args.next().context("usage: preview DATASET OUT.png [N]")?);
    let n: usize = args.next().map_or(Ok(4), |s| s.parse())?;
    let ds = Dataset::open(&dir)?;
    let n = n.min(ds.len());
    let f0 = ds.load_frame(0)?;
    let (w, h) = (f0.width as usize, f0.height as usize);
    let sheet_w = 2 * w;
    let mut sheet = vec![0u8; 3 * sheet_w * h * n];
    for i in 0..n {
        let f = ds.load_frame(i)?;
        let depth = f.depth.clone().unwrap_or_default();
        let valid: Vec<f32> = depth
            .iter()
            .filter(|&&d| d > 0)
            .map(|&d| d as f32)
            .collect();
        let lo = valid.iter().copied().fold(f32::INFINITY, f32::min);
        let hi = valid.iter().copied().fold(0.0f32, f32::max);
        for y in 0..h {
            for x in 0..w {
                let row = (i * h + y) * sheet_w;
                let s = 3 * (y * w + x);
                let o = 3 * (row + x);
                sheet[o..o + 3].copy_from_slice(&f.rgb[s..s + 3]);
                let d = depth.get(y * w + x).copied().unwrap_or(0);
                let o = 3 * (row + w + x);
                if d == 0 {
                    sheet[o..o + 3].copy_from_slice(&[160, 0, 0]);
                } else {
                    let t = 1.0 - (d as f32 - lo) / (hi - lo).max(1.0);
                    let g = (40.0 + 215.0 * t) as u8;
                    sheet[o..o + 3].copy_from_slice(&[g, g, g]);
                }
            }
        }
        let s = &ds.samples()[i];
        eprintln!("{}: alpha {:.1} deg, r {:.2} mm", s.id, s.alpha_deg, s.r_mm);
    }
    let png = encode_rgb_png(sheet_w as u32, (h * n) as u32, &sheet, &out)?;
    write_atomic(&out, &png)?;
    Ok(())
}
