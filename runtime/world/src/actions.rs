//! Action spaces of the benchmarks, with the semantics of their public code.
//!
//! * AVDN: `[offset_x, offset_y, altitude]` where the offset is in units of
//!   half the view side in the view's own frame (x to the right, y forward).
//!   The offset is divided by `max(|x|, |y|, 1)`; the turn is
//!   `round(((atan2(x, y) / π + 2) / 2 mod 1) · 360)` degrees clockwise; the
//!   forward distance is `|offset| · side / 2` with the side before the zoom;
//!   the new side is `round(360 · a) + 40` metres. The move zooms, then
//!   rotates, then moves forward, and each stage is checked against the map:
//!   a stage that would put a corner outside (or on) the map edge is not
//!   applied and neither are the later ones — the AVDN simulator keeps the
//!   stages already applied, and [`AvdnStepOutcome::rejected`] says where it stopped.
//!   (Rounding follows Python's ties-to-even; π is exact here where the AVDN
//!   code uses 3.14159, a difference below 3·10⁻⁶ rad.)
//! * CityNav: STOP, FORWARD 5 m, TURN_RIGHT 30°, TURN_LEFT 30°, UP 2 m, DOWN 2 m
//!   (this index order); yaw changes first, then the forward move.
//! * AerialVLA (paper): a waypoint adjustment `[Δx, Δy, Δz]` in world metres.

use serde::{Deserialize, Serialize};

use crate::error::WorldError;
use crate::geom::{self, Bounds, Point};
use crate::pose::{modulo_radians, round_half_even, AvdnPose, CityNavPose};

// ---------------------------------------------------------------------------
// AVDN

/// An AVDN action as the navigator predicts it.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub struct AvdnAction {
    /// Waypoint offset in half-view units, `[right, forward]`.
    pub offset: [f64; 2],
    /// Altitude in [0, 1] (clamped), mapped to a view side of `round(360a) + 40` m.
    pub altitude: f64,
}

/// The stage of an AVDN move that hit the map edge.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum AvdnStage {
    Zoom,
    Rotate,
    Move,
}

/// Result of [`avdn_step`].
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub struct AvdnStepOutcome {
    /// The pose after the stages that were applied.
    pub pose: AvdnPose,
    /// The first stage that would have left the map; `None` when the whole move was applied.
    pub rejected: Option<AvdnStage>,
    /// Clockwise turn in whole degrees.
    pub turn_deg: f64,
    /// Forward distance in metres.
    pub distance: f64,
    /// View side after the zoom.
    pub new_side: f64,
}

/// The offset divided by `max(|x|, |y|, 1)`.
pub fn avdn_normalise_offset(offset: [f64; 2]) -> [f64; 2] {
    let m = offset[0].abs().max(offset[1].abs()).max(1.0);
    [offset[0] / m, offset[1] / m]
}

/// View side in metres for an altitude action: `round(360 · clamp(a, 0, 1)) + 40`.
pub fn avdn_altitude_to_side(altitude: f64) -> f64 {
    round_half_even(altitude.clamp(0.0, 1.0) * 360.0) + 40.0
}

/// The altitude label of a view side: `(side − 40) / 360`.
pub fn avdn_side_to_altitude(side: f64) -> f64 {
    (side - 40.0) / 360.0
}

/// Clockwise turn in whole degrees for an (already normalised) offset.
pub fn avdn_turn_deg(offset: [f64; 2]) -> f64 {
    let pi = std::f64::consts::PI;
    let frac = ((offset[0].atan2(offset[1]) / pi + 2.0) / 2.0).rem_euclid(1.0);
    round_half_even(frac * 360.0)
}

fn inside(pose: &AvdnPose, map: &Bounds) -> bool {
    pose.corners().iter().all(|&c| map.contains_strict(c))
}

/// Applies an AVDN action: zoom, then rotate, then move forward.
pub fn avdn_step(pose: &AvdnPose, action: &AvdnAction, map: &Bounds) -> AvdnStepOutcome {
    let offset = avdn_normalise_offset(action.offset);
    let turn = avdn_turn_deg(offset);
    let distance = (offset[0] * offset[0] + offset[1] * offset[1]).sqrt() * pose.side / 2.0;
    let new_side = avdn_altitude_to_side(action.altitude);
    let outcome = |p: AvdnPose, rejected| AvdnStepOutcome {
        pose: p,
        rejected,
        turn_deg: turn,
        distance,
        new_side,
    };
    let zoomed = AvdnPose {
        side: new_side,
        ..*pose
    };
    if !inside(&zoomed, map) {
        return outcome(*pose, Some(AvdnStage::Zoom));
    }
    let rotated = AvdnPose {
        heading: geom::normalize_deg(pose.heading + turn),
        ..zoomed
    };
    if !inside(&rotated, map) {
        return outcome(zoomed, Some(AvdnStage::Rotate));
    }
    let f = geom::heading_forward(rotated.heading);
    let moved = AvdnPose {
        x: rotated.x + f[0] * distance,
        y: rotated.y + f[1] * distance,
        ..rotated
    };
    if !inside(&moved, map) {
        return outcome(rotated, Some(AvdnStage::Move));
    }
    outcome(moved, None)
}

