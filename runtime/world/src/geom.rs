//! Planar geometry in world metres: x east, y north.
//!
//! Everything the metrics need (convex hulls, convex clipping, areas, strict
//! point-in-polygon) lives here so that the AVDN IoU can be checked by hand.

use serde::{Deserialize, Serialize};

/// A point in world metres, `[x, y]` with x east and y north.
pub type Point = [f64; 2];

/// Four corners of a view, in the AVDN order: front-left, front-right,
/// back-right, back-left.
pub type Quad = [Point; 4];

/// An axis-aligned rectangle in world metres.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub struct Bounds {
    pub x_min: f64,
    pub y_min: f64,
    pub x_max: f64,
    pub y_max: f64,
}

impl Bounds {
    pub fn new(x_min: f64, y_min: f64, x_max: f64, y_max: f64) -> Self {
        Self {
            x_min,
            y_min,
            x_max,
            y_max,
        }
    }

    pub fn width(&self) -> f64 {
        self.x_max - self.x_min
    }

    pub fn height(&self) -> f64 {
        self.y_max - self.y_min
    }

    pub fn centre(&self) -> Point {
        [
            0.5 * (self.x_min + self.x_max),
            0.5 * (self.y_min + self.y_max),
        ]
    }

    /// Strictly inside, as the AVDN simulator tests corners against the map
    /// edges (`botm_left < p < top_right`).
    pub fn contains_strict(&self, p: Point) -> bool {
        p[0] > self.x_min && p[0] < self.x_max && p[1] > self.y_min && p[1] < self.y_max
    }

    pub fn contains(&self, p: Point) -> bool {
        p[0] >= self.x_min && p[0] <= self.x_max && p[1] >= self.y_min && p[1] <= self.y_max
    }

    /// Shrinks (or grows, with a negative margin) every side by `margin`.
    pub fn inset(&self, margin: f64) -> Bounds {
        Bounds::new(
            self.x_min + margin,
            self.y_min + margin,
            self.x_max - margin,
            self.y_max - margin,
        )
    }

    pub fn to_polygon(&self) -> Vec<Point> {
        vec![
            [self.x_min, self.y_min],
            [self.x_max, self.y_min],
            [self.x_max, self.y_max],
            [self.x_min, self.y_max],
        ]
    }

    /// Bounding box of a non-empty point set.
    pub fn of_points(points: &[Point]) -> Bounds {
        let mut b = Bounds::new(
            f64::INFINITY,
            f64::INFINITY,
            f64::NEG_INFINITY,
            f64::NEG_INFINITY,
        );
        for p in points {
            b.x_min = b.x_min.min(p[0]);
            b.y_min = b.y_min.min(p[1]);
            b.x_max = b.x_max.max(p[0]);
            b.y_max = b.y_max.max(p[1]);
        }
        b
    }

    pub fn intersects(&self, other: &Bounds) -> bool {
        self.x_min < other.x_max
            && other.x_min < self.x_max
            && self.y_min < other.y_max
            && other.y_min < self.y_max
    }
}

pub fn sub(a: Point, b: Point) -> Point {
    [a[0] - b[0], a[1] - b[1]]
}

pub fn add(a: Point, b: Point) -> Point {
    [a[0] + b[0], a[1] + b[1]]
}

pub fn scale(a: Point, s: f64) -> Point {
    [a[0] * s, a[1] * s]
}

pub fn dist(a: Point, b: Point) -> f64 {
    (a[0] - b[0]).hypot(a[1] - b[1])
}

pub fn cross(o: Point, a: Point, b: Point) -> f64 {
    (a[0] - o[0]) * (b[1] - o[1]) - (a[1] - o[1]) * (b[0] - o[0])
}

/// Mean of the vertices (what the benchmarks call a view's centre).
pub fn mean(points: &[Point]) -> Point {
    let n = points.len().max(1) as f64;
    let s = points
        .iter()
        .fold([0.0, 0.0], |acc, p| [acc[0] + p[0], acc[1] + p[1]]);
    [s[0] / n, s[1] / n]
}

