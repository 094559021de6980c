"""Distance benchmark: the compiled kernels against independent references, per 5-robot step.

    python -m benchmarks.distance            # a table
    python -m benchmarks.distance --json     # one JSON object (the figures quoted in the README)

Three robot sets of five shapes each, all 10 pairs per step through one ``DistanceBatch.compute``
call (Python call overhead included):

* ``convex``: the paper's Sec. VIII robots -- superellipse p=4 (1.5, 1), intersections of three and
  of two discs, an ellipse, superellipse p=6 (2, 1);
* ``polygon``: five different polygons (triangle, rectangle, pentagon, trapezoid, stretched hexagon);
* ``mixed``: three strictly convex robots and two polygons (all pair classes occur).

Poses: a formation of five robots on a circle of radius 3.5 m (neighbours ~4 m apart, centre to
centre) moving by a random walk; every step jitters each robot by up to 0.6 m and 0.5 rad, so some
pairs come close (and occasionally touch). Each side is timed per step over ``--steps`` steps (200)
and the median per pair is reported. ``*_warm_us``: the next control step (robots moved by <= 5 cm,
0.03 rad) warm-started with this step's directions.

References (``benchmarks/_reference.py``): polygon pairs -- OSQP set up fresh per pair on QP (25),
eps 1e-10 + polishing; pairs with a strictly convex shape -- SciPy SLSQP on problem (12) with analytic
gradients. ``max_error`` is the largest |distance - reference distance| over all timed pairs.
``jit_warmup_s`` is the first ``compute`` call in a fresh interpreter (numba compile or cache load).
"""

from __future__ import annotations

import argparse
import contextlib
import io
import json
import os
import subprocess
import sys
import time

import numpy as np

from benchmarks import _reference as ref
from convex_nav.geometry import ConvexPolygon, DiscIntersection, Ellipse, Superellipse

RING = 3.5  # m: radius of the formation circle
JITTER_P = 0.6  # m
JITTER_T = 0.5  # rad


def convex_robots() -> list:
    t = np.deg2rad([90.0, 210.0, 330.0])
    three = DiscIntersection(0.8 * np.stack([np.cos(t), np.sin(t)], axis=1), [1.6, 1.6, 1.6])
    two = DiscIntersection([[0.0, 0.7], [0.0, -0.7]], [1.4, 1.4])
    return [Superellipse(1.5, 1.0, 4), three, two, Ellipse(1.6, 0.8), Superellipse(2.0, 1.0, 6)]


def polygon_robots() -> list:
    trapezoid = np.array([[-1.2, -0.6], [1.2, -0.6], [0.6, 0.6], [-0.6, 0.6]])
    hexagon = ConvexPolygon.regular(6, 1.0).vertices * np.array([1.6, 0.8])
    return [
        ConvexPolygon.regular(3, 1.3),
        ConvexPolygon.rectangle(2.4, 1.0),
        ConvexPolygon.regular(5, 1.1, phase=np.pi / 2),
        ConvexPolygon(trapezoid),
        ConvexPolygon(hexagon),
    ]


def mixed_robots() -> list:
    c, p = convex_robots(), polygon_robots()
    return [c[0], p[1], c[1], p[4], c[3]]


ALL_PAIRS = np.array([(i, j) for i in range(5) for j in range(i + 1, 5)], dtype=np.int64)


def trajectory(steps: int, seed: int) -> np.ndarray:
    """(steps, 5, 3) poses: a slowly drifting formation plus per-step jitter."""
    rng = np.random.default_rng(seed)
    ang = 2 * np.pi * np.arange(5) / 5
    base = np.stack([RING * np.cos(ang), RING * np.sin(ang), rng.uniform(-np.pi, np.pi, 5)], axis=1)
    out = np.empty((steps, 5, 3))
    drift = np.zeros((5, 3))
    for s in range(steps):
        drift += rng.normal(0.0, [0.05, 0.05, 0.05], size=(5, 3))
        drift[:, :2] = np.clip(drift[:, :2], -0.8, 0.8)
        jit = rng.uniform(-1, 1, size=(5, 3)) * [JITTER_P, JITTER_P, JITTER_T]
        out[s] = base + drift + jit
    return out


