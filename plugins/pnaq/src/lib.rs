//! aeronav pnaq plugin (cdylib loaded at run time through the plugin ABI): AerialVLA's
//! Progress-Driven Navigation-Query Alternation — turns the action heads' outputs into MOVE, ASK
//! or STOP.
//!
//! Two variants:
//! - `paper`: [Δx, Δy] from the horizontal head, Δz from the vertical head, stop when
//!   ŝ = σ(stop) > 0.5, progress φ̂ = σ(progress); ask when φ̂_{t−1} − φ̂_t > 0.2 or when the ask head
//!   fires. The waypoint is clamped to the action limits.
//! - `public_code`: the released code's heads — an 81-way grid offset decoded as
//!   ((i % 9, i // 9) + 0.5) / 9 · 2 − 1, a 20-way altitude decoded as (argmax + 0.5) / 20 (view side
//!   round(360 a) + 40 m) executed as an AVDN move, and stop when the IoU-progress head exceeds 0.4.
//!
//! Thresholds, the question budget, the minimum number of steps between questions and the maximum
//! number of steps are configuration. A step ends with MOVE or STOP; ASK does not end it, and the
//! same step then decides again (with asking disabled until the next step).
//!
//! A second operation, `progress_label`, computes the training labels φ_t (paper), the public
//! code's distance progress and CityNav's progress for a trajectory; the same functions are public
//! in [`math`]. Tensor contracts: `plugins/README.md`.

pub mod math;

use aeronav_plugin_sdk::{
    export_plugin, require_finite, Config, Dim, Inputs, Outputs, Plugin, PluginError, PluginKind,
};
use math::{argmax, avdn_move, clamp_displacement, heading_of, sigmoid, Limits};

/// What the plugin decided.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Decision {
    Move = 0,
    Ask = 1,
    Stop = 2,
}

/// Why.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Reason {
    /// No stop or ask rule fired.
    Move = 0,
    /// ŝ (or the IoU progress) exceeded the stop threshold.
    StopHead = 1,
    /// The step budget is spent.
    MaxSteps = 2,
    /// φ̂_{t−1} − φ̂_t exceeded the drop threshold.
    ProgressDrop = 3,
    /// The ask head fired.
    AskHead = 4,
}

#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Variant {
    Paper,
    PublicCode,
}

#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Frame {
    /// (Δx east, Δy north).
    World,
    /// (right, forward) relative to the heading.
    Body,
}

#[derive(Debug, Clone, PartialEq)]
pub struct PnaqConfig {
    pub variant: Variant,
    pub heads_are_logits: bool,
    pub stop_threshold: f64,
    pub ask_enabled: bool,
    pub ask_drop_threshold: f64,
    pub ask_threshold: f64,
    pub question_budget: u64,
    pub min_steps_between_questions: u64,
    pub max_steps: u64,
    // paper
    pub horizontal_scale_m: f64,
    pub vertical_scale_m: f64,
    pub horizontal_frame: Frame,
    pub limits: Limits,
    // public code
    pub offset_grid: usize,
    pub altitude_bins: usize,
    pub side_min_m: f64,
    pub side_span_m: f64,
}

impl PnaqConfig {
    pub fn from_json(value: &serde_json::Value) -> Result<PnaqConfig, PluginError> {
        let c = Config::new(value)?;
        let variant = match c.choice("variant", &["paper", "public_code"], "paper")? {
            "paper" => Variant::Paper,
            _ => Variant::PublicCode,
        };
        let paper = variant == Variant::Paper;
        let unit = "within 0..=1";
        let in_unit = |v: f64| (0.0..=1.0).contains(&v);
        let heads_are_logits =
            c.choice("heads", &["logits", "probabilities"], "logits")? == "logits";
        let stop_threshold = c.f64_where(
            "stop_threshold",
            if paper { 0.5 } else { 0.4 },
            unit,
            in_unit,
        )?;
        let ask_enabled = c.bool("ask", paper)?;
        let ask_drop_threshold = c.f64_where("ask_drop_threshold", 0.2, unit, in_unit)?;
        let ask_threshold = c.f64_where("ask_threshold", 0.5, unit, in_unit)?;
        let question_budget = c.opt_u64("question_budget")?.unwrap_or(3);
        let min_steps_between_questions = c.opt_u64("min_steps_between_questions")?.unwrap_or(1);
        let max_steps = c.opt_u64("max_steps")?.unwrap_or(10);
        if max_steps == 0 {
            return Err(c.error("max_steps", "must be at least 1"));
        }
        let limits = Limits {
            max_horizontal_m: c.positive_f64("max_horizontal_m", 100.0)?,
            max_vertical_m: c.positive_f64("max_vertical_m", 40.0)?,
            min_z_m: c.f64("min_z_m", 5.0)?,
            max_z_m: c.f64("max_z_m", 400.0)?,
        };
        if limits.min_z_m > limits.max_z_m {
            return Err(c.error(
                "min_z_m",
                format!(
                    "must not exceed max_z_m ({} > {})",
                    limits.min_z_m, limits.max_z_m
                ),
            ));
        }
        let horizontal_frame = match c.choice("horizontal_frame", &["world", "body"], "world")? {
            "world" => Frame::World,
            _ => Frame::Body,
        };
        let cfg = PnaqConfig {
            variant,
            heads_are_logits,
            stop_threshold,
            ask_enabled,
            ask_drop_threshold,
            ask_threshold,
            question_budget,
            min_steps_between_questions,
            max_steps,
            horizontal_scale_m: c.positive_f64("horizontal_scale_m", 1.0)?,
            vertical_scale_m: c.positive_f64("vertical_scale_m", 1.0)?,
            horizontal_frame,
            limits,
            offset_grid: c.usize_in("offset_grid", 9, 1, 1024)?,
            altitude_bins: c.usize_in("altitude_bins", 20, 1, 1 << 16)?,
            side_min_m: c.positive_f64("side_min_m", 40.0)?,
            side_span_m: c.positive_f64("side_span_m", 360.0)?,
        };
        c.finish()?;
        Ok(cfg)
    }
}

