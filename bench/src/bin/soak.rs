//! Soak: one long episode (10,000 world steps by default) in the built-in world, sampling the
//! process's resident memory (VmRSS of /proc/self/status) every N steps, to show that memory stays
//! flat after warm-up: growth from the end of warm-up to the end of the run must stay under 5 %.
//! A measurement that is reported, not a timed test.
//!
//! `cargo run --release -p aeronav-bench --bin soak -- [--steps 10000] [--pipeline citynav|aerialvla]
//!  [--bundle models/default] [--sample-every 100] [--warmup 1000] [--json FILE]`
//!
//! The run is a single episode: asking is off and the navigator may not stop
//! (`NavigatorOptions::may_stop`), and the pipeline's step limit is raised to the run's length
//! (AerialVLA: pnaq's `max_steps`; CityNav: `pipelines.citynav.max_steps` in a copy of the
//! manifest, a temporary directory of links to the bundle's files). CityNav keeps the manifest's
//! history mode (`reset`: the history empties when it reaches its size); AerialVLA's hstf canvas
//! has a fixed extent and STA keeps a bounded number of past steps. The host is the benchmark's
//! (`aeronav_bench::drive::host_episode`): it keeps the drone inside the world by refusing moves
//! the world cannot show. An episode that ends before the run's last step is an error.

use std::path::{Path, PathBuf};
use std::sync::Arc;
use std::time::Instant;

use aeronav_bench::drive::{bench_options, bench_overrides, host_episode, BenchWorld};
use aeronav_bench::{BenchError, Result};
use aeronav_core::navigator::{Action, Decision, Navigator, PipelineKind};
use serde_json::json;

struct Args {
    steps: usize,
    pipeline: PipelineKind,
    bundle: PathBuf,
    sample_every: usize,
    warmup: usize,
    json: Option<PathBuf>,
    seed: u64,
    episode: usize,
}

fn usage() -> ! {
    eprintln!(
        "usage: soak [--steps N] [--pipeline citynav|aerialvla] [--bundle DIR] [--sample-every N] [--warmup N] [--json FILE] [--seed S] [--episode I]"
    );
    std::process::exit(2)
}

fn parse_args() -> Args {
    let mut a = Args {
        steps: 10_000,
        pipeline: PipelineKind::CityNav,
        bundle: PathBuf::from("models/default"),
        sample_every: 100,
        warmup: 1000,
        json: None,
        seed: 2000,
        episode: 0,
    };
    let mut it = std::env::args().skip(1);
    while let Some(flag) = it.next() {
        let mut value = || it.next().unwrap_or_else(|| usage());
        let number = |s: String| s.parse::<usize>().unwrap_or_else(|_| usage());
        match flag.as_str() {
            "--steps" => a.steps = number(value()),
            "--pipeline" => {
                a.pipeline = PipelineKind::parse(&value()).unwrap_or_else(|| usage());
            }
            "--bundle" => a.bundle = PathBuf::from(value()),
            "--sample-every" => a.sample_every = number(value()).max(1),
            "--warmup" => a.warmup = number(value()),
            "--json" => a.json = Some(PathBuf::from(value())),
            "--seed" => a.seed = number(value()) as u64,
            "--episode" => a.episode = number(value()),
            "-h" | "--help" => usage(),
            _ => usage(),
        }
    }
    if a.warmup >= a.steps {
        eprintln!(
            "soak: --warmup ({}) must be below --steps ({})",
            a.warmup, a.steps
        );
        std::process::exit(2);
    }
    a
}

/// Resident set size of this process in KiB (VmRSS).
fn rss_kib() -> Result<u64> {
    let path = Path::new("/proc/self/status");
    let text = std::fs::read_to_string(path).map_err(|e| BenchError::io(path, "read", e))?;
    text.lines()
        .find_map(|l| l.strip_prefix("VmRSS:"))
        .and_then(|v| v.trim().trim_end_matches("kB").trim().parse().ok())
        .ok_or_else(|| BenchError::format(path, "no VmRSS line"))
}

