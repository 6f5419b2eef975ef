"""Writes random trajectories and the metrics a shapely/numpy evaluation
following the benchmarks' formulas gives for them (fixtures for
tests/parity.rs).

Run from runtime/world: python3 tests/parity/make_reference.py
Needs numpy and shapely (not needed by the Rust tests, which read the output).

AVDN (as in the AVDN repository's env.py `_eval_item` and `compute_iou`):
convex hulls of both quadrilaterals, intersection area over the area of the
convex hull of all eight corners, success = final IoU >= 0.4 and
Polygon(final view).contains(goal centre) and Polygon(goal).contains(final
centre), oracle = any IoU > 0.4, SPL = S * gt_net / max(len, gt_net, 0.01),
GP = gt_net - |final centre - goal centre|.
CityNav: VLN-CE (NE 3D, SR NE < 20, OSR min 2D <= 20) and the goal predictor
(NE 2D, SR <= 20, OSR 2D <= 20), plus Anderson SPL in NE's dimension.
"""
import json
import math
import random

import numpy as np
from shapely.geometry import MultiPoint, Point, Polygon

rng = random.Random(20240611)


def corners(x, y, side, heading):
    h = math.radians(heading)
    f = (math.sin(h), math.cos(h))
    r = (math.cos(h), -math.sin(h))
    s = side / 2
    return [
        (x + s * (f[0] - r[0]), y + s * (f[1] - r[1])),
        (x + s * (f[0] + r[0]), y + s * (f[1] + r[1])),
        (x + s * (-f[0] + r[0]), y + s * (-f[1] + r[1])),
        (x + s * (-f[0] - r[0]), y + s * (-f[1] - r[1])),
    ]


def iou(a, b):
    pa = Polygon(a).convex_hull
    pb = Polygon(b).convex_hull
    if not pa.intersects(pb):
        return 0.0
    inter = pa.intersection(pb).area
    union = MultiPoint(np.concatenate((np.array(a), np.array(b)))).convex_hull.area
    return float(inter) / union


def avdn_case(k):
    gx, gy = rng.uniform(200, 800), rng.uniform(200, 800)
    gside = rng.uniform(40, 120)
    gheading = rng.choice([0.0, 0.0, rng.uniform(0, 360)])
    goal = corners(gx, gy, gside, gheading)
    if rng.random() < 0.3:
        goal = goal[::-1]  # clockwise order
    n = rng.randint(1, 6)
    path = []
    for i in range(n):
        near = i == n - 1 and rng.random() < 0.6
        spread = gside * 0.4 if near else 150
        side = gside * rng.uniform(0.7, 1.5) if near else rng.uniform(40, 200)
        path.append({
            "x": gx + rng.uniform(-spread, spread),
            "y": gy + rng.uniform(-spread, spread),
            "side": side,
            "heading": rng.choice([0.0, 90.0, rng.uniform(0, 360)]),
        })
    cs = [corners(p["x"], p["y"], p["side"], p["heading"]) for p in path]
    centres = [np.mean(np.array(c), axis=0) for c in cs]
    progress = [iou(c, goal) for c in cs]
    length = float(sum(np.linalg.norm(a - b) for a, b in zip(centres[:-1], centres[1:])))
    gc = np.mean(np.array(goal), axis=0)
    gt_net = float(np.linalg.norm(centres[0] - gc))
    success = progress[-1] >= 0.4
    if not Polygon(np.array(cs[-1])).contains(Point(gc)):
        success = False
    if not Polygon(np.array(goal)).contains(Point(centres[-1])):
        success = False
    expected = {
        "id": f"avdn-{k}",
        "success": bool(success),
        "oracle_success": bool(any(np.array(progress) > 0.4)),
        "SPL": 100.0 * float(success) * gt_net / max(length, gt_net, 0.01),
        "GP": gt_net - float(np.linalg.norm(centres[-1] - gc)),
        "IoU": progress[-1],
    }
    line = {"id": f"avdn-{k}", "path": path, "goal": {"corners": [list(c) for c in goal]}}
    return line, expected


def citynav_case(k):
    goal = np.array([rng.uniform(0, 400), rng.uniform(0, 400), rng.uniform(0, 40)])
    n = rng.randint(1, 8)
    pts = []
    for i in range(n):
        near = i >= n - 2 and rng.random() < 0.5
        spread = 25 if near else 200
        pts.append(goal + np.array([rng.uniform(-spread, spread), rng.uniform(-spread, spread), rng.uniform(-30, 30)]))
    if rng.random() < 0.1:
        pts[-1] = goal + np.array([12.0, 16.0, 0.0])  # exactly 20 m
    traj = np.array(pts)
    out = {}
    for conv in ["vlnce", "mgp"]:
        dim = 3 if conv == "vlnce" else 2
        ne = float(np.linalg.norm(traj[-1][:dim] - goal[:dim]))
        sr = ne < 20 if conv == "vlnce" else ne <= 20
        osr = float(np.linalg.norm(goal[:2] - traj[:, :2], axis=-1).min()) <= 20
        ell = float(np.linalg.norm(traj[0][:dim] - goal[:dim]))
        p = float(sum(np.linalg.norm(a[:dim] - b[:dim]) for a, b in zip(traj[:-1], traj[1:])))
        spl = (ell / max(p, ell) if max(p, ell) > 0 else 1.0) if sr else 0.0
        out[conv] = {"id": f"cn-{k}", "NE": ne, "success": bool(sr), "oracle_success": bool(osr), "SPL": 100.0 * spl}
    line = {
        "id": f"cn-{k}",
        "path": [{"x": float(q[0]), "y": float(q[1]), "z": float(q[2]), "yaw": 0.0} for q in traj],
        "goal": {"x": float(goal[0]), "y": float(goal[1]), "z": float(goal[2])},
    }
    return line, out


def main():
    avdn_lines, avdn_expected = zip(*[avdn_case(k) for k in range(80)])
    cn_lines, cn_expected = zip(*[citynav_case(k) for k in range(80)])
    with open("tests/fixtures/parity_avdn.jsonl", "w") as f:
        for line in avdn_lines:
            f.write(json.dumps(line) + "\n")
    with open("tests/fixtures/parity_citynav.jsonl", "w") as f:
        for line in cn_lines:
            f.write(json.dumps(line) + "\n")
    expected = {
        "avdn": list(avdn_expected),
        "citynav-vlnce": [e["vlnce"] for e in cn_expected],
        "citynav-mgp": [e["mgp"] for e in cn_expected],
    }
    with open("tests/fixtures/parity_expected.json", "w") as f:
        json.dump(expected, f, indent=0)
    print("avdn successes:", sum(e["success"] for e in avdn_expected),
          "oracle:", sum(e["oracle_success"] for e in avdn_expected),
          "| vlnce SR:", sum(e["vlnce"]["success"] for e in cn_expected),
          "mgp SR:", sum(e["mgp"]["success"] for e in cn_expected))


if __name__ == "__main__":
    main()
