//! What `LoadedGraph::run` costs beyond ONNX Runtime's own `Session::run`: the same session run
//! through `LoadedGraph::run` (contract checks, inputs cloned into owned ORT tensors, outputs copied
//! into owned `Tensor`s) and directly with borrowed input views and borrowed outputs. Alternating
//! A/B runs, medians after warm-up. A second table runs the vision graph and the projector on a
//! batch of two images (CityNav's vision stage without its preprocessing), with the tokens copied
//! out between the two (`LoadedGraph::run` twice) and read where ONNX Runtime wrote them
//! (`LoadedGraph::run_then`, as `VisionEncoder` does).
//!
//! `cargo run --release -p aeronav-bench --bin graph_overhead -- [--bundle models/default] [--reps 30]`

use std::path::PathBuf;
use std::time::Instant;

use aeronav_core::bundle::{Bundle, LoadOptions, LoadedGraph};
use aeronav_core::Tensor;
use ort::value::TensorRef;

fn median(mut v: Vec<f64>) -> f64 {
    v.sort_by(f64::total_cmp);
    v[v.len() / 2]
}

/// Milliseconds of one run of `graph` on one f32 input: through `LoadedGraph::run`, with a borrowed
/// input and the output copied out, and fully borrowed.
fn ab(graph: &LoadedGraph, input: &str, shape: &[usize], reps: usize) -> (f64, f64, f64) {
    let n: usize = shape.iter().product();
    let data: Vec<f32> = (0..n).map(|i| ((i % 251) as f32 - 125.0) / 128.0).collect();
    let owned = Tensor::f32(shape.to_vec(), data.clone());
    let output = graph.spec.outputs[0].name.clone();
    let through = || {
        let t0 = Instant::now();
        let out = graph.run(&[(input, &owned)]).expect("LoadedGraph::run");
        std::hint::black_box(out[&output].as_f32().map(|v| v[0]));
        t0.elapsed().as_secs_f64() * 1e3
    };
    let direct = || {
        let t0 = Instant::now();
        let mut session = graph.session.lock().expect("session lock");
        let view = TensorRef::from_array_view((shape.to_vec(), &data[..])).expect("view");
        let outputs = session
            .run(ort::inputs![input => view])
            .expect("Session::run");
        let (_, values) = outputs[output.as_str()]
            .try_extract_tensor::<f32>()
            .expect("f32 output");
        std::hint::black_box(values[0]);
        drop(outputs);
        t0.elapsed().as_secs_f64() * 1e3
    };
    let borrowed_in = || {
        let t0 = Instant::now();
        let mut session = graph.session.lock().expect("session lock");
        let view = TensorRef::from_array_view((shape.to_vec(), &data[..])).expect("view");
        let outputs = session
            .run(ort::inputs![input => view])
            .expect("Session::run");
        let (_, values) = outputs[output.as_str()]
            .try_extract_tensor::<f32>()
            .expect("f32 output");
        let copied = values.to_vec();
        drop(outputs);
        std::hint::black_box(copied[0]);
        t0.elapsed().as_secs_f64() * 1e3
    };
    for _ in 0..3 {
        through();
        borrowed_in();
        direct();
    }
    let (mut a, mut b, mut c) = (Vec::new(), Vec::new(), Vec::new());
    for _ in 0..reps {
        a.push(through());
        b.push(borrowed_in());
        c.push(direct());
    }
    (median(a), median(b), median(c))
}

fn main() -> Result<(), Box<dyn std::error::Error>> {
    let mut bundle_dir = PathBuf::from("models/default");
    let mut reps = 30usize;
    let mut args = std::env::args().skip(1);
    while let Some(a) = args.next() {
        match a.as_str() {
            "--bundle" => bundle_dir = args.next().ok_or("--bundle needs a directory")?.into(),
            "--reps" => reps = args.next().ok_or("--reps needs a number")?.parse()?,
            other => {
                return Err(
                    format!("unknown argument {other}; expected --bundle DIR or --reps N").into(),
                )
            }
        }
    }
    let bundle = Bundle::open(&bundle_dir)?;
    let opts = LoadOptions::default();
    let vision = bundle.open_graph("vision", None, &opts)?;
    let projector = bundle.open_graph("projector", None, &opts)?;
    let dv = match vision.spec.outputs[0].shape.last() {
        Some(aeronav_core::manifest::Dim::Fixed(d)) => *d as usize,
        other => {
            return Err(
                format!("vision output width: expected a fixed size, found {other:?}").into(),
            )
        }
    };
    println!("| graph | input | LoadedGraph::run (ms) | borrowed input, output copied (ms) | borrowed input and output (ms) |");
    println!("|---|---|---:|---:|---:|");
    for (name, g, input, shape) in [
        ("vision", &vision, "pixel_values", vec![1, 3, 224, 224]),
        ("vision", &vision, "pixel_values", vec![5, 3, 224, 224]),
        ("projector", &projector, "features", vec![5, 49, dv]),
    ] {
        let (a, b, c) = ab(g, input, &shape, reps);
        println!("| {name} | {shape:?} | {a:.3} | {b:.3} | {c:.3} |");
    }
    println!();
    println!("| round | vision then projector, [2, 3, 224, 224], tokens copied (ms) | tokens read in place (ms) |");
    println!("|---:|---:|---:|");
    for round in 1..=3 {
        let (copied, in_place) = chained(&vision, &projector, reps)?;
        println!("| {round} | {copied:.3} | {in_place:.3} |");
    }
    Ok(())
}

/// Medians of `reps` alternating runs of the vision graph and the projector on two images: the
/// tokens copied into a `Tensor` between them, and borrowed from the vision graph's output.
fn chained(
    vision: &LoadedGraph,
    projector: &LoadedGraph,
    reps: usize,
) -> Result<(f64, f64), Box<dyn std::error::Error>> {
    use aeronav_core::tensor::Input;
    let n = 2 * 3 * 224 * 224;
    let pixels = Tensor::f32(
        [2, 3, 224, 224],
        (0..n).map(|i| (i as f32 * 1e-3).sin()).collect(),
    );
    let copied = || -> aeronav_core::Result<Tensor> {
        let mut tokens = vision.run(&[("pixel_values", &pixels)])?;
        let tokens = tokens.remove("tokens").expect("the vision graph's tokens");
        Ok(projector
            .run(&[("features", &tokens)])?
            .remove("embeddings")
            .expect("embeddings"))
    };
    let in_place = || -> aeronav_core::Result<Tensor> {
        vision.run_then(
            &[("pixel_values", Input::Tensor(&pixels))],
            "tokens",
            |shape, data| {
                let features = Input::F32 { shape, data };
                Ok(projector
                    .run_inputs(&[("features", features)])?
                    .remove("embeddings")
                    .expect("embeddings"))
            },
        )
    };
    if copied()? != in_place()? {
        return Err("the two ways gave different embeddings".into());
    }
    let (mut a, mut b) = (Vec::with_capacity(reps), Vec::with_capacity(reps));
    for _ in 0..reps {
        let t = Instant::now();
        std::hint::black_box(copied()?);
        a.push(t.elapsed().as_secs_f64() * 1e3);
        let t = Instant::now();
        std::hint::black_box(in_place()?);
        b.push(t.elapsed().as_secs_f64() * 1e3);
    }
    Ok((median(a), median(b)))
}
