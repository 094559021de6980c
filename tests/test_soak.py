"""Memory stays flat over resets (benchmarks.soak, reduced): what a reset builds is freed or reused."""

from __future__ import annotations

import pytest

from benchmarks import soak


@pytest.mark.slow
def test_shielded_env_memory_is_flat_over_resets_of_a_changing_layout():
    # random: obstacles and starts change at every reset, so the shield's filter is rebuilt every time
    r = soak.soak_parallel("random", {"n_agents": 6, "n_obstacles": 6}, True, episodes=800, episode_steps=5)
    assert r["resets"] == 800
    # after the first quarter (warm-up), 600 rebuilds of the filter: well under one MB (one filter and its
    # batches are ~40 kB: keeping them would add ~24 MB)
    assert r["growth_after_warmup_mb"] < 1.0, r


def test_the_soak_measure_sees_a_leak(monkeypatch):
    """The measure above can fail: a wrapper that keeps every filter it builds grows by MBs."""
    from shields import NCBFShield

    kept = []
    orig = NCBFShield.filter_for

    def leaky(cls, world, config, old=None):
        f = orig.__func__(cls, world, config, old)
        kept.append((f, bytearray(20000)))  # (the filter and 20 kB more, as a leak of solver workspaces would)
        return f

    monkeypatch.setattr(NCBFShield, "filter_for", classmethod(leaky))
    r = soak.soak_parallel("random", {"n_agents": 6, "n_obstacles": 6}, True, episodes=200, episode_steps=2)
    assert len(kept) >= 200 and r["growth_after_warmup_mb"] > 2.0, r
