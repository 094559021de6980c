"""The QP layer: compressed rows, the split into independent groups, and the working-set solve of
``shields.qp.DaqpBackend`` against the whole QP solved at once (daqp dense) and an independent
interior-point solver (cvxpy + Clarabel); OSQP on the whole sparse problem; a crowd step."""

from __future__ import annotations

import numpy as np
import pytest
import scipy.sparse as sp
from hypothesis import example, given, settings
from hypothesis import strategies as st
from scipy.sparse.csgraph import connected_components

from benchmarks.shield import crowd, crowd_steps
from shields._sparse import RowMatrix, split_components
from shields.qp import DaqpBackend, OsqpBackend

QP = settings(max_examples=40, deadline=None)


def sparse_rows(rng: np.random.Generator, R: int, n: int, per_row: int = 6, zero_rows: int = 0) -> np.ndarray:
    """Dense (R, n) with a few entries per row, like NCBF rows (each row couples two small blocks)."""
    C = np.zeros((R, n))
    for r in range(R - zero_rows):
        k = min(int(rng.integers(1, per_row + 1)), n)
        cols = rng.choice(n, size=k, replace=False)
        C[r, cols] = rng.normal(size=k)
    return C


def random_qp(seed: int, n: int, R: int):
    """A feasible QP with a diagonal cost: a point inside the box satisfies every row (some tight,
    some two-sided, some equalities), and the unconstrained optimum lies far outside."""
    rng = np.random.default_rng(seed)
    C = sparse_rows(rng, R, n)
    vlo, vhi = -rng.uniform(0.5, 2.0, n), rng.uniform(0.5, 2.0, n)
    vf = rng.uniform(0.5, 0.9) * rng.uniform(vlo, vhi)
    s = C @ vf
    lo = s - rng.exponential(0.3, R) * (rng.random(R) < 0.7)
    hi = np.where(rng.random(R) < 0.2, s + rng.exponential(0.3, R), np.inf)
    eq = rng.random(R) < 0.05
    hi[eq] = lo[eq] = s[eq]
    Hd = rng.uniform(0.5, 3.0, n)
    c = rng.normal(scale=3.0, size=n)
    return Hd, c, C, lo, hi, vlo, vhi


def clarabel_qp(Hd, c, C, lo, hi, vlo, vhi) -> np.ndarray:
    import cvxpy as cp

    v = cp.Variable(Hd.shape[0])
    cons = [v >= vlo, v <= vhi]
    fl, fh = np.isfinite(lo), np.isfinite(hi)
    if fl.any():
        cons.append(C[fl] @ v >= lo[fl])
    if fh.any():
        cons.append(C[fh] @ v <= hi[fh])
    prob = cp.Problem(cp.Minimize(0.5 * cp.sum(cp.multiply(Hd, cp.square(v))) + c @ v), cons)
    prob.solve(solver=cp.CLARABEL, tol_gap_abs=1e-12, tol_gap_rel=1e-12, tol_feas=1e-12)
    assert prob.status == "optimal", prob.status
    return np.asarray(v.value)


def cost(Hd, c, v) -> float:
    return float(0.5 * Hd @ (v * v) + c @ v)


# ------------------------------------------------------------------------------------------------
@given(st.integers(0, 2**31), st.integers(1, 40), st.integers(1, 60))
@QP
def test_row_matrix_round_trip_and_product(seed, R, n):
    rng = np.random.default_rng(seed)
    C = sparse_rows(rng, R, n, per_row=min(6, n), zero_rows=int(rng.integers(0, 2)) if R > 1 else 0)
    A = RowMatrix.from_dense(C)
    assert A.shape == C.shape and A.indices.shape[0] == np.count_nonzero(C)
    np.testing.assert_array_equal(A.toarray(), C)
    v = rng.normal(size=n)
    np.testing.assert_allclose(A @ v, C @ v, rtol=1e-14, atol=1e-14)