/// Like [`avdn_step`], but a move that leaves the map at any stage is an
/// error and the pose stays where it was.
pub fn avdn_step_strict(
    pose: &AvdnPose,
    action: &AvdnAction,
    map: &Bounds,
) -> Result<AvdnPose, WorldError> {
    let out = avdn_step(pose, action, map);
    match out.rejected {
        None => Ok(out.pose),
        Some(stage) => Err(WorldError::MoveRejected {
            action: format!("{action:?}"),
            reason: format!("the {stage:?} stage would put a view corner outside the map {map:?}"),
        }),
    }
}

/// The action that points at `target` from `pose` (the offset where the line
/// to the target leaves the current view, or the target itself when it is
/// inside) and zooms to `target_side`: AVDN's teacher towards a waypoint.
pub fn avdn_action_towards(pose: &AvdnPose, target: Point, target_side: f64) -> AvdnAction {
    let d = geom::sub(target, pose.centre());
    let half = pose.side / 2.0;
    let r = geom::heading_right(pose.heading);
    let f = geom::heading_forward(pose.heading);
    let local = [
        (d[0] * r[0] + d[1] * r[1]) / half,
        (d[0] * f[0] + d[1] * f[1]) / half,
    ];
    AvdnAction {
        offset: avdn_normalise_offset(local),
        altitude: avdn_side_to_altitude(target_side).clamp(0.0, 1.0),
    }
}

// ---------------------------------------------------------------------------
// CityNav

/// CityNav's discrete actions, in the benchmark's index order.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash, Serialize, Deserialize)]
#[serde(rename_all = "SCREAMING_SNAKE_CASE")]
pub enum CityNavAction {
    Stop = 0,
    Forward = 1,
    TurnRight = 2,
    TurnLeft = 3,
    Up = 4,
    Down = 5,
}

impl CityNavAction {
    pub const ALL: [CityNavAction; 6] = [
        CityNavAction::Stop,
        CityNavAction::Forward,
        CityNavAction::TurnRight,
        CityNavAction::TurnLeft,
        CityNavAction::Up,
        CityNavAction::Down,
    ];

    pub fn index(self) -> u8 {
        self as u8
    }

    pub fn from_index(i: u8) -> Option<CityNavAction> {
        Self::ALL.get(i as usize).copied()
    }

    /// The benchmark's name (`MOVE_FORWARD`, ...).
    pub fn name(self) -> &'static str {
        match self {
            CityNavAction::Stop => "STOP",
            CityNavAction::Forward => "MOVE_FORWARD",
            CityNavAction::TurnRight => "TURN_RIGHT",
            CityNavAction::TurnLeft => "TURN_LEFT",
            CityNavAction::Up => "GO_UP",
            CityNavAction::Down => "GO_DOWN",
        }
    }

    /// Text token as the map-grounded VLM emits it.
    pub fn token(self) -> &'static str {
        match self {
            CityNavAction::Stop => "[Stop]",
            CityNavAction::Forward => "[Forward]",
            CityNavAction::TurnRight => "[Right]",
            CityNavAction::TurnLeft => "[Left]",
            CityNavAction::Up => "[Up]",
            CityNavAction::Down => "[Down]",
        }
    }

    /// (forward metres, yaw change in radians, vertical metres).
    pub fn deltas(self) -> (f64, f64, f64) {
        let turn = std::f64::consts::PI / 6.0;
        match self {
            CityNavAction::Stop => (0.0, 0.0, 0.0),
            CityNavAction::Forward => (5.0, 0.0, 0.0),
            CityNavAction::TurnRight => (0.0, -turn, 0.0),
            CityNavAction::TurnLeft => (0.0, turn, 0.0),
            CityNavAction::Up => (0.0, 0.0, 2.0),
            CityNavAction::Down => (0.0, 0.0, -2.0),
        }
    }
}

