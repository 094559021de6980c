"""The package build: setuptools with one more step, the kernels compiled ahead of time into a wheel.

``pip install .`` and ``pip wheel .`` run ``python -m convex_nav._build --portable`` on the copy of the package
being built, so the wheel carries ``convex_nav/_compiled*.so`` (for any CPU of the platform) and its stamp: an
installed wheel loads the kernels instead of compiling them (README, Cold start). When the ahead-of-time build
cannot run there, the build says why and the wheel is built without them (the package then runs on numba's
JIT), so the build never fails over it. An editable install (``pip install -e .``, what ``make install`` does)
skips this step: ``make install`` compiles into the source tree itself. ``CONVEX_NAV_AOT=0`` skips it too.
"""

from __future__ import annotations

import os
import subprocess
import sys
import tempfile

from setuptools import Distribution, setup
from setuptools.command.build_py import build_py


class PlatformDistribution(Distribution):
    """The wheel carries compiled shared libraries: tag it for this platform and Python, not ``py3-none-any``."""

    def has_ext_modules(self) -> bool:
        return True


class BuildPyWithKernels(build_py):
    """``build_py``, then the ahead-of-time kernels compiled into the build folder's copy of the package."""

    def run(self) -> None:
        super().run()
        if getattr(self, "editable_mode", False) or os.environ.get("CONVEX_NAV_AOT") == "0":
            return
        lib = os.path.abspath(self.build_lib)
        with tempfile.TemporaryDirectory(prefix="convex-nav-build-cache-") as cache:
            env = {k: v for k, v in os.environ.items() if k != "CONVEX_NAV_COMPILED"}
            env.update(NUMBA_CACHE_DIR=cache, PYTHONPATH=lib)  # the copy being built, a cache outside it
            res = subprocess.run([sys.executable, "-m", "convex_nav._build", "--portable", "--no-warm"], cwd=lib,
                                 env=env, check=False)
        if res.returncode != 0:
            print(f"convex_nav: the ahead-of-time kernels were not built (exit {res.returncode}); the package "
                  "runs on numba's JIT", file=sys.stderr)


setup(cmdclass={"build_py": BuildPyWithKernels}, distclass=PlatformDistribution)
