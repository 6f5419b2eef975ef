"""Trains the CityNav policy graph (role `citynav_policy`) on features the runtime computed.

Input: a dataset written by `aeronav dataset citynav` (raw vision tokens of the landmark map as a
7 × 7 grid, the mean raw view token, the instruction's mean MiniLM state, the teacher's grouped
action token or a synthetic case's label). The projector is applied here, with ONNX Runtime, from
`models/trained/projector.onnx` when it exists, else the bundle's: the runtime feeds the policy
projected tokens, and for a linear projector the projection of a mean is the mean of the projected
tokens, so the stored means are exact.

Model (exported with the role contract, any batch / history / instruction length):
  map grid → per-cell affine + ReLU (c channels) → flattened, so the policy sees *where* things are;
  view mean, history (separate masked means of the history's map and view entries), instruction
  masked mean → affine + ReLU each; previous actions → embedding of the last one + mean embedding;
  concatenation → two ReLU layers → 9 action-token logits.

History (the runtime's, with H = 16 and reset): at decision j the history holds the decisions since
the last reset (none at j = 0; then 1..H, emptied when full). `--history-mode sliding` keeps the
last H instead.

Loss variants (the paper's "output sequence" is, here, the sequence of decisions in the history
window the policy is applied over; a window ending at decision k covers the decisions since the
last reset): `standard` weights every decision of every window equally, `last` only the window's
final decision (= every decision once), `linear` weights decisions 0 → 1 across the window. Each
decision's total weight over all windows is precomputed. Synthetic samples are one-decision
windows (weight 1).

Mix: `--synthetic-share` of every batch is synthetic (paper: 30%), and `--stop-share` of the
synthetic draws are STOP (C6) samples (default 0.3, the dataset's own share).

Ensemble: `--ensemble K` (default 3) trains K members with seeds SEED … SEED + K − 1 on the same
data; the exported graph runs them on the shared normalised inputs and outputs their mean
log-probabilities as the logits.

Evaluation: `--eval` (val-unseen synthetic cases) is what variants are compared on; `--test`
(test-unseen synthetic cases) is only reported.

Usage (from models/):
  python -m training.citynav all --work WORK_DIR --out trained     # datasets + training
  python -m training.citynav --data DIR --eval DIR --out trained/citynav_policy.onnx
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import time
from pathlib import Path

import numpy as np

MODELS_DIR = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(MODELS_DIR))

TOKENS = ["[Stop]", "[Forward]", "[Right]", "[Left]", "[Up]", "[Down]", "[Up x4]", "[Down x4]", "[Forward x2]"]
# Primitive of each token (CityNav order: 0 stop, 1 forward, 2 right, 3 left, 4 up, 5 down).
PRIMITIVE = np.array([0, 1, 2, 3, 4, 5, 4, 5, 1])
PAD = len(TOKENS)  # the runtime's "no previous action" id
CLASSES = {"forward": 1, "right": 2, "left": 3, "stop": 0, "down": 5}


class DatasetError(Exception):
    pass


# ----------------------------------------------------------------------------------------- data


def load_dataset(path: Path) -> dict:
    index_path = path / "index.json"
    try:
        index = json.loads(index_path.read_text())
    except (OSError, json.JSONDecodeError) as e:
        raise DatasetError(f"{index_path}: {e}") from e
    if index.get("vocabulary") != TOKENS:
        raise DatasetError(f"{index_path}: vocabulary {index.get('vocabulary')} differs from {TOKENS}")
    arrays = {}
    for key, spec in index["files"].items():
        f = path / spec["file"]
        a = np.load(f, mmap_mode="r")
        if list(a.shape) != spec["shape"]:
            raise DatasetError(f"{f}: shape {a.shape}, index.json says {spec['shape']}")
        arrays[key] = a
    n = index["samples"]
    for key in ("map_tokens", "view_mean", "label", "case", "episode", "decision"):
        if arrays[key].shape[0] != n:
            raise DatasetError(f"{path / index['files'][key]['file']}: {arrays[key].shape[0]} rows, expected {n}")
    return {"index": index, **arrays}


def projector_session(path: Path):
    import onnx
    import onnxruntime as ort

    model = onnx.load(str(path))
    ops = sorted({n.op_type for n in model.graph.node})
    linear = set(ops) <= {"MatMul", "Add", "Gemm", "Identity", "Constant"}
    if not linear:
        print(f"warning: projector {path} is not linear ({ops}); view/history means are then approximate",
              file=sys.stderr)
    so = ort.SessionOptions()
    so.intra_op_num_threads = int(os.environ.get("AERONAV_THREADS", "2"))
    sess = ort.InferenceSession(str(path), so, providers=["CPUExecutionProvider"])
    return sess, linear


def project(sess, x: np.ndarray, chunk: int = 512) -> np.ndarray:
    """x [N, T, D] (any float) → [N, T, d] float32 through the projector graph."""
    name = sess.get_inputs()[0].name
    out = []
    for i in range(0, len(x), chunk):
        out.append(sess.run(None, {name: np.asarray(x[i:i + chunk], dtype=np.float32)})[0])
    return np.concatenate(out, axis=0) if out else np.zeros((0,) + x.shape[1:-1] + (256,), np.float32)


def features(ds: dict, sess, history_size: int, history_mode: str) -> dict:
    """Everything the policy sees, per sample, as the runtime would feed it."""
    t = time.time()
    grid = project(sess, ds["map_tokens"])                      # [N, 49, d]
    view = project(sess, ds["view_mean"][:, None, :])[:, 0]     # [N, d]
    map_mean = grid.mean(axis=1)
    n, d = view.shape
    labels = np.asarray(ds["label"], dtype=np.int64)
    case = np.asarray(ds["case"])
    episode = np.asarray(ds["episode"])
    decision = np.asarray(ds["decision"])
    hist_map = np.zeros((n, d), np.float32)
    hist_view = np.zeros((n, d), np.float32)
    hist_any = np.zeros((n,), np.float32)
    prev_hist = np.zeros((n, PAD + 1), np.float32)
    prev_hist[:, PAD] = 1.0
    prev_last = np.full((n,), PAD, np.int64)
    block_pos = np.zeros((n,), np.int64)     # position of the decision in its history window
    teacher = np.where(case == 0)[0]
    order = teacher[np.lexsort((decision[teacher], episode[teacher]))]
    start = 0
    while start < len(order):
        e = episode[order[start]]
        end = start
        while end < len(order) and episode[order[end]] == e:
            end += 1
        rows = order[start:end]
        for j, r in enumerate(rows):
            if j == 0:
                continue
            if history_mode == "reset":
                k = (j - 1) % history_size + 1      # entries after pushing decision j − 1
            else:
                k = min(j, history_size)
            past = rows[j - k:j]
            hist_map[r] = map_mean[past].mean(axis=0)
            hist_view[r] = view[past].mean(axis=0)
            hist_any[r] = 1.0
            counts = np.bincount(labels[past], minlength=PAD + 1).astype(np.float32)
            prev_hist[r] = counts / counts.sum()
            prev_last[r] = labels[past[-1]]
            block_pos[r] = k
        start = end
    instr = np.asarray(ds["instruction"], dtype=np.float32)[episode]
    print(f"features: {n} samples projected in {time.time() - t:.1f} s", file=sys.stderr)
    return {
        "grid": grid, "view": view, "map_mean": map_mean, "hist_map": hist_map, "hist_view": hist_view,
        "hist_any": hist_any, "prev_hist": prev_hist, "prev_last": prev_last, "instr": instr,
        "label": labels, "case": case, "episode": episode, "decision": decision, "block_pos": block_pos,
    }


def merged(parts: list[dict]) -> dict:
    """Features of several datasets as one (episode ids offset so episodes stay apart)."""
    if len(parts) == 1:
        return parts[0]
    out, offset = {}, 0
    shifted = []
    for f in parts:
        g = dict(f)
        g["episode"] = f["episode"] + offset
        offset = int(g["episode"].max()) + 1 if len(g["episode"]) else offset
        shifted.append(g)
    for k in shifted[0]:
        out[k] = np.concatenate([g[k] for g in shifted], axis=0)
    return out


def loss_weights(f: dict, variant: str, history_size: int) -> np.ndarray:
    """Each decision's total weight over the history windows it appears in (see module doc)."""
    w = np.ones(len(f["label"]), np.float32)
    if variant == "last":
        return w
    teacher = np.where(f["case"] == 0)[0]
    for r in teacher:
        j = f["block_pos"][r]            # index of this decision within its reset block
        # The block's length is unknown per row here; windows ending at k = j .. H − 1 contain it
        # (a window holds up to H past decisions plus the current one; the last block of an episode
        # is shorter, approximated by a full one).
        ks = np.arange(j, history_size + 1)
        if variant == "standard":
            w[r] = len(ks)
        elif variant == "linear":
            w[r] = sum((j / k) if k > 0 else 1.0 for k in ks)
        else:
            raise ValueError(f"--loss: expected standard, last or linear, found {variant}")
    return w / w[teacher].mean() if len(teacher) else w


