"""A PettingZoo parallel env as a stable-baselines3 ``VecEnv``: one sub-environment per agent.

:class:`SharedPolicyVecEnv` turns ``k`` copies of an ``n``-agent parallel env into one SB3 ``VecEnv`` of
``k * n`` sub-environments (slot ``c * n + i`` is agent ``i`` of copy ``c``), so a single SB3 policy acts
for every agent (parameter sharing). It replaces SuperSuit's ``pettingzoo_env_to_vec_env_v1`` +
``concat_vec_envs_v1``, and handles the pitfalls of that path explicitly:

* **synchronous episodes**: every agent of a copy finishes on the same step (the env guarantees it;
  the adapter checks and raises otherwise), so the copy is reset once for all its slots;
* **terminal observations**: on the final step ``infos[slot]["terminal_observation"]`` holds the
  agent's last observation and the returned observation is the first one of the next episode (SB3's
  auto-reset convention);
* **truncation**: ``dones = terminated | truncated`` and ``infos[slot]["TimeLimit.truncated"]`` is
  ``truncated and not terminated``, so PPO bootstraps the value at a time limit;
* **fresh arrays**: every step returns new observation / reward / done arrays (SB3 keeps a reference
  to the last observation while the next step runs);
* **copies**: built from factories; the adapter pickles (cloudpickle / pickle) with the envs' full
  state, and unpickled copies are independent of the original;
* **checkpoints without pickles**: :meth:`SharedPolicyVecEnv.state_dict` is JSON plus arrays -- per
  copy, how its current episode began (the reset seed, or the generator state before an unseeded
  reset) and the actions since -- and :meth:`SharedPolicyVecEnv.load_state_dict` replays them on fresh
  copies (the envs are deterministic, so the replayed state is the saved one bit for bit).

Each final step also carries ``infos[slot]["episode"] = {"r", "l", "t"}`` (what SB3's ``Monitor`` would
add: the agent's undiscounted return and the episode length) and ``infos[slot]["is_success"]``:
every agent at its goal before truncation with zero collision events (see ``train.evaluate``).

Two optional training-side reward terms (the env's own reward is unchanged):

* ``correction_penalty`` subtracts ``w`` times the shield's correction (``infos[agent]["shield_correction"]``,
  or ``infos[agent]["shield"]["correction"]``; physical input units) -- a penalty on the shield's work;
* ``off_goal_penalty`` subtracts ``c`` on every step an agent is not at its goal. The env's progress
  reward is potential-based (leaving the goal and coming back nets zero) and its goal bonus is paid
  once, so without this an agent that has arrived has no reason to stay while the others arrive;
  with it, waiting at the goal costs nothing and the episode's end (everyone at the goal) costs nothing
  either, so there is no incentive to keep the episode going.

:class:`AgentEnv` is one agent of a parallel env as a plain ``gymnasium.Env`` (the others follow a
:class:`agents.policy.Policy`, holding still by default). It shares this module's conventions, renders
as the parallel env does (its ``render_mode``), and is what SB3's and Gymnasium's ``check_env`` check.
Importing this module registers it with Gymnasium as ``convex_nav/SingleAgent-v0`` (default: the
one-robot doorway, ``narrow_gap`` with ``n_agents=1``)::

    gymnasium.make("convex_nav/SingleAgent-v0", scenario="circle_swap", n_agents=3, shield="ncbf",
                   render_mode="rgb_array")
"""

from __future__ import annotations

import copy
import time
from collections.abc import Callable, Mapping, Sequence
from typing import Any

import gymnasium
import numpy as np
from stable_baselines3.common.vec_env.base_vec_env import VecEnv, VecEnvIndices, VecEnvStepReturn

from convex_nav.env import recorded_reset
from train.config import EnvSpec, shield_info

__all__ = ["SINGLE_AGENT_ID", "AgentEnv", "SharedPolicyVecEnv", "episode_success", "single_agent_env"]

SINGLE_AGENT_ID = "convex_nav/SingleAgent-v0"
"""Gymnasium id of :func:`single_agent_env` (registered on import of this module)."""


def episode_success(infos: dict[str, dict[str, Any]], terminated: dict[str, bool], truncated: dict[str, bool]) -> bool:
    """Success on a final step: every agent at its goal, not truncated, and no collision event at all."""
    return (all(bool(infos[a].get("at_goal", False)) for a in infos) and not any(truncated.values())
            and sum(int(infos[a].get("collisions", 0)) for a in infos) == 0)


