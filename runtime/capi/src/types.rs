//! The C structures of aeronav.h and their checked conversion from what a caller passes in.

use std::ffi::{c_char, CStr, OsStr};
use std::path::PathBuf;

use aeronav_core::image::ImageView;
use aeronav_core::navigator::{NavigatorOptions, PipelineKind, Pose};

use crate::status::{CallResult, Failure};

/// Which pipeline a navigator runs.
#[allow(non_camel_case_types)]
#[repr(C)]
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum aeronav_pipeline {
    /// The first pipeline the bundle's manifest lists (AerialVLA in the tiny and default bundles).
    AERONAV_PIPELINE_BUNDLE_DEFAULT = 0,
    /// Continuous waypoints, global map and STA history, progress heads, questions asked online.
    AERONAV_PIPELINE_AERIALVLA = 1,
    /// Landmark map, view and grouped-action history; discrete actions, one per step.
    AERONAV_PIPELINE_CITYNAV = 2,
}

pub use aeronav_pipeline::*;

/// What a decision asks the host to do.
#[allow(non_camel_case_types)]
#[repr(C)]
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum aeronav_action {
    /// Not a decision (never returned by a successful step).
    AERONAV_ACTION_NONE = 0,
    /// Fly to `target`, then call aeronav_episode_step() with the new view and pose.
    AERONAV_ACTION_MOVE = 1,
    /// Answer `question` with aeronav_episode_answer() (or not), then step again with the same
    /// observation: the same step decides again and cannot ask a second time.
    AERONAV_ACTION_ASK = 2,
    /// The episode is over; `stop_reason` says why. Further steps fail with AERONAV_ERR_STATE.
    AERONAV_ACTION_STOP = 3,
}

pub use aeronav_action::*;

/// Options for aeronav_navigator_new(). Get one from aeronav_default_params() and change fields;
/// do not fill one from scratch, so that fields added later keep their defaults.
#[allow(non_camel_case_types)]
#[repr(C)]
#[derive(Debug, Clone, Copy)]
pub struct aeronav_params {
    /// sizeof(aeronav_params) as the caller was compiled; set by aeronav_default_params(). The
    /// library refuses a size below its first version's and ignores fields it does not know.
    pub struct_size: u32,
    /// The pipeline to run (AERONAV_PIPELINE_BUNDLE_DEFAULT: the manifest's first).
    pub pipeline: aeronav_pipeline,
    /// Path of libonnxruntime.so; NULL searches AERONAV_ORT_LIB, the set-up cache
    /// (~/.cache/aeronav/onnxruntime/1.31.1/) and the running executable's directory. Copied.
    pub ort_library_path: *const c_char,
    /// Extra plugin directories, colon-separated, searched after the bundle directory, the running
    /// executable's directory and AERONAV_PLUGIN_PATH; NULL or "" adds none. Copied.
    pub plugin_dir: *const c_char,
    /// Graph variants instead of the manifest's choice, as "role=variant" pairs separated by
    /// commas (e.g. "decoder=q4,vision=dinov2_vits14"; "decoder=base" is the role's own graph in
    /// the manifest's graphs); NULL or "" keeps the manifest's. Copied.
    pub variants: *const c_char,
    /// ONNX Runtime intra-op threads for every graph; 0 keeps the bundle's setting (with which
    /// CityNav encodes its two images side by side, one thread each). Negative is
    /// AERONAV_ERR_INVALID_ARGUMENT.
    pub intra_op_threads: i32,
    /// Whether the navigator may ask questions (true by default; set false when no one can answer).
    /// Asking also needs a bundle with a decoder graph.
    pub ask_enabled: bool,
    /// 1 (default): the navigator may end an episode with STOP; 0: it never stops by itself and
    /// only the pipeline's step limit ends an episode (soaks, hosts that land the drone
    /// themselves). Other values are AERONAV_ERR_INVALID_ARGUMENT. Added after the first version
    /// (an int32_t, so that it lies beyond that version's struct_size): callers whose
    /// struct_size does not cover it get 1.
    pub may_stop: i32,
}

