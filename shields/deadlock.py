"""Deadlock resolution for the safety filter: stalled agents detour, and agents give way by priority.

A CBF-QP only projects the nominal input onto the safe set. Where the nominal inputs of several agents
push into each other (a symmetric swap through a common centre, two robots meeting in a doorway) or into
an obstacle straight ahead, the projection is close to the stop input and the closed loop sits in an
equilibrium that is safe but never reaches the goals. :class:`DeadlockResolver` changes only what the QP is
asked for -- the nominal input of the agents that are stalled, and the weights of its cost -- never its
rows, so every certificate of :mod:`shields.sampled` (and of the other formulations) holds unchanged: the
safe input is still the projection onto the same safe set, of another point, in another metric.

Per world and step (the shield calls :meth:`DeadlockResolver.adjust` before the filter and
:meth:`DeadlockResolver.observe` after it):

1. **Stall detection.** After every step, the fraction of its nominal motion an agent got,
   ``r = <u_safe, u_nom> / <u_nom, u_nom>`` in inputs normalised by their bounds (1 when the filter left
   the input alone, 0 when it stopped the agent, negative when it pushed it back), is averaged over
   ``window`` steps (an exponential average of time constant ``window``). An agent whose average falls
   below ``stall_ratio`` while it is not at its goal, and whose intended direction of motion is blocked
   -- some body within ``block_distance`` of it lies in that direction (cosine of the angle between the
   intended direction and the direction of separation at least ``block_cos``) -- starts a detour.
2. **Detour** (at most ``max_detour`` steps; it ends after ``min_detour`` steps once the intended direction
   is free): the agent is asked to move along the *right-hand tangent* of the body that blocks its
   intended direction most squarely (the direction of separation turned by -90 degrees, so the blocker is
   kept on the left), slightly away from it when it is another agent (``retreat``); if that tangent is
   blocked in turn (a corner, a crowd), its right-hand tangent is taken, up to ``corner_turns`` times.
   The same rule for everyone turns a symmetric jam into a roundabout. Integrators move along the detour
   direction at ``speed`` times the speed their input box allows in every direction, keeping their
   nominal turn rate; unicycles turn towards it (or towards its opposite, to reverse) at ``turn_gain`` per
   radian and drive only once within ``align`` of it -- while they turn in place, the QP may back them up
   to make room for the turn.
3. **Priorities.** The QP's cost becomes ``sum_i w_i ||u_i - u_nominal_i||^2``: agents that have not
   reached their goal get weights falling by the factor ``priority`` per rank, by index (floored at
   ``min_weight``), and agents that have reached it once get ``arrived_weight`` (kept for the episode, so
   that being nudged off its goal does not make an agent push back). Where two agents' rows conflict, the
   one of lower weight takes the larger share of the correction: it gives way.

Agents that are not stalled keep their nominal input; the weights only matter where rows couple agents.
The intended direction of an agent is its nominal velocity (integrators: the commanded velocity;
unicycles: the heading, reversed when the nominal speed is negative), or the direction to its goal when
its nominal input hardly moves it. Models other than :class:`~convex_nav.dynamics.Integrator` and
:class:`~convex_nav.dynamics.Unicycle` are weighted but never detoured.

Everything is stored per world (axis 0), so one resolver serves a single environment (B = 1) and the
vector environment (B worlds) alike; :meth:`DeadlockResolver.reset` forgets chosen worlds' episodes.
"""

from __future__ import annotations

import dataclasses
import numbers
from collections.abc import Sequence
from dataclasses import dataclass, fields
from typing import Any

import numpy as np
from numpy.typing import NDArray

from convex_nav.dynamics import Integrator, Unicycle, wrap_angle
from shields._deadlock import observe_progress, priority_weights, stall_start
from shields.ncbf import correction

Array = NDArray[np.float64]

__all__ = ["DeadlockConfig", "DeadlockResolver", "Contacts", "resolved_certify"]

Contacts = tuple[NDArray[np.int64], Array, Array]
"""One world's enforced pairs at the last step: ``(pairs (P, 2), signed distance (P,), direction (P, 2))`` as
in :class:`shields.ncbf.ShieldReport` (``pairs``, ``pair_distance``, ``pair_direction``)."""

_INTEGRATOR, _UNICYCLE, _OTHER = 0, 1, 2


