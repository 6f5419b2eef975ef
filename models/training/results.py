"""The AerialVLA results tables: trains the ablation variants (from the datasets `retrain.sh` wrote),
builds a scratch bundle for each, evaluates every row with `aeronav eval` on test-unseen worlds and
writes the tables in the papers' layout.

    python -m training.results --work DIR [--episodes 50] [--ablation-episodes 50] [--out FILE]

Rows (all on test-unseen, avdn convention):
- the shipped graphs with the oracle commander (questions from the bundle's decoder), the same graphs
  with fixed generic questions, without asking, and the straight / random baselines;
- ablations (fixed questions, oracle): OTDA off (V_g only), global map off, STA off, STA radius 1
  only, V_o : V_g = 1 : 1. Every ablation model, the table's own "full" row included, is trained
  the same way (`--ablation-epochs`, fewer than the shipped model's) except for its one switch.
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[2]
# The binary under test: AERONAV_BIN, else the workspace's release build.
AERONAV = Path(os.environ.get("AERONAV_BIN", ROOT / "target" / "release" / "aeronav"))


def run(cmd: list[str], **kw) -> None:
    print("+ " + " ".join(str(c) for c in cmd), flush=True)
    subprocess.run([str(c) for c in cmd], check=True, **kw)


def evaluate(bundle: Path, out: Path, episodes: int, extra: list[str]) -> dict:
    if not out.is_file():
        run([AERONAV, "eval", "--bundle", bundle, "--split", "test-unseen", "--episodes", episodes,
             "--json", out, *extra], stdout=subprocess.DEVNULL)
    return json.loads(out.read_text())


def row(name: str, report: dict, note: str = "") -> dict:
    bins = report["summary"]["bins"]
    return {"name": name, "note": note, **{b: bins.get(b) for b in ("all", "easy", "medium", "hard")}}


def train_variant(work: Path, name: str, args: list[str]) -> Path:
    out = work / "ablations" / name
    if not (out / "policy.onnx").is_file():
        run([sys.executable, "-m", "training.aerialvla", "train", "--out", out, *args], cwd=ROOT / "models")
    bundle = work / "bundles" / name
    if not (bundle / "manifest.json").is_file():
        run([sys.executable, "-m", "training.bundle", "--base", "default", "--graphs", out, "--out", bundle],
            cwd=ROOT / "models")
    return bundle


def fmt(v, d=1):
    return "–" if v is None else f"{v:.{d}f}"


def table(rows: list[dict], title: str) -> str:
    lines = [f"**{title}**", "",
             "| model | SR ↑ | OSR ↑ | SPL ↑ | GP (m) ↑ | SR easy / medium / hard | questions / episode | episodes |",
             "|---|---:|---:|---:|---:|---|---:|---:|"]
    for r in rows:
        a = r["all"] or {}
        per = " / ".join(fmt((r[b] or {}).get("SR")) for b in ("easy", "medium", "hard"))
        name = r["name"] + (f" ({r['note']})" if r["note"] else "")
        lines.append(f"| {name} | {fmt(a.get('SR'))} | {fmt(a.get('OSR'))} | {fmt(a.get('SPL'))} | "
                     f"{fmt(a.get('GP'))} | {per} | {fmt(a.get('questions_per_episode'))} | {a.get('episodes', 0)} |")
    return "\n".join(lines) + "\n"


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--work", required=True, type=Path, help="retrain.sh's work directory (vg/, vo/)")
    ap.add_argument("--episodes", type=int, default=50)
    ap.add_argument("--ablation-episodes", type=int, default=50)
    ap.add_argument("--ablation-epochs", type=int, default=4,
                    help="epochs of every ablation model (the table's own full row included)")
    ap.add_argument("--out", type=Path, default=None, help="markdown file for the tables")
    ap.add_argument("--skip-ablations", action="store_true")
    args = ap.parse_args(argv)
    work = args.work.resolve()
    evals = work / "evals"
    evals.mkdir(parents=True, exist_ok=True)
    os.environ.setdefault("AERONAV_PLUGIN_PATH", str(ROOT / "target" / "release" / "deps"))
    t0 = time.time()
    vg, vo = str(work / "vg"), str(work / "vo")
    common = ["--data", vg, "--epochs", str(args.ablation_epochs), "--projector-from", str(work / "round1")]

    # The shipped bundle itself (bash models/setup.sh builds it from models/trained/).
    shipped = ROOT / "models" / "default"
    n = args.episodes
    main_rows = [
        row("aeronav AerialVLA", evaluate(shipped, evals / "shipped-decoder.json", n, ["--commander", "oracle"]),
            "oracle, decoder questions"),
        row("aeronav AerialVLA", evaluate(shipped, evals / "shipped-fixed.json", n,
                                          ["--commander", "oracle", "--questions", "fixed"]),
            "oracle, fixed questions"),
        row("(a) same policy, no asking", evaluate(shipped, evals / "shipped-noask.json", n, ["--commander", "none"])),
        row("(b) straight along the instruction", evaluate(shipped, evals / "straight.json", n,
                                                           ["--baseline", "straight"])),
        row("(c) random actions", evaluate(shipped, evals / "random.json", n, ["--baseline", "random"])),
    ]
    text = [table(main_rows, f"AerialVLA pipeline, test-unseen, {n} episodes")]
    if not args.skip_ablations:
        na = args.ablation_episodes
        fixed = ["--commander", "oracle", "--questions", "fixed"]
        variants = [
            ("full (OTDA 1:2, map, STA r = 1,2,3)", "full", [*common, "--otda-data", vo, "--ratio", "1:2"]),
            ("OTDA off (V_g only)", "no_otda", [*common, "--ratio", "0:1"]),
            ("global map off", "no_map", [*common, "--otda-data", vo, "--ratio", "1:2", "--no-map"]),
            ("STA off", "no_sta", [*common, "--otda-data", vo, "--ratio", "1:2", "--no-sta"]),
            ("STA radius r = 1 only", "radii_1", [*common, "--otda-data", vo, "--ratio", "1:2", "--radii", "0"]),
            ("V_o : V_g = 1 : 1", "ratio_1_1", [*common, "--otda-data", vo, "--ratio", "1:1"]),
        ]
        ab_rows = []
        for label, name, targs in variants:
            bundle = train_variant(work, name, targs)
            ab_rows.append(row(label, evaluate(bundle, evals / f"ablation-{name}.json", na, fixed)))
        text.append(table(ab_rows, f"Ablations (oracle, fixed questions), test-unseen, {na} episodes"))
    out = "\n".join(text) + f"\n_Produced by `python -m training.results --work {args.work}` in {time.time() - t0:.0f} s._\n"
    print(out)
    if args.out:
        args.out.write_text(out)
    return 0


if __name__ == "__main__":
    sys.exit(main())
