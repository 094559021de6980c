"""What the training and evaluation commands share: the environment spec, option parsing, versions.

:class:`EnvSpec` names a scenario, its options and a shield; :meth:`EnvSpec.make` builds the shielded
PettingZoo parallel env, :meth:`EnvSpec.make_vector` the batched worlds with the shield inside. Everything is validated when the spec is created (unknown scenario, shield or
option names raise ``ValueError`` listing the valid ones), so a command fails before any work starts.

Options on the command line are ``KEY=VALUE`` strings whose values are Python literals
(``n_agents=4 max_cycles=300 random_rotation=False``); see :func:`parse_options`.
"""

from __future__ import annotations

import ast
import dataclasses
import importlib.metadata
import json
import platform
import subprocess
import sys
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

__all__ = ["EnvSpec", "format_options", "parse_options", "versions", "write_json"]


def parse_options(items: Sequence[str] | Mapping[str, Any] | None) -> dict[str, Any]:
    """``["n_agents=4", "radius=9.0"]`` -> ``{"n_agents": 4, "radius": 9.0}`` (values are Python literals;
    a value that is not a literal stays a string). A mapping is returned as a plain dict."""
    if items is None:
        return {}
    if isinstance(items, Mapping):
        return dict(items)
    out: dict[str, Any] = {}
    for item in items:
        key, sep, raw = str(item).partition("=")
        key = key.strip()
        if not sep or not key.isidentifier():
            raise ValueError(f"option {item!r}: expected KEY=VALUE (e.g. n_agents=4)")
        try:
            out[key] = ast.literal_eval(raw.strip())
        except (ValueError, SyntaxError):
            out[key] = raw.strip()
    return out


def format_options(options: Mapping[str, Any]) -> tuple[str, ...]:
    """The inverse of :func:`parse_options`."""
    return tuple(f"{k}={v!r}" for k, v in options.items())


@dataclass(frozen=True)
class EnvSpec:
    """A scenario with its options and a shield: everything needed to rebuild the same environment."""

    scenario: str = "circle_swap"
    options: dict[str, Any] = field(default_factory=dict)
    shield: str = "ncbf"
    shield_options: dict[str, Any] = field(default_factory=dict)

    def __post_init__(self) -> None:
        from shields import SHIELDS

        if self.shield not in SHIELDS:
            raise ValueError(f"shield: unknown shield {self.shield!r}; valid: {', '.join(sorted(SHIELDS))}")
        object.__setattr__(self, "options", parse_options(self.options))
        object.__setattr__(self, "shield_options", parse_options(self.shield_options))
        if self.shield == "none" and self.shield_options:
            raise ValueError("shield_options: the 'none' shield takes no options")
        self.make()  # validates the scenario name and every option now (cheap: nothing is reset)

    def make(self, render_mode: str | None = None) -> Any:
        """A fresh (unreset) shielded parallel env."""
        import convex_nav
        from shields import make_shield

        return make_shield(convex_nav.parallel_env(self.scenario, render_mode=render_mode, **self.options),
                           self.shield, **self.shield_options)

    def make_vector(self, num_envs: int) -> Any:
        """``num_envs`` worlds of this spec stepped together, the shield inside (:func:`convex_nav.vector_env`)."""
        import convex_nav

        return convex_nav.vector_env(self.scenario, num_envs, shield=self.shield, shield_options=self.shield_options,
                                     **self.options)

    def with_shield(self, shield: str) -> EnvSpec:
        return dataclasses.replace(self, shield=shield, shield_options={} if shield == "none" else self.shield_options)

    def to_dict(self) -> dict[str, Any]:
        return {"scenario": self.scenario, "options": dict(self.options), "shield": self.shield,
                "shield_options": dict(self.shield_options)}

    @classmethod
    def from_dict(cls, d: Mapping[str, Any]) -> EnvSpec:
        return cls(d["scenario"], dict(d.get("options", {})), d.get("shield", "none"), dict(d.get("shield_options", {})))


def _version(dist: str) -> str | None:
    try:
        return importlib.metadata.version(dist)
    except importlib.metadata.PackageNotFoundError:
        return None


def versions() -> dict[str, Any]:
    """Python, platform, the key packages, the git commit and the files modified since (if a git
    checkout), for saving beside a model."""
    out: dict[str, Any] = {"python": sys.version.split()[0], "platform": platform.platform()}
    for dist in ("convex_nav", "numpy", "scipy", "numba", "gymnasium", "pettingzoo", "torch", "stable-baselines3",
                 "daqp", "osqp", "ray"):
        out[dist] = _version(dist)
    try:
        root = Path(__file__).resolve().parents[1]
        out["git_commit"] = subprocess.run(["git", "rev-parse", "HEAD"], cwd=root, capture_output=True, text=True,
                                           timeout=5, check=False).stdout.strip() or None
        status = subprocess.run(["git", "status", "--porcelain", "--untracked-files=no"], cwd=root,
                                capture_output=True, text=True, timeout=5, check=False).stdout
        out["git_dirty"] = sorted(line[3:] for line in status.splitlines()) if out["git_commit"] else None
    except (OSError, subprocess.SubprocessError):
        out["git_commit"] = out["git_dirty"] = None
    return out


def write_json(path: str | Path, obj: Any) -> Path:
    """Write ``obj`` as indented JSON atomically (a temporary file, then rename)."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(path.name + ".tmp")
    tmp.write_text(json.dumps(obj, indent=1, default=_jsonable) + "\n")
    tmp.replace(path)
    return path


def _jsonable(o: Any) -> Any:
    import numpy as np

    if isinstance(o, np.generic):
        return o.item()
    if isinstance(o, np.ndarray):
        return o.tolist()
    if isinstance(o, Path):
        return str(o)
    if dataclasses.is_dataclass(o) and not isinstance(o, type):
        return dataclasses.asdict(o)
    raise TypeError(f"not JSON serialisable: {type(o).__name__}")
