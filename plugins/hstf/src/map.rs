//! The world-aligned global map M_t: views pasted at their geolocation, an explored mask, and the
//! incrementally kept bounding rectangle of explored pixels (R_t).

use crate::affine::Affine;
use crate::raster::{Filter, RgbImage, RgbRect};

/// Where a view was taken: centre `(x, y)` in metres (x east, y north), the side of the square
/// ground footprint across the image (metres), and the compass heading in degrees (0 = north/+y,
/// 90 = east/+x). The image's top row is the footprint's front edge, its left column the left edge.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct ViewPose {
    pub x: f64,
    pub y: f64,
    pub side_m: f64,
    pub heading_deg: f64,
}

/// The largest view whose every line the paste prefetches (a 224² view is 147 KiB).
const VIEW_PREFETCH_MAX_BYTES: usize = 1 << 20;

/// How the canvas is laid out.
#[derive(Debug, Clone, PartialEq)]
pub struct MapConfig {
    /// Ground resolution of the canvas.
    pub meters_per_pixel: f64,
    /// The canvas is `size_px × size_px`; this bounds memory (4 bytes per pixel).
    pub size_px: usize,
    /// `(x_min, y_max)`: world position of the canvas's top-left corner. `None`: each episode's
    /// canvas is centred on its first view, snapped to the pixel grid.
    pub origin: Option<(f64, f64)>,
    /// How a view is sampled when pasted.
    pub filter: Filter,
}

/// A rectangle of canvas pixels.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct PixelRect {
    pub row0: usize,
    pub col0: usize,
    pub rows: usize,
    pub cols: usize,
}

impl PixelRect {
    fn union(self, other: PixelRect) -> PixelRect {
        let row0 = self.row0.min(other.row0);
        let col0 = self.col0.min(other.col0);
        let row1 = (self.row0 + self.rows).max(other.row0 + other.rows);
        let col1 = (self.col0 + self.cols).max(other.col0 + other.cols);
        PixelRect {
            row0,
            col0,
            rows: row1 - row0,
            cols: col1 - col0,
        }
    }
}

/// What one paste did.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub struct PasteStats {
    /// Canvas pixels written by this view.
    pub painted: u64,
    /// Of those, pixels that were unexplored before.
    pub newly_explored: u64,
    /// Footprint pixels that fell outside the canvas and were dropped.
    pub clipped: u64,
}

/// Why a view could not be pasted.
#[derive(Debug, Clone, PartialEq, Eq)]
pub enum PasteError {
    /// The image is empty or its byte length does not match its size.
    View(String),
    /// The pose is not finite or the side is not positive.
    Pose(String),
}

impl std::fmt::Display for PasteError {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        match self {
            PasteError::View(m) | PasteError::Pose(m) => f.write_str(m),
        }
    }
}

/// The global map of one episode.
pub struct GlobalMap {
    cfg: MapConfig,
    origin: Option<(f64, f64)>,
    rgb: Vec<u8>,
    explored: Vec<u8>,
    bbox: Option<PixelRect>,
    /// Canvas pixels whose colour or explored state changed since [`GlobalMap::take_changed`]
    /// last asked.
    changed: Option<PixelRect>,
    explored_count: u64,
}

impl GlobalMap {
    pub fn new(cfg: MapConfig) -> GlobalMap {
        GlobalMap {
            origin: cfg.origin,
            cfg,
            rgb: Vec::new(),
            explored: Vec::new(),
            bbox: None,
            changed: None,
            explored_count: 0,
        }
    }

    pub fn config(&self) -> &MapConfig {
        &self.cfg
    }

    /// Starts a new episode. Only the explored rectangle is cleared (everything outside it is
    /// still zero), so the cost is that of the last episode's map, not of the whole canvas.
    pub fn reset(&mut self) {
        if let Some(r) = self.bbox {
            let n = self.cfg.size_px;
            for row in r.row0..r.row0 + r.rows {
                let a = row * n + r.col0;
                self.explored[a..a + r.cols].fill(0);
                self.rgb[3 * a..3 * (a + r.cols)].fill(0);
            }
        }
        self.bbox = None;
        self.changed = None;
        self.explored_count = 0;
        self.origin = self.cfg.origin;
    }

    /// The bounding rectangle of the canvas pixels whose colour or explored state pastes changed
    /// since the last call (in canvas coordinates, inside [`GlobalMap::region`]); `None` when
    /// none did, as when a view is pasted again where it was with the same pixels (a drone
    /// holding its position). A reset clears the whole map without counting as a change: after
    /// one, nothing rendered earlier is valid.
    pub fn take_changed(&mut self) -> Option<PixelRect> {
        self.changed.take()
    }

    /// The bounding rectangle of explored pixels (R_t), `None` before anything was painted.
    pub fn region(&self) -> Option<PixelRect> {
        self.bbox
    }

    pub fn explored_pixels(&self) -> u64 {
        self.explored_count
    }

