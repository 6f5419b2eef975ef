//! Training data for the AerialVLA pipeline's trainable graphs, computed with the runtime's own ONNX
//! sessions and plugins so that training sees exactly the inputs inference sees.
//!
//! The trainable graphs (projector, STA, policy, heads) are trained outside Rust; what they need
//! from here are the frozen parts' outputs at every state an episode visits:
//!
//! - the vision backbone's raw tokens (before the projector) of the view and of the hstf map (global
//!   view + AnyRes tiles), each averaged over its tokens. The trained projector is linear, so the
//!   mean of projected tokens is the projection of the mean: training on means is exact;
//! - the sta plugin's crops, run on the raw feature grid: per past step its pooled view tokens and,
//!   per radius, the masked mean of its cropped map cells (again exact under a linear projector);
//! - the text encoder's states of the dialogue as the navigator fits it into the encoder's context;
//! - the optimal action back to the goal from the state (OTDA's label), the stop / ask / progress
//!   labels.
//!
//! Two behaviours visit states: `teacher` follows the optimal action (with seeded noise) and asks
//! the oracle at most steps — the ground-truth samples V_g; `policy` lets a navigator (a bundle
//! being trained) fly, asking with fixed questions, and labels every state it reaches with the
//! optimal action from there — the OTDA samples V_o.

use std::fs::File;
use std::io::{BufWriter, Write};
use std::path::{Path, PathBuf};
use std::sync::Arc;

use aeronav_core::dialogue::Dialogue as CoreDialogue;
use aeronav_core::encoders::{TextEncoder, VisionEncoder};
use aeronav_core::image::ImageView;
use aeronav_core::navigator::{Action, Navigator, Observation, Pose};
use aeronav_plugin_host::{Dim, PluginInstance, TensorRef};
use aeronav_world::commander::{Commander, CommanderContext};
use aeronav_world::{
    generate_split, AvdnPose, Dialogue as WorldDialogue, Episode, OracleCommander, Split,
    SplitOptions, WaypointState, World,
};
use serde::Serialize;
use serde_json::json;

use crate::dataset_citynav::f32_to_f16_bits;
use crate::{Result, SimError, VIEW_SIZE, Z_RANGE};

/// How the states of an episode are chosen.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize)]
#[serde(rename_all = "snake_case")]
pub enum Behaviour {
    Teacher,
    Policy,
}

#[derive(Debug, Clone)]
pub struct DatasetOptions {
    pub split: Split,
    pub episodes: usize,
    /// Episodes taken from each world (fewer: more worlds, more variety).
    pub episodes_per_world: usize,
    /// Varies the episode stream (SplitOptions::seed) without changing the worlds.
    pub episode_seed: u64,
    pub behaviour: Behaviour,
    /// Teacher: probability of asking at a step; policy: the navigator decides.
    pub ask_probability: f64,
    /// Teacher: share of episodes that never ask (the instruction alone).
    pub silent_share: f64,
    /// Teacher: standard deviation (m) of the noise added to each horizontal move.
    pub noise_m: f64,
    pub seed: u64,
    /// Questions the host asks (teacher) or the navigator asks (policy), in turn.
    pub questions: Vec<String>,
    /// Longest history the sta crops are stored for (older steps are dropped, newest kept).
    pub max_history: usize,
    /// After each answer, this many more answers to the same question in other phrasings (from
    /// differently seeded oracles), stored as extra samples of the same state.
    pub extra_answers: usize,
    /// Horizontal and vertical move limits of the decision plugin, for the optimal action.
    pub max_horizontal_m: f64,
    pub max_vertical_m: f64,
}

/// The questions asked while training data is collected: the direction and distance questions of
/// `aeronav eval --questions fixed`, two whose answers give less (a confirmation: a clock
/// direction only; a description: no distance), so the policy also learns from weak answers, and
/// two general ones like those the bundle's decoder writes ("What is the destination?"), which
/// the oracle answers with direction, distance and the target's description.
pub const TRAINING_QUESTIONS: &[&str] = &[
    "Which way should I go, and how far is it?",
    "Where is the destination from my current position?",
    "Am I at the destination yet?",
    "What does the destination look like?",
    "What is the destination?",
    "What should I do now?",
];

