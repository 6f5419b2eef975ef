//! Importers for the public benchmarks' episode files, for users who have
//! those datasets and their imagery. Both produce [`Episode`]s with an
//! external world reference (the map name).
//!
//! * **AVDN** (`{split}_data.json`, a JSON list): fields `map_name`,
//!   `route_index`, `instructions`, `pre_dialogs`, `gps_botm_left`,
//!   `gps_top_right`, `lng_ratio`, `lat_ratio`, `last_round_idx`, `destination`,
//!   `gt_path_corners`, `attention_list`, `angle`. GPS pairs are `[lat, lng]`;
//!   metres are degrees × 11.13·10⁴ for both axes (as the AVDN code), with the
//!   origin at `gps_botm_left`, x east and y north.
//! * **CityNav** (`citynav_{split}[_{difficulty}].json`, the MTurk trajectory
//!   files): fields `area`, `block`, `object_ids`, `ann_ids`, `descriptions`,
//!   `trajectory` (`[x, y, z, yaw, pitch]` or `[x, y, z, dx, dy, dz]` rows),
//!   `marker_positions`, `target_positions`, `dist_marker_to_target`, `split`,
//!   optional `dist_start_to_target`. As CityNav's episode generator does,
//!   trajectories whose marker is more than 30 m from the target, or whose
//!   look-ahead teacher (look-ahead 1) needs more than 500 actions, are left
//!   out — and reported in [`CityNavImport::dropped`].

use std::path::Path;

use serde_json::Value;

use crate::actions::{citynav_teacher, straight_line_trajectory, CityNavAction, TeacherParams};
use crate::episode::{
    goal_view, AvdnTask, CityNavTask, Difficulty, Episode, EpisodeTarget, WorldRef,
};
use crate::error::WorldError;
use crate::geom::{self, Bounds, Point, Quad};
use crate::landmap::MapRegion;
use crate::pose::{AvdnPose, CityNavPose};

/// AVDN's degrees-to-metres factor.
pub const AVDN_METRES_PER_DEGREE: f64 = 11.13e4;

/// Which goal view AVDN episodes get.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum AvdnGoal {
    /// ANDH: the last ground-truth view.
    LastGtView,
    /// ANDH-Full: a north-up square on the destination with side max(edge, 40 m).
    DestinationSquare,
}

struct Ctx<'a> {
    path: &'a str,
    index: usize,
}

impl Ctx<'_> {
    fn err(&self, field: &str, message: impl Into<String>) -> WorldError {
        WorldError::EpisodeField {
            path: self.path.to_string(),
            index: self.index,
            field: field.to_string(),
            message: message.into(),
        }
    }

    fn get<'v>(&self, v: &'v Value, key: &str) -> Result<&'v Value, WorldError> {
        v.get(key).ok_or_else(|| self.err(key, "missing"))
    }

    fn num(&self, v: &Value, field: &str) -> Result<f64, WorldError> {
        v.as_f64()
            .filter(|x| x.is_finite())
            .ok_or_else(|| self.err(field, format!("expected a number, found {v}")))
    }

    fn arr<'v>(&self, v: &'v Value, field: &str) -> Result<&'v Vec<Value>, WorldError> {
        v.as_array()
            .ok_or_else(|| self.err(field, format!("expected an array, found {v}")))
    }

    fn string(&self, v: &Value, field: &str) -> Result<String, WorldError> {
        match v {
            Value::String(s) => Ok(s.clone()),
            Value::Number(n) => Ok(n.to_string()),
            other => Err(self.err(field, format!("expected a string, found {other}"))),
        }
    }

    fn pair(&self, v: &Value, field: &str) -> Result<[f64; 2], WorldError> {
        let a = self.arr(v, field)?;
        if a.len() != 2 {
            return Err(self.err(field, format!("expected 2 numbers, found {}", a.len())));
        }
        Ok([
            self.num(&a[0], &format!("{field}[0]"))?,
            self.num(&a[1], &format!("{field}[1]"))?,
        ])
    }

    fn quad(&self, v: &Value, field: &str) -> Result<[[f64; 2]; 4], WorldError> {
        let a = self.arr(v, field)?;
        if a.len() != 4 {
            return Err(self.err(field, format!("expected 4 corners, found {}", a.len())));
        }
        let mut q = [[0.0; 2]; 4];
        for (k, c) in a.iter().enumerate() {
            q[k] = self.pair(c, &format!("{field}[{k}]"))?;
        }
        Ok(q)
    }

    fn triple(&self, v: &Value, field: &str) -> Result<[f64; 3], WorldError> {
        let a = self.arr(v, field)?;
        if a.len() != 3 {
            return Err(self.err(
                field,
                format!("expected [x, y, z], found {} values", a.len()),
            ));
        }
        Ok([
            self.num(&a[0], &format!("{field}[0]"))?,
            self.num(&a[1], &format!("{field}[1]"))?,
            self.num(&a[2], &format!("{field}[2]"))?,
        ])
    }
}

