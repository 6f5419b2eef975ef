//! The AerialVLA pipeline, one decision:
//! current view → vision + projector → view tokens; hstf pastes the view into the global map R_t
//! and cuts AnyRes tiles → vision + projector → map tokens and the map's feature grid; sta crops the
//! grid around each past waypoint → STA graph → history tokens; the dialogue → text encoder; policy
//! and heads → pnaq → MOVE / ASK / STOP. On ASK the decoder writes the question from the bundle's
//! prompt. A step's view and map features are computed once: the re-decision after an answer
//! reuses them.

use std::time::Instant;

use aeronav_plugin_host::{Dim, PluginInstance, Shape, TensorRef};
use serde_json::json;

use super::plugins::plugin_err;
use super::{
    Action, Decision, Navigator, NavigatorOptions, Observation, Pose, QuestionSource, Timings,
};
use crate::bundle::{LoadedBundle, LoadedGraph};
use crate::dialogue::Dialogue;
use crate::encoders::{take_first_image, TextEncoder, TextStates, VisionEncoder};
use crate::error::{Error, Result};
use crate::generate::{ChatMessage, GenerateParams, Generator, Sampling};
use crate::tensor::{Input, Tensor};
use std::collections::BTreeMap;
use std::sync::Arc;

/// What every AerialVLA episode of a navigator shares.
pub(crate) struct Shared {
    text: TextEncoder,
    generator: Option<Generator>,
    question_prompt: String,
    /// The start of every decoder-written question (`generation.question_prefix`; may be empty).
    question_prefix: String,
    /// Questions used in turn instead of the decoder (empty: the decoder writes them).
    fixed_questions: Vec<String>,
    sta_graph: Arc<LoadedGraph>,
    policy: Arc<LoadedGraph>,
    /// Whether the policy graph declares the optional `pose` input.
    policy_takes_pose: bool,
    heads: Arc<LoadedGraph>,
    max_temporal_index: i64,
    question_max_tokens: usize,
    /// How many of the map's images (the global view and the tiles) one call of the vision
    /// graph encodes. 1 by default: the tokens are the same as in one batch, and ONNX Runtime's
    /// activation memory is that of one image instead of five (about 70 MiB less), for up to
    /// about 7 % more time in the map stage (bench/README.md, "Session 13").
    map_images_per_call: usize,
    /// Whether the view and the map's images go through the split vision graph
    /// ([`uses_vision_split`]).
    vision_split: bool,
    /// Widths of the text encoder's states, for the empty-history placeholder.
    model_dim: usize,
}

fn param_usize(params: &serde_json::Value, key: &str, default: usize) -> Result<usize> {
    match params.get(key) {
        None => Ok(default),
        Some(v) => v
            .as_u64()
            .map(|n| n as usize)
            .ok_or_else(|| Error::InvalidInput {
                what: format!("manifest field `pipelines.aerialvla.{key}`"),
                expected: "a non-negative integer".into(),
                found: v.to_string(),
            }),
    }
}

/// The parameters `pipelines.aerialvla` of a manifest may set.
const PARAMETERS: [&str; 4] = [
    "max_temporal_index",
    "question_max_tokens",
    "map_images_per_call",
    "map_vision_split",
];

/// Whether the pipeline encodes its images with the split vision graph (`vision_stem`, then
/// `vision_trunk` once over all of a step's map images; [`VisionEncoder::split`]) instead of
/// `vision`: when the manifest has both parts, the map has no `map_vision` of its own, `vision`
/// is its base graph (the one the parts were cut from, not a variant that `overrides` or the
/// manifest's `select` picks) and `pipelines.aerialvla.map_vision_split` is not `false`.
pub(crate) fn uses_vision_split(
    manifest: &crate::manifest::Manifest,
    overrides: &BTreeMap<String, String>,
    params: &serde_json::Value,
) -> Result<bool> {
    let wanted = match params.get("map_vision_split") {
        None => true,
        Some(v) => v.as_bool().ok_or_else(|| Error::InvalidInput {
            what: "manifest field `pipelines.aerialvla.map_vision_split`".into(),
            expected: "true or false".into(),
            found: v.to_string(),
        })?,
    };
    let base_vision = manifest
        .graph_for("vision", overrides)
        .is_some_and(|(variant, _)| variant.is_none());
    Ok(wanted
        && base_vision
        && !manifest.graphs.contains_key("map_vision")
        && ["vision_stem", "vision_trunk"]
            .iter()
            .all(|r| manifest.graph_for(r, overrides).is_some()))
}

