//! aeronav's GGUF block operators (`aeronav_core::gguf_kernels`) inside real ONNX Runtime
//! sessions opened the way a bundle's graphs are, on one-layer bundles that
//! `models/builder/parity/gguf_operators.py` writes from seeded Q4_1 and Q8_0 blocks (as the
//! `projector` role, whose contract is one tensor in and one out).

use std::path::Path;

use aeronav_core::bundle::{Bundle, LoadOptions, LoadedBundle};
use aeronav_core::graph_cache::GraphCache;
use aeronav_core::npy::read_npy;
use aeronav_core::tensor::Tensor;
use aeronav_tests::{f32_bits, run_python};

/// A fresh one-layer bundle from `gguf_operators.py`, in a temporary directory.
fn probe_bundle() -> tempfile::TempDir {
    let dir = tempfile::tempdir().unwrap();
    run_python(
        "models/builder/parity/gguf_operators.py",
        &["--out", dir.path().to_str().unwrap()],
    );
    dir
}

fn load(dir: &Path, variant: Option<&str>) -> LoadedBundle {
    let mut options = LoadOptions {
        graph_cache: GraphCache::Off,
        ..LoadOptions::default()
    };
    if let Some(v) = variant {
        options.variants.insert("projector".into(), v.into());
    }
    Bundle::open(dir).unwrap().load(&options).unwrap()
}

/// The variant's outputs for all of `x.npy`'s rows (the prompt path), for one row (the per-token
/// one) and for none (an empty output) against `want` (the float64 products, stored as f32).
fn assert_products(dir: &Path, variant: Option<&str>, want: &str) {
    let x = read_npy(&dir.join("x.npy")).unwrap();
    let want = read_npy(&dir.join(want)).unwrap();
    let (rows, k) = (x.shape[0], x.shape[1]);
    let (want, xs) = (want.as_f32().unwrap(), x.as_f32().unwrap());
    let n = want.len() / rows;
    let loaded = load(dir, variant);
    let layer = loaded.graph("projector").unwrap();
    for (label, first, count) in [("all rows", 0, rows), ("one row", 1, 1), ("no rows", 0, 0)] {
        let input = Tensor::f32([1, count, k], xs[first * k..(first + count) * k].to_vec());
        let y = layer
            .run(&[("features", &input)])
            .unwrap()
            .remove("embeddings")
            .unwrap();
        assert_eq!(y.shape, [1, count, n], "{variant:?}, {label}");
        let expected = &want[first * n..(first + count) * n];
        for (got, w) in y.as_f32().unwrap().iter().zip(expected) {
            assert!(
                (got - w).abs() <= 1e-4 * (1.0 + w.abs()),
                "{variant:?}, {label}: {got} against {w}"
            );
        }
    }
}

/// The error of one row through `variant`, whose scales do not fit its codes.
fn run_error(dir: &Path, variant: &str) -> String {
    let x = read_npy(&dir.join("x.npy")).unwrap();
    let k = x.shape[1];
    let input = Tensor::f32([1, 1, k], x.as_f32().unwrap()[..k].to_vec());
    load(dir, Some(variant))
        .graph("projector")
        .unwrap()
        .run(&[("features", &input)])
        .unwrap_err()
        .to_string()
}

#[test]
fn the_operators_compute_their_blocks_and_name_the_input_that_does_not_fit() {
    let dir = probe_bundle();
    assert_products(dir.path(), None, "y.npy");
    assert_products(dir.path(), Some("q8_0"), "y_q8_0.npy");
    assert_products(dir.path(), Some("q8_1"), "y_q8_1.npy");
    assert_products(dir.path(), Some("swiglu"), "y_swiglu.npy");
    assert_products(dir.path(), Some("swiglu_q8_1"), "y_swiglu_q8_1.npy");

    let message = run_error(dir.path(), "bad_scales");
    assert!(
        message.contains("MatMulQ4_1") && message.contains("`scale_min`"),
        "{message}"
    );
    let message = run_error(dir.path(), "bad_q8_0_scales");
    assert!(
        message.contains("MatMulQ8_0") && message.contains("`scales` is [40, 2]"),
        "{message}"
    );
    let message = run_error(dir.path(), "swiglu_odd_rows");
    assert!(
        message.contains("MatMulQ4_1")
            && message.contains("`codes` has 79 rows")
            && message.contains("an even number of rows"),
        "{message}"
    );
}

