//! The frozen encoders as the pipelines use them: pixels → (projected) visual tokens, and text →
//! contextual states with their mask or one sentence embedding.

use std::path::PathBuf;
use std::sync::{mpsc, Arc, Mutex};

use tokenizers::{Tokenizer, TruncationDirection, TruncationParams, TruncationStrategy};

use crate::bundle::{LoadedBundle, LoadedGraph};
use crate::error::{Error, Result};
use crate::image::{preprocess_to, ImageView};
use crate::manifest::ImagePreprocess;
use crate::tensor::{Input, Tensor, TensorData};

/// Encodes images with a vision-role graph and, when given, the projector.
pub struct VisionEncoder {
    /// The whole vision graph, or its stem when `trunk` is set.
    vision: Arc<LoadedGraph>,
    /// The rest of a split vision graph ([`VisionEncoder::split`]), run once per batch.
    trunk: Option<Arc<LoadedGraph>>,
    projector: Option<Arc<LoadedGraph>>,
    preprocess: ImagePreprocess,
    pixels: Vec<f32>,
    /// At most this many images go through the vision graph in one call: ONNX Runtime's
    /// activation memory grows with the batch, much faster than the batch saves time.
    images_per_call: usize,
    /// The second lane of a side-by-side encoder ([`VisionEncoder::side_by_side`]).
    helper: Option<HelperLane>,
}

/// How long the second lane's thread polls for its next images before it sleeps. A thread woken
/// from sleep on a core that sat idle starts its image late, and the step waits for it
/// (bench/README.md, "Session 25"). ONNX Runtime's pool worker spins for about 60 ms after each run
/// on the same grounds (`bench/python/pool_spin.py`); a CityNav step that runs side by side leaves
/// that pool idle.
const LANE_SPIN: std::time::Duration = std::time::Duration::from_millis(30);

/// The second core's lane of a side-by-side encoder: a thread of its own that runs single-threaded
/// sessions of the vision graph (and the projector) of its own on the pixels it is sent.
struct HelperLane {
    jobs: Option<mpsc::Sender<Tensor>>,
    /// The tokens of each job, with its pixel buffer for the next one.
    results: mpsc::Receiver<(Result<Tensor>, Tensor)>,
    thread: Option<std::thread::JoinHandle<()>>,
    pixels: Vec<f32>,
}

impl HelperLane {
    fn start(vision: Arc<LoadedGraph>, projector: Option<Arc<LoadedGraph>>) -> Result<HelperLane> {
        let (jobs, inbox) = mpsc::channel::<Tensor>();
        let (outbox, results) = mpsc::channel();
        let thread = std::thread::Builder::new()
            .name("aeronav-vision-lane".into())
            .spawn(move || {
                let mut next = inbox.recv();
                while let Ok(pixels) = next {
                    let tokens = encode_pixels(&vision, projector.as_deref(), &pixels);
                    if outbox.send((tokens, pixels)).is_err() {
                        break;
                    }
                    let idle = std::time::Instant::now();
                    next = loop {
                        match inbox.try_recv() {
                            Ok(job) => break Ok(job),
                            Err(mpsc::TryRecvError::Disconnected) => break Err(mpsc::RecvError),
                            Err(mpsc::TryRecvError::Empty) if idle.elapsed() < LANE_SPIN => {
                                std::hint::spin_loop()
                            }
                            Err(mpsc::TryRecvError::Empty) => break inbox.recv(),
                        }
                    };
                }
            })
            .map_err(|e| Error::Ort {
                context: "starting the vision encoder's second lane".into(),
                message: format!("cannot start its thread: {e}"),
            })?;
        Ok(HelperLane {
            jobs: Some(jobs),
            results,
            thread: Some(thread),
            pixels: Vec::new(),
        })
    }

    fn stopped() -> Error {
        Error::Ort {
            context: "encoding images on the vision encoder's second lane".into(),
            message: "its thread stopped".into(),
        }
    }
}

impl Drop for HelperLane {
    fn drop(&mut self) {
        // A closed channel ends the thread's loop.
        drop(self.jobs.take());
        if let Some(thread) = self.thread.take() {
            let _ = thread.join();
        }
    }
}

/// Tokens of preprocessed `pixels` [n, 3, H, W]: the vision graph, then the projector when given,
/// which reads the tokens where ONNX Runtime wrote them.
fn encode_pixels(
    vision: &LoadedGraph,
    projector: Option<&LoadedGraph>,
    pixels: &Tensor,
) -> Result<Tensor> {
    let inputs = [("pixel_values", Input::Tensor(pixels))];
    match projector {
        Some(p) => vision.run_then(&inputs, "tokens", |shape, data| project(p, shape, data)),
        None => take(vision.run_inputs(&inputs)?, "tokens"),
    }
}

