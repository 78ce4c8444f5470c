"""What DQN, SAC and TD3 share: replay (uniform, prioritized, n-step, hindsight), random
actions before `learning_starts`, the train_freq / gradient_steps rhythm, target-network
updates, throttled metrics, the Q-vs-return diagnostic and checkpoint state.

Each algorithm file adds its networks, `policy` (acting) and `learn` (one gradient step on
one replay batch). The loop itself is the Trainer's.
"""

from __future__ import annotations

from collections import deque
from collections.abc import Mapping
from dataclasses import dataclass
from typing import Any, Literal

import numpy as np
import torch
from gymnasium import spaces

from rlplaybook.buffers.her import HerReplayBuffer, check_goal_space, sparse_goal_reward
from rlplaybook.buffers.prioritized import PrioritizedReplayBuffer
from rlplaybook.buffers.replay import ReplayBatch, ReplayBuffer
from rlplaybook.core.agent import AgentBase, Transition
from rlplaybook.core.config import param
from rlplaybook.core.errors import ConfigError, EnvError
from rlplaybook.core.schedules import anneal
from rlplaybook.envs.wrappers import is_image_space
from rlplaybook.nets.augment import random_shift
from rlplaybook.nets.flat import FlatAdam, FlatParameters, make_adam, polyak_update  # noqa: F401
from rlplaybook.nets.policy import ObsConverter
from rlplaybook.nets.q_networks import ObsFlattener


@dataclass
class OffPolicyConfig:
    """Replay, update rhythm and network fields every off-policy learner shares."""

    gamma: float = param(0.99, "discount factor", min=0.0, max=1.0)
    lr: float = param(3e-4, "Adam learning rate", min=0.0, min_exclusive=True)
    buffer_size: int = param(1_000_000, "replay capacity in transitions", min=1)
    learning_starts: int = param(100, "env steps of uniformly random actions before learning", min=0)
    batch_size: int = param(256, "transitions per gradient step", min=1)
    train_freq: int = param(1, "vector-env steps between training rounds", min=1)
    gradient_steps: int = param(1, "gradient steps per training round", min=1)
    n_step: int = param(1, "n-step returns (stop at episode ends)", min=1)
    hidden_sizes: tuple[int, ...] = param((256, 256), "hidden layer widths", min=1, max=16384)
    activation: str = param("relu", "hidden activation (relu, tanh, elu, gelu, silu)")
    max_grad_norm: float = param(0.0, "clip gradients to this global norm (0: off)", min=0.0)
    prioritized: bool = param(False, "prioritized replay (sum tree; Schaul et al. 2016)")
    per_alpha: float = param(0.6, "priority exponent alpha (0: uniform)", min=0.0)
    per_beta: float = param(0.4, "initial importance-weight exponent, annealed to 1", min=0.0, max=1.0)
    per_eps: float = param(1e-6, "added to |TD error| so no priority is 0", min=0.0, min_exclusive=True)
    her: bool = param(False, "hindsight goal relabelling (Dict goal envs)")
    her_strategy: Literal["future", "final", "episode"] = param("future", "where relabelled goals come from")
    her_k: int = param(4, "relabelled per real transition (suggested: 4:1)", min=1)
    her_reward: Literal["sparse", "env"] = param(
        "sparse", "relabelled reward: sparse -(distance > threshold), or the bound env's compute_reward")
    her_distance_threshold: float = param(0.05, "goal tolerance of her_reward=sparse", min=0.0)
    her_terminal_on_success: bool = param(True, "a relabelled step reaching its goal is terminal")
    log_every: int = param(1_000, "env steps between metric lines", min=1)
    replay_in_checkpoint: bool = param(
        True, "save the replay contents with checkpoints (false: smaller files, approximate resume)")
    record_replay: bool = param(False, "at the end of the run, save the replay as a Minari dataset "
                                "(offline RL's 'replay' datasets; docs/offline.md)")
    record_replay_id: str = param("", "its id, namespace/name-v0 (empty: "
                                  "rlplaybook-replay/ALGO-ENV-sSEED-v0)")
    augment_shift: int = param(0, "image observations: shift each replayed frame by up to this many "
                               "pixels, edges repeated, obs and next_obs independently (DrQ: 4 "
                               "on 84x84; 0: off)", min=0, max=64)

    def __post_init__(self) -> None:
        if self.batch_size > self.buffer_size:
            raise ConfigError(f"batch_size {self.batch_size} exceeds buffer_size {self.buffer_size}")
        if self.her and self.n_step != 1:
            raise ConfigError(f"her=true needs n_step=1 (one-step relabelled targets), got {self.n_step}")
        if self.her and self.prioritized:
            raise ConfigError("her=true with prioritized=true is not supported; choose one")


