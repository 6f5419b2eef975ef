//! The oracle commander answers from ground truth anywhere, also off the teacher path.

use std::io::Cursor;

use aeronav_world::commander::{classify_question, Intent};
use aeronav_world::episode::{generate_split, Episode, Split, SplitOptions};
use aeronav_world::geom::{dist, point_segment_distance};
use aeronav_world::language::{cardinal, clock};
use aeronav_world::{
    AvdnPose, CityLayout, Commander, CommanderContext, Dialogue, HumanCommander, NoCommander,
    OracleCommander, WorldConfig,
};

fn episode_and_layout() -> (Episode, CityLayout) {
    let eps = generate_split(Split::ValUnseen, 8, &SplitOptions::default()).unwrap();
    let e = eps
        .into_iter()
        .find(|e| e.avdn.as_ref().unwrap().gt_path.len() >= 3)
        .unwrap();
    let layout = CityLayout::generate(e.world_seed().unwrap(), &WorldConfig::default()).unwrap();
    (e, layout)
}

/// Distance from a point to the ground-truth polyline.
fn off_path_distance(e: &Episode, p: [f64; 2]) -> f64 {
    let gt = &e.avdn.as_ref().unwrap().gt_path;
    gt.windows(2)
        .map(|w| point_segment_distance(p, w[0].centre(), w[1].centre()))
        .fold(f64::INFINITY, f64::min)
}

#[test]
fn oracle_answers_direction_and_distance_at_an_off_path_position() {
    let (e, layout) = episode_and_layout();
    let goal = e.goal_xy();
    // Of a few spots 150 m from the goal, take the one farthest from the teacher path.
    let candidates = [
        [120.0, -90.0],
        [-120.0, 90.0],
        [90.0, 120.0],
        [-90.0, -120.0],
    ];
    let offset = candidates
        .iter()
        .copied()
        .filter(|o| {
            layout
                .bounds
                .inset(60.0)
                .contains([goal[0] + o[0], goal[1] + o[1]])
        })
        .max_by(|a, b| {
            off_path_distance(&e, [goal[0] + a[0], goal[1] + a[1]])
                .total_cmp(&off_path_distance(&e, [goal[0] + b[0], goal[1] + b[1]]))
        })
        .unwrap();
    let pos = [goal[0] + offset[0], goal[1] + offset[1]];
    assert!(
        off_path_distance(&e, pos) > 20.0,
        "the position is off the teacher path"
    );
    let heading = 0.0;
    let pose = AvdnPose::new(pos[0], pos[1], 100.0, heading);
    let dialogue = Dialogue::new(e.instruction.clone());
    let ctx = CommanderContext::new(Some(&layout), &e, pose, &[], 3, &dialogue);

    // Hand-computed truth: the goal is at -offset from here, 150 m away.
    let facts = OracleCommander::facts(&ctx);
    let bearing = (-offset[0])
        .atan2(-offset[1])
        .to_degrees()
        .rem_euclid(360.0);
    assert!((facts.distance - 150.0).abs() < 1e-6);
    assert!((facts.bearing - bearing).abs() < 1e-6);
    assert_eq!(facts.cardinal, cardinal(bearing));
    assert_eq!(facts.clock, clock(bearing - heading));
    assert!(!facts.in_view && !facts.at_goal);

    let mut oracle = OracleCommander::for_episode(&e, 0);
    let answer = oracle.answer("Which way should I go?", &ctx);
    assert!(
        answer.contains(&format!("{} o'clock", facts.clock)),
        "{answer}"
    );
    assert!(answer.contains(facts.cardinal), "{answer}");
    assert!(answer.contains("about 150 meters"), "{answer}");
    let far = oracle.answer("How far is it?", &ctx);
    assert!(far.contains("about 150 meters"), "{far}");
    let describe = oracle.answer("What does the target look like?", &ctx);
    assert!(describe.contains(&e.target.description), "{describe}");
}

