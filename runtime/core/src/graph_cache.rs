//! A per-machine cache of graphs as ONNX Runtime optimised them, so that later processes skip the
//! optimisation when they open a session.
//!
//! At level `all` ONNX Runtime rewrites a graph for the CPU it runs on (fused operators, NCHWc
//! blocks sized for the vector width) before it can run it (`aeronav bench` reports cold start with
//! and without the cache). The first session of a graph writes the optimised graph here
//! (`optimized_model_filepath`); later ones open that file with optimisation disabled and compute
//! the same outputs bit for bit (`tests/graph_cache.rs` compares them).
//!
//! An entry is `KEY.onnx`, the data file of its larger initializers (`KEY.PID-N.data`, named
//! when it was written) and `KEY.json` beside them. ONNX Runtime maps an external data file into
//! memory instead of copying it, so weights that a run reads only in part (the text encoder's
//! token embeddings) stay out of the resident set. The key covers everything the rewrite depends
//! on: the source graph's sha256 (as the manifest pins it, and checked before the entry was made),
//! the ONNX Runtime version, the optimisation level and the CPU (model and feature flags). The
//! record holds the sha256 of the cached files, which are checked before every use, as the bundle's
//! own files are: a damaged or foreign entry is never opened, the source graph is used and the
//! entry rewritten. The record also remembers the bundle files found to have the pinned sha256, by
//! path, size, inode and modification and status-change times: while a bundle file's stamp is
//! unchanged it is not hashed again (the cached file always is), and any write to it, or its
//! replacement, makes the next opening hash it, so a file that no longer matches its pin is
//! reported as without the cache. Graphs with external data files (the decoders) are not cached.
//! Writing the cache is best effort: when it fails the session opens as it would without it.
//! The data file is mapped, not copied, so it is read after its check as well as during it; like
//! the ONNX Runtime library and the plugins, which are mapped too, it must not be changed in place
//! while a process uses it. The cache itself only writes new files and renames them.

use std::path::{Path, PathBuf};
use std::sync::atomic::{AtomicU64, Ordering};

use serde::{Deserialize, Serialize};
use sha2::{Digest, Sha256};

use crate::bundle::{hex, sha256_file};
use crate::manifest::OptimizationLevel;

/// Where optimised graphs are kept.
#[derive(Debug, Clone, Default, PartialEq, Eq)]
pub enum GraphCache {
    /// `AERONAV_GRAPH_CACHE` when set (a directory, or `off`), else
    /// `<cache dir>/optimized-graphs` ([`crate::paths::cache_dir`]).
    #[default]
    Default,
    /// Never read or write cached graphs.
    Off,
    /// This directory.
    Dir(PathBuf),
}

/// The environment variable that moves or disables the default cache.
pub const GRAPH_CACHE_ENV: &str = "AERONAV_GRAPH_CACHE";

/// Bumped when the entries' layout or key changes, so old entries are not read.
const FORMAT: u32 = 2;

/// Initializers of at least this many bytes go to the entry's data file, which ONNX Runtime maps
/// into memory when it opens the entry.
pub(crate) const EXTERNAL_MIN_BYTES: usize = 64 * 1024;

/// The cache keeps its most recently used entries within this many bytes.
pub const CACHE_LIMIT_BYTES: u64 = 1 << 30;

impl GraphCache {
    /// The directory in use, or `None` when the cache is off.
    pub fn dir(&self) -> Option<PathBuf> {
        match self {
            GraphCache::Off => None,
            GraphCache::Dir(d) => Some(d.clone()),
            GraphCache::Default => match std::env::var_os(GRAPH_CACHE_ENV) {
                Some(v) if v == "off" => None,
                Some(v) if !v.is_empty() => Some(PathBuf::from(v)),
                _ => Some(crate::paths::cache_dir().join("optimized-graphs")),
            },
        }
    }
}

#[derive(Debug, Serialize, Deserialize)]
struct Record {
    format: u32,
    /// sha256 of `KEY.onnx`.
    sha256: String,
    /// The graph's data file (a file name in the cache directory) and its sha256, when ONNX
    /// Runtime wrote one.
    #[serde(default)]
    data: Option<DataFile>,
    source_sha256: String,
    ort_version: String,
    optimization_level: String,
    /// Bundle files found to have `source_sha256`, as they were when they were hashed (the most
    /// recent first, at most [`MAX_STAMPS`]).
    #[serde(default)]
    sources: Vec<SourceStamp>,
}

