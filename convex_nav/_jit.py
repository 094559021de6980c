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

_ROOT = Path(__file__).resolve().parent.parent
_PACKAGES = ("convex_nav", "shields")
_MARK = "from convex_nav._jit import"


@functools.lru_cache(maxsize=1)
def kernel_stamp() -> str:
    """SHA-256 over the sources of the project's kernel modules (sorted by path)."""
    h = hashlib.sha256()
    for pkg in _PACKAGES:
        for path in sorted((_ROOT / pkg).rglob("*.py")):
            text = path.read_bytes()
            if _MARK.encode() in text or path.name == "_jit.py":
                h.update(str(path.relative_to(_ROOT)).encode())
                h.update(text)
    return h.hexdigest()


def _ours(py_file: str) -> bool:
    try:
        rel = Path(py_file).resolve().relative_to(_ROOT)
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
