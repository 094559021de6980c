"""QP back-ends behind one interface, for the shield's QPs with a diagonal cost:
``min 1/2 v' diag(Hd) v + c'v  s.t.  vlo <= v <= vhi, lo <= A v <= hi`` with ``A`` a sparse
:class:`~shields._sparse.RowMatrix`.

``GoldfarbIdnaniBackend`` (default): :class:`DaqpBackend`'s method with the compiled dual active-set solver
of :mod:`shields._dense_qp` for its dense solves; with it the filter runs its whole sequence of QP stages in
one compiled call (:mod:`shields._stages`), and this class's ``solve`` is used only by the formulations with
auxiliary variables or disjunctions ('paper').

``DaqpBackend``: daqp's dense dual active-set solver (exact multipliers, no set-up cost) on
small dense sub-problems. Small QPs (``dense_below`` variables) go to it whole. Larger ones are solved by constraint generation:
start from the box-clipped unconstrained optimum, put every row it violates into a working set, solve
the working-set QP, add the rows its solution violates, repeat. The working set only grows, so this ends;
the last solution is optimal for a relaxation of the QP and feasible for all of it, hence optimal for
the QP (and an infeasible working set proves the QP infeasible). Because the cost is separable, each
working-set QP splits into independent groups of variables coupled by its rows; all groups of a round are
solved in ONE compiled call (:func:`shields._dense_qp.solve_groups`, the dual active-set method of Goldfarb
and Idnani, as daqp's: a world of hundreds of agents has hundreds of groups per round, and a daqp call from
Python costs ~50 us each). In a crowd only the pairs in conflict enter, in small groups, so the work grows
with the number of conflicts, not with n^2.

``OsqpBackend``: OSQP on the whole sparse problem, set up once per sparsity pattern and ``update()``-d
while the pattern stays (it changes only when the set of rows -- pairs and pieces -- changes; a set-up
is counted in ``rebuilds``); tight tolerances and polishing, since its default tolerance left inputs
~1e-3 off. ADMM can stall on the tight, nearly degenerate QPs of robots pressed together (at margin 0):
when it reaches ``max_iter`` it goes on once from where it stopped, and an iterate that still has not
converged (or is "solved inaccurate") is handed back flagged as such -- the filter accepts it only if it
meets every row and bound (``shields.ncbf``'s post-solve check, as for every solution), else it relaxes
or holds as for any failed solve.

All are created lazily and hold no unpicklable state until the first solve, and drop it on pickling.
"""

from __future__ import annotations

import contextlib
import io
import os
from dataclasses import dataclass, field
from typing import Any

import numpy as np
from numpy.typing import NDArray

from shields._dense_qp import INFEASIBLE, OK, dense_qp, solve_groups
from shields._sparse import RowMatrix, mark_violated, split_components

Array = NDArray[np.float64]


_MAX_ITER = "maximum iterations reached"  # OSQP's status when it stopped at max_iter


@dataclass
class QPSolution:
    x: Array | None
    status: str  # "solved" or a failure reason


class QPBackend:
    name = "base"
    rebuilds: int = 0

    def solve(self, Hd: Array, c: Array, A: RowMatrix, lo: Array, hi: Array, vlo: Array,
              vhi: Array) -> QPSolution:
        """min 1/2 v' diag(Hd) v + c'v  s.t.  vlo <= v <= vhi,  lo <= A v <= hi  (Hd > 0)."""
        raise NotImplementedError


