"""The shield of the batched env (:mod:`convex_nav.vector_env`): B worlds' filters, deadlock resolution and info
keys behind one object, so that the environment layer never imports this package.

``convex_nav.vector_env(..., shield="ncbf")`` finds the name among the entry points of the group
``convex_nav.vector_shields`` (declared in ``pyproject.toml``: ``ncbf``, ``circle``, ``none``, each a factory
``(env, num_envs, options) -> VectorShield``) and calls it with the first world's ParallelEnv; another package
can register its own shield there, or pass such a factory as ``shield=`` directly. What a vector env asks of
the object (the protocol, all of it public):

* ``filtering`` -- True when it changes inputs (``"none"`` passes them through with the same info keys);
* ``reset(envs)`` / ``reset_world(w, env)`` -- after the worlds' (world ``w``'s) ParallelEnv reset;
* ``certify(poses, u_nominal, goals, at_goal) -> (u_safe, report)`` -- (B, n, ...) arrays;
* ``infos(u_nominal, u_safe, report, status)`` -- the ``shield_*`` info arrays;
* ``replayer(w, env)`` / ``adopt_replay(w, env, stepper)`` -- a checkpoint's replay of world ``w``.

World ``w`` is what :class:`shields.NCBFShield` (or the wrapper of the same name) does on its own
ParallelEnv, bit for bit: the same filter (:meth:`NCBFShield.filter_for`), the same deadlock resolution
(:func:`shields.deadlock.resolved_certify`), all worlds' filters certified in one
:class:`shields.batch.FilterBatch` call.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from typing import Any

import numpy as np
from numpy.typing import NDArray

from shields.batch import FilterBatch
from shields.deadlock import DeadlockConfig, DeadlockResolver, resolved_certify
from shields.wrapper import SHIELDS, NoShield

__all__ = ["VectorShield", "circle", "ncbf", "none"]

Array = NDArray[np.float64]


class VectorShield:
    """The shield ``name`` (a key of :data:`shields.wrapper.SHIELDS`) over ``num_envs`` worlds like ``env``,
    with ``options`` the wrapper's keyword arguments (``deadlock``, ``radius`` and :class:`ShieldConfig`
    fields), validated here: ``ValueError`` naming the argument."""

    def __init__(self, name: str, env: Any, num_envs: int, options: dict[str, Any] | None = None):
        if name not in SHIELDS:
            raise ValueError(f"shield: unknown shield {name!r}; valid: None, {', '.join(map(repr, sorted(SHIELDS)))}")
        opts = dict(options or {})
        self.name = name
        self.options = opts
        self.num_envs = int(num_envs)
        self.num_agents = len(env.possible_agents)
        self._cls: Any = None
        self._config: Any = None
        self._filters: FilterBatch | None = None
        self._resolver: DeadlockResolver | None = None
        self._contacts: list[Any] = [None] * self.num_envs
        if SHIELDS[name] is NoShield:
            if opts:
                raise ValueError(f"shield_options: 'none' takes no options, got {sorted(opts)}")
            return
        self._cls = SHIELDS[name]
        rest = {k: v for k, v in opts.items() if k != "deadlock"}
        self._config = self._cls.shield_config(env, **rest)  # validates now
        dl = DeadlockConfig.from_option(opts.get("deadlock", self._cls.DEADLOCK_DEFAULT))
        if dl is not None:
            self._resolver = DeadlockResolver([a.dynamics for a in env.scenario.agents], dl, self.num_envs)

    @property
    def filtering(self) -> bool:
        """Whether inputs go through filters (False for ``"none"``)."""
        return self._cls is not None

    @property
    def filters(self) -> FilterBatch | None:
        """The worlds' :class:`shields.batch.FilterBatch` (None for ``"none"`` or before the first reset)."""
        return self._filters

    def reset(self, envs: Sequence[Any]) -> None:
        """Every world reset (``envs[w]`` world w's ParallelEnv): filters rebuilt or reused, episodes forgotten."""
        if self._cls is not None:
            old = self._filters.filters if self._filters is not None else [None] * len(envs)
            self._filters = FilterBatch([self._cls.filter_for(env.world, self._config, prev)
                                         for env, prev in zip(envs, old)])
        if self._resolver is not None:
            self._resolver.reset()
            self._contacts = [None] * self.num_envs

    def reset_world(self, w: int, env: Any) -> None:
        """World ``w`` alone reset (its ParallelEnv ``env``): its filter swapped if its layout changed."""
        if self._filters is not None:
            old = self._filters.filters[w]
            new = self._cls.filter_for(env.world, self._config, old)
            if new is not old:
                self._filters.replace(w, new)
        if self._resolver is not None:
            self._resolver.reset([w])
            self._contacts[w] = None

    def certify(self, poses: Array, u_nominal: Array, goals: Array, at_goal: NDArray[np.bool_]) -> tuple[Array, Any]:
        """Safe inputs (B, n, m) for every world and the batch's report (None for ``"none"``)."""
        if self._filters is None:
            return u_nominal, None
        filters = self._filters
        if self._resolver is None:
            return filters.certify(poses, u_nominal)
        Us, rep = resolved_certify(self._resolver, lambda A2, W: filters.certify(poses, A2, W), poses, u_nominal,
                                   self._contacts, goals, at_goal)
        self._contacts = _Contacts(rep)
        return Us, rep

    def infos(self, u_nominal: Array, u_safe: Array, rep: Any, status: str) -> dict[str, Any]:
        """The ``shield_*`` info arrays of a step (``rep`` None: neutral values with ``status``)."""
        B, n = self.num_envs, self.num_agents
        if rep is None:
            return {"shield_correction": np.zeros((B, n)), "shield_intervened": np.zeros((B, n), dtype=np.bool_),
                    "shield_h_min": np.full((B, n), np.inf), "shield_fallback": np.zeros(B, dtype=np.bool_),
                    "shield_status": np.full(B, status, dtype=object), "shield_u_nominal": u_nominal.copy(),
                    "shield_u_safe": u_safe.copy()}
        return {"shield_correction": rep.correction, "shield_intervened": rep.intervened, "shield_h_min": rep.h_min,
                "shield_fallback": rep.fallback, "shield_status": np.array(rep.status, dtype=object),
                "shield_u_nominal": u_nominal, "shield_u_safe": u_safe}

    def replayer(self, w: int, env: Any) -> Any:
        """What replays world ``w``'s saved actions on its ParallelEnv ``env``: the shield's wrapper around it
        with the batch's own filter for that world (``env`` itself for ``"none"``)."""
        if self._filters is None:
            return env
        return self._cls.replaying(env, self._filters.filters[w], **self.options)

    def adopt_replay(self, w: int, env: Any, stepper: Any) -> None:
        """After :meth:`replayer`'s episode: world ``w``'s deadlock state and last contacts are the replay's."""
        if self._resolver is not None and stepper is not env and stepper.resolver is not None:
            self._resolver.load_world(w, stepper.resolver)
            last = stepper.last_report
            self._contacts[w] = None if last is None else (last.pairs, last.pair_distance, last.pair_direction)


class _Contacts:
    """Per world its last contacts ``(pairs, distances, directions)``: read from the batch's report when asked
    for (the deadlock resolver reads those of the worlds where an agent detours), or as set."""

    def __init__(self, rep: Any):
        self._rep = rep
        self._set: dict[int, Any] = {}

    def __len__(self) -> int:
        return len(self._rep.pairs)

    def __getitem__(self, w: int) -> Any:
        if w in self._set:
            return self._set[w]
        rep = self._rep
        return rep.pairs[w], rep.pair_distance[w], rep.pair_direction[w]

    def __setitem__(self, w: int, value: Any) -> None:
        self._set[w] = value


def _factory(name: str) -> Callable[[Any, int, dict[str, Any] | None], VectorShield]:
    def make(env: Any, num_envs: int, options: dict[str, Any] | None = None) -> VectorShield:
        return VectorShield(name, env, num_envs, options)

    make.__name__ = make.__qualname__ = name
    make.__doc__ = f"The {name!r} shield of a vector env (entry point of ``convex_nav.vector_shields``)."
    return make


ncbf = _factory("ncbf")
circle = _factory("circle")
none = _factory("none")
