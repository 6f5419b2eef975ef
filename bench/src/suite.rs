//! The whole benchmark, as `aeronav bench` runs it: both pipelines step by step (and the Python
//! reference on the same dumped observations), the history series, question generation, vision
//! efficiency against a measured fp32 peak, decoding against a measured memory bandwidth, cold
//! start and peak memory of child processes. Everything runs one thing at a time, so that the two
//! cores are never shared between the measured code and the benchmark.

use std::ffi::OsString;
use std::path::{Path, PathBuf};
use std::process::Command;
use std::time::Instant;

use aeronav_core::bundle::{pipeline_roles, Bundle, LoadOptions, DEFAULT_INTRA_THREADS};
use aeronav_core::image::ImageView;
use aeronav_core::navigator::PipelineKind;

use crate::chart::{latency_chart, Series};
use crate::child::{self, ColdSample};
use crate::drive::{
    bench_overrides, dump_episode, open_navigator, run_episode, BenchWorld, HostStep,
};
use crate::dump::read_rgb_npy;
use crate::error::{BenchError, Result};
use crate::graphs::{bench_generation, bench_vision, open_graph};
use crate::hardware::{load_average, machine, stream_read};
use crate::python::{Reference, ReplayReport};
use crate::report::{
    ColdStartResult, ColdSummary, DecoderBound, HistorySeries, PipelineResult, Report, Target,
    VisionGraphResult, VisionResult, REPORT_SCHEMA,
};
use crate::stats::{median, ratio, StepSummary, StepTiming};

/// History lengths the report lists.
pub const HISTORY_POINTS: [usize; 4] = [1, 10, 50, 100];
/// The bundle's 4-bit decoder variants the benchmark measures when they are there: `q4` on ONNX
/// Runtime's `MatMulNBits`, `q4_aeronav` on aeronav's Q4_1 and Q8_0 operators
/// (`aeronav_core::gguf_kernels`), and `q4_aeronav_q8`, the same with its layers' inputs in Q8_1
/// blocks.
pub const FOUR_BIT_DECODERS: [&str; 3] = ["q4", "q4_aeronav", "q4_aeronav_q8"];

pub struct SuiteOptions {
    pub bundle: PathBuf,
    /// Dumps, the chart, the markdown and the reference's outputs go here.
    pub out_dir: PathBuf,
    pub quick: bool,
    pub ort_lib: Option<PathBuf>,
    /// The set-up's Python; `None` skips the reference (and the FLOP count and peak).
    pub python: Option<PathBuf>,
    /// Program and leading arguments that start the cold-start child (`aeronav bench
    /// cold-start-child`); `None` skips cold start and memory.
    pub child_command: Option<Vec<OsString>>,
    pub world_seed: u64,
    pub episode_index: usize,
    /// The reference's replays after all of aeronav's episodes of a pipeline, in one process (as
    /// in sessions 1 – 17), instead of one replay after each episode.
    pub reference_after_all: bool,
}

/// Sizes of the runs.
#[derive(Debug, Clone, Copy)]
pub struct Plan {
    pub aerialvla_steps: usize,
    pub citynav_steps: usize,
    pub reps: usize,
    pub generation_reps: usize,
    pub generation_tokens: usize,
    pub vision_reps: usize,
    pub cold_reps: usize,
    pub cold_steps: usize,
    pub bandwidth_bytes: usize,
    pub peak_reps: usize,
}

impl Plan {
    pub fn new(quick: bool) -> Plan {
        if quick {
            Plan {
                aerialvla_steps: 100,
                citynav_steps: 30,
                reps: 1,
                generation_reps: 2,
                generation_tokens: 24,
                vision_reps: 5,
                cold_reps: 1,
                cold_steps: 5,
                bandwidth_bytes: 512 << 20,
                peak_reps: 5,
            }
        } else {
            Plan {
                aerialvla_steps: 100,
                citynav_steps: 60,
                reps: 3,
                generation_reps: 5,
                generation_tokens: 40,
                vision_reps: 15,
                cold_reps: 3,
                cold_steps: 10,
                bandwidth_bytes: 512 << 20,
                peak_reps: 20,
            }
        }
    }
}

