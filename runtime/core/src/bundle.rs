//! Opening, verifying and loading a model bundle.
//!
//! Verification runs in a fixed order so that nothing unverified is ever handed to ONNX Runtime or
//! the tokenizer library: parse the manifest, check every role against its contract, hash every file,
//! and only then open sessions and compare each real graph with its declared contract. Every problem
//! found is collected, so `aeronav bundle verify` can list them all at once.

use std::collections::{BTreeMap, BTreeSet};
use std::io::Read;
use std::path::{Path, PathBuf};
use std::sync::{Arc, Mutex};

use ort::session::builder::GraphOptimizationLevel;
use ort::session::Session;
use ort::value::{TensorElementType, ValueType};
use sha2::{Digest, Sha256};
use tokenizers::Tokenizer;

use crate::contract::{self, GraphTensor};
use crate::error::{Error, Result};
use crate::graph_cache::{self, CacheSlot, GraphCache, SourceStamp};
use crate::manifest::{DType, GraphSpec, Manifest, OptimizationLevel, BASE_VARIANT};
use crate::ort_env;

/// Threads ONNX Runtime uses inside one operator unless the manifest or caller says otherwise: the
/// target computer has two cores. Sessions with this count share the process-wide pool.
pub const DEFAULT_INTRA_THREADS: usize = ort_env::SHARED_POOL_THREADS;

#[derive(Debug, Clone, Default)]
pub struct LoadOptions {
    /// ONNX Runtime library to load; see [`ort_env`] for the search order when `None`.
    pub ort_library: Option<PathBuf>,
    /// Overrides every graph's intra-op thread count.
    pub intra_threads: Option<usize>,
    /// Role → variant to use instead of the manifest's choice.
    pub variants: BTreeMap<String, String>,
    /// Load only these roles (those of them the bundle has); every role when `None`. Only the
    /// files of the loaded graphs are hashed: `bundle verify` ([`Bundle::verify`]) checks them all.
    pub roles: Option<BTreeSet<String>>,
    /// Where the graphs ONNX Runtime optimised for this machine are kept between processes
    /// ([`crate::graph_cache`]).
    pub graph_cache: GraphCache,
    /// Roles opened as this many single-threaded sessions ("lanes"; 0 counts as 1) instead of one
    /// session on the shared pool, so that a pipeline can run one image per core side by side
    /// ([`LoadedBundle::lanes`]). Each lane is a session of its own: its weights are a copy,
    /// except those mapped from the graph cache's file, whose pages the lanes share.
    pub lanes: BTreeMap<String, usize>,
}

/// The graph roles a pipeline (by its manifest name, `aerialvla` or `citynav`) runs: what a
/// navigator loads. The decoder (the largest graph by far) only when it writes questions.
pub fn pipeline_roles(pipeline: &str, decoder: bool) -> BTreeSet<String> {
    let roles: &[&str] = match pipeline {
        "aerialvla" => &[
            "vision",
            "map_vision",
            "vision_stem",
            "vision_trunk",
            "projector",
            "sta",
            "text_encoder",
            "policy",
            "heads",
        ],
        "citynav" => &["vision", "projector", "text_encoder", "citynav_policy"],
        _ => &[],
    };
    let mut out: BTreeSet<String> = roles.iter().map(|r| r.to_string()).collect();
    if decoder && pipeline == "aerialvla" {
        out.insert("decoder".into());
    }
    out
}

/// One problem found in a bundle. `Display` gives the one-line form `bundle verify` prints.
#[derive(Debug, Clone, PartialEq)]
pub struct Problem {
    pub bundle: PathBuf,
    pub role: Option<String>,
    pub file: Option<String>,
    pub message: String,
}

impl std::fmt::Display for Problem {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(f, "bundle {}", self.bundle.display())?;
        if let Some(role) = &self.role {
            write!(f, ": role {role}")?;
        }
        if let Some(file) = &self.file {
            write!(f, ": file {file}")?;
        }
        write!(f, ": {}", self.message)
    }
}

/// A bundle whose manifest has been parsed; nothing else is trusted yet.
#[derive(Debug, Clone)]
pub struct Bundle {
    pub dir: PathBuf,
    pub manifest: Manifest,
}

/// A graph's place in the bundle after variant selection.
#[derive(Debug, Clone)]
pub struct GraphChoice {
    pub role: String,
    pub variant: Option<String>,
    pub spec: GraphSpec,
}

/// A graph with its open ONNX Runtime session.
pub struct LoadedGraph {
    pub role: String,
    pub variant: Option<String>,
    pub spec: GraphSpec,
    pub path: PathBuf,
    /// The optimised copy of the graph the session was opened from, when the graph cache had one.
    pub cached: Option<PathBuf>,
    /// `Session::run` needs exclusive access; navigators on several threads share the session.
    pub session: Mutex<Session>,
}

/// A verified bundle with one session per graph.
pub struct LoadedBundle {
    pub bundle: Bundle,
    pub graphs: BTreeMap<String, Arc<LoadedGraph>>,
    /// Per role opened in lanes ([`LoadOptions::lanes`]), its sessions after the one in `graphs`.
    extra_lanes: BTreeMap<String, Vec<Arc<LoadedGraph>>>,
    /// Tokenizers parsed during the load, once verified (see [`Bundle::load`]), until the
    /// encoder or generator that needs one takes it.
    parsed_tokenizers: Mutex<BTreeMap<String, Tokenizer>>,
}

