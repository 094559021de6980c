"""The ParallelEnv: PettingZoo compliance, spaces, collisions, rewards, bad input, pickling, world accessor."""

from __future__ import annotations

import subprocess
import sys
from dataclasses import dataclass
from typing import ClassVar

import cloudpickle
import numpy as np
import pytest
from pettingzoo.test import api_test, parallel_api_test, parallel_seed_test

from convex_nav.distance import min_distance
from convex_nav.dynamics import Integrator
from convex_nav.env import OBS_SLOT_FEATURES, ConvexNavEnv, EnvConfig, World, parallel_env
from convex_nav.geometry import ConvexPolygon
from convex_nav.scenarios import SCENARIOS, AgentSpec, Layout, Scenario

NAMES = list(SCENARIOS)
SMALL = {"circle_swap": {"n_agents": 6}, "random": {"n_agents": 5, "n_obstacles": 3}}


def make(name: str, **kw: object) -> ConvexNavEnv:
    return ConvexNavEnv(name, **{**SMALL.get(name, {}), **kw})


# --- constructed scenarios ------------------------------------------------------------------------
@dataclass(frozen=True)
class TwoSquares(Scenario):
    """Two 2 x 2 squares on the x axis at +-x0 (integrators, 1 m/s), optional wall, chosen goals."""

    x0: float = 2.5
    goal: tuple[float, float] = (10.0, 0.0)
    wall: bool = False
    name: ClassVar[str] = "two_squares"

    def _agents(self) -> list[AgentSpec]:
        sq = ConvexPolygon.rectangle(2.0, 2.0)
        dyn = Integrator(v_max=1.0, omega_max=1.0)
        return [AgentSpec(sq, dyn), AgentSpec(sq, dyn)]

    def sample(self, rng: np.random.Generator) -> Layout:
        starts = [[-self.x0, 0.0, 0.0], [self.x0, 0.0, 0.0]]
        goals = [list(self.goal), [-self.goal[0], -self.goal[1] + 5.0]]
        if self.wall:
            return Layout(starts, goals, obstacles=(ConvexPolygon.rectangle(1.0, 6.0),), obstacle_poses=[[0.0, 0.0, 0.0]])
        return Layout(starts, goals)

    @property
    def extent(self) -> float:
        return 12.0


def move(env: ConvexNavEnv, v0: float, v1: float) -> tuple:
    """Agent 0 at x-speed v0, agent 1 at x-speed v1 (m/s, v_max = 1)."""
    return env.step({"agent_0": np.array([v0, 0.0, 0.0]), "agent_1": np.array([v1, 0.0, 0.0])})


# --- PettingZoo compliance ------------------------------------------------------------------------
@pytest.mark.parametrize("name", NAMES)
def test_parallel_api(name: str) -> None:
    parallel_api_test(make(name), num_cycles=300)


@pytest.mark.parametrize(
    "name, options",
    [
        ("narrow_gap", {"n_agents": 1}),
        ("random", {"n_agents": 1, "n_obstacles": 0}),
        ("random", {"n_agents": 3, "n_obstacles": 0, "n_neighbours": 0, "n_obstacles_observed": 0}),
        ("circle_swap", {"n_agents": 30, "n_neighbours": 8}),
    ],
)
def test_parallel_api_edge_sizes(name: str, options: dict) -> None:
    parallel_api_test(ConvexNavEnv(name, **options), num_cycles=40)


@pytest.mark.parametrize("name", NAMES)
def test_parallel_seed(name: str) -> None:
    parallel_seed_test(lambda: make(name), num_cycles=100)


def test_aec_module_and_registry() -> None:
    import pettingzoo

    from convex_nav import env_v0

    api_test(env_v0.env("circle_swap", n_agents=3), num_cycles=30)
    env_v0.register_envs()
    env_v0.register_envs()  # idempotent
    for env_id in env_v0.ENV_IDS:
        assert env_id in pettingzoo.parallel_registry and env_id in pettingzoo.aec_registry
    e = pettingzoo.make("parallel", "convex_nav/narrow_gap-v0", max_cycles=7)
    assert isinstance(e, ConvexNavEnv) and e.scenario.name == "narrow_gap" and e.max_cycles == 7
    e2 = pettingzoo.make("parallel", "convex_nav/ConvexNav-v0", scenario="circle_swap", n_agents=3)
    assert e2.num_agents == 0 and len(e2.possible_agents) == 3
    assert isinstance(parallel_env("paper_convex"), ConvexNavEnv)
    assert isinstance(env_v0.raw_env("paper_convex"), pettingzoo.AECEnv)


