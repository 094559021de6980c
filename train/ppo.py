"""Parameter-shared PPO (stable-baselines3) on any scenario, with the NCBF shield (default), the
bounding-disc baseline (``--shield circle``) or none.

``python -m train.ppo --out runs/ppo_ncbf --scenario circle_swap --env-options n_agents=4 max_cycles=250
--time-budget-min 10``

The defaults are the recipe that reaches 99% success with zero collisions (100 seeded evaluation episodes
with the shield, ``train.evaluate``) on that command in 10 minutes on a loaded 2-core machine (2.8 M
agent-steps): ``off_goal_penalty=0.1`` (arrived agents wait for the others), linear step-size annealing,
10 epochs per rollout, initial policy std exp(-0.5), a 64x64 tanh MLP, 4 worlds x 256 steps per rollout,
one torch thread.

Every agent of ``--copies`` worlds is one sub-environment of one SB3 VecEnv, so one policy acts for everyone:
by default the worlds are one batched env with the shield inside (:func:`convex_nav.vector_env`,
:class:`train.vector_adapter.BatchedSharedPolicyVecEnv`); ``--vec-env copies`` steps one shielded ParallelEnv
per world instead (:class:`train.vec_env.SharedPolicyVecEnv`; the same samples, slower). The progress bar
counts agent-steps (its rate is agent-steps/s) and TensorBoard logs ``time/agent_steps_per_s`` (this
invocation, updates included) and ``time/rollout_agent_steps_per_s`` (collecting rollouts only). The run folder holds:

* ``policy.json`` + ``policy.pt`` -- the final policy (``python -m train.evaluate --policy ppo:RUN``;
  :func:`agents.policy.save_policy`: the spaces and network settings as JSON, the weights as a torch
  state dict);
* ``config.json`` -- this configuration, the environment spec, package versions, git commit, the
  step counter, wall-clock time and why the run stopped;
* ``checkpoints/step_<N>/`` -- every ``--checkpoint-every`` agent-steps, at a rollout boundary: the
  policy files, ``trainer.pt`` (optimiser state, RNG states, last observation, the VecEnv's arrays)
  and ``trainer.json`` (step counters, episode statistics, how every env copy's current episode began,
  see :meth:`train.vec_env.SharedPolicyVecEnv.state_dict`), then ``meta.json``. Each is written to a
  temporary folder and renamed, so an interrupted run never leaves a half-written checkpoint;
* ``tb/`` -- TensorBoard logs (SB3's rollout/train scalars, plus ``safety/*`` and ``shield/*``).

**Residual policies** (``--residual``): the policy's actions are added to those of the scripted planner
(:class:`agents.navigation.Navigator`, through :class:`agents.navigation.PlannerActions`), clipped to the
action box, so learning starts from the planner's behaviour (SB3 initialises the action head near zero) and
corrects it -- residual policy learning (Silver et al. 2018; Johannink et al. 2019). The saved ``policy.json``
says so and :class:`agents.policy.SB3Policy` adds the planner's actions in any client. Take small steps with it
(``--log-std-init -1.5 --learning-rate 1e-4 --target-kl 0.02``): at the default step size PPO moves the policy
away from the planner rather than past it (the README's learners table: 97 % success on random n = 6 / 4
obstacles after 30 minutes with small steps, 90 % with the default ones, the planner alone 95 %).

**PPO-Lagrangian** (``--cost-limit d --shield none``), the safe-RL baseline shields are compared against:
maximise the return subject to ``E[episode cost per agent] <= d`` (``infos["cost"]``: 1 on every step an
agent is in contact, the Safety-Gymnasium convention). The Lagrangian ``E[R] - lambda (E[C] - d)`` is
maximised in the policy by PPO on the shaped reward ``(r - lambda c) / (1 + lambda)`` (the penalised
advantage of Ray, Achiam and Amodei's PPO-Lagrangian, normalised as theirs; stable-baselines3 has one
value head, so the critic learns the shaped return instead of separate reward and cost values) and
minimised in ``lambda`` by projected dual ascent after every rollout, ``lambda <- max(0, lambda +
lagrangian_lr (mean cost of the episodes finished in the rollout - d))``. ``lambda`` and the unread episode
costs are part of the checkpoints (``--resume`` is exact). ``--shield`` is not switched off for you (with a
shield the cost is almost always 0 and ``lambda`` stays at its start); SB3's ``rollout/ep_rew_mean`` is then
the shaped return, and ``lagrangian/episode_cost`` and ``lagrangian/lambda`` are logged per rollout.

**Guided observations** (``--guidance``): every observation gets the three features of
:class:`agents.navigation.Guidance` -- the direction to the heading point of the agent's shortest path
around the static obstacles, in its body frame, and the remaining path length -- the waypoint input of
navigation policies with a global planner. The saved ``policy.json`` says so, and
:class:`agents.policy.SB3Policy` rebuilds the features in any client (``train.evaluate``).

Nothing this command writes or reads is a pickle: tensors are read with ``torch.load(...,
weights_only=True)`` and the rest is JSON, so a planted or corrupted file is an error, never code
that runs. (SB3's own ``.zip`` format unpickles its ``data`` entry; it is not used.)

``--resume`` continues from the newest checkpoint exactly: same weights, optimiser state, step
counter, environments mid-episode and random streams, so the resumed run computes what the
uninterrupted run would have (bit for bit on the same machine and thread count). On resume the
saved configuration is the default and only the run-length fields (``total_timesteps``,
``time_budget_min``, ``checkpoint_every``, ``keep_checkpoints``, ``progress_bar``, ``tensorboard``,
``verbose``, ``torch_threads``) may change; a newer checkpoint folder without ``meta.json`` (cut off
while written) is skipped, and the command says so. Ctrl-C (or SIGTERM) stops the run; everything up
to the last checkpoint is kept and the run's policy files are that checkpoint's policy.

``--time-budget-min`` stops at the last rollout boundary that fits the wall-clock budget (the next
iteration's duration is estimated from the last one) and saves a checkpoint there. The budget counts the
training time of the whole run: a resumed run gets what the earlier parts left (up to its last checkpoint).
"""

