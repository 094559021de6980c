"""The kernels' ahead-of-time extension (convex_nav._jit, convex_nav._build): used when built and current,
nothing compiled at run time with it (a fresh install's first shielded step), the same numbers as numba's JIT
bit for bit, every call site passing the compiled signatures (the suite runs behind the checker:
tests/conftest.py), and a stale or missing extension left alone (the JIT path).

``make install`` builds the extension, so CI (``CI`` set) requires it; elsewhere the tests that need it
are skipped with the reason when it is not built or stale."""

from __future__ import annotations

import json
import os
import subprocess
import sys

import numpy as np
import pytest

from convex_nav import _jit

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))

BUILT = _jit.compiled_module() is not None
if not BUILT and os.environ.get("CI"):
    raise RuntimeError(f"CI: the compiled kernels must be built by make install ({_jit.kernel_backend()})")
needs_extension = pytest.mark.skipif(not BUILT, reason=f"compiled kernels not in use: {_jit.kernel_backend()}")


def _python(code: str, *args: str, **env: str) -> subprocess.CompletedProcess[str]:
    e = dict(os.environ, PYTHONPATH=ROOT + os.pathsep + os.environ.get("PYTHONPATH", ""), **env)
    return subprocess.run([sys.executable, "-c", code, *args], capture_output=True, text=True, timeout=1800, env=e,
                          cwd=ROOT)


@needs_extension
def test_every_entry_is_compiled():
    import importlib

    from convex_nav._build import kernel_modules

    for name in kernel_modules():
        importlib.import_module(name)
    names = {f"{m}.{n}" for m, n in _jit.ENTRIES}
    exported = {f"{m}.{n}" for m, n in _jit.ENTRIES if hasattr(_jit.compiled_module(), _jit.export_name(m, n))}
    assert len(names) >= 30
    assert exported == names
    import convex_nav._kernels as K

    assert isinstance(K.batch_distance, _jit.Compiled) and K.batch_distance.dispatcher is _jit.ENTRIES[
        ("convex_nav._kernels", "batch_distance")]


COLD = r"""
import json, os, sys, time
import numba.core.event as ev

events = []


class L(ev.Listener):
    def on_start(self, event):
        events.append(f"{event.data['dispatcher'].py_func.__module__}.{event.data['dispatcher'].py_func.__qualname__}")

    def on_end(self, event):
        pass


ev.register("numba:compile", L())
t0 = time.perf_counter()
import numpy as np
import convex_nav, shields
from convex_nav._jit import kernel_backend
from convex_nav.distance import DistanceBatch, min_distance
from convex_nav.geometry import ConvexPolygon, Ellipse

for name in ("paper_convex", "circle_swap"):
    for wrap in (shields.NCBFShield, shields.CircleCBFShield, shields.NoShield):
        env = wrap(convex_nav.parallel_env(name))
        env.reset(seed=0)
        for _ in range(2):
            env.step({a: env.action_space(a).sample() for a in env.agents})
venv = convex_nav.vector_env("circle_swap", num_envs=3, shield="ncbf")
venv.reset(seed=0)
venv.step(venv.action_space.sample())
shapes = [ConvexPolygon.regular(5, 1.0), Ellipse(1.0, 0.6)]
min_distance(shapes[0], np.zeros(3), shapes[1], np.array([3.0, 0.5, 0.2]))
DistanceBatch(shapes).compute(np.array([[0.0, 0.0, 0.1], [3.0, 0.5, 0.2]]), np.array([[0, 1]]))
print(json.dumps({"backend": kernel_backend(), "compiled": events, "seconds": time.perf_counter() - t0}))
"""


