"""Cold start: every compiled distance kernel has exactly one specialisation (a literal-typed or
other-width argument would compile the call tree below it again), checked in a fresh process with an
empty numba cache; the entry points that the environment and the shields do not need are compiled on
their first call only. (The JIT path: the compiled extension, when built, is turned off here.)"""

from __future__ import annotations

import json
import os
import subprocess
import sys
import tempfile

CODE = r"""
import json
import numba
import numpy as np
import convex_nav._kernels as K
from convex_nav.distance import DistanceBatch, min_distance
from convex_nav.geometry import ConvexPolygon, Ellipse

Dispatcher = numba.core.registry.CPUDispatcher
lazy = {name: isinstance(getattr(K, name), Dispatcher) for name in ("pair_distance", "check_batch")}
shapes = [ConvexPolygon.regular(5, 1.0), Ellipse(1.0, 0.6)]
batch = DistanceBatch(shapes)
X, pq, wq = np.array([[0.0, 0.0, 0.1], [3.0, 0.5, 0.2]]), np.array([[0, 1]]), np.zeros((1, 2))
batch.compute(X, pq)  # validated: check_batch
K.batch_rows(batch.kinds, batch.counts, batch.rows, X, pq, wq, 0.0, np.empty((1, K.NOUT)))  # (the shields)
@numba.njit
def separation(kinds, counts, rows, X, pq, wq, sep):  # (the env's kernel calls it so: a kernel, no Python wrapper)
    K.batch_separation(kinds, counts, rows, X, pq, wq, 0.0, sep)
separation(batch.kinds, batch.counts, batch.rows, X, pq, wq, np.empty((1, 4)))
min_distance(shapes[0], np.array([0.0, 0.0, 0.1]), shapes[1], np.array([3.0, 0.5, 0.2]))  # pair_distance
read_only = np.array([0.0, 0.0, 0.1])
read_only.flags.writeable = False
min_distance(shapes[0], read_only, shapes[1], [3, 0, 0])  # other argument types: cast, or a copy
ref = min_distance(shapes[0], np.array([0.0, 0.0, 0.1]), shapes[1], np.array([3.0, 0.5, 0.2]))._buf[: K.B_WS]
raw = np.zeros(25, np.uint8)
misaligned = np.ndarray((3,), np.float64, raw.data, 1)
misaligned[:] = [3.0, 0.5, 0.2]
strided = np.repeat([0.0, 0.0, 0.1], 2)[::2]
same_numbers = bool(np.array_equal(min_distance(shapes[0], strided, shapes[1], misaligned)._buf[: K.B_WS], ref))
counts = {}
inlined = []
for name in dir(K):
    f = getattr(K, name)
    if isinstance(f, Dispatcher):
        if f.targetoptions.get("inline") == "always":  # numba inlines its IR into the callers instead
            inlined.append(name)
            assert not f.signatures, name
        else:
            counts[name] = len(f.signatures)
from convex_nav.kinds import _common, discs, polygon, superellipse
kinds_compiled = sorted(f"{mod.__name__}.{name}" for mod in (_common, discs, polygon, superellipse)
                        for name in dir(mod) if isinstance(getattr(mod, name), Dispatcher)
                        and (getattr(mod, name).targetoptions.get("inline") != "always" or getattr(mod, name).signatures))
print(json.dumps({"counts": counts, "compiled_at_import": lazy, "inlined": inlined, "same_numbers": same_numbers,
                  "kinds_compiled": kinds_compiled}))
"""


def test_one_specialisation_per_kernel():
    root = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
    with tempfile.TemporaryDirectory() as cache:
        # numba's JIT path (the compiled extension off: it compiles nothing)
        env = dict(os.environ, NUMBA_CACHE_DIR=cache, CONVEX_NAV_COMPILED="0", PYTHONPATH=root + os.pathsep + os.environ.get("PYTHONPATH", ""))
        out = subprocess.run([sys.executable, "-c", CODE], capture_output=True, text=True, timeout=900, env=env, cwd=root)
    assert out.returncode == 0, out.stderr
    res = json.loads(out.stdout.strip().splitlines()[-1])
    counts = res["counts"]
    assert res["compiled_at_import"] == {"pair_distance": False, "check_batch": False}
    assert len(counts) > 30  # the whole call tree was compiled
    assert {"batch_distance", "batch_rows", "batch_separation", "pair_distance", "check_batch"} <= set(counts)
    assert res["inlined"] == ["_eval", "_pair", "_solve2", "_support"]
    assert res["kinds_compiled"] == []  # the kinds' kernels (convex_nav.kinds) are all inlined into their callers
    assert res["same_numbers"]  # a strided and a misaligned pose: the numbers of contiguous ones (the JIT path)
    assert {n: c for n, c in counts.items() if c != 1} == {}
