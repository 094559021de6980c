"""Compiled rows of the sampled-data formulation (see :mod:`shields.sampled` for the derivation).

One call per step: broad phase, every distance, and for every pair the rows ``C u >= lo`` that bound the
pair's separation along the direction fixed at the sample, at the end of the held period.
"""

from __future__ import annotations

import numpy as np
from numba import njit

from convex_nav import _kernels as K
from convex_nav._layout import KIND_POLYGON, KIND_SUPERELLIPSE, MAX_R, POLY_V, RADIUS, SE_A, SE_B, SE_P
from convex_nav.vector_env import world_bodies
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
def _support_point(kind, cnt, row, bx, by):
    """Body-frame support point (the support map of :mod:`convex_nav._kernels` without the curvature)."""
    if kind == KIND_SUPERELLIPSE:
        a = row[SE_A]
        b = row[SE_B]
        p = row[SE_P]
        ux = a * bx
        uy = b * by
        if p == 2.0:
            nq = np.sqrt(ux * ux + uy * uy)
            return a * ux / nq, b * uy / nq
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
        return (-vx if ux < 0 else vx), (-vy if uy < 0 else vy)
    vx, vy, _f, _r = K._support_body(kind, cnt, row, bx, by)
    return vx, vy


_T_COS = 2.331122370414209  # argmax of (1 - cos t) / t over t > 0 (t sin t = 1 - cos t)
_T_SIN = 4.493409457908599  # argmax of (t - sin t) / t over t > 0 (tan t = t)


@njit(cache=True)
def _vertex_remainder(vd, vc, dmax, sgn):
    """An upper bound of ``sup_{0 < t <= dmax} [psi(t) - psi(0) - psi'(0) t] / t`` for one vertex, with
    ``psi(t) = vd cos(t) + sgn vc sin(t)`` (``vd = v.d``, ``vc = cross(v, d)``): the sum of the suprema of
    the two terms ``-vd (1 - cos t) / t`` and ``-sgn vc (t - sin t) / t``, each exact: a term with a positive
    coefficient peaks at ``min(dmax, t*)`` (``(1 - cos t)/t`` rises to its global maximum at t* = 2.33,
    ``(t - sin t)/t`` to its at t* = 4.49), one with a negative coefficient has supremum 0 (t -> 0)."""
    r = 0.0
    if vd < 0.0:
        t = min(dmax, _T_COS)
        r += -vd * (1.0 - np.cos(t)) / t
    if sgn * vc < 0.0:
        t = min(dmax, _T_SIN)
        r += -sgn * vc * (t - np.sin(t)) / t
    return r


@njit(cache=True)
def _ratio_max(n0, beta, gam, t0, h):
    """``max_{0 <= tau <= h} (n0 + beta tau + gam tau^2) / (t0 + tau)`` for ``t0 > 0``, ``gam >= 0``: at an
    end or at the root of the derivative, ``gam tau^2 + 2 gam t0 tau + beta t0 - n0 = 0``."""
    best = max(n0 / t0, (n0 + beta * h + gam * h * h) / (t0 + h))
    if gam > 0.0:
        disc = gam * gam * t0 * t0 - gam * (beta * t0 - n0)
        if disc >= 0.0:
            tau = (-gam * t0 + np.sqrt(disc)) / gam
            if 0.0 < tau < h:
                best = max(best, (n0 + beta * tau + gam * tau * tau) / (t0 + tau))
    return best


@njit(cache=True)
def remainder(kind, cnt, row, bx, by, ax, ay, dmax, sgn):
    """A rigorous upper bound of ``sup_{0 < t <= dmax} N(t) / t`` with ``N(t) = psi(t) - psi(0) - psi'(0) t``,
    ``psi(t)`` the body's support function in the body direction ``(bx, by)`` turned by ``-sgn t`` (the
    body turning by ``+sgn t``), ``(ax, ay)`` its support point there (body frame).

    On each of ``SUBDIVIDE`` sub-intervals ``[t0, t1]`` (support point a0 at t0, a1 at t1, chord
    ``D = |a1 - a0|``, which bounds ``|a(t) - a0|`` while the sub-interval turns by less than pi/2):
    ``psi(t) <= a0.v(t) + D (t - t0)`` and ``a0.v(t) <= psi(t0) + psi'(t0)(t - t0) + |a0| (t - t0)^2 / 2``
    (module :mod:`shields.sampled`), so ``N(t) <= N(t0) + (psi'(t0) - psi'(0) + D)(t - t0) + |a0| (t - t0)^2/2``,
    whose ratio to t is maximised exactly (:func:`_ratio_max`); on the first sub-interval
    ``N(t) / t <= D + |a0| t / 2`` directly.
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
    ch = np.cos(h)
    sh = -sgn * np.sin(h)  # one sub-interval's turn of the direction, by -sgn h
    vx, vy = bx, by
    for k in range(1, SUBDIVIDE + 1):
        t = k * h
        vx, vy = ch * vx - sh * vy, sh * vx + ch * vy
        qx, qy = _support_point(kind, cnt, row, vx, vy)
        if big:
            chord = rad + np.sqrt(pax * pax + pay * pay)
        else:
            chord = np.sqrt((qx - pax) ** 2 + (qy - pay) ** 2)
        arm = np.sqrt(pax * pax + pay * pay)
        if k == 1:
            best = max(best, chord + 0.5 * arm * h)
        else:
            best = max(best, _ratio_max(n_prev, slope_prev - d0 + chord, 0.5 * arm, t_prev, h))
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
def period_bounds(indptr, indices, data, v, drift, base, owner, free):
    """Per pair the certified lower bound of the signed distance over the period at the inputs ``v``:
    the least row value at the end of the period and at its start (``base``), or ``free`` for pairs
    without rows."""
    bound = free.copy()
    for r in range(owner.shape[0]):
        s = drift[r] + base[r]
        for k in range(indptr[r], indptr[r + 1]):
            s += data[k] * v[indices[k]]
        q = owner[r]
        bound[q] = min(bound[q], s, base[r])
    return bound


@njit(cache=True)
def sampled_step(cand, poses, radii, radius, kinds, counts, rows, warm_tab, margin, gamma, dt, turn, arc,
                 vmax, F, G, offsets, mdims, n):
    """Broad phase, distances and the sampled-data rows of one step (see :mod:`shields.sampled`).

    ``turn`` (N,) is the largest turn rate of every body (0 for obstacles), ``arc`` (N,) its arc bound,
    ``vmax`` (N,) the largest speed of any of its points. A pair that cannot reach its target within the
    period whatever the inputs (``s_k - dt (vmax_i + vmax_j) >= T``) gets no rows; ``free`` is then that
    certified bound (+inf for pairs with rows).
    Returns ``pairs, out, h_min, colliding, indptr, indices, data, lo, drift, base, owner, sdist, free``:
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
    free = np.full(P, np.inf)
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
        reach = sdist[q] - dt * (vmax[i] + vmax[j])  # every point moves at most vmax
        if reach >= _target(sdist[q], margin, gamma):
            free[q] = reach
            na[q] = 0
            nb[q] = 0
            continue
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
    return pairs, out, h_min, colliding, indptr, indices, data, lo, drift, base, owner, sdist, free


