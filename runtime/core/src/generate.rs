//! Text generation with the bundle's decoder: tokenize, prefill the prompt once, then decode token by
//! token. Greedy or seeded top-k / top-p sampling, stop tokens, a token budget, and the chat
//! template shipped in the bundle. On request the key/value cache of the last prompt is kept, so
//! that a prompt starting with the same tokens (the next question of an episode repeats the
//! template, the instruction and the dialogue so far) only prefills what is new.
//!
//! While decoding, the key/value cache stays in place: one buffer per layer and part, as long as the
//! generation can need, bound (an ONNX Runtime IoBinding) as both the layer's `past` input and its
//! `present` output. The layer's attention node (`com.microsoft.GroupQueryAttention`, or aeronav's
//! `ai.aeronav.CachedAttention` in the 4-bit aeronav decoders) then sees one buffer and writes only the new
//! token's key and value, where a `present` of its own would be a copy of the whole cache for every
//! layer and token. The manifest says whether its decoders do that (`generation.cache_in_place`);
//! without it, each `present` is passed in as the next token's `past`.

use std::borrow::Cow;
use std::path::PathBuf;
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::{Arc, Mutex};
use std::time::Instant;

use ort::session::{IoBinding, SessionInputValue};
use ort::value::{DynValue, Tensor as OrtTensor};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use serde::Serialize;
use tokenizers::Tokenizer;

use crate::bundle::{LoadedBundle, LoadedGraph};
use crate::error::{Error, Result};
use crate::manifest::{Dim, GenerationSpec};

#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Sampling {
    Greedy,
    /// Temperature, then the `top_k` most likely tokens (0 = all), then the smallest set whose
    /// probability reaches `top_p`; drawn from a ChaCha8 generator seeded with `seed`.
    TopKTopP {
        temperature: f32,
        top_k: usize,
        top_p: f32,
        seed: u64,
    },
}

#[derive(Debug, Clone, Copy, PartialEq)]
pub struct GenerateParams {
    pub max_tokens: usize,
    pub sampling: Sampling,
    /// Start from the keys and values of the last prompt generated with this set, as far as the
    /// two prompts share their first tokens, and keep this prompt's for the next. The logits can
    /// then differ from a full prefill's in the last bits (other kernel shapes), so the output is
    /// reproducible only without it: off by default.
    pub reuse_prompt: bool,
}

impl Default for GenerateParams {
    fn default() -> Self {
        GenerateParams {
            max_tokens: 64,
            sampling: Sampling::Greedy,
            reuse_prompt: false,
        }
    }
}

#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize)]
#[serde(rename_all = "snake_case")]
pub enum StopReason {
    StopToken,
    MaxTokens,
    ContextFull,
}

#[derive(Debug, Clone, Serialize)]
pub struct Generation {
    pub text: String,
    pub tokens: Vec<u32>,
    pub prompt_tokens: usize,
    /// Prompt tokens dropped from the front because prompt + budget exceeded the context.
    pub truncated_tokens: usize,
    pub stop_reason: StopReason,
    /// Prompt tokens whose keys and values came from the previous prompt's cache (not prefilled).
    pub reused_prompt_tokens: usize,
    pub prefill_ms: f64,
    pub decode_ms: f64,
    /// Whether the decoded tokens ran with the key/value cache in place (see the module's doc);
    /// false when it was off or nothing was decoded after the prompt.
    pub cache_in_place: bool,
}

#[derive(Debug, Clone, Serialize)]
pub struct ChatMessage {
    pub role: String,
    pub content: String,
}

impl ChatMessage {
    pub fn new(role: &str, content: &str) -> ChatMessage {
        ChatMessage {
            role: role.into(),
            content: content.into(),
        }
    }
}

/// The decoder of a loaded bundle with its tokenizer and generation settings.
pub struct Generator {
    graph: Arc<LoadedGraph>,
    tokenizer: Tokenizer,
    tokenizer_path: PathBuf,
    spec: GenerationSpec,
    layers: usize,
    kv_heads: usize,
    head_dim: usize,
    has_position_ids: bool,
    stop_ids: Vec<u32>,
    prompt_cache: Mutex<Option<PromptCache>>,
    /// Whether decoding binds the cache in place: the manifest's `generation.cache_in_place`
    /// until [`Generator::set_cache_in_place`] changes it.
    cache_in_place: AtomicBool,
}

