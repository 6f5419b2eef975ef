//! Episodes: an instruction, a start pose, a goal region and teacher paths in
//! both benchmark conventions, grouped into splits.
//!
//! **Splits and worlds.** `train` and `val-seen` draw their worlds from seeds
//! 100–199 ("seen" worlds; the two splits use different episode streams),
//! `val-unseen` from seeds 1000–1049 and `test-unseen` from seeds 2000–2049,
//! so unseen splits never share a world with training.
//!
//! **Difficulty** (our rule; CityNav ships its bins only as pre-split files
//! without the rule): by the straight 2D start–goal distance, easy < 150 m,
//! medium 150–250 m, hard ≥ 250 m (generated episodes go up to 350 m and are
//! balanced over the three bins).
//!
//! **Teacher paths.** The AVDN ground-truth path is the sequence of views the
//! AVDN action semantics produce when each step aims at the goal
//! ([`avdn_action_towards`]) and descends towards the goal view's side; the
//! CityNav teacher is CityNav's look-ahead teacher (stop within 5 m, turn
//! threshold 30°, vertical threshold 1 m) on its move-and-drop trajectory,
//! dropped above 500 actions.

use std::ops::Range;
use std::path::Path;

use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use serde::{Deserialize, Serialize};

use crate::actions::{
    avdn_action_towards, avdn_step, citynav_teacher, move_and_drop_trajectory, CityNavAction,
    TeacherParams,
};
use crate::error::WorldError;
use crate::geom::{self, Bounds, Point, Quad};
use crate::landmap::{region_around, MapRegion};
use crate::language::{self, capitalise, Detail};
use crate::layout::{
    Attributes, CityLayout, LandmarkCategory, ObjectCategory, WorldConfig, WorldObject,
};
use crate::noise::derive_seed;
use crate::pose::{heading_deg_to_yaw, AvdnPose, CityNavPose};

/// Benchmark split.
#[derive(Clone, Copy, Debug, PartialEq, Eq, PartialOrd, Ord, Hash, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum Split {
    Train,
    ValSeen,
    ValUnseen,
    TestUnseen,
}

impl Split {
    pub const ALL: [Split; 4] = [
        Split::Train,
        Split::ValSeen,
        Split::ValUnseen,
        Split::TestUnseen,
    ];

    pub fn name(self) -> &'static str {
        match self {
            Split::Train => "train",
            Split::ValSeen => "val-seen",
            Split::ValUnseen => "val-unseen",
            Split::TestUnseen => "test-unseen",
        }
    }

    /// Accepts `train`, `val-seen`, `val-unseen`, `test-unseen` (and `_` for `-`).
    pub fn parse(s: &str) -> Result<Split, WorldError> {
        let t = s.trim().to_ascii_lowercase().replace('_', "-");
        Split::ALL
            .into_iter()
            .find(|sp| sp.name() == t)
            .ok_or_else(|| WorldError::UnknownSplit {
                found: s.to_string(),
            })
    }

    /// World seeds this split draws from.
    pub fn world_seeds(self) -> Range<u64> {
        match self {
            Split::Train | Split::ValSeen => 100..200,
            Split::ValUnseen => 1000..1050,
            Split::TestUnseen => 2000..2050,
        }
    }

    /// True for splits whose worlds training never sees.
    pub fn is_unseen(self) -> bool {
        matches!(self, Split::ValUnseen | Split::TestUnseen)
    }
}

/// Difficulty bin by straight 2D start–goal distance (our rule, see module docs).
#[derive(Clone, Copy, Debug, PartialEq, Eq, PartialOrd, Ord, Hash, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Difficulty {
    Easy,
    Medium,
    Hard,
}

impl Difficulty {
    pub const ALL: [Difficulty; 3] = [Difficulty::Easy, Difficulty::Medium, Difficulty::Hard];

    pub fn from_distance(d: f64) -> Difficulty {
        if d < 150.0 {
            Difficulty::Easy
        } else if d < 250.0 {
            Difficulty::Medium
        } else {
            Difficulty::Hard
        }
    }

    pub fn name(self) -> &'static str {
        match self {
            Difficulty::Easy => "easy",
            Difficulty::Medium => "medium",
            Difficulty::Hard => "hard",
        }
    }

    /// Distances generated episodes of this bin are drawn from.
    pub fn generation_range(self) -> Range<f64> {
        match self {
            Difficulty::Easy => 60.0..150.0,
            Difficulty::Medium => 150.0..250.0,
            Difficulty::Hard => 250.0..350.0,
        }
    }
}

