"""Many independent worlds certified together: the shield of :mod:`convex_nav.vector_env`.

``FilterBatch(filters).certify(states, u_nominal) -> (u_safe, report)`` runs, for B worlds at once, exactly
what :meth:`shields.ncbf.NCBFFilter.certify` runs for each (world ``w`` is ``filters[w]``): the same
validation, the same formulation step and the same QP stages (tightening, check, relaxed QP, per-group
fallback), so world ``w`` gets bit for bit the safe input ``filters[w].certify(states[w], u_nominal[w])``
would give. What is batched:

* f and g of every pose-dependent model: one call per model over all worlds
  (:func:`shields.ncbf.fill_drift_and_input`);
* the formulation step: for the default sampled formulation ONE compiled call computes every world's broad
  phase, distances and rows (:meth:`shields.formulations.Formulation.rows_batch`,
  :func:`shields._sampled.sampled_step_batch`); the others run world by world (``step_batch``);
* the QP stages: with the default backend and the sampled formulation, ONE compiled call runs every world's
  stages (:func:`shields._stages.certify_worlds`, the kernel ``NCBFFilter.solve_rows`` runs on its one
  world), then the recovery stage of the rare world that needs it in Python; otherwise each world with rows
  goes through its filter's ``solve_rows``. Worlds without a pair in range are projected onto the input box
  in one vectorised step, as ``certify`` does for each.

The batch owns the worlds' warm starts end to end in one store (:class:`shields._warm.WarmStarts`; each
filter reads and writes its world of it), so calling ``filters[w].certify`` directly continues from the
same state.

The filters must share agents (shapes, dynamics), configuration and enforcement radius; obstacles may
differ between worlds (their number too). ``replace(w, filter)`` swaps in a new world (a reset with new
obstacles); ``filters[w].reset()`` forgets an episode in place.
"""

from __future__ import annotations

import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np
from numpy.typing import ArrayLike, NDArray

from shields._stacking import stack, unstack
from shields._stages import FALLBACK, RELAXED, SOLVED, certify_worlds
from shields._warm import WarmStarts
from shields.formulations import BatchRows, StepRows
from shields.qp import GoldfarbIdnaniBackend
from shields.ncbf import NCBFFilter, correction, fill_drift_and_input, positive_weights

Array = NDArray[np.float64]

__all__ = ["BatchReport", "FilterBatch"]

_STATUS = {-1: "unconstrained", SOLVED: "solved", RELAXED: "relaxed", FALLBACK: "fallback"}
"""A world's status by its code from the compiled stages (relaxed and fallback worlds get their full text)."""


class PerWorld(Sequence[Any]):
    """Arrays of all worlds end to end, read per world: item ``w`` is ``data[ptr[w]:ptr[w + 1]]`` (minus
    ``offset[w]``: global body indices made the world's own), made when asked for (a batch's report has
    these for every world, a caller reads a few)."""

    __slots__ = ("_data", "_ptr", "_offset")

    def __init__(self, data: NDArray[Any], ptr: NDArray[np.int64], offset: NDArray[np.int64] | None = None):
        self._data, self._ptr, self._offset = data, ptr, offset

    def __len__(self) -> int:
        return self._ptr.shape[0] - 1

    def __getitem__(self, w: Any) -> Any:
        if isinstance(w, slice):
            return tuple(self[k] for k in range(len(self))[w])
        B = len(self)
        k = int(w)
        if not -B <= k < B:
            raise IndexError(f"world index {w} out of range for {B} worlds")
        k %= B
        part = self._data[self._ptr[k]: self._ptr[k + 1]]
        return part if self._offset is None else part - self._offset[k]

    def __repr__(self) -> str:
        return f"PerWorld({list(self)!r})"


@dataclass(frozen=True)
class BatchReport:
    """What one :meth:`FilterBatch.certify` call did, per world (axis 0) and agent (axis 1): the per-world
    fields of :class:`shields.ncbf.ShieldReport` stacked."""

    status: tuple[str, ...]
    """Per world: 'solved', 'relaxed', 'recovering', 'unconstrained' or 'fallback: <reason>' (see ShieldReport)."""
    fallback: NDArray[np.bool_]
    """(B,) some agents of the world got their stop input because a solver failed (``held``)."""
    intervened: NDArray[np.bool_]
    """(B, n) correction above 1e-9."""
    correction: Array
    """(B, n) ||u_safe - u_nominal|| per agent (physical units)."""
    h_min: Array
    """(B, n) smallest h of each agent over its pairs in range (inf if none)."""
    colliding: NDArray[np.bool_]
    """(B,) some pair of the world was already intersecting."""
    num_pairs: NDArray[np.int64]
    num_rows: NDArray[np.int64]
    slack: Array
    """(B,) largest slack of the relaxed QP (0 unless the world's status is 'relaxed' or 'recovering')."""
    held: NDArray[np.bool_]
    """(B, n) agents given their stop input by the fallback."""
    pairs: Sequence[NDArray[np.int64]] = ()
    """Per world its enforced pairs (P_w, 2), as ``ShieldReport.pairs`` (a sequence indexed by world)."""
    pair_distance: Sequence[Array] = ()
    """Per world the signed distance of each enforced pair, as ``ShieldReport.pair_distance``."""
    pair_direction: Sequence[Array] = ()
    """Per world the direction of separation of each enforced pair (P_w, 2), as ``ShieldReport.pair_direction``."""
    timings: dict[str, float] | None = None
    """With ``ShieldConfig.timings``: wall-clock seconds of the whole batch (``distance_s``, ``qp_s``, ``total_s``)."""


