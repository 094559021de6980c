"""Fuzzing the public surface: ``parallel_env`` options, ``reset`` seeds and options, ``step`` action
dicts, the shape constructors, ``certify`` inputs and the commands' arguments.

Every case ends in a result -- finite, inside the declared spaces -- or one ``ValueError`` /
``TypeError`` naming the argument; never NaN, an exception from inside a kernel, or a changed state: a
rejected ``reset`` / ``step`` / ``certify`` leaves the object behaving exactly as an untouched copy.

Magnitudes stay within 1e-3 .. 1e3 (ranges a user meets), except for ``certify``'s nominal inputs,
which also take finite values up to 1e308 (they are projected); extreme shapes and poses are the subject
of their own checks in the distance core.
"""

from __future__ import annotations

import contextlib
import copy
import io
import re
import tempfile
import warnings
from pathlib import Path
from unittest import mock

import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

import convex_nav
from convex_nav.dynamics import Integrator, Unicycle
from convex_nav.env import _CONFIG_FIELDS
from convex_nav.geometry import ConvexPolygon, DiscIntersection, Ellipse, Superellipse
from convex_nav.scenarios import SCENARIOS
from shields import NCBFFilter, ShieldConfig, make_shield

FUZZ = settings(max_examples=60, deadline=None, suppress_health_check=[HealthCheck.too_slow])
SLOW = settings(max_examples=25, deadline=None, suppress_health_check=[HealthCheck.too_slow])

JUNK = st.sampled_from(["False", "no", "1.5", "", None, [1, 2], {}, (), object(), np.array([1.0, 2.0]),
                        float("nan"), float("inf"), -float("inf"), complex(1, 1)])


def _value(kind: str) -> st.SearchStrategy:
    """A valid-looking value of ``kind`` most of the time, else a wrong type or an out-of-range one."""
    good = {
        "float": st.floats(1e-3, 1e3),
        "int": st.integers(0, 12),
        "bool": st.booleans(),
    }[kind]
    bad = st.one_of(JUNK, st.booleans(), st.integers(-3, 3), st.floats(-1e3, 0.0), st.sampled_from([np.float32(0.5),
                    np.int64(3), np.bool_(True)]))
    return st.one_of(good, good, bad)


def _kind(default: object) -> str:
    if isinstance(default, bool):
        return "bool"
    if isinstance(default, int):
        return "int"
    return "float"


def _field_defaults(cls) -> dict[str, object]:
    import dataclasses

    out = {}
    for f in dataclasses.fields(cls):
        if f.init:
            out[f.name] = f.default if f.default is not dataclasses.MISSING else 1.0
    return out


ENV_DEFAULTS = _field_defaults(convex_nav.EnvConfig)


@st.composite
def env_options(draw):
    name = draw(st.sampled_from(sorted(SCENARIOS)))
    scen = _field_defaults(SCENARIOS[name])
    fields = {**{k: ENV_DEFAULTS[k] for k in _CONFIG_FIELDS}, **scen}
    chosen = draw(st.lists(st.sampled_from(sorted(fields)), max_size=4, unique=True))
    opts = {k: draw(_value(_kind(fields[k]) if fields[k] is not None else "float")) for k in chosen}
    if draw(st.booleans()):
        opts[draw(st.sampled_from(["n_agentz", "bogus", "dt_"]))] = 1
    opts.setdefault("max_cycles", 4)
    return name, opts


def _names_an_argument(err: Exception, names) -> bool:
    msg = str(err)
    return any(n in msg for n in names)


def _check_step_output(env, obs, rew, infos) -> None:
    """Observations inside their spaces, finite rewards, no NaN in a numeric info (inf is allowed: an
    h_min with no pair in range)."""
    for a, o in obs.items():
        assert env.observation_space(a).contains(o), (a, o)
    assert all(np.isfinite(r) for r in rew.values())
    for info in infos.values():
        for k, v in info.items():
            if isinstance(v, (bool, int, float, np.number, np.bool_)):
                assert not np.isnan(v), (k, v)
        assert np.isfinite(info["cost"]) and np.isfinite(info["collisions"])


