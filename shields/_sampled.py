"""Compiled rows of the sampled-data formulation (see :mod:`shields.sampled` for the derivation).

One call per step: broad phase, every distance, and for every pair the rows ``C u >= lo`` that bound the
pair's separation along the direction fixed at the sample, at the end of the held period.
"""

from __future__ import annotations

import numpy as np
from convex_nav._jit import entry, njit, use_compiled

from convex_nav import _kernels as K
from convex_nav._layout import KIND_POLYGON, POLY_N, POLY_V, RADIUS
from convex_nav.broad_phase import pair_index, pairs_within
from shields._warm import lookup_into
from shields._assembly import _row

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

    On each of ``SUBDIVIDE`` sub-intervals ``[t0, t1]`` (support point a0 at t0, a1 at t1) two bounds of the
    support function, the smaller kept:

    * chord: ``D = |a1 - a0|`` bounds ``|a(t) - a0|`` while the sub-interval turns by less than pi/2, so
      ``psi(t) <= a0.v(t) + D (t - t0)`` (module :mod:`shields.sampled`);
    * wedge: the set lies in the two half-planes ``a.v(t0) <= psi(t0)``, ``a.v(t1) <= psi(t1)``, whose
      support in a direction between them is attained at their apex z: ``psi(t) <= z.v(t)`` (tight where
      the boundary between a0 and a1 is nearly straight, as at the flat tips of superellipses);

    each ``q.v(t) <= q.v(t0) + q.v'(t0)(t - t0) + |q| (t - t0)^2 / 2``, so N is below a convex quadratic whose
    ratio to t is maximised exactly (:func:`_ratio_max`); on the first sub-interval (t0 = 0) that ratio is
    at most its linear coefficient plus ``|q| t1 / 2``.
    """
    if dmax <= 0.0:
        return 0.0
    h = dmax / SUBDIVIDE
    big = h >= 0.5 * np.pi
    rad = row[RADIUS]
    psi0 = ax * bx + ay * by
    # psi'(t) = q.v'(t) with v'(t) = -sgn J v(t): sgn (q_x v_y - q_y v_x) at the direction of t
    d0 = sgn * (ax * by - ay * bx)
    best = 0.0
    pax, pay = ax, ay
    n_prev = 0.0
    t_prev = 0.0
    slope_prev = d0
    ch = np.cos(h)
    sh = -sgn * np.sin(h)  # one sub-interval's turn of the direction, by -sgn h
    pvx, pvy = bx, by
    psi_prev = psi0
    for k in range(1, SUBDIVIDE + 1):
        t = k * h
        vx, vy = ch * pvx - sh * pvy, sh * pvx + ch * pvy
        qx, qy, _f, _r = K.support_body(kind, cnt, row, vx, vy)
        psi = qx * vx + qy * vy
        arm = np.sqrt(pax * pax + pay * pay)
        chord = rad + arm if big else np.sqrt((qx - pax) ** 2 + (qy - pay) ** 2)
        # the chord bound's quadratic: value n_prev, slope slope_prev - d0 + chord, curvature |a0| / 2
        lin_c = slope_prev - d0 + chord
        quad_c = 0.5 * arm
        # the wedge's apex: pv.z = psi_prev, v.z = psi (the two directions turn by h < pi)
        det = pvx * vy - pvy * vx
        zx = (psi_prev * vy - psi * pvy) / det
        zy = (pvx * psi - vx * psi_prev) / det
        lin_w = sgn * (zx * pvy - zy * pvx) - d0
        quad_w = 0.5 * np.sqrt(zx * zx + zy * zy)
        if k == 1:
            c1 = max(lin_c, 0.0) + quad_c * h
            if not big:
                c1 = min(c1, max(lin_w, 0.0) + quad_w * h)
            best = max(best, c1)
        else:
            ck = _ratio_max(n_prev, lin_c, quad_c, t_prev, h)
            if not big:
                ck = min(ck, _ratio_max(n_prev, lin_w, quad_w, t_prev, h))
            best = max(best, ck)
        n_prev = psi - psi0 - d0 * t
        slope_prev = sgn * (qx * vy - qy * vx)
        pax, pay = qx, qy
        pvx, pvy = vx, vy
        psi_prev = psi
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
    vx, vy, feat, _rho = K.support_body(kind, cnt, row, bx, by)
    sig = vx * bx + vy * by
    if kind == KIND_POLYGON and dmax > 0.0:
        if 2.0 * dmax >= 2.0 * np.pi:
            lo = 0
            m = cnt
        else:
            lx, ly = _rotate(bx, by, -dmax)
            hx, hy = _rotate(bx, by, dmax)
            _a, _b, lo, _r = K.support_body(kind, cnt, row, lx, ly)
            _a, _b, hi, _r = K.support_body(kind, cnt, row, hx, hy)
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
def separation(ka, ca, ra, pa, kb, cb, rb, pb, ux, uy):
    """``g(u) = u.(p_B - p_A) - sigma_A0(u) - sigma_B0(-u)``: the separation of the two bodies along the
    world direction ``u`` (unit), a lower bound of their signed distance with equality at the optimal
    direction (:mod:`shields.sampled`, step 1)."""
    c = np.cos(pa[2])
    s = np.sin(pa[2])
    vx, vy, _f, _r = K.support_body(ka, ca, ra, c * ux + s * uy, -s * ux + c * uy)
    sig_a = (c * vx - s * vy) * ux + (s * vx + c * vy) * uy
    c = np.cos(pb[2])
    s = np.sin(pb[2])
    vx, vy, _f, _r = K.support_body(kb, cb, rb, -(c * ux + s * uy), -(-s * ux + c * uy))
    sig_b = -((c * vx - s * vy) * ux + (s * vx + c * vy) * uy)
    return ux * (pb[0] - pa[0]) + uy * (pb[1] - pa[1]) - sig_a - sig_b


GRID = 64
"""Directions of the global scan of :func:`best_direction`."""


@njit(cache=True)
def best_direction(ka, ca, ra, pa, kb, cb, rb, pb, ux, uy):
    """A direction maximising the separation :func:`separation` (whose maximum over the circle is the signed
    distance), for pairs where the distance core's direction falls short -- near contact it is the normalised
    difference of two witness points about ``s`` apart, which rounding turns into noise. Candidates: ``u``
    itself, ``GRID`` directions around the circle and every edge normal of a polygon (the separating-axis
    theorem: the optimum of a polygon pair is one of them); then a pattern search from the best, halving its
    step down to 1e-16 rad. Returns ``(ux, uy, g)``."""
    best = separation(ka, ca, ra, pa, kb, cb, rb, pb, ux, uy)
    bx, by = ux, uy
    for k in range(GRID):
        t = 2.0 * np.pi * k / GRID
        g = separation(ka, ca, ra, pa, kb, cb, rb, pb, np.cos(t), np.sin(t))
        if g > best:
            best, bx, by = g, np.cos(t), np.sin(t)
    for side in range(2):
        kind, cnt, row, pose, sg = (ka, ca, ra, pa, 1.0) if side == 0 else (kb, cb, rb, pb, -1.0)
        if kind != KIND_POLYGON:
            continue
        c = np.cos(pose[2])
        s = np.sin(pose[2])
        for e in range(cnt):
            nx = row[POLY_N + 2 * e]
            ny = row[POLY_N + 2 * e + 1]
            wx = sg * (c * nx - s * ny)  # A's outward normals and B's inward ones point from A to B
            wy = sg * (s * nx + c * ny)
            g = separation(ka, ca, ra, pa, kb, cb, rb, pb, wx, wy)
            if g > best:
                best, bx, by = g, wx, wy
    h = np.pi / GRID
    t0 = np.arctan2(by, bx)
    while h > 1e-16:
        moved = False
        for sgn in (1.0, -1.0):
            t = t0 + sgn * h
            g = separation(ka, ca, ra, pa, kb, cb, rb, pb, np.cos(t), np.sin(t))
            if g > best:
                best, bx, by, t0 = g, np.cos(t), np.sin(t), t
                moved = True
                break
        if not moved:
            h *= 0.5
    return bx, by, best


DIRECTION_TOL = 1e-12
"""A pair's direction is searched again (:func:`best_direction`) when its separation at the sample falls
short of the signed distance by more than this, relative to the pair's size ``r_i + r_j``."""


