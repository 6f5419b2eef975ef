//! Rasterises a [`CityLayout`] into a top-down orthophoto and a height raster.
//!
//! Pixel (col, row) covers world x in [col·mpp, (col+1)·mpp) and y in
//! (H − (row+1)·mpp, H − row·mpp]: row 0 is the northern edge. Polygons are
//! filled by sampling pixel centres, so the result does not depend on
//! anything but the layout.

use crate::frame::RgbFrame;
use crate::geom::{self, Bounds, OrientedRect, Point};
use crate::layout::{
    BuildingDraw, CityLayout, CourtKind, Ground, Part, RoofKind, Scene, VehicleKind,
};
use crate::noise::{hash2, value_noise};

/// Shadow displacement on the ground per metre of height (the sun stands in
/// the south-east, so shadows fall to the north-west).
pub(crate) const SHADOW: Point = [-0.42, 0.36];

fn sun_dir() -> Point {
    let n = (SHADOW[0] * SHADOW[0] + SHADOW[1] * SHADOW[1]).sqrt();
    [-SHADOW[0] / n, -SHADOW[1] / n]
}

/// Elevation of the top surface at each pixel, metres (row-major like the orthophoto).
#[derive(Clone, Debug, PartialEq)]
pub struct HeightRaster {
    pub width: u32,
    pub height: u32,
    pub data: Vec<f32>,
}

impl HeightRaster {
    pub fn get(&self, col: u32, row: u32) -> f32 {
        self.data[row as usize * self.width as usize + col as usize]
    }
}

struct Canvas {
    w: usize,
    h: usize,
    mpp: f64,
    world_h: f64,
    rgb: Vec<f32>,
    height: Vec<f32>,
    seed: u64,
}

impl Canvas {
    fn to_px(&self, p: Point) -> (f64, f64) {
        (p[0] / self.mpp, (self.world_h - p[1]) / self.mpp)
    }

    /// Calls `f(pixel index, world x, world y)` for every pixel whose centre is inside `poly`.
    fn scan(&self, poly: &[Point], mut f: impl FnMut(usize, f64, f64)) {
        if poly.len() < 3 {
            return;
        }
        let pts: Vec<(f64, f64)> = poly.iter().map(|&p| self.to_px(p)).collect();
        let vmin = pts.iter().map(|p| p.1).fold(f64::INFINITY, f64::min);
        let vmax = pts.iter().map(|p| p.1).fold(f64::NEG_INFINITY, f64::max);
        let j0 = ((vmin - 0.5).floor().max(0.0)) as usize;
        let j1 = (vmax.ceil().max(0.0) as usize).min(self.h);
        let mut xs: Vec<f64> = Vec::with_capacity(8);
        for j in j0..j1 {
            let vc = j as f64 + 0.5;
            xs.clear();
            let n = pts.len();
            for k in 0..n {
                let a = pts[k];
                let b = pts[(k + 1) % n];
                if (a.1 <= vc) != (b.1 <= vc) {
                    xs.push(a.0 + (vc - a.1) * (b.0 - a.0) / (b.1 - a.1));
                }
            }
            xs.sort_by(|a, b| a.total_cmp(b));
            let wy = self.world_h - vc * self.mpp;
            for pair in xs.chunks(2) {
                if pair.len() < 2 {
                    break;
                }
                let i0 = (pair[0] - 0.5).ceil().max(0.0) as usize;
                let i1 = ((pair[1] - 0.5).ceil().max(0.0) as usize).min(self.w);
                for i in i0..i1 {
                    f(j * self.w + i, (i as f64 + 0.5) * self.mpp, wy);
                }
            }
        }
    }

    fn set(&mut self, idx: usize, c: [f32; 3]) {
        self.rgb[3 * idx..3 * idx + 3].copy_from_slice(&c);
    }

    fn blend(&mut self, idx: usize, c: [f32; 3], alpha: f32) {
        for k in 0..3 {
            let v = &mut self.rgb[3 * idx + k];
            *v = *v * (1.0 - alpha) + c[k] * alpha;
        }
    }

    fn fill_solid(&mut self, poly: &[Point], c: [f32; 3], grain: f32) {
        let seed = self.seed;
        let mut hits = Vec::new();
        self.scan(poly, |i, x, y| hits.push((i, x, y)));
        for (i, x, y) in hits {
            let g = (hash2((x * 2.0) as i64, (y * 2.0) as i64, seed ^ 0x77) as f32 - 0.5) * grain;
            self.set(i, [c[0] + g, c[1] + g, c[2] + g]);
        }
    }

    fn pixels_in(&self, poly: &[Point]) -> Vec<(usize, f64, f64)> {
        let mut hits = Vec::new();
        self.scan(poly, |i, x, y| hits.push((i, x, y)));
        hits
    }

