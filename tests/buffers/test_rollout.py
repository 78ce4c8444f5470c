"""RolloutBuffer: GAE against an independent double loop, bootstrapping rules, minibatches."""

from __future__ import annotations

import numpy as np
import pytest
import torch
from gymnasium import spaces
from hypothesis import given, settings
from hypothesis import strategies as st
from hypothesis.extra.numpy import arrays

from rlplaybook.buffers import RolloutBuffer, explained_variance

OBS = spaces.Box(-1.0, 1.0, (3,), dtype=np.float32)
ACT = spaces.Discrete(4)
small = st.floats(-5, 5, allow_nan=False, width=32)


def fill(buffer, rewards, values, terminated, truncated, trunc_values, obs=None):
    n_steps, n_envs = rewards.shape
    for t in range(n_steps):
        buffer.add(
            obs=np.full((n_envs, 3), t, np.float32) if obs is None else obs[t],
            action=np.full(n_envs, t % 4),
            reward=rewards[t],
            terminated=terminated[t],
            truncated=truncated[t],
            value=values[t],
            log_prob=np.full(n_envs, -1.0),
            next_value_if_truncated=trunc_values[t],
        )


def naive_advantages(rewards, values, terminated, truncated, trunc_values, last, gamma, lam):
    """Per env, per step, walk forward: delta with the right successor value, discount by
    gamma*lam, stop after the episode ends."""
    n_steps, n_envs = rewards.shape
    adv = np.zeros((n_steps, n_envs))
    for env in range(n_envs):
        for t in range(n_steps):
            total, weight = 0.0, 1.0
            for k in range(t, n_steps):
                if terminated[k, env]:
                    successor = 0.0
                elif truncated[k, env]:
                    successor = trunc_values[k, env]
                elif k + 1 < n_steps:
                    successor = values[k + 1, env]
                else:
                    successor = last[env]
                total += weight * (rewards[k, env] + gamma * successor - values[k, env])
                if terminated[k, env] or truncated[k, env]:
                    break
                weight *= gamma * lam
            adv[t, env] = total
    return adv


rollouts = st.tuples(st.integers(1, 10), st.integers(1, 4)).flatmap(
    lambda tn: st.tuples(
        arrays(np.float32, tn, elements=small),  # rewards
        arrays(np.float32, tn, elements=small),  # values
        arrays(np.bool_, tn),  # terminated
        arrays(np.bool_, tn),  # truncated
        arrays(np.float32, tn, elements=small),  # V(final obs) where truncated
        arrays(np.float32, (tn[1],), elements=small),  # V(s_T)
    )
)


def run_gae(data, gamma, lam):
    rewards, values, terminated, truncated, trunc_values, last = data
    truncated = truncated & ~terminated  # gymnasium never reports both
    buffer = RolloutBuffer(*rewards.shape, OBS, ACT)
    fill(buffer, rewards, values, terminated, truncated, trunc_values)
    buffer.compute_returns_and_advantages(last, gamma, lam)
    return buffer, (rewards, values, terminated, truncated, trunc_values, last)


@settings(max_examples=80, deadline=None, derandomize=True)
@given(rollouts, st.floats(0.0, 1.0), st.floats(0.0, 1.0))
def test_buffer_gae_matches_naive_double_loop(data, gamma, lam):
    buffer, clean = run_gae(data, gamma, lam)
    expected = naive_advantages(*clean, gamma, lam)
    np.testing.assert_allclose(buffer.advantages, expected, rtol=1e-4, atol=2e-3)
    np.testing.assert_allclose(buffer.returns, buffer.advantages + buffer.values, atol=1e-4)


@settings(max_examples=40, deadline=None, derandomize=True)
@given(rollouts, st.floats(0.5, 1.0))
def test_lambda_one_is_monte_carlo_return_minus_value(data, gamma):
    buffer, (rewards, values, terminated, truncated, trunc_values, last) = run_gae(data, gamma, 1.0)
    n_steps, n_envs = rewards.shape
    for env in range(n_envs):
        # walk backwards accumulating the discounted return of the current episode
        ret = float(last[env])
        for t in range(n_steps - 1, -1, -1):
            if terminated[t, env]:
                ret = 0.0
            elif truncated[t, env]:
                ret = float(trunc_values[t, env])
            ret = rewards[t, env] + gamma * ret
            assert buffer.advantages[t, env] == pytest.approx(ret - values[t, env], abs=2e-3)