/// Which world an episode happens in.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum WorldRef {
    /// A built-in world: regenerate it with `World::generate(seed, &config)`.
    Procedural { seed: u64, config: WorldConfig },
    /// A map from an imported dataset (imagery supplied by the user).
    External { map_name: String },
}

/// The episode's target.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct EpisodeTarget {
    /// Object id in the procedural world, when there is one.
    pub object_id: Option<u32>,
    pub category: Option<ObjectCategory>,
    pub attributes: Option<Attributes>,
    /// Start-independent description ("the red-roofed house just north of Oak Park").
    pub description: String,
    /// Footprint in world metres (may be empty for imported episodes).
    pub polygon: Vec<Point>,
    /// Target position: footprint centre, z at the top of the object.
    pub position: [f64; 3],
}

/// The AVDN view of the task.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct AvdnTask {
    pub start: AvdnPose,
    /// Goal view corners (ANDH-Full rule: a north-up square centred on the
    /// destination with side max(destination edge, 40 m)).
    pub goal_corners: Quad,
    /// Ground-truth views from the start to the goal.
    pub gt_path: Vec<AvdnPose>,
    /// Map bounds a move must stay inside.
    pub map_bounds: Bounds,
    /// Dialogue before this round (imported AVDN data), `[QUE]`/`[INS]` tagged.
    #[serde(default)]
    pub pre_dialogs: Vec<String>,
    /// Destination box corners, when known.
    #[serde(default)]
    pub destination: Option<Quad>,
    pub max_steps: usize,
}

/// The CityNav view of the task.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct CityNavTask {
    pub start: CityNavPose,
    pub goal: [f64; 3],
    /// Teacher action indices (CityNav order), ending with STOP (0).
    pub teacher_actions: Vec<u8>,
    /// Teacher poses, starting with `start`.
    pub teacher_path: Vec<CityNavPose>,
    /// North-west corner of the landmark map region.
    pub map_region: MapRegion,
    pub ground_level: f64,
    pub max_steps: usize,
}

/// One navigation episode. See the README for the JSON layout.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct Episode {
    pub id: String,
    /// Split name (`train`, `val-seen`, ...) or the imported file's split.
    pub split: String,
    pub world: WorldRef,
    pub difficulty: Option<Difficulty>,
    /// The initial instruction (the `[INS]` of the first round).
    pub instruction: String,
    pub target: EpisodeTarget,
    /// Landmarks the instruction refers to (ids in the world's layout).
    pub landmark_ids: Vec<u32>,
    pub landmark_names: Vec<String>,
    /// Objects mentioned as the target's surroundings.
    pub surroundings_ids: Vec<u32>,
    pub start_goal_distance_m: f64,
    pub avdn: Option<AvdnTask>,
    pub citynav: Option<CityNavTask>,
}

impl Episode {
    pub fn world_seed(&self) -> Option<u64> {
        match &self.world {
            WorldRef::Procedural { seed, .. } => Some(*seed),
            WorldRef::External { .. } => None,
        }
    }

    /// Goal centre in 2D (the target position).
    pub fn goal_xy(&self) -> Point {
        [self.target.position[0], self.target.position[1]]
    }

    /// Side of the goal view (40 m when no AVDN task is present).
    pub fn goal_side(&self) -> f64 {
        self.avdn
            .as_ref()
            .map(|a| geom::dist(a.goal_corners[0], a.goal_corners[1]))
            .unwrap_or(40.0)
    }
}

/// A file of episodes.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct EpisodeFile {
    /// Always `"aeronav-episodes"`.
    pub format: String,
    pub version: u32,
    pub episodes: Vec<Episode>,
}

pub const EPISODE_FORMAT: &str = "aeronav-episodes";
pub const EPISODE_FORMAT_VERSION: u32 = 1;

impl EpisodeFile {
    pub fn new(episodes: Vec<Episode>) -> Self {
        EpisodeFile {
            format: EPISODE_FORMAT.into(),
            version: EPISODE_FORMAT_VERSION,
            episodes,
        }
    }
}

