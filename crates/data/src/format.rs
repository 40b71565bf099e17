//! PNG reading and writing.
//!
//! Reading accepts what the PNG format allows, whatever wrote the file: for colour any bit
//! depth of gray, gray+alpha, RGB, RGBA or palette (alpha is dropped, 16-bit channels are
//! rounded to 8 bits, gray is replicated); for depth only single-channel 16-bit gray.

use crate::error::DataError;
use image::codecs::png::{CompressionType, FilterType, PngDecoder, PngEncoder};
use image::{ColorType, DynamicImage, ExtendedColorType, ImageDecoder, ImageEncoder, Limits};
use std::io::Cursor;
use std::path::Path;

fn png_err(file: &Path, e: impl std::fmt::Display) -> DataError {
    DataError::Png {
        file: file.to_path_buf(),
        message: e.to_string(),
    }
}

/// Largest width or height a PNG may declare (an 8K camera frame; pih's are 320x240).
pub const MAX_PNG_SIDE: u32 = 8_192;
/// Most memory one decode may allocate (an 8K x 8K RGB8 frame is 192 MiB).
const MAX_PNG_ALLOC: u64 = 512 << 20;

/// A decoder whose declared size is checked before anything is allocated: a few hundred
/// bytes claiming 60000x60000 pixels are an error, not an allocation that kills the process.
fn png_decoder<'a>(
    bytes: &'a [u8],
    file: &Path,
) -> Result<PngDecoder<Cursor<&'a [u8]>>, DataError> {
    let mut limits = Limits::default();
    limits.max_image_width = Some(MAX_PNG_SIDE);
    limits.max_image_height = Some(MAX_PNG_SIDE);
    limits.max_alloc = Some(MAX_PNG_ALLOC);
    PngDecoder::with_limits(Cursor::new(bytes), limits).map_err(|e| png_err(file, e))
}

fn read_bytes(file: &Path) -> Result<Vec<u8>, DataError> {
    std::fs::read(file).map_err(|e| DataError::io(file, e))
}

fn describe(c: ColorType) -> String {
    match c {
        ColorType::L8 => "8-bit gray".into(),
        ColorType::La8 => "8-bit gray+alpha".into(),
        ColorType::Rgb8 => "8-bit RGB".into(),
        ColorType::Rgba8 => "8-bit RGBA".into(),
        ColorType::L16 => "16-bit gray".into(),
        ColorType::La16 => "16-bit gray+alpha".into(),
        ColorType::Rgb16 => "16-bit RGB".into(),
        ColorType::Rgba16 => "16-bit RGBA".into(),
        other => format!("{other:?}"),
    }
}

/// Decodes a colour PNG file into `(width, height, RGB8 interleaved)`.
pub fn read_rgb_png(file: &Path) -> Result<(u32, u32, Vec<u8>), DataError> {
    decode_rgb_png(&read_bytes(file)?, file)
}

/// Decodes colour PNG bytes; `file` is only used in error messages.
pub fn decode_rgb_png(bytes: &[u8], file: &Path) -> Result<(u32, u32, Vec<u8>), DataError> {
    let decoder = png_decoder(bytes, file)?;
    let (w, h) = decoder.dimensions();
    let img = DynamicImage::from_decoder(decoder).map_err(|e| png_err(file, e))?;
    let rgb = match img {
        DynamicImage::ImageRgb8(buf) => buf.into_raw(),
        other => other.to_rgb8().into_raw(),
    };
    Ok((w, h, rgb))
}

/// Decodes a 16-bit grayscale depth PNG file into `(width, height, raw units)`.
pub fn read_depth_png(file: &Path) -> Result<(u32, u32, Vec<u16>), DataError> {
    decode_depth_png(&read_bytes(file)?, file)
}

