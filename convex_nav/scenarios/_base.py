"""Declarative scenario specs: the agents (shape + dynamics), the obstacles, start/goal sampling.

A scenario is a frozen dataclass whose fields are its options (validated in ``__post_init__``, a bad
value raises ``ValueError`` naming the option). It describes:

* :attr:`Scenario.agents` -- one :class:`AgentSpec` per robot, fixed for the scenario's lifetime (the
  environment's spaces and the shield's shape set depend on it);
* :meth:`Scenario.sample` -- one episode's :class:`Layout` (starts, goals, obstacles) drawn from the
  ``np.random.Generator`` the environment was reset with;
* :attr:`Scenario.extent` -- the half-width (m) of the square where things happen, used to normalise
  observations and to frame renderings.

Overlap of starts or goals is checked exactly by :func:`check_layout` (the environment calls it at
every reset).
"""

from __future__ import annotations

from abc import ABC, abstractmethod
from dataclasses import dataclass, field
from functools import cached_property
from typing import ClassVar

import numpy as np
from numpy.typing import NDArray

from convex_nav.dynamics import Dynamics
from convex_nav.geometry import ConvexPolygon, Shape
from convex_nav.validation import option_nonnegative, option_positive

Array = NDArray[np.float64]

__all__ = [
    "AgentSpec",
    "EllipseSwap",
    "Layout",
    "Scenario",
    "check_layout",
    "ellipse_swap",
    "heading_towards",
]


@dataclass(frozen=True)
class AgentSpec:
    """One robot: its body-frame shape and its dynamics."""

    shape: Shape
    dynamics: Dynamics


@dataclass(frozen=True)
class Layout:
    """One episode's draw of a scenario.

    ``starts`` (n, 3) poses; ``goals`` (n, 2) positions; ``goal_headings`` (n,) or ``None`` when any
    final heading will do; ``obstacles`` static polygons at ``obstacle_poses`` (m, 3).
    """

    starts: Array
    goals: Array
    goal_headings: Array | None = None
    obstacles: tuple[ConvexPolygon, ...] = ()
    obstacle_poses: Array = field(default_factory=lambda: np.zeros((0, 3)))

    def __post_init__(self) -> None:
        n = len(self.starts)
        m = len(self.obstacles)
        want: dict[str, tuple[int, ...]] = {"starts": (n, 3), "goals": (n, 2), "obstacle_poses": (m, 3)}
        if self.goal_headings is not None:
            want["goal_headings"] = (n,)
        arrays: dict[str, Array] = {}
        for name, shape in want.items():
            try:
                arr = np.array(getattr(self, name), dtype=np.float64)
            except (TypeError, ValueError):
                raise ValueError(f"{name}: cannot be read as a float array") from None
            if m == 0 and name == "obstacle_poses" and arr.size == 0:
                arr = arr.reshape(0, 3)
            if arr.shape != shape:
                raise ValueError(f"{name}: expected shape {shape}, got {arr.shape}")
            arrays[name] = arr
        for name, arr in arrays.items():
            if not np.all(np.isfinite(arr)):
                raise ValueError(f"{name}: contains NaN or inf")
            arr.setflags(write=False)
            object.__setattr__(self, name, arr)
        object.__setattr__(self, "obstacles", tuple(self.obstacles))
        for k, ob in enumerate(self.obstacles):
            if not isinstance(ob, ConvexPolygon):
                raise ValueError(f"obstacles[{k}]: static obstacles are ConvexPolygon, got {type(ob).__name__}")  # noqa: TRY004


@dataclass(frozen=True)
class Scenario(ABC):
    """Base of the scenario specs (one per file in this package, registered in ``__init__``)."""

    name: ClassVar[str]
    """Registry key; equals the module's file name."""

    @cached_property
    def agents(self) -> tuple[AgentSpec, ...]:
        """The robots, in agent order."""
        return tuple(self._agents())

    @abstractmethod
    def _agents(self) -> list[AgentSpec]:
        """Build the robots (called once)."""

    @abstractmethod
    def sample(self, rng: np.random.Generator) -> Layout:
        """One episode's starts, goals and obstacles."""

    @property
    @abstractmethod
    def extent(self) -> float:
        """Half-width (m) of the square region the scenario lives in."""

    @property
    def num_agents(self) -> int:
        return len(self.agents)


def ellipse_swap(n: int, semi_major: float, semi_minor: float, phase: Array | float = 0.0) -> tuple[Array, Array]:
    """Starts on an ellipse at angles ``2 pi k / n + phase`` (counter-clockwise from the +x axis),
    facing their goals, which are diametrically opposite (paper Sec. VIII-A)."""
    t = 2.0 * np.pi * np.arange(n) / n + phase
    xy = np.stack([semi_major * np.cos(t), semi_minor * np.sin(t)], axis=1)
    goals = -xy
    starts = np.column_stack([xy, heading_towards(xy, goals)])
    return starts, goals


