"""Limits of the distance core: 64-vertex polygons, 16-disc intersections, the supported numeric range
(sizes 1e-6 .. 1e6 m, positions up to 1e9 m), bounded batch buffers.

References are independent of the kernels: shapely and the Minkowski-difference hull for polygons, the
support-function signed distance of ``benchmarks/_reference.py`` (global root solve of f') otherwise.
"""

from __future__ import annotations

import math
import tracemalloc

import numpy as np
import pytest
from conftest import (
    check_result,
    convex_polygons,
    length_scale,
    polygon_vertices,
    poses,
)
from hypothesis import given, settings
from hypothesis import strategies as st

from benchmarks import _reference as ref
from convex_nav.distance import DistanceBatch, min_distance
from convex_nav.geometry import (
    COORD_MAX,
    LENGTH_MAX,
    LENGTH_MIN,
    ConvexPolygon,
    DiscIntersection,
    Ellipse,
    Superellipse,
)

SOME = settings(max_examples=40, deadline=None)


@st.composite
def many_discs(draw, k: int | None = None, scale: float = 1.0) -> DiscIntersection:
    """k discs (9..16) whose circles pass at depth d_k from the origin in directions spread round it."""
    k = draw(st.integers(9, 16)) if k is None else k
    base = draw(st.floats(0.0, 2 * np.pi))
    jit = np.array(draw(st.lists(st.floats(-0.2, 0.2), min_size=k, max_size=k)))
    ang = base + 2 * np.pi * (np.arange(k) + jit) / k
    radii = np.array(draw(st.lists(st.floats(1.0, 3.0), min_size=k, max_size=k)))
    depth = np.array(draw(st.lists(st.floats(0.5, 0.9), min_size=k, max_size=k)))
    centers = -np.stack([np.cos(ang), np.sin(ang)], axis=1) * (radii - depth)[:, None]
    return DiscIntersection(centers * scale, radii * scale)


def _exact(A, xa, B, xb) -> float:
    """Signed distance (negative: minus the penetration depth) from independent references."""
    if isinstance(A, ConvexPolygon) and isinstance(B, ConvexPolygon):
        d = ref.shapely_distance(A, xa, B, xb)
        return d if d > 0 else -ref.polygon_penetration(A, xa, B, xb)
    return ref.signed_distance(A, xa, B, xb)[0]


def _signed(res) -> float:
    return -res.penetration if res.intersecting else res.distance


# ================================================================================================
# 64 vertices, 16 discs
# ================================================================================================


@given(convex_polygons(min_n=40, max_n=64), convex_polygons(min_n=3, max_n=64), poses(3.0), poses(3.0))
@SOME
def test_64_vertex_polygons_match_shapely(A, B, xa, xb):
    res = min_distance(A, xa, B, xb)
    check_result(res, A, xa, B, xb)
    assert _signed(res) == pytest.approx(_exact(A, xa, B, xb), abs=1e-12 * length_scale(A, B))


@given(convex_polygons(min_n=40, max_n=64), st.one_of(many_discs(), st.builds(Ellipse, st.floats(0.3, 2), st.floats(0.3, 2))),
       poses(3.0), poses(3.0), st.booleans())
@SOME
def test_64_vertex_polygon_against_strictly_convex(P, S, xp, xs, swap):
    A, xa, B, xb = (S, xs, P, xp) if swap else (P, xp, S, xs)
    res = min_distance(A, xa, B, xb)
    check_result(res, A, xa, B, xb)
    assert _signed(res) == pytest.approx(_exact(A, xa, B, xb), abs=1e-10 * length_scale(A, B))


@given(many_discs(), st.one_of(many_discs(), st.builds(Superellipse, st.floats(0.3, 2), st.floats(0.3, 2), st.sampled_from([4, 6]))),
       poses(4.0), poses(4.0))
