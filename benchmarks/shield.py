"""Shield step timing, like the paper's Table II, with a straightforward reference in the same run.

``python -m benchmarks.shield --json`` prints one JSON object:

* ``<scenario>_step_us`` / ``_step_p99_us`` -- median / p99 of one whole ``certify`` call (broad phase,
  all distances, assembly, QP, checks) along a closed-loop run of the paper's swap with the nominal
  controllers, pooled over ``--repeats`` runs of the same loop (``_run_medians_us`` per run: this
  shared machine has fast and slow spells); ``_distance_us`` and ``_qp_us`` split it as Table II does
  (QP includes assembly);
* ``reference_<scenario>_step_us`` -- the same step done plainly: SciPy SLSQP (strictly convex / mixed
  pairs) or a freshly set-up OSQP (polygon pairs) per pair for the distances, then OSQP set up fresh
  for the control QP; ``speedup_<scenario>`` the median over ``--rounds`` rounds (``_rounds``) of the
  ratio of the medians of both, each round timing ours and then the reference at the same states
  (``<scenario>_step_us_at_reference_states``); ``max_u_error`` the largest difference between the
  two safe inputs over those states;
* ``<scenario>_paper_formulation_step_us`` and ``_min_h`` -- the same closed loop with the paper's
  formulation (``formulation="paper"``) beside ``_envelope_min_h``;
* ``<scenario>_sampled_step_us`` / ``_envelope_step_us`` and ``<scenario>_sampled_over_envelope`` -- the
  sampled-data formulation (the default: safe over the whole held period) against the continuous-time
  envelope rows on the same closed loop at the environment's dt = 0.1 s, timed in interleaved rounds
  (``_sampled_over_envelope_rounds``: the per-round ratio of medians; the reported ratio is their median);
* ``conservatism`` -- per case (``circle_swap`` n = 8 with the paper's nominal controllers and with
  :class:`agents.nominal.Swirl`; the doorway of ``narrow_gap`` with one elongated robot (the default
  1.6 m door and a 2 m one, via points on the door's axis; and the 2 m door with two via points only),
  and the default two-robot crossing) and formulation (``sampled``, ``envelope``, and the
  bounding-disc baseline ``circle``): over ``--episodes`` seeded closed loops of 600 steps at dt = 0.1 s,
  the intervention rate (agent-steps with a correction), the success rate (every robot within 0.5 m of
  its goal), the median steps to the goal of the successful episodes, collisions, and the smallest h at
  4 points inside every step;
* the reference comparison below and the scaling series run the continuous-time envelope rows (the
  reference implements those);
* ``scaling``: ``{n, step_us, step_p99_us, pairs, us_per_pair, qp_groups, largest_group_vars,
  fallbacks}`` for n = 10, 20, 50, 100 robots at constant density (``crowd``: a jittered grid, 5 m
  apart, mixed shapes and dynamics, each aimed through the crowd) with enforcement radius 4 m, median
  over a closed-loop run; ``qp_groups`` is the median number of independent groups the working-set QP
  split into and ``largest_group_vars`` the most variables one group ever had.
"""

from __future__ import annotations

import argparse
import json
import sys
import time

import numpy as np

from agents.nominal import Proportional, StraightLine, Swirl, ViaPoints
from benchmarks import _reference as ref
from convex_nav.dynamics import Integrator, Unicycle
from convex_nav.geometry import ConvexPolygon, DiscIntersection, Ellipse, Superellipse
from convex_nav.scenarios import make_scenario
from shields.ncbf import NCBFFilter, ShieldConfig
from shields.qp import _quiet_fd as _quiet
from shields.simulate import simulate
from train.reproduce_paper import PAPER_MS  # Table II of the paper (MATLAB, per step, ms)