/// The tokenizers of `manifest.tokenizers` a load parses, by the role that uses them.
const TOKENIZER_ROLES: [(&str, &str); 2] = [("text", "text_encoder"), ("decoder", "decoder")];

impl std::fmt::Debug for LoadedBundle {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.debug_struct("LoadedBundle")
            .field("dir", &self.bundle.dir)
            .field("roles", &self.graphs.keys().collect::<Vec<_>>())
            .finish()
    }
}

impl Bundle {
    pub fn open(dir: impl AsRef<Path>) -> Result<Bundle> {
        let dir = dir.as_ref().to_path_buf();
        if !dir.is_dir() {
            return Err(Error::Manifest {
                bundle: dir,
                message:
                    "expected a bundle directory containing manifest.json, found no such directory"
                        .into(),
            });
        }
        let manifest = Manifest::read(&dir)?;
        Ok(Bundle { dir, manifest })
    }

    fn problem(
        &self,
        role: Option<&str>,
        file: Option<&str>,
        message: impl Into<String>,
    ) -> Problem {
        Problem {
            bundle: self.dir.clone(),
            role: role.map(str::to_string),
            file: file.map(str::to_string),
            message: message.into(),
        }
    }

    /// The graphs that will be loaded, one per role, after `select` and the caller's overrides.
    pub fn graph_choices(
        &self,
        overrides: &BTreeMap<String, String>,
    ) -> (Vec<GraphChoice>, Vec<Problem>) {
        let mut problems = Vec::new();
        let mut choices = Vec::new();
        let m = &self.manifest;
        for (role, variant) in m.select.iter().chain(overrides.iter()) {
            let exists = if variant == BASE_VARIANT {
                m.graphs.contains_key(role)
            } else {
                m.variants
                    .get(role)
                    .is_some_and(|v| v.contains_key(variant))
            };
            if !exists {
                problems.push(self.problem(
                    Some(role),
                    None,
                    format!(
                        "variant `{variant}` selected, but the manifest offers [{}] \
                         (`{BASE_VARIANT}` is `graphs.{role}`, the others `variants.{role}`)",
                        m.graphs
                            .contains_key(role)
                            .then(|| BASE_VARIANT.to_string())
                            .into_iter()
                            .chain(m.variants.get(role).into_iter().flat_map(|v| v.keys().cloned()))
                            .collect::<Vec<_>>()
                            .join(", ")
                    ),
                ));
            }
        }
        let mut roles: Vec<&String> = m.graphs.keys().collect();
        for role in m.variants.keys() {
            if !roles.contains(&role) {
                roles.push(role);
            }
        }
        for role in roles {
            if let Some((variant, spec)) = m.graph_for(role, overrides) {
                choices.push(GraphChoice {
                    role: role.clone(),
                    variant: variant.map(str::to_string),
                    spec: spec.clone(),
                });
            }
        }
        (choices, problems)
    }

    /// Every graph spec in the manifest, variants included, so that verification covers files that
    /// are not selected right now.
    fn all_graph_specs(&self) -> Vec<(String, Option<String>, &GraphSpec)> {
        let mut out: Vec<_> = self
            .manifest
            .graphs
            .iter()
            .map(|(r, g)| (r.clone(), None, g))
            .collect();
        for (role, vs) in &self.manifest.variants {
            for (name, g) in vs {
                out.push((role.clone(), Some(name.clone()), g));
            }
        }
        out
    }

    /// Resolves a file named by the manifest, refusing paths that leave the bundle directory.
    pub fn file_path(&self, file: &str) -> std::result::Result<PathBuf, String> {
        let p = Path::new(file);
        if p.is_absolute()
            || p.components()
                .any(|c| matches!(c, std::path::Component::ParentDir))
        {
            return Err(format!(
                "expected a path inside the bundle directory, found `{file}`"
            ));
        }
        Ok(self.dir.join(p))
    }

    /// Checks the manifest against the role contracts and every pinned file against its sha256,
    /// without loading anything.
    pub fn verify_files(&self) -> Vec<Problem> {
        let mut problems = self.check_manifest();
        for (role, variant, spec) in self.all_graph_specs() {
            self.check_graph_files(&role, variant.as_deref(), spec, &mut problems);
        }
        for (name, tok) in &self.manifest.tokenizers {
            let label = format!("tokenizer {name}");
            if self.check_pinned(None, &tok.file, &tok.sha256, &mut problems) {
                if let Ok(path) = self.file_path(&tok.file) {
                    if let Err(e) = tokenizers::Tokenizer::from_file(&path) {
                        problems.push(self.problem(
                            None,
                            Some(&tok.file),
                            format!("{label}: expected a tokenizer.json the tokenizers library can read: {e}"),
                        ));
                    }
                }
            }
        }
        for f in &self.manifest.files {
            self.check_pinned(None, &f.file, &f.sha256, &mut problems);
        }
        problems
    }

    /// What [`Bundle::load`] checks before anything is handed to ONNX Runtime: the whole manifest
    /// against the role contracts, and the sha256 of the files that will be read — the graphs
    /// `options` selects (with their external data), the tokenizers and the manifest's `files`.
    /// Graphs that are not loaded (other variants, roles the caller does not use) are left to
    /// `bundle verify`.
    pub fn verify_for_load(&self, options: &LoadOptions) -> Vec<Problem> {
        let (choices, mut problems) = self.chosen_graphs(options);
        problems.extend(self.verify_choices(&choices));
        problems
    }