/// The outputs of `variant` for 64 seeded rows of K = 96 at once and for each of the first 8
/// alone: many rows, so that a sum of squares rounded in another order changes some of them.
fn outputs(dir: &Path, variant: &str) -> Vec<Tensor> {
    let (rows, k) = (64, 96);
    let mut state = 0x9e37_79b9u32;
    let x: Vec<f32> = (0..rows * k)
        .map(|i| {
            state ^= state << 13;
            state ^= state >> 17;
            state ^= state << 5;
            let unit = (state >> 8) as f32 / (1 << 24) as f32 - 0.5;
            unit * (1.0 + (i / k) as f32 * 0.37)
        })
        .collect();
    let layer = load(dir, Some(variant));
    let layer = layer.graph("projector").unwrap();
    std::iter::once((0, rows))
        .chain((0..8).map(|r| (r, 1)))
        .map(|(first, count)| {
            let input = Tensor::f32([1, count, k], x[first * k..][..count * k].to_vec());
            let mut out = layer.run(&[("features", &input)]).unwrap();
            out.remove("embeddings").unwrap()
        })
        .collect()
}

/// `MatMulQ4_1`'s "skip_rms_norm" prologue gives the bits of ONNX Runtime's
/// SkipSimplifiedLayerNormalization node before the layer, for its products and its sum, with
/// both kinds of activations, for a prompt's rows and one token's; and it names a `gamma` that
/// does not fit, a prologue it does not know and the prologue's inputs given without it.
#[test]
fn the_norm_prologue_gives_the_bits_of_onnx_runtimes_node() {
    let dir = probe_bundle();
    for (reference, prologue) in [
        ("norm_reference", "norm_prologue"),
        ("norm_reference_q8_1", "norm_prologue_q8_1"),
        ("norm_reference_no_sum", "norm_prologue_no_sum"),
    ] {
        let (want, got) = (
            outputs(dir.path(), reference),
            outputs(dir.path(), prologue),
        );
        for (w, g) in want.iter().zip(&got) {
            assert_eq!(w.shape[2], 40, "{reference}");
            assert_eq!(f32_bits(g), f32_bits(w), "{prologue} against {reference}");
        }
    }
    let message = run_error(dir.path(), "bad_gamma");
    assert!(
        message.contains("MatMulQ4_1") && message.contains("`gamma` is [95]: expected f32 [96]"),
        "{message}"
    );
    let message = load_error(dir.path(), "bad_prologue");
    assert!(
        message.contains("MatMulQ4_1")
            && message.contains("`prologue` is \"layer_norm\"")
            && message.contains("\"skip_rms_norm\""),
        "{message}"
    );
    let message = load_error(dir.path(), "stray_skip");
    assert!(
        message.contains("MatMulQ4_1")
            && message.contains("the node has 5 inputs and 2 outputs")
            && message.contains("no `prologue` attribute"),
        "{message}"
    );
}

/// The error of loading the bundle with `variant` as its projector.
fn load_error(dir: &Path, variant: &str) -> String {
    let options = LoadOptions {
        graph_cache: GraphCache::Off,
        variants: [("projector".to_string(), variant.to_string())].into(),
        ..LoadOptions::default()
    };
    match Bundle::open(dir).unwrap().load(&options) {
        Ok(_) => panic!("the graph of variant {variant} loaded"),
        Err(e) => e.to_string(),
    }
}

/// An `activations` attribute the operator does not know fails the graph's loading, naming the
/// attribute and the values it takes.
#[test]
fn an_unknown_activations_attribute_is_refused_by_name() {
    let dir = probe_bundle();
    let message = load_error(dir.path(), "bad_activations");
    assert!(
        message.contains("MatMulQ4_1")
            && message.contains("`activations` is \"int8\"")
            && message.contains("\"q8_1\""),
        "{message}"
    );
}

/// An `epilogue` the operator does not know fails the graph's loading, naming the attribute and
/// the values it takes.
#[test]
fn an_unknown_epilogue_is_refused_by_name() {
    let dir = probe_bundle();
    let message = load_error(dir.path(), "bad_epilogue");
    assert!(
        message.contains("MatMulQ4_1")
            && message.contains("`epilogue` is \"gelu\"")
            && message.contains("\"swiglu\""),
        "{message}"
    );
}

/// Sessions created at once from several threads, the first of this process among them: ONNX
/// Runtime's table of custom domains is entered without a lock, so the first session that adds
/// aeronav's is created alone (`gguf_kernels::registering`), and every load succeeds.
#[test]
fn bundles_loaded_from_several_threads_at_once_all_open() {
    let dir = probe_bundle();
    let start = std::sync::Barrier::new(8);
    std::thread::scope(|scope| {
        let loads: Vec<_> = (0..8)
            .map(|_| {
                scope.spawn(|| {
                    start.wait();
                    load(dir.path(), None).graph("projector").is_ok()
                })
            })
            .collect();
        for l in loads {
            assert!(l.join().unwrap());
        }
    });
}
