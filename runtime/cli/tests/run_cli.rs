//! End-to-end through the binary: `aeronav run` on the real default bundle in the built-in world,
//! `aeronav eval` with shards merged, `aeronav plugins list`.

use std::path::{Path, PathBuf};
use std::process::{Command, Output};

fn repo_root() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR"))
        .join("../..")
        .canonicalize()
        .unwrap()
}

fn bundle(name: &str) -> PathBuf {
    let dir = repo_root().join("models").join(name);
    assert!(
        dir.join("manifest.json").is_file(),
        "{} is missing: run `bash models/setup.sh`",
        dir.display()
    );
    dir
}

/// The plugins are dev-dependencies, built into `deps/` beside the binary's directory.
fn aeronav(args: &[&str]) -> Output {
    let exe = Path::new(env!("CARGO_BIN_EXE_aeronav"));
    let deps = exe.parent().unwrap().join("deps");
    Command::new(exe)
        .args(args)
        .env("AERONAV_PLUGIN_PATH", deps)
        .output()
        .unwrap()
}

fn text(o: &Output) -> (String, String) {
    (
        String::from_utf8_lossy(&o.stdout).into_owned(),
        String::from_utf8_lossy(&o.stderr).into_owned(),
    )
}

#[test]
fn run_with_the_oracle_on_the_default_bundle_writes_the_picture_and_the_record() {
    let out_dir = tempfile::tempdir().unwrap();
    let o = aeronav(&[
        "run",
        "--bundle",
        bundle("default").to_str().unwrap(),
        "--commander",
        "oracle",
        "--out",
        out_dir.path().to_str().unwrap(),
    ]);
    let (stdout, stderr) = text(&o);
    assert!(o.status.success(), "stdout:\n{stdout}\nstderr:\n{stderr}");
    assert!(stdout.contains("instruction: "), "{stdout}");
    assert!(stdout.contains("step   0  "), "{stdout}");
    assert!(stdout.contains("result ("), "{stdout}");
    let png = out_dir.path().join("trajectory.png");
    let img = image::open(&png).unwrap().to_rgb8();
    assert!(img.width() > 100 && img.height() > 100);
    // The start (blue) and the path's end (red) markers are drawn.
    assert!(img.pixels().any(|p| p.0 == [0, 120, 255]));
    assert!(img.pixels().any(|p| p.0 == [230, 30, 30]));
    let record: serde_json::Value = serde_json::from_str(
        &std::fs::read_to_string(out_dir.path().join("episode.json")).unwrap(),
    )
    .unwrap();
    let steps = record["steps"].as_array().unwrap();
    assert!(!steps.is_empty());
    assert_eq!(record["pipeline"], "aerialvla");
    assert!(
        record["scores"]["final_iou"].as_f64().is_some(),
        "{}",
        record["scores"]
    );
    let asks = steps
        .iter()
        .filter(|s| s["decision"]["action"]["kind"] == "ask")
        .count();
    assert_eq!(record["questions"].as_u64().unwrap() as usize, asks);
    if asks > 0 {
        assert!(
            img.pixels().any(|p| p.0 == [230, 0, 230]),
            "question markers are drawn"
        );
        assert!(
            steps.iter().any(|s| s["answer"].is_string()),
            "the oracle answered"
        );
    }
}

#[test]
fn citynav_run_on_the_default_bundle_completes() {
    let out_dir = tempfile::tempdir().unwrap();
    let o = aeronav(&[
        "run",
        "--bundle",
        bundle("default").to_str().unwrap(),
        "--pipeline",
        "citynav",
        "--commander",
        "none",
        "--out",
        out_dir.path().to_str().unwrap(),
    ]);
    let (stdout, stderr) = text(&o);
    assert!(o.status.success(), "stdout:\n{stdout}\nstderr:\n{stderr}");
    let record: serde_json::Value = serde_json::from_str(
        &std::fs::read_to_string(out_dir.path().join("episode.json")).unwrap(),
    )
    .unwrap();
    assert_eq!(record["pipeline"], "citynav");
    assert!(record["scores"]["vlnce"]["ne"].as_f64().unwrap() >= 0.0);
}