from __future__ import annotations

import argparse
import collections
import dataclasses
import io
import random
import shutil
import signal
import sys
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Literal, cast

import numpy as np

from train.config import (
    EnvSpec,
    check_output,
    checks_deferred,
    cli,
    parse_options,
    read_json,
    shield_info,
    versions,
    write_bytes,
    write_json,
)

__all__ = ["PPOConfig", "TrainResult", "latest_checkpoint", "main", "train"]

RUN_LENGTH_FIELDS = ("total_timesteps", "time_budget_min", "checkpoint_every", "keep_checkpoints", "progress_bar",
                     "tensorboard", "verbose", "torch_threads", "resume")


@dataclass
class PPOConfig:
    """Parameter-shared PPO on a convex_nav scenario (field docstrings are the CLI help)."""

    out: Path = Path("runs/ppo")
    """Run folder: policy.json + policy.pt, config.json, checkpoints/, tb/."""
    scenario: str = "circle_swap"
    """Scenario name (paper_convex, paper_polytope, circle_swap, narrow_gap, random)."""
    env_options: tuple[str, ...] = ()
    """Environment and scenario options as KEY=VALUE (Python literals), e.g. n_agents=4 max_cycles=250."""
    shield: Literal["ncbf", "circle", "none"] = "ncbf"
    """Safety shield applied to every joint action during training: ncbf (exact shapes), circle
    (bounding-disc baseline) or none."""
    shield_options: tuple[str, ...] = ()
    """ShieldConfig fields as KEY=VALUE, e.g. margin=0.1 alpha=1.0."""
    correction_penalty: float = 0.0
    """Reward penalty per unit of shield correction ||u_safe - u_nominal|| (physical units)."""
    off_goal_penalty: float = 0.1
    """Reward penalty per step an agent is not at its goal (so arrived agents wait for the others; see
    train.vec_env)."""
    guidance: bool = False
    """Append the planner's guidance to every observation (agents.navigation.Guidance: the direction to the
    heading point of the shortest path around the obstacles, in the body frame, and the remaining path
    length); the saved policy says so and train.evaluate rebuilds it (batched VecEnv only)."""
    residual: bool = False
    """A residual policy on the scripted planner: the policy's actions are added to those of
    agents.navigation.Navigator (the nominal controller of train.evaluate), clipped to [-1, 1]; an untrained
    policy (output near zero) acts as the planner. The saved policy says so and train.evaluate adds the
    planner's actions again (batched VecEnv only)."""
    cost_limit: float | None = None
    """PPO-Lagrangian (the safe-RL baseline without a shield: pass --shield none yourself, it is not
    implied): with a number d, maximise the return subject to the expected cost per agent and episode
    (infos["cost"], steps in contact) <= d. The reward becomes (r - lambda c) / (1 + lambda) and after
    every rollout lambda <- max(0, lambda + lagrangian_lr (mean episode cost - d)) (batched VecEnv only;
    module docstring)."""
    lagrangian_lr: float = 0.05
    """PPO-Lagrangian: the multiplier's step size per unit of constraint violation."""
    lagrangian_init: float = 0.0
    """PPO-Lagrangian: the multiplier's initial value."""
    copies: int = 4
    """Worlds stepped together in the VecEnv (sub-environments = copies x agents)."""
    vec_env: Literal["batched", "copies"] = "batched"
    """batched: all worlds in one convex_nav.vector_env, the shield inside (train.vector_adapter); copies: one
    shielded ParallelEnv per world (train.vec_env.SharedPolicyVecEnv, the same slots bit for bit, slower)."""
    total_timesteps: int = 3_000_000
    """Agent-steps to train for in total (counting every agent of every copy)."""
    time_budget_min: float | None = None
    """Wall-clock training budget in minutes, counted over the run including resumed parts (stops at the
    last rollout boundary that fits)."""
    seed: int = 0
    """Seed of the model, the action sampling and the environments."""
    resume: bool = False
    """Continue the run in --out from its newest checkpoint."""
    checkpoint_every: int = 100_000
    """Agent-steps between checkpoints (taken at the next rollout boundary)."""
    keep_checkpoints: int = 3
    """Checkpoints kept (the oldest are deleted); 0 keeps all."""
    n_steps: int = 256
    """Steps per sub-environment per rollout (a rollout has n_steps x copies x agents samples)."""
    batch_size: int = 1024
    """Minibatch size of the PPO update."""
    n_epochs: int = 10
    """Passes over each rollout."""
    learning_rate: float = 3e-4
    """Adam step size."""
    anneal_lr: bool = True
    """Decay the step size linearly to 0 over the run: over total_timesteps (so a resume that raises
    total_timesteps changes the schedule), or over the time budget if that is used up first (then a
    resumed run depends on wall-clock time and is not bit-exact)."""
    gamma: float = 0.99
    """Discount factor."""
    gae_lambda: float = 0.95
    """GAE lambda."""
    clip_range: float = 0.2
    """PPO clipping parameter."""
    ent_coef: float = 0.0
    """Entropy bonus."""
    vf_coef: float = 0.5
    """Value loss weight."""
    max_grad_norm: float = 0.5
    """Gradient clipping norm."""
    target_kl: float | None = None
    """Stop an update early when the KL divergence exceeds this."""
    net_arch: tuple[int, ...] = (64, 64)
    """Hidden layer sizes of the (separate) policy and value MLPs."""
    log_std_init: float = -0.5
    """Initial log standard deviation of the Gaussian policy."""
    torch_threads: int = 1
    """torch intra-op threads (1 leaves the other core to the environment work of other jobs)."""
    progress_bar: bool = True
    """Show a progress bar (tqdm)."""
    tensorboard: bool = True
    """Write TensorBoard logs to OUT/tb."""
    verbose: int = 0
    """SB3 verbosity (0 quiet, 1 prints the rollout/train tables)."""

    def __post_init__(self) -> None:
        if checks_deferred():
            return
        self.out = Path(self.out)
        self.env_options = tuple(self.env_options)
        self.shield_options = tuple(self.shield_options)
        self.net_arch = tuple(int(h) for h in self.net_arch)
        for name in ("copies", "total_timesteps", "checkpoint_every", "n_steps", "batch_size", "n_epochs",
                     "torch_threads"):
            v = getattr(self, name)
            if isinstance(v, bool) or not isinstance(v, (int, np.integer)) or v < 1:
                raise ValueError(f"{name}: must be an integer >= 1, got {v!r}")
        if isinstance(self.keep_checkpoints, bool) or not isinstance(self.keep_checkpoints, int) or self.keep_checkpoints < 0:
            raise ValueError(f"keep_checkpoints: must be >= 0, got {self.keep_checkpoints!r}")
        if self.time_budget_min is not None and not (np.isfinite(self.time_budget_min) and self.time_budget_min > 0):
            raise ValueError(f"time_budget_min: must be > 0, got {self.time_budget_min!r}")
        if self.guidance and self.vec_env != "batched":
            raise ValueError("guidance: the guided observations come from the batched VecEnv (--vec-env batched)")
        if self.residual and self.vec_env != "batched":
            raise ValueError("residual: the residual policy runs on the batched VecEnv (--vec-env batched)")
        if self.cost_limit is not None and self.vec_env != "batched":
            raise ValueError("cost_limit: PPO-Lagrangian runs on the batched VecEnv (--vec-env batched)")
        if self.cost_limit is not None and not (np.isfinite(self.cost_limit) and self.cost_limit >= 0):
            raise ValueError(f"cost_limit: must be a finite number >= 0 or None, got {self.cost_limit!r}")
        for name, low, high, closed in (("correction_penalty", 0.0, np.inf, True), ("off_goal_penalty", 0.0, np.inf, True),
                                        ("lagrangian_lr", 0.0, np.inf, True), ("lagrangian_init", 0.0, np.inf, True),
                                        ("learning_rate", 0.0, np.inf, False), ("gamma", 0.0, 1.0, False),
                                        ("gae_lambda", 0.0, 1.0, True), ("clip_range", 0.0, np.inf, False),
                                        ("ent_coef", 0.0, np.inf, True), ("vf_coef", 0.0, np.inf, True),
                                        ("max_grad_norm", 0.0, np.inf, False)):
            v = getattr(self, name)
            ok = (not isinstance(v, bool) and isinstance(v, (int, float, np.integer, np.floating)) and np.isfinite(v)
                  and (v >= low if closed else v > low) and v <= high)
            if not ok:
                raise ValueError(f"{name}: must be a finite number {'>=' if closed else '>'} {low:g}"
                                 f"{f' and <= {high:g}' if np.isfinite(high) else ''}, got {v!r}")
        if self.target_kl is not None and not (np.isfinite(self.target_kl) and self.target_kl > 0):
            raise ValueError(f"target_kl: must be a finite number > 0 or None, got {self.target_kl!r}")
        if not np.isfinite(self.log_std_init):
            raise ValueError(f"log_std_init: must be finite, got {self.log_std_init!r}")
        if not self.net_arch or any(h < 1 for h in self.net_arch):
            raise ValueError(f"net_arch: hidden layer sizes must be integers >= 1, got {self.net_arch!r}")

    @property
    def env_spec(self) -> EnvSpec:
        """The environment the policy trains in (validated on access)."""
        return EnvSpec(self.scenario, parse_options(self.env_options), self.shield, parse_options(self.shield_options))

    def to_dict(self) -> dict[str, Any]:
        d = dataclasses.asdict(self)
        d["out"] = str(self.out)
        return d

    @classmethod
    def from_dict(cls, d: dict[str, Any]) -> PPOConfig:
        if not isinstance(d, dict):
            raise ValueError(f"config: expected a JSON object, got {type(d).__name__}")  # noqa: TRY004
        names = {f.name for f in dataclasses.fields(cls)}
        unknown = sorted(set(d) - names)
        if unknown:
            raise ValueError(f"config: unknown field(s) {', '.join(unknown)}")
        return cls(**{k: (tuple(v) if isinstance(v, list) else v) for k, v in d.items()})  # type: ignore[arg-type]

    @classmethod
    def from_run(cls, folder: Path, **changes: Any) -> PPOConfig:
        """The configuration saved in ``folder/config.json``, with ``out = folder`` (the run may have moved)
        and ``changes`` (``FileNotFoundError`` if there is none, ``ValueError`` naming the file if it is
        not one)."""
        path = Path(folder) / "config.json"
        if not path.is_file():
            raise FileNotFoundError(f"--resume: {path} not found (is --out the folder of an earlier run?)")
        doc = read_json(path, "--resume")
        try:
            return cls.from_dict({**doc["config"], "out": str(folder), **changes})
        except (KeyError, TypeError, ValueError) as e:
            raise ValueError(f"--resume: {path} is not a train.ppo run configuration ({type(e).__name__}: {e})") from None


