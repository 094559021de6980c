"""Cold start: what a fresh install pays before its first shielded step, and what a warm process pays.

    python -m benchmarks.cold_start            # a table
    python -m benchmarks.cold_start --json     # one JSON object

Two fresh interpreters run the same script, one after the other, with ``NUMBA_CACHE_DIR`` pointing at
a new empty temporary directory:

* ``cold``: the cache is empty: with the kernels' compiled extension built (``make install`` builds it,
  ``python -m convex_nav._build``; ``backend`` says which is used) nothing is compiled, else every kernel is
  (the number a new user, a fresh CI machine or a first ``make demo`` pays);
* ``warm``: the second process finds the first one's cache (the number every later run pays);
* ``jit_cold``, ``jit_warm``: the same two with ``CONVEX_NAV_COMPILED=0`` (the extension not used: numba
  compiles every kernel the step needs -- a machine without the extension; ``--no-jit`` skips them).

Each reports ``import_s`` (``import convex_nav, shields``), ``reset_s`` (building
``shields.NCBFShield(convex_nav.parallel_env(scenario))`` and ``reset(seed=0)``), ``first_step_s`` (one
``step`` with actions sampled from the seeded action spaces) and ``total_s``, their sum, all wall time;
``import_cpu_s``, ``reset_cpu_s``, ``first_step_cpu_s`` and ``cpu_s`` are the same phases' CPU time (user +
system, ``getrusage`` of the child), which depends less on the machine's load than wall time. Whatever the
shield is, this measures it: the step goes through ``NCBFShield`` as a user calls it.

(Filling numba's cache for the JIT fallback is the build's job: ``make warm`` runs
``python -m convex_nav._build --warm-only``, whose workload calls every kernel.)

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
from convex_nav._jit import kernel_backend

print(json.dumps({"backend": kernel_backend(), "import_s": t1 - t0, "reset_s": t2 - t1, "first_step_s": t3 - t2, "total_s": t3 - t0,
                  "import_cpu_s": c1 - c0, "reset_cpu_s": c2 - c1, "first_step_cpu_s": c3 - c2, "cpu_s": c3 - c0,
                  "compiled": rec}))
"""


def _run(cache_dir: str | None, scenario: str, profile: bool, timeout: float, jit: bool = False) -> dict[str, Any]:
    env = dict(os.environ)
    if jit:
        env["CONVEX_NAV_COMPILED"] = "0"
    if cache_dir is not None:
        env["NUMBA_CACHE_DIR"] = cache_dir
    root = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
    env["PYTHONPATH"] = root + os.pathsep + env.get("PYTHONPATH", "")
    argv = [sys.executable, "-c", _CHILD, scenario, "1" if profile else "0"]
    res = subprocess.run(argv, capture_output=True, text=True, timeout=timeout, env=env, cwd=root)
    if res.returncode != 0:
        raise RuntimeError(f"cold-start subprocess failed:\n{res.stderr}")
    return json.loads(res.stdout.strip().splitlines()[-1])


def run(scenario: str = "paper_convex", profile: bool = False, timeout: float = 1800.0,
        jit: bool = True) -> dict[str, Any]:
    """``cold`` / ``warm``: as installed (the compiled extension when it is built and current, see
    ``backend``); ``jit_cold`` / ``jit_warm`` (``jit=True``): the same with ``CONVEX_NAV_COMPILED=0``, numba
    compiling every kernel (what a machine without the extension pays)."""
    out: dict[str, Any] = {"scenario": scenario}
    for prefix, use_jit in (("", False), ("jit_", True)) if jit else (("", False),):
        with tempfile.TemporaryDirectory(prefix="convex_nav_numba_") as cache:
            cold = _run(cache, scenario, profile, timeout, jit=use_jit)
            warm = _run(cache, scenario, False, timeout, jit=use_jit)
        compiled = cold.pop("compiled")
        warm.pop("compiled")
        out.update({f"{prefix}cold": cold, f"{prefix}warm": warm, f"{prefix}backend": cold["backend"],
                    f"{prefix}cold_total_s": cold["total_s"], f"{prefix}warm_total_s": warm["total_s"],
                    f"{prefix}cold_cpu_s": cold["cpu_s"], f"{prefix}warm_cpu_s": warm["cpu_s"]})
        if profile:
            out[f"{prefix}compile_profile"] = dict(sorted(compiled.items(), key=lambda kv: -kv[1]["self_s"]))
    return out


def main(argv: list[str] | None = None) -> dict[str, Any]:
    ap = argparse.ArgumentParser(description=(__doc__ or "").split("\n\n")[0])
    ap.add_argument("--json", action="store_true", help="print one JSON object instead of a table")
    ap.add_argument("--scenario", default="paper_convex", help="registered scenario to build (default paper_convex)")
    ap.add_argument("--profile", action="store_true", help="per-function compile times of the cold process")
    ap.add_argument("--no-jit", action="store_true", help="skip the JIT fallback's runs (CONVEX_NAV_COMPILED=0)")
    args = ap.parse_args(argv)
    out = run(args.scenario, args.profile, jit=not args.no_jit)
    if args.json:
        print(json.dumps(out, indent=1))
        return out
    print(f"cold start, scenario {out['scenario']} (seconds); backend {out['backend']}")
    print(f"{'process':<10}{'import':>9}{'reset':>9}{'1st step':>10}{'total':>9}{'cpu':>9}")
    for k in ("cold", "warm", "jit_cold", "jit_warm"):
        if k not in out:
            continue
        r = out[k]
        print(f"{k:<10}{r['import_s']:>9.2f}{r['reset_s']:>9.2f}{r['first_step_s']:>10.2f}{r['total_s']:>9.2f}"
              f"{r['cpu_s']:>9.2f}")
    if args.profile:
        for prefix in ("", "jit_"):
            if f"{prefix}compile_profile" not in out:
                continue
            print(f"\n{prefix + 'compiled function':<60}{'self s':>8}{'total s':>9}{'specs':>7}")
            for name, r in out[f"{prefix}compile_profile"].items():
                print(f"{name:<60}{r['self_s']:>8.2f}{r['total_s']:>9.2f}{r['compiles']:>7d}")
    return out


if __name__ == "__main__":
    main()
