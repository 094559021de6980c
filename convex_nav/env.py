"""PettingZoo ``ParallelEnv`` of convex robots navigating to goals, with exact collision geometry.

``ConvexNavEnv(scenario="paper_convex", render_mode=None, **options)``: ``options`` are the fields of
:class:`EnvConfig` and the options of the scenario (see :func:`convex_nav.scenarios.make_scenario`);
an unknown option raises ``ValueError`` listing the valid ones.

Actions
    Every agent has the same ``Box(-1, 1, (M,), float32)`` where ``M`` is the largest input dimension
    among the scenario's dynamics. Entry ``k`` maps affinely onto ``[u_low[k], u_high[k]]`` of the
    agent's dynamics; an agent with ``m < M`` inputs ignores the trailing ``M - m`` entries (padding).
    Finite out-of-range entries are clipped to ``[-1, 1]``; NaN/inf, a wrong shape or a non-numeric
    dtype, and missing or unknown agent ids raise ``ValueError`` naming the agent, before any state
    changes. :meth:`ConvexNavEnv.action_to_input` / :meth:`ConvexNavEnv.input_to_action` convert
    between actions and physical inputs (a shield works in input space), and
    :meth:`ConvexNavEnv.step_inputs` steps physical inputs (n, M) as they are, clipped to the input
    boxes (the shields step their certified inputs so: no round trip through the actions).

Observations
    One ``Box(float32)`` of the same size for every agent (parameter sharing), all entries bounded:

    ======================  =====================================================================
    ``[0:2]``               heading ``(cos theta, sin theta)``
    ``[2:4]``               goal position in the body frame, divided by ``2 * extent``, clipped
    ``[4]``                 1.0 when at the goal, else 0.0
    ``[5:5+M]``             the last applied (clipped, normalised) action, zeros in the padding
    then ``n_neighbours`` agent slots and ``n_obstacles_observed`` obstacle slots, nearest first by
    exact minimum distance, 9 entries each (``OBS_SLOT_FEATURES``):
    slot ``[0:2]``          other body's centre in the body frame, divided by
                            ``obs_range + 2 * max agent bounding radius``, clipped to [-1, 1]
    slot ``[2:4]``          relative heading ``(cos, sin)`` of the other body
    slot ``[4:6]``          unit direction to the other body's nearest point (witness), body frame
    slot ``[6]``            exact minimum distance / ``obs_range`` (0 when in contact), in [0, 1]
    slot ``[7]``            bounding radius / ``size_scale``, clipped to [0, 1]
    slot ``[8]``            1.0 for a body within ``obs_range``, 0.0 for an empty slot (then the
                            slot is all zeros except distance 1.0)
    ======================  =====================================================================

Geometry and collisions
    All distances of one step come from one batched call of the distance core (its compiled kernel on the
    shapes packed by :class:`convex_nav.distance.DistanceBatch`), restricted by a broad phase to the pairs that may be
    within ``obs_range``: agent pairs whose bounding discs are that close, agent-obstacle pairs whose
    agent bounding disc is that close to the obstacle polygon. A collision *event* is a pair (agent-agent or
    agent-obstacle) going from separated to intersecting (touching counts); ``infos[a]["cost"]`` is 1.0
    on every step agent ``a`` is in contact (Safety-Gymnasium convention) and
    ``infos[a]["collisions"]`` counts its events in the episode. Bodies pass through each other: there
    is no physical contact response (set ``terminate_on_collision`` to end the episode instead).
    Contact is checked at the end of each step (no continuous collision detection).

Reward (per agent and step)
    ``progress_weight * (previous - current goal distance) + goal_bonus`` (first arrival only)
    ``- collision_penalty`` (each step in contact) ``- effort_weight * |action|^2`` (active entries).

Episodes
    End for everyone together: terminated when every agent is at its goal at once (or on a collision
    with ``terminate_on_collision``), truncated after ``max_cycles`` steps with
    ``infos[a]["TimeLimit.truncated"] = True``. Agents are never removed mid-episode; ``agents`` is
    emptied on the final step.

Infos
    ``cost``, ``collisions``, ``at_goal`` on every step, ``TimeLimit.truncated`` on the truncating step,
    ``timings`` (a dict) with ``record_timings``. ``reset`` returns every one of these keys with the
    values of the start (``cost`` 0.0, ``collisions`` 0, the at-goal flag, ``TimeLimit.truncated``
    False, zero timings), so a client that fixes its info layout at reset (TorchRL) sees them all.

Seeding only through ``reset(seed=...)`` (an ``np.random.Generator``); infos are deterministic
(timings only with ``record_timings``). ``reset(options=...)`` is accepted and ignored.

The shield and external checks read the world through :attr:`ConvexNavEnv.world`.
"""

from __future__ import annotations

import copy
import dataclasses
import math
import time
from dataclasses import dataclass
from functools import cached_property
from typing import Any, ClassVar

import gymnasium
import numpy as np
from gymnasium import spaces
from gymnasium.utils import seeding
from convex_nav._jit import entry, njit, use_compiled
from numpy.typing import ArrayLike, NDArray
from pettingzoo import ParallelEnv

from convex_nav import _kernels as K
from convex_nav._layout import MAX_VERTS
from convex_nav.broad_phase import grid_pairs, pair_index
from convex_nav.dynamics import Dynamics, wrap_angle
from convex_nav.dynamics._closed_form import check_code, step_row
from convex_nav.geometry import ConvexPolygon, Shape
from convex_nav.scenarios import Scenario, check_layout, make_scenario, scenario_options
from convex_nav.validation import option_bool

Array = NDArray[np.float64]

__all__ = ["OBS_SLOT_FEATURES", "ConvexNavEnv", "EnvConfig", "World", "parallel_env"]

OBS_SLOT_FEATURES = 9
"""Entries per neighbour / obstacle slot of the observation."""
_OBS_HEAD = 5  # heading (2), goal (2), at-goal (1); then the last action (M)


@dataclass(frozen=True)
class EnvConfig:
    """Environment settings (field docstrings are the CLI help)."""

    dt: float = 0.1
    """Control period (s, at most 1000): an action is held constant over it (zero-order hold)."""
    substeps: int = 1
    """Integration sub-steps per period for models without a closed form (closed forms are exact)."""
    max_cycles: int = 500
    """Steps before the episode is truncated."""
    obs_range: float = 5.0
    """Bodies whose exact distance exceeds this (m) are not observed (and get no exact distance)."""
    n_neighbours: int = 4
    """Agent slots in the observation (the nearest other agents)."""
    n_obstacles_observed: int = 4
    """Obstacle slots in the observation (the nearest obstacles)."""
    size_scale: float = 3.0
    """Bounding radius (m) that maps to 1.0 in the observation."""
    goal_tolerance: float = 0.5
    """An agent is at its goal within this distance (m) of it."""
    heading_tolerance: float = 0.3
    """... and, for scenarios with goal headings, within this angle (rad) of the goal heading."""
    progress_weight: float = 1.0
    """Reward per metre of progress toward the goal."""
    goal_bonus: float = 10.0
    """Reward on an agent's first arrival at its goal."""
    collision_penalty: float = 5.0
    """Penalty per step an agent is in contact."""
    effort_weight: float = 0.01
    """Penalty per unit squared norm of the (normalised) action."""
    terminate_on_collision: bool = False
    """End the episode (terminated) on the first collision event."""
    record_timings: bool = False
    """Add wall-clock timings to ``infos[a]["timings"]`` (breaks info determinism)."""

    def __post_init__(self) -> None:
        # upper limits keep every step's arithmetic finite (with the dynamics' RATE_MAX and the geometry's
        # ranges): a period of at most 1e3 s, lengths of at most 1e9 m, reward weights of at most 1e6
        for name, high in (("dt", 1e3), ("obs_range", 1e9), ("size_scale", 1e9), ("goal_tolerance", 1e9),
                           ("heading_tolerance", 1e9)):
            v = getattr(self, name)
            if isinstance(v, bool) or not isinstance(v, (int, float, np.floating, np.integer)) or not np.isfinite(v) or v <= 0:
                raise ValueError(f"{name}: must be a positive finite number, got {v!r}")
            if v > high:
                raise ValueError(f"{name}: must be at most {high:g}, got {v!r}")
            object.__setattr__(self, name, float(v))
        for name in ("progress_weight", "goal_bonus", "collision_penalty", "effort_weight"):
            v = getattr(self, name)
            if isinstance(v, bool) or not isinstance(v, (int, float, np.floating, np.integer)) or not np.isfinite(v) or v < 0:
                raise ValueError(f"{name}: must be a finite number >= 0, got {v!r}")
            if v > 1e6:
                raise ValueError(f"{name}: must be at most 1e+06, got {v!r}")
            object.__setattr__(self, name, float(v))
        for name, low in (("substeps", 1), ("max_cycles", 1), ("n_neighbours", 0), ("n_obstacles_observed", 0)):
            v = getattr(self, name)
            if isinstance(v, bool) or not isinstance(v, (int, np.integer)) or v < low:
                raise ValueError(f"{name}: must be an integer >= {low}, got {v!r}")
            object.__setattr__(self, name, int(v))
        for name in ("terminate_on_collision", "record_timings"):
            object.__setattr__(self, name, option_bool(getattr(self, name), name))


