//! A host written in C against `aeronav_plugin.h` alone drives the real pnaq plugin: the header is
//! enough to use a plugin, independently of the Rust host. Needs a C compiler (`cc`, or `$CC`).

mod common;

use std::path::PathBuf;
use std::process::Command;

const HOST: &str = r#"
#include <dlfcn.h>
#include <stdio.h>
#include <string.h>
#include "aeronav_plugin.h"

int main(int argc, char **argv) {
    if (argc != 2) return 2;
    void *lib = dlopen(argv[1], RTLD_NOW | RTLD_LOCAL);
    if (!lib) { printf("dlopen failed: %s\n", dlerror()); return 1; }
    aeronav_plugin_entry_fn entry;
    *(void **)(&entry) = dlsym(lib, AERONAV_PLUGIN_ENTRY_SYMBOL);
    if (!entry) { printf("no entry\n"); return 1; }
    const aeronav_plugin_descriptor *d = entry();
    printf("abi=%u v1_size_ok=%d kind=%u id=%s\n", d->abi_version,
           d->struct_size >= AERONAV_PLUGIN_DESCRIPTOR_V1_SIZE, d->kind, d->id);

    char err[256];
    aeronav_plugin_instance *inst = NULL;
    const char *bad = "{\"variant\": 7}";
    aeronav_plugin_status s = d->create(bad, strlen(bad), &inst, err, sizeof err);
    printf("bad config: status=%d null_instance=%d message=%s\n", s, inst == NULL, err);

    const char *cfg = "{\"heads\": \"probabilities\"}";
    s = d->create(cfg, strlen(cfg), &inst, err, sizeof err);
    printf("create: status=%d\n", s);

    double pose[4] = {10, 20, 50, 0};
    int64_t pose_shape[1] = {4};
    float horizontal[2] = {3, 4};
    int64_t h_shape[1] = {2};
    float vertical = 1.0f, stop = 0.1f, progress = 0.5f;
    aeronav_tensor in[5] = {
        {"pose", AERONAV_DTYPE_F64, 1, pose_shape, pose, sizeof pose},
        {"horizontal", AERONAV_DTYPE_F32, 1, h_shape, horizontal, sizeof horizontal},
        {"vertical", AERONAV_DTYPE_F32, 0, NULL, &vertical, sizeof vertical},
        {"stop_logit", AERONAV_DTYPE_F32, 0, NULL, &stop, sizeof stop},
        {"progress_logit", AERONAV_DTYPE_F32, 0, NULL, &progress, sizeof progress},
    };
    const aeronav_tensor *out = NULL;
    size_t n = 0;
    s = d->process(inst, in, 5, &out, &n);
    printf("process: status=%d message=[%s]\n", s, d->last_error(inst));
    for (size_t i = 0; i < n; i++) {
        if (strcmp(out[i].name, "decision") == 0)
            printf("decision=%lld\n", (long long)*(const int64_t *)out[i].data);
        if (strcmp(out[i].name, "target") == 0) {
            const double *t = (const double *)out[i].data;
            printf("target=%g,%g,%g ndim=%u shape0=%lld\n", t[0], t[1], t[2], out[i].ndim,
                   (long long)out[i].shape[0]);
        }
    }
    s = d->process(inst, in, 4, &out, &n);
    printf("missing input: status=%d null_outputs=%d n=%zu message=%s\n", s, out == NULL, n,
           d->last_error(inst));
    d->destroy(inst);
    dlclose(lib);
    return 0;
}
"#;

#[test]
fn a_c_host_drives_the_pnaq_plugin() {
    let dir = tempfile::tempdir().unwrap();
    let src = dir.path().join("host.c");
    let exe = dir.path().join("host");
    std::fs::write(&src, HOST).unwrap();
    let include = PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("../../plugins/abi/include");
    let cc = std::env::var("CC").unwrap_or_else(|_| "cc".to_string());
    let build = Command::new(&cc)
        .args(["-std=c11", "-Wall", "-Wextra", "-Werror", "-I"])
        .arg(&include)
        .arg(&src)
        .arg("-o")
        .arg(&exe)
        .arg("-ldl")
        .output()
        .unwrap_or_else(|e| panic!("cannot run the C compiler `{cc}`: {e}"));
    assert!(
        build.status.success(),
        "{}",
        String::from_utf8_lossy(&build.stderr)
    );
    let run = Command::new(&exe)
        .arg(common::plugin("pnaq"))
        .output()
        .unwrap();
    assert!(
        run.status.success(),
        "{}",
        String::from_utf8_lossy(&run.stderr)
    );
    let stdout = String::from_utf8(run.stdout).unwrap();
    let expected = "\
abi=1 v1_size_ok=1 kind=3 id=aeronav.pnaq
bad config: status=2 null_instance=1 message=invalid configuration: field `variant`: expected a string, found a number
create: status=0
process: status=0 message=[]
decision=0
target=13,24,51 ndim=1 shape0=4
missing input: status=3 null_outputs=1 n=0 message=input tensor `progress_logit`: missing (expected f32 scalar (shape [] or [1])); inputs given: pose, horizontal, vertical, stop_logit
";
    assert_eq!(stdout, expected);
}
