//! The PNG chart of step latency against the episode's history length: axes with ticks, one
//! polyline per implementation, markers at the reported history lengths, a legend. Text is drawn
//! with a built-in 5×7 pixel font so that no font file is needed.

use std::path::Path;

use image::{Rgb, RgbImage};

use crate::error::{BenchError, Result};

/// One line of the chart: `(t, milliseconds)` points.
pub struct Series<'a> {
    pub label: &'a str,
    pub colour: [u8; 3],
    pub points: Vec<(f64, f64)>,
}

const WIDTH: u32 = 900;
const HEIGHT: u32 = 520;
const LEFT: f64 = 80.0;
const RIGHT: f64 = 30.0;
const TOP: f64 = 60.0;
const BOTTOM: f64 = 60.0;
const INK: [u8; 3] = [40, 40, 40];
const GRID: [u8; 3] = [225, 225, 225];

/// Rows of a 5-pixel-wide glyph, top first, bit 4 = leftmost pixel.
fn glyph(c: char) -> [u8; 7] {
    match c.to_ascii_lowercase() {
        'a' => [0x00, 0x00, 0x0E, 0x01, 0x0F, 0x11, 0x0F],
        'b' => [0x10, 0x10, 0x16, 0x19, 0x11, 0x11, 0x1E],
        'c' => [0x00, 0x00, 0x0E, 0x10, 0x10, 0x11, 0x0E],
        'd' => [0x01, 0x01, 0x0D, 0x13, 0x11, 0x11, 0x0F],
        'e' => [0x00, 0x00, 0x0E, 0x11, 0x1F, 0x10, 0x0E],
        'f' => [0x06, 0x09, 0x08, 0x1C, 0x08, 0x08, 0x08],
        'g' => [0x00, 0x0F, 0x11, 0x11, 0x0F, 0x01, 0x0E],
        'h' => [0x10, 0x10, 0x16, 0x19, 0x11, 0x11, 0x11],
        'i' => [0x04, 0x00, 0x0C, 0x04, 0x04, 0x04, 0x0E],
        'j' => [0x02, 0x00, 0x06, 0x02, 0x02, 0x12, 0x0C],
        'k' => [0x10, 0x10, 0x12, 0x14, 0x18, 0x14, 0x12],
        'l' => [0x0C, 0x04, 0x04, 0x04, 0x04, 0x04, 0x0E],
        'm' => [0x00, 0x00, 0x1A, 0x15, 0x15, 0x11, 0x11],
        'n' => [0x00, 0x00, 0x16, 0x19, 0x11, 0x11, 0x11],
        'o' => [0x00, 0x00, 0x0E, 0x11, 0x11, 0x11, 0x0E],
        'p' => [0x00, 0x00, 0x1E, 0x11, 0x1E, 0x10, 0x10],
        'q' => [0x00, 0x00, 0x0D, 0x13, 0x0F, 0x01, 0x01],
        'r' => [0x00, 0x00, 0x16, 0x19, 0x10, 0x10, 0x10],
        's' => [0x00, 0x00, 0x0E, 0x10, 0x0E, 0x01, 0x1E],
        't' => [0x08, 0x08, 0x1C, 0x08, 0x08, 0x09, 0x06],
        'u' => [0x00, 0x00, 0x11, 0x11, 0x11, 0x13, 0x0D],
        'v' => [0x00, 0x00, 0x11, 0x11, 0x11, 0x0A, 0x04],
        'w' => [0x00, 0x00, 0x11, 0x11, 0x15, 0x15, 0x0A],
        'x' => [0x00, 0x00, 0x11, 0x0A, 0x04, 0x0A, 0x11],
        'y' => [0x00, 0x00, 0x11, 0x11, 0x0F, 0x01, 0x0E],
        'z' => [0x00, 0x00, 0x1F, 0x02, 0x04, 0x08, 0x1F],
        '0' => [0x0E, 0x11, 0x13, 0x15, 0x19, 0x11, 0x0E],
        '1' => [0x04, 0x0C, 0x04, 0x04, 0x04, 0x04, 0x0E],
        '2' => [0x0E, 0x11, 0x01, 0x02, 0x04, 0x08, 0x1F],
        '3' => [0x1F, 0x02, 0x04, 0x02, 0x01, 0x11, 0x0E],
        '4' => [0x02, 0x06, 0x0A, 0x12, 0x1F, 0x02, 0x02],
        '5' => [0x1F, 0x10, 0x1E, 0x01, 0x01, 0x11, 0x0E],
        '6' => [0x06, 0x08, 0x10, 0x1E, 0x11, 0x11, 0x0E],
        '7' => [0x1F, 0x01, 0x02, 0x04, 0x08, 0x08, 0x08],
        '8' => [0x0E, 0x11, 0x11, 0x0E, 0x11, 0x11, 0x0E],
        '9' => [0x0E, 0x11, 0x11, 0x0F, 0x01, 0x02, 0x0C],
        '.' => [0x00, 0x00, 0x00, 0x00, 0x00, 0x0C, 0x0C],
        ',' => [0x00, 0x00, 0x00, 0x00, 0x0C, 0x04, 0x08],
        ':' => [0x00, 0x0C, 0x0C, 0x00, 0x0C, 0x0C, 0x00],
        '-' => [0x00, 0x00, 0x00, 0x1F, 0x00, 0x00, 0x00],
        '=' => [0x00, 0x00, 0x1F, 0x00, 0x1F, 0x00, 0x00],
        '(' => [0x02, 0x04, 0x08, 0x08, 0x08, 0x04, 0x02],
        ')' => [0x08, 0x04, 0x02, 0x02, 0x02, 0x04, 0x08],
        '/' => [0x00, 0x01, 0x02, 0x04, 0x08, 0x10, 0x00],
        '%' => [0x18, 0x19, 0x02, 0x04, 0x08, 0x13, 0x03],
        '×' => [0x00, 0x11, 0x0A, 0x04, 0x0A, 0x11, 0x00],
        _ => [0; 7],
    }
}

