"""Overlapped starts separate for every model pair the shield accepts, never deeper than at the start
(audited independently over every period): the filter's recovery stage drives a stalled unicycle straight
within the relaxed QP's own rows, where the relaxed QP's answer alone would hold it forever."""

from __future__ import annotations

import numpy as np
import pytest

from convex_nav.distance import min_distance
from convex_nav.dynamics import Integrator, Unicycle, wrap_angle
from convex_nav.geometry import ConvexPolygon, DiscIntersection, Ellipse, Superellipse
from convex_nav.period import world_period_bound
from shields import NCBFFilter, ShieldConfig


AUDIT_TOL = 1e-4
"""The audit's tolerance (m): certified never deeper than the sample by more than this over the period."""


def _signed(A, B, X):
    r = min_distance(A, X[0], B, X[1])
    return -r.penetration if r.intersecting else r.distance


def _push_in(dyn, X):
    """Each robot at full speed towards the other (unicycles turning towards it)."""
    U = np.zeros((2, 3))
    d = X[1, :2] - X[0, :2]
    for i, sg in ((0, 1.0), (1, -1.0)):
        e = sg * d
        if isinstance(dyn[i], Unicycle):
            a = float(wrap_angle(np.arctan2(e[1], e[0]) - X[i, 2]))
            U[i, :2] = [2.0 * np.cos(a), np.clip(2.0 * a, -1.0, 1.0)]
        else:
            U[i, :2] = 2.0 * e / max(np.hypot(*e), 1e-9)
    return U


def _run(A, B, dyn, X, steps=300, recovery=True, audit=True):
    filt = NCBFFilter([A, B], dyn, config=ShieldConfig(margin=0.1, dt=0.1))
    if not recovery:
        filt.RECOVERY_SPEEDS = ()
    s0 = _signed(A, B, X)
    deepest, separated, statuses = s0, None, set()
    for t in range(steps):
        s_now = _signed(A, B, X)
        us, rep = filt.certify(X, _push_in(dyn, X)[:, : filt.m_max])
        statuses.add(rep.status)
        if audit and s_now < 0.0:  # an independent certificate over the whole period: never deeper than now
            b = world_period_bound([A, B], dyn, X, us, 0.1, threshold=s_now - AUDIT_TOL)
            assert b.lower.min() > s_now - AUDIT_TOL, (rep.status, s_now, b.lower)
        X = np.stack([d.step_batch(X[i: i + 1], us[i: i + 1, : d.input_dim], 0.1)[0] for i, d in enumerate(dyn)])
        s = _signed(A, B, X)
        deepest = min(deepest, s)
        if s >= 0.0 and separated is None:
            separated = t
    return s0, deepest, separated, statuses


def test_the_reported_unicycle_pair_separates():
    A = Superellipse(1.2443365183546964, 0.7598320142972084, 4)
    B = Ellipse(0.6405971351832044, 0.4120394848891977)
    X = np.array([[0.0, 0.0, -1.9289368510810219], [0.6911844001595027, 0.10553137054331074, -1.8673368006799804]])
    s0, deepest, separated, statuses = _run(A, B, [Unicycle(), Unicycle()], X.copy(), steps=150, recovery=False)
    assert separated is None and statuses == {"relaxed"}  # the relaxed QP alone: held forever (audit: 150 periods)
    s0, deepest, separated, statuses = _run(A, B, [Unicycle(), Unicycle()], X.copy(), steps=150)
    assert separated is not None and separated < 40 and "recovering" in statuses
    assert deepest >= s0 - 1e-9


def _shape(rng, k):
    s = rng.uniform(0.4, 1.3)
    if k == 0:
        return ConvexPolygon.regular(int(rng.integers(3, 7)), s)
    if k == 1:
        return Ellipse(s, s * rng.uniform(0.4, 1.0))
    if k == 2:
        return Superellipse(s, s * rng.uniform(0.4, 1.0), int(rng.choice([4, 6])))
    return DiscIntersection(np.array([[0.0, 0.5 * s], [0.0, -0.5 * s]]), np.array([s, s]))


def _cases(side_by_side: bool, count: int, seed: int):
    rng = np.random.default_rng(seed)
    models = [(Integrator(), Integrator()), (Integrator(), Unicycle()), (Unicycle(), Integrator()),
              (Unicycle(), Unicycle())]
    for c in range(count):
        A, B = _shape(rng, c % 4), _shape(rng, (c // 4) % 4)
        dyn = list(models[3] if side_by_side else models[(c // 16 + c) % 4])
        while True:
            if side_by_side:  # nearly parallel, overlapping across their headings: the hard case
                th = rng.uniform(-np.pi, np.pi)
                off = rng.uniform(0.2, 1.0) * rng.choice([-1.0, 1.0])
                p = off * np.array([-np.sin(th), np.cos(th)]) + rng.uniform(-0.2, 0.2) * np.array([np.cos(th), np.sin(th)])
                X = np.array([[0.0, 0.0, th], [p[0], p[1], th + rng.uniform(-0.1, 0.1)]])
            else:
                X = np.array([[0.0, 0.0, rng.uniform(-np.pi, np.pi)], [*rng.uniform(-0.8, 0.8, 2), rng.uniform(-np.pi, np.pi)]])
            if min_distance(A, X[0], B, X[1]).intersecting:
                break
        yield A, B, dyn, X


@pytest.mark.slow
@pytest.mark.parametrize("side_by_side, count, seed", [(True, 40, 0), (False, 32, 1)])
def test_overlapped_starts_separate_never_deeper(side_by_side, count, seed):
    stuck_without = 0
    for A, B, dyn, X in _cases(side_by_side, count, seed):
        s0, deepest, separated, _ = _run(A, B, dyn, X.copy(), steps=300)
        assert separated is not None, (A, B, dyn, X)
        assert deepest >= s0 - 1e-9, (A, B, dyn, X)
        if side_by_side:
            stuck_without += _run(A, B, dyn, X.copy(), steps=120, recovery=False, audit=False)[2] is None
    if side_by_side:
        assert stuck_without >= count // 5  # the cases are hard: the relaxed QP alone holds many of them


def test_recovery_never_drives_through_a_deeper_overlap():
    """A small unicycle inside a large disc pinned against a wall: driving straight through the big disc's
    centre would end less deep than it starts but pass deeper mid-period; the rows forbid it, and the
    period, audited independently, never gets deeper."""
    A = DiscIntersection(np.zeros((1, 2)), np.array([0.3]))
    B = DiscIntersection(np.zeros((1, 2)), np.array([2.0]))
    wall = ConvexPolygon.rectangle(0.4, 10.0)
    dyn = [Unicycle(v_min=0.0), Integrator()]
    for offset in (0.09, 0.10):
        X = np.array([[0.0, 0.0, 0.0], [offset, 0.0, 0.0]])
        filt = NCBFFilter([A, B], dyn, [wall], [[2.42, 0.0, 0.0]], ShieldConfig(margin=0.1, dt=0.1, alpha=5.0))
        for _ in range(5):
            s_now = _signed(A, B, X)
            us, rep = filt.certify(X, np.zeros((2, 3)))
            b = world_period_bound([A, B], dyn, X, us, 0.1, [wall], [[2.42, 0.0, 0.0]], pairs=[[0, 1]],
                                   threshold=s_now - 1e-4)
            assert b.lower.min() > s_now - 1e-4, (offset, rep.status, us)
            assert rep.status != "recovering" or np.any(us)  # never a recovery that stands still
            X = np.stack([d.step_batch(X[i: i + 1], us[i: i + 1, : d.input_dim], 0.1)[0] for i, d in enumerate(dyn)])