# ---------------------------------------------------------------------------------------- model


def init_params(rng: np.random.Generator, d: int, dt: int, c: int, hidden: int, cells: int) -> dict:
    def lin(n_in, n_out):
        return (rng.standard_normal((n_in, n_out)) / np.sqrt(n_in)).astype(np.float32), np.zeros(n_out, np.float32)

    p = {}
    p["cell_w"], p["cell_b"] = lin(d, c)
    p["view_w"], p["view_b"] = lin(d, 32)
    p["hist_w"], p["hist_b"] = lin(2 * d, 32)
    p["ins_w"], p["ins_b"] = lin(dt, 32)
    p["act_emb"] = (rng.standard_normal((PAD + 1, 16)) * 0.1).astype(np.float32)
    z = cells * c + 32 * 3 + 32
    p["fc1_w"], p["fc1_b"] = lin(z, hidden)
    p["fc2_w"], p["fc2_b"] = lin(hidden, hidden)
    p["out_w"], p["out_b"] = lin(hidden, len(TOKENS))
    return p


def forward(p: dict, x: dict, xp):
    """The policy on normalised inputs; `xp` is jax.numpy or numpy (the same arithmetic)."""
    relu = lambda v: xp.maximum(v, 0.0)  # noqa: E731
    cells = relu(x["grid"] @ p["cell_w"] + p["cell_b"])                  # [B, 49, c]
    flat = cells.reshape(cells.shape[0], -1)
    v = relu(x["view"] @ p["view_w"] + p["view_b"])
    h = relu(xp.concatenate([x["hist_map"], x["hist_view"]], axis=1) @ p["hist_w"] + p["hist_b"])
    h = h * x["hist_any"][:, None]
    i = relu(x["instr"] @ p["ins_w"] + p["ins_b"])
    a = xp.concatenate([p["act_emb"][x["prev_last"]], x["prev_hist"] @ p["act_emb"]], axis=1)
    z = xp.concatenate([flat, v, h, i, a], axis=1)
    z = relu(z @ p["fc1_w"] + p["fc1_b"])
    z = relu(z @ p["fc2_w"] + p["fc2_b"])
    return z @ p["out_w"] + p["out_b"]


