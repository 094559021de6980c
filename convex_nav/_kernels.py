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

import functools

import numpy as np
from numba import types as nt

from convex_nav._jit import DECLARED, ENTRIES, entry, njit, use_compiled
from convex_nav._layout import (
    COUNT_AT,
    KIND_AT,
    KIND_DISCS,
    KIND_POLYGON,
    MAX_R,
    POLY_C,
    POLY_N,
    POLY_V,
    RADIUS,
)
from convex_nav.kinds import discs, polygon, superellipse
from convex_nav.kinds._common import solve2 as _solve2

# The entry points (batch_distance, batch_rows, pair_distance, check_batch) are called from Python with one
# signature each: arrays C-contiguous and writable (pair_distance's poses: any 1-D float64 array, ``POSE``).
# They are the ahead-of-time extension's functions when it is built (convex_nav._jit, "ahead-of-time compiled
# kernels"); else batch_distance and batch_rows, which the environment and the shields call, are compiled (or loaded from
# numba's cache) on its first call (an entry: kernels call it too),
# pair_distance and check_batch on theirs with an explicit signature (_lazy_jit: arguments are cast to it,
# other types raise TypeError), so that a process that never calls them does not compile them. The
# kernels inside are compiled into them lazily -- only their entry points are loaded from the cache --
# and are only called with int64 / float64 / bool / C-contiguous arguments (np.int64(...)
# and np.bool_(...) where a constant is passed: a literal-typed argument would compile another
# specialisation of the whole call tree below it). A test checks one specialisation per kernel (none for
# _pair, which is inlined into its callers).
f8, i8, b1 = nt.float64, nt.int64, nt.boolean
A1 = nt.float64[::1]
A2 = nt.float64[:, ::1]
POSE = nt.Array(nt.float64, 1, "A", readonly=True, aligned=False)  # a pose as the user gave it (read only)
I1 = nt.int64[::1]
I2 = nt.int64[:, ::1]
SHAPE = (i8, i8, A1)  # kind, count, packed row
POSED = (i8, i8, A1, A1, f8, f8)  # kind, count, row, pose (3,), cos, sin


# array sizes pass through np.int64 (a literal size is a specialisation of numpy's allocation code of its own)
_i8 = np.int64

# kernels called only from other kernels: no CPython wrapper to generate (compile time)
_inner = njit(cache=True, no_cpython_wrapper=True)
# a kernel with one caller (per entry point) whose callees are the whole distance core: inlined into that
# caller by numba (its IR, before typing) instead of being compiled on its own, because numba links every
# callee's code into a compiled function and optimises and compiles the linked whole again -- one
# function fewer between the entry points and the core is one pass over all of it fewer. Also the two small
# helpers of every support evaluation (_support, _eval): a called kernel increments and decrements the
# reference count of each array argument per call (~1/10 of an ellipse pair's instructions went there)
_inlined = njit(cache=True, no_cpython_wrapper=True, inline="always")


def _lazy_jit(restype, *argtypes):
    """An entry (:func:`convex_nav._jit.entry`) with the signature ``restype(*argtypes)``, compiled (or loaded
    from the cache) on the first call from Python: the module attribute is a stand-in until then, and
    afterwards the dispatcher itself, with that one signature (no other is compiled, as with an eager
    signature: calls that do not match raise TypeError). Only for entry points called from Python alone."""
    sig = restype(*argtypes)

    def deco(py_func):  # type: ignore[no-untyped-def]
        disp = njit(cache=True)(py_func)
        name = py_func.__name__

        @functools.wraps(py_func)
        def first_call(*args):  # type: ignore[no-untyped-def]
            if not disp.signatures:
                disp.compile(sig)
                disp.disable_compile()
            globals()[name] = disp
            return disp(*args)

        first_call.dispatcher = disp  # type: ignore[attr-defined]
        ENTRIES[(py_func.__module__, name)] = disp
        DECLARED[(py_func.__module__, name)] = sig
        return first_call

    return deco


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
_NDIR = 96  # directions the penetration search may sample

# scratch of one pair (the entry points hand it down, so that no kernel allocates per pair): the two local
# poses, then _poly_poly's world polygons, nearest pairs and candidate indices (as floats), or
# _penetration's directions
WS_POLY_F = 10 * MAX_R + 5 * MAX_PIECES  # vertices, normals, offsets of two polygons; nearest pairs
WS_POLY = WS_POLY_F + 2 * MAX_R  # + candidate vertices and edges
WS_PEN = 7 * _NDIR
NWS = 6 + max(WS_POLY, WS_PEN)


# --------------------------------------------------------------------------------------------------
# support maps
# --------------------------------------------------------------------------------------------------
@njit(cache=True)
def support_body(kind, cnt, row, bx, by):
    """Body-frame support point for direction (bx, by): returns (vx, vy, feature, rho), by the shape's kind
    (:mod:`convex_nav.kinds`: ``support``).

    feature: polygon vertex index; 0 for superellipses; disc index k (on an arc of disc k) or 100 + corner
    index. rho: radius of curvature of the boundary at the point (0 at corners / vertices, inf where flat).
    Cost: linear in the polygon's vertices or the disc intersection's arcs.
    """
    m0 = max(abs(bx), abs(by))
    if m0 > 0.0:
        bx /= m0
        by /= m0
    else:  # a zero direction: any point of the shape will do
        bx = 1.0
        by = 0.0
    if kind == KIND_POLYGON:
        return polygon.support(cnt, row, bx, by)
    elif kind == KIND_DISCS:
        return discs.support(cnt, row, bx, by)
    else:
        return superellipse.support(cnt, row, bx, by)


@_inlined
def _support(kind, cnt, row, px, py, c, s, dx, dy):
    """World support point of a shape at pose (px, py, angle with cos c, sin s) for direction d."""
    bx = c * dx + s * dy
    by = -s * dx + c * dy
    vx, vy, feat, rho = support_body(kind, cnt, row, bx, by)
    return px + c * vx - s * vy, py + s * vx + c * vy, feat, rho


@_inlined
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
@_inner
def _refine(psi0, step0, scale, pre, f0, g0, rho0, ka, na, ra, pa, ca, sa, kb, nb, rb, pb, cb, sb):
    """Root of f'(psi) (a local maximum of f) near psi0 by bracketing + safeguarded Newton.

    ``pre``: (f0, g0, rho0) are the caller's :func:`_eval` at psi0 (else evaluated here). Returns
    (psi_lo, psi_hi, psi_best, iterations, converged, have, f, g, rho, ax, ay, bx, by, fa, fb): with
    ``have`` the rest is :func:`_eval` at psi_best (else the caller evaluates it). At a kink of f (polygon
    edge) the bracket collapses on it with f' changing sign.
    """
    if not pre:
        f0, g0, rho0, _, _, _, _, _, _ = _eval(psi0, ka, na, ra, pa, ca, sa, kb, nb, rb, pb, cb, sb)
    gtol = 1e-15 * scale
    iters = 0
    hb = False
    bf = bg = brho = bax = bay = bbx = bby = 0.0
    bfa = bfb = np.int64(0)
    if abs(g0) <= gtol:
        return psi0, psi0, psi0, iters, True, hb, bf, bg, brho, bax, bay, bbx, bby, bfa, bfb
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
    f1, g1, rho1 = f0, g0, rho0
    fx0, gx0, rhox0 = f0, g0, rho0  # the evaluation at x0
    for _ in range(80):
        iters += 1
        x1 = x0 + sgn * step
        f1, g1, rho1, _, _, _, _, _, _ = _eval(x1, ka, na, ra, pa, ca, sa, kb, nb, rb, pb, cb, sb)
        if g1 == 0.0 or (g1 > 0) != (g0 > 0):
            break
        x0 = x1
        fx0, gx0, rhox0 = f1, g1, rho1
        step = min(2.0 * step, 0.5)
    if g1 == 0.0:
        return x1, x1, x1, iters, True, hb, bf, bg, brho, bax, bay, bbx, bby, bfa, bfb
    if sgn > 0:
        lo, hi = x0, x1
    else:
        lo, hi = x1, x0
    # now g(lo) > 0 > g(hi)
    best = x0
    gbest = abs(g0) if x0 == psi0 else _INF
    x = 0.5 * (lo + hi)
    # start at the Newton step from the bracket's end with the smaller |f'| when it lands inside, else
    # at the middle
    if abs(g1) < abs(gx0):
        xe, fe, ge, rhoe = x1, f1, g1, rho1
    else:
        xe, fe, ge, rhoe = x0, fx0, gx0, rhox0
    den = rhoe + fe
    if den > 0 and den < _INF:
        cand = xe + ge / den
        if cand > lo and cand < hi:
            x = cand
    converged = False
    width_old = hi - lo
    for _ in range(200):
        iters += 1
        f, g, rho, ax, ay, bx, by, fa, fb = _eval(x, ka, na, ra, pa, ca, sa, kb, nb, rb, pb, cb, sb)
        if abs(g) < gbest:
            gbest = abs(g)
            best = x
            hb, bf, bg, brho, bax, bay, bbx, bby, bfa, bfb = True, f, g, rho, ax, ay, bx, by, fa, fb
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
    return lo, hi, best, iters, converged, hb, bf, bg, brho, bax, bay, bbx, bby, bfa, bfb


