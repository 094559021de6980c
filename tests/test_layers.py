"""The package's layers, checked: core <- scenarios <- env adapters <- shields <- agents <- train <- benchmarks.

Two checks. Statically (every ``import`` statement of every module, including those inside functions; those
under ``if TYPE_CHECKING:`` and ``if __name__ == "__main__":`` are not imports of the running package): no
module imports a module of a higher layer, and the import graph has no cycle. At run time: a fresh interpreter
that imports every module of the layers up to k, in order, has loaded no module of a higher layer.

The one exception is the build step, ``convex_nav._build``: it compiles the kernels of every layer ahead of
time (so it imports them), and nothing imports it.
"""

from __future__ import annotations

import ast
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
PACKAGES = ("convex_nav", "shields", "agents", "train", "benchmarks")
BUILD_TOOLS = {"convex_nav._build"}

# (layer name, module prefixes), lowest first; a module belongs to the first layer with a matching prefix
CORE = ("convex_nav._jit", "convex_nav._layout", "convex_nav._kernels", "convex_nav._compiled",
        "convex_nav._fastpath", "convex_nav.validation", "convex_nav.geometry", "convex_nav.distance",
        "convex_nav.broad_phase", "convex_nav.period", "convex_nav.dynamics", "convex_nav.kinds")
LAYERS: tuple[tuple[str, tuple[str, ...]], ...] = (
    ("core", CORE),
    ("scenarios", ("convex_nav.scenarios",)),
    # "=convex_nav": the package itself (exactly), the environment's facade (`import convex_nav` gives the envs)
    ("env", ("=convex_nav", "convex_nav.env", "convex_nav.env_v0", "convex_nav.vector_env", "convex_nav.render")),
    ("shields", ("shields",)),
    ("agents", ("agents",)),
    ("train", ("train",)),
    ("benchmarks", ("benchmarks",)),
)


def _modules() -> dict[str, Path]:
    out = {}
    for pkg in PACKAGES:
        for path in sorted((ROOT / pkg).rglob("*.py")):
            parts = path.relative_to(ROOT).with_suffix("").parts
            name = ".".join(parts[:-1] if parts[-1] == "__init__" else parts)
            out[name] = path
    return out


MODULES = _modules()
# compiled extension modules (convex_nav/_fastpath*.so, ...): leaves, they import nothing of the package
EXTENSIONS = {".".join(p.relative_to(ROOT).parts[:-1] + (p.name.split(".")[0],))
              for pkg in PACKAGES for p in (ROOT / pkg).rglob("*.so")}


def layer_of(module: str) -> int:
    best, depth = -1, -1
    for k, (_, prefixes) in enumerate(LAYERS):
        for p in prefixes:
            hit = module == p[1:] if p.startswith("=") else module == p or module.startswith(p + ".")
            if hit and len(p) > depth:
                best, depth = k, len(p)
    if best < 0:
        raise AssertionError(f"module {module} is in no layer: add it to LAYERS")
    return best


def _skipped(node: ast.If) -> bool:
    """``if TYPE_CHECKING:`` and ``if __name__ == "__main__":`` blocks."""
    t = node.test
    if isinstance(t, ast.Name) and t.id == "TYPE_CHECKING":
        return True
    if isinstance(t, ast.Attribute) and t.attr == "TYPE_CHECKING":
        return True
    return (isinstance(t, ast.Compare) and isinstance(t.left, ast.Name) and t.left.id == "__name__"
            and any(isinstance(c, ast.Constant) and c.value == "__main__" for c in t.comparators))


def _imports(module: str, path: Path) -> set[str]:
    """The package modules ``module`` imports (a ``from P import x`` names P.x when that is a module, else P)."""
    tree = ast.parse(path.read_text())
    is_pkg = path.name == "__init__.py"
    base_pkg = module if is_pkg else module.rpartition(".")[0]
    found: set[str] = set()

    def visit(node: ast.AST) -> None:
        if isinstance(node, ast.If) and _skipped(node):
            for child in node.orelse:
                visit(child)
            return
        if isinstance(node, ast.Import):
            for a in node.names:
                name = a.name
                while name and name not in MODULES:
                    name = name.rpartition(".")[0]
                if name:
                    found.add(name)
        elif isinstance(node, ast.ImportFrom):
            src = node.module or ""
            if node.level:
                parts = base_pkg.split(".")
                parts = parts[: len(parts) - node.level + 1]
                src = ".".join(parts + ([src] if src else []))
            for a in node.names:
                sub = f"{src}.{a.name}"
                if sub in EXTENSIONS:
                    continue
                if sub in MODULES:
                    found.add(sub)
                elif src in MODULES:
                    found.add(src)
        for child in ast.iter_child_nodes(node):
            visit(child)

    visit(tree)
    found.discard(module)
    return found


