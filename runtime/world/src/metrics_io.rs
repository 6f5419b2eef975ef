//! Reading trajectories as JSON lines and writing the metrics report
//! (`aeronav metrics`). The line format is documented in the crate README.
//!
//! Every line must parse; a bad line is an error that names its line number
//! and the offending field, and no line is skipped (blank lines included).

use std::path::Path;
use std::str::FromStr;

use serde_json::Value;

use crate::error::WorldError;
use crate::geom::{Point, Quad};
use crate::metrics::{
    avdn_scores, avdn_summary, citynav_scores, citynav_summary, group_by_bins, AvdnScores,
    CityNavConvention, CityNavScores, CITYNAV_SUCCESS_DISTANCE,
};
use crate::pose::{AvdnPose, CityNavPose};

/// The metric convention of `aeronav metrics --convention`.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum Convention {
    Avdn,
    CityNav(CityNavConvention),
}

impl FromStr for Convention {
    type Err = WorldError;
    fn from_str(s: &str) -> Result<Self, Self::Err> {
        match s {
            "avdn" => Ok(Convention::Avdn),
            "citynav-vlnce" => Ok(Convention::CityNav(CityNavConvention::Vlnce)),
            "citynav-mgp" => Ok(Convention::CityNav(CityNavConvention::GoalPredictor)),
            other => Err(WorldError::InvalidArgument {
                what: "metrics convention".into(),
                expected: "avdn, citynav-vlnce or citynav-mgp".into(),
                found: other.into(),
            }),
        }
    }
}

/// Optional bookkeeping fields every line may carry.
#[derive(Clone, Debug, PartialEq, Default)]
pub struct LineMeta {
    pub id: String,
    pub split: Option<String>,
    pub difficulty: Option<String>,
    /// Questions the navigator asked (online dialogue).
    pub questions: Option<u64>,
}

/// One AVDN trajectory line.
#[derive(Clone, Debug, PartialEq)]
pub struct AvdnTrajectory {
    pub meta: LineMeta,
    pub path: Vec<AvdnPose>,
    pub goal: Quad,
}

/// One CityNav trajectory line.
#[derive(Clone, Debug, PartialEq)]
pub struct CityNavTrajectory {
    pub meta: LineMeta,
    pub path: Vec<CityNavPose>,
    pub goal: [f64; 3],
}

fn err(line: usize, field: &str, message: impl Into<String>) -> WorldError {
    WorldError::MetricsLine {
        line,
        field: field.to_string(),
        message: message.into(),
    }
}

fn kind(v: &Value) -> &'static str {
    match v {
        Value::Null => "null",
        Value::Bool(_) => "a boolean",
        Value::Number(_) => "a number",
        Value::String(_) => "a string",
        Value::Array(_) => "an array",
        Value::Object(_) => "an object",
    }
}

fn get<'a>(obj: &'a Value, key: &str, line: usize, field: &str) -> Result<&'a Value, WorldError> {
    obj.get(key).ok_or_else(|| err(line, field, "missing"))
}

fn number(v: &Value, line: usize, field: &str) -> Result<f64, WorldError> {
    match v.as_f64() {
        Some(x) if x.is_finite() => Ok(x),
        _ => Err(err(
            line,
            field,
            format!("expected a number, found {}", kind(v)),
        )),
    }
}

fn object<'a>(
    v: &'a Value,
    line: usize,
    field: &str,
) -> Result<&'a serde_json::Map<String, Value>, WorldError> {
    v.as_object().ok_or_else(|| {
        err(
            line,
            field,
            format!("expected an object, found {}", kind(v)),
        )
    })
}

fn array<'a>(v: &'a Value, line: usize, field: &str) -> Result<&'a Vec<Value>, WorldError> {
    v.as_array()
        .ok_or_else(|| err(line, field, format!("expected an array, found {}", kind(v))))
}