@needs_extension
def test_a_fresh_process_with_an_empty_numba_cache_compiles_nothing(tmp_path):
    """Shielded and raw steps of two scenarios, a vector env with the shield, both distance entry points: with
    the extension, numba compiles none of the project's kernels (the cold start is loading a library)."""
    out = _python(COLD, NUMBA_CACHE_DIR=str(tmp_path))
    assert out.returncode == 0, out.stderr
    res = json.loads(out.stdout.strip().splitlines()[-1])
    assert res["backend"] == "compiled"
    assert [c for c in res["compiled"] if c.split(".")[0] in ("convex_nav", "shields")] == []


SAME = r"""
import sys
import numpy as np
import convex_nav, shields
from convex_nav._jit import kernel_backend
from convex_nav.distance import DistanceBatch, min_distance
from convex_nav.geometry import ConvexPolygon, DiscIntersection, Ellipse, Superellipse

arrays = []
for name, form in (("paper_convex", "sampled"), ("paper_polytope", "envelope"), ("circle_swap", "paper")):
    env = shields.NCBFShield(convex_nav.parallel_env(name), formulation=form)
    obs, _ = env.reset(seed=5)
    rng = np.random.default_rng(1)
    for _ in range(12):
        if not env.agents:
            break
        acts = {a: rng.uniform(-1, 1, env.action_space(a).shape).astype(np.float32) for a in env.agents}
        obs, rew, term, trunc, infos = env.step(acts)
        for a in sorted(obs):
            arrays += [obs[a], np.array([rew[a], infos[a]["shield_h_min"]]), infos[a]["shield"]["u_safe"]]
venv = convex_nav.vector_env("circle_swap", num_envs=4, shield="ncbf")
obs, _ = venv.reset(seed=2)
rng = np.random.default_rng(3)
for _ in range(8):
    obs, rew, term, trunc, infos = venv.step(rng.uniform(-1, 1, venv.action_space.shape).astype(np.float32))
    arrays += [obs, rew, infos["shield_h_min"], infos["shield_correction"]]
rng = np.random.default_rng(4)
shapes = [ConvexPolygon.regular(5, 1.0), Ellipse(1.0, 0.6), Superellipse(1.0, 0.7, 4.0),
          DiscIntersection(np.array([[0.0, 0.0], [0.4, 0.0]]), np.array([1.0, 1.0])), ConvexPolygon.regular(12, 0.5)]
batch = DistanceBatch(shapes * 3)
X = np.c_[rng.uniform(-4, 4, (15, 2)), rng.uniform(-3, 3, 15)]
P = np.array([(i, j) for i in range(15) for j in range(i + 1, 15)])
r = batch.compute(X, P, lookahead=0.3)
arrays += [r.distance, r.h, r.direction, r.point_a, r.point_b, r.grad_a, r.grad_b]
for i in range(5):
    for j in range(5):
        d = min_distance(shapes[i], X[i], shapes[j], X[j + 5])
        arrays += [np.array([d.distance, d.h]), d.point_a, d.point_b, d.multipliers_a, d.multipliers_b, d.grad_h_a, d.grad_h_b]
np.savez(sys.argv[1], backend=np.array(kernel_backend()), *arrays)
"""


@needs_extension
def test_the_compiled_kernels_give_the_jit_numbers_bit_for_bit(tmp_path):
    """Three scenarios and formulations through the shielded env, the shielded vector env, a batch of every
    pair class and single calls: the same arrays with the extension and with numba's JIT."""
    results = {}
    for mode in ("1", "0"):
        path = tmp_path / f"run{mode}.npz"
        out = _python(SAME, str(path), CONVEX_NAV_COMPILED=mode)
        assert out.returncode == 0, out.stderr
        results[mode] = np.load(path)
    a, b = results["1"], results["0"]
    assert str(a["backend"]) == "compiled" and str(b["backend"]).startswith("jit")
    keys = [k for k in a.files if k != "backend"]
    assert len(keys) > 500 and keys == [k for k in b.files if k != "backend"]
    for k in keys:
        assert np.array_equal(a[k], b[k], equal_nan=True), k


