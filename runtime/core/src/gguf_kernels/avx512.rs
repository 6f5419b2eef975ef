//! One token's products in AVX-512 (F, BW, VL and VNNI), four weight rows at a time sharing the loads
//! of x. Each function computes what its portable form computes, operation for operation, so the
//! bits are the same (`tests::every_fused_instruction_set_gives_the_same_bits` and
//! `tests::q8_1_products_are_the_products_of_the_rounded_rows` hold them to it):
//! - f32 activations (`dot_codes`): `dot_codes`' 16 lanes are one register here, where AVX2 needs
//!   two, so a block takes half the instructions. Q4_1's codes become floats by a lookup in a
//!   register of the 16 values 0 – 15 (`vpermps` reads only the low 4 bits of each index): the
//!   same floats in one instruction where a mask and a conversion took two;
//! - Q8_1 activations (`dot_q8`): four blocks' integer products are two `vpdpbusd`, where AVX2
//!   takes two `vpmaddubsw`, an add and a `vpmaddwd` for two blocks; the float part after them
//!   keeps `dot_q8`'s order (two blocks at a time in 256-bit registers).
//!
//! Why four rows: one row's lanes depend on the previous block's multiply-add, whose latency is
//! four cycles; with one register per row, two rows left the multiply-add units idle half the time.

use std::arch::x86_64::*;

use super::{Q8Rows, Weights, BLOCK, LANES};

/// Weight rows per call of the dot-product functions.
const ROWS: usize = 4;
/// The codes and scales are asked for this many rows ahead (three calls' rows): one thread's
/// demand loads alone fetched the weights at about half the memory's bandwidth
/// (`tests::kernel_times` on one thread: Q8_0's output layer took 1.4 ms without asking ahead and
/// 0.7 with; Q4_1's 98304 rows 2.0 and 1.6). A prefetch past the end of the rows is a hint, and
/// does not fault.
const AHEAD: usize = 3 * ROWS;

/// Whether this CPU runs these kernels.
pub(super) fn available() -> bool {
    std::is_x86_feature_detected!("avx512f")
        && std::is_x86_feature_detected!("avx512bw")
        && std::is_x86_feature_detected!("avx512vl")
        && std::is_x86_feature_detected!("avx512vnni")
        && std::is_x86_feature_detected!("avx2")
        && std::is_x86_feature_detected!("fma")
}

/// `part[c] = y[columns.start + c]` of one input row with f32 activations; Q8_0's codes when
/// `Q8`, Q4_1's otherwise. The last rows of a range that is not a multiple of four are computed
/// again in the unused places, and not written.
pub(super) fn columns<const Q8: bool>(
    w: &Weights,
    x: &[f32],
    sums: &[f32],
    columns: std::ops::Range<usize>,
    part: &mut [f32],
) {
    each_four_rows(w, columns, part, |rows| {
        // SAFETY: `available()` was true (the only way to this kernel, `Kernel::detect`); the
        // rows and x have the lengths `Shapes::check` checked.
        unsafe { dot_rows::<Q8>(rows, x, sums) }
    });
}

/// `part[c] = y[columns.start + c]` of one input row in Q8_1 blocks against Q4_1 weights.
pub(super) fn columns_q8(
    w: &Weights,
    q8: &Q8Rows,
    columns: std::ops::Range<usize>,
    part: &mut [f32],
) {
    each_four_rows(w, columns, part, |rows| {
        // SAFETY: as in `columns`; the quantised x has the row's blocks.
        unsafe { dot_rows_q8(rows, q8) }
    });
}

type Row<'a> = (&'a [u8], &'a [f32]);

fn each_four_rows(
    w: &Weights,
    columns: std::ops::Range<usize>,
    part: &mut [f32],
    mut dot: impl FnMut([Row; ROWS]) -> [f32; ROWS],
) {
    let last = columns.end - 1;
    for (first, out) in columns.step_by(ROWS).zip(part.chunks_mut(ROWS)) {
        let rows = std::array::from_fn(|r| w.row((first + r).min(last)));
        let y = dot(rows);
        // A slice copy of a length known only at run time is a call into the C library, which
        // the products' four floats do not need.
        match <&mut [f32; ROWS]>::try_from(&mut *out) {
            Ok(four) => *four = y,
            Err(_) => out.copy_from_slice(&y[..out.len()]),
        }
    }
}

