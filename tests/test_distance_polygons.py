"""Polygon-polygon minimum distance (QP (25), dual (26)-(27), KKT (28)) against independent references.

References: shapely's exact polygon distance, the dual program solved by Clarabel, the dual function
(27) evaluated at our multipliers, OSQP on QP (25), and the exact minimum translation distance from the
Minkowski difference (``benchmarks/_reference.py``; every world quantity re-derived from the vertices).
"""

from __future__ import annotations

import math

import numpy as np
import pytest
from conftest import check_result, convex_polygons, h_of, length_scale, poses
from hypothesis import assume, given, settings
from hypothesis import strategies as st

from benchmarks import _reference as ref
from convex_nav.distance import DistanceBatch, min_distance
from convex_nav.geometry import ConvexPolygon, rotation

SETTINGS = settings(max_examples=150, deadline=None)
FEW = settings(max_examples=40, deadline=None)


def _pair_poses(spread: float = 3.0):
    return st.tuples(poses(spread), poses(spread))


# ================================================================================================
# Random pairs
# ================================================================================================


@given(convex_polygons(), convex_polygons(), _pair_poses())
@SETTINGS
def test_distance_matches_shapely(A, B, xs):
    xa, xb = xs
    res = min_distance(A, xa, B, xb)
    assert abs(res.distance - ref.shapely_distance(A, xa, B, xb)) <= 1e-9
    check_result(res, A, xa, B, xb)


@given(convex_polygons(), convex_polygons(), _pair_poses(), st.sampled_from([1e-3, 1e3]))
@FEW
def test_distance_matches_shapely_at_scale(A, B, xs, scale):
    A = ConvexPolygon(A.vertices * scale)
    B = ConvexPolygon(B.vertices * scale)
    xa, xb = xs
    xa, xb = xa * [scale, scale, 1], xb * [scale, scale, 1]
    res = min_distance(A, xa, B, xb)
    assert abs(res.distance - ref.shapely_distance(A, xa, B, xb)) <= 1e-9 * scale
    check_result(res, A, xa, B, xb)
    if res.intersecting:
        assert res.penetration == pytest.approx(ref.polygon_penetration(A, xa, B, xb), rel=1e-9, abs=1e-12 * scale)


@given(convex_polygons(max_aspect=1000.0), convex_polygons(max_aspect=1000.0), _pair_poses(2.0))
@FEW
def test_thin_slivers(A, B, xs):
    xa, xb = xs
    res = min_distance(A, xa, B, xb)
    assert abs(res.distance - ref.shapely_distance(A, xa, B, xb)) <= 1e-9
    check_result(res, A, xa, B, xb)


@given(convex_polygons(), convex_polygons(), _pair_poses())
@SETTINGS
def test_multipliers_solve_the_dual(A, B, xs):
    """lambda* is dual feasible for (26) and Lambda(lambda*) = h: it is the (unique) dual optimum."""
    xa, xb = xs
    res = min_distance(A, xa, B, xb)
    Aa, ba = ref.world_halfspaces(A, xa)
    Ab, bb = ref.world_halfspaces(B, xb)
    la, lb = res.multipliers_a, res.multipliers_b
    L = length_scale(A, B)
    assert np.all(la >= 0) and np.all(lb >= 0)
    assert np.max(np.abs(la @ Aa + lb @ Ab)) <= 1e-9 * L
    assert abs(ref.dual_value(Aa, ba, Ab, bb, la, lb) - res.h) <= 1e-9 * L * L


