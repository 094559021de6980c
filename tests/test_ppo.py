"""train.ppo: a short run, its files, exact resume (weights, optimiser, step counter), interruption,
the time budget, and bad input failing before any work."""

from __future__ import annotations

import json
import shutil
from pathlib import Path

import numpy as np
import pytest

pytest.importorskip("stable_baselines3")
import torch
from stable_baselines3 import PPO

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


def _params(path: Path) -> tuple[dict, dict, int]:
    m = PPO.load(path, device="cpu")
    return ({k: v.clone() for k, v in m.policy.state_dict().items()}, m.policy.optimizer.state_dict(),
            int(m.num_timesteps))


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
        assert {f.name for f in p.iterdir()} == {"model.zip", "state.pkl", "meta.json"}
    _assert_same_model(out / "model.zip", latest_checkpoint(out) / "model.zip")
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
    _assert_same_model(out / "model.zip", reference_run / "model.zip")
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
    _assert_same_model(out / "model.zip", reference_run / "checkpoints" / f"step_{256:012d}" / "model.zip")
    assert not list((out / "checkpoints").glob(".tmp*"))
    # resume through the CLI: the saved config is the default, only the run length is given
    code = ppo.main(["--out", str(out), "--resume", "--total-timesteps", "512"])
    assert code == 0, capsys.readouterr().err
    _assert_same_model(out / "model.zip", reference_run / "model.zip")


def test_resume_with_the_shield(tmp_path):
    out = tmp_path / "ncbf"
    train(_cfg(out, total=128, shield="ncbf", correction_penalty=0.1, off_goal_penalty=0.01))
    res = train(_cfg(out, total=256, shield="ncbf", correction_penalty=0.1, off_goal_penalty=0.01, resume=True))
    assert res.num_timesteps == 256
    vec = __import__("cloudpickle").loads((latest_checkpoint(out) / "state.pkl").read_bytes())["vec_env"]
    assert vec.correction_penalty == 0.1 and vec.off_goal_penalty == 0.01
    assert type(vec).__name__ == "BatchedSharedPolicyVecEnv" and vec.venv.shield == "ncbf"
    assert vec.venv.filters is not None and vec.venv.filters.num_worlds == 1


def test_time_budget_stops_at_a_rollout_boundary(tmp_path):
    res = train(_cfg(tmp_path / "budget", total=100_000, time_budget_min=0.03))
    assert res.stop_reason == "time_budget"
    assert 0 < res.num_timesteps < 100_000 and res.num_timesteps % 128 == 0
    assert _params(tmp_path / "budget" / "model.zip")[2] == res.num_timesteps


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
    (ck / "state.pkl").write_bytes(b"not a pickle")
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
    train(_cfg(tmp_path / "steps", total=384, anneal_lr=True, learning_rate=lr0))
    m = PPO.load(tmp_path / "steps" / "model.zip", device="cpu")
    assert m.policy.optimizer.param_groups[0]["lr"] == pytest.approx(0.0)  # the last update is at progress 1
    assert m.lr_schedule(0.5) == pytest.approx(0.5 * lr0)
    # by time: the budget runs out long before the steps do, so the step size has decayed by then
    res = train(_cfg(tmp_path / "time", total=10**6, anneal_lr=True, learning_rate=lr0, time_budget_min=0.05))
    m = PPO.load(tmp_path / "time" / "model.zip", device="cpu")
    assert res.stop_reason == "time_budget"
    assert m.policy.optimizer.param_groups[0]["lr"] < 0.7 * lr0
