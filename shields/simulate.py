"""Closed-loop simulation of a scenario under a filter, without the RL environment.

Used by the safety tests and the shield benchmark: the nominal controller gives physical inputs, the
filter (NCBF, the bounding-disc baseline, or none) certifies them, every agent integrates its
closed form over ``dt`` (zero-order hold), and the exact distance core checks every pair (robots and
obstacles) at ``check_substeps`` points inside each step -- so a collision between samples is seen.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass, field
from typing import Any

import numpy as np
from numpy.typing import NDArray

from convex_nav.distance import DistanceBatch
from convex_nav.geometry import DiscIntersection
from convex_nav.scenarios import Scenario
from shields.ncbf import NCBFFilter, ShieldConfig

Array = NDArray[np.float64]


@dataclass
class _World:
    agents: tuple[str, ...]
    shapes: tuple[Any, ...]
    dynamics: tuple[Any, ...]
    poses: Array
    goals: Array
    goal_headings: Array | None
    obstacles: tuple[Any, ...]
    obstacle_poses: Array


@dataclass
class Rollout:
    """What happened in one simulated episode."""

    min_h: Array  # (steps,) smallest h over all pairs and check points in each step
    pair_h: Array  # (steps + 1, P) h per pair at the step starts
    poses: Array  # (steps + 1, n, 3)
    collision_events: int
    steps_in_contact: int
    fallbacks: int
    reached: NDArray[np.bool_]
    intervention_rate: float = 0.0
    """Fraction of agent-steps where the filter changed the nominal input."""
    steps_to_goal: int | None = None
    """First step after which every robot was within ``goal_tol`` of its goal (None: never)."""
    step_us: list[float] = field(default_factory=list)
    split_us: list[tuple[float, float, float]] = field(default_factory=list)


def simulate(scenario: Scenario, seed: int, shield: str, controller: Any, steps: int = 300,
             dt: float = 0.05, check_substeps: int = 4, config: ShieldConfig | None = None,
             goal_tol: float = 0.25, timings: bool = False) -> Rollout:
    """Run one seeded episode of ``scenario`` with ``shield`` in {'ncbf', 'circle', 'none'}."""
    rng = np.random.default_rng(seed)
    layout = scenario.sample(rng)
    shapes = tuple(a.shape for a in scenario.agents)
    dyn = tuple(a.dynamics for a in scenario.agents)
    n = len(shapes)
    X = np.array(layout.starts, dtype=np.float64)
    world = _World(tuple(f"agent_{i}" for i in range(n)), shapes, dyn, X, layout.goals, layout.goal_headings,
                   tuple(layout.obstacles), np.asarray(layout.obstacle_poses, dtype=np.float64))
    filt = None
    if shield != "none":
        protect = shapes if shield == "ncbf" else tuple(
            DiscIntersection(np.zeros((1, 2)), np.array([s.bounding_radius])) for s in shapes)
        cfg = config or ShieldConfig()
        cfg = dataclasses.replace(cfg, dt=dt, timings=cfg.timings or timings)  # the filter holds for this dt
        filt = NCBFFilter(protect, dyn, world.obstacles, world.obstacle_poses, cfg)
    m = len(world.obstacles)
    check = DistanceBatch(list(shapes) + list(world.obstacles))
    iu, ju = np.triu_indices(n, 1)
    pairs = [np.stack([iu, ju], 1)]
    if m:
        ia, ko = np.meshgrid(np.arange(n), np.arange(m), indexing="ij")
        pairs.append(np.stack([ia.ravel(), n + ko.ravel()], 1))
    P = np.ascontiguousarray(np.concatenate(pairs), dtype=np.int64)
    allX = np.zeros((n + m, 3))
    allX[n:] = world.obstacle_poses
    groups: dict[Any, list[int]] = {}
    for i, d in enumerate(dyn):
        groups.setdefault(d, []).append(i)
    gidx = [(d, np.array(ix)) for d, ix in groups.items()]

    def h_at(Xs: Array) -> tuple[Array, Array]:
        allX[:n] = Xs
        r = check.compute(allX, P, validate=False)
        return r.h.copy(), r.intersecting.copy()

    h0, inter0 = h_at(X)
    contact = inter0.copy()
    events = 0
    in_contact = 0
    fallbacks = 0
    min_h = np.empty(steps)
    pair_h = [h0]
    poses = [X.copy()]
    step_us: list[float] = []
    split: list[tuple[float, float, float]] = []
    intervened = 0
    to_goal: int | None = None
    for k in range(steps):
        world.poses = X
        U = controller(world)
        if filt is not None:
            U, rep = filt.certify(X, U)
            fallbacks += int(rep.fallback)
            intervened += int(rep.intervened.sum())
            if rep.timings is not None:
                t = rep.timings
                step_us.append(1e6 * t["total_s"])
                split.append((1e6 * t["distance_s"], 1e6 * (t["assembly_s"] + t["qp_s"]), 1e6 * t["total_s"]))
        lowest = np.inf
        Xn = X
        for s in range(1, check_substeps + 1):
            Xs = np.empty_like(X)
            for d, ix in gidx:
                Xs[ix] = d.step_batch(X[ix], U[ix, : d.input_dim], dt * s / check_substeps)
            hs, ins = h_at(Xs)
            lowest = min(lowest, float(hs.min()))
            events += int(np.sum(ins & ~contact))
            contact = ins
            Xn = Xs
        in_contact += int(contact.any())
        X = Xn
        if to_goal is None and np.all(np.linalg.norm(X[:, :2] - layout.goals, axis=1) <= goal_tol):
            to_goal = k + 1
        min_h[k] = lowest
        pair_h.append(hs)
        poses.append(X.copy())
    reached = np.linalg.norm(X[:, :2] - layout.goals, axis=1) <= goal_tol
    return Rollout(min_h, np.array(pair_h), np.array(poses), events, in_contact, fallbacks, reached,
                   intervened / max(steps * n, 1), to_goal, step_us, split)
