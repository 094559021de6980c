"""numba's on-disk cache, made safe across modules.

numba keys a cached kernel by the source of the file that defines it. A kernel that calls a kernel (or
reads a constant) of another module has that code compiled into its own cache entry, so after an edit or
an in-place upgrade of the other module alone, the stale entry is still loaded: wrong output columns,
out-of-bounds writes, a crash. Every kernel module of this project imports :data:`njit` from here: its
cache entries are stamped with a hash of *all* of the project's kernel modules (every ``.py`` file of
``convex_nav`` and ``shields`` that imports this module), so any change to any of them recompiles every
kernel once. Files outside the project keep numba's own locators.
"""

from __future__ import annotations

import functools
import hashlib
from pathlib import Path

from numba import njit
from numba.core import caching

__all__ = ["njit", "kernel_stamp"]

ROOT = Path(__file__).resolve().parent.parent
"""The folder that holds the packages whose kernels are compiled (``convex_nav``, ``shields``)."""
_PACKAGES = ("convex_nav", "shields")
_MARK = "from convex_nav._jit import"


def kernel_files() -> list[Path]:
    """The project's kernel modules (every ``.py`` file of the packages that imports this one), and this
    file, sorted by path."""
    return [path for pkg in _PACKAGES for path in sorted((ROOT / pkg).rglob("*.py"))
            if path.name == "_jit.py" or _MARK.encode() in path.read_bytes()]


@functools.lru_cache(maxsize=1)
def kernel_stamp() -> str:
    """SHA-256 over the sources of the project's kernel modules (sorted by path)."""
    h = hashlib.sha256()
    for path in kernel_files():
        h.update(str(path.relative_to(ROOT)).encode())
        h.update(path.read_bytes())
    return h.hexdigest()


def _ours(py_file: str) -> bool:
    try:
        rel = Path(py_file).resolve().relative_to(ROOT)
    except ValueError:
        return False
    return rel.parts[0] in _PACKAGES


# numba 0.60 names these with a leading underscore, 0.68 without
_InTree = getattr(caching, "InTreeCacheLocator", None) or caching._InTreeCacheLocator
_UserDir = getattr(caching, "UserProvidedCacheLocator", None) or caching._UserProvidedCacheLocator
_Impl = getattr(caching, "CacheImpl", None) or caching._CacheImpl


class _ProjectStamp:
    """Mixin: the project's files only, stamped with every kernel module's source."""

    def get_source_stamp(self):  # type: ignore[no-untyped-def]
        return (super().get_source_stamp(), kernel_stamp())  # type: ignore[misc]

    @classmethod
    def from_function(cls, py_func, py_file):  # type: ignore[no-untyped-def]
        if not _ours(py_file):
            return None
        return super().from_function(py_func, py_file)  # type: ignore[misc]


class _ProjectLocator(_ProjectStamp, _InTree):  # type: ignore[misc, valid-type]
    """In-tree cache (``__pycache__``)."""


class _ProjectUserLocator(_ProjectStamp, _UserDir):  # type: ignore[misc, valid-type]
    """The same with ``NUMBA_CACHE_DIR`` set."""


def _install() -> None:
    locators = _Impl._locator_classes
    for cls in (_ProjectLocator, _ProjectUserLocator):  # user-provided directory first, as numba does
        if cls not in locators:
            locators.insert(0, cls)


_install()


# --- ahead-of-time compiled kernels -----------------------------------------------------------------------
#
# Every kernel called from Python is declared with :func:`entry`. ``python -m convex_nav._build`` (run by
# ``make install``) records the one signature each is called with from Python (its workload, under the JIT)
# and compiles them all ahead of time with numba's ``pycc`` into the extension module
# ``convex_nav._compiled`` beside the sources, stamped with :func:`compiled_stamp`. When that
# extension is present and its stamp matches (same kernel sources, numba, numpy and Python), each kernel
# module's :func:`use_compiled` replaces its entries' module attributes by the extension's functions: nothing
# is compiled at run time (a fresh install's first shielded step loads a shared library instead of compiling
# for a minute). Otherwise (no extension, another environment, edited kernels, ``CONVEX_NAV_COMPILED=0``) the
# entries stay numba dispatchers, compiled on their first call for the arguments' types (or loaded from
# numba's cache) -- the JIT path, which is also what ``_build`` compiles from.
#
# The extension's functions do not check their arguments' types (numba's AOT wrappers unbox what they are
# given as the compiled types): every call site passes exactly those (float64 / int64 / bool, C-contiguous,
# writable; an entry with a declared signature, ``DECLARED``, is compiled with it as is: pair_distance's
# poses are any 1-D float64 arrays), which the test suite checks on the compiled path
# (``CONVEX_NAV_CHECK_COMPILED=1`` wraps every compiled function in a checker of its signature;
# tests/conftest.py sets it). Entry points that take user
# arrays convert or check them in Python first (``convex_nav.distance``, the closed-form dynamics' batches).

