"""RunningMeanStd (Chan's parallel update) and ReturnNormalizer."""

from __future__ import annotations

import numpy as np
import pytest
import torch
from hypothesis import given, settings
from hypothesis import strategies as st
from hypothesis.extra.numpy import arrays

from rlplaybook.core.running_stats import ReturnNormalizer, RunningMeanStd

finite = st.floats(-1e3, 1e3, allow_nan=False, width=64)
batches = st.lists(
    st.integers(1, 20).flatmap(lambda n: arrays(np.float64, (n, 3), elements=finite)),
    min_size=1,
    max_size=8,
)


@settings(max_examples=60, deadline=None, derandomize=True)
@given(batches)
def test_batched_updates_equal_stats_of_concatenated_data(parts):
    stats = RunningMeanStd(shape=(3,), epsilon=0.0)
    for part in parts:
        stats.update(part)
    data = np.concatenate(parts)
    np.testing.assert_allclose(stats.mean, data.mean(axis=0), rtol=1e-9, atol=1e-8)
    np.testing.assert_allclose(stats.var, data.var(axis=0), rtol=1e-7, atol=1e-6)
    assert stats.count == len(data)


@settings(max_examples=30, deadline=None, derandomize=True)
@given(batches, st.randoms(use_true_random=False))
def test_update_order_does_not_matter(parts, random):
    forward, shuffled = RunningMeanStd((3,), 0.0), RunningMeanStd((3,), 0.0)
    for part in parts:
        forward.update(part)
    for part in random.sample(parts, len(parts)):
        shuffled.update(part)
    np.testing.assert_allclose(forward.mean, shuffled.mean, rtol=1e-9, atol=1e-8)
    np.testing.assert_allclose(forward.var, shuffled.var, rtol=1e-7, atol=1e-6)


def test_default_prior_is_identity_then_washes_out():
    stats = RunningMeanStd(shape=(2,))
    x = np.array([[3.0, -4.0]])
    np.testing.assert_allclose(stats.normalize(x, clip=None), x, rtol=1e-6)
    data = np.random.default_rng(0).normal([5.0, -2.0], [3.0, 0.5], size=(20_000, 2))
    for chunk in np.array_split(data, 7):
        stats.update(chunk)
    np.testing.assert_allclose(stats.mean, data.mean(0), rtol=1e-6)
    np.testing.assert_allclose(stats.var, data.var(0), rtol=1e-6)
    z = stats.normalize(data)
    assert z.dtype == np.float32
    np.testing.assert_allclose(z.mean(0), 0.0, atol=1e-4)
    np.testing.assert_allclose(z.std(0), 1.0, atol=1e-4)


def test_normalize_clips_and_single_sample_update():
    stats = RunningMeanStd(shape=(), epsilon=0.0)
    stats.update(np.array([0.0, 2.0]))  # mean 1, var 1
    stats.update(1.0)  # a lone scalar is a batch of one
    assert stats.count == 3
    assert stats.normalize(100.0, clip=5.0) == pytest.approx(5.0)
    assert stats.normalize(-100.0, clip=5.0) == pytest.approx(-5.0)


def test_state_dict_round_trip_accepts_torch_tensors():
    stats = RunningMeanStd(shape=(4,))
    stats.update(np.random.default_rng(1).normal(size=(50, 4)))
    state = stats.state_dict()
    assert isinstance(state["mean"], np.ndarray) and isinstance(state["count"], float)
    as_torch = {k: torch.as_tensor(v, dtype=torch.float64) for k, v in state.items()}
    restored = RunningMeanStd(shape=(4,))
    restored.load_state_dict(as_torch)
    np.testing.assert_array_equal(restored.mean, stats.mean)
    np.testing.assert_array_equal(restored.var, stats.var)
    assert restored.count == stats.count
    state["mean"][0] = 123.0  # state_dict hands out copies
    assert stats.mean[0] != 123.0


def test_return_normalizer_divides_by_std_of_discounted_return():
    gamma, n_envs = 0.9, 2
    norm = ReturnNormalizer(n_envs, gamma, clip=None)
    reference = RunningMeanStd(shape=())
    rng = np.random.default_rng(2)
    running = np.zeros(n_envs)
    for _ in range(200):
        rewards = rng.normal(3.0, 1.0, size=n_envs)
        dones = rng.random(n_envs) < 0.1
        scaled = norm.normalize(rewards, dones)
        running = running * gamma + rewards
        reference.update(running)
        running[dones] = 0.0  # the return restarts where an episode ended
        np.testing.assert_allclose(scaled, rewards / np.sqrt(reference.var + 1e-8), rtol=1e-5)
    np.testing.assert_allclose(norm.returns, running)
    # scaling, not centring: every reward keeps its sign
    assert (norm.scale(np.array([-1.0, 1.0])) * np.array([-1.0, 1.0]) > 0).all()


def test_return_normalizer_resets_done_envs_and_clips():
    norm = ReturnNormalizer(3, gamma=0.99, clip=2.0)
    norm(np.array([1.0, 1.0, 1.0]), np.array([False, True, False]))  # __call__ = normalize
    assert norm.returns[1] == 0.0 and norm.returns[0] == 1.0
    assert np.abs(norm.scale(np.array([1e6, -1e6, 0.0]))).max() == pytest.approx(2.0)


def test_return_normalizer_state_dict_round_trip():
    norm = ReturnNormalizer(2, gamma=0.99)
    for r in range(5):
        norm.normalize(np.array([r, -r], dtype=float), np.array([False, r == 3]))
    restored = ReturnNormalizer(2, gamma=0.99)
    state = {k: torch.as_tensor(v, dtype=torch.float64) for k, v in norm.state_dict().items()}
    restored.load_state_dict(state)
    np.testing.assert_array_equal(restored.returns, norm.returns)
    x = np.array([0.5, -2.0])
    np.testing.assert_array_equal(restored.scale(x), norm.scale(x))
    with pytest.raises(ValueError, match="envs"):
        ReturnNormalizer(3, gamma=0.99).load_state_dict(norm.state_dict())