@given(convex_polygons(), convex_polygons(), _pair_poses())
@settings(max_examples=60, deadline=None)
def test_multipliers_match_independent_dual_solve(A, B, xs):
    xa, xb = xs
    res = min_distance(A, xa, B, xb)
    val, la, lb = ref.polygon_dual(A, xa, B, xb)
    L = length_scale(A, B)
    assert val == pytest.approx(res.h, abs=1e-8 * L * L)
    if res.intersecting:
        # touching / overlapping: the dual optimum (value 0) need not be unique (Lem. 9 asks for
        # separated sets; a vertex-on-vertex contact has a ray of them), so the solver's multipliers
        # cannot be compared; ours (zero) must be dual optimal
        Aa, ba = ref.world_halfspaces(A, xa)
        Ab, bb = ref.world_halfspaces(B, xb)
        assert np.all(res.multipliers_a == 0.0) and np.all(res.multipliers_b == 0.0)
        assert ref.dual_value(Aa, ba, Ab, bb, res.multipliers_a, res.multipliers_b) == pytest.approx(val, abs=1e-8 * L * L)
        return
    lam_scale = max(1.0, np.max(la, initial=0.0), np.max(lb, initial=0.0))
    assert np.max(np.abs(res.multipliers_a - la)) <= 1e-6 * lam_scale
    assert np.max(np.abs(res.multipliers_b - lb)) <= 1e-6 * lam_scale


@given(convex_polygons(), convex_polygons(), _pair_poses())
@settings(max_examples=60, deadline=None)
def test_matches_osqp_qp(A, B, xs):
    xa, xb = xs
    res = min_distance(A, xa, B, xb)
    if ref.shapely_distance(A, xa, B, xb) == 0.0:
        # overlapping: QP (25) has a whole set of minimisers at value 0 and OSQP may not certify it at
        # eps = 1e-10 within its iteration cap; shapely is the oracle for these
        assert res.intersecting and res.distance == 0.0
        return
    r = ref.osqp_polygon(A, xa, B, xb)
    assert r.status == "solved"
    assert abs(res.distance - r.distance) <= 1e-8


@given(convex_polygons(), convex_polygons(), _pair_poses(1.0))
@SETTINGS
def test_overlap_penetration_is_the_minimum_translation_distance(A, B, xs):
    xa, xb = xs
    res = min_distance(A, xa, B, xb)
    exact = ref.polygon_penetration(A, xa, B, xb)
    if res.intersecting:
        assert res.h == 0.0 and res.distance == 0.0
        assert res.penetration == pytest.approx(exact, abs=1e-9)
        # and translating B by the penetration depth along -direction... along direction separates them
        L = length_scale(A, B)
        push = xb + np.r_[res.direction * (res.penetration + 1e-6 * L), 0.0]
        assert ref.shapely_distance(A, xa, B, push) > 0
        pull = xb + np.r_[res.direction * (res.penetration - 1e-6 * L), 0.0]
        assert ref.shapely_distance(A, xa, B, pull) == 0
    else:
        assert exact == 0.0 and res.penetration == 0.0


# ================================================================================================
# Gradients of h (envelope theorem) against finite differences
# ================================================================================================


def _fd_grad(f, x, h):
    g = np.zeros(6)
    for m in range(6):
        e = np.zeros(6)
        e[m] = h[m]
        g[m] = (f(x + e) - f(x - e)) / (2 * h[m])
    return g


@given(convex_polygons(), convex_polygons(), _pair_poses())
@settings(max_examples=80, deadline=None)
def test_gradient_matches_finite_differences_at_regular_states(A, B, xs):
    xa, xb = xs
    res = min_distance(A, xa, B, xb)
    assume(not res.intersecting and res.unique and res.distance > 1e-3)
    # a regular state: the active rows do not change within the FD stencil
    f = h_of(A, B)
    x = np.concatenate([xa, xb])
    step = np.array([1e-6, 1e-6, 1e-7, 1e-6, 1e-6, 1e-7])
    act = [(tuple(r.active("a", 1e-9)), tuple(r.active("b", 1e-9)))
           for r in (min_distance(A, (x + s * e)[:3], B, (x + s * e)[3:])
                     for e in np.eye(6) * step * 2 for s in (-1, 1))]
    assume(all(a == act[0] for a in act))
    g = np.concatenate([res.grad_h_a[0], res.grad_h_b[0]])
    gfd = _fd_grad(f, x, step)
    assert np.max(np.abs(g - gfd)) <= 1e-5 * max(1.0, np.max(np.abs(gfd)))


