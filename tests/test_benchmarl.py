"""BenchMARL on the batched worlds: the TorchRL env (specs, the vector env bit for bit across automatic and
partial resets, seeds, bad arguments), the task, a tiny MAPPO run through ``python -m train.benchmarl``'s main,
and the exported policy acting as the trained module does (skipped only without the optional benchmarl/torchrl)."""

from __future__ import annotations

import json
import pickle
from pathlib import Path

import numpy as np
import pytest

torch = pytest.importorskip("torch", reason="torch (the [train] extra) is not installed")
pytest.importorskip("torchrl", reason="the optional extra [torchrl] (torchrl==0.11.1) is not installed")
pytest.importorskip("benchmarl", reason="benchmarl is not installed (make installs benchmarl==1.5.2 with --no-deps)")

from tensordict import TensorDict
from torchrl.envs.utils import ExplorationType, check_env_specs, set_exploration_type

import convex_nav
import train.benchmarl as tb
from train.benchmarl_policy import POLICY_FORMAT, BenchMARLPolicy, save_benchmarl_policy
from train.benchmarl_task import ConvexNavClass, ConvexNavTask, make_task
from train.torchrl_env import ConvexNavTorchEnv

torch.set_num_threads(1)

# world 0 of seed 3 starts at its goal (a huge goal tolerance): it terminates on step 1 and auto-resets while
# worlds 1 and 2 go on; all truncate later (max_cycles 8), world 0 one step after the others
DESYNC = {"n_agents": 2, "n_obstacles": 2, "max_cycles": 8, "goal_tolerance": 7.0, "heading_tolerance": 4.0}
SMALL = {"n_agents": 2, "n_obstacles": 2, "max_cycles": 8}


def _actions(T, B, n, M, seed=0):
    return np.random.default_rng(seed).uniform(-1.2, 1.2, (T, B, n, M)).astype(np.float32)  # clipped by the env


def _step(env, td, a):
    td.set(("agents", "action"), torch.as_tensor(a))
    return env.step_and_maybe_reset(td)


# ------------------------------------------------------------------------------------------------------------
# the env
# ------------------------------------------------------------------------------------------------------------


@pytest.mark.parametrize(("shield", "info"), [("ncbf", True), (None, True), ("none", False)])
def test_specs_pass_torchrl_check_and_have_benchmarls_layout(shield, info):
    env = ConvexNavTorchEnv("random", 3, shield=shield, seed=0, info=info, **SMALL)
    check_env_specs(env)
    assert env.batch_size == torch.Size([3])
    assert env.reset_keys == ["_reset"] and sorted(env.done_keys) == ["done", "terminated", "truncated"]
    obs = env.full_observation_spec["agents", "observation"]
    act = env.full_action_spec["agents", "action"]
    assert obs.shape == (3, 2, 80) and obs.dtype == torch.float32
    assert act.shape == (3, 2, 3) and bool((act.space.low == -1).all()) and bool((act.space.high == 1).all())
    assert env.full_reward_spec["agents", "reward"].shape == (3, 2, 1)
    assert env.full_done_spec["done"].shape == (3, 1) and env.full_observation_spec["agents"].shape == (3, 2)
    info_keys = set(env.full_observation_spec["agents"].keys()) - {"observation"}
    if not info:
        assert info_keys == set()
    else:
        keys = set(env.full_observation_spec["agents", "info"].keys())
        base = {"cost", "collisions", "at_goal"}
        assert keys == (base if shield is None else base | {"shield_correction", "shield_intervened", "shield_fallback"})
    assert env.full_observation_spec_unbatched["agents", "observation"].shape == (2, 80)  # what the task hands on


