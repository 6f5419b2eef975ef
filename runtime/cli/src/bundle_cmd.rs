//! `aeronav bundle verify|inspect`.

use std::path::{Path, PathBuf};
use std::process::ExitCode;

use aeronav_core::bundle::{Bundle, LoadOptions, Problem};
use aeronav_core::contract::format_shape;
use aeronav_core::manifest::TensorSpec;
use aeronav_plugin_host::{PluginSearchPath, PluginSpec};
use clap::Subcommand;
use serde_json::json;

#[derive(Subcommand)]
pub enum BundleCommand {
    /// Verify every file's sha256, every role's contract and every graph as ONNX Runtime loads it.
    /// Exits 0 when everything checks; otherwise prints one line per problem on stderr.
    Verify {
        /// The bundle directory (containing manifest.json).
        dir: PathBuf,
    },
    /// Describe a bundle: roles, IO contracts, file sizes, tokenizers and plugins.
    Inspect {
        dir: PathBuf,
        /// Print JSON instead of text.
        #[arg(long)]
        json: bool,
    },
}

pub fn run(
    cmd: &BundleCommand,
    ort_lib: Option<&Path>,
) -> Result<ExitCode, Box<dyn std::error::Error>> {
    match cmd {
        BundleCommand::Verify { dir } => verify(dir, ort_lib),
        BundleCommand::Inspect { dir, json } => inspect(dir, *json),
    }
}

fn verify(dir: &Path, ort_lib: Option<&Path>) -> Result<ExitCode, Box<dyn std::error::Error>> {
    let bundle = match Bundle::open(dir) {
        Ok(b) => b,
        Err(e) => {
            eprintln!("{e}");
            return Ok(ExitCode::FAILURE);
        }
    };
    let options = LoadOptions {
        ort_library: ort_lib.map(Path::to_path_buf),
        ..LoadOptions::default()
    };
    let problems = bundle.verify(&options);
    print_inventory(&bundle, &problems);
    if problems.is_empty() {
        let m = &bundle.manifest;
        let variants: usize = m.variants.values().map(|v| v.len()).sum();
        println!(
            "bundle {}: OK ({} graphs, {} variants, {} tokenizers, {} plugins verified)",
            dir.display(),
            m.graphs.len(),
            variants,
            m.tokenizers.len(),
            m.plugins.len()
        );
        Ok(ExitCode::SUCCESS)
    } else {
        for p in &problems {
            eprintln!("{p}");
        }
        eprintln!("bundle {}: {} problem(s)", dir.display(), problems.len());
        Ok(ExitCode::FAILURE)
    }
}

/// One line per file and plugin the bundle pins or names, with its sha256 and what verification
/// found: so that an operator sees exactly what would be loaded, not only that it checked.
fn print_inventory(bundle: &Bundle, problems: &[Problem]) {
    let failed = |file: &str| problems.iter().any(|p| p.file.as_deref() == Some(file));
    let status = |file: &str| {
        if failed(file) {
            "FAILED (see below)"
        } else if problems.is_empty() {
            "sha256 pinned and matching, loaded and checked"
        } else {
            "not refused (verification stopped at the problems below)"
        }
    };
    let m = &bundle.manifest;
    let graphs = m
        .graphs
        .iter()
        .map(|(r, g)| (r.clone(), g))
        .chain(m.variants.iter().flat_map(|(r, vs)| {
            vs.iter()
                .map(move |(v, g)| (format!("{r} (variant {v})"), g))
        }));
    for (label, g) in graphs {
        println!(
            "graph {label}: {} sha256 {}: {}",
            g.file,
            g.sha256,
            status(&g.file)
        );
        for d in &g.data_files {
            println!(
                "graph {label} data: {} sha256 {}: {}",
                d.file,
                d.sha256,
                status(&d.file)
            );
        }
    }
    for (name, t) in &m.tokenizers {
        println!(
            "tokenizer {name}: {} sha256 {}: {}",
            t.file,
            t.sha256,
            status(&t.file)
        );
    }
    for f in &m.files {
        println!("file {}: sha256 {}: {}", f.file, f.sha256, status(&f.file));
    }
    // Plugins are looked up as the navigator looks them up: the bundle directory, the binary's
    // directory, AERONAV_PLUGIN_PATH, nothing else.
    let search = PluginSearchPath::new(Some(&bundle.dir));
    for (kind, entry) in &m.plugins {
        let opened = PluginSpec::from_manifest_entry(kind, entry)
            .and_then(|spec| search.open(&spec).map(|lib| (lib, spec)));
        match opened {
            Ok((lib, spec)) => {
                let info = lib.info();
                let pin = match &spec.sha256 {
                    Some(_) => "sha256 pinned and matching",
                    None => "sha256 not pinned by the manifest",
                };
                println!(
                    "plugin {kind}: {} {} (ABI {}) from {} sha256 {}: {pin}",
                    info.id,
                    info.version,
                    info.abi_version,
                    info.path.display(),
                    info.sha256
                );
            }
            Err(e) => println!("plugin {kind}: FAILED: {e}"),
        }
    }
}