@SOME
def test_16_disc_intersections(A, B, xa, xb):
    assert A.num_constraints <= 16 and A.corners.shape[0] == A.num_constraints or A.num_constraints == 1
    res = min_distance(A, xa, B, xb)
    check_result(res, A, xa, B, xb)
    assert _signed(res) == pytest.approx(_exact(A, xa, B, xb), abs=1e-10 * length_scale(A, B))


def test_16_discs_regular_known_answer():
    """16 unit discs centred 0.9 from the origin: a 16-gon of arcs; the support along a disc's inward
    direction is that disc's arc point (depth 0.1 from the origin), along a corner's its corner."""
    t = 2 * np.pi * np.arange(16) / 16
    D = DiscIntersection(-0.9 * np.stack([np.cos(t), np.sin(t)], axis=1), np.ones(16))
    E = Ellipse(0.5, 0.5)
    for k in (0, 5):
        u = np.array([np.cos(t[k]), np.sin(t[k])])
        xb = np.r_[(0.1 + 0.5 + 2.0) * u, 0.0]
        res = min_distance(D, np.zeros(3), E, xb)
        assert res.distance == pytest.approx(2.0, abs=1e-14)
        np.testing.assert_allclose(res.point_a, 0.1 * u, atol=1e-15)
        assert np.count_nonzero(res.multipliers_a) == 1 and res.multipliers_a[k] > 0


# ================================================================================================
# numeric range: rejected outside, exact inside
# ================================================================================================


@pytest.mark.parametrize(
    "call, name",
    [
        (lambda: Ellipse(1e200, 1e200), "a"),
        (lambda: Ellipse(1e-300, 1e-300), "a"),
        (lambda: Ellipse(1.0, 1e7), "b"),
        (lambda: Superellipse(1e-7, 1.0, 4), "a"),
        (lambda: ConvexPolygon(1e-300 * np.array([[0, 0], [1, 0], [0, 1.0]])), "vertices"),
        (lambda: ConvexPolygon(1e200 * np.array([[0, 0], [1, 0], [0, 1.0]])), "vertices"),
        (lambda: ConvexPolygon(np.array([[0, 0], [1, 0], [0, 1.0]]) + 1e9), "vertices"),
        (lambda: ConvexPolygon.rectangle(1e-9, 1.0), "width"),
        (lambda: DiscIntersection([[0.0, 0.0]], [1e-300]), "radii"),
        (lambda: DiscIntersection([[0.0, 0.0], [1e200, 0.0]], [1.0, 1e200]), "radii"),
        (lambda: DiscIntersection([[1e7, 0.0]], [1.0]), "centers"),
    ],
)
def test_out_of_range_shapes_are_rejected(call, name):
    with pytest.raises(ValueError, match=rf"^{name}: .*supported"):
        call()


@pytest.mark.parametrize("far", [2e9, 1e200, np.finfo(float).max])
def test_out_of_range_poses_are_rejected(far):
    E = Ellipse(1.0, 0.5)
    with pytest.raises(ValueError, match=r"^pose_b: .*supported"):
        min_distance(E, np.zeros(3), E, np.array([far, 0.0, 0.0]))
    with pytest.raises(ValueError, match=r"^pose_a: .*supported"):
        min_distance(E, [0.0, -far, 0.0], E, np.zeros(3))
    with pytest.raises(ValueError, match=r"^poses: .*supported"):
        DistanceBatch([E, E]).compute(np.array([[0.0, 0, 0], [0, far, 0]]), [[0, 1]])


def _shapes_at(scale: float) -> list:
    t = 2 * np.pi * np.arange(3) / 3 + np.pi / 2
    return [
        ConvexPolygon.regular(5, 1.0 * scale, phase=0.3),
        ConvexPolygon.regular(64, 0.8 * scale),
        Ellipse(1.2 * scale, 0.7 * scale),
        Superellipse(1.5 * scale, 1.0 * scale, 4),
        DiscIntersection(-0.6 * scale * np.stack([np.cos(t), np.sin(t)], axis=1), np.full(3, 1.3 * scale)),
    ]