import json  # noqa: E402
import os  # noqa: E402
import sys  # noqa: E402
from typing import Any, Callable  # noqa: E402

ENTRIES: dict[tuple[str, str], Any] = {}  # (module, name) -> dispatcher
DECLARED: dict[tuple[str, str], Any] = {}  # (module, name) -> the signature an entry declares (compiled as is)
EXTENSION = "convex_nav._compiled"


def export_name(module: str, name: str) -> str:
    """The extension's name of the entry ``module.name``."""
    return module.replace(".", "_") + "__" + name


def entry(py_func: Any) -> Any:
    """Decorator of a kernel called from Python: a numba dispatcher (``cache=True``, compiled on its first call
    for the arguments' types, as usual) that :func:`use_compiled` may replace by the ahead-of-time compiled
    function. Its signature for the extension is the one its calls from Python compile
    (:func:`convex_nav._build.workload`): one per entry."""
    disp = njit(cache=True)(py_func)
    ENTRIES[(py_func.__module__, py_func.__name__)] = disp
    return disp


FASTPATH_SOURCE = ROOT / "convex_nav" / "_fastpath.c"


def compiled_stamp() -> str:
    """What the extension must have been built from: the kernel sources, the C fast path's
    (``convex_nav/_fastpath.c``, built with it), numba, numpy and Python."""
    import numba
    import numpy

    fast = hashlib.sha256(FASTPATH_SOURCE.read_bytes()).hexdigest()[:16] if FASTPATH_SOURCE.exists() else "none"
    return (f"{kernel_stamp()} fastpath={fast} numba={numba.__version__} numpy={numpy.__version__} "
            f"python={sys.version_info[:3]}")


def stamp_path() -> Path:
    """Where the extension's stamp (what it was built from, its symbols) is kept."""
    return ROOT / "convex_nav" / "_compiled.json"


_STATE: dict[str, Any] = {}


def compiled_module() -> Any:
    """The extension module when it is usable here, else None; the reason is :func:`kernel_backend`'s."""
    if "module" in _STATE:
        return _STATE["module"]
    mod, why, specs, cfuncs = None, "", {}, {}
    if os.environ.get("CONVEX_NAV_COMPILED", "1") == "0":
        why = "CONVEX_NAV_COMPILED=0"
    else:
        try:
            meta = json.loads(stamp_path().read_text())
        except (OSError, ValueError):
            why = "not built (python -m convex_nav._build)"
        else:
            if meta.get("stamp") != compiled_stamp():
                why = "built from other sources or versions (rebuild: python -m convex_nav._build)"
            else:
                import importlib

                try:
                    mod = importlib.import_module(EXTENSION)
                except ImportError as e:
                    why = f"cannot be loaded ({e})"
                specs = meta.get("entries", {})
                cfuncs = meta.get("cfuncs", {})
    _STATE["module"], _STATE["why"], _STATE["specs"], _STATE["cfuncs"] = mod, why, specs, cfuncs
    return mod


def cfunc_address(module: str, name: str) -> int | None:
    """The address of the C entry point numba generates beside the extension's Python wrapper of the entry
    ``module.name`` (``int64 f(...)``, each array argument as numba's array structure by value), when the
    build exported it (``cfuncs`` in the stamp file; only entries with a C caller are), else None. Used by
    ``convex_nav._fastpath`` (see its source's comment)."""
    mod = compiled_module()
    symbol = _STATE.get("cfuncs", {}).get(f"{module}.{name}")
    if mod is None or symbol is None:
        return None
    import ctypes

    try:
        return ctypes.cast(ctypes.CDLL(mod.__file__)[symbol], ctypes.c_void_p).value
    except (OSError, AttributeError):
        return None


def kernel_backend() -> str:
    """``'compiled'`` (the ahead-of-time extension) or ``'jit: <why>'`` (numba compiles on first calls)."""
    return "compiled" if compiled_module() is not None else f"jit: {_STATE['why']}"


