//! [`RgbdFrame`]: one RGB-D frame as a camera delivers it.

use crate::error::DataError;

/// One RGB-D frame as a camera delivers it: colour and depth registered pixel for pixel.
#[derive(Clone, Debug, PartialEq)]
pub struct RgbdFrame {
    /// Width in pixels.
    pub width: u32,
    /// Height in pixels.
    pub height: u32,
    /// RGB8, interleaved, row-major, `3 * width * height` bytes (sRGB).
    pub rgb: Vec<u8>,
    /// Raw depth units, row-major, `width * height` values, 0 = no depth; `None` for an
    /// RGB-only camera.
    pub depth: Option<Vec<u16>>,
    /// Metres per raw depth unit.
    pub depth_scale_m: f32,
}

impl RgbdFrame {
    /// Number of pixels, `width * height`.
    pub fn pixels(&self) -> usize {
        self.width as usize * self.height as usize
    }

    /// Checks the buffer lengths and the depth scale.
    pub fn validate(&self) -> Result<(), DataError> {
        if self.width == 0 || self.height == 0 {
            return Err(DataError::Frame {
                message: format!("empty frame {}x{}", self.width, self.height),
            });
        }
        let n = self.pixels();
        if self.rgb.len() != 3 * n {
            return Err(DataError::Frame {
                message: format!(
                    "rgb has {} bytes, a {}x{} RGB8 frame needs {}",
                    self.rgb.len(),
                    self.width,
                    self.height,
                    3 * n
                ),
            });
        }
        if let Some(d) = &self.depth
            && d.len() != n
        {
            return Err(DataError::Frame {
                message: format!(
                    "depth has {} values, a {}x{} frame needs {n}",
                    d.len(),
                    self.width,
                    self.height
                ),
            });
        }
        if !crate::error::is_positive(self.depth_scale_m) {
            return Err(DataError::Frame {
                message: format!("depth_scale_m must be > 0, got {}", self.depth_scale_m),
            });
        }
        Ok(())
    }

    /// Depth at pixel (x, y) in metres, `None` where invalid or out of the frame.
    pub fn depth_m(&self, x: u32, y: u32) -> Option<f32> {
        if x >= self.width || y >= self.height {
            return None;
        }
        let raw = *self
            .depth
            .as_ref()?
            .get(y as usize * self.width as usize + x as usize)?;
        (raw != 0).then_some(raw as f32 * self.depth_scale_m)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn validate_catches_bad_lengths() {
        let mut f = RgbdFrame {
            width: 2,
            height: 2,
            rgb: vec![0; 12],
            depth: Some(vec![0, 1000, 0, 0]),
            depth_scale_m: 0.001,
        };
        assert!(f.validate().is_ok());
        assert_eq!(f.depth_m(1, 0), Some(1.0));
        assert_eq!(f.depth_m(0, 0), None);
        assert_eq!(f.depth_m(5, 0), None);
        f.depth = Some(vec![0; 3]);
        assert!(matches!(f.validate(), Err(DataError::Frame { .. })));
        f.depth = None;
        f.rgb.pop();
        assert!(matches!(f.validate(), Err(DataError::Frame { .. })));
    }
}
