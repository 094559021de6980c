"""Deadlock resolution (shields.deadlock): it changes only what the QP is asked, never its rows; stalled
agents detour by the right-hand rule and reach their goals where today's shield jams; the vector env
stays world by world the ParallelEnv."""

from __future__ import annotations

import numpy as np
import pytest

import convex_nav
from agents.navigation import Navigator
from agents.nominal import Proportional
from agents.policy import ScriptedPolicy
from convex_nav.dynamics import Integrator, Unicycle
from convex_nav.geometry import ConvexPolygon
from shields import NCBFFilter, NCBFShield, ShieldConfig
from shields.deadlock import DeadlockConfig, DeadlockResolver
from train.evaluate import run_episode


# --- the configuration ------------------------------------------------------------------------------------

@pytest.mark.parametrize("field, value", [("window", 0), ("window", 1.5), ("stall_ratio", 1.5), ("priority", 0.0),
                                          ("min_weight", -1.0), ("block_distance", -0.1), ("align", float("nan")),
                                          ("min_detour", 100), ("corner_turns", True),
                                          ("arrived_weight", 0.0), ("arrived_weight", 2.0), ("obstacles", "no")])
def test_config_rejects_bad_values_naming_the_field(field, value):
    with pytest.raises(ValueError, match=field):
        DeadlockConfig(**{field: value})


def test_option_forms():
    assert DeadlockConfig.from_option(True) == DeadlockConfig()
    assert DeadlockConfig.from_option(False) is None and DeadlockConfig.from_option(None) is None
    assert DeadlockConfig.from_option({"window": 5}).window == 5
    cfg = DeadlockConfig(speed=0.5)
    assert DeadlockConfig.from_option(cfg) is cfg
    with pytest.raises(ValueError, match="deadlock: unknown field"):
        DeadlockConfig.from_option({"windw": 5})
    with pytest.raises(ValueError, match="deadlock: expected"):
        DeadlockConfig.from_option("yes")
    with pytest.raises(ValueError, match="deadlock: unknown field"):
        NCBFShield(convex_nav.parallel_env("circle_swap", n_agents=2), deadlock={"bogus": 1})


# --- the QP's weights ---------------------------------------------------------------------------------------

def _head_on(gap: float = 0.8):
    shapes = [ConvexPolygon.rectangle(1.0, 1.0), ConvexPolygon.rectangle(1.0, 1.0)]
    filt = NCBFFilter(shapes, [Integrator(), Integrator()], config=ShieldConfig(margin=0.1, dt=0.1))
    X = np.array([[0.0, 0.0, 0.0], [1.0 + gap, 0.0, 0.0]])
    U = np.array([[2.0, 0.0, 0.0], [-2.0, 0.0, 0.0]])
    return filt, X, U


def test_weights_leave_the_rows_and_shift_the_correction_to_the_lighter_agent():
    filt, X, U = _head_on()
    us_equal, rep_equal = filt.certify(X, U)
    us_w, rep_w = filt.certify(X, U, weights=[1.0, 1e-3])
    # the same rows hold at both answers: the certified bounds reach the same target
    assert rep_equal.status == rep_w.status == "solved"
    assert rep_w.period_bound.min() == pytest.approx(rep_equal.period_bound.min(), abs=1e-9)
    # equal weights split the correction; the light agent takes (almost) all of it
    assert rep_equal.correction[0] == pytest.approx(rep_equal.correction[1], rel=1e-6)
    assert rep_w.correction[0] < 0.01 * rep_w.correction[1]
    assert us_w[0, 0] > us_equal[0, 0]


def test_weighted_projection_matches_an_independent_solver():
    cvxpy = pytest.importorskip("cvxpy")
    filt, X, U = _head_on(0.5)
    w = np.array([2.0, 0.25])
    us, rep = filt.certify(X, U, weights=w)
    # the rows of this step, as the filter built them, solved by cvxpy with the weighted cost
    st = filt.formulation.step(X, *filt.drift_and_input(X))
    C = st.blocks.C.toarray() if hasattr(st.blocks.C, "toarray") else np.asarray(st.blocks.C)
    u = cvxpy.Variable(filt.n_u)
    unom = filt._stack(U)
    cost = cvxpy.sum(cvxpy.multiply(np.repeat(w, filt.m_dims), cvxpy.square(u - unom)))
    prob = cvxpy.Problem(cvxpy.Minimize(cost), [C @ u >= st.blocks.lo, u >= filt.u_low, u <= filt.u_high])
    prob.solve(solver="CLARABEL")
    np.testing.assert_allclose(filt._stack(us), u.value, atol=1e-6)


