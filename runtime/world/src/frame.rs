//! Plain RGB8 images, the currency between the world and the navigator.

use std::path::Path;

use crate::error::WorldError;

/// A row-major RGB8 image: pixel (col, row) starts at byte `3 * (row * width + col)`.
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct RgbFrame {
    pub width: u32,
    pub height: u32,
    pub data: Vec<u8>,
}

impl RgbFrame {
    /// A black frame.
    pub fn new(width: u32, height: u32) -> Self {
        Self::filled(width, height, [0, 0, 0])
    }

    pub fn filled(width: u32, height: u32, rgb: [u8; 3]) -> Self {
        let n = width as usize * height as usize;
        let mut data = Vec::with_capacity(n * 3);
        for _ in 0..n {
            data.extend_from_slice(&rgb);
        }
        Self {
            width,
            height,
            data,
        }
    }

    /// Wraps raw bytes, checking that they hold exactly `width * height` pixels.
    pub fn from_raw(width: u32, height: u32, data: Vec<u8>) -> Result<Self, WorldError> {
        let expected = width as usize * height as usize * 3;
        if data.len() != expected {
            return Err(WorldError::InvalidArgument {
                what: "RgbFrame data".into(),
                expected: format!("{expected} bytes for {width}x{height} RGB8"),
                found: format!("{} bytes", data.len()),
            });
        }
        Ok(Self {
            width,
            height,
            data,
        })
    }

    /// Bytes per row.
    pub fn stride(&self) -> usize {
        3 * self.width as usize
    }

    pub fn get(&self, col: u32, row: u32) -> [u8; 3] {
        let i = 3 * (row as usize * self.width as usize + col as usize);
        [self.data[i], self.data[i + 1], self.data[i + 2]]
    }

    pub fn put(&mut self, col: u32, row: u32, rgb: [u8; 3]) {
        let i = 3 * (row as usize * self.width as usize + col as usize);
        self.data[i..i + 3].copy_from_slice(&rgb);
    }

    pub fn into_rgb_image(self) -> image::RgbImage {
        image::RgbImage::from_raw(self.width, self.height, self.data)
            .expect("RgbFrame invariant: data holds width*height*3 bytes")
    }

    pub fn to_rgb_image(&self) -> image::RgbImage {
        self.clone().into_rgb_image()
    }

    /// Box-filter downscale by an integer factor (for overview renders).
    pub fn downscale(&self, factor: u32) -> RgbFrame {
        let factor = factor.max(1);
        let w = (self.width / factor).max(1);
        let h = (self.height / factor).max(1);
        let mut out = RgbFrame::new(w, h);
        for r in 0..h {
            for c in 0..w {
                let mut acc = [0u32; 3];
                let mut n = 0u32;
                for dr in 0..factor {
                    for dc in 0..factor {
                        let (sc, sr) = (c * factor + dc, r * factor + dr);
                        if sc < self.width && sr < self.height {
                            let p = self.get(sc, sr);
                            for k in 0..3 {
                                acc[k] += p[k] as u32;
                            }
                            n += 1;
                        }
                    }
                }
                let n = n.max(1);
                out.put(
                    c,
                    r,
                    [(acc[0] / n) as u8, (acc[1] / n) as u8, (acc[2] / n) as u8],
                );
            }
        }
        out
    }

    /// Writes the frame as PNG.
    pub fn save_png(&self, path: &Path) -> Result<(), WorldError> {
        image::save_buffer_with_format(
            path,
            &self.data,
            self.width,
            self.height,
            image::ExtendedColorType::Rgb8,
            image::ImageFormat::Png,
        )
        .map_err(|e| WorldError::Image {
            path: path.display().to_string(),
            message: e.to_string(),
        })
    }
}

impl From<RgbFrame> for image::RgbImage {
    fn from(f: RgbFrame) -> Self {
        f.into_rgb_image()
    }
}

impl From<image::RgbImage> for RgbFrame {
    fn from(img: image::RgbImage) -> Self {
        let (width, height) = img.dimensions();
        RgbFrame {
            width,
            height,
            data: img.into_raw(),
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn round_trip_through_image() {
        let mut f = RgbFrame::new(3, 2);
        f.put(2, 1, [1, 2, 3]);
        let img: image::RgbImage = f.clone().into();
        assert_eq!(img.get_pixel(2, 1).0, [1, 2, 3]);
        assert_eq!(RgbFrame::from(img), f);
        assert_eq!(f.stride(), 9);
    }

    #[test]
    fn from_raw_checks_length() {
        assert!(RgbFrame::from_raw(2, 2, vec![0; 11]).is_err());
        assert!(RgbFrame::from_raw(2, 2, vec![0; 12]).is_ok());
    }
}