/// Model-running steps of every repetition, as step timings.
fn model_steps(reps: &[Vec<HostStep>]) -> Vec<StepTiming> {
    reps.iter()
        .flatten()
        .filter(|s| s.decision.ran_model)
        .map(HostStep::timing)
        .collect()
}

fn ref_model_steps(r: &ReplayReport) -> Vec<StepTiming> {
    r.timings
        .iter()
        .flatten()
        .filter(|s| s.ran_model)
        .map(|s| s.timing())
        .collect()
}

/// Per step index, the median total over repetitions.
fn per_step_medians(reps: &[Vec<StepTiming>]) -> Vec<f64> {
    let n = reps.iter().map(Vec::len).max().unwrap_or(0);
    (0..n)
        .filter_map(|i| {
            let v: Vec<f64> = reps
                .iter()
                .filter_map(|r| r.get(i).map(|s| s.total_ms))
                .collect();
            median(&v)
        })
        .collect()
}

fn target(name: String, value: Option<f64>, goal: &str, ok: impl Fn(f64) -> bool) -> Target {
    Target {
        met: value.map(ok),
        name,
        value,
        target: goal.to_string(),
    }
}

struct PipelineRun {
    result: PipelineResult,
    aeronav_reps: Vec<Vec<StepTiming>>,
    python_reps: Vec<Vec<StepTiming>>,
}

fn run_pipeline(
    opts: &SuiteOptions,
    plan: &Plan,
    pipeline: PipelineKind,
    reference: Option<&Reference>,
    log: &mut dyn FnMut(&str),
) -> Result<PipelineRun> {
    let steps = match pipeline {
        PipelineKind::AerialVla => plan.aerialvla_steps,
        PipelineKind::CityNav => plan.citynav_steps,
    };
    let overrides = bench_overrides(pipeline, steps, true);
    log(&format!("{pipeline}: opening the navigator"));
    let nav = open_navigator(&opts.bundle, pipeline, &overrides, opts.ort_lib.as_deref())?;
    let bw = BenchWorld::new(opts.world_seed, opts.episode_index)?;
    run_episode(&nav, &bw, 3, None)?;
    let dump_dir = opts.out_dir.join(format!("dump-{pipeline}"));
    let mut reps = Vec::new();
    // Each aeronav episode is followed by one replay of the reference, so that the two sides of
    // the ratio are measured minutes apart at most, not a whole pipeline apart: this machine's
    // speed drifts by a quarter within minutes (bench/README.md, "Session 18").
    let mut replays = Vec::new();
    for rep in 0..plan.reps {
        log(&format!(
            "{pipeline}: episode {}/{} ({steps} world steps)",
            rep + 1,
            plan.reps
        ));
        reps.push(if rep == 0 {
            dump_episode(&nav, &bw, steps, &overrides, &dump_dir)?.1
        } else {
            run_episode(&nav, &bw, steps, None)?
        });
        if let Some(r) = reference.filter(|_| !opts.reference_after_all) {
            log(&format!(
                "{pipeline}: Python reference, replay {}/{}",
                rep + 1,
                plan.reps
            ));
            replays.push(
                r.replay(
                    &dump_dir,
                    1,
                    &opts
                        .out_dir
                        .join(format!("python-{pipeline}-{}.json", rep + 1)),
                )?,
            );
        }
    }
    drop(nav);
    if let Some(r) = reference.filter(|_| opts.reference_after_all) {
        log(&format!(
            "{pipeline}: Python reference, {} replays",
            plan.reps
        ));
        replays.push(r.replay(
            &dump_dir,
            plan.reps,
            &opts.out_dir.join(format!("python-{pipeline}.json")),
        )?);
    }
    let aeronav = StepSummary::of(&model_steps(&reps)).ok_or_else(|| {
        BenchError::invalid(
            format!("{pipeline} benchmark"),
            "decisions that ran the model",
            "none",
        )
    })?;
    let aeronav_reps: Vec<Vec<StepTiming>> = reps
        .iter()
        .map(|r| r.iter().map(HostStep::timing).collect())
        .collect();
    let (python, parity, python_reps) = match ReplayReport::merge(replays) {
        None => (None, None, Vec::new()),
        Some(report) => {
            let summary = StepSummary::of(&ref_model_steps(&report));
            let per_rep = report
                .timings
                .iter()
                .map(|rep| rep.iter().map(|s| s.timing()).collect())
                .collect();
            (summary, Some(report.parity), per_rep)
        }
    };
    Ok(PipelineRun {
        result: PipelineResult {
            pipeline,
            episode: bw.episode.id.clone(),
            world_steps: steps,
            reps: plan.reps,
            rejected_moves: reps[0].iter().filter(|s| s.rejected).count(),
            step_ratio: ratio(
                Some(aeronav.median_total_ms),
                python.as_ref().map(|p| p.median_total_ms),
            ),
            aeronav,
            python,
            parity,
            dump: dump_dir,
        },
        aeronav_reps,
        python_reps,
    })
}

