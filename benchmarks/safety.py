"""The shield's guarantee for the environment as stepped, measured over a matrix of closed loops.

    python -m benchmarks.safety --json                 # the full matrix (200 episodes per combination)
    python -m benchmarks.safety --episodes 2 --json    # the reduced run CI does (tests/test_safety.py)

Every combination of scenario (``paper_convex``, ``paper_polytope``, ``circle_swap`` n = 8 with random
rotations and its mixed shapes, ``narrow_gap``, ``random`` with obstacles), margin (0, 0.01, 0.1 m^2),
control period ``dt`` (0.05, 0.1, 0.2 s) and input bounds (as specified, and doubled) runs ``--episodes``
seeded episodes of ``--steps`` steps through ``env.step`` of an :class:`shields.NCBFShield` (default
sampled-data formulation), with the adversarial nominal policy that drives every robot at full speed
straight at its goal (:class:`agents.nominal.StraightLine`). Per combination it reports

* ``collision_events`` and ``episodes_with_collision`` as the environment counts them (exact, at the end
  of every step), and ``certified_min`` -- the smallest certified lower bound of the signed distance of
  any pair over any whole control period (:func:`convex_nav.period.world_period_bound`, independent of
  the shield's own bounds); the guarantee is ``collision_events == 0`` and ``certified_min > 0``;
* ``relaxed_steps`` (the QP was infeasible and its relaxed form was solved), ``recovering_steps`` (the
  relaxed answer replaced by the recovery stage's, within the same rows) and ``fallback_steps`` (a
  solver failed; agents held); ``finished_episodes`` (every robot at its goal at the end: the liveness the
  shield's deadlock resolution buys, ``--deadlock on``, the default, or ``off``);
* ``unshielded_collision_events`` -- the same seeded episodes (``--unshielded`` of them) through
  :class:`shields.NoShield`: the nominal policy does collide, so the counts above can fail.

Two closed loops the environment cannot start: ``overlapped`` (worlds whose robots start in contact: the
exact step map and the filter directly, ``--episodes`` per scenario; reported: steps until every pair is
apart, the deepest penetration reached after the start -- never deeper than at the start -- and the
collisions after separation), and ``cannot_stop`` (head-on unicycles with ``v_min > 0``: the shield
rejects them at construction, reported as the error).
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import sys
import time
from dataclasses import dataclass
from typing import Any

import numpy as np

import convex_nav
from agents.nominal import StraightLine
from convex_nav.distance import DistanceBatch
from convex_nav.period import world_period_bound
from convex_nav.scenarios import AgentSpec, Layout, Scenario, make_scenario
from shields import NCBFShield, NoShield
from shields.ncbf import NCBFFilter, ShieldConfig

SCENARIOS: dict[str, dict[str, Any]] = {
    "paper_convex": {},
    "paper_polytope": {},
    "circle_swap": {"n_agents": 8, "random_rotation": True},
    "narrow_gap": {},
    "random": {"n_obstacles": 4},
}
MARGINS = (0.0, 0.01, 0.1)
DTS = (0.05, 0.1, 0.2)
SPEEDS = (1.0, 2.0)


@dataclass(frozen=True)
class Faster(Scenario):
    """``base`` with every robot's speed and turn-rate bounds multiplied by ``factor``."""

    base: Scenario
    factor: float = 2.0
    name = "faster"  # type: ignore[misc]

    def _agents(self) -> list[AgentSpec]:
        out = []
        for spec in self.base.agents:
            d = spec.dynamics
            fields = {"v_max": d.v_max * self.factor, "omega_max": d.omega_max * self.factor}
            if getattr(d, "v_min", None) is not None:
                fields["v_min"] = d.v_min * self.factor
            out.append(AgentSpec(spec.shape, dataclasses.replace(d, **fields)))
        return out

    def sample(self, rng: np.random.Generator) -> Layout:
        return self.base.sample(rng)

    @property
    def extent(self) -> float:
        return self.base.extent


def _scenario(name: str, speed: float) -> Scenario:
    sc = make_scenario(name, **SCENARIOS[name])
    return sc if speed == 1.0 else Faster(sc, speed)


