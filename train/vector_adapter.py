"""The batched-worlds environment (:mod:`convex_nav.vector_env`) as a stable-baselines3 ``VecEnv``: one slot
per agent, the training default of ``train.ppo``.

:class:`BatchedSharedPolicyVecEnv` turns a :class:`convex_nav.vector_env.ConvexNavVectorEnv` of ``B`` worlds
of ``n`` agents into one SB3 ``VecEnv`` of ``B * n`` slots (slot ``w * n + i`` is agent ``i`` of world ``w``),
so a single SB3 policy acts for every agent (parameter sharing). It keeps the contract of the per-copy
adapter :class:`train.vec_env.SharedPolicyVecEnv` -- with the same seed the slots see bit for bit the same
observations, rewards, dones, terminal observations and flags -- but steps all worlds in one call:

* **seeding**: ``seed(s)`` then ``reset()`` resets world ``w`` with seed ``s + w * n`` (the seed SB3 gives its
  slot ``w * n``, as the per-copy adapter does); later episodes continue each world's own generator;
* **terminal observations**: on a world's final step ``infos[slot]["terminal_observation"]`` holds the
  agent's last observation and the returned observation is the first of the next episode (the vector
  env resets the world in the same step);
* **truncation**: ``dones = terminated | truncated``; ``infos[slot]["TimeLimit.truncated"]`` is
  ``truncated and not terminated``, so PPO bootstraps the value at a time limit;
* **episode statistics**: each final step carries ``infos[slot]["episode"] = {"r", "l", "t"}`` (what SB3's
  ``Monitor`` adds) and ``infos[slot]["is_success"]`` (every agent at its goal before truncation with no
  collision event, :func:`train.vec_env.episode_success`);
* **fresh arrays** every step; the adapter pickles with the worlds' full state (generators included).

Per-slot infos are flat numbers: ``cost``, ``collisions``, ``at_goal`` and, with a shield,
``shield_correction``, ``shield_intervened``, ``shield_h_min``, ``shield_fallback`` (the arrays of the vector
env; the ParallelEnv wrappers' nested ``infos[agent]["shield"]`` dict is not built here). ``reset_infos``
hold the same keys after ``reset()`` and are empty for a world reset automatically.

``guidance=True`` appends to every observation the features of :class:`agents.navigation.Guidance` (the
direction to the planner's heading point in the body frame and the remaining path length, scaled by twice the
scenario's extent), rebuilt at every world's reset.

``residual=True`` makes the policy a residual on the scripted planner: the actions given to :meth:`step_async`
are added to the :class:`agents.navigation.Navigator`'s actions for the current poses
(:class:`agents.navigation.PlannerActions`), clipped to ``[-1, 1]``, and the sum is what the worlds (and
their shield) get; a policy whose output is zero acts as the planner.

``correction_penalty`` and ``off_goal_penalty`` are the training-side reward terms of
:mod:`train.vec_env` (the env's own reward is unchanged). ``cost_weight`` (lambda, settable between steps:
PPO-Lagrangian's multiplier, see :mod:`train.ppo`) shapes the reward as ``(r - lambda c) / (1 + lambda)`` with
``c = infos["cost"]`` (1 on every step an agent is in contact); every finished episode's cost per agent is
appended to :attr:`BatchedSharedPolicyVecEnv.episode_costs`.
"""

from __future__ import annotations

import copy
import time
from collections.abc import Sequence
from typing import Any

import gymnasium
import numpy as np
from stable_baselines3.common.vec_env.base_vec_env import VecEnv, VecEnvIndices, VecEnvStepReturn

__all__ = ["BatchedSharedPolicyVecEnv"]

_SLOT_KEYS = ("cost", "collisions", "at_goal", "shield_correction", "shield_intervened", "shield_h_min")
_WORLD_KEYS = ("shield_fallback",)


