"""Minimum distance for pairs with a strictly convex shape (problem (12), KKT (14)) against
independent references: a conic formulation of (12) solved by Clarabel and polished by Newton on
the KKT system (``benchmarks/_reference.py``, constraint functions re-derived from the shape data),
closed forms, and finite differences of h for the envelope gradient.
"""

from __future__ import annotations

import math

import numpy as np
import pytest
from conftest import (
    SCALES,
    any_shapes,
    check_result,
    convex_polygons,
    disc_intersections,
    ellipses,
    h_of,
    length_scale,
    paper_robots,
    poses,
    strictly_convex_shapes,
    superellipses,
)
from hypothesis import assume, example, given, settings
from hypothesis import strategies as st
from numba import njit

import convex_nav._kernels as K
from benchmarks import _reference as ref
from convex_nav.distance import DistanceBatch, min_distance
from convex_nav.geometry import ConvexPolygon, DiscIntersection, Ellipse, Superellipse, rotation

REF = settings(max_examples=70, deadline=None)
FEW = settings(max_examples=30, deadline=None)


def _pair_poses(spread: float = 3.0):
    return st.tuples(poses(spread), poses(spread))


def compare_with_conic(res, A, xa, B, xb, dist_tol: float = 1e-8, lam_rtol: float = 1e-6):
    """The distance within ``dist_tol`` x the length scale of the reference, the multipliers within
    ``lam_rtol`` relative of the KKT-polished conic reference when the pair is clearly apart.

    Reference distance: the conic solution's separating direction refined to max_u f(u) with the
    re-derived support functions (``ref.separation``: a certificate that is exact to roundoff even at
    flat superellipse tips, where witness points are ill-conditioned); the raw conic distance must agree
    with it to solver accuracy (a check of the certificate itself)."""
    r = ref.conic(A, xa, B, xb)
    L = max(ref.length_scale(A), ref.length_scale(B))
    if r.distance > 1e-9 * L:
        d_ref = max(0.0, ref.separation(A, xa, B, xb, r.point_b - r.point_a))
    else:
        d_ref = 0.0
    # the certificate is a lower bound, the conic distance (feasible points) an upper bound
    assert d_ref <= r.distance + 1e-9 * L and r.distance - d_ref <= 1e-4 * L, (d_ref, r.distance, r.status)
    assert abs(res.distance - d_ref) <= dist_tol * L, (res.distance, d_ref, r.distance, r.status)
    if not res.intersecting and res.distance > 1e-6 * L and "newton" in r.status:
        for ours, theirs in ((res.multipliers_a, r.multipliers_a), (res.multipliers_b, r.multipliers_b)):
            scale = max(np.max(np.abs(theirs)), 1e-300)
            assert np.max(np.abs(ours - theirs)) <= lam_rtol * scale, (ours, theirs)
    return r


# ================================================================================================
# Random pairs vs the conic reference, KKT residuals
# ================================================================================================


@given(strictly_convex_shapes(), strictly_convex_shapes(), _pair_poses())
@settings(max_examples=120, deadline=None)
def test_strictly_convex_pairs_vs_conic(A, B, xs):
    xa, xb = xs
    res = min_distance(A, xa, B, xb)
    check_result(res, A, xa, B, xb)
    assert res.unique
    compare_with_conic(res, A, xa, B, xb)


@given(strictly_convex_shapes(), convex_polygons(), _pair_poses(), st.booleans())
@settings(max_examples=120, deadline=None)
def test_mixed_pairs_vs_conic(S, P, xs, swap):
    xa, xb = xs
    A, B = (P, S) if swap else (S, P)
    res = min_distance(A, xa, B, xb)
    check_result(res, A, xa, B, xb)
    assert res.unique  # one strictly convex set: z* unique (Lem. 2)
    compare_with_conic(res, A, xa, B, xb)


@given(st.sampled_from(range(5)), st.sampled_from(range(5)), _pair_poses(4.0))
@REF
def test_paper_robots_vs_conic(i, j, xs):
    assume(i != j)
    A, B = paper_robots()[i], paper_robots()[j]
    xa, xb = xs
    res = min_distance(A, xa, B, xb)
    check_result(res, A, xa, B, xb)
    compare_with_conic(res, A, xa, B, xb)


@given(st.sampled_from(SCALES), st.data())
@settings(max_examples=60, deadline=None)
def test_scales(scale, data):
    A = data.draw(st.one_of(ellipses(scale=scale), superellipses(scale=scale), disc_intersections(scale=scale)))
    B = data.draw(st.one_of(ellipses(scale=scale), superellipses(scale=scale), disc_intersections(scale=scale),
                            convex_polygons(scale=scale)))
    xa, xb = data.draw(_pair_poses(3.0 * scale))
    res = min_distance(A, xa, B, xb)
    check_result(res, A, xa, B, xb)
    compare_with_conic(res, A, xa, B, xb)


# ================================================================================================
# Closed forms
# ================================================================================================


@given(st.floats(0.01, 3.0), st.floats(0.01, 3.0), poses(), st.floats(-np.pi, np.pi), st.floats(1e-9, 5.0),
       st.floats(-np.pi, np.pi), st.floats(-np.pi, np.pi))
