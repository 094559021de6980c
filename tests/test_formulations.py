"""Checks of the QP formulations in ``shields.formulations`` ("envelope") and ``shields.paper`` ("paper").

Every h_dot prediction is compared with finite differences of the exact distance
``convex_nav.distance.min_distance`` along ``x_dot = f + g u``:

* regular states (random shapes, poses, dynamics, inputs): the formulation's linear prediction at a
  fixed u -- for "paper" the largest bound its rows allow at that u (an LP over its auxiliary
  variables, Lem. 10 / Thm. 1), which is exact there -- equals the central difference to 1e-4 relative;
  and the envelope gradient ``res.grad_a/b`` equals eq. (19) computed from (16)-(18);
* degenerate states (parallel edges, vertex on vertex with a zero multiplier, a disc-intersection corner
  against an edge, a strictly convex pair with J_{2,eps} non-empty): the forward difference is >= the
  bound the QP enforced (and, where Thm. 1 makes it exact, equal to it);
* closed loop with ``formulation="paper"``: h stays positive, no fallback.
"""

from __future__ import annotations

import dataclasses
import itertools

import numpy as np
import pytest
from conftest import convex_polygons, disc_intersections, ellipses, superellipses
from hypothesis import HealthCheck, assume, given, settings
from hypothesis import strategies as st
from scipy.optimize import linprog

from convex_nav.distance import min_distance
from convex_nav.dynamics import Integrator, Unicycle
from convex_nav.geometry import ConvexPolygon, DiscIntersection, Ellipse, Superellipse
from shields._sparse import RowMatrix
from shields.formulations import Blocks, PairContext
from shields.ncbf import NCBFFilter, ShieldConfig
from shields.paper import PaperBlocks, kkt_sensitivity, pair_kkt

FORMULATIONS = ("envelope", "paper")
REL_TOL = 1e-4
SWEEP = settings(max_examples=60, deadline=None, suppress_health_check=[HealthCheck.filter_too_much])

#: worst relative errors seen in this session, per formulation (printed by the sweep test)
WORST: dict[str, float] = {}


# ================================================================================================
# helpers
# ================================================================================================


def make_filter(shapes, dyns, formulation, obstacles=(), obstacle_poses=None, **cfg):
    cfg.setdefault("radius", 50.0)
    return NCBFFilter(shapes, dyns, obstacles=obstacles, obstacle_poses=obstacle_poses,
                      config=ShieldConfig(formulation=formulation, **cfg))


def context(filt: NCBFFilter, X: np.ndarray) -> PairContext:
    """The PairContext ``certify`` builds at poses X."""
    pairs = filt.candidate_pairs(X)
    res = filt.distances(X, pairs)
    keep = np.flatnonzero(~res.intersecting)
    F, G = filt.drift_and_input(X)
    return PairContext(filt, X, F, G, pairs, res, keep)


def all_shapes_poses(filt: NCBFFilter, X: np.ndarray):
    shapes = list(filt.shapes) + list(filt.obstacles)
    poses = np.vstack([X, filt.obstacle_poses]) if len(filt.obstacles) else X
    return shapes, poses


def xdots(filt: NCBFFilter, X: np.ndarray, u: np.ndarray) -> np.ndarray:
    """x_dot per agent + zeros for obstacles, from the stacked input u."""
    out = np.zeros((filt.n + len(filt.obstacles), 3))
    for i, d in enumerate(filt.dynamics):
        out[i] = d.xdot(X[i], u[filt.u_offsets[i] : filt.u_offsets[i + 1]])
    return out


def h_pair(filt, X, pair, xd=None, t=0.0) -> float:
    shapes, poses = all_shapes_poses(filt, X)
    i, j = int(pair[0]), int(pair[1])
    pi, pj = poses[i].copy(), poses[j].copy()
    if xd is not None:
        pi, pj = pi + t * xd[i], pj + t * xd[j]
    return min_distance(shapes[i], pi, shapes[j], pj).h


def _normalise(xd):
    n = float(np.abs(xd).max())
    return (xd / n, n) if n > 0 else (xd, 0.0)


def fd_central(filt, X, pair, xd, delta=1e-5) -> float:
    """Central difference of h along x_dot; the pose step is ``delta`` whatever the size of x_dot."""
    e, n = _normalise(xd)
    return n * (h_pair(filt, X, pair, e, delta) - h_pair(filt, X, pair, e, -delta)) / (2 * delta)


