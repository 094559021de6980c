"""The env through real clients: reset infos that fix an info layout (TorchRL), the single-agent view in
Gymnasium (registration, render modes, RecordVideo), and TorchRL's PettingZooWrapper itself (the README's
snippet and a rollout checked against the env stepped directly; skipped without the optional extra)."""

from __future__ import annotations

import importlib.util
import re
import warnings
from pathlib import Path

import gymnasium
import numpy as np
import pytest

import convex_nav
from shields import make_shield
from train.clients import NumericInfos

needs_torchrl = pytest.mark.skipif(importlib.util.find_spec("torchrl") is None,
                                   reason="the optional extra [torchrl] is not installed")


@pytest.mark.parametrize("options", [{}, {"record_timings": True}])
def test_reset_infos_carry_every_step_info_key(options):
    env = convex_nav.parallel_env("circle_swap", n_agents=3, max_cycles=3, **options)
    _, reset_infos = env.reset(seed=0)
    keys = set()
    while env.agents:
        _, _, _, _, infos = env.step({a: np.zeros(3, np.float32) for a in env.agents})
        for a, info in infos.items():
            keys |= set(info)
            assert set(info) <= set(reset_infos[a])
    assert keys == set(reset_infos["agent_0"])  # the truncating step adds TimeLimit.truncated
    for info in reset_infos.values():
        assert info["cost"] == 0.0 and info["collisions"] == 0 and info["TimeLimit.truncated"] is False
        assert info["at_goal"] is False
    # at_goal at reset is the true flag, as on a step
    _, infos = convex_nav.parallel_env("circle_swap", n_agents=3, goal_tolerance=100.0).reset(seed=0)
    assert all(i["at_goal"] is True for i in infos.values())


def test_numeric_infos_fix_the_layout_at_reset():
    env = NumericInfos(make_shield(convex_nav.parallel_env("circle_swap", n_agents=2, max_cycles=4), "ncbf"))
    _, infos = env.reset(seed=1)
    keys = set(infos["agent_0"])
    assert {"cost", "collisions", "at_goal", "TimeLimit.truncated"} <= keys and "shield" not in keys
    while env.agents:
        _, _, _, trunc, infos = env.step({a: np.ones(3, np.float32) for a in env.agents})
        for info in infos.values():
            assert set(info) == keys and all(np.ndim(v) == 0 for v in info.values())
    assert all(trunc.values()) and all(bool(i["TimeLimit.truncated"]) for i in infos.values())


# --- Gymnasium: the single-agent view ------------------------------------------------------------------

def test_single_agent_view_renders_as_its_env_and_records_video(tmp_path):
    from train.vec_env import SINGLE_AGENT_ID, AgentEnv

    env = AgentEnv(convex_nav.parallel_env("narrow_gap", n_agents=1, max_cycles=6, render_mode="rgb_array"))
    assert env.render_mode == "rgb_array" and "rgb_array" in env.metadata["render_modes"]
    # frames of every step, through Gymnasium's wrapper that collects them
    frames = gymnasium.wrappers.RenderCollection(gymnasium.make(SINGLE_AGENT_ID, max_cycles=6, render_mode="rgb_array"))
    frames.reset(seed=0)
    done = False
    while not done:
        _, _, term, trunc, _ = frames.step(frames.action_space.sample())
        done = term or trunc
    shots = frames.render()
    assert len(shots) == 7 and all(f.dtype == np.uint8 and f.shape == shots[0].shape for f in shots)
    assert not np.array_equal(shots[0], shots[-1])  # the robot moved
    # RecordVideo accepts the render mode (it refused render_mode None); writing needs moviepy
    make = lambda: gymnasium.make(SINGLE_AGENT_ID, max_cycles=6, render_mode="rgb_array")
    if importlib.util.find_spec("moviepy") is None:
        with pytest.raises(gymnasium.error.DependencyNotInstalled, match="(?i)moviepy"):
            gymnasium.wrappers.RecordVideo(make(), str(tmp_path))
        return
    video = gymnasium.wrappers.RecordVideo(make(), str(tmp_path), episode_trigger=lambda _: True)
    video.reset(seed=0)
    done = False
    while not done:
        _, _, term, trunc, _ = video.step(video.action_space.sample())
        done = term or trunc
    video.close()
    assert list(tmp_path.glob("*.mp4"))


