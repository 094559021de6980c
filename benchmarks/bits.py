"""Bit-for-bit check of the distance core across a change: save its outputs on a fixed random set of pairs with
one checkout, save them again with another, compare.

    python -m benchmarks.bits save before.npz        # (in the old checkout)
    python -m benchmarks.bits save after.npz
    python -m benchmarks.bits compare before.npz after.npz --json

The set: 400 shapes of every kind (regular polygons, rectangles, random hulls of 12 points, ellipses,
superellipses of p = 4, 6, 8, intersections of 2 or 3 discs) at sizes 1e-3, 1 and 1e3 m, and 7,626 pairs of
them at random poses -- a sixth of them apt to overlap, a sixth near contact, headings often equal or
turned by quarter and half turns (parallel edges face to face). Saved: :func:`convex_nav._kernels.batch_distance`'s
result rows, multipliers and constraint values at lookahead 0 and 0.5, each again warm-started from its own
directions; :func:`~convex_nav._kernels.support_body` in 37 directions per shape; the shield's support features
(:func:`shields._sampled.features`) at a rotation range of 0.1 rad. ``compare`` reports, per array, whether
the bits are equal (byte for byte: the sign of a zero and a NaN's payload count) and the largest difference
where they are not; its exit status is 1 when any differ. The file is in every checkout from c91a295 on; for
an older one, copy it there and read ``shape._kernel`` where it reads ``shape.kernel_data``.
"""

from __future__ import annotations

import argparse
import json
import sys
from typing import Any

import numpy as np

N_SHAPES = 400
N_PAIRS = 7626
DIRECTIONS = 37


def _shape(rng: np.random.Generator, scale: float) -> Any:
    from scipy.spatial import ConvexHull

    from convex_nav.geometry import ConvexPolygon, DiscIntersection, Ellipse, Superellipse

    t = rng.integers(0, 6)
    if t == 0:
        return ConvexPolygon.regular(int(rng.integers(3, 9)), scale * rng.uniform(0.3, 1.5))
    if t == 1:
        return ConvexPolygon.rectangle(scale * rng.uniform(0.2, 2), scale * rng.uniform(0.2, 2))
    if t == 2:
        return Ellipse(scale * rng.uniform(0.2, 1.5), scale * rng.uniform(0.2, 1.5))
    if t == 3:
        return Superellipse(scale * rng.uniform(0.2, 1.5), scale * rng.uniform(0.2, 1.5), int(rng.choice([4, 6, 8])))
    if t == 4:
        m = int(rng.integers(2, 4))
        ang = rng.uniform(0, 2 * np.pi) + 2 * np.pi * np.arange(m) / m
        r = scale * rng.uniform(0.6, 1.2)
        return DiscIntersection(0.4 * r * np.stack([np.cos(ang), np.sin(ang)], 1), np.full(m, r))
    pts = rng.normal(size=(12, 2)) * scale
    return ConvexPolygon(pts[ConvexHull(pts).vertices])