/// `dot_codes` of four weight rows.
#[target_feature(enable = "avx512f,avx512bw,avx2,fma")]
unsafe fn dot_rows<const Q8: bool>(rows: [Row; ROWS], x: &[f32], sums: &[f32]) -> [f32; ROWS] {
    let blocks = sums.len();
    let bytes = if Q8 { BLOCK } else { BLOCK / 2 };
    let scales = if Q8 { 1 } else { 2 };
    debug_assert!(x.len() == blocks * BLOCK);
    debug_assert!(rows
        .iter()
        .all(|(c, s)| c.len() == blocks * bytes && s.len() == blocks * scales));
    // Entry q holds q as a float: `vpermps` picks an entry by the low 4 bits of an index, so a
    // byte's low nibble needs no mask.
    let values = _mm512_setr_ps(
        0.0, 1.0, 2.0, 3.0, 4.0, 5.0, 6.0, 7.0, 8.0, 9.0, 10.0, 11.0, 12.0, 13.0, 14.0, 15.0,
    );
    let mut acc = [_mm512_setzero_ps(); ROWS];
    let mut offset = [0.0f32; ROWS];
    for b in 0..blocks {
        let xp = x.as_ptr().add(b * BLOCK);
        let (x_lo, x_hi) = (_mm512_loadu_ps(xp), _mm512_loadu_ps(xp.add(LANES)));
        let s = *sums.get_unchecked(b);
        for r in 0..ROWS {
            let (codes, sm) = rows[r];
            let p = codes.as_ptr().add(b * bytes);
            _mm_prefetch::<_MM_HINT_T0>(p.wrapping_add(AHEAD * blocks * bytes) as *const i8);
            if !Q8 && b % 8 == 0 {
                // A cache line holds eight blocks' [d, m].
                let q = sm.as_ptr().add(2 * b).wrapping_add(AHEAD * blocks * 2);
                _mm_prefetch::<_MM_HINT_T0>(q as *const i8);
            }
            macro_rules! load {
                ($at:expr) => {
                    _mm_loadu_si128(p.add($at) as *const __m128i)
                };
            }
            let (lo, hi) = if Q8 {
                // Codes 0 – 15 and 16 – 31.
                (
                    _mm512_cvtepi32_ps(_mm512_cvtepi8_epi32(load!(0))),
                    _mm512_cvtepi32_ps(_mm512_cvtepi8_epi32(load!(LANES))),
                )
            } else {
                // Byte j holds code j in its low nibble and code j + 16 in its high one.
                let bytes = _mm512_cvtepu8_epi32(load!(0));
                (
                    _mm512_permutexvar_ps(bytes, values),
                    _mm512_permutexvar_ps(_mm512_srli_epi32::<4>(bytes), values),
                )
            };
            let t = _mm512_fmadd_ps(hi, x_hi, _mm512_mul_ps(lo, x_lo));
            let d = _mm512_set1_ps(*sm.get_unchecked(scales * b));
            acc[r] = _mm512_fmadd_ps(d, t, acc[r]);
            if !Q8 {
                offset[r] = sm.get_unchecked(2 * b + 1).mul_add(s, offset[r]);
            }
        }
    }
    std::array::from_fn(|r| lane_sum16(acc[r]) + offset[r])
}

/// `lane_sum`: half[j] = acc[j] + acc[j + 8], quarter[j] = half[j] + half[j + 4], then
/// (q0 + q2) + (q1 + q3).
#[target_feature(enable = "avx512f,avx2")]
#[inline]
unsafe fn lane_sum16(acc: __m512) -> f32 {
    let (low, high) = halves(acc);
    let half = _mm256_add_ps(low, high);
    let quarter = _mm_add_ps(_mm256_castps256_ps128(half), _mm256_extractf128_ps(half, 1));
    let pairs = _mm_add_ps(quarter, _mm_movehl_ps(quarter, quarter));
    _mm_cvtss_f32(_mm_add_ss(pairs, _mm_shuffle_ps(pairs, pairs, 1)))
}

/// Lanes 0 – 7 and 8 – 15.
#[target_feature(enable = "avx512f")]
#[inline]
unsafe fn halves(v: __m512) -> (__m256, __m256) {
    let high = _mm256_castpd_ps(_mm512_extractf64x4_pd::<1>(_mm512_castps_pd(v)));
    (_mm512_castps512_ps256(v), high)
}

