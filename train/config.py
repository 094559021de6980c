"""What the training and evaluation commands share: the environment spec, option parsing, versions.

:class:`EnvSpec` names a scenario, its options and a shield; :meth:`EnvSpec.make` builds the shielded
PettingZoo parallel env, :meth:`EnvSpec.make_vector` the batched worlds with the shield inside. Everything is validated when the spec is created (unknown scenario, shield or
option names raise ``ValueError`` listing the valid ones), so a command fails before any work starts.

Options on the command line are ``KEY=VALUE`` strings whose values are Python literals
(``n_agents=4 max_cycles=300 random_rotation=False``); see :func:`parse_options`.

Outputs: :func:`check_output`, :func:`write_bytes`, :func:`write_json` and :func:`read_json` are
:mod:`agents.files`'s (re-exported here: the policy files of :mod:`agents.policy` use them too).

:func:`cli` parses a config dataclass with tyro and runs the dataclass's own checks after parsing, so
that a bad value reaches the command's ``error:`` line instead of tyro's error box.
"""

from __future__ import annotations

import ast
import contextvars
import dataclasses
import importlib.metadata
import platform
import subprocess
import sys
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, TypeVar

from agents.files import check_output, read_json, write_bytes, write_json

__all__ = ["EnvSpec", "check_output", "checks_deferred", "cli", "format_options", "parse_options", "read_json",
           "shield_info", "versions", "write_bytes", "write_json"]

T = TypeVar("T")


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


def shield_info(info: Mapping[str, Any], key: str, default: Any = None) -> Any:
    """The shield's ``key`` (``correction``, ``intervened``, ``h_min``, ``fallback``) in an agent's
    info: the flat ``shield_<key>`` entry, else ``info["shield"][key]``, else ``default`` (no shield)."""
    flat = info.get(f"shield_{key}")
    if flat is not None:
        return flat
    nested = info.get("shield")
    return nested.get(key, default) if isinstance(nested, Mapping) else default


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


_DEFER_CHECKS: contextvars.ContextVar[bool] = contextvars.ContextVar("convex_nav_defer_checks", default=False)


def checks_deferred() -> bool:
    """True while :func:`cli` parses: a config's ``__post_init__`` returns early then (cli runs it after)."""
    return _DEFER_CHECKS.get()


def cli(cls: type[T], argv: Sequence[str] | None, description: str | None, default: T | None = None) -> T:
    """``tyro.cli(cls)`` (field docstrings are the help), then the config's own checks: their
    ``ValueError`` propagates to the caller (one ``error:`` line) instead of tyro's error box."""
    import tyro

    token = _DEFER_CHECKS.set(True)
    try:
        cfg = tyro.cli(cls, args=argv, default=default, description=description)
    finally:
        _DEFER_CHECKS.reset(token)
    post = getattr(cfg, "__post_init__", None)
    if post is not None:
        post()
    return cfg
