"""Environment speed: the ParallelEnv, the shield wrappers' overhead, and the batched-worlds env beside VMAS.

    python -m benchmarks.env            # tables
    python -m benchmarks.env --json     # one JSON object

Three sections, each measured in interleaved rounds (every case of a section once per round, so background
load hits all of them alike); medians over ``--repeats`` rounds, with the spread (min, max), and ratios per
round (their median) for the comparisons. Actions are random, sampled beforehand from seeded generators.

``parallel`` -- ParallelEnv steps per second, no shield: ``paper_convex`` (5 robots), ``circle_swap`` with
n = 10 and 30, the other scenarios at their defaults, and PettingZoo MPE's ``simple_spread`` (package
``mpe2``: ``simple_spread_v4``, or ``_v3`` of older releases; continuous actions) with N = 3, 10 and 30.
One step is one ``env.step(actions)`` call of the whole team, everything included; episodes are made long
(``max_cycles`` 10^6) so that resets are not timed. ``jit_warmup_s`` is the first reset + step in this
process (numba compile or cache load).

``wrappers`` -- what the shield wrappers add to a step, circle_swap n = 4 and 8: one episode of each shielded
env under random nominal actions (300 steps) is recorded; each round times, as loops over that episode (the
best of three), the raw env applying the recorded safe actions (the same states), the filter's ``certify`` on
the recorded states and nominal inputs (a fresh filter, as the wrapper's after reset), one loop doing both per
step (``interleaved_<shield>_us``: ``certify`` on the recorded state, then the raw step) and the wrapper fed the
nominal actions. ``noshield_ratio`` is NoShield over the raw env on the nominal actions, ``<shield>_ratio``
the wrapper over the interleaved raw step + ``certify`` (targets <= 1.1), medians of the per-round ratios;
``*_overhead_us`` what the wrapper adds in microseconds. Alternating the two costs more than the sum of two
separate loops (~13 % for n = 4 here: each evicts the other's caches), which no wrapper can avoid, so the
target is judged on the interleaved loop; ``<shield>_separate_ratio`` (over the two separate loops) and
``meets_targets_separate_loops`` are reported beside it.

``vector`` -- agent-steps per second of ``convex_nav.vector_env`` on circle_swap n = 4 and 8 with
B = 1, 16, 64 worlds: raw (``shield=None``), ``none``, ``ncbf`` and ``circle``, episodes of the default
500 steps with their automatic resets included; beside it VMAS (package ``vmas``, its ``navigation``
scenario with the same n and B, CPU device, one torch thread as ours runs on one core; it resets nothing).
``<case>_over_vmas`` are the per-round ratios. Targets: shielded n = 4 at B = 16 >= 20,000 agent-steps/s,
raw at B = 16 >= 200,000, raw faster than VMAS at every B; and those of the batch-first core, with the
ratios of the same rounds (``shielded_n4_B64_over_raw``, ``shielded_n4_B64_over_B16``): shielded n = 4 at
B = 64 >= 600,000 agent-steps/s, >= 50 % of the raw rate at B = 64 and >= 2x the shielded rate at B = 16. Without ``vmas`` installed
(``pip install 'convex_nav[bench]'``) the section runs without it and says so.
"""

from __future__ import annotations

import argparse
import importlib
import json
import sys
import time
from collections.abc import Callable
from typing import Any

import numpy as np

import convex_nav
from convex_nav.env import ConvexNavEnv

TARGET_5_AGENTS = 5000.0  # steps/s
TARGET_SHIELDED_N4_B16 = 20_000.0  # agent-steps/s
TARGET_RAW_N4_B16 = 200_000.0
TARGET_SHIELDED_N4_B64 = 600_000.0
TARGET_SHIELDED_OVER_RAW_B64 = 0.5
TARGET_B64_OVER_B16 = 2.0
TARGET_WRAPPER_RATIO = 1.1
N_ACTION_SETS = 64
LONG = 10**6
VECTOR_N = (4, 8)
VECTOR_B = (1, 16, 64)
VECTOR_SHIELDS = {"raw": None, "none": "none", "ncbf": "ncbf", "circle": "circle"}


def _spread(rates: list[float]) -> dict[str, Any]:
    return {"median": float(np.median(rates)), "min_max": [float(np.min(rates)), float(np.max(rates))]}


# ---- the ParallelEnv ------------------------------------------------------------------------------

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
    """The ``parallel`` section (module docstring)."""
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


# ---- the wrappers' overhead ------------------------------------------------------------------------

