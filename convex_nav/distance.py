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
  common point, and ``penetration``: the minimum translation distance (exact: polygon pairs by separating
  axes; otherwise a certified branch and bound over directions, then a polygon edge normal where the
  overlap has its kink minimum, or Newton's method);
* ``grad_h_a``, ``grad_h_b``: the pose gradients of h per witness pair from the envelope (sensitivity)
  theorem, ``grad_x h = sum_k lambda*_k grad_x A_k(x, z*)`` (see ``docs/pose-derivatives.md``).
  Since ``sum_k lambda_k grad_z A_k(z_a) = 2 (z_b - z_a)`` and ``grad_p A_k = -grad_z A_k``,
  ``grad_theta A_k = cross(grad_z A_k, z - p)``, this is ``(-2 d u, 2 d cross(u, z_a - p_a))`` for A.
  For a non-unique polygon pair the directional derivative is the minimum over the witness rows.

:class:`DistanceBatch` packs shapes once and computes many pairs in one compiled call (the env and the
shield use it); :func:`min_distance` is the single-pair call: one compiled call that also checks the
poses, with each shape's packed row built once per shape (with the compiled kernels, its common case --
native float64 1-D ndarray poses, no warm start or a :class:`DistanceResult` -- runs in C:
``convex_nav/_fastpath.c``, the same kernel and numbers). A :class:`DistanceResult` reads its fields
lazily from the kernel's output (read-only arrays).