fn parse_meta(v: &Value, line: usize) -> Result<LineMeta, WorldError> {
    let id = match get(v, "id", line, "id")? {
        Value::String(s) => s.clone(),
        Value::Number(n) => n.to_string(),
        other => {
            return Err(err(
                line,
                "id",
                format!("expected a string, found {}", kind(other)),
            ))
        }
    };
    let opt_string = |key: &str| -> Result<Option<String>, WorldError> {
        match v.get(key) {
            None | Some(Value::Null) => Ok(None),
            Some(Value::String(s)) => Ok(Some(s.clone())),
            Some(other) => Err(err(
                line,
                key,
                format!("expected a string, found {}", kind(other)),
            )),
        }
    };
    let questions = match v.get("questions") {
        None | Some(Value::Null) => None,
        Some(q) => Some(q.as_u64().ok_or_else(|| {
            err(
                line,
                "questions",
                format!("expected a non-negative integer, found {q}"),
            )
        })?),
    };
    Ok(LineMeta {
        id,
        split: opt_string("split")?,
        difficulty: opt_string("difficulty")?,
        questions,
    })
}

fn parse_json(text: &str, line: usize) -> Result<Value, WorldError> {
    if text.trim().is_empty() {
        return Err(err(
            line,
            "(line)",
            "empty line; every line must hold one trajectory",
        ));
    }
    let v: Value = serde_json::from_str(text)
        .map_err(|e| err(line, "(line)", format!("invalid JSON: {e}")))?;
    object(&v, line, "(line)")?;
    Ok(v)
}

fn path_array(v: &Value, line: usize) -> Result<&Vec<Value>, WorldError> {
    let path = array(get(v, "path", line, "path")?, line, "path")?;
    if path.is_empty() {
        return Err(err(
            line,
            "path",
            "expected at least one pose, found an empty array",
        ));
    }
    Ok(path)
}

/// Parses one AVDN line (1-based `line` for messages).
pub fn parse_avdn_line(text: &str, line: usize) -> Result<AvdnTrajectory, WorldError> {
    let v = parse_json(text, line)?;
    let meta = parse_meta(&v, line)?;
    let mut path = Vec::new();
    for (i, p) in path_array(&v, line)?.iter().enumerate() {
        let f = |k: &str| format!("path[{i}].{k}");
        object(p, line, &format!("path[{i}]"))?;
        let side = number(get(p, "side", line, &f("side"))?, line, &f("side"))?;
        if side <= 0.0 {
            return Err(err(
                line,
                &f("side"),
                format!("expected a positive view side, found {side}"),
            ));
        }
        path.push(AvdnPose {
            x: number(get(p, "x", line, &f("x"))?, line, &f("x"))?,
            y: number(get(p, "y", line, &f("y"))?, line, &f("y"))?,
            side,
            heading: number(get(p, "heading", line, &f("heading"))?, line, &f("heading"))?,
        });
    }
    let goal = get(&v, "goal", line, "goal")?;
    object(goal, line, "goal")?;
    let corners = array(
        get(goal, "corners", line, "goal.corners")?,
        line,
        "goal.corners",
    )?;
    if corners.len() != 4 {
        return Err(err(
            line,
            "goal.corners",
            format!("expected 4 corners, found {}", corners.len()),
        ));
    }
    let mut quad: Quad = [[0.0; 2]; 4];
    for (k, c) in corners.iter().enumerate() {
        let name = format!("goal.corners[{k}]");
        let pair = array(c, line, &name)?;
        if pair.len() != 2 {
            return Err(err(
                line,
                &name,
                format!("expected [x, y], found {} values", pair.len()),
            ));
        }
        let p: Point = [
            number(&pair[0], line, &format!("{name}[0]"))?,
            number(&pair[1], line, &format!("{name}[1]"))?,
        ];
        quad[k] = p;
    }
    if crate::geom::area(&crate::geom::convex_hull(&quad)) <= 0.0 {
        return Err(err(
            line,
            "goal.corners",
            "the four corners enclose no area",
        ));
    }
    Ok(AvdnTrajectory {
        meta,
        path,
        goal: quad,
    })
}

