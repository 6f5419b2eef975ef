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
        self.sample(u, v, Filter::Nearest)
    }

    pub fn bilinear(&self, u: f64, v: f64) -> [u8; 3] {
        self.sample(u, v, Filter::Bilinear)
    }

    pub fn sample(&self, u: f64, v: f64, filter: Filter) -> [u8; 3] {
        let (x, y) = (
            Tap::new(u, self.width, filter),
            Tap::new(v, self.height, filter),
        );
        blend(
            self.px(y.i0, x.i0),
            self.px(y.i0, x.i1),
            self.px(y.i1, x.i0),
            self.px(y.i1, x.i1),
            x.w,
            y.w,
        )
    }
}

/// Where a sample at one continuous coordinate reads along one axis of `n` pixels: pixels `i0`
/// and `i1` (edges clamped) mixed with weight `w` on `i1`. Nearest is the case `i0 = i1`, `w = 0`.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Tap {
    pub i0: usize,
    pub i1: usize,
    pub w: f64,
}

impl Tap {
    pub fn new(coord: f64, n: usize, filter: Filter) -> Tap {
        let clamp = |p: f64| (p.max(0.0) as usize).min(n - 1);
        match filter {
            Filter::Nearest => {
                let i = clamp(coord);
                Tap {
                    i0: i,
                    i1: i,
                    w: 0.0,
                }
            }
            Filter::Bilinear => {
                // Pixel centres sit at half-integers: shift so that integer positions are centres.
                let x = coord - 0.5;
                let x0 = x.floor();
                Tap {
                    i0: clamp(x0),
                    i1: clamp(x0 + 1.0),
                    w: x - x0,
                }
            }
        }
    }
}

/// Bilinear mix of the four neighbours (top-left, top-right, bottom-left, bottom-right), rounded
/// to nearest.
#[inline]
pub fn blend(a: [u8; 3], b: [u8; 3], c: [u8; 3], d: [u8; 3], fx: f64, fy: f64) -> [u8; 3] {
    let mut out = [0u8; 3];
    for k in 0..3 {
        let top = a[k] as f64 * (1.0 - fx) + b[k] as f64 * fx;
        let bottom = c[k] as f64 * (1.0 - fx) + d[k] as f64 * fx;
        let value = top * (1.0 - fy) + bottom * fy;
        out[k] = (value + 0.5).clamp(0.0, 255.0) as u8;
    }
    out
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
    #[inline]
    fn px(&self, row: usize, col: usize) -> [u8; 3] {
        let i = 3 * ((self.row0 + row) * self.stride + self.col0 + col);
        [self.data[i], self.data[i + 1], self.data[i + 2]]
    }

    /// Sample at continuous coordinates relative to the rectangle.
    pub fn sample(&self, u: f64, v: f64, filter: Filter) -> [u8; 3] {
        let (x, y) = (
            Tap::new(u, self.cols, filter),
            Tap::new(v, self.rows, filter),
        );
        blend(
            self.px(y.i0, x.i0),
            self.px(y.i0, x.i1),
            self.px(y.i1, x.i0),
            self.px(y.i1, x.i1),
            x.w,
            y.w,
        )
    }

    /// One output row: `out[c] = sample(u_c, v)` for precomputed column taps (`None` = zero).
    pub fn sample_row(&self, row: Tap, cols: &[Option<Tap>], out: &mut [u8]) {
        let base0 = 3 * ((self.row0 + row.i0) * self.stride + self.col0);
        let base1 = 3 * ((self.row0 + row.i1) * self.stride + self.col0);
        let line0 = &self.data[base0..base0 + 3 * self.cols];
        let line1 = &self.data[base1..base1 + 3 * self.cols];
        let at = |line: &[u8], i: usize| [line[3 * i], line[3 * i + 1], line[3 * i + 2]];
        for (dst, tap) in out.chunks_exact_mut(3).zip(cols) {
            match tap {
                None => dst.fill(0),
                Some(x) => dst.copy_from_slice(&blend(
                    at(line0, x.i0),
                    at(line0, x.i1),
                    at(line1, x.i0),
                    at(line1, x.i1),
                    x.w,
                    row.w,
                )),
            }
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
