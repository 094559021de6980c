"""Closed-loop proof by test: seeded episodes with nominal controllers aimed through one another.

With the NCBF shield: zero collisions and h > 0 at every integration sub-step (4 checks per step, exact
distances). Without it the same episodes collide, so these tests can fail. Also the paper's Fig. 5 and
the doorway (the NCBF shield is not conservative; the bounding-disc baseline is).
"""

from __future__ import annotations

import numpy as np
import pytest

from agents.nominal import Proportional, StraightLine, ViaPoints
from convex_nav.scenarios import make_scenario
from shields.simulate import simulate

EPISODES = 200

CASES = {
    "paper_convex": dict(start_jitter=0.3),
    "paper_polytope": dict(start_jitter=0.3),
    "circle_swap": dict(n_agents=8, random_rotation=True),
    "random": dict(),
}


def _opts(name: str) -> dict:
    from convex_nav.scenarios import scenario_options

    return {k: v for k, v in CASES[name].items() if k in scenario_options(name)}


@pytest.mark.slow
@pytest.mark.parametrize("name", sorted(CASES))
def test_no_collision_with_shield_and_collisions_without(name):
    sc = make_scenario(name, **_opts(name))
    steps = 220
    worst = np.inf
    events = 0
    fallbacks = 0
    for seed in range(EPISODES):
        r = simulate(sc, seed, "ncbf", StraightLine(), steps=steps)
        worst = min(worst, float(r.min_h.min()))
        events += r.collision_events
        fallbacks += r.fallbacks
        assert r.collision_events == 0 and r.steps_in_contact == 0, f"seed {seed}: collision with the shield"
        assert np.all(np.isfinite(r.poses))
    assert worst > 0.0
    unshielded = sum(simulate(sc, seed, "none", StraightLine(), steps=steps).collision_events for seed in range(20))
    assert unshielded > 0, "the adversarial nominal should collide without a shield"
    print(f"{name}: min h over {EPISODES} episodes {worst:.4g}, fallbacks {fallbacks}, "
          f"collisions without shield (20 episodes) {unshielded}")


def test_paper_fig5_every_pair_above_margin_and_every_robot_arrives():
    sc = make_scenario("paper_convex")
    r = simulate(sc, 0, "ncbf", Proportional(), steps=900)
    assert r.collision_events == 0
    assert r.pair_h.min() > 0.1  # epsilon_1^2 = 0.1 m^2 at every step start, all 10 pairs
    assert r.min_h.min() > 0.0  # and positive at every sub-step in between
    assert r.reached.all()


@pytest.mark.parametrize("gap, via, dt", [
    (2.0, [(-4.0, 0.0), (4.0, 0.0)], 0.05),
    (1.6, [(-4.0, 0.0), (-2.0, 0.0), (2.0, 0.0), (4.0, 0.0)], 0.1),  # the default door at the env's dt
])
def test_doorway_ncbf_passes_where_bounding_discs_cannot(gap, via, dt):
    sc = make_scenario("narrow_gap", n_agents=1, gap=gap)
    shape = sc.agents[0].shape
    assert 2 * shape.bounding_radius > gap > 2 * 0.4 + 2 * np.sqrt(0.1)  # disc blocked, true width fits
    steps = int(50 / dt)
    ours = simulate(sc, 0, "ncbf", ViaPoints({0: via}), steps=steps, dt=dt)
    disc = simulate(sc, 0, "circle", ViaPoints({0: via}), steps=steps, dt=dt)
    assert ours.reached.all() and ours.collision_events == 0 and ours.min_h.min() > 0.1 - 1e-9
    assert not disc.reached.any() and disc.collision_events == 0
    assert disc.poses[-1, 0, 0] < 0.0  # still on the start side of the wall


def test_crowd_of_50_through_itself_stays_apart():
    """The working-set QP in closed loop: 50 robots of mixed shapes and dynamics on a grid, each driven
    straight at another's start through the crowd (``benchmarks.shield.crowd``), 200 steps. With the
    shield no pair ever touches (exact distances of all 1225 pairs at 4 points inside every step) and
    no step falls back; without it the same crowd collides."""
    from benchmarks.shield import crowd, crowd_steps
    from convex_nav.distance import DistanceBatch

    n, dt, steps = 50, 0.05, 200
    filt, X0, goals = crowd(n)
    batch = DistanceBatch(list(filt.shapes))
    iu, ju = np.triu_indices(n, 1)
    allp = np.ascontiguousarray(np.stack([iu, ju], axis=1), dtype=np.int64)

    def substeps(X, Us):
        for frac in (0.25, 0.5, 0.75, 1.0):
            Y = X.copy()
            for i, d in enumerate(filt.dynamics):
                Y[i] = d.step_batch(X[i : i + 1], Us[i : i + 1, : d.input_dim], frac * dt)[0]
            yield batch.compute(Y, allp, validate=False).h.min()

    worst, fallbacks, split = np.inf, 0, 0
    for X, _U, Us, rep, _ in crowd_steps(filt, X0, goals, steps, dt):
        worst = min(worst, *substeps(X, Us))
        fallbacks += rep.fallback
        split += filt.backend.last_groups > 1
    assert worst > 0.0 and fallbacks == 0
    assert split > steps // 4  # the crowd's QP was split into groups on many steps
    # the nominal inputs alone: the same crowd collides
    worst_free = np.inf
    X = X0.copy()
    world = type("W", (), {})()
    world.agents = [f"a{i}" for i in range(n)]
    world.dynamics, world.goals, world.goal_headings = filt.dynamics, goals, None
    for _ in range(steps):
        world.poses = X
        U = StraightLine()(world)
        worst_free = min(worst_free, *substeps(X, U))
        for i, d in enumerate(filt.dynamics):
            X[i] = d.step_batch(X[i : i + 1], U[i : i + 1, : d.input_dim], dt)[0]
    assert worst_free == 0.0
