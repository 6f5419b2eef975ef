//! aeronav's C ABI (aeronav.h): opaque handles over the navigator for flight stacks, simulators and
//! Python, in the manner of llama.cpp's `llama.h` — `*_default_params()` structures that can grow,
//! explicit free functions, an integer status from every call and a thread-local message.
//!
//! The header `include/aeronav.h` is generated from this crate by cbindgen (the doc comments here
//! become its comments) and committed; `tests/header.rs` fails when it is out of date and rewrites it
//! with `AERONAV_UPDATE_HEADER=1`.
//!
//! Boundary rules kept by every exported function: the body runs under `catch_unwind`, so nothing
//! unwinds into C; every pointer is checked for NULL and alignment; handles are looked up in a
//! registry before use (see `handles`), so a freed or foreign handle is an error and not a read of
//! freed memory; values that C can set to anything (enums, bools) are read as integers and
//! range-checked.

#![allow(clippy::missing_safety_doc)]

mod handles;
mod status;
mod types;

use std::ffi::{c_char, c_int, CString};
use std::sync::{Arc, Mutex};

use aeronav_core::navigator::{Action, Decision, Navigator, Observation, PipelineKind};

use handles::{EpisodeSlot, FreeOutcome};
pub use status::*;
use status::{guard, guard_value, to_cstring, CallResult, Failure};
pub use types::*;

/// The version of the C ABI this library implements. It changes only on incompatible changes;
/// structures grow by appending fields, which their struct_size fields announce.
pub const AERONAV_ABI_VERSION: u32 = 1;

/// The library's version ("0.1.0"). Ownership: a static string, never freed. Errors: none.
#[no_mangle]
pub extern "C" fn aeronav_version() -> *const c_char {
    const VERSION: &str = concat!(env!("CARGO_PKG_VERSION"), "\0");
    guard_value(c"".as_ptr(), || VERSION.as_ptr().cast())
}

/// The C ABI version the library implements (AERONAV_ABI_VERSION of the header it was built
/// with); compare it with the header's at start-up. Errors: none.
#[no_mangle]
pub extern "C" fn aeronav_abi_version() -> u32 {
    guard_value(AERONAV_ABI_VERSION, || AERONAV_ABI_VERSION)
}

/// The message of the last failed call on this thread ("" after a call that succeeded), naming
/// the function, the argument or field, what was expected and what was found. Ownership: owned by
/// the library; valid until the next aeronav_* call on the same thread. Never NULL. Errors: none.
#[no_mangle]
pub extern "C" fn aeronav_last_error() -> *const c_char {
    guard_value(c"".as_ptr(), status::last_error_ptr)
}

/// The name of a status code (e.g. "AERONAV_ERR_BUSY"), or "unknown status" for a value that is
/// not one. Ownership: a static string, never freed. Errors: none.
#[no_mangle]
pub extern "C" fn aeronav_status_name(status: c_int) -> *const c_char {
    guard_value(c"unknown status".as_ptr(), || {
        aeronav_status::ALL
            .iter()
            .find(|s| **s as c_int == status)
            .map_or(c"unknown status", |s| s.name())
            .as_ptr()
    })
}

/// The default navigator parameters: the bundle's first pipeline, ONNX Runtime and plugins found
/// by the standard search, the bundle's thread settings, asking enabled. Ownership: returned by
/// value; the caller owns it (strings set into it stay the caller's). Errors: none.
#[no_mangle]
pub extern "C" fn aeronav_default_params() -> aeronav_params {
    guard_value(aeronav_params::defaults(), aeronav_params::defaults)
}

unsafe fn set_out<T>(out: *mut *mut T, value: *mut T) {
    if !out.is_null() && out.is_aligned() {
        *out = value;
    }
}

