"""The math of each exploration bonus: counts, SimHash, the pseudo-count formula, ICM's
losses and reward, RND's normalisation, and the mixing transform's normalise-clip-scale."""

from __future__ import annotations

import numpy as np
import pytest
import torch
from gymnasium import spaces
from hypothesis import given, settings
from hypothesis import strategies as st

from rlplaybook.core.agent import Transition
from rlplaybook.core.config import apply_overrides, validate
from rlplaybook.core.errors import EnvError
from rlplaybook.experiment.transitions import TransitionPipeline
from rlplaybook.explore.bonuses import (
    BernoulliDensity,
    CountBonus,
    ICMBonus,
    PseudoCountBonus,
    RNDBonus,
    SimHashBonus,
    pseudo_count,
)
from rlplaybook.explore.extension import BonusConfig
from rlplaybook.explore.wrapper import BonusTransform


def config(**sets) -> BonusConfig:
    return validate(apply_overrides(BonusConfig(), sets))


def one_hot(index, n):
    out = np.zeros((len(index), n), dtype=np.float32)
    out[np.arange(len(index)), index] = 1.0
    return out


# ---- counts --------------------------------------------------------------------------------
def test_count_bonus_is_one_over_sqrt_visits_for_discrete_obs():
    bonus = CountBonus(spaces.Discrete(5), seed=0)
    r = bonus.reward(None, None, np.array([2, 2, 3]))  # the same batch counts both visits of 2
    np.testing.assert_allclose(r, [1 / np.sqrt(2), 1 / np.sqrt(2), 1.0])
    r = bonus.reward(None, None, np.array([2, 4]))
    np.testing.assert_allclose(r, [1 / np.sqrt(3), 1.0])
    assert bonus.counts.tolist() == [0, 0, 3, 1, 1]


def test_count_bonus_counts_one_hot_boxes_exactly_and_survives_a_state_dict():
    space = spaces.Box(0, 1, (50,), np.float32)
    bonus = CountBonus(space, seed=0)
    cells = np.random.default_rng(0).integers(0, 50, size=400)
    for chunk in np.split(cells, 40):
        bonus.reward(None, None, one_hot(chunk, 50))
    true_counts = np.bincount(cells, minlength=50)
    keys = bonus.keys(one_hot(np.arange(50), 50))
    assert len(set(keys.tolist())) == 50  # no two cells share a bucket
    np.testing.assert_array_equal(bonus.counts[keys], true_counts)
    again = CountBonus(space, seed=0)
    again.load_state_dict(bonus.state_dict())
    np.testing.assert_array_equal(again.counts[keys], true_counts)


def test_simhash_code_is_the_sign_of_a_gaussian_projection():
    space = spaces.Box(-np.inf, np.inf, (6,), np.float32)
    bonus = SimHashBonus(space, seed=3, bits=16)
    x = np.random.default_rng(1).normal(size=(5, 6)).astype(np.float32)
    np.testing.assert_array_equal(bonus.codes(x), x @ bonus.projection > 0)
    # scaling a state keeps its code (sign is scale-free): it lands in the same bucket
    np.testing.assert_array_equal(bonus.keys(x), bonus.keys(3.0 * x))
    r = bonus.reward(None, None, np.concatenate([x, 2.0 * x]))
    np.testing.assert_allclose(r, np.full(10, 1 / np.sqrt(2)))


def test_simhash_generalises_to_near_states_and_separates_far_ones():
    space = spaces.Box(-1, 1, (8,), np.float32)
    bonus = SimHashBonus(space, seed=0, bits=32)
    rng = np.random.default_rng(0)
    x = rng.uniform(-1, 1, size=(200, 8)).astype(np.float32)
    near = x + 1e-4 * rng.normal(size=x.shape).astype(np.float32)
    far = rng.uniform(-1, 1, size=(200, 8)).astype(np.float32)
    assert (bonus.keys(x) == bonus.keys(near)).mean() > 0.95
    assert (bonus.keys(x) == bonus.keys(far)).mean() < 0.05


# ---- pseudo-counts -------------------------------------------------------------------------
@settings(max_examples=60, deadline=None)
@given(n=st.integers(0, 500), extra=st.integers(1, 500))
def test_pseudo_count_of_the_empirical_model_is_the_true_count(n, extra):
    """rho = n/t before and (n+1)/(t+1) after one more x: the formula gives back N = n."""
    t = n + extra
    rho, rho_next = n / t, (n + 1) / (t + 1)
    with np.errstate(divide="ignore"):
        n_hat = pseudo_count(np.log([rho]), np.log([rho_next]))
    np.testing.assert_allclose(n_hat, [n], atol=1e-6 * max(1, n))