@given(st.integers(0, 2**31), st.integers(1, 80), st.integers(2, 120))
@QP
def test_split_components_matches_graph_components(seed, R, n):
    """Groups = connected components of the variable/row graph restricted to the chosen rows; each
    group's block is the dense sub-matrix of its rows on its variables."""
    rng = np.random.default_rng(seed)
    C = sparse_rows(rng, R, n, per_row=3)
    A = RowMatrix.from_dense(C)
    rows = np.flatnonzero(rng.random(R) < 0.6)
    var_ptr, vars_, row_ptr, grows, blk_ptr, blk = split_components(A.indptr, A.indices, A.data, rows, n)
    # the reference: scipy's connected components of the bipartite graph
    sub = C[rows] != 0
    rr, vv = np.nonzero(sub)
    g = sp.coo_matrix((np.ones(rr.size), (vv, n + rr)), shape=(n + rows.size, n + rows.size))
    _, lab = connected_components(g, directed=False)
    used = sub.any(axis=0)
    expect = {frozenset(np.flatnonzero((lab[:n] == k) & used)) for k in np.unique(lab[:n][used])}
    got = [frozenset(vars_[var_ptr[k]: var_ptr[k + 1]]) for k in range(var_ptr.size - 1)]
    assert len(got) == len(expect) and set(got) == expect
    seen_rows = []
    for k in range(var_ptr.size - 1):
        vi = vars_[var_ptr[k]: var_ptr[k + 1]]
        ri = grows[row_ptr[k]: row_ptr[k + 1]]
        assert np.all(np.diff(vi) > 0) and np.all(np.diff(ri) > 0)
        np.testing.assert_array_equal(blk[blk_ptr[k]: blk_ptr[k + 1]].reshape(ri.size, vi.size), C[np.ix_(ri, vi)])
        # no row of the group touches a variable outside it
        assert not (C[np.ix_(ri, np.setdiff1d(np.arange(n), vi))] != 0).any()
        seen_rows.extend(ri.tolist())
    assert sorted(seen_rows) == rows.tolist()


@given(st.integers(0, 2**31), st.integers(2, 220), st.floats(0.3, 1.5))
@example(4827, 188, 1.5)
@example(4827, 191, 1.5)
@QP
def test_working_set_solve_is_the_qp_optimum(seed, n, density):
    """The working-set solve must return the optimum of the whole QP: feasible for every row and bound, and of
    the same cost and point as Clarabel (interior point) and as daqp on the whole QP. daqp on the whole QP is
    compared only where it solves it to 1e-9: on some of these QPs of ~190 variables and ~280 rows it reports
    a feasible QP infeasible, or stops 1e-6 outside a row (seed 4827, n 188 and 191, density 1.5), while the
    working set, whose groups the compiled solver solves, meets Clarabel's optimum to 1e-9."""
    Hd, c, C, lo, hi, vlo, vhi = random_qp(seed, n, max(1, int(density * n)))
    A = RowMatrix.from_dense(C)
    ws = DaqpBackend(dense_below=0)  # always the working set
    sol = ws.solve(Hd, c, A, lo, hi, vlo, vhi)
    assert sol.status == "solved"
    v = sol.x
    whole = DaqpBackend(dense_below=10**9).solve(Hd, c, A, lo, hi, vlo, vhi)
    w = whole.x
    if w is None or np.any(C @ w < lo - 1e-9) or np.any(C @ w > hi + 1e-9):
        w = clarabel_qp(Hd, c, C, lo, hi, vlo, vhi)
    v0 = np.clip(-c / Hd, vlo, vhi)
    if np.any(C @ v0 < lo - 1e-9) or np.any(C @ v0 > hi + 1e-9):
        assert ws.last_rounds >= 1  # the working set was used, not skipped
    val = C @ v
    assert np.all(val >= lo - 1e-9) and np.all(val <= hi + 1e-9)
    assert np.all(v >= vlo - 1e-12) and np.all(v <= vhi + 1e-12)
    np.testing.assert_allclose(v, w, atol=1e-7)
    assert abs(cost(Hd, c, v) - cost(Hd, c, w)) <= 1e-9 * (1 + abs(cost(Hd, c, w)))
    ref = clarabel_qp(Hd, c, C, lo, hi, vlo, vhi)
    np.testing.assert_allclose(v, ref, atol=1e-5)
    assert cost(Hd, c, v) <= cost(Hd, c, ref) + 1e-7 * (1 + abs(cost(Hd, c, ref)))