/// Opens the bundle at `bundle_dir` (verifying every pinned file, loading ONNX Runtime once per
/// process, one session per graph, checking each graph against its role's contract) and the
/// plugins the pipeline needs. Slow (seconds for the default bundle): do it once and share it.
/// Graphs that ONNX Runtime optimised for this machine in an earlier process are opened from the
/// graph cache (`~/.cache/aeronav/optimized-graphs`; the environment variable AERONAV_GRAPH_CACHE
/// names another directory, or `off`); each is checked against the sha256 recorded with it.
/// ONNX Runtime's own telemetry starts with its environment, at the first open, unless the
/// process environment has ORT_DISABLE_TELEMETRY=1 by then: set it before the first call.
///
/// Ownership: `bundle_dir` and `params` (with its strings) are only read during the call. On
/// success `*out` receives a navigator the caller owns and releases with aeronav_navigator_free();
/// on failure `*out` is set to NULL.
///
/// Errors: AERONAV_ERR_INVALID_ARGUMENT (NULL `bundle_dir`, `params` or `out`, a struct_size
/// below sizeof(aeronav_params), a field out of range), AERONAV_ERR_BUNDLE (missing directory or
/// files, malformed manifest, sha256 mismatch, contract violation, unknown variant, pipeline not in
/// the bundle), AERONAV_ERR_RUNTIME (ONNX Runtime not found or failing), AERONAV_ERR_PLUGIN (a plugin
/// not found, rejected or refusing its configuration).
#[no_mangle]
pub unsafe extern "C" fn aeronav_navigator_new(
    bundle_dir: *const c_char,
    params: *const aeronav_params,
    out: *mut *mut aeronav_navigator,
) -> aeronav_status {
    set_out(out, std::ptr::null_mut());
    guard("aeronav_navigator_new", || {
        types::check_out_ptr(out, "out")?;
        if bundle_dir.is_null() {
            return Err(Failure::argument(
                "bundle_dir: expected the bundle directory's path, found NULL",
            ));
        }
        let dir = types::path_arg(bundle_dir);
        let options = types::navigator_options(params)?;
        let navigator = Navigator::open(&dir, options)?;
        let key = handles::register_navigator(Arc::new(navigator));
        *out = key as *mut aeronav_navigator;
        Ok(())
    })
}

/// Releases the caller's navigator handle. Episodes begun from it keep what they need alive, so
/// they may be used and freed afterwards; the bundle is unloaded when the last of them is freed.
/// Must not race with another call that uses this handle.
///
/// Ownership: consumes `navigator`. Errors: none returned; NULL is a no-op; a handle that is not
/// live (already freed, or foreign) is left alone and aeronav_last_error() says so.
#[no_mangle]
pub extern "C" fn aeronav_navigator_free(navigator: *mut aeronav_navigator) {
    let _ = guard("aeronav_navigator_free", || {
        if navigator.is_null() {
            return Ok(());
        }
        match handles::remove_navigator(navigator as usize) {
            Some(nav) => {
                drop(nav);
                Ok(())
            }
            None => Err(Failure::argument(format!(
                "navigator: expected a live aeronav_navigator, found {navigator:p} (already freed, or not returned by aeronav_navigator_new); nothing freed"
            ))),
        }
    });
}

/// The pipeline the navigator runs (never AERONAV_PIPELINE_BUNDLE_DEFAULT).
///
/// Ownership: writes `*out`; nothing to free. Errors: AERONAV_ERR_INVALID_ARGUMENT (NULL or
/// non-live `navigator`, NULL `out`).
#[no_mangle]
pub unsafe extern "C" fn aeronav_navigator_pipeline(
    navigator: *const aeronav_navigator,
    out: *mut aeronav_pipeline,
) -> aeronav_status {
    guard("aeronav_navigator_pipeline", || {
        let nav = navigator_arg(navigator)?;
        types::check_out_ptr(out, "out")?;
        out.write(match nav.pipeline() {
            PipelineKind::AerialVla => AERONAV_PIPELINE_AERIALVLA,
            PipelineKind::CityNav => AERONAV_PIPELINE_CITYNAV,
        });
        Ok(())
    })
}

fn navigator_arg(navigator: *const aeronav_navigator) -> CallResult<Arc<Navigator>> {
    if navigator.is_null() {
        return Err(Failure::argument(
            "navigator: expected a live aeronav_navigator, found NULL",
        ));
    }
    handles::navigator(navigator as usize, "navigator")
}

