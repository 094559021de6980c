"""``n`` robots with random shapes and dynamics among random static polygons.

The robots' shapes and dynamics are drawn once from ``shape_seed`` (they fix the environment's spaces
and the shield's shape set). Obstacles, starts and goals are drawn at every reset from the
environment's generator: obstacles first, then starts, then goals, by rejection on bounding discs
with a clearance ``margin`` -- so starts and goals never overlap each other or an obstacle.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import ClassVar

import numpy as np

from convex_nav.dynamics import Dynamics, Integrator, Unicycle
from convex_nav.geometry import ConvexPolygon, DiscIntersection, Ellipse, Shape, Superellipse
from convex_nav.scenarios._base import AgentSpec, Array, Layout, Scenario
from convex_nav.validation import option_count, option_nonnegative, option_positive

__all__ = ["RandomScenario"]

_MAX_TRIES = 2000


def _affine_polygon(rng: np.random.Generator, radius: float, aspect: float) -> ConvexPolygon:
    k = int(rng.integers(3, 7))
    base = ConvexPolygon.regular(k, radius, phase=float(rng.uniform(0, 2 * np.pi))).vertices
    return ConvexPolygon(base * np.array([1.0, aspect]))  # an affine image of a convex polygon is convex


def _random_shape(rng: np.random.Generator) -> Shape:
    s = float(rng.uniform(0.5, 1.0))
    kind = int(rng.integers(5))
    if kind == 0:
        return Ellipse(s, s * float(rng.uniform(0.4, 1.0)))
    if kind == 1:
        return Superellipse(s, s * float(rng.uniform(0.4, 1.0)), int(rng.choice([4, 6])))
    if kind == 2:
        return _affine_polygon(rng, s, float(rng.uniform(0.5, 1.0)))
    if kind == 3:
        return DiscIntersection(np.array([[0.0, 0.5 * s], [0.0, -0.5 * s]]), np.array([s, s]))
    t = np.deg2rad([90.0, 210.0, 330.0])
    return DiscIntersection(0.5 * s * np.stack([np.cos(t), np.sin(t)], axis=1), np.full(3, s))


@dataclass(frozen=True)
class RandomScenario(Scenario):
    """Random robots and obstacles in a square arena (seeded, feasible starts and goals)."""

    n_agents: int = 6
    """Number of robots (1..1024)."""
    n_obstacles: int = 4
    """Number of static polygon obstacles (0..256)."""
    arena: float | None = None
    """Half-width (m) of the square arena; ``None`` picks ``max(8, 2.5 sqrt(n_agents + n_obstacles))``."""
    shape_seed: int = 0
    """Seed of the robots' shapes and dynamics (fixed for the scenario's lifetime)."""
    margin: float = 0.3
    """Clearance (m) between bounding discs of starts, goals and obstacles."""
    v_max: float = 2.0
    """Speed bound (m/s) of every robot."""
    omega_max: float = 1.0
    """Angular speed bound (rad/s) of every robot."""

    name: ClassVar[str] = "random"

    def __post_init__(self) -> None:
        object.__setattr__(self, "n_agents", option_count(self.n_agents, "n_agents", 1, 1024))
        object.__setattr__(self, "n_obstacles", option_count(self.n_obstacles, "n_obstacles", 0, 256))
        object.__setattr__(self, "shape_seed", option_count(self.shape_seed, "shape_seed", 0, 2**63 - 1))
        if self.arena is not None:
            object.__setattr__(self, "arena", option_positive(self.arena, "arena"))
        object.__setattr__(self, "margin", option_nonnegative(self.margin, "margin"))
        for f in ("v_max", "omega_max"):
            object.__setattr__(self, f, option_positive(getattr(self, f), f))

    @property
    def arena_half_width(self) -> float:
        """The arena half-width in use (m)."""
        if self.arena is not None:
            return float(self.arena)
        return max(8.0, 2.5 * float(np.sqrt(self.n_agents + self.n_obstacles)))

    def _agents(self) -> list[AgentSpec]:
        rng = np.random.default_rng(self.shape_seed)
        dyn: tuple[Dynamics, Dynamics] = (
            Integrator(v_max=self.v_max, omega_max=self.omega_max),
            Unicycle(v_max=self.v_max, omega_max=self.omega_max),
        )
        return [AgentSpec(_random_shape(rng), dyn[int(rng.integers(2))]) for _ in range(self.n_agents)]

    def _place(self, rng: np.random.Generator, radii: Array, fixed: list[tuple[Array, float]], what: str) -> Array:
        A = self.arena_half_width
        n_fixed = len(fixed)
        centres = np.empty((n_fixed + len(radii), 2))  # the bodies placed so far (fixed ones first)
        rad = np.empty(n_fixed + len(radii))
        for k, (q, rq) in enumerate(fixed):
            centres[k], rad[k] = q, rq
        out = np.empty((len(radii), 2))
        for i, r in enumerate(radii):
            lim = A - r
            if lim <= 0:
                raise ValueError(f"arena: {A} m is too small for a body of radius {r:.2f} m")
            k = n_fixed + i
            for _ in range(_MAX_TRIES):
                p = rng.uniform(-lim, lim, 2)
                d = p - centres[:k]
                if (np.hypot(d[:, 0], d[:, 1]) > (r + rad[:k]) + self.margin).all():  # as r + r_k + margin
                    break
            else:
                raise ValueError(
                    f"arena: could not place {what} {i} without overlap after {_MAX_TRIES} tries; "
                    f"enlarge arena (now {A} m) or lower n_agents / n_obstacles / margin"
                )
            centres[k], rad[k] = p, float(r)
            out[i] = p
        return out

    def sample(self, rng: np.random.Generator) -> Layout:
        obstacles = tuple(
            _affine_polygon(rng, float(rng.uniform(0.6, 1.8)), float(rng.uniform(0.4, 1.0)))
            for _ in range(self.n_obstacles)
        )
        orad = np.array([o.bounding_radius for o in obstacles])
        oxy = self._place(rng, orad + 0.5 * self.margin, [], "obstacle")
        opose = np.column_stack([oxy, np.zeros(len(obstacles))])
        fixed = [(oxy[k], float(orad[k])) for k in range(len(obstacles))]
        radii = np.array([a.shape.bounding_radius for a in self.agents])
        sxy = self._place(rng, radii, fixed, "start")
        gxy = self._place(rng, radii, fixed, "goal")
        heading = rng.uniform(-np.pi, np.pi, self.n_agents)
        return Layout(
            starts=np.column_stack([sxy, heading]), goals=gxy, obstacles=obstacles, obstacle_poses=opose
        )

    @property
    def extent(self) -> float:
        return self.arena_half_width


if __name__ == "__main__":
    from convex_nav.env_v0 import preview_main

    preview_main(RandomScenario.name)