#[test]
fn oracle_confirms_arrival_and_refers_back_to_what_was_passed() {
    let (e, layout) = episode_and_layout();
    let avdn = e.avdn.as_ref().unwrap();
    let dialogue = Dialogue::new(e.instruction.clone());
    let mut oracle = OracleCommander::for_episode(&e, 7);
    // Over the goal view: "stop".
    let last = *avdn.gt_path.last().unwrap();
    let ctx = CommanderContext::new(
        Some(&layout),
        &e,
        last,
        &avdn.gt_path[..avdn.gt_path.len() - 1],
        5,
        &dialogue,
    );
    assert!(OracleCommander::facts(&ctx).at_goal);
    let a = oracle.answer("Is this the right place?", &ctx);
    assert!(a.to_lowercase().contains("stop"), "{a}");

    // The drone flew over the goal area and went on 250 m: the answer points
    // back to something it passed.
    let goal = e.goal_xy();
    let over = AvdnPose::new(goal[0], goal[1], 120.0, 90.0);
    let away_dir = if goal[0] < layout.bounds.centre()[0] {
        1.0
    } else {
        -1.0
    };
    let now = AvdnPose::new(goal[0] + away_dir * 250.0, goal[1], 120.0, 90.0);
    let ctx = CommanderContext::new(Some(&layout), &e, now, &[avdn.start, over], 6, &dialogue);
    let facts = OracleCommander::facts(&ctx);
    let passed = facts
        .passed
        .clone()
        .expect("something under the earlier view");
    assert_eq!(passed.steps_ago, 1);
    assert!(passed.distance_to_goal < 60.0 * 2f64.sqrt());
    assert!(dist(passed.position, goal) < 85.0);
    let a = oracle.answer("Where is it?", &ctx);
    assert!(a.contains("you passed"), "{a}");
    assert!(
        a.contains("one step ago") || a.contains("a moment ago") || a.contains("on your last step"),
        "{a}"
    );
    assert!(a.contains(&passed.name), "{a}");
    if passed.is_target {
        assert!(a.contains("go back"), "{a}");
    }
}

#[test]
fn phrasing_varies_but_is_reproducible() {
    let (e, layout) = episode_and_layout();
    let dialogue = Dialogue::new(e.instruction.clone());
    let pose = AvdnPose::new(e.goal_xy()[0] - 200.0, e.goal_xy()[1], 100.0, 0.0);
    let ctx = CommanderContext::new(Some(&layout), &e, pose, &[], 1, &dialogue);
    let run = |seed| {
        let mut o = OracleCommander::for_episode(&e, seed);
        (0..6)
            .map(|_| o.answer("Where should I go now?", &ctx))
            .collect::<Vec<_>>()
    };
    let a = run(1);
    assert_eq!(a, run(1));
    let mut distinct = a.clone();
    distinct.sort();
    distinct.dedup();
    assert!(distinct.len() >= 2, "{a:?}");
}

#[test]
fn dialogue_is_kept_in_avdn_form_and_counts_questions() {
    let mut d = Dialogue::new("fly to the red house");
    d.record(2, "is it north?", "yes, keep going north");
    d.record(5, "this one?", "no, the next one");
    assert_eq!(d.questions(), 2);
    let s = d.to_avdn_string();
    assert_eq!(s, "[INS] fly to the red house [QUE] is it north? [INS] yes, keep going north [QUE] this one? [INS] no, the next one");
    let back = Dialogue::from_avdn_string(&s);
    assert_eq!(back.initial, d.initial);
    assert_eq!(back.questions(), 2);
    assert_eq!(back.rounds[1].answer, "no, the next one");
}

#[test]
fn human_and_silent_commanders() {
    let (e, layout) = episode_and_layout();
    let dialogue = Dialogue::new(e.instruction.clone());
    let ctx = CommanderContext::new(
        Some(&layout),
        &e,
        e.avdn.as_ref().unwrap().start,
        &[],
        0,
        &dialogue,
    );
    let mut out = Vec::new();
    let mut human = HumanCommander::new(Cursor::new(b"turn left at the park\n".to_vec()), &mut out);
    assert_eq!(human.answer("which way?", &ctx), "turn left at the park");
    drop(human);
    let prompt = String::from_utf8(out).unwrap();
    assert!(prompt.contains("[QUE] which way?"), "{prompt}");
    assert_eq!(NoCommander.answer("which way?", &ctx), "");
}

#[test]
fn question_intents() {
    assert_eq!(
        classify_question("How far is the target?"),
        Intent::Distance
    );
    assert_eq!(classify_question("Is this the building?"), Intent::Confirm);
    assert_eq!(
        classify_question("Should I turn left or right?"),
        Intent::Direction
    );
    assert_eq!(
        classify_question("What does it look like?"),
        Intent::Describe
    );
    assert_eq!(classify_question("Should I go lower?"), Intent::Altitude);
    assert_eq!(classify_question("Help!"), Intent::General);
}