FLOOR = 1e-9
"""The decay's floor on the distance, relative to the pair's size ``r_i + r_j``: with ``margin = 0`` a pair
pushed together every period converges to this (about 2 nm for metre-sized robots, a million times the
distance core's roundoff) instead of decaying into roundoff."""


@njit(cache=True)
def _target(sd, margin, gamma):
    """End-of-period target on the signed distance: the signed squared distance decays towards the
    margin by the factor ``1 - gamma`` (``hs' = (1 - gamma) hs + gamma margin``, ``hs = s |s|``)."""
    hs = sd * abs(sd)
    ht = (1.0 - gamma) * hs + gamma * margin
    if ht >= 0.0:
        return np.sqrt(ht)
    return -np.sqrt(-ht)


@entry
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


@entry
def floor_factor(indptr, indices, data, u, u_stop, drift, base, lo, owner, npairs):
    """The largest ``lam`` in [0, 1] (1: nothing to do) such that ``u_stop + lam (u - u_stop)`` gives every row
    at least ``min(T_q, g0_q)`` (its pair's target ``T = lo + drift + base`` or least value at the sample),
    the floor of step 4 of :mod:`shields.sampled`; rows are affine in the input and the stop input meets
    them (its value is ``base >= g0``), so moving towards it raises every short row."""
    g0 = np.full(npairs, np.inf)
    for r in range(owner.shape[0]):
        g0[owner[r]] = min(g0[owner[r]], base[r])
    lam = 1.0
    for r in range(owner.shape[0]):
        val = drift[r] + base[r]
        at_stop = val
        for k in range(indptr[r], indptr[r + 1]):
            val += data[k] * u[indices[k]]
            at_stop += data[k] * u_stop[indices[k]]
        need = min(lo[r] + drift[r] + base[r], g0[owner[r]])
        if val < need:
            gap = at_stop - val
            lam = min(lam, (at_stop - need) / gap if gap > 0.0 else 0.0)
    return min(max(lam, 0.0), 1.0)


