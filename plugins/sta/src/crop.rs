//! The math of STA's inputs: adaptive average pooling of a feature grid, the cell discs around a
//! projected waypoint, and the gathering of those cells from the map's feature grid.

use aeronav_plugin_sdk::prefetch;

/// Integer cell offsets `(d_row, d_col)` whose Euclidean length is at most `radius`, ordered by
/// distance, then row, then column. Slot `k` of a crop always holds the same offset, so a learned
/// attention sees a fixed layout, and the offsets of any smaller radius are a prefix: for radius
/// 1, 2, 3 the first 5, 13 and 29 slots (Gauss's circle problem).
pub fn disc_offsets(radius: f64) -> Vec<(i64, i64)> {
    let reach = radius.floor() as i64;
    let r2 = radius * radius;
    let mut out = Vec::new();
    for dr in -reach..=reach {
        for dc in -reach..=reach {
            if ((dr * dr + dc * dc) as f64) <= r2 {
                out.push((dr, dc));
            }
        }
    }
    out.sort_by_key(|&(dr, dc)| (dr * dr + dc * dc, dr, dc));
    out
}

/// How many of the (distance-ordered) `offsets` lie within `radius`.
pub fn prefix_within(offsets: &[(i64, i64)], radius: f64) -> usize {
    offsets
        .iter()
        .take_while(|&&(dr, dc)| ((dr * dr + dc * dc) as f64) <= radius * radius)
        .count()
}

/// PyTorch's `AdaptiveAvgPool2d` on an `h × w × d` grid (row-major, channels last) to
/// `ph × pw` tokens of `d` channels: bin `i` covers rows `floor(i·h/ph) .. ceil((i+1)·h/ph)`,
/// likewise for columns. Writes `ph·pw·d` values into `out`, token-major in row-major order.
pub fn adaptive_avg_pool(
    grid: &[f32],
    h: usize,
    w: usize,
    d: usize,
    ph: usize,
    pw: usize,
    out: &mut [f32],
) {
    assert_eq!(grid.len(), h * w * d);
    assert_eq!(out.len(), ph * pw * d);
    let mut acc = vec![0.0f64; d];
    for i in 0..ph {
        let (r0, r1) = (i * h / ph, ((i + 1) * h).div_ceil(ph));
        for j in 0..pw {
            let (c0, c1) = (j * w / pw, ((j + 1) * w).div_ceil(pw));
            acc.fill(0.0);
            for r in r0..r1 {
                for c in c0..c1 {
                    let cell = &grid[(r * w + c) * d..(r * w + c + 1) * d];
                    for (a, &v) in acc.iter_mut().zip(cell) {
                        *a += v as f64;
                    }
                }
            }
            let n = ((r1 - r0) * (c1 - c0)) as f64;
            let token = &mut out[(i * pw + j) * d..(i * pw + j + 1) * d];
            for (t, a) in token.iter_mut().zip(&acc) {
                *t = (*a / n) as f32;
            }
        }
    }
}

/// The feature-grid cell `(row, col)` that contains world point `(x, y)` under the row-major
/// affine `grid_from_world` (`u = a·x + b·y + c` is the column coordinate, `v` the row coordinate).
/// May lie outside the grid.
pub fn project_cell(grid_from_world: &[f64; 6], x: f64, y: f64) -> (i64, i64) {
    let g = grid_from_world;
    let u = g[0] * x + g[1] * y + g[2];
    let v = g[3] * x + g[4] * y + g[5];
    (v.floor() as i64, u.floor() as i64)
}

/// How many slots ahead of the one being written [`gather_crop`] asks for the output's lines
/// (4 KB at 256 channels).
const AHEAD_SLOTS: usize = 4;

/// A feature grid `rows × cols × dim`, row-major, channels last.
#[derive(Debug, Clone, Copy)]
pub struct FeatureGrid<'a> {
    pub data: &'a [f32],
    pub rows: usize,
    pub cols: usize,
    pub dim: usize,
}

