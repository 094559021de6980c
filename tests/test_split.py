"""The decentralised split of the shield's rows (ShieldConfig.coupling='split'; shields._sparse.split_rows)."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

import convex_nav
from agents.nominal import StraightLine, nominal_inputs
from convex_nav.period import world_period_bound
from shields import NCBFShield
from shields._sparse import RowMatrix, split_rows
from shields.ncbf import SPLIT_ABOVE, NCBFFilter, ShieldConfig


@settings(max_examples=200, deadline=None)
@given(st.integers(0, 2**31 - 1), st.sampled_from([0.0, 0.3, 0.5, 1.0]))
def test_the_halves_sum_to_the_row_and_keep_the_stop_input(seed: int, share: float) -> None:
    rng = np.random.default_rng(seed)
    n = int(rng.integers(2, 7))
    m_dims = rng.integers(2, 4, n)
    agent_of_var = np.repeat(np.arange(n), m_dims)
    nv = int(m_dims.sum())
    rows = []
    for _ in range(int(rng.integers(1, 15))):
        agents = rng.choice(n, size=int(rng.integers(1, 3)), replace=False)
        rows.append(np.flatnonzero(np.isin(agent_of_var, agents)))
    indptr = np.concatenate([[0], np.cumsum([len(r) for r in rows])]).astype(np.int64)
    indices = np.concatenate(rows).astype(np.int64)
    data = rng.normal(size=indices.size)
    C = RowMatrix(indptr, indices, data, nv).toarray()
    u_stop = rng.normal(size=nv) * (rng.uniform(size=nv) < 0.5)
    at_stop = C @ u_stop
    lo = at_stop - rng.uniform(-0.5, 1.0, len(rows))  # some rows violated at the stop input
    hi = np.where(rng.uniform(size=len(rows)) < 0.3, at_stop + rng.uniform(0.0, 1.0, len(rows)), np.inf)
    ip, ix, dt_, lo2, hi2 = split_rows(indptr, indices, data, lo, hi, u_stop, agent_of_var, share)
    C2 = RowMatrix(ip, ix, dt_, nv).toarray()
    # every split row touches one agent; rows of two agents became two rows whose sum is the row
    k = 0
    for r, cols in enumerate(rows):
        two = len(np.unique(agent_of_var[cols])) == 2
        parts = C2[k: k + (2 if two else 1)]
        for p in parts:
            assert len(np.unique(agent_of_var[np.flatnonzero(p)])) <= 1
        assert np.allclose(parts.sum(axis=0), C[r], atol=0.0)
        assert lo2[k: k + len(parts)].sum() == pytest.approx(lo[r], abs=1e-12)
        if np.isfinite(hi[r]):
            assert hi2[k: k + len(parts)].sum() == pytest.approx(hi[r], abs=1e-12)
        # the stop input meets the halves exactly when it meets the row
        at2 = parts @ u_stop
        meets_row = lo[r] <= at_stop[r] <= hi[r]
        meets_halves = bool(np.all(lo2[k: k + len(parts)] - 1e-12 <= at2) and np.all(at2 <= hi2[k: k + len(parts)] + 1e-12))
        if abs(at_stop[r] - lo[r]) > 1e-9 and (not np.isfinite(hi[r]) or abs(hi[r] - at_stop[r]) > 1e-9):
            assert meets_row == meets_halves
        k += len(parts)
    assert k == len(lo2)


def crowd(rng: np.random.Generator, n: int) -> tuple[convex_nav.ConvexNavEnv, np.ndarray]:
    env = convex_nav.parallel_env("random", n_agents=n, n_obstacles=6, margin=0.05, arena=1.3 * np.sqrt(n) + 4,
                                  max_cycles=10)
    env.reset(seed=int(rng.integers(1 << 30)))
    return env, nominal_inputs(env.world, StraightLine())


@pytest.mark.parametrize("seed", range(6))
def test_split_inputs_meet_every_central_row(seed: int) -> None:
    """On crowded random states the split shield's input meets every pair's row of the central QP (its
    relaxed floor ``min(lo, value at the stop input)`` when the step was relaxed), and the certified period
    bound of every pair is at least the central certificate's floor."""
    rng = np.random.default_rng(seed)
    env, U = crowd(rng, 40)
    w = env.world
    make = lambda c: NCBFFilter(w.shapes, w.dynamics, w.obstacles, w.obstacle_poses,  # noqa: E731
                                ShieldConfig(dt=w.dt, coupling=c), agent_names=w.agents)
    split, central = make("split"), make("central")
    assert split.split and not central.split
    u_s, rep = split.certify(w.poses, U)
    u_c, rep_c = central.certify(w.poses, U)
    assert not rep.fallback and not rep_c.fallback
    F, G = central.drift_and_input(w.poses)
    step = central.formulation.step(w.poses, F, G)
    assert step.blocks is not None
    C, lo = step.blocks.C, step.blocks.lo
    v = split._stack(u_s)
    floor = lo if rep.status == "solved" else np.minimum(lo, C @ central.u_stop)
    assert np.all(C @ v >= floor - 1e-9 * (1.0 + np.abs(floor)))
    # the split costs at least as much as the central optimum (it is a restriction of it)
    cost = lambda u: float(np.sum((u - U) ** 2))  # noqa: E731
    if rep.status == rep_c.status == "solved":
        assert cost(u_s) >= cost(u_c) - 1e-9