def _shared_spaces(env: Any) -> tuple[gymnasium.spaces.Box, gymnasium.spaces.Box]:
    agents = list(env.possible_agents)
    obs, act = env.observation_space(agents[0]), env.action_space(agents[0])
    for a in agents[1:]:
        if env.observation_space(a) != obs or env.action_space(a) != act:
            raise ValueError(f"parameter sharing needs identical spaces for every agent; {a!r} differs from {agents[0]!r}")
    return obs, act


class SharedPolicyVecEnv(VecEnv):
    """``k`` parallel-env copies x ``n`` agents as one SB3 VecEnv of ``k * n`` slots (module docstring)."""

    def __init__(self, env_fns: Sequence[Callable[[], Any]], correction_penalty: float = 0.0,
                 off_goal_penalty: float = 0.0):
        if not env_fns:
            raise ValueError("env_fns: at least one environment factory is needed")
        for name, v in (("correction_penalty", correction_penalty), ("off_goal_penalty", off_goal_penalty)):
            if not np.isfinite(v) or v < 0:
                raise ValueError(f"{name}: must be a finite number >= 0, got {v!r}")
        self.off_goal_penalty = float(off_goal_penalty)
        self.envs = [fn() for fn in env_fns]
        self.agents = list(self.envs[0].possible_agents)
        for c, env in enumerate(self.envs[1:], 1):
            if list(env.possible_agents) != self.agents:
                raise ValueError(f"env_fns[{c}]: agents {env.possible_agents} differ from copy 0's {self.agents}")
        obs_space, act_space = _shared_spaces(self.envs[0])
        for c, env in enumerate(self.envs[1:], 1):
            if _shared_spaces(env) != (obs_space, act_space):
                raise ValueError(f"env_fns[{c}]: spaces differ from copy 0's")
        self.n_agents = len(self.agents)
        self.n_copies = len(self.envs)
        self.correction_penalty = float(correction_penalty)
        self._obs_shape: tuple[int, ...] = tuple(obs_space.shape)
        self._obs_dtype = obs_space.dtype
        super().__init__(self.n_copies * self.n_agents, obs_space, act_space)
        self._actions: np.ndarray | None = None
        self._returns = np.zeros(self.num_envs)
        self._lengths = np.zeros(self.n_copies, dtype=np.int64)
        self._t0 = time.time()
        self._episode_start: list[dict[str, Any] | None] = [None] * self.n_copies
        self._episode_actions: list[list[np.ndarray]] = [[] for _ in range(self.n_copies)]

    def _reset_copy(self, c: int, seed: int | None, options: dict[str, Any] | None,
                    start: Mapping[str, Any] | None = None) -> dict[str, np.ndarray]:
        """Reset copy ``c`` and record how (``start``: replay a recorded start instead)."""
        o, infos, self._episode_start[c] = recorded_reset(self.envs[c], seed, options, start)
        self._episode_actions[c] = []
        n = self.n_agents
        for i, a in enumerate(self.agents):
            self.reset_infos[c * n + i] = dict(infos.get(a, {}))
        return o

    # --- the VecEnv contract -------------------------------------------------------------------------
    def reset(self) -> np.ndarray:
        obs = np.empty((self.num_envs, *self._obs_shape), dtype=self._obs_dtype)
        n = self.n_agents
        for c in range(self.n_copies):
            o = self._reset_copy(c, self._seeds[c * n], self._options[c * n] or None)
            for i, a in enumerate(self.agents):
                obs[c * n + i] = o[a]
        self._reset_seeds()
        self._reset_options()
        self._returns[:] = 0.0
        self._lengths[:] = 0
        return obs

    def step_async(self, actions: np.ndarray) -> None:
        self._actions = np.asarray(actions)

    def step_wait(self) -> VecEnvStepReturn:
        if self._actions is None:
            raise RuntimeError("step_wait: call step_async first")
        A = self._actions.reshape(self.num_envs, -1)
        self._actions = None
        n, agents = self.n_agents, self.agents
        obs = np.empty((self.num_envs, *self._obs_shape), dtype=self._obs_dtype)
        rewards = np.empty(self.num_envs, dtype=np.float32)
        dones = np.zeros(self.num_envs, dtype=bool)
        out_infos: list[dict[str, Any]] = [{} for _ in range(self.num_envs)]
        w, c_off = self.correction_penalty, self.off_goal_penalty
        for c, env in enumerate(self.envs):
            base = c * n
            o, r, term, trunc, infos = env.step({a: A[base + i] for i, a in enumerate(agents)})
            self._episode_actions[c].append(A[base : base + n].copy())
            self._lengths[c] += 1
            finished = [bool(term[a] or trunc[a]) for a in agents]
            for i, a in enumerate(agents):
                k = base + i
                info = dict(infos[a])
                rew = float(r[a])
                if w:
                    rew -= w * float(shield_info(info, "correction", 0.0))
                if c_off and not info.get("at_goal", False):
                    rew -= c_off
                rewards[k] = rew
                self._returns[k] += rew
                obs[k] = o[a]
                out_infos[k] = info
            if any(finished):
                if not all(finished):
                    raise RuntimeError(f"copy {c}: agents finished on different steps ({dict(zip(agents, finished))}); "
                                       "the adapter needs episodes that end for all agents together")
                success = episode_success(infos, term, trunc)
                length = int(self._lengths[c])
                ro = self._reset_copy(c, None, None)  # auto-reset: the env's own generator (seeds apply to reset())
                for i, a in enumerate(agents):
                    k = base + i
                    info = out_infos[k]
                    info["terminal_observation"] = obs[k].copy()
                    info["TimeLimit.truncated"] = bool(trunc[a]) and not bool(term[a])
                    info["episode"] = {"r": float(self._returns[k]), "l": length, "t": round(time.time() - self._t0, 6)}
                    info["is_success"] = success
                    dones[k] = True
                    obs[k] = ro[a]
                    self._returns[k] = 0.0
                self._lengths[c] = 0
        return obs, rewards, dones, out_infos

    def close(self) -> None:
        for env in self.envs:
            env.close()

    def get_images(self) -> Sequence[np.ndarray | None]:
        frames = [env.render() for env in self.envs]
        return [frames[k // self.n_agents] for k in range(self.num_envs)]

    def _copies(self, indices: VecEnvIndices) -> list[Any]:
        return [self.envs[k // self.n_agents] for k in self._get_indices(indices)]

    def get_attr(self, attr_name: str, indices: VecEnvIndices = None) -> list[Any]:
        return [getattr(env, attr_name) for env in self._copies(indices)]

    def set_attr(self, attr_name: str, value: Any, indices: VecEnvIndices = None) -> None:
        for env in {id(e): e for e in self._copies(indices)}.values():
            setattr(env, attr_name, value)

    def env_method(self, method_name: str, *method_args: Any, indices: VecEnvIndices = None, **method_kwargs: Any) -> list[Any]:
        return [getattr(env, method_name)(*method_args, **method_kwargs) for env in self._copies(indices)]

    def env_is_wrapped(self, wrapper_class: type[gymnasium.Wrapper], indices: VecEnvIndices = None) -> list[bool]:
        return [False for _ in self._get_indices(indices)]  # parallel envs are not gymnasium-wrapped

    # --- pickling: the envs carry their full state (rngs, episode), the rest is plain data -----------
    def __getstate__(self) -> dict[str, Any]:
        return self.__dict__.copy()

    def __setstate__(self, state: dict[str, Any]) -> None:
        self.__dict__.update(state)

    # --- checkpoints: JSON and arrays, replayed (no pickles) -----------------------------------------
    def state_dict(self) -> tuple[dict[str, Any], dict[str, np.ndarray]]:
        """This VecEnv's state as (a JSON-able dict, arrays): per copy how its episode began and the
        actions since, the running returns and lengths, the pending seeds and options."""
        if any(s is None for s in self._episode_start):
            raise RuntimeError("state_dict: reset() the VecEnv first")
        meta = {"agents": self.agents, "n_copies": self.n_copies, "episode_start": copy.deepcopy(self._episode_start),
                "seeds": list(self._seeds), "options": copy.deepcopy(list(self._options)),
                "elapsed_s": time.time() - self._t0}
        dim = int(np.prod(self.action_space.shape))
        arrays = {"returns": self._returns.copy(), "lengths": self._lengths.copy()}
        for c, acts in enumerate(self._episode_actions):
            arrays[f"actions_{c}"] = (np.stack(acts) if acts
                                      else np.zeros((0, self.n_agents, dim), dtype=self.action_space.dtype))
        return meta, arrays

    def load_state_dict(self, meta: Mapping[str, Any], arrays: Mapping[str, np.ndarray]) -> np.ndarray:
        """Rebuild the state of :meth:`state_dict` on this VecEnv's (fresh) copies by replaying every
        copy's episode; returns the current observations (what SB3 holds as its last observation)."""
        if list(meta["agents"]) != self.agents or int(meta["n_copies"]) != self.n_copies:
            raise ValueError(f"state: saved for {meta['n_copies']} copies of {meta['agents']}, "
                             f"this VecEnv has {self.n_copies} of {self.agents}")
        n = self.n_agents
        obs = np.empty((self.num_envs, *self._obs_shape), dtype=self._obs_dtype)
        for c, env in enumerate(self.envs):
            o = self._reset_copy(c, None, None, start=meta["episode_start"][c])
            acts = np.asarray(arrays[f"actions_{c}"])
            for A in acts:
                o, *_ = env.step({a: A[i] for i, a in enumerate(self.agents)})
                self._episode_actions[c].append(A.copy())
            if not env.agents and len(acts):
                raise ValueError(f"state: copy {c}'s replayed episode ended; the saved actions do not match its start")
            for i, a in enumerate(self.agents):
                obs[c * n + i] = o[a]
        self._returns[:] = np.asarray(arrays["returns"], dtype=float)
        self._lengths[:] = np.asarray(arrays["lengths"], dtype=np.int64)
        if any(int(self._lengths[c]) != len(self._episode_actions[c]) for c in range(self.n_copies)):
            raise ValueError("state: episode lengths do not match the saved actions")
        self._seeds = list(meta["seeds"])
        self._options = copy.deepcopy(list(meta["options"]))
        self._t0 = time.time() - float(meta["elapsed_s"])
        return obs


class AgentEnv(gymnasium.Env):  # type: ignore[type-arg]
    """Agent ``agent`` of the parallel env ``env`` as a ``gymnasium.Env``; the others act by ``others``
    (a :class:`agents.policy.Policy`; ``None`` holds them still with zero actions). Episodes end for
    everyone together, so ``terminated`` / ``truncated`` are the env's; ``info`` is the agent's info
    plus ``is_success`` on the final step. ``render_mode`` and the render modes are the parallel env's."""

    metadata: dict[str, Any] = {"render_modes": ["human", "rgb_array"]}  # noqa: RUF012 (set per instance below)

    def __init__(self, env: Any, agent: str | None = None, others: Any = None, correction_penalty: float = 0.0,
                 off_goal_penalty: float = 0.0):
        self.env = env
        self.agent = agent if agent is not None else env.possible_agents[0]
        if self.agent not in env.possible_agents:
            raise ValueError(f"agent: unknown agent {self.agent!r}; agents are {', '.join(env.possible_agents)}")
        self.observation_space = env.observation_space(self.agent)
        self.action_space = env.action_space(self.agent)
        self.metadata = {**type(self).metadata, **{k: v for k, v in env.metadata.items() if k.startswith("render")}}
        self.render_mode = env.render_mode
        self._act_shape: tuple[int, ...] = tuple(self.action_space.shape or ())
        self.others = others
        self.correction_penalty = float(correction_penalty)
        self.off_goal_penalty = float(off_goal_penalty)
        self._obs: dict[str, np.ndarray] = {}

    def reset(self, *, seed: int | None = None, options: dict[str, Any] | None = None) -> tuple[np.ndarray, dict[str, Any]]:
        super().reset(seed=seed)
        self._obs, infos = self.env.reset(seed=seed, options=options)
        if self.others is not None:
            self.others.reset(seed)
        return self._obs[self.agent], dict(infos.get(self.agent, {}))

    def step(self, action: np.ndarray) -> tuple[np.ndarray, float, bool, bool, dict[str, Any]]:
        agents = list(self.env.agents)
        if self.others is None:
            acts = {a: np.zeros(self._act_shape, dtype=np.float32) for a in agents}
        else:
            acts = dict(self.others.act(self._obs, self.env))
        acts[self.agent] = np.asarray(action)
        self._obs, r, term, trunc, infos = self.env.step(acts)
        info = dict(infos[self.agent])
        rew = float(r[self.agent]) - self.correction_penalty * float(shield_info(info, "correction", 0.0))
        if self.off_goal_penalty and not info.get("at_goal", False):
            rew -= self.off_goal_penalty
        te, tr = bool(term[self.agent]), bool(trunc[self.agent])
        if te or tr:
            info["is_success"] = episode_success(infos, term, trunc)
        return self._obs[self.agent], rew, te, tr, info

    def render(self) -> Any:
        return self.env.render()

    def close(self) -> None:
        self.env.close()


def single_agent_env(scenario: str = "narrow_gap", shield: str = "none", agent: str | None = None,
                     render_mode: str | None = None, shield_options: Mapping[str, Any] | None = None,
                     **options: Any) -> AgentEnv:
    """:class:`AgentEnv` of ``agent`` (default the first) in ``scenario`` with ``options`` under ``shield``
    (the entry point of :data:`SINGLE_AGENT_ID`)."""
    spec = EnvSpec(scenario, dict(options), shield, dict(shield_options or {}))
    return AgentEnv(spec.make(render_mode=render_mode), agent)


if SINGLE_AGENT_ID not in gymnasium.registry:
    gymnasium.register(SINGLE_AGENT_ID, entry_point=f"{__name__}:single_agent_env",
                       kwargs={"scenario": "narrow_gap", "n_agents": 1})