# ---- small helpers -----------------------------------------------------------------------
def batch_len(obs) -> int:
    return len(next(iter(obs.values()))) if isinstance(obs, dict) else len(obs)


def index_obs(obs, index):
    return {k: v[index] for k, v in obs.items()} if isinstance(obs, dict) else obs[index]


# the algorithms with a MultiBinary (Bernoulli) policy head, named when others refuse one
MULTIBINARY_ALGOS = ("ppo", "a2c", "reinforce")


def refuse_multibinary(algo: str, action_space: spaces.Space) -> None:
    """EnvError naming the space and who accepts it, when `action_space` is MultiBinary."""
    if isinstance(action_space, spaces.MultiBinary):
        raise EnvError(f"{algo} does not support MultiBinary action spaces (got {action_space}); "
                       f"MultiBinary actions are supported by {', '.join(MULTIBINARY_ALGOS)}")


def check_continuous(algo: str, obs_space: spaces.Space, action_space: spaces.Space,
                     images: bool = False) -> None:
    """Box actions with finite bounds; vector (or Dict of vector) observations, or uint8
    images where the algorithm encodes them (`images`)."""
    refuse_multibinary(algo, action_space)
    if not isinstance(action_space, spaces.Box) or len(action_space.shape) != 1:
        raise EnvError(f"{algo} needs a 1-D Box action space, got {action_space}")
    if not (np.isfinite(action_space.low).all() and np.isfinite(action_space.high).all()):
        raise EnvError(f"{algo} needs finite Box action bounds, got {action_space}")
    if images and is_image_space(obs_space):
        return
    try:
        ObsFlattener(obs_space)
    except (EnvError, ValueError):
        raise EnvError(f"{algo} takes vector observations (Box, Discrete, MultiBinary or a Dict "
                       f"of those), got {obs_space}") from None


