//! Episode generation: splits, bins, teacher paths, file round trip.

use aeronav_world::actions::{avdn_step, citynav_step, CityNavAction};
use aeronav_world::episode::{
    generate_split, load_episodes, save_episodes, Difficulty, Split, SplitOptions,
};
use aeronav_world::geom::dist;
use aeronav_world::layout::ObjectCategory;
use aeronav_world::metrics::{avdn_scores, citynav_scores, CityNavConvention};
use aeronav_world::{CityLayout, WorldConfig};

#[test]
fn splits_use_their_worlds_and_balance_difficulty() {
    let opts = SplitOptions::default();
    for split in Split::ALL {
        let eps = generate_split(split, 30, &opts).unwrap();
        assert_eq!(eps.len(), 30);
        let seeds = split.world_seeds();
        for e in &eps {
            assert_eq!(e.split, split.name());
            assert!(seeds.contains(&e.world_seed().unwrap()));
            assert_eq!(
                e.difficulty,
                Some(Difficulty::from_distance(e.start_goal_distance_m))
            );
        }
        for d in Difficulty::ALL {
            assert!(
                eps.iter().filter(|e| e.difficulty == Some(d)).count() >= 8,
                "{split:?} {d:?}"
            );
        }
        let mut ids: Vec<&str> = eps.iter().map(|e| e.id.as_str()).collect();
        ids.sort();
        ids.dedup();
        assert_eq!(ids.len(), 30, "unique ids");
    }
    let train = generate_split(Split::Train, 5, &opts).unwrap();
    let seen = generate_split(Split::ValSeen, 5, &opts).unwrap();
    assert_eq!(
        train[0].world_seed(),
        seen[0].world_seed(),
        "val-seen reuses training worlds"
    );
    assert_ne!(
        train[0].instruction, seen[0].instruction,
        "with different episodes"
    );
}

#[test]
fn teacher_paths_reach_the_goal_under_each_benchmarks_rules() {
    let eps = generate_split(Split::TestUnseen, 24, &SplitOptions::default()).unwrap();
    for e in &eps {
        let avdn = e.avdn.as_ref().unwrap();
        // Replaying the AVDN ground truth: it starts at the start, every step
        // stays on the map, and it scores as a success.
        assert_eq!(avdn.gt_path[0], avdn.start);
        for w in avdn.gt_path.windows(2) {
            assert!(dist(w[0].centre(), w[1].centre()) <= w[0].side / 2.0 * 2f64.sqrt() + 1e-6);
        }
        let s = avdn_scores(&avdn.gt_path, &avdn.goal_corners).unwrap();
        assert!(
            s.success,
            "{}: gt path fails AVDN success (IoU {})",
            e.id, s.final_iou
        );
        let _ = avdn_step; // the path was produced with avdn_step (see episode.rs)
                           // CityNav teacher: replaying its actions reproduces its poses and it
                           // succeeds under both conventions.
        let cn = e.citynav.as_ref().unwrap();
        assert_eq!(*cn.teacher_actions.last().unwrap(), 0, "ends with STOP");
        assert!(cn.teacher_actions.len() <= 500);
        let mut pose = cn.start;
        for (k, &a) in cn.teacher_actions.iter().enumerate() {
            assert_eq!(pose, cn.teacher_path[k]);
            pose = citynav_step(&pose, CityNavAction::from_index(a).unwrap());
        }
        let xyz: Vec<[f64; 3]> = cn.teacher_path.iter().map(|p| p.xyz()).collect();
        for conv in [CityNavConvention::Vlnce, CityNavConvention::GoalPredictor] {
            let s = citynav_scores(&xyz, cn.goal, conv, 20.0).unwrap();
            assert!(
                s.success && s.ne < 5.0 + 1e-9,
                "{}: {conv:?} NE {}",
                e.id,
                s.ne
            );
        }
        // The landmark map region (410 m) holds both the start and the goal.
        let r = cn.map_region;
        for p in [cn.start.xy(), e.goal_xy()] {
            assert!(
                p[0] >= r.x_min
                    && p[0] <= r.x_min + 410.0
                    && p[1] <= r.y_max
                    && p[1] >= r.y_max - 410.0
            );
        }
    }
}

