//! Benchmark episodes in the built-in world: the navigator opened as the benchmarks need it (asking
//! off, plugin overrides for long episodes), and a host loop that renders each view, steps the
//! navigator, executes its MOVE with the world's action semantics and optionally dumps everything
//! for the Python reference.
//!
//! The host is the same as `aeronav_sim::run_episode` except that the number of world steps is the
//! caller's (not the task's `max_steps`), and that an AerialVLA move is also refused when its view
//! would leave the hstf canvas (centred on the first view), because a view wholly outside the canvas
//! is an error for the map builder: the benchmark keeps the drone where the map can hold it.

use std::collections::BTreeMap;
use std::path::{Path, PathBuf};
use std::sync::Arc;

use aeronav_core::bundle::LoadOptions;
use aeronav_core::image::ImageView;
use aeronav_core::navigator::{
    Action, Decision, Navigator, NavigatorOptions, Observation, PipelineKind, Pose,
};
use aeronav_sim::{citynav_to_pose, pose_to_citynav, VIEW_SIZE, Z_RANGE};
use aeronav_world::landmap::LandmarkMapConfig;
use aeronav_world::{generate_split, Episode, Split, SplitOptions, WaypointState, World};
use serde_json::{json, Value};

use crate::dump::{DumpMeta, DumpWriter, DUMP_FORMAT};
use crate::error::{BenchError, Result};
use crate::stats::StepTiming;

/// The plugin kinds each pipeline instantiates (as the navigator does).
pub fn plugin_kinds(pipeline: PipelineKind) -> &'static [&'static str] {
    match pipeline {
        PipelineKind::AerialVla => &["map_builder", "history_cropper", "decision"],
        PipelineKind::CityNav => &["action_grouping"],
    }
}

/// Where the plugin libraries are looked for besides the standard search path: next to the running
/// executable and in its `deps/` folder (where cargo puts cdylib dependencies).
pub fn plugin_dirs() -> Vec<PathBuf> {
    let mut dirs = Vec::new();
    if let Some(dir) = std::env::current_exe()
        .ok()
        .and_then(|e| e.parent().map(Path::to_path_buf))
    {
        dirs.push(dir.join("deps"));
        dirs.push(dir);
    }
    dirs
}

/// The overrides of a benchmark episode of `steps` world steps: asking off, and for AerialVLA a
/// step budget of at least `steps`; with `never_stop` the stop head cannot end the episode early
/// (`stop_threshold` 1: a probability never exceeds it), so every episode has the same length.
pub fn bench_overrides(
    pipeline: PipelineKind,
    steps: usize,
    never_stop: bool,
) -> BTreeMap<String, Value> {
    let mut out = BTreeMap::new();
    if pipeline == PipelineKind::AerialVla {
        let mut decision = json!({"ask": false, "max_steps": steps.max(1)});
        if never_stop {
            decision["stop_threshold"] = json!(1.0);
        }
        out.insert("decision".to_string(), decision);
    }
    out
}

/// A navigator with asking disabled, the given overrides and the bench's plugin directories.
pub fn open_navigator(
    bundle: &Path,
    pipeline: PipelineKind,
    overrides: &BTreeMap<String, Value>,
    ort_lib: Option<&Path>,
) -> Result<Arc<Navigator>> {
    let options = bench_options(pipeline, overrides, ort_lib);
    Ok(Arc::new(Navigator::open(bundle, options)?))
}

/// The options [`open_navigator`] opens with, for a host that changes one of them first.
pub fn bench_options(
    pipeline: PipelineKind,
    overrides: &BTreeMap<String, Value>,
    ort_lib: Option<&Path>,
) -> NavigatorOptions {
    NavigatorOptions {
        pipeline: Some(pipeline),
        load: LoadOptions {
            ort_library: ort_lib.map(Path::to_path_buf),
            ..LoadOptions::default()
        },
        ask: false,
        plugin_dirs: plugin_dirs(),
        plugin_overrides: overrides.clone(),
        ..NavigatorOptions::default()
    }
}

