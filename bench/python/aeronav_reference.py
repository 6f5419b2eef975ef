#!/usr/bin/env python3
"""The Python reference pipeline that aeronav's benchmark compares itself with.

It runs the same bundle's ONNX graphs through Python onnxruntime with the session options aeronav
uses (intra-op threads from the manifest, default 2; one inter-op thread; the manifest's graph
optimisation level) and implements the non-neural steps in vectorised numpy, following the exact
math of plugins/README.md: hstf (paste views into a world-aligned canvas, bounding rectangle, AnyRes
tiles, grid_from_world), sta (pooling, disc crops), pnaq (the paper rule) and action grouping
(CityNav tokens, history with reset), plus the image preprocessing of models/README.md.

It replays an episode dumped by aeronav (`aeronav bench dump`, or the benchmark itself: views and
landmark maps as .npy, poses, instruction, aeronav's decisions), makes its own decisions and
compares them: same MOVE/ASK/STOP, same action token, MOVE targets within 1e-3 m (and degrees).
Any mismatch makes `replay` exit with status 1.

Subcommands:
  replay --dump DIR [--reps N] [--json FILE]   replay, time every stage, check the decisions
  cold --dump DIR [--steps N]                  cold-start child: JSON lines on stdout
  flops --model FILE [--dims name=value ...]   Conv/MatMul/Gemm FLOPs of a graph (shapes from a run)
  peak [--n 1024] [--reps 20]                  fp32 matmul GFLOP/s on 2 threads (ORT and numpy)
"""

_T_MAIN = __import__("time").perf_counter()

import argparse  # noqa: E402
import collections  # noqa: E402
import json  # noqa: E402
import math  # noqa: E402
import os  # noqa: E402
import sys  # noqa: E402
import time  # noqa: E402

import numpy as np  # noqa: E402
import onnxruntime as ort  # noqa: E402

F32 = np.float32
TARGET_TOLERANCE = 1e-3
DEFAULT_INTRA_THREADS = 2
# ONNX Runtime's default, as aeronav's sessions have it (runtime/core/src/bundle.rs, open_session);
# `--spinning 0` sets session.intra_op.allow_spinning = 0 for experiments.
INTRA_OP_SPINNING = "1"
# aeronav's sessions share one process-wide intra-op pool of DEFAULT_INTRA_THREADS threads (and 1
# inter-op thread); a graph whose manifest sets another `intra_threads` gets its own pool
# (runtime/core/src/ort_env.rs, bundle.rs open_session). `--per-session-pools` gives every session
# its own pool (ONNX Runtime's default, aeronav before the shared pool), for experiments.
GLOBAL_POOL = True
# The reference encodes the map's images (the global view and the tiles) as one batch, the natural
# way in numpy. aeronav encodes them one per vision call by default
# (`pipelines.aerialvla.map_images_per_call`), which keeps ONNX Runtime's activation memory to one
# image's; `--map-images-per-call N` makes the reference do the same, to compare like with like.
MAP_IMAGES_PER_CALL = None


# ----------------------------------------------------------------------------------------------
# Bundle and sessions
# ----------------------------------------------------------------------------------------------

LEVELS = {
    "disable": ort.GraphOptimizationLevel.ORT_DISABLE_ALL,
    "basic": ort.GraphOptimizationLevel.ORT_ENABLE_BASIC,
    "extended": ort.GraphOptimizationLevel.ORT_ENABLE_EXTENDED,
    "all": ort.GraphOptimizationLevel.ORT_ENABLE_ALL,
}


class Bundle:
    """A bundle's manifest and the graphs selected for each role (variants by `select`)."""

    def __init__(self, directory):
        self.dir = directory
        with open(os.path.join(directory, "manifest.json")) as f:
            self.manifest = json.load(f)

    def spec(self, role):
        m = self.manifest
        variant = m.get("select", {}).get(role)
        if variant is not None:
            return m["variants"][role][variant]
        if role in m.get("graphs", {}):
            return m["graphs"][role]
        raise KeyError(f"bundle {self.dir}: no graph for role {role}")

    def has(self, role):
        return role in self.manifest.get("graphs", {}) or role in self.manifest.get("select", {})

    def session(self, role):
        spec = self.spec(role)
        so = ort.SessionOptions()
        threads = spec.get("intra_threads") or DEFAULT_INTRA_THREADS
        so.intra_op_num_threads = threads
        so.inter_op_num_threads = 1
        so.execution_mode = ort.ExecutionMode.ORT_SEQUENTIAL
        so.graph_optimization_level = LEVELS[spec.get("optimization_level") or "all"]
        so.add_session_config_entry("session.intra_op.allow_spinning", INTRA_OP_SPINNING)
        if GLOBAL_POOL:
            # Python's binding refuses a session with its own pool once the global pool exists, so
            # a graph with another `intra_threads` shares it here (no bundle of ours sets one).
            so.use_per_session_threads = False
        path = os.path.join(self.dir, spec["file"])
        return ort.InferenceSession(path, so, providers=["CPUExecutionProvider"]), spec


# ----------------------------------------------------------------------------------------------
# Image preprocessing (runtime/core/src/image.rs: float32, half-pixel centres)
# ----------------------------------------------------------------------------------------------


def preprocess(img, pp):
    """uint8 [H, W, 3] → float32 [3, h, w]: resize (bilinear or nearest), then (x − mean) / std."""
    src_h, src_w = img.shape[:2]
    w, h = pp["width"], pp["height"]
    filt = pp.get("resize_filter", "bilinear")
    pix = img.astype(F32)
    if (src_w, src_h) != (w, h):
        sx = F32(src_w) / F32(w)
        sy = F32(src_h) / F32(h)
        xs = np.arange(w, dtype=F32)
        ys = np.arange(h, dtype=F32)
        if filt == "nearest":
            nx = np.minimum(((xs + F32(0.5)) * sx).astype(np.int64), src_w - 1)
            ny = np.minimum(((ys + F32(0.5)) * sy).astype(np.int64), src_h - 1)
            pix = pix[ny][:, nx]
        else:
            fx = np.clip((xs + F32(0.5)) * sx - F32(0.5), F32(0), F32(src_w - 1))
            fy = np.clip((ys + F32(0.5)) * sy - F32(0.5), F32(0), F32(src_h - 1))
            x0 = np.floor(fx)
            y0 = np.floor(fy)
            tx = (fx - x0)[None, :, None]
            ty = (fy - y0)[:, None, None]
            x0 = x0.astype(np.int64)
            y0 = y0.astype(np.int64)
            x1 = np.minimum(x0 + 1, src_w - 1)
            y1 = np.minimum(y0 + 1, src_h - 1)
            r0, r1 = pix[y0], pix[y1]
            top = r0[:, x0] * (F32(1) - tx) + r0[:, x1] * tx
            bottom = r1[:, x0] * (F32(1) - tx) + r1[:, x1] * tx
            pix = top * (F32(1) - ty) + bottom * ty
    mean = np.asarray(pp["mean"], dtype=F32)
    inv_std = F32(1) / np.asarray(pp["std"], dtype=F32)
    return np.ascontiguousarray(((pix - mean) * inv_std).transpose(2, 0, 1))


