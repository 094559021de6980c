"""Compiled rows of the sampled-data formulation (see :mod:`shields.sampled` for the derivation).

One call per step: broad phase, every distance, and for every pair the rows ``C u >= lo`` that bound the
pair's separation along the direction fixed at the sample, at the end of the held period.
"""

from __future__ import annotations

import numpy as np
from numba import njit

from convex_nav import _kernels as K
from convex_nav._layout import KIND_POLYGON, MAX_R, POLY_V, RADIUS
from shields._assembly import _row, pairs_within

MAX_FEATURES = 4
"""Polygon vertices that may become the support point within one period get a row each, up to this
many; beyond it one support point with the remainder bound stands for them."""
FEAT_W = 5  # per feature: arm x, arm y (world frame, from the body's position), gap, c_plus, c_minus
SUBDIVIDE = 4
"""Sub-intervals of the rotation range in the remainder bound of a support point (:func:`remainder`)."""


@njit(cache=True)
def _rotate(bx, by, ang):
    c = np.cos(ang)
    s = np.sin(ang)
    return c * bx - s * by, s * bx + c * by


@njit(cache=True)
def _vertex_remainder(vd, vc, dmax, sgn):
    """``sup_{0 < t <= dmax} [psi(t) - psi(0) - psi'(0) t] / t`` for one vertex, exactly: with
    ``psi(t) = vd cos(t) + sgn vc sin(t)`` (``vd = v.d``, ``vc = cross(v, d)``) the two terms of the
    remainder are monotone in t, so their worst ratios sit at ``t = dmax``."""
    r = 0.0
    if vd < 0.0:
        r += -vd * (1.0 - np.cos(dmax)) / dmax
    if sgn * vc < 0.0:
        r += -sgn * vc * (dmax - np.sin(dmax)) / dmax
    return r


@njit(cache=True)
def remainder(kind, cnt, row, bx, by, ax, ay, dmax, sgn):
    """A rigorous upper bound of ``sup_{0 < t <= dmax} N(t) / t`` with ``N(t) = psi(t) - psi(0) - psi'(0) t``,
    ``psi(t)`` the body's support function in the body direction ``(bx, by)`` turned by ``-sgn t`` (the
    body turning by ``+sgn t``), ``(ax, ay)`` its support point there (body frame).

    On each of ``SUBDIVIDE`` sub-intervals ``[t0, t1]`` (support point a0 at t0, a1 at t1, chord
    ``D = |a1 - a0|``, which bounds ``|a(t) - a0|`` while the sub-interval turns by less than pi/2):
    ``psi(t) <= a0.v(t) + D (t - t0)`` and ``a0.v(t) <= psi(t0) + psi'(t0)(t - t0) + |a0| (t - t0)^2 / 2``
    (module :mod:`shields.sampled`), so ``N`` is below a convex quadratic whose maximum over the
    sub-interval is at an end; dividing by ``t >= t0`` (on the first sub-interval ``N(t) <= D t + |a0| t^2/2``
    directly) bounds the ratio.
    """
    if dmax <= 0.0:
        return 0.0
    h = dmax / SUBDIVIDE
    big = h >= 0.5 * np.pi
    rad = row[RADIUS]
    psi0 = ax * bx + ay * by
    # psi'(t) = sgn * (a . (sin, -cos)) at the direction angle beta - sgn t
    d0 = sgn * (ax * by - ay * bx)
    best = 0.0
    pax, pay = ax, ay
    n_prev = 0.0
    t_prev = 0.0
    slope_prev = d0
    for k in range(1, SUBDIVIDE + 1):
        t = k * h
        vx, vy = _rotate(bx, by, -sgn * t)
        qx, qy, _f, _r = K._support_body(kind, cnt, row, vx, vy)
        if big:
            chord = rad + np.sqrt(pax * pax + pay * pay)
        else:
            chord = np.sqrt((qx - pax) ** 2 + (qy - pay) ** 2)
        arm = np.sqrt(pax * pax + pay * pay)
        if k == 1:
            best = max(best, chord + 0.5 * arm * h)
        else:
            quad_end = n_prev + (slope_prev - d0 + chord) * h + 0.5 * arm * h * h
            best = max(best, max(0.0, n_prev, quad_end) / t_prev)
        psi = qx * vx + qy * vy
        n_prev = psi - psi0 - d0 * t
        slope_prev = sgn * (qx * vy - qy * vx)
        pax, pay = qx, qy
        t_prev = t
    return best


