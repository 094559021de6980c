"""The NCBF safety filter: one centralised QP over all agents (paper Rem. 6).

``NCBFFilter.certify(poses, u_nominal) -> (u_safe, report)`` works without an environment. Per step:

1. broad phase: agent-agent and agent-obstacle pairs whose bounding discs are within the enforcement
   radius ``radius`` (Sec. VIII-C.1) enter the QP;
2. one batched call of the exact distance core gives h, the multipliers and the witness sets;
3. a :class:`~shields.formulations.Formulation` turns each pair into linear constraints on the stacked
   inputs (and its own auxiliary variables) that enforce ``h_dot >= -alpha(h - margin)`` (Rem. 5);
4. the QP ``min ||u - u_nom||^2`` subject to those rows and ``u in U`` is solved; the returned u is
   re-checked against its constraints. If the QP is infeasible, the solver fails or the check fails,
   the known-safe input ``u = 0`` is applied (for the driftless models here ``x_dot = 0``, so no pair
   gets closer), flagged in the report and counted.

Enforcement radius: a pair outside ``radius`` is unconstrained for one step, during which its gap can
shrink by at most ``dt * (v_i + v_j + r_i |w_i| + r_j |w_j|)``. Choose ``radius`` at least that bound
for the fastest pair (plus the margin): then a pair enters the QP before it can reach ``h = margin``.
``NCBFFilter.min_safe_radius(dt)`` computes it from the agents' input bounds.

Pairs already intersecting (``h = 0``) cannot be constrained through h (its gradient vanishes); they are
reported (``report.colliding``) and left out of the QP, so the others stay enforced.

Non-finite nominal inputs are rejected with ``ValueError`` naming the agent (the caller's bug should not
be hidden); out-of-bound finite nominal inputs are fine -- the QP projects them into U.
"""

from __future__ import annotations

import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np
from numpy.typing import ArrayLike, NDArray

from convex_nav.distance import BatchResult, DistanceBatch
from convex_nav.geometry import ConvexPolygon, Shape
from shields._assembly import envelope_step, pairs_within
from shields._sparse import RowMatrix, max_violation
from shields.formulations import (
    FORMULATIONS,
    Blocks,
    EnvelopeFormulation,
    Formulation,
    PairContext,
    make_formulation,
    min_over_rows,
)
from shields.qp import QPBackend, make_backend

Array = NDArray[np.float64]

__all__ = ["NCBFFilter", "ShieldConfig", "ShieldReport"]


@dataclass(frozen=True)
class ShieldConfig:
    """Parameters of the NCBF filter."""

    alpha: float = 1.0
    """Gain of the linear class-K function alpha(h - margin) (eq. (7), Rem. 5)."""
    margin: float = 0.1
    """epsilon_1^2 of Rem. 5 in m^2: the filter keeps h above it."""
    radius: float = 6.0
    """Enforcement radius R (m) between bounding discs (Sec. VIII-C.1)."""
    formulation: str = "envelope"
    """'envelope' (value-function gradient), 'paper' ((35) for polygon pairs, (16)/(23) otherwise)."""
    backend: str = "daqp"
    """QP back-end: 'daqp' (default; dense solves of the interacting groups, see :mod:`shields.qp`) or
    'osqp' (the whole sparse QP, set up once per sparsity pattern)."""
    eps: float = 1e-3
    """epsilon of the almost-active sets (22) and of (35d)."""
    big_m: float = 1e3
    """M of (23h) / (35e)."""
    check_tol: float = 1e-7
    """Tolerance of the post-solve check of every constraint."""
    lookahead: float = 0.5
    """Polygon pairs: vertex-edge pieces within distance + lookahead (m) get rows of their own; set it to at
    least the closing distance of a pair within one control period (the wrappers use that bound)."""
    timings: bool = False
    """Record wall-clock timings in the report (off by default: reports stay deterministic)."""

    def __post_init__(self) -> None:
        for name in ("alpha", "radius", "eps", "big_m", "check_tol"):
            v = getattr(self, name)
            if not isinstance(v, (int, float)) or not np.isfinite(v) or v <= 0:
                raise ValueError(f"{name}: must be a positive finite number, got {v!r}")
        if not isinstance(self.lookahead, (int, float)) or not np.isfinite(self.lookahead) or self.lookahead < 0:
            raise ValueError(f"lookahead: must be a finite number >= 0, got {self.lookahead!r}")
        if not isinstance(self.margin, (int, float)) or not np.isfinite(self.margin) or self.margin < 0:
            raise ValueError(f"margin: must be a finite number >= 0, got {self.margin!r}")
        if self.formulation not in FORMULATIONS:
            raise ValueError(f"formulation: unknown {self.formulation!r}; valid: {sorted(FORMULATIONS)}")
        make_backend(self.backend)  # validates the name


