//! The navigator: graphs, plugins, tokenizers and dialogue in one step loop that a host drives with
//! its own observations and poses. The built-in world is one such host; flight stacks and
//! simulators are others (through the C ABI).
//!
//! A [`Navigator`] holds what episodes share — the loaded bundle (one ONNX Runtime session per
//! graph), the opened plugin libraries, the pipeline parameters — and is `Send + Sync`. Each
//! [`Episode`] owns its own plugin instances (map, crop history, decision state, action history), so
//! episodes on different threads do not interact.
//!
//! Step protocol: [`Episode::step`] with the current view and pose returns a [`Decision`]: MOVE
//! (fly to a target pose), ASK (a question for the commander) or STOP. After ASK the host answers
//! with [`Episode::answer`] (or not) and calls `step` again with the same observation: that is the
//! same step deciding again, and it cannot ask a second time.

mod aerialvla;
mod citynav;
mod plugins;

use std::path::{Path, PathBuf};
use std::sync::Arc;
use std::time::Instant;

use serde::{Deserialize, Serialize};

use crate::bundle::{Bundle, LoadOptions, LoadedBundle};
use crate::dialogue::Dialogue;
use crate::error::{Error, Result};
use crate::image::ImageView;

pub use aerialvla::mosaic_feature_grid;
pub use plugins::NavigatorPlugins;

/// Which of the two source systems' pipelines runs.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum PipelineKind {
    /// Continuous waypoints, global map + STA history, progress heads, asking questions online.
    AerialVla,
    /// Landmark map + view + grouped-action history with reset, discrete action tokens.
    CityNav,
}

impl PipelineKind {
    pub fn name(self) -> &'static str {
        match self {
            PipelineKind::AerialVla => "aerialvla",
            PipelineKind::CityNav => "citynav",
        }
    }

    pub fn parse(s: &str) -> Option<PipelineKind> {
        match s {
            "aerialvla" => Some(PipelineKind::AerialVla),
            "citynav" => Some(PipelineKind::CityNav),
            _ => None,
        }
    }
}

impl std::fmt::Display for PipelineKind {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(self.name())
    }
}

/// A pose in metres (x east, y north, z up) with a compass yaw in degrees (0 = north, 90 = east).
#[derive(Debug, Clone, Copy, PartialEq, Serialize, Deserialize)]
pub struct Pose {
    pub x: f64,
    pub y: f64,
    pub z: f64,
    pub yaw_deg: f64,
}

impl Pose {
    pub fn new(x: f64, y: f64, z: f64, yaw_deg: f64) -> Pose {
        Pose { x, y, z, yaw_deg }
    }

    /// Refuses NaN and infinite coordinates, naming the field.
    pub fn check(&self, what: &str) -> Result<()> {
        for (name, v) in [
            ("x", self.x),
            ("y", self.y),
            ("z", self.z),
            ("yaw_deg", self.yaw_deg),
        ] {
            if !v.is_finite() {
                return Err(Error::InvalidInput {
                    what: format!("{what}.{name}"),
                    expected: "a finite number".into(),
                    found: format!("{v}"),
                });
            }
        }
        Ok(())
    }
}

/// What the host observes at a step.
#[derive(Debug, Clone, Copy)]
pub struct Observation<'a> {
    /// The nadir camera view, row 0 at the front edge (heading direction).
    pub view: ImageView<'a>,
    pub pose: Pose,
    /// CityNav's landmark map (map-in-pixel) rendered by the host; required by that pipeline.
    /// The trained policy reads it egocentric, as `aeronav_world`'s
    /// `LandmarkMap::render_egocentric` draws it: the drone at the centre, its heading up, the
    /// distance from the centre on a cube-root scale, a disc at the centre of the target seen.
    pub landmark_map: Option<ImageView<'a>>,
}

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(tag = "kind", rename_all = "lowercase")]
pub enum Action {
    Move { target: Pose },
    Ask { question: String },
    Stop { reason: String },
}

/// Milliseconds per stage of one decision, in the order they ran.
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
pub struct Timings {
    pub stages: Vec<(String, f64)>,
    pub total_ms: f64,
}

impl Timings {
    pub(crate) fn add(&mut self, stage: &str, since: Instant) {
        let ms = since.elapsed().as_secs_f64() * 1e3;
        match self.stages.iter_mut().find(|(s, _)| s == stage) {
            Some((_, t)) => *t += ms,
            None => self.stages.push((stage.to_string(), ms)),
        }
    }

    pub fn get(&self, stage: &str) -> f64 {
        self.stages
            .iter()
            .find(|(s, _)| s == stage)
            .map_or(0.0, |(_, t)| *t)
    }