# --- spaces ---------------------------------------------------------------------------------------
@pytest.mark.parametrize("name", NAMES)
def test_observations_inside_spaces_over_random_rollouts(name: str) -> None:
    env = make(name, max_cycles=60)
    spaces = {id(env.observation_space(a)) for a in env.possible_agents}
    first = env.observation_space(env.possible_agents[0])
    for a in env.possible_agents:  # identical across agents (parameter sharing)
        assert env.observation_space(a) == first and env.action_space(a) == env.action_space(env.possible_agents[0])
    assert len(spaces) == len(env.possible_agents)  # distinct objects, equal values
    for seed in range(2):
        obs, _ = env.reset(seed=seed)
        for a in env.possible_agents:
            env.action_space(a).seed(seed)
        steps = 0
        while env.agents:
            for a, o in obs.items():
                assert o.dtype == np.float32 and first.contains(o), (a, o)
            assert env.state_space.contains(env.state())
            obs, *_ = env.step({a: env.action_space(a).sample() * 1.5 for a in env.agents})  # some clipped
            steps += 1
        assert steps == 60


def test_observation_layout_values() -> None:
    """Heading, goal in the body frame, last action and the nearest-neighbour slot hold exact values."""
    scen = TwoSquares(x0=2.0, goal=(4.0, 3.0))
    env = ConvexNavEnv(scen, obs_range=5.0, n_neighbours=2, n_obstacles_observed=1)
    obs, _ = env.reset(seed=0)
    M = env.action_dim
    assert env.observation_space("agent_0").shape == (5 + M + OBS_SLOT_FEATURES * 3,)
    o = obs["agent_0"]
    assert np.allclose(o[:2], [1.0, 0.0])
    assert np.allclose(o[2:4], np.array([6.0, 3.0]) / (2 * scen.extent))
    assert o[4] == 0.0 and np.all(o[5 : 5 + M] == 0.0)
    s0 = o[5 + M : 5 + M + 9]
    # the other square: centre 4 m ahead, same heading, witness straight ahead, distance exactly 2 m
    rel = 5.0 + 2 * np.sqrt(2.0)
    assert np.allclose(s0, [4.0 / rel, 0.0, 1.0, 0.0, 1.0, 0.0, 2.0 / 5.0, np.sqrt(2.0) / 3.0, 1.0], atol=1e-6)
    # the second agent slot and the obstacle slot are empty
    empty = [0, 0, 0, 0, 0, 0, 1, 0, 0]
    assert np.array_equal(o[5 + M + 9 : 5 + M + 18], empty)
    assert np.array_equal(o[5 + M + 18 :], empty)
    # after a step: the last applied action (clipped) and the rotated body frame
    obs, *_ = env.step({"agent_0": np.array([0.5, 0.0, 2.0]), "agent_1": np.zeros(3)})
    o = obs["agent_0"]
    th = 0.1  # omega clipped to 1 rad/s over dt 0.1
    assert np.allclose(o[:2], [np.cos(th), np.sin(th)], atol=1e-6)
    assert np.allclose(o[5 : 5 + M], [0.5, 0.0, 1.0])
    w = env.world
    exact = min_distance(w.shapes[0], w.poses[0], w.shapes[1], w.poses[1]).distance
    assert np.isclose(o[5 + M + 6], exact / 5.0, atol=1e-6)


def test_neighbour_slots_are_nearest_first_by_exact_distance() -> None:
    env = make("circle_swap", n_agents=8, radius=6.0, obs_range=8.0, n_neighbours=3)
    env.reset(seed=1)
    w = env.world
    obs, *_ = env.step({a: env.action_space(a).sample() for a in env.agents})
    w = env.world
    M = env.action_dim
    for i, a in enumerate(env.possible_agents):
        d = sorted(
            min_distance(w.shapes[i], w.poses[i], w.shapes[j], w.poses[j]).distance
            for j in range(len(w.agents)) if j != i
        )
        slots = obs[a][5 + M :].reshape(-1, OBS_SLOT_FEATURES)[:3]
        assert np.allclose(slots[:, 6] * 8.0, d[:3], atol=1e-5)