    /// The graphs `options` selects (variants, roles) and the problems of the selection.
    fn chosen_graphs(&self, options: &LoadOptions) -> (Vec<GraphChoice>, Vec<Problem>) {
        let (mut choices, problems) = self.graph_choices(&options.variants);
        if let Some(roles) = &options.roles {
            choices.retain(|c| roles.contains(&c.role));
        }
        (choices, problems)
    }

    fn verify_choices(&self, choices: &[GraphChoice]) -> Vec<Problem> {
        let mut problems = self.check_manifest();
        for c in choices {
            self.check_graph_files(&c.role, c.variant.as_deref(), &c.spec, &mut problems);
        }
        self.check_support_files(&mut problems);
        problems
    }

    /// The tokenizers and the manifest's `files`.
    fn check_support_files(&self, problems: &mut Vec<Problem>) {
        for tok in self.manifest.tokenizers.values() {
            self.check_pinned(None, &tok.file, &tok.sha256, problems);
        }
        for f in &self.manifest.files {
            self.check_pinned(None, &f.file, &f.sha256, problems);
        }
    }

    fn check_graph_files(
        &self,
        role: &str,
        variant: Option<&str>,
        spec: &GraphSpec,
        problems: &mut Vec<Problem>,
    ) {
        let label = graph_label(role, variant);
        self.check_pinned(Some(&label), &spec.file, &spec.sha256, problems);
        for data in &spec.data_files {
            self.check_pinned(Some(&label), &data.file, &data.sha256, problems);
        }
    }

    /// The manifest's own consistency, reading no file: the selection, every graph (variants
    /// included) against its role's contract, preprocessing and thread counts.
    fn check_manifest(&self) -> Vec<Problem> {
        let mut problems = Vec::new();
        let (_, mut selection) = self.graph_choices(&BTreeMap::new());
        problems.append(&mut selection);
        for (role, variant, spec) in self.all_graph_specs() {
            let label = graph_label(&role, variant.as_deref());
            match contract::role_contract(&role) {
                None => problems.push(self.problem(
                    Some(&label),
                    Some(&spec.file),
                    format!(
                        "unknown role `{role}`; known roles: {}",
                        contract::known_roles()
                    ),
                )),
                Some(c) => {
                    for v in contract::check_role(c, &spec.inputs, &spec.outputs) {
                        problems.push(self.problem(
                            Some(&label),
                            Some(&spec.file),
                            format!("manifest contract: {v}"),
                        ));
                    }
                }
            }
            if let Some(pp) = &spec.preprocess {
                if pp.width == 0 || pp.height == 0 {
                    problems.push(self.problem(
                        Some(&label),
                        Some(&spec.file),
                        format!("field `preprocess`: expected a width and height of at least 1, found {}×{}", pp.width, pp.height),
                    ));
                }
                if pp.std.iter().any(|s| !(s.is_finite() && *s > 0.0))
                    || pp.mean.iter().any(|m| !m.is_finite())
                {
                    problems.push(self.problem(
                        Some(&label),
                        Some(&spec.file),
                        format!(
                            "field `preprocess`: expected finite means and positive finite standard deviations, found mean {:?}, std {:?}",
                            pp.mean, pp.std
                        ),
                    ));
                }
            }
            if spec.intra_threads == Some(0) {
                problems.push(self.problem(
                    Some(&label),
                    Some(&spec.file),
                    "field `intra_threads`: expected at least 1, found 0",
                ));
            }
        }
        problems
    }

    /// Checks every plugin the manifest names: its entry, the library found on the standard search
    /// path (sha256 pin checked before loading, ABI version, kind, id) and its configuration (by
    /// creating one instance).
    pub fn verify_plugins(&self) -> Vec<Problem> {
        let search = aeronav_plugin_host::PluginSearchPath::new(Some(&self.dir));
        let mut problems = Vec::new();
        for (kind, entry) in &self.manifest.plugins {
            let label = format!("plugin {kind}");
            let result = aeronav_plugin_host::PluginSpec::from_manifest_entry(kind, entry)
                .and_then(|spec| search.open(&spec).map(|lib| (lib, spec)))
                .and_then(|(lib, spec)| lib.instantiate(&spec.config).map(drop));
            if let Err(e) = result {
                problems.push(self.problem(None, None, format!("{label}: {e}")));
            }
        }
        problems
    }

    /// Returns true when the file exists and its hash matches.
    fn check_pinned(
        &self,
        role: Option<&str>,
        file: &str,
        sha256: &str,
        problems: &mut Vec<Problem>,
    ) -> bool {
        let path = match self.file_path(file) {
            Ok(p) => p,
            Err(e) => {
                problems.push(self.problem(role, Some(file), e));
                return false;
            }
        };
        if !is_sha256_hex(sha256) {
            problems.push(self.problem(
                role,
                Some(file),
                format!("sha256: expected 64 lowercase hex digits, found `{sha256}`"),
            ));
            return false;
        }
        match sha256_file(&path) {
            Err(e) => {
                problems.push(self.problem(role, Some(file), format!("cannot read: {e}")));
                false
            }
            Ok(found) if found != sha256 => {
                problems.push(self.problem(
                    role,
                    Some(file),
                    format!("sha256 mismatch: expected {sha256}, found {found}"),
                ));
                false
            }
            Ok(_) => true,
        }
    }