#[derive(Debug, Clone, Serialize, Deserialize)]
struct DataFile {
    file: String,
    sha256: String,
}

impl DataFile {
    /// The file in `dir`, if the record names a plain data file name there (a record is only
    /// read, never trusted to name a path elsewhere).
    fn path_in(&self, dir: &Path) -> Option<PathBuf> {
        let plain = Path::new(&self.file).file_name() == Some(std::ffi::OsStr::new(&self.file))
            && self.file.ends_with(".data");
        plain.then(|| dir.join(&self.file))
    }
}

/// Where ONNX Runtime writes one optimised graph before it becomes an entry: the graph file, and
/// the data file it names for its larger initializers, beside it.
#[derive(Debug)]
pub(crate) struct Scratch {
    pub graph: PathBuf,
    /// A file name, unique to this writer, that the written graph refers to.
    pub data_name: String,
}

impl Scratch {
    fn data(&self) -> PathBuf {
        self.graph.with_file_name(&self.data_name)
    }

    /// Removes what ONNX Runtime wrote (best effort).
    pub(crate) fn discard(&self) {
        let _ = std::fs::remove_file(&self.graph);
        let _ = std::fs::remove_file(self.data());
    }
}

/// Bundle files remembered per entry: a few copies of one bundle share the entry.
const MAX_STAMPS: usize = 8;

/// A file's identity and state as the file system reports them. Writing to a file, replacing it or
/// changing its metadata changes its status-change time, which no program can set back, so an
/// unchanged stamp means unchanged bytes.
#[derive(Debug, Clone, PartialEq, Eq, Serialize, Deserialize)]
pub(crate) struct SourceStamp {
    path: PathBuf,
    len: u64,
    modified_ns: i128,
    changed_ns: i128,
    device: u64,
    inode: u64,
}

impl SourceStamp {
    pub(crate) fn of(path: &Path) -> Option<SourceStamp> {
        let m = std::fs::metadata(path).ok()?;
        let path = std::fs::canonicalize(path).ok()?;
        #[cfg(unix)]
        {
            use std::os::unix::fs::MetadataExt;
            let ns = |s: i64, n: i64| i128::from(s) * 1_000_000_000 + i128::from(n);
            Some(SourceStamp {
                path,
                len: m.len(),
                modified_ns: ns(m.mtime(), m.mtime_nsec()),
                changed_ns: ns(m.ctime(), m.ctime_nsec()),
                device: m.dev(),
                inode: m.ino(),
            })
        }
        #[cfg(not(unix))]
        {
            // Without a status-change time nothing proves a file unchanged: always hash it.
            let _ = (m, path);
            None
        }
    }
}

/// A usable entry.
#[derive(Debug)]
pub(crate) struct Hit {
    pub graph: PathBuf,
    /// The bundle's file has a stamp the entry remembers: it still has the pinned sha256.
    pub source_unchanged: bool,
}

/// One graph's place in the cache.
#[derive(Debug, Clone)]
pub(crate) struct CacheSlot {
    graph: PathBuf,
    record: PathBuf,
    source_sha256: String,
    ort_version: String,
    level: String,
}

impl CacheSlot {
    /// The slot of a graph with this pinned sha256, opened at `level` by ONNX Runtime `ort_version`.
    pub(crate) fn new(
        dir: &Path,
        source_sha256: &str,
        ort_version: &str,
        level: OptimizationLevel,
    ) -> CacheSlot {
        let level = format!("{level:?}").to_lowercase();
        let mut h = Sha256::new();
        for part in [
            &FORMAT.to_string(),
            source_sha256,
            ort_version,
            &level,
            cpu_signature(),
        ] {
            h.update(part.as_bytes());
            h.update([0]);
        }
        let key = hex(&h.finalize()[..16]);
        CacheSlot {
            graph: dir.join(format!("{key}.onnx")),
            record: dir.join(format!("{key}.json")),
            source_sha256: source_sha256.to_string(),
            ort_version: ort_version.to_string(),
            level,
        }
    }