def _trajectory(n: int, shield: str, steps: int, seed: int) -> dict[str, Any]:
    """One episode of the shielded env under random nominal actions: the nominal actions, the applied (safe)
    actions and the states and nominal inputs ``certify`` saw."""
    from shields import make_shield

    env = make_shield(ConvexNavEnv("circle_swap", n_agents=n, max_cycles=LONG), shield)
    raw = env.unwrapped
    env.reset(seed=seed)
    rng = np.random.default_rng(seed)
    nominal = [{a: rng.uniform(-1, 1, raw.action_dim).astype(np.float32) for a in raw.agents} for _ in range(steps)]
    applied, states = [], []
    for acts in nominal:
        states.append((raw.poses.copy(), raw.actions_to_inputs(raw.read_actions(acts))))
        safe = env.action(acts)
        applied.append(dict(safe))
        env.env.step(safe)
    return {"env": env, "nominal": nominal, "applied": applied, "states": states}


def _best(fn: Callable[[], float], tries: int = 3) -> float:
    return min(fn() for _ in range(tries))


def _steps_s(env: Any, seed: int, actions: list[dict[str, Any]]) -> float:
    env.reset(seed=seed)
    t0 = time.perf_counter()
    for a in actions:
        env.step(a)
    return (time.perf_counter() - t0) / len(actions)


def _fresh_filter(tr: dict[str, Any], raw: ConvexNavEnv, seed: int) -> Any:
    """``raw`` reset with ``seed`` and a new filter for it, as the wrapper's after reset."""
    raw.reset(seed=seed)
    return tr["env"].filter_for(raw.world, tr["env"].filter_config)


def _certify_s(tr: dict[str, Any], raw: ConvexNavEnv, seed: int) -> float:
    filt = _fresh_filter(tr, raw, seed)
    t0 = time.perf_counter()
    for X, U in tr["states"]:
        filt.certify(X, U)
    return (time.perf_counter() - t0) / len(tr["states"])


def _raw_and_certify_s(tr: dict[str, Any], raw: ConvexNavEnv, seed: int) -> float:
    """One loop over the episode that per step certifies the recorded state (a fresh filter) and steps the raw
    env with the recorded safe action: the two in the order and cache state the wrapper runs them in."""
    filt = _fresh_filter(tr, raw, seed)
    t0 = time.perf_counter()
    for (X, U), a in zip(tr["states"], tr["applied"]):
        filt.certify(X, U)
        raw.step(a)
    return (time.perf_counter() - t0) / len(tr["states"])


def run_wrappers(repeats: int = 7, steps: int = 300, seed: int = 0) -> dict[str, Any]:
    """The ``wrappers`` section (module docstring)."""
    out: dict[str, Any] = {}
    for n in VECTOR_N:
        trs = {s: _trajectory(n, s, steps, seed) for s in ("none", "ncbf", "circle")}
        raw = ConvexNavEnv("circle_swap", n_agents=n, max_cycles=LONG)
        t: dict[str, list[float]] = {k: [] for k in ("raw", "none", "ncbf", "circle", "raw_ncbf", "raw_circle",
                                                      "certify_ncbf", "certify_circle", "interleaved_ncbf",
                                                      "interleaved_circle")}
        ratios: dict[str, list[float]] = {"noshield": [], "ncbf": [], "circle": [], "ncbf_separate": [],
                                          "circle_separate": []}
        for _ in range(repeats):
            t["raw"].append(_best(lambda: _steps_s(raw, seed, trs["none"]["nominal"])))
            t["none"].append(_best(lambda: _steps_s(trs["none"]["env"], seed, trs["none"]["nominal"])))
            ratios["noshield"].append(t["none"][-1] / t["raw"][-1])
            for s in ("ncbf", "circle"):
                tr = trs[s]
                t[f"raw_{s}"].append(_best(lambda tr=tr: _steps_s(raw, seed, tr["applied"])))
                t[f"certify_{s}"].append(_best(lambda tr=tr: _certify_s(tr, raw, seed)))
                t[f"interleaved_{s}"].append(_best(lambda tr=tr: _raw_and_certify_s(tr, raw, seed)))
                t[s].append(_best(lambda tr=tr: _steps_s(tr["env"], seed, tr["nominal"])))
                ratios[s].append(t[s][-1] / t[f"interleaved_{s}"][-1])
                ratios[f"{s}_separate"].append(t[s][-1] / (t[f"raw_{s}"][-1] + t[f"certify_{s}"][-1]))
        row: dict[str, Any] = {f"{k}_us": 1e6 * float(np.median(v)) for k, v in t.items()}
        for k, v in ratios.items():
            row[f"{k}_ratio"] = float(np.median(v))
            row[f"{k}_ratio_min_max"] = [float(np.min(v)), float(np.max(v))]
        row["noshield_overhead_us"] = row["none_us"] - row["raw_us"]
        for s in ("ncbf", "circle"):
            row[f"{s}_overhead_us"] = row[f"{s}_us"] - row[f"interleaved_{s}_us"]
            row[f"{s}_overhead_separate_us"] = row[f"{s}_us"] - row[f"raw_{s}_us"] - row[f"certify_{s}_us"]
        row["ncbf_agent_steps_per_s"] = n / float(np.median(t["ncbf"]))
        row["meets_targets"] = all(row[f"{k}_ratio"] <= TARGET_WRAPPER_RATIO for k in ("noshield", "ncbf", "circle"))
        row["meets_targets_separate_loops"] = all(row[f"{k}_ratio"] <= TARGET_WRAPPER_RATIO
                                                  for k in ("noshield", "ncbf_separate", "circle_separate"))
        out[f"circle_swap_{n}"] = row
    out["steps"] = steps
    out["repeats"] = repeats
    return out