/// The graphs `aeronav run` optimised, as `.onnx` files in the graph cache directory.
fn cached_graphs(dir: &Path) -> usize {
    std::fs::read_dir(dir)
        .map(|d| {
            d.filter_map(|e| e.ok())
                .filter(|e| e.path().extension().is_some_and(|x| x == "onnx"))
                .count()
        })
        .unwrap_or(0)
}

/// `aeronav run` of a CityNav episode on `bundle` without a commander, writing to `out`; ONNX
/// Runtime is named explicitly, since the tests move the set-up cache or HOME.
fn citynav_run(bundle: &Path, out: &Path) -> Command {
    let ort_lib = std::env::var_os("AERONAV_ORT_LIB")
        .map(PathBuf::from)
        .unwrap_or_else(aeronav_core::paths::cached_ort_library);
    let exe = Path::new(env!("CARGO_BIN_EXE_aeronav"));
    let mut c = Command::new(exe);
    c.args(["run", "--pipeline", "citynav", "--commander", "none"])
        .arg("--bundle")
        .arg(bundle)
        .arg("--ort-lib")
        .arg(ort_lib)
        .arg("--out")
        .arg(out)
        .env("AERONAV_PLUGIN_PATH", plugin_dir());
    c
}

/// Where cargo put the plugin libraries this test binary was built with.
fn plugin_dir() -> PathBuf {
    Path::new(env!("CARGO_BIN_EXE_aeronav"))
        .parent()
        .unwrap()
        .join("deps")
}

/// Runs `c`, which must succeed.
fn succeeds(mut c: Command) {
    let o = c.output().unwrap();
    let (stdout, stderr) = text(&o);
    assert!(o.status.success(), "stdout:\n{stdout}\nstderr:\n{stderr}");
}

#[test]
fn the_graph_cache_is_in_the_cache_directory_unless_the_environment_turns_it_off() {
    let cache = tempfile::tempdir().unwrap();
    let out_dir = tempfile::tempdir().unwrap();
    let run = |graph_cache: Option<&str>| {
        let mut c = citynav_run(&bundle("default"), out_dir.path());
        c.env("AERONAV_CACHE_DIR", cache.path())
            .env_remove("AERONAV_GRAPH_CACHE");
        if let Some(v) = graph_cache {
            c.env("AERONAV_GRAPH_CACHE", v);
        }
        succeeds(c);
        std::fs::read_to_string(out_dir.path().join("episode.json")).unwrap()
    };
    let default_dir = cache.path().join("optimized-graphs");
    let uncached = run(Some("off"));
    assert!(
        !default_dir.exists(),
        "nothing is written with the cache off"
    );
    let writing = run(None);
    // vision, projector, text_encoder and citynav_policy.
    assert_eq!(cached_graphs(&default_dir), 4);
    let reading = run(None);
    let moved = cache.path().join("elsewhere");
    run(Some(moved.to_str().unwrap()));
    assert_eq!(cached_graphs(&moved), 4);
    // The same decisions, so the same episode, whether the graphs were optimised now or before.
    let trajectory = |record: &str| {
        let v: serde_json::Value = serde_json::from_str(record).unwrap();
        v["path"].clone()
    };
    assert!(!trajectory(&uncached).is_null());
    assert_eq!(trajectory(&writing), trajectory(&uncached));
    assert_eq!(trajectory(&reading), trajectory(&uncached));
}

#[test]
fn the_profile_variable_makes_every_session_write_its_nodes_times() {
    let dir = tempfile::tempdir().unwrap();
    let mut c = citynav_run(&bundle("tiny"), &dir.path().join("out"));
    c.env(
        aeronav_core::bundle::ORT_PROFILE_ENV,
        dir.path().join("profile"),
    );
    succeeds(c);
    let profiles: Vec<serde_json::Value> = std::fs::read_dir(dir.path())
        .unwrap()
        .map(|e| e.unwrap().path())
        .filter(|p| p.extension().is_some_and(|e| e == "json"))
        .map(|p| serde_json::from_str(&std::fs::read_to_string(&p).unwrap()).unwrap())
        .collect();
    // The citynav pipeline's vision, text encoder and policy graphs, at least, ran.
    assert!(profiles.len() >= 3, "{} profiles", profiles.len());
    let node_events = profiles
        .iter()
        .filter(|p| {
            p.as_array()
                .is_some_and(|events| events.iter().any(|e| e["cat"] == "Node"))
        })
        .count();
    assert!(node_events >= 3, "{node_events} profiles with node times");
}

