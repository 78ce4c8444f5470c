"""gSDE (use_sde=true): the exploration matrix is held between draws, actions are Gaussian with
the per-state variance log_prob assumes, the agent draws once per rollout or every
sde_sample_freq steps, and ortho_init=false is PyTorch's default initialisation."""

from __future__ import annotations

import numpy as np
import pytest
import torch
from gymnasium import spaces

from rlplaybook.experiment import run
from rlplaybook.nets import ActorCritic
from rlplaybook.nets.heads import StateDependentGaussianHead

OBS, ACT = spaces.Box(-1.0, 1.0, (3,), np.float32), spaces.Box(-2.0, 2.0, (2,), np.float32)
QUIET = {"tensorboard": False, "progress": "off", "alerts": False, "eval_episodes": 1}


def sde_net(**kwargs) -> ActorCritic:
    torch.manual_seed(0)
    return ActorCritic(OBS, ACT, hidden_sizes=(16,), sde=True, log_std_init=-1.0, seed=0, **kwargs)


def test_the_matrix_is_held_until_redrawn_and_log_prob_is_the_per_state_gaussian():
    net = sde_net()
    assert isinstance(net.action_head, StateDependentGaussianHead) and net.fast_actor is None
    obs = np.random.default_rng(1).uniform(-1, 1, (4, 3)).astype(np.float32)
    net.action_head.resample_noise(4, np.random.default_rng(2))
    first, again = net.act(obs), net.act(obs)
    np.testing.assert_array_equal(first.actions, again.actions)  # same states, same W: same actions
    net.action_head.resample_noise(4, np.random.default_rng(3))
    assert not np.allclose(net.act(obs).actions, first.actions)

    with torch.no_grad():
        features = net._actor_trunk.forward(torch.as_tensor(obs))
        head = net.action_head
        mean = features @ head.mean.weight.T + head.mean.bias
        std_matrix = head.log_std.exp()
        want = mean + torch.einsum("bf,bfa->ba", features, head.noise * std_matrix)
        np.testing.assert_allclose(net.act(obs).actions, want.numpy(), rtol=1e-5, atol=1e-6)
        std = ((features**2) @ (std_matrix**2) + 1e-6).sqrt()
        normal = torch.distributions.Normal(mean, std)
        dist = head(features)
        np.testing.assert_allclose(dist.log_prob(want).numpy(), normal.log_prob(want).sum(-1).numpy(), rtol=1e-5)
        np.testing.assert_allclose(dist.entropy().numpy(), normal.entropy().sum(-1).numpy(), rtol=1e-5)


def test_draws_of_the_matrix_have_the_variance_log_prob_assumes():
    net = sde_net()
    n = 20_000
    obs = np.tile(np.array([[0.3, -0.5, 0.9]], np.float32), (n, 1))  # one state, n draws of W
    net.action_head.resample_noise(n, np.random.default_rng(4))
    result = net.act(obs)
    with torch.no_grad():
        dist, _ = net.dist_and_value(obs[:1])
    np.testing.assert_allclose(result.actions.mean(0), dist.mean[0].numpy(), atol=4 * dist.std.max().item() / n**0.5)
    np.testing.assert_allclose(result.actions.std(0), dist.std[0].numpy(), rtol=0.03)


def test_the_gradient_reaches_the_std_matrix_and_not_through_the_features():
    net = sde_net()
    obs = torch.rand(8, 3)
    dist, _ = net.dist_and_value(obs)
    actions = dist.mean.detach() + 0.3
    dist.log_prob(actions).sum().backward()
    assert net.action_head.log_std.grad is not None and net.action_head.log_std.grad.abs().sum() > 0
    # phi is detached in the std: the trunk's gradient comes from the mean alone
    net.zero_grad()
    dist, _ = net.dist_and_value(obs)
    (dist.log_std.sum()).backward()
    assert all(p.grad is None or p.grad.abs().sum() == 0 for p in net.actor_encoder.parameters())


@pytest.mark.parametrize("freq,per_rollout", [(-1, [0]), (4, [0, 4])])
def test_the_agent_draws_once_per_rollout_or_every_k_steps(freq, per_rollout, tmp_path, monkeypatch):
    drawn_at = []
    original = StateDependentGaussianHead.resample_noise

    def spy(head, n, rng):
        drawn_at.append(agent_ref[0].buffer.pos)
        original(head, n, rng)

    agent_ref = []
    build = run.build_agent

    def build_and_keep(*args, **kwargs):
        agent_ref.append(build(*args, **kwargs))
        return agent_ref[0]

    monkeypatch.setattr(StateDependentGaussianHead, "resample_noise", spy)
    monkeypatch.setattr(run, "build_agent", build_and_keep)
    spec = run.resolve("ppo", "Pendulum-v1", sets={**QUIET, "use_sde": True, "sde_sample_freq": freq,
                                                    "n_envs": 2, "n_steps": 8, "batch_size": 16},
                       flags={"total_steps": 64, "seed": 0})
    run.train(spec, str(tmp_path / "run"), console=False)
    assert drawn_at == per_rollout * 4  # 64 steps = 4 rollouts of 8 steps x 2 envs
    assert agent_ref[0].fast_update is None  # the hand-derived update does not cover gSDE


def test_ortho_init_false_is_pytorchs_default_init():
    torch.manual_seed(0)
    default = ActorCritic(OBS, ACT, hidden_sizes=(16,), ortho_init=False, seed=0)
    torch.manual_seed(0)
    ortho = ActorCritic(OBS, ACT, hidden_sizes=(16,), seed=0)
    mean = default.action_head.mean.weight
    # PyTorch's Linear default: U(-1/sqrt(fan_in), 1/sqrt(fan_in)); the orthogonal policy head
    # has gain 0.01, so its weights are ~100x smaller
    assert mean.abs().max() <= 1 / 16**0.5 and mean.abs().max() > 0.05
    assert ortho.action_head.mean.weight.abs().max() < 0.02
    assert (default.value_head.bias != 0).any() and (ortho.value_head.bias == 0).all()
