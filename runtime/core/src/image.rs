//! Camera images as hosts hand them over (RGB8 rows with a stride) and their conversion into the
//! vision graph's normalised NCHW input, following the bundle's preprocessing.

use crate::error::{Error, Result};
use crate::manifest::{ImagePreprocess, ResizeFilter};

/// A borrowed RGB8 image: `height` rows of `stride` bytes, each starting with `width` RGB pixels.
#[derive(Debug, Clone, Copy)]
pub struct ImageView<'a> {
    pub width: usize,
    pub height: usize,
    pub stride: usize,
    pub data: &'a [u8],
}

impl<'a> ImageView<'a> {
    /// Checks the geometry against the buffer so that no later access can go out of bounds.
    pub fn new(
        width: usize,
        height: usize,
        stride: usize,
        data: &'a [u8],
    ) -> Result<ImageView<'a>> {
        let bad = |expected: String, found: String| Error::InvalidInput {
            what: "image".into(),
            expected,
            found,
        };
        if width == 0 || height == 0 {
            return Err(bad("a non-empty image".into(), format!("{width}×{height}")));
        }
        let row = width.checked_mul(3).ok_or_else(|| {
            bad(
                "a width whose row fits in memory".into(),
                format!("width {width}"),
            )
        })?;
        if stride < row {
            return Err(bad(
                format!(
                    "a row stride of at least {} bytes (3 × width {width})",
                    width * 3
                ),
                format!("stride {stride}"),
            ));
        }
        let need = stride
            .checked_mul(height - 1)
            .and_then(|n| n.checked_add(row))
            .ok_or_else(|| {
                bad(
                    "an image geometry whose size fits in memory".into(),
                    format!("{width}×{height} with stride {stride}"),
                )
            })?;
        if data.len() < need {
            return Err(bad(
                format!("at least {need} bytes for {width}×{height} RGB8 with stride {stride}"),
                format!("{} bytes", data.len()),
            ));
        }
        Ok(ImageView {
            width,
            height,
            stride,
            data,
        })
    }

    /// A tightly packed image (`stride = 3 · width`).
    pub fn packed(width: usize, height: usize, data: &'a [u8]) -> Result<ImageView<'a>> {
        ImageView::new(width, height, width * 3, data)
    }
}

/// Resizes (bilinear with half-pixel centres, or nearest) and normalises into `out`, laid out as
/// [3, height, width]. `out` is reused across calls so the hot loop does not allocate.
pub fn preprocess_into(img: &ImageView<'_>, pp: &ImagePreprocess, out: &mut Vec<f32>) {
    out.clear();
    out.resize(3 * pp.width as usize * pp.height as usize, 0.0);
    preprocess_to(img, pp, out);
}

/// [`preprocess_into`] into a slice of exactly 3 × width × height values (one image of a batch).
///
/// The arithmetic is the per-pixel rule's, operation for operation (the tests compare the bits),
/// arranged so that each output row is a few contiguous loops: the bilinear filter's taps are
/// computed once per column, and each source row is mixed along x once and kept for the next
/// output row that reads it.
pub fn preprocess_to(img: &ImageView<'_>, pp: &ImagePreprocess, out: &mut [f32]) {
    preprocess_with(RowLoops::detect(), img, pp, out)
}