@REF
def test_disc_disc_closed_form(r1, r2, xa, ang, gap, ta, tb):
    c1 = np.array([0.3, -0.1])
    c2 = np.array([-0.2, 0.4])
    A = DiscIntersection(c1[None], [r1])
    B = DiscIntersection(c2[None], [r2])
    xa = np.array([xa[0], xa[1], ta])
    wa = xa[:2] + rotation(ta) @ c1
    u = np.array([math.cos(ang), math.sin(ang)])
    wb = wa + (r1 + r2 + gap) * u
    xb = np.r_[wb - rotation(tb) @ c2, tb]
    res = min_distance(A, xa, B, xb)
    # (the gap itself is represented to ~1e-16 x the coordinates only)
    scale = r1 + r2 + gap + float(np.abs(xa[:2]).max())
    assert res.distance == pytest.approx(gap, abs=1e-12 * scale)
    assert np.allclose(res.point_a, wa + r1 * u, atol=1e-12 * scale)
    assert np.allclose(res.point_b, wb - r2 * u, atol=1e-12 * scale)
    assert np.allclose(res.direction, u, atol=1e-9 * max(1.0, scale / gap))
    # stationarity: 2 (z_a - z_b) + lambda 2 (z_a - c) = 0  ->  lambda_a = d / r_a
    assert res.multipliers_a[0] == pytest.approx(res.distance / r1, rel=1e-9)
    assert res.multipliers_b[0] == pytest.approx(res.distance / r2, rel=1e-9)
    check_result(res, A, xa, B, xb)


@given(st.floats(0.2, 3.0), st.floats(0.2, 3.0), st.floats(-np.pi, np.pi), st.floats(1e-6, 3.0), st.floats(-2.0, 2.0))
@REF
def test_ellipse_vs_long_rectangle_closed_form(a, b, theta, d, shift):
    """An ellipse above the top edge y = -c of a 1000 m long rectangle: d = c - sqrt(a^2 s^2 + b^2 c^2)."""
    E = Ellipse(a, b)
    R = ConvexPolygon.rectangle(1000.0, 2.0)
    hE = math.sqrt(a**2 * math.sin(theta) ** 2 + b**2 * math.cos(theta) ** 2)
    xr = np.array([shift, -(hE + d) - 1.0, 0.0])  # top edge at y = -(hE + d)
    xe = np.array([0.0, 0.0, theta])
    for A, xa, B, xb in ((E, xe, R, xr), (R, xr, E, xe)):
        res = min_distance(A, xa, B, xb)
        assert res.distance == pytest.approx(d, abs=1e-12 * (a + b + d))
        ke = 0 if A is E else 1
        lam_e = (res.multipliers_a if ke == 0 else res.multipliers_b)[0]
        lam_r = res.multipliers_b if ke == 0 else res.multipliers_a
        assert lam_e == pytest.approx(d * hE, rel=1e-8)  # lambda_E = 2 d / |grad phi| and |grad phi| = 2 / h
        assert np.count_nonzero(lam_r) == 1 and np.sum(lam_r) == pytest.approx(2 * d, rel=1e-9)
        check_result(res, A, xa, B, xb)


@given(st.floats(0.1, 3.0), st.floats(0.1, 3.0), st.floats(0.1, 3.0), st.floats(0.1, 3.0),
       st.floats(-8.0, 8.0), st.floats(-8.0, 8.0))
@REF
def test_box_box_closed_form(w1, h1, w2, h2, dx, dy):
    A, B = ConvexPolygon.rectangle(w1, h1), ConvexPolygon.rectangle(w2, h2)
    gx = max(0.0, abs(dx) - (w1 + w2) / 2)
    gy = max(0.0, abs(dy) - (h1 + h2) / 2)
    res = min_distance(A, [0.0, 0.0, 0.0], B, [dx, dy, 0.0])
    assert res.distance == pytest.approx(math.hypot(gx, gy), abs=1e-12 * (abs(dx) + abs(dy) + 1))
    if gx == 0 and gy == 0:
        assert res.intersecting
        assert res.penetration == pytest.approx(min((w1 + w2) / 2 - abs(dx), (h1 + h2) / 2 - abs(dy)), abs=1e-12 * 10)
    check_result(res, A, np.zeros(3), B, np.array([dx, dy, 0.0]))


# ================================================================================================
# Hard cases
# ================================================================================================


@pytest.mark.parametrize("alpha", [0.0, 1e-12, 1e-8, 1e-5, 3e-2])
@pytest.mark.parametrize("gap", [1e-6, 0.3])
@pytest.mark.parametrize("shift", [0.0, 0.7])
def test_p6_flat_sides_facing(alpha, gap, shift):
    S = Superellipse(2.0, 1.0, 6)
    xa = np.array([0.0, 0.0, 0.0])
    xb = np.array([shift, 2.0 + gap, alpha])
    res = min_distance(S, xa, S, xb)
    r = compare_with_conic(res, S, xa, S, xb)
    if "newton" in r.status:  # witness points (ill-conditioned: z* ~ alpha^(1/5)) vs the polished reference
        assert np.allclose(res.point_a, r.point_a, atol=1e-6) and np.allclose(res.point_b, r.point_b, atol=1e-6)
    if alpha == 0.0 or alpha >= 1e-5:
        check_gradient(res, S, xa, S, xb)
    check_result(res, S, xa, S, xb)


