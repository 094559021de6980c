"""The shield's QP stages for many worlds in one compiled call.

:func:`certify_worlds` runs, for every listed world, the stages of :mod:`shields.ncbf` (steps 4, 5 and 7 of
its module docstring) on that world's rows ``lo <= C u <= hi`` and cost ``1/2 u' diag(Hd) u - (Hd u_nom)' u``:

1. the QP with the inequality rows tightened (:func:`shields._sparse.tighten`) and solved exactly -- the
   box-clipped nominal input when it meets every row (most worlds, most steps), else
   :func:`shields._dense_qp.dense_qp` (the dual active-set method of Goldfarb and Idnani) on the whole QP
   when it has at most ``dense_below`` variables, else by constraint generation over independent groups
   (:class:`shields.qp.DaqpBackend`'s working set, its group solves in the same solver) -- accepted if it
   meets the tightened rows and the box to ``check_tol (1 + |bound|)`` (:func:`shields._sparse.excess`);
2. if that fails, the relaxed QP: a slack for every row the stop input violates, penalised by
   ``recovery_weight``, bounded by the row's room at the stop input;
3. if that fails too, every independent group of variables on its own, the stop input for the agents of a
   group that fails (``held``);

then the sampled formulation's floor (:func:`shields._sampled.floor_factor`: the input moved towards the
stop input until every row of the unsplit QP is at least ``min(T_q, g0_q)``), and with ``split`` the rows
are first split per agent (:func:`shields._sparse.split_rows`). These are the steps, in the same order, of
the filter's Python stages with the same solver (:class:`shields.qp.GoldfarbIdnaniBackend`; they agree to
roundoff: a row's value is summed in another order there), and the single filter
(:meth:`shields.ncbf.NCBFFilter.solve_rows`) runs this very kernel on its one world, so a world certified in a
batch gets bit for bit what its filter alone gives. Only the recovery stage (step 6,
a search over drives that needs the exact distance of each candidate) stays in Python, for the rare
world whose relaxed QP leaves an overlapping pair stalled.

Per world the kernel writes the solution, a status (:data:`SOLVED`, :data:`RELAXED`, :data:`FALLBACK`), the
reason a stage failed (:data:`REASONS`, with a detail: the failed group, the check's excess), the largest
slack, the held agents and the working set's statistics (rounds, groups, largest group) of stage 1.
"""

from __future__ import annotations

import numpy as np

from convex_nav._jit import entry, njit, use_compiled
from shields._dense_qp import INFEASIBLE, OK, dense_qp, solve_groups
from shields._sampled import floor_factor
from shields._sparse import csr_to_dense, dense_to_csr, excess, mark_violated, split_components, split_rows, tighten

SOLVED, RELAXED, FALLBACK = 0, 1, 2

NONE, QP_INFEASIBLE, QP_MAX_ITER, EMPTY_BOX, EMPTY_ROW, NONFINITE, GROUP_FAILED, CHECK_FAILED = range(8)
REASONS = {
    NONE: "",
    QP_INFEASIBLE: "goldfarb_idnani: infeasible",
    QP_MAX_ITER: "goldfarb_idnani: iteration limit reached",
    EMPTY_BOX: "infeasible (an empty or undefined variable bound)",
    EMPTY_ROW: "infeasible (a constraint row with no variable in it)",
    NONFINITE: "non-finite constraint data",
    GROUP_FAILED: "group {detail:.0f} of the working set: infeasible or not converged",
    CHECK_FAILED: "constraint check failed by {detail:.2e}",
}
"""What each reason code means (``detail`` formatted in)."""

# the float parameters (``fp``) and the integer ones (``ip``) of certify_worlds, by position
FP_TIGHTEN, FP_CHECK_TOL, FP_DENSE_TOL, FP_ADD_TOL, FP_GROUP_TOL, FP_RECOVERY_WEIGHT, FP_SHARE = range(7)
IP_MAX_ITER, IP_DENSE_BELOW, IP_STOP_MOVES, IP_SPLIT, IP_FLOOR = range(5)


def reason_text(code: int, detail: float) -> str:
    """The message of a reason code (:data:`REASONS`)."""
    return REASONS[int(code)].format(detail=float(detail))


