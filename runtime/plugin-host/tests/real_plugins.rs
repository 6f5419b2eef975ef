//! The four real plugins, loaded from their built shared libraries through the C ABI.

mod common;

use aeronav_plugin_host::{
    Dim, PluginError, PluginKind, PluginSearchPath, PluginSpec, Status, TensorRef,
};
use serde_json::json;

fn search_path_with_all() -> (tempfile::TempDir, PluginSearchPath) {
    let dir = common::dir_with(&common::all_plugins());
    let sp = PluginSearchPath::from_dirs([dir.path().to_path_buf()]);
    (dir, sp)
}

fn spec(kind: PluginKind, id: &str, config: serde_json::Value) -> PluginSpec {
    PluginSpec {
        config,
        ..PluginSpec::new(kind, id)
    }
}

#[test]
fn discovery_lists_the_four_plugins_with_kinds_versions_and_hashes() {
    let (dir, sp) = search_path_with_all();
    let found = sp.discover();
    assert!(found.rejected.is_empty(), "{:?}", found.rejected);
    let mut listed: Vec<(PluginKind, String)> = found
        .plugins
        .iter()
        .map(|p| (p.kind, p.id.clone()))
        .collect();
    listed.sort();
    assert_eq!(
        listed,
        vec![
            (PluginKind::MapBuilder, "aeronav.hstf".to_string()),
            (PluginKind::HistoryCropper, "aeronav.sta".to_string()),
            (PluginKind::Decision, "aeronav.pnaq".to_string()),
            (
                PluginKind::ActionGrouping,
                "aeronav.action_grouping".to_string()
            ),
        ]
    );
    for p in &found.plugins {
        assert_eq!(p.abi_version, 1);
        assert_eq!(p.struct_size, aeronav_plugin_abi::DESCRIPTOR_V1_SIZE);
        assert_eq!(p.version, env!("CARGO_PKG_VERSION"));
        assert_eq!(p.path.parent().unwrap(), dir.path());
        assert_eq!(p.sha256, common::sha256_of(&p.path));
    }
    assert_eq!(found.searched, vec![dir.path().to_path_buf()]);
}

/// The hand-computed two-view case of the hstf tests, through the real library.
#[test]
fn hstf_through_the_abi() {
    let (_dir, sp) = search_path_with_all();
    let cfg = json!({"max_extent_m": 16, "tile_size": 8, "feature_cells_per_tile": 2,
                     "paste_filter": "nearest", "resize_filter": "nearest"});
    let mut hstf = sp
        .load(&spec(PluginKind::MapBuilder, "aeronav.hstf", cfg))
        .unwrap();
    assert_eq!(hstf.info().kind, PluginKind::MapBuilder);
    let view: Vec<u8> = (0..16u8).flat_map(|i| [i / 4, i % 4, 1]).collect();
    for pose in [[0.0, 0.0, 4.0, 0.0], [3.0, -1.0, 4.0, 90.0]] {
        let inputs = [
            TensorRef::new("view", &[4, 4, 3], &view).unwrap(),
            TensorRef::new("pose", &[4], &pose).unwrap(),
        ];
        let out = hstf.process(&inputs).unwrap();
        if pose[3] == 90.0 {
            assert_eq!(
                out.tensor::<f64>("region_from_world", &[Dim::Exact(2), Dim::Exact(3)])
                    .unwrap(),
                &[1.0, 0.0, 2.0, 0.0, -1.0, 2.0]
            );
            assert_eq!(out.array::<u8>("region").unwrap().0.dims(), &[5, 7, 3]);
            assert_eq!(out.scalar::<i64>("explored_pixels").unwrap(), 29);
            assert_eq!(
                out.tensor::<i64>("tile_grid", &[Dim::Exact(2)]).unwrap(),
                &[1, 1]
            );
        }
    }
    // A new episode starts from an empty map.
    hstf.reset().unwrap();
    let pose = [100.0, 100.0, 4.0, 0.0];
    let inputs = [
        TensorRef::new("view", &[4, 4, 3], &view).unwrap(),
        TensorRef::new("pose", &[4], &pose).unwrap(),
    ];
    let out = hstf.process(&inputs).unwrap();
    assert_eq!(out.scalar::<i64>("explored_pixels").unwrap(), 16);
    let owned = out.to_owned();
    let bounds = owned.iter().find(|t| t.name == "region_bounds").unwrap();
    assert_eq!(
        bounds.as_slice::<f64>().unwrap(),
        &[98.0, 98.0, 102.0, 102.0]
    );
}

