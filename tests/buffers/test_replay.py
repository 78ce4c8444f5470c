"""Replay: ring storage, n-step targets against a naive loop, the sum tree, prioritized
sampling and importance weights, persistence."""

from __future__ import annotations

import numpy as np
import pytest
import torch
from gymnasium import spaces
from hypothesis import given, settings
from hypothesis import strategies as st

from rlplaybook.buffers.prioritized import PrioritizedReplayBuffer, SumTree
from rlplaybook.buffers.replay import ReplayBuffer

VECTOR = spaces.Box(-np.inf, np.inf, shape=(2,), dtype=np.float32)


def fill(buffer: ReplayBuffer, steps: int, n_envs: int, rewards=None, terminated=None, truncated=None):
    """Add `steps` vector steps whose obs[..., 0] is the absolute step and obs[..., 1] the env;
    next_obs[..., 0] is step + 0.5, so every stored value names its transition."""
    for t in range(steps):
        env = np.arange(n_envs, dtype=np.float32)
        obs = np.stack([np.full(n_envs, t, dtype=np.float32), env], axis=1)
        next_obs = obs + np.array([0.5, 0.0], dtype=np.float32)
        r = np.zeros(n_envs) if rewards is None else rewards[t]
        te = np.zeros(n_envs, bool) if terminated is None else terminated[t]
        tr = np.zeros(n_envs, bool) if truncated is None else truncated[t]
        buffer.add(obs, np.zeros((n_envs, 2), np.float32), r, next_obs, te, tr)


@settings(max_examples=40, deadline=None, derandomize=True)
@given(capacity=st.integers(1, 40), n_envs=st.integers(1, 4), steps=st.integers(1, 60))
def test_ring_buffer_keeps_exactly_the_newest_rows_and_samples_only_them(capacity, n_envs, steps):
    buffer = ReplayBuffer(capacity, n_envs, VECTOR, VECTOR, seed=0)
    fill(buffer, steps, n_envs)
    rows = buffer.rows
    kept = min(steps, rows)
    assert buffer.size == kept * n_envs
    stored_steps = set(buffer.obs[..., 0][:kept].reshape(-1).tolist()) if steps <= rows else \
        set(buffer.obs[..., 0].reshape(-1).tolist())
    assert stored_steps == set(range(steps - kept, steps))
    batch = buffer.sample(64)
    sampled = batch.obs.numpy()
    assert set(sampled[:, 0].tolist()) <= stored_steps
    # obs, next_obs and env stay paired: the same transition, not neighbouring slots
    assert np.array_equal(batch.next_obs.numpy()[:, 0], sampled[:, 0] + 0.5)
    assert np.array_equal(batch.next_obs.numpy()[:, 1], sampled[:, 1])


def test_images_are_stored_and_sampled_as_uint8():
    image = spaces.Box(0, 255, shape=(4, 84, 84), dtype=np.uint8)
    buffer = ReplayBuffer(100, 2, image, spaces.Discrete(3))
    frame = np.full((2, 4, 84, 84), 200, dtype=np.uint8)
    buffer.add(frame, np.array([1, 2]), np.ones(2), frame, np.zeros(2, bool), np.zeros(2, bool))
    assert buffer.obs.dtype == np.uint8 and buffer.next_obs.dtype == np.uint8
    batch = buffer.sample(8)
    assert batch.obs.dtype == torch.uint8 and int(batch.obs.max()) == 200
    assert batch.actions.dtype == torch.int64


def test_dict_observations_keep_each_keys_dtype():
    space = spaces.Dict({"observation": spaces.MultiBinary(5), "desired_goal": spaces.MultiBinary(5)})
    buffer = ReplayBuffer(10, 1, space, spaces.Discrete(5))
    obs = {"observation": np.ones((1, 5), np.int8), "desired_goal": np.zeros((1, 5), np.int8)}
    buffer.add(obs, np.array([0]), np.zeros(1), obs, np.zeros(1, bool), np.zeros(1, bool))
    batch = buffer.sample(3)
    assert batch.obs["observation"].dtype == torch.int8
    assert batch.obs["observation"].sum() == 15