class BatchedSharedPolicyVecEnv(VecEnv):
    """``B`` worlds x ``n`` agents of a vector env as one SB3 VecEnv of ``B * n`` slots (module docstring)."""

    def __init__(self, env: Any, correction_penalty: float = 0.0, off_goal_penalty: float = 0.0,
                 guidance: bool = False, residual: bool = False):
        from convex_nav.vector_env import ConvexNavVectorEnv

        if not isinstance(env, ConvexNavVectorEnv):
            raise ValueError(  # noqa: TRY004 (bad input is a ValueError, as everywhere here)
                f"env: expected a convex_nav.vector_env.ConvexNavVectorEnv, got {type(env).__name__}")
        for name, v in (("correction_penalty", correction_penalty), ("off_goal_penalty", off_goal_penalty)):
            if not np.isfinite(v) or v < 0:
                raise ValueError(f"{name}: must be a finite number >= 0, got {v!r}")
        if correction_penalty and env.shield is None:
            raise ValueError("correction_penalty: the env has no shield (shield=None), so there is no correction")
        self.venv = env
        self.n_agents = env.num_agents
        self.n_worlds = env.num_envs
        self.agents = list(env.possible_agents)
        self.correction_penalty = float(correction_penalty)
        self.off_goal_penalty = float(off_goal_penalty)
        obs_space, act_space = env.single_observation_space, env.single_action_space
        self.guidance = None
        if guidance:  # the planner's heading point and path length appended (agents.navigation.Guidance)
            from agents.navigation import Guidance, guided_space

            self.guidance = Guidance(self.n_worlds, scale=2.0 * float(env.scenario.extent))
            obs_space = guided_space(obs_space)
        self.planner = None
        if residual:  # the policy's actions are added to the planner's (agents.navigation.PlannerActions)
            from agents.navigation import PlannerActions

            self.planner = PlannerActions(self.n_worlds)
        self._obs_dim = int(obs_space.shape[0])
        super().__init__(self.n_worlds * self.n_agents, obs_space, act_space)
        self._actions: np.ndarray | None = None
        self._returns = np.zeros((self.n_worlds, self.n_agents))
        self._costs = np.zeros((self.n_worlds, self.n_agents))
        self._lengths = np.zeros(self.n_worlds, dtype=np.int64)
        self.cost_weight = 0.0
        """PPO-Lagrangian's multiplier lambda (0: the reward as it is)."""
        self.episode_costs: list[float] = []
        """Each finished episode's cost (steps in contact) per agent, in the order they ended (the trainer
        reads and clears it)."""
        self._t0 = time.time()

    def _slot_infos(self, infos: dict[str, Any]) -> list[dict[str, Any]]:
        """One dict of numbers per slot from the vector env's info arrays."""
        n = self.n_agents
        keys = [k for k in _SLOT_KEYS if k in infos] + [k for k in _WORLD_KEYS if k in infos]
        cols = [infos[k].reshape(-1).tolist() for k in keys if k in _SLOT_KEYS]
        cols += [np.repeat(infos[k], n).tolist() for k in keys if k in _WORLD_KEYS]
        return [dict(zip(keys, vals)) for vals in zip(*cols)]

    def _new_episodes(self, obs: np.ndarray) -> np.ndarray:
        """After every world was reset (or replayed): the planner's and the guidance's per-world state anew,
        and the observations with the guidance features appended when there is guidance."""
        if self.planner is not None:
            for w in range(self.n_worlds):
                self.planner.reset_world(w, self.venv.worlds[w].world)
        if self.guidance is not None:
            for w in range(self.n_worlds):
                self.guidance.reset_world(w, self.venv.worlds[w].world)
            obs = self.guidance.append(obs, self.venv.poses)
        return obs

    # --- the VecEnv contract -------------------------------------------------------------------------
    def reset(self) -> np.ndarray:
        n = self.n_agents
        seeds = [self._seeds[w * n] for w in range(self.n_worlds)]
        obs, infos = self.venv.reset(seed=seeds, options=self._options[0] or None)
        obs = self._new_episodes(obs)
        self.reset_infos = self._slot_infos(infos)
        self._reset_seeds()
        self._reset_options()
        self._returns[:] = 0.0
        self._costs[:] = 0.0
        self._lengths[:] = 0
        return obs.reshape(self.num_envs, self._obs_dim)

    def step_async(self, actions: np.ndarray) -> None:
        self._actions = np.asarray(actions)

    def step_wait(self) -> VecEnvStepReturn:
        if self._actions is None:
            raise RuntimeError("step_wait: call step_async first")
        B, n = self.n_worlds, self.n_agents
        A = self._actions.reshape(B, n, -1)
        self._actions = None
        if self.planner is not None:  # residual: the planner's actions plus the policy's, clipped to the box
            poses = self.venv.poses
            base = np.stack([self.planner.actions(w, poses[w], self.venv.worlds[w]) for w in range(B)])
            A = np.clip(base + A, -1.0, 1.0)
        obs, reward, terminated, truncated, infos = self.venv.step(A)
        if self.planner is not None:
            for w in np.flatnonzero(terminated | truncated).tolist():
                self.planner.reset_world(w, self.venv.worlds[w].world)
        if self.guidance is not None:
            done_w = terminated | truncated
            if done_w.any():  # the last observation with the ended episode's fields, then the new fields
                infos["final_obs"] = self.guidance.append(infos["final_obs"], infos["final_poses"], np.flatnonzero(done_w))
                for w in np.flatnonzero(done_w).tolist():
                    self.guidance.reset_world(w, self.venv.worlds[w].world)
            obs = self.guidance.append(obs, self.venv.poses)
        rew = reward
        if self.correction_penalty:
            rew = rew - self.correction_penalty * infos["shield_correction"]
        if self.off_goal_penalty:
            rew = rew - self.off_goal_penalty * ~infos["at_goal"]
        cost = infos["cost"]
        self._costs += cost
        if self.cost_weight:
            lam = self.cost_weight
            rew = (rew - lam * cost) / (1.0 + lam)
        self._returns += rew
        self._lengths += 1
        out_infos = self._slot_infos(infos)
        done = terminated | truncated
        if done.any():
            final = infos["final_obs"]
            success = (infos["at_goal"].all(axis=1) & ~truncated & (infos["collisions"].sum(axis=1) == 0)).tolist()
            t = round(time.time() - self._t0, 6)
            for w in np.flatnonzero(done).tolist():
                limit = bool(truncated[w]) and not bool(terminated[w])
                length = int(self._lengths[w])
                for i in range(n):
                    k = w * n + i
                    info = out_infos[k]
                    info["terminal_observation"] = final[w, i]
                    info["TimeLimit.truncated"] = limit
                    info["episode"] = {"r": float(self._returns[w, i]), "l": length, "t": t}
                    info["is_success"] = success[w]
                    self.reset_infos[k] = {}
                self._returns[w] = 0.0
                self._lengths[w] = 0
                self.episode_costs.extend(self._costs[w].tolist())
                self._costs[w] = 0.0
        dones = np.repeat(done, n)
        return obs.reshape(self.num_envs, self._obs_dim), rew.astype(np.float32).reshape(-1), dones, out_infos

    # --- checkpoints: JSON and arrays, replayed (no pickles) -----------------------------------------
    def state_dict(self) -> tuple[dict[str, Any], dict[str, np.ndarray]]:
        """This VecEnv's state as (a JSON-able dict, arrays): the vector env's (every world's episode start
        and the actions since, :meth:`convex_nav.vector_env.ConvexNavVectorEnv.state_dict`), the running
        returns, costs and lengths, the pending seeds and options, the cost weight and the unread episode costs."""
        venv_meta, venv_arrays = self.venv.state_dict()
        meta = {"agents": self.agents, "n_worlds": self.n_worlds, "venv": venv_meta, "seeds": list(self._seeds),
                "options": copy.deepcopy(list(self._options)), "elapsed_s": time.time() - self._t0,
                "cost_weight": self.cost_weight, "episode_costs": list(self.episode_costs)}
        arrays = {"returns": self._returns.copy(), "lengths": self._lengths.copy(), "costs": self._costs.copy(),
                  **{f"venv_{k}": v for k, v in venv_arrays.items()}}
        return meta, arrays

    def load_state_dict(self, meta: dict[str, Any], arrays: dict[str, np.ndarray]) -> np.ndarray:
        """Rebuild :meth:`state_dict`'s state by replaying every world; returns the current observations
        (what SB3 holds as its last observation)."""
        if list(meta["agents"]) != self.agents or int(meta["n_worlds"]) != self.n_worlds:
            raise ValueError(f"state: saved for {meta['n_worlds']} worlds of {meta['agents']}, "
                             f"this VecEnv has {self.n_worlds} of {self.agents}")
        venv_arrays = {k[len("venv_"):]: v for k, v in arrays.items() if k.startswith("venv_")}
        obs = self.venv.load_state_dict(meta["venv"], venv_arrays)
        obs = self._new_episodes(obs)
        self._returns[:] = np.asarray(arrays["returns"], dtype=float).reshape(self._returns.shape)
        if "costs" in arrays:
            self._costs[:] = np.asarray(arrays["costs"], dtype=float).reshape(self._costs.shape)
        self.cost_weight = float(meta.get("cost_weight", 0.0))
        self.episode_costs = [float(c) for c in meta.get("episode_costs", [])]
        self._lengths[:] = np.asarray(arrays["lengths"], dtype=np.int64)
        if any(int(self._lengths[w]) != int(self.venv.cycles[w]) for w in range(self.n_worlds)):
            raise ValueError("state: episode lengths do not match the saved actions")
        self._seeds = list(meta["seeds"])
        self._options = copy.deepcopy(list(meta["options"]))
        self._t0 = time.time() - float(meta["elapsed_s"])
        return obs.reshape(self.num_envs, self._obs_dim)

    def close(self) -> None:
        self.venv.close()

    def get_images(self) -> Sequence[np.ndarray | None]:
        frames = [self.venv.render(w) for w in range(self.n_worlds)]
        return [frames[k // self.n_agents] for k in range(self.num_envs)]

    def get_attr(self, attr_name: str, indices: VecEnvIndices = None) -> list[Any]:
        value = getattr(self.venv, attr_name)
        return [value for _ in self._get_indices(indices)]

    def set_attr(self, attr_name: str, value: Any, indices: VecEnvIndices = None) -> None:
        setattr(self.venv, attr_name, value)

    def env_method(self, method_name: str, *method_args: Any, indices: VecEnvIndices = None,
                   **method_kwargs: Any) -> list[Any]:
        """The vector env's method, called once; its result is given to every slot asked for."""
        result = getattr(self.venv, method_name)(*method_args, **method_kwargs)
        return [result for _ in self._get_indices(indices)]

    def env_is_wrapped(self, wrapper_class: type[gymnasium.Wrapper], indices: VecEnvIndices = None) -> list[bool]:
        return [False for _ in self._get_indices(indices)]