/// The head outputs of one decision, already in probability space where applicable.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Heads {
    Paper {
        /// Head output × horizontal_scale_m, in the configured frame.
        horizontal: (f64, f64),
        /// Head output × vertical_scale_m.
        vertical: f64,
        stop_prob: f64,
        progress: f64,
        ask_prob: Option<f64>,
    },
    PublicCode {
        offset_class: usize,
        altitude_class: usize,
        iou_progress: f64,
        distance_progress: Option<f64>,
        ask_prob: Option<f64>,
    },
}

/// The full result of one decision.
#[derive(Debug, Clone, PartialEq)]
pub struct Outcome {
    pub decision: Decision,
    pub reason: Reason,
    /// (x, y, z or side, heading°) to fly to; the current pose unless MOVE.
    pub target: [f64; 4],
    /// The displacement applied (after clamping); zero unless MOVE.
    pub delta: [f64; 3],
    /// The displacement the heads asked for, before clamping (paper) — equal to `delta` for the
    /// public code, whose moves are not clamped here.
    pub requested_delta: [f64; 3],
    pub stop_prob: f64,
    pub progress: f64,
    /// φ̂_{t−1} − φ̂_t, 0 at the first step.
    pub progress_drop: f64,
    pub ask_prob: Option<f64>,
    /// Public code only: the AVDN action.
    pub avdn: Option<math::AvdnMove>,
    pub distance_progress: Option<f64>,
    /// MOVE steps taken, after this decision.
    pub steps: u64,
    pub questions_asked: u64,
}

/// The decision state of one episode.
#[derive(Debug, Clone, Default)]
struct EpisodeState {
    steps: u64,
    prev_progress: Option<f64>,
    asked_this_step: bool,
    questions: u64,
    last_question_step: Option<u64>,
    stopped: bool,
}

/// The pnaq plugin.
pub struct Pnaq {
    cfg: PnaqConfig,
    state: EpisodeState,
}

impl Pnaq {
    pub fn new(cfg: PnaqConfig) -> Pnaq {
        Pnaq {
            cfg,
            state: EpisodeState::default(),
        }
    }

    pub fn config(&self) -> &PnaqConfig {
        &self.cfg
    }

    fn prob(&self, head: f64) -> f64 {
        if self.cfg.heads_are_logits {
            sigmoid(head)
        } else {
            head
        }
    }

    fn may_ask(&self) -> bool {
        let s = &self.state;
        self.cfg.ask_enabled
            && !s.asked_this_step
            && s.questions < self.cfg.question_budget
            && match s.last_question_step {
                None => true,
                Some(q) => s.steps - q >= self.cfg.min_steps_between_questions,
            }
    }