class VisionEncoder:
    """A vision-role graph followed by the projector, on a batch of images."""

    def __init__(self, bundle, role="vision"):
        self.vision, spec = bundle.session(role)
        self.pp = spec["preprocess"]
        self.projector, _ = bundle.session("projector")

    def encode(self, images, per_call=None):
        pixels = np.stack([preprocess(im, self.pp) for im in images])
        n = per_call or len(images)
        tokens = np.concatenate([
            self.vision.run(["tokens"], {"pixel_values": pixels[i:i + n]})[0]
            for i in range(0, len(images), n)
        ])
        (emb,) = self.projector.run(["embeddings"], {"features": tokens})
        return emb


class TextEncoder:
    def __init__(self, bundle):
        from tokenizers import Tokenizer

        tok = bundle.manifest["tokenizers"]["text"]
        self.tokenizer = Tokenizer.from_file(os.path.join(bundle.dir, tok["file"]))
        self.tokenizer.no_padding()
        self.tokenizer.enable_truncation(
            max_length=tok.get("max_length") or 128, strategy="longest_first", direction="right"
        )
        self.session, spec = bundle.session("text_encoder")
        self.token_types = any(t["name"] == "token_type_ids" for t in spec["inputs"])

    def encode(self, text):
        enc = self.tokenizer.encode(text, add_special_tokens=True)
        ids = np.asarray([enc.ids], dtype=np.int64)
        feeds = {"input_ids": ids, "attention_mask": np.ones_like(ids)}
        if self.token_types:
            feeds["token_type_ids"] = np.asarray([enc.type_ids], dtype=np.int64)
        (states,) = self.session.run(["last_hidden_state"], feeds)
        return states, np.ones((1, ids.shape[1]), dtype=F32)


# ----------------------------------------------------------------------------------------------
# hstf: global map, bounding rectangle, AnyRes tiles, transforms (plugins/hstf)
# ----------------------------------------------------------------------------------------------


WEIGHT_BITS = 11
WEIGHT_ONE = 1 << WEIGHT_BITS
ROUND = 1 << (2 * WEIGHT_BITS - 1)


def taps(coord, n, filt):
    """Sampling taps along one axis of n pixels: (i0, i1, w) arrays, edges clamped; w is the
    weight of i1 in 1/WEIGHT_ONE (11-bit fixed point, as plugins/hstf)."""
    if filt == "nearest":
        i = np.minimum(np.maximum(coord, 0.0).astype(np.int64), n - 1)
        return i, i, np.zeros(np.shape(coord), dtype=np.int32)
    x = coord - 0.5
    x0 = np.floor(x)
    i0 = np.minimum(np.maximum(x0, 0.0).astype(np.int64), n - 1)
    i1 = np.minimum(np.maximum(x0 + 1.0, 0.0).astype(np.int64), n - 1)
    return i0, i1, np.floor((x - x0) * WEIGHT_ONE + 0.5).astype(np.int32)


def lerp(a, b, w):
    # int32 is enough (at most 255 * 2**22 + 2**21 < 2**31 after `finish`) and twice as fast as int64.
    return a.astype(np.int32) * (WEIGHT_ONE - w) + b.astype(np.int32) * w


def finish(top, bottom, w):
    return ((top * (WEIGHT_ONE - w) + bottom * w + ROUND) >> (2 * WEIGHT_BITS)).astype(np.uint8)


def blend(a, b, c, d, wx, wy):
    """Bilinear mix of four uint8 neighbours with fixed-point weights, rounded to nearest."""
    return finish(lerp(a, b, wx), lerp(c, d, wx), wy)