def outputs(seed: int = 12345) -> dict[str, np.ndarray]:
    """The distance core's outputs on the set (module docstring), by name."""
    from convex_nav import _kernels as K
    from convex_nav.distance import DistanceBatch
    from shields import _sampled as S

    rng = np.random.default_rng(seed)
    shapes = [_shape(rng, float(rng.choice([1e-3, 1.0, 1.0, 1.0, 1e3]))) for _ in range(N_SHAPES)]
    firsts, seconds, pa, pb = [], [], [], []
    for q in range(N_PAIRS):
        i, j = rng.choice(N_SHAPES, 2, replace=False)
        R = shapes[i].bounding_radius + shapes[j].bounding_radius
        lo, hi = [(0.0, 1.0), (1.0, 2.0), (0.4, 1.05), (0.2, 1.5), (0.2, 1.5), (0.2, 1.5)][q % 6]
        d = R * rng.uniform(lo, hi)
        phi = rng.uniform(-np.pi, np.pi)
        th_i = float(rng.choice([0.0, np.pi / 2, rng.uniform(-np.pi, np.pi)]))
        th_j = float(rng.choice([0.0, np.pi, th_i, rng.uniform(-np.pi, np.pi)]))
        firsts.append(shapes[i])
        seconds.append(shapes[j])
        pa.append([0.0, 0.0, th_i])
        pb.append([d * np.cos(phi), d * np.sin(phi), th_j])
    db = DistanceBatch(firsts + seconds)
    n = N_PAIRS
    poses = np.array(pa + pb)
    pairs = np.array([[q, n + q] for q in range(n)], np.int64)
    res: dict[str, np.ndarray] = {}
    for look in (0.0, 0.5):
        for warm_name in ("cold", "warm"):
            warm = np.zeros((n, 2)) if warm_name == "cold" else res[f"out_{look}_cold"][:, K.O_U: K.O_U + 2].copy()
            # (zeros: the entries a pair does not use stay 0)
            arrays = [np.zeros((n, K.NOUT))] + [np.zeros((n, K.MAX_R)) for _ in range(4)]
            K.batch_distance(db.kinds, db.counts, db.rows, poses, pairs, warm, look, *arrays)
            for name, a in zip(("out", "lam_a", "lam_b", "con_a", "con_b"), arrays):
                res[f"{name}_{look}_{warm_name}"] = a
    sup = np.zeros((N_SHAPES, DIRECTIONS, 4))
    feats = np.zeros((N_SHAPES, DIRECTIONS, S.MAX_FEATURES, S.FEAT_W))
    nfeat = np.empty((N_SHAPES, DIRECTIONS), np.int64)
    pose = np.array([0.1, -0.2, 0.3])
    for k, shape in enumerate(shapes):
        kind, cnt, row = shape.kernel_data
        for t, ang in enumerate(np.linspace(-np.pi, np.pi, DIRECTIONS)):
            sup[k, t] = K.support_body(kind, cnt, row, np.cos(ang), np.sin(ang))
            nfeat[k, t] = S.features(kind, cnt, row, pose, np.cos(ang), np.sin(ang), 0.1, feats[k, t])
            feats[k, t, nfeat[k, t]:] = 0.0  # (rows past the count are scratch)
    res.update(support=sup, features=feats, feature_counts=nfeat)
    return res


def compare(a: dict[str, np.ndarray], b: dict[str, np.ndarray]) -> dict[str, Any]:
    """Per array of ``a``: the same bits in ``b`` (the bytes: -0.0 is not 0.0, NaN payloads count), else the
    largest difference."""
    report: dict[str, Any] = {}
    for name, x in a.items():
        y = b.get(name)
        if y is None or y.shape != x.shape:
            report[name] = "missing or another shape"
        elif x.dtype == y.dtype and np.array_equal(np.ascontiguousarray(x).view(np.uint8),
                                                   np.ascontiguousarray(y).view(np.uint8)):
            report[name] = "same"
        else:
            with np.errstate(invalid="ignore"):
                report[name] = f"differs (max {float(np.nanmax(np.abs(x.astype(float) - y.astype(float)))):.3g})"
    return report


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    sub = ap.add_subparsers(dest="cmd", required=True)
    s = sub.add_parser("save", help="save this checkout's outputs")
    s.add_argument("file")
    c = sub.add_parser("compare", help="compare two saved files")
    c.add_argument("before")
    c.add_argument("after")
    c.add_argument("--json", action="store_true")
    args = ap.parse_args(argv)
    if args.cmd == "save":
        np.savez_compressed(args.file, **outputs())
        print(f"saved {N_PAIRS} pairs' and {N_SHAPES} shapes' outputs to {args.file}")
        return 0
    with np.load(args.before) as fa, np.load(args.after) as fb:
        rep = compare(dict(fa), dict(fb))
    same = all(v == "same" for v in rep.values())
    if args.json:
        print(json.dumps({"pairs": N_PAIRS, "shapes": N_SHAPES, "bit_for_bit": same, "arrays": rep}))
    else:
        for k, v in rep.items():
            print(f"{k:24s} {v}")
        print("bit for bit" if same else "DIFFERENT")
    return 0 if same else 1


if __name__ == "__main__":
    sys.exit(main())