def _ref_pair(sa, xa, sb, xb) -> tuple[float, float]:
    """(distance, seconds) of the reference for one pair."""
    poly = isinstance(sa, ConvexPolygon) and isinstance(sb, ConvexPolygon)
    t0 = time.perf_counter()
    r = ref.osqp_polygon(sa, xa, sb, xb) if poly else ref.slsqp_convex(sa, xa, sb, xb)
    return r.distance, time.perf_counter() - t0


def run_set(shapes: list, steps: int, seed: int, warm_steps: int = 5) -> dict:
    from convex_nav.distance import DistanceBatch

    batch = DistanceBatch(shapes)
    traj = trajectory(steps + warm_steps, seed)
    for s in range(warm_steps):  # caches, branch predictors, buffers
        batch.compute(traj[s], ALL_PAIRS)
    traj = traj[warm_steps:]
    ours, ours_warm, refs = [], [], []
    ours_d = np.empty((steps, len(ALL_PAIRS)))
    ref_d = np.empty_like(ours_d)
    n_int = 0
    # our side first, in its own loops (no reference solver in between to evict caches)
    for s in range(steps):
        t0 = time.perf_counter()
        out = batch.compute(traj[s], ALL_PAIRS)
        ours.append(time.perf_counter() - t0)
        ours_d[s] = out.distance
        n_int += int(np.sum(out.intersecting))
    # warm start: the next control step (robots moved by <= 0.05 m, 0.03 rad) from this step's result
    rng = np.random.default_rng(seed + 1000)
    for s in range(steps):
        prev_dir = batch.compute(traj[s], ALL_PAIRS, copy=True).direction
        X1 = traj[s] + rng.uniform(-1, 1, size=(5, 3)) * [0.05, 0.05, 0.03]
        t0 = time.perf_counter()
        batch.compute(X1, ALL_PAIRS, warm_start=prev_dir)
        ours_warm.append(time.perf_counter() - t0)
    ref_time_by_class: dict[str, list[float]] = {"polygon": [], "convex": []}
    for s in range(steps):
        X = traj[s]
        tot = 0.0
        for q, (i, j) in enumerate(ALL_PAIRS):
            with contextlib.redirect_stdout(io.StringIO()):
                d, dt = _ref_pair(shapes[i], X[i], shapes[j], X[j])
            ref_d[s, q] = d
            tot += dt
            poly = isinstance(shapes[i], ConvexPolygon) and isinstance(shapes[j], ConvexPolygon)
            ref_time_by_class["polygon" if poly else "convex"].append(dt)
        refs.append(tot)
    err = np.abs(ours_d - ref_d)
    P = len(ALL_PAIRS)
    return {
        "pair_us": 1e6 * float(np.median(ours)) / P,
        "pair_warm_us": 1e6 * float(np.median(ours_warm)) / P if ours_warm else float("nan"),
        "pair_p99_us": 1e6 * float(np.percentile(ours, 99)) / P,
        "reference_pair_us": 1e6 * float(np.median(refs)) / P,
        "reference_polygon_pair_us": 1e6 * float(np.median(ref_time_by_class["polygon"])) if ref_time_by_class["polygon"] else float("nan"),
        "reference_convex_pair_us": 1e6 * float(np.median(ref_time_by_class["convex"])) if ref_time_by_class["convex"] else float("nan"),
        "max_error": float(err.max()),
        "median_error": float(np.median(err)),
        "min_distance": float(ours_d.min()),
        "intersecting_pairs": n_int,
        "pairs_timed": int(steps * P),
    }


def jit_warmup(timeout: float = 600.0) -> dict:
    """First-call time in a fresh interpreter (numba compile, or loading its on-disk cache)."""
    code = (
        "import time, json\n"
        "t0 = time.perf_counter()\n"
        "from convex_nav.distance import DistanceBatch\n"
        "from benchmarks.distance import convex_robots, polygon_robots, ALL_PAIRS, trajectory\n"
        "t1 = time.perf_counter()\n"
        "b = DistanceBatch(convex_robots()); X = trajectory(1, 0)[0]\n"
        "t2 = time.perf_counter(); b.compute(X, ALL_PAIRS); t3 = time.perf_counter()\n"
        "bp = DistanceBatch(polygon_robots())\n"
        "t4 = time.perf_counter(); bp.compute(X, ALL_PAIRS); t5 = time.perf_counter()\n"
        "print(json.dumps({'import_s': t1 - t0, 'first': t3 - t2, 'second_class': t5 - t4}))\n"
    )
    env = dict(os.environ)
    root = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
    env["PYTHONPATH"] = root + os.pathsep + env.get("PYTHONPATH", "")
    res = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=timeout, env=env, cwd=root)
    if res.returncode != 0:
        raise RuntimeError(f"warm-up subprocess failed:\n{res.stderr}")
    return json.loads(res.stdout.strip().splitlines()[-1])


