//! `PluginSearchPath::new` reads `AERONAV_PLUGIN_PATH`. This binary holds a single test so that
//! changing the environment cannot race with another test thread.

use aeronav_plugin_host::{PluginSearchPath, PLUGIN_PATH_ENV};

#[test]
fn bundle_then_executable_then_environment_directories() {
    let bundle = tempfile::tempdir().unwrap();
    let extra1 = tempfile::tempdir().unwrap();
    let extra2 = tempfile::tempdir().unwrap();
    let joined = std::env::join_paths([extra1.path(), bundle.path(), extra2.path()]).unwrap();
    // SAFETY: the only thread of this test binary that touches the environment.
    unsafe { std::env::set_var(PLUGIN_PATH_ENV, &joined) };
    let with_bundle = PluginSearchPath::new(Some(bundle.path()));
    let without = PluginSearchPath::new(None);
    unsafe { std::env::remove_var(PLUGIN_PATH_ENV) };
    let only_exe = PluginSearchPath::new(None);

    let exe_dir = std::env::current_exe()
        .unwrap()
        .parent()
        .unwrap()
        .to_path_buf();
    assert_eq!(
        with_bundle.dirs(),
        &[
            bundle.path().to_path_buf(),
            exe_dir.clone(),
            extra1.path().to_path_buf(),
            extra2.path().to_path_buf()
        ],
        "the bundle directory listed again in the variable is not searched twice"
    );
    assert_eq!(
        without.dirs(),
        &[
            exe_dir.clone(),
            extra1.path().to_path_buf(),
            bundle.path().to_path_buf(),
            extra2.path().to_path_buf()
        ]
    );
    assert_eq!(only_exe.dirs(), &[exe_dir]);
}
