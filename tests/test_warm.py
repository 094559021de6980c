"""The shield's warm starts (shields._warm): the pairs enforced at the last step only, memory linear in them,
looked up exactly, shared between a batch and its filters."""

from __future__ import annotations

import numpy as np

import convex_nav
from convex_nav.broad_phase import pair_index
from shields.batch import FilterBatch
from shields.ncbf import NCBFFilter, ShieldConfig
from shields._warm import WarmStarts, pair_keys, warm_lookup


def test_lookup_is_a_dictionary_lookup():
    rng = np.random.default_rng(0)
    n, m = 9, 4
    allp = [(i, j) for i in range(n) for j in range(i + 1, n)] + [(i, j) for i in range(n) for j in range(n, n + m)]
    for _ in range(20):
        stored = sorted(rng.choice(len(allp), size=rng.integers(0, len(allp)), replace=False).tolist())
        sp = np.array([allp[k] for k in stored], np.int64).reshape(-1, 2)
        keys = pair_keys(sp, n, m)
        assert np.all(np.diff(keys) > 0) and all(keys[t] == pair_index(*allp[k], n, m) for t, k in enumerate(stored))
        dirs = rng.normal(size=(len(stored), 2))
        ask = np.array([allp[k] for k in sorted(rng.choice(len(allp), size=10, replace=False))], np.int64)
        ref = {tuple(p): d for p, d in zip(sp.tolist(), dirs)}
        want = np.array([ref.get(tuple(p), np.zeros(2)) for p in ask.tolist()])
        np.testing.assert_array_equal(warm_lookup(keys, dirs, ask, n, m), want)


def test_a_filter_keeps_the_pairs_of_its_last_step_only():
    """After a step the store holds exactly the step's pairs and their directions (the report's); a crowd of
    200 robots keeps a few hundred entries, not a table over all (n + m)^2 pairs of bodies."""
    scen = convex_nav.scenarios.make_scenario("random", n_agents=200, n_obstacles=25)
    lay = scen.sample(np.random.default_rng(2))
    f = NCBFFilter([a.shape for a in scen.agents], [a.dynamics for a in scen.agents], lay.obstacles,
                   lay.obstacle_poses, ShieldConfig(dt=0.1))
    u = np.zeros((f.n, f.m_max))
    _, rep = f.certify(lay.starts, u)
    keys, dirs = f.warm_starts
    assert rep.num_pairs > 100
    np.testing.assert_array_equal(keys, pair_keys(rep.pairs, f.n, len(f.obstacles)))
    np.testing.assert_array_equal(dirs, rep.pair_direction)
    np.testing.assert_allclose(np.hypot(dirs[:, 0], dirs[:, 1]), 1.0, atol=1e-12)
    N = f.n + len(f.obstacles)
    assert f._warm_store.nbytes < 0.05 * (N * N * 2 * 8)  # noqa: SLF001 (the store's size, not a table's)
    # a pose far from everything: its pairs leave the list
    X = lay.starts.copy()
    X[0, :2] = 1e6
    _, rep2 = f.certify(X, u)
    assert not np.any(rep2.pairs[:, 0] == 0) and f.warm_starts[0].shape[0] == rep2.num_pairs
    f.reset()
    assert f.warm_starts[0].shape[0] == 0


def test_store_worlds_and_in_place_writes():
    ws = WarmStarts.concatenate([(np.array([1, 4], np.int64), np.ones((2, 2))), (np.zeros(0, np.int64), np.zeros((0, 2))),
                                 (np.array([0], np.int64), np.full((1, 2), 3.0))])
    assert ws.num_worlds == 3 and ws.ptr.tolist() == [0, 2, 2, 3]
    ws.set_world(1, np.array([5, 6, 7], np.int64), np.full((3, 2), 2.0))
    assert ws.ptr.tolist() == [0, 2, 5, 6] and ws.world(2)[1].tolist() == [[3.0, 3.0]]
    ws.set_world(0, np.array([2, 3], np.int64), np.zeros((2, 2)))  # same length: in place
    assert ws.keys.tolist() == [2, 3, 5, 6, 7, 0] and ws.world(1)[0].tolist() == [5, 6, 7]


def test_a_batch_and_its_filters_share_one_store():
    scen = convex_nav.scenarios.make_scenario("circle_swap", n_agents=4)
    shapes, dyn = [a.shape for a in scen.agents], [a.dynamics for a in scen.agents]
    filters = [NCBFFilter(shapes, dyn) for _ in range(3)]
    batch = FilterBatch(filters)
    rng = np.random.default_rng(5)
    X = np.zeros((3, 4, 3))
    X[..., :2] = rng.uniform(-3, 3, (3, 4, 2))
    _, rep = batch.certify(X, np.zeros((3, 4, 3)))
    for w, f in enumerate(filters):
        assert f.warm_starts[0].shape[0] == rep.num_pairs[w]
        np.testing.assert_array_equal(f.warm_starts[1], rep.pair_direction[w])
    # world 1 alone: the batch's store has its new list, the other worlds' are untouched
    other = [tuple(a.copy() for a in filters[k].warm_starts) for k in (0, 2)]
    X1 = X[1].copy()
    X1[:, :2] *= 0.5
    _, r1 = filters[1].certify(X1, np.zeros((4, 3)))
    np.testing.assert_array_equal(batch.warm_starts.world(1)[1], r1.pair_direction)
    for k, (keys, dirs) in zip((0, 2), other):
        np.testing.assert_array_equal(filters[k].warm_starts[0], keys)
        np.testing.assert_array_equal(filters[k].warm_starts[1], dirs)
