"""One policy contract for scripted controllers and trained models: joint observations in, joint actions out.

A :class:`Policy` maps the observation dict of a PettingZoo parallel env (``agent -> obs``) to an
action dict of *normalised* actions in ``[-1, 1]^M`` (the env's action space). ``env`` is passed too,
so a scripted controller can read the world (``env.unwrapped.world``) and convert its physical inputs
(``env.unwrapped.input_to_action``); a learned policy ignores it beyond a space check. ``reset(seed)``
is called at the start of every episode.

* :class:`ScriptedPolicy` -- any ``controller(world) -> U (n, m_max)`` of :mod:`agents.nominal`;
* :class:`RandomPolicy` -- uniform actions from its own seeded generator;
* :class:`SB3Policy` -- a saved stable-baselines3 model acting for every agent with shared parameters
  (deterministic actions); :meth:`SB3Policy.load` checks the model's spaces against the env's.
"""

from __future__ import annotations

import zipfile
from pathlib import Path
from typing import Any, Protocol, runtime_checkable

import numpy as np
from numpy.typing import NDArray

__all__ = ["POLICY_NAMES", "Policy", "RandomPolicy", "SB3Policy", "ScriptedPolicy", "make_policy"]

Obs = dict[str, NDArray[np.float32]]


@runtime_checkable
class Policy(Protocol):
    """Joint observations in, joint normalised actions out."""

    def act(self, observations: Obs, env: Any) -> dict[str, NDArray[np.float32]]:
        """Actions for every agent of ``observations`` (the env's current agents)."""
        ...

    def reset(self, seed: int | None = None) -> None:
        """Start of an episode (``seed`` is the episode's seed, if any)."""
        ...


class ScriptedPolicy:
    """A world-based controller (``controller(world) -> U (n, m_max)`` physical inputs) as a Policy."""

    def __init__(self, controller: Any, name: str | None = None):
        self.controller = controller
        self.name = name or type(controller).__name__

    def reset(self, seed: int | None = None) -> None:
        reset = getattr(self.controller, "reset", None)
        if callable(reset):
            reset()

    def act(self, observations: Obs, env: Any) -> dict[str, NDArray[np.float32]]:
        raw = env.unwrapped
        world = raw.world
        U = np.asarray(self.controller(world), dtype=np.float64)
        index = {a: i for i, a in enumerate(world.agents)}
        return {a: raw.input_to_action(a, U[index[a], : world.dynamics[index[a]].input_dim]) for a in observations}

    def __repr__(self) -> str:
        return f"ScriptedPolicy({self.name})"


class RandomPolicy:
    """Uniform random actions in ``[-1, 1]^M`` from a generator seeded by ``seed`` (and by every
    ``reset(seed)`` that passes one), so a seeded evaluation is reproducible."""

    def __init__(self, seed: int | None = None):
        self.seed = seed
        self.rng = np.random.default_rng(seed)

    def reset(self, seed: int | None = None) -> None:
        if seed is not None:
            self.rng = np.random.default_rng([seed, 0 if self.seed is None else int(self.seed)])

    def act(self, observations: Obs, env: Any) -> dict[str, NDArray[np.float32]]:
        out = {}
        for a in observations:
            space = env.action_space(a)
            out[a] = self.rng.uniform(space.low, space.high).astype(space.dtype)
        return out

    def __repr__(self) -> str:
        return f"RandomPolicy(seed={self.seed})"


def _box_signature(space: Any) -> tuple[Any, ...]:
    return (type(space).__name__, tuple(getattr(space, "shape", ()) or ()), str(getattr(space, "dtype", "")))


def _describe(space: Any) -> str:
    return f"{type(space).__name__}(shape={tuple(getattr(space, 'shape', ()) or ())}, {getattr(space, 'dtype', '')})"


