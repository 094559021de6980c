"""Compiled per-step arithmetic of :class:`shields.deadlock.DeadlockResolver` over (B, n) arrays: the cost
weights by priority, the stall test, and the averaged fraction of nominal motion (the module docstring of
:mod:`shields.deadlock`, steps 1 and 3). Each is what the numpy expressions it replaced computed, value for
value (the same operations in the same order), so a world's numbers never depend on the other worlds'."""

from __future__ import annotations

from convex_nav._jit import entry, use_compiled

__all__ = ["observe_progress", "priority_weights", "stall_start"]


@entry
def priority_weights(reached, by_rank, arrived, out):
    """``out[b, i]``: agent i's cost weight in world b. Agents are ranked unfinished first, then by index
    (the rank of i is the number of agents ahead of it), weight ``by_rank[rank]``; with ``arrived > 0`` an
    agent that has reached its goal gets ``arrived`` instead (``arrived <= 0``: by rank)."""
    B, n = reached.shape
    for b in range(B):
        ahead = 0
        for i in range(n):  # the unfinished agents, by index, take ranks 0, 1, ...
            if not reached[b, i]:
                out[b, i] = by_rank[ahead]
                ahead += 1
        for i in range(n):  # then the arrived ones
            if reached[b, i]:
                out[b, i] = arrived if arrived > 0.0 else by_rank[ahead]
                ahead += 1


@entry
def stall_start(progress, detour_left, idle, other, stall_ratio, started):
    """``started[b, i]``: agent i of world b is seen stalled now (its averaged fraction below ``stall_ratio``,
    not idle at its goal, not detouring, a model that detours: ``other[i]`` False). Idle agents' detours end
    and their averages restart at 1. Returns whether any agent is detouring or starts to."""
    B, n = progress.shape
    active = False
    for b in range(B):
        for i in range(n):
            s = progress[b, i] < stall_ratio and not idle[b, i] and detour_left[b, i] == 0 and not other[i]
            started[b, i] = s
            if idle[b, i]:
                detour_left[b, i] = 0
                progress[b, i] = 1.0
            if s or detour_left[b, i] > 0:
                active = True
    return active


@entry
def observe_progress(u_asked, u_safe, scale, progress, window):
    """``progress += (min(r, 1) - progress) / window`` with ``r = <a, s> / <a, a>`` of the inputs scaled by
    ``scale`` (``a`` asked, ``s`` safe; r = 1 where ``<a, a> <= 1e-4``). The sums over the input axis are
    taken as numpy's reduction over a short last axis takes them: from +0.0, term after term, in order."""
    B, n, m = u_asked.shape
    for b in range(B):
        for i in range(n):
            nn = 0.0
            dot = 0.0
            for k in range(m):
                ak = u_asked[b, i, k] * scale[i, k]
                nn += ak * ak
                dot += ak * (u_safe[b, i, k] * scale[i, k])
            r = 1.0
            if nn > 1e-4:
                r = dot / nn
            progress[b, i] += (min(r, 1.0) - progress[b, i]) / window


use_compiled(globals())