_CONFIG_FIELDS = tuple(f.name for f in dataclasses.fields(EnvConfig))


@dataclass(frozen=True, eq=False)
class World:
    """A snapshot of the world, the one interface the shield and external checks read.

    Per agent (in ``agents`` order): ``shapes``, ``poses`` (n, 3) ``(px, py, theta)``, ``dynamics``
    (``f``, ``g``, ``u_low``, ``u_high``), ``goals`` (n, 2) and ``goal_headings`` (n,) or ``None``.
    Static ``obstacles`` (polygons) at ``obstacle_poses`` (m, 3). ``dt`` is the control period and
    ``substeps`` the integration sub-steps. Arrays are copies.
    """

    agents: tuple[str, ...]
    shapes: tuple[Shape, ...]
    poses: Array
    dynamics: tuple[Dynamics, ...]
    obstacles: tuple[ConvexPolygon, ...]
    obstacle_poses: Array
    dt: float
    substeps: int
    goals: Array
    goal_headings: Array | None


def _split_options(scenario: str, options: dict[str, Any]) -> tuple[dict[str, Any], dict[str, Any]]:
    scen_fields = scenario_options(scenario)
    cfg = {k: v for k, v in options.items() if k in _CONFIG_FIELDS}
    scen = {k: v for k, v in options.items() if k in scen_fields}
    unknown = sorted(set(options) - set(cfg) - set(scen))
    if unknown:
        raise ValueError(
            f"unknown option(s) {', '.join(unknown)} for scenario {scenario!r}; valid options: "
            f"environment: {', '.join(_CONFIG_FIELDS)}; scenario: {', '.join(scen_fields) or '(none)'}"
        )
    return cfg, scen


