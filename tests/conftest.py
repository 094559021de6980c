"""Shared hypothesis strategies for random convex shapes and poses.

Generic on purpose (other test modules import from here): every strategy returns real
``convex_nav.geometry`` shapes or pose arrays, never anything specific to one test.

* ``poses(spread)``                      -- (3,) arrays (px, py, theta)
* ``convex_polygons(...)``               -- random strictly convex polygons (vertices in convex
                                            position on a stretched, rotated, shifted circle)
* ``ellipses()``, ``superellipses()``    -- axis lengths in [lo, hi] * scale, p in {4, 6, 8}
* ``disc_intersections(...)``            -- 1..4 discs whose intersection is a proper, non-redundant
                                            lens / Reuleaux-like region (constructions are cached: the
                                            geometry constructor runs an optimiser)
* ``strictly_convex_shapes()``, ``any_shapes()``
* ``scales``                             -- the length scales 1e-3 .. 1e3 used by the scale tests
* ``paper_robots()``                     -- the five strictly convex robots of the paper's Sec. VIII

Parameters are drawn from integer grids where a construction is expensive, so hypothesis' repeats
and shrinks hit the cache.
"""

from __future__ import annotations

import os

# the kernels' ahead-of-time extension (when built, see convex_nav._jit) is used behind a check of every call's
# argument types: the suite shows every call site passes the compiled signatures (set before any import of
# convex_nav; subprocesses the tests start inherit it)
os.environ.setdefault("CONVEX_NAV_CHECK_COMPILED", "1")

from hypothesis import settings as _settings

# `make test` runs once, on a fresh clone or not: a fixed example stream (the same examples every run, as
# many as before), so the suite passes or fails the same way each time. HYPOTHESIS_EXPLORE=1 draws fresh
# examples instead (hypothesis' default: for looking for new failures; pin any it finds with @example).
_settings.register_profile("deterministic", derandomize=True)
_settings.register_profile("explore", derandomize=False)
_settings.load_profile("explore" if os.environ.get("HYPOTHESIS_EXPLORE") == "1" else "deterministic")

import functools

import numpy as np
from hypothesis import assume
from hypothesis import strategies as st

from convex_nav.geometry import ConvexPolygon, DiscIntersection, Ellipse, Superellipse

SCALES = (1e-3, 1e-2, 1e-1, 1.0, 1e1, 1e2, 1e3)
scales = st.sampled_from(SCALES)

_angle = st.floats(-np.pi, np.pi, allow_nan=False, allow_infinity=False)


@st.composite
def poses(draw, spread: float = 3.0, theta: bool = True) -> np.ndarray:
    """A pose (px, py, theta) with |p_i| <= spread."""
    coord = st.floats(-spread, spread, allow_nan=False, allow_infinity=False)
    t = draw(_angle) if theta else 0.0
    return np.array([draw(coord), draw(coord), t])


@st.composite
def unit_vectors(draw) -> np.ndarray:
    t = draw(_angle)
    return np.array([np.cos(t), np.sin(t)])


def polygon_vertices(
    n: int, gaps: np.ndarray, radius: float, aspect: float, rot: float, offset: np.ndarray
) -> np.ndarray:
    """n points on a circle (angular gaps ``gaps``), stretched by ``aspect`` along x, rotated, shifted."""
    t = np.cumsum(gaps) - gaps[0]
    pts = radius * np.stack([aspect * np.cos(t), np.sin(t)], axis=1)
    c, s = np.cos(rot), np.sin(rot)
    return pts @ np.array([[c, -s], [s, c]]).T + offset


@st.composite
def convex_polygons(
    draw,
    min_n: int = 3,
    max_n: int = 8,
    scale: float | None = 1.0,
    max_aspect: float = 6.0,
    offset: bool = True,
) -> ConvexPolygon:
    """Random strictly convex polygon, circumradius ~ scale (scale=None draws one from SCALES)."""
    s = draw(scales) if scale is None else scale
    n = draw(st.integers(min_n, max_n))
    # angular gaps >= 0.25 * (2 pi / n): vertices well separated, no collinear triples
    w = np.array(draw(st.lists(st.floats(0.25, 1.0), min_size=n, max_size=n)))
    gaps = 2 * np.pi * w / w.sum()
    radius = s * draw(st.floats(0.5, 2.0))
    aspect = draw(st.floats(1.0 / max_aspect, max_aspect))
    rot = draw(_angle)
    off = np.array(draw(st.tuples(st.floats(-0.3, 0.3), st.floats(-0.3, 0.3)))) * s if offset else np.zeros(2)
    return ConvexPolygon(polygon_vertices(n, gaps, radius, aspect, rot, off))


