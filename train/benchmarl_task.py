"""convex_nav as a BenchMARL task: :class:`ConvexNavTask` (the enum) and :class:`ConvexNavClass` (its TaskClass).

Every member's environment is :class:`train.torchrl_env.ConvexNavTorchEnv` -- ``num_envs`` worlds of one
scenario in ONE batched env (:func:`convex_nav.vector_env`, the shield inside), which BenchMARL uses as a
vectorised env (``batch_size [num_envs]``, no ``SerialEnv``). A task's config is a plain dict:

``scenario``
    the scenario name (fixed by the member);
``options``
    the scenario / env options (``n_agents``, ``n_obstacles``, ``max_cycles``, ...), default: the scenario's;
``shield``
    ``"ncbf"`` (default), ``"circle"``, ``"none"`` (actions pass through, the shield's info keys are kept) or
    ``None`` (no shield and no shield info keys);
``shield_options``
    the shield's keyword arguments (default none);
``max_steps``
    the length of BenchMARL's evaluation rollouts; ``None`` (default): the env's ``max_cycles``, so every
    evaluation world finishes an episode.

The defaults live here (no yaml)::

    from train.benchmarl_task import ConvexNavTask, make_task
    task = make_task("random", options={"n_agents": 6, "n_obstacles": 4, "max_cycles": 300}, shield="ncbf")
    task = ConvexNavTask.RANDOM.get_task(config={"options": {"n_agents": 6}})   # missing keys: the defaults

Configs are checked when the task is made (``ValueError`` naming the unknown key, scenario, option or shield).
BenchMARL pickles the task into its run folder (``config.pkl``), so the enum lives in this importable module.
"""

from __future__ import annotations

import copy
import functools
import numbers
from collections.abc import Callable, Mapping
from typing import Any

from benchmarl.environments import Task, TaskClass
from torchrl.data import Composite
from torchrl.envs import EnvBase

from train.torchrl_env import GROUP, ConvexNavTorchEnv

__all__ = ["CONFIG_KEYS", "DEFAULTS", "ConvexNavClass", "ConvexNavTask", "make_task", "task_config"]

CONFIG_KEYS = ("scenario", "options", "shield", "shield_options", "max_steps", "guidance")
DEFAULTS: dict[str, dict[str, Any]] = {
    name: {"scenario": name.lower(), "options": {}, "shield": "ncbf", "shield_options": {}, "max_steps": None,
           "guidance": False}
    for name in ("CIRCLE_SWAP", "RANDOM", "NARROW_GAP", "PAPER_CONVEX", "PAPER_POLYTOPE")
}
"""Each member's default config (the scenario's own options, the NCBF shield)."""


def task_config(name: str, config: Mapping[str, Any] | None = None) -> dict[str, Any]:
    """Member ``name``'s defaults updated by ``config`` (``options`` and ``shield_options`` are merged into the
    defaults'), checked: unknown keys, a scenario other than the member's, a bad ``max_steps`` and anything the
    env refuses (scenario options, shield, shield options) raise ``ValueError``."""
    if name not in DEFAULTS:
        raise ValueError(f"task: unknown task {name!r}; valid: {', '.join(n.lower() for n in DEFAULTS)}")
    out = copy.deepcopy(DEFAULTS[name])
    config = dict(config or {})
    unknown = sorted(set(config) - set(CONFIG_KEYS))
    if unknown:
        raise ValueError(f"task config: unknown key(s) {unknown}; valid: {', '.join(CONFIG_KEYS)}")
    for key in ("options", "shield_options"):
        value = config.pop(key, None)
        if value is None:
            continue
        if not isinstance(value, Mapping):
            raise ValueError(f"task config: {key} must be a dict, got {type(value).__name__}")  # noqa: TRY004
        out[key].update(value)
    out.update(config)
    if out["scenario"] != DEFAULTS[name]["scenario"]:
        raise ValueError(f"task config: scenario of {name.lower()} is {DEFAULTS[name]['scenario']!r}, "
                         f"got {out['scenario']!r} (choose the task of that scenario)")
    ms = out["max_steps"]
    if ms is not None and (isinstance(ms, bool) or not isinstance(ms, numbers.Integral) or ms < 1):
        raise ValueError(f"task config: max_steps must be None or an int >= 1, got {ms!r}")
    if not isinstance(out["guidance"], bool):
        raise ValueError(f"task config: guidance must be True or False, got {out['guidance']!r}")
    if out["shield"] is None and out["shield_options"]:
        raise ValueError("task config: shield_options given without a shield")
    import convex_nav

    # the env checks scenario options, shield and shield options (cheap: nothing is reset)
    convex_nav.vector_env(out["scenario"], 1, shield=out["shield"], shield_options=out["shield_options"] or None,
                          **out["options"]).close()
    return out