@njit(cache=True)
def features(kind, cnt, row, pose, dx, dy, dmax, out):
    """The support features of a body at ``pose`` in world direction ``(dx, dy)`` (unit) over the
    rotations ``|delta| <= dmax`` of one held period. Writes rows ``(arm_x, arm_y, gap, c_plus, c_minus)``
    into ``out`` and returns their number.

    With ``psi_f(delta) = (R(delta) arm_f) . d``: ``sigma(d; delta) <= max_f [psi_f(0) + psi_f'(0) delta +
    c_+ delta^+ + c_- delta^-]`` for ``|delta| <= dmax``:

    * polygon: every vertex that is the support point for some body direction within ``dmax`` of the
      current one (the support function is the maximum over the vertices, exactly), with the exact
      remainder of its sinusoid (:func:`_vertex_remainder`); more than ``MAX_FEATURES`` of them: the support
      vertex with the bound of :func:`remainder`;
    * strictly convex (or ``dmax = 0``): the support point with the bound of :func:`remainder`.

    ``gap = sigma(d) - arm . d >= 0`` (0 for the support point).
    """
    c = np.cos(pose[2])
    s = np.sin(pose[2])
    bx = c * dx + s * dy  # body-frame direction R^T d
    by = -s * dx + c * dy
    vx, vy, feat, _rho = K._support_body(kind, cnt, row, bx, by)
    sig = vx * bx + vy * by
    if kind == KIND_POLYGON and dmax > 0.0:
        if 2.0 * dmax >= 2.0 * np.pi:
            lo = 0
            m = cnt
        else:
            lx, ly = _rotate(bx, by, -dmax)
            hx, hy = _rotate(bx, by, dmax)
            _a, _b, lo, _r = K._support_body(kind, cnt, row, lx, ly)
            _a, _b, hi, _r = K._support_body(kind, cnt, row, hx, hy)
            m = (hi - lo) % cnt + 1  # vertices are counter-clockwise: the support index turns with d
            if (feat - lo) % cnt >= m:  # the current support vertex must lie in the walk
                m = cnt
                lo = 0
        if m <= MAX_FEATURES:
            for t in range(m):
                k = (lo + t) % cnt
                wx = row[POLY_V + 2 * k]
                wy = row[POLY_V + 2 * k + 1]
                vd = wx * bx + wy * by
                vc = wx * by - wy * bx
                out[t, 0] = c * wx - s * wy
                out[t, 1] = s * wx + c * wy
                out[t, 2] = max(sig - vd, 0.0)
                out[t, 3] = _vertex_remainder(vd, vc, dmax, 1.0)
                out[t, 4] = _vertex_remainder(vd, vc, dmax, -1.0)
            return m
    out[0, 0] = c * vx - s * vy
    out[0, 1] = s * vx + c * vy
    out[0, 2] = 0.0
    out[0, 3] = remainder(kind, cnt, row, bx, by, vx, vy, dmax, 1.0)
    out[0, 4] = remainder(kind, cnt, row, bx, by, vx, vy, dmax, -1.0)
    return 1


@njit(cache=True)
def _target(sd, margin, gamma):
    """End-of-period target on the signed distance: the signed squared distance decays towards the
    margin by the factor ``1 - gamma`` (``hs' = (1 - gamma) hs + gamma margin``, ``hs = s |s|``)."""
    hs = sd * abs(sd)
    ht = (1.0 - gamma) * hs + gamma * margin
    if ht >= 0.0:
        return np.sqrt(ht)
    return -np.sqrt(-ht)


