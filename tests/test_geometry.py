"""Independent checks of ``convex_nav.geometry``.

Everything is compared with something computed here from the shape's defining data: central finite
differences for every world-frame derivative, closed forms for areas and rectangles/regular polygons,
and dense boundary samples (generated here, not by ``Shape.boundary``) for bounding radii and support
points.
"""

from __future__ import annotations

import dataclasses
import math
import re

import numpy as np
import pytest
from conftest import (
    SCALES,
    any_shapes,
    convex_polygons,
    disc_intersections,
    ellipses,
    poses,
    superellipses,
    unit_vectors,
)
from hypothesis import example, given, settings
from hypothesis import strategies as st

from benchmarks import _reference as ref
from convex_nav.geometry import (
    ConvexPolygon,
    DiscIntersection,
    Ellipse,
    Superellipse,
    as_pose,
    rotation,
)

FAST = settings(max_examples=40, deadline=None)
MEDIUM = settings(max_examples=80, deadline=None)


def raises_naming(arg: str):
    """pytest.raises(ValueError) whose message names ``arg`` as a whole word."""
    return pytest.raises(ValueError, match=rf"(?<![A-Za-z_]){re.escape(arg)}(?![A-Za-z_])")


# ================================================================================================
# Independent dense boundary samples (body frame)
# ================================================================================================