def shielded_episodes(name: str, margin: float, dt: float, speed: float, episodes: int, steps: int,
                      certify: int | None = None, deadlock: bool = True) -> dict[str, Any]:
    """``episodes`` seeded episodes; the independent certificate runs on the first ``certify`` of them
    (all when None); the environment's collision count and the shield's own bound on every one. ``deadlock``:
    the shield's deadlock resolution (its default, on)."""
    env = NCBFShield(convex_nav.parallel_env(_scenario(name, speed), dt=dt, max_cycles=steps), margin=margin,
                     deadlock=deadlock)
    raw = env.unwrapped
    ctrl = StraightLine()
    out = {"collision_events": 0, "episodes_with_collision": 0, "certified_min": float("inf"),
           "sampled_min": float("inf"), "shield_bound_min": float("inf"), "relaxed_steps": 0, "fallback_steps": 0,
           "recovering_steps": 0, "steps": 0, "certified_episodes": 0, "finished_episodes": 0}
    for ep in range(episodes):
        env.reset(seed=ep)
        infos: dict[str, Any] = {}
        audit = certify is None or ep < certify
        out["certified_episodes"] += audit
        while raw.agents:
            w = raw.world
            X = w.poses.copy()
            _o, _r, _te, _tr, infos = env.step(dict(zip(raw.agents, raw.inputs_to_actions(ctrl(w)))))
            rep = env.last_report
            out["steps"] += 1
            out["relaxed_steps"] += rep.status == "relaxed"
            out["recovering_steps"] += rep.status == "recovering"
            out["fallback_steps"] += bool(rep.fallback)
            if audit:
                us = np.array([infos[a]["shield"]["u_safe"] for a in raw.possible_agents])
                b = world_period_bound(w.shapes, w.dynamics, X, us, w.dt, w.obstacles, w.obstacle_poses)
                out["certified_min"] = min(out["certified_min"], float(b.lower.min()))
                out["sampled_min"] = min(out["sampled_min"], float(b.sampled_min.min()))
            if rep.period_bound.shape[0]:
                out["shield_bound_min"] = min(out["shield_bound_min"], float(rep.period_bound.min()))
        events = sum(int(infos[a]["collisions"]) for a in infos)
        out["collision_events"] += events
        out["episodes_with_collision"] += events > 0
        out["finished_episodes"] += all(bool(infos[a]["at_goal"]) for a in infos)
    return out


def unshielded_events(name: str, dt: float, speed: float, episodes: int, steps: int) -> int:
    env = NoShield(convex_nav.parallel_env(_scenario(name, speed), dt=dt, max_cycles=steps))
    raw = env.unwrapped
    ctrl = StraightLine()
    total = 0
    for ep in range(episodes):
        env.reset(seed=ep)
        infos: dict[str, Any] = {}
        while raw.agents:
            _o, _r, _te, _tr, infos = env.step(dict(zip(raw.agents, raw.inputs_to_actions(ctrl(raw.world)))))
        total += sum(int(infos[a]["collisions"]) for a in infos)
    return total


def overlapped_episodes(name: str, episodes: int, steps: int, dt: float = 0.1) -> dict[str, Any]:
    """Start each episode with agent 1 moved onto agent 0 (in contact), then the filter and the exact
    step map with the straight-line nominal (which keeps pushing them together)."""
    sc = make_scenario(name, **SCENARIOS[name])
    shapes = [s.shape for s in sc.agents]
    dyn = [s.dynamics for s in sc.agents]
    out = {"episodes": 0, "max_steps_to_separate": 0, "deeper_than_start": 0, "collisions_after": 0,
           "fallback_steps": 0}
    for ep in range(episodes):
        lay = sc.sample(np.random.default_rng(ep))
        X = np.array(lay.starts, dtype=np.float64)
        X[1, :2] = X[0, :2] + 0.3 * (X[1, :2] - X[0, :2]) / max(np.linalg.norm(X[1, :2] - X[0, :2]), 1e-9)
        filt = NCBFFilter(shapes, dyn, lay.obstacles, lay.obstacle_poses, ShieldConfig(dt=dt))
        batch = DistanceBatch(shapes)
        pair = np.array([[0, 1]])

        def sd(Xs: np.ndarray) -> float:
            r = batch.compute(Xs, pair, validate=False)
            return float(-r.penetration[0] if r.intersecting[0] else r.distance[0])

        start = sd(X)
        if start >= 0:
            continue
        out["episodes"] += 1
        apart_at = None

        class W:  # the world view the nominal controller reads
            agents, dynamics, goals, goal_headings = tuple(f"agent_{i}" for i in range(len(dyn))), dyn, lay.goals, None

        for k in range(steps):
            W.poses = X
            u, rep = filt.certify(X, StraightLine()(W))
            out["fallback_steps"] += bool(rep.fallback)
            for t in np.linspace(0.0, dt, 11)[1:]:
                Xt = np.array([d.step(X[i], u[i, : d.input_dim], float(t)) for i, d in enumerate(dyn)])
                s = sd(Xt)
                out["deeper_than_start"] += s < start - 1e-9
                if apart_at is not None and s <= 0:
                    out["collisions_after"] += 1
            X = Xt
            if apart_at is None and sd(X) > 0:
                apart_at = k + 1
        out["max_steps_to_separate"] = max(out["max_steps_to_separate"], apart_at if apart_at else steps + 1)
    return out