def fd_forward(filt, X, pair, xd, delta=1e-5) -> float:
    """One-sided difference with one Richardson step (error O(delta^2) on a smooth one-sided piece)."""
    e, n = _normalise(xd)
    h0 = h_pair(filt, X, pair)
    d1 = (h_pair(filt, X, pair, e, delta) - h0) / delta
    d2 = (h_pair(filt, X, pair, e, delta / 2) - h0) / (delta / 2)
    return n * (2 * d2 - d1)


def hdot_scale(filt, X, pair, xd) -> float:
    """Natural size of h_dot: 2 d (|v_i| + |v_j| + R_i |w_i| + R_j |w_j|)."""
    i, j = int(pair[0]), int(pair[1])
    d = np.sqrt(h_pair(filt, X, pair))
    r = filt.radii
    v = np.linalg.norm(xd[i, :2]) + np.linalg.norm(xd[j, :2])
    return 2 * d * (v + r[i] * abs(xd[i, 2]) + r[j] * abs(xd[j, 2]))


def paper_bound_at(blocks: PaperBlocks, u: np.ndarray, n_u: int, k: int) -> float:
    """Largest ``predicted_hdot`` of kept pair k the paper rows allow with u fixed: an LP over the aux
    variables subject to every row except the NCBF rows themselves; the maximum over the (23g) branches."""
    if blocks.n_aux == 0 or blocks.pair_aux[k, 0] == blocks.pair_aux[k, 1]:
        return float(blocks.P[k, :n_u] @ u + blocks.p0[k])
    variants = blocks.branches or [(blocks.aux_lo, blocks.aux_hi, blocks.lo, blocks.hi)]
    keep_rows = np.setdiff1d(np.arange(blocks.C.shape[0]), blocks.ncbf_rows)
    best = -np.inf
    for alo, ahi, blo, bhi in variants:
        C = blocks.C[keep_rows]
        rhs = C[:, :n_u] @ u
        Ca = C[:, n_u:]
        lo, hi = blo[keep_rows] - rhs, bhi[keep_rows] - rhs
        eq = lo == hi
        A_ub, b_ub = [], []
        for r in np.flatnonzero(~eq):
            if np.isfinite(hi[r]):
                A_ub.append(Ca[r])
                b_ub.append(hi[r])
            if np.isfinite(lo[r]):
                A_ub.append(-Ca[r])
                b_ub.append(-lo[r])
        lp = linprog(-blocks.P[k, n_u:], A_ub=np.array(A_ub) if A_ub else None, b_ub=b_ub or None,
                     A_eq=Ca[eq] if eq.any() else None, b_eq=lo[eq] if eq.any() else None,
                     bounds=list(zip(alo, ahi)), method="highs")
        if lp.status == 0:
            best = max(best, float(blocks.P[k, :n_u] @ u + blocks.p0[k] - lp.fun))
    return best


def prediction_at(filt, X, u) -> tuple[np.ndarray, PairContext, object]:
    """Per kept pair: the formulation's h_dot prediction at the fixed input u."""
    ctx = context(filt, X)
    blocks = filt._formulation.build(ctx)
    if isinstance(blocks, PaperBlocks):
        pred = np.array([paper_bound_at(blocks, u, filt.n_u, k) for k in range(len(ctx.keep))])
    else:
        v = np.concatenate([u, np.zeros(blocks.n_aux)])
        pred = blocks.predicted_hdot(v)
    return pred, ctx, blocks


def solve_with_branches(filt: NCBFFilter, X, U):
    """``certify``'s QP with the proposed hook: solve every (23g) branch, keep the feasible one of least
    cost. Returns (u, v, blocks, chosen branch index)."""
    ctx = context(filt, X)
    blocks = filt._formulation.build(ctx)
    u_nom = filt._stack(U)
    Hd = np.concatenate([np.full(filt.n_u, 2.0), np.full(blocks.n_aux, 2.0 * blocks.aux_weight)])
    c = np.concatenate([-2.0 * u_nom, np.zeros(blocks.n_aux)])
    variants = getattr(blocks, "branches", None) or [(blocks.aux_lo, blocks.aux_hi, blocks.lo, blocks.hi)]
    best = None
    for b, (alo, ahi, blo, bhi) in enumerate(variants):
        vlo, vhi = np.concatenate([filt.u_low, alo]), np.concatenate([filt.u_high, ahi])
        v = filt.backend.solve(Hd, c, RowMatrix.from_dense(blocks.C) if isinstance(blocks.C, np.ndarray)
                               else blocks.C, blo, bhi, vlo, vhi).x
        if v is None:
            continue
        val = blocks.C @ v
        viol = max(np.max(blo - val, initial=0), np.max(val - bhi, initial=0),
                   np.max(vlo - v, initial=0), np.max(v - vhi, initial=0))
        if viol > filt.config.check_tol * (1 + np.abs(blo[np.isfinite(blo)]).max(initial=0)):
            continue
        cost = 0.5 * Hd @ (v * v) + c @ v
        if best is None or cost < best[0]:
            best = (cost, v, b)
    assert best is not None, "every branch infeasible"
    v = best[1]
    return v[: filt.n_u], v, blocks, best[2]


