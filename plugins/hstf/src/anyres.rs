//! AnyRes tiling of R_t (as in LLaVA-NeXT / LLaVA-OneVision): pick the tile grid that keeps the
//! most resolution, resize R_t into the grid's mosaic keeping its aspect ratio, pad with zeros,
//! and cut the mosaic into tiles at the vision encoder's input size; plus one global view.
//!
//! Sizes are computed with exact integer arithmetic where the reference code uses floats, so that
//! borderline cases (e.g. `ceil(224.00000000000003)`) cannot change a size by one pixel.

use std::ops::Range;

use crate::raster::{prefetch, ColumnTaps, Filter, RgbRect, RowRenderer, Tap};

/// How many output rows ahead of the one being rendered their lines are requested: about 8 KB
/// for 224-pixel rows.
const OUT_AHEAD: usize = 12;

/// A tile grid: `rows × cols` tiles.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Grid {
    pub rows: usize,
    pub cols: usize,
}

/// Every grid with at most `max_tiles` tiles, ordered by rows then columns.
pub fn grids_up_to(max_tiles: usize) -> Vec<Grid> {
    let mut grids = Vec::new();
    for rows in 1..=max_tiles {
        for cols in 1..=max_tiles / rows {
            grids.push(Grid { rows, cols });
        }
    }
    grids
}

/// LLaVA's `select_best_resolution`: the grid whose mosaic (`cols·tile × rows·tile`) keeps the
/// largest effective resolution of a `width × height` image after an aspect-preserving fit
/// (capped at the original resolution), ties broken by the least wasted area, then by order.
pub fn select_grid(width: usize, height: usize, tile: usize, grids: &[Grid]) -> Grid {
    let mut best = grids[0];
    let mut best_effective = 0usize;
    let mut best_wasted = usize::MAX;
    for &g in grids {
        let (tw, th) = (g.cols * tile, g.rows * tile);
        // scale = min(tw / width, th / height), applied with floor as Python's int() does.
        let (dw, dh) = if tw * height <= th * width {
            (tw, height * tw / width)
        } else {
            (width * th / height, th)
        };
        let effective = (dw * dh).min(width * height);
        let wasted = tw * th - effective;
        if effective > best_effective || (effective == best_effective && wasted < best_wasted) {
            best = g;
            best_effective = effective;
            best_wasted = wasted;
        }
    }
    best
}

/// Where a `width × height` source lands inside a target image: scaled to `new_w × new_h` and
/// pasted at integer offset `(off_u, off_v)`; target pixels outside are zero.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Fit {
    pub src_w: usize,
    pub src_h: usize,
    pub new_w: usize,
    pub new_h: usize,
    pub off_u: usize,
    pub off_v: usize,
}

impl Fit {
    /// LLaVA's `resize_and_pad_image`: aspect-preserving resize to fit `target_w × target_h`,
    /// rounding the shorter side up, centred with integer offsets.
    pub fn resize_and_pad(width: usize, height: usize, target_w: usize, target_h: usize) -> Fit {
        let (new_w, new_h) = if target_w * height < target_h * width {
            // scale_w < scale_h: width fills the target.
            (target_w, (height * target_w).div_ceil(width).min(target_h))
        } else {
            ((width * target_h).div_ceil(height).min(target_w), target_h)
        };
        Fit {
            src_w: width,
            src_h: height,
            new_w,
            new_h,
            off_u: (target_w - new_w) / 2,
            off_v: (target_h - new_h) / 2,
        }
    }

    /// Plain resize to the whole target (aspect ratio not kept).
    pub fn stretch(width: usize, height: usize, target_w: usize, target_h: usize) -> Fit {
        Fit {
            src_w: width,
            src_h: height,
            new_w: target_w,
            new_h: target_h,
            off_u: 0,
            off_v: 0,
        }
    }

    pub fn scale_u(&self) -> f64 {
        self.new_w as f64 / self.src_w as f64
    }

    pub fn scale_v(&self) -> f64 {
        self.new_h as f64 / self.src_h as f64
    }