@settings(max_examples=40, deadline=None, derandomize=True)
@given(rollouts, st.floats(0.0, 1.0))
def test_lambda_zero_is_one_step_td_error(data, gamma):
    buffer, (rewards, values, terminated, truncated, trunc_values, last) = run_gae(data, gamma, 0.0)
    next_values = np.concatenate([values[1:], last[None]], axis=0)
    next_values = np.where(truncated, trunc_values, next_values)
    next_values = np.where(terminated, 0.0, next_values)
    np.testing.assert_allclose(
        buffer.advantages, rewards + gamma * next_values - values, rtol=1e-5, atol=1e-4
    )
    np.testing.assert_allclose(buffer.deltas, buffer.advantages, rtol=1e-5, atol=1e-4)


def test_truncation_bootstraps_from_final_obs_value_termination_does_not():
    # env 0 truncated at t=0, env 1 terminated at t=0; V(reset obs) = values[1] = 100
    rewards = np.array([[1.0, 1.0], [0.0, 0.0]], np.float32)
    values = np.array([[0.0, 0.0], [100.0, 100.0]], np.float32)
    terminated = np.array([[False, True], [False, False]])
    truncated = np.array([[True, False], [False, False]])
    trunc_values = np.array([[7.0, 999.0], [0.0, 0.0]], np.float32)
    buffer = RolloutBuffer(2, 2, OBS, ACT)
    fill(buffer, rewards, values, terminated, truncated, trunc_values)
    buffer.compute_returns_and_advantages(np.zeros(2), gamma=0.5, gae_lambda=0.95)
    assert buffer.returns[0, 0] == pytest.approx(1.0 + 0.5 * 7.0)  # V(final obs), not 100
    assert buffer.returns[0, 1] == pytest.approx(1.0)  # no bootstrap, and 999 is ignored


def test_truncation_on_the_last_step_uses_final_obs_value_not_last_values():
    buffer = RolloutBuffer(1, 1, OBS, ACT)
    fill(buffer, np.ones((1, 1)), np.zeros((1, 1)), np.zeros((1, 1), bool),
         np.ones((1, 1), bool), np.full((1, 1), 4.0))
    buffer.compute_returns_and_advantages(np.array([50.0]), gamma=0.5, gae_lambda=1.0)
    assert buffer.returns[0, 0] == pytest.approx(1.0 + 0.5 * 4.0)


def test_add_guards():
    buffer = RolloutBuffer(1, 2, OBS, ACT)
    with pytest.raises(ValueError, match="next_value_if_truncated"):
        buffer.add(np.zeros((2, 3)), np.zeros(2), np.zeros(2), np.zeros(2, bool),
                   np.array([True, False]), np.zeros(2), np.zeros(2))
    buffer.reset()
    buffer.add(np.zeros((2, 3)), np.zeros(2), np.zeros(2), np.zeros(2, bool),
               np.zeros(2, bool), np.zeros(2), np.zeros(2))
    with pytest.raises(RuntimeError, match="full"):
        buffer.add(np.zeros((2, 3)), np.zeros(2), np.zeros(2), np.zeros(2, bool),
                   np.zeros(2, bool), np.zeros(2), np.zeros(2))
    with pytest.raises(RuntimeError, match="compute_returns_and_advantages"):
        next(buffer.minibatches(1, np.random.default_rng(0)))


def test_add_accepts_torch_tensors_from_the_policy():
    buffer = RolloutBuffer(1, 2, OBS, spaces.Box(-1, 1, (2,)))
    buffer.add(np.ones((2, 3), np.float32), torch.tensor([[0.5, -0.5]] * 2), np.zeros(2),
               np.zeros(2, bool), np.zeros(2, bool), torch.tensor([1.0, 2.0]),
               torch.tensor([-0.1, -0.2]))
    np.testing.assert_allclose(buffer.values[0], [1.0, 2.0])
    np.testing.assert_allclose(buffer.actions[0, 1], [0.5, -0.5])


