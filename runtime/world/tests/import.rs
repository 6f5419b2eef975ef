//! Importers on small fixture files with hand-checkable values.

use std::path::PathBuf;

use aeronav_world::episode::{Difficulty, WorldRef};
use aeronav_world::geom::dist;
use aeronav_world::import::{import_avdn, import_citynav, AvdnGoal, CityNavImportOptions};

fn fixture(name: &str) -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR"))
        .join("tests/fixtures")
        .join(name)
}

#[test]
fn avdn_file_converts_gps_to_metres() {
    let eps = import_avdn(
        &fixture("avdn_val_unseen_data.json"),
        "val-unseen",
        AvdnGoal::LastGtView,
    )
    .unwrap();
    assert_eq!(eps.len(), 2);
    let e = &eps[0];
    assert_eq!(e.id, "2416__3_1");
    assert_eq!(
        e.world,
        WorldRef::External {
            map_name: "2416".into()
        }
    );
    let a = e.avdn.as_ref().unwrap();
    // The fixture's first view is a 100 m north-up square centred on (200, 300).
    assert!((a.start.x - 200.0).abs() < 1e-6 && (a.start.y - 300.0).abs() < 1e-6);
    assert!((a.start.side - 100.0).abs() < 1e-6 && a.start.heading.abs() < 1e-6);
    assert_eq!(a.gt_path.len(), 3);
    assert!((a.gt_path[2].side - 50.0).abs() < 1e-6);
    // 0.01° of latitude and longitude: 1113 m each way.
    assert!(
        (a.map_bounds.x_max - 1113.0).abs() < 1e-6 && (a.map_bounds.y_max - 1113.0).abs() < 1e-6
    );
    // ANDH goal: the last ground-truth view.
    assert!(dist(aeronav_world::geom::mean(&a.goal_corners), [200.0, 500.0]) < 1e-6);
    assert!((e.start_goal_distance_m - 200.0).abs() < 1e-6);
    assert_eq!(e.difficulty, Some(Difficulty::Medium));
    // The second round keeps its dialogue and a rotated view (heading 90).
    let b = &eps[1];
    assert_eq!(b.avdn.as_ref().unwrap().pre_dialogs.len(), 1);
    assert!(b.instruction.starts_with("[QUE]"));
    assert!((b.avdn.as_ref().unwrap().start.heading - 90.0).abs() < 1e-6);
    // ANDH-Full goal: a square of side max(destination edge, 40) on the destination.
    let full = import_avdn(
        &fixture("avdn_val_unseen_data.json"),
        "val-unseen",
        AvdnGoal::DestinationSquare,
    )
    .unwrap();
    let g0 = full[0].avdn.as_ref().unwrap().goal_corners;
    assert!(
        (dist(g0[0], g0[1]) - 40.0).abs() < 1e-6,
        "30 × 20 m destination → 40 m goal view"
    );
    let g1 = full[1].avdn.as_ref().unwrap().goal_corners;
    assert!(
        (dist(g1[0], g1[1]) - 60.0).abs() < 1e-6,
        "60 × 50 m destination → 60 m goal view"
    );
    assert!(dist(aeronav_world::geom::mean(&g1), [600.0, 600.0]) < 1e-6);
}

#[test]
fn citynav_file_builds_teacher_and_reports_dropped_trajectories() {
    let imp = import_citynav(
        &fixture("citynav_val_unseen_easy.json"),
        &CityNavImportOptions::default(),
    )
    .unwrap();
    assert_eq!(imp.episodes.len(), 1);
    assert_eq!(imp.dropped.len(), 1);
    assert_eq!(imp.dropped[0].0, "birmingham_block_3_18_0");
    assert!(imp.dropped[0].1.contains("30") || imp.dropped[0].1.contains("40"));
    let e = &imp.episodes[0];
    assert_eq!(e.id, "birmingham_block_3_17_2");
    assert_eq!(e.split, "val-unseen");
    assert_eq!(
        e.difficulty,
        Some(Difficulty::Easy),
        "from the _easy file name"
    );
    assert_eq!(
        e.instruction,
        "The white car parked next to the red brick building."
    );
    let cn = e.citynav.as_ref().unwrap();
    assert_eq!(cn.start.xyz(), [100.0, 100.0, 50.0]);
    assert_eq!(cn.goal, [205.0, 100.0, 25.0]);
    assert_eq!(*cn.teacher_actions.last().unwrap(), 0);
    // The teacher follows the human path to the marker at (200, 100, 30) and
    // stops within 5 m of it.
    let end = cn.teacher_path.last().unwrap();
    assert!(
        ((end.x - 200.0).powi(2) + (end.z - 30.0).powi(2)).sqrt() < 5.0 + 1e-9,
        "{end:?}"
    );
}

#[test]
fn malformed_files_name_file_item_and_field() {
    let dir = tempfile::tempdir().unwrap();
    let p = dir.path().join("bad_avdn.json");
    std::fs::write(&p, r#"[{"map_name":"1","route_index":"1_1","instructions":"go","gps_botm_left":[0,0],"gps_top_right":[0.01,0.01],"destination":[[0,0],[0,1],[1,1]],"gt_path_corners":[[[0,0],[0,1],[1,1],[1,0]]]}]"#).unwrap();
    let e = import_avdn(&p, "x", AvdnGoal::LastGtView)
        .unwrap_err()
        .to_string();
    assert!(
        e.contains("bad_avdn.json")
            && e.contains("episode 0")
            && e.contains("destination")
            && e.contains("4 corners"),
        "{e}"
    );
    let p = dir.path().join("bad_citynav.json");
    std::fs::write(&p, r#"[{"area":"a","block":"1","object_ids":[1],"ann_ids":[0],"descriptions":["d"],"trajectory":[[1,2,3]],"marker_positions":[[0,0,0]],"target_positions":[[0,0,0]],"dist_marker_to_target":1,"split":"train"}]"#).unwrap();
    let e = import_citynav(&p, &CityNavImportOptions::default())
        .unwrap_err()
        .to_string();
    assert!(e.contains("trajectory[0]") && e.contains("5 or 6"), "{e}");
    let p = dir.path().join("not_a_list.json");
    std::fs::write(&p, "{}").unwrap();
    assert!(import_avdn(&p, "x", AvdnGoal::LastGtView)
        .unwrap_err()
        .to_string()
        .contains("list"));
}