# ---- batched worlds beside VMAS ----------------------------------------------------------------------

class _Ours:
    def __init__(self, n: int, B: int, shield: str | None, seed: int):
        self.env = convex_nav.vector_env("circle_swap", num_envs=B, shield=shield, n_agents=n)
        self.env.reset(seed=seed)
        rng = np.random.default_rng(seed)
        self.actions = [rng.uniform(-1, 1, (B, n, self.env.action_dim)).astype(np.float32) for _ in range(16)]
        self.agent_steps = n * B
        for k in range(5):
            self.env.step(self.actions[k])

    def step(self, k: int) -> None:
        self.env.step(self.actions[k % 16])


class _Vmas:
    def __init__(self, n: int, B: int, seed: int):
        import torch
        import vmas

        self.env = vmas.make_env("navigation", num_envs=B, device="cpu", continuous_actions=True, n_agents=n, seed=seed)
        self.env.reset()
        g = torch.Generator().manual_seed(seed)
        self.actions = [[torch.rand(B, 2, generator=g) * 2 - 1 for _ in range(n)] for _ in range(16)]
        self.agent_steps = n * B
        for k in range(5):
            self.env.step(self.actions[k])

    def step(self, k: int) -> None:
        self.env.step(self.actions[k % 16])


def _rate(case: Any, budget: float) -> float:
    k = 0
    t0 = time.perf_counter()
    while True:
        case.step(k)
        k += 1
        elapsed = time.perf_counter() - t0
        if elapsed >= budget and k >= 5:
            return case.agent_steps * k / elapsed


def _vmas_available() -> str | None:
    try:
        import torch
        import vmas  # noqa: F401
    except ImportError as e:
        return f"vmas not installed ({e}); pip install 'convex_nav[bench]' for the VMAS anchor"
    torch.set_num_threads(1)
    return None


def run_vector(repeats: int = 5, budget: float = 0.5, vmas: bool = True, seed: int = 0) -> dict[str, Any]:
    """The ``vector`` section (module docstring)."""
    missing = _vmas_available() if vmas else "skipped (--no-vmas)"
    if missing and vmas:
        print(f"benchmarks.env: {missing}", file=sys.stderr)
    out: dict[str, Any] = {"vmas": missing or "vmas navigation, CPU, 1 torch thread"}
    cases: dict[str, dict[str, Any]] = {}
    for n in VECTOR_N:
        for B in VECTOR_B:
            row = {name: _Ours(n, B, shield, seed) for name, shield in VECTOR_SHIELDS.items()}
            if not missing:
                row["vmas"] = _Vmas(n, B, seed)
            cases[f"circle_swap_{n}_B{B}"] = row
    rates = {key: {name: [] for name in row} for key, row in cases.items()}
    for _ in range(repeats):
        for key, row in cases.items():
            for name, case in row.items():
                rates[key][name].append(_rate(case, budget))
    ok_vmas = True
    for key, row in rates.items():
        res: dict[str, Any] = {}
        for name, r in row.items():
            s = _spread(r)
            res[f"{name}_agent_steps_per_s"] = s["median"]
            res[f"{name}_min_max"] = s["min_max"]
        if "vmas" in row:
            for name in VECTOR_SHIELDS:
                res[f"{name}_over_vmas"] = float(np.median(np.array(row[name]) / np.array(row["vmas"])))
            ok_vmas &= res["raw_over_vmas"] > 1.0
        out[key] = res
    r16, r64 = rates["circle_swap_4_B16"], rates["circle_swap_4_B64"]
    out["shielded_n4_B64_over_raw"] = float(np.median(np.array(r64["ncbf"]) / np.array(r64["raw"])))
    out["shielded_n4_B64_over_B16"] = float(np.median(np.array(r64["ncbf"]) / np.array(r16["ncbf"])))
    out["targets"] = {
        "shielded_n4_B16_ge_20000": out["circle_swap_4_B16"]["ncbf_agent_steps_per_s"] >= TARGET_SHIELDED_N4_B16,
        "raw_n4_B16_ge_200000": out["circle_swap_4_B16"]["raw_agent_steps_per_s"] >= TARGET_RAW_N4_B16,
        "raw_faster_than_vmas_everywhere": None if missing else bool(ok_vmas),
        "shielded_n4_B64_ge_600000": out["circle_swap_4_B64"]["ncbf_agent_steps_per_s"] >= TARGET_SHIELDED_N4_B64,
        "shielded_n4_B64_ge_half_raw": out["shielded_n4_B64_over_raw"] >= TARGET_SHIELDED_OVER_RAW_B64,
        "shielded_n4_B64_ge_2x_B16": out["shielded_n4_B64_over_B16"] >= TARGET_B64_OVER_B16,
    }
    out["repeats"] = repeats
    out["budget_s"] = budget
    return out


