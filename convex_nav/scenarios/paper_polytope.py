"""The paper's Fig. 1a: five different polygonal robots in the same ellipse swap as Fig. 1b.

Robots 1..5 (``agent_0`` .. ``agent_4``): a triangle, a rectangle, a pentagon, a trapezoid and an
elongated hexagon. Robots 1-3 are integrators (eq. (36)), Robots 4-5 unicycles (eq. (37)).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import ClassVar

import numpy as np

from convex_nav.dynamics import Integrator, Unicycle
from convex_nav.geometry import ConvexPolygon
from convex_nav.scenarios._base import (
    AgentSpec,
    Layout,
    Scenario,
    ellipse_swap,
    main,
    option_nonnegative,
    option_positive,
)

__all__ = ["PaperPolytope"]


@dataclass(frozen=True)
class PaperPolytope(Scenario):
    """Fig. 1a of the paper: the swap of Fig. 1b with polygon robots."""

    semi_major: float = 15.0
    """Semi-major axis (m) of the ellipse the robots start on."""
    semi_minor: float = 7.5
    """Semi-minor axis (m)."""
    start_jitter: float = 0.0
    """Random offset (rad, uniform in +-start_jitter) of each robot's angle on the ellipse."""
    v_max: float = 2.0
    """Speed bound (m/s) of every robot."""
    omega_max: float = 1.0
    """Angular speed bound (rad/s) of every robot."""

    name: ClassVar[str] = "paper_polytope"

    def __post_init__(self) -> None:
        for f in ("semi_major", "semi_minor", "v_max", "omega_max"):
            object.__setattr__(self, f, option_positive(getattr(self, f), f))
        object.__setattr__(self, "start_jitter", option_nonnegative(self.start_jitter, "start_jitter"))

    def _agents(self) -> list[AgentSpec]:
        integ = Integrator(v_max=self.v_max, omega_max=self.omega_max)
        uni = Unicycle(v_max=self.v_max, omega_max=self.omega_max)
        hexagon = ConvexPolygon.regular(6, 1.0).vertices * np.array([1.6, 0.8])
        trapezoid = np.array([[-1.3, -0.6], [1.3, -0.6], [0.6, 0.6], [-0.6, 0.6]])
        return [
            AgentSpec(ConvexPolygon.regular(3, 1.3), integ),
            AgentSpec(ConvexPolygon.rectangle(2.4, 1.0), integ),
            AgentSpec(ConvexPolygon.regular(5, 1.1, phase=np.pi / 2), integ),
            AgentSpec(ConvexPolygon(trapezoid), uni),
            AgentSpec(ConvexPolygon(hexagon), uni),
        ]

    def sample(self, rng: np.random.Generator) -> Layout:
        phase = rng.uniform(-self.start_jitter, self.start_jitter, 5) if self.start_jitter > 0 else 0.0
        starts, goals = ellipse_swap(5, self.semi_major, self.semi_minor, phase)
        return Layout(starts=starts, goals=goals)

    @property
    def extent(self) -> float:
        return max(self.semi_major, self.semi_minor) + 3.0


if __name__ == "__main__":
    main(PaperPolytope.name)
