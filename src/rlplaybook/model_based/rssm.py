"""Recurrent state-space model (RSSM; Hafner et al. 2019, PlaNet / Dreamer;
docs/dreamer.md).

The latent state s_t = (h_t, z_t) has a deterministic part h (a GRU) and a stochastic part z
(a diagonal Gaussian, Dreamer-V1's choice: reparameterised samples let the actor's gradient
run back through imagined dynamics for continuous actions):

    h_t = GRU(h_{t-1}, [z_{t-1}, a_{t-1}])                    deterministic path
    prior      p(z_t | h_t)      = N(mu_p(h_t), sigma_p(h_t))   what the model imagines
    posterior  q(z_t | h_t, x_t) = N(mu_q(h_t, e_t), sigma_q(.)) e_t = encoder(image x_t)

The world-model loss (seed L_wm) per step is

    -log p(x_t | s_t) - log p(r_t | s_t) - log p(c_t | s_t) + beta KL_balanced

with KL balancing (Hafner et al. 2021, DreamerV2) and free bits, each KL term clamped below
at `free_bits` nats per step so the posterior is not pressed onto the prior (collapse):

    KL_balanced = alpha max(free, KL(sg(q) || p)) + (1 - alpha) max(free, KL(q || sg(p)))

alpha > 1/2 trains the prior towards the posterior faster than the posterior is regularised
towards the prior. Tensors are time-major: [T, B, ...].

`latent="discrete"` (DreamerV2, Hafner et al. 2021): z is `stoch` one-hot vectors of
`classes` categories each (32 x 32 in the paper), sampled with straight-through gradients
(z = onehot + p - sg(p)) from probabilities mixed with `unimix` of the uniform (DreamerV3's
1%: no category's probability reaches 0, so the KL stays finite); the KL is the sum of the
per-group categorical KLs. A state keeps its distribution's parameters in `stats`: [mean,
std] for the Gaussian, the (mixed) log-probabilities for the categorical.
"""

from __future__ import annotations

from typing import NamedTuple

import numpy as np
import torch
from torch import nn
from torch.distributions import Normal, kl_divergence
from torch.nn import functional as F

MIN_STD = 0.1  # Dreamer-V1: a floor on latent std keeps the KL finite and the samples noisy
IMAGE_BASE = 4  # the conv stack halves the side down to 4 x 4


class LatentState(NamedTuple):
    """s = (h, z); `stats` parameterise the distribution z was drawn from (GaussianLatent:
    [mean, std]; CategoricalLatent: log-probabilities)."""

    deter: torch.Tensor  # h [..., deter]
    stoch: torch.Tensor  # z [..., stoch features]
    stats: torch.Tensor

    def features(self) -> torch.Tensor:
        return torch.cat([self.deter, self.stoch], -1)


class GaussianLatent:
    """z ~ N(mean, std), std = softplus(raw) + MIN_STD; reparameterised samples."""

    def __init__(self, size: int) -> None:
        self.size, self.raw_dim, self.feature_dim = size, 2 * size, size

    def initial(self, batch: int) -> tuple[torch.Tensor, torch.Tensor]:
        zeros = torch.zeros(batch, self.size)
        return zeros, torch.cat([zeros, torch.ones_like(zeros)], -1)

    def stats(self, raw: torch.Tensor) -> torch.Tensor:
        mean, std = gaussian(raw)
        return torch.cat([mean, std], -1)

    def sample(self, stats: torch.Tensor, sample: bool) -> torch.Tensor:
        mean, std = stats.chunk(2, -1)
        return mean + std * torch.randn_like(std) if sample else mean

    def kl(self, q: torch.Tensor, p: torch.Tensor) -> torch.Tensor:
        return gaussian_kl(*q.chunk(2, -1), *p.chunk(2, -1))


