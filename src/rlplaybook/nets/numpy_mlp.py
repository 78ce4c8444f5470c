"""Small networks' forward and hand-derived backward passes in numpy, on views of the torch
parameters: the building blocks of the off-policy learners' numpy backends (algos/dqn_fast.py,
sac_fast.py, td3_fast.py).

At the sizes those learners use on a CPU (64-256 units, batches of 64-256), a torch op costs
several microseconds of dispatch and autograd bookkeeping around little arithmetic, where a
numpy op on the same arrays costs about one. The arrays here are numpy *views* of the
parameters and of their gradients (which nets/flat.FlatParameters keeps in one flat tensor
each), so an optimizer step on either side, load_state_dict and the target networks' Polyak
updates are seen at once, and gradients are written straight into the flat gradient.

Per layer y = act(x W^T + b): dW = g^T x, db = sum over the batch of g, dx = g W, and
through relu / tanh from the layer's output y (relu: [y > 0]; tanh: 1 - y^2).
"""

from __future__ import annotations

import numpy as np
from torch import nn

ACTIVATIONS = ("relu", "tanh")


def activate(x: np.ndarray, activation: str) -> np.ndarray:
    """In place."""
    return np.maximum(x, 0.0, out=x) if activation == "relu" else np.tanh(x, out=x)


def activation_backward(grad: np.ndarray, y: np.ndarray, activation: str) -> None:
    """grad *= the activation's derivative, from its output y (in place)."""
    if activation == "relu":
        grad *= y > 0
    else:
        grad *= 1.0 - y * y


class _Stack:
    """Layers y = act(affine(x, W) + b), the activation after every layer but the last."""

    weights: list[tuple[np.ndarray, np.ndarray]]
    activation: str

    def affine(self, x: np.ndarray, weight: np.ndarray) -> np.ndarray:
        raise NotImplementedError

    def forward(self, x: np.ndarray) -> list[np.ndarray]:
        """[x, y_1, ..., y_L]: every layer's output, which the backward pass reads."""
        outs = [x]
        last = len(self.weights) - 1
        for k, (weight, bias) in enumerate(self.weights):
            x = self.affine(x, weight)
            x += bias
            if k < last:
                activate(x, self.activation)
            outs.append(x)
        return outs


class NumpyLinears(_Stack):
    """A stack of nn.Linear layers (an MLP body, then its head)."""

    def __init__(self, linears: list[nn.Linear], activation: str, grads: bool = True) -> None:
        self.activation = activation
        self.weights = [(lin.weight.detach().numpy(), lin.bias.detach().numpy()) for lin in linears]
        self.grads = [(lin.weight.grad.numpy(), lin.bias.grad.numpy()) for lin in linears] if grads else None

    def affine(self, x: np.ndarray, weight: np.ndarray) -> np.ndarray:
        return x @ weight.T  # nn.Linear's weight is [out, in]

    def backward(self, outs: list[np.ndarray], grad: np.ndarray) -> None:
        """Every parameter's gradient, into the flat gradient, from dL/dy_L [B, out]."""
        for k in reversed(range(len(self.weights))):
            grad_weight, grad_bias = self.grads[k]
            np.matmul(grad.T, outs[k], out=grad_weight)
            grad.sum(0, out=grad_bias)
            if k == 0:
                return
            grad = grad @ self.weights[k][0]
            activation_backward(grad, outs[k], self.activation)


class NumpyEnsemble(_Stack):
    """An EnsembleLinear stack (nets/q_networks.TwinQ's layers: W [M, in, out], b [M, 1, out]),
    every member on the same input: outputs [M, B, width]."""

    def __init__(self, layers, activation: str, grads: bool = True) -> None:
        self.activation = activation
        self.weights = [(layer.weight.detach().numpy(), layer.bias.detach().numpy()) for layer in layers]
        self.grads = ([(layer.weight.grad.numpy(), layer.bias.grad.numpy()) for layer in layers]
                      if grads else None)

    def affine(self, x: np.ndarray, weight: np.ndarray) -> np.ndarray:
        return np.matmul(x, weight)  # [B, in] or [M, B, in] @ [M, in, out]

    def backward(self, outs: list[np.ndarray], grad: np.ndarray) -> None:
        """Every member's parameter gradients, into the flat gradient, from dL/dy_L [M, B, out]."""
        for k in reversed(range(len(self.weights))):
            grad_weight, grad_bias = self.grads[k]
            x = outs[k]
            np.matmul(x.T if x.ndim == 2 else x.transpose(0, 2, 1), grad, out=grad_weight)
            grad.sum(1, keepdims=True, out=grad_bias)
            if k == 0:
                return
            grad = np.matmul(grad, self.weights[k][0].transpose(0, 2, 1))
            activation_backward(grad, outs[k], self.activation)

    def input_gradient(self, outs: list[np.ndarray], grad: np.ndarray) -> np.ndarray:
        """dL/dx [B, in] from dL/dy_L [M, B, out], the members summed, no parameter gradient
        (the networks held fixed, as for an actor loss through its critics)."""
        for k in reversed(range(len(self.weights))):
            grad = np.matmul(grad, self.weights[k][0].transpose(0, 2, 1))
            if k > 0:
                activation_backward(grad, outs[k], self.activation)
        return grad.sum(0)