/// Gathers the cells at `center + offset` for each offset into slots `0..offsets.len()` of
/// `tokens` (`n_slots × dim`), `mask` (`n_slots`) and `cells` (`n_slots × 2`). Slots of offsets that
/// fall outside the grid, and padding slots beyond `offsets.len()`, get zero tokens, mask 0 and
/// cell `(-1, -1)`. Returns the number of valid cells.
pub fn gather_crop(
    map: &FeatureGrid<'_>,
    center: (i64, i64),
    offsets: &[(i64, i64)],
    tokens: &mut [f32],
    mask: &mut [f32],
    cells: &mut [i64],
) -> usize {
    let d = map.dim;
    let mut valid = 0;
    // `tokens` is the plugin's output buffer, out of the caches after the host's graphs ran: its
    // lines are asked for a few slots ahead, so that the stores do not each wait for a read.
    let slot_span = |slot: usize| slot * d..(slot + 1) * d;
    for slot in 0..AHEAD_SLOTS.min(offsets.len()) {
        prefetch(&tokens[slot_span(slot)]);
    }
    // Each slot is written once, with the cell's features or with zeros: at a full history
    // this is a megabyte per step.
    for (slot, &(dr, dc)) in offsets.iter().enumerate() {
        if slot + AHEAD_SLOTS < offsets.len() {
            prefetch(&tokens[slot_span(slot + AHEAD_SLOTS)]);
        }
        let (r, c) = (center.0 + dr, center.1 + dc);
        let dst = &mut tokens[slot_span(slot)];
        if r < 0 || c < 0 || r >= map.rows as i64 || c >= map.cols as i64 {
            dst.fill(0.0);
            mask[slot] = 0.0;
            cells[2 * slot..2 * slot + 2].fill(-1);
            continue;
        }
        let (r, c) = (r as usize, c as usize);
        dst.copy_from_slice(&map.data[(r * map.cols + c) * d..(r * map.cols + c + 1) * d]);
        mask[slot] = 1.0;
        cells[2 * slot] = r as i64;
        cells[2 * slot + 1] = c as i64;
        valid += 1;
    }
    // Slots past the offsets (none when the buffers are sized to them) stay empty.
    tokens[offsets.len() * d..].fill(0.0);
    mask[offsets.len()..].fill(0.0);
    cells[2 * offsets.len()..].fill(-1);
    valid
}

#[cfg(test)]
mod tests {
    use super::*;
    use std::collections::BTreeSet;

    /// The cell sets around (5, 5) for radii 1, 2, 3, written out by hand.
    #[test]
    fn cell_sets_for_radius_1_2_3() {
        let around = |r: f64| -> BTreeSet<(i64, i64)> {
            disc_offsets(r)
                .into_iter()
                .map(|(dr, dc)| (5 + dr, 5 + dc))
                .collect()
        };
        let r1: BTreeSet<_> = [(4, 5), (5, 4), (5, 5), (5, 6), (6, 5)]
            .into_iter()
            .collect();
        assert_eq!(around(1.0), r1);

        // Radius 2 adds the four diagonals (√2) and the four cells at distance 2.
        let mut r2 = r1.clone();
        r2.extend([
            (4, 4),
            (4, 6),
            (6, 4),
            (6, 6),
            (3, 5),
            (7, 5),
            (5, 3),
            (5, 7),
        ]);
        assert_eq!(around(2.0), r2);
        assert_eq!(r2.len(), 13);

        // Radius 3 adds distance √5 (8 cells), √8 (4), and 3 (4): (±1, ±2), (±2, ±1), (±2, ±2), (±3, 0), (0, ±3).
        let mut r3 = r2.clone();
        for (a, b) in [(1, 2), (2, 1), (2, 2)] {
            for (sa, sb) in [(1, 1), (1, -1), (-1, 1), (-1, -1)] {
                r3.insert((5 + sa * a, 5 + sb * b));
            }
        }
        r3.extend([(2, 5), (8, 5), (5, 2), (5, 8)]);
        assert_eq!(around(3.0), r3);
        assert_eq!(r3.len(), 29);
        // √10 ≈ 3.16 (e.g. (3, 1)) is outside radius 3.
        assert!(!around(3.0).contains(&(8, 6)));
        assert_eq!(disc_offsets(1.5).len(), 9, "radius 1.5 adds the diagonals");
    }

