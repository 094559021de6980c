"""A BenchMARL actor as a project :class:`agents.policy.Policy`, saved as JSON + tensors (nothing is unpickled).

:func:`save_benchmarl_policy` (what ``python -m train.benchmarl`` calls after training) writes the trained actor of
the ``"agents"`` group as two files:

* ``policy.json`` -- :data:`POLICY_FORMAT`, the algorithm, the task and its config, the observation and action
  spaces (one agent's), the agents, the MLP as BenchMARL's ``MlpConfig`` built it (``num_cells``, layer and
  activation classes by name, ``share_params``, in / out features) and the action distribution
  (``TanhNormal`` with its bounds, or ``IndependentNormal``);
* ``policy.pt`` -- the MLP's weights as a torch state dict of plain tensors (``0.weight``, ``0.bias``, ``2.weight``,
  ... as in ``torchrl.modules.MLP``; with ``share_params=False`` each has a leading agent axis), read with
  ``torch.load(..., weights_only=True)``.

:meth:`BenchMARLPolicy.load` rebuilds the network with torch alone (no BenchMARL or TorchRL needed), checks the
spaces against the env (``ValueError`` otherwise) and acts deterministically, as BenchMARL's evaluation does
(``ExplorationType.DETERMINISTIC``): the MLP's output is split into ``loc, scale = logits.chunk(2, -1)``
(``NormalParamExtractor``) and the action is the distribution's ``deterministic_sample``:

* ``TanhNormal`` (BenchMARL's default, ``use_tanh_normal: True``): ``tanh(loc)`` clamped to
  ``+-(1 - finfo(float32).resolution)`` (TorchRL's ``SafeTanhTransform``), then mapped affinely onto
  ``[low, high]`` when the bounds are not ``[-1, 1]``;
* ``IndependentNormal``: ``loc`` itself, which BenchMARL sends unclipped and the env clips into ``[-1, 1]``; it is
  clipped here (the contract's range; the env's step does the same).

Per-agent networks (``share_policy_params: False``) are evaluated as TorchRL's ``MultiAgentMLP`` does, vmapped over
the agent axis with the stacked weights. On the same observation batch the actions are BenchMARL's bit for bit;
matmuls over a different number of rows (one world instead of ten) may differ from it in the last float32 bits.

Usage (``train.evaluate.make_policy`` can map a ``benchmarl:PATH`` name onto it)::

    from train.benchmarl_policy import BenchMARLPolicy
    policy = BenchMARLPolicy.load("runs/benchmarl_mappo", env)   # a folder with policy.json + policy.pt, or either file
    actions = policy.act(observations, env)
"""

from __future__ import annotations

import io
from collections.abc import Mapping
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

from train.config import read_json, write_bytes, write_json

__all__ = ["ACTIVATIONS", "POLICY_FORMAT", "BenchMARLPolicy", "build_mlp", "save_benchmarl_policy"]

POLICY_FORMAT = "convex_nav/benchmarl-actor/1"
ACTIVATIONS = ("Tanh", "ReLU", "ELU", "LeakyReLU", "GELU", "SiLU", "Mish", "Sigmoid", "Softplus", "Identity")
"""``torch.nn`` activations a saved MLP may name (``torch.nn.<name>``)."""
DISTRIBUTIONS = ("TanhNormal", "IndependentNormal")
GROUP = "agents"

Obs = dict[str, NDArray[np.float32]]


def _class_name(cls: Any, allowed: tuple[str, ...], what: str) -> str | None:
    """``torch.nn.<Name>`` for a class of torch.nn among ``allowed`` (None for None), else ValueError."""
    import torch

    if cls is None:
        return None
    name = getattr(cls, "__name__", None)
    if name not in allowed or getattr(torch.nn, name, None) is not cls:
        raise ValueError(f"{what}: {cls!r} cannot be saved; supported: {', '.join('torch.nn.' + a for a in allowed)}")
    return f"torch.nn.{name}"


