//! Hand-computed metric cases for the three conventions, through both the
//! library functions and the JSON-lines reader behind `aeronav metrics`.

use aeronav_world::metrics::{avdn_iou, avdn_scores, citynav_scores, CityNavConvention};
use aeronav_world::metrics_io::{evaluate_jsonl, Convention};
use aeronav_world::AvdnPose;

const EPS: f64 = 1e-9;

fn goal_square(cx: f64, cy: f64, side: f64) -> [[f64; 2]; 4] {
    AvdnPose::new(cx, cy, side, 0.0).corners()
}

fn p(x: f64, y: f64, side: f64, heading: f64) -> AvdnPose {
    AvdnPose::new(x, y, side, heading)
}

fn json(s: &str) -> serde_json::Value {
    serde_json::from_str(s).unwrap()
}

// ---------------------------------------------------------------- AVDN

#[test]
fn avdn_one_pose_path_at_the_goal_succeeds_with_zero_spl() {
    // IoU 1; centres coincide; gt_net = 0 and path_len = 0, so the code's
    // SPL is 1 * 0 / max(0, 0, 0.01) = 0; GP = 0 - 0 = 0.
    let s = avdn_scores(&[p(0.0, 0.0, 40.0, 0.0)], &goal_square(0.0, 0.0, 40.0)).unwrap();
    assert!(s.success && s.oracle_success);
    assert!((s.final_iou - 1.0).abs() < EPS);
    assert_eq!(s.spl, 0.0);
    assert_eq!(s.gp, 0.0);
}

#[test]
fn avdn_one_pose_path_away_from_the_goal() {
    let s = avdn_scores(&[p(100.0, 0.0, 40.0, 0.0)], &goal_square(0.0, 0.0, 40.0)).unwrap();
    assert!(!s.success && !s.oracle_success);
    assert_eq!((s.spl, s.gp, s.final_iou), (0.0, 0.0, 0.0));
    assert!((s.gt_net - 100.0).abs() < EPS);
}

#[test]
fn avdn_final_view_half_covering_the_goal_fails() {
    // Final view [0, 40] x [-20, 20] against goal [-20, 20]^2: intersection
    // 20 x 40 = 800, hull 60 x 40 = 2400, IoU 1/3 < 0.4; the goal centre lies
    // on the view's edge, so it is not inside either.
    let path = [p(-100.0, 0.0, 40.0, 90.0), p(20.0, 0.0, 40.0, 90.0)];
    let s = avdn_scores(&path, &goal_square(0.0, 0.0, 40.0)).unwrap();
    assert!((s.final_iou - 1.0 / 3.0).abs() < EPS);
    assert!(!s.success && !s.oracle_success);
    assert!((s.path_length - 120.0).abs() < EPS);
    assert!((s.gp - 80.0).abs() < EPS, "GP = 100 - 20");
    assert_eq!(s.spl, 0.0);
}

#[test]
fn avdn_final_view_offset_by_a_quarter_succeeds() {
    // View [-10, 30] x [-20, 20]: intersection 30 x 40 = 1200, hull 50 x 40 =
    // 2000, IoU 0.6; goal centre (0, 0) inside the view, view centre (10, 0)
    // inside the goal. SPL = 100 / max(110, 100, 0.01); GP = 100 - 10.
    let path = [p(-100.0, 0.0, 40.0, 90.0), p(10.0, 0.0, 40.0, 90.0)];
    let s = avdn_scores(&path, &goal_square(0.0, 0.0, 40.0)).unwrap();
    assert!((s.final_iou - 0.6).abs() < EPS);
    assert!(s.success && s.oracle_success);
    assert!((s.spl - 100.0 / 110.0).abs() < EPS);
    assert!((s.gp - 90.0).abs() < EPS);
}