fn preprocess_with(loops: RowLoops, img: &ImageView<'_>, pp: &ImagePreprocess, out: &mut [f32]) {
    let (w, h) = (pp.width as usize, pp.height as usize);
    let plane = w * h;
    assert_eq!(out.len(), 3 * plane, "preprocess_to: output slice length");
    let inv_std = [1.0 / pp.std[0], 1.0 / pp.std[1], 1.0 / pp.std[2]];
    let mean = pp.mean;
    let (r_out, rest) = out.split_at_mut(plane);
    let (g_out, b_out) = rest.split_at_mut(plane);
    let row = |y: usize| &img.data[y * img.stride..y * img.stride + img.width * 3];
    let out_rows = r_out
        .chunks_exact_mut(w.max(1))
        .zip(g_out.chunks_exact_mut(w.max(1)))
        .zip(b_out.chunks_exact_mut(w.max(1)))
        .take(h);
    if img.width == w && img.height == h {
        // Same size: both filters sample each pixel exactly (bilinear weights are 1 and 0).
        for (y, ((r, g), b)) in out_rows.enumerate() {
            loops.normalise([r, g, b], row(y), mean, inv_std);
        }
        return;
    }
    let sx = img.width as f32 / w as f32;
    let sy = img.height as f32 / h as f32;
    SCRATCH.with_borrow_mut(|scratch| match pp.resize_filter {
        ResizeFilter::Nearest => {
            scratch.columns.clear();
            scratch
                .columns
                .extend((0..w).map(|x| 3 * (((x as f32 + 0.5) * sx) as usize).min(img.width - 1)));
            for (y, ((r, g), b)) in out_rows.enumerate() {
                let src = row((((y as f32 + 0.5) * sy) as usize).min(img.height - 1));
                for (((&c, r), g), b) in scratch
                    .columns
                    .iter()
                    .zip(r)
                    .zip(g.iter_mut())
                    .zip(b.iter_mut())
                {
                    *r = (src[c] as f32 - mean[0]) * inv_std[0];
                    *g = (src[c + 1] as f32 - mean[1]) * inv_std[1];
                    *b = (src[c + 2] as f32 - mean[2]) * inv_std[2];
                }
            }
        }
        ResizeFilter::Bilinear => {
            scratch.taps.set(w, |x| {
                let fx = ((x as f32 + 0.5) * sx - 0.5).clamp(0.0, (img.width - 1) as f32);
                let (x0, tx) = (fx.floor() as usize, fx - fx.floor());
                (x0, (x0 + 1).min(img.width - 1), tx)
            });
            scratch.source.resize(3 * img.width, 0.0);
            let Scratch {
                taps,
                mixed,
                source,
                ..
            } = scratch;
            for m in mixed.iter_mut() {
                m.row = usize::MAX;
                m.values.resize(3 * w, 0.0);
            }
            for (y, ((r, g), b)) in out_rows.enumerate() {
                let fy = ((y as f32 + 0.5) * sy - 0.5).clamp(0.0, (img.height - 1) as f32);
                let (y0, ty) = (fy.floor() as usize, fy - fy.floor());
                let y1 = (y0 + 1).min(img.height - 1);
                // Slot 0 holds row y0 and slot 1 row y1; rows only move down the image.
                if mixed[0].row != y0 {
                    if mixed[1].row == y0 {
                        mixed.swap(0, 1);
                    } else {
                        mixed[0].mix(y0, row(y0), taps, source, loops);
                    }
                }
                if mixed[1].row != y1 {
                    mixed[1].mix(y1, row(y1), taps, source, loops);
                }
                let (top, bottom) = (&mixed[0].values, &mixed[1].values);
                for (k, out) in [r, g, b].into_iter().enumerate() {
                    let (top, bottom) = (&top[k * w..(k + 1) * w], &bottom[k * w..(k + 1) * w]);
                    loops.blend(out, (top, bottom), ty, mean[k], inv_std[k]);
                }
            }
        }
    });
}

/// The row loops of [`preprocess_to`], compiled for AVX2 where the CPU has it: eight lanes
/// instead of the baseline's four. Each lane does the portable loop's operations in its order
/// (nothing is fused or reassociated), so the values are the same bits.
#[derive(Debug, Clone, Copy)]
enum RowLoops {
    Portable,
    #[cfg(target_arch = "x86_64")]
    Avx2,
}

impl RowLoops {
    fn detect() -> RowLoops {
        #[cfg(target_arch = "x86_64")]
        if std::is_x86_feature_detected!("avx2") {
            return RowLoops::Avx2;
        }
        RowLoops::Portable
    }

