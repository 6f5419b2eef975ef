#!/usr/bin/env bash
# hstf and sta alone, the session-start plugins (c7bdeef, built in ../base9) against this code's,
# warm and with the caches evicted before each timed call, alternating:
# `bash bench/results/session9/ab/plugin_steps.sh OUT_DIR`.
# The session-start checkout's plugin_steps has no --cold, so this code's binary is copied into
# its target directory: it loads the plugins next to itself first.
set -euo pipefail
out=${1:?output directory}
mkdir -p "$out"
cp ./target/release/plugin_steps ../base9/target/release/plugin_steps_cold
for i in 1 2; do
  for v in base main; do
    if [ $v = base ]; then bin=../base9/target/release/plugin_steps_cold; else bin=./target/release/plugin_steps; fi
    "$bin" --reps 30 > "$out/$v-warm-$i.md"
    "$bin" --reps 30 --cold > "$out/$v-cold-$i.md"
  done
done
