"""The paper's NCBF formulations in one centralised QP (Rem. 6): eq. (35) for polygon pairs and
(16)-(19) or (23) for pairs with a strictly convex shape.

Notation follows the paper: pair (i, j) = (``pairs[q, 0]``, ``pairs[q, 1]``), always an agent i and an
agent or a static obstacle j; ``s = z*_i - z*_j``; ``x_dot = f + g u`` (eq. (1), (23c)); the NCBF
condition is ``h_dot >= -alpha(h - margin)`` (eq. (7) with Rem. 5). Multipliers and constraint values
come from :mod:`convex_nav.distance` (stationarity ``2 s + sum_k lambda^i_k grad_z A^i_k = 0``, polygon
rows ``A(x) z <= b(x)`` with unit outward normals, eq. (24)). Every row is linear in ``v = [u; aux]``.

Polygon - polygon pairs: eq. (35)
---------------------------------
Auxiliary variables ``lambda_dot^i`` (r_i) and ``lambda_dot^j`` (r_j) per pair, and

* (35b) ``Lambda_dot >= -alpha(h - margin)`` with Lambda_dot of eq. (32) at the fixed lambda*:
  ``Lambda_dot = lambda_dot^i (-1/2 A^i A^iT lambda*^iT - b^i) - lambda_dot^j b^j
  - 1/2 (lambda*^i A^i).(lambda*^i A_dot^i) - lambda*^i b_dot^i - lambda*^j b_dot^j`` where
  ``A_dot = dA/dtheta theta_dot`` and ``b_dot = db/dx . x_dot`` (affine in u);
* (35c) the two equality rows
  ``lambda_dot^i A^i + lambda*^i A_dot^i + lambda_dot^j A^j + lambda*^j A_dot^j = 0``;
* (35d) ``lambda_dot_k >= 0`` where ``lambda*_k < eps`` and (35e) ``|lambda_dot| <= M``, as aux bounds.

For an obstacle j, A^j and b^j are constant (``A_dot^j = b_dot^j = 0``). By Lem. 10 every feasible
``lambda_dot`` gives ``h_dot >= Lambda_dot`` (the (35d) set contains (31c)'s rows, so (35)'s feasible set
lies in (31)'s), hence ``predicted_hdot = Lambda_dot(u, lambda_dot)`` is a valid lower bound at the QP
solution. At a regular state its maximum over ``lambda_dot`` equals h_dot: with slacks
``sigma = b - A z`` the lambda_dot-part of (32) is ``-lambda_dot . sigma`` plus a term fixed by (35c),
and (35d) makes ``lambda_dot_k >= 0`` on every inactive row (sigma_k > 0), so the maximiser leaves them at 0.

Pairs with a strictly convex shape: (16)-(19) or (23)
----------------------------------------------------
With ``J_{2,eps}`` of eq. (22) empty (strict complementarity, Rem. 2), ``dz*/dx = [I 0] Q^{-1} V`` with
Q, V of (17), (18) over *all* constraints of both shapes (the ``diag(A)`` block pins lambda_dot of the
inactive ones to 0), and ``dh/dx = 2 s^T (dz*_i/dx - dz*_j/dx)`` (19): one row, no aux variables.
A polygon in a mixed pair enters through the same eq. (10) form (zero Hessian).

Otherwise eq. (23): aux ``z_dot`` (4) and ``lambda_dot`` (r_i + r_j) per pair with the rows (23b)
``2 s.(z_dot_i - z_dot_j) >= -alpha(h - margin)``, (23d) (4 equalities), (23e) for k in J_1, the
inequality ``grad_z A_k z_dot + grad_x A_k x_dot <= 0`` for k in ``J_{2,eps} \\ J_1`` (for k in both the
equality of (23e) already implies it), and (23f), (23h) as aux bounds (``lambda_dot_k = 0`` off J_0,
``>= 0`` on ``J_{2,eps}``, ``|.| <= M``).

*Singular Q (flagged route ``"envelope-singular"``; outside the paper).* At an axis tip of a superellipse
(p >= 4) the Hessian of its constraint is singular, so Assumption 3.b fails there; when both witness
points sit on such flat points (tip on tip, or a tip on a polygon edge) Q of (17) is singular, (16) has
no solution and Lem. 5/7 and Thm. 1 -- hence (23) -- do not apply ((23d) is then infeasible for most u,
which would freeze the rotation of the pair). z* and lambda* are still unique (Lem. 2, LICQ), so h is
differentiable with the value-function gradient ``sum_k lambda*_k grad_x A_k(x, z*)`` (the envelope row
of :mod:`shields.formulations`, proved there), which is also the limit of (19) from the neighbouring
regular states. That row is used for such a pair and the route is flagged. The test is on the reduced
KKT matrix ``[[grad_z^2 L, grad_z A_J0^T], [grad_z A_J0, 0]]`` (``reduced_kkt_rcond`` < ``RCOND_MIN``),
which is singular exactly when LICQ or the second-order condition (15) fails, whether or not J_{2,eps}
is empty (Q itself is singular whenever strict complementarity fails, which is (23)'s business).

Complementarity (23g) is bilinear. It is trivially satisfied for k in J_1 (row is an equality) and for
k off J_0 (lambda_dot_k = 0), so only ``B = J_{2,eps} ∩ J_0 \\ J_1`` matters. Each k in B has two
branches: (a) ``lambda_dot_k = 0`` or (b) the row ``grad_z A_k z_dot + grad_x A_k x_dot = 0``. The blocks
returned are the branch "(a) for every k in B" (a convex QP); ``blocks.branches`` lists the bound
vectors of all ``2^|B|`` combinations (default first) when ``|B| <= branch_cap`` (over the whole QP,
Rem. 6 couples the pairs), for a filter that solves each and keeps the feasible one of least cost --
which is then exactly the optimum of (23) with (23g). Beyond the cap only the default branch is
returned and the step is flagged (``last_capped``, ``capped_steps``).

*Why the default branch keeps Thm. 2.* Let ``F_u(x)`` be the set of u feasible for (23) (all pairs
jointly) and ``D(x)`` the u feasible for the default branch. Every point of the default branch satisfies
(23b)-(23f), (23h), (23i) and, because ``lambda_dot_k = 0`` for all k in B, also (23g); so
``D(x) ⊆ F_u(x)``. For the driftless models here (f = 0) and ``0 in U``, ``(u, z_dot, lambda_dot) = 0`` is
feasible for the default branch whenever ``h >= margin`` for every pair ((23b): ``0 >= -alpha(h -
margin)``; (23d), (23e) and the J_{2,eps} rows read ``0 = 0`` / ``0 <= 0``; the aux bounds contain 0).
Hence (23) is feasible on the whole safe set -- the hypothesis of Thm. 2 -- and the applied law
``u(x) in D(x) ⊆ F_u(x)`` is one of the laws Thm. 2 covers: its proof (App. E) only uses
``u(x) in F_u(x)``: part 1 takes limits of ``u(x_(p)) in F_u(x_(p))`` and shows they lie in F_u(x),
which holds a fortiori for ``u(x_(p)) in D(x_(p))``, and part 2 then yields ``h_dot >= -alpha(h - margin)``
along Filippov solutions. (The branch choice depends on x only through the index sets, which are Borel
functions of x, so measurability is kept.) The same argument covers each branch of the enumeration and
hence their least-cost selection.

``predicted_hdot`` per kept pair: Lambda_dot for (35), ``dh/dx . x_dot`` for (16)/(19) and
``2 s.(z_dot_i - z_dot_j)`` for (23) -- by Thm. 1 the latter equals the right derivative of h whenever
(23d)-(23g) hold (they then imply (21), whose solution is unique).

Not used here: the envelope formulation's discrete-time lookahead pieces (``res.pieces``); the paper's
own devices for switches are the eps-sets of (22) and (35d). ``eps`` is compared with the raw
multipliers and constraint values, whose units differ by shape (polygon rows: metres; disc rows: m^2;
superellipse rows: none), exactly as in (22).
"""

