//! CityNav's landmark map ("map-in-pixel"): a top-down raster of a map region
//! with channels for the current view area, the explored area, the landmark
//! polygons named in the instruction, the target and the surroundings, plus
//! an RGB rendering with the agent's pose and heading arrow.
//!
//! Coordinates follow CityNav's `Map.to_row_col`: with origin (x_min, y_max)
//! and `ppm` pixels per metre, `row = round((y_max − y)·ppm)` and
//! `col = round((x − x_min)·ppm)` (Python rounding, ties to even). Polygons
//! are filled on those integer vertices, boundary included (like OpenCV's
//! `fillPoly`). The defaults are CityNav's: 240 × 240 px over 410 m.

use serde::{Deserialize, Serialize};

use crate::frame::RgbFrame;
use crate::geom::{self, Point, Quad};
use crate::pose::round_half_even;
use crate::world::{sample_rgb, World};

/// Map size and extent.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub struct LandmarkMapConfig {
    /// Side in pixels (the map is square).
    pub size_px: u32,
    /// Side in metres.
    pub extent_m: f64,
    /// When the target channel shows the target.
    pub target_visibility: TargetVisibility,
}

impl Default for LandmarkMapConfig {
    fn default() -> Self {
        LandmarkMapConfig {
            size_px: 240,
            extent_m: 410.0,
            target_visibility: TargetVisibility::WhenObserved,
        }
    }
}

impl LandmarkMapConfig {
    pub fn pixels_per_metre(&self) -> f64 {
        self.size_px as f64 / self.extent_m
    }
}

/// CityNav fills its target and surroundings channels from detections in the
/// views the agent has seen; `WhenObserved` reproduces that with ground
/// truth (a pixel appears once a view has covered it). `Always` draws them
/// from the start (the synthetic training cases of the map-grounded VLM paper).
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum TargetVisibility {
    WhenObserved,
    Always,
}

/// The map's north-west corner in world metres.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub struct MapRegion {
    pub x_min: f64,
    pub y_max: f64,
}

/// The egocentric map draws distance d at (d / range)^(1 / this) of its half-side: 3 spreads the
/// first tens of metres, where the drone turns, descends and stops over its target, over the
/// central cells of the vision encoder's 7 × 7 grid.
pub const EGOCENTRIC_EXPONENT: i32 = 3;

/// Radius in pixels of the disc the egocentric map draws at the target once it has been seen.
pub const EGOCENTRIC_TARGET_RADIUS_PX: f64 = 6.0;

/// Colours of the RGB rendering.
pub mod palette {
    pub const BACKGROUND: [u8; 3] = [0, 0, 0];
    pub const EXPLORED: [u8; 3] = [64, 64, 64];
    pub const CURRENT_VIEW: [u8; 3] = [128, 128, 128];
    pub const LANDMARK: [u8; 3] = [220, 32, 32];
    pub const SURROUNDINGS: [u8; 3] = [48, 110, 240];
    pub const TARGET: [u8; 3] = [255, 214, 0];
    /// The egocentric map's mark at the centre of the target seen so far.
    pub const TARGET_CENTRE: [u8; 3] = [255, 0, 255];
    pub const AGENT: [u8; 3] = [40, 230, 80];
    pub const ARROW: [u8; 3] = [255, 255, 255];
}

/// Channel order of [`LandmarkMap::channels`], CityNav's `LandmarkNavMap.to_array`.
pub const CHANNEL_NAMES: [&str; 5] = [
    "current_view",
    "explored",
    "landmarks",
    "target",
    "surroundings",
];

/// A landmark map for one episode; call [`LandmarkMap::mark_view`] after every step.
#[derive(Clone, Debug)]
pub struct LandmarkMap {
    pub config: LandmarkMapConfig,
    pub region: MapRegion,
    current_view: Vec<u8>,
    explored: Vec<u8>,
    landmarks: Vec<u8>,
    target_full: Vec<u8>,
    target: Vec<u8>,
    surroundings_full: Vec<u8>,
    surroundings: Vec<u8>,
}