def ensemble_forward(members: list[dict], x: dict, xp):
    """One member's logits, or the mean log-probabilities of several (what the export computes)."""
    if len(members) == 1:
        return forward(members[0], x, xp)
    total = 0.0
    for p in members:
        z = forward(p, x, xp)
        z = z - z.max(axis=1, keepdims=True)
        total = total + (z - xp.log(xp.exp(z).sum(axis=1, keepdims=True)))
    return total / len(members)


def normaliser(f: dict) -> dict:
    """Per-channel mean / std of each input group (baked into the exported graph)."""
    def ms(a):
        a = a.reshape(-1, a.shape[-1])
        return a.mean(axis=0).astype(np.float32), (a.std(axis=0) + 1e-3).astype(np.float32)

    teacher_hist = f["hist_any"] > 0
    return {
        "grid": ms(f["grid"]), "view": ms(f["view"]), "instr": ms(f["instr"]),
        "hist_map": ms(f["hist_map"][teacher_hist] if teacher_hist.any() else f["map_mean"]),
        "hist_view": ms(f["hist_view"][teacher_hist] if teacher_hist.any() else f["view"]),
    }


def normalised(f: dict, norm: dict) -> dict:
    """The inputs normalised once (training draws batches from these)."""
    out = dict(f)
    for k in ("grid", "view", "instr", "hist_map", "hist_view"):
        m, s = norm[k]
        out[k] = ((f[k] - m) / s).astype(np.float32)
    out["normalised"] = True
    return out


