"""The paper's Fig. 1b: five strictly convex robots swapping across an ellipse (Sec. VIII-A).

Robots 1..5 (``agent_0`` .. ``agent_4``) start counter-clockwise on an ellipse with semi-axes 15 m and
7.5 m and go to the diametrically opposite point. Robot 1 is ``(z1/1.5)^4 + z2^4 <= 1``, Robot 5 is
``(z1/2)^6 + z2^6 <= 1``, Robot 4 an ellipse, Robots 2 and 3 intersections of three and two discs.
Robots 1-3 are integrators (eq. (36)), Robots 4-5 unicycles (eq. (37)).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import ClassVar

import numpy as np

from convex_nav.dynamics import Integrator, Unicycle
from convex_nav.geometry import DiscIntersection, Ellipse, Superellipse
from convex_nav.scenarios._base import AgentSpec, EllipseSwap

__all__ = ["PaperConvex"]


def _three_discs() -> DiscIntersection:
    t = np.deg2rad([90.0, 210.0, 330.0])
    return DiscIntersection(0.8 * np.stack([np.cos(t), np.sin(t)], axis=1), np.full(3, 1.6))


@dataclass(frozen=True)
class PaperConvex(EllipseSwap):
    """Fig. 1b of the paper (options keep the paper's values by default)."""

    name: ClassVar[str] = "paper_convex"

    def _agents(self) -> list[AgentSpec]:
        integ = Integrator(v_max=self.v_max, omega_max=self.omega_max)
        uni = Unicycle(v_max=self.v_max, omega_max=self.omega_max)
        return [
            AgentSpec(Superellipse(1.5, 1.0, 4), integ),
            AgentSpec(_three_discs(), integ),
            AgentSpec(DiscIntersection(np.array([[0.0, 0.7], [0.0, -0.7]]), np.full(2, 1.4)), integ),
            AgentSpec(Ellipse(1.6, 0.8), uni),
            AgentSpec(Superellipse(2.0, 1.0, 6), uni),
        ]


if __name__ == "__main__":
    from convex_nav.env_v0 import preview_main

    preview_main(PaperConvex.name)
