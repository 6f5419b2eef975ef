//! Navigation metrics exactly as the benchmarks' evaluation code computes them.
//!
//! **AVDN** (`Aerial-Vision-and-Dialog-Navigation/src/env.py`, `_eval_item`):
//! each pose's view is a square; IoU is the intersection area of the view and
//! the goal view divided by the area of the convex hull of all eight corners
//! (not a true union). Success needs IoU ≥ 0.4 at the final pose, the goal
//! centre strictly inside the final view and the final view centre strictly
//! inside the goal view. OSR: some pose has IoU > 0.4. SPL = S · gt_net /
//! max(path_len, gt_net, 0.01) with gt_net the straight start→goal distance
//! and path_len the summed distance between consecutive view centres. GP =
//! gt_net − ‖final centre − goal centre‖. All in metres, 2D.
//!
//! **CityNav VLN-CE** (`vlnce/evaluate.py`): NE is the 3D final distance,
//! success is NE < 20 m, OSR is the minimum 2D distance over the path ≤ 20 m.
//! **CityNav goal predictor** (`gsamllavanav/evaluate.py`): NE is 2D, success
//! is NE ≤ 20 m, OSR 2D ≤ 20 m. Neither codebase computes SPL; both
//! conventions here report Anderson et al.'s SPL = S · ℓ / max(p, ℓ), with ℓ
//! the straight start→goal distance and p the path length in the dimension of
//! that convention's NE (3D for VLN-CE, 2D for the goal predictor), labelled
//! "Anderson SPL". When ℓ = p = 0 a successful episode scores 1.
//!
//! Differences from the AVDN code that cannot matter for valid input, stated
//! for completeness: each quadrilateral's convex hull is used for the
//! containment tests too (the code builds a raw `Polygon`, equal for a proper
//! square); a degenerate union (zero area) gives IoU 0 where the code would
//! divide by zero; GP uses the goal view centre where the code uses the
//! second-to-last ground-truth waypoint (the destination area in ANDH-Full).

use std::collections::BTreeMap;

use serde::{Deserialize, Serialize};

use crate::error::WorldError;
use crate::geom::{self, Point, Quad};
use crate::pose::AvdnPose;

/// AVDN's success threshold on the final IoU (≥) and oracle threshold (>).
pub const AVDN_IOU_THRESHOLD: f64 = 0.4;
/// CityNav's success distance in metres.
pub const CITYNAV_SUCCESS_DISTANCE: f64 = 20.0;

/// AVDN's IoU: intersection over the convex hull of both quadrilaterals' corners.
pub fn avdn_iou(view: &[Point], goal: &[Point]) -> f64 {
    let hv = geom::convex_hull(view);
    let hg = geom::convex_hull(goal);
    if hv.len() < 3 || hg.len() < 3 {
        return 0.0;
    }
    let inter = geom::area(&geom::clip_convex(&hv, &hg));
    if inter <= 0.0 {
        return 0.0;
    }
    let mut all = view.to_vec();
    all.extend_from_slice(goal);
    let union = geom::area(&geom::convex_hull(&all));
    if union <= 0.0 {
        return 0.0;
    }
    inter / union
}

/// Per-episode AVDN scores.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct AvdnScores {
    pub success: bool,
    pub oracle_success: bool,
    /// In [0, 1].
    pub spl: f64,
    /// Goal progress in metres.
    pub gp: f64,
    pub final_iou: f64,
    /// IoU of every pose's view with the goal view.
    pub ious: Vec<f64>,
    pub path_length: f64,
    pub gt_net: f64,
    pub final_distance: f64,
}

