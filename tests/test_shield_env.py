"""The shield wrappers on the real environment: PettingZoo compliance, infos, bad input, pickling,
and an end-to-end safety check through env.step."""

from __future__ import annotations

import cloudpickle
import numpy as np
import pytest
from pettingzoo.test import parallel_api_test, parallel_seed_test

from agents.nominal import StraightLine
from convex_nav.env import parallel_env
from convex_nav.scenarios import SCENARIOS
from shields import CircleCBFShield, NCBFShield, NoShield, make_shield

SHIELD_KEYS = {"u_nominal", "u_safe", "correction", "intervened", "h_min", "status", "fallback", "colliding"}


@pytest.mark.parametrize("scenario", sorted(SCENARIOS))
@pytest.mark.parametrize("shield", ["ncbf", "circle", "none"])
def test_pettingzoo_api_and_seed(scenario, shield):
    parallel_api_test(make_shield(parallel_env(scenario=scenario), shield), num_cycles=30)
    parallel_seed_test(lambda: make_shield(parallel_env(scenario=scenario), shield))


def _inputs_to_actions(env, U):
    raw = env.unwrapped
    return {a: raw.input_to_action(a, U[i, : raw.world.dynamics[i].input_dim]) for i, a in enumerate(raw.agents)}


def test_infos_carry_the_report_and_the_projection_is_applied():
    env = NCBFShield(parallel_env(scenario="paper_convex"))
    env.reset(seed=0)
    ctrl = StraightLine()
    seen_intervention = False
    for _ in range(200):
        U = ctrl(env.world)
        before = env.world.poses
        obs, rew, term, trunc, infos = env.step(_inputs_to_actions(env, U))
        for i, a in enumerate(env.agents):
            info = infos[a]["shield"]
            assert SHIELD_KEYS <= set(info) and "timings" not in info
            np.testing.assert_allclose(info["u_nominal"][: len(U[i])], U[i], atol=1e-5)
            seen_intervention |= info["intervened"]
        # the env integrated the safe input, not the nominal one
        dyn = env.world.dynamics
        us = np.array([infos[a]["shield"]["u_safe"] for a in env.agents])
        after = env.world.poses
        for i, d in enumerate(dyn):
            expect = d.step_batch(before[i : i + 1], us[i : i + 1, : d.input_dim], env.world.dt,
                                  env.world.substeps)[0]
            np.testing.assert_allclose(after[i, :2], expect[:2], atol=1e-5)
        if all(term.values()) or all(trunc.values()):
            break
    assert seen_intervention


def test_end_to_end_no_collision_through_env_step():
    for scenario in ("paper_convex", "circle_swap"):
        env = NCBFShield(parallel_env(scenario=scenario))
        raw_events = 0
        for seed in range(3):
            env.reset(seed=seed)
            for _ in range(250):
                obs, rew, term, trunc, infos = env.step(_inputs_to_actions(env, StraightLine()(env.world)))
                assert all(infos[a]["cost"] == 0.0 for a in infos)
                if all(trunc.values()) or all(term.values()):
                    break
            raw_events += sum(infos[a]["collisions"] for a in infos)
        assert raw_events == 0
        # the same nominal without the shield collides
        env = NoShield(parallel_env(scenario=scenario))
        env.reset(seed=0)
        total = 0
        for _ in range(250):
            obs, rew, term, trunc, infos = env.step(_inputs_to_actions(env, StraightLine()(env.world)))
            total = sum(infos[a]["collisions"] for a in infos)
            if all(trunc.values()) or all(term.values()):
                break
        assert total > 0, scenario


def test_bad_actions_raise_naming_the_agent_and_leave_state_untouched():
    env = NCBFShield(parallel_env(scenario="paper_convex"))
    env.reset(seed=0)
    before = env.world.poses
    acts = {a: np.zeros(env.action_space(a).shape, dtype=np.float32) for a in env.agents}
    bad = dict(acts)
    bad["agent_2"] = np.full_like(acts["agent_2"], np.nan)
    with pytest.raises(ValueError, match="agent_2"):
        env.step(bad)
    with pytest.raises(ValueError, match="ghost"):
        env.step({**acts, "ghost": acts["agent_0"]})
    missing = dict(acts)
    missing.pop("agent_4")
    with pytest.raises(ValueError, match="agent_4"):
        env.step(missing)
    np.testing.assert_array_equal(env.world.poses, before)
    env.step(acts)  # still usable


def test_unknown_shield_options_and_names():
    with pytest.raises(ValueError, match="valid"):
        NCBFShield(parallel_env(scenario="paper_convex"), alpah=1.0)
    with pytest.raises(ValueError, match="shield"):
        make_shield(parallel_env(scenario="paper_convex"), "magic")
    with pytest.raises(ValueError, match="alpha"):
        NCBFShield(parallel_env(scenario="paper_convex"), alpha=-1.0)


@pytest.mark.parametrize("cls", [NCBFShield, CircleCBFShield])
def test_cloudpickle_copies_step_identically(cls):
    env = cls(parallel_env(scenario="circle_swap"), backend="osqp")
    env.reset(seed=3)
    acts = _inputs_to_actions(env, StraightLine()(env.world))
    env.step(acts)
    copy = cloudpickle.loads(cloudpickle.dumps(env))
    o1 = env.step(acts)[0]
    o2 = copy.step(acts)[0]
    for a in o1:
        np.testing.assert_allclose(o1[a], o2[a], atol=1e-6)


def test_timings_only_behind_the_flag():
    env = NCBFShield(parallel_env(scenario="paper_convex"), timings=True)
    env.reset(seed=0)
    infos = env.step(_inputs_to_actions(env, StraightLine()(env.world)))[4]
    assert set(infos["agent_0"]["shield"]["timings"]) >= {"distance_s", "qp_s", "total_s"}
