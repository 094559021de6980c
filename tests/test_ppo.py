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


# --- PPO-Lagrangian and guided observations ---------------------------------------------------------------

def test_lagrangian_shapes_the_reward_and_counts_episode_costs():
    import convex_nav

    def make():
        v = BatchedSharedPolicyVecEnv(convex_nav.vector_env("circle_swap", 2, shield=None, n_agents=2, max_cycles=60,
                                                            random_rotation=False))
        v.seed(0)
        v.reset()
        return v

    ref, vec = make(), make()
    vec.cost_weight = 2.0
    # agent 0 (integrator, at +x) drives towards -x, agent 1 (unicycle, at -x facing the centre) forwards: they
    # meet in the middle and pass through each other (no contact response), in contact for a while
    head_on = np.tile([[-1.0, 0.0, 0.0], [1.0, 0.0, 0.0]], (2, 1)).astype(np.float32)
    contact = np.zeros(4)
    for _ in range(60):
        _, r_ref, _, i_ref = ref.step(head_on)
        _, r, _, _ = vec.step(head_on)
        c = np.array([i["cost"] for i in i_ref])
        np.testing.assert_allclose(r, ((r_ref - 2.0 * c) / 3.0).astype(np.float32), rtol=1e-6)
        contact += c
    assert contact.min() > 0  # every agent was in contact
    np.testing.assert_array_equal(vec.episode_costs, contact)  # both worlds ended at the time limit


def test_lagrangian_run_updates_lambda_and_resumes_exactly(tmp_path):
    kw = {"cost_limit": 0.0, "lagrangian_lr": 0.5, "lagrangian_init": 0.1, "env_options": ("n_agents=2", "max_cycles=16"),
          "n_steps": 32, "batch_size": 32, "checkpoint_every": 64}
    ref = train(_cfg(tmp_path / "ref", total=192, **kw))
    lam = [json.loads((ck / "trainer.json").read_text())["vec_env"]["cost_weight"]
           for ck in sorted((tmp_path / "ref" / "checkpoints").iterdir())]
    assert lam[0] >= 0.1 and all(a <= b for a, b in zip(lam, lam[1:]))  # limit 0: costs only ever raise it
    train(_cfg(tmp_path / "split", total=64, **kw))
    res = train(_cfg(tmp_path / "split", total=192, resume=True, **kw))
    assert res.num_timesteps == ref.num_timesteps
    _assert_same_model(tmp_path / "split", tmp_path / "ref")


def test_guided_observations_are_the_planner_features_and_the_policy_rebuilds_them(tmp_path):
    import convex_nav
    from agents.navigation import Guidance

    opts = {"n_agents": 2, "n_obstacles": 2, "max_cycles": 12}
    vec = BatchedSharedPolicyVecEnv(convex_nav.vector_env("random", 2, shield="ncbf", **opts), guidance=True)
    vec.seed(5)
    obs = vec.reset()
    base = vec.venv.observation_space.shape[-1]
    assert obs.shape == (4, base + 3) and vec.observation_space.shape == (base + 3,)
    g = Guidance(1, scale=vec.guidance.scale)
    g.reset_world(0, vec.venv.worlds[0].world)
    np.testing.assert_array_equal(obs[:2, base:], g.features(0, vec.venv.poses[0]))
    assert np.all(np.abs(obs[:, base:base + 2].astype(float) ** 2 @ np.ones(2) - 1.0) < 1e-5)  # unit directions
    # a short guided run: the saved policy declares it, and SB3Policy rebuilds the features for any client
    cfg = _cfg(tmp_path / "g", total=128, scenario="random", env_options=tuple(f"{k}={v}" for k, v in opts.items()),
               shield="ncbf", n_steps=32, batch_size=32, guidance=True)
    train(cfg)
    meta = json.loads((tmp_path / "g" / "policy.json").read_text())
    assert meta["guidance"]["scale"] == pytest.approx(vec.guidance.scale)
    env = parallel_env("random", **opts)
    o, _ = env.reset(seed=5)
    pol = SB3Policy.load(tmp_path / "g", env)
    a = pol.act(o, env)
    stacked = np.concatenate([np.stack([o[k] for k in env.agents]), pol._guidance_features(env, env.agents)], axis=1)
    want, _ = pol.model.predict(stacked, deterministic=True)
    np.testing.assert_array_equal(np.stack([a[k] for k in env.agents]), want)
    with pytest.raises(ValueError, match="guidance"):
        _cfg(tmp_path / "x", guidance=True, vec_env="copies")


def test_residual_policy_adds_the_planners_actions_and_zero_output_is_the_planner(tmp_path):
    import convex_nav
    from agents.navigation import Navigator
    from shields import NCBFShield

    opts = {"n_agents": 3, "n_obstacles": 2, "max_cycles": 40}
    vec = BatchedSharedPolicyVecEnv(convex_nav.vector_env("random", 2, shield="ncbf", **opts), residual=True)
    vec.seed(7)
    vec.reset()
    # world 0 (seed 7) against the single shielded env driven by the Navigator itself
    env = NCBFShield(parallel_env("random", **opts))
    env.reset(seed=7)
    raw, nav = env.unwrapped, Navigator(keep_out=None)
    zero = np.zeros((6, vec.action_space.shape[0]), np.float32)
    moved = 0.0
    for _ in range(25):
        U = nav(raw.world)
        A = raw.inputs_to_actions(U[:, : raw.action_dim])
        before = raw.world.poses.copy()
        env.step({a: A[i] for i, a in enumerate(raw.agents)})
        vec.step(zero)
        moved += float(np.abs(raw.world.poses - before).sum())
        np.testing.assert_allclose(vec.venv.poses[0], raw.world.poses, atol=1e-9)
    assert moved > 1.0  # the planner drove the robots
    # a short residual run: the saved policy declares it and SB3Policy adds the planner's actions again
    cfg = _cfg(tmp_path / "r", total=128, scenario="random", env_options=tuple(f"{k}={v}" for k, v in opts.items()),
               shield="ncbf", n_steps=32, batch_size=32, residual=True)
    train(cfg)
    meta = json.loads((tmp_path / "r" / "policy.json").read_text())
    assert meta["residual"] == {"planner": "Navigator"}
    env2 = parallel_env("random", **opts)
    o, _ = env2.reset(seed=5)
    pol = SB3Policy.load(tmp_path / "r", env2)
    assert pol.residual
    a = pol.act(o, env2)
    out, _ = pol.model.predict(np.stack([o[k] for k in env2.agents]), deterministic=True)
    r2 = env2.unwrapped
    base = r2.inputs_to_actions(Navigator(keep_out=None)(r2.world)[:, : r2.action_dim])
    np.testing.assert_allclose(np.stack([a[k] for k in env2.agents]), np.clip(np.clip(out, -1, 1) + base, -1, 1),
                               atol=1e-6)
    with pytest.raises(ValueError, match="residual"):
        _cfg(tmp_path / "x", residual=True, vec_env="copies")
    meta["residual"] = {"planner": "Proportional"}
    (tmp_path / "r" / "policy.json").write_text(json.dumps(meta))
    with pytest.raises(ValueError, match="residual"):
        SB3Policy.load(tmp_path / "r", env2)
