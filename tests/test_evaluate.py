"""train.evaluate: the JSON numbers against a direct count, several policies / shields side by side,
CSV, plots, and bad input failing before any episode runs."""

from __future__ import annotations

import csv
import json

import numpy as np
import pytest

from agents.nominal import Proportional, StraightLine
from agents.policy import ScriptedPolicy
from convex_nav.env import parallel_env
from shields import NCBFShield
from train import evaluate
from train.config import EnvSpec
from train.evaluate import KEYS

REQUIRED = {"scenario", "policy", "shield", "episodes", "collision_events", "episodes_with_collision", "safe_rate",
            "finish_rate", "success_rate", "mean_return", "mean_length", "intervention_rate", "mean_correction",
            "min_h", "fallbacks", "shield_step_ms_p50", "shield_step_ms_p99"}


def _direct(env, controller, seeds):
    """Episodes counted by hand from the env's own infos."""
    out = []
    for s in seeds:
        env.reset(seed=s)
        raw = env.unwrapped
        ret = np.zeros(len(raw.possible_agents))
        steps = interventions = 0
        corr = 0.0
        while env.agents:
            U = controller(raw.world)
            acts = {a: raw.input_to_action(a, U[i, : raw.world.dynamics[i].input_dim]) for i, a in enumerate(raw.agents)}
            _, rew, term, _, infos = env.step(acts)
            steps += 1
            ret += [rew[a] for a in raw.possible_agents]
            last = 0
            if "shield" in infos["agent_0"]:
                last = sum(infos[a]["shield"]["intervened"] for a in infos)
                interventions += last
                corr += sum(infos[a]["shield"]["correction"] for a in infos)
        collisions = sum(infos[a]["collisions"] for a in infos)
        finished = all(term.values()) and all(infos[a]["at_goal"] for a in infos)
        out.append({"collisions": collisions, "finished": finished, "ret": ret.mean(), "steps": steps,
                    "interventions": interventions, "corr": corr, "last_interventions": last})
    return out


def test_json_matches_a_direct_count_without_shield(tmp_path):
    path = tmp_path / "e.json"
    code = evaluate.main(["--scenario", "circle_swap", "--env-options", "n_agents=3", "max_cycles=120",
                          "--policy", "proportional", "--shield", "none", "--episodes", "3", "--seed", "7",
                          "--json", str(path), "--no-progress-bar"])
    assert code == 0
    res = json.loads(path.read_text())
    assert REQUIRED <= set(res) and set(KEYS) <= set(res)
    d = _direct(parallel_env("circle_swap", n_agents=3, max_cycles=120), Proportional(), [7, 8, 9])
    assert res["agent_collision_events"] == sum(e["collisions"] for e in d) > 0
    assert 2 * res["collision_events"] == res["agent_collision_events"]  # agent-agent events count for both
    assert res["episodes_with_collision"] == sum(e["collisions"] > 0 for e in d) == 3
    assert res["safe_rate"] == 0 and res["success_rate"] == 0
    assert res["finish_rate"] == pytest.approx(np.mean([e["finished"] for e in d])) == 1.0
    assert res["mean_return"] == pytest.approx(np.mean([e["ret"] for e in d]), rel=1e-12)
    assert res["mean_length"] == pytest.approx(np.mean([e["steps"] for e in d]))
    assert res["min_h"] == 0.0 and res["fallbacks"] == 0 and res["intervention_rate"] == 0
    assert res["shield_step_ms_p50"] is None and res["shield_step_ms_p99"] is None
    assert (res["scenario"], res["policy"], res["shield"], res["episodes"]) == ("circle_swap", "proportional", "none", 3)
    rows = list(csv.DictReader(path.with_suffix(".csv").read_text().splitlines()))
    assert len(rows) == 1 and rows[0]["collision_events"] == str(res["collision_events"])


def test_json_matches_a_direct_count_with_the_shield():
    opts = {"n_agents": 3, "max_cycles": 60}
    res, recs = evaluate.evaluate(EnvSpec("circle_swap", opts, "ncbf"), ScriptedPolicy(StraightLine()),
                                  episodes=2, seed=3, policy_name="straight")
    d = _direct(NCBFShield(parallel_env("circle_swap", **opts)), StraightLine(), [3, 4])
    agent_steps = sum(e["steps"] for e in d) * 3
    assert res["intervention_rate"] == pytest.approx(sum(e["interventions"] for e in d) / agent_steps)
    assert res["mean_correction"] == pytest.approx(sum(e["corr"] for e in d) / agent_steps)
    assert res["intervention_rate"] > 0.5  # driving straight through each other: the shield is busy
    # the episodes end (truncated) in the jam: the final step's interventions are counted too
    assert all(e["last_interventions"] > 0 for e in d)
    assert res["collision_events"] == 0 and res["safe_rate"] == 1.0 and res["fallbacks"] == 0
    assert 0 < res["min_h"] < 1.0 and res["shield_step_ms_p50"] > 0 and res["shield_step_ms_p99"] >= res["shield_step_ms_p50"]
    assert [r.seed for r in recs] == [3, 4]


