//! The checks behind aeronav's fuzz targets. Each `check_*` function takes one fuzzer input, runs
//! it through a parser or validator of the real crates and panics only when that code misbehaves:
//! it panicked itself, returned an error that does not say where the problem is, or broke a
//! property that must hold for every input it accepts (a parse that does not survive its own
//! writer, a compression that does not expand back). The files under `fuzz_targets/` are one line
//! each, so a new target is a new function here, a `[[bin]]` in Cargo.toml and a seed folder.

use std::collections::BTreeMap;
use std::path::Path;

/// `aeronav_core::manifest::Manifest::parse`.
pub fn check_manifest(data: &[u8]) {
    use aeronav_core::manifest::Manifest;
    // `Manifest::read` rejects non-UTF-8 files before parsing (read_to_string), so the parser only
    // ever sees text.
    let Ok(text) = std::str::from_utf8(data) else {
        return;
    };
    let bundle = Path::new("fuzz-bundle");
    let manifest = match Manifest::parse(bundle, text) {
        Ok(m) => m,
        Err(e) => {
            let message = e.to_string();
            assert!(
                message.contains("fuzz-bundle") && message.contains("manifest.json"),
                "the error does not name the bundle and file: {message}"
            );
            return;
        }
    };
    // What the runtime accepted, written back, must be accepted again and mean the same thing.
    let written = serde_json::to_string(&manifest).expect("a parsed manifest serialises");
    let reread = Manifest::parse(bundle, &written)
        .unwrap_or_else(|e| panic!("a parsed manifest does not re-parse: {e}\n{written}"));
    assert_eq!(
        serde_json::to_value(&manifest).unwrap(),
        serde_json::to_value(&reread).unwrap(),
        "the manifest changed on a write/read round trip"
    );
    // Role lookups under the manifest's own selection and under every variant name it offers.
    let none = BTreeMap::new();
    let roles: Vec<&String> = manifest
        .graphs
        .keys()
        .chain(manifest.variants.keys())
        .collect();
    for role in &roles {
        let _ = manifest.graph_for(role, &none);
    }
    for (role, variants) in &manifest.variants {
        for name in variants.keys() {
            let pick = BTreeMap::from([(role.clone(), name.clone())]);
            let (variant, spec) = manifest
                .graph_for(role, &pick)
                .expect("an explicitly chosen, existing variant is found");
            assert_eq!(variant, Some(name.as_str()));
            assert!(std::ptr::eq(spec, &variants[name]));
        }
    }
}

/// `aeronav_world::parse_episodes` (what `load_episodes` runs on a file's text).
pub fn check_episodes(data: &[u8]) {
    let Ok(text) = std::str::from_utf8(data) else {
        return;
    };
    let episodes = match aeronav_world::parse_episodes(text, "fuzz.json") {
        Ok(e) => e,
        Err(e) => {
            let message = e.to_string();
            assert!(
                message.starts_with("fuzz.json: "),
                "the error does not name the file: {message}"
            );
            // A syntax or type error names its position; the only other failures are the
            // format/version check on a document that parsed.
            assert!(
                message.contains(" line ") || message.contains("expected format"),
                "the error does not say where: {message}"
            );
            return;
        }
    };
    // save_episodes' writer and this reader must agree on every accepted file.
    let file = aeronav_world::episode::EpisodeFile::new(episodes.clone());
    let written = serde_json::to_string_pretty(&file).expect("accepted episodes serialise");
    let reread = aeronav_world::parse_episodes(&written, "rewritten.json")
        .unwrap_or_else(|e| panic!("accepted episodes do not re-parse: {e}\n{written}"));
    assert_eq!(
        reread, episodes,
        "episodes changed on a write/read round trip"
    );
    for episode in &episodes {
        let _ = episode.goal_side();
        let _ = episode.world_seed();
    }
}