@njit(cache=True)
def _clip_free(Hd, c, vlo, vhi, x):  # type: ignore[no-untyped-def]
    """The unconstrained minimiser clipped to the box (the working set's start)."""
    for k in range(Hd.shape[0]):
        x[k] = min(max(-c[k] / Hd[k], vlo[k]), vhi[k])


@njit(cache=True)
def _free_is_feasible(Hd, c, indptr, indices, data, lo, hi, vlo, vhi, x):  # type: ignore[no-untyped-def]
    """Whether the box-clipped unconstrained minimiser (written into ``x``) meets every row exactly: it is
    then the QP's optimum (the optimum of a relaxation, and feasible), and no solve is needed."""
    _clip_free(Hd, c, vlo, vhi, x)
    for r in range(lo.shape[0]):
        s = 0.0
        for k in range(indptr[r], indptr[r + 1]):
            s += data[k] * x[indices[k]]
        if not (lo[r] <= s <= hi[r]):  # (NaN: not met)
            return False
    return True


@njit(cache=True)
def _solve_checked(Hd, c, indptr, indices, data, lo, hi, vlo, vhi, at_stop, fp, ip, x, stats):  # type: ignore[no-untyped-def]
    """Stage 1 on one QP: tighten, solve, check, clip into the box; the solution in ``x``. Returns
    (reason, detail); ``stats`` gets the working set's rounds, groups and largest group."""
    nv = Hd.shape[0]
    R = lo.shape[0]
    stats[0] = stats[1] = stats[2] = 0
    if R == 0:
        _clip_free(Hd, c, vlo, vhi, x)
        return NONE, 0.0
    lo_t, hi_t, scale = tighten(lo, hi, at_stop, fp[FP_TIGHTEN])
    for k in range(nv):
        if not vlo[k] <= vhi[k]:  # (also NaN)
            return EMPTY_BOX, 0.0
    if nv <= ip[IP_DENSE_BELOW] and not _free_is_feasible(Hd, c, indptr, indices, data, lo_t, hi_t, vlo, vhi, x):
        C = csr_to_dense(indptr, indices, data, nv)
        lam = np.empty(nv + R)
        st = dense_qp(Hd, c, C, lo_t, hi_t, vlo, vhi, x, lam, fp[FP_DENSE_TOL], ip[IP_MAX_ITER])
        if st == INFEASIBLE:
            return QP_INFEASIBLE, 0.0
        if st != OK:
            return QP_MAX_ITER, 0.0
    else:
        _clip_free(Hd, c, vlo, vhi, x)
        in_set = np.zeros(R, np.bool_)
        while True:
            added = mark_violated(indptr, indices, data, x, lo_t, hi_t, fp[FP_ADD_TOL], in_set)
            if added == -1:
                return EMPTY_ROW, 0.0
            if added < 0:
                return NONFINITE, 0.0
            if added == 0:
                break
            stats[0] += 1
            rows = np.flatnonzero(in_set)
            var_ptr, vars_, row_ptr, grows, blk_ptr, blk = split_components(indptr, indices, data, rows, nv)
            stats[1] = var_ptr.shape[0] - 1
            largest = 0
            for g in range(var_ptr.shape[0] - 1):
                largest = max(largest, var_ptr[g + 1] - var_ptr[g])
            stats[2] = largest
            failed = solve_groups(Hd, c, lo_t, hi_t, vlo, vhi, var_ptr, vars_, row_ptr, grows, blk_ptr, blk,
                                  fp[FP_GROUP_TOL], ip[IP_MAX_ITER], x)
            if failed >= 0:
                return GROUP_FAILED, float(failed)
    worst = excess(indptr, indices, data, x, lo_t, hi_t, scale, vlo, vhi, fp[FP_CHECK_TOL])
    if not worst <= 0.0:  # also NaN
        return CHECK_FAILED, worst
    for k in range(nv):
        x[k] = min(max(x[k], vlo[k]), vhi[k])
    return NONE, 0.0


