"""Scripted nominal controllers (not designed with safety in mind; the shield adds it).

All controllers map a world (``env.world`` / :class:`convex_nav.env.World`) to physical inputs
``(n, m_max)``, zero-padded for agents with fewer inputs, dispatching on the agent's dynamics type:

* integrators (eq. (36)): proportional control toward the goal, ``v = k_p (goal - p)`` saturated at the
  input bound, ``omega = -k_theta * theta_err`` toward the goal heading (the paper's P controller);
* unicycles (eq. (37)): the polar-coordinate control-Lyapunov controller of Aicardi et al. (1995):
  with ``rho = |goal - p|`` and ``a = atan2(goal - p) - theta`` (wrapped), ``v = k_rho rho cos a``,
  ``omega = k_a a + k_rho sin a cos a``; ``V = (rho^2 + a^2)/2`` decreases along the closed loop;
* :class:`StraightLine`: full speed straight at the goal, through everyone (the adversarial nominal of
  the safety tests);
* :class:`Swirl`: another controller aimed to the right of the goal until close to it (breaks the
  symmetric deadlocks of swaps through a common centre); :class:`ViaPoints`: through via points.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np
from numpy.typing import NDArray

from convex_nav.dynamics import Integrator, Unicycle, wrap_angle

Array = NDArray[np.float64]

__all__ = ["Proportional", "StraightLine", "Swirl", "nominal_inputs"]


def _bounds(dyn: Any) -> tuple[Array, Array]:
    return np.asarray(dyn.u_low, float), np.asarray(dyn.u_high, float)


@dataclass(frozen=True)
class Proportional:
    """The paper's nominal controllers: P control for integrators, polar CLF for unicycles."""

    k_p: float = 1.0
    k_theta: float = 1.0
    k_rho: float = 0.6
    k_alpha: float = 1.5
    goal_tol: float = 1e-3

    def integrator(self, x: Array, goal: Array, dyn: Integrator, heading: float | None) -> Array:
        lo, hi = _bounds(dyn)
        v = self.k_p * (goal - x[:2])
        vmax = min(hi[0], hi[1])
        sp = float(np.linalg.norm(v))
        if sp > vmax:
            v *= vmax / sp
        w = 0.0 if heading is None else -self.k_theta * float(wrap_angle(x[2] - heading))
        return np.clip(np.array([v[0], v[1], w]), lo, hi)

    def unicycle(self, x: Array, goal: Array, dyn: Unicycle) -> Array:
        lo, hi = _bounds(dyn)
        e = goal - x[:2]
        rho = float(np.linalg.norm(e))
        if rho < self.goal_tol:
            return np.zeros(2)
        a = float(wrap_angle(np.arctan2(e[1], e[0]) - x[2]))
        v = self.k_rho * rho * np.cos(a)
        w = self.k_alpha * a + self.k_rho * np.sin(a) * np.cos(a)
        return np.clip(np.array([v, w]), lo, hi)

    def __call__(self, world: Any) -> Array:
        return nominal_inputs(world, self)


@dataclass(frozen=True)
class StraightLine(Proportional):
    """Full speed straight at the goal (slowing only in the last metre), ignoring everyone."""

    def integrator(self, x: Array, goal: Array, dyn: Integrator, heading: float | None) -> Array:
        lo, hi = _bounds(dyn)
        e = goal - x[:2]
        dist = float(np.linalg.norm(e))
        vmax = min(hi[0], hi[1])
        v = e / dist * vmax * min(1.0, dist) if dist > 0 else np.zeros(2)
        return np.clip(np.array([v[0], v[1], 0.0]), lo, hi)


def nominal_inputs(world: Any, controller: Proportional) -> Array:
    """Inputs (n, m_max) of ``controller`` for every agent of ``world``."""
    n = len(world.agents)
    m_max = max(d.input_dim for d in world.dynamics)
    U = np.zeros((n, m_max))
    headings = getattr(world, "goal_headings", None)
    for i, dyn in enumerate(world.dynamics):
        x = world.poses[i]
        goal = world.goals[i]
        if isinstance(dyn, Unicycle):
            U[i, :2] = controller.unicycle(x, goal, dyn)
        elif isinstance(dyn, Integrator):
            hd = None if headings is None else float(headings[i])
            U[i, :3] = controller.integrator(x, goal, dyn, hd)
        else:
            raise ValueError(f"world.dynamics[{i}]: no nominal controller for {type(dyn).__name__}")
    return U


class ViaPoints:
    """Steer each agent through its via points (e.g. a doorway) before its goal, with ``base``.

    ``via[i]`` is a list of (x, y) points for agent i; an agent moves on to its next point once within
    ``tol`` of the current one. Stateful: call :meth:`reset` at the start of every episode.
    """

    def __init__(self, via: dict[int, list[tuple[float, float]]], base: Proportional | None = None,
                 tol: float = 0.3):
        self.via = {int(k): [np.asarray(p, dtype=np.float64) for p in v] for k, v in via.items()}
        self.base = base or Proportional()
        self.tol = float(tol)
        self.reset()

    def reset(self) -> None:
        self._next = {k: 0 for k in self.via}

    def __call__(self, world: Any) -> Array:
        goals = np.array(world.goals, dtype=np.float64, copy=True)
        for i, pts in self.via.items():
            if i >= len(goals):
                continue
            k = self._next[i]
            while k < len(pts) and np.linalg.norm(world.poses[i, :2] - pts[k]) <= self.tol:
                k += 1
            self._next[i] = k
            if k < len(pts):
                goals[i] = pts[k]
        view = _GoalView(world, goals)
        return nominal_inputs(view, self.base)


@dataclass(frozen=True)
class Swirl:
    """``base`` aimed at the goal turned clockwise by ``angle`` (rad) while farther than ``near`` (m) from
    it: every robot keeps to its right, which breaks the symmetric deadlocks of swaps through a common
    centre (a CBF-QP only projects; it does not plan around a jam)."""

    base: Proportional = Proportional()
    angle: float = 0.6
    near: float = 1.5

    def __call__(self, world: Any) -> Array:
        goals = np.array(world.goals, dtype=np.float64, copy=True)
        d = goals - world.poses[:, :2]
        far = np.linalg.norm(d, axis=1) > self.near
        c, s = np.cos(-self.angle), np.sin(-self.angle)
        turned = d @ np.array([[c, s], [-s, c]])
        goals[far] = world.poses[far, :2] + turned[far]
        return nominal_inputs(_GoalView(world, goals), self.base)


class _GoalView:
    def __init__(self, world: Any, goals: Array):
        self._w = world
        self.goals = goals

    def __getattr__(self, name: str) -> Any:
        return getattr(self._w, name)
