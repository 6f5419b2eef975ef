//! Plain functions behind the decisions: sigmoid, progress labels, the public code's discrete
//! decodings, the AVDN move, and waypoint clamping.

/// The logistic function σ(x) = 1 / (1 + e^(−x)).
pub fn sigmoid(x: f64) -> f64 {
    1.0 / (1.0 + (-x).exp())
}

fn dist(a: &[f64], b: &[f64]) -> f64 {
    a.iter()
        .zip(b)
        .map(|(p, q)| (p - q) * (p - q))
        .sum::<f64>()
        .sqrt()
}

/// The paper's progress label (eq. 14): φ_t = ‖p_t − p_1‖ / (‖p_t − p_g‖ + ‖p_t − p_1‖).
/// 0 at the start, 1 at the goal. When p_t = p_1 = p_g both norms vanish; the agent is at the goal,
/// so the label is 1.
pub fn progress_label(p_t: &[f64], p_1: &[f64], p_g: &[f64]) -> f64 {
    let from_start = dist(p_t, p_1);
    let to_goal = dist(p_t, p_g);
    let denominator = to_goal + from_start;
    if denominator == 0.0 {
        1.0
    } else {
        from_start / denominator
    }
}

/// The public code's distance-progress label ‖p_t − p_g‖ / ‖p_1 − p_g‖ (1 at the start, 0 at the
/// goal). When the start is the goal the remaining distance is 0, so the label is 0.
pub fn distance_progress_label(p_t: &[f64], p_1: &[f64], p_g: &[f64]) -> f64 {
    let start = dist(p_1, p_g);
    if start == 0.0 {
        0.0
    } else {
        dist(p_t, p_g) / start
    }
}

/// CityNav's goal-predictor progress label clip(1 − d(p_t, g) / d(p_1, g), 0, 1); 1 when the start
/// is the goal.
pub fn citynav_progress_label(p_t: &[f64], p_1: &[f64], p_g: &[f64]) -> f64 {
    let start = dist(p_1, p_g);
    if start == 0.0 {
        1.0
    } else {
        (1.0 - dist(p_t, p_g) / start).clamp(0.0, 1.0)
    }
}

/// Index of the largest element; the first one on ties (like `numpy.argmax`). NaN never wins.
pub fn argmax(values: &[f32]) -> usize {
    let mut best = 0;
    for (i, &v) in values.iter().enumerate() {
        if v > values[best] || values[best].is_nan() {
            best = i;
        }
    }
    best
}

/// The public code's grid-offset decoding of class `index` on a `grid × grid` grid (81-way for
/// grid = 9): `((index % grid, index // grid) + 0.5) / grid · 2 − 1`, i.e. `(x, y)` in (−1, 1),
/// x to the right and y forward in units of half the view side (AVDN's offset convention).
pub fn decode_grid_offset(index: usize, grid: usize) -> (f64, f64) {
    let g = grid as f64;
    let x = ((index % grid) as f64 + 0.5) / g * 2.0 - 1.0;
    let y = ((index / grid) as f64 + 0.5) / g * 2.0 - 1.0;
    (x, y)
}

/// The public code's altitude decoding `(argmax + 0.5) / bins`, in (0, 1).
pub fn decode_altitude(index: usize, bins: usize) -> f64 {
    (index as f64 + 0.5) / bins as f64
}

/// An AVDN move as the benchmark's code executes it: zoom to the new side, rotate by the offset's
/// direction, move forward by |offset| × half the *current* view side.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct AvdnMove {
    /// The offset after division by max(|x|, |y|, 1).
    pub offset: (f64, f64),
    /// Turn relative to the heading, integer degrees in [0, 360).
    pub turn_deg: f64,
    pub distance_m: f64,
    /// New view side: round(altitude · span) + min.
    pub side_m: f64,
    /// (x, y, side, heading) after the move.
    pub target: [f64; 4],
}

/// AVDN's constant for π, kept so that integer-degree rounding agrees with the reference code.
#[allow(clippy::approx_constant)] // deliberately the reference code's truncated value
const AVDN_PI: f64 = 3.14159;

