"""convex_nav.vector_env against the ParallelEnv it batches: world w of a vector env seeded s follows bit for
bit the ParallelEnv (wrapped in the same shield) seeded s + w -- observations, rewards, flags, infos, the
shield's safe inputs, across automatic resets; and FilterBatch gives world by world the safe inputs of
NCBFFilter.certify. Also: auto-reset and final observations, worlds whose obstacle count changes between
episodes, info arrays, bad input, seeding, pickling, rendering."""

from __future__ import annotations

import pickle
from dataclasses import dataclass
from typing import ClassVar

import cloudpickle
import numpy as np
import pytest

import convex_nav
from agents.nominal import StraightLine
from convex_nav.dynamics import Integrator, Unicycle
from convex_nav.env import parallel_env
from convex_nav.geometry import ConvexPolygon, Ellipse
from convex_nav.scenarios import Scenario
from convex_nav.scenarios._base import AgentSpec, Layout
from shields import make_shield
from shields.batch import FilterBatch
from shields.ncbf import NCBFFilter, ShieldConfig

SHIELD_INFO = ("shield_correction", "shield_intervened", "shield_h_min")


def _actions(rng, B, n, M, refs, straight_worlds):
    """Random actions, and for the worlds in ``straight_worlds`` everyone full speed at its goal (head-on
    encounters: the shield has to act), computed from the reference env of that world."""
    A = rng.uniform(-1.3, 1.3, (B, n, M)).astype(np.float32)
    for w in straight_worlds:
        raw = refs[w].unwrapped
        if raw.agents:
            A[w] = raw.inputs_to_actions(StraightLine()(raw.world))
    return A


def _run_against_reference(scenario, shield, B, steps, seed, straight=(), shield_options=None, env_kw=None):
    env_kw = env_kw or {}
    so = shield_options or {}
    vec = convex_nav.vector_env(scenario, num_envs=B, shield=shield, shield_options=so, **env_kw)
    refs = [make_shield(parallel_env(scenario, **env_kw), shield, **so) if shield else parallel_env(scenario, **env_kw)
            for _ in range(B)]
    agents = refs[0].possible_agents
    n, M = len(agents), vec.action_dim
    obs, infos = vec.reset(seed=seed)
    assert obs.shape == (B, n, vec.single_observation_space.shape[0]) and obs.dtype == np.float32
    for w, ref in enumerate(refs):
        o, _ = ref.reset(seed=seed + w)
        np.testing.assert_array_equal(obs[w], np.stack([o[a] for a in agents]))
        if shield:
            assert list(infos["shield_status"]) == ["reset"] * B
    rng = np.random.default_rng(seed)
    seen = {"ends": 0, "intervened": 0, "statuses": set()}
    for t in range(steps):
        A = _actions(rng, B, n, M, refs, straight)
        obs, rew, term, trunc, infos = vec.step(A)
        for w, ref in enumerate(refs):
            o, r, te, tr, inf = ref.step({a: A[w, i] for i, a in enumerate(agents)})
            last = infos["final_obs"][w] if infos["_final_obs"][w] else obs[w]
            np.testing.assert_array_equal(last, np.stack([o[a] for a in agents]), err_msg=f"step {t} world {w}")
            np.testing.assert_array_equal(rew[w], [r[a] for a in agents])
            assert term[w] == te[agents[0]] and trunc[w] == tr[agents[0]]
            assert bool(infos["_final_obs"][w]) == (te[agents[0]] or tr[agents[0]])
            for key in ("cost", "collisions", "at_goal"):
                np.testing.assert_array_equal(infos[key][w], [inf[a][key] for a in agents], err_msg=key)
            if shield:
                for key in SHIELD_INFO:
                    np.testing.assert_array_equal(infos[key][w], [inf[a][key] for a in agents], err_msg=key)
                assert infos["shield_fallback"][w] == inf[agents[0]]["shield_fallback"]
                nested = inf[agents[0]]["shield"]
                assert infos["shield_status"][w] == nested["status"]
                np.testing.assert_array_equal(infos["shield_u_safe"][w],
                                              np.stack([inf[a]["shield"]["u_safe"] for a in agents]))
                np.testing.assert_array_equal(infos["shield_u_nominal"][w],
                                              np.stack([inf[a]["shield"]["u_nominal"] for a in agents]))
                seen["intervened"] += int(infos["shield_intervened"][w].sum())
                seen["statuses"].add(nested["status"])
            if te[agents[0]] or tr[agents[0]]:
                seen["ends"] += 1
                o, _ = ref.reset()  # the vector env resets the world from its own generator
                np.testing.assert_array_equal(obs[w], np.stack([o[a] for a in agents]))
    return seen