/// `aeronav_world::metrics_io::{evaluate_jsonl, table_jsonl}` under every convention.
pub fn check_trajectories(data: &[u8]) {
    use aeronav_world::metrics::CityNavConvention;
    use aeronav_world::metrics_io::{evaluate_jsonl, table_jsonl, Convention};
    let Ok(text) = std::str::from_utf8(data) else {
        return;
    };
    let lines = text.lines().count();
    for convention in [
        Convention::Avdn,
        Convention::CityNav(CityNavConvention::Vlnce),
        Convention::CityNav(CityNavConvention::GoalPredictor),
    ] {
        match evaluate_jsonl(text, convention, true) {
            Ok(report) => {
                let v: serde_json::Value = serde_json::from_str(&report)
                    .unwrap_or_else(|e| panic!("the report is not JSON ({e}): {report}"));
                assert_eq!(
                    v["episodes"].as_u64(),
                    Some(lines as u64),
                    "every line is one episode: {report}"
                );
                for key in ["SR", "OSR"] {
                    let rate = v[key].as_f64().expect("rates are numbers");
                    assert!((0.0..=100.0).contains(&rate), "{key} = {rate}");
                }
                let _ = table_jsonl(text, convention, "fuzz").expect("a scored file tabulates");
            }
            Err(e) => check_line_error(&e, lines),
        }
        if let Err(e) = table_jsonl(text, convention, "fuzz") {
            check_line_error(&e, lines);
        }
    }
}

fn check_line_error(e: &aeronav_world::WorldError, lines: usize) {
    match e {
        aeronav_world::WorldError::MetricsLine { line, field, .. } => {
            assert!(*line <= lines, "line {line} of a {lines}-line text: {e}");
            assert!(!field.is_empty(), "the error names no field: {e}");
        }
        other => panic!("a trajectory error that names no line: {other}"),
    }
}

/// `aeronav_action_grouping::vocab::Vocabulary::{parse, compress, expand, render}`.
///
/// Input layout (easy to write seeds for): byte 0 picks the fallback token, byte 1 the number of
/// composites k (mod 13), then k (primitive, repeat) byte pairs, then the decoded text up to a NUL
/// byte (invalid UTF-8 is replaced), then one byte per primitive of the sequence to compress.
pub fn check_action_tokens(data: &[u8]) {
    use aeronav_action_grouping::vocab::{OnInvalid, Primitive, Vocabulary};
    let (&fallback, rest) = data.split_first().unwrap_or((&0, &[]));
    let (&count, mut rest) = rest.split_first().unwrap_or((&0, &[]));
    // The configuration rules of GroupingConfig::from_json: FORWARD..DOWN, repeat 2..=64, no
    // pair twice.
    let mut composites: Vec<(Primitive, u32)> = Vec::new();
    for _ in 0..count % 13 {
        let [p, r, ref tail @ ..] = *rest else { break };
        rest = tail;
        let pair = (Primitive::ALL[1 + p as usize % 5], 2 + r as u32 % 63);
        if !composites.contains(&pair) {
            composites.push(pair);
        }
    }
    let (text, primitive_bytes) = match rest.iter().position(|&b| b == 0) {
        Some(nul) => (&rest[..nul], &rest[nul + 1..]),
        None => (rest, &[][..]),
    };
    let text = String::from_utf8_lossy(text);
    let vocab = Vocabulary::new(&composites);
    let fallback = fallback as usize % vocab.len();

    let strict = vocab.parse(&text, OnInvalid::Error, fallback);
    let repair = vocab
        .parse(&text, OnInvalid::Repair, fallback)
        .expect("repair mode never fails");
    assert!(
        !repair.tokens.is_empty(),
        "repair yields at least one token"
    );
    assert!(repair.tokens.iter().all(|&t| t < vocab.len()));
    match &strict {
        Ok(parsed) => {
            assert!(!parsed.tokens.is_empty() && !parsed.repaired);
            assert!(parsed.tokens.iter().all(|&t| t < vocab.len()));
            // Clean text needs no repair and both modes read it alike.
            assert_eq!(
                (&repair.tokens, repair.repaired),
                (&parsed.tokens, false),
                "strict and repair disagree on {:?}",
                text
            );
        }
        Err(e) => assert!(
            e.message.contains("allowed tokens"),
            "a strict error lists the allowed tokens: {}",
            e.message
        ),
    }
    // Rendering any parse gives text that parses strictly to the same tokens.
    let rendered = vocab.render(&repair.tokens);
    let back = vocab
        .parse(&rendered, OnInvalid::Error, fallback)
        .unwrap_or_else(|e| panic!("rendered tokens {rendered:?} do not parse: {e}"));
    assert_eq!(back.tokens, repair.tokens);

    // expand(compress(p)) == p, and grouping never needs more tokens than primitives.
    let primitives: Vec<Primitive> = primitive_bytes
        .iter()
        .map(|&b| Primitive::ALL[b as usize % 6])
        .collect();
    let compressed = vocab.compress(&primitives);
    assert!(compressed.len() <= primitives.len());
    assert!(compressed.iter().all(|&t| t < vocab.len()));
    assert_eq!(
        vocab.expand(&compressed),
        primitives,
        "expand(compress(p)) != p"
    );
    // Compressing an expansion never needs more tokens than the expansion was made of.
    let expanded = vocab.expand(&repair.tokens);
    assert!(vocab.compress(&expanded).len() <= repair.tokens.len());
}