def _nn_class(name: Any, allowed: tuple[str, ...], what: str) -> Any:
    import torch

    short = name[len("torch.nn."):] if isinstance(name, str) and name.startswith("torch.nn.") else None
    if short not in allowed:
        raise ValueError(f"{what}: unsupported {name!r}; supported: {', '.join('torch.nn.' + a for a in allowed)}")
    return getattr(torch.nn, short)


def _json_kwargs(d: Any, what: str) -> dict[str, Any]:
    if d is None:
        return {}
    if not isinstance(d, Mapping) or not all(isinstance(k, str) and isinstance(v, (bool, int, float, str, type(None)))
                                             for k, v in d.items()):
        raise ValueError(f"{what}: expected a dict of plain values (or null), got {d!r:.200}")
    return dict(d)


def build_mlp(model: Mapping[str, Any]) -> Any:
    """The ``torch.nn.Sequential`` of a saved ``model`` entry, laid out as ``torchrl.modules.MLP``: Linear,
    activation, ..., Linear (the state dict keys of ``policy.pt`` are its own)."""
    import torch

    if model.get("name") != "mlp":
        raise ValueError(f"model: only BenchMARL's mlp is supported, got {model.get('name')!r}")
    if model.get("layer_class") != "torch.nn.Linear":
        raise ValueError(f"model: layer_class must be torch.nn.Linear, got {model.get('layer_class')!r}")
    if model.get("norm_class") is not None:
        raise ValueError(f"model: norm_class must be null, got {model.get('norm_class')!r}")
    if model.get("num_feature_dims", 1) != 1:
        raise ValueError(f"model: num_feature_dims must be 1, got {model.get('num_feature_dims')!r}")
    act = _nn_class(model.get("activation_class"), ACTIVATIONS, "model.activation_class")
    act_kwargs = _json_kwargs(model.get("activation_kwargs"), "model.activation_kwargs")
    try:
        sizes = [int(model["in_features"]), *(int(c) for c in model["num_cells"]), int(model["out_features"])]
    except (KeyError, TypeError, ValueError) as e:
        raise ValueError(f"model: in_features, num_cells and out_features must be ints ({e})") from None
    if min(sizes) < 1:
        raise ValueError(f"model: layer sizes must be >= 1, got {sizes}")
    layers: list[Any] = []
    for i in range(len(sizes) - 1):
        layers.append(torch.nn.Linear(sizes[i], sizes[i + 1]))
        if i < len(sizes) - 2:
            layers.append(act(**act_kwargs))
    return torch.nn.Sequential(*layers)


# ------------------------------------------------------------------------------------------------------------
# saving (needs the experiment: BenchMARL and TorchRL)
# ------------------------------------------------------------------------------------------------------------


def _actor_parts(experiment: Any, group: str = GROUP) -> tuple[Any, Any, dict[str, Any]]:
    """The group's Mlp model, its probabilistic module, and the distribution's description."""
    import torch
    from benchmarl.models.mlp import Mlp
    from torchrl.modules import IndependentNormal, MultiAgentMLP, TanhNormal

    actor = experiment.group_policies[group]
    mlps = [m for m in actor.modules() if isinstance(m, Mlp)]
    probs = [m for m in actor.modules() if hasattr(m, "distribution_class")]
    if len(mlps) != 1 or len(probs) != 1:
        raise ValueError(f"policy: expected one Mlp and one distribution in the {group!r} actor, found "
                         f"{len(mlps)} and {len(probs)} (only BenchMARL's mlp model is exported)")
    mlp, prob = mlps[0], probs[0]
    if not isinstance(mlp.mlp, MultiAgentMLP) or mlp.centralised or list(mlp.in_keys) != [(group, "observation")]:
        raise ValueError("policy: the actor is not a decentralised MLP of the agents' observations")
    cls = prob.distribution_class
    if cls is TanhNormal:
        kw = prob.distribution_kwargs
        low, high = torch.as_tensor(kw["low"]), torch.as_tensor(kw["high"])
        if not (bool((low == low[0]).all()) and bool((high == high[0]).all())):
            raise ValueError("policy: the action bounds differ between agents")
        dist = {"class": "TanhNormal", "low": low[0].tolist(), "high": high[0].tolist(), "safe_tanh": True}
    elif cls is IndependentNormal:
        dist = {"class": "IndependentNormal"}
    else:
        raise ValueError(f"policy: the action distribution {cls.__name__} is not exported "
                         f"(supported: {', '.join(DISTRIBUTIONS)})")
    dist["scale_mapping"] = str(getattr(experiment.algorithm, "scale_mapping", None))
    return mlp, prob, dist