#[test]
fn sta_through_the_abi() {
    let (_dir, sp) = search_path_with_all();
    let mut sta = sp
        .load(&spec(
            PluginKind::HistoryCropper,
            "aeronav.sta",
            json!({"pool_grid": [1, 1]}),
        ))
        .unwrap();
    let map: Vec<f32> = (0..25).map(|i| (10 * (i / 5) + i % 5) as f32).collect();
    let g = [1.0, 0.0, 0.0, 0.0, 1.0, 0.0];
    let view = [1.0f32, 2.0, 3.0, 4.0];
    for (step, pos) in [[2.5, 2.5], [0.5, 0.5]].iter().enumerate() {
        let inputs = [
            TensorRef::new("map_features", &[5, 5, 1], &map).unwrap(),
            TensorRef::new("grid_from_world", &[2, 3], &g).unwrap(),
            TensorRef::new("view_features", &[2, 2, 1], &view).unwrap(),
            TensorRef::new("position", &[2], pos).unwrap(),
        ];
        let out = sta.process(&inputs).unwrap();
        let (shape, tokens) = out.array::<f32>("crop_tokens").unwrap();
        assert_eq!(shape.dims(), &[step, 29, 1]);
        assert_eq!(
            out.array::<f32>("crop_mask").unwrap().0.dims(),
            &[step, 3, 29]
        );
        if step == 1 {
            assert_eq!(&tokens[..5], &[22.0, 12.0, 21.0, 23.0, 32.0]);
            assert_eq!(
                out.tensor::<f32>(
                    "step_tokens",
                    &[Dim::Exact(1), Dim::Exact(1), Dim::Exact(1)]
                )
                .unwrap(),
                &[2.5]
            );
            assert_eq!(
                out.tensor::<i64>("temporal_index", &[Dim::Exact(1)])
                    .unwrap(),
                &[0]
            );
        }
    }
}

#[test]
fn pnaq_through_the_abi() {
    let (_dir, sp) = search_path_with_all();
    let mut pnaq = sp
        .load(&spec(
            PluginKind::Decision,
            "aeronav.pnaq",
            json!({"heads": "probabilities"}),
        ))
        .unwrap();
    let pose = [0.0, 0.0, 50.0, 0.0];
    let decide = |pnaq: &mut aeronav_plugin_host::PluginInstance, progress: f32| -> i64 {
        let (h, v, s, p) = ([3.0f32, 4.0], 0.0f32, 0.1f32, progress);
        let inputs = [
            TensorRef::new("pose", &[4], &pose).unwrap(),
            TensorRef::new("horizontal", &[2], &h).unwrap(),
            TensorRef::scalar("vertical", &v).unwrap(),
            TensorRef::scalar("stop_logit", &s).unwrap(),
            TensorRef::scalar("progress_logit", &p).unwrap(),
        ];
        let out = pnaq.process(&inputs).unwrap();
        out.scalar::<i64>("decision").unwrap()
    };
    assert_eq!(decide(&mut pnaq, 0.5), 0);
    assert_eq!(decide(&mut pnaq, 0.25), 1, "progress dropped by 0.25: ASK");
    assert_eq!(
        decide(&mut pnaq, 0.25),
        0,
        "the same step decides again and moves"
    );

    let op = "progress_label";
    let positions = [0.0, 0.0, 10.0, 0.0];
    let goal = [10.0, 0.0];
    let inputs = [
        TensorRef::text("op", op).unwrap(),
        TensorRef::new("positions", &[2, 2], &positions).unwrap(),
        TensorRef::new("goal", &[2], &goal).unwrap(),
    ];
    let out = pnaq.process(&inputs).unwrap();
    assert_eq!(
        out.tensor::<f64>("progress", &[Dim::Exact(2)]).unwrap(),
        &[0.0, 1.0]
    );
}