fn episode_key(episode: *const aeronav_episode) -> CallResult<usize> {
    if episode.is_null() {
        return Err(Failure::argument(
            "episode: expected a live aeronav_episode, found NULL",
        ));
    }
    Ok(episode as usize)
}

/// Begins an episode: fresh plugin instances (map, history, decision state), the instruction as
/// the first turn of the dialogue, `start` as the starting pose. Cheap compared with
/// aeronav_navigator_new(); several episodes of one navigator may run at once on different threads.
///
/// Ownership: `instruction_utf8` and `start` are only read during the call (the text is copied).
/// On success `*out` receives an episode the caller owns and releases with aeronav_episode_free();
/// on failure `*out` is set to NULL.
///
/// Errors: AERONAV_ERR_INVALID_ARGUMENT (NULL or non-live `navigator`, NULL `instruction_utf8`,
/// `start` or `out`), AERONAV_ERR_INVALID_INPUT (instruction not UTF-8, a NaN or infinite `start`
/// field), AERONAV_ERR_PLUGIN (a plugin instance could not be created), AERONAV_ERR_RUNTIME
/// (encoding the instruction failed).
#[no_mangle]
pub unsafe extern "C" fn aeronav_episode_begin(
    navigator: *mut aeronav_navigator,
    instruction_utf8: *const c_char,
    start: *const aeronav_pose,
    out: *mut *mut aeronav_episode,
) -> aeronav_status {
    set_out(out, std::ptr::null_mut());
    guard("aeronav_episode_begin", || {
        let nav = navigator_arg(navigator)?;
        types::check_out_ptr(out, "out")?;
        let instruction = types::utf8_arg(instruction_utf8, "instruction_utf8")?;
        let start = types::read_plain(start, "start")?;
        let episode = nav.begin(instruction, start.into())?;
        let slot = EpisodeSlot {
            episode,
            freed: false,
            awaiting_answer: false,
            question: None,
            stop_reason: None,
            token: None,
            stage_names: Vec::new(),
            timings: Vec::new(),
            record_json: None,
        };
        let key = handles::register_episode(Arc::new(Mutex::new(slot)));
        *out = key as *mut aeronav_episode;
        Ok(())
    })
}

/// Releases an episode and everything it owns (the strings of its last decision included).
///
/// Ownership: consumes `episode`. Errors: none returned; NULL is a no-op. A handle that is not
/// live is left alone, and so is an episode another thread is inside a call on (free it after
/// that call returns); aeronav_last_error() then says which.
#[no_mangle]
pub extern "C" fn aeronav_episode_free(episode: *mut aeronav_episode) {
    let _ = guard("aeronav_episode_free", || {
        if episode.is_null() {
            return Ok(());
        }
        match handles::free_episode(episode as usize) {
            FreeOutcome::Freed => Ok(()),
            FreeOutcome::Unknown => Err(Failure::argument(format!(
                "episode: expected a live aeronav_episode, found {episode:p} (already freed, or not returned by aeronav_episode_begin); nothing freed"
            ))),
            FreeOutcome::Busy => Err(Failure::new(
                AERONAV_ERR_BUSY,
                "episode: another thread is inside a call on this episode; nothing freed",
            )),
        }
    });
}