@entry
def relax_rows(indptr, indices, data, lo, hi, Hd, c, vlo, vhi, at_stop, weight):
    """The relaxed QP (stage 2): a slack ``sigma in [0, room]`` at the end of every row the stop input
    violates (``room`` its violation there), penalised by ``weight sigma^2``. Returns the rows' ``indptr,
    indices, data`` and ``Hd, c, vlo, vhi, at_stop`` over the variables and the slacks (the filter's Python
    stages build theirs with it too)."""
    R = lo.shape[0]
    nv = Hd.shape[0]
    sign = np.zeros(R)
    k = 0
    for r in range(R):
        if at_stop[r] < lo[r]:
            sign[r] = 1.0
            k += 1
        elif at_stop[r] > hi[r]:
            sign[r] = -1.0
            k += 1
    indptr2 = np.empty(R + 1, np.int64)
    indices2 = np.empty(indices.shape[0] + k, np.int64)
    data2 = np.empty(indices.shape[0] + k)
    Hd2 = np.empty(nv + k)
    c2 = np.zeros(nv + k)
    vlo2 = np.zeros(nv + k)
    vhi2 = np.empty(nv + k)
    at2 = at_stop.copy()
    for j in range(nv):
        Hd2[j] = Hd[j]
        c2[j] = c[j]
        vlo2[j] = vlo[j]
        vhi2[j] = vhi[j]
    p = 0
    s = 0
    indptr2[0] = 0
    for r in range(R):
        for q in range(indptr[r], indptr[r + 1]):
            indices2[p] = indices[q]
            data2[p] = data[q]
            p += 1
        if sign[r] != 0.0:
            indices2[p] = nv + s
            data2[p] = sign[r]
            p += 1
            room = lo[r] - at_stop[r] if sign[r] > 0.0 else at_stop[r] - hi[r]
            Hd2[nv + s] = 2.0 * weight
            vhi2[nv + s] = room * (1.0 + 1e-12)  # (roundoff: the stop input stays inside)
            at2[r] += sign[r] * room  # the stop input with full slack meets the relaxed row
            s += 1
        indptr2[r + 1] = p
    return indptr2, indices2, data2, Hd2, c2, vlo2, vhi2, at2


@njit(cache=True)
def _by_groups(indptr, indices, data, lo, hi, Hd, c, vlo, vhi, at_stop, v_stop, n_var, fp, ip, x, held_var):  # type: ignore[no-untyped-def]
    """Stage 3: every independent group solved on its own; a group that fails gets the stop input (its
    slack variables at their largest value) and its variables are marked in ``held_var``."""
    _clip_free(Hd, c, vlo, vhi, x)
    R = lo.shape[0]
    cnt = 0
    for r in range(R):
        if indptr[r + 1] > indptr[r]:
            cnt += 1
    rows = np.empty(cnt, np.int64)
    cnt = 0
    for r in range(R):
        if indptr[r + 1] > indptr[r]:
            rows[cnt] = r
            cnt += 1
    var_ptr, vars_, row_ptr, grows, blk_ptr, blk = split_components(indptr, indices, data, rows, Hd.shape[0])
    stats = np.zeros(3, np.int64)
    for g in range(var_ptr.shape[0] - 1):
        vi = vars_[var_ptr[g]: var_ptr[g + 1]]
        ri = grows[row_ptr[g]: row_ptr[g + 1]]
        gi, gx, gd = dense_to_csr(blk[blk_ptr[g]: blk_ptr[g + 1]].reshape((ri.shape[0], vi.shape[0])))
        xg = np.empty(vi.shape[0])
        why, _ = _solve_checked(Hd[vi], c[vi], gi, gx, gd, lo[ri], hi[ri], vlo[vi], vhi[vi], at_stop[ri], fp, ip,
                                xg, stats)
        for t in range(vi.shape[0]):
            a = vi[t]
            if why != NONE:
                x[a] = v_stop[a] if a < n_var else vhi[a]
                held_var[a] = True
            else:
                x[a] = xg[t]


