"""Dreamer: learn a latent world model from pixels, then train an actor-critic inside it
(Hafner et al. 2020, "Dream to Control"; KL balancing from DreamerV2, Hafner et al. 2021;
docs/dreamer.md).

Acting: the RSSM filters each frame into a latent state s_t = (h_t, z_t) (posterior), the
actor maps s_t to a = clip(u, -1, 1), u ~ N(tanh(mu(s_t)), sigma(s_t)). Every `train_every` env steps,
one gradient step on B sequences of L frames from the sequence replay:

1. World model (rssm.py): minimise, per frame,
       -log p(x_t | s_t) - log p(r_t | s_t) - log p(c_t | s_t) + beta KL_balanced(q || p)
   (image decoder, reward head, continuation head c = 1 - terminated; free bits).
2. Imagination: from every posterior state of the batch (gradient stopped), roll the prior
   H steps with a_k ~ pi(s_k): s_{k+1} ~ p(s_{k+1} | s_k, a_k), reward r_k = r(s_{k+1}),
   discount d_k = gamma c(s_{k+1}), and V_k = V_slow(s_{k+1}) from a slowly updated critic.
3. lambda-returns (core.returns.lambda_returns):
       G_k = r_k + d_k [(1 - lambda) V_k + lambda G_{k+1}],   G_H = V(s_H)
4. Actor: maximise E[sum_k w_k G_k] + eta H[pi], w_k = prod_{j<k} d_j, by backpropagating
   through the imagined dynamics (reparameterised latents and actions; world model frozen).
5. Critic: minimise E[sum_k w_k (V(s_k) - sg(G_k))^2 / 2]; the slow critic follows by Polyak
   averaging with rate tau.

Only continuous (Box) actions: the actor's gradient is the dynamics gradient of step 4.

DreamerV2/V3 options (off by default; docs/dreamer.md has the measurements):
- `latent=discrete`: z is `stoch_size` categoricals of `latent_classes` (32 x 32 in
  DreamerV2), straight-through samples, `latent_unimix` of the uniform mixed in (rssm.py).
- `two_hot=true`: the reward head and the critic predict a categorical over 255 bins in
  symlog space, trained by cross-entropy against two-hot targets (rssm.TwoHot), so their
  loss does not scale with the reward.
- `return_norm=true`: the actor maximises G / max(1, S), S the 5th-95th percentile range of
  the imagined returns (EMA, decay 0.99): one entropy scale fits any reward scale, and
  small returns are not blown up.
The slow critic of step 5 is in every variant.
"""

from __future__ import annotations

import contextlib
from collections.abc import Iterator, Mapping
from dataclasses import dataclass
from typing import Any, Literal

import numpy as np
import torch
from gymnasium import spaces
from torch import nn
from torch.distributions import Normal
from torch.nn import functional as F

from rlplaybook.core.agent import AgentBase, Transition
from rlplaybook.core.config import param
from rlplaybook.core.errors import ConfigError, EnvError
from rlplaybook.core.returns import lambda_returns
from rlplaybook.core.spaces import UnitBox
from rlplaybook.envs.wrappers import channel_axis, is_image_space
from rlplaybook.model_based.rssm import (
    RSSM,
    ConvDecoder,
    ConvEncoder,
    LatentState,
    TwoHot,
    balanced_kl,
    conv_layers,
    detach,
    flatten,
    mlp,
)
from rlplaybook.nets.flat import FlatParameters, make_adam, polyak_update