def check_gradient(res, A, xa, B, xb, step: float = 1e-8):
    """grad_h_a / grad_h_b against central differences of h (these states are regular: z* unique,
    one constraint per shape, lambda > 0 -- only the curvature vanishes). Near-flat contacts make h''
    large (z* ~ alpha^(1/5) for p = 6), so the callers use this only where the step is far below the
    state's own small parameter."""
    f = h_of(A, B)
    x = np.concatenate([xa, xb])
    gfd = np.array([(f(x + step * e) - f(x - step * e)) / (2 * step) for e in np.eye(6)])
    g = np.concatenate([res.grad_h_a[0], res.grad_h_b[0]])
    assert np.max(np.abs(g - gfd)) <= 1e-5 * max(1.0, np.max(np.abs(gfd))), (g, gfd)


@pytest.mark.parametrize("offset", [0.0, 1e-9, 1e-6, 1e-3, 0.05])
@pytest.mark.parametrize("gap", [1e-6, 0.5])
@pytest.mark.parametrize("turn", [0.0, np.pi, 1e-4])
def test_p4_tips_facing(offset, gap, turn):
    """x-tips of two p=4 superellipses (zero curvature there: singular Hessian) facing each other."""
    S = Superellipse(1.5, 1.0, 4)
    xa = np.array([0.0, 0.0, 0.0])
    xb = np.array([3.0 + gap, offset, turn])
    res = min_distance(S, xa, S, xb)
    r = compare_with_conic(res, S, xa, S, xb)
    if "newton" in r.status:
        # tip on tip (turn = pi) is flat to 4th order on both sides: the tangential position of z* moves
        # by (eps * scale)^(1/3) ~ 6e-6 for a rounding-level change of the data (sin(pi) = 1.2e-16 tilts B),
        # so no solver pins it closer (with turn = 0 or 1e-4 the rotation is exact enough to compare).
        tol = 1e-6 if turn != np.pi else 10 * (2.2e-16 * 3.0) ** (1 / 3)
        assert np.allclose(res.point_a, r.point_a, atol=tol) and np.allclose(res.point_b, r.point_b, atol=tol)
    if offset == 0.0 or offset >= 1e-6:
        check_gradient(res, S, xa, S, xb)
    check_result(res, S, xa, S, xb)


def _lens(width: float = 0.6, half_height: float = 1.0) -> DiscIntersection:
    """Lens with corners at (0, +-half_height) ... rotated so the corners are on the x axis."""
    # two discs centred at (0, +-s) with radius r: corners at (+-sqrt(r^2 - s^2), 0)
    r = (width**2 + half_height**2) / (2 * width)
    s = r - width
    return DiscIntersection(np.array([[0.0, s], [0.0, -s]]), np.array([r, r]))


@pytest.mark.parametrize("gap", [1e-7, 1e-3, 0.4])
@pytest.mark.parametrize("tilt", [0.0, 0.2, -0.45])
def test_disc_corner_facing_polygon_edge(gap, tilt):
    """The lens' corner (1, 0) has a normal cone of half-angle atan(s / 1) = 0.49 rad: for |tilt| below
    it the corner is the unique nearest point to a facing edge and both discs carry a multiplier."""
    D = _lens()
    P = ConvexPolygon.rectangle(1.0, 4.0)
    xa = np.array([0.0, 0.0, tilt])
    corner = rotation(tilt) @ D.corners[np.argmax(D.corners[:, 0])]
    xb = np.array([corner[0] + gap + 0.5, corner[1] + 0.3, 0.0])
    res = min_distance(D, xa, P, xb)
    assert res.distance == pytest.approx(gap, abs=1e-12)
    assert np.allclose(res.point_a, corner, atol=1e-12)
    assert np.count_nonzero(res.multipliers_a) == 2
    assert np.count_nonzero(res.multipliers_b) == 1 and np.sum(res.multipliers_b) == pytest.approx(2 * gap, rel=1e-9)
    check_result(res, D, xa, P, xb)
    compare_with_conic(res, D, xa, P, xb)


@pytest.mark.parametrize("gap", [1e-7, 1e-3, 0.4])
@pytest.mark.parametrize("tilt", [0.0, 0.3, -0.4])
def test_disc_corner_facing_corner(gap, tilt):
    D = _lens()
    cx = float(np.max(D.corners[:, 0]))
    xa = np.array([0.0, 0.0, tilt])
    xb = np.array([2 * cx + gap, 0.0, -tilt])
    res = min_distance(D, xa, D, xb)
    check_result(res, D, xa, D, xb)
    compare_with_conic(res, D, xa, D, xb)