impl LandmarkMap {
    pub fn new(
        config: LandmarkMapConfig,
        region: MapRegion,
        landmark_polygons: &[Vec<Point>],
        target_polygon: Option<&[Point]>,
        surrounding_polygons: &[Vec<Point>],
    ) -> Self {
        let n = (config.size_px * config.size_px) as usize;
        let mut m = LandmarkMap {
            config,
            region,
            current_view: vec![0; n],
            explored: vec![0; n],
            landmarks: vec![0; n],
            target_full: vec![0; n],
            target: vec![0; n],
            surroundings_full: vec![0; n],
            surroundings: vec![0; n],
        };
        for p in landmark_polygons {
            let px = m.polygon_pixels(p);
            fill_int_polygon(&mut m.landmarks, config.size_px, &px);
        }
        if let Some(t) = target_polygon {
            let px = m.polygon_pixels(t);
            fill_int_polygon(&mut m.target_full, config.size_px, &px);
        }
        for p in surrounding_polygons {
            let px = m.polygon_pixels(p);
            fill_int_polygon(&mut m.surroundings_full, config.size_px, &px);
        }
        if config.target_visibility == TargetVisibility::Always {
            m.target = m.target_full.clone();
            m.surroundings = m.surroundings_full.clone();
        }
        m
    }

    /// The map of an episode in a procedural world: the instruction's
    /// landmarks, the target footprint and the surroundings objects.
    pub fn for_episode(
        layout: &crate::layout::CityLayout,
        episode: &crate::episode::Episode,
        config: LandmarkMapConfig,
    ) -> Self {
        let region = match &episode.citynav {
            Some(c) if (config.extent_m - 410.0).abs() < 1e-9 => c.map_region,
            _ => {
                let start = episode
                    .citynav
                    .as_ref()
                    .map(|c| c.start.xy())
                    .or(episode.avdn.as_ref().map(|a| a.start.centre()))
                    .unwrap_or_else(|| episode.goal_xy());
                region_around(
                    start,
                    episode.goal_xy(),
                    config.extent_m,
                    layout.config.width_m,
                    layout.config.height_m,
                )
            }
        };
        let landmarks: Vec<Vec<Point>> = episode
            .landmark_ids
            .iter()
            .filter_map(|&id| layout.landmark(id).map(|l| l.polygon.clone()))
            .collect();
        let surroundings: Vec<Vec<Point>> = episode
            .surroundings_ids
            .iter()
            .filter_map(|&id| layout.object(id).map(|o| o.polygon.clone()))
            .collect();
        let target =
            (!episode.target.polygon.is_empty()).then_some(episode.target.polygon.as_slice());
        LandmarkMap::new(config, region, &landmarks, target, &surroundings)
    }

    /// CityNav's `to_row_col`.
    pub fn to_row_col(&self, p: Point) -> (i64, i64) {
        let ppm = self.config.pixels_per_metre();
        (
            round_half_even((self.region.y_max - p[1]) * ppm) as i64,
            round_half_even((p[0] - self.region.x_min) * ppm) as i64,
        )
    }

    /// World position of a pixel (CityNav's `to_world_xy`).
    pub fn to_world(&self, row: f64, col: f64) -> Point {
        let ppm = self.config.pixels_per_metre();
        [self.region.x_min + col / ppm, self.region.y_max - row / ppm]
    }

    fn polygon_pixels(&self, poly: &[Point]) -> Vec<(i64, i64)> {
        poly.iter()
            .map(|&p| {
                let (r, c) = self.to_row_col(p);
                (c, r)
            })
            .collect()
    }

    /// Marks the current view area (replacing the previous one), adds it to
    /// the explored area and reveals target and surroundings inside it.
    pub fn mark_view(&mut self, corners: &Quad) {
        let n = self.current_view.len();
        self.current_view = vec![0; n];
        let px = self.polygon_pixels(corners);
        fill_int_polygon(&mut self.current_view, self.config.size_px, &px);
        for i in 0..n {
            if self.current_view[i] != 0 {
                self.explored[i] = 1;
                self.target[i] |= self.target_full[i];
                self.surroundings[i] |= self.surroundings_full[i];
            }
        }
    }

    /// The five channels (0/1 bytes, row-major), in [`CHANNEL_NAMES`] order.
    pub fn channels(&self) -> [&[u8]; 5] {
        [
            &self.current_view,
            &self.explored,
            &self.landmarks,
            &self.target,
            &self.surroundings,
        ]
    }

    /// The channels as a `[5, size, size]` f32 tensor (CityNav's `to_array`).
    pub fn to_array(&self) -> Vec<f32> {
        self.channels()
            .iter()
            .flat_map(|c| c.iter().map(|&v| v as f32))
            .collect()
    }