@dataclass
class TrainResult:
    """What one call of :func:`train` did."""

    out: Path
    num_timesteps: int
    stop_reason: str  # "total_timesteps", "time_budget", "interrupted"
    elapsed_s: float
    checkpoint: Path | None


# ---- checkpoints ---------------------------------------------------------------------------------

TRAINER_FORMAT = "convex_nav/ppo-trainer/1"


def _step_dirs(out: Path) -> list[tuple[int, Path]]:
    root = out / "checkpoints"
    if not root.is_dir():
        return []
    return sorted((int(p.name[5:]), p) for p in root.iterdir()
                  if p.is_dir() and not p.is_symlink() and p.name.startswith("step_") and p.name[5:].isdigit())


def _checkpoint_dirs(out: Path) -> list[tuple[int, Path]]:
    """The complete checkpoints (with ``meta.json``, written last), oldest first."""
    return [(k, p) for k, p in _step_dirs(out) if (p / "meta.json").is_file()]


def latest_checkpoint(out: str | Path) -> Path:
    """The newest complete checkpoint of run ``out`` (``FileNotFoundError`` if there is none)."""
    found = _checkpoint_dirs(Path(out))
    if not found:
        raise FileNotFoundError(f"--resume: no checkpoint in {Path(out) / 'checkpoints'} (nothing to resume; "
                                "start a new run without --resume)")
    return found[-1][1]