class ConvexNavEnv(ParallelEnv[str, NDArray[np.float32], NDArray[np.float32]]):
    """Multi-robot navigation among convex shapes (see the module docstring for the full contract)."""

    metadata: ClassVar[dict[str, Any]] = {
        "render_modes": ["human", "rgb_array"],
        "name": "convex_nav_v0",
        "render_fps": 10,
        "is_parallelizable": True,
    }

    def __init__(
        self,
        scenario: str | Scenario = "paper_convex",
        render_mode: str | None = None,
        config: EnvConfig | None = None,
        **options: Any,
    ) -> None:
        if isinstance(scenario, Scenario):
            cfg_opts = options
            unknown = sorted(set(options) - set(_CONFIG_FIELDS))
            if unknown:
                raise ValueError(
                    f"unknown option(s) {', '.join(unknown)}; valid options: {', '.join(_CONFIG_FIELDS)} "
                    "(scenario options go to the Scenario instance)"
                )
            self.scenario = scenario
        else:
            cfg_opts, scen_opts = _split_options(scenario, options)
            self.scenario = make_scenario(scenario, **scen_opts)
        self.config = dataclasses.replace(config or EnvConfig(), **cfg_opts)
        if render_mode is not None and render_mode not in self.metadata["render_modes"]:
            raise ValueError(f"render_mode: must be one of {self.metadata['render_modes']} or None, got {render_mode!r}")
        self.render_mode = render_mode

        specs = self.scenario.agents
        n = len(specs)
        self.possible_agents = [f"agent_{i}" for i in range(n)]
        self.agents: list[str] = []
        self._index = {a: i for i, a in enumerate(self.possible_agents)}
        self._shapes = tuple(s.shape for s in specs)
        self._dynamics = tuple(s.dynamics for s in specs)
        self._radii = np.array([s.bounding_radius for s in self._shapes])
        self._input_dims = np.array([d.input_dim for d in self._dynamics])
        M = int(self._input_dims.max())
        self.action_dim = M
        lo, hi = np.zeros((n, M)), np.zeros((n, M))
        for i, d in enumerate(self._dynamics):
            lo[i, : d.input_dim], hi[i, : d.input_dim] = d.u_low, d.u_high
        self._u_low, self._u_high = lo, hi
        self._u_mid, self._u_half = 0.5 * (hi + lo), 0.5 * (hi - lo)
        self._active = (np.arange(M)[None, :] < self._input_dims[:, None]).astype(np.float64)
        groups: dict[Dynamics, list[int]] = {}
        for i, d in enumerate(self._dynamics):
            groups.setdefault(d, []).append(i)
        self._groups = [(d, np.array(ix), d.input_dim) for d, ix in groups.items()]
        codes = np.array([check_code(d.closed_form, type(d).__name__) for d in self._dynamics], dtype=np.int64)
        self._closed_forms = codes if (codes >= 0).all() else None

        c = self.config
        self._k_agents, self._k_obstacles = c.n_neighbours, c.n_obstacles_observed
        self._rel_scale = c.obs_range + 2.0 * float(self._radii.max())
        self._goal_scale = 2.0 * float(self.scenario.extent)
        self._obs_dim = _OBS_HEAD + M + OBS_SLOT_FEATURES * (self._k_agents + self._k_obstacles)
        olo = np.full(self._obs_dim, -1.0, dtype=np.float32)
        olo[4] = 0.0
        slot_lo = np.array([-1, -1, -1, -1, -1, -1, 0, 0, 0], dtype=np.float32)
        olo[_OBS_HEAD + M :] = np.tile(slot_lo, self._k_agents + self._k_obstacles)
        ohi = np.ones(self._obs_dim, dtype=np.float32)
        self.observation_spaces = {a: spaces.Box(olo, ohi, dtype=np.float32) for a in self.possible_agents}
        self.action_spaces = {a: spaces.Box(-1.0, 1.0, (M,), dtype=np.float32) for a in self.possible_agents}
        self._state_per_agent = 7 + M
        slo = np.tile(np.r_[-2.0, -2.0, -1.0, -1.0, -2.0, -2.0, np.full(M, -1.0), 0.0], n).astype(np.float32)
        shi = np.tile(np.r_[2.0, 2.0, 1.0, 1.0, 2.0, 2.0, np.full(M, 1.0), 1.0], n).astype(np.float32)
        self.state_space = spaces.Box(slo, shi, dtype=np.float32)

        self.np_random: np.random.Generator | None = None
        self.np_random_seed: int | None = None
        self._batch: Any = None
        self._batch_obstacles: tuple[ConvexPolygon, ...] | None = None
        self._renderer: Any = None
        self._layout: Any = None

    # --- spaces ----------------------------------------------------------------------------------
    def observation_space(self, agent: str) -> spaces.Box:
        return self.observation_spaces[self._agent_id(agent)]

    def action_space(self, agent: str) -> spaces.Box:
        return self.action_spaces[self._agent_id(agent)]

    def _agent_id(self, agent: str) -> str:
        if agent not in self._index:
            raise ValueError(f"agent: unknown agent {agent!r}; agents are {', '.join(self.possible_agents)}")
        return agent

    @property
    def max_cycles(self) -> int:
        """Steps before truncation (``config.max_cycles``; assignable, as PettingZoo's tests do)."""
        return self.config.max_cycles

    @max_cycles.setter
    def max_cycles(self, value: int) -> None:
        self.config = dataclasses.replace(self.config, max_cycles=value)

    @property
    def cycles(self) -> int:
        """Steps taken in the current episode."""
        return getattr(self, "_cycles", 0)

    @property
    def layout(self) -> Any:
        """The episode's layout as the scenario drew it at the last reset (a frozen
        :class:`convex_nav.scenarios.Layout`: starts, goals, obstacles); a new object at every reset that draws
        a new one, so wrappers can tell an episode's obstacles by identity."""
        self._require_reset()
        return self._layout

    # --- the world accessor ----------------------------------------------------------------------
    @property
    def world(self) -> World:
        """Shapes, poses, dynamics, goals and obstacles as they are now (see :class:`World`)."""
        self._require_reset()
        lay = self._layout
        return World(
            agents=tuple(self.possible_agents),
            shapes=self._shapes,
            poses=self._poses.copy(),
            dynamics=self._dynamics,
            obstacles=lay.obstacles,
            obstacle_poses=lay.obstacle_poses.copy(),
            dt=self.config.dt,
            substeps=self.config.substeps,
            goals=self._goals.copy(),
            goal_headings=None if lay.goal_headings is None else lay.goal_headings.copy(),
        )

    def action_to_input(self, agent: str, action: ArrayLike) -> Array:
        """Physical input ``u`` (m,) of ``agent`` for a normalised ``action`` (M,) (clipped first)."""
        i = self._index[self._agent_id(agent)]
        a = self._check_action(agent, action)
        m = int(self._input_dims[i])
        u = self._u_mid[i] + np.clip(a, -1.0, 1.0) * self._u_half[i]
        return u[:m].copy()

    def input_to_action(self, agent: str, u: ArrayLike) -> NDArray[np.float32]:
        """Normalised action (M,) for a physical input ``u`` (m,) of ``agent``: the inverse scaling,
        clipped to [-1, 1], zeros in the padding."""
        i = self._index[self._agent_id(agent)]
        m = int(self._input_dims[i])
        uu = np.asarray(u)
        if uu.shape != (m,) or uu.dtype.kind not in "fiu":
            raise ValueError(f"u[{agent!r}]: expected a numeric input of shape ({m},), got {uu.dtype} {uu.shape}")
        if not np.all(np.isfinite(uu)):
            raise ValueError(f"u[{agent!r}]: contains NaN or inf")
        a = np.zeros(self.action_dim, dtype=np.float32)
        a[:m] = np.clip((uu - self._u_mid[i, :m]) / self._u_half[i, :m], -1.0, 1.0)
        return a

    def read_actions(self, actions: Any) -> Array:
        """The joint action as an (n, M) float array in agent order, validated as :meth:`step` does
        (``RuntimeError`` after the episode ended, ``ValueError`` naming the agent otherwise); nothing
        changes. Wrappers call this before they act on an action."""
        if not self.agents:
            raise RuntimeError("step: the episode is over (or never started); call reset()")
        return self._read_actions(actions)

    def actions_to_inputs(self, actions: Array) -> Array:
        """Physical inputs (..., n, M) for normalised joint actions (..., n, M) (leading axes: worlds): clipped
        to [-1, 1] and mapped onto each agent's input box; zeros in the padding."""
        A = _rows(actions, *self._u_mid.shape, "actions")
        u = np.empty(A.shape)
        _scale_actions(A, self._u_mid, self._u_half, self._active, u, u)
        return u if A is actions else u.reshape(np.shape(actions))

    def inputs_to_actions(self, inputs: Array) -> Array:
        """Normalised joint actions (..., n, M) (float64) for physical inputs (..., n, M): the inverse map of
        :meth:`actions_to_inputs`, clipped, zeros in the padding. The round trip back to inputs is exact up to
        rounding (an ulp, for bounds that are not powers of two): :meth:`step_inputs` holds inputs as given."""
        U = _rows(inputs, *self._u_mid.shape, "inputs")
        a = np.empty(U.shape)
        _unscale_inputs(U, self._u_mid, self._u_half_or_1, self._active, a)
        return a if U is inputs else a.reshape(np.shape(inputs))

    @cached_property
    def _u_half_or_1(self) -> Array:
        return np.where(self._active > 0, self._u_half, 1.0)

    @property
    def last_inputs(self) -> Array:
        """The physical inputs (n, M) the models held over the last step (``actions_to_inputs(last_action)``,
        or the inputs given to :meth:`step_inputs`; zeros after reset; after :meth:`load_state_arrays`
        recomputed from ``last_action``, so up to rounding), read-only."""
        self._require_reset()
        return _read_only(self._last_inputs)

    @property
    def near_pairs(self) -> NDArray[np.int64]:
        """The pairs that got exact distances at the last reset or step (bounding discs within ``obs_range``:
        ``convex_nav.broad_phase``), as (k, 2) body indices ``(i, j)``, ``i`` an agent, ``j`` an agent ``> i``
        or ``n + o`` for obstacle ``o``, in pair-list order (``broad_phase.pair_index``)."""
        self._require_reset()
        stop = np.flatnonzero(self._near < 0)
        k = int(stop[0]) if stop.size else self._near.size
        return np.stack([self._ni[:k], self._nj[:k]], axis=1)

    @property
    def last_action(self) -> Array:
        """The joint action applied in the last step (n, M): clipped, normalised, zeros in the padding (zeros
        after reset), read-only. ``actions_to_inputs(last_action)`` are the inputs the models held."""
        self._require_reset()
        return _read_only(self._last_action)

    @property
    def poses(self) -> Array:
        """Current poses (n, 3), read-only (:attr:`world` gives copies of everything)."""
        self._require_reset()
        return _read_only(self._poses)

    @property
    def goals(self) -> Array:
        """Goal positions (n, 2) of this episode, read-only."""
        self._require_reset()
        return _read_only(self._goals)

    @property
    def at_goal(self) -> NDArray[np.bool_]:
        """(n,) which agents are at their goal now (``infos[a]["at_goal"]``), read-only."""
        self._require_reset()
        return _read_only(self._at_goal)

    def _check_action(self, agent: str, action: Any) -> NDArray[Any]:
        arr = action if type(action) is np.ndarray else np.asarray(action)
        if arr.shape != (self.action_dim,):
            raise ValueError(f"actions[{agent!r}]: expected shape ({self.action_dim},), got {arr.shape}")
        if arr.dtype.kind not in "fiu":
            raise ValueError(f"actions[{agent!r}]: expected a float array, got dtype {arr.dtype}")
        if not np.all(np.isfinite(arr)):
            raise ValueError(f"actions[{agent!r}]: contains NaN or inf")
        return arr

    # --- reset -----------------------------------------------------------------------------------
    def reset(
        self, seed: int | None = None, options: dict[str, Any] | None = None
    ) -> tuple[dict[str, NDArray[np.float32]], dict[str, dict[str, Any]]]:
        if seed is not None:
            if isinstance(seed, (bool, np.bool_)) or not isinstance(seed, (int, np.integer)) or seed < 0:
                raise ValueError(f"seed: must be an integer >= 0 or None, got {seed!r}")
            seed = int(seed)
        if options is not None and not isinstance(options, dict):
            raise ValueError(f"options: must be a dict or None, got {type(options).__name__}")
        if seed is not None or self.np_random is None:
            self.np_random, self.np_random_seed = seeding.np_random(seed)
        layout = self.scenario.sample(self.np_random)
        check_layout(self.scenario, layout, self.possible_agents)
        n = len(self.possible_agents)
        m = len(layout.obstacles)
        self._layout = layout
        self._n, self._m, self._N = n, m, n + m
        if self._batch is None or self._batch_obstacles is not layout.obstacles:
            self._build_batch(layout.obstacles)
        self._poses = layout.starts.copy()
        self._goals = layout.goals.copy()
        self._goal_headings = None if layout.goal_headings is None else layout.goal_headings.copy()
        self._goal_headings_or_nan = np.full(n, np.nan) if layout.goal_headings is None else layout.goal_headings.copy()
        self._all_poses = np.zeros((self._N, 3))
        self._all_poses[n:] = layout.obstacle_poses
        self._all_poses[:n] = self._poses
        self._setup_pairs(layout)
        self._last_action = np.zeros((n, self.action_dim))
        self._last_inputs = self.actions_to_inputs(self._last_action)
        self._cycles = 0
        self._collisions = np.zeros(n, dtype=np.int64)
        self._reached = np.zeros(n, dtype=bool)
        self.agents = list(self.possible_agents)
        self._geometry()
        self._goal_dist = np.hypot(*(self._goals - self._poses[:, :2]).T)
        self._at_goal = self._goal_check(self._goal_dist)
        obs = self._observe()
        if self._renderer is not None:
            self._renderer.reset()
        # the keys of a step's infos, with the values of the start (TorchRL builds its info spec from these)
        infos: dict[str, dict[str, Any]] = {
            a: {"cost": 0.0, "collisions": 0, "at_goal": g, "TimeLimit.truncated": False}
            for a, g in zip(self.agents, self._at_goal.tolist())
        }
        if self.config.record_timings:
            for info in infos.values():
                info["timings"] = {"dynamics_s": 0.0, "geometry_s": 0.0, "step_s": 0.0}
        if self.render_mode == "human":
            self.render()
        return dict(zip(self.agents, obs)), infos

    def _build_batch(self, obstacles: tuple[ConvexPolygon, ...]) -> None:
        from convex_nav.distance import DistanceBatch

        self._batch = DistanceBatch(list(self._shapes) + list(obstacles))
        self._batch_obstacles = obstacles

    NEAR_FIELDS = ("_near", "_ni", "_nj", "_dist", "_dir", "_warm", "_intersecting", "_was_contact", "_prev_near",
                   "_prev_warm", "_prev_intersecting")
    """The near list's buffers (one entry per pair within ``obs_range``: :func:`world_geometry`), in its order."""

    def _setup_pairs(self, layout: Any) -> None:
        n, m, N = self._n, self._m, self._N
        self._radii_all = np.concatenate([self._radii, [o.bounding_radius for o in layout.obstacles]])
        self._near_buffers(4 * N + 16, keep=False)
        nv = np.array([o.num_constraints for o in layout.obstacles], dtype=np.int64)
        verts = np.zeros((m, int(nv.max()) if m else 1, 2))
        for k, (ob, pose) in enumerate(zip(layout.obstacles, layout.obstacle_poses)):
            c, s = np.cos(pose[2]), np.sin(pose[2])
            verts[k, : nv[k]] = ob.vertices @ np.array([[c, s], [-s, c]]) + pose[:2]
        self._obs_vertices, self._obs_nv = verts, nv
        self._ka = min(self._k_agents, n - 1)
        self._ko = min(self._k_obstacles, m)

    # --- the state as arrays: what the batched env (convex_nav.vector_env) stores for every world ---------
    STATE_FIELDS: ClassVar[dict[str, tuple[tuple[str, str, bool], ...]]] = {
        "agents": (("poses", "_poses", True), ("goals", "_goals", False),
                   ("goal_headings", "_goal_headings_or_nan", False), ("goal_dist", "_goal_dist", True),
                   ("reached", "_reached", True), ("collisions", "_collisions", True), ("at_goal", "_at_goal", True),
                   ("last_action", "_last_action", True)),
        "bodies": (("all_poses", "_all_poses", True), ("radii_all", "_radii_all", False)),
        "pairs": tuple((a[1:], a, True) for a in NEAR_FIELDS),
    }
    """Per kind (per agent, per body, per near pair): (public name, this env's attribute, written by a step)."""

    def state_arrays(self, kind: str) -> dict[str, NDArray[Any]]:
        """This episode's state of one ``kind`` as named arrays -- the env's own arrays, not copies (read them,
        or copy): ``"agents"`` (n, ...) poses, goals, goal_headings (NaN without), goal_dist, reached,
        collisions, at_goal, last_action; ``"bodies"`` (n + m, ...) all_poses, radii_all and the distance
        core's packed rows (kinds, counts, rows); ``"pairs"`` the near list's buffers (:data:`NEAR_FIELDS`);
        ``"obstacles"`` the obstacles' world vertices (m, MAX_VERTS, 2) and their counts nv."""
        self._require_reset()
        if kind == "obstacles":
            verts = np.zeros((self._m, MAX_VERTS, 2))
            verts[:, : self._obs_vertices.shape[1]] = self._obs_vertices
            return {"vertices": verts, "nv": self._obs_nv}
        if kind not in self.STATE_FIELDS:
            raise ValueError(f"kind: one of {sorted(self.STATE_FIELDS) + ['obstacles']}, got {kind!r}")
        out = {k: getattr(self, a) for k, a, _ in self.STATE_FIELDS[kind]}
        if kind == "bodies":
            b = self._batch
            out.update(kinds=b.kinds, counts=b.counts, rows=b.rows)
        return out

    def load_state_arrays(self, arrays: dict[str, dict[str, NDArray[Any]]], cycles: int | None = None) -> None:
        """Write copies of ``arrays`` (kind -> name -> array, as :meth:`state_arrays` names them; the fields a
        step writes, the others are the episode's and stay) into this env, and ``cycles`` steps taken: the
        batched env hands a world's state to its ParallelEnv so. The episode is live afterwards."""
        self._require_reset()
        unknown = sorted(set(arrays) - set(self.STATE_FIELDS))
        if unknown:
            raise ValueError(f"arrays: unknown kind(s) {unknown}; valid: {sorted(self.STATE_FIELDS)}")
        for kind, values in arrays.items():
            for k, a, written in self.STATE_FIELDS[kind]:
                if written and k in values:
                    setattr(self, a, np.array(values[k], dtype=getattr(self, a).dtype)
                            .reshape((-1,) + getattr(self, a).shape[1:]))
        if "agents" in arrays:
            self._last_inputs = self.actions_to_inputs(self._last_action)
        if cycles is not None:
            self._cycles = int(cycles)
            self.agents = list(self.possible_agents)

    def step_constants(self) -> dict[str, Any]:
        """What the compiled step reads besides the state (the same for every episode of this env but ``ko``):
        ``params`` (obs_range, goal_tolerance, heading_tolerance, progress_weight, goal_bonus,
        collision_penalty, effort_weight and the three observation scales' inverses), ``radii`` (n,) bounding
        radii, ``k_agents`` / ``k_obstacles`` observation slots, ``ka`` / ``ko`` the slots filled."""
        c = self.config
        params = np.array([c.obs_range, c.goal_tolerance, c.heading_tolerance, c.progress_weight, c.goal_bonus,
                           c.collision_penalty, c.effort_weight, 1.0 / self._goal_scale, 1.0 / self._rel_scale,
                           1.0 / c.size_scale])
        out = {"params": params, "radii": self._radii, "k_agents": self._k_agents, "k_obstacles": self._k_obstacles}
        if self._layout is not None:
            out.update(ka=self._ka, ko=self._ko)
        return out

    def grow_near(self, capacity: int) -> None:
        """Room for ``capacity`` near pairs (the previous step's list kept), as a step does when its list
        outgrows the buffers."""
        self._require_reset()
        self._near_buffers(capacity, keep=True)

    def _near_buffers(self, capacity: int, keep: bool = True) -> None:
        """(Re)allocate the near list's buffers with room for ``capacity`` pairs, keeping the previous step's list
        if ``keep`` (memory linear in the number of near pairs, not in the number of pairs: at bounded density,
        in n)."""
        old = {a: getattr(self, a) for a in ("_prev_near", "_prev_warm", "_prev_intersecting")} if keep else None
        c = int(capacity)
        self._near, self._ni, self._nj, self._prev_near = (np.zeros(c, dtype=np.int64) for _ in range(4))
        self._dist = np.zeros(c)
        self._dir, self._warm, self._prev_warm = (np.zeros((c, 2)) for _ in range(3))
        self._intersecting, self._was_contact, self._prev_intersecting = (np.zeros(c, dtype=bool) for _ in range(3))
        self._near[0] = self._prev_near[0] = -1
        if old is not None:
            k = old["_prev_near"].size
            self._prev_near[:k] = old["_prev_near"]
            self._prev_warm[:k] = old["_prev_warm"]
            self._prev_intersecting[:k] = old["_prev_intersecting"]
            if k < c:
                self._prev_near[k] = -1

    # --- step ------------------------------------------------------------------------------------
    def step(
        self, actions: dict[str, Any]
    ) -> tuple[
        dict[str, NDArray[np.float32]],
        dict[str, float],
        dict[str, bool],
        dict[str, bool],
        dict[str, dict[str, Any]],
    ]:
        t0 = time.perf_counter() if self.config.record_timings else 0.0
        if not self.agents:
            raise RuntimeError("step: the episode is over (or never started); call reset()")
        return self.step_array(self._read_actions(actions), t0)

    def step_array(self, A: Array, t0: float = 0.0) -> tuple[
        dict[str, NDArray[np.float32]], dict[str, float], dict[str, bool], dict[str, bool], dict[str, dict[str, Any]]
    ]:
        """:meth:`step` with the joint action already validated as an (n, M) float64 array -- as
        :meth:`read_actions` returns it (modified in place: it is clipped), so that a wrapper that has validated
        the action dict already does not parse it twice."""
        if self.config.record_timings and not t0:
            t0 = time.perf_counter()
        # --- dynamics (the input is validated, so nothing below can fail) --------------------------
        return self._advance(*self.integrate(self._poses, A), t0)

    def step_inputs(self, inputs: ArrayLike) -> tuple[
        dict[str, NDArray[np.float32]], dict[str, float], dict[str, bool], dict[str, bool], dict[str, dict[str, Any]]
    ]:
        """:meth:`step` at the level of the models: ``inputs`` (n, M), every agent's physical input in agent
        order (the trailing ``M - m`` entries of an agent with ``m`` inputs are ignored, but must be finite, as
        in an action), clipped to each model's input box and held for one period as they are -- no round
        trip through the normalised actions (the shields step their certified inputs so). ``last_action`` (observations, the effort
        penalty) becomes their normalised action. ``RuntimeError`` after the episode ended, ``ValueError``
        naming ``inputs`` for a wrong shape or a non-finite entry; nothing changes then."""
        t0 = time.perf_counter() if self.config.record_timings else 0.0
        if not self.agents:
            raise RuntimeError("step: the episode is over (or never started); call reset()")
        U = np.asarray(inputs)
        if U.shape != (self._n, self.action_dim) or U.dtype.kind not in "fiu":
            raise ValueError(f"inputs: expected shape {(self._n, self.action_dim)} (numbers), got {U.dtype} of "
                             f"shape {U.shape}")
        U = np.array(U, dtype=np.float64)  # (a copy: the caller's array is not clipped)
        if not np.isfinite(U).all():
            raise ValueError("inputs: must be finite (NaN or infinity given)")
        return self._advance(*self.integrate_inputs(self._poses, U), t0)

    def _advance(self, a: Array, u: Array, new: Array, t0: float) -> tuple[
        dict[str, NDArray[np.float32]], dict[str, float], dict[str, bool], dict[str, bool], dict[str, dict[str, Any]]
    ]:
        """The step after the dynamics: the applied actions ``a``, inputs ``u`` and new poses ``new``."""
        cfg = self.config
        self._poses = new
        self._last_inputs = u
        self._all_poses[: self._n] = new
        self._last_action = a
        self._cycles += 1
        # --- geometry, collisions, reward ---------------------------------------------------------
        t1 = time.perf_counter() if cfg.record_timings else 0.0
        self._geometry()
        t2 = time.perf_counter() if cfg.record_timings else 0.0
        n = self._n
        reward = np.empty(n)
        cost = np.empty(n)
        at_goal = np.empty(n, dtype=bool)
        any_event = outcome_kernel(
            self._ni, self._nj, n, self._near, self._intersecting, self._was_contact, self._collisions,
            new, self._goals, self._goal_headings_or_nan, self._goal_dist, self._reached, a,
            cfg.goal_tolerance, cfg.heading_tolerance, cfg.progress_weight, cfg.goal_bonus,
            cfg.collision_penalty, cfg.effort_weight, reward, cost, at_goal,
        )
        self._at_goal = at_goal
        terminated = bool(at_goal.all()) or (cfg.terminate_on_collision and any_event)
        truncated = (not terminated) and self._cycles >= cfg.max_cycles
        obs = self._observe()

        agents = self.agents
        cost_list = cost.tolist()
        infos: dict[str, dict[str, Any]] = {
            ag: {"cost": c, "collisions": k, "at_goal": g}
            for ag, c, k, g in zip(agents, cost_list, self._collisions.tolist(), at_goal.tolist())
        }
        if truncated:
            for info in infos.values():
                info["TimeLimit.truncated"] = True
        if cfg.record_timings:
            t3 = time.perf_counter()
            timings = {"dynamics_s": t1 - t0, "geometry_s": t2 - t1, "step_s": t3 - t0}
            for info in infos.values():
                info["timings"] = timings
        result = (
            dict(zip(agents, obs)),
            dict(zip(agents, reward.tolist())),
            dict.fromkeys(agents, terminated),
            dict.fromkeys(agents, truncated),
            infos,
        )
        if terminated or truncated:
            self.agents = []
        if self.render_mode == "human":
            self.render()
        return result

    def integrate(self, poses: Array, A: Array) -> tuple[Array, Array, Array]:
        """Clip and mask the actions ``A`` (..., n, M) in place and hold each agent's input for one period
        from ``poses`` (..., n, 3); any leading axes are worlds (:mod:`convex_nav.vector_env`). Returns the
        applied actions, the inputs held and the new poses; nothing else changes."""
        cfg = self.config
        A, rows = _rows_in_place(A)
        u = np.empty_like(A)
        a = A
        codes = self._closed_forms
        if codes is not None:  # every model has a compiled closed form: all agents of all worlds in one call
            x, new = _pose_buffers(poses)
            if not _step_agents(x.reshape(-1, 3), rows, self._u_mid, self._u_half, self._active, codes, cfg.dt,
                                u.reshape(rows.shape), new.reshape(-1, 3)):
                raise FloatingPointError("step: integration produced a non-finite pose; state left unchanged")
            return a, u, new
        _scale_actions(rows, self._u_mid, self._u_half, self._active, rows, u.reshape(rows.shape))
        return a, u, self._integrate_groups(poses, u)

    def integrate_inputs(self, poses: Array, U: Array) -> tuple[Array, Array, Array]:
        """:meth:`integrate` from physical inputs ``U`` (..., n, M) (leading axes: worlds): clipped in place to
        each model's input box (zeros in the padding) and held for one period as they are. Returns their
        normalised actions, the inputs held (``U`` itself) and the new poses; nothing else changes."""
        cfg = self.config
        U, rows = _rows_in_place(U)
        a = np.empty_like(U)
        codes = self._closed_forms
        if codes is not None:  # every model has a compiled closed form: all agents of all worlds in one call
            x, new = _pose_buffers(poses)
            if not _step_inputs(x.reshape(-1, 3), rows, self._u_low, self._u_high, self._u_mid, self._u_half_or_1,
                                self._active, codes, cfg.dt, a.reshape(rows.shape), new.reshape(-1, 3)):
                raise FloatingPointError("step: integration produced a non-finite pose; state left unchanged")
            return a, U, new
        _clip_inputs(rows, self._u_low, self._u_high, self._active, self._u_mid, self._u_half_or_1, a.reshape(rows.shape))
        return a, U, self._integrate_groups(poses, U)

    def _integrate_groups(self, poses: Array, u: Array) -> Array:
        """Each dynamics group's own step map (models without a compiled closed form)."""
        cfg = self.config
        new = np.empty_like(poses)
        for dyn, ix, m in self._groups:
            x = poses[..., ix, :]
            new[..., ix, :] = dyn.step_batch(x.reshape(-1, 3), u[..., ix, :m].reshape(-1, m), cfg.dt,
                                             cfg.substeps).reshape(x.shape)
        if not np.isfinite(new).all():  # unreachable for bounded inputs; never let NaN in
            raise FloatingPointError("step: integration produced a non-finite pose; state left unchanged")
        return new

    def _read_actions(self, actions: Any) -> Array:
        if not isinstance(actions, dict):
            raise ValueError(f"actions: expected a dict agent -> action, got {type(actions).__name__}")  # noqa: TRY004 (bad input is a ValueError)
        index = self._index
        if actions.keys() != index.keys():
            unknown = [k for k in actions if k not in index]
            missing = [a for a in self.agents if a not in actions]
            parts = []
            if unknown:
                parts.append(f"unknown agent(s) {', '.join(map(repr, unknown))}")
            if missing:
                parts.append(f"missing agent(s) {', '.join(map(repr, missing))}")
            raise ValueError(f"actions: {'; '.join(parts)} (agents are {', '.join(self.agents)})")
        A = _stacked(actions, self.possible_agents, (self._n, self.action_dim))
        if A is None:
            A = np.empty((self._n, self.action_dim))
            shape = (self.action_dim,)
            for agent, act in actions.items():
                arr = act if type(act) is np.ndarray else np.asarray(act)
                if arr.shape != shape or arr.dtype.kind not in "fiu":
                    self._check_action(agent, arr)  # raises with the precise reason
                A[index[agent]] = arr
        if not _all_finite(A):
            bad = [self.possible_agents[i] for i in np.flatnonzero(~np.isfinite(A).all(axis=1))]
            raise ValueError(f"actions[{bad[0]!r}]: contains NaN or inf")
        return A

    def _goal_check(self, gd: Array) -> NDArray[np.bool_]:
        ok = gd <= self.config.goal_tolerance
        if self._goal_headings is not None:
            ok &= np.abs(wrap_angle(self._poses[:, 2] - self._goal_headings)) <= self.config.heading_tolerance
        return ok

    # --- geometry, observations -------------------------------------------------------------------
    def _geometry(self) -> None:
        """The pair distances of this step: a grid broad phase (:func:`grid_pairs`) and the pairs' bounds,
        then ONE batched call of the distance core for the pairs within ``obs_range`` (the near list:
        :func:`world_geometry`; its buffers grow when a step has more near pairs than they hold)."""
        while True:
            k = world_geometry(self._all_poses, self._n, self.config.obs_range, self._geometry_layout(),
                                tuple(getattr(self, a) for a in self.NEAR_FIELDS))
            if k >= 0:
                return
            self._near_buffers(max(2 * self._near.size, -k), keep=True)

    def _geometry_layout(self) -> tuple[Any, ...]:
        """What :func:`world_geometry` reads of this episode's layout (fixed between resets)."""
        b = self._batch
        return (self._radii, self._radii_all, self._obs_vertices, self._obs_nv, b.kinds, b.counts, b.rows)

    def _observe(self) -> NDArray[np.float32]:
        obs = np.empty((self._n, self._obs_dim), dtype=np.float32)
        c = self.config
        observe_kernel(
            self._all_poses, self._n, self._goals, 1.0 / self._goal_scale, self._at_goal, self._last_action,
            self._near, self._ni, self._nj, self._dist, self._dir, self._radii_all, self._ka, self._ko, self._k_agents,
            c.obs_range, 1.0 / self._rel_scale, 1.0 / c.size_scale, obs,
        )
        return obs

    # --- global state ----------------------------------------------------------------------------
    def state(self) -> NDArray[np.float32]:
        """Global state: per agent ``(x, y) / extent`` (clipped to +-2), ``cos, sin`` of the heading,
        goal ``/ extent`` (clipped), the last action (M) and the at-goal flag; see ``state_space``."""
        self._require_reset()
        n, M = self._n, self.action_dim
        L = 1.0 / float(self.scenario.extent)
        st = np.empty((n, self._state_per_agent), dtype=np.float32)
        st[:, 0:2] = np.clip(self._poses[:, :2] * L, -2.0, 2.0)
        st[:, 2] = np.cos(self._poses[:, 2])
        st[:, 3] = np.sin(self._poses[:, 2])
        st[:, 4:6] = np.clip(self._goals * L, -2.0, 2.0)
        st[:, 6 : 6 + M] = self._last_action
        st[:, 6 + M] = self._at_goal
        return st.ravel()

    def _require_reset(self) -> None:
        if self._layout is None:
            raise RuntimeError("the environment has not been reset: call reset() first")

    # --- rendering -------------------------------------------------------------------------------
    def render(self) -> NDArray[np.uint8] | None:
        """``rgb_array``: an (H, W, 3) uint8 frame; ``human``: draws into a window and returns None."""
        if self.render_mode is None:
            gymnasium.logger.warn("render() called without a render_mode; pass render_mode='rgb_array' or 'human'")
            return None
        self._require_reset()
        if self._renderer is None:
            from convex_nav.render import Renderer

            self._renderer = Renderer(self, mode=self.render_mode)
        return self._renderer.draw(self)

    @property
    def renderer(self) -> Any:
        """The :class:`convex_nav.render.Renderer` once ``render()`` was called, else None."""
        return self._renderer

    def close(self) -> None:
        if self._renderer is not None:
            self._renderer.close()
            self._renderer = None

    # --- pickling (SB3 / SuperSuit copy environments) ---------------------------------------------
    def __getstate__(self) -> dict[str, Any]:
        state = self.__dict__.copy()
        state["_batch"] = None  # compiled-kernel buffers: rebuilt lazily
        state["_batch_obstacles"] = None
        state["_renderer"] = None
        return state

    def __setstate__(self, state: dict[str, Any]) -> None:
        self.__dict__.update(state)
        if self._layout is not None:
            self._build_batch(self._layout.obstacles)

    @property
    def unwrapped(self) -> ConvexNavEnv:
        return self


