//! Runs navigator episodes in the built-in world. The world is one host of the navigator: it renders
//! the drone's view at each pose, applies the navigator's decisions with the action space's exact
//! semantics, answers questions through a commander, and scores the trajectory as the benchmarks'
//! code does. Used by `aeronav run` / `aeronav eval`, the benchmarks and the end-to-end tests.

pub mod baselines;
pub mod dataset;
pub mod dataset_citynav;
pub mod draw;
pub mod eval;

use std::sync::Arc;

use aeronav_core::image::ImageView;
use aeronav_core::navigator::{Action, Decision, Navigator, Observation, PipelineKind, Pose};
use aeronav_world::commander::{Commander, CommanderContext};
use aeronav_world::landmap::LandmarkMapConfig;
use aeronav_world::metrics::{
    avdn_scores, citynav_scores, AvdnScores, CityNavConvention, CityNavScores,
};
use aeronav_world::{
    AvdnPose, CityNavPose, Dialogue as WorldDialogue, Episode, WaypointState, World,
};
use serde::{Deserialize, Serialize};

#[derive(Debug, thiserror::Error)]
pub enum SimError {
    #[error("navigator: {0}")]
    Navigator(#[from] aeronav_core::Error),
    #[error("world: {0}")]
    World(#[from] aeronav_world::WorldError),
    #[error("episode {id}: {message}")]
    Episode { id: String, message: String },
    #[error("{path}: {message}")]
    Io { path: String, message: String },
}

pub type Result<T> = std::result::Result<T, SimError>;

/// Side of the views the host renders (the vision graphs resize to their own input size).
pub const VIEW_SIZE: u32 = 224;
/// AerialVLA altitude band: views of 40–400 m (AVDN's range) with side = 2 · altitude.
pub const Z_RANGE: (f64, f64) = (20.0, 200.0);

/// One world step as the host saw it.
#[derive(Debug, Clone, Serialize, Deserialize)]
pub struct StepLog {
    pub step: usize,
    pub pose: Pose,
    pub decision: Decision,
    /// The commander's answer, when the decision was ASK.
    pub answer: Option<String>,
    /// Why the world refused a MOVE (the drone stays where it is).
    pub rejected: Option<String>,
}

#[derive(Debug, Clone, Serialize, Deserialize)]
#[serde(tag = "convention")]
pub enum Scores {
    #[serde(rename = "avdn")]
    Avdn(AvdnScores),
    #[serde(rename = "citynav")]
    CityNav {
        vlnce: CityNavScores,
        mgp: CityNavScores,
    },
}

#[derive(Debug, Clone, Serialize, Deserialize)]
pub struct EpisodeResult {
    pub id: String,
    pub split: String,
    pub difficulty: Option<String>,
    pub pipeline: PipelineKind,
    pub instruction: String,
    pub steps: Vec<StepLog>,
    /// Poses visited, the start first.
    pub path: Vec<Pose>,
    pub questions: usize,
    /// How the episode ended: `stop`, `max_steps`.
    pub ended: String,
    pub scores: Scores,
    pub dialogue: String,
}

impl EpisodeResult {
    pub fn success(&self) -> bool {
        match &self.scores {
            Scores::Avdn(s) => s.success,
            Scores::CityNav { vlnce, .. } => vlnce.success,
        }
    }
}

/// Who answers the navigator's questions.
pub enum CommanderChoice {
    Oracle { seed: u64 },
    Custom(Box<dyn Commander>),
    None,
}

fn to_pose_avdn(s: &WaypointState) -> Pose {
    Pose::new(s.x, s.y, s.z, s.heading)
}

/// CityNav yaw is radians, 0 = east, counter-clockwise; aeronav's is compass degrees.
pub fn citynav_to_pose(p: &CityNavPose) -> Pose {
    Pose::new(p.x, p.y, p.z, (90.0 - p.yaw.to_degrees()).rem_euclid(360.0))
}

/// The landmark map as every host hands it to the CityNav pipeline (the built-in world's episodes,
/// the training datasets, the benchmark): egocentric, in the flat palette with the target's
/// centre marked. The orthophoto background is left out: under it the policy's held-out turn
/// accuracy was 0.76–0.86 against 0.85–0.96 on the flat colours (models/training/README.md).
pub fn citynav_landmark_observation(
    map: &aeronav_world::LandmarkMap,
    pose: &CityNavPose,
) -> aeronav_world::RgbFrame {
    map.render_egocentric(pose.xy(), pose.heading_deg(), None)
}

pub fn pose_to_citynav(p: &Pose) -> CityNavPose {
    CityNavPose::new(p.x, p.y, p.z, (90.0 - p.yaw_deg).to_radians())
}

/// Runs one episode to STOP or the episode's step limit; `on_step` sees each step as it happens.
pub fn run_episode(
    navigator: &Arc<Navigator>,
    world: &World,
    episode: &Episode,
    commander: &mut CommanderChoice,
    mut on_step: impl FnMut(&StepLog),
) -> Result<EpisodeResult> {
    let pipeline = navigator.pipeline();
    let missing = |what: &str| SimError::Episode {
        id: episode.id.clone(),
        message: format!("has no {what} task for the {pipeline} pipeline"),
    };
    let mut oracle = match commander {
        CommanderChoice::Oracle { seed } => {
            Some(aeronav_world::OracleCommander::for_episode(episode, *seed))
        }
        _ => None,
    };
    let mut world_dialogue = WorldDialogue::new(episode.instruction.clone());
    let mut logs = Vec::new();
    let mut ended = "max_steps".to_string();

    match pipeline {
        PipelineKind::AerialVla => {
            let task = episode.avdn.as_ref().ok_or_else(|| missing("AVDN"))?;
            let mut state = WaypointState {
                x: task.start.x,
                y: task.start.y,
                z: (task.start.side / 2.0).clamp(Z_RANGE.0, Z_RANGE.1),
                heading: task.start.heading,
            };
            let mut ep = navigator.begin(&episode.instruction, to_pose_avdn(&state))?;
            let mut views: Vec<AvdnPose> = vec![state.view()];
            let mut path = vec![to_pose_avdn(&state)];
            let bounds = task.map_bounds;
            let mut moves = 0;
            while moves < task.max_steps {
                let frame = world.avdn_view(&state.view(), VIEW_SIZE, VIEW_SIZE)?;
                let view =
                    ImageView::packed(frame.width as usize, frame.height as usize, &frame.data)?;
                let pose = to_pose_avdn(&state);
                let obs = Observation {
                    view,
                    pose,
                    landmark_map: None,
                };
                let decision = ep.step(&obs)?;
                let mut log = StepLog {
                    step: decision.step,
                    pose,
                    decision: decision.clone(),
                    answer: None,
                    rejected: None,
                };
                match &decision.action {
                    Action::Ask { question } => {
                        let history = &views[..views.len() - 1];
                        let ctx = CommanderContext::new(
                            Some(&world.layout),
                            episode,
                            state.view(),
                            history,
                            moves,
                            &world_dialogue,
                        );
                        let answer = answer(commander, oracle.as_mut(), question, &ctx);
                        if let Some(a) = &answer {
                            world_dialogue.record(moves, question, a);
                            ep.answer(a)?;
                        }
                        log.answer = answer;
                    }
                    Action::Move { target } => {
                        let delta = [target.x - state.x, target.y - state.y, target.z - state.z];
                        match aeronav_world::aerialvla_step(&state, delta, &bounds, Z_RANGE) {
                            Ok(next) => state = next,
                            Err(e) => log.rejected = Some(e.to_string()),
                        }
                        moves += 1;
                        views.push(state.view());
                        path.push(to_pose_avdn(&state));
                    }
                    Action::Stop { .. } => ended = "stop".into(),
                }
                on_step(&log);
                logs.push(log);
                if ended == "stop" {
                    break;
                }
            }
            let scores = Scores::Avdn(avdn_scores(&views, &task.goal_corners)?);
            Ok(finish(
                episode,
                pipeline,
                logs,
                path,
                ended,
                scores,
                &world_dialogue,
            ))
        }
        PipelineKind::CityNav => {
            let task = episode.citynav.as_ref().ok_or_else(|| missing("CityNav"))?;
            let mut pose = task.start;
            let mut ep = navigator.begin(&episode.instruction, citynav_to_pose(&pose))?;
            let mut map = world.landmark_map(episode, LandmarkMapConfig::default());
            let mut positions = vec![[pose.x, pose.y, pose.z]];
            let mut path = vec![citynav_to_pose(&pose)];
            let mut moves = 0;
            while moves < task.max_steps {
                let frame = world.citynav_view(&pose, VIEW_SIZE, VIEW_SIZE)?;
                map.mark_view(&pose.view_corners(task.ground_level));
                let ours = citynav_to_pose(&pose);
                let lm = citynav_landmark_observation(&map, &pose);
                let obs = Observation {
                    view: ImageView::packed(
                        frame.width as usize,
                        frame.height as usize,
                        &frame.data,
                    )?,
                    pose: ours,
                    landmark_map: Some(ImageView::packed(
                        lm.width as usize,
                        lm.height as usize,
                        &lm.data,
                    )?),
                };
                let decision = ep.step(&obs)?;
                let mut log = StepLog {
                    step: decision.step,
                    pose: ours,
                    decision: decision.clone(),
                    answer: None,
                    rejected: None,
                };
                match &decision.action {
                    Action::Move { target } => {
                        let next = pose_to_citynav(target);
                        if next.z <= task.ground_level + 1.0 {
                            log.rejected = Some(format!(
                                "altitude {:.1} m is at or below the ground",
                                next.z
                            ));
                        } else {
                            pose = next;
                        }
                        moves += 1;
                        positions.push([pose.x, pose.y, pose.z]);
                        path.push(citynav_to_pose(&pose));
                    }
                    Action::Stop { .. } => ended = "stop".into(),
                    Action::Ask { question } => {
                        let ctx = CommanderContext::from_citynav(
                            Some(&world.layout),
                            episode,
                            &pose,
                            &[],
                            moves,
                            &world_dialogue,
                        );
                        let a = answer(commander, oracle.as_mut(), question, &ctx);
                        if let Some(a) = &a {
                            world_dialogue.record(moves, question, a);
                            ep.answer(a)?;
                        }
                        log.answer = a;
                    }
                }
                on_step(&log);
                logs.push(log);
                if ended == "stop" {
                    break;
                }
            }
            let vlnce = citynav_scores(&positions, task.goal, CityNavConvention::Vlnce, 20.0)?;
            let mgp = citynav_scores(
                &positions,
                task.goal,
                CityNavConvention::GoalPredictor,
                20.0,
            )?;
            Ok(finish(
                episode,
                pipeline,
                logs,
                path,
                ended,
                Scores::CityNav { vlnce, mgp },
                &world_dialogue,
            ))
        }
    }
}

fn answer(
    choice: &mut CommanderChoice,
    oracle: Option<&mut aeronav_world::OracleCommander>,
    question: &str,
    ctx: &CommanderContext,
) -> Option<String> {
    match (choice, oracle) {
        (_, Some(o)) => Some(o.answer(question, ctx)),
        (CommanderChoice::Custom(c), None) => Some(c.answer(question, ctx)),
        _ => None,
    }
}

fn finish(
    episode: &Episode,
    pipeline: PipelineKind,
    steps: Vec<StepLog>,
    path: Vec<Pose>,
    ended: String,
    scores: Scores,
    dialogue: &WorldDialogue,
) -> EpisodeResult {
    EpisodeResult {
        id: episode.id.clone(),
        split: episode.split.clone(),
        difficulty: episode.difficulty.map(|d| d.name().to_string()),
        pipeline,
        instruction: episode.instruction.clone(),
        questions: steps
            .iter()
            .filter(|s| matches!(s.decision.action, Action::Ask { .. }))
            .count(),
        steps,
        path,
        ended,
        scores,
        dialogue: dialogue.to_avdn_string(),
    }
}