/// The keys and values of the last prompt after its prefill: per layer, key then value, each
/// `[kv_heads, ids.len(), head_dim]` (batch 1).
struct PromptCache {
    ids: Vec<u32>,
    kv: Vec<Vec<f32>>,
}

fn role_err(bundle: &LoadedBundle, message: String) -> Error {
    Error::Role {
        bundle: bundle.bundle.dir.clone(),
        role: "decoder".into(),
        message,
    }
}

impl Generator {
    pub fn new(bundle: &LoadedBundle) -> Result<Generator> {
        let graph = bundle.graph("decoder")?;
        let tok_spec = bundle
            .bundle
            .manifest
            .tokenizers
            .get("decoder")
            .ok_or_else(|| {
                role_err(
                    bundle,
                    "expected `tokenizers.decoder` in the manifest, found none".into(),
                )
            })?;
        let tokenizer_path = bundle.bundle.dir.join(&tok_spec.file);
        let tokenizer = match bundle.take_parsed_tokenizer("decoder") {
            Some(t) => t,
            None => Tokenizer::from_file(&tokenizer_path).map_err(|e| Error::Tokenizer {
                path: tokenizer_path.clone(),
                message: e.to_string(),
            })?,
        };
        let spec = bundle
            .bundle
            .manifest
            .generation
            .clone()
            .unwrap_or(GenerationSpec {
                chat_template: None,
                bos_token_id: None,
                eos_token_ids: Vec::new(),
                context_length: None,
                question_prompt: None,
                question_prefix: None,
                cache_in_place: false,
            });
        let layers = graph
            .spec
            .inputs
            .iter()
            .filter(|t| t.name.starts_with("past_key_values.") && t.name.ends_with(".key"))
            .count();
        let first = graph
            .spec
            .inputs
            .iter()
            .find(|t| t.name == "past_key_values.0.key")
            .ok_or_else(|| {
                role_err(
                    bundle,
                    "expected input `past_key_values.0.key`, found none".into(),
                )
            })?;
        let fixed = |axis: usize| {
            match first.shape.get(axis) {
            Some(Dim::Fixed(n)) if *n > 0 => Ok(*n as usize),
            other => Err(role_err(
                bundle,
                format!(
                    "input `past_key_values.0.key`: expected a fixed size on axis {axis} ([batch, kv_heads, past, head_dim]), found {other:?}"
                ),
            )),
        }
        };
        let (kv_heads, head_dim) = (fixed(1)?, fixed(3)?);
        let mut stop_ids = spec.eos_token_ids.clone();
        for special in ["<|im_end|>", "<|endoftext|>"] {
            if let Some(id) = tokenizer.token_to_id(special) {
                if !stop_ids.contains(&id) {
                    stop_ids.push(id);
                }
            }
        }
        let cache_in_place = AtomicBool::new(spec.cache_in_place);
        Ok(Generator {
            has_position_ids: graph.spec.inputs.iter().any(|t| t.name == "position_ids"),
            graph,
            tokenizer,
            tokenizer_path,
            spec,
            layers,
            kv_heads,
            head_dim,
            stop_ids,
            prompt_cache: Mutex::new(None),
            cache_in_place,
        })
    }

    /// Forgets the last prompt's keys and values: the next generation prefills its whole prompt.
    pub fn clear_prompt_cache(&self) {
        *self.prompt_cache.lock().unwrap_or_else(|p| p.into_inner()) = None;
    }

    pub fn tokenizer(&self) -> &Tokenizer {
        &self.tokenizer
    }

    pub fn spec(&self) -> &GenerationSpec {
        &self.spec
    }

    pub fn stop_ids(&self) -> &[u32] {
        &self.stop_ids
    }

    /// Renders messages with the bundle's chat template, ending with the assistant's turn.
    pub fn chat_prompt(&self, messages: &[ChatMessage]) -> Result<String> {
        let template = self.spec.chat_template.as_deref().ok_or_else(|| Error::Role {
            bundle: self.graph.path.clone(),
            role: "decoder".into(),
            message: "expected `generation.chat_template` in the manifest for chat prompts, found none".into(),
        })?;
        let mut env = minijinja::Environment::new();
        let render_err = |e: minijinja::Error| Error::InvalidInput {
            what: "generation.chat_template".into(),
            expected: "a template minijinja can render".into(),
            found: e.to_string(),
        };
        env.add_template("chat", template).map_err(render_err)?;
        let token = |id: Option<u32>| {
            id.and_then(|i| self.tokenizer.id_to_token(i))
                .unwrap_or_default()
        };
        env.get_template("chat")
            .and_then(|t| {
                t.render(minijinja::context! {
                    messages => messages,
                    add_generation_prompt => true,
                    bos_token => token(self.spec.bos_token_id),
                    eos_token => token(self.spec.eos_token_ids.first().copied()),
                })
            })
            .map_err(render_err)
    }

