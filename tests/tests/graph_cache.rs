//! The graph cache through the real ONNX Runtime: what a cached graph computes, and what happens to
//! damaged entries and unusable cache directories.

use std::path::Path;

use aeronav_core::bundle::{Bundle, LoadOptions, LoadedBundle};
use aeronav_core::graph_cache::GraphCache;
use aeronav_core::Tensor;
use aeronav_tests::tiny_bundle;

fn load_from(bundle: &Path, cache: GraphCache) -> aeronav_core::Result<LoadedBundle> {
    Bundle::open(bundle).unwrap().load(&LoadOptions {
        graph_cache: cache,
        ..LoadOptions::default()
    })
}

fn load(cache: GraphCache) -> LoadedBundle {
    load_from(&tiny_bundle(), cache).unwrap()
}

/// A copy of the tiny bundle's files in `dir`.
fn copy_of_tiny(dir: &Path) -> std::path::PathBuf {
    let copy = dir.join("bundle");
    std::fs::create_dir_all(&copy).unwrap();
    for entry in std::fs::read_dir(tiny_bundle()).unwrap() {
        let entry = entry.unwrap();
        if entry.file_type().unwrap().is_file() {
            std::fs::copy(entry.path(), copy.join(entry.file_name())).unwrap();
        }
    }
    copy
}

/// Changes one byte in the middle of `path`, keeping its length: only a sha256 can tell.
fn flip_middle_byte(path: &Path) {
    let mut bytes = std::fs::read(path).unwrap();
    let mid = bytes.len() / 2;
    bytes[mid] ^= 0x55;
    std::fs::write(path, &bytes).unwrap();
}

fn vision_tokens(loaded: &LoadedBundle) -> Vec<f32> {
    let pixels: Vec<f32> = (0..2 * 3 * 32 * 32)
        .map(|i| ((i * 37 % 101) as f32 / 50.0) - 1.0)
        .collect();
    let input = Tensor::f32([2, 3, 32, 32], pixels);
    let out = loaded
        .graph("vision")
        .unwrap()
        .run(&[("pixel_values", &input)])
        .unwrap();
    out["tokens"].as_f32().unwrap().to_vec()
}

fn entries(dir: &Path, ext: &str) -> usize {
    std::fs::read_dir(dir)
        .map(|d| {
            d.filter_map(|e| e.ok())
                .filter(|e| e.path().extension().is_some_and(|x| x == ext))
                .count()
        })
        .unwrap_or(0)
}

#[test]
fn the_second_opening_uses_the_cached_graphs_and_computes_the_same_bits() {
    let dir = tempfile::tempdir().unwrap();
    let cache = GraphCache::Dir(dir.path().join("graphs"));
    let graphs = Bundle::open(tiny_bundle()).unwrap().manifest.graphs.len();

    let first = load(cache.clone());
    assert!(first.graphs.values().all(|g| g.cached.is_none()));
    assert_eq!(entries(&dir.path().join("graphs"), "onnx"), graphs);
    assert_eq!(entries(&dir.path().join("graphs"), "json"), graphs);

    let second = load(cache);
    for g in second.graphs.values() {
        let cached = g.cached.as_ref().expect("every graph from the cache");
        assert!(cached.starts_with(dir.path()), "{}", cached.display());
        assert_eq!(g.path.parent(), Some(tiny_bundle().as_path()));
    }
    let uncached = load(GraphCache::Off);
    let want = vision_tokens(&uncached);
    assert_eq!(vision_tokens(&first), want);
    assert_eq!(vision_tokens(&second), want);
}

#[test]
fn a_damaged_entry_is_never_opened_and_is_written_again() {
    let dir = tempfile::tempdir().unwrap();
    let cache = GraphCache::Dir(dir.path().to_path_buf());
    load(cache.clone());
    let vision_entry = load(cache.clone())
        .graph("vision")
        .unwrap()
        .cached
        .clone()
        .unwrap();

    // Same length, other bytes: only the sha256 can tell.
    flip_middle_byte(&vision_entry);
    let reopened = load(cache.clone());
    assert!(reopened.graph("vision").unwrap().cached.is_none());
    assert!(reopened.graph("policy").unwrap().cached.is_some());
    assert_eq!(
        vision_tokens(&reopened),
        vision_tokens(&load(GraphCache::Off))
    );

    // The opening from the bundle's graph wrote the entry again.
    let healed = load(cache.clone());
    assert_eq!(
        healed.graph("vision").unwrap().cached.as_deref(),
        Some(vision_entry.as_path())
    );

    // A record that is not JSON, and a graph file that is gone, are misses too.
    let record = vision_entry.with_extension("json");
    std::fs::write(&record, "not json").unwrap();
    assert!(load(cache.clone())
        .graph("vision")
        .unwrap()
        .cached
        .is_none());
    std::fs::remove_file(&vision_entry).unwrap();
    assert!(load(cache.clone())
        .graph("vision")
        .unwrap()
        .cached
        .is_none());
    assert!(load(cache).graph("vision").unwrap().cached.is_some());
}

