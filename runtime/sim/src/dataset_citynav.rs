//! Training data for the CityNav policy, computed with the runtime's own ONNX sessions so that
//! training and inference see identical inputs.
//!
//! Two kinds of samples, one per policy decision:
//! - **teacher**: the CityNav teacher's trajectory of an episode, grouped into action tokens the way
//!   the action-grouping plugin groups them (paper default composites UP×4, DOWN×4, FORWARD×2),
//!   replayed exactly as `run_episode` hosts it: the landmark map is marked with the view at every
//!   primitive step, the map and view are rendered at every decision;
//! - **synthetic**: the map-grounded VLM paper's geometric cases, adapted to the built-in world.
//!   The goal on the map is the target when the map shows it (revealed by a view, as at run time),
//!   otherwise the instruction's landmark. C1: far from the landmark, random heading → turn toward
//!   it; C2: far, heading toward it → forward; C4: near the (visible) target, random heading → turn;
//!   C5: near, heading toward the target → forward, or directly above it → down; C6: within the
//!   teacher's stop distance of the target → STOP, drawn at `stop_share` of the synthetic samples.
//!   C3 (near, target not visible) is ambiguous and not generated, as in the paper.
//!
//! Features are the vision graph's raw tokens (no projector: the projector is trained separately
//! and is linear, so it is applied at training time): the 7 × 7 map grid in fp16 and the mean of the
//! view tokens. The instruction is the text encoder's masked mean state of `"[INS] …"`, the text the
//! CityNav pipeline encodes. Files are `.npy` plus `index.json` describing them.

use std::collections::BTreeMap;
use std::fs::File;
use std::io::{BufWriter, Seek, SeekFrom, Write};
use std::path::{Path, PathBuf};
use std::sync::Arc;

use aeronav_core::bundle::{Bundle, LoadOptions, LoadedBundle};
use aeronav_core::encoders::{TextEncoder, VisionEncoder};
use aeronav_core::image::ImageView;
use aeronav_world::actions::CityNavAction;
use aeronav_world::geom::{self, Point};
use aeronav_world::landmap::LandmarkMapConfig;
use aeronav_world::pose::modulo_radians;
use aeronav_world::{generate_split, CityNavPose, Episode, RgbFrame, Split, SplitOptions, World};
use serde_json::json;

use crate::{SimError, VIEW_SIZE};

/// The action tokens, in the action-grouping plugin's default vocabulary order.
pub const TOKENS: [&str; 9] = [
    "[Stop]",
    "[Forward]",
    "[Right]",
    "[Left]",
    "[Up]",
    "[Down]",
    "[Up x4]",
    "[Down x4]",
    "[Forward x2]",
];
pub const STOP: u8 = 0;
pub const FORWARD: u8 = 1;
pub const RIGHT: u8 = 2;
pub const LEFT: u8 = 3;
pub const UP: u8 = 4;
pub const DOWN: u8 = 5;
pub const UP_X4: u8 = 6;
pub const DOWN_X4: u8 = 7;
pub const FORWARD_X2: u8 = 8;

/// Sample kinds, stored in `case.npy`: 0 = teacher, otherwise the paper's case number.
pub const CASE_TEACHER: u8 = 0;

/// Teacher stop distance (CityNav's teacher stops within 5 m, 3D).
const STOP_DISTANCE_M: f64 = 5.0;
/// Margins that keep the synthetic cases unambiguous: headings within ±`ALIGNED_DEG` count as
/// "toward", turns are drawn at least `MISALIGNED_DEG` away (the teacher's threshold is 30°).
const ALIGNED_DEG: f64 = 15.0;
const MISALIGNED_DEG: f64 = 45.0;

#[derive(Debug, Clone)]
pub struct CityNavDatasetOptions {
    pub bundle: PathBuf,
    pub ort_library: Option<PathBuf>,
    pub out: PathBuf,
    /// Split whose episodes (and worlds) the samples come from.
    pub split: Split,
    /// Episodes of the split to generate (the first `teacher_episodes` give teacher samples; the
    /// synthetic cases are drawn around all of them).
    pub episodes: usize,
    pub teacher_episodes: usize,
    /// Number of synthetic samples.
    pub synthetic: usize,
    /// Share of the synthetic samples that are STOP (C6).
    pub stop_share: f64,
    /// Seed of the synthetic draws.
    pub seed: u64,
    /// Varies the split's episode stream (`SplitOptions::seed`).
    pub split_seed: u64,
    /// Images per vision batch.
    pub batch: usize,
    /// Episodes drawn from each world before the next (fewer: more worlds).
    pub episodes_per_world: usize,
    /// Also save the first this many samples' map and view as PNG (for looking at the inputs).
    pub save_images: usize,
}

/// What a run wrote.
#[derive(Debug, Clone)]
pub struct DatasetSummary {
    pub samples: usize,
    pub by_case: BTreeMap<u8, usize>,
    pub by_label: BTreeMap<u8, usize>,
    pub index: PathBuf,
}

fn io_err(path: &Path, e: std::io::Error) -> SimError {
    SimError::Io {
        path: path.display().to_string(),
        message: e.to_string(),
    }
}

