"""The batched worlds as a TorchRL env: :class:`ConvexNavTorchEnv` (what :mod:`train.benchmarl_task` trains on).

``ConvexNavTorchEnv(scenario, num_envs=B, shield=None, shield_options=None, seed=None, info=True, guidance=False,
**options)``
wraps ONE :func:`convex_nav.vector_env` (B worlds stepped in one call, the shield inside) as a
``torchrl.envs.EnvBase`` of ``batch_size [B]`` with one agent group, ``"agents"`` (VMAS's / BenchMARL's layout):

=================================  =============  ==========================================================
key                                shape          meaning
=================================  =============  ==========================================================
``("agents", "observation")``      (B, n, obs)    float32, the vector env's observations (bounded spec)
``("agents", "action")``           (B, n, M)      float32 in [-1, 1] (the vector env's action space)
``("agents", "reward")``           (B, n, 1)      float32 (the vector env's float64 rewards, cast)
``("agents", "info", k)``          (B, n)         ``cost``, ``collisions`` (float32), ``at_goal`` (bool); with a
                                                  shield ``shield_correction`` (float32), ``shield_intervened``,
                                                  ``shield_fallback`` (bool, the world's flag for each agent)
``"done"``, ``"terminated"``,      (B, 1)         bool, per world (episodes end for all agents of a world together)
``"truncated"``
=================================  =============  ==========================================================

The ``("agents", ...)`` sub-tensordicts have batch size (B, n). ``info=False`` drops the info entries.
``guidance=True`` appends the three features of :class:`agents.navigation.Guidance` to every observation (the
direction to the planner's heading point in the body frame and the remaining path length), as ``train.ppo
--guidance`` does; the fields are rebuilt at every world's reset.

Automatic resets. The vector env resets a finished world inside ``step`` (it returns the next episode's first
observation and puts the last one in ``infos["final_obs"]``). Here ``_step`` returns the LAST observation for
such a world, with ``done`` set, and keeps the next episode's first observation pending; TorchRL's
``step_and_maybe_reset`` then calls ``_reset`` with a root ``"_reset"`` (B, 1) mask, and a masked world with a
pending episode gets that first observation (nothing is reset twice: a world's episodes are exactly those of
the vector env stepped with the same actions). A masked world with nothing pending (a reset TorchRL asks for
before the episode ended) is reset alone from its own generator, as the vector env resets finished worlds.

Full resets and seeds. ``_reset`` without a mask (``env.reset()``), the first reset, and a reset with an
all-True mask after ``set_seed`` reset every world through ``venv.reset(seed)``: the seed given by
``set_seed(s)`` (or the constructor's ``seed``) is used by the next full reset only -- world ``w`` starts
with seed ``s + w``, the vector env's convention -- and later full resets continue each world's generator.
So ``env.set_seed(s); env.rollout(T, policy)`` is the same rollout on every run and machine.

Bad arguments raise ``ValueError`` naming them (the vector env's own checks name scenario, option, shield
and ``num_envs`` errors).
"""

from __future__ import annotations

import numbers
from typing import Any

import numpy as np
import torch
from tensordict import TensorDict, TensorDictBase
from torchrl.data import Bounded, Categorical, Composite, Unbounded
from torchrl.envs import EnvBase

__all__ = ["GROUP", "INFO_KEYS", "SHIELD_INFO_KEYS", "ConvexNavTorchEnv"]

GROUP = "agents"
"""The one agent group (BenchMARL's default name)."""
INFO_KEYS = ("cost", "collisions", "at_goal")
SHIELD_INFO_KEYS = ("shield_correction", "shield_intervened", "shield_fallback")
_INFO_DTYPES = {"cost": torch.float32, "collisions": torch.float32, "at_goal": torch.bool,
                "shield_correction": torch.float32, "shield_intervened": torch.bool, "shield_fallback": torch.bool}


def _check_seed(seed: Any, what: str = "seed") -> int | None:
    if seed is None:
        return None
    if isinstance(seed, bool) or not isinstance(seed, numbers.Integral):
        raise ValueError(f"{what}: expected None or an int, got {seed!r}")  # noqa: TRY004
    return int(seed)