@pytest.mark.parametrize("shield", [None, "ncbf"])
def test_rollout_equals_the_vector_env_bit_for_bit_across_automatic_resets(shield):
    B, T = 3, 20
    venv = convex_nav.vector_env("random", B, shield=shield, **DESYNC)
    env = ConvexNavTorchEnv("random", B, shield=shield, seed=3, **DESYNC)
    obs, infos = venv.reset(seed=3)
    td = env.reset()
    assert np.array_equal(td["agents", "observation"].numpy(), obs)
    assert np.array_equal(td["agents", "info", "at_goal"].numpy(), infos["at_goal"]) and infos["at_goal"][0].all()
    A = _actions(T, B, 2, 3)
    dones = []
    for t in range(T):
        out, td = _step(env, td, A[t])
        obs, rew, term, trunc, infos = venv.step(A[t])
        nxt = out["next"]
        # the step's own observation (the last of an ended episode), its reward and flags
        assert np.array_equal(nxt["agents", "observation"].numpy(), infos["final_obs"])
        assert np.array_equal(nxt["agents", "reward"].numpy()[..., 0], rew.astype(np.float32))
        assert np.array_equal(nxt["terminated"].numpy()[:, 0], term)
        assert np.array_equal(nxt["truncated"].numpy()[:, 0], trunc)
        assert np.array_equal(nxt["done"].numpy()[:, 0], term | trunc)
        info = nxt["agents", "info"]
        assert np.array_equal(info["cost"].numpy(), infos["cost"].astype(np.float32))
        assert np.array_equal(info["collisions"].numpy(), infos["collisions"].astype(np.float32))
        assert np.array_equal(info["at_goal"].numpy(), infos["at_goal"])
        if shield is not None:
            assert np.array_equal(info["shield_correction"].numpy(), infos["shield_correction"].astype(np.float32))
            assert np.array_equal(info["shield_fallback"].numpy(), np.repeat(infos["shield_fallback"][:, None], 2, 1))
        # what the next step starts from: the next episode's first observation where one ended
        assert np.array_equal(td["agents", "observation"].numpy(), obs)
        assert not td["done"].any()
        dones.append(term | trunc)
    dones = np.array(dones)
    assert dones[0].tolist() == [True, False, False]  # one world reset alone
    assert dones[:, 0].sum() >= 3 and dones[:, 1].sum() >= 2  # several episodes per world
    assert any(0 < d.sum() < B for d in dones[1:])


def test_partial_reset_of_an_unfinished_world_is_the_parallel_envs_unseeded_reset():
    """World 1 reset alone mid-episode continues as the ParallelEnv reset with seed s + 1, stepped, then reset
    without a seed; worlds 0 and 2 are untouched (they go on as in the vector env without that reset)."""
    B, s = 3, 10
    env = ConvexNavTorchEnv("random", B, seed=s, **SMALL)
    venv = convex_nav.vector_env("random", B, **SMALL)
    ref1 = convex_nav.parallel_env("random", **SMALL)
    agents = ref1.possible_agents
    venv.reset(seed=s)
    ref1.reset(seed=s + 1)
    td = env.reset()
    A = _actions(6, B, 2, 3, seed=1)
    for t in range(3):
        out, td = _step(env, td, A[t])
        venv.step(A[t])
        ref1.step(dict(zip(agents, A[t, 1])))
    before = td["agents", "observation"].clone()
    td.set("_reset", torch.tensor([[False], [True], [False]]))
    td = env.reset(td)
    o1, _ = ref1.reset()
    got = td["agents", "observation"].numpy()
    assert np.array_equal(got[1], np.stack([o1[a] for a in agents]))
    assert not np.array_equal(got[1], before[1].numpy())
    assert np.array_equal(got[[0, 2]], before[[0, 2]].numpy())
    for t in range(3, 6):
        out, td = _step(env, td, A[t])
        obs, rew, *_ = venv.step(A[t])
        o1, r1, *_ = ref1.step(dict(zip(agents, A[t, 1])))
        nxt = out["next"]
        assert np.array_equal(nxt["agents", "observation"].numpy()[[0, 2]], obs[[0, 2]])
        assert np.array_equal(nxt["agents", "reward"].numpy()[[0, 2], :, 0], rew[[0, 2]].astype(np.float32))
        assert np.array_equal(nxt["agents", "observation"].numpy()[1], np.stack([o1[a] for a in agents]))
        assert np.array_equal(nxt["agents", "reward"].numpy()[1, :, 0], np.array([r1[a] for a in agents], np.float32))


