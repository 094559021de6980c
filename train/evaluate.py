"""Seeded evaluation of policies under shields: a table, JSON and CSV, and the paper's plots.

``python -m train.evaluate --scenario circle_swap --env-options n_agents=4 --policy nominal ppo:runs/ppo
--shield none ncbf --episodes 100 --seed 0 --json out/eval.json``

Every (policy, shield) combination runs the same ``--episodes`` episodes (episode ``e`` resets the env
and the policy with seed ``seed + e``); the table prints the combinations side by side. Definitions:

* a **collision event** is a pair of bodies (agent-agent or agent-obstacle) going from separated to
  intersecting between two consecutive steps (touching counts) -- the env's definition, counted per
  pair here (``collision_events``) and per agent by the env (``agent_collision_events`` = the sum of
  ``infos[a]["collisions"]``, where an agent-agent event counts for both agents);
* **safe** episode: zero collision events; **finish**: every agent at its goal at once before
  truncation (the env terminates), collisions allowed; **success**: finish and safe;
* per agent (the rates of GCBF+, Zhang et al. 2024, averaged over agents and episodes): **safety rate**,
  the agent never collided (no collision event of its own); **reach rate**, the agent is at its goal at the
  end of the episode; **agent success rate**, both; **time to goal**, the steps until an agent first
  reached its goal (``dt`` times it in seconds), over the agents that did.

Keys of each result: ``scenario``, ``env_options``, ``policy``, ``shield``, ``episodes``, ``seed``,
``collision_events``, ``agent_collision_events``, ``episodes_with_collision``, ``safe_rate``,
``finish_rate``, ``success_rate``, ``mean_return`` (undiscounted, averaged over agents and episodes),
``mean_length`` (steps), ``safety_rate``, ``reach_rate``, ``agent_success_rate``, ``time_to_goal_s`` (mean over the agents that
reached their goal; ``null`` if none did), ``intervention_rate`` (fraction of agent-steps the shield changed the
action), ``mean_correction`` (mean ``||u_safe - u_nominal||`` per agent-step, physical units),
``min_h`` (smallest squared distance over all pairs and steps, 0 in contact), ``fallbacks`` (steps
on which a solver failed and agents of the failing group got their stop input; every step counts, the
final one included), ``shield_step_ms_p50`` / ``_p99`` (one ``certify`` call;
``null`` without a shield). ``--json`` writes one object for one combination, else a list; ``--csv``
(default: beside the JSON) one row per combination.

``--plots DIR`` writes, for episode 0 of each combination, the smallest pairwise h over time of all
combinations in one figure (log y, margin line; like the paper's Fig. 5), the per-pair h of each
combination, and trajectory snapshots (like Fig. 1); ``--animate`` adds a GIF per combination.

Unknown scenarios, shields, options or policies, unreadable or mismatched models, and output paths
that cannot be written fail before any episode runs, with one ``error:`` line. Outputs are written
atomically, never through a symbolic link, and an existing file is replaced only with ``--overwrite``.

``ppo:PATH`` loads the policy files ``train.ppo`` writes (``policy.json`` + ``policy.pt``: JSON and
tensors, nothing is unpickled). A stable-baselines3 ``.zip`` needs ``--trust``: SB3 unpickles its
``data`` entry, which runs any code a crafted file holds.
"""

from __future__ import annotations

import csv
import dataclasses
import io
import json
import os
import sys
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

from train.config import (
    EnvSpec,
    check_output,
    checks_deferred,
    cli,
    format_options,
    parse_options,
    read_json,
    shield_info,
    write_bytes,
    write_json,
)

__all__ = ["KEYS", "POLICY_NAMES", "EpisodeRecord", "EvalConfig", "PairCheck", "evaluate", "main", "make_policy", "run"]

KEYS = ("scenario", "env_options", "policy", "shield", "episodes", "seed", "collision_events", "agent_collision_events",
        "episodes_with_collision", "safe_rate", "finish_rate", "success_rate", "safety_rate", "reach_rate",
        "agent_success_rate", "time_to_goal_s", "mean_return", "mean_length", "intervention_rate", "mean_correction", "min_h", "fallbacks", "shield_step_ms_p50", "shield_step_ms_p99")