/// `aeronav_core::npy::parse_npy`.
pub fn check_npy(data: &[u8]) {
    use aeronav_core::npy::parse_npy;
    match parse_npy(Path::new("fuzz.npy"), data) {
        Ok(array) => {
            let product = array
                .shape
                .iter()
                .try_fold(1usize, |acc, &d| acc.checked_mul(d));
            assert_eq!(
                product,
                Some(array.len()),
                "shape {:?} does not match the {} elements read",
                array.shape,
                array.len()
            );
        }
        Err(e) => {
            let message = e.to_string();
            assert!(
                message.contains("fuzz.npy"),
                "the error does not name the file: {message}"
            );
        }
    }
}

/// Reads bytes from the front of a fuzzer input; past the end it reads zeros.
struct Reader<'a>(&'a [u8]);

impl<'a> Reader<'a> {
    fn byte(&mut self) -> u8 {
        let (&b, rest) = self.0.split_first().unwrap_or((&0, &[]));
        self.0 = rest;
        b
    }

    fn u64(&mut self) -> u64 {
        u64::from_le_bytes(std::array::from_fn(|_| self.byte()))
    }

    /// An extent: one byte below 0x80 is itself (small shapes are easy to reach); any other byte
    /// is followed by the full 8-byte little-endian value (negative and huge extents).
    fn extent(&mut self) -> i64 {
        match self.byte() {
            b if b < 0x80 => b as i64,
            _ => self.u64() as i64,
        }
    }

    fn until_nul(&mut self) -> &'a [u8] {
        let end = self.0.iter().position(|&b| b == 0).unwrap_or(self.0.len());
        let (head, tail) = self.0.split_at(end);
        self.0 = tail.get(1..).unwrap_or(&[]);
        head
    }
}