class ConvexNavTorchEnv(EnvBase):
    """B worlds of a convex_nav scenario as one batched TorchRL env (see the module docstring)."""

    def __init__(self, scenario: Any = "random", num_envs: int = 1, shield: str | None = None,
                 shield_options: dict[str, Any] | None = None, *, seed: int | None = None, info: bool = True,
                 guidance: bool = False, device: Any = "cpu", **options: Any):
        import convex_nav

        for name, flag in (("info", info), ("guidance", guidance)):
            if not isinstance(flag, bool):
                raise ValueError(f"{name}: expected True or False, got {flag!r}")
        seed = _check_seed(seed)
        try:
            device = torch.device(device)
        except (RuntimeError, TypeError) as e:
            raise ValueError(f"device: not a torch device: {device!r} ({e})") from None
        if shield_options is not None and not isinstance(shield_options, dict):
            raise ValueError(f"shield_options: expected a dict or None, got {type(shield_options).__name__}")
        if shield is None and shield_options:
            raise ValueError(f"shield_options: given without a shield (shield=None), got {sorted(shield_options)}")
        venv = convex_nav.vector_env(scenario, num_envs, shield=shield, shield_options=shield_options, **options)
        super().__init__(device=device, batch_size=torch.Size([venv.num_envs]))
        self.venv = venv
        """The wrapped :class:`convex_nav.vector_env.ConvexNavVectorEnv`."""
        self.scenario_name = scenario if isinstance(scenario, str) else venv.scenario.name
        self.shield = shield
        self.with_info = info
        self.agents = list(venv.possible_agents)
        self.n_agents = venv.num_agents
        so = venv.single_observation_space
        self.guidance = None
        if guidance:  # the planner's features appended, as train.ppo --guidance (agents.navigation.Guidance)
            from agents.navigation import Guidance, guided_space

            self.guidance = Guidance(venv.num_envs, scale=2.0 * float(venv.scenario.extent))
            so = guided_space(so)
        self.obs_dim = int(so.shape[0])
        self.action_dim = int(venv.action_dim)
        self.max_cycles = int(venv.config.max_cycles)
        n = self.n_agents
        sa = venv.single_action_space
        obs_spec = Bounded(low=torch.as_tensor(np.tile(so.low, (n, 1))), high=torch.as_tensor(np.tile(so.high, (n, 1))),
                           shape=(n, self.obs_dim), dtype=torch.float32, device=device)
        group_obs: dict[str, Any] = {"observation": obs_spec}
        self.info_keys: tuple[str, ...] = ()
        if info:
            self.info_keys = INFO_KEYS + (SHIELD_INFO_KEYS if shield is not None else ())
            group_obs["info"] = Composite(
                {k: (Categorical(2, (n,), dtype=torch.bool, device=device) if _INFO_DTYPES[k] is torch.bool
                     else Unbounded((n,), dtype=torch.float32, device=device)) for k in self.info_keys},
                shape=(n,), device=device)
        self.full_observation_spec_unbatched = Composite({GROUP: Composite(group_obs, shape=(n,), device=device)},
                                                         device=device)
        act = Bounded(low=torch.as_tensor(np.tile(sa.low, (n, 1))), high=torch.as_tensor(np.tile(sa.high, (n, 1))),
                      shape=(n, self.action_dim), dtype=torch.float32, device=device)
        self.full_action_spec_unbatched = Composite({GROUP: Composite(action=act, shape=(n,), device=device)},
                                                    device=device)
        self.full_reward_spec_unbatched = Composite(
            {GROUP: Composite(reward=Unbounded((n, 1), dtype=torch.float32, device=device), shape=(n,), device=device)},
            device=device)
        self.full_done_spec_unbatched = Composite(
            {k: Categorical(2, (1,), dtype=torch.bool, device=device) for k in ("done", "terminated", "truncated")},
            device=device)
        B = venv.num_envs
        self._seed: int | None = seed
        self._started = False
        self._pending = np.zeros(B, dtype=np.bool_)  # world w's next episode has begun inside the vector env
        self._pending_obs = np.zeros((B, n, self.obs_dim), dtype=np.float32)
        self._pending_at_goal = np.zeros((B, n), dtype=np.bool_)
        self._obs = np.zeros((B, n, self.obs_dim), dtype=np.float32)  # each world's observation in effect

    # --- seeds and resets ------------------------------------------------------------------------------
    def _set_seed(self, seed: int | None) -> None:
        self._seed = _check_seed(seed)

    def _reset(self, tensordict: TensorDictBase | None = None, **kwargs: Any) -> TensorDictBase:
        venv = self.venv
        B = venv.num_envs
        mask = None
        if tensordict is not None and "_reset" in tensordict:
            mask = tensordict.get("_reset").reshape(B).cpu().numpy().astype(bool)
        info = self._neutral_info()
        if mask is None or not self._started or (mask.all() and self._seed is not None):
            obs, infos = venv.reset(seed=self._seed)
            if self.guidance is not None:
                for w in range(B):
                    self.guidance.reset_world(w, venv.worlds[w].world)
                obs = self.guidance.append(obs, venv.poses)
            self._seed = None
            self._started = True
            self._pending[:] = False
            self._obs[...] = obs
            info["at_goal"][...] = infos["at_goal"]
        else:
            for w in np.flatnonzero(mask):
                if self._pending[w]:
                    self._obs[w] = self._pending_obs[w]
                    info["at_goal"][w] = self._pending_at_goal[w]
                    self._pending[w] = False
                else:  # not finished: reset alone from its generator, as the vector env resets finished worlds
                    first = venv.reset_worlds([int(w)])[0]
                    if self.guidance is not None:
                        self.guidance.reset_world(int(w), venv.worlds[int(w)].world)
                        first = np.concatenate([first, self.guidance.features(int(w), venv.poses[int(w)])], axis=-1)
                    self._obs[w] = first
                    info["at_goal"][w] = venv.at_goal[w]
        false = np.zeros((B, 1), dtype=np.bool_)
        return self._output(self._obs, info, None, false, false)

    def _neutral_info(self) -> dict[str, np.ndarray]:
        B, n = self.venv.num_envs, self.n_agents
        return {k: np.zeros((B, n), dtype=np.bool_ if _INFO_DTYPES[k] is torch.bool else np.float32)
                for k in self.info_keys} if self.with_info else {"at_goal": np.zeros((B, n), dtype=np.bool_)}

    # --- step ------------------------------------------------------------------------------------------
    def _step(self, tensordict: TensorDictBase) -> TensorDictBase:
        action = tensordict.get((GROUP, "action"))
        obs, reward, terminated, truncated, infos = self.venv.step(action.detach().cpu().numpy())
        done = terminated | truncated
        final = infos["final_obs"]  # == obs where no episode ended
        if self.guidance is not None:  # the ended episodes' last features, then the new episodes' fields
            ended = np.flatnonzero(done)
            final = self.guidance.append(final, np.where(done[:, None, None], infos["final_poses"], self.venv.poses))
            for w in ended.tolist():
                self.guidance.reset_world(w, self.venv.worlds[w].world)
            obs = self.guidance.append(obs, self.venv.poses, ended)  # (read only where a new episode began)
        if done.any():
            self._pending_obs[done] = obs[done]
            self._pending_at_goal[done] = self.venv.at_goal[done]  # the next episode's first state
            self._pending[done] = True
        self._obs[...] = final
        info: dict[str, np.ndarray] = {}
        if self.with_info:
            B, n = self.venv.num_envs, self.n_agents
            for k in self.info_keys:
                v = np.asarray(infos[k])
                if v.shape == (B,):
                    v = np.repeat(v[:, None], n, axis=1)
                info[k] = v.astype(np.bool_ if _INFO_DTYPES[k] is torch.bool else np.float32)
        return self._output(final, info, reward, terminated[:, None], truncated[:, None])

    def _output(self, obs: np.ndarray, info: dict[str, np.ndarray], reward: np.ndarray | None,
                terminated: np.ndarray, truncated: np.ndarray) -> TensorDictBase:
        B, n = self.venv.num_envs, self.n_agents
        dev = self.device
        group: dict[str, Any] = {"observation": torch.tensor(obs, dtype=torch.float32, device=dev)}
        if reward is not None:
            group["reward"] = torch.tensor(reward, dtype=torch.float32, device=dev).unsqueeze(-1)
        if self.with_info:
            group["info"] = TensorDict({k: torch.tensor(info[k], device=dev) for k in self.info_keys},
                                       batch_size=(B, n), device=dev)
        term = torch.tensor(terminated, dtype=torch.bool, device=dev)
        trunc = torch.tensor(truncated, dtype=torch.bool, device=dev)
        return TensorDict({GROUP: TensorDict(group, batch_size=(B, n), device=dev), "done": term | trunc,
                           "terminated": term, "truncated": trunc}, batch_size=(B,), device=dev)

    def close(self, *, raise_if_closed: bool = True) -> None:
        venv = self.__dict__.get("venv")
        if venv is not None:
            venv.close()
        super().close(raise_if_closed=raise_if_closed)

    def __repr__(self) -> str:
        return (f"ConvexNavTorchEnv({self.scenario_name!r}, num_envs={self.venv.num_envs}, shield={self.shield!r}, "
                f"n_agents={self.n_agents})")