    fn read_record(&self) -> Option<Record> {
        let text = std::fs::read_to_string(&self.record).ok()?;
        let record: Record = serde_json::from_str(&text).ok()?;
        let ours = record.format == FORMAT
            && record.source_sha256 == self.source_sha256
            && record.ort_version == self.ort_version
            && record.optimization_level == self.level;
        ours.then_some(record)
    }

    /// The cached graph when its record is ours and the file still has the recorded sha256, and
    /// whether `source` (the bundle's file, stamped before it is read) is one the entry remembers.
    pub(crate) fn lookup(&self, source: Option<&SourceStamp>) -> Option<Hit> {
        let record = self.read_record()?;
        if sha256_file(&self.graph).ok()? != record.sha256 {
            return None;
        }
        if let Some(data) = &record.data {
            let path = data.path_in(self.graph.parent()?)?;
            if sha256_file(&path).ok()? != data.sha256 {
                return None;
            }
        }
        // The record's time is the entry's last use, for eviction.
        let _ = std::fs::File::options()
            .append(true)
            .open(&self.record)
            .and_then(|f| f.set_modified(std::time::SystemTime::now()));
        Some(Hit {
            graph: self.graph.clone(),
            source_unchanged: source.is_some_and(|s| record.sources.contains(s)),
        })
    }

    /// Remembers a bundle file that was just found to have the pinned sha256 (best effort).
    pub(crate) fn remember(&self, source: &SourceStamp) {
        let Some(mut record) = self.read_record() else {
            return;
        };
        record.sources.retain(|s| s.path != source.path);
        record.sources.insert(0, source.clone());
        record.sources.truncate(MAX_STAMPS);
        let _ = self.write_record(&record);
    }

    fn write_record(&self, record: &Record) -> std::io::Result<()> {
        let text = serde_json::to_string_pretty(record).map_err(std::io::Error::other)?;
        let scratch = self
            .scratch()
            .ok_or_else(|| std::io::Error::other("no cache directory"))?
            .graph;
        std::fs::write(&scratch, text)?;
        std::fs::rename(&scratch, &self.record).inspect_err(|_| {
            let _ = std::fs::remove_file(&scratch);
        })
    }

    /// Fresh paths for ONNX Runtime to write the optimised graph and its data file to; `None`
    /// when the cache directory cannot be made.
    pub(crate) fn scratch(&self) -> Option<Scratch> {
        static NEXT: AtomicU64 = AtomicU64::new(0);
        let dir = self.graph.parent()?;
        std::fs::create_dir_all(dir).ok()?;
        let n = NEXT.fetch_add(1, Ordering::Relaxed);
        let pid = std::process::id();
        let key = self.graph.file_stem()?.to_string_lossy();
        Some(Scratch {
            graph: dir.join(format!(".{key}.onnx.{pid}-{n}.tmp")),
            data_name: format!("{key}.{pid}-{n}.data"),
        })
    }

    /// Makes the graph ONNX Runtime wrote to `scratch` the entry. Readers check the record's
    /// sha256s against the files, so an entry caught half-replaced by another process is only
    /// ever skipped, never used.
    ///
    /// `source` is the stamp of the bundle's file taken before it was hashed.
    pub(crate) fn commit(
        &self,
        scratch: &Scratch,
        source: Option<&SourceStamp>,
    ) -> std::io::Result<()> {
        let replaced = self.read_record().and_then(|r| r.data);
        let result = (|| {
            let data_path = scratch.data();
            let data = match data_path.exists() {
                true => Some(DataFile {
                    file: scratch.data_name.clone(),
                    sha256: sha256_file(&data_path)?,
                }),
                false => None,
            };
            let record = Record {
                format: FORMAT,
                sha256: sha256_file(&scratch.graph)?,
                data,
                source_sha256: self.source_sha256.clone(),
                ort_version: self.ort_version.clone(),
                optimization_level: self.level.clone(),
                sources: source.into_iter().cloned().collect(),
            };
            std::fs::rename(&scratch.graph, &self.graph)?;
            self.write_record(&record)
        })();
        if result.is_err() {
            scratch.discard();
        }
        if result.is_ok() {
            // The entry this one replaced had its own data file.
            if let (Some(old), Some(dir)) = (replaced, self.graph.parent()) {
                if old.file != scratch.data_name {
                    if let Some(p) = old.path_in(dir) {
                        let _ = std::fs::remove_file(p);
                    }
                }
            }
            if let Some(dir) = self.graph.parent() {
                evict(dir, CACHE_LIMIT_BYTES, &self.record);
            }
        }
        result
    }
}

