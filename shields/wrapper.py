"""PettingZoo parallel wrappers that project every joint action through a safety filter.

``NCBFShield(env).step(actions)`` is ``self.env.step(self.action(actions))``: the one hook ``action``
converts the normalised actions to physical inputs (``env.action_to_input``), calls the filter's
``certify(state, u_nominal)``, and converts back (``env.input_to_action``). The filter's report is copied
into ``infos[agent]["shield"]``: ``u_nominal``, ``u_safe``, ``correction``, ``intervened``, ``h_min``,
``status``, ``fallback``, ``colliding`` (timings only with ``timings=True``). Everything else forwards.

Baselines behind the same contract: :class:`CircleCBFShield` (each robot over-approximated by its
bounding disc -- the standard CBF-QP the paper improves on; obstacles stay exact) and
:class:`NoShield` (passes actions through, same infos).
"""

from __future__ import annotations

from typing import Any

import numpy as np
from numpy.typing import NDArray
from pettingzoo.utils.wrappers import BaseParallelWrapper

from convex_nav.geometry import DiscIntersection, Shape
from shields.ncbf import NCBFFilter, ShieldConfig, ShieldReport

Array = NDArray[np.float64]

__all__ = ["NCBFShield", "CircleCBFShield", "NoShield", "make_shield", "SHIELDS"]


class _ShieldBase(BaseParallelWrapper):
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

    def _inputs(self, actions: dict[str, Any]) -> Array:
        raw = self.env.unwrapped
        unknown = [a for a in actions if a not in raw.agents]
        if unknown:
            raise ValueError(f"actions: unknown agent id(s) {unknown}")
        missing = [a for a in raw.agents if a not in actions]
        if missing:
            raise ValueError(f"actions: missing agent id(s) {missing}")
        rows = [np.asarray(raw.action_to_input(a, actions[a]), dtype=np.float64) for a in raw.agents]
        m_max = max(r.shape[0] for r in rows)
        return np.stack([np.pad(r, (0, m_max - r.shape[0])) for r in rows])

    def _info(self, infos: dict[str, dict[str, Any]], U: Array, Us: Array, rep: ShieldReport | None) -> None:
        for i, a in enumerate(self.env.unwrapped.agents):
            d: dict[str, Any] = {"u_nominal": U[i].copy(), "u_safe": Us[i].copy()}
            if rep is None:
                d.update(correction=0.0, intervened=False, h_min=float("inf"), status="none", fallback=False,
                         colliding=False)
            else:
                d.update(correction=float(rep.correction[i]), intervened=bool(rep.intervened[i]),
                         h_min=float(rep.h_min[i]), status=rep.status, fallback=rep.fallback,
                         colliding=rep.colliding)
                if rep.timings is not None:
                    d["timings"] = dict(rep.timings)
            infos.setdefault(a, {})["shield"] = d


class NCBFShield(_ShieldBase):
    """Projects every joint action through the NCBF-QP (:class:`shields.ncbf.NCBFFilter`).

    Keyword arguments are the fields of :class:`~shields.ncbf.ShieldConfig` (``alpha``, ``margin``,
    ``radius``, ``formulation``, ``backend``, ``eps``, ``big_m``, ``timings``). ``radius=None`` uses
    ``max(6 m, filter.min_safe_radius(dt))``.
    """

    def __init__(self, env: Any, radius: float | None = None, **config: Any):
        super().__init__(env)
        valid = set(ShieldConfig.__dataclass_fields__)
        bad = sorted(set(config) - valid)
        if bad:
            raise ValueError(f"unknown shield option(s) {bad}; valid: {sorted(valid | {'radius'})}")
        self._radius = radius
        self._config_kw = config
        ShieldConfig(**config, **({} if radius is None else {"radius": radius}))  # validate now
        self.filter: NCBFFilter | None = None
        self._key: tuple[Any, ...] | None = None
        self.last_report: ShieldReport | None = None

    def shapes(self, world: Any) -> list[Shape]:
        """The shapes the filter protects (the robots' own, exact)."""
        return list(world.shapes)

    def _ensure_filter(self) -> NCBFFilter:
        w = self.world
        key = (tuple(id(s) for s in w.shapes), tuple(w.dynamics), tuple(id(o) for o in w.obstacles))
        if self.filter is None or key != self._key:
            cfg = dict(self._config_kw)
            base = NCBFFilter(self.shapes(w), w.dynamics, w.obstacles, w.obstacle_poses,
                              ShieldConfig(**cfg), agent_names=w.agents)
            if self._radius is None:
                cfg["radius"] = max(6.0, base.min_safe_radius(w.dt))
            else:
                cfg["radius"] = self._radius
            self.filter = NCBFFilter(self.shapes(w), w.dynamics, w.obstacles, w.obstacle_poses,
                                     ShieldConfig(**cfg), agent_names=w.agents)
            self._key = key
        return self.filter

    def reset(self, seed: int | None = None, options: dict[str, Any] | None = None) -> Any:
        out = self.env.reset(seed=seed, options=options)
        self.filter = None
        self._ensure_filter()
        self.last_report = None
        return out

    def action(self, actions: dict[str, Any]) -> dict[str, Any]:
        """The hook: nominal joint action -> safe joint action."""
        filt = self._ensure_filter()
        U = self._inputs(actions)
        Us, rep = filt.certify(self.world.poses, U)
        self.last_report = rep
        self._last = (U, Us)
        raw = self.env.unwrapped
        return {a: raw.input_to_action(a, Us[i, : raw.world.dynamics[i].input_dim]) for i, a in enumerate(raw.agents)}

    def step(self, actions: dict[str, Any]) -> Any:
        safe = self.action(actions)
        obs, rew, term, trunc, infos = self.env.step(safe)
        U, Us = self._last
        self._info(infos, U, Us, self.last_report)
        return obs, rew, term, trunc, infos


class CircleCBFShield(NCBFShield):
    """Baseline: the same filter with every robot replaced by its bounding disc (conservative)."""

    def shapes(self, world: Any) -> list[Shape]:
        return [_disc(s.bounding_radius) for s in world.shapes]


class NoShield(_ShieldBase):
    """No filtering; same ``infos[agent]["shield"]`` contract (status 'none')."""

    def action(self, actions: dict[str, Any]) -> dict[str, Any]:
        return actions

    def step(self, actions: dict[str, Any]) -> Any:
        U = self._inputs(actions)
        obs, rew, term, trunc, infos = self.env.step(self.action(actions))
        self._info(infos, U, U, None)
        return obs, rew, term, trunc, infos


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
        return NoShield(env)
    return SHIELDS[name](env, **config)