# --------------------------------------------------------------------------------------------------
# GJK on the support maps of K = A - B (intersection test and a separating start direction)
# --------------------------------------------------------------------------------------------------
@_inner
def _closest_on_segment(px, py, qx, qy):
    """The point p + t (q - p), t in [0, 1], of segment [p, q] nearest the origin: (t, squared distance)."""
    ex = qx - px
    ey = qy - py
    ee = ex * ex + ey * ey
    t = 0.0 if ee == 0 else -(px * ex + py * ey) / ee
    t = min(max(t, 0.0), 1.0)
    cx = px + t * ex
    cy = py + t * ey
    return t, cx * cx + cy * cy


@_inner
def _gjk(d0x, d0y, scale, ka, na, ra, pa, ca, sa, kb, nb, rb, pb, cb, sb):
    """Returns (status, vx, vy, zax, zay, zbx, zby): status 1 separated (direction -v has f > 0),
    2 intersecting/touching (z_a = z_b is a common point), 0 undecided.

    The simplex (at most three points w_k = a_k - b_k of the difference A - B, with their a_k and b_k)
    lives in scalars: 2-D Johnson reduction to the feature nearest the origin."""
    ax, ay, _, _ = _support(ka, na, ra, pa[0], pa[1], ca, sa, d0x, d0y)
    bx, by, _, _ = _support(kb, nb, rb, pb[0], pb[1], cb, sb, -d0x, -d0y)
    w0x, w0y, a0x, a0y, b0x, b0y = ax - bx, ay - by, ax, ay, bx, by
    w1x = w1y = a1x = a1y = b1x = b1y = 0.0
    l0 = 1.0
    l1 = 0.0
    n = 1
    vx, vy = w0x, w0y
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
        if n == 1:
            t, _ = _closest_on_segment(w0x, w0y, wx, wy)
            if t >= 1.0:
                w0x, w0y, a0x, a0y, b0x, b0y = wx, wy, ax, ay, bx, by
                l0 = 1.0
            elif t > 0.0:
                w1x, w1y, a1x, a1y, b1x, b1y = wx, wy, ax, ay, bx, by
                l0 = 1.0 - t
                l1 = t
                n = 2
        else:
            w2x, w2y, a2x, a2y, b2x, b2y = wx, wy, ax, ay, bx, by
            # triangle: origin inside?
            c0 = (w1x - w0x) * (-w0y) - (w1y - w0y) * (-w0x)
            c1 = (w2x - w1x) * (-w1y) - (w2y - w1y) * (-w1x)
            c2 = (w0x - w2x) * (-w2y) - (w0y - w2y) * (-w2x)
            if (c0 >= 0 and c1 >= 0 and c2 >= 0) or (c0 <= 0 and c1 <= 0 and c2 <= 0):
                area = (w1x - w0x) * (w2y - w0y) - (w1y - w0y) * (w2x - w0x)
                if area == 0.0:
                    g0 = g1 = g2 = 1.0 / 3.0
                else:
                    g0 = c1 / area
                    g1 = c2 / area
                    g2 = c0 / area
                zax = g0 * a0x + g1 * a1x + g2 * a2x
                zay = g0 * a0y + g1 * a1y + g2 * a2y
                return 2, 0.0, 0.0, zax, zay, zax, zay
            # the nearest of the three edges becomes the new segment
            t01, q01 = _closest_on_segment(w0x, w0y, w1x, w1y)
            t12, q12 = _closest_on_segment(w1x, w1y, w2x, w2y)
            t20, q20 = _closest_on_segment(w2x, w2y, w0x, w0y)
            if q01 <= q12 and q01 <= q20:
                t = t01
            elif q12 <= q20:
                t = t12
                w0x, w0y, a0x, a0y, b0x, b0y = w1x, w1y, a1x, a1y, b1x, b1y
                w1x, w1y, a1x, a1y, b1x, b1y = w2x, w2y, a2x, a2y, b2x, b2y
            else:
                t = t20
                w1x, w1y, a1x, a1y, b1x, b1y = w0x, w0y, a0x, a0y, b0x, b0y
                w0x, w0y, a0x, a0y, b0x, b0y = w2x, w2y, a2x, a2y, b2x, b2y
            l0 = 1.0 - t
            l1 = t
        vx = l0 * w0x + (l1 * w1x if n == 2 else 0.0)
        vy = l0 * w0y + (l1 * w1y if n == 2 else 0.0)
    zax = l0 * a0x
    zay = l0 * a0y
    zbx = l0 * b0x
    zby = l0 * b0y
    if n == 2:
        zax += l1 * a1x
        zay += l1 * a1y
        zbx += l1 * b1x
        zby += l1 * b1y
    if vx * vx + vy * vy <= (1e-11 * scale) ** 2:
        return 2, vx, vy, zax, zay, zbx, zby
    return 0, vx, vy, zax, zay, zbx, zby


# --------------------------------------------------------------------------------------------------
# multipliers (stationarity (14a) / (28a) on the active rows)
# --------------------------------------------------------------------------------------------------
@_inner
def _constraints(kind, cnt, row, px, py, c, s, zx, zy, out):
    """A_k(x, z) for every row k (:mod:`convex_nav.kinds`: ``constraints``)."""
    dx = zx - px
    dy = zy - py
    bx = c * dx + s * dy
    by = -s * dx + c * dy
    if kind == KIND_POLYGON:
        polygon.constraints(cnt, row, bx, by, out)
    elif kind == KIND_DISCS:
        discs.constraints(cnt, row, bx, by, out)
    else:
        superellipse.constraints(cnt, row, bx, by, out)
    return bx, by


@_inner
def _multipliers(kind, cnt, row, c, s, bx, by, feat, edge, tx, ty, out):
    """Multipliers with sum_k lambda_k nabla_z A_k = (tx, ty) on the active rows (:mod:`convex_nav.kinds`:
    ``multipliers``).

    Polygons: ``edge >= 0`` -> that edge alone; else vertex ``feat`` (edges feat-1 and feat).
    Discs: feat < 100 -> arc of disc feat; else corner feat - 100 (two discs). Superellipse: row 0.
    """
    for k in range(cnt):
        out[k] = 0.0
    if kind == KIND_POLYGON:
        polygon.multipliers(cnt, row, c, s, bx, by, feat, edge, tx, ty, out)
    elif kind == KIND_DISCS:
        discs.multipliers(cnt, row, c, s, bx, by, feat, edge, tx, ty, out)
    else:
        superellipse.multipliers(cnt, row, c, s, bx, by, feat, edge, tx, ty, out)


# --------------------------------------------------------------------------------------------------
# polygon - polygon
# --------------------------------------------------------------------------------------------------
# The polygon-polygon kernels work in one flat scratch ``w`` (see _poly_poly) addressed by offsets: a view
# (slice, reshape) of it would cost two reference-count calls each, more than the arithmetic of a small
# polygon. A polygon's world vertex i is (w[oV + 2 i], w[oV + 2 i + 1]), its outward normal k
# (w[oN + 2 k], w[oN + 2 k + 1]) and that edge's offset w[oO + k].
@_inner
def _world_poly(cnt, row, px, py, c, s, w, oV, oN, oO):
    for i in range(cnt):
        vx = row[POLY_V + 2 * i]
        vy = row[POLY_V + 2 * i + 1]
        x = px + c * vx - s * vy
        y = py + s * vx + c * vy
        w[oV + 2 * i] = x
        w[oV + 2 * i + 1] = y
        nx = row[POLY_N + 2 * i]
        ny = row[POLY_N + 2 * i + 1]
        mx = c * nx - s * ny
        my = s * nx + c * ny
        w[oN + 2 * i] = mx
        w[oN + 2 * i + 1] = my
        w[oO + i] = mx * x + my * y