def save_benchmarl_policy(experiment: Any, folder: str | Path, extra: Mapping[str, Any] | None = None) -> Path:
    """Write ``experiment``'s trained actor (group ``"agents"``) as ``folder/policy.json`` + ``folder/policy.pt``
    (see the module docstring); ``extra`` is added to the JSON. Returns the folder."""
    import torch

    from agents.policy import space_to_json
    from train.benchmarl_task import _base_env

    mlp, _, dist = _actor_parts(experiment)
    cfg = experiment.model_config
    env = _base_env(experiment.test_env)
    venv = env.venv
    model = {
        "name": "mlp",
        "num_cells": [int(c) for c in cfg.num_cells],
        "layer_class": _class_name(cfg.layer_class, ("Linear",), "model.layer_class"),
        "activation_class": _class_name(cfg.activation_class, ACTIVATIONS, "model.activation_class"),
        "activation_kwargs": _json_kwargs(cfg.activation_kwargs, "model.activation_kwargs") or None,
        "norm_class": _class_name(cfg.norm_class, (), "model.norm_class"),
        "norm_kwargs": cfg.norm_kwargs,
        "num_feature_dims": int(cfg.num_feature_dims),
        "in_features": int(mlp.input_features),
        "out_features": int(mlp.output_features),
        "share_params": bool(mlp.share_params),
        "n_agents": int(mlp.n_agents),
    }
    state = {k: v.detach().cpu().clone().contiguous() for k, v in mlp.mlp.params.flatten_keys(".").items()}
    expected = build_mlp(model).state_dict()
    lead = () if model["share_params"] else (model["n_agents"],)
    if set(state) != set(expected) or any(tuple(state[k].shape) != lead + tuple(v.shape) for k, v in expected.items()):
        raise ValueError(f"policy: the actor's parameters {sorted(state)} do not match the MLP of its config")
    folder = Path(folder)
    buf = io.BytesIO()
    torch.save(state, buf)
    write_bytes(folder / "policy.pt", buf.getvalue())
    task = experiment.task
    obs_space = venv.single_observation_space
    guided: dict[str, Any] = {}
    if env.guidance is not None:  # the planner's features were appended (ConvexNavTorchEnv(guidance=True))
        from agents.navigation import guided_space

        obs_space = guided_space(obs_space)
        guided = {"guidance": {"scale": env.guidance.scale}}
    write_json(folder / "policy.json", {
        **dict(extra or {}),
        **guided,
        "format": POLICY_FORMAT,
        "algorithm": experiment.algorithm_name,
        "group": GROUP,
        "agents": list(env.agents),
        "task": {"name": task.name.lower(), "config": task.config},
        "observation_dim": env.obs_dim,
        "action_dim": env.action_dim,
        "observation_space": space_to_json(obs_space),
        "action_space": space_to_json(venv.single_action_space),
        "model": model,
        "distribution": dist,
        "weights": "policy.pt",
    })
    return folder


# ------------------------------------------------------------------------------------------------------------
# loading (torch only)
# ------------------------------------------------------------------------------------------------------------