def test_full_resets_use_the_seed_once_and_masks_select_worlds():
    B = 3
    env = ConvexNavTorchEnv("random", B, **SMALL)
    venv = convex_nav.vector_env("random", B, **SMALL)
    env.set_seed(5)
    first = env.reset()["agents", "observation"].numpy()
    assert np.array_equal(first, venv.reset(seed=5)[0])  # world w seeded 5 + w
    again = env.reset()["agents", "observation"].numpy()  # no seed now: every world's generator goes on
    assert np.array_equal(again, venv.reset()[0]) and not np.array_equal(again, first)
    env.set_seed(5)
    assert np.array_equal(env.reset()["agents", "observation"].numpy(), first)
    # an all-False mask changes nothing; an all-True mask after set_seed is a seeded full reset
    td = env.reset()
    cur = td["agents", "observation"].clone()
    td.set("_reset", torch.zeros(B, 1, dtype=torch.bool))
    assert torch.equal(env.reset(td)["agents", "observation"], cur)
    env.set_seed(5)
    td.set("_reset", torch.ones(B, 1, dtype=torch.bool))
    assert np.array_equal(env.reset(td)["agents", "observation"].numpy(), first)


def test_seeded_rollouts_are_deterministic_and_reset_inside():
    def rollout():
        env = ConvexNavTorchEnv("circle_swap", 2, shield="ncbf", seed=0, n_agents=3, max_cycles=6)
        g = torch.Generator().manual_seed(0)

        def policy(td):
            shape = td["agents", "observation"].shape[:-1] + (3,)
            return td.set(("agents", "action"), torch.rand(shape, generator=g) * 2 - 1)

        return env.rollout(14, policy, break_when_any_done=False)

    r1, r2 = rollout(), rollout()
    keys = r1.keys(True, True)
    assert set(keys) == set(r2.keys(True, True))
    for k in keys:
        assert torch.equal(r1[k], r2[k]), k
    assert int(r1["next", "done"].sum()) == 4  # both worlds truncated after 6 and 12 steps
    # after the truncation at step 6 the rollout carries on from the next episode's first observation
    assert not torch.equal(r1["agents", "observation"][:, 6], r1["next", "agents", "observation"][:, 5])


@pytest.mark.parametrize(("kwargs", "match"), [
    ({"scenario": "nope"}, "scenario"), ({"num_envs": 0}, "num_envs"), ({"shield": "bogus"}, "shield"),
    ({"info": "yes"}, "info"), ({"seed": "x"}, "seed"), ({"foo": 1}, "foo"), ({"device": "banana"}, "device"),
    ({"shield_options": [1]}, "shield_options"), ({"shield_options": {"margin": 0.1}}, "shield_options"),
    ({"shield": "ncbf", "shield_options": {"bogus": 1}}, "bogus"), ({"n_agents": "abc"}, "n_agents"),
])
def test_bad_env_arguments_raise_value_errors_naming_them(kwargs, match):
    with pytest.raises(ValueError, match=match):
        ConvexNavTorchEnv(**kwargs)


def test_tasks_defaults_overrides_and_errors():
    assert {"CIRCLE_SWAP", "RANDOM", "NARROW_GAP", "PAPER_CONVEX"} <= set(ConvexNavTask.__members__)
    t = make_task("random", options={"n_agents": 3, "max_cycles": 30})
    assert isinstance(t, ConvexNavClass) and t.name == "RANDOM"
    assert t.config == {"scenario": "random", "options": {"n_agents": 3, "max_cycles": 30}, "shield": "ncbf",
                        "shield_options": {}, "max_steps": None, "guidance": False}
    assert ConvexNavTask.RANDOM.get_task(config={"options": {"n_agents": 3, "max_cycles": 30}}) == t
    assert pickle.loads(pickle.dumps(t)) == t  # BenchMARL pickles the task
    env = t.get_env_fun(4, True, 0, "cpu")()
    assert env.batch_size == torch.Size([4]) and t.max_steps(env) == 30 and t.group_map(env) == {
        "agents": ["agent_0", "agent_1", "agent_2"]}
    assert set(t.observation_spec(env)["agents"].keys()) == {"observation"}
    assert set(t.info_spec(env)["agents"].keys()) == {"info"}
    assert t.action_spec(env)["agents", "action"].shape == (3, 3)
    assert make_task("circle_swap", shield=None, max_steps=7).max_steps(env) == 7
    for args, kw, match in [("nope", {}, "task"), ("random", {"bogus": 1}, "bogus"), ("random", {"max_steps": 0}, "max_steps"),
                            ("random", {"options": {"foo": 1}}, "foo"), ("random", {"scenario": "circle_swap"}, "scenario"),
                            ("random", {"shield": None, "shield_options": {"margin": 0.1}}, "shield_options"),
                            ("random", {"shield": "x"}, "shield"), ("random", {"guidance": 1}, "guidance")]:
        with pytest.raises(ValueError, match=match):
            make_task(args, **kw)