def regular(res, A, pa, B, pb, tol=1e-2) -> bool:
    """Strict complementarity with room: every row clearly active with a clearly positive multiplier
    or clearly inactive; unique witness pair (no parallel edges); Assumption 3.b with room: the
    body-frame Hessian of every active smooth constraint has eigenvalue ratio >= 1e-3 at z* (excludes
    the flat axis tips of superellipses, where h is only C^1 and finite differences lose accuracy)."""
    if not res.unique or res.intersecting:
        return False
    for S, p, z, lam in ((A, pa, res.point_a, res.multipliers_a), (B, pb, res.point_b, res.multipliers_b)):
        if isinstance(S, ConvexPolygon):
            continue
        c, s_ = np.cos(p[2]), np.sin(p[2])
        b = np.array([[c, s_], [-s_, c]]) @ (z - p[:2])
        for k in np.flatnonzero(lam > 0):
            ev = np.linalg.eigvalsh(S.hess_phi(b)[k])
            if ev[0] < 1e-3 * ev[1]:
                return False
    for lam, con in ((res.multipliers_a, res.constraints_a), (res.multipliers_b, res.constraints_b)):
        big = max(1.0, float(lam.max()))
        act = lam > tol * big
        if np.any(act & (np.abs(con) > 1e-9)):
            return False
        if np.any(~act & ((lam > 1e-12) | (con > -tol))):
            return False
    return True


# ================================================================================================
# random states
# ================================================================================================


def shapes_strategy():
    return st.one_of(
        convex_polygons(),
        ellipses(),
        superellipses(ps=(4, 6)),
        disc_intersections(min_k=2, max_k=3),
    )


dynamics_strategy = st.sampled_from([Integrator(v_max=2.0, omega_max=1.0),
                                     Unicycle(v_max=2.0, omega_max=1.0)])
_unit = st.floats(-1.0, 1.0, allow_nan=False)


@st.composite
def pair_states(draw):
    """Two shapes well separated (bounding discs apart by a random gap), random dynamics and inputs.
    With probability ~1/3 and a polygon second shape, the second shape is a static obstacle."""
    A, B = draw(shapes_strategy()), draw(shapes_strategy())
    obstacle = isinstance(B, ConvexPolygon) and draw(st.integers(0, 2)) == 0
    th_a, th_b, phi = (draw(st.floats(-np.pi, np.pi)) for _ in range(3))
    gap = draw(st.floats(0.1, 2.0))
    pa = np.array([draw(st.floats(-2, 2)), draw(st.floats(-2, 2)), th_a])
    dist = A.bounding_radius + B.bounding_radius + gap
    pb = np.array([pa[0] + dist * np.cos(phi), pa[1] + dist * np.sin(phi), th_b])
    da, db = draw(dynamics_strategy), draw(dynamics_strategy)
    ua = np.array([draw(_unit) for _ in range(da.input_dim)]) * da.u_high
    ub = np.array([draw(_unit) for _ in range(db.input_dim)]) * db.u_high
    return A, B, pa, pb, da, db, ua, ub, obstacle


def pair_filter(formulation, A, B, pa, pb, da, db, obstacle, **cfg):
    if obstacle:
        filt = make_filter([A], [da], formulation, obstacles=[B], obstacle_poses=pb[None], **cfg)
        return filt, pa[None].copy()
    return make_filter([A, B], [da, db], formulation, **cfg), np.stack([pa, pb])


def relative_error(pred, fd, scale) -> float:
    return abs(pred - fd) / max(abs(fd), 1e-2 * scale, 1e-8)


def check_regular_state(formulation, state) -> float:
    """The h row's prediction at u equals the central difference. The envelope filter runs with
    ``lookahead=0`` here, so that its polygon rows are the active vertex-edge pieces only (h_k = h);
    with a lookahead the extra pieces (h_k > h) have rows of their own and the per-pair minimum is
    only a lower bound (see ``test_envelope_lookahead_keeps_the_active_piece``)."""
    A, B, pa, pb, da, db, ua, ub, obstacle = state
    assume(regular(min_distance(A, pa, B, pb), A, pa, B, pb))
    u = ua if obstacle else np.concatenate([ua, ub])
    filt, X = pair_filter(formulation, A, B, pa, pb, da, db, obstacle, lookahead=0.0)
    pred, ctx, _ = prediction_at(filt, X, u)
    assert len(ctx.keep) == 1
    pair = ctx.pairs[ctx.keep[0]]
    xd = xdots(filt, X, u)
    fd = fd_central(filt, X, pair, xd)
    scale = hdot_scale(filt, X, pair, xd)
    if scale < 1e-6:  # x_dot ~ 0: compare absolutely (the LP of paper_bound_at is exact to ~1e-12)
        assert abs(pred[0] - fd) <= 1e-9
        return 0.0
    err = relative_error(pred[0], fd, scale)
    WORST[formulation] = max(WORST.get(formulation, 0.0), err)
    assert err <= REL_TOL, (formulation, pred[0], fd, err)
    return err