@pytest.mark.parametrize("shield", [None, "none", "ncbf", "circle"])
def test_world_w_is_the_parallel_env_seeded_s_plus_w(shield):
    # mixed shapes and dynamics; short episodes so that every world auto-resets several times
    seen = _run_against_reference("circle_swap", shield, B=4, steps=75, seed=3, straight=(0, 2),
                                  env_kw={"n_agents": 4, "max_cycles": 24, "radius": 4.0})
    assert seen["ends"] == 4 * 3
    if shield in ("ncbf", "circle"):
        assert seen["intervened"] > 0 and "solved" in seen["statuses"]


@pytest.mark.parametrize("shield", [None, "ncbf"])
def test_near_lists_that_outgrow_their_buffers_match_the_parallel_env(shield):
    """24 robots converging on the centre: the pairs within obs_range grow from a few per robot to all 276 pairs,
    past the near list's first capacity (4 N + 16 = 112 entries), so every world's buffers grow mid-episode
    (the vector env's and the ParallelEnv's alike), and the batch still follows the ParallelEnv bit for bit."""
    kw = {"n_agents": 24, "radius": 10.0, "obs_range": 8.0, "max_cycles": 60}
    probe = parallel_env("circle_swap", **kw)
    probe.reset(seed=4)
    first = probe.near_pairs.shape[0]
    most = first
    for _ in range(60):
        probe.step(dict(zip(probe.agents, probe.inputs_to_actions(StraightLine()(probe.world)))))
        if probe.agents:
            most = max(most, probe.near_pairs.shape[0])
    assert first < 4 * 24 + 16 < most
    _run_against_reference("circle_swap", shield, B=2, steps=70, seed=4, straight=(0, 1), env_kw=kw)


def test_256_robots_per_world_match_the_parallel_env():
    """The scale issue's check: worlds of 256 robots among 32 obstacles (the split shield: above 64 robots),
    one world straight at the goals, one random, stay the ParallelEnv bit for bit."""
    seen = _run_against_reference("random", "ncbf", B=2, steps=12, seed=21, straight=(0,),
                                  env_kw={"n_agents": 256, "n_obstacles": 32, "max_cycles": 50})
    assert seen["intervened"] > 0 and "solved" in seen["statuses"]


@pytest.mark.parametrize("scenario,shield", [("random", "ncbf"), ("narrow_gap", "ncbf"), ("paper_polytope", "circle")])
def test_scenarios_with_obstacles_match_the_parallel_env(scenario, shield):
    # random draws new obstacles at every reset: each world's filter is rebuilt, the others keep theirs
    seen = _run_against_reference(scenario, shield, B=3, steps=40, seed=11, straight=(1,), env_kw={"max_cycles": 15})
    assert seen["ends"] == 3 * 2 and seen["intervened"] > 0


def test_other_formulations_and_osqp_match_the_parallel_env():
    for so in ({"formulation": "envelope"}, {"backend": "osqp"}):
        seen = _run_against_reference("circle_swap", "ncbf", B=2, steps=30, seed=5, straight=(0, 1), shield_options=so,
                                      env_kw={"n_agents": 3, "max_cycles": 20, "radius": 4.0})
        assert seen["intervened"] > 0


@dataclass(frozen=True)
class _VaryingObstacles(Scenario):
    """Two robots and 0..3 square obstacles, a new number at every reset (the per-world arrays change size)."""

    name: ClassVar[str] = "varying_obstacles"

    def _agents(self):
        return [AgentSpec(Ellipse(0.6, 0.4), Integrator()), AgentSpec(ConvexPolygon.regular(5, 0.5), Unicycle())]

    def sample(self, rng):
        k = int(rng.integers(0, 4))
        obstacles = tuple(ConvexPolygon.rectangle(0.8, 0.8) for _ in range(k))
        poses = np.column_stack([np.linspace(-3, 3, k), np.full(k, 2.5), np.zeros(k)]) if k else np.zeros((0, 3))
        starts = np.array([[-5.0, 0.0, 0.0], [5.0, 0.3, np.pi]])
        return Layout(starts=starts, goals=np.array([[5.0, 0.0], [-5.0, 0.0]]), obstacles=obstacles,
                      obstacle_poses=poses)

    @property
    def extent(self):
        return 7.0


