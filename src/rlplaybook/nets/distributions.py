"""Action distributions, each with `sample`, `log_prob`, `entropy` and `mode`.

Plain classes over tensors rather than torch.distributions: no argument validation and no
lazy-property machinery on the per-step path. All take a batch: log_prob and entropy return
[B] (summed over action dimensions). `sample(generator)` draws from torch's global RNG, or
from `generator` when given (sampled evaluation, which must leave training's RNG alone).
"""

from __future__ import annotations

import math

import torch
import torch.nn.functional as F

# Large but finite: exp() underflows to exactly 0 while 0 * MASKED_LOGIT stays 0 (with -inf
# the entropy's p log p would be nan).
MASKED_LOGIT = -1e8
LOG_SQRT_2PI = 0.5 * math.log(2.0 * math.pi)
LOG_2 = math.log(2.0)
# atanh is evaluated on actions clamped this far inside the bounds (float32-representable)
TANH_CLAMP = 1.0 - 1e-6
SDE_VARIANCE_EPS = 1e-6  # gSDE: keeps the log-std finite where every feature is 0


class Categorical:
    """Softmax over the last axis of `logits`, optionally restricted by a boolean `mask`
    (True = allowed): masked logits become MASKED_LOGIT, so they are never sampled, and the
    entropy is over the valid actions only."""

    def __init__(self, logits: torch.Tensor, mask: torch.Tensor | None = None):
        if mask is not None:
            logits = logits.masked_fill(~mask, MASKED_LOGIT)
        self.mask = mask
        # normalised log-probs; log_softmax is one fused kernel, ~8x faster than
        # logits - logsumexp on tiny CPU batches
        self.logits = F.log_softmax(logits, dim=-1)

    @property
    def probs(self) -> torch.Tensor:
        return self.logits.exp()

    def sample(self, generator: torch.Generator | None = None) -> torch.Tensor:
        # Gumbel-max in its exponential form: argmax_i p_i / E_i with E_i ~ Exp(1); torch's
        # exponential_ never returns 0, so a masked p_i = 0 can never become 0/0 = nan
        noise = torch.empty_like(self.logits).exponential_(generator=generator)
        return (self.logits.exp() / noise).argmax(-1)

    def log_prob(self, actions: torch.Tensor) -> torch.Tensor:
        return self.logits.gather(-1, actions.long().unsqueeze(-1)).squeeze(-1)

    def entropy(self) -> torch.Tensor:
        p_log_p = self.logits.exp() * self.logits
        if self.mask is not None:
            p_log_p = torch.where(self.mask, p_log_p, 0.0)
        return -p_log_p.sum(-1)

    def mode(self) -> torch.Tensor:
        return self.logits.argmax(-1)


class MultiCategorical(Categorical):
    """Independent categoricals, logits [B, K, n_max] (shorter ones padded with MASKED_LOGIT
    by the head); actions are [B, K], log_prob and entropy sum over the K components."""

    def log_prob(self, actions: torch.Tensor) -> torch.Tensor:
        return super().log_prob(actions).sum(-1)

    def entropy(self) -> torch.Tensor:
        return super().entropy().sum(-1)


class Bernoulli:
    """Independent bits with p = sigmoid(logit), logits [B, n] (MultiBinary actions); actions
    are 0./1. floats, log_prob and entropy sum over the n bits, the mode is logit > 0.

    log pi(a) = a l - softplus(l)          (a = 1: log sigmoid(l); a = 0: log(1 - sigmoid(l)))
    H         = softplus(l) - sigmoid(l) l
    """

    def __init__(self, logits: torch.Tensor):
        self.logits = logits

    @property
    def probs(self) -> torch.Tensor:
        return torch.sigmoid(self.logits)

    def sample(self, generator: torch.Generator | None = None) -> torch.Tensor:
        u = torch.rand(self.logits.shape, generator=generator, dtype=self.logits.dtype,
                       device=self.logits.device)
        return (u < self.probs).to(self.logits.dtype)

    def log_prob(self, actions: torch.Tensor) -> torch.Tensor:
        a = actions.to(self.logits.dtype)
        return (a * self.logits - F.softplus(self.logits)).sum(-1)

    def entropy(self) -> torch.Tensor:
        return (F.softplus(self.logits) - self.probs * self.logits).sum(-1)

    def mode(self) -> torch.Tensor:
        return (self.logits > 0).to(self.logits.dtype)


