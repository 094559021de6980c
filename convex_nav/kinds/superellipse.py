"""Superellipses ``(x/a)^p + (y/b)^p <= 1`` for even ``p >= 4`` (:class:`convex_nav.geometry.Superellipse`)
and ellipses (``p = 2``, :class:`convex_nav.geometry.Ellipse`): one constraint. The kernels of
:mod:`convex_nav.kinds`."""

from __future__ import annotations

import numpy as np

from convex_nav._layout import KIND_SUPERELLIPSE as KIND
from convex_nav._layout import SE_A, SE_B, SE_P
from convex_nav.kinds._common import inner, ipow, rotate

__all__ = ["KIND", "constraints", "gradient", "multipliers", "support"]


@inner
def support(cnt, row, bx, by):
    """The support point in closed form (roots for p = 2, 3, 4; powers otherwise), feature 0, and the radius
    of curvature there (closed form for the ellipse; from the implicit function's derivatives otherwise,
    inf at the flat tips)."""
    a = row[SE_A]
    b = row[SE_B]
    p = row[SE_P]
    ip = int(p)
    ux = a * bx
    uy = b * by
    if ip == 2:
        nq = np.sqrt(ux * ux + uy * uy)
        vx = a * ux / nq
        vy = b * uy / nq
        # an ellipse's radius of curvature at its support point for the unit direction n:
        # a^2 b^2 / (a^2 n_x^2 + b^2 n_y^2)^(3/2); here n = (bx, by) / |(bx, by)|
        l2 = bx * bx + by * by
        ab = a * b
        return vx, vy, 0, ab * ab * l2 * np.sqrt(l2) / (nq * nq * nq)
    else:
        ax = abs(ux)
        ay = abs(uy)
        m = max(ax, ay)
        ax /= m
        ay /= m
        if ip == 4 or ip == 3:
            # with e = 1 / (p - 1) and c = |u|^e: |u|^(p / (p - 1)) = |u| c, and the support point
            # (|u| / ||u||_q)^e = c / S^(1/p), S = |u_x| c_x + |u_y| c_y (S in [1, 2]): by roots, where a
            # general power costs several times more
            if ip == 4:
                cx = np.cbrt(ax)
                cy = np.cbrt(ay)
                r = 1.0 / np.sqrt(np.sqrt(ax * cx + ay * cy))
            else:
                cx = np.sqrt(ax)
                cy = np.sqrt(ay)
                r = 1.0 / np.cbrt(ax * cx + ay * cy)
            vx = a * (cx * r)
            vy = b * (cy * r)
        else:
            q = p / (p - 1.0)
            e = 1.0 / (p - 1.0)
            nq = (ax**q + ay**q) ** (1.0 / q)
            vx = a * (ax / nq) ** e
            vy = b * (ay / nq) ** e
        if ux < 0:
            vx = -vx
        if uy < 0:
            vy = -vy
    # radius of curvature of phi = (x/a)^p + (y/b)^p - 1 = 0 at (vx, vy)
    gx = p * ipow(vx / a, ip - 1) / a
    gy = p * ipow(vy / b, ip - 1) / b
    hxx = p * (p - 1.0) * ipow(vx / a, ip - 2) / (a * a)
    hyy = p * (p - 1.0) * ipow(vy / b, ip - 2) / (b * b)
    den = hxx * gy * gy + hyy * gx * gx
    g2 = gx * gx + gy * gy
    if den <= 0.0:
        rho = np.inf
    else:
        rho = g2 * np.sqrt(g2) / den
    return vx, vy, 0, rho


@inner
def gradient(cnt, row, bx, by, k):
    a = row[SE_A]
    b = row[SE_B]
    p = row[SE_P]
    return p * ipow(bx / a, int(p) - 1) / a, p * ipow(by / b, int(p) - 1) / b


@inner
def constraints(cnt, row, bx, by, out):
    ip = int(row[SE_P])
    out[0] = ipow(bx / row[SE_A], ip) + ipow(by / row[SE_B], ip) - 1.0


@inner
def multipliers(cnt, row, c, s, bx, by, feat, edge, tx, ty, out):
    """The one constraint's multiplier."""
    gx, gy = gradient(cnt, row, bx, by, 0)
    gx, gy = rotate(c, s, gx, gy)
    out[0] = max((gx * tx + gy * ty) / (gx * gx + gy * gy), 0.0)
