//! Evaluation over a split: many episodes, optionally one shard of them, scored and tabulated in
//! the papers' layouts; shards merge into exactly the report of one run.

use std::collections::BTreeMap;
use std::sync::Arc;

use aeronav_core::navigator::{Navigator, PipelineKind};
use aeronav_world::metrics::{
    avdn_summary, avdn_table, citynav_all_table, citynav_bins_table, citynav_summary,
};
use aeronav_world::{generate_split, Split, SplitOptions, World};
use serde::{Deserialize, Serialize};

use crate::{run_episode, CommanderChoice, Result, Scores, SimError};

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
    pub episodes: Vec<EpisodeSummary>,
}

pub struct EvalOptions {
    pub split: Split,
    pub episodes: usize,
    pub shard: Option<(usize, usize)>,
    /// Oracle (with this phrasing seed) or no commander.
    pub oracle_seed: Option<u64>,
}

/// Runs the split's episodes (this shard's share); `progress(done, total)` after each.
pub fn evaluate(
    navigator: &Arc<Navigator>,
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
        let r = run_episode(navigator, world, episode, &mut commander, |_| {})?;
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
    Ok(EvalReport {
        pipeline: navigator.pipeline(),
        split: opts.split.name().to_string(),
        commander: if opts.oracle_seed.is_some() {
            "oracle".into()
        } else {
            "none".into()
        },
        episodes_requested: opts.episodes,
        shard: opts.shard.map(|(i, n)| [i, n]),
        episodes,
    })
}

/// Merges shard reports of one evaluation into the report one run would have given.
pub fn merge(reports: Vec<EvalReport>) -> Result<EvalReport> {
    let first = reports.first().ok_or_else(|| SimError::Io {
        path: "eval merge".into(),
        message: "expected at least one report, found none".into(),
    })?;
    let (pipeline, split, commander, requested) = (
        first.pipeline,
        first.split.clone(),
        first.commander.clone(),
        first.episodes_requested,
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
        episodes,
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
