//! The split vision graph (`vision_stem`, `vision_trunk`) through real ONNX Runtime sessions: the
//! same tokens as the whole `vision` graph bit for bit, the same AerialVLA decisions, which graphs
//! a navigator opens, and the manifest switch `pipelines.aerialvla.map_vision_split`.

use std::collections::{BTreeMap, BTreeSet};
use std::path::{Path, PathBuf};

use aeronav_core::bundle::{Bundle, LoadOptions};
use aeronav_core::encoders::VisionEncoder;
use aeronav_core::image::ImageView;
use aeronav_core::navigator::PipelineKind;
use aeronav_core::navigator::{Action, Observation, Pose};
use aeronav_tests::{
    default_bundle, f32_bits, open_error, open_navigator, tiny_bundle, tiny_copy, view_at,
};
use serde_json::json;

/// `src` in `into` with its manifest changed by `edit`: every other file a hard link (the default
/// bundle's decoders are hundreds of megabytes), the manifest a new file.
fn linked_copy(src: &Path, into: &Path, edit: impl FnOnce(&mut serde_json::Value)) -> PathBuf {
    for entry in std::fs::read_dir(src).unwrap() {
        let entry = entry.unwrap();
        if entry.file_type().unwrap().is_file() && entry.file_name() != "manifest.json" {
            std::fs::hard_link(entry.path(), into.join(entry.file_name())).unwrap();
        }
    }
    let mut manifest: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(src.join("manifest.json")).unwrap()).unwrap();
    edit(&mut manifest);
    std::fs::write(
        into.join("manifest.json"),
        serde_json::to_string_pretty(&manifest).unwrap(),
    )
    .unwrap();
    into.to_path_buf()
}

/// Six images as one AerialVLA step sees them: views of different places, one of them not at the
/// graph's input size (so that it is resized).
fn step_images() -> Vec<(usize, usize, Vec<u8>)> {
    let mut images: Vec<(usize, usize, Vec<u8>)> = (0..5)
        .map(|i| {
            let pose = Pose::new(300.0 + 70.0 * i as f64, 650.0 - 40.0 * i as f64, 60.0, 0.0);
            (224, 224, view_at(&pose, 224))
        })
        .collect();
    images.push((200, 200, view_at(&Pose::new(512.0, 512.0, 80.0, 0.0), 200)));
    images
}

#[test]
fn the_split_vision_graph_gives_the_whole_graphs_tokens_bit_for_bit() {
    let roles: BTreeSet<String> = ["vision", "vision_stem", "vision_trunk", "projector"]
        .map(String::from)
        .into();
    let options = LoadOptions {
        roles: Some(roles),
        ..LoadOptions::default()
    };
    let loaded = Bundle::open(default_bundle())
        .unwrap()
        .load(&options)
        .unwrap();
    let owned = step_images();
    let images: Vec<ImageView<'_>> = owned
        .iter()
        .map(|(w, h, px)| ImageView::packed(*w, *h, px).unwrap())
        .collect();
    for projector in [false, true] {
        let mut whole = VisionEncoder::new(&loaded, "vision", projector)
            .unwrap()
            .with_images_per_call(1);
        let mut split = VisionEncoder::split(&loaded, projector)
            .unwrap()
            .with_images_per_call(1);
        assert!(split.is_split() && !whole.is_split());
        let expected = whole.encode_batch(&images).unwrap();
        assert_eq!(expected.shape[0], 6);
        assert_eq!(
            f32_bits(&split.encode_batch(&images).unwrap()),
            f32_bits(&expected)
        );
        // As the step runs them: the first image's stem alone, the others' after it, one trunk call.
        let first = split.stems(&images[..1], None).unwrap();
        assert_eq!(first.shape, [1, 80, 14, 14]);
        let stems = split.stems(&images[1..], Some(first)).unwrap();
        assert_eq!(stems.shape, [6, 80, 14, 14]);
        let finished = split.finish_stems(stems).unwrap();
        assert_eq!(
            f32_bits(&finished),
            f32_bits(&expected),
            "projector {projector}"
        );
        // The whole graph has no stems to give or finish.
        let e = whole.stems(&images[..1], None).unwrap_err().to_string();
        assert!(
            e.contains("split vision graph") && e.contains("`vision`"),
            "{e}"
        );
        let stem = split.stems(&images[..1], None).unwrap();
        let e = whole.finish_stems(stem).unwrap_err().to_string();
        assert!(
            e.contains("split vision graph") && e.contains("`vision`"),
            "{e}"
        );
    }
}

