//! `aeronav run` (one episode in the built-in world) and `aeronav eval` (a split, sharded, merged).

use std::collections::BTreeMap;
use std::io::Write;
use std::path::{Path, PathBuf};
use std::process::ExitCode;
use std::sync::Arc;

use aeronav_core::bundle::LoadOptions;
use aeronav_core::navigator::{
    Action, Decision, Navigator, NavigatorOptions, PipelineKind, QuestionSource,
};
use aeronav_sim::baselines::{run_baseline_episode, Baseline};
use aeronav_sim::eval::{
    evaluate_agent, merge, report_json, tables, Agent, EvalOptions, EvalReport, PILOT_QUESTIONS,
};
use aeronav_sim::{draw, run_episode, CommanderChoice, Scores, StepLog};
use aeronav_world::{generate_split, HumanCommander, Split, SplitOptions, World};
use clap::{Args, Subcommand};

type CmdResult = Result<ExitCode, Box<dyn std::error::Error>>;

#[derive(Args)]
pub struct NavigatorArgs {
    /// The bundle directory.
    #[arg(long, default_value = "models/default")]
    bundle: PathBuf,
    /// aerialvla or citynav (default: the bundle's first pipeline).
    #[arg(long, value_parser = ["aerialvla", "citynav"])]
    pipeline: Option<String>,
    /// Use this vision variant (e.g. dinov2_vits14) instead of the manifest's choice.
    #[arg(long)]
    vision_variant: Option<String>,
    /// Ask the questions with this decoder variant instead of the manifest's choice (e.g. base,
    /// the bundle's graphs.decoder: fp32 in the default bundle).
    #[arg(long)]
    decoder_variant: Option<String>,
    /// Replace one field of a plugin's manifest configuration: KIND.FIELD=JSON, repeatable (e.g.
    /// history_cropper.radii=[1], decision.question_budget=15,
    /// action_grouping.history_mode='"sliding"').
    #[arg(long = "plugin-config", value_name = "KIND.FIELD=JSON")]
    plugin_config: Vec<String>,
    /// Who writes the questions: the bundle's decoder, or a fixed list of generic pilot questions.
    #[arg(long, default_value = "decoder", value_parser = ["decoder", "fixed"])]
    questions: String,
    /// Fly a baseline of the aerialvla pipeline instead of the navigator.
    #[arg(long, value_parser = ["straight", "random"])]
    baseline: Option<String>,
    /// Seed of the random baseline.
    #[arg(long, default_value_t = 0)]
    baseline_seed: u64,
}

/// Plugin kinds the manifests configure.
const PLUGIN_KINDS: [&str; 4] = [
    "map_builder",
    "history_cropper",
    "decision",
    "action_grouping",
];

/// `KIND.FIELD=JSON` arguments merged into one configuration object per kind.
fn plugin_overrides(
    args: &[String],
) -> Result<BTreeMap<String, serde_json::Value>, Box<dyn std::error::Error>> {
    let mut out: BTreeMap<String, serde_json::Value> = BTreeMap::new();
    for arg in args {
        let bad = |why: String| format!("--plugin-config {arg}: {why}");
        let (key, json) = arg.split_once('=').ok_or_else(|| {
            bad("expected KIND.FIELD=JSON, e.g. history_cropper.radii=[1], found no `=`".into())
        })?;
        let (kind, field) = key.split_once('.').ok_or_else(|| {
            bad(format!(
                "expected KIND.FIELD before `=`, found `{key}` without a `.`"
            ))
        })?;
        if !PLUGIN_KINDS.contains(&kind) {
            return Err(bad(format!(
                "expected a plugin kind ({}), found `{kind}`",
                PLUGIN_KINDS.join(", ")
            ))
            .into());
        }
        if field.is_empty() {
            return Err(bad("expected a field name after the kind, found none".into()).into());
        }
        let value: serde_json::Value = serde_json::from_str(json).map_err(|e| {
            bad(format!(
                "expected a JSON value after `=`, found `{json}` ({e}); a string needs JSON quotes, e.g. KIND.FIELD='\"text\"'"
            ))
        })?;
        let entry = out
            .entry(kind.to_string())
            .or_insert_with(|| serde_json::Value::Object(Default::default()));
        if let Some(obj) = entry.as_object_mut() {
            obj.insert(field.to_string(), value);
        }
    }
    Ok(out)
}

impl NavigatorArgs {
    fn baseline(&self) -> Option<Baseline> {
        self.baseline
            .as_deref()
            .and_then(|b| Baseline::parse(b, self.baseline_seed))
    }