@dataclass
class EvalConfig:
    """Seeded evaluation of policies under shields (field docstrings are the CLI help)."""

    scenario: str
    """Scenario name (paper_convex, paper_polytope, circle_swap, narrow_gap, random)."""
    policy: tuple[str, ...] = ("nominal",)
    """Policies: nominal (agents.navigation.Navigator: paths around the obstacles), proportional (the paper's
    P control / polar CLF, straight at the goal), straight (straight line through everyone), random,
    ppo:PATH (a train.ppo run or checkpoint folder, or its policy.json; an SB3 .zip needs --trust).
    Several run side by side."""
    shield: tuple[str, ...] = ("ncbf",)
    """Shields: none, ncbf, circle (bounding-disc baseline). Several run side by side."""
    episodes: int = 100
    """Episodes per combination (episode e uses seed + e)."""
    seed: int = 0
    """Seed of episode 0."""
    env_options: tuple[str, ...] | None = None
    """Env/scenario options as KEY=VALUE; default: those a ppo:RUN policy was trained with (same
    scenario), else none."""
    shield_options: tuple[str, ...] = ()
    """ShieldConfig fields as KEY=VALUE for the ncbf / circle shields (an error with --shield none alone);
    deadlock=False turns the shields' deadlock resolution off (shields.deadlock; on by default)."""
    json: Path | None = None
    """Write the results as JSON here."""
    csv: Path | None = None
    """Write the results as CSV here (default: the JSON path with .csv)."""
    plots: Path | None = None
    """Folder for the min-h plot, per-combination pairwise-h plots and trajectory snapshots (episode 0)."""
    animate: bool = False
    """Also write a GIF of episode 0 per combination (needs --plots)."""
    overwrite: bool = False
    """Replace existing output files (--json, --csv, the plots); without it an existing one is an error."""
    trust: bool = False
    """Allow ppo:FILE.zip (a stable-baselines3 zip): loading one unpickles its data entry, which can run
    arbitrary code. Only for files you made or trust; train.ppo's policy.json + policy.pt need no trust."""
    progress_bar: bool = True
    """Show a progress bar over all episodes."""
    torch_threads: int = 1
    """torch intra-op threads for ppo policies (1: a batch of a few observations gains nothing from more,
    and spinning threads slow a busy machine down by orders of magnitude)."""

    def __post_init__(self) -> None:
        if checks_deferred():
            return
        self.policy = tuple(self.policy)
        self.shield = tuple(self.shield)
        for name, low in (("episodes", 1), ("seed", 0), ("torch_threads", 1)):
            v = getattr(self, name)
            if isinstance(v, bool) or not isinstance(v, int) or v < low:
                raise ValueError(f"{name}: must be an integer >= {low}, got {v!r}")
        if not self.policy or not self.shield:
            raise ValueError("policy / shield: give at least one of each")
        if self.animate and self.plots is None:
            raise ValueError("animate: --animate writes into the --plots folder; give --plots DIR")
        if self.shield_options and all(s == "none" for s in self.shield):
            raise ValueError("shield_options: --shield none takes no options (they apply to ncbf / circle)")

    @property
    def csv_path(self) -> Path | None:
        """Where the CSV goes: ``csv``, else the JSON path with ``.csv``, else nowhere."""
        if self.csv is not None:
            return Path(self.csv)
        return None if self.json is None else Path(self.json).with_suffix(".csv")

    def outputs(self) -> list[tuple[Path, str]]:
        """Every file the run will write, with the option it comes from."""
        files = []
        if self.json is not None:
            files.append((Path(self.json), "json"))
        if self.csv_path is not None:
            files.append((self.csv_path, "csv"))
        if self.plots is not None:
            folder = Path(self.plots)
            files.append((folder / "min_h.png", "plots"))
            for shield in self.shield:
                for name in self.policy:
                    tag = _file_tag(f"{name}/{shield}")
                    files += [(folder / f"pairwise_h_{tag}.png", "plots"), (folder / f"snapshots_{tag}.png", "plots")]
                    if self.animate:
                        files.append((folder / f"episode_{tag}.gif", "plots"))
        return files

    def check_outputs(self) -> None:
        """``ValueError`` unless every output can be written (see :func:`train.config.check_output`)."""
        seen: dict[Path, str] = {}
        for path, what in self.outputs():
            key = Path(os.path.abspath(path))
            if key in seen:
                raise ValueError(f"{what}: {path} is also the {seen[key]} output; give distinct paths")
            seen[key] = what
            check_output(path, self.overwrite, what)