/// `base` with the fields of `extra` replacing its own, as the navigator merges plugin overrides.
pub fn merged_config(base: &Value, extra: Option<&Value>) -> Value {
    let mut out = match base {
        Value::Null => Value::Object(Default::default()),
        other => other.clone(),
    };
    if let (Some(obj), Some(extra)) = (out.as_object_mut(), extra.and_then(Value::as_object)) {
        for (k, v) in extra {
            obj.insert(k.clone(), v.clone());
        }
    }
    out
}

/// The world and the episode a benchmark drives.
pub struct BenchWorld {
    pub world: World,
    pub episode: Episode,
}

impl BenchWorld {
    /// Episode `index` of test-unseen world `seed` (2000–2049), as `aeronav run` picks it.
    pub fn new(seed: u64, index: usize) -> Result<BenchWorld> {
        let split = Split::TestUnseen;
        if !split.world_seeds().contains(&seed) {
            return Err(BenchError::invalid(
                "world seed",
                format!("a test-unseen seed in {:?}", split.world_seeds()),
                seed.to_string(),
            ));
        }
        let opts = SplitOptions::default();
        let before = (seed - split.world_seeds().start) as usize;
        let episodes = generate_split(split, (before + 1) * opts.episodes_per_world, &opts)?;
        let episode = episodes
            .into_iter()
            .filter(|e| e.world_seed() == Some(seed))
            .nth(index)
            .ok_or_else(|| {
                BenchError::invalid(
                    "episode index",
                    format!("fewer than {} episodes per world", opts.episodes_per_world),
                    index.to_string(),
                )
            })?;
        let world = World::generate(seed, &opts.world_config)?;
        Ok(BenchWorld { world, episode })
    }
}

/// One decision as the host saw it.
#[derive(Debug, Clone)]
pub struct HostStep {
    pub pose: Pose,
    pub decision: Decision,
    pub rejected: bool,
}

impl HostStep {
    pub fn timing(&self) -> StepTiming {
        StepTiming {
            step: self.decision.step,
            stages: self.decision.timings.stages.clone(),
            total_ms: self.decision.timings.total_ms,
        }
    }
}

/// The dump's description of a run of `nav` on `bw`.
pub fn dump_meta(
    nav: &Navigator,
    bw: &BenchWorld,
    overrides: &BTreeMap<String, Value>,
) -> Result<DumpMeta> {
    let manifest = &nav.bundle().bundle.manifest;
    let pipeline = nav.pipeline();
    let mut plugin_configs = BTreeMap::new();
    for kind in plugin_kinds(pipeline) {
        let base = manifest
            .plugins
            .get(*kind)
            .and_then(|e| e.get("config"))
            .cloned()
            .unwrap_or(Value::Null);
        plugin_configs.insert(kind.to_string(), merged_config(&base, overrides.get(*kind)));
    }
    let bundle = nav.bundle().bundle.dir.clone();
    let bundle = bundle.canonicalize().unwrap_or(bundle);
    Ok(DumpMeta {
        format: DUMP_FORMAT,
        pipeline,
        bundle,
        instruction: bw.episode.instruction.clone(),
        start: start_pose(bw, pipeline)?,
        world_seed: bw.episode.world_seed().unwrap_or(0),
        episode_id: bw.episode.id.clone(),
        plugin_overrides: overrides.clone(),
        plugin_configs,
        pipeline_params: manifest
            .pipelines
            .get(pipeline.name())
            .cloned()
            .unwrap_or(Value::Null),
        ask: false,
    })
}

fn missing(bw: &BenchWorld, what: &str) -> BenchError {
    BenchError::invalid(
        format!("episode {}", bw.episode.id),
        format!("an {what} task"),
        "none",
    )
}