@_inner
def _point_segment(qx, qy, ax, ay, bx, by):
    ex = bx - ax
    ey = by - ay
    ee = ex * ex + ey * ey
    t = ((qx - ax) * ex + (qy - ay) * ey) / ee
    if t <= 0.0:
        cx, cy = ax, ay
    elif t >= 1.0:
        cx, cy = bx, by  # the end point itself (ax + (bx - ax) may round off it)
    else:
        cx = ax + t * ex
        cy = ay + t * ey
    return (qx - cx) ** 2 + (qy - cy) ** 2, cx, cy


@_inner
def _best_axis(n, w, oN, oO, m, oW):
    """Separating-axis test over one polygon's n edge normals (offsets) against the other's m world
    vertices at oW: the largest separation min_W n.w - o and its edge (the first on ties).

    O(n + m): both vertex lists run counter-clockwise, so the vertex of W minimising n_k . w turns
    counter-clockwise with k; it is followed by a local descent from the previous edge's."""
    j = 0
    v = _INF
    nx = w[oN]
    ny = w[oN + 1]
    for t in range(m):
        val = nx * w[oW + 2 * t] + ny * w[oW + 2 * t + 1]
        if val < v:
            v = val
            j = t
    best = v - w[oO]
    kbest = 0
    for k in range(1, n):
        nx = w[oN + 2 * k]
        ny = w[oN + 2 * k + 1]
        v = nx * w[oW + 2 * j] + ny * w[oW + 2 * j + 1]
        for _ in range(m):
            j2 = j + 1 if j + 1 < m else 0
            v2 = nx * w[oW + 2 * j2] + ny * w[oW + 2 * j2 + 1]
            if v2 < v:
                j = j2
                v = v2
            else:
                break
        sep = v - w[oO + k]
        if sep > best:
            best = sep
            kbest = k
    return best, kbest


@_inner
def _keep_smallest(q, wax, way, wbx, wby, w, oq, ow, k, kmax):
    """Insert a candidate (q, witness pair) into the first k entries of the sorted list (squared distances
    w[oq + t], rows w[ow + 4 t : ow + 4 t + 4]), kept sorted by q (stable: a later equal q goes after), at
    most kmax long."""
    if k == kmax and q >= w[oq + k - 1]:
        return
    t = k if k < kmax else kmax - 1
    while t > 0 and w[oq + t - 1] > q:
        if t < kmax:
            w[oq + t] = w[oq + t - 1]
            r = ow + 4 * t
            w[r] = w[r - 4]
            w[r + 1] = w[r - 3]
            w[r + 2] = w[r - 2]
            w[r + 3] = w[r - 1]
        t -= 1
    w[oq + t] = q
    r = ow + 4 * t
    w[r] = wax
    w[r + 1] = way
    w[r + 2] = wbx
    w[r + 3] = wby


@_inner
def _vertex_edge_pairs(na, oVA, nb, oVB, w, ux, uy, amax, bmin, lim, positive, oq, ow, kmax, oc):
    """The vertex-segment pairs (a vertex of one polygon, an edge of the other) at distance <= lim,
    nearest first: the first ``kmax`` of them go to the sorted list at (oq, ow) (squared distances, rows
    z_a, z_b; see :func:`_keep_smallest`); returns how many were found (``positive``: only pairs at a
    positive distance). ``amax``, ``bmin``: max_A u.a and min_B u.b (the caller's).

    Only candidates are tried: for any unit u and points a, b, |b - a| >= u.b - u.a, so a vertex a with
    min_B u.b - u.a > lim, or an edge e with min_e u.b - max_A u.a > lim, is farther than lim from the
    other polygon (and likewise from B's side): with u the pair's direction this leaves the vertices
    and edges in two thin slabs. The candidates' indices go to w[oc:] (2 max(na, nb) entries, as floats)."""
    lim2 = lim * lim
    oce = oc + max(na, nb)
    k = 0
    for side in range(2):
        nv = na if side == 0 else nb
        ne = nb if side == 0 else na
        oV = oVA if side == 0 else oVB
        oW = oVB if side == 0 else oVA
        # candidate vertices of V and edges of W (projections measured towards the other set)
        ncv = 0
        for i in range(nv):
            pv = ux * w[oV + 2 * i] + uy * w[oV + 2 * i + 1]
            gap = bmin - pv if side == 0 else pv - amax
            if gap <= lim:
                w[oc + ncv] = i
                ncv += 1
        nce = 0
        for j in range(ne):
            j2 = j + 1 if j + 1 < ne else 0
            p0 = ux * w[oW + 2 * j] + uy * w[oW + 2 * j + 1]
            p1 = ux * w[oW + 2 * j2] + uy * w[oW + 2 * j2 + 1]
            gap = min(p0, p1) - amax if side == 0 else bmin - max(p0, p1)
            if gap <= lim:
                w[oce + nce] = j
                nce += 1
        for a in range(ncv):
            i = np.int64(w[oc + a])
            vx = w[oV + 2 * i]
            vy = w[oV + 2 * i + 1]
            for b in range(nce):
                j = np.int64(w[oce + b])
                j2 = j + 1 if j + 1 < ne else 0
                q, cx, cy = _point_segment(vx, vy, w[oW + 2 * j], w[oW + 2 * j + 1], w[oW + 2 * j2], w[oW + 2 * j2 + 1])
                if q > lim2 or (positive and q <= 0.0):
                    continue
                if side == 0:
                    _keep_smallest(q, vx, vy, cx, cy, w, oq, ow, min(k, kmax), kmax)
                else:
                    _keep_smallest(q, cx, cy, vx, vy, w, oq, ow, min(k, kmax), kmax)
                k += 1
    return k


@_inner
def _is_vertex(n, w, oV, x, y):
    for i in range(n):
        if w[oV + 2 * i] == x and w[oV + 2 * i + 1] == y:
            return True
    return False


@_inner
def _vertex_inside(n, oV, m, oN, oO, w, tol):
    """The first of the n vertices at oV inside the polygon with m half-planes (normals at oN, offsets at
    oO: n_k . z <= o_k, within tol)."""
    for i in range(n):
        x = w[oV + 2 * i]
        y = w[oV + 2 * i + 1]
        inside = True
        for k in range(m):
            if w[oN + 2 * k] * x + w[oN + 2 * k + 1] * y - w[oO + k] > tol:
                inside = False
                break
        if inside:
            return True, x, y
    return False, 0.0, 0.0


@_inner
def _common_point(na, oVA, oNA, oOA, nb, oVB, oNB, oOB, w, tol):
    """A point in both (intersecting) polygons: a vertex of one inside the other, else an edge-edge
    crossing (O(na nb) in the worst case; the first vertex found inside ends it)."""
    found, zx, zy = _vertex_inside(na, oVA, nb, oNB, oOB, w, tol)
    if not found:
        found, zx, zy = _vertex_inside(nb, oVB, na, oNA, oOA, w, tol)
    if found:
        return zx, zy
    for i in range(na):
        i2 = (i + 1) % na
        ax = w[oVA + 2 * i]
        ay = w[oVA + 2 * i + 1]
        for j in range(nb):
            j2 = (j + 1) % nb
            rx = w[oVA + 2 * i2] - ax
            ry = w[oVA + 2 * i2 + 1] - ay
            qx = w[oVB + 2 * j2] - w[oVB + 2 * j]
            qy = w[oVB + 2 * j2 + 1] - w[oVB + 2 * j + 1]
            den = rx * qy - ry * qx
            if den == 0.0:
                continue
            wx = w[oVB + 2 * j] - ax
            wy = w[oVB + 2 * j + 1] - ay
            t = (wx * qy - wy * qx) / den
            sp = (wx * ry - wy * rx) / den
            if t >= -1e-12 and t <= 1 + 1e-12 and sp >= -1e-12 and sp <= 1 + 1e-12:
                return ax + t * rx, ay + t * ry
    return 0.5 * (w[oVA] + w[oVB]), 0.5 * (w[oVA + 1] + w[oVB + 1])