# ================================================================================================
# Hard cases
# ================================================================================================


def _facing_edges_case(P: ConvexPolygon, xa, k: int, tau: float, delta: float):
    """B = P turned by pi: edge k of A faces the copy of edge k in B, parallel, at distance delta.

    A - B = p_a - p_b + 2 R P, so with p_b = p_a + R (2 q + delta n_k), q = the point at tau on edge k,
    the nearest point of A - B to the origin is interior to an edge: Z* is a segment.
    """
    v, n = P.vertices, P.normals[k]
    q = v[k] + tau * (v[(k + 1) % len(v)] - v[k])
    R = rotation(xa[2])
    pb = xa[:2] + R @ (2 * q + delta * n)
    xb = np.array([pb[0], pb[1], xa[2] + np.pi])
    return xb


def _expected_segment(A, xa, B, xb, ka, u):
    """The set Z*: A's edge ka against B's facing edge, by interval overlap along the tangent."""
    Va, Vb = ref.world_vertices(A, xa), ref.world_vertices(B, xb)
    t = np.array([-u[1], u[0]])
    ea = Va[[ka, (ka + 1) % len(Va)]]
    # B's facing edge: the two vertices minimising u.z
    ib = np.argsort(Vb @ u)[:2]
    eb = Vb[ib]
    lo = max(np.min(ea @ t), np.min(eb @ t))
    hi = min(np.max(ea @ t), np.max(eb @ t))
    a_line = float(ea[0] @ u)
    d = float(eb[0] @ u) - a_line
    ends = [(a_line * u + s * t, a_line * u + s * t + d * u) for s in (lo, hi)]
    return d, ends


@given(convex_polygons(), poses(), st.data(), st.floats(0.05, 2.0), st.floats(0.1, 0.9))
@settings(max_examples=80, deadline=None)
def test_parallel_edges_face_to_face(P, xa, data, delta, tau):
    k = data.draw(st.integers(0, P.num_constraints - 1))
    xb = _facing_edges_case(P, xa, k, tau, delta)
    res = min_distance(P, xa, P, xb)
    u = rotation(xa[2]) @ P.normals[k]
    L = length_scale(P, P)
    assert res.distance == pytest.approx(delta, abs=1e-12 * L)
    assert abs(res.distance - ref.shapely_distance(P, xa, P, xb)) <= 1e-9
    assert not res.unique
    assert res.witness_pairs.shape == (2, 2, 2)
    assert np.allclose(res.direction, u, atol=1e-12)
    d, ends = _expected_segment(P, xa, P, xb, k, u)
    got = sorted([tuple(np.r_[w[0], w[1]]) for w in res.witness_pairs])
    exp = sorted([tuple(np.r_[e[0], e[1]]) for e in ends])
    assert np.allclose(got, exp, atol=1e-9 * L)
    check_result(res, P, xa, P, xb)
    # one active row on each side, multiplier 2d on it (stationarity along the shared normal)
    assert res.multipliers_a[k] == pytest.approx(2 * delta, rel=1e-9)
    assert np.count_nonzero(res.multipliers_a) == 1 and np.count_nonzero(res.multipliers_b) == 1
    # directional derivative along random pose directions = min over the extreme witness rows
    f = h_of(P, P)
    x = np.concatenate([xa, xb])
    rng = np.random.default_rng(data.draw(st.integers(0, 2**31)))
    for _ in range(3):
        v = rng.normal(size=6)
        eps = 1e-6
        d1 = (f(x + eps * v) - f(x)) / eps
        d2 = (f(x + 2 * eps * v) - f(x)) / (2 * eps)
        fd = 2 * d1 - d2  # Richardson: O(eps^2) one-sided derivative
        rows = np.concatenate([res.grad_h_a, res.grad_h_b], axis=1) @ v
        assert fd == pytest.approx(float(np.min(rows)), abs=1e-5 * max(1.0, np.abs(rows).max()))