def test_pseudo_count_matches_the_seed_formula_and_is_inf_without_gain():
    rho, rho_next = np.array([0.1, 0.02, 0.3]), np.array([0.15, 0.021, 0.3])
    expected = rho[:2] * (1 - rho_next[:2]) / (rho_next[:2] - rho[:2])
    np.testing.assert_allclose(pseudo_count(np.log(rho), np.log(rho_next))[:2], expected)
    assert np.isinf(pseudo_count(np.log(rho), np.log(rho_next))[2])  # rho' = rho: never seen as new


def test_bernoulli_density_update_is_the_one_step_model():
    density = BernoulliDensity(4)
    seen = np.array([[1, 0, 1, 0], [1, 1, 0, 0], [1, 0, 1, 0]], dtype=bool)
    density.update(seen)
    x = np.array([[1, 0, 1, 0], [0, 1, 0, 1]], dtype=bool)
    after = BernoulliDensity(4)
    after.update(seen)
    for i, row in enumerate(x):  # rho' of each x = rho of the model updated on x alone
        one = BernoulliDensity(4)
        one.update(np.vstack([seen, row[None]]))
        np.testing.assert_allclose(density.log_prob(x, extra=1.0)[i], one.log_prob(row[None])[0])
    p1 = (np.array([3, 1, 2, 0]) + 0.5) / 4.0  # KT estimator
    np.testing.assert_allclose(density.log_prob(x[:1])[0], np.log(np.where(x[0], p1, 1 - p1)).sum())


def test_pseudocount_bonus_falls_with_visits_and_ranks_novel_states_higher():
    bonus = PseudoCountBonus(spaces.Discrete(20), seed=0, bits=16, eps=0.01)
    for _ in range(30):
        bonus.reward(None, None, np.array([0, 1]))
    frequent, rare = bonus.reward(None, None, np.array([0, 7]))
    assert rare > 3 * frequent
    assert bonus.reward(None, None, np.array([0]))[0] < frequent


# ---- ICM -----------------------------------------------------------------------------------
def test_icm_reward_is_eta_times_the_squared_forward_error_in_feature_space():
    cfg = config(bonus="icm", curiosity_eta=0.3, bonus_train_every=10**6)
    icm = ICMBonus(spaces.Box(-1, 1, (3,), np.float32), spaces.Discrete(4), cfg, seed=0)
    obs = np.random.default_rng(0).normal(size=(6, 3)).astype(np.float32)
    nxt = np.random.default_rng(1).normal(size=(6, 3)).astype(np.float32)
    action = np.array([0, 1, 2, 3, 0, 1])
    r = icm.reward(obs, action, nxt)
    with torch.no_grad():
        phi, phi_next = icm.phi(torch.from_numpy(obs)), icm.phi(torch.from_numpy(nxt))
        a = torch.nn.functional.one_hot(torch.from_numpy(action), 4).float()
        expected = 0.3 * (icm.forward_model(torch.cat([phi, a], 1)) - phi_next).pow(2).sum(1)
    np.testing.assert_allclose(r, expected.numpy(), rtol=1e-5)


def test_icm_training_lowers_both_losses_on_repeated_transitions():
    cfg = config(bonus="icm", bonus_train_every=8, bonus_gradient_steps=20, bonus_batch_size=8)
    torch.manual_seed(0)
    icm = ICMBonus(spaces.Discrete(8), spaces.Discrete(2), cfg, seed=0)
    obs, action = np.arange(8), np.array([0, 1] * 4)
    nxt = (obs + np.where(action == 1, 1, -1)) % 8  # action-dependent dynamics
    first = icm.reward(obs, action, nxt).mean()
    x, a, xn = icm.features(obs), icm.encode_action(action, 8), icm.features(nxt)
    _, inv0, fwd0 = icm.losses(x, a, xn)
    for _ in range(15):
        icm.reward(obs, action, nxt)
    _, inv1, fwd1 = icm.losses(x, a, xn)
    assert float(inv1.detach()) < 0.5 * float(inv0.detach()) and float(fwd1.detach()) < float(fwd0.detach())
    assert icm.reward(obs, action, nxt).mean() < first
    assert set(icm.metrics()) == {"icm/inverse_loss", "icm/forward_loss"}


