"""The compiled dense QP solver (shields._dense_qp) against daqp and OSQP: solutions, multipliers, infeasibility."""

from __future__ import annotations

import daqp
import numpy as np
import pytest
import scipy.sparse as sp
from hypothesis import example, given, settings
from hypothesis import strategies as st

from shields._dense_qp import INFEASIBLE, OK, dense_qp
from shields.qp import DaqpBackend, OsqpBackend
from shields._sparse import RowMatrix

BIG = 1e30


def random_qp(seed: int) -> tuple[np.ndarray, ...]:
    rng = np.random.default_rng(seed)
    nv = int(rng.integers(1, 13))
    nr = int(rng.integers(0, 25))
    Hd = rng.uniform(0.1, 5.0, nv)
    c = 3.0 * rng.normal(size=nv)
    C = rng.normal(size=(nr, nv)) * (rng.uniform(size=(nr, nv)) < 0.6)  # zero rows too
    x0 = rng.normal(size=nv)
    lo = C @ x0 - rng.uniform(0.0, 1.0, nr)
    hi = np.where(rng.uniform(size=nr) < 0.3, C @ x0 + rng.uniform(0.0, 1.0, nr), np.inf)
    if seed % 4 == 0:
        lo = lo + rng.uniform(0.0, 3.0, nr)  # often infeasible
    if seed % 7 == 0 and nr:
        lo[-1] = hi[-1] = C[-1] @ x0  # an equality row
    vlo = np.where(rng.uniform(size=nv) < 0.8, np.minimum(x0, -rng.uniform(0.0, 2.0, nv)), -np.inf)
    vhi = np.where(rng.uniform(size=nv) < 0.8, np.maximum(x0, rng.uniform(0.0, 2.0, nv)), np.inf)
    return Hd, c, np.ascontiguousarray(C), lo, hi, vlo, vhi


def daqp_solve(Hd, c, C, lo, hi, vlo, vhi):  # type: ignore[no-untyped-def]
    x, _f, flag, info = daqp.solve(np.diag(Hd), c, C, np.concatenate([np.minimum(vhi, BIG), np.minimum(hi, BIG)]),
                                   np.concatenate([np.maximum(vlo, -BIG), np.maximum(lo, -BIG)]), primal_tol=1e-10)
    return x, flag, info["lam"]


@settings(max_examples=400, deadline=None)
@given(st.integers(0, 2**31 - 1))
@example(4620)  # multipliers ~3e7
@example(14842900)  # a two-sided row with lo > hi: daqp reports it solved (x 1.03 outside the row)
def test_solutions_and_multipliers_are_daqps(seed: int) -> None:
    Hd, c, C, lo, hi, vlo, vhi = random_qp(seed)
    nv, nr = Hd.shape[0], C.shape[0]
    x, lam = np.empty(nv), np.empty(nv + nr)
    status = dense_qp(Hd, c, C, lo, hi, vlo, vhi, x, lam, 1e-12, 10_000)
    if np.any(lo > hi):  # crossed sides (the often-infeasible draws): infeasible by inspection, daqp misses it
        assert status == INFEASIBLE
        return
    xd, flag, lam_d = daqp_solve(Hd, c, C, lo, hi, vlo, vhi)
    if flag in (1, 2):
        assert status == OK
        assert np.allclose(x, xd, rtol=0.0, atol=1e-9 * (1.0 + np.abs(xd).max()))
        if seed % 7:  # (an equality row's multiplier is unique only up to its two sides: compared by KKT below)
            assert np.allclose(lam, lam_d, rtol=0.0, atol=1e-8 * (1.0 + np.abs(lam_d).max(initial=0.0)))
        # KKT: stationarity with daqp's sign convention, feasibility, complementarity
        # (the sum's rounding grows with the terms summed: multipliers reach ~3e7 on seed 4620)
        terms = np.abs(Hd * x) + np.abs(c) + np.abs(lam[:nv]) + np.abs(C.T) @ np.abs(lam[nv:])
        assert np.abs(Hd * x + c + lam[:nv] + C.T @ lam[nv:]).max() <= 1e-9 * (1.0 + np.abs(c).max()) + 1e-14 * (
            nv + nr) * terms.max()
        tol = 1e-9 * (1.0 + np.abs(np.r_[lo[np.isfinite(lo)], hi[np.isfinite(hi)], 1.0]).max())
        assert np.all(C @ x >= lo - tol) and np.all(C @ x <= hi + tol)
        assert np.all(x >= vlo - tol) and np.all(x <= vhi + tol)
        assert np.all(lam[nv:][C @ x > lo + 1e-7] >= -1e-9) and np.all(lam[:nv][x > vlo + 1e-7] >= -1e-9)
    else:
        assert status == INFEASIBLE