@pytest.mark.parametrize("scale", [2 * LENGTH_MIN, 1e-3, 1.0, 1e3, LENGTH_MAX / 4])
@pytest.mark.parametrize("offset", [0.0, COORD_MAX / 2])
@pytest.mark.parametrize("seed", range(3))
def test_exact_at_the_ends_of_the_range(scale, offset, seed):
    """Tiny, huge and far-away pairs: the signed distance to 1e-10 of the size against the references
    run at the origin with the pair's relative position (exact in binary), never NaN, never a kernel
    error; 5e8 m from the origin the answer is the one at the origin, translated."""
    rng = np.random.default_rng(seed)
    shapes = _shapes_at(scale)
    for i in range(len(shapes)):
        for j in range(len(shapes)):
            A, B = shapes[i], shapes[j]
            rel = rng.uniform(-4, 4, 2) * scale
            shift = np.array([offset, -offset, 0.0])
            xa = np.array([0.0, 0.0, rng.uniform(-np.pi, np.pi)]) + shift
            xb = np.array([rel[0], rel[1], rng.uniform(-np.pi, np.pi)]) + shift
            # the pair as given: its relative position xb - xa is exact in binary (Sterbenz)
            xa0 = np.array([0.0, 0.0, xa[2]])
            xb0 = np.r_[xb[:2] - xa[:2], xb[2]]
            res = min_distance(A, xa, B, xb)
            L = length_scale(A, B)
            assert np.all(np.isfinite(res.point_a)) and np.isfinite(res.distance) and np.isfinite(res.penetration)
            assert _signed(res) == pytest.approx(_exact(A, xa0, B, xb0), abs=1e-10 * L), (i, j)
            if offset == 0.0:
                check_result(res, A, xa0, B, xb0)
            else:  # the same answer as at the origin, translated (to the rounding of the far coordinates)
                r0 = min_distance(A, xa0, B, xb0)
                assert res.distance == pytest.approx(r0.distance, abs=1e-12 * L)
                np.testing.assert_allclose(res.point_a - xa[:2], r0.point_a, atol=4 * np.spacing(offset) + 1e-12 * L)


@given(st.sampled_from(_shapes_at(1.0)), st.sampled_from(_shapes_at(1.0)), st.floats(-6, 6), st.floats(-6, 6),
       st.floats(-8, 8), poses(COORD_MAX / 2), st.data())
@settings(max_examples=80, deadline=None)
def test_extreme_inputs_end_in_a_result(A, B, la, lb, lrel, xa, data):
    """Shapes rescaled anywhere in the supported range and poses anywhere in it: a finite result (or a
    ValueError naming the argument), never NaN or an exception from the compiled kernels."""
    def rescale(S, s):
        if isinstance(S, ConvexPolygon):
            return ConvexPolygon(S.vertices * s)
        if isinstance(S, Ellipse):
            return Ellipse(S.a * s, S.b * s)
        if isinstance(S, Superellipse):
            return Superellipse(S.a * s, S.b * s, S.p)
        return DiscIntersection(S.centers * s, S.radii * s)

    sa, sb = 10.0**la / 2, 10.0**lb / 2
    try:
        A2, B2 = rescale(A, sa), rescale(B, sb)
    except ValueError as exc:  # at the ends of the range: the constructor names what is out of it
        assert "supported" in str(exc) and str(exc).split(":")[0] in ("a", "b", "vertices", "radii", "centers")
        return
    u = data.draw(st.floats(-np.pi, np.pi))
    r = (sa + sb) * 10.0 ** (lrel / 4)
    xb = np.array([np.clip(xa[0] + r * math.cos(u), -COORD_MAX, COORD_MAX),
                   np.clip(xa[1] + r * math.sin(u), -COORD_MAX, COORD_MAX), data.draw(st.floats(-10, 10))])
    res = min_distance(A2, xa, B2, xb)
    for v in (res.distance, res.h, res.penetration):
        assert np.isfinite(v) and v >= 0
    for v in (res.point_a, res.point_b, res.direction, res.multipliers_a, res.multipliers_b, res.grad_h_a, res.grad_h_b):
        assert np.all(np.isfinite(v))
    assert res.status in ("ok", "max_iter")
    assert abs(np.linalg.norm(res.direction) - 1.0) <= 1e-9


