"""TD3: target policy smoothing, delayed actor and target updates, exploration noise, and
(slow) the continuous probes and Pendulum."""

from __future__ import annotations

import numpy as np
import pytest
import torch
from gymnasium import spaces
from learning import assert_learns

from rlplaybook.algos.td3 import TD3, TD3Config
from rlplaybook.core.config import apply_overrides, validate
from rlplaybook.experiment.probe import applicable_probes, run_probe

OBS = spaces.Box(-np.inf, np.inf, (3,), np.float32)
ACTIONS = spaces.Box(-2.0, 2.0, (1,), np.float32)


def td3_agent(n_envs=1, **sets):
    torch.manual_seed(0)
    config = validate(apply_overrides(TD3Config(), {"hidden_sizes": (32, 32), **sets}))
    agent = TD3(config, OBS, ACTIONS, n_envs=n_envs, seed=0, total_steps=1_000)
    rng = np.random.default_rng(0)
    for _ in range(300):
        obs = rng.normal(size=(1, 3)).astype(np.float32)
        agent.buffer.add(obs, agent.stored_action(agent.random_actions(1)), obs[:, 0], obs,
                         np.zeros(1, bool), np.zeros(1, bool))
    return agent


def test_actor_and_targets_update_only_every_policy_delay_steps():
    agent = td3_agent(policy_delay=3)
    actor_before = agent.actor_optimizer.flat.data.clone()
    targets_before = agent.critic_target_params.data.clone()
    critic_before = agent.critic_optimizer.flat.data.clone()
    for step in (1, 2):
        agent.gradient_steps = step
        agent.learn(agent.buffer.sample(32), record=False)
    assert torch.equal(agent.actor_optimizer.flat.data, actor_before)
    assert torch.equal(agent.critic_target_params.data, targets_before)
    assert not torch.equal(agent.critic_optimizer.flat.data, critic_before)  # critics every step
    agent.gradient_steps = 3
    agent.learn(agent.buffer.sample(32), record=False)
    assert not torch.equal(agent.actor_optimizer.flat.data, actor_before)
    online = agent.critic_optimizer.flat.data
    torch.testing.assert_close(agent.critic_target_params.data,
                               (1 - agent.config.tau) * targets_before + agent.config.tau * online)


def test_exploration_noise_has_the_configured_scale_and_respects_bounds():
    agent = td3_agent(n_envs=4000, learning_starts=0, action_noise=0.1)
    obs = np.zeros((4000, 3), np.float32)
    mean = agent.act(obs, deterministic=True)
    noisy = agent.act(obs)
    assert ACTIONS.contains(noisy.max(0)) and ACTIONS.contains(noisy.min(0))
    # 0.1 of the half-range 2 -> std 0.2 in env units (away from the bounds)
    assert np.std(noisy - mean) == pytest.approx(0.2, rel=0.1)
    np.testing.assert_array_equal(mean, agent.act(obs, deterministic=True))


def test_target_smoothing_noise_is_clipped():
    agent = td3_agent(target_policy_noise=10.0, target_noise_clip=0.05)
    batch = agent.buffer.sample(256)
    agent.gradient_steps = 2
    stats = agent.learn(batch, record=True)
    # noise of std 10 clipped to 0.05: the target stays next to the noiseless clipped double Q
    with torch.no_grad():
        next_q = agent.critic_target(batch.next_obs, agent.actor_target(batch.next_obs)).min(0).values
    assert stats["td3/target_mean"] == pytest.approx(float((batch.rewards + batch.discounts * next_q).mean()),
                                                     abs=0.05)


@pytest.mark.slow
def test_td3_passes_the_continuous_probes():
    """Budget: TD3.probe_settings (1,500 env steps) per probe, 5 probes; ~1 min."""
    names = applicable_probes("td3")
    failures = [r["message"] for r in (run_probe("td3", n, seed=0) for n in names) if not r["passed"]]
    assert len(names) == 5 and not failures


@pytest.mark.slow
def test_td3_holds_pendulum_at_the_end_of_8k_steps():
    """The shipped preset (gamma 0.98, noise 0.1, 64x64, 1k random steps) cut to 8,000 env
    steps, seeds 0-2, final greedy evaluation of 10 episodes: median >= -250, none below
    -400. Seeds 0-2 ended at -160, -163, -138 here; ~1-2 min per seed."""
    assert_learns("td3", "Pendulum-v1", seeds=(0, 1, 2), steps=8_000, median=-250, floor=-400,
                  sets={"eval_every": 0})