class BenchMARLPolicy:
    """A saved BenchMARL actor acting for every agent, deterministically (module docstring)."""

    def __init__(self, meta: Mapping[str, Any], state: Mapping[str, Any], path: str | Path | None = None):
        self.guidance: Any = None
        """An :class:`agents.navigation.EnvGuidance` when the policy was trained with guided observations."""
        import torch

        self.meta = dict(meta)
        self.path = None if path is None else Path(path)
        model = self.meta["model"]
        self.share_params = bool(model["share_params"])
        self.agents = list(self.meta["agents"])
        self.action_dim = int(self.meta["action_dim"])
        self.observation_dim = int(self.meta["observation_dim"])
        if int(model["in_features"]) != self.observation_dim or int(model["out_features"]) != 2 * self.action_dim:
            raise ValueError(f"policy: the MLP maps {model['in_features']} -> {model['out_features']} features, "
                             f"expected {self.observation_dim} -> {2 * self.action_dim} (loc and scale)")
        n_nets = 1 if self.share_params else len(self.agents)
        self.nets = []
        for i in range(n_nets):
            net = build_mlp(model)
            own = dict(state) if self.share_params else {k: v[i] for k, v in state.items()}
            net.load_state_dict(own, strict=True)
            net.eval()
            for p in net.parameters():
                p.requires_grad_(False)
            self.nets.append(net)
        # one network per agent: evaluated as TorchRL's MultiAgentMLP does, vmapped over the agent axis with the
        # stacked parameters (per-agent matmuls would differ from its batched ones in the last bits)
        self._stacked = None if self.share_params else {k: v.detach().clone() for k, v in state.items()}
        dist = self.meta["distribution"]
        self.distribution = dist.get("class")
        if self.distribution not in DISTRIBUTIONS:
            raise ValueError(f"policy: unsupported distribution {self.distribution!r}; supported: {', '.join(DISTRIBUTIONS)}")
        M = self.action_dim
        if self.distribution == "TanhNormal":
            low = torch.tensor(dist["low"], dtype=torch.float32)
            high = torch.tensor(dist["high"], dtype=torch.float32)
            if low.shape != (M,) or high.shape != (M,) or not bool((high > low).all()):
                raise ValueError(f"policy: TanhNormal bounds must be {M} values with high > low")
            self._affine = None if bool((low == -1.0).all() and (high == 1.0).all()) else ((high + low) / 2, (high - low) / 2)
        space = self.meta["action_space"]
        self._low = np.asarray(space["low"], dtype=np.float32).reshape(M)
        self._high = np.asarray(space["high"], dtype=np.float32).reshape(M)

    # --- loading -------------------------------------------------------------------------------------
    @classmethod
    def read(cls, path: str | Path) -> BenchMARLPolicy:
        """The policy saved at ``path`` (a folder with ``policy.json`` + ``policy.pt``, or either file), without an
        env check. ``FileNotFoundError`` if absent, ``ValueError`` if not a readable policy of this format."""
        import torch

        p = Path(path)
        if p.is_file() and p.name in ("policy.json", "policy.pt"):
            p = p.parent
        if not (p / "policy.json").is_file():
            raise FileNotFoundError(f"policy: no saved BenchMARL policy at {path!s} (expected a folder with policy.json "
                                    "and policy.pt, as python -m train.benchmarl writes)")
        meta = read_json(p / "policy.json", "policy")
        if not isinstance(meta, dict) or meta.get("format") != POLICY_FORMAT:
            raise ValueError(f"policy: {p / 'policy.json'} is not a saved BenchMARL policy (format {POLICY_FORMAT!r} "
                             "expected)")
        name = meta.get("weights", "policy.pt")
        if not isinstance(name, str) or name in ("", ".", "..") or Path(name).name != name:
            raise ValueError(f"policy: weights must name a file beside policy.json, got {name!r}")
        weights = p / name
        if not weights.is_file():
            raise FileNotFoundError(f"policy: {weights} is missing")
        try:
            state = torch.load(weights, map_location="cpu", weights_only=True)
            if not isinstance(state, dict) or not all(isinstance(v, torch.Tensor) for v in state.values()):
                raise ValueError("not a dict of tensors")
            return cls(meta, state, p)
        except ValueError as e:
            if str(e).startswith("policy:"):
                raise
            raise ValueError(f"policy: cannot load the policy in {p} (ValueError: {e})") from e
        except Exception as e:  # a wrong shape, a missing key, a pickle that is more than tensors
            raise ValueError(f"policy: cannot load the policy in {p} ({type(e).__name__}: {e})") from e

    @classmethod
    def load(cls, path: str | Path, env: Any) -> BenchMARLPolicy:
        """:meth:`read`, then a check that every agent of ``env`` (a PettingZoo parallel env, wrapped or not)
        has the saved observation and action spaces, and, for a policy without shared parameters, that the env's
        agents are the saved ones (``ValueError`` otherwise)."""
        from agents.policy import check_spaces, space_from_json

        from agents.navigation import EnvGuidance, guidance_scale, unguided_space

        policy = cls.read(path)
        obs_space = space_from_json(policy.meta["observation_space"])
        guidance = policy.meta.get("guidance")
        if guidance is not None:  # trained with the planner's features appended: rebuilt per episode here
            scale = guidance_scale(guidance, str(policy.path))
            obs_space = unguided_space(obs_space)
            policy.guidance = EnvGuidance(scale)
        check_spaces(obs_space, space_from_json(policy.meta["action_space"]), env, what=f"policy {policy.path}")
        if not policy.share_params and list(env.possible_agents) != policy.agents:
            raise ValueError(f"policy {policy.path}: one network per agent for {policy.agents}, the env has "
                             f"{list(env.possible_agents)}")
        return policy

    # --- acting --------------------------------------------------------------------------------------
    def _deterministic(self, logits: Any) -> Any:
        import torch

        loc = logits.chunk(2, -1)[0]  # NormalParamExtractor: loc, scale = logits.chunk(2, -1)
        if self.distribution == "TanhNormal":  # SafeTanhTransform (+ the affine map of non-trivial bounds)
            lim = 1.0 - torch.finfo(loc.dtype).resolution
            y = loc.tanh().clamp(-lim, lim)
            if self._affine is not None:
                y = self._affine[0] + self._affine[1] * y
            return y
        return loc  # IndependentNormal's mean (clipped by the caller)

    def predict(self, observations: Any, agent_index: Any = None) -> NDArray[np.float32]:
        """Deterministic actions for an array of observations ``(..., n, obs_dim)`` (agents on the second-last
        axis, in the saved order unless ``agent_index`` gives each row's agent index; with shared parameters any
        rows). Returns ``(..., n, M)`` float32 in the action bounds."""
        import torch

        obs = torch.as_tensor(np.asarray(observations, dtype=np.float32))
        if obs.ndim < 2 or obs.shape[-1] != self.observation_dim:
            raise ValueError(f"observations: expected shape (..., n, {self.observation_dim}), got {tuple(obs.shape)}")
        with torch.no_grad():
            if self.share_params:
                out = self._deterministic(self.nets[0](obs))
            else:
                idx = list(range(obs.shape[-2])) if agent_index is None else [int(i) for i in agent_index]
                if len(idx) != obs.shape[-2] or not all(0 <= i < len(self.nets) for i in idx):
                    raise ValueError(f"agent_index: {len(self.nets)} networks, got {idx}")
                params = {k: v[idx] for k, v in self._stacked.items()}
                net = self.nets[0]

                def one(p: Any, x: Any) -> Any:
                    return torch.func.functional_call(net, p, (x,))

                out = self._deterministic(torch.vmap(one, in_dims=(0, obs.ndim - 2), out_dims=obs.ndim - 2)(params, obs))
        a = out.numpy().astype(np.float32, copy=False)
        if self.distribution == "IndependentNormal":
            a = np.clip(a, self._low, self._high)
        return a

    def act(self, observations: Obs, env: Any) -> dict[str, NDArray[np.float32]]:
        agents = list(observations)
        if not agents:
            return {}
        index = None if self.share_params else [self.agents.index(a) for a in agents]
        obs = np.stack([observations[a] for a in agents])
        if self.guidance is not None:
            obs = np.concatenate([obs, self.guidance(env, agents)], axis=1)
        actions = self.predict(obs, index)
        return {a: actions[i] for i, a in enumerate(agents)}

    def reset(self, seed: int | None = None) -> None:
        pass  # deterministic; the guidance cache (if any) keys itself on the episode's obstacles and goals

    def __repr__(self) -> str:
        return f"BenchMARLPolicy({self.path}, {self.meta.get('algorithm')})"
