"""Control-affine robot dynamics, one model per file (paper Sec. VIII-A, eqs. (36), (37))."""

from convex_nav.dynamics.base import Dynamics, wrap_angle
from convex_nav.dynamics.integrator import Integrator
from convex_nav.dynamics.unicycle import Unicycle

__all__ = ["Dynamics", "Integrator", "Unicycle", "wrap_angle"]