/// Parses one CityNav line (1-based `line` for messages).
pub fn parse_citynav_line(text: &str, line: usize) -> Result<CityNavTrajectory, WorldError> {
    let v = parse_json(text, line)?;
    let meta = parse_meta(&v, line)?;
    let mut path = Vec::new();
    for (i, p) in path_array(&v, line)?.iter().enumerate() {
        let f = |k: &str| format!("path[{i}].{k}");
        object(p, line, &format!("path[{i}]"))?;
        path.push(CityNavPose {
            x: number(get(p, "x", line, &f("x"))?, line, &f("x"))?,
            y: number(get(p, "y", line, &f("y"))?, line, &f("y"))?,
            z: number(get(p, "z", line, &f("z"))?, line, &f("z"))?,
            yaw: number(get(p, "yaw", line, &f("yaw"))?, line, &f("yaw"))?,
        });
    }
    let goal = get(&v, "goal", line, "goal")?;
    object(goal, line, "goal")?;
    let g = [
        number(get(goal, "x", line, "goal.x")?, line, "goal.x")?,
        number(get(goal, "y", line, "goal.y")?, line, "goal.y")?,
        number(get(goal, "z", line, "goal.z")?, line, "goal.z")?,
    ];
    Ok(CityNavTrajectory {
        meta,
        path,
        goal: g,
    })
}

fn check_unique(
    ids: &mut Vec<(String, usize)>,
    meta: &LineMeta,
    line: usize,
) -> Result<(), WorldError> {
    if let Some((_, first)) = ids.iter().find(|(id, _)| *id == meta.id) {
        return Err(err(
            line,
            "id",
            format!("duplicate id `{}` (first on line {first})", meta.id),
        ));
    }
    ids.push((meta.id.clone(), line));
    Ok(())
}

/// Writes a flat JSON object with keys in the given order.
fn ordered_object(fields: &[(&str, Value)]) -> String {
    let parts: Vec<String> = fields
        .iter()
        .map(|(k, v)| format!("{}: {}", Value::String(k.to_string()), v))
        .collect();
    format!("{{{}}}", parts.join(", "))
}

fn num(x: f64) -> Value {
    serde_json::Number::from_f64(x)
        .map(Value::Number)
        .unwrap_or(Value::Null)
}

fn mean_questions(metas: &[&LineMeta]) -> Option<f64> {
    let qs: Vec<u64> = metas.iter().filter_map(|m| m.questions).collect();
    if qs.is_empty() {
        None
    } else {
        Some(qs.iter().sum::<u64>() as f64 / qs.len() as f64)
    }
}

