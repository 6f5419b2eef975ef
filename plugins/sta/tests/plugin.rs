//! The sta plugin through its `Plugin` adapter.

use aeronav_plugin_sdk::{Inputs, Outputs, Plugin, PluginError, TensorView};
use aeronav_sta::Sta;
use serde_json::json;

/// 5×5 map, D = 1, cell (r, c) = 10·r + c; grid_from_world: u = x, v = y.
fn map_values() -> Vec<f32> {
    (0..5)
        .flat_map(|r| (0..5).map(move |c| (10 * r + c) as f32))
        .collect()
}
const IDENTITY: [f64; 6] = [1.0, 0.0, 0.0, 0.0, 1.0, 0.0];

fn call(
    sta: &mut Sta,
    view: Option<(&[f32], [usize; 3])>,
    position: Option<[f64; 2]>,
    out: &mut Outputs,
) -> Result<(), PluginError> {
    let map = map_values();
    let mut tensors = vec![
        TensorView::from_slice("map_features", &[5, 5, 1], &map).unwrap(),
        TensorView::from_slice("grid_from_world", &[2, 3], &IDENTITY).unwrap(),
    ];
    if let Some((data, shape)) = view {
        tensors.push(TensorView::from_slice("view_features", &shape, data).unwrap());
    }
    let pos_storage;
    if let Some(p) = position {
        pos_storage = p;
        tensors.push(TensorView::from_slice("position", &[2], &pos_storage).unwrap());
    }
    out.clear();
    sta.process(&Inputs::new(tensors).unwrap(), out)
}

fn shape(out: &Outputs, name: &str) -> Vec<usize> {
    if let Some((s, _)) = out.get::<f32>(name) {
        return s.dims().to_vec();
    }
    out.get::<i64>(name).unwrap().0.dims().to_vec()
}

#[test]
fn crops_tokens_and_indices_by_hand() {
    let mut sta = Sta::create(&json!({"pool_grid": [1, 1]})).unwrap();
    assert_eq!(sta.crop_slots(), 29);
    let mut out = Outputs::new();
    // Step 0 at cell (2, 2), view 2×2×2 with channel means (2.5, 25).
    let v0 = [1.0, 10.0, 2.0, 20.0, 3.0, 30.0, 4.0, 40.0];
    call(&mut sta, Some((&v0, [2, 2, 2])), Some([2.5, 2.5]), &mut out).unwrap();
    assert_eq!(
        shape(&out, "step_tokens"),
        vec![0, 1, 0],
        "no past step yet"
    );
    assert_eq!(shape(&out, "crop_tokens"), vec![0, 29, 1]);
    assert_eq!(shape(&out, "crop_mask"), vec![0, 3, 29]);

    // Step 1 at (0.2, 4.9) → cell (4, 0). Outputs describe step 0 only.
    let v1 = [0.0f32; 8];
    call(&mut sta, Some((&v1, [2, 2, 2])), Some([0.2, 4.9]), &mut out).unwrap();
    assert_eq!(out.get::<f32>("step_tokens").unwrap().1, &[2.5, 25.0]);
    assert_eq!(out.get::<i64>("temporal_index").unwrap().1, &[0]);
    assert_eq!(out.get::<i64>("waypoint_cells").unwrap().1, &[2, 2]);
    let (s, tokens) = out.get::<f32>("crop_tokens").unwrap();
    assert_eq!(s.dims(), &[1, 29, 1], "one shared crop per step");
    // Slots in distance order around (2, 2): (2,2) (1,2) (2,1) (2,3) (3,2) are radius 1.
    assert_eq!(&tokens[..5], &[22.0, 12.0, 21.0, 23.0, 32.0]);
    let (ms, mask) = out.get::<f32>("crop_mask").unwrap();
    assert_eq!(ms.dims(), &[1, 3, 29]);
    let valid: Vec<f32> = mask.chunks(29).map(|m| m.iter().sum()).collect();
    // Radius 2: 13 cells, all inside; radius 3: 29 cells, the 4 at distance 3 fall outside.
    assert_eq!(valid, vec![5.0, 13.0, 25.0]);
    assert!(mask[..5].iter().all(|&m| m == 1.0) && mask[5..29].iter().all(|&m| m == 0.0));
    assert!(
        mask[2 * 29 + 25..3 * 29].iter().all(|&m| m == 0.0),
        "distance-3 slots are last"
    );
    let (_, cells) = out.get::<i64>("crop_cells").unwrap();
    assert_eq!(&cells[..10], &[2, 2, 1, 2, 2, 1, 2, 3, 3, 2]);
    assert_eq!(
        &cells[2 * 25..2 * 25 + 2],
        &[-1, -1],
        "(−1, 2) is outside the grid"
    );
    let (os, offsets) = out.get::<i64>("crop_offsets").unwrap();
    assert_eq!(os.dims(), &[29, 2]);
    assert_eq!(&offsets[..4], &[0, 0, -1, 0]);

    // Step 2: outputs now cover steps 0 and 1; step 1 sits in the corner (4, 0).
    call(&mut sta, Some((&v1, [2, 2, 2])), Some([4.0, 0.0]), &mut out).unwrap();
    assert_eq!(out.get::<i64>("temporal_index").unwrap().1, &[0, 1]);
    assert_eq!(out.get::<i64>("waypoint_cells").unwrap().1, &[2, 2, 4, 0]);
    let (_, mask) = out.get::<f32>("crop_mask").unwrap();
    let step1_r1: f32 = mask[3 * 29..3 * 29 + 29].iter().sum();
    assert_eq!(step1_r1, 3.0, "(4,0), (3,0), (4,1) are inside");
    let (_, tokens) = out.get::<f32>("crop_tokens").unwrap();
    assert_eq!(&tokens[29..29 + 5], &[40.0, 30.0, 0.0, 41.0, 0.0]);
}