fn history_series(out_dir: &Path, run: &PipelineRun) -> Result<HistorySeries> {
    let a = per_step_medians(&run.aeronav_reps);
    let p = per_step_medians(&run.python_reps);
    let at = |v: &[f64], t: usize| v.get(t - 1).copied();
    let points = |v: &[f64]| -> Vec<(f64, f64)> {
        v.iter()
            .enumerate()
            .map(|(i, ms)| ((i + 1) as f64, *ms))
            .collect()
    };
    let t: Vec<usize> = HISTORY_POINTS
        .iter()
        .copied()
        .filter(|t| *t <= a.len())
        .collect();
    let last = *t.last().unwrap_or(&1);
    let chart = out_dir.join("latency_vs_t.png");
    let mut series = vec![Series {
        label: "aeronav",
        colour: [31, 100, 200],
        points: points(&a),
    }];
    if !p.is_empty() {
        series.push(Series {
            label: "python reference",
            colour: [230, 120, 20],
            points: points(&p),
        });
    }
    let marks: Vec<f64> = t.iter().map(|t| *t as f64).collect();
    latency_chart(
        &chart,
        &format!(
            "{} step latency (ms) vs history length t",
            run.result.pipeline
        ),
        &series,
        &marks,
    )?;
    Ok(HistorySeries {
        pipeline: run.result.pipeline,
        aeronav_ms: t.iter().map(|t| at(&a, *t)).collect(),
        python_ms: t.iter().map(|t| at(&p, *t)).collect(),
        ratio_last_first: ratio(at(&a, last), at(&a, 1)),
        python_ratio_last_first: ratio(at(&p, last), at(&p, 1)),
        t,
        aeronav_series: a,
        python_series: p,
        chart,
    })
}

fn cold_summary(samples: Vec<ColdSample>) -> ColdSummary {
    let first: Vec<f64> = samples.iter().map(|s| s.first_decision_ms).collect();
    let open: Vec<f64> = samples.iter().filter_map(|s| s.child_open_ms).collect();
    let rss: Vec<f64> = samples
        .iter()
        .filter_map(|s| s.peak_rss_kib.map(|k| k as f64 / 1024.0))
        .collect();
    ColdSummary {
        first_decision_ms: median(&first).unwrap_or(0.0),
        open_ms: median(&open),
        peak_rss_mib: median(&rss),
        samples,
    }
}

