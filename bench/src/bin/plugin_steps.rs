//! Per-step cost of the hstf, sta and pnaq plugins, through the real C ABI, as the episode's
//! history grows: the time of one `process` call after 1, 10 and 100 earlier steps of the same
//! episode. pnaq's work is a few scalar operations, so its rows are mostly the cost of a call
//! itself, and with `--cold` that of a call whose code and data are out of the caches.
//! Medians of repeated runs (each run replays the history from a reset, untimed), plain
//! `std::time::Instant`, after a warm-up run.
//!
//! `cargo run --release -p aeronav-bench --bin plugin_steps [-- --reps N] [--cold] [--json FILE]`
//!
//! With `--cold`, a 64 MiB buffer is written before each timed call, so the plugin finds its
//! buffers out of the caches, as it does inside a step, where the graphs run between two calls.
//!
//! The plugin libraries are looked for next to this binary, in its `deps/` directory (where cargo
//! builds them), then in `AERONAV_PLUGIN_PATH`.

use aeronav_plugin_host::{PluginInstance, PluginKind, PluginSearchPath, PluginSpec, TensorRef};
use serde_json::json;
use std::time::{Duration, Instant};

const HISTORY: [usize; 3] = [1, 10, 100];

fn search_path() -> PluginSearchPath {
    let exe = std::env::current_exe().expect("executable path");
    let dir = exe.parent().expect("executable directory").to_path_buf();
    let mut dirs = vec![dir.clone(), dir.join("deps")];
    if let Some(list) = std::env::var_os(aeronav_plugin_host::PLUGIN_PATH_ENV) {
        dirs.extend(std::env::split_paths(&list));
    }
    PluginSearchPath::from_dirs(dirs)
}

/// A lawnmower path over 720 m × 720 m: 10 legs of 10 steps, 80 m apart, so that the map keeps
/// growing for 100 steps and stays inside the 1024 m canvas centred on (0, 0) (the canvas is placed
/// explicitly: by default it is centred on the first view, and half the path would fall off it);
/// each view faces the next position.
fn position(k: usize) -> (f64, f64) {
    let (row, col) = (k / 10, k % 10);
    let col = if row % 2 == 0 { col } else { 9 - col };
    (-360.0 + 80.0 * col as f64, -360.0 + 80.0 * row as f64)
}

fn pose(k: usize, side: f64) -> [f64; 4] {
    let (x, y) = position(k);
    let (nx, ny) = position(k + 1);
    let heading = (nx - x).atan2(ny - y).to_degrees().rem_euclid(360.0);
    [x, y, side, heading]
}

fn median(mut v: Vec<Duration>) -> Duration {
    v.sort();
    v[v.len() / 2]
}

struct Row {
    plugin: &'static str,
    setting: String,
    history: usize,
    median: Duration,
    min: Duration,
}

/// How the timed calls are made.
#[derive(Clone, Copy)]
struct Timing {
    reps: usize,
    cold: bool,
}

/// Writes one byte of every cache line of a buffer far larger than the caches.
fn evict_caches(scratch: &mut [u8]) {
    for line in scratch.chunks_mut(64) {
        line[0] = line[0].wrapping_add(1);
    }
    std::hint::black_box(scratch);
}

/// Times the call made after `history` earlier calls, `reps` times (plus one warm-up).
fn time_step(
    inst: &mut PluginInstance,
    history: usize,
    timing: Timing,
    mut step: impl FnMut(&mut PluginInstance, usize),
) -> (Duration, Duration) {
    let reps = timing.reps;
    let mut scratch = vec![0u8; if timing.cold { 64 << 20 } else { 0 }];
    let mut samples = Vec::with_capacity(reps);
    for rep in 0..=reps {
        inst.reset().expect("reset");
        for k in 0..history {
            step(inst, k);
        }
        evict_caches(&mut scratch);
        let t0 = Instant::now();
        step(inst, history);
        let dt = t0.elapsed();
        if rep > 0 {
            samples.push(dt);
        }
    }
    let min = *samples.iter().min().expect("at least one rep");
    (median(samples), min)
}