def test_padded_actions_and_scaling() -> None:
    env = make("paper_convex")
    env.reset(seed=0)
    assert env.action_dim == 3
    uni = env.possible_agents[3]  # a unicycle: 2 inputs, the third entry is padding
    assert np.allclose(env.action_to_input(uni, [1.0, -1.0, 0.7]), [2.0, -1.0])
    assert np.allclose(env.action_to_input(uni, [0.0, 0.5, -0.3]), [0.0, 0.5])
    assert np.allclose(env.input_to_action(uni, [1.0, 0.25]), [0.5, 0.25, 0.0])
    integ = env.possible_agents[0]
    u = np.array([0.3, -1.1, 0.2])
    assert np.allclose(env.action_to_input(integ, env.input_to_action(integ, u)), u, atol=1e-6)
    assert np.allclose(env.input_to_action(integ, [9.0, -9.0, 0.0]), [1.0, -1.0, 0.0])  # clipped
    with pytest.raises(ValueError, match="agent_3"):
        env.input_to_action(uni, [1.0, 0.0, 0.0])
    with pytest.raises(ValueError, match="unknown agent"):
        env.action_to_input("agent_99", [0.0, 0.0, 0.0])
    # the padding entry changes nothing
    e1, e2 = make("paper_convex"), make("paper_convex")
    e1.reset(seed=0)
    e2.reset(seed=0)
    acts = {a: np.array([0.5, 0.2, 0.9], dtype=np.float32) for a in e1.agents}
    acts2 = {a: v.copy() for a, v in acts.items()}
    acts2[uni][2] = -0.4
    e1.step(acts)
    e2.step(acts2)
    assert np.array_equal(e1.world.poses, e2.world.poses)


def test_out_of_range_actions_are_clipped() -> None:
    e1, e2 = make("paper_convex"), make("paper_convex")
    e1.reset(seed=0)
    e2.reset(seed=0)
    big = {a: np.array([5.0, -7.0, 3.0]) for a in e1.agents}
    clipped = {a: np.array([1.0, -1.0, 1.0]) for a in e1.agents}
    o1, r1, *_ = e1.step(big)
    o2, r2, *_ = e2.step(clipped)
    assert np.array_equal(e1.world.poses, e2.world.poses)
    assert all(np.array_equal(o1[a], o2[a]) for a in o1) and r1 == r2


def test_dynamics_are_the_closed_forms() -> None:
    env = make("paper_convex")
    env.reset(seed=0)
    w0 = env.world
    acts = {a: np.array([0.4, -0.6, 0.8], dtype=np.float32) for a in env.agents}
    env.step(acts)
    w1 = env.world
    for i, a in enumerate(env.agents):
        u = env.action_to_input(a, acts[a])
        assert np.allclose(w1.poses[i], w0.dynamics[i].step(w0.poses[i], u, w0.dt), atol=1e-12)


# --- collisions -----------------------------------------------------------------------------------
def test_collision_counting_approach_touch_overlap_separate() -> None:
    env = ConvexNavEnv(TwoSquares(x0=2.5), dt=0.25)
    env.reset(seed=0)
    history = []
    # approach at 1 m/s each: the gap 3 m closes by 0.5 m per step; contact (touching) at step 6
    for _ in range(7):
        _, _, _, _, info = move(env, 1.0, -1.0)
        history.append((info["agent_0"]["cost"], info["agent_0"]["collisions"], info["agent_1"]["collisions"]))
    assert history[:5] == [(0.0, 0, 0)] * 5
    assert env.world.poses[0, 0] < env.world.poses[1, 0]
    assert history[5] == (1.0, 1, 1)  # touching: centres 2 m apart exactly
    assert history[6] == (1.0, 1, 1)  # overlapping: still the same event
    # separate
    _, _, _, _, info = move(env, -1.0, 1.0)
    assert (info["agent_0"]["cost"], info["agent_0"]["collisions"]) == (1.0, 1)  # back to touching
    _, _, _, _, info = move(env, -1.0, 1.0)
    assert (info["agent_0"]["cost"], info["agent_0"]["collisions"]) == (0.0, 1)  # apart
    # and again: a second event
    _, _, _, _, info = move(env, 1.0, -1.0)
    assert (info["agent_1"]["cost"], info["agent_1"]["collisions"]) == (1.0, 2)


def test_collision_penalty_and_no_contact_response() -> None:
    env = ConvexNavEnv(TwoSquares(x0=1.2, goal=(-1.5, 20.0)), dt=0.25, effort_weight=0.0, progress_weight=0.0)
    env.reset(seed=0)
    _, r, _, _, info = move(env, 1.0, -1.0)  # centres 1.9 m apart: overlap
    assert info["agent_0"]["cost"] == 1.0 and r["agent_0"] == -env.config.collision_penalty
    assert np.allclose(env.world.poses[:, 0], [-0.95, 0.95])  # bodies pass through: no response