def grids_up_to(max_tiles):
    return [(r, c) for r in range(1, max_tiles + 1) for c in range(1, max_tiles // r + 1)]


def select_grid(width, height, tile, grids):
    """LLaVA's select_best_resolution with exact integer arithmetic."""
    best, best_eff, best_waste = grids[0], 0, None
    for rows, cols in grids:
        tw, th = cols * tile, rows * tile
        if tw * height <= th * width:
            dw, dh = tw, height * tw // width
        else:
            dw, dh = width * th // height, th
        eff = min(dw * dh, width * height)
        waste = tw * th - eff
        if eff > best_eff or (eff == best_eff and (best_waste is None or waste < best_waste)):
            best, best_eff, best_waste = (rows, cols), eff, waste
    return best


def resize_and_pad(width, height, tw, th):
    """(new_w, new_h, off_u, off_v) of LLaVA's resize_and_pad_image (shorter side rounded up)."""
    if tw * height < th * width:
        new_w, new_h = tw, min(-(-height * tw // width), th)
    else:
        new_w, new_h = min(-(-width * th // height), tw), th
    return new_w, new_h, (tw - new_w) // 2, (th - new_h) // 2


def render_fit(region, fit, tw, th, filt):
    """Renders a (tw × th) target where `region` lands scaled to fit's size at its offset.

    Separable: each source row that is sampled is mixed along x once (the same integer products
    and sums as a per-pixel blend), then output rows mix two of them."""
    rows, cols = region.shape[:2]
    new_w, new_h, off_u, off_v = fit
    su, sv = new_w / cols, new_h / rows
    out = np.zeros((th, tw, 3), dtype=np.uint8)
    u = (np.arange(new_w) + 0.5) / su
    v = (np.arange(new_h) + 0.5) / sv
    x0, x1, wx = taps(u, cols, filt)
    y0, y1, wy = taps(v, rows, filt)
    used, inverse = np.unique(np.concatenate([y0, y1]), return_inverse=True)
    src = region[used]
    horiz = lerp(src[:, x0], src[:, x1], wx[None, :, None])
    top, bottom = horiz[inverse[:new_h]], horiz[inverse[new_h:]]
    out[off_v : off_v + new_h, off_u : off_u + new_w] = finish(top, bottom, wy[:, None, None])
    return out, su, sv


def then_scale_offset(m, su, sv, tu, tv):
    return [
        [su * m[0][0], su * m[0][1], su * m[0][2] + tu],
        [sv * m[1][0], sv * m[1][1], sv * m[1][2] + tv],
    ]


class Hstf:
    def __init__(self, cfg):
        known = {
            "meters_per_pixel", "max_extent_m", "origin", "pose_size", "side_per_altitude",
            "ground_z_m", "tile_size", "max_tiles", "grids", "feature_cells_per_tile",
            "global_view", "paste_filter", "resize_filter", "emit_region",
        }
        unknown = set(cfg) - known
        if unknown:
            raise ValueError(f"hstf config: unknown fields {sorted(unknown)}")
        self.mpp = float(cfg.get("meters_per_pixel", 1.0))
        self.n = math.ceil(float(cfg.get("max_extent_m", 1024.0)) / self.mpp)
        self.fixed_origin = tuple(cfg["origin"]) if cfg.get("origin") is not None else None
        self.altitude = cfg.get("pose_size", "side") == "altitude"
        self.side_per_altitude = float(cfg.get("side_per_altitude", 2.0))
        self.ground = float(cfg.get("ground_z_m", 0.0))
        self.tile = int(cfg.get("tile_size", 224))
        self.grids = [tuple(g) for g in cfg["grids"]] if cfg.get("grids") else grids_up_to(
            int(cfg.get("max_tiles", 4))
        )
        self.cells = int(cfg.get("feature_cells_per_tile", 7))
        self.global_view = cfg.get("global_view", "pad")
        self.paste_filter = cfg.get("paste_filter", "bilinear")
        self.resize_filter = cfg.get("resize_filter", "bilinear")
        self.rgb = None
        self.reset()

    def reset(self):
        self.origin = self.fixed_origin
        self.bbox = None  # (row0, col0, row1, col1) inclusive
        if self.rgb is not None:
            self.rgb[:] = 0
            self.explored[:] = 0

    def paste(self, view, x, y, side, heading):
        h, w = view.shape[:2]
        mpp, n = self.mpp, self.n
        if self.origin is None:
            extent = n * mpp
            x_min = math.floor((x - extent / 2.0) / mpp) * mpp
            y_min = math.floor((y - extent / 2.0) / mpp) * mpp
            self.origin = (x_min, y_min + extent)
        if self.rgb is None:
            self.rgb = np.zeros((n, n, 3), dtype=np.uint8)
            self.explored = np.zeros((n, n), dtype=np.uint8)
        x_min, y_max = self.origin
        k = w / side
        rad = math.radians(heading)
        sin_h, cos_h = math.sin(rad), math.cos(rad)
        half_across = side / 2.0
        half_along = side * h / w / 2.0
        us, vs = [], []
        for sa, sf in ((-1.0, -1.0), (-1.0, 1.0), (1.0, -1.0), (1.0, 1.0)):
            cx = x + sa * half_across * cos_h + sf * half_along * sin_h
            cy = y - sa * half_across * sin_h + sf * half_along * cos_h
            us.append((cx - x_min) / mpp)
            vs.append((y_max - cy) / mpp)
        col_lo, col_hi = math.floor(min(us)) - 1, math.ceil(max(us)) + 1
        row_lo, row_hi = math.floor(min(vs)) - 1, math.ceil(max(vs)) + 1
        rows = np.arange(row_lo, row_hi + 1)
        cols = np.arange(col_lo, col_hi + 1)
        dy = (y_max - (rows.astype(np.float64) + 0.5) * mpp - y)[:, None]
        dx = (x_min + (cols.astype(np.float64) + 0.5) * mpp - x)[None, :]
        wf, hf = float(w), float(h)
        uc = k * (dx * cos_h - dy * sin_h) + wf / 2.0
        vr = hf / 2.0 - k * (dx * sin_h + dy * cos_h)
        inside = (uc >= 0.0) & (uc < wf) & (vr >= 0.0) & (vr < hf)
        on_canvas = ((rows >= 0) & (rows < n))[:, None] & ((cols >= 0) & (cols < n))[None, :]
        paint = inside & on_canvas
        ri, ci = np.nonzero(paint)
        if ri.size == 0:
            if self.bbox is None:
                raise ValueError("the view covers no canvas pixel")
            return
        u, v = uc[ri, ci], vr[ri, ci]
        x0, x1, fx = taps(u, w, self.paste_filter)
        y0, y1, fy = taps(v, h, self.paste_filter)
        rgb = blend(view[y0, x0], view[y0, x1], view[y1, x0], view[y1, x1], fx[:, None], fy[:, None])
        rr, cc = rows[ri], cols[ci]
        self.rgb[rr, cc] = rgb
        self.explored[rr, cc] = 1
        rect = (int(rr.min()), int(cc.min()), int(rr.max()), int(cc.max()))
        if self.bbox is None:
            self.bbox = rect
        else:
            b = self.bbox
            self.bbox = (min(b[0], rect[0]), min(b[1], rect[1]), max(b[2], rect[2]), max(b[3], rect[3]))

    def step(self, view, pose):
        x, y, z, heading = pose
        side = self.side_per_altitude * (z - self.ground) if self.altitude else z
        self.paste(view, x, y, side, heading)
        r0, c0, r1, c1 = self.bbox
        region = self.rgb[r0 : r1 + 1, c0 : c1 + 1]
        rows, cols = region.shape[:2]
        t = self.tile
        grid = select_grid(cols, rows, t, self.grids)
        mosaic_fit = resize_and_pad(cols, rows, grid[1] * t, grid[0] * t)
        mosaic, su, sv = render_fit(region, mosaic_fit, grid[1] * t, grid[0] * t, self.resize_filter)
        tiles = (
            mosaic.reshape(grid[0], t, grid[1], t, 3).transpose(0, 2, 1, 3, 4).reshape(-1, t, t, 3)
        )
        if self.global_view == "pad":
            gfit = resize_and_pad(cols, rows, t, t)
        else:
            gfit = (t, t, 0, 0)
        global_view, _, _ = render_fit(region, gfit, t, t, self.resize_filter)
        k = 1.0 / self.mpp
        x_min, y_max = self.origin
        canvas = [[k, 0.0, -x_min * k], [0.0, -k, y_max * k]]
        region_from_world = then_scale_offset(canvas, 1.0, 1.0, -float(c0), -float(r0))
        mosaic_from_world = then_scale_offset(
            region_from_world, su, sv, float(mosaic_fit[2]), float(mosaic_fit[3])
        )
        cell = self.cells / t
        gfw = then_scale_offset(mosaic_from_world, cell, cell, 0.0, 0.0)
        return tiles, grid, global_view, gfw[0] + gfw[1]


# ----------------------------------------------------------------------------------------------
# sta: pooled history, disc crops (plugins/sta)
# ----------------------------------------------------------------------------------------------


def disc_offsets(radius):
    reach = math.floor(radius)
    r2 = radius * radius
    out = [
        (dr, dc)
        for dr in range(-reach, reach + 1)
        for dc in range(-reach, reach + 1)
        if dr * dr + dc * dc <= r2
    ]
    out.sort(key=lambda o: (o[0] * o[0] + o[1] * o[1], o[0], o[1]))
    return out


def adaptive_avg_pool(grid, ph, pw):
    """PyTorch AdaptiveAvgPool2d on [h, w, d] (float64 sums) → [ph·pw, d] float32."""
    h, w, d = grid.shape
    out = np.empty((ph * pw, d), dtype=F32)
    g64 = grid.astype(np.float64)
    for i in range(ph):
        r0, r1 = i * h // ph, -(-(i + 1) * h // ph)
        for j in range(pw):
            c0, c1 = j * w // pw, -(-(j + 1) * w // pw)
            block = g64[r0:r1, c0:c1].reshape(-1, d)
            out[i * pw + j] = (block.sum(axis=0) / block.shape[0]).astype(F32)
    return out


class Sta:
    def __init__(self, cfg):
        known = {"radii", "pool_grid", "max_history", "history_overflow", "include_current"}
        unknown = set(cfg) - known
        if unknown:
            raise ValueError(f"sta config: unknown fields {sorted(unknown)}")
        self.radii = [float(r) for r in cfg.get("radii", [1, 2, 3])]
        self.pool = tuple(int(v) for v in cfg.get("pool_grid", [2, 2]))
        self.max_history = int(cfg.get("max_history", 32))
        self.reset_on_overflow = cfg.get("history_overflow", "sliding") == "reset"
        self.include_current = bool(cfg.get("include_current", False))
        self.offsets = np.asarray(disc_offsets(max(self.radii)), dtype=np.int64)
        d2 = (self.offsets**2).sum(axis=1)
        self.radius_slots = [int((d2 <= r * r).sum()) for r in self.radii]
        self.reset()

    def reset(self):
        self.history = collections.deque()
        self.next_index = 0

    def push(self, view_grid, x, y):
        if len(self.history) == self.max_history:
            if self.reset_on_overflow:
                self.history.clear()
            else:
                self.history.popleft()
        tokens = adaptive_avg_pool(view_grid, *self.pool)
        self.history.append((self.next_index, x, y, tokens))
        self.next_index += 1

    def outputs(self, map_grid, gfw):
        t = len(self.history)
        if t == 0:
            return None
        hg, wg, d = map_grid.shape
        xy = np.asarray([(s[1], s[2]) for s in self.history], dtype=np.float64)
        u = gfw[0] * xy[:, 0] + gfw[1] * xy[:, 1] + gfw[2]
        v = gfw[3] * xy[:, 0] + gfw[4] * xy[:, 1] + gfw[5]
        centers = np.stack([np.floor(v), np.floor(u)], axis=1).astype(np.int64)
        cells = centers[:, None, :] + self.offsets[None, :, :]  # [T, N, 2]
        valid = (cells[..., 0] >= 0) & (cells[..., 0] < hg) & (cells[..., 1] >= 0) & (cells[..., 1] < wg)
        rr = np.clip(cells[..., 0], 0, hg - 1)
        cc = np.clip(cells[..., 1], 0, wg - 1)
        crop = np.where(valid[..., None], map_grid[rr, cc], F32(0))
        n = self.offsets.shape[0]
        mask = np.zeros((t, len(self.radii), n), dtype=F32)
        for j, nj in enumerate(self.radius_slots):
            mask[:, j, :nj] = valid[:, :nj]
        step_tokens = np.stack([s[3] for s in self.history])
        temporal = np.asarray([s[0] for s in self.history], dtype=np.int64)
        return step_tokens, crop.astype(F32), mask, temporal

    def process(self, map_grid, gfw, view_grid=None, position=None):
        if self.include_current and view_grid is not None:
            self.push(view_grid, *position)
            return self.outputs(map_grid, gfw)
        out = self.outputs(map_grid, gfw)
        if view_grid is not None:
            self.push(view_grid, *position)
        return out


# ----------------------------------------------------------------------------------------------
# pnaq: ask, move or stop (plugins/pnaq, paper variant)
# ----------------------------------------------------------------------------------------------


def sigmoid(x):
    return 1.0 / (1.0 + math.exp(-x))


class Pnaq:
    def __init__(self, cfg):
        if cfg.get("variant", "paper") != "paper":
            raise ValueError("the reference implements pnaq's paper variant only")
        self.logits = cfg.get("heads", "logits") == "logits"
        self.stop_threshold = float(cfg.get("stop_threshold", 0.5))
        self.ask = bool(cfg.get("ask", True))
        self.ask_drop = float(cfg.get("ask_drop_threshold", 0.2))
        self.ask_threshold = float(cfg.get("ask_threshold", 0.5))
        self.budget = int(cfg.get("question_budget", 3))
        self.min_gap = int(cfg.get("min_steps_between_questions", 1))
        self.max_steps = int(cfg.get("max_steps", 10))
        self.max_h = float(cfg.get("max_horizontal_m", 100.0))
        self.max_v = float(cfg.get("max_vertical_m", 40.0))
        self.min_z = float(cfg.get("min_z_m", 5.0))
        self.max_z = float(cfg.get("max_z_m", 400.0))
        self.hs = float(cfg.get("horizontal_scale_m", 1.0))
        self.vs = float(cfg.get("vertical_scale_m", 1.0))
        self.body = cfg.get("horizontal_frame", "world") == "body"
        self.steps, self.prev, self.asked, self.questions, self.last_q = 0, None, False, 0, None

    def prob(self, v):
        return sigmoid(v) if self.logits else v

    def may_ask(self):
        return (
            self.ask
            and not self.asked
            and self.questions < self.budget
            and (self.last_q is None or self.steps - self.last_q >= self.min_gap)
        )

    def decide(self, pose, horizontal, vertical, stop_logit, progress_logit, ask_logit):
        stop_prob = self.prob(float(stop_logit))
        progress = self.prob(float(progress_logit))
        ask_prob = self.prob(float(ask_logit))
        drop = 0.0 if self.prev is None else self.prev - progress
        h0, h1 = float(horizontal[0]) * self.hs, float(horizontal[1]) * self.hs
        if self.body:
            s, c = math.sin(math.radians(pose[3])), math.cos(math.radians(pose[3]))
            h0, h1 = h0 * c + h1 * s, -h0 * s + h1 * c
        v = float(vertical) * self.vs
        norm = math.hypot(h0, h1)
        k = self.max_h / norm if norm > self.max_h else 1.0
        dz = min(max(v, -self.max_v), self.max_v)
        z_target = min(max(pose[2] + dz, self.min_z), self.max_z)
        d = (h0 * k, h1 * k, z_target - pose[2])
        heading = (
            math.degrees(math.atan2(d[0], d[1])) % 360.0 if math.hypot(d[0], d[1]) > 1e-9 else pose[3]
        )
        if self.steps >= self.max_steps:
            kind = "stop"
        elif stop_prob > self.stop_threshold:
            kind = "stop"
        elif self.may_ask() and drop > self.ask_drop:
            kind = "ask"
        elif self.may_ask() and ask_prob > self.ask_threshold:
            kind = "ask"
        else:
            kind = "move"
        if kind == "move":
            self.steps += 1
            self.prev = progress
            self.asked = False
            target = (pose[0] + d[0], pose[1] + d[1], pose[2] + d[2], heading)
        else:
            if kind == "ask":
                self.asked = True
                self.questions += 1
                self.last_q = self.steps
            target = tuple(pose)
        return kind, target, float(F32(progress)), float(F32(stop_prob))


# ----------------------------------------------------------------------------------------------
# The two pipelines
# ----------------------------------------------------------------------------------------------


class Timer:
    def __init__(self):
        self.stages = []
        self.t = time.perf_counter()

    def lap(self, name):
        now = time.perf_counter()
        self.stages.append([name, (now - self.t) * 1e3])
        self.t = now


class AerialVla:
    STAGES = ("vision", "hstf", "map_vision", "glue_map", "sta", "sta_graph", "text", "policy", "heads", "pnaq")

    def __init__(self, bundle, meta):
        self.bundle = bundle
        self.view_encoder = VisionEncoder(bundle, "vision")
        self.map_encoder = (
            VisionEncoder(bundle, "map_vision") if bundle.has("map_vision") else self.view_encoder
        )
        self.text = TextEncoder(bundle)
        self.sta_graph, _ = bundle.session("sta")
        self.policy, _ = bundle.session("policy")
        self.heads, _ = bundle.session("heads")
        params = meta.get("pipeline_params") or {}
        self.max_temporal = int(params.get("max_temporal_index", 511))
        self.configs = meta["plugin_configs"]
        self.instruction = meta["instruction"]

    def begin(self):
        self.hstf = Hstf(self.configs.get("map_builder") or {})
        self.sta = Sta(self.configs.get("history_cropper") or {})
        self.pnaq = Pnaq(self.configs.get("decision") or {})
        self.dialogue = None

    def step(self, view, _landmark_map, pose, _step):
        tm = Timer()
        view_tokens = self.view_encoder.encode([view])
        tm.lap("vision")
        tiles, (rows, cols), global_view, gfw = self.hstf.step(view, pose)
        tm.lap("hstf")
        encoded = self.map_encoder.encode([global_view, *tiles], MAP_IMAGES_PER_CALL)
        tm.lap("map_vision")
        n_img, n_tok, d = encoded.shape
        c = math.isqrt(n_tok)
        skip = n_tok - c * c
        grid = encoded[1:, skip:].reshape(rows, cols, c, c, d).transpose(0, 2, 1, 3, 4)
        map_grid = np.ascontiguousarray(grid.reshape(rows * c, cols * c, d))
        map_tokens = encoded.reshape(1, n_img * n_tok, d)
        vn = view_tokens.shape[1]
        vc = math.isqrt(vn)
        view_grid = view_tokens[0, vn - vc * vc :].reshape(vc, vc, d)
        tm.lap("glue_map")
        crops = self.sta.process(map_grid, gfw, view_grid, (pose[0], pose[1]))
        tm.lap("sta")
        if crops is None:
            history = np.zeros((1, 1, d), dtype=F32)
            history_mask = np.zeros((1, 1), dtype=F32)
        else:
            q, ctx, mask, temporal = crops
            idx = np.clip(temporal, 0, self.max_temporal).reshape(-1, 1)
            (h,) = self.sta_graph.run(
                ["history"], {"query": q, "context": ctx, "context_mask": mask, "step_index": idx}
            )
            history = h.reshape(1, -1, d)
            history_mask = np.ones((1, history.shape[1]), dtype=F32)
            tm.lap("sta_graph")
        if self.dialogue is None:
            self.dialogue = self.text.encode("[INS] " + self.instruction.strip())
        states, dialogue_mask = self.dialogue
        tm.lap("text")
        feeds = {
            "view": view_tokens,
            "map": map_tokens,
            "history": history,
            "history_mask": history_mask,
            "dialogue": states,
            "dialogue_mask": dialogue_mask,
        }
        if any(i.name == "pose" for i in self.policy.get_inputs()):
            feeds["pose"] = np.asarray([pose], dtype=np.float32)
        (act,) = self.policy.run(["act"], feeds)
        tm.lap("policy")
        names = ["horizontal", "vertical", "stop_logit", "progress_logit", "ask_logit"]
        heads = dict(zip(names, self.heads.run(names, {"act": act})))
        tm.lap("heads")
        kind, target, progress, stop_prob = self.pnaq.decide(
            pose,
            heads["horizontal"].reshape(-1),
            heads["vertical"].reshape(-1)[0],
            heads["stop_logit"].reshape(-1)[0],
            heads["progress_logit"].reshape(-1)[0],
            heads["ask_logit"].reshape(-1)[0],
        )
        tm.lap("pnaq")
        return {"kind": kind, "target": target, "token": None, "progress": progress,
                "stop_probability": stop_prob, "ran_model": True}, tm.stages


PRIMITIVES = ["Stop", "Forward", "Right", "Left", "Up", "Down"]


class ActionGrouping:
    """CityNav's action tokens (primitives, then composites) and the decision history."""

    def __init__(self, cfg):
        composites = cfg.get("composites")
        if composites is None:
            composites = [{"action": "up", "repeat": 4}, {"action": "down", "repeat": 4},
                          {"action": "forward", "repeat": 2}]
        self.texts = [f"[{p}]" for p in PRIMITIVES]
        self.primitive = list(range(6))
        self.repeat = [1] * 6
        for c in composites:
            p = PRIMITIVES.index(c["action"].capitalize())
            self.texts.append(f"[{PRIMITIVES[p]} x{c['repeat']}]")
            self.primitive.append(p)
            self.repeat.append(int(c["repeat"]))
        self.index = {t: i for i, t in enumerate(self.texts)}
        f = float(cfg.get("forward_m", 5.0))
        t = float(cfg.get("turn_deg", 30.0))
        v = float(cfg.get("vertical_m", 2.0))
        self.delta = [(0.0, 0.0, 0.0), (f, 0.0, 0.0), (0.0, t, 0.0), (0.0, -t, 0.0), (0.0, 0.0, v), (0.0, 0.0, -v)]
        self.execute_all = cfg.get("execute", "last") == "all"
        self.capacity = int(cfg.get("history_size", 16))
        self.reset_when_full = cfg.get("history_mode", "reset") == "reset"
        self.history = []

    def step(self, text):
        """Parses exact token text, records the executed token; (primitives, reset, history)."""
        tokens = [self.index[t] for t in text.replace("] [", "]\n[").split("\n")]
        executed = tokens if self.execute_all else tokens[-1:]
        primitives = [self.primitive[k] for k in executed for _ in range(self.repeat[k])]
        was_reset = False
        if len(self.history) == self.capacity:
            if self.reset_when_full:
                self.history.clear()
                was_reset = True
            else:
                self.history.pop(0)
        self.history.append(tokens[-1])
        return primitives, was_reset, list(self.history)


class CityNav:
    STAGES = ("vision", "glue_inputs", "policy", "action_grouping")

    def __init__(self, bundle, meta):
        self.encoder = VisionEncoder(bundle, "vision")
        self.text = TextEncoder(bundle)
        self.policy, _ = bundle.session("citynav_policy")
        params = meta.get("pipeline_params") or {}
        self.max_steps = int(params.get("max_steps", 200))
        self.min_z = float(params.get("min_z_m", 5.0))
        self.max_z = float(params.get("max_z_m", 300.0))
        self.configs = meta["plugin_configs"]
        self.instruction = meta["instruction"]

    def begin(self):
        self.grouping = ActionGrouping(self.configs.get("action_grouping") or {})
        self.instruction_states = self.text.encode("[INS] " + self.instruction.strip())
        self.features = []
        self.actions = []
        self.queue = collections.deque()
        self.token = None

    def primitive_action(self, p, pose):
        if p == 0:
            return "stop", tuple(pose)
        forward, turn, up = self.grouping.delta[p]
        yaw = (pose[3] + turn) % 360.0
        r = math.radians(yaw)
        return "move", (pose[0] + forward * math.sin(r), pose[1] + forward * math.cos(r), pose[2] + up, yaw)

    def decision(self, p, pose, ran_model):
        kind, target = self.primitive_action(p, pose)
        return {"kind": kind, "target": target, "token": self.token, "progress": None,
                "stop_probability": None, "ran_model": ran_model}

    def step(self, view, landmark_map, pose, step):
        tm = Timer()
        if step >= self.max_steps:
            return {"kind": "stop", "target": tuple(pose), "token": self.token, "progress": None,
                    "stop_probability": None, "ran_model": False}, []
        if self.queue:
            return self.decision(self.queue.popleft(), pose, False), []
        encoded = self.encoder.encode([landmark_map, view])
        map_tokens, view_tokens = encoded[:1], encoded[1:]
        tm.lap("vision")
        d = map_tokens.shape[-1]
        current = np.concatenate([map_tokens[0].mean(axis=0), view_tokens[0].mean(axis=0)])
        if self.features:
            history = np.stack(self.features).reshape(1, -1, d)
            history_mask = np.ones((1, history.shape[1]), dtype=F32)
        else:
            history = np.zeros((1, 1, d), dtype=F32)
            history_mask = np.zeros((1, 1), dtype=F32)
        prev = self.actions or [len(self.grouping.texts)]
        states, mask = self.instruction_states
        tm.lap("glue_inputs")
        (logits,) = self.policy.run(
            ["action_logits"],
            {
                "map_tokens": map_tokens,
                "view_tokens": view_tokens,
                "history_tokens": history,
                "history_mask": history_mask,
                "instruction": states,
                "instruction_mask": mask,
                "prev_actions": np.asarray([prev], dtype=np.int64),
            },
        )
        tm.lap("policy")
        g = self.grouping
        dz = np.asarray([g.delta[g.primitive[i]][2] * g.repeat[i] for i in range(len(g.texts))])
        nz = pose[2] + dz
        allowed = (dz == 0.0) | ((nz >= self.min_z) & (nz <= self.max_z))
        scores = np.where(allowed, logits[0, : len(g.texts)].astype(np.float64), -np.inf)
        choice = int(np.argmax(scores)) if allowed.any() else 0
        text = g.texts[choice]
        primitives, was_reset, history_tokens = g.step(text)
        self.actions = history_tokens
        tm.lap("action_grouping")
        if was_reset:
            self.features.clear()
        self.features.append(current.reshape(2, d))
        # A sliding history keeps the newest entries, as the token history does.
        del self.features[: max(len(self.features) - max(len(history_tokens), 1), 0)]
        self.queue.extend(primitives)
        self.token = text
        p = self.queue.popleft() if self.queue else 0
        return self.decision(p, pose, True), tm.stages


PIPELINES = {"aerialvla": AerialVla, "citynav": CityNav}


# ----------------------------------------------------------------------------------------------
# Replay and comparison
# ----------------------------------------------------------------------------------------------


def load_dump(directory):
    with open(os.path.join(directory, "meta.json")) as f:
        meta = json.load(f)
    with open(os.path.join(directory, "steps.json")) as f:
        steps = json.load(f)
    if meta.get("format") != 1:
        raise ValueError(f"{directory}/meta.json: expected format 1, found {meta.get('format')}")
    return meta, steps


def load_observations(directory, steps):
    obs = []
    for s in steps:
        view = np.load(os.path.join(directory, s["view"]))
        lm = np.load(os.path.join(directory, s["landmark_map"])) if s.get("landmark_map") else None
        p = s["pose"]
        obs.append((view, lm, (p["x"], p["y"], p["z"], p["yaw_deg"])))
    return obs


def mismatch(expected, found, tol=TARGET_TOLERANCE):
    """Why the reference's decision differs from aeronav's, or None."""
    kind = expected["action"]["kind"]
    if kind != found["kind"]:
        return f"expected {kind.upper()}, found {found['kind'].upper()}"
    if expected.get("token") != found.get("token"):
        return f"expected token {expected.get('token')}, found {found.get('token')}"
    if kind == "move":
        t = expected["action"]["target"]
        a = (t["x"], t["y"], t["z"], t["yaw_deg"])
        b = found["target"]
        yaw = abs((a[3] - b[3] + 180.0) % 360.0 - 180.0)
        worst = max(abs(a[0] - b[0]), abs(a[1] - b[1]), abs(a[2] - b[2]), yaw)
        if not worst <= tol:
            return f"MOVE targets differ by {worst:.2e} (> {tol:.0e}): expected {a}, found {b}"
    return None


def target_diff(expected, found):
    if expected["action"]["kind"] != "move" or found["kind"] != "move":
        return 0.0
    t = expected["action"]["target"]
    return max(abs(t[k] - v) for k, v in zip(("x", "y", "z"), found["target"][:3]))


def replay_once(pipe, obs, steps, limit=None):
    """One replay from a fresh episode: per-step decisions and stage timings."""
    pipe.begin()
    out = []
    for i, (view, lm, pose) in enumerate(obs[:limit]):
        t0 = time.perf_counter()
        decision, stages = pipe.step(view, lm, pose, i)
        total = (time.perf_counter() - t0) * 1e3
        out.append((decision, {"step": i, "stages": stages, "total_ms": total,
                               "ran_model": decision["ran_model"]}))
        if decision["kind"] == "stop":
            break
    return out


def check(steps, results):
    mismatches, worst_target, worst_progress = [], 0.0, 0.0
    if len(results) != len(steps):
        mismatches.append(f"the reference made {len(results)} decisions, aeronav {len(steps)}")
    for s, (d, _) in zip(steps, results):
        m = mismatch(s["decision"], d)
        if m:
            mismatches.append(f"step {s['index']}: {m}")
        worst_target = max(worst_target, target_diff(s["decision"], d))
        if s["decision"].get("progress") is not None and d.get("progress") is not None:
            worst_progress = max(worst_progress, abs(s["decision"]["progress"] - d["progress"]))
    return {"checked": min(len(steps), len(results)), "mismatches": mismatches,
            "max_target_diff_m": worst_target, "max_progress_diff": worst_progress}


def memory_kib():
    out = {}
    try:
        with open("/proc/self/status") as f:
            for line in f:
                if line.startswith(("VmHWM:", "VmRSS:")):
                    out[line.split(":")[0]] = int(line.split()[1])
    except OSError:
        pass
    return out.get("VmHWM"), out.get("VmRSS")


def cmd_replay(args):
    meta, steps = load_dump(args.dump)
    bundle = Bundle(args.bundle or meta["bundle"])
    pipe = PIPELINES[meta["pipeline"]](bundle, meta)
    obs = load_observations(args.dump, steps)
    if args.warmup > 0:
        replay_once(pipe, obs, steps, limit=args.warmup)
    first = replay_once(pipe, obs, steps)
    parity = check(steps, first)
    timings = [[t for _, t in first]]
    for _ in range(args.reps - 1):
        timings.append([t for _, t in replay_once(pipe, obs, steps)])
    report = {
        "pipeline": meta["pipeline"],
        "steps": len(steps),
        "reps": len(timings),
        "timings": timings,
        "parity": parity,
        "versions": {"python": sys.version.split()[0], "numpy": np.__version__,
                     "onnxruntime": ort.__version__},
    }
    if args.json:
        with open(args.json, "w") as f:
            json.dump(report, f)
    bad = parity["mismatches"]
    print(f"{meta['pipeline']}: {parity['checked']} decisions checked, {len(bad)} mismatches, "
          f"max target difference {parity['max_target_diff_m']:.2e} m", file=sys.stderr)
    for m in bad[:10]:
        print(f"  {m}", file=sys.stderr)
    return 1 if bad else 0


def emit(obj):
    sys.stdout.write(json.dumps(obj) + "\n")
    sys.stdout.flush()


def cmd_cold(args):
    meta, steps = load_dump(args.dump)
    bundle = Bundle(args.bundle or meta["bundle"])
    pipe = PIPELINES[meta["pipeline"]](bundle, meta)
    opened = (time.perf_counter() - _T_MAIN) * 1e3
    n = min(args.steps, len(steps))
    obs = load_observations(args.dump, steps[:n])
    pipe.begin()
    mismatches = []
    for i, (view, lm, pose) in enumerate(obs):
        decision, _ = pipe.step(view, lm, pose, i)
        if i == 0:
            emit({"event": "first_decision", "ms_since_main": (time.perf_counter() - _T_MAIN) * 1e3,
                  "navigator_open_ms": opened})
        m = mismatch(steps[i]["decision"], decision)
        if m:
            mismatches.append(f"step {i}: {m}")
        if decision["kind"] == "stop":
            break
    hwm, rss = memory_kib()
    emit({"event": "done", "steps": n, "mismatches": mismatches, "vm_hwm_kib": hwm,
          "vm_rss_kib": rss})
    return 1 if mismatches else 0


# ----------------------------------------------------------------------------------------------
# FLOPs of a graph and the fp32 matmul peak
# ----------------------------------------------------------------------------------------------


def cmd_flops(args):
    """Counts 2·MACs of Conv, MatMul and Gemm nodes, with every operand's shape taken from a real
    run at the given input sizes (so reshapes the static shape inference cannot follow still
    count). Symbolic input dims default to 1."""
    import onnx
    from onnx import helper

    model = onnx.load(args.model)
    dims = dict(kv.split("=") for kv in args.dims)
    graph = model.graph
    init = {t.name: list(t.dims) for t in graph.initializer}
    nodes = [n for n in graph.node if n.op_type in ("Conv", "MatMul", "Gemm")]
    graph_inputs = {i.name for i in graph.input}
    wanted = []
    for n in nodes:
        # Conv needs its weight and output shapes; MatMul and Gemm their first operand's too.
        names = [n.output[0]] if n.op_type == "Conv" else [n.input[0], n.output[0]]
        for name in names:
            if name not in init and name not in graph_inputs and name not in wanted:
                wanted.append(name)
    existing = {o.name for o in graph.output}
    for name in wanted:
        if name not in existing:
            graph.output.append(helper.make_empty_tensor_value_info(name))
    feeds = {}
    for inp in graph.input:
        if inp.name in init:
            continue
        tt = inp.type.tensor_type
        shape = [d.dim_value if d.HasField("dim_value") else int(dims.get(d.dim_param, 1))
                 for d in tt.shape.dim]
        dtype = onnx.helper.tensor_dtype_to_np_dtype(tt.elem_type)
        feeds[inp.name] = np.zeros(shape, dtype=dtype) if dtype != np.float32 else (
            np.random.default_rng(0).standard_normal(shape).astype(np.float32))
    so = ort.SessionOptions()
    so.use_per_session_threads = not GLOBAL_POOL
    so.graph_optimization_level = ort.GraphOptimizationLevel.ORT_DISABLE_ALL
    sess = ort.InferenceSession(model.SerializeToString(), so, providers=["CPUExecutionProvider"])
    values = dict(zip(wanted, sess.run(wanted, feeds)))
    def shape(name):
        if name in init:
            return list(init[name])
        if name in feeds:
            return list(feeds[name].shape)
        return list(values[name].shape)

    by_op = collections.Counter()
    for n in nodes:
        y = shape(n.output[0])
        if n.op_type == "Conv":
            w = shape(n.input[1])  # [Cout, Cin/groups, kh, kw]
            macs = int(np.prod(y)) * int(np.prod(w[1:]))
        elif n.op_type == "MatMul":
            macs = int(np.prod(y)) * shape(n.input[0])[-1]
        else:
            trans_a = next((a.i for a in n.attribute if a.name == "transA"), 0)
            a = shape(n.input[0])
            macs = int(np.prod(y)) * (a[0] if trans_a else a[1])
        by_op[n.op_type] += macs
    total = sum(by_op.values())
    print(json.dumps({"model": args.model, "dims": dims, "macs": total, "flops": 2 * total,
                      "macs_by_op": dict(by_op), "nodes": len(nodes)}))
    return 0


def cmd_peak(args):
    import onnx
    from onnx import TensorProto, helper, numpy_helper

    n = args.n
    rng = np.random.default_rng(0)
    a = rng.standard_normal((n, n)).astype(F32)
    b = rng.standard_normal((n, n)).astype(F32)
    graph = helper.make_graph(
        [helper.make_node("MatMul", ["a", "b"], ["c"])],
        "peak",
        [helper.make_tensor_value_info("a", TensorProto.FLOAT, [n, n])],
        [helper.make_tensor_value_info("c", TensorProto.FLOAT, [n, n])],
        [numpy_helper.from_array(b, "b")],
    )
    model = helper.make_model(graph, opset_imports=[helper.make_opsetid("", 17)])
    model.ir_version = 8
    so = ort.SessionOptions()
    so.use_per_session_threads = not GLOBAL_POOL
    so.intra_op_num_threads = 2
    so.inter_op_num_threads = 1
    so.graph_optimization_level = ort.GraphOptimizationLevel.ORT_ENABLE_ALL
    sess = ort.InferenceSession(model.SerializeToString(), so, providers=["CPUExecutionProvider"])
    flop = 2.0 * n * n * n

    def best(fn):
        for _ in range(3):
            fn()
        times = []
        for _ in range(args.reps):
            t0 = time.perf_counter()
            fn()
            times.append(time.perf_counter() - t0)
        return flop / float(np.min(times)) / 1e9

    out = {
        "n": n,
        "reps": args.reps,
        "ort_matmul_gflops": best(lambda: sess.run(["c"], {"a": a})),
        "numpy_matmul_gflops": best(lambda: a @ b),
        "what": f"best of {args.reps} runs of a {n}x{n}x{n} fp32 MatMul: ONNX Runtime with 2 "
                "intra-op threads, and numpy's BLAS",
    }
    print(json.dumps(out))
    return 0


def main(argv=None):
    global INTRA_OP_SPINNING, GLOBAL_POOL, MAP_IMAGES_PER_CALL
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    sub = p.add_subparsers(dest="cmd", required=True)
    r = sub.add_parser("replay")
    r.add_argument("--dump", required=True)
    r.add_argument("--bundle")
    r.add_argument("--reps", type=int, default=1)
    r.add_argument("--warmup", type=int, default=3, help="steps replayed untimed first")
    r.add_argument("--json")
    c = sub.add_parser("cold")
    c.add_argument("--dump", required=True)
    c.add_argument("--bundle")
    c.add_argument("--steps", type=int, default=10)
    f = sub.add_parser("flops")
    f.add_argument("--model", required=True)
    f.add_argument("--dims", nargs="*", default=[], help="symbolic input dims, e.g. batch=1 tokens=49")
    k = sub.add_parser("peak")
    k.add_argument("--n", type=int, default=1024)
    k.add_argument("--reps", type=int, default=20)
    for sp in (r, c):
        sp.add_argument("--spinning", choices=["0", "1"], default=INTRA_OP_SPINNING,
                        help="session.intra_op.allow_spinning (1 = ONNX Runtime's default, as aeronav)")
        pools = sp.add_mutually_exclusive_group()
        pools.add_argument("--global-pool", dest="global_pool", action="store_true", default=True,
                           help="one process-wide intra-op pool of 2 threads shared by the sessions "
                                "(the default, as aeronav)")
        pools.add_argument("--per-session-pools", dest="global_pool", action="store_false",
                           help="an intra-op pool per session (ONNX Runtime's default)")
        sp.add_argument("--map-images-per-call", dest="map_images_per_call", type=int,
                        default=MAP_IMAGES_PER_CALL,
                        help="encode the AerialVLA map's images in vision calls of at most N "
                             "(default: all in one call)")
    args = p.parse_args(argv)
    MAP_IMAGES_PER_CALL = getattr(args, "map_images_per_call", MAP_IMAGES_PER_CALL)
    if MAP_IMAGES_PER_CALL is not None and MAP_IMAGES_PER_CALL < 1:
        p.error(f"--map-images-per-call: expected an integer >= 1, found {MAP_IMAGES_PER_CALL}")
    INTRA_OP_SPINNING = getattr(args, "spinning", INTRA_OP_SPINNING)
    GLOBAL_POOL = getattr(args, "global_pool", GLOBAL_POOL)
    if GLOBAL_POOL:
        from onnxruntime.capi import _pybind_state

        _pybind_state.set_global_thread_pool_sizes(DEFAULT_INTRA_THREADS, 1)
    return {"replay": cmd_replay, "cold": cmd_cold, "flops": cmd_flops, "peak": cmd_peak}[args.cmd](args)


if __name__ == "__main__":
    sys.exit(main())
