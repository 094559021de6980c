"""Compile every kernel called from Python ahead of time into the extension ``convex_nav._compiled``.

    python -m convex_nav._build              # for this machine's CPU (what ``make install`` runs)
    python -m convex_nav._build --portable   # for any x86-64 / aarch64 CPU of this platform (a wheel)

numba's ``pycc`` compiles each :func:`convex_nav._jit.entry` with its declared signature, and the kernels
they call, into one shared library next to the sources, and writes ``_compiled.stamp`` (the kernel sources'
hash and the numba, numpy and Python versions, :func:`convex_nav._jit.compiled_stamp`). Importing the
package then loads the library instead of compiling (see the comment in :mod:`convex_nav._jit`); with
another stamp it is not used. The build compiles what a first JIT run compiles (it reads numba's cache
where the kernels are cached already), so it takes about as long as a cold first run.
"""

from __future__ import annotations

import argparse
import importlib
import json
import os
import sys
import time
from pathlib import Path
from typing import Any


def kernel_modules() -> list[str]:
    """The project's modules that define kernels (those :func:`convex_nav._jit.kernel_stamp` hashes)."""
    from convex_nav import _jit

    return [".".join(p.relative_to(_jit.ROOT).with_suffix("").parts) for p in _jit.kernel_files()
            if p.name != "_jit.py"]


def workload(steps: int = 3) -> None:
    """Call every kernel from Python once, as the package calls them: every scenario raw, with each shield
    (every formulation, both QP backends) and in a vector env; the distance entry points; every dynamics
    model's batched maps. The build compiles the signatures this leaves (one per entry)."""
    import numpy as np

    import convex_nav
    import shields
    from convex_nav.distance import DistanceBatch, min_distance
    from convex_nav.dynamics import Integrator, Unicycle
    from convex_nav.geometry import ConvexPolygon, DiscIntersection, Ellipse, Superellipse
    from convex_nav.scenarios import SCENARIOS
    from shields.registry import FORMULATIONS
    from shields._sparse import RowMatrix, mark_violated, split_components
    from shields.ncbf import NCBFFilter, ShieldConfig
    from shields.qp import BACKENDS

    def run(env: object, seed: int) -> None:
        env.reset(seed=seed)  # type: ignore[attr-defined]
        for _ in range(steps):
            acts = {a: env.action_space(a).sample() for a in env.agents}  # type: ignore[attr-defined]
            env.step(acts)  # type: ignore[attr-defined]

    for name in SCENARIOS:
        run(convex_nav.parallel_env(name), 0)
        run(shields.NoShield(convex_nav.parallel_env(name)), 0)
        run(shields.CircleCBFShield(convex_nav.parallel_env(name)), 0)
        for form in FORMULATIONS:
            for backend in BACKENDS:
                run(shields.NCBFShield(convex_nav.parallel_env(name), formulation=form, backend=backend), 0)
        for shield in (None, "ncbf", "circle"):
            venv = convex_nav.vector_env(name, num_envs=2, shield=shield)
            venv.reset(seed=0)
            for _ in range(steps):
                venv.step(venv.action_space.sample())
    # the shields' hook alone (the way back to actions, which their own step skips)
    hooked = shields.NCBFShield(convex_nav.parallel_env("paper_convex"))
    hooked.reset(seed=0)
    hooked.action({a: hooked.action_space(a).sample() for a in hooked.agents})
    # a class-K function of the user's: the envelope rows from Python (the linear one builds them compiled)
    filt = NCBFFilter([Ellipse(1.0, 0.6), Ellipse(1.0, 0.6)], [Integrator(), Unicycle()],
                      config=ShieldConfig(formulation="envelope", dt=0.1), alpha_fn=lambda x: 2.0 * x)
    u = np.zeros((2, filt.m_max))
    u[:, 0] = (1.0, -1.0)  # toward each other
    filt.certify(np.array([[0.0, 0.0, 0.0], [2.5, 0.0, 0.0]]), u)
    shapes = [ConvexPolygon.regular(5, 1.0), Ellipse(1.0, 0.6), Superellipse(1.0, 0.7, 4.0),
              DiscIntersection(np.array([[0.0, 0.0], [0.4, 0.0]]), np.array([1.0, 1.0]))]
    poses = np.array([[0.0, 0.0, 0.1], [3.0, 0.5, 0.2], [-3.0, 0.2, 0.3], [0.0, 3.1, -0.4]])
    for a in range(len(shapes)):
        for b in range(len(shapes)):
            r = min_distance(shapes[a], poses[a], shapes[b], poses[b])
            min_distance(shapes[a], poses[a], shapes[b], poses[b], warm_start=r)
    for model in (Integrator(), Unicycle()):  # the models' batched maps (the env steps all agents at once)
        x = np.zeros((2, 3))
        u = np.zeros((2, model.input_dim))
        model.step_batch(x, u, 0.1)
        model.g_batch(x)
    # a world above the split threshold: split rows, the working set's compiled group solves
    for backend in BACKENDS:  # (the default runs the split and the working set inside its compiled stages)
        run(shields.NCBFShield(convex_nav.parallel_env("circle_swap", n_agents=70, radius=20.0), backend=backend), 0)
    # the sparse QP's paths past the dense solve (many variables; groups after a failed solve)
    A = RowMatrix.from_dense(np.array([[1.0, 0.0], [0.0, 1.0]]))
    mark_violated(A.indptr, A.indices, A.data, np.zeros(2), np.ones(2), np.full(2, np.inf), 1e-9,
                  np.zeros(2, np.bool_))
    split_components(A.indptr, A.indices, A.data, np.flatnonzero(np.ones(2)), 2)
    from shields._stages import relax_rows  # the relaxed QP of the Python stages (rarely reached in 3 steps)

    relax_rows(A.indptr, A.indices, A.data, np.ones(2), np.full(2, np.inf), np.full(2, 2.0), np.zeros(2),
               np.full(2, -1.0), np.ones(2), np.zeros(2), 1e4)
    batch = DistanceBatch(shapes)
    pairs = np.array([[i, j] for i in range(4) for j in range(i + 1, 4)])
    res = batch.compute(poses, pairs, lookahead=0.5)
    batch.compute(poses, pairs, warm_start=res.direction, validate=False)