    /// Everything that is not a graph run or a plugin call.
    pub fn glue_ms(&self) -> f64 {
        self.total_ms - self.stages.iter().map(|(_, t)| t).sum::<f64>()
    }
}

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct Decision {
    pub action: Action,
    /// The world step this decision belongs to (0-based); a re-decision after ASK keeps it.
    pub step: usize,
    /// Estimated progress towards the goal in [0, 1] (AerialVLA).
    pub progress: Option<f32>,
    /// Estimated probability that the drone should stop here (AerialVLA).
    pub stop_probability: Option<f32>,
    /// The action token the policy chose (CityNav), e.g. `[Forward x2]`.
    pub token: Option<String>,
    /// Whether this decision ran the model (CityNav executes queued primitives without it).
    pub ran_model: bool,
    pub timings: Timings,
}

/// Everything an episode has recorded; kept whatever later steps do.
#[derive(Debug, Clone, Default, PartialEq, Serialize, Deserialize)]
pub struct EpisodeRecord {
    pub pipeline: Option<PipelineKind>,
    pub instruction: String,
    pub start: Option<Pose>,
    /// The pose observed at each step and the decision taken there.
    pub steps: Vec<StepRecord>,
    pub dialogue: Dialogue,
}

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct StepRecord {
    pub step: usize,
    pub pose: Pose,
    pub decision: Decision,
}

#[derive(Debug, Clone)]
pub struct NavigatorOptions {
    /// The pipeline to run; the bundle's first listed pipeline when `None`.
    pub pipeline: Option<PipelineKind>,
    pub load: LoadOptions,
    /// Whether the navigator may ask questions (off when no commander can answer).
    pub ask: bool,
    /// Extra directories to search for plugins (after the bundle directory and the binary's).
    pub plugin_dirs: Vec<PathBuf>,
    /// Plugin kind → configuration fields that replace the manifest's (e.g. a benchmark raising
    /// `decision.max_steps`). Validated by the plugin like the manifest's own.
    pub plugin_overrides: std::collections::BTreeMap<String, serde_json::Value>,
    /// Who writes the AerialVLA questions.
    pub questions: QuestionSource,
    /// Whether the navigator may end an episode by itself. Off, AerialVLA's decision plugin never
    /// takes the stop head (`stop_threshold` 1) and CityNav's policy never picks a token that
    /// stops; only the pipeline's step limit ends the episode. For soaks and for hosts that land
    /// the drone themselves.
    pub may_stop: bool,
    /// Whether CityNav encodes its two images side by side, one per core
    /// (`pipelines.citynav.side_by_side`, which this replaces when set): for benchmarks that
    /// compare both ways in one process.
    pub citynav_side_by_side: Option<bool>,
}

/// Who writes the question of an ASK decision.
#[derive(Debug, Clone, Default, PartialEq)]
pub enum QuestionSource {
    /// The bundle's decoder, from the manifest's question prompt (no asking without a decoder).
    #[default]
    Decoder,
    /// These questions in turn (question k is `list[k % len]`): for hosts without a language model
    /// and for evaluations that must not spend a second per question on generation.
    Fixed(Vec<String>),
}

impl Default for NavigatorOptions {
    fn default() -> Self {
        NavigatorOptions {
            pipeline: None,
            load: LoadOptions::default(),
            ask: true,
            plugin_dirs: Vec::new(),
            plugin_overrides: Default::default(),
            questions: QuestionSource::Decoder,
            may_stop: true,
            citynav_side_by_side: None,
        }
    }
}

/// The loaded bundle and plugin libraries, shared by episodes.
pub struct Navigator {
    pub(crate) bundle: Arc<LoadedBundle>,
    pub(crate) plugins: NavigatorPlugins,
    pipeline: PipelineKind,
    pub(crate) options: NavigatorOptions,
    pub(crate) shared: Shared,
}

/// Encoders and the generator: built once, used by every episode.
pub(crate) enum Shared {
    AerialVla(Box<aerialvla::Shared>),
    CityNav(Box<citynav::Shared>),
}

impl std::fmt::Debug for Navigator {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("Navigator")
            .field("bundle", &self.bundle.bundle.dir)
            .field("pipeline", &self.pipeline)
            .finish()
    }
}

