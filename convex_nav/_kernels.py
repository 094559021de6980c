"""Compiled (numba) minimum-distance kernels for all pair classes.

Everything here works on the packed rows of :mod:`convex_nav._layout`. Public entry point:
:func:`batch_distance`. The Python API and the maths are documented in :mod:`convex_nav.distance`.

Method, by pair class (paper Sec. III, IV, VI):

* polygon-polygon: separating-axis test over all edge normals (exact overlap and penetration depth),
  then the exact minimum over vertex-edge point-segment distances; the support faces facing each other
  give the optimal set Z* (a segment when edges are parallel: two extreme witness pairs) and the unique
  dual solution lambda* of (26) from the stationarity condition (28a) on the active rows (29).
* pairs with a strictly convex shape: in 2-D the separation along a unit direction u(psi) is
  ``f(psi) = min_{b in B} u.b - max_{a in A} u.a``; ``max_psi f = distance`` when the sets are apart
  and ``f`` is strictly concave where it is positive (``f'' = -(rho_A + rho_B) - f`` with rho the
  radii of curvature), so the optimum is the unique root of ``f'(psi) = t.(sigma_B(-u) - sigma_A(u))``
  on that arc. It is found by a bracketed, safeguarded Newton iteration on ``f'`` (bisection wherever
  the curvature vanishes -- superellipse tips and flat sides -- or a polygon edge makes a kink; a
  polygon edge kink is then resolved exactly by taking the edge normal). A positive starting direction
  comes from the warm start, the centre line, or a GJK iteration on the support maps, which also
  decides intersection.
"""

from __future__ import annotations

import numpy as np
from numba import njit

from convex_nav._layout import (
    DI_C,
    DI_CORNER,
    DI_NCORNER,
    DI_OWNER,
    DI_R,
    KIND_DISCS,
    KIND_POLYGON,
    MAX_R,
    POLY_C,
    POLY_N,
    POLY_V,
    RADIUS,
    SE_A,
    SE_B,
    SE_P,
)

# output columns of the float result matrix
O_DIST, O_H, O_PEN, O_INT = 0, 1, 2, 3
O_PA, O_PB, O_U = 4, 6, 8
O_NWIT = 10
O_W0A, O_W0B, O_W1A, O_W1B = 11, 13, 15, 17
O_STATUS, O_ITERS, O_PSI = 19, 20, 21
O_GRAD = 22  # 2 witness pairs x (grad_a(3), grad_b(3)) = 12 columns
O_NPIECE = O_GRAD + 12
MAX_PIECES = 16
O_PIECE = O_NPIECE + 1  # per piece: h_k, grad_a(3), grad_b(3)
PIECE_W = 7
NOUT = O_PIECE + PIECE_W * MAX_PIECES

STATUS_OK = 0
STATUS_MAXITER = 1

_INF = np.inf
_NSAMPLE = 64


# --------------------------------------------------------------------------------------------------
# support maps
# --------------------------------------------------------------------------------------------------
@njit(cache=True)
def _support_body(kind, cnt, row, bx, by):
    """Body-frame support point for direction (bx, by): returns (vx, vy, feature, rho).

    feature: polygon vertex index; 0 for superellipses; disc index k (on arc k) or 100 + corner index.
    rho: radius of curvature of the boundary at the point (0 at corners / vertices, inf where flat).
    """
    m0 = max(abs(bx), abs(by))
    if m0 > 0.0:
        bx /= m0
        by /= m0
    else:  # a zero direction: any point of the shape will do
        bx = 1.0
        by = 0.0
    if kind == KIND_POLYGON:
        best = -_INF
        bi = 0
        for i in range(cnt):
            val = row[POLY_V + 2 * i] * bx + row[POLY_V + 2 * i + 1] * by
            if val > best:
                best = val
                bi = i
        return row[POLY_V + 2 * bi], row[POLY_V + 2 * bi + 1], bi, 0.0
    elif kind == KIND_DISCS:
        nrm = np.sqrt(bx * bx + by * by)
        ux = bx / nrm
        uy = by / nrm
        best = -_INF
        vx = 0.0
        vy = 0.0
        feat = -1
        rho = 0.0
        rmax = 0.0
        for k in range(cnt):
            if row[DI_R + k] > rmax:
                rmax = row[DI_R + k]
        tol = 1e-12 * rmax
        for k in range(cnt):
            r = row[DI_R + k]
            px = row[DI_C + 2 * k] + r * ux
            py = row[DI_C + 2 * k + 1] + r * uy
            ok = True
            for j in range(cnt):
                if j == k:
                    continue
                dx = px - row[DI_C + 2 * j]
                dy = py - row[DI_C + 2 * j + 1]
                rj = row[DI_R + j]
                if np.sqrt(dx * dx + dy * dy) > rj + tol:
                    ok = False
                    break
            if ok:
                val = px * ux + py * uy
                if val > best:
                    best = val
                    vx = px
                    vy = py
                    feat = k
                    rho = r
        nc = int(row[DI_NCORNER])
        for m in range(nc):
            px = row[DI_CORNER + 2 * m]
            py = row[DI_CORNER + 2 * m + 1]
            val = px * ux + py * uy
            if val > best:
                best = val
                vx = px
                vy = py
                feat = 100 + m
                rho = 0.0
        return vx, vy, feat, rho
    else:
        a = row[SE_A]
        b = row[SE_B]
        p = row[SE_P]
        ux = a * bx
        uy = b * by
        if p == 2.0:
            nq = np.sqrt(ux * ux + uy * uy)
            vx = a * ux / nq
            vy = b * uy / nq
        else:
            ax = abs(ux)
            ay = abs(uy)
            m = max(ax, ay)
            ax /= m
            ay /= m
            q = p / (p - 1.0)
            e = 1.0 / (p - 1.0)
            nq = (ax**q + ay**q) ** (1.0 / q)
            vx = a * (ax / nq) ** e
            vy = b * (ay / nq) ** e
            if ux < 0:
                vx = -vx
            if uy < 0:
                vy = -vy
        # radius of curvature of phi = (x/a)^p + (y/b)^p - 1 = 0 at (vx, vy)
        gx = p * (vx / a) ** (p - 1.0) / a
        gy = p * (vy / b) ** (p - 1.0) / b
        hxx = p * (p - 1.0) * (vx / a) ** (p - 2.0) / (a * a)
        hyy = p * (p - 1.0) * (vy / b) ** (p - 2.0) / (b * b)
        den = hxx * gy * gy + hyy * gx * gx
        g2 = gx * gx + gy * gy
        if den <= 0.0:
            rho = _INF
        else:
            rho = g2 * np.sqrt(g2) / den
        return vx, vy, 0, rho


@njit(cache=True)
def _support(kind, cnt, row, px, py, c, s, dx, dy):
    """World support point of a shape at pose (px, py, angle with cos c, sin s) for direction d."""
    bx = c * dx + s * dy
    by = -s * dx + c * dy
    vx, vy, feat, rho = _support_body(kind, cnt, row, bx, by)
    return px + c * vx - s * vy, py + s * vx + c * vy, feat, rho


@njit(cache=True)
def _eval(psi, ka, na, ra, pa, ca, sa, kb, nb, rb, pb, cb, sb):
    """f(psi), f'(psi), curvature term, witness points and features (see module docstring)."""
    ux = np.cos(psi)
    uy = np.sin(psi)
    ax, ay, fa, rhoa = _support(ka, na, ra, pa[0], pa[1], ca, sa, ux, uy)
    bx, by, fb, rhob = _support(kb, nb, rb, pb[0], pb[1], cb, sb, -ux, -uy)
    dx = bx - ax
    dy = by - ay
    f = ux * dx + uy * dy
    g = -uy * dx + ux * dy
    return f, g, rhoa + rhob, ax, ay, bx, by, fa, fb


