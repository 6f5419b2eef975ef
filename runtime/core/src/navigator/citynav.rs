//! The CityNav pipeline. A decision runs the model only when no primitive action is queued:
//! landmark map + first-person view → vision + projector; the history of past decisions kept by the
//! action-grouping plugin (emptied when it reaches H) → history tokens and previous action ids; the
//! instruction → text encoder; the CityNav policy → action-token logits, decoded under the allowed
//! set (tokens that would leave the altitude band are not allowed) → the plugin parses the token
//! into primitive actions, executed one per world step.

use std::collections::VecDeque;
use std::time::Instant;

use aeronav_plugin_host::{Dim, PluginInstance, TensorRef};
use serde_json::json;

use super::plugins::{plugin_err, NavigatorPlugins};
use super::{Action, Decision, Navigator, Observation, Pose, Timings};
use crate::bundle::{LoadedBundle, LoadedGraph};
use crate::encoders::{take_first_image, TextEncoder, TextStates, VisionEncoder};
use crate::error::{Error, Result};
use crate::tensor::Tensor;
use std::sync::Arc;

/// The action vocabulary as the action-grouping plugin defines it.
#[derive(Debug, Clone)]
pub(crate) struct Vocabulary {
    pub texts: Vec<String>,
    pub primitive: Vec<i64>,
    pub repeat: Vec<i64>,
    /// Per primitive: forward metres, clockwise turn in degrees, up metres.
    pub delta: Vec<[f64; 3]>,
}

pub(crate) struct Shared {
    text: TextEncoder,
    policy: Arc<LoadedGraph>,
    vocabulary: Vocabulary,
    max_steps: usize,
    min_z: f64,
    max_z: f64,
    model_dim: usize,
}

/// The sessions a side-by-side CityNav step opens ([`crate::bundle::LoadOptions::lanes`]): the
/// vision graph and the projector in two single-threaded lanes, one per image and core, and the
/// other graphs single-threaded. A step then never runs a graph on the shared pool: its worker
/// keeps spinning on the second core for tens of milliseconds after each run
/// (`bench/python/pool_spin.py`), which would slow the lane that runs there.
pub(crate) const SIDE_BY_SIDE_LANES: [(&str, usize); 4] = [
    ("vision", 2),
    ("projector", 2),
    ("citynav_policy", 1),
    ("text_encoder", 1),
];

/// Whether the landmark map and the view are encoded side by side, one per core
/// (`pipelines.citynav.side_by_side`, default true, unless `chosen` says), or as one batch on
/// the shared pool. A navigator whose caller sets the intra-op thread count
/// (`LoadOptions::intra_threads`) runs the batch on those threads whatever this says.
pub(crate) fn side_by_side(params: &serde_json::Value, chosen: Option<bool>) -> Result<bool> {
    if let Some(c) = chosen {
        return Ok(c);
    }
    match params.get("side_by_side") {
        None => Ok(true),
        Some(v) => v.as_bool().ok_or_else(|| Error::InvalidInput {
            what: "manifest field `pipelines.citynav.side_by_side`".into(),
            expected: "true or false".into(),
            found: v.to_string(),
        }),
    }
}

fn param_f64(params: &serde_json::Value, key: &str, default: f64) -> Result<f64> {
    match params.get(key) {
        None => Ok(default),
        Some(v) => v
            .as_f64()
            .filter(|x| x.is_finite())
            .ok_or_else(|| Error::InvalidInput {
                what: format!("manifest field `pipelines.citynav.{key}`"),
                expected: "a finite number".into(),
                found: v.to_string(),
            }),
    }
}

impl Shared {
    pub(crate) fn new(
        bundle: &LoadedBundle,
        params: &serde_json::Value,
        plugins: &NavigatorPlugins,
    ) -> Result<Shared> {
        if let Some(obj) = params.as_object() {
            for key in obj.keys() {
                if !["max_steps", "min_z_m", "max_z_m", "side_by_side"].contains(&key.as_str()) {
                    return Err(Error::Manifest {
                        bundle: bundle.bundle.dir.clone(),
                        message: format!("field `pipelines.citynav.{key}`: unknown parameter; expected max_steps, min_z_m, max_z_m or side_by_side"),
                    });
                }
            }
        }
        let mut ag = plugins.instantiate("action_grouping", &json!({}))?;
        let vocabulary = read_vocabulary(&mut ag)?;
        let policy = bundle.graph("citynav_policy")?;
        let width = policy
            .spec
            .outputs
            .iter()
            .find(|t| t.name == "action_logits")
            .and_then(|t| t.shape.last().cloned());
        if width != Some(crate::manifest::Dim::Fixed(vocabulary.texts.len() as i64)) {
            return Err(Error::Role {
                bundle: bundle.bundle.dir.clone(),
                role: "citynav_policy".into(),
                message: format!(
                    "output `action_logits`: expected {} logits, one per action token of the action-grouping plugin ({}), found {width:?}",
                    vocabulary.texts.len(),
                    vocabulary.texts.join(" ")
                ),
            });
        }
        let model_dim = super::model_dim(bundle)?;
        Ok(Shared {
            text: TextEncoder::new(bundle)?,
            policy,
            vocabulary,
            max_steps: param_f64(params, "max_steps", 200.0)? as usize,
            min_z: param_f64(params, "min_z_m", 5.0)?,
            max_z: param_f64(params, "max_z_m", 300.0)?,
            model_dim,
        })
    }
}