    /// Full verification: files, then each selected and variant graph opened by ONNX Runtime and
    /// compared with its declared contract. Sessions are dropped afterwards.
    pub fn verify(&self, options: &LoadOptions) -> Vec<Problem> {
        let mut problems = self.verify_files();
        if !problems.is_empty() {
            return problems;
        }
        problems.extend(self.verify_plugins());
        let rt = match ort_env::runtime(options.ort_library.as_deref()) {
            Ok(rt) => rt,
            Err(e) => {
                problems.push(self.problem(None, None, e.to_string()));
                return problems;
            }
        };
        for (role, variant, spec) in self.all_graph_specs() {
            let label = match &variant {
                Some(v) => format!("{role} (variant {v})"),
                None => role.clone(),
            };
            if let Err(p) =
                self.open_checked(rt, &label, spec, options, Opening::Source(None, None))
            {
                problems.extend(p);
            }
        }
        problems
    }

    /// The graph's place in the graph cache, when it is cached: a graph in one file that ONNX
    /// Runtime optimises, with a cache directory to keep it in.
    fn cache_slot(
        &self,
        ort_version: Option<&str>,
        spec: &GraphSpec,
        options: &LoadOptions,
    ) -> Option<CacheSlot> {
        let level = spec.optimization_level.unwrap_or(OptimizationLevel::All);
        if !spec.data_files.is_empty()
            || level == OptimizationLevel::Disable
            || !is_sha256_hex(&spec.sha256)
        {
            return None;
        }
        let dir = options.graph_cache.dir()?;
        Some(CacheSlot::new(&dir, &spec.sha256, ort_version?, level))
    }

    /// Opens a session of the graph and checks it against the role's contract. The path returned
    /// is the bundle's file; the flag says whether the session came from the cached graph.
    fn open_checked(
        &self,
        rt: &ort_env::Runtime,
        label: &str,
        spec: &GraphSpec,
        options: &LoadOptions,
        opening: Opening<'_>,
    ) -> std::result::Result<(PathBuf, Session, bool), Vec<Problem>> {
        let path = self
            .file_path(&spec.file)
            .map_err(|e| vec![self.problem(Some(label), Some(&spec.file), e)])?;
        let threads = match options.lanes.contains_key(label) {
            true => 1,
            false => options
                .intra_threads
                .or(spec.intra_threads)
                .unwrap_or(DEFAULT_INTRA_THREADS),
        };
        let cannot_load = |e: Error| {
            vec![self.problem(
                Some(label),
                Some(&spec.file),
                format!("ONNX Runtime cannot load the graph: {e}"),
            )]
        };
        let from_cache = matches!(opening, Opening::Cached(_));
        let plain = || open_session(rt, &path, spec.optimization_level, threads, None);
        let session = match opening {
            // Optimised already: ONNX Runtime only has to read it.
            Opening::Cached(cached) => {
                open_session(rt, cached, Some(OptimizationLevel::Disable), threads, None)
            }
            Opening::Source(Some(slot), stamp) => match slot.scratch() {
                Some(scratch) => {
                    match open_session(rt, &path, spec.optimization_level, threads, Some(&scratch))
                    {
                        Ok(session) => {
                            // Best effort: a cache that cannot be written costs only the time.
                            let _ = slot.commit(&scratch, stamp);
                            Ok(session)
                        }
                        // ONNX Runtime could not write the files: open as without the cache.
                        Err(_) => {
                            scratch.discard();
                            plain()
                        }
                    }
                }
                None => plain(),
            },
            Opening::Source(None, _) => plain(),
        }
        .map_err(cannot_load)?;
        let mut problems = Vec::new();
        let inputs: Vec<GraphTensor> = session
            .inputs()
            .iter()
            .map(|o| graph_tensor(o.name(), o.dtype()))
            .collect();
        let outputs: Vec<GraphTensor> = session
            .outputs()
            .iter()
            .map(|o| graph_tensor(o.name(), o.dtype()))
            .collect();
        for v in contract::check_graph("input", &spec.inputs, &inputs)
            .into_iter()
            .chain(contract::check_graph("output", &spec.outputs, &outputs))
        {
            problems.push(self.problem(Some(label), Some(&spec.file), format!("graph: {v}")));
        }
        if problems.is_empty() {
            Ok((path, session, from_cache))
        } else {
            Err(problems)
        }
    }

