//! The commander of online dialogue (UNOD protocol): the drone starts with
//! one instruction and may ask a question at any step; the commander answers.
//!
//! [`OracleCommander`] answers from ground truth at any position, on or off
//! the teacher path: relative direction in clock and compass terms, distance,
//! landmark references and references to things the drone passed earlier,
//! with seeded, varied phrasing. [`HumanCommander`] asks a person on a
//! terminal; [`NoCommander`] never answers. The exchange is kept as a
//! [`Dialogue`] and rendered in AVDN's `[QUE]` / `[INS]` form.
//!
//! Usage at a step (the context borrows the dialogue, so record afterwards):
//! ```ignore
//! let answer = commander.answer(&question, &CommanderContext::new(Some(&layout), &episode, pose, history, step, &dialogue));
//! dialogue.record(step, &question, &answer);
//! ```

use std::io::{BufRead, Write};

use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use serde::{Deserialize, Serialize};

use crate::episode::Episode;
use crate::geom::{self, Point};
use crate::language::{self, capitalise, count_word, Detail};
use crate::layout::{CityLayout, LandmarkCategory, ObjectCategory};
use crate::metrics::{avdn_iou, AVDN_IOU_THRESHOLD};
use crate::noise::derive_seed;
use crate::pose::{AvdnPose, CityNavPose};

/// One question and its answer.
#[derive(Clone, Debug, PartialEq, Eq, Serialize, Deserialize)]
pub struct DialogueRound {
    /// Step at which the question was asked.
    pub step: usize,
    pub question: String,
    pub answer: String,
}

/// The dialogue of an episode: the initial instruction and the rounds since.
#[derive(Clone, Debug, PartialEq, Eq, Default, Serialize, Deserialize)]
pub struct Dialogue {
    pub initial: String,
    pub rounds: Vec<DialogueRound>,
}

impl Dialogue {
    pub fn new(initial: impl Into<String>) -> Self {
        Dialogue {
            initial: initial.into(),
            rounds: Vec::new(),
        }
    }

    pub fn record(&mut self, step: usize, question: &str, answer: &str) {
        self.rounds.push(DialogueRound {
            step,
            question: question.trim().to_string(),
            answer: answer.trim().to_string(),
        });
    }

    /// Number of questions asked (what the results count).
    pub fn questions(&self) -> usize {
        self.rounds.len()
    }

    /// AVDN's tagged form: `[INS] initial [QUE] q1 [INS] a1 ...`.
    pub fn to_avdn_string(&self) -> String {
        let mut s = format!("[INS] {}", self.initial.trim());
        for r in &self.rounds {
            s.push_str(&format!(" [QUE] {} [INS] {}", r.question, r.answer));
        }
        s
    }

    /// Parses the tagged form back (steps are unknown and set to 0). Text
    /// before the first tag counts as the initial instruction.
    pub fn from_avdn_string(s: &str) -> Dialogue {
        let mut initial = String::new();
        let mut rounds = Vec::new();
        let mut pending_question: Option<String> = None;
        let mut rest = s.trim();
        let mut current_tag = "[INS]";
        if let Some(stripped) = rest.strip_prefix("[INS]") {
            rest = stripped;
        } else if let Some(stripped) = rest.strip_prefix("[QUE]") {
            rest = stripped;
            current_tag = "[QUE]";
        }
        loop {
            let next = [rest.find("[QUE]"), rest.find("[INS]")]
                .into_iter()
                .flatten()
                .min();
            let (chunk, after) = match next {
                Some(i) => (&rest[..i], Some(&rest[i..])),
                None => (rest, None),
            };
            let text = chunk.trim().to_string();
            match current_tag {
                "[QUE]" => pending_question = Some(text),
                _ => match pending_question.take() {
                    Some(q) => rounds.push(DialogueRound {
                        step: 0,
                        question: q,
                        answer: text,
                    }),
                    None if rounds.is_empty() && initial.is_empty() => initial = text,
                    None => rounds.push(DialogueRound {
                        step: 0,
                        question: String::new(),
                        answer: text,
                    }),
                },
            }
            match after {
                Some(a) => {
                    current_tag = &a[..5];
                    rest = &a[5..];
                }
                None => break,
            }
        }
        if let Some(q) = pending_question {
            rounds.push(DialogueRound {
                step: 0,
                question: q,
                answer: String::new(),
            });
        }
        Dialogue { initial, rounds }
    }
}

