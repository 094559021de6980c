"""Cost of a step from 8 to 1024 agents: the raw ParallelEnv and the shielded one, two scenario families.

    python -m benchmarks.scale --json                           # n = 8, 16, ..., 1024
    python -m benchmarks.scale --sizes 8,64 --rounds 1 --json   # the reduced run CI does
    python -m benchmarks.scale --safety --json                  # safety at scale (n = 256 and 1024)

Families (every robot driven at full speed straight at its goal, :class:`agents.nominal.StraightLine`):

* ``swap``: ``circle_swap`` with n robots (circle radius ``max(8, 0.45 n)`` m: neighbours on the ring are
  ~2.8 m apart, within each other's enforcement radius, so the whole ring is one coupled crowd from the
  first step);
* ``swap_crowd``: the same swap once the robots have converged on the centre and jam there (measured after
  ``crowd_warmup(n)`` steps: the time a robot at full speed takes from the circle to ``1.5 sqrt(n)`` m from the
  centre); shielded only (without the shield the robots pass through each other);
* ``navigation``: ``random`` with n robots and ``n // 8`` polygon obstacles at constant density (the arena's
  half-width grows as ``2.5 sqrt(n + n_obstacles)``), mixed shapes, both dynamics -- GCBF+'s setting.

Each (family, n) has a raw env and an ``NCBFShield`` env (default options: above 64 agents its rows are split
per agent, ``ShieldConfig.coupling``), reset with seed 0 and stepped ``--warmup`` steps (``swap_crowd``: its
own warm-up). Then ``--rounds`` rounds, each timing ``--steps`` steps of every case in turn (interleaved:
background load hits all sizes alike); per case the median step time over all timed steps, and per round
the ratios. Reported per size: ``raw_step_ms``, ``shield_step_ms``, per agent (``*_us_per_agent``), the near
pairs of the last step (``near_pairs``: pairs within ``obs_range``, which get exact distances), the reset
time, and the shielded env's collisions (must be 0) beside the raw env's. Growth: ``*_growth`` is the cost at
the largest size over the cost at 64 (or the smallest size above it) -- linear cost is the size ratio.
Targets of the scale issue, reported with ``meets``: shielded crowded swap at 1024 <= 20 ms, navigation <= 10 ms,
shielded cost at 1024 <= 20x the cost at 64, raw step at 1024 <= 2 ms. One core (numba kernels are
single-threaded; BLAS threads are set to 1 here).

``--safety`` (instead of the timing): seeded adversarial episodes at scale -- ``navigation`` with n = 256 and
1024 (``--safety-sizes``), margin 0 and the default 0.1, ``--episodes`` episodes of ``--safety-steps`` steps
each, every robot straight at its goal through the shield; per combination the environment's collision
count, the shield's relaxed / recovering / fallback steps (a fallback would hold robots: "frozen") and the
smallest certified lower bound of the signed distance over a held period, by the independent
:func:`convex_nav.period.world_period_bound` over the shield's enforced pairs every ``--certify-every`` steps
(default: every step; ``shield_bound_min`` is the shield's own period bound, every step)
(pairs outside the enforcement radius cannot touch within a period: ``NCBFFilter.min_safe_radius``); beside
it the same seeded episodes without the shield (their collisions show the check can fail).
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import time
from typing import Any

for _var in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ.setdefault(_var, "1")

import numpy as np  # noqa: E402

import convex_nav  # noqa: E402
from agents.nominal import StraightLine, nominal_inputs  # noqa: E402
from shields import NCBFShield  # noqa: E402

SIZES = (8, 16, 32, 64, 128, 256, 512, 1024)
FAMILIES = ("swap", "swap_crowd", "navigation")
SHIELDED_ONLY = ("swap_crowd",)
TARGETS = {"swap_crowd_shield_ms_1024": 20.0, "navigation_shield_ms_1024": 10.0, "shield_growth_64_to_1024": 20.0,
           "raw_step_ms_1024": 2.0}
LONG = 10**6


def make(family: str, n: int, shielded: bool) -> Any:
    if family in ("swap", "swap_crowd"):
        env = convex_nav.parallel_env("circle_swap", n_agents=n, max_cycles=LONG)
    elif family == "navigation":
        env = convex_nav.parallel_env("random", n_agents=n, n_obstacles=n // 8, max_cycles=LONG)
    else:
        raise ValueError(f"family: one of {FAMILIES}, got {family!r}")
    return NCBFShield(env) if shielded else env


def crowd_warmup(n: int) -> int:
    """Steps from the circle (radius ``max(8, 0.45 n)``) to ``1.5 sqrt(n)`` m from the centre at 2 m/s, dt 0.1."""
    return max(0, int(np.ceil((max(8.0, 0.45 * n) - 1.5 * np.sqrt(n)) / 0.2)))


class Case:
    """One env being stepped under the straight-line nominal."""

    def __init__(self, family: str, n: int, shielded: bool, warmup: int):
        self.family, self.n, self.shielded = family, n, shielded
        t = time.perf_counter()
        self.env = make(family, n, shielded)
        self.env.reset(seed=0)
        self.reset_s = time.perf_counter() - t
        self.raw = self.env.unwrapped
        self.controller = StraightLine()
        self.times: list[float] = []
        self.collisions = 0
        for _ in range(warmup):
            self.step()
        self.steps_before = warmup

    def actions(self) -> dict[str, Any]:
        A = self.raw.inputs_to_actions(nominal_inputs(self.raw.world, self.controller))
        return dict(zip(self.raw.possible_agents, A))

    def step(self) -> float:
        acts = self.actions()
        t = time.perf_counter()
        _, _, term, trunc, infos = self.env.step(acts)
        dt = time.perf_counter() - t
        self.collisions = int(sum(i["collisions"] for i in infos.values()))
        if not self.raw.agents:  # (episodes are long: only if every robot arrived)
            self.env.reset(seed=0)
        return dt

    def near_pairs(self) -> int:
        return int(self.raw.near_pairs.shape[0])


def run(sizes: tuple[int, ...], rounds: int, steps: int, warmup: int, families: tuple[str, ...]) -> dict[str, Any]:
    cases = [Case(f, n, s, crowd_warmup(n) if f in SHIELDED_ONLY else warmup) for f in families for n in sizes
             for s in (False, True) if s or f not in SHIELDED_ONLY]
    round_ms: dict[tuple[str, int, bool], list[float]] = {(c.family, c.n, c.shielded): [] for c in cases}
    for _ in range(rounds):
        for c in cases:
            ts = [c.step() for _ in range(steps)]
            c.times += ts
            round_ms[(c.family, c.n, c.shielded)].append(1e3 * float(np.median(ts)))
    out: dict[str, Any] = {"sizes": list(sizes), "rounds": rounds, "steps_per_round": steps, "warmup": warmup}
    by = {(c.family, c.n, c.shielded): c for c in cases}
    for f in families:
        rows = []
        for n in sizes:
            sh = by[(f, n, True)]
            raw = by.get((f, n, False))
            sh_ms = 1e3 * float(np.median(sh.times))
            row: dict[str, Any] = {"n": n, "shield_step_ms": sh_ms, "shield_us_per_agent": 1e3 * sh_ms / n,
                                   "shield_round_ms": round_ms[(f, n, True)], "shield_reset_s": sh.reset_s,
                                   "shield_collisions": sh.collisions, "shield_near_pairs": sh.near_pairs(),
                                   "split": bool(sh.env.filter.split), "at_goal": int(sh.raw.at_goal.sum()),
                                   "steps_before": sh.steps_before}
            if raw is not None:
                raw_ms = 1e3 * float(np.median(raw.times))
                row.update({"raw_step_ms": raw_ms, "raw_us_per_agent": 1e3 * raw_ms / n,
                            "raw_round_ms": round_ms[(f, n, False)], "near_pairs": raw.near_pairs(),
                            "reset_s": raw.reset_s, "raw_collisions": raw.collisions})
            rows.append(row)
        out[f] = rows
        base = next((r for r in rows if r["n"] >= 64), rows[0])
        top = rows[-1]
        out[f + "_growth"] = {"from_n": base["n"], "to_n": top["n"], "size_ratio": top["n"] / base["n"],
                              "shield_growth": top["shield_step_ms"] / base["shield_step_ms"]}
        if "raw_step_ms" in top:
            out[f + "_growth"]["raw_growth"] = top["raw_step_ms"] / base["raw_step_ms"]
    meets: dict[str, Any] = {}
    if 1024 in sizes:
        for f in families:
            top = out[f][-1]
            if f + "_shield_ms_1024" in TARGETS:
                meets[f + "_shield_ms_1024"] = top["shield_step_ms"] <= TARGETS[f + "_shield_ms_1024"]
            if "raw_step_ms" in top:
                meets[f + "_raw_step_ms_1024"] = top["raw_step_ms"] <= TARGETS["raw_step_ms_1024"]
            if out[f + "_growth"]["from_n"] == 64:
                meets[f + "_shield_growth_64_to_1024"] = (out[f + "_growth"]["shield_growth"]
                                                          <= TARGETS["shield_growth_64_to_1024"])
    out["targets"] = TARGETS
    out["meets"] = meets
    out["shielded_collisions"] = int(sum(r["shield_collisions"] for f in families for r in out[f]))
    return out


def safety(sizes: tuple[int, ...], margins: tuple[float, ...], episodes: int, steps: int,
           certify_every: int) -> dict[str, Any]:
    """The ``--safety`` section (module docstring)."""
    from convex_nav.period import world_period_bound

    rows = []
    for n in sizes:
        for margin in margins:
            row: dict[str, Any] = {"family": "navigation", "n": n, "margin": margin, "episodes": episodes,
                                   "steps": steps, "collisions": 0, "unshielded_collisions": 0, "relaxed_steps": 0,
                                   "recovering_steps": 0, "fallback_steps": 0, "certified_min": float("inf"),
                                   "certified_periods": 0, "shield_bound_min": float("inf"), "split": None}
            for e in range(episodes):
                env = NCBFShield(make("navigation", n, False), margin=margin)
                env.reset(seed=e)
                raw = env.unwrapped
                w = raw.world
                row["split"] = bool(env.filter.split)
                ctl = StraightLine()
                for k in range(steps):
                    before = raw.poses.copy()
                    A = raw.inputs_to_actions(nominal_inputs(raw.world, ctl))
                    _, _, _, _, infos = env.step(dict(zip(raw.possible_agents, A)))
                    rep = env.last_report
                    row["relaxed_steps"] += rep.status == "relaxed"
                    row["recovering_steps"] += rep.status == "recovering"
                    row["fallback_steps"] += bool(rep.fallback)
                    if rep.period_bound.shape[0]:
                        row["shield_bound_min"] = min(row["shield_bound_min"], float(rep.period_bound.min()))
                    if k % certify_every == certify_every - 1 and rep.pairs.shape[0]:
                        pb = world_period_bound(w.shapes, w.dynamics, before, raw.last_inputs, w.dt, w.obstacles,
                                                w.obstacle_poses, pairs=rep.pairs)
                        row["certified_min"] = min(row["certified_min"], float(pb.lower.min()))
                        row["certified_periods"] += 1
                    if not raw.agents:
                        break
                row["collisions"] += int(sum(i["collisions"] for i in infos.values()))
                bare = make("navigation", n, False)
                bare.reset(seed=e)
                for _ in range(steps):
                    A = bare.inputs_to_actions(nominal_inputs(bare.world, ctl))
                    _, _, _, _, infos = bare.step(dict(zip(bare.possible_agents, A)))
                    if not bare.agents:
                        break
                row["unshielded_collisions"] += int(sum(i["collisions"] for i in infos.values()))
            rows.append(row)
    total = sum(r["collisions"] for r in rows)
    return {"rows": rows, "collisions": total, "fallback_steps": sum(r["fallback_steps"] for r in rows),
            "certified_min": min(r["certified_min"] for r in rows),
            "unshielded_collisions": sum(r["unshielded_collisions"] for r in rows),
            "holds": total == 0 and all(r["certified_min"] >= 0.0 and r["fallback_steps"] == 0 for r in rows)}


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("--sizes", default=",".join(map(str, SIZES)), help="comma-separated agent counts")
    p.add_argument("--rounds", type=int, default=3)
    p.add_argument("--steps", type=int, default=5, help="timed steps per case and round")
    p.add_argument("--warmup", type=int, default=3)
    p.add_argument("--families", default=",".join(FAMILIES))
    p.add_argument("--json", action="store_true")
    p.add_argument("--safety", action="store_true", help="the safety section instead of the timing")
    p.add_argument("--safety-sizes", default="256,1024")
    p.add_argument("--episodes", type=int, default=2)
    p.add_argument("--safety-steps", type=int, default=200)
    p.add_argument("--certify-every", type=int, default=1)
    a = p.parse_args(argv)
    if a.safety:
        try:
            ssizes = tuple(int(s) for s in a.safety_sizes.split(","))
        except ValueError:
            p.error(f"--safety-sizes: comma-separated integers, got {a.safety_sizes!r}")
        for name in ("episodes", "safety_steps", "certify_every"):
            if getattr(a, name) < 1:
                p.error(f"--{name.replace('_', '-')}: must be >= 1")
        out = safety(ssizes, (0.0, 0.1), a.episodes, a.safety_steps, a.certify_every)
        print(json.dumps(out, indent=1) if a.json else out)
        return 0 if out["holds"] else 1
    try:
        sizes = tuple(int(s) for s in a.sizes.split(","))
    except ValueError:
        p.error(f"--sizes: comma-separated integers, got {a.sizes!r}")
    families = tuple(a.families.split(","))
    for f in families:
        if f not in FAMILIES:
            p.error(f"--families: each one of {', '.join(FAMILIES)}, got {f!r}")
    for name in ("rounds", "steps"):
        if getattr(a, name) < 1:
            p.error(f"--{name}: must be >= 1")
    if a.warmup < 0:
        p.error("--warmup: must be >= 0")
    res = run(sizes, a.rounds, a.steps, a.warmup, families)
    if a.json:
        print(json.dumps(res, indent=1))
    else:
        for f in families:
            print(f"{f}: n, raw ms, shield ms, shield us/agent, collisions raw/shield")
            for r in res[f]:
                print(f"  {r['n']:5d} {r.get('raw_step_ms', float('nan')):9.3f} {r['shield_step_ms']:9.3f} "
                      f"{r['shield_us_per_agent']:8.1f} {r.get('raw_collisions', '-')}/{r['shield_collisions']}")
            print(f"  growth {res[f + '_growth']}")
        print("meets", res["meets"])
    return 1 if res["shielded_collisions"] else 0


if __name__ == "__main__":
    sys.exit(main())
