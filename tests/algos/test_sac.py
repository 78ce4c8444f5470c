"""SAC: twin critics in one pass, the tanh-Gaussian actor, the temperature and its clamp,
and (slow) the continuous probes and Pendulum."""

from __future__ import annotations

import numpy as np
import pytest
import torch
from gymnasium import spaces
from learning import assert_learns

from rlplaybook.algos.sac import SAC, SACConfig
from rlplaybook.core.config import apply_overrides, validate
from rlplaybook.experiment.probe import applicable_probes, run_probe
from rlplaybook.nets.q_networks import SquashedGaussianActor, TwinQ

OBS = spaces.Box(-np.inf, np.inf, (3,), np.float32)
ACTIONS = spaces.Box(np.array([-2.0, 0.0], np.float32), np.array([2.0, 1.0], np.float32))


def sac_agent(**sets):
    torch.manual_seed(0)
    config = validate(apply_overrides(SACConfig(), {"hidden_sizes": (32, 32), **sets}))
    return SAC(config, OBS, ACTIONS, n_envs=1, seed=0, total_steps=1_000)


def fill(agent, steps=300, seed=0):
    rng = np.random.default_rng(seed)
    for _ in range(steps):
        obs = rng.normal(size=(1, 3)).astype(np.float32)
        action = agent.random_actions(1)
        agent.buffer.add(obs, agent.stored_action(action), -np.abs(obs[:, :1]).sum(1),
                         obs * 0.9, np.zeros(1, bool), np.zeros(1, bool))


def test_twin_critics_in_one_pass_equal_two_separate_mlps():
    critic = TwinQ(OBS, 2, (8, 8))
    obs, action = torch.randn(5, 3), torch.rand(5, 2)
    q = critic(obs, action)
    assert q.shape == (2, 5)
    x = torch.cat([obs, action], 1)
    for member in range(2):
        h = x
        for i, layer in enumerate(critic.layers):
            h = h @ layer.weight[member] + layer.bias[member]
            h = torch.relu(h) if i < len(critic.layers) - 1 else h
        torch.testing.assert_close(q[member], h.squeeze(-1))
    assert not torch.allclose(q[0], q[1])  # independently initialised


def test_actor_samples_inside_the_unit_box_and_agent_maps_to_the_env_bounds():
    actor = SquashedGaussianActor(OBS, 2, (16,))
    action, log_prob = actor(torch.randn(1000, 3)).rsample_with_log_prob()
    assert action.abs().max() <= 1.0 and torch.isfinite(log_prob).all()
    agent = sac_agent(learning_starts=0)
    env_actions = np.stack([agent.act(np.zeros((1, 3), np.float32))[0] for _ in range(300)])
    assert ACTIONS.contains(env_actions.min(0)) and ACTIONS.contains(env_actions.max(0))
    assert env_actions[:, 0].min() < -0.5 and env_actions[:, 0].max() > 0.5  # spans [-2, 2]
    np.testing.assert_allclose(agent.box.to_env(agent.stored_action(env_actions)), env_actions, atol=1e-5)


def test_target_entropy_defaults_to_minus_action_dim_and_alpha_learns_towards_it():
    agent = sac_agent(lr=3e-3)
    assert agent.target_entropy == -2.0
    fill(agent)
    alphas = []
    for _ in range(200):
        agent.gradient_steps += 1
        stats = agent.learn(agent.buffer.sample(64), record=True)
        alphas.append(float(stats["sac/alpha"]))
    # the initial policy's entropy is far above -2, so L(alpha) pushes alpha down
    assert alphas[-1] < alphas[0] * 0.7
    assert set(stats) >= {"sac/actor_loss", "sac/critic1_loss", "sac/critic2_loss",
                          "sac/policy_entropy", "sac/policy_std_mean"}


def test_alpha_stays_inside_its_clamp():
    agent = sac_agent(lr=0.5, alpha_init=0.5, alpha_min=0.4, alpha_max=0.6)
    fill(agent)
    for _ in range(30):
        agent.gradient_steps += 1
        agent.learn(agent.buffer.sample(64), record=False)
        assert 0.4 - 1e-6 <= float(agent.log_alpha.detach().exp()) <= 0.6 + 1e-6
    fixed = sac_agent(learn_alpha=False, alpha_init=0.2)
    fill(fixed)
    fixed.learn(fixed.buffer.sample(64), record=False)
    assert float(fixed.log_alpha.detach().exp()) == pytest.approx(0.2)


def test_target_critics_follow_polyak_averaging():
    agent = sac_agent(tau=0.25)
    fill(agent)
    before = agent.critic_target_params.data.clone()
    agent.gradient_steps = 1
    agent.learn(agent.buffer.sample(32), record=False)
    online = agent.critic_optimizer.flat.data
    torch.testing.assert_close(agent.critic_target_params.data, 0.75 * before + 0.25 * online)


@pytest.mark.slow
def test_sac_passes_the_continuous_probes():
    """Budget: SAC.probe_settings (1,500 env steps) per probe, 5 probes; ~1 min."""
    names = applicable_probes("sac")
    assert len(names) == 5 and all(n.endswith("Continuous") for n in names)
    failures = [r["message"] for r in (run_probe("sac", n, seed=0) for n in names) if not r["passed"]]
    assert not failures


@pytest.mark.slow
def test_sac_holds_pendulum_at_the_end_of_8k_steps():
    """The shipped preset (64x64, lr 1e-3, batch 128) cut to 8,000 env steps (its 20,000 are
    for the benchmark; SAC swings Pendulum up by ~3-5k steps), seeds 0-2, final greedy
    evaluation of 10 episodes: median >= -200, none below -400 (a seed that never learned
    ends near -1,200). Seeds 0-2 ended at -146, -155, -132 here; ~1-3 min per seed."""
    assert_learns("sac", "Pendulum-v1", seeds=(0, 1, 2), steps=8_000, median=-200, floor=-400,
                  sets={"eval_every": 0})
