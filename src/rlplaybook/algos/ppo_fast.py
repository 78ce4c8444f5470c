"""PPO's fast backend: the backward pass of `ppo.ppo_loss` derived by hand, for the common
small feed-forward ActorCritic.

PPO on small MLPs spends nearly all its time in gradient steps, and there autograd's per-node
bookkeeping and the optimizer's per-parameter ops cost about as much as the arithmetic. This
backend runs the network forward itself, builds the action distribution with the head's own
class and evaluates the loss with `ppo.ppo_loss`, the definition the autograd backend
differentiates. Only the backward pass is its own: d loss / d (log pi, H, V) read off the
loss's per-sample terms, then through the heads and trunks in closed form, written straight
into one flat buffer (nets/flat.FlatParameters, laid out so that the actor's and the
critic's weights of each trunk layer are adjacent and run as one batched matmul), clipped by
global norm, and one fused Adam step on the flat tensors (nets/flat.FlatAdam). The flat Adam
moments *are* the agent's torch.optim.Adam state (its per-parameter tensors become views of
them), so `agent.optimizer.state_dict()` stays the checkpoint format and either backend can
take the next step.

Results equal the autograd backend's up to float rounding: the same formulas, evaluated in
another order (actor and critic in one batched matmul, and a minibatch holding the whole
rollout taken in stored order, since a mean does not depend on it).

What it covers is said in one place, `fast_backend_unsupported`; `use_fast_backend` makes
the choice (`ppo_backend`). tests/algos/test_ppo_backends.py runs every PPOConfig field at
a non-default value on both backends, or checks that the field is in FAST_UNSUPPORTED.
"""
from __future__ import annotations

from collections.abc import Iterator
from typing import NamedTuple

import torch
from torch import Tensor, nn

from rlplaybook.algos.ppo import PPOLoss, epoch_kl, loss_metrics, ppo_loss
from rlplaybook.buffers.rollout import RolloutBatch
from rlplaybook.core.config import off_default, takes_fast_backend
from rlplaybook.core.returns import normalize_advantages
from rlplaybook.nets.distributions import Categorical, DiagGaussian
from rlplaybook.nets.fast_act import plain_mlp_unsupported
from rlplaybook.nets.flat import FlatAdam, FlatParameters
from rlplaybook.nets.heads import CategoricalHead

Distribution = Categorical | DiagGaussian

# the activations' own backward kernels: one op each, from the activation's output y
TANH_BACKWARD = torch.ops.aten.tanh_backward.default  # dx = dy * (1 - y^2)
RELU_BACKWARD = torch.ops.aten.threshold_backward.default  # dx = dy * [y > 0]
BACKWARD_ACTIVATIONS = ("tanh", "relu")  # the two above

# PPOConfig fields this backend does not implement: any value but the field's default leaves
# the update to autograd (ppo_backend=auto) or is refused (fast). Every other field must give
# the autograd backend's update: tests/algos/test_ppo_backends.py runs each field at a
# non-default value on both, so a new field is either implemented here or listed here.
FAST_UNSUPPORTED = frozenset({
    "recurrent",  # a GRU replayed over whole env sequences
    "squash",  # a tanh-squashed Gaussian (log-prob through atanh)
    "int_value_head", "gamma_int", "ext_adv_coef", "int_adv_coef",  # the intrinsic value head
    "cost_critic",  # the cost value head
    "use_sde", "sde_sample_freq",  # gSDE: a std per (feature, action), through the features
})


def fast_backend_unsupported(config, policy, optimizer=None) -> str | None:
    """Why the fast backend cannot compute `PPO.learn`'s update for this config, policy
    (ActorCritic) and optimizer; None: it can. The one list of its limits."""
    reason = off_default(config, FAST_UNSUPPORTED)
    if reason is not None:
        return reason
    reason = plain_mlp_unsupported(policy, BACKWARD_ACTIVATIONS)  # what the closed form covers
    if reason is not None:
        return reason
    if any(p.dtype != torch.float32 for p in policy.parameters()):  # FlatParameters' dtype
        return "parameters are not float32"
    if optimizer is not None:
        groups = optimizer.param_groups
        plain_adam = (
            type(optimizer) is torch.optim.Adam
            and len(groups) == 1
            and [id(p) for p in groups[0]["params"]] == [id(p) for p in policy.parameters()]
            and groups[0]["weight_decay"] == 0
            and not (groups[0]["amsgrad"] or groups[0]["maximize"] or groups[0]["differentiable"])
        )
        if not plain_adam:
            return "the optimizer is not one plain torch.optim.Adam over the policy's parameters"
    return None


