"""Writing an aeronav bundle manifest (``manifest.json``, schema_version 1).

The runtime parses the manifest with serde and rejects unknown fields, so this
module is the one place that knows the keys. Every file is pinned by sha256,
computed here from the file on disk. Other bundle builders reuse it:

    from builder.manifest import new_manifest, add_graph, add_tokenizer, add_file, write_manifest
    m = new_manifest("tiny", "random-weight graphs for tests")
    add_graph(m, "vision", bundle / "vision.onnx",
              inputs=[{"name": "pixel_values", "dtype": "float32", "shape": ["batch", 3, 224, 224]}],
              outputs=[{"name": "tokens", "dtype": "float32", "shape": ["batch", 49, 1280]}],
              preprocess=image_preprocess(224, 224, [127.0] * 3, [128.0] * 3))
    write_manifest(bundle, m)

Graph files must live in the bundle directory (or below it); their names in the
manifest are relative to it. ``add_graph`` also checks the declared inputs and
outputs against the ONNX file itself, so a manifest never promises a tensor the
graph does not have.
"""

from __future__ import annotations

import hashlib
import json
import os
from pathlib import Path

SCHEMA_VERSION = 1
DTYPES = ("float32", "float16", "float64", "int64", "int32", "int8", "uint8", "bool")
OPTIMIZATION_LEVELS = ("disable", "basic", "extended", "all")
RESIZE_FILTERS = ("nearest", "bilinear")
# The variant name with which a caller picks a role's own graph over `select` (manifest.rs, BASE_VARIANT).
BASE_VARIANT = "base"
_BUNDLE_KEY = "__bundle_dir"  # private: dropped when written


class ManifestError(ValueError):
    pass


def sha256_file(path: Path) -> str:
    digest = hashlib.sha256()
    with open(path, "rb") as handle:
        for block in iter(lambda: handle.read(1 << 20), b""):
            digest.update(block)
    return digest.hexdigest()


def new_manifest(name: str, description: str, bundle_dir: Path | None = None) -> dict:
    manifest = {
        "schema_version": SCHEMA_VERSION,
        "name": name,
        "description": description,
        "graphs": {},
        "variants": {},
        "select": {},
        "tokenizers": {},
        "generation": None,
        "plugins": {},
        "pipelines": {},
        "files": [],
    }
    if bundle_dir is not None:
        manifest[_BUNDLE_KEY] = Path(bundle_dir)
    return manifest


def image_preprocess(width: int, height: int, mean, std, resize_filter: str = "bilinear") -> dict:
    """Image preprocessing: RGB, NCHW, x' = (x - mean) / std with mean/std in 0..255 pixel units."""
    if resize_filter not in RESIZE_FILTERS:
        raise ManifestError(f"resize_filter {resize_filter!r}: expected one of {RESIZE_FILTERS}")
    mean, std = [float(v) for v in mean], [float(v) for v in std]
    if len(mean) != 3 or len(std) != 3 or any(s <= 0 for s in std):
        raise ManifestError(f"preprocess mean/std must be 3 values each, std > 0; found mean {mean}, std {std}")
    return {"width": int(width), "height": int(height), "mean": mean, "std": std, "resize_filter": resize_filter}


def _relative(manifest: dict, path: Path) -> str:
    path = Path(path)
    root = manifest.get(_BUNDLE_KEY)
    if root is None:
        root = path.parent
        manifest[_BUNDLE_KEY] = root
    try:
        return path.resolve().relative_to(Path(root).resolve()).as_posix()
    except ValueError:
        raise ManifestError(f"{path} is not inside the bundle directory {root}") from None


def _check_tensor_specs(label: str, specs: list[dict]) -> list[dict]:
    clean = []
    for spec in specs:
        if set(spec) != {"name", "dtype", "shape"}:
            raise ManifestError(f"{label}: tensor spec {spec} must have exactly the keys name, dtype, shape")
        if spec["dtype"] not in DTYPES:
            raise ManifestError(f"{label}: tensor {spec['name']!r} has dtype {spec['dtype']!r}, expected one of {DTYPES}")
        for dim in spec["shape"]:
            if not (isinstance(dim, str) and dim) and not (isinstance(dim, int) and not isinstance(dim, bool) and dim >= 0):
                raise ManifestError(f"{label}: tensor {spec['name']!r} has dim {dim!r}; dims are ints >= 0 or symbol strings")
        clean.append({"name": spec["name"], "dtype": spec["dtype"], "shape": list(spec["shape"])})
    return clean


