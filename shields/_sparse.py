"""Sparse constraint rows of the shield QP and the compiled kernels of its working-set solve.

Every NCBF row couples at most two agents, so the rows of a crowd are very sparse: ``RowMatrix`` keeps
them in compressed-row form (no dense ``(rows, n_u)`` block that grows with n^2), and the kernels below
evaluate them, find the independent groups of variables a set of rows couples (union-find), and cut the
small dense sub-problems out for the dense QP solver (see :class:`shields.qp.DaqpBackend`).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from convex_nav._jit import entry, njit, use_compiled
from numpy.typing import NDArray

Array = NDArray[np.float64]
IntArray = NDArray[np.int64]


@dataclass(frozen=True)
class RowMatrix:
    """A constraint matrix in compressed-row form: row r has the entries ``data[indptr[r]:indptr[r+1]]``
    in the columns ``indices[...]``. Entries are structural (a stored zero stays stored), so the pattern
    depends only on which rows there are, not on the state."""

    indptr: IntArray
    indices: IntArray
    data: Array
    n_cols: int

    @property
    def shape(self) -> tuple[int, int]:
        return (self.indptr.shape[0] - 1, self.n_cols)

    def __matmul__(self, v: Array) -> Array:
        return csr_matvec(self.indptr, self.indices, self.data, np.ascontiguousarray(v, dtype=np.float64))

    def toarray(self) -> Array:
        return csr_to_dense(self.indptr, self.indices, self.data, self.n_cols)

    @classmethod
    def from_dense(cls, C: Array) -> RowMatrix:
        C = np.ascontiguousarray(C, dtype=np.float64)
        if C.ndim != 2:
            raise ValueError(f"C: expected a 2-D array, got shape {C.shape}")
        indptr, indices, data = dense_to_csr(C)
        return cls(indptr, indices, data, int(C.shape[1]))


@entry
def csr_matvec(indptr, indices, data, v):
    R = indptr.shape[0] - 1
    out = np.zeros(R)
    for r in range(R):
        s = 0.0
        for k in range(indptr[r], indptr[r + 1]):
            s += data[k] * v[indices[k]]
        out[r] = s
    return out


@entry
def csr_to_dense(indptr, indices, data, n_cols):
    R = indptr.shape[0] - 1
    out = np.zeros((R, n_cols))
    for r in range(R):
        for k in range(indptr[r], indptr[r + 1]):
            out[r, indices[k]] += data[k]
    return out


@entry
def dense_to_csr(C):
    R, n = C.shape
    indptr = np.zeros(R + 1, np.int64)
    for r in range(R):
        cnt = 0
        for j in range(n):
            if C[r, j] != 0.0:
                cnt += 1
        indptr[r + 1] = indptr[r] + cnt
    indices = np.empty(indptr[R], np.int64)
    data = np.empty(indptr[R])
    p = 0
    for r in range(R):
        for j in range(n):
            if C[r, j] != 0.0:
                indices[p] = j
                data[p] = C[r, j]
                p += 1
    return indptr, indices, data


@entry
def mark_violated(indptr, indices, data, v, lo, hi, tol, in_set):
    """Add to ``in_set`` every row outside it that ``v`` violates by more than ``tol (1 + |bound|)``.
    Returns the number added; -1 if a violated row has no entries (the QP is infeasible), -2 if a row's
    value or bound is NaN (or its value infinite)."""
    added = 0
    for r in range(indptr.shape[0] - 1):
        if in_set[r]:
            continue
        s = 0.0
        for k in range(indptr[r], indptr[r + 1]):
            s += data[k] * v[indices[k]]
        if not (np.isfinite(s) and lo[r] == lo[r] and hi[r] == hi[r]):
            return -2  # NaN / inf in the data
        bad = (lo[r] > s and (lo[r] == np.inf or lo[r] - s > tol * (1.0 + abs(lo[r])))) or (
            hi[r] < s and (hi[r] == -np.inf or s - hi[r] > tol * (1.0 + abs(hi[r]))))
        if bad:
            if indptr[r + 1] == indptr[r]:
                return -1
            in_set[r] = True
            added += 1
    return added


@njit(cache=True)
def _find(parent, a):
    while parent[a] != a:
        parent[a] = parent[parent[a]]
        a = parent[a]
    return a


@entry
def split_components(indptr, indices, data, rows, n_var):
    """The groups of variables that ``rows`` couple, each with its rows and its dense block.

    Returns ``var_ptr, vars, row_ptr, grows, blk_ptr, blk``: group g has the variables
    ``vars[var_ptr[g]:var_ptr[g+1]]`` (ascending), the rows ``grows[row_ptr[g]:row_ptr[g+1]]``
    (ascending) and the row-major dense block ``blk[blk_ptr[g]:blk_ptr[g+1]]`` of those rows on those
    variables. Variables in none of the rows belong to no group.
    """
    parent = np.arange(n_var)
    used = np.zeros(n_var, np.bool_)
    for t in range(rows.shape[0]):
        if indptr[rows[t] + 1] == indptr[rows[t]]:
            raise ValueError("rows: a row with no entries belongs to no group")
        if t > 0 and rows[t] <= rows[t - 1]:
            raise ValueError("rows: must be strictly increasing")
    for t in range(rows.shape[0]):
        r = rows[t]
        a0 = indices[indptr[r]]
        used[a0] = True
        ra = _find(parent, a0)
        for k in range(indptr[r] + 1, indptr[r + 1]):
            used[indices[k]] = True
            rb = _find(parent, indices[k])
            if rb != ra:
                parent[rb] = ra
    # number the groups by their smallest variable
    label = np.full(n_var, -1, np.int64)
    ng = 0
    for a in range(n_var):
        if used[a]:
            root = _find(parent, a)
            if label[root] < 0:
                label[root] = ng
                ng += 1
            label[a] = label[root]
    nv = np.zeros(ng, np.int64)
    nr = np.zeros(ng, np.int64)
    for a in range(n_var):
        if label[a] >= 0:
            nv[label[a]] += 1
    for t in range(rows.shape[0]):
        nr[label[indices[indptr[rows[t]]]]] += 1
    var_ptr = np.zeros(ng + 1, np.int64)
    row_ptr = np.zeros(ng + 1, np.int64)
    blk_ptr = np.zeros(ng + 1, np.int64)
    for g in range(ng):
        var_ptr[g + 1] = var_ptr[g] + nv[g]
        row_ptr[g + 1] = row_ptr[g] + nr[g]
        blk_ptr[g + 1] = blk_ptr[g] + nv[g] * nr[g]
    vars_ = np.empty(var_ptr[ng], np.int64)
    local = np.empty(n_var, np.int64)  # position of a variable inside its group
    fill = var_ptr[:-1].copy()
    for a in range(n_var):
        g = label[a]
        if g >= 0:
            local[a] = fill[g] - var_ptr[g]
            vars_[fill[g]] = a
            fill[g] += 1
    grows = np.empty(row_ptr[ng], np.int64)
    blk = np.zeros(blk_ptr[ng])
    rfill = row_ptr[:-1].copy()
    for t in range(rows.shape[0]):
        r = rows[t]
        g = label[indices[indptr[r]]]
        i = rfill[g] - row_ptr[g]
        grows[rfill[g]] = r
        rfill[g] += 1
        base = blk_ptr[g] + i * nv[g]
        for k in range(indptr[r], indptr[r + 1]):
            blk[base + local[indices[k]]] += data[k]
    return var_ptr, vars_, row_ptr, grows, blk_ptr, blk


@entry
def tighten(lo, hi, at_stop, rel):
    """Inequality rows moved inwards by ``rel (1 + |bound|)`` but never past ``at_stop`` (the rows' value at
    the stop input, so that stays feasible where it was); equality rows unchanged. Returns
    ``(lo_t, hi_t, scale)`` with ``scale = 1 + |finite bound|`` per row."""
    R = lo.shape[0]
    lo_t = lo.copy()
    hi_t = hi.copy()
    scale = np.empty(R)
    for r in range(R):
        b = lo[r] if np.isfinite(lo[r]) else (hi[r] if np.isfinite(hi[r]) else 0.0)
        scale[r] = 1.0 + abs(b)
        if not lo[r] < hi[r]:
            continue
        t = rel * scale[r]
        if np.isfinite(lo[r]):
            lo_t[r] = lo[r] + t if at_stop[r] < lo[r] else min(lo[r] + t, at_stop[r])
        if np.isfinite(hi[r]):
            hi_t[r] = hi[r] - t if at_stop[r] > hi[r] else max(hi[r] - t, at_stop[r])
    return lo_t, hi_t, scale


@entry
def excess(indptr, indices, data, v, lo, hi, scale, vlo, vhi, tol):
    """The largest violation of ``lo <= A v <= hi`` (row r measured against ``tol scale[r]``) and of
    ``vlo <= v <= vhi`` (against ``tol (1 + |vlo| + |vhi|)``) beyond its tolerance: ``<= 0`` when every
    row and bound holds to it; inf when a value or bound is NaN (or a value infinite)."""
    worst = -np.inf
    for r in range(indptr.shape[0] - 1):
        s = 0.0
        for k in range(indptr[r], indptr[r + 1]):
            s += data[k] * v[indices[k]]
        if not (np.isfinite(s) and lo[r] == lo[r] and hi[r] == hi[r]):
            return np.inf  # NaN or inf anywhere fails the check
        worst = max(worst, lo[r] - s - tol * scale[r], s - hi[r] - tol * scale[r])
    for a in range(v.shape[0]):
        if not (np.isfinite(v[a]) and vlo[a] == vlo[a] and vhi[a] == vhi[a]):
            return np.inf
        t = tol * (1.0 + abs(vlo[a]) + abs(vhi[a]))
        worst = max(worst, vlo[a] - v[a] - t, v[a] - vhi[a] - t)
    return worst


@entry
def split_rows(indptr, indices, data, lo, hi, v_stop, agent_of_var, share):
    """Every row that couples two agents split into one row per agent, whose sum is the row (the
    decentralised split of :mod:`shields.ncbf`, ``coupling='split'``). Row ``lo <= a_i.u_i + a_j.u_j <= hi``
    (agents i < j by variable order) with values ``s_i = a_i.u_i^stop``, ``s_j`` at the stop input and room
    ``e_lo = s_i + s_j - lo``, ``e_hi = hi - s_i - s_j`` becomes

        s_i - share e_lo <= a_i.u_i <= s_i + share e_hi,   s_j - (1 - share) e_lo <= a_j.u_j <= s_j + (1 - share) e_hi

    so any u meeting both halves meets the row, and the stop input meets both halves whenever it meets the
    row (with negative room -- a row the stop input violates -- both halves are violated at the stop input
    too, and the relaxed stage relaxes each to pass through it, so their sum passes through the row's value
    there). Rows of one agent (agent-obstacle pairs) are kept. Variables past ``agent_of_var`` (auxiliary
    ones) count as agent -1: a row with them is kept whole. Returns ``indptr, indices, data, lo, hi`` of
    the split rows."""
    R = indptr.shape[0] - 1
    nv = agent_of_var.shape[0]
    out_ptr = np.zeros(2 * R + 1, np.int64)
    out_ind = np.empty(indices.shape[0], np.int64)
    out_dat = np.empty(indices.shape[0])
    out_lo = np.empty(2 * R)
    out_hi = np.empty(2 * R)
    k = 0  # rows written
    p = 0  # entries written
    for r in range(R):
        a0 = -2
        a1 = -2
        whole = False
        for t in range(indptr[r], indptr[r + 1]):
            col = indices[t]
            ag = agent_of_var[col] if col < nv else -1
            if ag < 0:
                whole = True
            elif a0 == -2 or ag == a0:
                a0 = ag
            elif a1 == -2 or ag == a1:
                a1 = ag
            else:
                whole = True
        if whole or a1 == -2:
            for t in range(indptr[r], indptr[r + 1]):
                out_ind[p] = indices[t]
                out_dat[p] = data[t]
                p += 1
            out_lo[k] = lo[r]
            out_hi[k] = hi[r]
            k += 1
            out_ptr[k] = p
            continue
        first = min(a0, a1)
        s0 = 0.0
        s1 = 0.0
        for t in range(indptr[r], indptr[r + 1]):
            col = indices[t]
            if agent_of_var[col] == first:
                s0 += data[t] * v_stop[col]
            else:
                s1 += data[t] * v_stop[col]
        e_lo = s0 + s1 - lo[r]
        e_hi = hi[r] - s0 - s1
        for half in range(2):
            for t in range(indptr[r], indptr[r + 1]):
                col = indices[t]
                if (agent_of_var[col] == first) == (half == 0):
                    out_ind[p] = col
                    out_dat[p] = data[t]
                    p += 1
            f = share if half == 0 else 1.0 - share
            base = s0 if half == 0 else s1
            out_lo[k] = base - f * e_lo if np.isfinite(lo[r]) else lo[r]
            out_hi[k] = base + f * e_hi if np.isfinite(hi[r]) else hi[r]
            k += 1
            out_ptr[k] = p
    return out_ptr[: k + 1].copy(), out_ind[:p].copy(), out_dat[:p].copy(), out_lo[:k].copy(), out_hi[:k].copy()


use_compiled(globals())
