"""agents.policy: one contract for scripted controllers, random actions and saved SB3 models."""

from __future__ import annotations

import zipfile

import numpy as np
import pytest

from agents.nominal import Proportional, StraightLine, ViaPoints
from agents.policy import Policy, RandomPolicy, SB3Policy, ScriptedPolicy, make_policy
from convex_nav.env import parallel_env
from shields import NCBFShield


def test_scripted_policy_is_the_controller_in_action_units():
    env = parallel_env("circle_swap", n_agents=4)
    obs, _ = env.reset(seed=1)
    pol = ScriptedPolicy(Proportional())
    assert isinstance(pol, Policy)
    acts = pol.act(obs, env)
    U = Proportional()(env.world)
    for i, a in enumerate(env.agents):
        m = env.world.dynamics[i].input_dim
        np.testing.assert_allclose(env.action_to_input(a, acts[a]), U[i, :m], atol=1e-6)
        assert acts[a].dtype == np.float32 and acts[a].shape == (3,)
        assert np.all(acts[a][m:] == 0)  # padding of the unicycles' unused entry


def test_scripted_policy_through_a_shield_reads_the_raw_world():
    env = NCBFShield(parallel_env("circle_swap", n_agents=4))
    obs, _ = env.reset(seed=0)
    acts = ScriptedPolicy(StraightLine()).act(obs, env)
    assert set(acts) == set(env.agents)
    env.step(acts)


def test_scripted_policy_resets_a_stateful_controller():
    ctrl = ViaPoints({0: [(0.0, 0.0)]})
    ctrl._next[0] = 1
    ScriptedPolicy(ctrl).reset(0)
    assert ctrl._next[0] == 0


def test_random_policy_is_seeded_and_in_bounds():
    env = parallel_env("circle_swap", n_agents=3)
    obs, _ = env.reset(seed=0)

    def run(seed, ep):
        p = RandomPolicy(seed)
        p.reset(ep)
        return [p.act(obs, env) for _ in range(3)]

    a, b, c = run(1, 5), run(1, 5), run(1, 6)
    for x, y in zip(a, b):
        for k in x:
            np.testing.assert_array_equal(x[k], y[k])
    assert any(not np.array_equal(x[k], y[k]) for x, y in zip(a, c) for k in x)
    for x in a:
        for v in x.values():
            assert v.dtype == np.float32 and np.all(np.abs(v) <= 1)


def test_make_policy_names():
    env = parallel_env("circle_swap", n_agents=2)
    assert isinstance(make_policy("nominal", env).controller, Proportional)
    assert isinstance(make_policy("straight", env).controller, StraightLine)
    assert isinstance(make_policy("random", env, seed=0), RandomPolicy)
    with pytest.raises(ValueError, match="unknown policy 'greedy'.*nominal"):
        make_policy("greedy", env)


# --- the SB3 adapter -----------------------------------------------------------------------------

sb3 = pytest.importorskip("stable_baselines3")


@pytest.fixture(scope="module")
def saved_model(tmp_path_factory):
    from train.vec_env import SharedPolicyVecEnv

    vec = SharedPolicyVecEnv([lambda: parallel_env("circle_swap", n_agents=2)])
    model = sb3.PPO("MlpPolicy", vec, n_steps=16, batch_size=16, policy_kwargs={"net_arch": [8]}, seed=0,
                    device="cpu")
    path = tmp_path_factory.mktemp("policy") / "model.zip"
    model.save(path)
    return path, model


def test_sb3_policy_acts_deterministically_for_every_agent(saved_model):
    path, model = saved_model
    env = parallel_env("circle_swap", n_agents=5)  # same spaces for any n: the shared policy generalises
    pol = SB3Policy.load(path, env)
    assert isinstance(pol, Policy)
    obs, _ = env.reset(seed=0)
    acts = pol.act(obs, env)
    want, _ = model.predict(np.stack([obs[a] for a in env.agents]), deterministic=True)
    for i, a in enumerate(env.agents):
        np.testing.assert_allclose(acts[a], want[i], rtol=0, atol=1e-6)
    again = pol.act(obs, env)
    assert all(np.array_equal(acts[a], again[a]) for a in acts)
    assert SB3Policy.load(path.parent, env).model is not None  # a run folder holding model.zip
    assert isinstance(make_policy(f"ppo:{path}", env), SB3Policy)


def test_sb3_policy_rejects_mismatched_spaces(saved_model):
    path, _ = saved_model
    with pytest.raises(ValueError, match="observation space .* does not match"):
        SB3Policy.load(path, parallel_env("circle_swap", n_agents=2, n_neighbours=2))
    with pytest.raises(ValueError, match="does not match"):  # one unicycle: 2 inputs, a smaller observation
        SB3Policy.load(path, parallel_env("narrow_gap", n_agents=1))
    SB3Policy.load(path, parallel_env("paper_convex"))  # the same observation layout: allowed


def test_sb3_policy_missing_or_corrupt_file(saved_model, tmp_path):
    path, _ = saved_model
    env = parallel_env("circle_swap", n_agents=2)
    with pytest.raises(FileNotFoundError, match="no saved model"):
        SB3Policy.load(tmp_path / "nothing.zip", env)
    with pytest.raises(FileNotFoundError, match="no saved model"):
        SB3Policy.load(tmp_path, env)  # a folder without model.zip
    bad = tmp_path / "garbage.zip"
    bad.write_bytes(b"\x00" * 100)
    with pytest.raises(ValueError, match="not a zip archive"):
        SB3Policy.load(bad, env)
    truncated = tmp_path / "truncated.zip"
    truncated.write_bytes(path.read_bytes()[: len(path.read_bytes()) // 2])
    with pytest.raises(ValueError, match="truncated|cannot load"):
        SB3Policy.load(truncated, env)
    other = tmp_path / "other.zip"
    with zipfile.ZipFile(other, "w") as z:
        z.writestr("hello.txt", "not a model")
    with pytest.raises(ValueError, match="cannot load"):
        SB3Policy.load(other, env)
