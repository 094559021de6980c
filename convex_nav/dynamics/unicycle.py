"""Unicycle, paper eq. (37): ``x1_dot = v cos x3, x2_dot = v sin x3, x3_dot = omega``."""

from __future__ import annotations

import numbers
from dataclasses import dataclass
from typing import ClassVar

import numpy as np
from convex_nav.dynamics._closed_form import UNICYCLE, input_rows, step_rows
from convex_nav.validation import positive
from convex_nav.dynamics.base import RATE_MAX, Array, Dynamics, batch_rows

__all__ = ["Unicycle"]

_ZERO = np.zeros(1, dtype=np.int64)  # input_rows over one-row "worlds": agent 0 of each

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
    held_input_bounds: ClassVar[bool] = True
    closed_form: ClassVar[int] = UNICYCLE

    def __post_init__(self) -> None:
        object.__setattr__(self, "v_max", positive(self.v_max, "v_max", RATE_MAX))
        object.__setattr__(self, "omega_max", positive(self.omega_max, "omega_max", RATE_MAX))
        if self.v_min is not None:
            v = self.v_min
            if isinstance(v, (bool, np.bool_, str, bytes)) or not isinstance(v, numbers.Real):
                raise ValueError(f"v_min: must be a finite number, got {v!r}")
            vmin = float(v)
            if not np.isfinite(vmin) or vmin >= self.v_max or vmin < -RATE_MAX:
                raise ValueError(f"v_min: must be finite, at least -{RATE_MAX:g} and below v_max = {self.v_max}, "
                                 f"got {v!r}")
            object.__setattr__(self, "v_min", vmin)

    def _input_box(self) -> tuple[Array, Array]:
        vmin = -self.v_max if self.v_min is None else self.v_min
        lo = np.array([vmin, -self.omega_max])
        hi = np.array([self.v_max, self.omega_max])
        return lo, hi

    @property
    def speed_max(self) -> float:
        return float(max(self.v_max, abs(self.u_low[0])))

    @property
    def turn_rate_max(self) -> float:
        return self.omega_max

    @property
    def arc_bound(self) -> float:
        """``max |v|``: the centre runs on an arc, ``|p(tau) - p - tau v e(theta)| <= |v| |omega| tau^2 / 2``
        (``|e(theta + omega s) - e(theta)| <= |omega| s``)."""
        return self.speed_max

    @property
    def stop_input(self) -> Array | None:
        """``u = 0`` when reversing or standing is allowed (``v_min <= 0``); ``None`` when ``v_min > 0``:
        such a unicycle cannot stop."""
        return np.zeros(2) if self.u_low[0] <= 0.0 else None

    def f_batch(self, x: Array) -> Array:
        return np.zeros((x.shape[0], 3))

    def g_batch(self, x: Array) -> Array:
        xx, _ = batch_rows(x, None, 2)
        out = np.empty((xx.shape[0], 3, 2))
        input_rows(UNICYCLE, xx, _ZERO, 1, out)
        return out

    def step_batch(self, x: Array, u: Array, dt: float, substeps: int = 1) -> Array:
        """Closed form for constant ``(v, omega)``: an arc of a circle (exact; ``substeps`` ignored).

        With ``d = omega dt``: ``p' = p + v dt [A cos th - B sin th, A sin th + B cos th]``,
        ``th' = th + d``, where ``A = sin(d)/d`` and ``B = (1 - cos d)/d``; for ``|d| < 1e-2`` their
        series ``A = 1 - d^2/6 + d^4/120``, ``B = d/2 - d^3/24 + d^5/720`` (truncation below 1e-16, no cancellation).
        """
        xx, uu = batch_rows(x, u, self.input_dim)
        out = np.empty((xx.shape[0], 3))
        step_rows(UNICYCLE, xx, uu, float(dt), out)
        return out