/// Signed shoelace area (positive for counter-clockwise polygons).
pub fn signed_area(poly: &[Point]) -> f64 {
    let n = poly.len();
    if n < 3 {
        return 0.0;
    }
    let mut s = 0.0;
    for i in 0..n {
        let a = poly[i];
        let b = poly[(i + 1) % n];
        s += a[0] * b[1] - b[0] * a[1];
    }
    0.5 * s
}

pub fn area(poly: &[Point]) -> f64 {
    signed_area(poly).abs()
}

/// Area-weighted centroid; falls back to the vertex mean for degenerate input.
pub fn centroid(poly: &[Point]) -> Point {
    let a = signed_area(poly);
    if a.abs() < 1e-12 {
        return mean(poly);
    }
    let n = poly.len();
    let (mut cx, mut cy) = (0.0, 0.0);
    for i in 0..n {
        let p = poly[i];
        let q = poly[(i + 1) % n];
        let c = p[0] * q[1] - q[0] * p[1];
        cx += (p[0] + q[0]) * c;
        cy += (p[1] + q[1]) * c;
    }
    [cx / (6.0 * a), cy / (6.0 * a)]
}

/// Convex hull (Andrew's monotone chain), counter-clockwise, without
/// collinear points. Returns fewer than three points for degenerate input.
pub fn convex_hull(points: &[Point]) -> Vec<Point> {
    let mut pts: Vec<Point> = points.to_vec();
    pts.sort_by(|a, b| {
        a[0].partial_cmp(&b[0])
            .unwrap_or(std::cmp::Ordering::Equal)
            .then(a[1].partial_cmp(&b[1]).unwrap_or(std::cmp::Ordering::Equal))
    });
    pts.dedup();
    if pts.len() < 3 {
        return pts;
    }
    let mut lower: Vec<Point> = Vec::new();
    for &p in &pts {
        while lower.len() >= 2 && cross(lower[lower.len() - 2], lower[lower.len() - 1], p) <= 0.0 {
            lower.pop();
        }
        lower.push(p);
    }
    let mut upper: Vec<Point> = Vec::new();
    for &p in pts.iter().rev() {
        while upper.len() >= 2 && cross(upper[upper.len() - 2], upper[upper.len() - 1], p) <= 0.0 {
            upper.pop();
        }
        upper.push(p);
    }
    lower.pop();
    upper.pop();
    lower.extend(upper);
    lower
}

/// Intersection of two convex polygons given counter-clockwise
/// (Sutherland–Hodgman, clipping `subject` by each edge of `clip`).
pub fn clip_convex(subject: &[Point], clip: &[Point]) -> Vec<Point> {
    if subject.len() < 3 || clip.len() < 3 {
        return Vec::new();
    }
    let mut output: Vec<Point> = subject.to_vec();
    let n = clip.len();
    for i in 0..n {
        if output.is_empty() {
            break;
        }
        let a = clip[i];
        let b = clip[(i + 1) % n];
        let input = std::mem::take(&mut output);
        let m = input.len();
        for j in 0..m {
            let p = input[j];
            let q = input[(j + 1) % m];
            let p_in = cross(a, b, p) >= 0.0;
            let q_in = cross(a, b, q) >= 0.0;
            if p_in {
                output.push(p);
            }
            if p_in != q_in {
                output.push(line_intersection(p, q, a, b));
            }
        }
    }
    output
}

fn line_intersection(p: Point, q: Point, a: Point, b: Point) -> Point {
    let r = sub(q, p);
    let s = sub(b, a);
    let denom = r[0] * s[1] - r[1] * s[0];
    if denom.abs() < 1e-300 {
        return p;
    }
    let t = ((a[0] - p[0]) * s[1] - (a[1] - p[1]) * s[0]) / denom;
    [p[0] + t * r[0], p[1] + t * r[1]]
}

/// Area of the intersection of the convex hulls of two point sets.
pub fn convex_intersection_area(a: &[Point], b: &[Point]) -> f64 {
    let ha = convex_hull(a);
    let hb = convex_hull(b);
    area(&clip_convex(&ha, &hb))
}

/// True when `p` lies strictly inside the convex hull of `poly` (a point on
/// the boundary is outside, as with shapely's `contains`).
pub fn convex_contains_strict(poly: &[Point], p: Point) -> bool {
    let hull = convex_hull(poly);
    if hull.len() < 3 {
        return false;
    }
    let n = hull.len();
    (0..n).all(|i| cross(hull[i], hull[(i + 1) % n], p) > 0.0)
}