def cannot_stop() -> str:
    from convex_nav.dynamics import Unicycle
    from convex_nav.geometry import Ellipse
    from convex_nav.scenarios.circle_swap import CircleSwap

    class HeadOn(CircleSwap):
        def _agents(self) -> list[AgentSpec]:
            return [AgentSpec(Ellipse(0.6, 0.3), Unicycle(v_min=0.3)) for _ in range(self.n_agents)]

    try:
        NCBFShield(convex_nav.parallel_env(HeadOn(n_agents=2)))
    except ValueError as exc:
        return f"rejected: {exc}"
    return "accepted (no guarantee)"


def run(episodes: int, steps: int, unshielded: int, scenarios: list[str], certify: int | None = None,
        speeds: tuple[float, ...] = SPEEDS, deadlock: bool = True) -> dict[str, Any]:
    t0 = time.perf_counter()
    rows = []
    for name in scenarios:
        for speed in speeds:
            for dt in DTS:
                base = unshielded_events(name, dt, speed, unshielded, steps) if unshielded else None
                for margin in MARGINS:
                    r = shielded_episodes(name, margin, dt, speed, episodes, steps, certify, deadlock)
                    rows.append({"scenario": name, "speed": speed, "dt": dt, "margin": margin, "episodes": episodes,
                                 **r, "unshielded_collision_events": base})
    overlapped = {name: overlapped_episodes(name, episodes, steps) for name in scenarios}
    summary = {
        "combinations": len(rows),
        "episodes": sum(r["episodes"] for r in rows),
        "certified_episodes": sum(r["certified_episodes"] for r in rows),
        "collision_events": sum(r["collision_events"] for r in rows),
        "certified_min": min(r["certified_min"] for r in rows),
        "sampled_min": min(r["sampled_min"] for r in rows),
        "shield_bound_min": min(r["shield_bound_min"] for r in rows),
        "certified_min_margin_positive": min(r["certified_min"] for r in rows if r["margin"] > 0),
        "relaxed_steps": sum(r["relaxed_steps"] for r in rows),
        "fallback_steps": sum(r["fallback_steps"] for r in rows),
        "recovering_steps": sum(r["recovering_steps"] for r in rows),
        "steps": sum(r["steps"] for r in rows),
        "finished_episodes": sum(r["finished_episodes"] for r in rows),
        "combinations_where_unshielded_collides": sum(bool(r["unshielded_collision_events"]) for r in rows),
        "overlapped_episodes": sum(o["episodes"] for o in overlapped.values()),
        "overlapped_max_steps_to_separate": max(o["max_steps_to_separate"] for o in overlapped.values()),
        "overlapped_deeper_than_start": sum(o["deeper_than_start"] for o in overlapped.values()),
        "overlapped_collisions_after_separation": sum(o["collisions_after"] for o in overlapped.values()),
        "wall_s": round(time.perf_counter() - t0, 1),
    }
    return {"summary": summary, "matrix": rows, "overlapped": overlapped, "cannot_stop": cannot_stop()}


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.split("\n\n")[0], formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--episodes", type=int, default=200, help="seeded episodes per combination")
    p.add_argument("--steps", type=int, default=300, help="steps per episode (max_cycles)")
    p.add_argument("--unshielded", type=int, default=20, help="unshielded episodes per (scenario, speed, dt)")
    p.add_argument("--scenarios", nargs="+", default=list(SCENARIOS), choices=list(SCENARIOS))
    p.add_argument("--speeds", nargs="+", type=float, default=list(SPEEDS), help="input-bound factors")
    p.add_argument("--certify-episodes", type=int, default=None,
                   help="run the independent certificate on the first N episodes of each combination (default all)")
    p.add_argument("--deadlock", choices=("on", "off"), default="on",
                   help="the shield's deadlock resolution (shields.deadlock; on by default, as in the shield)")
    p.add_argument("--json", action="store_true", help="print one JSON object")
    a = p.parse_args(argv)
    for name in ("episodes", "steps"):
        if getattr(a, name) < 1:
            p.error(f"--{name} must be at least 1")
    if a.unshielded < 0:
        p.error("--unshielded must be >= 0")
    res = run(a.episodes, a.steps, a.unshielded, a.scenarios, a.certify_episodes, tuple(a.speeds), a.deadlock == "on")
    if a.json:
        print(json.dumps(res))
    else:
        for k, v in res["summary"].items():
            print(f"{k:45s} {v}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