@given(env_options(), st.integers(0, 2**32))
@SLOW
def test_parallel_env_options(case, seed):
    name, opts = case
    try:
        env = convex_nav.parallel_env(name, **opts)
    except (ValueError, TypeError) as e:
        assert _names_an_argument(e, list(opts)), (opts, e)
        return
    try:
        obs, infos = env.reset(seed=seed)
    except ValueError as e:  # a layout that cannot be drawn (starts overlapping, an arena too small)
        assert "scenario" in str(e) or _names_an_argument(e, list(opts)), e
        return
    assert set(infos) == set(obs) == set(env.agents)
    rng = np.random.default_rng(seed)
    for _ in range(3):
        if not env.agents:
            break
        acts = {a: rng.uniform(-2, 2, env.action_space(a).shape).astype(np.float32) for a in env.agents}
        obs, rew, _, _, infos = env.step(acts)
        _check_step_output(env, obs, rew, infos)


@pytest.mark.parametrize("name, option, value", [
    ("circle_swap", "terminate_on_collision", "False"),
    ("circle_swap", "record_timings", "no"),
    ("circle_swap", "random_rotation", "False"),
    ("narrow_gap", "enclosed", "False"),
    ("circle_swap", "terminate_on_collision", 0),
    ("circle_swap", "random_rotation", None),
])
def test_booleans_must_be_booleans(name, option, value):
    with pytest.raises(ValueError, match=f"{option}: must be True or False"):
        convex_nav.parallel_env(name, **{option: value})
    env = convex_nav.parallel_env(name, **{option: np.bool_(False)})
    assert getattr(env.config, option, getattr(env.scenario, option, None)) is False


# --- reset --------------------------------------------------------------------------------------------

SEEDS = st.one_of(st.integers(-5, 2**70), st.none(), st.booleans(), st.floats(-1, 1e3), st.text(max_size=3),
                  st.sampled_from([np.int64(7), np.uint8(3), np.int32(-2), np.float64(2.0), [1], (2,)]))
OPTIONS = st.one_of(st.none(), st.dictionaries(st.text(max_size=4), st.integers()), st.text(max_size=3),
                    st.integers(), st.sampled_from([[1], ("a",), 1.5]))


def _same_future(a, b, steps: int = 3) -> None:
    """``a`` and ``b`` step identically from here (same actions, bitwise the same results)."""
    rng = np.random.default_rng(0)
    for _ in range(steps):
        if not a.agents:
            assert not b.agents
            return
        acts = {ag: rng.uniform(-1, 1, a.action_space(ag).shape).astype(np.float32) for ag in a.agents}
        ra, rb = a.step(acts), b.step({k: v.copy() for k, v in acts.items()})
        for x, y in zip(ra[:4], rb[:4]):
            assert x.keys() == y.keys()
            for k in x:
                np.testing.assert_array_equal(x[k], y[k])


@given(SEEDS, OPTIONS)
@FUZZ
def test_reset_seeds_and_options(seed, options):
    env = convex_nav.parallel_env("circle_swap", n_agents=3, max_cycles=6)
    env.reset(seed=1)
    env.step({a: np.full(3, 0.3, np.float32) for a in env.agents})
    twin = copy.deepcopy(env)
    try:
        obs, _ = env.reset(seed=seed, options=options)
    except (ValueError, TypeError) as e:
        assert _names_an_argument(e, ["seed", "options"]), e
        _same_future(env, twin)
        return
    assert all(env.observation_space(a).contains(o) for a, o in obs.items())
    valid_int = isinstance(seed, (int, np.integer)) and not isinstance(seed, (bool, np.bool_)) and seed >= 0
    assert seed is None or valid_int
    if valid_int:  # the same seed, the same episode
        again, _ = convex_nav.parallel_env("circle_swap", n_agents=3, max_cycles=6).reset(seed=int(seed))
        for a in obs:
            np.testing.assert_array_equal(obs[a], again[a])