def test_icm_refuses_action_spaces_it_cannot_encode():
    with pytest.raises(EnvError, match="MultiBinary"):
        ICMBonus(spaces.Discrete(4), spaces.MultiBinary(3), config(bonus="icm"), seed=0)


# ---- RND -----------------------------------------------------------------------------------
def test_rnd_normalises_observations_and_its_bonus_fades_on_familiar_states():
    cfg = config(bonus="rnd", bonus_train_every=16, bonus_gradient_steps=10, bonus_batch_size=16)
    torch.manual_seed(0)
    space = spaces.Box(-np.inf, np.inf, (4,), np.float32)
    rnd = RNDBonus(space, cfg, seed=0)
    rng = np.random.default_rng(0)
    familiar = (5.0 + 3.0 * rng.normal(size=(16, 4))).astype(np.float32)
    novel = (5.0 + 3.0 * rng.normal(size=(16, 4))).astype(np.float32)
    start = rnd.reward(None, None, familiar).mean()
    for _ in range(20):
        rnd.reward(None, None, familiar)
    # observation statistics follow the data (mean ~5, std ~3), clipped to +-5 after scaling
    np.testing.assert_allclose(rnd.obs_rms.mean, familiar.mean(0), rtol=1e-4)
    np.testing.assert_allclose(rnd.obs_rms.var, familiar.var(0), rtol=1e-3)
    z = rnd.normalized(torch.from_numpy(familiar)).numpy()
    assert abs(z.mean()) < 1e-3 and abs(z.std() - 1.0) < 0.05 and np.abs(z).max() <= 5.0
    assert rnd.reward(None, None, familiar).mean() < 0.3 * start
    assert rnd.reward(None, None, novel).mean() > 2 * rnd.reward(None, None, familiar).mean()


def test_rnd_target_is_fixed_and_set_by_the_seed():
    cfg = config(bonus="rnd", bonus_train_every=4)
    space = spaces.Box(-1, 1, (3,), np.float32)
    a, b = RNDBonus(space, cfg, seed=5), RNDBonus(space, cfg, seed=5)
    before = [p.clone() for p in a.target.parameters()]
    for _ in range(5):
        a.reward(None, None, np.ones((4, 3), np.float32))
    for p, q, r in zip(before, a.target.parameters(), b.target.parameters()):
        torch.testing.assert_close(p, q)
        torch.testing.assert_close(p, r)


# ---- the mixing wrapper --------------------------------------------------------------------
class Recorder:
    name = "rec"

    def __init__(self):
        self.rewards = []
        self.metrics = None

    def act(self, obs, deterministic=False):
        return np.zeros(len(obs), dtype=np.int64)

    def observe(self, t):
        self.rewards.append(np.asarray(t.reward))

    def update(self):
        return self.metrics

    def state_dict(self):
        return {}

    def load_state_dict(self, state):
        pass


class FixedBonus:
    def __init__(self, values):
        self.values = np.asarray(values, dtype=np.float64)

    def reward(self, obs, action, next_obs):
        return self.values

    def metrics(self):
        return {}

    def state_dict(self):
        return {}


def step(reward):
    n = len(reward)
    return Transition(np.zeros((n, 1)), np.zeros(n), np.asarray(reward, dtype=np.float64), np.zeros((n, 1)),
                      np.zeros(n, bool), np.zeros(n, bool), {})


def test_wrapper_mixes_beta_times_clipped_bonus_and_reports_the_seed_keys():
    inner = Recorder()
    agent = TransitionPipeline(inner, [BonusTransform(FixedBonus([0.5, 9.0]), config(
        bonus="count", bonus_beta=0.2, bonus_clip=2.0), total_steps=100)])
    agent.observe(step([1.0, -1.0]))
    np.testing.assert_allclose(inner.rewards[0], [1.0 + 0.2 * 0.5, -1.0 + 0.2 * 2.0])
    assert agent.update() is None  # only the inner agent's updates carry metrics
    inner.metrics = {"dqn/loss": 1.0}
    m = agent.update()
    assert m["dqn/loss"] == 1.0
    assert m["reward/ext_mean"] == pytest.approx(0.0)
    assert m["reward/int_mean"] == pytest.approx(0.25)
    assert m["reward/total_mean"] == pytest.approx(0.25)
    assert m["reward/intrinsic_share"] == pytest.approx(1.0)
    assert agent.act(np.zeros((3, 1)), deterministic=True).tolist() == [0, 0, 0]  # acting untouched


