"""The Bernoulli head for MultiBinary actions against torch.distributions, and sampling from
a generator of the caller's (sampled evaluation) for every distribution."""

import numpy as np
import pytest
import torch
from gymnasium import spaces

from rlplaybook.nets.distributions import Bernoulli, Categorical, DiagGaussian, SquashedGaussian
from rlplaybook.nets.heads import BernoulliHead, make_action_head
from rlplaybook.nets.policy import ActorCritic


def logits_and_actions(seed: int = 0, batch: int = 64, bits: int = 5):
    g = torch.Generator().manual_seed(seed)
    logits = torch.randn(batch, bits, generator=g) * 4.0
    logits[0] = torch.tensor([-40.0, -1e-3, 0.0, 1e-3, 40.0])[:bits]  # saturated and tiny logits
    actions = torch.randint(0, 2, (batch, bits), generator=g).float()
    return logits, actions


def test_log_prob_and_entropy_match_torch_bernoulli():
    logits, actions = logits_and_actions()
    ours, ref = Bernoulli(logits), torch.distributions.Bernoulli(logits=logits)
    torch.testing.assert_close(ours.log_prob(actions), ref.log_prob(actions).sum(-1))
    torch.testing.assert_close(ours.entropy(), ref.entropy().sum(-1))
    torch.testing.assert_close(ours.probs, ref.probs)
    assert torch.isfinite(ours.log_prob(actions)).all() and torch.isfinite(ours.entropy()).all()
    # integer actions (what a MultiBinary env uses) give the same log-probs
    torch.testing.assert_close(ours.log_prob(actions.to(torch.int8)), ours.log_prob(actions))


def test_gradients_match_torch_bernoulli():
    logits, actions = logits_and_actions(seed=1)
    adv = torch.randn(len(logits))
    ours = logits.clone().requires_grad_(True)
    ref = logits.clone().requires_grad_(True)
    loss = -(Bernoulli(ours).log_prob(actions) * adv).mean() - 0.01 * Bernoulli(ours).entropy().mean()
    d = torch.distributions.Bernoulli(logits=ref)
    ref_loss = -(d.log_prob(actions).sum(-1) * adv).mean() - 0.01 * d.entropy().sum(-1).mean()
    loss.backward()
    ref_loss.backward()
    torch.testing.assert_close(ours.grad, ref.grad)


def test_mode_is_logit_above_zero_and_samples_follow_probs():
    logits = torch.tensor([[-2.0, -0.1, 0.1, 2.0]])
    assert Bernoulli(logits).mode().tolist() == [[0.0, 0.0, 1.0, 1.0]]
    many = Bernoulli(logits.expand(20_000, 4))
    freq = many.sample(torch.Generator().manual_seed(0)).mean(0)
    torch.testing.assert_close(freq, torch.sigmoid(logits[0]), atol=0.015, rtol=0)
    assert set(many.sample().unique().tolist()) <= {0.0, 1.0}


def _distributions():
    g = torch.Generator().manual_seed(3)
    mean, log_std = torch.randn(6, 2, generator=g), torch.full((2,), -0.5)
    return {
        "bernoulli": Bernoulli(torch.randn(6, 3, generator=g)),
        "categorical": Categorical(torch.randn(6, 4, generator=g)),
        "gaussian": DiagGaussian(mean, log_std),
        "squashed": SquashedGaussian(mean, log_std, torch.zeros(2), torch.ones(2)),
    }


@pytest.mark.parametrize("kind", sorted(_distributions()))
def test_sampling_from_a_generator_is_repeatable_and_leaves_torch_rng_alone(kind):
    dist = _distributions()[kind]
    torch.manual_seed(123)
    before = torch.get_rng_state()
    a = dist.sample(torch.Generator().manual_seed(7))
    b = dist.sample(torch.Generator().manual_seed(7))
    assert torch.equal(torch.get_rng_state(), before)  # the global RNG did not move
    assert torch.equal(a, b)
    assert not torch.equal(a, dist.sample(torch.Generator().manual_seed(8)))


def test_head_for_multibinary_converts_to_the_space_dtype_and_refuses_masks():
    space = spaces.MultiBinary(3)
    head = make_action_head(space, 8)
    assert isinstance(head, BernoulliHead)
    dist = head(torch.randn(5, 8))
    assert isinstance(dist, Bernoulli) and dist.logits.shape == (5, 3)
    torch.testing.assert_close(dist.probs, torch.full_like(dist.probs, 0.5), atol=0.02, rtol=0)
    actions = head.env_action(dist.sample().numpy())
    assert actions.dtype == space.dtype and all(space.contains(a) for a in actions)
    with pytest.raises(ValueError, match="masks"):
        head(torch.randn(5, 8), torch.ones(5, 3, dtype=torch.bool))


def test_actor_critic_acts_in_a_multibinary_space_and_rng_sampling_is_side_effect_free():
    torch.manual_seed(0)
    obs_space, act_space = spaces.Box(-1, 1, (4,), np.float32), spaces.MultiBinary(3)
    net = ActorCritic(obs_space, act_space, (16,), seed=0)
    assert net.fast_actor is None  # Bernoulli heads act through torch
    obs = np.random.default_rng(0).uniform(-1, 1, (6, 4)).astype(np.float32)
    result = net.act(obs)
    assert result.actions.shape == (6, 3) and result.log_probs.shape == (6,)
    assert net.env_action(result.actions).dtype == np.int8
    dist, _ = net.dist_and_value(obs)
    torch.testing.assert_close(torch.as_tensor(result.log_probs),
                               dist.log_prob(torch.as_tensor(result.actions)))
    greedy = net.act(obs, deterministic=True).actions
    np.testing.assert_array_equal(greedy, (dist.logits > 0).float().numpy())
    torch_state, act_state = torch.get_rng_state(), net.act_rng.bit_generator.state
    a = net.act(obs, rng=np.random.default_rng(5)).actions
    b = net.act(obs, rng=np.random.default_rng(5)).actions
    np.testing.assert_array_equal(a, b)
    assert torch.equal(torch.get_rng_state(), torch_state) and net.act_rng.bit_generator.state == act_state
