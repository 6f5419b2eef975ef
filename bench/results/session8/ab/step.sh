#!/usr/bin/env bash
# Alternating quick runs of the session-start code (5d2f2c9, built in ../base8) and this code,
# each on the same bundle: `bash bench/results/session8/ab/step.sh OUT_DIR`.
set -euo pipefail
out=${1:?output directory}
mkdir -p "$out"
main=$(pwd)
for i in 1 2 3; do
  for v in base main; do
    if [ $v = base ]; then bin=../base8/target/release/aeronav; else bin=./target/release/aeronav; fi
    "$bin" bench --quick --no-python --no-cold-start --bundle "$main/models/default" --out "$out/quick-$v-$i" > "$out/quick-$v-$i.log" 2>&1
    cp "$out/quick-$v-$i/bench.md" "$out/quick-$v-$i.md"
  done
done
