"""numba's on-disk cache is stamped by every kernel module (convex_nav._jit): a kernel compiled into another
module's kernel must not survive an edit of the module it came from (a stale entry read old output columns
and crashed the process)."""

from __future__ import annotations

from pathlib import Path

import numba.core.caching as caching

from convex_nav import _jit


def _stamp(root: Path) -> str:
    old = _jit.ROOT
    try:
        _jit.ROOT = root
        return _jit.kernel_stamp.__wrapped__()
    finally:
        _jit.ROOT = old


def test_the_stamp_changes_with_any_kernel_module(tmp_path):
    for pkg, name in (("convex_nav", "_kernels.py"), ("shields", "_sampled.py"), ("convex_nav", "plain.py")):
        (tmp_path / pkg).mkdir(exist_ok=True)
        body = "from convex_nav._jit import njit\n" if name != "plain.py" else "x = 1\n"
        (tmp_path / pkg / name).write_text(body)
    base = _stamp(tmp_path)
    (tmp_path / "shields" / "_sampled.py").write_text("from convex_nav._jit import njit\n# edited\n")
    assert _stamp(tmp_path) != base  # an edit of a kernel module restamps every kernel
    (tmp_path / "shields" / "_sampled.py").write_text("from convex_nav._jit import njit\n")
    assert _stamp(tmp_path) == base
    (tmp_path / "convex_nav" / "plain.py").write_text("x = 2\n")
    assert _stamp(tmp_path) == base  # modules without kernels do not count


def test_project_kernels_use_the_stamped_locators():
    locators = getattr(caching, "CacheImpl", None) or caching._CacheImpl
    assert locators._locator_classes[0] is _jit._ProjectUserLocator
    assert locators._locator_classes[1] is _jit._ProjectLocator
    from convex_nav import _kernels
    from shields import _sampled

    for kernel in (_kernels.batch_distance, _sampled.sampled_step):
        impl = getattr(kernel, "dispatcher", kernel)._cache._impl  # the JIT entry behind a compiled one
        assert isinstance(impl.locator, (_jit._ProjectLocator, _jit._ProjectUserLocator))
        assert impl.locator.get_source_stamp()[1] == _jit.kernel_stamp()
    assert not _jit._ours(caching.__file__)  # other packages keep numba's own locators
