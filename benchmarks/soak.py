"""Memory over resets: resident memory of long runs of short episodes, both envs, with and without the shield.

    python -m benchmarks.soak --json                      # the full soak (20,000 episodes / 40,000 batched steps)
    python -m benchmarks.soak --episodes 1000 --steps 2000 --json   # the reduced run

Four runs, each in this process one after another (random actions, uniform in ``[-1, 1]``):

* ``parallel`` -- ``NCBFShield(parallel_env(scenario, ...))`` and the raw ``parallel_env``: ``--episodes``
  episodes of ``--episode-steps`` steps, a new seed per reset;
* ``vector`` -- ``vector_env(scenario, 16, shield="ncbf")`` and ``shield=None``: ``--steps`` batched steps
  of 16 worlds with ``max_cycles=--episode-steps`` (every world resets itself at its time limit).

The default scenario is ``random`` (6 robots, 6 obstacles): its layout -- shapes at fixed slots, but
obstacles and starts -- changes at every reset, so whatever a reset builds (filters, pair batches, solver
workspaces) is built again and again. Resident memory (``/proc/self/statm``) is sampled after a garbage
collection at 10 evenly spaced points; reported per run: the samples, ``warm_mb`` (at the first quarter),
``end_mb`` and ``growth_after_warmup_mb`` (end minus warm-up) with the growth per 10,000 resets. Memory
flat after warm-up means a growth of the order of the allocator's noise (well under 1 MB). The
ParallelEnv runs also report ``traced_growth_kb_per_1000_resets``: what ``tracemalloc`` sees still alive
after 1,000 more episodes (past 300 of warm-up and 1,000 traced), which -- unlike resident memory -- a process's earlier
frees cannot hide (:func:`traced_growth_kb`; the test suite bounds it).
"""

from __future__ import annotations

import argparse
import gc
import json
import sys
import time
from typing import Any

import numpy as np

__all__ = ["rss_mb", "soak_parallel", "soak_vector", "traced_growth_kb", "main"]


def rss_mb() -> float:
    """Resident memory of this process (MB), after a garbage collection."""
    gc.collect()
    with open("/proc/self/statm") as f:
        return int(f.read().split()[1]) * 4096 / 2**20


