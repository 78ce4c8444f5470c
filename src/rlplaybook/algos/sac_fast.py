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

from rlplaybook.core.config import off_default, takes_fast_backend
from rlplaybook.nets.distributions import LOG_2, LOG_SQRT_2PI
from rlplaybook.nets.mlp import MLP
from rlplaybook.nets.q_networks import LOG_STD_MAX, LOG_STD_MIN

# SACConfig fields this backend does not implement: any value but the field's default leaves
# the step to autograd (sac_backend=auto) or is refused (fast).
FAST_UNSUPPORTED = frozenset({"cost_critic"})  # SAC-Lagrangian's cost critic
ACTIVATIONS = {"relu": nn.ReLU, "tanh": nn.Tanh}
HALF_LOG_STD_RANGE = 0.5 * (LOG_STD_MAX - LOG_STD_MIN)


def fast_backend_unsupported(agent) -> str | None:
    """Why the fast backend cannot take this SAC agent's gradient step; None: it can. The one
    list of its limits."""
    from rlplaybook.algos.sac import SAC  # the module that imports this one

    reason = off_default(agent.config, FAST_UNSUPPORTED)
    if reason is not None:
        return reason
    if type(agent).bootstrap is not SAC.bootstrap or type(agent).policy_step is not SAC.policy_step:
        return f"{agent.name} changes the soft target (autograd only)"
    actor, critic = agent.actor, agent.critic
    if actor.flatten.features is not None or critic.flatten.features is not None:
        return "observations are not a flat float Box"
    trunk = actor.trunk
    if not isinstance(trunk, MLP) or trunk.layer_norm or trunk.activation not in ACTIVATIONS:
        return "the actor is not a plain MLP (relu or tanh)"
    if type(critic.act) is not ACTIVATIONS[trunk.activation]:
        return "the critics' activation is not the actor's"
    if any(p.dtype != torch.float32 for m in (actor, critic) for p in m.parameters()):
        return "parameters are not float32"
    return None


def use_fast_backend(agent) -> bool:
    """The backend choice, made only here (`sac_backend`, core.config.takes_fast_backend)."""
    return takes_fast_backend("sac_backend", agent.config.sac_backend, fast_backend_unsupported(agent))


def _np(t: torch.Tensor) -> np.ndarray:
    return t.detach().numpy()