@pytest.mark.parametrize("gap", [1e-7, 1e-9, 1e-10, 1e-11, 1e-12, 3e-13])
@pytest.mark.parametrize(
    "A, B, xb0, u",
    [
        pytest.param(DiscIntersection([[0.0, 0.0]], [1.0]), DiscIntersection([[0.0, 0.0]], [0.5]), [1.5, 0.0, 0.3], [1.0, 0.0], id="disc-disc"),
        pytest.param(Ellipse(2.0, 1.0), ConvexPolygon.rectangle(2.0, 2.0), [0.3, 2.0, 0.0], [0.0, 1.0], id="ellipse-edge"),
        pytest.param(Superellipse(1.5, 1.0, 4), Ellipse(1.0, 1.0), [0.0, 2.0, 0.0], [0.0, 1.0], id="p4 tip-circle"),
        pytest.param(_lens_corner := DiscIntersection([[0.0, 0.5333333333333333], [0.0, -0.5333333333333333]], [1.1333333333333333, 1.1333333333333333]),
                     ConvexPolygon.rectangle(1.0, 4.0), [1.5, 0.2, 0.0], [1.0, 0.0], id="lens corner-edge"),
    ],
)
def test_tiny_gaps(A, B, xb0, u, gap):
    """Nearly touching (the intersection test and the separated branch meet here): the distance is
    the gap to 1e-10 of the size whichever branch answers."""
    xb = np.asarray(xb0, dtype=float) + np.r_[gap * np.asarray(u), 0.0]
    res = min_distance(A, np.zeros(3), B, xb)
    exact = ref.separation(A, np.zeros(3), B, xb, np.asarray(u, dtype=float))
    assert exact == pytest.approx(gap, abs=1e-15 * 4)
    # a gap below ~1e-11 x the size may be classed as touching (h = 0): an error far below 1e-8
    assert res.distance == pytest.approx(max(exact, 0.0), abs=1e-10 * length_scale(A, B))
    assert res.intersecting == (res.distance == 0.0)
    check_result(res, A, np.zeros(3), B, xb)


@pytest.mark.parametrize(
    "A, B, xb",
    [
        pytest.param(DiscIntersection([[0.0, 0.0]], [1.0]), DiscIntersection([[0.0, 0.0]], [1.0]), [2.0, 0.0, 0.0], id="disc-disc"),
        pytest.param(Ellipse(2.0, 1.0), ConvexPolygon.rectangle(2.0, 2.0), [3.0, 0.0, 0.0], id="ellipse tip on edge"),
        pytest.param(Ellipse(2.0, 1.0), ConvexPolygon.rectangle(2.0, 2.0), [0.5, 2.0, 0.0], id="ellipse side on edge"),
        pytest.param(Superellipse(1.5, 1.0, 4), Superellipse(1.5, 1.0, 4), [3.0, 0.0, 0.0], id="p4 tips"),
        pytest.param(Superellipse(2.0, 1.0, 6), Superellipse(2.0, 1.0, 6), [0.0, 2.0, 0.0], id="p6 flats"),
        pytest.param(Ellipse(1.0, 1.0), ConvexPolygon([[0.0, 0.0], [1.0, -1.0], [1.0, 1.0]]), [1.0, 0.0, 0.0], id="vertex on circle"),
    ],
)
def test_touching(A, B, xb):
    xb = np.asarray(xb, dtype=float)
    res = min_distance(A, np.zeros(3), B, xb)
    assert res.distance <= 1e-12
    assert res.penetration <= 1e-12
    assert np.isfinite(res.penetration)
    check_result(res, A, np.zeros(3), B, xb)


@given(strictly_convex_shapes(), st.one_of(strictly_convex_shapes(), convex_polygons()), poses(),
       st.floats(0.0, 0.3), st.floats(-np.pi, np.pi))
@REF
def test_deep_overlap(A, B, xa, off, turn):
    """B's centre near A's: intersecting, h = 0, multipliers zero, finite positive penetration (B's body
    origin inside B: the polygon strategy can put it outside, with one angular gap above pi)."""
    assume(B.contains(np.zeros(3), np.zeros(2), tol=-1e-9))
    xb = xa + np.array([off, -off / 2, turn])
    res = min_distance(A, xa, B, xb)
    assert res.intersecting and res.h == 0.0 and res.distance == 0.0
    assert np.isfinite(res.penetration) and res.penetration > 0
    check_result(res, A, xa, B, xb)
    # the common point is in both shapes
    assert np.max(ref.phi(A, xa, res.point_a)) <= 1e-9 * max(1.0, length_scale(A, B) ** 2)
    assert np.max(ref.phi(B, xb, res.point_b)) <= 1e-9 * max(1.0, length_scale(A, B) ** 2)


@given(strictly_convex_shapes(), st.one_of(strictly_convex_shapes(), convex_polygons()), _pair_poses(1.5))
@settings(max_examples=30, deadline=None)
def test_overlap_penetration_is_the_minimum_translation_distance(A, B, xs):
    """The docstring's definition: min_u (h_A(u) + h_B(-u)), against a dense independent search."""
    xa, xb = xs
    res = min_distance(A, xa, B, xb)
    assume(res.intersecting)
    exact = ref.penetration(A, xa, B, xb)
    # our value is attained: the overlap width along the returned direction, with independent supports
    u = res.direction
    width = float(u @ ref.support(A, xa, u) - u @ ref.support(B, xb, -u))
    assert res.penetration == pytest.approx(width, rel=1e-12, abs=1e-12)
    # and it is the minimum: the dense independent search finds no direction with less overlap (its
    # bounded scalar polish can stop short at a polygon kink, so it may come out slightly higher)
    assert res.penetration <= exact * (1 + 1e-12) + 1e-12
    assert res.penetration == pytest.approx(exact, rel=1e-5, abs=1e-12)