def test_working_set_splits_and_skips_rows_that_never_bind():
    """Many independent blocks with a few binding rows each: the working set holds only the rows the
    iterates violate, in groups no larger than one block."""
    rng = np.random.default_rng(7)
    blocks, m = 30, 4
    n = blocks * m
    C = np.zeros((blocks * 6, n))
    for b in range(blocks):
        C[6 * b: 6 * b + 6, m * b: m * b + m] = rng.normal(size=(6, m))
    lo = np.where(rng.random(C.shape[0]) < 0.3, 1.0, -1e3)  # some rows bind, the rest never do
    Hd, c = np.full(n, 2.0), np.zeros(n)
    be = DaqpBackend(dense_below=0)
    sol = be.solve(Hd, c, RowMatrix.from_dense(C), lo, np.full(C.shape[0], np.inf), np.full(n, -50.0),
                   np.full(n, 50.0))
    assert sol.status == "solved"
    assert be.last_largest <= m and be.last_groups >= 2
    whole = DaqpBackend(dense_below=10**9).solve(Hd, c, RowMatrix.from_dense(C), lo, np.full(C.shape[0], np.inf),
                                                 np.full(n, -50.0), np.full(n, 50.0))
    np.testing.assert_allclose(sol.x, whole.x, atol=1e-8)


@pytest.mark.parametrize("dense_below", [0, 10**9])
def test_infeasible_qp_is_reported(dense_below):
    """x_0 >= 1 and x_0 <= 0 hidden among many harmless rows; and a violated row with no variable."""
    rng = np.random.default_rng(1)
    n = 80
    C = sparse_rows(rng, 100, n)
    C[10] = 0.0
    C[10, 0] = 1.0
    C[50] = 0.0
    C[50, 0] = -1.0
    lo = np.full(100, -1e3)
    lo[10], lo[50] = 1.0, 0.0
    args = (np.full(n, 2.0), np.zeros(n), RowMatrix.from_dense(C), lo, np.full(100, np.inf), np.full(n, -5.0),
            np.full(n, 5.0))
    assert DaqpBackend(dense_below=dense_below).solve(*args).x is None
    C2 = sparse_rows(rng, 100, n, zero_rows=1)
    lo2 = np.full(100, -1e3)
    lo2[-1] = 1.0  # 0 >= 1
    sol = DaqpBackend(dense_below=dense_below).solve(np.full(n, 2.0), np.zeros(n), RowMatrix.from_dense(C2), lo2,
                                                     np.full(100, np.inf), np.full(n, -5.0), np.full(n, 5.0))
    assert sol.x is None


def test_osqp_whole_sparse_qp_matches_and_is_set_up_once_per_pattern():
    Hd, c, C, lo, hi, vlo, vhi = random_qp(3, 90, 90)
    A = RowMatrix.from_dense(C)
    be = OsqpBackend()
    s1 = be.solve(Hd, c, A, lo, hi, vlo, vhi)
    ref = DaqpBackend(dense_below=0).solve(Hd, c, A, lo, hi, vlo, vhi)
    assert s1.status == "solved" and be.rebuilds == 1
    np.testing.assert_allclose(s1.x, ref.x, atol=1e-6)
    # same pattern, new values: updated in place
    A2 = RowMatrix(A.indptr, A.indices, A.data * 1.01, A.n_cols)
    s2 = be.solve(Hd, c + 0.1, A2, lo, hi, vlo, vhi)
    assert be.rebuilds == 1
    np.testing.assert_allclose(s2.x, DaqpBackend().solve(Hd, c + 0.1, A2, lo, hi, vlo, vhi).x, atol=1e-6)
    # a row fewer: a new pattern, set up again
    keep = np.arange(C.shape[0] - 1)
    be.solve(Hd, c, RowMatrix.from_dense(C[keep]), lo[keep], hi[keep], vlo, vhi)
    assert be.rebuilds == 2