/// What a commander knows when it is asked.
#[derive(Clone, Debug)]
pub struct CommanderContext<'a> {
    /// The procedural world's layout; `None` for imported episodes (answers
    /// then use geometry only).
    pub layout: Option<&'a CityLayout>,
    pub episode: &'a Episode,
    /// The drone's current view.
    pub pose: AvdnPose,
    /// Earlier views, oldest first, not including the current one.
    pub history: Vec<AvdnPose>,
    pub step: usize,
    pub dialogue: &'a Dialogue,
}

impl<'a> CommanderContext<'a> {
    pub fn new(
        layout: Option<&'a CityLayout>,
        episode: &'a Episode,
        pose: AvdnPose,
        history: &[AvdnPose],
        step: usize,
        dialogue: &'a Dialogue,
    ) -> Self {
        CommanderContext {
            layout,
            episode,
            pose,
            history: history.to_vec(),
            step,
            dialogue,
        }
    }

    /// A context for CityNav poses (views of side 2 × (z − ground)).
    pub fn from_citynav(
        layout: Option<&'a CityLayout>,
        episode: &'a Episode,
        pose: &CityNavPose,
        history: &[CityNavPose],
        step: usize,
        dialogue: &'a Dialogue,
    ) -> Self {
        let ground = episode
            .citynav
            .as_ref()
            .map(|c| c.ground_level)
            .or(layout.map(|l| l.config.ground_level))
            .unwrap_or(0.0);
        CommanderContext {
            layout,
            episode,
            pose: pose.to_avdn(ground),
            history: history.iter().map(|p| p.to_avdn(ground)).collect(),
            step,
            dialogue,
        }
    }
}

/// Answers the navigator's questions.
pub trait Commander {
    fn answer(&mut self, question: &str, ctx: &CommanderContext) -> String;
}

/// A commander that never answers (the navigator keeps only the initial instruction).
#[derive(Clone, Copy, Debug, Default)]
pub struct NoCommander;

impl Commander for NoCommander {
    fn answer(&mut self, _question: &str, _ctx: &CommanderContext) -> String {
        String::new()
    }
}

/// A person answering on a terminal (or any reader/writer pair).
pub struct HumanCommander<R: BufRead, W: Write> {
    input: R,
    output: W,
}

impl<R: BufRead, W: Write> HumanCommander<R, W> {
    pub fn new(input: R, output: W) -> Self {
        HumanCommander { input, output }
    }
}

impl HumanCommander<std::io::StdinLock<'static>, std::io::Stderr> {
    /// Reads answers from standard input, prompts on standard error.
    pub fn stdio() -> Self {
        HumanCommander::new(std::io::stdin().lock(), std::io::stderr())
    }
}

impl<R: BufRead, W: Write> Commander for HumanCommander<R, W> {
    fn answer(&mut self, question: &str, ctx: &CommanderContext) -> String {
        let p = ctx.pose;
        // A prompt the person can act on; write errors only lose the prompt.
        let _ = writeln!(
            self.output,
            "[step {}] drone at ({:.0}, {:.0}) facing {:.0}° ({}), view {:.0} m; goal: {}",
            ctx.step,
            p.x,
            p.y,
            p.heading,
            language::cardinal(p.heading),
            p.side,
            ctx.episode.target.description
        );
        let _ = write!(self.output, "[QUE] {question}\n[INS] > ");
        let _ = self.output.flush();
        let mut line = String::new();
        match self.input.read_line(&mut line) {
            Ok(_) => line.trim().to_string(),
            Err(_) => String::new(),
        }
    }
}