/// Scores one AVDN trajectory. `path` starts at the episode's start view.
pub fn avdn_scores(path: &[AvdnPose], goal: &Quad) -> Result<AvdnScores, WorldError> {
    let Some(last) = path.last() else {
        return Err(WorldError::InvalidArgument {
            what: "AVDN path".into(),
            expected: "at least one pose".into(),
            found: "an empty path".into(),
        });
    };
    let goal_centre = geom::mean(goal);
    let ious: Vec<f64> = path.iter().map(|p| avdn_iou(&p.corners(), goal)).collect();
    let path_length: f64 = path
        .windows(2)
        .map(|w| geom::dist(w[0].centre(), w[1].centre()))
        .fold(0.0, |a, b| a + b);
    let gt_net = geom::dist(path[0].centre(), goal_centre);
    let final_distance = geom::dist(last.centre(), goal_centre);
    let final_iou = *ious.last().unwrap_or(&0.0);
    let success = final_iou >= AVDN_IOU_THRESHOLD
        && geom::convex_contains_strict(&last.corners(), goal_centre)
        && geom::convex_contains_strict(goal, last.centre());
    let oracle_success = ious.iter().any(|&v| v > AVDN_IOU_THRESHOLD);
    let spl = if success {
        gt_net / path_length.max(gt_net).max(0.01)
    } else {
        0.0
    };
    Ok(AvdnScores {
        success,
        oracle_success,
        spl,
        gp: gt_net - final_distance,
        final_iou,
        ious,
        path_length,
        gt_net,
        final_distance,
    })
}

/// Averages over episodes; rates in percent.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub struct AvdnSummary {
    pub episodes: usize,
    #[serde(rename = "SR")]
    pub sr: f64,
    #[serde(rename = "OSR")]
    pub osr: f64,
    #[serde(rename = "SPL")]
    pub spl: f64,
    #[serde(rename = "GP")]
    pub gp: f64,
}

pub fn avdn_summary(scores: &[AvdnScores]) -> AvdnSummary {
    let n = scores.len().max(1) as f64;
    AvdnSummary {
        episodes: scores.len(),
        sr: 100.0 * scores.iter().filter(|s| s.success).count() as f64 / n,
        osr: 100.0 * scores.iter().filter(|s| s.oracle_success).count() as f64 / n,
        spl: 100.0 * scores.iter().map(|s| s.spl).fold(0.0, |a, b| a + b) / n,
        gp: scores.iter().map(|s| s.gp).fold(0.0, |a, b| a + b) / n,
    }
}

/// Which CityNav evaluator to follow.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum CityNavConvention {
    /// `citynav-vlnce`: NE 3D, success NE < d, OSR min 2D ≤ d.
    Vlnce,
    /// `citynav-mgp` (map goal predictor): NE 2D, success NE ≤ d, OSR min 2D ≤ d.
    GoalPredictor,
}

impl CityNavConvention {
    pub fn name(self) -> &'static str {
        match self {
            CityNavConvention::Vlnce => "citynav-vlnce",
            CityNavConvention::GoalPredictor => "citynav-mgp",
        }
    }
}

/// Per-episode CityNav scores.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub struct CityNavScores {
    /// Navigation error in metres (3D or 2D by convention).
    pub ne: f64,
    pub success: bool,
    pub oracle_success: bool,
    /// Anderson SPL in [0, 1].
    pub spl: f64,
    /// Minimum 2D distance to the goal over the path.
    pub oracle_distance: f64,
    /// Path length in the convention's dimension.
    pub path_length: f64,
    /// Straight start→goal distance in the convention's dimension.
    pub straight_distance: f64,
}

fn d2(a: [f64; 3], b: [f64; 3]) -> f64 {
    (a[0] - b[0]).hypot(a[1] - b[1])
}

fn d3(a: [f64; 3], b: [f64; 3]) -> f64 {
    ((a[0] - b[0]).powi(2) + (a[1] - b[1]).powi(2) + (a[2] - b[2]).powi(2)).sqrt()
}

