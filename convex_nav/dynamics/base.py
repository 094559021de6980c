"""Control-affine dynamics ``x_dot = f(x) + g(x) u`` on the pose ``x = (px, py, theta)``.

A model is a small frozen dataclass exposing pure ``f(x)``, ``g(x)`` and box input bounds
``u_low <= u <= u_high`` (paper Sec. VIII-A). :meth:`Dynamics.step` integrates one zero-order-hold
period ``dt``; the base class uses RK4 with ``substeps`` sub-steps, and models with a closed form for
constant inputs override :meth:`Dynamics.step_batch` with it. Angles are wrapped to ``[-pi, pi)``.

Every method is pure: it neither reads nor writes any state but its arguments. Speed and turn-rate bounds
lie in ``(0, RATE_MAX]`` (``RATE_MAX = 1e6`` m/s or rad/s): with the geometry's coordinate range and the
environment's ``dt <= 1e3`` s nothing a step computes can overflow.

What the sampled-data shield (:mod:`shields.sampled`) needs of a model held at a constant input ``u`` for
``tau`` seconds (``docs/sampled-data.md``), declared by ``held_input_bounds = True``:

* the heading turns at the constant rate ``theta_dot = (f(x) + g(x) u)[2]``;
* the position leaves its tangent line by at most ``arc_bound * |theta_dot| * tau**2 / 2``:
  ``|p(t + tau) - p(t) - tau * p_dot(t)| <= arc_bound |theta_dot| tau^2 / 2``;
* ``|p_dot| <= speed_max`` and ``|theta_dot| <= turn_rate_max`` over the input box;
* ``stop_input``: an input of the box that holds the pose still (``f + g u = 0``), or ``None`` for a
  model that cannot stop (the shield rejects those: its fallback must be certified).
"""

from __future__ import annotations

from abc import ABC, abstractmethod
from dataclasses import dataclass
from functools import cached_property
from typing import ClassVar

import numpy as np
from numpy.typing import ArrayLike, NDArray

from convex_nav.dynamics._closed_form import as_rows, check_code
from convex_nav.validation import positive

Array = NDArray[np.float64]

__all__ = ["RATE_MAX", "Dynamics", "wrap_angle"]

RATE_MAX = 1e6
"""Largest accepted speed (m/s) or turn rate (rad/s) bound."""


def batch_rows(x: ArrayLike, u: ArrayLike | None, m: int) -> tuple[Array, Array | None]:
    """Poses ``x`` (k, 3) and inputs ``u`` (k, m) as the compiled closed-form maps take them (C-contiguous
    writable float64; the compiled code reads them as such without checking): ``ValueError`` naming the
    argument for another shape."""
    xx = as_rows(x)
    if xx.ndim != 2 or xx.shape[1] != 3:
        raise ValueError(f"x: expected poses of shape (k, 3), got {xx.shape}")
    if u is None:
        return xx, None
    uu = as_rows(u)
    if uu.shape != (xx.shape[0], m):
        raise ValueError(f"u: expected inputs of shape ({xx.shape[0]}, {m}), got {uu.shape}")
    return xx, uu


def wrap_angle(theta: ArrayLike) -> Array:
    """Wrap angles to ``[-pi, pi)``."""
    return (np.asarray(theta, dtype=np.float64) + np.pi) % (2.0 * np.pi) - np.pi