@njit(cache=True)
def _prepare(pairs, out, poses, radii, kinds, counts, rows, warm, margin, gamma, dt, turn, arc, vmax, mdims, n,
             h_min, sdist, free, dirs, fa, fb, na, nb):
    """First pass of :func:`sampled_step` over one world's pairs: ``h_min`` (n,) lowered to each agent's
    smallest h, the pairs' signed distances, warm starts for the next step, certified ``free`` bounds,
    directions and support features written into the (P, ...) arrays given. Returns ``(colliding, rows,
    nonzeros)`` of the world's rows."""
    P = pairs.shape[0]
    colliding = False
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
        free[q] = np.inf
        dirs[q, 0] = 0.0
        dirs[q, 1] = 0.0
        warm[q, 0] = o[K.O_U]  # the pair's warm start for the next step (shields._warm)
        warm[q, 1] = o[K.O_U + 1]
        reach = sdist[q] - dt * (vmax[i] + vmax[j])  # every point moves at most vmax
        m_q = max(margin, (FLOOR * (radii[i] + radii[j])) ** 2)
        if reach >= _target(sdist[q], m_q, gamma):
            free[q] = reach
            na[q] = 0
            nb[q] = 0
            continue
        ux = o[K.O_U]
        uy = o[K.O_U + 1]
        g0 = separation(kinds[i], counts[i], rows[i], poses[i], kinds[j], counts[j], rows[j], poses[j], ux, uy)
        if g0 < sdist[q] - DIRECTION_TOL * (radii[i] + radii[j]):
            ux, uy, g0 = best_direction(kinds[i], counts[i], rows[i], poses[i], kinds[j], counts[j], rows[j],
                                        poses[j], ux, uy)
        dirs[q, 0] = ux
        dirs[q, 1] = uy
        na[q] = features(kinds[i], counts[i], rows[i], poses[i], ux, uy, turn[i] * dt, fa[q])
        nb[q] = features(kinds[j], counts[j], rows[j], poses[j], -ux, -uy, turn[j] * dt, fb[q])
        sa = 2 if turn[i] > 0.0 or arc[i] > 0.0 else 1
        sb = 2 if (j < n) and (turn[j] > 0.0 or arc[j] > 0.0) else 1
        nr = na[q] * nb[q] * sa * sb
        R += nr
        nnz += nr * (mdims[i] + (mdims[j] if j < n else 0))
    return colliding, R, nnz


@njit(cache=True)
def _write_rows(pairs, poses, radii, margin, gamma, dt, turn, arc, F, G, offsets, mdims, n, sdist, dirs, fa, fb,
                na, nb, ga, gb, indptr, indices, data, drift, lo, base, owner):
    """Second pass of :func:`sampled_step`: one world's rows into arrays sized by :func:`_prepare`'s counts
    (``indptr`` has one entry more, its first set to 0 here; ``ga`` (3,) and ``gb`` (3,) are scratch)."""
    indptr[0] = 0
    r = 0
    p = np.int64(0)  # (np.int64: a literal 0 would compile _row and _agent_part twice, once for it)
    for q in range(pairs.shape[0]):
        i = pairs[q, 0]
        j = pairs[q, 1]
        ux = dirs[q, 0]
        uy = dirs[q, 1]
        T = _target(sdist[q], max(margin, (FLOOR * (radii[i] + radii[j])) ** 2), gamma)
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
                g0 = ux * ((poses[j, 0] - poses[i, 0]) + (bx - ax)) + uy * ((poses[j, 1] - poses[i, 1]) + (by - ay))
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