# --- step ---------------------------------------------------------------------------------------------

DTYPES = st.sampled_from([np.float32, np.float64, np.float16, np.int64, np.int8, np.uint16, np.bool_, np.complex128,
                          object, str])
SHAPES = st.sampled_from([(3,), (3,), (3,), (2,), (4,), (), (1, 3), (3, 1), (0,)])
VALUES = st.one_of(st.floats(-5, 5), st.floats(-1e3, 1e3), st.sampled_from([np.nan, np.inf, -np.inf, 0.0, 1.0, -1.0]))


@st.composite
def action_value(draw):
    if draw(st.integers(0, 9)) == 0:
        return draw(st.one_of(JUNK, st.floats(), st.lists(st.floats(-2, 2), max_size=4)))
    shape = draw(SHAPES)
    dtype = draw(DTYPES)
    vals = np.array([draw(VALUES) for _ in range(int(np.prod(shape)))]).reshape(shape)
    if dtype is str:
        return vals.astype(str)
    with np.errstate(all="ignore"), warnings.catch_warnings():
        warnings.simplefilter("ignore")  # nan / inf cast to integers: any integers will do
        return vals.astype(dtype)


@st.composite
def action_dicts(draw, agents):
    keys = list(agents)
    keys = draw(st.lists(st.sampled_from([*keys, "agent_9", 0, "", None, ("agent_0",)]), min_size=0, max_size=5,
                         unique_by=repr)) if draw(st.integers(0, 3)) == 0 else keys
    return {k: draw(action_value()) for k in keys}


@pytest.mark.parametrize("shield", ["raw", "none", "ncbf"])
@given(data=st.data())
@FUZZ
def test_step_action_dicts(shield, data):
    raw = convex_nav.parallel_env("circle_swap", n_agents=3, max_cycles=8, radius=3.0)
    env = raw if shield == "raw" else make_shield(raw, shield)
    env.reset(seed=data.draw(st.integers(0, 100)))
    for _ in range(2):
        if not env.agents:
            return
        actions = data.draw(action_dicts(env.agents))
        twin = copy.deepcopy(env)
        try:
            obs, rew, _, _, infos = env.step(actions)
        except (ValueError, TypeError) as e:
            assert "actions" in str(e) or any(repr(a) in str(e) for a in env.agents), e
            _same_future(env, twin)
            continue
        _check_step_output(env, obs, rew, infos)


@pytest.mark.parametrize("shield", ["raw", "none", "ncbf"])
@given(st.one_of(JUNK.filter(lambda x: not isinstance(x, dict)), st.lists(st.floats(-1, 1)), st.integers(),
                 st.text(max_size=3)))
@FUZZ
def test_step_rejects_non_dicts(shield, actions):
    raw = convex_nav.parallel_env("circle_swap", n_agents=2, max_cycles=5)
    env = raw if shield == "raw" else make_shield(raw, shield)
    env.reset(seed=0)
    twin = copy.deepcopy(env)
    with pytest.raises(ValueError, match="actions: expected a dict"):
        env.step(actions)
    _same_future(env, twin)


# --- shape constructors ---------------------------------------------------------------------------------

NUM = st.one_of(st.floats(1e-3, 1e3), st.floats(-10, 0), st.sampled_from([0.0, np.nan, np.inf, -np.inf]))