/// IEEE 754 binary16 bits of `x`, rounded to nearest, ties to even (overflow → ±inf).
pub fn f32_to_f16_bits(x: f32) -> u16 {
    let b = x.to_bits();
    let sign = ((b >> 16) & 0x8000) as u16;
    let exp = ((b >> 23) & 0xff) as i32;
    let man = b & 0x7f_ffff;
    if exp == 0xff {
        return sign | 0x7c00 | if man != 0 { 0x200 } else { 0 };
    }
    let e = exp - 127 + 15;
    if e >= 0x1f {
        return sign | 0x7c00;
    }
    if e <= 0 {
        if e < -10 {
            return sign;
        }
        // Subnormal half: value / 2^-24, from the 24-bit significand.
        let m = man | 0x80_0000;
        let shift = (14 - e) as u32;
        let half = 1u32 << (shift - 1);
        let mut r = m >> shift;
        let rem = m & ((1u32 << shift) - 1);
        if rem > half || (rem == half && (r & 1) == 1) {
            r += 1;
        }
        return sign | r as u16;
    }
    let mut r = ((e as u32) << 10) | (man >> 13);
    let rem = man & 0x1fff;
    if rem > 0x1000 || (rem == 0x1000 && (r & 1) == 1) {
        // A carry out of the significand correctly bumps the exponent (up to inf).
        r += 1;
    }
    sign | r as u16
}

/// An `.npy` file written row by row; the header's row count is fixed up by [`NpyWriter::finish`].
pub struct NpyWriter {
    path: PathBuf,
    file: BufWriter<File>,
    descr: &'static str,
    tail: Vec<usize>,
    rows: usize,
}

/// Fixed header size (magic + version + length + dict, padded), so it can be rewritten in place.
const NPY_HEADER_LEN: usize = 128;

impl NpyWriter {
    /// `descr` is the numpy dtype string (`<f2`, `<f4`, `<i8`, `<i4`, `|u1`); `tail` the shape
    /// after the first (row) dimension.
    pub fn create(path: &Path, descr: &'static str, tail: &[usize]) -> Result<NpyWriter, SimError> {
        let file = File::create(path).map_err(|e| io_err(path, e))?;
        let mut w = NpyWriter {
            path: path.to_path_buf(),
            file: BufWriter::new(file),
            descr,
            tail: tail.to_vec(),
            rows: 0,
        };
        let header = w.header();
        w.file.write_all(&header).map_err(|e| io_err(path, e))?;
        Ok(w)
    }

    fn header(&self) -> Vec<u8> {
        let mut shape = vec![self.rows];
        shape.extend(&self.tail);
        let dims: Vec<String> = shape.iter().map(|d| d.to_string()).collect();
        let shape = if dims.len() == 1 {
            format!("({},)", dims[0])
        } else {
            format!("({})", dims.join(", "))
        };
        let dict = format!(
            "{{'descr': '{}', 'fortran_order': False, 'shape': {}, }}",
            self.descr, shape
        );
        let mut h = b"\x93NUMPY\x01\x00".to_vec();
        let len = (NPY_HEADER_LEN - 10) as u16;
        h.extend(len.to_le_bytes());
        h.extend(dict.as_bytes());
        while h.len() < NPY_HEADER_LEN - 1 {
            h.push(b' ');
        }
        h.push(b'\n');
        h
    }

    fn row_len(&self) -> usize {
        self.tail.iter().product()
    }

    fn check(&self, n: usize) -> Result<(), SimError> {
        if n != self.row_len() {
            return Err(SimError::Io {
                path: self.path.display().to_string(),
                message: format!(
                    "row of {n} values written, expected {} (shape {:?} per row)",
                    self.row_len(),
                    self.tail
                ),
            });
        }
        Ok(())
    }

    pub fn write_f16(&mut self, row: &[f32]) -> Result<(), SimError> {
        self.check(row.len())?;
        let bytes: Vec<u8> = row
            .iter()
            .flat_map(|&v| f32_to_f16_bits(v).to_le_bytes())
            .collect();
        self.put(&bytes)
    }

    pub fn write_f32(&mut self, row: &[f32]) -> Result<(), SimError> {
        self.check(row.len())?;
        let bytes: Vec<u8> = row.iter().flat_map(|v| v.to_le_bytes()).collect();
        self.put(&bytes)
    }

    pub fn write_i64(&mut self, row: &[i64]) -> Result<(), SimError> {
        self.check(row.len())?;
        let bytes: Vec<u8> = row.iter().flat_map(|v| v.to_le_bytes()).collect();
        self.put(&bytes)
    }

    pub fn write_i32(&mut self, row: &[i32]) -> Result<(), SimError> {
        self.check(row.len())?;
        let bytes: Vec<u8> = row.iter().flat_map(|v| v.to_le_bytes()).collect();
        self.put(&bytes)
    }

    pub fn write_u8(&mut self, row: &[u8]) -> Result<(), SimError> {
        self.check(row.len())?;
        self.put(row)
    }

    fn put(&mut self, bytes: &[u8]) -> Result<(), SimError> {
        self.file
            .write_all(bytes)
            .map_err(|e| io_err(&self.path, e))?;
        self.rows += 1;
        Ok(())
    }

    /// Rewrites the header with the final row count; returns the shape written.
    pub fn finish(mut self) -> Result<Vec<usize>, SimError> {
        let header = self.header();
        let path = self.path.clone();
        self.file.flush().map_err(|e| io_err(&path, e))?;
        let mut f = self
            .file
            .into_inner()
            .map_err(|e| io_err(&path, e.into_error()))?;
        f.seek(SeekFrom::Start(0)).map_err(|e| io_err(&path, e))?;
        f.write_all(&header).map_err(|e| io_err(&path, e))?;
        let mut shape = vec![self.rows];
        shape.extend(&self.tail);
        Ok(shape)
    }
}

/// A small deterministic generator (SplitMix64), so the dataset does not depend on a crate's
/// stream staying the same across versions.
#[derive(Debug, Clone)]
pub struct SplitMix64(u64);

impl SplitMix64 {
    pub fn new(seed: u64) -> Self {
        SplitMix64(seed ^ 0x6a09_e667_f3bc_c909)
    }