/// Removes the least recently used entries until the cache holds at most `limit` bytes; `keep`
/// (the record just written) stays. Scratch files and data files that no record names, an hour
/// old, are left over from processes that ended while writing, and go too.
fn evict(dir: &Path, limit: u64, keep: &Path) {
    let Ok(listing) = std::fs::read_dir(dir) else {
        return;
    };
    let paths: Vec<PathBuf> = listing.filter_map(|e| e.ok()).map(|e| e.path()).collect();
    let size = |p: &Path| std::fs::metadata(p).map(|m| m.len()).unwrap_or(0);
    // Per record: its last use, its files (the record first) and their bytes.
    let mut entries: Vec<(std::time::SystemTime, Vec<PathBuf>, u64)> = paths
        .iter()
        .filter(|p| p.extension().is_some_and(|x| x == "json"))
        .filter_map(|record| {
            let used = std::fs::metadata(record).and_then(|m| m.modified()).ok()?;
            let mut files = vec![record.clone(), record.with_extension("onnx")];
            let data = std::fs::read_to_string(record)
                .ok()
                .and_then(|t| serde_json::from_str::<Record>(&t).ok())
                .and_then(|r| r.data)
                .and_then(|d| d.path_in(dir));
            files.extend(data);
            let bytes = files[1..].iter().map(|p| size(p)).sum();
            Some((used, files, bytes))
        })
        .collect();
    let hour_ago = std::time::SystemTime::now() - std::time::Duration::from_secs(3600);
    for p in paths.iter().filter(|p| {
        p.extension().is_some_and(|x| {
            x == "tmp" || (x == "data" && !entries.iter().any(|e| e.1.contains(p)))
        })
    }) {
        if std::fs::metadata(p)
            .and_then(|m| m.modified())
            .is_ok_and(|t| t < hour_ago)
        {
            let _ = std::fs::remove_file(p);
        }
    }
    let mut total: u64 = entries.iter().map(|e| e.2).sum();
    entries.sort();
    for (_, files, bytes) in entries {
        if total <= limit {
            break;
        }
        if files[0] == keep {
            continue;
        }
        for f in &files {
            let _ = std::fs::remove_file(f);
        }
        total = total.saturating_sub(bytes);
    }
}

/// What ONNX Runtime's rewrite may depend on in the CPU: its model and feature flags (read once
/// per process).
fn cpu_signature() -> &'static str {
    static SIGNATURE: std::sync::OnceLock<String> = std::sync::OnceLock::new();
    SIGNATURE.get_or_init(read_cpu_signature)
}

