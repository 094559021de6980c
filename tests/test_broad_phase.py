"""The grid broad phase returns exactly the pairs an all-pairs test returns (convex_nav.broad_phase)."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from convex_nav.broad_phase import grid_pairs, pair_index, pairs_within
from convex_nav.env import ConvexNavEnv

SETTINGS = settings(max_examples=150, deadline=None)


def all_pairs(P: np.ndarray, n: int, radii: np.ndarray, radius: float) -> np.ndarray:
    """The reference: every pair tested, in pair-list order."""
    N = P.shape[0]
    out = [(i, j) for i in range(n) for j in range(i + 1, n)] + [(i, j) for i in range(n) for j in range(n, N)]
    keep = [(i, j) for i, j in out
            if np.sqrt((P[i, 0] - P[j, 0]) ** 2 + (P[i, 1] - P[j, 1]) ** 2) - radii[i] - radii[j] <= radius]
    return np.array(keep, dtype=np.int64).reshape(-1, 2)


@st.composite
def worlds(draw: st.DrawFn) -> tuple[np.ndarray, int, np.ndarray, float]:
    n = draw(st.integers(1, 40))
    m = draw(st.integers(0, 12))
    scale = draw(st.sampled_from([1e-6, 1e-2, 1.0, 30.0, 1e4, 1e8]))
    seed = draw(st.integers(0, 2**32 - 1))
    rng = np.random.default_rng(seed)
    clustered = draw(st.booleans())
    spread = scale * (1.0 if clustered else 10.0 * np.sqrt(n + m))
    P = np.column_stack([rng.uniform(-spread, spread, (n + m, 2)), rng.uniform(-np.pi, np.pi, n + m)])
    radii = scale * rng.uniform(0.05, 1.0, n + m)
    radius = scale * draw(st.sampled_from([0.0, 0.1, 1.0, 5.0, 50.0]))
    if draw(st.booleans()) and n >= 2:  # a pair exactly at the cut-off (dyadic values: no roundoff)
        radii[0], radii[1], radius = 0.5 * scale, 0.25 * scale, 1.0 * scale
        P[1, :2] = P[0, :2] + np.array([1.75 * scale, 0.0])
    return P, n, radii, float(radius)


@SETTINGS
@given(worlds())
def test_pairs_within_is_the_all_pairs_test(world: tuple[np.ndarray, int, np.ndarray, float]) -> None:
    P, n, radii, radius = world
    got = pairs_within(P, n, radii, radius)
    want = all_pairs(P, n, radii, radius)
    assert np.array_equal(got, want)


@SETTINGS
@given(worlds())
def test_grid_pairs_propose_each_close_pair_once(world: tuple[np.ndarray, int, np.ndarray, float]) -> None:
    P, n, radii, radius = world
    k, cand = grid_pairs(P, n, radii, radius)
    found = {tuple(p) for p in cand[:k].tolist()}
    assert len(found) == k  # no pair twice
    assert all(i < n and i < j < P.shape[0] for i, j in found)
    assert {tuple(p) for p in all_pairs(P, n, radii, radius).tolist()} <= found


@pytest.mark.parametrize(("n", "m"), [(16, 0), (16, 1), (4, 60), (4, 61)])
def test_small_worlds_tested_directly_are_the_grids_pairs(n: int, m: int) -> None:
    """Either side of ``SMALL_WORLD`` (every pair tested directly at or below it, the grid above): the
    same pairs, in pair-list order, as the all-pairs reference."""
    from convex_nav.broad_phase import SMALL_WORLD

    assert (n * (n + m) <= SMALL_WORLD) == (m in (0, 60))
    rng = np.random.default_rng(n + m)
    P = np.column_stack([rng.uniform(-6, 6, (n + m, 2)), rng.uniform(-np.pi, np.pi, n + m)])
    radii = rng.uniform(0.2, 1.0, n + m)
    got = pairs_within(P, n, radii, 1.5)
    assert got.shape[0] > 5 and np.array_equal(got, all_pairs(P, n, radii, 1.5))


def test_exactly_at_the_cut_off_counts_and_just_beyond_does_not() -> None:
    radii = np.array([0.5, 0.25, 0.5])
    P = np.zeros((3, 3))
    P[1, 0] = 1.75  # gap exactly 1.0
    P[2, 0] = -np.nextafter(2.0, np.inf)  # gap to agent 0 a hair above 1.0 (obstacle 0)
    assert pairs_within(P, 2, radii, 1.0).tolist() == [[0, 1]]
    assert pairs_within(P, 2, radii, np.nextafter(1.0, 0.0)).tolist() == []


def test_far_apart_worlds_find_nothing_and_one_cell_finds_everything() -> None:
    rng = np.random.default_rng(3)
    P = np.column_stack([np.arange(50) * 1e3, np.zeros(50), np.zeros(50)])
    assert pairs_within(P, 50, np.ones(50), 5.0).shape == (0, 2)
    P = np.column_stack([rng.uniform(-1, 1, (30, 2)), np.zeros(30)])
    assert pairs_within(P, 20, np.ones(30), 1e9).shape == (20 * 19 // 2 + 20 * 10, 2)


@pytest.mark.parametrize(("n", "m"), [(1, 0), (1, 3), (5, 0), (7, 4)])
def test_pair_index_is_the_environments_pair_list(n: int, m: int) -> None:
    ii, jj = np.triu_indices(n, 1)
    pairs = list(zip(ii.tolist(), jj.tolist())) + [(i, n + o) for i in range(n) for o in range(m)]
    assert [pair_index(i, j, n, m) for i, j in pairs] == list(range(len(pairs)))


def test_env_near_pairs_are_the_all_pairs_bound_test() -> None:
    """The environment's near list is every pair whose broad-phase bound is within obs_range, over a
    crowded random rollout (the bound of an agent-obstacle pair is the centre's distance to the polygon)."""
    env = ConvexNavEnv("random", n_agents=30, n_obstacles=12, obs_range=2.0, max_cycles=100)
    env.reset(seed=4)
    rng = np.random.default_rng(1)
    for _ in range(15):
        env.step({a: rng.uniform(-1, 1, env.action_dim) for a in env.agents})
        w = env.world
        n, N = len(w.agents), len(w.agents) + len(w.obstacles)
        near = np.array([pair_index(int(i), int(j), n, N - n) for i, j in env.near_pairs], dtype=np.int64)
        k = near.size
        from shapely.geometry import Point, Polygon

        want = []
        for i in range(n):
            p = w.poses[i, :2]
            for j in range(i + 1, N):
                if j < n:
                    d = np.hypot(*(w.poses[j, :2] - p)) - w.shapes[i].bounding_radius - w.shapes[j].bounding_radius
                else:
                    o = j - n
                    c, s = np.cos(w.obstacle_poses[o, 2]), np.sin(w.obstacle_poses[o, 2])
                    verts = w.obstacles[o].vertices @ np.array([[c, s], [-s, c]]) + w.obstacle_poses[o, :2]
                    d = Polygon(verts).distance(Point(p)) - w.shapes[i].bounding_radius
                if d <= 2.0 - 1e-9:
                    want.append(pair_index(i, j, n, N - n))
                elif d <= 2.0 + 1e-9:  # within roundoff of the cut-off: either way
                    want.append(-1)
        got = set(near[:k].tolist())
        assert {q for q in want if q >= 0} <= got
        assert len(got) <= len(want)
        assert list(near[:k]) == sorted(got)