def check_spaces(model_obs: Any, model_act: Any, env: Any, what: str = "policy") -> None:
    """Raise ``ValueError`` unless every agent of ``env`` has exactly the model's observation and action
    spaces (type, shape, dtype and bounds)."""
    for a in env.possible_agents:
        for kind, mine, theirs in (("observation", model_obs, env.observation_space(a)),
                                   ("action", model_act, env.action_space(a))):
            same = _box_signature(mine) == _box_signature(theirs)
            if same and hasattr(mine, "low"):
                same = bool(np.array_equal(mine.low, theirs.low) and np.array_equal(mine.high, theirs.high))
            if not same:
                d_mine, d_theirs = _describe(mine), _describe(theirs)
                if d_mine == d_theirs:
                    d_theirs += " with other bounds"
                raise ValueError(
                    f"{what}: its {kind} space {d_mine} does not match the environment's {d_theirs} (agent {a!r}); "
                    "was it trained on another scenario or with other options (n_neighbours, ...)?")


class SB3Policy:
    """A stable-baselines3 model acting for every agent with shared parameters (deterministic)."""

    def __init__(self, model: Any, deterministic: bool = True, path: str | Path | None = None):
        self.model = model
        self.deterministic = deterministic
        self.path = None if path is None else Path(path)

    @classmethod
    def load(cls, path: str | Path, env: Any, algo: str = "PPO", deterministic: bool = True) -> SB3Policy:
        """Load ``path`` (a ``.zip`` saved by SB3, or a run folder holding ``model.zip``) for ``env``.

        Raises ``FileNotFoundError`` if there is no such file, ``ValueError`` if it is not a readable SB3
        model or its spaces do not match the env's -- before anything runs.
        """
        import stable_baselines3

        p = Path(path)
        if p.is_dir():
            p = p / "model.zip"
        if not p.exists() and p.suffix != ".zip" and p.with_suffix(".zip").exists():
            p = p.with_suffix(".zip")
        if not p.is_file():
            raise FileNotFoundError(f"policy: no saved model at {path!s} (expected a .zip saved by stable-baselines3 "
                                    "or a run folder with model.zip)")
        if not zipfile.is_zipfile(p):
            raise ValueError(f"policy: {p} is not a stable-baselines3 model (not a zip archive; corrupt or truncated?)")
        algo_cls = getattr(stable_baselines3, algo, None)
        if algo_cls is None:
            raise ValueError(f"policy: unknown stable-baselines3 algorithm {algo!r}")
        try:
            model = algo_cls.load(p, device="cpu")
        except Exception as e:
            raise ValueError(f"policy: cannot load {p} as a stable-baselines3 {algo} model ({type(e).__name__}: {e})") from e
        check_spaces(model.observation_space, model.action_space, env, what=f"policy {p}")
        return cls(model, deterministic, p)

    def reset(self, seed: int | None = None) -> None:
        pass

    def act(self, observations: Obs, env: Any) -> dict[str, NDArray[np.float32]]:
        agents = list(observations)
        if not agents:
            return {}
        obs = np.stack([observations[a] for a in agents])
        actions, _ = self.model.predict(obs, deterministic=self.deterministic)
        actions = np.asarray(actions, dtype=np.float32)
        return {a: actions[i] for i, a in enumerate(agents)}

    def __repr__(self) -> str:
        return f"SB3Policy({self.path})"


POLICY_NAMES = ("nominal", "straight", "random", "ppo:PATH")


def make_policy(name: str, env: Any, seed: int | None = None) -> Any:
    """``nominal`` (P control / polar CLF), ``straight`` (straight line through everyone), ``random``,
    or ``ppo:PATH`` (an SB3 PPO model); errors name the valid choices."""
    from agents.nominal import Proportional, StraightLine

    if name == "nominal":
        return ScriptedPolicy(Proportional(), "nominal")
    if name == "straight":
        return ScriptedPolicy(StraightLine(), "straight")
    if name == "random":
        return RandomPolicy(seed)
    if name.startswith("ppo:"):
        return SB3Policy.load(name[len("ppo:"):], env, algo="PPO")
    raise ValueError(f"policy: unknown policy {name!r}; valid: {', '.join(POLICY_NAMES)}")