@st.composite
def ellipses(draw, lo: float = 0.3, hi: float = 2.0, scale: float = 1.0) -> Ellipse:
    return Ellipse(scale * draw(st.floats(lo, hi)), scale * draw(st.floats(lo, hi)))


@st.composite
def superellipses(draw, lo: float = 0.3, hi: float = 2.0, scale: float = 1.0, ps=(4, 6, 8)) -> Superellipse:
    return Superellipse(scale * draw(st.floats(lo, hi)), scale * draw(st.floats(lo, hi)), draw(st.sampled_from(ps)))


@functools.lru_cache(maxsize=4096)
def _disc_intersection(key: tuple) -> DiscIntersection | None:
    k, base, jit, R, d, c1, scale = key
    if k == 1:
        centers = np.array([c1], dtype=float) / 10.0
        radii = np.array(R[:1], dtype=float) / 10.0
    else:
        ang = base * np.pi / 18 + 2 * np.pi * np.arange(k) / k + np.array(jit) * 0.1 * np.pi / k
        u = np.stack([np.cos(ang), np.sin(ang)], axis=1)
        radii = np.array(R, dtype=float) / 10.0
        depth = np.array(d, dtype=float) / 10.0
        centers = -u * (radii - depth)[:, None]
    try:
        return DiscIntersection(centers * scale, radii * scale)
    except ValueError:
        return None


@st.composite
def disc_intersections(draw, min_k: int = 1, max_k: int = 4, scale: float = 1.0) -> DiscIntersection:
    """Intersection of k discs: disc k's boundary passes at depth d_k from the body origin in direction
    u_k (directions spread around the circle), so every disc owns an arc of the boundary."""
    k = draw(st.integers(min_k, max_k))
    ints = lambda lo, hi: tuple(draw(st.lists(st.integers(lo, hi), min_size=k, max_size=k)))  # noqa: E731
    key = (
        k,
        draw(st.integers(0, 35)),
        ints(-3, 3),
        ints(8, 30),
        ints(3, 10),
        tuple(draw(st.lists(st.integers(-5, 5), min_size=2, max_size=2))),
        float(scale),
    )
    shape = _disc_intersection(key)
    assume(shape is not None)
    return shape


def strictly_convex_shapes(scale: float = 1.0) -> st.SearchStrategy:
    return st.one_of(
        ellipses(scale=scale),
        superellipses(scale=scale),
        disc_intersections(scale=scale),
    )


def any_shapes(scale: float = 1.0) -> st.SearchStrategy:
    return st.one_of(convex_polygons(scale=scale), strictly_convex_shapes(scale=scale))


@functools.lru_cache(maxsize=1)
def paper_robots() -> tuple:
    """Robots 1..5 of the paper's Sec. VIII: superellipse p=4 (1.5, 1), intersection of three discs,
    intersection of two discs, an ellipse, superellipse p=6 (2, 1)."""
    ang = np.pi / 2 + 2 * np.pi * np.arange(3) / 3
    three = DiscIntersection(-0.6 * np.stack([np.cos(ang), np.sin(ang)], axis=1), np.full(3, 1.3))
    two = DiscIntersection(np.array([[0.0, 0.55], [0.0, -0.55]]), np.array([1.0, 1.0]))
    return (Superellipse(1.5, 1.0, 4), three, two, Ellipse(1.2, 0.7), Superellipse(2.0, 1.0, 6))


# ================================================================================================
# Shared checks of a distance result against quantities re-derived in benchmarks/_reference.py
# ================================================================================================


def length_scale(shape_a, shape_b) -> float:
    return float(shape_a.bounding_radius + shape_b.bounding_radius)