    /// World → canvas pixel coordinates; `None` before the first view fixed the origin.
    pub fn canvas_from_world(&self) -> Option<Affine> {
        let (x_min, y_max) = self.origin?;
        let k = 1.0 / self.cfg.meters_per_pixel;
        Some(Affine {
            m: [[k, 0.0, -x_min * k], [0.0, -k, y_max * k]],
        })
    }

    /// World → R_t pixel coordinates.
    pub fn region_from_world(&self) -> Option<Affine> {
        let r = self.bbox?;
        Some(self.canvas_from_world()?.then_scale_offset(
            1.0,
            1.0,
            -(r.col0 as f64),
            -(r.row0 as f64),
        ))
    }

    /// `[x_min, y_min, x_max, y_max]` of R_t in world metres.
    pub fn region_bounds(&self) -> Option<[f64; 4]> {
        let r = self.bbox?;
        let (x0, y1) = self.origin?;
        let mpp = self.cfg.meters_per_pixel;
        Some([
            x0 + r.col0 as f64 * mpp,
            y1 - (r.row0 + r.rows) as f64 * mpp,
            x0 + (r.col0 + r.cols) as f64 * mpp,
            y1 - r.row0 as f64 * mpp,
        ])
    }

    /// R_t as a raster view into the canvas (unexplored pixels are zero).
    pub fn region_raster(&self) -> Option<RgbRect<'_>> {
        let r = self.bbox?;
        Some(RgbRect {
            data: &self.rgb,
            stride: self.cfg.size_px,
            row0: r.row0,
            col0: r.col0,
            rows: r.rows,
            cols: r.cols,
        })
    }

    /// Copies R_t's explored mask (1 = explored) into `out` (`rows × cols`).
    pub fn copy_region_mask(&self, out: &mut [u8]) {
        let Some(r) = self.bbox else { return };
        let n = self.cfg.size_px;
        for (i, dst) in out.chunks_exact_mut(r.cols).take(r.rows).enumerate() {
            let a = (r.row0 + i) * n + r.col0;
            dst.copy_from_slice(&self.explored[a..a + r.cols]);
        }
    }

    /// Pastes one view at its geolocation. Later views overwrite earlier ones where they overlap.
    /// A canvas pixel belongs to the footprint when its centre does. The cost is proportional to
    /// the footprint's area in canvas pixels, whatever the length of the history.
    pub fn paste(&mut self, view: &RgbImage<'_>, pose: ViewPose) -> Result<PasteStats, PasteError> {
        #[cfg(target_arch = "x86_64")]
        if paste_simd::available() {
            // SAFETY: AVX-512 F and DQ and AVX2 are present.
            return unsafe { self.paste_avx512(view, pose) };
        }
        #[cfg(target_arch = "x86_64")]
        if crate::raster::simd::avx2() {
            // SAFETY: AVX2 is present.
            return unsafe { self.paste_avx2(view, pose) };
        }
        self.paste_any::<false>(view, pose)
    }

    /// The same code compiled for AVX2: `floor` becomes one instruction instead of a libm call
    /// per sample (the results are the same: no floating-point operation changes).
    #[cfg(target_arch = "x86_64")]
    #[target_feature(enable = "avx2")]
    unsafe fn paste_avx2(
        &mut self,
        view: &RgbImage<'_>,
        pose: ViewPose,
    ) -> Result<PasteStats, PasteError> {
        self.paste_any::<false>(view, pose)
    }

    /// With bilinear sampling, eight canvas pixels of a row at a time ([`paste_simd`]).
    #[cfg(target_arch = "x86_64")]
    #[target_feature(enable = "avx512f,avx512dq,avx2")]
    unsafe fn paste_avx512(
        &mut self,
        view: &RgbImage<'_>,
        pose: ViewPose,
    ) -> Result<PasteStats, PasteError> {
        self.paste_any::<true>(view, pose)
    }

    /// `EIGHT`: sample runs of eight canvas pixels with [`paste_simd::bilinear8`] (only ever
    /// true inside `paste_avx512`, whose target features it needs).
    #[inline(always)]
    fn paste_any<const EIGHT: bool>(
        &mut self,
        view: &RgbImage<'_>,
        pose: ViewPose,
    ) -> Result<PasteStats, PasteError> {
        let (w, h) = (view.width, view.height);
        if w == 0 || h == 0 || view.data.len() != w * h * 3 {
            return Err(PasteError::View(format!(
                "must be a non-empty RGB8 image, found {w}×{h} with {} bytes",
                view.data.len()
            )));
        }
        if !(pose.x.is_finite() && pose.y.is_finite() && pose.heading_deg.is_finite()) {
            return Err(PasteError::Pose("x, y and heading must be finite".into()));
        }
        if !(pose.side_m.is_finite() && pose.side_m > 0.0) {
            return Err(PasteError::Pose(format!(
                "the view side must be a positive number of metres, found {}",
                pose.side_m
            )));
        }
        let mpp = self.cfg.meters_per_pixel;
        let n = self.cfg.size_px;
        let (x_min, y_max) = *self.origin.get_or_insert_with(|| {
            let extent = n as f64 * mpp;
            let x_min = ((pose.x - extent / 2.0) / mpp).floor() * mpp;
            let y_min = ((pose.y - extent / 2.0) / mpp).floor() * mpp;
            (x_min, y_min + extent)
        });
        if self.rgb.is_empty() {
            // Zeroed allocations come from untouched pages: memory is committed as views land.
            self.rgb = vec![0; n * n * 3];
            self.explored = vec![0; n * n];
        }

        // View pixels per metre (square pixels: the footprint is side × side·h/w).
        let k = w as f64 / pose.side_m;
        let (sin_h, cos_h) = pose.heading_deg.to_radians().sin_cos();
        let half_across = pose.side_m / 2.0;
        let half_along = pose.side_m * h as f64 / w as f64 / 2.0;
        // Canvas-pixel bounding box of the footprint's corners.
        let (mut u_lo, mut u_hi, mut v_lo, mut v_hi) = (f64::MAX, f64::MIN, f64::MAX, f64::MIN);
        for (sa, sf) in [(-1.0, -1.0), (-1.0, 1.0), (1.0, -1.0), (1.0, 1.0)] {
            // right = (cos h, −sin h), forward = (sin h, cos h)
            let x = pose.x + sa * half_across * cos_h + sf * half_along * sin_h;
            let y = pose.y - sa * half_across * sin_h + sf * half_along * cos_h;
            let (u, v) = ((x - x_min) / mpp, (y_max - y) / mpp);
            u_lo = u_lo.min(u);
            u_hi = u_hi.max(u);
            v_lo = v_lo.min(v);
            v_hi = v_hi.max(v);
        }
        let col_lo = (u_lo.floor() as i64) - 1;
        let col_hi = (u_hi.ceil() as i64) + 1;
        let row_lo = (v_lo.floor() as i64) - 1;
        let row_hi = (v_hi.ceil() as i64) + 1;

        // Every line the loop below reads or writes, requested up front: the view is read along
        // the footprint's rotated rows, which the hardware's stream detection does not follow. A
        // view larger than the caches is left alone: the loop may sample few of its lines.
        if view.data.len() <= VIEW_PREFETCH_MAX_BYTES {
            crate::raster::prefetch(view.data, 0..view.data.len());
        }
        let (c0, c1) = (
            col_lo.clamp(0, n as i64) as usize,
            (col_hi + 1).clamp(0, n as i64) as usize,
        );
        if c0 < c1 {
            for row in row_lo.clamp(0, n as i64) as usize..(row_hi + 1).clamp(0, n as i64) as usize
            {
                crate::raster::prefetch(&self.rgb, 3 * (row * n + c0)..3 * (row * n + c1));
                crate::raster::prefetch(&self.explored, row * n + c0..row * n + c1);
            }
        }

        let mut painter = Painter {
            rgb: &mut self.rgb,
            explored: &mut self.explored,
            n,
            stats: PasteStats::default(),
            rows: (i64::MAX, i64::MIN),
            cols: (i64::MAX, i64::MIN),
        };
        let (wf, hf) = (w as f64, h as f64);
        // The products of the column offsets with cos / sin, once per column (the same values the
        // per-pixel expression below would compute).
        let (dx_cos, dx_sin): (Vec<f64>, Vec<f64>) = (col_lo..=col_hi)
            .map(|col| {
                let dx = x_min + (col as f64 + 0.5) * mpp - pose.x;
                (dx * cos_h, dx * sin_h)
            })
            .unzip();
        // Along a row the view coordinates are linear in the column: only columns near the
        // footprint's chord are tested (two columns of margin; the exact test is still per pixel).
        let (du, dv) = (k * mpp * cos_h, -k * mpp * sin_h);
        let span = |f0: f64, slope: f64, hi: f64| -> (f64, f64) {
            if slope.abs() < 1e-6 {
                // Nearly constant along the row: test every column (rounding could matter more
                // than the margin).
                return (f64::NEG_INFINITY, f64::INFINITY);
            }
            let (a, b) = (-f0 / slope, (hi - f0) / slope);
            (a.min(b), a.max(b))
        };
        let by_eight = EIGHT && self.cfg.filter == Filter::Bilinear;
        for row in row_lo..=row_hi {
            let dy = y_max - (row as f64 + 0.5) * mpp - pose.y;
            let (dy_sin, dy_cos) = (dy * sin_h, dy * cos_h);
            let inside_rows = row >= 0 && (row as usize) < n;
            let u0 = k * (dx_cos[0] - dy_sin) + wf / 2.0;
            let v0 = hf / 2.0 - k * (dx_sin[0] + dy_cos);
            let (ua, ub) = span(u0, du, wf);
            let (va, vb) = span(v0, dv, hf);
            let (lo, hi) = (ua.max(va) - 2.0, ub.min(vb) + 2.0);
            if lo > hi {
                continue;
            }
            let last = (col_hi - col_lo) as f64;
            let (first_i, last_i) = (lo.max(0.0).floor() as i64, hi.min(last).ceil() as i64);
            let mut i = first_i;
            while i <= last_i {
                let (col, iu) = (col_lo + i, i as usize);
                #[cfg(target_arch = "x86_64")]
                if by_eight && inside_rows && i + 8 <= last_i + 1 && col >= 0 && col + 8 <= n as i64
                {
                    // SAFETY: `EIGHT` is only true inside `paste_avx512`, whose features these
                    // are; columns iu .. iu + 8 are within dx_cos and dx_sin (i + 7 <= last_i).
                    let samples = unsafe {
                        paste_simd::bilinear8(
                            view,
                            dx_cos[iu..iu + 8].try_into().expect("8 columns"),
                            dx_sin[iu..iu + 8].try_into().expect("8 columns"),
                            [dy_sin, dy_cos],
                            k,
                        )
                    };
                    if let Some((inside, rgb)) = samples {
                        for (j, p) in rgb.iter().enumerate() {
                            if inside & (1 << j) != 0 {
                                painter.put(
                                    row,
                                    col + j as i64,
                                    [*p as u8, (p >> 8) as u8, (p >> 16) as u8],
                                );
                            }
                        }
                        i += 8;
                        continue;
                    }
                }
                i += 1;
                // Position of the canvas pixel centre in view pixel coordinates.
                let uc = k * (dx_cos[iu] - dy_sin) + wf / 2.0;
                let vr = hf / 2.0 - k * (dx_sin[iu] + dy_cos);
                if !(uc >= 0.0 && uc < wf && vr >= 0.0 && vr < hf) {
                    continue;
                }
                if !(inside_rows && col >= 0 && (col as usize) < n) {
                    painter.stats.clipped += 1;
                    continue;
                }
                let rgb = match self.cfg.filter {
                    Filter::Nearest => view.nearest(uc, vr),
                    Filter::Bilinear => view.bilinear(uc, vr),
                };
                painter.put(row, col, rgb);
            }
        }
        let Painter {
            stats,
            rows: (r_min, r_max),
            cols: (c_min, c_max),
            ..
        } = painter;
        // Every newly explored pixel changed, so the rectangle of changes also extends R_t.
        if r_min <= r_max {
            let rect = PixelRect {
                row0: r_min as usize,
                col0: c_min as usize,
                rows: (r_max - r_min + 1) as usize,
                cols: (c_max - c_min + 1) as usize,
            };
            self.bbox = Some(match self.bbox {
                None => rect,
                Some(b) => b.union(rect),
            });
            self.changed = Some(match self.changed {
                None => rect,
                Some(c) => c.union(rect),
            });
        }
        self.explored_count += stats.newly_explored;
        Ok(stats)
    }
}