fn read_cpu_signature() -> String {
    let mut out = std::env::consts::ARCH.to_string();
    if let Ok(info) = std::fs::read_to_string("/proc/cpuinfo") {
        // The first processor's lines are enough: the cores of one machine are alike.
        for key in ["vendor_id", "model name", "flags", "Features", "CPU part"] {
            if let Some(line) = info
                .lines()
                .find(|l| l.split(':').next().map(str::trim) == Some(key))
            {
                out.push('\n');
                out.push_str(line.trim());
            }
        }
    }
    #[cfg(target_arch = "x86_64")]
    for (name, present) in [
        ("avx2", std::arch::is_x86_feature_detected!("avx2")),
        ("fma", std::arch::is_x86_feature_detected!("fma")),
        ("avx512f", std::arch::is_x86_feature_detected!("avx512f")),
        ("avx512bw", std::arch::is_x86_feature_detected!("avx512bw")),
        (
            "avx512vnni",
            std::arch::is_x86_feature_detected!("avx512vnni"),
        ),
    ] {
        out.push_str(&format!("\n{name}={present}"));
    }
    out
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_key_changes_with_every_input_of_the_rewrite() {
        let dir = Path::new("/cache");
        let sha = "a".repeat(64);
        let base = CacheSlot::new(dir, &sha, "1.31.1", OptimizationLevel::All);
        let others = [
            CacheSlot::new(dir, &"b".repeat(64), "1.31.1", OptimizationLevel::All),
            CacheSlot::new(dir, &sha, "1.32.0", OptimizationLevel::All),
            CacheSlot::new(dir, &sha, "1.31.1", OptimizationLevel::Extended),
        ];
        for other in &others {
            assert_ne!(other.graph, base.graph);
        }
        let again = CacheSlot::new(dir, &sha, "1.31.1", OptimizationLevel::All);
        assert_eq!(again.graph, base.graph);
        assert_eq!(base.graph.parent(), Some(dir));
    }

    #[test]
    fn eviction_removes_the_least_recently_used_entries_first() {
        let dir = std::env::temp_dir().join(format!("aeronav-evict-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let now = std::time::SystemTime::now();
        // Entry i was last used i minutes ago and holds 100 bytes.
        for i in 0..5u64 {
            std::fs::write(dir.join(format!("{i}.onnx")), [0u8; 100]).unwrap();
            let record = dir.join(format!("{i}.json"));
            std::fs::write(&record, "{}").unwrap();
            let f = std::fs::File::options().append(true).open(&record).unwrap();
            f.set_modified(now - std::time::Duration::from_secs(60 * i))
                .unwrap();
        }
        // Entry 3's data file (100 bytes more), named by its record.
        let data = dir.join("3.7-0.data");
        std::fs::write(&data, [0u8; 100]).unwrap();
        let record = Record {
            format: FORMAT,
            sha256: String::new(),
            data: Some(DataFile {
                file: "3.7-0.data".into(),
                sha256: String::new(),
            }),
            source_sha256: String::new(),
            ort_version: String::new(),
            optimization_level: String::new(),
            sources: Vec::new(),
        };
        let r3 = dir.join("3.json");
        std::fs::write(&r3, serde_json::to_string(&record).unwrap()).unwrap();
        let f = std::fs::File::options().append(true).open(&r3).unwrap();
        f.set_modified(now - std::time::Duration::from_secs(180))
            .unwrap();
        // Scratch and data files of processes that ended while writing, and ones being written now.
        let stale = dir.join(".9.onnx.1-0.tmp");
        let fresh = dir.join(".9.onnx.2-0.tmp");
        let stale_data = dir.join("9.1-0.data");
        let fresh_data = dir.join("9.2-0.data");
        for (p, age) in [
            (&stale, 7200),
            (&fresh, 0),
            (&stale_data, 7200),
            (&fresh_data, 0),
        ] {
            std::fs::write(p, [0u8; 10]).unwrap();
            let f = std::fs::File::options().append(true).open(p).unwrap();
            f.set_modified(now - std::time::Duration::from_secs(age))
                .unwrap();
        }
        // 600 bytes: 0 (100), 1 (100), 2 (100), 3 (200), 4 (100). The oldest is the one just
        // written: it stays whatever its time.
        evict(&dir, 300, &dir.join("4.json"));
        let scratch_left = (stale.exists(), fresh.exists());
        let data_left = (data.exists(), stale_data.exists(), fresh_data.exists());
        let left: Vec<bool> = (0..5)
            .map(|i| dir.join(format!("{i}.onnx")).exists())
            .collect();
        let records: Vec<bool> = (0..5)
            .map(|i| dir.join(format!("{i}.json")).exists())
            .collect();
        std::fs::remove_dir_all(&dir).unwrap();
        assert_eq!(left, [true, true, false, false, true]);
        assert_eq!(records, left);
        assert_eq!(scratch_left, (false, true));
        assert_eq!(data_left, (false, false, true));
    }

    #[test]
    fn explicit_choices_ignore_the_environment() {
        assert_eq!(GraphCache::Off.dir(), None);
        assert_eq!(
            GraphCache::Dir(PathBuf::from("/x")).dir(),
            Some(PathBuf::from("/x"))
        );
    }
}
