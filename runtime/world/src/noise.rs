//! Deterministic hash noise for texturing (no global state, no RNG streams,
//! so a pixel's texture never depends on drawing order).

/// 64-bit mix (splitmix64 finaliser).
pub(crate) fn mix64(mut z: u64) -> u64 {
    z = (z ^ (z >> 30)).wrapping_mul(0xbf58_476d_1ce4_e5b9);
    z = (z ^ (z >> 27)).wrapping_mul(0x94d0_49bb_1331_11eb);
    z ^ (z >> 31)
}

/// Hash of an integer lattice point, uniform in [0, 1).
pub(crate) fn hash2(x: i64, y: i64, seed: u64) -> f64 {
    let h = mix64(
        (x as u64).wrapping_mul(0x9e37_79b9_7f4a_7c15)
            ^ (y as u64).wrapping_mul(0xc2b2_ae3d_27d4_eb4f)
            ^ seed.wrapping_mul(0x1656_67b1_9e37_79f9),
    );
    (h >> 11) as f64 / (1u64 << 53) as f64
}

/// Smooth value noise in [0, 1) with lattice spacing `cell` (world units).
pub(crate) fn value_noise(x: f64, y: f64, cell: f64, seed: u64) -> f64 {
    let (gx, gy) = (x / cell, y / cell);
    let (x0, y0) = (gx.floor(), gy.floor());
    let (fx, fy) = (gx - x0, gy - y0);
    let (sx, sy) = (fx * fx * (3.0 - 2.0 * fx), fy * fy * (3.0 - 2.0 * fy));
    let (ix, iy) = (x0 as i64, y0 as i64);
    let a = hash2(ix, iy, seed);
    let b = hash2(ix + 1, iy, seed);
    let c = hash2(ix, iy + 1, seed);
    let d = hash2(ix + 1, iy + 1, seed);
    let top = a + (b - a) * sx;
    let bottom = c + (d - c) * sx;
    top + (bottom - top) * sy
}

/// Three-octave fractal noise in roughly [0, 1).
pub(crate) fn fbm(x: f64, y: f64, cell: f64, seed: u64) -> f64 {
    0.55 * value_noise(x, y, cell, seed)
        + 0.3 * value_noise(x, y, cell * 0.45, seed ^ 0x51)
        + 0.15 * value_noise(x, y, cell * 0.2, seed ^ 0xa3)
}

/// A stable 64-bit seed derived from a label and numbers, for sub-streams.
pub(crate) fn derive_seed(label: &str, parts: &[u64]) -> u64 {
    let mut h = 0xcbf2_9ce4_8422_2325u64;
    for b in label.bytes() {
        h = (h ^ b as u64).wrapping_mul(0x0100_0000_01b3);
    }
    for &p in parts {
        h = mix64(h ^ p);
    }
    h
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn noise_is_bounded_and_stable() {
        for i in 0..200 {
            let v = value_noise(i as f64 * 1.37, i as f64 * 0.71, 5.0, 3);
            assert!((0.0..1.0).contains(&v));
            assert_eq!(v, value_noise(i as f64 * 1.37, i as f64 * 0.71, 5.0, 3));
        }
        assert_ne!(derive_seed("a", &[1]), derive_seed("b", &[1]));
    }
}
