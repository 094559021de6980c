"""The shield wrappers on the real environment: PettingZoo compliance, infos, bad input, pickling,
and an end-to-end safety check through env.step."""

from __future__ import annotations

from dataclasses import dataclass
from typing import ClassVar

import cloudpickle
import numpy as np
import pytest
from pettingzoo.test import parallel_api_test, parallel_seed_test

from agents.nominal import StraightLine
from convex_nav.dynamics import Integrator, Unicycle
from convex_nav.env import ConvexNavEnv, parallel_env
from convex_nav.geometry import ConvexPolygon, Ellipse
from convex_nav.scenarios import SCENARIOS, AgentSpec, Layout, Scenario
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


@dataclass(frozen=True)
class OddBounds(Scenario):
    """Four robots crossing at the origin with input bounds that are not powers of two (a round trip through
    normalised actions, ``(u - mid) / half * half + mid``, is then off by an ulp now and then)."""

    name: ClassVar[str] = "odd_bounds"

    def _agents(self) -> list[AgentSpec]:
        sq = ConvexPolygon.rectangle(1.0, 0.6)
        return [AgentSpec(sq, Integrator(v_max=1.3, omega_max=0.7)), AgentSpec(Ellipse(0.6, 0.4), Unicycle(v_max=1.7, omega_max=1.1)),
                AgentSpec(sq, Integrator(v_max=0.9, omega_max=0.3)), AgentSpec(Ellipse(0.5, 0.3), Unicycle(v_max=1.1, omega_max=0.9, v_min=-0.3))]

    def sample(self, rng: np.random.Generator) -> Layout:
        starts = [[-4, 0.1, 0], [0.1, -4, np.pi / 2], [4, -0.1, np.pi], [-0.1, 4, -np.pi / 2]]
        return Layout(starts, [[4, 0], [0, 4], [-4, 0], [0, -4]])

    @property
    def extent(self) -> float:
        return 8.0


@pytest.mark.parametrize("shield, options", [(NCBFShield, {}), (NCBFShield, {"deadlock": False}), (CircleCBFShield, {})])
def test_the_env_holds_the_certified_inputs_exactly(shield, options):
    """No round trip through normalised actions: the inputs the models hold are the filter's ``u_safe``
    bit for bit (through actions they are an ulp off in some steps: checked below, so the test can fail);
    over another wrapper the env steps the hook's actions, the same inputs up to that ulp."""
    env = shield(ConvexNavEnv(OddBounds(), max_cycles=80), **options)
    outer = shield(NoShield(ConvexNavEnv(OddBounds(), max_cycles=80)), **options)
    ctrl = StraightLine()
    env.reset(seed=0)
    outer.reset(seed=0)
    raw, raw_outer = env.unwrapped, outer.unwrapped
    corrected = round_trip_off = 0
    while env.agents:
        acts = _inputs_to_actions(env, ctrl(env.world))
        _, _, _, _, infos = env.step(acts)
        _, _, _, _, infos_outer = outer.step(acts)
        us = np.array([infos[a]["shield"]["u_safe"] for a in raw.possible_agents])
        assert np.array_equal(raw.last_inputs, us)
        corrected += sum(bool(infos[a]["shield"]["intervened"]) for a in raw.possible_agents)
        round_trip_off += not np.array_equal(raw.actions_to_inputs(raw.inputs_to_actions(us)), us)
        us_outer = np.array([infos_outer[a]["shield"]["u_safe"] for a in raw.possible_agents])
        np.testing.assert_allclose(raw_outer.last_inputs, us_outer, rtol=0, atol=1e-14)  # via actions
        np.testing.assert_allclose(raw_outer.poses, raw.poses, rtol=0, atol=1e-9)
    assert corrected > 20 and round_trip_off > 0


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