@_inner
def _poly_lambda(n, oN, oO, w, zx, zy, edge, tol, tx, ty, out):
    """sum_k lambda_k n_k = (tx, ty) over the rows active at z (an edge, or the two at a vertex)."""
    if edge < 0:
        act0 = -1
        act1 = -1
        for k in range(n):
            if abs(w[oN + 2 * k] * zx + w[oN + 2 * k + 1] * zy - w[oO + k]) <= tol:
                if act0 < 0:
                    act0 = k
                elif act1 < 0:
                    act1 = k
        if act1 < 0:
            edge = act0
        else:
            l1, l2 = _solve2(w[oN + 2 * act0], w[oN + 2 * act1], w[oN + 2 * act0 + 1], w[oN + 2 * act1 + 1], tx, ty)
            out[act0] = max(l1, 0.0)
            out[act1] = max(l2, 0.0)
            return
    if edge >= 0:
        out[edge] = max(w[oN + 2 * edge] * tx + w[oN + 2 * edge + 1] * ty, 0.0)


@_inner
def _poly_poly(na, ra, pa, ca, sa, nb, rb, pb, cb, sb, scale, lookahead, o, la, lb, w):
    # scratch ``w`` (WS_POLY long), by offsets: the world vertices, normals and offsets of A then B, the
    # nearest vertex-edge pairs (squared distances at oq, rows z_a, z_b at ow) and the candidate indices at oc
    nab = na + nb
    oVA = _i8(0)  # (np.int64: a literal 0 would compile the callees a second time, for A's offsets)
    oNA = 2 * na
    oOA = 4 * na
    oVB = 5 * na
    oNB = oVB + 2 * nb
    oOB = oVB + 4 * nb
    oq = 5 * nab
    ow = oq + MAX_PIECES
    oc = _i8(WS_POLY_F)
    _world_poly(na, ra, pa[0], pa[1], ca, sa, w, oVA, oNA, oOA)
    _world_poly(nb, rb, pb[0], pb[1], cb, sb, w, oVB, oNB, oOB)
    # separating axis test: sep(u) = min_B u.b - max_A u.a, u from A to B
    best, ka_ = _best_axis(na, w, oNA, oOA, nb, oVB)
    bux, buy = w[oNA + 2 * ka_], w[oNA + 2 * ka_ + 1]
    sep_b, kb_ = _best_axis(nb, w, oNB, oOB, na, oVA)
    if sep_b > best:
        best = sep_b
        bux, buy = -w[oNB + 2 * kb_], -w[oNB + 2 * kb_ + 1]
    for k in range(MAX_R):
        la[k] = 0.0
        lb[k] = 0.0
    tol = 1e-10 * scale
    # exact distance over vertex-edge pairs when the separating axis says apart (a distance of 0 then
    # means touching by roundoff); candidates within an upper bound: the best axis' two support vertices
    # against the other polygon's two edges at its support vertex
    d2 = _INF
    amax_b = bmin_b = 0.0
    zax = 0.0
    zay = 0.0
    zbx = 0.0
    zby = 0.0
    lim = 0.0
    nfound = 0
    if best > 0.0:
        ia = 0
        for i in range(na):
            if bux * w[oVA + 2 * i] + buy * w[oVA + 2 * i + 1] > bux * w[oVA + 2 * ia] + buy * w[oVA + 2 * ia + 1]:
                ia = i
        jb = 0
        for j in range(nb):
            if bux * w[oVB + 2 * j] + buy * w[oVB + 2 * j + 1] < bux * w[oVB + 2 * jb] + buy * w[oVB + 2 * jb + 1]:
                jb = j
        amax_b = bux * w[oVA + 2 * ia] + buy * w[oVA + 2 * ia + 1]  # max_A and min_B along the best axis
        bmin_b = bux * w[oVB + 2 * jb] + buy * w[oVB + 2 * jb + 1]
        up = _INF
        for e in range(2):
            j = (jb - 1 + e + nb) % nb
            j2 = (j + 1) % nb
            q, _, _ = _point_segment(w[oVA + 2 * ia], w[oVA + 2 * ia + 1], w[oVB + 2 * j], w[oVB + 2 * j + 1],
                                     w[oVB + 2 * j2], w[oVB + 2 * j2 + 1])
            up = min(up, q)
            i = (ia - 1 + e + na) % na
            i2 = (i + 1) % na
            q, _, _ = _point_segment(w[oVB + 2 * jb], w[oVB + 2 * jb + 1], w[oVA + 2 * i], w[oVA + 2 * i + 1],
                                     w[oVA + 2 * i2], w[oVA + 2 * i2 + 1])
            up = min(up, q)
        # (found out to d + lookahead + tol as well: the almost-active pieces below are then the first of them)
        lim = np.sqrt(up) * (1.0 + 1e-9) + 1e-12 * scale + tol + lookahead
        nfound = _vertex_edge_pairs(na, oVA, nb, oVB, w, bux, buy, amax_b, bmin_b, lim, np.bool_(False), oq, ow,
                                    _i8(MAX_PIECES), oc)
        if nfound > 0:
            # a vertex-vertex nearest pair tied (to roundoff) with a vertex-edge pair whose foot is inside
            # the edge: the latter, whose direction is that edge's normal exactly (stationarity holds there)
            t0 = 0
            if _is_vertex(na, w, oVA, w[ow], w[ow + 1]) and _is_vertex(nb, w, oVB, w[ow + 2], w[ow + 3]):
                for t in range(1, min(nfound, MAX_PIECES)):
                    if w[oq + t] > w[oq] * (1.0 + 1e-12):
                        break
                    r = ow + 4 * t
                    if not (_is_vertex(na, w, oVA, w[r], w[r + 1]) and _is_vertex(nb, w, oVB, w[r + 2], w[r + 3])):
                        t0 = t
                        break
            r = ow + 4 * t0
            d2, zax, zay, zbx, zby = w[oq + t0], w[r], w[r + 1], w[r + 2], w[r + 3]
        if d2 <= (1e-15 * scale) ** 2:
            best = 0.0
    if best <= 0.0:
        # intersecting (touching included): the penetration depth is the SAT's, and a common point
        o[O_INT] = 1.0
        o[O_PEN] = -best
        o[O_U], o[O_U + 1] = bux, buy
        zx, zy = _common_point(na, oVA, oNA, oOA, nb, oVB, oNB, oOB, w, tol)
        o[O_PA], o[O_PA + 1], o[O_PB], o[O_PB + 1] = zx, zy, zx, zy
        o[O_NWIT] = 1.0
        o[O_W0A], o[O_W0A + 1], o[O_W0B], o[O_W0B + 1] = zx, zy, zx, zy
        return
    d = np.sqrt(d2)
    ux = (zbx - zax) / d
    uy = (zby - zay) / d
    # near contact the points' difference is a few roundoffs long and its direction noise: keep the best
    # axis of the SAT (an edge normal, exact for vertex-edge contacts) when it separates better
    b_min = _INF
    for j in range(nb):
        b_min = min(b_min, ux * w[oVB + 2 * j] + uy * w[oVB + 2 * j + 1])
    a_max = -_INF
    for i in range(na):
        a_max = max(a_max, ux * w[oVA + 2 * i] + uy * w[oVA + 2 * i + 1])
    if b_min - a_max < best:
        ux = bux
        uy = buy
        a_max = amax_b
        b_min = bmin_b
    # almost-active pieces: h = min over vertex-segment pairs of their squared distance, each C^1 in the
    # poses; the MAX_PIECES nearest within d + lookahead are returned with their own value and gradient
    # the nearest pairs found above (sorted, every one within d + lookahead + tol included: the distance
    # test above ran to at least that far) are the pieces up to that bound; else search again
    lim_p = d + lookahead + tol
    npc = -1
    if lim_p <= lim:
        npc = 0
        lim_p2 = lim_p * lim_p
        for t in range(min(nfound, MAX_PIECES)):
            if w[oq + t] <= 0.0:
                npc = -1
                break
            if w[oq + t] > lim_p2:
                break
            npc += 1
    if npc < 0:
        npc = min(_vertex_edge_pairs(na, oVA, nb, oVB, w, ux, uy, a_max, b_min, lim_p, np.bool_(True), oq, ow,
                                     _i8(MAX_PIECES), oc), MAX_PIECES)
    for t in range(npc):
        q = w[oq + t]
        r = ow + 4 * t
        wax, way, wbx, wby = w[r], w[r + 1], w[r + 2], w[r + 3]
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
    tx = -uy
    ty = ux
    # support faces: A's vertices maximising u.a, B's minimising u.b (at most two each)
    amax = a_max
    bmin = b_min
    nfa = 0
    fa0 = fa1 = 0
    for i in range(na):
        if ux * w[oVA + 2 * i] + uy * w[oVA + 2 * i + 1] >= amax - tol and nfa < 2:
            if nfa == 0:
                fa0 = i
            else:
                fa1 = i
            nfa += 1
    nfb = 0
    fb0 = fb1 = 0
    for j in range(nb):
        if ux * w[oVB + 2 * j] + uy * w[oVB + 2 * j + 1] <= bmin + tol and nfb < 2:
            if nfb == 0:
                fb0 = j
            else:
                fb1 = j
            nfb += 1
    # tangent intervals of the two faces; their overlap is the optimal set Z* (projected)
    alo = _INF
    ahi = -_INF
    for q in range(nfa):
        i = fa0 if q == 0 else fa1
        v = tx * w[oVA + 2 * i] + ty * w[oVA + 2 * i + 1]
        alo = min(alo, v)
        ahi = max(ahi, v)
    blo = _INF
    bhi = -_INF
    for q in range(nfb):
        j = fb0 if q == 0 else fb1
        v = tx * w[oVB + 2 * j] + ty * w[oVB + 2 * j + 1]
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
        for k in range(2):
            tau = lo if k == 0 else hi
            wax = amax * ux + tau * tx
            way = amax * uy + tau * ty
            base = O_W0A if k == 0 else O_W1A
            o[base], o[base + 1] = wax, way
            o[base + 2], o[base + 3] = wax + d * ux, way + d * uy
        # the edges' indices (edge k joins vertex k and k+1)
        edge_a = fa0 if (fa0 + 1) % na == fa1 else fa1
        edge_b = fb0 if (fb0 + 1) % nb == fb1 else fb1
        zax, zay = o[O_W0A], o[O_W0A + 1]
        zbx, zby = o[O_W0B], o[O_W0B + 1]
    else:
        o[O_NWIT] = 1.0
        o[O_W0A], o[O_W0A + 1], o[O_W0B], o[O_W0B + 1] = zax, zay, zbx, zby
    o[O_PA], o[O_PA + 1], o[O_PB], o[O_PB + 1] = zax, zay, zbx, zby
    # active rows at the unique optimal point (or the common edge when Z* is a segment)
    _poly_lambda(na, oNA, oOA, w, zax, zay, edge_a, tol, 2.0 * d * ux, 2.0 * d * uy, la)
    _poly_lambda(nb, oNB, oOB, w, zbx, zby, edge_b, tol, -2.0 * d * ux, -2.0 * d * uy, lb)


