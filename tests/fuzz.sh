#!/usr/bin/env bash
# Fuzzes aeronav's parsers and validators with libFuzzer (cargo-fuzz): builds the targets of
# tests/fuzz/, replays every saved regression input and seed, then fuzzes each target for N seconds
# with a fixed seed. Exits non-zero if any target crashes (panic, failed property, sanitizer report,
# timeout, out-of-memory); the crashing input is left in tests/fuzz/artifacts/<target>/.
#
#   bash tests/fuzz.sh                     # 20 s per target
#   bash tests/fuzz.sh --seconds 15        # the bounded run of tests/run.sh
#   bash tests/fuzz.sh --seconds 600       # the long run
#   bash tests/fuzz.sh --target npy --seconds 60 --seed 7
#
# Only the stable toolchain is needed: RUSTC_BOOTSTRAP=1 lets it accept cargo-fuzz's -Z flags
# (sanitizer, coverage instrumentation). cargo-fuzz itself is installed from crates.io if missing.
# Idempotent: the build is cached in the target dir and each target's corpus in
# tests/fuzz/corpus/<target>/ (both git-ignored) grows from run to run.
set -euo pipefail
root=$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)
cd "$root"

CARGO_FUZZ_VERSION=0.13.1
seconds=20
seed=1
only=()
jobs=${AERONAV_FUZZ_JOBS:-$(($(nproc) < 2 ? 1 : 2))}
fuzz_dir=tests/fuzz
target_dir=${AERONAV_FUZZ_TARGET_DIR:-$root/$fuzz_dir/target}

usage() { sed -n '2,14s/^# \{0,1\}//p' "$0"; }
while [[ $# -gt 0 ]]; do
    case $1 in
        --seconds) seconds=$2; shift 2 ;;
        --seconds=*) seconds=${1#*=}; shift ;;
        --seed) seed=$2; shift 2 ;;
        --seed=*) seed=${1#*=}; shift ;;
        --target) only+=("$2"); shift 2 ;;
        --target=*) only+=("${1#*=}"); shift ;;
        -h | --help) usage; exit 0 ;;
        *) echo "fuzz.sh: unknown argument '$1' (see --help)" >&2; exit 2 ;;
    esac
done
[[ $seconds =~ ^[0-9]+$ && $seconds -gt 0 ]] || { echo "fuzz.sh: --seconds needs a positive integer, got '$seconds'" >&2; exit 2; }
[[ $seed =~ ^[0-9]+$ ]] || { echo "fuzz.sh: --seed needs a non-negative integer, got '$seed'" >&2; exit 2; }

if ! cargo fuzz --version 2>/dev/null | grep -qF "$CARGO_FUZZ_VERSION"; then
    echo "== installing cargo-fuzz $CARGO_FUZZ_VERSION" >&2
    cargo install cargo-fuzz --version "=$CARGO_FUZZ_VERSION" --locked
fi

export RUSTC_BOOTSTRAP=1
# cargo-fuzz finds its binaries through --target-dir; a CARGO_TARGET_DIR from the caller would only
# confuse it.
unset CARGO_TARGET_DIR

started=$(date +%s)
echo "== building fuzz targets (release, debug assertions, AddressSanitizer)" >&2
# --codegen-units 16: the build must fit in CI's bounded run; see tests/fuzz/Cargo.toml.
cargo fuzz build --fuzz-dir "$fuzz_dir" -O -a --codegen-units 16 --target-dir "$target_dir"
built=$(date +%s)

mapfile -t all < <(cargo fuzz list --fuzz-dir "$fuzz_dir")
if ((${#only[@]})); then targets=("${only[@]}"); else targets=("${all[@]}"); fi
for t in "${targets[@]}"; do
    printf '%s\n' "${all[@]}" | grep -qx "$t" || { echo "fuzz.sh: no fuzz target '$t' (have: ${all[*]})" >&2; exit 2; }
done
triple=$(rustc -vV | sed -n 's/^host: //p')
bin_dir=$target_dir/$triple/release

run_target() {
    local t=$1 bin=$bin_dir/$1 log=$fuzz_dir/artifacts/$1/fuzz.log
    local dirs=()
    mkdir -p "$fuzz_dir/corpus/$t" "$fuzz_dir/artifacts/$t"
    for d in "$fuzz_dir/seeds/$t" "$fuzz_dir/regressions/$t"; do
        [[ -d $d ]] && dirs+=("$d")
    done
    : >"$log"
    # Every saved regression and seed must pass before any fuzzing (-runs=0: run the given inputs
    # and stop).
    if ((${#dirs[@]})); then
        "$bin" -runs=0 -timeout=10 -artifact_prefix="$fuzz_dir/artifacts/$t/" "${dirs[@]}" >>"$log" 2>&1 || return 1
    fi
    # New inputs go to the first directory (the corpus); seeds and regressions are only read.
    "$bin" -seed="$seed" -max_total_time="$seconds" -timeout=10 -rss_limit_mb=2048 -print_final_stats=1 \
        -artifact_prefix="$fuzz_dir/artifacts/$t/" "$fuzz_dir/corpus/$t" "${dirs[@]}" >>"$log" 2>&1
}

echo "== fuzzing ${targets[*]} for ${seconds}s each, seed $seed, $jobs at a time" >&2
for t in "${targets[@]}"; do
    while (($(jobs -rp | wc -l) >= jobs)); do wait -n || true; done
    rm -f "$fuzz_dir/artifacts/$t/rc"
    mkdir -p "$fuzz_dir/artifacts/$t"
    touch "$fuzz_dir/artifacts/$t/started"
    { if run_target "$t"; then echo 0; else echo 1; fi >"$fuzz_dir/artifacts/$t/rc"; } &
done
wait
failed=()
for t in "${targets[@]}"; do
    if [[ $(cat "$fuzz_dir/artifacts/$t/rc" 2>/dev/null) == 0 ]]; then status=ok; else status=CRASH; failed+=("$t"); fi
    log=$fuzz_dir/artifacts/$t/fuzz.log
    runs=$(sed -n 's/^stat::number_of_executed_units: *//p' "$log" | tail -n 1)
    cov=$(grep -o 'cov: [0-9]*' "$log" | tail -n 1 || true)
    corpus=$(find "$fuzz_dir/corpus/$t" -type f | wc -l)
    printf '%-14s %-5s runs %-10s %-10s corpus %s\n' "$t" "$status" "${runs:-?}" "${cov:-cov: ?}" "$corpus"
    if [[ $status == CRASH ]]; then
        echo "---- $log (tail)" >&2
        tail -n 40 "$log" >&2
        find "$fuzz_dir/artifacts/$t" -newer "$fuzz_dir/artifacts/$t/started" \
            \( -name 'crash-*' -o -name 'leak-*' -o -name 'timeout-*' -o -name 'oom-*' \) |
            sed 's/^/artifact: /' >&2
    fi
done
finished=$(date +%s)
echo "== build $((built - started))s, fuzzing $((finished - built))s, total $((finished - started))s" >&2
echo "fuzz: $((${#targets[@]} - ${#failed[@]})) passed, ${#failed[@]} failed"
if ((${#failed[@]})); then
    echo "fuzz.sh: crashes in: ${failed[*]}; fix each, save its input under tests/fuzz/regressions/<target>/ and add a regression test" >&2
    exit 1
fi