@dataclass
class DreamerConfig:
    """Defaults: Dreamer-V1's (Hafner et al. 2020) where the seed names no starter setting;
    the seed's: H = 15 (of 5-15), lambda = 0.95, free bits 1 nat (of 1, 3, 5), beta = 1."""

    gamma: float = param(0.99, "discount factor", min=0.0, max=1.0)
    return_lambda: float = param(0.95, "lambda of the imagined lambda-returns", min=0.0, max=1.0)
    imagination_horizon: int = param(15, "imagined steps H per actor-critic update", min=1)
    buffer_size: int = param(100_000, "sequence replay capacity in frames, all envs together", min=2)
    learning_starts: int = param(5_000, "env steps of uniformly random actions before learning", min=0)
    batch_size: int = param(50, "sequences per gradient step", min=1)
    sequence_length: int = param(50, "frames per replayed sequence", min=2)
    train_every: int = param(10, "env steps (all envs together) per gradient step", min=1)
    pretrain_steps: int = param(100, "gradient steps on the random seed data when learning starts", min=0)
    deter_size: int = param(200, "GRU state size (deterministic latent h)", min=1)
    stoch_size: int = param(30, "Gaussian latent size (stochastic latent z)", min=1)
    hidden_size: int = param(200, "hidden width of the RSSM, heads, actor and critic", min=1)
    cnn_depth: int = param(32, "channels of the first conv layer (doubling per layer)", min=1)
    model_lr: float = param(6e-4, "world-model Adam learning rate", min=0.0, min_exclusive=True)
    actor_lr: float = param(8e-5, "actor Adam learning rate", min=0.0, min_exclusive=True)
    critic_lr: float = param(8e-5, "critic Adam learning rate", min=0.0, min_exclusive=True)
    kl_scale: float = param(1.0, "KL weight beta in the world-model loss", min=0.0)
    kl_balance: float = param(0.8, "KL balancing alpha: share of the KL that trains the prior",
                              min=0.0, max=1.0)
    free_bits: float = param(1.0, "free nats: each KL term is clamped below at this", min=0.0)
    ent_coef: float = param(1e-4, "entropy bonus eta of the actor", min=0.0)
    actor_init_std: float = param(1.0, "initial std of the actor's Gaussian (within [0.1, 2])",
                                  min=0.1, max=2.0)
    critic_tau: float = param(0.01, "Polyak rate of the slow critic that bootstraps the returns",
                              min=0.0, max=1.0, min_exclusive=True)
    model_grad_clip: float = param(100.0, "clip world-model gradients to this norm (0: off)", min=0.0)
    actor_critic_grad_clip: float = param(1.0, "clip actor and critic gradients to this norm (0: off)",
                                          min=0.0)
    learn_continuation: bool = param(True, "predict episode continuation c = 1 - terminated "
                                     "(off: every imagined step continues)")
    latent: Literal["gaussian", "discrete"] = param(
        "gaussian", "stochastic latent: diagonal Gaussian (Dreamer-V1) or stoch_size categoricals "
        "(DreamerV2: 32 x 32)")
    latent_classes: int = param(32, "latent=discrete: categories per categorical", min=2)
    latent_unimix: float = param(0.01, "latent=discrete: share of the uniform mixed into each "
                                 "categorical (DreamerV3: 1%)", min=0.0, max=0.99)
    two_hot: bool = param(False, "reward head and critic predict symlog two-hot categoricals over 255 "
                          "bins (DreamerV3) instead of a unit-variance Gaussian mean")
    return_norm: bool = param(False, "actor maximises returns / max(1, 5th-95th percentile range), the "
                              "range an EMA with decay 0.99 (DreamerV3)")
    log_every: int = param(1_000, "env steps between metric lines", min=1)
    replay_in_checkpoint: bool = param(False, "save the replay contents with checkpoints")

    def __post_init__(self) -> None:
        if self.sequence_length > self.buffer_size:
            raise ConfigError(f"sequence_length {self.sequence_length} exceeds buffer_size "
                              f"{self.buffer_size}: no sequence would fit in the replay")