class ValueReturnTracker:
    """The agent's value estimate at each episode's first state next to the discounted return
    the episode then earned: Q-values should bracket returns, and a large positive gap is
    over-estimation (van Hasselt et al. 2016; Fujimoto et al. 2018; docs/off_policy.md)."""

    def __init__(self, n_envs: int, gamma: float, window: int = 20) -> None:
        self.gamma = gamma
        self.starting = np.ones(n_envs, dtype=bool)
        self.estimate = np.full(n_envs, np.nan)
        self.returns = np.zeros(n_envs)
        self.discount = np.ones(n_envs)
        self.recent_estimates: deque[float] = deque(maxlen=window)
        self.recent_returns: deque[float] = deque(maxlen=window)

    def start(self, values: np.ndarray) -> None:
        self.estimate[self.starting] = values
        self.starting[:] = False

    def step(self, rewards: np.ndarray, dones: np.ndarray) -> None:
        self.returns += self.discount * rewards
        self.discount *= self.gamma
        if dones.any():
            for i in np.flatnonzero(dones):
                if not np.isnan(self.estimate[i]):
                    self.recent_estimates.append(float(self.estimate[i]))
                    self.recent_returns.append(float(self.returns[i]))
            self.returns[dones], self.discount[dones], self.estimate[dones] = 0.0, 1.0, np.nan
            self.starting |= dones

    def state_dict(self) -> dict[str, Any]:
        """Finished episodes, and the running ones (the envs' state is resumed too)."""
        return {"estimates": list(self.recent_estimates), "returns": list(self.recent_returns),
                "running": {"starting": self.starting.copy(), "estimate": self.estimate.copy(),
                            "returns": self.returns.copy(), "discount": self.discount.copy()}}

    def load_state_dict(self, state: Mapping[str, Any]) -> None:
        self.recent_estimates.extend(float(x) for x in state["estimates"])
        self.recent_returns.extend(float(x) for x in state["returns"])
        for name, value in state.get("running", {}).items():
            current = getattr(self, name)
            current[...] = np.asarray(value, dtype=current.dtype)

    def metrics(self, prefix: str) -> dict[str, float]:
        if not self.recent_returns:
            return {}
        q, g = float(np.mean(self.recent_estimates)), float(np.mean(self.recent_returns))
        return {f"{prefix}/q_start_mean": q, f"{prefix}/return_discounted_mean": g,
                f"{prefix}/overestimation": q - g}