#[test]
fn onnx_runtime_telemetry_does_not_start_unless_the_environment_asks_for_it() {
    // ONNX Runtime keeps its telemetry's device id and event store under ~/.cache/Microsoft.
    let run = |opt_out: Option<&str>| -> bool {
        let home = tempfile::tempdir().unwrap();
        let mut c = citynav_run(&bundle("tiny"), &home.path().join("out"));
        // ONNX Runtime also keeps its telemetry off where variables such as CI, GITHUB_ACTIONS or
        // JENKINS_URL say it runs in CI (it does not publish the whole list), so the child starts
        // from an empty environment: the control run below must see the telemetry start on any
        // machine, CI's included.
        c.env_clear()
            .env("AERONAV_PLUGIN_PATH", plugin_dir())
            .env("AERONAV_GRAPH_CACHE", "off")
            .env("HOME", home.path());
        if let Some(v) = opt_out {
            c.env(aeronav_core::ort_env::TELEMETRY_OPT_OUT_ENV, v);
        }
        succeeds(c);
        home.path().join(".cache/Microsoft").exists()
    };
    assert!(
        !run(None),
        "the binary opts out when the variable is absent"
    );
    assert!(!run(Some("1")));
    // The user's own setting is kept: with 0, ONNX Runtime's telemetry starts (which also shows
    // that the check above would see it).
    assert!(
        run(Some("0")),
        "ORT_DISABLE_TELEMETRY=0 is the user's choice"
    );
}

#[test]
fn two_eval_shards_merged_equal_one_run() {
    let dir = tempfile::tempdir().unwrap();
    let tiny = bundle("tiny");
    let path = |n: &str| dir.path().join(n).to_str().unwrap().to_string();
    let eval = |extra: &[&str], json: &str| {
        let mut args = vec![
            "eval",
            "--bundle",
            tiny.to_str().unwrap(),
            "--split",
            "val-unseen",
            "--episodes",
            "6",
            "--commander",
            "none",
            "--json",
        ];
        let p = path(json);
        args.push(&p);
        args.extend_from_slice(extra);
        let o = aeronav(&args);
        let (stdout, stderr) = text(&o);
        assert!(o.status.success(), "stdout:\n{stdout}\nstderr:\n{stderr}");
        stdout
    };
    let full_table = eval(&[], "full.json");
    assert!(
        full_table.contains("| Model |") && full_table.contains("val-unseen SPL"),
        "{full_table}"
    );
    assert!(full_table.contains("6 episodes"), "{full_table}");
    eval(&["--shard", "0/2"], "a.json");
    eval(&["--shard", "1/2"], "b.json");
    let o = aeronav(&[
        "eval",
        "merge",
        &path("a.json"),
        &path("b.json"),
        "--json",
        &path("merged.json"),
    ]);
    let (merged_table, stderr) = text(&o);
    assert!(o.status.success(), "{stderr}");
    assert_eq!(merged_table, full_table);
    let read = |n: &str| -> serde_json::Value {
        serde_json::from_str(&std::fs::read_to_string(path(n)).unwrap()).unwrap()
    };
    assert_eq!(read("merged.json"), read("full.json"));
    assert_eq!(read("a.json")["episodes"].as_array().unwrap().len(), 3);

    let o = aeronav(&["eval", "merge", &path("a.json"), &path("a.json")]);
    assert!(!o.status.success());
    assert!(text(&o).1.contains("appears in more than one report"));
}

#[test]
fn plugins_list_json_shows_the_four_plugins_with_their_kinds() {
    let o = aeronav(&["plugins", "list", "--json"]);
    let (stdout, stderr) = text(&o);
    assert!(o.status.success(), "{stderr}");
    let list: serde_json::Value = serde_json::from_str(&stdout).unwrap();
    let kinds: std::collections::BTreeMap<String, String> = list
        .as_array()
        .unwrap()
        .iter()
        .map(|p| {
            (
                p["id"].as_str().unwrap().to_string(),
                p["kind"].as_str().unwrap().to_string(),
            )
        })
        .collect();
    for (id, kind) in [
        ("aeronav.hstf", "map_builder"),
        ("aeronav.sta", "history_cropper"),
        ("aeronav.pnaq", "decision"),
        ("aeronav.action_grouping", "action_grouping"),
    ] {
        assert_eq!(kinds.get(id).map(String::as_str), Some(kind), "{stdout}");
    }
}

