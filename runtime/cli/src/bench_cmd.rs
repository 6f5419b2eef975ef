//! `aeronav bench`: the benchmark suite of `aeronav-bench` (both pipelines by stage, history
//! series, generation, cold start, memory, efficiency, side by side with the Python reference),
//! `aeronav bench dump` (one episode's observations and decisions for the reference), and the hidden
//! `cold-start-child` the suite spawns to time a fresh process.

use std::ffi::OsString;
use std::path::{Path, PathBuf};
use std::process::ExitCode;

use aeronav_bench::drive::{bench_overrides, dump_episode, open_navigator, BenchWorld};
use aeronav_bench::suite::{run_suite, SuiteOptions};
use aeronav_core::navigator::PipelineKind;

type CmdResult = Result<ExitCode, Box<dyn std::error::Error>>;

#[derive(clap::Args)]
#[command(args_conflicts_with_subcommands = true)]
pub struct BenchArgs {
    #[command(subcommand)]
    command: Option<BenchCommand>,
    /// One repetition of each measurement instead of several (a few minutes instead of ~15).
    #[arg(long)]
    quick: bool,
    /// Also write the report as JSON to this file.
    #[arg(long, value_name = "FILE")]
    json: Option<PathBuf>,
    /// The bundle directory.
    #[arg(long, default_value = "models/default")]
    bundle: PathBuf,
    /// Where the dumps, the chart (latency_vs_t.png), bench.md, bench.json and the reference's
    /// outputs go.
    #[arg(long, default_value = "bench-out", value_name = "DIR")]
    out: PathBuf,
    /// Python with numpy and onnxruntime for the reference (default: the set-up's venv).
    #[arg(long, value_name = "FILE")]
    python: Option<PathBuf>,
    /// Skip the Python reference (and the FLOP count and matmul peak it measures).
    #[arg(long)]
    no_python: bool,
    /// Skip cold start and peak memory (the child processes).
    #[arg(long)]
    no_cold_start: bool,
    /// Replay the reference after all of aeronav's episodes of a pipeline, as sessions 1 – 17
    /// did, instead of once after each episode.
    #[arg(long)]
    reference_after_all: bool,
    /// Test-unseen world (2000–2049) of the benchmark episode.
    #[arg(long, default_value_t = 2000)]
    world_seed: u64,
    /// Episode index within that world.
    #[arg(long, default_value_t = 0)]
    episode: usize,
}

#[derive(clap::Subcommand)]
enum BenchCommand {
    /// Run one episode (asking off) and dump its views, poses and decisions for the Python
    /// reference: `python bench/python/aeronav_reference.py replay --dump DIR`.
    Dump(DumpArgs),
    /// Several runs' bench.json side by side (a column per run, the medians, the targets on the
    /// medians) as markdown; with --readme, written between the README's summary markers.
    Summary(SummaryArgs),
    #[command(hide = true)]
    ColdStartChild(ChildArgs),
}

#[derive(clap::Args)]
struct DumpArgs {
    #[arg(long, default_value = "models/default")]
    bundle: PathBuf,
    #[arg(long, value_parser = ["aerialvla", "citynav"], default_value = "aerialvla")]
    pipeline: String,
    /// World steps (the AerialVLA step budget is raised to at least this).
    #[arg(long, default_value_t = 12)]
    steps: usize,
    /// The stop head cannot end the episode (AerialVLA stop_threshold 1).
    #[arg(long)]
    never_stop: bool,
    #[arg(long, default_value_t = 2000)]
    world_seed: u64,
    #[arg(long, default_value_t = 0)]
    episode: usize,
    #[arg(long, value_name = "DIR")]
    out: PathBuf,
}

#[derive(clap::Args)]
struct SummaryArgs {
    /// bench.json files of `aeronav bench` runs (each column is named after the file's directory).
    #[arg(required = true, value_name = "BENCH_JSON")]
    reports: Vec<PathBuf>,
    /// Replace the section between `<!-- aeronav bench summary: begin -->` and `… end -->` of
    /// this file with the summary.
    #[arg(long, value_name = "FILE")]
    readme: Option<PathBuf>,
}

#[derive(clap::Args)]
struct ChildArgs {
    #[arg(long)]
    dump: PathBuf,
    #[arg(long, default_value_t = 10)]
    steps: usize,
    #[arg(long)]
    bundle: Option<PathBuf>,
}

fn write(path: &Path, text: &str) -> Result<(), Box<dyn std::error::Error>> {
    std::fs::write(path, text).map_err(|e| format!("{}: {e}", path.display()).into())
}

