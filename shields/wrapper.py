"""PettingZoo parallel wrappers that project every joint action through a safety filter.

``NCBFShield(env).step(actions)`` is ``self.env.step(self.action(actions))``: the one hook ``action``
validates the joint action as the environment does (same errors, nothing changes on bad input), maps it
to physical inputs (``env.actions_to_inputs``), calls the filter's ``certify(state, u_nominal)`` (past its
argument check: the state is the environment's own poses and the inputs were just validated), and
maps back (``env.inputs_to_actions``). ``step`` on the environment itself skips the way back: it holds the
certified inputs exactly (``env.step_inputs``); over another wrapper it steps the hook's actions, which
map to the same inputs up to rounding (one ulp). Everything else forwards.

Infos: on every step, the final one included, and at reset, every agent's infos carry the flat numbers
``shield_correction``, ``shield_intervened``, ``shield_h_min``, ``shield_fallback`` (clients such as
TorchRL carry only arrays and numbers) and the dict ``infos[agent]["shield"]`` with ``u_nominal``,
``u_safe``, ``correction``, ``intervened``, ``h_min``, ``status``, ``fallback``, ``colliding`` (and
``timings`` with ``timings=True``). Reset infos hold neutral values (status ``"reset"``).

Baselines behind the same contract: :class:`CircleCBFShield` (each robot over-approximated by its
bounding disc -- the standard CBF-QP the paper improves on; obstacles stay exact) and
:class:`NoShield` (passes actions through, same infos).
"""

from __future__ import annotations

import dataclasses
from typing import Any

import numpy as np
from numpy.typing import NDArray
from pettingzoo.utils.wrappers import BaseParallelWrapper

from convex_nav.geometry import DiscIntersection, Shape
from shields.deadlock import DeadlockConfig, DeadlockResolver, resolved_certify
from shields.ncbf import NCBFFilter, ShieldConfig, ShieldReport

Array = NDArray[np.float64]

__all__ = ["NCBFShield", "CircleCBFShield", "NoShield", "make_shield", "SHIELDS"]

_INF = float("inf")


class _ShieldBase(BaseParallelWrapper):
    def __init__(self, env: Any):
        super().__init__(env)
        self._raw = env.unwrapped  # the ConvexNavEnv underneath (looked up once: the step path uses it)

    def __getattr__(self, name: str) -> Any:
        if name == "env":  # during unpickling, before __init__ state is restored
            raise AttributeError(name)
        return super().__getattr__(name)

    @property
    def metadata(self) -> dict[str, Any]:  # type: ignore[override]
        return self.env.metadata

    @property
    def world(self) -> Any:
        return self.env.unwrapped.world

    def _nominal(self, actions: Any) -> Array:
        """The joint action, validated as the environment validates it, as physical inputs (n, M)."""
        raw = self._raw
        return raw.actions_to_inputs(raw.read_actions(actions))

    def _info(self, infos: dict[str, dict[str, Any]], U: Array, Us: Array, rep: ShieldReport | None,
              status: str = "none") -> None:
        """Per agent the flat numbers and the nested dict of the module docstring, built in one pass. ``U`` and
        ``Us`` (n, M) are the caller's to give away: each agent's entries are their rows (views). Plain item assignments and row indexing:
        ``dict.update`` and iterating an array cost several times more in a step loop."""
        agents = self._raw.possible_agents
        # the env builds its infos in agent order: walk them directly (else look every agent up)
        rows = infos.values() if (self.env is self._raw or list(infos) == agents) else \
            [infos.get(a) for a in agents]
        i = 0
        if rep is None:  # neutral values (NoShield, reset)
            for info in rows:
                u0 = U[i]
                u1 = Us[i]
                i += 1
                if info is None:
                    continue
                info["shield_correction"] = 0.0
                info["shield_intervened"] = False
                info["shield_h_min"] = _INF
                info["shield_fallback"] = False
                info["shield"] = {"u_nominal": u0, "u_safe": u1, "correction": 0.0, "intervened": False, "h_min": _INF,
                                  "status": status, "fallback": False, "colliding": False}
            return
        fb, col, status, timings = rep.fallback, rep.colliding, rep.status, rep.timings
        for info, c, it, hm in zip(rows, rep.correction.tolist(), rep.intervened.tolist(), rep.h_min.tolist()):
            u0 = U[i]
            u1 = Us[i]
            i += 1
            if info is None:
                continue
            info["shield_correction"] = c
            info["shield_intervened"] = it
            info["shield_h_min"] = hm
            info["shield_fallback"] = fb
            d = {"u_nominal": u0, "u_safe": u1, "correction": c, "intervened": it, "h_min": hm, "status": status,
                 "fallback": fb, "colliding": col}
            if timings is not None:
                d["timings"] = dict(timings)
            info["shield"] = d

    def reset(self, seed: int | None = None, options: dict[str, Any] | None = None) -> Any:
        obs, infos = self.env.reset(seed=seed, options=options)
        self._reset_hook()
        raw = self.env.unwrapped
        shape = (len(raw.possible_agents), raw.action_dim)
        self._info(infos, np.zeros(shape), np.zeros(shape), None, status="reset")
        return obs, infos

    def _reset_hook(self) -> None:
        pass

    def action(self, actions: Any) -> dict[str, Any]:
        """The hook: nominal joint action -> the joint action to apply (the safe inputs' normalised actions)."""
        raw = self._raw
        return dict(zip(raw.agents, raw.inputs_to_actions(self._safe_inputs(actions))))

    def _safe_inputs(self, actions: Any) -> Array:
        """The physical inputs (n, M) to apply for a nominal joint action (validated as the env validates)."""
        raise NotImplementedError

    def step(self, actions: Any) -> Any:
        raw = self._raw
        if self.env is raw:  # wrapping the env itself: it holds the safe inputs exactly (no action round trip)
            obs, rew, term, trunc, infos = raw.step_inputs(self._safe_inputs(actions))
        else:
            obs, rew, term, trunc, infos = self.env.step(self.action(actions))
        U, Us, rep = self._applied()
        self._info(infos, U, Us, rep)
        return obs, rew, term, trunc, infos

    def _applied(self) -> tuple[Array, Array, ShieldReport | None]:
        """After a step: the nominal inputs, the applied inputs (arrays nobody else holds: the infos get their
        rows) and the report."""
        return self._last


