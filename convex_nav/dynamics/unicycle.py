"""Unicycle, paper eq. (37): ``x1_dot = v cos x3, x2_dot = v sin x3, x3_dot = omega``."""

from __future__ import annotations

from dataclasses import dataclass
from functools import cached_property
from typing import ClassVar

import numpy as np

from convex_nav.dynamics.base import Array, Dynamics, _positive, wrap_angle

__all__ = ["Unicycle"]

# below this |omega dt| the arc formulas use their Taylor series (error ~ (omega dt)^6 / 5040)
_SERIES_BELOW = 1e-3


@dataclass(frozen=True)
class Unicycle(Dynamics):
    """Eq. (37): ``f(x) = 0``, ``g(x) = [[cos x3, 0], [sin x3, 0], [0, 1]]``, input ``u = (v, omega)``.

    Bounds: ``v_min <= v <= v_max`` (m/s; ``v_min`` defaults to ``-v_max``, reversing allowed) and
    ``|omega| <= omega_max`` (rad/s).
    """

    v_max: float = 2.0
    """Largest forward speed (m/s)."""
    omega_max: float = 1.0
    """Largest angular speed (rad/s)."""
    v_min: float | None = None
    """Smallest (most negative) speed (m/s); ``None`` means ``-v_max``."""

    input_dim: ClassVar[int] = 2

    def __post_init__(self) -> None:
        object.__setattr__(self, "v_max", _positive(self.v_max, "v_max"))
        object.__setattr__(self, "omega_max", _positive(self.omega_max, "omega_max"))
        if self.v_min is not None:
            try:
                vmin = float(self.v_min)
            except (TypeError, ValueError):
                raise ValueError(f"v_min: must be a finite number, got {self.v_min!r}") from None
            if not np.isfinite(vmin) or vmin >= self.v_max:
                raise ValueError(f"v_min: must be finite and below v_max = {self.v_max}, got {self.v_min!r}")
            object.__setattr__(self, "v_min", vmin)

    @cached_property
    def _bounds(self) -> tuple[Array, Array]:
        vmin = -self.v_max if self.v_min is None else self.v_min
        lo = np.array([vmin, -self.omega_max])
        hi = np.array([self.v_max, self.omega_max])
        lo.setflags(write=False)
        hi.setflags(write=False)
        return lo, hi

    @property
    def u_low(self) -> Array:
        return self._bounds[0]

    @property
    def u_high(self) -> Array:
        return self._bounds[1]

    def f_batch(self, x: Array) -> Array:
        return np.zeros((x.shape[0], 3))

    def g_batch(self, x: Array) -> Array:
        out = np.zeros((x.shape[0], 3, 2))
        out[:, 0, 0] = np.cos(x[:, 2])
        out[:, 1, 0] = np.sin(x[:, 2])
        out[:, 2, 1] = 1.0
        return out

    def step_batch(self, x: Array, u: Array, dt: float, substeps: int = 1) -> Array:
        """Closed form for constant ``(v, omega)``: an arc of a circle (exact; ``substeps`` ignored).

        With ``d = omega dt``: ``p' = p + v dt [A cos th - B sin th, A sin th + B cos th]`` where
        ``A = sin(d)/d`` and ``B = (1 - cos d)/d`` (series for small ``|d|``), ``th' = th + d``.
        """
        th = x[:, 2]
        v = u[:, 0]
        d = u[:, 1] * dt
        small = np.abs(d) < _SERIES_BELOW
        d_safe = np.where(small, 1.0, d)
        d2 = d * d
        A = np.where(small, 1.0 - d2 / 6.0 + d2 * d2 / 120.0, np.sin(d_safe) / d_safe)
        B = np.where(small, d * (0.5 - d2 / 24.0 + d2 * d2 / 720.0), (1.0 - np.cos(d_safe)) / d_safe)
        c, s = np.cos(th), np.sin(th)
        vdt = v * dt
        y = np.empty_like(x)
        y[:, 0] = x[:, 0] + vdt * (A * c - B * s)
        y[:, 1] = x[:, 1] + vdt * (A * s + B * c)
        y[:, 2] = wrap_angle(th + d)
        return y