def _summary(samples: list[tuple[int, float]], resets: int, seconds: float) -> dict[str, Any]:
    warm = samples[len(samples) // 4][1]
    end = samples[-1][1]
    per = (end - warm) / max(resets * 0.75, 1.0) * 1e4
    return {"samples": [[k, round(m, 2)] for k, m in samples], "warm_mb": round(warm, 2), "end_mb": round(end, 2),
            "growth_after_warmup_mb": round(end - warm, 2), "growth_per_10k_resets_mb": round(per, 3),
            "resets": resets, "seconds": round(seconds, 1)}


def _episodes(env: Any, rng: np.random.Generator, seeds: range) -> None:
    """One episode of random actions per seed (each runs to the env's time limit)."""
    for seed in seeds:
        env.reset(seed=seed)
        while env.agents:
            env.step({a: rng.uniform(-1.0, 1.0, env.action_space(a).shape).astype(np.float32) for a in env.agents})


def soak_parallel(scenario: str, options: dict[str, Any], shield: bool, episodes: int, episode_steps: int,
                  seed: int = 0) -> dict[str, Any]:
    """``episodes`` episodes of at most ``episode_steps`` random steps of the ParallelEnv (shielded or not)."""
    import convex_nav
    from shields import NCBFShield

    raw = convex_nav.parallel_env(scenario, max_cycles=episode_steps, **options)
    env = NCBFShield(raw) if shield else raw
    rng = np.random.default_rng(seed)
    marks = set(np.linspace(0, episodes - 1, 10).round().astype(int).tolist())
    samples: list[tuple[int, float]] = []
    t = time.perf_counter()
    for ep in range(episodes):
        _episodes(env, rng, range(seed + ep, seed + ep + 1))
        if ep in marks:
            samples.append((ep + 1, rss_mb()))
    return _summary(samples, episodes, time.perf_counter() - t)


def traced_growth_kb(scenario: str, options: dict[str, Any], shield: bool, warmup: int, episodes: int,
                     episode_steps: int, seed: int = 0) -> float:
    """Python-traced memory (``tracemalloc``: every object and numpy buffer still alive) that ``episodes``
    episodes of the ParallelEnv add, in kB, after ``warmup`` untraced episodes and ``episodes`` traced ones. Unlike resident memory it does not
    depend on what the process did before (freed memory the allocator keeps hides a leak from RSS)."""
    import tracemalloc

    import convex_nav
    from shields import NCBFShield

    raw = convex_nav.parallel_env(scenario, max_cycles=episode_steps, **options)
    env = NCBFShield(raw) if shield else raw
    rng = np.random.default_rng(seed)

    def run(a: int, b: int) -> None:
        _episodes(env, rng, range(seed + a, seed + b))

    run(0, warmup)
    was_tracing = tracemalloc.is_tracing()
    if not was_tracing:
        tracemalloc.start()
    try:
        # one window traced first: the episode state alive at its end (filter, batches, arrays) replaces
        # untraced objects and would count as growth; the growth is that of the second window
        run(warmup, warmup + episodes)
        gc.collect()
        before = tracemalloc.get_traced_memory()[0]
        run(warmup + episodes, warmup + 2 * episodes)
        gc.collect()
        return (tracemalloc.get_traced_memory()[0] - before) / 1024.0
    finally:
        if not was_tracing:
            tracemalloc.stop()


def soak_vector(scenario: str, options: dict[str, Any], shield: bool, steps: int, episode_steps: int,
                num_envs: int = 16, seed: int = 0) -> dict[str, Any]:
    """``steps`` random batched steps of ``num_envs`` worlds (each resets at its time limit)."""
    import convex_nav

    env = convex_nav.vector_env(scenario, num_envs, shield="ncbf" if shield else None, max_cycles=episode_steps,
                                **options)
    env.reset(seed=seed)
    rng = np.random.default_rng(seed)
    shape = (num_envs, env.num_agents, env.single_action_space.shape[-1])
    marks = set(np.linspace(0, steps - 1, 10).round().astype(int).tolist())
    samples: list[tuple[int, float]] = []
    resets = 0
    t = time.perf_counter()
    for k in range(steps):
        _, _, terminated, truncated, _ = env.step(rng.uniform(-1.0, 1.0, shape))
        resets += int(np.count_nonzero(terminated | truncated))
        if k in marks:
            samples.append((k + 1, rss_mb()))
    return _summary(samples, resets, time.perf_counter() - t)


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="python -m benchmarks.soak", description=__doc__.split("\n\n")[0])
    ap.add_argument("--scenario", default="random")
    ap.add_argument("--episodes", type=int, default=20000, help="ParallelEnv episodes per run")
    ap.add_argument("--steps", type=int, default=40000, help="vector env batched steps per run")
    ap.add_argument("--episode-steps", type=int, default=10, help="max_cycles of every episode")
    ap.add_argument("--json", action="store_true")
    args = ap.parse_args(argv)
    for name in ("episodes", "steps", "episode_steps"):
        if getattr(args, name) < 4:
            print(f"error: --{name.replace('_', '-')}: must be an integer >= 4", file=sys.stderr)
            return 2
    from convex_nav.scenarios import SCENARIOS

    if args.scenario not in SCENARIOS:
        print(f"error: --scenario: unknown {args.scenario!r}; valid: {sorted(SCENARIOS)}", file=sys.stderr)
        return 2
    options = {"n_agents": 6, "n_obstacles": 6} if args.scenario == "random" else {}
    out: dict[str, Any] = {"scenario": args.scenario, "options": options, "episode_steps": args.episode_steps}
    for shield in (True, False):
        tag = "ncbf" if shield else "none"
        out[f"parallel_{tag}"] = soak_parallel(args.scenario, options, shield, args.episodes, args.episode_steps)
        out[f"parallel_{tag}"]["traced_growth_kb_per_1000_resets"] = round(
            traced_growth_kb(args.scenario, options, shield, 300, 1000, args.episode_steps), 1)
        out[f"vector_{tag}"] = soak_vector(args.scenario, options, shield, args.steps, args.episode_steps)
        if not args.json:
            for kind in ("parallel", "vector"):
                r = out[f"{kind}_{tag}"]
                print(f"{kind:8s} {tag:4s}: {r['resets']:6d} resets, warm {r['warm_mb']:.1f} MB, end {r['end_mb']:.1f} MB, "
                      f"growth after warm-up {r['growth_after_warmup_mb']:+.2f} MB ({r['seconds']:.0f} s)", flush=True)
    if args.json:
        print(json.dumps(out, indent=1))
    return 0


if __name__ == "__main__":
    sys.exit(main())
