"""SAC's fast backend: `SAC.learn`'s gradient step (twin critics, actor, temperature) as numpy
array operations with hand-derived backward passes, for MLP actors and critics.

A SAC step with 64x64 networks dispatches about 300 torch ops (three forward passes, three
backward passes, three optimizer steps), each costing several microseconds of dispatch and
autograd bookkeeping around little arithmetic; as numpy operations the same step takes a
fraction of that (docs/off_policy.md, "Speed"). Per batch (s, a, r, gamma (1 - terminated), s', w):

1. Critics. a' = tanh(u'), u' = mu(s') + sigma(s') eps' and its log-prob (the change of
   variables of nets/distributions.SquashedGaussian), y = r + gamma (1 - d) [min_j Q'_j(s', a')
   - alpha log pi(a'|s')]; L_Q = sum_j mean_i w_i (Q_j(s_i, a_i) - y_i)^2, so dL/dQ_j = 2 w (Q_j - y) / B,
   back through each critic's layers (one batched matmul for both), then Adam.
2. Actor, through the critics just updated: L_pi = mean_i alpha log pi(a_i|s_i) - min_j Q_j(s_i, a_i),
   a = tanh(u), u = mu + sigma eps. With z = (u - mu) / sigma = eps, log pi = sum_k (-z^2/2 - log sigma
   - log sqrt(2 pi)) - sum_k log(1 - tanh(u)^2), so
       d log pi / du = 2 tanh(u),   d log pi / d log sigma (direct) = -1,
       dQ / du = dQ/da (1 - tanh(u)^2)   (dQ/da: back through the smaller critic to its input),
       dL/dmu = G,  dL/dlog sigma = G sigma eps - alpha / B,  G = (alpha / B) 2 tanh(u) - (1 / B) dQ/du,
   then through the smooth log-std squash, the head and the trunk, then Adam.
3. Temperature: dL/dlog alpha = -alpha mean(log pi + H_target), Adam, clamp.

The noise eps', eps is drawn from torch's generator in the autograd backend's order, the
parameters, gradients and Adam moments are numpy views of the flat tensors the autograd backend
uses (nets/flat.py), so checkpoints, target updates and resumes are shared and either backend
can take any step. Results equal autograd's up to float rounding
(tests/algos/test_sac_backends.py).

What it covers is said in one place, `fast_backend_unsupported`; `use_fast_backend` makes the
choice (`sac_backend`).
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
from rlplaybook.nets.distributions import LOG_2, LOG_SQRT_2PI
from rlplaybook.nets.numpy_mlp import NumpyEnsemble, NumpyLinears
from rlplaybook.nets.q_networks import LOG_STD_MAX, LOG_STD_MIN

# SACConfig fields this backend does not implement: any value but the field's default leaves
# the step to autograd (sac_backend=auto) or is refused (fast).
FAST_UNSUPPORTED = frozenset({"cost_critic"})  # SAC-Lagrangian's cost critic
HALF_LOG_STD_RANGE = 0.5 * (LOG_STD_MAX - LOG_STD_MIN)


def fast_backend_unsupported(agent) -> str | None:
    """Why the fast backend cannot take this SAC agent's gradient step; None: it can. The one
    list of its limits."""
    from rlplaybook.algos.sac import SAC  # the module that imports this one

    return actor_critic_unsupported(agent, SAC, agent.actor.trunk, FAST_UNSUPPORTED)


def use_fast_backend(agent) -> bool:
    """The backend choice, made only here (`sac_backend`, core.config.takes_fast_backend)."""
    return takes_fast_backend("sac_backend", agent.config.sac_backend, fast_backend_unsupported(agent))


def actor_linears(actor) -> list[nn.Linear]:
    """A SquashedGaussianActor's layers: its trunk, then the mean-and-log-std head."""
    return actor.trunk.linears + [actor.mean_and_log_std]