class PairCheck:
    """Exact h of every agent-agent and agent-obstacle pair of an env's world (one batched call)."""

    def __init__(self, raw_env: Any):
        from convex_nav.distance import DistanceBatch

        w = raw_env.world
        n, m = len(w.agents), len(w.obstacles)
        self.raw, self.n = raw_env, n
        self._obstacles = w.obstacles
        self.batch = DistanceBatch(list(w.shapes) + list(w.obstacles))
        iu, ju = np.triu_indices(n, 1)
        ia, ko = np.meshgrid(np.arange(n), np.arange(m), indexing="ij")
        self.pairs = np.ascontiguousarray(np.concatenate([np.stack([iu, ju], 1), np.stack([ia.ravel(), n + ko.ravel()], 1)]),
                                          dtype=np.int64)
        self.labels = [f"{i + 1}-{j + 1}" for i, j in zip(iu, ju)] + [f"{i + 1}-o{k + 1}" for i, k in
                                                                       zip(ia.ravel(), ko.ravel())]
        self._X = np.zeros((n + m, 3))
        self._X[n:] = w.obstacle_poses

    def matches(self, raw_env: Any) -> bool:
        return raw_env is self.raw and raw_env.world.obstacles is self._obstacles

    def __call__(self) -> tuple[NDArray[np.float64], NDArray[np.bool_]]:
        """(h per pair, intersecting per pair) now."""
        if self.pairs.shape[0] == 0:
            return np.zeros(0), np.zeros(0, dtype=bool)
        self._X[: self.n] = self.raw.world.poses
        r = self.batch.compute(self._X, self.pairs, validate=False)
        return r.h.copy(), r.intersecting.copy()


@dataclass
class EpisodeRecord:
    """One episode: outcome counters and (when recorded) the trajectory."""

    seed: int
    length: int
    collision_events: int
    agent_collision_events: int
    finished: bool
    mean_return: float
    interventions: int
    correction: float
    agent_steps: int
    min_h: float
    fallbacks: int
    agent_safe: NDArray[np.bool_] = field(default_factory=lambda: np.zeros(0, np.bool_))
    """Per agent: no collision event of its own in the episode."""
    agent_reached: NDArray[np.bool_] = field(default_factory=lambda: np.zeros(0, np.bool_))
    """Per agent: at its goal at the end of the episode."""
    first_arrival: NDArray[np.int64] = field(default_factory=lambda: np.zeros(0, np.int64))
    """Per agent: the step at which it first was at its goal (-1 if never)."""
    dt: float = 0.1
    shield_ms: list[float] = field(default_factory=list)
    poses: NDArray[np.float64] | None = None  # (T + 1, n, 3)
    pair_h: NDArray[np.float64] | None = None  # (T + 1, P)

    @property
    def safe(self) -> bool:
        return self.collision_events == 0

    @property
    def success(self) -> bool:
        return self.finished and self.safe


POLICY_NAMES = ("nominal", "proportional", "straight", "random", "ppo:PATH", "benchmarl:PATH")


def make_policy(name: str, env: Any, seed: int | None = None, trust: bool = False) -> Any:
    """``nominal`` (:class:`agents.navigation.Navigator`: shortest paths around the static obstacles and the
    robots parked at their goals),
    ``proportional`` (the paper's P control / polar CLF, straight at the goal), ``straight`` (straight line
    through everyone), ``random``, ``ppo:PATH`` (see :meth:`agents.policy.SB3Policy.load`; ``trust`` allows SB3 zips) or
    ``benchmarl:PATH`` (a ``train.benchmarl`` run, :class:`train.benchmarl_policy.BenchMARLPolicy`);
    errors name the valid choices. A new policy object per call (scripted ones keep per-episode state)."""
    from agents.navigation import Navigator
    from agents.nominal import Proportional, StraightLine
    from agents.policy import RandomPolicy, SB3Policy, ScriptedPolicy

    if name == "nominal":
        return ScriptedPolicy(Navigator(), "nominal")
    if name == "proportional":
        return ScriptedPolicy(Proportional(), "proportional")
    if name == "straight":
        return ScriptedPolicy(StraightLine(), "straight")
    if name == "random":
        return RandomPolicy(seed)
    if name.startswith("ppo:"):
        return SB3Policy.load(name[len("ppo:"):], env, algo="PPO", trust=trust)
    if name.startswith("benchmarl:"):
        from train.benchmarl_policy import BenchMARLPolicy

        return BenchMARLPolicy.load(name[len("benchmarl:"):], env)
    raise ValueError(f"policy: unknown policy {name!r}; valid: {', '.join(POLICY_NAMES)}")