# --------------------------------------------------------------------------------------------------
# pairs with a strictly convex shape
# --------------------------------------------------------------------------------------------------
@_inner
def _kink_edge(kind, cnt, row, c, s, f_lo, f_hi):
    """Index of the polygon edge between support vertices f_lo and f_hi (adjacent), else -1."""
    if kind != KIND_POLYGON or f_lo == f_hi:
        return -1
    if (f_lo + 1) % cnt == f_hi:
        return f_lo
    if (f_hi + 1) % cnt == f_lo:
        return f_hi
    return -1


@_inner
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


@_inner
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


@_inner
def _arc_bound(U, Q, i, j):
    """Lower bound of H(u) = h_{A-B}(u) for u on the arc from U[i] to U[j] (counter-clockwise, < pi/2),
    given the support points Q of A - B there: H(u) >= max(u.q_i, u.q_j) on the arc (both points lie in
    A - B), and that maximum of two sinusoids is least at an end or where they cross (u normal to
    q_j - q_i); neither has its own minimum inside such an arc (u.q_i >= 0 at its end)."""
    u1x, u1y, u2x, u2y = U[i, 0], U[i, 1], U[j, 0], U[j, 1]
    p1x, p1y, p2x, p2y = Q[i, 0], Q[i, 1], Q[j, 0], Q[j, 1]
    lb = min(max(u1x * p1x + u1y * p1y, u1x * p2x + u1y * p2y), max(u2x * p1x + u2y * p1y, u2x * p2x + u2y * p2y))
    ex = p2x - p1x
    ey = p2y - p1y
    en = np.sqrt(ex * ex + ey * ey)
    if en > 0.0:
        nx = ey / en
        ny = -ex / en
        if nx * (u1x + u2x) + ny * (u1y + u2y) < 0.0:
            nx, ny = -nx, -ny
        if u1x * ny - u1y * nx >= 0.0 and nx * u2y - ny * u2x >= 0.0:
            lb = min(lb, nx * p1x + ny * p1y)
    return lb


@_inner
def _probe(U, Q, H, i, ux, uy, ka, na, ra, pa, ca, sa, kb, nb, rb, pb, cb, sb):
    """Support point of A - B in direction u and H(u) = u . q, stored at index i."""
    ax, ay, _, _ = _support(ka, na, ra, pa[0], pa[1], ca, sa, ux, uy)
    bx, by, _, _ = _support(kb, nb, rb, pb[0], pb[1], cb, sb, -ux, -uy)
    U[i, 0] = ux
    U[i, 1] = uy
    Q[i, 0] = ax - bx
    Q[i, 1] = ay - by
    H[i] = ux * (ax - bx) + uy * (ay - by)


@_inner
def _ccw_before(ax, ay, bx, by):
    """Does direction a come before direction b counter-clockwise from angle 0 (angles in [0, 2 pi))?"""
    ha = 0 if (ay > 0.0 or (ay == 0.0 and ax > 0.0)) else 1
    hb = 0 if (by > 0.0 or (by == 0.0 and bx > 0.0)) else 1
    if ha != hb:
        return ha < hb
    return ax * by - ay * bx > 0.0


_PEN_TOL = 1e-12  # branch and bound gap (x size) before the Newton polish
_C8 = np.cos(2.0 * np.pi * np.arange(8) / 8)
_S8 = np.sin(2.0 * np.pi * np.arange(8) / 8)


