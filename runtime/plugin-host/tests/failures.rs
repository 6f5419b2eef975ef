//! Everything a broken or hostile plugin directory can do gives a clear error, and the host
//! process keeps running (each test goes on after the failure it provokes).

mod common;

use aeronav_plugin_host::{
    PluginError, PluginKind, PluginSearchPath, PluginSpec, Status, TensorRef,
};
use serde_json::json;
use std::path::Path;

fn only(dir: &Path) -> PluginSearchPath {
    PluginSearchPath::from_dirs([dir.to_path_buf()])
}

fn named(kind: PluginKind, id: &str, library: &str) -> PluginSpec {
    PluginSpec {
        library: Some(library.to_string()),
        ..PluginSpec::new(kind, id)
    }
}

#[test]
fn a_library_without_the_entry_symbol() {
    let dir = common::dir_with(&[common::fixture("no_entry")]);
    let err = only(dir.path())
        .load(&named(
            PluginKind::Decision,
            "test.echo",
            "libfixture_no_entry.so",
        ))
        .err()
        .unwrap();
    assert!(matches!(err, PluginError::MissingEntry { .. }), "{err:?}");
    let text = err.to_string();
    let path = dir.path().join("libfixture_no_entry.so");
    assert!(
        text.starts_with(&format!(
            "{}: not an aeronav plugin: it has no `aeronav_plugin_entry` symbol",
            path.display()
        )),
        "{text}"
    );
    let found = only(dir.path()).discover();
    assert!(found.plugins.is_empty());
    assert_eq!(found.rejected.len(), 1);
    assert!(found.rejected[0]
        .reason
        .contains("no `aeronav_plugin_entry` symbol"));
}

#[test]
fn a_wrong_abi_version() {
    let dir = common::dir_with(&[common::fixture("wrong_abi")]);
    let err = only(dir.path())
        .load(&named(
            PluginKind::Decision,
            "test.wrong_abi",
            "libfixture_wrong_abi.so",
        ))
        .err()
        .unwrap();
    assert_eq!(
        err.to_string(),
        format!(
            "{}: plugin ABI version 2, but this host supports ABI version 1",
            dir.path().join("libfixture_wrong_abi.so").display()
        )
    );
}

#[test]
fn a_descriptor_smaller_than_v1_and_an_unknown_kind() {
    let dir = common::dir_with(&[common::fixture("short_struct"), common::fixture("bad_kind")]);
    let found = only(dir.path()).discover();
    assert!(found.plugins.is_empty());
    let reasons: Vec<&str> = found.rejected.iter().map(|r| r.reason.as_str()).collect();
    assert!(reasons[0].ends_with("libfixture_bad_kind.so: unknown plugin kind code 99 (known: 1 map_builder, 2 history_cropper, 3 decision, 4 action_grouping)"), "{}", reasons[0]);
    assert!(reasons[1].ends_with("libfixture_short_struct.so: descriptor struct_size is 16 bytes, smaller than the 72 bytes of ABI version 1"), "{}", reasons[1]);
}

#[test]
fn a_plugin_that_panics_in_process_returns_an_error_and_recovers_after_reset() {
    let dir = common::dir_with(&[common::fixture("panic")]);
    let sp = only(dir.path());
    let mut inst = sp
        .load(&PluginSpec::new(PluginKind::Decision, "test.panicky"))
        .unwrap();
    let step = |inst: &mut aeronav_plugin_host::PluginInstance,
                trigger: i64|
     -> Result<i64, PluginError> {
        let inputs = [TensorRef::scalar("trigger", &trigger).unwrap()];
        inst.process(&inputs)?.scalar::<i64>("steps")
    };
    assert_eq!(step(&mut inst, 0).unwrap(), 1);
    let err = step(&mut inst, 3).unwrap_err();
    assert_eq!(err.status().and_then(|s| s.known()), Some(Status::Panic));
    let text = err.to_string();
    assert!(text.contains("process failed with AERONAV_PLUGIN_ERR_PANIC (panic): plugin `test.panicky` panicked in process: index out of bounds"), "{text}");
    // Poisoned until reset: the plugin refuses to run on a state a panic may have broken.
    let err = step(&mut inst, 0).unwrap_err();
    assert_eq!(err.status().and_then(|s| s.known()), Some(Status::Poisoned));
    assert!(err
        .to_string()
        .contains("instance is poisoned (call reset first)"));
    inst.reset().unwrap();
    assert_eq!(step(&mut inst, 0).unwrap(), 1, "works again after reset");
}