    /// One decision at the current pose (x, y, z or side, heading°).
    pub fn decide(&mut self, heads: &Heads, pose: [f64; 4]) -> Result<Outcome, PluginError> {
        if self.state.stopped {
            return Err(PluginError::failed(format!(
                "the episode already stopped after {} steps; reset starts a new one",
                self.state.steps
            )));
        }
        let (stop_prob, progress, ask_prob, distance_progress) = match *heads {
            Heads::Paper {
                stop_prob,
                progress,
                ask_prob,
                ..
            } => (stop_prob, progress, ask_prob, None),
            Heads::PublicCode {
                iou_progress,
                ask_prob,
                distance_progress,
                ..
            } => (iou_progress, iou_progress, ask_prob, distance_progress),
        };
        let progress_drop = self.state.prev_progress.map_or(0.0, |p| p - progress);

        // The move the heads ask for, computed whatever the decision so it can be reported.
        let (requested_delta, delta, target, avdn) = match *heads {
            Heads::Paper {
                horizontal,
                vertical,
                ..
            } => {
                let (h0, h1) = horizontal;
                let (dx, dy) = match self.cfg.horizontal_frame {
                    Frame::World => (h0, h1),
                    Frame::Body => {
                        let (s, c) = pose[3].to_radians().sin_cos();
                        (h0 * c + h1 * s, -h0 * s + h1 * c)
                    }
                };
                let requested = [dx, dy, vertical];
                let d = clamp_displacement(pose[2], requested, &self.cfg.limits);
                let heading = if d[0].hypot(d[1]) > 1e-9 {
                    heading_of(d[0], d[1])
                } else {
                    pose[3]
                };
                (
                    requested,
                    d,
                    [pose[0] + d[0], pose[1] + d[1], pose[2] + d[2], heading],
                    None,
                )
            }
            Heads::PublicCode {
                offset_class,
                altitude_class,
                ..
            } => {
                let offset = math::decode_grid_offset(offset_class, self.cfg.offset_grid);
                let a = math::decode_altitude(altitude_class, self.cfg.altitude_bins);
                let m = avdn_move(pose, offset, a, self.cfg.side_min_m, self.cfg.side_span_m);
                let d = [
                    m.target[0] - pose[0],
                    m.target[1] - pose[1],
                    m.target[2] - pose[2],
                ];
                (d, d, m.target, Some(m))
            }
        };

        let (decision, reason) = if self.state.steps >= self.cfg.max_steps {
            (Decision::Stop, Reason::MaxSteps)
        } else if stop_prob > self.cfg.stop_threshold {
            (Decision::Stop, Reason::StopHead)
        } else if self.may_ask() && progress_drop > self.cfg.ask_drop_threshold {
            (Decision::Ask, Reason::ProgressDrop)
        } else if self.may_ask() && ask_prob.is_some_and(|p| p > self.cfg.ask_threshold) {
            (Decision::Ask, Reason::AskHead)
        } else {
            (Decision::Move, Reason::Move)
        };

        let s = &mut self.state;
        match decision {
            Decision::Move => {
                s.steps += 1;
                s.prev_progress = Some(progress);
                s.asked_this_step = false;
            }
            Decision::Ask => {
                s.asked_this_step = true;
                s.questions += 1;
                s.last_question_step = Some(s.steps);
            }
            Decision::Stop => s.stopped = true,
        }
        let moving = decision == Decision::Move;
        Ok(Outcome {
            decision,
            reason,
            target: if moving { target } else { pose },
            delta: if moving { delta } else { [0.0; 3] },
            requested_delta,
            stop_prob,
            progress,
            progress_drop,
            ask_prob,
            avdn,
            distance_progress,
            steps: s.steps,
            questions_asked: s.questions,
        })
    }

    fn read_heads(&self, inputs: &Inputs<'_>) -> Result<Heads, PluginError> {
        let scalar = |name: &str| -> Result<f64, PluginError> {
            let v = inputs.scalar::<f32>(name)? as f64;
            require_finite(name, &[v])?;
            Ok(self.prob(v))
        };
        let optional = |name: &str| -> Result<Option<f64>, PluginError> {
            match inputs.optional_scalar::<f32>(name)? {
                None => Ok(None),
                Some(v) => {
                    require_finite(name, &[v])?;
                    Ok(Some(self.prob(v as f64)))
                }
            }
        };
        match self.cfg.variant {
            Variant::Paper => {
                inputs.reject_unknown(&[
                    "pose",
                    "horizontal",
                    "vertical",
                    "stop_logit",
                    "progress_logit",
                    "ask_logit",
                ])?;
                let h = inputs.vector::<f32>("horizontal", 2)?;
                require_finite("horizontal", h)?;
                let v = inputs.scalar::<f32>("vertical")?;
                require_finite("vertical", &[v])?;
                let hs = self.cfg.horizontal_scale_m;
                Ok(Heads::Paper {
                    horizontal: (h[0] as f64 * hs, h[1] as f64 * hs),
                    vertical: v as f64 * self.cfg.vertical_scale_m,
                    stop_prob: scalar("stop_logit")?,
                    progress: scalar("progress_logit")?,
                    ask_prob: optional("ask_logit")?,
                })
            }
            Variant::PublicCode => {
                inputs.reject_unknown(&[
                    "pose",
                    "offset_logits",
                    "altitude_logits",
                    "iou_progress_logit",
                    "distance_progress_logit",
                    "ask_logit",
                ])?;
                let g = self.cfg.offset_grid;
                let offset = inputs.vector::<f32>("offset_logits", g * g)?;
                require_finite("offset_logits", offset)?;
                let altitude = inputs.vector::<f32>("altitude_logits", self.cfg.altitude_bins)?;
                require_finite("altitude_logits", altitude)?;
                Ok(Heads::PublicCode {
                    offset_class: argmax(offset),
                    altitude_class: argmax(altitude),
                    iou_progress: scalar("iou_progress_logit")?,
                    distance_progress: optional("distance_progress_logit")?,
                    ask_prob: optional("ask_logit")?,
                })
            }
        }
    }