@dataclass
class DaqpBackend(QPBackend):
    """daqp on dense sub-problems; larger QPs by constraint generation over independent groups."""

    primal_tol: float = 1e-10
    dense_below: int = 120
    """QPs with at most this many variables are solved in one dense call (below about 130 variables one
    dense solve beat the working set in crowd steps measured here, above it the working set won: 2x at
    266 variables)."""
    add_tol: float = 1e-11
    """A row joins the working set when violated by more than ``add_tol (1 + |bound|)``."""
    group_tol: float = 1e-12
    """Feasibility tolerance (relative, ``(1 + |bound|)``) of the working set's group solves."""
    group_max_iter: int = 100_000
    """Active-set iterations per group before it counts as failed (never reached in the tests)."""
    name: str = "daqp"
    rebuilds: int = 0
    last_rounds: int = field(default=0, repr=False)
    """Working-set rounds of the last solve (0: solved whole or unconstrained)."""
    last_groups: int = field(default=0, repr=False)
    """Groups in the last working set, and the variables of the largest (``last_largest``)."""
    last_largest: int = field(default=0, repr=False)
    _H: Any = field(default=None, repr=False)
    _H_key: bytes = field(default=b"", repr=False)

    def _dense(self, Hd: Array, c: Array, C: Array, lo: Array, hi: Array, vlo: Array, vhi: Array) -> QPSolution:
        import daqp

        # daqp reads the first len(v) bounds as simple bounds on v
        key = Hd.tobytes()
        if self._H_key != key:  # the cost's Hessian rarely changes between calls
            self._H, self._H_key = np.diag(Hd), key
        x, _fval, flag, _info = daqp.solve(
            self._H, np.ascontiguousarray(c), np.ascontiguousarray(C),
            np.concatenate([vhi, hi]), np.concatenate([vlo, lo]), primal_tol=self.primal_tol,
        )
        if flag not in (1, 2):  # 1 optimal, 2 soft-optimal
            return QPSolution(None, f"daqp exit flag {flag}")
        x = np.asarray(x, dtype=np.float64)
        if not np.all(np.isfinite(x)):
            return QPSolution(None, "daqp returned non-finite values")
        return QPSolution(x, "solved")

    def solve(self, Hd: Array, c: Array, A: RowMatrix, lo: Array, hi: Array, vlo: Array,
              vhi: Array) -> QPSolution:
        n_var = Hd.shape[0]
        self.last_rounds = self.last_groups = self.last_largest = 0
        if not np.all(vlo <= vhi):  # also NaN bounds
            return QPSolution(None, "infeasible (an empty or undefined variable bound)")
        if n_var <= self.dense_below and A.shape[0] > 0:
            return self._dense(Hd, c, A.toarray(), lo, hi, vlo, vhi)
        v = np.clip(-c / Hd, vlo, vhi)
        in_set = np.zeros(A.shape[0], np.bool_)
        while True:
            added = mark_violated(A.indptr, A.indices, A.data, v, lo, hi, self.add_tol, in_set)
            if added == -1:
                return QPSolution(None, "infeasible (a constraint row with no variable in it)")
            if added < 0:
                return QPSolution(None, "non-finite constraint data")
            if added == 0:
                return QPSolution(v, "solved")
            self.last_rounds += 1
            rows = np.flatnonzero(in_set)
            var_ptr, vars_, row_ptr, grows, blk_ptr, blk = split_components(A.indptr, A.indices, A.data, rows,
                                                                             n_var)
            self.last_groups = var_ptr.shape[0] - 1
            self.last_largest = int(np.max(np.diff(var_ptr), initial=0))
            failed = solve_groups(Hd, c, lo, hi, vlo, vhi, var_ptr, vars_, row_ptr, grows, blk_ptr, blk,
                                  self.group_tol, self.group_max_iter, v)
            if failed >= 0:
                return QPSolution(None, f"group {failed} of the working set: infeasible or not converged")


@dataclass
class GoldfarbIdnaniBackend(DaqpBackend):
    """:class:`DaqpBackend`'s method with the compiled dual active-set solver of Goldfarb and Idnani
    (:func:`shields._dense_qp.dense_qp`) for the dense QPs as for the working set's groups: no call leaves
    compiled code. The default: the filter runs its stages in one compiled call with this solver
    (:mod:`shields._stages`), for one world as for a batch of worlds, so that the two agree bit for bit."""

    primal_tol: float = 1e-12
    """Feasibility tolerance (relative, ``(1 + |bound|)``) of the dense solves (the working set's group
    solves use ``group_tol``)."""
    name: str = "goldfarb_idnani"

    def _dense(self, Hd: Array, c: Array, C: Array, lo: Array, hi: Array, vlo: Array, vhi: Array) -> QPSolution:
        x0 = np.clip(-c / Hd, vlo, vhi)  # the compiled stages' shortcut: the box-clipped minimiser, if feasible
        s = C @ x0
        if np.all((lo <= s) & (s <= hi)):
            return QPSolution(x0, "solved")
        x = np.empty(Hd.shape[0])
        lam = np.empty(Hd.shape[0] + C.shape[0])
        st = dense_qp(np.ascontiguousarray(Hd, dtype=np.float64), np.ascontiguousarray(c, dtype=np.float64),
                      np.ascontiguousarray(C, dtype=np.float64), np.ascontiguousarray(lo, dtype=np.float64),
                      np.ascontiguousarray(hi, dtype=np.float64), np.ascontiguousarray(vlo, dtype=np.float64),
                      np.ascontiguousarray(vhi, dtype=np.float64), x, lam, float(self.primal_tol),
                      int(self.group_max_iter))
        if st != OK:
            return QPSolution(None, "goldfarb_idnani: infeasible" if st == INFEASIBLE else
                              "goldfarb_idnani: iteration limit reached")
        return QPSolution(x, "solved")