/// Writes episodes as pretty JSON.
pub fn save_episodes(path: &Path, episodes: &[Episode]) -> Result<(), WorldError> {
    let file = EpisodeFile::new(episodes.to_vec());
    let text = serde_json::to_string_pretty(&file).map_err(|e| WorldError::Format {
        path: path.display().to_string(),
        message: e.to_string(),
    })?;
    std::fs::write(path, text).map_err(|e| WorldError::io(path, e))
}

/// Reads an episode file written by [`save_episodes`].
pub fn load_episodes(path: &Path) -> Result<Vec<Episode>, WorldError> {
    let text = std::fs::read_to_string(path).map_err(|e| WorldError::io(path, e))?;
    parse_episodes(&text, &path.display().to_string())
}

/// Parses the text of an episode file; `source` (the file name) starts every error message, and a
/// malformed document's error names the JSON path of the offending field and its line and column.
pub fn parse_episodes(text: &str, source: &str) -> Result<Vec<Episode>, WorldError> {
    let de = &mut serde_json::Deserializer::from_str(text);
    let file: EpisodeFile = serde_path_to_error::deserialize(de).map_err(|e| {
        let field = e.path().to_string();
        let at = if field.is_empty() || field == "." {
            String::new()
        } else {
            format!("field `{field}`: ")
        };
        WorldError::Format {
            path: source.to_string(),
            message: format!("not an aeronav episode file: {at}{}", e.into_inner()),
        }
    })?;
    if file.format != EPISODE_FORMAT || file.version != EPISODE_FORMAT_VERSION {
        return Err(WorldError::Format {
            path: source.to_string(),
            message: format!(
                "expected format `{EPISODE_FORMAT}` version {EPISODE_FORMAT_VERSION}, found `{}` version {}",
                file.format, file.version
            ),
        });
    }
    Ok(file.episodes)
}

/// Options of [`generate_split`].
#[derive(Clone, Debug, PartialEq)]
pub struct SplitOptions {
    pub world_config: WorldConfig,
    /// Episodes taken from each world before moving to the next seed.
    pub episodes_per_world: usize,
    /// Varies the episode stream without changing the worlds.
    pub seed: u64,
    pub avdn_max_steps: usize,
    pub citynav_max_steps: usize,
}

impl Default for SplitOptions {
    fn default() -> Self {
        SplitOptions {
            world_config: WorldConfig::default(),
            episodes_per_world: 20,
            seed: 0,
            avdn_max_steps: 10,
            citynav_max_steps: 200,
        }
    }
}

/// Generates `n` episodes of a split, deterministically.
pub fn generate_split(
    split: Split,
    n: usize,
    opts: &SplitOptions,
) -> Result<Vec<Episode>, WorldError> {
    let seeds = split.world_seeds();
    let range_len = seeds.end - seeds.start;
    let per_world = opts.episodes_per_world.max(1);
    let mut out = Vec::with_capacity(n);
    let mut w: u64 = 0;
    while out.len() < n {
        if w > range_len * 64 {
            return Err(WorldError::GenerationFailed {
                what: format!("{n} episodes for split {}", split.name()),
                attempts: w as usize,
                seed: seeds.start,
            });
        }
        let world_seed = seeds.start + w % range_len;
        let pass = w / range_len;
        let layout = CityLayout::generate(world_seed, &opts.world_config)?;
        let mut rng = ChaCha8Rng::seed_from_u64(derive_seed(
            "aeronav-episodes",
            &[split as u64, world_seed, pass, opts.seed],
        ));
        let want = per_world.min(n - out.len());
        let mut made = 0;
        let mut attempts = 0;
        while made < want && attempts < want * 8 {
            attempts += 1;
            let difficulty = Difficulty::ALL[out.len() % 3];
            let id = format!("{}-w{}-{:05}", split.name(), world_seed, out.len());
            if let Some(ep) = sample_episode(&layout, split, id, difficulty, opts, &mut rng) {
                out.push(ep);
                made += 1;
            }
        }
        w += 1;
    }
    Ok(out)
}

