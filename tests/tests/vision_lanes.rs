//! CityNav's two images encoded side by side, one per core, on single-threaded sessions of their
//! own (`LoadOptions::lanes`, `VisionEncoder::side_by_side`), through real ONNX Runtime sessions:
//! the tokens of one batch on the shared pool bit for bit, the same CityNav decisions, which
//! sessions a navigator opens, and the manifest switch `pipelines.citynav.side_by_side`.

use std::collections::{BTreeMap, BTreeSet};
use std::path::Path;
use std::sync::Arc;

use aeronav_core::bundle::{Bundle, LoadOptions};
use aeronav_core::encoders::VisionEncoder;
use aeronav_core::image::ImageView;
use aeronav_core::navigator::{Navigator, NavigatorOptions, PipelineKind, Pose};
use aeronav_tests::{default_bundle, f32_bits, open_error, tiny_bundle, tiny_copy, view_at};
use serde_json::json;

#[test]
fn side_by_side_encoding_gives_the_tokens_of_one_batch_bit_for_bit() {
    let roles: BTreeSet<String> = ["vision", "projector"].map(String::from).into();
    let bundle = Bundle::open(default_bundle()).unwrap();
    let shared = bundle
        .clone()
        .load(&LoadOptions {
            roles: Some(roles.clone()),
            ..LoadOptions::default()
        })
        .unwrap();
    let lanes = bundle
        .load(&LoadOptions {
            roles: Some(roles),
            lanes: BTreeMap::from([("vision".into(), 2), ("projector".into(), 2)]),
            ..LoadOptions::default()
        })
        .unwrap();
    assert_eq!(shared.lanes("vision").unwrap().len(), 1);
    assert_eq!(lanes.lanes("vision").unwrap().len(), 2);
    assert_eq!(lanes.lanes("projector").unwrap().len(), 2);
    // A landmark map's size (resized to the graph's input) and views, as CityNav passes them.
    let owned: Vec<(usize, usize, Vec<u8>)> = vec![
        (240, 240, view_at(&Pose::new(420.0, 610.0, 0.0, 0.0), 240)),
        (224, 224, view_at(&Pose::new(500.0, 500.0, 80.0, 30.0), 224)),
        (224, 224, view_at(&Pose::new(300.0, 700.0, 60.0, 0.0), 224)),
    ];
    let images: Vec<ImageView<'_>> = owned
        .iter()
        .map(|(w, h, px)| ImageView::packed(*w, *h, px).unwrap())
        .collect();
    for projector in [true, false] {
        let mut batch = VisionEncoder::new(&shared, "vision", projector).unwrap();
        let mut side = VisionEncoder::side_by_side(&lanes, "vision", projector).unwrap();
        // Two images (CityNav's), an odd count, and one image (which stays on this thread); each
        // twice, so that the lanes' reused buffers are checked as well.
        for n in [2, 3, 1, 2, 3] {
            let want = batch.encode_batch(&images[..n]).unwrap();
            let got = side.encode_batch(&images[..n]).unwrap();
            assert_eq!(want.shape[0], n);
            assert_eq!(
                f32_bits(&got),
                f32_bits(&want),
                "{n} images, projector {projector}"
            );
        }
    }
}

#[test]
fn side_by_side_needs_the_roles_opened_in_two_lanes_and_says_so() {
    let roles: BTreeSet<String> = ["vision", "projector"].map(String::from).into();
    let bundle = Bundle::open(tiny_bundle()).unwrap();
    let one_lane = bundle
        .clone()
        .load(&LoadOptions {
            roles: Some(roles.clone()),
            ..LoadOptions::default()
        })
        .unwrap();
    let err = VisionEncoder::side_by_side(&one_lane, "vision", false)
        .err()
        .unwrap()
        .to_string();
    assert!(err.contains("vision") && err.contains("two lanes"), "{err}");
    // The projector must have its second lane too when the encoder projects.
    let vision_only = bundle
        .load(&LoadOptions {
            roles: Some(roles),
            lanes: BTreeMap::from([("vision".into(), 2)]),
            ..LoadOptions::default()
        })
        .unwrap();
    assert!(VisionEncoder::side_by_side(&vision_only, "vision", false).is_ok());
    let err = VisionEncoder::side_by_side(&vision_only, "vision", true)
        .err()
        .unwrap()
        .to_string();
    assert!(
        err.contains("projector") && err.contains("two lanes"),
        "{err}"
    );
}

