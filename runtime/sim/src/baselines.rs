//! Non-learned AerialVLA baselines for the results tables: flying straight along the initial
//! instruction's direction, and random actions. They fly in the same host as the navigator (the
//! same waypoint stepping, altitude band, map bounds and step limit as [`crate::run_episode`]) and
//! are scored by the same AVDN code, so their rows compare with the navigator's.

use aeronav_core::navigator::{Action, Decision, PipelineKind, Pose};
use aeronav_world::metrics::avdn_scores;
use aeronav_world::{AvdnPose, Dialogue as WorldDialogue, Episode, WaypointState};

use crate::{EpisodeResult, Result, Scores, SimError, StepLog, Z_RANGE};

/// Longest horizontal move of the AerialVLA action space (the manifest's `max_horizontal_m`).
pub const MAX_HORIZONTAL_M: f64 = 100.0;
/// Largest altitude change per move (the manifest's `max_vertical_m`).
pub const MAX_VERTICAL_M: f64 = 40.0;
/// What "just a few meters" is taken to mean (the instruction generator says it below 12 m).
pub const A_FEW_METRES: f64 = 6.0;
/// The random baseline stops with this probability at each step.
pub const RANDOM_STOP_PROBABILITY: f64 = 1.0 / 15.0;

/// Which baseline flies.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Baseline {
    /// Along the instruction's direction for its stated distance, descending to the floor.
    Straight,
    /// Uniformly random moves, seeded per episode (from this seed and the episode id).
    Random { seed: u64 },
}

impl Baseline {
    pub fn name(&self) -> &'static str {
        match self {
            Baseline::Straight => "straight",
            Baseline::Random { .. } => "random",
        }
    }

    /// `straight` or `random` (the random one with `seed`).
    pub fn parse(s: &str, seed: u64) -> Option<Baseline> {
        match s {
            "straight" => Some(Baseline::Straight),
            "random" => Some(Baseline::Random { seed }),
            _ => None,
        }
    }
}

/// Where an instruction says to fly.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct InstructionCourse {
    /// Compass bearing of the cardinal direction the instruction names ("fly north").
    pub bearing_deg: Option<f64>,
    /// Turn relative to the current heading when no cardinal is named ("turn right": +90).
    pub turn_deg: Option<f64>,
    /// The distance it states ("about 150 meters"; "just a few meters" is [`A_FEW_METRES`]).
    pub distance_m: Option<f64>,
}

impl InstructionCourse {
    /// The compass bearing to fly from a start facing `heading_deg`: the named cardinal, else the
    /// turn applied to the heading, else the heading.
    pub fn bearing_from(&self, heading_deg: f64) -> f64 {
        match (self.bearing_deg, self.turn_deg) {
            (Some(b), _) => b,
            (None, Some(t)) => (heading_deg + t).rem_euclid(360.0),
            (None, None) => heading_deg.rem_euclid(360.0),
        }
    }
}

const CARDINALS: [(&str, f64); 8] = [
    ("north", 0.0),
    ("northeast", 45.0),
    ("east", 90.0),
    ("southeast", 135.0),
    ("south", 180.0),
    ("southwest", 225.0),
    ("west", 270.0),
    ("northwest", 315.0),
];

/// Longest phrases first, so that "turn sharply right" is not read as a plain turn.
const TURNS: [(&str, f64); 8] = [
    ("turn sharply right", 135.0),
    ("turn sharply left", -135.0),
    ("turn around", 180.0),
    ("turn right", 90.0),
    ("turn left", -90.0),
    ("bear right", 45.0),
    ("bear left", -45.0),
    ("keep going straight", 0.0),
];