@_inner
def _penetration(ka, na, ra, pa, ca, sa, kb, nb, rb, pb, cb, sb, scale, wrk):
    """Penetration depth min_u H(u), H(u) = h_A(u) + h_B(-u) (the support function of A - B, whose
    boundary the origin's nearest point lies on): (depth, u, certified).

    Branch and bound over directions (the 2-D EPA): arcs between sampled directions carry the lower
    bound of :func:`_arc_bound`; the arc with the least bound is split at its chord's normal (the
    bound's minimiser) until the best sampled H is within 1e-12 x the size of the least bound -- a
    certificate of the global minimum. A polygon edge normal next to the best direction where H has its
    kink minimum (one-sided derivatives of opposite signs) is then the answer exactly; otherwise the best
    direction is polished by the safeguarded Newton iteration of :func:`_refine` on f = -H (its local
    maximum), which settles the last digits."""
    # scratch (``wrk``, WS_PEN long): directions U, support points Q of A - B, H, the arcs' bounds LB and
    # the ring order NXT (arc i runs from direction i to direction NXT[i], counter-clockwise; new directions
    # are appended)
    T = wrk
    U = T[: 2 * _NDIR].reshape((_i8(_NDIR), _i8(2)))
    Q = T[2 * _NDIR : 4 * _NDIR].reshape((_i8(_NDIR), _i8(2)))
    H = T[4 * _NDIR : 5 * _NDIR]
    LB = T[5 * _NDIR : 6 * _NDIR]
    NXT = T[6 * _NDIR : 7 * _NDIR]
    n = np.int64(8)  # (np.int64: not a literal-typed index into _arc_bound)
    for i in range(n):
        _probe(U, Q, H, i, _C8[i], _S8[i], ka, na, ra, pa, ca, sa, kb, nb, rb, pb, cb, sb)
        NXT[i] = (i + 1) % n
    for i in range(n):
        LB[i] = _arc_bound(U, Q, i, np.int64(NXT[i]))
    tol = _PEN_TOL * scale
    certified = False
    ib = np.int64(0)
    for k in range(1, n):
        if H[k] < H[ib]:
            ib = k
    while True:
        il = np.int64(0)
        for k in range(1, n):
            # the least bound, ties to the direction first counter-clockwise from angle 0 (as a sorted list)
            if LB[k] < LB[il] or (LB[k] == LB[il] and _ccw_before(U[k, 0], U[k, 1], U[il, 0], U[il, 1])):
                il = k
        if H[ib] - LB[il] <= tol:
            certified = True
            break
        if n == _NDIR:
            break
        j = np.int64(NXT[il])
        u1x, u1y, u2x, u2y = U[il, 0], U[il, 1], U[j, 0], U[j, 1]
        ex = Q[j, 0] - Q[il, 0]
        ey = Q[j, 1] - Q[il, 1]
        en = np.sqrt(ex * ex + ey * ey)
        split = False
        nx = ny = 0.0
        if en > 0.0:
            nx = ey / en
            ny = -ex / en
            if nx * (u1x + u2x) + ny * (u1y + u2y) < 0.0:
                nx, ny = -nx, -ny
            split = u1x * ny - u1y * nx > 1e-15 and nx * u2y - ny * u2x > 1e-15
        if not split:
            nx = u1x + u2x
            ny = u1y + u2y
            nn = np.sqrt(nx * nx + ny * ny)
            nx /= nn
            ny /= nn
            if u1x * ny - u1y * nx <= 1e-15 or nx * u2y - ny * u2x <= 1e-15:
                LB[il] = min(H[il], H[j])  # the arc is too narrow to split: its ends decide
                continue
        k = n  # the new direction, between il and j
        n += 1
        _probe(U, Q, H, k, nx, ny, ka, na, ra, pa, ca, sa, kb, nb, rb, pb, cb, sb)
        NXT[k] = j
        NXT[il] = k
        LB[il] = _arc_bound(U, Q, il, k)
        LB[k] = _arc_bound(U, Q, k, j)
        if H[k] < H[ib] or (H[k] == H[ib] and _ccw_before(U[k, 0], U[k, 1], U[ib, 0], U[ib, 1])):
            ib = k
    ip = np.int64(0)
    for k in range(n):
        if np.int64(NXT[k]) == ib:
            ip = k
    ux, uy, depth = U[ib, 0], U[ib, 1], H[ib]
    # a minimum at a kink of H (a polygon's edge normal n: the overlap is least along it) is n exactly:
    # H'(psi) = t . q(psi) (t = u rotated by +90 degrees, q the support point of A - B), whose one-sided
    # values at n take the edge's two ends, so t . q- <= 0 <= t . q+ (the other set's support point
    # projects onto the edge) makes n a local minimum. Tried at the edge normal nearest the best direction
    # when it is no worse than that direction; else the Newton polish below.
    it = 0
    kink = False
    for side in range(2):
        if side == 0 and ka == KIND_POLYGON:
            e, nx, ny = _edge_toward(ka, na, ra, ca, sa, ux, uy)
            row, cnt, c, s, p = ra, na, ca, sa, pa
            qx, qy, _, _ = _support(kb, nb, rb, pb[0], pb[1], cb, sb, -nx, -ny)
            sgn = 1.0
        elif side == 1 and kb == KIND_POLYGON:
            e, mx, my = _edge_toward(kb, nb, rb, cb, sb, -ux, -uy)
            nx, ny = -mx, -my
            row, cnt, c, s, p = rb, nb, cb, sb, pb
            qx, qy, _, _ = _support(ka, na, ra, pa[0], pa[1], ca, sa, nx, ny)
            sgn = -1.0
        else:
            continue
        e2 = (e + 1) % cnt
        v0x = p[0] + c * row[POLY_V + 2 * e] - s * row[POLY_V + 2 * e + 1]
        v0y = p[1] + s * row[POLY_V + 2 * e] + c * row[POLY_V + 2 * e + 1]
        v1x = p[0] + c * row[POLY_V + 2 * e2] - s * row[POLY_V + 2 * e2 + 1]
        v1y = p[1] + s * row[POLY_V + 2 * e2] + c * row[POLY_V + 2 * e2 + 1]
        tx = -ny
        ty = nx
        # side 0: q = v - b (b = qx, qy) runs over the edge from v0 to v1; side 1: q = a - w, w from v0 to v1
        d0 = sgn * (tx * (v0x - qx) + ty * (v0y - qy))  # H' just clockwise of n (the edge's first end)
        d1 = sgn * (tx * (v1x - qx) + ty * (v1y - qy))  # and just counter-clockwise (its second end)
        if not (d0 <= 0.0 and d1 >= 0.0):
            continue
        ax, ay, _, _ = _support(ka, na, ra, pa[0], pa[1], ca, sa, nx, ny)
        bx, by, _, _ = _support(kb, nb, rb, pb[0], pb[1], cb, sb, -nx, -ny)
        h = nx * (ax - bx) + ny * (ay - by)
        if h <= depth:
            depth, ux, uy = h, nx, ny
            kink = True
            break
    if not kink:
        psi0 = np.arctan2(uy, ux)
        # the polish starts with a step of a quarter of the narrower neighbouring arc (the minimum lies
        # within one of them)
        step = _INF
        for k in (ip, np.int64(NXT[ib])):
            step = min(step, abs(np.arctan2(ux * U[k, 1] - uy * U[k, 0], ux * U[k, 0] + uy * U[k, 1])))
        _, _, best, it, _, hb, f, _, _, _, _, _, _, _, _ = _refine(psi0, max(0.25 * step, 1e-12), scale, np.bool_(False),
                                                                   0.0, 0.0, 0.0, ka, na, ra, pa, ca, sa, kb, nb, rb, pb,
                                                                   cb, sb)
        if not hb:
            f, _, _, _, _, _, _, _, _ = _eval(best, ka, na, ra, pa, ca, sa, kb, nb, rb, pb, cb, sb)
        if -f < depth:
            depth = -f
            ux = np.cos(best)
            uy = np.sin(best)
        # a kink next to the polished direction: the polygons' edge normals nearest it
        for side in range(2):
            if side == 0 and ka == KIND_POLYGON:
                _, nx, ny = _edge_toward(ka, na, ra, ca, sa, ux, uy)
            elif side == 1 and kb == KIND_POLYGON:
                _, nx, ny = _edge_toward(kb, nb, rb, cb, sb, -ux, -uy)
                nx, ny = -nx, -ny
            else:
                continue
            ax, ay, _, _ = _support(ka, na, ra, pa[0], pa[1], ca, sa, nx, ny)
            bx, by, _, _ = _support(kb, nb, rb, pb[0], pb[1], cb, sb, -nx, -ny)
            h = nx * (ax - bx) + ny * (ay - by)
            if h < depth:
                depth, ux, uy = h, nx, ny
    return max(depth, 0.0), ux, uy, certified, n + it


@_inner
def _intersecting(ka, na, ra, pa, ca, sa, kb, nb, rb, pb, cb, sb, zax, zay, zbx, zby, o, wrk):
    """Overlap (touching included): h = 0, a common point, and the penetration depth (exact, see
    :func:`_penetration`) with its direction in ``O_U``."""
    scale = ra[RADIUS] + rb[RADIUS]
    pen, ux, uy, certified, evals = _penetration(ka, na, ra, pa, ca, sa, kb, nb, rb, pb, cb, sb, scale, wrk)
    o[O_ITERS] = evals
    o[O_DIST] = 0.0
    o[O_H] = 0.0
    o[O_INT] = 1.0
    o[O_PEN] = pen
    o[O_U], o[O_U + 1] = ux, uy
    if not certified:
        o[O_STATUS] = STATUS_MAXITER
    mx = 0.5 * (zax + zbx)
    my = 0.5 * (zay + zby)
    o[O_PA], o[O_PA + 1], o[O_PB], o[O_PB + 1] = mx, my, mx, my
    o[O_NWIT] = 1.0
    o[O_W0A], o[O_W0A + 1], o[O_W0B], o[O_W0B + 1] = mx, my, mx, my