/// Scores a JSON-lines document and returns the report as one JSON object
/// (a single line): `{"episodes", "SR", "OSR", "SPL", "GP"}` for AVDN and
/// `{"episodes", "NE", "SR", "OSR", "SPL"}` for CityNav (SPL = Anderson SPL),
/// rates in percent. `"questions"` (mean) is added when lines carry it,
/// `"groups"` when they carry `split` or `difficulty`, `"per_episode"` on request.
pub fn evaluate_jsonl(
    text: &str,
    convention: Convention,
    per_episode: bool,
) -> Result<String, WorldError> {
    let mut ids = Vec::new();
    match convention {
        Convention::Avdn => {
            let mut rows: Vec<(LineMeta, AvdnScores)> = Vec::new();
            for (k, l) in text.lines().enumerate() {
                let t = parse_avdn_line(l, k + 1)?;
                check_unique(&mut ids, &t.meta, k + 1)?;
                let s =
                    avdn_scores(&t.path, &t.goal).map_err(|e| err(k + 1, "path", e.to_string()))?;
                rows.push((t.meta, s));
            }
            if rows.is_empty() {
                return Err(err(0, "(file)", "no trajectories"));
            }
            let scores: Vec<AvdnScores> = rows.iter().map(|r| r.1.clone()).collect();
            let sum = avdn_summary(&scores);
            let mut fields: Vec<(&str, Value)> = vec![
                ("episodes", Value::from(sum.episodes)),
                ("SR", num(sum.sr)),
                ("OSR", num(sum.osr)),
                ("SPL", num(sum.spl)),
                ("GP", num(sum.gp)),
            ];
            let metas: Vec<&LineMeta> = rows.iter().map(|r| &r.0).collect();
            if let Some(q) = mean_questions(&metas) {
                fields.push(("questions", num(q)));
            }
            if rows
                .iter()
                .any(|r| r.0.split.is_some() || r.0.difficulty.is_some())
            {
                let groups = group_by_bins(
                    rows.iter()
                        .map(|(m, s)| (m.split.as_deref(), m.difficulty.as_deref(), s.clone())),
                );
                let list: Vec<Value> = groups
                    .into_iter()
                    .map(|((split, diff), ss)| {
                        let g = avdn_summary(&ss);
                        serde_json::json!({"split": split, "difficulty": diff, "episodes": g.episodes,
                            "SR": g.sr, "OSR": g.osr, "SPL": g.spl, "GP": g.gp})
                    })
                    .collect();
                fields.push(("groups", Value::Array(list)));
            }
            if per_episode {
                let list: Vec<Value> = rows
                    .iter()
                    .map(|(m, s)| {
                        serde_json::json!({"id": m.id, "success": s.success, "oracle_success": s.oracle_success,
                            "SPL": 100.0 * s.spl, "GP": s.gp, "IoU": s.final_iou,
                            "path_length": s.path_length, "gt_net": s.gt_net})
                    })
                    .collect();
                fields.push(("per_episode", Value::Array(list)));
            }
            Ok(ordered_object(&fields))
        }
        Convention::CityNav(conv) => {
            let mut rows: Vec<(LineMeta, CityNavScores)> = Vec::new();
            for (k, l) in text.lines().enumerate() {
                let t = parse_citynav_line(l, k + 1)?;
                check_unique(&mut ids, &t.meta, k + 1)?;
                let positions: Vec<[f64; 3]> = t.path.iter().map(|p| p.xyz()).collect();
                let s = citynav_scores(&positions, t.goal, conv, CITYNAV_SUCCESS_DISTANCE)
                    .map_err(|e| err(k + 1, "path", e.to_string()))?;
                rows.push((t.meta, s));
            }
            if rows.is_empty() {
                return Err(err(0, "(file)", "no trajectories"));
            }
            let scores: Vec<CityNavScores> = rows.iter().map(|r| r.1).collect();
            let sum = citynav_summary(&scores);
            let mut fields: Vec<(&str, Value)> = vec![
                ("episodes", Value::from(sum.episodes)),
                ("NE", num(sum.ne)),
                ("SR", num(sum.sr)),
                ("OSR", num(sum.osr)),
                ("SPL", num(sum.spl)),
            ];
            let metas: Vec<&LineMeta> = rows.iter().map(|r| &r.0).collect();
            if let Some(q) = mean_questions(&metas) {
                fields.push(("questions", num(q)));
            }
            if rows
                .iter()
                .any(|r| r.0.split.is_some() || r.0.difficulty.is_some())
            {
                let groups = group_by_bins(
                    rows.iter()
                        .map(|(m, s)| (m.split.as_deref(), m.difficulty.as_deref(), *s)),
                );
                let list: Vec<Value> = groups
                    .into_iter()
                    .map(|((split, diff), ss)| {
                        let g = citynav_summary(&ss);
                        serde_json::json!({"split": split, "difficulty": diff, "episodes": g.episodes,
                            "NE": g.ne, "SR": g.sr, "OSR": g.osr, "SPL": g.spl})
                    })
                    .collect();
                fields.push(("groups", Value::Array(list)));
            }
            if per_episode {
                let list: Vec<Value> = rows
                    .iter()
                    .map(|(m, s)| {
                        serde_json::json!({"id": m.id, "NE": s.ne, "success": s.success,
                            "oracle_success": s.oracle_success, "SPL": 100.0 * s.spl,
                            "oracle_distance": s.oracle_distance, "path_length": s.path_length,
                            "straight_distance": s.straight_distance})
                    })
                    .collect();
                fields.push(("per_episode", Value::Array(list)));
            }
            Ok(ordered_object(&fields))
        }
    }
}

/// [`evaluate_jsonl`] on a file; errors name the file.
pub fn evaluate_file(
    path: &Path,
    convention: Convention,
    per_episode: bool,
) -> Result<String, WorldError> {
    let text = std::fs::read_to_string(path).map_err(|e| WorldError::io(path, e))?;
    evaluate_jsonl(&text, convention, per_episode).map_err(|e| WorldError::Format {
        path: path.display().to_string(),
        message: e.to_string(),
    })
}