@pytest.mark.parametrize(
    "A, B",
    [
        pytest.param(Ellipse(1.0, 1e-3), Ellipse(1.0, 1e-3), id="needle ellipses"),
        pytest.param(Superellipse(1.0, 1e-3, 4), Ellipse(2.0, 0.5), id="needle p4 vs ellipse"),
        pytest.param(Superellipse(2.0, 5e-3, 6), ConvexPolygon.rectangle(3.0, 1e-3), id="needle p6 vs sliver box"),
        pytest.param(_lens(0.002, 1.0), _lens(0.002, 1.0), id="sliver lenses"),
        pytest.param(_lens(0.002, 1.0), ConvexPolygon([[0, 0], [2.0, 0.001], [0, 0.002]]), id="sliver lens vs sliver triangle"),
    ],
)
@pytest.mark.parametrize("seed", range(6))
def test_thin_slivers(A, B, seed):
    rng = np.random.default_rng(seed)
    xa = np.array([0.0, 0.0, rng.uniform(-np.pi, np.pi)])
    xb = np.r_[rng.uniform(-1.5, 1.5, 2), rng.uniform(-np.pi, np.pi)]
    res = min_distance(A, xa, B, xb)
    check_result(res, A, xa, B, xb)
    compare_with_conic(res, A, xa, B, xb)


# ================================================================================================
# Gradient of h (envelope theorem) against central finite differences
# ================================================================================================


@given(strictly_convex_shapes(), st.one_of(strictly_convex_shapes(), convex_polygons()), _pair_poses(), st.booleans())
@settings(max_examples=80, deadline=None)
def test_gradient_matches_central_differences(S, T, xs, swap):
    A, B = (T, S) if swap else (S, T)
    xa, xb = xs
    res = min_distance(A, xa, B, xb)
    assume(not res.intersecting and res.distance > 1e-3)
    f = h_of(A, B)
    x = np.concatenate([xa, xb])
    step = np.array([1e-6, 1e-6, 1e-6, 1e-6, 1e-6, 1e-6])
    g = np.concatenate([res.grad_h_a[0], res.grad_h_b[0]])
    cols, kink = [], False
    for m in range(6):
        e = np.zeros(6)
        e[m] = step[m]
        fp, f0, fm = f(x + e), res.h, f(x - e)
        fwd, bwd = (fp - f0) / step[m], (f0 - fm) / step[m]
        # a kink inside the stencil (a polygon edge switching, lambda_k crossing zero): not regular
        if abs(fwd - bwd) > 1e-3 * max(1.0, abs(fwd)):
            kink = True
        cols.append((fp - fm) / (2 * step[m]))
    assume(not kink)
    gfd = np.array(cols)
    assert np.max(np.abs(g - gfd)) <= 1e-5 * max(1.0, np.max(np.abs(gfd))), (g, gfd)


# ================================================================================================
# API: warm start, batch = single, bad input
# ================================================================================================


@given(strictly_convex_shapes(), st.one_of(strictly_convex_shapes(), convex_polygons()), _pair_poses(),
       st.floats(-np.pi, np.pi))
@REF
def test_warm_start_same_answer(A, B, xs, ang):
    xa, xb = xs
    r0 = min_distance(A, xa, B, xb)
    L = length_scale(A, B)
    for w in (r0, r0.direction, -r0.direction, np.array([math.cos(ang), math.sin(ang)]), np.zeros(2)):
        r1 = min_distance(A, xa, B, xb, warm_start=w)
        assert r1.intersecting == r0.intersecting
        assert r1.distance == pytest.approx(r0.distance, abs=1e-12 * L)
        assert np.allclose(r1.point_a, r0.point_a, atol=1e-9 * L)
        assert np.allclose(r1.multipliers_a, r0.multipliers_a, rtol=1e-7, atol=1e-12)
        assert np.allclose(r1.multipliers_b, r0.multipliers_b, rtol=1e-7, atol=1e-12)


@given(st.lists(st.one_of(strictly_convex_shapes(), convex_polygons()), min_size=3, max_size=6), st.data())
@settings(max_examples=25, deadline=None)
def test_batch_equals_single_pairs(shapes, data):
    n = len(shapes)
    X = np.array([data.draw(poses(3.0)) for _ in range(n)])
    pairs = np.array([(i, j) for i in range(n) for j in range(i + 1, n)], dtype=np.int64)
    batch = DistanceBatch(shapes)
    out = batch.compute(X, pairs, copy=True)
    assert out.distance.shape == (len(pairs),) and out.point_a.shape == (len(pairs), 2)
    for q, (i, j) in enumerate(pairs):
        s = min_distance(shapes[i], X[i], shapes[j], X[j])
        r = out.result(q)
        for name in ("distance", "h", "penetration", "intersecting"):
            assert getattr(r, name) == getattr(s, name), name
        for name in ("point_a", "point_b", "direction", "multipliers_a", "multipliers_b", "witness_pairs",
                     "constraints_a", "constraints_b", "grad_h_a", "grad_h_b"):
            assert np.array_equal(getattr(r, name), getattr(s, name)), name
        assert out.distance[q] == s.distance
        assert np.array_equal(out.multipliers_a[q, : len(s.multipliers_a)], s.multipliers_a)
    # a second call with other poses must not change a copied result, and gives the same as fresh
    out2 = batch.compute(X + 0.1, pairs)
    assert np.array_equal(out.distance, DistanceBatch(shapes).compute(X, pairs).distance)
    assert out2.distance.shape == out.distance.shape