def test_obstacle_events_count_once(tmp_path):
    res, _ = evaluate.evaluate(EnvSpec("narrow_gap", {"max_cycles": 80}, "none"),
                               ScriptedPolicy(StraightLine()), episodes=1, seed=0,
                               policy_name="straight")
    d = _direct(parallel_env("narrow_gap", max_cycles=80), StraightLine(), [0])
    assert res["agent_collision_events"] == d[0]["collisions"] > 0
    # every pair event adds 2 (agent-agent) or 1 (agent-wall) to the agents' counts
    assert res["collision_events"] <= res["agent_collision_events"] <= 2 * res["collision_events"]


def test_side_by_side_and_plots(tmp_path, capsys):
    path = tmp_path / "all.json"
    code = evaluate.main(["--scenario", "circle_swap", "--env-options", "n_agents=3", "max_cycles=40",
                          "--policy", "nominal", "random", "--shield", "none", "ncbf", "--episodes", "1",
                          "--json", str(path), "--plots", str(tmp_path / "plots"), "--no-progress-bar"])
    assert code == 0
    res = json.loads(path.read_text())
    assert [(r["policy"], r["shield"]) for r in res] == [("nominal", "none"), ("random", "none"),
                                                         ("nominal", "ncbf"), ("random", "ncbf")]
    out = capsys.readouterr().out
    header = next(line for line in out.splitlines() if "nominal/none" in line)
    for col in ("nominal/none", "random/none", "nominal/ncbf", "random/ncbf"):
        assert col in header
    assert len(list(csv.DictReader(path.with_suffix(".csv").read_text().splitlines()))) == 4
    names = {p.name for p in (tmp_path / "plots").iterdir()}
    assert {"min_h.png", "pairwise_h_nominal_ncbf.png", "snapshots_random_none.png"} <= names


@pytest.mark.parametrize("argv, message", [
    (["--scenario", "nope"], "unknown scenario 'nope'"),
    (["--scenario", "circle_swap", "--shield", "bogus"], "unknown shield 'bogus'"),
    (["--scenario", "circle_swap", "--policy", "greedy"], "unknown policy 'greedy'"),
    (["--scenario", "circle_swap", "--env-options", "n_agentz=3"], "n_agentz"),
    (["--scenario", "circle_swap", "--policy", "ppo:/nonexistent/run"], "no saved policy"),
])
def test_bad_input_fails_before_any_episode(tmp_path, capsys, argv, message):
    path = tmp_path / "e.json"
    assert evaluate.main([*argv, "--episodes", "1", "--json", str(path), "--no-progress-bar"]) == 2
    assert message in capsys.readouterr().err
    assert not path.exists()


def test_mismatched_model_fails_before_any_episode(tmp_path, capsys):
    sb3 = pytest.importorskip("stable_baselines3")
    from train.vec_env import SharedPolicyVecEnv

    model = sb3.PPO("MlpPolicy", SharedPolicyVecEnv([lambda: parallel_env("circle_swap", n_agents=2)]), n_steps=8,
                    batch_size=8, device="cpu")
    model.save(tmp_path / "m.zip")
    code = evaluate.main(["--scenario", "narrow_gap", "--env-options", "n_agents=1", "--policy",
                          f"ppo:{tmp_path / 'm.zip'}", "--trust", "--episodes", "1",
                          "--no-progress-bar"])
    assert code == 2 and "does not match" in capsys.readouterr().err


def test_reproduce_paper_writes_figures_and_table(tmp_path):
    from train.reproduce_paper import PAPER_MS
    from train import reproduce_paper

    assert reproduce_paper.main(["--out", str(tmp_path), "--steps", "30", "--every", "10"]) == 0
    names = {p.name for p in tmp_path.iterdir()}
    assert names == {"fig1a_snapshots.png", "fig1b_snapshots.png", "fig5_pairwise_h.png",
                     "fig5_pairwise_h_polytope.png", "table2.md", "table2.json"}
    table = json.loads((tmp_path / "table2.json").read_text())
    assert table["paper_ms"] == PAPER_MS
    for name in ("paper_polytope", "paper_convex"):
        r = table[name]
        assert r["collision_events"] == 0 and r["fallbacks"] == 0 and r["min_h"] > 0
        assert 0 < r["distance_ms"] <= r["total_ms"] <= r["total_p99_ms"]
    md = (tmp_path / "table2.md").read_text()
    assert "| paper (Table II) | 4.80 | 1.00 | 88.5 |" in md