#[test]
fn instructions_refer_to_landmarks_and_target_attributes() {
    let eps = generate_split(Split::ValUnseen, 40, &SplitOptions::default()).unwrap();
    let layout =
        CityLayout::generate(eps[0].world_seed().unwrap(), &WorldConfig::default()).unwrap();
    let mut openings: Vec<String> = Vec::new();
    for e in eps.iter().filter(|e| e.world_seed() == Some(layout.seed)) {
        assert!(!e.landmark_ids.is_empty());
        for (id, name) in e.landmark_ids.iter().zip(&e.landmark_names) {
            assert_eq!(&layout.landmark(*id).unwrap().name, name);
        }
        assert!(
            e.instruction.contains(&e.landmark_names[0])
                || e.instruction.contains(&e.target.description)
        );
        let target = layout.object(e.target.object_id.unwrap()).unwrap();
        let attrs = e.target.attributes.as_ref().unwrap();
        assert_eq!(&target.attributes, attrs);
        // Pools, fountains and pitches are described by what they are, not by colour.
        let colourless = matches!(
            target.category,
            ObjectCategory::SwimmingPool | ObjectCategory::Fountain | ObjectCategory::SoccerField
        );
        let mentions_attribute = e
            .target
            .description
            .contains(&attrs.colour.replace(' ', "-"))
            || e.target.description.contains(&attrs.colour)
            || (colourless && e.target.description.contains(target.category.noun()))
            || target.landmark_id.is_some();
        assert!(mentions_attribute, "{}: {}", e.id, e.target.description);
        openings.push(
            e.instruction
                .split_whitespace()
                .take(2)
                .collect::<Vec<_>>()
                .join(" "),
        );
    }
    openings.sort();
    openings.dedup();
    assert!(openings.len() >= 4, "varied phrasing: {openings:?}");
}

#[test]
fn episode_file_round_trip() {
    let eps = generate_split(Split::Train, 6, &SplitOptions::default()).unwrap();
    let dir = tempfile::tempdir().unwrap();
    let path = dir.path().join("train.json");
    save_episodes(&path, &eps).unwrap();
    assert_eq!(load_episodes(&path).unwrap(), eps);
    std::fs::write(
        &path,
        r#"{"format":"something-else","version":1,"episodes":[]}"#,
    )
    .unwrap();
    let e = load_episodes(&path).unwrap_err().to_string();
    assert!(
        e.contains("train.json") && e.contains("aeronav-episodes"),
        "{e}"
    );
}

#[test]
fn episode_file_errors_name_the_field_and_line() {
    let eps = generate_split(Split::ValSeen, 2, &SplitOptions::default()).unwrap();
    let file = aeronav_world::episode::EpisodeFile::new(eps.clone());
    let mut value = serde_json::to_value(&file).unwrap();
    value["episodes"][1]["avdn"]["start"]["side"] = serde_json::json!("wide");
    let text = serde_json::to_string_pretty(&value).unwrap();
    let e = aeronav_world::parse_episodes(&text, "bad.json")
        .unwrap_err()
        .to_string();
    assert!(
        e.starts_with("bad.json: ") && e.contains("field `episodes[1].avdn.start.side`"),
        "{e}"
    );
    let line = text.lines().position(|l| l.contains("\"wide\"")).unwrap() + 1;
    assert!(e.contains(&format!("line {line} ")), "{e}");
    let text = serde_json::to_string(&file).unwrap();
    assert_eq!(
        aeronav_world::parse_episodes(&text, "ok.json").unwrap(),
        eps
    );
}