def heading_towards(starts: Array, goals: Array) -> Array:
    """Headings pointing from each start position to its goal."""
    d = np.asarray(goals, dtype=float) - np.asarray(starts, dtype=float)[:, :2]
    return np.arctan2(d[:, 1], d[:, 0])


def check_layout(scenario: Scenario, layout: Layout, agent_names: list[str] | None = None) -> None:
    """Raise ``ValueError`` if two starts, two goals, or a start or goal and an obstacle overlap.

    Exact: pairs whose bounding discs overlap go to the distance core (touching counts as overlap).
    At a goal a robot is placed with its goal heading, or its start heading when there is none.
    """
    from convex_nav.distance import min_distance

    specs = scenario.agents
    n = len(specs)
    names = agent_names or [f"agent_{i}" for i in range(n)]
    if layout.starts.shape[0] != n:
        raise ValueError(f"scenario {scenario.name!r}: {layout.starts.shape[0]} starts for {n} agents")
    shapes = [s.shape for s in specs]
    radii = np.array([s.bounding_radius for s in shapes])
    goal_poses = np.column_stack(
        [layout.goals, layout.starts[:, 2] if layout.goal_headings is None else layout.goal_headings]
    )
    obs_r = np.array([o.bounding_radius for o in layout.obstacles])
    for label, poses in (("starts", layout.starts), ("goals", goal_poses)):
        for i in range(n):
            for j in range(i + 1, n):
                if np.hypot(*(poses[i, :2] - poses[j, :2])) > radii[i] + radii[j]:
                    continue
                if min_distance(shapes[i], poses[i], shapes[j], poses[j]).intersecting:
                    raise ValueError(
                        f"scenario {scenario.name!r}: the {label} of {names[i]} and {names[j]} overlap "
                        f"(at {poses[i, :2].round(3).tolist()} and {poses[j, :2].round(3).tolist()})"
                    )
            for k, ob in enumerate(layout.obstacles):
                op = layout.obstacle_poses[k]
                if np.hypot(*(poses[i, :2] - op[:2])) > radii[i] + obs_r[k]:
                    continue
                if min_distance(shapes[i], poses[i], ob, op).intersecting:
                    which = "start" if label == "starts" else "goal"
                    raise ValueError(
                        f"scenario {scenario.name!r}: the {which} of {names[i]} overlaps obstacle {k}"
                    )


@dataclass(frozen=True)
class EllipseSwap(Scenario):
    """The paper's swap (Sec. VIII-A): five robots start counter-clockwise on an ellipse and go to the
    diametrically opposite point. Subclasses give the robots (Fig. 1a polygons, Fig. 1b strictly convex)."""

    semi_major: float = 15.0
    """Semi-major axis (m) of the ellipse the robots start on."""
    semi_minor: float = 7.5
    """Semi-minor axis (m)."""
    start_jitter: float = 0.0
    """Random offset (rad, uniform in +-start_jitter) of each robot's angle on the ellipse; 0 = paper."""
    v_max: float = 2.0
    """Speed bound (m/s) of every robot."""
    omega_max: float = 1.0
    """Angular speed bound (rad/s) of every robot."""

    def __post_init__(self) -> None:
        for f in ("semi_major", "semi_minor", "v_max", "omega_max"):
            object.__setattr__(self, f, option_positive(getattr(self, f), f))
        object.__setattr__(self, "start_jitter", option_nonnegative(self.start_jitter, "start_jitter"))

    def sample(self, rng: np.random.Generator) -> Layout:
        """The paper's layout; with ``start_jitter`` the phases are drawn again (up to 100 times) while two
        jittered starts or goals overlap, so a large jitter never fails at reset."""
        n = len(self.agents)
        if self.start_jitter <= 0:
            starts, goals = ellipse_swap(n, self.semi_major, self.semi_minor, 0.0)
            return Layout(starts=starts, goals=goals)
        for _ in range(100):
            phase = rng.uniform(-self.start_jitter, self.start_jitter, n)
            starts, goals = ellipse_swap(n, self.semi_major, self.semi_minor, phase)
            layout = Layout(starts=starts, goals=goals)
            try:
                check_layout(self, layout)
            except ValueError:
                continue
            return layout
        raise ValueError(f"start_jitter: {self.start_jitter} rad gave overlapping starts in 100 draws; use a smaller "
                         "jitter or a larger ellipse")

    @property
    def extent(self) -> float:
        return max(self.semi_major, self.semi_minor) + 3.0
