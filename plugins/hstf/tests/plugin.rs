//! The hstf plugin through its `Plugin` adapter (the same code path the C ABI shims call).

use aeronav_hstf::affine::Affine;
use aeronav_hstf::Hstf;
use aeronav_plugin_sdk::{Inputs, Outputs, Plugin, TensorView};
use serde_json::json;

fn coded_view(tag: u8) -> Vec<u8> {
    let mut v = Vec::new();
    for r in 0..4u8 {
        for c in 0..4u8 {
            v.extend_from_slice(&[r, c, tag]);
        }
    }
    v
}

fn step(p: &mut Hstf, view: &[u8], w: usize, h: usize, pose: [f64; 4], out: &mut Outputs) {
    try_step(p, view, w, h, pose, out).unwrap();
}

fn try_step(
    p: &mut Hstf,
    view: &[u8],
    w: usize,
    h: usize,
    pose: [f64; 4],
    out: &mut Outputs,
) -> Result<(), aeronav_plugin_sdk::PluginError> {
    let inputs = Inputs::new(vec![
        TensorView::from_slice("view", &[h, w, 3], view).unwrap(),
        TensorView::from_slice("pose", &[4], &pose).unwrap(),
    ])
    .unwrap();
    out.clear();
    p.process(&inputs, out)
}

fn affine(out: &Outputs, name: &str) -> Affine {
    let (shape, v) = out.get::<f64>(name).unwrap();
    assert_eq!(shape.dims(), &[2, 3]);
    Affine::from_row_major(v.try_into().unwrap())
}

fn close(a: [f64; 6], b: [f64; 6]) -> bool {
    a.iter().zip(b).all(|(x, y)| (x - y).abs() < 1e-12)
}

fn small_config() -> serde_json::Value {
    json!({
        "meters_per_pixel": 1.0,
        "max_extent_m": 16,
        "tile_size": 8,
        "max_tiles": 4,
        "feature_cells_per_tile": 2,
        "paste_filter": "nearest",
        "resize_filter": "nearest"
    })
}

