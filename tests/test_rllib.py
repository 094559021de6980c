"""train.rllib: one RLlib PPO iteration on the shielded env through RLlib's PettingZoo wrapper, with one
policy shared by every agent (skipped when the optional ``ray[rllib]`` extra is not installed), and bad input
failing before Ray starts."""

from __future__ import annotations

import importlib.util
import json

import numpy as np
import pytest

from train import rllib
from train.rllib import SHARED_POLICY, RLlibConfig

needs_ray = pytest.mark.skipif(importlib.util.find_spec("ray") is None,
                               reason="the optional extra ray[rllib] is not installed")


def test_bad_input_fails_before_ray_starts(capsys):
    assert rllib.main(["--scenario", "nope", "--iterations", "1"]) == 2
    assert "unknown scenario 'nope'" in capsys.readouterr().err
    assert rllib.main(["--env-options", "n_agentz=2"]) == 2
    assert "n_agentz" in capsys.readouterr().err


@needs_ray
def test_the_wrapper_sees_the_env_and_every_agent_maps_to_one_policy():
    cfg = RLlibConfig(env_options=("n_agents=3", "max_cycles=20"), shield="ncbf")
    env = rllib.make_rllib_env(cfg.env_spec.to_dict())
    assert sorted(env.possible_agents) == ["agent_0", "agent_1", "agent_2"]
    raw = cfg.env_spec.make()
    for a in env.possible_agents:
        assert env.observation_space[a] == raw.observation_space(a)
        assert env.action_space[a] == raw.action_space(a)
        assert rllib._map_to_shared(a) == SHARED_POLICY
    obs, _ = env.reset(seed=0)
    for _ in range(20):
        obs, _, term, trunc, _ = env.step({a: np.zeros(3, np.float32) for a in obs})
    assert trunc["__all__"] and not term["__all__"]
    algo_cfg = rllib.build_algorithm_config(cfg)
    assert set(algo_cfg.policies) == {SHARED_POLICY}


@needs_ray
def test_one_training_iteration_locally(tmp_path):
    cfg = RLlibConfig(env_options=("n_agents=2", "max_cycles=25"), shield="ncbf", iterations=1, train_batch_size=100,
                      minibatch_size=50, num_epochs=1, hidden=(16,), num_cpus=1, out=tmp_path / "run")
    history = rllib.train(cfg)
    assert len(history) == 1
    h = history[0]
    assert h["training_iteration"] == 1
    assert h["env_steps_sampled"] >= 100 and h["agent_steps_sampled"] == 2 * h["env_steps_sampled"]
    assert h["episodes"] >= 4 and h["episode_len_mean"] == 25  # truncated at max_cycles
    ck = tmp_path / "run" / "checkpoint"
    modules = {p.name for p in (ck / "learner_group" / "learner" / "rl_module").iterdir() if p.is_dir()}
    assert modules == {SHARED_POLICY}
    saved = json.loads((tmp_path / "run" / "config.json").read_text())
    assert saved["env"]["shield"] == "ncbf" and saved["versions"]["ray"]