#[test]
fn panics_in_create_reset_and_destroy_are_contained() {
    let dir = common::dir_with(&[common::fixture("panic")]);
    let sp = only(dir.path());
    let with = |mode: &str| PluginSpec {
        config: json!({"panic_in": mode}),
        ..PluginSpec::new(PluginKind::Decision, "test.panicky")
    };
    let err = sp.load(&with("create")).err().unwrap();
    assert_eq!(err.status().and_then(|s| s.known()), Some(Status::Panic));
    assert!(err.to_string().ends_with("create failed with AERONAV_PLUGIN_ERR_PANIC (panic): plugin `test.panicky` panicked in create: deliberate panic in create"), "{err}");

    let mut inst = sp.load(&with("reset")).unwrap();
    let err = inst.reset().unwrap_err();
    assert!(
        err.to_string()
            .contains("reset failed with AERONAV_PLUGIN_ERR_PANIC"),
        "{err}"
    );

    let inst = sp.load(&with("destroy")).unwrap();
    drop(inst); // the panic in the plugin's Drop is caught inside destroy
    let mut again = sp.load(&with("none")).unwrap();
    let inputs = [TensorRef::scalar("trigger", &0i64).unwrap()];
    assert_eq!(
        again
            .process(&inputs)
            .unwrap()
            .scalar::<i64>("steps")
            .unwrap(),
        1,
        "still alive"
    );
}

#[test]
fn invalid_configuration_is_an_error_naming_the_field() {
    let dir = common::dir_with(&[common::fixture("panic"), common::plugin("sta")]);
    let sp = only(dir.path());
    let spec = PluginSpec {
        config: json!({"panic_in": "nowhere"}),
        ..PluginSpec::new(PluginKind::Decision, "test.panicky")
    };
    let err = sp.load(&spec).err().unwrap();
    assert_eq!(
        err.status().and_then(|s| s.known()),
        Some(Status::InvalidConfig)
    );
    assert!(
        err.to_string()
            .contains("field `panic_in`: expected one of \"create\", \"process\""),
        "{err}"
    );
    let spec = PluginSpec {
        config: json!({"radii": "1,2,3"}),
        ..PluginSpec::new(PluginKind::HistoryCropper, "aeronav.sta")
    };
    let err = sp.load(&spec).err().unwrap();
    assert!(
        err.to_string().ends_with(
            "invalid configuration: field `radii`: expected an array of numbers, found a string"
        ),
        "{err}"
    );
}

#[test]
fn a_pinned_sha256_that_does_not_match_is_refused_before_loading() {
    // Not even a shared library: if it were loaded before the check, this would be an `Open` error.
    let dir = tempfile::tempdir().unwrap();
    std::fs::write(dir.path().join("libaeronav_hstf.so"), b"not an ELF file").unwrap();
    let pin = "0".repeat(64);
    let spec = PluginSpec {
        sha256: Some(pin.clone()),
        ..named(PluginKind::MapBuilder, "aeronav.hstf", "libaeronav_hstf.so")
    };
    let err = only(dir.path()).load(&spec).err().unwrap();
    assert!(matches!(err, PluginError::Sha256Mismatch { .. }), "{err:?}");
    let actual = common::sha256_of(&dir.path().join("libaeronav_hstf.so"));
    assert_eq!(
        err.to_string(),
        format!(
            "{}: sha256 mismatch for map_builder plugin `aeronav.hstf`: the manifest pins {pin}, the file has {actual}; the library was not loaded",
            dir.path().join("libaeronav_hstf.so").display()
        )
    );

    // A real plugin with a wrong pin, found by scanning: never loaded, reported as not found.
    let dir = common::dir_with(&[common::plugin("hstf")]);
    let spec = PluginSpec {
        sha256: Some("ab".repeat(32)),
        ..PluginSpec::new(PluginKind::MapBuilder, "aeronav.hstf")
    };
    let err = only(dir.path()).load(&spec).err().unwrap().to_string();
    assert!(
        err.starts_with("no map_builder plugin with id `aeronav.hstf` in the plugin search path"),
        "{err}"
    );
    assert!(
        err.contains("sha256 mismatch for map_builder plugin `aeronav.hstf`"),
        "{err}"
    );

    let bad = PluginSpec {
        sha256: Some("xyz".into()),
        ..PluginSpec::new(PluginKind::MapBuilder, "aeronav.hstf")
    };
    assert_eq!(
        only(dir.path()).load(&bad).err().unwrap().to_string(),
        "map_builder plugin `aeronav.hstf`: invalid sha256 pin \"xyz\": expected 64 hexadecimal digits"
    );
}