/// Something the drone flew over earlier that an answer can point back to.
#[derive(Clone, Debug, PartialEq)]
pub struct PassedReference {
    /// How many steps ago (1 = the previous step).
    pub steps_ago: usize,
    /// How the commander names it ("St. Mary's Church", "the blue-roofed L-shaped building").
    pub name: String,
    pub position: Point,
    /// Distance from it to the goal.
    pub distance_to_goal: f64,
    /// It is the target itself (the drone flew over the goal and went on).
    pub is_target: bool,
}

/// The ground truth behind an oracle answer.
#[derive(Clone, Debug, PartialEq)]
pub struct OracleFacts {
    /// Goal centre.
    pub goal: Point,
    /// 2D distance from the view centre to the goal centre.
    pub distance: f64,
    /// Compass bearing to the goal.
    pub bearing: f64,
    /// Bearing relative to the heading, in (−180, 180], clockwise positive.
    pub relative: f64,
    pub clock: u32,
    pub cardinal: &'static str,
    /// The goal centre is inside the current view.
    pub in_view: bool,
    /// The current view would count as AVDN success.
    pub at_goal: bool,
    pub goal_side: f64,
    pub passed: Option<PassedReference>,
}

/// What a question asks for (keyword rules).
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Intent {
    Direction,
    Distance,
    Confirm,
    Describe,
    Altitude,
    General,
}

/// Classifies a question by keywords.
pub fn classify_question(q: &str) -> Intent {
    let q = q.to_lowercase();
    let has = |words: &[&str]| words.iter().any(|w| q.contains(w));
    if has(&[
        "is this",
        "is it this",
        "is that",
        "am i there",
        "am i at",
        "arrived",
        "this one",
        "here?",
        "correct",
        "right place",
        "there yet",
        "should i stop",
    ]) {
        Intent::Confirm
    } else if has(&["how far", "distance", "how many meters", "how long"]) {
        Intent::Distance
    } else if has(&[
        "look like",
        "describe",
        "what is the target",
        "what am i looking for",
        "which building",
        "what colour",
        "what color",
    ]) {
        Intent::Describe
    } else if has(&[
        "altitude", "lower", "higher", "height", "go down", "go up", "descend", "climb",
    ]) {
        Intent::Altitude
    } else if has(&[
        "which way",
        "where",
        "direction",
        "turn",
        "left or right",
        "which side",
        "heading",
    ]) {
        Intent::Direction
    } else {
        Intent::General
    }
}

/// Answers from ground truth (see module docs). Phrasing varies with a seeded stream.
#[derive(Clone, Debug)]
pub struct OracleCommander {
    rng: ChaCha8Rng,
    /// How far back "things you passed" may reach.
    pub max_steps_back: usize,
}

impl OracleCommander {
    pub fn new(seed: u64) -> Self {
        OracleCommander {
            rng: ChaCha8Rng::seed_from_u64(derive_seed("aeronav-oracle", &[seed])),
            max_steps_back: 5,
        }
    }

    /// An oracle whose phrasing depends only on the episode id and `seed`.
    pub fn for_episode(episode: &Episode, seed: u64) -> Self {
        let h = derive_seed(&episode.id, &[seed]);
        Self::new(h)
    }

