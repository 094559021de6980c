"""Convex robot and obstacle shapes in their body frame, with world-frame constraint derivatives.

Every shape is described in its body frame by constraints ``phi_k(b) <= 0`` (paper eq. (10); for
polygons the affine rows ``N b <= c`` of eq. (24)). For a pose ``x = (px, py, theta)`` a world point
``z`` has body coordinates ``b = R(theta)^T (z - p)`` and the world constraint is
``A_k(x, z) = phi_k(R^T (z - p))`` (derivation: ``docs/pose-derivatives.md``):

=====================  ==========================================================
``grad_z``             ``R grad phi_k(b)``
``hess_z``             ``R hess phi_k(b) R^T``
``grad_x``             ``(-R grad phi_k(b),  g1 b2 - g2 b1)`` with ``g = grad phi_k(b)``
``grad_x_grad_z``      d/dx of ``grad_z`` (rows: px, py, theta)
=====================  ==========================================================

Shapes are immutable and validated at construction; bad input raises ``ValueError`` naming the
argument. All derivatives are analytic (the tests check them against central finite differences).

Supported range (checked at construction and for every pose; outside it a ``ValueError`` names the
argument): every length that defines a shape -- polygon vertex coordinates and extent, superellipse
axes, disc radii and centres -- lies in ``[LENGTH_MIN, LENGTH_MAX] = [1e-6, 1e6]`` m (a polygon's extent
about its centroid and every radius and axis at least ``LENGTH_MIN``, every body-frame coordinate at
most ``LENGTH_MAX`` in magnitude), and pose positions satisfy ``|px|, |py| <= COORD_MAX = 1e9`` m (angles:
any finite number). The distance kernels work in a frame translated to the first shape's position, so
two robots 1e9 m from the origin are as exact as two at the origin.

Kernel packing: each shape also exposes :meth:`Shape.packed` -- a kind code, a count and a fixed-width
float row -- which the compiled distance kernels in :mod:`convex_nav._kernels` read.
"""

from __future__ import annotations

from abc import ABC, abstractmethod
from dataclasses import dataclass, field
from functools import cached_property
from typing import ClassVar

import numpy as np
from numpy.typing import ArrayLike, NDArray

from convex_nav import _layout as L
from convex_nav.validation import positive

Array = NDArray[np.float64]

__all__ = [
    "Shape",
    "ConvexPolygon",
    "StrictlyConvexShape",
    "Ellipse",
    "Superellipse",
    "DiscIntersection",
    "rotation",
    "as_pose",
    "LENGTH_MIN",
    "LENGTH_MAX",
    "COORD_MAX",
]

LENGTH_MIN = 1e-6
"""Smallest supported size of a shape (m): polygon extent, axis, radius."""
LENGTH_MAX = 1e6
"""Largest supported body-frame length or coordinate of a shape (m)."""
COORD_MAX = 1e9
"""Largest supported |px|, |py| of a pose (m)."""

_J = np.array([[0.0, -1.0], [1.0, 0.0]])


def rotation(theta: float) -> Array:
    """Rotation matrix R(theta)."""
    c, s = np.cos(theta), np.sin(theta)
    return np.array([[c, -s], [s, c]])


def _finite_array(value: ArrayLike, name: str, shape: tuple[int | None, ...] | None = None) -> Array:
    try:
        arr = np.array(value, dtype=np.float64)
    except (TypeError, ValueError) as exc:
        raise ValueError(f"{name}: cannot be read as a float array ({exc})") from None
    if shape is not None:
        if arr.ndim != len(shape) or any(s is not None and s != d for s, d in zip(shape, arr.shape)):
            want = "(" + ", ".join("n" if s is None else str(s) for s in shape) + ")"
            raise ValueError(f"{name}: expected an array of shape {want}, got {arr.shape}")
    if not np.all(np.isfinite(arr)):
        raise ValueError(f"{name}: contains NaN or inf")
    return arr


def _length(value: float, name: str) -> float:
    """A positive length within the supported range [LENGTH_MIN, LENGTH_MAX]."""
    v = positive(value, name)
    _check_lengths(np.array([v]), name, "")
    return v


def _check_lengths(v: Array, name: str, what: str = "every value ") -> None:
    lo, hi = float(np.min(v)), float(np.max(v))
    if lo < LENGTH_MIN or hi > LENGTH_MAX:
        bad = lo if lo < LENGTH_MIN else hi
        raise ValueError(f"{name}: {what}must lie in the supported range [{LENGTH_MIN:g}, {LENGTH_MAX:g}] m, "
                         f"got {bad!r}")


def _check_coordinates(v: Array, name: str) -> None:
    m = float(np.max(np.abs(v))) if v.size else 0.0
    if m > LENGTH_MAX:
        raise ValueError(f"{name}: body-frame coordinates must satisfy |x| <= {LENGTH_MAX:g} m (the supported "
                         f"range; place the shape with its pose instead), got {m!r}")


