//! CityNav's two images as one batch on the shared pool against side by side, one per core
//! (`pipelines.citynav.side_by_side`), in one process: two CityNav navigators on the same bundle
//! whose benchmark episodes (the built-in world's, as `aeronav bench` drives them, after the same
//! warm-up) alternate ABBA, so that the machine's drift falls on both alike. Per side, the
//! medians over its episodes of the mean vision stage and the mean step (over the steps that ran
//! the model). The two sides must take the same actions: the program fails if they do not.
//!
//! `cargo run --release -p aeronav-bench --bin citynav_ab -- [--bundle models/default] [--episodes 8] [--steps 60]`

use std::collections::BTreeMap;
use std::path::PathBuf;
use std::sync::Arc;

use aeronav_bench::drive::{bench_options, bench_overrides, run_episode, BenchWorld, HostStep};
use aeronav_bench::stats::median;
use aeronav_core::navigator::{Navigator, PipelineKind};

/// One episode's mean vision stage and mean step over the steps that ran the model.
fn figures(steps: &[HostStep]) -> Option<[f64; 2]> {
    let ran: Vec<_> = steps
        .iter()
        .filter(|s| s.decision.ran_model)
        .map(HostStep::timing)
        .collect();
    if ran.is_empty() {
        return None;
    }
    let n = ran.len() as f64;
    Some([
        ran.iter().map(|t| t.stage("vision")).sum::<f64>() / n,
        ran.iter().map(|t| t.total_ms).sum::<f64>() / n,
    ])
}

fn main() -> Result<(), Box<dyn std::error::Error>> {
    let mut bundle = PathBuf::from("models/default");
    let (mut episodes, mut steps) = (8usize, 60usize);
    let mut args = std::env::args().skip(1);
    while let Some(a) = args.next() {
        let mut value = || args.next().ok_or(format!("{a} needs a value"));
        match a.as_str() {
            "--bundle" => bundle = value()?.into(),
            "--episodes" => episodes = value()?.parse()?,
            "--steps" => steps = value()?.parse()?,
            other => {
                return Err(format!(
                    "unknown argument {other}; expected --bundle DIR, --episodes N or --steps N"
                )
                .into())
            }
        }
    }
    if episodes == 0 || steps == 0 {
        return Err("--episodes and --steps must be at least 1".into());
    }
    let pipeline = PipelineKind::CityNav;
    let overrides: BTreeMap<_, _> = bench_overrides(pipeline, steps, true);
    let open = |side_by_side: bool| -> Result<Arc<Navigator>, Box<dyn std::error::Error>> {
        let mut options = bench_options(pipeline, &overrides, None);
        options.citynav_side_by_side = Some(side_by_side);
        Ok(Arc::new(Navigator::open(&bundle, options)?))
    };
    let world = BenchWorld::new(2000, 0)?;
    let sides = [("one batch", open(false)?), ("side by side", open(true)?)];
    for (_, nav) in &sides {
        // The benchmark's warm-up.
        run_episode(nav, &world, 3, None)?;
    }
    let mut per_side: [Vec<[f64; 2]>; 2] = [Vec::new(), Vec::new()];
    let mut actions: [Vec<Vec<_>>; 2] = [Vec::new(), Vec::new()];
    for k in 0..episodes {
        let order = if k % 2 == 0 { [0, 1] } else { [1, 0] };
        for i in order {
            // Long enough for the other side's idle threads to stop spinning (ONNX Runtime's pool
            // worker spins for about 60 ms after a run, `bench/python/pool_spin.py`), so that
            // neither side's episode starts with the other's spinning thread on the second core.
            std::thread::sleep(std::time::Duration::from_millis(150));
            let done = run_episode(&sides[i].1, &world, steps, None)?;
            per_side[i].push(figures(&done).ok_or("an episode with no step that ran the model")?);
            actions[i].push(done.iter().map(|s| s.decision.action.clone()).collect());
        }
    }
    if actions[0] != actions[1] {
        return Err("the two sides took different actions in an episode".into());
    }
    println!(
        "{episodes} episodes of {steps} world steps per side, alternating (ABBA), the same {} actions in each episode on both sides; medians over the episodes of the means over the steps that ran the model",
        actions[0][0].len()
    );
    println!();
    println!("| CityNav images | vision (ms/step) | step (ms) |");
    println!("|---|---:|---:|");
    let ratio = |c: usize| {
        let v: Vec<f64> = (0..episodes)
            .map(|k| per_side[1][k][c] / per_side[0][k][c])
            .collect();
        median(&v).unwrap_or(f64::NAN)
    };
    for (i, (name, _)) in sides.iter().enumerate() {
        let col = |c: usize| {
            let v: Vec<f64> = per_side[i].iter().map(|f| f[c]).collect();
            median(&v).unwrap_or(f64::NAN)
        };
        println!("| {name} | {:.2} | {:.2} |", col(0), col(1));
    }
    println!(
        "| side by side / one batch, the median of the ratios within each episode pair | {:.3} | {:.3} |",
        ratio(0),
        ratio(1)
    );
    Ok(())
}