@pytest.mark.parametrize("formulation", FORMULATIONS)
@given(state=pair_states())
@SWEEP
def test_prediction_matches_central_difference(formulation, state):
    check_regular_state(formulation, state)


def test_accuracy_sweep_report(capsys):
    """Deterministic sweep (numpy RNG) over all shape classes; prints the worst relative errors."""
    rng = np.random.default_rng(12345)
    lens = DiscIntersection(np.array([[0.0, 0.55], [0.0, -0.55]]), np.array([1.0, 1.0]))
    ang = np.pi / 2 + 2 * np.pi * np.arange(3) / 3
    tri = DiscIntersection(-0.6 * np.stack([np.cos(ang), np.sin(ang)], axis=1), np.full(3, 1.3))
    pool = [ConvexPolygon.regular(5, 1.0), ConvexPolygon.rectangle(0.8, 2.0),
            ConvexPolygon(np.array([[0, 0], [2.0, 0.3], [1.2, 1.4], [-0.3, 0.9]])),
            Ellipse(1.2, 0.7), Superellipse(1.5, 1.0, 4), Superellipse(2.0, 1.0, 6), lens, tri]
    dyns = [Integrator(), Unicycle()]
    worst = {f: 0.0 for f in FORMULATIONS}
    counts = {f: 0 for f in FORMULATIONS}
    routes: dict[str, int] = {}
    for _ in range(300):
        A, B = pool[rng.integers(len(pool))], pool[rng.integers(len(pool))]
        phi, gap = rng.uniform(-np.pi, np.pi), rng.uniform(0.1, 2.0)
        pa = np.array([*rng.uniform(-2, 2, 2), rng.uniform(-np.pi, np.pi)])
        dist = A.bounding_radius + B.bounding_radius + gap
        pb = np.array([pa[0] + dist * np.cos(phi), pa[1] + dist * np.sin(phi), rng.uniform(-np.pi, np.pi)])
        if not regular(min_distance(A, pa, B, pb), A, pa, B, pb):
            continue
        da, db = dyns[rng.integers(2)], dyns[rng.integers(2)]
        obstacle = isinstance(B, ConvexPolygon) and rng.integers(3) == 0
        ua = rng.uniform(-1, 1, da.input_dim) * da.u_high
        ub = rng.uniform(-1, 1, db.input_dim) * db.u_high
        u = ua if obstacle else np.concatenate([ua, ub])
        for form in FORMULATIONS:
            filt, X = pair_filter(form, A, B, pa, pb, da, db, obstacle, lookahead=0.0)
            pred, ctx, blocks = prediction_at(filt, X, u)
            pair = ctx.pairs[ctx.keep[0]]
            xd = xdots(filt, X, u)
            fd = fd_central(filt, X, pair, xd)
            worst[form] = max(worst[form], relative_error(pred[0], fd, hdot_scale(filt, X, pair, xd)))
            counts[form] += 1
            if isinstance(blocks, PaperBlocks):
                routes[blocks.routes[0]] = routes.get(blocks.routes[0], 0) + 1
    with capsys.disabled():
        print(f"\n[accuracy sweep] states={counts} worst relative error={worst} paper routes={routes}")
    assert counts["paper"] >= 150
    assert max(worst.values()) <= REL_TOL