def test_nan_and_inf_poses_name_the_argument():
    E = Ellipse(1.0, 0.5)
    for bad, name in (([np.nan, 0, 0], "pose_a"), ([0, 0, np.inf], "pose_a")):
        with pytest.raises(ValueError, match=rf"^{name}: contains NaN or inf"):
            min_distance(E, bad, E, np.zeros(3))
    with pytest.raises(ValueError, match=r"^pose_b: contains NaN or inf"):
        min_distance(E, np.zeros(3), E, np.array([0.0, np.nan, 0.0]))


# ================================================================================================
# bounded output buffers
# ================================================================================================


def test_batch_buffers_stay_bounded():
    """Issue 12.9: one set of buffers per distinct pair count grew without bound; now memory stays
    within the buffers for the largest batch (twice it at most, when capacity doubles)."""
    shapes = [Ellipse(0.3, 0.2)] * 30
    batch = DistanceBatch(shapes)
    X = np.stack([np.arange(30) * 1.0, np.zeros(30), np.zeros(30)], axis=1)
    allp = np.array([(i, j) for i in range(30) for j in range(i + 1, 30)], dtype=np.int64)
    batch.compute(X, allp[:435])
    per_pair = 8 * (batch.compute(X, allp[:1]).raw.shape[1] + 4 * batch.compute(X, allp[:1]).multipliers_a.shape[1] + 2)
    tracemalloc.start()
    base, _ = tracemalloc.get_traced_memory()
    for p in range(1, 436):
        out = batch.compute(X, allp[:p])
        assert out.distance.shape == (p,)
    grown, _ = tracemalloc.get_traced_memory()
    tracemalloc.stop()
    assert grown - base <= 2 * 435 * per_pair, (grown - base, per_pair)
    assert batch.buffer_capacity <= 2 * 435
    # the views of a call are exact: a later, smaller call gives the same numbers as a fresh batch
    ref_d = DistanceBatch(shapes).compute(X, allp[:7], copy=True).distance
    np.testing.assert_array_equal(batch.compute(X, allp[:7]).distance, ref_d)


def test_polygon_vertices_helper_is_convex_at_64():
    """The conftest generator makes valid 64-gons (a guard for the strategies above)."""
    v = polygon_vertices(64, np.full(64, 2 * np.pi / 64), 1.0, 3.0, 0.2, np.zeros(2))
    assert ConvexPolygon(v).num_constraints == 64


def test_readme_distances_snippet_runs():
    """The README's "Distances" snippet: the redundant disc is dropped, the answers match the references."""
    import contextlib
    import io
    import re
    from pathlib import Path

    text = (Path(__file__).resolve().parents[1] / "README.md").read_text()
    block = next(b for b in re.findall(r"```python\n(.*?)```", text, re.S) if "DiscIntersection(" in b)
    ns: dict = {}
    with contextlib.redirect_stdout(io.StringIO()):
        exec(compile(block, "README.md", "exec"), ns)
    assert ns["ring"].dropped == (1,) and ns["ring"].num_constraints == 1
    P = ConvexPolygon.regular(64, 1.0)
    exact = ref.signed_distance(P, np.array([0.0, 0.0, 0.1]), ns["ring"], np.array([3.0, 0.5, 0.0]))[0]
    assert ns["res"].distance == pytest.approx(exact, abs=1e-13)
    ov = ns["overlap"]
    assert ov.intersecting and ov.penetration == pytest.approx(
        ref.penetration(Ellipse(1.2, 0.7), np.zeros(3), Ellipse(1.5, 1.0), np.array([1.0, 0.3, 0.4])), rel=1e-9)