    /// One row of RGB pixels into the three planes' rows, normalised.
    fn normalise(self, planes: [&mut [f32]; 3], pixels: &[u8], mean: [f32; 3], inv_std: [f32; 3]) {
        match self {
            RowLoops::Portable => normalise_row(planes, pixels, mean, inv_std),
            // SAFETY: `detect` saw AVX2 on this CPU.
            #[cfg(target_arch = "x86_64")]
            RowLoops::Avx2 => unsafe { normalise_row_avx2(planes, pixels, mean, inv_std) },
        }
    }

    /// One plane's row mixed along x: `out[x] = plane[first[x]] · (1 − t) + plane[second[x]] · t`.
    fn interpolate(self, out: &mut [f32], plane: &[f32], taps: &Taps) {
        match self {
            RowLoops::Portable => interpolate_row(out, plane, taps),
            // SAFETY: as in `normalise`; the vector loads are checked against `plane`'s length.
            #[cfg(target_arch = "x86_64")]
            RowLoops::Avx2 => unsafe { interpolate_row_avx2(out, plane, taps) },
        }
    }

    /// One output row of one plane: two rows mixed along x, mixed along y, normalised.
    fn blend(self, out: &mut [f32], rows: (&[f32], &[f32]), ty: f32, mean: f32, inv_std: f32) {
        match self {
            RowLoops::Portable => blend_rows(out, rows, ty, mean, inv_std),
            // SAFETY: as in `normalise`.
            #[cfg(target_arch = "x86_64")]
            RowLoops::Avx2 => unsafe { blend_rows_avx2(out, rows, ty, mean, inv_std) },
        }
    }
}

#[inline(always)]
fn normalise_row([r, g, b]: [&mut [f32]; 3], pixels: &[u8], mean: [f32; 3], inv_std: [f32; 3]) {
    let pixels = pixels.chunks_exact(3);
    for (((p, r), g), b) in pixels.zip(r).zip(g.iter_mut()).zip(b.iter_mut()) {
        *r = (p[0] as f32 - mean[0]) * inv_std[0];
        *g = (p[1] as f32 - mean[1]) * inv_std[1];
        *b = (p[2] as f32 - mean[2]) * inv_std[2];
    }
}

#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2")]
unsafe fn normalise_row_avx2(
    planes: [&mut [f32]; 3],
    pixels: &[u8],
    mean: [f32; 3],
    inv_std: [f32; 3],
) {
    normalise_row(planes, pixels, mean, inv_std)
}

fn interpolate_row(out: &mut [f32], plane: &[f32], taps: &Taps) {
    let weights = taps.first_weight.iter().zip(&taps.second_weight);
    let columns = taps.first.iter().zip(&taps.second);
    for ((o, (&a, &c)), (&wa, &wc)) in out.iter_mut().zip(columns).zip(weights) {
        *o = plane[a as usize] * wa + plane[c as usize] * wc;
    }
}