def test_obstacle_collisions_count_for_the_agent_only() -> None:
    env = ConvexNavEnv(TwoSquares(x0=3.0, wall=True), dt=0.25)
    env.reset(seed=0)
    for _ in range(7):  # agent_0 drives into the wall (wall half-width 0.5, square half-width 1)
        _, _, _, _, info = move(env, 1.0, 0.0)
    assert info["agent_0"]["collisions"] == 1 and info["agent_0"]["cost"] == 1.0
    assert info["agent_1"]["collisions"] == 0 and info["agent_1"]["cost"] == 0.0


def test_terminate_on_collision() -> None:
    env = ConvexNavEnv(TwoSquares(x0=2.5), dt=0.25, terminate_on_collision=True)
    env.reset(seed=0)
    for k in range(6):
        _, _, term, trunc, _ = move(env, 1.0, -1.0)
        if k < 5:
            assert not any(term.values()) and env.agents
    assert all(term.values()) and not any(trunc.values()) and env.agents == []


# --- rewards, episodes ----------------------------------------------------------------------------
def test_reward_progress_effort_and_goal_bonus() -> None:
    env = ConvexNavEnv(TwoSquares(x0=2.5, goal=(-2.0, 0.0)), goal_tolerance=0.25, dt=0.1)
    env.reset(seed=0)
    _, r, term, _, info = move(env, 1.0, 0.0)  # agent_0 moves 0.1 m toward its goal 0.5 m away
    cfg = env.config
    assert np.isclose(r["agent_0"], cfg.progress_weight * 0.1 - cfg.effort_weight * 1.0)
    assert np.isclose(r["agent_1"], 0.0)
    assert not info["agent_0"]["at_goal"] and not term["agent_0"]
    move(env, 1.0, 0.0)
    _, r, _, _, info = move(env, 1.0, 0.0)  # 0.2 m away: arrives
    assert info["agent_0"]["at_goal"]
    assert np.isclose(r["agent_0"], 0.1 + cfg.goal_bonus - cfg.effort_weight)
    _, r, _, _, _ = move(env, 0.0, 0.0)
    assert np.isclose(r["agent_0"], 0.0)  # the bonus is paid once


def test_termination_when_all_at_goal() -> None:
    scen = TwoSquares(x0=2.5, goal=(-2.4, 0.0))

    class Near(TwoSquares):
        def sample(self, rng: np.random.Generator) -> Layout:
            return Layout([[-2.5, 0.0, 0.0], [2.5, 0.0, 0.0]], [[-2.4, 0.0], [2.4, 0.0]])

    env = ConvexNavEnv(Near(), goal_tolerance=0.2)
    env.reset(seed=0)
    assert scen.name == Near.name
    _, r, term, trunc, info = move(env, 0.0, 0.0)
    assert all(term.values()) and not any(trunc.values())
    assert all("TimeLimit.truncated" not in i for i in info.values())
    assert env.agents == []
    assert all(np.isclose(v, env.config.goal_bonus + 0.0) for v in r.values())
    with pytest.raises(RuntimeError, match="reset"):
        move(env, 0.0, 0.0)


def test_truncation_at_max_cycles_and_no_mid_episode_removal() -> None:
    env = make("circle_swap", max_cycles=5)
    env.reset(seed=0)
    for k in range(5):
        assert env.agents == env.possible_agents
        _, _, term, trunc, info = env.step({a: env.action_space(a).sample() for a in env.agents})
    assert all(trunc.values()) and not any(term.values())
    assert all(i["TimeLimit.truncated"] is True for i in info.values())
    assert env.agents == []
    env.reset()
    assert env.agents == env.possible_agents and env.cycles == 0


def test_infos_are_deterministic_and_timings_are_opt_in() -> None:
    env = make("paper_convex")
    env.reset(seed=0)
    _, _, _, _, info = env.step({a: np.zeros(3) for a in env.agents})
    assert set(info["agent_0"]) == {"cost", "collisions", "at_goal"}
    assert isinstance(info["agent_0"]["cost"], float) and isinstance(info["agent_0"]["collisions"], int)
    timed = make("paper_convex", record_timings=True)
    timed.reset(seed=0)
    _, _, _, _, info = timed.step({a: np.zeros(3) for a in timed.agents})
    assert info["agent_0"]["timings"]["step_s"] > 0


