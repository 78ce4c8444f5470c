"""Build single and vector envs from an id, with clear errors for unknown ids.

Vector envs run gymnasium's SAME_STEP autoreset, set explicitly: when an episode ends the
returned observation is already the reset one and the true final observation sits in
`info["final_obs"]`. The Trainer swaps it back in before the agent sees the transition, so
truncated episodes bootstrap from V(s_T). (gymnasium 1.0 changed the default to NEXT_STEP,
which silently broke bootstrapping in libraries that assumed the old behaviour.)
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

import gymnasium as gym
from gymnasium.vector import AutoresetMode

from rlplaybook.core.errors import EnvError, unknown

OUR_ENVS = {
    "rlplaybook/GridWorld-v0": ("rlplaybook.envs.gridworld:GridWorldEnv", 200),
    "rlplaybook/Chain-v0": ("rlplaybook.envs.chain:ChainEnv", 200),
    "rlplaybook/BitFlip-v0": ("rlplaybook.envs.bitflip:BitFlipEnv", None),
}


def register_envs() -> None:
    """Register our own envs with gymnasium (idempotent)."""
    for env_id, (entry_point, max_steps) in OUR_ENVS.items():
        if env_id not in gym.registry:
            gym.register(id=env_id, entry_point=entry_point, max_episode_steps=max_steps)
    try:
        from rlplaybook.envs.probes import register_probes
    except ImportError:  # probes module not built yet
        return
    register_probes()


def check_env_id(env_id: str) -> None:
    register_envs()
    if env_id not in gym.registry:
        raise EnvError(unknown("env id", env_id, gym.registry.keys(), limit=12))


def make_env(
    env_id: str, env_kwargs: dict[str, Any] | None = None, frame_stack: int = 1, **make_kwargs
) -> gym.Env:
    check_env_id(env_id)
    try:
        env = gym.make(env_id, **(env_kwargs or {}), **make_kwargs)
    except TypeError as exc:  # a bad keyword reaches the env's __init__
        raise EnvError(f"env {env_id!r} rejected env_kwargs {env_kwargs!r}: {exc}") from None
    if frame_stack > 1:
        from rlplaybook.envs.wrappers import FrameStack

        try:
            env = FrameStack(env, frame_stack)
        except ValueError as exc:
            raise EnvError(f"frame_stack={frame_stack} on {env_id!r}: {exc}") from None
    return env


def make_vec_env(
    env_id: str,
    n_envs: int,
    env_kwargs: dict[str, Any] | None = None,
    vectorization: str = "sync",
    default_time_limit: int | None = None,
    frame_stack: int = 1,
    wrap: Callable[[gym.Env, int], gym.Env] | None = None,
) -> gym.vector.VectorEnv:
    """n_envs copies of env_id in one Sync- or AsyncVectorEnv with SAME_STEP autoreset.

    `default_time_limit` truncates episodes of envs that register no limit of their own
    (CliffWalking has none, so a greedy policy that walks in circles would never end).
    `wrap(env, index)` wraps env number `index` (extensions: curricula, randomization)."""
    check_env_id(env_id)
    if vectorization not in ("sync", "async"):
        raise EnvError(unknown("vectorization", vectorization, ["sync", "async"]))
    limit = {}
    if default_time_limit is not None and gym.spec(env_id).max_episode_steps is None:
        limit["max_episode_steps"] = default_time_limit
    def build(index: int) -> gym.Env:
        env = make_env(env_id, env_kwargs, frame_stack, **limit)
        return wrap(env, index) if wrap is not None else env

    build(0).close()  # fail here, not in a worker
    fns = [lambda i=i: build(i) for i in range(n_envs)]
    cls = gym.vector.SyncVectorEnv if vectorization == "sync" else gym.vector.AsyncVectorEnv
    return cls(fns, autoreset_mode=AutoresetMode.SAME_STEP)