# --------------------------------------------------------------------------------------------------
# 1-D optimisation over the direction angle
# --------------------------------------------------------------------------------------------------
@njit(cache=True)
def _refine(psi0, step0, scale, ka, na, ra, pa, ca, sa, kb, nb, rb, pb, cb, sb):
    """Root of f'(psi) (a local maximum of f) near psi0 by bracketing + safeguarded Newton.

    Returns (psi_lo, psi_hi, psi_best, iterations, converged). At a kink of f (polygon edge) the
    bracket collapses on it with f' changing sign.
    """
    f0, g0, rho0, _, _, _, _, _, _ = _eval(psi0, ka, na, ra, pa, ca, sa, kb, nb, rb, pb, cb, sb)
    gtol = 1e-15 * scale
    iters = 0
    if abs(g0) <= gtol:
        return psi0, psi0, psi0, iters, True
    sgn = 1.0 if g0 > 0 else -1.0
    # size the bracket search by a Newton step (1.5 x, so that it usually lands past the root) unless
    # that step is long (near a flat side the curvature term is small and Newton overshoots wildly)
    step = step0
    den = rho0 + f0
    if den > 0 and den < _INF:
        nstep = abs(g0) / den
        if nstep < step or (step0 >= 1e-3 and nstep < 0.1):  # not from a near-touching start (step0 tiny)
            step = max(nstep * 1.5, 1e-14)
    x0 = psi0
    x1 = psi0
    g1 = g0
    for _ in range(80):
        iters += 1
        x1 = x0 + sgn * step
        _, g1, _, _, _, _, _, _, _ = _eval(x1, ka, na, ra, pa, ca, sa, kb, nb, rb, pb, cb, sb)
        if g1 == 0.0 or (g1 > 0) != (g0 > 0):
            break
        x0 = x1
        step = min(2.0 * step, 0.5)
    if g1 == 0.0:
        return x1, x1, x1, iters, True
    if sgn > 0:
        lo, hi = x0, x1
    else:
        lo, hi = x1, x0
    # now g(lo) > 0 > g(hi)
    best = x0
    gbest = abs(g0) if x0 == psi0 else _INF
    x = 0.5 * (lo + hi)
    converged = False
    width_old = hi - lo
    for _ in range(200):
        iters += 1
        f, g, rho, _, _, _, _, _, _ = _eval(x, ka, na, ra, pa, ca, sa, kb, nb, rb, pb, cb, sb)
        if abs(g) < gbest:
            gbest = abs(g)
            best = x
        if abs(g) <= gtol:
            converged = True
            break
        if g > 0:
            lo = x
        else:
            hi = x
        width = hi - lo
        if width <= 4e-16 * (1.0 + abs(lo)):
            converged = True
            break
        den = rho + f
        xn = 0.5 * (lo + hi)
        # Newton inside the bracket while its steps at least halve (rtsafe); a step no shorter than half
        # the previous one means ping-pong where the curvature changes fast (next to a flat side): bisect
        if den > 0 and den < _INF:
            dx = g / den
            cand = x + dx
            if cand > lo and cand < hi and abs(dx) <= 0.5 * width_old:
                xn = cand
        width_old = abs(xn - x)
        if xn == x:
            xn = 0.5 * (lo + hi)
        x = xn
    return lo, hi, best, iters, converged


@njit(cache=True)
def _golden_max(lo, hi, ka, na, ra, pa, ca, sa, kb, nb, rb, pb, cb, sb):
    """Maximum of f on [lo, hi] by golden-section search (used for penetration depth)."""
    gr = 0.6180339887498949
    m1 = hi - gr * (hi - lo)
    m2 = lo + gr * (hi - lo)
    f1, _, _, _, _, _, _, _, _ = _eval(m1, ka, na, ra, pa, ca, sa, kb, nb, rb, pb, cb, sb)
    f2, _, _, _, _, _, _, _, _ = _eval(m2, ka, na, ra, pa, ca, sa, kb, nb, rb, pb, cb, sb)
    for _ in range(90):
        if f1 > f2:
            hi = m2
            m2 = m1
            f2 = f1
            m1 = hi - gr * (hi - lo)
            f1, _, _, _, _, _, _, _, _ = _eval(m1, ka, na, ra, pa, ca, sa, kb, nb, rb, pb, cb, sb)
        else:
            lo = m1
            m1 = m2
            f1 = f2
            m2 = lo + gr * (hi - lo)
            f2, _, _, _, _, _, _, _, _ = _eval(m2, ka, na, ra, pa, ca, sa, kb, nb, rb, pb, cb, sb)
        if hi - lo < 1e-15:
            break
    return 0.5 * (lo + hi)


