//! Builds examples/episode.c with gcc against libaeronav.so and libaeronav.a, runs whole episodes
//! with it on the tiny and default bundles (both pipelines, questions answered), and runs it under
//! valgrind. gcc and valgrind are required: a missing one fails these tests, it does not skip them.

mod common;

use std::path::{Path, PathBuf};
use std::process::{Command, Output};
use std::sync::OnceLock;

use common::*;

struct Examples {
    dynamic: PathBuf,
    static_: PathBuf,
}

fn require_tool(tool: &str, why: &str) {
    let found = Command::new(tool)
        .arg("--version")
        .output()
        .is_ok_and(|o| o.status.success());
    assert!(
        found,
        "`{tool} --version` did not run: {why} (install it, e.g. `apt-get install {tool}`)"
    );
}

fn gcc(args: &[&std::ffi::OsStr], what: &str) {
    let out = Command::new("gcc").args(args).output().expect("gcc runs");
    assert!(
        out.status.success(),
        "gcc ({what}) failed:\n{}",
        String::from_utf8_lossy(&out.stderr)
    );
}

/// Compiles the example once per test binary, into target/<profile>/capi-example/.
fn examples() -> &'static Examples {
    static BUILT: OnceLock<Examples> = OnceLock::new();
    BUILT.get_or_init(|| {
        require_tool("gcc", "the C example is compiled with gcc");
        let deps = deps_dir();
        for lib in ["libaeronav.so", "libaeronav.a"] {
            assert!(
                deps.join(lib).is_file(),
                "{}: not built (cargo builds the cdylib and staticlib of aeronav-capi with its tests)",
                deps.join(lib).display()
            );
        }
        let out_dir = deps.parent().unwrap().join("capi-example");
        std::fs::create_dir_all(&out_dir).unwrap();
        let crate_dir = Path::new(env!("CARGO_MANIFEST_DIR"));
        let source = crate_dir.join("examples/episode.c");
        let include = crate_dir.join("include");
        let dynamic = out_dir.join("episode_dynamic");
        let static_ = out_dir.join("episode_static");
        let os = |s: &str| std::ffi::OsString::from(s);
        let strict: Vec<std::ffi::OsString> = ["-std=c11", "-O2", "-Wall", "-Wextra", "-Wpedantic", "-Werror"]
            .map(os)
            .to_vec();
        let mut include_arg = os("-I");
        include_arg.push(&include);
        let mut rpath = os("-Wl,-rpath,");
        rpath.push(&deps);
        let mut libdir = os("-L");
        libdir.push(&deps);

        let mut args = strict.clone();
        args.extend([include_arg.clone(), source.clone().into(), libdir, os("-laeronav"), rpath, os("-lm"), os("-o"), dynamic.clone().into()]);
        gcc(&args.iter().map(|a| a.as_os_str()).collect::<Vec<_>>(), "dynamic");

        let mut args = strict;
        args.extend([include_arg, source.into(), deps.join("libaeronav.a").into()]);
        args.extend(["-lpthread", "-ldl", "-lm", "-lrt", "-lgcc_s", "-lutil", "-lc", "-o"].map(os));
        args.push(static_.clone().into());
        gcc(&args.iter().map(|a| a.as_os_str()).collect::<Vec<_>>(), "static");

        // The static one must not need libaeronav.so at run time.
        let ldd = Command::new("ldd").arg(&static_).output().expect("ldd runs");
        assert!(
            !String::from_utf8_lossy(&ldd.stdout).contains("libaeronav"),
            "the static example links libaeronav.so:\n{}",
            String::from_utf8_lossy(&ldd.stdout)
        );
        Examples { dynamic, static_ }
    })
}

fn run(program: &[&std::ffi::OsStr], bundle: &Path, args: &[&str]) -> Output {
    let (exe, prefix) = program.split_last().unwrap();
    let mut cmd = match prefix.split_first() {
        Some((first, rest)) => {
            let mut c = Command::new(first);
            c.args(rest).arg(exe);
            c
        }
        None => Command::new(exe),
    };
    cmd.arg(bundle)
        .args(args)
        .env("AERONAV_PLUGIN_PATH", deps_dir())
        .output()
        .expect("the example runs")
}

/// Runs the example and requires exit 0; returns stdout.
fn fly(exe: &Path, bundle: &Path, args: &[&str]) -> String {
    let out = run(&[exe.as_os_str()], bundle, args);
    let stdout = String::from_utf8_lossy(&out.stdout).to_string();
    assert!(
        out.status.success(),
        "{} {} {args:?}: {}\nstdout:\n{stdout}\nstderr:\n{}",
        exe.display(),
        bundle.display(),
        out.status,
        String::from_utf8_lossy(&out.stderr)
    );
    stdout
}

