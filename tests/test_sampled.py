"""The sampled-data formulation (``shields.sampled``, the default) and the certified period bound
(``convex_nav.period``).

* soundness: for random shapes (every class), poses from deep overlap to far apart, both models with
  random bounds, any input in the box (corners included) and control periods up to 2 s, the rows' bound
  of the signed distance over the period never exceeds the exact distance at 201 instants of the period;
* the rows' linear part is the derivative of the separation along the fixed direction (central
  differences of independent support functions), and every remainder bound holds on a dense grid;
* ``world_period_bound``: closed forms, dense sampling, bad input;
* the states of the issue that the continuous-time rows let collide, the liveness cases, margin 0,
  worlds that start overlapped, large dt.
"""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

import convex_nav
from agents.nominal import Proportional, StraightLine
from convex_nav.distance import DistanceBatch
from convex_nav.dynamics import Integrator, Unicycle
from convex_nav.geometry import ConvexPolygon, DiscIntersection, Ellipse, Superellipse, rotation
from convex_nav.period import period_bound, world_period_bound
from shields import CircleCBFShield, NCBFShield, NoShield
from shields._sampled import SUBDIVIDE, _vertex_remainder, remainder
from shields.ncbf import NCBFFilter, ShieldConfig

# --------------------------------------------------------------------------------------------------
# strategies
# --------------------------------------------------------------------------------------------------
lengths = st.floats(0.2, 2.0)


@st.composite
def shapes(draw, polygon_only: bool = False):
    kind = draw(st.sampled_from(["ngon", "rect"] if polygon_only else ["ngon", "rect", "ellipse", "super", "discs"]))
    if kind == "ngon":
        return ConvexPolygon.regular(draw(st.integers(3, 9)), draw(lengths), draw(st.floats(0.0, 6.3)))
    if kind == "rect":
        return ConvexPolygon.rectangle(draw(st.floats(0.1, 3.0)), draw(st.floats(0.1, 1.5)))
    if kind == "ellipse":
        return Ellipse(draw(lengths), draw(lengths))
    if kind == "super":
        return Superellipse(draw(lengths), draw(lengths), draw(st.sampled_from([4, 6, 8])))
    return DiscIntersection([[0.0, 0.0], [draw(st.floats(0.2, 0.8)), draw(st.floats(-0.2, 0.2))]],
                            [1.0, draw(st.floats(0.8, 1.2))])


@st.composite
def models(draw):
    v, w = draw(st.floats(0.3, 4.0)), draw(st.floats(0.1, 4.0))
    if draw(st.booleans()):
        return Integrator(v_max=v, omega_max=w)
    return Unicycle(v_max=v, omega_max=w, v_min=draw(st.sampled_from([None, 0.0, -0.5 * v])))


def signed(batch: DistanceBatch, X: np.ndarray) -> float:
    r = batch.compute(X, np.array([[0, 1]]), copy=True)
    return float(-r.penetration[0] if r.intersecting[0] else r.distance[0])


def place(A, B, xa, theta_b, ang, gap):
    """Pose of B along direction ``ang`` from A at signed distance ``gap`` (bisection on the offset)."""
    batch = DistanceBatch([A, B])
    e = np.array([np.cos(ang), np.sin(ang)])
    lo, hi = 0.0, A.bounding_radius + B.bounding_radius + abs(gap) + 1.0
    xb = np.array([0.0, 0.0, theta_b])
    for _ in range(70):
        mid = 0.5 * (lo + hi)
        xb[:2] = xa[:2] + mid * e
        if signed(batch, np.stack([xa, xb])) < gap:
            lo = mid
        else:
            hi = mid
    xb[:2] = xa[:2] + hi * e
    return xb


def pair_setup(A, B, da, db, obstacle, xa, xb, dt, margin):
    cfg = ShieldConfig(dt=dt, margin=margin, radius=1e3)
    if obstacle:
        return NCBFFilter([A], [da], [B], xb[None], config=cfg), xa[None], [da]
    return NCBFFilter([A, B], [da, db], config=cfg), np.stack([xa, xb]), [da, db]


def dense_min(filt, X, U, dyns, dt, obstacle_pose=None, num=201):
    shapes_ = list(filt.shapes) + list(filt.obstacles)
    batch = DistanceBatch(shapes_)
    best = np.inf
    for t in np.linspace(0.0, dt, num):
        Xt = np.array([d.step(X[i], U[i, : d.input_dim], t) if t > 0 else X[i] for i, d in enumerate(dyns)])
        allX = Xt if obstacle_pose is None else np.vstack([Xt, obstacle_pose[None]])
        best = min(best, signed(batch, allX))
    return best


# --------------------------------------------------------------------------------------------------
# soundness of the rows
# --------------------------------------------------------------------------------------------------
@given(A=shapes(), B=shapes(), da=models(), db=models(), obstacle=st.booleans(),
       ta=st.floats(-np.pi, np.pi), tb=st.floats(-np.pi, np.pi), ang=st.floats(-np.pi, np.pi),
       gap=st.one_of(st.floats(-0.3, 0.0), st.floats(0.0, 0.05), st.floats(0.05, 1.0)),
       dt=st.one_of(st.sampled_from([0.05, 0.1, 0.2]), st.floats(0.01, 2.0)),
       frac=st.lists(st.one_of(st.sampled_from([0.0, 1.0]), st.floats(0.0, 1.0)), min_size=6, max_size=6),
       margin=st.sampled_from([0.0, 0.01, 0.1]))