/// Writes sampled colours into the canvas, counting what it paints and bounding what changes.
struct Painter<'a> {
    rgb: &'a mut [u8],
    explored: &'a mut [u8],
    n: usize,
    stats: PasteStats,
    /// (min, max) of the changed pixels' rows and columns; min > max while none changed.
    rows: (i64, i64),
    cols: (i64, i64),
}

impl Painter<'_> {
    /// Canvas pixel (`row`, `col`), inside the canvas, takes `rgb`.
    #[inline(always)]
    fn put(&mut self, row: i64, col: i64, rgb: [u8; 3]) {
        let idx = row as usize * self.n + col as usize;
        self.stats.painted += 1;
        let pixel = &mut self.rgb[3 * idx..3 * idx + 3];
        let unexplored = self.explored[idx] == 0;
        if !unexplored && *pixel == rgb {
            // The same colour again: nothing that reads this pixel has to change.
            return;
        }
        pixel.copy_from_slice(&rgb);
        if unexplored {
            self.explored[idx] = 1;
            self.stats.newly_explored += 1;
        }
        self.rows = (self.rows.0.min(row), self.rows.1.max(row));
        self.cols = (self.cols.0.min(col), self.cols.1.max(col));
    }
}

/// The paste's bilinear samples eight canvas pixels at a time in AVX-512: the same
/// floating-point operations as the per-pixel code, lane by lane (a multiply, then an add; no
/// fused multiply-add), the same taps and the same integer mix, so every byte is the one
/// `RgbImage::bilinear` gives (`tests::eight_at_a_time_paints_what_one_at_a_time_does`). Per pixel
/// the compiled scalar path spent most of a paste on index arithmetic, clamps and bounds checks.
#[cfg(target_arch = "x86_64")]
mod paste_simd {
    use crate::raster::{RgbImage, WEIGHT_BITS, WEIGHT_ONE};
    use std::arch::x86_64::*;