@given(state=pair_states())
@SWEEP
def test_envelope_gradient_equals_eq19(state):
    """At regular states of pairs with a strictly convex shape, res.grad_a/grad_b = (19) from (16)-(18)."""
    A, B, pa, pb, *_ = state
    assume(not (isinstance(A, ConvexPolygon) and isinstance(B, ConvexPolygon)))
    res = min_distance(A, pa, B, pb)
    assume(regular(res, A, pa, B, pb))
    kkt = pair_kkt(A, pa, res.point_a, res.multipliers_a, res.constraints_a,
                   B, pb, res.point_b, res.multipliers_b, res.constraints_b)
    dz, _, dh, rcond = kkt_sensitivity(kkt)
    assume(rcond > 1e-9)
    env = np.concatenate([res.grad_h_a[0], res.grad_h_b[0]])
    scale = np.sqrt(res.h) * (1.0 + A.bounding_radius + B.bounding_radius)
    assert np.allclose(dh, env, rtol=0, atol=1e-6 * scale), (dh, env)
    # and (16) itself against finite differences of z* along a random pose direction
    d = np.array([0.3, -0.7, 0.5, 0.2, 0.6, -0.4])
    e = 1e-6
    rp = min_distance(A, pa + e * d[:3], B, pb + e * d[3:])
    rm = min_distance(A, pa - e * d[:3], B, pb - e * d[3:])
    dz_fd = np.concatenate([rp.point_a - rm.point_a, rp.point_b - rm.point_b]) / (2 * e)
    assert np.allclose(dz @ d, dz_fd, atol=1e-5 * (1 + np.abs(dz_fd).max())), (dz @ d, dz_fd)


_OCTA = (
    np.array([[-0.05065334, -0.0788879], [0.05996699, -0.14612013], [0.16650067, -0.20339451],
              [0.42073549, -0.27015115], [0.3896943, -0.19451381], [0.05065334, 0.0788879],
              [-0.33904095, 0.27340171], [-0.3896943, 0.19451381]]),
    np.array([[-0.41774391, -0.54950898], [-0.34312082, -0.72737364], [-0.14340162, -0.95798951],
              [0.2985793, -0.80212319], [0.5, 0.0], [0.2985793, 0.80212319], [-0.14340162, 0.95798951],
              [-0.46984631, 0.34202014]]),
)


def test_envelope_lookahead_keeps_the_active_piece():
    """Found by the random sweep: two octagons (64 + 64 vertex-edge pieces), default lookahead 0.5 m.
    The envelope's per-pair prediction must stay <= the true h_dot (it is the minimum over pieces that
    include the active one)."""
    A, B = ConvexPolygon(_OCTA[0]), ConvexPolygon(_OCTA[1])
    filt = make_filter([A], [Unicycle()], "envelope", obstacles=[B],
                       obstacle_poses=np.array([[2.46866296, 0.0, 0.0]]))
    X = np.zeros((1, 3))
    u = np.array([0.0, 1.0])
    pred, ctx, _ = prediction_at(filt, X, u)
    fd = fd_central(filt, X, ctx.pairs[0], xdots(filt, X, u))
    assert pred[0] <= fd + 1e-6


# ================================================================================================
# degenerate states
# ================================================================================================

SQ = ConvexPolygon.rectangle(1.0, 1.0)
LENS = DiscIntersection(np.array([[0.0, 0.55], [0.0, -0.55]]), np.array([1.0, 1.0]))
LENS_CORNER = np.array([np.sqrt(1 - 0.55**2), 0.0])


def _degenerate_states():
    """name -> (shapes, poses): each a 2-agent state with a non-generic KKT structure."""
    n1 = LENS_CORNER - np.array([0.0, 0.55])
    n1 /= np.linalg.norm(n1)
    circle_centre = LENS_CORNER + (0.3 + 0.5) * n1
    diamond = ConvexPolygon.regular(4, 0.5 * np.sqrt(2))  # vertices at angles 0, pi/2, ...
    return {
        # edges parallel face to face: Z* is a segment (two extreme witness pairs)
        "parallel_edges": ([SQ, ConvexPolygon.rectangle(1.0, 2.0)], np.array([[0, 0, 0], [1.6, 0.3, 0]])),
        # vertex on vertex, s along one of A's edge normals: a zero multiplier on an active row
        "vertex_on_vertex": ([SQ, diamond], np.array([[0, 0, 0], [0.9 + 0.5 * np.sqrt(2), 0.5, 0]])),
        # vertex on vertex, s inside both normal cones
        "vertex_on_vertex_sym": ([ConvexPolygon.regular(4, 0.7), ConvexPolygon.regular(4, 0.7, np.pi)],
                                 np.array([[0, 0, 0], [1.9, 0, 0]])),
        # the lens' corner against a polygon edge
        "corner_on_edge": ([LENS, ConvexPolygon.rectangle(1.0, 3.0)],
                           np.array([[0, 0, 0], [LENS_CORNER[0] + 0.3 + 0.5, 0.2, 0]])),
        # strictly convex pair, s along one disc's normal at the corner: J_{2,eps} = {other disc}
        "convex_J2": ([LENS, Ellipse(0.5, 0.5)],
                      np.array([[0, 0, 0], [circle_centre[0], circle_centre[1], 0.3]])),
        # superellipse tips face to face: both Hessians singular at z*, Q of (17) singular
        "superellipse_tips": ([Superellipse(1.0, 0.8, 4), Superellipse(1.2, 0.6, 6)],
                              np.array([[0, 0, 0], [2.6, 0, np.pi]])),
    }


