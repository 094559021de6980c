"""``n`` robots on a circle swapping to their antipodes, with mixed shapes and dynamics.

Agent ``k`` takes shape ``k mod 8`` of a fixed palette (ellipse, superellipses, polygons, disc
intersections) and alternates integrator (even ``k``) / unicycle (odd ``k``) dynamics. Starts are at
angles ``2 pi k / n + phase``, facing the centre; ``phase`` is drawn at every reset when
``random_rotation`` is set.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import ClassVar

import numpy as np

from convex_nav.dynamics import Integrator, Unicycle
from convex_nav.geometry import ConvexPolygon, DiscIntersection, Ellipse, Shape, Superellipse
from convex_nav.scenarios._base import AgentSpec, Layout, Scenario, ellipse_swap
from convex_nav.validation import option_bool, option_count, option_positive

__all__ = ["CircleSwap"]


def _palette() -> list[Shape]:
    t = np.deg2rad([90.0, 210.0, 330.0])
    return [
        Ellipse(0.9, 0.5),
        Superellipse(0.8, 0.55, 4),
        ConvexPolygon.regular(5, 0.7),
        DiscIntersection(np.array([[0.0, 0.45], [0.0, -0.45]]), np.full(2, 0.85)),
        ConvexPolygon.rectangle(1.4, 0.7),
        Superellipse(1.0, 0.5, 6),
        ConvexPolygon.regular(3, 0.8),
        DiscIntersection(0.45 * np.stack([np.cos(t), np.sin(t)], axis=1), np.full(3, 0.9)),
    ]


@dataclass(frozen=True)
class CircleSwap(Scenario):
    """Antipodal swap on a circle."""

    n_agents: int = 8
    """Number of robots (2..1024)."""
    radius: float | None = None
    """Circle radius (m); ``None`` picks ``max(8, 0.45 n)``, wide enough for any ``n``."""
    random_rotation: bool = True
    """Draw the circle's phase at every reset (else the first robot starts on the +x axis)."""
    v_max: float = 2.0
    """Speed bound (m/s) of every robot."""
    omega_max: float = 1.0
    """Angular speed bound (rad/s) of every robot."""

    name: ClassVar[str] = "circle_swap"

    def __post_init__(self) -> None:
        object.__setattr__(self, "n_agents", option_count(self.n_agents, "n_agents", 2, 1024))
        if self.radius is not None:
            object.__setattr__(self, "radius", option_positive(self.radius, "radius"))
        for f in ("v_max", "omega_max"):
            object.__setattr__(self, f, option_positive(getattr(self, f), f))
        object.__setattr__(self, "random_rotation", option_bool(self.random_rotation, "random_rotation"))

    @property
    def circle_radius(self) -> float:
        """The radius in use (m)."""
        return max(8.0, 0.45 * self.n_agents) if self.radius is None else float(self.radius)

    def _agents(self) -> list[AgentSpec]:
        palette = _palette()
        dyn = (Integrator(v_max=self.v_max, omega_max=self.omega_max), Unicycle(v_max=self.v_max, omega_max=self.omega_max))
        return [AgentSpec(palette[k % len(palette)], dyn[k % 2]) for k in range(self.n_agents)]

    def sample(self, rng: np.random.Generator) -> Layout:
        phase = float(rng.uniform(0.0, 2.0 * np.pi)) if self.random_rotation else 0.0
        r = self.circle_radius
        starts, goals = ellipse_swap(self.n_agents, r, r, phase)
        return Layout(starts=starts, goals=goals)

    @property
    def extent(self) -> float:
        return self.circle_radius + 2.0


if __name__ == "__main__":
    from convex_nav.env_v0 import preview_main

    preview_main(CircleSwap.name)