# --------------------------------------------------------------------------------------------------
# GJK on the support maps of K = A - B (intersection test and a separating start direction)
# --------------------------------------------------------------------------------------------------
@njit(cache=True)
def _gjk(d0x, d0y, scale, ka, na, ra, pa, ca, sa, kb, nb, rb, pb, cb, sb):
    """Returns (status, vx, vy, zax, zay, zbx, zby): status 1 separated (direction -v has f > 0),
    2 intersecting/touching (z_a = z_b is a common point), 0 undecided."""
    W = np.zeros((3, 2))
    WA = np.zeros((3, 2))
    WB = np.zeros((3, 2))
    lam = np.zeros(3)
    ax, ay, _, _ = _support(ka, na, ra, pa[0], pa[1], ca, sa, d0x, d0y)
    bx, by, _, _ = _support(kb, nb, rb, pb[0], pb[1], cb, sb, -d0x, -d0y)
    W[0, 0] = ax - bx
    W[0, 1] = ay - by
    WA[0, 0], WA[0, 1], WB[0, 0], WB[0, 1] = ax, ay, bx, by
    lam[0] = 1.0
    n = 1
    vx, vy = W[0, 0], W[0, 1]
    abstol = 1e-13 * scale
    for _ in range(128):
        vv = vx * vx + vy * vy
        if vv <= abstol * abstol:
            break
        ax, ay, _, _ = _support(ka, na, ra, pa[0], pa[1], ca, sa, -vx, -vy)
        bx, by, _, _ = _support(kb, nb, rb, pb[0], pb[1], cb, sb, vx, vy)
        wx = ax - bx
        wy = ay - by
        vw = vx * wx + vy * wy
        if vw > 0.0:
            return 1, vx, vy, 0.0, 0.0, 0.0, 0.0
        if vv - vw <= 1e-14 * vv:
            break
        W[n, 0], W[n, 1] = wx, wy
        WA[n, 0], WA[n, 1], WB[n, 0], WB[n, 1] = ax, ay, bx, by
        n += 1
        # closest point of conv(W[:n]) to the origin, reduce the simplex (Johnson, 2-D)
        if n == 2:
            ex = W[1, 0] - W[0, 0]
            ey = W[1, 1] - W[0, 1]
            ee = ex * ex + ey * ey
            t = 0.0 if ee == 0 else -(W[0, 0] * ex + W[0, 1] * ey) / ee
            if t <= 0.0:
                W[0], WA[0], WB[0] = W[0].copy(), WA[0].copy(), WB[0].copy()
                n = 1
                lam[0] = 1.0
            elif t >= 1.0:
                W[0], WA[0], WB[0] = W[1].copy(), WA[1].copy(), WB[1].copy()
                n = 1
                lam[0] = 1.0
            else:
                lam[0] = 1.0 - t
                lam[1] = t
        else:
            # triangle: origin inside?
            c0 = (W[1, 0] - W[0, 0]) * (-W[0, 1]) - (W[1, 1] - W[0, 1]) * (-W[0, 0])
            c1 = (W[2, 0] - W[1, 0]) * (-W[1, 1]) - (W[2, 1] - W[1, 1]) * (-W[1, 0])
            c2 = (W[0, 0] - W[2, 0]) * (-W[2, 1]) - (W[0, 1] - W[2, 1]) * (-W[2, 0])
            if (c0 >= 0 and c1 >= 0 and c2 >= 0) or (c0 <= 0 and c1 <= 0 and c2 <= 0):
                # barycentric coordinates of the origin
                area = (W[1, 0] - W[0, 0]) * (W[2, 1] - W[0, 1]) - (W[1, 1] - W[0, 1]) * (W[2, 0] - W[0, 0])
                if area == 0.0:
                    l0, l1, l2 = 1.0 / 3.0, 1.0 / 3.0, 1.0 / 3.0
                else:
                    l0 = c1 / area
                    l1 = c2 / area
                    l2 = c0 / area
                zax = l0 * WA[0, 0] + l1 * WA[1, 0] + l2 * WA[2, 0]
                zay = l0 * WA[0, 1] + l1 * WA[1, 1] + l2 * WA[2, 1]
                return 2, 0.0, 0.0, zax, zay, zax, zay
            bestd = _INF
            bi = 0
            bj = 1
            bt = 0.0
            for e in range(3):
                i = e
                j = (e + 1) % 3
                ex = W[j, 0] - W[i, 0]
                ey = W[j, 1] - W[i, 1]
                ee = ex * ex + ey * ey
                t = 0.0 if ee == 0 else -(W[i, 0] * ex + W[i, 1] * ey) / ee
                t = min(max(t, 0.0), 1.0)
                qx = W[i, 0] + t * ex
                qy = W[i, 1] + t * ey
                dq = qx * qx + qy * qy
                if dq < bestd:
                    bestd = dq
                    bi, bj, bt = i, j, t
            Wi, WAi, WBi = W[bi].copy(), WA[bi].copy(), WB[bi].copy()
            Wj, WAj, WBj = W[bj].copy(), WA[bj].copy(), WB[bj].copy()
            W[0], WA[0], WB[0] = Wi, WAi, WBi
            W[1], WA[1], WB[1] = Wj, WAj, WBj
            n = 2
            lam[0] = 1.0 - bt
            lam[1] = bt
        vx = 0.0
        vy = 0.0
        for i in range(n):
            vx += lam[i] * W[i, 0]
            vy += lam[i] * W[i, 1]
    zax = 0.0
    zay = 0.0
    zbx = 0.0
    zby = 0.0
    for i in range(n):
        zax += lam[i] * WA[i, 0]
        zay += lam[i] * WA[i, 1]
        zbx += lam[i] * WB[i, 0]
        zby += lam[i] * WB[i, 1]
    if vx * vx + vy * vy <= (1e-11 * scale) ** 2:
        return 2, vx, vy, zax, zay, zbx, zby
    return 0, vx, vy, zax, zay, zbx, zby


# --------------------------------------------------------------------------------------------------
# multipliers (stationarity (14a) / (28a) on the active rows)
# --------------------------------------------------------------------------------------------------
@njit(cache=True)
def _solve2(a11, a12, a21, a22, r1, r2):
    det = a11 * a22 - a12 * a21
    if det == 0.0:  # only for the two opposite rows of a segment piece, whose multipliers are unused
        return 0.0, 0.0
    return (r1 * a22 - a12 * r2) / det, (a11 * r2 - a21 * r1) / det


@njit(cache=True)
def _world_grad(kind, cnt, row, c, s, bx, by, k):
    """World gradient nabla_z A_k = R grad phi_k(b)."""
    if kind == KIND_POLYGON:
        gx = row[POLY_N + 2 * k]
        gy = row[POLY_N + 2 * k + 1]
    elif kind == KIND_DISCS:
        gx = 2.0 * (bx - row[DI_C + 2 * k])
        gy = 2.0 * (by - row[DI_C + 2 * k + 1])
    else:
        a = row[SE_A]
        b = row[SE_B]
        p = row[SE_P]
        gx = p * (bx / a) ** (p - 1.0) / a
        gy = p * (by / b) ** (p - 1.0) / b
    return c * gx - s * gy, s * gx + c * gy


@njit(cache=True)
def _constraints(kind, cnt, row, px, py, c, s, zx, zy, out):
    """A_k(x, z) for every row k."""
    dx = zx - px
    dy = zy - py
    bx = c * dx + s * dy
    by = -s * dx + c * dy
    if kind == KIND_POLYGON:
        for k in range(cnt):
            out[k] = row[POLY_N + 2 * k] * bx + row[POLY_N + 2 * k + 1] * by - row[POLY_C + k]
    elif kind == KIND_DISCS:
        for k in range(cnt):
            ex = bx - row[DI_C + 2 * k]
            ey = by - row[DI_C + 2 * k + 1]
            out[k] = ex * ex + ey * ey - row[DI_R + k] ** 2
    else:
        out[0] = (bx / row[SE_A]) ** row[SE_P] + (by / row[SE_B]) ** row[SE_P] - 1.0
    return bx, by


@njit(cache=True)
def _multipliers(kind, cnt, row, c, s, bx, by, feat, edge, tx, ty, out):
    """Multipliers with sum_k lambda_k nabla_z A_k = (tx, ty) on the active rows.

    Polygons: ``edge >= 0`` -> that edge alone; else vertex ``feat`` (edges feat-1 and feat).
    Discs: feat < 100 -> arc of disc feat; else corner feat - 100 (two discs). Superellipse: row 0.
    """
    for k in range(cnt):
        out[k] = 0.0
    if kind == KIND_POLYGON:
        if edge >= 0:
            gx, gy = _world_grad(kind, cnt, row, c, s, bx, by, edge)
            out[edge] = max((gx * tx + gy * ty) / (gx * gx + gy * gy), 0.0)
        else:
            k1 = (feat - 1) % cnt
            k2 = feat
            g1x, g1y = _world_grad(kind, cnt, row, c, s, bx, by, k1)
            g2x, g2y = _world_grad(kind, cnt, row, c, s, bx, by, k2)
            l1, l2 = _solve2(g1x, g2x, g1y, g2y, tx, ty)
            out[k1] = max(l1, 0.0)
            out[k2] = max(l2, 0.0)
    elif kind == KIND_DISCS:
        if feat < 100:
            gx, gy = _world_grad(kind, cnt, row, c, s, bx, by, feat)
            out[feat] = max((gx * tx + gy * ty) / (gx * gx + gy * gy), 0.0)
        else:
            m = feat - 100
            k1 = int(row[DI_OWNER + 2 * m])
            k2 = int(row[DI_OWNER + 2 * m + 1])
            g1x, g1y = _world_grad(kind, cnt, row, c, s, bx, by, k1)
            g2x, g2y = _world_grad(kind, cnt, row, c, s, bx, by, k2)
            l1, l2 = _solve2(g1x, g2x, g1y, g2y, tx, ty)
            out[k1] = max(l1, 0.0)
            out[k2] = max(l2, 0.0)
    else:
        gx, gy = _world_grad(kind, cnt, row, c, s, bx, by, 0)
        out[0] = max((gx * tx + gy * ty) / (gx * gx + gy * gy), 0.0)