    /// Refuses switches that mean nothing for a baseline, so no table row is mislabelled.
    fn check_baseline(&self) -> Result<(), Box<dyn std::error::Error>> {
        if let Some(b) = &self.baseline {
            if self.pipeline.as_deref().is_some_and(|p| p != "aerialvla") {
                return Err(format!(
                    "--baseline {b}: the baselines fly the aerialvla pipeline, not --pipeline {}",
                    self.pipeline.as_deref().unwrap_or("")
                )
                .into());
            }
            if !self.plugin_config.is_empty()
                || self.vision_variant.is_some()
                || self.decoder_variant.is_some()
                || self.questions != "decoder"
            {
                return Err(format!("--baseline {b}: runs no navigator, so --plugin-config, --vision-variant, --decoder-variant and --questions do not apply").into());
            }
        }
        Ok(())
    }

    /// What the report records about the agent.
    fn settings(&self) -> BTreeMap<String, String> {
        let mut s = BTreeMap::new();
        if let Some(b) = &self.baseline {
            s.insert("baseline".into(), b.clone());
            if b == "random" {
                s.insert("baseline_seed".into(), self.baseline_seed.to_string());
            }
            return s;
        }
        s.insert("bundle".into(), self.bundle.display().to_string());
        s.insert("questions".into(), self.questions.clone());
        if let Some(p) = &self.pipeline {
            s.insert("pipeline".into(), p.clone());
        }
        if let Some(v) = &self.vision_variant {
            s.insert("vision_variant".into(), v.clone());
        }
        if let Some(v) = &self.decoder_variant {
            s.insert("decoder_variant".into(), v.clone());
        }
        for (i, c) in self.plugin_config.iter().enumerate() {
            s.insert(format!("plugin_config.{i}"), c.clone());
        }
        s
    }

    fn open(
        &self,
        ort_lib: Option<&Path>,
        ask: bool,
    ) -> Result<Arc<Navigator>, Box<dyn std::error::Error>> {
        let mut load = LoadOptions {
            ort_library: ort_lib.map(Path::to_path_buf),
            ..LoadOptions::default()
        };
        if let Some(v) = &self.vision_variant {
            load.variants.insert("vision".into(), v.clone());
        }
        if let Some(v) = &self.decoder_variant {
            load.variants.insert("decoder".into(), v.clone());
        }
        let plugin_overrides = plugin_overrides(&self.plugin_config)?;
        let options = NavigatorOptions {
            pipeline: self.pipeline.as_deref().and_then(PipelineKind::parse),
            load,
            ask,
            plugin_overrides: plugin_overrides.clone(),
            questions: match self.questions.as_str() {
                "fixed" => {
                    QuestionSource::Fixed(PILOT_QUESTIONS.iter().map(|q| q.to_string()).collect())
                }
                _ => QuestionSource::Decoder,
            },
            ..NavigatorOptions::default()
        };
        let navigator = Navigator::open(&self.bundle, options)?;
        // An override for a plugin this pipeline does not use would silently change nothing.
        for kind in plugin_overrides.keys() {
            if navigator.plugins().spec(kind).is_none() {
                return Err(format!(
                    "--plugin-config {kind}.…: the {} pipeline has no {kind} plugin",
                    navigator.pipeline()
                )
                .into());
            }
        }
        Ok(Arc::new(navigator))
    }
}

#[derive(Args)]
pub struct RunArgs {
    #[command(flatten)]
    nav: NavigatorArgs,
    /// World seed (any seed of a split: train/val-seen 100–199, val-unseen 1000–1049, test-unseen 2000–2049).
    #[arg(long, default_value_t = 2000)]
    world_seed: u64,
    /// Episode id (e.g. test-unseen-w2000-00003) or its index within the world (default 0).
    #[arg(long)]
    episode: Option<String>,
    #[arg(long, default_value = "oracle", value_parser = ["oracle", "human", "none"])]
    commander: String,
    /// Where trajectory.png and episode.json are written.
    #[arg(long, default_value = "out")]
    out: PathBuf,
}

fn split_of(seed: u64) -> Option<Split> {
    [Split::TestUnseen, Split::ValUnseen, Split::Train]
        .into_iter()
        .find(|s| s.world_seeds().contains(&seed))
}

fn describe(d: &Decision) -> String {
    let est = match (d.progress, d.stop_probability) {
        (Some(p), Some(s)) => format!("  progress {p:.2}  stop {s:.2}"),
        _ => String::new(),
    };
    let timing: Vec<String> = d
        .timings
        .stages
        .iter()
        .map(|(s, t)| format!("{s} {t:.1}"))
        .collect();
    let timing = if d.ran_model {
        format!(
            "  [{} | total {:.1} ms]",
            timing.join(", "),
            d.timings.total_ms
        )
    } else {
        String::new()
    };
    let token = d
        .token
        .as_ref()
        .map(|t| format!(" {t}"))
        .unwrap_or_default();
    match &d.action {
        Action::Move { target } => format!(
            "MOVE{token} → ({:.1}, {:.1}, z {:.1}, yaw {:.0}°){est}{timing}",
            target.x, target.y, target.z, target.yaw_deg
        ),
        Action::Ask { question } => format!("ASK  \"{question}\"{est}{timing}"),
        Action::Stop { reason } => format!("STOP ({reason}){token}{est}{timing}"),
    }
}