    fn line(&mut self, a: Point, b: Point, width: f64, c: [f32; 3], alpha: f32) {
        let hw = (width / 2.0).max(self.mpp * 0.5);
        let d = geom::sub(b, a);
        let len = (d[0] * d[0] + d[1] * d[1]).sqrt();
        if len < 1e-9 {
            return;
        }
        let n = [-d[1] / len * hw, d[0] / len * hw];
        let poly = [
            [a[0] + n[0], a[1] + n[1]],
            [b[0] + n[0], b[1] + n[1]],
            [b[0] - n[0], b[1] - n[1]],
            [a[0] - n[0], a[1] - n[1]],
        ];
        for (i, _, _) in self.pixels_in(&poly) {
            self.blend(i, c, alpha);
        }
    }
}

fn rgb(c: [u8; 3]) -> [f32; 3] {
    [c[0] as f32, c[1] as f32, c[2] as f32]
}

fn scale_c(c: [f32; 3], s: f32) -> [f32; 3] {
    [c[0] * s, c[1] * s, c[2] * s]
}

fn ground_colour(kind: Ground, x: f64, y: f64, seed: u64) -> [f32; 3] {
    let big = value_noise(x, y, 23.0, seed ^ 0x11) as f32 - 0.5;
    let mid = value_noise(x, y, 4.0, seed ^ 0x12) as f32 - 0.5;
    let fine = hash2((x * 2.0) as i64, (y * 2.0) as i64, seed ^ 0x13) as f32 - 0.5;
    let (base, b, m, f): ([f32; 3], f32, f32, f32) = match kind {
        Ground::Lawn => ([104.0, 132.0, 70.0], 22.0, 10.0, 10.0),
        Ground::ParkGrass => ([86.0, 124.0, 60.0], 22.0, 12.0, 12.0),
        Ground::Concrete => ([170.0, 168.0, 162.0], 10.0, 6.0, 8.0),
        Ground::Gravel => ([150.0, 144.0, 132.0], 14.0, 10.0, 22.0),
        Ground::Asphalt => ([84.0, 86.0, 88.0], 10.0, 6.0, 10.0),
        Ground::Tiles => {
            let grid = ((x.rem_euclid(2.0) < 0.25) || (y.rem_euclid(2.0) < 0.25)) as i32 as f32;
            return [
                198.0 - 22.0 * grid + 6.0 * fine,
                184.0 - 22.0 * grid + 6.0 * fine,
                160.0 - 20.0 * grid + 6.0 * fine,
            ];
        }
        Ground::Turf => {
            let stripe = if (x / 6.0).floor() as i64 % 2 == 0 {
                10.0
            } else {
                -6.0
            };
            return [
                72.0 + stripe * 0.6 + 6.0 * fine,
                138.0 + stripe + 6.0 * fine,
                64.0 + stripe * 0.5 + 6.0 * fine,
            ];
        }
        Ground::Sand => ([192.0, 180.0, 148.0], 10.0, 6.0, 12.0),
        Ground::Track => ([170.0, 88.0, 70.0], 4.0, 4.0, 8.0),
    };
    let v = b * big + m * mid + f * fine;
    // Grass varies more in green and towards yellow-brown in dry patches.
    if matches!(kind, Ground::Lawn | Ground::ParkGrass) {
        let dry = (big * 1.6).max(0.0) * 30.0;
        return [
            base[0] + v + dry,
            base[1] + v * 1.2 + dry * 0.5,
            base[2] + v * 0.6,
        ];
    }
    [base[0] + v, base[1] + v, base[2] + v]
}

