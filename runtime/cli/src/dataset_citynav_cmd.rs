//! `aeronav dataset citynav`: writes CityNav policy training data (teacher decisions and the
//! synthetic geometric cases) with the bundle's own vision and text sessions.

use std::path::{Path, PathBuf};
use std::process::ExitCode;

use aeronav_sim::dataset_citynav::{write_dataset, CityNavDatasetOptions, TOKENS};
use aeronav_world::Split;

#[derive(clap::Args, Debug, Clone)]
pub struct CityNavDatasetArgs {
    /// The bundle whose vision and text encoder compute the features.
    #[arg(long, default_value = "models/default")]
    pub bundle: PathBuf,
    /// Output directory (npy files + index.json).
    #[arg(long)]
    pub out: PathBuf,
    /// Split the episodes and worlds come from (train for training data; val-unseen or
    /// test-unseen for a held-out evaluation set).
    #[arg(long, default_value = "train")]
    pub split: String,
    /// Episodes whose teacher trajectories become samples.
    #[arg(long, default_value_t = 200)]
    pub teacher_episodes: usize,
    /// Episodes the synthetic cases are drawn around (at least --teacher-episodes are generated).
    #[arg(long, default_value_t = 0)]
    pub episodes: usize,
    /// Synthetic samples (cases C1, C2, C4, C5, C6).
    #[arg(long, default_value_t = 3000)]
    pub synthetic: usize,
    /// Share of the synthetic samples that are STOP (C6).
    #[arg(long, default_value_t = 0.3)]
    pub stop_share: f64,
    /// Seed of the synthetic draws.
    #[arg(long, default_value_t = 0)]
    pub seed: u64,
    /// Varies the split's episode stream without changing its worlds.
    #[arg(long, default_value_t = 0)]
    pub split_seed: u64,
    /// Episodes drawn from each world before moving to the next (fewer: more worlds).
    #[arg(long, default_value_t = 2)]
    pub episodes_per_world: usize,
    /// Images per vision batch.
    #[arg(long, default_value_t = 16)]
    pub batch: usize,
    /// Also save the first N samples' landmark map and view as PNG under OUT/images.
    #[arg(long, default_value_t = 0)]
    pub save_images: usize,
}

pub fn run(
    args: &CityNavDatasetArgs,
    ort_lib: Option<&Path>,
) -> Result<ExitCode, Box<dyn std::error::Error>> {
    let split = Split::parse(&args.split).map_err(|e| format!("--split: {e}"))?;
    let opts = CityNavDatasetOptions {
        bundle: args.bundle.clone(),
        ort_library: ort_lib.map(Path::to_path_buf),
        out: args.out.clone(),
        split,
        episodes: args.episodes,
        teacher_episodes: args.teacher_episodes,
        synthetic: args.synthetic,
        stop_share: args.stop_share,
        seed: args.seed,
        split_seed: args.split_seed,
        batch: args.batch,
        episodes_per_world: args.episodes_per_world,
        save_images: args.save_images,
    };
    let start = std::time::Instant::now();
    let summary = write_dataset(&opts, |m| eprintln!("{m}"))?;
    println!(
        "{} samples in {:.0} s → {}",
        summary.samples,
        start.elapsed().as_secs_f64(),
        summary.index.display()
    );
    for (case, n) in &summary.by_case {
        let name = if *case == 0 {
            "teacher".to_string()
        } else {
            format!("C{case}")
        };
        println!("  {name:<8} {n}");
    }
    for (label, n) in &summary.by_label {
        println!("  {:<12} {n}", TOKENS[*label as usize]);
    }
    Ok(ExitCode::SUCCESS)
}
