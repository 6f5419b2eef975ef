//! A generated world (layout + rasters) and its observations.

use crate::error::WorldError;
use crate::frame::RgbFrame;
use crate::geom::{self, Bounds, Point, Quad};
use crate::layout::{CityLayout, LandmarkCategory, WorldConfig};
use crate::pose::{AvdnPose, CityNavPose};
use crate::render::{self, HeightRaster};

/// A procedural city with its orthophoto and height raster.
#[derive(Clone, Debug)]
pub struct World {
    pub layout: CityLayout,
    /// RGB8 orthophoto, row 0 at the northern edge.
    pub ortho: RgbFrame,
    /// Surface elevation in metres, same grid as `ortho`.
    pub height: HeightRaster,
}

impl World {
    /// Generates the world for `seed`; the same seed and config give the same bytes.
    pub fn generate(seed: u64, config: &WorldConfig) -> Result<World, WorldError> {
        let layout = CityLayout::generate(seed, config)?;
        Ok(Self::from_layout(layout))
    }

    /// Rasterises an existing layout.
    pub fn from_layout(layout: CityLayout) -> World {
        let (ortho, height) = render::render(&layout);
        World {
            layout,
            ortho,
            height,
        }
    }

    pub fn seed(&self) -> u64 {
        self.layout.seed
    }

    pub fn config(&self) -> &WorldConfig {
        &self.layout.config
    }

    pub fn bounds(&self) -> Bounds {
        self.layout.bounds
    }

    /// Continuous raster coordinates of a world point, with integer values at
    /// pixel centres (OpenCV's convention for warps).
    pub fn world_to_raster(&self, p: Point) -> Point {
        let mpp = self.config().metres_per_pixel;
        [
            p[0] / mpp - 0.5,
            (self.config().height_m - p[1]) / mpp - 0.5,
        ]
    }

    /// AVDN observation: the square view of `pose` warped to `width × height`
    /// (front-left corner to the top-left pixel), bilinear, black outside the map.
    pub fn avdn_view(
        &self,
        pose: &AvdnPose,
        width: u32,
        height: u32,
    ) -> Result<RgbFrame, WorldError> {
        if !pose.is_finite() || pose.side <= 0.0 {
            return Err(WorldError::InvalidArgument {
                what: "AVDN view pose".into(),
                expected: "finite x, y, heading and a positive side".into(),
                found: format!("{pose:?}"),
            });
        }
        self.view_of_quad(&pose.corners(), width, height)
    }

    /// Perspective warp of any four corners (front-left, front-right,
    /// back-right, back-left) onto a `width × height` image, as
    /// `cv2.warpPerspective` with bilinear interpolation and a black border.
    pub fn view_of_quad(
        &self,
        corners: &Quad,
        width: u32,
        height: u32,
    ) -> Result<RgbFrame, WorldError> {
        let h = self.output_homography(corners, width, height)?;
        let mut out = RgbFrame::new(width, height);
        for v in 0..height {
            for u in 0..width {
                let s = apply_homography(&h, u as f64, v as f64);
                let c = sample_rgb(&self.ortho, s[0], s[1]);
                out.put(u, v, [to_u8(c[0]), to_u8(c[1]), to_u8(c[2])]);
            }
        }
        Ok(out)
    }

    /// CityNav RGB observation: nadir square of side 2 × (z − ground).
    pub fn citynav_view(
        &self,
        pose: &CityNavPose,
        width: u32,
        height: u32,
    ) -> Result<RgbFrame, WorldError> {
        let ground = self.config().ground_level;
        if !pose.is_finite() || pose.z <= ground {
            return Err(WorldError::InvalidArgument {
                what: "CityNav view pose".into(),
                expected: format!("finite values with z above the ground level {ground}"),
                found: format!("{pose:?}"),
            });
        }
        self.view_of_quad(&pose.view_corners(ground), width, height)
    }

    /// CityNav depth observation: z minus the surface height under each pixel
    /// (metres, row-major). Divide by 200 for CityNav's normalised depth.
    pub fn citynav_depth(
        &self,
        pose: &CityNavPose,
        width: u32,
        height: u32,
    ) -> Result<Vec<f32>, WorldError> {
        let ground = self.config().ground_level;
        if !pose.is_finite() || pose.z <= ground {
            return Err(WorldError::InvalidArgument {
                what: "CityNav depth pose".into(),
                expected: format!("finite values with z above the ground level {ground}"),
                found: format!("{pose:?}"),
            });
        }
        let h = self.output_homography(&pose.view_corners(ground), width, height)?;
        let mut out = Vec::with_capacity(width as usize * height as usize);
        for v in 0..height {
            for u in 0..width {
                let s = apply_homography(&h, u as f64, v as f64);
                let surface = sample_height(&self.height, s[0], s[1], ground as f32);
                out.push(pose.z as f32 - surface);
            }
        }
        Ok(out)
    }