@njit(cache=True)
def sampled_step(cand, poses, radii, radius, kinds, counts, rows, warm_tab, margin, gamma, dt, turn, arc,
                 F, G, offsets, mdims, n):
    """Broad phase, distances and the sampled-data rows of one step (see :mod:`shields.sampled`).

    ``turn`` (N,) is the largest turn rate of every body (0 for obstacles), ``arc`` (N,) its arc bound.
    Returns ``pairs, out, h_min, colliding, indptr, indices, data, lo, drift, base, owner, sdist``:
    rows ``C u >= lo`` in compressed-row form over the stacked inputs; per row its drift term, its value
    at the sample ``base`` (``g0``) and its pair index ``owner``; per pair the signed distance.
    """
    pairs = pairs_within(cand, poses, radii, radius)
    P = pairs.shape[0]
    out = np.empty((P, K.NOUT))
    la = np.empty((P, MAX_R))
    lb = np.empty((P, MAX_R))
    cna = np.empty((P, MAX_R))
    cnb = np.empty((P, MAX_R))
    warm = np.empty((P, 2))
    for q in range(P):
        warm[q, 0] = warm_tab[pairs[q, 0], pairs[q, 1], 0]
        warm[q, 1] = warm_tab[pairs[q, 0], pairs[q, 1], 1]
    K.batch_distance(kinds, counts, rows, poses, pairs, warm, 0.0, out, la, lb, cna, cnb)
    h_min = np.full(n, np.inf)
    colliding = False
    sdist = np.empty(P)
    fa = np.empty((P, MAX_FEATURES, FEAT_W))
    fb = np.empty((P, MAX_FEATURES, FEAT_W))
    na = np.empty(P, np.int64)
    nb = np.empty(P, np.int64)
    R = 0
    nnz = 0
    for q in range(P):
        i = pairs[q, 0]
        j = pairs[q, 1]
        o = out[q]
        h = o[K.O_H]
        h_min[i] = min(h_min[i], h)
        if j < n:
            h_min[j] = min(h_min[j], h)
        if o[K.O_INT] > 0.5:
            colliding = True
            sdist[q] = -o[K.O_PEN]
        else:
            sdist[q] = o[K.O_DIST]
        warm_tab[i, j, 0] = o[K.O_U]
        warm_tab[i, j, 1] = o[K.O_U + 1]
        ux = o[K.O_U]
        uy = o[K.O_U + 1]
        na[q] = features(kinds[i], counts[i], rows[i], poses[i], ux, uy, turn[i] * dt, fa[q])
        nb[q] = features(kinds[j], counts[j], rows[j], poses[j], -ux, -uy, turn[j] * dt, fb[q])
        sa = 2 if turn[i] > 0.0 or arc[i] > 0.0 else 1
        sb = 2 if (j < n) and (turn[j] > 0.0 or arc[j] > 0.0) else 1
        nr = na[q] * nb[q] * sa * sb
        R += nr
        nnz += nr * (mdims[i] + (mdims[j] if j < n else 0))
    indptr = np.zeros(R + 1, np.int64)
    indices = np.empty(nnz, np.int64)
    data = np.empty(nnz)
    drift = np.empty(R)
    lo = np.empty(R)
    base = np.empty(R)
    owner = np.empty(R, np.int64)
    ga = np.empty(3)
    gb = np.zeros(3)
    r = 0
    p = 0
    for q in range(P):
        i = pairs[q, 0]
        j = pairs[q, 1]
        ux = out[q, K.O_U]
        uy = out[q, K.O_U + 1]
        T = _target(sdist[q], margin, gamma)
        sa = 2 if turn[i] > 0.0 or arc[i] > 0.0 else 1
        sb = 2 if (j < n) and (turn[j] > 0.0 or arc[j] > 0.0) else 1
        for f in range(na[q]):
            ax = fa[q, f, 0]
            ay = fa[q, f, 1]
            # theta_dot_i > 0 and < 0: remainder terms plus the arc term (module shields.sampled)
            cap = dt * fa[q, f, 3] + 0.5 * dt * dt * arc[i]
            cam = dt * fa[q, f, 4] + 0.5 * dt * dt * arc[i]
            cross_a = ax * uy - ay * ux
            for hh in range(nb[q]):
                bx = fb[q, hh, 0]
                by = fb[q, hh, 1]
                cbp = dt * fb[q, hh, 3] + 0.5 * dt * dt * arc[j]
                cbm = dt * fb[q, hh, 4] + 0.5 * dt * dt * arc[j]
                cross_b = bx * uy - by * ux
                g0 = ux * (poses[j, 0] + bx - poses[i, 0] - ax) + uy * (poses[j, 1] + by - poses[i, 1] - ay)
                # -c+ w^+ - c- w^- = min(-c+ w, c- w): one row per branch of each turning body
                for s1 in range(sa):
                    for s2 in range(sb):
                        ga[0] = -dt * ux
                        ga[1] = -dt * uy
                        ga[2] = -dt * cross_a + (-cap if s1 == 0 else cam)
                        gb[0] = dt * ux
                        gb[1] = dt * uy
                        gb[2] = dt * cross_b + (-cbp if s2 == 0 else cbm)
                        d, p = _row(indices, data, p, ga, gb, i, j, F, G, offsets, mdims, n)
                        drift[r] = d
                        base[r] = g0
                        lo[r] = T - g0 - d
                        owner[r] = q
                        r += 1
                        indptr[r] = p
    return pairs, out, h_min, colliding, indptr, indices, data, lo, drift, base, owner, sdist
