"""Environment construction (ids validated, vector envs with explicit autoreset) and our envs."""

from rlplaybook.envs.make import make_env, make_vec_env, register_envs

__all__ = ["make_env", "make_vec_env", "register_envs"]