/// The size of the first published aeronav_params (everything before `may_stop`); smaller
/// struct_size values are refused.
pub(crate) const PARAMS_V1_SIZE: usize = std::mem::offset_of!(aeronav_params, may_stop);

impl aeronav_params {
    pub(crate) fn defaults() -> aeronav_params {
        let o = NavigatorOptions::default();
        aeronav_params {
            struct_size: std::mem::size_of::<aeronav_params>() as u32,
            pipeline: AERONAV_PIPELINE_BUNDLE_DEFAULT,
            ort_library_path: std::ptr::null(),
            plugin_dir: std::ptr::null(),
            variants: std::ptr::null(),
            intra_op_threads: 0,
            ask_enabled: o.ask,
            may_stop: i32::from(o.may_stop),
        }
    }
}

/// A position in metres (x east, y north, z up) and a compass heading in degrees (0 = north,
/// 90 = east). Every field must be finite.
#[allow(non_camel_case_types)]
#[repr(C)]
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct aeronav_pose {
    pub x: f64,
    pub y: f64,
    pub z: f64,
    pub yaw_deg: f64,
}

impl From<aeronav_pose> for Pose {
    fn from(p: aeronav_pose) -> Pose {
        Pose::new(p.x, p.y, p.z, p.yaw_deg)
    }
}

impl From<Pose> for aeronav_pose {
    fn from(p: Pose) -> aeronav_pose {
        aeronav_pose {
            x: p.x,
            y: p.y,
            z: p.z,
            yaw_deg: p.yaw_deg,
        }
    }
}

/// A borrowed RGB8 image: `height` rows of `stride` bytes each, every row starting with `width`
/// pixels of 3 bytes (R, G, B). For the nadir view, row 0 is the edge ahead (the heading).
/// The library only reads it during the call.
#[allow(non_camel_case_types)]
#[repr(C)]
#[derive(Debug, Clone, Copy)]
pub struct aeronav_image {
    /// First byte of row 0.
    pub data: *const u8,
    /// Bytes readable at `data`: at least stride * (height - 1) + 3 * width.
    pub size: usize,
    pub width: usize,
    pub height: usize,
    /// Bytes from the start of one row to the next: at least 3 * width.
    pub stride: usize,
}

/// One stage of a decision's timing breakdown.
#[allow(non_camel_case_types)]
#[repr(C)]
#[derive(Debug, Clone, Copy)]
pub struct aeronav_timing {
    /// Stage name (e.g. "vision", "policy", "decoder"); owned by the episode.
    pub stage: *const c_char,
    pub milliseconds: f64,
}

/// What the navigator decided at a step. The caller owns the structure and sets struct_size
/// (`aeronav_decision d = { .struct_size = sizeof d };`); the strings and the timings array it
/// receives are owned by the episode and stay valid until the next aeronav_episode_step*(),
/// aeronav_episode_answer() or aeronav_episode_free() on that episode.
#[allow(non_camel_case_types)]
#[repr(C)]
#[derive(Debug, Clone, Copy)]
pub struct aeronav_decision {
    /// sizeof(aeronav_decision) as the caller was compiled; the library writes no more than that
    /// and refuses a size below its first version's.
    pub struct_size: u32,
    pub action: aeronav_action,
    /// The world step this decision belongs to (0-based); a re-decision after ASK keeps it.
    pub step: usize,
    /// MOVE: the pose to fly to. Otherwise every field is NaN.
    pub target: aeronav_pose,
    /// ASK: the question (UTF-8). Otherwise NULL.
    pub question: *const c_char,
    /// STOP: why the episode ended (e.g. "stop head", "maximum steps"). Otherwise NULL.
    pub stop_reason: *const c_char,
    /// CityNav: the action token the policy chose (e.g. "[Forward x2]"); NULL when none.
    pub token: *const c_char,
    /// Estimated progress towards the goal in [0, 1]; NaN when the pipeline has none (CityNav).
    pub progress: f32,
    /// Estimated probability that the drone should stop here; NaN when the pipeline has none.
    pub stop_probability: f32,
    /// Whether this decision ran the model (CityNav executes queued primitive actions without it).
    pub ran_model: bool,
    /// Wall-clock milliseconds of the whole decision.
    pub total_ms: f64,
    /// Milliseconds per stage, in the order the stages ran; `n_timings` entries.
    pub timings: *const aeronav_timing,
    pub n_timings: usize,
}

