#!/usr/bin/env bash
for i in 1 2 3; do
  for tree in base main; do
    cd /work/$tree
    ./target/release/aeronav bench --quick --no-python --no-cold-start --out /work/ab/step-$tree-$i > /work/ab/step-$tree-$i.log 2>&1
    echo "$tree $i $(grep -E '^\| (hstf|sta|map_vision|vision) \|' /work/ab/step-$tree-$i/bench.md | awk -F'|' '{printf "%s %s ", $2, $4}') $(grep -E '^\| \*\*step' /work/ab/step-$tree-$i/bench.md | awk -F'|' '{printf "step %s ", $4}') $(grep -o 'Plugins + glue: [0-9.]* %' /work/ab/step-$tree-$i/bench.md | tr '\n' ' ')"
  done
done
