//! Random trajectories scored by an independent shapely/numpy evaluation of
//! the benchmarks' formulas (tests/parity/make_reference.py) must score the
//! same here, episode by episode.

use std::path::PathBuf;

use aeronav_world::metrics::CityNavConvention;
use aeronav_world::metrics_io::{evaluate_jsonl, Convention};
use serde_json::Value;

fn fixture(name: &str) -> String {
    let p = PathBuf::from(env!("CARGO_MANIFEST_DIR"))
        .join("tests/fixtures")
        .join(name);
    std::fs::read_to_string(&p).unwrap_or_else(|e| panic!("{}: {e}", p.display()))
}

fn compare(convention: Convention, input: &str, key: &str, fields: &[&str]) {
    let expected: Value = serde_json::from_str(&fixture("parity_expected.json")).unwrap();
    let expected = expected[key].as_array().unwrap();
    let report: Value =
        serde_json::from_str(&evaluate_jsonl(&fixture(input), convention, true).unwrap()).unwrap();
    let got = report["per_episode"].as_array().unwrap();
    assert_eq!(got.len(), expected.len());
    for (g, e) in got.iter().zip(expected) {
        assert_eq!(g["id"], e["id"]);
        for f in fields {
            match (&g[*f], &e[*f]) {
                (Value::Bool(a), Value::Bool(b)) => assert_eq!(a, b, "{} {f}", e["id"]),
                (a, b) => {
                    let (a, b) = (a.as_f64().unwrap(), b.as_f64().unwrap());
                    assert!(
                        (a - b).abs() <= 1e-9 * (1.0 + b.abs()),
                        "{} {f}: {a} vs {b}",
                        e["id"]
                    );
                }
            }
        }
    }
    let n = expected.len() as f64;
    let sr = expected.iter().filter(|e| e["success"] == true).count() as f64 * 100.0 / n;
    assert!((report["SR"].as_f64().unwrap() - sr).abs() < 1e-9);
}

#[test]
fn avdn_matches_the_shapely_reference() {
    compare(
        Convention::Avdn,
        "parity_avdn.jsonl",
        "avdn",
        &["success", "oracle_success", "SPL", "GP", "IoU"],
    );
}

#[test]
fn citynav_matches_the_numpy_reference() {
    let fields = ["NE", "success", "oracle_success", "SPL"];
    compare(
        Convention::CityNav(CityNavConvention::Vlnce),
        "parity_citynav.jsonl",
        "citynav-vlnce",
        &fields,
    );
    compare(
        Convention::CityNav(CityNavConvention::GoalPredictor),
        "parity_citynav.jsonl",
        "citynav-mgp",
        &fields,
    );
}
