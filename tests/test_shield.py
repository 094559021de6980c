"""The NCBF filter's contract: exact projection, bad input, fallback, colliding states, back-ends."""

from __future__ import annotations

import pickle

import numpy as np
import pytest

from convex_nav.distance import min_distance
from convex_nav.dynamics import Integrator, Unicycle
from convex_nav.geometry import ConvexPolygon, DiscIntersection, Ellipse, Superellipse
from shields.ncbf import NCBFFilter, ShieldConfig


def disc(r: float) -> DiscIntersection:
    return DiscIntersection([[0.0, 0.0]], [r])


def two_discs(cfg: ShieldConfig | None = None, v_max: float = 2.0) -> NCBFFilter:
    dyn = Integrator(v_max=v_max, omega_max=1.0)
    return NCBFFilter([disc(1.0), disc(1.0)], [dyn, dyn], config=cfg or ShieldConfig(alpha=1.0, margin=0.1))


def test_head_on_projection_matches_closed_form():
    """Two unit discs 3 m apart driving at each other, continuous-time envelope rows: the QP is one
    half-space, solved in closed form."""
    f = two_discs(ShieldConfig(alpha=1.0, margin=0.1, formulation="envelope"))
    X = np.array([[0.0, 0.0, 0.0], [3.0, 0.0, 0.0]])
    U = np.array([[1.0, 0.2, 0.0], [-1.0, 0.0, 0.0]])
    us, rep = f.certify(X, U)
    # h = (3 - 2)^2 = 1, grad_{p_a} h = (-2, 0), grad_{p_b} h = (2, 0); constraint a.u >= b
    a = np.array([-2.0, 0.0, 0.0, 2.0, 0.0, 0.0])
    b = -1.0 * (1.0 - 0.1)
    u0 = U.reshape(-1)
    expect = u0 + max(0.0, b - a @ u0) / (a @ a) * a
    assert rep.status == "solved" and not rep.fallback
    np.testing.assert_allclose(us.reshape(-1), expect, atol=1e-6)
    assert rep.intervened.all()
    np.testing.assert_allclose(rep.correction, np.linalg.norm((expect - u0).reshape(2, 3), axis=1), atol=1e-6)
    np.testing.assert_allclose(rep.h_min, [1.0, 1.0], atol=1e-12)
    # the enforced bound is active: predicted h_dot = -alpha (h - margin)
    np.testing.assert_allclose(rep.predicted_hdot, [b], atol=1e-6)


@pytest.mark.parametrize("dt", [0.05, 0.1, 0.5])
def test_sampled_head_on_projection_matches_closed_form(dt):
    """The same pair under the sampled-data rows (the default): discs centred on their poses do not change
    under rotation, integrators move on straight lines, so the period bound is the separation along the
    fixed direction, ``g0 + dt (v_b - v_a).u >= T`` with ``T^2 = (1 - gamma) h + gamma margin``."""
    f = two_discs(ShieldConfig(alpha=1.0, margin=0.1, dt=dt))
    X = np.array([[0.0, 0.0, 0.0], [3.0, 0.0, 0.0]])
    U = np.array([[1.0, 0.2, 0.5], [-1.0, 0.0, -0.7]])
    us, rep = f.certify(X, U)
    gamma = 1.0 - np.exp(-dt)
    T = np.sqrt((1 - gamma) * 1.0 + gamma * 0.1)
    a = dt * np.array([-1.0, 0.0, 0.0, 1.0, 0.0, 0.0])
    u0 = U.reshape(-1)
    expect = u0 + max(0.0, (T - 1.0) - a @ u0) / (a @ a) * a
    assert rep.status == "solved" and rep.num_rows == 1
    np.testing.assert_allclose(us.reshape(-1), expect, atol=1e-6)
    np.testing.assert_allclose(rep.period_bound, [T], atol=1e-6)  # active at the end of the period
    np.testing.assert_allclose(rep.pair_distance, [1.0], atol=1e-12)
    # the secant bound of h over the period is at least -alpha (h - margin)
    assert rep.predicted_hdot[0] >= -(1.0 - 0.1) - 1e-6