Inputs outside the supported range (``convex_nav.geometry``: shapes of 1e-6 .. 1e6 m, positions within
1e9 m of the origin) are rejected with a ``ValueError`` naming the argument.
"""

from __future__ import annotations

import functools
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np
from numpy.typing import ArrayLike, NDArray

from convex_nav import _kernels as K
from convex_nav import _layout as L
from convex_nav.geometry import COORD_MAX, Shape, as_pose

__all__ = ["DistanceResult", "DistanceBatch", "BatchResult", "min_distance"]

Array = NDArray[np.float64]



class DistanceResult:
    """Minimum distance between two shapes at given poses (see the module docstring).

    Fields (read-only; arrays are read-only views of one buffer): ``distance``, ``h``, ``point_a``,
    ``point_b``, ``multipliers_a``, ``multipliers_b``, ``intersecting``, ``penetration``, ``direction``,
    ``witness_pairs`` (k, 2, 2), ``constraints_a``, ``constraints_b``, ``grad_h_a``, ``grad_h_b``
    (k, 3), ``status`` ("ok" or "max_iter"), ``iterations``.
    """

    __slots__ = ("_buf",)

    def __init__(self, buf: Array):
        """``buf`` (NBUF,): the single-pair kernel's buffer (``convex_nav._kernels.B_*``)."""
        _set_buf(self, buf)

    def __setattr__(self, name: str, value: Any) -> None:
        raise AttributeError(f"DistanceResult is immutable (cannot set {name!r})")

    def __reduce__(self) -> tuple[Any, ...]:
        return (DistanceResult, (np.array(self._buf),))

    def __repr__(self) -> str:
        return (f"DistanceResult(distance={self.distance!r}, intersecting={self.intersecting!r}, "
                f"penetration={self.penetration!r}, point_a={self.point_a.tolist()}, point_b={self.point_b.tolist()}, "
                f"status={self.status!r})")

    def _ro(self) -> Array:
        """The buffer, made read-only when an array field is first read (the scalar fields need not)."""
        b = self._buf
        if b.flags.writeable:
            b.setflags(write=False)
        return b

    @property
    def _na(self) -> int:
        return int(self._buf[K.B_NA])

    @property
    def _nb(self) -> int:
        return int(self._buf[K.B_NB])

    @property
    def distance(self) -> float:
        return float(self._buf[K.O_DIST])

    @property
    def h(self) -> float:
        return float(self._buf[K.O_H])

    @property
    def penetration(self) -> float:
        return float(self._buf[K.O_PEN])

    @property
    def intersecting(self) -> bool:
        return bool(self._buf[K.O_INT] > 0.5)

    @property
    def point_a(self) -> Array:
        return self._ro()[K.O_PA : K.O_PA + 2]

    @property
    def point_b(self) -> Array:
        return self._ro()[K.O_PB : K.O_PB + 2]

    @property
    def direction(self) -> Array:
        return self._ro()[K.O_U : K.O_U + 2]

    @property
    def multipliers_a(self) -> Array:
        return self._ro()[K.B_LA : K.B_LA + self._na]

    @property
    def multipliers_b(self) -> Array:
        return self._ro()[K.B_LB : K.B_LB + self._nb]

    @property
    def constraints_a(self) -> Array:
        return self._ro()[K.B_CA : K.B_CA + self._na]

    @property
    def constraints_b(self) -> Array:
        return self._ro()[K.B_CB : K.B_CB + self._nb]

    @property
    def _k(self) -> int:
        return 2 if self._buf[K.O_NWIT] > 1.5 else 1

    @property
    def witness_pairs(self) -> Array:
        """(k, 2, 2): the extreme optimal pairs (z_a, z_b) of Z* (k = 1 when z* is unique)."""
        k = self._k
        return self._ro()[K.O_W0A : K.O_W0A + 4 * k].reshape(k, 2, 2)

    @property
    def grad_h_a(self) -> Array:
        k = self._k
        return self._ro()[K.O_GRAD : K.O_GRAD + 6 * k].reshape(k, 6)[:, :3]

    @property
    def grad_h_b(self) -> Array:
        k = self._k
        return self._ro()[K.O_GRAD : K.O_GRAD + 6 * k].reshape(k, 6)[:, 3:]

    @property
    def status(self) -> str:
        return "ok" if self._buf[K.O_STATUS] == K.STATUS_OK else "max_iter"

    @property
    def iterations(self) -> int:
        return int(self._buf[K.O_ITERS])

    @property
    def unique(self) -> bool:
        """Whether the optimal pair z* is unique (False: polygon edges parallel face to face)."""
        return self._k == 1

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
        buf = np.zeros(K.NBUF)
        buf[: K.NOUT] = self.raw[q]
        for at, arr in ((K.B_LA, self.multipliers_a), (K.B_LB, self.multipliers_b), (K.B_CA, self.constraints_a),
                        (K.B_CB, self.constraints_b)):
            buf[at : at + L.MAX_R] = arr[q]
        buf[K.B_NA], buf[K.B_NB] = self.counts[i], self.counts[j]
        return DistanceResult(buf)


