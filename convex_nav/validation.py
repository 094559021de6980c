"""Argument validators shared by every layer: each returns the value in its canonical type or raises
``ValueError`` naming the argument (the Gymnasium / PettingZoo convention), never coerces silently.

``positive`` checks shape and dynamics parameters; the ``option_*`` functions check scenario and
environment options (a string such as ``"False"`` is never read as a truth value: command lines parse
their strings first).
"""

from __future__ import annotations

import numbers

import numpy as np

__all__ = ["OPTION_MAX", "option_bool", "option_count", "option_nonnegative", "option_positive", "positive"]


def positive(value: float, name: str, high: float = np.inf) -> float:
    """A positive finite real number (numpy scalars included; booleans and strings are not numbers here),
    at most ``high``."""
    if isinstance(value, (bool, np.bool_, str, bytes)) or not isinstance(value, numbers.Real):
        raise ValueError(f"{name}: must be a positive finite number, got {value!r}")
    v = float(value)
    if not np.isfinite(v) or v <= 0.0:
        raise ValueError(f"{name}: must be a positive finite number, got {value!r}")
    if v > high:
        raise ValueError(f"{name}: must be at most {high:g}, got {value!r}")
    return v


def _real(value: object, name: str, what: str) -> float:
    """``value`` as a float if it is a real number (not a bool, a string or an array), else ``ValueError``."""
    if isinstance(value, (bool, np.bool_)) or not isinstance(value, (int, float, np.integer, np.floating)):
        raise ValueError(f"{name}: must be {what}, got {value!r} ({type(value).__name__})")  # noqa: TRY004
    return float(value)


OPTION_MAX = 1e6
"""Largest value of a scenario's length or speed option (m, m/s, rad/s): the geometry's and the dynamics'
supported ranges (``convex_nav.geometry.LENGTH_MAX``, ``convex_nav.dynamics.base.RATE_MAX``)."""


def option_positive(value: object, name: str) -> float:
    """A positive finite float option of at most ``OPTION_MAX``, or ``ValueError`` naming it."""
    v = _real(value, name, "a positive finite number")
    if not np.isfinite(v) or v <= 0.0:
        raise ValueError(f"{name}: must be a positive finite number, got {value!r}")
    if v > OPTION_MAX:
        raise ValueError(f"{name}: must be at most {OPTION_MAX:g}, got {value!r}")
    return v


def option_nonnegative(value: object, name: str) -> float:
    """A finite float option in ``[0, OPTION_MAX]``, or ``ValueError`` naming it."""
    v = _real(value, name, "a finite number >= 0")
    if not np.isfinite(v) or v < 0.0:
        raise ValueError(f"{name}: must be a finite number >= 0, got {value!r}")
    if v > OPTION_MAX:
        raise ValueError(f"{name}: must be at most {OPTION_MAX:g}, got {value!r}")
    return v


def option_bool(value: object, name: str) -> bool:
    """A boolean option (``bool`` or ``numpy.bool_``), or ``ValueError`` naming it: a string such as
    ``"False"`` is not read as a truth value (command lines parse their strings first)."""
    if not isinstance(value, (bool, np.bool_)):
        raise ValueError(f"{name}: must be True or False, got {value!r} ({type(value).__name__})")  # noqa: TRY004
    return bool(value)


def option_count(value: object, name: str, low: int, high: int) -> int:
    """An integer option in ``[low, high]``, or ``ValueError`` naming it."""
    if isinstance(value, bool) or not isinstance(value, (int, np.integer)) or not low <= value <= high:
        raise ValueError(f"{name}: must be an integer in [{low}, {high}], got {value!r}")
    return int(value)