/// A directory of links to the bundle's files with `pipelines.citynav.max_steps` raised to
/// `max_steps`, so that the step limit does not end the soak. Removed on drop.
struct RaisedLimitBundle {
    dir: PathBuf,
}

impl RaisedLimitBundle {
    fn new(bundle: &Path, max_steps: usize) -> Result<RaisedLimitBundle> {
        let bundle = bundle
            .canonicalize()
            .map_err(|e| BenchError::io(bundle, "resolve", e))?;
        let dir = std::env::temp_dir().join(format!("aeronav-soak-{}", std::process::id()));
        std::fs::create_dir_all(&dir).map_err(|e| BenchError::io(&dir, "create", e))?;
        let entries = std::fs::read_dir(&bundle).map_err(|e| BenchError::io(&bundle, "list", e))?;
        for entry in entries {
            let entry = entry.map_err(|e| BenchError::io(&bundle, "list", e))?;
            let name = entry.file_name();
            if name == "manifest.json" {
                continue;
            }
            let link = dir.join(&name);
            std::os::unix::fs::symlink(entry.path(), &link)
                .map_err(|e| BenchError::io(&link, "link", e))?;
        }
        let manifest_path = bundle.join("manifest.json");
        let text = std::fs::read_to_string(&manifest_path)
            .map_err(|e| BenchError::io(&manifest_path, "read", e))?;
        let mut manifest: serde_json::Value = serde_json::from_str(&text)
            .map_err(|e| BenchError::format(&manifest_path, e.to_string()))?;
        manifest["pipelines"]["citynav"]["max_steps"] = json!(max_steps);
        let out = dir.join("manifest.json");
        std::fs::write(&out, serde_json::to_vec_pretty(&manifest).expect("JSON"))
            .map_err(|e| BenchError::io(&out, "write", e))?;
        Ok(RaisedLimitBundle { dir })
    }
}

impl Drop for RaisedLimitBundle {
    fn drop(&mut self) {
        let _ = std::fs::remove_dir_all(&self.dir);
    }
}

#[derive(Default)]
struct Counters {
    refused_moves: usize,
    model_decisions: usize,
}

/// The episode must last the whole run: a STOP (only the step limit can give one) or an ASK
/// (asking is off) before its last step is an error.
fn unexpected(d: &Decision, done: usize, steps: usize) -> BenchError {
    let found = match &d.action {
        Action::Stop { reason } => format!("STOP ({reason}) at step {done} of {steps}"),
        Action::Ask { question } => format!("ASK \"{question}\" at step {done}"),
        Action::Move { .. } => format!("MOVE at step {done}"),
    };
    BenchError::invalid(
        "soak episode",
        "one episode of MOVEs to the end of the run (stopping and asking are off)",
        found,
    )
}

/// Steps `steps` world steps of one episode through the benchmark host, calling `sample(step)`
/// after every step.
fn soak(
    nav: &Arc<Navigator>,
    bw: &BenchWorld,
    steps: usize,
    mut sample: impl FnMut(usize) -> Result<()>,
) -> Result<Counters> {
    let mut c = Counters::default();
    let mut done = 0;
    host_episode(nav, bw, steps, None, |step| {
        done += 1;
        c.model_decisions += usize::from(step.decision.ran_model);
        c.refused_moves += usize::from(step.rejected);
        sample(done)?;
        match step.decision.action {
            Action::Move { .. } => Ok(()),
            _ => Err(unexpected(&step.decision, done, steps)),
        }
    })?;
    Ok(c)
}

fn main() {
    if let Err(e) = run() {
        eprintln!("soak: {e}");
        std::process::exit(1);
    }
}

