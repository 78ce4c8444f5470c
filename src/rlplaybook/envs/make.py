"""Build single and vector envs from an id, with clear errors for unknown ids.

Vector envs run gymnasium's SAME_STEP autoreset, set explicitly: when an episode ends the
returned observation is already the reset one and the true final observation sits in
`info["final_obs"]`. The Trainer swaps it back in before the agent sees the transition, so
truncated episodes bootstrap from V(s_T). (gymnasium 1.0 changed the default to NEXT_STEP,
which silently broke bootstrapping in libraries that assumed the old behaviour.)
"""

from __future__ import annotations

import multiprocessing
import time
from collections.abc import Callable, Sequence
from typing import Any

import gymnasium as gym
from gymnasium.vector import AutoresetMode
from gymnasium.vector.async_vector_env import AsyncState

from rlplaybook.core.errors import EnvError, unknown
from rlplaybook.envs.sources import USER_NAMESPACE

OUR_ENVS = {
    "rlplaybook/GridWorld-v0": ("rlplaybook.envs.gridworld:GridWorldEnv", 200),
    "rlplaybook/Chain-v0": ("rlplaybook.envs.chain:ChainEnv", 200),
    "rlplaybook/BitFlip-v0": ("rlplaybook.envs.bitflip:BitFlipEnv", None),
    "rlplaybook/DeepSea-v0": ("rlplaybook.envs.deepsea:DeepSeaEnv", None),
    "rlplaybook/Hazard-v0": ("rlplaybook.envs.hazard:HazardEnv", 50),
    "rlplaybook/PointHazard-v0": ("rlplaybook.envs.hazard:PointHazardEnv", 50),
    "rlplaybook/PixelReach-v0": ("rlplaybook.envs.pixel_reach:PixelReachEnv", 50),
    "rlplaybook/CartPoleParam-v0": ("rlplaybook.envs.cartpole_param:CartPoleParamEnv", 500),
    "rlplaybook/PendulumParam-v0": ("rlplaybook.envs.pendulum_param:PendulumParamEnv", 200),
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


def check_env_id(env_id: str, env_imports: Sequence[str] = (), python_only: str = "") -> str:
    """The registry id `env_id` names (a registered id, `module:EnvId`, `module:Class`, a
    Python object's generated id), after importing `env_imports`; EnvError if none
    (envs/sources.py)."""
    from rlplaybook.envs.sources import resolve_env_id

    register_envs()
    return resolve_env_id(env_id, env_imports, python_only)


def make_env(
    env_id: str,
    env_kwargs: dict[str, Any] | None = None,
    frame_stack: int = 1,
    *,
    env_imports: Sequence[str] = (),
    env_wrappers: Sequence[Any] = (),
    drop_obs_keys: Sequence[str] = (),
    atari_wrappers: str = "auto",
    training: bool = False,
    **make_kwargs,
) -> gym.Env:
    """gym.make, then (ALE ids, `atari_wrappers=auto`) the Atari stack of `envs/atari.py`
    with its learning-only parts when `training`, then `drop_obs_keys`, then `env_wrappers`
    in order, then a Tuple observation as a Dict (`sources.TupleAsDict`), then `frame_stack`."""
    from rlplaybook.envs import atari, sources

    gym_id = check_env_id(env_id, env_imports)
    atari_stack = atari.wants_stack(gym_id, atari_wrappers)
    if atari_stack:  # the stack skips frames itself and caps episodes in agent steps
        env_kwargs = atari.make_kwargs(env_id, env_kwargs, frame_stack)
        make_kwargs.pop("max_episode_steps", None)
    try:
        env = gym.make(gym_id, **(env_kwargs or {}), **make_kwargs)
    except (TypeError, ValueError) as exc:  # a bad keyword or value reaches the env's __init__
        raise EnvError(f"env {env_id!r} rejected env_kwargs {env_kwargs!r}: {exc}") from None
    except (gym.error.DependencyNotInstalled, ImportError) as exc:
        first = str(exc).splitlines()[0] if str(exc) else type(exc).__name__
        raise EnvError(f"env {env_id!r} cannot be made here: {first}") from None
    if atari_stack:
        env = atari.wrap(env, training)
    if drop_obs_keys:
        env = sources.drop_obs_keys(env, drop_obs_keys, env_id)
    if env_wrappers:
        env = sources.apply_wrappers(env, env_wrappers, env_id)
    if isinstance(env.observation_space, gym.spaces.Tuple):  # through the Dict encoders
        env = sources.TupleAsDict(env)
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
    step_timeout: float | None = None,
    env_imports: Sequence[str] = (),
    env_wrappers: Sequence[Any] = (),
    drop_obs_keys: Sequence[str] = (),
    atari_wrappers: str = "auto",
    training: bool = True,
) -> gym.vector.VectorEnv:
    """n_envs copies of env_id in one Sync- or AsyncVectorEnv with SAME_STEP autoreset.
    `training=False` (evaluation) leaves out the Atari stack's learning-only wrappers
    (life loss as episode end, reward clipping).

    `default_time_limit` truncates episodes of envs that register no limit of their own
    (CliffWalking has none, so a greedy policy that walks in circles would never end).
    `wrap(env, index)` wraps env number `index` (extensions: curricula, randomization).
    Every sub-env sits in an `EnvSlot` (errors name the env index and step; plain-data
    snapshots for exact resume); an async worker that dies or hangs past `step_timeout`
    seconds stops the run with an EnvError instead of a hang."""
    gym_id = check_env_id(env_id, env_imports)
    if vectorization not in ("sync", "async"):
        raise EnvError(unknown("vectorization", vectorization, ["sync", "async"]))
    limit = {}
    if default_time_limit is not None and gym.spec(gym_id).max_episode_steps is None:
        limit["max_episode_steps"] = default_time_limit
    options = {"env_imports": tuple(env_imports), "env_wrappers": tuple(env_wrappers),
               "drop_obs_keys": tuple(drop_obs_keys), "atari_wrappers": atari_wrappers,
               "training": training}
    # a Python object's registration travels with the env factories, so a spawned async
    # worker (a fresh interpreter) can build it too; everything else it re-imports by name
    carried = gym.spec(gym_id) if gym_id.startswith(USER_NAMESPACE + "/") else None

    def build(index: int) -> gym.Env:
        if carried is not None and carried.id not in gym.registry:
            gym.registry[carried.id] = carried
        env = make_env(env_id, env_kwargs, frame_stack, **options, **limit)
        return EnvSlot(wrap(env, index) if wrap is not None else env, index, env_id)

    build(0).close()  # fail here, not in a worker
    fns = [lambda i=i: build(i) for i in range(n_envs)]
    if vectorization == "sync":
        return gym.vector.SyncVectorEnv(fns, autoreset_mode=AutoresetMode.SAME_STEP)
    return GuardedAsyncVectorEnv(fns, autoreset_mode=AutoresetMode.SAME_STEP, step_timeout=step_timeout)