    /// Renders the window `[row0, row0 + rows)` × `[col0, col0 + cols)` of the target image into
    /// `out` (`rows × cols × 3`), sampling `src` at each target pixel centre. Column taps are
    /// computed once per window and each sampled source row is mixed along x once.
    #[allow(clippy::too_many_arguments)]
    pub fn render_window(
        &self,
        src: &RgbRect<'_>,
        filter: Filter,
        row0: usize,
        col0: usize,
        rows: usize,
        cols: usize,
        out: &mut [u8],
    ) {
        let window = Window {
            row0,
            col0,
            rows,
            cols,
        };
        self.render_part(src, filter, window, 0..rows, 0..cols, out);
    }

    /// Renders only rows `part_rows` × columns `part_cols` (relative to the window) of `window`
    /// into `out`, the whole window's buffer (`rows × cols × 3`); the rest of `out` is left as it
    /// is. Each pixel gets the value [`Fit::render_window`] gives it.
    pub fn render_part(
        &self,
        src: &RgbRect<'_>,
        filter: Filter,
        window: Window,
        part_rows: Range<usize>,
        part_cols: Range<usize>,
        out: &mut [u8],
    ) {
        let Window {
            row0,
            col0,
            rows,
            cols,
        } = window;
        let (ca, cb) = (part_cols.start.min(cols), part_cols.end.min(cols));
        if ca >= cb {
            return;
        }
        let (su, sv) = (self.scale_u(), self.scale_v());
        // Part columns inside the fitted image: [c_lo, c_hi) relative to the window.
        let c_lo = self.off_u.clamp(col0 + ca, col0 + cb) - col0;
        let c_hi = (self.off_u + self.new_w).clamp(col0 + ca, col0 + cb) - col0;
        let taps = ColumnTaps::new((col0 + c_lo..col0 + c_hi).map(|tc| {
            let u = ((tc - self.off_u) as f64 + 0.5) / su;
            Tap::new(u, src.cols, filter)
        }));
        let mut renderer = RowRenderer::new(*src, &taps);
        let last = part_rows.end.min(rows);
        let out_line = |r: usize| 3 * (r * cols + ca)..3 * (r * cols + cb);
        for r in part_rows.start..(part_rows.start + OUT_AHEAD).min(last) {
            prefetch(out, out_line(r));
        }
        for r in part_rows.start..last {
            let tr = row0 + r;
            // `out` is the plugin's output buffer, out of the caches after the graphs of a step
            // ran: without asking ahead, each row's stores wait for its lines to be read.
            if r + OUT_AHEAD < last {
                prefetch(out, out_line(r + OUT_AHEAD));
            }
            let line = &mut out[out_line(r)];
            if tr < self.off_v || tr >= self.off_v + self.new_h || c_lo == c_hi {
                line.fill(0);
                continue;
            }
            let (lo, hi) = (c_lo - ca, c_hi - ca);
            line[..3 * lo].fill(0);
            line[3 * hi..].fill(0);
            if tr + 1 < self.off_v + self.new_h && r + 1 < last {
                let next = ((tr + 1 - self.off_v) as f64 + 0.5) / sv;
                renderer.prefetch(Tap::new(next, src.rows, filter));
            }
            let v = ((tr - self.off_v) as f64 + 0.5) / sv;
            renderer.render(Tap::new(v, src.rows, filter), &mut line[3 * lo..3 * hi]);
        }
    }

    /// The rows and the columns of `window` (relative to it) whose samples read a source pixel
    /// inside `changed` (`rows`, `cols`, in source pixels); empty ranges when none do. Every
    /// other pixel of the window keeps its value when only `changed` changed in the source.
    pub fn touched(
        &self,
        filter: Filter,
        window: Window,
        changed_rows: Range<usize>,
        changed_cols: Range<usize>,
    ) -> (Range<usize>, Range<usize>) {
        let rows = touched_along(
            self.off_v,
            self.new_h,
            self.scale_v(),
            self.src_h,
            filter,
            window.row0..window.row0 + window.rows,
            &changed_rows,
        );
        let cols = touched_along(
            self.off_u,
            self.new_w,
            self.scale_u(),
            self.src_w,
            filter,
            window.col0..window.col0 + window.cols,
            &changed_cols,
        );
        if rows.is_empty() || cols.is_empty() {
            return (0..0, 0..0);
        }
        (rows, cols)
    }
}

