"""Single integrator on SE(2), paper eq. (36): ``x1_dot = v1, x2_dot = v2, x3_dot = omega``."""

from __future__ import annotations

from dataclasses import dataclass
from typing import ClassVar

import numpy as np

from convex_nav.dynamics._closed_form import INTEGRATOR, step_rows
from convex_nav.validation import positive
from convex_nav.dynamics.base import RATE_MAX, Array, Dynamics, batch_rows

__all__ = ["Integrator"]


@dataclass(frozen=True)
class Integrator(Dynamics):
    """Eq. (36): ``f(x) = 0``, ``g(x) = I_3``, input ``u = (v1, v2, omega)`` (world-frame velocity).

    Bounds: ``|v1|, |v2| <= v_max`` (m/s) and ``|omega| <= omega_max`` (rad/s).
    """

    v_max: float = 2.0
    """Largest speed along each world axis (m/s)."""
    omega_max: float = 1.0
    """Largest angular speed (rad/s)."""

    input_dim: ClassVar[int] = 3
    pose_independent: ClassVar[bool] = True
    held_input_bounds: ClassVar[bool] = True
    closed_form: ClassVar[int] = INTEGRATOR

    def __post_init__(self) -> None:
        object.__setattr__(self, "v_max", positive(self.v_max, "v_max", RATE_MAX))
        object.__setattr__(self, "omega_max", positive(self.omega_max, "omega_max", RATE_MAX))

    def _input_box(self) -> tuple[Array, Array]:
        hi = np.array([self.v_max, self.v_max, self.omega_max])
        return -hi, hi

    @property
    def speed_max(self) -> float:
        """``sqrt(2) v_max``: both axes at full speed."""
        return float(np.hypot(self.v_max, self.v_max))

    @property
    def turn_rate_max(self) -> float:
        return self.omega_max

    @property
    def arc_bound(self) -> float:
        """0: a held velocity moves the centre on a straight line."""
        return 0.0

    @property
    def stop_input(self) -> Array:
        """``u = 0`` (``x_dot = 0``)."""
        return np.zeros(3)

    def f_batch(self, x: Array) -> Array:
        return np.zeros((x.shape[0], 3))

    def g_batch(self, x: Array) -> Array:
        return np.broadcast_to(np.eye(3), (x.shape[0], 3, 3)).copy()

    def step_batch(self, x: Array, u: Array, dt: float, substeps: int = 1) -> Array:
        """Closed form for constant input: ``x + dt u`` (exact; ``substeps`` is ignored)."""
        xx, uu = batch_rows(x, u, self.input_dim)
        out = np.empty((xx.shape[0], 3))
        step_rows(INTEGRATOR, xx, uu, float(dt), out)
        return out
