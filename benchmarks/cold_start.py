"""Cold start: what a fresh install pays before its first shielded step, and what a warm process pays.

    python -m benchmarks.cold_start            # a table
    python -m benchmarks.cold_start --json     # one JSON object

Two fresh interpreters run the same script, one after the other, with ``NUMBA_CACHE_DIR`` pointing at
a new empty temporary directory:

* ``cold``: the cache is empty, so every compiled kernel is compiled (the number a new user, a fresh CI
  machine or a first ``make demo`` pays when the cache was not warmed at install);
* ``warm``: the second process finds the first one's cache (the number every later run pays).

Each reports ``import_s`` (``import convex_nav, shields``), ``reset_s`` (building
``shields.NCBFShield(convex_nav.parallel_env(scenario))`` and ``reset(seed=0)``), ``first_step_s`` (one
``step`` with actions sampled from the seeded action spaces) and ``total_s``, their sum, all wall time;
``import_cpu_s``, ``reset_cpu_s``, ``first_step_cpu_s`` and ``cpu_s`` are the same phases' CPU time (user +
system, ``getrusage`` of the child), which depends less on the machine's load than wall time. Whatever the
shield is, this measures it: the step goes through ``NCBFShield`` as a user calls it.

``--warm-only`` runs the script once with the current cache (``NUMBA_CACHE_DIR`` or numba's default,
next to the sources), filling it, and then also calls the distance entry points that are compiled on their
first call (``min_distance``, a validated ``DistanceBatch.compute``): ``make install`` does this, so that a
fresh install's first run loads instead of compiling.

``--profile`` also lists, for the cold process, each compiled function's compile time (numba's
``numba:compile`` events; ``self_s`` excludes the functions it compiled on the way, ``total_s``
includes them) and its number of compiled specialisations, the largest first.
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import tempfile
from typing import Any

_CHILD = r"""
import json, resource, sys, time


def cpu():
    r = resource.getrusage(resource.RUSAGE_SELF)
    return r.ru_utime + r.ru_stime


profile = sys.argv[2] == "1"
rec = {}
if profile:
    import numba.core.event as ev

    stack = []

    class _Timer(ev.Listener):
        def on_start(self, event):
            stack.append([time.perf_counter(), 0.0])

        def on_end(self, event):
            t0, inner = stack.pop()
            dt = time.perf_counter() - t0
            if stack:
                stack[-1][1] += dt
            d = event.data["dispatcher"]
            key = f"{d.py_func.__module__}.{d.py_func.__qualname__}"
            r = rec.setdefault(key, {"self_s": 0.0, "total_s": 0.0, "compiles": 0})
            r["self_s"] += dt - inner
            r["total_s"] += dt
            r["compiles"] += 1

    ev.register("numba:compile", _Timer())
c0 = cpu()
t0 = time.perf_counter()
import numpy as np
import convex_nav
import shields
t1 = time.perf_counter()
c1 = cpu()
env = shields.NCBFShield(convex_nav.parallel_env(sys.argv[1]))
env.reset(seed=0)
for k, a in enumerate(env.agents):
    env.action_space(a).seed(k)
actions = {a: env.action_space(a).sample() for a in env.agents}
t2 = time.perf_counter()
c2 = cpu()
env.step(actions)
t3 = time.perf_counter()
c3 = cpu()
if sys.argv[3] == "1":  # --warm-only: also the entry points compiled on first use (not timed)
    from convex_nav.distance import DistanceBatch, min_distance
    from convex_nav.geometry import Ellipse

    shape = Ellipse(1.0, 0.5)
    min_distance(shape, np.zeros(3), shape, np.array([3.0, 0.0, 0.0]))
    DistanceBatch([shape, shape]).compute(np.array([[0.0, 0.0, 0.0], [3.0, 0.0, 0.0]]), np.array([[0, 1]]))
print(json.dumps({"import_s": t1 - t0, "reset_s": t2 - t1, "first_step_s": t3 - t2, "total_s": t3 - t0,
                  "import_cpu_s": c1 - c0, "reset_cpu_s": c2 - c1, "first_step_cpu_s": c3 - c2, "cpu_s": c3 - c0,
                  "compiled": rec}))
"""


def _run(cache_dir: str | None, scenario: str, profile: bool, timeout: float,
         warm_all: bool = False) -> dict[str, Any]:
    env = dict(os.environ)
    if cache_dir is not None:
        env["NUMBA_CACHE_DIR"] = cache_dir
    root = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
    env["PYTHONPATH"] = root + os.pathsep + env.get("PYTHONPATH", "")
    argv = [sys.executable, "-c", _CHILD, scenario, "1" if profile else "0", "1" if warm_all else "0"]
    res = subprocess.run(argv, capture_output=True, text=True, timeout=timeout, env=env, cwd=root)
    if res.returncode != 0:
        raise RuntimeError(f"cold-start subprocess failed:\n{res.stderr}")
    return json.loads(res.stdout.strip().splitlines()[-1])


def run(scenario: str = "paper_convex", profile: bool = False, timeout: float = 1800.0) -> dict[str, Any]:
    with tempfile.TemporaryDirectory(prefix="convex_nav_numba_") as cache:
        cold = _run(cache, scenario, profile, timeout)
        warm = _run(cache, scenario, False, timeout)
    compiled = cold.pop("compiled")
    warm.pop("compiled")
    out: dict[str, Any] = {"scenario": scenario, "cold": cold, "warm": warm,
                           "cold_total_s": cold["total_s"], "warm_total_s": warm["total_s"],
                           "cold_cpu_s": cold["cpu_s"], "warm_cpu_s": warm["cpu_s"]}
    if profile:
        out["compile_profile"] = dict(sorted(compiled.items(), key=lambda kv: -kv[1]["self_s"]))
    return out


def main(argv: list[str] | None = None) -> dict[str, Any]:
    ap = argparse.ArgumentParser(description=(__doc__ or "").split("\n\n")[0])
    ap.add_argument("--json", action="store_true", help="print one JSON object instead of a table")
    ap.add_argument("--scenario", default="paper_convex", help="registered scenario to build (default paper_convex)")
    ap.add_argument("--profile", action="store_true", help="per-function compile times of the cold process")
    ap.add_argument("--warm-only", action="store_true", help="fill the current numba cache (one run, no temp dir)")
    args = ap.parse_args(argv)
    if args.warm_only:
        r = _run(None, args.scenario, False, 1800.0, warm_all=True)
        print(f"numba cache warmed: first shielded step of {args.scenario} after {r['total_s']:.1f} s "
              f"(import {r['import_s']:.1f} s, reset {r['reset_s']:.1f} s, step {r['first_step_s']:.1f} s)")
        return r
    out = run(args.scenario, args.profile)
    if args.json:
        print(json.dumps(out, indent=1))
        return out
    print(f"cold start, scenario {out['scenario']} (seconds)")
    print(f"{'process':<8}{'import':>9}{'reset':>9}{'1st step':>10}{'total':>9}{'cpu':>9}")
    for k in ("cold", "warm"):
        r = out[k]
        print(f"{k:<8}{r['import_s']:>9.2f}{r['reset_s']:>9.2f}{r['first_step_s']:>10.2f}{r['total_s']:>9.2f}"
              f"{r['cpu_s']:>9.2f}")
    if args.profile:
        print(f"\n{'compiled function':<60}{'self s':>8}{'total s':>9}{'specs':>7}")
        for name, r in out["compile_profile"].items():
            print(f"{name:<60}{r['self_s']:>8.2f}{r['total_s']:>9.2f}{r['compiles']:>7d}")
    return out


if __name__ == "__main__":
    main()
