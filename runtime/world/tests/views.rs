//! Observations: AVDN warp orientation, CityNav views and depth, the landmark map.

use aeronav_world::episode::{generate_split, Split, SplitOptions};
use aeronav_world::landmap::{palette, LandmarkMap, LandmarkMapConfig, TargetVisibility};
use aeronav_world::pose::heading_deg_to_yaw;
use aeronav_world::{AvdnPose, CityNavPose, World, WorldConfig};

/// A pose whose 65×65 view samples exactly the raster pixels (i0.., j0..):
/// side 64 px · 0.5 m and corners on pixel centres.
fn aligned_pose(world: &World, i0: u32, j0: u32, heading: f64) -> AvdnPose {
    let mpp = world.config().metres_per_pixel;
    let side = 64.0 * mpp;
    let x = (i0 as f64 + 0.5) * mpp + side / 2.0;
    let y = world.config().height_m - (j0 as f64 + 0.5) * mpp - side / 2.0;
    AvdnPose::new(x, y, side, heading)
}

#[test]
fn avdn_view_front_left_is_top_left_at_every_heading() {
    let world = World::generate(3, &WorldConfig::default()).unwrap();
    let (i0, j0) = (700, 900);
    for (heading, map) in [
        (
            0.0,
            Box::new(|u: u32, v: u32| (i0 + u, j0 + v)) as Box<dyn Fn(u32, u32) -> (u32, u32)>,
        ),
        (90.0, Box::new(|u: u32, v: u32| (i0 + 64 - v, j0 + u))),
        (180.0, Box::new(|u: u32, v: u32| (i0 + 64 - u, j0 + 64 - v))),
        (270.0, Box::new(|u: u32, v: u32| (i0 + v, j0 + 64 - u))),
    ] {
        let view = world
            .avdn_view(&aligned_pose(&world, i0, j0, heading), 65, 65)
            .unwrap();
        for (u, v) in [(0, 0), (64, 0), (64, 64), (0, 64), (17, 41), (32, 32)] {
            let (c, r) = map(u, v);
            assert_eq!(
                view.get(u, v),
                world.ortho.get(c, r),
                "heading {heading}, pixel ({u}, {v})"
            );
        }
    }
}

#[test]
fn views_outside_the_map_are_black_and_bad_sizes_are_errors() {
    let world = World::generate(3, &WorldConfig::default()).unwrap();
    let v = world
        .avdn_view(&AvdnPose::new(-500.0, -500.0, 100.0, 0.0), 16, 16)
        .unwrap();
    assert!(v.data.iter().all(|&b| b == 0));
    assert!(world
        .avdn_view(&AvdnPose::new(500.0, 500.0, 100.0, 0.0), 1, 16)
        .is_err());
    assert!(world
        .avdn_view(&AvdnPose::new(500.0, 500.0, -1.0, 0.0), 16, 16)
        .is_err());
    assert!(world
        .citynav_view(&CityNavPose::new(500.0, 500.0, -3.0, 0.0), 16, 16)
        .is_err());
    let img: image::RgbImage = v.into();
    assert_eq!(img.dimensions(), (16, 16));
}

#[test]
fn citynav_view_is_the_nadir_square_of_side_twice_the_altitude() {
    let world = World::generate(3, &WorldConfig::default()).unwrap();
    let pose = CityNavPose::new(512.0, 480.0, 60.0, heading_deg_to_yaw(30.0));
    let a = world.citynav_view(&pose, 224, 224).unwrap();
    let b = world
        .avdn_view(&AvdnPose::new(512.0, 480.0, 120.0, 30.0), 224, 224)
        .unwrap();
    assert_eq!(a, b);
    // Depth over open ground is the altitude; over the tallest building it is less.
    let depth = world.citynav_depth(&pose, 64, 64).unwrap();
    assert_eq!(depth.len(), 64 * 64);
    assert!(depth.iter().all(|&d| d <= 60.0 + 1e-4 && d > 0.0));
    let tallest = world
        .layout
        .objects
        .iter()
        .filter(|o| o.category == aeronav_world::layout::ObjectCategory::Building)
        .max_by(|a, b| a.height_m.total_cmp(&b.height_m))
        .unwrap();
    let above = CityNavPose::new(tallest.centroid[0], tallest.centroid[1], 200.0, 0.0);
    let d = world.citynav_depth(&above, 9, 9).unwrap();
    let centre = d[4 * 9 + 4] as f64;
    assert!(
        (centre - (200.0 - tallest.height_m)).abs() < 2.5,
        "depth {centre} over a {} m roof",
        tallest.height_m
    );
}

