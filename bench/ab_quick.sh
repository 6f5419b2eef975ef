#!/usr/bin/env bash
# Alternating quick benchmark runs of another checkout's build (the code before a change) and this
# one's, three of each, both on this checkout's bundle unless a base bundle is given:
#   bash bench/ab_quick.sh ../base OUT_DIR
#   bash bench/ab_quick.sh . OUT_DIR BASE_BUNDLE   # one build, two bundles (a builder change)
# Run it from the repository root after `cargo build --release --workspace` in both checkouts;
# each run's report is copied to OUT_DIR/quick-{base,main}-N.md.
set -euo pipefail
base=${1:?the other checkout (its target/release/aeronav is run)}
out=${2:?output directory}
mkdir -p "$out"
bundle=$(pwd)/models/default
base_bundle=${3:-$bundle}
for i in 1 2 3; do
  for v in base main; do
    if [ $v = base ]; then bin=$base/target/release/aeronav b=$base_bundle; else bin=./target/release/aeronav b=$bundle; fi
    "$bin" bench --quick --no-python --no-cold-start --bundle "$b" --out "$out/quick-$v-$i" > "$out/quick-$v-$i.log" 2>&1
    cp "$out/quick-$v-$i/bench.md" "$out/quick-$v-$i.md"
  done
done