def as_pose(pose: ArrayLike, name: str = "pose") -> Array:
    """Validate a pose ``(px, py, theta)``: shape (3,), finite, ``|px|, |py| <= COORD_MAX``."""
    x = _finite_array(pose, name, (3,))
    if abs(x[0]) > COORD_MAX or abs(x[1]) > COORD_MAX:
        raise ValueError(f"{name}: positions must satisfy |px|, |py| <= {COORD_MAX:g} m (the supported range), "
                         f"got ({float(x[0])!r}, {float(x[1])!r})")
    return x


def _cross(a: Array, b: Array) -> float:
    return float(a[0] * b[1] - a[1] * b[0])


class Shape(ABC):
    """A compact convex set given by body-frame constraints ``phi_k(b) <= 0`` (eq. (10)).

    Subclasses provide ``phi``, ``grad_phi``, ``hess_phi`` (body frame), ``support_body`` and
    ``boundary``; the world-frame quantities of eq. (10) and their pose derivatives are derived here
    once for all shapes.
    """

    kind: ClassVar[int]
    strictly_convex: ClassVar[bool]

    # --- body frame -------------------------------------------------------------------------------
    @property
    @abstractmethod
    def num_constraints(self) -> int:
        """Number of constraints r (rows of A in eq. (10) / (24))."""

    @abstractmethod
    def phi(self, b: ArrayLike) -> Array:
        """Body-frame constraint values phi_k(b), shape (r,)."""

    @abstractmethod
    def grad_phi(self, b: ArrayLike) -> Array:
        """Body-frame gradients, shape (r, 2)."""

    @abstractmethod
    def hess_phi(self, b: ArrayLike) -> Array:
        """Body-frame Hessians, shape (r, 2, 2)."""

    @abstractmethod
    def support_body(self, direction: ArrayLike) -> Array:
        """A point of the shape maximising ``direction . b`` (body frame)."""

    @abstractmethod
    def boundary(self, num: int = 256) -> Array:
        """Points on the boundary, counter-clockwise, body frame, shape (M, 2) (for rendering)."""

    @property
    @abstractmethod
    def bounding_radius(self) -> float:
        """Radius of a disc about the body origin containing the shape (broad phase)."""

    @abstractmethod
    def _pack(self) -> tuple[int, int, Array]:
        """``(kind, count, row)`` for the compiled kernels (see ``convex_nav._layout``)."""

    @cached_property
    def kernel_data(self) -> tuple[int, int, Array]:
        """``(kind, count, row)`` exactly as the compiled kernels take them: the distance core's interface to a
        shape (:mod:`convex_nav.distance` and its C fast path read it), built once. The row is writable because
        the kernels' signatures take writable arrays: read it, never write it (the shape is immutable);
        everyone else has :meth:`packed`, a read-only view. The row also holds the kind and the count (columns
        ``KIND_AT``, ``COUNT_AT``)."""
        kind, count, row = self._pack()
        row[L.KIND_AT] = kind
        row[L.COUNT_AT] = count
        return kind, count, row

    def packed(self) -> tuple[int, int, Array]:
        """``(kind, count, params)`` row read by the compiled kernels (see ``convex_nav._layout``), read-only."""
        kind, count, row = self.kernel_data
        view = row.view()
        view.setflags(write=False)
        return kind, count, view

    @property
    def area(self) -> float:
        pts = self.boundary(4096)
        x, y = pts[:, 0], pts[:, 1]
        return float(0.5 * abs(np.dot(x, np.roll(y, -1)) - np.dot(y, np.roll(x, -1))))

    def contains(self, pose: ArrayLike, z: ArrayLike, tol: float = 0.0) -> bool:
        """Whether world point z lies in the shape at ``pose`` (all A_k(x, z) <= tol)."""
        return bool(np.all(self.constraints(pose, z) <= tol))

    # --- world frame, eq. (10) with the pose derivatives of the working note -----------------------
    @staticmethod
    def _body(pose: ArrayLike, z: ArrayLike) -> tuple[Array, Array, Array]:
        x = as_pose(pose)
        zz = _finite_array(z, "z", (2,))
        R = rotation(x[2])
        return x, R, R.T @ (zz - x[:2])

    def constraints(self, pose: ArrayLike, z: ArrayLike) -> Array:
        """Constraint values A_k(x, z) of eq. (10), in world frame for pose x, shape (r,)."""
        _, _, b = self._body(pose, z)
        return self.phi(b)

    def grad_z(self, pose: ArrayLike, z: ArrayLike) -> Array:
        """Gradients nabla_z A_k(x, z) = R grad phi_k(b), shape (r, 2)."""
        _, R, b = self._body(pose, z)
        return self.grad_phi(b) @ R.T

    def hess_z(self, pose: ArrayLike, z: ArrayLike) -> Array:
        """Hessians nabla_z^2 A_k(x, z) = R hess phi_k(b) R^T, shape (r, 2, 2)."""
        _, R, b = self._body(pose, z)
        return np.einsum("ij,kjl,ml->kim", R, self.hess_phi(b), R)

    def grad_x(self, pose: ArrayLike, z: ArrayLike) -> Array:
        """Pose gradients nabla_x A_k(x, z), rows (d/dpx, d/dpy, d/dtheta), shape (r, 3)."""
        _, R, b = self._body(pose, z)
        g = self.grad_phi(b)
        out = np.empty((g.shape[0], 3))
        out[:, :2] = -(g @ R.T)
        out[:, 2] = g[:, 0] * b[1] - g[:, 1] * b[0]
        return out

    def grad_x_grad_z(self, pose: ArrayLike, z: ArrayLike) -> Array:
        """Mixed partials d/dx_m (nabla_z A_k)_i, shape (r, 3, 2) (m = px, py, theta).

        From nabla_z A = R g(b) with db/dp = -R^T and db/dtheta = -J b:
        d/dp = -R H R^T and d/dtheta = R J g - R H J b.
        """
        _, R, b = self._body(pose, z)
        g = self.grad_phi(b)
        H = self.hess_phi(b)
        out = np.empty((g.shape[0], 3, 2))
        RHRt = np.einsum("ij,kjl,ml->kim", R, H, R)
        out[:, 0, :] = -RHRt[:, :, 0]
        out[:, 1, :] = -RHRt[:, :, 1]
        Jb = _J @ b
        out[:, 2, :] = (g @ _J.T) @ R.T - np.einsum("ij,kjl,l->ki", R, H, Jb)
        return out

    def support(self, pose: ArrayLike, direction: ArrayLike) -> Array:
        """World point of the shape at ``pose`` maximising ``direction . z``."""
        x = as_pose(pose)
        d = _finite_array(direction, "direction", (2,))
        R = rotation(x[2])
        return x[:2] + R @ self.support_body(R.T @ d)

    def world_boundary(self, pose: ArrayLike, num: int = 256) -> Array:
        x = as_pose(pose)
        return self.boundary(num) @ rotation(x[2]).T + x[:2]