@dataclass(frozen=True)
class Dynamics(ABC):
    """Base class of control-affine models ``x_dot = f(x) + g(x) u`` with box input bounds.

    Subclasses set ``input_dim`` and implement ``f``, ``g`` (and, for speed, the batched forms
    ``f_batch``/``g_batch``) and the bounds. Equal models (same type, same fields) compare equal, so
    an environment integrates all agents sharing a model in one :meth:`step_batch` call.
    """

    state_dim: ClassVar[int] = 3
    input_dim: ClassVar[int]
    pose_independent: ClassVar[bool] = False
    """``f`` and ``g`` are the same at every pose (callers may evaluate them once)."""
    held_input_bounds: ClassVar[bool] = False
    """The model meets the held-input contract of the module docstring (``arc_bound``, ``speed_max``,
    ``turn_rate_max``, ``stop_input``), which the sampled-data shield relies on."""
    closed_form: ClassVar[int] = -1
    """Code of the model's compiled closed-form step (:mod:`convex_nav.dynamics._closed_form`), which its
    ``step_batch`` runs and the environment runs for all agents in one call; -1: none (RK4). Any other value
    is a ``ValueError`` when the class is defined."""

    def __init_subclass__(cls, **kwargs: object) -> None:
        super().__init_subclass__(**kwargs)
        check_code(cls.__dict__.get("closed_form", -1), cls.__name__)

    # --- the model ------------------------------------------------------------------------------
    @abstractmethod
    def f_batch(self, x: Array) -> Array:
        """Drift ``f(x)`` for a batch of poses, (k, 3) -> (k, 3)."""

    @abstractmethod
    def g_batch(self, x: Array) -> Array:
        """Input matrix ``g(x)`` for a batch of poses, (k, 3) -> (k, 3, m)."""

    @abstractmethod
    def _input_box(self) -> tuple[Array, Array]:
        """The input bounds (low, high), each shape (m,)."""

    @cached_property
    def _bounds(self) -> tuple[Array, Array]:
        lo, hi = (np.array(v, dtype=np.float64) for v in self._input_box())
        lo.setflags(write=False)
        hi.setflags(write=False)
        return lo, hi

    @property
    def u_low(self) -> Array:
        """Lower input bounds, shape (m,) (read-only)."""
        return self._bounds[0]

    @property
    def u_high(self) -> Array:
        """Upper input bounds, shape (m,) (read-only)."""
        return self._bounds[1]

    # --- bounds under a held input (module docstring) ----------------------------------------------
    @property
    def speed_max(self) -> float:
        """Largest translational speed ``|p_dot|`` over the input box (m/s)."""
        raise NotImplementedError(f"{type(self).__name__} does not declare speed_max")

    @property
    def turn_rate_max(self) -> float:
        """Largest ``|theta_dot|`` over the input box (rad/s)."""
        raise NotImplementedError(f"{type(self).__name__} does not declare turn_rate_max")

    @property
    def arc_bound(self) -> float:
        """``c`` with ``|p(t + tau) - p(t) - tau p_dot(t)| <= c |theta_dot| tau^2 / 2`` under a held input."""
        raise NotImplementedError(f"{type(self).__name__} does not declare arc_bound")

    @property
    def stop_input(self) -> Array | None:
        """An input in the box that holds the pose still at every pose, or ``None`` if there is none."""
        return None

    def f(self, x: ArrayLike) -> Array:
        """Drift ``f(x)``, shape (3,)."""
        return self.f_batch(self._pose(x)[None])[0]

    def g(self, x: ArrayLike) -> Array:
        """Input matrix ``g(x)``, shape (3, m)."""
        return self.g_batch(self._pose(x)[None])[0]

    def xdot(self, x: ArrayLike, u: ArrayLike) -> Array:
        """``f(x) + g(x) u``, shape (3,)."""
        xx = self._pose(x)
        uu = self._input(u)
        return self.f(xx) + self.g(xx) @ uu

    def clip(self, u: ArrayLike) -> Array:
        """``u`` clipped to the input bounds."""
        return np.clip(self._input(u), self.u_low, self.u_high)

    # --- integration ------------------------------------------------------------------------------
    def step(self, x: ArrayLike, u: ArrayLike, dt: float, substeps: int = 1) -> Array:
        """Pose after holding ``u`` constant for ``dt`` seconds (angle wrapped), shape (3,).

        ``u`` is used as given (call :meth:`clip` first to respect the bounds).
        """
        xx = self._pose(x)
        uu = self._input(u)
        return self.step_batch(xx[None], uu[None], positive(dt, "dt"), substeps)[0]

    def step_batch(self, x: Array, u: Array, dt: float, substeps: int = 1) -> Array:
        """:meth:`step` for a batch: poses (k, 3), inputs (k, m) -> poses (k, 3). No validation here (the
        closed-form models check the shapes: ValueError, as their compiled maps read them unchecked).

        Default: classical RK4 with ``substeps`` equal sub-steps. Models with a closed form for
        constant inputs override this (and then ignore ``substeps``).
        """
        h = dt / substeps
        y = np.array(x, dtype=np.float64)
        for _ in range(substeps):
            k1 = self._rhs(y, u)
            k2 = self._rhs(y + 0.5 * h * k1, u)
            k3 = self._rhs(y + 0.5 * h * k2, u)
            k4 = self._rhs(y + h * k3, u)
            y = y + (h / 6.0) * (k1 + 2.0 * k2 + 2.0 * k3 + k4)
        y[:, 2] = wrap_angle(y[:, 2])
        return y

    def step_rk4(self, x: ArrayLike, u: ArrayLike, dt: float, substeps: int = 1) -> Array:
        """RK4 integration even for models with a closed form (the tests compare the two)."""
        xx = self._pose(x)
        uu = self._input(u)
        return Dynamics.step_batch(self, xx[None], uu[None], positive(dt, "dt"), substeps)[0]

    def _rhs(self, x: Array, u: Array) -> Array:
        return self.f_batch(x) + np.einsum("kij,kj->ki", self.g_batch(x), u)

    # --- validation -------------------------------------------------------------------------------
    def _pose(self, x: ArrayLike) -> Array:
        xx = np.asarray(x, dtype=np.float64)
        if xx.shape != (3,):
            raise ValueError(f"x: expected a pose of shape (3,), got {xx.shape}")
        if not np.all(np.isfinite(xx)):
            raise ValueError("x: contains NaN or inf")
        return xx

    def _input(self, u: ArrayLike) -> Array:
        uu = np.asarray(u, dtype=np.float64)
        if uu.shape != (self.input_dim,):
            raise ValueError(f"u: expected an input of shape ({self.input_dim},), got {uu.shape}")
        if not np.all(np.isfinite(uu)):
            raise ValueError("u: contains NaN or inf")
        return uu