def test_closed_form_projection_onto_a_half_plane() -> None:
    """min |x - (2, 2)|^2 s.t. x1 + x2 <= 1: x = (0.5, 0.5), multiplier 2 * 1.5 = 3 (upper side: positive)."""
    x, lam = np.empty(2), np.empty(3)
    st_ = dense_qp(np.full(2, 2.0), np.array([-4.0, -4.0]), np.array([[1.0, 1.0]]), np.array([-np.inf]),
                   np.array([1.0]), np.full(2, -np.inf), np.full(2, np.inf), x, lam, 1e-12, 100)
    assert st_ == OK
    assert np.allclose(x, [0.5, 0.5], atol=1e-15) and np.allclose(lam, [0.0, 0.0, 3.0], atol=1e-14)


def test_a_row_without_variables_that_is_violated_is_infeasible() -> None:
    x, lam = np.empty(1), np.empty(2)
    st_ = dense_qp(np.ones(1), np.zeros(1), np.zeros((1, 1)), np.array([1.0]), np.array([np.inf]),
                   np.array([-1.0]), np.array([1.0]), x, lam, 1e-12, 100)
    assert st_ == INFEASIBLE


@pytest.mark.parametrize("seed", range(20))
def test_solutions_are_osqps(seed: int) -> None:
    Hd, c, C, lo, hi, vlo, vhi = random_qp(4 * seed + 1)  # feasible ones mostly
    xd, flag, _ = daqp_solve(Hd, c, C, lo, hi, vlo, vhi)
    if flag not in (1, 2):
        pytest.skip("infeasible draw")  # (deterministic: the same seeds every run)
    x, lam = np.empty(Hd.shape[0]), np.empty(Hd.shape[0] + C.shape[0])
    assert dense_qp(Hd, c, C, lo, hi, vlo, vhi, x, lam, 1e-12, 10_000) == OK
    A = RowMatrix(*(lambda M: (M.indptr.astype(np.int64), M.indices.astype(np.int64), M.data))(sp.csr_matrix(C)),
                  Hd.shape[0]) if C.shape[0] else RowMatrix(np.zeros(1, np.int64), np.zeros(0, np.int64), np.zeros(0),
                                                            Hd.shape[0])
    sol = OsqpBackend().solve(Hd, c, A, lo, hi, vlo, vhi)
    assert sol.x is not None
    assert np.allclose(x, sol.x, atol=1e-6)


def test_working_set_with_compiled_groups_is_the_whole_dense_daqp_solve() -> None:
    """A shield QP of a large crowded world (above ``dense_below`` variables: the working set with its groups
    solved by the compiled solver) has daqp's solution of the whole problem at once."""
    from convex_nav import parallel_env
    from shields import NCBFShield

    env = NCBFShield(parallel_env("circle_swap", n_agents=64, radius=18.0, max_cycles=1000))
    env.reset(seed=0)
    raw = env.unwrapped
    from agents.nominal import StraightLine, nominal_inputs

    checked = 0
    for _ in range(40):
        U = nominal_inputs(raw.world, StraightLine())
        filt = env.filter
        X = raw.poses
        F, G = filt.drift_and_input(X)
        st_ = filt.formulation.step(X, F, G)
        if st_.blocks is not None:
            blocks = st_.blocks
            u_nom = filt._stack(U)
            Hd = filt.cost_diagonal(None)
            C = blocks.C
            lo_t, hi_t = blocks.lo, blocks.hi
            ws = DaqpBackend().solve(Hd, -Hd * u_nom, C, lo_t, hi_t, filt.u_low, filt.u_high)
            whole = DaqpBackend(dense_below=10**9).solve(Hd, -Hd * u_nom, C, lo_t, hi_t, filt.u_low, filt.u_high)
            assert (ws.x is None) == (whole.x is None)
            if ws.x is not None:
                assert Hd.shape[0] > DaqpBackend().dense_below
                assert np.allclose(ws.x, whole.x, atol=1e-8)
                checked += 1
        env.step(dict(zip(raw.possible_agents, raw.inputs_to_actions(U))))
    assert checked >= 10
