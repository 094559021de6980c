r"""The sampled-data NCBF formulation: safe over the whole held period, not only at the sample.

The environment holds each input constant over ``[t_k, t_k + dt]`` through its exact step map (closed-form
integrator and unicycle arcs). The continuous-time condition ``h_dot(t_k) >= -alpha (h - margin)`` of the
paper (eq. (7), Rem. 5) constrains the slope at the sample only; rotating flat sides (superellipse tips,
polygon corners) can then close the gap within the period. This formulation instead bounds the distance
over the whole period and constrains that bound (background in ``docs/sampled-data.md``).

Notation: pair (A, B) = (agent i, agent or static obstacle j), signed distance ``s`` (the distance when
apart, minus the penetration depth when they overlap), ``h = s^2`` the paper's NCBF, ``hs = s |s|`` its
signed version, ``m = margin = epsilon_1^2`` (Rem. 5).

1. Separation along a fixed direction (separating-axis theorem)
----------------------------------------------------------------
For convex compact A, B and a unit ``u``, ``g(u) = -sigma_B(-u) - sigma_A(u) <= s`` (sigma the support
functions), with equality at the optimal direction: ``s = max_u g(u)``, apart or overlapping. Take ``u`` =
the optimal direction at the sample (``convex_nav.distance``: ``direction``, or the minimum-translation
direction of an overlapping pair), so ``g(u; t_k) = s_k``, and keep it fixed over the period:
``s(t) >= g(u; t)`` for every t. Near contact the core's direction is the normalised difference of two
witness points about ``s_k`` apart, which rounding can turn into noise (an adversarial audit found
``g(u) = -0.43 m`` for a touching pair), so ``g0 = g(u; t_k)`` is evaluated from the support functions
(:func:`shields._sampled.separation`) and, when it falls short of ``s_k`` by more than
``DIRECTION_TOL (r_i + r_j)``, ``u`` is searched again (:func:`shields._sampled.best_direction`: a scan of
the circle and of the polygons' edge normals, then a pattern search to 1e-16 rad), which attains ``s`` to
about 1e-15 of the size (``tests/test_sampled.py`` checks 1e-12 against the exact reference). Every
statement below holds with this ``g0`` in place of ``s_k``, whatever the core returned.

2. How g moves under a held input
---------------------------------
A body at ``p(t), theta(t) = theta_k + Delta(t)`` has ``sigma(u; t) = u.p(t) + sigma_0(R(Delta)^T u)``
with ``sigma_0`` the support function of the body about its position at the sample. Let ``a`` be a support
point (arm from the position) at ``u``. For a rotated direction ``u_Delta = R(Delta)^T u`` and any support
point ``a_Delta`` there, ``(a_Delta - a).u <= 0`` gives

    sigma_0(u_Delta) <= a.u_Delta + |a_Delta - a| |u_Delta - u|,    |u_Delta - u| <= |Delta|,

and ``a.u_Delta = (R(Delta) a).u = a.u + Delta cross(a, u) + rho`` with ``|rho| <= |a| Delta^2 / 2``
(``|e^{i Delta} - 1 - i Delta| <= Delta^2 / 2``). The features of a body (:func:`shields._sampled.features`):

* polygons: ``sigma_0`` is the maximum over the vertices ``v`` of ``u_Delta . v``, exactly; only the vertices
  that are the support point for some ``|Delta| <= Delta_max = turn_rate_max dt`` can attain it. Each gets a
  row with ``D = 0`` and ``gap = sigma(u) - u.v >= 0`` (its value at the sample exceeds s_k by the gap);
* strictly convex sets (and polygons with more than ``MAX_FEATURES`` such vertices): the support point
  ``a`` with ``D >= max_{|Delta| <= Delta_max} |a_Delta - a|`` -- the chord to the support points at
  ``+-Delta_max`` (for ``Delta_max < pi/2`` the boundary arc between turns by less than pi/2, along which
  the distance from ``a`` grows), ``bounding_radius + |a|`` beyond. This is the term that the flat
  superellipse sides make first order: a tip rotated by 0.1 rad moves its support line by ~5 cm.

Translation (the held-input contract of :mod:`convex_nav.dynamics.base`): ``Delta = theta_dot tau``,
``p(t_k + tau) = p_k + tau p_dot + e`` with ``|e| <= arc_bound |theta_dot| tau^2 / 2`` (0 for the integrator
(36), ``max |v|`` for the unicycle (37)). Altogether, for each pair of features (f of A, h of B):

    g(u; t_k + tau) >= g0_fh + tau L_fh(x_dot) - tau (D_f |w_A| + D_h |w_B|)
                       - tau^2 / 2 (|a_f| w_A^2 + arc_A |w_A| + |b_h| w_B^2 + arc_B |w_B|)      (*)

with ``g0_fh = u.(p_B + b_h - p_A - a_f) >= s_k``, ``w = theta_dot`` and the linear part
``L_fh = u.(p_dot_B - p_dot_A) + w_B cross(b_h, u) - w_A cross(a_f, u)`` -- the envelope derivative of s
(:mod:`shields.formulations`) when f, h are the witness points. The minimum over the feature pairs of the
right-hand side is a lower bound of s over the period.

3. The rows
-----------
The right-hand side of (*) is concave in ``tau``; on ``[0, dt]`` its minimum is at an end point. With
``w^2 <= turn_rate_max |w|`` and ``-c |w| = min(-c w, c w)`` the bound at ``tau = dt`` is linear in u in
each of (at most) four sign combinations; every one becomes a row

    g0_fh + dt L_fh -+ c_A w_A -+ c_B w_B >= T,   c = dt D + dt^2 (|arm| turn_rate_max + arc_bound) / 2,

with the target ``T`` from a discrete decay of the signed squared distance towards the margin:
``hs_T = (1 - gamma) hs_k + gamma m``, ``gamma = 1 - exp(-alpha dt)`` (the continuous-time solution of
``h_dot = -alpha (h - m)`` after one period), ``T = sign(hs_T) sqrt(|hs_T|)``; ``m`` is at least
``(1e-9 (r_i + r_j))^2`` (``_sampled.FLOOR``), so that with ``margin = 0`` a pair pushed together converges
to a few nanometres rather than into the distance core's roundoff. (The QP is solved with the
rows slightly tightened wherever the stop input allows, so that the solver's answer meets them exactly; see
:mod:`shields.ncbf`.)

4. The guarantee
----------------
If the rows hold at the applied input, ``s(t) >= min(g0, T)`` for every ``t`` in the period (concavity),
and ``g0 = s_k`` to roundoff (step 1). For ``h_k >= m`` this is ``h(t) >= m`` on the whole period -- the margin is kept between
the samples, not only at them -- and for ``m = 0`` it is ``s(t) >= sqrt(1 - gamma) s_k > 0``: the pair never
touches. Pairs below the margin (or overlapping: s_k < 0) are pushed towards it at the decay rate.
For driftless models that can stop (``stop_input``, required by the filter) the stop input satisfies every
row of a pair with ``h_k >= m`` (its left-hand side is ``g0 = s_k >= T``, to roundoff), so the QP is feasible on the
safe set; a pair below the margin that cannot be pushed out at the decay rate is handled by the filter's
relaxed QP, which still never lets its bound drop below ``min(g0, T)``. Pairs outside the enforcement
radius are safe for the period by the radius bound (``NCBFFilter.min_safe_radius``).

Assumptions (all checked at construction or stated): the inputs are applied exactly as returned and held
for ``config.dt`` seconds (the wrappers pass the environment's ``dt`` and hand it float64 actions); every
agent's model meets the held-input contract; obstacles are static; shapes are convex and compact.
Roundoff of the distance core (~1e-15) and of the solver (rows are met exactly by the exact solver thanks to the
tightening; a solution is accepted within ``check_tol (1 + |bound|)``) are the only inexact parts.

``predicted_hdot`` per pair is the secant bound ``(hs_LB(dt) - hs_k) / dt`` of the signed squared distance
over the period, ``>= -(gamma / dt)(h_k - m) >= -alpha (h_k - m)`` when the rows hold. ``period_bound``
is ``min(min g0, min row value at dt)``: the certified lower bound of s over the period.
"""

