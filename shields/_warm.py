"""The shield's warm starts, in memory linear in the number of pairs.

The distance core is warm started from each pair's direction of separation at the previous step. A filter
keeps them for the pairs it enforced at its last step only -- the pairs within its enforcement radius, a
number linear in the bodies at bounded density -- as a list sorted by the pair's place in the world's pair
list (:func:`convex_nav.broad_phase.pair_index`, the order in which the broad phase returns pairs); a pair
that comes back within range after a step outside starts cold, as it does on the first step. (A table over
all pairs of bodies took ``(n + m)^2`` entries: 21 MB at 1152 bodies.)

:class:`WarmStarts` holds the lists of one or many worlds end to end (world ``w``'s entries are
``ptr[w]:ptr[w + 1]``): a filter has its own, one world; a :class:`shields.batch.FilterBatch` keeps all of its
worlds' in one, which each of its filters reads and writes its part of, so that certifying a world alone
continues from the batch's state and the other way round.
"""

from __future__ import annotations

import numpy as np
from numpy.typing import NDArray

from convex_nav._jit import entry, njit, use_compiled
from convex_nav.broad_phase import pair_index

Array = NDArray[np.float64]

__all__ = ["WarmStarts", "pair_keys", "warm_lookup"]


@njit(cache=True)
def _find(keys, lo, hi, key):  # type: ignore[no-untyped-def]
    """Index of ``key`` in the sorted ``keys[lo:hi]``, or -1."""
    end = hi
    while lo < hi:
        mid = (lo + hi) // 2
        if keys[mid] < key:
            lo = mid + 1
        else:
            hi = mid
    return lo if lo < end and keys[lo] == key else -1


@njit(cache=True)
def lookup_into(keys, dirs, k0, k1, pairs, n, m, out):  # type: ignore[no-untyped-def]
    """Each pair's warm start (its direction in ``dirs``, zero if ``keys[k0:k1]`` lacks it) into ``out``
    (``pairs`` as the world's own body indices)."""
    for q in range(pairs.shape[0]):
        t = _find(keys, k0, k1, pair_index(pairs[q, 0], pairs[q, 1], n, m))
        if t >= 0:
            out[q, 0] = dirs[t, 0]
            out[q, 1] = dirs[t, 1]
        else:
            out[q, 0] = 0.0
            out[q, 1] = 0.0


@entry
def warm_lookup(keys, dirs, pairs, n, m):
    """(P, 2) the warm start of each of ``pairs`` (one world of ``n`` agents and ``m`` obstacles)."""
    out = np.empty((pairs.shape[0], 2))
    lookup_into(keys, dirs, 0, keys.shape[0], pairs, n, m, out)
    return out


@entry
def pair_keys(pairs, n, m):
    """(P,) each pair's place in the world's pair list (ascending for pairs in pair-list order)."""
    keys = np.empty(pairs.shape[0], np.int64)
    for q in range(pairs.shape[0]):
        keys[q] = pair_index(pairs[q, 0], pairs[q, 1], n, m)
    return keys


class WarmStarts:
    """The warm-start lists of ``B`` worlds end to end (module docstring): ``keys`` (K,) int64 sorted within
    each world, ``dirs`` (K, 2), world ``w``'s entries ``ptr[w]:ptr[w + 1]``."""

    def __init__(self, worlds: int = 1):
        self.keys = np.zeros(0, np.int64)
        self.dirs = np.zeros((0, 2))
        self.ptr = np.zeros(worlds + 1, np.int64)

    @property
    def num_worlds(self) -> int:
        return self.ptr.shape[0] - 1

    def world(self, w: int) -> tuple[NDArray[np.int64], Array]:
        """World ``w``'s ``(keys, dirs)`` (views)."""
        a, b = int(self.ptr[w]), int(self.ptr[w + 1])
        return self.keys[a:b], self.dirs[a:b]

    def set_world(self, w: int, keys: NDArray[np.int64], dirs: Array) -> None:
        """Make world ``w``'s list ``(keys, dirs)`` (the others kept)."""
        if self.num_worlds == 1:
            self.keys, self.dirs = keys, dirs
            self.ptr = np.array([0, keys.shape[0]], np.int64)
            return
        a, b = int(self.ptr[w]), int(self.ptr[w + 1])
        if b - a == keys.shape[0]:  # as many pairs as before: in place
            self.keys[a:b] = keys
            self.dirs[a:b] = dirs
            return
        self.keys = np.concatenate([self.keys[:a], keys, self.keys[b:]])
        self.dirs = np.concatenate([self.dirs[:a], dirs, self.dirs[b:]])
        self.ptr = self.ptr.copy()
        self.ptr[w + 1:] += keys.shape[0] - (b - a)

    def set_all(self, keys: NDArray[np.int64], dirs: Array, ptr: NDArray[np.int64]) -> None:
        """Every world's list at once (after a batch's step)."""
        self.keys, self.dirs, self.ptr = keys, dirs, ptr

    @classmethod
    def concatenate(cls, parts: list[tuple[NDArray[np.int64], Array]]) -> WarmStarts:
        """One store of the worlds' lists ``parts`` in order."""
        out = cls(len(parts))
        if parts:
            out.keys = np.concatenate([k for k, _ in parts]).astype(np.int64)
            out.dirs = np.concatenate([d for _, d in parts]).reshape(-1, 2)
            out.ptr = np.concatenate([[0], np.cumsum([k.shape[0] for k, _ in parts])]).astype(np.int64)
        return out

    @property
    def nbytes(self) -> int:
        return int(self.keys.nbytes + self.dirs.nbytes + self.ptr.nbytes)


use_compiled(globals())