@settings(max_examples=150, deadline=None)
def test_rows_bound_the_signed_distance_over_the_whole_period(A, B, da, db, obstacle, ta, tb, ang, gap, dt, frac,
                                                              margin):
    if obstacle and not isinstance(B, ConvexPolygon):
        B = ConvexPolygon.rectangle(1.0 + abs(tb), 0.5 + abs(ta) / 2)
    xa = np.array([0.3, -0.2, ta])
    xb = place(A, B, xa, tb, ang, gap)
    filt, X, dyns = pair_setup(A, B, da, db, obstacle, xa, xb, dt, margin)
    st_ = filt.formulation.step(X, *filt.drift_and_input(X))
    assert st_.blocks is not None
    u = filt.u_low + np.asarray(frac[: filt.n_u]) * (filt.u_high - filt.u_low)
    bound = float(st_.blocks.period_bound(u)[0])
    assert np.isfinite(bound)
    U = filt._unstack(u)
    exact = dense_min(filt, X, U, dyns, dt, xb if obstacle else None)
    assert bound <= exact + 1e-12 * (1.0 + abs(exact)), (bound, exact)
    # at the sample the bound is the signed distance itself (the rows start at g0 >= s_k = g0 at the support)
    s0 = signed(DistanceBatch(list(filt.shapes) + list(filt.obstacles)),
                np.vstack([X, xb[None]]) if obstacle else X)
    assert bound <= s0 + 1e-12


def test_rows_hold_through_the_step_map_in_closed_loop_and_never_drop_below_the_target():
    """Closed loop of the issue's smallest case (superellipse integrator against a wall, rotating and
    pushing in): the safe input keeps the exact distance above min(s_k, T) at 201 instants of every period."""
    se, wall, wp = Superellipse(2, 1, 6), ConvexPolygon.rectangle(10, 1), np.array([0.0, -1.8172, 0.0])
    for dt in (0.05, 0.1, 0.2):
        f = NCBFFilter([se], [Integrator()], [wall], [wp], config=ShieldConfig(dt=dt))
        x = np.zeros((1, 3))
        worst = np.inf
        for _ in range(30):
            u, rep = f.certify(x, np.array([[0.0, -2.0, 1.0]]))
            assert rep.status == "solved"
            s_k = float(rep.pair_distance[0])
            gamma = 1 - np.exp(-dt)
            T = np.sqrt((1 - gamma) * s_k**2 + gamma * 0.1)
            lowest = dense_min(f, x, u, [Integrator()], dt, wp)
            assert lowest >= min(s_k, T) - 1e-9
            assert rep.period_bound[0] <= lowest + 1e-12
            worst = min(worst, lowest)
            x = Integrator().step(x[0], u[0], dt)[None]
        assert worst >= np.sqrt(0.1) - 1e-9  # the margin holds at every instant, not only at the samples


def test_continuous_time_rows_collide_in_the_same_case():
    """The same loop under the continuous-time envelope rows at the env's dt = 0.1 overlaps the wall
    (the reason the sampled formulation is the default; this test fails if that stops being true)."""
    se, wall, wp = Superellipse(2, 1, 6), ConvexPolygon.rectangle(10, 1), np.array([0.0, -1.8172, 0.0])
    f = NCBFFilter([se], [Integrator()], [wall], [wp], config=ShieldConfig(formulation="envelope"))
    x = np.zeros((1, 3))
    lowest = np.inf
    for _ in range(12):
        u, _ = f.certify(x, np.array([[0.0, -2.0, 1.0]]))
        lowest = min(lowest, dense_min(f, x, u, [Integrator()], 0.1, wp, num=11))
        x = Integrator().step(x[0], u[0], 0.1)[None]
    assert lowest < 0.0


# --------------------------------------------------------------------------------------------------
# derivatives and remainder bounds
# --------------------------------------------------------------------------------------------------
def support_value(shape, pose, d):
    return float(d @ shape.support(pose, d))


@given(shape=shapes(), pose=st.tuples(st.floats(-3, 3), st.floats(-3, 3), st.floats(-np.pi, np.pi)),
       ang=st.floats(-np.pi, np.pi), dmax=st.sampled_from([0.0, 0.05, 0.3]))
@settings(max_examples=80, deadline=None)
def test_features_support_values_and_rotation_derivative(shape, pose, ang, dmax):
    """Every feature's arm gives a value at most the support value (gap >= 0, 0 for the support point), and
    the support feature's first-order rotation term ``cross(arm, d)`` is the central difference of the
    world support function under a rotation of the body (geometry's support map, not the kernels')."""
    from shields._sampled import MAX_FEATURES, features

    x = np.array(pose)
    d = np.array([np.cos(ang), np.sin(ang)])
    kind, cnt, row = shape.packed()
    out = np.zeros((MAX_FEATURES, 5))
    nf = features(kind, cnt, row, x, d[0], d[1], dmax, out)
    sig = support_value(shape, x, d) - d @ x[:2]
    arms, gaps = out[:nf, :2], out[:nf, 2]
    np.testing.assert_allclose(arms @ d + gaps, sig, atol=1e-12 * (1 + abs(sig)))
    assert np.all(gaps >= 0) and np.min(gaps) == 0.0
    assert np.all(out[:nf, 3:5] >= 0) and (dmax > 0 or np.all(out[:nf, 3:5] == 0))
    crosses = arms[:, 0] * d[1] - arms[:, 1] * d[0]
    tie = gaps <= 1e-12 * (1 + abs(sig))
    h = 1e-6
    s0 = support_value(shape, x, d)
    sp, sm = support_value(shape, x + [0, 0, h], d), support_value(shape, x - [0, 0, h], d)
    tol = 1e-6 * (1 + shape.bounding_radius)
    if dmax == 0.0 and isinstance(shape, ConvexPolygon):
        return  # no rotation within the period: one support vertex stands for its face
    if np.any((gaps > 1e-12 * (1 + abs(sig))) & (gaps < 10 * h * (1 + shape.bounding_radius))):
        return  # a vertex switch within the difference step: the finite difference straddles a kink
    if not isinstance(shape, ConvexPolygon):
        # within h of a flat superellipse tip the derivative varies like angle^(1/(p-1)): not resolvable
        ends = []
        for sg in (-1.0, 1.0):
            v = rotation(sg * h) @ d
            a_s = shape.support(x, v) - x[:2]
            ends.append(a_s[0] * v[1] - a_s[1] * v[0])
        if abs(ends[1] - ends[0]) > 1e-4 * (1 + shape.bounding_radius):
            return
    if tie.sum() > 1:  # a polygon face: one-sided derivatives are the extremes over its vertices (Danskin)
        assert (sp - s0) / h == pytest.approx(crosses[tie].max(), rel=1e-4, abs=tol + 2 * h)
        assert (s0 - sm) / h == pytest.approx(crosses[tie].min(), rel=1e-4, abs=tol + 2 * h)
    else:
        assert crosses[np.argmin(gaps)] == pytest.approx((sp - sm) / (2 * h), rel=1e-4, abs=tol)