const DEFAULT_QUESTION_PROMPT: &str = "Instruction: {instruction}\nDialogue so far:\n{dialogue}\nSituation: {situation}\nAsk the commander one short question about where to fly next.";

impl Shared {
    pub(crate) fn new(
        bundle: &LoadedBundle,
        params: &serde_json::Value,
        options: &NavigatorOptions,
    ) -> Result<Shared> {
        if let Some(obj) = params.as_object() {
            for key in obj.keys() {
                if !PARAMETERS.contains(&key.as_str()) {
                    return Err(Error::Manifest {
                        bundle: bundle.bundle.dir.clone(),
                        message: format!(
                            "field `pipelines.aerialvla.{key}`: unknown parameter; expected one of {}",
                            PARAMETERS.join(", ")
                        ),
                    });
                }
            }
        }
        if let QuestionSource::Fixed(list) = &options.questions {
            if list.is_empty() || list.iter().any(|q| q.trim().is_empty()) {
                return Err(Error::InvalidInput {
                    what: "navigator option `questions`".into(),
                    expected: "at least one fixed question, none of them empty".into(),
                    found: format!("{list:?}"),
                });
            }
        }
        let use_decoder = options.questions == QuestionSource::Decoder;
        let generator = if options.ask && use_decoder && bundle.graphs.contains_key("decoder") {
            Some(Generator::new(bundle)?)
        } else {
            None
        };
        let generation = bundle.bundle.manifest.generation.as_ref();
        let question_prompt = generation
            .and_then(|g| g.question_prompt.clone())
            .unwrap_or_else(|| DEFAULT_QUESTION_PROMPT.to_string());
        let question_prefix = generation
            .and_then(|g| g.question_prefix.clone())
            .unwrap_or_default();
        let model_dim = super::model_dim(bundle)?;
        Ok(Shared {
            text: TextEncoder::new(bundle)?,
            generator,
            question_prompt,
            question_prefix,
            fixed_questions: match &options.questions {
                QuestionSource::Fixed(list) => list.clone(),
                QuestionSource::Decoder => Vec::new(),
            },
            sta_graph: bundle.graph("sta")?,
            policy_takes_pose: bundle
                .graph("policy")?
                .spec
                .inputs
                .iter()
                .any(|i| i.name == "pose"),
            policy: bundle.graph("policy")?,
            heads: bundle.graph("heads")?,
            max_temporal_index: param_usize(params, "max_temporal_index", 511)? as i64,
            question_max_tokens: param_usize(params, "question_max_tokens", 40)?,
            map_images_per_call: match param_usize(params, "map_images_per_call", 1)? {
                0 => {
                    return Err(Error::InvalidInput {
                        what: "manifest field `pipelines.aerialvla.map_images_per_call`".into(),
                        expected: "an integer ≥ 1".into(),
                        found: "0".into(),
                    })
                }
                n => n,
            },
            vision_split: {
                let loaded = |r: &str| bundle.graphs.contains_key(r);
                let base_vision = bundle
                    .graphs
                    .get("vision")
                    .is_none_or(|g| g.variant.is_none());
                uses_vision_split(&bundle.bundle.manifest, &BTreeMap::new(), params)?
                    && base_vision
                    && loaded("vision_stem")
                    && loaded("vision_trunk")
            },
            model_dim,
        })
    }
}