def _onnx_io(path: Path) -> tuple[list[dict], list[dict], list[str]]:
    """Declared inputs/outputs of an ONNX file and the external data files it references."""
    import onnx

    from .onnx_graph import value_info_spec

    model = onnx.load(str(path), load_external_data=False)
    initializers = {t.name for t in model.graph.initializer}
    inputs = [value_info_spec(v) for v in model.graph.input if v.name not in initializers]
    outputs = [value_info_spec(v) for v in model.graph.output]
    locations = []
    for tensor in model.graph.initializer:
        if tensor.data_location == onnx.TensorProto.EXTERNAL:
            for entry in tensor.external_data:
                if entry.key == "location" and entry.value not in locations:
                    locations.append(entry.value)
    return inputs, outputs, locations


def _compare_io(label: str, side: str, declared: list[dict], real: list[dict]) -> None:
    real_by_name = {r["name"]: r for r in real}
    if [d["name"] for d in declared] != [r["name"] for r in real]:
        raise ManifestError(f"{label}: declared {side}s {[d['name'] for d in declared]}, graph has {[r['name'] for r in real]}")
    for d in declared:
        r = real_by_name[d["name"]]
        if d["dtype"] != r["dtype"]:
            raise ManifestError(f"{label}: {side} {d['name']!r} declared {d['dtype']}, graph has {r['dtype']}")
        if len(d["shape"]) != len(r["shape"]):
            raise ManifestError(f"{label}: {side} {d['name']!r} declared shape {d['shape']}, graph has {r['shape']}")
        for want, have in zip(d["shape"], r["shape"]):
            if isinstance(want, int) and isinstance(have, int) and want != have:
                raise ManifestError(f"{label}: {side} {d['name']!r} declared shape {d['shape']}, graph has {r['shape']}")


def add_graph(manifest: dict, role: str, path: Path, inputs: list[dict], outputs: list[dict], *,
              variant: str | None = None, optimization_level: str | None = "all", intra_threads: int | None = None,
              preprocess: dict | None = None, data_files: list[Path] | None = None, check_graph: bool = True) -> dict:
    """Add ``path`` as the graph of ``role`` (or as variant ``variant`` of that role); returns its spec.

    External data files are found in the ONNX file when ``data_files`` is None.
    """
    path = Path(path)
    label = f"{role}.{variant}" if variant else role
    if not path.is_file():
        raise ManifestError(f"{label}: graph file {path} does not exist")
    if optimization_level is not None and optimization_level not in OPTIMIZATION_LEVELS:
        raise ManifestError(f"{label}: optimization_level {optimization_level!r}, expected one of {OPTIMIZATION_LEVELS}")
    inputs = _check_tensor_specs(label, inputs)
    outputs = _check_tensor_specs(label, outputs)
    found_data: list[str] = []
    if check_graph:
        real_in, real_out, found_data = _onnx_io(path)
        _compare_io(label, "input", inputs, real_in)
        _compare_io(label, "output", outputs, real_out)
    if data_files is None:
        data_files = [path.parent / name for name in found_data]
    spec = {"file": _relative(manifest, path), "sha256": sha256_file(path)}
    if data_files:
        entries = []
        for data in data_files:
            data = Path(data)
            if not data.is_file():
                raise ManifestError(f"{label}: external data file {data} does not exist")
            entries.append({"file": _relative(manifest, data), "sha256": sha256_file(data)})
        spec["data_files"] = entries
    if optimization_level is not None:
        spec["optimization_level"] = optimization_level
    if intra_threads is not None:
        spec["intra_threads"] = int(intra_threads)
    spec["inputs"] = inputs
    spec["outputs"] = outputs
    if preprocess is not None:
        spec["preprocess"] = preprocess
    if variant is None:
        if role in manifest["graphs"]:
            raise ManifestError(f"role {role!r} already has a graph")
        manifest["graphs"][role] = spec
    else:
        if variant == BASE_VARIANT:
            raise ManifestError(f"role {role!r}: a variant may not be called {BASE_VARIANT!r}, "
                                "the name that picks the role's own graph")
        slot = manifest["variants"].setdefault(role, {})
        if variant in slot:
            raise ManifestError(f"role {role!r} already has a variant {variant!r}")
        slot[variant] = spec
    return spec