/// The optimal move from `state` towards the goal: the ground-truth path's rule (aim at the goal,
/// descend so the view side is the goal side plus 0.8 × the remaining distance), clamped to the
/// decision plugin's limits.
pub fn optimal_delta(
    state: &WaypointState,
    goal: [f64; 2],
    goal_side: f64,
    start_side: f64,
    max_horizontal_m: f64,
    max_vertical_m: f64,
) -> [f64; 3] {
    let (dx, dy) = (goal[0] - state.x, goal[1] - state.y);
    let d = dx.hypot(dy);
    let side = 2.0 * state.z;
    let want_side = if d <= side / 2.0 {
        goal_side
    } else {
        (goal_side + 0.8 * (d - side / 2.0)).clamp(goal_side, start_side.max(goal_side))
    };
    let scale = if d > max_horizontal_m {
        max_horizontal_m / d
    } else {
        1.0
    };
    let want_z = (want_side / 2.0).clamp(Z_RANGE.0, Z_RANGE.1);
    let dz = (want_z - state.z).clamp(-max_vertical_m, max_vertical_m);
    [dx * scale, dy * scale, dz]
}

/// One sample: a state with the dialogue the model sees there.
#[derive(Debug, Clone, Serialize)]
pub struct SampleInfo {
    pub episode: String,
    /// Move index within the episode (0 = the start).
    pub step: usize,
    /// `before_ask`: the dialogue as the step began; `after_answer`: with this step's answer.
    pub phase: &'static str,
    /// Row in the per-step arrays (view, map, sta).
    pub state_row: usize,
    pub questions: usize,
}

/// Writes the arrays as they are produced.
struct Writer {
    dir: PathBuf,
    view: Vec<f32>,
    map: Vec<f32>,
    sta: Vec<f32>,
    sta_mask: Vec<f32>,
    sta_step: Vec<i64>,
    /// Half-precision bits: the largest array by far.
    dialogue: Vec<u16>,
    dialogue_mask: Vec<f32>,
    /// Per sample: dx, dy, dz (optimal, metres), stop, ask, progress, ask_weight.
    labels: Vec<f32>,
    /// Per state: x, y, z, heading, goal x, goal y, goal side, start x, start y.
    geometry: Vec<f64>,
    samples: Vec<SampleInfo>,
    states: usize,
    dim: usize,
    radii: usize,
    max_history: usize,
    text_len: usize,
    text_dim: usize,
}

fn io_err(path: &Path, e: impl std::fmt::Display) -> SimError {
    SimError::Io {
        path: path.display().to_string(),
        message: e.to_string(),
    }
}

fn write_npy(path: &Path, descr: &str, shape: &[usize], body: &[u8]) -> Result<()> {
    let dims: Vec<String> = shape.iter().map(|d| d.to_string()).collect();
    let shape_txt = if dims.len() == 1 {
        format!("({},)", dims[0])
    } else {
        format!("({})", dims.join(", "))
    };
    let mut header =
        format!("{{'descr': '{descr}', 'fortran_order': False, 'shape': {shape_txt}, }}");
    let total = 10 + header.len() + 1;
    header.push_str(&" ".repeat((64 - total % 64) % 64));
    header.push('\n');
    let file = File::create(path).map_err(|e| io_err(path, e))?;
    let mut w = BufWriter::new(file);
    w.write_all(b"\x93NUMPY\x01\x00")
        .and_then(|_| w.write_all(&(header.len() as u16).to_le_bytes()))
        .and_then(|_| w.write_all(header.as_bytes()))
        .and_then(|_| w.write_all(body))
        .and_then(|_| w.flush())
        .map_err(|e| io_err(path, e))
}

fn f16_body(v: &[f32]) -> Vec<u8> {
    v.iter()
        .flat_map(|&x| f32_to_f16_bits(x).to_le_bytes())
        .collect()
}

fn f32_body(v: &[f32]) -> Vec<u8> {
    v.iter().flat_map(|x| x.to_le_bytes()).collect()
}