fn read_list(path: &Path) -> Result<Vec<Value>, WorldError> {
    let text = std::fs::read_to_string(path).map_err(|e| WorldError::io(path, e))?;
    let v: Value = serde_json::from_str(&text).map_err(|e| WorldError::Format {
        path: path.display().to_string(),
        message: format!("invalid JSON: {e}"),
    })?;
    match v {
        Value::Array(a) => Ok(a),
        other => Err(WorldError::Format {
            path: path.display().to_string(),
            message: format!(
                "expected a JSON list of episodes, found {}",
                if other.is_object() {
                    "an object"
                } else {
                    "another value"
                }
            ),
        }),
    }
}

/// `[lat, lng]` to metres east/north of `botm_left`.
pub fn avdn_gps_to_metres(gps: [f64; 2], botm_left: [f64; 2]) -> Point {
    [
        (gps[1] - botm_left[1]) * AVDN_METRES_PER_DEGREE,
        (gps[0] - botm_left[0]) * AVDN_METRES_PER_DEGREE,
    ]
}

/// Imports an AVDN data file. `split` labels the episodes (e.g. `val-unseen`).
pub fn import_avdn(path: &Path, split: &str, goal: AvdnGoal) -> Result<Vec<Episode>, WorldError> {
    let items = read_list(path)?;
    let pstr = path.display().to_string();
    let mut out = Vec::with_capacity(items.len());
    for (index, item) in items.iter().enumerate() {
        let c = Ctx { path: &pstr, index };
        if !item.is_object() {
            return Err(c.err("(item)", "expected an object"));
        }
        let map_name = c.string(c.get(item, "map_name")?, "map_name")?;
        let route_index = c.string(c.get(item, "route_index")?, "route_index")?;
        let instructions = c.string(c.get(item, "instructions")?, "instructions")?;
        let pre_dialogs = match item.get("pre_dialogs") {
            None | Some(Value::Null) => vec![],
            Some(v) => c
                .arr(v, "pre_dialogs")?
                .iter()
                .enumerate()
                .map(|(k, s)| c.string(s, &format!("pre_dialogs[{k}]")))
                .collect::<Result<_, _>>()?,
        };
        let bl = c.pair(c.get(item, "gps_botm_left")?, "gps_botm_left")?;
        let tr = c.pair(c.get(item, "gps_top_right")?, "gps_top_right")?;
        let to_m = |g: [f64; 2]| avdn_gps_to_metres(g, bl);
        let top_right = to_m(tr);
        if top_right[0] <= 0.0 || top_right[1] <= 0.0 {
            return Err(c.err(
                "gps_top_right",
                "expected a point north-east of gps_botm_left",
            ));
        }
        let map_bounds = Bounds::new(0.0, 0.0, top_right[0], top_right[1]);
        let gt = c.arr(c.get(item, "gt_path_corners")?, "gt_path_corners")?;
        if gt.is_empty() {
            return Err(c.err("gt_path_corners", "expected at least one view"));
        }
        let mut gt_path = Vec::with_capacity(gt.len());
        let mut gt_quads: Vec<Quad> = Vec::with_capacity(gt.len());
        for (k, v) in gt.iter().enumerate() {
            let q = c.quad(v, &format!("gt_path_corners[{k}]"))?;
            let qm: Quad = [to_m(q[0]), to_m(q[1]), to_m(q[2]), to_m(q[3])];
            gt_path.push(AvdnPose::from_corners(&qm));
            gt_quads.push(qm);
        }
        let dest = c.quad(c.get(item, "destination")?, "destination")?;
        let dest_m: Quad = [to_m(dest[0]), to_m(dest[1]), to_m(dest[2]), to_m(dest[3])];
        let dest_centre = geom::mean(&dest_m);
        let goal_corners = match goal {
            AvdnGoal::LastGtView => *gt_quads.last().unwrap_or(&dest_m),
            AvdnGoal::DestinationSquare => {
                let edge = geom::dist(dest_m[0], dest_m[1]).max(geom::dist(dest_m[2], dest_m[1]));
                goal_view(dest_centre, edge.max(40.0))
            }
        };
        let start = gt_path[0];
        let d = geom::dist(start.centre(), geom::mean(&goal_corners));
        let goal_centre = geom::mean(&goal_corners);
        out.push(Episode {
            id: format!("{map_name}__{route_index}"),
            split: split.to_string(),
            world: WorldRef::External { map_name },
            difficulty: Some(Difficulty::from_distance(d)),
            instruction: instructions,
            target: EpisodeTarget {
                object_id: None,
                category: None,
                attributes: None,
                description: String::new(),
                polygon: dest_m.to_vec(),
                position: [goal_centre[0], goal_centre[1], 0.0],
            },
            landmark_ids: vec![],
            landmark_names: vec![],
            surroundings_ids: vec![],
            start_goal_distance_m: d,
            avdn: Some(AvdnTask {
                start,
                goal_corners,
                gt_path,
                map_bounds,
                pre_dialogs,
                destination: Some(dest_m),
                max_steps: 10,
            }),
            citynav: None,
        });
    }
    Ok(out)
}