def test_minibatches_cover_every_sample_once_with_matching_fields():
    n_steps, n_envs = 5, 3
    rng = np.random.default_rng(0)
    buffer = RolloutBuffer(n_steps, n_envs, OBS, ACT, action_mask_size=4)
    for t in range(n_steps):
        mask = np.ones((n_envs, 4), bool)
        mask[:, t % 4] = False
        buffer.add(np.full((n_envs, 3), 10 * t + np.arange(n_envs)[:, None], np.float32),
                   np.full(n_envs, t % 4), rng.normal(size=n_envs), np.zeros(n_envs, bool),
                   np.zeros(n_envs, bool), rng.normal(size=n_envs), -np.arange(n_envs) - t,
                   action_mask=mask)
    buffer.compute_returns_and_advantages(np.zeros(n_envs), 0.99, 0.95)
    seen = []
    batches = list(buffer.minibatches(4, np.random.default_rng(1)))
    assert [len(b.actions) for b in batches] == [4, 4, 4, 3]
    for b in batches:
        assert b.obs.dtype == torch.float32 and b.actions.dtype == torch.int64
        assert b.masks.dtype == torch.bool and b.masks.shape == (len(b.actions), 4)
        for i in range(len(b.actions)):
            code = int(b.obs[i, 0])
            t, env = divmod(code, 10)
            seen.append(code)
            assert b.actions[i] == t % 4 and not b.masks[i, t % 4]
            assert b.old_log_probs[i] == -env - t
            assert b.advantages[i] == pytest.approx(buffer.advantages[t, env])
            assert b.returns[i] == pytest.approx(buffer.returns[t, env])
            assert b.old_values[i] == pytest.approx(buffer.values[t, env])
    assert sorted(seen) == sorted(10 * t + e for t in range(n_steps) for e in range(n_envs))
    # the shuffle depends on the rng passed in
    other = next(buffer.minibatches(4, np.random.default_rng(2)))
    assert not torch.equal(other.obs, batches[0].obs)


def test_dict_observations_are_stored_and_batched_per_key():
    obs_space = spaces.Dict({
        "image": spaces.Box(0, 255, (2, 2, 1), dtype=np.uint8),
        "pos": spaces.Discrete(5),
    })
    buffer = RolloutBuffer(2, 2, obs_space, spaces.MultiDiscrete([2, 3]))
    for t in range(2):
        obs = {"image": np.full((2, 2, 2, 1), t, np.uint8), "pos": np.array([t, t + 2])}
        buffer.add(obs, np.array([[1, 2], [0, 1]]), np.zeros(2), np.zeros(2, bool),
                   np.zeros(2, bool), np.zeros(2), np.zeros(2))
    assert buffer.obs["image"].dtype == np.uint8
    buffer.compute_returns_and_advantages(np.zeros(2), 0.9, 0.9)
    (batch,) = buffer.minibatches(4, np.random.default_rng(0))
    assert set(batch.obs) == {"image", "pos"}
    assert batch.obs["image"].shape == (4, 2, 2, 1) and batch.obs["image"].dtype == torch.uint8
    assert batch.actions.shape == (4, 2) and batch.masks is None
    # image value t sits with pos t (env 0) or t + 2 (env 1)
    for img, pos in zip(batch.obs["image"][:, 0, 0, 0].tolist(), batch.obs["pos"].tolist()):
        assert pos in (img, img + 2)


def test_sequence_minibatches_keep_time_order_and_episode_starts():
    n_steps, n_envs = 4, 4
    buffer = RolloutBuffer(n_steps, n_envs, OBS, ACT, state_size=2)
    buffer.reset(initial_state=np.arange(8, dtype=np.float32).reshape(4, 2),
                 episode_starts=np.array([True, False, False, True]))
    for t in range(n_steps):
        done = np.array([t == 1, False, False, False])
        buffer.add(np.full((n_envs, 3), t, np.float32) + np.arange(n_envs)[:, None] / 10,
                   np.zeros(n_envs), np.ones(n_envs), done, np.zeros(n_envs, bool),
                   np.zeros(n_envs), np.zeros(n_envs))
    buffer.compute_returns_and_advantages(np.zeros(n_envs), 0.9, 0.9)
    batches = list(buffer.sequence_minibatches(2, np.random.default_rng(0)))
    assert len(batches) == 2
    envs_seen = []
    for b in batches:
        assert b.obs.shape == (n_steps, 2, 3) and b.episode_starts.shape == (n_steps, 2)
        for j in range(2):
            env = round(float(b.obs[0, j, 0]) * 10)
            envs_seen.append(env)
            assert b.obs[:, j, 0].floor().tolist() == [0, 1, 2, 3]  # time order kept
            assert b.initial_state[j].tolist() == [2 * env, 2 * env + 1]
            expected_starts = [env in (0, 3), False, env == 0, False]
            assert b.episode_starts[:, j].tolist() == expected_starts
    assert sorted(envs_seen) == [0, 1, 2, 3]


def test_explained_variance():
    target = np.array([1.0, 2.0, 3.0, 4.0])
    assert explained_variance(target, target) == pytest.approx(1.0)
    assert explained_variance(np.full(4, target.mean()), target) == pytest.approx(0.0)
    assert explained_variance(-target, target) < 0
    assert np.isnan(explained_variance(target, np.ones(4)))
