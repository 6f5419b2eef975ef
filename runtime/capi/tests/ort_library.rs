//! ONNX Runtime is loaded once per process, on the first navigator; this test binary holds only
//! this test so that the first load is the one that names a missing library.

mod common;

use std::ptr::null_mut;

use aeronav::*;
use common::*;

#[test]
fn a_missing_onnx_runtime_library_is_a_runtime_error_then_the_search_finds_the_real_one() {
    let dir = path_cstring(&bundle("tiny"));
    let missing = cstring("/nonexistent/libonnxruntime.so.1.31.1");
    let mut params = aeronav_default_params();
    params.ort_library_path = missing.as_ptr();
    let mut nav = null_mut();
    let s = unsafe { aeronav_navigator_new(dir.as_ptr(), &params, &mut nav) };
    expect_status(
        s,
        AERONAV_ERR_RUNTIME,
        &[
            "ONNX Runtime library",
            "/nonexistent/libonnxruntime.so.1.31.1",
            "does not exist",
        ],
    );
    assert!(nav.is_null());

    // Nothing was left half-initialised: the default search (the set-up cache) works afterwards.
    let nav = open_navigator(&bundle("tiny"), |_| {});
    aeronav_navigator_free(nav);
}