def test_parallel_edges_known_answer():
    A = ConvexPolygon.rectangle(2.0, 2.0)
    B = ConvexPolygon.rectangle(2.0, 2.0)
    res = min_distance(A, [0.0, 0.0, 0.0], B, [3.0, 0.5, 0.0])
    assert res.distance == pytest.approx(1.0, abs=1e-15)
    assert not res.unique
    got = sorted(tuple(w.ravel()) for w in res.witness_pairs)
    assert np.allclose(got, sorted([(1, -0.5, 2, -0.5), (1, 1, 2, 1)]), atol=1e-14)
    # only the two facing rows carry multipliers: x <= 1 on A, -x <= -2 on B, lambda = 2 d
    ka = int(np.argmax(A.normals @ [1.0, 0.0]))
    kb = int(np.argmax(B.normals @ [-1.0, 0.0]))
    assert res.multipliers_a[ka] == pytest.approx(2.0) and res.multipliers_b[kb] == pytest.approx(2.0)
    assert np.sum(res.multipliers_a) == pytest.approx(2.0) and np.sum(res.multipliers_b) == pytest.approx(2.0)
    # the directional derivative of h along a rotation of B about its centre: the min over the rows
    x = np.array([0, 0, 0, 3.0, 0.5, 0])
    f = h_of(A, B)
    for sgn in (1.0, -1.0):
        v = np.array([0, 0, 0, 0, 0, sgn])
        eps = 1e-6
        fd = 2 * (f(x + eps * v) - f(x)) / eps - (f(x + 2 * eps * v) - f(x)) / (2 * eps)
        rows = res.grad_h_b @ v[3:]
        assert fd == pytest.approx(float(np.min(rows)), abs=1e-6)


def test_vertex_on_vertex():
    D = ConvexPolygon.regular(4, 1.0)  # diamond, vertices on the axes
    for d in (1e-6, 0.3, 2.0):
        res = min_distance(D, [0.0, 0.0, 0.0], D, [2.0 + d, 0.0, 0.0])
        assert res.distance == pytest.approx(d, rel=1e-12)
        assert res.unique
        assert np.allclose(res.point_a, [1.0, 0.0], atol=1e-14) and np.allclose(res.point_b, [1.0 + d, 0.0], atol=1e-14)
        # both rows at the vertex active, equal multipliers: 2 lambda cos(45 deg) = 2 d
        la = res.multipliers_a
        assert np.count_nonzero(la) == 2
        assert np.allclose(la[la > 0], d * math.sqrt(2), rtol=1e-9)
        check_result(res, D, np.zeros(3), D, np.array([2.0 + d, 0.0, 0.0]))


@given(convex_polygons(), convex_polygons(), poses(), st.floats(1e-6, 1.0), st.data())
@settings(max_examples=60, deadline=None)
def test_vertex_on_vertex_random(A, B, xa, d, data):
    """Place B so that vertex j of B is nearest to vertex i of A along a direction inside both
    vertices' normal cones (so z* is that vertex pair)."""
    i = data.draw(st.integers(0, A.num_constraints - 1))
    j = data.draw(st.integers(0, B.num_constraints - 1))
    s = data.draw(st.floats(0.2, 0.8))
    Ra = rotation(xa[2])
    na = Ra @ A.normals[(i - 1) % A.num_constraints], Ra @ A.normals[i]
    u = s * na[0] + (1 - s) * na[1]
    u /= np.linalg.norm(u)
    # B's vertex j must have -u in its normal cone: choose B's angle so that -u bisects it
    nb = B.normals[(j - 1) % B.num_constraints] + B.normals[j]
    nb /= np.linalg.norm(nb)
    tb = math.atan2(-u[1], -u[0]) - math.atan2(nb[1], nb[0])
    Rb = rotation(tb)
    za = xa[:2] + Ra @ A.vertices[i]
    pb = za + d * u - Rb @ B.vertices[j]
    xb = np.array([pb[0], pb[1], tb])
    res = min_distance(A, xa, B, xb)
    assume(ref.shapely_distance(A, xa, B, xb) > 0)
    L = length_scale(A, B)
    assert res.distance == pytest.approx(d, abs=1e-10 * L)
    assert np.allclose(res.point_a, za, atol=1e-9 * L)
    assert np.allclose(res.point_b, za + d * u, atol=1e-9 * L)
    assert np.count_nonzero(res.multipliers_a) == 2 and np.count_nonzero(res.multipliers_b) == 2
    check_result(res, A, xa, B, xb)


