//! Two builds of the plugins, side by side in one process: two AerialVLA navigators on the same
//! bundle, one loading its plugins from `--base`, the other from `--main`, whose benchmark
//! episodes (the built-in world's, as `aeronav bench` drives them, after the same warm-up)
//! alternate ABBA, so that the machine's drift falls on both alike. Per side, the medians over
//! its episodes of each plugin's mean per step, of the plugins + glue share (as `aeronav bench`
//! computes it, over the steps that ran the model) and of the step.
//!
//! `cargo build --release -p aeronav-bench --bin plugin_ab && cp target/release/plugin_ab DIR &&
//! DIR/plugin_ab --base BASE --main MAIN [--bundle models/default] [--episodes 8] [--steps 100]`
//!
//! BASE and MAIN each hold the three libraries (`libaeronav_{hstf,sta,pnaq}.so`) of one build.
//! The navigator searches the running executable's directory before these, so the copy must sit
//! in a directory DIR without plugin libraries (`target/release` has this checkout's).

use std::collections::BTreeMap;
use std::path::PathBuf;
use std::sync::Arc;

use aeronav_bench::drive::{bench_options, bench_overrides, run_episode, BenchWorld, HostStep};
use aeronav_bench::stats::{median, StepSummary};
use aeronav_core::navigator::{Navigator, PipelineKind};

const PLUGINS: [&str; 3] = ["hstf", "sta", "pnaq"];

/// One episode's figures: each plugin's mean per step, the plugins + glue share, the mean step.
fn figures(steps: &[HostStep]) -> Option<Vec<f64>> {
    let timings: Vec<_> = steps
        .iter()
        .filter(|s| s.decision.ran_model)
        .map(HostStep::timing)
        .collect();
    let summary = StepSummary::of(&timings)?;
    let n = timings.len() as f64;
    let mut out: Vec<f64> = PLUGINS
        .iter()
        .map(|p| timings.iter().map(|t| t.stage(p)).sum::<f64>() / n)
        .collect();
    out.push(summary.plugins_and_glue_share * 100.0);
    out.push(summary.mean_total_ms);
    Some(out)
}

fn main() -> Result<(), Box<dyn std::error::Error>> {
    let mut bundle = PathBuf::from("models/default");
    let (mut base, mut main_dir) = (None::<PathBuf>, None::<PathBuf>);
    let (mut episodes, mut steps) = (8usize, 100usize);
    let mut args = std::env::args().skip(1);
    while let Some(a) = args.next() {
        let mut value = || args.next().ok_or(format!("{a} needs a value"));
        match a.as_str() {
            "--bundle" => bundle = value()?.into(),
            "--base" => base = Some(value()?.into()),
            "--main" => main_dir = Some(value()?.into()),
            "--episodes" => episodes = value()?.parse()?,
            "--steps" => steps = value()?.parse()?,
            other => {
                return Err(format!(
                    "unknown argument {other}; expected --base DIR, --main DIR, --bundle DIR, --episodes N or --steps N"
                )
                .into())
            }
        }
    }
    let (Some(base), Some(main_dir)) = (base, main_dir) else {
        return Err("--base DIR and --main DIR are required".into());
    };
    if episodes == 0 || steps == 0 {
        return Err("--episodes and --steps must be at least 1".into());
    }
    let exe_dir = std::env::current_exe()?
        .parent()
        .map(PathBuf::from)
        .unwrap_or_default();
    if exe_dir.join("libaeronav_hstf.so").exists() {
        return Err(format!(
            "{} holds plugin libraries, which both navigators would load: run a copy of this binary from a directory without them",
            exe_dir.display()
        )
        .into());
    }
    let pipeline = PipelineKind::AerialVla;
    let overrides: BTreeMap<_, _> = bench_overrides(pipeline, steps, true);
    let open = |dir: &PathBuf| -> Result<Arc<Navigator>, Box<dyn std::error::Error>> {
        let mut options = bench_options(pipeline, &overrides, None);
        options.plugin_dirs = vec![dir.clone()];
        Ok(Arc::new(Navigator::open(&bundle, options)?))
    };
    let world = BenchWorld::new(2000, 0)?;
    let sides = [("base", open(&base)?), ("main", open(&main_dir)?)];
    for (name, nav) in &sides {
        eprintln!(
            "{name}: plugins searched in {:?}",
            nav.plugins().search_dirs
        );
        // The benchmark's warm-up.
        run_episode(nav, &world, 3, None)?;
    }
    let mut per_side: [Vec<Vec<f64>>; 2] = [Vec::new(), Vec::new()];
    for k in 0..episodes {
        let order = if k % 2 == 0 { [0, 1] } else { [1, 0] };
        for i in order {
            let done = run_episode(&sides[i].1, &world, steps, None)?;
            per_side[i].push(figures(&done).ok_or("an episode with no step that ran the model")?);
        }
    }
    println!(
        "{episodes} episodes of {steps} world steps per side, alternating (ABBA); medians over the episodes"
    );
    println!();
    println!("| plugins | hstf (ms/step) | sta (ms/step) | pnaq (ms/step) | plugins + glue (% of the step) | step (ms) |");
    println!("|---|---:|---:|---:|---:|---:|");
    for (i, (name, _)) in sides.iter().enumerate() {
        let col = |c: usize| {
            let v: Vec<f64> = per_side[i].iter().map(|f| f[c]).collect();
            median(&v).unwrap_or(f64::NAN)
        };
        println!(
            "| {name} | {:.3} | {:.3} | {:.3} | {:.2} | {:.2} |",
            col(0),
            col(1),
            col(2),
            col(3),
            col(4)
        );
    }
    Ok(())
}