fn cold_start(
    opts: &SuiteOptions,
    plan: &Plan,
    child_prefix: &[OsString],
    reference: Option<&Reference>,
    dump: &Path,
    log: &mut dyn FnMut(&str),
) -> Result<ColdStartResult> {
    let steps = plan.cold_steps.to_string();
    let bundle = opts.bundle.display().to_string();
    let dump_s = dump.display().to_string();
    let aeronav_cmd = || {
        let mut c = Command::new(&child_prefix[0]);
        c.args(&child_prefix[1..])
            .args(["--dump", &dump_s, "--steps", &steps, "--bundle", &bundle]);
        c
    };
    let python_cmd = |r: &Reference, extra: &[&str]| {
        let mut args = vec![
            "cold", "--dump", &dump_s, "--steps", &steps, "--bundle", &bundle,
        ];
        args.extend_from_slice(extra);
        r.command(&args)
    };
    // The reference as aeronav encodes the map: one image per vision call.
    let per_image = ["--map-images-per-call", "1"];
    let uncached_cmd = || {
        let mut c = aeronav_cmd();
        c.env(aeronav_core::graph_cache::GRAPH_CACHE_ENV, "off");
        c
    };
    let stderr = opts.out_dir.join("cold-start-stderr.txt");
    log("cold start: one untimed child each (page cache, graph cache), then the timed ones");
    child::measure(aeronav_cmd(), &stderr)?;
    if let Some(r) = reference {
        child::measure(python_cmd(r, &[]), &stderr)?;
    }
    let (mut ours, mut uncached, mut theirs) = (Vec::new(), Vec::new(), Vec::new());
    let mut theirs_per_image = Vec::new();
    for _ in 0..plan.cold_reps.max(1) {
        ours.push(child::measure(aeronav_cmd(), &stderr)?);
        uncached.push(child::measure(uncached_cmd(), &stderr)?);
        if let Some(r) = reference {
            theirs.push(child::measure(python_cmd(r, &[]), &stderr)?);
            theirs_per_image.push(child::measure(python_cmd(r, &per_image), &stderr)?);
        }
    }
    for s in ours
        .iter()
        .chain(&uncached)
        .chain(&theirs)
        .chain(&theirs_per_image)
    {
        crate::replay::require_no_mismatch("cold-start child", &s.mismatches)?;
    }
    // What the child's navigator hashes when it opens: the files of the graphs it loads.
    let load = LoadOptions {
        ort_library: opts.ort_lib.clone(),
        roles: Some(pipeline_roles("aerialvla", false)),
        ..LoadOptions::default()
    };
    let t0 = Instant::now();
    let problems = Bundle::open(&opts.bundle)?.verify_for_load(&load);
    let verify_ms = t0.elapsed().as_secs_f64() * 1e3;
    if !problems.is_empty() {
        return Err(BenchError::invalid(
            format!("bundle {}", opts.bundle.display()),
            "no verification problems",
            format!("{} problems", problems.len()),
        ));
    }
    let aeronav = cold_summary(ours);
    let python = reference.map(|_| cold_summary(theirs));
    Ok(ColdStartResult {
        steps_replayed: plan.cold_steps,
        cold_start_ratio: ratio(
            Some(aeronav.first_decision_ms),
            python.as_ref().map(|p| p.first_decision_ms),
        ),
        peak_rss_ratio: ratio(
            aeronav.peak_rss_mib,
            python.as_ref().and_then(|p| p.peak_rss_mib),
        ),
        aeronav,
        aeronav_no_graph_cache: Some(cold_summary(uncached)),
        python,
        python_map_one_image_per_call: reference.map(|_| cold_summary(theirs_per_image)),
        aeronav_bundle_verify_ms: verify_ms,
    })
}