fn read_vocabulary(ag: &mut PluginInstance) -> Result<Vocabulary> {
    let e = |e| plugin_err("action_grouping", e);
    let op = TensorRef::text("op", "vocabulary").map_err(e)?;
    let out = ag.process(&[op]).map_err(e)?;
    let texts = out
        .text("token_text")
        .map_err(e)?
        .split('\n')
        .map(str::to_string)
        .collect();
    let primitive = out
        .tensor::<i64>("token_primitive", &[Dim::Any])
        .map_err(e)?
        .to_vec();
    let repeat = out
        .tensor::<i64>("token_repeat", &[Dim::Any])
        .map_err(e)?
        .to_vec();
    let d = out
        .tensor::<f64>("primitive_delta", &[Dim::Exact(6), Dim::Exact(3)])
        .map_err(e)?;
    let delta = d.chunks_exact(3).map(|c| [c[0], c[1], c[2]]).collect();
    Ok(Vocabulary {
        texts,
        primitive,
        repeat,
        delta,
    })
}

pub(crate) struct EpisodeState {
    /// The landmark map and the view, encoded side by side or as one batch.
    encoder: VisionEncoder,
    grouping: PluginInstance,
    instruction: TextStates,
    /// Per past decision in the plugin's history: mean landmark-map token, mean view token.
    history_features: Vec<Vec<f32>>,
    history_actions: Vec<i64>,
    queue: VecDeque<i64>,
    token: Option<String>,
}

impl EpisodeState {
    pub(crate) fn new(nav: &Navigator, instruction: &str) -> Result<EpisodeState> {
        let super::Shared::CityNav(sh) = &nav.shared else {
            unreachable!("CityNav state for a CityNav navigator")
        };
        let mut grouping = nav.plugins.instantiate("action_grouping", &json!({}))?;
        grouping
            .reset()
            .map_err(|e| plugin_err("action_grouping", e))?;
        Ok(EpisodeState {
            encoder: match nav.bundle.lanes("vision")?.len() {
                1 => VisionEncoder::new(&nav.bundle, "vision", true)?,
                _ => VisionEncoder::side_by_side(&nav.bundle, "vision", true)?,
            },
            grouping,
            instruction: sh.text.encode(&format!("[INS] {}", instruction.trim()))?,
            history_features: Vec::new(),
            history_actions: Vec::new(),
            queue: VecDeque::new(),
            token: None,
        })
    }