struct Canvas {
    img: RgbImage,
}

impl Canvas {
    fn put(&mut self, x: i64, y: i64, c: [u8; 3]) {
        if x >= 0 && y >= 0 && (x as u32) < self.img.width() && (y as u32) < self.img.height() {
            self.img.put_pixel(x as u32, y as u32, Rgb(c));
        }
    }

    fn rect(&mut self, x0: f64, y0: f64, x1: f64, y1: f64, c: [u8; 3]) {
        for y in y0.round() as i64..=y1.round() as i64 {
            for x in x0.round() as i64..=x1.round() as i64 {
                self.put(x, y, c);
            }
        }
    }

    /// A line `width` pixels thick (square brush).
    fn line(&mut self, a: (f64, f64), b: (f64, f64), c: [u8; 3], width: f64) {
        let n = (b.0 - a.0).abs().max((b.1 - a.1).abs()).ceil().max(1.0) as usize;
        let r = width / 2.0;
        for i in 0..=n {
            let t = i as f64 / n as f64;
            let (x, y) = (a.0 + (b.0 - a.0) * t, a.1 + (b.1 - a.1) * t);
            self.rect(x - r + 0.5, y - r + 0.5, x + r - 0.5, y + r - 0.5, c);
        }
    }

    /// Text at scale `s`; `anchor` 0 = left, 0.5 = centred, 1 = right on `x`; `y` is the top.
    fn text(&mut self, x: f64, y: f64, text: &str, s: i64, anchor: f64, c: [u8; 3]) {
        let width = text.chars().count() as f64 * 6.0 * s as f64;
        let x0 = (x - anchor * width).round() as i64;
        let y0 = y.round() as i64;
        for (k, ch) in text.chars().enumerate() {
            let g = glyph(ch);
            for (row, bits) in g.iter().enumerate() {
                for col in 0..5 {
                    if bits & (0x10 >> col) != 0 {
                        for dy in 0..s {
                            for dx in 0..s {
                                self.put(
                                    x0 + (k as i64 * 6 + col) * s + dx,
                                    y0 + row as i64 * s + dy,
                                    c,
                                );
                            }
                        }
                    }
                }
            }
        }
    }
}

/// A tick step of 1, 2 or 5 × 10^k giving about `target` intervals over `span`.
pub fn nice_step(span: f64, target: f64) -> f64 {
    let raw = (span / target).max(1e-9);
    let mag = 10f64.powf(raw.log10().floor());
    let norm = raw / mag;
    let k = if norm <= 1.0 {
        1.0
    } else if norm <= 2.0 {
        2.0
    } else if norm <= 5.0 {
        5.0
    } else {
        10.0
    };
    k * mag
}

fn label(v: f64) -> String {
    if v >= 100.0 || v.fract() == 0.0 {
        format!("{v:.0}")
    } else if v >= 1.0 {
        format!("{v:.1}")
    } else {
        format!("{v:.2}")
    }
}

