"""A compiled dense QP solver for the many small groups of a large world's shield QP.

    minimize 1/2 x' diag(Hd) x + c' x   subject to   lo <= C x <= hi,   vlo <= x <= vhi

(``Hd > 0``; infinite bounds allowed) by the dual active-set method of Goldfarb and Idnani (Math.
Programming 27, 1983). With ``y = sqrt(Hd) x`` the problem is the projection of ``-c / sqrt(Hd)`` onto a
polyhedron, so the method starts from the unconstrained minimum with ``J = I`` and keeps ``J`` orthogonal
and ``R`` upper triangular (``N = J [R; 0]`` for the normals ``N`` of the active constraints) by Givens
rotations as constraints enter and leave. Every iterate is dual feasible; the primal infeasibility of the
most violated constraint drops at each full step, so the method ends after finitely many steps at the exact
optimum (to roundoff) with the multipliers of the active constraints, or detects infeasibility.

Why not daqp for these: a world of hundreds of agents splits into hundreds of small independent groups per
working-set round (:class:`shields.qp.DaqpBackend`); daqp solves each in microseconds, but each call from
Python costs ~50 us, which at 1024 agents was most of the shield's step. :func:`solve_groups` solves all
groups of a round in one compiled call. ``tests/test_dense_qp.py`` checks it against daqp (solutions and
multipliers) and OSQP on random and recorded shield problems.
"""

from __future__ import annotations

import numpy as np

from convex_nav._jit import entry, njit, use_compiled

OK = 0
INFEASIBLE = 1
MAX_ITER = 2

_ZERO = 1e-14  # a step direction shorter than this (relative) is zero: the new normal depends on the active ones


@njit(cache=True)
def _givens(a, b):  # type: ignore[no-untyped-def]
    """(c, s, r) with [c s; -s c] [a; b] = [r; 0]."""
    if b == 0.0:
        return 1.0, 0.0, a
    r = np.hypot(a, b)
    return a / r, b / r, r


@njit(cache=True)
def _drop(J, R, active, u, q, l, nv):  # type: ignore[no-untyped-def]
    """Remove active constraint l (of q): shift columns left, restore R's triangle with rotations of J."""
    for k in range(l, q - 1):
        active[k] = active[k + 1]
        u[k] = u[k + 1]
        for i in range(q):
            R[i, k] = R[i, k + 1]
    for i in range(q):
        R[i, q - 1] = 0.0
    for k in range(l, q - 1):  # R[k + 1, k] is the subdiagonal entry to remove
        c, s, r = _givens(R[k, k], R[k + 1, k])
        R[k, k] = r
        R[k + 1, k] = 0.0
        for j in range(k + 1, q - 1):
            a, b = R[k, j], R[k + 1, j]
            R[k, j] = c * a + s * b
            R[k + 1, j] = -s * a + c * b
        for i in range(nv):
            a, b = J[i, k], J[i, k + 1]
            J[i, k] = c * a + s * b
            J[i, k + 1] = -s * a + c * b
    return q - 1


