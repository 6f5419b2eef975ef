//! `aeronav`: the command-line front end. Each subcommand is a thin layer over a library crate; this
//! file only parses arguments, calls the library and turns errors into messages and exit codes.

mod bench_cmd;
mod bundle_cmd;
mod dataset_citynav_cmd;
mod dataset_cmd;
mod generate_cmd;
mod plugins_cmd;
mod run_cmd;
mod world_cmd;

use std::path::PathBuf;
use std::process::ExitCode;

use clap::{Parser, Subcommand};

#[derive(Parser)]
#[command(
    name = "aeronav",
    version,
    about = "On-board vision-language navigation for drones"
)]
struct Cli {
    /// ONNX Runtime library to load (default: AERONAV_ORT_LIB, then the set-up cache, then next to
    /// this binary).
    #[arg(long, global = true, value_name = "FILE")]
    ort_lib: Option<PathBuf>,
    #[command(subcommand)]
    command: Command,
}

#[derive(Subcommand)]
enum Command {
    /// Run one navigation episode in the built-in world; writes trajectory.png and episode.json.
    Run(run_cmd::RunArgs),
    /// Run many episodes of a split and print the papers' tables; `eval merge` joins shards.
    Eval(run_cmd::EvalArgs),
    /// Benchmark both pipelines by stage, generation, cold start and memory against the Python reference.
    Bench(bench_cmd::BenchArgs),
    /// Check or describe a model bundle.
    #[command(subcommand)]
    Bundle(bundle_cmd::BundleCommand),
    /// Write training data for the trainable graphs (features from the runtime's own sessions).
    #[command(subcommand)]
    Dataset(dataset_cmd::DatasetCommand),
    /// Generate text with a bundle's language model.
    Generate(generate_cmd::GenerateArgs),
    /// List the plugins found on the search path.
    #[command(subcommand)]
    Plugins(PluginsCommand),
    /// Score trajectories (JSON lines) as the benchmarks' code does.
    Metrics(world_cmd::MetricsArgs),
    /// The built-in world: render it, generate episodes.
    World(world_cmd::WorldArgs),
}

#[derive(Subcommand)]
enum PluginsCommand {
    /// Kind, id, version, ABI version and path of every plugin found (bundle directory, next to
    /// this binary, AERONAV_PLUGIN_PATH); rejected files with the reason on stderr.
    List {
        /// Also search this bundle directory.
        #[arg(long)]
        bundle: Option<PathBuf>,
        #[arg(long)]
        json: bool,
    },
}

fn main() -> ExitCode {
    // First, while this is the process's only thread: ONNX Runtime reads it when it creates its
    // environment, and every child the binary spawns (the benchmark's, the reference's) inherits it.
    if std::env::var_os(aeronav_core::ort_env::TELEMETRY_OPT_OUT_ENV).is_none() {
        std::env::set_var(aeronav_core::ort_env::TELEMETRY_OPT_OUT_ENV, "1");
    }
    let cli = Cli::parse();
    let result = match &cli.command {
        Command::Bench(args) => bench_cmd::run(args, cli.ort_lib.as_deref()),
        Command::Run(args) => run_cmd::run(args, cli.ort_lib.as_deref()),
        Command::Eval(args) => run_cmd::eval(args, cli.ort_lib.as_deref()),
        Command::Bundle(cmd) => bundle_cmd::run(cmd, cli.ort_lib.as_deref()),
        Command::Dataset(cmd) => dataset_cmd::run(cmd, cli.ort_lib.as_deref()),
        Command::Generate(args) => generate_cmd::run(args, cli.ort_lib.as_deref()),
        Command::Plugins(PluginsCommand::List { bundle, json }) => {
            plugins_cmd::plugins_list(bundle.as_deref(), *json).map(|()| ExitCode::SUCCESS)
        }
        Command::Metrics(args) => world_cmd::metrics(args).map(|()| ExitCode::SUCCESS),
        Command::World(args) => world_cmd::world(args).map(|()| ExitCode::SUCCESS),
    };
    match result {
        Ok(code) => code,
        Err(e) => {
            eprintln!("error: {e}");
            ExitCode::FAILURE
        }
    }
}
