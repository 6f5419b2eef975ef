//! Evaluation over a split: many episodes, optionally one shard of them, scored and tabulated in
//! the papers' layouts; shards merge into exactly the report of one run.

use std::collections::BTreeMap;
use std::sync::Arc;

use aeronav_core::navigator::{Navigator, PipelineKind};
use aeronav_world::metrics::{
    avdn_summary, avdn_table, citynav_all_table, citynav_bins_table, citynav_summary, AvdnSummary,
    CityNavSummary,
};
use aeronav_world::{generate_split, Split, SplitOptions, World};
use serde::{Deserialize, Serialize};

use crate::baselines::{run_baseline_episode, Baseline};
use crate::{run_episode, CommanderChoice, Result, Scores, SimError};

/// Generic questions a pilot would ask about where to fly, for evaluations that ask without the
/// decoder (`--questions fixed`); the oracle commander answers each with the direction and the
/// distance to the goal (or tells the drone to stop when it is there).
pub const PILOT_QUESTIONS: [&str; 4] = [
    "Which way should I go, and how far is it?",
    "Where is the destination from my current position?",
    "How far is the destination, and in which direction?",
    "Where should I fly next?",
];

#[derive(Debug, Clone, Serialize, Deserialize, PartialEq)]
pub struct EpisodeSummary {
    /// Position of the episode in the split's generated order.
    pub index: usize,
    pub id: String,
    pub difficulty: Option<String>,
    pub success: bool,
    pub questions: usize,
    pub steps: usize,
    pub scores: Scores,
}

impl PartialEq for Scores {
    fn eq(&self, other: &Self) -> bool {
        serde_json::to_value(self).ok() == serde_json::to_value(other).ok()
    }
}

#[derive(Debug, Clone, Serialize, Deserialize, PartialEq)]
pub struct EvalReport {
    pub pipeline: PipelineKind,
    pub split: String,
    pub commander: String,
    /// Episodes of the split considered (before sharding).
    pub episodes_requested: usize,
    /// `[i, n]` when this report is shard i of n.
    pub shard: Option<[usize; 2]>,
    /// How the runs were configured (bundle, baseline, question source, plugin overrides…), as the
    /// host describes it: reports merge only when they agree.
    #[serde(default)]
    pub settings: BTreeMap<String, String>,
    pub episodes: Vec<EpisodeSummary>,
}

/// Who flies an evaluation.
pub enum Agent<'a> {
    Navigator(&'a Arc<Navigator>),
    /// A baseline of the AerialVLA pipeline (it needs no commander and no rendering).
    Baseline(Baseline),
}

pub struct EvalOptions {
    pub split: Split,
    pub episodes: usize,
    pub shard: Option<(usize, usize)>,
    /// Oracle (with this phrasing seed) or no commander.
    pub oracle_seed: Option<u64>,
    /// Copied into the report's `settings`.
    pub settings: BTreeMap<String, String>,
}

/// Runs the split's episodes (this shard's share) with the navigator; `progress(done, total)`
/// after each.
pub fn evaluate(
    navigator: &Arc<Navigator>,
    opts: &EvalOptions,
    progress: impl FnMut(usize, usize),
) -> Result<EvalReport> {
    evaluate_agent(Agent::Navigator(navigator), opts, progress)
}

