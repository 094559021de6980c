"""Supported ranges of the environment's and the models' numbers: outside them one ValueError naming the
option, inside them every step finite (issue: dt = 1e308 was accepted and every step then raised
FloatingPointError; 1e308 speeds, radii or arenas overflowed; strings and booleans were read as numbers)."""

from __future__ import annotations

import warnings

import numpy as np
import pytest

import convex_nav
from convex_nav.dynamics import Integrator, Unicycle
from convex_nav.geometry import ConvexPolygon, DiscIntersection, Ellipse, Superellipse


@pytest.mark.parametrize("option, value", [("dt", 1e308), ("dt", 1e3 * 1.0001), ("effort_weight", 1e308),
                                           ("progress_weight", 2e6), ("obs_range", 1e300), ("v_max", 1e308),
                                           ("omega_max", 1e7), ("radius", 1e308)])
def test_env_options_beyond_the_supported_range_are_rejected(option, value):
    with pytest.raises(ValueError, match=option):
        convex_nav.parallel_env("circle_swap", n_agents=2, **{option: value})


def test_random_arena_beyond_the_range_is_rejected():
    with pytest.raises(ValueError, match="arena"):
        convex_nav.parallel_env("random", arena=1e308)


def test_the_extremes_of_the_range_step_finitely():
    env = convex_nav.parallel_env("circle_swap", n_agents=2, dt=1e3, v_max=1e6, omega_max=1e6, effort_weight=1e6,
                                  progress_weight=1e6, goal_bonus=1e6, collision_penalty=1e6)
    env.reset(seed=0)
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        for _ in range(3):
            obs, rew, *_ = env.step({a: np.ones(env.action_space(a).shape, np.float32) for a in env.agents})
            assert all(np.isfinite(o).all() for o in obs.values()) and np.isfinite(list(rew.values())).all()


@pytest.mark.parametrize("make", [lambda: Integrator(v_max=1e308), lambda: Integrator(omega_max=2e6),
                                  lambda: Unicycle(v_min=-1e308), lambda: Integrator(v_max="2"),
                                  lambda: Unicycle(omega_max=True), lambda: Unicycle(v_min="0")])
def test_model_bounds_must_be_numbers_in_range(make):
    with pytest.raises(ValueError, match="v_max|omega_max|v_min"):
        make()


@pytest.mark.parametrize("make", [lambda: Ellipse("1", 1), lambda: Ellipse(True, 1), lambda: Superellipse(1, b"2", 4),
                                  lambda: ConvexPolygon.rectangle("1", 1), lambda: ConvexPolygon.regular(4, True)])
def test_shape_sizes_must_be_numbers(make):
    with pytest.raises(ValueError):
        make()


def test_numpy_scalars_are_numbers():
    assert Ellipse(np.float32(1.0), np.int64(2)).b == 2.0
    assert Integrator(v_max=np.float64(3.0)).v_max == 3.0
    assert DiscIntersection([[0.0, 0.0]], [np.float32(1.0)]).radii[0] == 1.0