#[test]
fn outputs_that_break_the_abi_are_caught_by_the_host() {
    let dir = common::dir_with(&[common::fixture("bad_output")]);
    let sp = only(dir.path());
    let cases = [
        (
            "byte_len",
            "malformed output `values`: byte_len is 12 but a f32 tensor of shape [2] needs 8 bytes",
        ),
        ("dtype", "malformed output `values`: unknown dtype code 42"),
        ("null_name", "malformed output #0: the name pointer is null"),
        ("duplicate", "malformed output `values`: returned twice"),
        (
            "null_list",
            "malformed output list: the outputs pointer is null but n_outputs is 1",
        ),
        (
            "status",
            "process failed with unknown status 77: something odd happened",
        ),
        (
            "nan",
            "malformed output `values`: element 1 of f32 [2] is NaN; plugin outputs must be finite",
        ),
        (
            "infinity",
            "malformed output `values`: element 0 of f32 [2] is -inf; plugin outputs must be finite",
        ),
    ];
    for (mode, expected) in cases {
        let spec = PluginSpec {
            config: json!({"bad": mode}),
            ..PluginSpec::new(PluginKind::MapBuilder, "test.bad_output")
        };
        let mut inst = sp.load(&spec).unwrap();
        let err = inst.process(&[]).err().unwrap().to_string();
        assert!(err.contains(expected), "{mode}: {err}");
        assert!(
            err.starts_with("map_builder plugin `test.bad_output` ("),
            "{err}"
        );
    }
}

#[test]
fn wrong_kind_wrong_id_and_bad_library_names() {
    let dir = common::dir_with(&[common::plugin("hstf"), common::fixture("no_entry")]);
    let sp = only(dir.path());
    let err = sp
        .load(&named(
            PluginKind::Decision,
            "aeronav.hstf",
            "libaeronav_hstf.so",
        ))
        .err()
        .unwrap();
    assert!(err.to_string().ends_with("libaeronav_hstf.so: provides map_builder plugin `aeronav.hstf`, but the manifest asks for decision plugin `aeronav.hstf`"), "{err}");

    let err = sp
        .load(&PluginSpec::new(PluginKind::Decision, "aeronav.pnaq"))
        .err()
        .unwrap();
    let text = err.to_string();
    assert!(
        text.starts_with(&format!(
            "no decision plugin with id `aeronav.pnaq` in the plugin search path ({}); found: ",
            dir.path().display()
        )),
        "{text}"
    );
    assert!(
        text.contains("libaeronav_hstf.so provides map_builder plugin `aeronav.hstf`"),
        "{text}"
    );
    assert!(
        text.contains("libfixture_no_entry.so: not an aeronav plugin"),
        "{text}"
    );

    for (library, expected) in [
        (
            "../libaeronav_hstf.so",
            "must be a file name or a relative path inside a search directory",
        ),
        (
            "/usr/lib/libc.so",
            "must be a file name or a relative path inside a search directory",
        ),
        ("", "is empty"),
        (
            "libaeronav_nothing.so",
            "library `libaeronav_nothing.so` is in none of the plugin search directories",
        ),
    ] {
        let err = sp
            .load(&named(PluginKind::MapBuilder, "aeronav.hstf", library))
            .err()
            .unwrap();
        assert!(err.to_string().contains(expected), "{library}: {err}");
    }
}

#[test]
fn files_that_are_not_libraries_are_rejected_by_discovery() {
    let dir = common::dir_with(&[common::plugin("pnaq")]);
    std::fs::write(dir.path().join("libgarbage.so"), b"\x7fELF but not really").unwrap();
    std::fs::write(dir.path().join("README.txt"), b"ignored").unwrap();
    let found = only(dir.path()).discover();
    assert_eq!(found.plugins.len(), 1);
    assert_eq!(found.rejected.len(), 1);
    assert!(
        found.rejected[0]
            .reason
            .contains("libgarbage.so: cannot load the library"),
        "{}",
        found.rejected[0].reason
    );
    let empty = tempfile::tempdir().unwrap();
    let err = only(empty.path())
        .load(&PluginSpec::new(PluginKind::Decision, "aeronav.pnaq"))
        .err()
        .unwrap();
    assert!(
        err.to_string()
            .ends_with("; no plugin libraries were found there"),
        "{err}"
    );
}