    /// Verifies the bundle and opens one session per selected graph.
    ///
    /// The files are hashed on a helper thread, started before ONNX Runtime is loaded and one
    /// graph ahead of the opening: a graph is handed to ONNX Runtime only once its own files have
    /// matched their sha256, so what is loaded is still only ever verified bytes, but hashing
    /// (≈ 1 ms per MB) no longer adds to start-up. A graph the graph cache has
    /// ([`crate::graph_cache`]) is opened from its optimised copy once that copy has matched the
    /// sha256 recorded with it; the bundle's file is then hashed too unless the cache remembers
    /// it unchanged since it was. Any verification problem stops the opening and is reported as
    /// before, with every file's. Once every file has matched, the helper also parses the
    /// tokenizers of the loaded roles (≈ 30 ms for MiniLM's), which the encoders then take instead
    /// of parsing them again.
    pub fn load(self, options: &LoadOptions) -> Result<LoadedBundle> {
        let (choices, mut selection) = self.chosen_graphs(options);
        let mut problems = self.check_manifest();
        if !problems.is_empty() || !selection.is_empty() {
            problems = self.verify_choices(&choices);
            problems.append(&mut selection);
            return Err(self.invalid(problems));
        }
        // Known before ONNX Runtime is loaded, so that hashing starts at once.
        let ort_version = ort_env::library_version_for(options.ort_library.as_deref());
        let slots: Vec<Option<CacheSlot>> = choices
            .iter()
            .map(|c| self.cache_slot(ort_version.as_deref(), &c.spec, options))
            .collect();
        let (this, list, slots) = (&self, &choices, &slots);
        let (runtime, graphs, verified, opened, parsed) = std::thread::scope(|scope| {
            // The tokenizers parse on a thread of their own from the start, instead of waiting on
            // the hasher's thread for every graph's hashing to end.
            let parser = scope.spawn(move || {
                let mut parsed = BTreeMap::new();
                for (key, role) in TOKENIZER_ROLES {
                    let Some(spec) = this.manifest.tokenizers.get(key) else {
                        continue;
                    };
                    if !list.iter().any(|c| c.role == role) {
                        continue;
                    }
                    // A file that does not parse is left to the encoder, which reports it.
                    if let Ok(t) = this
                        .file_path(&spec.file)
                        .map_err(drop)
                        .and_then(|p| Tokenizer::from_file(p).map_err(drop))
                    {
                        parsed.insert(key.to_string(), t);
                    }
                }
                parsed
            });
            // Per graph, in order: what may be opened (the problems are in the join).
            let (tx, rx) = std::sync::mpsc::channel::<Verified>();
            let hasher = scope.spawn(move || {
                let mut all = Vec::new();
                for (c, slot) in list.iter().zip(slots) {
                    // Stamped before it is read: a change while it is hashed makes a new stamp.
                    let stamp = slot
                        .as_ref()
                        .and_then(|_| this.file_path(&c.spec.file).ok())
                        .and_then(|p| SourceStamp::of(&p));
                    let hit = slot.as_ref().and_then(|s| s.lookup(stamp.as_ref()));
                    if let Some(h) = hit.as_ref().filter(|h| h.source_unchanged) {
                        let _ = tx.send(Verified::Cached(h.graph.clone()));
                        continue;
                    }
                    // Otherwise the bundle's file is hashed, cache or not, so a file that no
                    // longer matches its pin is reported as it would be without the cache.
                    let mut p = Vec::new();
                    this.check_graph_files(&c.role, c.variant.as_deref(), &c.spec, &mut p);
                    let verified = match (p.is_empty(), hit) {
                        (false, _) => Verified::Failed,
                        (true, Some(h)) => {
                            if let (Some(slot), Some(stamp)) = (slot, &stamp) {
                                slot.remember(stamp);
                            }
                            Verified::Cached(h.graph)
                        }
                        (true, None) => Verified::Source(stamp),
                    };
                    let _ = tx.send(verified);
                    all.append(&mut p);
                }
                this.check_support_files(&mut all);
                all
            });
            let runtime = ort_env::runtime(options.ort_library.as_deref());
            let mut graphs = BTreeMap::new();
            let mut extra_lanes = BTreeMap::new();
            let mut opened = Vec::new();
            for (choice, slot) in list.iter().zip(slots) {
                let Ok(rt) = runtime else {
                    break;
                };
                // A closed channel means the hasher stopped early; its join reports why.
                let (from, stamp) = match rx.recv() {
                    Ok(Verified::Source(stamp)) => (None, stamp),
                    Ok(Verified::Cached(path)) => (Some(path), None),
                    Ok(Verified::Failed) | Err(_) => break,
                };
                let open =
                    |opening| this.open_checked(rt, &choice.role, &choice.spec, options, opening);
                let source = Opening::Source(slot.as_ref(), stamp.as_ref());
                let opening = match &from {
                    // A cached graph ONNX Runtime refuses is replaced from the verified source.
                    Some(cached) => open(Opening::Cached(cached)).or_else(|_| open(source)),
                    None => open(source),
                };
                let graph = |(path, session, from_cache): (PathBuf, Session, bool)| {
                    Arc::new(LoadedGraph {
                        role: choice.role.clone(),
                        variant: choice.variant.clone(),
                        spec: choice.spec.clone(),
                        path,
                        cached: from.clone().filter(|_| from_cache),
                        session: Mutex::new(session),
                    })
                };
                let first_from_cache = match opening {
                    Ok(first) => {
                        let from_cache = first.2;
                        graphs.insert(choice.role.clone(), graph(first));
                        from_cache
                    }
                    Err(mut p) => {
                        opened.append(&mut p);
                        continue;
                    }
                };
                // The other lanes open what the first opened: the cached graph when it came from
                // there, else the bundle's (the first may have just written the cache's copy,
                // which the next process will use).
                let lanes = options.lanes.get(&choice.role).copied().unwrap_or(1);
                let mut more = Vec::new();
                for _ in 1..lanes {
                    let again = match (&from, first_from_cache) {
                        (Some(cached), true) => open(Opening::Cached(cached)),
                        _ => open(Opening::Source(None, None)),
                    };
                    match again {
                        Ok(lane) => more.push(graph(lane)),
                        Err(mut p) => {
                            opened.append(&mut p);
                            break;
                        }
                    }
                }
                if !more.is_empty() {
                    extra_lanes.insert(choice.role.clone(), more);
                }
            }
            let verified = hasher.join().unwrap_or_else(|_| {
                let problem = this.problem(
                    None,
                    None,
                    "verifying the files: the hashing thread panicked",
                );
                vec![problem]
            });
            // Joined whatever happened (a thread left to the scope's end would carry a panic out
            // of it); what it parsed is kept only when every file matched its sha256.
            let parsed = parser.join().unwrap_or_default();
            let parsed = match verified.is_empty() {
                true => parsed,
                false => BTreeMap::new(),
            };
            (runtime, (graphs, extra_lanes), verified, opened, parsed)
        });
        let (graphs, extra_lanes) = graphs;
        if !verified.is_empty() {
            return Err(self.invalid(verified));
        }
        runtime?;
        if !opened.is_empty() {
            return Err(self.invalid(opened));
        }
        Ok(LoadedBundle {
            bundle: self,
            graphs,
            extra_lanes,
            parsed_tokenizers: Mutex::new(parsed),
        })
    }