    /// The colour of map pixel `i` (row-major) whose centre is the world point `at`: the layers
    /// over the orthophoto (sampled at `at`) or over the plain palette.
    fn pixel_rgb(&self, i: usize, at: Point, world: Option<&World>) -> [u8; 3] {
        let blend = |a: [u8; 3], b: [u8; 3], t: f32| -> [u8; 3] {
            [
                (a[0] as f32 * (1.0 - t) + b[0] as f32 * t) as u8,
                (a[1] as f32 * (1.0 - t) + b[1] as f32 * t) as u8,
                (a[2] as f32 * (1.0 - t) + b[2] as f32 * t) as u8,
            ]
        };
        let mut px = match world {
            // On the photo, brightness says where the drone has looked.
            Some(w) => {
                let q = w.world_to_raster(at);
                let v = sample_rgb(&w.ortho, q[0], q[1]);
                let k = if self.current_view[i] != 0 {
                    1.0
                } else if self.explored[i] != 0 {
                    0.7
                } else {
                    0.3
                };
                [(v[0] * k) as u8, (v[1] * k) as u8, (v[2] * k) as u8]
            }
            None if self.current_view[i] != 0 => palette::CURRENT_VIEW,
            None if self.explored[i] != 0 => palette::EXPLORED,
            None => palette::BACKGROUND,
        };
        if self.landmarks[i] != 0 {
            px = if world.is_some() {
                blend(px, palette::LANDMARK, 0.55)
            } else {
                palette::LANDMARK
            };
        }
        if self.surroundings[i] != 0 {
            px = palette::SURROUNDINGS;
        }
        if self.target[i] != 0 {
            px = palette::TARGET;
        }
        px
    }

    /// Where the output pixel (`row`, `col`) of [`LandmarkMap::render_egocentric`] looks, in
    /// world metres, for a drone at `agent` heading `heading_deg` (compass degrees).
    pub fn egocentric_to_world(&self, agent: Point, heading_deg: f64, row: f64, col: f64) -> Point {
        let h = heading_deg.to_radians();
        self.egocentric_offset(agent, [h.sin(), h.cos()], row, col)
    }

    /// [`LandmarkMap::egocentric_to_world`] with the heading as a unit vector (east, north).
    fn egocentric_offset(&self, agent: Point, forward: [f64; 2], row: f64, col: f64) -> Point {
        let half = self.config.size_px as f64 / 2.0;
        // Right and forward offsets of the pixel centre, in half-sides.
        let (u, v) = ((col + 0.5 - half) / half, (half - row - 0.5) / half);
        // A point at ρ half-sides from the centre is range · ρ^e away: (u, v) · range · ρ^(e − 1).
        let rho = (u * u + v * v).sqrt();
        let k = self.egocentric_range_m() * rho.powi(EGOCENTRIC_EXPONENT - 1);
        let right = [forward[1], -forward[0]];
        let (a, b) = (u * k, v * k);
        [
            agent[0] + a * right[0] + b * forward[0],
            agent[1] + a * right[1] + b * forward[1],
        ]
    }

    /// The distance shown at the middle of the egocentric map's sides: the region's diagonal, so
    /// that from anywhere in the region all of it is in view.
    pub fn egocentric_range_m(&self) -> f64 {
        self.config.extent_m * std::f64::consts::SQRT_2
    }

    /// The map as the drone sees it: the same layers as [`LandmarkMap::render_rgb`], with the
    /// drone at the centre and its heading up (what is to its left is on the left), at a scale
    /// that shrinks away from the centre: a point at distance d from the drone is drawn at
    /// (d / range)^(1/[`EGOCENTRIC_EXPONENT`]) of the half-side, `range` being
    /// [`LandmarkMap::egocentric_range_m`]. Nearby targets get most of the pixels and every
    /// landmark of the region stays in view. Outside the region is background; no agent marker
    /// (it would hide what lies beneath the drone).
    pub fn render_egocentric(
        &self,
        agent: Point,
        heading_deg: f64,
        world: Option<&World>,
    ) -> RgbFrame {
        let s = self.config.size_px;
        let mut img = RgbFrame::filled(s, s, palette::BACKGROUND);
        let h = heading_deg.to_radians();
        let forward = [h.sin(), h.cos()];
        for r in 0..s {
            for c in 0..s {
                let at = self.egocentric_offset(agent, forward, r as f64, c as f64);
                let (mr, mc) = self.to_row_col(at);
                if mr < 0 || mc < 0 || mr >= s as i64 || mc >= s as i64 {
                    continue;
                }
                let i = (mr as u32 * s + mc as u32) as usize;
                img.put(c, r, self.pixel_rgb(i, at, world));
            }
        }
        self.draw_target_marker(&mut img, agent, forward);
        img
    }