def build(portable: bool = False, quiet: bool = False) -> Path:
    """Build the extension (in a fresh interpreter: the package is imported there with
    ``CONVEX_NAV_COMPILED=record``, so that the JIT entries note the types every call from Python passes, and
    no older extension is used); returns its path."""
    import subprocess

    env = dict(os.environ, CONVEX_NAV_COMPILED="record")
    root = str(Path(__file__).resolve().parent.parent)
    env["PYTHONPATH"] = root + os.pathsep + env.get("PYTHONPATH", "")
    code = f"from convex_nav._build import _build_here; print(_build_here({portable!r}, {quiet!r}))"
    res = subprocess.run([sys.executable, "-c", code], env=env, cwd=root, stdout=subprocess.PIPE, text=True)
    if res.returncode != 0:
        raise RuntimeError(f"convex_nav._build failed (exit {res.returncode}; its errors are above)")
    return Path(res.stdout.strip().splitlines()[-1])


def _build_here(portable: bool, quiet: bool) -> Path:
    if os.environ.get("CONVEX_NAV_COMPILED") != "record":
        raise RuntimeError("_build_here: run through build()")
    from numba.core import types
    from numba.pycc import CC

    from convex_nav import _jit

    record = _jit.recorded_calls()
    for name in kernel_modules():
        importlib.import_module(name)
    pkg = Path(_jit.__file__).resolve().parent
    stamp = _jit.stamp_path()
    stamp.unlink(missing_ok=True)  # a half-built extension is never used
    for old in [*pkg.glob("_compiled.*.so"), *pkg.glob("_fastpath.*.so")]:
        old.unlink()
    cc = CC(_jit.EXTENSION.rsplit(".", 1)[1])
    cc.output_dir = str(pkg)
    cc.target_cpu = "generic" if portable else "host"
    cc.verbose = False
    t0 = time.perf_counter()
    workload()
    t1 = time.perf_counter()
    specs, missing = {}, []
    for (module, name), disp in sorted(_jit.ENTRIES.items()):
        calls = record.get((module, name), set())
        if not calls:  # stays a JIT entry (compiled on its first call)
            missing.append(f"{module}.{name}")
            continue
        # a read-only array the JIT compiled for is one the kernel never writes (numba refuses the write):
        # the extension takes it as the writable type (its wrapper does not look at the flag)
        # an explicit signature (the JIT casts every call to it) is compiled as declared
        declared = _jit.DECLARED.get((module, name))
        canon = ({tuple(declared.args)} if declared is not None else
                 {tuple(t.copy(readonly=False) if isinstance(t, types.Array) else t for t in c) for c in calls})
        if len(canon) != 1:
            raise RuntimeError(f"{module}.{name} is called from Python with {len(canon)} signatures: {canon}; "
                               "an entry has one (make the callers pass the same types)")
        (args,) = canon
        readonly_ok = [any(isinstance(c[k], types.Array) and not c[k].mutable for c in calls)
                       for k in range(len(args))]
        disp.compile(args)  # compiled by the workload already, unless only read-only arrays came
        sig = disp.overloads[args].signature
        key = _jit.export_name(module, name)
        cc.export(key, sig)(disp.py_func)
        specs[key] = [_jit.arg_spec(t, ro) for t, ro in zip(sig.args, readonly_ok)]
    if missing and not quiet:
        print(f"convex_nav._build: not called by the workload, left to the JIT: {missing}", file=sys.stderr)
    found: dict[str, list[str]] | None = None  # the C entry points' symbols (None: not looked for)
    try:
        found = _compile_exporting(cc, {f"{m}.{n}": _cfunc_prefix(m, n) for m, n in C_CALLERS}).found
    except Exception as e:  # noqa: BLE001 -- pycc's internals moved: the extension without the C fast path
        print(f"convex_nav._build: cannot export the C entry points ({e!r}): no C fast path", file=sys.stderr)
        cc.compile()
    (out,) = pkg.glob("_compiled.*.so")
    cfuncs = {}
    if found is not None and len(found) == len(C_CALLERS) and all(len(v) == 1 for v in found.values()):
        try:
            _compile_fastpath(pkg)
        except Exception as e:  # noqa: BLE001 -- the compiled kernels stand without it (the Python path)
            print(f"convex_nav._build: the C fast path did not compile ({e}): not used", file=sys.stderr)
        else:
            cfuncs = {key: names[0] for key, names in found.items()}
    elif found is not None and not quiet:
        print(f"convex_nav._build: C entry points not found ({found}): no C fast path", file=sys.stderr)
    meta = {"stamp": _jit.compiled_stamp(), "entries": specs, "cfuncs": cfuncs}
    stamp.write_text(json.dumps(meta, indent=0) + "\n")  # the check below loads the fast path through it
    agrees = False
    try:
        agrees = not cfuncs or _fastpath_agrees(quiet)
    finally:
        if not agrees:
            # the Python path only (the same numbers, slower single calls): never a fast path not checked
            for so in pkg.glob("_fastpath.*.so"):
                so.unlink()
            stamp.write_text(json.dumps(dict(meta, cfuncs={}), indent=0) + "\n")
    if not quiet:
        print(f"convex_nav._build: {len(specs)} kernels -> {out.name} in {time.perf_counter() - t0:.1f} s "
              f"(the JIT workload {t1 - t0:.1f} s)", file=sys.stderr)
    return out