/// Category weights for drawing targets.
const TARGET_WEIGHTS: &[(ObjectCategory, u32)] = &[
    (ObjectCategory::House, 24),
    (ObjectCategory::Building, 20),
    (ObjectCategory::Warehouse, 7),
    (ObjectCategory::Car, 14),
    (ObjectCategory::Truck, 4),
    (ObjectCategory::Bus, 2),
    (ObjectCategory::StorageTank, 4),
    (ObjectCategory::Container, 3),
    (ObjectCategory::SwimmingPool, 5),
    (ObjectCategory::TennisCourt, 3),
    (ObjectCategory::SoccerField, 1),
    (ObjectCategory::Fountain, 1),
    (ObjectCategory::Church, 1),
    (ObjectCategory::School, 1),
    (ObjectCategory::Stadium, 1),
    (ObjectCategory::WaterTower, 1),
    (ObjectCategory::Pavilion, 1),
];

fn pick_target<'a>(layout: &'a CityLayout, rng: &mut ChaCha8Rng) -> Option<&'a WorldObject> {
    let available: Vec<(ObjectCategory, u32)> = TARGET_WEIGHTS
        .iter()
        .copied()
        .filter(|(c, _)| layout.objects.iter().any(|o| o.category == *c))
        .collect();
    let total: u32 = available.iter().map(|a| a.1).sum();
    if total == 0 {
        return None;
    }
    let mut x = rng.random_range(0..total);
    let mut cat = available[0].0;
    for (c, w) in &available {
        if x < *w {
            cat = *c;
            break;
        }
        x -= w;
    }
    let of_cat: Vec<&WorldObject> = layout
        .objects
        .iter()
        .filter(|o| o.category == cat)
        .collect();
    Some(of_cat[rng.random_range(0..of_cat.len())])
}

/// The instruction parts for a target: (target phrase, landmark ids, surroundings ids).
fn describe_target(
    layout: &CityLayout,
    target: &WorldObject,
    rng: &mut ChaCha8Rng,
) -> Option<(String, Vec<u32>, Vec<u32>)> {
    let similar: Vec<&WorldObject> = layout
        .objects
        .iter()
        .filter(|o| {
            o.id != target.id
                && o.category == target.category
                && o.attributes.colour == target.attributes.colour
                && geom::dist(o.centroid, target.centroid) < 90.0
        })
        .collect();
    let own_landmark = target.landmark_id.and_then(|l| layout.landmark(l));
    if own_landmark.is_none()
        && similar.iter().any(|o| {
            o.attributes.shape == target.attributes.shape
                && o.attributes.size == target.attributes.size
        })
    {
        return None;
    }
    let detail = if similar.is_empty() {
        Detail {
            shape: rng.random_bool(0.5),
            size: rng.random_bool(0.3),
        }
    } else {
        Detail {
            shape: true,
            size: true,
        }
    };
    let desc = language::describe_object(target, detail);
    let mut landmark_ids = Vec::new();
    let near = layout.landmarks_near(target.centroid, 150.0);
    let candidates: Vec<_> = near
        .iter()
        .filter(|(l, _)| Some(l.id) != target.landmark_id && l.object_id != Some(target.id))
        .collect();
    let phrase = if let Some(own) = own_landmark {
        landmark_ids.push(own.id);
        let name_says_what = own.name.to_lowercase().contains(target.category.noun());
        if !name_says_what && rng.random_bool(0.6) {
            format!("{}, the {desc}", own.name)
        } else {
            own.name.clone()
        }
    } else {
        let non_road: Vec<_> = candidates
            .iter()
            .filter(|(l, d)| l.category != LandmarkCategory::Road && *d < 120.0)
            .collect();
        let primary = if !non_road.is_empty() && rng.random_bool(0.7) {
            non_road[0].0
        } else {
            candidates.first()?.0
        };
        landmark_ids.push(primary.id);
        let mut p = format!("the {desc} {}", language::relation(target, primary));
        if let Some(second) = candidates
            .iter()
            .find(|(l, d)| l.id != primary.id && l.category != primary.category && *d < 100.0)
        {
            if rng.random_bool(0.3) {
                landmark_ids.push(second.0.id);
                p.push_str(&format!(", not far from {}", second.0.name));
            }
        }
        p
    };
    let mut surroundings = Vec::new();
    if rng.random_bool(0.3) {
        let neighbour = layout
            .objects_near(target.centroid, 25.0)
            .into_iter()
            .find(|(o, _)| {
                o.id != target.id
                    && o.category != target.category
                    && o.category != ObjectCategory::Car
            });
        if let Some((o, _)) = neighbour {
            surroundings.push(o.id);
        }
    }
    Some((phrase, landmark_ids, surroundings))
}

