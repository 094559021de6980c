"""Exact minimum distance between convex shapes, with the KKT / dual multipliers the shield needs.

``h`` is the squared minimum distance of eq. (8) -- (12) for strictly convex sets, (25) for polygons.
For every pair class the result carries:

* ``distance``, ``h``, witness points ``point_a`` in A and ``point_b`` in B and the unit direction
  ``direction = (point_b - point_a) / distance``;
* the multipliers ``multipliers_a``, ``multipliers_b``: the unique KKT solution lambda* of (14)
  (pairs with a strictly convex shape, Lem. 6) or the unique dual solution of (26) (polygon pairs,
  Lem. 9), satisfying stationarity (14a)/(28a) ``2 (z_a - z_b) + sum_k lambda_k grad_z A_k = 0``;
  polygon rows are the unit outward normals of :class:`~convex_nav.geometry.ConvexPolygon`;
* polygon pairs with parallel edges face to face: ``unique`` is False and ``witness_pairs`` holds the two
  extreme optimal pairs of Z* (with one strictly convex set z* is unique, Lem. 2);
* the index sets (20a), (20b), (22) through :meth:`DistanceResult.active`,
  :meth:`DistanceResult.strictly_active`, :meth:`DistanceResult.almost_active`;
* overlap: ``intersecting`` True (touching counts: the sets are closed), ``h = 0``, multipliers zero, a
  common point, and ``penetration``: the minimum translation distance (exact for polygon pairs; otherwise
  every local maximum of the separation among 64 sampled directions, polished by golden section);
* ``grad_h_a``, ``grad_h_b``: the pose gradients of h per witness pair from the envelope (sensitivity)
  theorem, ``grad_x h = sum_k lambda*_k grad_x A_k(x, z*)`` (see ``../shared/notes/pose-derivatives.md``).
  Since ``sum_k lambda_k grad_z A_k(z_a) = 2 (z_b - z_a)`` and ``grad_p A_k = -grad_z A_k``,
  ``grad_theta A_k = cross(grad_z A_k, z - p)``, this is ``(-2 d u, 2 d cross(u, z_a - p_a))`` for A.
  For a non-unique polygon pair the directional derivative is the minimum over the witness rows.

:class:`DistanceBatch` packs shapes once and computes many pairs in one compiled call (the env and the
shield use it); :func:`min_distance` is the single-pair convenience built on it.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np
from numpy.typing import ArrayLike, NDArray

from convex_nav import _kernels as K
from convex_nav import _layout as L
from convex_nav.geometry import Shape, as_pose

__all__ = ["DistanceResult", "DistanceBatch", "BatchResult", "min_distance"]

Array = NDArray[np.float64]


@dataclass(frozen=True)
class DistanceResult:
    """Minimum distance between two shapes at given poses (see the module docstring)."""

    distance: float
    h: float
    point_a: Array
    point_b: Array
    multipliers_a: Array
    multipliers_b: Array
    intersecting: bool
    penetration: float
    direction: Array
    witness_pairs: Array
    constraints_a: Array
    constraints_b: Array
    grad_h_a: Array
    grad_h_b: Array
    status: str
    iterations: int

    @property
    def unique(self) -> bool:
        """Whether the optimal pair z* is unique (False: polygon edges parallel face to face)."""
        return self.witness_pairs.shape[0] == 1

    def _sel(self, which: str) -> tuple[Array, Array]:
        if which == "a":
            return self.constraints_a, self.multipliers_a
        if which == "b":
            return self.constraints_b, self.multipliers_b
        raise ValueError(f"which: must be 'a' or 'b', got {which!r}")

    def active(self, which: str, tol: float = 1e-9) -> NDArray[np.int64]:
        """J_0 of eq. (20a): rows with A_k(x, z*) = 0 (|A_k| <= tol)."""
        c, _ = self._sel(which)
        return np.flatnonzero(np.abs(c) <= tol)

    def strictly_active(self, which: str, tol: float = 0.0) -> NDArray[np.int64]:
        """J_1 of eq. (20b): rows with lambda*_k > tol."""
        _, lam = self._sel(which)
        return np.flatnonzero(lam > tol)

    def almost_active(self, which: str, eps: float) -> NDArray[np.int64]:
        """J_{2,eps} of eq. (22): rows with lambda*_k < eps and A_k(x, z*) > -eps."""
        if not np.isfinite(eps) or eps <= 0:
            raise ValueError(f"eps: must be a positive finite number, got {eps!r}")
        c, lam = self._sel(which)
        return np.flatnonzero((lam < eps) & (c > -eps))


@dataclass(frozen=True)
class BatchResult:
    """Arrays for P pairs. ``multipliers_*`` and ``constraints_*`` are padded to ``MAX_R`` columns
    (use ``num_constraints`` of the shape); ``witness_a/b`` (P, 2, 2) with ``n_witness`` valid rows;
    ``grad_a/b`` (P, 2, 3) envelope gradients per witness pair."""

    pairs: NDArray[np.int64]
    raw: Array
    multipliers_a: Array
    multipliers_b: Array
    constraints_a: Array
    constraints_b: Array
    counts: NDArray[np.int64]
    poses: Array

    @property
    def distance(self) -> Array:
        return self.raw[:, K.O_DIST]

    @property
    def h(self) -> Array:
        return self.raw[:, K.O_H]

    @property
    def penetration(self) -> Array:
        return self.raw[:, K.O_PEN]

    @property
    def intersecting(self) -> NDArray[np.bool_]:
        return self.raw[:, K.O_INT] > 0.5

    @property
    def point_a(self) -> Array:
        return self.raw[:, K.O_PA : K.O_PA + 2]

    @property
    def point_b(self) -> Array:
        return self.raw[:, K.O_PB : K.O_PB + 2]

    @property
    def direction(self) -> Array:
        return self.raw[:, K.O_U : K.O_U + 2]

    @property
    def n_witness(self) -> NDArray[np.int64]:
        return self.raw[:, K.O_NWIT].astype(np.int64)

    @property
    def witness_a(self) -> Array:
        return self.raw[:, [K.O_W0A, K.O_W0A + 1, K.O_W1A, K.O_W1A + 1]].reshape(-1, 2, 2)

    @property
    def witness_b(self) -> Array:
        return self.raw[:, [K.O_W0B, K.O_W0B + 1, K.O_W1B, K.O_W1B + 1]].reshape(-1, 2, 2)

    @property
    def grad_a(self) -> Array:
        g = self.raw[:, K.O_GRAD : K.O_GRAD + 12].reshape(-1, 2, 6)
        return g[:, :, :3]

    @property
    def grad_b(self) -> Array:
        g = self.raw[:, K.O_GRAD : K.O_GRAD + 12].reshape(-1, 2, 6)
        return g[:, :, 3:]

    @property
    def n_pieces(self) -> NDArray[np.int64]:
        """Pairs with a polygon: number of almost-active pieces (0 for strictly convex pairs)."""
        return self.raw[:, K.O_NPIECE].astype(np.int64)

    @property
    def pieces(self) -> Array:
        """(P, MAX_PIECES, 7): per piece h_k, grad_{x_a} h_k (3), grad_{x_b} h_k (3). ``h`` is the minimum
        of the pieces' h_k (vertex-edge pairs of two polygons; the edges of a polygon against a strictly
        convex shape) -- exact for separated sets."""
        return self.raw[:, K.O_PIECE : K.O_PIECE + K.PIECE_W * K.MAX_PIECES].reshape(-1, K.MAX_PIECES, K.PIECE_W)

    @property
    def converged(self) -> NDArray[np.bool_]:
        return self.raw[:, K.O_STATUS] == K.STATUS_OK

    def result(self, q: int) -> DistanceResult:
        """The pair ``q`` as a :class:`DistanceResult`."""
        i, j = int(self.pairs[q, 0]), int(self.pairs[q, 1])
        ra, rb = int(self.counts[i]), int(self.counts[j])
        o = self.raw[q]
        nw = int(o[K.O_NWIT])
        wit = np.stack([self.witness_a[q, :nw], self.witness_b[q, :nw]], axis=1)
        return DistanceResult(
            distance=float(o[K.O_DIST]),
            h=float(o[K.O_H]),
            point_a=o[K.O_PA : K.O_PA + 2].copy(),
            point_b=o[K.O_PB : K.O_PB + 2].copy(),
            multipliers_a=self.multipliers_a[q, :ra].copy(),
            multipliers_b=self.multipliers_b[q, :rb].copy(),
            intersecting=bool(o[K.O_INT] > 0.5),
            penetration=float(o[K.O_PEN]),
            direction=o[K.O_U : K.O_U + 2].copy(),
            witness_pairs=wit,
            constraints_a=self.constraints_a[q, :ra].copy(),
            constraints_b=self.constraints_b[q, :rb].copy(),
            grad_h_a=self.grad_a[q, :nw].copy(),
            grad_h_b=self.grad_b[q, :nw].copy(),
            status="ok" if o[K.O_STATUS] == K.STATUS_OK else "max_iter",
            iterations=int(o[K.O_ITERS]),
        )


class DistanceBatch:
    """A fixed list of shapes packed once for the compiled kernels.

    ``compute(poses, pairs)`` evaluates all pairs in one call. Output buffers are reused between calls
    of the same size (the arrays of a returned :class:`BatchResult` are overwritten by the next call
    unless ``copy=True``).
    """

    def __init__(self, shapes: Sequence[Shape]):
        shapes = list(shapes)
        if not shapes:
            raise ValueError("shapes: at least one shape is needed")
        for k, s in enumerate(shapes):
            if not isinstance(s, Shape):
                raise ValueError(f"shapes[{k}]: expected a convex_nav.geometry.Shape, got {type(s).__name__}")
        self.shapes: tuple[Shape, ...] = tuple(shapes)
        n = len(shapes)
        self.kinds = np.empty(n, np.int64)
        self.counts = np.empty(n, np.int64)
        self.rows = np.empty((n, L.ROW))
        for k, s in enumerate(shapes):
            kind, cnt, row = s.packed()
            self.kinds[k], self.counts[k], self.rows[k] = kind, cnt, row
        self._buf: dict[int, tuple[Array, ...]] = {}

    def __len__(self) -> int:
        return len(self.shapes)

    def _buffers(self, p: int) -> tuple[Array, ...]:
        b = self._buf.get(p)
        if b is None:
            b = (np.empty((p, K.NOUT)), np.empty((p, L.MAX_R)), np.empty((p, L.MAX_R)),
                 np.empty((p, L.MAX_R)), np.empty((p, L.MAX_R)))
            self._buf[p] = b
        return b

    def compute(self, poses: ArrayLike, pairs: ArrayLike, warm_start: ArrayLike | None = None,
                copy: bool = False, validate: bool = True, lookahead: float = 0.0) -> BatchResult:
        """Distances for ``pairs`` (P, 2) of shape indices at ``poses`` (N, 3).

        ``warm_start``: (P, 2) previous ``direction`` per pair (rows of NaN or zeros are ignored).
        ``validate=False`` skips the argument checks (hot loops that built the arrays themselves).
        ``lookahead`` (m): pairs with a polygon also return their almost-active pieces
        (``BatchResult.pieces``): polygon pairs every vertex-edge piece, polygon / strictly convex
        pairs every polygon edge, whose distance is within ``distance + lookahead`` (the pair's h is
        the minimum of the pieces' h_k), for shields working in discrete time.
        """
        n = len(self.shapes)
        if validate:
            X = np.asarray(poses, dtype=np.float64)
            if X.shape != (n, 3):
                raise ValueError(f"poses: expected shape ({n}, 3), got {X.shape}")
            if not np.all(np.isfinite(X)):
                raise ValueError("poses: contains NaN or inf")
            P = np.asarray(pairs)
            if P.ndim != 2 or P.shape[1] != 2:
                raise ValueError(f"pairs: expected shape (P, 2), got {P.shape}")
            if P.size and (not np.issubdtype(P.dtype, np.integer) or P.min() < 0 or P.max() >= n):
                raise ValueError(f"pairs: must be integer indices in [0, {n})")
            if P.size and np.any(P[:, 0] == P[:, 1]):
                raise ValueError("pairs: a shape cannot be paired with itself")
            P = np.ascontiguousarray(P, dtype=np.int64)
            X = np.ascontiguousarray(X)
        else:
            X = poses  # type: ignore[assignment]
            P = pairs  # type: ignore[assignment]
        if validate and (not np.isfinite(lookahead) or lookahead < 0):
            raise ValueError(f"lookahead: must be a finite number >= 0, got {lookahead!r}")
        p = P.shape[0]
        if warm_start is None:
            W = np.zeros((p, 2))
        else:
            W = np.ascontiguousarray(warm_start, dtype=np.float64)
            if W.shape != (p, 2):
                raise ValueError(f"warm_start: expected shape ({p}, 2), got {W.shape}")
        out, la, lb, cna, cnb = self._buffers(p)
        K.batch_distance(self.kinds, self.counts, self.rows, X, P, W, float(lookahead), out, la, lb, cna, cnb)
        if copy:
            out, la, lb, cna, cnb = out.copy(), la.copy(), lb.copy(), cna.copy(), cnb.copy()
        return BatchResult(P, out, la, lb, cna, cnb, self.counts, X)


def min_distance(shape_a: Shape, pose_a: ArrayLike, shape_b: Shape, pose_b: ArrayLike,
                 warm_start: DistanceResult | ArrayLike | None = None) -> DistanceResult:
    """Minimum distance, witness points and multipliers between ``shape_a`` at ``pose_a`` and
    ``shape_b`` at ``pose_b`` (poses ``(px, py, theta)``). ``warm_start``: a previous result (or its
    ``direction``) for the same pair."""
    for name, s in (("shape_a", shape_a), ("shape_b", shape_b)):
        if not isinstance(s, Shape):
            raise ValueError(f"{name}: expected a convex_nav.geometry.Shape, got {type(s).__name__}")
    xa = as_pose(pose_a, "pose_a")
    xb = as_pose(pose_b, "pose_b")
    w: Any = None
    if warm_start is not None:
        d = warm_start.direction if isinstance(warm_start, DistanceResult) else warm_start
        dd = np.asarray(d, dtype=np.float64)
        if dd.shape != (2,):
            raise ValueError(f"warm_start: expected a DistanceResult or a direction of shape (2,), got {dd.shape}")
        w = dd[None, :]
    batch = _pair_batch(shape_a, shape_b)
    res = batch.compute(np.stack([xa, xb]), _PAIR01, warm_start=w, validate=False)
    return res.result(0)


_PAIR01 = np.array([[0, 1]], dtype=np.int64)


def _pair_batch(a: Shape, b: Shape) -> DistanceBatch:
    return DistanceBatch([a, b])