# --- bad input ------------------------------------------------------------------------------------
BAD_ACTIONS = [
    (np.array([np.nan, 0.0, 0.0]), "NaN"),
    (np.array([0.0, np.inf, 0.0]), "NaN or inf"),
    (np.zeros(2), "shape"),
    (np.zeros((1, 3)), "shape"),
    (np.array(["a", "b", "c"]), "dtype"),
    (np.array([1 + 1j, 0, 0]), "dtype"),
    (np.array([True, False, True]), "dtype"),
    ([0.0, None, 0.0], "dtype"),
]


@pytest.mark.parametrize("bad, why", BAD_ACTIONS, ids=[w + str(i) for i, (_, w) in enumerate(BAD_ACTIONS)])
def test_bad_actions_raise_naming_the_agent_and_leave_state_untouched(bad: object, why: str) -> None:
    env = make("paper_convex")
    env.reset(seed=0)
    env.step({a: np.full(3, 0.3) for a in env.agents})
    before = env.world
    state = env.state()
    acts = {a: np.zeros(3) for a in env.agents}
    acts["agent_2"] = bad
    with pytest.raises(ValueError, match="agent_2"):
        env.step(acts)
    after = env.world
    assert np.array_equal(before.poses, after.poses) and env.cycles == 1
    assert np.array_equal(state, env.state())
    assert np.all(np.isfinite(after.poses))


def test_joint_action_any_order_or_type_reads_as_the_agent_loop() -> None:
    """The one-call path (numeric arrays in agent order) and the agent-by-agent path give the same array:
    reversed order, lists, float16/int/float32 mixtures, and a bool array still raises."""
    env = make("paper_convex")
    env.reset(seed=0)
    rng = np.random.default_rng(3)
    base = {a: rng.uniform(-2, 2, 3) for a in env.agents}
    ref = np.stack([base[a] for a in env.agents])
    for acts in ({a: base[a] for a in env.agents}, {a: base[a] for a in reversed(env.agents)},
                 {a: base[a].tolist() for a in env.agents}):
        assert np.array_equal(env.read_actions(acts), ref)
    mixed = {a: base[a].astype(np.float32) if k % 2 else np.round(base[a]).astype(int) for k, a in enumerate(env.agents)}
    expect = np.stack([np.asarray(mixed[a], dtype=np.float64) for a in env.agents])
    assert np.array_equal(env.read_actions(mixed), expect)
    with pytest.raises(ValueError, match="agent_1.*dtype"):
        env.read_actions({**mixed, "agent_1": np.array([True, False, True])})
    with pytest.raises(ValueError, match="agent_3.*shape"):
        env.read_actions({**mixed, "agent_3": np.zeros((1, 3))})


def test_actions_inputs_maps_are_inverse_and_check_shapes() -> None:
    env = make("circle_swap", n_agents=3)
    n, M = len(env.possible_agents), env.action_dim
    rng = np.random.default_rng(0)
    A = rng.uniform(-1.5, 1.5, (n, M))
    U = env.actions_to_inputs(A)
    lo, hi = env._u_low, env._u_high
    active = env._active > 0
    expect = np.where(active, lo + (np.clip(A, -1, 1) + 1) / 2 * (hi - lo), 0.0)
    np.testing.assert_allclose(U, expect, rtol=0, atol=1e-12)
    np.testing.assert_allclose(env.inputs_to_actions(U), np.where(active, np.clip(A, -1, 1), 0.0), atol=1e-12)
    batch = rng.uniform(-1, 1, (5, n, M)).astype(np.float32)  # leading axes are worlds
    Ub = env.actions_to_inputs(batch)
    assert Ub.shape == (5, n, M) and Ub.dtype == np.float64
    for w in range(5):
        assert np.array_equal(Ub[w], env.actions_to_inputs(batch[w]))
    assert np.array_equal(env.actions_to_inputs(batch[:, :, :].transpose(0, 1, 2)[::-1])[::-1], Ub)  # strided
    for bad in (np.zeros((n + 1, M)), np.zeros((n, M + 1)), np.zeros(M)):
        with pytest.raises(ValueError, match="actions: expected shape"):
            env.actions_to_inputs(bad)
        with pytest.raises(ValueError, match="inputs: expected shape"):
            env.inputs_to_actions(bad)


