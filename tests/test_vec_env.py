"""The parallel-env -> SB3 VecEnv adapter: SB3's env checker, SB3's own DummyVecEnv as the reference
for auto-reset / terminal observations / truncation, direct PettingZoo rollouts, copies by pickling."""

from __future__ import annotations

import pickle

import cloudpickle
import numpy as np
import pytest

pytest.importorskip("stable_baselines3")
from stable_baselines3.common.env_checker import check_env
from stable_baselines3.common.vec_env import DummyVecEnv, VecCheckNan

from agents.nominal import StraightLine
from agents.policy import ScriptedPolicy
from convex_nav.env import parallel_env
from shields import make_shield
from train.vec_env import AgentEnv, SharedPolicyVecEnv


def _one_agent(max_cycles=9, shield="none"):
    return make_shield(parallel_env("narrow_gap", n_agents=1, max_cycles=max_cycles), shield)


def _swap(n=3, max_cycles=7, shield="none", **kw):
    return make_shield(parallel_env("circle_swap", n_agents=n, max_cycles=max_cycles, **kw), shield)


@pytest.mark.parametrize("shield", ["none", "ncbf"])
def test_sb3_env_checker_passes(shield):
    check_env(AgentEnv(_one_agent(shield=shield)), warn=True)
    # a multi-agent env seen by one agent while the others drive straight at their goals
    check_env(AgentEnv(_swap(shield=shield), "agent_1", others=ScriptedPolicy(StraightLine())), warn=True)


def test_one_agent_matches_sb3_dummy_vec_env():
    """With one agent, the adapter must do exactly what SB3's DummyVecEnv does around a gymnasium env:
    same observations, rewards, dones, terminal observations and TimeLimit.truncated, across resets."""
    assert_matches_dummy_vec_env(SharedPolicyVecEnv([_one_agent]))


def assert_matches_dummy_vec_env(ours):
    """``ours`` (one slot: narrow_gap, one agent, 9-step episodes) steps as SB3's DummyVecEnv around AgentEnv."""
    ref = DummyVecEnv([lambda: AgentEnv(_one_agent())])
    ours.seed(5)
    ref.seed(5)
    np.testing.assert_array_equal(ours.reset(), ref.reset())
    rng = np.random.default_rng(0)
    ends = 0
    for _ in range(40):
        a = rng.uniform(-1, 1, (1, ours.action_space.shape[0])).astype(np.float32)
        o1, r1, d1, i1 = ours.step(a)
        o2, r2, d2, i2 = ref.step(a)
        np.testing.assert_array_equal(o1, o2)
        np.testing.assert_array_equal(r1, r2)
        np.testing.assert_array_equal(d1, d2)
        if d1[0]:
            ends += 1
            np.testing.assert_array_equal(i1[0]["terminal_observation"], i2[0]["terminal_observation"])
            assert i1[0]["TimeLimit.truncated"] is i2[0]["TimeLimit.truncated"] is True
            assert i1[0]["is_success"] == i2[0]["is_success"]
            assert i1[0]["episode"]["l"] == 9
    assert ends == 4  # 40 steps of 9-step episodes


def test_slots_match_direct_pettingzoo_rollouts():
    """Slot c * n + i is agent i of copy c: compare with the raw envs stepped by hand (same seeds), through
    two truncations; observations after an episode are the next episode's first ones."""
    n, k, T = 3, 2, 7
    vec = SharedPolicyVecEnv([_swap, _swap])
    assert vec.num_envs == n * k
    vec.seed(11)
    obs = vec.reset()
    direct = [_swap() for _ in range(k)]
    dobs = [d.reset(seed=11 + c * n)[0] for c, d in enumerate(direct)]
    agents = direct[0].possible_agents
    np.testing.assert_array_equal(obs, np.concatenate([np.stack([o[a] for a in agents]) for o in dobs]))
    rng = np.random.default_rng(1)
    returns = np.zeros(n * k)
    for t in range(2 * T):
        A = rng.uniform(-1, 1, (n * k, vec.action_space.shape[0])).astype(np.float32)
        obs, rew, done, infos = vec.step(A)
        for c, d in enumerate(direct):
            o, r, te, tr, inf = d.step({a: A[c * n + i] for i, a in enumerate(agents)})
            for i, a in enumerate(agents):
                s = c * n + i
                assert rew[s] == np.float32(r[a])
                returns[s] += rew[s]
                assert infos[s]["collisions"] == inf[a]["collisions"]
                if (t + 1) % T == 0:
                    assert done[s] and tr[a] and not te[a]
                    assert infos[s]["TimeLimit.truncated"] is True
                    np.testing.assert_array_equal(infos[s]["terminal_observation"], o[a])
                    assert infos[s]["episode"]["l"] == T
                    assert infos[s]["episode"]["r"] == pytest.approx(returns[s], rel=1e-5)
                    assert infos[s]["is_success"] is False
                    returns[s] = 0
                else:
                    assert not done[s] and "terminal_observation" not in infos[s]
                    np.testing.assert_array_equal(obs[s], o[a])
            if (t + 1) % T == 0:
                o = d.reset()[0]  # the adapter resets from the env's own generator
                for i, a in enumerate(agents):
                    np.testing.assert_array_equal(obs[c * n + i], o[a])