class CategoricalLatent:
    """z = `groups` one-hot vectors of `classes`; straight-through samples, `unimix` of the
    uniform mixed into every group's probabilities."""

    def __init__(self, groups: int, classes: int, unimix: float) -> None:
        self.groups, self.classes, self.unimix = groups, classes, unimix
        self.raw_dim = self.feature_dim = groups * classes

    def initial(self, batch: int) -> tuple[torch.Tensor, torch.Tensor]:
        uniform = torch.full((batch, self.raw_dim), -float(np.log(self.classes)))
        return torch.zeros(batch, self.raw_dim), uniform

    def stats(self, raw: torch.Tensor) -> torch.Tensor:
        probs = torch.softmax(raw.unflatten(-1, (self.groups, self.classes)), -1)
        probs = (1.0 - self.unimix) * probs + self.unimix / self.classes
        return probs.log().flatten(-2)

    def sample(self, stats: torch.Tensor, sample: bool) -> torch.Tensor:
        log_probs = stats.unflatten(-1, (self.groups, self.classes))
        probs = log_probs.exp()
        if sample:
            index = torch.multinomial(probs.reshape(-1, self.classes), 1).view(probs.shape[:-1])
        else:
            index = probs.argmax(-1)
        one_hot = F.one_hot(index, self.classes).to(probs.dtype)
        return (one_hot + probs - probs.detach()).flatten(-2)  # straight-through gradient

    def kl(self, q: torch.Tensor, p: torch.Tensor) -> torch.Tensor:
        """Sum over groups of KL(q_g || p_g) from log-probabilities."""
        return (q.exp() * (q - p)).sum(-1)


def conv_layers(side: int) -> int:
    """Number of stride-2 convolutions from `side` down to 4 (side must be 4 * 2^k, k >= 1)."""
    layers = 0
    while side > IMAGE_BASE and side % 2 == 0:
        side //= 2
        layers += 1
    if side != IMAGE_BASE or layers == 0:
        raise ValueError("image side must be 4 * 2^k pixels with k >= 1 (8, 16, 32, 64, ...)")
    return layers


class ConvEncoder(nn.Module):
    """[N, C, S, S] uint8 -> [N, embed]: 4x4 stride-2 convs (depth, 2 depth, ...), ELU."""

    def __init__(self, channels: int, side: int, depth: int) -> None:
        super().__init__()
        layers: list[nn.Module] = []
        in_ch = channels
        for i in range(conv_layers(side)):
            out_ch = depth * 2**i
            layers += [nn.Conv2d(in_ch, out_ch, 4, 2, 1), nn.ELU()]
            in_ch = out_ch
        self.net = nn.Sequential(*layers, nn.Flatten())
        self.out_dim = in_ch * IMAGE_BASE * IMAGE_BASE

    def forward(self, images: torch.Tensor) -> torch.Tensor:
        return self.net(images.float() / 255.0 - 0.5)


class ConvDecoder(nn.Module):
    """[N, features] -> [N, C, S, S]: the mean of a unit-variance Gaussian over pixels
    scaled to [-0.5, 0.5] (the encoder's input scale)."""

    def __init__(self, features: int, channels: int, side: int, depth: int) -> None:
        super().__init__()
        n = conv_layers(side)
        self.top = depth * 2 ** (n - 1)
        self.linear = nn.Linear(features, self.top * IMAGE_BASE * IMAGE_BASE)
        layers: list[nn.Module] = []
        in_ch = self.top
        for i in range(n - 1, -1, -1):
            out_ch = channels if i == 0 else depth * 2 ** (i - 1)
            layers.append(nn.ConvTranspose2d(in_ch, out_ch, 4, 2, 1))
            if i > 0:
                layers.append(nn.ELU())
            in_ch = out_ch
        self.net = nn.Sequential(*layers)

    def forward(self, features: torch.Tensor) -> torch.Tensor:
        x = self.linear(features).view(-1, self.top, IMAGE_BASE, IMAGE_BASE)
        return self.net(x)