pub(crate) const DECISION_V1_SIZE: usize = std::mem::size_of::<aeronav_decision>();

pub(crate) fn check_out_ptr<T>(p: *const T, what: &str) -> CallResult {
    if p.is_null() {
        return Err(Failure::argument(format!(
            "{what}: expected a pointer, found NULL"
        )));
    }
    if !p.is_aligned() {
        return Err(Failure::argument(format!(
            "{what}: expected a pointer aligned to {} bytes, found {p:p}",
            std::mem::align_of::<T>()
        )));
    }
    Ok(())
}

/// Reads a struct that holds only integers, floats and pointers (every bit pattern valid).
///
/// # Safety
/// `p` must be null or point to a readable `T`.
pub(crate) unsafe fn read_plain<T: Copy>(p: *const T, what: &str) -> CallResult<T> {
    check_out_ptr(p, what)?;
    Ok(std::ptr::read(p))
}

/// A NUL-terminated UTF-8 argument.
///
/// # Safety
/// `p` must be null or point to a NUL-terminated string that outlives `'a`.
pub(crate) unsafe fn utf8_arg<'a>(p: *const c_char, what: &str) -> CallResult<&'a str> {
    if p.is_null() {
        return Err(Failure::argument(format!(
            "{what}: expected a NUL-terminated UTF-8 string, found NULL"
        )));
    }
    let bytes = CStr::from_ptr(p).to_bytes();
    std::str::from_utf8(bytes).map_err(|e| {
        Failure::input(format!(
            "{what}: expected UTF-8 text, found an invalid byte sequence at byte {} of {}",
            e.valid_up_to(),
            bytes.len()
        ))
    })
}

/// A required path: any bytes (Linux paths need not be UTF-8).
///
/// # Safety
/// `p` must point to a NUL-terminated string.
pub(crate) unsafe fn path_arg(p: *const c_char) -> PathBuf {
    PathBuf::from(os_str_from_bytes(CStr::from_ptr(p).to_bytes()))
}

/// An optional path-like string: NULL or "" is `None`; any bytes are accepted (Linux paths need
/// not be UTF-8).
unsafe fn os_arg<'a>(p: *const c_char) -> Option<&'a OsStr> {
    if p.is_null() {
        return None;
    }
    let bytes = CStr::from_ptr(p).to_bytes();
    if bytes.is_empty() {
        return None;
    }
    Some(os_str_from_bytes(bytes))
}

#[cfg(unix)]
fn os_str_from_bytes(bytes: &[u8]) -> &OsStr {
    std::os::unix::ffi::OsStrExt::from_bytes(bytes)
}

#[cfg(not(unix))]
fn os_str_from_bytes(bytes: &[u8]) -> &OsStr {
    // Only Unix paths can be arbitrary bytes; elsewhere non-UTF-8 is replaced, then refused by the OS.
    OsStr::new(std::str::from_utf8(bytes).unwrap_or("\u{FFFD}"))
}