/// The decision lines without their timings (which differ run to run).
fn decisions(stdout: &str) -> Vec<String> {
    stdout
        .lines()
        .filter(|l| l.starts_with("step "))
        .map(|l| l.rsplit_once(" [").map_or(l, |(d, _timings)| d).to_string())
        .collect()
}

fn progress_values(decisions: &[String]) -> Vec<f64> {
    decisions
        .iter()
        .filter_map(|l| l.split(" progress ").nth(1))
        .map(|v| v.split(' ').next().unwrap().parse().unwrap())
        .collect()
}

#[test]
fn dynamic_and_static_examples_fly_the_same_aerialvla_episode_on_tiny() {
    let e = examples();
    let tmp = tempfile::tempdir().unwrap();
    let tiny = derived_bundle(&bundle("tiny"), &tmp.path().join("tiny"), |m| {
        never_stop_early(m, 6)
    });
    let args = [
        "--pipeline",
        "aerialvla",
        "--threads",
        "1",
        "--max-steps",
        "20",
    ];
    let dynamic = fly(&e.dynamic, &tiny, &args);
    let static_ = fly(&e.static_, &tiny, &args);
    let d = decisions(&dynamic);
    assert_eq!(
        d.len(),
        7,
        "six MOVEs, then STOP at the step limit:\n{dynamic}"
    );
    for (i, line) in d.iter().enumerate().take(6) {
        assert!(line.starts_with(&format!("step {i}: MOVE to (")), "{line}");
    }
    assert!(d[6].starts_with("step 6: STOP (maximum steps)"), "{}", d[6]);
    assert!(
        dynamic.contains("refused as expected: aeronav_episode_step: view:"),
        "{dynamic}"
    );
    assert!(
        dynamic.contains("episode stopped after 7 decisions (0 questions)"),
        "{dynamic}"
    );
    // The views follow the pose, so what the model estimates changes along the way.
    let progress = progress_values(&d);
    assert_eq!(progress.len(), 7);
    assert!(progress.windows(2).any(|w| w[0] != w[1]), "{progress:?}");
    assert_eq!(
        d,
        decisions(&static_),
        "static and dynamic builds decide alike"
    );
}

#[test]
fn dynamic_and_static_examples_fly_citynav_on_tiny() {
    let e = examples();
    let tiny = bundle("tiny");
    let args = [
        "--pipeline",
        "citynav",
        "--threads",
        "1",
        "--max-steps",
        "10",
    ];
    let dynamic = fly(&e.dynamic, &tiny, &args);
    let static_ = fly(&e.static_, &tiny, &args);
    assert!(dynamic.contains("pipeline citynav"), "{dynamic}");
    let d = decisions(&dynamic);
    assert!(!d.is_empty() && d.len() <= 10, "{dynamic}");
    for line in &d {
        assert!(
            line.contains(" token ["),
            "every CityNav decision names its token: {line}"
        );
        assert!(
            !line.contains(" progress "),
            "CityNav has no progress estimate: {line}"
        );
    }
    let last = d.last().unwrap();
    assert!(
        (d.len() == 10 && dynamic.contains("reached the step limit after 10 decisions"))
            || last.contains(": STOP ("),
        "{dynamic}"
    );
    assert_eq!(d, decisions(&static_));
}

#[test]
fn example_reports_errors_and_exits_1() {
    let e = examples();
    let out = run(
        &[e.dynamic.as_os_str()],
        Path::new("/nonexistent/bundle"),
        &[],
    );
    assert_eq!(out.status.code(), Some(1));
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert!(
        stderr.contains("aeronav_navigator_new failed: AERONAV_ERR_BUNDLE: aeronav_navigator_new:")
            && stderr.contains("/nonexistent/bundle"),
        "{stderr}"
    );
}

#[test]
fn default_bundle_episode_asks_and_is_answered() {
    let e = examples();
    let tmp = tempfile::tempdir().unwrap();
    // Real weights; the untrained heads are made to ask at every step (ask head threshold 0) and
    // never to stop early, so the episode shows the whole ASK → answer → re-decide protocol.
    let asking = derived_bundle(&bundle("default"), &tmp.path().join("default"), |m| {
        never_stop_early(m, 3);
        pnaq_config(m).insert("ask_threshold".into(), 0.0.into());
    });
    let out = fly(&e.dynamic, &asking, &["--max-steps", "20"]);
    let d = decisions(&out);
    // Each of the 3 steps asks once, is answered, and moves; then the step limit stops it.
    assert_eq!(d.len(), 7, "{out}");
    for step in 0..3 {
        assert!(
            d[2 * step].starts_with(&format!("step {step}: ASK \"")),
            "{}",
            d[2 * step]
        );
        assert!(
            d[2 * step + 1].starts_with(&format!("step {step}: MOVE to (")),
            "{}",
            d[2 * step + 1]
        );
    }
    assert!(d[6].starts_with("step 3: STOP (maximum steps)"), "{}", d[6]);
    assert_eq!(
        out.matches("  answer: The red roof is ").count(),
        3,
        "{out}"
    );
    assert!(out.contains("(3 questions)"), "{out}");
}

