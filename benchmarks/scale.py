"""Cost of a step from 8 to 1024 agents: the raw ParallelEnv and the shielded one, two scenario families.

    python -m benchmarks.scale --json                           # n = 8, 16, ..., 1024
    python -m benchmarks.scale --sizes 8,64 --rounds 1 --json   # the reduced run CI does

Families (every robot driven at full speed straight at its goal, :class:`agents.nominal.StraightLine`):

* ``swap``: ``circle_swap`` with n robots (circle radius ``max(8, 0.45 n)`` m: neighbours on the ring are
  ~2.8 m apart, within each other's enforcement radius, so the whole ring is one coupled crowd from the
  first step);
* ``navigation``: ``random`` with n robots and ``n // 8`` polygon obstacles at constant density (the arena's
  half-width grows as ``2.5 sqrt(n + n_obstacles)``), mixed shapes, both dynamics -- GCBF+'s setting.

Each (family, n) has a raw env and an ``NCBFShield`` env (default options), reset with seed 0 and stepped
``--warmup`` steps. Then ``--rounds`` rounds, each timing ``--steps`` steps of every case in turn (interleaved:
background load hits all sizes alike); per case the median step time over all timed steps, and per round
the ratios. Reported per size: ``raw_step_ms``, ``shield_step_ms``, per agent (``*_us_per_agent``), the near
pairs of the last step (``near_pairs``: pairs within ``obs_range``, which get exact distances), the reset
time, and the shielded env's collisions (must be 0) beside the raw env's. Growth: ``*_growth`` is the cost at
the largest size over the cost at 64 (or the smallest size above it) -- linear cost is the size ratio.
Targets of the scale issue, reported with ``meets``: shielded swap at 1024 <= 20 ms, navigation <= 10 ms,
shielded cost at 1024 <= 20x the cost at 64, raw step at 1024 <= 2 ms. One core (numba kernels are
single-threaded; BLAS threads are set to 1 here).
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
FAMILIES = ("swap", "navigation")
TARGETS = {"swap_shield_ms_1024": 20.0, "navigation_shield_ms_1024": 10.0, "shield_growth_64_to_1024": 20.0,
           "raw_step_ms_1024": 2.0}
LONG = 10**6


def make(family: str, n: int, shielded: bool) -> Any:
    if family == "swap":
        env = convex_nav.parallel_env("circle_swap", n_agents=n, max_cycles=LONG)
    elif family == "navigation":
        env = convex_nav.parallel_env("random", n_agents=n, n_obstacles=n // 8, max_cycles=LONG)
    else:
        raise ValueError(f"family: one of {FAMILIES}, got {family!r}")
    return NCBFShield(env) if shielded else env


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
        near = self.raw._near  # the step's near list, up to its -1 (convex_nav.broad_phase)
        stop = np.flatnonzero(near < 0)
        return int(stop[0]) if stop.size else int(near.size)


def run(sizes: tuple[int, ...], rounds: int, steps: int, warmup: int, families: tuple[str, ...]) -> dict[str, Any]:
    cases = [Case(f, n, s, warmup) for f in families for n in sizes for s in (False, True)]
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
            raw, sh = by[(f, n, False)], by[(f, n, True)]
            raw_ms, sh_ms = 1e3 * float(np.median(raw.times)), 1e3 * float(np.median(sh.times))
            rows.append({
                "n": n, "raw_step_ms": raw_ms, "shield_step_ms": sh_ms,
                "raw_us_per_agent": 1e3 * raw_ms / n, "shield_us_per_agent": 1e3 * sh_ms / n,
                "raw_round_ms": round_ms[(f, n, False)], "shield_round_ms": round_ms[(f, n, True)],
                "near_pairs": raw.near_pairs(), "reset_s": raw.reset_s, "shield_reset_s": sh.reset_s,
                "raw_collisions": raw.collisions, "shield_collisions": sh.collisions,
            })
        out[f] = rows
        base = next((r for r in rows if r["n"] >= 64), rows[0])
        top = rows[-1]
        out[f + "_growth"] = {
            "from_n": base["n"], "to_n": top["n"], "size_ratio": top["n"] / base["n"],
            "raw_growth": top["raw_step_ms"] / base["raw_step_ms"],
            "shield_growth": top["shield_step_ms"] / base["shield_step_ms"],
        }
    meets: dict[str, Any] = {}
    if 1024 in sizes:
        for f in families:
            top = out[f][-1]
            if f + "_shield_ms_1024" in TARGETS:
                meets[f + "_shield_ms_1024"] = top["shield_step_ms"] <= TARGETS[f + "_shield_ms_1024"]
            meets[f + "_raw_step_ms_1024"] = top["raw_step_ms"] <= TARGETS["raw_step_ms_1024"]
            if out[f + "_growth"]["from_n"] == 64:
                meets[f + "_shield_growth_64_to_1024"] = (out[f + "_growth"]["shield_growth"]
                                                          <= TARGETS["shield_growth_64_to_1024"])
    out["targets"] = TARGETS
    out["meets"] = meets
    out["shielded_collisions"] = int(sum(r["shield_collisions"] for f in families for r in out[f]))
    return out


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("--sizes", default=",".join(map(str, SIZES)), help="comma-separated agent counts")
    p.add_argument("--rounds", type=int, default=3)
    p.add_argument("--steps", type=int, default=5, help="timed steps per case and round")
    p.add_argument("--warmup", type=int, default=3)
    p.add_argument("--families", default=",".join(FAMILIES))
    p.add_argument("--json", action="store_true")
    a = p.parse_args(argv)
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
            print(f"{f}: n, raw ms, shield ms, shield us/agent, near pairs, collisions raw/shield")
            for r in res[f]:
                print(f"  {r['n']:5d} {r['raw_step_ms']:9.3f} {r['shield_step_ms']:9.3f} {r['shield_us_per_agent']:8.1f} "
                      f"{r['near_pairs']:7d} {r['raw_collisions']:5d}/{r['shield_collisions']}")
            print(f"  growth {res[f + '_growth']}")
        print("meets", res["meets"])
    return 1 if res["shielded_collisions"] else 0


if __name__ == "__main__":
    sys.exit(main())
