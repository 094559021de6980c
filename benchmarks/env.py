"""Environment speed: ParallelEnv steps per second with random actions and no shield.

    python -m benchmarks.env            # a table
    python -m benchmarks.env --json     # one JSON object

Measured side by side in one run (round-robin over the environments, so background load hits all of
them alike): ``paper_convex`` (5 robots), ``circle_swap`` with n = 10 and 30, the other scenarios at
their defaults, and PettingZoo MPE's ``simple_spread`` (package ``mpe2``: ``simple_spread_v4``, or ``_v3`` before mpe2 1.2;
continuous actions) with
N = 3, 10 and 30. One step is one ``env.step(actions)`` call of the whole team, everything included
(validation, dynamics, all pair distances, observations, rewards, infos, dict building). Actions are
sampled beforehand from each env's seeded action spaces; episodes are made long (``max_cycles``
10^6) so that resets are not timed. Each measurement runs for ``--budget`` seconds (at least 20
steps); the median over ``--repeats`` measurements is reported, with the spread (min, max).
``jit_warmup_s`` is the first reset + step in this process (numba compile or cache load).
"""

from __future__ import annotations

import argparse
import json
import time
from collections.abc import Callable
from typing import Any

import numpy as np

from convex_nav.env import ConvexNavEnv

TARGET_5_AGENTS = 5000.0  # steps/s
N_ACTION_SETS = 64
LONG = 10**6


def _ours(name: str, **kw: Any) -> Callable[[], Any]:
    return lambda: ConvexNavEnv(name, max_cycles=LONG, **kw)


def _simple_spread(n: int) -> Callable[[], Any]:
    def make() -> Any:
        return simple_spread_module().parallel_env(N=n, max_cycles=LONG, continuous_actions=True)

    return make


def simple_spread_module() -> Any:
    """mpe2's simple_spread module: ``simple_spread_v4`` since mpe2 1.2, ``simple_spread_v3`` before (mpe2 1.2
    renamed it). Raises ImportError naming both when neither exists."""
    import importlib

    for name in ("simple_spread_v4", "simple_spread_v3"):
        try:
            return importlib.import_module(f"mpe2.{name}")
        except ImportError:
            continue
    raise ImportError("mpe2 has neither simple_spread_v4 nor simple_spread_v3 (pip install 'mpe2>=1.0')")


def _prepare(make: Callable[[], Any], seed: int) -> tuple[Any, list[dict[str, Any]]]:
    env = make()
    env.reset(seed=seed)
    for k, a in enumerate(env.agents):
        env.action_space(a).seed(seed + k)
    actions = [{a: env.action_space(a).sample() for a in env.agents} for _ in range(N_ACTION_SETS)]
    env.step(actions[0])  # warm (jit, caches)
    return env, actions


def _measure(env: Any, actions: list[dict[str, Any]], budget: float) -> float:
    steps = 0
    t0 = time.perf_counter()
    while True:
        env.step(actions[steps % N_ACTION_SETS])
        steps += 1
        if not env.agents:
            env.reset()
        elapsed = time.perf_counter() - t0
        if elapsed >= budget and steps >= 20:
            return steps / elapsed


def run(repeats: int = 5, budget: float = 0.5, mpe: bool = True) -> dict[str, Any]:
    t0 = time.perf_counter()
    warm_env = ConvexNavEnv("paper_convex")
    warm_env.reset(seed=0)
    warm_env.step({a: np.zeros(warm_env.action_dim) for a in warm_env.agents})
    jit_warmup = time.perf_counter() - t0

    cases: dict[str, Callable[[], Any]] = {
        "paper_convex": _ours("paper_convex"),
        "paper_polytope": _ours("paper_polytope"),
        "narrow_gap": _ours("narrow_gap"),
        "random_6": _ours("random"),
        "circle_swap_10": _ours("circle_swap", n_agents=10),
        "circle_swap_30": _ours("circle_swap", n_agents=30),
    }
    if mpe:
        for n in (3, 10, 30):
            cases[f"simple_spread_{n}"] = _simple_spread(n)
    prepared = {k: _prepare(make, seed=0) for k, make in cases.items()}
    rates: dict[str, list[float]] = {k: [] for k in cases}
    for _ in range(repeats):
        for k, (env, acts) in prepared.items():
            rates[k].append(_measure(env, acts, budget))
    out: dict[str, Any] = {}
    for k, r in rates.items():
        out[f"{k}_steps_per_s"] = float(np.median(r))
        out[f"{k}_us_per_step"] = 1e6 / float(np.median(r))
        out[f"{k}_steps_per_s_min_max"] = [float(np.min(r)), float(np.max(r))]
    out["paper_convex_meets_5000"] = out["paper_convex_steps_per_s"] >= TARGET_5_AGENTS
    if mpe:
        out["faster_than_simple_spread"] = {
            "3": out["paper_convex_steps_per_s"] > out["simple_spread_3_steps_per_s"],
            "10": out["circle_swap_10_steps_per_s"] > out["simple_spread_10_steps_per_s"],
            "30": out["circle_swap_30_steps_per_s"] > out["simple_spread_30_steps_per_s"],
        }
    out["jit_warmup_s"] = jit_warmup
    out["repeats"] = repeats
    out["budget_s"] = budget
    return out


def main(argv: list[str] | None = None) -> dict[str, Any]:
    ap = argparse.ArgumentParser(description=(__doc__ or "").split("\n\n")[0])
    ap.add_argument("--json", action="store_true", help="print one JSON object instead of a table")
    ap.add_argument("--repeats", type=int, default=5, help="measurements per environment (median reported)")
    ap.add_argument("--budget", type=float, default=0.5, help="seconds per measurement")
    ap.add_argument("--no-mpe", action="store_true", help="skip simple_spread (mpe2 not installed)")
    args = ap.parse_args(argv)
    out = run(repeats=args.repeats, budget=args.budget, mpe=not args.no_mpe)
    if args.json:
        print(json.dumps(out, indent=1))
    else:
        print(f"{'environment':<20}{'steps/s':>12}{'us/step':>10}   (min .. max steps/s)")
        for key in out:
            if key.endswith("_steps_per_s"):
                name = key[: -len("_steps_per_s")]
                lo, hi = out[f"{name}_steps_per_s_min_max"]
                print(f"{name:<20}{out[key]:>12.0f}{out[f'{name}_us_per_step']:>10.1f}   ({lo:.0f} .. {hi:.0f})")
        print(f"jit warm-up {out['jit_warmup_s']:.2f} s")
    return out


if __name__ == "__main__":
    main()