#[test]
fn static_example_flies_both_pipelines_on_the_default_bundle() {
    let e = examples();
    let tmp = tempfile::tempdir().unwrap();
    let default = derived_bundle(&bundle("default"), &tmp.path().join("default"), |m| {
        never_stop_early(m, 4)
    });
    let out = fly(&e.static_, &default, &["--no-ask", "--max-steps", "10"]);
    let d = decisions(&out);
    assert_eq!(d.len(), 5, "{out}");
    assert!(d[..4].iter().all(|l| l.contains(": MOVE to (")), "{out}");
    assert!(d[4].starts_with("step 4: STOP (maximum steps)"), "{out}");
    assert!(
        progress_values(&d).windows(2).any(|w| w[0] != w[1]),
        "{out}"
    );

    let out = fly(
        &e.static_,
        &bundle("default"),
        &["--pipeline", "citynav", "--max-steps", "6"],
    );
    assert!(out.contains("pipeline citynav"), "{out}");
    let d = decisions(&out);
    assert!(
        !d.is_empty() && d.iter().all(|l| l.contains(" token [")),
        "{out}"
    );
}

/// Runs the dynamic example under valgrind: no definite leaks, no invalid reads or writes, no
/// other memcheck error (ONNX Runtime's and the loader's known ones are in valgrind.supp).
fn under_valgrind(bundle: &Path, args: &[&str]) -> String {
    require_tool("valgrind", "the C example is checked under valgrind");
    let e = examples();
    let supp = Path::new(env!("CARGO_MANIFEST_DIR")).join("tests/valgrind.supp");
    let mut supp_arg = std::ffi::OsString::from("--suppressions=");
    supp_arg.push(&supp);
    let program = [
        "valgrind".as_ref(),
        "--leak-check=full".as_ref(),
        "--errors-for-leak-kinds=definite".as_ref(),
        "--error-exitcode=99".as_ref(),
        supp_arg.as_os_str(),
        e.dynamic.as_os_str(),
    ];
    let out = run(&program, bundle, args);
    let stdout = String::from_utf8_lossy(&out.stdout).to_string();
    let stderr = String::from_utf8_lossy(&out.stderr).to_string();
    assert!(
        out.status.success(),
        "under valgrind: {} (99 = memcheck errors)\nstdout:\n{stdout}\nvalgrind:\n{stderr}",
        out.status
    );
    assert!(
        stderr.contains("definitely lost: 0 bytes in 0 blocks")
            || stderr.contains("no leaks are possible"),
        "{stderr}"
    );
    assert!(stderr.contains("ERROR SUMMARY: 0 errors"), "{stderr}");
    for bad in [
        "Invalid read",
        "Invalid write",
        "Invalid free",
        "uninitialised",
    ] {
        assert!(!stderr.contains(bad), "{bad}:\n{stderr}");
    }
    stdout
}

#[test]
fn example_is_clean_under_valgrind_on_tiny_aerialvla() {
    let tmp = tempfile::tempdir().unwrap();
    let tiny = derived_bundle(&bundle("tiny"), &tmp.path().join("tiny"), |m| {
        never_stop_early(m, 3)
    });
    let out = under_valgrind(&tiny, &["--threads", "1"]);
    assert!(out.contains("episode stopped after 4 decisions"), "{out}");
}

#[test]
fn example_is_clean_under_valgrind_on_tiny_citynav() {
    // The episode ends at the pipeline's own step limit, as the AerialVLA case does. ONNX
    // Runtime's pool workers may still be spinning at exit and read its freed statics: that error
    // is suppressed in valgrind.supp (see there), not avoided here.
    let tmp = tempfile::tempdir().unwrap();
    let tiny = derived_bundle(&bundle("tiny"), &tmp.path().join("tiny"), |m| {
        m["pipelines"]["citynav"]["max_steps"] = 3.into();
    });
    let out = under_valgrind(
        &tiny,
        &[
            "--pipeline",
            "citynav",
            "--threads",
            "1",
            "--max-steps",
            "10",
        ],
    );
    assert!(out.contains("pipeline citynav"), "{out}");
    let d = decisions(&out);
    assert!(d.len() >= 2, "{out}");
    assert!(
        d[..d.len() - 1].iter().all(|l| l.contains(": MOVE to (")),
        "{out}"
    );
    assert!(d[d.len() - 1].contains("STOP (maximum steps)"), "{out}");
}