# the entries called from C (convex_nav/_fastpath.c): the build keeps their C entry points visible
C_CALLERS = (("convex_nav._kernels", "pair_distance"),)


def _cfunc_prefix(module: str, name: str) -> str:
    """The start of the symbol of numba's C entry point of ``module.name`` (its mangled name, before the ABI
    tags and the argument types)."""
    return "cfunc._ZN" + "".join(f"{len(p)}{p}" for p in (*module.split("."), name))


class _Exports(list):  # type: ignore[type-arg]
    """pycc's list of the symbols its library keeps visible (it hides every other function), answering yes
    as well for the C entry points of ``prefixes`` (key -> symbol prefix), whose names it notes in ``found``."""

    def __init__(self, prefixes: dict[str, str]):
        super().__init__()
        self.prefixes = prefixes
        self.found: dict[str, list[str]] = {}

    def __contains__(self, name: object) -> bool:
        if isinstance(name, str):
            for key, prefix in self.prefixes.items():
                if name.startswith(prefix) and name[len(prefix) : len(prefix) + 1] in ("B", "E"):
                    self.found.setdefault(key, []).append(name)
                    return True
        return super().__contains__(name)


def _compile_exporting(cc: Any, prefixes: dict[str, str]) -> _Exports:
    """``cc.compile()``, with pycc's module compiler keeping the C entry points of ``prefixes`` visible."""
    import numba.pycc.cc as pycc_cc

    exports = _Exports(prefixes)
    base = pycc_cc.ModuleCompiler

    class _Compiler(base):  # type: ignore[misc, valid-type]
        def __init__(self, *args: Any, **kwargs: Any):
            super().__init__(*args, **kwargs)
            self.dll_exports = exports

    pycc_cc.ModuleCompiler = _Compiler
    try:
        cc.compile()
    finally:
        pycc_cc.ModuleCompiler = base
    return exports