def test_auto_splits_above_the_threshold_only() -> None:
    def filt(n: int, **kw: object) -> NCBFFilter:
        env = convex_nav.parallel_env("circle_swap", n_agents=n)
        env.reset(seed=0)
        w = env.world
        return NCBFFilter(w.shapes, w.dynamics, config=ShieldConfig(dt=w.dt, **kw))

    assert not filt(SPLIT_ABOVE).split and filt(SPLIT_ABOVE + 1).split
    assert not filt(SPLIT_ABOVE + 1, coupling="central").split and filt(4, coupling="split").split
    assert not filt(SPLIT_ABOVE + 1, formulation="paper").split
    with pytest.raises(ValueError, match="coupling"):
        ShieldConfig(coupling="decentral")
    with pytest.raises(ValueError, match="coupling"):
        ShieldConfig(coupling="split", formulation="paper")
    with pytest.raises(ValueError, match="split_share"):
        ShieldConfig(split_share=1.5)


def test_split_closed_loop_crowd_never_collides_and_is_certified() -> None:
    """80 robots swapping through the centre of a 26 m circle (the crowd jams there), straight at their goals,
    the split shield (auto above 64 agents): no contact, and every applied input certified by the independent
    period bound (convex_nav.period) on a sample of steps."""
    env = NCBFShield(convex_nav.parallel_env("circle_swap", n_agents=80, radius=26.0, max_cycles=10**6))
    env.reset(seed=1)
    raw = env.unwrapped
    assert env.filter is not None and env.filter.split
    ctl = StraightLine()
    w = raw.world
    for k in range(160):
        U = nominal_inputs(raw.world, ctl)
        before = raw.poses.copy()
        _, _, _, _, infos = env.step(dict(zip(raw.possible_agents, raw.inputs_to_actions(U))))
        assert sum(i["collisions"] for i in infos.values()) == 0, k
        assert not env.last_report.fallback
        if k % 20 == 19:
            pb = world_period_bound(w.shapes, w.dynamics, before, raw.last_inputs, w.dt)
            assert pb.lower.min() > 0.0, k
    assert np.hypot(*raw.poses[:, :2].T).min() < 6.0  # the crowd did reach the centre


def test_vector_env_with_split_is_the_single_env_bit_for_bit() -> None:
    n, B = 70, 2
    venv = convex_nav.vector_env("circle_swap", num_envs=B, shield="ncbf", n_agents=n, radius=32.0)
    obs, _ = venv.reset(seed=3)
    singles = [NCBFShield(convex_nav.parallel_env("circle_swap", n_agents=n, radius=32.0)) for _ in range(B)]
    for w, s in enumerate(singles):
        o, _ = s.reset(seed=3 + w)
        assert np.array_equal(obs[w], np.stack([o[a] for a in s.unwrapped.possible_agents]))
        assert s.filter.split
    rng = np.random.default_rng(0)
    for _ in range(25):
        A = rng.uniform(-1, 1, (B, n, venv.action_dim))
        obs, rew, *_ , infos = venv.step(A)
        for w, s in enumerate(singles):
            o, r, *_ = s.step(dict(zip(s.unwrapped.possible_agents, A[w])))
            assert np.array_equal(obs[w], np.stack([o[a] for a in s.unwrapped.possible_agents]))
            assert np.array_equal(rew[w], np.array([r[a] for a in s.unwrapped.possible_agents]))