    /// Opens one graph (a role's, or one of its variants) on its own, after checking its files and
    /// contract; for tools and tests that look at a single graph. `None` (or `Some(BASE_VARIANT)`)
    /// is the role's graph in `graphs`, whatever the manifest's `select` says.
    pub fn open_graph(
        &self,
        role: &str,
        variant: Option<&str>,
        options: &LoadOptions,
    ) -> Result<LoadedGraph> {
        let variant = variant.filter(|v| *v != BASE_VARIANT);
        let spec = match variant {
            None => self.manifest.graphs.get(role),
            Some(v) => self.manifest.variants.get(role).and_then(|vs| vs.get(v)),
        }
        .ok_or_else(|| Error::Role {
            bundle: self.dir.clone(),
            role: role.into(),
            message: format!(
                "expected the manifest to have this graph (variant {variant:?}), found none"
            ),
        })?;
        let label = match variant {
            Some(v) => format!("{role} (variant {v})"),
            None => role.to_string(),
        };
        let mut problems = Vec::new();
        if self.check_pinned(Some(&label), &spec.file, &spec.sha256, &mut problems) {
            for data in &spec.data_files {
                self.check_pinned(Some(&label), &data.file, &data.sha256, &mut problems);
            }
        }
        if !problems.is_empty() {
            return Err(self.invalid(problems));
        }
        let rt = ort_env::runtime(options.ort_library.as_deref())?;
        let (path, session, _) = self
            .open_checked(rt, &label, spec, options, Opening::Source(None, None))
            .map_err(|p| self.invalid(p))?;
        Ok(LoadedGraph {
            role: role.into(),
            variant: variant.map(str::to_string),
            spec: spec.clone(),
            path,
            cached: None,
            session: Mutex::new(session),
        })
    }

    fn invalid(&self, problems: Vec<Problem>) -> Error {
        Error::BundleInvalid {
            bundle: self.dir.clone(),
            problems: problems.len(),
            list: problems
                .iter()
                .map(|p| format!("  {p}"))
                .collect::<Vec<_>>()
                .join("\n"),
        }
    }
}

impl LoadedBundle {
    /// A bundle with graphs the caller opened itself (for example with [`Bundle::open_graph`]);
    /// its tokenizers are parsed when an encoder needs them.
    pub fn from_graphs(bundle: Bundle, graphs: BTreeMap<String, Arc<LoadedGraph>>) -> LoadedBundle {
        LoadedBundle {
            bundle,
            graphs,
            extra_lanes: BTreeMap::new(),
            parsed_tokenizers: Mutex::new(BTreeMap::new()),
        }
    }

    /// The tokenizer `manifest.tokenizers.<key>` if the load parsed it and nobody took it yet.
    pub(crate) fn take_parsed_tokenizer(&self, key: &str) -> Option<Tokenizer> {
        self.parsed_tokenizers
            .lock()
            .unwrap_or_else(|e| e.into_inner())
            .remove(key)
    }

    /// Every session of `role`: the lanes it was opened in ([`LoadOptions::lanes`]), or its one
    /// session.
    pub fn lanes(&self, role: &str) -> Result<Vec<Arc<LoadedGraph>>> {
        let mut all = vec![self.graph(role)?];
        all.extend(self.extra_lanes.get(role).into_iter().flatten().cloned());
        Ok(all)
    }

    pub fn graph(&self, role: &str) -> Result<Arc<LoadedGraph>> {
        self.graphs.get(role).cloned().ok_or_else(|| Error::Role {
            bundle: self.bundle.dir.clone(),
            role: role.into(),
            message: format!(
                "expected the bundle to provide this role, found only [{}]",
                self.graphs.keys().cloned().collect::<Vec<_>>().join(", ")
            ),
        })
    }
}

/// When set, every session aeronav opens writes ONNX Runtime's profile of its runs (each node's
/// time) to `<value>-<graph>-<pid>-<n>_<date>_<time>.json` as the session closes: for finding
/// where a graph spends its time, at some cost to every run.
pub const ORT_PROFILE_ENV: &str = "AERONAV_ORT_PROFILE";

