//! aeronav's Q4_1 operator (`aeronav_core::q4_kernel`) inside real ONNX Runtime sessions opened the
//! way a bundle's graphs are, on a one-layer bundle that `models/builder/parity/q4_operator.py`
//! writes from seeded Q4_1 blocks (as the `projector` role, whose contract is one tensor in and
//! one out).

use std::path::Path;

use aeronav_core::bundle::{Bundle, LoadOptions, LoadedBundle};
use aeronav_core::graph_cache::GraphCache;
use aeronav_core::npy::read_npy;
use aeronav_core::tensor::Tensor;
use aeronav_tests::run_python;

/// A fresh one-layer bundle from `q4_operator.py`, in a temporary directory.
fn probe_bundle() -> tempfile::TempDir {
    let dir = tempfile::tempdir().unwrap();
    run_python(
        "models/builder/parity/q4_operator.py",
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

#[test]
fn the_operator_computes_q4_1_layers_and_names_the_input_that_does_not_fit() {
    let dir = probe_bundle();
    let x = read_npy(&dir.path().join("x.npy")).unwrap();
    let want = read_npy(&dir.path().join("y.npy")).unwrap();
    let (rows, k) = (x.shape[0], x.shape[1]);
    let (want, xs) = (want.as_f32().unwrap(), x.as_f32().unwrap());
    let n = want.len() / rows;
    let loaded = load(dir.path(), None);
    let layer = loaded.graph("projector").unwrap();
    // Several rows take the prompt path, one row the per-token one; no rows give an empty output.
    for (label, first, count) in [("all rows", 0, rows), ("one row", 1, 1), ("no rows", 0, 0)] {
        let input = Tensor::f32([1, count, k], xs[first * k..(first + count) * k].to_vec());
        let y = layer
            .run(&[("features", &input)])
            .unwrap()
            .remove("embeddings")
            .unwrap();
        assert_eq!(y.shape, [1, count, n], "{label}");
        let expected = &want[first * n..(first + count) * n];
        for (got, w) in y.as_f32().unwrap().iter().zip(expected) {
            assert!(
                (got - w).abs() <= 1e-4 * (1.0 + w.abs()),
                "{label}: {got} against {w}"
            );
        }
    }

    let bad = load(dir.path(), Some("bad_scales"));
    let input = Tensor::f32([1, 1, k], xs[..k].to_vec());
    let message = bad
        .graph("projector")
        .unwrap()
        .run(&[("features", &input)])
        .unwrap_err()
        .to_string();
    assert!(
        message.contains("MatMulQ4_1") && message.contains("`scale_min`"),
        "{message}"
    );
}

/// Sessions created at once from several threads, the first of this process among them: ONNX
/// Runtime's table of custom domains is entered without a lock, so the first session that adds
/// aeronav's is created alone (`q4_kernel::registering`), and every load succeeds.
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