    pub fn next_u64(&mut self) -> u64 {
        self.0 = self.0.wrapping_add(0x9e37_79b9_7f4a_7c15);
        let mut z = self.0;
        z = (z ^ (z >> 30)).wrapping_mul(0xbf58_476d_1ce4_e5b9);
        z = (z ^ (z >> 27)).wrapping_mul(0x94d0_49bb_1331_11eb);
        z ^ (z >> 31)
    }

    /// Uniform in [0, 1).
    pub fn unit(&mut self) -> f64 {
        (self.next_u64() >> 11) as f64 / (1u64 << 53) as f64
    }

    pub fn range(&mut self, lo: f64, hi: f64) -> f64 {
        lo + (hi - lo) * self.unit()
    }
}

/// The token sequence of a primitive sequence, grouped as the action-grouping plugin's default
/// vocabulary groups it: runs of UP / DOWN in fours, FORWARD in twos (largest first), the rest
/// single. Returns (token, index of its first primitive).
pub fn group_teacher_actions(actions: &[CityNavAction]) -> Vec<(u8, usize)> {
    let mut out = Vec::new();
    let mut i = 0;
    while i < actions.len() {
        let a = actions[i];
        let mut j = i;
        while j < actions.len() && actions[j] == a {
            j += 1;
        }
        let (single, group, size) = match a {
            CityNavAction::Forward => (FORWARD, FORWARD_X2, 2),
            CityNavAction::Up => (UP, UP_X4, 4),
            CityNavAction::Down => (DOWN, DOWN_X4, 4),
            CityNavAction::TurnLeft => (LEFT, LEFT, 1),
            CityNavAction::TurnRight => (RIGHT, RIGHT, 1),
            CityNavAction::Stop => (STOP, STOP, 1),
        };
        let mut k = i;
        while j - k >= size && size > 1 {
            out.push((group, k));
            k += size;
        }
        while k < j {
            out.push((single, k));
            k += 1;
        }
        i = j;
    }
    out
}

/// One decision to encode: the rendered map and view, and what to store with them.
struct Pending {
    map: RgbFrame,
    view: RgbFrame,
    label: u8,
    case: u8,
    episode: i32,
    decision: i32,
    geometry: [f32; 6],
}

struct Writers {
    map: NpyWriter,
    view: NpyWriter,
    label: NpyWriter,
    case: NpyWriter,
    episode: NpyWriter,
    decision: NpyWriter,
    geometry: NpyWriter,
}

struct Encoders {
    saved: usize,
    save_images: usize,
    out: PathBuf,
    map: VisionEncoder,
    view: VisionEncoder,
    tokens: usize,
    dim: usize,
}

impl Encoders {
    fn flush(&mut self, pending: &mut Vec<Pending>, w: &mut Writers) -> Result<(), SimError> {
        if pending.is_empty() {
            return Ok(());
        }
        let maps: Vec<ImageView<'_>> = pending
            .iter()
            .map(|p| ImageView::packed(p.map.width as usize, p.map.height as usize, &p.map.data))
            .collect::<Result<_, _>>()?;
        let views: Vec<ImageView<'_>> = pending
            .iter()
            .map(|p| ImageView::packed(p.view.width as usize, p.view.height as usize, &p.view.data))
            .collect::<Result<_, _>>()?;
        let map_t = self.map.encode_batch(&maps)?;
        let view_t = self.view.encode_batch(&views)?;
        let (t, d) = (self.tokens, self.dim);
        let expect = [pending.len(), t, d];
        for (name, tensor) in [("map", &map_t), ("view", &view_t)] {
            if tensor.shape != expect {
                return Err(SimError::Io {
                    path: w.map.path.display().to_string(),
                    message: format!(
                        "vision tokens of the {name} batch: expected shape {expect:?}, found {:?}",
                        tensor.shape
                    ),
                });
            }
        }
        for p in pending.iter() {
            if self.saved < self.save_images {
                let name = |kind: &str| {
                    self.out.join(format!(
                        "sample{:05}_{kind}_case{}_{}.png",
                        self.saved,
                        p.case,
                        TOKENS[p.label as usize]
                            .trim_matches(['[', ']'])
                            .replace(' ', "")
                    ))
                };
                p.map.save_png(&name("map"))?;
                p.view.save_png(&name("view"))?;
                self.saved += 1;
            }
        }
        let map_data = map_t.as_f32().unwrap_or_default();
        let view_data = view_t.as_f32().unwrap_or_default();
        for (i, p) in pending.iter().enumerate() {
            w.map.write_f16(&map_data[i * t * d..(i + 1) * t * d])?;
            let mut mean = vec![0.0f32; d];
            for row in view_data[i * t * d..(i + 1) * t * d].chunks_exact(d) {
                mean.iter_mut().zip(row).for_each(|(m, v)| *m += v);
            }
            mean.iter_mut().for_each(|m| *m /= t as f32);
            w.view.write_f16(&mean)?;
            w.label.write_i64(&[p.label as i64])?;
            w.case.write_u8(&[p.case])?;
            w.episode.write_i32(&[p.episode])?;
            w.decision.write_i32(&[p.decision])?;
            w.geometry.write_f32(&p.geometry)?;
        }
        pending.clear();
        Ok(())
    }
}

/// Opens only the graphs the dataset needs (vision, text encoder), with the runtime's session
/// options.
fn open_bundle(dir: &Path, ort_library: Option<&Path>) -> Result<LoadedBundle, SimError> {
    let bundle = Bundle::open(dir)?;
    let options = LoadOptions {
        ort_library: ort_library.map(Path::to_path_buf),
        ..LoadOptions::default()
    };
    let mut graphs = BTreeMap::new();
    for role in ["vision", "text_encoder"] {
        graphs.insert(
            role.to_string(),
            Arc::new(bundle.open_graph(role, None, &options)?),
        );
    }
    Ok(LoadedBundle::from_graphs(bundle, graphs))
}