fn vision(
    opts: &SuiteOptions,
    plan: &Plan,
    reference: &Reference,
    view_npy: &Path,
    log: &mut dyn FnMut(&str),
) -> Result<VisionResult> {
    log("vision: fp32 matmul peak (Python child)");
    let (ort_peak, np_peak, what) = reference.peak(1024, plan.peak_reps)?;
    let peak = ort_peak.max(np_peak);
    let (w, h, pixels) = read_rgb_npy(view_npy)?;
    let view = ImageView::packed(w, h, &pixels)?;
    let bundle = Bundle::open(&opts.bundle)?;
    let mut roles: Vec<(String, Option<String>)> = Vec::new();
    for role in ["vision", "map_vision"] {
        if bundle.manifest.graphs.contains_key(role) {
            roles.push((role.into(), None));
        }
        if let Some(vs) = bundle.manifest.variants.get(role) {
            roles.extend(vs.keys().map(|v| (role.to_string(), Some(v.clone()))));
        }
    }
    let mut graphs = Vec::new();
    for (role, variant) in roles {
        log(&format!(
            "vision: {role} {}",
            variant.as_deref().unwrap_or("")
        ));
        let graph = open_graph(
            &opts.bundle,
            &role,
            variant.as_deref(),
            opts.ort_lib.as_deref(),
        )?;
        let flops = reference.flops(&graph.path, &[("batch", 1)])?;
        let mut timings = Vec::new();
        for batch in [1, 5] {
            timings.push(bench_vision(&graph, &view, batch, plan.vision_reps)?);
        }
        let best = timings
            .iter()
            .map(|t| flops / 1e9 * t.batch as f64 / (t.median_ms / 1e3))
            .fold(0.0, f64::max);
        graphs.push(VisionGraphResult {
            role,
            variant,
            file: graph.path.display().to_string(),
            gflop_per_image: flops / 1e9,
            timings,
            best_gflops: best,
            fraction_of_peak: best / peak,
        });
    }
    Ok(VisionResult {
        peak_ort_gflops: ort_peak,
        peak_numpy_gflops: np_peak,
        peak_gflops: peak,
        peak_what: what,
        graphs,
    })
}

fn targets(r: &Report) -> Vec<Target> {
    let mut out = Vec::new();
    for p in &r.pipelines {
        out.push(target(
            format!("{} step latency, aeronav / Python", p.pipeline),
            p.step_ratio,
            "≤ 0.7",
            |v| v <= 0.7,
        ));
    }
    for p in &r.pipelines {
        out.push(target(
            format!("{} plugins + glue share of the step", p.pipeline),
            Some(p.aeronav.plugins_and_glue_share),
            "≤ 0.02",
            |v| v <= 0.02,
        ));
    }
    if let Some(h) = &r.history {
        out.push(target(
            format!(
                "{} latency(t = {}) / latency(t = 1)",
                h.pipeline,
                h.t.last().unwrap_or(&1)
            ),
            h.ratio_last_first,
            "≤ 1.25",
            |v| v <= 1.25,
        ));
    }
    let cold = r.cold_start.as_ref();
    out.push(target(
        "peak RSS, aeronav / Python".into(),
        cold.and_then(|c| c.peak_rss_ratio),
        "≤ 0.5",
        |v| v <= 0.5,
    ));
    out.push(target(
        "cold start, aeronav / Python".into(),
        cold.and_then(|c| c.cold_start_ratio),
        "≤ 0.5",
        |v| v <= 0.5,
    ));
    match &r.vision {
        Some(v) => {
            for g in &v.graphs {
                out.push(target(
                    format!(
                        "{}{} GFLOP/s / fp32 peak",
                        g.role,
                        g.variant
                            .as_ref()
                            .map(|v| format!(" ({v})"))
                            .unwrap_or_default()
                    ),
                    Some(g.fraction_of_peak),
                    "≥ 0.4 (or a faster int8 variant)",
                    |v| v >= 0.4,
                ));
            }
        }
        None => out.push(target(
            "vision GFLOP/s / fp32 peak".into(),
            None,
            "≥ 0.4",
            |v| v >= 0.4,
        )),
    }
    out.push(target(
        "4-bit decode, the variant nearest its bound: bandwidth bound / measured tokens/s".into(),
        r.decoder_bound.as_ref().map(|b| b.ratio),
        "≤ 2",
        |v| v <= 2.0,
    ));
    out
}