impl Navigator {
    /// Verifies and loads the bundle, opens the plugins the pipeline needs and checks that their
    /// configuration is valid.
    pub fn open(bundle_dir: impl AsRef<Path>, options: NavigatorOptions) -> Result<Navigator> {
        let bundle = Bundle::open(bundle_dir.as_ref())?;
        let pipeline = match options.pipeline {
            Some(p) => p,
            None => {
                let first = bundle.manifest.pipelines.keys().next().ok_or_else(|| Error::Manifest {
                    bundle: bundle.dir.clone(),
                    message: "field `pipelines`: expected at least one of aerialvla, citynav, found none".into(),
                })?;
                PipelineKind::parse(first).ok_or_else(|| Error::Manifest {
                    bundle: bundle.dir.clone(),
                    message: format!("field `pipelines.{first}`: unknown pipeline; expected aerialvla or citynav"),
                })?
            }
        };
        let params = bundle
            .manifest
            .pipelines
            .get(pipeline.name())
            .cloned()
            .ok_or_else(|| Error::Manifest {
                bundle: bundle.dir.clone(),
                message: format!(
                    "field `pipelines.{pipeline}`: expected the pipeline's parameters, found none"
                ),
            })?;
        // Only the graphs this pipeline runs: the decoder only when it writes the questions.
        let mut load = options.load.clone();
        if load.roles.is_none() {
            let decoder = options.ask && options.questions == QuestionSource::Decoder;
            let mut roles = crate::bundle::pipeline_roles(pipeline.name(), decoder);
            // AerialVLA runs either the split vision graph or the whole one, not both: each
            // would hold the same weights.
            if pipeline == PipelineKind::AerialVla {
                match aerialvla::uses_vision_split(&bundle.manifest, &load.variants, &params)? {
                    true => roles.remove("vision"),
                    false => roles.remove("vision_stem") | roles.remove("vision_trunk"),
                };
            }
            load.roles = Some(roles);
        }
        // A caller that sets the thread count gets it: side by side takes one thread per image.
        if pipeline == PipelineKind::CityNav
            && load.lanes.is_empty()
            && load.intra_threads.is_none()
            && citynav::side_by_side(&params, options.citynav_side_by_side)?
        {
            load.lanes = citynav::SIDE_BY_SIDE_LANES
                .iter()
                .map(|&(role, n)| (role.to_string(), n))
                .collect();
        }
        // The plugins (hashed, loaded and configured once) open on a thread of their own while the
        // graphs open: the opening keeps one core busy, the hashing only part of the other.
        let plugin_bundle = bundle.clone();
        let (loaded, plugins) = std::thread::scope(|scope| {
            let plugins = scope.spawn(|| {
                NavigatorPlugins::open(
                    &plugin_bundle,
                    pipeline,
                    &options.plugin_dirs,
                    &options.plugin_overrides,
                )
            });
            let loaded = bundle.load(&load);
            let plugins = plugins.join().unwrap_or_else(|_| {
                Err(Error::Manifest {
                    bundle: plugin_bundle.dir.clone(),
                    message: "field `plugins`: opening the plugins panicked".into(),
                })
            });
            (loaded, plugins)
        });
        // A problem with the graphs is reported first, as when the plugins opened after them.
        let loaded = Arc::new(loaded?);
        let plugins = plugins?;
        let shared = match pipeline {
            PipelineKind::AerialVla => Shared::AerialVla(Box::new(aerialvla::Shared::new(
                &loaded, &params, &options,
            )?)),
            PipelineKind::CityNav => {
                Shared::CityNav(Box::new(citynav::Shared::new(&loaded, &params, &plugins)?))
            }
        };
        Ok(Navigator {
            bundle: loaded,
            plugins,
            pipeline,
            options,
            shared,
        })
    }

    pub fn pipeline(&self) -> PipelineKind {
        self.pipeline
    }

    pub fn bundle(&self) -> &LoadedBundle {
        &self.bundle
    }

    /// The plugin libraries the pipeline opened, for hosts that run a plugin on their own (the
    /// training-data tools run hstf and sta on the backbone's raw features).
    pub fn plugins(&self) -> &NavigatorPlugins {
        &self.plugins
    }

    /// Starts an episode: fresh plugin instances, the instruction as the first dialogue turn.
    pub fn begin(self: &Arc<Self>, instruction: &str, start: Pose) -> Result<Episode> {
        start.check("start pose")?;
        let state = match &self.shared {
            Shared::AerialVla(sh) => {
                State::AerialVla(Box::new(aerialvla::EpisodeState::new(self, sh)?))
            }
            Shared::CityNav(_) => {
                State::CityNav(Box::new(citynav::EpisodeState::new(self, instruction)?))
            }
        };
        Ok(Episode {
            navigator: Arc::clone(self),
            state,
            record: EpisodeRecord {
                pipeline: Some(self.pipeline),
                instruction: instruction.to_string(),
                start: Some(start),
                steps: Vec::new(),
                dialogue: Dialogue::new(instruction),
            },
            step: 0,
            pending_question: None,
            answered: false,
            finished: false,
        })
    }
}

