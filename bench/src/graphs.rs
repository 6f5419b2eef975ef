//! Single-graph benchmarks: question generation with the decoder (fp32 and 4-bit variants) and
//! the vision graphs' throughput.

use std::collections::BTreeMap;
use std::path::Path;
use std::sync::Arc;
use std::time::Instant;

use aeronav_core::bundle::{Bundle, LoadOptions, LoadedBundle, LoadedGraph};
use aeronav_core::dialogue::{Dialogue, Turn};
use aeronav_core::generate::{ChatMessage, GenerateParams, Generator, Sampling, StopReason};
use aeronav_core::image::{preprocess_into, ImageView};
use aeronav_core::Tensor;
use serde::{Deserialize, Serialize};

use crate::error::{BenchError, Result};
use crate::stats::median;

fn load_options(ort_lib: Option<&Path>) -> LoadOptions {
    LoadOptions {
        ort_library: ort_lib.map(Path::to_path_buf),
        ..LoadOptions::default()
    }
}

/// One graph of a bundle opened on its own (role's graph, or one of its variants).
pub fn open_graph(
    bundle_dir: &Path,
    role: &str,
    variant: Option<&str>,
    ort_lib: Option<&Path>,
) -> Result<LoadedGraph> {
    let bundle = Bundle::open(bundle_dir)?;
    Ok(bundle.open_graph(role, variant, &load_options(ort_lib))?)
}

/// Bytes of a graph's files (the ONNX file and its external data).
pub fn graph_bytes(bundle_dir: &Path, role: &str, variant: Option<&str>) -> Result<u64> {
    let bundle = Bundle::open(bundle_dir)?;
    let m = &bundle.manifest;
    let spec = match variant {
        None => m.graphs.get(role),
        Some(v) => m.variants.get(role).and_then(|vs| vs.get(v)),
    }
    .ok_or_else(|| {
        BenchError::invalid(
            format!("bundle {}", bundle_dir.display()),
            format!("a graph for role {role} variant {variant:?}"),
            "none",
        )
    })?;
    let mut total = 0;
    for file in std::iter::once(&spec.file).chain(spec.data_files.iter().map(|d| &d.file)) {
        let p = bundle_dir.join(file);
        total += std::fs::metadata(&p)
            .map_err(|e| BenchError::io(&p, "cannot stat", e))?
            .len();
    }
    Ok(total)
}

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct GenerationResult {
    /// `fp32` or the variant's name.
    pub variant: String,
    pub prompt_tokens: usize,
    pub generated_tokens: usize,
    /// Decoder calls after the prefill.
    pub decode_steps: usize,
    pub prefill_ms: f64,
    pub decode_ms: f64,
    pub decode_tokens_per_s: f64,
    pub reps: usize,
    pub weight_bytes: u64,
    pub text: String,
    /// The episode's second question (the dialogue now has the first question and its answer):
    /// its prompt tokens, its prefill from scratch, and its prefill reusing the first question's
    /// keys and values (`reuse_prompt`, as the navigator asks), with the tokens that came from them.
    /// Absent (0) in reports from before session 8.
    #[serde(default)]
    pub follow_up_prompt_tokens: usize,
    #[serde(default)]
    pub follow_up_prefill_ms: f64,
    #[serde(default)]
    pub follow_up_reused_prefill_ms: f64,
    #[serde(default)]
    pub follow_up_reused_tokens: usize,
}

/// The navigator's question prompt for a typical situation of `instruction`, as the AerialVLA
/// pipeline fills it. The manifest's `question_prefix` is left out: started with it, the decoder
/// ends its question after a few tokens, too few decode steps to time.
pub fn question_prompt(bundle: &Bundle, instruction: &str) -> String {
    question_prompt_after(bundle, &Dialogue::new(instruction))
}

/// [`question_prompt`] with the transcript of `dialogue` (its earlier questions and answers).
pub fn question_prompt_after(bundle: &Bundle, dialogue: &Dialogue) -> String {
    let instruction = &dialogue.instruction;
    let template = bundle
        .manifest
        .generation
        .as_ref()
        .and_then(|g| g.question_prompt.clone())
        .unwrap_or_else(|| "Instruction: {instruction}\nDialogue so far:\n{dialogue}\nSituation: {situation}\nAsk the commander one short question about where to fly next.".into());
    template
        .replace("{instruction}", instruction.trim())
        .replace("{dialogue}", &dialogue.transcript())
        .replace(
            "{situation}",
            "step 4, altitude 90 m, heading 289 degrees, estimated progress 49%",
        )
}

