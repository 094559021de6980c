"""Distance benchmark: ours against coal (GJK/EPA, the successor of hpp-fcl) side by side, and against
an exact reference.

    python -m benchmarks.distance            # tables
    python -m benchmarks.distance --json     # one JSON object (the figures quoted in the README)

Shapes (one per kind): a stretched hexagon, an ellipse (1.2, 0.7), a superellipse p = 4 (1.5, 1) and an
intersection of three discs; every unordered pair of kinds is a *pair class* (10). For each class
``--pairs`` random pose pairs are drawn (seeded) and split into separated and overlapping ones by the
exact reference. coal sees the 2-D shapes as tall prisms (the polygon exactly, the ellipse as an
ellipsoid with a long vertical axis, the superellipse and the disc intersection as the convex hull of
256 boundary samples): their distance is attained in the plane z = 0, and a vertical translation is
never the shortest way out.

Timing: CPU time of this thread (``time.thread_time_ns``), chunks of 25 calls, ``--rounds`` rounds in
which ours and coal alternate per class (interleaved, so background load hits both alike); reported
are medians over all chunks (microseconds per pair) and the median of the per-round ratios.

* ``single``: one pair per call from Python, separated pairs. Ours: ``min_distance(A, pose_a, B,
  pose_b)`` (poses checked, full result with multipliers), the poses (3,) arrays built beforehand as
  coal's transforms are. coal ``call``: ``coal.distance`` with
  transforms, request and result built beforehand (the bare call); coal ``from_pose``: the same call
  plus building the two ``Transform3s`` from the poses (x, y, theta) and reading the nearest points --
  what a single call from a pose costs a coal user. A coal ``DistanceResult`` keeps the least distance
  over the calls it is passed to (and skips work above it), so every coal call here starts with
  ``res.clear()`` (reusing a result without it returns the earlier pair's distance).
* ``batched``: one ``DistanceBatch.compute`` over all pairs of a class, against a Python loop over
  coal's prebuilt ``ComputeDistance`` functors with prebuilt transforms (per pair).
* ``overlap_single`` / ``overlap_batched``: overlapping pairs of the nine classes with a strictly convex
  shape: our exact penetration depth against coal's EPA (signed distance) at its default tolerances.

Accuracy (``accuracy``): the signed distance (minus the penetration depth when overlapping) against an
exact reference -- shapely and the Minkowski-difference hull for polygon pairs; otherwise the global
root solve of f'(psi) on the support functions (``benchmarks._reference.signed_distance``), itself
checked against a 50-digit evaluation (mpmath) on a subsample (``reference_vs_50_digits``). coal's
error is listed for both its default tolerances and ``gjk_tolerance = epa_tolerance = 1e-10``
(``coal_tight_failures``: results that are not finite or off by more than 1e-6 of the size).

Limits (``growth``): single-call time of an n-gon (n = 4 .. 64) against the ellipse and against an
n-gon, and of a k-disc intersection (k = 2 .. 16) against the ellipse; ``*_us_per_vertex`` is the
least-squares slope.

coal is optional (``pip install 'convex_nav[bench]'``; ``make bench`` installs it): without it the coal
columns are ``null`` and a note says so.
"""

from __future__ import annotations

import argparse
import json
import math
import sys
import time
from collections.abc import Callable
from typing import Any

import numpy as np

from benchmarks import _reference as ref
from convex_nav.distance import DistanceBatch, min_distance
from convex_nav.geometry import ConvexPolygon, DiscIntersection, Ellipse, Shape, Superellipse

CHUNK = 25


def robots() -> dict[str, Shape]:
    t = np.deg2rad([90.0, 210.0, 330.0])
    return {
        "polygon": ConvexPolygon(ConvexPolygon.regular(6, 1.0).vertices * np.array([1.6, 0.8])),
        "ellipse": Ellipse(1.2, 0.7),
        "superellipse": Superellipse(1.5, 1.0, 4),
        "discs": DiscIntersection(0.8 * np.stack([np.cos(t), np.sin(t)], axis=1), [1.6, 1.6, 1.6]),
    }