unsafe fn step_impl(
    episode: *mut aeronav_episode,
    view: *const aeronav_image,
    landmark_map: Option<*const aeronav_image>,
    pose: *const aeronav_pose,
    out: *mut aeronav_decision,
) -> CallResult {
    let key = episode_key(episode)?;
    let view = types::image_arg(view, "view")?;
    let landmark_map = match landmark_map {
        Some(m) => Some(types::image_arg(m, "landmark_map")?),
        None => None,
    };
    let pose = types::read_plain(pose, "pose")?;
    // Checked here although the core checks it too: the core forgets a pending question once a
    // step gets past its own argument checks, and this keeps bad poses before that point.
    aeronav_core::navigator::Pose::from(pose).check("pose")?;
    types::check_out_ptr(out, "out")?;
    let size = std::ptr::read(std::ptr::addr_of!((*out).struct_size)) as usize;
    if size < DECISION_V1_SIZE {
        return Err(Failure::argument(format!(
            "out->struct_size: expected at least {DECISION_V1_SIZE} (set it to sizeof(aeronav_decision)), found {size}"
        )));
    }
    handles::with_episode(key, "episode", |slot| {
        if slot.episode.is_finished() {
            return Err(Failure::state(
                "episode: expected an episode that has not stopped, found a step after STOP (begin a new episode)",
            ));
        }
        let obs = Observation {
            view,
            pose: pose.into(),
            landmark_map,
        };
        let decision = slot.episode.step(&obs).inspect_err(|_| {
            // A failed re-decision has consumed the question in the core: nothing to answer now.
            slot.awaiting_answer = false;
        })?;
        out.write(fill_decision(slot, &decision));
        Ok(())
    })
}

/// Stores the decision's strings in the episode and describes them to C.
fn fill_decision(slot: &mut EpisodeSlot, d: &Decision) -> aeronav_decision {
    let nan = aeronav_pose {
        x: f64::NAN,
        y: f64::NAN,
        z: f64::NAN,
        yaw_deg: f64::NAN,
    };
    slot.question = None;
    slot.stop_reason = None;
    let (action, target) = match &d.action {
        Action::Move { target } => (AERONAV_ACTION_MOVE, (*target).into()),
        Action::Ask { question } => {
            slot.question = Some(to_cstring(question));
            (AERONAV_ACTION_ASK, nan)
        }
        Action::Stop { reason } => {
            slot.stop_reason = Some(to_cstring(reason));
            (AERONAV_ACTION_STOP, nan)
        }
    };
    slot.awaiting_answer = action == AERONAV_ACTION_ASK;
    slot.token = d.token.as_deref().map(to_cstring);
    slot.stage_names = d
        .timings
        .stages
        .iter()
        .map(|(s, _)| to_cstring(s))
        .collect();
    slot.timings = slot
        .stage_names
        .iter()
        .zip(&d.timings.stages)
        .map(|(name, (_, ms))| aeronav_timing {
            stage: name.as_ptr(),
            milliseconds: *ms,
        })
        .collect();
    let ptr_of = |s: &Option<CString>| s.as_ref().map_or(std::ptr::null(), |c| c.as_ptr());
    aeronav_decision {
        struct_size: DECISION_V1_SIZE as u32,
        action,
        step: d.step,
        target,
        question: ptr_of(&slot.question),
        stop_reason: ptr_of(&slot.stop_reason),
        token: ptr_of(&slot.token),
        progress: d.progress.unwrap_or(f32::NAN),
        stop_probability: d.stop_probability.unwrap_or(f32::NAN),
        ran_model: d.ran_model,
        total_ms: d.timings.total_ms,
        timings: if slot.timings.is_empty() {
            std::ptr::null()
        } else {
            slot.timings.as_ptr()
        },
        n_timings: slot.timings.len(),
    }
}

/// Decides at the current step from the host's nadir view and pose (AerialVLA; also CityNav while
/// it executes queued primitive actions, but a CityNav decision that runs the model needs
/// aeronav_episode_step_citynav()). After MOVE, fly to the target and call again with the new view
/// and pose; after ASK, answer (or not) and call again with the same view and pose.
///
/// Ownership: `view` (and its pixels) and `pose` are only read during the call. `*out` is the
/// caller's; the strings and timings it points to are owned by the episode (see aeronav_decision).
/// On failure `*out` is unchanged and the episode is as it was (or poisoned, after
/// AERONAV_ERR_PANIC).
///
/// Errors: AERONAV_ERR_INVALID_ARGUMENT (NULL or non-live `episode`, NULL `view`, `view->data`,
/// `pose` or `out`, `out->struct_size` too small), AERONAV_ERR_INVALID_INPUT (image size, stride or
/// buffer length inconsistent, a NaN or infinite pose field, a CityNav model step without landmark
/// map), AERONAV_ERR_STATE (a step after STOP; a poisoned episode), AERONAV_ERR_BUSY (another thread
/// is inside a call on this episode), AERONAV_ERR_RUNTIME (a graph failed), AERONAV_ERR_PLUGIN (a
/// plugin failed).
#[no_mangle]
pub unsafe extern "C" fn aeronav_episode_step(
    episode: *mut aeronav_episode,
    view: *const aeronav_image,
    pose: *const aeronav_pose,
    out: *mut aeronav_decision,
) -> aeronav_status {
    guard("aeronav_episode_step", || {
        step_impl(episode, view, None, pose, out)
    })
}

