"""Intersections of discs (:class:`convex_nav.geometry.DiscIntersection`): constraints
``|b - c_k|^2 - r_k^2 <= 0``, one per disc; the boundary is a cycle of arcs joined at corners (the row layout
of :mod:`convex_nav._layout`). The kernels of :mod:`convex_nav.kinds`."""

from __future__ import annotations

import numpy as np

from convex_nav._layout import (
    DI_ARC_OWN,
    DI_BIG,
    DI_C,
    DI_CORNER,
    DI_NARC,
    DI_NCORNER,
    DI_NE,
    DI_NS,
    DI_OWNER,
    DI_R,
)
from convex_nav._layout import KIND_DISCS as KIND
from convex_nav.kinds._common import inner, rotate, solve2

__all__ = ["KIND", "constraints", "gradient", "multipliers", "support"]


@inner
def support(cnt, row, bx, by):
    """The support point on an arc (feature: its disc k, radius of curvature r_k) or at a corner (feature
    100 + corner index, radius 0). Linear in the arcs."""
    nrm = np.sqrt(bx * bx + by * by)
    ux = bx / nrm
    uy = by / nrm
    best = -np.inf
    vx = 0.0
    vy = 0.0
    feat = -1
    rho = 0.0
    # an arc holds the support point when u lies between the outward normals at its two ends
    for m in range(int(row[DI_NARC])):
        big = row[DI_BIG + m]
        if big < 1.5:
            sx = row[DI_NS + 2 * m]
            sy = row[DI_NS + 2 * m + 1]
            ex = row[DI_NE + 2 * m]
            ey = row[DI_NE + 2 * m + 1]
            c1 = sx * uy - sy * ux  # cross(n_start, u)
            c2 = ux * ey - uy * ex  # cross(u, n_end)
            if big < 0.5:
                inside = c1 >= 0.0 and c2 >= 0.0
            else:  # the arc turns by more than pi: outside only in the (convex) complement
                inside = not (c1 < 0.0 and c2 < 0.0)
            if not inside:
                continue
        k = int(row[DI_ARC_OWN + m])
        r = row[DI_R + k]
        px = row[DI_C + 2 * k] + r * ux
        py = row[DI_C + 2 * k + 1] + r * uy
        val = px * ux + py * uy
        if val > best:
            best = val
            vx = px
            vy = py
            feat = k
            rho = r
    for m in range(int(row[DI_NCORNER])):
        px = row[DI_CORNER + 2 * m]
        py = row[DI_CORNER + 2 * m + 1]
        val = px * ux + py * uy
        if val > best:
            best = val
            vx = px
            vy = py
            feat = 100 + m
            rho = 0.0
    return vx, vy, feat, rho


@inner
def gradient(cnt, row, bx, by, k):
    return 2.0 * (bx - row[DI_C + 2 * k]), 2.0 * (by - row[DI_C + 2 * k + 1])


@inner
def constraints(cnt, row, bx, by, out):
    for k in range(cnt):
        ex = bx - row[DI_C + 2 * k]
        ey = by - row[DI_C + 2 * k + 1]
        out[k] = ex * ex + ey * ey - row[DI_R + k] ** 2


@inner
def _world(row, c, s, bx, by, k):
    gx, gy = gradient(0, row, bx, by, k)
    return rotate(c, s, gx, gy)


@inner
def multipliers(cnt, row, c, s, bx, by, feat, edge, tx, ty, out):
    """``feat < 100``: the arc of disc ``feat``; else corner ``feat - 100`` (its two discs)."""
    if feat < 100:
        gx, gy = _world(row, c, s, bx, by, feat)
        out[feat] = max((gx * tx + gy * ty) / (gx * gx + gy * gy), 0.0)
    else:
        m = feat - 100
        k1 = int(row[DI_OWNER + 2 * m])
        k2 = int(row[DI_OWNER + 2 * m + 1])
        g1x, g1y = _world(row, c, s, bx, by, k1)
        g2x, g2y = _world(row, c, s, bx, by, k2)
        l1, l2 = solve2(g1x, g2x, g1y, g2y, tx, ty)
        out[k1] = max(l1, 0.0)
        out[k2] = max(l2, 0.0)