fn bench_hstf(sp: &PluginSearchPath, timing: Timing, rows: &mut Vec<Row>) {
    let view: Vec<u8> = (0..224 * 224 * 3).map(|i| (i * 7 % 251) as u8).collect();
    let settings = [
        (
            "adaptive grid ≤4 tiles",
            json!({"max_tiles": 4, "emit_region": false}),
        ),
        (
            "adaptive grid ≤4 tiles, R_t copied out",
            json!({"max_tiles": 4, "emit_region": true}),
        ),
        (
            "fixed 2×2 grid",
            json!({"grids": [[2, 2]], "emit_region": false}),
        ),
    ];
    for (label, extra) in settings {
        let mut config = json!({"meters_per_pixel": 1.0, "max_extent_m": 1024, "origin": [-512.0, 512.0], "tile_size": 224});
        config
            .as_object_mut()
            .unwrap()
            .extend(extra.as_object().unwrap().clone());
        let spec = PluginSpec {
            config,
            ..PluginSpec::new(PluginKind::MapBuilder, "aeronav.hstf")
        };
        let mut inst = sp.load(&spec).unwrap_or_else(|e| panic!("{e}"));
        // New ground each timed step (R_t grows, every output pixel is rendered), then a view
        // inside the last one's footprint (R_t stays, only what reads the new view is rendered).
        for revisit in [false, true] {
            for &h in &HISTORY {
                let (median, min) = time_step(&mut inst, h, timing, |inst, k| {
                    let p = if revisit && k == h {
                        let (x, y) = position(h - 1);
                        [x, y, 40.0, 30.0]
                    } else {
                        pose(k, 100.0)
                    };
                    let inputs = [
                        TensorRef::new("view", &[224, 224, 3], &view).unwrap(),
                        TensorRef::new("pose", &[4], &p).unwrap(),
                    ];
                    inst.process(&inputs).unwrap_or_else(|e| panic!("{e}"));
                });
                let timed = if revisit {
                    "; timed view 40 m, inside the last one"
                } else {
                    ""
                };
                rows.push(Row {
                    plugin: "hstf",
                    setting: format!("224² views, 100 m side, 1 m/px, 224² tiles, {label}{timed}"),
                    history: h,
                    median,
                    min,
                });
            }
        }
    }
}

fn bench_sta(sp: &PluginSearchPath, timing: Timing, rows: &mut Vec<Row>) {
    for d in [384usize, 1280] {
        let spec = PluginSpec {
            config: json!({"radii": [1, 2, 3], "pool_grid": [2, 2], "max_history": 128}),
            ..PluginSpec::new(PluginKind::HistoryCropper, "aeronav.sta")
        };
        let mut inst = sp.load(&spec).unwrap_or_else(|e| panic!("{e}"));
        // v^g_t of a 2×2 AnyRes mosaic at 7×7 cells per tile; per-step views at 7×7.
        let map: Vec<f32> = (0..14 * 14 * d).map(|i| (i % 97) as f32 * 0.01).collect();
        let view: Vec<f32> = (0..7 * 7 * d).map(|i| (i % 89) as f32 * 0.01).collect();
        let grid_from_world = [14.0 / 800.0, 0.0, 7.0, 0.0, -14.0 / 800.0, 7.0];
        for &h in &HISTORY {
            let (median, min) = time_step(&mut inst, h, timing, |inst, k| {
                let p = pose(k, 100.0);
                let xy = [p[0], p[1]];
                let inputs = [
                    TensorRef::new("map_features", &[14, 14, d], &map).unwrap(),
                    TensorRef::new("grid_from_world", &[2, 3], &grid_from_world).unwrap(),
                    TensorRef::new("view_features", &[7, 7, d], &view).unwrap(),
                    TensorRef::new("position", &[2], &xy).unwrap(),
                ];
                inst.process(&inputs).unwrap_or_else(|e| panic!("{e}"));
            });
            rows.push(Row {
                plugin: "sta",
                setting: format!("map 14×14×{d}, views 7×7×{d}, N_τ = 4, radii 1/2/3 (29 slots)"),
                history: h,
                median,
                min,
            });
        }
    }
}