/// Renders the orthophoto and the height raster of a layout.
pub(crate) fn render(layout: &CityLayout) -> (RgbFrame, HeightRaster) {
    let cfg = &layout.config;
    let (w, h) = cfg.pixels();
    let (w, h) = (w as usize, h as usize);
    let ground = cfg.ground_level as f32;
    let seed = crate::noise::derive_seed("aeronav-render", &[layout.seed]);
    let mut cv = Canvas {
        w,
        h,
        mpp: cfg.metres_per_pixel,
        world_h: cfg.height_m,
        rgb: vec![0.0; w * h * 3],
        height: vec![ground; w * h],
        seed,
    };
    let scene = &layout.scene;

    // Base: rough grass/soil everywhere.
    for j in 0..h {
        let y = cfg.height_m - (j as f64 + 0.5) * cfg.metres_per_pixel;
        for i in 0..w {
            let x = (i as f64 + 0.5) * cfg.metres_per_pixel;
            let c = ground_colour(Ground::Lawn, x, y, seed ^ 0x5);
            cv.set(j * w + i, [c[0] + 8.0, c[1] - 4.0, c[2] + 4.0]);
        }
    }
    for (poly, kind) in &scene.ground {
        let kind = *kind;
        for (i, x, y) in cv.pixels_in(poly) {
            let c = ground_colour(kind, x, y, seed);
            cv.set(i, c);
        }
    }
    draw_water(&mut cv, scene, seed);
    draw_roads(&mut cv, scene, seed);
    for (a, b, wd) in &scene.lines {
        cv.line(*a, *b, *wd, [228.0, 228.0, 222.0], 0.85);
    }
    for (a, b, wd) in &scene.hedges {
        cv.line(*a, *b, *wd, [58.0, 84.0, 44.0], 0.9);
    }
    for (pts, wd) in &scene.paths {
        draw_path(&mut cv, pts, *wd);
    }
    for pool in &scene.pools {
        draw_pool(&mut cv, pool);
    }
    for court in &scene.courts {
        draw_court(&mut cv, court.rect, court.kind);
    }
    for (c, r) in &scene.fountains {
        draw_fountain(&mut cv, *c, *r);
    }
    for v in &scene.vehicles {
        draw_vehicle(&mut cv, v.rect, rgb(v.colour), v.kind, ground);
    }
    draw_shadows(&mut cv, scene);
    for b in &scene.buildings {
        draw_building(&mut cv, b, ground);
    }
    for t in &scene.trees {
        draw_tree(&mut cv, t, ground, seed);
    }

    let mut data = Vec::with_capacity(w * h * 3);
    for (k, v) in cv.rgb.iter().enumerate() {
        let g = (hash2(k as i64, 7, seed ^ 0x99) as f32 - 0.5) * 5.0;
        data.push((v + g).round().clamp(0.0, 255.0) as u8);
    }
    (
        RgbFrame {
            width: w as u32,
            height: h as u32,
            data,
        },
        HeightRaster {
            width: w as u32,
            height: h as u32,
            data: cv.height,
        },
    )
}

fn draw_water(cv: &mut Canvas, scene: &Scene, seed: u64) {
    let water = |x: f64, y: f64| -> [f32; 3] {
        let v = value_noise(x, y, 18.0, seed ^ 0x31) as f32 - 0.5;
        let ripple = value_noise(x, y, 2.5, seed ^ 0x32) as f32 - 0.5;
        [
            48.0 + 10.0 * v + 4.0 * ripple,
            82.0 + 14.0 * v + 5.0 * ripple,
            100.0 + 12.0 * v + 5.0 * ripple,
        ]
    };
    if let Some(river) = &scene.river {
        let bank = river.polygon(3.0);
        for (i, x, y) in cv.pixels_in(&bank) {
            let c = ground_colour(Ground::Sand, x, y, seed);
            cv.set(i, c);
        }
        let poly = river.polygon(0.0);
        for (i, x, y) in cv.pixels_in(&poly) {
            let d = river.half_width - river.distance_to_centreline([x, y]);
            // Shallower, browner water near the banks.
            let edge = (1.0 - (d / 6.0).clamp(0.0, 1.0)) as f32;
            let c = water(x, y);
            cv.set(
                i,
                [c[0] + 28.0 * edge, c[1] + 22.0 * edge, c[2] + 8.0 * edge],
            );
        }
    }
    for pond in &scene.ponds {
        for (i, x, y) in cv.pixels_in(pond) {
            let b = pond_edge_distance(pond, [x, y]);
            let c = water(x, y);
            if b < 1.2 {
                cv.set(i, [120.0, 118.0, 92.0]);
            } else {
                let e = (1.0 - (b / 5.0).clamp(0.0, 1.0)) as f32;
                cv.set(i, [c[0] + 20.0 * e, c[1] + 26.0 * e, c[2] + 6.0 * e]);
            }
        }
    }
}

fn pond_edge_distance(poly: &[Point], p: Point) -> f64 {
    let n = poly.len();
    (0..n)
        .map(|k| geom::point_segment_distance(p, poly[k], poly[(k + 1) % n]))
        .fold(f64::INFINITY, f64::min)
}

fn in_any(rects: &[Bounds], p: Point) -> bool {
    rects.iter().any(|r| r.contains(p))
}