def run_episode(env: Any, policy: Any, seed: int, check: PairCheck | None = None, record: bool = False
                ) -> tuple[EpisodeRecord, PairCheck]:
    """One seeded episode of ``policy`` in ``env`` (a shielded parallel env)."""
    obs, _ = env.reset(seed=seed)
    policy.reset(seed)
    raw = env.unwrapped
    if check is None or not check.matches(raw):
        check = PairCheck(raw)
    h, contact = check()
    min_h = float(h.min()) if h.size else float("inf")
    poses: list[NDArray[np.float64]] = [raw.world.poses] if record else []
    pair_h: list[NDArray[np.float64]] = [h] if record else []
    n = len(raw.possible_agents)
    returns = np.zeros(n)
    events = interventions = fallbacks = steps = 0
    correction = 0.0
    shield_ms: list[float] = []
    terminated = False
    last_infos: dict[str, Any] = {}
    first = np.full(n, -1, np.int64)
    while env.agents:
        actions = policy.act(obs, env)
        obs, rew, term, _, infos = env.step(actions)
        steps += 1
        returns += np.fromiter((rew[a] for a in raw.possible_agents), float, n)
        h, now = check()
        if h.size:
            min_h = min(min_h, float(h.min()))
        events += int(np.count_nonzero(now & ~contact))
        contact = now
        info0 = infos[raw.possible_agents[0]]
        if shield_info(info0, "fallback") is not None:
            fallbacks += int(bool(shield_info(info0, "fallback")))
            timings = info0.get("shield", {}).get("timings")
            if timings is not None:
                shield_ms.append(1e3 * timings["total_s"])
            for a in raw.possible_agents:
                interventions += int(bool(shield_info(infos[a], "intervened")))
                correction += float(shield_info(infos[a], "correction"))
        if record:
            poses.append(raw.world.poses)
            pair_h.append(h)
        terminated = any(term.values())
        last_infos = infos
        at = np.fromiter((bool(infos[a]["at_goal"]) for a in raw.possible_agents), bool, n)
        first[(first < 0) & at] = steps
    per_agent = np.array([int(last_infos[a]["collisions"]) if last_infos else 0 for a in raw.possible_agents])
    reached = np.array([bool(last_infos[a]["at_goal"]) if last_infos else False for a in raw.possible_agents])
    finished = bool(terminated and reached.all())
    rec = EpisodeRecord(seed, steps, events, int(per_agent.sum()), finished, float(returns.mean()), interventions,
                        correction, steps * n, min_h, fallbacks, per_agent == 0, reached, first,
                        float(raw.config.dt), shield_ms, np.array(poses) if record else None,
                        np.array(pair_h) if record else None)
    return rec, check


def summarize(records: list[EpisodeRecord], scenario: str, env_options: dict[str, Any], policy: str,
              shield: str, seed: int) -> dict[str, Any]:
    """The result dict (keys in :data:`KEYS`) of a list of episodes."""
    k = len(records)
    agent_steps = sum(r.agent_steps for r in records)
    ms = np.concatenate([np.asarray(r.shield_ms) for r in records]) if records else np.zeros(0)
    min_h = min((r.min_h for r in records), default=float("inf"))
    safe = np.concatenate([r.agent_safe for r in records])
    reached = np.concatenate([r.agent_reached for r in records])
    arrival = np.concatenate([r.first_arrival * r.dt for r in records if r.first_arrival.size] or [np.zeros(0)])
    arrived = np.concatenate([r.first_arrival >= 0 for r in records] or [np.zeros(0, bool)])
    return {
        "scenario": scenario,
        "env_options": dict(env_options),
        "policy": policy,
        "shield": shield,
        "episodes": k,
        "seed": seed,
        "collision_events": int(sum(r.collision_events for r in records)),
        "agent_collision_events": int(sum(r.agent_collision_events for r in records)),
        "episodes_with_collision": int(sum(not r.safe for r in records)),
        "safe_rate": sum(r.safe for r in records) / k,
        "finish_rate": sum(r.finished for r in records) / k,
        "success_rate": sum(r.success for r in records) / k,
        "safety_rate": float(safe.mean()) if safe.size else 1.0,
        "reach_rate": float(reached.mean()) if reached.size else 0.0,
        "agent_success_rate": float((safe & reached).mean()) if safe.size else 0.0,
        "time_to_goal_s": float(arrival[arrived].mean()) if arrived.any() else None,
        "mean_return": float(np.mean([r.mean_return for r in records])),
        "mean_length": float(np.mean([r.length for r in records])),
        "intervention_rate": sum(r.interventions for r in records) / agent_steps if shield != "none" else 0.0,
        "mean_correction": sum(r.correction for r in records) / agent_steps if shield != "none" else 0.0,
        "min_h": None if not np.isfinite(min_h) else float(min_h),
        "fallbacks": int(sum(r.fallbacks for r in records)),
        "shield_step_ms_p50": float(np.percentile(ms, 50)) if ms.size else None,
        "shield_step_ms_p99": float(np.percentile(ms, 99)) if ms.size else None,
    }