# ---- sequence replay ---------------------------------------------------------------------
class SequenceReplay:
    """One frame stream per env: row k holds frame x_k with the action a_{k-1} and reward
    r_{k-1} that led to it, `is_first` where an episode began (reward 0, no action) and
    `is_terminal` where it ended by termination. The final frame of an episode is stored
    too (the Trainer's `next_obs`), so the model learns the reward of reaching it."""

    def __init__(self, capacity: int, n_envs: int, obs_shape: tuple[int, ...], action_dim: int,
                 seed: int) -> None:
        self.n_envs, self.per_env = n_envs, max(2, capacity // n_envs)
        self.obs = np.zeros((n_envs, self.per_env, *obs_shape), dtype=np.uint8)
        self.action = np.zeros((n_envs, self.per_env, action_dim), dtype=np.float32)
        self.reward = np.zeros((n_envs, self.per_env), dtype=np.float32)
        self.is_first = np.zeros((n_envs, self.per_env), dtype=bool)
        self.is_terminal = np.zeros((n_envs, self.per_env), dtype=bool)
        self.written = np.zeros(n_envs, dtype=np.int64)  # rows ever written per env
        self.rng = np.random.default_rng(seed)

    def add(self, envs: np.ndarray, obs, action, reward, is_first, is_terminal) -> None:
        slot = self.written[envs] % self.per_env
        self.obs[envs, slot] = obs
        self.action[envs, slot] = action
        self.reward[envs, slot] = reward
        self.is_first[envs, slot] = is_first
        self.is_terminal[envs, slot] = is_terminal
        self.written[envs] += 1

    @property
    def stored(self) -> np.ndarray:
        return np.minimum(self.written, self.per_env)

    def can_sample(self, length: int) -> bool:
        return bool((self.stored >= length).any())

    def sample(self, batch: int, length: int) -> dict[str, np.ndarray]:
        """`batch` windows of `length` consecutive rows, uniform over all such windows ->
        arrays [length, batch, ...] (time-major)."""
        windows = np.maximum(self.stored - length + 1, 0)
        env = self.rng.choice(self.n_envs, size=batch, p=windows / windows.sum())
        oldest = self.written[env] - self.stored[env]
        start = oldest + self.rng.integers(0, windows[env])
        rows = (start[None, :] + np.arange(length)[:, None]) % self.per_env  # [T, B]
        cols = env[None, :]
        return {"obs": self.obs[cols, rows], "action": self.action[cols, rows],
                "reward": self.reward[cols, rows], "is_first": self.is_first[cols, rows],
                "is_terminal": self.is_terminal[cols, rows]}

    def state_dict(self, with_contents: bool) -> dict[str, Any]:
        state: dict[str, Any] = {"rng": self.rng.bit_generator.state}
        if with_contents:
            state.update(obs=self.obs, action=self.action, reward=self.reward, is_first=self.is_first,
                         is_terminal=self.is_terminal, written=self.written)
        return state

    def load_state_dict(self, state: Mapping[str, Any]) -> None:
        self.rng.bit_generator.state = state["rng"]
        for key in ("obs", "action", "reward", "is_first", "is_terminal", "written"):
            if key in state:
                getattr(self, key)[...] = np.asarray(state[key])


# ---- actor and critic --------------------------------------------------------------------
class Actor(nn.Module):
    """Features -> a Gaussian with mean tanh(mu) in [-1, 1] and std in [min_std, max_std];
    samples are clipped to [-1, 1] with a straight-through gradient (DreamerV2's bounded
    action distribution). Unlike a tanh-squashed sample, the mean cannot drift deep into a
    saturated region where the dynamics gradient vanishes."""

    def __init__(self, features: int, hidden: int, action_dim: int, init_std: float,
                 min_std: float = 0.1, max_std: float = 2.0) -> None:
        super().__init__()
        self.net = mlp(features, hidden, 2 * action_dim)
        self.min_std, self.span = min_std, max_std - min_std
        # span * sigmoid(raw + shift) + min_std = init_std at raw = 0
        fraction = min(max((init_std - min_std) / self.span, 1e-3), 1 - 1e-3)
        self.std_shift = float(np.log(fraction / (1.0 - fraction)))

    def forward(self, features: torch.Tensor) -> Normal:
        mean, raw_std = self.net(features).chunk(2, -1)
        return Normal(torch.tanh(mean), self.span * torch.sigmoid(raw_std + self.std_shift) + self.min_std)

    @staticmethod
    def sample(dist: Normal) -> torch.Tensor:
        """Reparameterised sample clipped to [-1, 1]; the gradient passes the clip unchanged."""
        u = dist.rsample()
        return u + (u.clamp(-1.0, 1.0) - u).detach()


@contextlib.contextmanager
def frozen(*modules: nn.Module) -> Iterator[None]:
    """Gradients flow through these modules' outputs but never into their parameters."""
    for m in modules:
        m.requires_grad_(False)
    try:
        yield
    finally:
        for m in modules:
            m.requires_grad_(True)


# ---- the agent ---------------------------------------------------------------------------
class Dreamer(AgentBase):
    name = "dreamer"
    Config = DreamerConfig
    trainer_defaults: dict[str, Any] = {"n_envs": 1, "total_steps": 100_000}
    per_episode_logging = False
    recurrent = True  # evaluation passes episode_starts so the latent filter resets per episode

    @classmethod
    def check_spaces(cls, obs_space, action_space) -> None:
        if not is_image_space(obs_space):
            raise EnvError(f"dreamer needs uint8 image observations ([H, W, C] or [C, H, W]), "
                           f"got {obs_space}")
        shape = obs_space.shape
        side, other = (shape[0], shape[1]) if channel_axis(shape) == -1 else (shape[1], shape[2])
        try:
            if side != other:
                raise ValueError("images must be square")
            conv_layers(side)
        except ValueError as exc:
            raise EnvError(f"dreamer cannot encode {side}x{other} images: {exc}") from None
        if not isinstance(action_space, spaces.Box) or len(action_space.shape) != 1:
            raise EnvError(f"dreamer needs a 1-D Box action space (it backpropagates through "
                           f"continuous actions), got {action_space}")
        if not (np.isfinite(action_space.low).all() and np.isfinite(action_space.high).all()):
            raise EnvError(f"dreamer needs finite Box action bounds, got {action_space}")

    def __init__(self, config: DreamerConfig, obs_space, action_space, n_envs: int, seed: int,
                 total_steps: int = 0) -> None:
        self.check_spaces(obs_space, action_space)
        c = self.config = config
        self.obs_space, self.action_space, self.n_envs = obs_space, action_space, n_envs
        self.channels_last = channel_axis(obs_space.shape) == -1
        shape = obs_space.shape
        channels, side = (shape[2], shape[0]) if self.channels_last else (shape[0], shape[1])
        self.box = UnitBox(action_space)
        action_dim = action_space.shape[0]
        self.rng = np.random.default_rng(seed)

        self.encoder = ConvEncoder(channels, side, c.cnn_depth)
        self.rssm = RSSM(action_dim, self.encoder.out_dim, c.deter_size, c.stoch_size, c.hidden_size,
                         c.latent, c.latent_classes, c.latent_unimix)
        features = self.rssm.feature_dim
        self.decoder = ConvDecoder(features, channels, side, c.cnn_depth)
        self.two_hot = TwoHot() if c.two_hot else None
        scalar_out = len(self.two_hot.points) if self.two_hot else 1
        self.reward_head = mlp(features, c.hidden_size, scalar_out)
        self.continue_head = mlp(features, c.hidden_size, 1)
        self.world_model = nn.ModuleDict({"encoder": self.encoder, "rssm": self.rssm,
                                          "decoder": self.decoder, "reward": self.reward_head,
                                          "continue": self.continue_head})
        self.actor = Actor(features, c.hidden_size, action_dim, c.actor_init_std)
        self.critic = mlp(features, c.hidden_size, scalar_out)
        self.critic_slow = mlp(features, c.hidden_size, scalar_out)
        self.critic_slow.load_state_dict(self.critic.state_dict())
        self.critic_slow.requires_grad_(False)
        self.model_optimizer = make_adam(self.world_model, lr=c.model_lr)
        self.actor_optimizer = make_adam(self.actor, lr=c.actor_lr)
        self.critic_optimizer = make_adam(self.critic, lr=c.critic_lr)
        self.critic_slow_params = FlatParameters(self.critic_slow)

        self.replay = SequenceReplay(c.buffer_size, n_envs, obs_space.shape, action_dim, seed + 1)
        self.steps = 0  # env steps observed, all envs together
        self.gradient_steps = 0
        self.pending_steps = 0  # env steps not yet paid for with a gradient step
        self._pretrained = False
        self.next_log = c.log_every
        self._stats: list[dict[str, torch.Tensor]] = []
        self.nan_count = 0  # optimizer steps skipped for a non-finite gradient
        self.nan_streak = 0  # training rounds in a row that skipped one
        self.return_range = torch.zeros(2)  # EMA of the imagined returns' 5th and 95th percentiles
        # the acting filter: latent state, previous (unit) action, episode-start flags
        self._state = self.rssm.initial(n_envs)
        self._prev_action = torch.zeros(n_envs, action_dim)
        self._starts = np.ones(n_envs, dtype=bool)
        self._opening = np.ones(n_envs, dtype=bool)  # replay rows: the next tr.obs opens an episode
        self._eval: tuple[LatentState, torch.Tensor] | None = None

    # ---- acting ---------------------------------------------------------------------
    def images(self, obs) -> torch.Tensor:
        """uint8 [..., H, W, C] or [..., C, H, W] -> uint8 tensor [..., C, H, W]."""
        x = torch.as_tensor(np.asarray(obs))
        return x.movedim(-1, -3) if self.channels_last else x

    @torch.no_grad()
    def filter(self, state: LatentState, prev_action, obs, starts, sample: bool) -> LatentState:
        embed = self.encoder(self.images(obs))
        _, posterior = self.rssm.observe_step(state, prev_action, embed, torch.as_tensor(starts),
                                              sample=sample)
        return posterior

    def act(self, obs, deterministic: bool = False, episode_starts=None) -> np.ndarray:
        """Training acts advance the training filter (reset where the last step ended an
        episode); evaluation acts (deterministic) run their own, reset by `episode_starts`,
        with posterior and policy means."""
        n = len(obs)
        if deterministic:
            if self._eval is None or len(self._eval[1]) != n:
                self._eval = (self.rssm.initial(n), torch.zeros(n, self.box.center.shape[0]))
            starts = np.ones(n, dtype=bool) if episode_starts is None else np.asarray(episode_starts)
            state = self.filter(*self._eval, obs, starts, sample=False)
            with torch.no_grad():
                unit = self.actor(state.features()).mean
            self._eval = (state, unit)
            return self.box.to_env(unit.numpy())
        if self.steps < self.config.learning_starts:  # seed data: no filter needed yet
            unit = torch.as_tensor(self.rng.uniform(-1.0, 1.0, (n, self.box.center.shape[0])),
                                   dtype=torch.float32)
        else:
            self._state = self.filter(self._state, self._prev_action, obs, self._starts, sample=True)
            self._starts = np.zeros(n, dtype=bool)
            with torch.no_grad():
                unit = self.actor(self._state.features()).sample().clamp(-1.0, 1.0)
        self._prev_action = unit
        return self.box.to_env(unit.numpy())

    # ---- experience -----------------------------------------------------------------
    def observe(self, tr: Transition) -> None:
        all_envs = np.arange(self.n_envs)
        if self._opening.any():  # tr.obs is an episode's first frame: it gets its own row
            envs = all_envs[self._opening]
            self.replay.add(envs, np.asarray(tr.obs)[envs], 0.0, 0.0, True, False)
        self.replay.add(all_envs, np.asarray(tr.next_obs), self.box.to_unit(tr.action),
                        tr.reward, False, tr.terminated)
        self._opening = np.asarray(tr.done, dtype=bool).copy()
        self._starts = self._opening.copy()
        self.steps += self.n_envs
        if self.steps > self.config.learning_starts:  # seed-data steps are paid by pretraining
            self.pending_steps += self.n_envs

    # ---- learning -------------------------------------------------------------------
    def update(self) -> dict[str, float] | None:
        c = self.config
        if self.steps < c.learning_starts or not self.replay.can_sample(c.sequence_length):
            return None
        if self.gradient_steps == 0 and not self._pretrained:  # Dreamer-V1: fit the seed data first
            self.pending_steps += c.pretrain_steps * c.train_every
            self._pretrained = True
        if self.pending_steps < c.train_every:
            return None
        log_now = self.steps >= self.next_log
        skipped_before = self.nan_count
        while self.pending_steps >= c.train_every:
            self.pending_steps -= c.train_every
            stats = self.train_step(self.replay.sample(c.batch_size, c.sequence_length))
            self.gradient_steps += 1
            if log_now:
                self._stats.append(stats)
        self.nan_streak = self.nan_streak + 1 if self.nan_count > skipped_before else 0
        if not log_now:
            return None
        self.next_log = (self.steps // c.log_every + 1) * c.log_every
        return self.flush_metrics()

    def train_step(self, batch: dict[str, np.ndarray]) -> dict[str, torch.Tensor]:
        c = self.config
        obs = self.images(batch["obs"])  # [T, B, C, H, W] uint8
        actions = torch.from_numpy(batch["action"])
        rewards = torch.from_numpy(batch["reward"])
        is_first = torch.from_numpy(batch["is_first"])
        continues = 1.0 - torch.from_numpy(batch["is_terminal"]).float()
        length, size = rewards.shape

        # 1. world model: reconstruction, reward and continuation NLL + balanced KL
        embeds = self.encoder(obs.flatten(0, 1)).view(length, size, -1)
        priors, posteriors = self.rssm.observe(embeds, actions, is_first)
        feats = posteriors.features()
        target = obs.float() / 255.0 - 0.5
        recon = self.decoder(feats.flatten(0, 1)).view_as(target)
        recon_loss = 0.5 * (recon - target).pow(2).sum((2, 3, 4)).mean()  # -log N(x; mean, 1) + const
        has_reward = (~is_first).float()  # an episode's first frame was reached by no action
        reward_loss = ((self.scalar_loss(self.reward_head(feats), rewards) * has_reward).sum()
                       / has_reward.sum().clamp(min=1.0))
        continue_loss = (F.binary_cross_entropy_with_logits(self.continue_head(feats).squeeze(-1),
                                                            continues)
                         if c.learn_continuation else torch.zeros(()))
        kl_loss, kl = balanced_kl(posteriors, priors, c.kl_balance, c.free_bits, self.rssm.latent)
        model_loss = recon_loss + reward_loss + continue_loss + c.kl_scale * kl_loss
        self.step(self.model_optimizer, model_loss, c.model_grad_clip)

        # 2.-3. imagine H steps from every posterior state; lambda-returns on the slow critic
        with frozen(self.world_model):
            states, _ = self.rssm.imagine(lambda f: self.actor.sample(self.actor(f)),
                                          detach(flatten(posteriors)), c.imagination_horizon)
            imagined = states.features()  # [H + 1, N, F]
            imagined_rewards = self.scalar(self.reward_head(imagined[1:]))
            if c.learn_continuation:
                discounts = c.gamma * torch.sigmoid(self.continue_head(imagined[1:]).squeeze(-1))
            else:
                discounts = torch.full_like(imagined_rewards, c.gamma)
            values = self.scalar(self.critic_slow(imagined[1:]))
            returns = lambda_returns(imagined_rewards, values, discounts, c.return_lambda)
        scale = self.return_scale(returns.detach()) if c.return_norm else 1.0
        # w_k = prod_{j<k} d_j: the chance the imagined episode is still running at step k
        weights = torch.cumprod(torch.cat([torch.ones_like(discounts[:1]), discounts[:-1]]), 0).detach()

        # 4. actor: dynamics backprop of the weighted returns, plus the entropy bonus
        entropy = self.actor(imagined[:-1].detach()).entropy().sum(-1)
        actor_loss = -(weights * returns).mean() / scale - c.ent_coef * entropy.mean()
        self.step(self.actor_optimizer, actor_loss, c.actor_critic_grad_clip)

        # 5. critic regresses the (stopped) lambda-returns; the slow copy trails it
        critic_loss = (weights * self.scalar_loss(self.critic(imagined[:-1].detach()), returns)).mean()
        self.step(self.critic_optimizer, critic_loss, c.actor_critic_grad_clip)
        polyak_update(self.critic_optimizer.flat, self.critic_slow_params, c.critic_tau)

        stats = {
            "dreamer/kl": kl.mean(),
            "dreamer/kl_loss": kl_loss.detach(),
            "model/reconstruction_loss": recon_loss.detach(),
            "model/reward_loss": reward_loss.detach(),
            "model/continue_loss": continue_loss.detach(),
            "dreamer/actor_loss": actor_loss.detach(),
            "dreamer/critic_loss": critic_loss.detach(),
            "dreamer/actor_entropy": entropy.detach().mean(),
            "dreamer/imagined_return": returns.detach()[0].mean(),
            "dreamer/imagined_reward": imagined_rewards.detach().mean(),
        }
        if c.return_norm:
            stats["dreamer/return_scale"] = torch.as_tensor(float(scale))
        return stats

    def scalar(self, out: torch.Tensor) -> torch.Tensor:
        """A reward or value head's output -> its scalar prediction [...]."""
        return self.two_hot.predict(out) if self.two_hot else out.squeeze(-1)

    def scalar_loss(self, out: torch.Tensor, target: torch.Tensor) -> torch.Tensor:
        """Per-element loss of a reward or value head against (stopped) targets: the two-hot
        cross-entropy, or -log N(target; mean, 1) up to a constant."""
        if self.two_hot:
            return self.two_hot.loss(out, target)
        return 0.5 * (out.squeeze(-1) - target.detach()).pow(2)

    def return_scale(self, returns: torch.Tensor, decay: float = 0.99) -> float:
        """max(1, S), S the EMA of the returns' 95th minus 5th percentile."""
        percentiles = torch.quantile(returns.flatten(), torch.tensor([0.05, 0.95]))
        self.return_range = decay * self.return_range + (1.0 - decay) * percentiles
        return max(1.0, float(self.return_range[1] - self.return_range[0]))

    def step(self, optimizer, loss: torch.Tensor, clip: float) -> None:
        if not optimizer.step_if_finite(loss, clip):
            self.nan_count += 1  # a NaN/inf gradient: skipped and counted (optim/nan_count)

    def flush_metrics(self) -> dict[str, float]:
        metrics = {key: float(torch.stack([s[key] for s in self._stats]).mean()) for key in self._stats[0]}
        self._stats = []
        metrics.update({
            "dreamer/free_bits": self.config.free_bits,
            "dreamer/imagination_H": float(self.config.imagination_horizon),
            "replay/size": float(self.replay.stored.sum()),
            "optim/gradient_steps": float(self.gradient_steps),
        })
        return metrics

    # ---- persistence ----------------------------------------------------------------
    checkpointed = ("world_model", "actor", "critic", "critic_slow",
                    "model_optimizer", "actor_optimizer", "critic_optimizer")

    def optimizers(self) -> dict[str, Any]:
        return {"model_optimizer": self.model_optimizer, "actor_optimizer": self.actor_optimizer,
                "critic_optimizer": self.critic_optimizer}

    def state_dict(self) -> dict[str, Any]:
        state: dict[str, Any] = {name: getattr(self, name).state_dict() for name in self.checkpointed}
        state.update({
            "rng": self.rng.bit_generator.state,
            "steps": self.steps,
            "gradient_steps": self.gradient_steps,
            "pending_steps": self.pending_steps,
            "pretrained": self._pretrained,
            "next_log": self.next_log,
            "nan_count": self.nan_count,
            "return_range": self.return_range.clone(),
            "replay": self.replay.state_dict(self.config.replay_in_checkpoint),
        })
        return state

    def load_state_dict(self, state: Mapping[str, Any]) -> None:
        for name in self.checkpointed:
            getattr(self, name).load_state_dict(state[name])
        self.rng.bit_generator.state = state["rng"]
        self.steps, self.gradient_steps = int(state["steps"]), int(state["gradient_steps"])
        self.pending_steps, self.next_log = int(state["pending_steps"]), int(state["next_log"])
        self._pretrained = bool(state["pretrained"])
        self.nan_count = int(state.get("nan_count", 0))
        if "return_range" in state:
            self.return_range = torch.as_tensor(state["return_range"], dtype=torch.float32).clone()
        self.replay.load_state_dict(state["replay"])
        # a resumed run restarts its envs: every stream opens a new episode
        self._opening = np.ones(self.n_envs, dtype=bool)
        self._starts = np.ones(self.n_envs, dtype=bool)
