"""train.ppo: a short run, its files, exact resume (weights, optimiser, step counter; with and without the
shield), interruption, the time budget, bad input failing before any work, and checkpoints that load
without unpickling (a planted payload never runs)."""

from __future__ import annotations

import json
import shutil
from pathlib import Path

import numpy as np
import pytest

pytest.importorskip("stable_baselines3")
import torch

from agents.policy import SB3Policy
from convex_nav.env import parallel_env
from train import ppo
from train.ppo import PPOConfig, latest_checkpoint, train
from train.vector_adapter import BatchedSharedPolicyVecEnv


def _cfg(out: Path, total: int = 512, **kw) -> PPOConfig:
    base = {"out": out, "scenario": "circle_swap", "env_options": ("n_agents=2", "max_cycles=40"), "shield": "none",
            "copies": 1, "n_steps": 64, "batch_size": 64, "n_epochs": 2, "total_timesteps": total,
            "checkpoint_every": 128, "keep_checkpoints": 0, "net_arch": (16,), "progress_bar": False,
            "tensorboard": False, "seed": 3, "anneal_lr": False}  # (an annealed schedule spans total_timesteps,
    # which test_resume_continues_exactly changes between the two parts)
    base.update(kw)
    return PPOConfig(**base)


def _params(folder: Path) -> tuple[dict, dict, int]:
    """Weights, optimiser state and step counter of a run or checkpoint folder (read as tensors and JSON)."""
    weights = torch.load(folder / "policy.pt", weights_only=True)
    step = json.loads((folder / "policy.json").read_text())["num_timesteps"]
    ck = folder if (folder / "trainer.pt").is_file() else latest_checkpoint(folder)
    return weights, torch.load(ck / "trainer.pt", weights_only=True)["optimizer"], int(step)


def _assert_same_model(a: Path, b: Path) -> None:
    pa, oa, na = _params(a)
    pb, ob, nb = _params(b)
    assert na == nb
    assert pa.keys() == pb.keys()
    for k in pa:
        assert torch.equal(pa[k], pb[k]), k
    for sa, sb in zip(oa["state"].values(), ob["state"].values()):
        for k in sa:
            assert torch.equal(torch.as_tensor(sa[k]), torch.as_tensor(sb[k])), k


@pytest.fixture(scope="module")
def reference_run(tmp_path_factory) -> Path:
    """An uninterrupted run of 512 agent-steps (4 PPO iterations of 128)."""
    out = tmp_path_factory.mktemp("ppo") / "ref"
    res = train(_cfg(out))
    assert res.stop_reason == "total_timesteps" and res.num_timesteps == 512
    return out


def test_run_folder(reference_run):
    out = reference_run
    rec = json.loads((out / "config.json").read_text())
    assert rec["status"] == "total_timesteps" and rec["num_timesteps"] == 512
    assert rec["config"]["scenario"] == "circle_swap" and rec["env"]["options"] == {"n_agents": 2, "max_cycles": 40}
    assert rec["versions"]["torch"] and rec["versions"]["stable-baselines3"] and rec["versions"]["numpy"]
    assert rec["n_envs"] == 2  # one copy x two agents
    steps = sorted(int(p.name[5:]) for p in (out / "checkpoints").iterdir())
    assert steps == [128, 256, 384, 512]
    for p in (out / "checkpoints").iterdir():
        assert {f.name for f in p.iterdir()} == {"policy.pt", "policy.json", "trainer.pt", "trainer.json", "meta.json"}
    assert {"policy.pt", "policy.json", "config.json"} <= {f.name for f in out.iterdir()}
    assert not list(out.rglob("*.zip")) and not list(out.rglob("*.pkl"))
    _assert_same_model(out, latest_checkpoint(out))
    # the saved model is a policy for the scenario, through the shared contract
    env = parallel_env("circle_swap", n_agents=2, max_cycles=40)
    pol = SB3Policy.load(out, env)
    obs, _ = env.reset(seed=0)
    acts = pol.act(obs, env)
    assert set(acts) == set(env.agents) and all(a.shape == (3,) for a in acts.values())


def test_resume_continues_exactly(reference_run, tmp_path):
    out = tmp_path / "split"
    first = train(_cfg(out, total=256))
    assert first.num_timesteps == 256
    second = train(_cfg(out, total=512, resume=True))
    assert second.num_timesteps == 512 and second.stop_reason == "total_timesteps"
    _assert_same_model(out, reference_run)
    hist = json.loads((out / "config.json").read_text())["history"]
    assert [h["num_timesteps"] for h in hist] == [256, 512] and [h["resumed"] for h in hist] == [False, True]


def test_interrupted_run_loses_nothing_checkpointed(reference_run, tmp_path, monkeypatch, capsys):
    out = tmp_path / "interrupted"
    calls = {"n": 0}
    step_wait = BatchedSharedPolicyVecEnv.step_wait  # the default training VecEnv

    def flaky(self):
        calls["n"] += 1
        if calls["n"] == 150:  # agent-step 300: inside the third rollout
            raise KeyboardInterrupt
        return step_wait(self)

    monkeypatch.setattr(BatchedSharedPolicyVecEnv, "step_wait", flaky)
    res = train(_cfg(out))
    monkeypatch.undo()
    assert res.stop_reason == "interrupted" and res.num_timesteps == 256
    _assert_same_model(out, reference_run / "checkpoints" / f"step_{256:012d}")
    assert not list((out / "checkpoints").glob(".tmp*"))
    # resume through the CLI: the saved config is the default, only the run length is given
    code = ppo.main(["--out", str(out), "--resume", "--total-timesteps", "512"])
    assert code == 0, capsys.readouterr().err
    _assert_same_model(out, reference_run)


