"""PettingZoo parallel wrappers that project every joint action through a safety filter.

``NCBFShield(env).step(actions)`` is ``self.env.step(self.action(actions))``: the one hook ``action``
validates the joint action as the environment does (same errors, nothing changes on bad input), maps it
to physical inputs (``env.actions_to_inputs``), calls the filter's ``certify(state, u_nominal)``, and
maps back (``env.inputs_to_actions``, in float64 so that the environment applies the certified inputs
exactly). Everything else forwards.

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

    def _nominal(self, actions: Any) -> Array:
        """The joint action, validated as the environment validates it, as physical inputs (n, M)."""
        raw = self.env.unwrapped
        return raw.actions_to_inputs(raw.read_actions(actions))

    def _report(self, U: Array, Us: Array, rep: ShieldReport | None, status: str = "none"
                ) -> tuple[list[dict[str, Any]], list[dict[str, Any]]]:
        """Per agent: the flat numbers and the nested dict of the module docstring."""
        n = U.shape[0]
        if rep is None:
            corr, inter, hmin = [0.0] * n, [False] * n, [float("inf")] * n
            fb, col = False, False
        else:
            corr, inter, hmin = rep.correction.tolist(), rep.intervened.tolist(), rep.h_min.tolist()
            fb, col, status = rep.fallback, rep.colliding, rep.status
        flat, nested = [], []
        for i in range(n):
            flat.append({"shield_correction": corr[i], "shield_intervened": inter[i], "shield_h_min": hmin[i],
                         "shield_fallback": fb})
            d: dict[str, Any] = {"u_nominal": U[i].copy(), "u_safe": Us[i].copy(), "correction": corr[i],
                                 "intervened": inter[i], "h_min": hmin[i], "status": status, "fallback": fb,
                                 "colliding": col}
            if rep is not None and rep.timings is not None:
                d["timings"] = dict(rep.timings)
            nested.append(d)
        return flat, nested

    def _info(self, infos: dict[str, dict[str, Any]], U: Array, Us: Array, rep: ShieldReport | None,
              status: str = "none") -> None:
        flat, nested = self._report(U, Us, rep, status)
        for i, a in enumerate(self.env.unwrapped.possible_agents):
            if a in infos:
                info = infos[a]
                info.update(flat[i])
                info["shield"] = nested[i]

    def reset(self, seed: int | None = None, options: dict[str, Any] | None = None) -> Any:
        obs, infos = self.env.reset(seed=seed, options=options)
        self._reset_hook()
        raw = self.env.unwrapped
        zero = np.zeros((len(raw.possible_agents), raw.action_dim))
        self._info(infos, zero, zero, None, status="reset")
        return obs, infos

    def _reset_hook(self) -> None:
        pass

    def step(self, actions: Any) -> Any:
        safe = self.action(actions)
        obs, rew, term, trunc, infos = self.env.step(safe)
        U, Us, rep = self._last
        self._info(infos, U, Us, rep)
        return obs, rew, term, trunc, infos


class NCBFShield(_ShieldBase):
    """Projects every joint action through the NCBF-QP (:class:`shields.ncbf.NCBFFilter`).

    Keyword arguments are the fields of :class:`~shields.ncbf.ShieldConfig` (``alpha``, ``margin``,
    ``radius``, ``formulation``, ``backend``, ``eps``, ``big_m``, ``check_tol``, ``lookahead``,
    ``recovery_weight``, ``timings``) except ``dt``, which is the environment's. ``radius=None`` uses
    ``max(6 m, filter.min_safe_radius())``; a radius below ``min_safe_radius`` raises ``ValueError`` here,
    as do models the filter rejects (no stop input).
    """

    def __init__(self, env: Any, radius: float | None = None, **config: Any):
        super().__init__(env)
        valid = set(ShieldConfig.__dataclass_fields__) - {"dt", "radius"}
        if "dt" in config:
            raise ValueError(f"dt: the shield holds each input for the environment's dt "
                             f"({env.unwrapped.config.dt} s); set dt on the environment")
        bad = sorted(set(config) - valid)
        if bad:
            raise ValueError(f"unknown shield option(s) {bad}; valid: {sorted(valid | {'radius'})}")
        raw = env.unwrapped
        self._config = ShieldConfig(**config, radius=radius, dt=raw.config.dt)  # validates now
        specs = raw.scenario.agents
        # the agents' models, the radius and the formulation are checked now, not at the first reset
        NCBFFilter(self.shapes_of([s.shape for s in specs]), [s.dynamics for s in specs], config=self._config)
        self.filter: NCBFFilter | None = None
        self._key: tuple[Any, ...] | None = None
        self.last_report: ShieldReport | None = None

    def shapes_of(self, shapes: list[Shape]) -> list[Shape]:
        """The shapes the filter protects (the robots' own, exact)."""
        return list(shapes)

    def _ensure_filter(self) -> NCBFFilter:
        raw = self.env.unwrapped
        lay = raw._layout
        key = (id(lay.obstacles), raw.config.dt)
        if self.filter is None or key != self._key:
            w = raw.world
            self.filter = NCBFFilter(self.shapes_of(list(w.shapes)), w.dynamics, w.obstacles, w.obstacle_poses,
                                     self._config if self._config.dt == w.dt else
                                     ShieldConfig(**{**self._config.__dict__, "dt": w.dt}), agent_names=w.agents)
            self._key = key
        return self.filter

    def _reset_hook(self) -> None:
        self.filter = None
        self._ensure_filter()
        self.last_report = None

    def action(self, actions: Any) -> dict[str, Any]:
        """The hook: nominal joint action -> safe joint action."""
        raw = self.env.unwrapped
        U = self._nominal(actions)
        filt = self._ensure_filter()
        Us, rep = filt.certify(raw.poses, U)
        self.last_report = rep
        self._last = (U, Us, rep)
        A = raw.inputs_to_actions(Us)
        return dict(zip(raw.agents, A))


class CircleCBFShield(NCBFShield):
    """Baseline: the same filter with every robot replaced by its bounding disc (conservative)."""

    def shapes_of(self, shapes: list[Shape]) -> list[Shape]:
        return [_disc(s.bounding_radius) for s in shapes]


class NoShield(_ShieldBase):
    """No filtering; same infos contract (status 'none')."""

    def action(self, actions: Any) -> dict[str, Any]:
        U = self._nominal(actions)
        self._last = (U, U, None)
        return actions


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