class DiagGaussian:
    """Independent normals N(mean, exp(log_std)^2); log_std broadcasts (state-independent)."""

    def __init__(self, mean: torch.Tensor, log_std: torch.Tensor):
        self.mean = mean
        self.log_std = log_std
        self.std = log_std.exp()

    def rsample(self, generator: torch.Generator | None = None) -> torch.Tensor:
        """Reparameterised sample: gradients flow into mean and log_std."""
        if generator is None:
            noise = torch.randn_like(self.mean)
        else:
            noise = torch.randn(self.mean.shape, generator=generator, dtype=self.mean.dtype,
                                device=self.mean.device)
        return self.mean + self.std * noise

    def sample(self, generator: torch.Generator | None = None) -> torch.Tensor:
        return self.rsample(generator).detach()

    def log_prob(self, actions: torch.Tensor) -> torch.Tensor:
        z = (actions - self.mean) / self.std
        return (-0.5 * z * z - self.log_std - LOG_SQRT_2PI).sum(-1)

    def entropy(self) -> torch.Tensor:
        per_dim = 0.5 + LOG_SQRT_2PI + self.log_std
        return per_dim.expand_as(self.mean).sum(-1)

    def mode(self) -> torch.Tensor:
        return self.mean


class StateDependentGaussian(DiagGaussian):
    """gSDE (Raffin et al. 2022): a = mu(s) + phi(s)^T W with W ~ N(0, sigma^2) entry-wise and
    held for many steps, so exploration is a smooth function of the state between resamples
    rather than white noise the dynamics average away. For one step the action is Gaussian
    with variance sum_j phi_j(s)^2 sigma_jk^2: log_prob and entropy are DiagGaussian's with
    that per-state std. phi is detached (the features are trained by the mean, not the noise).

    `noise` is W's standard-normal draw [n, features, actions] (the std is applied here, so a
    draw outlives an update of sigma); a batch of any other size than n samples fresh
    per-step noise of the same variance (sampled evaluation on another number of envs)."""

    def __init__(self, mean: torch.Tensor, features: torch.Tensor, log_std: torch.Tensor,
                 noise: torch.Tensor | None):
        self.features, self.std_matrix, self.noise = features.detach(), log_std.exp(), noise
        variance = (self.features * self.features) @ (self.std_matrix * self.std_matrix)
        super().__init__(mean, 0.5 * torch.log(variance + SDE_VARIANCE_EPS))

    def rsample(self, generator: torch.Generator | None = None) -> torch.Tensor:
        if generator is not None or self.noise is None or len(self.noise) != len(self.mean):
            return super().rsample(generator)
        weights = self.noise * self.std_matrix
        return self.mean + torch.bmm(self.features.unsqueeze(1), weights).squeeze(1)


def log_one_minus_tanh_sq(u: torch.Tensor) -> torch.Tensor:
    """log(1 - tanh(u)^2) = 2 (log 2 - u - softplus(-2u)), finite for any u."""
    return 2.0 * (LOG_2 - u - F.softplus(-2.0 * u))


class SquashedGaussian:
    """a = center + scale * tanh(u), u ~ N(mean, std^2): bounded actions, with the log-prob
    corrected for the squashing (Haarnoja et al. 2018,
    appendix "Enforcing Action Bounds").

    log pi(a) = log N(u) - sum log(1 - tanh(u)^2) - sum log(scale)   (change of variables)
    """

    def __init__(
        self,
        mean: torch.Tensor,
        log_std: torch.Tensor,
        center: torch.Tensor,
        scale: torch.Tensor,
    ):
        self.normal = DiagGaussian(mean, log_std)
        self.center = center
        self.scale = scale
        self.log_scale_sum = scale.log().sum()

    def squash(self, u: torch.Tensor) -> torch.Tensor:
        return self.center + self.scale * torch.tanh(u)

    def log_prob_pre_squash(self, u: torch.Tensor) -> torch.Tensor:
        correction = log_one_minus_tanh_sq(u).sum(-1)
        return self.normal.log_prob(u) - correction - self.log_scale_sum

    def rsample_with_log_prob(self) -> tuple[torch.Tensor, torch.Tensor]:
        """(action, log_prob) from one reparameterised draw, exact (no atanh round trip): the
        form SAC wants."""
        u = self.normal.rsample()
        return self.squash(u), self.log_prob_pre_squash(u)

    def rsample(self, generator: torch.Generator | None = None) -> torch.Tensor:
        return self.squash(self.normal.rsample(generator))

    def sample(self, generator: torch.Generator | None = None) -> torch.Tensor:
        return self.rsample(generator).detach()

    def log_prob(self, actions: torch.Tensor) -> torch.Tensor:
        """Log-density of bounded actions, inverting the squash (atanh of a clamped value, so
        actions on the bounds get a large finite density rather than inf)."""
        unit = ((actions - self.center) / self.scale).clamp(-TANH_CLAMP, TANH_CLAMP)
        return self.log_prob_pre_squash(torch.atanh(unit))

    def entropy(self) -> torch.Tensor:
        """No closed form after tanh: a one-sample estimate -log pi(a), a ~ pi (unbiased, and
        differentiable through the reparameterised draw)."""
        return -self.rsample_with_log_prob()[1]

    def mode(self) -> torch.Tensor:
        return self.squash(self.normal.mean)
