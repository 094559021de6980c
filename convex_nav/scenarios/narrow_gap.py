"""A wall with a doorway narrower than the robots' bounding discs but wider than the robots.

A room ``[-length, length] x [-half_height, half_height]`` (outer walls when ``enclosed``) is split at
``x = 0`` by a wall with a doorway of width ``gap``. Robot ``agent_0`` is an elongated ellipse
(unicycle), ``agent_1`` an elongated rectangle (integrator); both start with their long axis along
the wall (heading ``pi/2``) on opposite sides, so each must turn to slip through sideways -- a
bounding-disc method sees the doorway as closed. ``gap`` must lie strictly between the robots'
largest true width and their smallest bounding diameter.
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import cached_property
from typing import ClassVar

import numpy as np

from convex_nav.dynamics import Integrator, Unicycle
from convex_nav.geometry import ConvexPolygon, Ellipse
from convex_nav.scenarios._base import AgentSpec, Layout, Scenario
from convex_nav.validation import option_bool, option_count, option_positive

__all__ = ["NarrowGap"]

_ELLIPSE = Ellipse(1.5, 0.4)  # true width 0.8 m, bounding diameter 3.0 m
_BAR = ConvexPolygon.rectangle(2.8, 0.7)  # true width 0.7 m, bounding diameter ~2.89 m
_WIDTHS = (0.8, 0.7)


@dataclass(frozen=True)
class NarrowGap(Scenario):
    """Doorway crossing: the robots must rotate to pass."""

    gap: float = 1.6
    """Doorway width (m), between the widest robot (0.8 m) and the smallest bounding diameter."""
    n_agents: int = 2
    """1 (the ellipse alone) or 2 (ellipse and bar, crossing in opposite directions)."""
    wall_thickness: float = 0.4
    """Thickness (m) of the dividing wall and the outer walls."""
    length: float = 7.0
    """Half-length (m) of the room along x; robots start 1 m inside its ends."""
    half_height: float = 5.0
    """Half-height (m) of the room (the dividing wall spans it)."""
    enclosed: bool = True
    """Add the four outer walls (without them the dividing wall can be walked around)."""

    name: ClassVar[str] = "narrow_gap"

    def __post_init__(self) -> None:
        for f in ("gap", "wall_thickness", "length", "half_height"):
            object.__setattr__(self, f, option_positive(getattr(self, f), f))
        object.__setattr__(self, "n_agents", option_count(self.n_agents, "n_agents", 1, 2))
        object.__setattr__(self, "enclosed", option_bool(self.enclosed, "enclosed"))
        shapes = [s.shape for s in self.agents]
        widest = max(_WIDTHS[: self.n_agents])
        narrowest_disc = min(2.0 * s.bounding_radius for s in shapes)
        if not widest < self.gap < narrowest_disc:
            raise ValueError(
                f"gap: must lie strictly between the widest robot ({widest} m) and the smallest bounding "
                f"diameter ({narrowest_disc:.3f} m), got {self.gap}"
            )
        if self.half_height < 4.0 or self.length < 4.0:
            raise ValueError("half_height, length: the room is too small (need half_height >= 4 and length >= 4)")

    def _agents(self) -> list[AgentSpec]:
        specs = [AgentSpec(_ELLIPSE, Unicycle(v_max=1.5, omega_max=1.0)), AgentSpec(_BAR, Integrator(v_max=1.5, omega_max=1.0))]
        return specs[: self.n_agents]

    @cached_property
    def _walls(self) -> tuple[tuple[ConvexPolygon, ...], np.ndarray]:
        """The wall polygons (built once: the environment reuses its packed shapes when they are the
        same objects) and their poses."""
        t, H, L = self.wall_thickness, self.half_height, self.length
        seg = H - self.gap / 2
        shapes = [ConvexPolygon.rectangle(t, seg), ConvexPolygon.rectangle(t, seg)]
        poses = [[0.0, self.gap / 2 + seg / 2, 0.0], [0.0, -self.gap / 2 - seg / 2, 0.0]]
        if self.enclosed:
            horiz = ConvexPolygon.rectangle(2 * L + 2 * t, t)
            vert = ConvexPolygon.rectangle(t, 2 * H)
            shapes += [horiz, horiz, vert, vert]
            poses += [[0.0, H + t / 2, 0.0], [0.0, -H - t / 2, 0.0], [L + t / 2, 0.0, 0.0], [-L - t / 2, 0.0, 0.0]]
        return tuple(shapes), np.array(poses)

    def sample(self, rng: np.random.Generator) -> Layout:
        x0 = self.length - 2.0
        y0 = min(2.0, self.half_height - 1.6)
        starts = np.array([[-x0, y0, np.pi / 2], [x0, -y0, np.pi / 2]])[: self.n_agents]
        goals = np.array([[x0, y0], [-x0, -y0]])[: self.n_agents]
        shapes, poses = self._walls
        return Layout(starts=starts, goals=goals, obstacles=shapes, obstacle_poses=poses)

    @property
    def extent(self) -> float:
        return max(self.length, self.half_height) + self.wall_thickness + 0.5


if __name__ == "__main__":
    from convex_nav.env_v0 import preview_main

    preview_main(NarrowGap.name)