#[test]
fn action_grouping_through_the_abi() {
    let (_dir, sp) = search_path_with_all();
    let mut ag = sp
        .load(&spec(
            PluginKind::ActionGrouping,
            "aeronav.action_grouping",
            json!(null),
        ))
        .unwrap();
    let inputs = [TensorRef::text("op", "vocabulary").unwrap()];
    let out = ag.process(&inputs).unwrap();
    assert_eq!(
        out.text("token_text").unwrap(),
        "[Stop]\n[Forward]\n[Right]\n[Left]\n[Up]\n[Down]\n[Up x4]\n[Down x4]\n[Forward x2]"
    );
    assert_eq!(out.scalar::<i64>("history_size").unwrap(), 16);
    let inputs = [TensorRef::text("text", "[Forward x2]").unwrap()];
    let out = ag.process(&inputs).unwrap();
    assert_eq!(
        out.tensor::<i64>("primitives", &[Dim::Any]).unwrap(),
        &[1, 1]
    );
    assert_eq!(out.scalar::<i64>("history_len").unwrap(), 1);
    // A wrong dtype asked of an output is a precise host-side error.
    let err = out.tensor::<f32>("primitives", &[Dim::Any]).unwrap_err();
    assert_eq!(
        err.to_string(),
        "action_grouping plugin `aeronav.action_grouping`: output `primitives`: expected f32 [?], found i64 [2]"
    );
    let err = out.view("primitive").unwrap_err().to_string();
    assert!(
        err.contains("output `primitive`: missing; the plugin returned: tokens, primitives"),
        "{err}"
    );
}

#[test]
fn errors_from_the_plugin_name_the_field_or_tensor_and_the_plugin() {
    let (dir, sp) = search_path_with_all();
    let err = sp
        .load(&spec(
            PluginKind::MapBuilder,
            "aeronav.hstf",
            json!({"meters_per_pixel": -1}),
        ))
        .err()
        .unwrap();
    assert_eq!(
        err.status().and_then(|s| s.known()),
        Some(Status::InvalidConfig)
    );
    let path = dir.path().join("libaeronav_hstf.so");
    assert_eq!(
        err.to_string(),
        format!(
            "map_builder plugin `aeronav.hstf` ({}): create failed with AERONAV_PLUGIN_ERR_INVALID_CONFIG (invalid configuration): invalid configuration: field `meters_per_pixel`: must be > 0, found -1",
            path.display()
        )
    );

    let mut hstf = sp
        .load(&spec(PluginKind::MapBuilder, "aeronav.hstf", json!({})))
        .unwrap();
    let pose = [0.0f32; 4];
    let view = [0u8; 12];
    let inputs = [
        TensorRef::new("view", &[2, 2, 3], &view).unwrap(),
        TensorRef::new("pose", &[4], &pose).unwrap(),
    ];
    let err = hstf.process(&inputs).err().unwrap();
    assert!(matches!(
        &err,
        PluginError::Call {
            call: "process",
            ..
        }
    ));
    assert!(
        err.to_string().ends_with(
            "process failed with AERONAV_PLUGIN_ERR_INVALID_INPUT (invalid input): input tensor `pose`: expected f64 [4] (extra extents of 1 allowed), found f32 [4]"
        ),
        "{err}"
    );
    // The instance is still usable after an input error.
    let pose = [0.0f64, 0.0, 4.0, 0.0];
    let inputs = [
        TensorRef::new("view", &[2, 2, 3], &view).unwrap(),
        TensorRef::new("pose", &[4], &pose).unwrap(),
    ];
    assert!(hstf.process(&inputs).is_ok());

    // Host-side input construction errors never reach the plugin.
    let err = TensorRef::new("x", &[3], &[1.0f32, 2.0]).unwrap_err();
    assert_eq!(
        err.to_string(),
        "input tensor `x`: byte_len is 8 but a f32 tensor of shape [3] needs 12 bytes"
    );
}