def _read_only(a: Array) -> Array:
    view = a.view()
    view.setflags(write=False)
    return view


_BIT_GENERATORS = ("PCG64", "PCG64DXSM", "MT19937", "Philox", "SFC64")


def _generator(state: dict[str, Any]) -> np.random.Generator:
    """A ``np.random.Generator`` in the saved ``bit_generator.state``."""
    name = state.get("bit_generator")
    if name not in _BIT_GENERATORS:
        raise ValueError(f"state: unknown bit generator {name!r}")
    g = np.random.Generator(getattr(np.random, name)())
    g.bit_generator.state = dict(state)
    return g


def recorded_reset(env: Any, seed: int | None, options: dict[str, Any] | None,
                   start: dict[str, Any] | None = None) -> tuple[Any, Any, dict[str, Any]]:
    """``env.reset(seed, options)`` (env: this environment or a wrapper of it) with a record of how, for
    checkpoints without pickles: ``(obs, infos, start)``, where ``start`` (JSON-able) is the seed, or the state
    of the generator an unseeded reset draws its layout from. With ``start`` given, that reset is redone:
    the same layout and the same generator state after it (stepping draws nothing from the generator, so an
    episode is its start plus its actions)."""
    raw = env.unwrapped
    if start is None:
        start = {"seed": None if seed is None else int(seed), "options": options}
        if seed is None:
            if raw.np_random is None:  # an unseeded first reset: draw the generator here, to know its state
                raw.np_random, raw.np_random_seed = seeding.np_random(None)
            start.update(bit_generator=raw.np_random.bit_generator.state, np_random_seed=raw.np_random_seed)
    elif start["seed"] is None:
        raw.np_random = _generator(start["bit_generator"])
        raw.np_random_seed = start["np_random_seed"]
    obs, infos = env.reset(seed=start["seed"], options=start["options"])
    return obs, infos, copy.deepcopy(dict(start))


