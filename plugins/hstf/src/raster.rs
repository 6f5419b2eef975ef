//! RGB8 rasters and the two resampling filters.
//!
//! Bilinear weights are fixed-point: the fraction along each axis is rounded to
//! 1/[`WEIGHT_ONE`] (11 bits, as OpenCV's `INTER_LINEAR`), the four-neighbour mix is exact integer
//! arithmetic and rounded to nearest once at the end. Integer weights make a tile row a short
//! run of multiply-adds the compiler vectorises, and let another implementation reproduce every
//! output byte without matching floating-point evaluation order.

/// Resampling filter.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Filter {
    /// The source pixel that contains the sample point.
    Nearest,
    /// Bilinear between the four nearest pixel centres, edges clamped, with 11-bit fixed-point
    /// weights, rounded to nearest; no antialiasing when shrinking.
    Bilinear,
}

/// Bits of a bilinear weight's fraction.
pub const WEIGHT_BITS: u32 = 11;
/// The weight that takes all of the second pixel.
pub const WEIGHT_ONE: u32 = 1 << WEIGHT_BITS;
/// Rounding term of the two-axis mix (whose scale is `WEIGHT_ONE²`).
const ROUND: u32 = 1 << (2 * WEIGHT_BITS - 1);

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

    #[inline]
    fn px(&self, row: usize, col: usize) -> [u8; 3] {
        let i = 3 * (row * self.width + col);
        [self.data[i], self.data[i + 1], self.data[i + 2]]
    }

    /// Sample at continuous pixel coordinates `(u, v)` (pixel `(r, c)` covers `[c, c+1) × [r, r+1)`).
    #[inline]
    pub fn nearest(&self, u: f64, v: f64) -> [u8; 3] {
        self.sample(u, v, Filter::Nearest)
    }

    #[inline]
    pub fn bilinear(&self, u: f64, v: f64) -> [u8; 3] {
        self.sample(u, v, Filter::Bilinear)
    }

    #[inline]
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
/// and `i1` (edges clamped) mixed with weight `w / WEIGHT_ONE` on `i1`. Nearest is the case
/// `i0 = i1`, `w = 0`.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Tap {
    pub i0: usize,
    pub i1: usize,
    pub w: u32,
}

impl Tap {
    #[inline]
    pub fn new(coord: f64, n: usize, filter: Filter) -> Tap {
        let clamp = |p: f64| (p.max(0.0) as usize).min(n - 1);
        match filter {
            Filter::Nearest => {
                let i = clamp(coord);
                Tap { i0: i, i1: i, w: 0 }
            }
            Filter::Bilinear => {
                // Pixel centres sit at half-integers: shift so that integer positions are centres.
                let x = coord - 0.5;
                let x0 = x.floor();
                Tap {
                    i0: clamp(x0),
                    i1: clamp(x0 + 1.0),
                    // x − x0 is in [0, 1): the weight is in 0..=WEIGHT_ONE.
                    w: ((x - x0) * WEIGHT_ONE as f64 + 0.5).floor() as u32,
                }
            }
        }
    }
}

/// One axis of the mix: `a·(WEIGHT_ONE − w) + b·w` (at most 255·2¹¹).
#[inline]
fn lerp(a: u8, b: u8, w: u32) -> u32 {
    a as u32 * (WEIGHT_ONE - w) + b as u32 * w
}

/// The second axis of the mix on two first-axis results, rounded to nearest (at most 255·2²², no
/// overflow in u32).
#[inline]
fn finish(top: u32, bottom: u32, w: u32) -> u8 {
    ((top * (WEIGHT_ONE - w) + bottom * w + ROUND) >> (2 * WEIGHT_BITS)) as u8
}

/// Bilinear mix of the four neighbours (top-left, top-right, bottom-left, bottom-right) with
/// fixed-point weights, rounded to nearest.
#[inline]
pub fn blend(a: [u8; 3], b: [u8; 3], c: [u8; 3], d: [u8; 3], wx: u32, wy: u32) -> [u8; 3] {
    let mut out = [0u8; 3];
    for k in 0..3 {
        out[k] = finish(lerp(a[k], b[k], wx), lerp(c[k], d[k], wx), wy);
    }
    out
}

/// The sampling taps of a run of output columns, one per output byte (column × channel): the
/// byte offsets of the two source bytes mixed into it and the weight of the second. Per byte
/// rather than per pixel, so that a row is one uniform run that vector gathers can take.
#[derive(Debug, Clone, Default)]
pub struct ColumnTaps {
    off0: Vec<i32>,
    off1: Vec<i32>,
    w: Vec<i32>,
    /// The largest offset: reading 4 bytes at every offset stays inside a row slice that has at
    /// least `max_off + 4` bytes.
    max_off: usize,
}

impl ColumnTaps {
    pub fn new(taps: impl IntoIterator<Item = Tap>) -> ColumnTaps {
        let mut c = ColumnTaps::default();
        for t in taps {
            for k in 0..3 {
                let (o0, o1) = (3 * t.i0 + k, 3 * t.i1 + k);
                c.max_off = c.max_off.max(o0).max(o1);
                c.off0.push(o0 as i32);
                c.off1.push(o1 as i32);
                c.w.push(t.w as i32);
            }
        }
        c
    }

    /// Output columns.
    pub fn len(&self) -> usize {
        self.w.len() / 3
    }

    pub fn is_empty(&self) -> bool {
        self.w.is_empty()
    }

