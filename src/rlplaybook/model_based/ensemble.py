"""Probabilistic dynamics-and-reward ensemble (Chua et al. 2018, PETS;
docs/model_based.md).

E members, each a Gaussian over the normalized target y = [s' - s, r] given x = [s, a]:
    p_i(y | x) = N(mu_i(x), diag(exp(logvar_i(x))))
    loss_i     = mean over the batch of  (y - mu_i)^2 exp(-logvar_i) + logvar_i     (Gaussian NLL, x2)
    logvar is soft-clamped to [min_logvar, max_logvar] with softplus, and the two learned
    bounds are pulled together by 0.01 (sum max - sum min), so the variance stays bounded
    without a hard clip that would zero the gradient.
Inputs and targets are standardized with the training data's mean and std (refitted at each
fit), so one learning rate suits every state scale. Every layer is one batched matmul over
all members ([E, B, in] @ [E, in, out]): no Python loop over members.

Training: each member sees its own shuffle of the same data; a share `holdout` is kept out
and training stops once no member has improved its held-out loss by 1% for `patience`
epochs, restoring each member's best weights (MBPO's early stopping).

Reported (seed metric keys): model/one_step_loss (held-out MSE of s' in env units, member
mean prediction), model/reward_loss (held-out MSE of r), model/k_step_loss (MSE of s_{t+k}
after k steps rolled forward on the mean prediction with the real actions),
model/ensemble_disagreement (|| Std_i mu_i(x) || over next-state dims, held-out).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

import numpy as np
import torch
from torch import nn

from rlplaybook.core.config import param
from rlplaybook.core.errors import ConfigError

ACTIVATIONS = {"silu": nn.SiLU, "relu": nn.ReLU, "tanh": nn.Tanh, "elu": nn.ELU}


@dataclass
class EnsembleConfig:
    """Fields of the dynamics ensemble, shared by `mpc` and `mbpo`."""

    ensemble_size: int = param(5, "members of the dynamics ensemble (suggested: 5-7 heads)", min=1)
    model_hidden_sizes: tuple[int, ...] = param((200, 200, 200), "hidden widths of each member",
                                                min=1, max=16384)
    model_activation: str = param("relu", "hidden activation of the model (relu, silu: PETS' swish, "
                                  "tanh, elu)")
    model_lr: float = param(1e-3, "Adam learning rate of the model", min=0.0, min_exclusive=True)
    model_weight_decay: float = param(1e-5, "L2 weight decay of the model", min=0.0)
    model_batch_size: int = param(256, "transitions per model gradient step", min=1)
    model_holdout: float = param(0.2, "share of the data held out for early stopping", min=0.0, max=0.5,
                                 min_exclusive=True)
    model_patience: int = param(5, "epochs without a 1% held-out improvement before stopping", min=1)
    model_max_epochs: int = param(100, "epochs per fit at most", min=1)
    model_k_step: int = param(5, "k of the reported k-step roll-forward loss", min=1)

    def check_model(self) -> None:
        if self.model_activation not in ACTIVATIONS:
            from rlplaybook.core.errors import unknown
            raise ConfigError(unknown("value for 'model_activation':", self.model_activation, ACTIVATIONS))


class EnsembleLinear(nn.Module):
    """E independent linear layers applied with one batched matmul: [E, B, in] -> [E, B, out]."""

    def __init__(self, members: int, n_in: int, n_out: int) -> None:
        super().__init__()
        bound = 1.0 / math.sqrt(n_in)  # nn.Linear's default init, per member
        self.weight = nn.Parameter(torch.empty(members, n_in, n_out).uniform_(-bound, bound))
        self.bias = nn.Parameter(torch.empty(members, 1, n_out).uniform_(-bound, bound))

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return torch.baddbmm(self.bias, x, self.weight)


class Normalizer(nn.Module):
    """Fixed mean / std, refitted from data; buffers so they travel with state_dict."""

    def __init__(self, dim: int) -> None:
        super().__init__()
        self.register_buffer("mean", torch.zeros(dim))
        self.register_buffer("std", torch.ones(dim))

    def fit(self, data: torch.Tensor) -> None:
        self.mean.copy_(data.mean(0))
        self.std.copy_(data.std(0).clamp_min(1e-6) if len(data) > 1 else torch.ones_like(self.std))


class ProbabilisticEnsemble(nn.Module):
    """Predicts the Gaussian of [s' - s, r] for every member in one forward pass."""

    def __init__(self, obs_dim: int, action_dim: int, members: int = 5,
                 hidden_sizes: tuple[int, ...] = (200, 200, 200), activation: str = "silu") -> None:
        super().__init__()
        self.obs_dim, self.action_dim, self.members = obs_dim, action_dim, members
        self.out_dim = obs_dim + 1  # state delta and reward
        sizes = (obs_dim + action_dim, *hidden_sizes)
        self.layers = nn.ModuleList(EnsembleLinear(members, a, b) for a, b in zip(sizes[:-1], sizes[1:]))
        self.head = EnsembleLinear(members, sizes[-1], 2 * self.out_dim)
        self.activation = ACTIVATIONS[activation]()
        # PETS' learned log-variance bounds, in normalized target units
        self.max_logvar = nn.Parameter(torch.full((self.out_dim,), 0.5))
        self.min_logvar = nn.Parameter(torch.full((self.out_dim,), -10.0))
        self.input_norm = Normalizer(obs_dim + action_dim)
        self.target_norm = Normalizer(self.out_dim)

    def forward(self, x: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """Normalized inputs [E, B, in] -> normalized (mean, logvar), each [E, B, out]."""
        h = x
        for layer in self.layers:
            h = self.activation(layer(h))
        mean, raw_logvar = self.head(h).chunk(2, dim=-1)
        return mean, self.bound_logvar(raw_logvar)

    def bound_logvar(self, raw: torch.Tensor) -> torch.Tensor:
        """Soft clamp into [min_logvar, max_logvar]: smooth, so the gradient never vanishes."""
        logvar = self.max_logvar - nn.functional.softplus(self.max_logvar - raw)
        return self.min_logvar + nn.functional.softplus(logvar - self.min_logvar)

    def normalize_inputs(self, obs: torch.Tensor, action: torch.Tensor) -> torch.Tensor:
        return (torch.cat([obs, action], -1) - self.input_norm.mean) / self.input_norm.std

    def predict(self, obs: torch.Tensor, action: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        """Env-unit (mean, std) of [s' - s, r] per member. obs/action: [B, .] (every member sees
        the same batch) or [E, B, .] (each member its own)."""
        x = self.normalize_inputs(obs, action)
        if x.dim() == 2:
            x = x.expand(self.members, *x.shape)
        mean, logvar = self(x)
        std = self.target_norm.std
        return mean * std + self.target_norm.mean, (0.5 * logvar).exp() * std

    def step(self, obs: torch.Tensor, action: torch.Tensor, sample: bool,
             generator: torch.Generator | None = None,
             disagreement: bool = False) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor | None]:
        """One model step for [E, B, .] states: (next_obs, reward, disagreement), states and
        rewards with the member axis; disagreement = || Std_i mu_i(s, a) || over the
        next-state dims, [B] (None unless asked for: it costs a reduction per step)."""
        mean, std = self.predict(obs, action)
        sigma = None
        if disagreement:
            sigma = mean[..., : self.obs_dim].std(0).norm(dim=-1) if self.members > 1 else \
                torch.zeros(mean.shape[1])
        if sample:
            mean = mean + std * torch.randn(mean.shape, generator=generator)
        return obs + mean[..., : self.obs_dim], mean[..., self.obs_dim], sigma

    def nll(self, x: torch.Tensor, y: torch.Tensor) -> torch.Tensor:
        """Per-member Gaussian NLL (x2, without the log 2pi constant) on normalized data
        x [E, B, in], y [E, B, out] -> [E]."""
        mean, logvar = self(x)
        return (((mean - y) ** 2) * torch.exp(-logvar) + logvar).mean((1, 2))

    def bound_penalty(self) -> torch.Tensor:
        return 0.01 * (self.max_logvar.sum() - self.min_logvar.sum())


def gaussian_nll(mean: torch.Tensor, logvar: torch.Tensor, y: torch.Tensor) -> torch.Tensor:
    """Reference form of the loss above: -log N(y; mean, exp(logvar)) summed over dims, averaged
    over the batch (with the constant). The tests check `nll` against it."""
    return (0.5 * (((y - mean) ** 2) * torch.exp(-logvar) + logvar + math.log(2 * math.pi))).sum(-1).mean()


# ---- data from replay --------------------------------------------------------------------
def replay_arrays(buffer: Any) -> dict[str, np.ndarray]:
    """The stored transitions of a `buffers.replay.ReplayBuffer`, time-major [T, n_envs, ...]
    in chronological order (the ring unrolled)."""
    rows = buffer.rows if buffer.full else buffer.pos
    order = (np.arange(rows) + buffer.pos) % buffer.rows if buffer.full else np.arange(rows)
    return {"obs": buffer.obs[order], "actions": buffer.actions[order], "rewards": buffer.rewards[order],
            "next_obs": buffer.next_obs[order], "dones": buffer.dones[order]}


def fit_ensemble(model: ProbabilisticEnsemble, optimizer: torch.optim.Optimizer, data: dict[str, np.ndarray],
                 config: EnsembleConfig, rng: np.random.Generator) -> dict[str, float]:
    """Fit on replay `data` (from `replay_arrays`) with held-out early stopping; return the
    model/* metrics measured on the held-out transitions."""
    obs = torch.as_tensor(data["obs"].reshape(-1, model.obs_dim), dtype=torch.float32)
    act = torch.as_tensor(data["actions"].reshape(-1, model.action_dim), dtype=torch.float32)
    nxt = torch.as_tensor(data["next_obs"].reshape(-1, model.obs_dim), dtype=torch.float32)
    rew = torch.as_tensor(data["rewards"].reshape(-1, 1), dtype=torch.float32)
    inputs, targets = torch.cat([obs, act], 1), torch.cat([nxt - obs, rew], 1)
    n = len(inputs)
    perm = torch.from_numpy(rng.permutation(n))
    n_hold = max(1, int(n * config.model_holdout)) if n > 1 else 0
    hold, train = perm[:n_hold], perm[n_hold:]
    model.input_norm.fit(inputs[train])
    model.target_norm.fit(targets[train])
    x_all = (inputs - model.input_norm.mean) / model.input_norm.std
    y_all = (targets - model.target_norm.mean) / model.target_norm.std
    x_hold, y_hold = x_all[hold].expand(model.members, -1, -1), y_all[hold].expand(model.members, -1, -1)
    E, n_train, bs = model.members, len(train), config.model_batch_size

    best = _held_out_mse(model, x_hold, y_hold)
    best_state = {k: v.clone() for k, v in model.state_dict().items()}
    stale, epochs = 0, 0
    while epochs < config.model_max_epochs and stale < config.model_patience:
        epochs += 1
        # each member its own shuffle of the training rows: [E, n_train]
        order = train[torch.from_numpy(np.argsort(rng.random((E, n_train)), axis=1))]
        for start in range(0, n_train, bs):
            idx = order[:, start:start + bs]
            loss = model.nll(x_all[idx], y_all[idx]).sum() + model.bound_penalty()
            optimizer.zero_grad()
            loss.backward()
            optimizer.step()
        score = _held_out_mse(model, x_hold, y_hold)
        improved = (best - score) / best.abs().clamp_min(1e-12) > 0.01
        if improved.any():  # keep each member's best weights (per-member snapshot)
            stale = 0
            state = model.state_dict()
            for key, value in state.items():
                if value.dim() > 0 and value.shape[0] == E and key.startswith(("layers", "head")):
                    best_state[key][improved] = value[improved].detach().clone()
            best = torch.where(improved, score, best)
        else:
            stale += 1
    for key, value in best_state.items():
        if key.startswith(("layers", "head")):
            model.state_dict()[key].copy_(value)
    return {**held_out_metrics(model, inputs[hold], targets[hold]), "model/epochs": float(epochs),
            **({"model/k_step_loss": k_step_loss(model, data, config.model_k_step)} if n > 1 else {})}


@torch.no_grad()
def _held_out_mse(model: ProbabilisticEnsemble, x: torch.Tensor, y: torch.Tensor) -> torch.Tensor:
    mean, _ = model(x)
    return ((mean - y) ** 2).mean((1, 2))


@torch.no_grad()
def held_out_metrics(model: ProbabilisticEnsemble, inputs: torch.Tensor,
                     targets: torch.Tensor) -> dict[str, float]:
    d = model.obs_dim
    mean, _ = model.predict(inputs[:, :d], inputs[:, d:])
    avg = mean.mean(0)
    return {
        "model/one_step_loss": float(((avg[:, :d] - targets[:, :d]) ** 2).mean()),
        "model/reward_loss": float(((avg[:, d] - targets[:, d]) ** 2).mean()),
        "model/ensemble_disagreement": float(mean[..., :d].std(0).norm(dim=-1).mean())
        if model.members > 1 else 0.0,
    }


@torch.no_grad()
def k_step_loss(model: ProbabilisticEnsemble, data: dict[str, np.ndarray], k: int,
                windows: int = 256) -> float:
    """MSE of s_{t+k} predicted by rolling the ensemble's mean forward k steps with the real
    actions, over windows that stay inside one episode (nan when none fits)."""
    dones = data["dones"]  # [T, n_envs]
    T = dones.shape[0]
    if T < k:
        return float("nan")
    # window (t, env) is valid when none of steps t .. t+k-2 ended an episode
    ends = np.cumsum(np.concatenate([np.zeros((1, dones.shape[1])), dones], 0), 0)
    starts = np.arange(T - k + 1)
    valid = (ends[starts + k - 1] - ends[starts]) == 0
    t_idx, e_idx = np.nonzero(valid)
    if len(t_idx) == 0:
        return float("nan")
    pick = np.linspace(0, len(t_idx) - 1, min(windows, len(t_idx))).astype(int)
    t_idx, e_idx = t_idx[pick], e_idx[pick]
    s = torch.as_tensor(data["obs"][t_idx, e_idx], dtype=torch.float32)
    for j in range(k):  # k model steps (short), each batched over windows and members
        a = torch.as_tensor(data["actions"][t_idx + j, e_idx], dtype=torch.float32)
        mean, _ = model.predict(s, a)
        s = s + mean.mean(0)[:, : model.obs_dim]
    real = torch.as_tensor(data["next_obs"][t_idx + k - 1, e_idx], dtype=torch.float32)
    return float(((s - real) ** 2).mean())
