//! `aeronav bundle verify` against the tiny bundle and broken copies of it, through the real binary,
//! the real ONNX Runtime library and real files. Needs `bash models/setup.sh --tiny-only` first.

use std::path::{Path, PathBuf};
use std::process::{Command, Output};

use sha2::{Digest, Sha256};

fn repo_root() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR"))
        .join("../..")
        .canonicalize()
        .unwrap()
}

fn tiny_bundle() -> PathBuf {
    let dir = repo_root().join("models/tiny");
    assert!(
        dir.join("manifest.json").is_file(),
        "{} is missing: run `bash models/setup.sh --tiny-only`",
        dir.display()
    );
    dir
}

/// The plugins are dev-dependencies, built into `deps/` beside the binary's directory.
fn aeronav(args: &[&str]) -> Output {
    command().args(args).output().unwrap()
}

fn command() -> Command {
    let exe = Path::new(env!("CARGO_BIN_EXE_aeronav"));
    let mut c = Command::new(exe);
    c.env("AERONAV_PLUGIN_PATH", exe.parent().unwrap().join("deps"));
    c
}

fn stderr(o: &Output) -> String {
    String::from_utf8_lossy(&o.stderr).into_owned()
}

/// A writable copy of the tiny bundle.
fn copy_of_tiny() -> tempfile::TempDir {
    let tmp = tempfile::tempdir().unwrap();
    for entry in std::fs::read_dir(tiny_bundle()).unwrap() {
        let entry = entry.unwrap();
        std::fs::copy(entry.path(), tmp.path().join(entry.file_name())).unwrap();
    }
    tmp
}

fn sha256_hex(bytes: &[u8]) -> String {
    Sha256::digest(bytes)
        .iter()
        .map(|b| format!("{b:02x}"))
        .collect()
}

fn edit_manifest(dir: &Path, f: impl FnOnce(&mut serde_json::Value)) {
    let path = dir.join("manifest.json");
    let mut m: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(&path).unwrap()).unwrap();
    f(&mut m);
    std::fs::write(&path, serde_json::to_string_pretty(&m).unwrap()).unwrap();
}

fn verify(dir: &Path) -> Output {
    aeronav(&["bundle", "verify", dir.to_str().unwrap()])
}

#[test]
fn verify_passes_on_the_tiny_bundle() {
    let out = verify(&tiny_bundle());
    assert!(out.status.success(), "stderr: {}", stderr(&out));
    let stdout = String::from_utf8_lossy(&out.stdout);
    assert!(stdout.contains("OK (9 graphs"), "{stdout}");
}

#[test]
fn one_changed_byte_in_a_graph_is_a_sha256_mismatch_naming_role_and_file() {
    let tmp = copy_of_tiny();
    let path = tmp.path().join("heads.onnx");
    let mut bytes = std::fs::read(&path).unwrap();
    let last = bytes.len() - 1;
    bytes[last] ^= 0x01;
    std::fs::write(&path, &bytes).unwrap();
    let out = verify(tmp.path());
    assert!(!out.status.success());
    let err = stderr(&out);
    let line = err
        .lines()
        .find(|l| l.contains("sha256 mismatch"))
        .unwrap_or_else(|| panic!("{err}"));
    assert!(
        line.contains("role heads") && line.contains("file heads.onnx"),
        "{line}"
    );
    assert!(
        line.contains(&format!("found {}", sha256_hex(&bytes))),
        "{line}"
    );
    assert!(err.contains("1 problem(s)"), "{err}");
}

#[test]
fn a_renamed_graph_input_is_reported_against_the_contract() {
    let tmp = copy_of_tiny();
    let path = tmp.path().join("vision.onnx");
    // Same length keeps the protobuf valid; every reference to the input is renamed consistently.
    let bytes = std::fs::read(&path).unwrap();
    let renamed = replace_all(&bytes, b"pixel_values", b"pixel_valuez");
    assert_ne!(renamed, bytes);
    std::fs::write(&path, &renamed).unwrap();
    let sha = sha256_hex(&renamed);
    edit_manifest(tmp.path(), |m| m["graphs"]["vision"]["sha256"] = sha.into());
    let out = verify(tmp.path());
    assert!(!out.status.success());
    let err = stderr(&out);
    assert!(
        err.contains("role vision: file vision.onnx: graph: input `pixel_values`: expected the graph to have this tensor")
            && err.contains("[pixel_valuez]"),
        "{err}"
    );
    assert!(
        err.contains("input `pixel_valuez`: expected only the tensors the manifest declares"),
        "{err}"
    );
}

fn replace_all(haystack: &[u8], from: &[u8], to: &[u8]) -> Vec<u8> {
    let mut out = Vec::with_capacity(haystack.len());
    let mut i = 0;
    while i < haystack.len() {
        if haystack[i..].starts_with(from) {
            out.extend_from_slice(to);
            i += from.len();
        } else {
            out.push(haystack[i]);
            i += 1;
        }
    }
    out
}

