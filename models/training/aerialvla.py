"""Trains the AerialVLA pipeline's trainable graphs — projector, STA, fusion policy and heads — on
datasets written by `aeronav dataset aerialvla` (features from the runtime's own sessions), and
exports them as ONNX with the role contracts (runtime/core/src/contract.rs).

    python -m training.aerialvla train --data DIR[,DIR…] [--ratio-data DIR --ratio 1:2] --out DIR
    python -m training.aerialvla check --graphs DIR --data DIR     # ONNX Runtime vs JAX on samples

What is learned, and why it can be trained on means: the projector is linear (MatMul + Add), so the
mean of projected tokens is the projection of the mean token; the datasets store the backbone's
raw tokens averaged over each image and, for the sta crops, over each radius. The exported graphs
take the runtime's full token tensors and do the averaging themselves, so training and inference
compute the same function.

- projector: linear 1280 → 256.
- sta: per past step, h = W_q·q̄ + Σ_r W_r·c̄_r + b + ε(step): q̄ the step's pooled view tokens, c̄_r
  the mean of the map cells within radius r of its waypoint (the cells' weights within a radius are
  uniform: the cross-attention's keys are not learned here), ε a learned temporal embedding.
- policy: view and map means; attention pooling over the history tokens; the dialogue's MiniLM states
  through a linear map, a recency code (how many tokens follow each token), one transformer block and
  attention pooling with four learned queries; an MLP to five action-query states.
- heads: one linear map per action query (horizontal, vertical, stop, progress, ask).

Losses: Huber on the optimal move (horizontal / 50 m, vertical / 10 m: pnaq's scales), binary cross
entropy on stop, ask (before-ask samples only) and the progress label.
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import time
from pathlib import Path

import numpy as np

D_MODEL = 256
D_VISION = 1280
D_TEXT = 384
D_DIALOGUE = 128
HEADS = 4
DIALOGUE_QUERIES = 4
HIDDEN = 512
QUERIES = 5
TEMPORAL = 512
RECENCY_SCALES = (4.0, 16.0, 64.0)
DROP_VISUAL = 0.3
DROP_DIALOGUE = 0.1
DROP_HIDDEN = 0.2
WEIGHT_DECAY = 0.02
POSE_FEATURES = 3  # altitude / 100 m, sin and cos of the heading
H_SCALE = 50.0   # pnaq horizontal_scale_m
V_SCALE = 10.0   # pnaq vertical_scale_m


# ------------------------------------------------------------------------------------------------
# Data


class Dataset:
    """One or more dataset directories, concatenated; states and samples keep their link."""

    def __init__(self, dirs: list[str]):
        parts = [self._load(d) for d in dirs]
        offset = 0
        rows = []
        for p in parts:
            rows.append(p["state_row"] + offset)
            offset += p["view"].shape[0]
        self.view = np.concatenate([p["view"] for p in parts])
        self.map = np.concatenate([p["map"] for p in parts])
        self.sta = np.concatenate([p["sta"] for p in parts])
        self.sta_mask = np.concatenate([p["sta_mask"] for p in parts])
        self.sta_step = np.concatenate([p["sta_step"] for p in parts])
        self.geometry = np.concatenate([p["geometry"] for p in parts])
        self.dialogue = np.concatenate([p["dialogue"] for p in parts])
        self.dialogue_mask = np.concatenate([p["dialogue_mask"] for p in parts])
        self.labels = np.concatenate([p["labels"] for p in parts])
        self.state_row = np.concatenate(rows)
        self.episode = np.concatenate([p["episode"] for p in parts])

    @staticmethod
    def _load(d: str) -> dict:
        out = {k: np.load(os.path.join(d, f"{k}.npy"), mmap_mode="r") for k in (
            "view", "map", "sta", "sta_mask", "sta_step", "geometry", "dialogue", "dialogue_mask", "labels",
            "state_row")}
        out = {k: np.asarray(v) for k, v in out.items()}
        with open(os.path.join(d, "index.json")) as f:
            index = json.load(f)
        out["episode"] = np.array([f"{d}:{s['episode']}" for s in index["samples"]])
        return out

    def __len__(self):
        return self.labels.shape[0]

    def batch(self, idx: np.ndarray, radii: tuple[int, ...] | None = None) -> dict:
        rows = self.state_row[idx]
        sta = self.sta[rows].astype(np.float32)
        if radii is not None:
            keep = [0] + [1 + r for r in radii]
            sta = sta[:, :, keep]
        return {
            "view": self.view[rows].astype(np.float32),
            "map": self.map[rows].astype(np.float32),
            "sta": sta,
            "sta_mask": self.sta_mask[rows].astype(np.float32),
            "sta_step": np.minimum(self.sta_step[rows], TEMPORAL - 1).astype(np.int32),
            "dialogue": self.dialogue[idx].astype(np.float32),
            "dialogue_mask": self.dialogue_mask[idx].astype(np.float32),
            "labels": self.labels[idx].astype(np.float32),
            "pose": self.geometry[rows, :4].astype(np.float32),
        }


# ------------------------------------------------------------------------------------------------
# Model (JAX). The same arithmetic is written out again as ONNX in `export`.


def init_params(seed: int, radii: int) -> dict:
    rng = np.random.default_rng(seed)

    def lin(n_in, n_out, scale=1.0):
        return {"w": (rng.standard_normal((n_in, n_out)) * scale / np.sqrt(n_in)).astype(np.float32),
                "b": np.zeros(n_out, np.float32)}

    return {
        "projector": lin(D_VISION, D_MODEL),
        "sta": {
            "q": lin(D_MODEL, D_MODEL),
            "r": (rng.standard_normal((radii, D_MODEL, D_MODEL)) / np.sqrt(D_MODEL * radii)).astype(np.float32),
            "temporal": (rng.standard_normal((TEMPORAL, D_MODEL)) * 0.02).astype(np.float32),
        },
        "policy": {
            "hist_query": (rng.standard_normal(D_MODEL) * 0.1).astype(np.float32),
            "dia_in": lin(D_TEXT, D_DIALOGUE),
            "recency": lin(len(RECENCY_SCALES), D_DIALOGUE),
            "ln1": {"g": np.ones(D_DIALOGUE, np.float32), "b": np.zeros(D_DIALOGUE, np.float32)},
            "qkv": lin(D_DIALOGUE, 3 * D_DIALOGUE),
            "attn_out": lin(D_DIALOGUE, D_DIALOGUE),
            "ln2": {"g": np.ones(D_DIALOGUE, np.float32), "b": np.zeros(D_DIALOGUE, np.float32)},
            "ff1": lin(D_DIALOGUE, 2 * D_DIALOGUE),
            "ff2": lin(2 * D_DIALOGUE, D_DIALOGUE),
            "pool_queries": (rng.standard_normal((DIALOGUE_QUERIES, D_DIALOGUE)) / np.sqrt(D_DIALOGUE)).astype(np.float32),
            "fc1": lin(3 * D_MODEL + 1 + POSE_FEATURES + DIALOGUE_QUERIES * D_DIALOGUE, HIDDEN),
            "fc2": lin(HIDDEN, QUERIES * D_MODEL),
        },
        "heads": {
            "direction": lin(D_MODEL, 2), "distance": lin(D_MODEL, 1),
            "vertical": lin(D_MODEL, 1), "stop_logit": lin(D_MODEL, 1),
            "progress_logit": lin(D_MODEL, 1), "ask_logit": lin(D_MODEL, 1),
        },
    }


HEAD_TOKENS = {"horizontal": 0, "vertical": 1, "stop_logit": 2, "progress_logit": 3, "ask_logit": 4}
# The horizontal move is a unit direction times a distance (both from act token 0): the answers
# give the two separately ("to the southeast", "about 40 meters"), and a product is hard for an
# MLP to learn from a few thousand samples.
LINEAR_HEADS = ("vertical", "stop_logit", "progress_logit", "ask_logit")


def forward(p, b, switches, key=None):
    """Batch forward pass on the datasets' mean features. `switches`: map / sta / dialogue on-off.
    With a PRNG `key` (training) the fused features get dropout; the exported graphs have none."""
    import jax
    import jax.numpy as jnp

    def dropout(x, rate, k):
        if key is None:
            return x
        keep = jax.random.bernoulli(jax.random.fold_in(key, k), 1.0 - rate, x.shape)
        return jnp.where(keep, x / (1.0 - rate), 0.0)

    def linear(x, l):
        return x @ l["w"] + l["b"]

    def layer_norm(x, l):
        mu = x.mean(-1, keepdims=True)
        var = ((x - mu) ** 2).mean(-1, keepdims=True)
        return (x - mu) / jnp.sqrt(var + 1e-5) * l["g"] + l["b"]

    P = p["projector"]
    v = linear(b["view"], P)
    m = linear(b["map"], P) * switches["map"]
    # STA on projected pooled crops.
    q = linear(b["sta"][:, :, 0], P)                                  # [B,H,D]
    c = linear(b["sta"][:, :, 1:], P)                                 # [B,H,R,D]
    s = p["sta"]
    h = q @ s["q"]["w"] + s["q"]["b"] + jnp.einsum("bhrd,rde->bhe", c, s["r"]) + s["temporal"][b["sta_step"]]
    hm = b["sta_mask"] * switches["sta"]                              # [B,H]
    pp = p["policy"]
    scores = (h @ pp["hist_query"]) / np.sqrt(D_MODEL) + (1.0 - hm) * -1e9
    a = jax.nn.softmax(scores, axis=-1) * hm
    h_pool = jnp.einsum("bh,bhd->bd", a, h)
    count = jnp.log1p(hm.sum(-1, keepdims=True))
    # Dialogue.
    dm = b["dialogue_mask"] * switches["dialogue"]
    x = linear(b["dialogue"], pp["dia_in"])                           # [B,L,Dd]
    after = jnp.flip(jnp.cumsum(jnp.flip(dm, -1), -1), -1)            # tokens from i to the end
    rec = jnp.stack([jnp.exp(-after / sc) for sc in RECENCY_SCALES], -1)
    x = x + linear(rec, pp["recency"])
    y = layer_norm(x, pp["ln1"])
    qkv = linear(y, pp["qkv"])
    Bn, L = x.shape[0], x.shape[1]
    dh = D_DIALOGUE // HEADS
    qh, kh, vh = [t.reshape(Bn, L, HEADS, dh).transpose(0, 2, 1, 3) for t in jnp.split(qkv, 3, -1)]
    att = qh @ kh.transpose(0, 1, 3, 2) / np.sqrt(dh) + ((1.0 - dm) * -1e9)[:, None, None, :]
    att = jax.nn.softmax(att, -1)
    o = (att @ vh).transpose(0, 2, 1, 3).reshape(Bn, L, D_DIALOGUE)
    x = x + linear(o, pp["attn_out"])
    x = x + linear(jax.nn.relu(linear(layer_norm(x, pp["ln2"]), pp["ff1"])), pp["ff2"])
    ps = jnp.einsum("qd,bld->bql", pp["pool_queries"], x) / np.sqrt(D_DIALOGUE) + ((1.0 - dm) * -1e9)[:, None, :]
    pa = jax.nn.softmax(ps, -1) * dm[:, None, :]
    d_pool = jnp.einsum("bql,bld->bqd", pa, x).reshape(Bn, DIALOGUE_QUERIES * D_DIALOGUE)
    yaw = b["pose"][:, 3] * (np.pi / 180.0)
    pose = jnp.stack([b["pose"][:, 2] / 100.0, jnp.sin(yaw), jnp.cos(yaw)], -1)
    z = jnp.concatenate([dropout(v, DROP_VISUAL, 1), dropout(m, DROP_VISUAL, 2), dropout(h_pool, DROP_VISUAL, 3),
                         count, pose, dropout(d_pool, DROP_DIALOGUE, 4)], -1)
    hidden = dropout(jax.nn.relu(linear(z, pp["fc1"])), DROP_HIDDEN, 5)
    act = jnp.tanh(linear(hidden, pp["fc2"])).reshape(Bn, QUERIES, D_MODEL)
    out = {name: linear(act[:, i], p["heads"][name]) for name, i in HEAD_TOKENS.items() if name in LINEAR_HEADS}
    u = linear(act[:, 0], p["heads"]["direction"])
    u = u / jnp.sqrt((u * u).sum(-1, keepdims=True) + 1e-6)
    out["horizontal"] = u * jax.nn.softplus(linear(act[:, 0], p["heads"]["distance"]))
    return out


def loss_fn(p, b, switches, key=None, horizontal_loss="separate"):
    import jax
    import jax.numpy as jnp

    out = forward(p, b, switches, key)
    lab = b["labels"]
    target_h = lab[:, 0:2] / H_SCALE
    target_v = lab[:, 2:3] / V_SCALE

    def huber(e, d=0.05):
        a = jnp.abs(e)
        return jnp.where(a < d, 0.5 * a * a / d, a - 0.5 * d)

    def bce(logit, y):
        return jnp.maximum(logit, 0) - logit * y + jnp.log1p(jnp.exp(-jnp.abs(logit)))

    move = 1.0 - lab[:, 3:4]
    if horizontal_loss == "product":
        l_h = (huber(out["horizontal"] - target_h) * move).sum(-1).mean() * 4.0
    else:
        # Direction and distance on their own: a loss on the product lets an uncertain direction
        # shrink the distance (the drone then creeps towards far goals).
        pred = out["horizontal"]
        dist_pred = jnp.sqrt((pred * pred).sum(-1) + 1e-9) * H_SCALE
        dist_true = jnp.sqrt((target_h * target_h).sum(-1) + 1e-9) * H_SCALE
        cos = (pred * target_h).sum(-1) / (dist_pred * dist_true / H_SCALE ** 2 + 1e-6)
        w_dir = jnp.minimum(dist_true / 20.0, 1.0) * move[:, 0]
        l_dir = ((1.0 - cos) * w_dir).sum() / jnp.maximum(w_dir.sum(), 1.0)
        l_dist = (jnp.abs(jnp.log1p(dist_pred) - jnp.log1p(dist_true)) * move[:, 0]).mean()
        l_h = 2.0 * l_dir + l_dist
    l_v = (huber(out["vertical"] - target_v) * move).mean()
    l_stop = bce(out["stop_logit"], lab[:, 3:4]).mean()
    l_prog = bce(out["progress_logit"], lab[:, 5:6]).mean() * 0.5
    aw = lab[:, 6:7]
    l_ask = (bce(out["ask_logit"], lab[:, 4:5]) * aw).sum() / jnp.maximum(aw.sum(), 1.0) * 0.5
    total = l_h + l_v + l_stop + l_prog + l_ask
    return total, {"horizontal": l_h, "vertical": l_v, "stop": l_stop, "progress": l_prog, "ask": l_ask}


def train(args) -> dict:
    import jax
    import jax.numpy as jnp

    rng = np.random.default_rng(args.seed)
    radii = tuple(int(r) for r in args.radii.split(",")) if args.radii else None
    parts = []
    if args.data:
        parts.append(("V_g", Dataset(args.data.split(","))))
    if args.otda_data:
        parts.append(("V_o", Dataset(args.otda_data.split(","))))
    # V_o : V_g mixing: sample each batch's share from each source.
    ratio_o, ratio_g = (float(x) for x in args.ratio.split(":"))
    shares = {"V_g": ratio_g, "V_o": ratio_o}
    parts = [(n, d) for n, d in parts if shares[n] > 0]
    total_share = sum(shares[n] for n, _ in parts)
    switches = {"map": float(not args.no_map), "sta": float(not args.no_sta), "dialogue": 1.0}
    n_radii = len(radii) if radii is not None else parts[0][1].sta.shape[2] - 1
    init = init_params(args.seed, n_radii)
    frozen_projector = args.projector_from is not None
    if frozen_projector:
        # Both pipelines share the projector: later models keep the first round's, so every graph
        # trained after it (and the CityNav policy) sees the same embeddings.
        source = dict(np.load(Path(args.projector_from) / "params.npz", allow_pickle=True))["params"].item()
        init["projector"] = source["projector"]
    params = jax.tree_util.tree_map(jnp.asarray, init)

    # Validation: whole episodes held out of each part.
    splits = {}
    for name, d in parts:
        eps = np.unique(d.episode)
        rng.shuffle(eps)
        held = set(eps[: max(1, len(eps) // 10)])
        is_val = np.array([e in held for e in d.episode])
        splits[name] = (np.nonzero(~is_val)[0], np.nonzero(is_val)[0])

    lr = args.lr
    source_projector = jax.tree_util.tree_map(jnp.asarray, init["projector"])
    opt_m = jax.tree_util.tree_map(jnp.zeros_like, params)
    opt_v = jax.tree_util.tree_map(jnp.zeros_like, params)

    bs = args.batch
    train_n = sum(len(splits[n][0]) for n, _ in parts)
    steps_per_epoch = max(1, train_n // bs)
    total_steps = float(steps_per_epoch * args.epochs)

    @jax.jit
    def step(params, opt_m, opt_v, t, batch, key):
        (loss, parts_), grads = jax.value_and_grad(loss_fn, has_aux=True)(params, batch, switches, key,
                                                                            args.horizontal_loss)
        if frozen_projector:
            grads = {**grads, "projector": jax.tree_util.tree_map(jnp.zeros_like, grads["projector"])}
        b1, b2 = 0.9, 0.999
        opt_m = jax.tree_util.tree_map(lambda m, g: b1 * m + (1 - b1) * g, opt_m, grads)
        opt_v = jax.tree_util.tree_map(lambda v, g: b2 * v + (1 - b2) * g * g, opt_v, grads)
        lr_t = lr * jnp.minimum(1.0, t / 200.0) * 0.5 * (1.0 + jnp.cos(jnp.pi * jnp.minimum(t / total_steps, 1.0)))
        params = jax.tree_util.tree_map(
            lambda p, m, v: p - lr_t * (m / (1 - b1 ** t)) / (jnp.sqrt(v / (1 - b2 ** t)) + 1e-8) - lr_t * WEIGHT_DECAY * p,
            params, opt_m, opt_v)
        if frozen_projector:
            params = {**params, "projector": source_projector}
        return params, opt_m, opt_v, loss, parts_

    eval_loss = jax.jit(lambda p, b: loss_fn(p, b, switches, None, args.horizontal_loss))
    t = 0
    log = []
    t0 = time.time()
    for epoch in range(args.epochs):
        for _ in range(steps_per_epoch):
            t += 1
            pieces = []
            for name, d in parts:
                k = max(1, int(round(bs * shares[name] / total_share)))
                idx = rng.choice(splits[name][0], size=k)
                pieces.append(d.batch(idx, radii))
            batch = {k: np.concatenate([p[k] for p in pieces])[:bs] for k in pieces[0]}
            key = jax.random.PRNGKey(args.seed * 100003 + t)
            params, opt_m, opt_v, loss, _ = step(params, opt_m, opt_v, jnp.float32(t), batch, key)
        val = {}
        for name, d in parts:
            vi = splits[name][1]
            if len(vi) == 0:
                continue
            tot, comp = [], []
            for k in range(0, len(vi), bs):
                b = d.batch(vi[k:k + bs], radii)
                lv, cv = eval_loss(params, b)
                tot.append(float(lv) * len(b["labels"]))
                comp.append({kk: float(vv) * len(b["labels"]) for kk, vv in cv.items()})
            val[name] = {"loss": sum(tot) / len(vi), **{kk: sum(c[kk] for c in comp) / len(vi) for kk in comp[0]}}
        entry = {"epoch": epoch + 1, "train_loss": float(loss), "val": val, "seconds": round(time.time() - t0, 1)}
        log.append(entry)
        print(json.dumps(entry), flush=True)
    params = jax.tree_util.tree_map(np.asarray, params)
    return {"params": params, "log": log, "radii": radii, "n_radii": n_radii,
            "switches": switches}


# ------------------------------------------------------------------------------------------------
# Export


def export(params: dict, out: Path, radii_used: tuple[int, ...] | None, all_radii: int, switches: dict) -> None:
    import onnx

    sys.path.insert(0, str(Path(__file__).resolve().parents[1]))
    from builder.onnx_graph import GraphBuilder

    out.mkdir(parents=True, exist_ok=True)

    def lin(g, x, l, name):
        y = g.op("MatMul", [x, g.weight(f"{name}.weight", l["w"])])
        return g.op("Add", [y, g.weight(f"{name}.bias", l["b"])])

    def masked_bias(g, mask):
        return g.op("Mul", [g.op("Sub", [g.const(1.0, np.float32), mask]), g.const(-1e9, np.float32)])

    # projector
    g = GraphBuilder("projector")
    x = g.input("features", "float32", ["batch", "tokens", D_VISION])
    g.output(lin(g, x, params["projector"], "proj"), "embeddings", "float32", ["batch", "tokens", D_MODEL])
    onnx.save(g.model(doc="aeronav trained projector: linear"), out / "projector.onnx")

    # sta: [S,Nq,D], [S,K,D], [S,R,K], [S,1] -> [S,1,D]
    g = GraphBuilder("sta")
    q = g.input("query", "float32", ["steps", "n_tau", D_MODEL])
    ctx = g.input("context", "float32", ["steps", "cells", D_MODEL])
    mask = g.input("context_mask", "float32", ["steps", all_radii, "cells"])
    step = g.input("step_index", "int64", ["steps", 1])
    s = params["sta"]
    qm = g.op("ReduceMean", [q], axes=[1], keepdims=0)              # [S,D]
    sums = g.op("MatMul", [mask, ctx])                                   # [S,R,D]
    counts = g.op("Max", [g.op("ReduceSum", [mask, g.const([2])], keepdims=1), g.const(1.0, np.float32)])
    means = g.op("Div", [sums, counts])                                  # [S,R,D]
    used = list(range(all_radii)) if radii_used is None else list(radii_used)
    w_full = np.zeros((all_radii, D_MODEL, D_MODEL), np.float32)
    for k, r in enumerate(used):
        w_full[r] = s["r"][k]
    flat = g.op("Reshape", [means, g.const([0, all_radii * D_MODEL])])
    h = g.op("Add", [g.op("MatMul", [qm, g.weight("q.weight", s["q"]["w"])]), g.weight("q.bias", s["q"]["b"])])
    h = g.op("Add", [h, g.op("MatMul", [flat, g.weight("radius.weight", w_full.reshape(all_radii * D_MODEL, D_MODEL))])])
    temb = g.op("Gather", [g.weight("temporal.weight", s["temporal"]), step])   # [S,1,D]
    h = g.op("Add", [g.op("Unsqueeze", [h, g.const([1])]), temb])
    g.output(h, "history", "float32", ["steps", "history_tokens", D_MODEL])
    onnx.save(g.model(doc="aeronav trained STA: radius-pooled crops, temporal embedding"), out / "sta.onnx")

    # policy
    p = params["policy"]
    g = GraphBuilder("policy")
    view = g.input("view", "float32", ["batch", "view_tokens", D_MODEL])
    mp = g.input("map", "float32", ["batch", "map_tokens", D_MODEL])
    hist = g.input("history", "float32", ["batch", "history_tokens", D_MODEL])
    hmask_in = g.input("history_mask", "float32", ["batch", "history_tokens"])
    dia = g.input("dialogue", "float32", ["batch", "dialogue_tokens", D_TEXT])
    dmask = g.input("dialogue_mask", "float32", ["batch", "dialogue_tokens"])
    v = g.op("ReduceMean", [view], axes=[1], keepdims=0)
    m = g.op("ReduceMean", [mp], axes=[1], keepdims=0)
    m = g.op("Mul", [m, g.const(switches["map"], np.float32)])
    hmask = g.op("Mul", [hmask_in, g.const(switches["sta"], np.float32)])
    sc = g.op("MatMul", [hist, g.weight("hist_query", p["hist_query"].reshape(D_MODEL, 1))])    # [B,H,1]
    sc = g.op("Squeeze", [sc, g.const([2])])
    sc = g.op("Add", [g.op("Mul", [sc, g.const(1.0 / np.sqrt(D_MODEL), np.float32)]), masked_bias(g, hmask)])
    a = g.op("Mul", [g.op("Softmax", [sc], axis=-1), hmask])
    h_pool = g.op("Squeeze", [g.op("MatMul", [g.op("Unsqueeze", [a, g.const([1])]), hist]), g.const([1])])
    count = g.op("Log", [g.op("Add", [g.op("ReduceSum", [hmask, g.const([1])], keepdims=1), g.const(1.0, np.float32)])])
    x = lin(g, dia, p["dia_in"], "dia_in")
    after = g.op("CumSum", [dmask, g.const(1)], reverse=1)
    recs = [g.op("Exp", [g.op("Mul", [after, g.const(-1.0 / sc_, np.float32)])]) for sc_ in RECENCY_SCALES]
    rec = g.op("Concat", [g.op("Unsqueeze", [r, g.const([2])]) for r in recs], axis=2)
    x = g.op("Add", [x, lin(g, rec, p["recency"], "recency")])

    def ln(x, l, name):
        return g.op("LayerNormalization", [x, g.weight(f"{name}.g", l["g"]), g.weight(f"{name}.b", l["b"])],
                    axis=-1, epsilon=1e-5)

    y = ln(x, p["ln1"], "ln1")
    qkv = lin(g, y, p["qkv"], "qkv")
    dh = D_DIALOGUE // HEADS
    qh, kh, vh = g.op("Split", [qkv, g.const([D_DIALOGUE] * 3)], axis=2, outputs=3)

    def heads_of(t):
        return g.op("Transpose", [g.op("Reshape", [t, g.const([0, 0, HEADS, dh])])], perm=[0, 2, 1, 3])

    qh, kh, vh = heads_of(qh), heads_of(kh), heads_of(vh)
    att = g.op("Mul", [g.op("MatMul", [qh, g.op("Transpose", [kh], perm=[0, 1, 3, 2])]),
                       g.const(1.0 / np.sqrt(dh), np.float32)])
    kb = g.op("Unsqueeze", [masked_bias(g, dmask), g.const([1, 2])])
    att = g.op("Softmax", [g.op("Add", [att, kb])], axis=-1)
    o = g.op("Transpose", [g.op("MatMul", [att, vh])], perm=[0, 2, 1, 3])
    o = g.op("Reshape", [o, g.const([0, 0, D_DIALOGUE])])
    x = g.op("Add", [x, lin(g, o, p["attn_out"], "attn_out")])
    f = lin(g, g.op("Relu", [lin(g, ln(x, p["ln2"], "ln2"), p["ff1"], "ff1")]), p["ff2"], "ff2")
    x = g.op("Add", [x, f])
    ps = g.op("MatMul", [g.weight("pool_queries", p["pool_queries"]), g.op("Transpose", [x], perm=[0, 2, 1])])
    ps = g.op("Add", [g.op("Mul", [ps, g.const(1.0 / np.sqrt(D_DIALOGUE), np.float32)]),
                      g.op("Unsqueeze", [masked_bias(g, dmask), g.const([1])])])
    pa = g.op("Mul", [g.op("Softmax", [ps], axis=-1), g.op("Unsqueeze", [dmask, g.const([1])])])
    d_pool = g.op("Reshape", [g.op("MatMul", [pa, x]), g.const([0, DIALOGUE_QUERIES * D_DIALOGUE])])
    pose_in = g.input("pose", "float32", ["batch", 4])
    alt = g.op("Slice", [pose_in, g.const([2]), g.const([3]), g.const([1])])
    yaw = g.op("Mul", [g.op("Slice", [pose_in, g.const([3]), g.const([4]), g.const([1])]),
                       g.const(np.pi / 180.0, np.float32)])
    pose_f = g.op("Concat", [g.op("Mul", [alt, g.const(0.01, np.float32)]), g.op("Sin", [yaw]), g.op("Cos", [yaw])],
                  axis=1)
    z = g.op("Concat", [v, m, h_pool, count, pose_f, d_pool], axis=1)
    hdn = g.op("Relu", [lin(g, z, p["fc1"], "fc1")])
    act = g.op("Tanh", [lin(g, hdn, p["fc2"], "fc2")])
    act = g.op("Reshape", [act, g.const([0, QUERIES, D_MODEL])])
    g.output(act, "act", "float32", ["batch", QUERIES, D_MODEL])
    onnx.save(g.model(doc="aeronav trained AerialVLA fusion policy"), out / "policy.onnx")

    # heads
    g = GraphBuilder("heads")
    act = g.input("act", "float32", ["batch", QUERIES, D_MODEL])
    for name, i in HEAD_TOKENS.items():
        tok = g.op("Squeeze", [g.op("Slice", [act, g.const([i]), g.const([i + 1]), g.const([1])]), g.const([1])])
        if name in LINEAR_HEADS:
            g.output(lin(g, tok, params["heads"][name], name), name, "float32", ["batch", 1])
            continue
        u = lin(g, tok, params["heads"]["direction"], "direction")
        norm = g.op("Sqrt", [g.op("Add", [g.op("ReduceSum", [g.op("Mul", [u, u]), g.const([1])], keepdims=1),
                                          g.const(1e-6, np.float32)])])
        dist = g.op("Softplus", [lin(g, tok, params["heads"]["distance"], "distance")])
        g.output(g.op("Mul", [g.op("Div", [u, norm]), dist]), name, "float32", ["batch", 2])
    onnx.save(g.model(doc="aeronav trained AerialVLA heads"), out / "heads.onnx")
    for name in ("projector", "sta", "policy", "heads"):
        onnx.checker.check_model(str(out / f"{name}.onnx"))


def onnx_forward(graphs: Path, b: dict, i: int) -> dict:
    """Sample i of a batch through the exported graphs with ONNX Runtime, fed as the runtime feeds
    them (means given as one-token images, each radius's mean as one masked cell)."""
    import onnxruntime as ort

    def sess(name):
        return ort.InferenceSession(str(graphs / f"{name}.onnx"), providers=["CPUExecutionProvider"])

    proj, sta, pol, hd = sess("projector"), sess("sta"), sess("policy"), sess("heads")
    P = lambda x: proj.run(None, {"features": x[None].astype(np.float32)})[0][0]
    view = P(b["view"][i:i + 1])[None]
    mp = P(b["map"][i:i + 1])[None]
    valid = np.nonzero(b["sta_mask"][i] > 0)[0]
    if len(valid):
        R = b["sta"].shape[2] - 1
        q = np.stack([P(b["sta"][i, s, 0:1]) for s in valid])                 # [S,1,D]
        c = np.stack([P(b["sta"][i, s, 1:]) for s in valid])                  # [S,R,D]
        cm = np.broadcast_to(np.eye(R, dtype=np.float32), (len(valid), R, R)).copy()
        st = b["sta_step"][i, valid].astype(np.int64)[:, None]
        hist = sta.run(None, {"query": q, "context": c, "context_mask": cm, "step_index": st})[0]
        hist = hist.reshape(1, -1, D_MODEL)
        hmask = np.ones((1, hist.shape[1]), np.float32)
    else:
        hist = np.zeros((1, 1, D_MODEL), np.float32)
        hmask = np.zeros((1, 1), np.float32)
    n = int(b["dialogue_mask"][i].sum())
    act = pol.run(None, {"view": view, "map": mp, "history": hist, "history_mask": hmask,
                         "dialogue": b["dialogue"][i:i + 1, :n], "dialogue_mask": b["dialogue_mask"][i:i + 1, :n],
                         "pose": b["pose"][i:i + 1]})[0]
    names = [o.name for o in hd.get_outputs()]
    return dict(zip(names, hd.run(None, {"act": act})))


def check(graphs: Path, data: str, n: int = 16) -> float:
    """Largest |ONNX Runtime − JAX| over the heads' outputs on n samples."""
    import jax.numpy as jnp

    params = dict(np.load(graphs / "params.npz", allow_pickle=True))["params"].item()
    meta = json.loads((graphs / "training.json").read_text())
    d = Dataset(data.split(","))
    idx = np.arange(min(n, len(d)))
    radii = tuple(meta["radii"]) if meta["radii"] is not None else None
    b = d.batch(idx, radii)
    b_full = d.batch(idx, None)
    ref = forward(params, {k: jnp.asarray(v) for k, v in b.items()}, meta["switches"])
    worst = 0.0
    for i in range(len(idx)):
        got = onnx_forward(graphs, b_full, i)
        for k in HEAD_TOKENS:
            worst = max(worst, float(np.abs(np.asarray(ref[k][i]) - got[k][0]).max()))
    return worst


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    sub = ap.add_subparsers(dest="cmd", required=True)
    t = sub.add_parser("train")
    t.add_argument("--data", help="V_g dataset directories (comma-separated)")
    t.add_argument("--otda-data", help="V_o dataset directories (policy rollouts)")
    t.add_argument("--ratio", default="1:2", help="V_o : V_g share of each batch")
    t.add_argument("--out", required=True)
    t.add_argument("--epochs", type=int, default=12)
    t.add_argument("--batch", type=int, default=64)
    t.add_argument("--lr", type=float, default=1e-3)
    t.add_argument("--seed", type=int, default=0)
    t.add_argument("--no-map", action="store_true")
    t.add_argument("--no-sta", action="store_true")
    t.add_argument("--horizontal-loss", choices=["separate", "product"], default="separate",
                   help="separate: direction (cosine) + distance (log L1); product: Huber on the move vector")
    t.add_argument("--projector-from", help="a trained model directory whose projector is kept frozen")
    t.add_argument("--radii", help="radius indices the STA uses, e.g. 0 or 0,1,2 (default all)")
    c = sub.add_parser("check")
    c.add_argument("--graphs", required=True)
    c.add_argument("--data", required=True)
    args = ap.parse_args(argv)
    if args.cmd == "train":
        if not args.data and not args.otda_data:
            ap.error("train: give --data and/or --otda-data")
        result = train(args)
        out = Path(args.out)
        all_radii = (Dataset((args.data or args.otda_data).split(",")[:1]).sta.shape[2] - 1)
        export(result["params"], out, result["radii"], all_radii, result["switches"])
        np.savez(out / "params.npz", params=np.array(result["params"], dtype=object))
        meta = {"args": vars(args), "log": result["log"], "radii": result["radii"], "switches": result["switches"]}
        (out / "training.json").write_text(json.dumps(meta, indent=1))
        print(f"wrote {out}/projector.onnx sta.onnx policy.onnx heads.onnx")
        return 0
    worst = check(Path(args.graphs), args.data)
    print(json.dumps({"max_abs_diff": worst}))
    return 0 if worst < 1e-3 else 1


if __name__ == "__main__":
    sys.exit(main())
