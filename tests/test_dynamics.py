"""Dynamics: control-affinity, bounds, closed forms against RK4 and against hand-derived values."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from convex_nav.dynamics import Dynamics, Integrator, Unicycle, wrap_angle

MODELS = [Integrator(v_max=2.0, omega_max=1.0), Unicycle(v_max=2.0, omega_max=1.5)]

finite = st.floats(-10.0, 10.0, allow_nan=False)
poses = st.tuples(finite, finite, st.floats(-np.pi, np.pi)).map(np.array)


def _input(model: Dynamics, frac: np.ndarray) -> np.ndarray:
    return model.u_low + (frac[: model.input_dim] + 1.0) / 2.0 * (model.u_high - model.u_low)


@pytest.mark.parametrize("model", MODELS, ids=lambda m: type(m).__name__)
def test_shapes_and_bounds(model: Dynamics) -> None:
    x = np.array([0.3, -1.0, 0.7])
    assert model.state_dim == 3
    assert model.f(x).shape == (3,)
    assert model.g(x).shape == (3, model.input_dim)
    assert model.u_low.shape == model.u_high.shape == (model.input_dim,)
    assert np.all(model.u_low < model.u_high)
    assert np.allclose(model.clip(10 * model.u_high), model.u_high)
    assert np.allclose(model.clip(10 * model.u_low), model.u_low)


def test_input_dims_and_paper_matrices() -> None:
    x = np.array([1.0, 2.0, 0.5])
    assert Integrator.input_dim == 3 and Unicycle.input_dim == 2
    assert np.array_equal(Integrator().g(x), np.eye(3))  # eq. (36)
    assert np.allclose(Unicycle().g(x), [[np.cos(0.5), 0.0], [np.sin(0.5), 0.0], [0.0, 1.0]])  # eq. (37)
    assert np.array_equal(Integrator().f(x), np.zeros(3))
    assert np.array_equal(Unicycle().f(x), np.zeros(3))
    assert np.allclose(Unicycle(v_max=2.0, v_min=-0.5).u_low, [-0.5, -1.0])
    assert np.allclose(Integrator(v_max=3.0, omega_max=0.5).u_high, [3.0, 3.0, 0.5])


@pytest.mark.parametrize("model", MODELS, ids=lambda m: type(m).__name__)
@settings(max_examples=20, deadline=None)
@given(x=poses)
def test_pose_independent_flag_is_true_to_the_model(model: Dynamics, x: np.ndarray) -> None:
    """A model flagged pose-independent (the shield evaluates its f, g once) has the same f, g at every
    pose; the unicycle's g turns with the heading, so it must not carry the flag."""
    origin = np.zeros(3)
    same = np.array_equal(model.f(x), model.f(origin)) and np.array_equal(model.g(x), model.g(origin))
    if model.pose_independent:
        assert same
    assert Integrator.pose_independent and not Unicycle.pose_independent


@pytest.mark.parametrize("model", MODELS, ids=lambda m: type(m).__name__)
@settings(max_examples=40, deadline=None)
@given(x=poses, u1=st.lists(finite, min_size=3, max_size=3), u2=st.lists(finite, min_size=3, max_size=3), a=finite)
def test_control_affine(model: Dynamics, x: np.ndarray, u1: list[float], u2: list[float], a: float) -> None:
    """xdot(x, u) - f(x) is linear in u: xdot(x, u1 + a u2) = xdot(x, u1) + a (xdot(x, u2) - f(x))."""
    m = model.input_dim
    v1, v2 = np.array(u1[:m]), np.array(u2[:m])
    lhs = model.xdot(x, v1 + a * v2)
    rhs = model.xdot(x, v1) + a * (model.xdot(x, v2) - model.f(x))
    assert np.allclose(lhs, rhs, atol=1e-9)
    assert np.allclose(model.xdot(x, np.zeros(m)), model.f(x))


@pytest.mark.parametrize("model", MODELS, ids=lambda m: type(m).__name__)
@settings(max_examples=60, deadline=None)
@given(x=poses, frac=st.lists(st.floats(-1, 1), min_size=3, max_size=3).map(np.array), dt=st.floats(0.01, 0.5))
def test_closed_form_matches_rk4(model: Dynamics, x: np.ndarray, frac: np.ndarray, dt: float) -> None:
    u = _input(model, frac)
    exact = model.step(x, u, dt)
    rk4 = model.step_rk4(x, u, dt, substeps=64)
    assert np.allclose(exact[:2], rk4[:2], atol=1e-9)
    assert abs(wrap_angle(exact[2] - rk4[2])) < 1e-9
    assert -np.pi <= exact[2] < np.pi


def test_unicycle_known_arcs() -> None:
    uni = Unicycle(v_max=5.0, omega_max=5.0)
    # a quarter circle of radius v/omega = 1 from the origin heading +x ends at (1, 1) heading +y
    out = uni.step([0.0, 0.0, 0.0], [np.pi / 2, np.pi / 2], 1.0)
    assert np.allclose(out, [1.0, 1.0, np.pi / 2], atol=1e-12)
    # straight line
    assert np.allclose(uni.step([1.0, 2.0, np.pi / 2], [2.0, 0.0], 0.5), [1.0, 3.0, np.pi / 2], atol=1e-15)
    # turning on the spot
    assert np.allclose(uni.step([1.0, 2.0, 0.0], [0.0, 1.0], 0.5), [1.0, 2.0, 0.5])