@given(A=shapes(), B=shapes(), da=models(), db=models(), ta=st.floats(-np.pi, np.pi), tb=st.floats(-np.pi, np.pi),
       ang=st.floats(-np.pi, np.pi), gap=st.floats(0.05, 1.0),
       frac=st.lists(st.floats(0.0, 1.0), min_size=6, max_size=6))
@settings(max_examples=60, deadline=None)
def test_translation_part_of_the_rows_is_the_derivative_of_the_fixed_direction_separation(A, B, da, db, ta, tb,
                                                                                          ang, gap, frac):
    """With the turn rates zeroed the support rows' value at dt, minus g0, is dt times the derivative of
    ``g(u; t) = -sigma_B(-u; t) - sigma_A(u; t)`` along the fixed direction (central differences of the
    environment's step map and geometry's support maps)."""
    xa = np.array([0.0, 0.0, ta])
    xb = place(A, B, xa, tb, ang, gap)
    dt = 0.1
    filt, X, dyns = pair_setup(A, B, da, db, False, xa, xb, dt, 0.1)
    blocks = filt.formulation.step(X, *filt.drift_and_input(X)).blocks
    u = filt.u_low + np.asarray(frac)[: filt.n_u] * (filt.u_high - filt.u_low)
    u[filt.u_offsets[1:] - 1] = 0.0  # the last input of each model is its turn rate
    U = filt._unstack(u)
    d = DistanceBatch([A, B]).compute(X, np.array([[0, 1]]), copy=True).direction[0]

    def g(t):
        Xt = [dyn.step_batch(X[i][None], U[i : i + 1, : dyn.input_dim], t)[0] for i, dyn in enumerate(dyns)]
        return -support_value(B, Xt[1], -d) - support_value(A, Xt[0], d)

    h = 1e-5
    fd = (g(h) - g(-h)) / (2 * h)
    support_rows = np.flatnonzero(blocks.lo >= blocks.lo.max() - 1e-12)  # g0 = s_k: the support features
    np.testing.assert_allclose((blocks.C @ u)[support_rows] / dt, fd, rtol=1e-6, atol=1e-7)


@given(shape=shapes(), theta=st.floats(-np.pi, np.pi), ang=st.floats(-np.pi, np.pi), dmax=st.floats(1e-3, 1.4),
       sgn=st.sampled_from([1.0, -1.0]))
@settings(max_examples=120, deadline=None)
def test_remainder_bound_holds_on_a_dense_grid(shape, theta, ang, dmax, sgn):
    """``psi(t) <= psi(0) + psi'(0) t + c t`` for all 0 < t <= dmax, with psi the support function in a
    body direction turned by -sgn t, ``c`` from :func:`shields._sampled.remainder`; and ``c`` is at most a
    sub-interval's chord above 1.6 times the dense supremum (it is a bound, not a guess, and not a loose
    one: 1.6 covers the flat tips of superellipses, where the support point runs fastest)."""
    kind, cnt, row = shape.packed()
    b = np.array([np.cos(ang), np.sin(ang)])
    a = shape.support_body(b)
    c = remainder(kind, cnt, row, b[0], b[1], a[0], a[1], dmax, sgn)
    psi0 = float(a @ b)
    d0 = sgn * float(a[0] * b[1] - a[1] * b[0])
    ts = np.linspace(0.0, dmax, 2001)[1:]
    ratio = []
    for t in ts:
        v = rotation(-sgn * t) @ b
        psi = float(v @ shape.support_body(v))
        ratio.append((psi - psi0 - d0 * t) / t)
    sup = max(ratio)
    assert sup <= c + 1e-12 * (1 + abs(c)), (sup, c)
    if not isinstance(shape, ConvexPolygon):  # (polygons get exact vertex rows; for them this is a fallback)
        assert c <= 1.6 * max(sup, 0.0) + 3.0 * shape.bounding_radius * dmax / SUBDIVIDE + 1e-9


@given(v=st.tuples(st.floats(-2, 2), st.floats(-2, 2)), ang=st.floats(-np.pi, np.pi), dmax=st.floats(1e-3, 8.0),
       sgn=st.sampled_from([1.0, -1.0]))
@settings(max_examples=100, deadline=None)
def test_vertex_remainder_is_the_sum_of_the_exact_term_suprema(v, ang, dmax, sgn):
    v = np.array(v)
    b = np.array([np.cos(ang), np.sin(ang)])
    vd, vc = float(v @ b), float(v[0] * b[1] - v[1] * b[0])
    c = _vertex_remainder(vd, vc, dmax, sgn)
    ts = np.linspace(0.0, dmax, 4001)[1:]
    total = [(float((rotation(sgn * t) @ v) @ b) - vd - sgn * vc * t) / t for t in ts]
    assert max(total) <= c + 1e-12  # a bound of the vertex's remainder ratio
    term1 = max(0.0, max(vd * (np.cos(ts) - 1) / ts))
    term2 = max(0.0, max(sgn * vc * (np.sin(ts) - ts) / ts))
    assert c == pytest.approx(term1 + term2, rel=1e-6, abs=1e-9)  # the grid's resolution