/// [`interpolate_row`] eight columns at a time. The taps only move right, so eight columns'
/// pixels usually lie within 16 of the first: two loads of the plane hold them, and a permute
/// of each plus a blend put each lane's pixel in place (AVX2 gathers were hardly faster than the
/// portable loop on Zen 5).
/// A group whose pixels spread wider (a shrink by more than about 1.8) is mixed one by one.
#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2")]
unsafe fn interpolate_row_avx2(out: &mut [f32], plane: &[f32], taps: &Taps) {
    use std::arch::x86_64::*;
    let w = out.len();
    assert!(taps.first.len() == w && taps.second.len() == w);
    assert!(taps.first_weight.len() == w && taps.second_weight.len() == w);
    let seven = _mm256_set1_epi32(7);
    // The lane's pixel from the window [low, high] at `index` (0 – 15).
    let pick = |low: __m256, high: __m256, index: __m256i| {
        let from_high = _mm256_castsi256_ps(_mm256_cmpgt_epi32(index, seven));
        _mm256_blendv_ps(
            _mm256_permutevar8x32_ps(low, index),
            _mm256_permutevar8x32_ps(high, index),
            from_high,
        )
    };
    let mut x = 0;
    while x < w {
        let base = taps.first[x] as usize;
        // Both loads stay inside `plane`, whatever the taps hold.
        let fits = x + 8 <= w
            && plane.len() >= 16
            && base <= plane.len() - 16
            && (taps.second[x + 7] as usize) < base + 16;
        if !fits {
            let (a, c) = (taps.first[x] as usize, taps.second[x] as usize);
            out[x] = plane[a] * taps.first_weight[x] + plane[c] * taps.second_weight[x];
            x += 1;
            continue;
        }
        let window = plane.as_ptr().add(base);
        let (low, high) = (_mm256_loadu_ps(window), _mm256_loadu_ps(window.add(8)));
        let offset = _mm256_set1_epi32(base as i32);
        let index = |v: &[i32]| {
            _mm256_sub_epi32(
                _mm256_loadu_si256(v.as_ptr().add(x) as *const __m256i),
                offset,
            )
        };
        let a = pick(low, high, index(&taps.first));
        let c = pick(low, high, index(&taps.second));
        let v = _mm256_add_ps(
            _mm256_mul_ps(a, _mm256_loadu_ps(taps.first_weight.as_ptr().add(x))),
            _mm256_mul_ps(c, _mm256_loadu_ps(taps.second_weight.as_ptr().add(x))),
        );
        _mm256_storeu_ps(out.as_mut_ptr().add(x), v);
        x += 8;
    }
}

#[inline(always)]
fn blend_rows(out: &mut [f32], (top, bottom): (&[f32], &[f32]), ty: f32, mean: f32, inv_std: f32) {
    for ((o, &t), &u) in out.iter_mut().zip(top).zip(bottom) {
        let v = t * (1.0 - ty) + u * ty;
        *o = (v - mean) * inv_std;
    }
}

#[cfg(target_arch = "x86_64")]
#[target_feature(enable = "avx2")]
unsafe fn blend_rows_avx2(
    out: &mut [f32],
    rows: (&[f32], &[f32]),
    ty: f32,
    mean: f32,
    inv_std: f32,
) {
    blend_rows(out, rows, ty, mean, inv_std)
}

/// Per-thread buffers of [`preprocess_to`], kept so that a step allocates nothing.
#[derive(Default)]
struct Scratch {
    /// Nearest: the byte offset of each output column's source pixel.
    columns: Vec<usize>,
    /// Bilinear: per output column, the two source pixels and their weights.
    taps: Taps,
    /// Bilinear: the source row being mixed, as planes of red, green, blue.
    source: Vec<f32>,
    /// Bilinear: two source rows mixed along x, as planes of red, green, blue.
    mixed: [MixedRow; 2],
}

/// The bilinear filter's taps along x, one entry per output column in each vector.
#[derive(Default)]
struct Taps {
    /// The first source pixel's column, and the second's (the same at the right edge).
    first: Vec<i32>,
    second: Vec<i32>,
    /// `1 − t` and `t`: the weights of the first and the second pixel.
    first_weight: Vec<f32>,
    second_weight: Vec<f32>,
}

impl Taps {
    fn set(&mut self, w: usize, tap: impl Fn(usize) -> (usize, usize, f32)) {
        self.first.clear();
        self.second.clear();
        self.first_weight.clear();
        self.second_weight.clear();
        for x in 0..w {
            let (x0, x1, tx) = tap(x);
            // Image sides are far below 2³¹ pixels (an RGB row of that many would not fit).
            self.first.push(x0 as i32);
            self.second.push(x1 as i32);
            self.first_weight.push(1.0 - tx);
            self.second_weight.push(tx);
        }
    }
}

#[derive(Default)]
struct MixedRow {
    row: usize,
    values: Vec<f32>,
}