#[test]
fn landmark_map_shows_landmarks_explored_area_target_and_pose() {
    let eps = generate_split(Split::ValUnseen, 6, &SplitOptions::default()).unwrap();
    let e = eps.iter().find(|e| !e.landmark_ids.is_empty()).unwrap();
    let world = World::generate(e.world_seed().unwrap(), &WorldConfig::default()).unwrap();
    let cn = e.citynav.as_ref().unwrap();
    let mut map = world.landmark_map(e, LandmarkMapConfig::default());
    assert_eq!(map.channels()[2].len(), 240 * 240);
    assert!(map.channels()[2].contains(&1), "landmark polygons drawn");
    assert!(!map.channels()[1].contains(&1), "nothing explored yet");
    map.mark_view(&cn.start.view_corners(cn.ground_level));
    assert!(map.channels()[0].contains(&1) && map.channels()[1].contains(&1));
    // Flying the teacher path to the goal reveals the target.
    for p in &cn.teacher_path {
        map.mark_view(&p.view_corners(cn.ground_level));
    }
    assert!(
        map.channels()[3].contains(&1),
        "target revealed once observed"
    );
    let last = cn.teacher_path.last().unwrap();
    let rgb = map.render_rgb(last.xy(), last.heading_deg(), None);
    assert_eq!((rgb.width, rgb.height), (240, 240));
    let (r, c) = map.to_row_col(last.xy());
    assert_eq!(rgb.get(c as u32, r as u32), palette::AGENT);
    assert!(rgb.data.chunks(3).any(|p| p == palette::ARROW));
    assert!(rgb.data.chunks(3).any(|p| p == palette::LANDMARK));
    // Configurable size and extent; "always" shows the target from the start.
    let small = world.landmark_map(
        e,
        LandmarkMapConfig {
            size_px: 112,
            extent_m: 300.0,
            target_visibility: TargetVisibility::Always,
        },
    );
    assert_eq!(small.channels()[3].len(), 112 * 112);
    assert!(small.channels()[3].contains(&1));
    assert_eq!(small.to_array().len(), 5 * 112 * 112);
}

/// A 24 m square target centred at `p` in an otherwise empty 410 m map (shown from the start).
fn map_with_target_at(p: [f64; 2]) -> LandmarkMap {
    let region = aeronav_world::landmap::MapRegion {
        x_min: 0.0,
        y_max: 410.0,
    };
    let config = LandmarkMapConfig {
        target_visibility: TargetVisibility::Always,
        ..LandmarkMapConfig::default()
    };
    let sq = vec![
        [p[0] - 12.0, p[1] - 12.0],
        [p[0] + 12.0, p[1] - 12.0],
        [p[0] + 12.0, p[1] + 12.0],
        [p[0] - 12.0, p[1] + 12.0],
    ];
    LandmarkMap::new(config, region, &[], Some(&sq), &[])
}

/// The mean (col, row) of the target's pixels in an RGB rendering (the egocentric map's mark at
/// its centre included: it covers a far target whole).
fn target_centroid(rgb: &aeronav_world::RgbFrame) -> (f64, f64) {
    let (mut sc, mut sr, mut n) = (0.0, 0.0, 0.0);
    for r in 0..rgb.height {
        for c in 0..rgb.width {
            if [palette::TARGET, palette::TARGET_CENTRE].contains(&rgb.get(c, r)) {
                (sc, sr, n) = (sc + c as f64, sr + r as f64, n + 1.0);
            }
        }
    }
    assert!(n > 0.0, "target drawn");
    (sc / n, sr / n)
}