def test_no_intervention_when_moving_apart():
    f = two_discs()
    X = np.array([[0.0, 0.0, 0.0], [3.0, 0.0, 0.0]])
    U = np.array([[-1.0, 0.0, 0.3], [1.0, 0.5, 0.0]])
    us, rep = f.certify(X, U)
    np.testing.assert_allclose(us, U, atol=1e-9)
    assert not rep.intervened.any()


def test_unconstrained_beyond_radius_and_inputs_clipped():
    f = two_discs(ShieldConfig(radius=5.0))
    X = np.array([[0.0, 0.0, 0.0], [30.0, 0.0, 0.0]])
    U = np.array([[5.0, 0.0, 0.0], [0.0, 0.0, 0.0]])
    us, rep = f.certify(X, U)
    assert rep.status == "unconstrained" and rep.num_pairs == 0
    np.testing.assert_allclose(us[0], [2.0, 0.0, 0.0])


def test_radius_below_one_period_is_rejected():
    """A pair outside the radius is unconstrained for one period: the radius must cover the distance the
    two fastest agents can close in dt plus sqrt(margin)."""
    need = 0.1 * 2 * (np.hypot(2.0, 2.0) + 1.0 * 1.0) + np.sqrt(0.1)
    assert two_discs().min_safe_radius() == pytest.approx(need)
    with pytest.raises(ValueError, match="min_safe_radius"):
        two_discs(ShieldConfig(radius=0.05))
    with pytest.raises(ValueError, match="min_safe_radius"):
        two_discs(ShieldConfig(radius=need * 0.999))
    exact = two_discs().min_safe_radius()
    assert two_discs(ShieldConfig(radius=exact)).radius == exact
    assert two_discs().radius == 6.0  # default: max(6 m, min_safe_radius)
    assert two_discs(ShieldConfig(dt=5.0)).radius == pytest.approx(5.0 * 2 * (np.hypot(2, 2) + 1) + np.sqrt(0.1))


def test_models_that_cannot_stop_are_rejected():
    """A unicycle with v_min > 0 has no input that holds it still, so there is no certified fallback."""
    with pytest.raises(ValueError, match=r"dynamics\[1\].*cannot|no input that stops"):
        NCBFFilter([disc(1.0), disc(1.0)], [Integrator(), Unicycle(v_min=0.5)])
    for form in ("sampled", "envelope", "paper"):
        with pytest.raises(ValueError, match="stops"):
            NCBFFilter([disc(1.0)], [Unicycle(v_min=0.1)], config=ShieldConfig(formulation=form))
    NCBFFilter([disc(1.0)], [Unicycle(v_min=0.0)])  # standing still allowed: accepted


@pytest.mark.parametrize("bad", [np.nan, np.inf, -np.inf])
def test_nonfinite_nominal_rejected_naming_the_agent(bad):
    f = two_discs()
    X = np.array([[0.0, 0.0, 0.0], [3.0, 0.0, 0.0]])
    U = np.array([[1.0, 0.0, 0.0], [bad, 0.0, 0.0]])
    with pytest.raises(ValueError, match="agent_1"):
        f.certify(X, U)
    assert f.steps == 0  # nothing happened


def test_wrong_shapes_and_ids_rejected():
    f = two_discs()
    X = np.array([[0.0, 0.0, 0.0], [3.0, 0.0, 0.0]])
    with pytest.raises(ValueError, match="u_nominal"):
        f.certify(X, np.zeros((2, 2)))
    with pytest.raises(ValueError, match="state"):
        f.certify(np.zeros((3, 3)), np.zeros((2, 3)))
    with pytest.raises(ValueError, match="agent_0"):
        f.certify(np.array([[np.nan, 0, 0], [3.0, 0, 0]]), np.zeros((2, 3)))
    with pytest.raises(ValueError, match="unknown agents"):
        f.certify(X, {"agent_0": np.zeros(3), "agent_1": np.zeros(3), "ghost": np.zeros(3)})
    with pytest.raises(ValueError, match="missing agents"):
        f.certify(X, {"agent_0": np.zeros(3)})
    us, _ = f.certify(X, {"agent_0": np.zeros(3), "agent_1": np.zeros(3)})
    assert us.shape == (2, 3)


