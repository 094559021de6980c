"""convex_nav: a PettingZoo environment of convex robots with exact minimum distances (see README)."""

from convex_nav.env import parallel_env

__all__ = ["parallel_env"]
__version__ = "0.1.0"