def check_result(res, shape_a, pose_a, shape_b, pose_b, rtol: float = 1e-9) -> None:
    """Invariants every DistanceResult must satisfy, whatever the pair class.

    Separated: witness points in their shapes, |z_a - z_b| = distance, direction = (z_b - z_a)/d,
    constraints_* = A_k(x, z*), KKT (14)/(28): stationarity, complementarity, lambda >= 0, every
    witness pair at distance d. Intersecting: h = 0, multipliers and gradients zero, a common point.
    """
    from benchmarks import _reference as ref

    L = length_scale(shape_a, shape_b)
    tol_len = rtol * L
    assert np.isfinite(res.distance) and np.isfinite(res.h) and np.isfinite(res.penetration)
    assert res.distance >= 0 and res.penetration >= 0
    assert res.h == res.distance**2 or abs(res.h - res.distance**2) <= 1e-15 * max(res.h, 1e-300)
    ra = len(ref.phi(shape_a, pose_a, pose_a[:2]))
    rb = len(ref.phi(shape_b, pose_b, pose_b[:2]))
    assert res.multipliers_a.shape == (ra,) and res.multipliers_b.shape == (rb,)
    assert res.constraints_a.shape == (ra,) and res.constraints_b.shape == (rb,)
    k = res.witness_pairs.shape[0]
    assert res.witness_pairs.shape == (k, 2, 2) and k in (1, 2)
    assert res.grad_h_a.shape == (k, 3) and res.grad_h_b.shape == (k, 3)
    assert np.all(np.isfinite(res.witness_pairs)) and np.all(np.isfinite(res.grad_h_a)) and np.all(np.isfinite(res.grad_h_b))
    # constraint values at z* as reported
    ca = ref.phi(shape_a, pose_a, res.point_a)
    cb = ref.phi(shape_b, pose_b, res.point_b)
    cscale_a = _constraint_scale(shape_a, L)
    cscale_b = _constraint_scale(shape_b, L)
    assert np.allclose(res.constraints_a, ca, rtol=0, atol=1e-12 * cscale_a)
    assert np.allclose(res.constraints_b, cb, rtol=0, atol=1e-12 * cscale_b)
    # primal feasibility (14d)/(28d) of every witness pair
    for za, zb in res.witness_pairs:
        assert np.max(ref.phi(shape_a, pose_a, za)) <= rtol * cscale_a, "witness point outside A"
        assert np.max(ref.phi(shape_b, pose_b, zb)) <= rtol * cscale_b, "witness point outside B"
    assert np.allclose(res.witness_pairs[0, 0], res.point_a, atol=1e-12 * L)
    assert np.allclose(res.witness_pairs[0, 1], res.point_b, atol=1e-12 * L)
    if res.intersecting:
        assert res.distance == 0.0 and res.h == 0.0
        assert np.all(res.multipliers_a == 0) and np.all(res.multipliers_b == 0)
        assert np.all(res.grad_h_a == 0) and np.all(res.grad_h_b == 0)
        assert np.linalg.norm(res.point_a - res.point_b) <= tol_len
        assert k == 1
        return
    assert res.penetration == 0.0
    assert res.distance > 0
    for za, zb in res.witness_pairs:
        assert abs(np.linalg.norm(zb - za) - res.distance) <= max(1e-12 * L, 1e-12 * res.distance) + 1e-3 * tol_len
    assert np.allclose(res.direction, (res.point_b - res.point_a) / res.distance, atol=1e-9 * max(1.0, L / res.distance))
    assert abs(np.linalg.norm(res.direction) - 1.0) <= 1e-12
    # KKT (14)/(28) at every witness pair (lambda* is unique; Lem. 6 / Lem. 9)
    la, lb = res.multipliers_a, res.multipliers_b
    assert np.all(la >= 0) and np.all(lb >= 0)
    for za, zb in res.witness_pairs:
        r = ref.kkt_residual(shape_a, pose_a, shape_b, pose_b, za, zb, la, lb)
        assert r["stationarity_a"] <= tol_len, r
        assert r["stationarity_b"] <= tol_len, r
        # complementarity (14b)/(28b): a positive multiplier only on an active row
        for lam, vals, cs in ((la, ref.phi(shape_a, pose_a, za), cscale_a), (lb, ref.phi(shape_b, pose_b, zb), cscale_b)):
            on = lam > 1e-12 * max(lam.max(), 1e-300)
            assert np.all(np.abs(vals[on]) <= rtol * cs), (lam, vals)


def _constraint_scale(shape, L: float) -> float:
    """Typical size of a constraint value A_k: length for polygons, length^2 for discs, 1 otherwise."""
    if hasattr(shape, "vertices"):
        return L
    if hasattr(shape, "centers"):
        return L * L
    return 1.0


def h_of(shape_a, shape_b):
    """h as a function of the stacked poses (6,), through the public API."""
    from convex_nav.distance import min_distance

    return lambda x: min_distance(shape_a, x[:3], shape_b, x[3:]).h