@pytest.mark.parametrize("weights, match", [([1.0], "weights"), ([1.0, 0.0], "weights"), ([1.0, np.inf], "weights"),
                                            ([[1.0, 1.0]], "weights"), ("ab", "weights")])
def test_bad_weights_raise_and_leave_the_filter_as_it_was(weights, match):
    filt, X, U = _head_on()
    before = filt.steps
    with pytest.raises(ValueError, match=match):
        filt.certify(X, U, weights=weights)
    assert filt.steps == before


# --- the resolver -------------------------------------------------------------------------------------------

def test_agents_that_are_not_stalled_keep_their_nominal_input():
    res = DeadlockResolver([Integrator(), Unicycle()])
    X = np.zeros((1, 2, 3))
    X[0, 1, 0] = 5.0
    U = np.array([[[1.0, 0.5, 0.1], [1.5, -0.3, 0.0]]])
    contacts = [(np.array([[0, 1]]), np.array([0.5]), np.array([[1.0, 0.0]]))]
    for _ in range(30):  # the filter leaves the inputs alone: no stall, ever
        out, w = res.adjust(X, U, contacts)
        assert out is U
        res.observe(out, U)
    assert not res.detouring.any() and res.detours[0] == 0
    np.testing.assert_array_equal(w, [[1.0, 0.5]])


def test_a_stalled_agent_detours_by_the_right_hand_rule():
    res = DeadlockResolver([Integrator(), Integrator()], DeadlockConfig(window=3))
    X = np.array([[[0.0, 0.0, 0.0], [1.5, 0.0, 0.0]]])
    U = np.array([[[2.0, 0.0, 0.0], [-2.0, 0.0, 0.0]]])
    contacts = [(np.array([[0, 1]]), np.array([0.35]), np.array([[1.0, 0.0]]))]
    for _ in range(10):  # the filter stops both: a jam
        out, _ = res.adjust(X, U, contacts)
        res.observe(out, np.zeros_like(out))
    assert res.detouring.all()
    # agent 0 heads east into agent 1: its right is south; agent 1 heads west: its right is north
    assert out[0, 0, 1] < 0 < out[0, 1, 1]
    # and both keep a component away from the other (retreat), at the detour speed
    assert out[0, 0, 0] < 0 < out[0, 1, 0]
    np.testing.assert_allclose(np.hypot(out[0, :, 0], out[0, :, 1]), 0.8 * 2.0)


def test_priorities_rank_arrived_agents_last_and_keep_them_there():
    res = DeadlockResolver([Integrator()] * 3)
    w = res.weights(np.array([[False, True, False]]))
    np.testing.assert_array_equal(w, [[1.0, 0.05, 0.5]])
    w = res.weights(np.array([[False, False, False]]))  # nudged off its goal: still an arrived agent
    np.testing.assert_array_equal(w, [[1.0, 0.05, 0.5]])
    res.reset()
    np.testing.assert_array_equal(res.weights(np.zeros((1, 3), bool)), [[1.0, 0.5, 0.25]])
    by_rank = DeadlockResolver([Integrator()] * 3, DeadlockConfig(arrived_weight=None))
    np.testing.assert_array_equal(by_rank.weights(np.array([[False, True, False]])), [[1.0, 0.25, 0.5]])