pub fn run(args: &BenchArgs, ort_lib: Option<&Path>) -> CmdResult {
    match &args.command {
        Some(BenchCommand::ColdStartChild(c)) => {
            let ok = aeronav_bench::replay::cold_start_child(
                &c.dump,
                c.bundle.as_deref(),
                c.steps,
                ort_lib,
            )?;
            Ok(if ok {
                ExitCode::SUCCESS
            } else {
                ExitCode::FAILURE
            })
        }
        Some(BenchCommand::Dump(d)) => dump(d, ort_lib),
        Some(BenchCommand::Summary(a)) => summary(a),
        None => suite(args, ort_lib),
    }
}

fn summary(a: &SummaryArgs) -> CmdResult {
    use aeronav_bench::summary::{markdown, replace_section, Run};
    let runs = a
        .reports
        .iter()
        .map(|p| Run::load(p))
        .collect::<Result<Vec<_>, _>>()?;
    let mut command = String::from("aeronav bench summary");
    for r in &runs {
        command.push(' ');
        command.push_str(&r.path.display().to_string());
    }
    if let Some(readme) = &a.readme {
        command.push_str(&format!(" --readme {}", readme.display()));
    }
    let text = markdown(&runs, &command);
    match &a.readme {
        Some(path) => {
            let old = std::fs::read_to_string(path)
                .map_err(|e| format!("--readme {}: {e}", path.display()))?;
            write(path, &replace_section(&old, &text, path)?)?;
            eprintln!("wrote the benchmark summary into {}", path.display());
        }
        None => print!("{text}"),
    }
    Ok(ExitCode::SUCCESS)
}

fn dump(d: &DumpArgs, ort_lib: Option<&Path>) -> CmdResult {
    let pipeline = PipelineKind::parse(&d.pipeline).ok_or("--pipeline: aerialvla or citynav")?;
    let overrides = bench_overrides(pipeline, d.steps, d.never_stop);
    let nav = open_navigator(&d.bundle, pipeline, &overrides, ort_lib)?;
    let world = BenchWorld::new(d.world_seed, d.episode)?;
    let (dump, _) = dump_episode(&nav, &world, d.steps, &overrides, &d.out)?;
    println!(
        "dumped {} decisions of {} ({pipeline}) into {}",
        dump.steps.len(),
        dump.meta.episode_id,
        d.out.display()
    );
    Ok(ExitCode::SUCCESS)
}

fn suite(args: &BenchArgs, ort_lib: Option<&Path>) -> CmdResult {
    let python = if args.no_python {
        None
    } else {
        match &args.python {
            Some(p) => Some(p.clone()),
            None => {
                let found = aeronav_bench::python::default_python();
                if found.is_none() {
                    eprintln!("no Python reference: the set-up's venv is missing (run `bash models/setup.sh`, or pass --python / --no-python)");
                }
                found
            }
        }
    };
    let child_command = if args.no_cold_start {
        None
    } else {
        let mut c: Vec<OsString> = vec![std::env::current_exe()?.into_os_string()];
        if let Some(lib) = ort_lib {
            c.push("--ort-lib".into());
            c.push(lib.as_os_str().to_owned());
        }
        c.extend(["bench".into(), "cold-start-child".into()]);
        Some(c)
    };
    let bundle = args
        .bundle
        .canonicalize()
        .map_err(|e| format!("--bundle {}: {e}", args.bundle.display()))?;
    let opts = SuiteOptions {
        bundle,
        out_dir: args.out.clone(),
        quick: args.quick,
        ort_lib: ort_lib.map(Path::to_path_buf),
        python,
        child_command,
        world_seed: args.world_seed,
        episode_index: args.episode,
        reference_after_all: args.reference_after_all,
    };
    let report = run_suite(&opts, &mut |line| eprintln!("[bench] {line}"))?;
    let markdown = report.markdown();
    let json = serde_json::to_string_pretty(&report)?;
    write(&args.out.join("bench.md"), &markdown)?;
    write(&args.out.join("bench.json"), &json)?;
    if let Some(path) = &args.json {
        write(path, &json)?;
    }
    println!("{markdown}");
    eprintln!(
        "[bench] wrote {} and {}",
        args.out.join("bench.md").display(),
        args.out.join("bench.json").display()
    );
    let mismatched: Vec<String> = report
        .pipelines
        .iter()
        .filter_map(|p| p.parity.as_ref().map(|q| (p.pipeline, q)))
        .filter(|(_, q)| !q.mismatches.is_empty())
        .map(|(p, q)| format!("{p}: {}", q.mismatches.join("; ")))
        .collect();
    if mismatched.is_empty() {
        Ok(ExitCode::SUCCESS)
    } else {
        eprintln!(
            "error: the Python reference reached different decisions: {}",
            mismatched.join(" | ")
        );
        Ok(ExitCode::FAILURE)
    }
}
