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

    #[inline(always)]
    fn px(&self, row: usize, col: usize) -> [u8; 3] {
        let i = 3 * (row * self.width + col);
        [self.data[i], self.data[i + 1], self.data[i + 2]]
    }

    /// Sample at continuous pixel coordinates `(u, v)` (pixel `(r, c)` covers `[c, c+1) × [r, r+1)`).
    #[inline(always)]
    pub fn nearest(&self, u: f64, v: f64) -> [u8; 3] {
        self.sample(u, v, Filter::Nearest)
    }

    #[inline(always)]
    pub fn bilinear(&self, u: f64, v: f64) -> [u8; 3] {
        self.sample(u, v, Filter::Bilinear)
    }

    /// Always inlined, with the helpers it calls: `GlobalMap::paste_avx2` then compiles them with
    /// AVX2, where `floor` is one instruction instead of a libm call; as a call of its own it
    /// was not inlined (bench/results/session19/hstf_inline.txt: one hstf call 308 – 318 µs
    /// before, 254 – 264 after).
    #[inline(always)]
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
    #[inline(always)]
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
#[inline(always)]
fn lerp(a: u8, b: u8, w: u32) -> u32 {
    a as u32 * (WEIGHT_ONE - w) + b as u32 * w
}

/// The second axis of the mix on two first-axis results, rounded to nearest (at most 255·2²², no
/// overflow in u32).
#[inline(always)]
fn finish(top: u32, bottom: u32, w: u32) -> u8 {
    ((top * (WEIGHT_ONE - w) + bottom * w + ROUND) >> (2 * WEIGHT_BITS)) as u8
}

/// Bilinear mix of the four neighbours (top-left, top-right, bottom-left, bottom-right) with
/// fixed-point weights, rounded to nearest.
#[inline(always)]
pub fn blend(a: [u8; 3], b: [u8; 3], c: [u8; 3], d: [u8; 3], wx: u32, wy: u32) -> [u8; 3] {
    let mut out = [0u8; 3];
    for k in 0..3 {
        out[k] = finish(lerp(a[k], b[k], wx), lerp(c[k], d[k], wx), wy);
    }
    out
}

/// The sampling taps of a run of output columns, one per output pixel: the byte offset of the
/// first of its two source pixels, and the weights of the first and second as (first, second)
/// pairs, one per channel plus a zero pair. The second pixel is always the one after the first (a
/// tap clamped to one pixel has weights `(WEIGHT_ONE, 0)`: `lerp(a, a, w) = a · WEIGHT_ONE`), so
/// one 8-byte read holds both, and the pairs are what a multiply-add of 16-bit pairs takes.
#[derive(Debug, Clone, Default)]
pub struct ColumnTaps {
    off: Vec<usize>,
    weights: Vec<[i16; 8]>,
    /// Per group of [`GROUP`] output pixels, where each byte of their (first, second) pairs sits
    /// in the [`WINDOW`] source bytes from the group's first offset; `None` when the group's
    /// sources span more than that (shrinking by more than about 3).
    groups: Vec<Option<[u8; 64]>>,
}

/// Output pixels mixed by one AVX-512 instruction (4 pixels × 4 pairs of 16-bit values).
const GROUP: usize = 4;
/// Source bytes one AVX-512 group reads.
const WINDOW: usize = 32;

/// Values per output pixel in a row mixed along x: R, G, B and one unused slot, so that two pixels
/// fill one 256-bit vector.
const SLOTS: usize = 4;

impl ColumnTaps {
    pub fn new(taps: impl IntoIterator<Item = Tap>) -> ColumnTaps {
        let mut c = ColumnTaps::default();
        for t in taps {
            let w = if t.i1 == t.i0 { 0 } else { t.w };
            debug_assert!(t.i1 == t.i0 || t.i1 == t.i0 + 1, "a tap reads neighbours");
            let (first, second) = ((WEIGHT_ONE - w) as i16, w as i16);
            c.off.push(3 * t.i0);
            c.weights
                .push([first, second, first, second, first, second, 0, 0]);
        }
        c.groups = c
            .off
            .chunks_exact(GROUP)
            .zip(c.weights.chunks_exact(GROUP))
            .map(|(off, weights)| group_layout(off, weights))
            .collect();
        c
    }