/// The width of the fused token space: the projector's output width.
pub(crate) fn model_dim(bundle: &LoadedBundle) -> Result<usize> {
    let projector = bundle.graph("projector")?;
    match projector.spec.outputs.first().and_then(|t| t.shape.last()) {
        Some(crate::manifest::Dim::Fixed(n)) if *n > 0 => Ok(*n as usize),
        other => Err(Error::Role {
            bundle: bundle.bundle.dir.clone(),
            role: "projector".into(),
            message: format!(
                "expected a fixed model width on the last axis of `embeddings`, found {other:?}"
            ),
        }),
    }
}

enum State {
    AerialVla(Box<aerialvla::EpisodeState>),
    CityNav(Box<citynav::EpisodeState>),
}

/// One navigation episode. `Send`: it may move between threads, one call at a time.
pub struct Episode {
    navigator: Arc<Navigator>,
    state: State,
    record: EpisodeRecord,
    step: usize,
    /// The question of the last ASK, until the step decides again.
    pending_question: Option<String>,
    /// Whether that question has been answered (one answer per question).
    answered: bool,
    finished: bool,
}

impl std::fmt::Debug for Episode {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("Episode")
            .field("pipeline", &self.navigator.pipeline)
            .field("step", &self.step)
            .field("finished", &self.finished)
            .finish()
    }
}

impl Episode {
    /// Decides at the current step. After ASK, call again (after [`Episode::answer`]) with the
    /// same observation: the step decides again and cannot ask twice.
    pub fn step(&mut self, obs: &Observation<'_>) -> Result<Decision> {
        if self.finished {
            return Err(Error::InvalidInput {
                what: "episode step".into(),
                expected: "an episode that has not stopped".into(),
                found: "a step after STOP (begin a new episode)".into(),
            });
        }
        obs.pose.check("pose")?;
        let started = Instant::now();
        let redecide = self.pending_question.is_some();
        let nav = Arc::clone(&self.navigator);
        let mut decision = match (&mut self.state, &nav.shared) {
            (State::AerialVla(s), Shared::AerialVla(sh)) => {
                s.step(&nav, sh, obs, self.step, redecide, &self.record.dialogue)?
            }
            (State::CityNav(s), Shared::CityNav(sh)) => s.step(&nav, sh, obs, self.step)?,
            _ => unreachable!("episode state matches its navigator's pipeline"),
        };
        decision.timings.total_ms = started.elapsed().as_secs_f64() * 1e3;
        // Only a step that succeeded consumes the pending question: after a failure the host can
        // still answer it and decide again.
        self.pending_question = None;
        self.answered = false;
        self.record.steps.push(StepRecord {
            step: self.step,
            pose: obs.pose,
            decision: decision.clone(),
        });
        match &decision.action {
            Action::Ask { question } => self.pending_question = Some(question.clone()),
            Action::Move { .. } => self.step += 1,
            Action::Stop { .. } => self.finished = true,
        }
        Ok(decision)
    }

    /// The commander's answer to the question of the last ASK; it joins the dialogue.
    pub fn answer(&mut self, answer: &str) -> Result<()> {
        let Some(question) = self.pending_question.clone() else {
            return Err(Error::InvalidInput {
                what: "episode answer".into(),
                expected: "an answer right after an ASK decision".into(),
                found: "no question pending".into(),
            });
        };
        if self.answered {
            return Err(Error::InvalidInput {
                what: "episode answer".into(),
                expected: "one answer per question".into(),
                found: "a second answer to the same question".into(),
            });
        }
        self.record.dialogue.turns.push(crate::dialogue::Turn {
            question,
            answer: answer.to_string(),
            step: self.step,
        });
        self.answered = true;
        Ok(())
    }

    /// The question of the last ASK while the step has not decided again.
    pub fn pending_question(&self) -> Option<&str> {
        self.pending_question.as_deref()
    }

    pub fn dialogue(&self) -> &Dialogue {
        &self.record.dialogue
    }

    pub fn record(&self) -> &EpisodeRecord {
        &self.record
    }

    /// World steps taken (MOVE decisions).
    pub fn steps_taken(&self) -> usize {
        self.step
    }

    pub fn is_finished(&self) -> bool {
        self.finished
    }

    pub fn pipeline(&self) -> PipelineKind {
        self.navigator.pipeline
    }
}
