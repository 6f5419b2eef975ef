#!/usr/bin/env bash
# Runs every test of aeronav from a fresh clone: set-up (idempotent, cached), lints, the Python parity
# checks of the default bundle against independent references, and the Rust tests of the whole
# workspace in the release profile.
set -euo pipefail
root=$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)
cd "$root"
# ONNX Runtime's telemetry would start in every test process and in the set-up's Python (README.md,
# "The CLI"); a value the caller set is kept.
export ORT_DISABLE_TELEMETRY="${ORT_DISABLE_TELEMETRY:-1}"
cache=${AERONAV_CACHE_DIR:-${XDG_CACHE_HOME:-$HOME/.cache}/aeronav}

bash models/setup.sh
py="$cache/venv/bin/python"

echo "== cargo fmt --check / clippy" >&2
cargo fmt --all -- --check
cargo clippy --release --workspace --all-targets --quiet -- -D warnings

echo "== parity of the default bundle against independent references (numpy GGUF forward, fp32 MiniLM)" >&2
"$py" models/builder/parity/run_all.py --bundle models/default --cache "$cache"

echo "== fuzzing, bounded (15 s per target; the long run is bash tests/fuzz.sh --seconds 600)" >&2
bash tests/fuzz.sh --seconds 15

echo "== cargo test (release)" >&2
log=$(mktemp)
set +e
cargo test --release --workspace --no-fail-fast 2>&1 | tee "$log"
status=${PIPESTATUS[0]}
set -e
# One closing line for the whole run (cargo prints one per test binary, the last often of a target
# with no tests).
awk '/^test result:/ { for (i = 1; i <= NF; i++) { if ($(i+1) ~ /^passed;/) p += $i; if ($(i+1) ~ /^failed;/) f += $i } }
     END { printf "tests: %d passed, %d failed\n", p, f }' "$log"
rm -f "$log"
exit "$status"