DEGENERATE = _degenerate_states()


def _md(name):
    (A, B), X = DEGENERATE[name]
    return min_distance(A, X[0], B, X[1])


def test_degenerate_states_are_degenerate():
    assert not _md("parallel_edges").unique
    r = _md("vertex_on_vertex")
    assert np.sum(np.abs(r.constraints_a) < 1e-9) == 2 and np.sum(r.multipliers_a > 1e-9) == 1
    r = _md("corner_on_edge")
    assert np.all(np.abs(r.constraints_a) < 1e-9) and np.all(r.multipliers_a > 1e-3)
    r = _md("convex_J2")
    assert np.all(np.abs(r.constraints_a) < 1e-9) and r.multipliers_a[1] < 1e-12 < r.multipliers_a[0]
    filt = make_filter(DEGENERATE["convex_J2"][0], [Integrator(), Integrator()], "paper")
    blocks = filt._formulation.build(context(filt, DEGENERATE["convex_J2"][1]))
    assert blocks.routes == ["23"] and len(blocks.branch_index) == 1 and len(blocks.branches) == 2
    filt = make_filter(DEGENERATE["superellipse_tips"][0], [Integrator(), Integrator()], "paper")
    blocks = filt._formulation.build(context(filt, DEGENERATE["superellipse_tips"][1]))
    assert blocks.routes == ["envelope-singular"]


_INPUT_DIRS = [
    np.array([1.0, 0.0, 0.0, -1.0, 0.0, 0.0]),  # head on
    np.array([1.0, 0.5, 1.0, -0.5, -1.0, -1.0]),  # with rotation
    np.array([0.3, -1.0, -1.0, -1.0, 0.4, 0.8]),
    np.array([0.0, 0.0, 1.0, 0.0, 0.0, -1.0]),  # rotation only
    np.array([-1.0, 0.2, 0.3, 1.0, 0.1, -0.2]),  # apart
]


@pytest.mark.parametrize("formulation", FORMULATIONS)
@pytest.mark.parametrize("name", [k for k in DEGENERATE if k != "superellipse_tips"])
def test_degenerate_forward_difference_bounds(formulation, name):
    """At each degenerate state and for several nominal inputs pushing the pair together: the forward
    difference of h along the filtered input is >= the bound the QP enforced, which is itself >=
    -alpha(h - margin); and at fixed inputs the largest bound the rows allow is <= the forward difference."""
    shapes, X = DEGENERATE[name]
    filt = make_filter(shapes, [Integrator(), Integrator()], formulation, margin=0.05)
    pair = np.array([0, 1])
    h0 = h_pair(filt, X, pair)
    for d in _INPUT_DIRS:
        U = 2.0 * d.reshape(2, 3)
        u_safe, rep = filt.certify(X, U)
        assert not rep.fallback, rep.status
        u = filt._stack(u_safe)
        xd = xdots(filt, X, u)
        fwd = fd_forward(filt, X, pair, xd)
        tol = 1e-6 * (1.0 + hdot_scale(filt, X, pair, xd))
        bound = float(rep.predicted_hdot[0])
        if formulation == "paper":  # the envelope's extra lookahead pieces (h_k > h) may sit lower
            assert bound >= -filt.config.alpha * (h0 - filt.config.margin) - 1e-7
        assert fwd >= bound - tol, (name, d, fwd, bound)
        # fixed input: the formulation's best bound at u never exceeds the true one-sided derivative
        u_fix = filt._stack(U.clip(-1.0, 1.0))
        pred, _, _ = prediction_at(filt, X, u_fix)
        fwd_fix = fd_forward(filt, X, pair, xdots(filt, X, u_fix))
        assert pred[0] <= fwd_fix + tol, (name, d, pred[0], fwd_fix)