# ================================================================================================
# Polygons, eq. (24)
# ================================================================================================


@dataclass(frozen=True, eq=False)
class ConvexPolygon(Shape):
    """Convex polygon ``{b : N b <= c}`` in body frame (eq. (24)); rows are unit outward normals.

    Build from vertices (any order; convexity, duplicates, collinear vertices and zero area are
    rejected) or with :meth:`from_halfspaces`. Edge k joins vertex k to vertex k+1 (counter-clockwise)
    and has unit outward normal ``normals[k]`` and offset ``offsets[k]``. Multipliers returned by the
    distance routines refer to these unit-normal rows.
    """

    vertices: Array
    normals: Array = field(init=False, repr=False)
    offsets: Array = field(init=False, repr=False)

    kind: ClassVar[int] = L.KIND_POLYGON
    strictly_convex: ClassVar[bool] = False

    def __post_init__(self) -> None:
        v = _finite_array(self.vertices, "vertices", (None, 2))
        n = v.shape[0]
        if n < 3:
            raise ValueError(f"vertices: a polygon needs at least 3 vertices, got {n}")
        if n > L.MAX_VERTS:
            raise ValueError(f"vertices: at most {L.MAX_VERTS} vertices are supported, got {n}")
        _check_coordinates(v, "vertices")
        # every check in the frame of the vertices' mean (exact for any offset of the polygon)
        c = v.mean(axis=0)
        w = v - c
        scale = float(np.max(np.abs(w)))
        if scale < LENGTH_MIN:
            raise ValueError(f"vertices: the polygon's extent {scale!r} m is below the supported minimum "
                             f"{LENGTH_MIN:g} m (or all vertices coincide)")
        tol = 1e-9 * scale
        d = np.linalg.norm(w[:, None, :] - w[None, :, :], axis=2)
        d[np.diag_indices(n)] = np.inf
        if np.min(d) <= tol:
            raise ValueError("vertices: duplicate vertices")
        # order counter-clockwise around the mean of the points
        order = np.argsort(np.arctan2(w[:, 1], w[:, 0]))
        v, w = v[order], w[order]
        e = np.roll(w, -1, axis=0) - w
        crosses = e[:, 0] * np.roll(e, -1, axis=0)[:, 1] - e[:, 1] * np.roll(e, -1, axis=0)[:, 0]
        lens = np.linalg.norm(e, axis=1)
        rel = crosses / (lens * np.roll(lens, -1))
        if np.any(np.abs(rel) <= 1e-9):
            raise ValueError("vertices: collinear vertices (three consecutive vertices on a line)")
        if np.any(rel < 0):
            raise ValueError("vertices: the polygon is not convex")
        area = 0.5 * float(np.sum(w[:, 0] * np.roll(w[:, 1], -1) - w[:, 1] * np.roll(w[:, 0], -1)))
        if area <= 1e-12 * scale * scale:
            raise ValueError("vertices: the polygon has zero area")
        normals = np.stack([e[:, 1], -e[:, 0]], axis=1) / lens[:, None]
        offsets = np.einsum("ij,ij->i", normals, v)
        for name, arr in (("vertices", v), ("normals", normals), ("offsets", offsets)):
            arr.setflags(write=False)
            object.__setattr__(self, name, arr)

    # --- constructors -----------------------------------------------------------------------------
    @classmethod
    def from_halfspaces(cls, A: ArrayLike, b: ArrayLike) -> ConvexPolygon:
        """Polygon ``{z : A z <= b}``. Rejects unbounded sets, empty interior and redundant rows
        (a redundant row breaks Assumption 4.b)."""
        AA = _finite_array(A, "A", (None, 2))
        bb = _finite_array(b, "b", (AA.shape[0],))
        m = AA.shape[0]
        if m < 3:
            raise ValueError(f"A: a bounded polygon needs at least 3 half-spaces, got {m}")
        norms = np.linalg.norm(AA, axis=1)
        if np.any(norms <= 0):
            raise ValueError("A: zero row")
        N, c = AA / norms[:, None], bb / norms
        for i in range(m):
            for j in range(i + 1, m):
                if np.allclose(N[i], N[j], atol=1e-12) and abs(c[i] - c[j]) <= 1e-12 * max(1.0, abs(c[i])):
                    raise ValueError(f"A, b: row {j} duplicates row {i} (redundant rows break Assumption 4.b)")
        # vertices: pairwise intersections satisfying every row
        scale = max(1.0, float(np.max(np.abs(c))))
        tol = 1e-9 * scale
        pts, owners = [], []
        for i in range(m):
            for j in range(i + 1, m):
                M = np.array([N[i], N[j]])
                if abs(np.linalg.det(M)) < 1e-12:
                    continue
                z = np.linalg.solve(M, [c[i], c[j]])
                if np.all(N @ z <= c + tol):
                    pts.append(z)
                    owners.append((i, j))
        if not pts:
            raise ValueError("A, b: the half-spaces have an empty interior or are unbounded")
        P = np.array(pts)
        # boundedness: every direction must be blocked (the normals positively span the plane)
        ang = np.sort(np.arctan2(N[:, 1], N[:, 0]))
        gaps = np.diff(np.concatenate([ang, [ang[0] + 2 * np.pi]]))
        if np.max(gaps) >= np.pi - 1e-12:
            raise ValueError("A, b: the half-spaces do not bound a polygon (unbounded)")
        # each row must support an edge of positive length
        for k in range(m):
            on = np.abs(P @ N[k] - c[k]) <= tol
            if np.sum(on) == 0:
                raise ValueError(f"A, b: row {k} is redundant (it does not touch the polygon)")
            Q = P[on]
            if np.max(np.linalg.norm(Q - Q[0], axis=1)) <= tol:
                raise ValueError(f"A, b: row {k} is redundant (it touches the polygon at a vertex only)")
        uniq: list[Array] = []
        for p in P:
            if all(np.linalg.norm(p - q) > tol for q in uniq):
                uniq.append(p)
        if len(uniq) < 3:
            raise ValueError("A, b: empty interior")
        return cls(np.array(uniq))

    @classmethod
    def rectangle(cls, width: float, height: float) -> ConvexPolygon:
        """Axis-aligned rectangle centred on the body origin."""
        w, h = _length(width, "width") / 2, _length(height, "height") / 2
        return cls(np.array([[-w, -h], [w, -h], [w, h], [-w, h]]))

    @classmethod
    def regular(cls, n: int, radius: float, phase: float = 0.0) -> ConvexPolygon:
        """Regular n-gon with circumradius ``radius`` centred on the body origin."""
        if not isinstance(n, (int, np.integer)) or n < 3:
            raise ValueError(f"n: a regular polygon needs an integer n >= 3, got {n!r}")
        r = _length(radius, "radius")
        t = float(phase) + 2 * np.pi * np.arange(n) / n
        return cls(r * np.stack([np.cos(t), np.sin(t)], axis=1))

    # --- eq. (24) ---------------------------------------------------------------------------------
    @property
    def num_constraints(self) -> int:
        return int(self.vertices.shape[0])

    def phi(self, b: ArrayLike) -> Array:
        return self.normals @ np.asarray(b, dtype=float) - self.offsets

    def grad_phi(self, b: ArrayLike) -> Array:
        return self.normals.copy()

    def hess_phi(self, b: ArrayLike) -> Array:
        return np.zeros((self.num_constraints, 2, 2))

    def A(self, pose: ArrayLike) -> Array:
        """A(x) = N R^T of eq. (24)."""
        x = as_pose(pose)
        return self.normals @ rotation(x[2]).T

    def b(self, pose: ArrayLike) -> Array:
        """b(x) = c + N R^T p of eq. (24)."""
        x = as_pose(pose)
        return self.offsets + self.A(x) @ x[:2]

    def dA_dx(self, pose: ArrayLike) -> Array:
        """dA/dx, shape (r, 2, 3): only theta enters, dA/dtheta = N (R J)^T = N J^T R^T."""
        x = as_pose(pose)
        out = np.zeros((self.num_constraints, 2, 3))
        out[:, :, 2] = self.normals @ _J.T @ rotation(x[2]).T
        return out

    def db_dx(self, pose: ArrayLike) -> Array:
        """db/dx, shape (r, 3): db/dp = N R^T, db/dtheta = (dA/dtheta) p."""
        x = as_pose(pose)
        out = np.empty((self.num_constraints, 3))
        out[:, :2] = self.A(x)
        out[:, 2] = self.dA_dx(x)[:, :, 2] @ x[:2]
        return out

    def support_body(self, direction: ArrayLike) -> Array:
        d = np.asarray(direction, dtype=float)
        return self.vertices[int(np.argmax(self.vertices @ d))].copy()

    def boundary(self, num: int = 256) -> Array:
        return self.vertices.copy()

    @cached_property
    def _radius(self) -> float:
        return float(np.max(np.linalg.norm(self.vertices, axis=1)))

    @property
    def bounding_radius(self) -> float:
        return self._radius

    @property
    def area(self) -> float:
        v = self.vertices
        return 0.5 * float(np.sum(v[:, 0] * np.roll(v[:, 1], -1) - v[:, 1] * np.roll(v[:, 0], -1)))

    def _pack(self) -> tuple[int, int, Array]:
        row = np.zeros(L.ROW)
        n = self.num_constraints
        row[L.POLY_V : L.POLY_V + 2 * n] = self.vertices.ravel()
        row[L.POLY_N : L.POLY_N + 2 * n] = self.normals.ravel()
        row[L.POLY_C : L.POLY_C + n] = self.offsets
        row[L.RADIUS] = self._radius
        return self.kind, n, row


