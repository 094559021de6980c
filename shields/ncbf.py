"""The NCBF safety filter: one centralised QP over all agents (paper Rem. 6).

``NCBFFilter.certify(poses, u_nominal) -> (u_safe, report)`` works without an environment. Per step:

1. broad phase: agent-agent and agent-obstacle pairs whose bounding discs are within the enforcement
   radius (Sec. VIII-C.1) enter the QP;
2. one batched call of the exact distance core gives h, the direction of separation, the multipliers and
   the witness sets;
3. a :class:`~shields.formulations.Formulation` turns each pair into linear constraints on the stacked
   inputs (and its own auxiliary variables). The default, ``"sampled"`` (:mod:`shields.sampled`), keeps
   every pair apart over the whole period ``dt`` for which the input is held, pairs already in contact
   included (they are pushed apart through their signed distance); ``"envelope"`` and ``"paper"`` are the
   continuous-time conditions ``h_dot >= -alpha(h - margin)`` at the sample (Rem. 5);
4. the QP ``min ||u - u_nom||^2`` subject to those rows and ``u in U`` is solved, with the inequality rows
   tightened by ``TIGHTEN (1 + |bound|)`` wherever the stop input allows (so an exact solver's answer
   meets the untightened rows despite its tolerance), and accepted if it meets the tightened rows to
   ``check_tol (1 + |bound|)``;
5. if it is infeasible (a pair below the margin that cannot be pushed out at the decay rate), the
   *relaxed* QP is solved: every row the stop input violates is relaxed to pass through the stop input
   (so that pair's bound can no longer drop below its value now) and keeps its target as a soft
   constraint with a slack penalised by ``recovery_weight``; the largest slack is reported. For models
   that can stop the relaxed QP is always feasible, so a world in trouble keeps moving out of it;
6. recovery (sampled formulation): when the relaxed QP leaves an overlapping pair without progress (two
   unicycles side by side, every turn forbidden by the conservative rotation bound, the nominal input
   pushing in), one of its unicycles is driven straight, forwards or backwards, its overlapping partners
   stopped, if that input keeps every row at its relaxed floor -- a point of the relaxed QP's own feasible
   set, which the QP's objective would not pick -- choosing the drive whose exact signed distance at the
   end of the period gains most (status ``'recovering'``, :meth:`recover`; ``docs/deadlock-resolution.md``);
7. only if a solver fails is the QP split into its independent groups of agents: each group is solved
   on its own and the agents of a group that still fails get their stop input (``x_dot = 0``: no pair
   of theirs gets closer), flagged in the report (``fallback``, ``held``) and counted.

Coupling (``ShieldConfig.coupling``). Every row couples at most two agents, ``a_i.u_i + a_j.u_j >= lo``. In
a jammed crowd the rows chain hundreds of agents into one group, and the central QP becomes one dense QP of
hundreds of variables. With ``'split'`` each such row is replaced by one row per agent,
``a_i.u_i >= a_i.u_i^stop - s e`` and ``a_j.u_j >= a_j.u_j^stop - (1 - s) e`` with ``e = a.u^stop - lo`` the
row's room at the stop input and ``s = split_share`` (:func:`shields._sparse.split_rows`): whatever meets both
halves meets the row, so every pair's certificate (the sampled formulation's period bound included) is
unchanged, and the stop input meets both halves whenever it meets the row, so each agent's QP is feasible
wherever the central one is at the stop input (and the relaxed stage relaxes each half to pass through the
stop input, so their sum passes through the row's value there). The QP is then one small QP per agent; it
is more conservative than the central one (a pair's room is shared by a fixed rule, not by the optimum).
``'auto'`` (default) splits above ``SPLIT_ABOVE`` = 64 agents. ``docs/decentralised-split.md`` derives it.

The QP's cost may weight the agents (``certify(..., weights=w)``: ``sum_i w_i ||u_i - u_nom,i||^2``):
:mod:`shields.deadlock` uses it for priorities; the rows, and every guarantee above, do not depend on it.

Models: every agent's model must have a stop input (``Dynamics.stop_input``); a model that cannot stop
(a unicycle with ``v_min > 0``) has no certified fallback and is rejected at construction. The sampled
formulation also needs the held-input contract (``Dynamics.held_input_bounds``).

Enforcement radius: a pair outside the radius is unconstrained for one step, during which its gap can
shrink by at most ``dt * (V_i + V_j)`` with ``V = speed_max + turn_rate_max * bounding_radius`` (every point
of a body moves at most that fast). :meth:`NCBFFilter.min_safe_radius` is that bound for the two fastest
agents plus ``sqrt(margin)``: a pair then enters the QP before it can reach the margin. The default radius is
``max(6 m, min_safe_radius)``; an explicit radius below ``min_safe_radius`` raises ``ValueError``.

Non-finite nominal inputs are rejected with ``ValueError`` naming the agent (the caller's bug should not
be hidden); finite out-of-bound nominal inputs are projected into U by the QP (entries beyond
``1e6`` times an input's range from its box are first saturated there, so the QP's data stay finite).
"""

from __future__ import annotations

import dataclasses
import numbers
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np
from numpy.typing import ArrayLike, NDArray

from convex_nav.distance import BatchResult, DistanceBatch
from convex_nav.dynamics._closed_form import UNICYCLE, input_rows
from convex_nav.geometry import ConvexPolygon, Shape
from convex_nav.broad_phase import pairs_within
from shields import _stages as ST
from shields._sparse import RowMatrix, excess, split_components, split_rows, tighten
from shields._stages import certify_worlds, relax_rows
from shields._warm import WarmStarts, pair_keys, warm_lookup
from shields._stacking import correction_rows, finish, stack, unstack
from shields.formulations import Blocks, Formulation, StepRows
from shields.qp import GoldfarbIdnaniBackend, QPBackend, make_backend
from shields.registry import FORMULATIONS, make_formulation

Array = NDArray[np.float64]

__all__ = ["NCBFFilter", "ShieldConfig", "ShieldReport", "correction", "fill_drift_and_input", "min_safe_radius"]

_SATURATE = 1e6  # nominal inputs beyond this many input ranges from the box are saturated there
COUPLINGS = ("auto", "central", "split")
SPLIT_ABOVE = 64
"""``coupling='auto'`` splits the rows of worlds with more agents than this (the central QP of a jammed crowd
of hundreds of agents is one dense QP of hundreds of variables: ~1 s a step at 256 agents here)."""
STALL_RISE = 1e-9
"""The recovery stage takes an overlapping pair whose certified h rises by less than this (times the square of
the bodies' bounding radii) over the period as stalled."""
RECOVERY_TOL = 1e-12
"""Roundoff allowance of the recovery stage's exact distances, relative to the larger bounding radius."""
_WORLD0 = np.zeros(1, np.int64)  # the world list of a single filter's compiled stages
TIGHTEN = 1e-9
"""Relative tightening of the inequality rows in the solve (module docstring, step 4): an exact solver's
solution then meets the untightened rows despite its own tolerance (1e-12 for the default solver, daqp's 1e-10)."""