class EnvStepHung(EnvError):
    """An env step abandoned because it did not return in time after a stop signal (raised out
    of the step by `experiment.guards.StopSignals`' alarm)."""


class EnvSlot(gym.Wrapper):
    """The outermost wrapper of sub-env `index`: an exception inside the env comes out as an
    EnvError naming the env, its index, its step count and the original error (in an async
    worker too, since the worker re-raises it in the main process), and the env's state can
    be captured and restored as plain data (`envs.call("snapshot")`)."""

    def __init__(self, env: gym.Env, index: int, env_id: str) -> None:
        super().__init__(env)
        self.index, self.env_id = index, env_id
        self.env_steps = 0  # steps of this env since it was built

    def step(self, action):
        self.env_steps += 1
        try:
            return self.env.step(action)
        except EnvError:
            raise
        except Exception as exc:
            raise EnvError(f"env {self.index} ({self.env_id}) failed in step {self.env_steps}: "
                           f"{type(exc).__name__}: {exc}") from exc

    def reset(self, **kwargs):
        try:
            return self.env.reset(**kwargs)
        except EnvError:
            raise
        except Exception as exc:
            raise EnvError(f"env {self.index} ({self.env_id}) failed in reset after step "
                           f"{self.env_steps}: {type(exc).__name__}: {exc}") from exc

    def snapshot(self) -> dict[str, Any]:
        """{"state": plain-data snapshot} or {"refused": why it cannot be captured}."""
        from rlplaybook.envs.snapshot import Uncapturable, capture_env

        try:
            return {"state": capture_env(self)}
        except Uncapturable as exc:
            return {"refused": f"env {self.index} ({self.env_id}): {exc}"}

    def restore_snapshot(self, snapshots: list[dict[str, Any]]) -> None:
        from rlplaybook.envs.snapshot import restore_env

        restore_env(self, snapshots[self.index])


class GuardedAsyncVectorEnv(gym.vector.AsyncVectorEnv):
    """AsyncVectorEnv whose `step` waits at most `step_timeout` seconds and turns a dead or
    hung worker into an EnvError naming it (gymnasium would block forever on a hung one and
    raise a bare EOFError on a dead one)."""

    def __init__(self, *args, step_timeout: float | None = None, **kwargs) -> None:
        super().__init__(*args, **kwargs)
        self.step_timeout = step_timeout
        self.vector_steps = 0

    def step(self, actions):
        self.vector_steps += 1
        try:
            self.step_async(actions)
            return self.step_wait(timeout=self.step_timeout)
        except EnvStepHung:  # a stop signal's timer fired mid-wait: the pipes are out of step
            self._state = AsyncState.DEFAULT
            self.close(terminate=True)
            raise
        except (EOFError, ConnectionError, multiprocessing.TimeoutError) as exc:
            deadline = time.monotonic() + 2.0  # a closed pipe can be seen before the exit is
            while not isinstance(exc, multiprocessing.TimeoutError) and time.monotonic() < deadline:
                if any(not p.is_alive() for p in self.processes):
                    break
                time.sleep(0.01)
            dead = [f"env {i} (exit code {p.exitcode})" for i, p in enumerate(self.processes)
                    if not p.is_alive()]
            self._state = AsyncState.DEFAULT  # nothing left to wait for: close terminates
            self.close(terminate=True)
            what = (f"worker process died: {', '.join(dead)}" if dead else
                    f"no answer within step_timeout={self.step_timeout}s ({type(exc).__name__})")
            raise EnvError(f"async vector env step {self.vector_steps}: {what}; the run stops "
                           f"(resume it from its last checkpoint)") from None
