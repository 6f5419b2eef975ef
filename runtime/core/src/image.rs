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
            let pixels = row(y).chunks_exact(3);
            for (((p, r), g), b) in pixels.zip(r).zip(g.iter_mut()).zip(b.iter_mut()) {
                *r = (p[0] as f32 - mean[0]) * inv_std[0];
                *g = (p[1] as f32 - mean[1]) * inv_std[1];
                *b = (p[2] as f32 - mean[2]) * inv_std[2];
            }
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
            scratch.taps.clear();
            scratch.taps.extend((0..w).map(|x| {
                let fx = ((x as f32 + 0.5) * sx - 0.5).clamp(0.0, (img.width - 1) as f32);
                let (x0, tx) = (fx.floor() as usize, fx - fx.floor());
                (3 * x0, 3 * (x0 + 1).min(img.width - 1), tx)
            }));
            let Scratch { taps, mixed, .. } = scratch;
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
                        mixed[0].mix(y0, row(y0), taps);
                    }
                }
                if mixed[1].row != y1 {
                    mixed[1].mix(y1, row(y1), taps);
                }
                let (top, bottom) = (&mixed[0].values, &mixed[1].values);
                for (k, (out, (mean, inv_std))) in [r, g, b]
                    .into_iter()
                    .zip(mean.iter().zip(inv_std))
                    .enumerate()
                {
                    let (top, bottom) = (&top[k * w..(k + 1) * w], &bottom[k * w..(k + 1) * w]);
                    for ((o, &t), &u) in out.iter_mut().zip(top).zip(bottom) {
                        let v = t * (1.0 - ty) + u * ty;
                        *o = (v - mean) * inv_std;
                    }
                }
            }
        }
    });
}

/// Per-thread buffers of [`preprocess_to`], kept so that a step allocates nothing.
#[derive(Default)]
struct Scratch {
    /// Nearest: the byte offset of each output column's source pixel.
    columns: Vec<usize>,
    /// Bilinear: per output column, the byte offsets of the two source pixels and the weight.
    taps: Vec<(usize, usize, f32)>,
    /// Bilinear: two source rows mixed along x, as planes of red, green, blue.
    mixed: [MixedRow; 2],
}

#[derive(Default)]
struct MixedRow {
    row: usize,
    values: Vec<f32>,
}

impl MixedRow {
    fn mix(&mut self, y: usize, src: &[u8], taps: &[(usize, usize, f32)]) {
        let w = taps.len();
        let (r, rest) = self.values.split_at_mut(w);
        let (g, b) = rest.split_at_mut(w);
        for (((&(a, c, tx), r), g), b) in taps.iter().zip(r).zip(g).zip(b) {
            *r = src[a] as f32 * (1.0 - tx) + src[c] as f32 * tx;
            *g = src[a + 1] as f32 * (1.0 - tx) + src[c + 1] as f32 * tx;
            *b = src[a + 2] as f32 * (1.0 - tx) + src[c + 2] as f32 * tx;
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
        ];
        for (iw, ih, stride, w, h) in cases {
            let data: Vec<u8> = (0..stride * ih).map(|_| byte()).collect();
            let img = ImageView::new(iw, ih, stride, &data).unwrap();
            for filter in [ResizeFilter::Bilinear, ResizeFilter::Nearest] {
                let mut p = pp(w, h, filter);
                p.mean = [123.7, 116.3, 103.5];
                p.std = [58.4, 57.1, 57.4];
                let mut out = vec![9.0; 3];
                preprocess_into(&img, &p, &mut out);
                let want = per_pixel(&img, &p);
                let same = out
                    .iter()
                    .zip(&want)
                    .all(|(a, b)| a.to_bits() == b.to_bits());
                assert!(
                    same && out.len() == want.len(),
                    "{iw}×{ih} (stride {stride}) → {w}×{h}, {filter:?}"
                );
            }
        }
    }
}