@entry
def sampled_step(pairs, out, poses, radii, kinds, counts, rows, warm, margin, gamma, dt, turn, arc, vmax,
                 F, G, offsets, mdims, n):
    """The sampled-data rows of one step after :func:`shields._assembly.pair_distances` (see
    :mod:`shields.sampled`).

    ``turn`` (N,) is the largest turn rate of every body (0 for obstacles), ``arc`` (N,) its arc bound,
    ``vmax`` (N,) the largest speed of any of its points. A pair that cannot reach its target within the
    period whatever the inputs (``s_k - dt (vmax_i + vmax_j) >= T``) gets no rows; ``free`` is then that
    certified bound (+inf for pairs with rows).
    Returns ``h_min, colliding, indptr, indices, data, lo, drift, base, owner, sdist, free``: rows
    ``C u >= lo`` in compressed-row form over the stacked inputs; per row its drift term, its value at the
    sample ``base`` (``g0``) and its pair index ``owner``; per pair the signed distance.
    """
    P = pairs.shape[0]
    h_min = np.full(n, np.inf)
    sdist = np.empty(P)
    fa = np.empty((P, MAX_FEATURES, FEAT_W))
    fb = np.empty((P, MAX_FEATURES, FEAT_W))
    na = np.empty(P, np.int64)
    nb = np.empty(P, np.int64)
    free = np.empty(P)
    dirs = np.empty((P, 2))
    colliding, R, nnz = _prepare(pairs, out, poses, radii, kinds, counts, rows, warm, margin, gamma, dt, turn, arc,
                                 vmax, mdims, n, h_min, sdist, free, dirs, fa, fb, na, nb)
    indptr = np.empty(R + 1, np.int64)
    indices = np.empty(nnz, np.int64)
    data = np.empty(nnz)
    drift = np.empty(R)
    lo = np.empty(R)
    base = np.empty(R)
    owner = np.empty(R, np.int64)
    _write_rows(pairs, poses, radii, margin, gamma, dt, turn, arc, F, G, offsets, mdims, n, sdist, dirs, fa, fb, na,
                nb, np.empty(3), np.zeros(3), indptr, indices, data, drift, lo, base, owner)
    return h_min, colliding, indptr, indices, data, lo, drift, base, owner, sdist, free


@entry
def pairs_batch(poses, body_ptr, radii, X, radius, keys, dirs, warm_ptr):
    """Every world's broad phase for a :class:`shields.batch.FilterBatch`: the bodies' poses end to end with
    world w's agents at ``X[w]`` (its bodies are ``body_ptr[w]:body_ptr[w + 1]``, agents first), the pairs
    within ``radius`` as global body indices (world w's are ``pair_ptr[w]:pair_ptr[w + 1]``) and their warm
    starts from the worlds' lists (``keys``, ``dirs``, world w's ``warm_ptr[w]:warm_ptr[w + 1]``,
    :class:`shields._warm.WarmStarts`). Returns ``poses, pairs, pair_ptr, warm``."""
    B = X.shape[0]
    na = X.shape[1]
    P_all = poses.copy()
    pair_ptr = np.zeros(B + 1, np.int64)
    found = []
    for w in range(B):
        b0 = body_ptr[w]
        b1 = body_ptr[w + 1]
        for a in range(na):
            for c in range(3):
                P_all[b0 + a, c] = X[w, a, c]
        pr = pairs_within(P_all[b0:b1], na, radii[b0:b1], radius)
        found.append(pr)
        pair_ptr[w + 1] = pair_ptr[w] + pr.shape[0]
    pairs = np.empty((pair_ptr[B], 2), np.int64)
    wq = np.empty((pair_ptr[B], 2))
    for w in range(B):
        b0 = body_ptr[w]
        pr = found[w]
        for q in range(pr.shape[0]):
            t = pair_ptr[w] + q
            pairs[t, 0] = pr[q, 0] + b0
            pairs[t, 1] = pr[q, 1] + b0
        lookup_into(keys, dirs, warm_ptr[w], warm_ptr[w + 1], pr, na, body_ptr[w + 1] - b0 - na,
                    wq[pair_ptr[w]: pair_ptr[w + 1]])
    return P_all, pairs, pair_ptr, wq