fn print_step(log: &StepLog) {
    println!("step {:>3}  {}", log.step, describe(&log.decision));
    if let Some(a) = &log.answer {
        println!("          commander: \"{a}\"");
    }
    if let Some(r) = &log.rejected {
        println!("          the world refused the move: {r}");
    }
}

pub fn run(args: &RunArgs, ort_lib: Option<&Path>) -> CmdResult {
    let split = split_of(args.world_seed).ok_or_else(|| {
        format!(
            "--world-seed {}: expected a seed of a split (100–199, 1000–1049, 2000–2049)",
            args.world_seed
        )
    })?;
    let opts = SplitOptions::default();
    let worlds_before = args.world_seed - split.world_seeds().start;
    let episodes = generate_split(
        split,
        (worlds_before as usize + 1) * opts.episodes_per_world,
        &opts,
    )?;
    let in_world: Vec<_> = episodes
        .iter()
        .filter(|e| e.world_seed() == Some(args.world_seed))
        .collect();
    let episode = match &args.episode {
        None => in_world.first().copied(),
        Some(key) => in_world.iter().copied().find(|e| &e.id == key).or_else(|| {
            key.parse::<usize>()
                .ok()
                .and_then(|i| in_world.get(i).copied())
        }),
    }
    .ok_or_else(|| {
        format!(
            "--episode {:?}: no such episode in world {}; its episodes are {}",
            args.episode,
            args.world_seed,
            in_world
                .iter()
                .map(|e| e.id.as_str())
                .collect::<Vec<_>>()
                .join(", ")
        )
    })?;
    args.nav.check_baseline()?;
    let navigator = match args.nav.baseline() {
        Some(_) => None,
        None => Some(args.nav.open(ort_lib, args.commander != "none")?),
    };
    let agent = match (&navigator, args.nav.baseline()) {
        (Some(n), _) => format!(
            "bundle {} | pipeline {}",
            args.nav.bundle.display(),
            n.pipeline()
        ),
        (None, Some(b)) => format!("baseline {} | pipeline aerialvla", b.name()),
        (None, None) => unreachable!("a navigator or a baseline"),
    };
    println!(
        "aeronav {} | {agent} | episode {} ({}, {:.0} m to the goal)",
        env!("CARGO_PKG_VERSION"),
        episode.id,
        episode.difficulty.map(|d| d.name()).unwrap_or("?"),
        episode.start_goal_distance_m
    );
    println!("instruction: {}", episode.instruction);
    let world = World::generate(args.world_seed, &opts.world_config)?;
    let mut commander = match args.commander.as_str() {
        "oracle" => CommanderChoice::Oracle { seed: 7 },
        "human" => CommanderChoice::Custom(Box::new(HumanCommander::stdio())),
        _ => CommanderChoice::None,
    };
    let result = match (&navigator, args.nav.baseline()) {
        (Some(n), _) => run_episode(n, &world, episode, &mut commander, print_step)?,
        (None, Some(b)) => run_baseline_episode(b, episode, print_step)?,
        (None, None) => unreachable!("a navigator or a baseline"),
    };
    std::fs::create_dir_all(&args.out).map_err(|e| format!("{}: {e}", args.out.display()))?;
    let png = args.out.join("trajectory.png");
    draw::trajectory_png(&world, episode, &result, &png)?;
    let json_path = args.out.join("episode.json");
    std::fs::write(&json_path, serde_json::to_string_pretty(&result)?)
        .map_err(|e| format!("{}: {e}", json_path.display()))?;
    match &result.scores {
        Scores::Avdn(s) => println!(
            "result ({}): success {}  oracle success {}  SPL {:.3}  GP {:.1} m  final IoU {:.3}  {} steps, {} questions",
            result.ended, s.success, s.oracle_success, s.spl, s.gp, s.final_iou, result.path.len() - 1, result.questions
        ),
        Scores::CityNav { vlnce, mgp } => println!(
            "result ({}): NE {:.1} m (3D), {:.1} m (2D)  success {} / {}  oracle success {}  Anderson SPL {:.3}  {} steps",
            result.ended, vlnce.ne, mgp.ne, vlnce.success, mgp.success, vlnce.oracle_success, vlnce.spl, result.path.len() - 1
        ),
    }
    println!("wrote {} and {}", png.display(), json_path.display());
    Ok(ExitCode::SUCCESS)
}