/// The view as far as the step has encoded it.
enum ViewEncoding {
    /// The split vision graph's stem features, to be finished in the map's batch.
    Stem(Tensor),
    Tokens(Tensor),
}

/// The features of the current step, kept for the re-decision after ASK.
struct StepFeatures {
    step: usize,
    view_tokens: Tensor,
    map_tokens: Tensor,
    map_grid: Vec<f32>,
    map_grid_shape: [usize; 3],
    grid_from_world: [f64; 6],
}

pub(crate) struct EpisodeState {
    /// The view's own encoder; `None` with the split vision graph, where the map's encoder runs
    /// the view's stem and finishes it with the map's images.
    view_encoder: Option<VisionEncoder>,
    map_encoder: VisionEncoder,
    hstf: PluginInstance,
    sta: PluginInstance,
    pnaq: PluginInstance,
    packed: Vec<u8>,
    /// The sta graph's `step_index`, refilled each step (its other inputs are the cropper's
    /// outputs, borrowed).
    sta_step_index: Tensor,
    features: Option<StepFeatures>,
    dialogue_cache: Option<(String, TextStates)>,
    last_progress: Option<f32>,
    questions_asked: usize,
}

impl EpisodeState {
    pub(crate) fn new(nav: &Navigator, sh: &Shared) -> Result<EpisodeState> {
        let bundle = &nav.bundle;
        let map_role = if bundle.graphs.contains_key("map_vision") {
            "map_vision"
        } else {
            "vision"
        };
        let can_ask = nav.options.ask
            && (bundle.graphs.contains_key("decoder")
                || matches!(nav.options.questions, QuestionSource::Fixed(_)));
        let mut pnaq_overrides = json!({});
        if !can_ask {
            pnaq_overrides["ask"] = json!(false);
        }
        if !nav.options.may_stop {
            // pnaq stops when the stop probability exceeds the threshold, which 1 never is.
            pnaq_overrides["stop_threshold"] = json!(1.0);
        }
        Ok(EpisodeState {
            view_encoder: match sh.vision_split {
                true => None,
                false => Some(VisionEncoder::new(bundle, "vision", true)?),
            },
            map_encoder: match sh.vision_split {
                true => VisionEncoder::split(bundle, true)?,
                false => VisionEncoder::new(bundle, map_role, true)?,
            }
            .with_images_per_call(sh.map_images_per_call),
            hstf: nav.plugins.instantiate("map_builder", &json!({}))?,
            sta: nav.plugins.instantiate("history_cropper", &json!({}))?,
            pnaq: nav.plugins.instantiate("decision", &pnaq_overrides)?,
            packed: Vec::new(),
            sta_step_index: Tensor::i64([0, 1], Vec::new()),
            features: None,
            dialogue_cache: None,
            last_progress: None,
            questions_asked: 0,
        })
    }