@pytest.mark.parametrize("shield", [None, "ncbf"])
def test_worlds_whose_obstacle_count_changes(shield):
    scen = _VaryingObstacles()
    B, seed = 4, 2
    vec = convex_nav.vector_env(scen, num_envs=B, shield=shield, max_cycles=6)
    refs = [make_shield(parallel_env(scen, max_cycles=6), shield) if shield else parallel_env(scen, max_cycles=6)
            for _ in range(B)]
    vec.reset(seed=seed)
    for w, r in enumerate(refs):
        r.reset(seed=seed + w)
    counts = set()
    rng = np.random.default_rng(0)
    for t in range(40):
        A = _actions(rng, B, 2, 3, refs, straight_worlds=range(B))
        obs, rew, _, _, infos = vec.step(A)
        for w, r in enumerate(refs):
            o, rr, te, tr, inf = r.step({a: A[w, i] for i, a in enumerate(r.possible_agents)})
            last = infos["final_obs"][w] if infos["_final_obs"][w] else obs[w]
            np.testing.assert_array_equal(last, np.stack(list(o.values())))
            np.testing.assert_array_equal(rew[w], list(rr.values()))
            if shield:
                np.testing.assert_array_equal(infos["shield_u_safe"][w],
                                              np.stack([i["shield"]["u_safe"] for i in inf.values()]))
            if te["agent_0"] or tr["agent_0"]:
                o, _ = r.reset()
                np.testing.assert_array_equal(obs[w], np.stack(list(o.values())))
            counts.add(len(r.unwrapped.world.obstacles))
        assert [len(vec.world(w).obstacles) for w in range(B)] == [len(r.unwrapped.world.obstacles) for r in refs]
    assert len(counts) >= 3  # the sizes really changed


def _crowd_states(rng, n, B, spread):
    """Poses of B worlds of n robots packed close (pairs in range, some below the margin, some overlapping)."""
    X = np.zeros((B, n, 3))
    X[..., :2] = rng.uniform(-spread, spread, (B, n, 2))
    X[..., 2] = rng.uniform(-np.pi, np.pi, (B, n))
    return X


@pytest.mark.parametrize("formulation", ["sampled", "envelope", "paper"])
def test_filter_batch_gives_certify_safe_inputs_world_by_world(formulation):
    """Same worlds, one FilterBatch vs one NCBFFilter per world stepped alongside (warm starts evolve in both),
    including worlds with different obstacles and crowded, overlapping states (relaxed QPs)."""
    scen = convex_nav.scenarios.make_scenario("random", n_agents=4, n_obstacles=2)
    specs = scen.agents
    shapes, dyn = [s.shape for s in specs], [s.dynamics for s in specs]
    rng = np.random.default_rng(7)
    B = 5
    layouts = [scen.sample(rng) for _ in range(B)]
    cfg = ShieldConfig(formulation=formulation, dt=0.1)

    def filters():
        return [NCBFFilter(shapes, dyn, lay.obstacles, lay.obstacle_poses, cfg) for lay in layouts]

    batch, singles = FilterBatch(filters()), filters()
    statuses = set()
    m_max = singles[0].m_max
    for t in range(12):
        X = _crowd_states(rng, 4, B, spread=2.5 if t % 2 else 4.0)
        U = rng.uniform(-3, 3, (B, 4, m_max)) * singles[0]._mask
        Us, rep = batch.certify(X, U)
        for w, f in enumerate(singles):
            us, r = f.certify(X[w], U[w])
            np.testing.assert_array_equal(Us[w], us, err_msg=f"step {t} world {w}")
            assert rep.status[w] == r.status and rep.fallback[w] == r.fallback
            np.testing.assert_array_equal(rep.correction[w], r.correction)
            np.testing.assert_array_equal(rep.h_min[w], r.h_min)
            np.testing.assert_array_equal(rep.held[w], r.held)
            assert rep.num_pairs[w] == r.num_pairs and rep.num_rows[w] == r.num_rows and rep.slack[w] == r.slack
            assert rep.colliding[w] == r.colliding
            np.testing.assert_array_equal(rep.pairs[w], r.pairs)
            np.testing.assert_array_equal(rep.pair_distance[w], r.pair_distance)
            np.testing.assert_array_equal(rep.pair_direction[w], r.pair_direction)
            statuses.add(r.status)
        assert len(rep.pairs) == len(rep.pair_distance) == len(rep.pair_direction) == B
    assert {"solved", "relaxed"} <= statuses
    # the batch's warm tables are the filters' own: a world certified on its own afterwards continues
    X = _crowd_states(rng, 4, B, 3.0)
    U = np.zeros((B, 4, m_max))
    np.testing.assert_array_equal(batch.filters[2].certify(X[2], U[2])[0], singles[2].certify(X[2], U[2])[0])


