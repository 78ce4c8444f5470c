"""Action distributions against torch.distributions / closed forms, and make_action_head."""

from __future__ import annotations

import math

import numpy as np
import pytest
import torch
from gymnasium import spaces

from rlplaybook.core.errors import EnvError
from rlplaybook.nets import Categorical, DiagGaussian, SquashedGaussian, make_action_head
from rlplaybook.nets.distributions import log_one_minus_tanh_sq
from rlplaybook.nets.heads import CategoricalHead, GaussianHead, MultiCategoricalHead


@pytest.fixture(autouse=True)
def _seed():
    torch.manual_seed(0)


def test_categorical_matches_torch_distributions():
    logits = torch.randn(6, 5)
    ours, ref = Categorical(logits), torch.distributions.Categorical(logits=logits)
    actions = torch.randint(0, 5, (6,))
    torch.testing.assert_close(ours.log_prob(actions), ref.log_prob(actions))
    torch.testing.assert_close(ours.entropy(), ref.entropy())
    torch.testing.assert_close(ours.mode(), logits.argmax(-1))


def test_categorical_sampling_frequencies_follow_probs():
    probs = torch.tensor([0.1, 0.6, 0.3])
    dist = Categorical(probs.log().expand(20_000, 3))
    freq = torch.bincount(dist.sample(), minlength=3).float() / 20_000
    torch.testing.assert_close(freq, probs, atol=0.015, rtol=0)


def test_masked_categorical_never_samples_invalid_and_entropy_is_over_valid_only():
    logits = torch.randn(4, 5)
    mask = torch.tensor([[1, 1, 0, 0, 1], [0, 1, 0, 0, 0], [1, 1, 1, 1, 1], [0, 0, 1, 1, 0]],
                        dtype=torch.bool)
    dist = Categorical(logits, mask)
    for _ in range(50):
        assert mask.gather(1, dist.sample().unsqueeze(1)).all()
    assert mask.gather(1, dist.mode().unsqueeze(1)).all()
    for row in range(4):
        valid = logits[row][mask[row]]
        ref = torch.distributions.Categorical(logits=valid)
        assert dist.entropy()[row] == pytest.approx(ref.entropy().item(), abs=1e-5)
    assert dist.entropy()[1] == pytest.approx(0.0, abs=1e-6)  # one valid action
    assert torch.isfinite(dist.entropy()).all()
    # gradients stay finite through the masked entries
    logits.requires_grad_(True)
    Categorical(logits, mask).entropy().sum().backward()
    assert torch.isfinite(logits.grad).all()


def test_multicategorical_head_with_uneven_components():
    head = MultiCategoricalHead(8, spaces.MultiDiscrete([2, 4, 3]))
    features = torch.randn(5, 8)
    dist = head(features)
    actions = dist.sample()
    assert actions.shape == (5, 3)
    assert (actions < torch.tensor([2, 4, 3])).all()
    logits = head.logits(features)
    parts = torch.split(logits, [2, 4, 3], dim=1)
    refs = [torch.distributions.Categorical(logits=p) for p in parts]
    expected_lp = sum(r.log_prob(actions[:, k]) for k, r in enumerate(refs))
    torch.testing.assert_close(dist.log_prob(actions), expected_lp)
    torch.testing.assert_close(dist.entropy(), sum(r.entropy() for r in refs))


def test_multicategorical_flat_mask():
    head = MultiCategoricalHead(4, spaces.MultiDiscrete([3, 3]))
    mask = torch.tensor([[True, False, False, False, True, True]] * 10)
    actions = head(torch.randn(10, 4), mask).sample()
    assert (actions[:, 0] == 0).all() and (actions[:, 1] >= 1).all()


def test_diag_gaussian_matches_torch_normal():
    mean, log_std = torch.randn(7, 3), torch.randn(3) * 0.3
    ours = DiagGaussian(mean, log_std)
    ref = torch.distributions.Normal(mean, log_std.exp())
    actions = torch.randn(7, 3)
    torch.testing.assert_close(ours.log_prob(actions), ref.log_prob(actions).sum(-1))
    torch.testing.assert_close(ours.entropy(), ref.entropy().sum(-1))
    assert ours.sample().requires_grad is False
    assert torch.equal(ours.mode(), mean)


def test_log_one_minus_tanh_sq_is_exact_and_stable():
    u = torch.linspace(-5, 5, 101, dtype=torch.float64)
    torch.testing.assert_close(log_one_minus_tanh_sq(u), torch.log(1 - torch.tanh(u) ** 2))
    big = log_one_minus_tanh_sq(torch.tensor([-50.0, 50.0]))
    # naive form gives log(0) = -inf; the stable one ~ 2 log 2 - 2|u|
    assert torch.isfinite(big).all()
    torch.testing.assert_close(big, torch.tensor([2 * math.log(2) - 100.0] * 2))


