"""What the off-policy learners' numpy backends (algos/dqn_fast.py, sac_fast.py, td3_fast.py)
share: the step's life cycle on views of an agent's parameters, the checks an actor-critic must
pass, and the twin critics' regression SAC and TD3 both take."""

from __future__ import annotations

from collections.abc import Callable

import numpy as np
import torch
from torch import nn

from rlplaybook.core.config import off_default
from rlplaybook.nets.mlp import MLP
from rlplaybook.nets.numpy_mlp import NumpyEnsemble

TORCH_ACTIVATIONS = {"relu": nn.ReLU, "tanh": nn.Tanh}  # the critics' modules, by MLP name


def as_numpy(t: torch.Tensor) -> np.ndarray:
    return t.detach().numpy()


class NumpyStep:
    """A gradient step in numpy on views of an agent's parameters. Subclasses set `unsupported`
    (their backend's one list of limits) and build their views in `_build`, returning the modules
    those views point into."""

    unsupported: Callable[[object], str | None]

    def __init__(self, agent) -> None:
        self.agent = agent
        self._take_views()

    def _build(self) -> list[nn.Module]:
        raise NotImplementedError

    def _take_views(self) -> None:
        self.params = [p for module in self._build() for p in module.parameters()]
        self.ptrs = [p.data_ptr() for p in self.params]

    def applies(self) -> bool:
        """Whether this step can run: the parameters still live where the views point, or their
        storage moved (load_state_dict with assign, .double()) and the backend still applies;
        then the views are taken again."""
        if [p.data_ptr() for p in self.params] == self.ptrs:
            return True
        if type(self).unsupported(self.agent) is not None:
            return False
        self._take_views()
        return True


def actor_critic_unsupported(agent, base: type, trunk: nn.Module, fields: frozenset[str]) -> str | None:
    """Why a numpy actor-critic step cannot take this SAC or TD3 agent (an instance of `base`,
    the actor's body `trunk`); None: it can."""
    reason = off_default(agent.config, fields)
    if reason is not None:
        return reason
    if type(agent).bootstrap is not base.bootstrap or type(agent).policy_step is not base.policy_step:
        return f"{agent.name} changes the target (autograd only)"
    actor, critic = agent.actor, agent.critic
    if getattr(agent, "encoder", None) is not None:
        return "image observations (the pixel encoder learns by autograd)"
    if actor.flatten.features is not None or critic.flatten.features is not None:
        return "observations are not a flat float Box"
    if not isinstance(trunk, MLP) or trunk.layer_norm or trunk.activation not in TORCH_ACTIVATIONS:
        return "the actor is not a plain MLP (relu or tanh)"
    if type(critic.act) is not TORCH_ACTIVATIONS[trunk.activation]:
        return "the critics' activation is not the actor's"
    if any(p.dtype != torch.float32 for m in (actor, critic) for p in m.parameters()):
        return "parameters are not float32"
    return None


def check_written(*pairs) -> None:
    """Each (module, FlatAdam): the layers the numpy step writes are all the module's parameters."""
    for module, optimizer in pairs:
        if sum(p.numel() for p in module.parameters()) != optimizer.flat.grad.numel():
            raise RuntimeError(f"{type(module).__name__} has parameters outside the layers this step writes")


def twin_critic_step(agent, critic: NumpyEnsemble, batch, target: np.ndarray
                     ) -> tuple[np.ndarray, np.ndarray]:
    """Twin critics' regression on y (SAC's and TD3's step 1): L = sum_j mean_i w_i (Q_j(s_i, a_i)
    - y_i)^2, so dL/dQ_j = 2 w (Q_j - y) / B, back through both, Adam, then the priorities.
    Returns Q [M, B] and the TD errors."""
    weights = as_numpy(batch.weights)
    outs = critic.forward(np.concatenate([as_numpy(batch.obs), as_numpy(batch.actions)], axis=1))
    q = outs[-1][..., 0]
    td_error = q - target
    critic.backward(outs, (2.0 / len(weights)) * (weights * td_error)[..., None])
    agent.step_numpy_optimizer(agent.critic_optimizer)
    agent.set_priorities(batch, torch.from_numpy(td_error.mean(0)))
    return q, td_error