    /// Whether this CPU runs [`bilinear8`].
    pub(super) fn available() -> bool {
        std::is_x86_feature_detected!("avx512f")
            && std::is_x86_feature_detected!("avx512dq")
            && std::is_x86_feature_detected!("avx2")
    }

    /// One axis's taps of eight sample coordinates over `n` pixels: first and second pixel and
    /// the second's weight, as `Tap::new(coord, n, Filter::Bilinear)` computes them.
    #[target_feature(enable = "avx512f,avx512dq,avx2")]
    #[inline]
    unsafe fn taps(coord: __m512d, n: usize) -> (__m512i, __m512i, __m256i) {
        let zero = _mm512_setzero_pd();
        let last = _mm512_set1_epi64(n as i64 - 1);
        let x = _mm512_sub_pd(coord, _mm512_set1_pd(0.5));
        let x0 = _mm512_roundscale_pd::<{ _MM_FROUND_TO_NEG_INF | _MM_FROUND_NO_EXC }>(x);
        // `(p.max(0.0) as usize).min(n - 1)`: p is finite in every lane that is used.
        let clamp =
            |p: __m512d| _mm512_min_epi64(_mm512_cvttpd_epi64(_mm512_max_pd(p, zero)), last);
        let i0 = clamp(x0);
        let i1 = clamp(_mm512_add_pd(x0, _mm512_set1_pd(1.0)));
        let w = _mm512_add_pd(
            _mm512_mul_pd(_mm512_sub_pd(x, x0), _mm512_set1_pd(WEIGHT_ONE as f64)),
            _mm512_set1_pd(0.5),
        );
        let w = _mm512_roundscale_pd::<{ _MM_FROUND_TO_NEG_INF | _MM_FROUND_NO_EXC }>(w);
        (i0, i1, _mm512_cvtepi64_epi32(_mm512_cvttpd_epi64(w)))
    }