def reference_step(filt: NCBFFilter, X: np.ndarray, U: np.ndarray) -> np.ndarray:
    """One shield step the straightforward way (no compiled kernels, solvers set up fresh)."""
    import osqp
    import scipy.sparse as sp

    pairs = filt.candidate_pairs(X)
    rows, lo = [], []
    F, G = filt.drift_and_input(X)
    for i, j in pairs:
        sa, xa = filt.shapes[i], X[i]
        if j < filt.n:
            sb, xb = filt.shapes[j], X[j]
        else:
            sb, xb = filt.obstacles[j - filt.n], filt.obstacle_poses[j - filt.n]
        if isinstance(sa, ConvexPolygon) and isinstance(sb, ConvexPolygon):
            with _quiet():
                r = ref.osqp_polygon(sa, xa, sb, xb)
        else:
            r = ref.slsqp_convex(sa, xa, sb, xb)
        d = r.distance
        u = (r.point_b - r.point_a) / max(d, 1e-300)
        ga = np.array([-2 * d * u[0], -2 * d * u[1], 2 * d * (u[0] * (r.point_a[1] - xa[1]) - u[1] * (r.point_a[0] - xa[0]))])
        gb = np.array([2 * d * u[0], 2 * d * u[1], -2 * d * (u[0] * (r.point_b[1] - xb[1]) - u[1] * (r.point_b[0] - xb[0]))])
        row = np.zeros(filt.n_u)
        oa = filt.u_offsets[i]
        row[oa : oa + filt.m_dims[i]] = ga @ G[i, :, : filt.m_dims[i]]
        drift = ga @ F[i]
        if j < filt.n:
            ob = filt.u_offsets[j]
            row[ob : ob + filt.m_dims[j]] += gb @ G[j, :, : filt.m_dims[j]]
            drift += gb @ F[j]
        rows.append(row)
        lo.append(-filt.config.alpha * (d * d - filt.config.margin) - drift)
    n_u = filt.n_u
    u_nom = U[filt.input_mask]
    A = sp.csc_matrix(np.vstack([np.eye(n_u)] + ([np.array(rows)] if rows else [])))
    low = np.concatenate([filt.u_low, np.array(lo)])
    upp = np.concatenate([filt.u_high, np.full(len(lo), np.inf)])
    with _quiet():
        s = osqp.OSQP()
        s.setup(sp.csc_matrix(2.0 * np.eye(n_u)), -2.0 * u_nom, A, low, upp, verbose=False,
                eps_abs=1e-9, eps_rel=1e-9, polishing=True)
        res = s.solve(raise_error=False)
    return np.asarray(res.x)


ENVELOPE = ShieldConfig(formulation="envelope", lookahead=0.0)


def _sampled_vs_envelope(name: str, steps: int, rounds: int) -> dict:
    """Step time of the default sampled-data formulation against the continuous-time envelope rows on the
    same closed loop (dt = 0.1 s), interleaved round by round."""
    sc = make_scenario(name)
    times: dict[str, list[float]] = {"sampled": [], "envelope": []}
    ratios = []
    for _ in range(rounds):
        med = {}
        for form in ("sampled", "envelope"):
            r = simulate(sc, 0, "ncbf", Proportional(), steps=steps, dt=0.1, timings=True,
                         config=ShieldConfig(formulation=form))
            t = np.array(r.step_us)[np.array(r.split_us)[:, 0] > 0]
            times[form] += t.tolist()
            med[form] = float(np.median(t))
        ratios.append(med["sampled"] / med["envelope"])
    return {f"{name}_sampled_step_us": float(np.median(times["sampled"])),
            f"{name}_sampled_step_p99_us": float(np.percentile(times["sampled"], 99)),
            f"{name}_envelope_step_us": float(np.median(times["envelope"])),
            f"{name}_sampled_over_envelope": float(np.median(ratios)),
            f"{name}_sampled_over_envelope_rounds": ratios}


AXIS = [(-4.0, 0.0), (-2.0, 0.0), (2.0, 0.0), (4.0, 0.0)]  # via points along the doorway's axis