# ================================================================================================
# Strictly convex sets, eq. (10) with Assumption 3
# ================================================================================================


class StrictlyConvexShape(Shape):
    """A strictly convex set given by smooth constraints (Assumption 3)."""

    strictly_convex: ClassVar[bool] = True


@dataclass(frozen=True, eq=False)
class Superellipse(StrictlyConvexShape):
    """``{b : (b1/a)^p + (b2/b)^p - 1 <= 0}`` for even ``p >= 4`` (paper Robots 1 and 5).

    Its curvature vanishes at the four axis tips (the Hessian is singular there), so the distance
    solver never relies on Newton steps alone near them.
    """

    a: float
    b: float
    p: int = 4

    kind: ClassVar[int] = L.KIND_SUPERELLIPSE
    _min_p: ClassVar[int] = 4

    def __post_init__(self) -> None:
        object.__setattr__(self, "a", _length(self.a, "a"))
        object.__setattr__(self, "b", _length(self.b, "b"))
        self._check_p()

    def _check_p(self) -> None:
        p = self.p
        if isinstance(p, float) and p.is_integer():
            p = int(p)
        if not isinstance(p, (int, np.integer)) or p < self._min_p or p % 2:
            raise ValueError(f"p: must be an even integer >= {self._min_p}, got {self.p!r}")
        object.__setattr__(self, "p", int(p))

    @property
    def num_constraints(self) -> int:
        return 1

    def phi(self, b: ArrayLike) -> Array:
        bb = np.asarray(b, dtype=float)
        return np.array([(bb[0] / self.a) ** self.p + (bb[1] / self.b) ** self.p - 1.0])

    def grad_phi(self, b: ArrayLike) -> Array:
        bb = np.asarray(b, dtype=float)
        p, a, c = self.p, self.a, self.b
        return np.array([[p * bb[0] ** (p - 1) / a**p, p * bb[1] ** (p - 1) / c**p]])

    def hess_phi(self, b: ArrayLike) -> Array:
        bb = np.asarray(b, dtype=float)
        p, a, c = self.p, self.a, self.b
        return np.array([[[p * (p - 1) * bb[0] ** (p - 2) / a**p, 0.0], [0.0, p * (p - 1) * bb[1] ** (p - 2) / c**p]]])

    def support_body(self, direction: ArrayLike) -> Array:
        d = np.asarray(direction, dtype=float)
        m = float(np.max(np.abs(d)))
        d = d / m if m > 0 else np.array([1.0, 0.0])  # any point will do for a zero direction
        u = np.array([self.a * d[0], self.b * d[1]])
        q = self.p / (self.p - 1.0)
        nq = (abs(u[0]) ** q + abs(u[1]) ** q) ** (1.0 / q)
        e = 1.0 / (self.p - 1.0)
        return np.array([self.a * np.sign(u[0]) * (abs(u[0]) / nq) ** e, self.b * np.sign(u[1]) * (abs(u[1]) / nq) ** e])

    def boundary(self, num: int = 256) -> Array:
        t = np.linspace(0.0, 2 * np.pi, num, endpoint=False)
        c, s = np.cos(t), np.sin(t)
        e = 2.0 / self.p
        return np.stack([self.a * np.sign(c) * np.abs(c) ** e, self.b * np.sign(s) * np.abs(s) ** e], axis=1)

    @cached_property
    def _radius(self) -> float:
        # max |b| on the boundary: dense sample of the first quadrant, then a golden-section polish
        e = 2.0 / self.p

        def r2(t: float) -> float:
            return (self.a * np.cos(t) ** e) ** 2 + (self.b * np.sin(t) ** e) ** 2

        ts = np.linspace(0.0, np.pi / 2, 2049)
        vals = (self.a * np.cos(ts) ** e) ** 2 + (self.b * np.abs(np.sin(ts)) ** e) ** 2
        k = int(np.argmax(vals))
        lo, hi = ts[max(k - 1, 0)], ts[min(k + 1, len(ts) - 1)]
        g = (np.sqrt(5) - 1) / 2
        for _ in range(80):
            m1, m2 = hi - g * (hi - lo), lo + g * (hi - lo)
            if r2(m1) > r2(m2):
                hi = m2
            else:
                lo = m1
        best = max(float(np.max(vals)), r2(0.5 * (lo + hi)))
        return float(np.sqrt(best)) * (1.0 + 1e-12)

    @property
    def bounding_radius(self) -> float:
        return self._radius

    def _pack(self) -> tuple[int, int, Array]:
        row = np.zeros(L.ROW)
        row[L.SE_A], row[L.SE_B], row[L.SE_P] = self.a, self.b, float(self.p)
        row[L.RADIUS] = self._radius
        return self.kind, 1, row