def use_compiled(namespace: dict[str, Any]) -> None:
    """At the end of a kernel module: put the extension's function in place of each of its entries, when the
    extension is usable (see the module comment)."""
    module = namespace["__name__"]
    record = _STATE.get("record")  # the build's workload: note the types of every call from Python
    mod = None if record is not None else compiled_module()
    if record is None and mod is None:
        return
    check = os.environ.get("CONVEX_NAV_CHECK_COMPILED") == "1"
    for (m, name), disp in ENTRIES.items():
        if m != module:
            continue
        if record is not None:
            fn = _recorder(disp, record.setdefault((m, name), set()))
        else:
            key = export_name(m, name)
            fn = getattr(mod, key, None)
            if fn is None:  # built without it: stays a JIT entry
                continue
            if check:
                fn = _checked(fn, f"{m}.{name}", _STATE["specs"][key])
        c = Compiled(fn)
        c.dispatcher = disp
        namespace[name] = c


class Compiled(functools.partial):  # type: ignore[type-arg]
    """An entry's ahead-of-time compiled function, called from Python at C speed (a ``functools.partial`` of
    it); kernels that call the entry see its numba dispatcher (``.dispatcher``: numba types this object as
    the dispatcher), so a kernel compiled at run time still compiles and links the entry's own code."""

    dispatcher: Any


def _register_typeof() -> None:
    from numba.core import types
    from numba.core.typing.typeof import typeof_impl

    @typeof_impl.register(Compiled)
    def _typeof_compiled(val: Compiled, c: Any) -> Any:
        return types.Dispatcher(val.dispatcher)


_register_typeof()


def _recorder(disp: Any, seen: set[Any]) -> Any:
    from numba import typeof

    def call(*args: Any) -> Any:
        seen.add(tuple(typeof(a) for a in args))
        return disp(*args)

    return call


def recorded_calls() -> dict[tuple[str, str], set[Any]]:
    """With ``CONVEX_NAV_COMPILED=record`` (set by the build before anything of the package is imported):
    every entry's calls from Python so far, (module, name) -> set of argument type tuples."""
    if "record" not in _STATE:
        raise RuntimeError("recorded_calls: set CONVEX_NAV_COMPILED=record before importing convex_nav")
    return _STATE["record"]


if os.environ.get("CONVEX_NAV_COMPILED") == "record":
    _STATE.update(module=None, why="recording the build's workload", specs={}, record={})


def arg_spec(ty: Any, readonly_ok: bool = False) -> list[Any]:
    """A numba argument type as JSON for :func:`_checked` (arrays: dtype, ndim, layout, must be writable)."""
    from numba.core import types

    if isinstance(ty, types.Array):
        return ["array", str(ty.dtype), ty.ndim, ty.layout, bool(ty.mutable) and not readonly_ok]
    if isinstance(ty, types.Boolean):
        return ["bool"]
    if isinstance(ty, types.Integer):
        return ["int"]
    if isinstance(ty, types.Float):
        return ["float"]
    if isinstance(ty, types.BaseTuple):
        return ["tuple", [arg_spec(t) for t in ty.types]]
    raise TypeError(f"no compiled entry takes {ty}")


def _ok(spec: list[Any], a: Any) -> bool:
    import numpy as np

    kind = spec[0]
    if kind == "array":
        return (type(a) is np.ndarray and a.dtype == np.dtype(spec[1]) and a.ndim == spec[2]
                and (spec[3] != "C" or a.flags.c_contiguous) and (not spec[4] or a.flags.writeable))
    if kind == "bool":
        return isinstance(a, (bool, np.bool_))
    if kind == "int":
        return isinstance(a, (int, np.integer)) and not isinstance(a, (bool, np.bool_))
    if kind == "float":
        return isinstance(a, (float, int, np.floating, np.integer)) and not isinstance(a, (bool, np.bool_))
    return isinstance(a, tuple) and len(a) == len(spec[1]) and all(_ok(s, x) for s, x in zip(spec[1], a))


def _checked(fn: Any, name: str, specs: list[list[Any]]) -> Any:
    """``fn`` behind a check that its arguments are exactly of the compiled signature (TypeError naming the
    argument): the extension's functions do not check."""

    def call(*args: Any) -> Any:
        if len(args) != len(specs):
            raise TypeError(f"{name}: {len(args)} arguments, the compiled signature has {len(specs)}")
        for k, (spec, a) in enumerate(zip(specs, args)):
            if not _ok(spec, a):
                desc = f"{a.dtype}, ndim {a.ndim}, flags {a.flags}" if hasattr(a, "flags") else type(a).__name__
                raise TypeError(f"{name}: argument {k} ({desc}) is not the compiled signature's {spec}")
        return fn(*args)

    return call