/// Runs the benchmark; `log` receives progress lines.
pub fn run_suite(opts: &SuiteOptions, log: &mut dyn FnMut(&str)) -> Result<Report> {
    let started = Instant::now();
    let plan = Plan::new(opts.quick);
    std::fs::create_dir_all(&opts.out_dir)
        .map_err(|e| BenchError::io(&opts.out_dir, "cannot create", e))?;
    let machine = machine();
    let reference = match &opts.python {
        Some(p) => Some(Reference::install(p, &opts.out_dir)?),
        None => None,
    };
    let python_versions = match &reference {
        Some(r) => Some(serde_json::Value::String(r.versions()?)),
        None => None,
    };

    let aerial = run_pipeline(
        opts,
        &plan,
        PipelineKind::AerialVla,
        reference.as_ref(),
        log,
    )?;
    let history = history_series(&opts.out_dir, &aerial)?;
    let city = run_pipeline(opts, &plan, PipelineKind::CityNav, reference.as_ref(), log)?;

    log("generation: fp32 decoder");
    let instruction = BenchWorld::new(opts.world_seed, opts.episode_index)?
        .episode
        .instruction;
    let mut generation = vec![bench_generation(
        &opts.bundle,
        None,
        opts.ort_lib.as_deref(),
        &instruction,
        plan.generation_tokens,
        plan.generation_reps,
    )?];
    let decoder_variants = Bundle::open(&opts.bundle)?
        .manifest
        .variants
        .get("decoder")
        .cloned()
        .unwrap_or_default();
    for variant in FOUR_BIT_DECODERS {
        if decoder_variants.contains_key(variant) {
            log(&format!("generation: {variant} decoder"));
            generation.push(bench_generation(
                &opts.bundle,
                Some(variant),
                opts.ort_lib.as_deref(),
                &instruction,
                plan.generation_tokens,
                plan.generation_reps,
            )?);
        }
    }

    log("memory bandwidth");
    let bandwidth = stream_read(plan.bandwidth_bytes, DEFAULT_INTRA_THREADS, 7);
    let decoder_bounds: Vec<DecoderBound> = generation
        .iter()
        .filter(|g| FOUR_BIT_DECODERS.contains(&g.variant.as_str()))
        .map(|g| {
            let bound = bandwidth.gb_per_s * 1e9 / g.weight_bytes as f64;
            DecoderBound {
                variant: g.variant.clone(),
                weight_bytes: g.weight_bytes,
                bandwidth_gb_per_s: bandwidth.gb_per_s,
                bound_tokens_per_s: bound,
                measured_tokens_per_s: g.decode_tokens_per_s,
                ratio: bound / g.decode_tokens_per_s,
            }
        })
        .collect();
    let decoder_bound = decoder_bounds
        .iter()
        .min_by(|a, b| a.ratio.total_cmp(&b.ratio))
        .cloned();

    let first_view = aerial.result.dump.join("views/0000.npy");
    let vision = match &reference {
        Some(r) => Some(vision(opts, &plan, r, &first_view, log)?),
        None => None,
    };
    let cold_start = match &opts.child_command {
        Some(prefix) if !prefix.is_empty() => Some(cold_start(
            opts,
            &plan,
            prefix,
            reference.as_ref(),
            &aerial.result.dump,
            log,
        )?),
        _ => None,
    };

    let mut report = Report {
        schema: REPORT_SCHEMA,
        aeronav_version: env!("CARGO_PKG_VERSION").to_string(),
        quick: opts.quick,
        bundle: opts.bundle.clone(),
        machine,
        load_average_end: load_average(),
        intra_op_threads: DEFAULT_INTRA_THREADS,
        python: python_versions,
        pipelines: vec![aerial.result, city.result],
        history: Some(history),
        generation,
        decoder_bound,
        decoder_bounds,
        vision,
        cold_start,
        bandwidth,
        targets: Vec::new(),
        wall_s: 0.0,
    };
    report.targets = targets(&report);
    report.wall_s = started.elapsed().as_secs_f64();
    Ok(report)
}