/// Options of [`import_citynav`].
#[derive(Clone, Debug, PartialEq)]
pub struct CityNavImportOptions {
    /// Ground elevation of the maps (CityNav keeps one per map in `mapdata.py`).
    pub ground_level: f64,
    /// Split label; by default the file's `split` field.
    pub split: Option<String>,
    /// Difficulty label; by default taken from a `_easy`/`_medium`/`_hard`
    /// file-name suffix, else our distance rule.
    pub difficulty: Option<Difficulty>,
    pub max_teacher_actions: usize,
    pub max_marker_to_target: f64,
}

impl Default for CityNavImportOptions {
    fn default() -> Self {
        CityNavImportOptions {
            ground_level: 0.0,
            split: None,
            difficulty: None,
            max_teacher_actions: 500,
            max_marker_to_target: 30.0,
        }
    }
}

/// Result of [`import_citynav`].
#[derive(Clone, Debug, PartialEq)]
pub struct CityNavImport {
    pub episodes: Vec<Episode>,
    /// Ids left out, with the reason.
    pub dropped: Vec<(String, String)>,
}

fn difficulty_from_file_name(path: &Path) -> Option<Difficulty> {
    let stem = path.file_stem()?.to_str()?.to_ascii_lowercase();
    Difficulty::ALL
        .into_iter()
        .find(|d| stem.ends_with(&format!("_{}", d.name())))
}

