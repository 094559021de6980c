"""The shield's guarantee over the closed-loop matrix of ``benchmarks.safety`` at reduced counts (the full
counts are a benchmark run): every scenario x margin {0, 0.01, 0.1} x dt {0.05, 0.1, 0.2} x input bounds
{as given, doubled}, the adversarial straight-at-the-goal policy through ``env.step``: no collision, a
positive certified lower bound of the distance over every period, no fallback; the same episodes without
the shield collide; worlds that start overlapped separate and never get deeper; unicycles that cannot
stop are rejected."""

from __future__ import annotations

import pytest

from benchmarks.safety import run


@pytest.mark.slow
def test_reduced_safety_matrix():
    res = run(episodes=1, steps=150, unshielded=1, scenarios=["paper_convex", "paper_polytope", "circle_swap",
                                                             "narrow_gap", "random"])
    s = res["summary"]
    assert s["combinations"] == 5 * 3 * 3 * 2
    assert s["collision_events"] == 0
    assert s["certified_min"] > 0.0
    assert s["fallback_steps"] == 0
    # without the shield the same nominal collides in most combinations (the doorway needs longer runs)
    assert s["combinations_where_unshielded_collides"] >= 0.75 * s["combinations"]
    assert s["overlapped_episodes"] >= 4
    assert s["overlapped_deeper_than_start"] == 0 and s["overlapped_collisions_after_separation"] == 0
    assert s["overlapped_max_steps_to_separate"] <= 150
    assert res["cannot_stop"].startswith("rejected") and "stops" in res["cannot_stop"]