@st.composite
def polygon_input(draw):
    n = draw(st.integers(0, 7))
    scale = draw(st.sampled_from([1e-3, 1.0, 1e3]))
    pts = draw(st.lists(st.tuples(NUM, NUM), min_size=n, max_size=n))
    kind = draw(st.integers(0, 6))
    if kind == 0:  # a strictly convex one, maybe with a duplicate or in clockwise order
        t = np.sort(draw(st.lists(st.floats(0, 2 * np.pi), min_size=3, max_size=7, unique=True)))
        v = scale * np.stack([np.cos(t), np.sin(t)], axis=1)
        if draw(st.booleans()):
            v = v[::-1]
        if draw(st.booleans()):
            v = np.vstack([v, v[:1]])
        return v
    if kind == 1:
        return draw(JUNK)
    if kind == 2:
        return np.zeros((n, 3))
    if kind == 3:  # collinear
        return np.stack([np.arange(max(n, 3), dtype=float), np.zeros(max(n, 3))], axis=1)
    return np.array(pts, dtype=float).reshape(-1, 2) * scale


def _check_shape(s) -> None:
    r = s.bounding_radius
    assert np.isfinite(r) and r > 0
    for d in (np.array([1.0, 0.0]), np.array([-0.6, 0.8])):
        p = s.support_body(d)
        assert np.all(np.isfinite(p)) and np.linalg.norm(p) <= r * (1 + 1e-9)
    z = np.zeros(2)
    assert np.all(np.isfinite(s.constraints(np.zeros(3), z)))


@given(polygon_input())
@FUZZ
def test_polygon_constructor(vertices):
    try:
        P = ConvexPolygon(vertices)
    except (ValueError, TypeError) as e:
        assert "vertices" in str(e), e
        return
    _check_shape(P)
    V = P.vertices
    e, f = np.roll(V, -1, 0) - V, np.roll(V, -2, 0) - np.roll(V, -1, 0)
    cross = e[:, 0] * f[:, 1] - e[:, 1] * f[:, 0]
    assert np.all(cross > 0)  # stored counter-clockwise and strictly convex


@given(st.sampled_from(["ellipse", "superellipse"]), NUM, NUM,
       st.one_of(st.sampled_from([4, 6, 8, 5, 2, 0, -4, 4.0, 4.5, np.int64(6)]), st.integers(-3, 12)))
@FUZZ
def test_ellipse_and_superellipse_constructors(kind, a, b, p):
    try:
        S = Ellipse(a, b) if kind == "ellipse" else Superellipse(a, b, p)
    except (ValueError, TypeError) as e:
        assert re.match(r"(a|b|p|a, b)\b", str(e)), e
        return
    _check_shape(S)


@given(st.integers(0, 4), st.lists(st.tuples(st.floats(-2, 2), st.floats(-2, 2)), min_size=0, max_size=4),
       st.lists(st.one_of(st.floats(0.05, 3.0), NUM), min_size=0, max_size=4), st.sampled_from([1e-3, 1.0, 1e2]))
@SLOW
def test_disc_intersection_constructor(k, centres, radii, scale):
    c = np.array(centres[:k], dtype=float).reshape(-1, 2) * scale
    r = np.array(radii[: max(k, 0)], dtype=float) * scale
    try:
        D = DiscIntersection(c, r)
    except (ValueError, TypeError) as e:
        assert any(n in str(e) for n in ("centers", "radii")), e
        return
    _check_shape(D)
    assert np.all(D.phi(D.support_body(np.array([0.0, 1.0]))) <= 1e-9 * scale**2)


# --- certify ----------------------------------------------------------------------------------------------

FILTER = NCBFFilter([Superellipse(1.5, 1.0, 4), Ellipse(1.6, 0.8), ConvexPolygon.regular(5, 1.0)],
                    [Integrator(), Unicycle(), Integrator()], config=ShieldConfig())


