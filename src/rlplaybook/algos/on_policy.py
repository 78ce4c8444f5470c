"""What PPO, A2C and REINFORCE share: acting with an ActorCritic, observation and reward
normalization, filling a rollout buffer, and bootstrapping truncated episodes.

Each algorithm file adds only its loss (`learn`). The loop itself is the Trainer's.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any, Literal

import numpy as np
import torch
from gymnasium import spaces

from rlplaybook.buffers.rollout import RolloutBuffer, explained_variance
from rlplaybook.core.agent import AgentBase, Transition
from rlplaybook.core.config import param
from rlplaybook.core.errors import ConfigError
from rlplaybook.core.running_stats import ReturnNormalizer, RunningMeanStd
from rlplaybook.core.schedules import anneal
from rlplaybook.envs.snapshot import capture_object, restore_object
from rlplaybook.nets.policy import ActorCritic


@dataclass
class OnPolicyConfig:
    """Fields every on-policy actor-critic shares (network, normalization, discounting)."""

    gamma: float = param(0.99, "discount factor", min=0.0, max=1.0)
    gae_lambda: float = param(0.95, "GAE lambda (1: Monte-Carlo, 0: one-step TD)", min=0.0, max=1.0)
    n_steps: int = param(128, "env steps per env between updates", min=1)
    lr: float = param(3e-4, "learning rate (initial, if scheduled)", min=0.0, min_exclusive=True)
    lr_schedule: Literal["constant", "linear", "cosine"] = param("linear", "learning-rate decay to 0")
    ent_coef: float = param(0.01, "entropy bonus coefficient c_e", min=0.0)
    ent_coef_final: float | None = param(None, "anneal c_e linearly to this (None: constant)", min=0.0)
    vf_coef: float = param(0.5, "value-loss coefficient c_v", min=0.0)
    max_grad_norm: float = param(0.5, "gradient clipping by global norm (0: off)", min=0.0)
    hidden_sizes: tuple[int, ...] = param((64, 64), "hidden layer widths of actor and critic",
                                          min=1, max=16384)
    activation: str = param("tanh", "hidden activation (tanh, relu, elu, gelu, silu)")
    shared_network: bool = param(False, "one trunk for actor and critic")
    recurrent: bool = param(False, "GRU memory after the trunk (partially observable tasks)")
    squash: bool = param(False, "tanh-squash Box actions into bounds (else clip)")
    log_std_init: float = param(0.0, "initial log-std of Gaussian policies")
    use_sde: bool = param(False, "gSDE exploration of Box actions: noise phi(s)^T W, W drawn "
                                 "every sde_sample_freq steps (Raffin et al. 2022)")
    sde_sample_freq: int = param(-1, "env steps between gSDE draws of W (-1: one per rollout)", min=-1)
    ortho_init: bool = param(True, "orthogonal init with gains sqrt(2) / 0.01 / 1 (false: "
                                   "PyTorch's default init)")
    normalize_obs: bool = param(False, "running mean/std observation normalization")
    normalize_reward: bool = param(False, "scale rewards by the std of the discounted return")
    clip_obs: float = param(10.0, "clip normalized observations to +-this", min=0.0, min_exclusive=True)


class OnPolicyAgent(AgentBase):
    Config: Any = OnPolicyConfig
    trainer_defaults: dict[str, Any] = {"n_envs": 8}
    per_episode_logging = False
    uses_rollout_buffer = True
    # `rlplaybook probe`: small, fast updates on one-step envs
    probe_settings: dict[str, Any] = {"n_envs": 4, "n_steps": 32, "lr": 3e-3, "lr_schedule": "constant",
                                      "ent_coef": 0.0, "total_steps": 6_000}

    def __init__(self, config, obs_space, action_space, n_envs: int, seed: int,
                 total_steps: int = 1) -> None:
        if config.normalize_obs and isinstance(obs_space, spaces.Dict):
            raise ConfigError("normalize_obs=true supports Box observations, not Dict ones")
        self.check_sde(config, action_space)
        self.config, self.obs_space, self.action_space = config, obs_space, action_space
        self.n_envs, self.total_steps = n_envs, max(1, total_steps)
        self.rng = np.random.default_rng(seed)
        self.net = ActorCritic(
            obs_space, action_space, config.hidden_sizes, config.activation,
            shared=config.shared_network, recurrent=config.recurrent, squash=config.squash,
            log_std_init=config.log_std_init, sde=config.use_sde, ortho_init=config.ortho_init,
        )
        self.optimizer = self.make_optimizer()
        # invalid-action masks come from a Dict observation's "action_mask" key or from
        # info["action_mask"] of the previous step
        self.mask_size = getattr(self.net.action_head, "mask_size", None)
        self.buffer = (RolloutBuffer(config.n_steps, n_envs, obs_space, action_space,
                                     action_mask_size=self.mask_size, state_size=self.net.state_size)
                       if self.uses_rollout_buffer else None)
        self.recurrent = config.recurrent
        self._state = self.net.initial_state(n_envs) if self.recurrent else None
        self._starts = np.ones(n_envs, dtype=np.float32)  # which envs begin an episode next
        self._eval_state = None
        self._info_mask = None
        self.obs_rms = RunningMeanStd(obs_space.shape) if config.normalize_obs else None
        self.reward_norm = ReturnNormalizer(n_envs, config.gamma) if config.normalize_reward else None
        self.steps = 0
        self.updates = 0
        self.nan_count = 0  # optimizer steps skipped for a non-finite gradient
        self.nan_streak = 0  # updates in a row that skipped one
        self._pending: tuple[Any, Any] | None = None
        self._last_next_obs: Any = None
        # training acts use this copy of `net` when set (set_behaviour_policy)
        self.behaviour_net: ActorCritic | None = None

    def check_sde(self, config, action_space) -> None:
        if not config.use_sde:
            return
        if not isinstance(action_space, spaces.Box):
            raise ConfigError(f"use_sde=true explores Box actions; this env's are {action_space}")
        if config.squash:
            raise ConfigError("use_sde=true needs squash=false (gSDE's actions are clipped to the Box)")
        if config.sde_sample_freq == 0:
            raise ConfigError("sde_sample_freq=0 is not allowed (allowed: -1, one draw per rollout, "
                              "or a number of env steps >= 1)")
        if not self.uses_rollout_buffer:
            raise ConfigError(f"use_sde=true is for ppo and a2c, not {self.name} (allowed: ppo, a2c)")

    @classmethod
    def check_spaces(cls, obs_space, action_space) -> None:
        from rlplaybook.nets.encoders import make_encoder
        from rlplaybook.nets.heads import make_action_head

        make_encoder(obs_space, (8,))  # raises EnvError naming an unsupported space
        make_action_head(action_space, 8)

    def make_optimizer(self) -> torch.optim.Optimizer:
        # fused: one kernel for all parameters; per-op overhead dominates with nets this small
        return torch.optim.Adam(self.net.parameters(), lr=self.config.lr, eps=1e-5, fused=True)

    def optimizers(self) -> dict[str, torch.optim.Optimizer]:
        return {"optimizer": self.optimizer}

    # ---- behaviour policy (core.agent.BehaviourPolicyAgent: exploration noise) --------
    # Acting with another policy than `net` needs a loss that corrects for it: PPO's ratio
    # against the stored log-probs does; A2C's and REINFORCE's plain gradients do not.
    corrects_behaviour_policy = False

    def set_behaviour_policy(self, policy: ActorCritic | None) -> None:
        """Training acts use `policy` (a perturbed copy of `net`; None: `net` again);
        evaluation acts always use `net`."""
        if policy is not None and (not self.corrects_behaviour_policy or self.recurrent):
            raise ConfigError(f"{self.name}{' with recurrent=true' if self.recurrent else ''} cannot "
                              f"learn from a behaviour policy's actions (exploration noise such as "
                              f"param_noise=true): its loss does not correct for them (allowed: ppo "
                              f"with recurrent=false)")
        self.behaviour_net = policy

    def rollout_observations(self):
        """The rollout about to be learned from (a full buffer): its observations as the
        policy saw them, [n_steps * n_envs, ...]; None while it is being collected."""
        buffer = self.buffer
        if buffer is None or not buffer.full:
            return None
        n = buffer.n_steps * buffer.n_envs
        if isinstance(buffer.obs, dict):
            return {k: v.reshape(n, *v.shape[2:]) for k, v in buffer.obs.items()}
        return buffer.obs.reshape(n, *buffer.obs.shape[2:])

    # ---- acting ---------------------------------------------------------------------
    def normalize(self, obs, update: bool):
        if self.obs_rms is None:
            return obs
        if update:
            self.obs_rms.update(obs)
        return self.obs_rms.normalize(obs, self.config.clip_obs).astype(np.float32)

    def action_mask(self, obs, from_info: bool = True) -> np.ndarray | None:
        if isinstance(obs, dict) and "action_mask" in obs:
            return np.asarray(obs["action_mask"], dtype=bool)
        return self._info_mask if from_info else None

    def act(self, obs, deterministic: bool = False, episode_starts=None) -> np.ndarray:
        """Training acts update the normalizer and the GRU state; evaluation acts
        (deterministic) use their own state, reset where `episode_starts` says so."""
        if deterministic:
            return self._evaluation_act(obs, episode_starts, rng=None)
        obs_in = self.normalize(obs, update=True)
        mask = self.action_mask(obs, from_info=True)
        net = self.net if self.behaviour_net is None else self.behaviour_net
        if self.config.use_sde:
            self.renew_exploration_noise(net)
        if not self.recurrent:
            result = net.act(obs_in, mask, False)
        else:
            result = self.net.act(obs_in, mask, False, self._state, self._starts)
        self._pending = (obs_in, result, mask)
        return self.net.env_action(result.actions)

    def renew_exploration_noise(self, net: ActorCritic) -> None:
        """gSDE: a new draw of the exploration matrix as a rollout begins and, with
        sde_sample_freq=k, every k steps into it (the buffer's position is the clock, so Ray
        runners and a run resumed mid-rollout keep the same rhythm)."""
        pos, freq = self.buffer.pos, self.config.sde_sample_freq
        if pos == 0 or (freq > 0 and pos % freq == 0):
            net.action_head.resample_noise(self.n_envs, net.act_rng)

    def act_sampled(self, obs, rng: np.random.Generator, episode_starts=None) -> np.ndarray:
        """Evaluation acts drawn from pi(a|s) with the caller's generator (eval_deterministic=
        false): like a greedy evaluation act, it moves no training state (normalizer, pending
        transition, GRU state, acting or torch RNG), so evaluating cannot change training."""
        return self._evaluation_act(obs, episode_starts, rng)

    def _evaluation_act(self, obs, episode_starts, rng: np.random.Generator | None) -> np.ndarray:
        """Greedy (rng None) or sampled with `rng`; only the evaluation GRU state changes."""
        obs_in = self.normalize(obs, update=False)
        mask = self.action_mask(obs, from_info=False)  # eval infos are not seen
        deterministic = rng is None
        if not self.recurrent:
            result = self.net.act(obs_in, mask, deterministic, rng=rng)
        else:
            n = len(next(iter(obs.values()))) if isinstance(obs, dict) else len(obs)
            if self._eval_state is None or len(self._eval_state) != n:
                self._eval_state = self.net.initial_state(n)
            starts = np.ones(n) if episode_starts is None else np.asarray(episode_starts)
            result = self.net.act(obs_in, mask, deterministic, self._eval_state, starts, rng=rng)
            self._eval_state = result.state
        return self.net.env_action(result.actions)

    @torch.no_grad()
    def predict_values(self, obs, state=None) -> np.ndarray:
        obs_in = self.normalize(obs, update=False)
        if not self.recurrent:
            return self.net.value(obs_in).numpy()
        n = len(next(iter(obs.values()))) if isinstance(obs, dict) else len(obs)
        state = self.net.initial_state(n) if state is None else state
        return self.net.value(obs_in, state, np.zeros(n, dtype=np.float32)).numpy()

    def observe(self, tr: Transition) -> None:
        obs_in, result, mask = self._pending
        reward = tr.reward
        if self.reward_norm is not None:
            reward = self.reward_norm(reward, tr.done)
        # truncated episodes bootstrap from V(s_T); s_T is tr.next_obs (the true final obs)
        bootstrap = None
        if tr.truncated.any():
            bootstrap = self.predict_values(tr.next_obs, result.state)
        self.buffer.add(obs_in, result.actions, reward, tr.terminated, tr.truncated,
                        result.values, result.log_probs, bootstrap, mask)
        self.steps += self.n_envs
        self._last_next_obs = tr.next_obs
        self._after_step(tr, result)

    def _after_step(self, tr: Transition, result) -> None:
        if self.recurrent:
            self._state = result.state
        self._starts = tr.done.astype(np.float32)
        info_mask = tr.infos.get("action_mask") if isinstance(tr.infos, dict) else None
        self._info_mask = None if info_mask is None else np.asarray(info_mask, dtype=bool)

    # ---- a rollout collected elsewhere (Ray env runners, distributed/rollouts.py) -------
    def take_rollout(self) -> dict[str, Any]:
        """The full buffer's rows and the observation after its last step, as plain arrays;
        the buffer is then emptied (a runner's side of `observe_rollout`)."""
        rollout = {"rows": self.buffer.rows(), "next_obs": self._last_next_obs}
        self.buffer.reset()
        return rollout

    def observe_rollout(self, rollout: dict[str, Any]) -> None:
        """In place of n_steps `observe` calls: rollouts acted with this agent's weights, their
        envs side by side (`take_rollout` of each runner, concatenated along the env axis);
        `update()` then learns from them exactly as from its own."""
        self.buffer.load_rows(rollout["rows"])
        self._last_next_obs = rollout["next_obs"]
        self.steps += self.buffer.n_steps * self.n_envs

    # ---- learning -------------------------------------------------------------------
    def update(self) -> dict[str, float] | None:
        if not self.buffer.full:
            return None
        self.buffer.compute_returns_and_advantages(
            self.predict_values(self._last_next_obs, self._state), self.config.gamma,
            self.config.gae_lambda,
        )
        skipped_before = self.nan_count
        metrics = self.learn()
        self.nan_streak = self.nan_streak + 1 if self.nan_count > skipped_before else 0
        # a recurrent policy replays each rollout from the state it started in
        self.buffer.reset(self._state.numpy() if self.recurrent else None, self._starts > 0)
        self.updates += 1
        return metrics

    def learn(self) -> dict[str, float]:
        raise NotImplementedError

    @property
    def progress(self) -> float:
        return min(1.0, self.steps / self.total_steps)

    def scheduled_lr(self) -> float:
        lr = anneal(self.config.lr_schedule, self.config.lr, 0.0, self.progress)
        for group in self.optimizer.param_groups:
            group["lr"] = lr
        return lr

    def scheduled_ent_coef(self) -> float:
        c = self.config
        if c.ent_coef_final is None:
            return c.ent_coef
        return anneal("linear", c.ent_coef, c.ent_coef_final, self.progress)

    def gradient_step(self, loss: torch.Tensor) -> float:
        """Backprop `loss`, clip by global norm, take one optimizer step; returns the norm
        before clipping (optim/grad_norm)."""
        self.optimizer.zero_grad(set_to_none=True)
        loss.backward()
        norm = self.clip_gradients()
        if self.finite_step(norm):
            self.optimizer.step()
        return norm

    def finite_step(self, grad_norm: float) -> bool:
        """False (and counted in optim/nan_count) when the gradient holds NaN/inf: the
        optimizer step is skipped, so one bad batch cannot poison the weights."""
        if math.isfinite(grad_norm):
            return True
        self.nan_count += 1
        return False

    def clip_gradients(self) -> float:
        """Global-norm clipping; returns the norm before clipping (optim/grad_norm)."""
        max_norm = self.config.max_grad_norm or float("inf")
        return float(torch.nn.utils.clip_grad_norm_(self.net.parameters(), max_norm))

    def minibatch_views(self, batch_size: int):
        """Shuffled minibatches as (batch, dist, value): flat samples for a feed-forward
        policy; groups of whole env sequences replayed through the GRU for a recurrent one."""
        if not self.recurrent:
            for mb in self.buffer.minibatches(batch_size, self.rng):
                yield mb, *self.net.dist_and_value(mb.obs, mb.masks)
            return
        n_groups = min(self.n_envs, max(1, self.n_envs * self.config.n_steps // batch_size))
        for mb in self.buffer.sequence_minibatches(n_groups, self.rng):
            dist, value = self.net.evaluate_sequence(mb.obs, mb.initial_state, mb.episode_starts, mb.masks)
            flat = mb._replace(
                actions=mb.actions.reshape(-1, *mb.actions.shape[2:]),
                old_log_probs=mb.old_log_probs.reshape(-1), old_values=mb.old_values.reshape(-1),
                advantages=mb.advantages.reshape(-1), returns=mb.returns.reshape(-1),
            )
            yield flat, dist, value

    def rollout_stats(self) -> dict[str, float]:
        """Advantage, TD-error and critic-fit diagnostics of the rollout just collected."""
        b = self.buffer
        return {
            "adv/mean": float(b.advantages.mean()),
            "adv/std": float(b.advantages.std()),
            "td/delta_mean": float(b.deltas.mean()),
            "explained_variance": explained_variance(b.values, b.returns),
        }

    # ---- persistence ----------------------------------------------------------------
    def state_dict(self) -> dict[str, Any]:
        state = {
            "net": self.net.state_dict(),
            "optimizer": self.optimizer.state_dict(),
            "rng": self.rng.bit_generator.state,
            "steps": self.steps,
            "updates": self.updates,
            "nan_count": self.nan_count,
            # in-flight: a checkpoint between updates resumes mid-rollout exactly
            "rollout": capture_object(self.buffer, "rollout") if self.buffer is not None else None,
            "starts": self._starts.copy(),
            "info_mask": None if self._info_mask is None else self._info_mask.copy(),
            "gru_state": None if self._state is None else self._state.clone(),
        }
        if self.obs_rms is not None:
            state["obs_rms"] = self.obs_rms.state_dict()
        if self.reward_norm is not None:
            state["reward_norm"] = self.reward_norm.state_dict()
        return state

    def load_state_dict(self, state: dict[str, Any]) -> None:
        self.net.load_state_dict(state["net"])
        self.optimizer.load_state_dict(state["optimizer"])
        self.rng.bit_generator.state = state["rng"]
        self.steps, self.updates = int(state["steps"]), int(state["updates"])
        self.nan_count = int(state.get("nan_count", 0))
        if state.get("rollout") is not None and self.buffer is not None:
            restore_object(self.buffer, state["rollout"])
        if "starts" in state:
            self._starts = np.asarray(state["starts"], dtype=np.float32).copy()
            mask = state["info_mask"]
            self._info_mask = None if mask is None else np.asarray(mask, dtype=bool).copy()
            if state["gru_state"] is not None:
                self._state = torch.as_tensor(state["gru_state"]).clone()
        if self.obs_rms is not None:
            self.obs_rms.load_state_dict(state["obs_rms"])
        if self.reward_norm is not None:
            self.reward_norm.load_state_dict(state["reward_norm"])