# --------------------------------------------------------------------------------------------------
# polygon - polygon
# --------------------------------------------------------------------------------------------------
@njit(cache=True)
def _world_poly(cnt, row, px, py, c, s, V, N, off):
    for i in range(cnt):
        vx = row[POLY_V + 2 * i]
        vy = row[POLY_V + 2 * i + 1]
        V[i, 0] = px + c * vx - s * vy
        V[i, 1] = py + s * vx + c * vy
        nx = row[POLY_N + 2 * i]
        ny = row[POLY_N + 2 * i + 1]
        N[i, 0] = c * nx - s * ny
        N[i, 1] = s * nx + c * ny
    for i in range(cnt):
        off[i] = N[i, 0] * V[i, 0] + N[i, 1] * V[i, 1]


@njit(cache=True)
def _point_segment(qx, qy, ax, ay, bx, by):
    ex = bx - ax
    ey = by - ay
    ee = ex * ex + ey * ey
    t = ((qx - ax) * ex + (qy - ay) * ey) / ee
    if t < 0.0:
        t = 0.0
    elif t > 1.0:
        t = 1.0
    cx = ax + t * ex
    cy = ay + t * ey
    return (qx - cx) ** 2 + (qy - cy) ** 2, cx, cy


@njit(cache=True)
def _best_axis(n, N, O, m, W):
    """Separating-axis test over one polygon's n edge normals N (offsets O) against the other's m world
    vertices W: the largest separation min_W n.w - o and its edge (the first on ties)."""
    best = -_INF
    kbest = 0
    for k in range(n):
        mn = _INF
        for j in range(m):
            v = N[k, 0] * W[j, 0] + N[k, 1] * W[j, 1]
            if v < mn:
                mn = v
        sep = mn - O[k]
        if sep > best:
            best = sep
            kbest = k
    return best, kbest


@njit(cache=True)
def _nearest_vertex_edge(n, V, m, W):
    """The nearest pair of a vertex of V (n vertices) and a point on an edge of W (m vertices):
    squared distance, the vertex, the edge point (the first on ties)."""
    d2 = _INF
    vx = vy = wx = wy = 0.0
    for i in range(n):
        for j in range(m):
            j2 = (j + 1) % m
            q, cx, cy = _point_segment(V[i, 0], V[i, 1], W[j, 0], W[j, 1], W[j2, 0], W[j2, 1])
            if q < d2:
                d2 = q
                vx, vy, wx, wy = V[i, 0], V[i, 1], cx, cy
    return d2, vx, vy, wx, wy


@njit(cache=True)
def _vertex_inside(n, V, m, N, O, tol):
    """The first of V's n vertices inside the polygon with m half-planes N . z <= O (within tol)."""
    for i in range(n):
        inside = True
        for k in range(m):
            if N[k, 0] * V[i, 0] + N[k, 1] * V[i, 1] - O[k] > tol:
                inside = False
                break
        if inside:
            return True, V[i, 0], V[i, 1]
    return False, 0.0, 0.0