def test_config_validation():
    for kw in ({"alpha": 0.0}, {"alpha": np.nan}, {"margin": -1.0}, {"radius": -2.0},
               {"formulation": "nope"}, {"backend": "cplex"}, {"alpha": True}, {"margin": False},
               {"dt": 0.0}, {"dt": 1e308}, {"dt": "0.1"}, {"timings": "no"}, {"recovery_weight": -1.0}):
        with pytest.raises(ValueError, match=next(iter(kw))):
            ShieldConfig(**kw)
    cfg = ShieldConfig(alpha=np.float32(2.0), margin=np.int64(0), dt=np.float64(0.05))
    assert (cfg.alpha, cfg.margin, cfg.dt) == (2.0, 0.0, 0.05) and type(cfg.alpha) is float


def test_huge_finite_nominal_input_is_projected_not_failed():
    f = two_discs()
    X = np.array([[0.0, 0.0, 0.0], [3.0, 0.0, 0.0]])
    us, rep = f.certify(X, np.array([[1e308, -1e308, 1e308], [-1e308, 0.0, 0.0]]))
    assert rep.status == "solved" and not rep.fallback
    assert np.all(np.isfinite(us)) and np.all(np.abs(us) <= 2.0 + 1e-12)
    assert rep.period_bound[0] >= np.sqrt(0.9 * 1.0 + 0.1 * 0.1) - 1e-6  # nowhere near touching


def test_infeasible_qp_is_relaxed_never_closer_and_counted():
    """Inside the margin with tiny input bounds the decay target cannot be met: the relaxed QP keeps the
    pair from getting any closer (its hard rows pass through the stop input), pushes it apart as fast as
    the inputs allow, and reports the slack; it is not a fallback."""
    f = two_discs(v_max=1e-3)
    X = np.array([[0.0, 0.0, 0.0], [2.1, 0.0, 0.0]])  # h = 0.01 < margin 0.1
    us, rep = f.certify(X, np.array([[1.0, 0.0, 0.0], [-1.0, 0.0, 0.0]]))
    assert rep.status == "relaxed" and not rep.fallback and not rep.held.any()
    assert rep.slack > 0.0
    assert f.relaxed_count == 1 and f.fallback_count == 0
    np.testing.assert_allclose(us[:, 0], [-1e-3, 1e-3], atol=1e-9)  # apart at full speed
    assert rep.period_bound[0] >= 0.1 - 1e-9  # never closer than now
    assert np.all(np.isfinite(us))


def test_solver_failure_holds_only_the_failing_group(monkeypatch):
    """When a solver fails, the QP is split into its independent groups; only the agents of the group
    that still fails get their stop input, the others their own projection (the Python stages, where a
    failure can be injected; the compiled ones below)."""
    dyn = Integrator()
    f = NCBFFilter([disc(1.0)] * 4, [dyn] * 4, config=ShieldConfig(backend="daqp"))
    X = np.array([[0.0, 0.0, 0.0], [3.0, 0.0, 0.0], [0.0, 20.0, 0.0], [3.0, 20.0, 0.0]])
    U = np.array([[1.25, 0.0, 0.0], [-1.0, 0.0, 0.0], [1.0, 0.0, 0.0], [-1.0, 0.0, 0.0]])
    real = NCBFFilter._solve_checked

    def flaky(self, Hd, c, *args):
        if np.any(c == -2.0 * 1.25):  # every QP that contains agent 0 fails
            return None, "injected failure"
        return real(self, Hd, c, *args)

    monkeypatch.setattr(NCBFFilter, "_solve_checked", flaky)
    us, rep = f.certify(X, U)
    assert rep.fallback and rep.status == "fallback: injected failure"
    np.testing.assert_array_equal(rep.held, [True, True, False, False])
    np.testing.assert_array_equal(us[:2], np.zeros((2, 3)))
    ref, _ = NCBFFilter([disc(1.0)] * 2, [dyn] * 2).certify(X[2:], U[2:])
    np.testing.assert_allclose(us[2:], ref, atol=1e-9)
    assert f.fallback_count == 1