/// `aeronav_plugin_abi::TensorView::{from_raw, from_slice, as_slice, expect}`: a raw
/// `aeronav_tensor` as an untrusted plugin could fill it, over a buffer the fuzzer also controls.
///
/// Input layout: dtype code, ndim, flags (bit 0: null data pointer, bit 1: null shape pointer),
/// data offset into the buffer (misaligned pointers included), byte_len (8 bytes LE), min(ndim, 8)
/// extents (see `Reader::extent`), the name up to a NUL byte, the number of extents of a
/// `from_slice` shape (mod 10) and those extents, then the data buffer.
pub fn check_tensor_view(data: &[u8]) {
    use aeronav_plugin_abi::{ffi, DType, Dim, TensorView, MAX_NDIM};
    let mut r = Reader(data);
    let dtype = r.byte() as u32;
    let ndim = r.byte() as u32;
    let flags = r.byte();
    let (null_data, null_shape) = (flags & 1 != 0, flags & 2 != 0);
    let offset = r.byte() as usize;
    let claimed_len = r.u64();
    let mut shape = [0i64; MAX_NDIM];
    for slot in shape.iter_mut().take(ndim as usize) {
        *slot = r.extent();
    }
    let mut name = r.until_nul().to_vec();
    let slice_ndim = r.byte() % 10;
    let slice_shape: Vec<usize> = (0..slice_ndim).map(|_| r.extent() as usize).collect();
    let buffer = r.0;

    // The buffer is copied into u64 storage so that offset 0 is 8-aligned and every other
    // alignment can be reached through `offset`.
    let mut storage = vec![0u64; buffer.len().div_ceil(8) + 1];
    // SAFETY: u64 storage viewed as bytes; every bit pattern is valid for both.
    let bytes: &mut [u8] = unsafe {
        std::slice::from_raw_parts_mut(storage.as_mut_ptr() as *mut u8, storage.len() * 8)
    };
    bytes[..buffer.len()].copy_from_slice(buffer);
    let offset = offset.min(bytes.len());
    let available = (bytes.len() - offset) as u64;
    // The safety contract of from_raw: the pointers are valid for what the fields claim. Lengths
    // past the buffer are therefore clamped into it, or kept as they are when no data pointer is
    // passed (a null pointer with a non-zero length must be rejected, not read).
    let byte_len = if null_data {
        claimed_len
    } else {
        claimed_len % (available + 1)
    };
    name.push(0);
    let raw = ffi::Tensor {
        name: name.as_ptr() as *const std::ffi::c_char,
        dtype,
        ndim,
        shape: if null_shape {
            std::ptr::null()
        } else {
            shape.as_ptr()
        },
        data: if null_data {
            std::ptr::null()
        } else {
            bytes[offset..].as_ptr() as *const std::ffi::c_void
        },
        byte_len,
    };
    // SAFETY: name is NUL-terminated; shape holds MAX_NDIM extents and from_raw reads at most
    // that many (it rejects a larger ndim first); data, when non-null, is valid for byte_len
    // bytes by construction above.
    match unsafe { TensorView::from_raw(&raw) } {
        Ok(view) => {
            assert_eq!(view.bytes().len() as u64, raw.byte_len);
            let count = view
                .shape
                .element_count()
                .expect("an accepted shape does not overflow");
            assert_eq!(view.element_count(), count);
            assert_eq!(count * view.dtype.size(), view.bytes().len());
            let any = vec![Dim::Any; view.shape.ndim()];
            // Exactly one typed view succeeds: the one of the tensor's dtype.
            let typed = [
                view.as_slice::<u8>().map(|s| s.len()).ok(),
                view.as_slice::<f32>().map(|s| s.len()).ok(),
                view.as_slice::<f64>().map(|s| s.len()).ok(),
                view.as_slice::<i32>().map(|s| s.len()).ok(),
                view.as_slice::<i64>().map(|s| s.len()).ok(),
            ];
            let ok: Vec<usize> = typed.iter().flatten().copied().collect();
            assert_eq!(
                ok,
                vec![count],
                "typed views of a {} tensor",
                view.describe()
            );
            let sum: f64 = match view.dtype {
                DType::U8 => view
                    .expect::<u8>(&any)
                    .unwrap()
                    .iter()
                    .map(|&v| v as f64)
                    .sum(),
                DType::F32 => view
                    .expect::<f32>(&any)
                    .unwrap()
                    .iter()
                    .map(|&v| v as f64)
                    .sum(),
                DType::F64 => view.expect::<f64>(&any).unwrap().iter().sum(),
                DType::I32 => view
                    .expect::<i32>(&any)
                    .unwrap()
                    .iter()
                    .map(|&v| v as f64)
                    .sum(),
                DType::I64 => view
                    .expect::<i64>(&any)
                    .unwrap()
                    .iter()
                    .map(|&v| v as f64)
                    .sum(),
            };
            std::hint::black_box(sum);
        }
        Err((_, problem)) => {
            let _ = problem.to_string();
        }
    }

    // from_slice on the host side: any shape against any slice length.
    let floats: Vec<f32> = buffer
        .chunks_exact(4)
        .map(|c| f32::from_le_bytes(c.try_into().unwrap()))
        .collect();
    name.pop();
    let name = String::from_utf8_lossy(&name).into_owned();
    match TensorView::from_slice::<f32>(&name, &slice_shape, &floats) {
        Ok(view) => {
            assert_eq!(view.element_count(), floats.len());
            assert_eq!(view.shape.dims(), &slice_shape[..]);
            assert_eq!(view.as_slice::<f32>().unwrap().len(), floats.len());
        }
        Err(problem) => {
            let _ = problem.to_string();
        }
    }
}