class DistanceBatch:
    """A fixed list of shapes packed once for the compiled kernels.

    ``compute(poses, pairs)`` evaluates all pairs in one call. Output buffers grow to the largest pair
    count seen and are reused (each call returns views of their first P rows): the arrays of a returned
    :class:`BatchResult` are overwritten by the next call unless ``copy=True``, and memory stays bounded
    by the largest batch, however the pair count varies from call to call.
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
            kind, cnt, row = s.kernel_data
            self.kinds[k], self.counts[k], self.rows[k] = kind, cnt, row
        self._capacity = 0
        self._buf: tuple[Array, ...] = ()

    def __len__(self) -> int:
        return len(self.shapes)

    @property
    def buffer_capacity(self) -> int:
        """Pairs the reusable output buffers hold now (the largest batch so far, rounded up)."""
        return self._capacity

    def _buffers(self, p: int) -> tuple[Array, ...]:
        if p > self._capacity:
            cap = max(p, 2 * self._capacity, 8)
            self._buf = (np.empty((cap, K.NOUT)), np.empty((cap, L.MAX_R)), np.empty((cap, L.MAX_R)),
                         np.empty((cap, L.MAX_R)), np.empty((cap, L.MAX_R)), np.zeros((cap, 2)))
            self._capacity = cap
        return tuple(b[:p] for b in self._buf)

    def compute(self, poses: ArrayLike, pairs: ArrayLike, warm_start: ArrayLike | None = None,
                copy: bool = False, validate: bool = True, lookahead: float = 0.0) -> BatchResult:
        """Distances for ``pairs`` (P, 2) of shape indices at ``poses`` (N, 3).

        ``warm_start``: (P, 2) previous ``direction`` per pair (rows of NaN or zeros are ignored).
        ``validate=False`` skips the argument checks (hot loops that built the arrays themselves:
        float64 / int64, C-contiguous, writable). ``lookahead`` (m): pairs with a polygon also return their
        almost-active pieces (``BatchResult.pieces``): polygon pairs every vertex-edge piece, polygon /
        strictly convex pairs every polygon edge, whose distance is within ``distance + lookahead`` (the
        pair's h is the minimum of the pieces' h_k), for shields working in discrete time.
        """
        n = len(self.shapes)
        if validate:
            X = _float_array(poses, "poses", (n, 3))
            P = _index_pairs(pairs)
            code, at = K.check_batch(X, P, n)
            if code != K.E_OK:
                raise ValueError(_batch_error(code, int(at), n, X))
            if not np.isfinite(lookahead) or lookahead < 0:
                raise ValueError(f"lookahead: must be a finite number >= 0, got {lookahead!r}")
        else:
            X = poses  # type: ignore[assignment]
            P = pairs  # type: ignore[assignment]
            if not (_is_c_array(X, np.float64, 2) and _is_c_array(P, np.int64, 2)):
                raise TypeError("validate=False: poses and pairs must be C-contiguous writable float64 / int64 "
                                "2-D arrays (the compiled kernel reads them as such); pass validate=True to convert")
        p = P.shape[0]
        out, la, lb, cna, cnb, zeros = self._buffers(p)
        if warm_start is None:
            W = zeros
        else:
            W = np.ascontiguousarray(warm_start, dtype=np.float64)
            if W.shape != (p, 2):
                raise ValueError(f"warm_start: expected shape ({p}, 2), got {W.shape}")
            if not W.flags.writeable:
                W = W.copy()
        K.batch_distance(self.kinds, self.counts, self.rows, X, P, W, float(lookahead), out, la, lb, cna, cnb)
        if copy:
            out, la, lb, cna, cnb = out.copy(), la.copy(), lb.copy(), cna.copy(), cnb.copy()
        return BatchResult(P, out, la, lb, cna, cnb, self.counts, X)


def _is_c_array(a: Any, dtype: Any, ndim: int) -> bool:
    return type(a) is np.ndarray and a.dtype == dtype and a.ndim == ndim and a.flags.carray


def _float_array(value: ArrayLike, name: str, shape: tuple[int, ...]) -> Array:
    """``value`` as a C-contiguous writable float64 array of ``shape`` (no copy when it already is one)."""
    if (type(value) is np.ndarray and value.dtype == np.float64 and value.shape == shape
            and value.flags.c_contiguous and value.flags.writeable):
        return value
    try:
        arr = np.array(value, dtype=np.float64)
    except (TypeError, ValueError) as exc:
        raise ValueError(f"{name}: cannot be read as a float array ({exc})") from None
    if arr.shape != shape:
        raise ValueError(f"{name}: expected shape {shape}, got {arr.shape}")
    return arr


def _index_pairs(pairs: ArrayLike) -> NDArray[np.int64]:
    if type(pairs) is np.ndarray and pairs.dtype == np.int64 and pairs.ndim == 2 and pairs.shape[1] == 2 \
            and pairs.flags.c_contiguous and pairs.flags.writeable:
        return pairs
    P = np.asarray(pairs)
    if P.ndim != 2 or P.shape[1] != 2:
        raise ValueError(f"pairs: expected shape (P, 2), got {P.shape}")
    if P.size and not np.issubdtype(P.dtype, np.integer):
        raise ValueError(f"pairs: must be integer indices, got dtype {P.dtype}")
    return np.array(P, dtype=np.int64, order="C")


def _pose_error(code: int, name: str, x: Array) -> str:
    if code == K.E_POSE_NAN:
        return f"{name}: contains NaN or inf"
    return (f"{name}: positions must satisfy |px|, |py| <= {COORD_MAX:g} m (the supported range), "
            f"got ({float(x[0])!r}, {float(x[1])!r})")


def _batch_error(code: int, at: int, n: int, X: Array) -> str:
    if code in (K.E_POSE_NAN, K.E_POSE_RANGE):
        return _pose_error(code, "poses", X[at]).replace("poses:", f"poses: row {at}:")
    if code == K.E_PAIR_RANGE:
        return f"pairs: must be integer indices in [0, {n}) (row {at})"
    return f"pairs: a shape cannot be paired with itself (row {at})"


def _shape_row(shape: Any, name: str) -> Array:
    try:
        return shape.kernel_data[2]  # every Shape has one (built once); anything else has not
    except AttributeError:
        raise ValueError(f"{name}: expected a convex_nav.geometry.Shape, got {type(shape).__name__}") from None


_new = object.__new__
_set_buf = DistanceResult._buf.__set__  # type: ignore[attr-defined]
_empty = np.empty
_ndarray = np.ndarray
_F8 = np.dtype(np.float64)
_NBUF = K.NBUF
# the extension's function itself when pair_distance is compiled ahead of time (its convex_nav._jit.Compiled
# partial adds a call layer); else (numba's JIT: a stand-in until its first call; the suite's argument
# checker) the module's attribute at each call
_PAIR = K.pair_distance.func if isinstance(K.pair_distance, functools.partial) else None


def _fast_path() -> Any:
    """``convex_nav._fastpath.fast_min_distance`` set up for this module, when the compiled kernels are in use
    and the build made and checked it (``convex_nav._build``), else None."""
    from convex_nav import _jit

    address = _jit.cfunc_address("convex_nav._kernels", "pair_distance")
    if address is None:
        return None
    try:
        from convex_nav import _fastpath  # type: ignore[attr-defined]

        _fastpath.setup(address, DistanceResult, K.NBUF, K.O_U, K.B_NA)
    except Exception as e:  # noqa: BLE001 -- the Python path stands without it
        import warnings

        warnings.warn(f"convex_nav.distance: the C fast path is not used ({e!r}); rebuild: python -m "
                      "convex_nav._build", RuntimeWarning, stacklevel=2)
        return None
    return _fastpath.fast_min_distance


# min_distance's common case in C (None: the Python path below, always the reference)
_FAST = _fast_path()


def min_distance(shape_a: Shape, pose_a: ArrayLike, shape_b: Shape, pose_b: ArrayLike,
                 warm_start: DistanceResult | ArrayLike | None = None) -> DistanceResult:
    """Minimum distance, witness points and multipliers between ``shape_a`` at ``pose_a`` and
    ``shape_b`` at ``pose_b`` (poses ``(px, py, theta)``). ``warm_start``: a previous result (or its
    ``direction``) for the same pair."""
    if _FAST is not None:
        r = _FAST(shape_a, pose_a, shape_b, pose_b, warm_start)
        if r is not None:
            return r
    return _min_distance_py(shape_a, pose_a, shape_b, pose_b, warm_start)


def _min_distance_py(shape_a: Shape, pose_a: ArrayLike, shape_b: Shape, pose_b: ArrayLike,
                     warm_start: DistanceResult | ArrayLike | None) -> DistanceResult:
    """:func:`min_distance` in Python around the compiled kernel: every case, the reference of the C fast path."""
    # one compiled call checks the poses (shape, finite, range) and computes; this side only reads the
    # shapes' packed rows and turns other pose types and the error codes into arrays / ValueErrors
    try:
        ra = shape_a.kernel_data[2]
    except AttributeError:
        ra = _shape_row(shape_a, "shape_a")
    try:
        rb = shape_b.kernel_data[2]
    except AttributeError:
        rb = _shape_row(shape_b, "shape_b")
    wx = wy = 0.0
    if warm_start is not None:
        if isinstance(warm_start, DistanceResult):
            d = warm_start._buf[K.O_U : K.O_U + 2]
        else:
            d = np.asarray(warm_start, dtype=np.float64)
            if d.shape != (2,):
                raise ValueError(f"warm_start: expected a DistanceResult or a direction of shape (2,), got {d.shape}")
        wx, wy = float(d[0]), float(d[1])
    buf = _empty(_NBUF)
    # the kernel takes any 1-D float64 array as a pose (strided, read-only, misaligned: it reads three numbers;
    # the compiled extension does not check the dtype or the number of dimensions: see convex_nav._jit);
    # anything else becomes a checked copy
    if not (type(pose_a) is _ndarray and pose_a.dtype is _F8 and pose_a.ndim == 1):
        pose_a = as_pose(pose_a, "pose_a")
    if not (type(pose_b) is _ndarray and pose_b.dtype is _F8 and pose_b.ndim == 1):
        pose_b = as_pose(pose_b, "pose_b")
    code = (_PAIR or K.pair_distance)(ra, pose_a, rb, pose_b, wx, wy, buf)
    if code:
        name, x = ("pose_a", pose_a) if code < 20 else ("pose_b", pose_b)
        if code % 10 == K.E_POSE_SHAPE:
            as_pose(x, name)  # raises, naming the shape
        raise ValueError(_pose_error(code % 10, name, x))
    r = _new(DistanceResult)
    _set_buf(r, buf)
    return r


def _check_fast_path(n: int = 300, seed: int = 0) -> int:
    """The number of calls over ``n`` random pairs of every class of shapes (separated, touching and
    overlapping; contiguous and strided poses; with and without a warm start) where the C fast path's
    result differs from the Python path's in any output bit (not the scratch); -1 when it is not in use.
    The build keeps the fast path only when this is 0; the test suite checks it too."""
    from convex_nav.geometry import ConvexPolygon, DiscIntersection, Ellipse, Superellipse

    if _FAST is None:
        return -1
    rng = np.random.default_rng(seed)
    shapes = [ConvexPolygon.regular(6, 1.0), ConvexPolygon(np.array([[0.0, 0.0], [2.0, 0.0], [0.5, 0.8]])),
              Ellipse(1.2, 0.5), Superellipse(1.0, 0.6, 4.0),
              DiscIntersection(np.array([[0.0, 0.0], [0.6, 0.0]]), np.array([1.0, 1.0]))]
    bad = 0
    for k in range(n):
        a, b = shapes[k % len(shapes)], shapes[(k // len(shapes)) % len(shapes)]
        xa = np.array([rng.uniform(-5, 5), rng.uniform(-5, 5), rng.uniform(-4, 4)])
        xb = xa + np.array([*rng.uniform(-3, 3, 2), rng.uniform(-4, 4)])
        if k % 3 == 0:
            xa = np.repeat(xa, 2)[::2]  # strided
        ref = _min_distance_py(a, xa, b, xb, None)
        got = _FAST(a, xa, b, xb, None)
        warm_ref = _min_distance_py(a, xa, b, xb, ref)
        warm = _FAST(a, xa, b, xb, ref)
        for r, g in ((ref, got), (warm_ref, warm)):  # bit patterns (-0.0 is not 0.0)
            if g is None or not np.array_equal(r._buf[: K.B_WS].view(np.uint64), g._buf[: K.B_WS].view(np.uint64)):
                bad += 1
    return bad
