"""What RL libraries beyond SB3 need from the environment: a fixed layout of numeric infos.

TorchRL's ``PettingZooWrapper`` builds its info spec from the infos ``reset`` returns and, at every
step, writes each info entry into that spec as a tensor: a key the reset did not have raises
``KeyError`` and a value that is not a number or an array (the shield's nested
``infos[agent]["shield"]`` dict, its ``status`` string) cannot be carried. :class:`NumericInfos` gives
such a client exactly the numeric entries of the reset infos, on every reset and step:

* entries whose value is a number, a bool or a numeric array are kept; others are dropped;
* a step info carries the reset's keys (a key the env leaves out of a step, such as
  ``TimeLimit.truncated`` before the last step, gets a zero of its reset value's type and shape);
  numeric keys a step adds that the reset did not have are dropped.

The raw env's own infos (``cost``, ``collisions``, ``at_goal``, ``TimeLimit.truncated``) and the
shield's flat keys (``shield_correction``, ``shield_intervened``, ``shield_h_min``,
``shield_fallback``) are all numeric and present at reset, so they all reach the client::

    from torchrl.envs.libs.pettingzoo import PettingZooWrapper
    env = PettingZooWrapper(env=NumericInfos(NCBFShield(convex_nav.parallel_env("circle_swap"))))
"""

from __future__ import annotations

from typing import Any

import numpy as np
from pettingzoo.utils.wrappers import BaseParallelWrapper

__all__ = ["NumericInfos", "is_numeric"]


def is_numeric(value: Any) -> bool:
    """A Python or numpy number or bool, or an array of them."""
    if isinstance(value, (bool, int, float, np.number, np.bool_)):
        return True
    return isinstance(value, np.ndarray) and value.dtype.kind in "biuf"


class NumericInfos(BaseParallelWrapper):
    """Only the numeric info entries, with the keys of the last reset on every step (module docstring)."""

    def __init__(self, env: Any):
        super().__init__(env)
        self._zeros: dict[str, dict[str, Any]] = {}

    def reset(self, seed: int | None = None, options: dict[str, Any] | None = None) -> Any:
        obs, infos = self.env.reset(seed=seed, options=options)
        kept = {a: {k: v for k, v in info.items() if is_numeric(v)} for a, info in infos.items()}
        self._zeros = {a: {k: np.zeros_like(v)[()] for k, v in info.items()} for a, info in kept.items()}
        return obs, kept

    def step(self, actions: dict[str, Any]) -> Any:
        obs, rew, term, trunc, infos = self.env.step(actions)
        out = {}
        for a, info in infos.items():
            zeros = self._zeros.get(a, {})
            out[a] = {k: info[k] if k in info and is_numeric(info[k]) else z for k, z in zeros.items()}
        return obs, rew, term, trunc, out