from __future__ import annotations

import itertools
from dataclasses import dataclass, field
from typing import TYPE_CHECKING

import numpy as np
from numpy.typing import NDArray

from convex_nav.geometry import ConvexPolygon, Shape
from shields.formulations import Blocks, Formulation, PairContext

if TYPE_CHECKING:
    from shields.ncbf import NCBFFilter

Array = NDArray[np.float64]

__all__ = ["PairKKT", "PaperBlocks", "PaperFormulation", "kkt_sensitivity", "pair_kkt", "reduced_kkt_rcond"]

#: |A_k(x, z*)| <= ACTIVE_TOL counts as active (J_0, eq. (20a)); lambda*_k > LAMBDA_TOL * max(1, max
#: lambda*) counts as strictly active (J_1, eq. (20b)).
ACTIVE_TOL = 1e-9
LAMBDA_TOL = 1e-10
#: reduced KKT matrix (or Q of (17)) with a reciprocal condition number below this is singular (see
#: "singular Q" in the module docstring).
RCOND_MIN = 1e-10


@dataclass
class PaperBlocks(Blocks):
    """:class:`~shields.formulations.Blocks` plus what the paper formulation adds.

    ``branches``: bound vectors ``(aux_lo, aux_hi, lo, hi)`` of every combination of the (23g) branches
    (the first equals the blocks' own bounds) or None if there is nothing to enumerate.
    ``routes``: per kept pair, "35", "16", "23" or "envelope-singular". ``ncbf_rows``: the row index of
    each kept pair's NCBF row ((35b), (19) or (23b)). ``pair_aux``: per kept pair, its (start, stop) in aux.
    ``P``, ``p0``: ``predicted_hdot(v) = P v + p0``. ``capped``: branches were not enumerated (flag).
    """

    branches: list[tuple[Array, Array, Array, Array]] | None = None
    routes: list[str] = field(default_factory=list)
    ncbf_rows: NDArray[np.int64] = field(default_factory=lambda: np.zeros(0, np.int64))
    pair_aux: NDArray[np.int64] = field(default_factory=lambda: np.zeros((0, 2), np.int64))
    branch_index: list[tuple[int, int]] = field(default_factory=list)
    P: Array = field(default_factory=lambda: np.zeros((0, 0)))
    p0: Array = field(default_factory=lambda: np.zeros(0))
    capped: bool = False