/// Greedy question generation with the decoder (`variant` None = the manifest's graph): medians of
/// `reps` runs after one warm-up run.
pub fn bench_generation(
    bundle_dir: &Path,
    variant: Option<&str>,
    ort_lib: Option<&Path>,
    instruction: &str,
    max_tokens: usize,
    reps: usize,
) -> Result<GenerationResult> {
    let bundle = Bundle::open(bundle_dir)?;
    let graph = bundle.open_graph("decoder", variant, &load_options(ort_lib))?;
    let prompt_text = question_prompt(&bundle, instruction);
    let loaded = LoadedBundle::from_graphs(
        bundle,
        BTreeMap::from([("decoder".to_string(), Arc::new(graph))]),
    );
    let generator = Generator::new(&loaded)?;
    let prompt = generator.chat_prompt(&[ChatMessage::new("user", &prompt_text)])?;
    let params = GenerateParams {
        max_tokens,
        sampling: Sampling::Greedy,
        reuse_prompt: false,
    };
    let mut last = generator.generate(&prompt, &params)?;
    let (mut prefill, mut decode, mut rate) = (Vec::new(), Vec::new(), Vec::new());
    for _ in 0..reps.max(1) {
        last = generator.generate(&prompt, &params)?;
        let steps = last
            .tokens
            .len()
            .saturating_sub(usize::from(last.stop_reason != StopReason::StopToken));
        prefill.push(last.prefill_ms);
        decode.push(last.decode_ms);
        if steps > 0 && last.decode_ms > 0.0 {
            rate.push(steps as f64 / last.decode_ms * 1e3);
        }
    }
    let decode_steps = last
        .tokens
        .len()
        .saturating_sub(usize::from(last.stop_reason != StopReason::StopToken));

    let mut dialogue = Dialogue::new(instruction);
    dialogue.turns.push(Turn {
        question: "Where is the next destination?".into(),
        answer: "Fly north past the pond, then turn left at the red-roofed warehouse.".into(),
        step: 3,
    });
    let follow_up = generator.chat_prompt(&[ChatMessage::new(
        "user",
        &question_prompt_after(&loaded.bundle, &dialogue),
    )])?;
    let reuse = GenerateParams {
        reuse_prompt: true,
        ..params
    };
    let (mut cold, mut warm, mut reused) = (Vec::new(), Vec::new(), 0);
    let mut follow_up_tokens = 0;
    for _ in 0..reps.max(1) {
        let c = generator.generate(&follow_up, &params)?;
        cold.push(c.prefill_ms);
        follow_up_tokens = c.prompt_tokens;
        // The first question only fills the cache (kept after its prefill): one token is enough.
        generator.generate(
            &prompt,
            &GenerateParams {
                max_tokens: 1,
                ..reuse
            },
        )?;
        let w = generator.generate(&follow_up, &reuse)?;
        warm.push(w.prefill_ms);
        reused = w.reused_prompt_tokens;
    }
    generator.clear_prompt_cache();
    Ok(GenerationResult {
        variant: variant.unwrap_or("fp32").to_string(),
        prompt_tokens: last.prompt_tokens,
        generated_tokens: last.tokens.len(),
        decode_steps,
        prefill_ms: median(&prefill).unwrap_or(0.0),
        decode_ms: median(&decode).unwrap_or(0.0),
        decode_tokens_per_s: median(&rate).unwrap_or(0.0),
        reps: reps.max(1),
        weight_bytes: graph_bytes(bundle_dir, "decoder", variant)?,
        text: last.text,
        follow_up_prompt_tokens: follow_up_tokens,
        follow_up_prefill_ms: median(&cold).unwrap_or(0.0),
        follow_up_reused_prefill_ms: median(&warm).unwrap_or(0.0),
        follow_up_reused_tokens: reused,
    })
}

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct VisionTiming {
    pub batch: usize,
    pub median_ms: f64,
    pub min_ms: f64,
}

/// Median time of the vision graph `graph` alone on `batch` copies of `view` (preprocessed as the
/// graph's manifest entry says), `reps` runs after two warm-up runs.
pub fn bench_vision(
    graph: &LoadedGraph,
    view: &ImageView<'_>,
    batch: usize,
    reps: usize,
) -> Result<VisionTiming> {
    let pp = graph.spec.preprocess.clone().ok_or_else(|| {
        BenchError::invalid(
            format!("role {}", graph.role),
            "a `preprocess` entry",
            "none",
        )
    })?;
    let mut one = Vec::new();
    preprocess_into(view, &pp, &mut one);
    let pixels: Vec<f32> = one
        .iter()
        .copied()
        .cycle()
        .take(one.len() * batch)
        .collect();
    let input = Tensor::f32([batch, 3, pp.height as usize, pp.width as usize], pixels);
    for _ in 0..2 {
        graph.run(&[("pixel_values", &input)])?;
    }
    let mut times = Vec::with_capacity(reps);
    for _ in 0..reps.max(1) {
        let t0 = Instant::now();
        graph.run(&[("pixel_values", &input)])?;
        times.push(t0.elapsed().as_secs_f64() * 1e3);
    }
    Ok(VisionTiming {
        batch,
        median_ms: median(&times).unwrap_or(0.0),
        min_ms: times.iter().copied().fold(f64::INFINITY, f64::min),
    })
}