def select_variant(manifest: dict, role: str, variant: str) -> None:
    if variant not in manifest["variants"].get(role, {}):
        raise ManifestError(f"cannot select {role}.{variant}: no such variant")
    manifest["select"][role] = variant


def add_tokenizer(manifest: dict, name: str, path: Path, max_length: int | None = None) -> dict:
    path = Path(path)
    if not path.is_file():
        raise ManifestError(f"tokenizer {name!r}: file {path} does not exist")
    spec = {"file": _relative(manifest, path), "sha256": sha256_file(path)}
    if max_length is not None:
        spec["max_length"] = int(max_length)
    manifest["tokenizers"][name] = spec
    return spec


def set_generation(manifest: dict, *, chat_template: str | None, bos_token_id: int | None, eos_token_ids: list[int],
                   context_length: int | None, question_prompt: str | None,
                   question_prefix: str | None = None, cache_in_place: bool = False) -> dict:
    """The bundle's ``generation`` entry. ``cache_in_place`` says that every decoder graph of the
    bundle writes a token's key and value into its ``past`` buffer when ``present`` is bound to it
    (``com.microsoft.GroupQueryAttention`` does; a ``Concat`` does not)."""
    generation = {"eos_token_ids": [int(t) for t in eos_token_ids]}
    if cache_in_place:
        generation["cache_in_place"] = True
    if chat_template is not None:
        generation["chat_template"] = chat_template
    if bos_token_id is not None:
        generation["bos_token_id"] = int(bos_token_id)
    if context_length is not None:
        generation["context_length"] = int(context_length)
    if question_prompt is not None:
        generation["question_prompt"] = question_prompt
    if question_prefix is not None:
        generation["question_prefix"] = question_prefix
    manifest["generation"] = generation
    return generation


def add_file(manifest: dict, path: Path) -> dict:
    """Pin another file the bundle ships (a build report, a licence)."""
    path = Path(path)
    if not path.is_file():
        raise ManifestError(f"file {path} does not exist")
    entry = {"file": _relative(manifest, path), "sha256": sha256_file(path)}
    manifest["files"].append(entry)
    return entry


def to_json(manifest: dict) -> str:
    clean = {k: v for k, v in manifest.items() if k != _BUNDLE_KEY}
    for optional in ("select", "files", "variants"):
        if not clean.get(optional):
            clean.pop(optional, None)
    if clean.get("generation") is None:
        clean.pop("generation", None)
    return json.dumps(clean, indent=2, ensure_ascii=False) + "\n"


def write_manifest(bundle_dir: Path, manifest: dict) -> Path:
    """Write ``bundle_dir/manifest.json`` atomically, after re-checking every pinned sha256."""
    bundle_dir = Path(bundle_dir)
    pinned = []
    for spec in list(manifest["graphs"].values()) + [v for slot in manifest["variants"].values() for v in slot.values()]:
        pinned.append(spec)
        pinned.extend(spec.get("data_files", []))
    pinned.extend(manifest["tokenizers"].values())
    pinned.extend(manifest["files"])
    for entry in pinned:
        path = bundle_dir / entry["file"]
        if not path.is_file():
            raise ManifestError(f"manifest pins {entry['file']}, but {path} does not exist")
        found = sha256_file(path)
        if found != entry["sha256"]:
            raise ManifestError(f"{path} changed after it was added: expected sha256 {entry['sha256']}, found {found}")
    target = bundle_dir / "manifest.json"
    partial = bundle_dir / "manifest.json.partial"
    partial.write_text(to_json(manifest), encoding="utf-8")
    os.replace(partial, target)
    return target