/// The C ABI's step input (`aeronav_episode_step` / `aeronav_episode_step_citynav` of aeronav.h):
/// an `aeronav_image` as a careless host could fill it (any width, height, stride and claimed
/// size, a null data pointer) over a pixel buffer the fuzzer controls, any pose bits (NaN and
/// infinities included), null pose / out / episode pointers. The episode handle is a pointer that
/// was never returned by `aeronav_episode_begin`, so every argument check runs (they all come
/// before the handle lookup) without a bundle or ONNX Runtime; an input accepted by those checks
/// is then resized and normalised exactly as a vision graph's input would be
/// (`aeronav_core::image::preprocess_into`).
///
/// Checked: the status is the one the argument rules give (an independent model of them below) and
/// the thread's message names the function and the offending argument or field; nothing panics
/// and nothing reads outside the buffer (AddressSanitizer); preprocessing an accepted image gives
/// exactly width × height × 3 values, each within the normalised range of 0..=255.
///
/// Input layout: flags (bit 0: the CityNav variant with the same image as landmark map, bit 1:
/// null data pointer, bit 2: null pose, bit 3: null out, bit 4: null episode), width, height and
/// stride (see `Reader::extent`), the claimed size (`Reader::extent`, capped at the buffer's real
/// length because a host that lies about readable bytes is outside any library's reach; 0xff as
/// its first byte claims more than isize::MAX), the four pose fields as raw f64 bits, the
/// preprocessing size (two bytes, 1..=16 each) and filter (one byte), then the pixels.
pub fn check_capi_step(data: &[u8]) {
    use aeronav::{
        aeronav_decision, aeronav_episode, aeronav_episode_step, aeronav_episode_step_citynav,
        aeronav_image, aeronav_last_error, aeronav_pose, aeronav_status,
        AERONAV_ERR_INVALID_ARGUMENT, AERONAV_ERR_INVALID_INPUT,
    };
    use aeronav_core::image::{preprocess_into, ImageView};
    use aeronav_core::manifest::{ImagePreprocess, ResizeFilter};
    use std::ffi::CStr;

    let mut r = Reader(data);
    let flags = r.byte();
    let (citynav, null_data, null_pose, null_out, null_episode) = (
        flags & 1 != 0,
        flags & 2 != 0,
        flags & 4 != 0,
        flags & 8 != 0,
        flags & 16 != 0,
    );
    let width = r.extent() as usize;
    let height = r.extent() as usize;
    let stride = r.extent() as usize;
    let huge_size = r.0.first() == Some(&0xff);
    let claimed = r.extent() as usize;
    let pose = aeronav_pose {
        x: f64::from_bits(r.u64()),
        y: f64::from_bits(r.u64()),
        z: f64::from_bits(r.u64()),
        yaw_deg: f64::from_bits(r.u64()),
    };
    let (pp_w, pp_h) = (1 + r.byte() as u32 % 16, 1 + r.byte() as u32 % 16);
    let filter = if r.byte() & 1 == 0 {
        ResizeFilter::Bilinear
    } else {
        ResizeFilter::Nearest
    };
    let pixels = r.0;
    let size = if huge_size {
        usize::MAX
    } else {
        claimed.min(pixels.len())
    };
    // A non-null pointer even for an empty buffer, as a host would pass.
    let backing = [0u8; 1];
    let base = if pixels.is_empty() {
        backing.as_ptr()
    } else {
        pixels.as_ptr()
    };
    let image = aeronav_image {
        data: if null_data { std::ptr::null() } else { base },
        size,
        width,
        height,
        stride,
    };

    // The argument rules of aeronav_episode_step, in the order the library applies them.
    let geometry_ok = width > 0
        && height > 0
        && width
            .checked_mul(3)
            .filter(|&row| stride >= row)
            .and_then(|row| stride.checked_mul(height - 1)?.checked_add(row))
            .is_some_and(|need| need <= size && size <= isize::MAX as usize);
    let bad_field = [
        ("x", pose.x),
        ("y", pose.y),
        ("z", pose.z),
        ("yaw_deg", pose.yaw_deg),
    ]
    .into_iter()
    .find(|(_, v)| !v.is_finite())
    .map(|(name, _)| name);
    let (expected, fragment): (aeronav_status, String) = if null_episode {
        (AERONAV_ERR_INVALID_ARGUMENT, "episode".into())
    } else if null_data {
        (AERONAV_ERR_INVALID_ARGUMENT, "view->data".into())
    } else if !geometry_ok {
        (AERONAV_ERR_INVALID_INPUT, "view".into())
    } else if null_pose {
        (AERONAV_ERR_INVALID_ARGUMENT, "pose".into())
    } else if let Some(field) = bad_field {
        (AERONAV_ERR_INVALID_INPUT, format!("pose.{field}"))
    } else if null_out {
        (AERONAV_ERR_INVALID_ARGUMENT, "out".into())
    } else {
        (
            AERONAV_ERR_INVALID_ARGUMENT,
            "episode: expected a live aeronav_episode".into(),
        )
    };

    // Never returned by aeronav_episode_begin: the registry cannot hold a stack address.
    let mut not_an_episode = 0u64;
    let episode = if null_episode {
        std::ptr::null_mut()
    } else {
        &mut not_an_episode as *mut u64 as *mut aeronav_episode
    };
    // SAFETY: all-zero is a valid aeronav_decision (null pointers, zero numbers); struct_size is
    // then set as a C caller sets it.
    let mut decision: aeronav_decision = unsafe { std::mem::zeroed() };
    decision.struct_size = std::mem::size_of::<aeronav_decision>() as u32;
    let out = if null_out {
        std::ptr::null_mut()
    } else {
        &mut decision as *mut aeronav_decision
    };
    let pose_ptr = if null_pose {
        std::ptr::null()
    } else {
        &pose as *const aeronav_pose
    };
    // SAFETY: every non-null pointer is valid for the call; the image claims at most the bytes
    // that are there (or more than isize::MAX, which the library must refuse before reading).
    let (status, function) = unsafe {
        if citynav {
            (
                aeronav_episode_step_citynav(episode, &image, &image, pose_ptr, out),
                "aeronav_episode_step_citynav",
            )
        } else {
            (
                aeronav_episode_step(episode, &image, pose_ptr, out),
                "aeronav_episode_step",
            )
        }
    };
    // SAFETY: the library's message is a NUL-terminated string valid until the next call.
    let message = unsafe { CStr::from_ptr(aeronav_last_error()) }
        .to_string_lossy()
        .into_owned();
    assert_eq!(
        status as i32, expected as i32,
        "status for {image:?}, pose {pose:?}, flags {flags:#x}: {message}"
    );
    assert!(
        message.starts_with(function) && message.contains(&fragment),
        "the message does not name {function} and `{fragment}`: {message}"
    );

    if geometry_ok && !null_data {
        let view = ImageView::new(width, height, stride, &pixels[..size])
            .expect("the geometry rules above accept it");
        let pp = ImagePreprocess {
            width: pp_w,
            height: pp_h,
            mean: [127.5, 100.0, 0.0],
            std: [127.5, 2.0, 255.0],
            resize_filter: filter,
        };
        let mut out = Vec::new();
        preprocess_into(&view, &pp, &mut out);
        assert_eq!(out.len(), 3 * pp_w as usize * pp_h as usize);
        let plane = (pp_w * pp_h) as usize;
        for (i, v) in out.iter().enumerate() {
            let c = i / plane;
            let (lo, hi) = (
                (0.0 - pp.mean[c]) / pp.std[c],
                (255.0 - pp.mean[c]) / pp.std[c],
            );
            assert!(
                v.is_finite() && *v >= lo - 1e-4 && *v <= hi + 1e-4,
                "channel {c} value {v} outside [{lo}, {hi}] for {width}×{height} stride {stride}"
            );
        }
    }
}
