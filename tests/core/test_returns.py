"""core.returns: discounted returns, reward-to-go, TD targets and GAE against naive loops."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from hypothesis.extra.numpy import arrays

from rlplaybook.core.returns import discounted_return, gae, reward_to_go, td_target

small = st.floats(-10, 10, allow_nan=False, width=32)


def naive_gae(rewards, values, next_values, terminated, dones, gamma, lam):
    """Definition by sums: A_t = sum_l (gamma lam)^l delta_{t+l}, stopping after a done."""
    n_steps, n_envs = rewards.shape
    adv = np.zeros((n_steps, n_envs))
    for env in range(n_envs):
        for t in range(n_steps):
            total, weight = 0.0, 1.0
            for k in range(t, n_steps):
                bootstrap = 0.0 if terminated[k, env] else gamma * next_values[k, env]
                delta = rewards[k, env] + bootstrap - values[k, env]
                total += weight * delta
                if dones[k, env]:
                    break
                weight *= gamma * lam
            adv[t, env] = total
    return adv


@settings(max_examples=60, deadline=None, derandomize=True)
@given(
    st.integers(1, 12).flatmap(
        lambda t: st.tuples(
            arrays(np.float32, (t, 3), elements=small),
            arrays(np.float32, (t, 3), elements=small),
            arrays(np.float32, (t, 3), elements=small),
            arrays(np.bool_, (t, 3)),
            arrays(np.bool_, (t, 3)),
        )
    ),
    st.floats(0.0, 1.0),
    st.floats(0.0, 1.0),
)
def test_gae_matches_definition(data, gamma, lam):
    rewards, values, next_values, terminated, truncated = data
    dones = terminated | truncated
    adv, ret = gae(rewards, values, next_values, terminated, dones, gamma, lam)
    expected = naive_gae(rewards, values, next_values, terminated, dones, gamma, lam)
    np.testing.assert_allclose(adv, expected, rtol=1e-4, atol=1e-3)
    np.testing.assert_allclose(ret, adv + values, rtol=1e-5, atol=1e-4)


def test_reward_to_go_and_discounted_return():
    rewards = [1.0, 0.0, 2.0, -1.0]
    gamma = 0.5
    expected = [1 + 0.5 * 0 + 0.25 * 2 + 0.125 * -1, 0 + 0.5 * 2 + 0.25 * -1, 2 - 0.5, -1.0]
    np.testing.assert_allclose(reward_to_go(rewards, gamma), expected)
    assert discounted_return(rewards, gamma) == pytest.approx(expected[0])
    assert reward_to_go([], 0.9).size == 0


def test_td_target_drops_bootstrap_at_termination():
    target = td_target(np.array([1.0, 1.0]), np.array([5.0, 5.0]), np.array([False, True]), 0.9)
    np.testing.assert_allclose(target, [1.0 + 4.5, 1.0])