def _real(value: Any, name: str, *, low: float = 0.0, strict: bool = True, none: bool = False) -> float | None:
    """A finite real number (numpy scalars included, booleans not) above ``low`` (or at least it)."""
    if value is None and none:
        return None
    if isinstance(value, (bool, np.bool_)) or not isinstance(value, numbers.Real):
        raise ValueError(f"{name}: must be a finite number, got {value!r}")
    v = float(value)
    if not np.isfinite(v) or (v <= low if strict else v < low):
        rel = ">" if strict else ">="
        raise ValueError(f"{name}: must be a finite number {rel} {low:g}, got {value!r}")
    return v


def fill_drift_and_input(pose_groups: Sequence[tuple[Any, Any]], X: Array, F: Array, G: Array) -> None:
    """f and g of the pose-dependent models at the poses ``X`` (..., n, 3) into ``F`` (..., n, 3) and ``G``
    (..., n, 3, m_max), one call per model over every leading axis (worlds of a :class:`shields.batch.FilterBatch`);
    ``pose_groups``: (model, int64 agent indices)."""
    Xc = np.ascontiguousarray(X)
    if not Xc.flags.writeable:  # a read-only view (the env's ``poses``): the compiled kernel takes writeable arrays
        Xc = Xc.copy()
    for d, ix in pose_groups:
        if d.closed_form >= 0 and G.flags.c_contiguous:  # drift-free (f = 0: F keeps its zeros), g compiled
            input_rows(d.closed_form, Xc.reshape(-1, 3), ix, X.shape[-2], G.reshape(-1, 3, G.shape[-1]))
            continue
        x = X[..., ix, :]
        flat = x.reshape(-1, 3)
        F[..., ix, :] = d.f_batch(flat).reshape(x.shape)
        G[..., ix, :, : d.input_dim] = d.g_batch(flat).reshape(*x.shape, d.input_dim)


def correction(U_sat: Array, u_safe: Array) -> tuple[Array, NDArray[np.bool_]]:
    """``||u_safe - u_nominal||`` per agent and whether it exceeds 1e-9, for inputs (..., n, m_max); the
    nominal as the QP saw it (saturated, zero padding: padding entries play no part, the norm is finite)."""
    a = np.ascontiguousarray(U_sat, dtype=np.float64)
    b = np.ascontiguousarray(u_safe, dtype=np.float64)
    corr = np.empty(a.shape[:-1])
    moved = np.empty(a.shape[:-1], np.bool_)
    # compiled: the norm without overflow for finite entries near the float limit
    correction_rows(a.reshape(-1, a.shape[-1]), b.reshape(-1, b.shape[-1]), corr.reshape(-1), moved.reshape(-1), 1e-9)
    return corr, moved


def min_safe_radius(shapes: Sequence[Shape], dynamics: Sequence[Any], dt: float, margin: float) -> float:
    """Smallest enforcement radius (m) such that no pair can go from outside it to ``h <= margin`` within
    one held period ``dt``: ``dt (V_1 + V_2) + sqrt(margin)`` for the two fastest agents, with
    ``V = speed_max + turn_rate_max * bounding_radius`` (static obstacles do not move)."""
    speed = sorted(float(d.speed_max) + float(d.turn_rate_max) * s.bounding_radius for s, d in zip(shapes, dynamics))
    top = speed[-2:] if len(speed) > 1 else speed + [0.0]
    return float(dt) * float(sum(top)) + float(np.sqrt(margin))


@dataclass(frozen=True)
class ShieldConfig:
    """Parameters of the NCBF filter."""

    alpha: float = 1.0
    """Gain of the linear class-K function alpha(h - margin) (eq. (7), Rem. 5); the sampled formulation
    decays h towards the margin by ``1 - exp(-alpha dt)`` per period."""
    margin: float = 0.1
    """epsilon_1^2 of Rem. 5 in m^2: the filter keeps h above it (0 allowed: then pairs never touch; the
    sampled formulation then keeps them at least ``1e-9 (r_i + r_j)`` apart, above the distance core's
    roundoff)."""
    radius: float | None = None
    """Enforcement radius R (m) between bounding discs (Sec. VIII-C.1); None: ``max(6 m, min_safe_radius)``.
    A radius below ``min_safe_radius`` raises ``ValueError``."""
    dt: float = 0.1
    """Control period (s) over which the safe input is held (zero-order hold); the wrappers set it to the
    environment's ``dt``."""
    formulation: str = "sampled"
    """'sampled' (default: safe over the whole held period, :mod:`shields.sampled`), 'envelope'
    (value-function gradient, continuous time) or 'paper' ((35) for polygon pairs, (16)/(23) otherwise)."""
    backend: str = "goldfarb_idnani"
    """QP back-end: 'goldfarb_idnani' (default: the compiled dual active-set solver; the QP stages of one
    world, or of a batch of worlds, then run in one compiled call, :mod:`shields._stages`), 'daqp' (the same
    method in daqp, called from Python per dense solve, see :mod:`shields.qp`) or 'osqp' (the whole sparse QP,
    set up once per sparsity pattern)."""
    eps: float = 1e-3
    """epsilon of the almost-active sets (22) and of (35d) ('paper')."""
    big_m: float = 1e3
    """M of (23h) / (35e) ('paper')."""
    check_tol: float = 1e-7
    """Tolerance of the post-solve check of every row and bound (relative: ``check_tol (1 + |bound|)``)."""
    lookahead: float = 0.5
    """'envelope': polygon pairs' vertex-edge pieces within distance + lookahead (m) get rows of their own
    (set it to at least the closing distance of a pair within one control period)."""
    recovery_weight: float = 1e4
    """Weight of the squared slack in the relaxed QP (used only when the QP is infeasible)."""
    coupling: str = "auto"
    """'central' (one QP over all agents, paper Rem. 6), 'split' (every two-agent row split into one row per
    agent that sum to it, so the QP falls apart into one small QP per agent: module docstring, step 4) or
    'auto' (default): 'split' above ``SPLIT_ABOVE`` agents for the formulations without auxiliary variables
    ('sampled', 'envelope'), else 'central'."""
    split_share: float = 0.5
    """'split': the share of a row's room at the stop input given to its first agent (the other gets the rest)."""
    timings: bool = False
    """Record wall-clock timings in the report (off by default: reports stay deterministic)."""

    def __post_init__(self) -> None:
        for name in ("alpha", "dt", "eps", "big_m", "check_tol", "recovery_weight"):
            object.__setattr__(self, name, _real(getattr(self, name), name))
        object.__setattr__(self, "radius", _real(self.radius, "radius", none=True))
        for name in ("lookahead", "margin"):
            object.__setattr__(self, name, _real(getattr(self, name), name, strict=False))
        if self.dt > 1e3:
            raise ValueError(f"dt: must be at most 1000 s, got {self.dt!r}")
        if not isinstance(self.timings, (bool, np.bool_)):
            raise ValueError(f"timings: must be a bool, got {self.timings!r}")
        object.__setattr__(self, "timings", bool(self.timings))
        if not isinstance(self.formulation, str) or self.formulation not in FORMULATIONS:
            raise ValueError(f"formulation: unknown {self.formulation!r}; valid: {sorted(FORMULATIONS)}")
        if not isinstance(self.backend, str):
            raise ValueError(f"backend: must be a string, got {self.backend!r}")
        make_backend(self.backend)  # validates the name
        if self.coupling not in COUPLINGS:
            raise ValueError(f"coupling: must be one of {', '.join(map(repr, COUPLINGS))}, got {self.coupling!r}")
        if self.coupling == "split" and self.formulation == "paper":
            raise ValueError("coupling: 'split' needs a formulation without auxiliary variables ('sampled' or "
                             "'envelope'); the 'paper' formulation's big-M rows couple through them")
        share = _real(self.split_share, "split_share", strict=False)
        if not 0.0 <= share <= 1.0:  # type: ignore[operator]
            raise ValueError(f"split_share: must be in [0, 1], got {self.split_share!r}")
        object.__setattr__(self, "split_share", share)