@needs_extension
def test_the_checker_names_an_argument_of_another_type():
    """The suite runs behind the checker (conftest): a call with a strided, read-only or other-dtype array
    raises TypeError naming the entry and the argument, before the unchecked compiled code sees it."""
    assert os.environ.get("CONVEX_NAV_CHECK_COMPILED") == "1"
    import convex_nav._kernels as K

    X = np.zeros((2, 3))
    P = np.array([[0, 1]])
    with pytest.raises(TypeError, match=r"check_batch: argument 0"):
        K.check_batch(np.zeros((2, 6))[:, ::2], P, 2)
    with pytest.raises(TypeError, match=r"check_batch: argument 1"):
        K.check_batch(X, P.astype(np.int32), 2)
    with pytest.raises(TypeError, match=r"check_batch: 2 arguments"):
        K.check_batch(X, P)
    assert K.check_batch(X, P, 2) == (K.E_OK, 0)


def _misaligned(p: np.ndarray) -> np.ndarray:
    raw = np.zeros(8 * p.size + 1, np.uint8)
    out = np.ndarray(p.shape, np.float64, raw.data, 1)  # one byte past an 8-byte boundary
    out[:] = p
    assert not out.flags.aligned
    return out


@pytest.mark.parametrize("make", [
    lambda p: p.astype(np.float32), lambda p: np.repeat(p, 2)[::2], lambda p: list(p),
    lambda p: p.astype(np.int64), "readonly", lambda p: p.reshape(1, 3)[0], lambda p: p.astype(">f8"),
    lambda p: p[::-1].copy()[::-1], _misaligned, lambda p: np.repeat(p, 3)[::-3][::-1]])
def test_min_distance_converts_every_other_pose_type(make):
    """min_distance hands the kernel 1-D float64 poses as they are (the extension's pose type takes any strides,
    read-only and misaligned arrays: it reads three numbers) and converts everything else (other dtypes, byte
    orders, sequences): every one gives the numbers of the float64 pose (ints: of the rounded pose), bit for
    bit, on the compiled path and on numba's JIT alike."""
    import convex_nav._kernels as K
    from convex_nav.distance import min_distance
    from convex_nav.geometry import ConvexPolygon, Ellipse

    a, b = ConvexPolygon.regular(5, 1.0), Ellipse(1.0, 0.6)
    pa, pb = np.array([0.0, 0.0, 1.0]), np.array([3.0, 1.0, 2.0])
    ref = min_distance(a, pa, b, pb)
    if make == "readonly":
        qa, qb = pa.copy(), pb.copy()
        qa.flags.writeable = qb.flags.writeable = False
    else:
        qa, qb = make(pa), make(pb)
    got = min_distance(a, qa, b, qb)
    assert got.distance == ref.distance > 0.5 and np.array_equal(got.point_a, ref.point_a)
    assert np.array_equal(got._buf[: K.B_WS], ref._buf[: K.B_WS])  # every output (not the scratch)
    with pytest.raises(ValueError, match="pose_a"):
        min_distance(a, np.zeros(4), b, pb)
    with pytest.raises(ValueError, match="pose_b"):
        min_distance(a, pa, b, np.zeros((3, 1)))


def test_validate_false_refuses_arrays_the_kernel_cannot_read():
    from convex_nav.distance import DistanceBatch
    from convex_nav.geometry import Ellipse

    batch = DistanceBatch([Ellipse(1.0, 0.5), Ellipse(1.0, 0.5)])
    X = np.array([[0.0, 0.0, 0.0], [3.0, 0.0, 0.0]])
    P = np.array([[0, 1]])
    ref = batch.compute(X, P, copy=True).distance
    assert np.array_equal(batch.compute(X, P, validate=False, copy=True).distance, ref)
    for bad_x, bad_p in ((X.astype(np.float32), P), (np.asfortranarray(np.c_[X, X])[:, :3], P),
                         (X, P.astype(np.int32)), (X.tolist(), P)):
        with pytest.raises(TypeError, match="validate=False"):
            batch.compute(bad_x, bad_p, validate=False)