@pytest.mark.parametrize("backend", ["goldfarb_idnani", "daqp"])
def test_rows_with_nan_hold_only_their_group(backend):
    """Rows whose data a solver cannot use (NaN in one group's row) through ``solve_rows``, compiled (the
    default backend) and in Python ('daqp'): every stage fails for that group, so its agents get their stop
    input, flagged; the other group gets exactly its own QP's answer; nothing NaN comes out."""
    from shields._sparse import RowMatrix
    from shields.formulations import Blocks

    dyn = Integrator()
    f = NCBFFilter([disc(1.0)] * 4, [dyn] * 4, config=ShieldConfig(backend=backend))
    assert f.compiled_stages(Blocks(C=np.zeros((0, 12)), lo=np.zeros(0), hi=np.zeros(0))) == (backend != "daqp")
    C = np.zeros((2, 12))
    C[0, [0, 3]] = (np.nan, -1.0)  # agents 0 and 1: x_0 - x_1 >= 1 with a NaN
    C[1, [6, 9]] = (1.0, -1.0)  # agents 2 and 3: x_2 - x_3 >= 1
    lo, hi = np.array([1.0, 1.0]), np.full(2, np.inf)
    u_nom = np.zeros(12)
    u_nom[[0, 6]] = (-1.0, -1.0)
    v, status, slack, held = f.solve_rows(Blocks(C=RowMatrix.from_dense(C), lo=lo, hi=hi), u_nom)
    assert status.startswith("fallback: ") and f.fallback_count == 1
    np.testing.assert_array_equal(held, [True, True, False, False])
    np.testing.assert_array_equal(v[:6], np.zeros(6))
    # the other group: its relaxed QP (the stop input violates its row), min (x_2 + 1)^2 + x_3^2 + w s^2
    # s.t. x_2 - x_3 + s >= 1: multiplier l = 2 / (1 + 1 / (2 w)), x_2 = l / 2 - 1, x_3 = -l / 2
    w = f.config.recovery_weight
    lam = 2.0 / (1.0 + 1.0 / (2.0 * w))
    np.testing.assert_allclose(v[[6, 9]], [lam / 2 - 1.0, -lam / 2], atol=1e-8)
    assert np.all(np.isfinite(v)) and slack == pytest.approx(1.0)  # the held group's slack at its room


def test_colliding_state_is_flagged_and_other_pairs_still_enforced():
    """Continuous-time rows cannot use an intersecting pair (h has no gradient there): it is left out."""
    dyn = Integrator()
    f = NCBFFilter([disc(1.0), disc(1.0), disc(1.0)], [dyn] * 3, config=ShieldConfig(formulation="envelope"))
    X = np.array([[0.0, 0.0, 0.0], [1.0, 0.0, 0.0], [10.0, 0.0, 0.0]])  # 0 and 1 overlap
    U = np.array([[0.0, 0.0, 0.0], [2.0, 0.0, 0.0], [-2.0, 0.0, 0.0]])
    us, rep = f.certify(X, U)
    assert rep.colliding and not rep.fallback
    assert rep.h_min[0] == 0.0 and rep.h_min[1] == 0.0
    assert np.all(np.isfinite(us))
    # pair (1, 2) is 7 m apart, h = 49: closing at 4 m/s is allowed only down to -alpha (h - margin)
    hdot = -2 * 7.0 * (us[2, 0] - us[1, 0])
    assert hdot >= -(49.0 - 0.1) - 1e-7


def test_overlapping_pair_is_pushed_apart_through_its_signed_distance():
    """The sampled rows use the signed distance (minus the penetration depth): two overlapping discs whose
    nominal inputs push them further in are driven apart at the decay rate towards the margin."""
    dyn = Integrator()
    f = NCBFFilter([disc(1.0), disc(1.0)], [dyn] * 2)
    X = np.array([[0.0, 0.0, 0.0], [1.5, 0.0, 0.0]])  # penetration 0.5
    U = np.array([[2.0, 0.0, 0.0], [-2.0, 0.0, 0.0]])
    us, rep = f.certify(X, U)
    assert rep.colliding and rep.status == "solved"
    np.testing.assert_allclose(rep.pair_distance, [-0.5], atol=1e-12)
    gamma = 1 - np.exp(-0.1)
    hs = (1 - gamma) * (-0.25) + gamma * 0.1
    T = -np.sqrt(-hs)
    np.testing.assert_allclose(rep.period_bound, [-0.5], atol=1e-9)  # the start of the period
    end = -0.5 + 0.1 * (us[1, 0] - us[0, 0])
    assert end >= T - 1e-9 and us[1, 0] > us[0, 0]  # pushed apart