    /// A disc of [`EGOCENTRIC_TARGET_RADIUS_PX`] in [`palette::TARGET_CENTRE`] at the centroid of
    /// the target pixels seen so far, over the egocentric rendering. Near the drone the cube-root
    /// scale blows a target up into a disc around the centre whose own centre, the way to turn, is
    /// a few pixels off it; far away a small target covers a pixel or two. Either is too little
    /// for the vision encoder's 7 × 7 grid to tell on which side of the heading the target lies.
    fn draw_target_marker(&self, img: &mut RgbFrame, agent: Point, forward: [f64; 2]) {
        let s = self.config.size_px;
        let (mut sum, mut n) = ([0.0f64; 2], 0usize);
        for (i, _) in self.target.iter().enumerate().filter(|(_, &t)| t != 0) {
            let (r, c) = ((i as u32 / s) as f64, (i as u32 % s) as f64);
            let p = self.to_world(r, c);
            sum = [sum[0] + p[0], sum[1] + p[1]];
            n += 1;
        }
        if n == 0 {
            return;
        }
        let centre = [sum[0] / n as f64, sum[1] / n as f64];
        let w = geom::sub(centre, agent);
        let right = [forward[1], -forward[0]];
        let (a, b) = (
            w[0] * right[0] + w[1] * right[1],
            w[0] * forward[0] + w[1] * forward[1],
        );
        let d = (a * a + b * b).sqrt();
        let half = s as f64 / 2.0;
        // The inverse of egocentric_offset: distance d at ρ = (d / range)^(1/e) half-sides.
        let rho = (d / self.egocentric_range_m()).powf(1.0 / EGOCENTRIC_EXPONENT as f64);
        let (u, v) = if d > 0.0 {
            (a / d * rho, b / d * rho)
        } else {
            (0.0, 0.0)
        };
        let (col, row) = (u * half + half - 0.5, half - v * half - 0.5);
        fill_disc(
            img,
            (row.round() as i64, col.round() as i64),
            EGOCENTRIC_TARGET_RADIUS_PX,
            palette::TARGET_CENTRE,
        );
    }

    /// RGB rendering: explored area, current view, landmarks, surroundings,
    /// target, then the agent as a dot with a heading arrow (compass degrees).
    /// With `world`, the orthophoto is the background, dimmed where the drone
    /// has not looked and full brightness in the current view.
    pub fn render_rgb(&self, agent: Point, heading_deg: f64, world: Option<&World>) -> RgbFrame {
        let s = self.config.size_px;
        let mut img = RgbFrame::filled(s, s, palette::BACKGROUND);
        for r in 0..s {
            for c in 0..s {
                let i = (r * s + c) as usize;
                let at = self.to_world(r as f64, c as f64);
                img.put(c, r, self.pixel_rgb(i, at, world));
            }
        }
        // Agent: a dot and an arrow whose length scales with the map size.
        let (ar, ac) = self.to_row_col(agent);
        let radius = (s as f64 / 80.0).max(1.5);
        let len = (s as f64 / 14.0).max(5.0);
        let h = heading_deg.to_radians();
        let (dc, dr) = (h.sin(), -h.cos());
        let tip = [ac as f64 + dc * len, ar as f64 + dr * len];
        let base = [ac as f64, ar as f64];
        crate::world::draw_line_px(&mut img, base, tip, palette::ARROW);
        let wing = len * 0.4;
        for side in [-1.0f64, 1.0] {
            let a = h + std::f64::consts::PI + side * 0.5;
            let end = [tip[0] + a.sin() * wing, tip[1] - a.cos() * wing];
            crate::world::draw_line_px(&mut img, tip, end, palette::ARROW);
        }
        fill_disc(&mut img, (ar, ac), radius, palette::AGENT);
        img
    }
}

/// Paints the pixels within `radius` of (`row`, `col`) that lie inside the image.
fn fill_disc(img: &mut RgbFrame, (row, col): (i64, i64), radius: f64, colour: [u8; 3]) {
    let r0 = radius.ceil() as i64;
    for dr in -r0..=r0 {
        for dc in -r0..=r0 {
            if ((dr * dr + dc * dc) as f64) > radius * radius {
                continue;
            }
            let (rr, cc) = (row + dr, col + dc);
            if rr >= 0 && cc >= 0 && (rr as u32) < img.height && (cc as u32) < img.width {
                img.put(cc as u32, rr as u32, colour);
            }
        }
    }
}