def conservatism(episodes: int, steps: int = 600, dt: float = 0.1) -> dict:
    """Intervention rate, success, steps to goal, collisions and min h of the nominal controllers under
    each shield (module docstring)."""
    cases = {
        # the paper's nominal controllers jam in the centre of a symmetric swap (any shield); Swirl keeps
        # every robot to its right of the goal until close to it
        "circle_swap_proportional": (make_scenario("circle_swap", n_agents=8), lambda: Proportional()),
        "circle_swap_swirl": (make_scenario("circle_swap", n_agents=8), lambda: Swirl()),
        # the elongated ellipse through a doorway narrower than its bounding disc (3 m): via points on the
        # door's axis, the default 1.6 m door and a 2 m one; and with only two via points, which leave the
        # robot to arc into the wall beside the door and jam there (some runs)
        "doorway": (make_scenario("narrow_gap", n_agents=1), lambda: ViaPoints({0: AXIS})),
        "doorway_2m": (make_scenario("narrow_gap", n_agents=1, gap=2.0), lambda: ViaPoints({0: AXIS})),
        "doorway_2m_two_via": (make_scenario("narrow_gap", n_agents=1, gap=2.0),
                               lambda: ViaPoints({0: [(-4.0, 0.0), (4.0, 0.0)]})),
        # both robots through the default doorway in opposite directions (they meet in it)
        "narrow_gap": (make_scenario("narrow_gap"), lambda: ViaPoints({0: AXIS, 1: AXIS[::-1]})),
    }
    out: dict = {}
    for case, (sc, make_ctrl) in cases.items():
        for shield, form in (("ncbf", "sampled"), ("ncbf", "envelope"), ("circle", "sampled")):
            inter, succ, to_goal, events, min_h = [], [], [], 0, np.inf
            for seed in range(episodes):
                r = simulate(sc, seed, shield, make_ctrl(), steps=steps, dt=dt, config=ShieldConfig(formulation=form),
                             goal_tol=0.5)
                inter.append(r.intervention_rate)
                succ.append(bool(r.reached.all()))
                if r.reached.all():
                    to_goal.append(r.steps_to_goal)
                events += r.collision_events
                min_h = min(min_h, float(r.min_h.min()))
            key = f"{case}_{'circle' if shield == 'circle' else form}"
            out[key] = {"intervention_rate": float(np.mean(inter)), "success_rate": float(np.mean(succ)),
                        "median_steps_to_goal": float(np.median(to_goal)) if to_goal else None,
                        "collision_events": int(events), "min_h": min_h, "episodes": episodes}
    return out