@njit(cache=True)
def _poly_poly(na, ra, pa, ca, sa, nb, rb, pb, cb, sb, scale, lookahead, o, la, lb):
    VA = np.empty((na, 2))
    NA = np.empty((na, 2))
    OA = np.empty(na)
    VB = np.empty((nb, 2))
    NB = np.empty((nb, 2))
    OB = np.empty(nb)
    _world_poly(na, ra, pa[0], pa[1], ca, sa, VA, NA, OA)
    _world_poly(nb, rb, pb[0], pb[1], cb, sb, VB, NB, OB)
    # separating axis test: sep(u) = min_B u.b - max_A u.a, u from A to B
    best, ka_ = _best_axis(na, NA, OA, nb, VB)
    bux, buy = NA[ka_, 0], NA[ka_, 1]
    sep_b, kb_ = _best_axis(nb, NB, OB, na, VA)
    if sep_b > best:
        best = sep_b
        bux, buy = -NB[kb_, 0], -NB[kb_, 1]
    for k in range(MAX_R):
        la[k] = 0.0
        lb[k] = 0.0
    tol = 1e-10 * scale
    # exact distance over vertex-edge pairs when the separating axis says apart (a distance of 0 then
    # means touching by roundoff)
    d2 = _INF
    zax = 0.0
    zay = 0.0
    zbx = 0.0
    zby = 0.0
    if best > 0.0:
        d2, zax, zay, zbx, zby = _nearest_vertex_edge(na, VA, nb, VB)
        q, zbx2, zby2, zax2, zay2 = _nearest_vertex_edge(nb, VB, na, VA)
        if q < d2:
            d2, zax, zay, zbx, zby = q, zax2, zay2, zbx2, zby2
        if d2 <= (1e-15 * scale) ** 2:
            best = 0.0
    if best <= 0.0:
        # intersecting (touching included): a common point
        o[O_INT] = 1.0
        o[O_PEN] = -best
        o[O_U], o[O_U + 1] = bux, buy
        found, zx, zy = _vertex_inside(na, VA, nb, NB, OB, tol)
        if not found:
            found, zx, zy = _vertex_inside(nb, VB, na, NA, OA, tol)
        if not found:
            # an edge-edge crossing
            for i in range(na):
                i2 = (i + 1) % na
                for j in range(nb):
                    j2 = (j + 1) % nb
                    rx = VA[i2, 0] - VA[i, 0]
                    ry = VA[i2, 1] - VA[i, 1]
                    qx = VB[j2, 0] - VB[j, 0]
                    qy = VB[j2, 1] - VB[j, 1]
                    den = rx * qy - ry * qx
                    if den == 0.0:
                        continue
                    wx = VB[j, 0] - VA[i, 0]
                    wy = VB[j, 1] - VA[i, 1]
                    t = (wx * qy - wy * qx) / den
                    sp = (wx * ry - wy * rx) / den
                    if t >= -1e-12 and t <= 1 + 1e-12 and sp >= -1e-12 and sp <= 1 + 1e-12:
                        zx = VA[i, 0] + t * rx
                        zy = VA[i, 1] + t * ry
                        found = True
                        break
                if found:
                    break
        o[O_PA], o[O_PA + 1], o[O_PB], o[O_PB + 1] = zx, zy, zx, zy
        o[O_NWIT] = 1.0
        o[O_W0A], o[O_W0A + 1], o[O_W0B], o[O_W0B + 1] = zx, zy, zx, zy
        return
    d = np.sqrt(d2)
    # almost-active pieces: h = min over vertex-segment pairs of their squared distance, each C^1 in the
    # poses; those within d + lookahead are returned with their own value and envelope gradient
    lim = (d + lookahead + tol) ** 2
    # collect every candidate, then keep the MAX_PIECES closest (the active pieces always among them)
    ncand = 0
    cq = np.empty(2 * na * nb)
    cw = np.empty((2 * na * nb, 4))
    for side in range(2):
        nv = na if side == 0 else nb
        ne = nb if side == 0 else na
        for i in range(nv):
            for j in range(ne):
                j2 = (j + 1) % ne
                if side == 0:
                    q, cx, cy = _point_segment(VA[i, 0], VA[i, 1], VB[j, 0], VB[j, 1], VB[j2, 0], VB[j2, 1])
                    wax, way, wbx, wby = VA[i, 0], VA[i, 1], cx, cy
                else:
                    q, cx, cy = _point_segment(VB[i, 0], VB[i, 1], VA[j, 0], VA[j, 1], VA[j2, 0], VA[j2, 1])
                    wax, way, wbx, wby = cx, cy, VB[i, 0], VB[i, 1]
                if q <= lim and q > 0.0:
                    cq[ncand] = q
                    cw[ncand, 0], cw[ncand, 1], cw[ncand, 2], cw[ncand, 3] = wax, way, wbx, wby
                    ncand += 1
    order = np.argsort(cq[:ncand])
    npc = min(ncand, MAX_PIECES)
    for t in range(npc):
        c = order[t]
        q = cq[c]
        wax, way, wbx, wby = cw[c, 0], cw[c, 1], cw[c, 2], cw[c, 3]
        dk = np.sqrt(q)
        kx = (wbx - wax) / dk
        ky = (wby - way) / dk
        base = O_PIECE + PIECE_W * t
        o[base] = q
        o[base + 1] = -2.0 * dk * kx
        o[base + 2] = -2.0 * dk * ky
        o[base + 3] = 2.0 * dk * (kx * (way - pa[1]) - ky * (wax - pa[0]))
        o[base + 4] = 2.0 * dk * kx
        o[base + 5] = 2.0 * dk * ky
        o[base + 6] = -2.0 * dk * (kx * (wby - pb[1]) - ky * (wbx - pb[0]))
    o[O_NPIECE] = npc
    ux = (zbx - zax) / d
    uy = (zby - zay) / d
    tx = -uy
    ty = ux
    # support faces: A's vertices maximising u.a, B's minimising u.b
    amax = -_INF
    for i in range(na):
        v = ux * VA[i, 0] + uy * VA[i, 1]
        if v > amax:
            amax = v
    bmin = _INF
    for j in range(nb):
        v = ux * VB[j, 0] + uy * VB[j, 1]
        if v < bmin:
            bmin = v
    fa = np.empty(2, np.int64)
    nfa = 0
    for i in range(na):
        if ux * VA[i, 0] + uy * VA[i, 1] >= amax - tol and nfa < 2:
            fa[nfa] = i
            nfa += 1
    fb = np.empty(2, np.int64)
    nfb = 0
    for j in range(nb):
        if ux * VB[j, 0] + uy * VB[j, 1] <= bmin + tol and nfb < 2:
            fb[nfb] = j
            nfb += 1
    # tangent intervals of the two faces; their overlap is the optimal set Z* (projected)
    alo = _INF
    ahi = -_INF
    for q in range(nfa):
        v = tx * VA[fa[q], 0] + ty * VA[fa[q], 1]
        alo = min(alo, v)
        ahi = max(ahi, v)
    blo = _INF
    bhi = -_INF
    for q in range(nfb):
        v = tx * VB[fb[q], 0] + ty * VB[fb[q], 1]
        blo = min(blo, v)
        bhi = max(bhi, v)
    lo = max(alo, blo)
    hi = min(ahi, bhi)
    o[O_DIST] = d
    o[O_H] = d2
    o[O_U], o[O_U + 1] = ux, uy
    edge_a = -1
    edge_b = -1
    if nfa == 2 and nfb == 2 and hi - lo > tol:
        # parallel edges face to face: a segment of optimal pairs
        o[O_NWIT] = 2.0
        for w in range(2):
            tau = lo if w == 0 else hi
            wax = amax * ux + tau * tx
            way = amax * uy + tau * ty
            base = O_W0A if w == 0 else O_W1A
            o[base], o[base + 1] = wax, way
            o[base + 2], o[base + 3] = wax + d * ux, way + d * uy
        # the edges' indices (edge k joins vertex k and k+1)
        i0, i1 = fa[0], fa[1]
        edge_a = i0 if (i0 + 1) % na == i1 else i1
        j0, j1 = fb[0], fb[1]
        edge_b = j0 if (j0 + 1) % nb == j1 else j1
        zax, zay = o[O_W0A], o[O_W0A + 1]
        zbx, zby = o[O_W0B], o[O_W0B + 1]
    else:
        o[O_NWIT] = 1.0
        o[O_W0A], o[O_W0A + 1], o[O_W0B], o[O_W0B + 1] = zax, zay, zbx, zby
    o[O_PA], o[O_PA + 1], o[O_PB], o[O_PB + 1] = zax, zay, zbx, zby
    # active rows at the unique optimal point (or the common edge when Z* is a segment)
    _poly_lambda(na, VA, NA, OA, zax, zay, edge_a, tol, 2.0 * d * ux, 2.0 * d * uy, la)
    _poly_lambda(nb, VB, NB, OB, zbx, zby, edge_b, tol, -2.0 * d * ux, -2.0 * d * uy, lb)


@njit(cache=True)
def _poly_lambda(n, V, N, OFF, zx, zy, edge, tol, tx, ty, out):
    """sum_k lambda_k n_k = (tx, ty) over the rows active at z (an edge, or the two at a vertex)."""
    if edge < 0:
        act0 = -1
        act1 = -1
        for k in range(n):
            if abs(N[k, 0] * zx + N[k, 1] * zy - OFF[k]) <= tol:
                if act0 < 0:
                    act0 = k
                elif act1 < 0:
                    act1 = k
        if act1 < 0:
            edge = act0
        else:
            l1, l2 = _solve2(N[act0, 0], N[act1, 0], N[act0, 1], N[act1, 1], tx, ty)
            out[act0] = max(l1, 0.0)
            out[act1] = max(l2, 0.0)
            return
    if edge >= 0:
        out[edge] = max(N[edge, 0] * tx + N[edge, 1] * ty, 0.0)


# --------------------------------------------------------------------------------------------------
# pairs with a strictly convex shape
# --------------------------------------------------------------------------------------------------
@njit(cache=True)
def _kink_edge(kind, cnt, row, c, s, f_lo, f_hi):
    """Index of the polygon edge between support vertices f_lo and f_hi (adjacent), else -1."""
    if kind != KIND_POLYGON or f_lo == f_hi:
        return -1
    if (f_lo + 1) % cnt == f_hi:
        return f_lo
    if (f_hi + 1) % cnt == f_lo:
        return f_hi
    return -1


@njit(cache=True)
def _edge_toward(kind, cnt, row, c, s, ux, uy):
    """The polygon edge whose world outward normal is closest to (ux, uy), and that normal's angle."""
    best = -_INF
    e = -1
    bx = by = 0.0
    for k in range(cnt):
        nx = c * row[POLY_N + 2 * k] - s * row[POLY_N + 2 * k + 1]
        ny = s * row[POLY_N + 2 * k] + c * row[POLY_N + 2 * k + 1]
        v = nx * ux + ny * uy
        if v > best:
            best, e, bx, by = v, k, nx, ny
    return e, bx, by


KINK_DPSI = 1e-8


