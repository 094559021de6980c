"""Compiled assembly of the envelope rows (see :class:`shields.formulations.EnvelopeFormulation`)."""

from __future__ import annotations

import numpy as np
from numba import njit


@njit(cache=True)
def _row(C, r, ga, gb, i, j, F, G, offsets, mdims, n):
    d = 0.0
    for s in range(3):
        d += ga[s] * F[i, s]
    oa = offsets[i]
    for c in range(mdims[i]):
        v = 0.0
        for s in range(3):
            v += ga[s] * G[i, s, c]
        C[r, oa + c] = v
    if j < n:
        for s in range(3):
            d += gb[s] * F[j, s]
        ob = offsets[j]
        for c in range(mdims[j]):
            v = 0.0
            for s in range(3):
                v += gb[s] * G[j, s, c]
            C[r, ob + c] += v
    return d


@njit(cache=True)
def envelope_rows(pairs, keep, h, nwit, grad_a, grad_b, npiece, pieces, F, G, offsets, mdims, n, n_u):
    """Rows ``C`` (R, n_u), drift terms (R,), the value h of each row and its kept-pair index.

    Pairs with almost-active pieces (polygon pairs) get one row per piece ``(h_k, grad h_k)``; the others
    one row per extreme witness pair with the pair's h. A row is ``grad_a . (f_i + g_i u_i)`` plus
    ``grad_b . (f_j + g_j u_j)`` when j is an agent.
    """
    R = 0
    for k in range(keep.shape[0]):
        q = keep[k]
        R += npiece[q] if npiece[q] > 0 else nwit[q]
    C = np.zeros((R, n_u))
    drift = np.zeros(R)
    hrow = np.zeros(R)
    owner = np.empty(R, np.int64)
    r = 0
    for k in range(keep.shape[0]):
        q = keep[k]
        i = pairs[q, 0]
        j = pairs[q, 1]
        if npiece[q] > 0:
            for w in range(npiece[q]):
                owner[r] = k
                hrow[r] = pieces[q, w, 0]
                drift[r] = _row(C, r, pieces[q, w, 1:4], pieces[q, w, 4:7], i, j, F, G, offsets, mdims, n)
                r += 1
        else:
            for w in range(nwit[q]):
                owner[r] = k
                hrow[r] = h[q]
                drift[r] = _row(C, r, grad_a[q, w], grad_b[q, w], i, j, F, G, offsets, mdims, n)
                r += 1
    return C, drift, hrow, owner