    fn output_homography(
        &self,
        corners: &Quad,
        width: u32,
        height: u32,
    ) -> Result<[f64; 9], WorldError> {
        if width < 2 || height < 2 {
            return Err(WorldError::InvalidArgument {
                what: "view size".into(),
                expected: "at least 2×2 pixels".into(),
                found: format!("{width}×{height}"),
            });
        }
        let src: Vec<Point> = corners.iter().map(|&c| self.world_to_raster(c)).collect();
        let (w1, h1) = ((width - 1) as f64, (height - 1) as f64);
        let dst = [[0.0, 0.0], [w1, 0.0], [w1, h1], [0.0, h1]];
        homography(&dst, &[src[0], src[1], src[2], src[3]]).ok_or_else(|| {
            WorldError::InvalidArgument {
                what: "view corners".into(),
                expected: "four corners of a non-degenerate quadrilateral".into(),
                found: format!("{corners:?}"),
            }
        })
    }

    /// CityNav's landmark map for an episode: its landmarks, target and
    /// surroundings over the episode's map region (or a region around the
    /// start and goal when the episode has no CityNav task).
    pub fn landmark_map(
        &self,
        episode: &crate::episode::Episode,
        config: crate::landmap::LandmarkMapConfig,
    ) -> crate::landmap::LandmarkMap {
        crate::landmap::LandmarkMap::for_episode(&self.layout, episode, config)
    }

    /// The whole orthophoto scaled by `scale` (0 < scale ≤ 1, area-averaged);
    /// with `overlay`, landmark outlines are drawn on top.
    pub fn overview(&self, scale: f64, overlay: bool) -> Result<RgbFrame, WorldError> {
        if !(scale > 0.0 && scale <= 1.0) {
            return Err(WorldError::InvalidArgument {
                what: "overview scale".into(),
                expected: "a factor in (0, 1]".into(),
                found: scale.to_string(),
            });
        }
        let mut img = resize_area(&self.ortho, scale);
        if overlay {
            let mpp = self.config().metres_per_pixel / scale;
            let hm = self.config().height_m;
            for l in &self.layout.landmarks {
                let colour = match l.category {
                    LandmarkCategory::Building => [255, 60, 60],
                    LandmarkCategory::Park => [60, 255, 90],
                    LandmarkCategory::ParkingLot => [255, 220, 40],
                    LandmarkCategory::Water => [60, 200, 255],
                    LandmarkCategory::Bridge => [255, 140, 0],
                    LandmarkCategory::Road => continue,
                    LandmarkCategory::Plaza => [255, 80, 255],
                    LandmarkCategory::SportsField => [180, 255, 180],
                };
                let n = l.polygon.len();
                for k in 0..n {
                    let a = l.polygon[k];
                    let b = l.polygon[(k + 1) % n];
                    draw_line_px(
                        &mut img,
                        [a[0] / mpp, (hm - a[1]) / mpp],
                        [b[0] / mpp, (hm - b[1]) / mpp],
                        colour,
                    );
                }
            }
        }
        Ok(img)
    }
}

fn to_u8(v: f32) -> u8 {
    (v + 0.5).clamp(0.0, 255.0) as u8
}

/// Solves the homography mapping `from[i]` to `to[i]` (row-major 3×3, h[8] = 1).
pub(crate) fn homography(from: &[Point; 4], to: &[Point; 4]) -> Option<[f64; 9]> {
    let mut a = [[0.0f64; 9]; 8];
    for i in 0..4 {
        let (u, v) = (from[i][0], from[i][1]);
        let (x, y) = (to[i][0], to[i][1]);
        a[2 * i] = [u, v, 1.0, 0.0, 0.0, 0.0, -u * x, -v * x, x];
        a[2 * i + 1] = [0.0, 0.0, 0.0, u, v, 1.0, -u * y, -v * y, y];
    }
    for col in 0..8 {
        let pivot = (col..8).max_by(|&r1, &r2| a[r1][col].abs().total_cmp(&a[r2][col].abs()))?;
        if a[pivot][col].abs() < 1e-12 {
            return None;
        }
        a.swap(col, pivot);
        for r in 0..8 {
            if r != col {
                let f = a[r][col] / a[col][col];
                if f != 0.0 {
                    for k in col..9 {
                        a[r][k] -= f * a[col][k];
                    }
                }
            }
        }
    }
    let mut h = [0.0; 9];
    for i in 0..8 {
        h[i] = a[i][8] / a[i][i];
    }
    h[8] = 1.0;
    Some(h)
}

pub(crate) fn apply_homography(h: &[f64; 9], u: f64, v: f64) -> Point {
    let w = h[6] * u + h[7] * v + h[8];
    [
        (h[0] * u + h[1] * v + h[2]) / w,
        (h[3] * u + h[4] * v + h[5]) / w,
    ]
}