fn avdn_start(bw: &BenchWorld) -> Result<WaypointState> {
    let task = bw
        .episode
        .avdn
        .as_ref()
        .ok_or_else(|| missing(bw, "AVDN"))?;
    Ok(WaypointState {
        x: task.start.x,
        y: task.start.y,
        z: (task.start.side / 2.0).clamp(Z_RANGE.0, Z_RANGE.1),
        heading: task.start.heading,
    })
}

fn start_pose(bw: &BenchWorld, pipeline: PipelineKind) -> Result<Pose> {
    Ok(match pipeline {
        PipelineKind::AerialVla => {
            let s = avdn_start(bw)?;
            Pose::new(s.x, s.y, s.z, s.heading)
        }
        PipelineKind::CityNav => citynav_to_pose(
            &bw.episode
                .citynav
                .as_ref()
                .ok_or_else(|| missing(bw, "CityNav"))?
                .start,
        ),
    })
}

/// Half the side of the hstf canvas in metres (the manifest's `max_extent_m`, default 1024).
fn canvas_half_extent(nav: &Navigator) -> f64 {
    nav.bundle()
        .bundle
        .manifest
        .plugins
        .get("map_builder")
        .and_then(|e| e.get("config"))
        .and_then(|c| c.get("max_extent_m"))
        .and_then(Value::as_f64)
        .unwrap_or(1024.0)
        / 2.0
}

/// Runs one episode of at most `world_steps` world steps (fewer if the navigator stops), dumping
/// every observation and decision when `dump` is given.
pub fn run_episode(
    nav: &Arc<Navigator>,
    bw: &BenchWorld,
    world_steps: usize,
    dump: Option<&mut DumpWriter>,
) -> Result<Vec<HostStep>> {
    let mut out = Vec::new();
    host_episode(nav, bw, world_steps, dump, |step| {
        out.push(step);
        Ok(())
    })?;
    Ok(out)
}