/// `dot_q8` of four weight rows, four blocks at a time: one register holds the four blocks'
/// 64 code bytes, and two `vpdpbusd` give each block's four lanes of exact integer sums (lane l:
/// codes 4l .. 4l + 4 and 16 + 4l .. 16 + 4l + 4, as in `dot_q8`). Their multiply-adds then go
/// two blocks at a time, the first pair before the second, as `dot_q8` orders them. The blocks
/// after the last group of four go in pairs (`pair`); an unpaired last block is padded with a
/// block of zeros, whose codes and scales 0 add 0 to every lane and minimum, as the AVX2
/// kernel's unpaired block does.
#[target_feature(enable = "avx512f,avx512bw,avx512vl,avx512vnni,avx2,fma")]
unsafe fn dot_rows_q8(rows: [Row; ROWS], q8: &Q8Rows) -> [f32; ROWS] {
    const GROUP: usize = 4;
    let blocks = q8.scale_sum.len() / 2;
    debug_assert!(q8.codes.len() == blocks * BLOCK);
    debug_assert!(rows
        .iter()
        .all(|(c, s)| c.len() == blocks * BLOCK / 2 && s.len() == 2 * blocks));
    let mut acc = [_mm256_setzero_ps(); ROWS];
    // Lanes 1 and 3: the pairs' first and second blocks' `m · s`.
    let mut offset = [_mm_setzero_ps(); ROWS];
    let mut b = 0;
    while b + GROUP <= blocks {
        group(
            (&mut acc, &mut offset),
            q8.codes.as_ptr().add(b * BLOCK),
            q8.scale_sum.as_ptr().add(2 * b),
            rows.map(|(c, _)| c.as_ptr().add(b * BLOCK / 2)),
            rows.map(|(_, s)| s.as_ptr().add(2 * b)),
            blocks,
        );
        b += GROUP;
    }
    while b + 2 <= blocks {
        pair(
            (&mut acc, &mut offset),
            q8.codes.as_ptr().add(b * BLOCK),
            q8.scale_sum.as_ptr().add(2 * b),
            rows.map(|(c, _)| c.as_ptr().add(b * BLOCK / 2)),
            rows.map(|(_, s)| s.as_ptr().add(2 * b)),
        );
        b += 2;
    }
    if b < blocks {
        // The unpaired last block (place 0), paired with a block of zeros.
        let mut x = [0i8; 2 * BLOCK];
        x[..BLOCK].copy_from_slice(&q8.codes[b * BLOCK..]);
        let mut xs = [0.0f32; 4];
        xs[..2].copy_from_slice(&q8.scale_sum[2 * b..]);
        let mut codes = [[0u8; BLOCK]; ROWS];
        let mut sm = [[0.0f32; 4]; ROWS];
        for r in 0..ROWS {
            codes[r][..BLOCK / 2].copy_from_slice(&rows[r].0[b * BLOCK / 2..]);
            sm[r][..2].copy_from_slice(&rows[r].1[2 * b..]);
        }
        pair(
            (&mut acc, &mut offset),
            x.as_ptr(),
            xs.as_ptr(),
            std::array::from_fn(|r| codes[r].as_ptr()),
            std::array::from_fn(|r| sm[r].as_ptr()),
        );
    }
    std::array::from_fn(|r| {
        let o = offset[r];
        let places = _mm_add_ss(_mm_shuffle_ps(o, o, 1), _mm_shuffle_ps(o, o, 3));
        lane_sum8(acc[r]) + _mm_cvtss_f32(places)
    })
}