def test_compiled_step_arithmetic_is_the_numpy_expressions_value_for_value():
    """The resolver's per-step kernels (shields._deadlock) against the numpy expressions they replaced, bit for
    bit, over random worlds: three inputs (a unicycle's two plus padding and an integrator's three), inputs
    that hardly move (r = 1), agents at the goal, weights by rank with and without an arrived weight."""
    from shields._deadlock import observe_progress, priority_weights, stall_start

    rng = np.random.default_rng(7)
    B, n, m = 40, 6, 3
    for trial in range(20):
        scale = rng.uniform(0.1, 3.0, (n, m))
        a = rng.normal(size=(B, n, m)) * rng.choice([1e-4, 1.0, 10.0], size=(B, n, 1))
        s = a + rng.normal(size=(B, n, m))
        p0 = rng.uniform(-0.5, 1.0, (B, n))
        window = float(rng.integers(1, 20))
        aa, ss = a * scale, s * scale
        nn = (aa * aa).sum(axis=-1)
        moving = nn > 1e-4
        r = np.where(moving, (aa * ss).sum(axis=-1) / np.where(moving, nn, 1.0), 1.0)
        want = p0 + (np.minimum(r, 1.0) - p0) / window
        got = p0.copy()
        observe_progress(a, s, scale, got, window)
        np.testing.assert_array_equal(got, want)
        assert not moving.all()  # the r = 1 branch is taken
        reached = rng.random((B, n)) < 0.3
        by_rank = np.maximum(0.5 ** np.arange(n), 1e-4)
        key = np.where(reached, n, 0) + np.arange(n)
        ranked = by_rank[np.argsort(np.argsort(key, axis=1, kind="stable"), axis=1, kind="stable")]
        for arrived in (-1.0, 0.05):
            w = np.empty((B, n))
            priority_weights(reached, by_rank, arrived, w)
            np.testing.assert_array_equal(w, ranked if arrived < 0 else np.where(reached, arrived, ranked))
        detour = rng.integers(0, 3, (B, n)) * (rng.random((B, n)) < 0.3)
        other = rng.random(n) < 0.2
        started = np.empty((B, n), np.bool_)
        want_started = (p0 < 0.3) & ~reached & (detour == 0) & ~other[None]
        want_detour = np.where(reached, 0, detour)
        prog = p0.copy()
        any_active = stall_start(prog, detour, reached, other, 0.3, started)
        np.testing.assert_array_equal(started, want_started)
        np.testing.assert_array_equal(detour, want_detour)
        np.testing.assert_array_equal(prog, np.where(reached, 1.0, p0))
        assert any_active == bool((want_started | (want_detour > 0)).any())


# --- closed loops: the jams of today's shield, resolved, without a collision ----------------------------------

JAMS = [
    ("narrow_gap", {"n_agents": 1}, (0,)),
    ("narrow_gap", {"n_agents": 2}, (0,)),
    ("narrow_gap", {"n_agents": 2, "enclosed": False}, (0,)),
    ("circle_swap", {"n_agents": 8, "random_rotation": False}, (0,)),
    ("random", {"n_agents": 6, "n_obstacles": 4, "max_cycles": 300}, (0, 1, 2)),
]


@pytest.mark.slow
@pytest.mark.parametrize("scenario, options, seeds", JAMS, ids=[f"{s}-{o}" for s, o, _ in JAMS])
def test_jams_of_the_plain_shield_resolve_without_collisions(scenario, options, seeds):
    today = NCBFShield(convex_nav.parallel_env(scenario, **options), deadlock=False)
    new = NCBFShield(convex_nav.parallel_env(scenario, **options))
    for seed in seeds:
        before, _ = run_episode(today, ScriptedPolicy(Proportional()), seed)
        assert not before.finished and before.safe  # the plain shield is safe and stuck
        after, _ = run_episode(new, ScriptedPolicy(Navigator()), seed)
        assert after.success and after.collision_events == 0, (scenario, seed, after.length)


@pytest.mark.slow
def test_shield_side_resolution_alone_frees_a_symmetric_swap():
    """The paper's straight-at-the-goal controllers, only the shield changed."""
    env = NCBFShield(convex_nav.parallel_env("circle_swap", n_agents=8, random_rotation=False))
    rec, _ = run_episode(env, ScriptedPolicy(Proportional()), 0)
    assert rec.success and env.resolver.detours[0] > 0