    pub fn encode(&self, text: &str) -> Result<Vec<u32>> {
        self.tokenizer
            .encode(text, false)
            .map(|e| e.get_ids().to_vec())
            .map_err(|e| Error::Tokenizer {
                path: self.tokenizer_path.clone(),
                message: e.to_string(),
            })
    }

    pub fn decode(&self, ids: &[u32]) -> Result<String> {
        self.tokenizer
            .decode(ids, true)
            .map_err(|e| Error::Tokenizer {
                path: self.tokenizer_path.clone(),
                message: e.to_string(),
            })
    }

    pub fn generate(&self, prompt: &str, params: &GenerateParams) -> Result<Generation> {
        let ids = self.encode(prompt)?;
        self.generate_ids(&ids, params)
    }

    /// Generates from token ids. When prompt + budget exceed the context, the oldest prompt tokens
    /// are dropped (the end of a prompt is what the answer depends on).
    pub fn generate_ids(&self, prompt: &[u32], params: &GenerateParams) -> Result<Generation> {
        if prompt.is_empty() {
            return Err(Error::InvalidInput {
                what: "generation prompt".into(),
                expected: "at least one token".into(),
                found: "an empty prompt".into(),
            });
        }
        let context = self.spec.context_length.unwrap_or(usize::MAX);
        let budget = params.max_tokens.min(context.saturating_sub(1));
        let keep = context.saturating_sub(budget).max(1).min(prompt.len());
        let truncated = prompt.len() - keep;
        let prompt = &prompt[truncated..];

        let mut rng = match params.sampling {
            Sampling::TopKTopP { seed, .. } => Some(ChaCha8Rng::seed_from_u64(seed)),
            Sampling::Greedy => None,
        };
        let mut session = self.graph.session.lock().unwrap_or_else(|p| p.into_inner());
        let t0 = Instant::now();
        let mut cache = self.prompt_cache.lock().unwrap_or_else(|p| p.into_inner());
        if !params.reuse_prompt {
            *cache = None;
        }
        // At least the last prompt token is run: its logits pick the first generated token.
        let reused = cache.as_ref().map_or(0, |c| {
            c.ids
                .iter()
                .zip(prompt)
                .take_while(|(a, b)| a == b)
                .count()
                .min(prompt.len() - 1)
        });
        let past = match cache.as_ref() {
            Some(c) if reused > 0 => self.cached_past(c, reused)?,
            _ => self.empty_past()?,
        };
        let input: Vec<i64> = prompt[reused..].iter().map(|&t| t as i64).collect();
        let (mut logits, past) = self.step(&mut session, &input, reused, past)?;
        if params.reuse_prompt {
            *cache = Some(PromptCache {
                ids: prompt.to_vec(),
                kv: self.copy_kv(&past, prompt.len())?,
            });
        }
        drop(cache);
        let prefill_ms = t0.elapsed().as_secs_f64() * 1e3;
        let t1 = Instant::now();
        let mut tokens = Vec::new();
        let mut stop_reason = StopReason::MaxTokens;
        let mut position = prompt.len();
        // The cache in place, bound before the first decoded token from the prompt's `present`.
        let mut bound: Option<IoBinding> = None;
        let mut past = Some(past);
        while tokens.len() < budget {
            let next = pick(&logits, params.sampling, rng.as_mut());
            if self.stop_ids.contains(&next) {
                stop_reason = StopReason::StopToken;
                break;
            }
            tokens.push(next);
            if tokens.len() == budget {
                break;
            }
            if position + 1 >= context {
                stop_reason = StopReason::ContextFull;
                break;
            }
            if bound.is_none() && self.cache_in_place.load(Ordering::Relaxed) {
                if let Some(p) = past.take() {
                    bound =
                        Some(self.bind_cache(&mut session, &p, position, prompt.len() + budget)?);
                }
            }
            logits = match (bound.as_mut(), past.take()) {
                (Some(binding), _) => self.bound_step(&mut session, binding, next, position)?,
                (None, p) => {
                    // Without the binding, `past` is the last call's `present`, always there.
                    let p = p.unwrap_or_default();
                    let (l, presents) = self.step(&mut session, &[next as i64], position, p)?;
                    past = Some(presents);
                    l
                }
            };
            position += 1;
        }
        let decode_ms = t1.elapsed().as_secs_f64() * 1e3;
        Ok(Generation {
            text: self.decode(&tokens)?,
            tokens,
            prompt_tokens: prompt.len(),
            truncated_tokens: truncated,
            stop_reason,
            reused_prompt_tokens: reused,
            prefill_ms,
            decode_ms,
            cache_in_place: bound.is_some(),
        })
    }