def use_fast_backend(agent) -> bool:
    """The backend choice, made only here: ppo_backend=autograd never takes the fast backend,
    fast always does (a ConfigError naming the reason where it cannot), auto does wherever
    `fast_backend_unsupported` finds no reason."""
    reason = fast_backend_unsupported(agent.config, agent.net, agent.optimizer)
    return takes_fast_backend("ppo_backend", agent.config.ppo_backend, reason)


class Linear(NamedTuple):
    """y = x W^T + b: views of the parameters and of their flat gradient. In a trunk the actor's
    and the critic's layer are stacked as lanes (weight [lanes, out, in], bias [lanes, 1, out]),
    so that one batched matmul runs both."""

    weight: Tensor
    weight_t: Tensor  # W^T, a view (forward reads it every step)
    bias: Tensor
    grad_weight: Tensor
    grad_bias: Tensor  # [out] or [lanes, out]
    activation: str | None


def trunk_forward(layers: list[Linear], h: Tensor) -> list[Tensor]:
    """[x, y_1, ..., y_L], each [lanes, B, width], from the observations x expanded to every
    lane: the outputs the backward pass needs."""
    outs = [h]
    for layer in layers:
        h = torch.baddbmm(layer.bias, h, layer.weight_t)
        if layer.activation == "tanh":
            h.tanh_()
        else:
            h.relu_()
        outs.append(h)
    return outs


def trunk_backward(layers: list[Linear], outs: list[Tensor], grad: Tensor) -> None:
    """Backpropagate `grad` = d loss / d y_L [lanes, B, width] through the trunk layers, writing
    each parameter's gradient into its flat-gradient view."""
    for k in reversed(range(len(layers))):
        layer = layers[k]
        if layer.activation == "tanh":
            grad = TANH_BACKWARD(grad, outs[k + 1])
        else:
            grad = RELU_BACKWARD(grad, outs[k + 1], 0)
        # y = x W^T + b: dW = grad^T x, db = sum over the batch of grad, dx = grad W
        x = outs[k]
        if x.shape[2] < grad.shape[2]:  # narrow x (observations): x^T grad is the faster matmul
            layer.grad_weight.copy_(torch.bmm(x.transpose(1, 2), grad).transpose(1, 2))
        else:
            torch.bmm(grad.transpose(1, 2), x, out=layer.grad_weight)
        torch.sum(grad, 1, out=layer.grad_bias)
        if k > 0:
            grad = torch.bmm(grad, layer.weight)


def head_backward(head: Linear, x: Tensor, grad: Tensor, d_x: Tensor, accumulate: bool) -> None:
    """A head's parameter gradients from `grad` = d loss / d y, and d loss / d x into (or, when
    `accumulate`, added to) `d_x`."""
    torch.mm(grad.T, x, out=head.grad_weight)
    torch.sum(grad, 0, out=head.grad_bias)
    if accumulate:
        d_x.addmm_(grad, head.weight)
    else:
        torch.mm(grad, head.weight, out=d_x)


class Batch(NamedTuple):
    """A minibatch for the hand-derived step: per-sample columns [B, 1] (they broadcast against
    a Categorical's [B, n] and a Gaussian's [B, d] without a reshape per step), advantages
    normalised (when configured), a Categorical's one-hot actions and, only if some action of
    the rollout was masked, its masks (an all-true mask changes nothing)."""

    obs: Tensor  # [lanes, B, obs_dim]: the same observations for every trunk
    actions: Tensor  # Categorical: [B] int64; Gaussian: [B, d]
    old_log_probs: Tensor
    old_values: Tensor
    advantages: Tensor
    returns: Tensor
    masks: Tensor | None
    action_index: Tensor | None  # Categorical: a as [B, 1], for gather
    onehot: Tensor | None  # Categorical: onehot(a) [B, n]


def value_loss_gradient(terms: PPOLoss, value: Tensor, old_value: Tensor, clip_value: float | None,
                        scale: float) -> Tensor:
    """scale * d value_loss / d V, per sample."""
    if clip_value is None:
        return terms.value_error * (2.0 * scale)
    # the larger of the two errors is differentiated, half each on a tie (autograd's rule for
    # max; a tie is the common case inside the clip range, where the two are the same
    # function); the clipped error is flat in V outside the range
    d_unclipped = terms.value_error * (2.0 * scale)
    d_clipped = terms.clipped_value_error * (2.0 * scale) * ((value - old_value).abs() <= clip_value)
    unclipped_sq, clipped_sq = terms.value_error.pow(2), terms.clipped_value_error.pow(2)
    return torch.where(unclipped_sq > clipped_sq, d_unclipped,
                       torch.where(unclipped_sq < clipped_sq, d_clipped, (d_unclipped + d_clipped) / 2))


