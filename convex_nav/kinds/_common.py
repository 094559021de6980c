"""Helpers shared by the kinds' kernels (:mod:`convex_nav.kinds`)."""

from __future__ import annotations

from convex_nav._jit import njit

inner = njit(cache=True, no_cpython_wrapper=True, inline="always")
"""The decorator of the kinds' kernels: called from kernels only, and inlined into their callers (numba's IR
inlining: a call into another module's compiled library is not inlined by LLVM, and cost the distance
core ~10 % when these were calls)."""


@inner
def ipow(x, n):
    """x ** n for an integer n >= 0 (binary exponentiation: exact signs, no libm pow)."""
    r = 1.0
    while n > 0:
        if n & 1:
            r *= x
        x *= x
        n >>= 1
    return r


@inner
def solve2(a11, a12, a21, a22, r1, r2):
    det = a11 * a22 - a12 * a21
    if det == 0.0:  # only for the two opposite rows of a segment piece, whose multipliers are unused
        return 0.0, 0.0
    return (r1 * a22 - a12 * r2) / det, (a11 * r2 - a21 * r1) / det


@inner
def rotate(c, s, x, y):
    """The body-frame vector (x, y) in the world frame (rotation with cosine c, sine s)."""
    return c * x - s * y, s * x + c * y