fn draw_roads(cv: &mut Canvas, scene: &Scene, seed: u64) {
    let side = 3.0;
    // Sidewalks first, then asphalt over them so intersections stay clean.
    for r in &scene.roads {
        let s = if r.vertical {
            Bounds::new(
                r.rect.x_min - side,
                r.rect.y_min,
                r.rect.x_max + side,
                r.rect.y_max,
            )
        } else {
            Bounds::new(
                r.rect.x_min,
                r.rect.y_min - side,
                r.rect.x_max,
                r.rect.y_max + side,
            )
        };
        for (i, x, y) in cv.pixels_in(&s.to_polygon()) {
            let c = ground_colour(Ground::Concrete, x, y, seed);
            // Kerb: a darker strip where the sidewalk meets the asphalt.
            let across = if r.vertical { x } else { y };
            let (lo, hi) = if r.vertical {
                (r.rect.x_min, r.rect.x_max)
            } else {
                (r.rect.y_min, r.rect.y_max)
            };
            let kerb = (across - lo).abs() < 0.5 || (across - hi).abs() < 0.5;
            cv.set(i, if kerb { scale_c(c, 0.85) } else { c });
        }
    }
    for b in &scene.bridges {
        // The deck over the water, with a shadow on the water beside it.
        let shadow = Bounds::new(b.x_min - 3.0, b.y_min + 2.5, b.x_max - 3.0, b.y_max + 2.5);
        for (i, _, _) in cv.pixels_in(&shadow.to_polygon()) {
            let px = &mut cv.rgb[3 * i..3 * i + 3];
            for v in px.iter_mut() {
                *v *= 0.6;
            }
        }
        for (i, x, y) in cv.pixels_in(&b.to_polygon()) {
            let c = ground_colour(Ground::Concrete, x, y, seed);
            cv.set(i, scale_c(c, 0.92));
        }
    }
    for r in &scene.roads {
        for (i, x, y) in cv.pixels_in(&r.rect.to_polygon()) {
            let c = ground_colour(Ground::Asphalt, x, y, seed ^ 0x44);
            cv.set(i, c);
        }
    }
    for b in &scene.bridges {
        // Railings.
        let (a0, a1, b0, b1, vertical) = if b.height() > b.width() {
            (b.y_min, b.y_max, b.x_min, b.x_max, true)
        } else {
            (b.x_min, b.x_max, b.y_min, b.y_max, false)
        };
        for edge in [b0 + 0.3, b1 - 0.3] {
            let (p, q) = if vertical {
                ([edge, a0], [edge, a1])
            } else {
                ([a0, edge], [a1, edge])
            };
            cv.line(p, q, 0.5, [205.0, 205.0, 200.0], 1.0);
        }
    }
    let white = [226.0, 226.0, 218.0];
    let yellow = [214.0, 180.0, 60.0];
    let inters: Vec<Bounds> = scene.intersections.iter().map(|b| b.inset(-1.5)).collect();
    for r in &scene.roads {
        let (t0, t1, c0, c1) = if r.vertical {
            (r.rect.y_min, r.rect.y_max, r.rect.x_min, r.rect.x_max)
        } else {
            (r.rect.x_min, r.rect.x_max, r.rect.y_min, r.rect.y_max)
        };
        let mid = 0.5 * (c0 + c1);
        let at = |t: f64, c: f64| -> Point {
            if r.vertical {
                [c, t]
            } else {
                [t, c]
            }
        };
        // Walk along the road in 1 m steps, drawing markings outside intersections.
        let mut t = t0;
        while t < t1 {
            let t_next = (t + 1.0).min(t1);
            let probe = at(0.5 * (t + t_next), mid);
            if !in_any(&inters, probe) {
                if r.arterial {
                    for off in [-0.5, 0.5] {
                        cv.line(at(t, mid + off), at(t_next, mid + off), 0.35, yellow, 0.9);
                    }
                    let dash = (t / 3.0).floor() as i64 % 3 == 0;
                    if dash {
                        for off in [-4.5, 4.5] {
                            cv.line(at(t, mid + off), at(t_next, mid + off), 0.3, white, 0.85);
                        }
                    }
                    for off in [c0 + 0.6 - mid, c1 - 0.6 - mid] {
                        cv.line(at(t, mid + off), at(t_next, mid + off), 0.3, white, 0.7);
                    }
                } else if (t / 3.0).floor() as i64 % 3 == 0 {
                    cv.line(at(t, mid), at(t_next, mid), 0.3, white, 0.8);
                }
            }
            t = t_next;
        }
    }
    // Zebra crossings on every approach of every intersection.
    for ib in &scene.intersections {
        let approaches = [
            (
                Bounds::new(ib.x_min, ib.y_max + 1.0, ib.x_max, ib.y_max + 4.0),
                true,
            ),
            (
                Bounds::new(ib.x_min, ib.y_min - 4.0, ib.x_max, ib.y_min - 1.0),
                true,
            ),
            (
                Bounds::new(ib.x_max + 1.0, ib.y_min, ib.x_max + 4.0, ib.y_max),
                false,
            ),
            (
                Bounds::new(ib.x_min - 4.0, ib.y_min, ib.x_min - 1.0, ib.y_max),
                false,
            ),
        ];
        for (zone, stripes_vertical) in approaches {
            let centre = zone.centre();
            if !scene.roads.iter().any(|r| r.rect.contains(centre)) {
                continue;
            }
            for (i, x, y) in cv.pixels_in(&zone.to_polygon()) {
                let across = if stripes_vertical {
                    x - zone.x_min
                } else {
                    y - zone.y_min
                };
                if across.rem_euclid(1.2) < 0.6 && across > 0.6 {
                    cv.blend(i, white, 0.85);
                }
            }
        }
    }
}