# --------------------------------------------------------------------------------------------------
# the certified period bound
# --------------------------------------------------------------------------------------------------
def test_period_bound_closed_form_head_on_discs():
    """Two unit discs 3 m apart, each at 1 m/s towards the other for 0.5 s: s(t) = 1 - 2t, min 0 at the
    end; the bound is a lower bound and within the refinement resolution of it."""
    disc = DiscIntersection([[0.0, 0.0]], [1.0])
    d = Integrator()
    lower = period_bound(disc, [0, 0, 0], disc, [3, 0, 0], 0.5, d, [1, 0, 0], d, [-1, 0, 0], threshold=0.5)
    assert lower <= 0.0 + 1e-12
    assert lower >= -1e-12  # s(t) = 1 - 2t >= 0 on the period, and the bound is exact at the sample t = dt
    # moving apart: the minimum is at the start; no refinement above the threshold 0, so the bound is the
    # first coarse interval's (s0 + s1 - V delta) / 2 with V = (1 + 1 * 3) + (1 + 1 * 2) (turning counts)
    apart = period_bound(disc, [0, 0, 0], disc, [3, 0, 0], 0.5, d, [-1, 0, 3], d, [1, 0, -2])
    assert apart == pytest.approx((1.0 + 1.125 - 7 * 0.5 / 8) / 2, abs=1e-12)


def test_period_bound_catches_a_pass_through_between_samples():
    """A disc crossing a thin wall entirely between two sub-samples: the exact samples on both sides are
    positive, the certified bound is not."""
    disc = DiscIntersection([[0.0, 0.0]], [0.1])
    wall = ConvexPolygon.rectangle(0.05, 4.0)
    lower = period_bound(disc, [-0.5, 0, 0], wall, [0, 0, 0], 0.1, Integrator(v_max=20.0), [10.0, 0, 0], None, None,
                         initial=1, max_depth=0)
    assert lower < 0.0
    fine = period_bound(disc, [-0.5, 0, 0], wall, [0, 0, 0], 0.1, Integrator(v_max=20.0), [10.0, 0, 0], None, None)
    assert fine < -0.1  # refined: the overlap in the middle of the period is found


@given(A=shapes(), B=shapes(), da=models(), db=models(), ta=st.floats(-np.pi, np.pi), tb=st.floats(-np.pi, np.pi),
       ang=st.floats(-np.pi, np.pi), gap=st.floats(0.0, 0.5), frac=st.lists(st.floats(0, 1), min_size=6, max_size=6))
@settings(max_examples=40, deadline=None)
def test_world_period_bound_is_below_dense_samples(A, B, da, db, ta, tb, ang, gap, frac):
    xa = np.array([0.0, 0.0, ta])
    xb = place(A, B, xa, tb, ang, gap)
    m_max = max(da.input_dim, db.input_dim)
    U = np.zeros((2, m_max))
    for i, d in enumerate((da, db)):
        U[i, : d.input_dim] = d.u_low + np.asarray(frac[3 * i: 3 * i + d.input_dim]) * (d.u_high - d.u_low)
    res = world_period_bound([A, B], [da, db], np.stack([xa, xb]), U, 0.2, threshold=0.05)
    f, X, dyns = pair_setup(A, B, da, db, False, xa, xb, 0.2, 0.1)
    exact = dense_min(f, X, U, dyns, 0.2, num=101)
    assert res.lower[0] <= exact + 1e-12
    assert res.sampled_min[0] >= exact - 1e-12 or res.sampled_min[0] >= res.lower[0]
    if exact > 0.05:  # refined until certified above the threshold, or the exact minimum is below it
        assert res.lower[0] >= 0.05 or res.sampled_min[0] < 0.05 or res.lower[0] >= exact - 0.2 * 20 / 8 / 2**12


def test_world_period_bound_rejects_bad_input():
    d = Integrator()
    disc = DiscIntersection([[0.0, 0.0]], [1.0])
    with pytest.raises(ValueError, match="poses"):
        world_period_bound([disc, disc], [d, d], np.zeros((3, 3)), np.zeros((2, 3)), 0.1)
    with pytest.raises(ValueError, match="inputs"):
        world_period_bound([disc, disc], [d, d], np.zeros((2, 3)), np.full((2, 3), np.nan), 0.1)
    with pytest.raises(ValueError, match="dt"):
        world_period_bound([disc, disc], [d, d], np.zeros((2, 3)), np.zeros((2, 3)), -1.0)
    with pytest.raises(ValueError, match="pairs"):
        world_period_bound([disc, disc], [d, d], np.zeros((2, 3)), np.zeros((2, 3)), 0.1, pairs=[[0, 0]])
    with pytest.raises(ValueError, match="u_b"):
        period_bound(disc, [0, 0, 0], disc, [3, 0, 0], 0.1, d, [0, 0, 0], d, None)


# --------------------------------------------------------------------------------------------------
# the issue's cases
# --------------------------------------------------------------------------------------------------
ISSUE_X0 = np.array([[-2.14397, 4.29851, 2.53929], [-6.64782, -0.90545, -2.99556], [-3.03112, -0.61956, 0.92537],
                     [-0.65695, -0.28546, 0.71803], [-3.20699, 2.47067, 2.57995]])


