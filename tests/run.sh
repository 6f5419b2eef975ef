#!/usr/bin/env bash
# Runs every test of aeronav from a fresh clone: set-up (idempotent, cached), lints, the Python parity
# checks of the default bundle against independent references, and the Rust tests of the whole
# workspace in the release profile.
set -euo pipefail
root=$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)
cd "$root"
cache=${AERONAV_CACHE_DIR:-${XDG_CACHE_HOME:-$HOME/.cache}/aeronav}

bash models/setup.sh
py="$cache/venv/bin/python"

echo "== cargo fmt --check / clippy" >&2
cargo fmt --all -- --check
cargo clippy --release --workspace --all-targets --quiet -- -D warnings

if [ -d models/builder/parity ]; then
  echo "== parity of the default bundle against independent references" >&2
  for check in models/builder/parity/check_*.py; do
    [ -e "$check" ] || continue
    "$py" "$check" --bundle models/default --cache "$cache"
  done
fi

echo "== cargo test (release)" >&2
cargo test --release --workspace