class FilterBatch:
    """B worlds' :class:`~shields.ncbf.NCBFFilter` certified in one call (module docstring)."""

    def __init__(self, filters: Sequence[NCBFFilter]):
        filters = list(filters)
        if not filters:
            raise ValueError("filters: at least one world's filter is needed")
        for w, f in enumerate(filters):
            self._check_compatible(w, f, filters[0])
        self.filters = filters
        self._pack()

    # --- the worlds ---------------------------------------------------------------------------------
    @staticmethod
    def _check_compatible(w: int, f: Any, ref: NCBFFilter) -> None:
        if not isinstance(f, NCBFFilter):
            raise ValueError(  # noqa: TRY004 (bad input is a ValueError, as everywhere here)
                f"filters[{w}]: expected an NCBFFilter, got {type(f).__name__}")
        n = ref.n
        fb, rb = f.distance_batch, ref.distance_batch
        same = (f.n == n and np.array_equal(fb.rows[:n], rb.rows[:n])
                and np.array_equal(fb.kinds[:n], rb.kinds[:n]) and f.dynamics == ref.dynamics
                and f.config == ref.config and f.radius == ref.radius and f.names == ref.names
                and f.custom_alpha == ref.custom_alpha)
        if not same:
            raise ValueError(f"filters[{w}]: every world needs the same agents (shapes, dynamics, names), "
                             "configuration and radius as world 0; only obstacles may differ")

    @property
    def num_worlds(self) -> int:
        return len(self.filters)

    def replace(self, w: int, filt: NCBFFilter) -> None:
        """Make ``filt`` world ``w`` (e.g. after a reset with new obstacles); the other worlds keep their state."""
        if not 0 <= w < len(self.filters):
            raise ValueError(f"w: world index in [0, {len(self.filters)}), got {w!r}")
        self._check_compatible(w, filt, self.filters[0])
        self.filters[w] = filt
        self._pack()

    def _pack(self) -> None:
        """The worlds' bodies and warm starts end to end; each filter keeps its warm starts as its world of the
        batch's store (``NCBFFilter.share_warm``: its values kept)."""
        fs = self.filters
        sizes = np.array([f.all_poses.shape[0] for f in fs], dtype=np.int64)
        body_ptr = np.concatenate([[0], np.cumsum(sizes)]).astype(np.int64)
        warm = WarmStarts.concatenate([f.warm_starts for f in fs])
        for w, f in enumerate(fs):
            f.share_warm(warm, w, copy=False)
        self.packed = (
            np.concatenate([f.all_poses for f in fs]), body_ptr, np.concatenate([f.radii for f in fs]),
            np.concatenate([f.distance_batch.kinds for f in fs]), np.concatenate([f.distance_batch.counts for f in fs]),
            np.concatenate([f.distance_batch.rows for f in fs]),
        )
        self.warm_starts = warm
        """Every world's warm starts (:class:`shields._warm.WarmStarts`), shared with the filters."""
        self._per_body: dict[str, tuple[Array, ...]] = {}
        ref = fs[0]
        B = len(fs)
        F, G = ref.drift_and_input(np.zeros((ref.n, 3)))  # pose-independent models: fixed; the others per step
        self._F = np.broadcast_to(F, (B, *F.shape)).copy()
        self._G = np.broadcast_to(G, (B, *G.shape)).copy()
        self._Hd = np.full((B, ref.n_u), 2.0)  # the cost's diagonal without weights (NCBFFilter.cost_diagonal)

    def per_body(self, key: str, arrays: Callable[[NCBFFilter], tuple[Array, ...]]) -> tuple[Array, ...]:
        """Per-body arrays of each world (``arrays(filter)``, e.g. a formulation's bounds) end to end, cached
        until the worlds change."""
        got = self._per_body.get(key)
        if got is None:
            parts = [arrays(f) for f in self.filters]
            got = self._per_body[key] = tuple(np.concatenate([p[k] for p in parts]) for k in range(len(parts[0])))
        return got

    def __getstate__(self) -> dict[str, Any]:
        return {"filters": self.filters}

    def __setstate__(self, state: dict[str, Any]) -> None:
        self.filters = state["filters"]
        self._pack()  # pickled filters carry their own warm starts: shared again

    # --- certify --------------------------------------------------------------------------------------
    def _check(self, states: ArrayLike, u_nominal: ArrayLike) -> tuple[Array, Array]:
        ref = self.filters[0]
        B, n, M = len(self.filters), ref.n, ref.m_max
        mask = ref.input_mask
        if (isinstance(states, np.ndarray) and isinstance(u_nominal, np.ndarray) and states.shape == (B, n, 3)
                and u_nominal.shape == (B, n, M) and states.dtype == np.float64 and u_nominal.dtype == np.float64
                and np.isfinite(states).all() and np.isfinite(u_nominal).all()):  # (else: padding may be anything)
            return states, u_nominal
        try:
            X = np.asarray(states, dtype=np.float64)
        except (TypeError, ValueError):
            raise ValueError(f"states: expected poses of shape ({B}, {n}, 3), got {type(states).__name__}") from None
        if X.shape != (B, n, 3):
            raise ValueError(f"states: expected poses of shape ({B}, {n}, 3) (worlds, agents, pose), got {X.shape}")
        try:
            U = np.asarray(u_nominal, dtype=np.float64)
        except (TypeError, ValueError):
            raise ValueError(f"u_nominal: expected an array of shape ({B}, {n}, {M}), got "
                             f"{type(u_nominal).__name__}") from None
        if U.shape != (B, n, M):
            raise ValueError(f"u_nominal: expected shape ({B}, {n}, {M}) (worlds, agents, padded inputs), "
                             f"got {U.shape}")
        for name, bad in (("states", ~np.isfinite(X).all(axis=2)),
                          ("u_nominal", ~(np.isfinite(U) | ~mask).all(axis=2))):
            if bad.any():
                w, i = np.argwhere(bad)[0]
                what = "pose" if name == "states" else "input"
                raise ValueError(f"{name}: non-finite {what} for world {w}, agent {ref.names[i]!r}")
        return X, U

    def _check_weights(self, weights: ArrayLike | None) -> Array | None:
        return positive_weights(weights, (len(self.filters), self.filters[0].n), "worlds, agents")

    @property
    def compiled(self) -> bool:
        """Whether the worlds' QP stages may run in one compiled call: the default backend (they do when the
        formulation also has a batched step, :meth:`shields.formulations.Formulation.rows_batch`: 'sampled')."""
        return type(self.filters[0].backend) is GoldfarbIdnaniBackend

    def _world_by_world(self, steps: list[StepRows], X: Array, u_nom: Array, W: Array | None
                        ) -> tuple[Array, dict[str, Any]]:
        """Each world with rows through its filter's ``solve_rows``; the report's per-world fields."""
        ref = self.filters[0]
        B, n = len(self.filters), ref.n
        u = np.clip(u_nom, ref.u_low, ref.u_high)  # certify's answer for a world without a pair in range
        status = ["unconstrained"] * B
        slack = np.zeros(B)
        held = np.zeros((B, n), np.bool_)
        fallback = np.zeros(B, np.bool_)
        num_rows = np.zeros(B, np.int64)
        for w, st in enumerate(steps):
            if st.blocks is None:
                continue
            f = self.filters[w]
            v, status[w], slack[w], h = f.solve_rows(st.blocks, u_nom[w], None if W is None else f.cost_diagonal(W[w]),
                                                     st, X[w])
            u[w] = v[: ref.n_u]
            num_rows[w] = st.blocks.C.shape[0]
            if h is not None:
                held[w], fallback[w] = h, True
        return u, dict(
            status=tuple(status), fallback=fallback, h_min=np.stack([st.h_min for st in steps]),
            colliding=np.array([st.colliding for st in steps]),
            num_pairs=np.array([st.pairs.shape[0] for st in steps], dtype=np.int64), num_rows=num_rows,
            slack=slack, held=held, pairs=tuple(st.pairs for st in steps),
            pair_distance=tuple(st.distance for st in steps),
            pair_direction=tuple(f.pair_directions(st.pairs) for f, st in zip(self.filters, steps)))

    def _compiled(self, rows: BatchRows, X: Array, u_nom: Array, W: Array | None) -> tuple[Array, dict[str, Any]]:
        """All worlds' QP stages in one compiled call (:func:`shields._stages.certify_worlds`, the kernel each
        filter runs on its own world), then the recovery stage of the rare world that needs it; the report's
        per-world fields."""
        ref = self.filters[0]
        B, n, n_u = len(self.filters), ref.n, ref.n_u
        pair_ptr = rows.pair_ptr
        worlds = np.flatnonzero(pair_ptr[1:] > pair_ptr[:-1])
        u = np.minimum(np.maximum(u_nom, ref.u_low), ref.u_high)  # certify's answer for a world without a pair in range
        Hd = self._Hd if W is None else 2.0 * np.repeat(W, ref.m_dims, axis=1)  # cost_diagonal, every world
        code = np.full(B, -1, np.int64)
        reason = np.zeros(B, np.int64)
        stats = np.zeros((B, 3), np.int64)  # (the working sets' statistics: not kept for a batch)
        detail, slack = np.zeros(B), np.zeros(B)
        held = np.zeros((B, n), np.bool_)
        fp, ip = ref.stage_parameters(True)
        certify_worlds(worlds, rows.row_ptr, rows.nnz_ptr, pair_ptr, rows.indptr, rows.indices, rows.data, rows.lo,
                       np.full(rows.lo.shape[0], np.inf), rows.drift, rows.base, rows.owner, Hd, u_nom, ref.u_low,
                       ref.u_high, ref.u_stop, ref.agent_of_var, fp, ip, u, code, reason, detail, slack, held, stats)
        status = [_STATUS[c] for c in code.tolist()]
        for w in np.flatnonzero(code > SOLVED).tolist():  # relaxed or fallback: counted, and maybe recovered
            f = self.filters[w]
            status[w] = f.stage_outcome(int(code[w]), int(reason[w]), float(detail[w]))
            if code[w] == RELAXED and rows.colliding[w]:  # the recovery stage (NCBFFilter.solve_rows)
                st = f.formulation.world_rows(rows, w)
                v = f.recover(st.blocks, st, X[w], u[w])
                if v is not None:
                    u[w] = v
                    status[w] = "recovering"
        fallback = code == FALLBACK  # (the kernel holds agents only in those worlds)
        return u, dict(
            status=tuple(status), fallback=fallback, h_min=rows.h_min, colliding=rows.colliding,
            num_pairs=np.diff(pair_ptr), num_rows=np.diff(rows.row_ptr), slack=slack, held=held,
            pairs=PerWorld(rows.pairs, pair_ptr, rows.body_ptr), pair_distance=PerWorld(rows.sdist, pair_ptr),
            pair_direction=PerWorld(rows.direction, pair_ptr))

    def certify(self, states: ArrayLike, u_nominal: ArrayLike, weights: ArrayLike | None = None
                ) -> tuple[Array, BatchReport]:
        """World by world what ``NCBFFilter.certify`` does: ``states`` (B, n, 3) poses, ``u_nominal``
        (B, n, m_max) padded physical inputs, optional ``weights`` (B, n) (the QP's per-agent cost weights, see
        ``NCBFFilter.certify``) -> safe inputs (B, n, m_max) and a :class:`BatchReport`."""
        X, U = self._check(states, u_nominal)
        W = self._check_weights(weights)
        ref = self.filters[0]
        timed = ref.config.timings
        t0 = time.perf_counter() if timed else 0.0
        B, n = len(self.filters), ref.n
        for f in self.filters:
            f.steps += 1
        u_nom = np.empty((B, ref.n_u))  # NCBFFilter._stack, every world
        rows, cols = ref.input_index
        stack(np.ascontiguousarray(U).reshape(-1, U.shape[-1]), rows, cols, *ref.saturation, u_nom)
        fill_drift_and_input(ref.pose_groups, X, self._F, self._G)
        arrays = ref.formulation.rows_batch(self, X, self._F, self._G) if self.compiled else None
        steps = ref.formulation.step_batch(self, X, self._F, self._G) if arrays is None else []
        t1 = time.perf_counter() if timed else 0.0
        u, out = self._compiled(arrays, X, u_nom, W) if arrays is not None else self._world_by_world(steps, X, u_nom, W)
        u_safe = np.empty(U.shape)
        unstack(u, rows, cols, u_safe.reshape(-1, U.shape[-1]))
        U_sat = np.empty(U.shape)
        unstack(u_nom, rows, cols, U_sat.reshape(-1, U.shape[-1]))
        corr, intervened = correction(U_sat, u_safe)
        timings = None
        if timed:
            t2 = time.perf_counter()
            timings = {"distance_s": t1 - t0, "qp_s": t2 - t1, "total_s": t2 - t0}
        rep = BatchReport(intervened=intervened, correction=corr, timings=timings, **out)
        return u_safe, rep