    pub(crate) fn step(
        &mut self,
        nav: &Navigator,
        sh: &Shared,
        obs: &Observation<'_>,
        step: usize,
    ) -> Result<Decision> {
        let mut timings = Timings::default();
        if step >= sh.max_steps {
            return Ok(self.decision(
                Action::Stop {
                    reason: "maximum steps".into(),
                },
                step,
                false,
                timings,
            ));
        }
        if let Some(p) = self.queue.pop_front() {
            let action = self.primitive_action(sh, p, obs.pose);
            return Ok(self.decision(action, step, false, timings));
        }
        let landmark = obs.landmark_map.ok_or_else(|| Error::InvalidInput {
            what: "observation.landmark_map".into(),
            expected: "the CityNav landmark map image (this pipeline needs it every decision)"
                .into(),
            found: "none".into(),
        })?;
        let d = sh.model_dim;
        let t = Instant::now();
        let mut view_tokens = self.encoder.encode_batch(&[landmark, obs.view])?;
        let map_tokens = take_first_image(&mut view_tokens)?;
        timings.add("vision", t);

        let t = Instant::now();
        let current = [mean_token(&map_tokens, d), mean_token(&view_tokens, d)].concat();
        let n_hist = self.history_features.len();
        let (history, history_mask) = if n_hist == 0 {
            (
                Tensor::f32([1, 1, d], vec![0.0; d]),
                Tensor::f32([1, 1], vec![0.0]),
            )
        } else {
            (
                Tensor::f32([1, 2 * n_hist, d], self.history_features.concat()),
                Tensor::f32([1, 2 * n_hist], vec![1.0; 2 * n_hist]),
            )
        };
        let pad = sh.vocabulary.texts.len() as i64;
        let prev: Vec<i64> = if self.history_actions.is_empty() {
            vec![pad]
        } else {
            self.history_actions.clone()
        };
        let prev = Tensor::i64([1, prev.len()], prev);
        let instruction_mask =
            Tensor::f32([1, self.instruction.tokens], self.instruction.mask.clone());
        timings.add("glue_inputs", t);

        let t = Instant::now();
        let out = sh.policy.run(&[
            ("map_tokens", &map_tokens),
            ("view_tokens", &view_tokens),
            ("history_tokens", &history),
            ("history_mask", &history_mask),
            ("instruction", &self.instruction.states),
            ("instruction_mask", &instruction_mask),
            ("prev_actions", &prev),
        ])?;
        timings.add("policy", t);
        let logits = out["action_logits"].as_f32().unwrap_or_default();
        let choice = self.constrained_argmax(sh, logits, obs.pose.z, nav.options.may_stop);
        let text = sh.vocabulary.texts[choice].clone();

        let t = Instant::now();
        let e = |e| plugin_err("action_grouping", e);
        let op = TensorRef::text("op", "step").map_err(e)?;
        let txt = TensorRef::text("text", &text).map_err(e)?;
        let out = self.grouping.process(&[op, txt]).map_err(e)?;
        let primitives = out
            .tensor::<i64>("primitives", &[Dim::Any])
            .map_err(e)?
            .to_vec();
        let reset = out.scalar::<u8>("history_reset").map_err(e)? != 0;
        let len = out.scalar::<i64>("history_len").map_err(e)?.max(0) as usize;
        let tokens = out
            .tensor::<i64>("history_tokens", &[Dim::Any])
            .map_err(e)?;
        self.history_actions = tokens[..len.min(tokens.len())].to_vec();
        drop(out);
        timings.add("action_grouping", t);
        if reset {
            self.history_features.clear();
        }
        self.history_features.push(current);
        // A sliding history keeps the newest entries, as the plugin's token history does.
        let keep = len.max(1);
        if self.history_features.len() > keep {
            let excess = self.history_features.len() - keep;
            self.history_features.drain(..excess);
        }
        self.queue.extend(primitives);
        self.token = Some(text);
        let p = self.queue.pop_front().unwrap_or(0);
        let action = self.primitive_action(sh, p, obs.pose);
        Ok(self.decision(action, step, true, timings))
    }

    /// The most likely token among those whose climb keeps the drone within the altitude band
    /// (and, when the navigator may not stop, that do not stop).
    fn constrained_argmax(&self, sh: &Shared, logits: &[f32], z: f64, may_stop: bool) -> usize {
        let v = &sh.vocabulary;
        let allowed = |i: usize| {
            let prim = v.primitive[i] as usize;
            if prim == 0 && !may_stop {
                return false;
            }
            let dz = v.delta.get(prim).map_or(0.0, |d| d[2]) * v.repeat[i] as f64;
            let nz = z + dz;
            dz == 0.0 || (nz >= sh.min_z && nz <= sh.max_z)
        };
        let mut best = None;
        for (i, &l) in logits.iter().enumerate() {
            if i < v.texts.len() && allowed(i) && best.is_none_or(|(_, b)| l > b) {
                best = Some((i, l));
            }
        }
        best.map_or(0, |(i, _)| i)
    }

    fn primitive_action(&self, sh: &Shared, primitive: i64, pose: Pose) -> Action {
        if primitive == 0 {
            return Action::Stop {
                reason: "stop token".into(),
            };
        }
        let [forward, turn, up] = sh
            .vocabulary
            .delta
            .get(primitive as usize)
            .copied()
            .unwrap_or([0.0; 3]);
        // CityNav applies the yaw change first, then the forward move.
        let yaw = (pose.yaw_deg + turn).rem_euclid(360.0);
        let r = yaw.to_radians();
        Action::Move {
            target: Pose::new(
                pose.x + forward * r.sin(),
                pose.y + forward * r.cos(),
                pose.z + up,
                yaw,
            ),
        }
    }

    fn decision(&self, action: Action, step: usize, ran_model: bool, timings: Timings) -> Decision {
        Decision {
            action,
            step,
            progress: None,
            stop_probability: None,
            token: self.token.clone(),
            ran_model,
            timings,
        }
    }
}

fn mean_token(tokens: &Tensor, d: usize) -> Vec<f32> {
    let data = tokens.as_f32().unwrap_or_default();
    let n = (data.len() / d).max(1);
    let mut out = vec![0.0f32; d];
    for row in data.chunks_exact(d) {
        out.iter_mut().zip(row).for_each(|(o, v)| *o += v);
    }
    out.iter_mut().for_each(|o| *o /= n as f32);
    out
}