#[test]
fn a_missing_manifest_field_is_named() {
    let tmp = copy_of_tiny();
    edit_manifest(tmp.path(), |m| {
        m["graphs"]["projector"]
            .as_object_mut()
            .unwrap()
            .remove("sha256");
    });
    let out = verify(tmp.path());
    assert!(!out.status.success());
    let err = stderr(&out);
    assert!(
        err.contains("manifest.json: field `graphs.projector`: missing field `sha256`"),
        "{err}"
    );
}

#[test]
fn a_manifest_field_of_the_wrong_type_is_named() {
    let tmp = copy_of_tiny();
    edit_manifest(tmp.path(), |m| {
        m["graphs"]["sta"]["inputs"][0]["shape"] = "steps".into()
    });
    let out = verify(tmp.path());
    assert!(!out.status.success());
    let err = stderr(&out);
    assert!(err.contains("field `graphs.sta.inputs[0].shape`: invalid type: string \"steps\", expected a sequence"), "{err}");
}

#[test]
fn unknown_schema_version_and_unknown_role_are_errors() {
    let tmp = copy_of_tiny();
    edit_manifest(tmp.path(), |m| m["schema_version"] = 9.into());
    let err = stderr(&verify(tmp.path()));
    assert!(
        err.contains("field `schema_version`: expected 1, found 9"),
        "{err}"
    );

    let tmp = copy_of_tiny();
    edit_manifest(tmp.path(), |m| {
        let g = m["graphs"]["heads"].clone();
        m["graphs"]["steering"] = g;
    });
    let out = verify(tmp.path());
    assert!(!out.status.success());
    assert!(
        stderr(&out).contains(
            "role steering: file heads.onnx: unknown role `steering`; known roles: vision"
        ),
        "{}",
        stderr(&out)
    );
}

#[test]
fn a_manifest_contract_that_breaks_the_role_is_reported() {
    let tmp = copy_of_tiny();
    edit_manifest(tmp.path(), |m| {
        m["graphs"]["heads"]["outputs"][2]["dtype"] = "int64".into()
    });
    let err = stderr(&verify(tmp.path()));
    assert!(err.contains("role heads: file heads.onnx: manifest contract: output `stop_logit`: expected dtype float32, found dtype int64"), "{err}");
}

#[test]
fn a_graph_file_that_is_not_onnx_is_reported_by_onnx_runtime() {
    let tmp = copy_of_tiny();
    let garbage = b"this is not a protobuf".to_vec();
    std::fs::write(tmp.path().join("sta.onnx"), &garbage).unwrap();
    let sha = sha256_hex(&garbage);
    edit_manifest(tmp.path(), |m| m["graphs"]["sta"]["sha256"] = sha.into());
    let err = stderr(&verify(tmp.path()));
    assert!(
        err.contains("role sta: file sta.onnx: ONNX Runtime cannot load the graph"),
        "{err}"
    );
}

#[test]
fn missing_onnx_runtime_library_names_what_was_tried() {
    let out = aeronav(&[
        "--ort-lib",
        "/nonexistent/libonnxruntime.so",
        "bundle",
        "verify",
        tiny_bundle().to_str().unwrap(),
    ]);
    assert!(!out.status.success());
    let err = stderr(&out);
    assert!(
        err.contains("the path given by the explicit option does not exist"),
        "{err}"
    );
    assert!(
        err.contains("/nonexistent/libonnxruntime.so") && err.contains("bash models/setup.sh"),
        "{err}"
    );

    let out = command()
        .args(["bundle", "verify", tiny_bundle().to_str().unwrap()])
        .env("AERONAV_ORT_LIB", "/nonexistent/lib.so")
        .output()
        .unwrap();
    let err = stderr(&out);
    assert!(
        !out.status.success() && err.contains("given by the AERONAV_ORT_LIB does not exist"),
        "{err}"
    );

    let empty = tempfile::tempdir().unwrap();
    let out = command()
        .args(["bundle", "verify", tiny_bundle().to_str().unwrap()])
        .env_remove("AERONAV_ORT_LIB")
        .env("AERONAV_CACHE_DIR", empty.path())
        .output()
        .unwrap();
    let err = stderr(&out);
    assert!(
        !out.status.success() && err.contains("libonnxruntime was not found"),
        "{err}"
    );
    assert!(
        err.contains(
            &empty
                .path()
                .join("onnxruntime/1.31.1/libonnxruntime.so.1.31.1")
                .display()
                .to_string()
        ),
        "{err}"
    );
}

