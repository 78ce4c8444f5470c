"""A KL trust region to the behaviour policy for the offline actor-critics (`behaviour_kl`,
IQL and CQL): the constrained actor objective

    min_pi  L_actor(pi)   subject to   E_s[KL(pi(.|s) || pi_beta(.|s))] <= epsilon

as its Lagrangian L_actor + lambda (KL - epsilon), lambda >= 0, the multiplier stepped by
safe/'s `LagrangeMultiplier` (projected gradient ascent on the measured violation KL -
epsilon), so the penalty is as strong as holding the budget needs and no stronger.

pi_beta is fitted by maximum likelihood on the batches the learner is handed during its
first `behaviour_bc_steps` gradient steps (the penalty is off meanwhile: a KL to a
half-fitted pi_beta would pull the actor towards the wrong thing), then frozen. It is a
fresh network of the actor's own family (IQL: a Gaussian with a state-independent std;
CQL: SAC's tanh-squashed Gaussian), so the KL has a closed form: for CQL the squash is the
same bijection for both, and a KL is invariant under a common invertible map, so it equals
the KL of the two pre-squash Gaussians. That is exact where a sampled
E_{a~pi}[log pi - log pi_beta] has variance, and the multiplier steps on its value.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

import torch
from torch import nn

from rlplaybook.algos.off_policy import make_adam
from rlplaybook.core.config import param
from rlplaybook.safe.lagrange import LagrangeMultiplier

# (actor, states) -> (mean, log_std) of the actor's Gaussian (pre-squash for CQL)
GaussianOf = Callable[[nn.Module, torch.Tensor], tuple[torch.Tensor, torch.Tensor]]
# (actor, states, dataset actions) -> log pi(a|s)
LogLikelihood = Callable[[nn.Module, torch.Tensor, torch.Tensor], torch.Tensor]


@dataclass
class BehaviourKLConfig:
    """The fields of the learners that take the trust region (IQL, CQL); the others (bc,
    td3bc: deterministic actors, for which KL(pi || pi_beta) is infinite; mopo, morel) do not
    list them, and `--set behaviour_kl=...` there is an unknown key."""

    behaviour_kl: float = param(
        0.0, "budget epsilon (nats) on KL(pi || pi_beta), held by a Lagrange multiplier (0: off)", min=0.0
    )
    behaviour_kl_lr: float = param(
        0.1, "multiplier step size per gradient step: lambda += lr (KL - epsilon)", min=0.0,
        min_exclusive=True,
    )
    behaviour_bc_steps: int = param(5_000, "first gradient steps, fitting pi_beta by max likelihood", min=1)
    behaviour_bc_lr: float = param(1e-3, "Adam rate of pi_beta's fit", min=0.0, min_exclusive=True)


def gaussian_kl(
    mean: torch.Tensor, log_std: torch.Tensor, mean_b: torch.Tensor, log_std_b: torch.Tensor
) -> torch.Tensor:
    """KL(N(mean, std^2) || N(mean_b, std_b^2)) of diagonal Gaussians, per row."""
    var, var_b = (2.0 * log_std).exp(), (2.0 * log_std_b).exp()
    per_dim = log_std_b - log_std + (var + (mean - mean_b).pow(2)) / (2.0 * var_b) - 0.5
    return per_dim.sum(-1)


class BehaviourKL:
    """pi_beta, its optimizer, the multiplier and the fitting step count: checkpointed as one
    entry of the agent's state (its name, `behaviour`, keeps --init-from from copying a
    dataset's pi_beta into another run)."""

    def __init__(
        self, config: Any, pi_beta: nn.Module, gaussian: GaussianOf, log_likelihood: LogLikelihood
    ) -> None:
        self.epsilon, self.bc_steps = float(config.behaviour_kl), int(config.behaviour_bc_steps)
        self.pi_beta, self.gaussian, self.log_likelihood = pi_beta, gaussian, log_likelihood
        self.optimizer = make_adam(pi_beta, lr=config.behaviour_bc_lr)
        self.multiplier = LagrangeMultiplier(self.epsilon, config.behaviour_kl_lr)
        self.steps = 0  # pi_beta fitting steps taken

    @property
    def fitting(self) -> bool:
        return self.steps < self.bc_steps

    def fit(self, obs: torch.Tensor, actions: torch.Tensor, step: Callable[[Any, torch.Tensor], None]):
        """One maximum-likelihood step of pi_beta on a batch (step: the agent's
        step_optimizer, so a non-finite loss is skipped and counted like any other)."""
        loss = -self.log_likelihood(self.pi_beta, obs, actions).mean()
        step(self.optimizer, loss)
        self.steps += 1
        if not self.fitting:
            self.pi_beta.requires_grad_(False)
        return {"offline/behaviour_bc_loss": loss.detach()}

    def penalty(self, mean: torch.Tensor, log_std: torch.Tensor, obs: torch.Tensor):
        """lambda (KL - epsilon) for the actor loss, given the actor's Gaussian on `obs`, and
        the multiplier's step from this batch's KL (after the penalty used the old lambda)."""
        with torch.no_grad():
            mean_b, log_std_b = self.gaussian(self.pi_beta, obs)
        kl = gaussian_kl(mean, log_std, mean_b, log_std_b).mean()
        lam, value = self.multiplier.value, float(kl.detach())
        if math.isfinite(value):  # the actor step is skipped then too; lambda must not turn NaN
            self.multiplier.update([value])
        stats = {
            "offline/behaviour_kl": kl.detach(),
            "offline/behaviour_kl_multiplier": torch.tensor(self.multiplier.value),
        }
        return lam * (kl - self.epsilon), stats

    def state_dict(self) -> dict[str, Any]:
        return {
            "pi_beta": self.pi_beta.state_dict(),
            "optimizer": self.optimizer.state_dict(),
            "multiplier": self.multiplier.state_dict(),
            "steps": self.steps,
        }

    def load_state_dict(self, state: dict[str, Any]) -> None:
        self.pi_beta.load_state_dict(state["pi_beta"])
        self.optimizer.load_state_dict(state["optimizer"])
        self.multiplier.load_state_dict(state["multiplier"])
        self.steps = int(state["steps"])
        self.pi_beta.requires_grad_(self.fitting)


def behaviour_step(agent: Any, obs: torch.Tensor, actions: torch.Tensor) -> dict[str, torch.Tensor]:
    """The fitting step of a learner's pi_beta while it is fitted (nothing when off or frozen)."""
    b = agent.behaviour
    if b is None or not b.fitting:
        return {}
    return b.fit(obs, actions, agent.step_optimizer)


def behaviour_penalty(agent: Any, mean: torch.Tensor, log_std: torch.Tensor, obs: torch.Tensor):
    """(actor loss term, stats): zero while pi_beta is off or still being fitted."""
    b = agent.behaviour
    if b is None or b.fitting:
        return torch.zeros(()), {}
    return b.penalty(mean, log_std, obs)