/// Scores one CityNav trajectory of positions (the start first).
pub fn citynav_scores(
    path: &[[f64; 3]],
    goal: [f64; 3],
    convention: CityNavConvention,
    success_distance: f64,
) -> Result<CityNavScores, WorldError> {
    let (Some(first), Some(last)) = (path.first(), path.last()) else {
        return Err(WorldError::InvalidArgument {
            what: "CityNav path".into(),
            expected: "at least one pose".into(),
            found: "an empty path".into(),
        });
    };
    let dist = match convention {
        CityNavConvention::Vlnce => d3,
        CityNavConvention::GoalPredictor => d2,
    };
    let ne = dist(*last, goal);
    let success = match convention {
        CityNavConvention::Vlnce => ne < success_distance,
        CityNavConvention::GoalPredictor => ne <= success_distance,
    };
    let oracle_distance = path
        .iter()
        .map(|p| d2(*p, goal))
        .fold(f64::INFINITY, f64::min);
    let path_length = path
        .windows(2)
        .map(|w| dist(w[0], w[1]))
        .fold(0.0, |a, b| a + b);
    let straight = dist(*first, goal);
    let spl = if !success {
        0.0
    } else if path_length.max(straight) > 0.0 {
        straight / path_length.max(straight)
    } else {
        1.0
    };
    Ok(CityNavScores {
        ne,
        success,
        oracle_success: oracle_distance <= success_distance,
        spl,
        oracle_distance,
        path_length,
        straight_distance: straight,
    })
}

/// Averages over episodes; rates and SPL in percent, NE in metres.
#[derive(Clone, Copy, Debug, PartialEq, Serialize, Deserialize)]
pub struct CityNavSummary {
    pub episodes: usize,
    #[serde(rename = "NE")]
    pub ne: f64,
    #[serde(rename = "SR")]
    pub sr: f64,
    #[serde(rename = "OSR")]
    pub osr: f64,
    /// Anderson SPL (percent).
    #[serde(rename = "SPL")]
    pub spl: f64,
}

pub fn citynav_summary(scores: &[CityNavScores]) -> CityNavSummary {
    let n = scores.len().max(1) as f64;
    CityNavSummary {
        episodes: scores.len(),
        ne: scores.iter().map(|s| s.ne).fold(0.0, |a, b| a + b) / n,
        sr: 100.0 * scores.iter().filter(|s| s.success).count() as f64 / n,
        osr: 100.0 * scores.iter().filter(|s| s.oracle_success).count() as f64 / n,
        spl: 100.0 * scores.iter().map(|s| s.spl).fold(0.0, |a, b| a + b) / n,
    }
}

/// A (split, difficulty) key; `None` means the line did not say.
pub type BinKey = (Option<String>, Option<String>);

/// Groups items by (split, difficulty) in a stable (sorted) order; `None`
/// keys mean "not given".
pub fn group_by_bins<'a, T>(
    items: impl IntoIterator<Item = (Option<&'a str>, Option<&'a str>, T)>,
) -> Vec<(BinKey, Vec<T>)> {
    let mut map: BTreeMap<BinKey, Vec<T>> = BTreeMap::new();
    for (split, diff, item) in items {
        map.entry((split.map(str::to_string), diff.map(str::to_string)))
            .or_default()
            .push(item);
    }
    map.into_iter().collect()
}

fn fmt_or_dash(v: Option<f64>, decimals: usize) -> String {
    match v {
        Some(x) => format!("{x:.decimals$}"),
        None => "–".into(),
    }
}

/// An AVDN results table in the AerialVLA papers' layout: one row per model,
/// SPL / SR / GP / OSR per split, in the order the splits are given.
pub fn avdn_table(splits: &[&str], rows: &[(&str, Vec<Option<AvdnSummary>>)]) -> String {
    let mut s = String::from("| Model |");
    for sp in splits {
        s.push_str(&format!(" {sp} SPL↑ | {sp} SR↑ | {sp} GP↑ | {sp} OSR↑ |"));
    }
    s.push_str("\n|---|");
    for _ in splits {
        s.push_str("---:|---:|---:|---:|");
    }
    s.push('\n');
    for (model, cells) in rows {
        s.push_str(&format!("| {model} |"));
        for k in 0..splits.len() {
            let c = cells.get(k).copied().flatten();
            s.push_str(&format!(
                " {} | {} | {} | {} |",
                fmt_or_dash(c.map(|c| c.spl), 1),
                fmt_or_dash(c.map(|c| c.sr), 1),
                fmt_or_dash(c.map(|c| c.gp), 1),
                fmt_or_dash(c.map(|c| c.osr), 1),
            ));
        }
        s.push('\n');
    }
    s
}