# ------------------------------------------------------------------------------------------------------------
# the command and the exported policy
# ------------------------------------------------------------------------------------------------------------

TINY = ["--algorithm", "mappo", "--task", "random", "--env-options", "n_agents=3", "n_obstacles=2", "max_cycles=20",
        "--max-frames", "400", "--frames-per-batch", "200", "--n-envs", "4", "--eval-episodes", "2",
        "--eval-interval", "200", "--seed", "0"]


@pytest.fixture(scope="module")
def tiny_run(tmp_path_factory):
    """A 2-iteration MAPPO run through main (the Experiment kept to compare its policy with the files)."""
    out = tmp_path_factory.mktemp("bm") / "run"
    captured = {}
    orig = tb.prepare
    mp = pytest.MonkeyPatch()
    mp.setattr(tb, "prepare", lambda run: captured.setdefault("exp", orig(run)))
    try:
        rc = tb.main(TINY + ["--out", str(out)])
    finally:
        mp.undo()
    return rc, out, captured["exp"]


def test_tiny_mappo_run_writes_policy_files_and_logs(tiny_run):
    from benchmarl.models.mlp import MlpConfig

    rc, out, _exp = tiny_run
    assert rc == 0
    rec = json.loads((out / "run.json").read_text())
    assert rec["frames"] == 400 and rec["iterations"] == 2 and rec["agent_steps"] == 1200
    assert rec["algorithm"] == "mappo" and rec["task"]["config"]["shield"] == "ncbf"
    assert rec["experiment_config"]["on_policy_n_minibatch_iters"] == 45  # BenchMARL's default, not ours
    assert rec["experiment_config"]["loggers"] == ["csv"] and rec["experiment_config"]["render"] is False
    meta = json.loads((out / "policy.json").read_text())
    default = MlpConfig.get_from_yaml()
    assert meta["format"] == POLICY_FORMAT and meta["algorithm"] == "mappo" and meta["agents"] == ["agent_0", "agent_1",
                                                                                                     "agent_2"]
    assert meta["model"]["num_cells"] == list(default.num_cells) == [256, 256]
    assert meta["model"]["activation_class"] == "torch.nn.Tanh" and default.activation_class is torch.nn.Tanh
    assert meta["model"]["share_params"] is True and (meta["model"]["in_features"], meta["model"]["out_features"]) == (80, 6)
    assert meta["distribution"]["class"] == "TanhNormal" and meta["distribution"]["low"] == [-1.0] * 3
    assert meta["task"]["config"]["options"] == {"n_agents": 3, "n_obstacles": 2, "max_cycles": 20}
    state = torch.load(out / "policy.pt", weights_only=True)
    assert {k: tuple(v.shape) for k, v in state.items()} == {"0.weight": (256, 80), "0.bias": (256,), "2.weight": (256, 256),
                                                             "2.bias": (256,), "4.weight": (6, 256), "4.bias": (6,)}
    scalars = Path(rec["benchmarl_folder"]) / Path(rec["benchmarl_folder"]).name / "scalars"
    for name in ("collection_agents_info_cost", "collection_agents_info_collisions", "collection_agents_info_at_goal",
                 "collection_agents_info_shield_correction", "eval_reward_episode_reward_mean"):
        assert (scalars / f"{name}.csv").is_file(), name


def _benchmarl_actions(exp, obs, mode=ExplorationType.DETERMINISTIC):
    lead = obs.shape[:-2]
    td = TensorDict({"agents": TensorDict({"observation": torch.as_tensor(obs)}, batch_size=obs.shape[:-1])},
                    batch_size=lead)
    with set_exploration_type(mode), torch.no_grad():
        return exp.policy(td)["agents", "action"].numpy()