class NumpySACStep(NumpyStep):
    """One SAC gradient step of an agent `use_fast_backend` chose, in numpy."""

    unsupported = staticmethod(fast_backend_unsupported)

    def _build(self) -> list[nn.Module]:
        agent = self.agent
        actor, critic = agent.actor, agent.critic
        activation = actor.trunk.activation
        self.actor = NumpyLinears(actor_linears(actor), activation)
        self.critic = NumpyEnsemble(critic.layers, activation)
        self.target = NumpyEnsemble(agent.critic_target.layers, activation, grads=False)
        self.center, self.scale = as_numpy(actor.center), as_numpy(actor.scale)
        self.log_scale_sum = float(np.log(self.scale).sum())
        self.log_alpha, self.log_alpha_grad = as_numpy(agent.log_alpha), agent.log_alpha.grad.numpy()
        check_written((actor, agent.actor_optimizer), (critic, agent.critic_optimizer))
        return [actor, critic, agent.critic_target, agent.temperature]

    def act(self, obs, deterministic: bool) -> np.ndarray:
        """SAC.policy's unit actions (tanh of the mean, or of one draw with eps from torch's
        generator, as SquashedGaussian.sample draws it) without torch's per-op cost."""
        head = self.actor.forward(np.asarray(obs, dtype=np.float32))[-1]
        d = head.shape[1] // 2
        u = head[:, :d]
        if not deterministic:
            std = np.exp(LOG_STD_MIN + HALF_LOG_STD_RANGE * (np.tanh(head[:, d:]) + 1.0))
            u = u + std * torch.randn(u.shape).numpy()
        return self.center + self.scale * np.tanh(u)

    def policy(self, obs: np.ndarray) -> tuple[list[np.ndarray], dict[str, np.ndarray]]:
        """The actor's layer outputs and one reparameterised draw: u = mu + sigma eps with eps
        from torch's generator (as DiagGaussian.rsample draws it), a = center + scale tanh(u),
        log pi(a|s)."""
        outs = self.actor.forward(obs)
        head = outs[-1]
        d = head.shape[1] // 2
        mean, tanh_raw = head[:, :d], np.tanh(head[:, d:])
        log_std = LOG_STD_MIN + HALF_LOG_STD_RANGE * (tanh_raw + 1.0)  # q_networks' smooth squash
        std = np.exp(log_std)
        eps = torch.randn(mean.shape).numpy()
        u = mean + std * eps
        tanh_u = np.tanh(u)
        z = (u - mean) / std
        # log(1 - tanh(u)^2) = 2 (log 2 - u - softplus(-2u))
        correction = (2.0 * (LOG_2 - u - np.logaddexp(0.0, -2.0 * u))).sum(1)
        log_prob = (-0.5 * z * z - log_std - LOG_SQRT_2PI).sum(1) - correction - self.log_scale_sum
        action = self.center + self.scale * tanh_u
        return outs, {"action": action, "log_prob": log_prob, "std": std, "eps": eps,
                      "tanh_u": tanh_u, "tanh_raw": tanh_raw}

    def step(self, batch, record: bool) -> dict | None:
        agent, config = self.agent, self.agent.config
        obs, next_obs = as_numpy(batch.obs), as_numpy(batch.next_obs)
        weights, n = as_numpy(batch.weights), len(batch.weights)
        alpha = float(np.exp(self.log_alpha))  # in float32, as the autograd backend computes it

        # 1. critics
        _, nxt = self.policy(next_obs)
        next_q = self.target.forward(np.concatenate([next_obs, nxt["action"]], axis=1))[-1][..., 0]
        soft_value = next_q.min(0) - alpha * nxt["log_prob"]
        target = as_numpy(batch.rewards) + as_numpy(batch.discounts) * soft_value
        q, td_error = twin_critic_step(agent, self.critic, batch, target)

        # 2. actor, through the critics as just updated
        a_outs, pi = self.policy(obs)
        q_pi = self.critic.forward(np.concatenate([obs, pi["action"]], axis=1))
        values = q_pi[-1][..., 0]
        grad_q = np.zeros_like(q_pi[-1])  # dL/dQ_j: -1/B at the smaller critic, per sample
        grad_q[values.argmin(0), np.arange(n), 0] = -1.0 / n
        d_action = self.critic.input_gradient(q_pi, grad_q)[:, obs.shape[1]:]
        tanh_u, std, eps = pi["tanh_u"], pi["std"], pi["eps"]
        grad_u = (2.0 * alpha / n) * tanh_u + d_action * self.scale * (1.0 - tanh_u * tanh_u)
        grad_log_std = grad_u * std * eps - alpha / n
        grad_raw = grad_log_std * HALF_LOG_STD_RANGE * (1.0 - pi["tanh_raw"] ** 2)
        self.actor.backward(a_outs, np.concatenate([grad_u, grad_raw], axis=1))
        agent.step_numpy_optimizer(agent.actor_optimizer)

        # 3. temperature
        if config.learn_alpha:
            self.log_alpha_grad[...] = -alpha * float(np.mean(pi["log_prob"] + agent.target_entropy))
            agent.step_numpy_optimizer(agent.alpha_optimizer)
            np.clip(self.log_alpha, *agent.log_alpha_range, out=self.log_alpha)
        if not record:
            return None
        t = torch.from_numpy
        actor_loss = float(np.mean(alpha * pi["log_prob"] - values.min(0)))
        return {"actor_loss": torch.tensor(actor_loss), "critic_losses": t((weights * td_error ** 2).mean(1)),
                "alpha": torch.tensor(alpha), "log_prob": t(pi["log_prob"]), "std": t(std), "q": t(q),
                "extra": {}}