@entry
def dense_qp(Hd, c, C, lo, hi, vlo, vhi, x, lam, tol, max_iter):  # type: ignore[no-untyped-def]
    """Solve the QP of the module docstring; writes ``x`` (nv,) and ``lam`` (nv + rows,) in daqp's sign
    convention (bounds first, then rows; negative where a lower bound is active, positive for an upper bound).
    A constraint counts as violated beyond ``tol (1 + |bound|)``. Returns OK, INFEASIBLE or MAX_ITER."""
    nv = Hd.shape[0]
    nr = C.shape[0]
    sq = np.sqrt(Hd)
    # one-sided constraints a.y >= b: variable bounds (indices 0 .. 2 nv), then rows (2 nv ..)
    m = 2 * (nv + nr)
    A = np.zeros((m, nv))
    b = np.full(m, -np.inf)
    for k in range(nv):
        A[2 * k, k] = 1.0
        A[2 * k + 1, k] = -1.0
        if np.isfinite(vlo[k]):
            b[2 * k] = sq[k] * vlo[k]
        if np.isfinite(vhi[k]):
            b[2 * k + 1] = -sq[k] * vhi[k]
    for r in range(nr):
        o = 2 * (nv + r)
        for k in range(nv):
            A[o, k] = C[r, k] / sq[k]
            A[o + 1, k] = -C[r, k] / sq[k]
        if np.isfinite(lo[r]):
            b[o] = lo[r]
        if np.isfinite(hi[r]):
            b[o + 1] = -hi[r]
    scale = np.empty(m)
    for i in range(m):
        s = 0.0
        for k in range(nv):
            s += A[i, k] * A[i, k]
        scale[i] = np.sqrt(s)
        if s == 0.0 and b[i] > tol * (1.0 + abs(b[i])):  # 0 >= b: a row without variables, violated
            return INFEASIBLE
    y = np.empty(nv)
    for k in range(nv):
        y[k] = -c[k] / sq[k]
    J = np.eye(nv)
    R = np.zeros((nv, nv))
    active = np.empty(nv, np.int64)
    u = np.zeros(nv + 1)
    is_active = np.zeros(m, np.bool_)
    q = 0
    d = np.empty(nv)
    z = np.empty(nv)
    rr = np.empty(nv)
    converged = False
    it = 0
    while it < max_iter:
        it += 1
        # the most violated constraint (relative to its normal's length)
        p = -1
        worst = 0.0
        for i in range(m):
            if is_active[i] or not np.isfinite(b[i]) or scale[i] == 0.0:
                continue
            s = -b[i]
            for k in range(nv):
                s += A[i, k] * y[k]
            if s < -tol * (1.0 + abs(b[i])) and s / scale[i] < worst:
                worst = s / scale[i]
                p = i
        if p < 0:
            converged = True
            break
        u_p = 0.0
        while True:
            for j in range(nv):  # d = J' a_p
                s = 0.0
                for k in range(nv):
                    s += J[k, j] * A[p, k]
                d[j] = s
            for k in range(nv):  # z = J2 d2: the step in the null space of the active normals
                s = 0.0
                for j in range(q, nv):
                    s += J[k, j] * d[j]
                z[k] = s
            for i in range(q - 1, -1, -1):  # r = R^-1 d1
                s = d[i]
                for j in range(i + 1, q):
                    s -= R[i, j] * rr[j]
                rr[i] = s / R[i, i]
            t1 = np.inf
            l = -1
            for i in range(q):
                if rr[i] > 0.0 and u[i] / rr[i] < t1:
                    t1 = u[i] / rr[i]
                    l = i
            zz = 0.0
            for k in range(nv):
                zz += z[k] * A[p, k]
            s_p = -b[p]
            for k in range(nv):
                s_p += A[p, k] * y[k]
            full = zz > _ZERO * scale[p] * scale[p]
            t2 = -s_p / zz if full else np.inf
            t = min(t1, t2)
            if not np.isfinite(t):
                return INFEASIBLE
            for i in range(q):
                u[i] -= t * rr[i]
            u_p += t
            if full:
                for k in range(nv):
                    y[k] += t * z[k]
            if full and t2 <= t1:  # add p
                for j in range(nv - 1, q, -1):  # rotate d[q+1:] into d[q], J with it
                    cg, sg, rg = _givens(d[j - 1], d[j])
                    d[j - 1] = rg
                    d[j] = 0.0
                    for k in range(nv):
                        a1, a2 = J[k, j - 1], J[k, j]
                        J[k, j - 1] = cg * a1 + sg * a2
                        J[k, j] = -sg * a1 + cg * a2
                for i in range(q + 1):
                    R[i, q] = d[i]
                active[q] = p
                u[q] = u_p
                is_active[p] = True
                q += 1
                break
            # partial step: constraint l leaves, p stays the target
            is_active[active[l]] = False
            q = _drop(J, R, active, u, q, l, nv)
    if not converged:
        return MAX_ITER
    for k in range(nv):
        x[k] = y[k] / sq[k]
    for i in range(nv + nr):
        lam[i] = 0.0
    for i in range(q):
        a = active[i]
        slot = a // 2  # variable k (its constraint is sqrt(Hd_k) x_k >= ...: scaled back), or nv + row
        w = sq[slot] if slot < nv else 1.0
        lam[slot] += -u[i] * w if a % 2 == 0 else u[i] * w
    return OK


@entry
def solve_groups(Hd, c, lo, hi, vlo, vhi, var_ptr, vars_, row_ptr, grows, blk_ptr, blk, tol, max_iter, v):  # type: ignore[no-untyped-def]
    """Every group g of :func:`shields._sparse.split_components` solved on its own (variables
    ``vars_[var_ptr[g]:var_ptr[g + 1]]``, rows ``grows[...]``, its dense block ``blk[blk_ptr[g]:...]``), the
    solutions written into ``v``. Returns the index of the first group that failed, or -1."""
    for g in range(var_ptr.shape[0] - 1):
        vi = vars_[var_ptr[g]: var_ptr[g + 1]]
        ri = grows[row_ptr[g]: row_ptr[g + 1]]
        nvg = vi.shape[0]
        Cg = blk[blk_ptr[g]: blk_ptr[g + 1]].reshape((ri.shape[0], nvg))
        x = np.empty(nvg)
        lam = np.empty(nvg + ri.shape[0])
        st = dense_qp(Hd[vi], c[vi], Cg, lo[ri], hi[ri], vlo[vi], vhi[vi], x, lam, tol, max_iter)
        if st != OK:
            return g
        for k in range(nvg):
            v[vi[k]] = x[k]
    return -1


use_compiled(globals())