@st.composite
def certify_input(draw):
    ok_state = np.array([[0.0, 0.0, 0.0], [4.0, 0.2, np.pi], [-3.0, 2.5, 0.3]])
    ok_u = np.array([[2.0, 0.0, 0.5], [2.0, -0.5, 0.0], [-1.0, 1.0, 0.0]])
    X, U = ok_state + draw(st.floats(-2, 2)), ok_u * draw(st.floats(-100, 100))
    which = draw(st.integers(0, 5))
    if which == 1:
        X = X.reshape(draw(st.sampled_from([(9,), (3, 3, 1), (1, 9)])))
    elif which == 2:
        U = U[:, : draw(st.integers(0, 2))] if draw(st.booleans()) else U[: draw(st.integers(0, 2))]
    elif which == 3:  # (a non-finite padding entry of the unicycle's row is left out: see the module docstring)
        i = draw(st.integers(0, 2))
        on_state = draw(st.booleans())
        arr = X if on_state else U
        arr[i, draw(st.integers(0, 2 if on_state else FILTER.dynamics[i].input_dim - 1))] = draw(
            st.sampled_from([np.nan, np.inf, -np.inf]))
    elif which == 4:
        U = draw(st.sampled_from([None, [], [[1.0, 2.0, 3.0]], U.tolist(), U.astype(np.float32), U.astype(int)]))
    elif which == 5:
        padded = U.copy()
        padded[1, 2] = draw(st.sampled_from([np.nan, np.inf, 1e308]))  # the unicycle's padding entry
        U = draw(st.sampled_from([padded, U.astype(complex), np.full((3, 3), "x"), U * 1e300,
                                  np.full((3, 3), 1.7e308), "u"]))
    return X, U


@given(certify_input())
@FUZZ
def test_certify_inputs(case):
    X, U = case
    filt = copy.deepcopy(FILTER)
    twin = copy.deepcopy(filt)
    try:
        with warnings.catch_warnings():
            warnings.simplefilter("error")  # (no silent ComplexWarning or overflow either)
            u_safe, rep = filt.certify(X, U)
    except (ValueError, TypeError) as e:
        assert any(n in str(e) for n in ("state", "u_nominal")), e
        good_X = np.array([[0.0, 0.0, 0.0], [4.0, 0.2, np.pi], [-3.0, 2.5, 0.3]])
        good_U = np.array([[2.0, 0.0, 0.0], [2.0, 0.0, 0.0], [0.0, 0.0, 0.0]])
        a, ra = filt.certify(good_X, good_U)
        b, rb = twin.certify(good_X, good_U)
        np.testing.assert_array_equal(a, b)
        assert ra.status == rb.status
        return
    assert u_safe.shape == (3, 3) and np.all(np.isfinite(u_safe))
    for i, d in enumerate(filt.dynamics):
        m = d.input_dim
        assert np.all(u_safe[i, :m] >= d.u_low - 1e-9) and np.all(u_safe[i, :m] <= d.u_high + 1e-9)
    assert np.all(np.isfinite(rep.correction)) and not np.any(np.isnan(rep.h_min))


# --- the commands' arguments --------------------------------------------------------------------------------

@st.composite
def evaluate_argv(draw, folder: Path):
    argv = ["--scenario", draw(st.sampled_from(["circle_swap", "circle_swap", "narrow_gap", "nope"]))]
    argv += ["--env-options", "max_cycles=3", *draw(st.lists(st.sampled_from(
        ["n_agents=2", "n_agentz=2", "random_rotation='no'", "random_rotation=False", "max_cycles=0", "dt=-1",
         "radius=abc", "=3", "n_agents"]), max_size=2, unique=True))]
    for flag, values in (("--episodes", ["1", "0", "-1", "x", "1.5"]), ("--seed", ["0", "-1", "7", "a"]),
                         ("--torch-threads", ["1", "0"])):
        if draw(st.booleans()):
            argv += [flag, draw(st.sampled_from(values))]
    argv += ["--policy", *draw(st.lists(st.sampled_from(["nominal", "random", "greedy", "ppo:/nonexistent",
                                                         f"ppo:{folder}"]), min_size=1, max_size=2, unique=True))]
    argv += ["--shield", *draw(st.lists(st.sampled_from(["none", "ncbf", "bogus"]), min_size=1, max_size=2,
                                        unique=True))]
    if draw(st.booleans()):
        argv += ["--shield-options", draw(st.sampled_from(["alpha=2.0", "alpha=-1", "bogus=1", "margin='x'"]))]
    out = draw(st.sampled_from([None, "e.json", ".", "file/x.json"]))
    if out is not None:
        argv += ["--json", str(folder / out)]
    for flag in ("--animate", "--overwrite", "--trust"):
        if draw(st.booleans()):
            argv.append(flag)
    return [*argv, "--no-progress-bar"]


