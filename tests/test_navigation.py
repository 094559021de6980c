"""The planning nominal controller (agents.navigation): its geometry against shapely and closed forms, its
paths against straight lines and walls, its passages at the doorway, its errors."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

import convex_nav
from agents.navigation import NavigationField, Navigator, _Grid, half_width, polygon_signed_distance
from convex_nav.geometry import ConvexPolygon, DiscIntersection, Ellipse, Superellipse

shapely = pytest.importorskip("shapely")
from shapely.geometry import Point, Polygon  # noqa: E402


@settings(max_examples=40, deadline=None)
@given(k=st.integers(3, 8), r=st.floats(0.2, 5.0), phase=st.floats(0, 6.3), sx=st.floats(0.3, 1.0),
       seed=st.integers(0, 2**31 - 1))
def test_polygon_signed_distance_matches_shapely(k, r, phase, sx, seed):
    V = ConvexPolygon.regular(k, r, phase=phase).vertices * np.array([1.0, sx])
    pts = np.random.default_rng(seed).uniform(-2 * r, 2 * r, (50, 2))
    got = polygon_signed_distance(pts, V)
    poly = Polygon(V)
    for p, g in zip(pts, got):
        d = poly.exterior.distance(Point(p))
        want = -d if poly.contains(Point(p)) else d
        assert g == pytest.approx(want, abs=1e-12)


def test_half_width_closed_forms():
    hw, ang = half_width(ConvexPolygon.rectangle(2.8, 0.7))
    assert hw == pytest.approx(0.35, abs=1e-9) and abs(np.sin(ang) - 1.0) < 1e-9  # measured along body y
    assert half_width(Ellipse(1.5, 0.4))[0] == pytest.approx(0.4, abs=1e-4)
    assert half_width(Superellipse(1.0, 0.5, 4))[0] == pytest.approx(0.5, abs=1e-4)
    lens = DiscIntersection(np.array([[0.0, 0.5], [0.0, -0.5]]), np.array([1.0, 1.0]))
    assert half_width(lens)[0] == pytest.approx(0.5, abs=1e-3)  # the lens is 1 m thick across y


def _field(obstacles, poses, goal, hw=0.3, res=0.1):
    grid = _Grid(obstacles, np.asarray(poses, float), 8.0, res)
    return NavigationField(grid, np.asarray(goal, float), hw, soft=0.0, falloff=1.0)


def test_free_space_path_lengths_are_euclidean_to_the_grid_error():
    f = _field([ConvexPolygon.rectangle(0.2, 0.2)], [[7.5, 7.5, 0.0]], [0.0, 0.0])  # a far-away speck
    rng = np.random.default_rng(0)
    for p in rng.uniform(-5, 5, (20, 2)):
        d = float(f.grid.sample(f.distance, p[None])[0])
        e = float(np.hypot(*p))
        # 8-connected grid paths: at most ~8.2 % longer than the straight line, plus a cell
        assert e - 0.15 <= d <= 1.083 * e + 0.15


def test_paths_go_around_a_wall_and_point_along_it():
    wall = ConvexPolygon.rectangle(0.4, 8.0)
    f = _field([wall], [[0.0, 0.0, 0.0]], [3.0, 0.0])
    p = np.array([-3.0, 0.0])
    d = float(f.grid.sample(f.distance, p[None])[0])
    # over the wall's end (4 m up) with a clearance of the half-width (0.3): at least the two tangents to the
    # inflated corners and the wall's width, at most that plus the arcs, times the 8-connected grid's excess
    shortest = 2 * np.hypot(3.0 - 0.2, 4.0) + 0.4
    assert shortest <= d <= 1.083 * (shortest + np.pi * 0.3) + 0.1
    target, remaining = f.heading_point(p, 1.0)
    step = target - p
    assert abs(step[1]) > abs(step[0])  # heads along the wall towards its end, not into it
    assert remaining == pytest.approx(d)


def test_passage_at_the_doorway_and_none_beside_a_plain_wall():
    env = convex_nav.parallel_env("narrow_gap", n_agents=2)
    env.reset(seed=0)
    w = env.unwrapped.world
    nav = Navigator()
    f = nav.fields(w)[1]  # the bar, starting east of the wall, going west
    R = w.shapes[1].bounding_radius
    axis, centre, room = f.passage(np.array([2.0, 0.0]), 2 * R, R)
    np.testing.assert_allclose(axis, [-1.0, 0.0], atol=1e-9)  # along the doorway, westwards
    assert abs(centre[1]) <= 0.1 and abs(centre[0]) <= 0.25  # the doorway's middle
    assert room == pytest.approx(0.8, abs=0.02)  # half the 1.6 m doorway
    assert f.passage(np.array([2.0, 3.5]), 1.0, R) is None  # beside the wall, far from the door


def test_navigator_gets_the_bar_through_the_door_turned_across():
    env = convex_nav.parallel_env("narrow_gap", n_agents=2)
    env.reset(seed=0)
    w = env.unwrapped.world
    nav = Navigator()
    U = nav(w)
    # the bar (integrator, long axis vertical at the start) turns towards horizontal; the ellipse drives
    assert U[1, 2] != 0.0
    assert nav(w) is not U and np.array_equal(nav(w), U)  # deterministic, fields built once
    nav.reset()
    assert nav._fields is None


@pytest.mark.parametrize("field, value", [("k_p", 0.0), ("resolution", -1.0), ("soft", -0.5), ("turn_in_place", 2.0),
                                          ("lookahead", float("nan")), ("back_up", -1.0), ("clearance", -0.1),
                                          ("narrow", -0.5), ("keep_out", -0.1), ("keep_out", float("inf")),
                                          ("parked_within", 0.0)])
def test_bad_parameters_raise_naming_them(field, value):
    with pytest.raises(ValueError, match=field):
        Navigator(**{field: value})


def test_without_obstacles_it_is_the_straight_line_controller():
    from agents.nominal import Proportional

    env = convex_nav.parallel_env("circle_swap", n_agents=4)
    env.reset(seed=3)
    w = env.unwrapped.world
    np.testing.assert_allclose(Navigator()(w), Proportional()(w), atol=1e-12)


def test_gaps_narrower_than_the_shield_margin_cost_more_than_a_short_way_round():
    """Two blocks 2 (hw + 0.2) apart: free for the half-width hw, but the shield keeps sqrt(margin) ~ 0.32 m
    from each, so the robot cannot pass. With the ``narrow`` band (cells within 0.5 m of the half-width
    cost up to BLOCKED_COST) the path goes round the blocks; without it, through the gap. An enclosed
    gap stays the way through."""
    hw = 0.3
    block = ConvexPolygon.rectangle(1.0, 1.0)
    gap = 2 * (hw + 0.2)
    poses = [[0.0, 0.5 + gap / 2, 0.0], [0.0, -0.5 - gap / 2, 0.0]]
    p, goal = np.array([-3.0, 0.0]), [3.0, 0.0]

    def field(obstacles, poses, narrow):
        grid = _Grid(obstacles, np.asarray(poses, float), 8.0, 0.1)
        return NavigationField(grid, np.asarray(goal, float), hw, soft=0.0, falloff=1.0, narrow=narrow)

    through, banded = field([block, block], poses, 0.0), field([block, block], poses, 0.5)
    d_through = float(through.grid.sample(through.distance, p[None])[0])
    d_round = float(banded.grid.sample(banded.distance, p[None])[0])
    assert d_through <= 6.0 * 1.01 + 0.1  # straight through the gap
    # round the pair of blocks (2 m + the gap tall): at least the tangents to the inflated outer corners
    assert d_round >= 2 * np.hypot(3.0 - 0.5, 1.0 + gap / 2 + hw) + 1.0 - 0.2
    target, _ = banded.heading_point(p, 1.0)
    assert abs(target[1]) > 0.3  # heads for one end, not into the gap
    # the same gap in a wall across the whole grid: no way round, the path goes through
    wall = ConvexPolygon.rectangle(1.0, 20.0)
    wposes = [[0.0, 10.0 + gap / 2, 0.0], [0.0, -10.0 - gap / 2, 0.0]]
    enclosed = field([wall, wall], wposes, 0.5)
    target, remaining = enclosed.heading_point(p, 1.0)
    assert remaining < 1e5 and abs(target[1]) < 0.3


def test_navigator_fields_carry_the_narrow_band():
    env = convex_nav.parallel_env("random", n_agents=3, n_obstacles=3)
    env.reset(seed=1)
    w = env.unwrapped.world
    nav = Navigator()
    f = nav.fields(w)[0]
    hw = half_width(w.shapes[0])[0]
    ref = NavigationField(f.grid, w.goals[0], hw, nav.soft, nav.falloff * w.shapes[0].bounding_radius, nav.narrow)
    plain = NavigationField(f.grid, w.goals[0], hw, nav.soft, nav.falloff * w.shapes[0].bounding_radius)
    np.testing.assert_array_equal(f.distance, ref.distance)
    assert nav.narrow == 0.5 and not np.array_equal(f.distance, plain.distance)


def test_a_unicycle_backing_up_before_a_passage_turns_its_body_onto_the_axis():
    from convex_nav.dynamics import Unicycle

    nav = Navigator()
    body = Ellipse(1.5, 0.4)
    dyn = Unicycle()
    lo, hi = np.asarray(dyn.u_low, float), np.asarray(dyn.u_high, float)
    axis, centre, room = np.array([1.0, 0.0]), np.array([0.0, 0.0]), 0.8
    for heading in (-0.3, 0.3):
        x = np.array([-2.0, 0.2, heading])  # too close to turn, and too wide across at this heading
        u = nav._back_up(x, np.array([1.0, 0.0]), (axis, centre, room), body.bounding_radius, body.boundary(64), lo, hi)
        assert u[0] < 0.0  # backs away
        assert np.sign(u[1]) == -np.sign(heading)  # and turns the long axis along the passage
    x = np.array([-2.0, 0.0, 0.0])  # already along the axis: it fits, the input is left alone
    u0 = np.array([1.0, 0.1])
    np.testing.assert_array_equal(
        nav._back_up(x, u0, (axis, centre, room), body.bounding_radius, body.boundary(64), lo, hi), u0)


def _sample_reference(g, values, points):
    u = np.clip((points - g.origin) / g.resolution, 0.0, g.m - 1 - 1e-9)
    i0 = np.floor(u).astype(np.int64)
    f = u - i0
    V = values.reshape(g.m, g.m)
    i, j = i0[:, 0], i0[:, 1]
    fx, fy = f[:, 0], f[:, 1]
    return ((V[i, j] * (1 - fx) + V[i + 1, j] * fx) * (1 - fy) + (V[i, j + 1] * (1 - fx) + V[i + 1, j + 1] * fx) * fy)


def _trace_reference(f, p, length):
    g = f.grid
    cell = g.index(p)
    out = [np.asarray(p, dtype=np.float64)]
    steps = max(1, int(np.ceil(length / g.resolution)))
    travelled = 0.0
    while steps > 0 and travelled < length:
        nxt = f.next_cell[cell]
        if nxt < 0:
            break
        q = g.points[nxt]
        travelled += float(np.hypot(*(q - out[-1])))
        out.append(q)
        cell = int(nxt)
        steps -= 1
    if f.next_cell[cell] < 0 and f.reachable[cell] and len(out) > 1:
        out[-1] = f.goal
    return np.array(out)


def test_compiled_sampling_and_tracing_are_the_numpy_formulas_bit_for_bit():
    wall = ConvexPolygon.rectangle(0.4, 8.0)
    f = _field([wall], [[0.0, 0.0, 0.3]], [3.0, 0.5])
    rng = np.random.default_rng(4)
    pts = rng.uniform(-10.0, 10.0, (500, 2))  # some beyond the grid's 8 m (clamped)
    for values in (f.distance, f.grid.clearance):
        np.testing.assert_array_equal(f.grid.sample(values, pts), _sample_reference(f.grid, values, pts))
    for p in pts[:100]:
        for length in (0.05, 1.0, 3.0, 30.0):
            np.testing.assert_array_equal(f.trace(p, length), _trace_reference(f, p, length))
    np.testing.assert_array_equal(f.trace(np.array([3.0, 0.5]), 2.0)[-1], [3.0, 0.5])  # at the goal


def test_a_robot_parked_at_its_goal_is_kept_out_of_the_others_fields_while_it_is_there():
    env = convex_nav.parallel_env("random", n_agents=3, n_obstacles=3)
    env.reset(seed=1)
    w = env.unwrapped.world
    nav = Navigator()
    plain = [f.distance.copy() for f in nav.fields(w)]  # nobody at the goal yet: the static fields
    parked = dataclasses.replace(w, poses=w.poses.copy())
    parked.poses[1, :2] = w.goals[1] + 0.2  # robot 1 within parked_within (0.5 m) of its goal
    f = nav.fields(parked)
    g = f[0].grid
    hw = half_width(w.shapes[0])[0]
    reach = w.shapes[1].bounding_radius + hw + nav.keep_out
    ref = NavigationField(g, w.goals[0], hw, nav.soft, nav.falloff * w.shapes[0].bounding_radius, nav.narrow,
                          [(w.goals[1], reach)])
    np.testing.assert_array_equal(f[0].distance, ref.distance)
    np.testing.assert_array_equal(f[1].distance, plain[1])  # the parked robot's own field is unchanged
    inside = np.hypot(*(g.points - w.goals[1]).T) < reach
    assert inside.any() and np.all(f[0].distance[inside] >= plain[0][inside])
    assert np.any(f[0].distance[inside] > plain[0][inside] + 1.0)  # dearer to cross by metres
    np.testing.assert_array_equal(nav.fields(w)[0].distance, plain[0])  # robot 1 gone: the static field again
    off = Navigator(keep_out=None)
    np.testing.assert_array_equal(off.fields(parked)[0].distance, plain[0])


def test_robots_go_round_a_robot_parked_on_their_way():
    """``random`` 6/4, seed 2046 (found in the failure analysis of docs/deadlock-resolution.md): a unicycle
    pushed off its goal by a robot passing comes back and finds that robot parked at its own goal in its way;
    without the keep-out (``Navigator(keep_out=None)``) the episode timed out, every robot but it at its goal.
    With it, every robot reaches its goal under the shield, without a contact."""
    from shields import NCBFShield
    from agents.policy import ScriptedPolicy
    from train.evaluate import run_episode

    env = NCBFShield(convex_nav.parallel_env("random", n_agents=6, n_obstacles=4, max_cycles=300))
    rec, _ = run_episode(env, ScriptedPolicy(Navigator()), 2046)
    assert rec.finished and rec.collision_events == 0 and rec.min_h > 0.0