def dense_boundary(shape, num: int = 20000) -> np.ndarray:
    if isinstance(shape, ConvexPolygon):
        v = np.asarray(shape.vertices)
        w = np.roll(v, -1, axis=0)
        t = np.linspace(0.0, 1.0, max(num // len(v), 2))[:, None, None]
        return (v[None] * (1 - t) + w[None] * t).reshape(-1, 2)
    if isinstance(shape, Superellipse):  # includes Ellipse; polar form r(t)
        t = np.linspace(0.0, 2 * np.pi, num, endpoint=False)
        c, s = np.cos(t), np.sin(t)
        r = (np.abs(c / shape.a) ** shape.p + np.abs(s / shape.b) ** shape.p) ** (-1.0 / shape.p)
        return np.stack([r * c, r * s], axis=1)
    if isinstance(shape, DiscIntersection):
        c, r = np.asarray(shape.centers), np.asarray(shape.radii)
        t = np.linspace(0.0, 2 * np.pi, num, endpoint=False)
        e = np.stack([np.cos(t), np.sin(t)], axis=1)
        pts = []
        for k in range(len(r)):
            p = c[k] + r[k] * e
            inside = np.all(np.linalg.norm(p[:, None, :] - c[None], axis=2) <= r * (1 + 1e-12), axis=1)
            pts.append(p[inside])
        # corners (circle-circle intersections inside every disc), from the reference module's own
        # construction: the extreme points of an arc are its ends, which a uniform sample misses
        pts.append(ref._corners(c, r))
        return np.vstack(pts)
    raise TypeError(shape)


def shape_scale(shape) -> float:
    return float(np.max(np.linalg.norm(dense_boundary(shape, 2000), axis=1)))


def world_points_near(shape, pose: np.ndarray, fracs: np.ndarray) -> np.ndarray:
    """World points around the shape: body points inside a box ~1.4 x the shape, mapped by the pose."""
    L = shape_scale(shape)
    b = (fracs * 2.0 - 1.0) * 1.4 * L
    return b @ rotation(pose[2]).T + pose[:2]


_fracs = st.lists(
    st.tuples(st.floats(0.0, 1.0), st.floats(0.0, 1.0)), min_size=3, max_size=3
).map(lambda x: np.array(x))


# ================================================================================================
# Constructor validation
# ================================================================================================


SQUARE = np.array([[0.0, 0.0], [1.0, 0.0], [1.0, 1.0], [0.0, 1.0]])


@pytest.mark.parametrize(
    "vertices",
    [
        pytest.param([[0, 0], [2, 1], [0, 2], [0.5, 1]], id="non-convex dart"),
        pytest.param([[0, 0], [2, 0], [2, 2], [1, 0.5], [0, 2]], id="non-convex notch"),
        pytest.param([[0, 0], [1, 0], [1, 0], [0, 1]], id="duplicate"),
        pytest.param([[0, 0], [1, 0], [1, 1], [0, 1], [0, 0]], id="closed ring (duplicate)"),
        pytest.param([[0, 0], [1, 0], [2, 0], [1, 1]], id="collinear triple"),
        pytest.param([[0, 0], [1, 0], [1, 1e-13], [1, 1], [0, 1]], id="almost collinear"),
        pytest.param([[0, 0], [1, 0]], id="two vertices"),
        pytest.param([[0, 0]], id="one vertex"),
        pytest.param(np.zeros((0, 2)), id="no vertices"),
        pytest.param([[0, 0], [1, 1], [2, 2]], id="zero area"),
        pytest.param([[0, 0], [1, 0], [np.nan, 1]], id="NaN"),
        pytest.param([[0, 0], [1, 0], [np.inf, 1]], id="inf"),
        pytest.param(np.zeros((4, 3)), id="wrong width"),
        pytest.param([0.0, 1.0, 2.0], id="1-D"),
        pytest.param(np.zeros((2, 3, 2)), id="3-D"),
        pytest.param([["a", "b"], ["c", "d"], ["e", "f"]], id="not numbers"),
        pytest.param(
            [[np.cos(t), np.sin(t)] for t in np.linspace(0, 2 * np.pi, 65, endpoint=False)], id="too many"
        ),
    ],
)
def test_polygon_rejects_bad_vertices(vertices):
    with raises_naming("vertices"):
        ConvexPolygon(np.asarray(vertices) if not isinstance(vertices, list) else vertices)


def test_polygon_accepts_any_vertex_order():
    cw = SQUARE[::-1]
    shuffled = SQUARE[[2, 0, 3, 1]]
    for v in (SQUARE, cw, shuffled):
        P = ConvexPolygon(v)
        assert P.area == pytest.approx(1.0, abs=1e-15)
        assert {tuple(x) for x in P.vertices} == {tuple(x) for x in SQUARE}
        # counter-clockwise: every cross product of consecutive edges positive
        e = np.roll(P.vertices, -1, axis=0) - P.vertices
        assert np.all(e[:, 0] * np.roll(e, -1, axis=0)[:, 1] - e[:, 1] * np.roll(e, -1, axis=0)[:, 0] > 0)


def _square_halfspaces():
    A = np.array([[1.0, 0.0], [0.0, 1.0], [-1.0, 0.0], [0.0, -1.0]])
    b = np.array([1.0, 1.0, 1.0, 1.0])
    return A, b


@pytest.mark.parametrize(
    "A, b, name",
    [
        pytest.param([[1, 0], [-1, 0], [0, 1]], [1, 1, 1], "A", id="unbounded strip"),
        pytest.param([[1, 0], [0, 1], [-1, -1]], [1, 1, -5], "A", id="empty (infeasible triangle)"),
        pytest.param([[1, 0], [-1, 0], [0, 1], [0, -1]], [0, -1, 1, 1], "A", id="empty (x<=0, x>=1)"),
        pytest.param([[1, 0], [-1, 0], [0, 1], [0, -1]], [0, 0, 1, 1], "A", id="zero interior (segment)"),
        pytest.param([[1, 0], [0, 1], [-1, -1]], [0, 0, 0], "A", id="zero interior (point)"),
        pytest.param([[1, 0], [0, 1], [-1, 0], [0, -1], [1, 0]], [1, 1, 1, 1, 5], "A", id="redundant far"),
        pytest.param([[1, 0], [0, 1], [-1, 0], [0, -1], [1, 1]], [1, 1, 1, 1, 2], "A", id="redundant vertex"),
        pytest.param(
            [[1, 0], [0, 1], [-1, 0], [0, -1], [2, 0]], [1, 1, 1, 1, 2], "A", id="redundant duplicate row"
        ),
        pytest.param([[1, 0], [0, 1], [0, 0], [-1, -1]], [1, 1, 1, 1], "A", id="zero row"),
        pytest.param([[1, 0], [0, 1]], [1, 1], "A", id="two rows"),
        pytest.param([[1, 0], [0, 1], [-1, -1]], [1, 1], "b", id="b too short"),
        pytest.param([[1, 0], [0, 1], [-1, -1]], [1, 1, np.nan], "b", id="b NaN"),
        pytest.param([[1, 0], [0, np.inf], [-1, -1]], [1, 1, 1], "A", id="A inf"),
        pytest.param([[1, 0, 0], [0, 1, 0], [-1, -1, 0]], [1, 1, 1], "A", id="A wrong width"),
        pytest.param([[1, 0], [0, 1], [-1, -1]], [[1, 1, 1]], "b", id="b 2-D"),
    ],
)
def test_from_halfspaces_rejects(A, b, name):
    with raises_naming(name):
        ConvexPolygon.from_halfspaces(np.array(A, dtype=float), np.array(b, dtype=float))


@given(convex_polygons(scale=None), st.randoms(use_true_random=False), st.lists(st.floats(0.1, 10.0), min_size=16, max_size=16))
@FAST
def test_from_halfspaces_agrees_with_vertices(P, rnd, row_scales):
    r = P.num_constraints
    perm = list(range(r))
    rnd.shuffle(perm)
    s = np.array(row_scales[:r])
    Q = ConvexPolygon.from_halfspaces(P.normals[perm] * s[:, None], P.offsets[perm] * s)
    L = shape_scale(P)
    assert Q.num_constraints == r
    # same vertices (as a set) and the same unit rows (as a set), up to roundoff
    for u in P.vertices:
        assert np.min(np.linalg.norm(Q.vertices - u, axis=1)) <= 1e-9 * L
    for n, c in zip(P.normals, P.offsets):
        k = int(np.argmin(np.linalg.norm(Q.normals - n, axis=1)))
        assert np.allclose(Q.normals[k], n, atol=1e-9)
        assert Q.offsets[k] == pytest.approx(c, abs=1e-9 * L)
    assert Q.area == pytest.approx(P.area, rel=1e-9)


def test_from_halfspaces_square_and_unit_rows():
    A, b = _square_halfspaces()
    Q = ConvexPolygon.from_halfspaces(3.0 * A, 3.0 * b)
    assert Q.area == pytest.approx(4.0)
    assert np.allclose(np.linalg.norm(Q.normals, axis=1), 1.0)
    assert np.allclose(np.sort(Q.offsets), 1.0)


def test_rectangle_and_regular_closed_forms():
    R = ConvexPolygon.rectangle(3.0, 0.5)
    assert {tuple(v) for v in R.vertices} == {(-1.5, -0.25), (1.5, -0.25), (1.5, 0.25), (-1.5, 0.25)}
    assert R.area == pytest.approx(1.5)
    assert R.bounding_radius == pytest.approx(math.hypot(1.5, 0.25))
    for n_, c in zip(R.normals, R.offsets):
        k = int(np.argmax(np.abs(n_)))
        assert abs(n_[k]) == pytest.approx(1.0) and n_[1 - k] == pytest.approx(0.0, abs=1e-15)
        assert c == pytest.approx(1.5 if k == 0 else 0.25)
    for n, rad, phase in [(3, 1.0, 0.0), (6, 2.5, 0.3), (16, 0.01, -1.0)]:
        P = ConvexPolygon.regular(n, rad, phase)
        assert P.num_constraints == n
        assert np.allclose(np.linalg.norm(P.vertices, axis=1), rad, rtol=1e-14)
        assert P.area == pytest.approx(0.5 * n * rad**2 * math.sin(2 * math.pi / n), rel=1e-12)
        assert np.allclose(P.offsets, rad * math.cos(math.pi / n), rtol=1e-12)
        ang = np.sort(np.mod(np.arctan2(P.vertices[:, 1], P.vertices[:, 0]) - phase + 1e-9, 2 * np.pi))
        assert np.allclose(ang, 2 * np.pi * np.arange(n) / n + 1e-9, atol=1e-9)
        assert P.bounding_radius == pytest.approx(rad, rel=1e-14)


@pytest.mark.parametrize(
    "call, name",
    [
        (lambda: ConvexPolygon.rectangle(0.0, 1.0), "width"),
        (lambda: ConvexPolygon.rectangle(np.nan, 1.0), "width"),
        (lambda: ConvexPolygon.rectangle(1.0, -2.0), "height"),
        (lambda: ConvexPolygon.rectangle(1.0, np.inf), "height"),
        (lambda: ConvexPolygon.regular(2, 1.0), "n"),
        (lambda: ConvexPolygon.regular(4.5, 1.0), "n"),
        (lambda: ConvexPolygon.regular(5, 0.0), "radius"),
        (lambda: ConvexPolygon.regular(5, "x"), "radius"),
    ],
)
def test_rectangle_regular_validate(call, name):
    with raises_naming(name):
        call()


@pytest.mark.parametrize(
    "call, name",
    [
        (lambda: Superellipse(1.0, 1.0, 3), "p"),
        (lambda: Superellipse(1.0, 1.0, 5), "p"),
        (lambda: Superellipse(1.0, 1.0, 2), "p"),
        (lambda: Superellipse(1.0, 1.0, 0), "p"),
        (lambda: Superellipse(1.0, 1.0, -4), "p"),
        (lambda: Superellipse(1.0, 1.0, 4.5), "p"),
        (lambda: Superellipse(1.0, 1.0, "4"), "p"),
        (lambda: Superellipse(0.0, 1.0, 4), "a"),
        (lambda: Superellipse(-1.0, 1.0, 4), "a"),
        (lambda: Superellipse(np.nan, 1.0, 4), "a"),
        (lambda: Superellipse(1.0, np.inf, 4), "b"),
        (lambda: Superellipse(1.0, 0.0, 4), "b"),
        (lambda: Superellipse(1.0, None, 4), "b"),
        (lambda: Ellipse(1.0, 2.0, 4), "p"),
        (lambda: Ellipse(0.0, 2.0), "a"),
        (lambda: Ellipse(1.0, -2.0), "b"),
        (lambda: Ellipse(1.0, np.nan), "b"),
    ],
)
def test_superellipse_ellipse_validate(call, name):
    with raises_naming(name):
        call()


def test_superellipse_accepts_integral_float_p():
    S = Superellipse(1.0, 2.0, 6.0)
    assert S.p == 6 and isinstance(S.p, int)
    assert Ellipse(1.0, 2.0).p == 2


_c3 = -0.6 * np.array([[np.cos(t), np.sin(t)] for t in np.pi / 2 + 2 * np.pi * np.arange(3) / 3])


@pytest.mark.parametrize(
    "centers, radii, name",
    [
        pytest.param([[0, 0], [5, 0]], [1, 1], "centers", id="empty"),
        pytest.param([[0, 0], [2, 0]], [1, 1], "centers", id="zero area (tangent)"),
        pytest.param([[0, 0], [2 - 1e-12, 0]], [1, 1], "centers", id="zero area (almost tangent)"),
        pytest.param([[0, 0], [1, 0]], [1, -1], "radii", id="negative radius"),
        pytest.param([[0, 0], [1, 0]], [1, 0], "radii", id="zero radius"),
        pytest.param([[0, 0], [1, 0]], [1, 1, 1], "radii", id="radii too long"),
        pytest.param([[0, 0], [1, 0]], [1, np.nan], "radii", id="radius NaN"),
        pytest.param([[0, 0], [np.inf, 0]], [1, 1], "centers", id="center inf"),
        pytest.param([[0, 0, 0], [1, 0, 0]], [1, 1], "centers", id="centers wrong width"),
        pytest.param(np.zeros((0, 2)), np.zeros(0), "centers", id="no discs"),
        pytest.param(np.zeros((17, 2)) + np.arange(17)[:, None] * 1e-3, np.ones(17), "centers", id="too many"),
    ],
)
def test_disc_intersection_validate(centers, radii, name):
    with raises_naming(name):
        DiscIntersection(np.asarray(centers, dtype=float), np.asarray(radii, dtype=float))


@pytest.mark.parametrize(
    "centers, radii, kept",
    [
        pytest.param([[0, 0], [0.1, 0]], [1, 2], [0], id="the issue's example: a bigger disc around the first"),
        pytest.param([[0, 0], [0.1, 0]], [1, 3], [0], id="redundant big disc"),
        pytest.param([[0, 0.3], [0, 0.3], [0, -0.3]], [1, 1, 1], [0, 2], id="same disc twice"),
        pytest.param(np.vstack([_c3, [[0, 0]]]), [1.3, 1.3, 1.3, 5.0], [0, 1, 2], id="redundant 4th disc"),
        pytest.param(
            # the third disc passes exactly through the lens' two corners and contains the lens: it touches
            # the set at its corners only (it owns no arc)
            [[-0.5, 0], [0.5, 0], [0, 0]], [1, 1, math.sqrt(0.75)], [0, 1], id="redundant disc touching at corners only"),
        pytest.param([[5, 0], [0, 0], [0.2, 0.1]], [6, 1, 3], [1], id="first and last redundant"),
    ],
)
def test_redundant_discs_are_dropped(centers, radii, kept):
    """A disc containing the intersection of the others is accepted and dropped: the shape is the
    intersection of the others (same support function everywhere, same distances)."""
    c, r = np.asarray(centers, dtype=float), np.asarray(radii, dtype=float)
    D = DiscIntersection(c, r)
    ref = DiscIntersection(c[kept], r[kept])
    assert D.dropped == tuple(i for i in range(len(r)) if i not in kept)
    assert np.array_equal(D.centers, c[kept]) and np.array_equal(D.radii, r[kept]) and D.num_constraints == len(kept)
    for t in np.linspace(-np.pi, np.pi, 97):
        u = np.array([np.cos(t), np.sin(t)])
        np.testing.assert_allclose(D.support_body(u), ref.support_body(u), atol=1e-12)
    from convex_nav.distance import min_distance

    E = Ellipse(0.4, 0.2)
    for t in np.linspace(-np.pi, np.pi, 13):
        x = np.array([4 * np.cos(t), 4 * np.sin(t), t])
        a, b = min_distance(D, np.zeros(3), E, x), min_distance(ref, np.zeros(3), E, x)
        assert a.distance == b.distance and np.array_equal(a.multipliers_a, b.multipliers_a)


def test_limits_64_vertices_16_discs():
    """The packed rows hold polygons of up to 64 vertices and intersections of up to 16 discs."""
    P = ConvexPolygon.regular(64, 1.0)
    assert P.num_constraints == 64 and P.packed()[1] == 64
    t = 2 * np.pi * np.arange(16) / 16
    D = DiscIntersection(-0.9 * np.stack([np.cos(t), np.sin(t)], axis=1), np.ones(16))
    assert D.num_constraints == 16 and D.dropped == () and D.corners.shape == (16, 2)
    # every corner on its two circles, in counter-clockwise order
    for (i, j), p in zip(D.corner_discs, D.corners):
        assert abs(np.linalg.norm(p - D.centers[i]) - 1.0) <= 1e-12 and abs(np.linalg.norm(p - D.centers[j]) - 1.0) <= 1e-12
    ang = np.unwrap(np.arctan2(D.corners[:, 1], D.corners[:, 0]))
    assert np.all(np.diff(ang) > 0)


def test_as_pose_validates():
    assert np.array_equal(as_pose([1, 2, 3]), [1.0, 2.0, 3.0])
    for bad in ([1, 2], [1, 2, 3, 4], [[1, 2, 3]], [1, np.nan, 0], [np.inf, 0, 0], "abc"):
        with raises_naming("pose"):
            as_pose(bad)
    S = Ellipse(1.0, 1.0)
    with raises_naming("pose"):
        S.constraints([0.0, np.nan, 0.0], [0.0, 0.0])
    with raises_naming("z"):
        S.constraints([0.0, 0.0, 0.0], [0.0, np.inf])
    with raises_naming("z"):
        S.grad_z([0.0, 0.0, 0.0], [0.0, 0.0, 0.0])
    with raises_naming("direction"):
        S.support([0.0, 0.0, 0.0], [np.nan, 1.0])


# ================================================================================================
# Immutability
# ================================================================================================


def _examples():
    return [
        ConvexPolygon(SQUARE),
        Ellipse(1.0, 2.0),
        Superellipse(1.5, 1.0, 4),
        DiscIntersection(np.array([[0.0, 0.5], [0.0, -0.5]]), np.array([1.0, 1.0])),
    ]


@pytest.mark.parametrize("shape", _examples(), ids=lambda s: type(s).__name__)
def test_frozen(shape):
    for f in dataclasses.fields(shape):
        with pytest.raises(dataclasses.FrozenInstanceError):
            setattr(shape, f.name, getattr(shape, f.name))
    with pytest.raises(dataclasses.FrozenInstanceError):
        shape.something_new = 1
    for f in dataclasses.fields(shape):
        v = getattr(shape, f.name)
        if isinstance(v, np.ndarray):
            assert not v.flags.writeable, f.name
            with pytest.raises(ValueError):
                v.flat[0] = 42.0


@pytest.mark.parametrize("shape", _examples(), ids=lambda s: type(s).__name__)
def test_packed_row_cannot_corrupt_the_shape(shape):
    """The cached kernel row must not be writable through the returned array (or must be a copy)."""
    kind, count, row = shape.packed()
    before = row.copy()
    try:
        row[:] = 123.0
    except ValueError:
        pass
    assert np.array_equal(shape.packed()[2], before)


def test_inputs_are_copied():
    v = SQUARE.copy()
    P = ConvexPolygon(v)
    v[0] = [5.0, 5.0]
    assert P.area == pytest.approx(1.0)
    c, r = np.array([[0.0, 0.5], [0.0, -0.5]]), np.array([1.0, 1.0])
    D = DiscIntersection(c, r)
    c[0] = 100.0
    r[0] = 0.1
    assert np.array_equal(D.centers, [[0.0, 0.5], [0.0, -0.5]]) and np.array_equal(D.radii, [1.0, 1.0])
    g = P.grad_phi(np.zeros(2))
    g[:] = 0.0
    assert np.allclose(np.linalg.norm(P.normals, axis=1), 1.0)
    H = D.hess_phi(np.zeros(2))
    H[:] = 0.0
    assert np.allclose(D.hess_phi(np.zeros(2)), 2 * np.eye(2))


# ================================================================================================
# World-frame derivatives against central finite differences
# ================================================================================================


@dataclasses.dataclass(frozen=True)
class FiniteDifference:
    """A central-difference Jacobian ``value[..., m] = d f / d x_m`` and an absolute bound ``error`` of its
    own error, per entry. Truncation: the same difference with step ``2 h`` has 4 times the error
    ``c h^2 f'''(x)``, so ``|D(2h) - D(h)|`` measures 3 times it (it scales with the step squared and the
    shape's third derivative); rounding: ``~ eps |f| / h``."""

    value: np.ndarray
    error: np.ndarray

    def transpose(self, axes: tuple[int, ...]) -> FiniteDifference:
        return FiniteDifference(np.transpose(self.value, axes), np.transpose(self.error, axes))


def fd(f, x: np.ndarray, h) -> FiniteDifference:
    """Central differences of ``f`` at ``x`` with step ``h`` (a number, or one step per component of x)."""
    steps = np.broadcast_to(np.asarray(h, dtype=float), x.shape)
    cols, errs = [], []
    for m in range(x.size):
        e = np.zeros_like(x)
        e[m] = steps[m]
        fp, fm, f2p, f2m = (np.asarray(f(x + k * e), dtype=float) for k in (1, -1, 2, -2))
        d1 = (fp - fm) / (2 * steps[m])
        d2 = (f2p - f2m) / (4 * steps[m])
        size = np.maximum.reduce([np.abs(fp), np.abs(fm), np.abs(f2p), np.abs(f2m)])
        cols.append(d1)
        errs.append(np.abs(d2 - d1) + 16 * np.finfo(float).eps * size / steps[m])
    return FiniteDifference(np.stack(cols, axis=-1), np.stack(errs, axis=-1))


def assert_close(analytic, numeric: FiniteDifference, rtol=1e-6):
    """Every entry of ``analytic`` equals the finite difference to ``rtol`` of the largest entry, or
    within twice the difference's own error bound: the absolute floor where everything is tiny (at a
    superellipse's centre the Hessian is 0 and its central difference ``4 h^2 / a^4`` is pure
    truncation)."""
    analytic, value = np.asarray(analytic), numeric.value
    mag = max(float(np.max(np.abs(value))), float(np.max(np.abs(analytic))))
    err = np.abs(analytic - value)
    bound = rtol * mag + 2 * numeric.error
    assert np.all(err <= bound), (f"max error {err.max():.3e} vs magnitude {mag:.3e}; worst entry error "
                                  f"{err.flat[np.argmax(err - bound)]:.3e} > bound {bound.flat[np.argmax(err - bound)]:.3e}")


derivative_shapes = st.one_of(
    convex_polygons(),
    ellipses(),
    superellipses(ps=(4,)),
    superellipses(ps=(6,)),
    superellipses(ps=(8,)),
    disc_intersections(),
)


@given(derivative_shapes, poses(), _fracs)
@example(Superellipse(1.0, 1.0, 4), np.zeros(3), np.full((3, 2), 0.5))  # z at the centre: H = 0, FD = 4 h^2
@settings(max_examples=120, deadline=None)
def test_world_derivatives_match_finite_differences(shape, pose, fracs):
    L = shape_scale(shape)
    hz = 1e-5 * L
    for z in world_points_near(shape, pose, fracs):
        # constraint values consistent with the body-frame definition A_k = phi_k(R^T (z - p))
        b = rotation(pose[2]).T @ (z - pose[:2])
        assert np.allclose(shape.constraints(pose, z), shape.phi(b), rtol=1e-12, atol=1e-12)
        r = shape.num_constraints
        g = shape.grad_z(pose, z)
        H = shape.hess_z(pose, z)
        gx = shape.grad_x(pose, z)
        gxz = shape.grad_x_grad_z(pose, z)
        assert g.shape == (r, 2) and H.shape == (r, 2, 2) and gx.shape == (r, 3) and gxz.shape == (r, 3, 2)
        assert_close(g, fd(lambda zz: shape.constraints(pose, zz), z, hz))
        assert_close(H, fd(lambda zz: shape.grad_z(pose, zz), z, hz))
        assert np.allclose(H, np.transpose(H, (0, 2, 1)), atol=1e-12 * max(1.0, np.abs(H).max()))
        # pose: mixed units (p in length, theta in radians) -> one step per component
        hx = (hz, hz, 1e-6)
        assert_close(gx, fd(lambda xx: shape.constraints(xx, z), pose, hx))
        # grad_x_grad_z[k, m, i] = d/dx_m (grad_z A_k)_i
        assert_close(gxz, fd(lambda xx: shape.grad_z(xx, z), pose, hx).transpose((0, 2, 1)))


@given(convex_polygons(scale=None), poses(), _fracs)
@MEDIUM
def test_polygon_world_halfspaces_and_derivatives(P, pose, fracs):
    L = shape_scale(P)
    A, b = P.A(pose), P.b(pose)
    assert A.shape == (P.num_constraints, 2) and b.shape == (P.num_constraints,)
    for z in world_points_near(P, pose, fracs):
        assert np.allclose(A @ z - b, P.constraints(pose, z), rtol=1e-12, atol=1e-12 * L)
        assert np.allclose(A, P.grad_z(pose, z), atol=1e-14)
    # world vertices satisfy two rows with equality, all others strictly
    Vw = P.vertices @ rotation(pose[2]).T + pose[:2]
    res = Vw @ A.T - b
    assert np.all(res <= 1e-12 * max(L, np.abs(pose[:2]).max(initial=1.0)))
    assert np.all(np.sum(np.abs(res) <= 1e-9 * max(L, 1.0) * 10, axis=1) >= 2)
    h = (1e-5 * L, 1e-5 * L, 1e-6)
    dA = P.dA_dx(pose)
    db = P.db_dx(pose)
    assert dA.shape == (P.num_constraints, 2, 3) and db.shape == (P.num_constraints, 3)
    assert_close(dA, fd(P.A, pose, h))
    assert_close(db, fd(P.b, pose, h))


@given(superellipses(ps=(4, 6)), poses(), st.sampled_from([0, 1]), st.sampled_from([-1.0, 1.0]))
@FAST
def test_superellipse_tip_derivatives(S, pose, axis, sign):
    """At the axis tips of p >= 4 the Hessian is singular; the derivatives must still be exact."""
    tip = np.zeros(2)
    tip[axis] = sign * (S.a if axis == 0 else S.b)
    z = rotation(pose[2]) @ tip + pose[:2]
    assert S.constraints(pose, z) == pytest.approx([0.0], abs=1e-12)
    H = S.hess_phi(tip)[0]
    assert H[1 - axis, 1 - axis] == 0.0  # the singular direction (tangent to the flat tip)
    L = max(S.a, S.b)
    assert_close(S.grad_z(pose, z), fd(lambda zz: S.constraints(pose, zz), z, 1e-5 * L))
    assert_close(S.hess_z(pose, z), fd(lambda zz: S.grad_z(pose, zz), z, 1e-5 * L), rtol=1e-5)


# ================================================================================================
# Bounding radius, support points, boundary, area
# ================================================================================================


@given(st.one_of(any_shapes(), superellipses(ps=(4, 6, 8, 12))))
@MEDIUM
def test_bounding_radius_bounds_dense_sample(shape):
    pts = dense_boundary(shape, 40000)
    rmax = float(np.max(np.linalg.norm(pts, axis=1)))
    assert np.isfinite(shape.bounding_radius)
    assert shape.bounding_radius >= rmax * (1 - 1e-14)
    assert shape.bounding_radius <= rmax * (1 + 1e-6)  # and it is tight (it is a broad phase bound)


@pytest.mark.parametrize("scale", SCALES)
def test_bounding_radius_scales(scale):
    for S in (
        Superellipse(1.5 * scale, scale, 4),
        Superellipse(2 * scale, scale, 6),
        DiscIntersection(scale * np.array([[0.0, 0.55], [0.0, -0.55]]), scale * np.array([1.0, 1.0])),
    ):
        rmax = float(np.max(np.linalg.norm(dense_boundary(S, 40000), axis=1)))
        assert rmax * (1 - 1e-14) <= S.bounding_radius <= rmax * (1 + 1e-6)


@given(any_shapes(), poses(), unit_vectors())
@MEDIUM
def test_support_maximises_over_dense_sample(shape, pose, d):
    s = shape.support(pose, d)
    L = shape_scale(shape)
    pts = dense_boundary(shape, 40000) @ rotation(pose[2]).T + pose[:2]
    best = float(np.max(pts @ d))
    assert np.all(shape.constraints(pose, s) <= 1e-9 * max(1.0, np.abs(shape.constraints(pose, pose[:2])).max()))
    assert float(s @ d) >= best - 1e-12 * (L + np.abs(pose[:2]).sum())
    assert float(s @ d) <= best + 1e-6 * L  # a dense sample comes within O(step^2) of the max


@pytest.mark.parametrize("shape", _examples(), ids=lambda s: type(s).__name__)
def test_support_unscaled_direction_and_axis_tips(shape):
    pose = np.array([0.3, -0.2, 0.7])
    for d in ([1.0, 0.0], [0.0, -1.0], [3.0, 4.0], [1e-6, 0.0]):
        d = np.array(d)
        s1, s2 = shape.support(pose, d), shape.support(pose, d / np.linalg.norm(d))
        assert np.all(np.isfinite(s1))
        assert float(s1 @ d) == pytest.approx(float(s2 @ d), rel=1e-12, abs=1e-15)


def test_superellipse_support_tips():
    S = Superellipse(1.5, 1.0, 4)
    assert np.allclose(S.support_body([1.0, 0.0]), [1.5, 0.0])
    assert np.allclose(S.support_body([0.0, -2.0]), [0.0, -1.0])


@given(any_shapes(), poses())
@FAST
def test_boundary_on_boundary_and_ccw(shape, pose):
    B = shape.world_boundary(pose, 256)
    vals = np.array([np.max(shape.constraints(pose, z)) for z in B])
    assert np.all(np.abs(vals) <= 1e-9)
    x, y = B[:, 0], B[:, 1]
    assert 0.5 * (np.dot(x, np.roll(y, -1)) - np.dot(y, np.roll(x, -1))) > 0


@given(ellipses(), superellipses())
@FAST
def test_area_closed_forms(E, S):
    assert E.area == pytest.approx(math.pi * E.a * E.b, rel=2e-6)
    p = S.p
    exact = 4 * S.a * S.b * math.gamma(1 + 1 / p) ** 2 / math.gamma(1 + 2 / p)
    assert S.area == pytest.approx(exact, rel=2e-6)


def test_area_single_disc_and_lens():
    D = DiscIntersection(np.array([[0.2, -0.1]]), np.array([1.5]))
    assert D.area == pytest.approx(math.pi * 1.5**2, rel=2e-6)
    # lens of two unit discs at distance d: 2 r^2 acos(d/2r) - (d/2) sqrt(4r^2 - d^2)
    dd = 1.1
    L2 = DiscIntersection(np.array([[0.0, dd / 2], [0.0, -dd / 2]]), np.array([1.0, 1.0]))
    assert L2.area == pytest.approx(2 * math.acos(dd / 2) - dd / 2 * math.sqrt(4 - dd * dd), rel=2e-6)
    assert len(L2.corners) == 2
    assert np.allclose(sorted(L2.corners[:, 0]), [-math.sqrt(1 - dd * dd / 4), math.sqrt(1 - dd * dd / 4)])


@given(disc_intersections(min_k=2))
@FAST
def test_disc_corners_are_on_two_circles(D):
    for p, (i, j) in zip(D.corners, D.corner_discs):
        phi = D.phi(p)
        assert abs(phi[i]) <= 1e-9 * D.radii[i] ** 2 and abs(phi[j]) <= 1e-9 * D.radii[j] ** 2
        assert np.all(phi <= 1e-9 * D.radii**2)


@given(any_shapes(), poses(), _fracs)
@FAST
def test_contains_matches_constraints(shape, pose, fracs):
    for z in world_points_near(shape, pose, fracs):
        assert shape.contains(pose, z) == bool(np.all(shape.constraints(pose, z) <= 0.0))
    assert shape.contains(pose, shape.support(pose, np.array([1.0, 0.3])), tol=1e-9)


@pytest.mark.parametrize("shape", _examples(), ids=lambda s: type(s).__name__)
def test_support_zero_direction_is_a_point_of_the_shape(shape):
    """Every point maximises 0 . z; the answer must still be a (finite) point of the shape."""
    pose = np.array([0.3, -0.2, 0.7])
    s = shape.support(pose, np.zeros(2))
    assert np.all(np.isfinite(s))
    assert shape.contains(pose, s, tol=1e-9)