def _scenario_run(name: str, steps: int, ref_states: int, rounds: int = 5, repeats: int = 3) -> dict:
    sc = make_scenario(name)
    # the closed loop, run ``repeats`` times (the same states each time) and pooled: one run can fall in a
    # slow spell of this shared machine
    runs = [simulate(sc, 0, "ncbf", Proportional(), steps=steps, timings=True,
                     config=ShieldConfig(formulation="envelope")) for _ in range(repeats)]
    run = runs[0]
    split = np.concatenate([np.array(r.split_us) for r in runs])
    timed = split[:, 0] > 0  # steps with at least one pair in range, over all runs
    tot = np.concatenate([np.array(r.step_us) for r in runs])[timed]
    active = np.array(run.split_us)[:, 0] > 0  # the same, in the first run (its states are reused below)
    out = {
        f"{name}_step_us": float(np.median(tot)),
        f"{name}_step_p99_us": float(np.percentile(tot, 99)),
        f"{name}_distance_us": float(np.median(split[timed, 0])),
        f"{name}_qp_us": float(np.median(split[timed, 1])),
        f"{name}_steps_timed": int(tot.shape[0]),
        f"{name}_run_medians_us": [float(np.median(np.array(r.step_us)[active])) for r in runs],
    }
    # the paper's formulation ((35) / (16) / (23)) on the same closed loop, for comparison
    pap = simulate(sc, 0, "ncbf", Proportional(), steps=steps, timings=True, config=ShieldConfig(formulation="paper"))
    psplit = np.array(pap.split_us)
    pact = psplit[:, 0] > 0
    out[f"{name}_paper_formulation_step_us"] = float(np.median(np.array(pap.step_us)[pact]))
    out[f"{name}_paper_formulation_min_h"] = float(pap.min_h.min())
    out[f"{name}_envelope_min_h"] = float(run.min_h.min())
    # the reference on a subset of the same states, and the agreement of the safe inputs
    shapes = [a.shape for a in sc.agents]
    dyn = [a.dynamics for a in sc.agents]
    filt = NCBFFilter(shapes, dyn, config=ENVELOPE)
    ctrl = Proportional()
    layout = sc.sample(np.random.default_rng(0))
    world = type("W", (), {})()
    world.agents, world.dynamics, world.goals = [f"a{i}" for i in range(len(shapes))], dyn, layout.goals
    world.goal_headings = layout.goal_headings

    def nominal(X: np.ndarray) -> np.ndarray:
        world.poses = X
        return ctrl(world)

    # compare where the shield acts: states at which it changed the nominal input
    idx = [k for k in np.flatnonzero(active) if filt.certify(run.poses[k], nominal(run.poses[k]))[1].intervened.any()]
    idx = np.array(idx if idx else np.flatnonzero(active))
    # a run of consecutive intervening steps from the middle of the crossing: the shield is timed as it
    # runs (warm-started from the previous step), the reference at exactly the same states
    mid = len(idx) // 2
    pick = idx[max(0, mid - ref_states // 2): max(0, mid - ref_states // 2) + ref_states]
    out[f"{name}_reference_states_intervened"] = len(idx)
    # ours over the block as it runs, then the reference over the same states (not interleaved per state,
    # so neither evicts the other's caches); repeated in rounds, since this shared machine drifts between
    # fast and slow spells: the speed-up is the median of the per-round ratios
    Us = [nominal(run.poses[k]) for k in pick]
    ours_all, ref_all, ratios, err = [], [], [], 0.0
    for rnd in range(rounds):
        f_r = NCBFFilter(shapes, dyn, config=ENVELOPE)
        if len(pick):
            f_r.certify(run.poses[pick[0] - 1], nominal(run.poses[pick[0] - 1]))  # the step before
        ours_t, uos = [], []
        for k, U in zip(pick, Us):
            t0 = time.perf_counter()
            uo, _ = f_r.certify(run.poses[k], U)
            ours_t.append(time.perf_counter() - t0)
            uos.append(uo)
        ref_t = []
        for k, U, uo in zip(pick, Us, uos):
            t0 = time.perf_counter()
            ur = reference_step(f_r, run.poses[k], U)
            ref_t.append(time.perf_counter() - t0)
            if rnd == 0:
                ok = ur.shape == (f_r.n_u,) and bool(np.all(np.isfinite(ur)))
                err = max(err, float(np.max(np.abs(uo[f_r.input_mask] - ur))) if ok else float("inf"))
        ours_all += ours_t
        ref_all += ref_t
        ratios.append(float(np.median(ref_t)) / float(np.median(ours_t)))
    out[f"reference_{name}_step_us"] = 1e6 * float(np.median(ref_all))
    out[f"{name}_step_us_at_reference_states"] = 1e6 * float(np.median(ours_all))
    out[f"speedup_{name}"] = float(np.median(ratios))
    out[f"speedup_{name}_rounds"] = ratios
    out[f"{name}_max_u_error"] = err
    return out


_PALETTE = [Superellipse(1.0, 0.6, 4), Ellipse(1.0, 0.5), DiscIntersection([[0, -0.4], [0, 0.4]], [0.9, 0.9]),
            ConvexPolygon.rectangle(1.6, 0.8), ConvexPolygon.regular(5, 0.8), Superellipse(1.0, 0.7, 6)]


def crowd(n: int, spacing: float = 5.0, radius: float = 4.0) -> tuple[NCBFFilter, np.ndarray, np.ndarray]:
    """n robots of mixed shapes and dynamics on a jittered grid (constant density), each aimed at
    another's start through the crowd: the filter, the poses and the goals (seeded by n)."""
    rng = np.random.default_rng(n)
    side = int(np.ceil(np.sqrt(n)))
    grid = np.array([(i % side, i // side) for i in range(n)], dtype=float) * spacing
    X = np.column_stack([grid + rng.uniform(-0.5, 0.5, (n, 2)), rng.uniform(-np.pi, np.pi, n)])
    goals = grid[rng.permutation(n)]
    shapes = [_PALETTE[i % len(_PALETTE)] for i in range(n)]
    dyn = [Integrator() if i % 3 else Unicycle() for i in range(n)]
    return NCBFFilter(shapes, dyn, config=ShieldConfig(radius=radius, dt=0.05)), X, goals


def crowd_steps(filt: NCBFFilter, X: np.ndarray, goals: np.ndarray, steps: int, dt: float = 0.05):
    """Closed loop of ``crowd``: yields (poses, nominal inputs, safe inputs, report, seconds) per step."""
    world = type("W", (), {})()
    world.agents = [f"a{i}" for i in range(filt.n)]
    world.dynamics, world.goals, world.goal_headings = filt.dynamics, goals, None
    ctrl = StraightLine()
    for _ in range(steps):
        world.poses = X
        U = ctrl(world)
        t0 = time.perf_counter()
        Us, rep = filt.certify(X, U)
        sec = time.perf_counter() - t0
        yield X, U, Us, rep, sec
        Xn = X.copy()
        for i, d in enumerate(filt.dynamics):
            Xn[i] = d.step_batch(X[i : i + 1], Us[i : i + 1, : d.input_dim], dt)[0]
        X = Xn


def scaling(ns: tuple[int, ...], steps: int, warmup: int = 2) -> list[dict]:
    """Median step time of ``crowd`` closed loops of n robots (the first ``warmup`` steps, which load
    compiled kernels, are run but not timed)."""
    out = []
    for n in ns:
        filt, X, goals = crowd(n)
        ts, npairs, groups, largest = [], [], [], []
        for k, (_X, _U, _Us, rep, sec) in enumerate(crowd_steps(filt, X, goals, steps + warmup)):
            if k < warmup:
                continue
            ts.append(sec)
            npairs.append(rep.num_pairs)
            groups.append(getattr(filt.backend, "last_groups", 0))
            largest.append(getattr(filt.backend, "last_largest", 0))
        out.append({"n": n, "step_us": 1e6 * float(np.median(ts)), "step_p99_us": 1e6 * float(np.percentile(ts, 99)),
                    "pairs": float(np.median(npairs)), "us_per_pair": 1e6 * float(np.median(ts)) / max(float(np.median(npairs)), 1.0),
                    "qp_groups": float(np.median(groups)), "largest_group_vars": int(np.max(largest)),
                    "fallbacks": int(filt.fallback_count)})
    return out


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--json", action="store_true", help="print one JSON object")
    ap.add_argument("--steps", type=int, default=600, help="closed-loop steps per paper scenario")
    ap.add_argument("--ref-states", type=int, default=40, help="states at which the reference is timed")
    ap.add_argument("--scaling-steps", type=int, default=60)
    ap.add_argument("--rounds", type=int, default=5, help="rounds of ours-then-reference timing")
    ap.add_argument("--repeats", type=int, default=3, help="closed-loop runs pooled per scenario")
    ap.add_argument("--episodes", type=int, default=10, help="seeded closed loops per conservatism case")
    ap.add_argument("--quick", action="store_true", help="small run (a smoke test)")
    a = ap.parse_args(argv)
    if a.quick:
        a.steps, a.ref_states, a.scaling_steps, a.rounds, a.repeats, a.episodes = 200, 5, 5, 1, 1, 1
    t0 = time.perf_counter()
    simulate(make_scenario("paper_convex"), 0, "ncbf", Proportional(), steps=2)  # JIT warm-up / cache load
    out: dict = {"jit_warmup_s": time.perf_counter() - t0}
    for name in ("paper_convex", "paper_polytope"):
        out.update(_sampled_vs_envelope(name, a.steps, a.rounds))
        out.update(_scenario_run(name, a.steps, a.ref_states, a.rounds, a.repeats))
    out["conservatism"] = conservatism(a.episodes)
    out["max_u_error"] = max(out["paper_convex_max_u_error"], out["paper_polytope_max_u_error"])
    out["scaling"] = scaling((10, 20, 50, 100), a.scaling_steps)
    out["paper_table_ms"] = PAPER_MS
    if a.json:
        print(json.dumps(out, indent=1))
    else:
        print(f"{'':22s}{'distance':>12s}{'QP':>12s}{'total':>12s}{'p99':>12s}{'reference':>12s}")
        for name in ("paper_convex", "paper_polytope"):
            print(f"{name:22s}{out[name + '_distance_us']:10.1f}us{out[name + '_qp_us']:10.1f}us"
                  f"{out[name + '_step_us']:10.1f}us{out[name + '_step_p99_us']:10.1f}us"
                  f"{out['reference_' + name + '_step_us']:10.0f}us")
        print(f"{'paper (MATLAB)':22s}{PAPER_MS['distance'] * 1e3:10.0f}us{PAPER_MS['qp'] * 1e3:10.0f}us"
              f"{PAPER_MS['total'] * 1e3:10.0f}us")
        for name in ("paper_convex", "paper_polytope"):
            print(f"{name}: sampled {out[name + '_sampled_step_us']:.1f} us, envelope {out[name + '_envelope_step_us']:.1f}"
                  f" us, ratio {out[name + '_sampled_over_envelope']:.2f}")
        for s in out["scaling"]:
            print(f"n={s['n']:4d}: {s['step_us']:9.1f} us/step, {s['pairs']:.0f} pairs")
        for k, v in out["conservatism"].items():
            print(f"{k:24s} {v}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