# ================================================================================================
# KKT quantities of (13)-(18) for one pair
# ================================================================================================


@dataclass
class PairKKT:
    """Eq. (13)-(18) at the KKT point of a pair; x = (x_i, x_j) is 6-dimensional, z = (z_i, z_j)."""

    s: Array  # z*_i - z*_j (2,)
    lam: Array  # lambda* (r,)
    A: Array  # A_k(x, z*) (r,)
    r_i: int
    hess_L: Array  # nabla_z^2 L (4, 4), eq. (41)
    grad_zA: Array  # nabla_z A (r, 4)
    grad_xA: Array  # nabla_x A (r, 6)
    grad_xz_L: Array  # nabla_x nabla_z L (4, 6)

    @property
    def Q(self) -> Array:
        """Eq. (17)."""
        r = self.lam.shape[0]
        Q = np.zeros((4 + r, 4 + r))
        Q[:4, :4] = self.hess_L
        Q[:4, 4:] = self.grad_zA.T
        Q[4:, :4] = self.lam[:, None] * self.grad_zA
        Q[4:, 4:] = np.diag(self.A)
        return Q

    @property
    def V(self) -> Array:
        """Eq. (18)."""
        return np.vstack([-self.grad_xz_L, -self.lam[:, None] * self.grad_xA])


def _side(shape: Shape, pose: Array, z: Array, lam: Array) -> tuple[Array, Array, Array, Array]:
    Gz = shape.grad_z(pose, z)
    Gx = shape.grad_x(pose, z)
    Hs = np.einsum("k,kij->ij", lam, shape.hess_z(pose, z))
    Mxz = np.einsum("k,kmi->im", lam, shape.grad_x_grad_z(pose, z))  # (2, 3): d(sum lam grad_z A)/dx
    return Gz, Gx, Hs, Mxz


