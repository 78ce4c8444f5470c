"""Flat parameter storage and a one-kernel Adam for small networks.

Every parameter of a set of modules lives in one flat tensor and every grad in one flat
grad, so the optimizer step, gradient zeroing and clipping, and Polyak averaging are each
one or two tensor ops instead of one per parameter: per-op dispatch, not arithmetic,
dominates small-network updates on CPU. Used by the off-policy family and PPO's fast path.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from typing import Any

import numpy as np
import torch
from torch import nn


class FlatParameters:
    """Every parameter of `modules` re-pointed into one flat tensor, and every grad into one
    flat grad, so the optimizer step, gradient zeroing and clipping, and Polyak averaging
    are each one or two tensor ops instead of one per parameter (per-op dispatch, not
    arithmetic, dominates small-network updates on CPU).

    Autograd accumulates into the existing grad views in place, and load_state_dict copies
    into the parameter views, so both keep working; replacing a parameter's storage
    (`.to()`, `.double()`) would silently detach it, so modules are not moved afterwards.
    """

    def __init__(self, *modules: nn.Module) -> None:
        self.params = [p for m in modules for p in m.parameters()]
        total = sum(p.numel() for p in self.params)
        self.data = torch.empty(total)
        self.grad = torch.zeros(total)
        offset = 0
        for p in self.params:
            n = p.numel()
            self.data[offset:offset + n].copy_(p.data.reshape(-1))
            p.data = self.data[offset:offset + n].view_as(p)
            p.grad = self.grad[offset:offset + n].view_as(p)
            offset += n


class FlatAdam:
    """Adam (Kingma & Ba 2015) on a `FlatParameters`: one fused kernel per step.

    torch.optim.Adam costs ~0.2 ms of Python per step whatever the network size (measured,
    docs/off_policy.md "Speed"); this calls the same fused CPU kernel directly, with the
    textbook formula as the fallback, and checkpoints as plain tensors.
    """

    def __init__(self, flat: FlatParameters, lr: float, betas: tuple[float, float] = (0.9, 0.999),
                 eps: float = 1e-8) -> None:
        self.flat, self.lr, self.betas, self.eps = flat, float(lr), betas, float(eps)
        self.exp_avg = torch.zeros_like(flat.data)
        self.exp_avg_sq = torch.zeros_like(flat.data)
        self.step_count = torch.zeros(())
        self._numpy: tuple[np.ndarray, ...] | None = None  # numpy_step's views, made on first use

    def zero_grad(self) -> None:
        self.flat.grad.zero_()

    def clip_grad_norm(self, max_norm: float) -> None:
        norm = torch.linalg.vector_norm(self.flat.grad)
        self.flat.grad.mul_(torch.clamp(max_norm / (norm + 1e-6), max=1.0))

    def step_if_finite(self, loss: torch.Tensor, max_grad_norm: float = 0.0) -> bool:
        """Backprop `loss`, then clip to `max_grad_norm` (0: off) and step, unless the
        gradient holds NaN/inf (one norm over the flat grad): that step is skipped, so one bad
        batch cannot poison the weights. False when skipped (the caller counts it in
        optim/nan_count)."""
        self.zero_grad()
        loss.backward()
        return self.step_grad_if_finite(max_grad_norm)

    def step_grad_if_finite(self, max_grad_norm: float = 0.0) -> bool:
        """`step_if_finite` on the gradient already accumulated (a loss that another
        optimizer's `step_if_finite` backpropagated)."""
        if not bool(torch.isfinite(torch.linalg.vector_norm(self.flat.grad))):
            return False
        if max_grad_norm > 0:
            self.clip_grad_norm(max_grad_norm)
        self.step()
        return True

    @torch.no_grad()
    def step(self) -> None:
        beta1, beta2 = self.betas
        self.step_count += 1
        if FUSED_ADAM is not None:
            FUSED_ADAM([self.flat.data], [self.flat.grad], [self.exp_avg], [self.exp_avg_sq], [],
                       [self.step_count], amsgrad=False, lr=self.lr, beta1=beta1, beta2=beta2,
                       weight_decay=0.0, eps=self.eps, maximize=False)
            return
        t = float(self.step_count)
        self.exp_avg.lerp_(self.flat.grad, 1.0 - beta1)
        self.exp_avg_sq.mul_(beta2).addcmul_(self.flat.grad, self.flat.grad, value=1.0 - beta2)
        denom = (self.exp_avg_sq.sqrt() / math.sqrt(1.0 - beta2 ** t)).add_(self.eps)
        self.flat.data.addcdiv_(self.exp_avg, denom, value=-self.lr / (1.0 - beta1 ** t))

    def numpy_step(self, grad_norm: float, max_grad_norm: float = 0.0) -> bool:
        """`step_if_finite` for a gradient already written into the flat grad by numpy code
        (algos/dqn_fast.py), with its global norm: skip when it is not finite, else clip and
        take the fallback formula's step on numpy views of the same tensors (no torch op,
        no allocation). False when skipped."""
        if not math.isfinite(grad_norm):
            return False
        if self._numpy is None:  # views: every tensor here is updated in place, never replaced
            self._numpy = (self.flat.data.numpy(), self.flat.grad.numpy(), self.exp_avg.numpy(),
                           self.exp_avg_sq.numpy(), self.step_count.numpy(),
                           np.empty(self.flat.data.shape, dtype=np.float32))
        data, grad, exp_avg, exp_avg_sq, step, scratch = self._numpy
        if max_grad_norm > 0:
            grad *= min(1.0, max_grad_norm / (grad_norm + 1e-6))
        beta1, beta2 = self.betas
        step += 1
        t = float(step)
        np.subtract(grad, exp_avg, out=scratch)  # exp_avg.lerp_(grad, 1 - beta1)
        scratch *= 1.0 - beta1
        exp_avg += scratch
        exp_avg_sq *= beta2
        np.multiply(grad, grad, out=scratch)
        scratch *= 1.0 - beta2
        exp_avg_sq += scratch
        np.sqrt(exp_avg_sq, out=scratch)
        scratch /= math.sqrt(1.0 - beta2 ** t)
        scratch += self.eps
        np.divide(exp_avg, scratch, out=scratch)
        scratch *= self.lr / (1.0 - beta1 ** t)
        data -= scratch
        return True

    def state_dict(self) -> dict[str, Any]:
        return {"exp_avg": self.exp_avg.clone(), "exp_avg_sq": self.exp_avg_sq.clone(),
                "step": self.step_count.clone(), "lr": self.lr}

    def load_state_dict(self, state: Mapping[str, Any]) -> None:
        self.exp_avg.copy_(state["exp_avg"])
        self.exp_avg_sq.copy_(state["exp_avg_sq"])
        self.step_count.copy_(state["step"])
        self.lr = float(state["lr"])


FUSED_ADAM = getattr(torch, "_fused_adam_", None)


def make_adam(*modules: nn.Module, lr: float) -> FlatAdam:
    return FlatAdam(FlatParameters(*modules), lr)


@torch.no_grad()
def polyak_update(online: FlatParameters, target: FlatParameters, tau: float) -> None:
    """theta_target <- (1 - tau) theta_target + tau theta (tau = 1: hard copy): one op."""
    if tau >= 1.0:
        target.data.copy_(online.data)
    else:
        target.data.lerp_(online.data, tau)