    /// The ground truth an answer at `ctx` is built from.
    pub fn facts(ctx: &CommanderContext) -> OracleFacts {
        let goal = ctx.episode.goal_xy();
        let goal_side = ctx.episode.goal_side();
        let (bearing, relative, distance) =
            language::relative(ctx.pose.centre(), ctx.pose.heading, goal);
        let view = ctx.pose.corners();
        let goal_view = ctx
            .episode
            .avdn
            .as_ref()
            .map(|a| a.goal_corners)
            .unwrap_or_else(|| crate::episode::goal_view(goal, goal_side));
        let in_view = geom::convex_contains_strict(&view, goal);
        let at_goal = in_view
            && avdn_iou(&view, &goal_view) >= AVDN_IOU_THRESHOLD
            && geom::convex_contains_strict(&goal_view, ctx.pose.centre());
        OracleFacts {
            goal,
            distance,
            bearing,
            relative,
            clock: language::clock(relative),
            cardinal: language::cardinal(bearing),
            in_view,
            at_goal,
            goal_side,
            passed: Self::passed_reference(ctx, goal, 5),
        }
    }

    /// The thing seen in an earlier view (not in the current one) that lies
    /// nearest to the goal.
    fn passed_reference(
        ctx: &CommanderContext,
        goal: Point,
        max_back: usize,
    ) -> Option<PassedReference> {
        let layout = ctx.layout?;
        let now = ctx.pose.corners();
        let mut best: Option<PassedReference> = None;
        let n = ctx.history.len();
        for k in 1..=max_back.min(n) {
            let view = ctx.history[n - k].corners();
            let target_object = ctx.episode.target.object_id;
            let mut consider = |name: String, p: Point, is_target: bool| {
                if !geom::convex_contains_strict(&view, p) || geom::convex_contains_strict(&now, p)
                {
                    return;
                }
                let d = geom::dist(p, goal);
                if best.as_ref().is_none_or(|b| d < b.distance_to_goal) {
                    best = Some(PassedReference {
                        steps_ago: k,
                        name,
                        position: p,
                        distance_to_goal: d,
                        is_target,
                    });
                }
            };
            for l in &layout.landmarks {
                if !matches!(l.category, LandmarkCategory::Road | LandmarkCategory::Water) {
                    let is_target = target_object.is_some() && l.object_id == target_object;
                    consider(l.name.clone(), l.centroid, is_target);
                }
            }
            for o in &layout.objects {
                let is_target = Some(o.id) == target_object;
                let distinctive = o.category.has_roof()
                    && o.landmark_id.is_none()
                    && o.category != ObjectCategory::House
                    && geom::area(&o.polygon) > 300.0;
                if distinctive || (is_target && o.landmark_id.is_none()) {
                    let detail = Detail {
                        shape: true,
                        size: false,
                    };
                    let desc = language::describe_object(o, detail);
                    consider(format!("the {desc}"), o.centroid, is_target);
                }
            }
        }
        best
    }

