//! `aeronav dataset`: training data for the trainable graphs, computed with the runtime's own
//! sessions and plugins (see `aeronav_sim::dataset`).

use std::path::{Path, PathBuf};
use std::process::ExitCode;
use std::sync::Arc;

use aeronav_core::bundle::LoadOptions;
use aeronav_core::navigator::{Navigator, NavigatorOptions, PipelineKind, QuestionSource};
use aeronav_sim::dataset::{write_dataset, Behaviour, DatasetOptions, TRAINING_QUESTIONS};
use aeronav_world::Split;
use clap::{Args, Subcommand};
use indicatif::{ProgressBar, ProgressStyle};

type CmdResult = Result<ExitCode, Box<dyn std::error::Error>>;

#[derive(Subcommand)]
pub enum DatasetCommand {
    /// AerialVLA samples: raw backbone features, sta crops, dialogue states, optimal-action labels.
    Aerialvla(AerialVlaArgs),
    /// CityNav samples: teacher trajectories and the synthetic geometric cases.
    Citynav(crate::dataset_citynav_cmd::CityNavDatasetArgs),
}

#[derive(Args)]
pub struct AerialVlaArgs {
    /// The bundle whose frozen graphs compute the features (and, for `--behaviour policy`, whose
    /// navigator flies).
    #[arg(long, default_value = "models/default")]
    bundle: PathBuf,
    #[arg(long, default_value = "train")]
    split: String,
    #[arg(long, default_value_t = 200)]
    episodes: usize,
    #[arg(long, default_value_t = 4)]
    episodes_per_world: usize,
    /// Varies the episodes drawn from the split's worlds.
    #[arg(long, default_value_t = 0)]
    episode_seed: u64,
    /// teacher (optimal actions with noise: V_g) or policy (the bundle's navigator flies: V_o).
    #[arg(long, default_value = "teacher", value_parser = ["teacher", "policy"])]
    behaviour: String,
    #[arg(long, default_value_t = 0.8)]
    ask_probability: f64,
    #[arg(long, default_value_t = 0.2)]
    silent_share: f64,
    #[arg(long, default_value_t = 8.0)]
    noise_m: f64,
    #[arg(long, default_value_t = 0)]
    seed: u64,
    #[arg(long, default_value_t = 12)]
    max_history: usize,
    /// More answers in other phrasings after each answer (extra samples, text encoder only).
    #[arg(long, default_value_t = 3)]
    extra_answers: usize,
    /// Where the .npy arrays and index.json go.
    #[arg(long)]
    out: PathBuf,
}

pub fn run(cmd: &DatasetCommand, ort_lib: Option<&Path>) -> CmdResult {
    match cmd {
        DatasetCommand::Aerialvla(a) => aerialvla(a, ort_lib),
        DatasetCommand::Citynav(a) => crate::dataset_citynav_cmd::run(a, ort_lib),
    }
}

fn aerialvla(a: &AerialVlaArgs, ort_lib: Option<&Path>) -> CmdResult {
    let split = Split::parse(&a.split)?;
    let behaviour = match a.behaviour.as_str() {
        "policy" => Behaviour::Policy,
        _ => Behaviour::Teacher,
    };
    let questions: Vec<String> = TRAINING_QUESTIONS.iter().map(|s| s.to_string()).collect();
    let mut overrides = std::collections::BTreeMap::new();
    // The navigator may ask at every step while the data is collected.
    overrides.insert(
        "decision".to_string(),
        serde_json::json!({"question_budget": 64}),
    );
    let options = NavigatorOptions {
        pipeline: Some(PipelineKind::AerialVla),
        load: LoadOptions {
            ort_library: ort_lib.map(Path::to_path_buf),
            ..LoadOptions::default()
        },
        ask: true,
        plugin_overrides: overrides,
        questions: QuestionSource::Fixed(questions.clone()),
        ..NavigatorOptions::default()
    };
    let navigator = Arc::new(Navigator::open(&a.bundle, options)?);
    let options = DatasetOptions {
        split,
        episodes: a.episodes,
        episodes_per_world: a.episodes_per_world,
        episode_seed: a.episode_seed,
        behaviour,
        ask_probability: a.ask_probability,
        silent_share: a.silent_share,
        noise_m: a.noise_m,
        seed: a.seed,
        questions,
        max_history: a.max_history,
        extra_answers: a.extra_answers,
        max_horizontal_m: 100.0,
        max_vertical_m: 40.0,
    };
    let bar = ProgressBar::new(a.episodes as u64);
    bar.set_style(
        ProgressStyle::with_template("{bar:40} {pos}/{len} episodes {elapsed} (eta {eta})")
            .unwrap_or_else(|_| ProgressStyle::default_bar()),
    );
    let logging = bar.is_hidden();
    let summary = write_dataset(&navigator, &options, &a.out, |done, total| {
        bar.set_position(done as u64);
        // Without a terminal the bar is hidden: a line now and then for logs.
        if logging && (done % 50 == 0 || done == total) {
            eprintln!("dataset: {done}/{total} episodes");
        }
    })?;
    bar.finish_and_clear();
    println!("{}", serde_json::to_string_pretty(&summary)?);
    Ok(ExitCode::SUCCESS)
}
