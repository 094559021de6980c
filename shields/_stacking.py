"""Compiled small array maps of the filter's step (each was several numpy calls: a few microseconds per
call on arrays of a dozen entries, inside every ``certify``).

The stacked input vector ``u`` (n_u,) lists every agent's active inputs in agent order; ``rows`` and
``cols`` (n_u,) say where entry ``k`` sits in the zero-padded (n, m_max) array (the filter's ``_mask``).
Leading world axes are rows ``r`` of agent ``r % n``.
"""

from __future__ import annotations

import math

import numpy as np

from convex_nav._jit import entry, njit, use_compiled

__all__ = ["stack", "unstack", "correction_rows", "finish"]


@entry
def stack(U, rows, cols, lo, hi, out):  # type: ignore[no-untyped-def]
    """``out[w, k] = min(max(U[w * n + rows[k], cols[k]], lo[k]), hi[k])`` for worlds ``w`` (``U`` (B n, m_max),
    ``out`` (B, n_u)): the active entries, saturated."""
    n = U.shape[0] // out.shape[0]
    for w in range(out.shape[0]):
        for k in range(out.shape[1]):
            out[w, k] = min(max(U[w * n + rows[k], cols[k]], lo[k]), hi[k])


@entry
def unstack(u, rows, cols, out):  # type: ignore[no-untyped-def]
    """The inverse of :func:`stack` without the saturation: ``out`` (B n, m_max) zero-padded from ``u``
    (B, n_u)."""
    n = out.shape[0] // u.shape[0]
    out[:] = 0.0
    for w in range(u.shape[0]):
        for k in range(u.shape[1]):
            out[w * n + rows[k], cols[k]] = u[w, k]


@entry
def correction_rows(a, b, corr, moved, tol):  # type: ignore[no-untyped-def]
    """``corr[r] = ||b[r] - a[r]||`` per row (scaled by the largest entry when the squares could overflow)
    and ``moved[r] = corr[r] > tol``."""
    for r in range(a.shape[0]):
        big = 0.0
        sq = 0.0
        for k in range(a.shape[1]):
            d = b[r, k] - a[r, k]
            sq += d * d
            big = max(big, abs(d))
        if sq < 1e300:
            c = math.sqrt(sq)
        else:
            s = 0.0
            for k in range(a.shape[1]):
                t = (b[r, k] - a[r, k]) / big
                s += t * t
            c = big * math.sqrt(s)
        corr[r] = c
        moved[r] = c > tol


@entry
def finish(u, u_nom, rows, cols, u_safe, corr, moved, tol):  # type: ignore[no-untyped-def]
    """One world's :func:`unstack` of the safe inputs ``u`` (n_u,) into ``u_safe`` (n, m_max) and
    :func:`correction_rows` of the padded nominal ``u_nom`` (n_u,) against them, in one call."""
    unstack(u.reshape(1, -1), rows, cols, u_safe)
    nom = np.empty_like(u_safe)
    unstack(u_nom.reshape(1, -1), rows, cols, nom)
    correction_rows(nom, u_safe, corr, moved, tol)


use_compiled(globals())
