//! What image preprocessing (resize and normalise into the vision graph's NCHW input,
//! `aeronav_core::image::preprocess_to`) costs per image, for the sizes the pipelines feed: CityNav's
//! 240 × 240 landmark map resized to 224 × 224 (bilinear), and a 224 × 224 view or map tile (same
//! size). Median of `--reps` calls after warm-up, single-threaded, as the navigator calls it.
//!
//! `cargo run --release -p aeronav-bench --bin preprocess_speed -- [--reps 400]`

use std::time::Instant;

use aeronav_core::image::{preprocess_to, ImageView};
use aeronav_core::manifest::{ImagePreprocess, ResizeFilter};

fn main() {
    let mut reps = 400usize;
    let mut args = std::env::args().skip(1);
    while let Some(a) = args.next() {
        match (a.as_str(), args.next()) {
            ("--reps", Some(v)) => match v.parse() {
                Ok(n) if n > 0 => reps = n,
                _ => fail(&format!("--reps: expected a positive integer, found `{v}`")),
            },
            _ => fail(&format!(
                "unexpected argument `{a}`; usage: preprocess_speed [--reps N]"
            )),
        }
    }
    let pp = ImagePreprocess {
        width: 224,
        height: 224,
        mean: [127.0, 127.0, 127.0],
        std: [128.0, 128.0, 128.0],
        resize_filter: ResizeFilter::Bilinear,
    };
    let mut out = vec![0.0f32; 3 * 224 * 224];
    for (name, side) in [
        ("240 x 240 -> 224 x 224, bilinear", 240usize),
        ("224 x 224, same size", 224),
    ] {
        let pixels: Vec<u8> = (0..side * side * 3).map(|i| (i * 31 % 251) as u8).collect();
        let image = ImageView::packed(side, side, &pixels).expect("a packed RGB image");
        let mut times = Vec::with_capacity(reps);
        for i in 0..reps + reps / 10 {
            let t0 = Instant::now();
            preprocess_to(&image, &pp, &mut out);
            std::hint::black_box(&out);
            if i >= reps / 10 {
                times.push(t0.elapsed().as_secs_f64() * 1e6);
            }
        }
        times.sort_by(f64::total_cmp);
        println!(
            "{name}: median {:.0} µs per image ({reps} calls)",
            times[times.len() / 2]
        );
    }
}

fn fail(message: &str) -> ! {
    eprintln!("preprocess_speed: {message}");
    std::process::exit(2);
}
