"""Dependency drift: registration never breaks ``import convex_nav``, mpe2's renamed simple_spread, the build
without numba's ``pycc``."""

from __future__ import annotations

import os
import subprocess
import sys
import warnings
from pathlib import Path

import pettingzoo
import pytest

from convex_nav import env_v0


def test_missing_registry_is_skipped_with_a_warning(monkeypatch):
    """PettingZoo < 1.27 has no ``pettingzoo.register``: a warning, False, nothing raised."""
    monkeypatch.delattr(pettingzoo, "register", raising=False)
    with pytest.warns(RuntimeWarning, match="registry is not available"):
        assert env_v0.register_envs() is False


def test_incompatible_registry_is_skipped_with_a_warning(monkeypatch):
    def broken(*args, **kwargs):
        raise TypeError("register() got an unexpected keyword argument 'kwargs'")

    monkeypatch.setattr(pettingzoo, "register", broken, raising=False)
    monkeypatch.setattr(pettingzoo, "parallel_registry", {}, raising=False)
    monkeypatch.setattr(pettingzoo, "aec_registry", {}, raising=False)
    with pytest.warns(RuntimeWarning, match="registering the convex_nav"):
        assert env_v0.register_envs() is False


def test_import_without_a_registry_in_a_fresh_process():
    """``import convex_nav`` with a PettingZoo that lacks the registry (as 1.26.1, which AgileRL pins)."""
    code = (
        "import warnings, pettingzoo\n"
        "if hasattr(pettingzoo, 'register'):\n"
        "    del pettingzoo.register\n"
        "with warnings.catch_warnings(record=True) as w:\n"
        "    warnings.simplefilter('always')\n"
        "    import convex_nav\n"
        "assert any('registry is not available' in str(x.message) for x in w), [str(x.message) for x in w]\n"
        "env = convex_nav.parallel_env('circle_swap', n_agents=2)\n"
        "env.reset(seed=0)\n"
        "print('ok')\n"
    )
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=600)
    assert out.returncode == 0 and out.stdout.strip().endswith("ok"), out.stderr


def test_registration_with_the_installed_registry():
    if not hasattr(pettingzoo, "register"):
        pytest.skip("this PettingZoo has no environment registry")
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        assert env_v0.register_envs() is True


def test_simple_spread_module_takes_either_name(monkeypatch):
    mpe2 = pytest.importorskip("mpe2")
    from benchmarks.env import simple_spread_module

    mod = simple_spread_module()
    assert mod.__name__ in ("mpe2.simple_spread_v4", "mpe2.simple_spread_v3")
    assert callable(mod.parallel_env)
    # an mpe2 with only the other name is found too
    import importlib

    real = importlib.import_module
    gone = mod.__name__

    def fake(name, *args):
        if name == gone:
            raise ImportError(f"No module named {name!r}")
        if name.startswith("mpe2.simple_spread_v"):
            return mod
        return real(name, *args)

    monkeypatch.setattr(importlib, "import_module", fake)
    assert simple_spread_module() is mod
    del mpe2


def test_the_build_without_pycc_says_why_and_leaves_the_jit(tmp_path):
    """numba's pycc gone (simulated: a ``sitecustomize`` that blocks its import in every interpreter the
    command starts): ``python -m convex_nav._build`` names the reason, exits 0 and touches no extension file;
    with ``--strict`` it fails; the package then runs its kernels on the JIT."""
    root = Path(__file__).resolve().parents[1]
    (tmp_path / "sitecustomize.py").write_text("import sys\nsys.modules['numba.pycc'] = None\n")
    env = {**os.environ, "PYTHONPATH": f"{tmp_path}{os.pathsep}{root}"}
    blocked = subprocess.run([sys.executable, "-c", "import numba.pycc"], env=env, capture_output=True, text=True)
    assert blocked.returncode != 0 and "numba.pycc" in blocked.stderr  # the simulation holds
    files = {p: p.stat().st_mtime_ns for p in (root / "convex_nav").glob("_*.so")}
    stamp = root / "convex_nav" / "_compiled.json"
    before = stamp.read_bytes() if stamp.exists() else None
    run = subprocess.run([sys.executable, "-m", "convex_nav._build", "--no-warm"], env=env, cwd=root,
                         capture_output=True, text=True, timeout=300)
    assert run.returncode == 0, run.stderr
    assert "ahead-of-time build is unavailable: numba.pycc does not import" in run.stderr
    assert "numba JIT" in run.stderr
    strict = subprocess.run([sys.executable, "-m", "convex_nav._build", "--strict"], env=env, cwd=root,
                            capture_output=True, text=True, timeout=300)
    assert strict.returncode == 1 and "unavailable" in strict.stderr
    assert {p: p.stat().st_mtime_ns for p in (root / "convex_nav").glob("_*.so")} == files
    assert (stamp.read_bytes() if stamp.exists() else None) == before
    code = ("import numpy as np; from convex_nav.distance import min_distance; from convex_nav.geometry import Ellipse; "
            "from convex_nav._jit import kernel_backend; e = Ellipse(1.0, 0.5); "
            "print(round(min_distance(e, np.zeros(3), e, np.array([3.0, 0, 0])).distance, 12))")
    jit = subprocess.run([sys.executable, "-c", code], env={**env, "CONVEX_NAV_COMPILED": "0"}, cwd=root,
                         capture_output=True, text=True, timeout=600)
    assert jit.returncode == 0, jit.stderr
    assert jit.stdout.split()[-1] == "1.0"
