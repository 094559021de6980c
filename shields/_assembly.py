"""Compiled assembly of the envelope rows (see :class:`shields.formulations.EnvelopeFormulation`)."""

from __future__ import annotations

import numpy as np
from numba import njit


@njit(cache=True)
def envelope_rows(pairs, keep, nwit, grad_a, grad_b, F, G, offsets, mdims, n, n_u):
    """Rows ``C`` (R, n_u), drift terms (R,) and the kept-pair index of each row.

    Row r of pair (i, j), witness w: ``grad_a . g_i`` at agent i's inputs (+ ``grad_b . g_j`` when j is
    an agent), drift ``grad_a . f_i (+ grad_b . f_j)``.
    """
    R = 0
    for k in range(keep.shape[0]):
        R += nwit[keep[k]]
    C = np.zeros((R, n_u))
    drift = np.zeros(R)
    owner = np.empty(R, np.int64)
    r = 0
    for k in range(keep.shape[0]):
        q = keep[k]
        i = pairs[q, 0]
        j = pairs[q, 1]
        for w in range(nwit[q]):
            owner[r] = k
            d = 0.0
            for s in range(3):
                d += grad_a[q, w, s] * F[i, s]
            oa = offsets[i]
            for c in range(mdims[i]):
                v = 0.0
                for s in range(3):
                    v += grad_a[q, w, s] * G[i, s, c]
                C[r, oa + c] = v
            if j < n:
                for s in range(3):
                    d += grad_b[q, w, s] * F[j, s]
                ob = offsets[j]
                for c in range(mdims[j]):
                    v = 0.0
                    for s in range(3):
                        v += grad_b[q, w, s] * G[j, s, c]
                    C[r, ob + c] += v
            drift[r] = d
            r += 1
    return C, drift, owner