    pub(crate) fn step(
        &mut self,
        nav: &Navigator,
        sh: &Shared,
        obs: &Observation<'_>,
        step: usize,
        redecide: bool,
        dialogue: &Dialogue,
    ) -> Result<Decision> {
        let mut timings = Timings::default();
        let fresh = !(redecide && self.features.as_ref().is_some_and(|f| f.step == step));
        if fresh {
            self.compute_features(obs, step, &mut timings)?;
        }
        let f = self.features.as_ref().expect("features computed above");
        let d = sh.model_dim;

        // History crops: a fresh step records itself; a re-decision only queries.
        let t = Instant::now();
        let map_ref = TensorRef::new("map_features", &f.map_grid_shape, &f.map_grid)
            .map_err(|e| plugin_err("history_cropper", e))?;
        let gfw = TensorRef::new("grid_from_world", &[2, 3], &f.grid_from_world)
            .map_err(|e| plugin_err("history_cropper", e))?;
        let position = [obs.pose.x, obs.pose.y];
        let view_grid = view_grid(&f.view_tokens, d)?;
        let side = (view_grid.len() / d) as f64;
        let c = side.sqrt() as usize;
        let out = if fresh {
            let vf = TensorRef::new("view_features", &[c, c, d], &view_grid)
                .map_err(|e| plugin_err("history_cropper", e))?;
            let pos = TensorRef::new("position", &[2], &position)
                .map_err(|e| plugin_err("history_cropper", e))?;
            self.sta.process(&[map_ref, gfw, vf, pos])
        } else {
            self.sta.process(&[map_ref, gfw])
        }
        .map_err(|e| plugin_err("history_cropper", e))?;
        let (q_shape, q) = out
            .array::<f32>("step_tokens")
            .map_err(|e| plugin_err("history_cropper", e))?;
        let (c_shape, ctx) = out
            .array::<f32>("crop_tokens")
            .map_err(|e| plugin_err("history_cropper", e))?;
        let (m_shape, mask) = out
            .array::<f32>("crop_mask")
            .map_err(|e| plugin_err("history_cropper", e))?;
        let temporal = out
            .tensor::<i64>("temporal_index", &[Dim::Any])
            .map_err(|e| plugin_err("history_cropper", e))?;
        let (qd, cd, md) = (q_shape.dims(), c_shape.dims(), m_shape.dims());
        // With no past step yet the plugin may give empty tensors of any width.
        let crops_ok = qd.len() == 3
            && cd.len() == 3
            && md.len() == 3
            && cd[0] == qd[0]
            && md[0] == qd[0]
            && temporal.len() == qd[0]
            && (qd[0] == 0 || (qd[2] == d && cd[2] == d && md[2] == cd[1]));
        if !crops_ok {
            return Err(malformed(
                "history_cropper",
                "step_tokens / crop_tokens / crop_mask / temporal_index",
                &format!("[T, Nq, {d}], [T, N, {d}], [T, J, N] and [T] with one T"),
                format!("{qd:?}, {cd:?}, {md:?}, [{}]", temporal.len()),
            ));
        }
        let steps = qd[0];
        if steps > 0 {
            self.sta_step_index.set_i64(
                &[steps, 1],
                temporal.iter().map(|&i| i.clamp(0, sh.max_temporal_index)),
            );
        }
        timings.add("sta", t);

        // The crops go to the sta graph straight from the plugin's outputs (a megabyte at a full
        // history), which stay valid until its next call.
        let (history, history_mask) = match steps {
            0 => (
                Tensor::f32([1, 1, d], vec![0.0; d]),
                Tensor::f32([1, 1], vec![0.0]),
            ),
            _ => {
                let t = Instant::now();
                let mut run = sh.sta_graph.run_inputs(&[
                    ("query", borrowed(&q_shape, q)),
                    ("context", borrowed(&c_shape, ctx)),
                    ("context_mask", borrowed(&m_shape, mask)),
                    ("step_index", Input::Tensor(&self.sta_step_index)),
                ])?;
                timings.add("sta_graph", t);
                let mut h = run.remove("history").expect("declared output");
                let n = h.len() / d;
                h.shape = vec![1, n, d];
                (h, Tensor::f32([1, n], vec![1.0; n]))
            }
        };
        drop(out);

        // Dialogue states, recomputed only when the dialogue changed.
        let t = Instant::now();
        let (text, _) = dialogue.fitted(sh.text.max_length(), |s| {
            sh.text.count_tokens(s).unwrap_or(usize::MAX)
        });
        if self
            .dialogue_cache
            .as_ref()
            .is_none_or(|(cached, _)| *cached != text)
        {
            let states = sh.text.encode(&text)?;
            self.dialogue_cache = Some((text, states));
        }
        let states = &self.dialogue_cache.as_ref().expect("set above").1;
        let dialogue_mask = Tensor::f32([1, states.tokens], states.mask.clone());
        timings.add("text", t);

        let t = Instant::now();
        let pose_tensor = Tensor::f32(
            [1, 4],
            vec![
                obs.pose.x as f32,
                obs.pose.y as f32,
                obs.pose.z as f32,
                obs.pose.yaw_deg as f32,
            ],
        );
        let mut inputs = vec![
            ("view", &f.view_tokens),
            ("map", &f.map_tokens),
            ("history", &history),
            ("history_mask", &history_mask),
            ("dialogue", &states.states),
            ("dialogue_mask", &dialogue_mask),
        ];
        if sh.policy_takes_pose {
            inputs.push(("pose", &pose_tensor));
        }
        let mut act = sh.policy.run(&inputs)?;
        timings.add("policy", t);
        let act = act.remove("act").expect("declared output");
        let t = Instant::now();
        let heads = sh.heads.run(&[("act", &act)])?;
        timings.add("heads", t);

        let t = Instant::now();
        let pose = [obs.pose.x, obs.pose.y, obs.pose.z, obs.pose.yaw_deg];
        let scalar = |name: &str| -> Result<f32> {
            heads[name]
                .as_f32()
                .and_then(|v| v.first().copied())
                .ok_or_else(|| Error::Ort {
                    context: "heads".into(),
                    message: format!("output `{name}` is empty"),
                })
        };
        let horizontal = heads["horizontal"].as_f32().unwrap_or_default().to_vec();
        let (vertical, stop, progress, ask) = (
            scalar("vertical")?,
            scalar("stop_logit")?,
            scalar("progress_logit")?,
            scalar("ask_logit")?,
        );
        let e = |e| plugin_err("decision", e);
        let refs = [
            TensorRef::new("pose", &[4], &pose).map_err(e)?,
            TensorRef::new("horizontal", &[2], &horizontal).map_err(e)?,
            TensorRef::scalar("vertical", &vertical).map_err(e)?,
            TensorRef::scalar("stop_logit", &stop).map_err(e)?,
            TensorRef::scalar("progress_logit", &progress).map_err(e)?,
            TensorRef::scalar("ask_logit", &ask).map_err(e)?,
        ];
        let out = self.pnaq.process(&refs).map_err(e)?;
        let kind = out.scalar::<i64>("decision").map_err(e)?;
        let reason = out.scalar::<i64>("reason").map_err(e)?;
        let target = out
            .tensor::<f64>("target", &[Dim::Exact(4)])
            .map_err(e)?
            .to_vec();
        let stop_probability = out.scalar::<f32>("stop_prob").map_err(e)?;
        let progress = out.scalar::<f32>("progress").map_err(e)?;
        drop(out);
        timings.add("pnaq", t);
        self.last_progress = Some(progress);

        let action = match kind {
            0 => Action::Move {
                target: Pose::new(target[0], target[1], target[2], target[3]),
            },
            1 => {
                let t = Instant::now();
                let question = match sh.fixed_questions.len() {
                    0 => self.question(sh, dialogue, obs, step, progress)?,
                    n => sh.fixed_questions[self.questions_asked % n].clone(),
                };
                self.questions_asked += 1;
                timings.add("decoder", t);
                Action::Ask { question }
            }
            _ => Action::Stop {
                reason: match reason {
                    1 => "stop head".into(),
                    2 => "maximum steps".into(),
                    r => format!("reason {r}"),
                },
            },
        };
        let _ = nav;
        Ok(Decision {
            action,
            step,
            progress: Some(progress),
            stop_probability: Some(stop_probability),
            token: None,
            ran_model: true,
            timings,
        })
    }

