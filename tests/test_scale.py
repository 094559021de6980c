"""benchmarks.scale at reduced counts (the full matrix, n = 8 ... 1024, is the benchmark's own run)."""

from __future__ import annotations

from benchmarks import scale


def test_scale_benchmark_reports_every_size_and_no_shielded_collision() -> None:
    res = scale.run((8, 32, 64), rounds=1, steps=2, warmup=1, families=scale.FAMILIES)
    for f in scale.FAMILIES:
        rows = res[f]
        assert [r["n"] for r in rows] == [8, 32, 64]
        for r in rows:
            assert r["raw_step_ms"] > 0 and r["shield_step_ms"] > 0
            assert r["shield_collisions"] == 0
            assert r["near_pairs"] >= 0
        assert rows[-1]["near_pairs"] > rows[0]["near_pairs"]  # the crowd grows with n
        g = res[f + "_growth"]
        assert g["from_n"] == 64 and g["to_n"] == 64  # the largest size is the base here
    assert res["shielded_collisions"] == 0
    assert res["meets"] == {}  # targets are judged at n = 1024 only