@dataclass(frozen=True)
class ShieldReport:
    """What one ``certify`` call did. Arrays are per agent unless said otherwise."""

    status: str
    """'solved', 'unconstrained' (no pair in range), or 'fallback: <reason>'."""
    fallback: bool
    intervened: NDArray[np.bool_]
    correction: Array
    """||u_safe - u_nominal|| per agent (physical units)."""
    h_min: Array
    """Smallest h of each agent over all its pairs (robots and obstacles; inf if none in range)."""
    colliding: bool
    """Some pair was already intersecting at this state."""
    num_pairs: int
    num_rows: int
    rebuilds: int
    """Solver set-ups so far (OSQP: one per new sparsity pattern; daqp needs none)."""
    pair_h: Array = field(repr=False)
    """h per enforced pair (in the order of ``pairs``)."""
    pairs: NDArray[np.int64] = field(repr=False)
    """Enforced pairs as indices into agents + obstacles (obstacle k has index n_agents + k)."""
    predicted_hdot: Array = field(repr=False)
    """The lower bound on h_dot the QP enforced per pair, at the returned input."""
    timings: dict[str, float] | None = None


class NCBFFilter:
    """NCBF-QP filter over agents with shapes and control-affine dynamics among static polygons."""

    def __init__(self, shapes: Sequence[Shape], dynamics: Sequence[Any],
                 obstacles: Sequence[ConvexPolygon] = (), obstacle_poses: ArrayLike | None = None,
                 config: ShieldConfig | None = None, agent_names: Sequence[str] | None = None,
                 alpha_fn: Callable[[Array], Array] | None = None):
        self.config = config or ShieldConfig()
        self.shapes = tuple(shapes)
        self.dynamics = tuple(dynamics)
        n = len(self.shapes)
        if n == 0:
            raise ValueError("shapes: at least one agent is needed")
        if len(self.dynamics) != n:
            raise ValueError(f"dynamics: expected {n} models (one per shape), got {len(self.dynamics)}")
        self.obstacles = tuple(obstacles)
        m = len(self.obstacles)
        if obstacle_poses is None:
            op = np.zeros((m, 3))
        else:
            op = np.asarray(obstacle_poses, dtype=np.float64).reshape(-1, 3) if m else np.zeros((0, 3))
        if op.shape != (m, 3) or not np.all(np.isfinite(op)):
            raise ValueError(f"obstacle_poses: expected a finite array of shape ({m}, 3)")
        self.obstacle_poses = op
        self.names = tuple(agent_names) if agent_names is not None else tuple(f"agent_{i}" for i in range(n))
        self.n = n
        self.m_dims = np.array([d.input_dim for d in self.dynamics], dtype=np.int64)
        self.m_max = int(self.m_dims.max())
        self.u_offsets = np.concatenate([[0], np.cumsum(self.m_dims)]).astype(np.int64)
        self.n_u = int(self.u_offsets[-1])
        self.u_low = np.concatenate([np.asarray(d.u_low, float) for d in self.dynamics])
        self.u_high = np.concatenate([np.asarray(d.u_high, float) for d in self.dynamics])
        self._Hd = np.full(self.n_u, 2.0)  # the cost ||u - u_nom||^2 = 1/2 u' (2 I) u - 2 u_nom' u + const
        self.radii = np.array([s.bounding_radius for s in self.shapes] + [o.bounding_radius for o in self.obstacles])
        self._batch = DistanceBatch(list(self.shapes) + list(self.obstacles))
        self._all_poses = np.zeros((n + m, 3))
        self._all_poses[n:] = op
        self._formulation: Formulation = make_formulation(self.config.formulation, self)
        self._alpha_fn = alpha_fn
        self._fused = isinstance(self._formulation, EnvelopeFormulation) and alpha_fn is None
        self._backend: QPBackend | None = None
        # groups of agents sharing a dynamics model, for batched f and g
        groups: dict[Any, list[int]] = {}
        for i, d in enumerate(self.dynamics):
            groups.setdefault(d, []).append(i)
        self._groups: list[tuple[Any, Any]] = []
        for d, ix in groups.items():
            contiguous = ix == list(range(ix[0], ix[0] + len(ix)))
            self._groups.append((d, slice(ix[0], ix[0] + len(ix)) if contiguous else np.array(ix, dtype=np.int64)))
        self._warm = np.zeros((n + m, n + m, 2))
        self._mask = np.arange(self.m_max)[None, :] < self.m_dims[:, None]
        self.fallback_count = 0
        self.steps = 0
        iu, ju = np.triu_indices(n, 1)
        self._aa_pairs = np.stack([iu, ju], axis=1).astype(np.int64)
        ia, ko = np.meshgrid(np.arange(n), np.arange(m), indexing="ij")
        self._ao_pairs = np.stack([ia.ravel(), n + ko.ravel()], axis=1).astype(np.int64)
        self._cand = np.ascontiguousarray(np.concatenate([self._aa_pairs, self._ao_pairs]), dtype=np.int64)
        self._F = np.zeros((n, 3))
        self._G = np.zeros((n, 3, self.m_max))
        # models whose f and g do not depend on the pose are evaluated once, here
        origin = np.zeros((n, 3))
        for d, ix in self._groups:
            if d.pose_independent:
                self._F[ix] = d.f_batch(origin[ix])
                self._G[ix, :, : d.input_dim] = d.g_batch(origin[ix])
        self._pose_groups = [(d, ix) for d, ix in self._groups if not d.pose_independent]

    # ------------------------------------------------------------------------------------------
    def __getstate__(self) -> dict[str, Any]:
        d = dict(self.__dict__)
        d["_backend"] = None  # solvers are rebuilt lazily after unpickling
        return d

    @property
    def backend(self) -> QPBackend:
        if self._backend is None:
            self._backend = make_backend(self.config.backend)
        return self._backend

    def alpha(self, x: Array) -> Array:
        """The class-K function applied to h - margin (linear by default)."""
        if self._alpha_fn is not None:
            return np.asarray(self._alpha_fn(x), dtype=np.float64)
        return self.config.alpha * x

    def min_safe_radius(self, dt: float) -> float:
        """Enforcement radius so that no pair can go from outside it to h <= margin in one step."""
        speed = []
        for d, s in zip(self.dynamics, self.shapes):
            lim = np.maximum(np.abs(d.u_low), np.abs(d.u_high))
            v = float(np.linalg.norm(lim[:-1]))
            w = float(lim[-1])
            speed.append(v + w * s.bounding_radius)
        top = sorted(speed)[-2:] if len(speed) > 1 else speed + [0.0]
        return dt * float(sum(top)) + float(np.sqrt(self.config.margin))

    # ------------------------------------------------------------------------------------------
    def _check(self, poses: ArrayLike, u_nominal: ArrayLike) -> tuple[Array, Array]:
        if (isinstance(poses, np.ndarray) and isinstance(u_nominal, np.ndarray) and poses.shape == (self.n, 3)
                and u_nominal.shape == (self.n, self.m_max) and poses.dtype == np.float64
                and u_nominal.dtype == np.float64 and np.isfinite(poses).all()
                and np.isfinite(u_nominal[self._mask]).all()):
            return poses, u_nominal  # fast path: well-formed input (the checks below name the culprit)
        X = np.asarray(poses, dtype=np.float64)
        if X.shape != (self.n, 3):
            raise ValueError(f"state: expected poses of shape ({self.n}, 3), got {X.shape}")
        bad = ~np.all(np.isfinite(X), axis=1)
        if bad.any():
            raise ValueError(f"state: non-finite pose for agent {self.names[int(np.argmax(bad))]!r}")
        if isinstance(u_nominal, dict):
            missing = [a for a in self.names if a not in u_nominal]
            extra = [a for a in u_nominal if a not in self.names]
            if missing or extra:
                raise ValueError(f"u_nominal: missing agents {missing}, unknown agents {extra}")
            rows = []
            for i, a in enumerate(self.names):
                ui = np.asarray(u_nominal[a], dtype=np.float64).reshape(-1)
                if ui.shape[0] < self.m_dims[i]:
                    raise ValueError(f"u_nominal: agent {a!r} needs {self.m_dims[i]} inputs, got {ui.shape[0]}")
                rows.append(np.pad(ui[: self.m_dims[i]], (0, self.m_max - self.m_dims[i])))
            U = np.stack(rows)
        else:
            U = np.asarray(u_nominal, dtype=np.float64)
            if U.shape != (self.n, self.m_max):
                raise ValueError(f"u_nominal: expected shape ({self.n}, {self.m_max}) (padded), got {U.shape}")
        bad = ~np.all(np.isfinite(U) | ~self._mask, axis=1)
        if bad.any():
            raise ValueError(f"u_nominal: non-finite input for agent {self.names[int(np.argmax(bad))]!r}")
        return X, U

    def _stack(self, U: Array) -> Array:
        return U[self._mask]

    def _unstack(self, u: Array) -> Array:
        out = np.zeros((self.n, self.m_max))
        out[self._mask] = u
        return out

    def _solve_qp(self, Hd: Array, c: Array, C: Array | RowMatrix, lo: Array, hi: Array, vlo: Array,
                  vhi: Array) -> tuple[Array | None, str]:
        """The (diagonal-cost) QP through the back-end; variables in no row are clipped to their bounds
        (see :mod:`shields.qp` for how a large QP is split into the groups that interact)."""
        A = C if isinstance(C, RowMatrix) else RowMatrix.from_dense(C)
        if A.shape[0] == 0:
            return np.clip(-c / Hd, vlo, vhi), "solved"
        sol = self.backend.solve(Hd, c, A, lo, hi, vlo, vhi)
        return sol.x, sol.status

    def candidate_pairs(self, X: Array) -> NDArray[np.int64]:
        """Pairs (agent-agent, agent-obstacle) whose bounding discs are within ``radius``."""
        P = self._all_poses
        P[: self.n] = X
        return pairs_within(self._cand, P, self.radii, float(self.config.radius))

    def distances(self, X: Array, pairs: NDArray[np.int64]) -> BatchResult:
        P = self._all_poses
        P[: self.n] = X
        warm = self._warm[pairs[:, 0], pairs[:, 1]]
        res = self._batch.compute(P, pairs, warm_start=warm, validate=False, lookahead=self.config.lookahead)
        return res

    def drift_and_input(self, X: Array) -> tuple[Array, Array]:
        """f (n, 3) and g (n, 3, m_max) (zero-padded) at the poses X."""
        F, G = self._F, self._G
        for d, ix in self._pose_groups:
            F[ix] = d.f_batch(X[ix])
            G[ix, :, : d.input_dim] = d.g_batch(X[ix])
        return F, G

    # ------------------------------------------------------------------------------------------
    def certify(self, state: ArrayLike, u_nominal: ArrayLike) -> tuple[Array, ShieldReport]:
        """Project ``u_nominal`` (n, m_max) padded physical inputs -- or a dict agent -> input -- onto
        the NCBF-safe set at poses ``state`` (n, 3). Returns the safe inputs (n, m_max) and a report."""
        X, U = self._check(state, u_nominal)
        cfg = self.config
        t0 = time.perf_counter() if cfg.timings else 0.0
        self.steps += 1
        u_nom = self._stack(U)
        if self._fused:
            # envelope formulation, linear alpha: broad phase, distances and rows in one compiled call
            F, G = self.drift_and_input(X)
            P = self._all_poses
            P[: self.n] = X
            b = self._batch
            (pairs, out, _la, _lb, _ca, _cb, h_min, colliding, keep, indptr, indices, data, lo, drift,
             starts) = envelope_step(self._cand, P, self.radii, float(cfg.radius), b.kinds, b.counts, b.rows,
                                     self._warm, float(cfg.lookahead), float(cfg.margin), float(cfg.alpha), F, G,
                                     self.u_offsets, self.m_dims, self.n)
            C = RowMatrix(indptr, indices, data, self.n_u)
            t1 = t2 = time.perf_counter() if cfg.timings else 0.0
            h = out[:, 1]  # convex_nav._kernels.O_H
            if pairs.shape[0] == 0:
                return self._unconstrained(U, u_nom, h_min, pairs, t0)
            blocks = Blocks(C=C, lo=lo, hi=np.full(C.shape[0], np.inf),
                            predicted_hdot=min_over_rows(C, drift, starts, self.n_u))
        else:
            pairs = self.candidate_pairs(X)
            h_min = np.full(self.n, np.inf)
            if pairs.shape[0] == 0:
                return self._unconstrained(U, u_nom, h_min, pairs, t0)
            res = self.distances(X, pairs)
            t1 = time.perf_counter() if cfg.timings else 0.0
            h = res.h.copy()
            inter = res.intersecting.copy()
            np.minimum.at(h_min, pairs[:, 0], h)
            ag = pairs[:, 1] < self.n
            np.minimum.at(h_min, pairs[ag, 1], h[ag])
            ok = ~inter
            self._warm[pairs[ok, 0], pairs[ok, 1]] = res.direction[ok]
            colliding = bool(inter.any())
            keep = np.flatnonzero(~inter)
            F, G = self.drift_and_input(X)
            ctx = PairContext(self, X, F, G, pairs, res, keep)
            blocks = self._formulation.build(ctx)
            t2 = time.perf_counter() if cfg.timings else 0.0
        n_var = self.n_u + blocks.n_aux
        if blocks.n_aux:
            c = np.concatenate([-2.0 * u_nom, np.zeros(blocks.n_aux)])
            Hd = np.concatenate([self._Hd, np.full(blocks.n_aux, 2.0 * blocks.aux_weight)])
        else:
            c, Hd = -2.0 * u_nom, self._Hd
        C = blocks.C if isinstance(blocks.C, RowMatrix) else RowMatrix.from_dense(blocks.C)
        # disjunctive constraints (the (23g) branches of shields.paper): solve every variant of the bounds,
        # keep the checked solution of least cost
        variants = blocks.branches or [(blocks.aux_lo, blocks.aux_hi, blocks.lo, blocks.hi)]
        best: tuple[float, Array] | None = None
        status = "no branch"
        for aux_lo, aux_hi, lo, hi in variants:
            if blocks.n_aux:
                vlo = np.concatenate([self.u_low, aux_lo])
                vhi = np.concatenate([self.u_high, aux_hi])
            else:
                vlo, vhi = self.u_low, self.u_high
            vb, st = self._solve_qp(Hd, c, C, lo, hi, vlo, vhi)
            if vb is None:
                status = f"fallback: {st}"
                continue
            viol, scale = max_violation(C.indptr, C.indices, C.data, vb, lo, hi, vlo, vhi)
            if not viol <= cfg.check_tol * scale:  # also catches NaN
                status = f"fallback: constraint check failed by {viol:.2e}"
                continue
            cost = float(0.5 * Hd @ (vb * vb) + c @ vb) if len(variants) > 1 else 0.0
            if best is None or cost < best[0]:
                best = (cost, vb)
        t3 = time.perf_counter() if cfg.timings else 0.0
        v = best[1] if best is not None else None
        fallback = v is None
        if not fallback:
            status = "solved"
        if fallback or v is None:
            self.fallback_count += 1
            v = np.zeros(n_var)
            v[: self.n_u] = np.clip(np.zeros(self.n_u), self.u_low, self.u_high)
        u = v[: self.n_u].copy()
        pred = blocks.predicted_hdot(v) if blocks.predicted_hdot is not None else np.zeros(len(keep))
        timings = {"distance_s": t1 - t0, "assembly_s": t2 - t1, "qp_s": t3 - t2} if cfg.timings else {}
        return self._finish(U, u, status, fallback, colliding, h_min, pairs, h, pred, blocks.C.shape[0], t0, timings)

    def _unconstrained(self, U: Array, u_nom: Array, h_min: Array, pairs: NDArray[np.int64],
                       t0: float) -> tuple[Array, ShieldReport]:
        u = np.clip(u_nom, self.u_low, self.u_high)
        zero = {"distance_s": 0.0, "assembly_s": 0.0, "qp_s": 0.0}
        return self._finish(U, u, "unconstrained", False, False, h_min, pairs, np.zeros(0), np.zeros(0), 0, t0, zero)

    def _finish(self, U: Array, u: Array, status: str, fallback: bool, colliding: bool, h_min: Array,
                pairs: NDArray[np.int64], h: Array, pred: Array, rows: int, t0: float,
                timings: dict[str, float]) -> tuple[Array, ShieldReport]:
        u_safe = self._unstack(u)
        corr = np.linalg.norm(u_safe - U * self._mask, axis=1)
        if self.config.timings:
            timings = dict(timings)
            timings["total_s"] = time.perf_counter() - t0
        rep = ShieldReport(
            status=status, fallback=fallback, intervened=corr > 1e-9, correction=corr, h_min=h_min,
            colliding=colliding, num_pairs=int(pairs.shape[0]), num_rows=int(rows),
            rebuilds=int(self._backend.rebuilds if self._backend is not None else 0),
            pair_h=h, pairs=pairs, predicted_hdot=pred, timings=timings if self.config.timings else None,
        )
        return u_safe, rep