/// Decodes 16-bit grayscale depth PNG bytes; `file` is only used in error messages.
pub fn decode_depth_png(bytes: &[u8], file: &Path) -> Result<(u32, u32, Vec<u16>), DataError> {
    let decoder = png_decoder(bytes, file)?;
    let (w, h) = decoder.dimensions();
    let color = decoder.color_type();
    if color != ColorType::L16 {
        return Err(DataError::DepthNot16Bit {
            file: file.to_path_buf(),
            found: describe(color),
        });
    }
    if decoder.total_bytes() > MAX_PNG_ALLOC {
        return Err(png_err(
            file,
            format!("{w}x{h} depth image is too large to decode"),
        ));
    }
    let total = usize::try_from(decoder.total_bytes()).map_err(|e| png_err(file, e))?;
    let mut buf = vec![0u8; total];
    decoder.read_image(&mut buf).map_err(|e| png_err(file, e))?;
    // The decoder hands 16-bit samples over in native byte order.
    let depth = buf
        .chunks_exact(2)
        .map(|c| u16::from_ne_bytes([c[0], c[1]]))
        .collect();
    Ok((w, h, depth))
}

/// Encodes RGB8 interleaved pixels as an 8-bit RGB PNG (fast deflate, `Up` filter).
pub fn encode_rgb_png(w: u32, h: u32, rgb: &[u8], file: &Path) -> Result<Vec<u8>, DataError> {
    let mut out = Vec::with_capacity(rgb.len() / 2);
    PngEncoder::new_with_quality(&mut out, CompressionType::Fast, FilterType::Up)
        .write_image(rgb, w, h, ExtendedColorType::Rgb8)
        .map_err(|e| DataError::Encode {
            file: file.to_path_buf(),
            message: e.to_string(),
        })?;
    Ok(out)
}

/// Encodes raw depth units as a 16-bit grayscale PNG (fast deflate, `Up` filter).
pub fn encode_depth_png(w: u32, h: u32, depth: &[u16], file: &Path) -> Result<Vec<u8>, DataError> {
    let bytes: Vec<u8> = depth.iter().flat_map(|v| v.to_ne_bytes()).collect();
    let mut out = Vec::with_capacity(bytes.len() / 2);
    PngEncoder::new_with_quality(&mut out, CompressionType::Fast, FilterType::Up)
        .write_image(&bytes, w, h, ExtendedColorType::L16)
        .map_err(|e| DataError::Encode {
            file: file.to_path_buf(),
            message: e.to_string(),
        })?;
    Ok(out)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn rgb_and_depth_round_trip() -> Result<(), DataError> {
        let (w, h) = (5u32, 3u32);
        let rgb: Vec<u8> = (0..w * h * 3).map(|i| (i * 7 % 256) as u8).collect();
        let depth: Vec<u16> = (0..w * h).map(|i| (i * 4099) as u16).collect();
        let p = Path::new("mem.png");
        let (w2, h2, rgb2) = decode_rgb_png(&encode_rgb_png(w, h, &rgb, p)?, p)?;
        assert_eq!((w2, h2), (w, h));
        assert_eq!(rgb2, rgb);
        let (_, _, d2) = decode_depth_png(&encode_depth_png(w, h, &depth, p)?, p)?;
        assert_eq!(d2, depth);
        Ok(())
    }

    #[test]
    fn rgb_png_is_not_depth() -> Result<(), DataError> {
        let p = Path::new("mem.png");
        let bytes = encode_rgb_png(1, 1, &[1, 2, 3], p)?;
        match decode_depth_png(&bytes, p) {
            Err(DataError::DepthNot16Bit { found, .. }) => assert_eq!(found, "8-bit RGB"),
            other => panic!("expected DepthNot16Bit, got {other:?}"),
        }
        Ok(())
    }

    #[test]
    fn truncated_png_is_an_error() -> Result<(), DataError> {
        let p = Path::new("t.png");
        let bytes = encode_rgb_png(8, 8, &[9; 192], p)?;
        let cut = &bytes[..bytes.len() / 2];
        assert!(matches!(decode_rgb_png(cut, p), Err(DataError::Png { .. })));
        assert!(matches!(
            decode_rgb_png(b"not a png", p),
            Err(DataError::Png { .. })
        ));
        Ok(())
    }
}