def batch_inputs(f: dict, norm: dict, idx: np.ndarray, drop_history: np.ndarray | None = None) -> dict:
    x = {}
    for k in ("grid", "view", "instr", "hist_map", "hist_view"):
        if f.get("normalised"):
            x[k] = f[k][idx]
        else:
            m, s = norm[k]
            x[k] = ((f[k][idx] - m) / s).astype(np.float32)
    x["hist_any"] = f["hist_any"][idx].copy()
    x["prev_hist"] = f["prev_hist"][idx].copy()
    x["prev_last"] = f["prev_last"][idx].copy()
    if drop_history is not None:
        # Teach the empty-history input too (the first decision of every episode looks like this).
        x["hist_any"][drop_history] = 0.0
        x["prev_hist"][drop_history] = 0.0
        x["prev_hist"][drop_history, PAD] = 1.0
        x["prev_last"][drop_history] = PAD
    # With no history the runtime passes one zero token with mask 0: the masked means are 0,
    # which after normalisation is −mean/std; the graph zeroes the history branch instead (hist_any).
    return x


def train(f: dict, args) -> tuple[dict, dict, list]:
    import jax
    import jax.numpy as jnp

    rng = np.random.default_rng(args.seed)
    norm = normaliser(f)
    fn = normalised(f, norm)
    n, cells, d = f["grid"].shape
    params = init_params(rng, d, f["instr"].shape[1], args.cell_channels, args.hidden, cells)
    weights = loss_weights(f, args.loss, args.history_size)
    synth = np.where(f["case"] != 0)[0]
    teach = np.where(f["case"] == 0)[0]
    stop_synth = synth[f["case"][synth] == 6]
    move_synth = synth[f["case"][synth] != 6]
    print(f"train: {len(teach)} teacher, {len(synth)} synthetic ({len(stop_synth)} stop) samples; "
          f"loss {args.loss}, synthetic share {args.synthetic_share}, stop share {args.stop_share}",
          file=sys.stderr)

    def loss_fn(p, x, y, w):
        logits = forward(p, x, jnp)
        logp = jax.nn.log_softmax(logits, axis=-1)
        nll = -jnp.take_along_axis(logp, y[:, None], axis=1)[:, 0]
        l2 = sum(jnp.sum(v * v) for k, v in p.items() if k.endswith("_w"))
        return jnp.sum(nll * w) / jnp.sum(w) + args.weight_decay * l2

    grad_fn = jax.jit(jax.value_and_grad(loss_fn))
    m = {k: np.zeros_like(v) for k, v in params.items()}
    v2 = {k: np.zeros_like(v) for k, v in params.items()}
    params = {k: jnp.asarray(v) for k, v in params.items()}
    m = {k: jnp.asarray(a) for k, a in m.items()}
    v2 = {k: jnp.asarray(a) for k, a in v2.items()}

    @jax.jit
    def adam(params, m, v2, g, lr, t):
        b1, b2 = 0.9, 0.999
        m = {k: b1 * m[k] + (1 - b1) * g[k] for k in params}
        v2 = {k: b2 * v2[k] + (1 - b2) * g[k] * g[k] for k in params}
        params = {k: params[k] - lr * (m[k] / (1 - b1 ** t)) / (jnp.sqrt(v2[k] / (1 - b2 ** t)) + 1e-8)
                  for k in params}
        return params, m, v2

    b = args.batch
    n_syn = int(round(b * args.synthetic_share)) if len(synth) else 0
    n_stop = int(round(n_syn * args.stop_share)) if len(stop_synth) else 0
    n_move = n_syn - n_stop
    n_teach = b - n_syn if len(teach) else 0
    log = []
    t0 = time.time()
    for step in range(1, args.steps + 1):
        parts = [rng.choice(teach, n_teach), rng.choice(move_synth, n_move) if n_move else [],
                 rng.choice(stop_synth, n_stop) if n_stop else []]
        idx = np.concatenate([np.asarray(p_, dtype=np.int64) for p_ in parts])
        drop = (f["case"][idx] == 0) & (rng.random(len(idx)) < args.history_dropout)
        x = batch_inputs(fn, norm, idx, drop)
        lr = args.lr * 0.5 * (1 + np.cos(np.pi * min(step / args.steps, 1.0)))
        lr = lr * min(1.0, step / 100)
        loss, g = grad_fn(params, {k: jnp.asarray(a) for k, a in x.items()},
                          jnp.asarray(f["label"][idx]), jnp.asarray(weights[idx]))
        params, m, v2 = adam(params, m, v2, g, lr, step)
        if step % 200 == 0 or step == args.steps:
            log.append({"step": step, "loss": float(loss)})
            print(f"step {step:5d}  loss {float(loss):.4f}  ({time.time() - t0:.0f} s)", file=sys.stderr)
    return {k: np.asarray(a) for k, a in params.items()}, norm, log