impl VisionEncoder {
    /// `role` is `vision` or `map_vision`; `projector` adds the projector graph after it.
    pub fn new(bundle: &LoadedBundle, role: &str, projector: bool) -> Result<VisionEncoder> {
        let vision = bundle.graph(role)?;
        let preprocess = vision.spec.preprocess.clone().ok_or_else(|| Error::Role {
            bundle: bundle.bundle.dir.clone(),
            role: role.into(),
            message: "expected a `preprocess` entry for an image graph, found none".into(),
        })?;
        Ok(VisionEncoder {
            vision,
            trunk: None,
            projector: if projector {
                Some(bundle.graph("projector")?)
            } else {
                None
            },
            preprocess,
            pixels: Vec::new(),
            images_per_call: usize::MAX,
            helper: None,
        })
    }

    /// Encodes a batch in two halves side by side, the first on the calling thread and the second
    /// on a thread of the encoder's own, each with single-threaded sessions of `role` (and the
    /// projector): the two lanes that the load opened ([`crate::bundle::LoadOptions::lanes`]).
    /// Each core then runs a whole image without waiting for the other at every operator, as one
    /// call on the shared pool of two threads does. The tokens are the same bit for bit.
    pub fn side_by_side(
        bundle: &LoadedBundle,
        role: &str,
        projector: bool,
    ) -> Result<VisionEncoder> {
        let second = |r: &str| -> Result<Arc<LoadedGraph>> {
            bundle.lanes(r)?.get(1).cloned().ok_or_else(|| Error::Role {
                bundle: bundle.bundle.dir.clone(),
                role: r.into(),
                message: "expected the role opened in two lanes (`LoadOptions::lanes`) for side-by-side encoding, found one session".into(),
            })
        };
        let helper_projector = match projector {
            true => Some(second("projector")?),
            false => None,
        };
        let mut encoder = VisionEncoder::new(bundle, role, projector)?;
        encoder.helper = Some(HelperLane::start(second(role)?, helper_projector)?);
        Ok(encoder)
    }

    /// Encodes with the vision graph in two parts: `vision_stem` on at most `images_per_call`
    /// images per call, then `vision_trunk` once on all of a batch's stem features. The stem's
    /// high-resolution activations are most of the graph's memory, and the trunk's small late
    /// layers are where one image leaves the two threads idle, so a batch takes about the time
    /// of one call for all of it at the memory of one image per call. The tokens are the
    /// whole graph's bit for bit (`tests/tests/vision_split.rs`).
    pub fn split(bundle: &LoadedBundle, projector: bool) -> Result<VisionEncoder> {
        let mut encoder = VisionEncoder::new(bundle, "vision_stem", projector)?;
        encoder.trunk = Some(bundle.graph("vision_trunk")?);
        Ok(encoder)
    }

    /// Whether this encoder runs a split vision graph ([`Self::split`]).
    pub fn is_split(&self) -> bool {
        self.trunk.is_some()
    }