/// Converts the caller's parameters into navigator options, field by field so that a bad enum
/// value or bool byte is an error rather than an invalid Rust value.
///
/// # Safety
/// `p` must be null or point to at least `struct_size` readable bytes laid out as aeronav_params.
pub(crate) unsafe fn navigator_options(p: *const aeronav_params) -> CallResult<NavigatorOptions> {
    check_out_ptr(p, "params")?;
    let size = std::ptr::read(std::ptr::addr_of!((*p).struct_size)) as usize;
    if size < PARAMS_V1_SIZE {
        return Err(Failure::argument(format!(
            "params->struct_size: expected at least {PARAMS_V1_SIZE} (sizeof(aeronav_params); start from aeronav_default_params()), found {size}"
        )));
    }
    let pipeline_raw = std::ptr::read(std::ptr::addr_of!((*p).pipeline) as *const u32);
    let pipeline = match pipeline_raw {
        0 => None,
        1 => Some(PipelineKind::AerialVla),
        2 => Some(PipelineKind::CityNav),
        v => {
            return Err(Failure::argument(format!(
            "params->pipeline: expected AERONAV_PIPELINE_BUNDLE_DEFAULT (0), _AERIALVLA (1) or _CITYNAV (2), found {v}"
        )))
        }
    };
    let ask_raw = std::ptr::read(std::ptr::addr_of!((*p).ask_enabled) as *const u8);
    let ask = match ask_raw {
        0 => false,
        1 => true,
        v => {
            return Err(Failure::argument(format!(
                "params->ask_enabled: expected false (0) or true (1), found {v}"
            )))
        }
    };
    let may_stop = if size >= std::mem::offset_of!(aeronav_params, may_stop) + 4 {
        match std::ptr::read(std::ptr::addr_of!((*p).may_stop)) {
            0 => false,
            1 => true,
            v => {
                return Err(Failure::argument(format!(
                    "params->may_stop: expected 0 or 1, found {v}"
                )))
            }
        }
    } else {
        NavigatorOptions::default().may_stop
    };
    let threads = std::ptr::read(std::ptr::addr_of!((*p).intra_op_threads));
    if threads < 0 {
        return Err(Failure::argument(format!(
            "params->intra_op_threads: expected 0 (bundle's setting) or a positive count, found {threads}"
        )));
    }
    let ort = os_arg(std::ptr::read(std::ptr::addr_of!((*p).ort_library_path)));
    let plugin_dirs: Vec<PathBuf> = os_arg(std::ptr::read(std::ptr::addr_of!((*p).plugin_dir)))
        .map(|s| {
            std::env::split_paths(s)
                .filter(|d| !d.as_os_str().is_empty())
                .collect()
        })
        .unwrap_or_default();
    let variants_ptr = std::ptr::read(std::ptr::addr_of!((*p).variants));
    let mut options = NavigatorOptions {
        pipeline,
        ask,
        may_stop,
        plugin_dirs,
        ..NavigatorOptions::default()
    };
    options.load.ort_library = ort.map(PathBuf::from);
    options.load.intra_threads = (threads > 0).then_some(threads as usize);
    if !variants_ptr.is_null() {
        let text = utf8_arg(variants_ptr, "params->variants")?;
        for pair in text.split(',').map(str::trim).filter(|s| !s.is_empty()) {
            match pair.split_once('=') {
                Some((role, variant)) if !role.trim().is_empty() && !variant.trim().is_empty() => {
                    options
                        .load
                        .variants
                        .insert(role.trim().to_string(), variant.trim().to_string());
                }
                _ => {
                    return Err(Failure::argument(format!(
                    "params->variants: expected comma-separated role=variant pairs, found `{pair}`"
                )))
                }
            }
        }
    }
    Ok(options)
}

/// Checks the image description and borrows its pixels for the call.
///
/// # Safety
/// `p` must be null or point to an aeronav_image whose `data` has `size` readable bytes for `'a`.
pub(crate) unsafe fn image_arg<'a>(
    p: *const aeronav_image,
    what: &str,
) -> CallResult<ImageView<'a>> {
    let img = read_plain(p, what)?;
    if img.data.is_null() {
        return Err(Failure::argument(format!(
            "{what}->data: expected a pointer to the pixels, found NULL"
        )));
    }
    if img.size > isize::MAX as usize {
        return Err(Failure::input(format!(
            "{what}->size: expected at most {} bytes, found {}",
            isize::MAX,
            img.size
        )));
    }
    // The core checks the geometry too; doing it with overflow checks first keeps absurd sizes
    // from wrapping around in its arithmetic.
    let need = img
        .width
        .checked_mul(3)
        .filter(|_| img.height > 0)
        .and_then(|row| {
            img.stride
                .checked_mul(img.height - 1)
                .and_then(|r| r.checked_add(row))
        });
    if need.is_none() && img.height > 0 {
        return Err(Failure::input(format!(
            "{what}: expected a geometry whose byte count fits in memory, found {}×{} with stride {}",
            img.width, img.height, img.stride
        )));
    }
    let data = std::slice::from_raw_parts(img.data, img.size);
    ImageView::new(img.width, img.height, img.stride, data)
        .map_err(|e| Failure::input(format!("{what}: {e}")))
}