/// Signed turn (radians, counter-clockwise positive, CityNav's yaw sense) from the pose's heading
/// to the direction of `to`.
pub fn relative_bearing(pose: &CityNavPose, to: Point) -> f64 {
    modulo_radians((to[1] - pose.y).atan2(to[0] - pose.x) - pose.yaw)
}

fn geometry(pose: &CityNavPose, goal: Point) -> [f32; 6] {
    [
        pose.x as f32,
        pose.y as f32,
        pose.z as f32,
        pose.heading_deg() as f32,
        relative_bearing(pose, goal).to_degrees() as f32,
        geom::dist(pose.xy(), goal) as f32,
    ]
}

fn render(
    world: &World,
    map: &aeronav_world::LandmarkMap,
    pose: &CityNavPose,
) -> Result<(RgbFrame, RgbFrame), SimError> {
    let view = world.citynav_view(pose, VIEW_SIZE, VIEW_SIZE)?;
    let lm = crate::citynav_landmark_observation(map, pose);
    Ok((lm, view))
}

/// A drawn synthetic state, before rendering.
struct Draw {
    pose: CityNavPose,
    label: u8,
    case: u8,
    goal: Point,
}

fn inside_region(p: Point, region: &aeronav_world::MapRegion, margin: f64) -> bool {
    p[0] >= region.x_min + margin
        && p[0] <= region.x_min + 410.0 - margin
        && p[1] <= region.y_max - margin
        && p[1] >= region.y_max - 410.0 + margin
}

/// The point of `poly` (boundary or inside) nearest `p`.
pub fn nearest_point_of_polygon(poly: &[Point], p: Point) -> Point {
    if poly.len() >= 3 && geom::polygon_contains(poly, p) {
        return p;
    }
    let mut best = poly.first().copied().unwrap_or(p);
    for k in 0..poly.len() {
        let (a, b) = (poly[k], poly[(k + 1) % poly.len()]);
        let ab = geom::sub(b, a);
        let len2 = ab[0] * ab[0] + ab[1] * ab[1];
        let t = if len2 > 0.0 {
            (((p[0] - a[0]) * ab[0] + (p[1] - a[1]) * ab[1]) / len2).clamp(0.0, 1.0)
        } else {
            0.0
        };
        let q = geom::add(a, geom::scale(ab, t));
        if geom::dist(q, p) < geom::dist(best, p) {
            best = q;
        }
    }
    best
}

fn turn_label(pose: &CityNavPose, goal: Point) -> u8 {
    if relative_bearing(pose, goal) > 0.0 {
        LEFT
    } else {
        RIGHT
    }
}

/// A heading that points at `goal` within ±`ALIGNED_DEG` (aligned) or at least `MISALIGNED_DEG`
/// away from it (misaligned), as CityNav yaw.
fn draw_yaw(rng: &mut SplitMix64, from: Point, goal: Point, aligned: bool) -> f64 {
    let to = (goal[1] - from[1]).atan2(goal[0] - from[0]);
    let off = if aligned {
        rng.range(-ALIGNED_DEG, ALIGNED_DEG)
    } else {
        let mag = rng.range(MISALIGNED_DEG, 175.0);
        if rng.unit() < 0.5 {
            mag
        } else {
            -mag
        }
    };
    modulo_radians(to + off.to_radians())
}

/// A synthetic state as the dataset draws it: where the drone is, what the map shows there, and
/// the action token (vocabulary index) the case calls for.
pub struct SyntheticState {
    pub pose: CityNavPose,
    pub label: u8,
    pub case: u8,
    pub map: aeronav_world::LandmarkMap,
}

/// One synthetic state of `case` (1, 2, 4, 5 or 6) around `episode`, drawn as the dataset draws
/// it; `None` when the episode cannot host the case (no landmark, no room in the map region).
pub fn synthetic_state(
    rng: &mut SplitMix64,
    episode: &Episode,
    world: &World,
    case: u8,
) -> Option<SyntheticState> {
    let (d, map) = draw_case(rng, episode, world, case)?;
    Some(SyntheticState {
        pose: d.pose,
        label: d.label,
        case: d.case,
        map,
    })
}