def test_squashed_gaussian_density_integrates_to_one_and_respects_bounds():
    low, high = -2.0, 3.0
    center, scale = torch.tensor([0.5]), torch.tensor([2.5])
    dist = SquashedGaussian(torch.tensor([[0.3]]), torch.tensor([-0.5]), center, scale)
    grid = torch.linspace(low, high, 20001)[1:-1].unsqueeze(1)
    density = dist.log_prob(grid).exp()  # broadcasts the single mean over the grid
    assert torch.trapezoid(density, grid[:, 0]).item() == pytest.approx(1.0, abs=2e-3)
    # the one-sample entropy estimate averages to -integral p log p
    exact_entropy = -torch.trapezoid(density * density.log(), grid[:, 0]).item()
    many = SquashedGaussian(torch.full((40_000, 1), 0.3), torch.tensor([-0.5]), center, scale)
    assert many.entropy().mean().item() == pytest.approx(exact_entropy, abs=0.02)
    samples = SquashedGaussian(torch.zeros(5000, 1), torch.zeros(1), center, scale).sample()
    assert samples.min() >= low and samples.max() <= high
    torch.testing.assert_close(dist.mode(), center + scale * torch.tanh(torch.tensor([[0.3]])))


def test_squashed_gaussian_rsample_log_prob_agrees_with_log_prob_of_the_action():
    mean, log_std = torch.randn(64, 2) * 0.5, torch.full((2,), -0.3, requires_grad=True)
    dist = SquashedGaussian(mean, log_std, torch.zeros(2), torch.ones(2) * 2)
    actions, log_probs = dist.rsample_with_log_prob()
    torch.testing.assert_close(dist.log_prob(actions), log_probs, atol=1e-3, rtol=1e-4)
    log_probs.sum().backward()  # reparameterised: gradients reach log_std
    assert log_std.grad is not None and torch.isfinite(log_std.grad).all()


def test_squashed_log_prob_finite_on_the_bounds():
    dist = SquashedGaussian(torch.zeros(2, 1), torch.zeros(1), torch.zeros(1), torch.ones(1))
    assert torch.isfinite(dist.log_prob(torch.tensor([[1.0], [-1.0]]))).all()


def test_make_action_head_per_space():
    assert isinstance(make_action_head(spaces.Discrete(3), 4), CategoricalHead)
    assert isinstance(make_action_head(spaces.MultiDiscrete([2, 2]), 4), MultiCategoricalHead)
    gauss = make_action_head(spaces.Box(-1, 1, (2,)), 4)
    assert isinstance(gauss, GaussianHead) and not gauss.squash
    squashed = make_action_head(spaces.Box(-1, 1, (2,)), 4, squash=True)
    assert isinstance(squashed(torch.randn(3, 4)), SquashedGaussian)
    # policy heads start near-uniform (gain 0.01)
    head = make_action_head(spaces.Discrete(3), 64)
    probs = head(torch.randn(10, 64)).probs
    torch.testing.assert_close(probs, torch.full_like(probs, 1 / 3), atol=0.02, rtol=0)


def test_env_action_conversion():
    gauss = make_action_head(spaces.Box(-1, 1, (2,)), 4)
    np.testing.assert_array_equal(gauss.env_action(np.array([[3.0, -0.5]])), [[1.0, -0.5]])
    shifted = make_action_head(spaces.Discrete(3, start=-1), 4)
    np.testing.assert_array_equal(shifted.env_action(np.array([0, 2])), [-1, 1])


@pytest.mark.parametrize(
    "space", [spaces.MultiBinary([2, 2]), spaces.Tuple((spaces.Discrete(2),)), spaces.Text(4)]
)
def test_unsupported_action_spaces_raise_env_error_listing_supported(space):
    with pytest.raises(EnvError) as info:
        make_action_head(space, 4)
    msg = str(info.value)
    if isinstance(space, spaces.MultiBinary):  # 1-D only, as MultiDiscrete and Box
        assert str(space.shape) in msg and "1-D" in msg
        return
    assert str(space) in msg and "Discrete" in msg and "MultiDiscrete" in msg and "Box" in msg


def test_unbounded_box_cannot_be_squashed_and_masks_reject_continuous():
    with pytest.raises(EnvError, match="finite"):
        make_action_head(spaces.Box(-np.inf, np.inf, (2,)), 4, squash=True)
    with pytest.raises(EnvError, match="1-D"):
        make_action_head(spaces.Box(-1, 1, (2, 2)), 4)
    with pytest.raises(ValueError, match="discrete"):
        make_action_head(spaces.Box(-1, 1, (2,)), 4)(torch.zeros(1, 4), torch.ones(1, 2).bool())
