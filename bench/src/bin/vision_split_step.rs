//! The six images of an AerialVLA step through aeronav's encoders, the whole vision graph one image
//! per call against the split graph (the stem one image per call, the trunk once over all six), in
//! one process with the bundle's cached graphs and aeronav's session options. Alternating rounds;
//! each split time is also a ratio to the whole graph's in the same round, which takes out the
//! machine's drift. The images are six views of a `bench dump`, as the step's global view and
//! tiles are 224 × 224 images too.
//!
//! `cargo run --release -p aeronav-bench --bin vision_split_step -- --dump DIR [--bundle models/default] [--rounds 40]`

use std::collections::BTreeSet;
use std::path::PathBuf;
use std::time::Instant;

use aeronav_bench::dump::read_rgb_npy;
use aeronav_core::bundle::{Bundle, LoadOptions};
use aeronav_core::encoders::VisionEncoder;
use aeronav_core::image::ImageView;

fn median(mut v: Vec<f64>) -> f64 {
    v.sort_by(f64::total_cmp);
    v[v.len() / 2]
}

fn quartiles(mut v: Vec<f64>) -> (f64, f64) {
    v.sort_by(f64::total_cmp);
    (v[v.len() / 4], v[3 * v.len() / 4])
}

fn main() {
    let mut bundle = PathBuf::from("models/default");
    let mut dump: Option<PathBuf> = None;
    let mut rounds = 40usize;
    let mut args = std::env::args().skip(1);
    while let Some(a) = args.next() {
        match a.as_str() {
            "--bundle" => bundle = args.next().expect("--bundle DIR").into(),
            "--dump" => dump = Some(args.next().expect("--dump DIR").into()),
            "--rounds" => {
                rounds = args
                    .next()
                    .and_then(|v| v.parse().ok())
                    .expect("--rounds N")
            }
            other => {
                panic!("unknown argument {other}; expected --dump DIR [--bundle DIR] [--rounds N]")
            }
        }
    }
    let dump = dump.expect("--dump DIR (from `aeronav bench dump`)");
    let roles: BTreeSet<String> = ["vision", "vision_stem", "vision_trunk", "projector"]
        .map(String::from)
        .into();
    let options = LoadOptions {
        roles: Some(roles),
        ..LoadOptions::default()
    };
    let loaded = Bundle::open(&bundle)
        .expect("bundle")
        .load(&options)
        .expect("load");
    let owned: Vec<(usize, usize, Vec<u8>)> = (0..6)
        .map(|i| read_rgb_npy(&dump.join(format!("views/{:04}.npy", i * 2))).expect("view"))
        .collect();
    let images: Vec<ImageView<'_>> = owned
        .iter()
        .map(|(w, h, px)| ImageView::packed(*w, *h, px).expect("image"))
        .collect();
    let mut whole = VisionEncoder::new(&loaded, "vision", true)
        .expect("vision")
        .with_images_per_call(1);
    let mut split = VisionEncoder::split(&loaded, true)
        .expect("split")
        .with_images_per_call(1);
    let run_whole = |e: &mut VisionEncoder| e.encode_batch(&images).expect("whole");
    let run_split = |e: &mut VisionEncoder| {
        let view = e.stems(&images[..1], None).expect("view stem");
        let stems = e.stems(&images[1..], Some(view)).expect("stems");
        e.finish_stems(stems).expect("trunk")
    };
    let expected = run_whole(&mut whole);
    assert_eq!(
        run_split(&mut split).as_f32().expect("f32"),
        expected.as_f32().expect("f32"),
        "the split graph's tokens must be the whole graph's"
    );
    let (mut w_ms, mut s_ms, mut ratio) = (Vec::new(), Vec::new(), Vec::new());
    for _ in 0..3 {
        run_whole(&mut whole);
        run_split(&mut split);
    }
    for _ in 0..rounds {
        let t = Instant::now();
        std::hint::black_box(run_whole(&mut whole));
        let w = t.elapsed().as_secs_f64() * 1e3;
        let t = Instant::now();
        std::hint::black_box(run_split(&mut split));
        let s = t.elapsed().as_secs_f64() * 1e3;
        w_ms.push(w);
        s_ms.push(s);
        ratio.push(s / w);
    }
    let (q1, q3) = quartiles(ratio.clone());
    println!(
        "6 images, {rounds} alternating rounds (tokens equal): whole graph {:.2} ms, split {:.2} ms (medians); split / whole in the same round: median {:.3} (quartiles {q1:.3} – {q3:.3})",
        median(w_ms),
        median(s_ms),
        median(ratio)
    );
}