class FastPPOUpdate:
    """`PPO.learn` with the hand-derived backward pass, for an agent `use_fast_backend` chose.

    Re-points the agent's parameters into one flat tensor (FlatParameters): build it before
    anything keeps references to parameter storage that it expects to stay put.
    """

    def __init__(self, agent) -> None:
        self.agent = agent
        self._build()

    def _build(self) -> None:
        agent, net = self.agent, self.agent.net
        head = net.action_head
        self.categorical = isinstance(head, CategoricalHead)
        self.shared = net.shared
        trunks = [net.actor_encoder.trunk] + ([] if net.shared else [net.critic_encoder.trunk])
        self.lanes = len(trunks)
        layers = list(zip(*(mlp.plan for mlp in trunks)))  # per depth, one (linear, ...) per trunk
        policy_linear = head.logits if self.categorical else head.mean
        # flat layout: per trunk layer all lanes' weights, then their biases, so each stacks
        ordered = [p for depth in layers for p in ([lin.weight for lin, _, _ in depth]
                                                   + [lin.bias for lin, _, _ in depth])]
        ordered += [p for p in net.parameters() if all(p is not q for q in ordered)]
        self.flat = FlatParameters(nn.ParameterList(ordered))
        group = agent.optimizer.param_groups[0]
        self.adam = FlatAdam(self.flat, group["lr"], tuple(group["betas"]), group["eps"])
        self.views = [p.data for p in self.flat.params]  # the data_ptr()s `applies` checks
        self._whole: Batch | None = None  # the whole rollout as one minibatch, per learn()

        self.trunk = [self._stacked([lin for lin, _, _ in depth], trunks[0].activation) for depth in layers]
        self.policy_head = self._stacked([policy_linear])
        self.value_head = self._stacked([net.value_head])
        if not self.categorical:
            self.log_std, self.grad_log_std = head.log_std.data, head.log_std.grad
        self.adam_views = [(p, *(self._view(moments, p, 1, p.shape)
                                 for moments in (self.adam.exp_avg, self.adam.exp_avg_sq)))
                           for p in self.flat.params]
        self.share_optimizer_state()

    def _view(self, flat: Tensor, first: Tensor, count: int, shape) -> Tensor:
        """The part of `flat` laid out like the flat parameters from `first` on, `count` of them."""
        offset = (first.data_ptr() - self.flat.data.data_ptr()) // first.element_size()
        return flat[offset:offset + count * first.numel()].view(shape)

    def _stacked(self, linears: list[nn.Linear], activation: str | None = None) -> Linear:
        """Views of adjacent Linears' parameters: a trunk layer (with an activation) stacked as
        lanes, a head (without) 2-D."""
        w, b, k = linears[0].weight, linears[0].bias, len(linears)
        lanes = () if activation is None else (k,)
        weight = self._view(self.flat.data, w, k, (*lanes, *w.shape))
        return Linear(weight, weight.transpose(-1, -2),
                      self._view(self.flat.data, b, k, (*lanes, 1, b.numel()) if lanes else b.shape),
                      self._view(self.flat.grad, w, k, (*lanes, *w.shape)),
                      self._view(self.flat.grad, b, k, (*lanes, b.numel())), activation)

    # ---- optimizer state ----------------------------------------------------------------
    def share_optimizer_state(self) -> None:
        """Make torch Adam's per-parameter moments views of the flat ones, copying in what it
        holds (after load_state_dict, or autograd steps taken before)."""
        state = self.agent.optimizer.state
        for p, exp_avg, exp_avg_sq in self.adam_views:
            s = state[p]
            if s.get("exp_avg") is exp_avg and s.get("exp_avg_sq") is exp_avg_sq:
                continue
            if "exp_avg" in s:
                exp_avg.copy_(s["exp_avg"])
                exp_avg_sq.copy_(s["exp_avg_sq"])
            else:  # Adam's own initial state
                exp_avg.zero_()
                exp_avg_sq.zero_()
                s["step"] = torch.zeros((), dtype=torch.float32)
            s["exp_avg"], s["exp_avg_sq"] = exp_avg, exp_avg_sq

    def applies(self) -> bool:
        """Whether this update takes the hand-derived step: the parameters still live in the
        flat tensor, or their storage was replaced and the backend still applies to the agent
        (then they are re-flattened)."""
        if all(p.data_ptr() == v.data_ptr() for p, v in zip(self.flat.params, self.views)):
            return True
        if not use_fast_backend(self.agent):  # e.g. .double() or moved off the CPU
            return False
        self._build()
        return True

    # ---- one minibatch ------------------------------------------------------------------
    def prepare(self, mb: RolloutBatch, masked: bool) -> Batch:
        adv = normalize_advantages(mb.advantages) if self.agent.config.normalize_advantages else mb.advantages
        index = onehot = None
        if self.categorical:
            index = mb.actions[:, None]
            onehot = torch.zeros(len(mb.actions), self.policy_head.weight.shape[0]).scatter_(1, index, 1.0)
        return Batch(mb.obs.expand(self.lanes, *mb.obs.shape), mb.actions, mb.old_log_probs[:, None],
                     mb.old_values[:, None], adv[:, None], mb.returns[:, None],
                     mb.masks if masked else None, index, onehot)

    def gradient(self, mb: Batch, clip: float, ent_coef: float) -> tuple[PPOLoss, float, Distribution]:
        """PPO's loss on `mb` (ppo.ppo_loss) and its gradient, written into `self.flat.grad`
        (every element); returns the loss's record, the gradient's norm and pi(.|s)."""
        c = self.agent.config
        trunk = trunk_forward(self.trunk, mb.obs)
        actor_features, critic_features = trunk[-1][0], trunk[-1][-1]
        out = torch.addmm(self.policy_head.bias, actor_features, self.policy_head.weight_t)
        value = torch.addmm(self.value_head.bias, critic_features, self.value_head.weight_t)
        # the head's own distribution class: log pi and H are the autograd backend's
        dist = Categorical(out, mb.masks) if self.categorical else DiagGaussian(out, self.log_std)
        if self.categorical:  # Categorical.log_prob, taken as a [B, 1] column
            log_prob = dist.logits.gather(1, mb.action_index)
        else:
            log_prob = dist.log_prob(mb.actions)[:, None]
        # without the entropy bonus a Categorical's H is only a diagnostic: `_epochs` computes
        # it for all steps at once (four more small ops per step otherwise, ~2% of a step)
        entropy = None if self.categorical and not ent_coef else dist.entropy()
        terms = ppo_loss(log_prob - mb.old_log_probs, mb.advantages, value,
                         mb.old_values, mb.returns, entropy, clip, c.clip_value, c.vf_coef, ent_coef)

        # backward: d loss / d log pi(a_i|s_i), d H_i and d V_i from the loss's terms
        n = value.shape[0]
        # d surrogate / d log pi = r A on the branch min() took: the clipped one is flat in r
        # outside [1 - eps, 1 + eps] and the same function inside it (a tie, where autograd's
        # two halves add up to r A); loss = -mean(surrogate) + ...
        d_log_prob = (terms.unclipped * (-1.0 / n)).masked_fill_(terms.unclipped > terms.clipped, 0.0)
        d_entropy = -terms.ent_coef / n  # the same for every sample
        d_value = value_loss_gradient(terms, value, mb.old_values, c.clip_value, terms.vf_coef / n)
        if self.categorical:
            log_probs = dist.logits  # log pi(.|s); about MASKED_LOGIT at a masked action, so p = 0
            probs = log_probs.exp()
            # d log pi(a|s) / d logits = onehot(a) - pi(.|s)
            d_out = (mb.onehot - probs).mul_(d_log_prob)
            if d_entropy:  # dH / d logits = -p (log p + H); 0 at masked actions (p = 0)
                d_out.sub_(torch.addcmul(probs * log_probs, probs, terms.entropy[:, None]), alpha=d_entropy)
        else:
            # log N(a; mu, std) = sum(-z^2 / 2 - log std - log sqrt(2 pi)), z = (a - mu) / std:
            # d / d mu = z / std, d / d log std = z^2 - 1; H = sum(log std) + const, dH / d log std = 1
            z = (mb.actions - dist.mean) / dist.std
            d_out = (z / dist.std).mul_(d_log_prob)
            torch.sum((z * z - 1.0).mul_(d_log_prob), 0, out=self.grad_log_std)
            self.grad_log_std.add_(d_entropy * n)

        d_features = torch.empty_like(trunk[-1])
        head_backward(self.policy_head, actor_features, d_out, d_features[0], accumulate=False)
        head_backward(self.value_head, critic_features, d_value, d_features[-1],
                      accumulate=self.shared)
        trunk_backward(self.trunk, trunk, d_features)
        return terms.record(), float(torch.linalg.vector_norm(self.flat.grad)), dist

    def gradient_step(self, mb: Batch, clip: float,
                      ent_coef: float) -> tuple[PPOLoss, float, Distribution]:
        record, grad_norm, dist = self.gradient(mb, clip, ent_coef)
        # torch.nn.utils.clip_grad_norm_: scale by max_norm / (norm + 1e-6) where that is < 1
        max_norm = self.agent.config.max_grad_norm
        if max_norm > 0 and max_norm / (grad_norm + 1e-6) < 1.0:
            self.flat.grad.mul_(max_norm / (grad_norm + 1e-6))
        if self.agent.finite_step(grad_norm):  # NaN/inf: skipped and counted
            self.adam.step()
        return record, grad_norm, dist

    # ---- PPO.learn ----------------------------------------------------------------------
    def minibatches(self, masked: bool) -> Iterator[Batch]:
        """One epoch of `RolloutBuffer.minibatches(batch_size, agent.rng)`, prepared."""
        buf, rng, batch_size = self.agent.buffer, self.agent.rng, self.agent.config.batch_size
        n = buf.n_steps * buf.n_envs
        if batch_size < n:
            for mb in buf.minibatches(batch_size, rng):
                yield self.prepare(mb, masked)
            return
        rng.permutation(n)  # the draw minibatches() makes, so the RNG stream stays the same
        if self._whole is None:  # prepared once per learn(): its order does not change a mean
            columns = (buf.obs, buf.actions, buf.log_probs, buf.values, buf.advantages, buf.returns,
                       buf.action_masks if masked else None)
            self._whole = self.prepare(RolloutBatch(*(
                None if v is None else torch.from_numpy(v.reshape(n, *v.shape[2:])) for v in columns)),
                masked)
        yield self._whole

    def learn(self) -> dict[str, float]:
        """`PPO.learn`, step for step: same minibatches, schedules, early stop and metrics."""
        agent = self.agent
        if not agent.buffer.ready:
            raise RuntimeError("call compute_returns_and_advantages() before learning")
        self.share_optimizer_state()
        self.adam.step_count.copy_(agent.optimizer.state[self.flat.params[0]]["step"])
        lr = agent.scheduled_lr()
        self.adam.lr = lr
        ent_coef = agent.scheduled_ent_coef()
        clip = agent.scheduled_clip()
        masks = agent.buffer.action_masks
        masked = masks is not None and not masks.all()
        with torch.inference_mode():  # skips autograd's bookkeeping even for ops on no-grad tensors
            records, grad_norms, entropy, epochs_run = self._epochs(clip, ent_coef, masked)
            metrics = loss_metrics(records, clip, entropy)
        metrics["optim/grad_norm"] = sum(grad_norms) / len(grad_norms)
        for p in self.flat.params:  # torch Adam keeps one step count per parameter
            agent.optimizer.state[p]["step"].copy_(self.adam.step_count)
        metrics.update(agent.update_context(lr, clip, ent_coef, epochs_run, fast=True))
        return metrics

    def _epochs(self, clip: float, ent_coef: float,
                masked: bool) -> tuple[list[PPOLoss], list[float], Tensor | None, int]:
        """PPO.learn's epochs: the steps' losses and gradient norms, the Categorical's entropy
        of every step where the steps left it out (else None), and the epochs run."""
        c = self.agent.config
        self._whole = None
        records: list[PPOLoss] = []
        grad_norms: list[float] = []
        dists: list[Distribution] = []
        epochs_run = 0
        for _ in range(c.n_epochs):
            epoch_start = len(records)
            for mb in self.minibatches(masked):
                record, grad_norm, dist = self.gradient_step(mb, clip, ent_coef)
                records.append(record)
                grad_norms.append(grad_norm)
                dists.append(dist)
            epochs_run += 1
            if c.target_kl is not None and epoch_kl(records[epoch_start:]) > c.target_kl:
                break
        self._whole = None
        entropy = None
        if records[0].entropy is None:  # the Categorical's H, left out of the steps (gradient)
            masks = None if dists[0].mask is None else torch.cat([d.mask for d in dists])
            entropy = Categorical(torch.cat([d.logits for d in dists]), masks).entropy()
        return records, grad_norms, entropy, epochs_run