@pytest.mark.parametrize(
    "B, xb",
    [
        pytest.param(ConvexPolygon.rectangle(2.0, 2.0), [2.0, 0.0, 0.0], id="edge on edge"),
        pytest.param(ConvexPolygon.rectangle(2.0, 2.0), [2.0, 2.0, 0.0], id="corner on corner"),
        pytest.param(ConvexPolygon.rectangle(2.0, 2.0), [2.0, 0.5, 0.0], id="edge on edge, shifted"),
        pytest.param(ConvexPolygon([[0.0, 0.0], [1.0, -1.0], [1.0, 1.0]]), [1.0, 0.25, 0.0], id="vertex on edge"),
    ],
)
def test_touching_exact(B, xb):
    A = ConvexPolygon.rectangle(2.0, 2.0)
    res = min_distance(A, [0.0, 0.0, 0.0], B, xb)
    assert res.intersecting
    assert res.distance == 0.0 and res.h == 0.0 and res.penetration == 0.0
    check_result(res, A, np.zeros(3), B, np.asarray(xb))


@given(convex_polygons(), poses(), st.data(), st.floats(0.1, 0.9))
@settings(max_examples=60, deadline=None)
def test_touching_rotated(P, xa, data, tau):
    """Edges face to face at distance 0 (up to roundoff in the world coordinates)."""
    k = data.draw(st.integers(0, P.num_constraints - 1))
    xb = _facing_edges_case(P, xa, k, tau, 0.0)
    res = min_distance(P, xa, P, xb)
    L = length_scale(P, P)
    assert res.distance <= 1e-12 * L and res.penetration <= 1e-12 * L
    check_result(res, P, xa, P, xb)


@pytest.mark.parametrize(
    "A, B, xb, exact",
    [
        # a unit square deep inside a 4 x 2 rectangle, shifted by 0.3 along x: escape down/up costs 1.5,
        # along +x: 2 - 0.3 + 0.5 = 2.2, so the MTD is min(1 + 0.5, ...) = 1.5
        (ConvexPolygon.rectangle(4.0, 2.0), ConvexPolygon.rectangle(1.0, 1.0), [0.3, 0.0, 0.0], 1.5),
        # the same shape on top of itself: MTD = the minimum width (2 for a 4 x 2 rectangle)
        (ConvexPolygon.rectangle(4.0, 2.0), ConvexPolygon.rectangle(4.0, 2.0), [0.0, 0.0, 0.0], 2.0),
        # a regular hexagon on itself: the width across flats, 2 r cos(30 deg)
        (ConvexPolygon.regular(6, 1.0), ConvexPolygon.regular(6, 1.0), [0.0, 0.0, 0.0], math.sqrt(3)),
    ],
)
def test_deep_overlap_known_penetration(A, B, xb, exact):
    res = min_distance(A, [0.0, 0.0, 0.0], B, xb)
    assert res.intersecting and res.h == 0.0
    assert res.penetration == pytest.approx(exact, rel=1e-12)
    assert res.penetration == pytest.approx(ref.polygon_penetration(A, np.zeros(3), B, np.asarray(xb)), rel=1e-12)
    check_result(res, A, np.zeros(3), B, np.asarray(xb))