def test_degenerate_convex_J2_branches_exact():
    """J_{2,eps} non-empty (23): every branch solution satisfies (21), so by Thm. 1 its
    ``2 s.(z_dot_i - z_dot_j)`` is the exact right derivative of h; the enumeration finds inputs the
    default branch alone excludes, and both are safe."""
    shapes, X = DEGENERATE["convex_J2"]
    filt = make_filter(shapes, [Integrator(), Integrator()], "paper", margin=0.05)
    pair = np.array([0, 1])
    chosen = set()
    for d in _INPUT_DIRS:
        U = 2.0 * d.reshape(2, 3)
        u, v, blocks, b = solve_with_branches(filt, X, U)
        chosen.add(b)
        pred = float(blocks.predicted_hdot(v)[0])
        xd = xdots(filt, X, u)
        fwd = fd_forward(filt, X, pair, xd)
        tol = 1e-6 * (1.0 + hdot_scale(filt, X, pair, xd))
        assert fwd >= pred - tol
        assert abs(fwd - pred) <= 1e-4 * (1.0 + hdot_scale(filt, X, pair, xd)), (d, fwd, pred)
        # the enumerated optimum is never worse than the default branch
        u0, _ = filt.certify(X, U)
        u_nom = filt._stack(U)
        assert np.sum((u - u_nom) ** 2) <= np.sum((filt._stack(u0) - u_nom) ** 2) + 1e-6
    assert chosen == {0, 1}  # both (23g) branches are needed for some input


@pytest.mark.parametrize("formulation", FORMULATIONS)
def test_superellipse_tips(formulation):
    """Flat tips face to face (Assumption 3.b fails, h is C^1 but not C^2: the support function grows
    like |theta|^(p/(p-1))). The paper formulation flags the pair and uses the value-function gradient;
    the prediction equals the central difference (which cancels the even non-smooth term) and the
    bound the QP enforced is <= it."""
    shapes, X = DEGENERATE["superellipse_tips"]
    filt = make_filter(shapes, [Integrator(), Integrator()], formulation, margin=0.05)
    pair = np.array([0, 1])
    for d in _INPUT_DIRS:
        U = 2.0 * d.reshape(2, 3)
        u_fix = filt._stack(U.clip(-1.0, 1.0))
        pred, _, blocks = prediction_at(filt, X, u_fix)
        if formulation == "paper":
            assert blocks.routes == ["envelope-singular"]
        xd = xdots(filt, X, u_fix)
        fd = fd_central(filt, X, pair, xd, delta=1e-4)
        assert abs(pred[0] - fd) <= 1e-4 * (1 + hdot_scale(filt, X, pair, xd)), (d, pred[0], fd)
        u_safe, rep = filt.certify(X, U)
        assert not rep.fallback
        xd = xdots(filt, X, filt._stack(u_safe))
        tol = 1e-4 * (1 + hdot_scale(filt, X, pair, xd))
        assert fd_central(filt, X, pair, xd, delta=1e-4) >= rep.predicted_hdot[0] - tol


def test_branch_cap_flags_and_stays_feasible():
    shapes, X = DEGENERATE["convex_J2"]
    filt = make_filter(shapes, [Integrator(), Integrator()], "paper", margin=0.05)
    filt._formulation.branch_cap = 0
    _, rep = filt.certify(X, np.array([[2.0, 0, 0], [-2.0, 0, 0]]))
    assert filt._formulation.last_capped and filt._formulation.capped_steps == 1
    assert not rep.fallback
    ctx = context(filt, X)
    blocks = filt._formulation.build(ctx)
    assert blocks.capped and blocks.branches is None
    # the default branch contains u = 0, aux = 0 (the proof in shields.paper)
    v0 = np.zeros(filt.n_u + blocks.n_aux)
    val = blocks.C @ v0
    assert np.all(val >= blocks.lo - 1e-12) and np.all(val <= blocks.hi + 1e-12)
    assert np.all(blocks.aux_lo <= 0) and np.all(blocks.aux_hi >= 0)


def test_polygon_obstacle_pair_constant_halfspaces():
    """(35) against a static obstacle: rotating the obstacle's pose has no effect (A_dot = b_dot = 0
    there) and the bound at fixed u is exact at a regular state."""
    P = ConvexPolygon.regular(5, 1.0)
    O = ConvexPolygon.rectangle(2.0, 1.0)
    filt = make_filter([P], [Unicycle()], "paper", obstacles=[O], obstacle_poses=np.array([[3.0, 0.4, 0.3]]))
    X = np.array([[0.0, 0.0, 0.2]])
    ctx = context(filt, X)
    blocks = filt._formulation.build(ctx)
    assert blocks.routes == ["35"] and blocks.n_aux == 5 + 4
    u = np.array([1.5, -0.7])
    pred = paper_bound_at(blocks, u, filt.n_u, 0)
    xd = xdots(filt, X, u)
    fd = fd_central(filt, X, ctx.pairs[0], xd)
    assert abs(pred - fd) <= 1e-6 * (1 + abs(fd))


# ================================================================================================
# closed loop
# ================================================================================================


