"""The README's main job: the paper's five-robot strictly convex swap (Fig. 1b) with its nominal
controllers, with the NCBF shield, the bounding-disc baseline and no shield, side by side.

``python -m train.demo [--out DIR] [--steps N]`` prints the collision table and writes Fig. 5
(pairwise h), Fig. 1b-style snapshots and an animation of the shielded run into ``DIR``
(default ``out/demo``).
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

import numpy as np

from agents.nominal import Proportional
from convex_nav.scenarios import make_scenario
from shields.ncbf import ShieldConfig
from shields.simulate import simulate
from train.plots import animate, plot_pairwise_h, plot_snapshots


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--out", default="out/demo", help="output folder")
    ap.add_argument("--steps", type=int, default=900, help="control steps of 0.05 s")
    ap.add_argument("--no-animation", action="store_true")
    a = ap.parse_args(argv)
    out = Path(a.out)
    sc = make_scenario("paper_convex")
    cfg = ShieldConfig(timings=True)
    rows = []
    runs = {}
    for shield in ("ncbf", "circle", "none"):
        r = simulate(sc, 0, shield, Proportional(), steps=a.steps, config=cfg, timings=True)
        runs[shield] = r
        rows.append((shield, r.collision_events, r.steps_in_contact, float(r.min_h.min()), int(r.reached.sum()),
                     r.fallbacks, f"{float(np.median(r.step_us)):.0f}" if r.step_us else "-"))
    print(f"paper_convex (Fig. 1b), nominal P / CLF controllers, {a.steps} steps of 0.05 s")
    print(f"{'shield':8s}{'collisions':>12s}{'contact steps':>15s}{'min h':>10s}{'at goal':>9s}{'fallbacks':>11s}"
          f"{'step us':>9s}")
    for s, ev, cs, mh, rc, fb, us in rows:
        print(f"{s:8s}{ev:12d}{cs:15d}{mh:10.4f}{rc:7d}/5{fb:11d}{us:>9s}")  # (no filter: no step time, "-")
    shapes = [ag.shape for ag in sc.agents]
    goals = sc.sample(np.random.default_rng(0)).goals
    r = runs["ncbf"]
    labels = [f"{i + 1}-{j + 1}" for i in range(5) for j in range(i + 1, 5)]
    paths = [plot_pairwise_h(r.pair_h, 0.05, cfg.margin, out / "fig5_pairwise_h.png", labels,
                             "NCBF shield: pairwise h (paper Fig. 5)"),
             plot_snapshots(shapes, r.poses, goals, out / "fig1b_snapshots.png", every=60,
                            title="NCBF shield: paper Fig. 1b"),
             plot_snapshots(shapes, runs["none"].poses, goals, out / "no_shield_snapshots.png", every=60,
                            title="no shield")]
    if not a.no_animation:
        paths.append(animate(shapes, r.poses, goals, out / "ncbf_swap.gif", every=6))
    for p in paths:
        print(f"wrote {p}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