/// Draws one synthetic state of `case` around the episode, or `None` when this episode cannot
/// host it (no landmark, or no room in the map region).
fn draw_case(
    rng: &mut SplitMix64,
    episode: &Episode,
    world: &World,
    case: u8,
) -> Option<(Draw, aeronav_world::LandmarkMap)> {
    let task = episode.citynav.as_ref()?;
    let ground = task.ground_level;
    let target = [episode.target.position[0], episode.target.position[1]];
    let top = episode.target.position[2];
    // The landmark's point nearest the target: for compact landmarks that is their side facing
    // the target, for long ones (roads, rivers) the stretch the instruction refers to.
    let landmark = episode
        .landmark_ids
        .iter()
        .filter_map(|&id| world.layout.landmark(id))
        .map(|l| nearest_point_of_polygon(&l.polygon, target))
        .min_by(|a, b| geom::dist(*a, target).total_cmp(&geom::dist(*b, target)));
    let region = task.map_region;
    for _ in 0..50 {
        let (pose, label, goal, want_visible) = match case {
            1 | 2 => {
                let lm = landmark?;
                let p = [
                    rng.range(region.x_min, region.x_min + 410.0),
                    rng.range(region.y_max - 410.0, region.y_max),
                ];
                let z = ground + rng.range(40.0, 115.0);
                let side = 2.0 * (z - ground);
                if geom::dist(p, lm) < 80.0 || geom::dist(p, target) < side * 0.75 + 20.0 {
                    continue;
                }
                let yaw = draw_yaw(rng, p, lm, case == 2);
                let pose = CityNavPose::new(p[0], p[1], z.max(top + 20.0), yaw);
                let label = if case == 2 {
                    FORWARD_X2
                } else {
                    turn_label(&pose, lm)
                };
                (pose, label, lm, false)
            }
            4 | 5 => {
                let z = rng.range((top + 15.0).max(ground + 25.0), ground + 115.0);
                let side = 2.0 * (z - ground);
                let r = if case == 5 && rng.unit() < 0.4 {
                    -1.0 // directly above: down
                } else {
                    rng.range(10.0, (0.45 * side).max(11.0))
                };
                if r < 0.0 {
                    let a = rng.range(0.0, std::f64::consts::TAU);
                    let d = rng.range(0.0, 3.0);
                    let p = [target[0] + d * a.cos(), target[1] + d * a.sin()];
                    let z = top + rng.range(7.0, 100.0).min(ground + 115.0 - top);
                    let pose = CityNavPose::new(
                        p[0],
                        p[1],
                        z,
                        rng.range(-std::f64::consts::PI, std::f64::consts::PI),
                    );
                    let remaining = z - top - STOP_DISTANCE_M;
                    let label = if remaining >= 8.0 { DOWN_X4 } else { DOWN };
                    (pose, label, target, true)
                } else {
                    let a = rng.range(0.0, std::f64::consts::TAU);
                    let p = [target[0] + r * a.cos(), target[1] + r * a.sin()];
                    let yaw = draw_yaw(rng, p, target, case == 5);
                    let pose = CityNavPose::new(p[0], p[1], z, yaw);
                    let label = if case == 4 {
                        turn_label(&pose, target)
                    } else if r >= 15.0 {
                        FORWARD_X2
                    } else {
                        FORWARD
                    };
                    (pose, label, target, true)
                }
            }
            _ => {
                // C6: within the teacher's stop distance, above the target's top.
                let a = rng.range(0.0, std::f64::consts::TAU);
                let d = rng.range(0.0, 3.0);
                let p = [target[0] + d * a.cos(), target[1] + d * a.sin()];
                let z = (top + rng.range(0.5, 3.5)).max(ground + 3.0);
                if ((z - top).powi(2) + d * d).sqrt() >= STOP_DISTANCE_M {
                    continue;
                }
                let pose = CityNavPose::new(
                    p[0],
                    p[1],
                    z,
                    rng.range(-std::f64::consts::PI, std::f64::consts::PI),
                );
                (pose, STOP, target, true)
            }
        };
        if !inside_region(pose.xy(), &region, 15.0) || pose.z <= ground + 1.0 {
            continue;
        }
        // Explored area: views along the straight line from the episode's start, then the
        // current view last (the current-view channel).
        let mut map = world.landmark_map(episode, LandmarkMapConfig::default());
        let start = task.start;
        let n = (geom::dist(start.xy(), pose.xy()) / 10.0).ceil() as usize;
        for k in 0..n {
            let t = k as f64 / n.max(1) as f64;
            let q = CityNavPose::new(
                start.x + (pose.x - start.x) * t,
                start.y + (pose.y - start.y) * t,
                start.z + (pose.z - start.z) * t,
                pose.yaw,
            );
            map.mark_view(&q.view_corners(ground));
        }
        map.mark_view(&pose.view_corners(ground));
        let visible = map.channels()[3].contains(&1);
        if visible != want_visible {
            continue;
        }
        return Some((
            Draw {
                pose,
                label,
                case,
                goal,
            },
            map,
        ));
    }
    None
}