@entry
def sampled_step_batch(pair_ptr, pairs, out, poses, body_ptr, radii, kinds, counts, rows, warm, margin,
                       gamma, dt, turn, arc, vmax, F, G, offsets, mdims, n):
    """:func:`sampled_step` for every world of a :class:`shields.batch.FilterBatch` in one call, after
    :func:`pairs_batch` and one distance call over all worlds' pairs (``out``). Bodies, pairs (global body
    indices) and per-body bounds are end to end; world w's results are the slices ``pair_ptr[w]`` (h,
    sdist, free), ``row_ptr[w]`` (lo, drift, base, owner; its ``indptr`` starts at ``row_ptr[w] + w``, local
    to the world) and ``nnz_ptr[w]`` (indices, data) of the returned arrays. ``warm`` (P, 2), the pairs' warm
    starts, is updated for the next step as :func:`sampled_step` does; the last array returned has each
    pair's key in its world's warm-start list (:mod:`shields._warm`). Every world runs :func:`sampled_step`'s
    two passes on its slices of arrays allocated once for all worlds."""
    B = F.shape[0]
    Pn = pair_ptr[B]
    keys = np.empty(Pn, np.int64)  # each pair's place in its world's pair list (shields._warm)
    local = np.empty((Pn, 2), np.int64)  # pairs as the world's own body indices
    h = np.empty(Pn)
    sdist = np.empty(Pn)
    free = np.empty(Pn)
    dirs = np.empty((Pn, 2))
    fa = np.empty((Pn, MAX_FEATURES, FEAT_W))
    fb = np.empty((Pn, MAX_FEATURES, FEAT_W))
    na = np.empty(Pn, np.int64)
    nb = np.empty(Pn, np.int64)
    h_min = np.full((B, n), np.inf)  # (worlds without pairs: nothing near)
    colliding = np.zeros(B, np.bool_)
    row_ptr = np.zeros(B + 1, np.int64)
    nnz_ptr = np.zeros(B + 1, np.int64)
    for w in range(B):
        b0 = body_ptr[w]
        b1 = body_ptr[w + 1]
        p0 = pair_ptr[w]
        p1 = pair_ptr[w + 1]
        row_ptr[w + 1] = row_ptr[w]
        nnz_ptr[w + 1] = nnz_ptr[w]
        if p1 == p0:
            continue
        for q in range(p0, p1):
            local[q, 0] = pairs[q, 0] - b0
            local[q, 1] = pairs[q, 1] - b0
            keys[q] = pair_index(local[q, 0], local[q, 1], n, b1 - b0 - n)
            h[q] = out[q, K.O_H]
        c, R, nnz = _prepare(local[p0:p1], out[p0:p1], poses[b0:b1], radii[b0:b1], kinds[b0:b1], counts[b0:b1],
                             rows[b0:b1], warm[p0:p1], margin, gamma, dt, turn[b0:b1], arc[b0:b1], vmax[b0:b1],
                             mdims, n, h_min[w], sdist[p0:p1], free[p0:p1], dirs[p0:p1], fa[p0:p1], fb[p0:p1],
                             na[p0:p1], nb[p0:p1])
        colliding[w] = c
        row_ptr[w + 1] += R
        nnz_ptr[w + 1] += nnz
    indptr = np.empty(row_ptr[B] + B, np.int64)
    indices = np.empty(nnz_ptr[B], np.int64)
    data = np.empty(nnz_ptr[B])
    lo = np.empty(row_ptr[B])
    drift = np.empty(row_ptr[B])
    base = np.empty(row_ptr[B])
    owner = np.empty(row_ptr[B], np.int64)
    ga = np.empty(3)
    gb = np.zeros(3)
    for w in range(B):
        b0 = body_ptr[w]
        b1 = body_ptr[w + 1]
        p0 = pair_ptr[w]
        p1 = pair_ptr[w + 1]
        r0 = row_ptr[w]
        r1 = row_ptr[w + 1]
        z0 = nnz_ptr[w]
        z1 = nnz_ptr[w + 1]
        if p1 == p0:  # no pair: no rows
            indptr[r0 + w] = 0
            continue
        _write_rows(local[p0:p1], poses[b0:b1], radii[b0:b1], margin, gamma, dt, turn[b0:b1], arc[b0:b1], F[w], G[w],
                    offsets, mdims, n, sdist[p0:p1], dirs[p0:p1], fa[p0:p1], fb[p0:p1], na[p0:p1], nb[p0:p1], ga, gb,
                    indptr[r0 + w: r1 + w + 1], indices[z0:z1], data[z0:z1], drift[r0:r1], lo[r0:r1], base[r0:r1],
                    owner[r0:r1])
    return h, sdist, free, h_min, colliding, row_ptr, nnz_ptr, indptr, indices, data, lo, drift, base, owner, keys


use_compiled(globals())