#[test]
fn an_unusable_cache_directory_costs_only_the_time() {
    let dir = tempfile::tempdir().unwrap();
    let file = dir.path().join("a-file");
    std::fs::write(&file, "in the way").unwrap();
    // A directory cannot be made under a regular file.
    let cache = GraphCache::Dir(file.join("graphs"));
    let loaded = load(cache.clone());
    assert!(loaded.graphs.values().all(|g| g.cached.is_none()));
    assert_eq!(
        vision_tokens(&loaded),
        vision_tokens(&load(GraphCache::Off))
    );
    assert!(load(cache).graphs.values().all(|g| g.cached.is_none()));
}

#[test]
fn a_bundle_file_changed_after_the_cache_knew_it_is_hashed_again_and_reported() {
    let dir = tempfile::tempdir().unwrap();
    let cache = GraphCache::Dir(dir.path().join("graphs"));
    let bundle = copy_of_tiny(dir.path());
    load_from(&bundle, cache.clone()).unwrap();
    let warm = load_from(&bundle, cache.clone()).unwrap();
    assert!(warm.graph("vision").unwrap().cached.is_some());

    // Same length, other bytes, and the modification time put back: still found.
    let path = bundle.join("vision.onnx");
    let modified = std::fs::metadata(&path).unwrap().modified().unwrap();
    flip_middle_byte(&path);
    std::fs::File::options()
        .append(true)
        .open(&path)
        .unwrap()
        .set_modified(modified)
        .unwrap();
    let Err(e) = load_from(&bundle, cache) else {
        panic!("expected a sha256 mismatch for the changed vision.onnx");
    };
    let e = e.to_string();
    assert!(
        e.contains("role vision: file vision.onnx: sha256 mismatch"),
        "{e}"
    );
}

#[test]
fn a_copy_of_the_bundle_shares_the_entries_once_its_files_are_hashed() {
    let dir = tempfile::tempdir().unwrap();
    let cache = GraphCache::Dir(dir.path().join("graphs"));
    load(cache.clone());
    let copy = copy_of_tiny(dir.path());
    let loaded = load_from(&copy, cache.clone()).unwrap();
    assert!(loaded.graphs.values().all(|g| g.cached.is_some()));
    assert_eq!(
        entries(&dir.path().join("graphs"), "onnx"),
        loaded.graphs.len()
    );
    assert_eq!(
        vision_tokens(&loaded),
        vision_tokens(&load(GraphCache::Off))
    );
}

/// The default bundle's text encoder alone (its token embeddings and projections are large enough
/// to go to the entry's data file).
fn load_text_encoder(cache: GraphCache) -> LoadedBundle {
    Bundle::open(aeronav_tests::default_bundle())
        .unwrap()
        .load(&LoadOptions {
            roles: Some(["text_encoder".to_string()].into()),
            graph_cache: cache,
            ..LoadOptions::default()
        })
        .unwrap()
}

fn text_states(loaded: &LoadedBundle) -> Tensor {
    aeronav_core::encoders::TextEncoder::new(loaded)
        .unwrap()
        .encode("fly to the red-roofed warehouse past the pond")
        .unwrap()
        .states
}

#[test]
fn large_initializers_are_kept_in_a_data_file_that_is_checked_like_the_graph() {
    let dir = tempfile::tempdir().unwrap();
    let cache = GraphCache::Dir(dir.path().to_path_buf());
    let want = text_states(&load_text_encoder(GraphCache::Off));
    assert_eq!(text_states(&load_text_encoder(cache.clone())), want);
    assert_eq!(entries(dir.path(), "data"), 1);
    let data = std::fs::read_dir(dir.path())
        .unwrap()
        .map(|e| e.unwrap().path())
        .find(|p| p.extension().is_some_and(|x| x == "data"))
        .unwrap();
    let graph_bytes = std::fs::metadata(
        std::fs::read_dir(dir.path())
            .unwrap()
            .map(|e| e.unwrap().path())
            .find(|p| p.extension().is_some_and(|x| x == "onnx"))
            .unwrap(),
    )
    .unwrap()
    .len();
    assert!(
        std::fs::metadata(&data).unwrap().len() > 10 * graph_bytes,
        "the weights are in the data file"
    );
    let warm = load_text_encoder(cache.clone());
    assert!(warm.graph("text_encoder").unwrap().cached.is_some());
    assert_eq!(text_states(&warm), want, "same bits from the mapped data");

    // A changed byte in the data file: the entry is not used, and it is written again.
    flip_middle_byte(&data);
    let reopened = load_text_encoder(cache.clone());
    assert!(reopened.graph("text_encoder").unwrap().cached.is_none());
    assert_eq!(text_states(&reopened), want);
    assert_eq!(
        entries(dir.path(), "data"),
        1,
        "the damaged entry's data file went with it"
    );
    assert!(!data.exists());
    let healed = load_text_encoder(cache);
    assert!(healed.graph("text_encoder").unwrap().cached.is_some());
    assert_eq!(text_states(&healed), want);
}
