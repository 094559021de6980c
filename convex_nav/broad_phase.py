"""Broad phase for worlds of many bodies: which pairs can be close, in time linear in the number of bodies.

A world's pairs are listed once (``pair_index``): agent pairs ``(i, j)``, ``i < j < n``, in
``numpy.triu_indices(n, 1)`` order, then agent-obstacle pairs agent by agent. :func:`grid_pairs` proposes the
pairs whose centres can be within a cut-off of each other's bounding discs (a uniform grid hashed into buckets:
each agent is checked against the bodies of its 3 x 3 cells only), so a step costs O(bodies + pairs found)
at bounded density instead of O(n^2); :func:`pairs_within` keeps those whose bounding discs are within a radius,
in pair-list order -- exactly the pairs an all-pairs test keeps (``tests/test_broad_phase.py``).
"""

from __future__ import annotations

import math

import numpy as np

from convex_nav._jit import entry, njit, use_compiled

__all__ = ["grid_pairs", "pair_index", "pairs_within"]


@njit(cache=True)
def pair_index(i, j, n, m):  # type: ignore[no-untyped-def]
    """The index of pair (i, j), i < j, in a world's pair list: agent pairs in ``triu_indices(n, 1)`` order, then
    agent-obstacle pairs agent by agent (``j >= n`` is obstacle ``j - n`` of ``m``)."""
    if j < n:
        return i * (2 * n - i - 1) // 2 + (j - i - 1)
    return n * (n - 1) // 2 + i * m + (j - n)


_CELL_SLACK = 1.0 + 1e-9  # cells a little wider than the cut-off: roundoff in x / cell never drops a pair
_CELL_LIMIT = 1e15  # cell coordinates clamped here (monotone, so neighbours stay neighbours): int64 never overflows


@njit(cache=True)
def _bucket(cx, cy, mask):  # type: ignore[no-untyped-def]
    return ((cx * 73856093) ^ (cy * 19349663)) & mask


@njit(cache=True)
def _cell(x, cell):  # type: ignore[no-untyped-def]
    return np.int64(math.floor(min(max(x / cell, -_CELL_LIMIT), _CELL_LIMIT)))


@njit(cache=True)
def grid_pairs(P, n, radii_all, cutoff):  # type: ignore[no-untyped-def]
    """Every pair (i, j), agent ``i < n``, ``i < j`` (agents, then obstacles), whose centres are within ``cutoff
    + radii_all[i] + radii_all[j]`` -- and possibly a few more, never fewer: a uniform grid of cells
    ``cutoff + 2 max(radii_all)`` wide, hashed into ``2N`` buckets, each agent against the bodies of its 3 x 3
    cells. Returns (count, (count, 2) pairs); O(N + pairs found) for bodies spread at bounded density."""
    N = P.shape[0]
    rmax = 0.0
    big = 0.0
    for b in range(N):
        rmax = max(rmax, radii_all[b])
        big = max(big, abs(P[b, 0]), abs(P[b, 1]))
    reach = cutoff * _CELL_SLACK + 1e-9 * (big + rmax)  # the cut-off with room for roundoff at any scale
    cell = reach + 2.0 * rmax * _CELL_SLACK
    T = 1
    while T < 2 * N:
        T *= 2
    mask = np.int64(T - 1)
    cx = np.empty(N, np.int64)
    cy = np.empty(N, np.int64)
    start = np.zeros(T + 1, np.int64)
    key = np.empty(N, np.int64)
    for b in range(N):
        cx[b] = _cell(P[b, 0], cell)
        cy[b] = _cell(P[b, 1], cell)
        key[b] = _bucket(cx[b], cy[b], mask)
        start[key[b] + 1] += 1
    for h in range(T):
        start[h + 1] += start[h]
    fill = start[:T].copy()
    order = np.empty(N, np.int64)
    for b in range(N):  # bodies by bucket, ascending index within a bucket
        order[fill[key[b]]] = b
        fill[key[b]] += 1
    cap = 8 * N + 16
    out = np.empty((cap, 2), np.int64)
    k = 0
    seen = np.empty(9, np.int64)
    for i in range(n):
        nb = 0
        for ox in range(-1, 2):
            for oy in range(-1, 2):
                h = _bucket(cx[i] + ox, cy[i] + oy, mask)
                dup = False
                for t in range(nb):
                    dup = dup or seen[t] == h
                if not dup:  # two cells in one bucket: scanned once (no pair twice)
                    seen[nb] = h
                    nb += 1
        for t in range(nb):
            h = seen[t]
            for s in range(start[h], start[h + 1]):
                j = order[s]
                if j <= i:
                    continue
                dx = P[j, 0] - P[i, 0]
                dy = P[j, 1] - P[i, 1]
                if math.sqrt(dx * dx + dy * dy) - radii_all[i] - radii_all[j] > reach:
                    continue
                if k == cap:
                    grown = np.empty((2 * cap, 2), np.int64)
                    grown[:k] = out[:k]
                    out = grown
                    cap *= 2
                out[k, 0] = i
                out[k, 1] = j
                k += 1
    return k, out


SMALL_WORLD = 256
"""Worlds of at most this many agent-body pairs (``n x bodies``) test every pair directly (:func:`pairs_within`)."""


@entry
def pairs_within(poses, n, radii, radius):
    """The pairs (i, j) (agent ``i < n``, ``i < j``; bodies: agents, then obstacles) whose bounding discs are
    within ``radius`` of each other, ``|p_i - p_j| - r_i - r_j <= radius``, as a (k, 2) array in pair-list
    order (:func:`pair_index`)."""
    N = poses.shape[0]
    m = N - n
    if n * N <= SMALL_WORLD:  # every pair tested, in pair-list order: the same pairs without the grid's set-up
        out = np.empty((n * N, 2), np.int64)
        k = 0
        for obstacles in range(2):  # agent pairs, then agent-obstacle pairs
            for i in range(n):
                for j in range(n if obstacles else i + 1, N if obstacles else n):
                    dx = poses[i, 0] - poses[j, 0]
                    dy = poses[i, 1] - poses[j, 1]
                    if np.sqrt(dx * dx + dy * dy) - radii[i] - radii[j] <= radius:
                        out[k, 0] = i
                        out[k, 1] = j
                        k += 1
        return out[:k].copy()
    c, cand = grid_pairs(poses, n, radii, radius)
    q = np.empty(c, np.int64)
    k = 0
    for t in range(c):
        i, j = cand[t, 0], cand[t, 1]
        dx = poses[i, 0] - poses[j, 0]
        dy = poses[i, 1] - poses[j, 1]
        if np.sqrt(dx * dx + dy * dy) - radii[i] - radii[j] <= radius:
            q[k] = t
            k += 1
    key = np.empty(k, np.int64)
    for t in range(k):
        key[t] = pair_index(cand[q[t], 0], cand[q[t], 1], n, m)
    order = np.argsort(key)
    out = np.empty((k, 2), np.int64)
    for t in range(k):
        out[t, 0] = cand[q[order[t]], 0]
        out[t, 1] = cand[q[order[t]], 1]
    return out


use_compiled(globals())