    /// The view's bilinear samples at eight canvas pixels of one row: `dx_cos`, `dx_sin` their
    /// columns' products, `[dy_sin, dy_cos]` the row's, `k` view pixels per metre. Returns which
    /// lanes fall inside the view and each lane's colour as `R | G << 8 | B << 16`; `None` when a
    /// sample would read the view's last pixel, whose four-byte load would pass the end of the
    /// data (those pixels go one at a time).
    ///
    /// # Safety
    /// AVX-512 F and DQ and AVX2 must be present.
    #[target_feature(enable = "avx512f,avx512dq,avx2")]
    #[inline]
    pub(super) unsafe fn bilinear8(
        view: &RgbImage<'_>,
        dx_cos: &[f64; 8],
        dx_sin: &[f64; 8],
        [dy_sin, dy_cos]: [f64; 2],
        k: f64,
    ) -> Option<(u8, [u32; 8])> {
        let (wf, hf) = (view.width as f64, view.height as f64);
        let kv = _mm512_set1_pd(k);
        // uc = k·(dx_cos − dy_sin) + w/2, vr = h/2 − k·(dx_sin + dy_cos), as in `paste_any`.
        let uc = _mm512_add_pd(
            _mm512_mul_pd(
                kv,
                _mm512_sub_pd(_mm512_loadu_pd(dx_cos.as_ptr()), _mm512_set1_pd(dy_sin)),
            ),
            _mm512_set1_pd(wf / 2.0),
        );
        let vr = _mm512_sub_pd(
            _mm512_set1_pd(hf / 2.0),
            _mm512_mul_pd(
                kv,
                _mm512_add_pd(_mm512_loadu_pd(dx_sin.as_ptr()), _mm512_set1_pd(dy_cos)),
            ),
        );
        let zero = _mm512_setzero_pd();
        // Ordered comparisons: a NaN lane is outside, as `!(uc >= 0.0 && …)` makes it.
        let inside = _mm512_cmp_pd_mask::<_CMP_GE_OQ>(uc, zero)
            & _mm512_cmp_pd_mask::<_CMP_LT_OQ>(uc, _mm512_set1_pd(wf))
            & _mm512_cmp_pd_mask::<_CMP_GE_OQ>(vr, zero)
            & _mm512_cmp_pd_mask::<_CMP_LT_OQ>(vr, _mm512_set1_pd(hf));
        if inside == 0 {
            return Some((0, [0; 8]));
        }
        let (x0, x1, wx) = taps(uc, view.width);
        let (y0, y1, wy) = taps(vr, view.height);
        let width = _mm512_set1_epi64(view.width as i64);
        let three = _mm512_set1_epi64(3);
        let offset = |y: __m512i, x: __m512i| {
            _mm512_mullo_epi64(_mm512_add_epi64(_mm512_mullo_epi64(y, width), x), three)
        };
        let (o00, o01, o10, o11) = (
            offset(y0, x0),
            offset(y0, x1),
            offset(y1, x0),
            offset(y1, x1),
        );
        // o11 is the largest of the four; each load reads four bytes.
        let limit = _mm512_set1_epi64(view.data.len() as i64 - 4);
        if _mm512_mask_cmpgt_epi64_mask(inside, o11, limit) != 0 {
            return None;
        }
        let base = view.data.as_ptr() as *const i32;
        let none = _mm256_setzero_si256();
        let gather = |o: __m512i| _mm512_mask_i64gather_epi32::<1>(none, inside, o, base);
        let (a, b, c, d) = (gather(o00), gather(o01), gather(o10), gather(o11));
        let one = _mm256_set1_epi32(WEIGHT_ONE as i32);
        let (wx1, wy1) = (_mm256_sub_epi32(one, wx), _mm256_sub_epi32(one, wy));
        let round = _mm256_set1_epi32(1 << (2 * WEIGHT_BITS - 1));
        let byte = _mm256_set1_epi32(0xff);
        let mut packed = _mm256_setzero_si256();
        for shift in [0, 8, 16] {
            let s = _mm_cvtsi32_si128(shift);
            let channel = |v: __m256i| _mm256_and_si256(_mm256_srl_epi32(v, s), byte);
            let lerp = |p: __m256i, q: __m256i| {
                _mm256_add_epi32(
                    _mm256_mullo_epi32(channel(p), wx1),
                    _mm256_mullo_epi32(channel(q), wx),
                )
            };
            let (top, bottom) = (lerp(a, b), lerp(c, d));
            let mixed = _mm256_add_epi32(
                _mm256_add_epi32(_mm256_mullo_epi32(top, wy1), _mm256_mullo_epi32(bottom, wy)),
                round,
            );
            let value = _mm256_srli_epi32::<{ 2 * WEIGHT_BITS as i32 }>(mixed);
            packed = _mm256_or_si256(packed, _mm256_sll_epi32(value, s));
        }
        let mut out = [0u32; 8];
        _mm256_storeu_si256(out.as_mut_ptr() as *mut __m256i, packed);
        Some((inside, out))
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn map(size_px: usize, filter: Filter) -> GlobalMap {
        GlobalMap::new(MapConfig {
            meters_per_pixel: 1.0,
            size_px,
            origin: None,
            filter,
        })
    }

    /// A 4×4 view whose pixel (r, c) has colour (r, c, tag).
    fn coded_view(tag: u8) -> Vec<u8> {
        let mut v = Vec::new();
        for r in 0..4u8 {
            for c in 0..4u8 {
                v.extend_from_slice(&[r, c, tag]);
            }
        }
        v
    }

    fn canvas_pixel(m: &GlobalMap, row: usize, col: usize) -> ([u8; 3], u8) {
        let n = m.cfg.size_px;
        let i = row * n + col;
        (
            [m.rgb[3 * i], m.rgb[3 * i + 1], m.rgb[3 * i + 2]],
            m.explored[i],
        )
    }

    /// Two views with a hand-computed footprint, rotation, bounding rectangle and transform.
    ///
    /// Canvas 16 px at 1 m/px centred on the first view at (0, 0): x_min = −8, y_max = 8, so
    /// col = x + 8 and row = 8 − y. View 1: 4 m square, heading 0 → cols 6..=9, rows 6..=9, and
    /// view pixel (r, c) lands on canvas (6 + r, 6 + c). View 2 at (3, −1), heading 90 (front =
    /// east): footprint x ∈ [1, 5], y ∈ [−3, 1] → cols 9..=12, rows 7..=10; its front row (r = 0)
    /// lies on the east edge (col 12) and its left column (c = 0) on the north edge (row 7), so
    /// view pixel (r, c) lands on canvas (7 + c, 12 − r). R_t = rows 6..=10 × cols 6..=12.
    #[test]
    fn two_views_known_rectangle_and_transform() {
        let mut m = map(16, Filter::Nearest);
        let v1 = coded_view(1);
        let v2 = coded_view(2);
        let s1 = m
            .paste(
                &RgbImage::new(4, 4, &v1),
                ViewPose {
                    x: 0.0,
                    y: 0.0,
                    side_m: 4.0,
                    heading_deg: 0.0,
                },
            )
            .unwrap();
        assert_eq!(
            s1,
            PasteStats {
                painted: 16,
                newly_explored: 16,
                clipped: 0
            }
        );
        for r in 0..4 {
            for c in 0..4 {
                assert_eq!(canvas_pixel(&m, 6 + r, 6 + c), ([r as u8, c as u8, 1], 1));
            }
        }
        assert_eq!(
            m.region(),
            Some(PixelRect {
                row0: 6,
                col0: 6,
                rows: 4,
                cols: 4
            })
        );

        let s2 = m
            .paste(
                &RgbImage::new(4, 4, &v2),
                ViewPose {
                    x: 3.0,
                    y: -1.0,
                    side_m: 4.0,
                    heading_deg: 90.0,
                },
            )
            .unwrap();
        // Overlap with view 1: col 9, rows 7..=9 → 3 pixels already explored.
        assert_eq!(
            s2,
            PasteStats {
                painted: 16,
                newly_explored: 13,
                clipped: 0
            }
        );
        for r in 0..4 {
            for c in 0..4 {
                assert_eq!(
                    canvas_pixel(&m, 7 + c, 12 - r),
                    ([r as u8, c as u8, 2], 1),
                    "view 2 pixel ({r}, {c})"
                );
            }
        }
        // View 1 pixel (0, 3) at canvas (6, 9) was not covered by view 2.
        assert_eq!(canvas_pixel(&m, 6, 9), ([0, 3, 1], 1));
        assert_eq!(
            m.region(),
            Some(PixelRect {
                row0: 6,
                col0: 6,
                rows: 5,
                cols: 7
            })
        );
        assert_eq!(m.explored_pixels(), 29);
        // world → R_t: u = x + 8 − 6 = x + 2, v = 8 − y − 6 = 2 − y.
        let t = m.region_from_world().unwrap();
        assert_eq!(t.to_row_major(), [1.0, 0.0, 2.0, 0.0, -1.0, 2.0]);
        assert_eq!(m.region_bounds().unwrap(), [-2.0, -3.0, 5.0, 2.0]);
        // Unexplored corners of R_t are zero-padded.
        let mut mask = vec![9u8; 35];
        m.copy_region_mask(&mut mask);
        assert_eq!(mask.iter().filter(|&&b| b == 1).count(), 29);
        assert_eq!(mask[4 * 7], 0, "R_t (4, 0) = canvas (10, 6) is unexplored");
        assert_eq!(canvas_pixel(&m, 10, 6), ([0, 0, 0], 0));
    }

    /// A view pasted again with the same pixels and pose changes nothing, though it paints; other
    /// pixels from the same pose change what they cover, and only where they differ.
    #[test]
    fn only_pixels_that_change_count_as_changed() {
        let mut m = map(16, Filter::Nearest);
        let pose = ViewPose {
            x: 0.0,
            y: 0.0,
            side_m: 4.0,
            heading_deg: 0.0,
        };
        let v1 = coded_view(1);
        m.paste(&RgbImage::new(4, 4, &v1), pose).unwrap();
        let whole = PixelRect {
            row0: 6,
            col0: 6,
            rows: 4,
            cols: 4,
        };
        assert_eq!(m.take_changed(), Some(whole));
        assert_eq!(m.take_changed(), None, "taken");
        let again = m.paste(&RgbImage::new(4, 4, &v1), pose).unwrap();
        assert_eq!((again.painted, again.newly_explored), (16, 0));
        assert_eq!(m.take_changed(), None, "the same pixels again");
        assert_eq!(m.region(), Some(whole));
        // View pixel (1, 2) alone differs: canvas (7, 8).
        let mut v2 = v1.clone();
        v2[3 * (4 + 2) + 2] = 9;
        m.paste(&RgbImage::new(4, 4, &v2), pose).unwrap();
        assert_eq!(
            m.take_changed(),
            Some(PixelRect {
                row0: 7,
                col0: 8,
                rows: 1,
                cols: 1
            })
        );
        assert_eq!(canvas_pixel(&m, 7, 8), ([1, 2, 9], 1));
        // A black view on unexplored canvas leaves the colours as they were (zero) but explores.
        let black = vec![0u8; 4 * 4 * 3];
        let s = m
            .paste(&RgbImage::new(4, 4, &black), ViewPose { x: 3.0, ..pose })
            .unwrap();
        assert_eq!(
            s.newly_explored, 12,
            "cols 9..=12, less col 9, explored already"
        );
        assert_eq!(
            m.take_changed(),
            Some(PixelRect {
                row0: 6,
                col0: 9,
                rows: 4,
                cols: 4
            }),
            "col 9 changes colour, cols 10 - 12 are newly explored"
        );
        assert_eq!(m.region().unwrap().cols, 7);
    }

    #[test]
    fn reset_clears_the_map_and_moves_the_origin() {
        let mut m = map(16, Filter::Bilinear);
        let v = vec![200u8; 4 * 4 * 3];
        let pose = ViewPose {
            x: 0.0,
            y: 0.0,
            side_m: 4.0,
            heading_deg: 30.0,
        };
        m.paste(&RgbImage::new(4, 4, &v), pose).unwrap();
        assert!(m.explored_pixels() > 0);
        m.reset();
        assert_eq!(m.region(), None);
        assert!(m.rgb.iter().all(|&b| b == 0) && m.explored.iter().all(|&b| b == 0));
        m.paste(
            &RgbImage::new(4, 4, &v),
            ViewPose {
                x: 100.0,
                y: 50.0,
                ..pose
            },
        )
        .unwrap();
        let t = m.canvas_from_world().unwrap();
        assert_eq!(
            t.apply(100.0, 50.0),
            (8.0, 8.0),
            "new episode centred on its first view"
        );
    }

    #[test]
    fn views_beyond_the_extent_are_clipped_and_counted() {
        let mut m = map(16, Filter::Nearest);
        let v = vec![1u8; 4 * 4 * 3];
        let pose = ViewPose {
            x: 0.0,
            y: 0.0,
            side_m: 4.0,
            heading_deg: 0.0,
        };
        m.paste(&RgbImage::new(4, 4, &v), pose).unwrap();
        // Centred at x = 8: footprint x ∈ [6, 10] → cols 14..=17, two of them outside.
        let s = m
            .paste(&RgbImage::new(4, 4, &v), ViewPose { x: 8.0, ..pose })
            .unwrap();
        assert_eq!(
            s,
            PasteStats {
                painted: 8,
                newly_explored: 8,
                clipped: 8
            }
        );
        assert_eq!(m.region().unwrap().cols, 10, "cols 6..=15");
    }

    #[test]
    fn invalid_views_and_poses_are_errors() {
        let mut m = map(16, Filter::Nearest);
        let v = vec![0u8; 12];
        let pose = ViewPose {
            x: 0.0,
            y: 0.0,
            side_m: 4.0,
            heading_deg: 0.0,
        };
        assert!(m
            .paste(
                &RgbImage::new(2, 2, &v),
                ViewPose {
                    side_m: 0.0,
                    ..pose
                }
            )
            .is_err());
        assert!(m
            .paste(
                &RgbImage::new(2, 2, &v),
                ViewPose {
                    x: f64::NAN,
                    ..pose
                }
            )
            .is_err());
        assert!(m.paste(&RgbImage::new(3, 2, &v), pose).is_err());
    }

    /// Pastes `poses` of a varied view into two maps, one eight pixels at a time and one pixel
    /// at a time; both must hold the same canvas and report the same of every paste.
    #[cfg(target_arch = "x86_64")]
    fn eight_and_one(size_px: usize, view: (usize, usize), poses: &[(f64, f64, f64, f64)]) {
        if !paste_simd::available() {
            eprintln!("no AVX-512 F and DQ here: nothing to compare");
            return;
        }
        let (w, h) = view;
        let pixels: Vec<u8> = (0..w * h * 3)
            .map(|i| ((i as u32).wrapping_mul(2_654_435_761) >> 11) as u8)
            .collect();
        let (mut eight, mut one) = (
            map(size_px, Filter::Bilinear),
            map(size_px, Filter::Bilinear),
        );
        for &(x, y, side_m, heading_deg) in poses {
            let pose = ViewPose {
                x,
                y,
                side_m,
                heading_deg,
            };
            let img = RgbImage::new(w, h, &pixels);
            // SAFETY: AVX-512 F and DQ and AVX2 are present (checked above).
            let a = unsafe { eight.paste_avx512(&img, pose) };
            let b = one.paste_any::<false>(&img, pose);
            assert_eq!(a, b, "{pose:?}");
            assert_eq!(eight.take_changed(), one.take_changed(), "{pose:?}");
            assert_eq!(eight.region(), one.region(), "{pose:?}");
            assert!(eight.rgb == one.rgb, "{pose:?}: the canvases differ");
            assert!(eight.explored == one.explored, "{pose:?}");
        }
    }

    /// Enlarging, shrinking and rotated views, views over the canvas's edges (clipped runs go one
    /// pixel at a time) and views whose samples reach the view's last pixel.
    #[cfg(target_arch = "x86_64")]
    #[test]
    fn eight_at_a_time_paints_what_one_at_a_time_does() {
        eight_and_one(
            96,
            (37, 23),
            &[
                (0.0, 0.0, 40.0, 0.0),
                (3.3, -2.1, 11.0, 17.0),
                (-20.0, 15.0, 60.0, 123.4),
                (44.0, -40.0, 30.0, 271.0),
                (0.25, 0.75, 7.0, 90.0),
                (0.0, 0.0, 40.0, 180.0),
                (10.0, 10.0, 150.0, 45.0),
            ],
        );
        // Axis-aligned, so that the last column and row of samples read the view's last pixel.
        eight_and_one(
            64,
            (16, 16),
            &[(0.0, 0.0, 16.0, 0.0), (0.5, -0.5, 15.0, 0.0)],
        );
    }

    proptest::proptest! {
        #[cfg(target_arch = "x86_64")]
        #[test]
        fn eight_at_a_time_paints_what_one_at_a_time_does_anywhere(
            poses in proptest::collection::vec(
                (-40.0f64..40.0, -40.0f64..40.0, 1.0f64..90.0, 0.0f64..360.0), 1..5),
            w in 1usize..40,
            h in 1usize..40,
        ) {
            eight_and_one(80, (w, h), &poses);
        }

        /// Whatever the poses, the kept rectangle equals the bounding box of the explored mask
        /// and the explored count equals the mask's population.
        #[test]
        fn kept_rectangle_is_the_bounding_box_of_the_mask(
            poses in proptest::collection::vec(
                (-20.0f64..20.0, -20.0f64..20.0, 2.0f64..12.0, 0.0f64..360.0), 1..6)
        ) {
            let mut m = map(48, Filter::Nearest);
            let v = vec![7u8; 8 * 8 * 3];
            for (x, y, side, heading) in poses {
                m.paste(&RgbImage::new(8, 8, &v), ViewPose { x, y, side_m: side, heading_deg: heading }).unwrap();
            }
            let n = 48;
            let (mut r0, mut r1, mut c0, mut c1, mut count) = (n, 0, n, 0, 0u64);
            for r in 0..n {
                for c in 0..n {
                    if m.explored[r * n + c] == 1 {
                        count += 1;
                        r0 = r0.min(r); r1 = r1.max(r); c0 = c0.min(c); c1 = c1.max(c);
                    }
                }
            }
            proptest::prop_assert_eq!(m.explored_pixels(), count);
            proptest::prop_assert_eq!(m.region(), Some(PixelRect { row0: r0, col0: c0, rows: r1 - r0 + 1, cols: c1 - c0 + 1 }));
        }
    }
}
