"""numpy mirror of a small feed-forward ActorCritic, for acting only.

With batches of a few observations, every torch op costs several microseconds of dispatch
while the arithmetic costs nanoseconds; the same forward pass in numpy is several times
faster. The mirror holds numpy *views* of the torch parameters (no copies), so optimizer
steps and load_state_dict (both in place) show up at once; if a parameter's storage is
replaced (`param.data = ...`, `.double()`), the views are rebuilt on the next call.

Covered (`supports_fast_act`, the one place that decides): flat float Box obs, MLP trunks
without LayerNorm (tanh or relu), Discrete (masks included) and unsquashed Box actions, on
the CPU. Anything else acts through torch (a squashed Gaussian's log-prob near the bounds is
sensitive to the last float bit of atanh, so it is left to the one implementation the update
also uses). The log-probs restate nets/distributions.py's in numpy;
tests/algos/test_ppo_backends.py checks that they agree.
Sampling draws from the model's own numpy Generator, so acting is seeded and resumable.
"""

from __future__ import annotations

import numpy as np
import torch

from rlplaybook.nets.distributions import LOG_SQRT_2PI, MASKED_LOGIT
from rlplaybook.nets.heads import CategoricalHead, GaussianHead, StateDependentGaussianHead
from rlplaybook.nets.mlp import MLP

FAST_ACTIVATIONS = ("tanh", "relu")


def plain_mlp_unsupported(model, activations: tuple[str, ...]) -> str | None:
    """Why `model` is not an ActorCritic that a hand-written mirror of it (this numpy acting
    pass, PPO's hand-derived update) can run: a feed-forward one whose trunks are plain MLPs
    (Linear + one of `activations`, no LayerNorm) on flat float Box observations, with a
    Categorical or unsquashed Gaussian head, on the CPU. None: it is one."""
    if model.recurrent:
        return "recurrent policy (recurrent=true)"
    for encoder in [model.actor_encoder] + ([] if model.shared else [model.critic_encoder]):
        if encoder.features is not None:
            return (f"observations go through a featurizer ({type(encoder.features).__name__}), "
                    "not a flat float Box")
        trunk = encoder.trunk
        if not isinstance(trunk, MLP) or trunk.layer_norm:
            return "trunk is not an MLP without LayerNorm"
        if trunk.activation not in activations:
            return f"activation={trunk.activation} (supported: {', '.join(activations)})"
    head = model.action_head
    if isinstance(head, StateDependentGaussianHead):
        return "gSDE head (use_sde=true)"
    if isinstance(head, GaussianHead) and head.squash:
        return "tanh-squashed Gaussian head (squash=true)"
    if not isinstance(head, (CategoricalHead, GaussianHead)):
        return f"{type(head).__name__} (supported: Discrete and Box actions)"
    devices = {p.device.type for p in model.parameters()}
    if devices != {"cpu"}:
        return f"parameters on {', '.join(sorted(devices - {'cpu'}))}, not the CPU"
    return None


def supports_fast_act(model) -> bool:
    """Whether `ActorCritic.act` runs the numpy mirror (checked at construction and again
    whenever a parameter's storage moves)."""
    return plain_mlp_unsupported(model, FAST_ACTIVATIONS) is None


def _layers(mlp: MLP) -> list[tuple[torch.nn.Linear, str | None]]:
    return [(lin, mlp.activation if act is not None else None) for lin, _norm, act in mlp.plan]


class NumpyActor:
    """Runs an ActorCritic's acting pass in numpy; `supports_fast_act(model)` must hold."""

    def __init__(self, model):
        self.model = model
        self.actor_layers = _layers(model.actor_encoder.trunk)
        self.critic_layers = None if model.shared else _layers(model.critic_encoder.trunk)
        head = model.action_head
        self.discrete = isinstance(head, CategoricalHead)
        self.head_linear = head.logits if self.discrete else head.mean
        self.params = list(model.parameters())
        self.ptrs: tuple[int, ...] = ()

    def refresh(self) -> bool:
        """(Re)take numpy views when a parameter's storage moved (cheap pointer check);
        False when the model no longer lives on the CPU (the caller then uses torch)."""
        ptrs = tuple(p.data_ptr() for p in self.params)
        if ptrs == self.ptrs:
            return True
        if not supports_fast_act(self.model):  # e.g. moved off the CPU
            return False
        self.ptrs = ptrs

        def view(linear):
            return linear.weight.detach().numpy().T, linear.bias.detach().numpy()

        self.actor_np = [(*view(lin), act) for lin, act in self.actor_layers]
        self.critic_np = (
            None if self.critic_layers is None
            else [(*view(lin), act) for lin, act in self.critic_layers]
        )
        self.head_np = view(self.head_linear)
        self.value_np = view(self.model.value_head)
        if not self.discrete:
            self.log_std = self.model.action_head.log_std.detach().numpy()
        return True

    @staticmethod
    def mlp(x: np.ndarray, layers) -> np.ndarray:
        for w_t, b, act in layers:
            x = x @ w_t
            x += b
            if act == "tanh":
                np.tanh(x, out=x)
            elif act == "relu":
                np.maximum(x, 0.0, out=x)
        return x

    def __call__(self, obs, mask, deterministic: bool, rng: np.random.Generator):
        """(actions, log_probs, values) as numpy; call only after refresh() returned True."""
        x = np.asarray(obs, dtype=np.float32)
        actor_h = self.mlp(x, self.actor_np)
        critic_h = actor_h if self.critic_np is None else self.mlp(x, self.critic_np)
        w_v, b_v = self.value_np
        values = (critic_h @ w_v + b_v)[:, 0]
        w, b = self.head_np
        out = actor_h @ w + b
        if self.discrete:
            return (*self.categorical(out, mask, deterministic, rng), values)
        return (*self.gaussian(out, deterministic, rng), values)

    def categorical(self, logits, mask, deterministic, rng):
        if mask is not None:
            logits = np.where(np.asarray(mask, dtype=bool), logits, np.float32(MASKED_LOGIT))
        z = logits - logits.max(axis=1, keepdims=True)
        exp_z = np.exp(z)
        if deterministic:
            actions = z.argmax(axis=1)
        else:  # Gumbel-max in its exponential form: argmax_i p_i / E_i, E_i ~ Exp(1)
            actions = (exp_z / rng.standard_exponential(z.shape)).argmax(axis=1)
        # log pi(a) = z_a - log sum exp z
        rows = np.arange(z.shape[0])
        log_probs = z[rows, actions] - np.log(exp_z.sum(axis=1))
        return actions, log_probs.astype(np.float32)

    def gaussian(self, mean, deterministic, rng):
        std = np.exp(self.log_std)
        eps = np.zeros_like(mean) if deterministic else rng.standard_normal(mean.shape)
        u = (mean + std * eps).astype(np.float32)
        # log N(u; mean, std) = sum(-eps^2 / 2 - log std - log sqrt(2 pi)), eps = (u - mean) / std
        log_probs = (-0.5 * eps * eps - self.log_std - LOG_SQRT_2PI).sum(axis=1)
        return u, log_probs.astype(np.float32)
