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
  state, and unpickled copies are independent of the original.

Each final step also carries ``infos[slot]["episode"] = {"r", "l", "t"}`` (what SB3's ``Monitor`` would
add: the agent's undiscounted return and the episode length) and ``infos[slot]["is_success"]``:
every agent at its goal before truncation with zero collision events (see ``train.evaluate``).

Two optional training-side reward terms (the env's own reward is unchanged):

* ``correction_penalty`` subtracts ``w * infos[agent]["shield"]["correction"]`` (the shield's
  correction in physical input units) -- a penalty on the shield's work;
* ``off_goal_penalty`` subtracts ``c`` on every step an agent is not at its goal. The env's progress
  reward is potential-based (leaving the goal and coming back nets zero) and its goal bonus is paid
  once, so without this an agent that has arrived has no reason to stay while the others arrive;
  with it, waiting at the goal costs nothing and the episode's end (everyone at the goal) costs nothing
  either, so there is no incentive to keep the episode going.

:class:`AgentEnv` is one agent of a parallel env as a plain ``gymnasium.Env`` (the others follow a
:class:`agents.policy.Policy`, holding still by default). It shares this module's conventions and is
what SB3's ``check_env`` can check.
"""

from __future__ import annotations

import time
from collections.abc import Callable, Sequence
from typing import Any

import gymnasium
import numpy as np
from stable_baselines3.common.vec_env.base_vec_env import VecEnv, VecEnvIndices, VecEnvStepReturn

__all__ = ["AgentEnv", "SharedPolicyVecEnv", "episode_success"]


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

    # --- the VecEnv contract -------------------------------------------------------------------------
    def reset(self) -> np.ndarray:
        obs = np.empty((self.num_envs, *self._obs_shape), dtype=self._obs_dtype)
        n = self.n_agents
        for c, env in enumerate(self.envs):
            o, infos = env.reset(seed=self._seeds[c * n], options=self._options[c * n] or None)
            for i, a in enumerate(self.agents):
                obs[c * n + i] = o[a]
                self.reset_infos[c * n + i] = dict(infos.get(a, {}))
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
            self._lengths[c] += 1
            finished = [bool(term[a] or trunc[a]) for a in agents]
            for i, a in enumerate(agents):
                k = base + i
                info = dict(infos[a])
                rew = float(r[a])
                if w:
                    rew -= w * float(info.get("shield", {}).get("correction", 0.0))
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
                ro, rinfos = env.reset()  # auto-reset: the env's own generator (seeds apply to reset() only)
                for i, a in enumerate(agents):
                    k = base + i
                    info = out_infos[k]
                    info["terminal_observation"] = obs[k].copy()
                    info["TimeLimit.truncated"] = bool(trunc[a]) and not bool(term[a])
                    info["episode"] = {"r": float(self._returns[k]), "l": length, "t": round(time.time() - self._t0, 6)}
                    info["is_success"] = success
                    dones[k] = True
                    obs[k] = ro[a]
                    self.reset_infos[k] = dict(rinfos.get(a, {}))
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


class AgentEnv(gymnasium.Env):  # type: ignore[type-arg]
    """Agent ``agent`` of the parallel env ``env`` as a ``gymnasium.Env``; the others act by ``others``
    (a :class:`agents.policy.Policy`; ``None`` holds them still with zero actions). Episodes end for
    everyone together, so ``terminated`` / ``truncated`` are the env's; ``info`` is the agent's info
    plus ``is_success`` on the final step."""

    metadata: dict[str, Any] = {"render_modes": ["rgb_array"]}  # noqa: RUF012 (gymnasium declares it per instance)

    def __init__(self, env: Any, agent: str | None = None, others: Any = None, correction_penalty: float = 0.0,
                 off_goal_penalty: float = 0.0):
        self.env = env
        self.agent = agent if agent is not None else env.possible_agents[0]
        if self.agent not in env.possible_agents:
            raise ValueError(f"agent: unknown agent {self.agent!r}; agents are {', '.join(env.possible_agents)}")
        self.observation_space = env.observation_space(self.agent)
        self.action_space = env.action_space(self.agent)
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
        rew = float(r[self.agent]) - self.correction_penalty * float(info.get("shield", {}).get("correction", 0.0))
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