fn draw_path(cv: &mut Canvas, pts: &[Point], width: f64) {
    let c = [192.0, 178.0, 146.0];
    for w in pts.windows(2) {
        cv.line(w[0], w[1], width, c, 1.0);
    }
    for p in pts {
        let disc = geom::circle_polygon(*p, width / 2.0, 10);
        for (i, _, _) in cv.pixels_in(&disc) {
            cv.set(i, c);
        }
    }
}

fn draw_pool(cv: &mut Canvas, poly: &[Point]) {
    for (i, x, y) in cv.pixels_in(poly) {
        let d = pond_edge_distance(poly, [x, y]);
        if d < 0.35 {
            cv.set(i, [214.0, 228.0, 230.0]);
        } else {
            let e = (d / 2.5).clamp(0.0, 1.0) as f32;
            cv.set(i, [78.0 - 24.0 * e, 194.0 - 24.0 * e, 214.0 - 10.0 * e]);
        }
    }
}

fn draw_court(cv: &mut Canvas, r: Bounds, kind: CourtKind) {
    let white = [232.0, 232.0, 228.0];
    let along_x = r.width() >= r.height();
    let map = |u: f64, v: f64| -> Point {
        // u along the long axis, v across, both from the centre.
        let c = r.centre();
        if along_x {
            [c[0] + u, c[1] + v]
        } else {
            [c[0] + v, c[1] + u]
        }
    };
    let rect_lines = |cv: &mut Canvas, u0: f64, u1: f64, v0: f64, v1: f64| {
        let (a, b, c, d) = (map(u0, v0), map(u1, v0), map(u1, v1), map(u0, v1));
        for (p, q) in [(a, b), (b, c), (c, d), (d, a)] {
            cv.line(p, q, 0.12, white, 0.9);
        }
    };
    match kind {
        CourtKind::Tennis(surface) => {
            let s = rgb(surface);
            cv.fill_solid(&r.to_polygon(), scale_c(s, 0.78), 6.0);
            let (hl, hw) = (23.77 / 2.0, 10.97 / 2.0);
            let inner: Vec<Point> = vec![map(-hl, -hw), map(hl, -hw), map(hl, hw), map(-hl, hw)];
            cv.fill_solid(&inner, s, 6.0);
            rect_lines(cv, -hl, hl, -hw, hw);
            rect_lines(cv, -hl, hl, -4.115, 4.115);
            rect_lines(cv, -6.4, 6.4, -4.115, 4.115);
            cv.line(map(-6.4, 0.0), map(6.4, 0.0), 0.12, white, 0.9);
            cv.line(
                map(0.0, -hw - 0.9),
                map(0.0, hw + 0.9),
                0.3,
                [40.0, 40.0, 40.0],
                0.9,
            );
        }
        CourtKind::Soccer => {
            let (u, v) = if along_x {
                (r.width() / 2.0, r.height() / 2.0)
            } else {
                (r.height() / 2.0, r.width() / 2.0)
            };
            rect_lines(cv, -u, u, -v, v);
            cv.line(map(0.0, -v), map(0.0, v), 0.12, white, 0.9);
            let ring = geom::circle_polygon(map(0.0, 0.0), 9.15, 48);
            for k in 0..ring.len() {
                cv.line(ring[k], ring[(k + 1) % ring.len()], 0.12, white, 0.9);
            }
            let pb = (40.3f64 / 2.0).min(v - 1.0);
            let gb = (18.3f64 / 2.0).min(v - 1.0);
            for s in [-1.0, 1.0] {
                rect_lines(cv, s * u - s * 16.5, s * u, -pb, pb);
                rect_lines(cv, s * u - s * 5.5, s * u, -gb, gb);
            }
        }
    }
}

fn draw_fountain(cv: &mut Canvas, c: Point, r: f64) {
    for (i, x, y) in cv.pixels_in(&geom::circle_polygon(c, r, 40)) {
        let d = geom::dist([x, y], c);
        let col = if d > r - 0.7 {
            [206.0, 204.0, 196.0]
        } else if d < 1.2 {
            [236.0, 240.0, 244.0]
        } else {
            let ripple = ((d * 3.0).sin() * 6.0) as f32;
            [76.0 + ripple, 142.0 + ripple, 182.0 + ripple]
        };
        cv.set(i, col);
    }
}

