"""Scenario registry: every scenario spec file of this package is registered here, and only here.

``SCENARIOS`` maps a name to its spec class (imported on first access, so that
``python -m convex_nav.scenarios.<name>`` runs its module cleanly). :func:`make_scenario` builds one
with options; unknown names or options raise ``ValueError`` listing the valid ones.
"""

from __future__ import annotations

import dataclasses
import importlib
from collections.abc import Iterator, Mapping
from typing import Any

from convex_nav.scenarios._base import AgentSpec, Layout, Scenario, check_layout

__all__ = ["SCENARIOS", "AgentSpec", "Layout", "Scenario", "check_layout", "make_scenario", "scenario_options"]

# name (= module file in this package) -> class name
_REGISTRY: dict[str, str] = {
    "paper_convex": "PaperConvex",
    "paper_polytope": "PaperPolytope",
    "circle_swap": "CircleSwap",
    "narrow_gap": "NarrowGap",
    "random": "RandomScenario",
}


class _Registry(Mapping[str, type[Scenario]]):
    """Read-only name -> spec class mapping that imports a spec module on first access."""

    def __init__(self, entries: dict[str, str]) -> None:
        self._entries = entries
        self._loaded: dict[str, type[Scenario]] = {}

    def __getitem__(self, name: str) -> type[Scenario]:
        if name not in self._entries:
            raise KeyError(name)
        if name not in self._loaded:
            module = importlib.import_module(f"{__name__}.{name}")
            self._loaded[name] = getattr(module, self._entries[name])
        return self._loaded[name]

    def __iter__(self) -> Iterator[str]:
        return iter(self._entries)

    def __len__(self) -> int:
        return len(self._entries)

    def __repr__(self) -> str:
        return f"SCENARIOS({', '.join(self._entries)})"


SCENARIOS: Mapping[str, type[Scenario]] = _Registry(_REGISTRY)


def scenario_options(name: str) -> tuple[str, ...]:
    """The option names scenario ``name`` accepts."""
    return tuple(f.name for f in dataclasses.fields(_lookup(name)) if f.init)


def _lookup(name: str) -> type[Scenario]:
    if not isinstance(name, str) or name not in SCENARIOS:
        raise ValueError(f"scenario: unknown scenario {name!r}; registered scenarios: {', '.join(SCENARIOS)}")
    return SCENARIOS[name]


def make_scenario(name: str, **options: Any) -> Scenario:
    """Build scenario ``name`` with ``options`` (its dataclass fields)."""
    cls = _lookup(name)
    valid = scenario_options(name)
    unknown = sorted(set(options) - set(valid))
    if unknown:
        raise ValueError(
            f"scenario {name!r}: unknown option(s) {', '.join(unknown)}; "
            f"valid options: {', '.join(valid) if valid else '(none)'}"
        )
    return cls(**options)