def test_termination_is_not_a_time_limit():
    # everyone starts within the goal tolerance: the first step terminates, and it is a success
    vec = SharedPolicyVecEnv([lambda: _swap(goal_tolerance=100.0)])
    vec.seed(0)
    vec.reset()
    _, _, done, infos = vec.step(np.zeros((vec.num_envs, vec.action_space.shape[0]), np.float32))
    assert done.all()
    assert all(i["TimeLimit.truncated"] is False and i["is_success"] is True for i in infos)


def test_returned_arrays_are_fresh():
    vec = SharedPolicyVecEnv([_swap])
    vec.seed(0)
    o0 = vec.reset()
    keep = o0.copy()
    A = np.full((vec.num_envs, vec.action_space.shape[0]), 0.5, np.float32)
    o1, r1, _, _ = vec.step(A)
    keep1, r1c = o1.copy(), r1.copy()
    vec.step(A)
    np.testing.assert_array_equal(o0, keep)
    np.testing.assert_array_equal(o1, keep1)
    np.testing.assert_array_equal(r1, r1c)


@pytest.mark.parametrize("dumps,loads", [(cloudpickle.dumps, cloudpickle.loads), (pickle.dumps, pickle.loads)])
def test_pickled_copies_are_independent_and_identical(dumps, loads):
    vec = SharedPolicyVecEnv([_swap, _swap])
    vec.seed(2)
    vec.reset()
    rng = np.random.default_rng(3)
    acts = [rng.uniform(-1, 1, (vec.num_envs, vec.action_space.shape[0])).astype(np.float32) for _ in range(12)]
    for A in acts[:4]:
        vec.step(A)
    copy = loads(dumps(vec))
    twin = loads(dumps(vec))
    for A in acts[4:]:  # the copy runs ahead first; the original must not notice
        copy.step(A)
    for A in acts[4:]:
        o1, r1, d1, i1 = vec.step(A)
        o2, r2, d2, i2 = twin.step(A)
        np.testing.assert_array_equal(o1, o2)
        np.testing.assert_array_equal(r1, r2)
        np.testing.assert_array_equal(d1, d2)
        assert [i.get("terminal_observation") is None for i in i1] == [i.get("terminal_observation") is None for i in i2]


def test_correction_penalty_and_shield_info():
    w = 0.25
    plain = SharedPolicyVecEnv([lambda: _swap(shield="ncbf", max_cycles=50, radius=4.0)])
    pen = SharedPolicyVecEnv([lambda: _swap(shield="ncbf", max_cycles=50, radius=4.0)], correction_penalty=w)
    for v in (plain, pen):
        v.seed(0)
        v.reset()
    total = 0.0
    straight = ScriptedPolicy(StraightLine())
    for _ in range(30):
        # everyone drives straight at its goal: they meet in the middle and the shield must act
        env = plain.envs[0]
        acts = straight.act(dict.fromkeys(env.agents), env)
        A = np.stack([acts[a] for a in env.agents])
        _, r1, _, i1 = plain.step(A)
        _, r2, _, _ = pen.step(A)
        corr = np.array([i["shield"]["correction"] for i in i1])
        np.testing.assert_allclose(r1 - r2, (w * corr).astype(np.float32), atol=1e-5)
        total += corr.sum()
    assert total > 0
    with pytest.raises(ValueError, match="correction_penalty"):
        SharedPolicyVecEnv([_swap], correction_penalty=-1.0)


def test_vec_check_nan_and_spaces():
    vec = VecCheckNan(SharedPolicyVecEnv([_swap]), raise_exception=True)
    vec.seed(0)
    vec.reset()
    for _ in range(10):
        vec.step(np.random.default_rng(0).uniform(-1, 1, (3, 3)).astype(np.float32))
    raw = parallel_env("circle_swap", n_agents=3)
    assert vec.observation_space == raw.observation_space("agent_0")
    assert vec.action_space == raw.action_space("agent_0")
    with pytest.raises(ValueError, match="agents"):
        SharedPolicyVecEnv([_swap, lambda: _swap(n=4)])