fn run() -> Result<()> {
    let args = parse_args();
    let raised;
    let bundle = match args.pipeline {
        PipelineKind::CityNav => {
            raised = RaisedLimitBundle::new(&args.bundle, args.steps + 1)?;
            raised.dir.clone()
        }
        PipelineKind::AerialVla => args.bundle.clone(),
    };
    let overrides = bench_overrides(args.pipeline, args.steps + 1, true);
    let rss_before_open = rss_kib()?;
    let options = aeronav_core::navigator::NavigatorOptions {
        may_stop: false,
        ..bench_options(args.pipeline, &overrides, None)
    };
    let nav = Arc::new(Navigator::open(&bundle, options)?);
    let bw = BenchWorld::new(args.seed, args.episode)?;
    let rss_opened = rss_kib()?;

    let started = Instant::now();
    let mut samples: Vec<(usize, u64)> = vec![(0, rss_opened)];
    let (every, total) = (args.sample_every, args.steps);
    let counters = soak(&nav, &bw, total, |step| {
        if step % every == 0 || step == total || step == args.warmup {
            let rss = rss_kib()?;
            samples.push((step, rss));
            if step % (every * 10) == 0 {
                eprintln!(
                    "soak: step {step}/{total}, RSS {:.1} MiB, {:.0} s",
                    rss as f64 / 1024.0,
                    started.elapsed().as_secs_f64()
                );
            }
        }
        Ok(())
    })?;
    let seconds = started.elapsed().as_secs_f64();

    let at = |step: usize| {
        samples
            .iter()
            .find(|(s, _)| *s >= step)
            .map_or(samples.last().expect("samples").1, |(_, r)| *r)
    };
    let warm = at(args.warmup);
    let end = samples.last().expect("samples").1;
    let peak_after_warmup = samples
        .iter()
        .filter(|(s, _)| *s >= args.warmup)
        .map(|(_, r)| *r)
        .max()
        .unwrap_or(end);
    let growth = (end as f64 - warm as f64) / warm as f64 * 100.0;
    let pass = growth < 5.0;
    let mib = |k: u64| k as f64 / 1024.0;

    println!(
        "soak: {} on {}, one episode of {} world steps ({} model decisions, {} moves refused to stay inside the world) in {:.0} s ({:.1} ms/step)",
        args.pipeline,
        args.bundle.display(),
        total,
        counters.model_decisions,
        counters.refused_moves,
        seconds,
        seconds * 1e3 / total as f64
    );
    println!(
        "RSS: before opening {:.1} MiB, navigator open {:.1} MiB, after warm-up (step {}) {:.1} MiB, end {:.1} MiB, peak after warm-up {:.1} MiB",
        mib(rss_before_open),
        mib(rss_opened),
        args.warmup,
        mib(warm),
        mib(end),
        mib(peak_after_warmup)
    );
    println!(
        "growth after warm-up: {growth:+.2} % ({}: must stay under 5 %)",
        if pass { "PASS" } else { "FAIL" }
    );
    let report = json!({
        "pipeline": args.pipeline.name(),
        "bundle": args.bundle,
        "steps": total,
        "warmup_steps": args.warmup,
        "sample_every": every,
        "episodes": 1,
        "model_decisions": counters.model_decisions,
        "refused_moves": counters.refused_moves,
        "seconds": seconds,
        "ms_per_step": seconds * 1e3 / total as f64,
        "rss_kib": {
            "before_open": rss_before_open,
            "opened": rss_opened,
            "after_warmup": warm,
            "end": end,
            "peak_after_warmup": peak_after_warmup,
        },
        "growth_percent": growth,
        "pass": pass,
        "samples": samples.iter().map(|(s, r)| json!([s, r])).collect::<Vec<_>>(),
    });
    let text = serde_json::to_string_pretty(&report).expect("JSON");
    match &args.json {
        Some(path) => {
            std::fs::write(path, text).map_err(|e| BenchError::io(path, "write", e))?;
            println!("JSON: {}", path.display());
        }
        None => println!("{}", serde_json::to_string(&report).expect("JSON")),
    }
    if !pass {
        std::process::exit(1);
    }
    Ok(())
}