/// Reads the direction and distance of an instruction as the world's generator writes them
/// ("Fly about 150 meters northeast.", "Go to X. It is about 80 meters to the south of where you
/// are.", "Turn right and go about 50 meters.") and as people write them ("north-east").
///
/// A cardinal counts only where it gives the course: written in lower case (names such as "North
/// Park" do not), not "… side of" and not "north of <somewhere>" — those place the target relative
/// to a landmark — except "… of you" / "… of where you are".
pub fn parse_instruction(text: &str) -> InstructionCourse {
    let words = words(text);
    let mut bearing_deg = None;
    let mut i = 0;
    while i < words.len() {
        // "north-east" and "north east" are one direction.
        let (word, used) = match (words[i].as_str(), words.get(i + 1).map(String::as_str)) {
            (a @ ("north" | "south"), Some(b @ ("east" | "west"))) => (format!("{a}{b}"), 2),
            (a, _) => (a.to_string(), 1),
        };
        if let Some((_, b)) = CARDINALS.iter().find(|(c, _)| *c == word) {
            let next = words.get(i + used).map(|w| w.to_lowercase());
            let after = words.get(i + used + 1).map(|w| w.to_lowercase());
            let relation = match next.as_deref() {
                Some("side") => true,
                Some("of") => !matches!(after.as_deref(), Some("you" | "where")),
                _ => false,
            };
            if !relation {
                bearing_deg = Some(*b);
                break;
            }
        }
        i += used;
    }
    let lower = text.to_lowercase();
    let turn_deg = TURNS
        .iter()
        .filter_map(|(p, t)| lower.find(p).map(|at| (at, *t)))
        .min_by_key(|(at, _)| *at)
        .map(|(_, t)| t);
    InstructionCourse {
        bearing_deg,
        turn_deg: if bearing_deg.is_some() {
            None
        } else {
            turn_deg
        },
        distance_m: parse_distance(&lower),
    }
}

/// Words of the text: letters and digits, with `-` and punctuation as separators; case kept.
fn words(text: &str) -> Vec<String> {
    text.split(|c: char| !c.is_alphanumeric())
        .filter(|w| !w.is_empty())
        .map(str::to_string)
        .collect()
}

/// The first "N meters" / "N m" / "Nm" / "a few meters" of a lower-cased text.
fn parse_distance(lower: &str) -> Option<f64> {
    let tokens: Vec<&str> = lower
        .split_whitespace()
        .map(|t| t.trim_matches(|c: char| !c.is_alphanumeric() && c != '.'))
        .map(|t| t.trim_end_matches('.'))
        .collect();
    let is_unit = |t: &str| matches!(t, "meters" | "metres" | "meter" | "metre" | "m");
    let number = |t: &str| t.parse::<f64>().ok().filter(|n| n.is_finite() && *n >= 0.0);
    for (i, t) in tokens.iter().enumerate() {
        if let Some(n) = t.strip_suffix('m').and_then(number) {
            return Some(n);
        }
        if !is_unit(t) || i == 0 {
            continue;
        }
        if let Some(n) = number(tokens[i - 1]) {
            return Some(n);
        }
        if tokens[i - 1] == "few" {
            return Some(A_FEW_METRES);
        }
    }
    None
}

/// A small seeded generator (SplitMix64): baselines need reproducible, well-mixed numbers and
/// nothing more.
#[derive(Debug, Clone)]
struct SplitMix64(u64);

impl SplitMix64 {
    fn next_u64(&mut self) -> u64 {
        self.0 = self.0.wrapping_add(0x9E37_79B9_7F4A_7C15);
        let mut z = self.0;
        z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
        z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
        z ^ (z >> 31)
    }

    /// Uniform in [0, 1).
    fn unit(&mut self) -> f64 {
        (self.next_u64() >> 11) as f64 / (1u64 << 53) as f64
    }
}

/// A stable seed for one episode: the same in every shard and on every machine.
fn episode_seed(seed: u64, id: &str) -> u64 {
    // FNV-1a over the id, mixed with the seed.
    let mut h: u64 = 0xcbf2_9ce4_8422_2325 ^ seed;
    for b in id.bytes() {
        h ^= u64::from(b);
        h = h.wrapping_mul(0x0000_0100_0000_01b3);
    }
    h
}

fn pose_of(s: &WaypointState) -> Pose {
    Pose::new(s.x, s.y, s.z, s.heading)
}