impl Writer {
    fn finish(self, options: &DatasetOptions) -> Result<DatasetSummary> {
        let d = &self.dir;
        let (n, s) = (self.samples.len(), self.states);
        write_npy(
            &d.join("view.npy"),
            "<f2",
            &[s, self.dim],
            &f16_body(&self.view),
        )?;
        write_npy(
            &d.join("map.npy"),
            "<f2",
            &[s, self.dim],
            &f16_body(&self.map),
        )?;
        let h = self.max_history;
        write_npy(
            &d.join("sta.npy"),
            "<f2",
            &[s, h, 1 + self.radii, self.dim],
            &f16_body(&self.sta),
        )?;
        write_npy(
            &d.join("sta_mask.npy"),
            "<f4",
            &[s, h],
            &f32_body(&self.sta_mask),
        )?;
        let steps: Vec<u8> = self.sta_step.iter().flat_map(|x| x.to_le_bytes()).collect();
        write_npy(&d.join("sta_step.npy"), "<i8", &[s, h], &steps)?;
        write_npy(
            &d.join("dialogue.npy"),
            "<f2",
            &[n, self.text_len, self.text_dim],
            &self
                .dialogue
                .iter()
                .flat_map(|b| b.to_le_bytes())
                .collect::<Vec<u8>>(),
        )?;
        write_npy(
            &d.join("dialogue_mask.npy"),
            "<f4",
            &[n, self.text_len],
            &f32_body(&self.dialogue_mask),
        )?;
        write_npy(
            &d.join("labels.npy"),
            "<f4",
            &[n, LABELS],
            &f32_body(&self.labels),
        )?;
        let geo: Vec<u8> = self.geometry.iter().flat_map(|x| x.to_le_bytes()).collect();
        write_npy(&d.join("geometry.npy"), "<f8", &[s, GEOMETRY], &geo)?;
        let rows: Vec<usize> = self.samples.iter().map(|x| x.state_row).collect();
        let rows_b: Vec<u8> = rows
            .iter()
            .flat_map(|&x| (x as i64).to_le_bytes())
            .collect();
        write_npy(&d.join("state_row.npy"), "<i8", &[n], &rows_b)?;
        let summary = DatasetSummary {
            behaviour: options.behaviour,
            split: options.split.name().to_string(),
            samples: n,
            states: s,
            feature_dim: self.dim,
            radii: self.radii,
            max_history: h,
            text_len: self.text_len,
            text_dim: self.text_dim,
            labels: "dx, dy, dz (optimal move, m), stop, ask, progress, ask_weight",
            geometry: "x, y, z, heading, goal x, goal y, goal side, start x, start y",
        };
        let index = json!({"summary": summary, "samples": self.samples});
        let path = d.join("index.json");
        std::fs::write(&path, serde_json::to_vec(&index).unwrap_or_default())
            .map_err(|e| io_err(&path, e))?;
        Ok(summary)
    }
}

const LABELS: usize = 7;
const GEOMETRY: usize = 9;

#[derive(Debug, Clone, Serialize)]
pub struct DatasetSummary {
    pub behaviour: Behaviour,
    pub split: String,
    pub samples: usize,
    pub states: usize,
    pub feature_dim: usize,
    pub radii: usize,
    pub max_history: usize,
    pub text_len: usize,
    pub text_dim: usize,
    pub labels: &'static str,
    pub geometry: &'static str,
}

/// SplitMix64: a small seeded stream for the teacher's noise and choices.
struct Rng(u64);

impl Rng {
    fn next(&mut self) -> u64 {
        self.0 = self.0.wrapping_add(0x9e37_79b9_7f4a_7c15);
        let mut z = self.0;
        z = (z ^ (z >> 30)).wrapping_mul(0xbf58_476d_1ce4_e5b9);
        z = (z ^ (z >> 27)).wrapping_mul(0x94d0_49bb_1331_11eb);
        z ^ (z >> 31)
    }
    fn uniform(&mut self) -> f64 {
        (self.next() >> 11) as f64 / (1u64 << 53) as f64
    }
    fn normal(&mut self) -> f64 {
        let (u, v) = (self.uniform().max(1e-12), self.uniform());
        (-2.0 * u.ln()).sqrt() * (std::f64::consts::TAU * v).cos()
    }
}