@dataclass(frozen=True)
class DeadlockConfig:
    """Parameters of :class:`DeadlockResolver` (module docstring)."""

    window: int = 10
    """Time constant (steps) of the averaged fraction of nominal motion an agent gets."""
    stall_ratio: float = 0.3
    """An agent whose averaged fraction falls below this, away from its goal and blocked, is stalled."""
    max_detour: int = 60
    """Longest detour (steps)."""
    min_detour: int = 10
    """Shortest detour (steps): a detour ends once this many steps have passed and the way is free."""
    block_distance: float = 1.0
    """Bodies within this signed distance (m) can block an agent."""
    block_cos: float = 0.3
    """A body blocks a direction when the cosine between it and the direction of separation is at least this."""
    retreat: float = 0.2
    """Detouring around another agent: the weight of the component away from it (the tangent has weight 1)."""
    speed: float = 0.8
    """Detour speed as a fraction of the speed the input box allows in every direction (integrators) or of the
    top forward speed (unicycles)."""
    priority: float = 0.5
    """Ratio of the cost weights of consecutive ranks (1: no priorities)."""
    min_weight: float = 1e-4
    """Smallest cost weight."""
    arrived_weight: float | None = 0.05
    """The cost weight of agents that have reached their goal (None: by rank, after the others). Small enough
    that an arrived agent makes way, large enough that it is not swept along far from its goal."""
    turn_gain: float = 2.0
    """Unicycles: turn rate (rad/s) per radian between the heading and the detour direction."""
    align: float = 0.35
    """Unicycles drive along the detour direction only once their heading is within this angle (rad) of it."""
    corner_turns: int = 3
    """How many times a blocked detour direction is turned again (corners, crowds)."""
    unicycle_goal: bool = True
    """A unicycle's intended direction is the direction to its goal when the goal is known (its heading is
    where it goes, not where it wants to go)."""
    obstacles: bool = False
    """Static obstacles block and are detoured around too (False: only other agents; for nominal controllers
    that plan around the obstacles themselves, such as :class:`agents.navigation.Navigator`)."""

    def __post_init__(self) -> None:
        for name, low in (("window", 1), ("max_detour", 1), ("min_detour", 0), ("corner_turns", 1)):
            v = getattr(self, name)
            if isinstance(v, bool) or not isinstance(v, numbers.Integral) or v < low:
                raise ValueError(f"{name}: must be an integer >= {low}, got {v!r}")
            object.__setattr__(self, name, int(v))
        if self.min_detour > self.max_detour:
            raise ValueError(f"min_detour: must be at most max_detour ({self.max_detour}), got {self.min_detour}")
        for name, lo, hi in (("stall_ratio", 0.0, 1.0), ("block_cos", -1.0, 1.0), ("speed", 0.0, 1.0),
                             ("priority", 0.0, 1.0), ("min_weight", 0.0, 1.0)):
            v = getattr(self, name)
            if isinstance(v, bool) or not isinstance(v, numbers.Real) or not lo <= float(v) <= hi:
                raise ValueError(f"{name}: must be a number in [{lo:g}, {hi:g}], got {v!r}")
            object.__setattr__(self, name, float(v))
        if not isinstance(self.obstacles, (bool, np.bool_)):
            raise ValueError(f"obstacles: must be True or False, got {self.obstacles!r}")
        object.__setattr__(self, "obstacles", bool(self.obstacles))
        if self.arrived_weight is not None:
            v = self.arrived_weight
            if isinstance(v, bool) or not isinstance(v, numbers.Real) or not 0.0 < float(v) <= 1.0:
                raise ValueError(f"arrived_weight: must be a number in (0, 1] or None, got {v!r}")
            object.__setattr__(self, "arrived_weight", float(v))
        if self.priority <= 0.0 or self.min_weight <= 0.0:
            raise ValueError("priority, min_weight: must be > 0 (the QP's cost weights must be positive)")
        for name in ("block_distance", "retreat", "turn_gain", "align"):
            v = getattr(self, name)
            if isinstance(v, bool) or not isinstance(v, numbers.Real) or not np.isfinite(v) or v < 0:
                raise ValueError(f"{name}: must be a finite number >= 0, got {v!r}")
            object.__setattr__(self, name, float(v))

    @classmethod
    def from_option(cls, value: Any) -> DeadlockConfig | None:
        """The shields' ``deadlock`` option: True (the defaults), False / None (off), a DeadlockConfig, or a
        dict of its fields; anything else is a ``ValueError`` naming the option."""
        if value is None or value is False:
            return None
        if value is True:
            return cls()
        if isinstance(value, cls):
            return value
        if isinstance(value, dict):
            valid = {f.name for f in fields(cls)}
            bad = sorted(set(value) - valid)
            if bad:
                raise ValueError(f"deadlock: unknown field(s) {bad}; valid: {sorted(valid)}")
            return cls(**value)
        raise ValueError(f"deadlock: expected True, False, a DeadlockConfig or a dict of its fields, got {value!r}")


