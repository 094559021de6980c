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
from convex_nav.scenarios._base import AgentSpec, EllipseSwap

__all__ = ["PaperPolytope"]


@dataclass(frozen=True)
class PaperPolytope(EllipseSwap):
    """Fig. 1a of the paper: the swap of Fig. 1b with polygon robots."""

    name: ClassVar[str] = "paper_polytope"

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


if __name__ == "__main__":
    from convex_nav.env_v0 import preview_main

    preview_main(PaperPolytope.name)