def _resume_point(out: Path) -> Path:
    """:func:`latest_checkpoint`, saying on stderr which newer, incomplete checkpoint folders it skips."""
    ck = latest_checkpoint(out)
    skipped = [p.name for k, p in _step_dirs(out) if k > int(ck.name[5:]) and not (p / "meta.json").is_file()]
    if skipped:
        print(f"--resume: skipping {', '.join(skipped)} (no meta.json: cut off while written); resuming from "
              f"{ck.name}", file=sys.stderr)
    return ck


def _rng_state() -> tuple[dict[str, Any], dict[str, Any]]:
    """The torch / numpy / python global RNG states as (JSON, tensors)."""
    import torch

    name, key, pos, has_gauss, cached = np.random.get_state()
    version, internal, gauss_next = random.getstate()
    meta = {"numpy": {"name": name, "pos": int(pos), "has_gauss": int(has_gauss), "cached_gaussian": float(cached)},
            "python": {"version": version, "state": list(internal), "gauss_next": gauss_next}}
    return meta, {"torch": torch.get_rng_state(), "numpy_key": torch.from_numpy(key.astype(np.int64))}


def _set_rng_state(meta: dict[str, Any], tensors: dict[str, Any]) -> None:
    import torch

    torch.set_rng_state(tensors["torch"])
    n = meta["numpy"]
    np.random.set_state((n["name"], tensors["numpy_key"].numpy().astype(np.uint32), n["pos"], n["has_gauss"],
                         n["cached_gaussian"]))
    p = meta["python"]
    random.setstate((p["version"], tuple(p["state"]), p["gauss_next"]))