/// The two views of the map unit test, now through the adapter: R_t is 5 × 7 px
/// (rows 6..=10, cols 6..=12 of the canvas), world → R_t is u = x + 2, v = 2 − y.
/// 7 × 5 fits every grid of 8 px tiles without loss, so the least wasted grid, 1 × 1, wins.
/// resize_and_pad(7, 5 → 8, 8): 8·5 < 8·7, so new size 8 × ceil(40 / 7) = 8 × 6 at offset (0, 1);
/// mosaic_from_world: u = (x + 2)·8/7, v = (2 − y)·6/5 + 1; grid = mosaic · 2/8.
#[test]
fn two_views_outputs() {
    let mut p = Hstf::create(&small_config()).unwrap();
    let mut out = Outputs::new();
    step(&mut p, &coded_view(1), 4, 4, [0.0, 0.0, 4.0, 0.0], &mut out);
    step(
        &mut p,
        &coded_view(2),
        4,
        4,
        [3.0, -1.0, 4.0, 90.0],
        &mut out,
    );

    let (shape, region) = out.get::<u8>("region").unwrap();
    assert_eq!(shape.dims(), &[5, 7, 3]);
    let px = |r: usize, c: usize| &region[3 * (7 * r + c)..3 * (7 * r + c) + 3];
    assert_eq!(px(0, 0), &[0, 0, 1], "view 1 pixel (0, 0) at canvas (6, 6)");
    assert_eq!(
        px(1, 6),
        &[0, 0, 2],
        "view 2 pixel (0, 0) at canvas (7, 12)"
    );
    assert_eq!(px(4, 0), &[0, 0, 0], "unexplored, zero padded");
    let (_, mask) = out.get::<u8>("region_mask").unwrap();
    assert_eq!(mask.iter().map(|&m| m as usize).sum::<usize>(), 29);

    assert!(close(
        affine(&out, "region_from_world").to_row_major(),
        [1.0, 0.0, 2.0, 0.0, -1.0, 2.0]
    ));
    let m = 8.0 / 7.0;
    let s = 6.0 / 5.0;
    let expected_mosaic = [m, 0.0, 2.0 * m, 0.0, -s, 2.0 * s + 1.0];
    assert!(close(
        affine(&out, "mosaic_from_world").to_row_major(),
        expected_mosaic
    ));
    let q = 0.25;
    assert!(close(
        affine(&out, "grid_from_world").to_row_major(),
        expected_mosaic.map(|v| v * q)
    ));
    assert!(close(
        affine(&out, "global_from_world").to_row_major(),
        expected_mosaic
    ));

    assert_eq!(out.get::<i64>("tile_grid").unwrap().1, &[1, 1]);
    let (tshape, tiles) = out.get::<u8>("tiles").unwrap();
    assert_eq!(tshape.dims(), &[1, 8, 8, 3]);
    assert!(tiles[..8 * 3].iter().all(|&b| b == 0), "row 0 is padding");
    // Tile pixel (1, 0): centre (0.5, 1.5) → R_t (0.4375, 0.4167) → R_t (0, 0).
    assert_eq!(&tiles[8 * 3..8 * 3 + 3], &[0, 0, 1]);
    // Tile pixel (2, 7): centre (7.5, 2.5) → R_t (6.5625, 1.25) → R_t (1, 6).
    assert_eq!(&tiles[3 * (2 * 8 + 7)..3 * (2 * 8 + 7) + 3], &[0, 0, 2]);
    assert_eq!(out.get::<u8>("global_view").unwrap().1, tiles);

    assert_eq!(
        out.get::<f64>("region_bounds").unwrap().1,
        &[-2.0, -3.0, 5.0, 2.0]
    );
    assert_eq!(out.get::<i64>("painted_pixels").unwrap().1, &[16]);
    assert_eq!(out.get::<i64>("clipped_pixels").unwrap().1, &[0]);
    assert_eq!(out.get::<i64>("explored_pixels").unwrap().1, &[29]);

    // Every waypoint projects inside the feature grid (rows·cells × cols·cells = 2 × 2).
    let g = affine(&out, "grid_from_world");
    for (x, y) in [(0.0, 0.0), (3.0, -1.0)] {
        let (u, v) = g.apply(x, y);
        assert!(
            (0.0..2.0).contains(&u) && (0.0..2.0).contains(&v),
            "({u}, {v})"
        );
    }
}

#[test]
fn wide_region_uses_two_tiles_and_stretch_global_view() {
    let cfg = json!({
        "meters_per_pixel": 1.0, "max_extent_m": 64, "tile_size": 8, "grids": [[1, 1], [1, 2]],
        "feature_cells_per_tile": 4, "global_view": "stretch", "emit_region": false,
        "paste_filter": "nearest", "resize_filter": "nearest"
    });
    let mut p = Hstf::create(&cfg).unwrap();
    let mut out = Outputs::new();
    let view = vec![50u8; 8 * 8 * 3];
    // Two 8 m views side by side: R_t is 8 rows × 16 cols, exactly a 1×2 mosaic of 8 px tiles.
    step(&mut p, &view, 8, 8, [0.0, 0.0, 8.0, 0.0], &mut out);
    step(&mut p, &view, 8, 8, [8.0, 0.0, 8.0, 0.0], &mut out);
    assert!(out.get::<u8>("region").is_none(), "emit_region = false");
    assert_eq!(out.get::<i64>("tile_grid").unwrap().1, &[1, 2]);
    let (shape, tiles) = out.get::<u8>("tiles").unwrap();
    assert_eq!(shape.dims(), &[2, 8, 8, 3]);
    assert!(tiles.iter().all(|&b| b == 50), "fully explored, no padding");
    // Mosaic = R_t pixel for pixel; grid = mosaic / 2; global view stretched 16×8 → 8×8.
    let r = affine(&out, "region_from_world").to_row_major();
    assert!(close(affine(&out, "mosaic_from_world").to_row_major(), r));
    assert!(close(
        affine(&out, "grid_from_world").to_row_major(),
        r.map(|v| v / 2.0)
    ));
    let gv = affine(&out, "global_from_world").to_row_major();
    assert!(close(gv, [r[0] * 0.5, 0.0, r[2] * 0.5, 0.0, r[4], r[5]]));
}

