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
    """Two unit discs 3 m apart driving at each other: the QP is one half-space, solved in closed form."""
    f = two_discs()
    X = np.array([[0.0, 0.0, 0.0], [3.0, 0.0, 0.0]])
    U = np.array([[1.0, 0.2, 0.0], [-1.0, 0.0, 0.0]])
    us, rep = f.certify(X, U)
    # h = (3 - 2)^2 = 1, grad_{p_a} h = (-2, 0), grad_{p_b} h = (2, 0); constraint a.u >= b
    a = np.array([-2.0, 0.0, 0.0, 2.0, 0.0, 0.0])
    b = -1.0 * (1.0 - 0.1)
    u0 = U.reshape(-1)
    expect = u0 + max(0.0, b - a @ u0) / (a @ a) * a
    assert rep.status == "solved" and not rep.fallback
    np.testing.assert_allclose(us.reshape(-1), expect, atol=1e-8)
    assert rep.intervened.all()
    np.testing.assert_allclose(rep.correction, np.linalg.norm((expect - u0).reshape(2, 3), axis=1), atol=1e-8)
    np.testing.assert_allclose(rep.h_min, [1.0, 1.0], atol=1e-12)
    # the enforced bound is active: predicted h_dot = -alpha (h - margin)
    np.testing.assert_allclose(rep.predicted_hdot, [b], atol=1e-8)


def test_no_intervention_when_moving_apart():
    f = two_discs()
    X = np.array([[0.0, 0.0, 0.0], [3.0, 0.0, 0.0]])
    U = np.array([[-1.0, 0.0, 0.3], [1.0, 0.5, 0.0]])
    us, rep = f.certify(X, U)
    np.testing.assert_allclose(us, U, atol=1e-9)
    assert not rep.intervened.any()


def test_unconstrained_beyond_radius_and_inputs_clipped():
    f = two_discs(ShieldConfig(radius=1.0))
    X = np.array([[0.0, 0.0, 0.0], [30.0, 0.0, 0.0]])
    U = np.array([[5.0, 0.0, 0.0], [0.0, 0.0, 0.0]])
    us, rep = f.certify(X, U)
    assert rep.status == "unconstrained" and rep.num_pairs == 0
    np.testing.assert_allclose(us[0], [2.0, 0.0, 0.0])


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
               {"formulation": "nope"}, {"backend": "cplex"}):
        with pytest.raises(ValueError, match=next(iter(kw))):
            ShieldConfig(**kw)


def test_infeasible_qp_falls_back_to_zero_and_is_counted():
    """Inside the margin with tiny input bounds the NCBF row cannot be met: u = 0, flagged."""
    f = two_discs(v_max=1e-3)
    X = np.array([[0.0, 0.0, 0.0], [2.1, 0.0, 0.0]])  # h = 0.01 < margin 0.1
    us, rep = f.certify(X, np.array([[1.0, 0.0, 0.0], [-1.0, 0.0, 0.0]]))
    assert rep.fallback and rep.status.startswith("fallback")
    np.testing.assert_array_equal(us, np.zeros((2, 3)))
    assert f.fallback_count == 1
    assert np.all(np.isfinite(us))


def test_colliding_state_is_flagged_and_other_pairs_still_enforced():
    dyn = Integrator()
    f = NCBFFilter([disc(1.0), disc(1.0), disc(1.0)], [dyn] * 3)
    X = np.array([[0.0, 0.0, 0.0], [1.0, 0.0, 0.0], [10.0, 0.0, 0.0]])  # 0 and 1 overlap
    U = np.array([[0.0, 0.0, 0.0], [2.0, 0.0, 0.0], [-2.0, 0.0, 0.0]])
    us, rep = f.certify(X, U)
    assert rep.colliding and not rep.fallback
    assert rep.h_min[0] == 0.0 and rep.h_min[1] == 0.0
    assert np.all(np.isfinite(us))
    # pair (1, 2) is 7 m apart, h = 49: closing at 4 m/s is allowed only down to -alpha (h - margin)
    hdot = -2 * 7.0 * (us[2, 0] - us[1, 0])
    assert hdot >= -(49.0 - 0.1) - 1e-7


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
    f = NCBFFilter([disc(0.5)], [Integrator()], [wall], np.array([[2.0, 0.0, 0.0]]))
    X = np.array([[0.0, 0.0, 0.0]])
    us, rep = f.certify(X, np.array([[2.0, 0.0, 0.0]]))
    d = 2.0 - 0.2 - 0.5
    h = d * d
    # h_dot = -2 d v_x >= -(h - 0.1)  ->  v_x <= (h - 0.1) / (2 d)
    assert us[0, 0] == pytest.approx((h - 0.1) / (2 * d), abs=1e-8)
    res = min_distance(disc(0.5), X[0], wall, [2.0, 0.0, 0.0])
    assert rep.h_min[0] == pytest.approx(res.h)