def test_osqp_matches_daqp_on_a_mixed_step():
    shapes = [Superellipse(1.5, 1.0, 4), Ellipse(1.6, 0.8), ConvexPolygon.regular(5, 1.0)]
    dyn = [Integrator(), Unicycle(), Integrator()]
    X = np.array([[0.0, 0.0, 0.3], [3.4, 0.5, 2.0], [1.0, 3.0, -0.4]])
    U = np.array([[1.5, 0.8, 0.4], [1.8, 0.5, 0.0], [0.0, -2.0, 0.7]])
    u1, r1 = NCBFFilter(shapes, dyn, config=ShieldConfig(backend="daqp")).certify(X, U)
    f2 = NCBFFilter(shapes, dyn, config=ShieldConfig(backend="osqp"))
    u2, r2 = f2.certify(X, U)
    assert r1.intervened.any()
    np.testing.assert_allclose(u1, u2, atol=1e-6)
    # built once, updated afterwards: a second step of the same structure does not rebuild
    f2.certify(X + 0.01, U)
    assert f2.backend.rebuilds == 1


def test_filter_pickles_before_and_after_use():
    f = two_discs(ShieldConfig(backend="osqp"))
    X = np.array([[0.0, 0.0, 0.0], [3.0, 0.0, 0.0]])
    U = np.array([[1.0, 0.0, 0.0], [-1.0, 0.0, 0.0]])
    u1, _ = f.certify(X, U)
    g = pickle.loads(pickle.dumps(f))
    u2, _ = g.certify(X, U)
    np.testing.assert_allclose(u1, u2, atol=1e-7)


def test_obstacle_rows_have_no_obstacle_inputs():
    wall = ConvexPolygon.rectangle(0.4, 6.0)
    f = NCBFFilter([disc(0.5)], [Integrator()], [wall], np.array([[2.0, 0.0, 0.0]]),
                   config=ShieldConfig(formulation="envelope"))
    X = np.array([[0.0, 0.0, 0.0]])
    us, rep = f.certify(X, np.array([[2.0, 0.0, 0.0]]))
    d = 2.0 - 0.2 - 0.5
    h = d * d
    # h_dot = -2 d v_x >= -(h - 0.1)  ->  v_x <= (h - 0.1) / (2 d)
    assert us[0, 0] == pytest.approx((h - 0.1) / (2 * d), abs=1e-6)
    res = min_distance(disc(0.5), X[0], wall, [2.0, 0.0, 0.0])
    assert rep.h_min[0] == pytest.approx(res.h)


def test_sampled_obstacle_row_closed_form():
    """Disc against a wall, sampled rows: ``d - dt v_x >= T``, so ``v_x <= (d - T) / dt``."""
    wall = ConvexPolygon.rectangle(0.4, 6.0)
    f = NCBFFilter([disc(0.5)], [Integrator()], [wall], np.array([[2.0, 0.0, 0.0]]))
    us, rep = f.certify(np.zeros((1, 3)), np.array([[2.0, 0.5, 1.0]]))
    d = 2.0 - 0.2 - 0.5
    gamma = 1 - np.exp(-0.1)
    T = np.sqrt((1 - gamma) * d * d + gamma * 0.1)
    np.testing.assert_allclose(us[0], [(d - T) / 0.1, 0.5, 1.0], atol=1e-6)
    assert rep.num_rows == 1


def test_padding_entries_are_ignored_and_odd_dtypes_rejected():
    """A unicycle's padded third entry is not an input: NaN there neither fails nor reaches the report;
    complex or text inputs are rejected naming the argument."""
    f = NCBFFilter([disc(1.0), disc(1.0)], [Integrator(), Unicycle()])
    X = np.array([[0.0, 0.0, 0.0], [3.0, 0.0, np.pi]])
    us, rep = f.certify(X, np.array([[1.0, 0.0, 0.0], [1.0, 0.2, np.nan]]))
    assert np.all(np.isfinite(rep.correction)) and np.all(np.isfinite(us)) and us[1, 2] == 0.0
    with pytest.raises(ValueError, match="complex"):
        f.certify(X, np.zeros((2, 3), dtype=complex))
    with pytest.raises(ValueError, match="u_nominal"):
        f.certify(X, np.array([["a", "b", "c"], ["d", "e", "f"]]))
    with pytest.raises(ValueError, match="state"):
        f.certify("poses", np.zeros((2, 3)))


