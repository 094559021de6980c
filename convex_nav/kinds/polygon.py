"""Convex polygons (:class:`convex_nav.geometry.ConvexPolygon`): constraints ``n_k . b - c_k <= 0``, one per
edge (outward unit normal ``n_k``, offset ``c_k``), vertices counter-clockwise. The kernels of
:mod:`convex_nav.kinds`."""

from __future__ import annotations

import numpy as np

from convex_nav._layout import KIND_POLYGON as KIND
from convex_nav._layout import POLY_C, POLY_N, POLY_V
from convex_nav.kinds._common import inner, rotate, solve2

__all__ = ["KIND", "constraints", "gradient", "multipliers", "support"]


@inner
def support(cnt, row, bx, by):
    """The vertex of largest ``v . b`` (the first of equals), its index, radius of curvature 0."""
    best = -np.inf
    bi = 0
    for i in range(cnt):
        val = row[POLY_V + 2 * i] * bx + row[POLY_V + 2 * i + 1] * by
        if val > best:
            best = val
            bi = i
    return row[POLY_V + 2 * bi], row[POLY_V + 2 * bi + 1], bi, 0.0


@inner
def gradient(cnt, row, bx, by, k):
    """Edge k's outward normal (its constraint is linear)."""
    return row[POLY_N + 2 * k], row[POLY_N + 2 * k + 1]


@inner
def constraints(cnt, row, bx, by, out):
    for k in range(cnt):
        out[k] = row[POLY_N + 2 * k] * bx + row[POLY_N + 2 * k + 1] * by - row[POLY_C + k]


@inner
def _world(cnt, row, c, s, k):
    gx, gy = gradient(cnt, row, 0.0, 0.0, k)
    return rotate(c, s, gx, gy)


@inner
def multipliers(cnt, row, c, s, bx, by, feat, edge, tx, ty, out):
    """``edge >= 0``: that edge alone; else vertex ``feat`` (edges feat - 1 and feat)."""
    if edge >= 0:
        gx, gy = _world(cnt, row, c, s, edge)
        out[edge] = max((gx * tx + gy * ty) / (gx * gx + gy * gy), 0.0)
    else:
        k1 = (feat - 1) % cnt
        k2 = feat
        g1x, g1y = _world(cnt, row, c, s, k1)
        g2x, g2y = _world(cnt, row, c, s, k2)
        l1, l2 = solve2(g1x, g2x, g1y, g2y, tx, ty)
        out[k1] = max(l1, 0.0)
        out[k2] = max(l2, 0.0)