class DeadlockResolver:
    """Stall detection, detours and priorities for B worlds of the same agents (module docstring)."""

    def __init__(self, dynamics: Sequence[Any], config: DeadlockConfig | None = None, num_worlds: int = 1):
        self.config = config or DeadlockConfig()
        if isinstance(num_worlds, bool) or not isinstance(num_worlds, numbers.Integral) or num_worlds < 1:
            raise ValueError(f"num_worlds: must be an integer >= 1, got {num_worlds!r}")
        self.dynamics = tuple(dynamics)
        n = len(self.dynamics)
        if n == 0:
            raise ValueError("dynamics: at least one agent is needed")
        self.n, self.num_worlds = n, int(num_worlds)
        self.m_max = max(int(d.input_dim) for d in self.dynamics)
        self.kind = np.array([_INTEGRATOR if isinstance(d, Integrator) else _UNICYCLE if isinstance(d, Unicycle)
                              else _OTHER for d in self.dynamics])
        self.speed_max = np.array([float(d.speed_max) for d in self.dynamics])
        lo = np.zeros((n, self.m_max))
        hi = np.zeros((n, self.m_max))
        for i, d in enumerate(self.dynamics):
            lo[i, : d.input_dim] = d.u_low
            hi[i, : d.input_dim] = d.u_high
        self.u_low, self.u_high = lo, hi
        # the speed available in every direction: integrators' box in (vx, vy), unicycles' forward bound
        self.detour_speed = np.where(self.kind == _INTEGRATOR,
                                     np.min(np.abs(np.stack([lo[:, 0], lo[:, 1], hi[:, 0], hi[:, 1]])), axis=0),
                                     hi[:, 0])
        self._scale = np.where(hi > lo, 2.0 / np.where(hi > lo, hi - lo, 1.0), 0.0)  # inputs onto [-1, 1]
        self._by_rank = np.maximum(self.config.priority ** np.arange(n), self.config.min_weight)
        B = self.num_worlds
        self.progress = np.ones((B, n))
        """Averaged fraction of its nominal motion each agent got (step 1 of the module docstring)."""
        self.detour_left = np.zeros((B, n), np.int64)
        """Steps left of each agent's detour (0: not detouring)."""
        self.detour_age = np.zeros((B, n), np.int64)
        self.reached = np.zeros((B, n), np.bool_)
        """Agents that have been at their goal in this episode (they rank last)."""
        self.detours = np.zeros(B, np.int64)
        """Detours started per world in this episode."""

    # --- state ------------------------------------------------------------------------------------------
    def reset(self, worlds: Any = None) -> None:
        """Forget the episode of every world (``worlds=None``) or of the given world indices."""
        w = slice(None) if worlds is None else np.asarray(worlds, dtype=np.int64)
        self.progress[w] = 1.0
        self.detour_left[w] = 0
        self.detour_age[w] = 0
        self.reached[w] = False
        self.detours[w] = 0

    def load_world(self, w: int, other: DeadlockResolver, w_other: int = 0) -> None:
        """World ``w`` continues from ``other``'s world ``w_other`` (same agents): a replayed episode's state."""
        for name in ("progress", "detour_left", "detour_age", "reached", "detours"):
            getattr(self, name)[w] = getattr(other, name)[w_other]

    @property
    def detouring(self) -> NDArray[np.bool_]:
        """(B, n) agents on a detour."""
        return self.detour_left > 0

    # --- per step -----------------------------------------------------------------------------------------
    def weights(self, at_goal: NDArray[np.bool_] | None = None) -> Array:
        """(B, n) the QP's cost weights by priority (module docstring, step 3)."""
        if at_goal is not None:
            self.reached |= _flags(at_goal, self.reached.shape, "at_goal")
        w = np.empty((self.num_worlds, self.n))
        arrived = self.config.arrived_weight
        priority_weights(self.reached, self._by_rank, -1.0 if arrived is None else arrived, w)
        return w

    def adjust(self, poses: Array, u_nominal: Array, contacts: Sequence[Contacts | None],
               goals: Array | None = None, at_goal: NDArray[np.bool_] | None = None) -> tuple[Array, Array]:
        """The inputs to ask the filter for and its cost weights: ``poses`` (B, n, 3), ``u_nominal`` (B, n,
        m_max), ``contacts`` per world (the last report's pairs, or None before the first step), ``goals``
        (B, n, 2) and ``at_goal`` (B, n) if known. Returns ``(u (B, n, m_max), weights (B, n))``; ``u`` is
        ``u_nominal`` itself (not a copy) when no agent detours."""
        cfg = self.config
        flags = None if at_goal is None else _flags(at_goal, self.progress.shape, "at_goal")  # (checked once)
        weights = self.weights(flags)
        idle = self.reached if flags is None else flags
        started = np.empty((self.num_worlds, self.n), np.bool_)
        # (at the goal nothing stalls: an idle agent's detour ends, a fresh start when nudged off it)
        if not stall_start(self.progress, self.detour_left, idle, self.kind == _OTHER, cfg.stall_ratio, started):
            return u_nominal, weights
        active = started | (self.detour_left > 0)
        U = u_nominal.copy()
        by_agent: dict[int, tuple[NDArray[np.int64], NDArray[np.int64]]] = {}
        for b, i in zip(*(ix.tolist() for ix in np.nonzero(active))):
            c = contacts[b] if b < len(contacts) else None
            if c is None:
                continue
            if b not in by_agent:
                by_agent[b] = self._pairs_by_agent(c[0])
            order, start = by_agent[b]
            self._detour(b, i, poses[b], U, c, order[start[i]: start[i + 1]],
                         None if goals is None else goals[b, i], bool(started[b, i]))
        return U, weights

    def _pairs_by_agent(self, pairs: NDArray[np.int64]) -> tuple[NDArray[np.int64], NDArray[np.int64]]:
        """The pairs of each agent, in pair order: agent i's are ``order[start[i]:start[i + 1]]`` (one sort
        per world, so that a crowd's detours cost O(pairs), not O(agents x pairs))."""
        P = pairs.shape[0]
        ends = pairs.T.ravel()  # first bodies, then second bodies
        idx = np.tile(np.arange(P), 2)
        order = np.lexsort((idx, ends))
        start = np.searchsorted(ends[order], np.arange(self.n + 1))
        return idx[order], start

    def observe(self, u_asked: Array, u_safe: Array) -> None:
        """After the filter: update each agent's averaged fraction of nominal motion (``u_asked`` (B, n, m_max)
        is what :meth:`adjust` returned, ``u_safe`` what the filter gave)."""
        shape = (*self.progress.shape, self.m_max)
        a = np.ascontiguousarray(u_asked, dtype=np.float64)
        s = np.ascontiguousarray(u_safe, dtype=np.float64)
        for name, x in (("u_asked", a), ("u_safe", s)):
            if x.shape != shape:
                raise ValueError(f"{name}: expected shape {shape} (worlds, agents, padded inputs), got {x.shape}")
        observe_progress(a, s, self._scale, self.progress, float(self.config.window))

    # --- one agent's detour ---------------------------------------------------------------------------------
    def _intent(self, i: int, x: Array, u: Array, goal: Array | None) -> Array:
        """Unit direction agent ``i`` means to move in (module docstring)."""
        small = 1e-2 * self.speed_max[i]
        if self.kind[i] == _INTEGRATOR and np.hypot(u[0], u[1]) > small:
            return u[:2] / np.hypot(u[0], u[1])
        if self.kind[i] == _UNICYCLE and abs(u[0]) > small and (goal is None or not self.config.unicycle_goal):
            return np.sign(u[0]) * np.array([np.cos(x[2]), np.sin(x[2])])
        if goal is not None and np.any(goal != x[:2]):
            e = goal - x[:2]
            return e / np.hypot(*e)
        return np.array([np.cos(x[2]), np.sin(x[2])])

    def _detour(self, b: int, i: int, X: Array, U: Array, contacts: Contacts, own: NDArray[np.int64],
                goal: Array | None, start: bool) -> None:
        """Agent i's detour in world b; ``own`` lists its pairs among the ``contacts``, in pair order."""
        cfg = self.config
        pairs, dist, direction = (a[own] for a in contacts)
        mine = dist <= cfg.block_distance
        if not cfg.obstacles:
            mine &= pairs[:, 1] < self.n
        other = np.where(pairs[mine, 0] == i, pairs[mine, 1], pairs[mine, 0])
        normal = np.where((pairs[mine, 0] == i)[:, None], direction[mine], -direction[mine])  # towards the other
        unit = np.hypot(normal[:, 0], normal[:, 1]) > 0.5  # (a continuous-time formulation leaves overlapping
        other, normal = other[unit], normal[unit]         # pairs without a direction: zero)
        intent = self._intent(i, X[i], U[b, i], goal)
        blocked = bool(np.any(normal @ intent >= cfg.block_cos))
        if start:
            if not blocked:
                return
            self.detour_left[b, i] = cfg.max_detour
            self.detour_age[b, i] = 0
            self.detours[b] += 1
        self.detour_age[b, i] += 1
        self.detour_left[b, i] -= 1
        if (not blocked and self.detour_age[b, i] >= cfg.min_detour) or self.detour_left[b, i] <= 0:
            self.detour_left[b, i] = 0
            self.progress[b, i] = 1.0  # a fresh start: the stall must be seen again
            return
        d = intent
        for _ in range(cfg.corner_turns):
            cos = normal @ d
            k = int(np.argmax(cos)) if cos.size else -1
            if k < 0 or cos[k] < cfg.block_cos:
                break
            nk = normal[k]
            d = np.array([nk[1], -nk[0]])  # the right-hand tangent: the blocker stays on the left
            if other[k] < self.n:
                d = d - cfg.retreat * nk
            d = d / np.hypot(*d)
        speed = cfg.speed * self.detour_speed[i]
        if self.kind[i] == _INTEGRATOR:
            U[b, i, :2] = speed * d
            U[b, i] = np.minimum(np.maximum(U[b, i], self.u_low[i]), self.u_high[i])
        else:  # unicycle: turn towards d or, reversing, towards -d
            a = float(wrap_angle(np.arctan2(d[1], d[0]) - X[i, 2]))
            turn = a if abs(a) <= np.pi / 2 else float(wrap_angle(a - np.pi))
            U[b, i, 0] = speed * np.cos(a) if abs(turn) < cfg.align else 0.0
            U[b, i, 1] = cfg.turn_gain * turn
            U[b, i] = np.minimum(np.maximum(U[b, i], self.u_low[i]), self.u_high[i])