def test_gymnasium_checker_through_the_registry():
    """With a spec, Gymnasium's checker re-makes the env in every declared render mode."""
    from gymnasium.utils.env_checker import check_env

    from train.vec_env import SINGLE_AGENT_ID

    env = gymnasium.make(SINGLE_AGENT_ID, scenario="circle_swap", n_agents=3, shield="ncbf", max_cycles=5)
    assert env.spec is not None and env.unwrapped.metadata["render_modes"] == ["human", "rgb_array"]
    with warnings.catch_warnings():
        warnings.simplefilter("error")  # a mode the checker cannot test would warn
        check_env(env.unwrapped)
    frame = gymnasium.make(SINGLE_AGENT_ID, render_mode="rgb_array")
    frame.reset(seed=0)
    img = frame.render()
    assert img.dtype == np.uint8 and img.ndim == 3 and img.shape[2] == 3


# --- TorchRL -------------------------------------------------------------------------------------------

def _readme_block(marker: str) -> str:
    text = (Path(__file__).resolve().parents[1] / "README.md").read_text()
    blocks = [b for b in re.findall(r"```python\n(.*?)```", text, re.DOTALL) if marker in b]
    assert len(blocks) == 1, f"one README snippet with {marker!r}"
    return blocks[0]


@needs_torchrl
def test_readme_torchrl_snippet_runs(capsys):
    ns: dict = {}
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")  # TorchRL warns that it tests PettingZoo 1.24.3
        exec(compile(_readme_block("PettingZooWrapper"), "README.md", "exec"), ns)  # noqa: S102
    info = ns["info"]
    assert tuple(info["cost"].shape) == (20, 3)
    assert bool(info["TimeLimit.truncated"][-1].all()) and not bool(info["TimeLimit.truncated"][:-1].any())
    assert "torch.Size([20, 3])" in capsys.readouterr().out


@needs_torchrl
@pytest.mark.parametrize("shield", ["none", "ncbf"])
def test_torchrl_rollout_matches_the_env_stepped_directly(shield):
    """TorchRL's actions replayed on a fresh env: same rewards, costs, collision counts and at-goal
    flags, so every info reaches TorchRL, and the final step is TorchRL's done."""
    from torchrl.envs.libs.pettingzoo import PettingZooWrapper

    def make():
        return NumericInfos(make_shield(convex_nav.parallel_env("circle_swap", n_agents=3, max_cycles=30,
                                                                radius=1.8, v_max=4.0), shield))

    torch = pytest.importorskip("torch")
    torch.manual_seed(0)  # TorchRL draws the random actions from torch's generator
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        tenv = PettingZooWrapper(env=make())
        td = tenv.rollout(40, auto_reset=False, break_when_any_done=True, tensordict=tenv.reset(seed=5))
    assert td.batch_size[0] == 30 and bool(td["next", "done"][-1]) and not bool(td["next", "done"][:-1].any())
    direct = make()
    direct.reset(seed=5)
    collided = False
    for t in range(30):
        act = td["agent", "action"][t].numpy()
        _, rew, _, _, infos = direct.step({a: act[i] for i, a in enumerate(direct.possible_agents)})
        nxt = td["next", "agent"]
        for i, a in enumerate(direct.possible_agents):
            assert float(nxt["reward"][t, i]) == pytest.approx(rew[a], rel=1e-6, abs=1e-6)
            for key in ("cost", "collisions", "at_goal"):
                assert float(nxt["info", key][t, i]) == float(infos[a][key]), (t, a, key)
        collided |= any(infos[a]["collisions"] for a in infos)
    if shield == "none":
        assert collided  # random actions of 3 robots on a circle of radius 2 m: the infos count something


def test_shield_info_reads_flat_keys_first_then_the_nested_dict():
    from train.config import shield_info

    nested = {"cost": 0.0, "shield": {"correction": 0.5, "intervened": True}}
    assert shield_info(nested, "correction") == 0.5 and shield_info(nested, "intervened") is True
    flat = {**nested, "shield_correction": 0.25}
    assert shield_info(flat, "correction") == 0.25 and shield_info(flat, "intervened") is True
    assert shield_info({"cost": 0.0}, "correction") is None and shield_info({}, "correction", 0.0) == 0.0
    # what the wrappers of this branch write is read
    env = make_shield(convex_nav.parallel_env("circle_swap", n_agents=2), "ncbf")
    env.reset(seed=0)
    _, _, _, _, infos = env.step({a: np.ones(3, np.float32) for a in env.agents})
    assert shield_info(infos["agent_0"], "correction") is not None
    assert isinstance(bool(shield_info(infos["agent_0"], "fallback")), bool)