    /// Output columns.
    pub fn len(&self) -> usize {
        self.off.len()
    }

    pub fn is_empty(&self) -> bool {
        self.off.is_empty()
    }

    /// First-axis mix of one source row at every output pixel, [`SLOTS`] values each. `line`
    /// starts at the row's first pixel and may run past the row (into the rest of the buffer).
    fn horizontal(&self, line: &[u8], out: &mut [i32]) {
        #[cfg(target_arch = "x86_64")]
        if simd::avx512() {
            // SAFETY: AVX-512 F, BW, VBMI and VBMI2 and AVX2 are present.
            unsafe { simd::horizontal_groups(self, line, out) };
            return;
        }
        #[cfg(target_arch = "x86_64")]
        if simd::avx2() {
            // SAFETY: AVX2 is present.
            unsafe { simd::horizontal(self, line, out) };
            return;
        }
        self.horizontal_scalar(line, out, 0);
    }

    /// From output pixel `from` on. The second pixel is read only when its weight is not 0, so
    /// a tap clamped at the end of the buffer reads nothing past it.
    fn horizontal_scalar(&self, line: &[u8], out: &mut [i32], from: usize) {
        for ((dst, &o), w) in out[SLOTS * from..]
            .chunks_exact_mut(SLOTS)
            .zip(&self.off[from..])
            .zip(&self.weights[from..])
        {
            let next = if w[1] == 0 { 0 } else { 3 };
            for k in 0..3 {
                let (a, b) = (line[o + k] as i32, line[o + next + k] as i32);
                dst[k] = a * w[0] as i32 + b * w[1] as i32;
            }
            dst[3] = 0;
        }
    }
}

/// The byte of the group's source window behind each byte of its pixels' pairs: pixel q's channel
/// k pair is (first, second) at bytes `16q + 4k` and `16q + 4k + 2`, each the low byte of a 16-bit
/// value (the high bytes and the fourth pair are zeroed by the permute's mask). A second pixel
/// with weight 0 is read as the first, so a clamped tap reads nothing past its pixel.
fn group_layout(off: &[usize], weights: &[[i16; 8]]) -> Option<[u8; 64]> {
    let base = off[0];
    let mut idx = [0u8; 64];
    for (q, (&o, w)) in off.iter().zip(weights).enumerate() {
        let next = if w[1] == 0 { 0 } else { 3 };
        for k in 0..3 {
            let (a, b) = (o - base + k, o - base + next + k);
            if b >= WINDOW {
                return None;
            }
            idx[16 * q + 4 * k] = a as u8;
            idx[16 * q + 4 * k + 2] = b as u8;
        }
    }
    Some(idx)
}

/// Second-axis mix of a whole row (`SLOTS` values per pixel in, 3 bytes out), from pixel `from`.
fn finish_row(top: &[i32], bottom: &[i32], w: u32, out: &mut [u8], from: usize) {
    for ((dst, t), b) in out[3 * from..]
        .chunks_exact_mut(3)
        .zip(top[SLOTS * from..].chunks_exact(SLOTS))
        .zip(bottom[SLOTS * from..].chunks_exact(SLOTS))
    {
        for k in 0..3 {
            dst[k] = finish(t[k] as u32, b[k] as u32, w);
        }
    }
}

#[cfg(target_arch = "x86_64")]
pub(crate) mod simd {
    //! The same integer arithmetic with AVX2. First axis: each output pixel's two source pixels
    //! come from one 8-byte read, are spread into 16-bit (first, second) pairs per channel by a
    //! byte shuffle and mixed by one multiply-add of pairs, two pixels per vector. Where AVX-512
    //! VBMI is present, four pixels whose sources lie within 32 bytes take one read and one byte
    //! permute instead (half the instructions per pixel). Second axis: eight pixels at a time,
    //! narrowed back to bytes and repacked from 4 to 3 bytes per pixel; with AVX-512 VBMI2,
    //! sixteen, repacked by one byte compress.
    use super::{finish_row, ColumnTaps, ROUND, SLOTS, WEIGHT_BITS};
    use std::arch::x86_64::*;