def _base_env(env: Any) -> ConvexNavTorchEnv:
    while not isinstance(env, ConvexNavTorchEnv) and hasattr(env, "base_env"):
        env = env.base_env
    if not isinstance(env, ConvexNavTorchEnv):
        raise TypeError(f"expected a ConvexNavTorchEnv (possibly transformed), got {type(env).__name__}")
    return env


def _make_env(config: Mapping[str, Any], num_envs: int, seed: int | None, device: Any) -> ConvexNavTorchEnv:
    return ConvexNavTorchEnv(config["scenario"], num_envs, shield=config["shield"],
                             shield_options=dict(config["shield_options"]) or None, seed=seed, device=device,
                             guidance=bool(config.get("guidance", False)), **config["options"])


class ConvexNavClass(TaskClass):
    """BenchMARL's TaskClass for convex_nav (see the module docstring); continuous actions only."""

    def __init__(self, name: str, config: dict[str, Any] | None):
        super().__init__(name=name, config=task_config(name, config))

    def get_env_fun(self, num_envs: int, continuous_actions: bool, seed: int | None,
                    device: Any) -> Callable[[], EnvBase]:
        if not continuous_actions:
            raise ValueError("convex_nav has continuous actions only")
        return functools.partial(_make_env, dict(self.config), num_envs, seed, device)

    def supports_continuous_actions(self) -> bool:
        return True

    def supports_discrete_actions(self) -> bool:
        return False

    def has_render(self, env: EnvBase) -> bool:
        return False

    def max_steps(self, env: EnvBase) -> int:
        ms = self.config["max_steps"]
        return int(ms) if ms is not None else _base_env(env).max_cycles

    def group_map(self, env: EnvBase) -> dict[str, list[str]]:
        return {GROUP: list(_base_env(env).agents)}

    def observation_spec(self, env: EnvBase) -> Composite:
        spec = env.full_observation_spec_unbatched.clone()
        for key in list(spec[GROUP].keys()):
            if key != "observation":
                del spec[(GROUP, key)]
        return spec

    def info_spec(self, env: EnvBase) -> Composite | None:
        spec = env.full_observation_spec_unbatched.clone()
        if "info" not in spec[GROUP]:
            return None
        for key in list(spec[GROUP].keys()):
            if key != "info":
                del spec[(GROUP, key)]
        return spec

    def state_spec(self, env: EnvBase) -> Composite | None:
        return None  # MAPPO's / MASAC's centralised critics read every agent's observation

    def action_spec(self, env: EnvBase) -> Composite:
        return env.full_action_spec_unbatched.clone()

    def action_mask_spec(self, env: EnvBase) -> Composite | None:
        return None

    @staticmethod
    def env_name() -> str:
        return "convex_nav"


class ConvexNavTask(Task):
    """convex_nav's BenchMARL tasks, one per scenario (configs: :data:`DEFAULTS`, :func:`make_task`)."""

    CIRCLE_SWAP = None
    RANDOM = None
    NARROW_GAP = None
    PAPER_CONVEX = None
    PAPER_POLYTOPE = None

    @staticmethod
    def associated_class() -> type[ConvexNavClass]:
        return ConvexNavClass

    def get_task(self, config: dict[str, Any] | None = None) -> TaskClass:
        """The member's TaskClass with ``config`` over its defaults (no yaml: ``None`` gives the defaults)."""
        return ConvexNavClass(name=self.name, config=config or {})

    def get_from_yaml(self, path: str | None = None) -> TaskClass:
        if path is None:
            return self.get_task()
        return super().get_from_yaml(path)


def make_task(name: str, **overrides: Any) -> ConvexNavClass:
    """``make_task("random", options={...}, shield="ncbf", shield_options={...}, max_steps=None)``; ``name`` is a
    member of :class:`ConvexNavTask` in any case."""
    key = str(name).upper()
    if key not in ConvexNavTask.__members__:
        raise ValueError(f"task: unknown task {name!r}; valid: {', '.join(n.lower() for n in ConvexNavTask.__members__)}")
    return ConvexNavTask[key].get_task(config=overrides)