def test_loaded_policy_acts_as_the_trained_module_in_deterministic_mode(tiny_run):
    _rc, out, exp = tiny_run
    opts = {"n_agents": 3, "n_obstacles": 2, "max_cycles": 20}
    penv = convex_nav.parallel_env("random", **opts)
    policy = BenchMARLPolicy.load(out, penv)
    venv = convex_nav.vector_env("random", 5, shield="ncbf", **opts)
    obs = venv.reset(seed=11)[0]
    obs = np.concatenate([obs, np.random.default_rng(0).uniform(-3, 3, obs.shape).astype(np.float32)])  # + saturating
    ref = _benchmarl_actions(exp, obs)
    assert ref.shape == (10, 3, 3) and np.abs(ref).max() <= 1 and np.abs(ref).max() > 0.1
    assert np.array_equal(policy.predict(obs), ref)  # the same batch: bit for bit
    for w in range(len(obs)):  # the Policy contract, one world at a time, against the module on that world
        acts = policy.act(dict(zip(penv.possible_agents, obs[w])), penv)
        assert list(acts) == penv.possible_agents and all(a.dtype == np.float32 for a in acts.values())
        assert np.array_equal(np.stack(list(acts.values())), _benchmarl_actions(exp, obs[w]))
    assert not np.allclose(_benchmarl_actions(exp, obs, ExplorationType.RANDOM), ref)  # (deterministic mode mattered)
    policy.reset(0)
    assert policy.act({}, penv) == {}
    # another observation layout, a missing folder, a pickle that is more than tensors
    with pytest.raises(ValueError, match="observation space"):
        BenchMARLPolicy.load(out, convex_nav.parallel_env("random", n_neighbours=2, **opts))
    with pytest.raises(FileNotFoundError):
        BenchMARLPolicy.load(out / "nothing", penv)


class _Planted:
    def __reduce__(self):
        return (print, ("unpickled code ran",))


def test_policy_files_never_unpickle_code(tiny_run, tmp_path, capsys):
    _, out, _ = tiny_run
    (tmp_path / "policy.json").write_text((out / "policy.json").read_text())
    torch.save({"0.weight": _Planted()}, tmp_path / "policy.pt")
    with pytest.raises(ValueError, match="cannot load"):
        BenchMARLPolicy.read(tmp_path)
    assert "unpickled code ran" not in capsys.readouterr().out
    meta = json.loads((out / "policy.json").read_text())
    meta["weights"] = "../policy.pt"
    (tmp_path / "policy.json").write_text(json.dumps(meta))
    with pytest.raises(ValueError, match="weights"):
        BenchMARLPolicy.read(tmp_path)


def test_per_agent_networks_and_independent_normal_export(tmp_path):
    """share_policy_params False (one network per agent, vmapped by TorchRL) and IndependentNormal (loc, clipped
    by the env) -- an untrained experiment, exported and compared."""
    from benchmarl.algorithms import MappoConfig
    from benchmarl.experiment import Experiment
    from benchmarl.models.mlp import Mlp, MlpConfig

    run = tb.RunConfig(out=tmp_path, max_frames=200, frames_per_batch=200, n_envs=2, eval_episodes=2,
                       eval_interval=200, loggers="none")
    cfg = tb.experiment_config(run, on_policy=True)
    cfg.share_policy_params = False
    algo = MappoConfig.get_from_yaml()
    algo.use_tanh_normal = False
    exp = Experiment(task=make_task("circle_swap", options={"n_agents": 3}, shield=None), algorithm_config=algo,
                     model_config=MlpConfig.get_from_yaml(), critic_model_config=MlpConfig.get_from_yaml(), seed=1,
                     config=cfg)
    (mlp,) = [m for m in exp.group_policies["agents"].modules() if isinstance(m, Mlp)]
    with torch.no_grad():
        mlp.mlp.params["4", "weight"].data.mul_(30)  # large locs: beyond [-1, 1] for some agents
    save_benchmarl_policy(exp, tmp_path / "p")
    penv = convex_nav.parallel_env("circle_swap", n_agents=3)
    policy = BenchMARLPolicy.load(tmp_path / "p", penv)
    assert not policy.share_params and policy.distribution == "IndependentNormal" and len(policy.nets) == 3
    obs = convex_nav.vector_env("circle_swap", 4, n_agents=3).reset(seed=0)[0]
    ref = _benchmarl_actions(exp, obs)
    assert np.abs(ref).max() > 1  # BenchMARL sends loc unclipped (the env clips it)
    got = policy.predict(obs)
    assert np.array_equal(got, np.clip(ref, -1, 1))  # vmapped over the agents as TorchRL does: bit for bit
    assert np.abs(got).max() <= 1
    # the contract with agents missing (finished): each present agent gets its own network's action
    w0 = _benchmarl_actions(exp, obs[0])
    acts = policy.act({"agent_2": obs[0, 2], "agent_0": obs[0, 0]}, penv)
    assert list(acts) == ["agent_2", "agent_0"]
    assert np.array_equal(acts["agent_2"], np.clip(w0[2], -1, 1)) and np.array_equal(acts["agent_0"], np.clip(w0[0], -1, 1))
    with pytest.raises(ValueError, match="one network per agent"):  # same spaces, other agents
        BenchMARLPolicy.load(tmp_path / "p", convex_nav.parallel_env("circle_swap", n_agents=4))