def test_bad_input_names_the_argument():
    E, P = Ellipse(1.0, 0.5), ConvexPolygon.rectangle(1.0, 1.0)
    ok = np.zeros(3)
    cases = [
        (lambda: min_distance(E, [0.0, np.nan, 0.0], P, [2.0, 0.0, 0.0]), "pose_a"),
        (lambda: min_distance(E, ok, P, [2.0, 0.0, np.inf]), "pose_b"),
        (lambda: min_distance(E, [0.0, 0.0], P, [2.0, 0.0, 0.0]), "pose_a"),
        (lambda: min_distance(E, ok, P, np.zeros((1, 3))), "pose_b"),
        (lambda: min_distance(E, ok, P, "abc"), "pose_b"),
        (lambda: min_distance("disc", ok, P, [2.0, 0.0, 0.0]), "shape_a"),
        (lambda: min_distance(E, ok, np.zeros((4, 2)), [2.0, 0.0, 0.0]), "shape_b"),
        (lambda: min_distance(E, ok, P, [2.0, 0.0, 0.0], warm_start=np.zeros(3)), "warm_start"),
        (lambda: DistanceBatch([]), "shapes"),
        (lambda: DistanceBatch([E, None]), "shapes"),
        (lambda: DistanceBatch([E, P]).compute(np.zeros((3, 3)), [[0, 1]]), "poses"),
        (lambda: DistanceBatch([E, P]).compute(np.array([[0, 0, 0], [np.nan, 0, 0]]), [[0, 1]]), "poses"),
        (lambda: DistanceBatch([E, P]).compute(np.zeros((2, 3)), [[0, 2]]), "pairs"),
        (lambda: DistanceBatch([E, P]).compute(np.zeros((2, 3)), [[0, -1]]), "pairs"),
        (lambda: DistanceBatch([E, P]).compute(np.zeros((2, 3)), [[0.0, 1.0]]), "pairs"),
        (lambda: DistanceBatch([E, P]).compute(np.zeros((2, 3)), [0, 1]), "pairs"),
        (lambda: DistanceBatch([E, P]).compute(np.zeros((2, 3)), [[1, 1]]), "pairs"),
        (lambda: DistanceBatch([E, P]).compute(np.zeros((2, 3)), [[0, 1]], warm_start=np.zeros((2, 2))), "warm_start"),
    ]
    for call, name in cases:
        with pytest.raises(ValueError, match=rf"(?<![A-Za-z_]){name}"):
            call()


@pytest.mark.parametrize("lookahead", [np.nan, np.inf, -1.0])
def test_lookahead_validated(lookahead):
    P, Q = ConvexPolygon.rectangle(1.0, 1.0), ConvexPolygon.regular(5, 0.7)
    with pytest.raises(ValueError, match="lookahead"):
        DistanceBatch([P, Q]).compute(np.array([[0.0, 0, 0], [2.0, 0, 0]]), [[0, 1]], lookahead=lookahead)


@pytest.mark.parametrize("L", [2.0, 20.0])
@pytest.mark.parametrize("delta", [0.0, 5e-9, -5e-9, 1e-7])
@pytest.mark.parametrize("swap", [False, True])
def test_vertex_optimum_next_to_an_edge_normal(L, delta, swap):
    """A disc whose nearest point of a square is its corner, seen from within delta rad of an edge's
    normal: the edge-kink shortcut must not take the corner's direction for the edge's (that put the
    witness L * delta outside the square); the witness is the corner, exactly."""
    sq = ConvexPolygon(np.array([[-1.0, -1], [1, -1], [1, 1], [-1, 1]]))
    disc = Ellipse(0.5, 0.5)
    cen = np.array([1.0, 1.0]) + L * np.array([np.cos(delta), np.sin(delta)])
    xs, xd = np.zeros(3), np.array([cen[0], cen[1], 0.0])
    A, xa, B, xb = (disc, xd, sq, xs) if swap else (sq, xs, disc, xd)
    res = min_distance(A, xa, B, xb)
    check_result(res, A, xa, B, xb)
    corner = res.point_b if swap else res.point_a
    if delta >= 0:  # the corner is the nearest point of the square
        np.testing.assert_allclose(corner, [1.0, 1.0], atol=1e-12 * L)
    expect = L - 0.5 if delta >= 0 else L * np.cos(delta) - 0.5  # the corner, or the edge x = 1
    np.testing.assert_allclose(res.distance, expect, rtol=1e-12)


def test_touching_to_roundoff_does_not_divide_by_zero():
    """Found by review: a pair whose separation is ~1e-16 (the witness points coincide after rounding)
    raised ZeroDivisionError when the direction was normalised."""
    P, S = ConvexPolygon.regular(12, 1.5), Superellipse(2.0, 1.0, 6)
    xa = np.array([0.0, 0.0, -0.7829593859686614])
    xb = np.array([-3.0857040497514263, 1.6531374693508243, 0.006166340936847536])
    res = min_distance(P, xa, S, xb)
    assert np.isfinite(res.distance) and res.distance <= 1e-12
    assert np.all(np.isfinite(res.direction)) and abs(np.linalg.norm(res.direction) - 1) < 1e-12
    out = DistanceBatch([P, S]).compute(np.array([xa, xb]), [[0, 1]], lookahead=0.5)
    assert np.all(np.isfinite(out.raw))