/// [`evaluate`] for any agent: the navigator or a baseline.
pub fn evaluate_agent(
    agent: Agent<'_>,
    opts: &EvalOptions,
    mut progress: impl FnMut(usize, usize),
) -> Result<EvalReport> {
    let all = generate_split(opts.split, opts.episodes, &SplitOptions::default())?;
    let mine: Vec<(usize, &aeronav_world::Episode)> = all
        .iter()
        .enumerate()
        .filter(|(i, _)| opts.shard.is_none_or(|(k, n)| i % n == k))
        .collect();
    let mut worlds: BTreeMap<u64, World> = BTreeMap::new();
    let mut episodes = Vec::with_capacity(mine.len());
    for (done, (index, episode)) in mine.iter().enumerate() {
        let r = match &agent {
            Agent::Baseline(b) => run_baseline_episode(*b, episode, |_| {})?,
            Agent::Navigator(navigator) => {
                let seed = episode.world_seed().ok_or_else(|| SimError::Episode {
                    id: episode.id.clone(),
                    message: "is not in a procedural world".into(),
                })?;
                if !worlds.contains_key(&seed) {
                    worlds.clear(); // episodes come world by world; keep one in memory
                    worlds.insert(
                        seed,
                        World::generate(seed, &SplitOptions::default().world_config)?,
                    );
                }
                let world = &worlds[&seed];
                let mut commander = match opts.oracle_seed {
                    Some(s) => CommanderChoice::Oracle { seed: s },
                    None => CommanderChoice::None,
                };
                run_episode(navigator, world, episode, &mut commander, |_| {})?
            }
        };
        episodes.push(EpisodeSummary {
            index: *index,
            id: r.id.clone(),
            difficulty: r.difficulty.clone(),
            success: r.success(),
            questions: r.questions,
            steps: r.path.len() - 1,
            scores: r.scores.clone(),
        });
        progress(done + 1, mine.len());
    }
    let (pipeline, commander) = match &agent {
        Agent::Navigator(n) => (
            n.pipeline(),
            if opts.oracle_seed.is_some() {
                "oracle"
            } else {
                "none"
            },
        ),
        Agent::Baseline(_) => (PipelineKind::AerialVla, "none"),
    };
    Ok(EvalReport {
        pipeline,
        split: opts.split.name().to_string(),
        commander: commander.into(),
        episodes_requested: opts.episodes,
        shard: opts.shard.map(|(i, n)| [i, n]),
        settings: opts.settings.clone(),
        episodes,
    })
}

/// Merges shard reports of one evaluation into the report one run would have given.
pub fn merge(reports: Vec<EvalReport>) -> Result<EvalReport> {
    let first = reports.first().ok_or_else(|| SimError::Io {
        path: "eval merge".into(),
        message: "expected at least one report, found none".into(),
    })?;
    let (pipeline, split, commander, requested, settings) = (
        first.pipeline,
        first.split.clone(),
        first.commander.clone(),
        first.episodes_requested,
        first.settings.clone(),
    );
    let mut episodes = Vec::new();
    for r in &reports {
        if r.pipeline != pipeline
            || r.split != split
            || r.commander != commander
            || r.episodes_requested != requested
        {
            return Err(SimError::Io {
                path: "eval merge".into(),
                message: format!(
                    "reports disagree: expected {pipeline}/{split}/{commander}/{requested} episodes, found {}/{}/{}/{}",
                    r.pipeline, r.split, r.commander, r.episodes_requested
                ),
            });
        }
        if r.settings != settings {
            return Err(SimError::Io {
                path: "eval merge".into(),
                message: format!(
                    "reports disagree on their settings: expected {settings:?}, found {:?}",
                    r.settings
                ),
            });
        }
        episodes.extend(r.episodes.iter().cloned());
    }
    episodes.sort_by_key(|e| e.index);
    if let Some(w) = episodes.windows(2).find(|w| w[0].index == w[1].index) {
        return Err(SimError::Io {
            path: "eval merge".into(),
            message: format!("episode {} appears in more than one report", w[0].id),
        });
    }
    Ok(EvalReport {
        pipeline,
        split,
        commander,
        episodes_requested: requested,
        shard: None,
        settings,
        episodes,
    })
}

/// One difficulty bin's figures (or all episodes').
#[derive(Debug, Clone, Serialize, PartialEq)]
pub struct BinSummary {
    pub questions_per_episode: f64,
    pub steps_per_episode: f64,
    #[serde(flatten)]
    pub metrics: BinMetrics,
}

#[derive(Debug, Clone, Serialize, PartialEq)]
#[serde(untagged)]
pub enum BinMetrics {
    /// `episodes`, `SR`, `OSR`, `SPL`, `GP` (AVDN convention).
    Avdn(AvdnSummary),
    /// Both CityNav evaluators' `NE`, `SR`, `OSR`, `SPL`.
    CityNav {
        episodes: usize,
        vlnce: CityNavSummary,
        mgp: CityNavSummary,
    },
}

/// The report's figures per difficulty bin: `all`, `easy`, `medium`, `hard` (bins without
/// episodes are left out).
#[derive(Debug, Clone, Serialize, PartialEq)]
pub struct ReportSummary {
    pub split: String,
    pub bins: BTreeMap<String, BinSummary>,
}