def test_filter_reset_is_a_new_filter():
    scen = convex_nav.scenarios.make_scenario("circle_swap", n_agents=4)
    shapes, dyn = [s.shape for s in scen.agents], [s.dynamics for s in scen.agents]
    rng = np.random.default_rng(1)
    used = NCBFFilter(shapes, dyn, config=ShieldConfig(backend="osqp"))
    for _ in range(5):
        used.certify(_crowd_states(rng, 4, 1, 2.5)[0], rng.uniform(-2, 2, (4, 3)))
    assert used.steps == 5 and used.backend.rebuilds > 0
    used.reset()
    fresh = NCBFFilter(shapes, dyn, config=ShieldConfig(backend="osqp"))
    assert used.steps == 0 and used.backend.rebuilds == 0
    for _ in range(5):
        X, U = _crowd_states(rng, 4, 1, 2.5)[0], rng.uniform(-2, 2, (4, 3))
        np.testing.assert_array_equal(used.certify(X, U)[0], fresh.certify(X, U)[0])


def test_filter_batch_rejects_bad_input_and_mismatched_worlds():
    scen = convex_nav.scenarios.make_scenario("circle_swap", n_agents=3)
    shapes, dyn = [s.shape for s in scen.agents], [s.dynamics for s in scen.agents]
    batch = FilterBatch([NCBFFilter(shapes, dyn) for _ in range(2)])
    X, U = np.zeros((2, 3, 3)), np.zeros((2, 3, 3))
    X[:, :, 0] = [0.0, 5.0, 10.0]
    with pytest.raises(ValueError, match=r"\(2, 3, 3\)"):
        batch.certify(X[0], U)
    bad = U.copy()
    bad[1, 2, 0] = np.nan
    with pytest.raises(ValueError, match="world 1, agent 'agent_2'"):
        batch.certify(X, bad)
    U[0, 0, 0] = 1.0
    batch.certify(X, U)  # (some warm starts to keep)
    ws = batch.warm_starts
    before = (ws.keys.copy(), ws.dirs.copy(), ws.ptr.copy())
    assert before[0].shape[0] > 0
    with pytest.raises(ValueError, match="world 0"):
        Xb = X.copy()
        Xb[0, 0, 2] = np.inf
        batch.certify(Xb, U)
    for a, b in zip((ws.keys, ws.dirs, ws.ptr), before):
        np.testing.assert_array_equal(a, b)
    with pytest.raises(ValueError, match="same agents"):
        FilterBatch([NCBFFilter(shapes, dyn), NCBFFilter(shapes, dyn, config=ShieldConfig(margin=0.2))])
    with pytest.raises(ValueError, match="at least one"):
        FilterBatch([])


def test_auto_reset_keeps_the_final_observation():
    # every agent starts within the goal tolerance: each step terminates every world (not a time limit)
    vec = convex_nav.vector_env("circle_swap", num_envs=3, n_agents=2, goal_tolerance=100.0)
    ref = parallel_env("circle_swap", n_agents=2, goal_tolerance=100.0)
    vec.reset(seed=0)
    A = np.zeros((3, 2, 3), np.float32)
    obs, rew, term, trunc, infos = vec.step(A)
    assert term.all() and not trunc.any() and infos["_final_obs"].all()
    ref.reset(seed=1)
    o_final = ref.step({a: A[1, i] for i, a in enumerate(ref.possible_agents)})[0]
    np.testing.assert_array_equal(infos["final_obs"][1], np.stack(list(o_final.values())))
    np.testing.assert_array_equal(obs[1], np.stack(list(ref.reset()[0].values())))
    assert not np.array_equal(obs[1], infos["final_obs"][1])
    # the goal bonus was paid on the final step, and again on the next episode's first (a new episode)
    assert (rew == 10.0).all()
    _, rew2, *_ = vec.step(A)
    assert (rew2 == 10.0).all()


