"""DQN family: Q-network heads (dueling, NoisyNet, bootstrapped), exploration schedules,
bootstrap masks, and (slow) CartPole and the probe envs for every variant."""

from __future__ import annotations

import numpy as np
import pytest
import torch
from gymnasium import spaces
from learning import assert_learns

from rlplaybook.algos.dqn import DQN, DQNConfig
from rlplaybook.core.agent import Transition
from rlplaybook.core.config import apply_overrides, validate
from rlplaybook.experiment.probe import applicable_probes, run_probe
from rlplaybook.nets.q_networks import NoisyLinear, QNetwork

VECTOR = spaces.Box(-1, 1, (4,), np.float32)


def dqn_agent(n_envs=1, **sets):
    """A DQN for 4-D observations and 2 actions, defaults (no preset) plus `sets`."""
    torch.manual_seed(0)
    config = validate(apply_overrides(DQNConfig(), sets))
    return DQN(config, VECTOR, spaces.Discrete(2), n_envs=n_envs, seed=0, total_steps=10_000)


# ---- networks ----------------------------------------------------------------------------
def test_noisy_linear_is_factorised_gaussian_noise_on_the_weights():
    layer = NoisyLinear(5, 3, sigma0=0.4)
    torch.nn.init.normal_(layer.weight_sigma)  # make the noise term large enough to see
    layer.reset_noise(torch.Generator().manual_seed(1))
    x = torch.randn(7, 5)
    f_in, f_out = layer.eps_in, layer.eps_out
    weight = layer.weight_mu + layer.weight_sigma * torch.outer(f_out, f_in)
    bias = layer.bias_mu + layer.bias_sigma * f_out
    torch.testing.assert_close(layer(x), x @ weight.T + bias)
    fresh = NoisyLinear(5, 3, sigma0=0.4)
    assert torch.allclose(fresh.weight_sigma, torch.full((3, 5), 0.4 / np.sqrt(5)))
    layer.noise_enabled = False
    torch.testing.assert_close(layer(x), x @ layer.weight_mu.T + layer.bias_mu)


def test_noise_changes_only_when_redrawn_and_never_in_evaluation():
    agent = dqn_agent(noisy=True, learning_starts=0)
    obs = np.random.default_rng(0).normal(size=(16, 4)).astype(np.float32)
    assert agent.numpy_q is None  # NoisyNets act through torch
    noisy_a = agent.q_values(obs, noise=True)
    np.testing.assert_array_equal(noisy_a, agent.q_values(obs, noise=True))
    agent.q_net.reset_noise()
    assert not np.array_equal(noisy_a, agent.q_values(obs, noise=True))
    greedy = agent.act(obs, deterministic=True)
    agent.q_net.reset_noise()
    np.testing.assert_array_equal(greedy, agent.act(obs, deterministic=True))


def test_dueling_heads_split_value_and_zero_mean_advantage():
    net = QNetwork(VECTOR, 3, (16,), dueling=True, n_heads=2)
    obs = torch.randn(10, 4)
    q = net(obs)
    assert q.shape == (10, 2, 3)
    value = net.value(net.encoder(obs))  # [B, K]
    torch.testing.assert_close(q.mean(-1), value)


def test_bootstrapped_heads_are_independent_rows_of_one_layer():
    net = QNetwork(VECTOR, 2, (16,), n_heads=4)
    obs = torch.randn(8, 4)
    q = net(obs)
    q[:, 1].sum().backward()  # only head 1's rows get a gradient
    grad = net.advantage.weight.grad.view(4, 2, -1).abs().sum(dim=(1, 2))
    assert grad[1] > 0 and torch.all(grad[[0, 2, 3]] == 0)


@pytest.mark.parametrize("sets", [{}, {"dueling": True, "bootstrap_heads": 3}, {"activation": "tanh"}])
def test_numpy_acting_path_matches_the_torch_network_and_follows_its_updates(sets):
    agent = dqn_agent(**sets)
    assert agent.numpy_q is not None
    obs = np.random.default_rng(0).normal(size=(9, 4)).astype(np.float32)
    with torch.no_grad():
        np.testing.assert_allclose(agent.q_values(obs, noise=False), agent.q_net(torch.from_numpy(obs)),
                                   rtol=1e-5, atol=1e-6)
        agent.optimizer.flat.data.add_(0.5)  # an in-place parameter change, like an Adam step
        np.testing.assert_allclose(agent.q_values(obs, noise=False), agent.q_net(torch.from_numpy(obs)),
                                   rtol=1e-5, atol=1e-6)


def test_image_observations_get_a_cnn_body():
    image = spaces.Box(0, 255, (4, 84, 84), np.uint8)
    net = QNetwork(image, 6, (64,))
    q = net(torch.zeros(2, 4, 84, 84, dtype=torch.uint8))
    assert q.shape == (2, 1, 6)