    fn compute_features(
        &mut self,
        obs: &Observation<'_>,
        step: usize,
        timings: &mut Timings,
    ) -> Result<()> {
        let t = Instant::now();
        // With the split vision graph the view's stem runs now and its trunk in the map's batch
        // (timed with the map).
        let view = match &mut self.view_encoder {
            Some(encoder) => ViewEncoding::Tokens(encoder.encode(&obs.view)?),
            None => ViewEncoding::Stem(
                self.map_encoder
                    .stems(std::slice::from_ref(&obs.view), None)?,
            ),
        };
        timings.add("vision", t);

        let t = Instant::now();
        let v = obs.view;
        let row_bytes = v.width * 3;
        // The plugin takes packed rows: a view with padded rows is repacked first.
        let pixels = if v.stride == row_bytes {
            &v.data[..v.height * row_bytes]
        } else {
            self.packed.clear();
            for row in 0..v.height {
                self.packed
                    .extend_from_slice(&v.data[row * v.stride..row * v.stride + row_bytes]);
            }
            &self.packed[..]
        };
        let pose = [obs.pose.x, obs.pose.y, obs.pose.z, obs.pose.yaw_deg];
        let e = |e| plugin_err("map_builder", e);
        let view_ref = TensorRef::new("view", &[v.height, v.width, 3], pixels).map_err(e)?;
        let pose_ref = TensorRef::new("pose", &[4], &pose).map_err(e)?;
        let out = self.hstf.process(&[view_ref, pose_ref]).map_err(e)?;
        let (tile_shape, tiles) = out.array::<u8>("tiles").map_err(e)?;
        let grid = out
            .tensor::<i64>("tile_grid", &[Dim::Exact(2)])
            .map_err(e)?;
        let (g_shape, global) = out.array::<u8>("global_view").map_err(e)?;
        let td = tile_shape.dims();
        let tiles_ok = td.len() == 4
            && td[1] == td[2]
            && td[1] > 0
            && td[3] == 3
            && grid.iter().all(|&g| g >= 0)
            && (grid[0] * grid[1]) as usize == td[0];
        if !tiles_ok {
            return Err(malformed(
                "map_builder",
                "tiles",
                "u8 [rows·cols, T, T, 3] with rows·cols from `tile_grid`",
                format!("{td:?} with tile_grid {grid:?}"),
            ));
        }
        let gd = g_shape.dims();
        if gd.len() != 3 || gd[2] != 3 || gd[0] == 0 || gd[1] == 0 {
            return Err(malformed(
                "map_builder",
                "global_view",
                "u8 [H, W, 3]",
                format!("{gd:?}"),
            ));
        }
        let gfw = out
            .tensor::<f64>("grid_from_world", &[Dim::Exact(2), Dim::Exact(3)])
            .map_err(e)?;
        let (rows, cols) = (grid[0] as usize, grid[1] as usize);
        let tile = tile_shape.dims()[1];
        let mut grid_from_world = [0.0; 6];
        grid_from_world.copy_from_slice(gfw);
        timings.add("hstf", t);

        let t = Instant::now();
        let mut images = Vec::with_capacity(1 + rows * cols);
        images.push(crate::image::ImageView::packed(
            g_shape.dims()[1],
            g_shape.dims()[0],
            global,
        )?);
        for k in 0..rows * cols {
            let bytes = &tiles[k * tile * tile * 3..(k + 1) * tile * tile * 3];
            images.push(crate::image::ImageView::packed(tile, tile, bytes)?);
        }
        let (view_tokens, encoded) = match view {
            ViewEncoding::Stem(stem) => {
                let stems = self.map_encoder.stems(&images, Some(stem))?;
                let mut all = self.map_encoder.finish_stems(stems)?;
                (take_first_image(&mut all)?, all)
            }
            ViewEncoding::Tokens(tokens) => (tokens, self.map_encoder.encode_batch(&images)?),
        };
        drop(out);
        timings.add("map_vision", t);

        let t = Instant::now();
        let (n_img, n_tok, d) = (encoded.shape[0], encoded.shape[1], encoded.shape[2]);
        let data = encoded.as_f32().unwrap_or_default();
        let (map_grid, [hg, wg, _]) = mosaic_feature_grid(data, n_tok, d, rows, cols)?;
        let mut map_tokens = encoded;
        map_tokens.shape = vec![1, n_img * n_tok, d];
        timings.add("glue_map", t);
        self.features = Some(StepFeatures {
            step,
            view_tokens,
            map_tokens,
            map_grid,
            map_grid_shape: [hg, wg, d],
            grid_from_world,
        });
        Ok(())
    }