#[test]
fn a_query_without_a_new_step_does_not_grow_the_history() {
    let mut sta = Sta::create(&serde_json::Value::Null).unwrap();
    let mut out = Outputs::new();
    let v = [1.0f32; 4];
    call(&mut sta, Some((&v, [2, 2, 1])), Some([1.0, 1.0]), &mut out).unwrap();
    call(&mut sta, None, None, &mut out).unwrap();
    assert_eq!(
        shape(&out, "step_tokens"),
        vec![1, 4, 1],
        "N_τ = 2×2 by default"
    );
    call(&mut sta, None, None, &mut out).unwrap();
    assert_eq!(sta.history_len(), 1);
}

#[test]
fn overflow_sliding_and_reset() {
    let v = [1.0f32; 4];
    for (mode, expected) in [
        ("sliding", vec![vec![0], vec![0, 1], vec![1, 2], vec![2, 3]]),
        ("reset", vec![vec![0], vec![0, 1], vec![2], vec![2, 3]]),
    ] {
        let mut sta = Sta::create(
            &json!({"max_history": 2, "history_overflow": mode, "include_current": true}),
        )
        .unwrap();
        let mut out = Outputs::new();
        for (step, want) in expected.iter().enumerate() {
            call(
                &mut sta,
                Some((&v, [2, 2, 1])),
                Some([step as f64, 0.0]),
                &mut out,
            )
            .unwrap();
            assert_eq!(
                out.get::<i64>("temporal_index").unwrap().1,
                &want[..],
                "{mode} step {step}"
            );
        }
        sta.reset();
        call(&mut sta, Some((&v, [2, 2, 1])), Some([0.0, 0.0]), &mut out).unwrap();
        assert_eq!(
            out.get::<i64>("temporal_index").unwrap().1,
            &[0],
            "{mode}: reset restarts indices"
        );
    }
}

#[test]
fn errors_name_the_tensor_or_field() {
    let mut sta = Sta::create(&json!({})).unwrap();
    let mut out = Outputs::new();
    let err = call(&mut sta, None, Some([0.0, 0.0]), &mut out).unwrap_err();
    assert!(
        err.to_string()
            .starts_with("input tensor `view_features`: missing"),
        "{err}"
    );
    let v1 = [0.0f32; 4];
    let v2 = [0.0f32; 8];
    call(&mut sta, Some((&v1, [2, 2, 1])), Some([0.0, 0.0]), &mut out).unwrap();
    let err = call(&mut sta, Some((&v2, [2, 2, 2])), Some([0.0, 0.0]), &mut out).unwrap_err();
    assert_eq!(
        err.to_string(),
        "input tensor `view_features`: feature dimension 2 differs from the 1 of earlier steps in this episode"
    );
    let err = call(
        &mut sta,
        Some((&v1, [2, 2, 1])),
        Some([f64::INFINITY, 0.0]),
        &mut out,
    )
    .unwrap_err();
    assert!(
        err.to_string().contains("`position`: element 0 is inf"),
        "{err}"
    );

    for (cfg, expected) in [
        (
            json!({"radii": [1, -2]}),
            "field `radii[1]`: must be within 0..=16 cells, found -2",
        ),
        (
            json!({"radii": []}),
            "field `radii`: expected 1 to 8 radii, found 0",
        ),
        (
            json!({"pool_grid": [2]}),
            "field `pool_grid`: expected [rows, cols]",
        ),
        (
            json!({"history_overflow": "fifo"}),
            "field `history_overflow`: expected one of",
        ),
        (
            json!({"max_history": 0}),
            "field `max_history`: must be in 1..=4096, found 0",
        ),
    ] {
        let err = Sta::create(&cfg).err().unwrap().to_string();
        assert!(err.contains(expected), "{cfg}: {err}");
    }
}