/// aeronav_episode_step() with CityNav's extra input: the landmark map the host renders (map in
/// pixels: landmarks, target, surroundings, explored area and current view), any size (it is
/// resized to the policy's input). The default bundle's policy was trained on egocentric maps: the
/// drone at the centre, its heading up, a point at distance d drawn at (d / range)^1/3 of the
/// half-side, range = the map region's diagonal, in flat colours (aeronav_world's landmap::palette,
/// no aerial photo), and a magenta (255, 0, 255) disc of radius 6 px (on a 240 px map) at the
/// centroid of the target seen so far (aeronav_sim::citynav_landmark_observation).
/// The AerialVLA pipeline ignores the map.
///
/// Ownership: as aeronav_episode_step(); `landmark_map` is only read during the call.
/// Errors: as aeronav_episode_step(), and AERONAV_ERR_INVALID_ARGUMENT for a NULL `landmark_map`,
/// AERONAV_ERR_INVALID_INPUT for an inconsistent one.
#[no_mangle]
pub unsafe extern "C" fn aeronav_episode_step_citynav(
    episode: *mut aeronav_episode,
    view: *const aeronav_image,
    landmark_map: *const aeronav_image,
    pose: *const aeronav_pose,
    out: *mut aeronav_decision,
) -> aeronav_status {
    guard("aeronav_episode_step_citynav", || {
        step_impl(episode, view, Some(landmark_map), pose, out)
    })
}

/// The commander's answer to the question of the last ASK decision; it joins the dialogue that the
/// next aeronav_episode_step*() (the same step deciding again) reads. At most one answer per ASK.
///
/// Ownership: `answer_utf8` is only read during the call (copied).
/// Errors: AERONAV_ERR_INVALID_ARGUMENT (NULL or non-live `episode`, NULL `answer_utf8`),
/// AERONAV_ERR_INVALID_INPUT (answer not UTF-8), AERONAV_ERR_STATE (no question pending: the last
/// decision was not ASK, or it has been answered already; a poisoned episode), AERONAV_ERR_BUSY.
#[no_mangle]
pub unsafe extern "C" fn aeronav_episode_answer(
    episode: *mut aeronav_episode,
    answer_utf8: *const c_char,
) -> aeronav_status {
    guard("aeronav_episode_answer", || {
        let key = episode_key(episode)?;
        let answer = types::utf8_arg(answer_utf8, "answer_utf8")?;
        handles::with_episode(key, "episode", |slot| {
            if !slot.awaiting_answer {
                return Err(Failure::state(
                    "episode: expected an answer right after an ASK decision, found no question pending",
                ));
            }
            slot.episode.answer(answer)?;
            slot.awaiting_answer = false;
            Ok(())
        })
    })
}