def test_closed_loop_paper_formulation():
    """4 agents (integrators) swapping places through the middle, dt = 0.05, formulation='paper'."""
    ang = np.pi / 2 + 2 * np.pi * np.arange(3) / 3
    tri = DiscIntersection(-0.6 * np.stack([np.cos(ang), np.sin(ang)], axis=1), np.full(3, 1.3))
    shapes = [ConvexPolygon.regular(5, 0.8), ConvexPolygon.rectangle(1.6, 0.6), tri,
              Superellipse(1.0, 0.6, 4)]
    dyn = Integrator(v_max=1.5, omega_max=1.0)
    filt = make_filter(shapes, [dyn] * 4, "paper", radius=3.0, alpha=2.0, margin=0.05)
    phase = 2 * np.pi * np.arange(4) / 4 + 0.1
    X = np.stack([4.0 * np.cos(phase), 4.0 * np.sin(phase), np.zeros(4)], axis=1)
    goals = np.stack([-X[:, 0], -X[:, 1], np.full(4, 0.5)], axis=1)
    pairs = list(itertools.combinations(range(4), 2))
    dt, h_min, fallbacks, intervened = 0.05, np.inf, 0, 0
    for _ in range(160):
        U = 1.0 * (goals - X)
        u_safe, rep = filt.certify(X, U)
        fallbacks += rep.fallback
        intervened += bool(rep.intervened.any())
        X = np.array([dyn.step(X[i], u_safe[i], dt) for i in range(4)])
        for i, j in pairs:
            h_min = min(h_min, min_distance(shapes[i], X[i], shapes[j], X[j]).h)
    form = filt._formulation
    print(f"\n[closed loop] min h = {h_min:.4f}, fallbacks = {fallbacks}, capped = {form.capped_steps}, "
          f"steps with intervention = {intervened}, routes = {form.route_counts}")
    assert h_min > 0.0
    assert fallbacks == 0
    assert intervened > 10  # the agents did meet
    assert form.route_counts.get("35", 0) > 0 and form.route_counts.get("16", 0) > 0
    assert np.linalg.norm(X[:, :2] - goals[:, :2], axis=1).max() < 4.0  # progress was made


@pytest.mark.parametrize("branches", [False, True])
def test_closed_loop_paper_robots(branches):
    """The paper's five strictly convex robots (Sec. VIII, scaled to a 6 m x 3 m ellipse), integrators,
    swapping to the diametrically opposite points; formulation='paper' through ``certify`` (default
    (23g) branch) or through the branch enumeration of the proposed hook."""
    from conftest import paper_robots

    shapes = list(paper_robots())
    dyn = Integrator(v_max=1.5, omega_max=1.0)
    filt = make_filter(shapes, [dyn] * 5, "paper", radius=3.0, alpha=2.0, margin=0.05)
    t = 2 * np.pi * np.arange(5) / 5
    X = np.stack([6.0 * np.cos(t), 3.0 * np.sin(t), np.zeros(5)], axis=1)
    goals = np.stack([-X[:, 0], -X[:, 1], np.zeros(5)], axis=1)
    pairs = list(itertools.combinations(range(5), 2))
    dt, h_min, fallbacks = 0.05, np.inf, 0
    for _ in range(200):
        U = 1.0 * (goals - X)
        if branches:
            u, _, _, _ = solve_with_branches(filt, X, U)
            u_safe = filt._unstack(u)
        else:
            u_safe, rep = filt.certify(X, U)
            fallbacks += rep.fallback
        X = np.array([dyn.step(X[i], u_safe[i], dt) for i in range(5)])
        for i, j in pairs:
            h_min = min(h_min, min_distance(shapes[i], X[i], shapes[j], X[j]).h)
    form = filt._formulation
    print(f"\n[closed loop, paper robots, branches={branches}] min h = {h_min:.4f}, fallbacks = {fallbacks}, "
          f"capped = {form.capped_steps}, routes = {form.route_counts}")
    assert h_min > 0.0
    assert fallbacks == 0
    assert form.route_counts.get("16", 0) > 0


_HOOK = "branches" in {f.name for f in dataclasses.fields(Blocks)}


@pytest.mark.skipif(not _HOOK, reason="needs the Blocks.branches hook in shields/formulations.py + ncbf.py")
def test_hook_certify_uses_branches():
    """With the hook, ``certify`` solves the (23g) branches and returns the least-cost feasible one."""
    shapes, X = DEGENERATE["convex_J2"]
    filt = make_filter(shapes, [Integrator(), Integrator()], "paper", margin=0.05)
    for d in _INPUT_DIRS:
        U = 2.0 * d.reshape(2, 3)
        u_ref, _, _, _ = solve_with_branches(filt, X, U)
        u_safe, rep = filt.certify(X, U)
        assert not rep.fallback
        assert np.allclose(filt._stack(u_safe), u_ref, atol=1e-7)