@given(st.data())
@SLOW
def test_evaluate_arguments(data):
    from train import evaluate

    with tempfile.TemporaryDirectory() as tmp:
        folder = Path(tmp)
        (folder / "file").write_text("not a folder")
        argv = data.draw(evaluate_argv(folder))
        err, out = io.StringIO(), io.StringIO()
        with contextlib.redirect_stderr(err), contextlib.redirect_stdout(out):
            try:
                code = evaluate.main(argv)
            except SystemExit as e:  # tyro's own parser: an unparsable value or an unknown choice
                assert e.code == 2 and err.getvalue().strip(), argv
                return
        if code == 0:
            assert "mean_return" in out.getvalue()
            if "--json" in argv:
                assert (folder / "e.json").is_file() and not list(folder.glob(".*.tmp"))
        else:
            lines = err.getvalue().strip().splitlines()
            assert code == 2 and len(lines) == 1 and lines[0].startswith("error: "), (argv, lines)
            assert not (folder / "e.json").exists()


PPO_FLAGS = {  # flag -> (good values, bad values)
    "--n-steps": (["16"], ["0", "-2"]), "--batch-size": (["32"], ["-3", "0"]), "--copies": (["2"], ["0"]),
    "--learning-rate": (["1e-4"], ["nan", "-1", "0", "inf"]), "--gamma": (["0.9"], ["1.5", "0"]),
    "--keep-checkpoints": (["0"], ["-1"]), "--time-budget-min": (["1"], ["0", "nan"]),
    "--env-options": (["n_agents=2 max_cycles=4"], ["n_agentz=2", "random_rotation='no'", "max_cycles=0"]),
    "--shield-options": (["alpha=2.0"], ["alpha=-1", "bogus=1"]), "--scenario": (["narrow_gap"], ["nope"]),
    "--correction-penalty": (["0.1"], ["-1", "nan"]), "--net-arch": (["8 8"], ["0"]), "--target-kl": (["0.1"], ["-1"]),
}


@given(st.dictionaries(st.sampled_from(sorted(PPO_FLAGS)), st.tuples(st.booleans(), st.integers(0, 3)), max_size=4),
       st.sampled_from(["ncbf", "none"]))
@SLOW
def test_ppo_arguments(choice, shield):
    """Parsing and the config's own checks (training is replaced by building the env spec): any bad value
    is one error: line, a good set of values runs."""
    from train import ppo

    def fake_train(cfg):
        _ = cfg.env_spec
        return ppo.TrainResult(cfg.out, 0, "total_timesteps", 0.0, None)

    argv, bad = ["--shield", shield], False
    for flag, (is_bad, k) in choice.items():
        good_values, bad_values = PPO_FLAGS[flag]
        values = bad_values if is_bad else good_values
        argv += [flag, *values[k % len(values)].split()]
        bad |= is_bad
    bad |= shield == "none" and "--shield-options" in choice
    with tempfile.TemporaryDirectory() as tmp:
        argv = ["--out", str(Path(tmp) / "run"), *argv]
        err, out = io.StringIO(), io.StringIO()
        with contextlib.redirect_stderr(err), contextlib.redirect_stdout(out), \
                mock.patch.object(ppo, "train", fake_train):
            code = ppo.main(argv)
        lines = err.getvalue().strip().splitlines()
        if bad:
            assert code == 2 and len(lines) == 1 and lines[0].startswith("error: "), (argv, lines)
        else:
            assert code == 0, (argv, lines)