    #[test]
    fn offsets_are_ordered_by_distance_and_nest() {
        assert_eq!(
            disc_offsets(1.0),
            vec![(0, 0), (-1, 0), (0, -1), (0, 1), (1, 0)]
        );
        let three = disc_offsets(3.0);
        assert_eq!(&three[..13], &disc_offsets(2.0)[..]);
        assert_eq!(&three[..5], &disc_offsets(1.0)[..]);
        assert_eq!(
            [1.0, 2.0, 3.0].map(|r| prefix_within(&three, r)),
            [5, 13, 29]
        );
        assert_eq!(prefix_within(&three, 0.5), 1);
    }

    #[test]
    fn adaptive_pool_hand_computed() {
        // 3×3 grid, d = 1, values 1..9, pooled to 2×2: bins rows {0,1},{1,2} × cols {0,1},{1,2}.
        let grid: Vec<f32> = (1..=9).map(|v| v as f32).collect();
        let mut out = [0.0f32; 4];
        adaptive_avg_pool(&grid, 3, 3, 1, 2, 2, &mut out);
        assert_eq!(out, [3.0, 4.0, 6.0, 7.0]);
        // 4×2, d = 2 to 2×1: mean of each 2×2 block, channel-wise.
        let grid: Vec<f32> = (0..16).map(|v| v as f32).collect();
        let mut out = [0.0f32; 4];
        adaptive_avg_pool(&grid, 4, 2, 2, 2, 1, &mut out);
        assert_eq!(out, [3.0, 4.0, 11.0, 12.0]);
    }

    #[test]
    fn gather_masks_cells_outside_the_grid() {
        // 3×3 grid with d = 1, value = 10·row + col. Radius 1 around the corner (0, 0).
        let data: Vec<f32> = (0..3)
            .flat_map(|r| (0..3).map(move |c| (10 * r + c) as f32))
            .collect();
        let map = FeatureGrid {
            data: &data,
            rows: 3,
            cols: 3,
            dim: 1,
        };
        let offsets = disc_offsets(1.0);
        let (mut t, mut m, mut c) = (vec![9.0; 6], vec![9.0; 6], vec![9; 12]);
        let valid = gather_crop(&map, (0, 0), &offsets, &mut t, &mut m, &mut c);
        assert_eq!(valid, 3);
        // Offsets (0,0), (-1,0), (0,-1), (0,1), (1,0) + one padding slot.
        assert_eq!(m, vec![1.0, 0.0, 0.0, 1.0, 1.0, 0.0]);
        assert_eq!(t, vec![0.0, 0.0, 0.0, 1.0, 10.0, 0.0]);
        assert_eq!(c, vec![0, 0, -1, -1, -1, -1, 0, 1, 1, 0, -1, -1]);
    }

    #[test]
    fn projection_floors_to_the_containing_cell() {
        let g = [0.5, 0.0, 1.0, 0.0, -0.5, 2.0];
        assert_eq!(project_cell(&g, 3.0, 1.0), (1, 2), "u = 2.5, v = 1.5");
        assert_eq!(project_cell(&g, -3.0, 5.0), (-1, -1), "u = -0.5, v = -0.5");
    }

    proptest::proptest! {
        #[test]
        fn disc_is_symmetric_and_exact(r in 0.0f64..6.0) {
            let offs = disc_offsets(r);
            let set: BTreeSet<_> = offs.iter().copied().collect();
            proptest::prop_assert_eq!(set.len(), offs.len());
            for &(a, b) in &offs {
                proptest::prop_assert!(((a * a + b * b) as f64) <= r * r);
                proptest::prop_assert!(set.contains(&(-a, b)) && set.contains(&(b, a)));
            }
            let reach = r.floor() as i64 + 1;
            for a in -reach..=reach {
                for b in -reach..=reach {
                    if ((a * a + b * b) as f64) <= r * r {
                        proptest::prop_assert!(set.contains(&(a, b)));
                    }
                }
            }
        }

        #[test]
        fn pooling_to_the_full_size_is_the_identity(h in 1usize..6, w in 1usize..6, d in 1usize..4) {
            let grid: Vec<f32> = (0..h * w * d).map(|v| v as f32 * 0.5).collect();
            let mut out = vec![0.0; h * w * d];
            adaptive_avg_pool(&grid, h, w, d, h, w, &mut out);
            proptest::prop_assert_eq!(out, grid);
        }
    }
}
