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

/// Primitive of each CityNav vocabulary token: 0 stop, 1 forward, 2 right, 3 left, 4 up, 5 down.
const PRIMITIVE: [u8; 9] = [0, 1, 2, 3, 4, 5, 4, 5, 1];

/// The committed CityNav policy reads where the goal is on the egocentric landmark map: on the
/// synthetic geometric cases drawn around held-out test-unseen episodes (training used train
/// worlds, its evaluation set val-unseen ones), the navigator's first decision, run through the
/// real pipeline (vision sessions, policy, action-grouping plugin), picks the case's action far
/// more often than the best constant answer.
#[test]
fn the_citynav_policy_picks_the_synthetic_cases_actions_on_held_out_worlds() {
    use aeronav_core::image::ImageView;
    use aeronav_core::navigator::Observation;
    use aeronav_sim::dataset_citynav::{synthetic_state, SplitMix64, TOKENS};
    use aeronav_sim::{citynav_to_pose, VIEW_SIZE};
    use aeronav_world::{generate_split, SplitOptions, World, WorldConfig};

    let options = NavigatorOptions {
        pipeline: Some(PipelineKind::CityNav),
        ask: false,
        ..NavigatorOptions::default()
    };
    let nav = Arc::new(Navigator::open(default_bundle(), options).unwrap());
    let episodes = generate_split(Split::TestUnseen, 24, &SplitOptions::default()).unwrap();
    let mut rng = SplitMix64::new(77);
    // Per primitive (stop, forward, right, left, up, down): [cases, right answers].
    let mut tally = [[0usize; 2]; 6];
    let mut world: Option<(u64, World)> = None;
    for episode in &episodes {
        let seed = episode.world_seed().unwrap();
        if world.as_ref().is_none_or(|(s, _)| *s != seed) {
            world = Some((
                seed,
                World::generate(seed, &WorldConfig::default()).unwrap(),
            ));
        }
        let w = &world.as_ref().unwrap().1;
        for case in [1u8, 2, 4, 5, 6] {
            let Some(state) = synthetic_state(&mut rng, episode, w, case) else {
                continue;
            };
            let view = w.citynav_view(&state.pose, VIEW_SIZE, VIEW_SIZE).unwrap();
            let ours = citynav_to_pose(&state.pose);
            let map = aeronav_sim::citynav_landmark_observation(&state.map, &state.pose);
            let mut ep = nav.begin(&episode.instruction, ours).unwrap();
            let d = ep
                .step(&Observation {
                    view: ImageView::packed(view.width as usize, view.height as usize, &view.data)
                        .unwrap(),
                    pose: ours,
                    landmark_map: Some(
                        ImageView::packed(map.width as usize, map.height as usize, &map.data)
                            .unwrap(),
                    ),
                })
                .unwrap();
            let token = d.token.expect("a CityNav model decision names its token");
            let chosen = TOKENS
                .iter()
                .position(|t| *t == token)
                .expect("a vocabulary token");
            let want = PRIMITIVE[state.label as usize] as usize;
            tally[want][0] += 1;
            tally[want][1] += usize::from(PRIMITIVE[chosen] as usize == want);
        }
    }
    let total: usize = tally.iter().map(|t| t[0]).sum();
    let right: usize = tally.iter().map(|t| t[1]).sum();
    let best_constant = tally.iter().map(|t| t[0]).max().unwrap();
    let names = ["stop", "forward", "right", "left", "up", "down"];
    let per: Vec<String> = (0..6)
        .filter(|&p| tally[p][0] > 0)
        .map(|p| format!("{} {}/{}", names[p], tally[p][1], tally[p][0]))
        .collect();
    eprintln!(
        "CityNav synthetic cases on test-unseen: {right}/{total} right ({}); best constant answer {best_constant}/{total}",
        per.join(", ")
    );
    assert!(total >= 80, "only {total} synthetic states drawn");
    let accuracy = right as f64 / total as f64;
    let constant = best_constant as f64 / total as f64;
    assert!(
        accuracy >= 0.7 && accuracy >= constant + 0.3,
        "accuracy {accuracy:.2} must be ≥ 0.7 and ≥ the best constant answer's {constant:.2} + 0.3"
    );
    // Turning toward the goal is what needs the map: both turns must be mostly right.
    for p in [2, 3] {
        let [n, ok] = tally[p];
        assert!(
            ok as f64 >= 0.5 * n as f64,
            "{}: {ok}/{n} right; the policy does not read the map's left and right",
            names[p]
        );
    }
}