@dataclass(frozen=True, eq=False)
class Ellipse(Superellipse):
    """``{b : (b1/a)^2 + (b2/b)^2 - 1 <= 0}`` (paper Robot 4); strongly convex everywhere."""

    p: int = 2
    _min_p: ClassVar[int] = 2

    def _check_p(self) -> None:
        if self.p != 2:
            raise ValueError(f"p: an Ellipse has p = 2, got {self.p!r} (use Superellipse)")
        object.__setattr__(self, "p", 2)

    @cached_property
    def _radius(self) -> float:
        return max(self.a, self.b)


@dataclass(frozen=True, eq=False)
class DiscIntersection(StrictlyConvexShape):
    """Intersection of discs ``{b : |b - c_k|^2 - r_k^2 <= 0}`` (paper Robots 2 and 3).

    ``centers`` (k, 2) and ``radii`` (k,), body frame, at most ``MAX_DISCS`` (16) discs. Empty or
    zero-area intersections are rejected. A redundant disc -- one containing the intersection of the
    others, so that it owns no arc of the boundary (its constraint could never be active) -- is dropped:
    ``centers`` and ``radii`` hold the discs kept (in their given order) and ``dropped`` the input indices
    of the others. The boundary is precomputed as arcs in counter-clockwise order; ``corners`` (m, 2) are
    the points where two arcs meet (``corner_discs`` (m, 2): the discs of the arc ending and of the arc
    starting there), in the same order.
    """

    centers: Array
    radii: Array
    corners: Array = field(init=False, repr=False)
    corner_discs: NDArray[np.int64] = field(init=False, repr=False)
    dropped: tuple[int, ...] = field(init=False, repr=False)
    arcs: NDArray[np.float64] = field(init=False, repr=False)

    kind: ClassVar[int] = L.KIND_DISCS

    def __post_init__(self) -> None:
        c = _finite_array(self.centers, "centers", (None, 2))
        k = c.shape[0]
        r = _finite_array(self.radii, "radii", (k,))
        if k < 1:
            raise ValueError("centers: at least one disc is needed")
        if k > L.MAX_DISCS:
            raise ValueError(f"centers: at most {L.MAX_DISCS} discs are supported, got {k}")
        if np.any(r <= 0):
            raise ValueError("radii: every radius must be positive")
        _check_lengths(r, "radii")
        _check_coordinates(c, "centers")
        scale = float(np.max(r))
        tol = 1e-9 * scale
        # interior: Chebyshev-like centre maximising min_k (r_k - |b - c_k|)
        depth, _ = self._deepest(c, r)
        if depth <= 1e-9 * scale:
            raise ValueError("centers, radii: the discs' intersection is empty or has zero area")
        # the arcs of the boundary: on circle i, the angles inside every other disc; a disc with none of
        # positive length contains the others' intersection and is dropped. Equal discs: the first is kept.
        arcs_by_disc = [_circle_arcs(c, r, i, tol) for i in range(k)]
        keep = [i for i in range(k) if arcs_by_disc[i]]
        dropped = tuple(i for i in range(k) if not arcs_by_disc[i])
        if dropped:
            c, r = c[keep], r[keep]
            arcs_by_disc = [_circle_arcs(c, r, i, tol) for i in range(len(keep))]
        arcs = sorted((lo % (2 * np.pi), hi - lo, i) for i, iv in enumerate(arcs_by_disc) for lo, hi in iv)
        m = len(arcs)
        if m > L.MAX_CORNERS:  # cannot happen (at most 2k - 2 arcs); kept as a guard for the packed row
            raise ValueError(f"centers, radii: the boundary has {m} arcs, more than the {L.MAX_CORNERS} supported")
        corners, owners, table = [], [], []
        if m == 1:  # one arc: the whole circle of the one disc left (an arc cannot end where it starts)
            arcs = [(0.0, 2 * np.pi, arcs[0][2])]
        else:
            for q, (t0, span, i) in enumerate(arcs):
                start = c[i] + r[i] * np.array([np.cos(t0), np.sin(t0)])
                prev = arcs[q - 1]
                end_prev = c[prev[2]] + r[prev[2]] * np.array([np.cos(prev[0] + prev[1]), np.sin(prev[0] + prev[1])])
                if np.linalg.norm(start - end_prev) > 1e-6 * scale:  # arcs must chain into a closed curve
                    raise ValueError("centers, radii: could not trace the boundary of the intersection "
                                     "(nearly tangent discs?)")
                corners.append(start)
                owners.append((prev[2], i))
                on = np.abs(np.linalg.norm(start - c, axis=1) - r) <= tol
                if np.sum(on) > 2:
                    raise ValueError(
                        f"centers, radii: discs {[int(j) for j in np.flatnonzero(on)]} meet at one corner "
                        f"{start.tolist()}: their gradients there are linearly dependent (LICQ, Assumption 3.c)")
        for t0, span, i in arcs:
            table.append((i, t0, span))
        cr = np.array(corners, dtype=float).reshape(-1, 2)
        co = np.array(owners, dtype=np.int64).reshape(-1, 2)
        at = np.array(table, dtype=float).reshape(-1, 3)
        for name, arr in (("centers", c), ("radii", r), ("corners", cr), ("corner_discs", co), ("arcs", at)):
            arr.setflags(write=False)
            object.__setattr__(self, name, arr)
        object.__setattr__(self, "dropped", dropped)

    @staticmethod
    def _deepest(c: Array, r: Array) -> tuple[float, Array]:
        from scipy.optimize import minimize

        def neg_depth(z: Array) -> float:
            return -float(np.min(r - np.linalg.norm(z - c, axis=1)))

        best = None
        for z0 in list(c) + [c.mean(axis=0)]:
            res = minimize(neg_depth, z0, method="Nelder-Mead", options={"xatol": 1e-12, "fatol": 1e-14, "maxiter": 4000})
            if best is None or res.fun < best.fun:
                best = res
        assert best is not None
        return -float(best.fun), best.x

    @property
    def num_constraints(self) -> int:
        return int(self.radii.shape[0])

    def phi(self, b: ArrayLike) -> Array:
        bb = np.asarray(b, dtype=float)
        return np.sum((bb - self.centers) ** 2, axis=1) - self.radii**2

    def grad_phi(self, b: ArrayLike) -> Array:
        return 2.0 * (np.asarray(b, dtype=float) - self.centers)

    def hess_phi(self, b: ArrayLike) -> Array:
        return np.broadcast_to(2.0 * np.eye(2), (self.num_constraints, 2, 2)).copy()

    def support_body(self, direction: ArrayLike) -> Array:
        d = np.asarray(direction, dtype=float)
        nd = np.linalg.norm(d)
        u = d / nd if nd > 0 else np.array([1.0, 0.0])
        tol = 1e-12 * float(np.max(self.radii))
        best, best_val = None, -np.inf
        for k in range(self.num_constraints):
            p = self.centers[k] + self.radii[k] * u
            if np.all(np.linalg.norm(p - self.centers, axis=1) <= self.radii + tol):
                if p @ u > best_val:
                    best, best_val = p, p @ u
        for p in self.corners:
            if p @ u > best_val:
                best, best_val = p, p @ u
        assert best is not None
        return np.array(best)

    def boundary(self, num: int = 256) -> Array:
        t = np.linspace(0.0, 2 * np.pi, num, endpoint=False)
        pts = np.array([self.support_body([np.cos(a), np.sin(a)]) for a in t])
        # add the corners so the drawing is exact there
        allp = np.vstack([pts, self.corners])
        cen = allp.mean(axis=0)
        order = np.argsort(np.arctan2(allp[:, 1] - cen[1], allp[:, 0] - cen[0]))
        return allp[order]

    @cached_property
    def _radius(self) -> float:
        cand = list(self.corners)
        for k in range(self.num_constraints):
            nc = np.linalg.norm(self.centers[k])
            u = self.centers[k] / nc if nc > 0 else np.array([1.0, 0.0])
            for p in (self.centers[k] + self.radii[k] * u, self.centers[k] - self.radii[k] * u):
                if np.all(np.linalg.norm(p - self.centers, axis=1) <= self.radii + 1e-12 * self.radii.max()):
                    cand.append(p)
        # any boundary point's norm is at most the max over arc-extreme points and corners
        return float(max(np.linalg.norm(p) for p in cand)) * (1.0 + 1e-12) if cand else float("nan")

    @property
    def bounding_radius(self) -> float:
        return self._radius

    def _pack(self) -> tuple[int, int, Array]:
        row = np.zeros(L.ROW)
        k = self.num_constraints
        row[L.DI_C : L.DI_C + 2 * k] = self.centers.ravel()
        row[L.DI_R : L.DI_R + k] = self.radii
        nc = self.corners.shape[0]
        row[L.DI_NCORNER] = nc
        row[L.DI_NARC] = self.arcs.shape[0]
        row[L.DI_CORNER : L.DI_CORNER + 2 * nc] = self.corners.ravel()
        row[L.DI_OWNER : L.DI_OWNER + 2 * nc] = self.corner_discs.ravel()
        for m, (i, t0, span) in enumerate(self.arcs):
            row[L.DI_ARC_OWN + m] = i
            row[L.DI_NS + 2 * m], row[L.DI_NS + 2 * m + 1] = np.cos(t0), np.sin(t0)
            row[L.DI_NE + 2 * m], row[L.DI_NE + 2 * m + 1] = np.cos(t0 + span), np.sin(t0 + span)
            row[L.DI_BIG + m] = 2.0 if nc == 0 else (1.0 if span > np.pi else 0.0)
        row[L.RADIUS] = self._radius
        return self.kind, k, row


