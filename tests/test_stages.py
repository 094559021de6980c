"""The compiled QP stages (shields._stages, the default backend) against the filter's Python stages with daqp
and with the same solver from Python, on recorded shield problems: crowded, overlapping states of random worlds
(solved, relaxed and recovering steps), in the central and the split coupling."""

from __future__ import annotations

import numpy as np
import pytest

import convex_nav
from shields.ncbf import NCBFFilter, ShieldConfig
from shields.qp import DaqpBackend, GoldfarbIdnaniBackend


class _PythonStages(GoldfarbIdnaniBackend):
    """The default solver under another type: the filter's Python stages run with it (only the default
    backend itself takes the compiled path; a subclass may solve differently)."""


def _worlds(n, seed, coupling):
    scen = convex_nav.scenarios.make_scenario("random", n_agents=n, n_obstacles=2)
    shapes, dyn = [s.shape for s in scen.agents], [s.dynamics for s in scen.agents]
    lay = scen.sample(np.random.default_rng(seed))
    cfg = ShieldConfig(dt=0.1, coupling=coupling)

    def make(backend=None):
        f = NCBFFilter(shapes, dyn, lay.obstacles, lay.obstacle_poses, cfg)
        if backend is not None:
            f._backend = backend  # noqa: SLF001 (the test swaps the solver object in)
        return f

    return make


@pytest.mark.parametrize("coupling", ["central", "split"])
def test_compiled_stages_are_the_python_stages(coupling):
    n = 6
    make = _worlds(n, 3, coupling)
    compiled, python_gi, python_daqp = make(), make(_PythonStages()), make(DaqpBackend())
    rng = np.random.default_rng(11)
    statuses = set()
    for t in range(40):
        X = np.zeros((n, 3))
        X[:, :2] = rng.uniform(-2.5 if t % 2 else -4.0, 2.5 if t % 2 else 4.0, (n, 2))
        X[:, 2] = rng.uniform(-np.pi, np.pi, n)
        U = rng.uniform(-3, 3, (n, compiled.m_max)) * compiled.input_mask
        W = rng.uniform(0.5, 2.0, n) if t % 3 == 0 else None
        uc, rc = compiled.certify(X, U, W)
        ug, rg = python_gi.certify(X, U, W)
        ud, rd = python_daqp.certify(X, U, W)
        statuses.add(rc.status)
        # the same solver in Python: the same steps in the same order, so the same numbers to roundoff
        assert rc.status == rg.status and rc.fallback == rg.fallback, t
        np.testing.assert_allclose(uc, ug, atol=1e-12, err_msg=f"step {t}")
        assert rc.slack == pytest.approx(rg.slack, abs=1e-12)
        # daqp: the same QP's exact optimum (its own tolerance)
        assert rc.status == rd.status, t
        np.testing.assert_allclose(uc, ud, atol=1e-7, err_msg=f"step {t}")
        assert np.all(np.isfinite(uc)) and not rc.fallback
        # every certified row holds at the compiled answer (the period bound of the sampled formulation)
        if rc.status == "solved":
            assert np.all(rc.period_bound >= np.minimum(rc.pair_distance, np.sqrt(compiled.config.margin)) - 1e-9)
    assert "solved" in statuses and statuses & {"relaxed", "recovering"}, statuses
    assert compiled.relaxed_count == python_gi.relaxed_count > 0


def test_the_single_filter_and_a_batch_run_the_compiled_stages():
    """The default backend's filter and batch both take the compiled path; the others do not."""
    from shields.batch import FilterBatch

    make = _worlds(4, 0, "central")
    f = make()
    assert isinstance(f.backend, GoldfarbIdnaniBackend) and FilterBatch([f]).compiled
    assert not FilterBatch([make(DaqpBackend())]).compiled
    assert not FilterBatch([make(_PythonStages())]).compiled
    assert not FilterBatch([NCBFFilter(f.shapes, f.dynamics, config=ShieldConfig(backend="osqp"))]).compiled
