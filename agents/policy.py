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

Saved policies (:func:`save_policy`) are two files that load without running code: ``policy.json``
(format, spaces, network settings, whatever the trainer adds) and ``policy.pt`` (the state dict,
read with ``torch.load(..., weights_only=True)``). A stable-baselines3 ``.zip`` is loaded only with
``trust=True``: SB3 unpickles its ``data`` entry, and a crafted file runs any code it holds then.
"""

from __future__ import annotations

import io
import zipfile
from collections.abc import Mapping
from pathlib import Path
from typing import Any, Protocol, runtime_checkable

import numpy as np
from numpy.typing import NDArray

from agents.files import read_json, write_bytes, write_json

__all__ = ["POLICY_FORMAT", "Policy", "RandomPolicy", "SB3Policy", "ScriptedPolicy",
           "policy_kwargs_from_json", "save_policy", "space_from_json", "space_to_json"]

POLICY_FORMAT = "convex_nav/sb3-actor-critic/1"
"""``format`` of a ``policy.json``: an SB3 ``ActorCriticPolicy`` (PPO's ``MlpPolicy``) in ``policy.pt``."""

_ACTIVATIONS = ("Tanh", "ReLU", "ELU", "LeakyReLU", "GELU", "SiLU")
_TRUST_HINT = ("loading a stable-baselines3 .zip unpickles its 'data' entry, which runs any code a crafted file "
               "holds; pass --trust (trust=True) only for a file you made or trust. train.ppo writes policy.json "
               "+ policy.pt, which load without it")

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


def space_to_json(space: Any) -> dict[str, Any]:
    """A ``Box`` as JSON (type, shape, dtype, bounds)."""
    import gymnasium

    if not isinstance(space, gymnasium.spaces.Box):
        raise ValueError(f"space: only Box spaces are saved, got {type(space).__name__}")  # noqa: TRY004
    return {"type": "Box", "shape": list(space.shape), "dtype": str(space.dtype),
            "low": space.low.astype(np.float64).ravel().tolist(), "high": space.high.astype(np.float64).ravel().tolist()}


def space_from_json(d: Any) -> Any:
    """The inverse of :func:`space_to_json` (``ValueError`` on anything else)."""
    import gymnasium

    if not isinstance(d, Mapping) or d.get("type") != "Box" or d.get("dtype") not in ("float32", "float64"):
        raise ValueError(f"not a saved Box space: {d!r:.200}")
    shape = tuple(int(k) for k in d["shape"])
    low = np.asarray(d["low"], dtype=d["dtype"]).reshape(shape)
    high = np.asarray(d["high"], dtype=d["dtype"]).reshape(shape)
    return gymnasium.spaces.Box(low, high, shape, dtype=np.dtype(d["dtype"]))


def policy_kwargs_from_json(d: Mapping[str, Any]) -> dict[str, Any]:
    """SB3 ``policy_kwargs`` from their JSON form (``activation_fn`` by name, one of a few torch.nn
    activations; ``net_arch`` as lists of ints)."""
    import torch

    out = dict(d)
    act = out.get("activation_fn", "Tanh")
    if act not in _ACTIVATIONS:
        raise ValueError(f"activation_fn: must be one of {', '.join(_ACTIVATIONS)}, got {act!r}")
    out["activation_fn"] = getattr(torch.nn, act)
    return out


def save_policy(folder: str | Path, policy: Any, policy_kwargs: Mapping[str, Any], extra: Mapping[str, Any]) -> Path:
    """Write an SB3 ``ActorCriticPolicy`` as ``folder/policy.pt`` (its state dict) and ``folder/policy.json``
    (:data:`POLICY_FORMAT`, spaces, the JSON form of ``policy_kwargs``, and ``extra``); returns the folder."""
    import torch

    folder = Path(folder)
    buf = io.BytesIO()
    torch.save({k: v.detach().cpu() for k, v in policy.state_dict().items()}, buf)
    write_bytes(folder / "policy.pt", buf.getvalue())
    write_json(folder / "policy.json", {**dict(extra), "format": POLICY_FORMAT, "policy_kwargs": dict(policy_kwargs),
                                         "observation_space": space_to_json(policy.observation_space),
                                         "action_space": space_to_json(policy.action_space)})
    return folder


def _load_policy_files(folder: Path) -> Any:
    """The ``ActorCriticPolicy`` saved by :func:`save_policy` in ``folder`` (nothing is unpickled)."""
    import torch
    from stable_baselines3.common.policies import ActorCriticPolicy

    meta = read_json(folder / "policy.json", "policy")
    if not isinstance(meta, dict) or meta.get("format") != POLICY_FORMAT:
        raise ValueError(f"policy: {folder / 'policy.json'} is not a saved policy (format {POLICY_FORMAT!r} expected)")
    try:
        policy = ActorCriticPolicy(space_from_json(meta["observation_space"]), space_from_json(meta["action_space"]),
                                   lambda _: 0.0, **policy_kwargs_from_json(meta["policy_kwargs"]))
        state = torch.load(folder / "policy.pt", map_location="cpu", weights_only=True)
        policy.load_state_dict(state, strict=True)
    except FileNotFoundError:
        raise
    except Exception as e:  # a wrong shape, a missing key, a pickle that is more than tensors
        raise ValueError(f"policy: cannot load the policy in {folder} ({type(e).__name__}: {e})") from e
    policy.set_training_mode(False)
    return policy


class SB3Policy:
    """A stable-baselines3 policy (or model) acting for every agent with shared parameters (deterministic)."""

    def __init__(self, model: Any, deterministic: bool = True, path: str | Path | None = None,
                 guidance: dict[str, Any] | None = None, residual: bool = False):
        self.model = model
        self.deterministic = deterministic
        self.path = None if path is None else Path(path)
        self.guidance_spec = guidance
        """``{"scale": ...}`` when the policy was trained with guided observations (train.ppo --guidance)."""
        self._guidance: Any = None
        self.residual = bool(residual)
        """The policy's actions are added to the scripted planner's (train.ppo --residual)."""
        self._planner: Any = None

    @classmethod
    def load(cls, path: str | Path, env: Any, algo: str = "PPO", deterministic: bool = True,
             trust: bool = False) -> SB3Policy:
        """Load ``path`` for ``env``: a folder holding ``policy.json`` + ``policy.pt`` (a ``train.ppo`` run
        or checkpoint) or one of those two files; or, only with ``trust=True``, a ``.zip`` saved by SB3 (or
        a folder holding ``model.zip``), since SB3's loader unpickles it.

        Raises ``FileNotFoundError`` if there is no such file, ``ValueError`` if it is not a readable
        policy, its spaces do not match the env's, or it is a zip without ``trust`` -- before anything runs.
        """
        p = Path(path)
        if p.is_file() and p.name in ("policy.json", "policy.pt"):
            p = p.parent
        if p.is_dir() and (p / "policy.json").is_file():
            policy = _load_policy_files(p)
            meta = read_json(p / "policy.json", "policy")
            guidance = meta.get("guidance")
            obs_space = policy.observation_space
            if guidance is not None:  # the env's observation is the policy's without the guidance features
                from agents.navigation import guidance_scale, unguided_space

                guidance_scale(guidance, str(p / "policy.json"))
                obs_space = unguided_space(obs_space)
            check_spaces(obs_space, policy.action_space, env, what=f"policy {p}")
            residual = meta.get("residual")
            if residual is not None and residual != {"planner": "Navigator"}:
                raise ValueError(f"policy: {p / 'policy.json'} has an unknown 'residual' entry {residual!r} "
                                 "(expected {'planner': 'Navigator'})")
            return cls(policy, deterministic, p, guidance, residual is not None)
        if p.is_dir():
            p = p / "model.zip"
        if not p.exists() and p.suffix != ".zip" and p.with_suffix(".zip").exists():
            p = p.with_suffix(".zip")
        if not p.is_file():
            raise FileNotFoundError(f"policy: no saved policy at {path!s} (expected a folder with policy.json and "
                                    "policy.pt, as train.ppo writes, or a .zip saved by stable-baselines3)")
        if not zipfile.is_zipfile(p):
            raise ValueError(f"policy: {p} is not a stable-baselines3 model (not a zip archive; corrupt or truncated?)")
        if not trust:
            raise ValueError(f"policy: {p} not loaded: {_TRUST_HINT}")
        import stable_baselines3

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
        if self.guidance_spec is not None:
            obs = np.concatenate([obs, self._guidance_features(env, agents)], axis=1)
        actions, _ = self.model.predict(obs, deterministic=self.deterministic)
        actions = np.asarray(actions, dtype=np.float64)
        if self.residual:
            actions = np.clip(np.clip(actions, -1.0, 1.0) + self._planner_actions(env, agents), -1.0, 1.0)
        actions = actions.astype(np.float32)
        return {a: actions[i] for i, a in enumerate(agents)}

    def _planner_actions(self, env: Any, agents: list[str]) -> NDArray[np.float64]:
        """The scripted planner's actions (agents.navigation.PlannerActions) for ``agents`` now."""
        from agents.navigation import PlannerActions

        world = env.unwrapped.world
        if self._planner is None:
            self._planner = PlannerActions(1)
        self._planner.reset_world(0, world)  # (the Navigator keeps its fields while the episode's are the same)
        base = self._planner.actions(0, world.poses, env)
        index = {a: i for i, a in enumerate(world.agents)}
        return base[[index[a] for a in agents]]

    def _guidance_features(self, env: Any, agents: list[str]) -> NDArray[np.float32]:
        """The guidance features (agents.navigation.Guidance) of ``agents`` now, the fields rebuilt per episode."""
        from agents.navigation import EnvGuidance

        if self._guidance is None:
            self._guidance = EnvGuidance(float(self.guidance_spec["scale"]))
        return self._guidance(env, agents)

    def __repr__(self) -> str:
        return f"SB3Policy({self.path})"
