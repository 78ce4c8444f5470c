"""DQN's fast backend: `DQN.learn`'s TD step as numpy array operations, for the common plain
MLP Q-network.

With a 64x64 network and batches of 64, a torch gradient step dispatches about 100 ops
(forward, autograd's backward, the optimizer), each costing several microseconds of dispatch
and graph bookkeeping around far less arithmetic. The same step written as numpy operations,
with the backward pass derived by hand, takes about a quarter of the time
(docs/off_policy.md, "Speed"). For a batch (s, a, G, gamma^n (1 - terminated), s', w):

    y = G + gamma^n (1 - terminated) Q_target(s', a'),
        a' = argmax_a Q(s', a) (double_q) or argmax_a Q_target(s', a)
    L = mean_i w_i huber(Q(s_i, a_i) - y_i),  dL/dQ(s_i, a_i) = w_i clip(td_i, -1, 1) / B

then back through the head and the body's layers (dW = g^T x, db = sum_i g, dx = g W, and
through relu / tanh from their outputs), the global norm of the gradient, and Adam.

Nothing is copied: the parameters, their gradients and the Adam moments are numpy views of
the flat tensors the autograd backend uses (nets/flat.py), so checkpoints, target updates
and the learning-rate schedule are shared and either backend can take the next step. Results
equal the autograd backend's up to float rounding (tests/algos/test_dqn_backends.py).

What it covers is said in one place, `fast_backend_unsupported`; `use_fast_backend` makes the
choice (`dqn_backend`).
"""

from __future__ import annotations

from typing import Any

import numpy as np
import torch
from torch import nn

from rlplaybook.algos.numpy_step import NumpyStep, check_written
from rlplaybook.core.config import off_default, takes_fast_backend
from rlplaybook.nets.numpy_mlp import NumpyLinears
from rlplaybook.nets.q_networks import NumpyQ

# DQNConfig fields this backend does not implement: any value but the field's default leaves
# the step to autograd (dqn_backend=auto) or is refused (fast). Every other field the step
# reads must give the autograd backend's update (tests/algos/test_dqn_backends.py).
FAST_UNSUPPORTED = frozenset({
    "dueling",  # Q = V + A - mean(A): a second head
    "noisy", "noisy_sigma0",  # NoisyNet weights drawn per step
    "bootstrap_heads", "bootstrap_mask_p",  # K heads, each trained on its own masked batch
})


def fast_backend_unsupported(agent) -> str | None:
    """Why the fast backend cannot take this DQN agent's TD step; None: it can. The one list
    of its limits."""
    reason = off_default(agent.config, FAST_UNSUPPORTED)
    if reason is not None:
        return reason
    from rlplaybook.algos.dqn import DQN  # the module that imports this one

    if type(agent).q_penalty is not DQN.q_penalty:
        return f"{agent.name} adds a penalty to the TD loss (autograd only)"
    if not NumpyQ.supports(agent.q_net, agent.obs_space):
        return "the Q-network is not a plain MLP (relu or tanh) on flat float Box observations"
    if any(p.dtype != torch.float32 for p in agent.q_net.parameters()):
        return "parameters are not float32"
    return None


def use_fast_backend(agent) -> bool:
    """The backend choice, made only here (`dqn_backend`, core.config.takes_fast_backend)."""
    return takes_fast_backend("dqn_backend", agent.config.dqn_backend, fast_backend_unsupported(agent))


class NumpyTDStep(NumpyStep):
    """One TD gradient step of a DQN agent `use_fast_backend` chose, in numpy."""

    unsupported = staticmethod(fast_backend_unsupported)

    def _build(self) -> list[nn.Module]:
        agent = self.agent
        activation = agent.q_net.encoder.trunk.activation
        self.online = NumpyLinears(q_linears(agent.q_net), activation)
        self.target = NumpyLinears(q_linears(agent.target_net), activation, grads=False)
        check_written((agent.q_net, agent.optimizer))
        return [agent.q_net, agent.target_net]

    def step(self, batch, record: bool) -> dict[str, torch.Tensor] | None:
        """The TD step on `batch` (a ReplayBatch); with `record`, the tensors the agent's
        metrics are computed from (as `DQN.autograd_step` returns them)."""
        agent, config = self.agent, self.agent.config
        obs = np.asarray(batch.obs.numpy(), dtype=np.float32)
        next_obs = np.asarray(batch.next_obs.numpy(), dtype=np.float32)
        actions = batch.actions.numpy().astype(np.intp, copy=False)
        rewards, discounts = batch.rewards.numpy(), batch.discounts.numpy()
        weights = batch.weights.numpy()
        rows = np.arange(len(actions))

        outs = self.online.forward(obs)
        q_all = outs[-1]  # Q(s, .) [B, A]
        next_target = self.target.forward(next_obs)[-1]
        if config.double_q:  # Double DQN: online argmax, target evaluation
            next_q = next_target[rows, self.online.forward(next_obs)[-1].argmax(1)]
        else:
            next_q = next_target.max(1)
        target = rewards + discounts * next_q
        q = q_all[rows, actions]
        td_error = q - target

        # dL/dQ(s, .): w clip(td, -1, 1) / B at the taken action (Huber's derivative), 0 elsewhere
        grad = np.zeros_like(q_all)
        grad[rows, actions] = np.clip(td_error, -1.0, 1.0) * weights / len(actions)
        self.online.backward(outs, grad)
        agent.step_numpy_optimizer(agent.optimizer)
        agent.set_priorities(batch, torch.from_numpy(td_error))
        if not record:
            return None
        abs_error = np.abs(td_error)
        huber = np.where(abs_error < 1.0, 0.5 * td_error * td_error, abs_error - 0.5)
        as_tensor: Any = torch.from_numpy
        return {"loss": torch.tensor(float(np.mean(weights * huber)), dtype=torch.float32),
                "q_all": as_tensor(q_all)[:, None], "q": as_tensor(q)[:, None],
                "target": as_tensor(target)[:, None], "extra": {}}


def q_linears(net) -> list[nn.Linear]:
    """A plain QNetwork's layers: its body's linears, then its (one) head."""
    return net.encoder.trunk.linears + [net.advantage]