/// The benchmark host: one episode of at most `world_steps` world steps in the built-in world,
/// each step handed to `on_step` as it happens (nothing kept). Every MOVE is executed with the
/// world's action semantics unless it would take the drone where the world cannot show it — for
/// AerialVLA off the task's map or the hstf canvas (centred on the first view), for CityNav off the
/// world, above 300 m or onto the ground —, in which case the drone stays (`HostStep::rejected`)
/// and the navigator decides again from there. A STOP ends the episode; an ASK is an error (the
/// benchmark's navigators do not ask).
pub fn host_episode(
    nav: &Arc<Navigator>,
    bw: &BenchWorld,
    world_steps: usize,
    mut dump: Option<&mut DumpWriter>,
    mut on_step: impl FnMut(HostStep) -> Result<()>,
) -> Result<()> {
    let pipeline = nav.pipeline();
    let mut done = 0;
    match pipeline {
        PipelineKind::AerialVla => {
            let task = bw
                .episode
                .avdn
                .as_ref()
                .ok_or_else(|| missing(bw, "AVDN"))?;
            let mut state = avdn_start(bw)?;
            let start = state;
            let half = canvas_half_extent(nav);
            let mut ep = nav.begin(
                &bw.episode.instruction,
                Pose::new(state.x, state.y, state.z, state.heading),
            )?;
            while done < world_steps {
                let frame = bw.world.avdn_view(&state.view(), VIEW_SIZE, VIEW_SIZE)?;
                let (w, h) = (frame.width as usize, frame.height as usize);
                let pose = Pose::new(state.x, state.y, state.z, state.heading);
                let obs = Observation {
                    view: ImageView::packed(w, h, &frame.data)?,
                    pose,
                    landmark_map: None,
                };
                let decision = ep.step(&obs)?;
                if let Some(d) = dump.as_deref_mut() {
                    d.push(pose, (w, h, &frame.data), None, &decision)?;
                }
                let mut rejected = false;
                let stop = match &decision.action {
                    Action::Move { target } => {
                        let delta = [target.x - state.x, target.y - state.y, target.z - state.z];
                        match aeronav_world::aerialvla_step(
                            &state,
                            delta,
                            &task.map_bounds,
                            Z_RANGE,
                        ) {
                            // The view's half-diagonal is z·√2 (side 2z); 2 m of margin.
                            Ok(next)
                                if (next.x - start.x).abs() + next.z * 2f64.sqrt() + 2.0 < half
                                    && (next.y - start.y).abs() + next.z * 2f64.sqrt() + 2.0
                                        < half =>
                            {
                                state = next
                            }
                            _ => rejected = true,
                        }
                        false
                    }
                    Action::Stop { .. } => true,
                    Action::Ask { question } => {
                        return Err(BenchError::invalid(
                            "benchmark episode",
                            "no questions (asking is disabled)",
                            format!("ASK \"{question}\""),
                        ))
                    }
                };
                done += 1;
                on_step(HostStep {
                    pose,
                    decision,
                    rejected,
                })?;
                if stop {
                    break;
                }
            }
        }
        PipelineKind::CityNav => {
            let task = bw
                .episode
                .citynav
                .as_ref()
                .ok_or_else(|| missing(bw, "CityNav"))?;
            let mut pose = task.start;
            let mut ep = nav.begin(&bw.episode.instruction, citynav_to_pose(&pose))?;
            let mut map = bw
                .world
                .landmark_map(&bw.episode, LandmarkMapConfig::default());
            let world_bounds = bw.world.bounds();
            while done < world_steps {
                let frame = bw.world.citynav_view(&pose, VIEW_SIZE, VIEW_SIZE)?;
                map.mark_view(&pose.view_corners(task.ground_level));
                let ours = citynav_to_pose(&pose);
                let lm = aeronav_sim::citynav_landmark_observation(&map, &pose);
                let (w, h) = (frame.width as usize, frame.height as usize);
                let (lw, lh) = (lm.width as usize, lm.height as usize);
                let obs = Observation {
                    view: ImageView::packed(w, h, &frame.data)?,
                    pose: ours,
                    landmark_map: Some(ImageView::packed(lw, lh, &lm.data)?),
                };
                let decision = ep.step(&obs)?;
                if let Some(d) = dump.as_deref_mut() {
                    d.push(
                        ours,
                        (w, h, &frame.data),
                        Some((lw, lh, &lm.data)),
                        &decision,
                    )?;
                }
                let mut rejected = false;
                let stop = match &decision.action {
                    Action::Move { target } => {
                        let next = pose_to_citynav(target);
                        // The view's half side is z − ground; keep it over the world.
                        let r = next.z - task.ground_level;
                        let inside = next.x - r > world_bounds.x_min
                            && next.x + r < world_bounds.x_max
                            && next.y - r > world_bounds.y_min
                            && next.y + r < world_bounds.y_max;
                        if next.z <= task.ground_level + 1.0 || next.z > 300.0 || !inside {
                            rejected = true;
                        } else {
                            pose = next;
                        }
                        false
                    }
                    Action::Stop { .. } => true,
                    Action::Ask { question } => {
                        return Err(BenchError::invalid(
                            "benchmark episode",
                            "no questions (asking is disabled)",
                            format!("ASK \"{question}\""),
                        ))
                    }
                };
                done += 1;
                on_step(HostStep {
                    pose: ours,
                    decision,
                    rejected,
                })?;
                if stop {
                    break;
                }
            }
        }
    }
    Ok(())
}

/// Runs one episode and writes it as a dump into `dir`.
pub fn dump_episode(
    nav: &Arc<Navigator>,
    bw: &BenchWorld,
    world_steps: usize,
    overrides: &BTreeMap<String, Value>,
    dir: &Path,
) -> Result<(crate::dump::Dump, Vec<HostStep>)> {
    let mut writer = DumpWriter::create(dir, dump_meta(nav, bw, overrides)?)?;
    let steps = run_episode(nav, bw, world_steps, Some(&mut writer))?;
    Ok((writer.finish()?, steps))
}