fn compose_instruction(
    layout: &CityLayout,
    target_phrase: &str,
    landmark_ids: &[u32],
    surroundings: &[u32],
    start: &AvdnPose,
    goal: Point,
    rng: &mut ChaCha8Rng,
) -> String {
    let (bearing, rel, d) = language::relative(start.centre(), start.heading, goal);
    let card = language::cardinal(bearing);
    let dist = language::distance_phrase(d);
    let turn = language::turn_phrase(rel);
    let lm = landmark_ids
        .first()
        .and_then(|&id| layout.landmark(id))
        .map(|l| l.name.clone())
        .unwrap_or_else(|| "the destination".into());
    let t = target_phrase;
    let mut s = match rng.random_range(0..8) {
        0 => format!(
            "{}, then fly {dist} to the {card}. Your destination is {t}.",
            capitalise(turn)
        ),
        1 => format!("Head {card} toward {lm}. The destination is {t}."),
        2 => format!("Go to {t}. It is {dist} to the {card} of where you are."),
        3 => format!("Fly {dist} {card}. You are looking for {t}."),
        4 => format!("The target is {t}. {} and go {dist}.", capitalise(turn)),
        5 => format!("{} and fly toward {lm}; stop over {t}.", capitalise(turn)),
        6 => format!("Destination: {t}, {dist} {card} of you."),
        _ => format!("Can you find {t}? Fly {card}, {dist}."),
    };
    if let Some(o) = surroundings.first().and_then(|&id| layout.object(id)) {
        let what = language::describe_object(o, Detail::default());
        s.push_str(&format!(" There is a {what} right next to it."));
    }
    s
}

/// The AVDN ground-truth path from `start` to a goal view centred on `goal`
/// with side `goal_side`: every step aims at the goal with AVDN's action
/// semantics and descends (side `goal_side + 0.8 × remaining distance`, at
/// most the start side), landing on the goal view's side once the goal is in
/// view. `None` when a step would leave the map or `max_steps` do not suffice.
pub fn avdn_gt_path(
    start: &AvdnPose,
    goal: Point,
    goal_side: f64,
    map: &Bounds,
    max_steps: usize,
) -> Option<Vec<AvdnPose>> {
    let mut path = vec![*start];
    let mut cur = *start;
    let final_side = goal_side.round();
    for _ in 0..max_steps {
        let d = geom::dist(cur.centre(), goal);
        if d < 3.0 && (cur.side - final_side).abs() < 0.5 {
            return Some(path);
        }
        let want = if d <= cur.side / 2.0 {
            goal_side
        } else {
            let remaining = (d - cur.side / 2.0).max(0.0);
            (goal_side + 0.8 * remaining).clamp(goal_side, start.side.max(goal_side))
        };
        let action = avdn_action_towards(&cur, goal, want);
        let out = avdn_step(&cur, &action, map);
        if out.rejected.is_some() {
            return None;
        }
        cur = out.pose;
        path.push(cur);
    }
    let d = geom::dist(cur.centre(), goal);
    (d < 3.0 && (cur.side - final_side).abs() < 0.5).then_some(path)
}

/// A north-up square goal view centred on `centre` (ANDH-Full's rule).
pub fn goal_view(centre: Point, side: f64) -> Quad {
    AvdnPose::new(centre[0], centre[1], side, 0.0).corners()
}

