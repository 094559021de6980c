"""PettingZoo-style module for the environment (as ``pettingzoo.mpe.simple_spread_v3`` is).

* :func:`parallel_env` -- the native ``ParallelEnv`` (:class:`convex_nav.env.ConvexNavEnv`);
* :func:`raw_env` -- the AEC form, ``parallel_to_aec(parallel_env(...))``;
* :func:`env` -- the AEC form as PettingZoo hands it out (``parallel_to_aec`` already enforces the
  call order; actions are clipped by the environment itself, so no out-of-bounds wrapper).

:func:`register_envs` registers ``convex_nav/ConvexNav-v0`` (any scenario, chosen with
``scenario=...``) and one id per registered scenario, e.g. ``convex_nav/paper_convex-v0``, in
PettingZoo's parallel and AEC registries: ``pettingzoo.make("parallel", "convex_nav/paper_convex-v0")``.
"""

from __future__ import annotations

import warnings
from typing import Any

from pettingzoo import AECEnv
from pettingzoo.utils.conversions import parallel_to_aec

from convex_nav.env import ConvexNavEnv
from convex_nav.scenarios import SCENARIOS

__all__ = ["ENV_IDS", "env", "parallel_env", "preview_main", "raw_env", "register_envs"]

NAMESPACE = "convex_nav"
ENV_IDS: tuple[str, ...] = (f"{NAMESPACE}/ConvexNav-v0",) + tuple(f"{NAMESPACE}/{name}-v0" for name in SCENARIOS)
"""Ids :func:`register_envs` registers (parallel and AEC)."""


def parallel_env(scenario: Any = "paper_convex", render_mode: str | None = None, **options: Any) -> ConvexNavEnv:
    """The ``ParallelEnv`` (see :class:`convex_nav.env.ConvexNavEnv` for ``options``)."""
    return ConvexNavEnv(scenario, render_mode=render_mode, **options)


def raw_env(scenario: Any = "paper_convex", render_mode: str | None = None, **options: Any) -> AECEnv:
    """The AEC form of :func:`parallel_env`."""
    return parallel_to_aec(parallel_env(scenario, render_mode=render_mode, **options))


def env(scenario: Any = "paper_convex", render_mode: str | None = None, **options: Any) -> AECEnv:
    """The AEC environment (order-enforcing, as ``parallel_to_aec`` returns it)."""
    return raw_env(scenario, render_mode=render_mode, **options)


def register_envs() -> bool:
    """Register :data:`ENV_IDS` in PettingZoo's registries (idempotent).

    PettingZoo's registry (``pettingzoo.register``, ``parallel_registry``, ``aec_registry``) appeared in
    1.27; with an older PettingZoo, or a registry whose API changed, nothing is registered, a
    ``RuntimeWarning`` says why, and ``False`` is returned: ``import convex_nav`` never fails over it
    (``convex_nav.parallel_env`` works either way).
    """
    try:
        from pettingzoo import aec_registry, parallel_registry, register
    except ImportError as exc:
        warnings.warn(f"convex_nav: PettingZoo's environment registry is not available ({exc}); "
                      "the convex_nav/... ids are not registered (use convex_nav.parallel_env)",
                      RuntimeWarning, stacklevel=2)
        return False
    try:
        for env_id in ENV_IDS:
            name = env_id.split("/", 1)[1].rsplit("-v", 1)[0]
            kwargs = {} if name == "ConvexNav" else {"scenario": name}
            if env_id not in parallel_registry:
                register("parallel", env_id, entry_point=f"{__name__}:parallel_env", kwargs=kwargs)
            if env_id not in aec_registry:
                register("aec", env_id, entry_point=f"{__name__}:env", kwargs=kwargs)
    except Exception as exc:  # an incompatible registry must not break the import
        warnings.warn(f"convex_nav: registering the convex_nav/... ids with PettingZoo failed "
                      f"({type(exc).__name__}: {exc}); use convex_nav.parallel_env", RuntimeWarning, stacklevel=2)
        return False
    return True


def preview_main(name: str, argv: list[str] | None = None) -> None:
    """``python -m convex_nav.scenarios.<name> [--out PNG] [--seed S]``: render the scenario's first frame
    (each scenario module's ``__main__`` calls this, so the scenarios never import the environment)."""
    import argparse

    from convex_nav.render import save_png

    parser = argparse.ArgumentParser(prog=f"python -m convex_nav.scenarios.{name}",
                                     description=f"Render scenario {name!r} to a PNG.")
    parser.add_argument("--out", default=f"{name}.png", help="output PNG path")
    parser.add_argument("--seed", type=int, default=0, help="reset seed")
    args = parser.parse_args(argv)
    env = ConvexNavEnv(name, render_mode="rgb_array")
    env.reset(seed=args.seed)
    frame = env.render()
    assert frame is not None
    save_png(frame, args.out)
    env.close()
    print(args.out)
