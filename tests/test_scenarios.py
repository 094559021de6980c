"""Scenario specs: the registry matches the files, options are validated, layouts are feasible."""

from __future__ import annotations

import pkgutil
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

import convex_nav.scenarios as scen_pkg
from convex_nav.distance import min_distance
from convex_nav.dynamics import Integrator, Unicycle
from convex_nav.geometry import ConvexPolygon, DiscIntersection, Ellipse, Superellipse
from convex_nav.scenarios import SCENARIOS, Layout, Scenario, check_layout, make_scenario, scenario_options

NAMES = list(SCENARIOS)


def test_registry_matches_the_scenario_files() -> None:
    files = {m.name for m in pkgutil.iter_modules(scen_pkg.__path__) if not m.name.startswith("_")}
    assert files == set(SCENARIOS)
    for name in SCENARIOS:
        cls = SCENARIOS[name]
        assert issubclass(cls, Scenario)
        assert cls.name == name
        assert cls.__module__ == f"convex_nav.scenarios.{name}"


def test_unknown_scenario_lists_the_registered_ones() -> None:
    with pytest.raises(ValueError) as exc:
        make_scenario("nope")
    for name in NAMES:
        assert name in str(exc.value)


@pytest.mark.parametrize("name", NAMES)
def test_unknown_option_lists_the_valid_ones(name: str) -> None:
    with pytest.raises(ValueError) as exc:
        make_scenario(name, not_an_option=1)
    assert "not_an_option" in str(exc.value)
    for opt in scenario_options(name):
        assert opt in str(exc.value)


@pytest.mark.parametrize(
    "name, option, value",
    [
        ("circle_swap", "n_agents", 1),
        ("circle_swap", "n_agents", 2.5),
        ("circle_swap", "radius", -3.0),
        ("paper_convex", "semi_major", float("nan")),
        ("paper_convex", "start_jitter", -0.1),
        ("random", "n_obstacles", -1),
        ("random", "arena", 0.0),
        ("narrow_gap", "gap", 0.5),  # narrower than the robots: infeasible
        ("narrow_gap", "gap", 3.5),  # wider than the bounding discs: no longer the point
        ("narrow_gap", "n_agents", 3),
        ("circle_swap", "n_agents", 1025),
        ("random", "n_agents", 1025),
        ("random", "n_obstacles", 257),
    ],
)
def test_bad_option_values_name_the_option(name: str, option: str, value: object) -> None:
    with pytest.raises(ValueError, match=option):
        make_scenario(name, **{option: value})


@pytest.mark.parametrize(("name", "options"), [("circle_swap", {"n_agents": 1024}),
                                               ("random", {"n_agents": 1024, "n_obstacles": 128})])
def test_scenarios_at_1024_agents_are_feasible(name: str, options: dict[str, int]) -> None:
    """The scale of GCBF+'s evaluation: 1024 robots (random: at the constant density of its arena rule)."""
    s = make_scenario(name, **options)
    lay = s.sample(np.random.default_rng(0))
    radii = np.array([a.shape.bounding_radius for a in s.agents])
    for xy in (lay.starts[:, :2], lay.goals):
        d = np.hypot(*(xy[:, None, :] - xy[None, :, :]).transpose(2, 0, 1))
        np.fill_diagonal(d, np.inf)
        assert (d > radii[:, None] + radii[None, :]).all()  # no two bounding discs overlap
    if name == "random":
        orad = np.array([o.bounding_radius for o in lay.obstacles])
        d = np.hypot(*(lay.starts[:, None, :2] - lay.obstacle_poses[None, :, :2]).transpose(2, 0, 1))
        assert (d > radii[:, None] + orad[None, :]).all()
        assert s.arena_half_width == pytest.approx(2.5 * np.sqrt(1024 + 128))


@pytest.mark.parametrize("name", NAMES)
@pytest.mark.parametrize("seed", [0, 1, 2])
def test_layouts_are_feasible_and_seeded(name: str, seed: int) -> None:
    s = make_scenario(name)
    lay = s.sample(np.random.default_rng(seed))
    n = s.num_agents
    assert lay.starts.shape == (n, 3) and lay.goals.shape == (n, 2)
    assert lay.obstacle_poses.shape == (len(lay.obstacles), 3)
    assert all(isinstance(o, ConvexPolygon) for o in lay.obstacles)
    check_layout(s, lay)  # raises on any overlap
    again = s.sample(np.random.default_rng(seed))
    assert np.array_equal(lay.starts, again.starts) and np.array_equal(lay.goals, again.goals)
    assert np.array_equal(lay.obstacle_poses, again.obstacle_poses)
    # everything inside the scenario's extent
    assert np.all(np.abs(lay.starts[:, :2]) <= s.extent) and np.all(np.abs(lay.goals) <= s.extent)


