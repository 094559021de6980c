"""How a pair's NCBF condition ``h_dot >= -alpha(h - margin)`` becomes QP rows.

A :class:`Formulation` maps the pairs of one step to linear constraints on the stacked inputs ``u`` and
(optionally) auxiliary variables of its own, returned as :class:`Blocks`.

``envelope`` -- the value-function gradient (continuous time). For a pair with unique multipliers lambda* and a
unique minimiser z* (one strictly convex set, Lem. 2 and 6; LICQ, Assumption 3.c / 4.b), the
sensitivity theorem for optimal values of convex programs (Danskin / envelope theorem, e.g. Bonnans &
Shapiro, Thm. 4.24) gives ``grad_x h = grad_x L(x, z*, lambda*) = sum_k lambda*_k grad_x A_k(x, z*)``;
strict complementarity is not needed (rows with lambda*_k = 0 drop out). Proof sketch in 2-D: h(x) is
the minimum over z of ``||z_a - z_b||^2`` with z_a, z_b ranging over sets that move rigidly with the
poses; writing z = T_x(w) for body-frame points w, h(x) = min_w phi(x, w) with phi smooth in x and the
feasible set of w fixed, so Danskin's theorem gives the directional derivative
``h'(x; d) = min_{w in W*} grad_x phi(x, w) . d`` -- the minimum over the optimal set. With z* unique
this is a gradient and equals the multiplier form above (stationarity (14a) turns
``sum_k lambda_k grad_x A_k`` into the rigid-motion velocity of the witness points). For polygon pairs
W* may be a segment; phi is linear along it in the witness (the cost is quadratic and the segment is
parallel to the separating hyperplane), so the minimum over W* is attained at one of its two extreme
witness pairs: one row per extreme pair, and requiring both rows is exactly ``min >= bound``.
Hence every row is linear in u and the constraint is ``h'(x; f + g u) >= -alpha(h - margin)`` itself,
not a bound on it. Across switches of the active set (lambda*_k reaching 0, Z* becoming a segment) the
right-derivative argument of Lem. 1 applies to the Dini derivative, which is what the rows bound.

Discrete time (polygon pairs): a sampled controller sees only the currently active vertex-edge
features, and a corner that is not yet active can close the gap within one period. Separated polygons
have ``h = min_k h_k`` over vertex-segment pairs k, each h_k C^1 in the poses with the same envelope
gradient; every piece within ``distance + lookahead`` of the minimum gets its own row
``h_k' >= -alpha(h_k - margin)`` (the almost-active features, cf. (35d)). Requiring it of more pieces
only shrinks the feasible set, and u = 0 stays feasible whenever h >= margin (driftless models).

``paper`` -- the paper's formulations, eq. (35) for polygon pairs and (16)/(19) or (23) for pairs with a
strictly convex shape; see :mod:`shields.paper`.

``sampled`` (the default) -- the sampled-data formulation: the held input keeps every pair apart over the
whole control period, not only at the sample; see :mod:`shields.sampled`.

Both continuous-time formulations (``envelope``, ``paper``) bound the derivative at the sample only and
leave pairs that already intersect out of the QP (h has no gradient there).
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, field
from typing import TYPE_CHECKING

import numpy as np
from numpy.typing import NDArray

from convex_nav.distance import BatchResult
from shields._assembly import envelope_rows, envelope_step, pair_distances
from shields._sparse import RowMatrix

if TYPE_CHECKING:
    from shields.batch import FilterBatch
    from shields.ncbf import NCBFFilter

Array = NDArray[np.float64]


@dataclass
class PairContext:
    """What a formulation sees at one step."""

    filt: NCBFFilter
    X: Array  # agent poses (n, 3)
    F: Array  # drift f (n, 3)
    G: Array  # input matrices g (n, 3, m_max), zero padded
    pairs: NDArray[np.int64]  # (P, 2) indices into agents + obstacles
    res: BatchResult
    keep: NDArray[np.int64]  # pairs entering the QP (not intersecting)


@dataclass
class Blocks:
    """Rows ``lo <= C [u; aux] <= hi`` and bounds on the auxiliary variables."""

    C: Array | RowMatrix
    """Dense, or in compressed-row form (the filter solves with the latter)."""
    lo: Array
    hi: Array
    n_aux: int = 0
    aux_lo: Array = field(default_factory=lambda: np.zeros(0))
    aux_hi: Array = field(default_factory=lambda: np.zeros(0))
    aux_weight: float = 1e-6
    predicted_hdot: Callable[[Array], Array] | None = None
    """Per kept pair, the h_dot lower bound the rows enforce, at a solution vector [u; aux]."""
    period_bound: Callable[[Array], Array] | None = None
    """Per pair, a certified lower bound of the signed distance over the whole held period at a solution
    vector (the sampled-data formulation; None for the continuous-time ones)."""
    floor: Callable[[Array, Array], Array] | None = None
    """``floor(u, u_stop)``: ``u`` moved towards the stop input as far as the formulation's guarantee needs
    (the sampled-data formulation; None for the others)."""
    owner: NDArray[np.int64] | None = None
    """Per row the index of its pair in the step's ``pairs`` (the sampled-data formulation; None for the
    others): the filter's recovery stage (:meth:`shields.ncbf.NCBFFilter`) sets a pair's own rows aside."""
    floor_rows: tuple[Array, Array, int] | None = None
    """``(drift, base, number of pairs)``: the sampled formulation's floor as the compiled stages compute it
    (:func:`shields._sampled.floor_factor`, with ``owner`` and ``lo``); None for the others."""
    branches: list[tuple[Array, Array, Array, Array]] | None = None
    """Disjunctive constraints: alternative ``(aux_lo, aux_hi, lo, hi)`` for the same C (the first equal
    to the fields above); the filter solves each and keeps the feasible solution of least cost."""


@dataclass
class StepRows:
    """A formulation's view of one step: the enforced pairs, their distances and the QP rows."""

    pairs: NDArray[np.int64]
    """(P, 2) pairs within the enforcement radius (indices into agents + obstacles)."""
    h: Array
    """(P,) squared minimum distance (0 for intersecting pairs)."""
    distance: Array
    """(P,) signed distance (minus the penetration depth for intersecting pairs)."""
    h_min: Array
    """(n,) smallest h of each agent (inf if it has no pair in range)."""
    colliding: bool
    blocks: Blocks | None
    """None when no pair is in range."""


