//! `aeronav generate`: text generation with a bundle's decoder.

use std::path::{Path, PathBuf};
use std::process::ExitCode;

use aeronav_core::bundle::{Bundle, LoadOptions};
use aeronav_core::generate::{ChatMessage, GenerateParams, Generator, Sampling};
use clap::Args;

#[derive(Args)]
pub struct GenerateArgs {
    /// The bundle directory.
    #[arg(long, default_value = "models/default")]
    bundle: PathBuf,
    /// The prompt text (the user's message with --chat).
    #[arg(long)]
    prompt: String,
    #[arg(long, default_value_t = 64)]
    max_tokens: usize,
    /// Always take the most likely token (otherwise seeded top-k / top-p sampling).
    #[arg(long)]
    greedy: bool,
    /// Wrap the prompt in the bundle's chat template as a user message.
    #[arg(long)]
    chat: bool,
    #[arg(long, default_value_t = 0.7)]
    temperature: f32,
    #[arg(long, default_value_t = 40)]
    top_k: usize,
    #[arg(long, default_value_t = 0.9)]
    top_p: f32,
    #[arg(long, default_value_t = 0)]
    seed: u64,
    /// Use the decoder variant of this name (e.g. q4, or base for the bundle's graphs.decoder)
    /// instead of the manifest's choice.
    #[arg(long)]
    decoder_variant: Option<String>,
    /// Print timings and token counts on stderr.
    #[arg(long)]
    verbose: bool,
}

pub fn run(
    args: &GenerateArgs,
    ort_lib: Option<&Path>,
) -> Result<ExitCode, Box<dyn std::error::Error>> {
    let mut options = LoadOptions {
        ort_library: ort_lib.map(Path::to_path_buf),
        ..LoadOptions::default()
    };
    if let Some(v) = &args.decoder_variant {
        options.variants.insert("decoder".into(), v.clone());
    }
    let loaded = Bundle::open(&args.bundle)?.load(&options)?;
    let generator = Generator::new(&loaded)?;
    let prompt = if args.chat {
        generator.chat_prompt(&[ChatMessage::new("user", &args.prompt)])?
    } else {
        args.prompt.clone()
    };
    let sampling = if args.greedy {
        Sampling::Greedy
    } else {
        Sampling::TopKTopP {
            temperature: args.temperature,
            top_k: args.top_k,
            top_p: args.top_p,
            seed: args.seed,
        }
    };
    let out = generator.generate(
        &prompt,
        &GenerateParams {
            max_tokens: args.max_tokens,
            sampling,
            reuse_prompt: false,
        },
    )?;
    println!("{}", out.text.trim());
    if args.verbose {
        let per_token = if out.tokens.len() > 1 {
            out.decode_ms / (out.tokens.len() - 1) as f64
        } else {
            f64::NAN
        };
        eprintln!(
            "prompt {} tokens (truncated {}), generated {} ({:?}); prefill {:.1} ms, decode {:.1} ms/token{}",
            out.prompt_tokens,
            out.truncated_tokens,
            out.tokens.len(),
            out.stop_reason,
            out.prefill_ms,
            per_token,
            if out.cache_in_place { ", cache in place" } else { "" }
        );
    }
    Ok(ExitCode::SUCCESS)
}