# ================================================================================================
# Almost-active pieces of mixed pairs (the shield's lookahead rows)
# ================================================================================================


def _point_distance(S, xs, w) -> float:
    """Distance from the point w to the strictly convex S: the largest separation over directions
    u (from w towards S) of ``u . support(S, -u) - u . w`` -- smooth in u, so a grid and a bounded
    refinement find it to roundoff (re-derived support function)."""
    from scipy.optimize import minimize_scalar

    def f(t):
        u = np.array([math.cos(t), math.sin(t)])
        return float(u @ ref.support(S, xs, -u) - u @ w)

    ts = np.linspace(-np.pi, np.pi, 180, endpoint=False)
    t0 = float(ts[int(np.argmax([f(t) for t in ts]))])
    win = 2 * np.pi / 180
    r = minimize_scalar(lambda t: -f(t), bounds=(t0 - win, t0 + win), method="bounded",
                        options={"xatol": 1e-13, "maxiter": 500})
    return max(-float(r.fun), f(t0))


def _edge_distance(S, xs, w0, w1) -> float:
    """Distance between the segment [w0, w1] and S (apart): either the nearest point of the segment is
    inside it -- then S's support point towards the segment's line, on one of its two sides, projects
    inside the segment and the distance is the gap to the line -- or it is an end point."""
    t = (w1 - w0) / np.linalg.norm(w1 - w0)
    for nu in (np.array([t[1], -t[0]]), np.array([-t[1], t[0]])):
        s = ref.support(S, xs, -nu)
        gap = float(nu @ (s - w0))
        par = float((s - w0) @ (w1 - w0) / ((w1 - w0) @ (w1 - w0)))
        if gap > 0 and 0.0 <= par <= 1.0:
            return gap
    return min(_point_distance(S, xs, w0), _point_distance(S, xs, w1))


# found by a local hypothesis run: edge 6's distance switches between the edge's interior and its end point
# within 1e-4 (x L) of the pose, so the larger steps' difference quotient is off by 1.3e-4 (ours agrees with
# the 1e-5 step's to 1e-11)
_KINK = (DiscIntersection(np.array([[-0.3939231, -0.06945927], [0.25711504, -0.30641778], [0.54723223, 1.50350819]]),
                          np.array([1.4, 1.1, 2.5])),
         ConvexPolygon(np.array([[-1.15153198e-01, -5.98243975e-01], [4.72533835e-02, -5.57099814e-01],
                                 [2.04004587e-01, -3.22431892e-01], [2.56295661e-01, 3.35905122e-05],
                                 [1.10749785e-01, 4.95652819e-01], [-9.19585742e-02, 6.01225476e-01],
                                 [-3.86755981e-01, 2.43635291e-01], [-4.15476253e-01, 9.16304855e-03]])),
         (np.array([-2.70160116, 0.1333528, -3.08663394]), np.array([1.88975239e-03, 0.0, 3.05680201e+00])),
         False, 1.5)


@given(strictly_convex_shapes(), convex_polygons(), _pair_poses(), st.booleans(), st.sampled_from([0.2, 0.5, 1.5]))
@example(*_KINK)
@settings(max_examples=40, deadline=None)
def test_mixed_pieces_are_the_edges_within_the_lookahead(S, P, xs, swap, la):
    """The pieces of a polygon / strictly convex pair are exactly the polygon's edges whose distance to
    the convex shape is within distance + lookahead (the cheap bounds that skip edges must not drop
    one), with the values and pose gradients of those edge distances (central differences)."""
    xa, xb = xs
    A, B = (P, S) if swap else (S, P)
    res = DistanceBatch([A, B]).compute(np.array([xa, xb]), [[0, 1]], lookahead=la)
    assume(not res.intersecting[0])
    d = float(res.distance[0])
    xp, xc = (xa, xb) if swap else (xb, xa)
    n = len(P.vertices)

    def edge(e, xp_, xc_):
        W = ref.world_vertices(P, xp_)
        return _edge_distance(S, xc_, W[e], W[(e + 1) % n])

    brute = [edge(e, xp, xc) for e in range(n)]
    L = max(ref.length_scale(P), ref.length_scale(S))
    assume(all(abs(b - (d + la)) > 1e-6 * L for b in brute))  # no edge on the cut-off
    inside = sorted((b, e) for e, b in enumerate(brute) if b <= d + la)
    k = int(res.n_pieces[0])
    assert k == min(len(inside), 16)
    got = res.pieces[0, :k]
    np.testing.assert_allclose(np.sqrt(got[:, 0]), [v for v, _ in inside[:k]], atol=1e-7 * L)
    # gradients of each piece (matched to its edge by value) against central differences, Richardson-
    # extrapolated from steps 2e-4 and 1e-4 (x L): the reference's values carry ~1e-10 of noise next to
    # flat superellipse sides (too much for a much smaller step), and a piece can switch between its
    # edge's interior and an end point within a much larger one
    def central(e, c, step):
        dx = np.zeros(3)
        dx[c % 3] = step if c % 3 < 2 else step / L
        xa_p, xb_p, xa_m, xb_m = xa.copy(), xb.copy(), xa.copy(), xb.copy()
        if c < 3:
            xa_p, xa_m = xa + dx, xa - dx
        else:
            xb_p, xb_m = xb + dx, xb - dx
        pp, cp_ = (xa_p, xb_p) if swap else (xb_p, xa_p)
        pm, cm = (xa_m, xb_m) if swap else (xb_m, xa_m)
        return (edge(e, pp, cp_) ** 2 - edge(e, pm, cm) ** 2) / (2 * dx[c % 3])

    for row in got:
        e = min(inside[:k], key=lambda t: abs(t[0] - math.sqrt(row[0])))[1]
        scale = 2 * max(d, 1e-3 * L) * max(1.0, L)
        # the extrapolated difference at steps 2e-4 / 1e-4, or -- where the edge's distance switches
        # between the edge's interior and an end point within those steps -- at 2e-5 / 1e-5 (x L)
        for c in range(6):
            fds = [(4 * central(e, c, h * L) - central(e, c, 2 * h * L)) / 3 for h in (1e-4, 1e-5)]
            err = min(abs(row[1 + c] - fd) for fd in fds)
            assert err <= 1e-5 * scale, (e, c, row[1 + c], fds)