/// The displacement `[Δx, Δy, Δz]` of one move: `horizontal` metres along a compass bearing.
fn displacement(bearing_deg: f64, horizontal: f64, dz: f64) -> [f64; 3] {
    let b = bearing_deg.to_radians();
    [horizontal * b.sin(), horizontal * b.cos(), dz]
}

/// Flies one episode with a baseline, to its STOP or the episode's step limit; `on_step` sees
/// each step. Needs no rendering: the baselines do not look.
pub fn run_baseline_episode(
    baseline: Baseline,
    episode: &Episode,
    mut on_step: impl FnMut(&StepLog),
) -> Result<EpisodeResult> {
    let task = episode.avdn.as_ref().ok_or_else(|| SimError::Episode {
        id: episode.id.clone(),
        message: "has no AVDN task for the baselines (they fly the aerialvla pipeline)".into(),
    })?;
    let mut state = WaypointState {
        x: task.start.x,
        y: task.start.y,
        z: (task.start.side / 2.0).clamp(Z_RANGE.0, Z_RANGE.1),
        heading: task.start.heading,
    };
    let course = parse_instruction(&episode.instruction);
    let bearing = course.bearing_from(task.start.heading);
    let mut rng = match baseline {
        Baseline::Random { seed } => SplitMix64(episode_seed(seed, &episode.id)),
        Baseline::Straight => SplitMix64(0),
    };
    let mut covered = 0.0;
    let mut views: Vec<AvdnPose> = vec![state.view()];
    let mut path = vec![pose_of(&state)];
    let mut logs = Vec::new();
    let mut ended = "max_steps".to_string();
    let mut moves = 0;
    while moves < task.max_steps {
        let action = match baseline {
            Baseline::Straight => {
                let remaining = course.distance_m.map(|d| d - covered);
                match remaining {
                    Some(r) if r <= 1e-6 => Action::Stop {
                        reason: "flew the instruction's distance".into(),
                    },
                    _ => {
                        let h = remaining.map_or(MAX_HORIZONTAL_M, |r| r.min(MAX_HORIZONTAL_M));
                        let dz = -(state.z - Z_RANGE.0).clamp(0.0, MAX_VERTICAL_M);
                        move_to(&state, displacement(bearing, h, dz))
                    }
                }
            }
            Baseline::Random { .. } => {
                if rng.unit() < RANDOM_STOP_PROBABILITY {
                    Action::Stop {
                        reason: "random stop".into(),
                    }
                } else {
                    let direction = 360.0 * rng.unit();
                    let h = MAX_HORIZONTAL_M * rng.unit();
                    let dz = MAX_VERTICAL_M * (2.0 * rng.unit() - 1.0);
                    // The altitude band is part of the action space, as in the decision plugin.
                    let dz = (state.z + dz).clamp(Z_RANGE.0, Z_RANGE.1) - state.z;
                    move_to(&state, displacement(direction, h, dz))
                }
            }
        };
        let mut log = StepLog {
            step: moves,
            pose: pose_of(&state),
            decision: Decision {
                action: action.clone(),
                step: moves,
                progress: None,
                stop_probability: None,
                token: None,
                ran_model: false,
                timings: Default::default(),
            },
            answer: None,
            rejected: None,
        };
        match &action {
            Action::Move { target } => {
                let delta = [target.x - state.x, target.y - state.y, target.z - state.z];
                match aeronav_world::aerialvla_step(&state, delta, &task.map_bounds, Z_RANGE) {
                    Ok(next) => {
                        covered += delta[0].hypot(delta[1]);
                        state = next;
                    }
                    Err(e) => log.rejected = Some(e.to_string()),
                }
                moves += 1;
                views.push(state.view());
                path.push(pose_of(&state));
            }
            Action::Stop { .. } => ended = "stop".into(),
            Action::Ask { .. } => unreachable!("baselines never ask"),
        }
        let refused = log.rejected.is_some();
        on_step(&log);
        logs.push(log);
        if ended == "stop" {
            break;
        }
        // Flying straight into the map's edge again would be refused again: stop there.
        if refused && baseline == Baseline::Straight {
            ended = "refused".into();
            break;
        }
    }
    let scores = Scores::Avdn(avdn_scores(&views, &task.goal_corners)?);
    Ok(EpisodeResult {
        id: episode.id.clone(),
        split: episode.split.clone(),
        difficulty: episode.difficulty.map(|d| d.name().to_string()),
        pipeline: PipelineKind::AerialVla,
        instruction: episode.instruction.clone(),
        steps: logs,
        path,
        questions: 0,
        ended,
        scores,
        dialogue: WorldDialogue::new(episode.instruction.clone()).to_avdn_string(),
    })
}