    fn write_outcome(&self, o: &Outcome, out: &mut Outputs) -> Result<(), PluginError> {
        out.scalar::<i64>("decision", o.decision as i64)?;
        out.scalar::<i64>("reason", o.reason as i64)?;
        out.put::<f64>("target", &[4], &o.target)?;
        out.put::<f64>("delta", &[3], &o.delta)?;
        out.put::<f64>("requested_delta", &[3], &o.requested_delta)?;
        out.scalar::<f32>("stop_prob", o.stop_prob as f32)?;
        out.scalar::<f32>("progress", o.progress as f32)?;
        out.scalar::<f32>("progress_drop", o.progress_drop as f32)?;
        out.scalar::<f32>("ask_prob", o.ask_prob.map_or(-1.0, |p| p as f32))?;
        out.scalar::<i64>("steps", o.steps as i64)?;
        out.scalar::<i64>("questions_asked", o.questions_asked as i64)?;
        if let Some(m) = &o.avdn {
            out.put::<f64>("offset", &[2], &[m.offset.0, m.offset.1])?;
            out.scalar::<f64>("turn_deg", m.turn_deg)?;
            out.scalar::<f64>("distance_m", m.distance_m)?;
            out.scalar::<f64>("view_side_m", m.side_m)?;
            out.scalar::<f32>(
                "distance_progress",
                o.distance_progress.map_or(-1.0, |p| p as f32),
            )?;
        }
        Ok(())
    }
}

/// The `progress_label` operation over a trajectory `positions` (T × k, k = 2 or 3) and a goal.
pub fn progress_labels(
    positions: &[f64],
    k: usize,
    goal: &[f64],
    out: &mut Outputs,
) -> Result<(), PluginError> {
    let t = positions.len() / k;
    let p1 = &positions[..k.min(positions.len())];
    let label = |f: fn(&[f64], &[f64], &[f64]) -> f64| -> Vec<f64> {
        positions.chunks_exact(k).map(|p| f(p, p1, goal)).collect()
    };
    out.put::<f64>("progress", &[t], &label(math::progress_label))?;
    out.put::<f64>(
        "distance_progress",
        &[t],
        &label(math::distance_progress_label),
    )?;
    out.put::<f64>(
        "citynav_progress",
        &[t],
        &label(math::citynav_progress_label),
    )?;
    Ok(())
}

impl Plugin for Pnaq {
    const KIND: PluginKind = PluginKind::Decision;
    const ID: &'static str = "aeronav.pnaq";
    const VERSION: &'static str = env!("CARGO_PKG_VERSION");

    fn create(config: &serde_json::Value) -> Result<Self, PluginError> {
        Ok(Pnaq::new(PnaqConfig::from_json(config)?))
    }

    fn reset(&mut self) {
        self.state = EpisodeState::default();
    }

    fn process(&mut self, inputs: &Inputs<'_>, out: &mut Outputs) -> Result<(), PluginError> {
        match inputs.op(&["decide", "progress_label"], "decide")? {
            "progress_label" => {
                inputs.reject_unknown(&["positions", "goal"])?;
                let positions = inputs.tensor::<f64>("positions", &[Dim::Any, Dim::Any])?;
                let k = positions.shape.dims()[1];
                if !(k == 2 || k == 3) || positions.shape.dims()[0] == 0 {
                    return Err(PluginError::input(
                        "positions",
                        format!(
                            "expected f64 [T, 2] or [T, 3] with T ≥ 1, found f64 {}",
                            positions.shape
                        ),
                    ));
                }
                positions.require_finite()?;
                let goal = inputs.vector::<f64>("goal", k)?;
                require_finite("goal", goal)?;
                progress_labels(positions.data, k, goal, out)
            }
            _ => {
                let pose = inputs.vector::<f64>("pose", 4)?;
                require_finite("pose", pose)?;
                let pose = [pose[0], pose[1], pose[2], pose[3]];
                let heads = self.read_heads(inputs)?;
                let outcome = self.decide(&heads, pose)?;
                self.write_outcome(&outcome, out)
            }
        }
    }
}

export_plugin!(Pnaq);
