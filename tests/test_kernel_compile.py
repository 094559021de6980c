"""Cold start: every compiled distance kernel has exactly one specialisation (a literal-typed or
other-width argument would compile the call tree below it again), checked in a fresh process with an
empty numba cache."""

from __future__ import annotations

import json
import os
import subprocess
import sys
import tempfile

CODE = r"""
import json
import numba
import convex_nav._kernels as K
counts = {}
for name in dir(K):
    f = getattr(K, name)
    if isinstance(f, numba.core.registry.CPUDispatcher):
        counts[name] = len(f.signatures)
print(json.dumps(counts))
"""


def test_one_specialisation_per_kernel():
    root = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
    with tempfile.TemporaryDirectory() as cache:
        env = dict(os.environ, NUMBA_CACHE_DIR=cache, PYTHONPATH=root + os.pathsep + os.environ.get("PYTHONPATH", ""))
        out = subprocess.run([sys.executable, "-c", CODE], capture_output=True, text=True, timeout=900, env=env, cwd=root)
    assert out.returncode == 0, out.stderr
    counts = json.loads(out.stdout.strip().splitlines()[-1])
    assert len(counts) > 30  # the whole call tree was compiled (at import: the entry points are eager)
    assert {n: c for n, c in counts.items() if c != 1} == {}