from __future__ import annotations

from typing import TYPE_CHECKING

import numpy as np
from numpy.typing import NDArray

from convex_nav.geometry import DiscIntersection, Ellipse, Shape
from convex_nav import _kernels as K
from shields._assembly import pair_distances
from shields._sampled import floor_factor, pairs_batch, period_bounds, sampled_step, sampled_step_batch
from shields._sparse import RowMatrix
from shields.formulations import BatchRows, Blocks, Formulation, StepRows

if TYPE_CHECKING:
    from shields.batch import FilterBatch
    from shields.ncbf import NCBFFilter

Array = NDArray[np.float64]

__all__ = ["SampledFormulation"]


def _rotation_invariant(shape: Shape) -> bool:
    """A disc centred on the body's position: rotating the body leaves the set unchanged."""
    if isinstance(shape, DiscIntersection):
        return shape.num_constraints == 1 and not np.any(shape.centers)
    return isinstance(shape, Ellipse) and shape.a == shape.b


class SampledFormulation(Formulation):
    """Rows that keep every pair's signed distance above ``min(s_k, T)`` over the whole held period."""

    name = "sampled"
    needs_held_input_bounds = True

    def __init__(self, filt: NCBFFilter):
        super().__init__(filt)
        if filt.custom_alpha:
            raise ValueError("alpha_fn: the sampled formulation uses the linear alpha of ShieldConfig (its "
                             "discrete decay is 1 - exp(-alpha dt)); pass formulation='envelope' for a custom alpha")
        n, m = filt.n, len(filt.obstacles)
        self.turn = np.zeros(n + m)
        """Largest turn rate that moves each body's set (0 for obstacles and for discs centred on the
        body's position, which rotation leaves unchanged)."""
        self.arc = np.zeros(n + m)
        self.vmax = np.zeros(n + m)
        """Largest speed of any point of each body (0 for obstacles)."""
        for i, (d, shape) in enumerate(zip(filt.dynamics, filt.shapes)):
            self.turn[i] = 0.0 if _rotation_invariant(shape) else float(d.turn_rate_max)
            self.arc[i] = float(d.arc_bound)
            self.vmax[i] = float(d.speed_max) + self.turn[i] * shape.bounding_radius
        cfg = filt.config
        self.gamma = float(-np.expm1(-cfg.alpha * cfg.dt))
        """Decay of the signed squared distance towards the margin per period: ``1 - exp(-alpha dt)``."""

    def step(self, X: Array, F: Array, G: Array) -> StepRows:
        f = self.filt
        cfg = f.config
        P = f.all_poses
        P[: f.n] = X
        b = f.distance_batch
        pairs, out, warm = pair_distances(P, f.n, f.radii, f.radius, b.kinds, b.counts, b.rows, f.warm_starts, 0.0)
        (h_min, colliding, indptr, indices, data, lo, drift, base, owner, sdist,
         free) = sampled_step(pairs, out, P, f.radii, b.kinds, b.counts, b.rows, warm, float(cfg.margin),
                              self.gamma, float(cfg.dt), self.turn, self.arc, self.vmax, F, G, f.u_offsets,
                              f.m_dims, f.n)
        f.set_warm_starts(pairs, warm)
        h = out[:, 1].copy()  # convex_nav._kernels.O_H
        return self.step_rows(pairs, h, sdist, h_min, bool(colliding), indptr, indices, data, lo, drift, base,
                              owner, free)

    def step_rows(self, pairs: NDArray[np.int64], h: Array, sdist: Array, h_min: Array, colliding: bool,
                  indptr: NDArray[np.int64], indices: NDArray[np.int64], data: Array, lo: Array, drift: Array,
                  base: Array, owner: NDArray[np.int64], free: Array) -> StepRows:
        """The :class:`StepRows` of one world from the arrays of :func:`shields._sampled.sampled_step`."""
        if pairs.shape[0] == 0:
            return StepRows(pairs, h, sdist, h_min, False, None)
        C = RowMatrix(indptr, indices, data, self.filt.n_u)
        dt = float(self.filt.config.dt)
        hs = sdist * np.abs(sdist)
        last: list[tuple[Array, Array]] = []  # the report asks for both bounds at the same solution

        def period(v: Array) -> Array:
            if not (last and last[0][0] is v):
                last[:] = [(v, period_bounds(indptr, indices, data, v, drift, base, owner, free))]
            return last[0][1]

        def predicted(v: Array) -> Array:
            e = period(v)
            return (e * np.abs(e) - hs) / dt

        npairs = pairs.shape[0]

        def floor(u: Array, u_stop: Array) -> Array:
            """The floor of every row at the end of the period, ``min(T_q, g0_q)`` (module docstring, step 4)."""
            lam = floor_factor(indptr, indices, data, u, u_stop, drift, base, lo, owner, npairs)
            if lam >= 1.0:
                return u
            return u_stop + lam * (1.0 - 1e-12) * (u - u_stop)  # (roundoff: strictly on the stop input's side)

        blocks = Blocks(C=C, lo=lo, hi=np.full(C.shape[0], np.inf), predicted_hdot=predicted, period_bound=period,
                        floor=floor, owner=owner, floor_rows=(drift, base, npairs))
        return StepRows(pairs, h, sdist, h_min, colliding, blocks)

    def rows_batch(self, batch: FilterBatch, X: Array, F: Array, G: Array) -> BatchRows:
        """Every world's step at once, as arrays end to end: one compiled broad phase over all worlds
        (:func:`shields._sampled.pairs_batch`), ONE distance call for all their pairs, and one compiled
        call that runs :func:`~shields._sampled.sampled_step`'s two passes on each world's slice
        (:func:`~shields._sampled.sampled_step_batch`)."""
        f = self.filt
        cfg = f.config
        turn, arc, vmax = batch.per_body("sampled", lambda g: (g.formulation.turn, g.formulation.arc,
                                                              g.formulation.vmax))
        poses, body_ptr, radii, kinds, counts, rows = batch.packed
        ws = batch.warm_starts
        P_all, pairs, pair_ptr, warm = pairs_batch(poses, body_ptr, radii, X, f.radius, ws.keys, ws.dirs, ws.ptr)
        npairs = pairs.shape[0]
        out = np.empty((npairs, K.NOUT))
        K.batch_rows(kinds, counts, rows, P_all, pairs, warm, 0.0, out)
        (h, sdist, free, h_min, colliding, row_ptr, nnz_ptr, indptr, indices, data, lo, drift, base, owner,
         keys) = sampled_step_batch(pair_ptr, pairs, out, P_all, body_ptr, radii, kinds, counts, rows, warm,
                                    float(cfg.margin), self.gamma, float(cfg.dt), turn, arc, vmax, F, G, f.u_offsets,
                                    f.m_dims, f.n)
        ws.set_all(keys, warm, pair_ptr)
        return BatchRows(pairs, pair_ptr, body_ptr, h, sdist, free, np.ascontiguousarray(out[:, K.O_U: K.O_U + 2]), h_min, colliding, row_ptr, nnz_ptr, indptr,
                         indices, data, lo, drift, base, owner)

    def world_rows(self, rows: BatchRows, w: int) -> StepRows:
        """World ``w``'s :class:`StepRows` from :meth:`rows_batch`'s arrays (``self`` is that world's formulation)."""
        p0, p1 = int(rows.pair_ptr[w]), int(rows.pair_ptr[w + 1])
        if p0 == p1:
            return StepRows(rows.pairs[:0], rows.h[:0], rows.sdist[:0], rows.h_min[w], False, None)
        r0, r1 = int(rows.row_ptr[w]), int(rows.row_ptr[w + 1])
        z0, z1 = int(rows.nnz_ptr[w]), int(rows.nnz_ptr[w + 1])
        return self.step_rows(
            rows.pairs[p0:p1] - rows.body_ptr[w], rows.h[p0:p1], rows.sdist[p0:p1], rows.h_min[w],
            bool(rows.colliding[w]), rows.indptr[r0 + w: r1 + w + 1], rows.indices[z0:z1], rows.data[z0:z1],
            rows.lo[r0:r1], rows.drift[r0:r1], rows.base[r0:r1], rows.owner[r0:r1], rows.free[p0:p1])

    def step_batch(self, batch: FilterBatch, X: Array, F: Array, G: Array) -> list[StepRows]:
        """Every world's :meth:`step` from one :meth:`rows_batch`."""
        rows = self.rows_batch(batch, X, F, G)
        return [g.formulation.world_rows(rows, w) for w, g in enumerate(batch.filters)]