#[derive(Args)]
#[command(args_conflicts_with_subcommands = true)]
pub struct EvalArgs {
    #[command(subcommand)]
    merge: Option<EvalCommand>,
    #[command(flatten)]
    nav: NavigatorArgs,
    /// train, val-seen, val-unseen or test-unseen.
    #[arg(long)]
    split: Option<String>,
    #[arg(long, default_value_t = 20)]
    episodes: usize,
    #[arg(long, default_value = "oracle", value_parser = ["oracle", "none"])]
    commander: String,
    /// Write the report as JSON: every episode's scores and a `summary` per difficulty bin.
    #[arg(long, value_name = "FILE")]
    json: Option<PathBuf>,
    /// Run shard I of N (episodes whose index ≡ I mod N), e.g. 0/2.
    #[arg(long)]
    shard: Option<String>,
}

#[derive(Subcommand)]
pub enum EvalCommand {
    /// Merge shard reports into the report of one run; prints the tables.
    Merge {
        files: Vec<PathBuf>,
        #[arg(long)]
        json: Option<PathBuf>,
    },
}

fn write_report(
    report: &EvalReport,
    path: &Option<PathBuf>,
) -> Result<(), Box<dyn std::error::Error>> {
    if let Some(p) = path {
        std::fs::write(p, serde_json::to_string_pretty(&report_json(report)?)?)
            .map_err(|e| format!("{}: {e}", p.display()))?;
        eprintln!("wrote {}", p.display());
    }
    Ok(())
}

/// The model column of the tables: the baseline's name, or aeronav.
fn model_label(report: &EvalReport) -> &str {
    match report.settings.get("baseline").map(String::as_str) {
        Some("straight") => "straight (baseline)",
        Some("random") => "random (baseline)",
        _ => "aeronav",
    }
}

pub fn eval(args: &EvalArgs, ort_lib: Option<&Path>) -> CmdResult {
    if let Some(EvalCommand::Merge { files, json }) = &args.merge {
        let mut reports = Vec::new();
        for f in files {
            let text = std::fs::read_to_string(f).map_err(|e| format!("{}: {e}", f.display()))?;
            reports.push(
                serde_json::from_str::<EvalReport>(&text)
                    .map_err(|e| format!("{}: not an eval report: {e}", f.display()))?,
            );
        }
        let merged = merge(reports)?;
        print!("{}", tables(&merged, model_label(&merged)));
        write_report(&merged, json)?;
        return Ok(ExitCode::SUCCESS);
    }
    let split = args
        .split
        .as_deref()
        .ok_or("--split is required (train, val-seen, val-unseen, test-unseen)")?;
    let split = Split::parse(split)?;
    let shard = match &args.shard {
        None => None,
        Some(s) => {
            let parsed = s
                .split_once('/')
                .and_then(|(i, n)| Some((i.parse::<usize>().ok()?, n.parse::<usize>().ok()?)));
            match parsed {
                Some((i, n)) if n > 0 && i < n => Some((i, n)),
                _ => {
                    return Err(
                        format!("--shard {s}: expected I/N with 0 ≤ I < N, e.g. 0/2").into(),
                    )
                }
            }
        }
    };
    args.nav.check_baseline()?;
    let baseline = args.nav.baseline();
    let navigator = match baseline {
        Some(_) => None,
        None => Some(args.nav.open(ort_lib, args.commander == "oracle")?),
    };
    let bar = indicatif::ProgressBar::new(0);
    bar.set_style(
        indicatif::ProgressStyle::with_template(
            "{bar:40} {pos}/{len} episodes ({elapsed}, eta {eta})",
        )
        .unwrap_or_else(|_| indicatif::ProgressStyle::default_bar()),
    );
    let opts = EvalOptions {
        split,
        episodes: args.episodes,
        shard,
        oracle_seed: (args.commander == "oracle").then_some(7),
        settings: args.nav.settings(),
    };
    let agent = match (&navigator, baseline) {
        (Some(n), _) => Agent::Navigator(n),
        (None, Some(b)) => Agent::Baseline(b),
        (None, None) => unreachable!("a navigator or a baseline"),
    };
    let report = evaluate_agent(agent, &opts, |done, total| {
        bar.set_length(total as u64);
        bar.set_position(done as u64);
    })?;
    bar.finish_and_clear();
    print!("{}", tables(&report, model_label(&report)));
    std::io::stdout().flush().ok();
    write_report(&report, &args.json)?;
    Ok(ExitCode::SUCCESS)
}