/// Writes the dataset; returns what was written.
pub fn write_dataset(
    opts: &CityNavDatasetOptions,
    mut progress: impl FnMut(&str),
) -> Result<DatasetSummary, SimError> {
    if !(0.0..=1.0).contains(&opts.stop_share) {
        return Err(SimError::Io {
            path: opts.out.display().to_string(),
            message: format!(
                "stop share: expected a fraction in [0, 1], found {}",
                opts.stop_share
            ),
        });
    }
    std::fs::create_dir_all(&opts.out).map_err(|e| io_err(&opts.out, e))?;
    let bundle = open_bundle(&opts.bundle, opts.ort_library.as_deref())?;
    let vision = bundle.graph("vision")?;
    let dims = vision
        .spec
        .outputs
        .first()
        .map(|o| o.shape.clone())
        .unwrap_or_default();
    let fixed = |i: usize| match dims.get(i) {
        Some(aeronav_core::manifest::Dim::Fixed(n)) => Some(*n as usize),
        _ => None,
    };
    let (Some(tokens), Some(dim)) = (fixed(1), fixed(2)) else {
        return Err(SimError::Io {
            path: opts.bundle.display().to_string(),
            message: format!(
                "vision graph output: expected a fixed [batch, tokens, dim] shape, found {dims:?}"
            ),
        });
    };
    let mut enc = Encoders {
        saved: 0,
        save_images: opts.save_images,
        out: opts.out.join("images"),
        map: VisionEncoder::new(&bundle, "vision", false)?,
        view: VisionEncoder::new(&bundle, "vision", false)?,
        tokens,
        dim,
    };
    let text = TextEncoder::new(&bundle)?;
    if opts.save_images > 0 {
        std::fs::create_dir_all(&enc.out).map_err(|e| io_err(&enc.out, e))?;
    }

    let split_opts = SplitOptions {
        seed: opts.split_seed,
        episodes_per_world: opts.episodes_per_world.max(1),
        ..SplitOptions::default()
    };
    let n_episodes = opts.episodes.max(opts.teacher_episodes);
    progress(&format!(
        "generating {n_episodes} {} episodes",
        opts.split.name()
    ));
    let episodes = generate_split(opts.split, n_episodes, &split_opts)?;

    let out = |name: &str| opts.out.join(name);
    let mut w = Writers {
        map: NpyWriter::create(&out("map_tokens.npy"), "<f2", &[tokens, dim])?,
        view: NpyWriter::create(&out("view_mean.npy"), "<f2", &[dim])?,
        label: NpyWriter::create(&out("label.npy"), "<i8", &[])?,
        case: NpyWriter::create(&out("case.npy"), "|u1", &[])?,
        episode: NpyWriter::create(&out("episode.npy"), "<i4", &[])?,
        decision: NpyWriter::create(&out("decision.npy"), "<i4", &[])?,
        geometry: NpyWriter::create(&out("geometry.npy"), "<f4", &[6])?,
    };
    let mut instr = NpyWriter::create(&out("instruction.npy"), "<f4", &[384])?;
    let mut episode_index = Vec::new();
    let mut by_case: BTreeMap<u8, usize> = BTreeMap::new();
    let mut by_label: BTreeMap<u8, usize> = BTreeMap::new();
    let mut pending: Vec<Pending> = Vec::new();
    let batch = opts.batch.max(1);
    let mut samples = 0usize;
    let mut world_cache: Option<World> = None;

    // Synthetic samples are spread evenly over the episodes; the case of each draw is random.
    let per_episode = if episodes.is_empty() {
        0
    } else {
        opts.synthetic.div_ceil(episodes.len())
    };
    let mut rng = SplitMix64::new(opts.seed);
    let mut synthetic_left = opts.synthetic;

    for (ei, episode) in episodes.iter().enumerate() {
        let Some(task) = episode.citynav.as_ref() else {
            continue;
        };
        let seed = episode.world_seed().ok_or_else(|| SimError::Episode {
            id: episode.id.clone(),
            message: "is not in a procedural world".into(),
        })?;
        if world_cache.as_ref().map(World::seed) != Some(seed) {
            world_cache = Some(World::generate(seed, &split_opts.world_config)?);
        }
        let world = world_cache.as_ref().expect("just generated");
        let states = text.encode(&format!("[INS] {}", episode.instruction.trim()))?;
        let d_text = *states.states.shape.last().unwrap_or(&0);
        if d_text != 384 {
            return Err(SimError::Io {
                path: out("instruction.npy").display().to_string(),
                message: format!("text encoder states: expected width 384, found {d_text}"),
            });
        }
        let data = states.states.as_f32().unwrap_or_default();
        let mut mean = vec![0.0f32; d_text];
        for row in data.chunks_exact(d_text) {
            mean.iter_mut().zip(row).for_each(|(m, v)| *m += v);
        }
        mean.iter_mut()
            .for_each(|m| *m /= states.tokens.max(1) as f32);
        instr.write_f32(&mean)?;

        let first_sample = samples;
        let mut decisions = 0usize;
        if ei < opts.teacher_episodes {
            let actions: Vec<CityNavAction> = task
                .teacher_actions
                .iter()
                .filter_map(|&a| CityNavAction::from_index(a))
                .collect();
            let grouped = group_teacher_actions(&actions);
            let goal = [task.goal[0], task.goal[1]];
            let mut map = world.landmark_map(episode, LandmarkMapConfig::default());
            let mut marked = 0usize;
            for (di, &(token, at)) in grouped.iter().enumerate() {
                // The world renders no view at or below the ground (run_episode refuses such
                // moves), so a teacher path that reaches it ends its samples there.
                let Some(pose) = task
                    .teacher_path
                    .get(at)
                    .filter(|p| p.z > task.ground_level + 1.0)
                else {
                    break;
                };
                while marked <= at {
                    map.mark_view(&task.teacher_path[marked].view_corners(task.ground_level));
                    marked += 1;
                }
                let (lm, view) = render(world, &map, pose)?;
                pending.push(Pending {
                    map: lm,
                    view,
                    label: token,
                    case: CASE_TEACHER,
                    episode: ei as i32,
                    decision: di as i32,
                    geometry: geometry(pose, goal),
                });
                *by_case.entry(CASE_TEACHER).or_default() += 1;
                *by_label.entry(token).or_default() += 1;
                samples += 1;
                decisions += 1;
                if pending.len() >= batch {
                    enc.flush(&mut pending, &mut w)?;
                }
            }
        }
        let mut made = 0;
        let mut tries = 0;
        while made < per_episode.min(synthetic_left) && tries < per_episode * 4 {
            tries += 1;
            let case = if rng.unit() < opts.stop_share {
                6
            } else {
                [1u8, 2, 4, 5][(rng.next_u64() % 4) as usize]
            };
            let Some((draw, map)) = draw_case(&mut rng, episode, world, case) else {
                continue;
            };
            let (lm, view) = render(world, &map, &draw.pose)?;
            pending.push(Pending {
                map: lm,
                view,
                label: draw.label,
                case: draw.case,
                episode: ei as i32,
                decision: -1,
                geometry: geometry(&draw.pose, draw.goal),
            });
            *by_case.entry(draw.case).or_default() += 1;
            *by_label.entry(draw.label).or_default() += 1;
            samples += 1;
            made += 1;
            if pending.len() >= batch {
                enc.flush(&mut pending, &mut w)?;
            }
        }
        synthetic_left -= made;
        episode_index.push(json!({
            "id": episode.id,
            "world_seed": seed,
            "difficulty": episode.difficulty.map(|d| d.name()),
            "teacher_decisions": decisions,
            "first_sample": first_sample,
            "synthetic": made,
        }));
        if (ei + 1) % 10 == 0 || ei + 1 == episodes.len() {
            progress(&format!(
                "episode {}/{}: {samples} samples",
                ei + 1,
                episodes.len()
            ));
        }
    }
    enc.flush(&mut pending, &mut w)?;

    let mut files = serde_json::Map::new();
    let finish = |name: &str, w: NpyWriter, dtype: &str| -> Result<serde_json::Value, SimError> {
        let shape = w.finish()?;
        Ok(json!({"file": name, "dtype": dtype, "shape": shape}))
    };
    for (key, writer, dtype) in [
        ("map_tokens", w.map, "float16"),
        ("view_mean", w.view, "float16"),
        ("label", w.label, "int64"),
        ("case", w.case, "uint8"),
        ("episode", w.episode, "int32"),
        ("decision", w.decision, "int32"),
        ("geometry", w.geometry, "float32"),
        ("instruction", instr, "float32"),
    ] {
        files.insert(key.into(), finish(&format!("{key}.npy"), writer, dtype)?);
    }
    let index = json!({
        "format": "aeronav-citynav-dataset/1",
        "bundle": opts.bundle.display().to_string(),
        "vision_sha256": vision.spec.sha256,
        "split": opts.split.name(),
        "split_seed": opts.split_seed,
        "episodes_per_world": opts.episodes_per_world,
        "seed": opts.seed,
        "teacher_episodes": opts.teacher_episodes.min(episodes.len()),
        "episodes_generated": episodes.len(),
        "synthetic_requested": opts.synthetic,
        "stop_share": opts.stop_share,
        "vocabulary": TOKENS,
        "cases": {
            "0": "teacher decision (decision.npy = its index in the episode's token sequence)",
            "1": "C1 far from the landmark, random heading: turn toward it",
            "2": "C2 far from the landmark, heading toward it: forward",
            "4": "C4 near the visible target, random heading: turn toward it",
            "5": "C5 near the visible target, heading toward it: forward; or above it: down",
            "6": "C6 within the stop distance of the target: stop",
        },
        "geometry_columns": ["x", "y", "z", "heading_deg", "bearing_to_goal_deg_ccw", "distance_to_goal_2d_m"],
        "map_tokens": "raw vision tokens of the landmark map [tokens, dim], no projector",
        "view_mean": "mean of the raw vision tokens of the view",
        "instruction": "masked mean of the text encoder's states of \"[INS] <instruction>\", one row per episode",
        "files": files,
        "samples": samples,
        "by_case": by_case.iter().map(|(k, v)| (k.to_string(), json!(v))).collect::<serde_json::Map<_, _>>(),
        "by_label": by_label.iter().map(|(k, v)| (TOKENS[*k as usize].to_string(), json!(v))).collect::<serde_json::Map<_, _>>(),
        "episodes": episode_index,
    });
    let index_path = out("index.json");
    std::fs::write(
        &index_path,
        serde_json::to_string_pretty(&index).unwrap_or_default(),
    )
    .map_err(|e| io_err(&index_path, e))?;
    Ok(DatasetSummary {
        samples,
        by_case,
        by_label,
        index: index_path,
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    fn f16_to_f32(h: u16) -> f32 {
        let sign = if h & 0x8000 != 0 { -1.0 } else { 1.0 };
        let e = ((h >> 10) & 0x1f) as i32;
        let m = (h & 0x3ff) as f32;
        sign * match e {
            0 => m * 2f32.powi(-24),
            0x1f => f32::INFINITY,
            _ => (1.0 + m / 1024.0) * 2f32.powi(e - 15),
        }
    }

    #[test]
    fn f16_known_values_and_rounding() {
        assert_eq!(f32_to_f16_bits(1.0), 0x3c00);
        assert_eq!(f32_to_f16_bits(-2.0), 0xc000);
        assert_eq!(f32_to_f16_bits(65504.0), 0x7bff);
        assert_eq!(f32_to_f16_bits(65520.0), 0x7c00, "rounds up to inf");
        assert_eq!(
            f32_to_f16_bits(2f32.powi(-24)),
            0x0001,
            "smallest subnormal"
        );
        assert_eq!(f32_to_f16_bits(2f32.powi(-14)), 0x0400, "smallest normal");
        assert_eq!(f32_to_f16_bits(0.0), 0);
        // 1 + 2^-11 is a tie between 1 and 1 + 2^-10: to even (1.0).
        assert_eq!(f32_to_f16_bits(1.0 + 2f32.powi(-11)), 0x3c00);
        assert_eq!(f32_to_f16_bits(1.0 + 3.0 * 2f32.powi(-11)), 0x3c02);
        assert!(
            f32_to_f16_bits(f32::NAN) & 0x7c00 == 0x7c00 && f32_to_f16_bits(f32::NAN) & 0x3ff != 0
        );
    }

    #[test]
    fn f16_round_trip_error_is_within_half_an_ulp() {
        let mut rng = SplitMix64::new(3);
        for _ in 0..20000 {
            let x = (rng.range(-1.0, 1.0) * 10f64.powf(rng.range(-6.0, 4.5))) as f32;
            let y = f16_to_f32(f32_to_f16_bits(x));
            let ulp = if x.abs() < 2f32.powi(-14) {
                2f32.powi(-24)
            } else {
                2f32.powi(x.abs().log2().floor() as i32 - 10)
            };
            assert!(
                (x - y).abs() <= ulp * 0.5 + f32::EPSILON * x.abs(),
                "{x} → {y}"
            );
        }
    }

    #[test]
    fn grouping_matches_the_plugin_rule() {
        use CityNavAction::*;
        let actions = [
            vec![TurnLeft; 2],
            vec![Forward; 5],
            vec![Down; 9],
            vec![TurnRight],
            vec![Stop],
        ]
        .concat();
        let g = group_teacher_actions(&actions);
        let tokens: Vec<&str> = g.iter().map(|(t, _)| TOKENS[*t as usize]).collect();
        assert_eq!(
            tokens,
            vec![
                "[Left]",
                "[Left]",
                "[Forward x2]",
                "[Forward x2]",
                "[Forward]",
                "[Down x4]",
                "[Down x4]",
                "[Down]",
                "[Right]",
                "[Stop]"
            ]
        );
        let starts: Vec<usize> = g.iter().map(|(_, s)| *s).collect();
        assert_eq!(starts, vec![0, 1, 2, 4, 6, 7, 11, 15, 16, 17]);
    }

    #[test]
    fn npy_header_is_fixed_up_with_the_row_count() {
        let dir = std::env::temp_dir().join(format!("aeronav-npy-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let path = dir.join("a.npy");
        let mut w = NpyWriter::create(&path, "<f4", &[2]).unwrap();
        w.write_f32(&[1.0, 2.0]).unwrap();
        w.write_f32(&[3.0, 4.5]).unwrap();
        assert!(w.write_f32(&[1.0]).is_err(), "a short row is refused");
        assert_eq!(w.finish().unwrap(), vec![2, 2]);
        let t = aeronav_core::npy::read_npy(&path).unwrap();
        assert_eq!(t.shape, vec![2, 2]);
        assert_eq!(t.as_f32().unwrap(), &[1.0, 2.0, 3.0, 4.5]);
        let bytes = std::fs::read(&path).unwrap();
        assert_eq!(bytes.len(), NPY_HEADER_LEN + 16);
        assert_eq!(bytes[NPY_HEADER_LEN - 1], b'\n');
        std::fs::remove_dir_all(&dir).ok();
    }

    #[test]
    fn nearest_point_of_a_square() {
        let sq = [[0.0, 0.0], [10.0, 0.0], [10.0, 10.0], [0.0, 10.0]];
        assert_eq!(
            nearest_point_of_polygon(&sq, [5.0, 5.0]),
            [5.0, 5.0],
            "inside"
        );
        assert_eq!(nearest_point_of_polygon(&sq, [5.0, 20.0]), [5.0, 10.0]);
        assert_eq!(nearest_point_of_polygon(&sq, [-3.0, -4.0]), [0.0, 0.0]);
        assert_eq!(nearest_point_of_polygon(&sq, [14.0, 2.0]), [10.0, 2.0]);
    }

    #[test]
    fn relative_bearing_sign_is_counter_clockwise() {
        // Facing east (yaw 0): a goal to the north is a left turn, to the south a right turn.
        let pose = CityNavPose::new(0.0, 0.0, 50.0, 0.0);
        assert!((relative_bearing(&pose, [0.0, 10.0]) - std::f64::consts::FRAC_PI_2).abs() < 1e-12);
        assert_eq!(turn_label(&pose, [0.0, 10.0]), LEFT);
        assert_eq!(turn_label(&pose, [0.0, -10.0]), RIGHT);
        // And the CityNav teacher agrees: TurnLeft increases yaw.
        let left = aeronav_world::actions::citynav_step(&pose, CityNavAction::TurnLeft);
        assert!(left.yaw > 0.0);
    }

    #[test]
    fn synthetic_cases_satisfy_their_geometry() {
        let split = SplitOptions::default();
        let episodes = generate_split(Split::Train, 6, &split).unwrap();
        // C1/C2 need a landmark to head for.
        let ep = episodes
            .iter()
            .find(|e| !e.landmark_ids.is_empty())
            .expect("an episode with a landmark");
        let world = World::generate(ep.world_seed().unwrap(), &split.world_config).unwrap();
        let target = [ep.target.position[0], ep.target.position[1]];
        let top = ep.target.position[2];
        let mut rng = SplitMix64::new(11);
        let mut seen = BTreeMap::new();
        for i in 0..60 {
            let case = [1u8, 2, 4, 5, 6][i % 5];
            let Some((d, map)) = draw_case(&mut rng, ep, &world, case) else {
                continue;
            };
            *seen.entry(case).or_insert(0) += 1;
            let bearing = relative_bearing(&d.pose, d.goal).to_degrees();
            let visible = map.channels()[3].contains(&1);
            match case {
                1 | 4 => {
                    assert!(bearing.abs() >= MISALIGNED_DEG - 1e-6, "{bearing}");
                    assert_eq!(d.label, if bearing > 0.0 { LEFT } else { RIGHT });
                }
                2 => {
                    assert!(bearing.abs() <= ALIGNED_DEG + 1e-6);
                    assert_eq!(d.label, FORWARD_X2);
                    assert!(!visible, "far cases do not see the target");
                }
                5 => assert!([FORWARD, FORWARD_X2, DOWN, DOWN_X4].contains(&d.label)),
                _ => {
                    assert_eq!(d.label, STOP);
                    let d3 =
                        (geom::dist(d.pose.xy(), target).powi(2) + (d.pose.z - top).powi(2)).sqrt();
                    assert!(d3 < STOP_DISTANCE_M);
                }
            }
            if case >= 4 {
                assert!(visible, "near cases see the target");
                assert_eq!(d.goal, target);
            }
        }
        assert!(seen.len() >= 4, "most cases can be drawn: {seen:?}");
    }
}