    /// Turns the decoded tokens' cache in place on or off for this generator's later calls (the
    /// manifest's `generation.cache_in_place` until then; see the module's doc). Both ways give
    /// the same tokens; off is for comparing them. On for a decoder that cannot take it, the first
    /// decoded token fails with ONNX Runtime's error, which names the manifest's field.
    pub fn set_cache_in_place(&self, on: bool) {
        self.cache_in_place.store(on, Ordering::Relaxed);
    }

    /// A binding for decoding with the cache in place: per layer and part, a buffer of `capacity`
    /// positions that starts with `past`'s `len` ones (zeros after them), bound as both
    /// `past_key_values.*` and `present.*`; `logits` into memory of ONNX Runtime's for each call.
    fn bind_cache(
        &self,
        session: &mut ort::session::Session,
        past: &[DynValue],
        len: usize,
        capacity: usize,
    ) -> Result<IoBinding> {
        let (heads, dim) = (self.kv_heads, self.head_dim);
        let mut binding = session.create_binding().map_err(|e| self.ort_err(e))?;
        for (i, value) in past.iter().enumerate() {
            let data = self.present_data(value, len)?;
            let mut buffer = OrtTensor::<f32>::new(session.allocator(), [1, heads, capacity, dim])
                .map_err(|e| self.ort_err(e))?;
            let (_, cache) = buffer.extract_tensor_mut();
            for (h, rows) in cache.chunks_exact_mut(capacity * dim).enumerate() {
                rows[..len * dim].copy_from_slice(&data[h * len * dim..(h + 1) * len * dim]);
                rows[len * dim..].fill(0.0);
            }
            binding
                .bind_input(kv_name("past_key_values", i), &buffer)
                .and_then(|()| binding.bind_output(kv_name("present", i), buffer))
                .map_err(|e| self.ort_err(e))?;
        }
        let memory = session.allocator().memory_info().clone();
        binding
            .bind_output_to_device("logits", &memory)
            .map_err(|e| self.ort_err(e))?;
        Ok(binding)
    }

    /// One decoded token through the bound cache: token `id` at `position`; its logits.
    fn bound_step(
        &self,
        session: &mut ort::session::Session,
        binding: &mut IoBinding,
        id: u32,
        position: usize,
    ) -> Result<Vec<f32>> {
        let tensor = |shape: [usize; 2], v: Vec<i64>| {
            OrtTensor::from_array((shape, v)).map_err(|e| self.ort_err(e))
        };
        let total = position + 1;
        let mut inputs = vec![
            ("input_ids", tensor([1, 1], vec![id as i64])?),
            ("attention_mask", tensor([1, total], vec![1; total])?),
        ];
        if self.has_position_ids {
            inputs.push(("position_ids", tensor([1, 1], vec![position as i64])?));
        }
        for (name, value) in &inputs {
            binding
                .bind_input(*name, value)
                .map_err(|e| self.ort_err(e))?;
        }
        let outputs = session.run_binding(binding).map_err(|e| {
            Error::ort(
                format!(
                    "running the decoder ({}) with its cache in place, as the manifest's \
                     `generation.cache_in_place` says it can",
                    self.graph.path.display()
                ),
                e,
            )
        })?;
        self.last_logits(&outputs, 1)
    }

