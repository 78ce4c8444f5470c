"""PPO's gradient step derived by hand, for the common small feed-forward ActorCritic.

PPO on small MLPs spends nearly all its time in gradient steps, and there autograd's per-node
bookkeeping and the optimizer's per-parameter ops cost about as much as the arithmetic. This
module computes the same loss as `PPO.learn`,

    loss = -mean(min(r A, clip(r, 1 - eps, 1 + eps) A)) + c_v mean((V - R)^2) - c_e mean(H),

and its gradient in closed form, writes the gradient straight into one flat buffer
(off_policy.FlatParameters, laid out so that the actor's and the critic's weights of each trunk
layer are adjacent and run as one batched matmul), clips it by global norm and takes one fused
Adam step on the flat tensors (off_policy.FlatAdam). The flat Adam moments *are* the agent's
torch.optim.Adam state (its per-parameter tensors become views of them), so
`agent.optimizer.state_dict()` stays the checkpoint format and either path can take the next step.

Results equal the autograd path's up to float rounding: the same formulas, evaluated in another
order (the means' 1/B folded into the advantages, actor and critic in one batched matmul, and a
minibatch holding the whole rollout taken in stored order, since a mean does not depend on it).

Covered (`supports_fast_update`): feed-forward ActorCritic on flat float Box observations,
MLP trunks of Linear + tanh or relu (separate or shared), a Categorical head or an
unsquashed Gaussian one (state-independent log-std), float32 on the CPU, clip_value None,
torch.optim.Adam without weight decay. Everything else, and a rollout in which some action
was masked (`FastPPOUpdate.applies`), goes through autograd in `PPO.learn`.
"""
from __future__ import annotations

from collections.abc import Iterator
from typing import NamedTuple

import torch
from torch import Tensor, nn

from rlplaybook.algos.ppo import approx_kl
from rlplaybook.buffers.rollout import RolloutBatch
from rlplaybook.core.schedules import anneal
from rlplaybook.nets.distributions import LOG_SQRT_2PI
from rlplaybook.nets.fast_act import supports_fast_act
from rlplaybook.nets.flat import FlatAdam, FlatParameters
from rlplaybook.nets.heads import CategoricalHead

# the activations' own backward kernels: one op each, from the activation's output y
TANH_BACKWARD = torch.ops.aten.tanh_backward.default  # dx = dy * (1 - y^2)
RELU_BACKWARD = torch.ops.aten.threshold_backward.default  # dx = dy * [y > 0]


def supports_fast_update(agent) -> bool:
    """Whether `FastPPOUpdate` computes what `PPO.learn`'s autograd path does."""
    opt, c = agent.optimizer, agent.config
    groups = opt.param_groups
    plain_adam = (
        type(opt) is torch.optim.Adam
        and len(groups) == 1
        and [id(p) for p in groups[0]["params"]] == [id(p) for p in agent.net.parameters()]
        and groups[0]["weight_decay"] == 0
        and not (groups[0]["amsgrad"] or groups[0]["maximize"] or groups[0]["differentiable"])
    )
    float32 = all(p.dtype == torch.float32 for p in agent.net.parameters())  # FlatParameters' dtype
    # supports_fast_act: feed-forward, flat Box obs, tanh/relu MLPs without LayerNorm,
    # Categorical or unsquashed Gaussian head, on the CPU (the acting mirror's networks)
    return supports_fast_act(agent.net) and float32 and plain_adam and c.clip_value is None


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


def trunk_forward(layers: list[Linear], x: Tensor, lanes: int) -> list[Tensor]:
    """[x, y_1, ..., y_L], each [lanes, B, width]: the outputs the backward pass needs."""
    h = x.expand(lanes, *x.shape)  # every lane reads the observations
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
    """A minibatch laid out for the hand-derived step: per-sample columns [B, 1], advantages
    normalised (when configured), and the 1/B of the loss's means folded in where it is used."""

    obs: Tensor
    actions: Tensor  # Categorical: [B, 1] int64; Gaussian: [B, d]
    onehot: Tensor | None  # Categorical: onehot(a) [B, n]
    old_log_probs: Tensor
    advantages: Tensor
    advantages_over_b: Tensor  # A / B
    returns: Tensor


class StepRecord(NamedTuple):
    """What one gradient step leaves for the diagnostics (reduced once, after the epochs)."""

    log_ratio: Tensor  # log pi(a|s) - log pi_old(a|s), [B, 1]
    advantages: Tensor
    value_error: Tensor  # V - R
    entropy: Tensor  # Categorical: log pi(.|s) [B, n]; Gaussian: H (0-d, the same for all s)
    grad_norm: float  # before clipping


