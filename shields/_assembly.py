"""Compiled assembly of the envelope rows (see :class:`shields.formulations.EnvelopeFormulation`)."""

from __future__ import annotations

import numpy as np
from convex_nav._jit import entry, njit, use_compiled

from convex_nav import _kernels as K
from convex_nav.broad_phase import pairs_within
from shields._warm import warm_lookup


@njit(cache=True)
def _agent_part(indices, data, p, grad, a, F, G, offsets, mdims):
    """Agent a's entries ``grad . g_a`` of a row from position p: its drift term and the next position."""
    d = 0.0
    for s in range(3):
        d += grad[s] * F[a, s]
    for c in range(mdims[a]):
        v = 0.0
        for s in range(3):
            v += grad[s] * G[a, s, c]
        indices[p] = offsets[a] + c
        data[p] = v
        p += 1
    return d, p


@njit(cache=True)
def _row(indices, data, p, ga, gb, i, j, F, G, offsets, mdims, n):
    """Write one row's entries from position p (agent i's, then agent j's unless j is an obstacle);
    returns its drift term and the next position."""
    d, p = _agent_part(indices, data, p, ga, i, F, G, offsets, mdims)
    if j < n:
        dj, p = _agent_part(indices, data, p, gb, j, F, G, offsets, mdims)
        d += dj
    return d, p


@entry
def envelope_rows(pairs, keep, h, nwit, grad_a, grad_b, npiece, pieces, F, G, offsets, mdims, n):
    """Rows in compressed-row form ``(indptr, indices, data)`` over the stacked inputs, drift terms
    (R,), the value h of each row and its kept-pair index.

    Pairs with almost-active pieces (polygon pairs) get one row per piece ``(h_k, grad h_k)``; the others
    one row per extreme witness pair with the pair's h. A row is ``grad_a . (f_i + g_i u_i)`` plus
    ``grad_b . (f_j + g_j u_j)`` when j is an agent: it has entries for agent i's inputs (and j's).
    """
    R = 0
    nnz = 0
    for k in range(keep.shape[0]):
        q = keep[k]
        nr = npiece[q] if npiece[q] > 0 else nwit[q]
        R += nr
        j = pairs[q, 1]
        nnz += nr * (mdims[pairs[q, 0]] + (mdims[j] if j < n else 0))
    indptr = np.zeros(R + 1, np.int64)
    indices = np.empty(nnz, np.int64)
    data = np.empty(nnz)
    drift = np.zeros(R)
    hrow = np.zeros(R)
    owner = np.empty(R, np.int64)
    r = 0
    p = np.int64(0)  # (np.int64: a literal 0 would compile _row and _agent_part twice, once for it)
    for k in range(keep.shape[0]):
        q = keep[k]
        i = pairs[q, 0]
        j = pairs[q, 1]
        if npiece[q] > 0:
            for w in range(npiece[q]):
                owner[r] = k
                hrow[r] = pieces[q, w, 0]
                drift[r], p = _row(indices, data, p, pieces[q, w, 1:4], pieces[q, w, 4:7], i, j, F, G, offsets,
                                   mdims, n)
                r += 1
                indptr[r] = p
        else:
            for w in range(nwit[q]):
                owner[r] = k
                hrow[r] = h[q]
                drift[r], p = _row(indices, data, p, grad_a[q, w], grad_b[q, w], i, j, F, G, offsets, mdims, n)
                r += 1
                indptr[r] = p
    return indptr, indices, data, drift, hrow, owner


def pair_distances(poses, n, radii, radius, kinds, counts, rows, warm_starts, lookahead):
    """Broad phase (:func:`pairs_within`) and one batched distance call for the pairs in range, warm
    started from ``warm_starts`` (the filter's ``(keys, dirs)``, :mod:`shields._warm`): ``pairs, out, warm``
    (see :func:`convex_nav._kernels.batch_distance`; ``warm`` (P, 2) the warm starts used, for the step to
    update). Called from Python, so the distance core stays one compiled entry point (it is not compiled
    again into every kernel that uses it)."""
    pairs = pairs_within(poses, n, radii, radius)
    P = pairs.shape[0]
    out = np.empty((P, K.NOUT))
    warm = warm_lookup(warm_starts[0], warm_starts[1], pairs, n, poses.shape[0] - n)
    K.batch_rows(kinds, counts, rows, poses, pairs, warm, float(lookahead), out)
    return pairs, out, warm


@entry
def envelope_step(pairs, out, warm, margin, alpha, F, G, offsets, mdims, n):
    """The envelope formulation's step after :func:`pair_distances`: h per agent, warm starts (``warm``
    (P, 2) updated: the new direction of every pair that does not intersect), and the rows ``C u >= lo``
    (compressed rows, linear class-K alpha). See :mod:`shields.formulations`."""
    P = pairs.shape[0]
    h_min = np.full(n, np.inf)
    colliding = False
    nkeep = 0
    for q in range(P):
        i = pairs[q, 0]
        j = pairs[q, 1]
        h = out[q, K.O_H]
        h_min[i] = min(h_min[i], h)
        if j < n:
            h_min[j] = min(h_min[j], h)
        if out[q, K.O_INT] > 0.5:
            colliding = True
        else:
            warm[q, 0] = out[q, K.O_U]
            warm[q, 1] = out[q, K.O_U + 1]
            nkeep += 1
    keep = np.empty(nkeep, np.int64)
    k = 0
    for q in range(P):
        if out[q, K.O_INT] < 0.5:
            keep[k] = q
            k += 1
    # the rows themselves: the same assembly as the unfused path, on views of the kernel output
    hv = np.empty(P)
    nwit = np.empty(P, np.int64)
    npiece = np.empty(P, np.int64)
    grad_a = np.empty((P, 2, 3))
    grad_b = np.empty((P, 2, 3))
    pieces = np.empty((P, K.MAX_PIECES, K.PIECE_W))
    for q in range(P):
        hv[q] = out[q, K.O_H]
        nwit[q] = int(out[q, K.O_NWIT])
        npiece[q] = int(out[q, K.O_NPIECE])
        for w in range(2):
            for s in range(3):
                grad_a[q, w, s] = out[q, K.O_GRAD + 6 * w + s]
                grad_b[q, w, s] = out[q, K.O_GRAD + 6 * w + 3 + s]
        for w in range(npiece[q]):
            for s in range(K.PIECE_W):
                pieces[q, w, s] = out[q, K.O_PIECE + K.PIECE_W * w + s]
    indptr, indices, data, drift, hrow, owner = envelope_rows(pairs, keep, hv, nwit, grad_a, grad_b, npiece,
                                                              pieces, F, G, offsets, mdims, n)
    lo = -alpha * (hrow - margin) - drift
    starts = np.empty(nkeep, np.int64)
    for r in range(owner.shape[0] - 1, -1, -1):
        starts[owner[r]] = r
    return h_min, colliding, keep, indptr, indices, data, lo, drift, starts


use_compiled(globals())