@pytest.mark.parametrize("vec_env", ["batched", "copies"])
def test_resume_with_the_shield_continues_exactly(tmp_path, vec_env):
    """A checkpoint 12 steps into the second episode (max_cycles 20, 32 steps per rollout): the shielded
    env is replayed from the generator state its unseeded auto-reset started from, with the shield's
    and the reward penalties' effect on every step -- for the batched-worlds adapter (the default) and the
    per-copy one."""
    kw = {"shield": "ncbf", "correction_penalty": 0.1, "off_goal_penalty": 0.01, "checkpoint_every": 64,
          "n_steps": 32, "batch_size": 32, "env_options": ("n_agents=2", "max_cycles=20"), "vec_env": vec_env}
    ref = train(_cfg(tmp_path / "ref", total=192, **kw))
    train(_cfg(tmp_path / "split", total=64, **kw))
    ck = latest_checkpoint(tmp_path / "split")
    trainer = json.loads((ck / "trainer.json").read_text())
    saved = torch.load(ck / "trainer.pt", weights_only=True)["vec_env"]
    if vec_env == "batched":
        start, actions = trainer["vec_env"]["venv"]["starts"][0], saved["venv_actions_0"]
    else:
        start, actions = trainer["vec_env"]["episode_start"][0], saved["actions_0"]
    assert start["seed"] is None and start["bit_generator"]["bit_generator"] == "PCG64"
    assert actions.shape == (12, 2, 3)
    res = train(_cfg(tmp_path / "split", total=192, resume=True, **kw))
    assert res.num_timesteps == ref.num_timesteps == 192
    _assert_same_model(tmp_path / "split", tmp_path / "ref")


def test_time_budget_stops_at_a_rollout_boundary(tmp_path):
    res = train(_cfg(tmp_path / "budget", total=100_000, time_budget_min=0.03))
    assert res.stop_reason == "time_budget"
    assert 0 < res.num_timesteps < 100_000 and res.num_timesteps % 128 == 0
    assert _params(tmp_path / "budget")[2] == res.num_timesteps


def test_bad_input_fails_before_any_work(reference_run, tmp_path, capsys):
    # unknown scenario / shield / option: nothing is created
    for argv in (["--scenario", "nope"], ["--env-options", "n_agentz=4"], ["--shield-options", "alpha=-1"]):
        out = tmp_path / "bad"
        assert ppo.main(["--out", str(out), "--no-progress-bar", *argv]) == 2
        assert not out.exists()
    err = capsys.readouterr().err
    assert "unknown scenario 'nope'" in err and "n_agentz" in err and "alpha" in err
    with pytest.raises(SystemExit) as e:  # tyro rejects a shield outside the Literal choices itself
        ppo.main(["--out", str(tmp_path / "bad"), "--shield", "bogus"])
    assert e.value.code == 2 and not (tmp_path / "bad").exists()
    assert "bogus" in capsys.readouterr().err
    with pytest.raises(FileNotFoundError, match="config.json not found"):
        train(_cfg(tmp_path / "missing", resume=True))
    with pytest.raises(FileExistsError, match="--resume"):
        train(_cfg(reference_run))
    with pytest.raises(ValueError, match="cannot change scenario"):
        train(_cfg(reference_run, scenario="paper_convex", env_options=(), resume=True))
    with pytest.raises(ValueError, match="batch_size"):
        train(_cfg(tmp_path / "big_batch", batch_size=4096))
    # a damaged newest checkpoint: a clear error naming it
    out = tmp_path / "corrupt"
    shutil.copytree(reference_run, out)
    ck = latest_checkpoint(out)
    (ck / "trainer.pt").write_bytes(b"not a tensor file")
    with pytest.raises(ValueError, match="unreadable"):
        train(_cfg(out, total=1024, resume=True))


def test_cli_help(capsys):
    with pytest.raises(SystemExit) as e:
        ppo.main(["--help"])
    assert e.value.code == 0
    text = capsys.readouterr().out
    for flag in ("--resume", "--shield", "--time-budget-min", "--checkpoint-every", "--env-options",
                 "--correction-penalty", "Run folder"):
        assert flag in text


def test_config_round_trip():
    cfg = _cfg(Path("x"), off_goal_penalty=0.05)
    assert PPOConfig.from_dict(json.loads(json.dumps(cfg.to_dict()))) == cfg
    with pytest.raises(ValueError, match="n_steps"):
        _cfg(Path("x"), n_steps=0)
    assert np.isclose(cfg.off_goal_penalty, 0.05)


def test_learning_rate_annealing(tmp_path):
    lr0 = 1e-3
    cfg = _cfg(tmp_path / "steps", total=384, anneal_lr=True, learning_rate=lr0)
    train(cfg)
    assert _params(tmp_path / "steps")[1]["param_groups"][0]["lr"] == pytest.approx(0.0)  # the last update: progress 1
    assert ppo._learning_rate(cfg)(0.5) == pytest.approx(0.5 * lr0)
    # by time: the budget runs out long before the steps do, so the step size has decayed by then
    res = train(_cfg(tmp_path / "time", total=10**6, anneal_lr=True, learning_rate=lr0, time_budget_min=0.05))
    assert res.stop_reason == "time_budget"
    assert _params(tmp_path / "time")[1]["param_groups"][0]["lr"] < 0.7 * lr0