/// Everything the episode has recorded so far as one JSON object: `pipeline`, `instruction`,
/// `start`, `steps` (each step's `pose` and `decision`, with its timings) and `dialogue`
/// (`instruction` and the question/answer `turns`). Numbers the pipeline has none of are null.
///
/// Also works on an episode poisoned by an internal error (AERONAV_ERR_PANIC), so that what it
/// recorded before is never lost.
///
/// Ownership: `*out_json` is owned by the episode and valid until the next call on it.
/// Errors: AERONAV_ERR_INVALID_ARGUMENT (NULL or non-live `episode`, NULL `out_json`),
/// AERONAV_ERR_BUSY.
#[no_mangle]
pub unsafe extern "C" fn aeronav_episode_record_json(
    episode: *mut aeronav_episode,
    out_json: *mut *const c_char,
) -> aeronav_status {
    guard("aeronav_episode_record_json", || {
        let key = episode_key(episode)?;
        types::check_out_ptr(out_json, "out_json")?;
        handles::with_episode_record(key, "episode", |slot| {
            let json = serde_json::to_string(slot.episode.record()).map_err(|e| {
                Failure::new(AERONAV_ERR_PANIC, format!("serialising the record: {e}"))
            })?;
            let json = slot.record_json.insert(to_cstring(&json));
            out_json.write(json.as_ptr());
            Ok(())
        })
    })
}

/// A navigator: the loaded bundle (one ONNX Runtime session per graph) and plugin libraries.
/// Thread-safe: any number of threads may begin episodes from one navigator at the same time.
#[allow(non_camel_case_types)]
pub struct aeronav_navigator {
    _opaque: [u8; 0],
}

/// One navigation episode: its plugin instances, history, dialogue and record. Used by one thread
/// at a time (it may move between threads); a concurrent call returns AERONAV_ERR_BUSY.
#[allow(non_camel_case_types)]
pub struct aeronav_episode {
    _opaque: [u8; 0],
}

/// Test support, not part of the C ABI (nothing here is exported to C).
#[doc(hidden)]
pub mod testing {
    use super::*;

    /// Runs `f` while holding `episode` exactly as a call in progress on another thread would, so
    /// that tests can observe AERONAV_ERR_BUSY without depending on timing. `None` if the handle
    /// is not live or already held.
    pub fn while_episode_is_busy<R>(
        episode: *mut aeronav_episode,
        f: impl FnOnce() -> R,
    ) -> Option<R> {
        handles::with_episode(episode as usize, "episode", |_slot| Ok(f())).ok()
    }

    /// Poisons `episode` exactly as a panic inside a call on it does (the panic is caught here),
    /// so that tests can check what a host can still do with such an episode. `false` if the
    /// handle is not live or is in use.
    pub fn poison_episode(episode: *mut aeronav_episode) -> bool {
        std::panic::catch_unwind(|| {
            let _ = handles::with_episode(episode as usize, "episode", |_slot| -> CallResult {
                panic!("poisoned on purpose by a test")
            });
        })
        .is_err()
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use std::ffi::CStr;

    #[test]
    fn a_panic_in_a_body_becomes_a_status_and_a_message() {
        let s = guard("aeronav_test", || panic!("boom {}", 42));
        assert_eq!(s, AERONAV_ERR_PANIC);
        let msg = unsafe { CStr::from_ptr(aeronav_last_error()) }
            .to_str()
            .unwrap();
        assert_eq!(msg, "aeronav_test: internal error (panic): boom 42");
        assert_eq!(guard("aeronav_test", || Ok(())), AERONAV_OK);
        let msg = unsafe { CStr::from_ptr(aeronav_last_error()) }
            .to_str()
            .unwrap();
        assert_eq!(msg, "");
    }

    #[test]
    fn interior_nuls_do_not_lose_the_text() {
        assert_eq!(to_cstring("a\0b").to_str().unwrap(), "a\u{FFFD}b");
    }

    #[test]
    fn every_status_has_its_own_name_and_unknown_values_say_so() {
        let names: Vec<&str> = aeronav_status::ALL
            .iter()
            .map(|s| {
                unsafe { CStr::from_ptr(aeronav_status_name(*s as c_int)) }
                    .to_str()
                    .unwrap()
            })
            .collect();
        assert_eq!(names[0], "AERONAV_OK");
        assert_eq!(names[7], "AERONAV_ERR_BUSY");
        let mut unique = names.clone();
        unique.sort();
        unique.dedup();
        assert_eq!(unique.len(), names.len());
        for bad in [-1, 9, 1000] {
            let s = unsafe { CStr::from_ptr(aeronav_status_name(bad)) };
            assert_eq!(s.to_str().unwrap(), "unknown status");
        }
    }
}
