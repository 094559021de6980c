"""Small dense QP back-ends behind one interface:
``min 1/2 v'Hv + c'v  s.t.  vlo <= v <= vhi, lo <= C v <= hi``.

``DaqpBackend`` (default; dual active set, exact multipliers, no set-up cost) and ``OsqpBackend``
(one solver per problem shape, set up once and then ``update()``-d; a set-up -- counted in
``rebuilds`` -- happens only for a shape not seen before; tight tolerances and polishing since its default tolerance left inputs ~1e-3 off).
Both are created lazily and hold no unpicklable state until the first solve, and drop it on pickling.
"""

from __future__ import annotations

import contextlib
import io
import os
from dataclasses import dataclass, field
from typing import Any

import numpy as np
from numpy.typing import NDArray

Array = NDArray[np.float64]


@dataclass
class QPSolution:
    x: Array | None
    status: str  # "solved" or a failure reason


class QPBackend:
    name = "base"
    rebuilds: int = 0

    def solve(self, H: Array, c: Array, C: Array, lo: Array, hi: Array, vlo: Array, vhi: Array) -> QPSolution:
        """min 1/2 v'Hv + c'v  s.t.  vlo <= v <= vhi,  lo <= C v <= hi."""
        raise NotImplementedError


@dataclass
class DaqpBackend(QPBackend):
    """daqp's dense dual active-set solver (exact to its primal tolerance)."""

    primal_tol: float = 1e-10
    name: str = "daqp"
    rebuilds: int = 0

    def solve(self, H: Array, c: Array, C: Array, lo: Array, hi: Array, vlo: Array, vhi: Array) -> QPSolution:
        import daqp

        # daqp reads the first len(v) bounds as simple bounds on v
        x, _fval, flag, _info = daqp.solve(
            np.ascontiguousarray(H), np.ascontiguousarray(c), np.ascontiguousarray(C),
            np.concatenate([vhi, hi]), np.concatenate([vlo, lo]), primal_tol=self.primal_tol,
        )
        if flag not in (1, 2):  # 1 optimal, 2 soft-optimal
            return QPSolution(None, f"daqp exit flag {flag}")
        x = np.asarray(x, dtype=np.float64)
        if not np.all(np.isfinite(x)):
            return QPSolution(None, "daqp returned non-finite values")
        return QPSolution(x, "solved")


@dataclass
class OsqpBackend(QPBackend):
    """OSQP, set up once per problem shape and updated in place afterwards."""

    eps: float = 1e-9
    name: str = "osqp"
    rebuilds: int = 0
    _solvers: dict[tuple[int, int], Any] = field(default_factory=dict, repr=False)

    def __getstate__(self) -> dict[str, Any]:
        d = dict(self.__dict__)
        d["_solvers"] = {}
        return d

    def solve(self, H: Array, c: Array, C: Array, lo: Array, hi: Array, vlo: Array, vhi: Array) -> QPSolution:
        import osqp
        import scipy.sparse as sp

        C = np.vstack([np.eye(H.shape[0]), C])
        lo = np.concatenate([vlo, lo])
        hi = np.concatenate([vhi, hi])
        n, m = H.shape[0], C.shape[0]
        # dense patterns (every entry stored) so that the sparsity never changes for a given shape
        Pd = sp.csc_matrix(np.triu(np.ones((n, n))))
        Ad = sp.csc_matrix(np.ones((m, n)))
        Hu = np.triu(H)
        Px = Hu.T[np.triu(np.ones((n, n))).T.astype(bool)]  # column-major upper triangle
        Ax = C.T.reshape(-1)  # column-major dense
        lo_ = np.maximum(lo, -1e20)
        hi_ = np.minimum(hi, 1e20)
        sink = io.StringIO()
        with contextlib.redirect_stdout(sink), _quiet_fd():
            solver = self._solvers.get((n, m))
            if solver is None:
                solver = osqp.OSQP()
                P0 = Pd.copy()
                P0.data = Px.copy()
                A0 = Ad.copy()
                A0.data = Ax.copy()
                solver.setup(P0, c, A0, lo_, hi_, verbose=False, eps_abs=self.eps, eps_rel=self.eps,
                             polishing=True, max_iter=20000)
                self._solvers[(n, m)] = solver
                self.rebuilds += 1
            else:
                solver.update(q=c, l=lo_, u=hi_, Px=Px, Ax=Ax)
            res = solver.solve(raise_error=False)
        status = str(res.info.status)
        if "solved" not in status or "inaccurate" in status:
            return QPSolution(None, f"osqp {status}")
        x = np.asarray(res.x, dtype=np.float64)
        if not np.all(np.isfinite(x)):
            return QPSolution(None, "osqp returned non-finite values")
        return QPSolution(x, "solved")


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


BACKENDS = {"daqp": DaqpBackend, "osqp": OsqpBackend}


def make_backend(name: str) -> QPBackend:
    if name not in BACKENDS:
        raise ValueError(f"backend: unknown QP backend {name!r}; valid: {sorted(BACKENDS)}")
    return BACKENDS[name]()
