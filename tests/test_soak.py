"""Memory stays flat over resets (benchmarks.soak, reduced): what a reset builds is freed or reused.

Measured with ``tracemalloc`` (objects and numpy buffers still alive), not resident memory: in a test
worker that ran other tests first, the allocator's freed arenas absorb even a planted leak of MBs.
"""

from __future__ import annotations

import pytest

from benchmarks import soak

RANDOM = {"n_agents": 6, "n_obstacles": 6}  # obstacles and starts change at every reset: the filter is rebuilt


@pytest.mark.slow
def test_shielded_env_memory_is_flat_over_resets_of_a_changing_layout():
    kb = soak.traced_growth_kb("random", RANDOM, True, warmup=100, episodes=250, episode_steps=3)
    # 250 rebuilds of the filter: well under 128 kB still alive after them (one filter and its batches are
    # ~40 kB: keeping them would leave ~10 MB)
    assert kb < 128.0, kb


def test_the_soak_measure_sees_a_leak(monkeypatch):
    """The measure above can fail: a wrapper that keeps every filter it builds is caught."""
    from shields import NCBFShield

    kept = []
    orig = NCBFShield.filter_for

    def leaky(cls, world, config, previous=None):
        f = orig.__func__(cls, world, config, previous)
        kept.append(f)
        return f

    monkeypatch.setattr(NCBFShield, "filter_for", classmethod(leaky))
    kb = soak.traced_growth_kb("random", RANDOM, True, warmup=20, episodes=40, episode_steps=2)
    assert len(kept) >= 100 and kb > 1024.0, kb