/// The frozen parts, run as the navigator runs them but on raw backbone features.
struct Frozen {
    vision: VisionEncoder,
    map_vision: VisionEncoder,
    text: TextEncoder,
    hstf: PluginInstance,
    sta: PluginInstance,
    packed: Vec<u8>,
}

struct StateFeatures {
    view_mean: Vec<f32>,
    map_mean: Vec<f32>,
    /// [max_history, 1 + radii, dim], the newest steps last; mask and step index per row.
    sta: Vec<f32>,
    sta_mask: Vec<f32>,
    sta_step: Vec<i64>,
    radii: usize,
}

fn mean_tokens(t: &aeronav_core::Tensor, image: usize) -> Vec<f32> {
    let (n, d) = (t.shape[1], t.shape[2]);
    let data = t.as_f32().unwrap_or_default();
    let mut out = vec![0.0f32; d];
    for k in 0..n {
        let row = &data[(image * n + k) * d..(image * n + k + 1) * d];
        for (o, v) in out.iter_mut().zip(row) {
            *o += v;
        }
    }
    out.iter_mut().for_each(|o| *o /= n as f32);
    out
}

fn plugin(kind: &str) -> impl Fn(aeronav_plugin_host::PluginError) -> SimError + '_ {
    move |e| SimError::Episode {
        id: kind.to_string(),
        message: e.to_string(),
    }
}

impl Frozen {
    fn new(nav: &Navigator) -> Result<Frozen> {
        let bundle = nav.bundle();
        let map_role = if bundle.graphs.contains_key("map_vision") {
            "map_vision"
        } else {
            "vision"
        };
        Ok(Frozen {
            vision: VisionEncoder::new(bundle, "vision", false)?,
            map_vision: VisionEncoder::new(bundle, map_role, false)?,
            text: TextEncoder::new(bundle)?,
            hstf: nav.plugins().instantiate("map_builder", &json!({}))?,
            sta: nav.plugins().instantiate("history_cropper", &json!({}))?,
            packed: Vec::new(),
        })
    }

    fn reset(&mut self) -> Result<()> {
        self.hstf.reset().map_err(plugin("map_builder"))?;
        self.sta.reset().map_err(plugin("history_cropper"))?;
        Ok(())
    }