def evaluate(spec: EnvSpec, policy: Any, episodes: int, seed: int = 0, record_first: bool = False,
             policy_name: str | None = None, bar: Any = None) -> tuple[dict[str, Any], list[EpisodeRecord]]:
    """Run ``episodes`` seeded episodes of ``policy`` in ``spec``'s env; (result dict, episode records)."""
    if spec.shield != "none" and "timings" not in spec.shield_options:
        spec = dataclasses.replace(spec, shield_options={**spec.shield_options, "timings": True})
    env = spec.make()
    records = []
    check = None
    for e in range(episodes):
        rec, check = run_episode(env, policy, seed + e, check, record=record_first and e == 0)
        records.append(rec)
        if bar is not None:
            bar.update(1)
    env.close()
    name = policy_name or repr(policy)
    opts = {k: v for k, v in spec.options.items()}
    return summarize(records, spec.scenario, opts, name, spec.shield, seed), records


# ---- the command -------------------------------------------------------------------------------

def _run_options(policy: str, scenario: str) -> dict[str, Any] | None:
    """Env options a ppo:PATH policy was trained with (its policy.json, else the run's config.json), if
    trained on the same scenario; an unreadable file is an error naming it."""
    if not policy.startswith("ppo:"):
        return None
    p = Path(policy[4:])
    folder = p if p.is_dir() else p.parent
    for name in ("policy.json", "config.json"):
        if (folder / name).is_file():
            doc = read_json(folder / name, f"policy {policy}")
            env = doc.get("env") if isinstance(doc, dict) else None
            if not isinstance(env, dict) or not isinstance(env.get("options", {}), dict):
                raise ValueError(f"policy {policy}: {folder / name} has no environment spec ('env')")
            return dict(env.get("options", {})) if env.get("scenario") == scenario else None
    return None


def prepare(cfg: EvalConfig) -> tuple[dict[str, Any], list[tuple[str, str, EnvSpec, Any]]]:
    """Validate everything and build every (policy name, shield, env spec, policy) before any episode runs."""
    if cfg.env_options is not None:
        options = parse_options(cfg.env_options)
    else:
        found = [o for o in (_run_options(p, cfg.scenario) for p in cfg.policy) if o is not None]
        if any(f != found[0] for f in found):
            raise ValueError("env_options: the ppo policies were trained with different options; pass --env-options")
        options = found[0] if found else {}
    shield_opts = parse_options(cfg.shield_options)
    combos = []
    for shield in cfg.shield:
        spec = EnvSpec(cfg.scenario, options, shield, {} if shield == "none" else shield_opts)
        for name in cfg.policy:
            combos.append((name, shield, spec, make_policy(name, spec.make(), seed=cfg.seed, trust=cfg.trust)))
    return options, combos


def _fmt(v: Any) -> str:
    if v is None:
        return "-"
    if isinstance(v, float):
        return f"{v:.4g}"
    return str(v)


def format_table(results: list[dict[str, Any]]) -> str:
    """Metrics as rows, one column per (policy, shield)."""
    rows = [k for k in KEYS if k not in ("scenario", "env_options", "policy", "shield", "seed")]
    heads = [f"{r['policy']}/{r['shield']}" for r in results]
    w0 = max(len(k) for k in rows) + 2
    ws = [max(12, len(h) + 2) for h in heads]
    lines = [f"{results[0]['scenario']} {' '.join(format_options(results[0]['env_options']))}".rstrip(),
             "".ljust(w0) + "".join(h.rjust(w) for h, w in zip(heads, ws))]
    for k in rows:
        lines.append(k.ljust(w0) + "".join(_fmt(r[k]).rjust(w) for r, w in zip(results, ws)))
    return "\n".join(lines)