def pair_classes() -> list[tuple[str, str]]:
    names = list(robots())
    return [(a, b) for i, a in enumerate(names) for b in names[i:]]


def sample_poses(A: Shape, B: Shape, n: int, rng: np.random.Generator) -> tuple[np.ndarray, np.ndarray]:
    """n pose pairs: A at the origin (random heading), B at a random direction and centre distance
    0 .. 2 x the sum of the bounding radii (about a third of them overlap)."""
    R = A.bounding_radius + B.bounding_radius
    ang = rng.uniform(-np.pi, np.pi, n)
    r = R * rng.uniform(0.0, 2.0, n)
    xa = np.stack([np.zeros(n), np.zeros(n), rng.uniform(-np.pi, np.pi, n)], axis=1)
    xb = np.stack([r * np.cos(ang), r * np.sin(ang), rng.uniform(-np.pi, np.pi, n)], axis=1)
    return xa, xb


def exact_signed(A: Shape, xa: np.ndarray, B: Shape, xb: np.ndarray) -> tuple[float, float]:
    """(signed distance, psi*) from the exact references (psi* nan for polygon pairs)."""
    if isinstance(A, ConvexPolygon) and isinstance(B, ConvexPolygon):
        d = ref.shapely_distance(A, xa, B, xb)
        return (d if d > 0 else -ref.polygon_penetration(A, xa, B, xb)), float("nan")
    return ref.signed_distance(A, xa, B, xb, grid=360)


# ------------------------------------------------------------------------------------------------
# coal side
# ------------------------------------------------------------------------------------------------
def _coal() -> Any:
    try:
        import coal
    except ImportError:
        return None
    return coal


def coal_geometry(coal: Any, S: Shape) -> Any:
    H = 50.0 * S.bounding_radius
    if isinstance(S, Ellipse):
        return coal.Ellipsoid(S.a, S.b, H)
    pts = S.vertices if isinstance(S, ConvexPolygon) else S.boundary(256)
    v = coal.StdVec_Vec3s()
    for x, y in pts:
        for z in (-H, H):
            v.append(np.array([x, y, z]))
    return coal.Convex.convexHull(v, False, None)


def coal_transform(coal: Any, x: np.ndarray) -> Any:
    c, s = math.cos(x[2]), math.sin(x[2])
    return coal.Transform3s(np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]]), np.array([x[0], x[1], 0.0]))


def coal_request(coal: Any, tol: float | None = None) -> Any:
    req = coal.DistanceRequest()
    req.enable_signed_distance = True
    if tol is not None:
        req.gjk_tolerance = tol
        req.epa_tolerance = tol
    return req