def test_crowd_step_equals_the_whole_qp():
    """50 robots: the filter's working-set solve gives the same safe inputs as one dense QP over all
    agents and as OSQP on the whole sparse QP, while splitting into several small groups."""
    filt, X, goals = crowd(50)
    steps = list(crowd_steps(filt, X, goals, 30))
    split_seen = False
    for X, U, Us, rep, _ in steps[::5]:
        assert rep.status == "solved"
        be = filt.backend
        if be.last_groups > 1 and be.last_largest < filt.n_u:
            split_seen = True
        f_dense = filt.__class__(filt.shapes, filt.dynamics, config=filt.config)
        f_dense._backend = DaqpBackend(dense_below=10**9)
        ud, rd = f_dense.certify(X, U)
        assert rd.status == "solved"
        np.testing.assert_allclose(Us, ud, atol=1e-7)
    assert split_seen
    fo = filt.__class__(filt.shapes, filt.dynamics, config=filt.config)
    fo._backend = OsqpBackend()
    X, U, Us, _, _ = steps[-1]
    uo, ro = fo.certify(X, U)
    assert ro.status == "solved"
    np.testing.assert_allclose(uo, Us, atol=1e-5)


def test_bad_data_is_never_reported_solved():
    """Found by review: NaN in a row, a NaN or empty variable bound, a row that can never hold: the
    working set reports them, and the post-solve check (``excess``) fails them whatever a
    solver returned."""
    from shields._sparse import excess

    def max_violation(indptr, indices, data, v, lo, hi, vlo, vhi):
        return (excess(indptr, indices, data, v, lo, hi, np.ones(lo.shape[0]), vlo, vhi, 0.0),)

    n = 4
    C = np.array([[1.0, 1.0, 0.0, 0.0], [0.0, 0.0, 1.0, 1.0]])
    lo, hi = np.array([1.0, 1.0]), np.full(2, np.inf)
    vlo, vhi = np.full(n, -5.0), np.full(n, 5.0)
    Hd, c = np.full(n, 2.0), np.zeros(n)
    A = RowMatrix.from_dense(C)
    good = DaqpBackend(dense_below=0).solve(Hd, c, A, lo, hi, vlo, vhi)
    assert good.status == "solved"
    assert max_violation(A.indptr, A.indices, A.data, good.x, lo, hi, vlo, vhi)[0] <= 1e-9
    # NaN coefficient / bound / solution
    A_nan = RowMatrix(A.indptr, A.indices, np.where(np.arange(A.data.size) == 0, np.nan, A.data), n)
    assert DaqpBackend(dense_below=0).solve(Hd, c, A_nan, lo, hi, vlo, vhi).x is None
    assert max_violation(A_nan.indptr, A_nan.indices, A_nan.data, good.x, lo, hi, vlo, vhi)[0] == np.inf
    lo_nan = np.array([np.nan, 1.0])
    assert DaqpBackend(dense_below=0).solve(Hd, c, A, lo_nan, hi, vlo, vhi).x is None
    assert max_violation(A.indptr, A.indices, A.data, good.x, lo_nan, hi, vlo, vhi)[0] == np.inf
    assert max_violation(A.indptr, A.indices, A.data, np.full(n, np.nan), lo, hi, vlo, vhi)[0] == np.inf
    # an empty box, and a row bound of +inf (never satisfiable)
    for dense_below in (0, 10**9):
        be = DaqpBackend(dense_below=dense_below)
        assert be.solve(Hd, c, A, lo, hi, np.array([1.0, -5, -5, -5]), np.array([0.0, 5, 5, 5])).x is None
        assert be.solve(Hd, c, A, lo, hi, np.array([np.nan, -5, -5, -5]), vhi).x is None
    sol = DaqpBackend(dense_below=0).solve(Hd, c, A, np.array([np.inf, 1.0]), hi, vlo, vhi)
    assert sol.x is None or max_violation(A.indptr, A.indices, A.data, sol.x, np.array([np.inf, 1.0]), hi, vlo,
                                          vhi)[0] > 1e-7
    # the group split refuses rows it cannot place
    E = RowMatrix.from_dense(np.array([[1.0, 0.0], [0.0, 0.0]]))
    with pytest.raises(ValueError, match="rows"):
        split_components(E.indptr, E.indices, E.data, np.array([0, 1]), 2)


