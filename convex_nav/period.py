"""A certified lower bound of the signed distance over one held control period.

The environment holds each input constant over ``[t, t + dt]`` and integrates the closed forms of
:mod:`convex_nav.dynamics`. Checking a handful of sub-samples says nothing about the instants between
them; this module bounds them (``docs/sampled-data.md``, section 3):

every point of a body moves at most ``V = |p_dot| + r |theta_dot|`` per unit time (r its bounding radius;
under a held input both speeds are constant for the models here), so the signed distance ``s`` of a pair
(distance apart, minus the penetration depth in overlap) is Lipschitz in time with ``V_a + V_b``, and
with exact values at sub-samples ``t_j``, ``t_{j+1} = t_j + delta``

    min_{[t_j, t_{j+1}]} s >= (s_j + s_{j+1} - (V_a + V_b) delta) / 2.

:func:`world_period_bound` evaluates ``s`` exactly (the distance core) at ``initial`` sub-samples per
period for every pair, and bisects only the sub-intervals whose bound is below ``threshold`` (up to
``max_depth`` times), so a pair that stays clear costs ``initial + 1`` distance calls and a pair that
comes close is resolved finely where it comes close (about two more calls per level of refinement). The result is a lower bound whatever the depth;
the depth only decides how tight it is. It is independent of the shield (it uses neither its rows nor
its bounds), so tests and external audits can check the shield with it.

``h`` in the paper is the squared distance; ``h_lower = max(lower, 0)^2``, and ``lower > 0`` means the pair
does not touch at any instant of the period.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np
from numpy.typing import ArrayLike, NDArray

from convex_nav.distance import DistanceBatch
from convex_nav.geometry import ConvexPolygon, Shape, as_pose

Array = NDArray[np.float64]

__all__ = ["PeriodBound", "period_bound", "world_period_bound"]


@dataclass(frozen=True)
class PeriodBound:
    """Certified lower bounds of the signed distance over one held period, per pair."""

    pairs: NDArray[np.int64]
    """(P, 2) pairs of body indices (agents first, then obstacles)."""
    lower: Array
    """(P,) certified lower bound of the signed distance over the whole period."""
    sampled_min: Array
    """(P,) smallest exactly evaluated signed distance (an upper bound of the true minimum)."""
    evaluations: int
    """Distance evaluations spent (all pairs)."""

    @property
    def h_lower(self) -> Array:
        """Lower bound of the paper's h (squared distance, 0 in contact)."""
        return np.maximum(self.lower, 0.0) ** 2

    @property
    def safe(self) -> NDArray[np.bool_]:
        """The pair does not touch at any instant of the period."""
        return self.lower > 0.0


def _speeds(dynamics: Sequence[Any], poses: Array, inputs: Array) -> tuple[Array, Array]:
    """|p_dot| and |theta_dot| of every agent under its held input (constant over the period)."""
    lin = np.empty(len(dynamics))
    ang = np.empty(len(dynamics))
    for i, d in enumerate(dynamics):
        xd = d.xdot(poses[i], inputs[i, : d.input_dim])
        lin[i] = float(np.hypot(xd[0], xd[1]))
        ang[i] = abs(float(xd[2]))
    return lin, ang