def mlp(in_dim: int, hidden: int, out_dim: int, layers: int = 2) -> nn.Sequential:
    mods: list[nn.Module] = []
    for _ in range(layers):
        mods += [nn.Linear(in_dim, hidden), nn.ELU()]
        in_dim = hidden
    mods.append(nn.Linear(in_dim, out_dim))
    return nn.Sequential(*mods)


def gaussian(raw: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    mean, raw_std = raw.chunk(2, -1)
    return mean, F.softplus(raw_std) + MIN_STD


class RSSM(nn.Module):
    def __init__(self, action_dim: int, embed_dim: int, deter: int, stoch: int, hidden: int,
                 latent: str = "gaussian", classes: int = 32, unimix: float = 0.01) -> None:
        super().__init__()
        self.latent: GaussianLatent | CategoricalLatent = (
            GaussianLatent(stoch) if latent == "gaussian" else CategoricalLatent(stoch, classes, unimix))
        self.deter_dim, self.stoch_dim = deter, self.latent.feature_dim
        self.input = nn.Sequential(nn.Linear(self.stoch_dim + action_dim, hidden), nn.ELU())
        self.gru = nn.GRUCell(hidden, deter)
        raw = self.latent.raw_dim
        self.prior_net = nn.Sequential(nn.Linear(deter, hidden), nn.ELU(), nn.Linear(hidden, raw))
        self.posterior_net = nn.Sequential(
            nn.Linear(deter + embed_dim, hidden), nn.ELU(), nn.Linear(hidden, raw))

    @property
    def feature_dim(self) -> int:
        return self.deter_dim + self.stoch_dim

    def initial(self, batch: int) -> LatentState:
        stoch, stats = self.latent.initial(batch)
        return LatentState(torch.zeros(batch, self.deter_dim), stoch, stats)

    def imagine_step(self, state: LatentState, action: torch.Tensor, sample: bool = True) -> LatentState:
        """Prior step: h' = GRU(h, [z, a]), z' ~ p(z' | h')."""
        deter = self.gru(self.input(torch.cat([state.stoch, action], -1)), state.deter)
        stats = self.latent.stats(self.prior_net(deter))
        return LatentState(deter, self.latent.sample(stats, sample), stats)

    def observe_step(self, state: LatentState, action: torch.Tensor, embed: torch.Tensor,
                     is_first: torch.Tensor, sample: bool = True) -> tuple[LatentState, LatentState]:
        """Filter one step -> (prior, posterior). Where `is_first` the episode began at this
        frame: the previous state and action belong to another episode and are zeroed."""
        keep = (1.0 - is_first.float()).unsqueeze(-1)
        state = LatentState(state.deter * keep, state.stoch * keep, state.stats)
        prior = self.imagine_step(state, action * keep, sample)
        stats = self.latent.stats(self.posterior_net(torch.cat([prior.deter, embed], -1)))
        return prior, LatentState(prior.deter, self.latent.sample(stats, sample), stats)

    def observe(self, embeds: torch.Tensor, actions: torch.Tensor, is_first: torch.Tensor,
                state: LatentState | None = None) -> tuple[LatentState, LatentState]:
        """Filter a sequence: embeds [T, B, E], actions [T, B, A] (a_{t-1}, the action that led
        to frame t), is_first [T, B] -> (priors, posteriors) stacked to [T, B, ...]."""
        state = self.initial(embeds.shape[1]) if state is None else state
        priors, posteriors = [], []
        for t in range(embeds.shape[0]):  # a recurrence: each step needs the last one
            prior, state = self.observe_step(state, actions[t], embeds[t], is_first[t])
            priors.append(prior)
            posteriors.append(state)
        return stack(priors), stack(posteriors)

    def imagine(self, policy, start: LatentState, horizon: int) -> tuple[LatentState, torch.Tensor]:
        """Roll the prior forward `horizon` steps from `start` [N, ...] with a ~ policy(features)
        -> (states [H+1, N, ...] including the start, actions [H, N, A])."""
        states, actions = [start], []
        state = start
        for _ in range(horizon):
            action = policy(state.features())
            state = self.imagine_step(state, action)
            states.append(state)
            actions.append(action)
        return stack(states), torch.stack(actions)


# ---- symlog and two-hot (DreamerV3, Hafner et al. 2023) ------------------------------------
def symlog(x: torch.Tensor) -> torch.Tensor:
    return torch.sign(x) * torch.log1p(x.abs())


def symexp(x: torch.Tensor) -> torch.Tensor:
    return torch.sign(x) * torch.expm1(x.abs())


class TwoHot:
    """A scalar head as a categorical over `bins` fixed points evenly spaced in symlog space
    ([-20, 20]: |x| up to ~5e8): the prediction is symexp(E[bin]), the loss the cross-entropy
    against the two-hot code of symlog(target), which puts weight on the two neighbouring
    bins in proportion to closeness. Large and small returns train the head alike, whatever
    the reward scale."""

    def __init__(self, bins: int = 255, low: float = -20.0, high: float = 20.0) -> None:
        self.points = torch.linspace(low, high, bins)

    def predict(self, logits: torch.Tensor) -> torch.Tensor:
        return symexp((torch.softmax(logits, -1) * self.points).sum(-1))

    def encode(self, target: torch.Tensor) -> torch.Tensor:
        """target [...] -> two-hot weights [..., bins] of symlog(target)."""
        y = symlog(target).clamp(float(self.points[0]), float(self.points[-1]))
        upper = torch.searchsorted(self.points, y.contiguous()).clamp(1, len(self.points) - 1)
        lower = upper - 1
        span = self.points[upper] - self.points[lower]
        w_upper = ((y - self.points[lower]) / span).clamp(0.0, 1.0)
        code = torch.zeros(*y.shape, len(self.points))
        code.scatter_(-1, lower.unsqueeze(-1), (1.0 - w_upper).unsqueeze(-1))
        code.scatter_add_(-1, upper.unsqueeze(-1), w_upper.unsqueeze(-1))
        return code

    def loss(self, logits: torch.Tensor, target: torch.Tensor) -> torch.Tensor:
        """Cross-entropy per element, [...]."""
        return -(self.encode(target.detach()) * torch.log_softmax(logits, -1)).sum(-1)


def stack(states: list[LatentState]) -> LatentState:
    return LatentState(*(torch.stack(parts) for parts in zip(*states)))


def flatten(state: LatentState) -> LatentState:
    """[T, B, ...] -> [T * B, ...]."""
    return LatentState(*(part.reshape(-1, part.shape[-1]) for part in state))


def detach(state: LatentState) -> LatentState:
    return LatentState(*(part.detach() for part in state))


def gaussian_kl(post_mean, post_std, prior_mean, prior_std) -> torch.Tensor:
    """KL(q || p) of diagonal Gaussians, summed over the latent dimensions."""
    return kl_divergence(Normal(post_mean, post_std), Normal(prior_mean, prior_std)).sum(-1)


def balanced_kl(posterior: LatentState, prior: LatentState, balance: float, free_bits: float,
                latent: GaussianLatent | CategoricalLatent | None = None
                ) -> tuple[torch.Tensor, torch.Tensor]:
    """-> (loss, raw KL(q || p) per step). The loss follows the module docstring: weight
    `balance` on the term that moves only the prior, 1 - balance on the one that moves only
    the posterior, each clamped below at `free_bits` nats (no gradient under the floor)."""
    latent = latent or GaussianLatent(posterior.stoch.shape[-1])
    q, p = posterior.stats, prior.stats
    train_prior = latent.kl(q.detach(), p)
    train_posterior = latent.kl(q, p.detach())
    loss = (balance * train_prior.clamp(min=free_bits)
            + (1.0 - balance) * train_posterior.clamp(min=free_bits))
    return loss.mean(), train_prior.detach()