def test_wrapper_normalises_by_the_running_std_and_anneals_beta():
    inner = Recorder()
    cfg = config(bonus="rnd", bonus_beta=1.0, bonus_beta_final=0.0, bonus_clip=100.0)
    stage = BonusTransform(FixedBonus([2.0, 6.0]), cfg, total_steps=8)
    agent = TransitionPipeline(inner, [stage])
    agent.observe(step([0.0, 0.0]))
    std = np.sqrt(stage.bonus_rms.var)  # std of the raw bonuses seen so far (2 and 6)
    assert std == pytest.approx(2.0, rel=1e-3)
    np.testing.assert_allclose(inner.rewards[0], np.array([2.0, 6.0]) / std, rtol=1e-6)
    assert stage.beta() == pytest.approx(0.75)  # 2 of 8 steps: linear 1 -> 0
    agent.observe(step([0.0, 0.0]))
    assert stage.bonus_rms.count == pytest.approx(4, abs=1e-3)


# ---- counts on continuous observations (MountainCar-like: position 1.8 wide, velocity 0.14) ----
MOUNTAIN = spaces.Box(np.array([-1.2, -0.07], np.float32), np.array([0.6, 0.07], np.float32))


def uniform_states(n, seed=0):
    rng = np.random.default_rng(seed)
    return (MOUNTAIN.low + (MOUNTAIN.high - MOUNTAIN.low) * rng.random((n, 2))).astype(np.float32)


def test_exact_counts_of_continuous_states_warn_that_the_bonus_is_constant(capsys):
    bonus = CountBonus(MOUNTAIN, seed=0)
    states = uniform_states(2_400)
    rewards = np.concatenate([bonus.reward(None, None, states[i:i + 8]) for i in range(0, 2_400, 8)])
    assert np.all(rewards == 1.0)  # every float vector is new: r_int is the constant 1
    err = capsys.readouterr().err
    assert err.count("bonus=count: 2000 of the first 2000 visited states were new") == 1
    assert "count_bins=N" in err


def test_count_bins_count_grid_cells_over_the_bounds(capsys):
    bonus = CountBonus(MOUNTAIN, seed=0, bins=10)
    states = uniform_states(3_000)
    rewards = np.concatenate([bonus.reward(None, None, states[i:i + 8]) for i in range(0, 3_000, 8)])
    assert (bonus.counts > 0).sum() == 100  # 10 x 10 cells, each visited
    assert rewards[-100:].max() < 0.25  # ~30 visits per cell by the end: 1/sqrt(30) = 0.18
    corner = np.array([[-1.2, -0.07], [-1.2 + 0.179, -0.07 + 0.0139]], np.float32)  # one cell
    keys = bonus.keys(corner)
    assert keys[0] == keys[1]
    assert "warning" not in capsys.readouterr().err


def test_count_bins_need_finite_bounds():
    from rlplaybook.core.errors import ConfigError

    with pytest.raises(ConfigError, match=r"count_bins=8 needs a flat Box observation with finite bounds"):
        CountBonus(spaces.Box(-np.inf, np.inf, (3,), np.float32), seed=0, bins=8)


def test_simhash_cuts_a_bounded_box_into_cells_not_angular_slices():
    bonus = SimHashBonus(MOUNTAIN, seed=0, bits=16)
    # the same position, velocity from one end of its range to the other: codes must differ
    slow, fast = np.array([[-0.5, -0.06]], np.float32), np.array([[-0.5, 0.06]], np.float32)
    assert (bonus.codes(slow) != bonus.codes(fast)).sum() >= 3
    # through the origin, states on one ray would share a code; offset hyperplanes split them
    ray = np.array([[0.05, 0.005], [0.5, 0.05]], np.float32)
    assert (bonus.codes(ray[:1]) != bonus.codes(ray[1:])).any()
    codes = bonus.codes(uniform_states(4_000))
    assert 40 <= len({c.tobytes() for c in codes}) <= 1_000  # a tessellation: cells, not all-new
    one_hot = SimHashBonus(spaces.Box(0, 1, (6,), np.float32), seed=0, bits=16)
    raw = np.random.default_rng(0).standard_normal((6, 16)).astype(np.float32)
    np.testing.assert_array_equal(one_hot.projection, raw)  # a unit range: the projection is unchanged