# --------------------------------------------------------------------------------------- export


def export(members: list[dict], norm: dict, d: int, dt: int, cells: int, c: int):
    """The trained policy as an ONNX graph with the `citynav_policy` contract. Several members
    share the normalised inputs and their mean log-probabilities are the logits."""
    from builder.onnx_graph import GraphBuilder

    g = GraphBuilder("citynav_policy")
    # The grid is flattened: the graph needs exactly `cells` map tokens (the 7 × 7 of the vision graph).
    mp = g.input("map_tokens", "float32", ["batch", cells, d])
    view = g.input("view_tokens", "float32", ["batch", "view_tokens", d])
    hist = g.input("history_tokens", "float32", ["batch", "history_tokens", d])
    hmask = g.input("history_mask", "float32", ["batch", "history_tokens"])
    ins = g.input("instruction", "float32", ["batch", "instruction_tokens", dt])
    imask = g.input("instruction_mask", "float32", ["batch", "instruction_tokens"])
    prev = g.input("prev_actions", "int64", ["batch", "prev"])

    def affine(x, w, b, name):
        y = g.op("MatMul", [x, g.weight(f"{name}.weight", w)], name=f"{name}.matmul")
        return g.op("Add", [y, g.weight(f"{name}.bias", b)], name=f"{name}.bias_add")

    def normalise(x, key):
        m, s = norm[key]
        y = g.op("Sub", [x, g.weight(f"{key}.mean", m)])
        return g.op("Mul", [y, g.weight(f"{key}.inv_std", (1.0 / s).astype(np.float32))])

    def masked_mean(x, mask):
        """x [B, T, D], mask [B, T] → [B, D] and the mask sum [B, 1]."""
        m3 = g.op("Unsqueeze", [mask, g.const([2])])
        s = g.op("ReduceSum", [g.op("Mul", [x, m3]), g.const([1])], keepdims=0)
        cnt = g.op("ReduceSum", [mask, g.const([1])], keepdims=1)
        return g.op("Div", [s, g.op("Max", [cnt, g.const(1e-6, np.float32)])]), cnt

    relu = lambda x: g.op("Relu", [x])  # noqa: E731
    grid_n = normalise(mp, "grid")
    view_n = normalise(g.op("ReduceMean", [view], axes=[1], keepdims=0), "view")
    # History: entries alternate [map mean, view mean] per past decision.
    big = np.iinfo(np.int64).max
    even = lambda t: g.op("Slice", [t, g.const([0]), g.const([big]), g.const([1]), g.const([2])])  # noqa: E731
    odd = lambda t: g.op("Slice", [t, g.const([1]), g.const([big]), g.const([1]), g.const([2])])  # noqa: E731
    hm, cnt = masked_mean(even(hist), even(hmask))
    hv, _ = masked_mean(odd(hist), odd(hmask))
    any_h = g.op("Min", [cnt, g.const(1.0, np.float32)])                 # [B, 1]
    hcat = g.op("Concat", [normalise(hm, "hist_map"), normalise(hv, "hist_view")], axis=1)
    im, _ = masked_mean(ins, imask)
    instr_n = normalise(im, "instr")
    # (GraphBuilder stores constants at least 1-d, so the last id comes out as [B, 1].)
    last = g.op("Gather", [prev, g.const([-1])], axis=1)                 # [B, 1]

    def member(params: dict, prefix: str) -> str:
        # Map grid: per-cell features, flattened in cell order.
        cells_x = relu(affine(grid_n, params["cell_w"], params["cell_b"], f"{prefix}cell"))
        flat = g.op("Reshape", [cells_x, g.const([0, cells * c])])
        v = relu(affine(view_n, params["view_w"], params["view_b"], f"{prefix}view"))
        h = g.op("Mul", [relu(affine(hcat, params["hist_w"], params["hist_b"], f"{prefix}hist")), any_h])
        i = relu(affine(instr_n, params["ins_w"], params["ins_b"], f"{prefix}ins"))
        # Previous actions: the last one's embedding and the mean embedding.
        emb = g.weight(f"{prefix}act_emb", params["act_emb"])
        a_last = g.op("ReduceMean", [g.op("Gather", [emb, last], axis=0)], axes=[1], keepdims=0)
        a_mean = g.op("ReduceMean", [g.op("Gather", [emb, prev], axis=0)], axes=[1], keepdims=0)
        z = g.op("Concat", [flat, v, h, i, a_last, a_mean], axis=1)
        z = relu(affine(z, params["fc1_w"], params["fc1_b"], f"{prefix}fc1"))
        z = relu(affine(z, params["fc2_w"], params["fc2_b"], f"{prefix}fc2"))
        return affine(z, params["out_w"], params["out_b"], f"{prefix}out")

    if len(members) == 1:
        logits = member(members[0], "")
    else:
        logp = [g.op("LogSoftmax", [member(p, f"m{k}.")], axis=1) for k, p in enumerate(members)]
        logits = g.op("Mul", [g.op("Sum", logp), g.const(1.0 / len(members), np.float32)])
    g.output(logits, "action_logits", "float32", ["batch", len(TOKENS)])
    return g.model(doc="aeronav CityNav policy, trained by models/training/citynav.py")