/// Decisions of `limit` world steps (the stop head off), flying to each MOVE target.
fn decide(bundle: &Path, limit: usize) -> (Vec<String>, Vec<String>) {
    let nav = open_navigator(
        bundle,
        PipelineKind::AerialVla,
        BTreeMap::from([(
            "decision".into(),
            json!({"stop_threshold": 1.0, "ask": false}),
        )]),
    );
    let mut pose = Pose::new(500.0, 500.0, 50.0, 0.0);
    let mut ep = nav
        .begin("fly to the red roof past the pond", pose)
        .unwrap();
    let mut out = Vec::new();
    for _ in 0..limit {
        let pixels = view_at(&pose, 224);
        let obs = Observation {
            view: ImageView::packed(224, 224, &pixels).unwrap(),
            pose,
            landmark_map: None,
        };
        let d = ep.step(&obs).unwrap();
        out.push(format!(
            "{:?} {:?} {:?}",
            d.action, d.progress, d.stop_probability
        ));
        match d.action {
            Action::Move { target } => pose = target,
            _ => break,
        }
    }
    let roles = nav.bundle().graphs.keys().cloned().collect();
    (out, roles)
}

#[test]
fn aerialvla_decides_the_same_with_the_split_vision_graph_as_with_the_whole_one() {
    for (src, steps) in [(tiny_bundle(), 8), (default_bundle(), 4)] {
        let (split, split_roles) = decide(&src, steps);
        assert_eq!(split.len(), steps, "{}", src.display());
        // One or the other, never both: each would hold the same weights.
        assert!(
            split_roles.contains(&"vision_trunk".to_string())
                && !split_roles.contains(&"vision".to_string()),
            "{split_roles:?}"
        );
        let tmp = tempfile::tempdir().unwrap();
        let whole_bundle = linked_copy(&src, tmp.path(), |m| {
            m["pipelines"]["aerialvla"]["map_vision_split"] = json!(false);
        });
        let (whole, whole_roles) = decide(&whole_bundle, steps);
        assert!(
            whole_roles.contains(&"vision".to_string())
                && !whole_roles.iter().any(|r| r.starts_with("vision_")),
            "{whole_roles:?}"
        );
        assert_eq!(split, whole, "{}", src.display());
    }
}

#[test]
fn a_bundle_without_the_split_graphs_or_with_a_vision_variant_runs_the_whole_graph() {
    let tmp = tempfile::tempdir().unwrap();
    let without = tiny_copy(tmp.path(), |m| {
        let graphs = m["graphs"].as_object_mut().unwrap();
        graphs.remove("vision_stem");
        graphs.remove("vision_trunk");
    });
    let (_, roles) = decide(&without, 2);
    assert!(roles.contains(&"vision".to_string()), "{roles:?}");
    // A vision variant is not the graph the parts were cut from.
    let tmp = tempfile::tempdir().unwrap();
    let variant = tiny_copy(tmp.path(), |m| {
        let vision = m["graphs"]["vision"].clone();
        m["variants"]["vision"] = json!({"other": vision});
        m["select"]["vision"] = json!("other");
    });
    let (_, roles) = decide(&variant, 2);
    assert!(
        roles.contains(&"vision".to_string()) && !roles.contains(&"vision_stem".to_string()),
        "{roles:?}"
    );
}

#[test]
fn a_map_vision_split_that_is_not_true_or_false_is_refused_naming_the_field() {
    let tmp = tempfile::tempdir().unwrap();
    let bundle = tiny_copy(tmp.path(), |m| {
        m["pipelines"]["aerialvla"]["map_vision_split"] = json!("yes");
    });
    let err = open_error(&bundle, PipelineKind::AerialVla);
    assert!(
        err.contains("`pipelines.aerialvla.map_vision_split`") && err.contains("true or false"),
        "{err}"
    );
}