@dataclass(frozen=True)
class ShieldReport:
    """What one ``certify`` call did. Arrays are per agent unless said otherwise."""

    status: str
    """'solved', 'relaxed' (the QP was infeasible; the relaxed QP of the module docstring was solved),
    'recovering' (an overlapping pair the relaxed QP left stalled is driven apart, module docstring step 6),
    'unconstrained' (no pair in range), or 'fallback: <reason>' (a solver failed; see ``held``)."""
    fallback: bool
    """Some agents got their stop input because a solver failed (``held`` says which)."""
    intervened: NDArray[np.bool_]
    correction: Array
    """||u_safe - u_nominal|| per agent (physical units; nominal entries beyond 1e6 input ranges from the
    box count as saturated there, see the module docstring)."""
    h_min: Array
    """Smallest h of each agent over all its pairs (robots and obstacles; inf if none in range)."""
    colliding: bool
    """Some pair was already intersecting at this state."""
    num_pairs: int
    num_rows: int
    rebuilds: int
    """Solver set-ups so far (OSQP: one per new sparsity pattern; daqp needs none)."""
    pair_h: Array = field(repr=False)
    """h per enforced pair (in the order of ``pairs``)."""
    pairs: NDArray[np.int64] = field(repr=False)
    """Enforced pairs as indices into agents + obstacles (obstacle k has index n_agents + k)."""
    predicted_hdot: Array = field(repr=False)
    """The lower bound on h_dot the QP enforced per pair entering the QP, at the returned input (sampled
    formulation: the secant bound over the period, see :mod:`shields.sampled`)."""
    pair_distance: Array = field(default_factory=lambda: np.zeros(0), repr=False)
    """Signed distance per enforced pair (minus the penetration depth for intersecting pairs)."""
    pair_direction: Array = field(default_factory=lambda: np.zeros((0, 2)), repr=False)
    """(P, 2) unit direction of separation per enforced pair, from its first body towards its second (the
    distance core's optimal direction at this state; for a pair that intersects under a continuous-time
    formulation, the last one before it did, or zero)."""
    period_bound: Array = field(default_factory=lambda: np.zeros(0), repr=False)
    """Sampled formulation: per enforced pair a certified lower bound of the signed distance over the held
    period at the returned input (empty for the continuous-time formulations)."""
    slack: float = 0.0
    """Largest slack of the relaxed QP (0 unless ``status`` is ``'relaxed'`` or ``'recovering'``; units of the
    rows)."""
    held: NDArray[np.bool_] = field(default_factory=lambda: np.zeros(0, np.bool_), repr=False)
    """Agents given their stop input by the fallback."""
    timings: dict[str, float] | None = None



def positive_weights(weights: ArrayLike | None, shape: tuple[int, ...], meaning: str) -> Array | None:
    """The QP's per-agent cost weights checked: a float64 array of ``shape`` of finite numbers > 0, or
    ``ValueError`` naming ``weights`` (None stays None). ``meaning`` describes the axes for the message."""
    if weights is None:
        return None
    try:
        w = np.asarray(weights, dtype=np.float64)
    except (TypeError, ValueError):
        raise ValueError(f"weights: expected finite numbers > 0 of shape {shape} ({meaning}), "
                         f"got {type(weights).__name__}") from None
    if w.shape != shape or not (w.min() > 0.0 and w.max() < np.inf):  # (NaN fails both)
        raise ValueError(f"weights: expected finite numbers > 0 of shape {shape} ({meaning}), got {weights!r}")
    return w