def test_a_stale_or_missing_extension_is_not_used(tmp_path, monkeypatch):
    """Another stamp (edited kernels, other numba / numpy / Python) or no stamp file: the JIT path, with the
    reason in kernel_backend(); CONVEX_NAV_COMPILED=0 turns the extension off."""
    saved = dict(_jit._STATE)
    try:
        stamp = tmp_path / "_compiled.json"
        monkeypatch.setattr(_jit, "stamp_path", lambda: stamp)
        cases = [(None, "not built"), ("{", "not built"), (json.dumps({"stamp": "other", "entries": {}}), "other sources")]
        for text, why in cases:
            if text is not None:
                stamp.write_text(text)
            _jit._STATE.clear()
            assert _jit.compiled_module() is None
            assert _jit.kernel_backend().startswith("jit: ") and why in _jit.kernel_backend()
        monkeypatch.setenv("CONVEX_NAV_COMPILED", "0")
        stamp.write_text(json.dumps({"stamp": _jit.compiled_stamp(), "entries": {}}))
        _jit._STATE.clear()
        assert _jit.compiled_module() is None and _jit.kernel_backend() == "jit: CONVEX_NAV_COMPILED=0"
    finally:
        _jit._STATE.clear()
        _jit._STATE.update(saved)


@pytest.mark.parametrize("model", ["integrator", "unicycle"])
def test_closed_form_batches_check_shapes_and_copy_what_the_kernel_cannot_read(model):
    """The closed-form models' batched maps hand the compiled code (k, 3) / (k, m) C-contiguous writable float64
    arrays: other dtypes, layouts and read-only arrays give the same numbers, other shapes a ValueError naming the
    argument."""
    from convex_nav.dynamics import Integrator, Unicycle

    m = Integrator() if model == "integrator" else Unicycle()
    rng = np.random.default_rng(0)
    x = rng.uniform(-1, 1, (5, 3))
    u = rng.uniform(-0.5, 0.5, (5, m.input_dim))
    ref = m.step_batch(x, u, 0.1)
    assert np.array_equal(ref, np.array([m.step(x[i], u[i], 0.1) for i in range(5)]))
    ro = u.copy()
    ro.flags.writeable = False
    for xx, uu in ((np.asfortranarray(x), u), (x, ro), (x.astype(">f8"), u),
                   (x.tolist(), u.tolist())):
        assert np.array_equal(m.step_batch(xx, uu, 0.1), ref)
    assert np.array_equal(m.g_batch(np.asfortranarray(x)), m.g_batch(x))
    with pytest.raises(ValueError, match="x: expected poses of shape"):
        m.step_batch(x[0], u, 0.1)
    with pytest.raises(ValueError, match="u: expected inputs of shape"):
        m.step_batch(x, u[:, :1], 0.1)
    with pytest.raises(ValueError, match="u: expected inputs of shape"):
        m.step_batch(x, u[:4], 0.1)


# --- the C fast path of min_distance (convex_nav/_fastpath.c) ---------------------------------------------

def _fast():
    import convex_nav.distance as D

    if D._FAST is None:
        if os.environ.get("CI"):
            raise RuntimeError("CI: the build must make and keep the C fast path (convex_nav._build)")
        pytest.skip("the C fast path is not in use")
    return D