#[test]
fn baseline_eval_writes_tables_and_a_summary_per_bin() {
    let dir = tempfile::tempdir().unwrap();
    let json = dir.path().join("straight.json");
    let o = aeronav(&[
        "eval",
        "--baseline",
        "straight",
        "--split",
        "val-unseen",
        "--episodes",
        "8",
        "--json",
        json.to_str().unwrap(),
    ]);
    let (stdout, stderr) = text(&o);
    assert!(o.status.success(), "stdout:\n{stdout}\nstderr:\n{stderr}");
    assert!(stdout.contains("| straight (baseline) |"), "{stdout}");
    let report: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(&json).unwrap()).unwrap();
    assert_eq!(report["settings"]["baseline"], "straight");
    let episodes = report["episodes"].as_array().unwrap();
    assert_eq!(episodes.len(), 8);
    let successes = episodes.iter().filter(|e| e["success"] == true).count();
    let all = &report["summary"]["bins"]["all"];
    assert_eq!(all["episodes"], 8);
    assert_eq!(all["SR"].as_f64().unwrap(), 100.0 * successes as f64 / 8.0);
    assert_eq!(all["questions_per_episode"], 0.0);
    // The bins partition the episodes.
    let binned: u64 = ["easy", "medium", "hard"]
        .iter()
        .filter_map(|b| report["summary"]["bins"][b]["episodes"].as_u64())
        .sum();
    assert_eq!(binned, 8);
}

#[test]
fn navigator_switches_reach_the_report_and_bad_ones_name_the_argument() {
    let dir = tempfile::tempdir().unwrap();
    let json = dir.path().join("tiny.json");
    let tiny = bundle("tiny");
    let o = aeronav(&[
        "eval",
        "--bundle",
        tiny.to_str().unwrap(),
        "--split",
        "val-unseen",
        "--episodes",
        "2",
        "--questions",
        "fixed",
        "--plugin-config",
        "history_cropper.radii=[1]",
        "--plugin-config",
        "decision.question_budget=15",
        "--json",
        json.to_str().unwrap(),
    ]);
    let (stdout, stderr) = text(&o);
    assert!(o.status.success(), "stdout:\n{stdout}\nstderr:\n{stderr}");
    let report: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(&json).unwrap()).unwrap();
    assert_eq!(report["settings"]["questions"], "fixed");
    assert_eq!(
        report["settings"]["plugin_config.0"],
        "history_cropper.radii=[1]"
    );

    for (switch, arg, expected) in [
        (
            "--plugin-config",
            "history_cropper.radii=[1",
            "expected a JSON value",
        ),
        (
            "--plugin-config",
            "nosuch.radii=[1]",
            "expected a plugin kind",
        ),
        (
            "--plugin-config",
            "history_cropper=[1]",
            "expected KIND.FIELD",
        ),
        (
            "--plugin-config",
            "action_grouping.history_mode=\"sliding\"",
            "has no action_grouping plugin",
        ),
        // The plugin validates the merged configuration when the navigator opens.
        (
            "--plugin-config",
            "history_cropper.radii=\"wide\"",
            "history_cropper",
        ),
        (
            "--decoder-variant",
            "q5",
            "role decoder: variant `q5` selected",
        ),
    ] {
        let o = aeronav(&[
            "eval",
            "--bundle",
            tiny.to_str().unwrap(),
            "--split",
            "val-unseen",
            "--episodes",
            "1",
            switch,
            arg,
        ]);
        let (_, stderr) = text(&o);
        assert!(!o.status.success(), "{switch} {arg}");
        assert!(
            stderr.contains(expected),
            "{switch} {arg}: expected {expected:?} in {stderr}"
        );
    }
    let o = aeronav(&[
        "eval",
        "--baseline",
        "random",
        "--questions",
        "fixed",
        "--split",
        "val-unseen",
    ]);
    assert!(!o.status.success());
    assert!(text(&o).1.contains("--baseline random"));
}