GRAPH = {m: _imports(m, p) for m, p in MODULES.items()}


def test_every_module_is_in_a_layer() -> None:
    for m in MODULES:
        if m not in BUILD_TOOLS:
            layer_of(m)


def test_no_module_imports_a_higher_layer() -> None:
    bad = [f"{m} ({LAYERS[layer_of(m)][0]}) imports {d} ({LAYERS[layer_of(d)][0]})"
           for m, deps in sorted(GRAPH.items()) if m not in BUILD_TOOLS
           for d in sorted(deps) if layer_of(d) > layer_of(m)]
    assert not bad, "\n".join(bad)


def _cycles(graph: dict[str, set[str]]) -> list[list[str]]:
    """Strongly connected components with more than one module (Tarjan)."""
    index: dict[str, int] = {}
    low: dict[str, int] = {}
    stack: list[str] = []
    on: set[str] = set()
    out: list[list[str]] = []
    counter = [0]

    def strong(v: str) -> None:
        index[v] = low[v] = counter[0]
        counter[0] += 1
        stack.append(v)
        on.add(v)
        for w in sorted(graph[v]):
            if w not in index:
                strong(w)
                low[v] = min(low[v], low[w])
            elif w in on:
                low[v] = min(low[v], index[w])
        if low[v] == index[v]:
            comp = []
            while True:
                w = stack.pop()
                on.discard(w)
                comp.append(w)
                if w == v:
                    break
            if len(comp) > 1:
                out.append(sorted(comp))

    for v in sorted(graph):
        if v not in index:
            strong(v)
    return out


def test_the_import_graph_has_no_cycle() -> None:
    graph = {m: {d for d in deps if d not in BUILD_TOOLS} for m, deps in GRAPH.items() if m not in BUILD_TOOLS}
    assert _cycles(graph) == []


def test_the_cycle_finder_finds_a_cycle() -> None:
    """The check above can fail: a planted cycle is found, an acyclic graph passes."""
    assert _cycles({"a": {"b"}, "b": {"c"}, "c": {"a"}, "d": {"a"}}) == [["a", "b", "c"]]
    assert _cycles({"a": {"b"}, "b": set(), "c": {"a", "b"}}) == []


@pytest.mark.parametrize("k", range(len(LAYERS) - 1))
def test_each_layer_imports_alone(k: int) -> None:
    """A fresh interpreter importing layers 0..k (in order) has loaded no module of a higher layer. Below the
    env layer the package's ``__init__`` (the facade that imports the envs, as Python runs it before any
    submodule) is replaced by a bare package object, so what is checked is what the modules import."""
    mods = [m for m in MODULES if m not in BUILD_TOOLS and layer_of(m) <= k]
    mods.sort(key=lambda m: (layer_of(m), m))
    below_env = k < [name for name, _ in LAYERS].index("env")
    code = (
        "import importlib, sys, types\n"
        f"if {below_env!r}:\n"
        "    pkg = types.ModuleType('convex_nav')\n"
        f"    pkg.__path__ = [{str(ROOT / 'convex_nav')!r}]\n"
        "    sys.modules['convex_nav'] = pkg\n"
        f"for m in {mods!r}:\n"
        "    importlib.import_module(m)\n"
        "print('\\n'.join(sorted(sys.modules)))\n"
    )
    out = subprocess.run([sys.executable, "-c", code], cwd=ROOT, capture_output=True, text=True, timeout=300)
    assert out.returncode == 0, out.stderr
    loaded = [m for m in out.stdout.split() if m in MODULES and m not in BUILD_TOOLS and layer_of(m) > k]
    if below_env:
        loaded = [m for m in loaded if m != "convex_nav"]  # the bare stand-in
    assert loaded == [], f"importing the layers up to {LAYERS[k][0]} loaded {loaded}"