# ------------------------------------------------------------------------------------ evaluation


class RuntimeInputs:
    """Builds, for one sample, exactly the tensors the Rust pipeline passes (batch 1)."""

    def __init__(self, f: dict, history_size: int, history_mode: str):
        self.f = f
        self.h = history_size
        self.mode = history_mode
        # Teacher rows in decision order per episode, for the history.
        self.rows = {}
        for r in np.where(f["case"] == 0)[0]:
            self.rows.setdefault(int(f["episode"][r]), []).append(r)
        for e in self.rows:
            self.rows[e].sort(key=lambda r: f["decision"][r])

    def __call__(self, r: int) -> dict:
        f = self.f
        d = f["grid"].shape[2]
        past = []
        if f["case"][r] == 0 and f["decision"][r] > 0:
            rows = self.rows[int(f["episode"][r])]
            j = rows.index(r)
            k = (j - 1) % self.h + 1 if self.mode == "reset" else min(j, self.h)
            past = rows[j - k:j]
        if past:
            hist = np.stack([np.stack([f["map_mean"][p], f["view"][p]]) for p in past]).reshape(1, -1, d)
            hmask = np.ones((1, hist.shape[1]), np.float32)
            prev = np.asarray([[f["label"][p] for p in past]], np.int64)
        else:
            hist = np.zeros((1, 1, d), np.float32)
            hmask = np.zeros((1, 1), np.float32)
            prev = np.asarray([[PAD]], np.int64)
        instr = f["instr"][r][None, None, :]
        return {
            "map_tokens": f["grid"][r][None].astype(np.float32),
            "view_tokens": f["view"][r][None, None, :].astype(np.float32),
            "history_tokens": hist.astype(np.float32),
            "history_mask": hmask,
            "instruction": instr.astype(np.float32),
            "instruction_mask": np.ones((1, 1), np.float32),
            "prev_actions": prev,
        }


def action_accuracy(onnx_path: Path, f: dict, history_size: int) -> dict:
    """Accuracy per expected action (primitive level) and per case group, through ONNX Runtime."""
    import onnxruntime as ort

    so = ort.SessionOptions()
    so.intra_op_num_threads = int(os.environ.get("AERONAV_THREADS", "2"))
    sess = ort.InferenceSession(str(onnx_path), so, providers=["CPUExecutionProvider"])
    inputs = RuntimeInputs(f, history_size, "reset")
    synth = np.where(f["case"] != 0)[0]
    pred = np.zeros(len(f["label"]), np.int64) - 1
    for r in synth:
        pred[r] = int(np.argmax(sess.run(None, inputs(int(r)))[0][0]))
    out = {}
    for group, cases in (("landmark", (1, 2)), ("target", (4, 5, 6)), ("all", (1, 2, 4, 5, 6))):
        rows = synth[np.isin(f["case"][synth], cases)]
        for cname, prim in CLASSES.items():
            sel = rows[PRIMITIVE[f["label"][rows]] == prim]
            if len(sel):
                acc = float(np.mean(PRIMITIVE[pred[sel]] == prim))
                out[f"{group}/{cname}"] = {"accuracy": round(acc, 4), "n": int(len(sel))}
    exact = float(np.mean(pred[synth] == f["label"][synth])) if len(synth) else float("nan")
    out["all/exact_token"] = {"accuracy": round(exact, 4), "n": int(len(synth))}
    return out