#[test]
fn egocentric_landmark_map_puts_the_heading_up_and_the_drone_at_the_centre() {
    let drone = [200.0, 200.0];
    let half = 120.0;
    // Target 100 m east of the drone.
    let map = map_with_target_at([300.0, 200.0]);
    // Heading north (0°): east is to the right, at the row of the centre.
    let (c, r) = target_centroid(&map.render_egocentric(drone, 0.0, None));
    assert!(
        c > half + 20.0 && (r - half).abs() < 4.0,
        "north: ({c}, {r})"
    );
    // Heading east (90°): straight ahead, above the centre.
    let (c, r) = target_centroid(&map.render_egocentric(drone, 90.0, None));
    assert!(
        r < half - 20.0 && (c - half).abs() < 4.0,
        "east: ({c}, {r})"
    );
    // Heading south (180°): east is on the left.
    let (c, _) = target_centroid(&map.render_egocentric(drone, 180.0, None));
    assert!(c < half - 20.0, "south: {c}");
    // Radial scale: 100 m is drawn at (100 / range)^(1/e) of the half-side.
    let (c, _) = target_centroid(&map.render_egocentric(drone, 0.0, None));
    let e = f64::from(aeronav_world::landmap::EGOCENTRIC_EXPONENT);
    let want = half + half * (100.0 / map.egocentric_range_m()).powf(1.0 / e);
    assert!(
        (c - want).abs() < 2.5,
        "100 m drawn at col {c}, expected {want:.1}"
    );
    // The inverse mapping agrees with what is drawn.
    let at = map.egocentric_to_world(drone, 0.0, half - 0.5, want - 0.5);
    assert!(
        (at[0] - 300.0).abs() < 3.0 && (at[1] - 200.0).abs() < 3.0,
        "{at:?}"
    );
    // A point outside the region is background, and the whole region is in view from a corner.
    let corner = map_with_target_at([395.0, 15.0]);
    let rgb = corner.render_egocentric([15.0, 395.0], 0.0, None);
    let (c, r) = target_centroid(&rgb);
    assert!(
        c > half && r > half,
        "south-east corner seen from the north-west: ({c}, {r})"
    );
    assert_eq!(rgb.get(0, 0), palette::BACKGROUND);
}

/// The mean (col, row) of the pixels of `colour`, or None when there are none.
fn centroid_of(rgb: &aeronav_world::RgbFrame, colour: [u8; 3]) -> Option<(f64, f64)> {
    let (mut sc, mut sr, mut n) = (0.0, 0.0, 0.0);
    for r in 0..rgb.height {
        for c in 0..rgb.width {
            if rgb.get(c, r) == colour {
                (sc, sr, n) = (sc + c as f64, sr + r as f64, n + 1.0);
            }
        }
    }
    (n > 0.0).then(|| (sc / n, sr / n))
}

#[test]
fn egocentric_landmark_map_marks_the_centre_of_the_target_seen() {
    let drone = [200.0, 200.0];
    let half = 120.0;
    let map = map_with_target_at([300.0, 200.0]);
    let e = f64::from(aeronav_world::landmap::EGOCENTRIC_EXPONENT);
    let at = half + half * (100.0 / map.egocentric_range_m()).powf(1.0 / e);
    // Heading north, the target 100 m east is marked right of the centre on its row; heading
    // west, behind the drone, below the centre.
    for (heading, want) in [(0.0, (at, half)), (270.0, (half, at))] {
        let (c, r) = centroid_of(
            &map.render_egocentric(drone, heading, None),
            palette::TARGET_CENTRE,
        )
        .expect("marker drawn");
        assert!(
            (c - want.0).abs() < 2.0 && (r - want.1).abs() < 2.0,
            "heading {heading}: ({c}, {r}), expected {want:?}"
        );
    }
    // A target not seen yet is not marked.
    let hidden = LandmarkMap::new(
        LandmarkMapConfig::default(),
        map.region,
        &[],
        Some(&[
            [288.0, 188.0],
            [312.0, 188.0],
            [312.0, 212.0],
            [288.0, 212.0],
        ]),
        &[],
    );
    assert_eq!(
        centroid_of(
            &hidden.render_egocentric(drone, 0.0, None),
            palette::TARGET_CENTRE
        ),
        None
    );
}
