//! Speed of the default bundle's backbones on this machine (2 intra-op threads): latency per
//! 224×224 image for each vision option, decoder prefill and decode speed for each decoder
//! variant, and the process's peak resident memory. Medians over repeated runs after warm-up.
//!
//!     cargo run --release -p aeronav-bench --bin model_speed -- [--bundle models/default] [--reps 10]

use std::collections::BTreeMap;
use std::time::Instant;

use aeronav_core::bundle::{Bundle, LoadOptions};
use aeronav_core::generate::{ChatMessage, GenerateParams, Generator, Sampling};
use aeronav_core::Tensor;

fn median(mut v: Vec<f64>) -> f64 {
    v.sort_by(f64::total_cmp);
    v[v.len() / 2]
}

fn peak_rss_mb() -> f64 {
    let status = std::fs::read_to_string("/proc/self/status").unwrap_or_default();
    status
        .lines()
        .find_map(|l| l.strip_prefix("VmHWM:"))
        .and_then(|v| v.trim().trim_end_matches("kB").trim().parse::<f64>().ok())
        .map_or(f64::NAN, |kb| kb / 1024.0)
}

fn main() -> Result<(), Box<dyn std::error::Error>> {
    let mut bundle_dir = "models/default".to_string();
    let mut reps = 10usize;
    let mut args = std::env::args().skip(1);
    while let Some(a) = args.next() {
        match a.as_str() {
            "--bundle" => bundle_dir = args.next().ok_or("--bundle needs a directory")?,
            "--reps" => reps = args.next().ok_or("--reps needs a number")?.parse()?,
            other => {
                return Err(
                    format!("unknown argument {other}; expected --bundle DIR or --reps N").into(),
                )
            }
        }
    }
    let bundle = Bundle::open(&bundle_dir)?;
    println!("| measurement | value |\n|---|---:|");
    let mut vision = vec![(None, "vision")];
    for v in bundle
        .manifest
        .variants
        .get("vision")
        .into_iter()
        .flat_map(|m| m.keys())
    {
        vision.push((Some(v.clone()), "vision"));
    }
    for (variant, role) in vision {
        let g = bundle.open_graph(role, variant.as_deref(), &LoadOptions::default())?;
        let pp = g
            .spec
            .preprocess
            .clone()
            .ok_or("vision graph without preprocess")?;
        let (w, h) = (pp.width as usize, pp.height as usize);
        let pixels = Tensor::f32(
            [1, 3, h, w],
            (0..3 * w * h)
                .map(|i| ((i % 251) as f32 / 125.0) - 1.0)
                .collect(),
        );
        for _ in 0..2 {
            g.run(&[("pixel_values", &pixels)])?;
        }
        let times: Vec<f64> = (0..reps)
            .map(|_| {
                let t = Instant::now();
                g.run(&[("pixel_values", &pixels)])
                    .map(|_| t.elapsed().as_secs_f64() * 1e3)
            })
            .collect::<Result<_, _>>()?;
        println!(
            "| vision {} ({}×{}) latency per image | {:.1} ms |",
            variant.as_deref().unwrap_or("default (EfficientNet-Lite0)"),
            w,
            h,
            median(times)
        );
    }
    let mut decoders = vec![None];
    for v in bundle
        .manifest
        .variants
        .get("decoder")
        .into_iter()
        .flat_map(|m| m.keys())
    {
        decoders.push(Some(v.clone()));
    }
    for variant in decoders {
        let mut options = LoadOptions::default();
        if let Some(v) = &variant {
            options.variants.insert("decoder".into(), v.clone());
        }
        let loaded = Bundle::open(&bundle_dir)?.load(&options)?;
        let generator = Generator::new(&loaded)?;
        let prompt = generator.chat_prompt(&[ChatMessage::new(
            "user",
            "Describe in detail what a drone sees when it flies over a city park with a pond, trees, paths and a parking lot next to a red-roofed warehouse.",
        )])?;
        let params = GenerateParams {
            max_tokens: 32,
            sampling: Sampling::TopKTopP {
                temperature: 1.0,
                top_k: 0,
                top_p: 1.0,
                seed: 1,
            },
            reuse_prompt: false,
        };
        generator.generate(&prompt, &params)?;
        let mut prefill = Vec::new();
        let mut tps = Vec::new();
        let mut prompt_tokens = 0;
        for _ in 0..reps.div_ceil(2) {
            let g = generator.generate(&prompt, &params)?;
            prompt_tokens = g.prompt_tokens;
            prefill.push(g.prefill_ms);
            if g.tokens.len() > 1 {
                tps.push((g.tokens.len() - 1) as f64 / (g.decode_ms / 1e3));
            }
        }
        let name = variant.as_deref().unwrap_or("fp32");
        println!(
            "| decoder {name}: prefill of {prompt_tokens} tokens | {:.1} ms |",
            median(prefill)
        );
        println!("| decoder {name}: decode | {:.1} tokens/s |", median(tps));
    }
    let mut rss = BTreeMap::new();
    rss.insert(
        "peak RSS of this process (all graphs above loaded in turn)",
        peak_rss_mb(),
    );
    for (k, v) in rss {
        println!("| {k} | {v:.0} MB |");
    }
    Ok(())
}