def _circle_arcs(c: Array, r: Array, i: int, tol: float) -> list[tuple[float, float]]:
    """The arcs of circle i inside every other disc, as angle intervals (lo, hi) with lo in [0, 2 pi),
    each longer than ``tol`` (a length); the whole circle is ``[(0, 2 pi)]``."""
    two_pi = 2 * np.pi
    iv = [(0.0, two_pi)]
    for j in range(len(r)):
        if j == i:
            continue
        d = float(np.linalg.norm(c[j] - c[i]))
        if d <= tol and abs(r[i] - r[j]) <= tol:  # the same disc twice: the first one keeps the arcs
            if j < i:
                return []
            continue
        if d + r[i] <= r[j]:
            continue  # circle i inside disc j: no cut
        if d + r[j] <= r[i] or d >= r[i] + r[j]:
            return []  # disc j inside disc i (circle i outside it), or the discs apart
        a = (r[i] ** 2 - r[j] ** 2 + d * d) / (2 * d)  # circle i meets circle j at angle +-alpha from c_j's direction
        alpha = float(np.arctan2(np.sqrt(max(r[i] ** 2 - a * a, 0.0)), a))
        phi = float(np.arctan2(c[j, 1] - c[i, 1], c[j, 0] - c[i, 0])) % two_pi
        lo = phi - alpha
        pieces = [(lo % two_pi, lo % two_pi + 2 * alpha)]
        if pieces[0][1] > two_pi:
            pieces = [(pieces[0][0], two_pi), (0.0, pieces[0][1] - two_pi)]
        out = []
        for a0, a1 in iv:
            for b0, b1 in pieces:
                lo2, hi2 = max(a0, b0), min(a1, b1)
                if hi2 > lo2:
                    out.append((lo2, hi2))
        iv = out
        if not iv:
            return []
    # join the two halves of an arc cut at angle 0
    iv.sort()
    if len(iv) >= 2 and iv[0][0] == 0.0 and iv[-1][1] == two_pi:
        first, last = iv.pop(0), iv.pop()
        iv.append((last[0], first[1] + two_pi))
    return [(lo, hi) for lo, hi in iv if (hi - lo) * r[i] > tol]


def _circle_circle(c1: Array, r1: float, c2: Array, r2: float) -> list[Array]:
    d = float(np.linalg.norm(c2 - c1))
    if d == 0 or d > r1 + r2 or d < abs(r1 - r2):
        return []
    a = (r1 * r1 - r2 * r2 + d * d) / (2 * d)
    h2 = r1 * r1 - a * a
    h = np.sqrt(max(h2, 0.0))
    e = (c2 - c1) / d
    m = c1 + a * e
    perp = np.array([-e[1], e[0]])
    if h == 0:
        return [m]
    return [m + h * perp, m - h * perp]