/// CityNav's move: yaw first (kept in [-π, π)), then forward along the new yaw, then up/down.
pub fn citynav_step(pose: &CityNavPose, action: CityNavAction) -> CityNavPose {
    let (forward, d_yaw, dz) = action.deltas();
    citynav_move(pose, forward, d_yaw, dz)
}

/// A continuous CityNav move with the same ordering as [`citynav_step`].
pub fn citynav_move(pose: &CityNavPose, forward: f64, d_yaw: f64, dz: f64) -> CityNavPose {
    let yaw = modulo_radians(pose.yaw + d_yaw);
    CityNavPose {
        x: pose.x + forward * yaw.cos(),
        y: pose.y + forward * yaw.sin(),
        z: pose.z + dz,
        yaw,
    }
}

/// Parameters of CityNav's look-ahead teacher.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub struct TeacherParams {
    /// Waypoints to look ahead of the nearest one.
    pub lookahead: usize,
    /// Stop when the last waypoint is closer than this (3D).
    pub stop_distance: f64,
    /// Turn when the next waypoint is more than this off the heading (radians).
    pub turn_threshold: f64,
    /// Climb or descend when the next waypoint is more than this above or below.
    pub vertical_threshold: f64,
}

impl Default for TeacherParams {
    fn default() -> Self {
        TeacherParams {
            lookahead: 3,
            stop_distance: 5.0,
            turn_threshold: std::f64::consts::PI / 6.0,
            vertical_threshold: 1.0,
        }
    }
}

fn dist3(a: [f64; 3], b: [f64; 3]) -> f64 {
    ((a[0] - b[0]).powi(2) + (a[1] - b[1]).powi(2) + (a[2] - b[2]).powi(2)).sqrt()
}

/// Index of the first nearest waypoint (numpy's `argmin`).
fn nearest_index(trajectory: &[[f64; 3]], p: [f64; 3]) -> usize {
    let mut best = 0;
    let mut best_d = f64::INFINITY;
    for (i, w) in trajectory.iter().enumerate() {
        let d = dist3(*w, p);
        if d < best_d {
            best_d = d;
            best = i;
        }
    }
    best
}

/// The teacher's action from `pose` along `trajectory` (CityNav `lookahead_discrete_action`).
pub fn citynav_teacher_action(
    pose: &CityNavPose,
    trajectory: &[[f64; 3]],
    params: &TeacherParams,
) -> CityNavAction {
    let Some(&goal) = trajectory.last() else {
        return CityNavAction::Stop;
    };
    let p = pose.xyz();
    if dist3(goal, p) < params.stop_distance {
        return CityNavAction::Stop;
    }
    let nearest = nearest_index(trajectory, p);
    let next = trajectory[(nearest + params.lookahead).min(trajectory.len() - 1)];
    let (dx, dy, dz) = (next[0] - p[0], next[1] - p[1], next[2] - p[2]);
    let stride = dx.hypot(dy);
    let d_yaw = if stride < 0.01 {
        0.0
    } else {
        modulo_radians(dy.atan2(dx) - pose.yaw)
    };
    if dz > params.vertical_threshold {
        return CityNavAction::Up;
    }
    if dz < -params.vertical_threshold {
        return CityNavAction::Down;
    }
    if d_yaw > params.turn_threshold {
        return CityNavAction::TurnLeft;
    }
    if d_yaw < -params.turn_threshold {
        return CityNavAction::TurnRight;
    }
    CityNavAction::Forward
}

/// Rolls the teacher out from `start` until it stops (CityNav
/// `get_teacher_actions_and_trajectory`, including "no looking back": the
/// waypoints before the nearest one are dropped after each move). Returns the
/// actions (ending with STOP) and the poses (starting with `start`), or
/// `None` when more than `max_actions` actions would be needed (CityNav drops
/// such episodes at 500).
pub fn citynav_teacher(
    start: &CityNavPose,
    waypoints: &[[f64; 3]],
    params: &TeacherParams,
    max_actions: usize,
) -> Option<(Vec<CityNavAction>, Vec<CityNavPose>)> {
    let mut trajectory: &[[f64; 3]] = waypoints;
    let mut pose = *start;
    let mut actions = Vec::new();
    let mut poses = vec![pose];
    loop {
        let action = citynav_teacher_action(&pose, trajectory, params);
        if action == CityNavAction::Stop {
            break;
        }
        if actions.len() + 1 >= max_actions {
            return None;
        }
        actions.push(action);
        pose = citynav_step(&pose, action);
        poses.push(pose);
        let k = nearest_index(trajectory, pose.xyz());
        trajectory = &trajectory[k..];
    }
    actions.push(CityNavAction::Stop);
    Some((actions, poses))
}