    /// Whether the AVX2 paths may run (the crate's one place that asks).
    pub(crate) fn avx2() -> bool {
        std::is_x86_feature_detected!("avx2")
    }

    /// Whether the AVX-512 paths may run (byte permute and byte compress: VBMI and VBMI2).
    pub(crate) fn avx512() -> bool {
        std::is_x86_feature_detected!("avx512f")
            && std::is_x86_feature_detected!("avx512bw")
            && std::is_x86_feature_detected!("avx512vbmi")
            && std::is_x86_feature_detected!("avx512vbmi2")
            && avx2()
    }

    /// The first axis four output pixels at a time: one 32-byte read holds every source byte of
    /// the group, one byte permute places them as the group's (first, second) pairs, and one
    /// multiply-add of pairs mixes the four pixels. Groups whose sources do not fit the window,
    /// or whose read would pass the end of `line`, and the tail go to the AVX2 path.
    ///
    /// # Safety
    /// AVX-512 F, BW and VBMI and AVX2 must be present.
    #[target_feature(enable = "avx2,avx512f,avx512bw,avx512vbmi")]
    pub(super) unsafe fn horizontal_groups(taps: &ColumnTaps, line: &[u8], out: &mut [i32]) {
        use super::{GROUP, WINDOW};
        let n = taps.len().min(out.len() / SLOTS);
        // Low bytes of the first three pairs of each pixel: 0b0000_0101_0101_0101 per 16 bytes.
        const LOW_BYTES: u64 = 0x0555_0555_0555_0555;
        let mut p = 0;
        while p + GROUP <= n {
            let o = taps.off[p];
            let Some(idx) = &taps.groups[p / GROUP] else {
                break;
            };
            if o + WINDOW > line.len() {
                break;
            }
            // SAFETY: the 32-byte read is inside `line` (checked above); the weights of pixels
            // p .. p + 4 are 64 contiguous bytes; 4 · SLOTS values from SLOTS · p are in `out`
            // (p + 4 ≤ n).
            let window =
                _mm512_zextsi256_si512(_mm256_loadu_si256(line.as_ptr().add(o) as *const __m256i));
            let index = _mm512_loadu_si512(idx.as_ptr() as *const __m512i);
            let pairs = _mm512_maskz_permutexvar_epi8(LOW_BYTES, index, window);
            let w = _mm512_loadu_si512(taps.weights.as_ptr().add(p) as *const __m512i);
            let mixed = _mm512_madd_epi16(pairs, w);
            _mm512_storeu_si512(out.as_mut_ptr().add(SLOTS * p) as *mut __m512i, mixed);
            p += GROUP;
        }
        horizontal_from(taps, line, out, p);
    }

    /// # Safety
    /// AVX2 must be present.
    #[target_feature(enable = "avx2")]
    pub(super) unsafe fn horizontal(taps: &ColumnTaps, line: &[u8], out: &mut [i32]) {
        horizontal_from(taps, line, out, 0)
    }