def _flags(x: Any, shape: tuple[int, ...], name: str) -> NDArray[np.bool_]:
    """``x`` as C-contiguous writable booleans of ``shape`` (B, n) -- ``x`` of that shape, or one world's (n,)
    flags when B = 1 -- else a ``ValueError`` naming ``name`` (the kernels read exactly ``shape``)."""
    if type(x) is np.ndarray and x.dtype == np.bool_ and x.shape == shape and x.flags.c_contiguous \
            and x.flags.writeable:
        return x
    a = np.asarray(x)
    if a.dtype != np.bool_ or not (a.shape == shape or (shape[0] == 1 and a.shape == shape[1:])):
        raise ValueError(f"{name}: expected booleans of shape {shape} (worlds, agents), got {a.dtype} of "
                         f"shape {a.shape}")
    return np.array(a.reshape(shape), dtype=np.bool_, order="C")  # (a copy: writable, as the kernels take it)


def resolved_certify(resolver: DeadlockResolver, certify: Any, poses: Array, u_nominal: Array,
                     contacts: Sequence[Contacts | None], goals: Array | None, at_goal: NDArray[np.bool_] | None,
                     batched: bool = True) -> tuple[Array, Any]:
    """One shielded step with deadlock resolution: :meth:`DeadlockResolver.adjust` on the (B, n, ...) arrays,
    ``certify(u_asked, weights)`` (the filter's: batched arrays in, or with ``batched=False`` one world's
    ``(u_safe (n, m), ShieldReport)`` out), :meth:`DeadlockResolver.observe`; the report's ``correction`` and
    ``intervened`` are made those of ``u_nominal`` (what the caller asked for), not of the adjusted input.
    Returns ``(u_safe, report)`` as ``certify`` does."""
    asked, weights = resolver.adjust(poses, u_nominal, contacts, goals, at_goal)
    u_safe, rep = certify(asked, weights)
    resolver.observe(asked, u_safe if batched else u_safe[None])
    if asked is not u_nominal:
        corr, moved = correction(u_nominal if batched else u_nominal[0], u_safe)
        rep = dataclasses.replace(rep, correction=corr, intervened=moved)
    return u_safe, rep