    /// First-axis mix of one source row at every output byte. `line` starts at the row's first
    /// pixel and may run past the row (into the rest of the buffer): the vector path reads 4
    /// bytes at each offset and is taken only when that stays inside `line`.
    fn horizontal(&self, line: &[u8], out: &mut [u32]) {
        #[cfg(target_arch = "x86_64")]
        if self.max_off + 4 <= line.len() && simd::avx2() {
            // SAFETY: AVX2 is present, and every 4-byte read at an offset is inside `line`.
            unsafe { simd::horizontal(self, line, out) };
            return;
        }
        self.horizontal_scalar(line, out, 0);
    }

    fn horizontal_scalar(&self, line: &[u8], out: &mut [u32], from: usize) {
        for (((dst, &o0), &o1), &w) in out[from..]
            .iter_mut()
            .zip(&self.off0[from..])
            .zip(&self.off1[from..])
            .zip(&self.w[from..])
        {
            *dst = lerp(line[o0 as usize], line[o1 as usize], w as u32);
        }
    }
}

/// Second-axis mix of a whole row.
fn finish_row(top: &[u32], bottom: &[u32], w: u32, out: &mut [u8]) {
    for ((dst, &t), &b) in out.iter_mut().zip(top).zip(bottom) {
        *dst = finish(t, b, w);
    }
}

#[cfg(target_arch = "x86_64")]
pub(crate) mod simd {
    //! The same integer arithmetic with AVX2: gathers for the first axis, and the second axis
    //! compiled for AVX2 (the baseline x86-64 target has no 32-bit vector multiply).
    use super::{finish_row, ColumnTaps, WEIGHT_BITS};
    use std::arch::x86_64::*;

    /// Whether the AVX2 paths may run (the crate's one place that asks).
    pub(crate) fn avx2() -> bool {
        std::is_x86_feature_detected!("avx2")
    }

    /// # Safety
    /// AVX2 must be present and `taps.max_off + 4 <= line.len()`.
    #[target_feature(enable = "avx2")]
    pub(super) unsafe fn horizontal(taps: &ColumnTaps, line: &[u8], out: &mut [u32]) {
        let n = taps.w.len().min(out.len());
        let base = line.as_ptr() as *const i32;
        let low_byte = _mm256_set1_epi32(0xff);
        let mut j = 0;
        while j + 8 <= n {
            let o0 = _mm256_loadu_si256(taps.off0.as_ptr().add(j) as *const __m256i);
            let o1 = _mm256_loadu_si256(taps.off1.as_ptr().add(j) as *const __m256i);
            let w = _mm256_loadu_si256(taps.w.as_ptr().add(j) as *const __m256i);
            let a = _mm256_and_si256(_mm256_i32gather_epi32::<1>(base, o0), low_byte);
            let b = _mm256_and_si256(_mm256_i32gather_epi32::<1>(base, o1), low_byte);
            // a·(ONE − w) + b·w = a·ONE + (b − a)·w, exact in i32 (|·| < 2²⁰).
            let v = _mm256_add_epi32(
                _mm256_slli_epi32::<{ WEIGHT_BITS as i32 }>(a),
                _mm256_mullo_epi32(_mm256_sub_epi32(b, a), w),
            );
            _mm256_storeu_si256(out.as_mut_ptr().add(j) as *mut __m256i, v);
            j += 8;
        }
        taps.horizontal_scalar(line, out, j);
    }

    /// # Safety
    /// AVX2 must be present.
    #[target_feature(enable = "avx2")]
    pub(super) unsafe fn finish(top: &[u32], bottom: &[u32], w: u32, out: &mut [u8]) {
        finish_row(top, bottom, w, out)
    }
}

/// Renders rows of a resampled image one at a time, mixing each sampled source row along x once
/// and keeping the last two: consecutive output rows usually read the same source rows.
pub struct RowRenderer<'a> {
    src: RgbRect<'a>,
    cols: &'a ColumnTaps,
    rows: [Option<usize>; 2],
    mixed: [Vec<u32>; 2],
}

impl<'a> RowRenderer<'a> {
    pub fn new(src: RgbRect<'a>, cols: &'a ColumnTaps) -> RowRenderer<'a> {
        let n = 3 * cols.len();
        RowRenderer {
            src,
            cols,
            rows: [None, None],
            mixed: [vec![0; n], vec![0; n]],
        }
    }

    /// The slot holding source row `row` mixed along x, computing it into a slot other than
    /// `keep` when it is not there.
    fn slot(&mut self, row: usize, keep: Option<usize>) -> usize {
        if let Some(s) = self.rows.iter().position(|&r| r == Some(row)) {
            return s;
        }
        let s = if keep == Some(0) { 1 } else { 0 };
        let base = 3 * ((self.src.row0 + row) * self.src.stride + self.src.col0);
        self.cols
            .horizontal(&self.src.data[base..], &mut self.mixed[s]);
        self.rows[s] = Some(row);
        s
    }

    /// One output row (`3 · cols.len()` bytes) sampled at the vertical tap `row`.
    pub fn render(&mut self, row: Tap, out: &mut [u8]) {
        let s0 = self.slot(row.i0, None);
        let s1 = if row.i1 == row.i0 {
            s0
        } else {
            self.slot(row.i1, Some(s0))
        };
        let (top, bottom) = (&self.mixed[s0], &self.mixed[s1]);
        #[cfg(target_arch = "x86_64")]
        if simd::avx2() {
            // SAFETY: AVX2 is present.
            unsafe { simd::finish(top, bottom, row.w, out) };
            return;
        }
        finish_row(top, bottom, row.w, out);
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