#[test]
fn too_old_onnx_runtime_library_is_refused_with_its_version() {
    // A stand-in library that answers OrtGetApiBase like ONNX Runtime 1.10 would.
    let tmp = tempfile::tempdir().unwrap();
    let src = tmp.path().join("old.c");
    std::fs::write(
        &src,
        "typedef struct { const void *(*get_api)(unsigned); const char *(*version)(void); } base_t;\n\
         static const void *get_api(unsigned v) { (void)v; return 0; }\n\
         static const char *version(void) { return \"1.10.0\"; }\n\
         static const base_t base = { get_api, version };\n\
         const base_t *OrtGetApiBase(void) { return &base; }\n",
    )
    .unwrap();
    let lib = tmp.path().join("libonnxruntime.so.1.10.0");
    let cc = Command::new("cc")
        .args([
            "-shared",
            "-fPIC",
            "-o",
            lib.to_str().unwrap(),
            src.to_str().unwrap(),
        ])
        .status()
        .expect("a C compiler (cc) is needed for this test");
    assert!(cc.success());
    let out = aeronav(&[
        "--ort-lib",
        lib.to_str().unwrap(),
        "bundle",
        "verify",
        tiny_bundle().to_str().unwrap(),
    ]);
    assert!(!out.status.success());
    let err = stderr(&out);
    assert!(
        err.contains("expected version >= '1.31.x', but got '1.10.0'")
            && err.contains(lib.to_str().unwrap()),
        "{err}"
    );
}

#[test]
fn preprocessing_that_would_divide_by_zero_is_refused() {
    let tmp = copy_of_tiny();
    edit_manifest(tmp.path(), |m| {
        m["graphs"]["vision"]["preprocess"]["std"] = serde_json::json!([128.0, 0.0, 128.0])
    });
    let err = stderr(&verify(tmp.path()));
    assert!(
        err.contains(
            "role vision: file vision.onnx: field `preprocess`: expected finite means and positive"
        ),
        "{err}"
    );
    let tmp = copy_of_tiny();
    edit_manifest(tmp.path(), |m| {
        m["graphs"]["vision"]["preprocess"]["width"] = 0.into()
    });
    let err = stderr(&verify(tmp.path()));
    assert!(
        err.contains("expected a width and height of at least 1, found 0×32"),
        "{err}"
    );
}

#[test]
fn plugins_named_by_the_manifest_are_verified() {
    let tmp = copy_of_tiny();
    edit_manifest(tmp.path(), |m| {
        m["plugins"]["decision"]["id"] = "aeronav.pnaq2".into()
    });
    let err = stderr(&verify(tmp.path()));
    assert!(
        err.contains("plugin decision:") && err.contains("aeronav.pnaq2"),
        "{err}"
    );

    let tmp = copy_of_tiny();
    edit_manifest(tmp.path(), |m| {
        m["plugins"]["history_cropper"]["config"]["radii"] = serde_json::json!([])
    });
    let err = stderr(&verify(tmp.path()));
    assert!(
        err.contains("plugin history_cropper:") && err.contains("radii"),
        "{err}"
    );

    let tmp = copy_of_tiny();
    edit_manifest(tmp.path(), |m| {
        m["plugins"]["map_builder"]["sha256"] = "0".repeat(64).into()
    });
    let err = stderr(&verify(tmp.path()));
    assert!(
        err.contains("plugin map_builder:") && err.contains(&"0".repeat(64)),
        "{err}"
    );
}

#[test]
fn inspect_lists_roles_and_contracts_as_json() {
    let out = aeronav(&[
        "bundle",
        "inspect",
        "--json",
        tiny_bundle().to_str().unwrap(),
    ]);
    assert!(out.status.success(), "{}", stderr(&out));
    let v: serde_json::Value = serde_json::from_slice(&out.stdout).unwrap();
    let graphs = v["graphs"].as_array().unwrap();
    let vision = graphs.iter().find(|g| g["role"] == "vision").unwrap();
    assert_eq!(vision["inputs"][0]["name"], "pixel_values");
    assert_eq!(
        vision["inputs"][0]["shape"],
        serde_json::json!(["batch", 3, 32, 32])
    );
    assert!(vision["bytes"].as_u64().unwrap() > 1000);
    assert_eq!(graphs.len(), 9);
}

/// A copy of the tiny bundle whose `sta.onnx` is replaced by `bytes`, re-pinned so that the file
/// gets past the sha256 check and reaches ONNX Runtime.
fn with_sta_graph(bytes: &[u8]) -> tempfile::TempDir {
    let tmp = copy_of_tiny();
    std::fs::write(tmp.path().join("sta.onnx"), bytes).unwrap();
    let sha = sha256_hex(bytes);
    edit_manifest(tmp.path(), |m| m["graphs"]["sta"]["sha256"] = sha.into());
    tmp
}