def pair_kkt(shape_i: Shape, pose_i: Array, z_i: Array, lam_i: Array, A_i: Array,
             shape_j: Shape, pose_j: Array, z_j: Array, lam_j: Array, A_j: Array) -> PairKKT:
    """Assemble (13)-(18) for a pair from the distance core's KKT point."""
    ri, rj = lam_i.shape[0], lam_j.shape[0]
    Gzi, Gxi, Hi, Mi = _side(shape_i, pose_i, z_i, lam_i)
    Gzj, Gxj, Hj, Mj = _side(shape_j, pose_j, z_j, lam_j)
    I2 = np.eye(2)
    hess_L = np.block([[2 * I2 + Hi, -2 * I2], [-2 * I2, 2 * I2 + Hj]])
    grad_zA = np.zeros((ri + rj, 4))
    grad_zA[:ri, :2] = Gzi
    grad_zA[ri:, 2:] = Gzj
    grad_xA = np.zeros((ri + rj, 6))
    grad_xA[:ri, :3] = Gxi
    grad_xA[ri:, 3:] = Gxj
    grad_xz_L = np.zeros((4, 6))
    grad_xz_L[:2, :3] = Mi
    grad_xz_L[2:, 3:] = Mj
    return PairKKT(np.asarray(z_i - z_j, float), np.concatenate([lam_i, lam_j]), np.concatenate([A_i, A_j]),
                   ri, hess_L, grad_zA, grad_xA, grad_xz_L)


def reduced_kkt_rcond(kkt: PairKKT, J0: NDArray[np.bool_]) -> float:
    """Reciprocal condition number of ``[[grad_z^2 L, grad_z A_J0^T], [grad_z A_J0, 0]]`` (J_0 of (20a)).

    It is invertible exactly when LICQ (Assumption 3.c) and the second-order condition (15) on the
    tangent space of the active constraints hold -- the hypotheses of Lem. 7 and Thm. 1. Unlike Q of (17)
    it stays invertible when strict complementarity fails (a row of Q with ``lambda_k = A_k = 0`` is zero).
    """
    G = kkt.grad_zA[J0]
    m = G.shape[0]
    K = np.zeros((4 + m, 4 + m))
    K[:4, :4] = kkt.hess_L
    K[:4, 4:] = G.T
    K[4:, :4] = G
    sv = np.linalg.svd(K, compute_uv=False)
    return float(sv[-1] / sv[0]) if sv[0] > 0 else 0.0


def kkt_sensitivity(kkt: PairKKT) -> tuple[Array, Array, Array, float]:
    """Eq. (16) and (19): ``(dz*/dx (4, 6), dlambda*/dx (r, 6), dh/dx (6,), rcond(Q))``.

    Valid under strict complementarity (Lem. 7); the caller checks ``J_{2,eps}`` and ``rcond``.
    """
    Q = kkt.Q
    sv = np.linalg.svd(Q, compute_uv=False)
    rcond = float(sv[-1] / sv[0]) if sv[0] > 0 else 0.0
    if rcond < RCOND_MIN:
        nan = np.full((4, 6), np.nan)
        return nan, np.full((kkt.lam.shape[0], 6), np.nan), np.full(6, np.nan), rcond
    D = np.linalg.solve(Q, kkt.V)
    dz = D[:4]
    dh = 2.0 * kkt.s @ (dz[:2] - dz[2:])
    return dz, D[4:], dh, rcond


# ================================================================================================
# The formulation
# ================================================================================================


@dataclass
class _Piece:
    """One pair's contribution: rows ``lo <= Cu u + Ca aux_local <= hi``, aux bounds, prediction."""

    Cu: Array
    Ca: Array
    lo: Array
    hi: Array
    aux_lo: Array
    aux_hi: Array
    pu: Array
    pa: Array
    p0: float
    route: str
    branch: list[tuple[int, int]]  # (local aux index, local row index) of the k in B