#[test]
fn altitude_poses_and_reset() {
    let cfg = json!({
        "meters_per_pixel": 0.5, "max_extent_m": 32, "pose_size": "altitude",
        "side_per_altitude": 2.0, "ground_z_m": 10.0, "tile_size": 4, "max_tiles": 1,
        "feature_cells_per_tile": 1, "paste_filter": "nearest"
    });
    let mut p = Hstf::create(&cfg).unwrap();
    let mut out = Outputs::new();
    let view = vec![1u8; 4 * 4 * 3];
    // z = 12 → side 2·(12 − 10) = 4 m = 8 canvas px.
    step(&mut p, &view, 4, 4, [0.0, 0.0, 12.0, 0.0], &mut out);
    assert_eq!(out.get::<u8>("region").unwrap().0.dims(), &[8, 8, 3]);
    let err = try_step(&mut p, &view, 4, 4, [0.0, 0.0, 9.0, 0.0], &mut out).unwrap_err();
    assert!(
        err.to_string()
            .contains("altitude 9 m gives a view side of -2 m"),
        "{err}"
    );
    p.reset();
    step(&mut p, &view, 4, 4, [5.0, 5.0, 11.0, 0.0], &mut out);
    assert_eq!(out.get::<u8>("region").unwrap().0.dims(), &[4, 4, 3]);
    assert_eq!(out.get::<i64>("explored_pixels").unwrap().1, &[16]);
}

#[test]
fn bad_inputs_name_the_tensor() {
    let mut p = Hstf::create(&small_config()).unwrap();
    let mut out = Outputs::new();
    let view = vec![0u8; 4 * 4 * 3];
    let err = try_step(&mut p, &view, 4, 4, [0.0, f64::NAN, 4.0, 0.0], &mut out).unwrap_err();
    assert_eq!(
        err.to_string(),
        "input tensor `pose`: element 1 is NaN, a finite number is required"
    );
    let err = try_step(&mut p, &view, 4, 4, [0.0, 0.0, -4.0, 0.0], &mut out).unwrap_err();
    assert!(
        err.to_string()
            .starts_with("input tensor `pose`: the view side must be"),
        "{err}"
    );

    let pose = [0.0f64; 4];
    let four_channels = vec![0u8; 64];
    let inputs = Inputs::new(vec![
        TensorView::from_slice("view", &[4, 4, 4], &four_channels).unwrap(),
        TensorView::from_slice("pose", &[4], &pose).unwrap(),
    ])
    .unwrap();
    let err = p.process(&inputs, &mut out).unwrap_err();
    assert_eq!(
        err.to_string(),
        "input tensor `view`: expected u8 [?, ?, 3], found u8 [4, 4, 4]"
    );
    let inputs = Inputs::new(vec![TensorView::from_slice("veiw", &[1], &[0u8]).unwrap()]).unwrap();
    let err = p.process(&inputs, &mut out).unwrap_err();
    assert!(
        err.to_string()
            .starts_with("input tensor `veiw`: not an input"),
        "{err}"
    );
}

#[test]
fn invalid_configuration_names_the_field() {
    let cases = [
        (
            json!({"meters_per_pixel": 0}),
            "field `meters_per_pixel`: must be > 0, found 0",
        ),
        (
            json!({"max_extent_m": 100000}),
            "field `max_extent_m`: 100000 m at 1 m/px needs a 100000 px canvas",
        ),
        (
            json!({"origin": [1]}),
            "field `origin`: expected [x_min, y_max] (2 numbers)",
        ),
        (
            json!({"grids": [[0, 2]]}),
            "field `grids[0]`: expected [rows, cols]",
        ),
        (
            json!({"global_view": "crop"}),
            "field `global_view`: expected one of \"pad\", \"stretch\"",
        ),
        (json!({"tile": 224}), "field `tile`: unknown field"),
    ];
    for (cfg, expected) in cases {
        let err = Hstf::create(&cfg).err().unwrap().to_string();
        assert!(err.contains(expected), "{cfg}: {err}");
    }
}

