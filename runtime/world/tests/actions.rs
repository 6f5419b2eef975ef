//! Action-space semantics, case by case.

use std::f64::consts::PI;

use aeronav_world::actions::{
    aerialvla_step, avdn_action_towards, avdn_altitude_to_side, avdn_normalise_offset,
    avdn_side_to_altitude, avdn_step, avdn_step_strict, avdn_turn_deg, citynav_move, citynav_step,
    citynav_teacher, citynav_teacher_action, move_and_drop_trajectory, straight_line_trajectory,
    AvdnAction, AvdnStage, CityNavAction, TeacherParams, WaypointState,
};
use aeronav_world::geom::{dist, Bounds};
use aeronav_world::{AvdnPose, CityNavPose};

const EPS: f64 = 1e-9;

fn map() -> Bounds {
    Bounds::new(0.0, 0.0, 1000.0, 1000.0)
}

fn close(a: &AvdnPose, x: f64, y: f64, side: f64, heading: f64) {
    assert!(
        (a.x - x).abs() < 1e-6
            && (a.y - y).abs() < 1e-6
            && (a.side - side).abs() < 1e-9
            && (a.heading - heading).abs() < 1e-9,
        "{a:?} != ({x}, {y}, {side}, {heading})"
    );
}

#[test]
fn avdn_offset_normalisation_turn_and_distance() {
    assert_eq!(avdn_normalise_offset([2.0, 1.0]), [1.0, 0.5]);
    assert_eq!(
        avdn_normalise_offset([0.3, -0.2]),
        [0.3, -0.2],
        "inside the unit square: unchanged"
    );
    assert_eq!(avdn_turn_deg([0.0, 1.0]), 0.0);
    assert_eq!(avdn_turn_deg([1.0, 0.0]), 90.0);
    assert_eq!(avdn_turn_deg([0.0, -1.0]), 180.0);
    assert_eq!(avdn_turn_deg([-1.0, 0.0]), 270.0);
    // atan2(1, 0.5) = 63.43°, rounded to whole degrees.
    assert_eq!(avdn_turn_deg([1.0, 0.5]), 63.0);
    let pose = AvdnPose::new(500.0, 500.0, 100.0, 0.0);
    let out = avdn_step(
        &pose,
        &AvdnAction {
            offset: [2.0, 1.0],
            altitude: 60.0 / 360.0,
        },
        &map(),
    );
    assert_eq!(out.turn_deg, 63.0);
    assert!(
        (out.distance - 1.25f64.sqrt() * 50.0).abs() < EPS,
        "|offset| × half of the side before zooming"
    );
    assert!(out.rejected.is_none());
    let h = 63f64.to_radians();
    close(
        &out.pose,
        500.0 + out.distance * h.sin(),
        500.0 + out.distance * h.cos(),
        100.0,
        63.0,
    );
}

#[test]
fn avdn_altitude_maps_to_view_side() {
    assert_eq!(avdn_altitude_to_side(0.0), 40.0);
    assert_eq!(avdn_altitude_to_side(0.5), 220.0);
    assert_eq!(avdn_altitude_to_side(1.0), 400.0);
    assert_eq!(avdn_altitude_to_side(1.7), 400.0, "clamped to [0, 1]");
    assert_eq!(avdn_altitude_to_side(-0.2), 40.0);
    assert_eq!(avdn_altitude_to_side(0.1), 76.0);
    assert!((avdn_side_to_altitude(220.0) - 0.5).abs() < EPS);
}

#[test]
fn avdn_zoom_then_rotate_then_forward() {
    // Forward with a zoom: the distance uses the old side (100 → 50 m) and the
    // new side is 60 m.
    let pose = AvdnPose::new(500.0, 500.0, 100.0, 0.0);
    let out = avdn_step(
        &pose,
        &AvdnAction {
            offset: [0.0, 1.0],
            altitude: 20.0 / 360.0,
        },
        &map(),
    );
    close(&out.pose, 500.0, 550.0, 60.0, 0.0);
    // Facing east, a waypoint straight to the right: turn to the south and move 50 m.
    let east = AvdnPose::new(500.0, 500.0, 100.0, 90.0);
    let out = avdn_step(
        &east,
        &AvdnAction {
            offset: [1.0, 0.0],
            altitude: 60.0 / 360.0,
        },
        &map(),
    );
    close(&out.pose, 500.0, 450.0, 100.0, 180.0);
    // Behind: turn around.
    let out = avdn_step(
        &east,
        &AvdnAction {
            offset: [0.0, -0.5],
            altitude: 60.0 / 360.0,
        },
        &map(),
    );
    close(&out.pose, 475.0, 500.0, 100.0, 270.0);
    // No offset: no turn, no move, only the zoom.
    let out = avdn_step(
        &east,
        &AvdnAction {
            offset: [0.0, 0.0],
            altitude: 0.0,
        },
        &map(),
    );
    close(&out.pose, 500.0, 500.0, 40.0, 90.0);
}

