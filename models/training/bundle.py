"""A scratch bundle for experiments: the default bundle with some graphs replaced and some plugin
settings changed, its manifest's sha256 and tensor specs updated to match.

    python -m training.bundle --base models/default --graphs DIR --out DIR [--plugin KIND.FIELD=JSON …]

Large files are hard-linked (or copied where links are impossible); the base bundle is not touched.
The default bundle itself is rebuilt by `models/setup.sh` from `models/trained/` instead.
"""

from __future__ import annotations

import argparse
import json
import os
import shutil
import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))
from builder.manifest import sha256_file  # noqa: E402


def graph_io(path: Path):
    import onnx

    sys.path.insert(0, str(Path(__file__).resolve().parents[1]))
    from builder.onnx_graph import value_info_spec

    model = onnx.load(str(path), load_external_data=False)
    inits = {i.name for i in model.graph.initializer}
    return ([value_info_spec(v) for v in model.graph.input if v.name not in inits],
            [value_info_spec(v) for v in model.graph.output])


def make(base: Path, graphs: Path | None, out: Path, plugin_settings: list[str]) -> None:
    if out.exists():
        shutil.rmtree(out)
    out.mkdir(parents=True)
    for entry in os.listdir(base):
        src = base / entry
        if src.is_file() and entry != "manifest.json":
            try:
                os.link(src, out / entry)
            except OSError:
                shutil.copyfile(src, out / entry)
    manifest = json.loads((base / "manifest.json").read_text())
    if graphs is not None:
        for role, spec in manifest["graphs"].items():
            candidate = graphs / f"{role}.onnx"
            if candidate.is_file():
                target = out / spec["file"]
                target.unlink(missing_ok=True)
                shutil.copyfile(candidate, target)
                spec["sha256"] = sha256_file(target)
                spec["inputs"], spec["outputs"] = graph_io(target)
    for setting in plugin_settings:
        key, _, value = setting.partition("=")
        kind, _, field = key.partition(".")
        if kind not in manifest["plugins"] or not field or not value:
            raise SystemExit(f"--plugin {setting!r}: expected KIND.FIELD=JSON with KIND one of {sorted(manifest['plugins'])}")
        manifest["plugins"][kind].setdefault("config", {})[field] = json.loads(value)
    (out / "manifest.json").write_text(json.dumps(manifest, indent=2))


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--base", default="models/default", type=Path)
    ap.add_argument("--graphs", type=Path)
    ap.add_argument("--out", required=True, type=Path)
    ap.add_argument("--plugin", action="append", default=[], help="KIND.FIELD=JSON, e.g. decision.question_budget=10")
    args = ap.parse_args(argv)
    make(args.base, args.graphs, args.out, args.plugin)
    print(f"wrote {args.out}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