@settings(max_examples=60, deadline=None)
@given(a=st.floats(0.05, 20.0), b=st.floats(0.05, 20.0), p=st.sampled_from([2, 4, 6]),
       psi=st.floats(-math.pi, math.pi), length=st.floats(1e-3, 1e3))
def test_support_radius_of_curvature_vs_central_differences(a, b, p, psi, length):
    """The kernel's radius of curvature at the support point (Newton's step size in the 1-D solve; the
    ellipse's is a closed form) is |d sigma / d psi| of the support point sigma(psi) for the unit direction
    at angle psi (central differences), whatever the length of the direction passed."""
    from convex_nav import _kernels as K

    S = Ellipse(a, b) if p == 2 else Superellipse(a, b, p)
    kind, cnt, row = S.kernel_data
    ux, uy = math.cos(psi), math.sin(psi)
    # away from the zero-curvature tips of p >= 4 (the support point moves like |dpsi|^(1/(p-1)) there)
    assume(p == 2 or min(abs(ux), abs(uy)) > 0.05)
    vx, vy, _, rho = K.support_body(kind, cnt, row, length * ux, length * uy)
    np.testing.assert_allclose([vx, vy], S.support_body(np.array([ux, uy])), rtol=1e-12, atol=1e-12 * max(a, b))
    step = 1e-5
    qx, qy, _, _ = K.support_body(kind, cnt, row, math.cos(psi + step), math.sin(psi + step))
    rx, ry, _, _ = K.support_body(kind, cnt, row, math.cos(psi - step), math.sin(psi - step))
    fd = math.hypot(qx - rx, qy - ry) / (2 * step)
    assert rho == pytest.approx(fd, rel=1e-5, abs=1e-9 * max(a, b))
    if p == 2:  # the closed form against the parametric one: (a^2 sin^2 t + b^2 cos^2 t)^(3/2) / (a b)
        t = math.atan2(vy / b, vx / a)
        assert rho == pytest.approx((a * a * math.sin(t) ** 2 + b * b * math.cos(t) ** 2) ** 1.5 / (a * b), rel=1e-12)


@njit(cache=True)
def _separation(kinds, counts, rows, X, pairs, warm, sep):  # type: ignore[no-untyped-def]
    """The env's call of ``batch_separation`` (a kernel without a Python wrapper)."""
    K.batch_separation(kinds, counts, rows, X, pairs, warm, 0.0, sep)


@given(st.lists(any_shapes(), min_size=2, max_size=6), st.data())
@settings(max_examples=60, deadline=None)
def test_reduced_batch_entries_are_batch_distance(shapes, data):
    """``batch_rows`` (the shields') and ``batch_separation`` (the environment's) reuse one scratch row per pair
    instead of batch_distance's per-pair arrays: the same numbers, bit for bit, over random shapes, poses and
    warm starts (zero, random, and non-finite: ignored)."""
    n = len(shapes)
    b = DistanceBatch(shapes)
    X = np.array([data.draw(poses(4.0)) for _ in range(n)])
    pairs = np.array([(i, j) for i in range(n) for j in range(i + 1, n)], np.int64)
    P = pairs.shape[0]
    warm = np.array(data.draw(st.lists(st.sampled_from([(0.0, 0.0), (1.0, 0.0), (-0.6, 0.8), (np.nan, 0.0)]),
                                       min_size=P, max_size=P)), float).reshape(P, 2)
    out, la, lb, ca, cb = (np.empty((P, K.NOUT)), np.empty((P, K.MAX_R)), np.empty((P, K.MAX_R)),
                           np.empty((P, K.MAX_R)), np.empty((P, K.MAX_R)))
    K.batch_distance(b.kinds, b.counts, b.rows, X, pairs, warm, 0.0, out, la, lb, ca, cb)
    rows = np.full((P, K.NOUT), -7.0)
    K.batch_rows(b.kinds, b.counts, b.rows, X, pairs, warm, 0.0, rows)
    sep = np.full((P, 4), -7.0)
    _separation(b.kinds, b.counts, b.rows, X, pairs, np.vstack([warm, np.ones((3, 2))]), sep)
    assert np.array_equal(rows, out, equal_nan=True)
    assert np.array_equal(sep, out[:, [K.O_DIST, K.O_INT, K.O_U, K.O_U + 1]], equal_nan=True)
    assert np.all(np.isfinite(sep[:, :2]))