    /// One state: the view into the map, the crops of every step so far (this one included).
    fn state(
        &mut self,
        view: &ImageView<'_>,
        pose: &Pose,
        max_history: usize,
    ) -> Result<StateFeatures> {
        let view_tokens = self.vision.encode(view)?;
        let d = view_tokens.shape[2];
        let view_mean = mean_tokens(&view_tokens, 0);
        self.packed.clear();
        for row in 0..view.height {
            self.packed.extend_from_slice(
                &view.data[row * view.stride..row * view.stride + view.width * 3],
            );
        }
        let pose4 = [pose.x, pose.y, pose.z, pose.yaw_deg];
        let e = plugin("map_builder");
        let out = self
            .hstf
            .process(&[
                TensorRef::new("view", &[view.height, view.width, 3], &self.packed).map_err(&e)?,
                TensorRef::new("pose", &[4], &pose4).map_err(&e)?,
            ])
            .map_err(&e)?;
        let (tile_shape, tiles) = out.array::<u8>("tiles").map_err(&e)?;
        let grid = out
            .tensor::<i64>("tile_grid", &[Dim::Exact(2)])
            .map_err(&e)?;
        let (g_shape, global) = out.array::<u8>("global_view").map_err(&e)?;
        let gfw: Vec<f64> = out
            .tensor::<f64>("grid_from_world", &[Dim::Exact(2), Dim::Exact(3)])
            .map_err(&e)?
            .to_vec();
        let (rows, cols) = (grid[0] as usize, grid[1] as usize);
        let tile = tile_shape.dims()[1];
        let mut images = vec![ImageView::packed(
            g_shape.dims()[1],
            g_shape.dims()[0],
            global,
        )?];
        for k in 0..rows * cols {
            let bytes = &tiles[k * tile * tile * 3..(k + 1) * tile * tile * 3];
            images.push(ImageView::packed(tile, tile, bytes)?);
        }
        let encoded = self.map_vision.encode_batch(&images)?;
        drop(out);
        let (n_img, n_tok) = (encoded.shape[0], encoded.shape[1]);
        let data = encoded.as_f32().unwrap_or_default();
        let mut map_mean = vec![0.0f32; d];
        for k in 0..n_img * n_tok {
            for (o, v) in map_mean.iter_mut().zip(&data[k * d..(k + 1) * d]) {
                *o += v;
            }
        }
        map_mean
            .iter_mut()
            .for_each(|o| *o /= (n_img * n_tok) as f32);

        // The map's feature grid as the navigator builds it.
        let (map_grid, [hg, wg, _]) =
            aeronav_core::navigator::mosaic_feature_grid(data, n_tok, d, rows, cols)?;
        let vdata = view_tokens.as_f32().unwrap_or_default();
        let vn = view_tokens.shape[1];
        let vc = (vn as f64).sqrt().floor() as usize;
        let vskip = vn - vc * vc;
        let view_grid = &vdata[vskip * d..vn * d];
        let e = plugin("history_cropper");
        let position = [pose.x, pose.y];
        let out = self
            .sta
            .process(&[
                TensorRef::new("map_features", &[hg, wg, d], &map_grid).map_err(&e)?,
                TensorRef::new("grid_from_world", &[2, 3], &gfw).map_err(&e)?,
                TensorRef::new("view_features", &[vc, vc, d], view_grid).map_err(&e)?,
                TensorRef::new("position", &[2], &position).map_err(&e)?,
            ])
            .map_err(&e)?;
        let (q_shape, q) = out.array::<f32>("step_tokens").map_err(&e)?;
        let (c_shape, ctx) = out.array::<f32>("crop_tokens").map_err(&e)?;
        let (m_shape, mask) = out.array::<f32>("crop_mask").map_err(&e)?;
        let temporal = out
            .tensor::<i64>("temporal_index", &[Dim::Any])
            .map_err(&e)?;
        let (steps, nq) = (q_shape.dims()[0], q_shape.dims()[1]);
        let (k_cells, radii) = (c_shape.dims()[1], m_shape.dims()[1]);
        let width = 1 + radii;
        let mut sta = vec![0.0f32; max_history * width * d];
        let mut sta_mask = vec![0.0f32; max_history];
        let mut sta_step = vec![0i64; max_history];
        let first = steps.saturating_sub(max_history);
        for (slot, s) in (first..steps).enumerate() {
            let base = slot * width * d;
            for t in 0..nq {
                let row = &q[(s * nq + t) * d..(s * nq + t + 1) * d];
                for (o, v) in sta[base..base + d].iter_mut().zip(row) {
                    *o += v / nq as f32;
                }
            }
            for r in 0..radii {
                let m = &mask[(s * radii + r) * k_cells..(s * radii + r + 1) * k_cells];
                let count: f32 = m.iter().sum();
                let dst = base + (1 + r) * d;
                for (k, &w) in m.iter().enumerate() {
                    if w == 0.0 {
                        continue;
                    }
                    let row = &ctx[(s * k_cells + k) * d..(s * k_cells + k + 1) * d];
                    for (o, v) in sta[dst..dst + d].iter_mut().zip(row) {
                        *o += w * v;
                    }
                }
                if count > 0.0 {
                    sta[dst..dst + d].iter_mut().for_each(|o| *o /= count);
                }
            }
            sta_mask[slot] = 1.0;
            sta_step[slot] = temporal[s];
        }
        Ok(StateFeatures {
            view_mean,
            map_mean,
            sta,
            sta_mask,
            sta_step,
            radii,
        })
    }
}

fn to_pose(s: &WaypointState) -> Pose {
    Pose::new(s.x, s.y, s.z, s.heading)
}