@njit(cache=True)
def _kink_certificate(psi0, ka, na, ra, pa, ca, sa, kb, nb, rb, pb, cb, sb):
    """Is the maximum of f at the polygon edge kink next to psi0 (a polygon edge faces the other set)?

    f is concave where positive (f'' <= -f), so f' decreases: f' > 0 just below the edge normal's angle
    and f' < 0 just above it prove that the maximum is the kink itself. Returns (True, angle) then,
    skipping the bracket search that would otherwise shrink onto the kink; else (False, psi0)."""
    ux = np.cos(psi0)
    uy = np.sin(psi0)
    for side in range(2):
        if side == 0 and ka == KIND_POLYGON:
            e, nx, ny = _edge_toward(ka, na, ra, ca, sa, ux, uy)
            psi = np.arctan2(ny, nx)
        elif side == 1 and kb == KIND_POLYGON:
            e, nx, ny = _edge_toward(kb, nb, rb, cb, sb, -ux, -uy)
            psi = np.arctan2(-ny, -nx)
        else:
            continue
        f_l, g_l, _, _, _, _, _, fa_l, fb_l = _eval(psi - KINK_DPSI, ka, na, ra, pa, ca, sa, kb, nb, rb, pb, cb, sb)
        f_h, g_h, _, _, _, _, _, fa_h, fb_h = _eval(psi + KINK_DPSI, ka, na, ra, pa, ca, sa, kb, nb, rb, pb, cb, sb)
        if not (f_l > 0.0 and f_h > 0.0 and g_l > 0.0 and g_h < 0.0):
            continue
        if side == 0 and _kink_edge(ka, na, ra, ca, sa, fa_l, fa_h) != e:
            continue
        if side == 1 and _kink_edge(kb, nb, rb, cb, sb, fb_l, fb_h) != e:
            continue
        # the sign change only brackets the maximum within KINK_DPSI; it is the kink itself exactly when
        # the other set's support point along the edge normal projects inside the edge (then that point
        # and its projection are a feasible pair at the separation, which bounds the distance below)
        if side == 0:
            row, c, s, p, cnt = ra, ca, sa, pa, na
            qx, qy, _, _ = _support(kb, nb, rb, pb[0], pb[1], cb, sb, -nx, -ny)
        else:
            row, c, s, p, cnt = rb, cb, sb, pb, nb
            qx, qy, _, _ = _support(ka, na, ra, pa[0], pa[1], ca, sa, -nx, -ny)
        e2 = (e + 1) % cnt
        v0x = p[0] + c * row[POLY_V + 2 * e] - s * row[POLY_V + 2 * e + 1]
        v0y = p[1] + s * row[POLY_V + 2 * e] + c * row[POLY_V + 2 * e + 1]
        v1x = p[0] + c * row[POLY_V + 2 * e2] - s * row[POLY_V + 2 * e2 + 1]
        v1y = p[1] + s * row[POLY_V + 2 * e2] + c * row[POLY_V + 2 * e2 + 1]
        tx = v1x - v0x
        ty = v1y - v0y
        if tx * (qx - v0x) + ty * (qy - v0y) >= 0.0 and tx * (qx - v1x) + ty * (qy - v1y) <= 0.0:
            return True, psi
    return False, psi0


@njit(cache=True)
def _convex_pair(ka, na, ra, pa, kb, nb, rb, pb, scale, warm, o, la, lb, ca_, cb_):
    ca = np.cos(pa[2])
    sa = np.sin(pa[2])
    cb = np.cos(pb[2])
    sb = np.sin(pb[2])
    for k in range(MAX_R):
        la[k] = 0.0
        lb[k] = 0.0
    # starting direction: warm start, else the centre line
    psi0 = 0.0
    have = False
    if np.isfinite(warm[0]) and np.isfinite(warm[1]) and (warm[0] != 0.0 or warm[1] != 0.0):
        psi0 = np.arctan2(warm[1], warm[0])
        f0, _, _, _, _, _, _, _, _ = _eval(psi0, ka, na, ra, pa, ca, sa, kb, nb, rb, pb, cb, sb)
        have = f0 > 0
    step0 = 1e-3
    if not have:
        dx = pb[0] - pa[0]
        dy = pb[1] - pa[1]
        if dx != 0.0 or dy != 0.0:
            psi0 = np.arctan2(dy, dx)
            f0, _, _, _, _, _, _, _, _ = _eval(psi0, ka, na, ra, pa, ca, sa, kb, nb, rb, pb, cb, sb)
            have = f0 > 0
        step0 = 0.05
    iters = 0
    status = 0
    if not have:
        d0x = pb[0] - pa[0]
        d0y = pb[1] - pa[1]
        if d0x == 0.0 and d0y == 0.0:
            d0x = 1.0
        status, vx, vy, zax, zay, zbx, zby = _gjk(d0x, d0y, scale, ka, na, ra, pa, ca, sa, kb, nb, rb, pb, cb, sb)
        if status == 1:
            psi0 = np.arctan2(-vy, -vx)
            have = True
            step0 = 0.02
        elif status == 2:
            _intersecting(ka, na, ra, pa, ca, sa, kb, nb, rb, pb, cb, sb, zax, zay, zbx, zby, o)
            return
        else:
            # undecided (extremely close): refine from -v and decide by the sign of the maximum
            psi0 = np.arctan2(-vy, -vx)
            step0 = 1e-6
    kink = False
    if have and (ka == KIND_POLYGON or kb == KIND_POLYGON):
        kink, psi_k = _kink_certificate(psi0, ka, na, ra, pa, ca, sa, kb, nb, rb, pb, cb, sb)
    if kink:
        lo, hi, best, it, conv = psi_k - KINK_DPSI, psi_k + KINK_DPSI, psi_k, 1, True
    else:
        lo, hi, best, it, conv = _refine(psi0, step0, scale, ka, na, ra, pa, ca, sa, kb, nb, rb, pb, cb, sb)
    iters += it
    f, g, rho, ax, ay, bx, by, fa, fb = _eval(best, ka, na, ra, pa, ca, sa, kb, nb, rb, pb, cb, sb)
    edge_a = -1
    edge_b = -1
    # a polygon edge kink: the optimum direction is that edge's normal, exactly
    if lo != hi and (kink or abs(g) > 1e-15 * scale):
        _, _, _, _, _, _, _, fa_lo, fb_lo = _eval(lo, ka, na, ra, pa, ca, sa, kb, nb, rb, pb, cb, sb)
        _, _, _, _, _, _, _, fa_hi, fb_hi = _eval(hi, ka, na, ra, pa, ca, sa, kb, nb, rb, pb, cb, sb)
        edge_a = _kink_edge(ka, na, ra, ca, sa, fa_lo, fa_hi)
        edge_b = _kink_edge(kb, nb, rb, cb, sb, fb_lo, fb_hi)
        if edge_a >= 0:
            nx = ra[POLY_N + 2 * edge_a]
            ny = ra[POLY_N + 2 * edge_a + 1]
            ux = ca * nx - sa * ny
            uy = sa * nx + ca * ny
            bx, by, fb, _ = _support(kb, nb, rb, pb[0], pb[1], cb, sb, -ux, -uy)
            vx = ra[POLY_V + 2 * edge_a]
            vy = ra[POLY_V + 2 * edge_a + 1]
            wx = pa[0] + ca * vx - sa * vy
            wy = pa[1] + sa * vx + ca * vy
            f = ux * (bx - wx) + uy * (by - wy)
            ax = bx - f * ux
            ay = by - f * uy
            best = np.arctan2(uy, ux)
            g = 0.0
        elif edge_b >= 0:
            nx = rb[POLY_N + 2 * edge_b]
            ny = rb[POLY_N + 2 * edge_b + 1]
            ux = -(cb * nx - sb * ny)
            uy = -(sb * nx + cb * ny)
            ax, ay, fa, _ = _support(ka, na, ra, pa[0], pa[1], ca, sa, ux, uy)
            vx = rb[POLY_V + 2 * edge_b]
            vy = rb[POLY_V + 2 * edge_b + 1]
            wx = pb[0] + cb * vx - sb * vy
            wy = pb[1] + sb * vx + cb * vy
            f = ux * (wx - ax) + uy * (wy - ay)
            bx = ax + f * ux
            by = ay + f * uy
            best = np.arctan2(uy, ux)
            g = 0.0
    if edge_a < 0 and edge_b < 0 and lo != hi and abs(g) > 1e-15 * scale:
        # f' jumps across the last float of the bracket (zero curvature: p >= 4 tips, flat sides, where
        # the support point moves like |dpsi|^(1/(p-1))): both points as the same convex combination of
        # their support points at the two ends, chosen so that z_b - z_a has no tangential part.
        f_l, g_l, _, ax_l, ay_l, bx_l, by_l, fa_l, fb_l = _eval(lo, ka, na, ra, pa, ca, sa, kb, nb, rb, pb, cb, sb)
        f_h, g_h, _, ax_h, ay_h, bx_h, by_h, fa_h, fb_h = _eval(hi, ka, na, ra, pa, ca, sa, kb, nb, rb, pb, cb, sb)
        if g_l > 0 and g_h < 0:
            mu = g_l / (g_l - g_h)
            ax = ax_l + mu * (ax_h - ax_l)
            ay = ay_l + mu * (ay_h - ay_l)
            bx = bx_l + mu * (bx_h - bx_l)
            by = by_l + mu * (by_h - by_l)
            fa = fa_l if mu < 0.5 else fa_h
            fb = fb_l if mu < 0.5 else fb_h
            best = lo + mu * (hi - lo)
            f = np.sqrt((bx - ax) ** 2 + (by - ay) ** 2)
            edge_a = -2  # mark: direction from the points
    if f <= 1e-13 * scale:
        # the maximum separation is not positive: touching or overlapping
        if status != 0 or f <= 0.0:
            st, vx, vy, zax, zay, zbx, zby = _gjk(np.cos(best), np.sin(best), scale, ka, na, ra, pa, ca, sa, kb, nb, rb, pb, cb, sb)
            if st != 1:
                _intersecting(ka, na, ra, pa, ca, sa, kb, nb, rb, pb, cb, sb, zax, zay, zbx, zby, o)
                return
        if f <= 0.0:
            _intersecting(ka, na, ra, pa, ca, sa, kb, nb, rb, pb, cb, sb, ax, ay, ax, ay, o)
            return
    ux = np.cos(best)
    uy = np.sin(best)
    if edge_a >= 0 or edge_b >= 0 or edge_a == -2:
        nrm = np.sqrt((bx - ax) ** 2 + (by - ay) ** 2)
        if nrm > 0.0:  # touching to roundoff: the points coincide, keep the direction of the angle
            ux = (bx - ax) / nrm
            uy = (by - ay) / nrm
    d = f
    o[O_DIST] = d
    o[O_H] = d * d
    o[O_PEN] = 0.0
    o[O_INT] = 0.0
    o[O_PA], o[O_PA + 1], o[O_PB], o[O_PB + 1] = ax, ay, bx, by
    o[O_U], o[O_U + 1] = ux, uy
    o[O_NWIT] = 1.0
    o[O_W0A], o[O_W0A + 1], o[O_W0B], o[O_W0B + 1] = ax, ay, bx, by
    o[O_ITERS] = iters
    o[O_PSI] = best
    o[O_STATUS] = STATUS_OK if conv else STATUS_MAXITER
    # the separating vector s = z_a - z_b: stationarity 2 s + sum lambda grad A = 0 for A, etc.
    sx = ax - bx
    sy = ay - by
    bax, bay = _constraints(ka, na, ra, pa[0], pa[1], ca, sa, ax, ay, ca_)
    bbx, bby = _constraints(kb, nb, rb, pb[0], pb[1], cb, sb, bx, by, cb_)
    if edge_a == -2:
        edge_a = -1
    _multipliers(ka, na, ra, ca, sa, bax, bay, fa, edge_a, -2.0 * sx, -2.0 * sy, la)
    _multipliers(kb, nb, rb, cb, sb, bbx, bby, fb, edge_b, 2.0 * sx, 2.0 * sy, lb)