@pytest.mark.parametrize("scale", [1e-3, 1.0, 1e3])
def test_parallel_edges_at_scale(scale):
    A = ConvexPolygon.rectangle(2.0 * scale, 1.0 * scale)
    B = ConvexPolygon.regular(6, 0.8 * scale)  # flats at x = +-0.8 cos 30
    w = 0.8 * scale * math.cos(math.pi / 6)
    xb = np.array([scale + w + 0.01 * scale, 0.1 * scale, math.pi / 6])  # a flat facing x = scale
    # the hexagon rotated by 30 deg has vertices on the y axis and flats facing +-x
    res = min_distance(A, np.zeros(3), B, xb)
    assert res.distance == pytest.approx(0.01 * scale, rel=1e-9)
    assert not res.unique
    check_result(res, A, np.zeros(3), B, xb)


# ================================================================================================
# API: batch = single pair, warm start, index sets, bad input
# ================================================================================================


@given(st.lists(convex_polygons(), min_size=3, max_size=5), st.data())
@settings(max_examples=25, deadline=None)
def test_batch_equals_single_pairs(shapes, data):
    n = len(shapes)
    X = np.array([data.draw(poses(3.0)) for _ in range(n)])
    pairs = np.array([(i, j) for i in range(n) for j in range(n) if i != j], dtype=np.int64)
    out = DistanceBatch(shapes).compute(X, pairs, copy=True)
    for q, (i, j) in enumerate(pairs):
        single = min_distance(shapes[i], X[i], shapes[j], X[j])
        r = out.result(q)
        assert r.distance == single.distance
        assert np.array_equal(r.multipliers_a, single.multipliers_a)
        assert np.array_equal(r.witness_pairs, single.witness_pairs)
        assert out.distance[q] == single.distance and np.array_equal(out.point_a[q], single.point_a)
        # swapping the pair swaps the roles
        sw = min_distance(shapes[j], X[j], shapes[i], X[i])
        assert sw.distance == pytest.approx(single.distance, abs=1e-12)
        assert sw.penetration == pytest.approx(single.penetration, abs=1e-12)


@given(convex_polygons(), convex_polygons(), _pair_poses())
@FEW
def test_warm_start_same_answer(A, B, xs):
    xa, xb = xs
    r0 = min_distance(A, xa, B, xb)
    for w in (r0, -r0.direction, np.array([1.0, 0.0])):
        r1 = min_distance(A, xa, B, xb, warm_start=w)
        assert r1.distance == pytest.approx(r0.distance, abs=1e-12)
        assert np.allclose(r1.multipliers_a, r0.multipliers_a, atol=1e-9)


@given(convex_polygons(), convex_polygons(), _pair_poses())
@FEW
def test_index_sets(A, B, xs):
    xa, xb = xs
    res = min_distance(A, xa, B, xb)
    for w, lam, c in (("a", res.multipliers_a, res.constraints_a), ("b", res.multipliers_b, res.constraints_b)):
        J0 = res.active(w, 1e-9)
        J1 = res.strictly_active(w)
        assert np.array_equal(J0, np.flatnonzero(np.abs(c) <= 1e-9))
        assert np.array_equal(J1, np.flatnonzero(lam > 0))
        assert set(J1) <= set(J0)  # (14b): lambda_k > 0 only on active rows
        for eps in (1e-6, 0.1):
            assert np.array_equal(res.almost_active(w, eps), np.flatnonzero((lam < eps) & (c > -eps)))
    with pytest.raises(ValueError, match="eps"):
        res.almost_active("a", 0.0)


@given(convex_polygons(), poses(), st.data(), st.floats(0.05, 1.0), st.floats(0.2, 0.8),
       st.sampled_from([1e-14, 1e-12, 1e-10, 1e-8, 1e-6, 1e-4]), st.sampled_from([-1.0, 1.0]))