def _compile_fastpath(pkg: Path) -> Path:
    """Compile ``convex_nav/_fastpath.c`` into the extension ``convex_nav._fastpath`` (numba's toolchain, the
    one pycc uses; numpy's headers)."""
    import sysconfig
    import tempfile

    import numpy as np
    from numba.pycc.platform import Toolchain

    from convex_nav import _jit

    tc = Toolchain()
    tc.verbose = False
    out = pkg / ("_fastpath" + sysconfig.get_config_var("EXT_SUFFIX"))
    with tempfile.TemporaryDirectory(prefix="convex-nav-fastpath-") as tmp:
        objects = tc.compile_objects([str(_jit.FASTPATH_SOURCE)], tmp,
                                     include_dirs=tc.get_python_include_dirs() + [np.get_include()])
        tc.link_shared(str(out), objects, tc.get_python_libraries(), tc.get_python_library_dirs(),
                       export_symbols=["PyInit__fastpath"])
    return out


def _fastpath_agrees(quiet: bool) -> bool:
    """In a fresh process: the C fast path is in use and gives the Python path's outputs bit for bit
    (:func:`convex_nav.distance._check_fast_path`)."""
    import subprocess

    root = str(Path(__file__).resolve().parent.parent)
    env = {k: v for k, v in os.environ.items() if k != "CONVEX_NAV_COMPILED"}
    env["PYTHONPATH"] = root + os.pathsep + env.get("PYTHONPATH", "")
    code = "from convex_nav.distance import _check_fast_path; print(_check_fast_path())"
    res = subprocess.run([sys.executable, "-c", code], env=env, cwd=root, capture_output=True, text=True, check=False)
    ok = res.returncode == 0 and res.stdout.strip().splitlines()[-1:] == ["0"]
    if not ok:
        print(f"convex_nav._build: the C fast path disagrees with the Python path or does not load; not used "
              f"(single calls take the Python path):\n{res.stdout}{res.stderr}", file=sys.stderr)
    return ok


def aot_unavailable() -> str | None:
    """Why the ahead-of-time build cannot run here (numba's ``pycc`` does not import: numba marks it pending
    deprecation), or None."""
    try:
        import numba.pycc  # noqa: F401
    except Exception as e:  # noqa: BLE001 -- any failure to import it means no AOT build
        return f"numba.pycc does not import ({type(e).__name__}: {e})"
    return None


def warm_jit_cache() -> None:
    """Fill numba's on-disk cache by running :func:`workload` under the JIT (in a fresh interpreter, with the
    extension switched off), so that a first run loads cached kernels instead of compiling them."""
    import subprocess

    root = str(Path(__file__).resolve().parent.parent)
    env = dict(os.environ, CONVEX_NAV_COMPILED="0")
    env["PYTHONPATH"] = root + os.pathsep + env.get("PYTHONPATH", "")
    code = "from convex_nav._build import workload; workload()"
    res = subprocess.run([sys.executable, "-c", code], env=env, cwd=root, check=False)
    if res.returncode != 0:
        raise RuntimeError(f"convex_nav._build: warming numba's cache failed (exit {res.returncode})")


def main(argv: list[str] | None = None) -> int:
    """The command line (``make install`` / ``make build``). Without an ahead-of-time toolchain, or when the
    build fails, it says why, fills numba's cache instead (unless ``--no-warm``) and exits 0: the package then
    runs on the JIT (a first process compiles what the cache lacks); ``--strict`` makes that an error."""
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--portable", action="store_true", help="generic CPU (a wheel), not this machine's")
    ap.add_argument("--if-stale", action="store_true", help="only when the extension is missing or stale")
    ap.add_argument("--strict", action="store_true", help="fail (exit 1) when the ahead-of-time build cannot run")
    ap.add_argument("--no-warm", action="store_true", help="without the AOT build, do not fill numba's cache")
    ap.add_argument("--warm-only", action="store_true", help="only fill numba's cache (the JIT workload; make warm)")
    args = ap.parse_args(argv)
    if args.warm_only:
        warm_jit_cache()
        print("convex_nav._build: numba's cache holds every kernel the workload calls", file=sys.stderr)
        return 0
    if args.if_stale:
        from convex_nav import _jit

        if _jit.compiled_module() is not None:
            print("convex_nav._build: the compiled kernels are up to date", file=sys.stderr)
            return 0
    why = aot_unavailable()
    if why is None:
        try:
            build(portable=args.portable)
            return 0
        except Exception as e:  # noqa: BLE001 -- reported below; the JIT still works
            why = str(e)
    print(f"convex_nav._build: the ahead-of-time build is unavailable: {why}. The kernels stay numba JIT "
          "kernels: a first run compiles what numba's on-disk cache lacks (about a minute here), then they load "
          "from the cache (NUMBA_CACHE_DIR, or __pycache__ beside the sources; README, Cold start).",
          file=sys.stderr)
    if args.strict:
        return 1
    if not args.no_warm:
        print("convex_nav._build: filling numba's cache now (the JIT workload)", file=sys.stderr)
        warm_jit_cache()
    return 0


if __name__ == "__main__":
    sys.exit(main())
