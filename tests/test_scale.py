"""benchmarks.scale at reduced counts (the full matrix, n = 8 ... 1024, is the benchmark's own run)."""

from __future__ import annotations

from benchmarks import scale


def test_scale_benchmark_reports_every_size_and_no_shielded_collision() -> None:
    res = scale.run((8, 32, 64), rounds=1, steps=2, warmup=1, families=scale.FAMILIES)
    for f in scale.FAMILIES:
        rows = res[f]
        assert [r["n"] for r in rows] == [8, 32, 64]
        for r in rows:
            assert r["shield_step_ms"] > 0 and r["shield_collisions"] == 0
            assert r["split"] is False  # (64 agents and fewer: the central QP)
            if f in scale.SHIELDED_ONLY:
                assert "raw_step_ms" not in r and r["steps_before"] == scale.crowd_warmup(r["n"])
            else:
                assert r["raw_step_ms"] > 0 and r["near_pairs"] >= 0
        if f not in scale.SHIELDED_ONLY:
            assert rows[-1]["near_pairs"] > rows[0]["near_pairs"]  # the crowd grows with n
        g = res[f + "_growth"]
        assert g["from_n"] == 64 and g["to_n"] == 64  # the largest size is the base here
    assert res["shielded_collisions"] == 0
    assert res["meets"] == {}  # targets are judged at n = 1024 only


def test_safety_at_scale_section_counts_certifies_and_can_fail() -> None:
    """The ``--safety`` section at reduced counts (72 robots: the split rows): the shielded episodes never
    collide, every audited period certifies > 0, the shield's own bound keeps the margin, no fallback; the same seeded episodes without the shield
    collide (so the count can fail)."""
    res = scale.safety((72,), (0.0, 0.1), episodes=1, steps=40, certify_every=5)
    assert [r["margin"] for r in res["rows"]] == [0.0, 0.1]
    for r in res["rows"]:
        assert r["split"] is True and r["certified_periods"] == 8
        assert r["collisions"] == 0 and r["fallback_steps"] == 0 and r["relaxed_steps"] == 0
        # the independent bound certifies no contact; the shield's own bound keeps the margin (h = d^2 >= margin)
        assert r["certified_min"] > 0 and r["shield_bound_min"] >= r["margin"] ** 0.5 - 1e-9
        assert r["unshielded_collisions"] > 0
    assert res["holds"] is True and res["unshielded_collisions"] > 0
