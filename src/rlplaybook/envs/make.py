"""Build single and vector envs from an id, with clear errors for unknown ids.

Vector envs run gymnasium's SAME_STEP autoreset, set explicitly: when an episode ends the
returned observation is already the reset one and the true final observation sits in
`info["final_obs"]`. The Trainer swaps it back in before the agent sees the transition, so
truncated episodes bootstrap from V(s_T). (gymnasium 1.0 changed the default to NEXT_STEP,
which silently broke bootstrapping in libraries that assumed the old behaviour.)

Backends (`vectorization`): `sync` (every sub-env in this process, one after another), `async`
(one subprocess each), `native` (gymnasium's own vectorised implementation: every env in one
set of numpy array operations; CartPole only, in gymnasium 1.x) and `auto`, the default:
`native` where the id has one, there are at least two envs and nothing needs a sub-env of its
own (wrappers, frame stacking, extensions), else `sync`. gymnasium's native CartPole
autoresets NEXT_STEP and draws every env's resets from one shared generator; `NativeCartPole`
adapts it to SAME_STEP with `final_obs` and one generator per env seeded `seed + i`, as the
sync backend seeds them, so both backends give the same episodes for the same seed and a
run's numbers do not depend on which one it got.
"""

from __future__ import annotations

import multiprocessing
import time
from collections.abc import Callable, Sequence
from typing import Any

import gymnasium as gym
import numpy as np
from gymnasium.envs.classic_control import utils as classic_control_utils
from gymnasium.envs.classic_control.cartpole import CartPoleVectorEnv
from gymnasium.utils import seeding
from gymnasium.vector import AutoresetMode
from gymnasium.vector.async_vector_env import AsyncState

from rlplaybook.core.errors import CheckpointError, ConfigError, EnvError, unknown
from rlplaybook.envs.sources import USER_NAMESPACE