@pytest.mark.parametrize("scenario", ["circle_swap", "paper_convex", "paper_polytope"])
def test_one_call_step_matches_each_models_step_batch(scenario: str) -> None:
    """The compiled all-agents step (every model has a closed form) and the per-model ``step_batch`` path
    (what RK4 models take) give the same poses bit for bit, and the poses each model's ``step`` gives."""
    fused, grouped = make(scenario), make(scenario)
    grouped._closed_forms = None
    rng = np.random.default_rng(2)
    fused.reset(seed=4)
    grouped.reset(seed=4)
    for _ in range(30):
        acts = {a: rng.uniform(-1.3, 1.3, fused.action_dim) for a in fused.agents}
        before = fused.poses.copy()
        fused.step(acts)
        grouped.step(acts)
        assert np.array_equal(fused.poses, grouped.poses)
        for i, dyn in enumerate(fused.world.dynamics):
            u = fused.last_inputs[i, : dyn.input_dim]
            assert np.array_equal(fused.poses[i], dyn.step(before[i], u, fused.config.dt))


@pytest.mark.parametrize("scenario", ["circle_swap", "paper_convex", "random"])
def test_step_inputs_holds_the_inputs_given(scenario: str) -> None:
    """``step_inputs`` holds physical inputs as they are (clipped to the box): the poses are each model's own
    step at those inputs, in the compiled and the per-model path alike; inside the box it is ``step`` of
    their actions (same poses, bit for bit) and ``last_action`` their normalised action."""
    env, grouped = make(scenario), make(scenario)
    grouped._closed_forms = None
    rng = np.random.default_rng(5)
    for e in (env, grouped):
        e.reset(seed=3)
    lo, hi = env._u_low, env._u_high
    for t in range(25):
        U = lo + (hi - lo) * rng.uniform(-0.2, 1.2, lo.shape)  # some beyond the box
        U[env._active == 0] = 7.0  # the padding of agents with fewer inputs: ignored
        before = env.poses.copy()
        given = U.copy()
        env.step_inputs(U)
        grouped.step_inputs(U)
        assert np.array_equal(U, given)  # the caller's array is left alone
        clipped = np.clip(U, lo, hi)  # (the padding's box is [0, 0]: zeros there)
        assert np.array_equal(env.last_inputs, clipped) and np.array_equal(grouped.poses, env.poses)
        np.testing.assert_array_equal(env.last_action, env.inputs_to_actions(clipped))
        assert np.array_equal(grouped.last_action, env.last_action) and np.array_equal(grouped.last_inputs, clipped)
        for i, dyn in enumerate(env.world.dynamics):
            assert np.array_equal(env.poses[i], dyn.step(before[i], clipped[i, : dyn.input_dim], env.config.dt))
        # inside the box, the inputs of actions: the same step as the actions'
        acts = rng.uniform(-1, 1, (env._n, env.action_dim))
        a, u, new = env.integrate(env.poses, acts.copy())
        a2, u2, new2 = env.integrate_inputs(env.poses, env.actions_to_inputs(acts))
        assert np.array_equal(u, u2) and np.array_equal(new, new2)
        np.testing.assert_allclose(a2, a, rtol=0, atol=1e-15)


def test_step_inputs_rejects_bad_inputs_and_leaves_the_state() -> None:
    env = make("paper_convex")
    env.reset(seed=0)
    n, M = len(env.agents), env.action_dim
    env.step_inputs(np.full((n, M), 5, dtype=np.int64))  # integers are numbers: clipped to the box
    assert np.array_equal(env.last_inputs, np.minimum(5.0, env._u_high))
    poses, action, last = env.poses.copy(), env.state_arrays("agents")["last_action"].copy(), env.last_inputs.copy()
    for bad, match in ((np.zeros((n + 1, M)), "inputs: expected shape"), (np.zeros(M), "inputs: expected shape"),
                       (np.full((n, M), "a"), "inputs: expected shape"), (np.full((n, M), np.nan), "inputs: must be finite"),
                       (np.full((n, M), np.inf), "inputs: must be finite")):
        with pytest.raises(ValueError, match=match):
            env.step_inputs(bad)
        assert np.array_equal(env.poses, poses) and np.array_equal(env.last_inputs, last)
        assert np.array_equal(env.state_arrays("agents")["last_action"], action)
    env2 = make("paper_convex")
    with pytest.raises(RuntimeError, match="reset"):
        env2.step_inputs(np.zeros((n, M)))


def test_missing_and_unknown_agents() -> None:
    env = make("paper_convex")
    env.reset(seed=0)
    acts = {a: np.zeros(3) for a in env.agents}
    del acts["agent_4"]
    with pytest.raises(ValueError, match="missing agent.*agent_4"):
        env.step(acts)
    acts["agent_4"] = np.zeros(3)
    acts["agent_7"] = np.zeros(3)
    with pytest.raises(ValueError, match="unknown agent.*agent_7"):
        env.step(acts)
    with pytest.raises(ValueError, match="actions"):
        env.step([np.zeros(3)] * 5)  # type: ignore[arg-type]
    assert env.cycles == 0