@needs_extension
def test_the_fast_path_is_in_use_and_gives_the_python_paths_bits():
    """With the compiled kernels, min_distance's common case runs in C: the build kept it (it checked it), and
    over 1,500 more random pairs of every class (separated, touching, overlapping; strided poses; with and
    without a warm start) its every output equals the Python path's bit for bit."""
    D = _fast()
    json_meta = json.loads(_jit.stamp_path().read_text())
    assert list(json_meta["cfuncs"]) == ["convex_nav._kernels.pair_distance"]
    assert D._check_fast_path(n=1500, seed=7) == 0
    # the public function takes the C path (the Python path made to fail is not reached) and falls back to it
    from convex_nav.geometry import Ellipse

    e = Ellipse(1.0, 0.6)
    saved = D._min_distance_py
    try:
        D._min_distance_py = None  # calling it would raise TypeError
        assert D.min_distance(e, np.zeros(3), e, np.array([3.0, 0.0, 0.0])).distance == pytest.approx(1.0, abs=1e-15)
        with pytest.raises(TypeError):
            D.min_distance(e, [0.0, 0.0, 0.0], e, np.array([3.0, 0.0, 0.0]))
    finally:
        D._min_distance_py = saved
    from convex_nav.geometry import ConvexPolygon

    a = ConvexPolygon(np.array([[-1.0, -1.0], [1.0, -1.0], [1.0, 1.0], [-1.0, 1.0]]))
    r = D.min_distance(a, np.array([0.0, 0.0, 0.0]), a, np.array([2.0, 0.0, 0.0]))  # face to face, touching
    assert type(r) is D.DistanceResult and r.distance == 0.0 and r.intersecting
    r = D.min_distance(a, np.array([0.0, 0.0, 0.0]), a, np.array([3.0, 0.0, 0.0]))
    assert r.distance == pytest.approx(1.0, abs=1e-15) and not r.unique and r.witness_pairs.shape == (2, 2, 2)


@needs_extension
@pytest.mark.parametrize("bad", ["nan", "inf", "range", "long", "2d", "f4", ">f8", "list", "int"])
def test_the_fast_path_leaves_every_other_case_to_python(bad):
    """Anything but two Shapes, native float64 1-D ndarray poses and no warm start / a DistanceResult makes the
    C function return None without computing (then min_distance takes the Python path: the same ValueError
    naming the argument, or the converted pose's numbers)."""
    D = _fast()
    from convex_nav.geometry import ConvexPolygon, Ellipse

    a, b = ConvexPolygon.regular(5, 1.0), Ellipse(1.0, 0.6)
    pa, pb = np.array([0.0, 0.0, 0.3]), np.array([3.0, 1.0, 2.0])
    x = {"nan": np.array([np.nan, 0.0, 0.0]), "inf": np.array([0.0, 0.0, np.inf]), "range": np.array([2e9, 0.0, 0.0]),
         "long": np.zeros(4), "2d": pa.reshape(1, 3), "f4": pa.astype(np.float32), ">f8": pa.astype(">f8"),
         "list": pa.tolist(), "int": pa.astype(np.int64)}[bad]
    assert D._FAST(a, x, b, pb, None) is None and D._FAST(a, pa, b, x, None) is None
    if bad in ("nan", "inf", "range", "long", "2d"):
        with pytest.raises(ValueError, match="pose_a"):
            D.min_distance(a, x, b, pb)
        with pytest.raises(ValueError, match="pose_b"):
            D.min_distance(a, pa, b, x)
    else:
        ref = D._min_distance_py(a, np.asarray(x, np.float64), b, pb, None)
        assert np.array_equal(D.min_distance(a, x, b, pb)._buf[:64], ref._buf[:64])


@needs_extension
def test_the_fast_path_refuses_other_shapes_and_warm_starts():
    D = _fast()
    from convex_nav.geometry import Ellipse

    a = Ellipse(1.0, 0.6)
    pa, pb = np.array([0.0, 0.0, 0.3]), np.array([3.0, 1.0, 2.0])
    ref = D.min_distance(a, pa, a, pb)
    for shape in (object(), "ellipse", None):
        assert D._FAST(shape, pa, a, pb, None) is None and D._FAST(a, pa, shape, pb, None) is None
        with pytest.raises(ValueError, match="shape_a: expected a convex_nav.geometry.Shape"):
            D.min_distance(shape, pa, a, pb)
    # a warm start other than a DistanceResult (a direction), or one whose buffer is too short: Python
    assert D._FAST(a, pa, a, pb, ref.direction) is None
    assert D._FAST(a, pa, a, pb, D.DistanceResult(np.zeros(3))) is None
    assert D.min_distance(a, pa, a, pb, warm_start=ref.direction).distance == ref.distance
    with pytest.raises(ValueError, match="warm_start"):
        D.min_distance(a, pa, a, pb, warm_start=np.zeros(3))
    got = D._FAST(a, pa, a, pb, ref)
    assert got is not None and got.distance == ref.distance