@pytest.mark.parametrize(("args", "match"), [
    (["--algorithm", "foo"], "invalid choice"), (["--env-options", "n_agents"], "KEY=VALUE"),
    (["--env-options", "bogus=1"], "bogus"), (["--frames-per-batch", "7"], "evaluation_interval"),
    (["--max-frames", "0"], "--max-frames"), (["--shield", "off", "--shield-options", "margin=0.1"], "without a shield"),
    (["--task", "nope"], "invalid choice"),
])
def test_command_errors_are_one_line_and_exit_2(args, match, tmp_path, capsys):
    out = tmp_path / "o"
    assert tb.main(args + ["--out", str(out)]) == 2
    err = [line for line in capsys.readouterr().err.splitlines() if line.strip()]
    assert len(err) == 1 and err[0].startswith("error: ") and match in err[0], err
    assert not out.exists()


def test_command_refuses_to_replace_a_policy_without_overwrite(tmp_path, capsys):
    (tmp_path / "policy.json").write_text("{}")
    assert tb.main(["--out", str(tmp_path)]) == 2
    assert "exists" in capsys.readouterr().err
    assert sorted(p.name for p in tmp_path.iterdir()) == ["policy.json"]


# ------------------------------------------------------------------------------------------------------------
# guided observations
# ------------------------------------------------------------------------------------------------------------


def test_guided_env_appends_the_planner_features_across_automatic_resets():
    from agents.navigation import Guidance

    B, T = 3, 12
    plain = ConvexNavTorchEnv("random", B, seed=3, **DESYNC)
    check_env_specs(ConvexNavTorchEnv("random", B, seed=3, guidance=True, **DESYNC))
    env = ConvexNavTorchEnv("random", B, seed=3, guidance=True, **DESYNC)
    assert env.full_observation_spec["agents", "observation"].shape == (B, 2, 83)
    td, tp = env.reset(), plain.reset()
    obs = td["agents", "observation"].numpy()
    assert np.array_equal(obs[..., :80], tp["agents", "observation"].numpy())
    ref = Guidance(1, scale=env.guidance.scale)
    ref.reset_world(0, env.venv.worlds[1].world)
    np.testing.assert_array_equal(obs[1, :, 80:], ref.features(0, env.venv.poses[1]))
    A = _actions(T, B, 2, 3)
    for t in range(T):
        out, td = _step(env, td, A[t])
        outp, tp = _step(plain, tp, A[t])
        nxt = out["next"]["agents", "observation"].numpy()
        assert np.array_equal(nxt[..., :80], outp["next"]["agents", "observation"].numpy())
        assert np.array_equal(td["agents", "observation"].numpy()[..., :80], tp["agents", "observation"].numpy())
        assert np.all(np.abs((nxt[..., 80:82].astype(float) ** 2).sum(-1) - 1.0) < 1e-5)  # unit directions
        assert np.all((nxt[..., 82] >= 0) & (nxt[..., 82] <= 1))


def test_guided_mappo_policy_rebuilds_its_features(tmp_path):
    out = tmp_path / "g"
    assert tb.main(TINY + ["--out", str(out), "--guidance"]) == 0
    meta = json.loads((out / "policy.json").read_text())
    assert meta["guidance"]["scale"] > 0
    env = convex_nav.parallel_env("random", n_agents=3, n_obstacles=2, max_cycles=20)  # TINY's task
    o, _ = env.reset(seed=1)
    pol = BenchMARLPolicy.load(out, env)
    a = pol.act(o, env)
    obs = np.concatenate([np.stack([o[k] for k in env.agents]), pol.guidance(env, env.agents)], axis=1)
    np.testing.assert_array_equal(np.stack([a[k] for k in env.agents]), pol.predict(obs))
    with pytest.raises(ValueError, match="observation space"):  # an unguided env's policy would not fit
        BenchMARLPolicy.load(tmp_path / "g", convex_nav.parallel_env("random", n_agents=3, n_obstacles=2,
                                                                     n_neighbours=2))