    /// [`horizontal`] from output pixel `from` on.
    ///
    /// # Safety
    /// AVX2 must be present.
    #[target_feature(enable = "avx2")]
    unsafe fn horizontal_from(taps: &ColumnTaps, line: &[u8], out: &mut [i32], from: usize) {
        let n = taps.len().min(out.len() / SLOTS);
        // Bytes R G B R' G' B' of a pixel and the next → (R, R'), (G, G'), (B, B'), (0, 0).
        #[rustfmt::skip]
        let spread = _mm256_setr_epi8(
            0, -1, 3, -1, 1, -1, 4, -1, 2, -1, 5, -1, -1, -1, -1, -1,
            0, -1, 3, -1, 1, -1, 4, -1, 2, -1, 5, -1, -1, -1, -1, -1,
        );
        let mut p = from;
        while p + 2 <= n {
            let (o0, o1) = (taps.off[p], taps.off[p + 1]);
            if o0.max(o1) + 8 > line.len() {
                break;
            }
            // SAFETY: both 8-byte reads are inside `line` (checked above); the weights of pixels
            // p and p + 1 are 32 contiguous bytes; 2 · SLOTS values from SLOTS · p are in `out`.
            let first = _mm_loadl_epi64(line.as_ptr().add(o0) as *const __m128i);
            let second = _mm_loadl_epi64(line.as_ptr().add(o1) as *const __m128i);
            let pairs = _mm256_shuffle_epi8(_mm256_set_m128i(second, first), spread);
            let w = _mm256_loadu_si256(taps.weights.as_ptr().add(p) as *const __m256i);
            let mixed = _mm256_madd_epi16(pairs, w);
            _mm256_storeu_si256(out.as_mut_ptr().add(SLOTS * p) as *mut __m256i, mixed);
            p += 2;
        }
        taps.horizontal_scalar(line, out, p);
    }

    /// # Safety
    /// AVX2 must be present.
    #[target_feature(enable = "avx2")]
    pub(super) unsafe fn finish(top: &[i32], bottom: &[i32], w: u32, out: &mut [u8]) {
        finish_from(top, bottom, w, out, 0)
    }

    /// The second axis sixteen pixels at a time: each vector of four pixels is mixed and
    /// narrowed to bytes with saturation (the values are at most 255, as in the AVX2 path), and
    /// one byte compress drops every fourth byte. The tail goes to the AVX2 path.
    ///
    /// # Safety
    /// AVX-512 F, BW and VBMI2 and AVX2 must be present.
    #[target_feature(enable = "avx2,avx512f,avx512bw,avx512vbmi2")]
    pub(super) unsafe fn finish_groups(top: &[i32], bottom: &[i32], w: u32, out: &mut [u8]) {
        let n = (out.len() / 3)
            .min(top.len() / SLOTS)
            .min(bottom.len() / SLOTS);
        let weight = _mm512_set1_epi32(w as i32);
        let round = _mm512_set1_epi32(ROUND as i32);
        // R, G, B of each pixel, not its fourth byte.
        const RGB_BYTES: u64 = 0x7777_7777_7777_7777;
        const STORED: u64 = (1 << 48) - 1;
        let mut p = 0;
        while p + 16 <= n && 3 * p + 48 <= out.len() {
            let mut bytes = [_mm_setzero_si128(); 4];
            for (q, b4) in bytes.iter_mut().enumerate() {
                let at = SLOTS * (p + 4 * q);
                // SAFETY: pixels p .. p + 16 are inside `top` and `bottom` (n above).
                let t = _mm512_loadu_si512(top.as_ptr().add(at) as *const __m512i);
                let b = _mm512_loadu_si512(bottom.as_ptr().add(at) as *const __m512i);
                let mix = _mm512_add_epi32(
                    _mm512_slli_epi32::<{ WEIGHT_BITS }>(t),
                    _mm512_mullo_epi32(_mm512_sub_epi32(b, t), weight),
                );
                let v = _mm512_srli_epi32::<{ 2 * WEIGHT_BITS }>(_mm512_add_epi32(mix, round));
                *b4 = _mm512_cvtusepi32_epi8(v);
            }
            let low = _mm256_set_m128i(bytes[1], bytes[0]);
            let high = _mm256_set_m128i(bytes[3], bytes[2]);
            let all = _mm512_inserti64x4::<1>(_mm512_castsi256_si512(low), high);
            let rgb = _mm512_maskz_compress_epi8(RGB_BYTES, all);
            // SAFETY: the masked store writes the 48 bytes from 3p, inside `out` (loop condition).
            _mm512_mask_storeu_epi8(out.as_mut_ptr().add(3 * p) as *mut i8, STORED, rgb);
            p += 16;
        }
        finish_from(top, bottom, w, out, p);
    }

