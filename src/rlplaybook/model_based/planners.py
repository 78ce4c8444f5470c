"""Shooting planners over action sequences (Chua et al. 2018; Williams et al. 2017
for MPPI; docs/model_based.md): CEM, MPPI and random shooting, batched over B states and N candidates.

Every planner maximizes J(a_{0:H-1}) given by a score function that takes candidates
[B, N, H, A] in the unit box [-1, 1] and returns scores [B, N] (the MPC agent's score rolls
the ensemble forward: sum_k gamma^k (r_hat - beta ||sigma||) + gamma^H V(s_H)).

CEM, L iterations from N(mu, diag(sigma^2)):
    sample N sequences, score them, keep the top M (elites);
    mu = mean(elites), sigma^2 = var(elites) + jitter          (per time step and action dim)
  or, with update=weighted (seed's weighted CEM), over all N with R~ the standardized scores:
    w_i = softmax(eta R~_i),  mu = sum_i w_i a_i,  sigma^2 = sum_i w_i (a_i - mu)^2 + jitter
MPPI (Williams et al. 2017): w_i = softmax((R_i - max R) / lambda), mu = sum_i w_i a_i, sigma fixed.
Random shooting: N uniform sequences, the best one.

MPC executes the first action and warm-starts the next step's mean with the plan shifted one
step (the last step repeats the init mean 0). Smoothing draws time-correlated noise
eps_k = rho eps_{k-1} + sqrt(1 - rho^2) z_k (one [H, H] matmul), so sequences do not jitter.
A time budget stops between iterations and returns the best sequence scored so far.
"""

from __future__ import annotations

import time
from collections.abc import Callable
from dataclasses import dataclass
from typing import Literal

import torch

from rlplaybook.core.config import param
from rlplaybook.core.errors import ConfigError

ScoreFn = Callable[[torch.Tensor], torch.Tensor]


@dataclass
class PlannerConfig:
    """Planner fields (seed's MPC starter settings: H 10-15, N 512, M 64, L 3)."""

    planner: Literal["cem", "mppi", "random"] = param("cem", "action-sequence optimizer")
    horizon: int = param(15, "planning horizon H (steps)", min=1)
    population: int = param(512, "candidate sequences per iteration N", min=1)
    elites: int = param(64, "elites M kept by CEM (suggested: 10-20% of N)", min=1)
    iterations: int = param(3, "planner iterations L per real step", min=1)
    init_std: float = param(0.5, "initial std of the search distribution (unit action box)",
                            min=0.0, min_exclusive=True)
    cov_jitter: float = param(1e-3, "variance added to the refitted CEM distribution (epsilon I)", min=0.0)
    cem_update: Literal["elites", "weighted"] = param("elites", "CEM refit: top-M elites or softmax weights")
    cem_temperature: float = param(1.0, "eta of the weighted CEM update", min=0.0, min_exclusive=True)
    mppi_lambda: float = param(1.0, "MPPI temperature lambda (in units of the score std)", min=0.0,
                               min_exclusive=True)
    smoothing: float = param(0.0, "time correlation rho of the sampled noise (0: white)", min=0.0, max=0.99)
    time_budget_ms: float = param(0.0, "per-step planning budget; over it, the best-so-far (0: off)", min=0.0)

    def check_planner(self) -> None:
        if self.planner == "cem" and self.elites > self.population:
            raise ConfigError(f"elites {self.elites} exceeds population {self.population}; "
                              f"allowed: 1 <= elites <= population")