/// Draws latency (ms) against t for each series, with markers at `marks`, and writes a PNG.
pub fn latency_chart(path: &Path, title: &str, series: &[Series<'_>], marks: &[f64]) -> Result<()> {
    let mut c = Canvas {
        img: RgbImage::from_pixel(WIDTH, HEIGHT, Rgb([255, 255, 255])),
    };
    let all = || series.iter().flat_map(|s| s.points.iter());
    let x_max = all().map(|p| p.0).fold(1.0, f64::max);
    let y_top = all().map(|p| p.1).fold(0.0, f64::max).max(1e-3) * 1.1;
    let y_step = nice_step(y_top, 6.0);
    let y_max = (y_top / y_step).ceil() * y_step;
    let (pw, ph) = (WIDTH as f64 - LEFT - RIGHT, HEIGHT as f64 - TOP - BOTTOM);
    let px = |t: f64| LEFT + (t - 1.0) / (x_max - 1.0).max(1.0) * pw;
    let py = |v: f64| TOP + ph - v / y_max * ph;

    let mut v = 0.0;
    while v <= y_max + 1e-9 {
        c.line((LEFT, py(v)), (LEFT + pw, py(v)), GRID, 1.0);
        c.text(LEFT - 8.0, py(v) - 7.0, &label(v), 2, 1.0, INK);
        v += y_step;
    }
    let x_step = nice_step(x_max, 10.0).max(1.0);
    let mut ticks = vec![1.0];
    let mut t = x_step;
    while t <= x_max + 1e-9 {
        ticks.push(t);
        t += x_step;
    }
    for t in ticks {
        c.line((px(t), TOP + ph), (px(t), TOP + ph + 6.0), INK, 1.0);
        c.text(px(t), TOP + ph + 12.0, &label(t), 2, 0.5, INK);
    }
    c.line((LEFT, TOP), (LEFT, TOP + ph), INK, 2.0);
    c.line((LEFT, TOP + ph), (LEFT + pw, TOP + ph), INK, 2.0);
    c.text(WIDTH as f64 / 2.0, 14.0, title, 2, 0.5, INK);
    c.text(
        LEFT + pw,
        TOP + ph + 36.0,
        "t (history length)",
        2,
        1.0,
        INK,
    );
    c.text(LEFT - 8.0, TOP - 26.0, "ms", 2, 1.0, INK);

    for (k, s) in series.iter().enumerate() {
        for w in s.points.windows(2) {
            c.line(
                (px(w[0].0), py(w[0].1)),
                (px(w[1].0), py(w[1].1)),
                s.colour,
                2.0,
            );
        }
        for &(t, v) in &s.points {
            if marks.iter().any(|m| (m - t).abs() < 1e-9) {
                c.rect(px(t) - 4.0, py(v) - 4.0, px(t) + 4.0, py(v) + 4.0, s.colour);
            }
        }
        let ly = TOP + 10.0 + k as f64 * 22.0;
        let lx = LEFT + pw - 260.0;
        c.line((lx, ly + 7.0), (lx + 30.0, ly + 7.0), s.colour, 3.0);
        c.text(lx + 40.0, ly, s.label, 2, 0.0, INK);
    }
    c.img
        .save(path)
        .map_err(|e| BenchError::io(path, "cannot write the chart", e))
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn tick_steps_are_one_two_or_five_times_a_power_of_ten() {
        assert_eq!(nice_step(100.0, 10.0), 10.0);
        assert_eq!(nice_step(330.0, 6.0), 100.0);
        assert_eq!(nice_step(0.9, 6.0), 0.2);
        assert_eq!(nice_step(17.0, 6.0), 5.0);
    }

    #[test]
    fn chart_draws_each_series_in_its_colour() {
        let dir = tempfile::tempdir().unwrap();
        let path = dir.path().join("c.png");
        let blue = [20, 90, 200];
        let series = [Series {
            label: "aeronav",
            colour: blue,
            points: (1..=100).map(|t| (t as f64, 200.0 + t as f64)).collect(),
        }];
        latency_chart(&path, "step latency", &series, &[1.0, 100.0]).unwrap();
        let img = image::open(&path).unwrap().to_rgb8();
        assert_eq!((img.width(), img.height()), (WIDTH, HEIGHT));
        let blue_pixels = img.pixels().filter(|p| p.0 == blue).count();
        // A 2-pixel line across ~790 pixels, two 9×9 markers and the legend swatch.
        assert!(blue_pixels > 1500, "{blue_pixels}");
    }
}