/// Bilinear sample at raster coordinates (integers at pixel centres); pixels
/// outside the raster count as black.
pub(crate) fn sample_rgb(img: &RgbFrame, x: f64, y: f64) -> [f32; 3] {
    let (x0, y0) = (x.floor(), y.floor());
    let (fx, fy) = ((x - x0) as f32, (y - y0) as f32);
    let (x0, y0) = (x0 as i64, y0 as i64);
    let (w, h) = (img.width as i64, img.height as i64);
    let mut acc = [0.0f32; 3];
    for (dx, dy, wgt) in [
        (0, 0, (1.0 - fx) * (1.0 - fy)),
        (1, 0, fx * (1.0 - fy)),
        (0, 1, (1.0 - fx) * fy),
        (1, 1, fx * fy),
    ] {
        let (xi, yi) = (x0 + dx, y0 + dy);
        if wgt > 0.0 && xi >= 0 && yi >= 0 && xi < w && yi < h {
            let k = 3 * (yi as usize * img.width as usize + xi as usize);
            for c in 0..3 {
                acc[c] += wgt * img.data[k + c] as f32;
            }
        }
    }
    acc
}

fn sample_height(img: &HeightRaster, x: f64, y: f64, outside: f32) -> f32 {
    let (x0, y0) = (x.floor(), y.floor());
    let (fx, fy) = ((x - x0) as f32, (y - y0) as f32);
    let (x0, y0) = (x0 as i64, y0 as i64);
    let (w, h) = (img.width as i64, img.height as i64);
    let mut acc = 0.0f32;
    for (dx, dy, wgt) in [
        (0, 0, (1.0 - fx) * (1.0 - fy)),
        (1, 0, fx * (1.0 - fy)),
        (0, 1, (1.0 - fx) * fy),
        (1, 1, fx * fy),
    ] {
        let (xi, yi) = (x0 + dx, y0 + dy);
        let v = if xi >= 0 && yi >= 0 && xi < w && yi < h {
            img.data[yi as usize * img.width as usize + xi as usize]
        } else {
            outside
        };
        acc += wgt * v;
    }
    acc
}

/// Area-averaging resize by a factor ≤ 1.
pub(crate) fn resize_area(img: &RgbFrame, scale: f64) -> RgbFrame {
    let w = ((img.width as f64 * scale).round() as u32).max(1);
    let h = ((img.height as f64 * scale).round() as u32).max(1);
    if w == img.width && h == img.height {
        return img.clone();
    }
    let mut out = RgbFrame::new(w, h);
    let sx = img.width as f64 / w as f64;
    let sy = img.height as f64 / h as f64;
    for r in 0..h {
        let y0 = (r as f64 * sy).floor() as u32;
        let y1 = (((r + 1) as f64 * sy).ceil() as u32)
            .min(img.height)
            .max(y0 + 1);
        for c in 0..w {
            let x0 = (c as f64 * sx).floor() as u32;
            let x1 = (((c + 1) as f64 * sx).ceil() as u32)
                .min(img.width)
                .max(x0 + 1);
            let mut acc = [0u32; 3];
            for yy in y0..y1 {
                for xx in x0..x1 {
                    let p = img.get(xx, yy);
                    for k in 0..3 {
                        acc[k] += p[k] as u32;
                    }
                }
            }
            let n = (y1 - y0) * (x1 - x0);
            out.put(
                c,
                r,
                [(acc[0] / n) as u8, (acc[1] / n) as u8, (acc[2] / n) as u8],
            );
        }
    }
    out
}

/// Draws a 1-pixel line between two continuous pixel positions.
pub(crate) fn draw_line_px(img: &mut RgbFrame, a: Point, b: Point, colour: [u8; 3]) {
    let n = (geom::dist(a, b).ceil() as usize).max(1);
    for k in 0..=n {
        let t = k as f64 / n as f64;
        let x = a[0] + (b[0] - a[0]) * t;
        let y = a[1] + (b[1] - a[1]) * t;
        if x >= 0.0 && y >= 0.0 && (x as u32) < img.width && (y as u32) < img.height {
            img.put(x as u32, y as u32, colour);
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn homography_maps_corners() {
        let from = [[0.0, 0.0], [10.0, 0.0], [10.0, 10.0], [0.0, 10.0]];
        let to = [[3.0, 1.0], [20.0, 2.0], [18.0, 15.0], [2.0, 12.0]];
        let h = homography(&from, &to).unwrap();
        for i in 0..4 {
            let p = apply_homography(&h, from[i][0], from[i][1]);
            assert!(geom::dist(p, to[i]) < 1e-9);
        }
    }

    #[test]
    fn bilinear_sampling_interpolates_and_blacks_out_outside() {
        let mut img = RgbFrame::new(2, 1);
        img.put(0, 0, [0, 0, 0]);
        img.put(1, 0, [200, 100, 50]);
        let c = sample_rgb(&img, 0.5, 0.0);
        assert!((c[0] - 100.0).abs() < 1e-4 && (c[1] - 50.0).abs() < 1e-4);
        let edge = sample_rgb(&img, 1.5, 0.0);
        assert!((edge[0] - 100.0).abs() < 1e-4);
        assert_eq!(sample_rgb(&img, 5.0, 5.0), [0.0, 0.0, 0.0]);
    }
}