def main(argv: list[str] | None = None) -> dict:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--json", action="store_true", help="print one JSON object instead of a table")
    ap.add_argument("--steps", type=int, default=200, help="timed 5-robot steps per robot set")
    ap.add_argument("--seed", type=int, default=0)
    args = ap.parse_args(argv)
    if args.steps < 1:
        ap.error("--steps: must be >= 1")

    warm = jit_warmup()
    sets = {"polygon": polygon_robots(), "convex": convex_robots(), "mixed": mixed_robots()}
    res = {k: run_set(v, args.steps, args.seed + n) for n, (k, v) in enumerate(sets.items())}
    out = {
        "polygon_pair_us": res["polygon"]["pair_us"],
        "convex_pair_us": res["convex"]["pair_us"],
        "mixed_pair_us": res["mixed"]["pair_us"],
        "polygon_pair_warm_us": res["polygon"]["pair_warm_us"],
        "convex_pair_warm_us": res["convex"]["pair_warm_us"],
        "mixed_pair_warm_us": res["mixed"]["pair_warm_us"],
        "reference_polygon_pair_us": res["polygon"]["reference_pair_us"],
        "reference_convex_pair_us": res["convex"]["reference_pair_us"],
        "reference_mixed_pair_us": res["mixed"]["reference_pair_us"],
        "speedup_polygon": res["polygon"]["reference_pair_us"] / res["polygon"]["pair_us"],
        "speedup_convex": res["convex"]["reference_pair_us"] / res["convex"]["pair_us"],
        "speedup_mixed": res["mixed"]["reference_pair_us"] / res["mixed"]["pair_us"],
        "max_error": max(r["max_error"] for r in res.values()),
        "max_error_polygon": res["polygon"]["max_error"],
        "max_error_convex": res["convex"]["max_error"],
        "max_error_mixed": res["mixed"]["max_error"],
        "jit_warmup_s": warm["first"],
        "import_s": warm["import_s"],
        "steps": args.steps,
        "pairs_per_step": len(ALL_PAIRS),
        "intersecting_pairs": {k: r["intersecting_pairs"] for k, r in res.items()},
        "min_distance_m": {k: r["min_distance"] for k, r in res.items()},
        "references": {"polygon": "OSQP fresh per pair, QP (25), eps 1e-10, polishing",
                       "convex": "SciPy SLSQP, problem (12), analytic gradients, ftol 1e-14"},
    }
    if args.json:
        print(json.dumps(out))
    else:
        print(f"distance benchmark: {args.steps} steps x {len(ALL_PAIRS)} pairs per robot set (median us per pair)")
        print(f"{'set':<9}{'ours':>10}{'ours warm':>11}{'p99':>9}{'reference':>12}{'speedup':>9}{'max err':>11}{'touch/overlap':>15}{'min d (m)':>11}")
        for k, r in res.items():
            print(f"{k:<9}{r['pair_us']:>10.2f}{r['pair_warm_us']:>11.2f}{r['pair_p99_us']:>9.2f}{r['reference_pair_us']:>12.1f}"
                  f"{r['reference_pair_us'] / r['pair_us']:>9.0f}{r['max_error']:>11.1e}{r['intersecting_pairs']:>15d}{r['min_distance']:>11.3f}")
        print(f"first call in a fresh process (numba compile / cache load): {warm['first']:.3f} s; import {warm['import_s']:.3f} s")
        print("references: polygon = OSQP fresh per pair (QP (25), eps 1e-10, polishing); "
              "convex/mixed = SciPy SLSQP (problem (12), analytic gradients); mixed uses OSQP for its polygon pairs")
    return out


if __name__ == "__main__":
    main()