def parallel_env(scenario: str | Scenario = "paper_convex", render_mode: str | None = None, **options: Any) -> ConvexNavEnv:
    """The raw ``ParallelEnv`` (see :class:`ConvexNavEnv`)."""
    return ConvexNavEnv(scenario, render_mode=render_mode, **options)


# ================================================================================================
# compiled step kernels (pure functions of their arguments; they write only into the out arrays)
# ================================================================================================


@njit(cache=True)
def _pair_bound(P, i, j, n, rsum_q, radii, obs_vertices, obs_nv):  # type: ignore[no-untyped-def]
    """The broad phase's lower bound of pair (i, j)'s distance, the length of the vector it is measured along
    and that vector: agent pairs ``|p_i - p_j| - r_i - r_j`` along the centre line; agent-obstacle pairs
    (obstacles are static polygons, ``obs_vertices`` in the world frame) the distance from the agent's centre
    to the polygon minus ``r_i``, toward the nearest point -- much tighter than a bounding disc for a long
    wall."""
    if j < n:
        dx = P[j, 0] - P[i, 0]
        dy = P[j, 1] - P[i, 1]
        cd = np.sqrt(dx * dx + dy * dy)
        return cd - rsum_q, cd, dx, dy
    o = j - n
    px, py = P[i, 0], P[i, 1]
    best, bx, by = np.inf, 0.0, 0.0
    inside = True
    m = obs_nv[o]
    for v in range(m):
        ax, ay = obs_vertices[o, v, 0], obs_vertices[o, v, 1]
        w = v + 1 if v + 1 < m else 0
        ex, ey = obs_vertices[o, w, 0] - ax, obs_vertices[o, w, 1] - ay
        if ex * (py - ay) - ey * (px - ax) < 0.0:  # right of a ccw edge: outside
            inside = False
        t = ((px - ax) * ex + (py - ay) * ey) / (ex * ex + ey * ey)
        t = 0.0 if t < 0.0 else (min(t, 1.0))
        cx, cy = ax + t * ex - px, ay + t * ey - py
        dd = cx * cx + cy * cy
        if dd < best:
            best, bx, by = dd, cx, cy
    cd = np.sqrt(best)
    return (0.0 if inside else cd) - radii[i], cd, bx, by