def _torch_bytes(obj: Any) -> bytes:
    import torch

    buf = io.BytesIO()
    torch.save(obj, buf)
    return buf.getvalue()


def _save_policy(model: Any, folder: Path, cfg: PPOConfig) -> None:
    from agents.policy import save_policy

    extra: dict[str, Any] = {"algo": "PPO", "env": cfg.env_spec.to_dict(), "num_timesteps": int(model.num_timesteps)}
    vec = model.get_env()
    if getattr(vec, "guidance", None) is not None:
        extra["guidance"] = {"scale": vec.guidance.scale}
    if getattr(vec, "planner", None) is not None:
        extra["residual"] = {"planner": "Navigator"}
    save_policy(folder, model.policy, _policy_kwargs_json(cfg), extra)


def _write_checkpoint(model: Any, cfg: PPOConfig, elapsed_s: float) -> Path:
    import torch

    out = cfg.out
    step = int(model.num_timesteps)
    root = out / "checkpoints"
    final = root / f"step_{step:012d}"
    if (final / "meta.json").is_file():
        return final
    root.mkdir(parents=True, exist_ok=True)
    tmp = root / f".tmp_step_{step:012d}_{time.time_ns()}"
    tmp.mkdir()
    _save_policy(model, tmp, cfg)
    vec_meta, vec_arrays = model.get_env().state_dict()
    rng_meta, rng_tensors = _rng_state()
    tensors = {"optimizer": model.policy.optimizer.state_dict(), "rng": rng_tensors,
               "last_obs": torch.from_numpy(np.array(model._last_obs)),
               "last_episode_starts": torch.from_numpy(np.array(model._last_episode_starts)),
               "vec_env": {k: torch.from_numpy(np.ascontiguousarray(v)) for k, v in vec_arrays.items()}}
    write_bytes(tmp / "trainer.pt", _torch_bytes(tensors))
    write_json(tmp / "trainer.json", {
        "format": TRAINER_FORMAT, "num_timesteps": step, "n_updates": int(model._n_updates),
        "episode_num": int(model._episode_num), "progress_remaining": float(model._current_progress_remaining),
        "ep_info_buffer": list(model.ep_info_buffer or []),
        "ep_success_buffer": [bool(x) for x in (model.ep_success_buffer or [])], "rng": rng_meta, "vec_env": vec_meta})
    write_json(tmp / "meta.json", {"num_timesteps": step, "elapsed_s": elapsed_s, "time": time.time()})
    if final.exists():
        shutil.rmtree(final)
    tmp.rename(final)
    if cfg.keep_checkpoints:
        for _, old in _checkpoint_dirs(out)[: -cfg.keep_checkpoints]:
            shutil.rmtree(old, ignore_errors=True)
    return final


def _load_checkpoint(ck: Path, cfg: PPOConfig, vec: Any) -> tuple[Any, dict[str, Any]]:
    """A model continuing checkpoint ``ck`` exactly (weights, optimiser, counters, the envs replayed to
    where they were); nothing is unpickled. Returns (model, state with ``meta`` and the RNG states)."""
    import torch

    if not (ck / "trainer.json").is_file() and (ck / "state.pkl").exists():
        raise ValueError(f"--resume: checkpoint {ck} was written by an older train.ppo as pickles (state.pkl, "
                         "model.zip), which are not loaded since unpickling runs any code a file holds; start a "
                         "new --out")
    try:
        meta = read_json(ck / "meta.json", "--resume")
        trainer = read_json(ck / "trainer.json", "--resume")
        if not isinstance(trainer, dict) or trainer.get("format") != TRAINER_FORMAT:
            raise ValueError(f"trainer.json: format {TRAINER_FORMAT!r} expected")
        tensors = torch.load(ck / "trainer.pt", map_location="cpu", weights_only=True)
        weights = torch.load(ck / "policy.pt", map_location="cpu", weights_only=True)
        model = _new_model(cfg, vec)
        model.policy.load_state_dict(weights, strict=True)
        model.policy.optimizer.load_state_dict(tensors["optimizer"])
        obs = vec.load_state_dict(trainer["vec_env"], {k: v.numpy() for k, v in tensors["vec_env"].items()})
        last_obs = tensors["last_obs"].numpy()
    except Exception as e:
        raise ValueError(f"--resume: checkpoint {ck} is unreadable ({type(e).__name__}: {e}); delete it to resume "
                         "from the one before") from e
    if obs.shape != last_obs.shape or not np.array_equal(obs, last_obs):
        raise ValueError(f"--resume: replaying the environments of checkpoint {ck} does not reproduce their saved "
                         "observations (another version of the environment or shield?); start a new --out")
    model._last_obs = last_obs
    model._last_episode_starts = tensors["last_episode_starts"].numpy()
    model.num_timesteps = int(trainer["num_timesteps"])
    model._n_updates = int(trainer["n_updates"])
    model._episode_num = int(trainer["episode_num"])
    model._current_progress_remaining = float(trainer["progress_remaining"])
    model.ep_info_buffer = collections.deque(trainer["ep_info_buffer"], maxlen=model._stats_window_size)
    model.ep_success_buffer = collections.deque(trainer["ep_success_buffer"], maxlen=model._stats_window_size)
    if model.num_timesteps != int(meta["num_timesteps"]):
        raise ValueError(f"--resume: checkpoint {ck} is inconsistent (trainer at step {model.num_timesteps}, "
                         f"meta.json says {meta['num_timesteps']})")
    return model, {"meta": meta, "rng": (trainer["rng"], tensors["rng"])}