/// A view whose pixels vary with `seed`, so that every paste changes what it covers.
fn varied_view(w: usize, h: usize, seed: u32) -> Vec<u8> {
    (0..w * h * 3)
        .map(|i| {
            ((i as u32)
                .wrapping_mul(2_654_435_761)
                .wrapping_add(seed * 97)
                >> 13) as u8
        })
        .collect()
}

/// Steps whose region, grid and fits stay the same re-render only the pixels that read the new
/// view's footprint; what they output must equal a full rendering, which an instance given a new
/// `Outputs` every step does. The sequence grows the region, flies inside it, fails a step, and
/// starts a new episode.
#[test]
fn partial_rendering_equals_full_rendering() {
    let cfg = json!({
        "meters_per_pixel": 1.0, "max_extent_m": 160, "tile_size": 24, "max_tiles": 4,
        "feature_cells_per_tile": 3, "emit_region": false
    });
    let mut partial = Hstf::create(&cfg).unwrap();
    let mut full = Hstf::create(&cfg).unwrap();
    let mut out = Outputs::new();
    // (x, y, side, heading): a wide first view, then views inside it; two grow the region.
    let poses: Vec<[f64; 4]> = vec![
        [0.0, 0.0, 70.0, 0.0],
        [5.0, 3.0, 12.0, 30.0],
        [-10.0, 8.0, 15.0, 200.0],
        [12.5, -7.25, 9.0, 91.0],
        [40.0, 0.0, 20.0, 45.0],
        [38.0, 2.0, 10.0, 10.0],
        [0.0, -20.0, 14.0, 300.0],
        [-25.0, 20.0, 8.0, 0.0],
    ];
    let run = |partial: &mut Hstf, full: &mut Hstf, out: &mut Outputs, k: usize, pose: [f64; 4]| {
        let view = varied_view(32, 24, k as u32);
        step(partial, &view, 32, 24, pose, out);
        let mut fresh = Outputs::new();
        step(full, &view, 32, 24, pose, &mut fresh);
        for name in ["tiles", "global_view"] {
            assert_eq!(
                out.get::<u8>(name).unwrap(),
                fresh.get::<u8>(name).unwrap(),
                "step {k}: output `{name}`"
            );
        }
    };
    for (k, &pose) in poses.iter().enumerate() {
        run(&mut partial, &mut full, &mut out, k, pose);
    }
    // The drone holds its position: the last view again (which changes no canvas pixel, so
    // nothing is rendered), then other pixels from the same pose.
    let last = poses.len() - 1;
    run(&mut partial, &mut full, &mut out, last, poses[last]);
    run(&mut partial, &mut full, &mut out, 40, poses[last]);
    let before_error = partial.partial_renders();
    assert!(before_error >= 5, "{before_error} partial renders");
    // A failed step leaves the buffers as they were; the next renders in full again.
    let view = varied_view(32, 24, 99);
    assert!(try_step(&mut partial, &view, 32, 24, [0.0, 0.0, -1.0, 0.0], &mut out).is_err());
    run(&mut partial, &mut full, &mut out, 20, [3.0, 3.0, 10.0, 5.0]);
    assert_eq!(partial.partial_renders(), before_error);
    run(
        &mut partial,
        &mut full,
        &mut out,
        21,
        [4.0, 2.0, 10.0, 80.0],
    );
    assert_eq!(partial.partial_renders(), before_error + 1);
    // A new episode with the same first pose: the region and fits repeat, the pixels do not.
    partial.reset();
    full.reset();
    for (k, &pose) in poses.iter().enumerate().take(3) {
        run(&mut partial, &mut full, &mut out, 30 + k, pose);
    }
    assert_eq!(partial.partial_renders(), before_error + 3);
}