    /// [`finish`] from pixel `from` on.
    ///
    /// # Safety
    /// AVX2 must be present.
    #[target_feature(enable = "avx2")]
    unsafe fn finish_from(top: &[i32], bottom: &[i32], w: u32, out: &mut [u8], from: usize) {
        let n = (out.len() / 3)
            .min(top.len() / SLOTS)
            .min(bottom.len() / SLOTS);
        let weight = _mm256_set1_epi32(w as i32);
        let round = _mm256_set1_epi32(ROUND as i32);
        // After the two packs a lane holds pixels (0, 2, 4, 6), the other (1, 3, 5, 7).
        let order = _mm256_setr_epi32(0, 4, 1, 5, 2, 6, 3, 7);
        #[rustfmt::skip]
        let drop_slot = _mm256_setr_epi8(
            0, 1, 2, 4, 5, 6, 8, 9, 10, 12, 13, 14, -1, -1, -1, -1,
            0, 1, 2, 4, 5, 6, 8, 9, 10, 12, 13, 14, -1, -1, -1, -1,
        );
        let mut p = from;
        // Each lane is stored as 16 bytes of which the last 4 are overwritten later: the second
        // store ends 4 bytes past this iteration's 24.
        while p + 8 <= n && 3 * p + 28 <= out.len() {
            let mut v = [_mm256_setzero_si256(); 4];
            for (q, v) in v.iter_mut().enumerate() {
                let at = SLOTS * (p + 2 * q);
                // SAFETY: pixels p .. p + 8 are inside `top` and `bottom` (n above).
                let t = _mm256_loadu_si256(top.as_ptr().add(at) as *const __m256i);
                let b = _mm256_loadu_si256(bottom.as_ptr().add(at) as *const __m256i);
                // t·(ONE − w) + b·w = t·ONE + (b − t)·w: exact in wrapping i32, result < 2³¹.
                let mix = _mm256_add_epi32(
                    _mm256_slli_epi32::<{ WEIGHT_BITS as i32 }>(t),
                    _mm256_mullo_epi32(_mm256_sub_epi32(b, t), weight),
                );
                *v = _mm256_srli_epi32::<{ 2 * WEIGHT_BITS as i32 }>(_mm256_add_epi32(mix, round));
            }
            let words = [
                _mm256_packus_epi32(v[0], v[1]),
                _mm256_packus_epi32(v[2], v[3]),
            ];
            let bytes = _mm256_packus_epi16(words[0], words[1]);
            let rgb = _mm256_shuffle_epi8(_mm256_permutevar8x32_epi32(bytes, order), drop_slot);
            // SAFETY: 3p + 28 ≤ out.len() (loop condition).
            let dst = out.as_mut_ptr().add(3 * p);
            _mm_storeu_si128(dst as *mut __m128i, _mm256_castsi256_si128(rgb));
            _mm_storeu_si128(
                dst.add(12) as *mut __m128i,
                _mm256_extracti128_si256::<1>(rgb),
            );
            p += 8;
        }
        finish_row(top, bottom, w, out, p);
    }
}

/// Renders rows of a resampled image one at a time, mixing each sampled source row along x once
/// and keeping the last two: consecutive output rows usually read the same source rows.
pub struct RowRenderer<'a> {
    src: RgbRect<'a>,
    cols: &'a ColumnTaps,
    rows: [Option<usize>; 2],
    mixed: [Vec<i32>; 2],
}

impl<'a> RowRenderer<'a> {
    pub fn new(src: RgbRect<'a>, cols: &'a ColumnTaps) -> RowRenderer<'a> {
        let n = SLOTS * cols.len();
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