def test_issue_state_paper_convex_stays_apart_over_the_period():
    """The paper_convex state where the continuous-time shield's held input brought pair 0-4 into contact
    within the period: with the sampled rows every pair stays above the margin at every instant."""
    env = convex_nav.parallel_env("paper_convex")
    env.reset(seed=0)
    w = env.world
    f = NCBFFilter(w.shapes, w.dynamics, config=ShieldConfig(dt=0.1))
    U = StraightLine()(dataclasses.replace(w, poses=ISSUE_X0))
    u, rep = f.certify(ISSUE_X0, U)
    assert rep.status == "solved"
    b = world_period_bound(w.shapes, w.dynamics, ISSUE_X0, u, 0.1, threshold=0.2)
    assert b.lower.min() > 0.0
    assert np.all(rep.period_bound >= np.minimum(rep.pair_distance, np.sqrt(0.1)) - 1e-9)
    # the input the continuous-time shield held there (from the issue) does collide within the period
    u_issue = np.array([[-1.35215, 0.43715, 0.66239], [-1.61538, -2.0, 0], [0.86373, -0.79485, 0.01092],
                        [2.0, -0.01864, 0], [1.47359, -0.98115, 0]])
    assert world_period_bound(w.shapes, w.dynamics, ISSUE_X0, u_issue, 0.1).sampled_min.min() < 0.003


def test_liveness_one_pair_below_the_margin_does_not_freeze_the_world():
    """Two ellipses 5 mm apart (h far below the margin) and a third 20 m away: the far one moves as its
    nominal says, the close pair is pushed apart every step and reaches the margin; nothing falls back."""
    e = Ellipse(1.0, 0.5)
    d = Integrator()
    f = NCBFFilter([e, e, e], [d, d, d])
    X = np.array([[0.0, 0.0, 0.0], [2.005, 0.0, 0.0], [0.0, 20.0, 0.0]])
    U = np.array([[0.5, 0.0, 0.0], [-0.5, 0.0, 0.0], [1.0, -0.3, 0.2]])
    s_prev = 0.005
    gamma = 1 - np.exp(-0.1)
    for k in range(1, 41):
        u, rep = f.certify(X, U)
        assert not rep.fallback and rep.status in ("solved", "relaxed")
        np.testing.assert_allclose(u[2], U[2], atol=1e-9)  # the far agent is not held
        X = np.array([d.step(X[i], u[i], 0.1) for i in range(3)])
        s = signed(DistanceBatch([e, e]), X[:2])
        assert s >= s_prev - 1e-9  # never closer
        # pushed back towards the margin at least at the promised decay: h_k >= m - (m - h_0)(1 - gamma)^k
        assert s * s >= 0.1 - (0.1 - 0.005**2) * (1 - gamma) ** k - 1e-9
        s_prev = s
    assert s_prev > 0.3


def test_world_that_starts_overlapped_separates_under_a_nominal_that_pushes_in():
    sq = ConvexPolygon.rectangle(1.0, 1.0)
    e = Superellipse(1.0, 0.6, 4)
    dyn = [Integrator(), Unicycle()]
    f = NCBFFilter([sq, e], dyn)
    X = np.array([[0.0, 0.0, 0.3], [1.0, 0.1, 3.0]])  # overlapping
    batch = DistanceBatch([sq, e])
    s = s0 = signed(batch, X)
    assert s < -0.2
    gamma = 1 - np.exp(-0.1)
    for k in range(1, 61):
        U = np.array([[2.0, 0.1, 0.5], [2.0, 0.4, 0.0]])  # both push into each other
        u, rep = f.certify(X, U)
        assert not rep.fallback
        lowest = dense_min(f, X, u, dyn, 0.1, num=21)
        bound = rep.period_bound[0] if rep.num_pairs else s  # (out of the enforcement radius: no rows)
        assert lowest >= min(s, bound) - 1e-9  # never deeper within the period
        X = np.array([dd.step(X[i], u[i, : dd.input_dim], 0.1) for i, dd in enumerate(dyn)])
        s_new = signed(batch, X)
        assert s_new >= s - 1e-9
        s = s_new
        # the signed squared distance decays towards the margin at least at the promised rate
        assert s * abs(s) >= 0.1 - (0.1 + s0 * s0) * (1 - gamma) ** k - 1e-9
    assert s > 0.3  # out of contact, close to the margin sqrt(0.1)


@pytest.mark.parametrize("margin", [0.0, 0.01])
def test_circle_swap_small_margins_no_collision_through_env_step(margin):
    """The issue's env-level case: eight robots swapping through the centre with margin 0 collided
    4 times per agent while every step said 'solved'; now no pair touches, and the certified bound of
    every period is positive."""
    env = NCBFShield(convex_nav.parallel_env("circle_swap", n_agents=8, max_cycles=200), margin=margin)
    env.reset(seed=0)
    raw = env.unwrapped
    lowest = np.inf
    for _ in range(200):
        w = raw.world
        U = Proportional()(w) if hasattr(Proportional(), "__call__") else None
        X = w.poses.copy()
        obs, rew, term, trunc, infos = env.step(dict(zip(raw.agents, raw.inputs_to_actions(U))))
        us = np.array([infos[a]["shield"]["u_safe"] for a in raw.possible_agents])
        b = world_period_bound(w.shapes, w.dynamics, X, us, w.dt, threshold=1e-4)
        lowest = min(lowest, float(b.lower.min()))
        if all(term.values()) or all(trunc.values()):
            break
    assert sum(infos[a]["collisions"] for a in infos) == 0
    assert lowest > 0.0


def test_unstoppable_unicycles_and_tiny_radius_are_rejected_by_the_wrapper():
    from convex_nav.scenarios import AgentSpec
    from convex_nav.scenarios.circle_swap import CircleSwap

    class HeadOn(CircleSwap):
        def _agents(self):
            return [AgentSpec(Ellipse(0.6, 0.3), Unicycle(v_min=0.3)) for _ in range(self.n_agents)]

    with pytest.raises(ValueError, match="stops"):
        NCBFShield(convex_nav.parallel_env(HeadOn(n_agents=2)))
    with pytest.raises(ValueError, match="min_safe_radius"):
        NCBFShield(convex_nav.parallel_env("circle_swap", n_agents=8), radius=0.05)
    with pytest.raises(ValueError, match="dt"):
        NCBFShield(convex_nav.parallel_env("circle_swap"), dt=0.2)


