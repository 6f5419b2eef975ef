#!/usr/bin/env bash
# Retrains the default bundle's trainable graphs from scratch and writes them into models/trained/
# (with their sha256 in models/trained/SHA256SUMS); `bash models/setup.sh` then builds them into
# models/default. Seeded: a rerun on the same machine writes the same datasets, and training is
# deterministic up to floating-point reduction order.
#
#   bash models/training/retrain.sh [WORK_DIR]        # default WORK_DIR: $CACHE/training
#
# AerialVLA (see models/training/README.md):
#   1. V_g: teacher episodes on train worlds, features from the runtime's sessions;
#   2. round 1: projector + STA + policy + heads on V_g (its projector is kept from here on: the
#      CityNav policy and round 2 are trained on its embeddings);
#   3. V_o: the round-1 navigator flies train episodes, every state labelled with the optimal action;
#   4. round 2 (the shipped graphs): V_o : V_g = 1 : 2.
# CityNav: models/training/citynav.py (teacher trajectories + synthetic cases).
set -euo pipefail

ROOT="$(cd "$(dirname "${BASH_SOURCE[0]}")/../.." && pwd)"
cd "$ROOT"
CACHE="${AERONAV_CACHE_DIR:-${XDG_CACHE_HOME:-$HOME/.cache}/aeronav}"
WORK="${1:-$CACHE/training}"
PY="$CACHE/train-venv/bin/python"
AERONAV="$ROOT/target/release/aeronav"
EPISODES_VG="${AERONAV_TRAIN_EPISODES_VG:-600}"
EPISODES_VO="${AERONAV_TRAIN_EPISODES_VO:-150}"
EPOCHS="${AERONAV_TRAIN_EPOCHS:-10}"

bash models/setup.sh
if [ ! -x "$PY" ]; then
    "$CACHE/venv/bin/python" -m venv "$CACHE/train-venv"
    "$PY" -m pip install -q -r models/training/requirements.txt
fi
cargo build --release -p aeronav-cli -p aeronav-hstf -p aeronav-sta -p aeronav-pnaq -p aeronav-action-grouping
export AERONAV_PLUGIN_PATH="$ROOT/target/release/deps"
mkdir -p "$WORK"
start=$(date +%s)
stamp() { echo "[retrain $(( $(date +%s) - start )) s] $*"; }

if [ ! -f "$WORK/vg/index.json" ]; then
    stamp "V_g: $EPISODES_VG teacher episodes"
    "$AERONAV" dataset aerialvla --bundle models/default --behaviour teacher --episodes "$EPISODES_VG" \
        --episodes-per-world 6 --noise-m 15 --seed 1 --out "$WORK/vg"
fi
stamp "round 1 (V_g)"
# Round 1 is the behaviour policy that flies V_o; it was trained with the loss on the move vector
# (the separate direction/distance loss of round 2 came later and is better).
(cd models && "$PY" -m training.aerialvla train --data "$WORK/vg" --epochs "$EPOCHS" --horizontal-loss product \
    --out "$WORK/round1")
(cd models && "$PY" -m training.bundle --base default --graphs "$WORK/round1" --out "$WORK/bundle-round1" \
    --plugin decision.question_budget=10 --plugin decision.stop_threshold=0.5)
if [ ! -f "$WORK/vo/index.json" ]; then
    stamp "V_o: $EPISODES_VO episodes flown by the round-1 navigator"
    "$AERONAV" dataset aerialvla --bundle "$WORK/bundle-round1" --behaviour policy --episodes "$EPISODES_VO" \
        --episodes-per-world 3 --episode-seed 7 --seed 2 --out "$WORK/vo"
fi
stamp "round 2 (V_o : V_g = 1 : 2)"
(cd models && "$PY" -m training.aerialvla train --data "$WORK/vg" --otda-data "$WORK/vo" --ratio 1:2 \
    --projector-from "$WORK/round1" --epochs "$EPOCHS" --out "$WORK/round2")
(cd models && "$PY" -m training.aerialvla check --graphs "$WORK/round2" --data "$WORK/vo")
mkdir -p models/trained
for g in projector sta policy heads; do cp "$WORK/round2/$g.onnx" "models/trained/$g.onnx"; done
cp "$WORK/round2/training.json" models/trained/aerialvla_training.json

if [ -f models/training/citynav.py ]; then
    stamp "CityNav"
    (cd models && "$PY" -m training.citynav all --work "$WORK/citynav" --out trained)
fi
(cd models/trained && sha256sum -- *.onnx > SHA256SUMS)
stamp "done: models/trained/ (run bash models/setup.sh to rebuild models/default)"