    /// Asks the CPU to start loading the source rows that `row` will mix (those not mixed
    /// already), so that they arrive while the current row is rendered: the canvas is far larger
    /// than the caches and each output row reads new source rows.
    pub fn prefetch(&self, row: Tap) {
        let (Some(&first), Some(&last)) = (self.cols.off.first(), self.cols.off.last()) else {
            return;
        };
        for r in [row.i0, row.i1] {
            if !self.rows.contains(&Some(r)) {
                let base = 3 * ((self.src.row0 + r) * self.src.stride + self.src.col0);
                prefetch(self.src.data, base + first..base + last + 6);
            }
        }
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
        if simd::avx512() {
            // SAFETY: AVX-512 F, BW, VBMI and VBMI2 and AVX2 are present.
            unsafe { simd::finish_groups(top, bottom, row.w, out) };
            return;
        }
        #[cfg(target_arch = "x86_64")]
        if simd::avx2() {
            // SAFETY: AVX2 is present.
            unsafe { simd::finish(top, bottom, row.w, out) };
            return;
        }
        finish_row(top, bottom, row.w, out, 0);
    }
}

/// Asks the CPU to start loading the cache lines of `data[range]` (clamped to `data`), so that
/// they arrive while other work runs. Between two steps the graphs evict every plugin buffer from
/// the caches, and a read that waits for memory costs as much as a hundred pixels' arithmetic.
#[inline]
pub fn prefetch(data: &[u8], range: std::ops::Range<usize>) {
    let end = range.end.min(data.len());
    aeronav_plugin_sdk::prefetch(&data[range.start.min(end)..end]);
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

    /// The vector paths and the portable ones give the same values, including at the tails, at
    /// clamped edges and where the 8-byte reads would run past the buffer.
    #[cfg(target_arch = "x86_64")]
    #[test]
    fn vector_and_portable_paths_agree() {
        if !simd::avx2() {
            return;
        }
        let sizes = [
            (1, 1),
            (5, 3),
            (37, 16),
            (300, 224),
            (90, 448),
            (448, 448),
            (261, 224),
            (783, 672),
            (783, 224),
            (500, 224),
        ];
        // Rows that end the buffer, and rows followed by more of it (the reads may pass the row).
        for ((src_w, out_w), spare) in sizes.into_iter().flat_map(|s| [(s, 0), (s, 40)]) {
            let line: Vec<u8> = (0..src_w * 3 + spare)
                .map(|i| (i * 89 % 256) as u8)
                .collect();
            let taps = ColumnTaps::new((0..out_w).map(|c| {
                let u = (c as f64 + 0.5) * src_w as f64 / out_w as f64;
                Tap::new(u, src_w, Filter::Bilinear)
            }));
            let (mut fast, mut portable) = (vec![-1; SLOTS * out_w], vec![-2; SLOTS * out_w]);
            // SAFETY: AVX2 is present.
            unsafe { simd::horizontal(&taps, &line, &mut fast) };
            taps.horizontal_scalar(&line, &mut portable, 0);
            assert_eq!(fast, portable, "first axis, {src_w} → {out_w}");
            if 2 * src_w <= 5 * out_w {
                assert!(
                    taps.groups.iter().all(Option::is_some),
                    "shrinking {src_w} → {out_w} fits every group's window"
                );
            }
            if simd::avx512() {
                let mut groups = vec![-3; SLOTS * out_w];
                // SAFETY: AVX-512 F, BW, VBMI and AVX2 are present.
                unsafe { simd::horizontal_groups(&taps, &line, &mut groups) };
                assert_eq!(groups, portable, "first axis in groups, {src_w} → {out_w}");
            }
            let bottom: Vec<i32> = portable.iter().rev().copied().collect();
            for w in [0, 1, 700, WEIGHT_ONE - 1, WEIGHT_ONE] {
                let (mut a, mut b) = (vec![1u8; 3 * out_w], vec![2u8; 3 * out_w]);
                // SAFETY: AVX2 is present.
                unsafe { simd::finish(&portable, &bottom, w, &mut a) };
                finish_row(&portable, &bottom, w, &mut b, 0);
                assert_eq!(a, b, "second axis, {out_w} pixels, w {w}");
                if simd::avx512() {
                    let mut c = vec![3u8; 3 * out_w];
                    // SAFETY: AVX-512 F, BW, VBMI2 and AVX2 are present.
                    unsafe { simd::finish_groups(&portable, &bottom, w, &mut c) };
                    assert_eq!(c, b, "second axis in groups, {out_w} pixels, w {w}");
                }
            }
        }
    }
}