    /// The first half of `images` on this thread, the rest on the helper lane, at the same time.
    fn encode_side_by_side(&mut self, images: &[ImageView<'_>]) -> Result<Tensor> {
        let (mine, theirs) = images.split_at(images.len().div_ceil(2));
        let helper = self.helper.as_mut().ok_or_else(HelperLane::stopped)?;
        let theirs = preprocess_into(&self.preprocess, theirs, std::mem::take(&mut helper.pixels));
        let jobs = helper.jobs.as_ref().ok_or_else(HelperLane::stopped)?;
        jobs.send(theirs).map_err(|_| HelperLane::stopped())?;
        let pixels = preprocess_into(&self.preprocess, mine, std::mem::take(&mut self.pixels));
        let first = encode_pixels(&self.vision, self.projector.as_deref(), &pixels);
        if let TensorData::F32(v) = pixels.data {
            self.pixels = v;
        }
        // Always collected, whatever this lane's result, so that no answer is left for the next call.
        let (rest, their_pixels) = helper.results.recv().map_err(|_| HelperLane::stopped())?;
        if let TensorData::F32(v) = their_pixels.data {
            helper.pixels = v;
        }
        append_images(reserve_images(first?, images.len()), rest?, "tokens")
    }

    /// Limits how many images one vision call encodes (at least 1); [`Self::encode_batch`]
    /// splits larger batches. The tokens are the same bit for bit: every image is computed
    /// on its own either way.
    pub fn with_images_per_call(mut self, n: usize) -> VisionEncoder {
        self.images_per_call = n.max(1);
        self
    }

    pub fn input_size(&self) -> (u32, u32) {
        (self.preprocess.width, self.preprocess.height)
    }

    /// Tokens [1, tokens, dim] of one image (projected when the encoder has a projector).
    pub fn encode(&mut self, image: &ImageView<'_>) -> Result<Tensor> {
        self.encode_batch(std::slice::from_ref(image))
    }

    /// Tokens [n, tokens, dim] of n images, in calls of at most `images_per_call` images, then
    /// through the projector as one batch.
    pub fn encode_batch(&mut self, images: &[ImageView<'_>]) -> Result<Tensor> {
        if images.len() >= 2 && self.helper.is_some() {
            return self.encode_side_by_side(images);
        }
        if !images.is_empty() && images.len() <= self.images_per_call && self.trunk.is_none() {
            if let Some(projector) = self.projector.clone() {
                // One call: the tokens go from ONNX Runtime's output to the projector uncopied.
                let pixels = self.preprocess_batch(images);
                let result = self.vision.run_then(
                    &[("pixel_values", Input::Tensor(&pixels))],
                    "tokens",
                    |shape, data| project(&projector, shape, data),
                );
                self.keep_pixels(pixels);
                return result;
            }
        }
        let first = self.first_part(images, None)?;
        self.finish(first)
    }

    /// The stem's features [n, C, H, W] of n images, in calls of at most `images_per_call`,
    /// after `before`'s (the stems of earlier images, to be finished in one batch with these).
    /// Only for a split encoder ([`Self::split`]).
    pub fn stems(&mut self, images: &[ImageView<'_>], before: Option<Tensor>) -> Result<Tensor> {
        self.require_split()?;
        self.first_part(images, before)
    }

    /// Tokens of the images whose [`Self::stems`] these are: the trunk over all of them in one
    /// call, then the projector. Only for a split encoder.
    pub fn finish_stems(&mut self, stems: Tensor) -> Result<Tensor> {
        self.require_split()?;
        self.finish(stems)
    }

    fn require_split(&self) -> Result<()> {
        match self.trunk {
            Some(_) => Ok(()),
            None => Err(Error::InvalidInput {
                what: "vision encoder".into(),
                expected: "the split vision graph (`vision_stem`, `vision_trunk`) for stems".into(),
                found: format!("the whole graph `{}`", self.vision.role),
            }),
        }
    }

    /// The first graph's output for `images` (tokens, or a split encoder's stems), appended to
    /// `before`.
    fn first_part(&mut self, images: &[ImageView<'_>], before: Option<Tensor>) -> Result<Tensor> {
        let name = match self.trunk {
            Some(_) => "stem",
            None => "tokens",
        };
        // Room for every image's outputs at once, so that the later calls only append.
        let mut outputs = before.map(|b| {
            let n = b.shape.first().copied().unwrap_or(0);
            reserve_images(b, n + images.len())
        });
        for chunk in images.chunks(self.images_per_call) {
            let part = self.run_vision(chunk, name)?;
            outputs = Some(match outputs {
                None => reserve_images(part, images.len()),
                Some(all) => append_images(all, part, name)?,
            });
        }
        outputs.ok_or_else(|| Error::InvalidInput {
            what: "images to encode".into(),
            expected: "at least one image".into(),
            found: "none".into(),
        })
    }

    /// Tokens from the first graph's output: through the trunk when split, then the projector
    /// (the trunk's tokens uncopied).
    fn finish(&mut self, first: Tensor) -> Result<Tensor> {
        match (&self.trunk, &self.projector) {
            (None, None) => Ok(first),
            (None, Some(p)) => take(p.run(&[("features", &first)])?, "embeddings"),
            (Some(trunk), None) => take(trunk.run(&[("stem", &first)])?, "tokens"),
            (Some(trunk), Some(p)) => trunk.run_then(
                &[("stem", Input::Tensor(&first))],
                "tokens",
                |shape, data| project(p, shape, data),
            ),
        }
    }

    /// The vision graph's (or the stem's) output `name` for n images, in one call.
    fn run_vision(&mut self, images: &[ImageView<'_>], name: &str) -> Result<Tensor> {
        let pixels = self.preprocess_batch(images);
        let result = self.vision.run(&[("pixel_values", &pixels)]);
        self.keep_pixels(pixels);
        take(result?, name)
    }

    /// The images' pixel values [n, 3, H, W], in the buffer of the last call.
    fn preprocess_batch(&mut self, images: &[ImageView<'_>]) -> Tensor {
        preprocess_into(&self.preprocess, images, std::mem::take(&mut self.pixels))
    }

    /// Keeps the pixel buffer for the next call.
    fn keep_pixels(&mut self, pixels: Tensor) {
        if let TensorData::F32(v) = pixels.data {
            self.pixels = v;
        }
    }
}

/// The images' pixel values [n, 3, H, W], written into `buffer`.
fn preprocess_into(pp: &ImagePreprocess, images: &[ImageView<'_>], mut buffer: Vec<f32>) -> Tensor {
    let (w, h) = (pp.width as usize, pp.height as usize);
    buffer.clear();
    buffer.resize(images.len() * 3 * w * h, 0.0);
    for (image, out) in images.iter().zip(buffer.chunks_exact_mut(3 * w * h)) {
        preprocess_to(image, pp, out);
    }
    Tensor::f32([images.len(), 3, h, w], buffer)
}

/// The projector's embeddings of tokens that another graph wrote (borrowed, not copied).
fn project(projector: &LoadedGraph, shape: &[usize], tokens: &[f32]) -> Result<Tensor> {
    let features = Input::F32 {
        shape,
        data: tokens,
    };
    take(
        projector.run_inputs(&[("features", features)])?,
        "embeddings",
    )
}

/// `first` [n, …] with capacity for `total` images.
fn reserve_images(mut first: Tensor, total: usize) -> Tensor {
    let n = first.shape.first().copied().unwrap_or(0);
    if let TensorData::F32(v) = &mut first.data {
        if n > 0 && total > n {
            v.reserve_exact(v.len() / n * (total - n));
        }
    }
    first
}

/// `all` [n, …] followed by `more` [m, …] (output `name` of two calls), as [n + m, …].
fn append_images(mut all: Tensor, more: Tensor, name: &str) -> Result<Tensor> {
    let (a, b) = (all.shape.clone(), more.shape.clone());
    match (&mut all.data, &more.data) {
        (TensorData::F32(x), TensorData::F32(y))
            if a.len() >= 2 && a.len() == b.len() && a[1..] == b[1..] =>
        {
            x.extend_from_slice(y);
            all.shape[0] += b[0];
            Ok(all)
        }
        _ => Err(Error::Ort {
            context: format!("reading the vision graph's `{name}`"),
            message: format!(
                "expected f32 [n, …] from every call with the same sizes after n, found {a:?} then {b:?}"
            ),
        }),
    }
}

/// Splits the first image's tokens `[1, tokens, d]` off an [`VisionEncoder::encode_batch`]
/// result `[n, tokens, d]`, which keeps the other `n − 1`.
pub fn take_first_image(batch: &mut Tensor) -> Result<Tensor> {
    let shape = batch.shape.clone();
    let wrong = || Error::Ort {
        context: "reading the vision graph's `tokens`".into(),
        message: format!("expected f32 [n ≥ 2, tokens, d], found {shape:?}"),
    };
    let (&[n, tokens, d], TensorData::F32(data)) = (&shape[..], &mut batch.data) else {
        return Err(wrong());
    };
    if n < 2 {
        return Err(wrong());
    }
    let rest = data.split_off(tokens * d);
    let first = std::mem::replace(data, rest);
    batch.shape[0] = n - 1;
    Ok(Tensor::f32([1, tokens, d], first))
}

fn take(mut outputs: std::collections::BTreeMap<String, Tensor>, name: &str) -> Result<Tensor> {
    outputs.remove(name).ok_or_else(|| Error::Ort {
        context: "reading graph outputs".into(),
        message: format!("no output `{name}`"),
    })
}

/// Contextual states of one text: [1, tokens, dim] and a mask of ones, one per token.
#[derive(Debug, Clone)]
pub struct TextStates {
    pub states: Tensor,
    pub mask: Vec<f32>,
    pub tokens: usize,
}

/// The text encoder with its tokenizer (truncated to the tokenizer's `max_length`).
pub struct TextEncoder {
    graph: Arc<LoadedGraph>,
    /// One tokenizer for encoding (truncated to `truncation`) and counting (not truncated), its
    /// truncation set under the lock for each call: a second copy for counting was a clone of the
    /// whole vocabulary at every start, on the path to the first decision.
    tokenizer: Mutex<Tokenizer>,
    truncation: TruncationParams,
    path: PathBuf,
    max_length: usize,
}

impl TextEncoder {
    pub fn new(bundle: &LoadedBundle) -> Result<TextEncoder> {
        let graph = bundle.graph("text_encoder")?;
        let spec = bundle
            .bundle
            .manifest
            .tokenizers
            .get("text")
            .ok_or_else(|| Error::Role {
                bundle: bundle.bundle.dir.clone(),
                role: "text_encoder".into(),
                message: "expected `tokenizers.text` in the manifest, found none".into(),
            })?;
        let path = bundle.bundle.dir.join(&spec.file);
        let tok_err = |e: tokenizers::Error| Error::Tokenizer {
            path: path.clone(),
            message: e.to_string(),
        };
        let mut tokenizer = match bundle.take_parsed_tokenizer("text") {
            Some(t) => t,
            None => Tokenizer::from_file(&path).map_err(tok_err)?,
        };
        tokenizer.with_padding(None);
        let max_length = spec.max_length.unwrap_or(128);
        let truncation = TruncationParams {
            max_length,
            strategy: TruncationStrategy::LongestFirst,
            direction: TruncationDirection::Right,
            stride: 0,
        };
        // Checked here, so that setting it for a call cannot fail.
        tokenizer
            .with_truncation(Some(truncation.clone()))
            .map_err(tok_err)?;
        Ok(TextEncoder {
            graph,
            tokenizer: Mutex::new(tokenizer),
            truncation,
            path,
            max_length,
        })
    }

    pub fn max_length(&self) -> usize {
        self.max_length
    }

    /// Token count of `text` before truncation (with special tokens), for dialogue budgeting.
    pub fn count_tokens(&self, text: &str) -> Result<usize> {
        Ok(self
            .tokenize(text, None)
            .map_err(|e| self.tok_err(e))?
            .len())
    }

    /// `text`'s encoding with special tokens, truncated by `truncation` when given.
    fn tokenize(
        &self,
        text: &str,
        truncation: Option<&TruncationParams>,
    ) -> tokenizers::Result<tokenizers::Encoding> {
        let mut tokenizer = self
            .tokenizer
            .lock()
            .unwrap_or_else(std::sync::PoisonError::into_inner);
        tokenizer.with_truncation(truncation.cloned())?;
        tokenizer.encode(text, true)
    }

    fn tok_err(&self, e: tokenizers::Error) -> Error {
        Error::Tokenizer {
            path: self.path.clone(),
            message: e.to_string(),
        }
    }

    pub fn encode(&self, text: &str) -> Result<TextStates> {
        let enc = self
            .tokenize(text, Some(&self.truncation))
            .map_err(|e| self.tok_err(e))?;
        let n = enc.len();
        let ids: Vec<i64> = enc.get_ids().iter().map(|&i| i as i64).collect();
        let types: Vec<i64> = enc.get_type_ids().iter().map(|&i| i as i64).collect();
        let ids = Tensor::i64([1, n], ids);
        let mask = Tensor::i64([1, n], vec![1; n]);
        let types = Tensor::i64([1, n], types);
        let mut inputs = vec![("input_ids", &ids), ("attention_mask", &mask)];
        if self
            .graph
            .spec
            .inputs
            .iter()
            .any(|t| t.name == "token_type_ids")
        {
            inputs.push(("token_type_ids", &types));
        }
        let states = take(self.graph.run(&inputs)?, "last_hidden_state")?;
        Ok(TextStates {
            states,
            mask: vec![1.0; n],
            tokens: n,
        })
    }

    /// Sentence embedding: mean over tokens, then L2 normalisation (the MiniLM convention).
    pub fn embed(&self, text: &str) -> Result<Vec<f32>> {
        let s = self.encode(text)?;
        let dim = *s.states.shape.last().unwrap_or(&0);
        let data = s.states.as_f32().unwrap_or_default();
        let mut out = vec![0.0f32; dim];
        for row in data.chunks_exact(dim) {
            out.iter_mut().zip(row).for_each(|(o, v)| *o += v);
        }
        let n = s.tokens.max(1) as f32;
        out.iter_mut().for_each(|o| *o /= n);
        let norm = out.iter().map(|v| v * v).sum::<f32>().sqrt().max(1e-12);
        out.iter_mut().for_each(|o| *o /= norm);
        Ok(out)
    }
}
