"""Parameter-space noise for policy gradients (Plappert et al. 2018, "Parameter Space Noise
for Exploration": inject noise in the weights, not the actions; docs/exploration.md).

Each rollout is collected by a perturbed copy of the policy, theta~ = theta + sigma eps,
eps ~ N(0, I) on the actor's weights and biases (not the critic, not a Gaussian's log-std), so
exploration is consistent across the states of a rollout instead of dithering per step. The
scale sigma adapts so the perturbed policy stays a set distance delta from the plain one:

    d = sqrt(mean_s ||mu(s) - mu~(s)||^2 / |A|)       Box actions (mean actions)
    d = mean_s KL(pi(.|s) || pi~(.|s))                Discrete actions
    sigma <- sigma * alpha  if d < delta,  else sigma / alpha          (alpha = 1.01)

d is measured on the states of the rollout just collected, right before the update; after it
theta~ is drawn afresh around the updated theta. PPO's ratio then compares the new policy with
the perturbed one that acted (its stored log-probs), which the clipping keeps in range.
Evaluation acts with the plain policy (`deterministic=True` never uses the copy).
"""

from __future__ import annotations

import copy
import math
from typing import Any

import torch

from rlplaybook.core.agent import AgentWrapper, BehaviourPolicyAgent, innermost
from rlplaybook.core.errors import ConfigError
from rlplaybook.nets.distributions import Categorical, DiagGaussian


def adapt_sigma(sigma: float, distance: float, delta: float, alpha: float) -> float:
    """Plappert et al.'s rule: grow sigma while the policies are closer than delta, else shrink."""
    return sigma * alpha if distance < delta else sigma / alpha


def policy_distance(clean, perturbed) -> float:
    """d between two action distributions of the same states (module docstring)."""
    if isinstance(clean, Categorical):
        kl = (clean.probs * (clean.logits - perturbed.logits)).sum(-1)
        return float(kl.mean())
    if isinstance(clean, DiagGaussian):
        return float((clean.mean - perturbed.mean).pow(2).mean().sqrt())
    raise ConfigError(f"param_noise=true supports Discrete and Box actions (allowed), got a "
                      f"{type(clean).__name__} policy")


class ParamNoiseAgent(AgentWrapper):
    def __init__(self, agent: Any, sigma: float, delta: float, alpha: float, seed: int) -> None:
        super().__init__(agent)
        base = innermost(agent)
        if not isinstance(base, BehaviourPolicyAgent):
            raise ConfigError(f"param_noise=true needs a feed-forward PPO policy (allowed: ppo with "
                              f"recurrent=false), got {getattr(base, 'name', type(base).__name__)}")
        net = base.net
        self.base, self.delta, self.alpha = base, float(delta), float(alpha)
        self.sigma = float(sigma)
        self.distance = math.nan
        self.generator = torch.Generator().manual_seed(int(seed))
        self.perturbed = copy.deepcopy(net)
        self.perturbed.act_rng = net.act_rng  # one sampling stream, the checkpointed one
        # PPO's ratio corrects for acting with theta~; A2C's plain gradient would not (refused here)
        base.set_behaviour_policy(self.perturbed)
        # the policy's own layers; a shared trunk also feeds V(s), so then only the head moves
        modules = [net.action_head] if net.shared else [net.actor_encoder, net.action_head]
        noisy = {id(p) for m in modules for name, p in m.named_parameters() if not name.endswith("log_std")}
        self.pairs = [(p, q) for p, q in zip(net.parameters(), self.perturbed.parameters())]
        self.noisy = [id(p) in noisy for p, _ in self.pairs]
        self.resample()

    @torch.no_grad()
    def resample(self) -> None:
        """theta~ = theta + sigma eps on the policy's weights, a copy of theta elsewhere."""
        for (clean, pert), noisy in zip(self.pairs, self.noisy):
            pert.copy_(clean)
            if noisy:
                pert.add_(torch.randn(clean.shape, generator=self.generator), alpha=self.sigma)

    @torch.no_grad()
    def measure(self, obs) -> float:
        obs_t = self.base.net.as_tensors(obs)
        clean, _ = self.base.net.dist_and_value(obs_t)
        perturbed, _ = self.perturbed.dist_and_value(obs_t)
        return policy_distance(clean, perturbed)

    def update(self) -> dict[str, float] | None:
        obs = self.base.rollout_observations()
        if obs is not None:  # the rollout the perturbed policy collected, before theta moves
            self.distance = self.measure(obs)
        metrics = self.agent.update()
        if metrics is None:
            return None
        out = {**metrics, "param_noise/sigma": self.sigma, "param_noise/distance": self.distance}
        self.sigma = adapt_sigma(self.sigma, self.distance, self.delta, self.alpha)
        self.resample()
        return out

    def state_dict(self) -> dict[str, Any]:
        own = {"sigma": self.sigma, "generator": self.generator.get_state(),
               "perturbed": [q.detach().clone() for _, q in self.pairs]}
        return {**super().state_dict(), "param_noise": own}

    def load_state_dict(self, state: dict[str, Any]) -> None:
        super().load_state_dict(state)
        own = state["param_noise"]
        self.sigma = float(own["sigma"])
        self.generator.set_state(own["generator"])
        with torch.no_grad():
            for (_, q), saved in zip(self.pairs, own["perturbed"]):
                q.copy_(saved)