fn draw_vehicle(
    cv: &mut Canvas,
    rect: OrientedRect,
    body: [f32; 3],
    kind: VehicleKind,
    ground: f32,
) {
    let height = if kind == VehicleKind::Car { 1.5 } else { 3.4 };
    let mut shadow = rect;
    shadow.centre = geom::add(rect.centre, geom::scale(SHADOW, height * 0.8));
    for (i, _, _) in cv.pixels_in(&shadow.corners()) {
        let px = &mut cv.rgb[3 * i..3 * i + 3];
        for v in px.iter_mut() {
            *v *= 0.62;
        }
    }
    let glass = [44.0, 52.0, 60.0];
    let (l, w) = (rect.half[0], rect.half[1]);
    for (i, x, y) in cv.pixels_in(&rect.corners()) {
        let [u, v] = rect.local([x, y]);
        let (un, vn) = (u / l, v / w);
        let edge = vn.abs() > 0.82 || un.abs() > 0.92;
        let col = match kind {
            VehicleKind::Car => {
                let inside = vn.abs() < 0.78;
                if inside && (0.22..0.52).contains(&un) {
                    glass
                } else if inside && (-0.62..-0.42).contains(&un) {
                    scale_c(glass, 1.1)
                } else if inside && (-0.42..0.22).contains(&un) {
                    scale_c(body, 1.06)
                } else if edge {
                    scale_c(body, 0.78)
                } else {
                    body
                }
            }
            VehicleKind::Truck => {
                if un > 0.62 {
                    if un > 0.8 && vn.abs() < 0.8 {
                        glass
                    } else {
                        body
                    }
                } else if (0.56..0.62).contains(&un) {
                    [50.0, 50.0, 50.0]
                } else {
                    let rib = if (u * 4.0).sin() > 0.8 { 0.92 } else { 1.0 };
                    scale_c([224.0, 224.0, 220.0], rib)
                }
            }
            VehicleKind::Bus => {
                if un.abs() < 0.9 && vn.abs() < 0.45 && (u * 0.5).rem_euclid(1.0) < 0.3 {
                    [200.0, 204.0, 206.0]
                } else if edge {
                    scale_c(body, 0.8)
                } else {
                    body
                }
            }
        };
        cv.set(i, col);
        cv.height[i] = cv.height[i].max(ground + height as f32);
    }
}

fn part_polygon(p: &Part) -> Vec<Point> {
    match p {
        Part::Rect(r) => r.corners(),
        Part::Circle { c, r } => geom::circle_polygon(*c, *r, 24),
        Part::Poly(v) => v.clone(),
    }
}

fn draw_shadows(cv: &mut Canvas, scene: &Scene) {
    let mut mask = vec![false; cv.w * cv.h];
    for b in &scene.buildings {
        let off = geom::scale(SHADOW, b.height);
        for p in &b.parts {
            let poly = part_polygon(p);
            let mut all = poly.clone();
            all.extend(poly.iter().map(|q| geom::add(*q, off)));
            let hull = geom::convex_hull(&all);
            cv.scan(&hull, |i, _, _| mask[i] = true);
        }
    }
    for t in &scene.trees {
        let circ = geom::circle_polygon(t.c, t.r * 0.95, 12);
        let off = geom::scale(SHADOW, t.h * 0.75);
        let moved: Vec<Point> = circ.iter().map(|q| geom::add(*q, off)).collect();
        let mut all = circ;
        all.extend(moved.iter().copied());
        let hull = geom::convex_hull(&all);
        cv.scan(&hull, |i, _, _| mask[i] = true);
    }
    for (i, m) in mask.iter().enumerate() {
        if *m {
            let px = &mut cv.rgb[3 * i..3 * i + 3];
            px[0] *= 0.5;
            px[1] *= 0.53;
            px[2] *= 0.6;
        }
    }
}