def test_info_arrays_and_spaces():
    B, n = 3, 4
    vec = convex_nav.vector_env("circle_swap", num_envs=B, shield="ncbf", n_agents=n)
    assert vec.observation_space.shape == (B, n, vec.single_observation_space.shape[0])
    assert vec.action_space.shape == (B, n, vec.action_dim)
    obs, infos = vec.reset(seed=0)
    assert vec.observation_space.contains(obs)
    keys = {"cost", "collisions", "at_goal", "shield_correction", "shield_intervened", "shield_h_min",
            "shield_fallback", "shield_status", "shield_u_nominal", "shield_u_safe"}
    assert set(infos) == keys
    assert (infos["shield_h_min"] == np.inf).all() and not infos["shield_intervened"].any()
    obs, rew, term, trunc, infos = vec.step(vec.action_space.sample())
    assert set(infos) == keys | {"final_obs", "_final_obs", "final_poses"}
    shapes = {"cost": (B, n), "collisions": (B, n), "at_goal": (B, n), "shield_correction": (B, n),
              "shield_intervened": (B, n), "shield_h_min": (B, n), "shield_fallback": (B,), "shield_status": (B,),
              "shield_u_nominal": (B, n, 3), "shield_u_safe": (B, n, 3), "final_obs": obs.shape, "_final_obs": (B,)}
    for k, s in shapes.items():
        assert infos[k].shape == s, k
    assert infos["at_goal"].dtype == bool and infos["collisions"].dtype == np.int64 and rew.shape == (B, n)
    assert term.dtype == bool and trunc.shape == (B,)
    # without a shield: no shield keys
    plain = convex_nav.vector_env("circle_swap", num_envs=2, n_agents=2)
    assert set(plain.reset(seed=0)[1]) == {"cost", "collisions", "at_goal"}
    # fresh arrays every step
    keep = obs.copy()
    vec.step(vec.action_space.sample())
    np.testing.assert_array_equal(obs, keep)


def test_bad_input_raises_and_leaves_state_untouched():
    vec = convex_nav.vector_env("circle_swap", num_envs=2, shield="ncbf", n_agents=3)
    ref = convex_nav.vector_env("circle_swap", num_envs=2, shield="ncbf", n_agents=3)
    with pytest.raises(RuntimeError, match="reset"):
        vec.step(np.zeros((2, 3, 3)))
    vec.reset(seed=4)
    ref.reset(seed=4)
    A = np.full((2, 3, 3), 0.5)
    bad = A.copy()
    bad[1, 2, 1] = np.nan
    with pytest.raises(ValueError, match=r"world 1, agent 'agent_2'"):
        vec.step(bad)
    with pytest.raises(ValueError, match=r"\(2, 3, 3\)"):
        vec.step(np.zeros((3, 3)))
    with pytest.raises(ValueError, match="dtype"):
        vec.step(np.zeros((2, 3, 3), dtype=bool))
    np.testing.assert_array_equal(vec.step(A)[0], ref.step(A)[0])
    for kw, match in (({"num_envs": 0}, "num_envs"), ({"num_envs": 2.0}, "num_envs"), ({"shield": "magic"}, "shield"),
                      ({"shield": "ncbf", "shield_options": {"alpah": 1}}, "alpah"),
                      ({"shield": "ncbf", "shield_options": {"dt": 0.2}}, "dt"),
                      ({"shield": "none", "shield_options": {"alpha": 1.0}}, "none"),
                      ({"shield": None, "shield_options": {"alpha": 1.0}}, "shield_options: given without a shield"),
                      ({"shield": 3}, "shield: expected None, a registered name or a factory"),
                      ({"n_agentz": 3}, "n_agentz"), ({"render_mode": "human"}, "render_mode")):
        with pytest.raises(ValueError, match=match):
            convex_nav.vector_env("circle_swap", **{"num_envs": 2, **kw})
    with pytest.raises(ValueError, match="seed"):
        vec.reset(seed=[1, 2, 3])
    with pytest.raises(ValueError, match="world"):
        vec.world(2)


