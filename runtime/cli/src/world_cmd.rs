//! `aeronav metrics`, `aeronav world render` and `aeronav world episodes`:
//! thin front ends over `aeronav-world`.

use std::path::PathBuf;

use aeronav_world::episode::{generate_split, save_episodes, Split, SplitOptions};
use aeronav_world::metrics_io::{evaluate_file, table_jsonl, Convention};
use aeronav_world::{World, WorldConfig};

/// `aeronav metrics --convention avdn|citynav-vlnce|citynav-mgp FILE [--per-episode]`
#[derive(Debug, Clone, clap::Args)]
pub struct MetricsArgs {
    /// Metric convention: avdn, citynav-vlnce or citynav-mgp.
    #[arg(long, value_parser = ["avdn", "citynav-vlnce", "citynav-mgp"])]
    pub convention: String,
    /// Trajectories, one JSON object per line (format in runtime/world/README.md).
    pub file: PathBuf,
    /// Also list every episode's scores.
    #[arg(long)]
    pub per_episode: bool,
    /// Print the papers' markdown tables (per split and difficulty) instead of JSON.
    #[arg(long, conflicts_with = "per_episode")]
    pub table: bool,
    /// Model name for the table's row.
    #[arg(long, default_value = "aeronav", requires = "table")]
    pub model: String,
}

/// Prints one JSON object with the averaged metrics on stdout (or, with
/// `--table`, the markdown tables).
pub fn metrics(args: &MetricsArgs) -> Result<(), Box<dyn std::error::Error>> {
    let convention: Convention = args.convention.parse()?;
    if args.table {
        let text = std::fs::read_to_string(&args.file)
            .map_err(|e| format!("{}: {e}", args.file.display()))?;
        let table = table_jsonl(&text, convention, &args.model)
            .map_err(|e| format!("{}: {e}", args.file.display()))?;
        print!("{table}");
        return Ok(());
    }
    let report = evaluate_file(&args.file, convention, args.per_episode)?;
    println!("{report}");
    Ok(())
}

/// `aeronav world ...`
#[derive(Debug, Clone, clap::Args)]
pub struct WorldArgs {
    #[command(subcommand)]
    pub command: WorldCommand,
}

#[derive(Debug, Clone, clap::Subcommand)]
pub enum WorldCommand {
    /// Render a world's orthophoto to PNG.
    Render(RenderArgs),
    /// Generate the episodes of a split as JSON.
    Episodes(EpisodesArgs),
}

/// Runs `aeronav world <render|episodes>`.
pub fn world(args: &WorldArgs) -> Result<(), Box<dyn std::error::Error>> {
    match &args.command {
        WorldCommand::Render(a) => render(a),
        WorldCommand::Episodes(a) => episodes(a),
    }
}

/// `aeronav world render --seed N --out FILE.png [--scale F] [--landmarks]`
#[derive(Debug, Clone, clap::Args)]
pub struct RenderArgs {
    /// World seed.
    #[arg(long)]
    pub seed: u64,
    /// Output PNG.
    #[arg(long)]
    pub out: PathBuf,
    /// Output scale in (0, 1]: 1 keeps the native 0.5 m/px, 0.25 gives 2 m/px.
    #[arg(long, default_value_t = 1.0)]
    pub scale: f64,
    /// Outline the named landmarks.
    #[arg(long)]
    pub landmarks: bool,
    /// World side in metres (square world).
    #[arg(long, default_value_t = 1024.0)]
    pub size_m: f64,
}

pub fn render(args: &RenderArgs) -> Result<(), Box<dyn std::error::Error>> {
    let config = WorldConfig {
        width_m: args.size_m,
        height_m: args.size_m,
        ..WorldConfig::default()
    };
    let world = World::generate(args.seed, &config)?;
    let img = world.overview(args.scale, args.landmarks)?;
    img.save_png(&args.out)?;
    eprintln!(
        "world {}: {} landmarks, {} objects; wrote {}×{} px to {}",
        args.seed,
        world.layout.landmarks.len(),
        world.layout.objects.len(),
        img.width,
        img.height,
        args.out.display()
    );
    Ok(())
}

/// `aeronav world episodes --split NAME [--count N] [--seed S] --out FILE.json`
#[derive(Debug, Clone, clap::Args)]
pub struct EpisodesArgs {
    /// train, val-seen, val-unseen or test-unseen.
    #[arg(long)]
    pub split: String,
    /// Number of episodes.
    #[arg(long, default_value_t = 100)]
    pub count: usize,
    /// Varies the episodes without changing the split's worlds.
    #[arg(long, default_value_t = 0)]
    pub seed: u64,
    /// Episodes drawn from each world.
    #[arg(long, default_value_t = 20)]
    pub per_world: usize,
    /// Output JSON file.
    #[arg(long)]
    pub out: PathBuf,
}

pub fn episodes(args: &EpisodesArgs) -> Result<(), Box<dyn std::error::Error>> {
    let split = Split::parse(&args.split)?;
    let opts = SplitOptions {
        seed: args.seed,
        episodes_per_world: args.per_world,
        ..SplitOptions::default()
    };
    let eps = generate_split(split, args.count, &opts)?;
    save_episodes(&args.out, &eps)?;
    eprintln!(
        "wrote {} {} episodes to {}",
        eps.len(),
        split.name(),
        args.out.display()
    );
    Ok(())
}