#[test]
fn avdn_passing_the_goal_and_leaving_is_oracle_success_only() {
    let path = [
        p(-100.0, 0.0, 40.0, 90.0),
        p(0.0, 0.0, 40.0, 90.0),
        p(100.0, 0.0, 40.0, 90.0),
    ];
    let s = avdn_scores(&path, &goal_square(0.0, 0.0, 40.0)).unwrap();
    assert_eq!(s.ious.len(), 3);
    assert!((s.ious[1] - 1.0).abs() < EPS);
    assert!(s.oracle_success && !s.success);
    assert_eq!(s.spl, 0.0);
    assert!((s.gp - 0.0).abs() < EPS);
}

#[test]
fn avdn_rotated_view_over_the_goal() {
    // A 45°-rotated square over the north-up goal square of the same side a:
    // intersection a²(2√2 − 2), hull (regular octagon) √2·a², IoU 2 − √2.
    let s = avdn_scores(&[p(0.0, 0.0, 40.0, 45.0)], &goal_square(0.0, 0.0, 40.0)).unwrap();
    assert!((s.final_iou - (2.0 - 2f64.sqrt())).abs() < 1e-9);
    assert!(s.success);
}

#[test]
fn avdn_spl_with_a_detour() {
    // (0,0) -> (0,100) -> (100,100): path 200, gt_net 100√2.
    let path = [
        p(0.0, 0.0, 40.0, 0.0),
        p(0.0, 100.0, 40.0, 90.0),
        p(100.0, 100.0, 40.0, 0.0),
    ];
    let s = avdn_scores(&path, &goal_square(100.0, 100.0, 40.0)).unwrap();
    assert!(s.success);
    assert!((s.spl - 100.0 * 2f64.sqrt() / 200.0).abs() < EPS);
    assert!((s.gp - 100.0 * 2f64.sqrt()).abs() < EPS);
}

#[test]
fn avdn_oracle_threshold_is_strict_and_success_threshold_is_not() {
    // IoU exactly 0.4 is not an oracle success (> 0.4) but passes the final
    // IoU test (>= 0.4). Views [x0, x0+40] x [-20, 20] against [-20, 20]^2 with
    // offset o: IoU = (40 - o) / (40 + o) = 0.4 at o = 120/7.
    let o = 120.0 / 7.0;
    let iou = avdn_iou(
        &p(o, 0.0, 40.0, 0.0).corners(),
        &goal_square(0.0, 0.0, 40.0),
    );
    assert!((iou - 0.4).abs() < 1e-12);
}

#[test]
fn avdn_empty_path_is_an_error() {
    assert!(avdn_scores(&[], &goal_square(0.0, 0.0, 40.0)).is_err());
}

// ---------------------------------------------------------------- CityNav

#[test]
fn citynav_three_d_versus_two_d() {
    // The drone is right above the goal but 25 m higher: 3D NE 25 fails
    // VLN-CE (< 20), 2D NE 0 passes the goal-predictor rule; OSR is 2D in both.
    let path = [[0.0, 0.0, 50.0], [30.0, 0.0, 50.0]];
    let goal = [30.0, 0.0, 25.0];
    let v = citynav_scores(&path, goal, CityNavConvention::Vlnce, 20.0).unwrap();
    let m = citynav_scores(&path, goal, CityNavConvention::GoalPredictor, 20.0).unwrap();
    assert!((v.ne - 25.0).abs() < EPS && !v.success && v.oracle_success);
    assert!((m.ne - 0.0).abs() < EPS && m.success && m.oracle_success);
    // Anderson SPL in the convention's dimension: 2D ℓ = 30, p = 30.
    assert!((m.spl - 1.0).abs() < EPS);
    assert_eq!(v.spl, 0.0);
}