/// One group of four blocks of `dot_rows_q8`: `x` its 128 input codes, `xs` their [d, s] × 4,
/// and per row a pointer to its 64 code bytes and one to its [d, m] × 4.
#[target_feature(enable = "avx512f,avx512bw,avx512vl,avx512vnni,avx2,fma")]
#[inline]
unsafe fn group(
    (acc, offset): (&mut [__m256; ROWS], &mut [__m128; ROWS]),
    x: *const i8,
    xs: *const f32,
    codes: [*const u8; ROWS],
    sm: [*const f32; ROWS],
    row_blocks: usize,
) {
    let nibble = _mm512_set1_epi8(0x0f);
    // Lanes 0, 2, 4 and 6 of the blocks' scale products (`d_w · d_x`), each into four lanes.
    let spread = _mm512_setr_epi32(0, 0, 0, 0, 2, 2, 2, 2, 4, 4, 4, 4, 6, 6, 6, 6);
    // x holds each block's codes 0 – 15 then 16 – 31: the low halves of the four blocks, then
    // the high halves, as the weights' nibbles are laid out.
    let first = _mm512_loadu_si512(x as *const __m512i);
    let second = _mm512_loadu_si512(x.add(2 * BLOCK) as *const __m512i);
    let x_low = _mm512_shuffle_i64x2::<0b10_00_10_00>(first, second);
    let x_high = _mm512_shuffle_i64x2::<0b11_01_11_01>(first, second);
    let xs = _mm256_loadu_ps(xs);
    for r in 0..ROWS {
        // A row's codes are `row_blocks` · 16 bytes, its scales `row_blocks` · 2 floats; a
        // group reads a cache line of codes and half of one of scales.
        let ahead = AHEAD * row_blocks;
        _mm_prefetch::<_MM_HINT_T0>(codes[r].wrapping_add(ahead * BLOCK / 2) as *const i8);
        _mm_prefetch::<_MM_HINT_T0>(sm[r].wrapping_add(ahead * 2) as *const i8);
        let raw = _mm512_loadu_si512(codes[r] as *const __m512i);
        let low = _mm512_and_si512(raw, nibble);
        let high = _mm512_and_si512(_mm512_srli_epi16::<4>(raw), nibble);
        let sums = _mm512_dpbusd_epi32(_mm512_setzero_si512(), low, x_low);
        let sums = _mm512_dpbusd_epi32(sums, high, x_high);
        let fours = _mm512_cvtepi32_ps(sums);
        let products = _mm256_mul_ps(_mm256_loadu_ps(sm[r]), xs);
        let scale = _mm512_permutexvar_ps(spread, _mm512_castps256_ps512(products));
        let (scale_first, scale_second) = halves(scale);
        let (fours_first, fours_second) = halves(fours);
        acc[r] = _mm256_fmadd_ps(scale_first, fours_first, acc[r]);
        acc[r] = _mm256_fmadd_ps(scale_second, fours_second, acc[r]);
        offset[r] = _mm_add_ps(offset[r], _mm256_castps256_ps128(products));
        offset[r] = _mm_add_ps(offset[r], _mm256_extractf128_ps(products, 1));
    }
}

/// Two blocks of `dot_rows_q8` in 256-bit registers (the blocks after the last group of four),
/// as the AVX2 kernel computes a pair with `vpdpbusd` for its integer part: `x` the blocks' 64
/// input codes, `xs` their [d, s] × 2, per row its 32 code bytes and its [d, m] × 2.
#[target_feature(enable = "avx512f,avx512vl,avx512vnni,avx2,fma")]
#[inline]
unsafe fn pair(
    (acc, offset): (&mut [__m256; ROWS], &mut [__m128; ROWS]),
    x: *const i8,
    xs: *const f32,
    codes: [*const u8; ROWS],
    sm: [*const f32; ROWS],
) {
    let nibble = _mm256_set1_epi8(0x0f);
    let spread = _mm256_setr_epi32(0, 0, 0, 0, 2, 2, 2, 2);
    let at = |half: usize, block: usize| x.add(block * BLOCK + half * LANES) as *const __m128i;
    let x_low = _mm256_loadu2_m128i(at(0, 1), at(0, 0));
    let x_high = _mm256_loadu2_m128i(at(1, 1), at(1, 0));
    let xs = _mm_loadu_ps(xs);
    for r in 0..ROWS {
        let raw = _mm256_loadu_si256(codes[r] as *const __m256i);
        let low = _mm256_and_si256(raw, nibble);
        let high = _mm256_and_si256(_mm256_srli_epi16::<4>(raw), nibble);
        let sums = _mm256_dpbusd_epi32(_mm256_setzero_si256(), low, x_low);
        let fours = _mm256_cvtepi32_ps(_mm256_dpbusd_epi32(sums, high, x_high));
        let products = _mm_mul_ps(_mm_loadu_ps(sm[r]), xs);
        let scale = _mm256_permutevar8x32_ps(_mm256_castps128_ps256(products), spread);
        acc[r] = _mm256_fmadd_ps(scale, fours, acc[r]);
        offset[r] = _mm_add_ps(offset[r], products);
    }
}

/// `dot_q8`'s sum of its 8 lanes: quarter[j] = acc[j] + acc[j + 4], then (q0 + q2) + (q1 + q3).
#[target_feature(enable = "avx2")]
#[inline]
unsafe fn lane_sum8(acc: __m256) -> f32 {
    let quarter = _mm_add_ps(_mm256_castps256_ps128(acc), _mm256_extractf128_ps(acc, 1));
    let pairs = _mm_add_ps(quarter, _mm_movehl_ps(quarter, quarter));
    _mm_cvtss_f32(_mm_add_ss(pairs, _mm_shuffle_ps(pairs, pairs, 1)))
}
