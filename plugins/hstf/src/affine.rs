//! 2×3 affine maps from world metres to pixel coordinates.

/// Maps world `(x, y)` in metres (x east, y north) to pixel coordinates `(u, v)`: `u` along
/// columns (right), `v` along rows (down). Pixel `(row r, col c)` covers `u ∈ [c, c+1)`,
/// `v ∈ [r, r+1)`, so its centre is `(c + 0.5, r + 0.5)`.
///
/// Row-major: `u = m[0][0]·x + m[0][1]·y + m[0][2]`, `v = m[1][0]·x + m[1][1]·y + m[1][2]`.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Affine {
    pub m: [[f64; 3]; 2],
}

impl Affine {
    pub fn apply(&self, x: f64, y: f64) -> (f64, f64) {
        let m = &self.m;
        (
            m[0][0] * x + m[0][1] * y + m[0][2],
            m[1][0] * x + m[1][1] * y + m[1][2],
        )
    }

    /// `self` followed by a per-axis scale and offset in pixel space:
    /// `u' = su·u + tu`, `v' = sv·v + tv`.
    pub fn then_scale_offset(&self, su: f64, sv: f64, tu: f64, tv: f64) -> Affine {
        let m = &self.m;
        Affine {
            m: [
                [su * m[0][0], su * m[0][1], su * m[0][2] + tu],
                [sv * m[1][0], sv * m[1][1], sv * m[1][2] + tv],
            ],
        }
    }

    /// The six coefficients in row-major order, as the `*_from_world` outputs carry them.
    pub fn to_row_major(&self) -> [f64; 6] {
        let m = &self.m;
        [m[0][0], m[0][1], m[0][2], m[1][0], m[1][1], m[1][2]]
    }

    pub fn from_row_major(c: [f64; 6]) -> Affine {
        Affine {
            m: [[c[0], c[1], c[2]], [c[3], c[4], c[5]]],
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn scale_offset_composes() {
        let a = Affine::from_row_major([1.0, 0.0, 2.0, 0.0, -1.0, 3.0]);
        let b = a.then_scale_offset(2.0, 0.5, 1.0, -1.0);
        let (u, v) = b.apply(4.0, 1.0);
        let (u0, v0) = a.apply(4.0, 1.0);
        assert_eq!((u, v), (2.0 * u0 + 1.0, 0.5 * v0 - 1.0));
        assert_eq!(Affine::from_row_major(b.to_row_major()), b);
    }
}