fn bench_pnaq(sp: &PluginSearchPath, timing: Timing, rows: &mut Vec<Row>) {
    // The default bundle's decision rule, with budgets large enough that every step is decided
    // by the heads (no step limit, no questions).
    let spec = PluginSpec {
        config: json!({"variant": "paper", "stop_threshold": 0.7, "horizontal_scale_m": 50.0,
                       "vertical_scale_m": 10.0, "max_steps": 1_000_000, "question_budget": 0}),
        ..PluginSpec::new(PluginKind::Decision, "aeronav.pnaq")
    };
    let mut inst = sp.load(&spec).unwrap_or_else(|e| panic!("{e}"));
    let (horizontal, vertical, stop, progress, ask) =
        ([0.3f32, -0.2], 0.1f32, -3.0f32, 0.2f32, -5.0f32);
    for &h in &HISTORY {
        let (median, min) = time_step(&mut inst, h, timing, |inst, k| {
            let p = pose(k, 100.0);
            let pose = [p[0], p[1], 50.0, p[3]];
            let inputs = [
                TensorRef::new("pose", &[4], &pose).unwrap(),
                TensorRef::new("horizontal", &[2], &horizontal).unwrap(),
                TensorRef::scalar("vertical", &vertical).unwrap(),
                TensorRef::scalar("stop_logit", &stop).unwrap(),
                TensorRef::scalar("progress_logit", &progress).unwrap(),
                TensorRef::scalar("ask_logit", &ask).unwrap(),
            ];
            let out = inst.process(&inputs).unwrap_or_else(|e| panic!("{e}"));
            assert_eq!(
                out.scalar::<i64>("decision").expect("decision"),
                0,
                "a move"
            );
        });
        rows.push(Row {
            plugin: "pnaq",
            setting: "paper variant, one move decided from the heads".into(),
            history: h,
            median,
            min,
        });
    }
}

fn main() {
    let args: Vec<String> = std::env::args().collect();
    let mut reps = 15usize;
    let mut json_out: Option<String> = None;
    let mut cold = false;
    let mut i = 1;
    while i < args.len() {
        match args[i].as_str() {
            "--reps" => {
                reps = args
                    .get(i + 1)
                    .and_then(|v| v.parse().ok())
                    .filter(|&n| n > 0)
                    .unwrap_or_else(|| {
                        eprintln!("--reps needs a positive integer");
                        std::process::exit(2)
                    });
                i += 2;
            }
            "--cold" => {
                cold = true;
                i += 1;
            }
            "--json" => {
                json_out = args.get(i + 1).cloned();
                i += 2;
            }
            other => {
                eprintln!(
                    "unknown argument `{other}`; usage: plugin_steps [--reps N] [--cold] [--json FILE]"
                );
                std::process::exit(2);
            }
        }
    }
    let sp = search_path();
    let mut rows = Vec::new();
    let timing = Timing { reps, cold };
    bench_hstf(&sp, timing, &mut rows);
    bench_sta(&sp, timing, &mut rows);
    bench_pnaq(&sp, timing, &mut rows);

    let threads = std::thread::available_parallelism().map_or(0, |n| n.get());
    let caches = if cold {
        "caches evicted before each timed call"
    } else {
        "warm caches"
    };
    println!("plugin per-step cost through the C ABI; median and min of {reps} runs; {caches}; {threads} hardware threads\n");
    println!("| plugin | setting | history (steps) | median µs | min µs | median / history 1 |");
    println!("|---|---|---:|---:|---:|---:|");
    for row in &rows {
        let base = rows
            .iter()
            .find(|r| r.plugin == row.plugin && r.setting == row.setting && r.history == HISTORY[0])
            .map_or(row.median, |r| r.median);
        println!(
            "| {} | {} | {} | {:.1} | {:.1} | {:.2} |",
            row.plugin,
            row.setting,
            row.history,
            row.median.as_secs_f64() * 1e6,
            row.min.as_secs_f64() * 1e6,
            row.median.as_secs_f64() / base.as_secs_f64()
        );
    }
    if let Some(path) = json_out {
        let list: Vec<_> = rows
            .iter()
            .map(|r| {
                json!({"plugin": r.plugin, "setting": r.setting, "history": r.history,
                       "median_us": r.median.as_secs_f64() * 1e6, "min_us": r.min.as_secs_f64() * 1e6})
            })
            .collect();
        let text = serde_json::to_string_pretty(&json!({"reps": reps, "cold": cold, "rows": list}))
            .expect("json");
        std::fs::write(&path, text).unwrap_or_else(|e| {
            eprintln!("cannot write {path}: {e}");
            std::process::exit(1)
        });
    }
}