pub fn summarise(report: &EvalReport) -> ReportSummary {
    let mut bins = BTreeMap::new();
    for bin in [None, Some("easy"), Some("medium"), Some("hard")] {
        let picked: Vec<&EpisodeSummary> = report
            .episodes
            .iter()
            .filter(|e| bin.is_none() || e.difficulty.as_deref() == bin)
            .collect();
        if picked.is_empty() {
            continue;
        }
        let n = picked.len() as f64;
        let metrics = match report.pipeline {
            PipelineKind::AerialVla => BinMetrics::Avdn(avdn_summary(
                &picked
                    .iter()
                    .filter_map(|e| match &e.scores {
                        Scores::Avdn(a) => Some(a.clone()),
                        _ => None,
                    })
                    .collect::<Vec<_>>(),
            )),
            PipelineKind::CityNav => {
                let (vlnce, mgp): (Vec<_>, Vec<_>) = picked
                    .iter()
                    .filter_map(|e| match &e.scores {
                        Scores::CityNav { vlnce, mgp } => Some((*vlnce, *mgp)),
                        _ => None,
                    })
                    .unzip();
                BinMetrics::CityNav {
                    episodes: picked.len(),
                    vlnce: citynav_summary(&vlnce),
                    mgp: citynav_summary(&mgp),
                }
            }
        };
        bins.insert(
            bin.unwrap_or("all").to_string(),
            BinSummary {
                questions_per_episode: picked.iter().map(|e| e.questions as f64).sum::<f64>() / n,
                steps_per_episode: picked.iter().map(|e| e.steps as f64).sum::<f64>() / n,
                metrics,
            },
        );
    }
    ReportSummary {
        split: report.split.clone(),
        bins,
    }
}

/// The report as written to a JSON file: every field of [`EvalReport`] (so that it reads back
/// for `eval merge`) and its `summary`.
pub fn report_json(report: &EvalReport) -> Result<serde_json::Value> {
    #[derive(Serialize)]
    struct File<'a> {
        #[serde(flatten)]
        report: &'a EvalReport,
        summary: ReportSummary,
    }
    serde_json::to_value(File {
        report,
        summary: summarise(report),
    })
    .map_err(|e| SimError::Io {
        path: "eval report".into(),
        message: format!("cannot be written as JSON: {e}"),
    })
}

/// The report as the papers' tables (markdown).
pub fn tables(report: &EvalReport, model: &str) -> String {
    fn by_bin<'r>(
        report: &'r EvalReport,
        bin: Option<&'r str>,
    ) -> impl Iterator<Item = &'r EpisodeSummary> + 'r {
        report
            .episodes
            .iter()
            .filter(move |e| bin.is_none() || e.difficulty.as_deref() == bin)
    }
    let questions: usize = report.episodes.iter().map(|e| e.questions).sum();
    let mut s = match report.pipeline {
        PipelineKind::AerialVla => {
            let avdn = |bin: Option<&str>| {
                let scores: Vec<_> = by_bin(report, bin)
                    .filter_map(|e| match &e.scores {
                        Scores::Avdn(a) => Some(a.clone()),
                        _ => None,
                    })
                    .collect();
                (!scores.is_empty()).then(|| avdn_summary(&scores))
            };
            let splits = [report.split.as_str()];
            let mut rows = vec![(model.to_string(), vec![avdn(None)])];
            for bin in ["easy", "medium", "hard"] {
                rows.push((format!("{model} ({bin})"), vec![avdn(Some(bin))]));
            }
            let rows: Vec<(&str, Vec<_>)> =
                rows.iter().map(|(m, c)| (m.as_str(), c.clone())).collect();
            avdn_table(&splits, &rows)
        }
        PipelineKind::CityNav => {
            let mut out = String::new();
            for (name, pick_vlnce) in [("citynav-vlnce", true), ("citynav-mgp", false)] {
                let summary = |bin: Option<&str>| {
                    let scores: Vec<_> = by_bin(report, bin)
                        .filter_map(|e| match &e.scores {
                            Scores::CityNav { vlnce, mgp } => {
                                Some(if pick_vlnce { *vlnce } else { *mgp })
                            }
                            _ => None,
                        })
                        .collect();
                    (!scores.is_empty()).then(|| citynav_summary(&scores))
                };
                let label = format!("{} ({name})", report.split);
                out.push_str(&citynav_bins_table(&[(
                    &label,
                    model,
                    [
                        summary(Some("easy")),
                        summary(Some("medium")),
                        summary(Some("hard")),
                    ],
                )]));
                if let Some(all) = summary(None) {
                    out.push('\n');
                    out.push_str(&citynav_all_table(&[(&label, model, all)]));
                }
                out.push('\n');
            }
            out
        }
    };
    s.push_str(&format!(
        "\n{} episodes, {} questions asked ({} commander).\n",
        report.episodes.len(),
        questions,
        report.commander
    ));
    s
}