class FastPPOUpdate:
    """`PPO.learn` without autograd, for an agent with `supports_fast_update(agent)`.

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
        """Whether this rollout can take the hand-derived step: no action was masked (this
        Categorical has no masks), and the parameters still live in the flat tensor
        (re-flattened here if their storage was replaced on the CPU)."""
        masks = self.agent.buffer.action_masks
        if masks is not None and not masks.all():
            return False
        if all(p.data_ptr() == v.data_ptr() for p, v in zip(self.flat.params, self.views)):
            return True
        if not supports_fast_update(self.agent):
            return False
        self._build()
        return True

    # ---- one minibatch ------------------------------------------------------------------
    def prepare(self, mb: RolloutBatch) -> Batch:
        adv = mb.advantages
        if self.agent.config.normalize_advantages:  # parameter-free: no gradient flows through it
            adv = (adv - adv.mean()) / (adv.std() + 1e-8)
        adv = adv[:, None]
        if self.categorical:
            actions = mb.actions[:, None]
            onehot = torch.zeros(len(actions), self.policy_head.weight.shape[0]).scatter_(1, actions, 1.0)
        else:
            actions, onehot = mb.actions, None
        return Batch(mb.obs, actions, onehot, mb.old_log_probs[:, None], adv, adv / len(adv),
                     mb.returns[:, None])

    def gradient(self, mb: Batch, clip: float, ent_coef: float) -> StepRecord:
        """The PPO loss's gradient on `mb`, written into `self.flat.grad` (every element)."""
        trunk = trunk_forward(self.trunk, mb.obs, self.lanes)
        actor_features, critic_features = trunk[-1][0], trunk[-1][-1]
        out = torch.addmm(self.policy_head.bias, actor_features, self.policy_head.weight_t)
        value = torch.addmm(self.value_head.bias, critic_features, self.value_head.weight_t)

        if self.categorical:
            log_probs = torch.log_softmax(out, 1)
            log_prob = log_probs.gather(1, mb.actions)
        else:  # log N(a; mu, std) = sum(-z^2 / 2 - log std - log sqrt(2 pi)), z = (a - mu) / std
            std = self.log_std.exp()
            z = (mb.actions - out) / std
            log_prob = (-0.5 * z * z - self.log_std - LOG_SQRT_2PI).sum(1, keepdim=True)
        log_ratio = log_prob - mb.old_log_probs
        ratio = log_ratio.exp()
        # d loss / d log pi(a_i|s_i) = -w_i, from -mean(min(r A, clip(r) A)) and dr / d log pi = r:
        # w = r A / B where r A is the minimum (autograd splits a tie between the two terms and
        # clip passes its half inside the range), else 0 (the clipped term is flat there)
        w = ratio * mb.advantages_over_b
        w.masked_fill_(w > ratio.clamp(1.0 - clip, 1.0 + clip) * mb.advantages_over_b, 0.0)

        n = len(w)
        if self.categorical:
            probs = log_probs.exp()
            # d log pi(a|s) / d logits = onehot(a) - softmax(logits), so d loss / d logits = w (p - onehot)
            d_out = (probs - mb.onehot).mul_(w)
            if ent_coef:  # H = -sum p log p, dH / d logits = -p (log p + H)
                p_log_p = probs * log_probs
                entropy = -p_log_p.sum(1, keepdim=True)
                d_out.add_(torch.addcmul(p_log_p, probs, entropy), alpha=ent_coef / n)
            entropy_record = log_probs
        else:
            # d log N / d mu = z / std, d log N / d log std = z^2 - 1, each times -w;
            # H = sum(1/2 + log sqrt(2 pi) + log std), dH / d log std = 1
            d_out = (z / std).mul_(w).neg_()
            torch.sum(torch.addcmul(w, w, z * z, value=-1.0), 0, out=self.grad_log_std)
            self.grad_log_std.sub_(ent_coef)
            entropy_record = (0.5 + LOG_SQRT_2PI + self.log_std).sum()

        value_error = value - mb.returns
        d_value = value_error * (2.0 * self.agent.config.vf_coef / n)  # d/dV of c_v mean((V - R)^2)
        d_features = torch.empty_like(trunk[-1])
        head_backward(self.policy_head, actor_features, d_out, d_features[0], accumulate=False)
        head_backward(self.value_head, critic_features, d_value, d_features[-1], accumulate=self.shared)
        trunk_backward(self.trunk, trunk, d_features)
        grad_norm = float(torch.linalg.vector_norm(self.flat.grad))
        return StepRecord(log_ratio, mb.advantages, value_error, entropy_record, grad_norm)

    def gradient_step(self, mb: Batch, clip: float, ent_coef: float) -> StepRecord:
        record = self.gradient(mb, clip, ent_coef)
        # torch.nn.utils.clip_grad_norm_: scale by max_norm / (norm + 1e-6) where that is < 1
        max_norm = self.agent.config.max_grad_norm
        if max_norm > 0 and max_norm / (record.grad_norm + 1e-6) < 1.0:
            self.flat.grad.mul_(max_norm / (record.grad_norm + 1e-6))
        if self.agent.finite_step(record.grad_norm):  # NaN/inf: skipped and counted
            self.adam.step()
        return record

    # ---- PPO.learn ----------------------------------------------------------------------
    def minibatches(self) -> Iterator[Batch]:
        """One epoch of `RolloutBuffer.minibatches(batch_size, agent.rng)`, prepared."""
        buf, rng, batch_size = self.agent.buffer, self.agent.rng, self.agent.config.batch_size
        n = buf.n_steps * buf.n_envs
        if batch_size < n:
            for mb in buf.minibatches(batch_size, rng):
                yield self.prepare(mb)
            return
        rng.permutation(n)  # the draw minibatches() makes, so the RNG stream stays the same
        if self._whole is None:  # prepared once per learn(): its order does not change a mean
            obs, actions, log_probs, advantages, returns = (
                torch.from_numpy(v.reshape(n, *v.shape[2:]))
                for v in (buf.obs, buf.actions, buf.log_probs, buf.advantages, buf.returns))
            self._whole = self.prepare(RolloutBatch(obs, actions, log_probs, None, advantages, returns, None))
        yield self._whole

    def learn(self) -> dict[str, float]:
        """`PPO.learn`, step for step: same minibatches, schedules, early stop and metrics."""
        agent = self.agent
        c = agent.config
        if not agent.buffer.ready:
            raise RuntimeError("call compute_returns_and_advantages() before learning")
        self.share_optimizer_state()
        self.adam.step_count.copy_(agent.optimizer.state[self.flat.params[0]]["step"])
        lr = agent.scheduled_lr()
        self.adam.lr = lr
        ent_coef = agent.scheduled_ent_coef()
        clip = anneal(c.clip_schedule, c.clip_eps, 0.0, agent.progress) or 1e-8
        with torch.inference_mode():  # skips autograd's bookkeeping even for ops on no-grad tensors
            records, epochs_run = self._epochs(clip, ent_coef)
            metrics = self._metrics(records, clip)
        for p in self.flat.params:  # torch Adam keeps one step count per parameter
            agent.optimizer.state[p]["step"].copy_(self.adam.step_count)
        metrics.update(agent.update_context(lr, clip, ent_coef, epochs_run))
        return metrics

    def _epochs(self, clip: float, ent_coef: float) -> tuple[list[StepRecord], int]:
        c = self.agent.config
        self._whole = None
        records: list[StepRecord] = []
        epochs_run = 0
        for _ in range(c.n_epochs):
            epoch_start = len(records)
            for mb in self.minibatches():
                records.append(self.gradient_step(mb, clip, ent_coef))
            epochs_run += 1
            if c.target_kl is not None and approx_kl(
                    torch.cat([r.log_ratio for r in records[epoch_start:]])) > c.target_kl:
                break
        self._whole = None
        return records, epochs_run

    def _metrics(self, records: list[StepRecord], clip: float) -> dict[str, float]:
        """PPO.learn's loss and KL diagnostics, from all the steps' records at once."""
        sizes = [len(r.log_ratio) for r in records]
        log_ratio = torch.cat([r.log_ratio for r in records])
        adv = torch.cat([r.advantages for r in records])
        ratio = log_ratio.exp()
        surrogate = torch.minimum(ratio * adv, ratio.clamp(1.0 - clip, 1.0 + clip) * adv)
        if self.categorical:
            log_probs = torch.cat([r.entropy for r in records])
            entropy = mean_of_means(-(log_probs.exp() * log_probs).sum(1), sizes)
        else:  # one value per minibatch
            entropy = float(torch.stack([r.entropy for r in records]).mean())
        return {
            "ppo/policy_loss": -mean_of_means(surrogate, sizes),
            "ppo/value_loss": mean_of_means(torch.cat([r.value_error for r in records]) ** 2, sizes),
            "ppo/entropy": entropy,
            "ppo/approx_kl": approx_kl(log_ratio),
            "ppo/kl_mean": float(-log_ratio.mean()),  # k1 estimator of KL(old || new)
            "ppo/clip_fraction": float(((ratio - 1.0).abs() > clip).float().mean()),
            "optim/grad_norm": sum(r.grad_norm for r in records) / len(records),
        }


def mean_of_means(values: Tensor, sizes: list[int]) -> float:
    """The mean over minibatches of each one's mean (how PPO.learn averages its losses), from
    the minibatches' values concatenated."""
    if len(set(sizes)) == 1:  # equal sizes: the mean of means is the mean
        return float(values.mean())
    return float(torch.stack([chunk.mean() for chunk in values.split(sizes)]).mean())