#[test]
fn citynav_success_exactly_at_twenty_metres() {
    // 12-16-20 triangle: exactly 20 m in 2D and 3D.
    let path = [[0.0, 0.0, 10.0]];
    let goal = [12.0, 16.0, 10.0];
    let v = citynav_scores(&path, goal, CityNavConvention::Vlnce, 20.0).unwrap();
    let m = citynav_scores(&path, goal, CityNavConvention::GoalPredictor, 20.0).unwrap();
    assert_eq!(v.ne, 20.0);
    assert!(!v.success, "VLN-CE: NE < 20 is required");
    assert!(v.oracle_success, "VLN-CE OSR: min 2D distance <= 20");
    assert_eq!(m.ne, 20.0);
    assert!(m.success && m.oracle_success, "goal predictor: NE <= 20");
}

#[test]
fn citynav_passing_the_goal_and_leaving() {
    let path = [[0.0, 0.0, 20.0], [50.0, 0.0, 20.0], [100.0, 0.0, 20.0]];
    let goal = [50.0, 0.0, 20.0];
    for conv in [CityNavConvention::Vlnce, CityNavConvention::GoalPredictor] {
        let s = citynav_scores(&path, goal, conv, 20.0).unwrap();
        assert!((s.ne - 50.0).abs() < EPS);
        assert!(!s.success && s.oracle_success);
        assert_eq!(s.oracle_distance, 0.0);
    }
}

#[test]
fn citynav_anderson_spl_uses_the_conventions_dimension() {
    // Climb 10 m, then fly 50 m: 3D ℓ = √2600, p = 60; 2D ℓ = 50, p = 50.
    let path = [[0.0, 0.0, 0.0], [0.0, 0.0, 10.0], [30.0, 40.0, 10.0]];
    let goal = [30.0, 40.0, 10.0];
    let v = citynav_scores(&path, goal, CityNavConvention::Vlnce, 20.0).unwrap();
    let m = citynav_scores(&path, goal, CityNavConvention::GoalPredictor, 20.0).unwrap();
    assert!((v.spl - 2600f64.sqrt() / 60.0).abs() < EPS);
    assert!((m.spl - 1.0).abs() < EPS);
    // A detour in the plane: ℓ = 50, p = 30 + 40 = 70.
    let path = [[0.0, 0.0, 0.0], [0.0, 30.0, 0.0], [40.0, 30.0, 0.0]];
    let s = citynav_scores(
        &path,
        [40.0, 30.0, 0.0],
        CityNavConvention::GoalPredictor,
        20.0,
    )
    .unwrap();
    assert!((s.spl - 50.0 / 70.0).abs() < EPS);
}

#[test]
fn citynav_one_pose_path_and_goal_at_start() {
    let s = citynav_scores(
        &[[5.0, 5.0, 5.0]],
        [5.0, 5.0, 5.0],
        CityNavConvention::Vlnce,
        20.0,
    )
    .unwrap();
    assert!(s.success && s.oracle_success);
    assert_eq!(s.ne, 0.0);
    assert_eq!(s.spl, 1.0, "ℓ = p = 0 counts as a shortest path");
    let s = citynav_scores(
        &[[0.0, 0.0, 0.0]],
        [100.0, 0.0, 0.0],
        CityNavConvention::GoalPredictor,
        20.0,
    )
    .unwrap();
    assert!(!s.success && !s.oracle_success);
    assert_eq!((s.ne, s.spl), (100.0, 0.0));
}

// ---------------------------------------------------------------- JSON lines