def teacher_accuracy(members, norm, f) -> float:
    t = np.where(f["case"] == 0)[0]
    if not len(t):
        return float("nan")
    logits = ensemble_forward(members, batch_inputs(f, norm, t), np)
    return float(np.mean(np.argmax(logits, axis=1) == f["label"][t]))


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("--data", type=Path, nargs="+", required=True,
                    help="training datasets (aeronav dataset citynav), used together")
    ap.add_argument("--eval", type=Path, help="held-out synthetic evaluation dataset")
    ap.add_argument("--bundle", type=Path, default=MODELS_DIR / "default", help="bundle whose projector is the fallback")
    ap.add_argument("--projector", type=Path, help="projector graph (default: models/trained/projector.onnx, else the bundle's)")
    ap.add_argument("--out", type=Path, default=MODELS_DIR / "trained" / "citynav_policy.onnx")
    ap.add_argument("--report", type=Path, help="write the training report (JSON) here")
    ap.add_argument("--loss", choices=["standard", "last", "linear"], default="linear")
    ap.add_argument("--synthetic-share", type=float, default=0.3)
    ap.add_argument("--stop-share", type=float, default=0.3)
    ap.add_argument("--history-size", type=int, default=16)
    ap.add_argument("--history-mode", choices=["reset", "sliding"], default="reset")
    ap.add_argument("--history-dropout", type=float, default=0.2)
    ap.add_argument("--steps", type=int, default=3000)
    ap.add_argument("--batch", type=int, default=256)
    ap.add_argument("--lr", type=float, default=2e-3)
    ap.add_argument("--weight-decay", type=float, default=1e-5)
    ap.add_argument("--cell-channels", type=int, default=16)
    ap.add_argument("--hidden", type=int, default=256)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--ensemble", type=int, default=3,
                    help="train this many members (seeds SEED, SEED + 1, …) and export their mean log-probabilities")
    ap.add_argument("--test", type=Path, help="synthetic test dataset (reported, never used to choose anything)")
    args = ap.parse_args(argv)
    if args.ensemble < 1:
        ap.error(f"--ensemble: expected at least 1 member, found {args.ensemble}")
    for name in ("synthetic_share", "stop_share"):
        if not 0.0 <= getattr(args, name) <= 1.0:
            ap.error(f"--{name.replace('_', '-')}: expected a fraction in [0, 1], found {getattr(args, name)}")

    t0 = time.time()
    proj = args.projector
    if proj is None:
        trained = MODELS_DIR / "trained" / "projector.onnx"
        proj = trained if trained.is_file() else args.bundle / "projector.onnx"
    sess, linear = projector_session(proj)
    print(f"projector: {proj} ({'linear' if linear else 'NOT linear'})", file=sys.stderr)
    f = merged([features(load_dataset(p), sess, args.history_size, args.history_mode) for p in args.data])
    members, log = [], []
    for k in range(args.ensemble):
        params, norm, member_log = train(f, argparse.Namespace(**{**vars(args), "seed": args.seed + k}))
        members.append(params)
        log.append(member_log)
    log = log[0] if args.ensemble == 1 else log
    n, cells, d = f["grid"].shape
    model = export(members, norm, d, f["instr"].shape[1], cells, args.cell_channels)
    import onnx

    onnx.checker.check_model(model)
    args.out.parent.mkdir(parents=True, exist_ok=True)
    onnx.save(model, str(args.out))
    size_mb = args.out.stat().st_size / 1e6
    print(f"wrote {args.out} ({size_mb:.2f} MB)", file=sys.stderr)

    # The exported graph must compute what was trained: compare on a few samples.
    import onnxruntime as ort

    check = ort.InferenceSession(str(args.out), providers=["CPUExecutionProvider"])
    ri = RuntimeInputs(f, args.history_size, args.history_mode)
    rng = np.random.default_rng(args.seed + 1)
    worst = 0.0
    for r in rng.choice(n, min(32, n), replace=False):
        onnx_logits = check.run(None, ri(int(r)))[0][0]
        np_logits = ensemble_forward(members, batch_inputs(f, norm, np.asarray([r])), np)[0]
        worst = max(worst, float(np.max(np.abs(onnx_logits - np_logits))))
    print(f"export check: max |onnx − numpy| logit difference {worst:.2e}", file=sys.stderr)
    if worst > 1e-3:
        raise SystemExit(f"exported graph disagrees with the trained model (max logit difference {worst})")

    report = {
        "args": {k: str(v) for k, v in vars(args).items()},
        "projector": str(proj), "projector_linear": linear,
        "samples": int(n), "train_teacher_token_accuracy": round(teacher_accuracy(members, norm, f), 4),
        "train_synthetic": action_accuracy(args.out, f, args.history_size),
        "log": log, "onnx_mb": round(size_mb, 3), "export_max_logit_diff": worst,
    }
    if args.eval:
        fe = features(load_dataset(args.eval), sess, args.history_size, args.history_mode)
        report["eval_synthetic"] = action_accuracy(args.out, fe, args.history_size)
    if args.test:
        ft = features(load_dataset(args.test), sess, args.history_size, args.history_mode)
        report["test_synthetic"] = action_accuracy(args.out, ft, args.history_size)
    report["seconds"] = round(time.time() - t0, 1)
    text = json.dumps(report, indent=2)
    print(text)
    if args.report:
        args.report.write_text(text)
    return 0


