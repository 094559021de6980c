"""Multi-agent training with BenchMARL (MAPPO, IPPO, MASAC) on the batched worlds, the shield inside.

``python -m train.benchmarl --algorithm mappo --task random --env-options n_agents=6 n_obstacles=4 max_cycles=300
--shield ncbf --max-frames 100000 --out runs/bm_mappo --seed 0``

BenchMARL's own defaults drive the run -- ``ExperimentConfig.get_from_yaml()``, ``<Algo>Config.get_from_yaml()``
and ``MlpConfig.get_from_yaml()`` for the actor and the critic (256x256 tanh MLPs, lr 5e-5, 6,000 frames per
iteration over 10 worlds, MAPPO/IPPO 45 minibatch passes of 400 frames, MASAC 1,000 optimiser steps of 128,
...) -- with only these changed: the devices (CPU), the loggers (``--loggers csv``, the default, or ``none``),
rendering (off), the save folder (``--out``) and, when given, the run length and the numbers of worlds:

``--max-frames``        frames to collect (a frame is one step of one world, all its agents; default 3,000,000)
``--frames-per-batch``  frames per iteration (on- and off-policy fields)
``--n-envs``            worlds stepped together for collection (ONE :func:`convex_nav.vector_env` of that many)
``--eval-episodes``     worlds of the evaluation env (one episode each, deterministic actions)
``--eval-interval``     frames between evaluations (a multiple of the frames per batch)

The task is :mod:`train.benchmarl_task`'s (``--task`` one of circle_swap, random, narrow_gap, paper_convex,
paper_polytope; ``--env-options`` / ``--shield-options`` are ``KEY=VALUE`` Python literals over the task's
defaults; ``--shield`` ncbf (the task default), circle, none (pass-through, the shield's info keys kept) or off
(no shield)). ``--guidance`` appends the planner's guidance to the observations (``train.ppo --guidance``;
the exported policy says so and :class:`train.benchmarl_policy.BenchMARLPolicy` rebuilds it).
``--torch-threads`` (default 1) sets torch's thread count.

``--out DIR`` receives:

* ``policy.json`` + ``policy.pt`` -- the trained actor (:func:`train.benchmarl_policy.save_benchmarl_policy`):
  JSON and a state dict of tensors read with ``torch.load(..., weights_only=True)``; load it with
  ``train.benchmarl_policy.BenchMARLPolicy.load(DIR, env)``;
* ``run.json`` -- this command's settings, the task config, BenchMARL's three configs as used, package versions,
  frames, iterations, the last mean return and the wall-clock time;
* ``<experiment name>/`` -- BenchMARL's own folder (csv scalars incl. ``collection_agents_info_*`` -- cost,
  collisions, at_goal, shield_correction, ... -- evaluation returns, its marl-eval json and ``config.pkl``, a
  pickle BenchMARL writes for its own restore; nothing here reads it).

Bad arguments (unknown algorithm, task, option, shield, a frame count BenchMARL refuses, an ``--out`` that
already holds a policy without ``--overwrite``) fail before any work with one ``error:`` line (exit code 2).
"""

from __future__ import annotations

import argparse
import dataclasses
import importlib.metadata
import sys
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from train.config import check_output, parse_options, versions, write_json

__all__ = ["ALGORITHMS", "RunConfig", "build_experiment", "experiment_config", "finish", "main", "parse_args", "prepare",
           "train"]

ALGORITHMS = ("mappo", "ippo", "masac")
TASKS = ("circle_swap", "random", "narrow_gap", "paper_convex", "paper_polytope")
SHIELDS = ("ncbf", "circle", "none", "off")


@dataclass
class RunConfig:
    """What the command line sets (None: BenchMARL's / the task's default)."""

    algorithm: str = "mappo"
    task: str = "random"
    env_options: dict[str, Any] = field(default_factory=dict)
    shield: str | None = None
    shield_options: dict[str, Any] = field(default_factory=dict)
    max_frames: int | None = None
    frames_per_batch: int | None = None
    n_envs: int | None = None
    eval_episodes: int | None = None
    eval_interval: int | None = None
    out: Path = Path("runs/benchmarl")
    seed: int = 0
    loggers: str = "csv"
    torch_threads: int = 1
    overwrite: bool = False
    guidance: bool = False

    def task_overrides(self) -> dict[str, Any]:
        over: dict[str, Any] = {"options": dict(self.env_options), "guidance": bool(self.guidance)}
        if self.shield is not None:
            over["shield"] = None if self.shield == "off" else self.shield
        if self.shield_options:
            over["shield_options"] = dict(self.shield_options)
        return over