@njit(cache=True)
def _world(indptr, indices, data, lo, hi, drift, base, owner, npairs, Hd, u_nom, u_low, u_high, u_stop,
           agent_of_var, fp, ip, u_out, held):  # type: ignore[no-untyped-def]
    """The stages of the module docstring on one world. Returns (status, reason, detail, slack,
    rounds, groups, largest)."""
    nv = Hd.shape[0]
    R0 = lo.shape[0]
    rp, ri, rd, rlo, rhi = indptr, indices, data, lo, hi
    if ip[IP_SPLIT]:
        rp, ri, rd, rlo, rhi = split_rows(indptr, indices, data, lo, hi, u_stop, agent_of_var, fp[FP_SHARE])
    R = rlo.shape[0]
    c = np.empty(nv)
    for k in range(nv):
        c[k] = -Hd[k] * u_nom[k]
    at_stop = np.zeros(R)
    if ip[IP_STOP_MOVES]:
        for r in range(R):
            s = 0.0
            for q in range(rp[r], rp[r + 1]):
                s += rd[q] * u_stop[ri[q]]
            at_stop[r] = s
    stats = np.zeros(3, np.int64)
    x = np.empty(nv)
    status = SOLVED
    slack = 0.0
    why, detail = _solve_checked(Hd, c, rp, ri, rd, rlo, rhi, u_low, u_high, at_stop, fp, ip, x, stats)
    rounds, groups, largest = stats[0], stats[1], stats[2]
    if why != NONE:
        p2, ix2, id2, Hd2, c2, vlo2, vhi2, at2 = relax_rows(rp, ri, rd, rlo, rhi, Hd, c, u_low, u_high, at_stop,
                                                            fp[FP_RECOVERY_WEIGHT])
        x2 = np.empty(Hd2.shape[0])
        why2, detail2 = _solve_checked(Hd2, c2, p2, ix2, id2, rlo, rhi, vlo2, vhi2, at2, fp, ip, x2, stats)
        if why2 == NONE:
            status = RELAXED
            why, detail = NONE, 0.0
        else:
            status = FALLBACK
            why, detail = why2, detail2
            held_var = np.zeros(Hd2.shape[0], np.bool_)
            _by_groups(p2, ix2, id2, rlo, rhi, Hd2, c2, vlo2, vhi2, at2, u_stop, nv, fp, ip, x2, held_var)
            for k in range(nv):
                if held_var[k]:
                    held[agent_of_var[k]] = True
        for k in range(nv, Hd2.shape[0]):
            slack = max(slack, x2[k])
        for k in range(nv):
            x[k] = x2[k]
    if ip[IP_FLOOR] and R0 > 0:
        lam = floor_factor(indptr, indices, data, x, u_stop, drift, base, lo, owner, npairs)
        if lam < 1.0:
            f = lam * (1.0 - 1e-12)  # (roundoff: strictly on the stop input's side)
            for k in range(nv):
                x[k] = u_stop[k] + f * (x[k] - u_stop[k])
    for k in range(nv):
        u_out[k] = x[k]
    return status, why, detail, slack, rounds, groups, largest


@entry
def certify_worlds(worlds, row_ptr, nnz_ptr, pair_ptr, indptr, indices, data, lo, hi, drift, base, owner, Hd, u_nom,
                   u_low, u_high, u_stop, agent_of_var, fp, ip, u_out, status, reason, detail, slack, held, stats):  # type: ignore[no-untyped-def]
    """The stages of the module docstring for the worlds ``worlds``. World w's rows are ``row_ptr[w]:row_ptr[w+1]``
    of ``lo, hi, drift, base, owner`` (``owner``: its pair, local to the world), its compressed rows
    ``indptr[row_ptr[w] + w: row_ptr[w + 1] + w + 1]`` (local to its entries ``nnz_ptr[w]:...`` of ``indices``,
    ``data``), its pairs ``pair_ptr[w]:pair_ptr[w + 1]``; ``Hd``, ``u_nom`` (B, n_u). Writes ``u_out`` (B, n_u),
    ``status``, ``reason`` (B,) int64, ``detail``, ``slack`` (B,), ``held`` (B, n) and ``stats`` (B, 3)."""
    for t in range(worlds.shape[0]):
        w = worlds[t]
        r0 = row_ptr[w]
        r1 = row_ptr[w + 1]
        z0 = nnz_ptr[w]
        z1 = nnz_ptr[w + 1]
        res = _world(indptr[r0 + w: r1 + w + 1], indices[z0:z1], data[z0:z1], lo[r0:r1], hi[r0:r1], drift[r0:r1],
                     base[r0:r1], owner[r0:r1], pair_ptr[w + 1] - pair_ptr[w], Hd[w], u_nom[w], u_low, u_high,
                     u_stop, agent_of_var, fp, ip, u_out[w], held[w])
        status[w] = res[0]
        reason[w] = res[1]
        detail[w] = res[2]
        slack[w] = res[3]
        stats[w, 0] = res[4]
        stats[w, 1] = res[5]
        stats[w, 2] = res[6]


use_compiled(globals())