    fn pick<'s>(&mut self, options: &[&'s str]) -> &'s str {
        options[self.rng.random_range(0..options.len())]
    }

    fn direction_sentence(&mut self, f: &OracleFacts) -> String {
        let turn = language::turn_phrase(f.relative);
        let c = f.clock;
        let card = f.cardinal;
        match self.rng.random_range(0..4) {
            0 => format!("It's at your {c} o'clock, to the {card}."),
            1 => format!(
                "{} — the destination is at your {c} o'clock, toward the {card}.",
                capitalise(turn)
            ),
            2 => format!("Head {card}; the goal is at your {c} o'clock."),
            _ => format!(
                "{}: it lies to the {card}, at {c} o'clock from where you face.",
                capitalise(turn)
            ),
        }
    }

    fn distance_sentence(&mut self, f: &OracleFacts) -> String {
        let d = language::distance_phrase(f.distance);
        match self.rng.random_range(0..3) {
            0 => format!("It is {d} away."),
            1 => format!("You have {d} to go."),
            _ => format!("The destination is {d} from you."),
        }
    }

    fn landmark_sentence(&mut self, ctx: &CommanderContext) -> String {
        let t = &ctx.episode.target.description;
        if t.is_empty() {
            return String::new();
        }
        let lead = self.pick(&["Look for", "You are looking for", "The target is", "Find"]);
        format!("{lead} {t}.")
    }

    fn passed_sentence(&mut self, f: &OracleFacts) -> Option<String> {
        let p = f.passed.as_ref()?;
        let ago = if p.steps_ago == 1 {
            self.pick(&["one step ago", "a moment ago", "on your last step"])
                .to_string()
        } else {
            format!("{} steps ago", count_word(p.steps_ago))
        };
        Some(if p.is_target {
            format!(
                "You flew right over it {ago} — it is {} you passed; go back.",
                p.name
            )
        } else if p.distance_to_goal < 25.0 {
            format!("It is right by {} you passed {ago}.", p.name)
        } else {
            let dir = language::cardinal(geom::bearing_deg(p.position, f.goal));
            format!(
                "It is {} {dir} of {} you passed {ago}.",
                language::distance_phrase(p.distance_to_goal),
                p.name
            )
        })
    }

    fn altitude_sentence(&mut self, ctx: &CommanderContext, f: &OracleFacts) -> String {
        let side = ctx.pose.side;
        if side > f.goal_side * 1.8 {
            self.pick(&[
                "Fly lower; the target is small from up there.",
                "Go down a bit so you can see it clearly.",
                "Descend — you are quite high for this target.",
            ])
            .to_string()
        } else if side < f.goal_side * 0.7 {
            self.pick(&[
                "Go a little higher so the whole target fits in your view.",
                "Climb a bit; you are too low to see all of it.",
            ])
            .to_string()
        } else {
            self.pick(&["Your altitude is fine.", "Stay at this height."])
                .to_string()
        }
    }

    fn compose(&mut self, question: &str, ctx: &CommanderContext) -> String {
        let f = Self::facts(ctx);
        if f.at_goal {
            return self
                .pick(&[
                    "Yes, that's it — you are right above the destination. You can stop here.",
                    "You've arrived: the target is right below you. Stop.",
                    "That's the one. Stop here.",
                ])
                .to_string();
        }
        let intent = classify_question(question);
        let mut parts: Vec<String> = Vec::new();
        match intent {
            Intent::Confirm => {
                if f.in_view {
                    parts.push(format!(
                        "Almost — it is in your view at {} o'clock, {} away.",
                        f.clock,
                        language::distance_phrase(f.distance)
                    ));
                    parts.push(self.altitude_sentence(ctx, &f));
                } else {
                    parts.push(
                        self.pick(&["No, not yet.", "Not this one.", "No, keep going."])
                            .to_string(),
                    );
                    parts.push(self.direction_sentence(&f));
                    parts.push(self.distance_sentence(&f));
                }
            }
            Intent::Distance => {
                parts.push(self.distance_sentence(&f));
                parts.push(self.direction_sentence(&f));
            }
            Intent::Direction => {
                parts.push(self.direction_sentence(&f));
                parts.push(self.distance_sentence(&f));
            }
            Intent::Describe => {
                parts.push(self.landmark_sentence(ctx));
                parts.push(self.direction_sentence(&f));
            }
            Intent::Altitude => {
                parts.push(self.altitude_sentence(ctx, &f));
                parts.push(self.direction_sentence(&f));
            }
            Intent::General => {
                parts.push(self.direction_sentence(&f));
                parts.push(self.distance_sentence(&f));
                parts.push(self.landmark_sentence(ctx));
            }
        }
        // Point back to something passed when the drone has moved away from
        // it, or now and then as extra help.
        if let Some(p) = &f.passed {
            let moved_away = p.distance_to_goal + 20.0 < f.distance;
            let extra_help = intent == Intent::General
                && p.distance_to_goal < 150.0
                && self.rng.random_bool(0.5);
            if moved_away || extra_help {
                if let Some(s) = self.passed_sentence(&f) {
                    parts.push(s);
                }
            }
        }
        parts.retain(|p| !p.is_empty());
        parts.join(" ")
    }
}

impl Commander for OracleCommander {
    fn answer(&mut self, question: &str, ctx: &CommanderContext) -> String {
        self.compose(question, ctx)
    }
}