fn draw_building(cv: &mut Canvas, b: &BuildingDraw, ground: f32) {
    let base = rgb(b.colour);
    let sun = sun_dir();
    let seed = cv.seed;
    let top = ground + b.height as f32;
    let weather = |x: f64, y: f64| -> f32 {
        (value_noise(x, y, 7.0, seed ^ 0x61) as f32 - 0.5) * 12.0
            + (hash2((x * 2.0) as i64, (y * 2.0) as i64, seed ^ 0x62) as f32 - 0.5) * 6.0
    };
    match b.roof {
        RoofKind::Flat => {
            for (i, x, y) in cv.pixels_in(&b.outline) {
                let d = pond_edge_distance(&b.outline, [x, y]);
                let s = if d < 0.8 {
                    0.8
                } else if d < 1.2 {
                    1.08
                } else {
                    1.0
                };
                let g = weather(x, y);
                let c = scale_c(base, s);
                cv.set(i, [c[0] + g, c[1] + g, c[2] + g]);
                cv.height[i] = top;
            }
        }
        RoofKind::Gable | RoofKind::Hip => {
            let hip = b.roof == RoofKind::Hip;
            for part in &b.parts {
                let Part::Rect(r) = part else { continue };
                // Orient the ridge along the longer side.
                let r = if r.half[0] >= r.half[1] {
                    *r
                } else {
                    OrientedRect {
                        centre: r.centre,
                        half: [r.half[1], r.half[0]],
                        angle: r.angle + std::f64::consts::FRAC_PI_2,
                    }
                };
                let (ua, va) = (r.u_axis(), r.v_axis());
                for (i, x, y) in cv.pixels_in(&r.corners()) {
                    let [u, v] = r.local([x, y]);
                    let dv = r.half[1] - v.abs();
                    let du = r.half[0] - u.abs();
                    let end_facet = hip && du < dv;
                    let normal = if end_facet {
                        geom::scale(ua, u.signum())
                    } else {
                        geom::scale(va, v.signum())
                    };
                    let light = (normal[0] * sun[0] + normal[1] * sun[1]) as f32;
                    let mut s = 1.0 + 0.26 * light;
                    let ridge = if end_facet {
                        (du - dv).abs()
                    } else {
                        v.abs().min((du - dv).abs() + if hip { 0.0 } else { 9.0 })
                    };
                    if ridge < 0.3 {
                        s *= 0.84;
                    }
                    if dv < 0.35 || du < 0.35 {
                        s *= 0.85;
                    }
                    let shingle = if ((if end_facet { du } else { dv }) * 3.3).fract() < 0.2 {
                        0.95
                    } else {
                        1.0
                    };
                    let g = weather(x, y) * 0.6;
                    let c = scale_c(base, s * shingle);
                    cv.set(i, [c[0] + g, c[1] + g, c[2] + g]);
                    cv.height[i] = top - (r.half[1] - dv.max(0.0)) as f32 * 0.3;
                }
            }
        }
        RoofKind::Dome => {
            for part in &b.parts {
                let Part::Circle { c, r } = part else {
                    continue;
                };
                let (c, r) = (*c, *r);
                for (i, x, y) in cv.pixels_in(&geom::circle_polygon(c, r, 48)) {
                    let d = geom::sub([x, y], c);
                    let rr = (d[0] * d[0] + d[1] * d[1]).sqrt() / r;
                    let light = ((d[0] * sun[0] + d[1] * sun[1]) / r) as f32;
                    let mut s = 1.0 + 0.3 * light * rr as f32;
                    if rr > 0.93 {
                        s *= 0.8;
                    }
                    if (rr - 0.68).abs() < 0.03 {
                        s *= 0.9;
                    }
                    if rr < 0.08 {
                        s *= 0.85;
                    }
                    let g = weather(x, y) * 0.5;
                    let col = scale_c(base, s);
                    cv.set(i, [col[0] + g, col[1] + g, col[2] + g]);
                    cv.height[i] = top - (rr * rr) as f32 * 2.0;
                }
            }
        }
        RoofKind::Ribbed => {
            for part in &b.parts {
                let Part::Rect(r) = part else { continue };
                let short_axis_v = r.half[1] <= r.half[0];
                for (i, x, y) in cv.pixels_in(&r.corners()) {
                    let [u, v] = r.local([x, y]);
                    // Corrugation runs across the short side.
                    let along = if short_axis_v { u } else { v };
                    let rib = if (along * 1.6).rem_euclid(1.0) < 0.3 {
                        0.9
                    } else {
                        1.0
                    };
                    let edge = r.half[0] - u.abs() < 0.5 || r.half[1] - v.abs() < 0.5;
                    let s = rib * if edge { 0.82 } else { 1.0 };
                    let g = weather(x, y) * 0.5;
                    let c = scale_c(base, s);
                    cv.set(i, [c[0] + g, c[1] + g, c[2] + g]);
                    cv.height[i] = top;
                }
            }
        }
        RoofKind::Stadium { rx, ry } => {
            let c = geom::mean(&b.outline);
            for (i, x, y) in cv.pixels_in(&b.outline) {
                let d = geom::sub([x, y], c);
                let e = (d[0] / rx).powi(2) + (d[1] / ry).powi(2);
                if e < 1.0 {
                    let stripe = if (x / 6.0).floor() as i64 % 2 == 0 {
                        8.0
                    } else {
                        -6.0
                    };
                    cv.set(
                        i,
                        [70.0 + stripe * 0.6, 136.0 + stripe, 64.0 + stripe * 0.5],
                    );
                    cv.height[i] = ground;
                } else if e < 1.5 {
                    // Seating rows.
                    let rows = ((e.sqrt() * 40.0).fract() < 0.5) as i32 as f32;
                    cv.set(
                        i,
                        [150.0 + 40.0 * rows, 60.0 + 20.0 * rows, 56.0 + 20.0 * rows],
                    );
                    cv.height[i] = top * 0.5;
                } else {
                    let g = weather(x, y) * 0.5;
                    cv.set(i, [base[0] + g, base[1] + g, base[2] + g]);
                    cv.height[i] = top;
                }
            }
            let field = [
                c[0] - rx * 0.62,
                c[1] - ry * 0.55,
                c[0] + rx * 0.62,
                c[1] + ry * 0.55,
            ];
            let (a, bb, cc, dd) = (
                [field[0], field[1]],
                [field[2], field[1]],
                [field[2], field[3]],
                [field[0], field[3]],
            );
            for (p, q) in [(a, bb), (bb, cc), (cc, dd), (dd, a)] {
                cv.line(p, q, 0.15, [232.0, 232.0, 228.0], 0.9);
            }
            cv.line(
                [c[0], field[1]],
                [c[0], field[3]],
                0.15,
                [232.0, 232.0, 228.0],
                0.9,
            );
        }
    }
    for unit in &b.details {
        let mut sh = *unit;
        sh.centre = geom::add(unit.centre, geom::scale(SHADOW, 1.6));
        for (i, _, _) in cv.pixels_in(&sh.corners()) {
            let px = &mut cv.rgb[3 * i..3 * i + 3];
            for v in px.iter_mut() {
                *v *= 0.72;
            }
        }
        for (i, x, y) in cv.pixels_in(&unit.corners()) {
            let [u, v] = unit.local([x, y]);
            let edge = unit.half[0] - u.abs() < 0.3 || unit.half[1] - v.abs() < 0.3;
            let c = if edge {
                [150.0, 152.0, 154.0]
            } else {
                [198.0, 200.0, 202.0]
            };
            cv.set(i, c);
            cv.height[i] = top + 1.6;
        }
    }
    if let Some(p) = b.helipad {
        for (i, x, y) in cv.pixels_in(&geom::circle_polygon(p, 7.0, 40)) {
            let d = geom::dist([x, y], p);
            let c = if (5.8..6.5).contains(&d) {
                [230.0, 230.0, 226.0]
            } else {
                [72.0, 74.0, 78.0]
            };
            cv.set(i, c);
        }
        let white = [236.0, 236.0, 232.0];
        cv.line(
            [p[0] - 1.8, p[1] - 2.6],
            [p[0] - 1.8, p[1] + 2.6],
            0.7,
            white,
            1.0,
        );
        cv.line(
            [p[0] + 1.8, p[1] - 2.6],
            [p[0] + 1.8, p[1] + 2.6],
            0.7,
            white,
            1.0,
        );
        cv.line([p[0] - 1.8, p[1]], [p[0] + 1.8, p[1]], 0.7, white, 1.0);
    }
}