/// CityNav's `straight_line_trajectory`: points every `stride` metres from
/// `src` towards `dst` (using `distance + 0.01` as the divisor, as the code
/// does), then `dst` itself.
pub fn straight_line_trajectory(src: [f64; 3], dst: [f64; 3], stride: f64) -> Vec<[f64; 3]> {
    let d = dist3(src, dst);
    let step = [
        (dst[0] - src[0]) / (d + 0.01) * stride,
        (dst[1] - src[1]) / (d + 0.01) * stride,
        (dst[2] - src[2]) / (d + 0.01) * stride,
    ];
    let n = (d / stride) as usize;
    let mut out: Vec<[f64; 3]> = (0..n)
        .map(|i| {
            let k = i as f64;
            [
                src[0] + k * step[0],
                src[1] + k * step[1],
                src[2] + k * step[2],
            ]
        })
        .collect();
    out.push(dst);
    out
}

/// CityNav's `move_and_drop_trajectory`: level flight at the start altitude to
/// above `dst` (5 m strides), then straight down to it (2 m strides).
pub fn move_and_drop_trajectory(src: [f64; 3], dst: [f64; 3]) -> Vec<[f64; 3]> {
    let via = [dst[0], dst[1], src[2]];
    let mut out = straight_line_trajectory(src, via, 5.0);
    out.pop();
    out.extend(straight_line_trajectory(via, dst, 2.0));
    out
}

// ---------------------------------------------------------------------------
// AerialVLA waypoints

/// AerialVLA's state: position in world metres with z the altitude above
/// ground; `heading` (compass degrees) follows the last horizontal move.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub struct WaypointState {
    pub x: f64,
    pub y: f64,
    pub z: f64,
    pub heading: f64,
}

impl WaypointState {
    /// The nadir view of this state, with side 2·z (a 90° field of view; our rule).
    pub fn view(&self) -> AvdnPose {
        AvdnPose::new(self.x, self.y, 2.0 * self.z, self.heading)
    }
}

/// Applies `[Δx, Δy, Δz]`. A move whose view would leave the map, or whose
/// altitude leaves `[z_min, z_max]`, is rejected and the state is unchanged.
pub fn aerialvla_step(
    state: &WaypointState,
    delta: [f64; 3],
    map: &Bounds,
    z_range: (f64, f64),
) -> Result<WaypointState, WorldError> {
    if delta.iter().any(|v| !v.is_finite()) {
        return Err(WorldError::MoveRejected {
            action: format!("{delta:?}"),
            reason: "the waypoint offset is not finite".into(),
        });
    }
    let horizontal = delta[0].hypot(delta[1]);
    let next = WaypointState {
        x: state.x + delta[0],
        y: state.y + delta[1],
        z: state.z + delta[2],
        heading: if horizontal >= 0.01 {
            geom::bearing_deg([0.0, 0.0], [delta[0], delta[1]])
        } else {
            state.heading
        },
    };
    if next.z < z_range.0 || next.z > z_range.1 {
        return Err(WorldError::MoveRejected {
            action: format!("{delta:?}"),
            reason: format!("altitude {} outside [{}, {}]", next.z, z_range.0, z_range.1),
        });
    }
    if !next
        .view()
        .corners()
        .iter()
        .all(|&c| map.contains_strict(c))
    {
        return Err(WorldError::MoveRejected {
            action: format!("{delta:?}"),
            reason: format!(
                "the view at ({}, {}) would leave the map {map:?}",
                next.x, next.y
            ),
        });
    }
    Ok(next)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn teacher_trajectory_helpers_match_reference_shapes() {
        let t = straight_line_trajectory([0.0, 0.0, 0.0], [12.0, 0.0, 0.0], 5.0);
        assert_eq!(t.len(), 3);
        assert!((t[1][0] - 12.0 / 12.01 * 5.0).abs() < 1e-12);
        assert_eq!(t[2], [12.0, 0.0, 0.0]);
        let m = move_and_drop_trajectory([0.0, 0.0, 10.0], [10.0, 0.0, 4.0]);
        assert_eq!(*m.last().unwrap(), [10.0, 0.0, 4.0]);
        assert!(m.iter().all(|p| p[2] <= 10.0 && p[2] >= 4.0));
    }
}