@pytest.mark.parametrize("cls", [NCBFShield, CircleCBFShield, NoShield])
def test_shield_infos_on_every_step_the_last_included_and_at_reset(cls):
    env = cls(convex_nav.parallel_env("circle_swap", n_agents=3, max_cycles=5))
    obs, infos = env.reset(seed=1)
    flat = {"shield_correction", "shield_intervened", "shield_h_min", "shield_fallback"}
    for a in env.possible_agents:
        assert flat <= set(infos[a]) and infos[a]["shield"]["status"] == "reset"
        assert all(isinstance(infos[a][k], (bool, float)) for k in flat)
    steps = 0
    while env.agents:
        acts = {a: np.ones(env.action_space(a).shape, np.float32) for a in env.agents}
        obs, rew, term, trunc, infos = env.step(acts)
        steps += 1
        for a in env.possible_agents:
            assert flat <= set(infos[a]) and "shield" in infos[a]
            assert infos[a]["shield_correction"] == infos[a]["shield"]["correction"]
    assert steps == 5 and all(trunc.values())
    # after the end: the raw env's error, not an unknown-agent one
    with pytest.raises(RuntimeError, match="reset"):
        env.step(acts)


@pytest.mark.parametrize("cls", [NCBFShield, NoShield])
def test_shielded_step_errors_match_the_raw_env(cls):
    env = cls(convex_nav.parallel_env("circle_swap", n_agents=3))
    env.reset(seed=0)
    before = env.unwrapped.world.poses
    for bad in ([np.zeros(3)] * 3, None, 3.0):
        with pytest.raises(ValueError, match="actions"):
            env.step(bad)
    np.testing.assert_array_equal(env.unwrapped.world.poses, before)


def test_large_dt_and_fast_inputs_stay_safe():
    """dt = 0.5 s with doubled speeds: the rows account for the whole period however long it is."""
    env = NCBFShield(convex_nav.parallel_env("paper_convex", dt=0.5, max_cycles=120))
    env.reset(seed=2)
    raw = env.unwrapped
    for _ in range(120):
        w = raw.world
        X = w.poses.copy()
        obs, rew, term, trunc, infos = env.step(dict(zip(raw.agents, raw.inputs_to_actions(StraightLine()(w)))))
        us = np.array([infos[a]["shield"]["u_safe"] for a in raw.possible_agents])
        assert world_period_bound(w.shapes, w.dynamics, X, us, w.dt, threshold=0.05).lower.min() > 0.0
        if all(term.values()) or all(trunc.values()):
            break
    assert sum(infos[a]["collisions"] for a in infos) == 0


# --------------------------------------------------------------------------------------------------
# near contact: the direction at the sample (found by an adversarial audit)
# --------------------------------------------------------------------------------------------------
NEAR_CONTACT = [  # (A, B, models, poses, dt, phi): touching or 1e-9 .. 1e-18 m apart; agent 1 pushed at 20 m/s
    (ConvexPolygon(np.array([[-0.07690054563367678, -0.20213521996826067], [0.16847844264605627, -0.1355999831634719],
                             [0.18102594956058926, 0.11832982149932164], [-0.0565982529718881, 0.20873183473276063],
                             [-0.21600559360108088, 0.01067354689965024]])),
     Superellipse(1.4440242601755349, 0.41291414338845067, 56), "ii",
     [[0.0, 0.0, -1.1413554042878524], [0.5041179736933965, -0.3758286713477017, -2.197641592305497]], 0.1,
     1.1780972450961724),
    (Superellipse(1.4840717306352758, 0.3689008716415964, 852), Superellipse(0.5389727375335899, 0.2963750785021786, 66),
     "ii", [[0.0, 0.0, -0.9064388900807234], [-0.6126354833463619, -0.805537890618199, 0.16872133154021363]], 0.1,
     5.497787143782138),
    (ConvexPolygon.regular(8, 1.0, 0.0), ConvexPolygon.rectangle(2.9389213378620948, 0.1267433604671214), "ii",
     None, 0.01, 4.319689898685965),
    (Superellipse(0.0018138270381735078, 0.004324977806570344, 114),
     ConvexPolygon(np.array([[-1.3818793429008756e-03, -2.5331922843211481e-04], [-6.6353472979520595e-04, -1.2383387307942850e-03],
                             [5.5446506848807293e-04, -1.2908639113617339e-03], [1.3549413611736415e-03, -3.7134223784874947e-04],
                             [1.1351191731286397e-03, 8.2780771476554315e-04], [6.0529095506408611e-05, 1.4036015739613480e-03],
                             [-1.0596406256006816e-03, 9.2245481970999179e-04]])), "ui",
     [[0.0, 0.0, 3.0417966931723184], [-3.1544227957858080e-03, 1.8610592426124013e-04, 1.6660067606435653]], 0.01,
     np.pi / 3),
]