fn file_size(dir: &Path, file: &str) -> Option<u64> {
    std::fs::metadata(dir.join(file)).ok().map(|m| m.len())
}

fn tensors_json(ts: &[TensorSpec]) -> serde_json::Value {
    ts.iter()
        .map(|t| json!({"name": t.name, "dtype": t.dtype, "shape": t.shape}))
        .collect()
}

fn inspect(dir: &Path, as_json: bool) -> Result<ExitCode, Box<dyn std::error::Error>> {
    let bundle = Bundle::open(dir)?;
    let m = &bundle.manifest;
    let mut graphs = Vec::new();
    let all = m.graphs.iter().map(|(r, g)| (r, None, g)).chain(
        m.variants
            .iter()
            .flat_map(|(r, vs)| vs.iter().map(move |(v, g)| (r, Some(v), g))),
    );
    for (role, variant, g) in all {
        let data: u64 = g
            .data_files
            .iter()
            .filter_map(|d| file_size(dir, &d.file))
            .sum();
        graphs.push(json!({
            "role": role,
            "variant": variant,
            "selected": variant.is_none_or(|v| m.select.get(role) == Some(v)),
            "file": g.file,
            "bytes": file_size(dir, &g.file).map(|b| b + data),
            "optimization_level": g.optimization_level,
            "inputs": tensors_json(&g.inputs),
            "outputs": tensors_json(&g.outputs),
            "preprocess": g.preprocess,
        }));
    }
    if as_json {
        let out = json!({
            "bundle": dir,
            "name": m.name,
            "schema_version": m.schema_version,
            "description": m.description,
            "graphs": graphs,
            "tokenizers": m.tokenizers.iter().map(|(k, t)| json!({"name": k, "file": t.file, "bytes": file_size(dir, &t.file)})).collect::<Vec<_>>(),
            "plugins": m.plugins,
            "pipelines": m.pipelines.keys().collect::<Vec<_>>(),
        });
        println!("{}", serde_json::to_string_pretty(&out)?);
        return Ok(ExitCode::SUCCESS);
    }
    println!(
        "bundle {} — {} (schema {})",
        dir.display(),
        m.name,
        m.schema_version
    );
    if !m.description.is_empty() {
        println!("  {}", m.description);
    }
    let all = m
        .graphs
        .iter()
        .map(|(r, g)| (r.clone(), g))
        .chain(m.variants.iter().flat_map(|(r, vs)| {
            vs.iter()
                .map(move |(v, g)| (format!("{r} [variant {v}]"), g))
        }));
    for (label, g) in all {
        let bytes = file_size(dir, &g.file).unwrap_or(0)
            + g.data_files
                .iter()
                .filter_map(|d| file_size(dir, &d.file))
                .sum::<u64>();
        println!("\n  {label}: {} ({:.1} MB)", g.file, bytes as f64 / 1e6);
        for (side, ts) in [("in ", &g.inputs), ("out", &g.outputs)] {
            for t in ts.iter().take(8) {
                println!(
                    "    {side} {:<28} {:<8} {}",
                    t.name,
                    t.dtype.to_string(),
                    format_shape(&t.shape)
                );
            }
            if ts.len() > 8 {
                println!("    {side} … and {} more", ts.len() - 8);
            }
        }
    }
    if !m.tokenizers.is_empty() {
        println!("\n  tokenizers:");
        for (k, t) in &m.tokenizers {
            println!("    {k}: {}", t.file);
        }
    }
    if !m.plugins.is_empty() {
        println!("\n  plugins:");
        for (kind, p) in &m.plugins {
            println!(
                "    {kind}: {}",
                p.get("id").and_then(|v| v.as_str()).unwrap_or("?")
            );
        }
    }
    Ok(ExitCode::SUCCESS)
}