impl MixedRow {
    /// Source row `y` (`src`, RGB) mixed along x into the row's planes; `source` holds the row
    /// as planes meanwhile.
    fn mix(&mut self, y: usize, src: &[u8], taps: &Taps, source: &mut [f32], loops: RowLoops) {
        let (w, src_w) = (taps.first.len(), source.len() / 3);
        let (sr, rest) = source.split_at_mut(src_w);
        let (sg, sb) = rest.split_at_mut(src_w);
        // (x − 0) · 1 is x exactly: the row's bytes as floats.
        loops.normalise([sr, sg, sb], src, [0.0; 3], [1.0; 3]);
        for (plane, out) in source
            .chunks_exact(src_w)
            .zip(self.values.chunks_exact_mut(w))
        {
            loops.interpolate(out, plane, taps);
        }
        self.row = y;
    }
}

thread_local! {
    static SCRATCH: std::cell::RefCell<Scratch> = std::cell::RefCell::default();
}

#[cfg(test)]
mod tests {
    use super::*;

    fn pp(w: u32, h: u32, filter: ResizeFilter) -> ImagePreprocess {
        ImagePreprocess {
            width: w,
            height: h,
            mean: [127.0, 127.0, 127.0],
            std: [128.0, 128.0, 128.0],
            resize_filter: filter,
        }
    }

    #[test]
    fn geometry_is_checked_against_the_buffer() {
        let data = vec![0u8; 4 * 3 * 2];
        assert!(ImageView::new(4, 2, 12, &data).is_ok());
        let e = ImageView::new(4, 3, 12, &data).unwrap_err().to_string();
        assert!(
            e.contains("at least 36 bytes") && e.contains("found 24 bytes"),
            "{e}"
        );
        let e = ImageView::new(4, 2, 10, &data).unwrap_err().to_string();
        assert!(e.contains("stride of at least 12"), "{e}");
        let e = ImageView::new(usize::MAX / 2, 3, usize::MAX, &data)
            .unwrap_err()
            .to_string();
        assert!(e.contains("fits in memory"), "{e}");
        let e = ImageView::new(4, usize::MAX / 8, usize::MAX / 8, &data)
            .unwrap_err()
            .to_string();
        assert!(e.contains("fits in memory"), "{e}");
    }

    #[test]
    fn same_size_bilinear_is_identity_then_normalised_and_stride_is_honoured() {
        // 2×2 image stored with 2 bytes of row padding.
        let data = [
            10, 20, 30, 40, 50, 60, 0, 0, 70, 80, 90, 100, 110, 120, 0, 0,
        ];
        let img = ImageView::new(2, 2, 8, &data).unwrap();
        let mut out = Vec::new();
        preprocess_into(&img, &pp(2, 2, ResizeFilter::Bilinear), &mut out);
        let n = |v: f32| (v - 127.0) / 128.0;
        // Red plane, then green, then blue.
        assert_eq!(&out[0..4], &[n(10.0), n(40.0), n(70.0), n(100.0)]);
        assert_eq!(&out[4..8], &[n(20.0), n(50.0), n(80.0), n(110.0)]);
        assert_eq!(&out[8..12], &[n(30.0), n(60.0), n(90.0), n(120.0)]);
    }

    #[test]
    fn downscale_by_two_averages_each_block() {
        // 4×1 → 2×1: half-pixel centres fall midway between pixel pairs.
        let data = [0, 0, 0, 100, 100, 100, 200, 200, 200, 250, 250, 250];
        let img = ImageView::packed(4, 1, &data).unwrap();
        let mut out = Vec::new();
        preprocess_into(&img, &pp(2, 1, ResizeFilter::Bilinear), &mut out);
        assert!((out[0] * 128.0 + 127.0 - 50.0).abs() < 1e-4);
        assert!((out[1] * 128.0 + 127.0 - 225.0).abs() < 1e-4);
    }