@pytest.mark.parametrize("case", range(len(NEAR_CONTACT)))
def test_near_contact_start_stays_apart_over_the_period(case):
    """Touching or nanometre starts: the distance core's direction there is the normalised difference of two
    witness points about s apart -- rounding noise (its separation g(u) was -0.43 m for a touching pair) -- so
    the rows re-search the direction; before, all four states penetrated within the period (by 0.12 m,
    1.9e-7 m, 5e-6 m and 1.9e-4 m) with status 'solved', apart again at the end of the step."""
    A, B, kinds, X, dt, phi = NEAR_CONTACT[case]
    if X is None:  # the polygon pair: 1e-12 m apart, placed with the exact distance
        xa = np.array([0.0, 0.0, 2.83840730760906])
        X = [xa, place(A, B, xa, 1.368227675338117, -0.5990, 1e-12)]
    X = np.array(X, dtype=float)
    dyns = [Integrator(0.3, 0.3) if kinds[0] == "i" else Unicycle(0.3, 0.3, v_min=0.0), Integrator(20.0, 0.3)]
    f = NCBFFilter([A, B], dyns, config=ShieldConfig(dt=dt, margin=0.0))
    U = np.array([[0.0, 0.0, 0.0], [20 * np.cos(phi), 20 * np.sin(phi), 0.0]])
    Us, rep = f.certify(X, U)
    s0 = float(rep.pair_distance[0])
    assert 0.0 <= s0 <= 1.1e-9
    assert rep.status == "solved" and not rep.fallback
    assert rep.period_bound[0] >= 0.0  # the rows' own certified bound
    assert np.linalg.norm(Us[1, :2]) > 1.0  # not frozen: it slides or backs away
    assert dense_min(f, X, Us, dyns, dt) >= 0.0


@given(seed=st.integers(0, 2**32 - 1), gap=st.sampled_from([1e-9, 1e-12, 1e-15, 0.0, -1e-9, -1e-3, 0.05]))
@settings(max_examples=60, deadline=None)
def test_best_direction_attains_the_signed_distance(seed, gap):
    """The maximum of the separation g(u) over the circle is the signed distance (separated or overlapping):
    the searched direction attains the exact reference's signed distance to 1e-12 of the size (never above
    it -- g is a lower bound), for every class of shape near contact, flat superellipse sides included; and
    so does the distance core's own direction when the pair is apart (it was noise within ~1e-9 of
    contact: the witness points' difference), and the core's signed distance is the reference's (a flat
    superellipse tip reported overlaps of up to 6e-10 m as separations)."""
    from benchmarks import _reference as ref
    from convex_nav.distance import min_distance
    from shields._sampled import best_direction, separation

    rng = np.random.default_rng(seed)

    def shape():
        k = rng.integers(0, 6)
        if k == 0:
            return ConvexPolygon.rectangle(rng.uniform(0.05, 3), rng.uniform(0.02, 0.3))
        if k == 1:
            return ConvexPolygon.regular(int(rng.integers(3, 65)), rng.uniform(0.1, 1), rng.uniform(0, 1))
        if k == 2:
            return Ellipse(rng.uniform(0.05, 1.5), rng.uniform(0.02, 0.5))
        if k == 3:
            return Superellipse(rng.uniform(0.1, 1.5), rng.uniform(0.05, 1), int(2 * rng.integers(2, 40)))
        if k == 4:
            d = rng.uniform(0.2, 0.9)
            return DiscIntersection([[-d, 0.0], [d, 0.0]], [1.0, 1.0])
        return ConvexPolygon(np.array([[0, 0.02], [0, -0.02], [rng.uniform(0.5, 3), 0]]))

    A, B = shape(), shape()
    xa = np.array([0.0, 0.0, rng.uniform(-3, 3)])
    ang = rng.uniform(0, 2 * np.pi)
    xb = place(A, B, xa, rng.uniform(-3, 3), ang, gap)
    s_ref = ref.signed_distance(A, xa, B, xb)[0]
    b = DistanceBatch([A, B])
    args = (b.kinds[0], b.counts[0], b.rows[0], xa, b.kinds[1], b.counts[1], b.rows[1], xb)
    ang = rng.uniform(0, 2 * np.pi)
    ux, uy, g = best_direction(*args, float(np.cos(ang)), float(np.sin(ang)))  # from a random direction
    scale = A.bounding_radius + B.bounding_radius
    assert abs(ux * ux + uy * uy - 1.0) < 1e-12
    assert g == pytest.approx(separation(*args, ux, uy), abs=1e-15 * scale)
    assert s_ref - 1e-12 * scale <= g <= s_ref + 1e-12 * scale
    r = min_distance(A, xa, B, xb)
    s_core = -r.penetration if r.intersecting else r.distance
    if r.intersecting and r.penetration == 0.0:  # contact: the core's tolerance counts ~1e-11 as touching
        assert s_ref <= 2e-11 * scale
    else:
        assert s_core == pytest.approx(s_ref, abs=1e-12 * scale)
    if not r.intersecting:
        assert separation(*args, float(r.direction[0]), float(r.direction[1])) >= s_ref - 1e-12 * scale


def test_flat_tip_overlap_is_not_reported_as_a_separation():
    """An ellipse against a p = 372 superellipse overlapping by 6.0153e-10 m (exact reference): the core
    reported a separation of +6.0153e-10 (a norm in the flat-tip branch lost the sign)."""
    from benchmarks import _reference as ref
    from convex_nav.distance import min_distance

    A, B = Ellipse(0.62194384039891, 0.05983809429427493), Superellipse(1.0363527985493808, 0.07804284040813839, 372)
    xa = np.array([0.0, 0.0, -0.7880428899764835])
    xb = np.array([-0.5534900835183002, 0.27519740338030246, 1.3677695489684227])
    s_ref = ref.signed_distance(A, xa, B, xb)[0]
    assert s_ref == pytest.approx(-6.0153e-10, rel=1e-4)
    r = min_distance(A, xa, B, xb)
    assert r.intersecting and -r.penetration == pytest.approx(s_ref, abs=1e-14)