def test_paper_convex_is_fig_1b() -> None:
    s = make_scenario("paper_convex")
    shapes = [a.shape for a in s.agents]
    dyn = [a.dynamics for a in s.agents]
    assert isinstance(shapes[0], Superellipse) and (shapes[0].a, shapes[0].b, shapes[0].p) == (1.5, 1.0, 4)
    assert isinstance(shapes[4], Superellipse) and (shapes[4].a, shapes[4].b, shapes[4].p) == (2.0, 1.0, 6)
    assert isinstance(shapes[3], Ellipse)
    assert isinstance(shapes[1], DiscIntersection) and shapes[1].num_constraints == 3
    assert isinstance(shapes[2], DiscIntersection) and shapes[2].num_constraints == 2
    assert all(isinstance(d, Integrator) for d in dyn[:3]) and all(isinstance(d, Unicycle) for d in dyn[3:])
    lay = s.sample(np.random.default_rng(0))
    x, y = lay.starts[:, 0], lay.starts[:, 1]
    assert np.allclose((x / 15.0) ** 2 + (y / 7.5) ** 2, 1.0)  # on the ellipse
    assert np.allclose(lay.goals, -lay.starts[:, :2])  # diametrically opposite
    ang = np.unwrap(np.arctan2(y / 7.5, x / 15.0))
    assert np.all(np.diff(ang) > 0)  # labelled counter-clockwise
    # facing the goal
    d = lay.goals - lay.starts[:, :2]
    assert np.allclose(np.arctan2(d[:, 1], d[:, 0]), lay.starts[:, 2])


def test_paper_polytope_is_five_different_polygons() -> None:
    s = make_scenario("paper_polytope")
    shapes = [a.shape for a in s.agents]
    assert len(shapes) == 5 and all(isinstance(p, ConvexPolygon) for p in shapes)
    signatures = {(p.num_constraints, round(p.area, 6)) for p in shapes}
    assert len(signatures) == 5
    lay = s.sample(np.random.default_rng(0))
    assert np.allclose(lay.goals, -lay.starts[:, :2])


@pytest.mark.parametrize("n", [2, 5, 10, 30])
def test_circle_swap_antipodes(n: int) -> None:
    s = make_scenario("circle_swap", n_agents=n)
    assert s.num_agents == n
    lay = s.sample(np.random.default_rng(4))
    r = np.hypot(lay.starts[:, 0], lay.starts[:, 1])
    assert np.allclose(r, s.circle_radius)
    assert np.allclose(lay.goals, -lay.starts[:, :2])
    check_layout(s, lay)
    kinds = {type(a.shape) for a in s.agents}
    assert len(kinds) >= min(n, 3)  # mixed shapes
    assert {type(a.dynamics) for a in s.agents} == {Integrator, Unicycle}


def test_circle_swap_rotation_option() -> None:
    fixed = make_scenario("circle_swap", random_rotation=False).sample(np.random.default_rng(0))
    assert np.allclose(fixed.starts[0, :2], [8.0, 0.0])
    a = make_scenario("circle_swap").sample(np.random.default_rng(0)).starts
    b = make_scenario("circle_swap").sample(np.random.default_rng(1)).starts
    assert not np.allclose(a, b)


def test_narrow_gap_needs_a_rotation() -> None:
    s = make_scenario("narrow_gap")
    lay = s.sample(np.random.default_rng(0))
    for spec in s.agents:
        assert 2 * spec.shape.bounding_radius > s.gap  # the bounding disc does not fit
    ellipse = s.agents[0].shape
    assert 2 * ellipse.b < s.gap  # ... but the robot, turned, does
    # the robot at its start heading (long axis along the wall) cannot be in the doorway ...
    door_sideways = np.array([0.0, 0.0, lay.starts[0, 2]])
    door_aligned = np.array([0.0, 0.0, 0.0])
    walls = list(zip(lay.obstacles, lay.obstacle_poses))
    hits_sideways = [min_distance(ellipse, door_sideways, w, p).intersecting for w, p in walls]
    hits_aligned = [min_distance(ellipse, door_aligned, w, p).intersecting for w, p in walls]
    assert any(hits_sideways)
    assert not any(hits_aligned)  # ... rotated by 90 degrees it fits