    /// The logits of the last of `n` input positions, from a decoder call's outputs.
    fn last_logits(&self, outputs: &ort::session::SessionOutputs, n: usize) -> Result<Vec<f32>> {
        let logits = outputs
            .get("logits")
            .ok_or_else(|| Error::Ort {
                context: "decoder".into(),
                message: "no `logits` output".into(),
            })?
            .try_extract_tensor::<f32>()
            .map_err(|e| self.ort_err(e))?;
        // [batch, seq, vocab] or, for a graph that computes only the last position's, [batch, 1, vocab].
        let vocab = *logits.0.last().unwrap_or(&0) as usize;
        let rows = logits.1.len().checked_div(vocab).unwrap_or(0);
        if rows == 0 || rows > n {
            return Err(Error::Ort {
                context: format!("decoder ({})", self.graph.path.display()),
                message: format!(
                    "`logits` has shape {:?}, expected [1, {n} or 1, vocab]",
                    &logits.0[..]
                ),
            });
        }
        Ok(logits.1[(rows - 1) * vocab..rows * vocab].to_vec())
    }

    fn ort_err(&self, e: ort::Error) -> Error {
        Error::ort(
            format!("running the decoder ({})", self.graph.path.display()),
            e,
        )
    }

    fn empty_past(&self) -> Result<Vec<DynValue>> {
        (0..2 * self.layers)
            .map(|_| {
                OrtTensor::from_array((
                    [1usize, self.kv_heads, 0, self.head_dim],
                    Vec::<f32>::new(),
                ))
                .map(|t| t.into_dyn())
                .map_err(|e| self.ort_err(e))
            })
            .collect()
    }

    /// The cache's keys and values of its first `len` positions, as decoder inputs.
    fn cached_past(&self, cache: &PromptCache, len: usize) -> Result<Vec<DynValue>> {
        let (heads, dim, cached) = (self.kv_heads, self.head_dim, cache.ids.len());
        cache
            .kv
            .iter()
            .map(|kv| {
                let mut data = Vec::with_capacity(heads * len * dim);
                for h in 0..heads {
                    let at = h * cached * dim;
                    data.extend_from_slice(&kv[at..at + len * dim]);
                }
                OrtTensor::from_array(([1usize, heads, len, dim], data))
                    .map(|t| t.into_dyn())
                    .map_err(|e| self.ort_err(e))
            })
            .collect()
    }

    /// A copy of the decoder's `present` values after `len` positions, checked against the
    /// cache's layout.
    fn copy_kv(&self, present: &[DynValue], len: usize) -> Result<Vec<Vec<f32>>> {
        present
            .iter()
            .map(|v| self.present_data(v, len).map(<[f32]>::to_vec))
            .collect()
    }

    /// A `present` value's floats, `[1, kv_heads, len, head_dim]`, checked against that shape.
    fn present_data<'v>(&self, value: &'v DynValue, len: usize) -> Result<&'v [f32]> {
        let expected = [1, self.kv_heads as i64, len as i64, self.head_dim as i64];
        let (shape, data) = value
            .try_extract_tensor::<f32>()
            .map_err(|e| self.ort_err(e))?;
        if shape[..] != expected {
            return Err(Error::Ort {
                context: format!("decoder ({})", self.graph.path.display()),
                message: format!(
                    "a `present` value has shape {:?}, expected {expected:?}",
                    &shape[..]
                ),
            });
        }
        Ok(data)
    }

    /// One decoder call over `ids` at positions `start..`, with `past` (key, value per layer).
    fn step(
        &self,
        session: &mut ort::session::Session,
        ids: &[i64],
        start: usize,
        past: Vec<DynValue>,
    ) -> Result<(Vec<f32>, Vec<DynValue>)> {
        let n = ids.len();
        let total = start + n;
        let mut inputs: Vec<(Cow<'static, str>, SessionInputValue<'static>)> =
            Vec::with_capacity(3 + past.len());
        let t = |shape: [usize; 2], v: Vec<i64>| -> Result<SessionInputValue<'static>> {
            Ok(OrtTensor::from_array((shape, v))
                .map_err(|e| self.ort_err(e))?
                .into_dyn()
                .into())
        };
        inputs.push(("input_ids".into(), t([1, n], ids.to_vec())?));
        inputs.push(("attention_mask".into(), t([1, total], vec![1; total])?));
        if self.has_position_ids {
            inputs.push((
                "position_ids".into(),
                t([1, n], (start as i64..total as i64).collect())?,
            ));
        }
        for (i, value) in past.into_iter().enumerate() {
            inputs.push((kv_name("past_key_values", i).into(), value.into()));
        }
        let mut outputs = session.run(inputs).map_err(|e| self.ort_err(e))?;
        let last = self.last_logits(&outputs, n)?;
        let mut presents = Vec::with_capacity(2 * self.layers);
        for i in 0..2 * self.layers {
            let name = kv_name("present", i);
            presents.push(outputs.remove(&name).ok_or_else(|| Error::Ort {
                context: "decoder".into(),
                message: format!("no `{name}` output"),
            })?);
        }
        Ok((last, presents))
    }
}