/// A window of a target image: `[row0, row0 + rows)` × `[col0, col0 + cols)`.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct Window {
    pub row0: usize,
    pub col0: usize,
    pub rows: usize,
    pub cols: usize,
}

/// Along one axis: the target positions in `span` (returned relative to its start) whose tap
/// reads a source index in `changed`. A tap reads `i0 ..= i1`, and both grow with the position,
/// so those positions are one range: from the first whose `i1` reaches `changed` to the last
/// whose `i0` is still inside it, found by bisection.
fn touched_along(
    off: usize,
    new: usize,
    scale: f64,
    n_src: usize,
    filter: Filter,
    span: Range<usize>,
    changed: &Range<usize>,
) -> Range<usize> {
    let tap = |t: usize| Tap::new(((t - off) as f64 + 0.5) / scale, n_src, filter);
    let (lo, hi) = (span.start.max(off), span.end.min(off + new));
    if lo >= hi || changed.is_empty() {
        return 0..0;
    }
    let first = partition_point(lo, hi, |t| tap(t).i1 < changed.start);
    let end = partition_point(first, hi, |t| tap(t).i0 < changed.end);
    if first >= end {
        0..0
    } else {
        first - span.start..end - span.start
    }
}

/// The first position in `lo..hi` where `below` is false (`hi` when it never is); `below` must be
/// true then false along the range.
fn partition_point(mut lo: usize, mut hi: usize, below: impl Fn(usize) -> bool) -> usize {
    while lo < hi {
        let mid = lo + (hi - lo) / 2;
        if below(mid) {
            lo = mid + 1;
        } else {
            hi = mid;
        }
    }
    lo
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn grid_selection_follows_llava() {
        let grids = grids_up_to(4);
        assert_eq!(
            grids,
            vec![
                Grid { rows: 1, cols: 1 },
                Grid { rows: 1, cols: 2 },
                Grid { rows: 1, cols: 3 },
                Grid { rows: 1, cols: 4 },
                Grid { rows: 2, cols: 1 },
                Grid { rows: 2, cols: 2 },
                Grid { rows: 3, cols: 1 },
                Grid { rows: 4, cols: 1 },
            ]
        );
        // Small images fit any grid without loss: the least wasted area (1×1) wins.
        assert_eq!(select_grid(100, 60, 224, &grids), Grid { rows: 1, cols: 1 });
        // 448×224 fits 1×2 exactly (effective 100352, nothing wasted).
        assert_eq!(
            select_grid(448, 224, 224, &grids),
            Grid { rows: 1, cols: 2 }
        );
        // 400×400: 2×2 keeps all 160000 pixels; 1×1 only 224² = 50176.
        assert_eq!(
            select_grid(400, 400, 224, &grids),
            Grid { rows: 2, cols: 2 }
        );
        // 224×700 (tall): 3×1 → scale min(224/224, 672/700) = 0.96 → 215×672 = 144480;
        // 4×1 → scale 1 → 156800 = all; so 4×1.
        assert_eq!(
            select_grid(224, 700, 224, &grids),
            Grid { rows: 4, cols: 1 }
        );
    }

    #[test]
    fn resize_and_pad_sizes_and_offsets() {
        // 300×100 into 448×224: scale_w = 1.493 < scale_h = 2.24 → 448 × ceil(149.33) = 150,
        // offset ((448 − 448) / 2, (224 − 150) / 2) = (0, 37).
        let f = Fit::resize_and_pad(300, 100, 448, 224);
        assert_eq!((f.new_w, f.new_h, f.off_u, f.off_v), (448, 150, 0, 37));
        // Tall source: width rounds up.
        let f = Fit::resize_and_pad(10, 30, 224, 224);
        assert_eq!((f.new_w, f.new_h, f.off_u, f.off_v), (75, 224, 74, 0));
        // Exact fits need no float luck: 4×2 into 448×224 is 448×224, not 448×225.
        let f = Fit::resize_and_pad(4, 2, 448, 224);
        assert_eq!((f.new_w, f.new_h), (448, 224));
    }

    proptest::proptest! {
        /// The row-wise renderer gives exactly what sampling every target pixel centre would
        /// (small sizes: every edge case; larger ones: long runs for the vector path, which
        /// reads past a row and so is not taken on the buffer's last row).
        #[test]
        fn window_rendering_equals_per_pixel_sampling(
            (w, h, tw, th) in proptest::prop_oneof![
                (1usize..9, 1usize..9, 1usize..12, 1usize..12),
                (20usize..90, 2usize..12, 20usize..90, 2usize..12),
            ],
            seed in 0u32..1000, bilinear in proptest::bool::ANY, stretch in proptest::bool::ANY,
        ) {
            let data: Vec<u8> = (0..(w + 2) * (h + 1) * 3).map(|i| ((i as u32 * 37 + seed) % 256) as u8).collect();
            let src = RgbRect { data: &data, stride: w + 2, row0: 1, col0: 2, rows: h, cols: w };
            let filter = if bilinear { Filter::Bilinear } else { Filter::Nearest };
            let fit = if stretch { Fit::stretch(w, h, tw, th) } else { Fit::resize_and_pad(w, h, tw, th) };
            let mut out = vec![7u8; tw * th * 3];
            fit.render_window(&src, filter, 0, 0, th, tw, &mut out);
            for r in 0..th {
                for c in 0..tw {
                    let inside = c >= fit.off_u && c < fit.off_u + fit.new_w && r >= fit.off_v && r < fit.off_v + fit.new_h;
                    let expected = if inside {
                        let u = ((c - fit.off_u) as f64 + 0.5) / fit.scale_u();
                        let v = ((r - fit.off_v) as f64 + 0.5) / fit.scale_v();
                        src.sample(u, v, filter)
                    } else {
                        [0, 0, 0]
                    };
                    let i = 3 * (r * tw + c);
                    proptest::prop_assert_eq!(&out[i..i + 3], &expected[..]);
                }
            }
        }
    }

    proptest::proptest! {
        /// The bisection finds exactly the positions a scan of every tap finds.
        #[test]
        fn touched_positions_are_those_whose_taps_read_the_changed_pixels(
            (src, height, target) in (1usize..60, 1usize..60, 1usize..200),
            (a, len) in (0usize..60, 0usize..20),
            (start, width) in (0usize..200, 1usize..200),
            bilinear in proptest::bool::ANY,
        ) {
            let filter = if bilinear { Filter::Bilinear } else { Filter::Nearest };
            // Taller sources are padded along x: positions before `off_u` read nothing.
            let fit = Fit::resize_and_pad(src, height, target, target);
            let changed = a..a + len;
            let span = start..start + width;
            let got = touched_along(fit.off_u, fit.new_w, fit.scale_u(), src, filter, span.clone(), &changed);
            let scanned: Vec<usize> = (span.start.max(fit.off_u)..span.end.min(fit.off_u + fit.new_w))
                .filter(|&t| {
                    let tap = Tap::new(((t - fit.off_u) as f64 + 0.5) / fit.scale_u(), src, filter);
                    changed.contains(&tap.i0) || changed.contains(&tap.i1)
                })
                .map(|t| t - span.start)
                .collect();
            proptest::prop_assert_eq!(got.collect::<Vec<_>>(), scanned);
        }
    }

    #[test]
    fn nearest_render_of_a_known_pattern() {
        // Source 2×1: red, green. Target 4×4 with pad: new 4×2 at offset (0, 1).
        let data = [255, 0, 0, 0, 255, 0];
        let src = RgbRect {
            data: &data,
            stride: 2,
            row0: 0,
            col0: 0,
            rows: 1,
            cols: 2,
        };
        let f = Fit::resize_and_pad(2, 1, 4, 4);
        assert_eq!((f.new_w, f.new_h, f.off_u, f.off_v), (4, 2, 0, 1));
        let mut out = vec![9u8; 4 * 4 * 3];
        f.render_window(&src, Filter::Nearest, 0, 0, 4, 4, &mut out);
        let px = |r: usize, c: usize| [out[3 * (4 * r + c)], out[3 * (4 * r + c) + 1]];
        assert_eq!(px(0, 0), [0, 0], "padding row");
        assert_eq!(px(1, 0), [255, 0]);
        assert_eq!(px(1, 1), [255, 0]);
        assert_eq!(px(2, 2), [0, 255]);
        assert_eq!(px(2, 3), [0, 255]);
        assert_eq!(px(3, 3), [0, 0], "padding row");
    }
}