/// Opens one ONNX Runtime session with aeronav's session options; with `save_optimized`, ONNX
/// Runtime also writes the graph as it optimised it there, its initializers of at least
/// [`graph_cache::EXTERNAL_MIN_BYTES`] in the data file the scratch names.
pub(crate) fn open_session(
    rt: &ort_env::Runtime,
    path: &Path,
    level: Option<OptimizationLevel>,
    intra_threads: usize,
    save_optimized: Option<&graph_cache::Scratch>,
) -> Result<Session> {
    let level = match level.unwrap_or(OptimizationLevel::All) {
        OptimizationLevel::Disable => GraphOptimizationLevel::Disable,
        OptimizationLevel::Basic => GraphOptimizationLevel::Level1,
        OptimizationLevel::Extended => GraphOptimizationLevel::Level2,
        OptimizationLevel::All => GraphOptimizationLevel::All,
    };
    let ctx = || format!("opening {}", path.display());
    let mut builder = Session::builder(&rt.environment)
        .map_err(|e| Error::ort(ctx(), e))?
        .with_optimization_level(level)
        .map_err(|e| Error::ort(ctx(), e))?
        .with_intra_threads(intra_threads)
        .map_err(|e| Error::ort(ctx(), e))?
        .with_inter_threads(1)
        .map_err(|e| Error::ort(ctx(), e))?
        .with_operators(crate::gguf_kernels::domain().map_err(|e| Error::ort(ctx(), e))?)
        .map_err(|e| Error::ort(ctx(), e))?;
    // The environment's one CPU arena (`ort_env::register_shared_arena`) instead of one per session.
    builder = builder
        .with_env_allocators()
        .map_err(|e| Error::ort(ctx(), e))?;
    // Sessions share the environment's pool of `SHARED_POOL_THREADS`; one that asks for another
    // count gets a pool of its own (with the thread counts set above).
    if intra_threads != ort_env::SHARED_POOL_THREADS {
        builder = builder
            .with_independent_thread_pool()
            .map_err(|e| Error::ort(ctx(), e))?;
    }
    if let Some(prefix) = std::env::var_os(ORT_PROFILE_ENV).filter(|p| !p.is_empty()) {
        // ONNX Runtime names the file by the millisecond the session opened, which sessions opened
        // together share, so the prefix also names the graph, the process and the session.
        static SESSIONS: std::sync::atomic::AtomicUsize = std::sync::atomic::AtomicUsize::new(0);
        let mut prefix = prefix;
        prefix.push(format!(
            "-{}-{}-{}",
            path.file_stem().unwrap_or_default().to_string_lossy(),
            std::process::id(),
            SESSIONS.fetch_add(1, std::sync::atomic::Ordering::Relaxed)
        ));
        builder = builder
            .with_profiling(prefix)
            .map_err(|e| Error::ort(ctx(), e))?;
    }
    if let Some(out) = save_optimized {
        builder = builder
            .with_optimized_model_path(&out.graph)
            .map_err(|e| Error::ort(ctx(), e))?
            .with_config_entry(
                "session.optimized_model_external_initializers_file_name",
                &out.data_name,
            )
            .map_err(|e| Error::ort(ctx(), e))?
            .with_config_entry(
                "session.optimized_model_external_initializers_min_size_in_bytes",
                graph_cache::EXTERNAL_MIN_BYTES.to_string(),
            )
            .map_err(|e| Error::ort(ctx(), e))?;
    }
    crate::gguf_kernels::registering(|| builder.commit_from_file(path))
        .map_err(|e| Error::ort(ctx(), e))
}

/// What the hasher found a graph's files to be, in [`Bundle::load`].
enum Verified {
    /// The bundle's files matched their sha256; the stamp of the graph file, taken before it was
    /// hashed, when the graph has a cache slot.
    Source(Option<SourceStamp>),
    /// The graph cache's copy matched the sha256 it was recorded with.
    Cached(PathBuf),
    /// A problem, which the hasher reports.
    Failed,
}

/// Which file a session is opened from.
enum Opening<'a> {
    /// The bundle's graph, writing its optimised form to the cache slot when there is one (with
    /// the stamp of the file that was hashed).
    Source(Option<&'a CacheSlot>, Option<&'a SourceStamp>),
    /// A verified optimised graph from the cache.
    Cached(&'a Path),
}

/// `role` or `role (variant v)`, as problems name a graph.
fn graph_label(role: &str, variant: Option<&str>) -> String {
    match variant {
        Some(v) => format!("{role} (variant {v})"),
        None => role.to_string(),
    }
}

fn graph_tensor(name: &str, ty: &ValueType) -> GraphTensor {
    match ty {
        ValueType::Tensor { ty, shape, .. } => GraphTensor {
            name: name.into(),
            dtype: dtype_of(*ty),
            dtype_text: format!("{ty:?}").to_lowercase(),
            shape: shape.iter().copied().collect(),
        },
        other => GraphTensor {
            name: name.into(),
            dtype: None,
            dtype_text: format!("{other}"),
            shape: Vec::new(),
        },
    }
}

pub fn dtype_of(t: TensorElementType) -> Option<DType> {
    Some(match t {
        TensorElementType::Float32 => DType::Float32,
        TensorElementType::Float16 => DType::Float16,
        TensorElementType::Float64 => DType::Float64,
        TensorElementType::Int64 => DType::Int64,
        TensorElementType::Int32 => DType::Int32,
        TensorElementType::Int8 => DType::Int8,
        TensorElementType::Uint8 => DType::Uint8,
        TensorElementType::Bool => DType::Bool,
        _ => return None,
    })
}

fn is_sha256_hex(s: &str) -> bool {
    s.len() == 64
        && s.bytes()
            .all(|b| b.is_ascii_digit() || (b'a'..=b'f').contains(&b))
}

/// Lowercase hex sha256 of a file, streamed so large weight files do not need to fit in memory.
pub fn sha256_file(path: &Path) -> std::io::Result<String> {
    let mut f = std::fs::File::open(path)?;
    let mut hasher = Sha256::new();
    let mut buf = vec![0u8; 1 << 20];
    loop {
        let n = f.read(&mut buf)?;
        if n == 0 {
            break;
        }
        hasher.update(&buf[..n]);
    }
    Ok(hex(&hasher.finalize()))
}

pub fn hex(bytes: &[u8]) -> String {
    bytes.iter().map(|b| format!("{b:02x}")).collect()
}

#[cfg(test)]
mod tests {
    use super::*;

    fn tiny() -> PathBuf {
        Path::new(env!("CARGO_MANIFEST_DIR")).join("../../models/tiny")
    }