@dataclass(frozen=True)
class BatchRows:
    """The rows of every world of a :class:`shields.batch.FilterBatch` end to end (a formulation's
    ``rows_batch``): world w has the pairs ``pair_ptr[w]:pair_ptr[w + 1]`` (``pairs`` as global body
    indices, its bodies ``body_ptr[w]:...``; ``h``, ``sdist``, ``free`` per pair), the rows
    ``row_ptr[w]:row_ptr[w + 1]`` (``lo``, ``drift``, ``base``, ``owner``: its pair, local to the world), its
    compressed rows ``indptr[row_ptr[w] + w: row_ptr[w + 1] + w + 1]`` local to its entries
    ``nnz_ptr[w]:nnz_ptr[w + 1]`` of ``indices`` and ``data`` (rows ``lo <= C u``, no upper bound)."""

    pairs: NDArray[np.int64]
    pair_ptr: NDArray[np.int64]
    body_ptr: NDArray[np.int64]
    h: Array
    sdist: Array
    free: Array
    direction: Array
    """(P, 2) per pair the distance core's direction of separation (its warm start for the next step)."""
    h_min: Array
    """(B, n)"""
    colliding: NDArray[np.bool_]
    """(B,)"""
    row_ptr: NDArray[np.int64]
    nnz_ptr: NDArray[np.int64]
    indptr: NDArray[np.int64]
    indices: NDArray[np.int64]
    data: Array
    lo: Array
    drift: Array
    base: Array
    owner: NDArray[np.int64]