def write_csv(path: str | Path, results: list[dict[str, Any]]) -> Path:
    """One row per result (dicts as JSON, None as empty), written atomically."""
    buf = io.StringIO(newline="")
    wr = csv.DictWriter(buf, fieldnames=list(KEYS))
    wr.writeheader()
    for r in results:
        wr.writerow({k: (json.dumps(r[k]) if isinstance(r[k], dict) else ("" if r[k] is None else r[k])) for k in KEYS})
    return write_bytes(path, buf.getvalue().encode())


def _file_tag(label: str) -> str:
    """A file-name part for a ``policy/shield`` label."""
    tag = label.replace("/", "_").replace(":", "_").replace(" ", "")
    return "".join(c if c.isalnum() or c in "_-." else "_" for c in tag)


def _plots(folder: Path, runs: list[tuple[dict[str, Any], list[EpisodeRecord], EnvSpec]], animate_gif: bool) -> list[Path]:
    from train.plots import animate, plot_min_h, plot_pairwise_h, plot_snapshots

    paths = []
    curves = {}
    margin = float(runs[0][2].shield_options.get("margin", 0.1))
    for res, recs, spec in runs:
        rec = recs[0]
        assert rec.poses is not None, "episode 0 was not recorded"
        label = f"{res['policy']}/{res['shield']}"
        env = spec.make()
        env.reset(seed=rec.seed)
        w = env.unwrapped.world
        dt = env.unwrapped.config.dt
        tag = _file_tag(label)
        if rec.pair_h is not None and rec.pair_h.shape[1]:
            curves[label] = (np.arange(rec.pair_h.shape[0]) * dt, rec.pair_h.min(axis=1))
            paths.append(plot_pairwise_h(rec.pair_h, dt, margin, folder / f"pairwise_h_{tag}.png",
                                         PairCheck(env.unwrapped).labels, f"{label}: pairwise h (episode seed {rec.seed})"))
        every = max(1, rec.poses.shape[0] // 8)
        paths.append(plot_snapshots(list(w.shapes), rec.poses, w.goals, folder / f"snapshots_{tag}.png", every=every,
                                    obstacles=w.obstacles, obstacle_poses=w.obstacle_poses,
                                    title=f"{label} (episode seed {rec.seed})"))
        if animate_gif:
            paths.append(animate(list(w.shapes), rec.poses, w.goals, folder / f"episode_{tag}.gif", every=2))
    if curves:
        paths.insert(0, plot_min_h(curves, margin, folder / "min_h.png",
                                   f"{runs[0][0]['scenario']}: smallest pairwise h (episode 0)"))
    return paths


def run(cfg: EvalConfig) -> list[dict[str, Any]]:
    """Evaluate every combination of ``cfg``; write JSON / CSV / plots as asked; return the results."""
    cfg.check_outputs()
    if any(p.startswith(("ppo:", "benchmarl:")) for p in cfg.policy):
        import torch

        torch.set_num_threads(cfg.torch_threads)
    _, combos = prepare(cfg)
    bar = None
    if cfg.progress_bar:
        from tqdm.auto import tqdm

        bar = tqdm(total=cfg.episodes * len(combos), unit="ep", desc="evaluate", dynamic_ncols=True)
    results, runs = [], []
    try:
        for name, shield, spec, policy in combos:
            if bar is not None:
                bar.set_postfix_str(f"{name}/{shield}")
            res, recs = evaluate(spec, policy, cfg.episodes, cfg.seed, record_first=cfg.plots is not None,
                                 policy_name=name, bar=bar)
            results.append(res)
            runs.append((res, recs, spec))
    finally:
        if bar is not None:
            bar.close()
    if cfg.json is not None:
        write_json(cfg.json, results[0] if len(results) == 1 else results)
    if cfg.csv_path is not None:
        write_csv(cfg.csv_path, results)
    if cfg.plots is not None:
        for p in _plots(Path(cfg.plots), runs, cfg.animate):
            print(f"wrote {p}")
    return results


def main(argv: list[str] | None = None) -> int:
    t0 = time.perf_counter()
    try:
        cfg = cli(EvalConfig, argv, __doc__)
        results = run(cfg)
    except (ValueError, TypeError, FileNotFoundError) as e:
        print(f"error: {e}", file=sys.stderr)
        return 2
    print(format_table(results))
    if cfg.json is not None:
        print(f"wrote {cfg.json}")
    print(f"({time.perf_counter() - t0:.1f} s)")
    return 0


if __name__ == "__main__":
    sys.exit(main())
