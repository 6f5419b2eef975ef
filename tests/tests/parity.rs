//! Every graph of the tiny and default bundles gives the same outputs through the Rust runtime as
//! through Python ONNX Runtime on the same inputs (≤ 1e-4 absolute). Inputs and reference outputs
//! come from `models/builder/parity/dump_io.py`.

use std::path::Path;

use aeronav_core::bundle::{Bundle, LoadOptions};
use aeronav_core::npy::read_npy;
use aeronav_core::{Tensor, TensorData};
use aeronav_tests::{default_bundle, run_python, tiny_bundle};

/// Graphs on aeronav's own Q4_1 operator, with the tests that check them instead:
/// `tests/tests/generate_default.rs::the_q4_aeronav_decoder_matches_the_numpy_reference_token_for_token`,
/// `the_q4_aeronav_q8_decoder_matches_the_numpy_reference_with_its_rounding` there, and
/// `tests/tests/gguf_operators.rs`.
const ONLY_AERONAV_RUNS: [&str; 2] = ["decoder.q4_aeronav", "decoder.q4_aeronav_q8"];

fn check_bundle(bundle_dir: &Path) {
    let tmp = tempfile::tempdir().unwrap();
    run_python(
        "models/builder/parity/dump_io.py",
        &[
            "--bundle",
            bundle_dir.to_str().unwrap(),
            "--out",
            tmp.path().to_str().unwrap(),
        ],
    );
    let bundle = Bundle::open(bundle_dir).unwrap();
    let listing: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(tmp.path().join("index.json")).unwrap())
            .unwrap();
    let graphs = listing["graphs"].as_array().unwrap();
    let skipped: Vec<&str> = listing["skipped"]
        .as_array()
        .unwrap()
        .iter()
        .map(|s| s["graph"].as_str().unwrap())
        .collect();
    // Python onnxruntime has no aeronav operator; these graphs are checked by their own tests.
    for s in &skipped {
        assert!(ONLY_AERONAV_RUNS.contains(s), "{s} was not compared");
    }
    let expected = bundle.manifest.graphs.len()
        + bundle
            .manifest
            .variants
            .values()
            .map(|v| v.len())
            .sum::<usize>();
    assert_eq!(
        graphs.len() + skipped.len(),
        expected,
        "every graph and variant is compared"
    );
    for g in graphs {
        let folder = tmp.path().join(g["folder"].as_str().unwrap());
        let index: serde_json::Value =
            serde_json::from_str(&std::fs::read_to_string(folder.join("index.json")).unwrap())
                .unwrap();
        let role = index["role"].as_str().unwrap();
        let variant = index["variant"].as_str();
        let graph = bundle
            .open_graph(role, variant, &LoadOptions::default())
            .unwrap();
        let load = |e: &serde_json::Value| {
            (
                e["name"].as_str().unwrap().to_string(),
                read_npy(&folder.join(e["file"].as_str().unwrap())).unwrap(),
            )
        };
        let inputs: Vec<(String, Tensor)> = index["inputs"]
            .as_array()
            .unwrap()
            .iter()
            .map(load)
            .collect();
        let refs: Vec<(&str, &Tensor)> = inputs.iter().map(|(n, t)| (n.as_str(), t)).collect();
        let outputs = graph.run(&refs).unwrap();
        let mut compared = 0;
        for e in index["outputs"].as_array().unwrap() {
            let (name, want) = load(e);
            let got = &outputs[&name];
            assert_eq!(got.shape, want.shape, "{} {name}", index["graph"]);
            match (&got.data, &want.data) {
                (TensorData::F32(a), TensorData::F32(b)) => {
                    let worst = a
                        .iter()
                        .zip(b)
                        .map(|(x, y)| (x - y).abs())
                        .fold(0.0f32, f32::max);
                    assert!(
                        worst <= 1e-4,
                        "{} output {name}: max abs difference {worst}",
                        index["graph"]
                    );
                }
                (a, b) => assert_eq!(a, b, "{} output {name}", index["graph"]),
            }
            compared += 1;
        }
        assert_eq!(compared, graph.spec.outputs.len());
    }
}

#[test]
fn tiny_bundle_graphs_match_python_onnxruntime() {
    check_bundle(&tiny_bundle());
}

#[test]
fn default_bundle_graphs_match_python_onnxruntime() {
    check_bundle(&default_bundle());
}