def world_period_bound(shapes: Sequence[Shape], dynamics: Sequence[Any], poses: ArrayLike, inputs: ArrayLike,
                       dt: float, obstacles: Sequence[ConvexPolygon] = (), obstacle_poses: ArrayLike | None = None,
                       pairs: ArrayLike | None = None, threshold: float = 0.0, initial: int = 8,
                       max_depth: int = 40, rel: float = 0.0, max_intervals: int = 1 << 14) -> PeriodBound:
    """Certified lower bounds of the signed distance of ``pairs`` (default: every agent-agent and
    agent-obstacle pair) while every agent holds its input for ``dt`` seconds (module docstring).

    ``poses`` (n, 3) at the start of the period, ``inputs`` (n, m_max) zero-padded physical inputs,
    ``dynamics`` the agents' models (their closed-form ``step_batch`` is the environment's step map);
    obstacles are static. Sub-intervals whose bound is at most ``threshold`` are bisected (up to
    ``max_depth`` times) until it is above it, or until one of their exact samples is at most
    ``threshold`` (then no bound above it exists). With the default ``threshold = 0``, ``lower > 0``
    certifies that the pair never touches; it is reached unless the pair comes within about
    ``V dt / (initial 2^max_depth)`` of contact. ``rel > 0`` also refines until each sub-interval's bound
    is at least ``rel`` times its smaller exact sample (a tight bound, not only a positive one).
    The refinement stops early when it would hold more than ``max_intervals`` sub-intervals (a pair that
    slides along at 1e-16 m never certifies above 0): the bounds reached so far are returned.
    """
    n = len(shapes)
    if len(dynamics) != n:
        raise ValueError(f"dynamics: expected {n} models, got {len(dynamics)}")
    X = np.asarray(poses, dtype=np.float64)
    if X.shape != (n, 3) or not np.all(np.isfinite(X)):
        raise ValueError(f"poses: expected a finite array of shape ({n}, 3)")
    m_max = max(d.input_dim for d in dynamics)
    U = np.asarray(inputs, dtype=np.float64)
    if U.shape != (n, m_max) or not np.all(np.isfinite(U)):
        raise ValueError(f"inputs: expected a finite array of shape ({n}, {m_max})")
    if not (np.isfinite(dt) and dt > 0):
        raise ValueError(f"dt: must be a positive finite number, got {dt!r}")
    if not (isinstance(initial, (int, np.integer)) and initial >= 1):
        raise ValueError(f"initial: must be an integer >= 1, got {initial!r}")
    if not (isinstance(max_depth, (int, np.integer)) and max_depth >= 0):
        raise ValueError(f"max_depth: must be an integer >= 0, got {max_depth!r}")
    if not (isinstance(max_intervals, (int, np.integer)) and max_intervals >= 1):
        raise ValueError(f"max_intervals: must be an integer >= 1, got {max_intervals!r}")
    if not (0.0 <= rel < 1.0):
        raise ValueError(f"rel: must be in [0, 1), got {rel!r}")
    m = len(obstacles)
    op = np.zeros((m, 3)) if obstacle_poses is None else np.asarray(obstacle_poses, dtype=np.float64).reshape(m, 3)
    if pairs is None:
        iu, ju = np.triu_indices(n, 1)
        ia, ko = np.meshgrid(np.arange(n), np.arange(m), indexing="ij")
        P = np.concatenate([np.stack([iu, ju], 1), np.stack([ia.ravel(), n + ko.ravel()], 1)]).astype(np.int64)
    else:
        P = np.asarray(pairs, dtype=np.int64).reshape(-1, 2)
        if P.size and (P.min() < 0 or P.max() >= n + m or np.any(P[:, 0] == P[:, 1])):
            raise ValueError(f"pairs: indices must be distinct bodies in [0, {n + m})")
    P = np.ascontiguousarray(P)
    batch = DistanceBatch(list(shapes) + list(obstacles))
    lin, ang = _speeds(dynamics, X, U)
    radii = np.array([s.bounding_radius for s in shapes] + [0.0] * m)
    speed = np.concatenate([lin + ang * radii[:n], np.zeros(m)])
    V = speed[P[:, 0]] + speed[P[:, 1]]
    groups: dict[Any, list[int]] = {}
    for i, d in enumerate(dynamics):
        groups.setdefault(d, []).append(i)
    gidx = [(d, np.array(ix)) for d, ix in groups.items()]
    allX = np.zeros((n + m, 3))
    allX[n:] = op
    evals = 0

    def signed(times: Array, which: NDArray[np.int64]) -> Array:
        """Exact signed distance of pairs ``which`` at times ``times`` (one per entry)."""
        nonlocal evals
        out = np.empty(times.shape[0])
        for t in np.unique(times):
            sel = np.flatnonzero(times == t)
            for d, ix in gidx:
                allX[ix] = d.step_batch(X[ix], U[ix, : d.input_dim], float(t)) if t > 0 else X[ix]
            r = batch.compute(allX, P[which[sel]], validate=False)
            out[sel] = np.where(r.intersecting, -r.penetration, r.distance)
            evals += sel.shape[0]
        return out

    npair = P.shape[0]
    grid = np.linspace(0.0, dt, initial + 1)
    S = np.empty((npair, initial + 1))
    for k, t in enumerate(grid):
        S[:, k] = signed(np.full(npair, t), np.arange(npair))
    sampled_min = S.min(axis=1)
    # work list of sub-intervals (pair, t0, t1, s0, s1)
    q = np.repeat(np.arange(npair), initial)
    t0 = np.tile(grid[:-1], npair)
    t1 = np.tile(grid[1:], npair)
    s0 = S[:, :-1].ravel()
    s1 = S[:, 1:].ravel()
    lower = np.full(npair, np.inf)
    for depth in range(max_depth + 1):
        bound = 0.5 * (s0 + s1 - V[q] * (t1 - t0))
        smin = np.minimum(s0, s1)
        low = (bound <= threshold) | ((rel > 0.0) & (bound < rel * smin))  # (rel 0: no tightness asked)
        # a sub-interval with an exact sample at or below the threshold cannot be certified above it
        final = ~low | (smin <= threshold) | (depth == max_depth)
        np.minimum.at(lower, q[final], np.minimum(bound[final], smin[final]))
        keep = ~final
        if not keep.any():
            break
        if 2 * int(keep.sum()) > max_intervals:  # the work limit: the bounds found so far stand
            np.minimum.at(lower, q[keep], np.minimum(bound[keep], smin[keep]))
            break
        q, t0, t1, s0, s1 = q[keep], t0[keep], t1[keep], s0[keep], s1[keep]
        tm = 0.5 * (t0 + t1)
        sm = signed(tm, q)
        np.minimum.at(sampled_min, q, sm)
        q = np.concatenate([q, q])
        t0, t1 = np.concatenate([t0, tm]), np.concatenate([tm, t1])
        s0, s1 = np.concatenate([s0, sm]), np.concatenate([sm, s1])
    lower = np.where(np.isfinite(lower), lower, sampled_min)
    return PeriodBound(P, lower, sampled_min, evals)