@njit(cache=True)
def _broad_phase(P, n, radii, radii_all, obs_vertices, obs_nv, obs_range, near, ni, nj, dist, direction):  # type: ignore[no-untyped-def]
    """The pairs that may be within ``obs_range``: :func:`grid_pairs` proposes, :func:`_pair_bound` decides
    (``bound <= obs_range``). The k pairs go to the first k entries of the buffers in ascending pair index
    (``broad_phase.pair_index``): the index to ``near`` (``-1`` after the last when there is room), the bodies
    to ``ni`` / ``nj``, the bound and its direction to ``dist`` / ``direction``. Returns k, or ``-k`` when k
    exceeds the buffers' capacity (nothing is written then)."""
    N = P.shape[0]
    m = N - n
    c, cand = grid_pairs(P, n, radii_all, obs_range)
    qs = np.empty(c, np.int64)
    src = np.empty(c, np.int64)
    ds = np.empty(c)
    ux = np.empty(c)
    uy = np.empty(c)
    k = 0
    for t in range(c):
        i, j = cand[t, 0], cand[t, 1]
        d, cd, dx, dy = _pair_bound(P, i, j, n, radii_all[i] + radii_all[j], radii, obs_vertices, obs_nv)
        if d <= obs_range:
            qs[k] = pair_index(i, j, n, m)
            src[k] = t
            ds[k] = max(0.0, d)
            if cd > 1e-12:
                ux[k] = dx / cd
                uy[k] = dy / cd
            else:
                ux[k] = 1.0
                uy[k] = 0.0
            k += 1
    if k > near.size:
        return -k
    order = np.argsort(qs[:k])  # (the indices are distinct)
    for s in range(k):
        t = order[s]
        near[s] = qs[t]
        ni[s] = cand[src[t], 0]
        nj[s] = cand[src[t], 1]
        dist[s] = ds[t]
        direction[s, 0] = ux[t]
        direction[s, 1] = uy[t]
    if k < near.size:
        near[k] = -1
    return k