def run_all(argv) -> int:
    """`all`: write the training, evaluation (val-unseen) and test (test-unseen) datasets with the
    aeronav binary, then train."""
    import subprocess

    root = MODELS_DIR.parent
    ap = argparse.ArgumentParser(prog="citynav.py all", description=run_all.__doc__)
    ap.add_argument("--work", type=Path, required=True, help="where the datasets and the report go")
    ap.add_argument("--out", type=Path, default=MODELS_DIR / "trained", help="directory for citynav_policy.onnx")
    ap.add_argument("--aeronav", type=Path, default=root / "target" / "release" / "aeronav")
    ap.add_argument("--bundle", type=Path, default=MODELS_DIR / "default")
    ap.add_argument("--teacher-episodes", type=int, default=100)
    ap.add_argument("--episodes", type=int, default=700)
    ap.add_argument("--episodes-per-world", type=int, default=5)
    ap.add_argument("--synthetic", type=int, default=24000)
    ap.add_argument("--eval-synthetic", type=int, default=2400)
    ap.add_argument("--test-synthetic", type=int, default=3000)
    ap.add_argument("--stop-share", type=float, default=0.3)
    a, rest = ap.parse_known_args(argv)
    a.work.mkdir(parents=True, exist_ok=True)
    sets = {
        "train": ["--split", "train", "--teacher-episodes", str(a.teacher_episodes), "--episodes", str(a.episodes),
                  "--episodes-per-world", str(a.episodes_per_world), "--synthetic", str(a.synthetic), "--seed", "0"],
        "eval": ["--split", "val-unseen", "--teacher-episodes", "0", "--episodes", "100",
                 "--synthetic", str(a.eval_synthetic), "--seed", "1"],
        "test": ["--split", "test-unseen", "--teacher-episodes", "0", "--episodes", "100",
                 "--synthetic", str(a.test_synthetic), "--seed", "2"],
    }
    for name, extra in sets.items():
        if (a.work / name / "index.json").is_file():
            continue
        cmd = [str(a.aeronav), "dataset", "citynav", "--bundle", str(a.bundle), "--out", str(a.work / name),
               "--stop-share", str(a.stop_share), *extra]
        print("+", " ".join(cmd), file=sys.stderr)
        subprocess.run(cmd, check=True)
    return main(["--data", str(a.work / "train"), "--eval", str(a.work / "eval"), "--test", str(a.work / "test"),
                 "--bundle", str(a.bundle),
                 "--stop-share", str(a.stop_share), "--out", str(a.out / "citynav_policy.onnx"),
                 "--report", str(a.out / "citynav_training.json"), *rest])


if __name__ == "__main__":
    if len(sys.argv) > 1 and sys.argv[1] == "all":
        sys.exit(run_all(sys.argv[2:]))
    sys.exit(main())