def test_world_period_bound_stops_at_its_work_limit():
    """A pair that slides along 1e-9 m apart can never be certified above 0 by the Lipschitz bisection (it
    would need ~1e8 sub-intervals): the work limit returns the bound reached, below the samples."""
    import time

    A, B = Ellipse(1.0, 0.5), ConvexPolygon.rectangle(10.0, 1.0)
    X = np.array([[0.0, 0.5 + 0.5 + 1e-9, 0.0]])  # on top of the wall (its top edge is y = 0.5)
    t0 = time.perf_counter()
    b = world_period_bound([A], [Integrator()], X, np.array([[2.0, 0.0, 0.0]]), 0.1, [B], np.zeros((1, 3)),
                           max_intervals=512)
    assert time.perf_counter() - t0 < 60.0
    assert b.lower[0] <= b.sampled_min[0]
    assert b.sampled_min[0] == pytest.approx(1e-9, abs=1e-15)
    assert b.evaluations <= 3 * 512 + 16
    with pytest.raises(ValueError, match="max_intervals"):
        world_period_bound([A], [Integrator()], X, np.zeros((1, 3)), 0.1, [B], np.zeros((1, 3)), max_intervals=0)



def test_world_period_bound_of_an_overlapped_pair_refines_only_to_its_threshold():
    """An overlapped pair is certified above a threshold below its depth without bisecting to the work
    limit (rel = 0 asks no tightness), and the bound is below every dense exact sample."""
    A, B = Ellipse(1.0, 0.5), DiscIntersection(np.zeros((1, 2)), np.array([0.6]))
    X = np.array([[0.0, 0.0, 0.3], [0.5, 0.2, 0.0]])
    U = np.array([[1.0, 0.5, 0.0], [-0.5, 0.0, 0.2]])
    dyn = [Unicycle(), Integrator()]
    s0 = -DistanceBatch([A, B]).compute(X, np.array([[0, 1]])).penetration[0]
    b = world_period_bound([A, B], dyn, X, U, 0.1, threshold=s0 - 0.5)
    assert s0 - 0.5 < b.lower[0] <= b.sampled_min[0] < 0.0
    assert b.evaluations <= 64
    ts = np.linspace(0.0, 0.1, 201)
    dense = [DistanceBatch([A, B]).compute(np.stack([d.step_batch(X[i: i + 1], U[i: i + 1, : d.input_dim], t)[0]
                                                    for i, d in enumerate(dyn)]), np.array([[0, 1]]))
             for t in ts]
    assert min(-r.penetration[0] if r.intersecting[0] else r.distance[0] for r in dense) >= b.lower[0]

def _sat(A, xa, B, xb):
    """Exact signed distance of two polygons by separating axes (independent of the distance core)."""
    from benchmarks._reference import world_vertices

    va, vb = world_vertices(A, xa), world_vertices(B, xb)
    best = -np.inf
    for V in (va, vb):
        for i in range(len(V)):
            e = V[(i + 1) % len(V)] - V[i]
            nrm = np.array([e[1], -e[0]]) / np.hypot(*e)
            best = max(best, (vb @ nrm).min() - (va @ nrm).max(), (va @ nrm).min() - (vb @ nrm).max())
    return best


@given(seed=st.integers(0, 2**32 - 1), gap=st.sampled_from([0.0, 1e-15, 1e-13, 1e-11]),
       margin=st.sampled_from([0.0, 0.1]), dt=st.sampled_from([0.01, 0.1, 0.5, 2.0]))
@settings(max_examples=100, deadline=None)
def test_at_contact_a_pair_never_gets_closer_within_the_period(seed, gap, margin, dt):
    """A polygon robot touching a wall (or roundoff apart), pushed in and sliding at full speed with full
    turn rate: the relaxed QP's solution met its rows only to the solver's acceptance tolerance, and an
    audit saw such pairs close by up to 1e-13 m (apart -> penetrating, or overlapped -> deeper) with status
    'relaxed'. The rows' floor (``Blocks.floor``) moves the input towards the stop input until the rows
    hold: the exact separating-axis distance never drops below min(start, 0) over 50 sub-steps (to 2e-15 m, the
    roundoff of evaluating it)."""
    rng = np.random.default_rng(seed)
    robot = ConvexPolygon.regular(int(rng.integers(3, 65)), rng.uniform(0.05, 1.0), rng.uniform(0, 1)) \
        if rng.uniform() < 0.5 else ConvexPolygon.rectangle(rng.uniform(0.1, 5.0), rng.uniform(0.02, 0.5))
    wall = ConvexPolygon.rectangle(10.0, 0.5)
    theta = rng.uniform(-np.pi, np.pi)
    x = np.array([rng.uniform(-3, 3), 5.0, theta])
    low = -(robot.vertices @ rotation(theta).T)[:, 1].max()  # the robot's lowest point below its position
    x[1] = 0.25 + low + gap
    model = Integrator(v_max=rng.uniform(0.3, 3.0), omega_max=rng.uniform(0.1, 20.0)) if rng.uniform() < 0.5 else \
        Unicycle(v_max=rng.uniform(0.3, 3.0), omega_max=rng.uniform(0.1, 20.0), v_min=-1.0)
    filt = NCBFFilter([robot], [model], [wall], np.zeros((1, 3)), ShieldConfig(dt=dt, margin=margin))
    for _ in range(5):
        s0 = _sat(robot, x, wall, np.zeros(3))
        if isinstance(model, Integrator):  # pushed into the wall, sliding and turning
            u_nom = np.array([[rng.uniform(-1, 1) * model.v_max, -model.v_max,
                               rng.choice([-1.0, 1.0]) * model.omega_max]])
        else:
            u_nom = np.array([[rng.choice([-1.0, 1.0]) * model.v_max, rng.choice([-1.0, 1.0]) * model.omega_max]])
        us, rep = filt.certify(x[None], u_nom)
        assert not rep.fallback
        for t in np.linspace(0.0, dt, 51)[1:]:
            s = _sat(robot, model.step(x, us[0, : model.input_dim], float(t)), wall, np.zeros(3))
            assert s >= min(s0, 0.0) - 2e-15, (s, s0, rep.status)  # (the SAT evaluation rounds too)
        x = model.step(x, us[0, : model.input_dim], dt)