@njit(cache=True)
def near_count(near):  # type: ignore[no-untyped-def]
    """The number of pairs a :func:`_broad_phase` wrote into ``near`` (up to its ``-1``)."""
    for t in range(near.size):
        if near[t] < 0:
            return t
    return near.size


@entry
def world_geometry(P, n, obs_range, layout, state):  # type: ignore[no-untyped-def]
    """The distances of one world at poses ``P`` (agents, then obstacles): the broad phase, ONE batched call
    of the distance core for the pairs within ``obs_range``, the exact results into the near list's entries.
    ``layout`` and ``state`` are the tuples of :meth:`ConvexNavEnv._geometry`, every array of ``state`` one
    entry per near pair (capacity ``near.size``): this step's list (``near``, ``ni``, ``nj``, ``dist``,
    ``direction``, ``warm``, ``intersecting``, and ``was_contact``: whether the pair was in contact at the previous
    step) and the previous step's (``prev_near``, ``prev_warm``, ``prev_intersecting``), which seeds the warm
    starts and ``was_contact`` (both lists are in ascending pair index: one merge) and is then replaced by this
    step's. Memory and time are linear in the number of near pairs. Returns their count, or ``-k`` when the
    buffers are too small for the k pairs (the previous list is left as it was: grow the buffers, call again)."""
    radii, radii_all, obs_vertices, obs_nv, kinds, counts, rows = layout
    near, ni, nj, dist, direction, warm, intersecting, was_contact, prev_near, prev_warm, prev_intersecting = state
    k = _broad_phase(P, n, radii, radii_all, obs_vertices, obs_nv, obs_range, near, ni, nj, dist, direction)
    if k < 0:
        return k
    kp = near_count(prev_near)
    s = 0
    for t in range(k):
        q = near[t]
        while s < kp and prev_near[s] < q:
            s += 1
        if s < kp and prev_near[s] == q:
            warm[t, 0] = prev_warm[s, 0]
            warm[t, 1] = prev_warm[s, 1]
            was_contact[t] = prev_intersecting[s]
        else:  # (no warm start: the pair was not near at the previous step)
            warm[t, 0] = 0.0
            warm[t, 1] = 0.0
            was_contact[t] = False
        intersecting[t] = False
    if k:
        pairs = np.empty((k, 2), np.int64)
        for t in range(k):
            pairs[t, 0] = ni[t]
            pairs[t, 1] = nj[t]
        sep = np.empty((k, 4))
        K.batch_separation(kinds, counts, rows, P, pairs, warm, 0.0, sep)
        for t in range(k):
            dist[t] = max(0.0, sep[t, 0])
            intersecting[t] = sep[t, 1] > 0.5
            vx, vy = sep[t, 2], sep[t, 3]
            if np.isfinite(vx) and np.isfinite(vy) and (vx != 0.0 or vy != 0.0):
                direction[t, 0] = vx
                direction[t, 1] = vy
                warm[t, 0] = vx
                warm[t, 1] = vy
    for t in range(k):
        prev_near[t] = near[t]
        prev_warm[t, 0] = warm[t, 0]
        prev_warm[t, 1] = warm[t, 1]
        prev_intersecting[t] = intersecting[t]
    if k < prev_near.size:
        prev_near[k] = -1
    return k


def _stacked(actions: dict[str, Any], order: list[str], shape: tuple[int, int]) -> Array | None:
    """The joint action as one (n, M) float64 array in one call when it is numeric arrays of shape (M,) in
    agent order (the common case), else None (the caller validates agent by agent and names the culprit)."""
    if list(actions) != order:
        return None
    values = list(actions.values())
    for v in values:
        if type(v) is not np.ndarray or v.dtype.kind not in "fiu":
            return None
    try:
        A = np.array(values, dtype=np.float64)  # numeric arrays only: nothing is parsed
    except ValueError:  # ragged
        return None
    return A if A.shape == shape else None


def _rows(x: Any, n: int, m: int, name: str) -> Array:
    """``x`` (..., n, m) as C-contiguous float64 rows (R, m) (``x`` itself when it already is one)."""
    if (type(x) is np.ndarray and x.shape == (n, m) and x.dtype == np.float64 and x.flags.c_contiguous):
        return x
    a = np.ascontiguousarray(x, dtype=np.float64)
    if a.ndim < 2 or a.shape[-2:] != (n, m):
        raise ValueError(f"{name}: expected shape (..., {n}, {m}), got {a.shape}")
    return a.reshape(-1, m)


@entry
def _all_finite(A):  # type: ignore[no-untyped-def]
    """Whether every entry of the 2-D float64 array ``A`` is finite."""
    for r in range(A.shape[0]):
        for k in range(A.shape[1]):
            if not math.isfinite(A[r, k]):
                return False
    return True


@entry
def _scale_actions(A, mid, half, active, a_out, u_out):  # type: ignore[no-untyped-def]
    """Rows ``A`` (R, M) of normalised actions (row ``r`` is agent ``r % n``): ``a_out = clip(A, -1, 1) *
    active`` and the inputs ``u_out = (a * half + mid) * active`` (``a_out`` may be ``A`` itself)."""
    n = mid.shape[0]
    for r in range(A.shape[0]):
        i = r % n
        for k in range(A.shape[1]):
            a = min(max(A[r, k], -1.0), 1.0) * active[i, k]
            a_out[r, k] = a
            u_out[r, k] = (a * half[i, k] + mid[i, k]) * active[i, k]


@entry
def _step_agents(x, A, mid, half, active, codes, dt, u_out, new):  # type: ignore[no-untyped-def]
    """One period of every agent (row ``r`` is agent ``r % n``): the actions ``A`` clipped in place and
    scaled into ``u_out`` (:func:`_scale_actions`), the poses ``x`` (R, 3) stepped by each agent's closed
    form (:func:`convex_nav.dynamics._closed_form.step_row`) into ``new``. False if a pose is not finite."""
    _scale_actions(A, mid, half, active, A, u_out)
    return _step_rows(x, u_out, codes, dt, new)


def _rows_in_place(A: Array) -> tuple[Array, Array]:
    """``A`` (..., n, M) as a C-contiguous float64 array (itself when it is one) and its (R, M) rows, a view."""
    if not (A.flags.c_contiguous and A.dtype == np.float64):
        A = np.ascontiguousarray(A, dtype=np.float64)
    return A, A.reshape(-1, A.shape[-1])


def _pose_buffers(poses: Array) -> tuple[Array, Array]:
    """Poses (..., 3) as the compiled step takes them (C-contiguous, writable: a read-only view such as
    ``env.poses`` is copied) and an array for the new poses."""
    x = np.ascontiguousarray(poses, dtype=np.float64)
    if not x.flags.writeable:
        x = x.copy()
    return x, np.empty_like(x)


