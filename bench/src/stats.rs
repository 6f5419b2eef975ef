//! Medians and the per-stage summary of a set of step timings.
//!
//! A step's stages come from `Decision.timings` (aeronav) or the Python reference's identically named
//! timers. Each stage is a graph run, a plugin call or glue; whatever the total has beyond the named
//! stages is glue too (`glue_unattributed`).

use serde::{Deserialize, Serialize};

/// Median of `values` (the mean of the two middle values for an even count); `None` when empty.
pub fn median(values: &[f64]) -> Option<f64> {
    if values.is_empty() {
        return None;
    }
    let mut v: Vec<f64> = values.to_vec();
    v.sort_by(f64::total_cmp);
    let n = v.len();
    Some(if n % 2 == 1 {
        v[n / 2]
    } else {
        (v[n / 2 - 1] + v[n / 2]) / 2.0
    })
}

pub fn mean(values: &[f64]) -> Option<f64> {
    (!values.is_empty()).then(|| values.iter().sum::<f64>() / values.len() as f64)
}

#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum StageKind {
    Graph,
    Plugin,
    Glue,
}

/// What a stage name of `Decision.timings` measures.
pub fn stage_kind(name: &str) -> StageKind {
    match name {
        "hstf" | "sta" | "pnaq" | "action_grouping" => StageKind::Plugin,
        n if n.starts_with("glue") => StageKind::Glue,
        _ => StageKind::Graph,
    }
}

/// One step's timings: named stages and the total, in milliseconds.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct StepTiming {
    /// 0-based world step.
    pub step: usize,
    pub stages: Vec<(String, f64)>,
    pub total_ms: f64,
}

impl StepTiming {
    pub fn stage(&self, name: &str) -> f64 {
        self.stages
            .iter()
            .filter(|(s, _)| s == name)
            .map(|(_, t)| t)
            .sum()
    }

    pub fn unattributed_ms(&self) -> f64 {
        (self.total_ms - self.stages.iter().map(|(_, t)| t).sum::<f64>()).max(0.0)
    }

    /// Plugin calls plus glue (named glue stages and the unattributed rest).
    pub fn plugins_and_glue_ms(&self) -> f64 {
        self.stages
            .iter()
            .filter(|(s, _)| stage_kind(s) != StageKind::Graph)
            .map(|(_, t)| t)
            .sum::<f64>()
            + self.unattributed_ms()
    }
}

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct StageSummary {
    pub name: String,
    pub kind: StageKind,
    pub median_ms: f64,
    /// Means add up to the mean total, medians need not.
    pub mean_ms: f64,
}

/// Per-stage medians and means over a set of steps.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct StepSummary {
    pub samples: usize,
    pub median_total_ms: f64,
    pub mean_total_ms: f64,
    pub min_total_ms: f64,
    pub stages: Vec<StageSummary>,
    /// Σ(plugins + glue) / Σ total over the samples.
    pub plugins_and_glue_share: f64,
}

impl StepSummary {
    /// `None` when there are no samples.
    pub fn of(steps: &[StepTiming]) -> Option<StepSummary> {
        if steps.is_empty() {
            return None;
        }
        let mut names: Vec<String> = Vec::new();
        for s in steps {
            for (n, _) in &s.stages {
                if !names.contains(n) {
                    names.push(n.clone());
                }
            }
        }
        names.push("glue_unattributed".into());
        let stages = names
            .iter()
            .map(|name| {
                let v: Vec<f64> = steps
                    .iter()
                    .map(|s| {
                        if name == "glue_unattributed" {
                            s.unattributed_ms()
                        } else {
                            s.stage(name)
                        }
                    })
                    .collect();
                StageSummary {
                    name: name.clone(),
                    kind: stage_kind(name),
                    median_ms: median(&v).unwrap_or(0.0),
                    mean_ms: mean(&v).unwrap_or(0.0),
                }
            })
            .collect();
        let totals: Vec<f64> = steps.iter().map(|s| s.total_ms).collect();
        let sum_total: f64 = totals.iter().sum();
        let sum_pg: f64 = steps.iter().map(StepTiming::plugins_and_glue_ms).sum();
        Some(StepSummary {
            samples: steps.len(),
            median_total_ms: median(&totals).unwrap_or(0.0),
            mean_total_ms: mean(&totals).unwrap_or(0.0),
            min_total_ms: totals.iter().copied().fold(f64::INFINITY, f64::min),
            stages,
            plugins_and_glue_share: if sum_total > 0.0 {
                sum_pg / sum_total
            } else {
                0.0
            },
        })
    }

    pub fn stage_median(&self, name: &str) -> f64 {
        self.stages
            .iter()
            .find(|s| s.name == name)
            .map_or(0.0, |s| s.median_ms)
    }
}

/// a / b when both are known and b is positive.
pub fn ratio(a: Option<f64>, b: Option<f64>) -> Option<f64> {
    match (a, b) {
        (Some(a), Some(b)) if b > 0.0 => Some(a / b),
        _ => None,
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn medians_of_odd_and_even_counts() {
        assert_eq!(median(&[3.0, 1.0, 2.0]), Some(2.0));
        assert_eq!(median(&[4.0, 1.0, 3.0, 2.0]), Some(2.5));
        assert_eq!(median(&[]), None);
    }

    #[test]
    fn summary_splits_graphs_plugins_and_glue() {
        let step = |total: f64, hstf: f64| StepTiming {
            step: 0,
            stages: vec![
                ("vision".into(), 10.0),
                ("hstf".into(), hstf),
                ("glue_map".into(), 0.5),
            ],
            total_ms: total,
        };
        // Unattributed: 12 − 10 − 1 − 0.5 = 0.5 and 13 − 10 − 2 − 0.5 = 0.5.
        let s = StepSummary::of(&[step(12.0, 1.0), step(13.0, 2.0)]).unwrap();
        assert_eq!(s.samples, 2);
        assert_eq!(s.median_total_ms, 12.5);
        assert_eq!(s.stage_median("hstf"), 1.5);
        assert_eq!(s.stage_median("glue_unattributed"), 0.5);
        // (1 + 0.5 + 0.5 + 2 + 0.5 + 0.5) / 25
        assert!((s.plugins_and_glue_share - 5.0 / 25.0).abs() < 1e-12);
        let kinds: Vec<StageKind> = s.stages.iter().map(|s| s.kind).collect();
        assert_eq!(
            kinds,
            [
                StageKind::Graph,
                StageKind::Plugin,
                StageKind::Glue,
                StageKind::Glue
            ]
        );
        let mean_sum: f64 = s.stages.iter().map(|s| s.mean_ms).sum();
        assert!((mean_sum - s.mean_total_ms).abs() < 1e-12);
    }
}