@njit(cache=True)
def _intersecting(ka, na, ra, pa, ca, sa, kb, nb, rb, pb, cb, sb, zax, zay, zbx, zby, o):
    """Overlap (touching included): h = 0, a common point, and the penetration depth
    min_u (h_A(u) + h_B(-u)): every local maximum of f among 64 sampled directions is polished by
    golden section and the best one is kept."""
    fs = np.empty(_NSAMPLE)
    h = 2.0 * np.pi / _NSAMPLE
    for i in range(_NSAMPLE):
        fs[i], _, _, _, _, _, _, _, _ = _eval(h * i, ka, na, ra, pa, ca, sa, kb, nb, rb, pb, cb, sb)
    f = -_INF
    psi = 0.0
    for i in range(_NSAMPLE):
        if fs[i] >= fs[(i - 1) % _NSAMPLE] and fs[i] >= fs[(i + 1) % _NSAMPLE]:
            cand = _golden_max(i * h - h, i * h + h, ka, na, ra, pa, ca, sa, kb, nb, rb, pb, cb, sb)
            fc, _, _, _, _, _, _, _, _ = _eval(cand, ka, na, ra, pa, ca, sa, kb, nb, rb, pb, cb, sb)
            if fs[i] > fc:
                fc = fs[i]
                cand = i * h
            if fc > f:
                f = fc
                psi = cand
    o[O_DIST] = 0.0
    o[O_H] = 0.0
    o[O_INT] = 1.0
    o[O_PEN] = max(-f, 0.0)
    o[O_U], o[O_U + 1] = np.cos(psi), np.sin(psi)
    mx = 0.5 * (zax + zbx)
    my = 0.5 * (zay + zby)
    o[O_PA], o[O_PA + 1], o[O_PB], o[O_PB + 1] = mx, my, mx, my
    o[O_NWIT] = 1.0
    o[O_W0A], o[O_W0A + 1], o[O_W0B], o[O_W0B + 1] = mx, my, mx, my


# --------------------------------------------------------------------------------------------------
# batch driver
# --------------------------------------------------------------------------------------------------
@njit(cache=True)
def _grad_rows(o, pa, pb):
    """Envelope gradients of h (Danskin): grad_{x_a} h = sum_k lambda_k grad_x A_k(x_a, z_a*)
    = (-2 d u, 2 d cross(u, z_a - p_a)) and likewise for b, per witness pair."""
    d = o[O_DIST]
    ux = o[O_U]
    uy = o[O_U + 1]
    nw = int(o[O_NWIT])
    for w in range(2):
        base = O_GRAD + 6 * w
        if w >= nw or o[O_INT] > 0.5:
            for k in range(6):
                o[base + k] = 0.0
            continue
        wa = O_W0A if w == 0 else O_W1A
        rax = o[wa] - pa[0]
        ray = o[wa + 1] - pa[1]
        rbx = o[wa + 2] - pb[0]
        rby = o[wa + 3] - pb[1]
        o[base + 0] = -2.0 * d * ux
        o[base + 1] = -2.0 * d * uy
        o[base + 2] = 2.0 * d * (ux * ray - uy * rax)
        o[base + 3] = 2.0 * d * ux
        o[base + 4] = 2.0 * d * uy
        o[base + 5] = -2.0 * d * (ux * rby - uy * rbx)