    fn question(
        &self,
        sh: &Shared,
        dialogue: &Dialogue,
        obs: &Observation<'_>,
        step: usize,
        progress: f32,
    ) -> Result<String> {
        let Some(generator) = &sh.generator else {
            return Err(Error::InvalidInput {
                what: "ASK decision".into(),
                expected: "a bundle with a decoder to write the question".into(),
                found: "no decoder".into(),
            });
        };
        let situation = format!(
            "step {}, altitude {:.0} m, heading {:.0} degrees, estimated progress {:.0}%",
            step + 1,
            obs.pose.z,
            obs.pose.yaw_deg.rem_euclid(360.0),
            progress * 100.0
        );
        let shown = prompt_dialogue(dialogue);
        let user = sh
            .question_prompt
            .replace("{instruction}", shown.instruction.trim())
            .replace("{dialogue}", &shown.transcript())
            .replace("{situation}", &situation);
        let mut prompt = generator.chat_prompt(&[ChatMessage::new("user", &user)])?;
        prompt.push_str(&sh.question_prefix);
        let out = generator.generate(
            &prompt,
            &GenerateParams {
                max_tokens: sh.question_max_tokens,
                sampling: Sampling::Greedy,
                // The next question repeats this prompt up to the dialogue's new turns.
                reuse_prompt: true,
            },
        )?;
        Ok(clean_question(&format!(
            "{}{}",
            sh.question_prefix, out.text
        )))
    }
}

