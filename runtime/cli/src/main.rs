//! `aeronav`: the command-line front end. Each subcommand is a thin layer over a library crate; this
//! file only parses arguments, calls the library and turns errors into messages and exit codes.

mod bundle_cmd;
mod generate_cmd;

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
    /// Check or describe a model bundle.
    #[command(subcommand)]
    Bundle(bundle_cmd::BundleCommand),
    /// Generate text with a bundle's language model.
    Generate(generate_cmd::GenerateArgs),
}

fn main() -> ExitCode {
    let cli = Cli::parse();
    let result = match &cli.command {
        Command::Bundle(cmd) => bundle_cmd::run(cmd, cli.ort_lib.as_deref()),
        Command::Generate(args) => generate_cmd::run(args, cli.ort_lib.as_deref()),
    };
    match result {
        Ok(code) => code,
        Err(e) => {
            eprintln!("error: {e}");
            ExitCode::FAILURE
        }
    }
}