#[test]
fn avdn_moves_leaving_the_map_are_rejected_stage_by_stage() {
    // Zoom: a 200 m view at x = 60 would reach x = -40; nothing is applied.
    let pose = AvdnPose::new(60.0, 500.0, 100.0, 0.0);
    let out = avdn_step(
        &pose,
        &AvdnAction {
            offset: [0.0, 1.0],
            altitude: 160.0 / 360.0,
        },
        &map(),
    );
    assert_eq!(out.rejected, Some(AvdnStage::Zoom));
    assert_eq!(out.pose, pose);
    // Rotate: at x = 55 a 100 m square fits north-up (x ≥ 5) but not turned
    // by 45° (half-diagonal 70.7 m); the zoom (same side) is kept.
    let pose = AvdnPose::new(55.0, 500.0, 100.0, 0.0);
    let out = avdn_step(
        &pose,
        &AvdnAction {
            offset: [1.0, 1.0],
            altitude: 60.0 / 360.0,
        },
        &map(),
    );
    assert_eq!(out.turn_deg, 45.0);
    assert_eq!(out.rejected, Some(AvdnStage::Rotate));
    close(&out.pose, 55.0, 500.0, 100.0, 0.0);
    // Move: 50 m north from y = 930 puts the top edge at 1030; the rotation is kept.
    let pose = AvdnPose::new(500.0, 930.0, 100.0, 90.0);
    let out = avdn_step(
        &pose,
        &AvdnAction {
            offset: [-1.0, 0.0],
            altitude: 60.0 / 360.0,
        },
        &map(),
    );
    assert_eq!(out.rejected, Some(AvdnStage::Move));
    close(&out.pose, 500.0, 930.0, 100.0, 0.0);
    // A corner exactly on the edge counts as outside (strict inequalities).
    let pose = AvdnPose::new(500.0, 900.0, 100.0, 0.0);
    let out = avdn_step(
        &pose,
        &AvdnAction {
            offset: [0.0, 1.0],
            altitude: 60.0 / 360.0,
        },
        &map(),
    );
    assert_eq!(
        out.rejected,
        Some(AvdnStage::Move),
        "top edge would be at exactly 1000"
    );
    assert!(avdn_step_strict(
        &pose,
        &AvdnAction {
            offset: [0.0, 1.0],
            altitude: 60.0 / 360.0
        },
        &map()
    )
    .is_err());
}

#[test]
fn avdn_action_towards_a_target() {
    // Target 30 m ahead and 20 m to the right of a north-facing 100 m view.
    let pose = AvdnPose::new(500.0, 500.0, 100.0, 0.0);
    let a = avdn_action_towards(&pose, [520.0, 530.0], 100.0);
    assert!((a.offset[0] - 0.4).abs() < EPS && (a.offset[1] - 0.6).abs() < EPS);
    assert!((a.altitude - 60.0 / 360.0).abs() < EPS);
    // Outside the view the offset stops at the view's edge.
    let a = avdn_action_towards(&pose, [500.0, 900.0], 40.0);
    assert_eq!(a.offset, [0.0, 1.0]);
    assert_eq!(a.altitude, 0.0);
}

#[test]
fn citynav_actions_in_index_order() {
    let names: Vec<&str> = CityNavAction::ALL.iter().map(|a| a.name()).collect();
    assert_eq!(
        names,
        [
            "STOP",
            "MOVE_FORWARD",
            "TURN_RIGHT",
            "TURN_LEFT",
            "GO_UP",
            "GO_DOWN"
        ]
    );
    for (i, a) in CityNavAction::ALL.iter().enumerate() {
        assert_eq!(a.index() as usize, i);
        assert_eq!(CityNavAction::from_index(i as u8), Some(*a));
    }
    assert_eq!(CityNavAction::from_index(6), None);
}