/// A plugin output whose shape the pipeline cannot use: an error naming the plugin and tensor
/// (indexing it would panic).
fn malformed(kind: &str, tensor: &str, expected: &str, found: String) -> Error {
    Error::Plugin(format!(
        "{kind}: malformed output `{tensor}`: expected {expected}, found {found}"
    ))
}

/// The dialogue as the question prompt shows it: the newest turns and every utterance cut to a
/// length, so that a long or huge dialogue cannot push the chat template and the instruction out
/// of the decoder's context (the generator would drop the oldest tokens).
fn prompt_dialogue(dialogue: &Dialogue) -> Dialogue {
    const TURNS: usize = 4;
    const CHARS: usize = 400;
    let cut = |s: &str, n: usize| s.chars().take(n).collect::<String>();
    let skip = dialogue.turns.len().saturating_sub(TURNS);
    Dialogue {
        instruction: cut(&dialogue.instruction, 4 * CHARS),
        turns: dialogue.turns[skip..]
            .iter()
            .map(|t| crate::dialogue::Turn {
                question: cut(&t.question, CHARS),
                answer: cut(&t.answer, CHARS),
                step: t.step,
            })
            .collect(),
    }
}

/// The question in a generated text: its first line, without a speaker label (the decoder often
/// continues the transcript's "You: …" pattern) or quotes, and cut after its first question mark
/// (what follows is usually the model writing the commander's answer itself).
pub(crate) fn clean_question(text: &str) -> String {
    let line = text
        .lines()
        .map(str::trim)
        .find(|l| !l.is_empty())
        .unwrap_or("");
    let mut q = line;
    for label in ["You:", "Commander:", "Drone:", "Pilot:", "Question:", "Q:"] {
        if let Some(rest) = q.strip_prefix(label) {
            q = rest.trim();
        }
    }
    if let Some(end) = q.find('?') {
        q = &q[..=end];
    }
    let q = q.trim_matches(|c| c == '"' || c == '\'' || c == ' ');
    if q.is_empty() {
        "Where should I fly next?".to_string()
    } else {
        q.to_string()
    }
}