def period_bound(shape_a: Shape, pose_a: ArrayLike, shape_b: Shape, pose_b: ArrayLike, dt: float,
                 dynamics_a: Any = None, u_a: ArrayLike | None = None, dynamics_b: Any = None,
                 u_b: ArrayLike | None = None, threshold: float = 0.0, initial: int = 8,
                 max_depth: int = 40) -> float:
    """Certified lower bound of the signed distance between ``shape_a`` and ``shape_b`` while each holds
    its input ``u_a`` / ``u_b`` under ``dynamics_a`` / ``dynamics_b`` for ``dt`` seconds (``None``: the
    body is static). See :func:`world_period_bound`."""
    xa, xb = as_pose(pose_a, "pose_a"), as_pose(pose_b, "pose_b")
    bodies = [(shape_a, xa, dynamics_a, u_a, "a"), (shape_b, xb, dynamics_b, u_b, "b")]
    moving = [(s, x, d, u, k) for s, x, d, u, k in bodies if d is not None]
    static = [(s, x) for s, x, d, _u, _k in bodies if d is None]
    if not moving:
        from convex_nav.distance import min_distance

        r = min_distance(shape_a, xa, shape_b, xb)
        return -r.penetration if r.intersecting else r.distance
    m_max = max(d.input_dim for _s, _x, d, _u, _k in moving)
    U = np.zeros((len(moving), m_max))
    for row, (_s, _x, d, u, k) in enumerate(moving):
        if u is None:
            raise ValueError(f"u_{k}: an input is needed with dynamics_{k}")
        uu = np.asarray(u, dtype=np.float64).reshape(-1)
        if uu.shape != (d.input_dim,):
            raise ValueError(f"u_{k}: expected shape ({d.input_dim},), got {uu.shape}")
        U[row, : d.input_dim] = uu
    if len(moving) == 2:
        res = world_period_bound([shape_a, shape_b], [dynamics_a, dynamics_b], np.stack([xa, xb]), U, dt,
                                 threshold=threshold, initial=initial, max_depth=max_depth)
    else:
        (s, x, d, _u, _k), (so, xo) = moving[0], static[0]
        if not isinstance(so, ConvexPolygon):
            # a static strictly convex body: treat it as an agent that holds still
            raise ValueError("a static body must be a ConvexPolygon (obstacle), or pass its dynamics and a "
                             "zero input")
        res = world_period_bound([s], [d], x[None], U, dt, obstacles=[so], obstacle_poses=xo[None],
                                 threshold=threshold, initial=initial, max_depth=max_depth)
    return float(res.lower[0])