class _Parser(argparse.ArgumentParser):
    def error(self, message: str) -> Any:  # one "error:" line (main prints it), not argparse's usage + exit
        raise ValueError(message)


def _positive(name: str) -> Any:
    def conv(s: str) -> int:
        try:
            v = int(str(s).replace("_", ""))
        except ValueError:
            raise argparse.ArgumentTypeError(f"{name}: expected an int >= 1, got {s!r}") from None
        if v < 1:
            raise argparse.ArgumentTypeError(f"{name}: expected an int >= 1, got {s!r}")
        return v
    conv.__name__ = name
    return conv


def _parser() -> argparse.ArgumentParser:
    p = _Parser(prog="python -m train.benchmarl", description=__doc__.split("\n\n")[0],
                formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--algorithm", choices=ALGORITHMS, default="mappo")
    p.add_argument("--task", choices=TASKS, default="random")
    p.add_argument("--env-options", nargs="*", default=[], metavar="KEY=VALUE")
    p.add_argument("--shield", choices=SHIELDS, default=None, help="default: the task's (ncbf); off: no shield")
    p.add_argument("--shield-options", nargs="*", default=[], metavar="KEY=VALUE")
    p.add_argument("--max-frames", type=_positive("--max-frames"), default=None)
    p.add_argument("--frames-per-batch", type=_positive("--frames-per-batch"), default=None)
    p.add_argument("--n-envs", type=_positive("--n-envs"), default=None)
    p.add_argument("--eval-episodes", type=_positive("--eval-episodes"), default=None)
    p.add_argument("--eval-interval", type=_positive("--eval-interval"), default=None)
    p.add_argument("--out", type=Path, default=RunConfig.out)
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--loggers", choices=("csv", "none"), default="csv")
    p.add_argument("--torch-threads", type=_positive("--torch-threads"), default=1)
    p.add_argument("--overwrite", action="store_true", help="replace the policy files of an earlier run in --out")
    p.add_argument("--guidance", action="store_true",
                   help="append the planner's guidance to the observations (as train.ppo --guidance)")
    return p


def parse_args(argv: list[str] | None) -> RunConfig:
    a = _parser().parse_args(argv)
    return RunConfig(algorithm=a.algorithm, task=a.task, env_options=parse_options(a.env_options), shield=a.shield,
                     shield_options=parse_options(a.shield_options), max_frames=a.max_frames,
                     frames_per_batch=a.frames_per_batch, n_envs=a.n_envs, eval_episodes=a.eval_episodes,
                     eval_interval=a.eval_interval, out=a.out, seed=a.seed, loggers=a.loggers,
                     torch_threads=a.torch_threads, overwrite=a.overwrite, guidance=a.guidance)


def _algorithm_config(name: str) -> Any:
    from benchmarl.algorithms import IppoConfig, MappoConfig, MasacConfig

    return {"mappo": MappoConfig, "ippo": IppoConfig, "masac": MasacConfig}[name].get_from_yaml()


def experiment_config(run: RunConfig, on_policy: bool) -> Any:
    """BenchMARL's default ExperimentConfig with this run's devices, loggers, folder, length and env counts,
    checked by BenchMARL's own ``validate`` (its ``ValueError`` names the field)."""
    from benchmarl.experiment import ExperimentConfig

    c = ExperimentConfig.get_from_yaml()
    c.sampling_device = c.train_device = c.buffer_device = "cpu"
    c.loggers = ["csv"] if run.loggers == "csv" else []
    c.create_json = run.loggers == "csv"
    c.render = False
    c.save_folder = str(Path(run.out).resolve())
    if run.max_frames is not None:
        c.max_n_frames, c.max_n_iters = run.max_frames, None
    if run.frames_per_batch is not None:
        c.on_policy_collected_frames_per_batch = c.off_policy_collected_frames_per_batch = run.frames_per_batch
    if run.n_envs is not None:
        c.on_policy_n_envs_per_worker = c.off_policy_n_envs_per_worker = run.n_envs
    if run.eval_episodes is not None:
        c.evaluation_episodes = run.eval_episodes
    if run.eval_interval is not None:
        c.evaluation_interval = run.eval_interval
    c.validate(on_policy)
    return c


def _check_out(run: RunConfig) -> Path:
    out = Path(run.out)
    if out.exists() and not out.is_dir():
        raise ValueError(f"--out: {out} is not a directory")
    for name in ("policy.json", "policy.pt", "run.json"):
        check_output(out / name, overwrite=run.overwrite, what="--out")
    return out


def build_experiment(run: RunConfig) -> Any:
    """The BenchMARL Experiment of ``run`` (its folder is created under ``run.out``)."""
    from benchmarl.experiment import Experiment
    from benchmarl.models.mlp import MlpConfig

    from train.benchmarl_task import make_task

    task = make_task(run.task, **run.task_overrides())
    algo = _algorithm_config(run.algorithm)
    cfg = experiment_config(run, algo.on_policy())
    Path(run.out).mkdir(parents=True, exist_ok=True)
    return Experiment(task=task, algorithm_config=algo, model_config=MlpConfig.get_from_yaml(),
                      critic_model_config=MlpConfig.get_from_yaml(), seed=run.seed, config=cfg)


def _plain(o: Any) -> Any:
    """A config value as JSON (classes by dotted name)."""
    if isinstance(o, dict):
        return {str(k): _plain(v) for k, v in o.items()}
    if isinstance(o, (list, tuple)):
        return [_plain(v) for v in o]
    if o is None or isinstance(o, (bool, int, float, str)):
        return o
    if isinstance(o, type):
        return f"{o.__module__}.{o.__qualname__}"
    return str(o)


def _versions() -> dict[str, Any]:
    out = versions()
    for dist in ("benchmarl", "torchrl", "tensordict", "hydra-core"):
        try:
            out[dist] = importlib.metadata.version(dist)
        except importlib.metadata.PackageNotFoundError:
            out[dist] = None
    return out


def prepare(run: RunConfig) -> Any:
    """Every check, then the Experiment (before any training: errors here are the command's ``error:`` line)."""
    import torch

    _check_out(run)
    torch.set_num_threads(run.torch_threads)
    return build_experiment(run)


def finish(run: RunConfig, exp: Any) -> dict[str, Any]:
    """Run ``exp``, export the policy, write ``run.json``; returns the record written."""
    from train.benchmarl_policy import save_benchmarl_policy

    t0 = time.perf_counter()
    exp.run()
    elapsed = time.perf_counter() - t0
    record = {
        "command": {k: _plain(v) for k, v in dataclasses.asdict(run).items()},
        "algorithm": exp.algorithm_name,
        "task": {"name": exp.task.name.lower(), "config": exp.task.config},
        "seed": run.seed,
        "experiment_config": _plain(exp.config.__dict__),
        "algorithm_config": _plain(exp.algorithm_config.__dict__),
        "model_config": _plain(exp.model_config.__dict__),
        "critic_model_config": _plain(exp.critic_model_config.__dict__),
        "frames": int(exp.total_frames),
        "agent_steps": int(exp.total_frames) * len(exp.group_map["agents"]),
        "iterations": int(exp.n_iters_performed),
        "mean_return": float(exp.mean_return),
        "train_s": round(elapsed, 3),
        "benchmarl_folder": str(exp.folder_name),
        "versions": _versions(),
    }
    out = Path(run.out)
    save_benchmarl_policy(exp, out, extra={"seed": run.seed, "frames": record["frames"]})
    write_json(out / "run.json", record)
    return record


def train(run: RunConfig) -> dict[str, Any]:
    """Check, train, export (see the module docstring); returns ``run.json``'s record."""
    return finish(run, prepare(run))


def main(argv: list[str] | None = None) -> int:
    try:
        run = parse_args(argv)
        exp = prepare(run)
    except (ValueError, TypeError, FileNotFoundError, FileExistsError) as e:
        print(f"error: {e}", file=sys.stderr)
        return 2
    rec = finish(run, exp)
    print(f"{rec['algorithm']} on {rec['task']['name']}: {rec['frames']} frames ({rec['agent_steps']} agent-steps, "
          f"{rec['iterations']} iterations) in {rec['train_s'] / 60:.1f} min, mean return {rec['mean_return']:.3f}; "
          f"policy {Path(run.out) / 'policy.json'}; BenchMARL logs {rec['benchmarl_folder']}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