def test_osqp_sets_up_again_when_only_empty_rows_change():
    """Found by review: the pattern key must include the shape; an empty row changes no index array
    but does change the bounds, and ``0 >= 1`` must be reported infeasible."""
    n = 4
    Hd, c = np.full(n, 2.0), np.zeros(n)
    vlo, vhi = np.full(n, -5.0), np.full(n, 5.0)
    be = OsqpBackend()
    one = RowMatrix.from_dense(np.array([[1.0, 1.0, 0.0, 0.0]]))
    assert be.solve(Hd, c, one, np.array([1.0]), np.array([np.inf]), vlo, vhi).status == "solved"
    two = RowMatrix.from_dense(np.array([[1.0, 1.0, 0.0, 0.0], [0.0, 0.0, 0.0, 0.0]]))
    sol = be.solve(Hd, c, two, np.array([1.0, 1.0]), np.full(2, np.inf), vlo, vhi)
    assert sol.x is None and be.rebuilds == 2


def test_osqp_iterate_that_has_not_converged_is_flagged_and_left_to_the_check():
    """Found by an audit (robots pressed together at margin 0, backend='osqp': ADMM reached max_iter on 66 of
    400 steps, each a fallback). OSQP now goes on once from its last iterate, and an iterate that still has not
    converged comes back flagged (not 'solved'), for the filter's post-solve check to accept or refuse: here,
    after 5 + 5 iterations, one far from the optimum that the check refuses; with the default iterations the
    same QP is solved."""
    from shields._sparse import excess

    Hd, c, C, lo, hi, vlo, vhi = random_qp(3, 90, 90)
    A = RowMatrix.from_dense(C)
    ref = DaqpBackend(dense_below=0).solve(Hd, c, A, lo, hi, vlo, vhi)
    short = OsqpBackend(max_iter=5).solve(Hd, c, A, lo, hi, vlo, vhi)
    assert short.x is not None and np.all(np.isfinite(short.x))
    assert short.status == "osqp maximum iterations reached (not converged: checked by the filter)"
    worst = excess(A.indptr, A.indices, A.data, short.x, lo, hi, np.ones(lo.shape[0]), vlo, vhi, 1e-7)
    assert worst > 1e-3  # 10 ADMM iterations do not reach the rows here: the check refuses it
    full = OsqpBackend().solve(Hd, c, A, lo, hi, vlo, vhi)
    assert full.status == "solved"
    np.testing.assert_allclose(full.x, ref.x, atol=1e-6)


def test_filter_with_an_unconverged_osqp_never_reports_an_unchecked_solution():
    """The crowd's steps through a filter whose OSQP stops after 5 + 5 iterations: a step is 'solved' only with
    inputs that meet every row (then no closer to the nominal than the exact optimum), else relaxed or held
    and flagged, here every one refused by the post-solve check; never NaN."""
    filt, X, goals = crowd(20)
    fo = filt.__class__(filt.shapes, filt.dynamics, config=filt.config)
    fo._backend = OsqpBackend(max_iter=5)
    seen = set()
    for X, U, Us, rep, _ in list(crowd_steps(filt, X, goals, 12))[::3]:
        uo, ro = fo.certify(X, U)
        assert np.all(np.isfinite(uo))
        seen.add(ro.status)
        if ro.status == "solved":
            du = np.sum((uo - U) ** 2) - np.sum((Us - U) ** 2)
            assert du >= -1e-6  # a feasible input is never closer to the nominal than the exact optimum
        else:
            assert ro.status in ("relaxed", "unconstrained") or (ro.fallback and ro.status.startswith("fallback"))
    assert seen and all(s.startswith("fallback: constraint check failed by") for s in seen), seen
