#!/usr/bin/env bash
# Alternating cold-start children: base (session-start main) and new, aeronav and Python each.
PY=~/.cache/aeronav/venv/bin/python
N=${1:-6}
for i in $(seq 1 $N); do
  for tree in base main; do
    cd /work/$tree
    dump=/tmp/dump-$tree
    a=$( { /usr/bin/time -f "%e" ./target/release/aeronav bench cold-start-child --dump $dump ; } 2>&1 | tr '\n' ' ')
    p=$( { $PY bench/python/aeronav_reference.py cold --dump $dump 2>/dev/null; } | tr '\n' ' ')
    echo "$tree aeronav $(echo "$a" | grep -o '"ms_since_main":[0-9.]*\|"navigator_open_ms":[0-9.]*\|"vm_hwm_kib":[0-9]*\|"mismatches":\[[^]]*\]' | tr '\n' ' ')"
    echo "$tree python  $(echo "$p" | grep -o '"ms_since_main": [0-9.]*\|"navigator_open_ms": [0-9.]*\|"vm_hwm_kib": [0-9]*\|"mismatches": \[[^]]*\]' | tr '\n' ' ')"
  done
done