#[cfg(test)]
mod tests {
    use super::*;
    use aeronav_world::metrics::AvdnScores;

    fn episode(
        index: usize,
        difficulty: &str,
        success: bool,
        spl: f64,
        questions: usize,
    ) -> EpisodeSummary {
        EpisodeSummary {
            index,
            id: format!("e{index}"),
            difficulty: Some(difficulty.into()),
            success,
            questions,
            steps: 2 * index,
            scores: Scores::Avdn(AvdnScores {
                success,
                oracle_success: true,
                spl,
                gp: 10.0 * index as f64,
                final_iou: 0.5,
                ious: vec![0.5],
                path_length: 1.0,
                gt_net: 1.0,
                final_distance: 1.0,
            }),
        }
    }

    fn report(episodes: Vec<EpisodeSummary>) -> EvalReport {
        EvalReport {
            pipeline: PipelineKind::AerialVla,
            split: "test-unseen".into(),
            commander: "none".into(),
            episodes_requested: 3,
            shard: None,
            settings: BTreeMap::from([("baseline".to_string(), "straight".to_string())]),
            episodes,
        }
    }

    #[test]
    fn summary_per_bin_by_hand() {
        let r = report(vec![
            episode(0, "easy", true, 0.8, 1),
            episode(1, "easy", false, 0.0, 0),
            episode(2, "hard", true, 0.5, 2),
        ]);
        let s = summarise(&r);
        assert_eq!(s.bins.keys().collect::<Vec<_>>(), ["all", "easy", "hard"]);
        let all = &s.bins["all"];
        assert_eq!(all.questions_per_episode, 1.0);
        assert_eq!(all.steps_per_episode, 2.0); // steps 0, 2, 4
        let BinMetrics::Avdn(a) = &all.metrics else {
            panic!()
        };
        assert_eq!(a.episodes, 3);
        assert!((a.sr - 200.0 / 3.0).abs() < 1e-12);
        assert!((a.spl - 130.0 / 3.0).abs() < 1e-12);
        assert!((a.gp - 10.0).abs() < 1e-12);
        let BinMetrics::Avdn(e) = &s.bins["easy"].metrics else {
            panic!()
        };
        assert_eq!((e.episodes, e.sr, e.spl), (2, 50.0, 40.0));
        let json = report_json(&r).unwrap();
        assert_eq!(json["summary"]["bins"]["hard"]["SR"], 100.0);
        assert_eq!(json["summary"]["bins"]["easy"]["episodes"], 2);
        // The file reads back as the report (the summary is derived, not stored).
        let back: EvalReport = serde_json::from_value(json).unwrap();
        assert_eq!(back, r);
    }

    #[test]
    fn merge_refuses_reports_with_other_settings() {
        let a = report(vec![episode(0, "easy", true, 0.8, 1)]);
        let mut b = report(vec![episode(1, "easy", true, 0.8, 1)]);
        assert_eq!(merge(vec![a.clone(), b.clone()]).unwrap().episodes.len(), 2);
        b.settings.insert("baseline".into(), "random".into());
        let e = merge(vec![a, b]).unwrap_err().to_string();
        assert!(e.contains("settings"), "{e}");
    }

    #[test]
    fn pilot_questions_are_questions_the_oracle_understands() {
        use aeronav_world::commander::{classify_question, Intent};
        let intents: Vec<Intent> = PILOT_QUESTIONS
            .iter()
            .map(|q| classify_question(q))
            .collect();
        assert!(!intents.contains(&Intent::General), "{intents:?}");
        assert!(intents.contains(&Intent::Direction) && intents.contains(&Intent::Distance));
    }
}