/// Even–odd point-in-polygon test for arbitrary simple polygons.
pub fn polygon_contains(poly: &[Point], p: Point) -> bool {
    let n = poly.len();
    let mut inside = false;
    let mut j = n.wrapping_sub(1);
    for i in 0..n {
        let (pi, pj) = (poly[i], poly[j]);
        if (pi[1] > p[1]) != (pj[1] > p[1]) {
            let x = pj[0] + (p[1] - pj[1]) * (pi[0] - pj[0]) / (pi[1] - pj[1]);
            if p[0] < x {
                inside = !inside;
            }
        }
        j = i;
    }
    inside
}

/// Distance from `p` to the segment `a`–`b`.
pub fn point_segment_distance(p: Point, a: Point, b: Point) -> f64 {
    let ab = sub(b, a);
    let len2 = ab[0] * ab[0] + ab[1] * ab[1];
    if len2 <= 0.0 {
        return dist(p, a);
    }
    let t = (((p[0] - a[0]) * ab[0] + (p[1] - a[1]) * ab[1]) / len2).clamp(0.0, 1.0);
    dist(p, [a[0] + t * ab[0], a[1] + t * ab[1]])
}

/// Distance from `p` to a polygon: zero inside, else the distance to its boundary.
pub fn point_polygon_distance(poly: &[Point], p: Point) -> f64 {
    if polygon_contains(poly, p) {
        return 0.0;
    }
    let n = poly.len();
    (0..n)
        .map(|i| point_segment_distance(p, poly[i], poly[(i + 1) % n]))
        .fold(f64::INFINITY, f64::min)
}

/// Compass bearing in degrees from `from` to `to`: 0 = north (+y), 90 = east (+x).
pub fn bearing_deg(from: Point, to: Point) -> f64 {
    let d = sub(to, from);
    normalize_deg(d[0].atan2(d[1]).to_degrees())
}

/// Maps any angle to [0, 360).
pub fn normalize_deg(a: f64) -> f64 {
    let r = a.rem_euclid(360.0);
    if r >= 360.0 {
        0.0
    } else {
        r
    }
}

/// Maps an angle difference to (-180, 180].
pub fn wrap_deg_signed(a: f64) -> f64 {
    let r = normalize_deg(a);
    if r > 180.0 {
        r - 360.0
    } else {
        r
    }
}

/// Unit vector pointing along a compass heading.
pub fn heading_forward(heading_deg: f64) -> Point {
    let h = heading_deg.to_radians();
    [h.sin(), h.cos()]
}

/// Unit vector pointing to the right of a compass heading.
pub fn heading_right(heading_deg: f64) -> Point {
    let h = heading_deg.to_radians();
    [h.cos(), -h.sin()]
}

/// Corners (front-left, front-right, back-right, back-left) of a square view
/// of side `side` centred on `centre`, facing the compass `heading_deg`.
pub fn view_corners(centre: Point, side: f64, heading_deg: f64) -> Quad {
    let f = scale(heading_forward(heading_deg), side * 0.5);
    let r = scale(heading_right(heading_deg), side * 0.5);
    [
        [centre[0] + f[0] - r[0], centre[1] + f[1] - r[1]],
        [centre[0] + f[0] + r[0], centre[1] + f[1] + r[1]],
        [centre[0] - f[0] + r[0], centre[1] - f[1] + r[1]],
        [centre[0] - f[0] - r[0], centre[1] - f[1] - r[1]],
    ]
}

/// Axis-aligned rectangle rotated by `angle_rad` (counter-clockwise) about its centre.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub struct OrientedRect {
    pub centre: Point,
    /// Half extents along the rectangle's own u (length) and v (width) axes.
    pub half: [f64; 2],
    /// Direction of the u axis, counter-clockwise from +x, in radians.
    pub angle: f64,
}

impl OrientedRect {
    pub fn axis_aligned(b: &Bounds) -> Self {
        OrientedRect {
            centre: b.centre(),
            half: [0.5 * b.width(), 0.5 * b.height()],
            angle: 0.0,
        }
    }

    pub fn u_axis(&self) -> Point {
        [self.angle.cos(), self.angle.sin()]
    }

