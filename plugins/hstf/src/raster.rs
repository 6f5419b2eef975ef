//! RGB8 rasters and the two resampling filters.

/// Resampling filter.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Filter {
    /// The source pixel that contains the sample point.
    Nearest,
    /// Bilinear between the four nearest pixel centres, edges clamped, rounded to nearest; no
    /// antialiasing when shrinking.
    Bilinear,
}

/// A borrowed, tightly packed RGB8 image (`height × width × 3`, row-major).
#[derive(Debug, Clone, Copy)]
pub struct RgbImage<'a> {
    pub width: usize,
    pub height: usize,
    pub data: &'a [u8],
}

impl<'a> RgbImage<'a> {
    pub fn new(width: usize, height: usize, data: &'a [u8]) -> RgbImage<'a> {
        RgbImage {
            width,
            height,
            data,
        }
    }

    fn px(&self, row: usize, col: usize) -> [u8; 3] {
        let i = 3 * (row * self.width + col);
        [self.data[i], self.data[i + 1], self.data[i + 2]]
    }

    /// Sample at continuous pixel coordinates `(u, v)` (pixel `(r, c)` covers `[c, c+1) × [r, r+1)`).
    pub fn nearest(&self, u: f64, v: f64) -> [u8; 3] {
        let c = (u.max(0.0) as usize).min(self.width - 1);
        let r = (v.max(0.0) as usize).min(self.height - 1);
        self.px(r, c)
    }

    pub fn bilinear(&self, u: f64, v: f64) -> [u8; 3] {
        bilinear(u, v, self.width, self.height, |r, c| self.px(r, c))
    }
}

/// A rectangle inside a larger RGB8 buffer of `stride` pixels per row. Sampling outside the
/// rectangle is not possible: coordinates are clamped to its edge.
#[derive(Debug, Clone, Copy)]
pub struct RgbRect<'a> {
    pub data: &'a [u8],
    pub stride: usize,
    pub row0: usize,
    pub col0: usize,
    pub rows: usize,
    pub cols: usize,
}

impl RgbRect<'_> {
    fn px(&self, row: usize, col: usize) -> [u8; 3] {
        let i = 3 * ((self.row0 + row) * self.stride + self.col0 + col);
        [self.data[i], self.data[i + 1], self.data[i + 2]]
    }

    pub fn sample(&self, u: f64, v: f64, filter: Filter) -> [u8; 3] {
        match filter {
            Filter::Nearest => {
                let c = (u.max(0.0) as usize).min(self.cols - 1);
                let r = (v.max(0.0) as usize).min(self.rows - 1);
                self.px(r, c)
            }
            Filter::Bilinear => bilinear(u, v, self.cols, self.rows, |r, c| self.px(r, c)),
        }
    }

    /// Copies the rectangle into a packed `rows × cols × 3` buffer.
    pub fn copy_to(&self, out: &mut [u8]) {
        for (i, dst) in out
            .chunks_exact_mut(3 * self.cols)
            .take(self.rows)
            .enumerate()
        {
            let a = 3 * ((self.row0 + i) * self.stride + self.col0);
            dst.copy_from_slice(&self.data[a..a + 3 * self.cols]);
        }
    }
}

fn bilinear(
    u: f64,
    v: f64,
    width: usize,
    height: usize,
    px: impl Fn(usize, usize) -> [u8; 3],
) -> [u8; 3] {
    // Pixel centres sit at half-integers: shift so that integer positions are centres.
    let x = u - 0.5;
    let y = v - 0.5;
    let x0 = x.floor();
    let y0 = y.floor();
    let fx = x - x0;
    let fy = y - y0;
    let clamp = |p: f64, n: usize| (p.max(0.0) as usize).min(n - 1);
    let (c0, c1) = (clamp(x0, width), clamp(x0 + 1.0, width));
    let (r0, r1) = (clamp(y0, height), clamp(y0 + 1.0, height));
    let (a, b, c, d) = (px(r0, c0), px(r0, c1), px(r1, c0), px(r1, c1));
    let mut out = [0u8; 3];
    for k in 0..3 {
        let top = a[k] as f64 * (1.0 - fx) + b[k] as f64 * fx;
        let bottom = c[k] as f64 * (1.0 - fx) + d[k] as f64 * fx;
        let value = top * (1.0 - fy) + bottom * fy;
        out[k] = (value + 0.5).clamp(0.0, 255.0) as u8;
    }
    out
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn bilinear_interpolates_between_centres_and_clamps_edges() {
        // 2×1 image: black, white.
        let data = [0, 0, 0, 255, 255, 255];
        let img = RgbImage::new(2, 1, &data);
        assert_eq!(img.bilinear(0.5, 0.5), [0, 0, 0], "at the first centre");
        assert_eq!(
            img.bilinear(1.5, 0.5),
            [255, 255, 255],
            "at the second centre"
        );
        assert_eq!(
            img.bilinear(1.0, 0.5),
            [128, 128, 128],
            "halfway: 127.5 rounds up"
        );
        assert_eq!(
            img.bilinear(0.1, 0.9),
            [0, 0, 0],
            "clamped at the left edge"
        );
        assert_eq!(img.nearest(1.99, 0.0), [255, 255, 255]);
        assert_eq!(img.nearest(0.99, 0.0), [0, 0, 0]);
    }
}