/// Imports a CityNav MTurk trajectory file.
pub fn import_citynav(
    path: &Path,
    opts: &CityNavImportOptions,
) -> Result<CityNavImport, WorldError> {
    let items = read_list(path)?;
    let pstr = path.display().to_string();
    let file_difficulty = opts.difficulty.or_else(|| difficulty_from_file_name(path));
    let mut episodes = Vec::new();
    let mut dropped = Vec::new();
    for (index, item) in items.iter().enumerate() {
        let c = Ctx { path: &pstr, index };
        if !item.is_object() {
            return Err(c.err("(item)", "expected an object"));
        }
        let area = c.string(c.get(item, "area")?, "area")?;
        let block = c.string(c.get(item, "block")?, "block")?;
        let map_name = format!("{area}_block_{block}");
        let first_int = |key: &str| -> Result<i64, WorldError> {
            let a = c.arr(c.get(item, key)?, key)?;
            a.first()
                .and_then(|v| v.as_i64())
                .ok_or_else(|| c.err(key, "expected a non-empty list of integers"))
        };
        let object_id = first_int("object_ids")?;
        let ann_id = first_int("ann_ids")?;
        let id = format!("{map_name}_{object_id}_{ann_id}");
        let descriptions = c.arr(c.get(item, "descriptions")?, "descriptions")?;
        let description = c.string(
            descriptions
                .first()
                .ok_or_else(|| c.err("descriptions", "expected at least one description"))?,
            "descriptions[0]",
        )?;
        let traj = c.arr(c.get(item, "trajectory")?, "trajectory")?;
        if traj.is_empty() {
            return Err(c.err("trajectory", "expected at least one pose"));
        }
        let mut poses = Vec::with_capacity(traj.len());
        for (k, row) in traj.iter().enumerate() {
            let f = format!("trajectory[{k}]");
            let r = c.arr(row, &f)?;
            let v: Vec<f64> = r
                .iter()
                .enumerate()
                .map(|(j, x)| c.num(x, &format!("{f}[{j}]")))
                .collect::<Result<_, _>>()?;
            let yaw = match v.len() {
                5 => v[3],
                6 => v[4].atan2(v[3]),
                n => return Err(c.err(&f, format!("expected 5 or 6 values, found {n}"))),
            };
            poses.push(CityNavPose::new(v[0], v[1], v[2], yaw));
        }
        let markers = c.arr(c.get(item, "marker_positions")?, "marker_positions")?;
        let marker = c.triple(
            markers
                .last()
                .ok_or_else(|| c.err("marker_positions", "expected at least one position"))?,
            "marker_positions[-1]",
        )?;
        let targets = c.arr(c.get(item, "target_positions")?, "target_positions")?;
        let goal = c.triple(
            targets
                .last()
                .ok_or_else(|| c.err("target_positions", "expected at least one position"))?,
            "target_positions[-1]",
        )?;
        let marker_to_target = c.num(
            c.get(item, "dist_marker_to_target")?,
            "dist_marker_to_target",
        )?;
        if marker_to_target > opts.max_marker_to_target {
            dropped.push((
                id,
                format!("marker {marker_to_target:.1} m from the target"),
            ));
            continue;
        }
        let split = match &opts.split {
            Some(s) => s.clone(),
            None => c.string(c.get(item, "split")?, "split")?.replace('_', "-"),
        };
        // CityNav's interpolated trajectory: the human path plus the marker,
        // resampled every 5 m, keeping points more than 5 m apart.
        let start = poses[0];
        let mut extended: Vec<[f64; 3]> = poses.iter().map(|p| p.xyz()).collect();
        extended.push(marker);
        let mut interpolated = vec![start.xyz()];
        for w in extended.windows(2) {
            for p in straight_line_trajectory(w[0], w[1], 5.0) {
                let last = *interpolated.last().unwrap_or(&p);
                let d = ((last[0] - p[0]).powi(2)
                    + (last[1] - p[1]).powi(2)
                    + (last[2] - p[2]).powi(2))
                .sqrt();
                if d > 5.0 {
                    interpolated.push(p);
                }
            }
        }
        let params = TeacherParams {
            lookahead: 1,
            ..TeacherParams::default()
        };
        let Some((actions, teacher_path)) =
            citynav_teacher(&start, &interpolated, &params, opts.max_teacher_actions)
        else {
            dropped.push((
                id,
                format!(
                    "teacher needs more than {} actions",
                    opts.max_teacher_actions
                ),
            ));
            continue;
        };
        let d2 = geom::dist(start.xy(), [goal[0], goal[1]]);
        let mid = [(start.x + goal[0]) / 2.0, (start.y + goal[1]) / 2.0];
        episodes.push(Episode {
            id,
            split,
            world: WorldRef::External { map_name },
            difficulty: Some(file_difficulty.unwrap_or_else(|| Difficulty::from_distance(d2))),
            instruction: description.clone(),
            target: EpisodeTarget {
                object_id: None,
                category: None,
                attributes: None,
                description,
                polygon: vec![],
                position: goal,
            },
            landmark_ids: vec![],
            landmark_names: vec![],
            surroundings_ids: vec![],
            start_goal_distance_m: d2,
            avdn: None,
            citynav: Some(CityNavTask {
                start,
                goal,
                teacher_actions: actions.iter().map(|a: &CityNavAction| a.index()).collect(),
                teacher_path,
                map_region: MapRegion {
                    x_min: mid[0] - 205.0,
                    y_max: mid[1] + 205.0,
                },
                ground_level: opts.ground_level,
                max_steps: 200,
            }),
        });
    }
    Ok(CityNavImport { episodes, dropped })
}
