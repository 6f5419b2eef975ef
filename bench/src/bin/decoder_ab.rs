//! Decoder variants of one bundle against each other in one process: each variant's generator is
//! opened once, then the rounds alternate the variants (the same greedy chat prompt each time), so
//! that the machine's drift falls on all of them alike. Prints each variant's median decode time
//! per token with its quartiles and median prefill, over the rounds after two warm-up rounds, and
//! which variants generated the same tokens.
//!
//! `cargo run --release -p aeronav-bench --bin decoder_ab -- --variants A,B[,…] [--bundle models/default] [--rounds 24] [--tokens 60] [--threads N] [--prompt TEXT]`
//!
//! It also prints each variant's decode time per token over the first's, paired by round.
//! `--prompt` replaces the user's message (`--prompt question` takes the benchmark's question
//! prompt, `aeronav_bench::graphs::question_prompt`, about 130 tokens in the chat template).
//!
//! `bench/python/attention_variants.py` makes a bundle whose variants differ only in the attention
//! kernel.

use std::path::PathBuf;

use aeronav_core::bundle::{Bundle, LoadOptions};
use aeronav_core::generate::{ChatMessage, GenerateParams, Generator, Sampling};

const PROMPT: &str =
    "Describe the buildings you can see below the drone and where the red roof is.";
const WARM_UP: usize = 2;

fn quartiles(mut v: Vec<f64>) -> (f64, f64, f64) {
    v.sort_by(f64::total_cmp);
    (v[v.len() / 4], v[v.len() / 2], v[3 * v.len() / 4])
}

fn main() {
    let (mut bundle, mut variants, mut rounds, mut tokens, mut threads) = (
        PathBuf::from("models/default"),
        Vec::new(),
        24usize,
        60usize,
        None,
    );
    let mut prompt = PROMPT.to_string();
    let args: Vec<String> = std::env::args().skip(1).collect();
    let usage = "usage: decoder_ab --variants A,B[,…] [--bundle DIR] [--rounds N] [--tokens N] [--threads N] [--prompt TEXT|question]";
    let mut i = 0;
    while i < args.len() {
        let value = args
            .get(i + 1)
            .unwrap_or_else(|| panic!("{} needs a value; {usage}", args[i]));
        let number = || -> usize {
            match value.parse() {
                Ok(n) if n > 0 => n,
                _ => panic!("{} needs a positive integer, found {value:?}", args[i]),
            }
        };
        match args[i].as_str() {
            "--bundle" => bundle = PathBuf::from(value),
            "--variants" => variants = value.split(',').map(str::to_string).collect(),
            "--rounds" => rounds = number() + WARM_UP,
            "--tokens" => tokens = number(),
            "--threads" => threads = Some(number()),
            "--prompt" => prompt = value.clone(),
            other => panic!("unknown argument `{other}`; {usage}"),
        }
        i += 2;
    }
    if variants.is_empty() {
        panic!("{usage}");
    }
    let opened: Vec<(Generator, aeronav_core::LoadedBundle)> = variants
        .iter()
        .map(|v| {
            let mut options = LoadOptions::default();
            options.variants.insert("decoder".into(), v.clone());
            options.intra_threads = threads;
            let loaded = Bundle::open(&bundle)
                .and_then(|b| b.load(&options))
                .unwrap_or_else(|e| panic!("opening {} with decoder {v}: {e}", bundle.display()));
            let generator =
                Generator::new(&loaded).unwrap_or_else(|e| panic!("the decoder {v}: {e}"));
            (generator, loaded)
        })
        .collect();
    if prompt == "question" {
        // The benchmark's default episode (world 2000, its first), as `aeronav bench` asks it.
        let instruction = aeronav_bench::drive::BenchWorld::new(2000, 0)
            .unwrap_or_else(|e| panic!("the benchmark's episode: {e}"))
            .episode
            .instruction;
        prompt = aeronav_bench::graphs::question_prompt(&opened[0].1.bundle, &instruction);
    }
    let prompt = opened[0]
        .0
        .chat_prompt(&[ChatMessage::new("user", &prompt)])
        .expect("chat prompt");
    let params = GenerateParams {
        max_tokens: tokens,
        sampling: Sampling::Greedy,
        reuse_prompt: false,
    };
    let mut decode = vec![Vec::new(); variants.len()];
    let mut prefill = vec![Vec::new(); variants.len()];
    let mut generated = vec![Vec::new(); variants.len()];
    for round in 0..rounds {
        for (k, (generator, _)) in opened.iter().enumerate() {
            let out = generator
                .generate(&prompt, &params)
                .unwrap_or_else(|e| panic!("generating with {}: {e}", variants[k]));
            if round >= WARM_UP && out.tokens.len() > 1 {
                decode[k].push(out.decode_ms / (out.tokens.len() - 1) as f64);
                prefill[k].push(out.prefill_ms);
            }
            generated[k] = out.tokens;
        }
    }
    println!(
        "{} rounds after {WARM_UP} of warm-up, {tokens} greedy tokens, bundle {}",
        rounds - WARM_UP,
        bundle.display()
    );
    for (k, v) in variants.iter().enumerate() {
        if decode[k].is_empty() {
            println!("{v}: decoded at most one token");
            continue;
        }
        let (low, median, high) = quartiles(decode[k].clone());
        let (_, prefill_median, _) = quartiles(prefill[k].clone());
        println!(
            "{v}: decode {median:.3} ms/token (quartiles {low:.3} – {high:.3}), prefill {prefill_median:.1} ms, {} tokens",
            generated[k].len()
        );
    }
    // Each round's ratio to the first variant's, the variants' rounds being next to each other in
    // time: the machine's drift between rounds falls out.
    for k in 1..decode.len() {
        let ratios: Vec<f64> = decode[k]
            .iter()
            .zip(&decode[0])
            .map(|(b, a)| b / a)
            .collect();
        if !ratios.is_empty() {
            let (low, median, high) = quartiles(ratios);
            println!(
                "{} / {}: decode time per token, paired by round: median {median:.3} (quartiles {low:.3} – {high:.3})",
                variants[k], variants[0]
            );
        }
    }
    for a in 0..variants.len() {
        for b in a + 1..variants.len() {
            let same = generated[a] == generated[b];
            println!(
                "{} and {}: {} tokens",
                variants[a],
                variants[b],
                if same { "the same" } else { "different" }
            );
        }
    }
}