#[test]
fn truncated_and_corrupt_graph_files_are_reported_by_onnx_runtime() {
    let original = std::fs::read(tiny_bundle().join("sta.onnx")).unwrap();
    let truncated = original[..original.len() / 2].to_vec();
    let mut corrupt = original.clone();
    for b in corrupt.iter_mut().skip(8).take(56) {
        *b = 0xff;
    }
    for (what, bytes) in [("truncated", &truncated), ("corrupt", &corrupt)] {
        let out = verify(with_sta_graph(bytes).path());
        assert!(!out.status.success(), "{what}");
        let err = stderr(&out);
        assert!(
            err.contains("role sta: file sta.onnx: ONNX Runtime cannot load the graph"),
            "{what}: {err}"
        );
        assert!(err.contains("1 problem(s)"), "{what}: {err}");
    }
    // Unpinned again (the manifest's original sha256), the same truncated file never reaches ONNX
    // Runtime: it is refused by its hash.
    let tmp = copy_of_tiny();
    std::fs::write(tmp.path().join("sta.onnx"), &truncated).unwrap();
    let err = stderr(&verify(tmp.path()));
    assert!(
        err.contains("role sta: file sta.onnx: sha256 mismatch") && !err.contains("ONNX Runtime"),
        "{err}"
    );
}

#[test]
fn verify_lists_every_graph_tokenizer_and_plugin_with_its_sha256() {
    let tmp = copy_of_tiny();
    let exe = Path::new(env!("CARGO_BIN_EXE_aeronav"));
    // The search looks next to the binary before its deps/ directory; `cargo build --workspace`
    // (the README's main job) puts a copy there, `cargo test` alone does not.
    let dir = exe.parent().unwrap();
    let hstf = [
        dir.join("libaeronav_hstf.so"),
        dir.join("deps/libaeronav_hstf.so"),
    ]
    .into_iter()
    .find(|p| p.is_file())
    .unwrap();
    let hstf_sha = sha256_hex(&std::fs::read(&hstf).unwrap());
    edit_manifest(tmp.path(), |m| {
        m["plugins"]["map_builder"]["sha256"] = hstf_sha.clone().into()
    });
    let out = verify(tmp.path());
    assert!(out.status.success(), "{}", stderr(&out));
    let stdout = String::from_utf8_lossy(&out.stdout).into_owned();
    let manifest: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(tmp.path().join("manifest.json")).unwrap())
            .unwrap();
    let graphs = manifest["graphs"].as_object().unwrap();
    assert_eq!(graphs.len(), 9);
    for (role, g) in graphs {
        let line = format!(
            "graph {role}: {} sha256 {}: sha256 pinned and matching, loaded and checked",
            g["file"].as_str().unwrap(),
            g["sha256"].as_str().unwrap()
        );
        assert!(stdout.contains(&line), "{line}\n{stdout}");
    }
    let tok = &manifest["tokenizers"]["text"];
    assert!(stdout.contains(&format!(
        "tokenizer text: text_tokenizer.json sha256 {}: sha256 pinned and matching",
        tok["sha256"].as_str().unwrap()
    )));
    assert!(
        stdout.contains(&format!(
            "plugin map_builder: aeronav.hstf 0.1.0 (ABI 1) from {} sha256 {hstf_sha}: sha256 pinned and matching",
            hstf.display()
        )),
        "{stdout}"
    );
    for (kind, id) in [
        ("history_cropper", "aeronav.sta"),
        ("decision", "aeronav.pnaq"),
        ("action_grouping", "aeronav.action_grouping"),
    ] {
        let line = stdout
            .lines()
            .find(|l| l.starts_with(&format!("plugin {kind}: {id} ")))
            .unwrap_or_else(|| panic!("{kind}\n{stdout}"));
        assert!(
            line.ends_with(": sha256 not pinned by the manifest"),
            "{line}"
        );
        let library = format!("/lib{}.so ", id.replace('.', "_"));
        assert!(
            line.contains(" sha256 ") && line.contains(&format!(" from {}", dir.display())),
            "{line}"
        );
        assert!(line.contains(&library), "{line}");
    }
    assert!(stdout.contains("OK (9 graphs"), "{stdout}");

    // A wrong pin: the plugin line says so, and the library is never loaded.
    edit_manifest(tmp.path(), |m| {
        m["plugins"]["map_builder"]["sha256"] = "ab".repeat(32).into()
    });
    let out = verify(tmp.path());
    assert!(!out.status.success());
    let stdout = String::from_utf8_lossy(&out.stdout).into_owned();
    let line = stdout
        .lines()
        .find(|l| l.starts_with("plugin map_builder: FAILED"))
        .unwrap_or_else(|| panic!("{stdout}"));
    assert!(
        line.contains("sha256 mismatch") && line.contains("the library was not loaded"),
        "{line}"
    );
}
