//! The committed trained graphs (models/trained/) are what the default bundle runs, and they
//! navigate: on held-out test-unseen episodes the AerialVLA navigator with the oracle commander
//! beats the same policy without asking, flying straight along the instruction, and random actions.
//! (CI does not train; this checks what `models/training/retrain.sh` produced and was committed.)

use std::collections::BTreeMap;
use std::sync::Arc;

use aeronav_core::navigator::{Navigator, NavigatorOptions, PipelineKind, QuestionSource};
use aeronav_sim::baselines::Baseline;
use aeronav_sim::eval::{evaluate_agent, Agent, EvalOptions, EvalReport, PILOT_QUESTIONS};
use aeronav_tests::{default_bundle, repo_root};
use aeronav_world::Split;

const EPISODES: usize = 12;

fn sha256_hex(path: &std::path::Path) -> String {
    aeronav_core::bundle::sha256_file(path).unwrap_or_else(|e| panic!("{}: {e}", path.display()))
}

#[test]
fn the_default_bundle_runs_the_committed_trained_graphs() {
    let trained = repo_root().join("models/trained");
    let sums =
        std::fs::read_to_string(trained.join("SHA256SUMS")).expect("models/trained/SHA256SUMS");
    let manifest: serde_json::Value = serde_json::from_str(
        &std::fs::read_to_string(default_bundle().join("manifest.json")).unwrap(),
    )
    .unwrap();
    let mut roles = 0;
    for line in sums.lines().filter(|l| !l.trim().is_empty()) {
        let (sum, file) = line.split_once("  ").expect("sha256sum format");
        assert_eq!(
            sha256_hex(&trained.join(file)),
            sum,
            "models/trained/{file} does not match SHA256SUMS"
        );
        let role = file.trim_end_matches(".onnx");
        let graph = &manifest["graphs"][role];
        assert_eq!(
            graph["sha256"].as_str(),
            Some(sum),
            "models/default's `{role}` is not the committed trained graph: run `bash models/setup.sh`"
        );
        roles += 1;
    }
    assert!(roles >= 4, "SHA256SUMS lists {roles} graphs");
}

fn sr(report: &EvalReport) -> f64 {
    let n = report.episodes.len().max(1);
    100.0 * report.episodes.iter().filter(|e| e.success).count() as f64 / n as f64
}

fn options(oracle: bool) -> EvalOptions {
    EvalOptions {
        split: Split::TestUnseen,
        episodes: EPISODES,
        shard: None,
        oracle_seed: oracle.then_some(0),
        settings: BTreeMap::new(),
    }
}

#[test]
fn the_trained_navigator_beats_the_baselines_on_held_out_episodes() {
    let open = |ask: bool| {
        let options = NavigatorOptions {
            pipeline: Some(PipelineKind::AerialVla),
            ask,
            questions: QuestionSource::Fixed(
                PILOT_QUESTIONS.iter().map(|q| q.to_string()).collect(),
            ),
            ..NavigatorOptions::default()
        };
        Arc::new(Navigator::open(default_bundle(), options).unwrap())
    };
    let asking = evaluate_agent(Agent::Navigator(&open(true)), &options(true), |_, _| {}).unwrap();
    let silent =
        evaluate_agent(Agent::Navigator(&open(false)), &options(false), |_, _| {}).unwrap();
    let straight = evaluate_agent(
        Agent::Baseline(Baseline::parse("straight", 0).unwrap()),
        &options(false),
        |_, _| {},
    )
    .unwrap();
    let random = evaluate_agent(
        Agent::Baseline(Baseline::parse("random", 0).unwrap()),
        &options(false),
        |_, _| {},
    )
    .unwrap();
    let (a, s, b, r) = (sr(&asking), sr(&silent), sr(&straight), sr(&random));
    eprintln!("SR on {EPISODES} test-unseen episodes: asking {a:.1}, no asking {s:.1}, straight {b:.1}, random {r:.1}");
    assert_eq!(asking.episodes.len(), EPISODES);
    assert!(
        a > s && a > b && a > r,
        "SR asking {a:.1} must beat no asking {s:.1}, straight {b:.1}, random {r:.1}"
    );
}
