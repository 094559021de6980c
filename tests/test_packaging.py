"""Dependency drift: registration never breaks ``import convex_nav``, mpe2's renamed simple_spread."""

from __future__ import annotations

import subprocess
import sys
import warnings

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