#[test]
fn citynav_step_semantics() {
    let p = CityNavPose::new(0.0, 0.0, 50.0, 0.0);
    let f = citynav_step(&p, CityNavAction::Forward);
    assert!((f.x - 5.0).abs() < EPS && f.y.abs() < EPS && f.z == 50.0);
    let l = citynav_step(&p, CityNavAction::TurnLeft);
    assert!((l.yaw - PI / 6.0).abs() < EPS && l.x == 0.0 && l.y == 0.0);
    let r = citynav_step(&p, CityNavAction::TurnRight);
    assert!((r.yaw + PI / 6.0).abs() < EPS);
    assert_eq!(citynav_step(&p, CityNavAction::Up).z, 52.0);
    assert_eq!(citynav_step(&p, CityNavAction::Down).z, 48.0);
    assert_eq!(citynav_step(&p, CityNavAction::Stop), p);
    // Yaw wraps into [-π, π).
    let back = CityNavPose::new(0.0, 0.0, 10.0, -PI + 0.1);
    let wrapped = citynav_step(&back, CityNavAction::TurnRight).yaw;
    assert!((wrapped - (5.0 * PI / 6.0 + 0.1)).abs() < 1e-9, "{wrapped}");
    // Yaw first, then forward: a combined move goes along the new heading.
    let m = citynav_move(&p, 5.0, PI / 2.0, 0.0);
    assert!(m.x.abs() < 1e-9 && (m.y - 5.0).abs() < 1e-9);
}

#[test]
fn citynav_teacher_flies_straight_and_stops_within_five_metres() {
    let start = CityNavPose::new(0.0, 0.0, 50.0, 0.0);
    let goal = [100.0, 0.0, 50.0];
    let way = straight_line_trajectory(start.xyz(), goal, 5.0);
    let (actions, poses) = citynav_teacher(&start, &way, &TeacherParams::default(), 500).unwrap();
    // At x = 95 the goal is exactly 5 m away, which is not "< 5": one more step.
    assert_eq!(actions.len(), 21);
    assert!(actions[..20].iter().all(|&a| a == CityNavAction::Forward));
    assert_eq!(*actions.last().unwrap(), CityNavAction::Stop);
    assert_eq!(poses.len(), 21);
    assert!((poses.last().unwrap().x - 100.0).abs() < 1e-9);
}

#[test]
fn citynav_teacher_turns_and_descends() {
    // Facing north with the goal to the east: turn right first.
    let start = CityNavPose::new(0.0, 0.0, 50.0, PI / 2.0 + 0.1);
    let way = straight_line_trajectory(start.xyz(), [100.0, 0.0, 50.0], 5.0);
    assert_eq!(
        citynav_teacher_action(&start, &way, &TeacherParams::default()),
        CityNavAction::TurnRight
    );
    let (_, poses) = citynav_teacher(&start, &way, &TeacherParams::default(), 500).unwrap();
    let end = poses.last().unwrap();
    assert!(dist(end.xy(), [100.0, 0.0]) < 5.0);
    // Straight down: GO_DOWN from 50 m until within 5 m of 20 m: 50 → 24 is 13 steps.
    let above = CityNavPose::new(0.0, 0.0, 50.0, 0.0);
    let way = move_and_drop_trajectory(above.xyz(), [0.0, 0.0, 20.0]);
    let (actions, poses) = citynav_teacher(&above, &way, &TeacherParams::default(), 500).unwrap();
    assert_eq!(actions.len(), 14);
    assert!(actions[..13].iter().all(|&a| a == CityNavAction::Down));
    assert_eq!(poses.last().unwrap().z, 24.0);
    // Too far for the step budget: dropped.
    let far = straight_line_trajectory(start.xyz(), [5000.0, 0.0, 50.0], 5.0);
    assert!(citynav_teacher(&start, &far, &TeacherParams::default(), 500).is_none());
}

#[test]
fn aerialvla_waypoints() {
    let s = WaypointState {
        x: 500.0,
        y: 500.0,
        z: 50.0,
        heading: 0.0,
    };
    let n = aerialvla_step(&s, [10.0, 0.0, -5.0], &map(), (5.0, 200.0)).unwrap();
    assert_eq!((n.x, n.y, n.z), (510.0, 500.0, 45.0));
    assert!(
        (n.heading - 90.0).abs() < EPS,
        "heading follows the horizontal move"
    );
    let up = aerialvla_step(&n, [0.0, 0.0, 10.0], &map(), (5.0, 200.0)).unwrap();
    assert!(
        (up.heading - 90.0).abs() < EPS,
        "a vertical move keeps the heading"
    );
    assert!(aerialvla_step(&s, [0.0, 0.0, 500.0], &map(), (5.0, 200.0)).is_err());
    assert!(
        aerialvla_step(&s, [480.0, 0.0, 0.0], &map(), (5.0, 200.0)).is_err(),
        "view leaves the map"
    );
    assert!(aerialvla_step(&s, [f64::NAN, 0.0, 0.0], &map(), (5.0, 200.0)).is_err());
}