    pub fn v_axis(&self) -> Point {
        [-self.angle.sin(), self.angle.cos()]
    }

    pub fn corners(&self) -> Vec<Point> {
        let u = scale(self.u_axis(), self.half[0]);
        let v = scale(self.v_axis(), self.half[1]);
        let c = self.centre;
        vec![
            [c[0] - u[0] - v[0], c[1] - u[1] - v[1]],
            [c[0] + u[0] - v[0], c[1] + u[1] - v[1]],
            [c[0] + u[0] + v[0], c[1] + u[1] + v[1]],
            [c[0] - u[0] + v[0], c[1] - u[1] + v[1]],
        ]
    }

    /// Coordinates of `p` in the rectangle's frame (u along the length).
    pub fn local(&self, p: Point) -> Point {
        let d = sub(p, self.centre);
        let u = self.u_axis();
        let v = self.v_axis();
        [d[0] * u[0] + d[1] * u[1], d[0] * v[0] + d[1] * v[1]]
    }

    pub fn bounds(&self) -> Bounds {
        Bounds::of_points(&self.corners())
    }
}

/// A regular polygon approximating a circle.
pub fn circle_polygon(centre: Point, radius: f64, segments: usize) -> Vec<Point> {
    (0..segments)
        .map(|i| {
            let a = i as f64 / segments as f64 * std::f64::consts::TAU;
            [centre[0] + radius * a.cos(), centre[1] + radius * a.sin()]
        })
        .collect()
}

/// An axis-aligned ellipse as a polygon.
pub fn ellipse_polygon(centre: Point, rx: f64, ry: f64, segments: usize) -> Vec<Point> {
    (0..segments)
        .map(|i| {
            let a = i as f64 / segments as f64 * std::f64::consts::TAU;
            [centre[0] + rx * a.cos(), centre[1] + ry * a.sin()]
        })
        .collect()
}

/// Length of a polyline.
pub fn polyline_length(points: &[Point]) -> f64 {
    points
        .windows(2)
        .map(|w| dist(w[0], w[1]))
        .fold(0.0, |a, b| a + b)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn hull_of_square_with_interior_point() {
        let h = convex_hull(&[[0.0, 0.0], [2.0, 0.0], [2.0, 2.0], [0.0, 2.0], [1.0, 1.0]]);
        assert_eq!(h.len(), 4);
        assert!((area(&h) - 4.0).abs() < 1e-12);
    }

    #[test]
    fn clip_two_overlapping_squares() {
        let a = Bounds::new(0.0, 0.0, 2.0, 2.0).to_polygon();
        let b = Bounds::new(1.0, 1.0, 3.0, 3.0).to_polygon();
        assert!((convex_intersection_area(&a, &b) - 1.0).abs() < 1e-12);
    }

    #[test]
    fn strict_containment_excludes_boundary() {
        let sq = Bounds::new(0.0, 0.0, 2.0, 2.0).to_polygon();
        assert!(convex_contains_strict(&sq, [1.0, 1.0]));
        assert!(!convex_contains_strict(&sq, [2.0, 1.0]));
        assert!(!convex_contains_strict(&sq, [3.0, 1.0]));
    }

    #[test]
    fn view_corners_facing_east() {
        let q = view_corners([0.0, 0.0], 2.0, 90.0);
        let expect = [[1.0, 1.0], [1.0, -1.0], [-1.0, -1.0], [-1.0, 1.0]];
        for (a, b) in q.iter().zip(expect.iter()) {
            assert!(dist(*a, *b) < 1e-12, "{a:?} vs {b:?}");
        }
    }

    #[test]
    fn bearings() {
        assert!((bearing_deg([0.0, 0.0], [0.0, 5.0]) - 0.0).abs() < 1e-12);
        assert!((bearing_deg([0.0, 0.0], [5.0, 0.0]) - 90.0).abs() < 1e-12);
        assert!((bearing_deg([0.0, 0.0], [0.0, -5.0]) - 180.0).abs() < 1e-12);
        assert!((bearing_deg([0.0, 0.0], [-5.0, 0.0]) - 270.0).abs() < 1e-12);
        assert!((wrap_deg_signed(350.0) + 10.0).abs() < 1e-12);
    }
}
