"""Tasks x methods with the field's success metrics: is the shield safe *and* useful?

    python -m benchmarks.tasks --json                      # the full table (100 episodes per cell)
    python -m benchmarks.tasks --episodes 2 --json         # the reduced run CI does
    python -m benchmarks.tasks --plot out/tasks.png        # success rates as a figure too

Every method runs the same seeded episodes of every task (episode ``e`` resets with seed ``seed + e``,
:func:`train.evaluate.evaluate`) and reports GCBF+'s rates (Zhang et al., "GCBF+", 2024): **safety rate**
(agents that never collide), **reach rate** (agents at their goal at the end), **agent success rate**
(both), beside the episode-level ``success_rate`` (every agent at its goal at once, no collision: the
environment terminates), ``time_to_goal_s`` and the shield's ``intervention_rate`` -- see
:mod:`train.evaluate` for the definitions. Collisions are the environment's exact count.

Tasks (:data:`TASKS`): the paper's two swaps with start jitter 0.45 rad, circle swaps of 8 and 16 robots,
random worlds of 6 robots among 4 obstacles (``max_cycles`` 300) and 12 among 8 (the environment's default
500 steps, and 300), and the doorway with one and two robots, enclosed and open.

Methods (:data:`METHODS`): the scripted nominal controllers -- ``nominal`` (:class:`agents.navigation.Navigator`,
paths around the obstacles) and ``proportional`` (the paper's, straight at the goal) -- with no shield, the
NCBF shield with and without deadlock resolution (:mod:`shields.deadlock`), and the bounding-disc
baseline; learned policies when their files are given (``--policy NAME=ppo:RUN``, evaluated under the shield
they name, e.g. ``--policy ppo_ncbf=ppo:runs/ppo@ncbf``); ``@none`` evaluates without a shield).

``--scale RUN`` adds scale generalisation: the policy of ``RUN`` (trained at some n) on the ``random``
task family at n = 8, 16, 32, 64 (obstacles n / 2, the arena growing with sqrt(n + obstacles)) under the
NCBF shield, beside the nominal controller on the same episodes.
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from typing import Any

from train.config import EnvSpec, write_json
from train.evaluate import evaluate

__all__ = ["METHODS", "SCALE_SIZES", "TASKS", "main", "run_cell"]

TASKS: dict[str, tuple[str, dict[str, Any]]] = {
    "paper_convex": ("paper_convex", {"start_jitter": 0.45}),
    "paper_polytope": ("paper_polytope", {"start_jitter": 0.45}),
    "circle_swap_8": ("circle_swap", {"n_agents": 8}),
    "circle_swap_16": ("circle_swap", {"n_agents": 16}),
    "random_6_4": ("random", {"n_agents": 6, "n_obstacles": 4, "max_cycles": 300}),
    "random_12_8": ("random", {"n_agents": 12, "n_obstacles": 8}),
    "random_12_8_300": ("random", {"n_agents": 12, "n_obstacles": 8, "max_cycles": 300}),
    "narrow_gap_1": ("narrow_gap", {"n_agents": 1}),
    "narrow_gap_2": ("narrow_gap", {"n_agents": 2}),
    "narrow_gap_1_open": ("narrow_gap", {"n_agents": 1, "enclosed": False}),
    "narrow_gap_2_open": ("narrow_gap", {"n_agents": 2, "enclosed": False}),
}
"""Task name -> (scenario, options)."""

METHODS: dict[str, tuple[str, str, dict[str, Any]]] = {
    "nominal/none": ("nominal", "none", {}),
    "nominal/ncbf": ("nominal", "ncbf", {"deadlock": False}),
    "nominal/ncbf+deadlock": ("nominal", "ncbf", {}),
    "nominal/circle+deadlock": ("nominal", "circle", {}),
    "proportional/ncbf": ("proportional", "ncbf", {"deadlock": False}),
    "proportional/ncbf+deadlock": ("proportional", "ncbf", {}),
}
"""Method name -> (policy, shield, shield options) for :func:`train.evaluate.make_policy` and the shields."""

SCALE_SIZES = (8, 16, 32, 64)
METRICS = ("success_rate", "safety_rate", "reach_rate", "agent_success_rate", "collision_events", "time_to_goal_s",
           "intervention_rate", "mean_length", "fallbacks")


def run_cell(task: str, scenario: str, options: dict[str, Any], method: str, policy: str, shield: str,
             shield_options: dict[str, Any], episodes: int, seed: int, trust: bool = False) -> dict[str, Any]:
    """One (task, method) cell: ``episodes`` seeded episodes, the metrics of :data:`METRICS` and the wall time."""
    from train.evaluate import make_policy

    spec = EnvSpec(scenario, options, shield, shield_options)
    t0 = time.perf_counter()
    res, _ = evaluate(spec, make_policy(policy, spec.make(), seed=seed, trust=trust), episodes, seed,
                      policy_name=policy)
    out = {"task": task, "method": method, "scenario": scenario, "options": options, "policy": policy,
           "shield": shield, "shield_options": shield_options, "episodes": episodes}
    out.update({k: res[k] for k in METRICS})
    out["seconds"] = time.perf_counter() - t0
    return out


def _learned(spec: str) -> tuple[str, tuple[str, str, dict[str, Any]]]:
    """``NAME=ppo:PATH@SHIELD`` (``@SHIELD`` optional, default ncbf) -> (name, (policy, shield, {}))."""
    if "=" not in spec:
        raise ValueError(f"policy: expected NAME=ppo:PATH[@SHIELD], got {spec!r}")
    name, rest = spec.split("=", 1)
    policy, _, shield = rest.rpartition("@") if "@" in rest else (rest, "", "ncbf")
    if shield not in ("none", "ncbf", "circle"):
        raise ValueError(f"policy: shield {shield!r} in {spec!r}; valid: none, ncbf, circle")
    return name, (policy, shield, {})


def _format(rows: list[dict[str, Any]]) -> str:
    methods = list(dict.fromkeys(r["method"] for r in rows))
    tasks = list(dict.fromkeys(r["task"] for r in rows))
    cell = {(r["task"], r["method"]): r for r in rows}
    text = {k: f"{r['success_rate']:.2f}/{r['safety_rate']:.2f}/{r['collision_events']}" for k, r in cell.items()}
    w0 = max(len(t) for t in tasks) + 2
    ws = [2 + max([len(m)] + [len(text[(t, m)]) for t in tasks if (t, m) in text]) for m in methods]
    lines = ["success rate (episodes) / safety rate (agents) / collisions",
             "".ljust(w0) + "".join(m.rjust(w) for m, w in zip(methods, ws))]
    for t in tasks:
        lines.append(t.ljust(w0) + "".join(text.get((t, m), "-").rjust(w) for m, w in zip(methods, ws)))
    return "\n".join(lines)


def _plot(rows: list[dict[str, Any]], path: str) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    import numpy as np

    methods = list(dict.fromkeys(r["method"] for r in rows))
    tasks = list(dict.fromkeys(r["task"] for r in rows))
    cell = {(r["task"], r["method"]): r for r in rows}
    fig, ax = plt.subplots(figsize=(max(8, 1.1 * len(tasks)), 4.5))
    width = 0.8 / len(methods)
    for k, m in enumerate(methods):
        vals = [cell[(t, m)]["success_rate"] if (t, m) in cell else np.nan for t in tasks]
        ax.bar(np.arange(len(tasks)) + k * width, vals, width, label=m)
    ax.set_xticks(np.arange(len(tasks)) + 0.4 - width / 2, tasks, rotation=30, ha="right")
    ax.set_ylabel("success rate (all agents at goal, no collision)")
    ax.set_ylim(0, 1.05)
    ax.legend(fontsize=7, ncol=2)
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--episodes", type=int, default=100)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--tasks", nargs="*", default=list(TASKS), help=f"subset of {list(TASKS)}")
    ap.add_argument("--methods", nargs="*", default=list(METHODS), help=f"subset of {list(METHODS)}")
    ap.add_argument("--policy", nargs="*", default=[], help="learned methods NAME=ppo:PATH[@SHIELD]")
    ap.add_argument("--scale", default=None, help="ppo:PATH of a policy to evaluate at n = 8 ... 64 (random)")
    ap.add_argument("--scale-sizes", type=int, nargs="*", default=list(SCALE_SIZES))
    ap.add_argument("--json", nargs="?", const="-", default=None, help="print JSON (or write it to a file)")
    ap.add_argument("--plot", default=None, help="write a bar chart of the success rates here")
    ap.add_argument("--trust", action="store_true", help="allow SB3 .zip policies (see train.evaluate)")
    ap.add_argument("--torch-threads", type=int, default=1,
                    help="torch threads for learned policies (1: a tiny MLP per step gains nothing from more)")
    a = ap.parse_args(argv)
    try:
        if a.episodes < 1:
            raise ValueError(f"episodes: must be >= 1, got {a.episodes}")
        bad = [t for t in a.tasks if t not in TASKS] + [m for m in a.methods if m not in METHODS]
        if bad:
            raise ValueError(f"unknown task(s) / method(s) {bad}; tasks: {list(TASKS)}; methods: {list(METHODS)}")
        if not (a.tasks and (a.methods or a.policy)) and a.scale is None:
            raise ValueError("nothing to run: give --tasks with --methods or --policy, or --scale")
        if a.torch_threads < 1:
            raise ValueError(f"torch_threads: must be >= 1, got {a.torch_threads}")
        methods = {m: METHODS[m] for m in a.methods}
        methods.update(dict(_learned(p) for p in a.policy))
        if a.policy or a.scale is not None:
            import torch

            torch.set_num_threads(a.torch_threads)
        t0 = time.perf_counter()
        rows = []
        for task in a.tasks:
            scenario, options = TASKS[task]
            for m, (policy, shield, sopts) in methods.items():
                rows.append(run_cell(task, scenario, options, m, policy, shield, sopts, a.episodes, a.seed, a.trust))
                print(f"{task:18s} {m:28s} success {rows[-1]['success_rate']:.2f} safety {rows[-1]['safety_rate']:.3f} "
                      f"collisions {rows[-1]['collision_events']} ({rows[-1]['seconds']:.0f} s)", file=sys.stderr)
        scale = []
        if a.scale is not None:
            for n in a.scale_sizes:
                opts = {"n_agents": n, "n_obstacles": n // 2, "max_cycles": 300}
                for m, pol in (("learned/ncbf+deadlock", a.scale), ("nominal/ncbf+deadlock", "nominal")):
                    scale.append(run_cell(f"random_{n}_{n // 2}", "random", opts, m, pol, "ncbf", {}, a.episodes,
                                          a.seed, a.trust))
        doc = {"episodes": a.episodes, "seed": a.seed, "results": rows, "scale": scale,
               "seconds": time.perf_counter() - t0}
    except (ValueError, FileNotFoundError) as e:
        print(f"error: {e}", file=sys.stderr)
        return 2
    print(_format(rows + scale))
    if a.plot:
        _plot(rows + scale, a.plot)
        print(f"wrote {a.plot}")
    if a.json == "-":
        print(json.dumps(doc, indent=1))
    elif a.json:
        write_json(a.json, doc)
        print(f"wrote {a.json}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