class NCBFShield(_ShieldBase):
    """Projects every joint action through the NCBF-QP (:class:`shields.ncbf.NCBFFilter`).

    Keyword arguments are the fields of :class:`~shields.ncbf.ShieldConfig` (``alpha``, ``margin``,
    ``radius``, ``formulation``, ``backend``, ``eps``, ``big_m``, ``check_tol``, ``lookahead``,
    ``recovery_weight``, ``timings``) except ``dt``, which is the environment's, and ``deadlock``.
    ``radius=None`` uses ``max(6 m, filter.min_safe_radius())``; a radius below ``min_safe_radius`` raises
    ``ValueError`` here, as do models the filter rejects (no stop input).

    ``deadlock`` (default True): deadlock resolution (:mod:`shields.deadlock`) -- stalled agents detour by
    the right-hand rule and agents give way by priority; only the point the QP projects and its cost
    weights change, never its rows. False turns it off; a :class:`~shields.deadlock.DeadlockConfig` or a
    dict of its fields tunes it. The infos' ``u_nominal``, ``correction`` and ``intervened`` are always
    those of the action the wrapper received.
    """

    DEADLOCK_DEFAULT: Any = True
    """The ``deadlock`` option's default (the vector environment's too)."""

    def __init__(self, env: Any, radius: float | None = None, deadlock: Any = DEADLOCK_DEFAULT, **config: Any):
        super().__init__(env)
        self._config = self.shield_config(env.unwrapped, radius=radius, **config)  # validates now
        self.deadlock = DeadlockConfig.from_option(deadlock)
        self.resolver = None if self.deadlock is None else DeadlockResolver(
            [a.dynamics for a in env.unwrapped.scenario.agents], self.deadlock)
        self.filter: NCBFFilter | None = None
        self._key: tuple[Any, ...] | None = None
        self.last_report: ShieldReport | None = None

    @property
    def filter_config(self) -> ShieldConfig:
        """The filter's configuration (validated at construction; every episode's filter is built with it)."""
        return self._config

    @classmethod
    def shield_config(cls, raw: Any, radius: float | None = None, **config: Any) -> ShieldConfig:
        """The filter's configuration for the raw environment ``raw`` from the wrapper's keyword arguments,
        checked now (option names, values, the agents' models, the radius and the formulation), not at the
        first reset."""
        valid = set(ShieldConfig.__dataclass_fields__) - {"dt", "radius"}
        if "dt" in config:
            raise ValueError(f"dt: the shield holds each input for the environment's dt "
                             f"({raw.config.dt} s); set dt on the environment")
        bad = sorted(set(config) - valid)
        if bad:
            raise ValueError(f"unknown shield option(s) {bad}; valid: {sorted(valid | {'radius'})}")
        cfg = ShieldConfig(**config, radius=radius, dt=raw.config.dt)
        specs = raw.scenario.agents
        NCBFFilter(cls.shapes_of([s.shape for s in specs]), [s.dynamics for s in specs], config=cfg)
        return cfg

    @staticmethod
    def shapes_of(shapes: list[Shape]) -> list[Shape]:
        """The shapes the filter protects (the robots' own, exact)."""
        return list(shapes)

    @classmethod
    def replaying(cls, env: Any, filt: NCBFFilter, radius: float | None = None, **config: Any) -> NCBFShield:
        """This shield around ``env`` (already reset) certifying with ``filt`` as it stands: for replaying a
        recorded episode into a filter of :mod:`convex_nav.vector_env` (checkpoints without pickles)."""
        shield = cls(env, radius=radius, **config)
        raw = env.unwrapped
        shield.filter, shield._key = filt, (id(raw.layout.obstacles), raw.config.dt)
        return shield

    @classmethod
    def filter_for(cls, world: Any, config: ShieldConfig, previous: NCBFFilter | None = None) -> NCBFFilter:
        """The filter of one episode of ``world`` (a :class:`convex_nav.env.World`): ``previous`` (the last
        episode's) reset when it guards the same obstacles at the same poses, else a new one."""
        if (previous is not None and previous.obstacles is world.obstacles and previous.config.dt == world.dt
                and np.array_equal(previous.obstacle_poses, world.obstacle_poses)):
            previous.reset()
            return previous
        cfg = config if config.dt == world.dt else dataclasses.replace(config, dt=world.dt)
        return NCBFFilter(cls.shapes_of(list(world.shapes)), world.dynamics, world.obstacles, world.obstacle_poses,
                          cfg, agent_names=world.agents)

    def _ensure_filter(self) -> NCBFFilter:
        raw = self._raw
        key = self._key
        if self.filter is None or key is None or id(raw.layout.obstacles) != key[0] or raw.config.dt != key[1]:
            self.filter = self.filter_for(raw.world, self._config)
            self._key = (id(raw.layout.obstacles), raw.config.dt)
        return self.filter

    def _reset_hook(self) -> None:
        raw = self.env.unwrapped
        self.filter = self.filter_for(raw.world, self._config, self.filter)
        self._key = (id(raw.layout.obstacles), raw.config.dt)
        self.last_report = None
        if self.resolver is not None:
            self.resolver.reset()

    def _safe_inputs(self, actions: Any) -> Array:
        """Nominal joint action -> safe inputs (the filter's ``certify`` on the physical inputs, with
        deadlock resolution's inputs and weights when it is on)."""
        raw = self._raw
        U = self._nominal(actions)
        filt = self._ensure_filter()
        res = self.resolver
        if res is None:
            Us, rep = filt.certify_checked(raw.poses, U)  # the env's own poses and validated actions: checked already
        else:
            last = self.last_report
            contacts = [None if last is None else (last.pairs, last.pair_distance, last.pair_direction)]
            X = raw.poses
            Us, rep = resolved_certify(res, lambda A, W: filt.certify_checked(X, A[0], W[0]), X[None], U[None], contacts,
                                       raw.goals[None], raw.at_goal[None], batched=False)
        self.last_report = rep
        self._last = (U, Us, rep)
        return Us