class Formulation:
    name = "base"
    needs_held_input_bounds = False
    """The formulation relies on the held-input contract of :mod:`convex_nav.dynamics.base`."""

    def __init__(self, filt: NCBFFilter):
        self.filt = filt

    def build(self, ctx: PairContext) -> Blocks:
        raise NotImplementedError

    def rows_batch(self, batch: FilterBatch, X: Array, F: Array, G: Array) -> BatchRows | None:
        """Every world's rows as :class:`BatchRows` in one call, for the batch's compiled QP stages; None
        (the default) if this formulation has no such step (the batch then goes world by world)."""
        return None

    def step_batch(self, batch: FilterBatch, X: Array, F: Array, G: Array) -> list[StepRows]:
        """:meth:`step` of every world of ``batch`` at its poses ``X[b]`` (``F[b]``, ``G[b]``); this formulation
        is world 0's. By default world by world; a formulation with a compiled step may do all in one call,
        with the same result per world."""
        return [f.formulation.step(X[b], F[b], G[b]) for b, f in enumerate(batch.filters)]

    def step(self, X: Array, F: Array, G: Array) -> StepRows:
        """Pairs, distances and rows at poses X (drift F, input matrices G): broad phase, one batched
        distance call, then :meth:`build` on the pairs that do not intersect."""
        f = self.filt
        pairs = f.candidate_pairs(X)
        h_min = np.full(f.n, np.inf)
        if pairs.shape[0] == 0:
            return StepRows(pairs, np.zeros(0), np.zeros(0), h_min, False, None)
        warm = f.warm_for(pairs)
        res = f.distances(X, pairs, warm)
        h = res.h.copy()
        inter = res.intersecting.copy()
        np.minimum.at(h_min, pairs[:, 0], h)
        ag = pairs[:, 1] < f.n
        np.minimum.at(h_min, pairs[ag, 1], h[ag])
        ok = ~inter
        warm[ok] = res.direction[ok]  # (an intersecting pair keeps its warm start)
        f.set_warm_starts(pairs, warm)
        dist = np.where(inter, -res.penetration, res.distance)
        keep = np.flatnonzero(ok)
        blocks = self.build(PairContext(f, X, F, G, pairs, res, keep))
        return StepRows(pairs, h, dist, h_min, bool(inter.any()), blocks)


class EnvelopeFormulation(Formulation):
    """One row per pair and extreme witness pair: ``grad_x h . (f + g u) >= -alpha(h - margin)``."""

    name = "envelope"

    def step(self, X: Array, F: Array, G: Array) -> StepRows:
        f = self.filt
        if f.custom_alpha:
            return super().step(X, F, G)
        # linear alpha: broad phase, distances and rows in one compiled call
        cfg = f.config
        P = f.all_poses
        P[: f.n] = X
        b = f.distance_batch
        pairs, out, warm = pair_distances(P, f.n, f.radii, f.radius, b.kinds, b.counts, b.rows, f.warm_starts,
                                          cfg.lookahead)
        (h_min, colliding, _keep, indptr, indices, data, lo, drift,
         starts) = envelope_step(pairs, out, warm, float(cfg.margin), float(cfg.alpha), F, G, f.u_offsets,
                                 f.m_dims, f.n)
        f.set_warm_starts(pairs, warm)
        h = out[:, 1]  # convex_nav._kernels.O_H
        dist = np.where(out[:, 3] > 0.5, -out[:, 2], out[:, 0])  # O_INT, O_PEN, O_DIST
        if pairs.shape[0] == 0:
            return StepRows(pairs, h, dist, h_min, False, None)
        C = RowMatrix(indptr, indices, data, f.n_u)
        blocks = Blocks(C=C, lo=lo, hi=np.full(C.shape[0], np.inf),
                        predicted_hdot=min_over_rows(C, drift, starts, f.n_u))
        return StepRows(pairs, h, dist, h_min, bool(colliding), blocks)

    def build(self, ctx: PairContext) -> Blocks:
        f = self.filt
        res = ctx.res
        indptr, indices, data, drift, h, owner = envelope_rows(
            ctx.pairs, np.ascontiguousarray(ctx.keep), res.h, res.n_witness, np.ascontiguousarray(res.grad_a),
            np.ascontiguousarray(res.grad_b), res.n_pieces, np.ascontiguousarray(res.pieces), ctx.F, ctx.G,
            f.u_offsets, f.m_dims, f.n)
        C = RowMatrix(indptr, indices, data, f.n_u)
        lo = -f.alpha(h - f.config.margin) - drift
        hi = np.full(C.shape[0], np.inf)
        starts = np.flatnonzero(np.concatenate(([True], owner[1:] != owner[:-1]))) if len(owner) else owner
        return Blocks(C=C, lo=lo, hi=hi, predicted_hdot=min_over_rows(C, drift, starts, f.n_u))


def min_over_rows(C: RowMatrix, drift: Array, starts: NDArray[np.int64], n_u: int) -> Callable[[Array], Array]:
    """Per kept pair, the smallest ``C_r u + drift_r`` over its rows (a pair's rows are contiguous,
    starting at ``starts``)."""

    def predicted(v: Array) -> Array:
        if len(starts) == 0:
            return np.zeros(0)
        return np.minimum.reduceat(C @ v[:n_u] + drift, starts)

    return predicted