fn sample_episode(
    layout: &CityLayout,
    split: Split,
    id: String,
    difficulty: Difficulty,
    opts: &SplitOptions,
    rng: &mut ChaCha8Rng,
) -> Option<Episode> {
    let cfg = &layout.config;
    let bounds = layout.bounds;
    let ground = cfg.ground_level;
    for _ in 0..12 {
        let target = pick_target(layout, rng)?;
        let Some((phrase, landmark_ids, surroundings)) = describe_target(layout, target, rng)
        else {
            continue;
        };
        let tb = Bounds::of_points(&target.polygon);
        let goal_side = tb.width().max(tb.height()).max(40.0);
        let goal = target.centroid;
        if !bounds.inset(goal_side * 0.7072 + 2.0).contains(goal) {
            continue;
        }
        for _ in 0..20 {
            let d = rng.random_range(difficulty.generation_range());
            let theta = (rng.random_range(0..360) as f64).to_radians();
            let side = rng.random_range(120..=220) as f64;
            let heading = rng.random_range(0..360) as f64;
            let sxy = [goal[0] + d * theta.sin(), goal[1] + d * theta.cos()];
            if !bounds.inset(side * 0.7072 + 2.0).contains(sxy) {
                continue;
            }
            let start = AvdnPose::new(sxy[0], sxy[1], side, heading);
            let Some(gt_path) = avdn_gt_path(&start, goal, goal_side, &bounds, 30) else {
                continue;
            };
            let cn_start = CityNavPose::new(
                sxy[0],
                sxy[1],
                ground + side / 2.0,
                heading_deg_to_yaw(heading),
            );
            let goal3 = [goal[0], goal[1], ground + target.height_m];
            let waypoints = move_and_drop_trajectory(cn_start.xyz(), goal3);
            let Some((actions, poses)) =
                citynav_teacher(&cn_start, &waypoints, &TeacherParams::default(), 500)
            else {
                continue;
            };
            let instruction = compose_instruction(
                layout,
                &phrase,
                &landmark_ids,
                &surroundings,
                &start,
                goal,
                rng,
            );
            let landmark_names = landmark_ids
                .iter()
                .filter_map(|&l| layout.landmark(l).map(|x| x.name.clone()))
                .collect();
            let start_goal = geom::dist(sxy, goal);
            return Some(Episode {
                id,
                split: split.name().into(),
                world: WorldRef::Procedural {
                    seed: layout.seed,
                    config: cfg.clone(),
                },
                difficulty: Some(Difficulty::from_distance(start_goal)),
                instruction,
                target: EpisodeTarget {
                    object_id: Some(target.id),
                    category: Some(target.category),
                    attributes: Some(target.attributes.clone()),
                    description: phrase.clone(),
                    polygon: target.polygon.clone(),
                    position: goal3,
                },
                landmark_ids,
                landmark_names,
                surroundings_ids: surroundings.clone(),
                start_goal_distance_m: start_goal,
                avdn: Some(AvdnTask {
                    start,
                    goal_corners: goal_view(goal, goal_side),
                    gt_path,
                    map_bounds: bounds,
                    pre_dialogs: vec![],
                    destination: Some([
                        [tb.x_min, tb.y_min],
                        [tb.x_max, tb.y_min],
                        [tb.x_max, tb.y_max],
                        [tb.x_min, tb.y_max],
                    ]),
                    max_steps: opts.avdn_max_steps,
                }),
                citynav: Some(CityNavTask {
                    start: cn_start,
                    goal: goal3,
                    teacher_actions: actions.iter().map(|a: &CityNavAction| a.index()).collect(),
                    teacher_path: poses,
                    map_region: region_around(sxy, goal, 410.0, cfg.width_m, cfg.height_m),
                    ground_level: ground,
                    max_steps: opts.citynav_max_steps,
                }),
            });
        }
    }
    None
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn splits_parse_and_unseen_worlds_are_disjoint_from_training() {
        assert_eq!(Split::parse("val_unseen").unwrap(), Split::ValUnseen);
        assert!(Split::parse("dev").is_err());
        let train = Split::Train.world_seeds();
        for s in [Split::ValUnseen, Split::TestUnseen] {
            let r = s.world_seeds();
            assert!(r.end <= train.start || r.start >= train.end);
        }
        assert_eq!(Split::ValSeen.world_seeds(), train);
    }

    #[test]
    fn difficulty_rule() {
        assert_eq!(Difficulty::from_distance(149.9), Difficulty::Easy);
        assert_eq!(Difficulty::from_distance(150.0), Difficulty::Medium);
        assert_eq!(Difficulty::from_distance(250.0), Difficulty::Hard);
    }

    #[test]
    fn gt_path_reaches_the_goal_view() {
        let map = Bounds::new(0.0, 0.0, 1000.0, 1000.0);
        let start = AvdnPose::new(300.0, 300.0, 180.0, 45.0);
        let goal = [560.0, 420.0];
        let path = avdn_gt_path(&start, goal, 52.0, &map, 30).unwrap();
        let last = path.last().unwrap();
        assert!(geom::dist(last.centre(), goal) < 3.0);
        assert_eq!(last.side, 52.0);
        assert!(path.len() >= 3, "more than one step for 290 m");
    }
}