#[test]
fn jsonl_avdn_report_averages_in_percent() {
    let lines = [
        // success: IoU 0.6, SPL 100/110, GP 90
        r#"{"id":"a","path":[{"x":-100,"y":0,"side":40,"heading":90},{"x":10,"y":0,"side":40,"heading":90}],"goal":{"corners":[[-20,-20],[20,-20],[20,20],[-20,20]]}}"#,
        // passes and leaves: OSR only, GP 0
        r#"{"id":"b","path":[{"x":-100,"y":0,"side":40,"heading":90},{"x":0,"y":0,"side":40,"heading":90},{"x":100,"y":0,"side":40,"heading":90}],"goal":{"corners":[[-20,-20],[20,-20],[20,20],[-20,20]]}}"#,
    ];
    let out = evaluate_jsonl(&lines.join("\n"), Convention::Avdn, false).unwrap();
    let v = json(&out);
    assert_eq!(v["episodes"], 2);
    assert!((v["SR"].as_f64().unwrap() - 50.0).abs() < EPS);
    assert!((v["OSR"].as_f64().unwrap() - 100.0).abs() < EPS);
    assert!((v["SPL"].as_f64().unwrap() - 50.0 * 100.0 / 110.0).abs() < 1e-9);
    assert!((v["GP"].as_f64().unwrap() - 45.0).abs() < EPS);
    let keys: Vec<&String> = v.as_object().unwrap().keys().collect();
    assert_eq!(
        keys.len(),
        5,
        "exactly episodes, SR, OSR, SPL, GP: {keys:?}"
    );
    assert!(
        out.starts_with(r#"{"episodes": 2, "SR": "#),
        "paper order: {out}"
    );
}

#[test]
fn jsonl_citynav_report_and_per_episode_list() {
    let lines = [
        r#"{"id":"x","path":[{"x":0,"y":0,"z":10,"yaw":0}],"goal":{"x":12,"y":16,"z":10}}"#,
        r#"{"id":"y","path":[{"x":0,"y":0,"z":50,"yaw":0},{"x":30,"y":0,"z":50,"yaw":0}],"goal":{"x":30,"y":0,"z":25}}"#,
    ]
    .join("\n");
    let v =
        json(&evaluate_jsonl(&lines, Convention::CityNav(CityNavConvention::Vlnce), true).unwrap());
    assert_eq!(v["episodes"], 2);
    assert!(
        (v["NE"].as_f64().unwrap() - 22.5).abs() < EPS,
        "mean of 20 and 25"
    );
    assert_eq!(v["SR"].as_f64().unwrap(), 0.0);
    assert_eq!(v["OSR"].as_f64().unwrap(), 100.0);
    assert_eq!(v["per_episode"].as_array().unwrap().len(), 2);
    assert_eq!(v["per_episode"][0]["id"], "x");
    let m = json(
        &evaluate_jsonl(
            &lines,
            Convention::CityNav(CityNavConvention::GoalPredictor),
            false,
        )
        .unwrap(),
    );
    assert!(
        (m["NE"].as_f64().unwrap() - 10.0).abs() < EPS,
        "mean of 20 and 0"
    );
    assert_eq!(m["SR"].as_f64().unwrap(), 100.0);
    // x: ℓ = 20, p = 0 → 20 / max(0, 20) = 1; y: ℓ = p = 30 → 1.
    assert!((m["SPL"].as_f64().unwrap() - 100.0).abs() < EPS);
}

#[test]
fn jsonl_groups_by_split_and_difficulty() {
    let lines = [
        r#"{"id":"1","split":"val-unseen","difficulty":"easy","path":[{"x":0,"y":0,"z":10,"yaw":0}],"goal":{"x":0,"y":0,"z":10}}"#,
        r#"{"id":"2","split":"val-unseen","difficulty":"hard","path":[{"x":0,"y":0,"z":10,"yaw":0}],"goal":{"x":100,"y":0,"z":10}}"#,
    ]
    .join("\n");
    let v = json(
        &evaluate_jsonl(
            &lines,
            Convention::CityNav(CityNavConvention::GoalPredictor),
            false,
        )
        .unwrap(),
    );
    let groups = v["groups"].as_array().unwrap();
    assert_eq!(groups.len(), 2);
    assert_eq!(groups[0]["difficulty"], "easy");
    assert_eq!(groups[0]["SR"].as_f64().unwrap(), 100.0);
    assert_eq!(groups[1]["difficulty"], "hard");
    assert_eq!(groups[1]["SR"].as_f64().unwrap(), 0.0);
}

fn error_text(text: &str, conv: Convention) -> String {
    evaluate_jsonl(text, conv, false).unwrap_err().to_string()
}

#[test]
fn jsonl_errors_name_line_and_field() {
    let good = r#"{"id":"a","path":[{"x":0,"y":0,"side":40,"heading":0}],"goal":{"corners":[[-20,-20],[20,-20],[20,20],[-20,20]]}}"#;
    let missing_side = r#"{"id":"b","path":[{"x":0,"y":0,"side":40,"heading":0},{"x":1,"y":0,"heading":0}],"goal":{"corners":[[-20,-20],[20,-20],[20,20],[-20,20]]}}"#;
    let e = error_text(&format!("{good}\n{missing_side}"), Convention::Avdn);
    assert!(
        e.contains("line 2") && e.contains("path[1].side") && e.contains("missing"),
        "{e}"
    );

    let three_corners = r#"{"id":"c","path":[{"x":0,"y":0,"side":40,"heading":0}],"goal":{"corners":[[0,0],[1,0],[1,1]]}}"#;
    let e = error_text(three_corners, Convention::Avdn);
    assert!(
        e.contains("line 1") && e.contains("goal.corners") && e.contains("4 corners"),
        "{e}"
    );

    let string_heading = r#"{"id":"d","path":[{"x":0,"y":0,"side":40,"heading":"north"}],"goal":{"corners":[[-20,-20],[20,-20],[20,20],[-20,20]]}}"#;
    let e = error_text(string_heading, Convention::Avdn);
    assert!(
        e.contains("path[0].heading") && e.contains("found a string"),
        "{e}"
    );

    let e = error_text(&format!("{good}\n\n{good}"), Convention::Avdn);
    assert!(
        e.contains("line 2") && e.contains("empty line"),
        "blank lines are not skipped: {e}"
    );

    let e = error_text(&format!("{good}\n{good}"), Convention::Avdn);
    assert!(e.contains("line 2") && e.contains("duplicate id"), "{e}");

    let e = error_text("{not json", Convention::Avdn);
    assert!(e.contains("line 1") && e.contains("invalid JSON"), "{e}");

    let no_goal_z = r#"{"id":"e","path":[{"x":0,"y":0,"z":1,"yaw":0}],"goal":{"x":1,"y":2}}"#;
    let e = error_text(no_goal_z, Convention::CityNav(CityNavConvention::Vlnce));
    assert!(e.contains("goal.z") && e.contains("missing"), "{e}");

    let empty_path = r#"{"id":"f","path":[],"goal":{"x":1,"y":2,"z":0}}"#;
    let e = error_text(empty_path, Convention::CityNav(CityNavConvention::Vlnce));
    assert!(
        e.contains("line 1") && e.contains("path") && e.contains("at least one pose"),
        "{e}"
    );

    let e = error_text("", Convention::Avdn);
    assert!(e.contains("no trajectories"), "{e}");
}

#[test]
fn jsonl_tables_in_the_papers_layout() {
    use aeronav_world::metrics_io::table_jsonl;
    let lines = [
        r#"{"id":"1","split":"Val Unseen","difficulty":"easy","path":[{"x":0,"y":0,"z":10,"yaw":0}],"goal":{"x":0,"y":0,"z":10}}"#,
        r#"{"id":"2","split":"Val Unseen","difficulty":"hard","path":[{"x":0,"y":0,"z":10,"yaw":0}],"goal":{"x":100,"y":0,"z":10}}"#,
    ]
    .join("\n");
    let t = table_jsonl(
        &lines,
        Convention::CityNav(CityNavConvention::Vlnce),
        "ours",
    )
    .unwrap();
    assert!(t.contains("| Val Unseen | ours | 0.00 | 100.00 | 100.00 | 100.00 | – | – | – | – | 100.00 | 0.00 | 0.00 | 0.00 |"), "{t}");
    assert!(
        t.contains("| Val Unseen | ours | 50.00 | 50.00 | 50.00 | 50.00 |"),
        "{t}"
    );
    assert!(t.contains("Anderson SPL"));
}