class NumpySACStep:
    """One SAC gradient step of an agent `use_fast_backend` chose, in numpy."""

    def __init__(self, agent) -> None:
        self.agent = agent
        self._build()

    def _build(self) -> None:
        agent = self.agent
        actor, critic = agent.actor, agent.critic
        linears = [lin for lin, _norm, _act in actor.trunk.plan] + [actor.mean_and_log_std]
        # actor layers (W [out, in], b, dW, db); critic layers (W [M, in, out], b [M, 1, out], dW, db)
        self.actor = [(_np(lin.weight), _np(lin.bias), lin.weight.grad.numpy(), lin.bias.grad.numpy())
                      for lin in linears]
        self.critic = [(_np(layer.weight), _np(layer.bias), layer.weight.grad.numpy(),
                        layer.bias.grad.numpy()) for layer in critic.layers]
        self.target = [(_np(layer.weight), _np(layer.bias)) for layer in agent.critic_target.layers]
        self.relu = actor.trunk.activation == "relu"
        self.center, self.scale = _np(actor.center), _np(actor.scale)
        self.log_scale_sum = float(np.log(self.scale).sum())
        self.log_alpha, self.log_alpha_grad = _np(agent.log_alpha), agent.log_alpha.grad.numpy()
        for module, optimizer in ((actor, agent.actor_optimizer), (critic, agent.critic_optimizer)):
            if sum(p.numel() for p in module.parameters()) != optimizer.flat.grad.numel():
                raise RuntimeError("a network has parameters outside the layers this step writes")
        self.params = [p for m in (actor, critic, agent.critic_target, agent.temperature)
                       for p in m.parameters()]
        self.ptrs = [p.data_ptr() for p in self.params]

    def applies(self) -> bool:
        """Whether this step can run: the parameters still live where the views point, or their
        storage moved and the backend still applies (then the views are taken again)."""
        if [p.data_ptr() for p in self.params] == self.ptrs:
            return True
        if fast_backend_unsupported(self.agent) is not None:
            return False
        self._build()
        return True

    # ---- the networks ---------------------------------------------------------------------
    def activate(self, x: np.ndarray) -> np.ndarray:
        return np.maximum(x, 0.0, out=x) if self.relu else np.tanh(x, out=x)

    def activation_backward(self, grad: np.ndarray, y: np.ndarray) -> None:
        """grad *= the activation's derivative, from its output y (in place)."""
        if self.relu:
            grad *= y > 0
        else:
            grad *= 1.0 - y * y

    def policy(self, obs: np.ndarray) -> tuple[list[np.ndarray], dict[str, np.ndarray]]:
        """The actor's layer outputs and one reparameterised draw: u = mu + sigma eps with eps
        from torch's generator (as DiagGaussian.rsample draws it), a = center + scale tanh(u),
        log pi(a|s)."""
        outs = [obs]
        x = obs
        for weight, bias, _, _ in self.actor[:-1]:
            x = x @ weight.T
            x += bias
            outs.append(self.activate(x))
        weight, bias, _, _ = self.actor[-1]
        head = x @ weight.T + bias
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

    def q_layers(self, layers, obs: np.ndarray, action: np.ndarray) -> list[np.ndarray]:
        """[x, h_1, ..., h_L, Q [M, B, 1]] of twin critics (x shared by the members)."""
        x = np.concatenate([obs, action], axis=1)
        outs = [x]
        for k, (weight, bias, *_) in enumerate(layers):
            x = np.matmul(x, weight)
            x += bias
            if k < len(layers) - 1:
                self.activate(x)
            outs.append(x)
        return outs

    def critic_backward(self, outs: list[np.ndarray], grad: np.ndarray, weights: bool) -> np.ndarray | None:
        """Back through the critics from dL/dQ [M, B, 1]: with `weights`, each layer's parameter
        gradient into the flat gradient (and None returned); else dL/dx of the input [B, in]
        (the critics' parameters frozen, as for the actor loss)."""
        for k in reversed(range(len(self.critic))):
            weight, _, grad_weight, grad_bias = self.critic[k]
            if weights:
                x = outs[k]
                np.matmul(x.T if x.ndim == 2 else x.transpose(0, 2, 1), grad, out=grad_weight)
                grad.sum(1, keepdims=True, out=grad_bias)
                if k == 0:
                    return None
            grad = np.matmul(grad, weight.transpose(0, 2, 1))
            if k > 0:
                self.activation_backward(grad, outs[k])
        return grad.sum(0)

    def actor_backward(self, outs: list[np.ndarray], grad: np.ndarray) -> None:
        """Back through the actor's head and trunk from dL/d(head output) [B, 2d]."""
        for k in reversed(range(len(self.actor))):
            weight, _, grad_weight, grad_bias = self.actor[k]
            np.matmul(grad.T, outs[k], out=grad_weight)
            grad.sum(0, out=grad_bias)
            if k == 0:
                return
            grad = grad @ weight
            self.activation_backward(grad, outs[k])

    # ---- the step ---------------------------------------------------------------------------
    def step(self, batch, record: bool) -> dict | None:
        agent, config = self.agent, self.agent.config
        obs, next_obs = _np(batch.obs), _np(batch.next_obs)
        weights, n = _np(batch.weights), len(batch.weights)
        alpha = float(np.exp(self.log_alpha))  # in float32, as the autograd backend computes it

        # 1. critics
        _, nxt = self.policy(next_obs)
        next_q = self.q_layers(self.target, next_obs, nxt["action"])[-1][..., 0]
        target = _np(batch.rewards) + _np(batch.discounts) * (next_q.min(0) - alpha * nxt["log_prob"])
        q_outs = self.q_layers(self.critic, obs, _np(batch.actions))
        q = q_outs[-1][..., 0]  # [M, B]
        td_error = q - target
        self.critic_backward(q_outs, (2.0 / n) * (weights * td_error)[..., None], weights=True)
        self.adam(agent.critic_optimizer, config.max_grad_norm)
        agent.set_priorities(batch, torch.from_numpy(td_error.mean(0)))

        # 2. actor, through the critics as just updated
        a_outs, pi = self.policy(obs)
        q_pi = self.q_layers(self.critic, obs, pi["action"])
        values = q_pi[-1][..., 0]
        smaller = values.argmin(0)  # which critic min_j Q_j takes, per sample
        grad_q = np.zeros_like(q_pi[-1])
        grad_q[smaller, np.arange(n), 0] = -1.0 / n
        d_action = self.critic_backward(q_pi, grad_q, weights=False)[:, obs.shape[1]:]
        tanh_u, std, eps = pi["tanh_u"], pi["std"], pi["eps"]
        grad_u = (2.0 * alpha / n) * tanh_u + d_action * self.scale * (1.0 - tanh_u * tanh_u)
        grad_log_std = grad_u * std * eps - alpha / n
        grad_raw = grad_log_std * HALF_LOG_STD_RANGE * (1.0 - pi["tanh_raw"] ** 2)
        self.actor_backward(a_outs, np.concatenate([grad_u, grad_raw], axis=1))
        self.adam(agent.actor_optimizer, config.max_grad_norm)

        # 3. temperature
        if config.learn_alpha:
            self.log_alpha_grad[...] = -alpha * float(np.mean(pi["log_prob"] + agent.target_entropy))
            self.adam(agent.alpha_optimizer, config.max_grad_norm)
            np.clip(self.log_alpha, *agent.log_alpha_range, out=self.log_alpha)
        if not record:
            return None
        t = torch.from_numpy
        actor_loss = float(np.mean(alpha * pi["log_prob"] - values.min(0)))
        return {"actor_loss": torch.tensor(actor_loss), "critic_losses": t((weights * td_error ** 2).mean(1)),
                "alpha": torch.tensor(alpha), "log_prob": t(pi["log_prob"]), "std": t(std), "q": t(q),
                "extra": {}}

    def adam(self, optimizer, max_grad_norm: float) -> None:
        grad = optimizer.flat.grad.numpy()
        if not optimizer.numpy_step(float(np.sqrt(np.dot(grad, grad))), max_grad_norm):
            self.agent.nan_count += 1  # a NaN/inf gradient: skipped and counted, not applied