def test_random_is_seeded_and_feasible_over_many_seeds() -> None:
    s = make_scenario("random", n_agents=8, n_obstacles=5)
    assert s.num_agents == 8
    for seed in range(15):
        lay = s.sample(np.random.default_rng(seed))
        assert len(lay.obstacles) == 5
        check_layout(s, lay)
    # the robots (shapes, dynamics) come from shape_seed and are fixed
    same = make_scenario("random", n_agents=8, n_obstacles=5)
    assert [type(a.shape) for a in s.agents] == [type(a.shape) for a in same.agents]
    assert [a.dynamics for a in s.agents] == [a.dynamics for a in same.agents]
    other = make_scenario("random", n_agents=8, n_obstacles=5, shape_seed=1)
    assert [a.shape.bounding_radius for a in s.agents] != [a.shape.bounding_radius for a in other.agents]


def test_random_arena_too_small_is_a_clear_error() -> None:
    s = make_scenario("random", n_agents=30, n_obstacles=10, arena=4.0)
    with pytest.raises(ValueError, match="arena"):
        s.sample(np.random.default_rng(0))


def test_check_layout_reports_overlapping_starts_and_goals() -> None:
    s = make_scenario("circle_swap", n_agents=4, random_rotation=False)
    good = s.sample(np.random.default_rng(0))
    starts = good.starts.copy()
    starts[1, :2] = starts[0, :2] + [0.3, 0.0]
    with pytest.raises(ValueError, match="starts of agent_0 and agent_1 overlap"):
        check_layout(s, Layout(starts=starts, goals=good.goals))
    goals = good.goals.copy()
    goals[3] = goals[2]
    with pytest.raises(ValueError, match="goals of agent_2 and agent_3 overlap"):
        check_layout(s, Layout(starts=good.starts, goals=goals))
    wall = ConvexPolygon.rectangle(1.0, 1.0)
    with pytest.raises(ValueError, match="start of agent_0 overlaps obstacle 0"):
        check_layout(s, Layout(starts=good.starts, goals=good.goals, obstacles=(wall,), obstacle_poses=[good.starts[0]]))


def test_layout_validates() -> None:
    with pytest.raises(ValueError, match="starts"):
        Layout(starts=[[0.0, np.nan, 0.0]], goals=[[1.0, 1.0]])
    with pytest.raises(ValueError, match="obstacles"):
        Layout(starts=[[0.0, 0.0, 0.0]], goals=[[1.0, 1.0]], obstacles=(Ellipse(1, 1),), obstacle_poses=[[0, 0, 0]])  # type: ignore[arg-type]


def test_scenarios_are_immutable() -> None:
    s = make_scenario("circle_swap")
    with pytest.raises(AttributeError):
        s.n_agents = 3  # type: ignore[misc]


def test_module_entry_point_renders_a_png(tmp_path: Path) -> None:
    out = tmp_path / "gap.png"
    res = subprocess.run(
        [sys.executable, "-W", "error::RuntimeWarning", "-m", "convex_nav.scenarios.narrow_gap", "--out", str(out)],
        check=False, capture_output=True, text=True, timeout=120,
    )
    assert res.returncode == 0, res.stderr
    import matplotlib.image

    img = matplotlib.image.imread(out)
    assert img.shape[0] > 100 and img.shape[1] > 100
    assert img[..., :3].std() > 0.05  # not blank


def test_large_start_jitter_resamples_instead_of_failing_at_reset():
    """paper_convex accepted start_jitter=1.0 and then raised 'the starts of agent_2 and agent_3 overlap' at
    some resets: the phases are drawn again; seeded layouts that never overlapped are unchanged."""
    import convex_nav
    from convex_nav.scenarios import make_scenario
    from convex_nav.scenarios._base import check_layout

    sc = make_scenario("paper_convex", start_jitter=1.0)
    for seed in range(40):
        layout = sc.sample(np.random.default_rng(seed))
        check_layout(sc, layout)  # raises on overlap
    env = convex_nav.parallel_env("paper_convex", start_jitter=1.0)
    for seed in range(10):
        env.reset(seed=seed)
    # a jitter of 0.45 never overlaps: the first draw, as before (a pose of seed 3, recorded before the change)
    env = convex_nav.parallel_env("paper_convex", start_jitter=0.45)
    env.reset(seed=3)
    np.testing.assert_allclose(env.unwrapped.poses[0], [13.96903506, -2.73249243, 2.94842114], atol=1e-8)
    with pytest.raises(ValueError, match="start_jitter"):
        make_scenario("paper_convex", start_jitter=3.0, semi_major=1.0, semi_minor=0.5).sample(np.random.default_rng(0))