@needs_extension
def test_a_fast_path_result_is_a_whole_distance_result():
    """The C function makes the same object as the Python path: immutable, picklable, read-only array fields,
    its buffer owned by it alone; calls leak no references."""
    import pickle

    D = _fast()
    from convex_nav.geometry import ConvexPolygon, Ellipse

    a, b = ConvexPolygon.regular(5, 1.0), Ellipse(1.0, 0.6)
    pa, pb = np.array([0.0, 0.0, 0.3]), np.array([3.0, 1.0, 2.0])
    r = D._FAST(a, pa, b, pb, None)
    ref = D._min_distance_py(a, pa, b, pb, None)
    held = [sys.getrefcount(x._buf) for x in (r, ref)]  # the buffer is the result's alone, as in Python
    assert type(r) is D.DistanceResult and held[0] == held[1]
    with pytest.raises(AttributeError, match="immutable"):
        r.distance = 1.0
    assert not r.point_a.flags.writeable
    q = pickle.loads(pickle.dumps(r))
    assert np.array_equal(q._buf[: 64], r._buf[: 64]) and q.distance == r.distance > 0.5
    counts = [sys.getrefcount(o) for o in (a, b, pa, pb, r, a.kernel_data[2])]
    for _ in range(2000):
        D._FAST(a, pa, b, pb, None)
        D._FAST(a, pa, b, pb, r)
        D._FAST(a, np.zeros(4), b, pb, None)
    assert [sys.getrefcount(o) for o in (a, b, pa, pb, r, a.kernel_data[2])] == counts


def _bits(r):
    import convex_nav._kernels as K

    return r._buf[: K.B_WS].view(np.uint64)


@needs_extension
def test_the_fast_path_holds_rows_a_getter_makes_per_access():
    """A shape whose ``kernel_data`` getter builds a new tuple (and row) per access: the C function holds the row
    until the kernel has returned (it reads no freed memory): the Python path's bits."""
    D = _fast()
    from convex_nav.geometry import ConvexPolygon, Ellipse

    class Fresh(Ellipse):
        @property
        def kernel_data(self):
            kind, count, row = Ellipse(self.a, self.b).kernel_data
            return kind, count, row.copy()

    class FreshPoly(ConvexPolygon):
        @property
        def kernel_data(self):
            kind, count, row = ConvexPolygon(self.vertices).kernel_data
            return kind, count, row.copy()

    pa, pb = np.array([0.0, 0.0, 0.3]), np.array([2.2, 0.4, -1.0])
    for a, b in ((Fresh(1.0, 0.6), Fresh(0.8, 0.5)), (FreshPoly.regular(6, 1.0), Fresh(1.0, 0.6)),
                 (FreshPoly.regular(5, 1.0), FreshPoly.regular(7, 0.8))):
        for _ in range(50):
            got = D._FAST(a, pa, b, pb, None)
            assert got is not None and np.array_equal(_bits(got), _bits(D._min_distance_py(a, pa, b, pb, None)))


