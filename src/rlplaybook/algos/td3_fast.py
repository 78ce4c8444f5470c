"""TD3's fast backend: `TD3.learn`'s gradient step (twin critics, the delayed actor) as numpy
array operations with hand-derived backward passes, for MLP actors and critics (the reasons
and the building blocks are SAC's: algos/sac_fast.py, algos/numpy_step.py, nets/numpy_mlp.py).
Per batch:

1. a' = clip(mu_target(s') + clip(sigma~ eps, -c, c), -1, 1), eps from torch's generator as the
   autograd backend draws it; y = r + gamma (1 - terminated) min_j Q'_j(s', a'); the twin critics
   regress on y (numpy_step.twin_critic_step).
2. Every policy_delay steps: L_mu = -mean_i Q_1(s_i, mu(s_i)) through the critic just updated,
   mu = tanh(m), so dL/dm = -(1 / B) dQ_1/da (1 - mu^2), back through the actor, Adam.

Results equal the autograd backend's up to float rounding (tests/algos/test_td3_backends.py).
"""

from __future__ import annotations

import numpy as np
import torch
from torch import nn

from rlplaybook.algos.numpy_step import (
    NumpyStep,
    actor_critic_unsupported,
    as_numpy,
    check_written,
    twin_critic_step,
)
from rlplaybook.core.config import takes_fast_backend
from rlplaybook.nets.numpy_mlp import NumpyEnsemble, NumpyLinears

FAST_UNSUPPORTED: frozenset[str] = frozenset()  # every TD3Config field is implemented


def fast_backend_unsupported(agent) -> str | None:
    """Why the fast backend cannot take this TD3 agent's gradient step; None: it can."""
    from rlplaybook.algos.td3 import TD3  # the module that imports this one

    return actor_critic_unsupported(agent, TD3, agent.actor.net, FAST_UNSUPPORTED)


def use_fast_backend(agent) -> bool:
    """The backend choice, made only here (`td3_backend`, core.config.takes_fast_backend)."""
    return takes_fast_backend("td3_backend", agent.config.td3_backend, fast_backend_unsupported(agent))


class NumpyTD3Step(NumpyStep):
    """One TD3 gradient step of an agent `use_fast_backend` chose, in numpy."""

    unsupported = staticmethod(fast_backend_unsupported)

    def _build(self) -> list[nn.Module]:
        agent = self.agent
        activation = agent.actor.net.activation
        self.actor = NumpyLinears(agent.actor.net.linears, activation)
        self.actor_target = NumpyLinears(agent.actor_target.net.linears, activation, grads=False)
        self.critic = NumpyEnsemble(agent.critic.layers, activation)
        self.critic_target = NumpyEnsemble(agent.critic_target.layers, activation, grads=False)
        check_written((agent.actor, agent.actor_optimizer), (agent.critic, agent.critic_optimizer))
        return [agent.actor, agent.actor_target, agent.critic, agent.critic_target]

    def act(self, obs) -> np.ndarray:
        """mu(s), TD3.policy's unit action before exploration noise, without torch's per-op cost."""
        return np.tanh(self.actor.forward(np.asarray(obs, dtype=np.float32))[-1])

    def step(self, batch, update_actor: bool) -> dict:
        """Step 1, and step 2 where `update_actor`; the tensors the metrics are computed from."""
        agent, config = self.agent, self.agent.config
        obs, next_obs = as_numpy(batch.obs), as_numpy(batch.next_obs)
        n = len(batch.weights)

        target_action = np.tanh(self.actor_target.forward(next_obs)[-1])
        noise = torch.randn(target_action.shape).numpy() * config.target_policy_noise
        np.clip(noise, -config.target_noise_clip, config.target_noise_clip, out=noise)
        next_action = np.clip(target_action + noise, -1.0, 1.0)
        next_q = self.critic_target.forward(np.concatenate([next_obs, next_action], axis=1))[-1][..., 0]
        target = as_numpy(batch.rewards) + as_numpy(batch.discounts) * next_q.min(0)
        q, _ = twin_critic_step(agent, self.critic, batch, target)
        out = {"q": torch.from_numpy(q), "target": torch.from_numpy(target), "actor_loss": None}
        if not update_actor:
            return out

        a_outs = self.actor.forward(obs)
        mu = np.tanh(a_outs[-1])
        q_outs = self.critic.forward(np.concatenate([obs, mu], axis=1))
        grad_q = np.zeros_like(q_outs[-1])
        grad_q[0] = -1.0 / n  # max Q_1(s, mu(s))
        d_action = self.critic.input_gradient(q_outs, grad_q)[:, obs.shape[1]:]
        self.actor.backward(a_outs, d_action * (1.0 - mu * mu))
        agent.step_numpy_optimizer(agent.actor_optimizer)
        out["actor_loss"] = torch.tensor(-float(q_outs[-1][0].mean()))
        return out