class CircleCBFShield(NCBFShield):
    """Baseline: the same filter with every robot replaced by its bounding disc (conservative)."""

    @staticmethod
    def shapes_of(shapes: list[Shape]) -> list[Shape]:
        return [_disc(s.bounding_radius) for s in shapes]


class NoShield(_ShieldBase):
    """No filtering; same infos contract (status 'none')."""

    def action(self, actions: Any) -> dict[str, Any]:
        return actions

    def step(self, actions: Any) -> Any:
        out = self.env.step(actions)  # the env validates and applies the nominal joint action itself
        U = self._raw.last_inputs  # what it applied: the nominal inputs themselves (twice: distinct arrays)
        self._info(out[4], U.copy(), U.copy(), None)
        return out


_DISCS: dict[float, DiscIntersection] = {}


def _disc(r: float) -> DiscIntersection:
    d = _DISCS.get(r)
    if d is None:
        d = _DISCS[r] = DiscIntersection(np.zeros((1, 2)), np.array([r]))
    return d


SHIELDS = {"none": NoShield, "ncbf": NCBFShield, "circle": CircleCBFShield}


def make_shield(env: Any, name: str, **config: Any) -> Any:
    """Wrap ``env`` with the shield called ``name`` ('none', 'ncbf', 'circle')."""
    if name not in SHIELDS:
        raise ValueError(f"shield: unknown shield {name!r}; valid: {sorted(SHIELDS)}")
    if name == "none":
        if config:
            raise ValueError(f"shield: 'none' takes no options, got {sorted(config)}")
        return NoShield(env)
    return SHIELDS[name](env, **config)