/// The papers' markdown tables for a JSON-lines document: for AVDN one row
/// (`model`) with SPL / SR / GP / OSR per split; for CityNav the difficulty
/// table (NE / SR / OSR / Anderson SPL per bin) and the "All" table, one row
/// per split. Lines without `split` count as split "All".
pub fn table_jsonl(text: &str, convention: Convention, model: &str) -> Result<String, WorldError> {
    let mut ids = Vec::new();
    match convention {
        Convention::Avdn => {
            let mut rows: Vec<(LineMeta, AvdnScores)> = Vec::new();
            for (k, l) in text.lines().enumerate() {
                let t = parse_avdn_line(l, k + 1)?;
                check_unique(&mut ids, &t.meta, k + 1)?;
                let s =
                    avdn_scores(&t.path, &t.goal).map_err(|e| err(k + 1, "path", e.to_string()))?;
                rows.push((t.meta, s));
            }
            if rows.is_empty() {
                return Err(err(0, "(file)", "no trajectories"));
            }
            let groups = group_by_bins(
                rows.iter()
                    .map(|(m, s)| (m.split.as_deref(), None, s.clone())),
            );
            let names: Vec<String> = groups
                .iter()
                .map(|((split, _), _)| split.clone().unwrap_or_else(|| "All".into()))
                .collect();
            let cells: Vec<Option<crate::metrics::AvdnSummary>> = groups
                .iter()
                .map(|(_, ss)| Some(avdn_summary(ss)))
                .collect();
            let names_ref: Vec<&str> = names.iter().map(String::as_str).collect();
            Ok(crate::metrics::avdn_table(&names_ref, &[(model, cells)]))
        }
        Convention::CityNav(conv) => {
            let mut rows: Vec<(LineMeta, CityNavScores)> = Vec::new();
            for (k, l) in text.lines().enumerate() {
                let t = parse_citynav_line(l, k + 1)?;
                check_unique(&mut ids, &t.meta, k + 1)?;
                let positions: Vec<[f64; 3]> = t.path.iter().map(|p| p.xyz()).collect();
                let s = citynav_scores(&positions, t.goal, conv, CITYNAV_SUCCESS_DISTANCE)
                    .map_err(|e| err(k + 1, "path", e.to_string()))?;
                rows.push((t.meta, s));
            }
            if rows.is_empty() {
                return Err(err(0, "(file)", "no trajectories"));
            }
            let by_split = group_by_bins(
                rows.iter()
                    .map(|(m, s)| (m.split.as_deref(), None, (m.difficulty.clone(), *s))),
            );
            let mut bins_rows = Vec::new();
            let mut all_rows = Vec::new();
            let mut labels = Vec::new();
            for ((split, _), items) in &by_split {
                labels.push(split.clone().unwrap_or_else(|| "All".into()));
                let bin = |name: &str| -> Option<crate::metrics::CityNavSummary> {
                    let ss: Vec<CityNavScores> = items
                        .iter()
                        .filter(|(d, _)| d.as_deref().is_some_and(|d| d.eq_ignore_ascii_case(name)))
                        .map(|(_, s)| *s)
                        .collect();
                    (!ss.is_empty()).then(|| citynav_summary(&ss))
                };
                bins_rows.push([bin("easy"), bin("medium"), bin("hard")]);
                let all: Vec<CityNavScores> = items.iter().map(|(_, s)| *s).collect();
                all_rows.push(citynav_summary(&all));
            }
            let b: Vec<(&str, &str, [Option<crate::metrics::CityNavSummary>; 3])> = labels
                .iter()
                .zip(&bins_rows)
                .map(|(l, r)| (l.as_str(), model, *r))
                .collect();
            let a: Vec<(&str, &str, crate::metrics::CityNavSummary)> = labels
                .iter()
                .zip(&all_rows)
                .map(|(l, r)| (l.as_str(), model, *r))
                .collect();
            Ok(format!(
                "{}\n{}",
                crate::metrics::citynav_bins_table(&b),
                crate::metrics::citynav_all_table(&a)
            ))
        }
    }
}