    /// The resize written pixel by pixel and channel by channel, the plainest form of the rule.
    fn per_pixel(img: &ImageView<'_>, pp: &ImagePreprocess) -> Vec<f32> {
        let (w, h) = (pp.width as usize, pp.height as usize);
        let px = |x: usize, y: usize, c: usize| img.data[y * img.stride + x * 3 + c] as f32;
        let (sx, sy) = (img.width as f32 / w as f32, img.height as f32 / h as f32);
        let mut out = vec![0.0; 3 * w * h];
        for y in 0..h {
            let fy = ((y as f32 + 0.5) * sy - 0.5).clamp(0.0, (img.height - 1) as f32);
            let (y0, ty) = (fy.floor() as usize, fy - fy.floor());
            let y1 = (y0 + 1).min(img.height - 1);
            for x in 0..w {
                let fx = ((x as f32 + 0.5) * sx - 0.5).clamp(0.0, (img.width - 1) as f32);
                let (x0, tx) = (fx.floor() as usize, fx - fx.floor());
                let x1 = (x0 + 1).min(img.width - 1);
                for c in 0..3 {
                    let v = match pp.resize_filter {
                        ResizeFilter::Nearest => {
                            let nx = (((x as f32 + 0.5) * sx) as usize).min(img.width - 1);
                            let ny = (((y as f32 + 0.5) * sy) as usize).min(img.height - 1);
                            px(nx, ny, c)
                        }
                        ResizeFilter::Bilinear => {
                            let top = px(x0, y0, c) * (1.0 - tx) + px(x1, y0, c) * tx;
                            let bottom = px(x0, y1, c) * (1.0 - tx) + px(x1, y1, c) * tx;
                            top * (1.0 - ty) + bottom * ty
                        }
                    };
                    out[c * w * h + y * w + x] = (v - pp.mean[c]) * (1.0 / pp.std[c]);
                }
            }
        }
        out
    }

    #[test]
    fn every_size_and_filter_matches_the_per_pixel_rule_bit_for_bit() {
        let mut seed = 12345u64;
        let mut byte = move || {
            seed = seed
                .wrapping_mul(6364136223846793005)
                .wrapping_add(1442695040888963407);
            (seed >> 56) as u8
        };
        let cases = [
            (224, 224, 224 * 3, 224, 224),
            (224, 224, 224 * 3 + 5, 224, 224),
            (240, 240, 240 * 3, 224, 224),
            (100, 60, 301, 32, 48),
            (7, 5, 21, 19, 23),
            (1, 1, 3, 4, 4),
            // Eight columns' pixels within 16 of the first but for some groups (a shrink of
            // about 1.95), and a width that leaves a tail of 5.
            (447, 90, 447 * 3 + 1, 229, 61),
            (17, 3, 51, 16, 2),
        ];
        for (iw, ih, stride, w, h) in cases {
            let data: Vec<u8> = (0..stride * ih).map(|_| byte()).collect();
            let img = ImageView::new(iw, ih, stride, &data).unwrap();
            for filter in [ResizeFilter::Bilinear, ResizeFilter::Nearest] {
                let mut p = pp(w, h, filter);
                p.mean = [123.7, 116.3, 103.5];
                p.std = [58.4, 57.1, 57.4];
                let want = per_pixel(&img, &p);
                for loops in [RowLoops::Portable, RowLoops::detect()] {
                    let mut out = vec![9.0; want.len()];
                    preprocess_with(loops, &img, &p, &mut out);
                    let same = out
                        .iter()
                        .zip(&want)
                        .all(|(a, b)| a.to_bits() == b.to_bits());
                    assert!(
                        same,
                        "{iw}×{ih} (stride {stride}) → {w}×{h}, {filter:?}, {loops:?}"
                    );
                }
                let mut out = vec![9.0; 3];
                preprocess_into(&img, &p, &mut out);
                assert_eq!(out.len(), want.len());
            }
        }
    }
}
