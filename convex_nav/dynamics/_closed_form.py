"""The compiled closed-form steps of the models that have one (a held input over ``dt``), one row at a time.

A model declares its code in ``Dynamics.closed_form`` (``INTEGRATOR``, ``UNICYCLE``; -1: none, the RK4 of
the base class). Its ``step_batch`` runs :func:`step_rows`; the environment steps every agent of all its
worlds in one compiled call through :func:`step_row` when every model has a code
(:func:`convex_nav.env._step_agents`). One implementation of each closed form, so the two paths agree
bit for bit. Both models are drift-free (``f = 0``); :func:`input_rows` is their ``g`` (what ``g_batch``
returns and the shield's filter evaluates every step).
"""

from __future__ import annotations

import numpy as np

from convex_nav._jit import entry, njit, use_compiled

__all__ = ["CODES", "INTEGRATOR", "UNICYCLE", "as_rows", "check_code", "input_rows", "step_row", "step_rows"]

INTEGRATOR = 0
"""Eq. (36): ``x + dt u``."""
UNICYCLE = 1
"""Eq. (37): an arc of a circle (see :meth:`convex_nav.dynamics.Unicycle.step_batch`)."""
CODES = (INTEGRATOR, UNICYCLE)
"""The codes the kernels here implement; any other raises (a model without one declares -1)."""


def check_code(code: object, owner: str) -> int:
    """``code`` as a model's ``closed_form``: -1 or one of :data:`CODES`, else ``ValueError`` naming it."""
    if isinstance(code, bool) or not isinstance(code, (int, np.integer)) or (code != -1 and code not in CODES):
        raise ValueError(f"closed_form: {owner} declares {code!r}; the compiled closed forms are "
                         f"{', '.join(map(str, CODES))} (INTEGRATOR, UNICYCLE), or -1 for none (RK4)")
    return int(code)

# below this |omega dt| the arc formulas use their Taylor series
_SERIES_BELOW = 1e-2


def as_rows(a: object) -> np.ndarray:
    """``a`` as the kernels here take it: C-contiguous writable float64 (no copy when it is one already)."""
    x = np.ascontiguousarray(a, dtype=np.float64)
    return x if x.flags.writeable else x.copy()


@njit(cache=True)
def _wrap(th):  # type: ignore[no-untyped-def]
    return (th + np.pi) % (2.0 * np.pi) - np.pi


@njit(cache=True)
def step_row(code, x0, x1, x2, u0, u1, u2, dt):  # type: ignore[no-untyped-def]
    """The pose after holding the input ``(u0, u1[, u2])`` of the model ``code`` for ``dt`` from
    ``(x0, x1, x2)``, the angle wrapped to ``[-pi, pi)``."""
    if code == INTEGRATOR:
        return x0 + dt * u0, x1 + dt * u1, _wrap(x2 + dt * u2)
    if code != UNICYCLE:
        raise ValueError("step_row: unknown closed-form code (see convex_nav.dynamics._closed_form.CODES)")
    vdt = u0 * dt
    d = u1 * dt
    if abs(d) < _SERIES_BELOW:
        d2 = d * d
        A = 1.0 - d2 / 6.0 + d2 * d2 / 120.0
        B = d * (0.5 - d2 / 24.0 + d2 * d2 / 720.0)
    else:
        A = np.sin(d) / d
        B = (1.0 - np.cos(d)) / d
    c, s = np.cos(x2), np.sin(x2)
    return x0 + vdt * (A * c - B * s), x1 + vdt * (A * s + B * c), _wrap(x2 + d)


@entry
def step_rows(code, x, u, dt, out):  # type: ignore[no-untyped-def]
    """:func:`step_row` for poses ``x`` (k, 3) and inputs ``u`` (k, m) of one model into ``out`` (k, 3)."""
    m = u.shape[1]
    for k in range(x.shape[0]):
        out[k, 0], out[k, 1], out[k, 2] = step_row(code, x[k, 0], x[k, 1], x[k, 2], u[k, 0], u[k, 1],
                                                   u[k, 2] if m > 2 else 0.0, dt)


@entry
def input_rows(code, x, agents, n, G):  # type: ignore[no-untyped-def]
    """``g(x)`` of the drift-free model ``code`` (eq. (36) / (37); ``f = 0``) for the agents ``agents`` of
    every world: ``G[w * n + i, :, :m]`` at the pose ``x[w * n + i]`` (``x`` (B n, 3), ``G`` (B n, 3, m_max)),
    the other entries untouched."""
    for r0 in range(0, x.shape[0], n):
        for i in agents:
            r = r0 + i
            if code == INTEGRATOR:
                for a in range(3):
                    for b in range(3):
                        G[r, a, b] = 1.0 if a == b else 0.0
            elif code != UNICYCLE:
                raise ValueError("input_rows: unknown closed-form code (see convex_nav.dynamics._closed_form.CODES)")
            else:
                th = x[r, 2]
                G[r, 0, 0] = np.cos(th)
                G[r, 1, 0] = np.sin(th)
                G[r, 2, 0] = 0.0
                G[r, 0, 1] = 0.0
                G[r, 1, 1] = 0.0
                G[r, 2, 1] = 1.0


use_compiled(globals())