# ---- the callback: checkpoints, budget, progress bar, safety scalars ------------------------------

def _make_callback(cfg: PPOConfig, t_start: float, elapsed_before: float) -> Any:
    from stable_baselines3.common.callbacks import BaseCallback

    class _Run(BaseCallback):
        def __init__(self) -> None:
            super().__init__(verbose=0)
            self.stop_reason: str | None = None
            self.last_checkpoint: Path | None = None
            self._stop_now = False
            self._iter_t: float | None = None
            self._iter_dt = 0.0
            self._bar: Any = None
            self._stats = np.zeros(4)  # steps, interventions, correction, collision events at episode ends
            self._run_steps = 0  # agent-steps taken by this invocation
            self._episodes = 0

        def _on_training_start(self) -> None:
            self.next_checkpoint = (self.model.num_timesteps // cfg.checkpoint_every + 1) * cfg.checkpoint_every
            if cfg.progress_bar:
                from tqdm.auto import tqdm

                self._bar = tqdm(total=cfg.total_timesteps, initial=self.model.num_timesteps, unit="agent-step",
                                 unit_scale=True, dynamic_ncols=True, desc=f"ppo {cfg.scenario}/{cfg.shield}")

        def elapsed(self) -> float:
            return elapsed_before + time.perf_counter() - t_start

        def _on_rollout_start(self) -> None:
            now = time.perf_counter()
            if self._iter_t is not None:
                self._iter_dt = now - self._iter_t
            self._iter_t = now
            steps = self.model.num_timesteps
            over_budget = (cfg.time_budget_min is not None
                           and self.elapsed() + self._iter_dt > 60.0 * cfg.time_budget_min)
            if over_budget:
                self.stop_reason = "time_budget"
                self._stop_now = True
            if steps >= self.next_checkpoint or (over_budget and steps > 0):
                self.last_checkpoint = _write_checkpoint(self.model, cfg, self.elapsed())
                self.next_checkpoint = (steps // cfg.checkpoint_every + 1) * cfg.checkpoint_every
            if self._bar is not None:
                buf = self.model.ep_success_buffer
                post = {"success": f"{np.mean(buf):.2f}" if buf else "-"}
                if cfg.time_budget_min is not None:
                    post["min"] = f"{self.elapsed() / 60:.1f}/{cfg.time_budget_min:g}"
                self._bar.set_postfix(post, refresh=False)

        def _on_step(self) -> bool:
            if self._stop_now:
                return False
            infos = self.locals["infos"]
            dones = self.locals["dones"]
            s = self._stats
            s[0] += len(infos)
            for info, done in zip(infos, dones):
                if shield_info(info, "correction") is not None:
                    s[1] += bool(shield_info(info, "intervened"))
                    s[2] += float(shield_info(info, "correction"))
                if done:
                    s[3] += info.get("collisions", 0)
                    self._episodes += 1
            if self._bar is not None:
                self._bar.update(len(infos))
            return True

        def _on_rollout_end(self) -> None:
            s = self._stats
            if s[0]:
                self.logger.record("shield/intervention_rate", s[1] / s[0])
                self.logger.record("shield/mean_correction", s[2] / s[0])
            if self._episodes:
                self.logger.record("safety/collisions_per_agent_episode", s[3] / self._episodes)
            self.logger.record("time/wall_clock_min", self.elapsed() / 60.0)
            if cfg.cost_limit is not None:  # PPO-Lagrangian: dual ascent on the multiplier
                vec = self.model.get_env()
                costs = vec.episode_costs
                if costs:
                    mean_cost = float(np.mean(costs))
                    vec.cost_weight = max(0.0, vec.cost_weight + cfg.lagrangian_lr * (mean_cost - cfg.cost_limit))
                    self.logger.record("lagrangian/episode_cost", mean_cost)
                    vec.episode_costs = []
                self.logger.record("lagrangian/lambda", vec.cost_weight)
            now = time.perf_counter()
            self._run_steps += int(s[0])
            self.logger.record("time/agent_steps_per_s", self._run_steps / max(now - t_start, 1e-9))  # updates included
            if self._iter_t is not None:  # collecting the rollout only: environment, shield and policy
                self.logger.record("time/rollout_agent_steps_per_s", s[0] / max(now - self._iter_t, 1e-9))
            self._stats[:] = 0.0
            self._episodes = 0

        def _on_training_end(self) -> None:
            if self._bar is not None:
                self._bar.close()

    return _Run()


# ---- training ------------------------------------------------------------------------------------

def _check_resume_config(saved: PPOConfig, cfg: PPOConfig) -> None:
    a, b = saved.to_dict(), cfg.to_dict()
    changed = [k for k in a if k not in RUN_LENGTH_FIELDS and k != "out" and a[k] != b[k]]
    if changed:
        raise ValueError(f"--resume: cannot change {', '.join(changed)} of an existing run "
                         f"(saved: {', '.join(f'{k}={a[k]!r}' for k in changed)}); start a new --out instead")


def _budget_ppo() -> type:
    """SB3's PPO whose progress (for the learning-rate schedule) is the larger of steps / total and
    elapsed / time budget."""
    from stable_baselines3 import PPO

    class BudgetPPO(PPO):
        time_budget_s: float | None = None
        elapsed_fn: Any = None

        def _update_current_progress_remaining(self, num_timesteps: int, total_timesteps: int) -> None:
            super()._update_current_progress_remaining(num_timesteps, total_timesteps)
            if self.time_budget_s and self.elapsed_fn is not None:
                by_time = 1.0 - self.elapsed_fn() / self.time_budget_s
                self._current_progress_remaining = max(0.0, min(self._current_progress_remaining, by_time))

    return BudgetPPO


def _learning_rate(cfg: PPOConfig) -> Any:
    if not cfg.anneal_lr:
        return cfg.learning_rate
    lr0 = cfg.learning_rate
    return lambda progress_remaining: lr0 * progress_remaining


def _policy_kwargs_json(cfg: PPOConfig) -> dict[str, Any]:
    """SB3 policy_kwargs in JSON form (saved beside the weights; see agents.policy.policy_kwargs_from_json)."""
    arch = list(cfg.net_arch)
    return {"net_arch": {"pi": arch, "vf": list(arch)}, "activation_fn": "Tanh", "log_std_init": cfg.log_std_init}


def _new_model(cfg: PPOConfig, vec: Any) -> Any:
    """The (untrained) PPO model of ``cfg`` on ``vec``; a resume then loads a checkpoint's state into it."""
    from agents.policy import policy_kwargs_from_json

    return _budget_ppo()(
        "MlpPolicy", vec, learning_rate=_learning_rate(cfg), n_steps=cfg.n_steps, batch_size=cfg.batch_size,
        n_epochs=cfg.n_epochs, gamma=cfg.gamma, gae_lambda=cfg.gae_lambda, clip_range=cfg.clip_range,
        ent_coef=cfg.ent_coef, vf_coef=cfg.vf_coef, max_grad_norm=cfg.max_grad_norm, target_kl=cfg.target_kl,
        policy_kwargs=policy_kwargs_from_json(_policy_kwargs_json(cfg)), seed=cfg.seed, device="cpu",
        tensorboard_log=str(cfg.out / "tb") if cfg.tensorboard else None, verbose=cfg.verbose)


def _make_vec_env(cfg: PPOConfig, spec: EnvSpec) -> Any:
    """The training VecEnv: ``copies`` worlds of one batched env (default), or one ParallelEnv per copy."""
    if cfg.vec_env == "batched":
        from train.vector_adapter import BatchedSharedPolicyVecEnv

        vec = BatchedSharedPolicyVecEnv(spec.make_vector(cfg.copies), correction_penalty=cfg.correction_penalty,
                                        off_goal_penalty=cfg.off_goal_penalty, guidance=cfg.guidance,
                                        residual=cfg.residual)
        if cfg.cost_limit is not None:
            vec.cost_weight = cfg.lagrangian_init
        return vec
    from train.vec_env import SharedPolicyVecEnv

    return SharedPolicyVecEnv([spec.make] * cfg.copies, correction_penalty=cfg.correction_penalty,
                              off_goal_penalty=cfg.off_goal_penalty)


def train(cfg: PPOConfig) -> TrainResult:
    """Train (or, with ``cfg.resume``, continue) a run; see the module docstring."""
    import torch


    out = cfg.out
    spec = cfg.env_spec  # validates scenario, shield and options before any work
    torch.set_num_threads(cfg.torch_threads)
    cfg_path = out / "config.json"
    for name in ("config.json", "policy.json", "policy.pt"):
        check_output(out / name, overwrite=True, what="out")
    elapsed_before = 0.0
    history: list[Any] = []
    vec = _make_vec_env(cfg, spec)
    if cfg.resume:
        _check_resume_config(PPOConfig.from_run(out), cfg)
        history = list(read_json(cfg_path, "--resume").get("history", []))
        model, state = _load_checkpoint(_resume_point(out), cfg, vec)
        elapsed_before = float(state["meta"].get("elapsed_s", 0.0))
        _set_rng_state(*state["rng"])  # after building the model, which seeds the global generators
    else:
        if _step_dirs(out) or any((out / f).exists() for f in ("config.json", "policy.json", "model.zip")):
            raise FileExistsError(f"--out {out} already holds a run; pass --resume to continue it or choose a new --out")
        if cfg.n_steps * cfg.copies * len(vec.agents) < cfg.batch_size:
            raise ValueError(f"batch_size {cfg.batch_size} exceeds the rollout size "
                             f"(n_steps x copies x agents); lower it or raise n_steps / copies")
        model = _new_model(cfg, vec)
    out.mkdir(parents=True, exist_ok=True)
    record: dict[str, Any] = {"config": cfg.to_dict(), "env": spec.to_dict(), "versions": versions(),
                              "observation_space": str(model.observation_space), "action_space": str(model.action_space),
                              "n_envs": model.n_envs, "status": "running", "num_timesteps": int(model.num_timesteps),
                              "history": history}
    write_json(cfg_path, record)

    t_start = time.perf_counter()
    callback = _make_callback(cfg, t_start, elapsed_before)
    model.time_budget_s = None if cfg.time_budget_min is None else 60.0 * cfg.time_budget_min
    model.elapsed_fn = callback.elapsed
    stop_reason = "total_timesteps"
    ck: Path | None
    previous_handler = signal.getsignal(signal.SIGTERM)

    def _sigterm(signum: int, frame: Any) -> None:
        raise KeyboardInterrupt

    if previous_handler in (signal.SIG_DFL, None):
        try:
            signal.signal(signal.SIGTERM, _sigterm)
        except ValueError:  # not in the main thread
            previous_handler = None
    try:
        remaining = max(cfg.total_timesteps - int(model.num_timesteps), 0)
        if remaining:
            model.learn(remaining, callback=callback, reset_num_timesteps=not cfg.resume, tb_log_name="ppo",
                        progress_bar=False)
        if callback.stop_reason == "time_budget":
            stop_reason = "time_budget"
            ck = callback.last_checkpoint
        else:
            ck = _write_checkpoint(model, cfg, callback.elapsed())
    except KeyboardInterrupt:
        stop_reason = "interrupted"
        found = _checkpoint_dirs(out)
        ck = found[-1][1] if found else None
        if callback._bar is not None:
            callback._bar.close()
    finally:
        if previous_handler in (signal.SIG_DFL, None):
            try:
                signal.signal(signal.SIGTERM, signal.SIG_DFL)
            except ValueError:
                pass
    if ck is not None:
        for name in ("policy.pt", "policy.json"):  # the run's policy is its last checkpoint's
            write_bytes(out / name, (ck / name).read_bytes())
        meta = read_json(ck / "meta.json", "checkpoint")
        steps, elapsed = int(meta["num_timesteps"]), float(meta["elapsed_s"])
    else:
        steps, elapsed = 0, callback.elapsed()
    record.update(status=stop_reason, num_timesteps=steps, elapsed_s=elapsed,
                  checkpoint=None if ck is None else str(ck))
    record.setdefault("history", []).append({"stop_reason": stop_reason, "num_timesteps": steps,
                                             "elapsed_s": elapsed, "resumed": cfg.resume,
                                             "invocation_s": time.perf_counter() - t_start})
    write_json(cfg_path, record)
    return TrainResult(out, steps, stop_reason, elapsed, ck)


def _parse(argv: list[str] | None) -> PPOConfig:
    argv = list(sys.argv[1:] if argv is None else argv)
    pre = argparse.ArgumentParser(add_help=False)
    pre.add_argument("--out", type=Path, default=PPOConfig.out)
    pre.add_argument("--resume", action="store_true")
    known, _ = pre.parse_known_args(argv)
    default = None
    if known.resume and "-h" not in argv and "--help" not in argv:
        default = PPOConfig.from_run(known.out)
    return cast(PPOConfig, cli(PPOConfig, argv, __doc__, default=default))


def main(argv: list[str] | None = None) -> int:
    try:
        cfg = _parse(argv)
        res = train(cfg)
    except (ValueError, FileNotFoundError, FileExistsError) as e:
        print(f"error: {e}", file=sys.stderr)
        return 2
    where = f"; checkpoint {res.checkpoint}" if res.checkpoint else ""
    print(f"{res.stop_reason}: {res.num_timesteps} agent-steps in {res.elapsed_s / 60:.1f} min{where}; "
          f"policy {res.out / 'policy.json'}")
    if res.stop_reason == "interrupted":
        print(f"resume with: python -m train.ppo --out {res.out} --resume")
        return 130
    return 0


if __name__ == "__main__":
    sys.exit(main())
