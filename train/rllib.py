"""Beyond one machine: the same environment on Ray RLlib (PPO, one policy shared by every agent).

``python -m train.rllib --scenario circle_swap --env-options n_agents=4 --shield ncbf --iterations 200
--num-env-runners 8 --out runs/rllib``

The env goes through RLlib's own PettingZoo wrapper
(``ray.rllib.env.wrappers.pettingzoo_env.ParallelPettingZooEnv``), built on every env runner from the
same :class:`train.config.EnvSpec` the SB3 trainer uses (scenario, options, shield), and every agent id
maps to the single module ``shared`` (parameter sharing). On a cluster, start Ray first
(``ray start --head`` / ``ray start --address=...``) and pass ``--address auto``; ``--num-env-runners``
and ``--num-learners`` scale sampling and learning out. Locally, ``--num-env-runners 0`` samples in the
driver process.

RLlib is an optional extra (``pip install "ray[rllib]"``); it is imported only when this module runs.
Note: ray 2.60 pins ``gymnasium==1.2.2``, so install it in its own virtual environment if other tools
need a newer gymnasium. ``--out`` gets an RLlib checkpoint (``Algorithm.save_to_path``) and
``progress.json`` (one line of metrics per iteration); the outputs are checked before Ray starts (an
existing one needs ``--overwrite``, a symbolic link is refused). RLlib's checkpoints are RLlib's own
format, which pickles: restore only checkpoints you made.
"""

from __future__ import annotations

import json
import sys
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Literal

from train.config import (
    EnvSpec,
    check_output,
    checks_deferred,
    cli,
    parse_options,
    versions,
    write_bytes,
    write_json,
)

__all__ = ["ENV_NAME", "SHARED_POLICY", "RLlibConfig", "build_algorithm_config", "main", "train"]

SHARED_POLICY = "shared"
ENV_NAME = "convex_nav_parallel"


@dataclass
class RLlibConfig:
    """RLlib PPO with one shared policy (field docstrings are the CLI help)."""

    scenario: str = "circle_swap"
    """Scenario name (paper_convex, paper_polytope, circle_swap, narrow_gap, random)."""
    env_options: tuple[str, ...] = ()
    """Environment and scenario options as KEY=VALUE."""
    shield: Literal["ncbf", "circle", "none"] = "ncbf"
    """Safety shield on every joint action."""
    shield_options: tuple[str, ...] = ()
    """ShieldConfig fields as KEY=VALUE."""
    iterations: int = 10
    """Training iterations (each samples train_batch_size env-steps)."""
    out: Path | None = None
    """Folder for the final checkpoint, config.json and progress.json."""
    overwrite: bool = False
    """Replace the outputs in --out if they exist."""
    train_batch_size: int = 4000
    """Env-steps sampled per iteration (RLlib's train_batch_size_per_learner; x agents agent-steps)."""
    minibatch_size: int = 500
    """SGD minibatch size."""
    num_epochs: int = 5
    """Passes over each batch."""
    lr: float = 3e-4
    """Adam step size."""
    gamma: float = 0.99
    """Discount factor."""
    hidden: tuple[int, ...] = (64, 64)
    """Hidden layer sizes of the shared policy/value MLP."""
    num_env_runners: int = 0
    """Remote sampling workers (0: sample in the driver)."""
    num_envs_per_env_runner: int = 1
    """Env copies per runner."""
    num_learners: int = 0
    """Remote learner workers (0: learn in the driver)."""
    rollout_fragment_length: int | Literal["auto"] = "auto"
    """Steps per sampling fragment."""
    address: str | None = None
    """Ray cluster address ('auto' for a running cluster); None starts a local Ray."""
    num_cpus: int | None = None
    """CPUs for a local Ray (None: all)."""
    seed: int = 0
    """Seed of the algorithm and the env runners."""

    def __post_init__(self) -> None:
        if checks_deferred():
            return
        for name in ("iterations", "train_batch_size", "minibatch_size", "num_epochs"):
            v = getattr(self, name)
            if isinstance(v, bool) or not isinstance(v, int) or v < 1:
                raise ValueError(f"{name}: must be an integer >= 1, got {v!r}")
        for name, v in (("lr", self.lr), ("gamma", self.gamma)):
            if isinstance(v, bool) or not isinstance(v, (int, float)) or not (0 < v < float("inf")):
                raise ValueError(f"{name}: must be a finite number > 0, got {v!r}")
        if self.gamma > 1:
            raise ValueError(f"gamma: must be <= 1, got {self.gamma!r}")
        for name in ("num_env_runners", "num_envs_per_env_runner", "num_learners"):
            v = getattr(self, name)
            low = 1 if name == "num_envs_per_env_runner" else 0
            if isinstance(v, bool) or not isinstance(v, int) or v < low:
                raise ValueError(f"{name}: must be an integer >= {low}, got {v!r}")
        if not self.hidden or any(h < 1 for h in self.hidden):
            raise ValueError(f"hidden: layer sizes must be integers >= 1, got {self.hidden!r}")
        self.env_options = tuple(self.env_options)
        self.shield_options = tuple(self.shield_options)

    @property
    def env_spec(self) -> EnvSpec:
        return EnvSpec(self.scenario, parse_options(self.env_options), self.shield, parse_options(self.shield_options))