@pytest.mark.parametrize("scale", [1.0, 1e200])
def test_compiled_stacking_matches_the_padded_arrays(scale):
    """The filter's compiled stack / unstack / finish give what the masked numpy expressions give: active
    entries in agent order, zero padding, per-agent norms (at 1e200 through the overflow-safe branch)."""
    from shields._stacking import finish, stack, unstack
    from shields.ncbf import correction

    filt = NCBFFilter([Ellipse(0.3, 0.2), Ellipse(0.3, 0.2), Ellipse(0.2, 0.1)],
                      [Unicycle(), Integrator(), Unicycle()], config=ShieldConfig(dt=0.1))
    rng = np.random.default_rng(0)
    U = rng.uniform(-3, 3, (filt.n, filt.m_max)) * scale
    lo, hi = filt._u_sat
    np.testing.assert_array_equal(filt._stack(U), np.minimum(np.maximum(U[filt._mask], lo), hi))
    u, u_nom = rng.uniform(-2, 2, filt.n_u) * scale, rng.uniform(-2, 2, filt.n_u) * scale
    padded = np.zeros((filt.n, filt.m_max))
    padded[filt._mask] = u
    np.testing.assert_array_equal(filt._unstack(u), padded)
    nom = np.zeros((filt.n, filt.m_max))
    nom[filt._mask] = u_nom
    out, corr, moved = np.empty((filt.n, filt.m_max)), np.empty(filt.n), np.empty(filt.n, np.bool_)
    finish(u, u_nom, filt._rows, filt._cols, out, corr, moved, 1e-9)
    np.testing.assert_array_equal(out, padded)
    expect = np.array([np.linalg.norm((padded[i] - nom[i]) / scale) * scale for i in range(filt.n)])
    np.testing.assert_allclose(corr, expect, rtol=1e-14)
    assert np.all(np.isfinite(corr)) and moved.all()
    c2, m2 = correction(nom, padded)
    np.testing.assert_array_equal(c2, corr)
    np.testing.assert_array_equal(m2, moved)
    out2 = np.empty((2, filt.n_u))
    stack(np.concatenate([U, 2 * U]), filt._rows, filt._cols, lo, hi, out2)  # two worlds
    np.testing.assert_array_equal(out2[1], filt._stack(2 * U))
    back = np.empty((2 * filt.n, filt.m_max))
    unstack(out2, filt._rows, filt._cols, back)
    np.testing.assert_array_equal(back[filt.n:][filt._mask], out2[1])


def test_compiled_input_matrix_is_g():
    """dynamics._closed_form.input_rows is g(x) of eqs. (36) and (37) (closed form, every world's rows)."""
    from convex_nav.dynamics._closed_form import INTEGRATOR, UNICYCLE, input_rows

    rng = np.random.default_rng(1)
    X = rng.uniform(-4, 4, (6, 3))  # two worlds of three agents
    G = np.full((6, 3, 3), 7.0)
    input_rows(UNICYCLE, X, np.array([0, 2], dtype=np.int64), 3, G)
    input_rows(INTEGRATOR, X, np.array([1], dtype=np.int64), 3, G)
    for r in range(6):
        th = X[r, 2]
        if r % 3 == 1:
            np.testing.assert_array_equal(G[r], np.eye(3))
        else:
            np.testing.assert_allclose(G[r, :, :2], [[np.cos(th), 0], [np.sin(th), 0], [0, 1]], rtol=0, atol=1e-16)
            assert np.all(G[r, :, 2] == 7.0)  # columns past the model's inputs untouched
    expect = np.stack([[[np.cos(t), 0.0], [np.sin(t), 0.0], [0.0, 1.0]] for t in X[:, 2]])
    np.testing.assert_allclose(Unicycle().g_batch(X), expect, rtol=0, atol=1e-16)