def test_shields_are_found_by_entry_point_or_passed_as_a_factory():
    """The env layer finds the package's shields among its entry points (it never imports shields itself);
    a factory passed as ``shield=`` is called the same way: the same worlds bit for bit."""
    from convex_nav.vector_env import SHIELD_GROUP, registered_shields
    from shields import vector

    entries = registered_shields()
    assert {"ncbf", "circle", "none"} <= set(entries)
    assert entries["ncbf"].value == "shields.vector:ncbf" and entries["ncbf"].group == SHIELD_GROUP
    seen = []

    def factory(env, num_envs, options):
        seen.append((num_envs, dict(options)))
        return vector.ncbf(env, num_envs, options)

    by_name = convex_nav.vector_env("circle_swap", num_envs=2, shield="ncbf", shield_options={"margin": 0.2}, n_agents=4)
    by_factory = convex_nav.vector_env("circle_swap", num_envs=2, shield=factory, shield_options={"margin": 0.2},
                                       n_agents=4)
    assert seen == [(2, {"margin": 0.2})]
    assert by_name.filters is None and by_factory.filters is None  # before the first reset
    a, _ = by_name.reset(seed=3)
    b, _ = by_factory.reset(seed=3)
    np.testing.assert_array_equal(a, b)
    rng = np.random.default_rng(0)
    for _ in range(15):
        A = rng.uniform(-1, 1, (2, 4, by_name.action_dim))
        ra, rb = by_name.step(A), by_factory.step(A)
        for x, y in zip(ra[:4], rb[:4]):
            np.testing.assert_array_equal(x, y)
        np.testing.assert_array_equal(ra[4]["shield_u_safe"], rb[4]["shield_u_safe"])
    assert isinstance(by_name.filters, FilterBatch)


def test_seeding_conventions():
    vec = convex_nav.vector_env("random", num_envs=3)
    a, _ = vec.reset(seed=5)
    b, _ = vec.reset(seed=[5, 6, 7])
    np.testing.assert_array_equal(a, b)
    c, _ = vec.reset(seed=[7, None, 5])
    np.testing.assert_array_equal(c[0], a[2])
    np.testing.assert_array_equal(c[2], a[0])
    ref = parallel_env("random")
    ref.reset(seed=6)
    np.testing.assert_array_equal(c[1], np.stack(list(ref.reset()[0].values())))  # world 1 continued its generator


@pytest.mark.parametrize("dumps,loads", [(cloudpickle.dumps, cloudpickle.loads), (pickle.dumps, pickle.loads)])
def test_pickled_copies_are_independent_and_identical(dumps, loads):
    vec = convex_nav.vector_env("circle_swap", num_envs=3, shield="ncbf", n_agents=4, max_cycles=9, radius=4.0)
    vec.reset(seed=1)
    rng = np.random.default_rng(0)
    acts = [rng.uniform(-1, 1, (3, 4, 3)) for _ in range(30)]
    for A in acts[:5]:
        vec.step(A)
    copy, twin = loads(dumps(vec)), loads(dumps(vec))
    for A in acts[5:]:
        copy.step(A)
    for A in acts[5:]:
        a, b = vec.step(A), twin.step(A)
        for x, y in zip(a[:4], b[:4]):
            np.testing.assert_array_equal(x, y)
        np.testing.assert_array_equal(a[4]["shield_u_safe"], b[4]["shield_u_safe"])


def test_world_snapshot_and_render():
    vec = convex_nav.vector_env("paper_convex", num_envs=2, render_mode="rgb_array")
    ref = parallel_env("paper_convex", render_mode="rgb_array")
    vec.reset(seed=0)
    ref.reset(seed=1)
    A = np.full((2, 5, 3), 0.3, np.float32)
    for _ in range(3):
        vec.step(A)
        ref.step({a: A[1, i] for i, a in enumerate(ref.possible_agents)})
    np.testing.assert_array_equal(vec.world(1).poses, ref.world.poses)
    np.testing.assert_array_equal(vec.render(1), ref.render())
    assert vec.render(0).shape == ref.render().shape
    vec.close()


def test_readme_vector_snippet_runs():
    import re
    from pathlib import Path

    text = (Path(__file__).resolve().parents[1] / "README.md").read_text()
    block = next(b for b in re.findall(r"```python\n(.*?)```", text, re.DOTALL) if "vector_env" in b)
    ns: dict = {}
    exec(compile(block, "README.md", "exec"), ns)  # noqa: S102 (the README's own snippet)
    assert ns["obs"].shape[:2] == (16, 4) and ns["rewards"].shape == (16, 4)
    assert ns["infos"]["shield_correction"].shape == (16, 4) and ns["terminated"].shape == (16,)
