"""agents.policy: one contract for scripted controllers, random actions and saved SB3 models."""

from __future__ import annotations

import zipfile

import numpy as np
import pytest

from agents.navigation import Navigator
from agents.nominal import Proportional, StraightLine, ViaPoints
from agents.policy import Policy, RandomPolicy, SB3Policy, ScriptedPolicy, save_policy
from train.evaluate import make_policy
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
    assert isinstance(make_policy("nominal", env).controller, Navigator)
    assert isinstance(make_policy("proportional", env).controller, Proportional)
    assert isinstance(make_policy("straight", env).controller, StraightLine)
    assert isinstance(make_policy("random", env, seed=0), RandomPolicy)
    with pytest.raises(ValueError, match="unknown policy 'greedy'.*nominal"):
        make_policy("greedy", env)


# --- the SB3 adapter -----------------------------------------------------------------------------

sb3 = pytest.importorskip("stable_baselines3")


@pytest.fixture(scope="module")
def saved_model(tmp_path_factory):
    """A small PPO model saved both ways: policy.json + policy.pt (ours) and an SB3 zip."""
    import torch

    from train.vec_env import SharedPolicyVecEnv

    vec = SharedPolicyVecEnv([lambda: parallel_env("circle_swap", n_agents=2)])
    model = sb3.PPO("MlpPolicy", vec, n_steps=16, batch_size=16, seed=0, device="cpu",
                    policy_kwargs={"net_arch": [8], "activation_fn": torch.nn.Tanh, "log_std_init": -0.3})
    with torch.no_grad():
        for prm in model.policy.parameters():  # weights no fresh network would have
            prm.add_(0.1 * torch.randn_like(prm))
    folder = tmp_path_factory.mktemp("policy")
    save_policy(folder, model.policy, {"net_arch": [8], "activation_fn": "Tanh", "log_std_init": -0.3}, {"algo": "PPO"})
    model.save(folder / "sb3.zip")
    return folder, model


def test_sb3_policy_acts_deterministically_for_every_agent(saved_model):
    folder, model = saved_model
    env = parallel_env("circle_swap", n_agents=5)  # same spaces for any n: the shared policy generalises
    obs, _ = env.reset(seed=0)
    want, _ = model.predict(np.stack([obs[a] for a in env.agents]), deterministic=True)
    for path, trust in ((folder, False), (folder / "policy.json", False), (folder / "sb3.zip", True)):
        pol = SB3Policy.load(path, env, trust=trust)
        assert isinstance(pol, Policy)
        acts = pol.act(obs, env)
        for i, a in enumerate(env.agents):
            np.testing.assert_array_equal(acts[a], want[i])
        again = pol.act(obs, env)
        assert all(np.array_equal(acts[a], again[a]) for a in acts)
    assert isinstance(make_policy(f"ppo:{folder}", env), SB3Policy)


def test_sb3_zip_needs_trust(saved_model, tmp_path):
    folder, _ = saved_model
    env = parallel_env("circle_swap", n_agents=2)
    with pytest.raises(ValueError, match="unpickles its 'data' entry.*--trust"):
        SB3Policy.load(folder / "sb3.zip", env)
    with pytest.raises(ValueError, match="--trust"):
        make_policy(f"ppo:{folder / 'sb3.zip'}", env)
    legacy = tmp_path / "legacy_run"  # a run folder of the old train.ppo: model.zip only
    legacy.mkdir()
    (legacy / "model.zip").write_bytes((folder / "sb3.zip").read_bytes())
    with pytest.raises(ValueError, match="--trust"):
        SB3Policy.load(legacy, env)
    assert SB3Policy.load(legacy, env, trust=True).path == legacy / "model.zip"


def test_sb3_policy_rejects_mismatched_spaces(saved_model):
    path, _ = saved_model
    with pytest.raises(ValueError, match="observation space .* does not match"):
        SB3Policy.load(path, parallel_env("circle_swap", n_agents=2, n_neighbours=2))
    with pytest.raises(ValueError, match="does not match"):  # one unicycle: 2 inputs, a smaller observation
        SB3Policy.load(path, parallel_env("narrow_gap", n_agents=1))
    SB3Policy.load(path, parallel_env("paper_convex"))  # the same observation layout: allowed


def test_sb3_policy_missing_or_corrupt_file(saved_model, tmp_path):
    folder, _ = saved_model
    path = folder / "sb3.zip"
    env = parallel_env("circle_swap", n_agents=2)
    with pytest.raises(FileNotFoundError, match="no saved policy"):
        SB3Policy.load(tmp_path / "nothing.zip", env)
    with pytest.raises(FileNotFoundError, match="no saved policy"):
        SB3Policy.load(tmp_path, env)  # a folder without policy.json or model.zip
    bad = tmp_path / "garbage.zip"
    bad.write_bytes(b"\x00" * 100)
    with pytest.raises(ValueError, match="not a zip archive"):
        SB3Policy.load(bad, env, trust=True)
    truncated = tmp_path / "truncated.zip"
    truncated.write_bytes(path.read_bytes()[: len(path.read_bytes()) // 2])
    with pytest.raises(ValueError, match="truncated|cannot load"):
        SB3Policy.load(truncated, env, trust=True)
    other = tmp_path / "other.zip"
    with zipfile.ZipFile(other, "w") as z:
        z.writestr("hello.txt", "not a model")
    with pytest.raises(ValueError, match="cannot load"):
        SB3Policy.load(other, env, trust=True)
    # our own files: each kind of damage is a ValueError naming the folder
    for name, damage in (("policy.json", b"{not json"), ("policy.json", b'{"format": "other"}'),
                         ("policy.pt", b"not a tensor file")):
        broken = tmp_path / f"broken_{name}_{len(damage)}"
        broken.mkdir()
        for f in ("policy.json", "policy.pt"):
            (broken / f).write_bytes((folder / f).read_bytes())
        (broken / name).write_bytes(damage)
        with pytest.raises(ValueError, match=str(broken)):
            SB3Policy.load(broken, env)