@needs_extension
@pytest.mark.parametrize("layout", ["reversed", "zero_stride", "huge_stride", "readonly", "misaligned"])
def test_the_fast_path_reads_every_pose_layout(layout):
    D = _fast()
    from convex_nav.geometry import ConvexPolygon, Superellipse

    a, b = ConvexPolygon.regular(6, 1.0), Superellipse(1.0, 0.7, 4.0)
    pa, pb = np.array([0.5, -0.2, 0.3]), np.array([2.4, 0.9, -1.0])
    if layout == "reversed":
        qa = pa[::-1].copy()[::-1]
    elif layout == "zero_stride":
        pa = np.full(3, 0.25)
        qa = np.lib.stride_tricks.as_strided(np.array([0.25]), (3,), (0,))
    elif layout == "huge_stride":
        qa = np.zeros(3 * 4096)[:: 4096]
        qa[:] = pa
    elif layout == "readonly":
        qa = pa.copy()
        qa.flags.writeable = False
    else:
        qa = _misaligned(pa)
    got = D._FAST(a, qa, b, pb, None)
    assert got is not None and np.array_equal(_bits(got), _bits(D._min_distance_py(a, pa, b, pb, None)))
    got = D._FAST(b, pb, a, qa, None)
    assert got is not None and np.array_equal(_bits(got), _bits(D._min_distance_py(b, pb, a, pa, None)))


@needs_extension
def test_the_fast_path_allocates_nothing_it_keeps():
    """No buffer, result or reference is kept by the C function over many calls (traced numpy memory and the
    result type's reference count come back; a failing call frees its buffer too)."""
    import gc
    import tracemalloc

    D = _fast()
    from convex_nav.geometry import ConvexPolygon, Ellipse

    a, b = ConvexPolygon.regular(5, 1.0), Ellipse(1.0, 0.6)
    pa, pb, bad = np.array([0.0, 0.0, 0.3]), np.array([3.0, 1.0, 2.0]), np.array([np.nan, 0.0, 0.0])
    r = D._FAST(a, pa, b, pb, None)
    for _ in range(100):  # warm up
        D._FAST(a, pa, b, pb, r)
        D._FAST(a, bad, b, pb, None)
    gc.collect()
    type_refs = sys.getrefcount(D.DistanceResult)
    tracemalloc.start()
    before = tracemalloc.get_traced_memory()[0]
    for _ in range(3000):
        D._FAST(a, pa, b, pb, None)
        D._FAST(a, pa, b, pb, r)
        D._FAST(a, bad, b, pb, None)
    gc.collect()
    grown = tracemalloc.get_traced_memory()[0] - before
    tracemalloc.stop()
    type_refs_after = sys.getrefcount(D.DistanceResult)  # (outside the assert: pytest's rewriting holds one)
    assert grown < 50_000  # 9,000 calls of a 10 kB buffer each: nothing kept
    assert type_refs_after == type_refs


def test_the_build_finds_numbas_c_entry_point_by_its_mangled_prefix():
    """The build's symbol filter: the entry's C entry point (mangled name, then its ABI tags or arguments),
    not a longer name nor another module's function of the same name."""
    from convex_nav._build import _cfunc_prefix, _Exports

    prefix = _cfunc_prefix("convex_nav._kernels", "pair_distance")
    assert prefix == "cfunc._ZN10convex_nav8_kernels13pair_distance"
    ex = _Exports({"k": prefix})
    ex.append("PyInit__compiled")
    assert "PyInit__compiled" in ex and "other" not in ex
    assert prefix + "B4v248B40c8tJTIeFIE5ArrayIdLi1E1C7mutable7alignedE" in ex
    assert prefix + "E5ArrayIdLi1E1C7mutable7alignedE" in ex
    assert prefix + "2B4v1E" not in ex and "_ZN10convex_nav8_kernels13pair_distanceB4v1E" not in ex
    assert "cfunc._ZN10convex_nav4env13pair_distanceB4v1E" not in ex
    assert ex.found == {"k": [prefix + "B4v248B40c8tJTIeFIE5ArrayIdLi1E1C7mutable7alignedE",
                              prefix + "E5ArrayIdLi1E1C7mutable7alignedE"]}
    if BUILT:
        symbol = json.loads(_jit.stamp_path().read_text()).get("cfuncs", {}).get("convex_nav._kernels.pair_distance")
        assert symbol is None or symbol.startswith(prefix + "B")