class Planner:
    """Holds the warm-started mean [B, H, A] between real steps."""

    def __init__(self, config: PlannerConfig, action_dim: int, generator: torch.Generator) -> None:
        config.check_planner()
        self.config, self.action_dim, self.generator = config, action_dim, generator
        self.mean: torch.Tensor | None = None
        H, rho = config.horizon, config.smoothing
        # eps = C z with C lower-triangular: the AR(1) filter above in one matmul over time
        k = torch.arange(H)
        lag = (k[:, None] - k[None, :]).clamp_min(0).float()
        C = torch.where(k[:, None] >= k[None, :], rho ** lag, torch.zeros(()))
        C[:, 1:] *= (1 - rho ** 2) ** 0.5
        self.noise_filter = C  # row 0 keeps z_0 unscaled: every step has unit variance

    def reset(self, which: torch.Tensor | None = None) -> None:
        """Forget the warm start (for the envs in boolean mask `which`, or all)."""
        if self.mean is None or which is None:
            self.mean = None
        else:
            self.mean[which] = 0.0

    def noise(self, B: int, N: int) -> torch.Tensor:
        c = self.config
        z = torch.randn((B, N, c.horizon, self.action_dim), generator=self.generator)
        return z if c.smoothing == 0 else torch.einsum("hk,bnka->bnha", self.noise_filter, z)

    @torch.no_grad()
    def plan(self, score: ScoreFn, batch: int) -> tuple[torch.Tensor, dict[str, torch.Tensor]]:
        """First actions [B, A] (unit box) and info: plan_value [B] (predicted return of the
        executed plan's distribution), iterations run, fallback (budget hit)."""
        c = self.config
        H, A = c.horizon, self.action_dim
        if self.mean is None or self.mean.shape[0] != batch:
            self.mean = torch.zeros(batch, H, A)
        mean, std = self.mean, torch.full((batch, H, A), c.init_std)
        best_seq, best_score = mean.clone(), torch.full((batch,), -torch.inf)
        start = time.perf_counter()
        budget = c.time_budget_ms / 1000.0
        plan_value = torch.zeros(batch)
        fallback, it = False, 0
        for it in range(1, c.iterations + 1):
            if c.planner == "random":
                cand = torch.rand((batch, c.population, H, A), generator=self.generator) * 2 - 1
            else:
                cand = (mean[:, None] + std[:, None] * self.noise(batch, c.population)).clamp(-1, 1)
            scores = score(cand)  # [B, N]
            top = scores.max(1)
            better = top.values > best_score
            best_score = torch.where(better, top.values, best_score)
            best_seq[better] = cand[better, top.indices[better]]
            if c.planner == "random":
                mean, plan_value = best_seq.clone(), best_score.clone()
            elif c.planner == "mppi":
                weights = self.mppi_weights(scores)
                mean = torch.einsum("bn,bnha->bha", weights, cand)
                plan_value = (weights * scores).sum(1)
            elif c.cem_update == "weighted":
                z = (scores - scores.mean(1, keepdim=True)) / scores.std(1, keepdim=True).clamp_min(1e-8)
                weights = torch.softmax(c.cem_temperature * z, 1)
                mean = torch.einsum("bn,bnha->bha", weights, cand)
                var = torch.einsum("bn,bnha->bha", weights, (cand - mean[:, None]) ** 2)
                std = (var + c.cov_jitter).sqrt()
                plan_value = (weights * scores).sum(1)
            else:
                elite_scores, idx = scores.topk(c.elites, dim=1)
                elites = torch.gather(cand, 1, idx[:, :, None, None].expand(-1, -1, H, A))
                mean = elites.mean(1)
                std = (elites.var(1, unbiased=False) + c.cov_jitter).sqrt()
                plan_value = elite_scores.mean(1)
            if budget > 0 and time.perf_counter() - start > budget and it < c.iterations:
                fallback = True
                break
        if fallback:
            mean, plan_value = best_seq, best_score
        # warm start: the plan shifted one step, the new last step at the init mean
        self.mean = torch.cat([mean[:, 1:], torch.zeros(batch, 1, A)], 1)
        return mean[:, 0], {"plan_value": plan_value, "iterations": torch.tensor(it),
                            "fallback": torch.tensor(fallback), "plan": mean}

    def mppi_weights(self, scores: torch.Tensor) -> torch.Tensor:
        # lambda in units of the scores' spread, so one value works across reward scales
        scale = scores.std(1, keepdim=True).clamp_min(1e-8) * self.config.mppi_lambda
        return torch.softmax((scores - scores.max(1, keepdim=True).values) / scale, 1)