@dataclass
class OsqpBackend(QPBackend):
    """OSQP on the whole sparse QP, set up once per sparsity pattern and updated in place afterwards."""

    eps: float = 1e-9
    max_iter: int = 20000
    name: str = "osqp"
    rebuilds: int = 0
    _solver: Any = field(default=None, repr=False)
    _pattern: tuple[tuple[int, int], bytes, bytes] | None = field(default=None, repr=False)

    def __getstate__(self) -> dict[str, Any]:
        d = dict(self.__dict__)
        d["_solver"], d["_pattern"] = None, None
        return d

    def solve(self, Hd: Array, c: Array, A: RowMatrix, lo: Array, hi: Array, vlo: Array,
              vhi: Array) -> QPSolution:
        import osqp
        import scipy.sparse as sp

        n = Hd.shape[0]
        R = A.shape[0]
        # [I; A] in compressed-column form, with every structural entry kept (sorted, no duplicates summed
        # away), so that the pattern is a function of the rows only
        eye = sp.identity(n, format="csr")
        M = sp.vstack([eye, sp.csr_matrix((A.data, A.indices, A.indptr), shape=(R, n))], format="csc")
        M.sort_indices()
        P = sp.diags(Hd, format="csc")
        lo_ = np.maximum(np.concatenate([vlo, lo]), -1e20)
        hi_ = np.minimum(np.concatenate([vhi, hi]), 1e20)
        pattern = (M.shape, M.indptr.tobytes(), M.indices.tobytes())
        sink = io.StringIO()
        with contextlib.redirect_stdout(sink), _quiet_fd():
            if self._solver is None or pattern != self._pattern:
                solver = osqp.OSQP()
                solver.setup(P, c, M, lo_, hi_, verbose=False, eps_abs=self.eps, eps_rel=self.eps,
                             polishing=True, max_iter=self.max_iter)
                self._solver, self._pattern = solver, pattern
                self.rebuilds += 1
            else:
                self._solver.update(q=c, l=lo_, u=hi_, Px=np.asarray(Hd, dtype=np.float64), Ax=M.data)
            res = self._solver.solve(raise_error=False)
            if _MAX_ITER in str(res.info.status):
                res = self._solver.solve(raise_error=False)  # on from its last iterate (warm start)
        status = str(res.info.status)
        if status not in ("solved", "solved inaccurate") and _MAX_ITER not in status:
            return QPSolution(None, f"osqp {status}")
        x = np.asarray(res.x, dtype=np.float64)
        if not np.all(np.isfinite(x)):
            return QPSolution(None, "osqp returned non-finite values")
        return QPSolution(x, "solved" if status == "solved" else f"osqp {status} (not converged: checked by the filter)")


@contextlib.contextmanager
def _quiet_fd():  # OSQP prints "Polishing not needed" from C even with verbose=False
    try:
        fd = os.dup(1)
    except OSError:
        yield
        return
    try:
        with open(os.devnull, "w") as null:
            os.dup2(null.fileno(), 1)
            yield
    finally:
        os.dup2(fd, 1)
        os.close(fd)


BACKENDS = {"goldfarb_idnani": GoldfarbIdnaniBackend, "daqp": DaqpBackend, "osqp": OsqpBackend}


def make_backend(name: str) -> QPBackend:
    if name not in BACKENDS:
        raise ValueError(f"backend: unknown QP backend {name!r}; valid: {sorted(BACKENDS)}")
    return BACKENDS[name]()
