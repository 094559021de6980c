"""The distance core's kinds (convex_nav.kinds): each module has the four kernels the narrow phase asks of a
shape and its kind code; every Shape class packs to one of those codes; the dispatchers of
convex_nav._kernels give each kind's own kernels' answers."""

from __future__ import annotations

import numpy as np

from convex_nav import _kernels as K
from convex_nav import _layout as L
from convex_nav.geometry import ConvexPolygon, DiscIntersection, Ellipse, Superellipse
from convex_nav.kinds import discs, polygon, superellipse

KINDS = (polygon, superellipse, discs)
SHAPES = {polygon: ConvexPolygon.regular(5, 1.0), superellipse: Superellipse(1.0, 0.6, 4),
          discs: DiscIntersection(np.array([[0.0, 0.4], [0.0, -0.4]]), np.array([1.0, 1.0]))}


def test_each_kind_has_the_four_kernels_and_a_distinct_code():
    for mod in KINDS:
        for name in ("support", "gradient", "constraints", "multipliers"):
            assert callable(getattr(mod, name)), (mod.__name__, name)
    assert sorted(m.KIND for m in KINDS) == sorted({L.KIND_POLYGON, L.KIND_SUPERELLIPSE, L.KIND_DISCS})
    for shape, mod in ((ConvexPolygon.rectangle(1.0, 2.0), polygon), (Ellipse(1.0, 0.5), superellipse),
                       (Superellipse(1.0, 0.5, 6), superellipse), (SHAPES[discs], discs)):
        assert shape.packed()[0] == mod.KIND


def test_dispatch_returns_the_kinds_own_support_points():
    """``support_body`` (the dispatcher the narrow phase and the shield call) against the Python reference of
    each shape, over directions of every length (the dispatcher scales them)."""
    for shape in SHAPES.values():
        kind, cnt, row = shape.kernel_data
        for t in np.linspace(-np.pi, np.pi, 25):
            for length in (1e-3, 1.0, 1e3):
                vx, vy, _f, _rho = K.support_body(kind, cnt, row, length * np.cos(t), length * np.sin(t))
                ref = shape.support_body(np.array([np.cos(t), np.sin(t)]))
                np.testing.assert_allclose([vx, vy], ref, rtol=1e-12, atol=1e-12)


def test_bit_check_flags_a_change_and_passes_the_same_outputs():
    """benchmarks.bits (the check a refactor of the distance core is held to, against the outputs saved in the
    checkout before it): its outputs are the same bits on a second run (deterministic), finite where a pair is
    computed, and a one-ulp change or a zero's sign is reported."""
    from benchmarks.bits import compare, outputs

    a, b = outputs(), outputs()
    assert all(v == "same" for v in compare(a, b).values())
    assert np.isfinite(a["out_0.0_cold"][:, K.O_DIST]).all() and np.isfinite(a["support"][..., :2]).all()
    changed = dict(b)
    changed["out_0.0_cold"] = b["out_0.0_cold"].copy()
    changed["out_0.0_cold"][17, K.O_DIST] = np.nextafter(changed["out_0.0_cold"][17, K.O_DIST], np.inf)
    rep = compare(a, changed)
    assert rep["out_0.0_cold"].startswith("differs") and rep["lam_a_0.0_cold"] == "same"
    signed = {"z": np.array([0.0, 1.0])}
    assert compare(signed, {"z": np.array([-0.0, 1.0])})["z"].startswith("differs")  # bits, not values
