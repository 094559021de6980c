"""convex_nav: a PettingZoo environment of convex robots with exact minimum distances (see README)."""

from convex_nav.env import ConvexNavEnv, EnvConfig, World, parallel_env
from convex_nav.env_v0 import register_envs as _register_envs
from convex_nav.vector_env import ConvexNavVectorEnv, vector_env

_register_envs()  # pettingzoo.make("parallel", "convex_nav/paper_convex-v0")

__all__ = ["ConvexNavEnv", "ConvexNavVectorEnv", "EnvConfig", "World", "parallel_env", "vector_env"]
__version__ = "0.1.0"