/// Applies an AVDN action (normalised offset, altitude a ∈ [0, 1]) to `pose` = (x, y, side,
/// heading°): direction = round(((atan2(x, y) / π + 2) / 2 mod 1) · 360) with the reference code's
/// π ≈ 3.14159; distance = |offset| · side / 2; side' = round(a · span) + min; heading' =
/// (heading + direction) mod 360; position' = position + distance · (sin heading', cos heading').
pub fn avdn_move(
    pose: [f64; 4],
    offset: (f64, f64),
    altitude: f64,
    side_min: f64,
    side_span: f64,
) -> AvdnMove {
    let m = offset.0.abs().max(offset.1.abs()).max(1.0);
    let (ox, oy) = (offset.0 / m, offset.1 / m);
    let a = altitude.clamp(0.0, 1.0);
    let fraction = ((ox.atan2(oy) / AVDN_PI + 2.0) / 2.0).rem_euclid(1.0);
    let turn_deg = (fraction * 360.0).round();
    let distance_m = ox.hypot(oy) * pose[2] / 2.0;
    let side_m = (a * side_span).round() + side_min;
    let heading = (pose[3] + turn_deg).rem_euclid(360.0);
    let (s, c) = heading.to_radians().sin_cos();
    AvdnMove {
        offset: (ox, oy),
        turn_deg,
        distance_m,
        side_m,
        target: [
            pose[0] + distance_m * s,
            pose[1] + distance_m * c,
            side_m,
            heading,
        ],
    }
}

/// Action limits of the continuous (paper) action space.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Limits {
    pub max_horizontal_m: f64,
    pub max_vertical_m: f64,
    pub min_z_m: f64,
    pub max_z_m: f64,
}

/// Clamps a displacement: the horizontal part to length ≤ max_horizontal (direction kept), the
/// vertical part to ±max_vertical, then the resulting altitude into [min_z, max_z]. Returns the
/// clamped displacement.
pub fn clamp_displacement(z: f64, delta: [f64; 3], limits: &Limits) -> [f64; 3] {
    let norm = delta[0].hypot(delta[1]);
    let k = if norm > limits.max_horizontal_m {
        limits.max_horizontal_m / norm
    } else {
        1.0
    };
    let dz = delta[2].clamp(-limits.max_vertical_m, limits.max_vertical_m);
    let z_target = (z + dz).clamp(limits.min_z_m, limits.max_z_m);
    [delta[0] * k, delta[1] * k, z_target - z]
}