/// A CityNav table by difficulty bin in the map-grounded VLM paper's layout
/// (Table 5): NE / SR / OSR per bin, plus Anderson SPL (labelled as such).
pub fn citynav_bins_table(rows: &[(&str, &str, [Option<CityNavSummary>; 3])]) -> String {
    let mut s = String::from("| Split | Model |");
    for bin in ["Easy", "Medium", "Hard"] {
        s.push_str(&format!(
            " {bin} NE↓ | {bin} SR↑ | {bin} OSR↑ | {bin} Anderson SPL↑ |"
        ));
    }
    s.push_str("\n|---|---|");
    for _ in 0..3 {
        s.push_str("---:|---:|---:|---:|");
    }
    s.push('\n');
    for (split, model, bins) in rows {
        s.push_str(&format!("| {split} | {model} |"));
        for c in bins {
            s.push_str(&format!(
                " {} | {} | {} | {} |",
                fmt_or_dash(c.map(|c| c.ne), 2),
                fmt_or_dash(c.map(|c| c.sr), 2),
                fmt_or_dash(c.map(|c| c.osr), 2),
                fmt_or_dash(c.map(|c| c.spl), 2),
            ));
        }
        s.push('\n');
    }
    s
}

/// The "All" CityNav table (Table 5, lower part).
pub fn citynav_all_table(rows: &[(&str, &str, CityNavSummary)]) -> String {
    let mut s = String::from("| Split (All) | Model | NE↓ | SR↑ | OSR↑ | Anderson SPL↑ |\n|---|---|---:|---:|---:|---:|\n");
    for (split, model, c) in rows {
        s.push_str(&format!(
            "| {split} | {model} | {:.2} | {:.2} | {:.2} | {:.2} |\n",
            c.ne, c.sr, c.osr, c.spl
        ));
    }
    s
}

#[cfg(test)]
mod tests {
    use super::*;

    fn square(cx: f64, cy: f64, side: f64) -> Quad {
        AvdnPose::new(cx, cy, side, 0.0).corners()
    }

    #[test]
    fn iou_uses_the_hull_not_the_union() {
        // Two 40 m squares offset by 20 m: intersection 800, hull 2400, union 2400.
        let a = square(0.0, 0.0, 40.0);
        let b = square(20.0, 0.0, 40.0);
        assert!((avdn_iou(&a, &b) - 1.0 / 3.0).abs() < 1e-12);
        // Diagonal offset: intersection 20×20 = 400; hull of the two squares
        // = 60×60 − 2 corner triangles of 20×20/2 = 3600 − 400 = 3200; a true
        // union would be 2800.
        let c = square(20.0, 20.0, 40.0);
        assert!((avdn_iou(&a, &c) - 400.0 / 3200.0).abs() < 1e-12);
        // Disjoint and touching squares score 0.
        assert_eq!(avdn_iou(&a, &square(100.0, 0.0, 40.0)), 0.0);
        assert_eq!(avdn_iou(&a, &square(40.0, 0.0, 40.0)), 0.0);
    }

    #[test]
    fn tables_have_the_papers_columns() {
        let s = AvdnSummary {
            episodes: 2,
            sr: 50.0,
            osr: 100.0,
            spl: 40.0,
            gp: 12.5,
        };
        let t = avdn_table(
            &["Seen Validation", "Unseen Validation"],
            &[("ours", vec![Some(s), None])],
        );
        assert!(t.contains("Seen Validation SPL↑"));
        assert!(t.contains("| ours | 40.0 | 50.0 | 12.5 | 100.0 | – | – | – | – |"));
        let c = CityNavSummary {
            episodes: 1,
            ne: 10.0,
            sr: 100.0,
            osr: 100.0,
            spl: 80.0,
        };
        let t = citynav_all_table(&[("Test Unseen", "ours", c)]);
        assert!(t.contains("Anderson SPL"));
        assert!(t.contains("| Test Unseen | ours | 10.00 | 100.00 | 100.00 | 80.00 |"));
    }
}
