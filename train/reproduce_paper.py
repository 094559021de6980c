"""One command for the paper's figures and timing table: ``python -m train.reproduce_paper --out out/paper``.

* ``fig1a_snapshots.png`` -- the five polygonal robots' swap (Fig. 1a, ``paper_polytope``) under the
  NCBF shield with the paper's nominal controllers (P control, polar CLF);
* ``fig1b_snapshots.png`` -- the five strictly convex robots' swap (Fig. 1b, ``paper_convex``);
* ``fig5_pairwise_h.png`` -- every pairwise h of the Fig. 1b run over time and the minimum over pairs,
  log y, with the margin line (Fig. 5); ``fig5_pairwise_h_polytope.png`` the same for Fig. 1a;
* ``table2.md`` / ``table2.json`` -- Table II: our median distance / QP (assembly + solve) / total time
  of one shield step over the steps with a pair in range, beside the paper's 4.80 / 1.00 / 88.5 ms,
  with the p99 and the closed-loop outcome (collision events checked at 4 points inside every step,
  smallest h, robots at their goals, QP fallbacks).

The closed loops are those of :func:`shields.simulate.simulate` (``dt = 0.05`` s, seed 0, the paper's
layout). Timings are wall-clock on this machine (a shared machine makes them noisy).

Every output path is checked before the first run: a symbolic link or a directory in its place is an
error, and so is an existing file unless ``--overwrite``. Files are written atomically.
"""

from __future__ import annotations

import argparse
import sys
import time
from pathlib import Path

import numpy as np

from agents.nominal import Proportional
from convex_nav.scenarios import make_scenario
from shields.ncbf import ShieldConfig
from shields.simulate import simulate
from train.config import check_output, write_bytes, write_json
from train.plots import plot_pairwise_h, plot_snapshots

__all__ = ["OUTPUTS", "PAPER_MS", "main", "reproduce"]

PAPER_MS = {"distance": 4.80, "qp": 1.00, "total": 88.5}
"""Table II of the paper: its MATLAB implementation's time per step (ms) for the distances, the QP and in total."""

OUTPUTS = ("fig1a_snapshots.png", "fig1b_snapshots.png", "fig5_pairwise_h.png", "fig5_pairwise_h_polytope.png",
           "table2.md", "table2.json")
"""The files :func:`reproduce` writes into its folder."""


def _timings(run) -> dict[str, float]:
    split = np.asarray(run.split_us, dtype=float).reshape(-1, 3)
    active = split[:, 0] > 0  # steps with at least one pair in range
    s = split[active] if active.any() else split
    return {"distance_ms": float(np.median(s[:, 0])) / 1e3, "qp_ms": float(np.median(s[:, 1])) / 1e3,
            "total_ms": float(np.median(s[:, 2])) / 1e3, "total_p99_ms": float(np.percentile(s[:, 2], 99)) / 1e3,
            "steps_timed": int(s.shape[0])}


def reproduce(out: str | Path, steps: int = 900, every: int = 60, overwrite: bool = False) -> dict:
    """Run both paper scenarios under the NCBF shield and write the figures and Table II into ``out``
    (``ValueError`` before any run if an output cannot be written, or exists without ``overwrite``)."""
    out = Path(out)
    for name in OUTPUTS:
        check_output(out / name, overwrite, "out")
    out.mkdir(parents=True, exist_ok=True)
    cfg = ShieldConfig(timings=True)
    simulate(make_scenario("paper_convex"), 0, "ncbf", Proportional(), steps=2, config=cfg)  # compile / load caches
    table: dict = {"paper_ms": PAPER_MS, "steps": steps, "dt": 0.05}
    files = []
    for name, fig, suffix in (("paper_polytope", "fig1a", "_polytope"), ("paper_convex", "fig1b", "")):
        sc = make_scenario(name)
        t0 = time.perf_counter()
        run = simulate(sc, 0, "ncbf", Proportional(), steps=steps, config=cfg, timings=True)
        wall = time.perf_counter() - t0
        n = len(sc.agents)
        shapes = [a.shape for a in sc.agents]
        goals = sc.sample(np.random.default_rng(0)).goals
        labels = [f"{i + 1}-{j + 1}" for i in range(n) for j in range(i + 1, n)]
        files.append(plot_snapshots(shapes, run.poses, goals, out / f"{fig}_snapshots.png", every=every,
                                    title=f"NCBF shield: paper Fig. {fig[3:]} ({name})"))
        files.append(plot_pairwise_h(run.pair_h, 0.05, cfg.margin, out / f"fig5_pairwise_h{suffix}.png", labels,
                                     f"{name}: pairwise h under the NCBF shield (paper Fig. 5)"))
        table[name] = {**_timings(run), "collision_events": int(run.collision_events),
                       "min_h": float(run.min_h.min()), "at_goal": f"{int(run.reached.sum())}/{n}",
                       "fallbacks": int(run.fallbacks), "wall_s": wall}
    lines = ["| | distance (ms) | QP (ms) | total (ms) | total p99 (ms) | collisions | min h (m^2) | at goal | fallbacks |",
             "|---|---:|---:|---:|---:|---:|---:|---:|---:|"]
    for name in ("paper_polytope", "paper_convex"):
        r = table[name]
        lines.append(f"| ours, {name} | {r['distance_ms']:.3f} | {r['qp_ms']:.3f} | {r['total_ms']:.3f} | "
                     f"{r['total_p99_ms']:.3f} | {r['collision_events']} | {r['min_h']:.4f} | {r['at_goal']} | "
                     f"{r['fallbacks']} |")
    lines.append(f"| paper (Table II) | {PAPER_MS['distance']:.2f} | {PAPER_MS['qp']:.2f} | {PAPER_MS['total']:.1f} "
                 "| | | | | |")
    write_bytes(out / "table2.md", ("\n".join(lines) + "\n").encode())
    write_json(out / "table2.json", table)
    files += [out / "table2.md", out / "table2.json"]
    table["files"] = [str(f) for f in files]
    return table


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--out", default="out/paper", help="output folder (default out/paper)")
    ap.add_argument("--steps", type=int, default=900, help="closed-loop steps of 0.05 s per scenario")
    ap.add_argument("--every", type=int, default=60, help="steps between snapshot outlines")
    ap.add_argument("--overwrite", action="store_true", help="replace the output files if they exist")
    a = ap.parse_args(argv)
    if a.steps < 2 or a.every < 1:
        ap.error("--steps must be >= 2 and --every >= 1")
    try:
        table = reproduce(a.out, a.steps, a.every, a.overwrite)
    except ValueError as e:
        print(f"error: {e}", file=sys.stderr)
        return 2
    print((Path(a.out) / "table2.md").read_text(), end="")
    for f in table["files"]:
        print(f"wrote {f}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