@njit(cache=True)
def _step_rows(x, u, codes, dt, new):  # type: ignore[no-untyped-def]
    """The poses ``x`` (R, 3) held at the inputs ``u`` (R, M) for ``dt`` by each agent's closed form
    (:func:`convex_nav.dynamics._closed_form.step_row`; row ``r`` is agent ``r % n``) into ``new``. False if a
    pose is not finite."""
    n = codes.shape[0]
    m = u.shape[1]
    ok = True
    for r in range(x.shape[0]):
        new[r, 0], new[r, 1], new[r, 2] = step_row(codes[r % n], x[r, 0], x[r, 1], x[r, 2], u[r, 0],
                                                   u[r, 1] if m > 1 else 0.0, u[r, 2] if m > 2 else 0.0, dt)
        ok = ok and math.isfinite(new[r, 0]) and math.isfinite(new[r, 1]) and math.isfinite(new[r, 2])
    return ok


@njit(cache=True)
def _clip_inputs(U, lo, hi, active, mid, half_or_1, a_out):  # type: ignore[no-untyped-def]
    """Rows ``U`` (R, M) of physical inputs (row ``r`` is agent ``r % n``) clipped in place to the box
    ``[lo, hi]`` (zeros in the padding), their normalised actions (:func:`_unscale_inputs`) into ``a_out``."""
    n = mid.shape[0]
    for r in range(U.shape[0]):
        i = r % n
        for k in range(U.shape[1]):
            U[r, k] = min(max(U[r, k], lo[i, k]), hi[i, k]) * active[i, k]
    _unscale_inputs(U, mid, half_or_1, active, a_out)


@entry
def _step_inputs(x, U, lo, hi, mid, half_or_1, active, codes, dt, a_out, new):  # type: ignore[no-untyped-def]
    """One period of every agent held at the physical inputs ``U`` (R, M) (row ``r`` is agent ``r % n``),
    clipped in place to the input box, their normalised actions into ``a_out`` (:func:`_clip_inputs`), the
    poses ``x`` (R, 3) into ``new`` (:func:`_step_rows`). False if a pose is not finite."""
    _clip_inputs(U, lo, hi, active, mid, half_or_1, a_out)
    return _step_rows(x, U, codes, dt, new)


@entry
def _unscale_inputs(U, mid, half_or_1, active, a_out):  # type: ignore[no-untyped-def]
    """The inverse of :func:`_scale_actions`: ``a_out = clip((U - mid) / half, -1, 1) * active`` per row."""
    n = mid.shape[0]
    for r in range(U.shape[0]):
        i = r % n
        for k in range(U.shape[1]):
            a_out[r, k] = min(max((U[r, k] - mid[i, k]) / half_or_1[i, k], -1.0), 1.0) * active[i, k]


@njit(cache=True)
def _clip1(x):  # type: ignore[no-untyped-def]
    return -1.0 if x < -1.0 else (min(x, 1.0))


@entry
def observe_kernel(P, n, goals, goal_inv, at_goal, last_action, near, ni, nj, dist, direction, radii, ka, ko,
                    k_agent_slots, obs_range, rel_inv, size_inv, obs):  # type: ignore[no-untyped-def]
    """Write the observation rows (layout in the module docstring) into ``obs`` (n, obs_dim) from the step's
    near list (``near`` up to its ``-1``, entries as :func:`world_geometry` leaves them: every pair within
    ``obs_range`` is among them)."""
    M = last_action.shape[1]
    S = 9
    base = 5 + M
    n_slots = (obs.shape[1] - base) // S
    k = near_count(near)
    start = np.zeros(n + 1, np.int64)  # each agent's near pairs (compressed rows)
    for t in range(k):
        start[ni[t] + 1] += 1
        if nj[t] < n:
            start[nj[t] + 1] += 1
    for i in range(n):
        start[i + 1] += start[i]
    fill = start[:n].copy()
    other = np.empty(start[n], np.int64)
    pair = np.empty(start[n], np.int64)
    for t in range(k):
        i, j = ni[t], nj[t]
        other[fill[i]] = j
        pair[fill[i]] = t
        fill[i] += 1
        if j < n:
            other[fill[j]] = i
            pair[fill[j]] = t
            fill[j] += 1
    chosen = np.zeros(start[n], dtype=np.bool_)
    for i in range(n):
        th = P[i, 2]
        c, s = np.cos(th), np.sin(th)
        row = obs[i]
        row[0] = c
        row[1] = s
        gx = goals[i, 0] - P[i, 0]
        gy = goals[i, 1] - P[i, 1]
        row[2] = _clip1((c * gx + s * gy) * goal_inv)
        row[3] = _clip1((c * gy - s * gx) * goal_inv)
        row[4] = 1.0 if at_goal[i] else 0.0
        for f in range(M):
            row[5 + f] = last_action[i, f]
        for t in range(n_slots):  # empty slots
            o = base + t * S
            for f in range(S):
                row[o + f] = 0.0
            row[o + 6] = 1.0
        # nearest first, ties by index: agents in slots [0, ka), obstacles in [k_agent_slots, +ko)
        for group in range(2):
            count = ka if group == 0 else ko
            first_slot = 0 if group == 0 else k_agent_slots
            for t in range(count):
                best, bj, bd = -1, -1, np.inf
                for e in range(start[i], start[i + 1]):
                    j = other[e]
                    if chosen[e] or (j < n) != (group == 0):
                        continue
                    d = dist[pair[e]]
                    if d < bd or (d == bd and j < bj):
                        best, bj, bd = e, j, d
                if best < 0 or bd > obs_range:
                    break
                chosen[best] = True
                q = pair[best]
                sign = 1.0 if ni[q] == i else -1.0
                o = base + (first_slot + t) * S
                rx = P[bj, 0] - P[i, 0]
                ry = P[bj, 1] - P[i, 1]
                dth = P[bj, 2] - th
                wx, wy = sign * direction[q, 0], sign * direction[q, 1]
                row[o + 0] = _clip1((c * rx + s * ry) * rel_inv)
                row[o + 1] = _clip1((c * ry - s * rx) * rel_inv)
                row[o + 2] = np.cos(dth)
                row[o + 3] = np.sin(dth)
                row[o + 4] = _clip1(c * wx + s * wy)
                row[o + 5] = _clip1(c * wy - s * wx)
                row[o + 6] = bd / obs_range
                row[o + 7] = min(radii[bj] * size_inv, 1.0)
                row[o + 8] = 1.0


@entry
def outcome_kernel(ni, nj, n, near, contact, was_contact, collisions, poses, goals, goal_headings, goal_dist,
                    reached, action, goal_tol, heading_tol, w_progress, goal_bonus, w_collision, w_effort,
                    reward, cost, at_goal):  # type: ignore[no-untyped-def]
    """Contacts, collision events (separated -> intersecting), goal arrival and the reward of one
    step (only the step's near pairs can be in contact; ``contact`` and ``was_contact`` per entry of the near
    list, as :func:`world_geometry` leaves them). Updates ``collisions``, ``goal_dist``,
    ``reached`` in place; returns whether any event happened. A NaN goal heading means any heading will
    do."""
    for i in range(n):
        cost[i] = 0.0
    any_event = False
    for t in range(near_count(near)):
        if contact[t]:
            i, j = ni[t], nj[t]
            cost[i] = 1.0
            if j < n:
                cost[j] = 1.0
            if not was_contact[t]:
                any_event = True
                collisions[i] += 1
                if j < n:
                    collisions[j] += 1
    for i in range(n):
        gx = goals[i, 0] - poses[i, 0]
        gy = goals[i, 1] - poses[i, 1]
        gd = np.sqrt(gx * gx + gy * gy)
        ok = gd <= goal_tol
        gh = goal_headings[i]
        if ok and not np.isnan(gh):
            e = (poses[i, 2] - gh + np.pi) % (2.0 * np.pi) - np.pi
            ok = abs(e) <= heading_tol
        at_goal[i] = ok
        effort = 0.0
        for k in range(action.shape[1]):
            effort += action[i, k] * action[i, k]
        r = w_progress * (goal_dist[i] - gd) - w_collision * cost[i] - w_effort * effort
        if ok and not reached[i]:
            r += goal_bonus
            reached[i] = True
        reward[i] = r
        goal_dist[i] = gd
    return any_event


use_compiled(globals())