@pytest.mark.parametrize("omega", [0.0, 1e-14, -1e-9, 1e-6, 0.0999, 0.1001, -0.3, 2.0])
def test_unicycle_small_omega_is_continuous(omega: float) -> None:
    """Both sides of the series threshold and omega = 0 agree with RK4 and with the exact arc."""
    uni = Unicycle(v_max=2.0, omega_max=3.0)
    x = np.array([0.5, -0.25, 1.1])
    u = np.array([1.7, omega])
    dt = 0.1
    out = uni.step(x, u, dt)
    assert np.allclose(out, uni.step_rk4(x, u, dt, substeps=50), atol=1e-12)
    if abs(omega) > 1e-3:
        th1 = x[2] + omega * dt
        ref = x[:2] + u[0] / omega * np.array([np.sin(th1) - np.sin(x[2]), np.cos(x[2]) - np.cos(th1)])
        assert np.allclose(out[:2], ref, atol=1e-12)
    assert np.all(np.isfinite(out))


def test_integrator_closed_form_and_wrap() -> None:
    integ = Integrator(v_max=2.0, omega_max=1.0)
    out = integ.step([1.0, 1.0, 3.1], [1.0, -2.0, 1.0], 0.1)
    assert np.allclose(out, [1.1, 0.8, 3.2 - 2 * np.pi])
    batch = integ.step_batch(np.zeros((4, 3)), np.tile([1.0, 0.5, -0.5], (4, 1)), 0.2)
    assert np.allclose(batch, np.tile([0.2, 0.1, -0.1], (4, 1)))


def test_wrap_angle() -> None:
    assert np.allclose(wrap_angle([np.pi, -np.pi, 3 * np.pi, 0.1]), [-np.pi, -np.pi, -np.pi, 0.1])


def test_batch_equals_single() -> None:
    rng = np.random.default_rng(3)
    for model in MODELS:
        X = rng.uniform(-3, 3, (7, 3))
        U = np.array([_input(model, rng.uniform(-1, 1, 3)) for _ in range(7)])
        B = model.step_batch(X, U, 0.1)
        for k in range(7):
            assert np.allclose(B[k], model.step(X[k], U[k], 0.1), atol=1e-14)


def test_bad_arguments_raise_naming_them() -> None:
    uni = Unicycle()
    with pytest.raises(ValueError, match="v_max"):
        Unicycle(v_max=-1.0)
    with pytest.raises(ValueError, match="omega_max"):
        Integrator(omega_max=float("nan"))
    with pytest.raises(ValueError, match="v_min"):
        Unicycle(v_max=1.0, v_min=2.0)
    with pytest.raises(ValueError, match="u:"):
        uni.step([0, 0, 0], [1.0, 2.0, 3.0], 0.1)
    with pytest.raises(ValueError, match="u:"):
        uni.step([0, 0, 0], [np.nan, 0.0], 0.1)
    with pytest.raises(ValueError, match="x:"):
        uni.step([0, 0], [1.0, 0.0], 0.1)
    with pytest.raises(ValueError, match="dt"):
        uni.step([0, 0, 0], [1.0, 0.0], 0.0)


def test_models_are_immutable_and_hashable() -> None:
    m = Integrator()
    with pytest.raises(AttributeError):
        m.v_max = 3.0  # type: ignore[misc]
    assert Integrator() == Integrator() and hash(Integrator()) == hash(Integrator())
    assert Integrator() != Integrator(v_max=1.0)
    with pytest.raises(ValueError):
        m.u_high[0] = 5.0  # read-only bounds


def test_unknown_closed_form_codes_raise() -> None:
    """A model declaring a closed-form code the kernels do not implement is refused when its class is defined
    (a ValueError naming ``closed_form``), and the kernels themselves raise on such a code instead of running
    it as a unicycle."""
    from convex_nav.dynamics._closed_form import CODES, input_rows, step_rows

    with pytest.raises(ValueError, match="closed_form: Bad declares 7"):
        type("Bad", (Unicycle,), {"closed_form": 7})
    with pytest.raises(ValueError, match="closed_form"):
        type("Flag", (Unicycle,), {"closed_form": True})
    assert type("Fine", (Unicycle,), {"closed_form": -1}).closed_form == -1
    bad = max(CODES) + 1
    x = np.zeros((2, 3))
    with pytest.raises(ValueError, match="unknown closed-form code"):
        step_rows(bad, x, np.zeros((2, 2)), 0.1, np.empty((2, 3)))
    with pytest.raises(ValueError, match="unknown closed-form code"):
        input_rows(bad, x, np.array([0, 1]), 2, np.zeros((2, 3, 2)))
    out = np.empty((2, 3))  # the known codes still run
    step_rows(CODES[1], x, np.array([[1.0, 0.0], [0.0, 1.0]]), 0.1, out)
    np.testing.assert_allclose(out, [[0.1, 0.0, 0.0], [0.0, 0.0, 0.1]])