#[test]
fn one_library_many_instances_on_many_threads() {
    let (_dir, sp) = search_path_with_all();
    let lib = sp
        .open(&PluginSpec::new(
            PluginKind::ActionGrouping,
            "aeronav.action_grouping",
        ))
        .unwrap();
    let handles: Vec<_> = (0..4)
        .map(|k| {
            let mut inst = lib.instantiate(&json!({"history_size": 2})).unwrap();
            std::thread::spawn(move || {
                let mut lens = Vec::new();
                for _ in 0..=k {
                    let inputs = [TensorRef::text("text", "[Left]").unwrap()];
                    lens.push(
                        inst.process(&inputs)
                            .unwrap()
                            .scalar::<i64>("history_len")
                            .unwrap(),
                    );
                }
                lens
            })
        })
        .collect();
    let results: Vec<Vec<i64>> = handles.into_iter().map(|h| h.join().unwrap()).collect();
    assert_eq!(
        results,
        vec![vec![1], vec![1, 2], vec![1, 2, 1], vec![1, 2, 1, 2]]
    );
}

#[test]
fn a_correct_sha256_pin_loads() {
    let (dir, sp) = search_path_with_all();
    let path = dir.path().join("libaeronav_pnaq.so");
    let mut s = PluginSpec::new(PluginKind::Decision, "aeronav.pnaq");
    s.sha256 = Some(common::sha256_of(&path).to_uppercase());
    let inst = sp.load(&s).unwrap();
    assert_eq!(inst.info().path, path);
    s.library = Some("libaeronav_pnaq.so".into());
    assert!(sp.load(&s).is_ok());
}

#[test]
fn the_first_directory_wins() {
    let first = common::dir_with(&[common::plugin("sta")]);
    let second = common::dir_with(&[common::plugin("sta")]);
    let sp = PluginSearchPath::from_dirs([first.path().to_path_buf(), second.path().to_path_buf()]);
    let inst = sp
        .load(&PluginSpec::new(PluginKind::HistoryCropper, "aeronav.sta"))
        .unwrap();
    assert_eq!(inst.info().path.parent().unwrap(), first.path());
    assert_eq!(sp.discover().plugins.len(), 2, "both are listed, in order");
}

#[test]
fn four_pinned_plugins_load_one_after_another_each_its_own_library() {
    // A pinned library is loaded through its open file descriptor (/proc/self/fd/N); the dynamic
    // loader matches already-loaded libraries by that name, so a reused descriptor number must
    // not hand back the previous plugin.
    let (dir, sp) = search_path_with_all();
    let wanted = [
        (PluginKind::MapBuilder, "aeronav.hstf", "libaeronav_hstf.so"),
        (
            PluginKind::HistoryCropper,
            "aeronav.sta",
            "libaeronav_sta.so",
        ),
        (PluginKind::Decision, "aeronav.pnaq", "libaeronav_pnaq.so"),
        (
            PluginKind::ActionGrouping,
            "aeronav.action_grouping",
            "libaeronav_action_grouping.so",
        ),
    ];
    let mut loaded = Vec::new();
    for (kind, id, file) in wanted {
        let spec = PluginSpec {
            sha256: Some(common::sha256_of(&dir.path().join(file))),
            ..PluginSpec::new(kind, id)
        };
        let lib = sp
            .open(&spec)
            .unwrap_or_else(|e| panic!("{id} pinned: {e}"));
        assert_eq!((lib.info().kind, lib.info().id.as_str()), (kind, id));
        loaded.push(lib);
    }
}
