#!/usr/bin/env bash
# The 4-bit and 8-bit kernels' one-token products of another checkout (the code before a change)
# and this one's, in alternating rounds of `gguf_kernels::tests::kernel_times` (one thread, the
# weights in the caches), then each build's median over the rounds for every line it printed:
#   bash bench/ab_kernel_times.sh ../base [ROUNDS]
# Run it from the repository root. The other checkout's test binary is built into
# target/ab-kernel-base, so this checkout's build is not disturbed.
set -euo pipefail
base=${1:?the other checkout}
rounds=${2:-8}
binary() { # checkout, target dir: the path of aeronav-core's unit-test binary
  (cd "$1" && CARGO_TARGET_DIR=$2 cargo test --release -p aeronav-core --lib --no-run 2>&1) |
    sed -n 's/.*(\(.*aeronav_core-[0-9a-f]*\)).*/\1/p' | tail -1
}
root=$(pwd)
base_bin=$(binary "$base" "$root/target/ab-kernel-base")
main_bin=$(binary . "$root/target")
case $base_bin in /*) ;; *) base_bin=$base/$base_bin ;; esac
case $main_bin in /*) ;; *) main_bin=$root/$main_bin ;; esac
log=$(mktemp)
for i in $(seq "$rounds"); do
  for v in base main; do
    if [ $v = base ]; then bin=$base_bin; else bin=$main_bin; fi
    "$bin" gguf_kernels::tests::kernel_times --ignored --nocapture --test-threads 1 2>&1 |
      sed -e "s/^test .* \.\.\. //" -n -e "s/^\(.*\) \([0-9.]*\) ms$/$v|\1|\2/p" >> "$log"
  done
done
echo "$rounds alternating rounds; median ms per build (base = $base, main = this checkout):"
python3 - "$log" <<'EOF'
import statistics, sys
times = {}
for line in open(sys.argv[1]):
    build, what, ms = line.rstrip("\n").split("|")
    times.setdefault(what, {}).setdefault(build, []).append(float(ms))
for what, builds in times.items():
    base, main = (statistics.median(builds.get(b, [float("nan")])) for b in ("base", "main"))
    print(f"{what}: base {base:.3f}, main {main:.3f}, main / base {main / base:.3f}")
EOF
rm -f "$log"
