"""benchmarks.tasks: its cells are train.evaluate's numbers on the same seeds, the JSON holds every metric,
bad arguments fail before any work."""

from __future__ import annotations

import json

import pytest

from train.evaluate import make_policy
from benchmarks import tasks
from train.config import EnvSpec
from train.evaluate import evaluate


def test_reduced_run_matches_train_evaluate(tmp_path):
    path = tmp_path / "t.json"
    code = tasks.main(["--episodes", "2", "--seed", "4", "--tasks", "narrow_gap_1", "circle_swap_8", "--methods",
                       "nominal/none", "nominal/ncbf+deadlock", "proportional/ncbf", "--json", str(path)])
    assert code == 0
    doc = json.loads(path.read_text())
    rows = {(r["task"], r["method"]): r for r in doc["results"]}
    assert len(rows) == 6 and doc["episodes"] == 2
    for r in rows.values():
        assert set(tasks.METRICS) <= set(r)
        assert 0.0 <= r["safety_rate"] <= 1.0 and 0.0 <= r["reach_rate"] <= 1.0
    # one cell recomputed directly
    scen, opts = tasks.TASKS["circle_swap_8"]
    spec = EnvSpec(scen, opts, "ncbf", {})
    want, _ = evaluate(spec, make_policy("nominal", spec.make()), 2, 4)
    got = rows[("circle_swap_8", "nominal/ncbf+deadlock")]
    for k in ("success_rate", "safety_rate", "reach_rate", "collision_events", "mean_length", "intervention_rate"):
        assert got[k] == want[k], k
    # the shielded methods never collide; the doorway is passed with deadlock resolution, jammed without
    assert all(r["collision_events"] == 0 for (t, m), r in rows.items() if m != "nominal/none")
    assert rows[("narrow_gap_1", "nominal/ncbf+deadlock")]["success_rate"] == 1.0
    assert rows[("narrow_gap_1", "proportional/ncbf")]["success_rate"] == 0.0


@pytest.mark.parametrize("argv, match", [(["--tasks", "nope"], "unknown task"), (["--methods", "x/y"], "unknown"),
                                         (["--episodes", "0"], "episodes"), (["--policy", "ppo:/x"], "NAME="),
                                         (["--tasks", "--methods"], "nothing to run"),
                                         (["--torch-threads", "0"], "torch_threads")])
def test_bad_arguments_fail_before_any_work(argv, match, capsys):
    assert tasks.main(argv) == 2
    assert match in capsys.readouterr().err