def test_extreme_rollouts_never_produce_nan() -> None:
    env = make("random", max_cycles=100)
    env.reset(seed=3)
    rng = np.random.default_rng(0)
    while env.agents:
        obs, rew, *_ = env.step({a: rng.choice([-1e30, 1e30, 0.0], 3) for a in env.agents})
        assert all(np.all(np.isfinite(o)) for o in obs.values())
        assert all(np.isfinite(r) for r in rew.values())
    assert np.all(np.isfinite(env.world.poses))


def test_bad_options_and_scenarios() -> None:
    with pytest.raises(ValueError) as exc:
        ConvexNavEnv("circle_swap", n_agentz=3)
    msg = str(exc.value)
    assert "n_agentz" in msg and "n_agents" in msg and "max_cycles" in msg
    with pytest.raises(ValueError) as exc:
        ConvexNavEnv("nope")
    assert all(name in str(exc.value) for name in NAMES)
    with pytest.raises(ValueError, match="dt"):
        ConvexNavEnv("paper_convex", dt=-0.1)
    with pytest.raises(ValueError, match="render_mode"):
        ConvexNavEnv("paper_convex", render_mode="ascii")
    with pytest.raises(ValueError, match="n_neighbours"):
        EnvConfig(n_neighbours=-1)


def test_overlapping_starts_are_an_error_at_reset() -> None:
    env = ConvexNavEnv("circle_swap", n_agents=12, radius=2.0)
    with pytest.raises(ValueError, match="starts of agent_.* overlap"):
        env.reset(seed=0)


def test_step_before_reset_and_world_before_reset() -> None:
    env = make("paper_convex")
    with pytest.raises(RuntimeError, match="reset"):
        env.step({})
    with pytest.raises(RuntimeError, match="reset"):
        _ = env.world


# --- world accessor, state, seeding, pickling -----------------------------------------------------
def test_world_accessor() -> None:
    env = make("narrow_gap")
    env.reset(seed=0)
    w = env.world
    assert isinstance(w, World) and env.unwrapped.world.agents == w.agents
    assert w.agents == tuple(env.possible_agents)
    assert w.shapes == tuple(a.shape for a in env.scenario.agents)
    assert w.dynamics == tuple(a.dynamics for a in env.scenario.agents)
    assert w.poses.shape == (2, 3) and w.goals.shape == (2, 2) and w.goal_headings is None
    assert len(w.obstacles) == w.obstacle_poses.shape[0] == 6
    assert w.dt == env.config.dt and w.substeps == env.config.substeps
    for d in w.dynamics:
        x = w.poses[0]
        assert d.f(x).shape == (3,) and d.g(x).shape == (3, d.input_dim)
    w.poses[:] = 99.0  # a copy
    assert not np.any(env.world.poses == 99.0)
    with pytest.raises(AttributeError):
        w.dt = 1.0  # type: ignore[misc]


def test_state_space() -> None:
    env = make("paper_convex")
    env.reset(seed=0)
    s = env.state()
    assert s.shape == env.state_space.shape and env.state_space.contains(s)
    assert np.allclose(s[:2], env.world.poses[0, :2] / env.scenario.extent)


def test_reset_seeding() -> None:
    env = make("random")
    o1, _ = env.reset(seed=5)
    p1 = env.world.poses
    o2, _ = env.reset(seed=5)
    assert np.array_equal(p1, env.world.poses) and all(np.array_equal(o1[a], o2[a]) for a in o1)
    env.reset(seed=6)
    assert not np.array_equal(p1, env.world.poses)
    env.reset()  # continues the generator: a new episode
    assert not np.array_equal(p1, env.world.poses)


@pytest.mark.parametrize("name", ["paper_convex", "random"])
def test_cloudpickle_round_trip_continues_identically(name: str) -> None:
    env = make(name)
    fresh = cloudpickle.loads(cloudpickle.dumps(env))  # before reset (as SB3 / SuperSuit copy it)
    fresh.reset(seed=1)
    env.reset(seed=1)
    for _ in range(3):
        env.step({a: np.full(env.action_dim, 0.2) for a in env.agents})
    copy = cloudpickle.loads(cloudpickle.dumps(env))
    for _ in range(3):
        acts = {a: np.full(env.action_dim, -0.4) for a in env.agents}
        o1, r1, *_ = env.step(acts)
        o2, r2, *_ = copy.step(acts)
        assert r1 == r2 and all(np.array_equal(o1[a], o2[a]) for a in o1)
    assert np.array_equal(env.world.poses, copy.world.poses)


