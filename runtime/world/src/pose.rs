//! Agent poses in the two benchmark conventions.

use serde::{Deserialize, Serialize};

use crate::geom::{self, Point, Quad};

/// An AVDN view pose: a square of side `side` metres centred on (x, y),
/// facing the compass heading `heading` in degrees (0 = north = +y, 90 = east = +x).
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub struct AvdnPose {
    pub x: f64,
    pub y: f64,
    pub side: f64,
    pub heading: f64,
}

impl AvdnPose {
    pub fn new(x: f64, y: f64, side: f64, heading: f64) -> Self {
        Self {
            x,
            y,
            side,
            heading,
        }
    }

    pub fn centre(&self) -> Point {
        [self.x, self.y]
    }

    /// Front-left, front-right, back-right, back-left corners.
    pub fn corners(&self) -> Quad {
        geom::view_corners([self.x, self.y], self.side, self.heading)
    }

    /// Recovers a pose from four corners in AVDN order (centre = mean,
    /// side = front edge length, heading = direction from the centre to the
    /// front edge midpoint).
    pub fn from_corners(c: &Quad) -> Self {
        let centre = geom::mean(c);
        let front = geom::scale(geom::add(c[0], c[1]), 0.5);
        AvdnPose {
            x: centre[0],
            y: centre[1],
            side: geom::dist(c[0], c[1]),
            heading: geom::bearing_deg(centre, front),
        }
    }

    pub fn is_finite(&self) -> bool {
        self.x.is_finite()
            && self.y.is_finite()
            && self.side.is_finite()
            && self.heading.is_finite()
    }
}

/// A CityNav pose: position in metres and yaw in radians in CityNav's
/// convention (0 = +x = east, counter-clockwise positive, kept in [-π, π)).
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub struct CityNavPose {
    pub x: f64,
    pub y: f64,
    pub z: f64,
    pub yaw: f64,
}

impl CityNavPose {
    pub fn new(x: f64, y: f64, z: f64, yaw: f64) -> Self {
        Self { x, y, z, yaw }
    }

    pub fn xy(&self) -> Point {
        [self.x, self.y]
    }

    pub fn xyz(&self) -> [f64; 3] {
        [self.x, self.y, self.z]
    }

    /// The same direction as a compass heading in degrees.
    pub fn heading_deg(&self) -> f64 {
        yaw_to_heading_deg(self.yaw)
    }

    /// Side of the nadir view: 2 × (z − ground).
    pub fn view_side(&self, ground_level: f64) -> f64 {
        2.0 * (self.z - ground_level)
    }

    /// View corners (front-left, front-right, back-right, back-left), as
    /// CityNav's `view_area_corners`.
    pub fn view_corners(&self, ground_level: f64) -> Quad {
        geom::view_corners(self.xy(), self.view_side(ground_level), self.heading_deg())
    }

    /// The AVDN-style pose of the same nadir view.
    pub fn to_avdn(&self, ground_level: f64) -> AvdnPose {
        AvdnPose::new(
            self.x,
            self.y,
            self.view_side(ground_level),
            self.heading_deg(),
        )
    }

    pub fn is_finite(&self) -> bool {
        self.x.is_finite() && self.y.is_finite() && self.z.is_finite() && self.yaw.is_finite()
    }
}

/// CityNav yaw (radians, 0 = east, counter-clockwise) to compass heading (degrees).
pub fn yaw_to_heading_deg(yaw: f64) -> f64 {
    geom::normalize_deg(90.0 - yaw.to_degrees())
}

/// Compass heading (degrees) to CityNav yaw in [-π, π).
pub fn heading_deg_to_yaw(heading: f64) -> f64 {
    modulo_radians((90.0 - heading).to_radians())
}

/// CityNav's `modulo_radians`: projects an angle to [-π, π).
pub fn modulo_radians(theta: f64) -> f64 {
    let pi = std::f64::consts::PI;
    (theta + pi).rem_euclid(2.0 * pi) - pi
}

/// Python's `round()`: to the nearest integer, ties to even. The benchmarks'
/// code rounds with it, so ties must go the same way here.
pub fn round_half_even(x: f64) -> f64 {
    x.round_ties_even()
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn yaw_and_heading_agree() {
        assert!((yaw_to_heading_deg(0.0) - 90.0).abs() < 1e-9);
        assert!((yaw_to_heading_deg(std::f64::consts::FRAC_PI_2) - 0.0).abs() < 1e-9);
        assert!((heading_deg_to_yaw(180.0) + std::f64::consts::FRAC_PI_2).abs() < 1e-9);
        let p = CityNavPose::new(0.0, 0.0, 10.0, 0.0);
        let c = p.view_corners(0.0);
        // Facing east with altitude 10: front-left is (10, 10).
        assert!(geom::dist(c[0], [10.0, 10.0]) < 1e-9);
        assert!(geom::dist(c[1], [10.0, -10.0]) < 1e-9);
    }

    #[test]
    fn python_rounding() {
        assert_eq!(round_half_even(0.5), 0.0);
        assert_eq!(round_half_even(1.5), 2.0);
        assert_eq!(round_half_even(2.5), 2.0);
        assert_eq!(round_half_even(-0.5), 0.0);
        assert_eq!(round_half_even(-1.5), -2.0);
        assert_eq!(round_half_even(2.4), 2.0);
        assert_eq!(round_half_even(2.6), 3.0);
        assert_eq!(round_half_even(180.0), 180.0);
    }

    #[test]
    fn pose_from_corners_round_trips() {
        let p = AvdnPose::new(5.0, -3.0, 120.0, 37.0);
        let q = AvdnPose::from_corners(&p.corners());
        assert!((q.x - 5.0).abs() < 1e-9 && (q.y + 3.0).abs() < 1e-9);
        assert!((q.side - 120.0).abs() < 1e-9 && (q.heading - 37.0).abs() < 1e-9);
    }
}
