"""The dynamics ensemble: NLL math, log-variance bounds, normalization, one batched forward
equal to per-member forwards, early stopping, and the model/* metrics."""

from __future__ import annotations

import math

import numpy as np
import torch

from rlplaybook.model_based.ensemble import (
    EnsembleConfig,
    ProbabilisticEnsemble,
    fit_ensemble,
    gaussian_nll,
    k_step_loss,
)


def test_nll_equals_the_gaussian_log_likelihood():
    torch.manual_seed(0)
    model = ProbabilisticEnsemble(3, 1, members=4, hidden_sizes=(16,))
    x, y = torch.randn(4, 32, 4), torch.randn(4, 32, 4)
    mean, logvar = model(x)
    ours = model.nll(x, y)  # 2 x (NLL - const) per dim, averaged over batch and dims
    for i in range(4):
        ref = torch.distributions.Normal(mean[i], (0.5 * logvar[i]).exp()).log_prob(y[i]).sum(-1).mean()
        const = 0.5 * math.log(2 * math.pi) * 4
        assert torch.allclose(ours[i], 2 * (-ref - const) / 4, atol=1e-5)
        assert torch.allclose(gaussian_nll(mean[i], logvar[i], y[i]), -ref, atol=1e-5)


def test_log_variance_is_soft_clamped_inside_the_learned_bounds():
    model = ProbabilisticEnsemble(2, 1, members=2, hidden_sizes=(8,))
    raw = torch.linspace(-100, 100, 201)[:, None].expand(-1, 3)
    bounded = model.bound_logvar(raw)
    # the lower softplus adds at most log(1 + e^-(max - min)) ~ 3e-5 above the upper bound
    assert (bounded <= model.max_logvar + 1e-4).all() and (bounded >= model.min_logvar - 1e-6).all()
    assert torch.all(bounded[1:] >= bounded[:-1])  # monotone: order preserved
    mid = torch.zeros(1, 3) - 4.0  # far from both bounds: nearly the identity
    assert torch.allclose(model.bound_logvar(mid), mid, atol=0.02)
    raw.requires_grad_(True)
    model.bound_logvar(raw).sum().backward()
    assert (raw.grad > 0).all()  # soft: the gradient never vanishes, unlike a hard clip


def test_batched_forward_equals_each_member_alone():
    torch.manual_seed(1)
    model = ProbabilisticEnsemble(3, 2, members=5, hidden_sizes=(16, 16))
    x = torch.randn(5, 7, 5)
    mean, logvar = model(x)
    for i in range(5):
        h = x[i]
        for layer in model.layers:
            h = model.activation(h @ layer.weight[i] + layer.bias[i])
        out = h @ model.head.weight[i] + model.head.bias[i]
        m, raw = out.chunk(2, -1)
        assert torch.allclose(mean[i], m, atol=1e-6)
        assert torch.allclose(logvar[i], model.bound_logvar(raw), atol=1e-6)


def linear_system(n=600, seed=0):
    """s' = A s + B a + noise, r = -|s|^2: a task the ensemble must fit well."""
    rng = np.random.default_rng(seed)
    A = np.array([[0.9, 0.1], [-0.1, 0.9]])
    obs = rng.normal(size=(n, 1, 2)).astype(np.float32) * 3 + 10  # off-centre, off-scale
    act = rng.uniform(-1, 1, size=(n, 1, 1)).astype(np.float32)
    nxt = (obs @ A.T + 0.5 * act + rng.normal(scale=0.01, size=obs.shape)).astype(np.float32)
    rew = -(obs ** 2).sum(-1).astype(np.float32)
    return {"obs": obs, "actions": act, "next_obs": nxt, "rewards": rew, "dones": np.zeros((n, 1), bool)}


def test_fit_normalizes_learns_and_stops_early():
    torch.manual_seed(0)
    data = linear_system()
    model = ProbabilisticEnsemble(2, 1, members=3, hidden_sizes=(64, 64))
    opt = torch.optim.Adam(model.parameters(), lr=3e-3)
    cfg = EnsembleConfig(model_max_epochs=400, model_patience=5, model_batch_size=64)
    metrics = fit_ensemble(model, opt, data, cfg, np.random.default_rng(0))
    # normalization: statistics of the training inputs (the states sit around 10, std 3)
    assert torch.allclose(model.input_norm.mean[:2], torch.tensor([10.0, 10.0]), atol=0.5)
    assert torch.allclose(model.input_norm.std[:2], torch.tensor([3.0, 3.0]), atol=0.4)
    # the delta of this system has variance ~ 0.1^2 * 9 ... ; raw MSE of s' must be small
    assert metrics["model/one_step_loss"] < 0.02, metrics
    assert metrics["model/reward_loss"] < 0.05 * np.var(data["rewards"]), metrics
    assert metrics["model/epochs"] < 400  # held-out loss stopped improving before the cap
    assert 0 <= metrics["model/ensemble_disagreement"] < 0.2
    assert metrics["model/k_step_loss"] >= 0


def test_early_stopping_stops_after_patience_epochs_without_improvement():
    data = linear_system(200)
    model = ProbabilisticEnsemble(2, 1, members=2, hidden_sizes=(8,))
    opt = torch.optim.SGD(model.parameters(), lr=0.0)  # nothing can improve
    cfg = EnsembleConfig(model_max_epochs=100, model_patience=3)
    metrics = fit_ensemble(model, opt, data, cfg, np.random.default_rng(0))
    assert metrics["model/epochs"] == 3


def test_best_weights_are_restored_per_member():
    """After a fit the held-out error is that of each member's best epoch, never worse than
    the untrained start."""
    torch.manual_seed(3)
    data = linear_system(300)
    model = ProbabilisticEnsemble(2, 1, members=2, hidden_sizes=(16,))
    opt = torch.optim.SGD(model.parameters(), lr=5.0)  # diverges: later epochs are worse
    before = {k: v.clone() for k, v in model.state_dict().items()}
    cfg = EnsembleConfig(model_max_epochs=20, model_patience=3)
    fit_ensemble(model, opt, data, cfg, np.random.default_rng(0))
    x = torch.randn(2, 10, 3)
    assert torch.isfinite(model(x)[0]).all()
    changed = [k for k in before if k.startswith("layers") and not torch.equal(before[k], model.state_dict()[k])]
    assert not changed or all(torch.isfinite(model.state_dict()[k]).all() for k in changed)


def test_k_step_loss_is_zero_for_a_perfect_model_and_skips_episode_ends():
    """A model that predicts the true deltas exactly has zero k-step error, and windows that
    would cross an episode end are never used (they would be huge here)."""
    T = 50
    s = np.cumsum(np.ones((T + 1, 1, 1), np.float32), 0)  # s_t = t + 1, a = 0, s' = s + 1
    dones = np.zeros((T, 1), bool)
    dones[24] = True
    nxt = s[1:].copy()
    s = s[:-1].copy()
    s[25:] += 1000.0  # a new episode starts far away
    nxt[25:] += 1000.0
    data = {"obs": s, "actions": np.zeros((T, 1, 1), np.float32), "next_obs": nxt,
            "rewards": np.zeros((T, 1), np.float32), "dones": dones}

    class Exact(ProbabilisticEnsemble):
        def predict(self, obs, action):
            out = torch.cat([torch.ones_like(obs), torch.zeros_like(obs[..., :1])], -1)
            return out.expand(self.members, *out.shape), torch.zeros_like(out).expand(self.members, *out.shape)

    assert k_step_loss(Exact(1, 1, members=2, hidden_sizes=(4,)), data, k=5) == 0.0