@njit(cache=True)
def sampled_step_batch(packed, X, warm, warm_ptr, radius, margin, gamma, dt, per_body, F, G, offsets, mdims, n):
    """:func:`sampled_step` for every world of a :class:`shields.batch.FilterBatch` in one call.

    ``packed = (cand, cand_ptr, poses, body_ptr, radii, kinds, counts, rows)`` holds the worlds' candidate
    pairs and bodies end to end (world w's bodies are ``body_ptr[w]:body_ptr[w + 1]``, agents first; its
    agent poses are overwritten by ``X[w]``), ``warm`` their warm-start tables flattened (``warm_ptr``), and
    ``per_body = (turn, arc, vmax)`` the per-body bounds. World w's results are the slices ``pair_ptr[w]``
    (pairs, h, sdist, free), ``row_ptr[w]`` (lo, drift, base, owner; its ``indptr`` starts at
    ``row_ptr[w] + w``, local to the world) and ``nnz_ptr[w]`` (indices, data) of the returned arrays.
    """
    cand, cand_ptr, poses, body_ptr, radii, kinds, counts, rows = packed
    turn, arc, vmax = per_body
    B = X.shape[0]
    res = []
    for w in range(B):
        b0 = body_ptr[w]
        b1 = body_ptr[w + 1]
        N = b1 - b0
        P = world_bodies(poses, body_ptr, X, w)
        table = warm[warm_ptr[w]: warm_ptr[w + 1]].reshape((N, N, 2))
        res.append(sampled_step(cand[cand_ptr[w]: cand_ptr[w + 1]], P, radii[b0:b1], radius, kinds[b0:b1],
                                counts[b0:b1], rows[b0:b1], table, margin, gamma, dt, turn[b0:b1], arc[b0:b1],
                                vmax[b0:b1], F[w], G[w], offsets, mdims, n))
    pair_ptr = np.zeros(B + 1, np.int64)
    row_ptr = np.zeros(B + 1, np.int64)
    nnz_ptr = np.zeros(B + 1, np.int64)
    for w in range(B):
        r = res[w]
        pair_ptr[w + 1] = pair_ptr[w] + r[0].shape[0]
        row_ptr[w + 1] = row_ptr[w] + r[7].shape[0]
        nnz_ptr[w + 1] = nnz_ptr[w] + r[5].shape[0]
    Pn = pair_ptr[B]
    Rn = row_ptr[B]
    Zn = nnz_ptr[B]
    pairs = np.empty((Pn, 2), np.int64)
    h = np.empty(Pn)
    sdist = np.empty(Pn)
    free = np.empty(Pn)
    h_min = np.empty((B, n))
    colliding = np.zeros(B, np.bool_)
    indptr = np.empty(Rn + B, np.int64)
    indices = np.empty(Zn, np.int64)
    data = np.empty(Zn)
    lo = np.empty(Rn)
    drift = np.empty(Rn)
    base = np.empty(Rn)
    owner = np.empty(Rn, np.int64)
    for w in range(B):
        (wp, out, wh, wc, wi, wind, wdat, wlo, wdr, wba, wow, wsd, wfr) = res[w]
        p0 = pair_ptr[w]
        for q in range(wp.shape[0]):
            pairs[p0 + q, 0] = wp[q, 0]
            pairs[p0 + q, 1] = wp[q, 1]
            h[p0 + q] = out[q, K.O_H]
            sdist[p0 + q] = wsd[q]
            free[p0 + q] = wfr[q]
        h_min[w] = wh
        colliding[w] = wc
        r0 = row_ptr[w]
        for r in range(wlo.shape[0]):
            lo[r0 + r] = wlo[r]
            drift[r0 + r] = wdr[r]
            base[r0 + r] = wba[r]
            owner[r0 + r] = wow[r]
        for r in range(wi.shape[0]):
            indptr[r0 + w + r] = wi[r]
        z0 = nnz_ptr[w]
        for k in range(wind.shape[0]):
            indices[z0 + k] = wind[k]
            data[z0 + k] = wdat[k]
    return (pair_ptr, pairs, h, sdist, free, h_min, colliding, row_ptr, nnz_ptr, indptr, indices, data, lo, drift,
            base, owner)