/// The hstf map's feature grid, `[rows·C, cols·C, d]` row-major, from the vision tokens of its
/// images (`encoded`: the global view first, then the rows × cols AnyRes tiles, `tokens` tokens of
/// `d` values each, a class token first when `tokens` is C² + 1): tile (i, j) fills grid rows
/// i·C.. and columns j·C... The STA cropper reads this grid, and the training dataset stores it.
pub fn mosaic_feature_grid(
    encoded: &[f32],
    tokens: usize,
    d: usize,
    rows: usize,
    cols: usize,
) -> Result<(Vec<f32>, [usize; 3])> {
    let c = cells_per_side(tokens)?;
    let skip = tokens - c * c;
    if encoded.len() < (1 + rows * cols) * tokens * d {
        return Err(Error::InvalidInput {
            what: "map vision tokens".into(),
            expected: format!("{} images of {tokens} × {d}", 1 + rows * cols),
            found: format!("{} values", encoded.len()),
        });
    }
    let (hg, wg) = (rows * c, cols * c);
    let mut grid = vec![0.0f32; hg * wg * d];
    for k in 0..rows * cols {
        let (ti, tj) = (k / cols, k % cols);
        let base = (1 + k) * tokens * d;
        for r in 0..c {
            for col in 0..c {
                let src = base + (skip + r * c + col) * d;
                let dst = ((ti * c + r) * wg + tj * c + col) * d;
                grid[dst..dst + d].copy_from_slice(&encoded[src..src + d]);
            }
        }
    }
    Ok((grid, [hg, wg, d]))
}

fn cells_per_side(tokens: usize) -> Result<usize> {
    let c = (tokens as f64).sqrt().floor() as usize;
    if c * c == tokens || c * c + 1 == tokens {
        Ok(c)
    } else {
        Err(Error::InvalidInput {
            what: "vision tokens".into(),
            expected: "a square grid of tokens (optionally after one class token)".into(),
            found: format!("{tokens} tokens"),
        })
    }
}

/// The current view's tokens as a [C·C·D] grid (a leading class token dropped).
fn view_grid(view_tokens: &Tensor, d: usize) -> Result<Vec<f32>> {
    let n = view_tokens.shape[1];
    let c = cells_per_side(n)?;
    let data = view_tokens.as_f32().unwrap_or_default();
    Ok(data[(n - c * c) * d..n * d].to_vec())
}

/// A plugin output as a graph input, without a copy.
fn borrowed<'a>(shape: &'a Shape, data: &'a [f32]) -> Input<'a> {
    Input::F32 {
        shape: shape.dims(),
        data,
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn questions_lose_speaker_labels_and_trailing_lines() {
        assert_eq!(
            clean_question("Commander: Is it north of the park?\nThe drone"),
            "Is it north of the park?"
        );
        assert_eq!(
            clean_question("\n\n  \"Which roof is it?\"  "),
            "Which roof is it?"
        );
        assert_eq!(clean_question(""), "Where should I fly next?");
        assert_eq!(
            clean_question("You: Where is it from here? Commander: Keep going straight."),
            "Where is it from here?"
        );
        assert_eq!(
            clean_question("I'm not sure where to go. Can you tell me where to fly next? Thanks"),
            "I'm not sure where to go. Can you tell me where to fly next?"
        );
    }

    #[test]
    fn the_question_prompt_shows_the_newest_turns_cut_to_length() {
        let mut d = Dialogue::new("fly north");
        for k in 0..6 {
            d.turns.push(crate::dialogue::Turn {
                question: format!("q{k}"),
                answer: if k == 5 {
                    "x".repeat(1 << 20)
                } else {
                    format!("a{k}")
                },
                step: k,
            });
        }
        let shown = prompt_dialogue(&d);
        assert_eq!(shown.turns.len(), 4);
        assert_eq!(shown.turns[0].question, "q2");
        assert_eq!(shown.turns[3].answer.chars().count(), 400);
        assert_eq!(shown.instruction, "fly north");
    }

    #[test]
    fn grids_accept_a_class_token() {
        assert_eq!(cells_per_side(49).unwrap(), 7);
        assert_eq!(cells_per_side(257).unwrap(), 16);
        assert_eq!(cells_per_side(50).unwrap(), 7);
        assert!(cells_per_side(51).is_err());
    }
}