SECTIONS = ("parallel", "wrappers", "vector")


def main(argv: list[str] | None = None) -> dict[str, Any]:
    ap = argparse.ArgumentParser(description=(__doc__ or "").split("\n\n")[0])
    ap.add_argument("--json", action="store_true", help="print one JSON object instead of tables")
    ap.add_argument("--repeats", type=int, default=5, help="rounds per section (medians reported)")
    ap.add_argument("--budget", type=float, default=0.5, help="seconds per measurement")
    ap.add_argument("--no-mpe", action="store_true", help="skip simple_spread (mpe2 not installed)")
    ap.add_argument("--no-vmas", action="store_true", help="skip VMAS in the vector section")
    ap.add_argument("--sections", nargs="+", choices=SECTIONS, default=list(SECTIONS), help="sections to run")
    args = ap.parse_args(argv)
    out: dict[str, Any] = {}
    if "parallel" in args.sections:
        out["parallel"] = run(repeats=args.repeats, budget=args.budget, mpe=not args.no_mpe)
    if "wrappers" in args.sections:
        out["wrappers"] = run_wrappers(repeats=max(args.repeats, 7))
    if "vector" in args.sections:
        out["vector"] = run_vector(repeats=args.repeats, budget=args.budget, vmas=not args.no_vmas)
    if args.json:
        print(json.dumps(out, indent=1))
        return out
    if "parallel" in out:
        p = out["parallel"]
        print(f"{'environment':<20}{'steps/s':>12}{'us/step':>10}   (min .. max steps/s)")
        for key in p:
            if key.endswith("_steps_per_s"):
                name = key[: -len("_steps_per_s")]
                lo, hi = p[f"{name}_steps_per_s_min_max"]
                print(f"{name:<20}{p[key]:>12.0f}{p[f'{name}_us_per_step']:>10.1f}   ({lo:.0f} .. {hi:.0f})")
        print(f"jit warm-up {p['jit_warmup_s']:.2f} s\n")
    if "wrappers" in out:
        print(f"{'wrappers':<16}{'raw us':>9}{'NoShield':>10}{'ratio':>7}{'NCBF us':>9}{'certify':>9}{'ratio':>7}"
              f"{'circle us':>11}{'ratio':>7}")
        for n in VECTOR_N:
            r = out["wrappers"][f"circle_swap_{n}"]
            print(f"circle_swap_{n:<4}{r['raw_us']:>9.0f}{r['none_us']:>10.0f}{r['noshield_ratio']:>7.2f}"
                  f"{r['ncbf_us']:>9.0f}{r['certify_ncbf_us']:>9.0f}{r['ncbf_ratio']:>7.2f}{r['circle_us']:>11.0f}"
                  f"{r['circle_ratio']:>7.2f}")
        print()
    if "vector" in out:
        v = out["vector"]
        names = [*VECTOR_SHIELDS, "vmas"]
        print(f"{'agent-steps/s':<20}" + "".join(f"{k:>11}" for k in names))
        for key, r in v.items():
            if key.startswith("circle_swap"):
                print(f"{key:<20}" + "".join(f"{r.get(f'{k}_agent_steps_per_s', float('nan')):>11.0f}" for k in names))
        print(f"vmas: {v['vmas']}; targets: {v['targets']}")
    return out


if __name__ == "__main__":
    main()