# ---- n-step targets ---------------------------------------------------------------------
def naive_n_step(rewards, terminated, truncated, env, start, written, n, gamma):
    """Follow env's own transitions from absolute step `start`, one by one."""
    total, steps, last = 0.0, 0, start
    for i in range(n):
        t = start + i
        if t >= written:  # not stored yet
            break
        total += gamma ** i * rewards[t, env]
        steps, last = i + 1, t
        if terminated[t, env] or truncated[t, env]:
            break
    discount = gamma ** steps * (0.0 if terminated[last, env] else 1.0)
    return total, discount, last


@settings(max_examples=60, deadline=None, derandomize=True)
@given(
    n_envs=st.integers(1, 3),
    steps=st.integers(1, 30),
    capacity=st.integers(3, 45),
    n_step=st.integers(1, 6),
    gamma=st.sampled_from([0.0, 0.5, 0.9, 0.99, 1.0]),
    seed=st.integers(0, 2**16),
)
def test_n_step_targets_match_a_naive_loop(n_envs, steps, capacity, n_step, gamma, seed):
    rng = np.random.default_rng(seed)
    rewards = rng.normal(size=(steps, n_envs)).astype(np.float32)
    terminated = rng.random((steps, n_envs)) < 0.15
    truncated = (rng.random((steps, n_envs)) < 0.15) & ~terminated
    buffer = ReplayBuffer(capacity, n_envs, VECTOR, VECTOR, gamma=gamma, n_step=n_step)
    fill(buffer, steps, n_envs, rewards, terminated, truncated)
    slots = np.arange(buffer.size)
    data = buffer.gather(slots)
    for k in range(len(slots)):
        start, env = int(data["obs"][k, 0]), int(data["obs"][k, 1])
        want_g, want_discount, last = naive_n_step(rewards, terminated, truncated, env, start, steps,
                                                   n_step, gamma)
        assert data["rewards"][k] == pytest.approx(want_g, rel=1e-5, abs=1e-5)
        assert data["discounts"][k] == pytest.approx(want_discount, rel=1e-9, abs=1e-12)
        # bootstrap from the true successor of the window's last step, same env
        assert data["next_obs"][k, 0] == last + 0.5 and data["next_obs"][k, 1] == env


def test_n_step_window_stops_at_truncation_but_bootstraps_there():
    buffer = ReplayBuffer(10, 1, VECTOR, VECTOR, gamma=0.5, n_step=3)
    rewards = np.array([[1.0], [2.0], [4.0], [8.0]])
    truncated = np.array([[False], [True], [False], [False]])
    fill(buffer, 4, 1, rewards, None, truncated)
    data = buffer.gather(np.array([0]))
    assert data["rewards"][0] == pytest.approx(1.0 + 0.5 * 2.0)  # stops after the truncated step
    assert data["discounts"][0] == pytest.approx(0.25)  # ... and still bootstraps: 0.5^2
    assert data["next_obs"][0, 0] == 1.5


# ---- sum tree and prioritized replay ----------------------------------------------------
@settings(max_examples=50, deadline=None, derandomize=True)
@given(st.lists(st.floats(0.01, 100.0), min_size=1, max_size=70), st.integers(0, 2**16))
def test_sum_tree_finds_the_leaf_whose_prefix_interval_holds_the_mass(priorities, seed):
    tree = SumTree(len(priorities))
    tree.update(np.arange(len(priorities)), np.array(priorities))
    prefix = np.cumsum(priorities)
    assert tree.total == pytest.approx(prefix[-1])
    assert tree.min == pytest.approx(min(priorities))
    mass = np.random.default_rng(seed).random(200) * tree.total
    leaves = tree.find(mass)
    lower = np.concatenate([[0.0], prefix[:-1]])
    tol = 1e-9 * prefix[-1]
    assert np.all(mass >= lower[leaves] - tol) and np.all(mass < prefix[leaves] + tol)