    /// A copy of the tiny bundle in a fresh directory under the target's temporary space.
    fn tiny_copy(name: &str) -> PathBuf {
        let dir =
            std::env::temp_dir().join(format!("aeronav-core-bundle-{name}-{}", std::process::id()));
        let _ = std::fs::remove_dir_all(&dir);
        std::fs::create_dir_all(&dir).unwrap();
        for entry in std::fs::read_dir(tiny()).unwrap() {
            let entry = entry.unwrap();
            std::fs::copy(entry.path(), dir.join(entry.file_name())).unwrap();
        }
        dir
    }

    fn roles(list: &[&str]) -> Option<BTreeSet<String>> {
        Some(list.iter().map(|r| r.to_string()).collect())
    }

    #[test]
    fn pipelines_load_their_own_graphs_and_the_decoder_only_to_ask() {
        let aerial = pipeline_roles("aerialvla", false);
        assert!(
            aerial.contains("vision") && aerial.contains("heads") && !aerial.contains("decoder")
        );
        assert!(!aerial.contains("citynav_policy"));
        assert!(pipeline_roles("aerialvla", true).contains("decoder"));
        let city = pipeline_roles("citynav", true);
        assert_eq!(
            city.iter().map(String::as_str).collect::<Vec<_>>(),
            ["citynav_policy", "projector", "text_encoder", "vision"]
        );
        assert!(pipeline_roles("nosuch", true).is_empty());
    }

    #[test]
    fn load_opens_only_the_requested_roles() {
        let options = LoadOptions {
            roles: roles(&["vision", "projector", "not_in_this_bundle"]),
            ..LoadOptions::default()
        };
        let loaded = Bundle::open(tiny()).unwrap().load(&options).unwrap();
        assert_eq!(
            loaded.graphs.keys().collect::<Vec<_>>(),
            ["projector", "vision"]
        );
        let e = loaded.graph("policy").err().unwrap().to_string();
        assert!(e.contains("found only [projector, vision]"), "{e}");
        let all = Bundle::open(tiny())
            .unwrap()
            .load(&LoadOptions::default())
            .unwrap();
        assert_eq!(all.graphs.len(), 9);
    }

    #[test]
    fn load_hashes_the_files_it_loads_and_verify_hashes_them_all() {
        let dir = tiny_copy("hash");
        // A graph file that no longer matches its pin.
        let mut bytes = std::fs::read(dir.join("citynav_policy.onnx")).unwrap();
        bytes.push(0);
        std::fs::write(dir.join("citynav_policy.onnx"), bytes).unwrap();

        let aerial = LoadOptions {
            roles: roles(&["vision", "projector", "text_encoder"]),
            ..LoadOptions::default()
        };
        let loaded = Bundle::open(&dir).unwrap().load(&aerial).unwrap();
        assert_eq!(loaded.graphs.len(), 3);

        let e = Bundle::open(&dir)
            .unwrap()
            .load(&LoadOptions::default())
            .err()
            .unwrap()
            .to_string();
        assert!(
            e.contains("role citynav_policy: file citynav_policy.onnx: sha256 mismatch"),
            "{e}"
        );
        let with_it = LoadOptions {
            roles: roles(&["citynav_policy"]),
            ..LoadOptions::default()
        };
        assert!(Bundle::open(&dir).unwrap().load(&with_it).is_err());

        let problems = Bundle::open(&dir).unwrap().verify_files();
        assert_eq!(problems.len(), 1, "{problems:?}");
        assert_eq!(problems[0].role.as_deref(), Some("citynav_policy"));
        assert!(problems[0].message.starts_with("sha256 mismatch"));

        // The tokenizer is read by the text encoder: always hashed.
        let mut tok = std::fs::read(dir.join("text_tokenizer.json")).unwrap();
        tok.push(b' ');
        std::fs::write(dir.join("text_tokenizer.json"), tok).unwrap();
        let e = Bundle::open(&dir)
            .unwrap()
            .load(&aerial)
            .err()
            .unwrap()
            .to_string();
        assert!(
            e.contains("file text_tokenizer.json: sha256 mismatch"),
            "{e}"
        );
        std::fs::remove_dir_all(&dir).unwrap();
    }

    #[test]
    fn a_session_with_its_own_thread_count_computes_what_the_shared_pool_computes() {
        let bundle = Bundle::open(tiny()).unwrap();
        let shared = bundle
            .open_graph("vision", None, &LoadOptions::default())
            .unwrap();
        let own = bundle
            .open_graph(
                "vision",
                None,
                &LoadOptions {
                    intra_threads: Some(1),
                    ..LoadOptions::default()
                },
            )
            .unwrap();
        let pp = shared.spec.preprocess.clone().unwrap();
        let (w, h) = (pp.width as usize, pp.height as usize);
        let pixels: Vec<f32> = (0..3 * w * h)
            .map(|i| ((i % 97) as f32 - 48.0) / 50.0)
            .collect();
        let input = crate::Tensor::f32([1, 3, h, w], pixels);
        let a = shared.run(&[("pixel_values", &input)]).unwrap();
        let b = own.run(&[("pixel_values", &input)]).unwrap();
        let (a, b) = (a["tokens"].as_f32().unwrap(), b["tokens"].as_f32().unwrap());
        assert!(!a.is_empty());
        assert!(a
            .iter()
            .zip(b)
            .all(|(x, y)| (x - y).abs() <= 1e-5 * (1.0 + x.abs())));
    }
}