@settings(max_examples=80, deadline=None)
def test_near_parallel_edges(P, xa, data, delta, tau, alpha, sgn):
    """Facing edges turned by a tiny angle: the answer must stay exact on both sides of the switch
    between a unique pair and a segment Z*."""
    k = data.draw(st.integers(0, P.num_constraints - 1))
    xb = _facing_edges_case(P, xa, k, tau, delta)
    # turn B about the middle of its facing edge (keeps the distance ~ delta)
    u = rotation(xa[2]) @ P.normals[k]
    c = xa[:2] + rotation(xa[2]) @ (P.vertices[k] + tau * (P.vertices[(k + 1) % P.num_constraints] - P.vertices[k])) + delta * u
    R = rotation(sgn * alpha)
    pb = c + R @ (xb[:2] - c)
    xb = np.array([pb[0], pb[1], xb[2] + sgn * alpha])
    res = min_distance(P, xa, P, xb)
    assert abs(res.distance - ref.shapely_distance(P, xa, P, xb)) <= 1e-9
    check_result(res, P, xa, P, xb)
    val, la, lb = ref.polygon_dual(P, xa, P, xb)
    assert val == pytest.approx(res.h, abs=1e-8)


@given(convex_polygons(), convex_polygons(), poses(3.0), poses(3.0), st.sampled_from([0.2, 0.5, 1.5]))
@settings(max_examples=60, deadline=None)
def test_polygon_pieces_are_the_vertex_edge_pairs_within_the_lookahead(A, B, xa, xb, la):
    """The pieces of a separated polygon pair: every vertex-edge distance (a vertex of one, an edge of
    the other) within distance + lookahead, by shapely, the closest 16 kept; their pose gradients by
    central differences of the same vertex-edge distance."""
    import shapely

    res = DistanceBatch([A, B]).compute(np.array([xa, xb]), [[0, 1]], lookahead=la)
    assume(not res.intersecting[0])
    d = float(res.distance[0])
    L = max(ref.length_scale(A), ref.length_scale(B))

    def pieces(xa_, xb_):
        VA, VB = ref.world_vertices(A, xa_), ref.world_vertices(B, xb_)
        out = {}
        for side, (V, W) in enumerate(((VA, VB), (VB, VA))):
            for i, v in enumerate(V):
                for e in range(len(W)):
                    seg = shapely.LineString([W[e], W[(e + 1) % len(W)]])
                    out[(side, i, e)] = float(shapely.Point(v).distance(seg))
        return out

    brute = pieces(xa, xb)
    assume(all(abs(v - (d + la)) > 1e-7 * L for v in brute.values()))
    # compared as sorted values: several vertex-edge pairs can share one (a vertex-vertex contact)
    inside = sorted((v, key) for key, v in brute.items() if v <= d + la and v > 0)
    k = int(res.n_pieces[0])
    assert k == min(len(inside), 16)
    got = res.pieces[0, :k]
    np.testing.assert_allclose(np.sqrt(got[:, 0]), [v for v, _ in inside[:k]], atol=1e-9 * L)
    step = 1e-6 * L

    def central(key):
        fd = np.zeros(6)
        for c in range(6):
            dx = np.zeros(3)
            dx[c % 3] = step if c % 3 < 2 else step / L
            if c < 3:
                hp, hm = pieces(xa + dx, xb)[key], pieces(xa - dx, xb)[key]
            else:
                hp, hm = pieces(xa, xb + dx)[key], pieces(xa, xb - dx)[key]
            fd[c] = (hp ** 2 - hm ** 2) / (2 * dx[c % 3])
        return fd

    tol = 1e-5 * 2 * max(d, 1e-3 * L) * max(1.0, L)
    for row in got:
        # the pairs at this row's value (equal values -- parallel edges -- belong to different pairs,
        # with different gradients): the row's gradient must be one of theirs
        near = min(abs(v - math.sqrt(row[0])) for v, _ in inside[:k])
        keys = [key for v, key in inside[:k] if abs(v - math.sqrt(row[0])) <= near + 1e-9 * L]
        errs = [np.max(np.abs(row[1:7] - central(key))) for key in keys]
        assert min(errs) <= tol, (row, errs)