@pytest.mark.parametrize("shield", ["ncbf", "circle", "none"])
def test_info_arrays_are_each_steps_own(shield):
    """The infos' input arrays belong to their step: distinct per key and agent, unchanged by later steps,
    and writing into them changes nothing the wrapper or the env holds."""
    env = make_shield(parallel_env(scenario="circle_swap", n_agents=3), shield)
    raw = env.unwrapped
    env.reset(seed=0)
    rng = np.random.default_rng(1)
    acts = [{a: rng.uniform(-1, 1, raw.action_dim).astype(np.float32) for a in env.agents} for _ in range(2)]
    infos = env.step(acts[0])[4]
    kept = {a: (infos[a]["shield"]["u_nominal"].copy(), infos[a]["shield"]["u_safe"].copy()) for a in raw.agents}
    applied = raw.last_inputs.copy()
    for a in raw.agents:
        d = infos[a]["shield"]
        assert not np.shares_memory(d["u_nominal"], d["u_safe"])
        d["u_nominal"] += 1.0
        d["u_safe"] += 1.0
    assert np.array_equal(raw.last_inputs, applied)
    infos2 = env.step(acts[1])[4]
    for a in raw.agents:
        np.testing.assert_array_equal(infos[a]["shield"]["u_nominal"], kept[a][0] + 1.0)
        np.testing.assert_array_equal(infos[a]["shield"]["u_safe"], kept[a][1] + 1.0)
        assert not np.shares_memory(infos[a]["shield"]["u_safe"], infos2[a]["shield"]["u_safe"])


def test_noshield_infos_are_the_applied_inputs():
    env = NoShield(parallel_env(scenario="circle_swap", n_agents=3))
    raw = env.unwrapped
    env.reset(seed=0)
    rng = np.random.default_rng(0)
    for _ in range(5):
        acts = {a: rng.uniform(-1.5, 1.5, raw.action_dim).astype(np.float32) for a in env.agents}
        infos = env.step(acts)[4]
        for i, a in enumerate(raw.possible_agents):
            d = infos[a]["shield"]
            lo, hi = raw.world.dynamics[i].u_low, raw.world.dynamics[i].u_high
            m = len(lo)
            expect = lo + (np.clip(acts[a][:m].astype(np.float64), -1, 1) + 1) / 2 * (hi - lo)
            np.testing.assert_allclose(d["u_nominal"][:m], expect, atol=1e-12)
            assert not d["u_nominal"][m:].any()
            np.testing.assert_array_equal(d["u_safe"], d["u_nominal"])
            d["u_safe"][0] += 1.0  # distinct arrays
            assert d["u_safe"][0] != d["u_nominal"][0]
            assert (d["correction"], d["intervened"], d["h_min"], d["status"], d["fallback"], d["colliding"]) == (
                0.0, False, np.inf, "none", False, False)
            assert (infos[a]["shield_correction"], infos[a]["shield_intervened"], infos[a]["shield_h_min"],
                    infos[a]["shield_fallback"]) == (0.0, False, np.inf, False)


@pytest.mark.parametrize("scenario,reused", [("circle_swap", True), ("random", False)])
def test_filter_reset_across_episodes_equals_a_new_filter(scenario, reused):
    """The wrapper resets its filter at reset when the obstacles stay (else builds a new one); the episodes
    are bit for bit those of a wrapper that builds a new filter at every reset."""
    kw = {"n_agents": 4, "radius": 4.0} if scenario == "circle_swap" else {}
    a = NCBFShield(parallel_env(scenario=scenario, max_cycles=25, **kw))
    b = NCBFShield(parallel_env(scenario=scenario, max_cycles=25, **kw))
    a.reset(seed=0)
    b.reset(seed=0)
    first = a.filter
    for episode in range(3):
        if episode:
            b.filter = None  # nothing to reuse: a new filter
            a.reset()
            b.reset()
            assert (a.filter is first) == reused
        while a.agents:
            acts = _inputs_to_actions(a, StraightLine()(a.world))
            oa, ra, *_, ia = a.step(acts)
            ob, rb, *_, ib = b.step(acts)
            for ag in oa:
                np.testing.assert_array_equal(oa[ag], ob[ag])
                np.testing.assert_array_equal(ia[ag]["shield"]["u_safe"], ib[ag]["shield"]["u_safe"])
                assert ra[ag] == rb[ag]
    assert a.filter.steps == 25