def test_env_import_does_not_import_rendering() -> None:
    code = "import sys, convex_nav.env, convex_nav.env_v0; print(any(m.startswith(('matplotlib', 'imageio', 'pygame')) for m in sys.modules))"
    out = subprocess.run([sys.executable, "-c", code], check=False, capture_output=True, text=True, timeout=120)
    assert out.returncode == 0, out.stderr
    assert out.stdout.strip() == "False"


def test_broad_phase_misses_nothing_against_all_pairs_exact() -> None:
    """Contacts (cost) and the observed nearest-obstacle distances agree with exact distances over
    ALL pairs, computed independently, along random rollouts in a crowded arena."""
    env = ConvexNavEnv("random", n_agents=6, n_obstacles=6, arena=9.0, margin=0.05, obs_range=3.0,
                       n_obstacles_observed=2, max_cycles=400)
    env.reset(seed=2)
    rng = np.random.default_rng(0)
    M = env.action_dim
    contacts_seen = 0
    for step in range(120):
        obs, _, _, _, info = env.step({a: rng.uniform(-1, 1, M) for a in env.agents})
        w = env.world
        n = len(w.agents)
        bodies = [(s, p) for s, p in zip(w.shapes, w.poses)] + list(zip(w.obstacles, w.obstacle_poses))
        touching = np.zeros(n, dtype=bool)
        for i in range(n):
            d_obs = []
            for j in range(len(bodies)):
                if j == i:
                    continue
                res = min_distance(bodies[i][0], bodies[i][1], bodies[j][0], bodies[j][1])
                touching[i] |= res.intersecting
                if j >= n:
                    d_obs.append(res.distance)
            slots = obs[w.agents[i]][5 + M :].reshape(-1, OBS_SLOT_FEATURES)[env.config.n_neighbours :]
            want = sorted(d for d in d_obs if d <= 3.0)[:2]
            got = [s[6] * 3.0 for s in slots if s[8] == 1.0]
            assert np.allclose(got, want, atol=1e-5), (step, i, got, want)
        cost = np.array([info[a]["cost"] for a in w.agents])
        assert np.array_equal(cost == 1.0, touching), step
        contacts_seen += int(touching.sum())
    assert contacts_seen > 0  # the case was exercised


def test_state_arrays_hand_an_episode_to_another_env_exactly() -> None:
    """The public state of the batched env's worlds: an episode's arrays loaded into a second env continue
    it bit for bit; unknown kinds raise, the arrays returned are the env's own (not copies)."""
    a = ConvexNavEnv("random", n_agents=5, n_obstacles=3)
    b = ConvexNavEnv("random", n_agents=5, n_obstacles=3)
    with pytest.raises(RuntimeError, match="reset"):
        a.state_arrays("agents")
    a.reset(seed=11)
    b.reset(seed=11)
    rng = np.random.default_rng(0)
    for _ in range(7):
        a.step({ag: rng.uniform(-1, 1, 3) for ag in a.agents})
    assert a.state_arrays("agents")["poses"] is a.state_arrays("agents")["poses"]
    np.testing.assert_array_equal(a.state_arrays("agents")["poses"], a.poses)
    b.load_state_arrays({k: {n: v.copy() for n, v in a.state_arrays(k).items()} for k in ("agents", "bodies", "pairs")},
                        cycles=a.cycles)
    assert b.cycles == a.cycles == 7
    np.testing.assert_array_equal(b.last_inputs, a.last_inputs)
    for _ in range(10):
        acts = {ag: rng.uniform(-1, 1, 3) for ag in a.agents}
        ra, rb = a.step(acts), b.step(acts)
        for x, y in zip(ra[:4], rb[:4]):
            assert x.keys() == y.keys()
            for key in x:
                np.testing.assert_array_equal(x[key], y[key])
    const = a.step_constants()
    assert const["ka"] == 4 and const["ko"] == 3 and const["params"].shape == (10,)
    obstacles = a.state_arrays("obstacles")
    assert obstacles["vertices"].shape[0] == 3 and (obstacles["nv"] >= 3).all()
    before = b.state_arrays("agents")["poses"].copy()
    with pytest.raises(ValueError, match="kind"):
        b.state_arrays("robots")
    with pytest.raises(ValueError, match="unknown kind"):
        b.load_state_arrays({"robots": {}})
    np.testing.assert_array_equal(b.state_arrays("agents")["poses"], before)