@_inner
def _convex_pair(ka, na, ra, pa, ca, sa, kb, nb, rb, pb, cb, sb, scale, warm, o, la, lb, ca_, cb_):
    """A pair with a strictly convex shape (module docstring): the separated result into o, la, lb and
    the constraint values ca_, cb_; or, when the sets touch or overlap, only (True, a common point as
    z_a, z_b) for :func:`_intersecting` (called once, by the caller). (ca, sa), (cb, sb): the cosine and
    sine of pa[2], pb[2] (the caller's, computed once)."""
    for k in range(MAX_R):
        la[k] = 0.0
        lb[k] = 0.0
    # starting direction: warm start, else the centre line
    psi0 = 0.0
    have = False
    f0 = g0 = rho0 = 0.0
    if np.isfinite(warm[0]) and np.isfinite(warm[1]) and (warm[0] != 0.0 or warm[1] != 0.0):
        psi0 = np.arctan2(warm[1], warm[0])
        f0, g0, rho0, _, _, _, _, _, _ = _eval(psi0, ka, na, ra, pa, ca, sa, kb, nb, rb, pb, cb, sb)
        have = f0 > 0
    step0 = 1e-3
    if not have:
        dx = pb[0] - pa[0]
        dy = pb[1] - pa[1]
        if dx != 0.0 or dy != 0.0:
            psi0 = np.arctan2(dy, dx)
            f0, g0, rho0, _, _, _, _, _, _ = _eval(psi0, ka, na, ra, pa, ca, sa, kb, nb, rb, pb, cb, sb)
            have = f0 > 0
        step0 = 0.05
    iters = 0
    status = 0
    pre = have  # f0, g0, rho0 are the evaluation at psi0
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
            return True, zax, zay, zbx, zby
        else:
            # undecided (extremely close): refine from -v and decide by the sign of the maximum
            psi0 = np.arctan2(-vy, -vx)
            step0 = 1e-6
    kink = False
    if have and (ka == KIND_POLYGON or kb == KIND_POLYGON):
        kink, psi_k = _kink_certificate(psi0, ka, na, ra, pa, ca, sa, kb, nb, rb, pb, cb, sb)
    if kink:
        lo, hi, best, it, conv = psi_k - KINK_DPSI, psi_k + KINK_DPSI, psi_k, 1, True
        hb = False
    else:
        lo, hi, best, it, conv, hb, f, g, rho, ax, ay, bx, by, fa, fb = _refine(
            psi0, step0, scale, pre, f0, g0, rho0, ka, na, ra, pa, ca, sa, kb, nb, rb, pb, cb, sb)
    iters += it
    if not hb:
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
            # the separation keeps its sign: both ends <= 0 is a touching or overlapping pair (a norm here
            # reported overlaps of up to 6e-10 m between flat superellipse sides as separations)
            f_end = max(f_l, f_h)
            f = np.sqrt((bx - ax) ** 2 + (by - ay) ** 2) if f_end > 0.0 else f_end
            edge_a = -2  # mark: direction from the points
    if f <= 1e-13 * scale:
        # the maximum separation is not positive: touching or overlapping
        if status != 0 or f <= 0.0:
            st, vx, vy, zax, zay, zbx, zby = _gjk(np.cos(best), np.sin(best), scale, ka, na, ra, pa, ca, sa, kb, nb, rb, pb, cb, sb)
            if st != 1:
                return True, zax, zay, zbx, zby
        if f <= 0.0:
            return True, ax, ay, ax, ay
    ux = np.cos(best)
    uy = np.sin(best)
    if edge_a >= 0 or edge_b >= 0 or edge_a == -2:
        nrm = np.sqrt((bx - ax) ** 2 + (by - ay) ** 2)
        # within 1e-6 of the size of contact the points' roundoff (~1e-16 of the size) would turn their
        # difference's direction by up to 1e-10 rad (and noise at touching): keep the angle's direction
        if nrm > 1e-6 * scale:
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
    return False, 0.0, 0.0, 0.0, 0.0


# --------------------------------------------------------------------------------------------------
# batch driver
# --------------------------------------------------------------------------------------------------
@_inner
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


@_inner
def _insert_piece(o, m, tmp):
    """Insert the piece (h_k = tmp[O_H], gradients tmp[O_GRAD : O_GRAD + 6]) into the first m pieces of
    o, kept sorted by h_k (a later equal one after) and at most MAX_PIECES long; returns the new count."""
    q = tmp[O_H]
    if m == MAX_PIECES and q >= o[O_PIECE + PIECE_W * (m - 1)]:
        return m
    t = m if m < MAX_PIECES else MAX_PIECES - 1
    while t > 0 and o[O_PIECE + PIECE_W * (t - 1)] > q:
        for r in range(PIECE_W):
            o[O_PIECE + PIECE_W * t + r] = o[O_PIECE + PIECE_W * (t - 1) + r]
        t -= 1
    base = O_PIECE + PIECE_W * t
    o[base] = q
    for r in range(6):
        o[base + 1 + r] = tmp[O_GRAD + r]
    return min(m + 1, MAX_PIECES)


@_inner
def _mixed_pieces(kp, np_, rp, pp, kc, nc, rc, pc, poly_is_a, scale, lookahead, o):
    """Almost-active pieces of a polygon / strictly convex pair: h = min over the polygon's edges of
    the squared distance from the convex shape to that edge (a segment), each piece C^1 in the poses
    (the convex side makes its witness unique). Edges within ``distance + lookahead`` are solved as
    segment pairs and stored like the polygon-polygon pieces (value, gradients)."""
    d = o[O_DIST]
    c = np.cos(pp[2])
    s = np.sin(pp[2])
    cc = np.cos(pc[2])
    sc = np.sin(pc[2])
    kpoly = np.int64(KIND_POLYGON)  # (np.int64: no literal-typed specialisation of _convex_pair)
    two = np.int64(2)
    seg = np.zeros(rp.shape[0])
    tmp = np.zeros(_i8(NOUT))
    la = np.zeros(_i8(MAX_R))
    lb = np.zeros(_i8(MAX_R))
    cn = np.zeros(_i8(MAX_R))
    cm = np.zeros(_i8(MAX_R))
    # the pair's own direction (A to B) and the convex shape's witness point: the separation of an edge
    # and the convex shape along that direction is a lower bound on their distance (distance is the
    # largest separation over directions), and the direction is a good start for the segment pair
    ux = o[O_U]
    uy = o[O_U + 1]
    warm = np.zeros(_i8(2))
    if poly_is_a:
        qx, qy = o[O_PB], o[O_PB + 1]  # the convex shape's witness point
    else:
        qx, qy = o[O_PA], o[O_PA + 1]
    zc = ux * qx + uy * qy  # min over the convex shape (B) of u . b, or max over it (A) of u . a
    rc_r = rc[RADIUS]
    npc = np.int64(0)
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
            inter, _, _, _, _ = _convex_pair(kpoly, two, seg, pp, c, s, kc, nc, rc, pc, cc, sc, scale, warm, tmp, la, lb, cn, cm)
        else:
            inter, _, _, _, _ = _convex_pair(kc, nc, rc, pc, cc, sc, kpoly, two, seg, pp, c, s, scale, warm, tmp, la, lb, cn, cm)
        if inter or tmp[O_DIST] > d + lookahead:
            continue
        if poly_is_a:
            _grad_rows(tmp, pp, pc)
        else:
            _grad_rows(tmp, pc, pp)
        npc = _insert_piece(o, npc, tmp)
    o[O_NPIECE] = npc


@_inlined
def _pair(ka, na, ra, xa, kb, nb, rb, xb, warm, lookahead, o, la, lb, con_a, con_b, ws):
    """One pair into its output row ``o`` (NOUT), multipliers and constraint values (MAX_R each).

    The computation runs in a frame translated to A's position (the first 6 of the scratch ``ws``, NWS
    long: the two local poses), so the result keeps its digits however far from the origin the pair is; witness
    points are translated back at the end."""
    for k in range(NOUT):
        o[k] = 0.0
    for k in range(MAX_R):
        con_a[k] = 0.0
        con_b[k] = 0.0
    ox = xa[0]
    oy = xa[1]
    pa = ws[:3]
    pb = ws[3:6]
    wrk = ws[6:]
    pa[0] = 0.0
    pa[1] = 0.0
    pa[2] = xa[2]
    pb[0] = xb[0] - ox
    pb[1] = xb[1] - oy
    pb[2] = xb[2]
    ca = np.cos(pa[2])
    sa = np.sin(pa[2])
    cb = np.cos(pb[2])
    sb = np.sin(pb[2])
    scale = ra[RADIUS] + rb[RADIUS]
    if ka == KIND_POLYGON and kb == KIND_POLYGON:
        _poly_poly(na, ra, pa, ca, sa, nb, rb, pb, cb, sb, scale, lookahead, o, la, lb, wrk)
        _constraints(ka, na, ra, pa[0], pa[1], ca, sa, o[O_PA], o[O_PA + 1], con_a)
        _constraints(kb, nb, rb, pb[0], pb[1], cb, sb, o[O_PB], o[O_PB + 1], con_b)
    else:
        inter, zax, zay, zbx, zby = _convex_pair(ka, na, ra, pa, ca, sa, kb, nb, rb, pb, cb, sb, scale, warm, o, la, lb, con_a, con_b)
        if inter:
            _intersecting(ka, na, ra, pa, ca, sa, kb, nb, rb, pb, cb, sb, zax, zay, zbx, zby, o, wrk)
            for k in range(MAX_R):
                la[k] = 0.0
                lb[k] = 0.0
            _constraints(ka, na, ra, pa[0], pa[1], ca, sa, o[O_PA], o[O_PA + 1], con_a)
            _constraints(kb, nb, rb, pb[0], pb[1], cb, sb, o[O_PB], o[O_PB + 1], con_b)
    _grad_rows(o, pa, pb)
    if lookahead > 0.0 and o[O_INT] < 0.5 and (ka == KIND_POLYGON) != (kb == KIND_POLYGON):
        if ka == KIND_POLYGON:
            _mixed_pieces(ka, na, ra, pa, kb, nb, rb, pb, np.bool_(True), scale, lookahead, o)
        else:
            _mixed_pieces(kb, nb, rb, pb, ka, na, ra, pa, np.bool_(False), scale, lookahead, o)
    # back to the world frame: the points (gradients, pieces and constraint values are relative)
    nw = 2 if o[O_NWIT] > 1.5 else 1
    for c in (O_PA, O_PB, O_W0A, O_W0B):
        o[c] += ox
        o[c + 1] += oy
    if nw == 2:
        for c in (O_W1A, O_W1B):
            o[c] += ox
            o[c + 1] += oy


