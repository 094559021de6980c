"""train.vector_adapter: the batched-worlds env as an SB3 VecEnv. The per-copy adapter (itself checked against
SB3's DummyVecEnv in test_vec_env.py) is the reference slot by slot; SB3's own DummyVecEnv for one agent;
SB3's VecCheckNan and a PPO run; the same PPO model from both adapters; pickling."""

from __future__ import annotations

import pickle

import cloudpickle
import numpy as np
import pytest

pytest.importorskip("stable_baselines3")
from stable_baselines3 import PPO
from stable_baselines3.common.vec_env import VecCheckNan, VecNormalize

import convex_nav
from agents.nominal import StraightLine
from convex_nav.env import parallel_env
from shields import make_shield
from train.vec_env import SharedPolicyVecEnv
from train.vector_adapter import BatchedSharedPolicyVecEnv


def _pair(shield, B=3, n=3, max_cycles=11, correction_penalty=0.0, off_goal_penalty=0.0, **kw):
    opts = {"n_agents": n, "max_cycles": max_cycles, "radius": 4.0, **kw}
    old = SharedPolicyVecEnv([lambda: make_shield(parallel_env("circle_swap", **opts), shield)] * B,
                             correction_penalty=correction_penalty, off_goal_penalty=off_goal_penalty)
    new = BatchedSharedPolicyVecEnv(convex_nav.vector_env("circle_swap", B, shield=shield, **opts),
                                    correction_penalty=correction_penalty, off_goal_penalty=off_goal_penalty)
    return old, new


def _same_step(a, b):
    o1, r1, d1, i1 = a
    o2, r2, d2, i2 = b
    np.testing.assert_array_equal(o1, o2)
    np.testing.assert_array_equal(r1, r2)
    np.testing.assert_array_equal(d1, d2)
    assert r2.dtype == np.float32 and d2.dtype == bool
    ends = 0
    for x, y in zip(i1, i2):
        for k in ("cost", "collisions", "at_goal", "shield_correction", "shield_intervened", "shield_h_min",
                  "shield_fallback"):
            assert x[k] == y[k], k
        assert ("terminal_observation" in x) == ("terminal_observation" in y)
        if "terminal_observation" in y:
            ends += 1
            np.testing.assert_array_equal(x["terminal_observation"], y["terminal_observation"])
            assert x["TimeLimit.truncated"] is y["TimeLimit.truncated"]
            assert x["is_success"] is y["is_success"]
            assert x["episode"]["r"] == y["episode"]["r"] and x["episode"]["l"] == y["episode"]["l"]
    return ends


@pytest.mark.parametrize("shield,penalties", [("none", (0.0, 0.1)), ("ncbf", (0.3, 0.1)), ("circle", (0.0, 0.0))])
def test_slots_match_the_per_copy_adapter(shield, penalties):
    """Slot w * n + i is agent i of world w, bit for bit what SharedPolicyVecEnv gives for copy w; the
    straight-line nominal makes the shield act, episodes end by time limit and by arrival."""
    old, new = _pair(shield, correction_penalty=penalties[0], off_goal_penalty=penalties[1], goal_tolerance=7.5)
    old.seed(9)
    new.seed(9)
    np.testing.assert_array_equal(old.reset(), new.reset())
    rng = np.random.default_rng(2)
    ends, corr, successes = 0, 0.0, 0
    for t in range(60):
        A = rng.uniform(-1, 1, (new.num_envs, 3)).astype(np.float32)
        if t % 7 < 5:  # head-on for world 0, mostly
            raw = old.envs[0].unwrapped
            A[:3] = raw.inputs_to_actions(StraightLine()(raw.world))
        b = new.step(A)
        ends += _same_step(old.step(A), b)
        corr += sum(i["shield_correction"] for i in b[3])
        successes += sum(bool(i.get("is_success")) for i in b[3])
    assert ends >= 9 * 3
    assert successes > 0
    if shield != "none":
        assert corr > 0


def test_one_agent_one_world_matches_sb3_dummy_vec_env():
    from test_vec_env import assert_matches_dummy_vec_env

    assert_matches_dummy_vec_env(BatchedSharedPolicyVecEnv(
        convex_nav.vector_env("narrow_gap", 1, shield="none", n_agents=1, max_cycles=9)))


def test_sb3_wrappers_and_a_ppo_run():
    vec = VecNormalize(VecCheckNan(BatchedSharedPolicyVecEnv(
        convex_nav.vector_env("circle_swap", 2, shield="ncbf", n_agents=3, max_cycles=20)), raise_exception=True))
    model = PPO("MlpPolicy", vec, n_steps=32, batch_size=64, n_epochs=1, seed=0, device="cpu")
    model.learn(192)
    assert model.num_timesteps == 192
    assert model.observation_space == convex_nav.vector_env("circle_swap", 1, n_agents=3).single_observation_space


def test_spaces_attrs_and_bad_input():
    venv = convex_nav.vector_env("circle_swap", 2, shield="ncbf", n_agents=3)
    vec = BatchedSharedPolicyVecEnv(venv)
    assert vec.num_envs == 6 and vec.observation_space == venv.single_observation_space
    assert vec.get_attr("num_agents") == [3] * 6 and vec.get_attr("shield", [0, 4]) == ["ncbf", "ncbf"]
    assert vec.env_is_wrapped(VecCheckNan) == [False] * 6
    with pytest.raises(ValueError, match="ConvexNavVectorEnv"):
        BatchedSharedPolicyVecEnv(parallel_env("circle_swap"))
    with pytest.raises(ValueError, match="correction_penalty"):
        BatchedSharedPolicyVecEnv(venv, correction_penalty=-1.0)
    with pytest.raises(ValueError, match="correction_penalty"):
        BatchedSharedPolicyVecEnv(convex_nav.vector_env("circle_swap", 1), correction_penalty=1.0)
    vec.seed(0)
    o0 = vec.reset()
    keep = o0.copy()
    o1, r1, *_ = vec.step(np.full((6, 3), 0.5, np.float32))
    k1, kr = o1.copy(), r1.copy()
    vec.step(np.full((6, 3), 0.5, np.float32))
    np.testing.assert_array_equal(o0, keep)
    np.testing.assert_array_equal(o1, k1)
    np.testing.assert_array_equal(r1, kr)


@pytest.mark.parametrize("dumps,loads", [(cloudpickle.dumps, cloudpickle.loads), (pickle.dumps, pickle.loads)])
def test_pickled_copies_continue_identically(dumps, loads):
    _, vec = _pair("ncbf")
    vec.seed(2)
    vec.reset()
    rng = np.random.default_rng(3)
    acts = [rng.uniform(-1, 1, (vec.num_envs, 3)).astype(np.float32) for _ in range(25)]
    for A in acts[:4]:
        vec.step(A)
    copy, twin = loads(dumps(vec)), loads(dumps(vec))
    for A in acts[4:]:
        copy.step(A)
    for A in acts[4:]:
        _same_step(vec.step(A), twin.step(A))


def test_ppo_trains_the_same_model_with_either_adapter(tmp_path):
    """Same seed, same samples: the batched default and the per-copy adapter give the same weights."""
    from test_ppo import _assert_same_model, _cfg

    from train.ppo import train

    for kind in ("batched", "copies"):
        train(_cfg(tmp_path / kind, total=256, copies=2, shield="ncbf", vec_env=kind, correction_penalty=0.1))
    _assert_same_model(tmp_path / "batched", tmp_path / "copies")