@settings(max_examples=30, deadline=None, derandomize=True)
@given(st.integers(1, 50), st.lists(st.tuples(st.integers(0, 49), st.floats(0.0, 10.0)), max_size=80))
def test_sum_tree_totals_stay_exact_under_repeated_and_duplicate_updates(capacity, updates):
    tree = SumTree(capacity)
    leaves = np.zeros(capacity)
    for index, value in updates:
        index %= capacity
        tree.update(np.array([index, index]), np.array([value, value]))
        leaves[index] = value
    assert tree.total == pytest.approx(leaves.sum(), abs=1e-9)
    np.testing.assert_allclose(tree.leaves(np.arange(capacity)), leaves)


def test_prioritized_sampling_is_proportional_to_priority():
    buffer = PrioritizedReplayBuffer(8, 1, VECTOR, VECTOR, alpha=1.0, eps=1e-12, seed=3)
    fill(buffer, 8, 1)
    priorities = np.array([1, 2, 3, 4, 0.5, 8, 1, 0.5])
    buffer.update_priorities(np.arange(8), priorities)
    counts = np.zeros(8)
    for _ in range(400):
        slots, _ = buffer.sample_slots(256, beta=1.0)
        counts += np.bincount(slots, minlength=8)
    freq = counts / counts.sum()
    np.testing.assert_allclose(freq, priorities / priorities.sum(), atol=0.004)


def test_importance_weights_and_priorities_follow_schaul_et_al():
    buffer = PrioritizedReplayBuffer(4, 1, VECTOR, VECTOR, alpha=0.5, eps=0.0 + 1e-9, seed=0)
    fill(buffer, 4, 1)
    assert buffer.metrics()["replay/prio_mean"] == pytest.approx(1.0)  # max priority on entry
    buffer.update_priorities(np.arange(4), np.array([-1.0, 4.0, 9.0, 16.0]))  # |delta|^0.5
    np.testing.assert_allclose(buffer.tree.leaves(np.arange(4)), [1, 2, 3, 4], rtol=1e-6)
    slots, weights = buffer.sample_slots(64, beta=0.5)
    # w_i = (N P(i))^-beta / max_j w_j = (p_i / p_min)^-beta
    np.testing.assert_allclose(weights, (np.array([1, 2, 3, 4])[slots] / 1.0) ** -0.5, rtol=1e-5)
    assert weights.max() <= 1.0
    fill(buffer, 1, 1)  # a new transition enters with the largest priority seen (4)
    assert buffer.tree.leaves(np.array([0]))[0] == pytest.approx(4.0)


def test_replay_metrics_report_size_and_sample_age():
    buffer = ReplayBuffer(100, 2, VECTOR, VECTOR, seed=0)
    fill(buffer, 10, 2)
    assert buffer.metrics() == {"replay/size": 20.0}
    batch = buffer.sample(500)
    rows = batch.obs.numpy()[:, 0]
    assert buffer.metrics()["replay/age_mean"] == pytest.approx(np.mean(9 - rows) * 2)


@pytest.mark.parametrize("cls", [ReplayBuffer, PrioritizedReplayBuffer])
def test_state_dict_with_contents_round_trips_samples(cls):
    first = cls(16, 2, VECTOR, VECTOR, n_step=2, seed=5)
    fill(first, 11, 2, rewards=np.arange(22, dtype=np.float32).reshape(11, 2))
    if cls is PrioritizedReplayBuffer:
        first.update_priorities(np.arange(6), np.arange(6.0))
    state = first.state_dict(include_contents=True)
    second = cls(16, 2, VECTOR, VECTOR, n_step=2, seed=99)
    second.load_state_dict(state)
    a, b = first.sample(32), second.sample(32)
    assert torch.equal(a.obs, b.obs) and torch.equal(a.rewards, b.rewards)
    assert torch.equal(a.weights, b.weights)
    empty = cls(16, 2, VECTOR, VECTOR, n_step=2)
    empty.load_state_dict(first.state_dict(include_contents=False))
    assert empty.size == 0