/// Compass heading (degrees in [0, 360), 0 = +y, 90 = +x) of a horizontal displacement.
pub fn heading_of(dx: f64, dy: f64) -> f64 {
    dx.atan2(dy).to_degrees().rem_euclid(360.0)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn progress_labels_by_hand() {
        let p1 = [0.0, 0.0, 0.0];
        let pg = [10.0, 0.0, 0.0];
        assert_eq!(progress_label(&p1, &p1, &pg), 0.0);
        assert_eq!(progress_label(&pg, &p1, &pg), 1.0);
        // p_t = (4, 3): ‖p_t − p_1‖ = 5, ‖p_t − p_g‖ = √(36 + 9) = √45.
        let pt = [4.0, 3.0, 0.0];
        assert!((progress_label(&pt, &p1, &pg) - 5.0 / (45f64.sqrt() + 5.0)).abs() < 1e-15);
        assert_eq!(distance_progress_label(&pt, &p1, &pg), 45f64.sqrt() / 10.0);
        assert_eq!(citynav_progress_label(&[5.0, 0.0, 0.0], &p1, &pg), 0.5);
        assert_eq!(
            citynav_progress_label(&[30.0, 0.0, 0.0], &p1, &pg),
            0.0,
            "clipped"
        );
        // Degenerate: start = goal.
        assert_eq!(progress_label(&p1, &p1, &p1), 1.0);
        assert_eq!(distance_progress_label(&p1, &p1, &p1), 0.0);
    }

    #[test]
    fn grid_and_altitude_decoding() {
        assert_eq!(decode_grid_offset(0, 9), (-8.0 / 9.0, -8.0 / 9.0));
        assert_eq!(decode_grid_offset(40, 9), (0.0, 0.0), "centre class");
        assert_eq!(decode_grid_offset(80, 9), (8.0 / 9.0, 8.0 / 9.0));
        let (x, y) = decode_grid_offset(44, 9); // col 8, row 4
        assert_eq!((x, y), (8.0 / 9.0, 0.0));
        assert_eq!(decode_altitude(0, 20), 0.025);
        assert_eq!(decode_altitude(19, 20), 0.975);
        assert_eq!(argmax(&[0.1, 0.7, 0.7, 0.2]), 1, "first max wins");
        assert_eq!(argmax(&[f32::NAN, 0.5]), 1);
    }

    #[test]
    fn avdn_move_by_hand() {
        // Facing east (90°), offset straight ahead (0, 0.5) → turn 0, distance 0.5 · 100 / 2 = 25.
        let m = avdn_move([0.0, 0.0, 100.0, 90.0], (0.0, 0.5), 0.5, 40.0, 360.0);
        assert_eq!(m.turn_deg, 0.0);
        assert_eq!(m.distance_m, 25.0);
        assert_eq!(m.side_m, 220.0, "round(0.5 · 360) + 40");
        assert!((m.target[0] - 25.0).abs() < 1e-12 && m.target[1].abs() < 1e-12);
        assert_eq!(m.target[3], 90.0);
        // Offset to the right (1, 0): turn 90° (the reference's π ≈ 3.14159 rounds to 90).
        let m = avdn_move([0.0, 0.0, 40.0, 350.0], (1.0, 0.0), 0.0, 40.0, 360.0);
        assert_eq!(m.turn_deg, 90.0);
        assert_eq!(m.target[3], 80.0, "(350 + 90) mod 360");
        assert_eq!(m.side_m, 40.0);
        // Offsets beyond the unit square are normalised by max(|x|, |y|, 1).
        let m = avdn_move([0.0, 0.0, 40.0, 0.0], (-2.0, 2.0), 1.0, 40.0, 360.0);
        assert_eq!(m.offset, (-1.0, 1.0));
        assert_eq!(m.turn_deg, 315.0);
        assert_eq!(m.side_m, 400.0);
        assert!((m.distance_m - 2f64.sqrt() * 20.0).abs() < 1e-12);
    }

    #[test]
    fn clamping_keeps_direction() {
        let limits = Limits {
            max_horizontal_m: 10.0,
            max_vertical_m: 5.0,
            min_z_m: 20.0,
            max_z_m: 100.0,
        };
        assert_eq!(
            clamp_displacement(50.0, [30.0, 40.0, -8.0], &limits),
            [6.0, 8.0, -5.0]
        );
        assert_eq!(
            clamp_displacement(22.0, [1.0, 1.0, -4.0], &limits),
            [1.0, 1.0, -2.0],
            "floor at 20 m"
        );
        assert_eq!(heading_of(1.0, 0.0), 90.0);
        assert_eq!(heading_of(0.0, -1.0), 180.0);
        assert_eq!(heading_of(-1.0, 0.0), 270.0);
    }

    proptest::proptest! {
        #[test]
        fn progress_label_is_within_unit_interval(
            p in proptest::array::uniform3(-100.0f64..100.0),
            s in proptest::array::uniform3(-100.0f64..100.0),
            g in proptest::array::uniform3(-100.0f64..100.0),
        ) {
            let phi = progress_label(&p, &s, &g);
            proptest::prop_assert!((0.0..=1.0).contains(&phi));
        }

        #[test]
        fn clamped_displacements_respect_the_limits(
            z in 20.0f64..100.0, dx in -500.0f64..500.0, dy in -500.0f64..500.0, dz in -50.0f64..50.0
        ) {
            let limits = Limits { max_horizontal_m: 10.0, max_vertical_m: 5.0, min_z_m: 20.0, max_z_m: 100.0 };
            let d = clamp_displacement(z, [dx, dy, dz], &limits);
            proptest::prop_assert!(d[0].hypot(d[1]) <= 10.0 + 1e-9);
            proptest::prop_assert!(d[2].abs() <= 5.0 + 1e-9);
            proptest::prop_assert!((20.0..=100.0).contains(&(z + d[2])));
            // Direction is kept: the clamped vector is a non-negative multiple of the original.
            proptest::prop_assert!((d[0] * dy - d[1] * dx).abs() <= 1e-6 * (1.0 + dx.abs() + dy.abs()));
        }
    }
}