class NCBFFilter:
    """NCBF-QP filter over agents with shapes and control-affine dynamics among static polygons."""

    def __init__(self, shapes: Sequence[Shape], dynamics: Sequence[Any],
                 obstacles: Sequence[ConvexPolygon] = (), obstacle_poses: ArrayLike | None = None,
                 config: ShieldConfig | None = None, agent_names: Sequence[str] | None = None,
                 alpha_fn: Callable[[Array], Array] | None = None):
        if config is not None and not isinstance(config, ShieldConfig):
            raise ValueError(f"config: expected a ShieldConfig, got {type(config).__name__}")
        self.config = config or ShieldConfig()
        self.shapes = tuple(shapes)
        self.dynamics = tuple(dynamics)
        n = len(self.shapes)
        if n == 0:
            raise ValueError("shapes: at least one agent is needed")
        for k, sh in enumerate(self.shapes):
            if not isinstance(sh, Shape):
                raise ValueError(f"shapes[{k}]: expected a convex_nav.geometry.Shape, got {type(sh).__name__}")
        if len(self.dynamics) != n:
            raise ValueError(f"dynamics: expected {n} models (one per shape), got {len(self.dynamics)}")
        self.obstacles = tuple(obstacles)
        m = len(self.obstacles)
        for k, ob in enumerate(self.obstacles):
            if not isinstance(ob, ConvexPolygon):
                raise ValueError(f"obstacles[{k}]: expected a ConvexPolygon, got {type(ob).__name__}")
        if obstacle_poses is None:
            op = np.zeros((m, 3))
        else:
            op = np.asarray(obstacle_poses, dtype=np.float64).reshape(-1, 3) if m else np.zeros((0, 3))
        if op.shape != (m, 3) or not np.all(np.isfinite(op)):
            raise ValueError(f"obstacle_poses: expected a finite array of shape ({m}, 3)")
        self.obstacle_poses = op
        self.names = tuple(agent_names) if agent_names is not None else tuple(f"agent_{i}" for i in range(n))
        if len(self.names) != n:
            raise ValueError(f"agent_names: expected {n} names, got {len(self.names)}")
        self.n = n
        self._alpha_fn = alpha_fn
        self._formulation: Formulation = make_formulation(self.config.formulation, self)
        for i, d in enumerate(self.dynamics):
            if getattr(d, "stop_input", None) is None:
                raise ValueError(
                    f"dynamics[{i}] ({d!r}, agent {self.names[i]!r}): the model has no input that stops it "
                    "(e.g. a unicycle with v_min > 0), so the shield has no certified fallback for it; "
                    "allow v_min <= 0")
            if self._formulation.needs_held_input_bounds and not getattr(d, "held_input_bounds", False):
                raise ValueError(
                    f"dynamics[{i}] ({type(d).__name__}): the {self.config.formulation!r} formulation needs "
                    "the held-input bounds of convex_nav.dynamics.base (held_input_bounds = True); use "
                    "formulation='envelope' or 'paper'")
        self.m_dims = np.array([d.input_dim for d in self.dynamics], dtype=np.int64)
        self.m_max = int(self.m_dims.max())
        self.u_offsets = np.concatenate([[0], np.cumsum(self.m_dims)]).astype(np.int64)
        self.n_u = int(self.u_offsets[-1])
        self.u_low = np.concatenate([np.asarray(d.u_low, float) for d in self.dynamics])
        self.u_high = np.concatenate([np.asarray(d.u_high, float) for d in self.dynamics])
        self.u_stop = np.concatenate([np.asarray(d.stop_input, float) for d in self.dynamics])
        self._stop_moves = bool(np.any(self.u_stop))  # a nonzero stop input (rows are linear in u)
        span = self.u_high - self.u_low
        self._u_sat = (self.u_low - _SATURATE * span, self.u_high + _SATURATE * span)
        self._Hd = np.full(self.n_u, 2.0)  # the cost ||u - u_nom||^2 = 1/2 u' (2 I) u - 2 u_nom' u + const
        self.radii = np.array([s.bounding_radius for s in self.shapes] + [o.bounding_radius for o in self.obstacles])
        need = self.min_safe_radius()
        if self.config.radius is None:
            self.radius = max(6.0, need)
        elif self.config.radius < need:
            raise ValueError(
                f"radius: {self.config.radius:g} m is below min_safe_radius = {need:.4g} m for dt = "
                f"{self.config.dt:g} s (a pair outside the radius could reach the margin within one period); "
                "pass radius >= min_safe_radius or radius=None")
        else:
            self.radius = float(self.config.radius)
        self._batch = DistanceBatch(list(self.shapes) + list(self.obstacles))
        self._all_poses = np.zeros((n + m, 3))
        self._all_poses[n:] = op
        self._backend: QPBackend | None = None
        # groups of agents sharing a dynamics model, for batched f and g
        groups: dict[Any, list[int]] = {}
        for i, d in enumerate(self.dynamics):
            groups.setdefault(d, []).append(i)
        self._groups: list[tuple[Any, Any]] = []
        for d, ix in groups.items():
            contiguous = ix == list(range(ix[0], ix[0] + len(ix)))
            self._groups.append((d, slice(ix[0], ix[0] + len(ix)) if contiguous else np.array(ix, dtype=np.int64)))
        self._warm_store, self._warm_world = WarmStarts(), 0  # (a batch may share its own: share_warm)
        self._mask = np.arange(self.m_max)[None, :] < self.m_dims[:, None]
        self._rows, self._cols = (np.ascontiguousarray(k, dtype=np.int64) for k in np.nonzero(self._mask))
        self._agent_of_var = np.repeat(np.arange(n), self.m_dims)
        c = self.config.coupling
        self.split = c == "split" or (c == "auto" and n > SPLIT_ABOVE and self.config.formulation != "paper")
        """Whether the rows are split per agent (``ShieldConfig.coupling``)."""
        self.fallback_count = 0
        self.relaxed_count = 0
        self.steps = 0
        self._recover_sign: dict[int, float] = {}  # per agent, the direction of its last recovery drive
        self._stage_params: dict[bool, tuple[Array, NDArray[np.int64], QPBackend]] = {}
        self._stage_out: tuple[NDArray[Any], ...] | None = None
        self._F = np.zeros((n, 3))
        self._G = np.zeros((n, 3, self.m_max))
        # models whose f and g do not depend on the pose are evaluated once, here
        origin = np.zeros((n, 3))
        for d, ix in self._groups:
            if d.pose_independent:
                self._F[ix] = d.f_batch(origin[ix])
                self._G[ix, :, : d.input_dim] = d.g_batch(origin[ix])
        agent_ix = np.arange(n, dtype=np.int64)
        self._pose_groups = [(d, agent_ix[ix]) for d, ix in self._groups if not d.pose_independent]

    # ------------------------------------------------------------------------------------------
    def __getstate__(self) -> dict[str, Any]:
        d = dict(self.__dict__)
        d["_backend"] = None  # solvers are rebuilt lazily after unpickling
        d["_stage_params"] = {}  # (they name the backend object)
        own = WarmStarts()  # its own warm starts, not a batch's store
        own.set_world(0, *(a.copy() for a in self.warm_starts))
        d["_warm_store"], d["_warm_world"] = own, 0
        return d

    @property
    def backend(self) -> QPBackend:
        if self._backend is None:
            self._backend = make_backend(self.config.backend)
        return self._backend

    @property
    def formulation(self) -> Formulation:
        return self._formulation

    # --- the working arrays a formulation or a batch of filters fills (shared, not copies) ----------------
    @property
    def all_poses(self) -> Array:
        """(n + m, 3) the poses of the agents (rows ``:n``, written at every step) and of the obstacles."""
        return self._all_poses

    @property
    def distance_batch(self) -> DistanceBatch:
        """The distance core's packed bodies (agents, then obstacles): ``kinds``, ``counts``, ``rows``."""
        return self._batch

    @property
    def warm_starts(self) -> tuple[NDArray[np.int64], Array]:
        """``(keys, dirs)``: the direction of separation of each pair enforced at the last step (the distance
        calls' warm starts and :meth:`pair_directions`), sorted by the pair's place in the pair list
        (:mod:`shields._warm`: memory linear in the pairs in range)."""
        return self._warm_store.world(self._warm_world)

    def warm_for(self, pairs: NDArray[np.int64]) -> Array:
        """(P, 2) the warm start of each of ``pairs`` (zero for a pair not enforced at the last step)."""
        keys, dirs = self.warm_starts
        return warm_lookup(keys, dirs, pairs, self.n, len(self.obstacles))

    def set_warm_starts(self, pairs: NDArray[np.int64], dirs: Array) -> None:
        """The warm starts after a step: ``dirs`` (P, 2) for the step's ``pairs`` (in pair-list order)."""
        self._warm_store.set_world(self._warm_world, pair_keys(pairs, self.n, len(self.obstacles)),
                                   np.ascontiguousarray(dirs, dtype=np.float64))

    def share_warm(self, store: WarmStarts, w: int, copy: bool = True) -> None:
        """Keep the warm starts as world ``w`` of ``store`` (a batch's): the filter reads and writes there from
        now on; its current ones are written there first (``copy=False``: the store holds them already)."""
        if not isinstance(store, WarmStarts) or not 0 <= w < store.num_worlds:
            raise ValueError(f"store, w: expected a WarmStarts and one of its worlds, got {type(store).__name__}, {w!r}")
        if copy:
            store.set_world(w, *(a.copy() for a in self.warm_starts))
        self._warm_store, self._warm_world = store, w

    @property
    def input_mask(self) -> NDArray[np.bool_]:
        """(n, m_max) the entries of the padded inputs that are some agent's input."""
        return self._mask

    @property
    def input_index(self) -> tuple[NDArray[np.int64], NDArray[np.int64]]:
        """(agent, entry) of every stacked input, in the QP's order (the nonzeros of :attr:`input_mask`)."""
        return self._rows, self._cols

    @property
    def saturation(self) -> tuple[Array, Array]:
        """The box the nominal inputs are saturated to before the QP (the input box widened a little)."""
        return self._u_sat

    @property
    def agent_of_var(self) -> NDArray[np.int64]:
        """(n_u,) the agent of each stacked input."""
        return self._agent_of_var

    @property
    def pose_groups(self) -> list[tuple[Any, NDArray[np.int64]]]:
        """(model, agent indices) of the models whose f and g depend on the pose (evaluated at every step)."""
        return self._pose_groups

    @property
    def custom_alpha(self) -> bool:
        """A class-K function other than the linear ``config.alpha * x`` was given."""
        return self._alpha_fn is not None

    def alpha(self, x: Array) -> Array:
        """The class-K function applied to h - margin (linear by default)."""
        if self._alpha_fn is not None:
            return np.asarray(self._alpha_fn(x), dtype=np.float64)
        return self.config.alpha * x

    def min_safe_radius(self, dt: float | None = None) -> float:
        """Enforcement radius so that no pair can go from outside it to h <= margin in one period
        (``config.dt`` unless given); see :func:`min_safe_radius`."""
        period = self.config.dt if dt is None else _real(dt, "dt")
        return min_safe_radius(self.shapes, self.dynamics, float(period), self.config.margin)

    # ------------------------------------------------------------------------------------------
    def _check(self, poses: ArrayLike, u_nominal: ArrayLike) -> tuple[Array, Array]:
        if (isinstance(poses, np.ndarray) and isinstance(u_nominal, np.ndarray) and poses.shape == (self.n, 3)
                and u_nominal.shape == (self.n, self.m_max) and poses.dtype == np.float64
                and u_nominal.dtype == np.float64 and np.isfinite(poses).all()
                and np.isfinite(u_nominal[self._mask]).all()):
            return poses, u_nominal  # fast path: well-formed input (the checks below name the culprit)
        if np.iscomplexobj(poses) or np.iscomplexobj(u_nominal if not isinstance(u_nominal, dict) else 0.0):
            raise ValueError("state, u_nominal: complex values are not poses or inputs")
        try:
            X = np.asarray(poses, dtype=np.float64)
        except (TypeError, ValueError):
            raise ValueError(f"state: expected poses of shape ({self.n}, 3), got {type(poses).__name__}") from None
        if X.shape != (self.n, 3):
            raise ValueError(f"state: expected poses of shape ({self.n}, 3), got {X.shape}")
        bad = ~np.all(np.isfinite(X), axis=1)
        if bad.any():
            raise ValueError(f"state: non-finite pose for agent {self.names[int(np.argmax(bad))]!r}")
        if isinstance(u_nominal, dict):
            missing = [a for a in self.names if a not in u_nominal]
            extra = [a for a in u_nominal if a not in self.names]
            if missing or extra:
                raise ValueError(f"u_nominal: missing agents {missing}, unknown agents {extra}")
            rows = []
            for i, a in enumerate(self.names):
                if np.iscomplexobj(u_nominal[a]):
                    raise ValueError(f"u_nominal: agent {a!r}: complex values are not inputs")
                try:
                    ui = np.asarray(u_nominal[a], dtype=np.float64).reshape(-1)
                except (TypeError, ValueError):
                    raise ValueError(f"u_nominal: agent {a!r} needs {self.m_dims[i]} numbers") from None
                if ui.shape[0] < self.m_dims[i]:
                    raise ValueError(f"u_nominal: agent {a!r} needs {self.m_dims[i]} inputs, got {ui.shape[0]}")
                rows.append(np.pad(ui[: self.m_dims[i]], (0, self.m_max - self.m_dims[i])))
            U = np.stack(rows)
        else:
            try:
                U = np.asarray(u_nominal, dtype=np.float64)
            except (TypeError, ValueError):
                raise ValueError(f"u_nominal: expected an array of shape ({self.n}, {self.m_max}), got "
                                 f"{type(u_nominal).__name__}") from None
            if U.shape != (self.n, self.m_max):
                raise ValueError(f"u_nominal: expected shape ({self.n}, {self.m_max}) (padded), got {U.shape}")
        bad = ~np.all(np.isfinite(U) | ~self._mask, axis=1)
        if bad.any():
            raise ValueError(f"u_nominal: non-finite input for agent {self.names[int(np.argmax(bad))]!r}")
        return X, U

    def _stack(self, U: Array) -> Array:
        """The active entries of the padded inputs ``U`` (n, m_max), saturated at the 1e6-range box."""
        out = np.empty(self.n_u)
        stack(np.ascontiguousarray(U), self._rows, self._cols, self._u_sat[0], self._u_sat[1], out.reshape(1, -1))
        return out

    def _unstack(self, u: Array) -> Array:
        """The stacked inputs ``u`` (n_u,) as a zero-padded (n, m_max) array."""
        out = np.empty((self.n, self.m_max))
        unstack(u.reshape(1, -1), self._rows, self._cols, out)
        return out

    def candidate_pairs(self, X: Array) -> NDArray[np.int64]:
        """Pairs (agent-agent, agent-obstacle) whose bounding discs are within the enforcement radius."""
        P = self._all_poses
        P[: self.n] = X
        return pairs_within(P, self.n, self.radii, self.radius)

    def distances(self, X: Array, pairs: NDArray[np.int64], warm: Array | None = None) -> BatchResult:
        """The distance core on ``pairs`` at poses ``X``, warm started from ``warm`` (default :meth:`warm_for`)."""
        P = self._all_poses
        P[: self.n] = X
        warm = self.warm_for(pairs) if warm is None else warm
        res = self._batch.compute(P, pairs, warm_start=warm, validate=False, lookahead=self.config.lookahead)
        return res

    def pair_directions(self, pairs: NDArray[np.int64]) -> Array:
        """(P, 2) the direction of separation of each pair at the last step (``ShieldReport.pair_direction``)."""
        if pairs.shape[0] == 0:
            return np.zeros((0, 2))
        return self.warm_for(pairs)

    def drift_and_input(self, X: Array) -> tuple[Array, Array]:
        """f (n, 3) and g (n, 3, m_max) (zero-padded) at the poses X."""
        fill_drift_and_input(self._pose_groups, X, self._F, self._G)
        return self._F, self._G

    def reset(self) -> None:
        """Forget the episode: warm starts, the solver's state, the counters and the formulation's
        diagnostics become those of a newly built filter (the shields call this at every reset)."""
        self._warm_store.set_world(self._warm_world, np.zeros(0, np.int64), np.zeros((0, 2)))  # (a batch's too)
        self._backend = None
        self._stage_params = {}  # (from the backend's tolerances)
        self.fallback_count = self.relaxed_count = self.steps = 0
        self._formulation = make_formulation(self.config.formulation, self)
        self._recover_sign = {}

    # ------------------------------------------------------------------------------------------
    def certify(self, state: ArrayLike, u_nominal: ArrayLike, weights: ArrayLike | None = None
                ) -> tuple[Array, ShieldReport]:
        """Project ``u_nominal`` (n, m_max) padded physical inputs -- or a dict agent -> input -- onto
        the NCBF-safe set at poses ``state`` (n, 3). Returns the safe inputs (n, m_max) and a report.

        ``weights`` (n,) positive, optional: the QP's cost becomes ``sum_i w_i ||u_i - u_nominal_i||^2``
        (default all 1), so that agents of small weight give way to the others (:mod:`shields.deadlock`'s
        priorities); the rows, and so the guarantee, do not depend on it."""
        X, U = self._check(state, u_nominal)
        return self.certify_checked(X, U, self.check_weights(weights))

    def check_weights(self, weights: ArrayLike | None) -> Array | None:
        """``weights`` as a float64 (n,) array, or ``ValueError`` naming it (None stays None)."""
        return positive_weights(weights, (self.n,), "one per agent")

    def certify_checked(self, X: Array, U: Array, weights: Array | None = None) -> tuple[Array, ShieldReport]:
        """:meth:`certify` on checked input: poses (n, 3), padded inputs (n, m_max), finite float64, and
        checked weights or None (the shield wrappers pass the environment's own poses and validated actions)."""
        cfg = self.config
        t0 = time.perf_counter() if cfg.timings else 0.0
        self.steps += 1
        u_nom = self._stack(U)
        F, G = self.drift_and_input(X)
        st = self._formulation.step(X, F, G)
        t1 = time.perf_counter() if cfg.timings else 0.0
        if st.blocks is None:
            u = np.minimum(np.maximum(u_nom, self.u_low), self.u_high)
            zero = {"distance_s": 0.0, "assembly_s": 0.0, "qp_s": 0.0}
            return self._finish(u_nom, u, "unconstrained", st, None, None, 0.0, None, t0, zero)
        blocks = st.blocks
        v, status, slack, held = self.solve_rows(blocks, u_nom, self.cost_diagonal(weights), st, X)
        t3 = time.perf_counter() if cfg.timings else 0.0
        timings = {"distance_s": t1 - t0, "assembly_s": 0.0, "qp_s": t3 - t1} if cfg.timings else {}
        return self._finish(u_nom, v[: self.n_u].copy(), status, st, blocks, v, slack, held, t0, timings)

    def cost_diagonal(self, weights: Array | None) -> Array:
        """The QP's Hessian diagonal over the stacked inputs: ``2 w_i`` on agent i's inputs (``2`` without weights)."""
        return self._Hd if weights is None else 2.0 * np.repeat(weights, self.m_dims)

    # --- the QP stages of the module docstring -------------------------------------------------
    def solve_rows(self, blocks: Blocks, u_nom: Array, hd: Array | None = None, step: StepRows | None = None,
                   X: Array | None = None) -> tuple[Array, str, float, NDArray[np.bool_] | None]:
        """(solution vector, status, largest slack, held agents or None): the QP stages, then the
        formulation's floor (``Blocks.floor``: the sampled rows' values at the solution may fall short of
        what the stages promise by the solver's acceptance tolerance -- ~1e-13 m at contact -- and the
        solution is then moved towards the stop input until they do not), then -- given the step and the
        poses -- the recovery stage of :meth:`recover` for overlapping pairs the relaxed QP left stalled."""
        hd = self._Hd if hd is None else hd
        if self.compiled_stages(blocks):
            v, status, slack, held = self._solve_compiled(blocks, u_nom, hd)
        else:
            v, status, slack, held = self._solve_stages(self._split_blocks(blocks) if self.split else blocks, u_nom,
                                                        hd)
            if blocks.floor is not None:
                v[: self.n_u] = blocks.floor(v[: self.n_u], self.u_stop)
        if status == "relaxed" and step is not None and X is not None and step.colliding and blocks.owner is not None:
            u = self.recover(blocks, step, X, v[: self.n_u])
            if u is not None:
                v[: self.n_u] = u
                status = "recovering"
        return v, status, slack, held

    def compiled_stages(self, blocks: Blocks) -> bool:
        """Whether :meth:`solve_rows` runs the stages in one compiled call (:mod:`shields._stages`): with the
        default backend (:class:`shields.qp.GoldfarbIdnaniBackend`), for rows without auxiliary variables or
        disjunctions ('sampled', 'envelope')."""
        return (type(self.backend) is GoldfarbIdnaniBackend and blocks.n_aux == 0 and not blocks.branches
                and (blocks.floor is None or blocks.floor_rows is not None))

    def stage_parameters(self, floor: bool) -> tuple[Array, NDArray[np.int64]]:
        """The float and integer parameters of :func:`shields._stages.certify_worlds` for this filter (its
        configuration, its backend's tolerances; ``floor``: apply the sampled formulation's floor)."""
        key = bool(floor)
        got = self._stage_params.get(key)
        if got is None or got[2] is not self.backend:  # (a backend swapped in brings its own tolerances)
            be = self.backend
            cfg = self.config
            fp = np.zeros(7)
            fp[ST.FP_TIGHTEN], fp[ST.FP_CHECK_TOL], fp[ST.FP_DENSE_TOL] = TIGHTEN, cfg.check_tol, be.primal_tol
            fp[ST.FP_ADD_TOL], fp[ST.FP_GROUP_TOL] = be.add_tol, be.group_tol
            fp[ST.FP_RECOVERY_WEIGHT], fp[ST.FP_SHARE] = cfg.recovery_weight, cfg.split_share
            ip = np.zeros(5, np.int64)
            ip[ST.IP_MAX_ITER], ip[ST.IP_DENSE_BELOW] = be.group_max_iter, be.dense_below
            ip[ST.IP_STOP_MOVES], ip[ST.IP_SPLIT], ip[ST.IP_FLOOR] = self._stop_moves, self.split, bool(floor)
            got = self._stage_params[key] = (fp, ip, be)
        return got[0], got[1]

    def stage_outcome(self, code: int, reason: int, detail: float) -> str:
        """The status text of a world's compiled stages (and the filter's counters updated, as the Python
        stages do)."""
        if code == ST.SOLVED:
            return "solved"
        if code == ST.RELAXED:
            self.relaxed_count += 1
            return "relaxed"
        self.fallback_count += 1
        return f"fallback: {ST.reason_text(reason, detail)}"

    def _solve_compiled(self, blocks: Blocks, u_nom: Array, hd: Array
                        ) -> tuple[Array, str, float, NDArray[np.bool_] | None]:
        """The stages and the floor for this one world in the compiled call a batch of worlds makes."""
        C = blocks.C if isinstance(blocks.C, RowMatrix) else RowMatrix.from_dense(blocks.C)
        R = C.shape[0]
        if blocks.floor_rows is not None:
            drift, base, npairs = blocks.floor_rows
            owner = blocks.owner
        else:
            drift = base = np.zeros(R)
            owner, npairs = np.zeros(R, np.int64), 0
        fp, ip = self.stage_parameters(blocks.floor_rows is not None)
        if self._stage_out is None:  # the call's pointers and outputs, reused (the kernel writes every output)
            self._stage_out = (np.zeros((3, 2), np.int64), np.empty((1, self.n_u)), np.empty(1, np.int64),
                               np.empty(1, np.int64), np.empty(1), np.empty(1), np.empty((1, self.n), np.bool_),
                               np.empty((1, 3), np.int64))
        ptr, u, code, reason, detail, slack, held, stats = self._stage_out
        ptr[0, 1], ptr[1, 1], ptr[2, 1] = R, C.indices.shape[0], npairs
        held[...] = False
        certify_worlds(_WORLD0, ptr[0], ptr[1], ptr[2], C.indptr, C.indices, C.data, blocks.lo, blocks.hi, drift, base,
                       owner, np.ascontiguousarray(hd).reshape(1, -1), u_nom.reshape(1, -1), self.u_low, self.u_high,
                       self.u_stop, self._agent_of_var, fp, ip, u, code, reason, detail, slack, held, stats)
        be = self.backend  # the working-set statistics of stage 1 (a FilterBatch's steps leave them as they are)
        be.last_rounds, be.last_groups, be.last_largest = stats[0].tolist()
        status = self.stage_outcome(int(code[0]), int(reason[0]), float(detail[0]))
        return u[0].copy(), status, float(slack[0]), (held[0].copy() if code[0] == ST.FALLBACK else None)

    def _split_blocks(self, blocks: Blocks) -> Blocks:
        """``blocks`` with every two-agent row split into one row per agent (:func:`shields._sparse.split_rows`);
        the QP is then one small QP per agent, which the working set solves in one compiled call."""
        C = blocks.C if isinstance(blocks.C, RowMatrix) else RowMatrix.from_dense(blocks.C)
        n_aux = blocks.n_aux
        v_stop = np.concatenate([self.u_stop, np.zeros(n_aux)]) if n_aux else self.u_stop
        indptr, indices, data, lo, hi = split_rows(C.indptr, C.indices, C.data, blocks.lo, blocks.hi, v_stop,
                                                   self._agent_of_var, self.config.split_share)
        return dataclasses.replace(blocks, C=RowMatrix(indptr, indices, data, C.n_cols), lo=lo, hi=hi, branches=None,
                                   owner=None)

    RECOVERY_SPEEDS = (1.0, -1.0, 0.5, -0.5, 0.25, -0.25)
    """Recovery candidates: a unicycle's speed as a fraction of its top speed (module docstring, step 6)."""

    def recover(self, blocks: Blocks, step: StepRows, X: Array, u: Array) -> Array | None:
        """Overlapping pairs the relaxed QP leaves without progress (a unicycle whose every turn the rotation
        bound forbids, and whose nominal input pushes in): try driving one of their unicycles straight,
        forwards or backwards (``RECOVERY_SPEEDS``, turn rate 0), its overlapping partners stopped. A
        candidate is accepted only if every row it touches keeps its relaxed floor ``min(target, value at the
        stop input)`` exactly -- the relaxed QP's own feasible set, so its certificate is the rows' (for the
        pair itself, with no turn, the rows ask that the relative translation does not decrease the separation
        along the direction fixed at the sample). Among those it takes the one whose exact signed distance at
        the end of the period gains most; on a plateau (bodies sliding side by side along each other, where the
        penetration stays the same until their ends pass) the one that keeps the last recovery's direction, so
        that the slide goes on to where the distance grows. Returns the inputs, or None (the relaxed answer
        stands)."""
        pairs, sd = step.pairs, step.distance
        n = self.n
        over = np.flatnonzero(sd < 0.0)
        if over.size == 0 or blocks.predicted_hdot is None:
            return None
        gain_now = blocks.predicted_hdot(np.concatenate([u, np.zeros(blocks.n_aux)]))
        size = self.radii[pairs[:, 0]] + self.radii[pairs[:, 1]]
        # no progress: the certified h of the pair rises by less than STALL_RISE (size^2) over the period
        stalled = [q for q in over if not gain_now[q] * self.config.dt > STALL_RISE * size[q] ** 2]
        movers = sorted({int(a) for q in stalled for a in pairs[q] if a < n
                         and self.dynamics[a].closed_form == UNICYCLE})
        if not movers:
            return None
        C = blocks.C if isinstance(blocks.C, RowMatrix) else RowMatrix.from_dense(blocks.C)
        floor = np.minimum(blocks.lo, C @ self.u_stop)
        row_of_entry = np.repeat(np.arange(C.shape[0]), np.diff(C.indptr))
        best: tuple[tuple[float, float, float], Array, int, float] | None = None
        for i in movers:
            mine = [int(q) for q in over if i in pairs[q]]
            partners = sorted({int(a) for q in mine for a in pairs[q] if a != i and a < n})
            d = self.dynamics[i]
            o = self.u_offsets[i]
            changed = np.concatenate([np.arange(o, o + d.input_dim)] +
                                     [np.arange(self.u_offsets[j], self.u_offsets[j + 1]) for j in partners])
            touched = np.unique(row_of_entry[np.isin(C.indices, changed)])
            tol = RECOVERY_TOL * float(np.max(self.radii[pairs[mine]]))
            tried: set[float] = set()
            for f in self.RECOVERY_SPEEDS:
                v = float(np.clip(f * d.u_high[0], d.u_low[0], d.u_high[0]))
                if v == 0.0 or v in tried:  # (a box without reversing clips the backward candidates to 0)
                    continue
                tried.add(v)
                c = u.copy()
                c[o: o + 2] = (v, 0.0)
                for j in partners:
                    c[self.u_offsets[j]: self.u_offsets[j + 1]] = self.u_stop[self.u_offsets[j]: self.u_offsets[j + 1]]
                if not np.all((C @ c)[touched] >= floor[touched]):
                    continue
                P = self._all_poses.copy()
                P[: n] = X
                P[i] = d.step_batch(X[i: i + 1], c[None, o: o + 2], self.config.dt)[0]
                r = self._batch.compute(P, np.ascontiguousarray(pairs[mine]), validate=False)
                gain = float((np.where(r.intersecting, -r.penetration, r.distance) - sd[mine]).sum())
                # a gain first; on a plateau keep the direction of the last recovery, then the faster drive
                same = float(np.sign(v) == self._recover_sign.get(i, 1.0))
                key = (gain if gain > tol else 0.0, same, abs(v))
                if best is None or key > best[0]:
                    best = (key, c, i, float(np.sign(v)))
        if best is None:
            return None
        self._recover_sign[best[2]] = best[3]
        return best[1]

    def _solve_stages(self, blocks: Blocks, u_nom: Array, hd: Array
                      ) -> tuple[Array, str, float, NDArray[np.bool_] | None]:
        """The stages for the cost ``1/2 u' diag(hd) u - (hd * u_nom)' u`` (``hd = 2 w``: the weighted distance
        ``sum w_k (u_k - u_nom,k)^2`` up to a constant)."""
        n_aux = blocks.n_aux
        C = blocks.C if isinstance(blocks.C, RowMatrix) else RowMatrix.from_dense(blocks.C)
        if n_aux:
            c = np.concatenate([-hd * u_nom, np.zeros(n_aux)])
            Hd = np.concatenate([hd, np.full(n_aux, 2.0 * blocks.aux_weight)])
            v_stop = np.concatenate([self.u_stop, np.zeros(n_aux)])
        else:
            c, Hd, v_stop = -hd * u_nom, hd, self.u_stop
        at_stop = C @ v_stop if self._stop_moves or n_aux else np.zeros(C.shape[0])
        # disjunctive constraints (the (23g) branches of shields.paper): solve every variant of the bounds,
        # keep the checked solution of least cost
        variants = blocks.branches or [(blocks.aux_lo, blocks.aux_hi, blocks.lo, blocks.hi)]
        best: tuple[float, Array] | None = None
        reason = "no branch"
        for aux_lo, aux_hi, lo, hi in variants:
            vlo, vhi = self._var_box(aux_lo, aux_hi)
            x, reason = self._solve_checked(Hd, c, C, lo, hi, vlo, vhi, at_stop)
            if x is None:
                continue
            cost = float(0.5 * Hd @ (x * x) + c @ x) if len(variants) > 1 else 0.0
            if best is None or cost < best[0]:
                best = (cost, x)
        if best is not None:
            return best[1], "solved", 0.0, None
        # relaxed QP: rows the stop input violates pass through it; their targets become soft
        aux_lo, aux_hi, lo, hi = variants[0]
        vlo, vhi = self._var_box(aux_lo, aux_hi)
        C2, lo2, hi2, Hd2, c2, vlo2, vhi2, at_stop2 = self._relaxed(C, lo, hi, Hd, c, vlo, vhi, at_stop)
        x, why = self._solve_checked(Hd2, c2, C2, lo2, hi2, vlo2, vhi2, at_stop2)
        n_var = Hd.shape[0]
        if x is not None:
            self.relaxed_count += 1
            slack = float(np.max(x[n_var:], initial=0.0))
            return x[:n_var], "relaxed", slack, None
        # a solver failed: solve the independent groups one by one, hold the agents of those that fail
        self.fallback_count += 1
        v, held_vars = self._by_groups(Hd2, c2, C2, lo2, hi2, vlo2, vhi2, at_stop2, v_stop, n_var)
        held = np.zeros(self.n, np.bool_)
        held[self._agent_of_var[held_vars[held_vars < self.n_u]]] = True
        return v[:n_var], f"fallback: {why or reason}", float(np.max(v[n_var:], initial=0.0)), held

    def _var_box(self, aux_lo: Array, aux_hi: Array) -> tuple[Array, Array]:
        if aux_lo.shape[0]:
            return np.concatenate([self.u_low, aux_lo]), np.concatenate([self.u_high, aux_hi])
        return self.u_low, self.u_high

    def _solve_checked(self, Hd: Array, c: Array, C: RowMatrix, lo: Array, hi: Array, vlo: Array, vhi: Array,
                       at_stop: Array) -> tuple[Array | None, str]:
        """Solve with the inequality rows tightened by ``TIGHTEN (1 + |bound|)`` (never past the stop
        input's value); accept only a solution that meets the tightened rows and the box to
        ``check_tol (1 + |bound|)`` (an exact solver meets the untightened rows exactly)."""
        if C.shape[0] == 0:
            return np.clip(-c / Hd, vlo, vhi), ""
        lo_t, hi_t, scale = tighten(lo, hi, at_stop, TIGHTEN)
        sol = self.backend.solve(Hd, c, C, lo_t, hi_t, vlo, vhi)
        if sol.x is None:
            return None, sol.status
        worst = excess(C.indptr, C.indices, C.data, sol.x, lo_t, hi_t, scale, vlo, vhi, self.config.check_tol)
        if not worst <= 0.0:  # also catches NaN
            return None, f"constraint check failed by {worst:.2e}"
        return np.minimum(np.maximum(sol.x, vlo), vhi), ""

    def _relaxed(self, C: RowMatrix, lo: Array, hi: Array, Hd: Array, c: Array, vlo: Array, vhi: Array,
                 at_stop: Array) -> tuple[RowMatrix, Array, Array, Array, Array, Array, Array, Array]:
        """The relaxed QP: a slack ``sigma_r in [0, lo_r - at_stop_r]`` (or on the upper side) for every
        row the stop input violates, penalised by ``recovery_weight sigma^2`` (built as the compiled stages
        build it, :func:`shields._stages.relax_rows`)."""
        f64 = [np.ascontiguousarray(a, dtype=np.float64) for a in (C.data, lo, hi, Hd, c, vlo, vhi, at_stop)]
        indptr, indices, data, Hd2, c2, vlo2, vhi2, at2 = relax_rows(
            C.indptr, C.indices, *f64, float(self.config.recovery_weight))
        return RowMatrix(indptr, indices, data, Hd2.shape[0]), lo, hi, Hd2, c2, vlo2, vhi2, at2

    def _by_groups(self, Hd: Array, c: Array, C: RowMatrix, lo: Array, hi: Array, vlo: Array, vhi: Array,
                   at_stop: Array, v_stop: Array, n_var: int) -> tuple[Array, NDArray[np.int64]]:
        """Solve each independent group of variables on its own; a group that fails gets the stop input
        (its slack variables at their largest value). Returns the solution and the held variables."""
        x = np.clip(-c / Hd, vlo, vhi)
        rows = np.flatnonzero(np.diff(C.indptr) > 0)
        var_ptr, vars_, row_ptr, grows, blk_ptr, blk = split_components(C.indptr, C.indices, C.data, rows,
                                                                         Hd.shape[0])
        held: list[NDArray[np.int64]] = []
        for g in range(var_ptr.shape[0] - 1):
            vi = vars_[var_ptr[g]: var_ptr[g + 1]]
            ri = grows[row_ptr[g]: row_ptr[g + 1]]
            Cg = RowMatrix.from_dense(blk[blk_ptr[g]: blk_ptr[g + 1]].reshape(ri.shape[0], vi.shape[0]))
            xg, _ = self._solve_checked(Hd[vi], c[vi], Cg, lo[ri], hi[ri], vlo[vi], vhi[vi], at_stop[ri])
            if xg is None:
                stop = np.where(vi < n_var, v_stop[np.minimum(vi, n_var - 1)], vhi[vi])
                x[vi] = stop
                held.append(vi)
            else:
                x[vi] = xg
        return x, (np.concatenate(held) if held else np.zeros(0, np.int64))

    def _finish(self, u_nom: Array, u: Array, status: str, st: StepRows, blocks: Blocks | None, v: Array | None,
                slack: float, held: NDArray[np.bool_] | None, t0: float,
                timings: dict[str, float]) -> tuple[Array, ShieldReport]:
        u_safe = np.empty((self.n, self.m_max))
        corr = np.empty(self.n)
        intervened = np.empty(self.n, np.bool_)
        # against the (saturated) stacked nominal: padding entries play no part, and the norm stays finite
        # (what correction() gives on the padded arrays, in one compiled call)
        finish(u, u_nom, self._rows, self._cols, u_safe, corr, intervened, 1e-9)
        if blocks is not None and v is not None:
            pred = blocks.predicted_hdot(v) if blocks.predicted_hdot is not None else np.zeros(0)
            period = blocks.period_bound(v) if blocks.period_bound is not None else np.zeros(0)
            rows = int(blocks.C.shape[0])
        else:
            pred, period, rows = np.zeros(0), np.zeros(0), 0
        if self.config.timings:
            timings = dict(timings)
            timings["total_s"] = time.perf_counter() - t0
        rep = ShieldReport(
            status=status, fallback=held is not None, intervened=intervened, correction=corr, h_min=st.h_min,
            colliding=st.colliding, num_pairs=int(st.pairs.shape[0]), num_rows=rows,
            rebuilds=int(self._backend.rebuilds if self._backend is not None else 0),
            pair_h=st.h, pairs=st.pairs, predicted_hdot=pred, pair_distance=st.distance,
            pair_direction=self.pair_directions(st.pairs), period_bound=period,
            slack=slack, held=held if held is not None else np.zeros(self.n, np.bool_),
            timings=timings if self.config.timings else None,
        )
        return u_safe, rep