@entry
def batch_distance(kinds, counts, rows, poses, pairs, warm, lookahead, out, lam_a, lam_b, con_a, con_b):
    """Minimum distance for every pair (i, j) of ``pairs`` among the packed shapes.

    out (P, NOUT) float, lam_*/con_* (P, MAX_R): multipliers and constraint values at z*.
    """
    ws = np.empty(_i8(NWS))
    for q in range(pairs.shape[0]):
        i = pairs[q, 0]
        j = pairs[q, 1]
        _pair(kinds[i], counts[i], rows[i], poses[i], kinds[j], counts[j], rows[j], poses[j], warm[q], lookahead,
              out[q], lam_a[q], lam_b[q], con_a[q], con_b[q], ws)


@_inner
def _scratch():
    """One pair's multiplier and constraint rows and :func:`_pair`'s workspace, reused pair by pair."""
    return (np.empty(_i8(MAX_R)), np.empty(_i8(MAX_R)), np.empty(_i8(MAX_R)), np.empty(_i8(MAX_R)),
            np.empty(_i8(NWS)))


@_inner
def _pair_row(kinds, counts, rows, poses, pairs, warm, lookahead, q, o, s):
    """Pair ``q`` of ``pairs`` into the output row ``o``, with the scratch ``s`` of :func:`_scratch`."""
    i = pairs[q, 0]
    j = pairs[q, 1]
    _pair(kinds[i], counts[i], rows[i], poses[i], kinds[j], counts[j], rows[j], poses[j], warm[q], lookahead,
          o, s[0], s[1], s[2], s[3], s[4])


@entry
def batch_rows(kinds, counts, rows, poses, pairs, warm, lookahead, out):
    """:func:`batch_distance`'s output rows ``out`` (P, NOUT) only, for callers that read no multiplier arrays
    (the shields: the rows carry the witnesses and the multipliers' sums they need): one scratch row per
    multiplier and constraint array, reused pair by pair, instead of four (P, MAX_R) arrays."""
    s = _scratch()
    for q in range(pairs.shape[0]):
        _pair_row(kinds, counts, rows, poses, pairs, warm, lookahead, q, out[q], s)


@_inner
def batch_separation(kinds, counts, rows, poses, pairs, warm, lookahead, sep):
    """:func:`batch_distance`'s distance, intersection flag and separating direction only, for callers that
    need no multipliers (the environment's near list): ``sep`` (P, 4) gets ``O_DIST``, ``O_INT``, ``O_U``,
    ``O_U + 1`` of each pair's output row (``warm``: at least as many rows as ``pairs``, the first ones
    read). The same computation pair by pair, with one scratch output row reused as well (a (P, NOUT) output
    and four (P, MAX_R) multiplier arrays are ~3 kB a pair, which a step would allocate and fault in afresh)."""
    s = _scratch()
    o = np.empty(_i8(NOUT))
    for q in range(pairs.shape[0]):
        _pair_row(kinds, counts, rows, poses, pairs, warm, lookahead, q, o, s)
        sep[q, 0] = o[O_DIST]
        sep[q, 1] = o[O_INT]
        sep[q, 2] = o[O_U]
        sep[q, 3] = o[O_U + 1]


COORD_MAX = 1e9  # m: the supported |px|, |py| (convex_nav.geometry.COORD_MAX)

# error codes of the checking entry points (the Python side turns them into ValueErrors)
E_OK, E_POSE_NAN, E_POSE_RANGE, E_PAIR_RANGE, E_PAIR_SELF, E_POSE_SHAPE = 0, 1, 2, 3, 4, 5


@_inner
def _check_pose(x0, x1, x2):
    if not (np.isfinite(x0) and np.isfinite(x1) and np.isfinite(x2)):
        return E_POSE_NAN
    if abs(x0) > COORD_MAX or abs(x1) > COORD_MAX:
        return E_POSE_RANGE
    return E_OK


# the flat buffer of the single-pair entry point: the output row, multipliers a, b, constraint values
# a, b, the two counts, and the scratch of the call (warm start, NWS for _pair)
B_LA = NOUT
B_LB = B_LA + MAX_R
B_CA = B_LB + MAX_R
B_CB = B_CA + MAX_R
B_NA = B_CB + MAX_R
B_NB = B_NA + 1
B_WARM = B_NB + 1
B_WS = B_WARM + 2
NBUF = B_WS + NWS


@_lazy_jit(i8, A1, POSE, A1, POSE, f8, f8, A1)
def pair_distance(ra, xa, rb, xb, wx, wy, buf):
    """One pair, checked: returns 0, or ``10 * which + code`` (which: 1 pose_a, 2 pose_b; code E_*)
    without computing. The shapes are their packed rows (kind and count in columns KIND_AT, COUNT_AT).
    A non-finite warm start (wx, wy) is ignored. ``buf`` (NBUF,): see B_* (the output row first).

    The poses are any 1-D float64 arrays (``POSE``: any strides, read-only or not, any alignment; read
    here once, as scalars): the caller checks the type, the dtype and the number of dimensions, which
    the extension's argument conversion trusts."""
    if xa.shape[0] != 3:
        return 10 + E_POSE_SHAPE
    e = _check_pose(xa[0], xa[1], xa[2])
    if e != E_OK:
        return 10 + e
    if xb.shape[0] != 3:
        return 20 + E_POSE_SHAPE
    e = _check_pose(xb[0], xb[1], xb[2])
    if e != E_OK:
        return 20 + e
    ka = np.int64(ra[KIND_AT])
    na = np.int64(ra[COUNT_AT])
    kb = np.int64(rb[KIND_AT])
    nb = np.int64(rb[COUNT_AT])
    warm = buf[B_WARM : B_WARM + 2]
    warm[0] = 0.0
    warm[1] = 0.0
    if np.isfinite(wx) and np.isfinite(wy):  # else no warm start (as in batches)
        warm[0] = wx
        warm[1] = wy
    _pair(ka, na, ra, xa, kb, nb, rb, xb, warm, 0.0, buf[:NOUT], buf[B_LA:B_LB], buf[B_LB:B_CA], buf[B_CA:B_CB],
          buf[B_CB:B_NA], buf[B_WS:])
    buf[B_NA] = na
    buf[B_NB] = nb
    return E_OK


@_lazy_jit(nt.UniTuple(i8, 2), A2, I2, i8)
def check_batch(poses, pairs, n):
    """(code, index) of the first bad pose (E_POSE_*) or pair (E_PAIR_*), else (E_OK, 0)."""
    for i in range(poses.shape[0]):
        x = poses[i]
        e = _check_pose(x[0], x[1], x[2])
        if e != E_OK:
            return e, i
    for q in range(pairs.shape[0]):
        i = pairs[q, 0]
        j = pairs[q, 1]
        if i < 0 or i >= n or j < 0 or j >= n:
            return E_PAIR_RANGE, q
        if i == j:
            return E_PAIR_SELF, q
    return E_OK, 0


use_compiled(globals())
