//! `trajectory.png`: the episode's path, where questions were asked and the goal, drawn over the
//! world's orthophoto around the episode.

use std::path::Path;

use aeronav_core::navigator::Action;
use aeronav_world::{Episode, RgbFrame, World};

use crate::{EpisodeResult, Result, SimError};

/// Metres per pixel of the picture.
const MPP: f64 = 0.5;
const MARGIN_M: f64 = 80.0;

struct Canvas {
    frame: RgbFrame,
    x0: f64,
    y1: f64,
}

impl Canvas {
    fn px(&self, x: f64, y: f64) -> (f64, f64) {
        ((x - self.x0) / MPP, (self.y1 - y) / MPP)
    }

    fn dot(&mut self, cx: f64, cy: f64, r: f64, rgb: [u8; 3], ring: bool) {
        let (w, h) = (self.frame.width as i64, self.frame.height as i64);
        let ri = r.ceil() as i64 + 1;
        for dy in -ri..=ri {
            for dx in -ri..=ri {
                let (x, y) = (cx.round() as i64 + dx, cy.round() as i64 + dy);
                if x < 0 || y < 0 || x >= w || y >= h {
                    continue;
                }
                let d = ((dx * dx + dy * dy) as f64).sqrt();
                if (ring && (d - r).abs() <= 1.0) || (!ring && d <= r) {
                    self.frame.put(x as u32, y as u32, rgb);
                }
            }
        }
    }

    fn line(&mut self, a: (f64, f64), b: (f64, f64), rgb: [u8; 3], width: f64) {
        let n = ((b.0 - a.0).hypot(b.1 - a.1)).ceil().max(1.0) as usize;
        for i in 0..=n {
            let t = i as f64 / n as f64;
            self.dot(
                a.0 + (b.0 - a.0) * t,
                a.1 + (b.1 - a.1) * t,
                width,
                rgb,
                false,
            );
        }
    }
}

/// Draws the picture of one episode and writes it as PNG.
pub fn trajectory_png(
    world: &World,
    episode: &Episode,
    result: &EpisodeResult,
    out: &Path,
) -> Result<()> {
    let mut xs: Vec<f64> = result.path.iter().map(|p| p.x).collect();
    let mut ys: Vec<f64> = result.path.iter().map(|p| p.y).collect();
    let goal_poly: Vec<[f64; 2]> = match (&episode.avdn, &episode.citynav) {
        (Some(a), _) if result.pipeline == aeronav_core::navigator::PipelineKind::AerialVla => {
            a.goal_corners.to_vec()
        }
        (_, Some(c)) => (0..24)
            .map(|i| {
                let t = i as f64 / 24.0 * std::f64::consts::TAU;
                [c.goal[0] + 20.0 * t.cos(), c.goal[1] + 20.0 * t.sin()]
            })
            .collect(),
        _ => Vec::new(),
    };
    xs.extend(goal_poly.iter().map(|p| p[0]));
    ys.extend(goal_poly.iter().map(|p| p[1]));
    let b = world.bounds();
    let x0 = (xs.iter().cloned().fold(f64::INFINITY, f64::min) - MARGIN_M).max(b.x_min);
    let x1 = (xs.iter().cloned().fold(f64::NEG_INFINITY, f64::max) + MARGIN_M).min(b.x_max);
    let y0 = (ys.iter().cloned().fold(f64::INFINITY, f64::min) - MARGIN_M).max(b.y_min);
    let y1 = (ys.iter().cloned().fold(f64::NEG_INFINITY, f64::max) + MARGIN_M).min(b.y_max);
    let (w, h) = (
        ((x1 - x0) / MPP).ceil().max(1.0) as u32,
        ((y1 - y0) / MPP).ceil().max(1.0) as u32,
    );
    // A north-up crop of the orthophoto: a view whose front edge is north.
    let side = (x1 - x0).max(y1 - y0);
    let crop = world.view_of_quad(
        &[
            [x0, y1],
            [x0 + side, y1],
            [x0 + side, y1 - side],
            [x0, y1 - side],
        ],
        (side / MPP).ceil() as u32,
        (side / MPP).ceil() as u32,
    )?;
    let mut frame = RgbFrame::new(w, h);
    for r in 0..h {
        for c in 0..w {
            frame.put(c, r, crop.get(c, r));
        }
    }
    let mut canvas = Canvas { frame, x0, y1 };

    for i in 0..goal_poly.len() {
        let (a, b) = (goal_poly[i], goal_poly[(i + 1) % goal_poly.len()]);
        canvas.line(
            canvas.px(a[0], a[1]),
            canvas.px(b[0], b[1]),
            [40, 220, 60],
            1.5,
        );
    }
    for pair in result.path.windows(2) {
        canvas.line(
            canvas.px(pair[0].x, pair[0].y),
            canvas.px(pair[1].x, pair[1].y),
            [255, 220, 0],
            1.5,
        );
    }
    for p in &result.path {
        let (x, y) = canvas.px(p.x, p.y);
        canvas.dot(x, y, 2.5, [255, 140, 0], false);
    }
    for s in &result.steps {
        if matches!(s.decision.action, Action::Ask { .. }) {
            let (x, y) = canvas.px(s.pose.x, s.pose.y);
            canvas.dot(x, y, 8.0, [230, 0, 230], true);
            canvas.dot(x, y, 7.0, [230, 0, 230], true);
        }
    }
    if let (Some(first), Some(last)) = (result.path.first(), result.path.last()) {
        let (x, y) = canvas.px(first.x, first.y);
        canvas.dot(x, y, 5.0, [0, 120, 255], false);
        let (x, y) = canvas.px(last.x, last.y);
        canvas.dot(x, y, 5.0, [230, 30, 30], false);
    }
    canvas.frame.save_png(out).map_err(|e| SimError::Io {
        path: out.display().to_string(),
        message: e.to_string(),
    })
}