# ---- the shared agent --------------------------------------------------------------------
class OffPolicyAgent(AgentBase):
    Config: Any = OffPolicyConfig
    trainer_defaults: dict[str, Any] = {"n_envs": 1}
    per_episode_logging = False
    # attributes saved in checkpoints: modules, optimizers, tensors, torch generators
    checkpointed: tuple[str, ...] = ()

    def __init__(self, config, obs_space, action_space, n_envs: int, seed: int, total_steps: int = 0,
                 extras: Mapping[str, tuple[tuple[int, ...], Any]] | None = None) -> None:
        self.config, self.obs_space, self.action_space = config, obs_space, action_space
        self.n_envs, self.total_steps = n_envs, max(1, total_steps)
        self.rng = np.random.default_rng(seed)
        self.to_tensor = ObsConverter(obs_space)
        self._env_reward = None
        self.buffer = self.make_buffer(seed + 1, extras)
        if config.augment_shift and not is_image_space(obs_space):
            raise ConfigError(f"augment_shift={config.augment_shift} shifts image observations, but "
                              f"the observation space is {obs_space} (allowed here: augment_shift=0)")
        self.steps = 0  # env steps observed, all envs together
        self.gradient_steps = 0
        self.pending_rounds = 0  # vector steps since the last training round
        self.next_log = config.log_every
        self.tracker = ValueReturnTracker(n_envs, config.gamma)
        self._stats: list[dict[str, torch.Tensor]] = []
        self.nan_count = 0  # optimizer steps skipped for a non-finite gradient
        self.nan_streak = 0  # training rounds in a row that skipped one

    def make_buffer(self, seed: int, extras) -> ReplayBuffer:
        c = self.config
        args = (c.buffer_size, self.n_envs, self.obs_space, self.action_space)
        kwargs = {"gamma": c.gamma, "n_step": c.n_step, "extras": extras, "seed": seed}
        if c.her:
            check_goal_space(self.obs_space)
            reward = (sparse_goal_reward(c.her_distance_threshold) if c.her_reward == "sparse"
                      else self._bound_env_reward)
            return HerReplayBuffer(*args, **kwargs, compute_reward=reward, strategy=c.her_strategy,
                                   k=c.her_k, terminal_on_success=c.her_terminal_on_success)
        if c.prioritized:
            return PrioritizedReplayBuffer(*args, **kwargs, alpha=c.per_alpha, eps=c.per_eps)
        return ReplayBuffer(*args, **kwargs)

    def bind_env(self, env) -> None:
        """Give HER the env's own `compute_reward` (her_reward=env)."""
        fn = getattr(getattr(env, "unwrapped", env), "compute_reward", None)
        if fn is None and self.config.her and self.config.her_reward == "env":
            raise EnvError(f"env {env} has no compute_reward, so her_reward=env cannot relabel with it")
        self._env_reward = fn

    def _bound_env_reward(self, achieved, desired, info):
        if self._env_reward is None:
            raise ConfigError("her_reward=env needs the env's compute_reward, but no env was bound "
                              "(agent.bind_env(env)); use her_reward=sparse")
        return self._env_reward(achieved, desired, info)

    # ---- acting ---------------------------------------------------------------------
    def act(self, obs, deterministic: bool = False) -> np.ndarray:
        if deterministic:
            return self.policy(obs, deterministic=True)
        if self.steps < self.config.learning_starts:
            actions = self.random_actions(batch_len(obs))
        else:
            actions = self.policy(obs, deterministic=False)
        if self.tracker.starting.any():
            self.tracker.start(self.predict_values(index_obs(obs, self.tracker.starting)))
        return actions

    def random_actions(self, n: int) -> np.ndarray:
        space = self.action_space
        if isinstance(space, spaces.Discrete):
            return self.rng.integers(0, int(space.n), size=n) + int(space.start)
        return self.rng.uniform(space.low, space.high, size=(n, *space.shape)).astype(space.dtype)

    def policy(self, obs, deterministic: bool) -> np.ndarray:
        raise NotImplementedError

    def predict_values(self, obs) -> np.ndarray:
        raise NotImplementedError

    # ---- experience -----------------------------------------------------------------
    def observe(self, tr: Transition) -> None:
        self.buffer.add(tr.obs, self.stored_action(tr.action), tr.reward, tr.next_obs,
                        tr.terminated, tr.truncated, self.transition_extras(tr))
        self.steps += self.n_envs
        self.pending_rounds += 1
        self.tracker.step(tr.reward, tr.done)

    def stored_action(self, action: np.ndarray) -> np.ndarray:
        """The action as the replay stores it (subclasses map Box actions to [-1, 1])."""
        return action

    def transition_extras(self, tr: Transition) -> dict[str, np.ndarray] | None:
        return None

    # ---- learning -------------------------------------------------------------------
    def ready(self) -> bool:
        c = self.config
        return self.buffer.size >= max(c.batch_size, min(c.learning_starts, self.buffer.capacity))

    @property
    def progress(self) -> float:
        return min(1.0, self.steps / self.total_steps)

    def update(self) -> dict[str, float] | None:
        c = self.config
        if self.pending_rounds < c.train_freq or not self.ready():
            return None
        self.pending_rounds = 0
        log_now = self.steps >= self.next_log
        beta = anneal("linear", c.per_beta, 1.0, self.progress)  # IS exponent annealed to 1
        skipped_before = self.nan_count
        for _ in range(c.gradient_steps):
            batch = self.buffer.sample(c.batch_size, beta)
            if c.augment_shift:  # DrQ: a new random view of each replayed frame
                batch = batch._replace(obs=random_shift(batch.obs, c.augment_shift, self.rng),
                                       next_obs=random_shift(batch.next_obs, c.augment_shift, self.rng))
            self.gradient_steps += 1
            stats = self.learn(batch, record=log_now)
            if log_now:
                self._stats.append(stats)
        self.nan_streak = self.nan_streak + 1 if self.nan_count > skipped_before else 0
        if not log_now:
            return None
        self.next_log = (self.steps // c.log_every + 1) * c.log_every
        return self.flush_metrics()

    def learn(self, batch: ReplayBatch, record: bool) -> dict[str, torch.Tensor]:
        """One gradient step; returns detached 0-d tensors when `record` (else {})."""
        raise NotImplementedError

    def set_priorities(self, batch: ReplayBatch, td_errors: torch.Tensor) -> None:
        """Prioritized replay: p_i from this batch's |TD errors| (no-op for uniform replay)."""
        if isinstance(self.buffer, PrioritizedReplayBuffer):
            self.buffer.update_priorities(batch.slots, td_errors.detach().abs().numpy())

    def step_optimizer(self, optimizer: FlatAdam, loss: torch.Tensor, *also: FlatAdam) -> None:
        """Backprop `loss` and step `optimizer`, and `also` the optimizers of other modules the
        same loss trains (SAC's pixel encoder)."""
        for other in also:
            other.zero_grad()
        if not optimizer.step_if_finite(loss, self.config.max_grad_norm):
            self.nan_count += 1  # a NaN/inf gradient: skipped and counted, not applied
            return
        for other in also:
            if not other.step_grad_if_finite(self.config.max_grad_norm):
                self.nan_count += 1

    def step_numpy_optimizer(self, optimizer: FlatAdam) -> None:
        """`step_optimizer` for a gradient the numpy backends wrote into the flat gradient."""
        grad = optimizer.flat.grad.numpy()
        if not optimizer.numpy_step(float(np.sqrt(np.dot(grad, grad))), self.config.max_grad_norm):
            self.nan_count += 1

    def optimizers(self) -> dict[str, FlatAdam | torch.optim.Optimizer]:
        """The checkpointed optimizers (each subclass lists its own there; MBPO's model
        optimizer and SAC's cost critic's included)."""
        return {name: getattr(self, name) for name in self.checkpointed
                if isinstance(getattr(self, name), (FlatAdam, torch.optim.Optimizer))}

    def flush_metrics(self) -> dict[str, float]:
        metrics: dict[str, float] = {}
        by_key: dict[str, list[torch.Tensor]] = {}
        for stats in self._stats:  # mean over the round's gradient steps that report a key
            for key, value in stats.items():
                by_key.setdefault(key, []).append(value)
        for key, values in by_key.items():
            metrics[key] = float(torch.stack(values).float().mean())
        self._stats = []
        metrics.update(self.buffer.metrics())
        metrics.update(self.tracker.metrics(self.name))
        metrics["optim/gradient_steps"] = float(self.gradient_steps)
        return metrics

    # ---- persistence ----------------------------------------------------------------
    def state_dict(self) -> dict[str, Any]:
        state: dict[str, Any] = {name: _state_of(getattr(self, name)) for name in self.checkpointed}
        state.update({
            "rng": self.rng.bit_generator.state,
            "steps": self.steps,
            "gradient_steps": self.gradient_steps,
            "pending_rounds": self.pending_rounds,
            "next_log": self.next_log,
            "nan_count": self.nan_count,
            "replay": self.buffer.state_dict(self.config.replay_in_checkpoint),
            "value_tracker": self.tracker.state_dict(),
        })
        return state

    def load_state_dict(self, state: Mapping[str, Any]) -> None:
        for name in self.checkpointed:
            _load_into(getattr(self, name), state[name])
        self.rng.bit_generator.state = state["rng"]
        self.steps, self.gradient_steps = int(state["steps"]), int(state["gradient_steps"])
        self.pending_rounds, self.next_log = int(state["pending_rounds"]), int(state["next_log"])
        self.nan_count = int(state.get("nan_count", 0))
        self.buffer.load_state_dict(state["replay"])
        self.tracker = ValueReturnTracker(self.n_envs, self.config.gamma)
        self.tracker.load_state_dict(state["value_tracker"])


def _state_of(obj: Any) -> Any:
    if isinstance(obj, torch.Generator):
        return obj.get_state()
    if isinstance(obj, torch.Tensor):
        return obj.detach().clone()
    return obj.state_dict()


def _load_into(obj: Any, state: Any) -> None:
    if isinstance(obj, torch.Generator):
        obj.set_state(state)
    elif isinstance(obj, torch.Tensor):
        with torch.no_grad():
            obj.copy_(state)
    else:
        obj.load_state_dict(state)