class PaperFormulation(Formulation):
    """Eq. (35) for polygon pairs, (16)/(19) or (23) for pairs with a strictly convex shape (Rem. 6)."""

    name = "paper"
    branch_cap = 4
    """Largest total number of (23g) indices (over the whole QP) whose 2^k branches are enumerated."""

    def __init__(self, filt: NCBFFilter):
        super().__init__(filt)
        self.last_routes: list[str] = []
        self.last_capped = False
        self.capped_steps = 0
        self.route_counts: dict[str, int] = {}

    # --------------------------------------------------------------------------------------------
    def _shape_pose(self, k: int, X: Array) -> tuple[Shape, Array]:
        f = self.filt
        if k < f.n:
            return f.shapes[k], X[k]
        return f.obstacles[k - f.n], f.obstacle_poses[k - f.n]

    def _xdot_map(self, k: int, ctx: PairContext) -> tuple[Array, Array]:
        """``x_dot_k = T u + f0`` (3, n_u), (3,); zero for obstacles."""
        f = self.filt
        T = np.zeros((3, f.n_u))
        if k >= f.n:
            return T, np.zeros(3)
        o, m = f.u_offsets[k], f.m_dims[k]
        T[:, o : o + m] = ctx.G[k, :, :m]
        return T, ctx.F[k].copy()

    # --------------------------------------------------------------------------------------------
    def build(self, ctx: PairContext) -> PaperBlocks:
        f = self.filt
        res = ctx.res
        pieces: list[_Piece] = []
        for q in ctx.keep:
            i, j = int(ctx.pairs[q, 0]), int(ctx.pairs[q, 1])
            Si, xi = self._shape_pose(i, ctx.X)
            Sj, xj = self._shape_pose(j, ctx.X)
            Ti, fi = self._xdot_map(i, ctx)
            Tj, fj = self._xdot_map(j, ctx)
            ri, rj = Si.num_constraints, Sj.num_constraints
            lam_i = res.multipliers_a[q, :ri].copy()
            lam_j = res.multipliers_b[q, :rj].copy()
            bound = float(-f.alpha(np.array(res.h[q] - f.config.margin)))
            if isinstance(Si, ConvexPolygon) and isinstance(Sj, ConvexPolygon):
                pieces.append(self._polygon_pair(Si, xi, lam_i, Ti, fi, Sj, xj, lam_j, Tj, fj, bound))
            else:
                kkt = pair_kkt(Si, xi, res.point_a[q].copy(), lam_i, res.constraints_a[q, :ri].copy(),
                               Sj, xj, res.point_b[q].copy(), lam_j, res.constraints_b[q, :rj].copy())
                T = np.vstack([Ti, Tj])
                f0 = np.concatenate([fi, fj])
                env = np.concatenate([res.grad_a[q, 0], res.grad_b[q, 0]])
                pieces.append(self._convex_pair(kkt, T, f0, bound, env))
        return self._assemble(pieces)

    # --- eq. (35) --------------------------------------------------------------------------------
    def _polygon_pair(self, Si: ConvexPolygon, xi: Array, lam_i: Array, Ti: Array, fi: Array,
                      Sj: ConvexPolygon, xj: Array, lam_j: Array, Tj: Array, fj: Array,
                      bound: float) -> _Piece:
        cfg = self.filt.config
        M = cfg.big_m
        Ai, bi = Si.A(xi), Si.b(xi)
        Aj, bj = Sj.A(xj), Sj.b(xj)
        dAi = Si.dA_dx(xi)[:, :, 2]  # dA/dtheta (r, 2)
        dAj = Sj.dA_dx(xj)[:, :, 2]
        dbi, dbj = Si.db_dx(xi), Sj.db_dx(xj)  # (r, 3)
        w = lam_i @ Ai  # lambda*^i A^i = -2 s^T
        e3 = np.array([0.0, 0.0, 1.0])
        # (32): coefficients on lambda_dot^i, lambda_dot^j and on x_dot_i, x_dot_j
        lin_i = -0.5 * (Ai @ w) - bi
        lin_j = -bj
        ci = -(lam_i @ dbi) - 0.5 * float(w @ (lam_i @ dAi)) * e3
        cj = -(lam_j @ dbj)
        pu = ci @ Ti + cj @ Tj
        p0 = float(ci @ fi + cj @ fj)
        pa = np.concatenate([lin_i, lin_j])
        # (35c): lambda_dot^i A^i + lambda_dot^j A^j + theta_dot_i (lam_i dA_i) + theta_dot_j (lam_j dA_j) = 0
        Ca_eq = np.hstack([Ai.T, Aj.T])  # (2, r)
        gi, gj = lam_i @ dAi, lam_j @ dAj  # (2,)
        Cu_eq = np.outer(gi, Ti[2]) + np.outer(gj, Tj[2])
        k_eq = gi * fi[2] + gj * fj[2]
        Cu = np.vstack([pu[None, :], Cu_eq])
        Ca = np.vstack([pa[None, :], Ca_eq])
        lo = np.concatenate([[bound - p0], -k_eq])
        hi = np.concatenate([[np.inf], -k_eq])
        # (35d), (35e)
        lam = np.concatenate([lam_i, lam_j])
        aux_lo = np.where(lam < cfg.eps, 0.0, -M)
        aux_hi = np.full(lam.shape[0], M)
        return _Piece(Cu, Ca, lo, hi, aux_lo, aux_hi, pu, pa, p0, "35", [])

    # --- eq. (16)-(19) / (23) ----------------------------------------------------------------------
    def _convex_pair(self, kkt: PairKKT, T: Array, f0: Array, bound: float, env: Array) -> _Piece:
        cfg = self.filt.config
        lam, A = kkt.lam, kkt.A
        J1 = lam > LAMBDA_TOL * max(1.0, float(lam.max(initial=0.0)))
        J0 = (np.abs(A) <= ACTIVE_TOL) | J1
        J2e = (lam < cfg.eps) & (A > -cfg.eps)  # eq. (22)
        n_u = T.shape[1]
        if reduced_kkt_rcond(kkt, J0) < RCOND_MIN:  # SSOSC / Assumption 3.b fails: see "singular Q"
            dh, route = env, "envelope-singular"
        elif J2e.any():
            return self._eq23(kkt, T, f0, bound, J0, J1, J2e, "23", n_u)
        else:
            _, _, dh, _ = kkt_sensitivity(kkt)
            route = "16"
            if not np.all(np.isfinite(dh)):
                dh, route = env, "envelope-singular"
        pu = dh @ T
        p0 = float(dh @ f0)
        return _Piece(pu[None, :], np.zeros((1, 0)), np.array([bound - p0]), np.array([np.inf]),
                      np.zeros(0), np.zeros(0), pu, np.zeros(0), p0, route, [])

    def _eq23(self, kkt: PairKKT, T: Array, f0: Array, bound: float, J0: NDArray[np.bool_],
              J1: NDArray[np.bool_], J2e: NDArray[np.bool_], route: str, n_u: int) -> _Piece:
        M = self.filt.config.big_m
        r = kkt.lam.shape[0]
        na = 4 + r  # aux = [z_dot (4); lambda_dot (r)]
        s = kkt.s
        rows_u, rows_a, lo, hi = [], [], [], []
        # (23b)
        pa = np.zeros(na)
        pa[:2], pa[2:4] = 2 * s, -2 * s
        rows_u.append(np.zeros(n_u))
        rows_a.append(pa)
        lo.append(bound)
        hi.append(np.inf)
        # (23d): hess_L z_dot + grad_zA^T lambda_dot + grad_xz_L (T u + f0) = 0
        Cd_u = kkt.grad_xz_L @ T
        Cd_a = np.hstack([kkt.hess_L, kkt.grad_zA.T])
        kd = kkt.grad_xz_L @ f0
        for d in range(4):
            rows_u.append(Cd_u[d])
            rows_a.append(Cd_a[d])
            lo.append(-kd[d])
            hi.append(-kd[d])
        # (23e) on J_1 (equality) and the J_{2,eps} inequality on J_{2,eps} \ J_1
        Ck_u = kkt.grad_xA @ T
        kk = kkt.grad_xA @ f0
        branch: list[tuple[int, int]] = []
        for k in range(r):
            if not (J1[k] or J2e[k]):
                continue
            a = np.zeros(na)
            a[:4] = kkt.grad_zA[k]
            rows_u.append(Ck_u[k])
            rows_a.append(a)
            hi.append(-kk[k])
            if J1[k]:
                lo.append(-kk[k])
            else:
                lo.append(-np.inf)
                if J0[k]:
                    branch.append((4 + k, len(lo) - 1))
        # (23f), (23h)
        aux_lo = np.full(na, -M)
        aux_hi = np.full(na, M)
        lam_lo = np.where(J2e & J0, 0.0, -M)
        lam_hi = np.full(r, M)
        lam_lo[~J0] = 0.0
        lam_hi[~J0] = 0.0
        aux_lo[4:], aux_hi[4:] = lam_lo, lam_hi
        # default branch of (23g): lambda_dot_k = 0 for every k in B
        for ka, _ in branch:
            aux_hi[ka] = 0.0
        return _Piece(np.array(rows_u), np.array(rows_a), np.array(lo), np.array(hi), aux_lo, aux_hi,
                      np.zeros(n_u), pa, 0.0, route, branch)

    # --------------------------------------------------------------------------------------------
    def _assemble(self, pieces: list[_Piece]) -> PaperBlocks:
        f = self.filt
        n_u = f.n_u
        n_aux = int(sum(p.Ca.shape[1] for p in pieces))
        n_rows = int(sum(p.Cu.shape[0] for p in pieces))
        K = len(pieces)
        C = np.zeros((n_rows, n_u + n_aux))
        lo = np.empty(n_rows)
        hi = np.empty(n_rows)
        aux_lo = np.empty(n_aux)
        aux_hi = np.empty(n_aux)
        P = np.zeros((K, n_u + n_aux))
        p0 = np.zeros(K)
        ncbf_rows = np.zeros(K, np.int64)
        pair_aux = np.zeros((K, 2), np.int64)
        branch_index: list[tuple[int, int]] = []
        ro = ao = 0
        for k, p in enumerate(pieces):
            nr, na = p.Cu.shape[0], p.Ca.shape[1]
            C[ro : ro + nr, :n_u] = p.Cu
            C[ro : ro + nr, n_u + ao : n_u + ao + na] = p.Ca
            lo[ro : ro + nr], hi[ro : ro + nr] = p.lo, p.hi
            aux_lo[ao : ao + na], aux_hi[ao : ao + na] = p.aux_lo, p.aux_hi
            P[k, :n_u] = p.pu
            P[k, n_u + ao : n_u + ao + na] = p.pa
            p0[k] = p.p0
            ncbf_rows[k] = ro
            pair_aux[k] = (ao, ao + na)
            branch_index.extend((ao + a, ro + rr) for a, rr in p.branch)
            ro += nr
            ao += na
        routes = [p.route for p in pieces]
        for rt in routes:
            self.route_counts[rt] = self.route_counts.get(rt, 0) + 1
        self.last_routes = routes
        capped = len(branch_index) > self.branch_cap
        self.last_capped = capped
        if capped:
            self.capped_steps += 1
        branches = None
        if branch_index and not capped:
            branches = []
            for combo in itertools.product((0, 1), repeat=len(branch_index)):
                alo, ahi, blo, bhi = aux_lo.copy(), aux_hi.copy(), lo.copy(), hi.copy()
                for choice, (ka, kr) in zip(combo, branch_index):
                    if choice:  # (23g) branch (b): the row is an equality, lambda_dot_k >= 0 free
                        ahi[ka] = f.config.big_m
                        blo[kr] = bhi[kr]
                branches.append((alo, ahi, blo, bhi))

        def predicted(v: Array, P: Array = P, p0: Array = p0) -> Array:
            return P @ v + p0

        return PaperBlocks(C=C, lo=lo, hi=hi, n_aux=n_aux, aux_lo=aux_lo, aux_hi=aux_hi,
                           predicted_hdot=predicted, branches=branches, routes=routes, ncbf_rows=ncbf_rows,
                           pair_aux=pair_aux, branch_index=branch_index, P=P, p0=p0, capped=capped)