def make_rllib_env(env_config: Any) -> Any:
    """RLlib env creator: RLlib's PettingZoo wrapper around the spec's shielded parallel env."""
    from ray.rllib.env.wrappers.pettingzoo_env import ParallelPettingZooEnv

    return ParallelPettingZooEnv(EnvSpec.from_dict(dict(env_config)).make())


def _map_to_shared(agent_id: Any, episode: Any = None, **kwargs: Any) -> str:
    return SHARED_POLICY


def build_algorithm_config(cfg: RLlibConfig) -> Any:
    """The RLlib ``PPOConfig`` (new API stack): the registered env, one module for every agent."""
    from ray.rllib.algorithms.ppo import PPOConfig as RLlibPPOConfig
    from ray.rllib.core.rl_module.default_model_config import DefaultModelConfig
    from ray.tune.registry import register_env

    register_env(ENV_NAME, make_rllib_env)
    spec = cfg.env_spec
    return (
        RLlibPPOConfig()
        .environment(ENV_NAME, env_config=spec.to_dict())
        .multi_agent(policies={SHARED_POLICY}, policy_mapping_fn=_map_to_shared)
        .env_runners(num_env_runners=cfg.num_env_runners, num_envs_per_env_runner=cfg.num_envs_per_env_runner,
                     rollout_fragment_length=cfg.rollout_fragment_length)
        .learners(num_learners=cfg.num_learners)
        .training(train_batch_size_per_learner=cfg.train_batch_size, minibatch_size=cfg.minibatch_size,
                  num_epochs=cfg.num_epochs, lr=cfg.lr, gamma=cfg.gamma)
        .rl_module(model_config=DefaultModelConfig(fcnet_hiddens=list(cfg.hidden), fcnet_activation="tanh"))
        .debugging(seed=cfg.seed)
        .framework("torch")
    )


def _metrics(result: dict[str, Any]) -> dict[str, Any]:
    runners = result.get("env_runners", {})
    agent_steps = runners.get("num_agent_steps_sampled_lifetime", result.get("num_agent_steps_sampled_lifetime"))
    if isinstance(agent_steps, dict):  # per agent id
        agent_steps = sum(agent_steps.values())
    return {
        "training_iteration": result.get("training_iteration"),
        "agent_steps_sampled": agent_steps,
        "env_steps_sampled": runners.get("num_env_steps_sampled_lifetime", result.get("num_env_steps_sampled_lifetime")),
        "episode_return_mean": runners.get("episode_return_mean"),
        "episode_len_mean": runners.get("episode_len_mean"),
        "episodes": runners.get("num_episodes_lifetime"),
        "time_this_iter_s": result.get("time_this_iter_s"),
    }


def train(cfg: RLlibConfig) -> list[dict[str, Any]]:
    """Run ``cfg.iterations`` RLlib PPO iterations; returns one metrics dict per iteration."""
    spec = cfg.env_spec  # validate before starting Ray
    if cfg.out is not None:
        for name in ("checkpoint", "config.json", "progress.json"):
            path = Path(cfg.out) / name
            if path.is_symlink() or not path.is_dir():
                check_output(path, cfg.overwrite, "out")
            elif not cfg.overwrite:  # RLlib's checkpoint folder (save_to_path replaces it)
                raise ValueError(f"out: {path} exists; pass --overwrite to replace it")
    try:
        import ray
    except ImportError as e:  # pragma: no cover - depends on the optional extra
        raise ImportError('train.rllib needs Ray RLlib: pip install "ray[rllib]"') from e
    started = False
    if not ray.is_initialized():
        ray.init(address=cfg.address, num_cpus=cfg.num_cpus if cfg.address is None else None,
                 include_dashboard=False, log_to_driver=False, configure_logging=False)
        started = True
    history: list[dict[str, Any]] = []
    try:
        algo = build_algorithm_config(cfg).build_algo()
        try:
            for _ in range(cfg.iterations):
                t0 = time.perf_counter()
                m = _metrics(algo.train())
                m["wall_s"] = time.perf_counter() - t0
                history.append(m)
            if cfg.out is not None:
                out = Path(cfg.out).resolve()
                out.mkdir(parents=True, exist_ok=True)
                algo.save_to_path(str(out / "checkpoint"))
                write_json(out / "config.json", {"config": {k: (str(v) if isinstance(v, Path) else v)
                                                            for k, v in vars(cfg).items()},
                                                 "env": spec.to_dict(), "versions": versions()})
                write_bytes(out / "progress.json", "".join(json.dumps(h) + "\n" for h in history).encode())
        finally:
            algo.stop()
    finally:
        if started:
            ray.shutdown()
    return history


def main(argv: list[str] | None = None) -> int:
    try:
        cfg = cli(RLlibConfig, argv, __doc__)
        history = train(cfg)
    except (ValueError, ImportError) as e:
        print(f"error: {e}", file=sys.stderr)
        return 2
    for h in history:
        print(json.dumps(h))
    return 0


if __name__ == "__main__":
    sys.exit(main())