/// Runs the episodes and writes the dataset into `out` (created).
pub fn write_dataset(
    navigator: &Arc<Navigator>,
    options: &DatasetOptions,
    out: &Path,
    mut progress: impl FnMut(usize, usize),
) -> Result<DatasetSummary> {
    std::fs::create_dir_all(out).map_err(|e| io_err(out, e))?;
    let split_options = SplitOptions {
        episodes_per_world: options.episodes_per_world,
        seed: options.episode_seed,
        ..SplitOptions::default()
    };
    let episodes = generate_split(options.split, options.episodes, &split_options)?;
    let mut frozen = Frozen::new(navigator)?;
    let text_len = frozen.text.max_length();
    let mut rng = Rng(options.seed ^ 0x5eed_da7a);
    let mut writer: Option<Writer> = None;
    let mut world: Option<(u64, World)> = None;
    for (i, episode) in episodes.iter().enumerate() {
        let seed = episode.world_seed().unwrap_or(0);
        if world.as_ref().is_none_or(|(s, _)| *s != seed) {
            world = Some((seed, World::generate(seed, &split_options.world_config)?));
        }
        let w = &world.as_ref().expect("set above").1;
        run_one(
            navigator,
            w,
            episode,
            options,
            &mut frozen,
            &mut rng,
            text_len,
            &mut writer,
            out,
        )?;
        progress(i + 1, episodes.len());
    }
    match writer {
        Some(w) => w.finish(options),
        None => Err(SimError::Episode {
            id: options.split.name().into(),
            message: "no samples were produced".into(),
        }),
    }
}