def test_unicycles_turn_towards_the_detour_direction_and_may_reverse():
    res = DeadlockResolver([Unicycle(), Unicycle()], DeadlockConfig(window=2))
    # two unicycles nose to nose along x
    X = np.array([[[0.0, 0.0, 0.0], [1.5, 0.0, np.pi]]])
    U = np.array([[[2.0, 0.0], [2.0, 0.0]]])
    contacts = [(np.array([[0, 1]]), np.array([0.35]), np.array([[1.0, 0.0]]))]
    for _ in range(8):
        out, _ = res.adjust(X, U, contacts)
        res.observe(out, np.zeros_like(out))
    # each one's detour direction is to its right and slightly back (101 degrees from its heading): the
    # smaller turn is 79 degrees to the left, then reversing; far from aligned, so it turns in place first
    assert res.detouring.all()
    np.testing.assert_array_equal(out[0, :, 0], [0.0, 0.0])
    assert out[0, 0, 1] > 0 and out[0, 1, 1] > 0


# --- the vector env ------------------------------------------------------------------------------------------

@pytest.mark.slow
def test_vector_env_with_deadlock_resolution_is_the_parallel_env_bit_for_bit():
    opts = {"n_agents": 6, "random_rotation": False, "max_cycles": 80}
    B = 3
    venv = convex_nav.vector_env("circle_swap", num_envs=B, shield="ncbf", **opts)
    obs_v, _ = venv.reset(seed=10)
    envs = [NCBFShield(convex_nav.parallel_env("circle_swap", **opts)) for _ in range(B)]
    for w, e in enumerate(envs):
        o, _ = e.reset(seed=10 + w)
        np.testing.assert_array_equal(np.stack([o[a] for a in e.possible_agents]), obs_v[w])
    ctrl = Proportional()
    detours = 0
    for _ in range(80):
        U = np.stack([ctrl(e.unwrapped.world) for e in envs])
        A = np.stack([e.unwrapped.inputs_to_actions(U[w]) for w, e in enumerate(envs)])
        obs_v, rew_v, term_v, trunc_v, info_v = venv.step(A)
        for w, e in enumerate(envs):
            o, r, te, tr, inf = e.step(dict(zip(e.possible_agents, A[w])))
            np.testing.assert_array_equal(np.stack([o[a] for a in e.possible_agents]),
                                          info_v["final_obs"][w])
            np.testing.assert_array_equal(info_v["shield_u_safe"][w],
                                          np.stack([inf[a]["shield"]["u_safe"] for a in e.possible_agents]))
            np.testing.assert_array_equal(info_v["shield_correction"][w],
                                          [inf[a]["shield_correction"] for a in e.possible_agents])
            detours += int(e.resolver.detours[0])
        if term_v.any() or trunc_v.any():
            break
    assert detours > 0  # the comparison covered detours


def test_resolver_rejects_arrays_of_the_wrong_shape_naming_them():
    """The compiled per-step kernels read exactly (B, n[, m_max]): other shapes are a ValueError naming the
    argument, and leave the resolver's state as it was; one world's (n,) flags are taken for B = 1 only."""
    res = DeadlockResolver([Integrator(), Unicycle(), Integrator()], num_worlds=2)
    res.progress[:] = 0.5
    before = res.progress.copy()
    with pytest.raises(ValueError, match="u_asked: expected shape"):
        res.observe(np.zeros((2, 3, 2)), np.zeros((2, 3, 3)))
    with pytest.raises(ValueError, match="u_safe: expected shape"):
        res.observe(np.zeros((2, 3, 3)), np.zeros((2, 4, 3)))
    for bad in (np.zeros((2, 4), bool), np.zeros(3, bool), np.zeros((2, 1), bool), np.True_, np.zeros((2, 3))):
        with pytest.raises(ValueError, match="at_goal: expected booleans"):  # (one world's flags only for B = 1)
            res.weights(bad)
    np.testing.assert_array_equal(res.progress, before)
    assert not res.reached.any()
    one = DeadlockResolver([Integrator(), Integrator()])
    np.testing.assert_array_equal(one.weights(np.array([True, False])), [[0.05, 1.0]])