fn citynav(bundle: &Path, side_by_side: Option<bool>) -> Arc<Navigator> {
    let options = NavigatorOptions {
        pipeline: Some(PipelineKind::CityNav),
        citynav_side_by_side: side_by_side,
        // The trained policy would stop at once over the test's views; never stopping, every
        // decision is compared.
        may_stop: false,
        ..NavigatorOptions::default()
    };
    Arc::new(Navigator::open(bundle, options).unwrap())
}

/// Actions and tokens of up to `limit` world steps (`aeronav_tests::fly`, a `size`² view and a
/// map 16 pixels wider).
fn fly(nav: &Arc<Navigator>, limit: usize, size: usize) -> Vec<String> {
    aeronav_tests::fly(nav, limit, size, size + 16)
        .into_iter()
        .map(|d| format!("{:?} {:?} {}", d.action, d.token, d.ran_model))
        .collect()
}

#[test]
fn citynav_decides_the_same_side_by_side_as_in_one_batch() {
    for (bundle, steps, size) in [(tiny_bundle(), 30, 48), (default_bundle(), 12, 224)] {
        // Side by side is the manifest's default.
        let side = citynav(&bundle, None);
        let batch = citynav(&bundle, Some(false));
        assert_eq!(side.bundle().lanes("vision").unwrap().len(), 2);
        assert_eq!(side.bundle().lanes("projector").unwrap().len(), 2);
        assert_eq!(side.bundle().lanes("citynav_policy").unwrap().len(), 1);
        assert_eq!(batch.bundle().lanes("vision").unwrap().len(), 1);
        let (a, b) = (fly(&side, steps, size), fly(&batch, steps, size));
        assert!(a.len() > 1, "{}: {a:?}", bundle.display());
        assert!(
            a.iter().filter(|d| d.ends_with("true")).count() > 1,
            "more than one decision ran the model: {a:?}"
        );
        assert_eq!(a, b, "{}", bundle.display());
    }
}

#[test]
fn the_manifest_or_a_set_thread_count_turns_side_by_side_off_and_a_value_not_true_or_false_is_refused(
) {
    let tmp = tempfile::tempdir().unwrap();
    let off = tiny_copy(tmp.path(), |m| {
        m["pipelines"]["citynav"]["side_by_side"] = json!(false);
    });
    assert_eq!(
        citynav(&off, None).bundle().lanes("vision").unwrap().len(),
        1
    );
    // The navigator's option replaces the manifest's value.
    assert_eq!(
        citynav(&off, Some(true))
            .bundle()
            .lanes("vision")
            .unwrap()
            .len(),
        2
    );
    // A caller that sets the thread count gets it, and one batch on those threads.
    let options = NavigatorOptions {
        pipeline: Some(PipelineKind::CityNav),
        load: LoadOptions {
            intra_threads: Some(1),
            ..LoadOptions::default()
        },
        ..NavigatorOptions::default()
    };
    let set = Navigator::open(tiny_bundle(), options).unwrap();
    assert_eq!(set.bundle().lanes("vision").unwrap().len(), 1);
    let tmp = tempfile::tempdir().unwrap();
    let bad = tiny_copy(tmp.path(), |m| {
        m["pipelines"]["citynav"]["side_by_side"] = json!("yes");
    });
    let err = open_error(&bad, PipelineKind::CityNav);
    assert!(
        err.contains("`pipelines.citynav.side_by_side`") && err.contains("true or false"),
        "{err}"
    );
}