# ---- exploration and bootstrap masks ------------------------------------------------------
def test_epsilon_follows_the_seeds_cookbook_schedule():
    agent = dqn_agent(exploration_fraction=0.5)
    assert (agent.config.epsilon_start, agent.config.epsilon_end) == (0.3, 0.05)
    for steps, want in [(0, 0.3), (2_500, 0.175), (5_000, 0.05), (9_000, 0.05)]:
        agent.steps = steps
        assert agent.exploration_value() == pytest.approx(want)
    boltzmann = dqn_agent(exploration="boltzmann", exploration_fraction=1.0)
    boltzmann.steps = 5_000
    assert boltzmann.exploration_value() == pytest.approx(0.55)  # tau 1.0 -> 0.1


def test_epsilon_greedy_acts_randomly_at_rate_epsilon():
    agent = dqn_agent(n_envs=20_000, learning_starts=0, epsilon_start=0.4, epsilon_end=0.4)
    obs = np.zeros((20_000, 4), np.float32)
    greedy = agent.act(obs, deterministic=True)
    actions = agent.act(obs)
    # a random action equals the greedy one half the time (2 actions): mismatch = eps / 2
    assert np.mean(actions != greedy) == pytest.approx(0.2, abs=0.015)


def test_boltzmann_prefers_high_q_actions_less_as_temperature_rises():
    agent = dqn_agent(n_envs=5_000, learning_starts=0, exploration="boltzmann", temperature_start=0.05,
                      temperature_end=0.05)
    obs = np.random.default_rng(1).normal(size=(5_000, 4)).astype(np.float32)
    greedy = agent.act(obs, deterministic=True)
    cold = np.mean(agent.act(obs) == greedy)
    agent.config.temperature_start = agent.config.temperature_end = 100.0
    hot = np.mean(agent.act(obs) == greedy)
    assert cold > hot and hot == pytest.approx(0.5, abs=0.05)


def test_bootstrap_masks_are_bernoulli_p_and_heads_change_only_at_episode_ends():
    agent = dqn_agent(n_envs=4, bootstrap_heads=5, bootstrap_mask_p=0.8, learning_starts=0)
    agent.active_head = np.zeros(4, dtype=np.int64)
    masks = []
    for t in range(500):
        done = np.array([t % 10 == 9, False, False, False])
        before = agent.active_head.copy()
        extras = agent.transition_extras(Transition(None, None, None, None, done, np.zeros(4, bool)))
        masks.append(extras["head_mask"])
        assert np.array_equal(agent.active_head[1:], before[1:])  # no episode ended there
    assert np.mean(masks) == pytest.approx(0.8, abs=0.02)
    assert agent.active_head[1:].tolist() == [0, 0, 0]
    # env 0 redrew its head at each of its 50 episode ends: all 5 heads get used
    agent.active_head[:] = 0
    seen = set()
    for _ in range(60):
        agent.transition_extras(Transition(None, None, None, None, np.ones(4, bool), np.zeros(4, bool)))
        seen.add(int(agent.active_head[0]))
    assert seen == set(range(5))


def test_acting_uses_the_episodes_head():
    agent = dqn_agent(bootstrap_heads=3, learning_starts=0, exploration="greedy")
    obs = np.random.default_rng(2).normal(size=(1, 4)).astype(np.float32)
    q = agent.q_values(obs, noise=False)[0]  # [K, A]
    for head in range(3):
        agent.active_head = np.array([head])
        assert agent.act(obs)[0] == int(q[head].argmax())


# ---- learning -----------------------------------------------------------------------------
VARIANTS = {
    "vanilla": {"double_q": False},
    "double": {"double_q": True},
    "dueling": {"dueling": True},
    "prioritized": {"prioritized": True},
    "noisy": {"noisy": True, "exploration": "greedy"},
    "bootstrapped": {"bootstrap_heads": 5, "exploration": "greedy"},
}


@pytest.mark.slow
@pytest.mark.parametrize("variant", sorted(VARIANTS))
def test_every_dqn_variant_passes_the_discrete_probes(variant):
    """Budget: DQN.probe_settings (2,000 env steps) per probe, 5 probes; ~25 s per variant."""
    names = applicable_probes("dqn")
    assert len(names) == 5 and not any(n.endswith("Continuous") for n in names)
    failures = [r["message"] for r in (run_probe("dqn", n, seed=0, overrides=VARIANTS[variant])
                                       for n in names) if not r["passed"]]
    assert not failures


@pytest.mark.slow
def test_dqn_holds_cartpole_at_the_end_of_its_budget_on_every_seed():
    """The shipped preset, its full 50,000-step budget, seeds 0-2 fixed before looking: the
    *final* greedy evaluation (10 episodes, no early stop) must be >= 475 in the median and
    no seed may end below 400 (seeds 0-7 all end at 500 here; the floor leaves room for
    another machine's rounding, not for a collapse). The old preset ended at 59 / 500 / 36
    on these seeds. ~1 min per seed on 2 cores."""
    assert_learns("dqn", "CartPole-v1", seeds=(0, 1, 2), steps=50_000, median=475, floor=400)