/// The name of the `i`-th cache value of a decoder's inputs or outputs: layer `i / 2`, the key for
/// even `i` and the value for odd.
fn kv_name(prefix: &str, i: usize) -> String {
    let part = if i.is_multiple_of(2) { "key" } else { "value" };
    format!("{prefix}.{}.{part}", i / 2)
}

fn argmax(v: &[f32]) -> u32 {
    let mut best = 0;
    for (i, x) in v.iter().enumerate() {
        if *x > v[best] {
            best = i;
        }
    }
    best as u32
}

/// Chooses the next token. Ties in greedy decoding go to the lowest id, as numpy's argmax does.
pub fn pick(logits: &[f32], sampling: Sampling, rng: Option<&mut ChaCha8Rng>) -> u32 {
    let (
        Sampling::TopKTopP {
            temperature,
            top_k,
            top_p,
            ..
        },
        Some(rng),
    ) = (sampling, rng)
    else {
        return argmax(logits);
    };
    if temperature <= 0.0 {
        return argmax(logits);
    }
    let mut idx: Vec<usize> = (0..logits.len()).collect();
    idx.sort_by(|&a, &b| logits[b].total_cmp(&logits[a]).then(a.cmp(&b)));
    if top_k > 0 {
        idx.truncate(top_k);
    }
    let max = logits[idx[0]];
    let mut probs: Vec<f64> = idx
        .iter()
        .map(|&i| (((logits[i] - max) / temperature) as f64).exp())
        .collect();
    let sum: f64 = probs.iter().sum();
    probs.iter_mut().for_each(|p| *p /= sum);
    let mut cut = probs.len();
    let mut acc = 0.0;
    for (i, p) in probs.iter().enumerate() {
        acc += p;
        if acc >= top_p as f64 {
            cut = i + 1;
            break;
        }
    }
    let total: f64 = probs[..cut].iter().sum();
    let mut r = rng.random::<f64>() * total;
    for (i, p) in probs[..cut].iter().enumerate() {
        if r < *p {
            return idx[i] as u32;
        }
        r -= p;
    }
    idx[cut - 1] as u32
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn greedy_takes_the_first_maximum() {
        assert_eq!(pick(&[0.1, 2.0, 2.0, -1.0], Sampling::Greedy, None), 1);
    }

    #[test]
    fn top_k_one_is_greedy_and_top_p_limits_the_support() {
        let logits = [0.0, 3.0, 1.0, 2.9];
        let mut rng = ChaCha8Rng::seed_from_u64(1);
        let k1 = Sampling::TopKTopP {
            temperature: 1.0,
            top_k: 1,
            top_p: 1.0,
            seed: 1,
        };
        for _ in 0..20 {
            assert_eq!(pick(&logits, k1, Some(&mut rng)), 1);
        }
        // p(1) ≈ 0.49, p(3) ≈ 0.44: top_p = 0.9 keeps exactly tokens 1 and 3.
        let nucleus = Sampling::TopKTopP {
            temperature: 1.0,
            top_k: 0,
            top_p: 0.9,
            seed: 1,
        };
        let mut seen = [0usize; 4];
        for _ in 0..400 {
            seen[pick(&logits, nucleus, Some(&mut rng)) as usize] += 1;
        }
        assert_eq!(seen[0] + seen[2], 0, "{seen:?}");
        assert!(seen[1] > 100 && seen[3] > 100, "{seen:?}");
    }

    #[test]
    fn the_same_seed_draws_the_same_tokens() {
        let logits: Vec<f32> = (0..50).map(|i| ((i * 37) % 11) as f32 * 0.3).collect();
        let s = Sampling::TopKTopP {
            temperature: 0.8,
            top_k: 20,
            top_p: 0.95,
            seed: 42,
        };
        let draw = || {
            let mut rng = ChaCha8Rng::seed_from_u64(42);
            (0..30)
                .map(|_| pick(&logits, s, Some(&mut rng)))
                .collect::<Vec<_>>()
        };
        assert_eq!(draw(), draw());
    }
}