fn move_to(state: &WaypointState, delta: [f64; 3]) -> Action {
    let heading = if delta[0].hypot(delta[1]) >= 0.01 {
        aeronav_world::geom::bearing_deg([0.0, 0.0], [delta[0], delta[1]])
    } else {
        state.heading
    };
    Action::Move {
        target: Pose::new(
            state.x + delta[0],
            state.y + delta[1],
            state.z + delta[2],
            heading,
        ),
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use aeronav_world::{generate_split, Split, SplitOptions};

    fn course(b: Option<f64>, t: Option<f64>, d: Option<f64>) -> InstructionCourse {
        InstructionCourse {
            bearing_deg: b,
            turn_deg: t,
            distance_m: d,
        }
    }

    #[test]
    fn parses_the_generators_templates() {
        let cases = [
            (
                "Bear right, then fly about 150 meters to the northeast. Your destination is the red-roofed house just north of Oak Park.",
                course(Some(45.0), None, Some(150.0)),
            ),
            (
                "Head southwest toward North Park. The destination is the white car on the east side of 3rd Avenue.",
                course(Some(225.0), None, None),
            ),
            (
                "Go to the blue-roofed house just south of City Hall. It is about 80 meters to the west of where you are.",
                course(Some(270.0), None, Some(80.0)),
            ),
            (
                "Fly about 300 meters south. You are looking for the grey shed.",
                course(Some(180.0), None, Some(300.0)),
            ),
            (
                "The target is the red car north of Elm Plaza. Turn sharply left and go just a few meters.",
                course(None, Some(-135.0), Some(A_FEW_METRES)),
            ),
            (
                "Turn around and fly toward the Northside Depot; stop over the green-roofed house.",
                course(None, Some(180.0), None),
            ),
            (
                "Destination: the swimming pool in Oak Park, about 60 meters east of you.",
                course(Some(90.0), None, Some(60.0)),
            ),
            (
                "Can you find the white van? Fly northwest, about 250 meters.",
                course(Some(315.0), None, Some(250.0)),
            ),
            (
                "hello drone, go north-east about 200 m and stop over the tank",
                course(Some(45.0), None, Some(200.0)),
            ),
            ("Find the tower.", course(None, None, None)),
        ];
        for (text, want) in cases {
            assert_eq!(parse_instruction(text), want, "{text}");
        }
    }

    #[test]
    fn bearing_falls_back_to_the_turn_then_the_heading() {
        assert_eq!(course(Some(45.0), None, None).bearing_from(300.0), 45.0);
        assert_eq!(course(None, Some(90.0), None).bearing_from(300.0), 30.0);
        assert_eq!(course(None, Some(-135.0), None).bearing_from(90.0), 315.0);
        assert_eq!(course(None, None, None).bearing_from(370.0), 10.0);
    }

    #[test]
    fn parses_every_instruction_of_a_split() {
        // Every generated instruction names a distance or a direction the parser finds; those with
        // a cardinal name the goal's direction from the start (within the 22.5° of an 8-way name).
        let episodes = generate_split(Split::ValUnseen, 40, &SplitOptions::default()).unwrap();
        let mut with_cardinal = 0;
        for e in &episodes {
            let c = parse_instruction(&e.instruction);
            assert!(
                c.bearing_deg.is_some() || c.turn_deg.is_some(),
                "{}",
                e.instruction
            );
            let task = e.avdn.as_ref().unwrap();
            let goal = e.goal_xy();
            if let Some(b) = c.bearing_deg {
                with_cardinal += 1;
                let truth = aeronav_world::geom::bearing_deg(task.start.centre(), goal);
                let off = aeronav_world::geom::wrap_deg_signed(truth - b).abs();
                assert!(off <= 22.5 + 1e-9, "{}: goal at {truth}°", e.instruction);
            }
            if let Some(d) = c.distance_m {
                let truth = aeronav_world::geom::dist(task.start.centre(), goal);
                // Rounded to 10 m below 100 m and 50 m above; "a few" below 12 m.
                assert!(
                    (d - truth).abs() <= 25.0 + 1e-9,
                    "{}: {truth} m",
                    e.instruction
                );
            }
        }
        assert!(with_cardinal > episodes.len() / 3, "{with_cardinal}");
    }

    #[test]
    fn straight_flies_the_stated_distance_and_descends_to_the_floor() {
        let episodes = generate_split(Split::ValUnseen, 40, &SplitOptions::default()).unwrap();
        let e = episodes
            .iter()
            .find(|e| {
                let c = parse_instruction(&e.instruction);
                c.bearing_deg.is_some() && c.distance_m.is_some_and(|d| d > 120.0)
            })
            .expect("an instruction with a direction and a long distance");
        let c = parse_instruction(&e.instruction);
        let (bearing, distance) = (c.bearing_deg.unwrap(), c.distance_m.unwrap());
        let task = e.avdn.as_ref().unwrap();
        let r = run_baseline_episode(Baseline::Straight, e, |_| {}).unwrap();
        let start = r.path[0];
        let z0 = (task.start.side / 2.0).clamp(Z_RANGE.0, Z_RANGE.1);
        assert_eq!(
            (start.x, start.y, start.z),
            (task.start.x, task.start.y, z0)
        );
        if r.ended == "stop" {
            // ⌈d / 100⌉ moves, the last one short, then STOP.
            let n = (distance / MAX_HORIZONTAL_M).ceil() as usize;
            assert_eq!(r.path.len(), n + 1, "{:?}", r.path);
            let end = r.path.last().unwrap();
            let want = [
                start.x + distance * bearing.to_radians().sin(),
                start.y + distance * bearing.to_radians().cos(),
            ];
            assert!((end.x - want[0]).abs() < 1e-6 && (end.y - want[1]).abs() < 1e-6);
            let want_z = (z0 - MAX_VERTICAL_M * n as f64).max(Z_RANGE.0);
            assert!((end.z - want_z).abs() < 1e-9, "{} vs {want_z}", end.z);
            assert!(matches!(
                r.steps.last().unwrap().decision.action,
                Action::Stop { .. }
            ));
        } else {
            assert_eq!(r.ended, "refused", "{:?}", r.steps);
        }
        // Every move is along the bearing: at most 100 m, and 40 m down until the floor.
        for w in r.path.windows(2).filter(|w| w[0] != w[1]) {
            let (dx, dy) = (w[1].x - w[0].x, w[1].y - w[0].y);
            let h = dx.hypot(dy);
            assert!(h <= MAX_HORIZONTAL_M + 1e-9);
            if h > 1e-6 {
                let b = aeronav_world::geom::bearing_deg([0.0, 0.0], [dx, dy]);
                assert!(aeronav_world::geom::wrap_deg_signed(b - bearing).abs() < 1e-6);
            }
            let dz = w[1].z - w[0].z;
            assert!(dz == -MAX_VERTICAL_M || w[1].z == Z_RANGE.0, "{dz}");
        }
        assert_eq!(r.questions, 0);
        assert!(matches!(r.scores, Scores::Avdn(_)));
    }

    #[test]
    fn straight_along_a_hand_made_course_reaches_the_goal() {
        // Episodes whose start is turned about the goal onto the nearest of the eight compass
        // bearings and whose instruction states that course exactly: the straight baseline must
        // end right over the goal.
        let episodes = generate_split(Split::ValUnseen, 40, &SplitOptions::default()).unwrap();
        let mut reached = 0;
        for e in &episodes {
            let mut e = e.clone();
            let goal = e.goal_xy();
            let task = e.avdn.as_mut().unwrap();
            let truth = aeronav_world::geom::bearing_deg(task.start.centre(), goal);
            let d = aeronav_world::geom::dist(task.start.centre(), goal);
            let (name, b) = CARDINALS
                .iter()
                .min_by(|x, y| {
                    let off = |c: f64| aeronav_world::geom::wrap_deg_signed(truth - c).abs();
                    off(x.1).total_cmp(&off(y.1))
                })
                .unwrap();
            let r = b.to_radians();
            task.start.x = goal[0] - d * r.sin();
            task.start.y = goal[1] - d * r.cos();
            e.instruction = format!("Fly {d:.4} meters {name}.");
            let result = run_baseline_episode(Baseline::Straight, &e, |_| {}).unwrap();
            if result.ended != "stop" {
                continue; // the turned start or its path left the map
            }
            let Scores::Avdn(s) = &result.scores else {
                panic!("AVDN scores")
            };
            assert!(
                s.final_distance < 0.01,
                "{}: {}",
                e.instruction,
                s.final_distance
            );
            reached += 1;
        }
        assert!(reached > 10, "{reached}");
    }

    #[test]
    fn straight_without_a_direction_flies_the_start_heading() {
        let episodes = generate_split(Split::ValUnseen, 10, &SplitOptions::default()).unwrap();
        let mut e = episodes[0].clone();
        e.instruction = "Fly 30.5 meters on your way.".into();
        let task = e.avdn.clone().unwrap();
        let r = run_baseline_episode(Baseline::Straight, &e, |_| {}).unwrap();
        assert_eq!(r.ended, "stop");
        assert_eq!(r.path.len(), 2);
        let h = task.start.heading.to_radians();
        let end = r.path[1];
        assert!((end.x - (task.start.x + 30.5 * h.sin())).abs() < 1e-9);
        assert!((end.y - (task.start.y + 30.5 * h.cos())).abs() < 1e-9);
    }

    #[test]
    fn random_is_reproducible_bounded_and_stops_at_the_stated_rate() {
        let episodes = generate_split(Split::ValUnseen, 20, &SplitOptions::default()).unwrap();
        let e = &episodes[0];
        let a = run_baseline_episode(Baseline::Random { seed: 3 }, e, |_| {}).unwrap();
        let b = run_baseline_episode(Baseline::Random { seed: 3 }, e, |_| {}).unwrap();
        assert_eq!(a.path, b.path);
        let mut stops = 0usize;
        let mut decisions = 0usize;
        let mut differs = false;
        for seed in 0..60 {
            for e in &episodes {
                let r = run_baseline_episode(Baseline::Random { seed }, e, |_| {}).unwrap();
                differs |= r.path != a.path;
                for s in &r.steps {
                    decisions += 1;
                    match &s.decision.action {
                        Action::Stop { .. } => stops += 1,
                        Action::Move { target } => {
                            let h = (target.x - s.pose.x).hypot(target.y - s.pose.y);
                            assert!(h <= MAX_HORIZONTAL_M + 1e-9);
                            assert!((target.z - s.pose.z).abs() <= MAX_VERTICAL_M + 1e-9);
                            assert!(target.z >= Z_RANGE.0 && target.z <= Z_RANGE.1);
                        }
                        Action::Ask { .. } => panic!("a baseline asked"),
                    }
                }
                let max = e.avdn.as_ref().unwrap().max_steps;
                assert!(r.path.len() <= max + 1);
            }
        }
        assert!(differs);
        // Binomial(n, 1/15): the share lies within 4 standard deviations.
        let p = RANDOM_STOP_PROBABILITY;
        let n = decisions as f64;
        let sd = (p * (1.0 - p) / n).sqrt();
        let share = stops as f64 / n;
        assert!((share - p).abs() < 4.0 * sd, "{stops}/{decisions}");
    }
}