@njit(cache=True)
def _mixed_pieces(kp, np_, rp, pp, kc, nc, rc, pc, poly_is_a, scale, lookahead, o):
    """Almost-active pieces of a polygon / strictly convex pair: h = min over the polygon's edges of
    the squared distance from the convex shape to that edge (a segment), each piece C^1 in the poses
    (the convex side makes its witness unique). Edges within ``distance + lookahead`` are solved as
    segment pairs and stored like the polygon-polygon pieces (value, gradients)."""
    d = o[O_DIST]
    c = np.cos(pp[2])
    s = np.sin(pp[2])
    seg = np.zeros(rp.shape[0])
    tmp = np.zeros(NOUT)
    la = np.zeros(MAX_R)
    lb = np.zeros(MAX_R)
    cn = np.zeros(MAX_R)
    cm = np.zeros(MAX_R)
    # the pair's own direction (A to B) and the convex shape's witness point: the separation of an edge
    # and the convex shape along that direction is a lower bound on their distance (distance is the
    # largest separation over directions), and the direction is a good start for the segment pair
    ux = o[O_U]
    uy = o[O_U + 1]
    warm = np.zeros(2)
    if poly_is_a:
        qx, qy = o[O_PB], o[O_PB + 1]  # the convex shape's witness point
    else:
        qx, qy = o[O_PA], o[O_PA + 1]
    zc = ux * qx + uy * qy  # min over the convex shape (B) of u . b, or max over it (A) of u . a
    rc_r = rc[RADIUS]
    npc = 0
    cand_q = np.empty(np_)
    cand_g = np.empty((np_, 6))
    for e in range(np_):
        e2 = (e + 1) % np_
        v0x = rp[POLY_V + 2 * e]
        v0y = rp[POLY_V + 2 * e + 1]
        v1x = rp[POLY_V + 2 * e2]
        v1y = rp[POLY_V + 2 * e2 + 1]
        # cheap lower bound: the convex shape's bounding disc against the segment
        w0x = pp[0] + c * v0x - s * v0y
        w0y = pp[1] + s * v0x + c * v0y
        w1x = pp[0] + c * v1x - s * v1y
        w1y = pp[1] + s * v1x + c * v1y
        q, _, _ = _point_segment(pc[0], pc[1], w0x, w0y, w1x, w1y)
        if np.sqrt(q) - rc_r > d + lookahead:
            continue
        if poly_is_a:
            sep = zc - max(ux * w0x + uy * w0y, ux * w1x + uy * w1y)
        else:
            sep = min(ux * w0x + uy * w0y, ux * w1x + uy * w1y) - zc
        if sep > d + lookahead + 1e-9 * scale:  # a margin: an edge at the cut-off is decided exactly below
            continue
        # the edge as a two-vertex polygon in the polygon's body frame
        seg[POLY_V], seg[POLY_V + 1], seg[POLY_V + 2], seg[POLY_V + 3] = v0x, v0y, v1x, v1y
        nx = rp[POLY_N + 2 * e]
        ny = rp[POLY_N + 2 * e + 1]
        seg[POLY_N], seg[POLY_N + 1], seg[POLY_N + 2], seg[POLY_N + 3] = nx, ny, -nx, -ny
        seg[POLY_C] = nx * v0x + ny * v0y
        seg[POLY_C + 1] = -(nx * v0x + ny * v0y)
        seg[RADIUS] = max(np.sqrt(v0x * v0x + v0y * v0y), np.sqrt(v1x * v1x + v1y * v1y))
        for k in range(NOUT):
            tmp[k] = 0.0
        # start from the edge's end nearer the convex witness, towards that witness (exact when the
        # edge's nearest point is that end and the witness is shared; an edge kink is then certified)
        e0 = (w0x - qx) ** 2 + (w0y - qy) ** 2
        e1 = (w1x - qx) ** 2 + (w1y - qy) ** 2
        nwx, nwy = (w0x, w0y) if e0 <= e1 else (w1x, w1y)
        sgn = 1.0 if poly_is_a else -1.0
        warm[0] = sgn * (qx - nwx)
        warm[1] = sgn * (qy - nwy)
        if warm[0] == 0.0 and warm[1] == 0.0:
            warm[0], warm[1] = ux, uy
        if poly_is_a:
            _convex_pair(KIND_POLYGON, 2, seg, pp, kc, nc, rc, pc, scale, warm, tmp, la, lb, cn, cm)
            _grad_rows(tmp, pp, pc)
        else:
            _convex_pair(kc, nc, rc, pc, KIND_POLYGON, 2, seg, pp, scale, warm, tmp, la, lb, cn, cm)
            _grad_rows(tmp, pc, pp)
        if tmp[O_INT] > 0.5 or tmp[O_DIST] > d + lookahead:
            continue
        cand_q[npc] = tmp[O_H]
        for k in range(6):
            cand_g[npc, k] = tmp[O_GRAD + k]
        npc += 1
    order = np.argsort(cand_q[:npc])
    m = min(npc, MAX_PIECES)
    for t in range(m):
        k = order[t]
        base = O_PIECE + PIECE_W * t
        o[base] = cand_q[k]
        for r in range(6):
            o[base + 1 + r] = cand_g[k, r]
    o[O_NPIECE] = m


@njit(cache=True)
def batch_distance(kinds, counts, rows, poses, pairs, warm, lookahead, out, lam_a, lam_b, con_a, con_b):
    """Minimum distance for every pair (i, j) of ``pairs`` among the packed shapes.

    out (P, NOUT) float, lam_*/con_* (P, MAX_R): multipliers and constraint values at z*.
    """
    for q in range(pairs.shape[0]):
        i = pairs[q, 0]
        j = pairs[q, 1]
        o = out[q]
        for k in range(NOUT):
            o[k] = 0.0
        ka = kinds[i]
        kb = kinds[j]
        pa = poses[i]
        pb = poses[j]
        scale = rows[i, RADIUS] + rows[j, RADIUS]
        for k in range(MAX_R):
            con_a[q, k] = 0.0
            con_b[q, k] = 0.0
        if ka == KIND_POLYGON and kb == KIND_POLYGON:
            _poly_poly(counts[i], rows[i], pa, np.cos(pa[2]), np.sin(pa[2]),
                       counts[j], rows[j], pb, np.cos(pb[2]), np.sin(pb[2]), scale, lookahead, o, lam_a[q], lam_b[q])
            _constraints(ka, counts[i], rows[i], pa[0], pa[1], np.cos(pa[2]), np.sin(pa[2]), o[O_PA], o[O_PA + 1], con_a[q])
            _constraints(kb, counts[j], rows[j], pb[0], pb[1], np.cos(pb[2]), np.sin(pb[2]), o[O_PB], o[O_PB + 1], con_b[q])
        else:
            _convex_pair(ka, counts[i], rows[i], pa, kb, counts[j], rows[j], pb, scale, warm[q], o,
                         lam_a[q], lam_b[q], con_a[q], con_b[q])
            if o[O_INT] > 0.5:
                for k in range(MAX_R):
                    lam_a[q, k] = 0.0
                    lam_b[q, k] = 0.0
                _constraints(ka, counts[i], rows[i], pa[0], pa[1], np.cos(pa[2]), np.sin(pa[2]), o[O_PA], o[O_PA + 1], con_a[q])
                _constraints(kb, counts[j], rows[j], pb[0], pb[1], np.cos(pb[2]), np.sin(pb[2]), o[O_PB], o[O_PB + 1], con_b[q])
        _grad_rows(o, pa, pb)
        if lookahead > 0.0 and o[O_INT] < 0.5 and (ka == KIND_POLYGON) != (kb == KIND_POLYGON):
            if ka == KIND_POLYGON:
                _mixed_pieces(ka, counts[i], rows[i], pa, kb, counts[j], rows[j], pb, True, scale, lookahead, o)
            else:
                _mixed_pieces(kb, counts[j], rows[j], pb, ka, counts[i], rows[i], pa, False, scale, lookahead, o)