/// Fills a polygon given by integer (col, row) vertices into a square 0/1
/// mask, including its boundary.
pub(crate) fn fill_int_polygon(mask: &mut [u8], size: u32, verts: &[(i64, i64)]) {
    let n = verts.len();
    if n == 0 {
        return;
    }
    let s = size as i64;
    let mut set = |c: i64, r: i64| {
        if c >= 0 && r >= 0 && c < s && r < s {
            mask[(r * s + c) as usize] = 1;
        }
    };
    let rmin = verts.iter().map(|v| v.1).min().unwrap_or(0).max(0);
    let rmax = verts.iter().map(|v| v.1).max().unwrap_or(-1).min(s - 1);
    let mut xs: Vec<f64> = Vec::new();
    for r in rmin..=rmax {
        xs.clear();
        let y = r as f64;
        for k in 0..n {
            let (a, b) = (verts[k], verts[(k + 1) % n]);
            let (ay, by) = (a.1 as f64, b.1 as f64);
            if (ay <= y) != (by <= y) {
                xs.push(a.0 as f64 + (y - ay) * (b.0 - a.0) as f64 / (by - ay));
            }
        }
        xs.sort_by(|a, b| a.total_cmp(b));
        for pair in xs.chunks(2) {
            if pair.len() == 2 {
                let (c0, c1) = (pair[0].ceil() as i64, pair[1].floor() as i64);
                for c in c0.max(0)..=c1.min(s - 1) {
                    set(c, r);
                }
            }
        }
    }
    // Boundary, so that thin or tiny polygons always show.
    for k in 0..n {
        let (a, b) = (verts[k], verts[(k + 1) % n]);
        let steps = (a.0 - b.0).abs().max((a.1 - b.1).abs()).max(1);
        for t in 0..=steps {
            let c = a.0 as f64 + (b.0 - a.0) as f64 * t as f64 / steps as f64;
            let r = a.1 as f64 + (b.1 - a.1) as f64 * t as f64 / steps as f64;
            set(c.round() as i64, r.round() as i64);
        }
    }
}

/// A map region of `extent` metres containing `a` and `b`, centred on their
/// midpoint and shifted to stay inside the world.
pub fn region_around(a: Point, b: Point, extent: f64, world_w: f64, world_h: f64) -> MapRegion {
    let mid = geom::scale(geom::add(a, b), 0.5);
    let x_min = (mid[0] - extent / 2.0).clamp(0.0, (world_w - extent).max(0.0));
    let y_max = (mid[1] + extent / 2.0).clamp(extent.min(world_h), world_h);
    MapRegion { x_min, y_max }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn row_col_follows_citynav() {
        let m = LandmarkMap::new(
            LandmarkMapConfig::default(),
            MapRegion {
                x_min: 100.0,
                y_max: 500.0,
            },
            &[],
            None,
            &[],
        );
        let ppm: f64 = 240.0 / 410.0;
        assert_eq!(m.to_row_col([100.0, 500.0]), (0, 0));
        assert_eq!(
            m.to_row_col([200.0, 300.0]),
            ((200.0 * ppm).round() as i64, (100.0 * ppm).round() as i64)
        );
    }

    #[test]
    fn view_marks_explored_and_reveals_target() {
        let cfg = LandmarkMapConfig {
            size_px: 100,
            extent_m: 100.0,
            target_visibility: TargetVisibility::WhenObserved,
        };
        let target = vec![[40.0, 40.0], [44.0, 40.0], [44.0, 44.0], [40.0, 44.0]];
        let mut m = LandmarkMap::new(
            cfg,
            MapRegion {
                x_min: 0.0,
                y_max: 100.0,
            },
            &[],
            Some(&target),
            &[],
        );
        assert!(
            m.channels()[3].iter().all(|&v| v == 0),
            "target hidden before it is seen"
        );
        m.mark_view(&geom::view_corners([20.0, 80.0], 10.0, 0.0));
        assert!(m.channels()[3].iter().all(|&v| v == 0));
        let explored_before = m.channels()[1].iter().filter(|&&v| v == 1).count();
        m.mark_view(&geom::view_corners([42.0, 42.0], 20.0, 0.0));
        assert!(m.channels()[3].contains(&1), "target revealed once in view");
        let explored_after = m.channels()[1].iter().filter(|&&v| v == 1).count();
        assert!(explored_after > explored_before);
        // The 20 m view at 1 px/m covers 21 × 21 pixels including its boundary.
        assert_eq!(m.channels()[0].iter().filter(|&&v| v == 1).count(), 21 * 21);
    }
}