# ------------------------------------------------------------------------------------------------
# timing
# ------------------------------------------------------------------------------------------------
def _chunks(call: Callable[[int], Any], n: int, calls: int = 4 * CHUNK) -> list[float]:
    """Per-call CPU time (us) of consecutive chunks of CHUNK calls ``call(k)``, k = 0 .. n-1 cycled,
    at least ``calls`` calls and every k once."""
    out = []
    k = 0
    for _ in range(max(calls, n) // CHUNK):
        t0 = time.thread_time_ns()
        for _ in range(CHUNK):
            call(k % n)
            k += 1
        out.append((time.thread_time_ns() - t0) / CHUNK / 1e3)
    return out


def _summary(times: dict[str, list[list[float]]], ours: str = "ours") -> dict[str, Any]:
    """Medians over all chunks, and the median of the per-round ratios other / ours."""
    out: dict[str, Any] = {}
    for k, rounds in times.items():
        out[f"{k}_us"] = float(np.median(np.concatenate(rounds))) if rounds else None
    for k, rounds in times.items():
        if k == ours or not rounds:
            continue
        ratios = [np.median(o) / np.median(u) for o, u in zip(rounds, times[ours])]
        out[f"ratio_{k}_over_ours"] = float(np.median(ratios))
    return out


# ------------------------------------------------------------------------------------------------
def run(pairs: int = 200, rounds: int = 5, seed: int = 0, mp_checks: int = 2) -> dict[str, Any]:
    coal = _coal()
    shapes = robots()
    rng = np.random.default_rng(seed)
    classes = pair_classes()
    data: dict[str, dict[str, Any]] = {}
    for a, b in classes:
        A, B = shapes[a], shapes[b]
        xa, xb = sample_poses(A, B, pairs, rng)
        exact = [exact_signed(A, xa[k], B, xb[k]) for k in range(pairs)]
        sd = np.array([e[0] for e in exact])
        L = A.bounding_radius + B.bounding_radius
        keep = np.abs(sd) > 1e-9 * L  # touching pairs belong to neither set
        sep = np.flatnonzero((sd > 0) & keep)
        ovl = np.flatnonzero((sd < 0) & keep)
        data[f"{a}-{b}"] = dict(A=A, B=B, xa=xa, xb=xb, sd=sd, psi=np.array([e[1] for e in exact]), sep=sep, ovl=ovl, L=L)

    # ---- accuracy -------------------------------------------------------------------------------
    acc: dict[str, Any] = {"per_class": {}}
    err_sep, err_ovl, cerr_sep, cerr_ovl, tight_fail, tight_n = [], [], [], [], 0, 0
    mp_ref, mp_ours = [], []
    for name, d in data.items():
        A, B, xa, xb, sd = d["A"], d["B"], d["xa"], d["xb"], d["sd"]
        ours = np.empty(pairs)
        for k in range(pairs):
            r = min_distance(A, xa[k], B, xb[k])
            ours[k] = -r.penetration if r.intersecting else r.distance
        e = np.abs(ours - sd)
        row = {"max_error_separated": float(e[d["sep"]].max()) if d["sep"].size else None,
               "max_error_overlap": float(e[d["ovl"]].max()) if d["ovl"].size else None,
               "separated": int(d["sep"].size), "overlapping": int(d["ovl"].size)}
        err_sep += list(e[d["sep"]])
        err_ovl += list(e[d["ovl"]])
        if coal is not None:
            ga, gb = coal_geometry(coal, A), coal_geometry(coal, B)
            for tol, store in ((None, "coal"), (1e-10, "coal_tight")):
                req = coal_request(coal, tol)
                cd = np.empty(pairs)
                for k in range(pairs):
                    res = coal.DistanceResult()
                    try:
                        cd[k] = coal.distance(ga, coal_transform(coal, xa[k]), gb, coal_transform(coal, xb[k]), req, res)
                    except Exception:  # noqa: BLE001 -- a coal failure counts as one
                        cd[k] = np.nan
                ce = np.abs(cd - sd)
                ce[~np.isfinite(ce)] = np.inf
                if store == "coal":
                    row["coal_max_error_separated"] = float(ce[d["sep"]].max()) if d["sep"].size else None
                    row["coal_max_error_overlap"] = float(ce[d["ovl"]].max()) if d["ovl"].size else None
                    cerr_sep += list(ce[d["sep"]])
                    cerr_ovl += list(ce[d["ovl"]])
                else:
                    bad = ~(ce <= 1e-6 * d["L"])
                    row["coal_tight_failures_overlap"] = int(np.sum(bad[d["ovl"]]))
                    tight_fail += int(np.sum(bad[d["ovl"]]))
                    tight_n += int(d["ovl"].size)
        # the reference against 50 digits on a few pairs of each kind (strictly convex classes)
        if not (isinstance(A, ConvexPolygon) and isinstance(B, ConvexPolygon)):
            for idx in list(d["sep"][:mp_checks]) + list(d["ovl"][:mp_checks]):
                hp = ref.signed_distance_mp(A, xa[idx], B, xb[idx], float(d["psi"][idx]))
                mp_ref.append(abs(hp - sd[idx]))
                mp_ours.append(abs(hp - ours[idx]))
        acc["per_class"][name] = row
    acc["max_error_separated"] = float(max(err_sep))
    acc["max_error_overlap"] = float(max(err_ovl))
    acc["reference_vs_50_digits"] = float(max(mp_ref))
    acc["ours_vs_50_digits"] = float(max(mp_ours))
    acc["checked_at_50_digits"] = len(mp_ref)
    if coal is not None:
        acc["coal_max_error_separated"] = float(max(cerr_sep))
        acc["coal_max_error_overlap"] = float(max(cerr_ovl))
        acc["coal_tight_failures_overlap"] = tight_fail
        acc["coal_tight_overlapping_pairs"] = tight_n

    # ---- timing ---------------------------------------------------------------------------------
    single: dict[str, dict[str, list[list[float]]]] = {}
    batched: dict[str, dict[str, list[list[float]]]] = {}
    osingle: dict[str, dict[str, list[list[float]]]] = {}
    obatched: dict[str, dict[str, list[list[float]]]] = {}
    prepared = {}
    for name, d in data.items():
        A, B = d["A"], d["B"]
        item: dict[str, Any] = {}
        for mode, idx in (("sep", d["sep"]), ("ovl", d["ovl"])):
            n = idx.size
            xa, xb = d["xa"][idx].copy(), d["xb"][idx].copy()
            bt = DistanceBatch([A] * n + [B] * n) if n else None
            X = np.concatenate([xa, xb]) if n else None
            P = np.stack([np.arange(n), n + np.arange(n)], axis=1).astype(np.int64) if n else None
            it = dict(n=n, xa=xa, xb=xb, pa=list(xa), pb=list(xb), batch=bt, X=X, P=P)
            if coal is not None and n:
                ga, gb = coal_geometry(coal, A), coal_geometry(coal, B)
                it.update(ga=ga, gb=gb, req=coal_request(coal), res=coal.DistanceResult(),
                          ta=[coal_transform(coal, x) for x in xa], tb=[coal_transform(coal, x) for x in xb],
                          functor=coal.ComputeDistance(ga, gb))
            item[mode] = it
        prepared[name] = item
    for rnd in range(rounds):
        for name, item in prepared.items():
            A, B = data[name]["A"], data[name]["B"]
            for mode, (sg, bt) in (("sep", (single, batched)), ("ovl", (osingle, obatched))):
                it = item[mode]
                if it["n"] < 2 or (mode == "ovl" and name == "polygon-polygon"):
                    continue
                xa, xb, n = it["xa"], it["xb"], it["n"]
                s = sg.setdefault(name, {"ours": [], "coal_call": [], "coal_from_pose": []} if mode == "sep" else {"ours": [], "coal": []})
                b = bt.setdefault(name, {"ours": [], "coal_functor": []})
                pa, pb = it["pa"], it["pb"]
                s["ours"].append(_chunks(lambda k: min_distance(A, pa[k], B, pb[k]), n))
                batch, X, P = it["batch"], it["X"], it["P"]
                tb = []
                for _ in range(8):
                    t0 = time.thread_time_ns()
                    batch.compute(X, P)
                    tb.append((time.thread_time_ns() - t0) / n / 1e3)
                b["ours"].append(tb)
                if coal is None:
                    continue
                ga, gb, req, res, ta, tbb, fn = it["ga"], it["gb"], it["req"], it["res"], it["ta"], it["tb"], it["functor"]
                if mode == "sep":
                    s["coal_call"].append(_chunks(lambda k: (res.clear(), coal.distance(ga, ta[k], gb, tbb[k], req, res)), n))

                    def from_pose(k: int) -> Any:
                        res.clear()
                        d_ = coal.distance(ga, coal_transform(coal, xa[k]), gb, coal_transform(coal, xb[k]), req, res)
                        return d_, res.getNearestPoint1(), res.getNearestPoint2()

                    s["coal_from_pose"].append(_chunks(from_pose, n))
                else:
                    def from_pose_o(k: int) -> Any:
                        res.clear()
                        d_ = coal.distance(ga, coal_transform(coal, xa[k]), gb, coal_transform(coal, xb[k]), req, res)
                        return d_, res.normal

                    s["coal"].append(_chunks(from_pose_o, n))
                tf = []
                for _ in range(8):
                    t0 = time.thread_time_ns()
                    for k in range(n):
                        res.clear()
                        fn(ta[k], tbb[k], req, res)
                    tf.append((time.thread_time_ns() - t0) / n / 1e3)
                b["coal_functor"].append(tf)
    # drop empty coal lists when coal is missing
    def summarise(tab: dict[str, dict[str, list[list[float]]]]) -> dict[str, Any]:
        return {k: _summary({m: r for m, r in v.items() if r}) for k, v in tab.items()}

    out: dict[str, Any] = {
        "single": summarise(single),
        "batched": summarise(batched),
        "overlap_single": summarise(osingle),
        "overlap_batched": summarise(obatched),
        "accuracy": acc,
    }
    out["single_ours_max_us"] = max(v["ours_us"] for v in out["single"].values())
    if coal is not None:
        out["single_faster_than_coal_call"] = {k: v["ratio_coal_call_over_ours"] > 1 for k, v in out["single"].items()}
        out["single_faster_than_coal_from_pose"] = {k: v["ratio_coal_from_pose_over_ours"] > 1 for k, v in out["single"].items()}
        out["overlap_single_faster_than_coal"] = {k: v["ratio_coal_over_ours"] > 1 for k, v in out["overlap_single"].items()}
        out["overlap_batched_faster_than_coal"] = {k: v["ratio_coal_functor_over_ours"] > 1 for k, v in out["overlap_batched"].items()}
        out["coal_version"] = getattr(coal, "__version__", "?")
    else:
        out["coal"] = "not installed: pip install 'convex_nav[bench]' (or make bench) for the coal columns"
    out["growth"] = growth(rounds=max(1, rounds // 2), seed=seed)
    out["pairs_per_class"] = pairs
    out["rounds"] = rounds
    return out


def growth(rounds: int = 3, seed: int = 0, n_poses: int = 100) -> dict[str, Any]:
    """Single-call time against the number of vertices / discs (limits)."""
    rng = np.random.default_rng(seed + 7)
    E = Ellipse(1.2, 0.7)
    res: dict[str, Any] = {}

    def time_pair(A: Shape, B: Shape) -> float:
        xa, xb = sample_poses(A, B, 4 * n_poses, rng)
        R = A.bounding_radius + B.bounding_radius
        far = np.hypot(xb[:, 0], xb[:, 1]) > R  # bounding discs apart: separated
        xa, xb = xa[far][:n_poses], xb[far][:n_poses]
        ts = []
        for _ in range(rounds):
            ts += _chunks(lambda k: min_distance(A, xa[k], B, xb[k]), len(xa))
        return float(np.median(ts))

    ns = [4, 8, 16, 32, 64]
    pe = {n: time_pair(ConvexPolygon.regular(n, 1.0), E) for n in ns}
    pp = {n: time_pair(ConvexPolygon.regular(n, 1.0), ConvexPolygon.regular(n, 1.0, phase=0.1)) for n in ns}
    ks = [2, 4, 8, 16]

    def discs(k: int) -> DiscIntersection:
        t = 2 * np.pi * np.arange(k) / k
        return DiscIntersection(-0.9 * np.stack([np.cos(t), np.sin(t)], axis=1), np.ones(k))

    de = {k: time_pair(discs(k), E) for k in ks}
    res["polygon_vs_ellipse_us"] = {str(n): v for n, v in pe.items()}
    res["polygon_vs_polygon_us"] = {str(n): v for n, v in pp.items()}
    res["discs_vs_ellipse_us"] = {str(k): v for k, v in de.items()}
    res["polygon_vs_ellipse_us_per_vertex"] = float(np.polyfit(ns, list(pe.values()), 1)[0])
    res["polygon_vs_polygon_us_per_vertex"] = float(np.polyfit(ns, list(pp.values()), 1)[0])
    res["discs_vs_ellipse_us_per_disc"] = float(np.polyfit(ks, list(de.values()), 1)[0])
    return res


def main(argv: list[str] | None = None) -> dict[str, Any]:
    ap = argparse.ArgumentParser(description=(__doc__ or "").split("\n\n")[0])
    ap.add_argument("--json", action="store_true", help="print one JSON object instead of tables")
    ap.add_argument("--pairs", type=int, default=200, help="random pose pairs per pair class")
    ap.add_argument("--rounds", type=int, default=5, help="interleaved timing rounds")
    ap.add_argument("--seed", type=int, default=0)
    args = ap.parse_args(argv)
    if args.pairs < 20:
        ap.error("--pairs: must be >= 20")
    if args.rounds < 1:
        ap.error("--rounds: must be >= 1")
    if _coal() is None:
        print("benchmarks.distance: coal is not installed -- its columns are left out "
              "(pip install 'convex_nav[bench]' or make bench)", file=sys.stderr)
    out = run(args.pairs, args.rounds, args.seed)
    if args.json:
        print(json.dumps(out, indent=1))
        return out
    for title, key, cols in (("single call, separated (us per pair)", "single", ("ours", "coal_call", "coal_from_pose")),
                             ("batched, separated (us per pair)", "batched", ("ours", "coal_functor")),
                             ("single call, overlapping: penetration (us per pair)", "overlap_single", ("ours", "coal")),
                             ("batched, overlapping (us per pair)", "overlap_batched", ("ours", "coal_functor"))):
        print(f"\n{title}")
        print(f"{'class':<26}" + "".join(f"{c:>16}" for c in cols) + "".join(f"{c + '/ours':>20}" for c in cols[1:]))
        for name, v in out[key].items():
            cells = "".join(f"{v.get(c + '_us') or float('nan'):>16.2f}" for c in cols)
            rat = "".join(f"{v.get('ratio_' + c + '_over_ours', float('nan')):>20.2f}" for c in cols[1:])
            print(f"{name:<26}{cells}{rat}")
    a = out["accuracy"]
    print(f"\naccuracy: ours max error separated {a['max_error_separated']:.1e}, overlapping {a['max_error_overlap']:.1e}; "
          f"reference vs 50 digits {a['reference_vs_50_digits']:.1e} ({a['checked_at_50_digits']} pairs)")
    if "coal_max_error_separated" in a:
        print(f"coal (default tolerances) max error separated {a['coal_max_error_separated']:.1e}, overlapping "
              f"{a['coal_max_error_overlap']:.1e}; at tolerance 1e-10: {a['coal_tight_failures_overlap']} of "
              f"{a['coal_tight_overlapping_pairs']} overlapping pairs failed")
    g = out["growth"]
    print(f"\ngrowth: polygon vs ellipse {g['polygon_vs_ellipse_us']} us ({g['polygon_vs_ellipse_us_per_vertex']:.3f} us/vertex); "
          f"polygon vs polygon {g['polygon_vs_polygon_us']} ({g['polygon_vs_polygon_us_per_vertex']:.3f} us/vertex); "
          f"discs vs ellipse {g['discs_vs_ellipse_us']} ({g['discs_vs_ellipse_us_per_disc']:.3f} us/disc)")
    return out


if __name__ == "__main__":
    main()