#[allow(clippy::too_many_arguments)]
fn run_one(
    navigator: &Arc<Navigator>,
    world: &World,
    episode: &Episode,
    options: &DatasetOptions,
    frozen: &mut Frozen,
    rng: &mut Rng,
    text_len: usize,
    writer: &mut Option<Writer>,
    out: &Path,
) -> Result<()> {
    let task = episode.avdn.as_ref().ok_or_else(|| SimError::Episode {
        id: episode.id.clone(),
        message: "has no AVDN task".into(),
    })?;
    frozen.reset()?;
    let mut oracle = OracleCommander::for_episode(episode, options.seed);
    let mut alternates: Vec<OracleCommander> = (0..options.extra_answers)
        .map(|k| OracleCommander::for_episode(episode, options.seed + 1000 * (k as u64 + 1)))
        .collect();
    let mut state = WaypointState {
        x: task.start.x,
        y: task.start.y,
        z: (task.start.side / 2.0).clamp(Z_RANGE.0, Z_RANGE.1),
        heading: task.start.heading,
    };
    let start_side = 2.0 * state.z;
    let goal = episode.goal_xy();
    let goal_side = episode.goal_side();
    let silent = options.behaviour == Behaviour::Teacher && rng.uniform() < options.silent_share;
    let mut nav_episode = match options.behaviour {
        Behaviour::Policy => Some(navigator.begin(&episode.instruction, to_pose(&state))?),
        Behaviour::Teacher => None,
    };
    let mut core_dialogue = CoreDialogue::new(&episode.instruction);
    let mut world_dialogue = WorldDialogue::new(episode.instruction.clone());
    let mut views: Vec<AvdnPose> = vec![state.view()];
    let mut asked = 0usize;
    // Each episode starts its turn through the questions at a random one, so that every question
    // is asked about as often (an episode asks only a few).
    let first_question = (rng.uniform() * options.questions.len() as f64) as usize;
    let encode = |frozen: &Frozen, dialogue: &CoreDialogue| -> Result<(Vec<f32>, Vec<f32>)> {
        let (text, _) = dialogue.fitted(text_len, |s| {
            frozen.text.count_tokens(s).unwrap_or(usize::MAX)
        });
        let states = frozen.text.encode(&text)?;
        let dim = states.states.shape[2];
        let mut x = vec![0.0f32; text_len * dim];
        let mut m = vec![0.0f32; text_len];
        let src = states.states.as_f32().unwrap_or_default();
        let n = states.tokens.min(text_len);
        x[..n * dim].copy_from_slice(&src[..n * dim]);
        m[..n].copy_from_slice(&states.mask[..n]);
        Ok((x, m))
    };

    for step in 0..task.max_steps + 1 {
        let frame = world.avdn_view(&state.view(), VIEW_SIZE, VIEW_SIZE)?;
        let view = ImageView::packed(frame.width as usize, frame.height as usize, &frame.data)?;
        let pose = to_pose(&state);
        let features = frozen.state(&view, &pose, options.max_history)?;
        let ctx_history = views[..views.len() - 1].to_vec();
        let facts = {
            let ctx = CommanderContext::new(
                Some(&world.layout),
                episode,
                state.view(),
                &ctx_history,
                step,
                &world_dialogue,
            );
            OracleCommander::facts(&ctx)
        };
        let delta = optimal_delta(
            &state,
            goal,
            goal_side,
            start_side,
            options.max_horizontal_m,
            options.max_vertical_m,
        );
        let d1 = ((state.x - task.start.x).powi(2) + (state.y - task.start.y).powi(2)).sqrt();
        let dg = ((state.x - goal[0]).powi(2) + (state.y - goal[1]).powi(2)).sqrt();
        let progress = if d1 + dg == 0.0 { 1.0 } else { d1 / (d1 + dg) };
        let stop = if facts.at_goal { 1.0 } else { 0.0 };
        let w = writer.get_or_insert_with(|| Writer {
            dir: out.to_path_buf(),
            view: Vec::new(),
            map: Vec::new(),
            sta: Vec::new(),
            sta_mask: Vec::new(),
            sta_step: Vec::new(),
            dialogue: Vec::new(),
            dialogue_mask: Vec::new(),
            labels: Vec::new(),
            geometry: Vec::new(),
            samples: Vec::new(),
            states: 0,
            dim: features.view_mean.len(),
            radii: features.radii,
            max_history: options.max_history,
            text_len,
            text_dim: 0,
        });
        if features.view_mean.len() != w.dim || features.radii != w.radii {
            return Err(SimError::Episode {
                id: episode.id.clone(),
                message: "feature width or radii changed between episodes".into(),
            });
        }
        let state_row = w.states;
        w.states += 1;
        w.view.extend_from_slice(&features.view_mean);
        w.map.extend_from_slice(&features.map_mean);
        w.sta.extend_from_slice(&features.sta);
        w.sta_mask.extend_from_slice(&features.sta_mask);
        w.sta_step.extend_from_slice(&features.sta_step);
        w.geometry.extend_from_slice(&[
            state.x,
            state.y,
            state.z,
            state.heading,
            goal[0],
            goal[1],
            goal_side,
            task.start.x,
            task.start.y,
        ]);
        let push = |w: &mut Writer,
                    x: Vec<f32>,
                    m: Vec<f32>,
                    phase: &'static str,
                    ask_w: f32,
                    asked: usize| {
            w.text_dim = x.len() / text_len;
            w.dialogue.extend(x.iter().map(|&v| f32_to_f16_bits(v)));
            w.dialogue_mask.extend_from_slice(&m);
            w.labels.extend_from_slice(&[
                delta[0] as f32,
                delta[1] as f32,
                delta[2] as f32,
                stop,
                1.0 - stop,
                progress as f32,
                ask_w,
            ]);
            w.samples.push(SampleInfo {
                episode: episode.id.clone(),
                step,
                phase,
                state_row,
                questions: asked,
            });
        };
        let (x, m) = encode(frozen, &core_dialogue)?;
        push(w, x, m, "before_ask", 1.0, asked);
        if step == task.max_steps {
            break;
        }

        // What the behaviour does here.
        let executed: Option<[f64; 3]>;
        match options.behaviour {
            Behaviour::Teacher => {
                // At the goal the teacher may still ask (the oracle then says to stop) before
                // stopping, so the stop head sees both dialogues.
                if !silent && rng.uniform() < options.ask_probability {
                    let q = &options.questions[(first_question + asked) % options.questions.len()];
                    let ctx = CommanderContext::new(
                        Some(&world.layout),
                        episode,
                        state.view(),
                        &ctx_history,
                        step,
                        &world_dialogue,
                    );
                    let a = oracle.answer(q, &ctx);
                    let alts: Vec<String> =
                        alternates.iter_mut().map(|o| o.answer(q, &ctx)).collect();
                    world_dialogue.record(step, q, &a);
                    core_dialogue.turns.push(aeronav_core::dialogue::Turn {
                        question: q.clone(),
                        answer: a,
                        step,
                    });
                    asked += 1;
                    let (x, m) = encode(frozen, &core_dialogue)?;
                    push(w, x, m, "after_answer", 0.0, asked);
                    for alt in alts {
                        let mut d = core_dialogue.clone();
                        if let Some(t) = d.turns.last_mut() {
                            t.answer = alt;
                        }
                        let (x, m) = encode(frozen, &d)?;
                        push(w, x, m, "after_answer", 0.0, asked);
                    }
                }
                if facts.at_goal {
                    break;
                }
                let noise = options.noise_m;
                executed = Some([
                    delta[0] + noise * rng.normal(),
                    delta[1] + noise * rng.normal(),
                    delta[2],
                ]);
            }
            Behaviour::Policy => {
                let ep = nav_episode.as_mut().expect("policy behaviour");
                let obs = Observation {
                    view,
                    pose,
                    landmark_map: None,
                };
                let mut decision = ep.step(&obs)?;
                if let Action::Ask { question } = &decision.action {
                    let ctx = CommanderContext::new(
                        Some(&world.layout),
                        episode,
                        state.view(),
                        &ctx_history,
                        step,
                        &world_dialogue,
                    );
                    let a = oracle.answer(question, &ctx);
                    let alts: Vec<String> = alternates
                        .iter_mut()
                        .map(|o| o.answer(question, &ctx))
                        .collect();
                    world_dialogue.record(step, question, &a);
                    ep.answer(&a)?;
                    asked += 1;
                    core_dialogue = ep.dialogue().clone();
                    let (x, m) = encode(frozen, &core_dialogue)?;
                    push(w, x, m, "after_answer", 0.0, asked);
                    for alt in alts {
                        let mut d = core_dialogue.clone();
                        if let Some(t) = d.turns.last_mut() {
                            t.answer = alt;
                        }
                        let (x, m) = encode(frozen, &d)?;
                        push(w, x, m, "after_answer", 0.0, asked);
                    }
                    decision = ep.step(&obs)?;
                }
                match decision.action {
                    Action::Move { target } => {
                        executed =
                            Some([target.x - state.x, target.y - state.y, target.z - state.z]);
                    }
                    Action::Stop { .. } => break,
                    Action::Ask { .. } => {
                        return Err(SimError::Episode {
                            id: episode.id.clone(),
                            message: "asked twice in one step".into(),
                        })
                    }
                }
            }
        }
        if let Some(d) = executed {
            if let Ok(next) = aeronav_world::aerialvla_step(&state, d, &task.map_bounds, Z_RANGE) {
                state = next;
            }
            views.push(state.view());
        }
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn optimal_move_aims_at_the_goal_and_descends() {
        let s = WaypointState {
            x: 0.0,
            y: 0.0,
            z: 100.0,
            heading: 0.0,
        };
        // 300 m east: clamped to 100 m, view side wanted 40 + 0.8 · (300 − 100) = 200 → z 100.
        let d = optimal_delta(&s, [300.0, 0.0], 40.0, 200.0, 100.0, 40.0);
        assert!((d[0] - 100.0).abs() < 1e-9 && d[1].abs() < 1e-9 && d[2].abs() < 1e-9);
        // Goal inside the view: fly there and descend towards side 40 (z 20), at most 40 m.
        let d = optimal_delta(&s, [30.0, -40.0], 40.0, 200.0, 100.0, 40.0);
        assert!((d[0] - 30.0).abs() < 1e-9 && (d[1] + 40.0).abs() < 1e-9);
        assert!((d[2] + 40.0).abs() < 1e-9);
    }
}