OUR_ENVS = {
    "rlplaybook/GridWorld-v0": ("rlplaybook.envs.gridworld:GridWorldEnv", 200),
    "rlplaybook/Chain-v0": ("rlplaybook.envs.chain:ChainEnv", 200),
    "rlplaybook/BitFlip-v0": ("rlplaybook.envs.bitflip:BitFlipEnv", None),
    "rlplaybook/DeepSea-v0": ("rlplaybook.envs.deepsea:DeepSeaEnv", None),
    "rlplaybook/Hazard-v0": ("rlplaybook.envs.hazard:HazardEnv", 50),
    "rlplaybook/PointHazard-v0": ("rlplaybook.envs.hazard:PointHazardEnv", 50),
    "rlplaybook/PixelReach-v0": ("rlplaybook.envs.pixel_reach:PixelReachEnv", 50),
    "rlplaybook/PixelPendulum-v0": ("rlplaybook.envs.pixel_pendulum:PixelPendulumEnv", 200),
    "rlplaybook/CartPoleParam-v0": ("rlplaybook.envs.cartpole_param:CartPoleParamEnv", 500),
    "rlplaybook/PendulumParam-v0": ("rlplaybook.envs.pendulum_param:PendulumParamEnv", 200),
    "rlplaybook/FourRooms-v0": ("rlplaybook.envs.fourrooms:FourRoomsEnv", 1000),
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
    vectorization: str = "auto",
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
    """n_envs copies of env_id in one vector env with SAME_STEP autoreset: `vectorization`
    sync, async, native or auto (the module docstring). `training=False` (evaluation) leaves
    out the Atari stack's learning-only wrappers (life loss as episode end, reward clipping).

    `default_time_limit` truncates episodes of envs that register no limit of their own
    (CliffWalking has none, so a greedy policy that walks in circles would never end).
    `wrap(env, index)` wraps env number `index` (extensions: curricula, randomization).
    Every sub-env sits in an `EnvSlot` (errors name the env index and step; plain-data
    snapshots for exact resume; a native env has no sub-envs and does both itself); an async
    worker that dies or hangs past `step_timeout` seconds stops the run with an EnvError
    instead of a hang."""
    gym_id = check_env_id(env_id, env_imports)
    backend = vector_backend(gym_id, vectorization, n_envs, env_kwargs=env_kwargs,
                             frame_stack=frame_stack, env_wrappers=env_wrappers,
                             drop_obs_keys=drop_obs_keys, wrapped=wrap is not None)
    if backend == "native":
        return NativeCartPole(n_envs, gym_id, env_id, env_kwargs)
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
    if backend == "sync":
        return gym.vector.SyncVectorEnv(fns, autoreset_mode=AutoresetMode.SAME_STEP)
    return GuardedAsyncVectorEnv(fns, autoreset_mode=AutoresetMode.SAME_STEP, step_timeout=step_timeout)


VECTORIZATIONS = ("auto", "sync", "async", "native")
_CARTPOLE_VECTOR = "gymnasium.envs.classic_control.cartpole:CartPoleVectorEnv"


def native_ids() -> list[str]:
    """Registered ids whose gymnasium vector entry point `vectorization=native` adapts."""
    return sorted(k for k, spec in gym.registry.items() if spec.vector_entry_point == _CARTPOLE_VECTOR)


def native_refusal(gym_id: str, env_kwargs: dict[str, Any] | None = None, frame_stack: int = 1,
                   env_wrappers: Sequence[Any] = (), drop_obs_keys: Sequence[str] = (),
                   wrapped: bool = False) -> str | None:
    """Why `vectorization=native` cannot build `gym_id` with these options (None: it can)."""
    if gym.spec(gym_id).vector_entry_point != _CARTPOLE_VECTOR:
        return f"{gym_id!r} has no native vector env (ids with one: {', '.join(native_ids())})"
    extra = sorted(set(env_kwargs or {}) - NativeCartPole.accepted_kwargs)
    if extra:
        return f"env_kwargs {extra} are not arguments of the native {gym_id}"
    # the native env has no sub-envs to wrap: everything that wraps one needs sync or async
    for value, what in ((env_wrappers, "env_wrappers"), (drop_obs_keys, "drop_obs_keys"),
                        (frame_stack > 1, f"frame_stack={frame_stack}"),
                        (wrapped, "the enabled extensions' env wrappers")):
        if value:
            return f"{what} wrap each sub-env, which the native {gym_id} does not have"
    return None


# auto picks native from this many envs: one native step is ~45 numpy calls whatever the
# number of envs, which costs more than one plain CartPole step (docs/performance.md)
NATIVE_MIN_ENVS = 2


def vector_backend(gym_id: str, vectorization: str, n_envs: int | None = None, **options: Any) -> str:
    """The backend `vectorization` builds for `gym_id` (auto: native where `native_refusal`
    finds nothing and there are at least NATIVE_MIN_ENVS envs, else sync); ConfigError for an
    unknown name or a native env that cannot be built, each naming the value and what is
    allowed. The two give the same episodes, so auto decides speed only."""
    if vectorization not in VECTORIZATIONS:
        raise ConfigError(unknown("vectorization", vectorization, VECTORIZATIONS))
    if vectorization not in ("auto", "native"):
        return vectorization
    why = native_refusal(gym_id, **options)
    if vectorization == "native" and why is not None:
        raise ConfigError(f"vectorization=native: {why} (allowed here: auto, sync, async)")
    if vectorization == "auto" and (why is not None or (n_envs or 0) < NATIVE_MIN_ENVS):
        return "sync"
    return "native"


def check_vectorization(env_id: str, trainer: Any) -> str:
    """The backend a run's TrainerConfig builds (its extensions' wrappers aside, which
    `make_vec_env` checks); ConfigError as `vector_backend`'s, before anything is written."""
    return vector_backend(check_env_id(env_id, trainer.env_imports, trainer.env_python_only),
                          trainer.vectorization, trainer.n_envs, env_kwargs=trainer.env_kwargs,
                          frame_stack=trainer.frame_stack, env_wrappers=trainer.env_wrappers,
                          drop_obs_keys=trainer.drop_obs_keys)


class NativeCartPole(CartPoleVectorEnv):
    """gymnasium's vectorised CartPole (one numpy expression steps every env) with the sync
    backend's semantics: SAME_STEP autoreset with `info["final_obs"]`, one generator per env
    (`reset(seed=s)` seeds env i with s + i, and each autoreset draws from that env's own),
    float64 rewards, and per-env plain-data snapshots through `call("snapshot")`, so a
    checkpoint resumes exactly. Same seed, same episodes as `vectorization=sync`
    (tests/envs/test_native_vector.py)."""

    metadata = {**CartPoleVectorEnv.metadata, "autoreset_mode": AutoresetMode.SAME_STEP}
    accepted_kwargs = frozenset({"sutton_barto_reward"})

    def __init__(self, num_envs: int, gym_id: str, env_id: str,
                 env_kwargs: dict[str, Any] | None = None) -> None:
        spec = gym.spec(gym_id)
        super().__init__(num_envs=num_envs, max_episode_steps=spec.max_episode_steps,
                         **{**spec.kwargs, **(env_kwargs or {})})
        self.spec = spec
        self.env_id = env_id
        self.vector_steps = 0
        self.rngs = [seeding.np_random()[0] for _ in range(num_envs)]
        self._forces = np.array([-self.force_mag, self.force_mag])  # action 0 pushes left

    def reset(self, *, seed: int | Sequence[int | None] | None = None,
              options: dict[str, Any] | None = None):
        n = self.num_envs
        if seed is None or isinstance(seed, int):  # as SyncVectorEnv: env i gets seed + i
            seeds = [None if seed is None else seed + i for i in range(n)]
        else:
            seeds = list(seed)
        if len(seeds) != n:
            raise EnvError(f"vectorization=native {self.env_id}: {len(seeds)} seeds for {n} envs")
        for i, s in enumerate(seeds):
            if s is not None:  # as a sub-env's reset(seed=None): its generator goes on
                self.rngs[i] = seeding.np_random(s)[0]
        low, high = classic_control_utils.maybe_parse_reset_bounds(options, -0.05, 0.05)
        self.state = np.empty((4, n))
        for i, rng in enumerate(self.rngs):  # the draw CartPoleEnv.reset makes, env by env
            self.state[:, i] = rng.uniform(low=low, high=high, size=(4,))
        self.steps = np.zeros(n, dtype=np.int32)
        return np.array(self.state.T, dtype=np.float32, order="C"), {}

    def step(self, actions):
        # CartPoleVectorEnv.step's arithmetic, operation for operation (so every float is
        # CartPoleEnv's), without its NEXT_STEP reset bookkeeping and with fewer numpy calls:
        # at 8 envs each call's overhead, not the arithmetic, is the cost
        self.vector_steps += 1
        actions = np.asarray(actions)
        if (actions.shape != (self.num_envs,) or actions.dtype.kind not in "iu"
                or np.bitwise_and(actions, -2).any()):
            raise EnvError(f"vectorization=native {self.env_id} failed in vector step "
                           f"{self.vector_steps}: actions {actions!r} are not {self.num_envs} of 0 or 1")
        if self.state is None:
            raise EnvError(f"vectorization=native {self.env_id}: step before reset")
        x, x_dot, theta, theta_dot = self.state
        force = self._forces[actions]
        costheta = np.cos(theta)
        sintheta = np.sin(theta)
        temp = (force + self.polemass_length * np.square(theta_dot) * sintheta) / self.total_mass
        thetaacc = (self.gravity * sintheta - costheta * temp) / (
            self.length * (4.0 / 3.0 - self.masspole * np.square(costheta) / self.total_mass))
        xacc = temp - self.polemass_length * thetaacc * costheta / self.total_mass
        if self.kinematics_integrator == "euler":  # the four updates as one (same floats)
            self.state = self.state + self.tau * np.array((x_dot, xacc, theta_dot, thetaacc))
            x, theta = self.state[0], self.state[2]
        else:  # semi-implicit euler
            x_dot = x_dot + self.tau * xacc
            x = x + self.tau * x_dot
            theta_dot = theta_dot + self.tau * thetaacc
            theta = theta + self.tau * theta_dot
            self.state = np.array((x, x_dot, theta, theta_dot))
        # |v| > t is exactly v < -t or v > t
        terminated = (np.abs(x) > self.x_threshold) | (np.abs(theta) > self.theta_threshold_radians)
        self.steps += 1
        truncated = self.steps >= self.max_episode_steps
        if self._sutton_barto_reward:
            reward = -terminated.astype(np.float64)
        else:
            reward = np.ones(self.num_envs)
        obs = np.array(self.state.T, dtype=np.float32, order="C")
        done = terminated | truncated
        if not done.any():
            return obs, reward, terminated, truncated, {}
        final = np.full(self.num_envs, None, dtype=object)
        for i in np.flatnonzero(done):  # CartPoleEnv.reset's draw, from env i's own generator
            final[i] = obs[i].copy()
            self.state[:, i] = self.rngs[i].uniform(low=-0.05, high=0.05, size=(4,))
            self.steps[i] = 0
            obs[i] = self.state[:, i]
        info = {"final_obs": final, "_final_obs": done.copy(), "final_info": {},
                "_final_info": done.copy()}
        return obs, reward, terminated, truncated, info

    # ---- the sub-env interface the collector uses (snapshots for exact resume) -----------
    def call(self, name: str, *args: Any, **kwargs: Any) -> tuple:
        if name == "snapshot":
            return tuple({"state": self._snapshot(i)} for i in range(self.num_envs))
        if name == "restore_snapshot":
            self._restore(*args, **kwargs)
            return (None,) * self.num_envs
        raise EnvError(f"vectorization=native {self.env_id} has no sub-envs to call {name!r} on "
                       f"(use vectorization=sync)")

    def _snapshot(self, i: int) -> Any:
        from rlplaybook.envs.snapshot import encode

        return encode({"native": self.env_id, "state": self.state[:, i].copy(),
                       "steps": int(self.steps[i]), "rng": self.rngs[i]}, f"env {i}")

    def _restore(self, snapshots: Sequence[Any]) -> None:
        from rlplaybook.envs.snapshot import decode

        if len(snapshots) != self.num_envs:
            raise CheckpointError(f"{len(snapshots)} env snapshots for {self.num_envs} native envs")
        for i, snap in enumerate(snapshots):
            try:
                state = decode(snap)
            except CheckpointError:
                state = None
            if not isinstance(state, dict) or state.get("native") is None:
                raise CheckpointError(f"env {i}: the checkpoint's env snapshot is not of a native "
                                      f"vector env (it was taken with vectorization=sync or async)")
            self.state[:, i] = state["state"]
            self.steps[i] = state["steps"]
            self.rngs[i] = state["rng"]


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