fn draw_tree(cv: &mut Canvas, t: &crate::layout::Tree, ground: f32, seed: u64) {
    let sun = sun_dir();
    let base = rgb(t.tint);
    let outer = geom::circle_polygon(t.c, t.r * 1.15, 20);
    let phase = hash2((t.c[0] * 10.0) as i64, (t.c[1] * 10.0) as i64, seed) * 10.0;
    for (i, x, y) in cv.pixels_in(&outer) {
        let d = geom::sub([x, y], t.c);
        let dist = (d[0] * d[0] + d[1] * d[1]).sqrt();
        let ang = d[1].atan2(d[0]);
        let lobes = if t.conifer { 9.0 } else { 5.0 };
        let edge =
            t.r * (0.92 + 0.1 * (lobes * ang + phase).sin() + 0.06 * (3.0 * ang - phase).cos());
        if dist > edge {
            continue;
        }
        let rr = dist / edge;
        let light = ((d[0] * sun[0] + d[1] * sun[1]) / t.r) as f32;
        let clump = value_noise(x, y, 0.9, seed ^ 0x71) as f32 - 0.5;
        let mut s = 1.0 + 0.32 * light + 0.28 * clump;
        if t.conifer {
            let spoke = ((ang * 8.0 + phase).sin() * 0.5 + 0.5) as f32;
            s = 0.92 + 0.25 * light + 0.12 * spoke;
        }
        s *= 1.0 - 0.25 * (rr as f32).powi(3);
        cv.set(i, scale_c(base, s));
        let hh = ground + t.h as f32 * (0.7 + 0.3 * (1.0 - (rr * rr) as f32));
        cv.height[i] = cv.height[i].max(hh);
    }
}
