"""PPO's extra value heads: the two-stream GAE (intrinsic non-episodic, cost episodic) against a
naive loop, the combined advantages, the plumbing through the bonus and constraint transforms,
and their bad inputs."""

from __future__ import annotations

from types import SimpleNamespace

import numpy as np
import pytest
from gymnasium import spaces

from rlplaybook.algos.ppo import PPO, PPOConfig
from rlplaybook.buffers.rollout import RolloutBuffer
from rlplaybook.core.agent import Transition
from rlplaybook.core.config import apply_overrides, validate
from rlplaybook.core.errors import ConfigError
from rlplaybook.core.streams import learned_streams
from rlplaybook.experiment import run
from rlplaybook.experiment.transitions import TransitionPipeline
from rlplaybook.explore.wrapper import BonusTransform
from rlplaybook.safe.lagrange import LagrangeMultiplier
from rlplaybook.safe.wrapper import LagrangianTransform

T, N = 7, 3


def naive_gae(rewards, values, next_values, terminated, dones, gamma, lam):
    """A_t = sum_l (gamma lam)^l prod_{j<l} (1 - done_{t+j}) delta_{t+l}, by a double loop."""
    adv = np.zeros_like(rewards)
    for e in range(rewards.shape[1]):
        for t in range(rewards.shape[0]):
            total, weight = 0.0, 1.0
            for u in range(t, rewards.shape[0]):
                delta = rewards[u, e] + gamma * (1 - terminated[u, e]) * next_values[u, e] - values[u, e]
                total += weight * delta
                if dones[u, e]:
                    break
                weight *= gamma * lam
            adv[t, e] = total
    return adv


@pytest.fixture
def filled_buffer():
    """A rollout with terminations and truncations, an intrinsic and a cost stream."""
    rng = np.random.default_rng(0)
    buf = RolloutBuffer(T, N, spaces.Discrete(5), spaces.Discrete(2))
    buf.add_streams(("int", "cost"))
    terminated = rng.random((T, N)) < 0.2
    truncated = ~terminated & (rng.random((T, N)) < 0.2)
    for t in range(T):
        buf.add(np.zeros(N, int), np.zeros(N, int), rng.normal(size=N), terminated[t], truncated[t],
                rng.normal(size=N), np.zeros(N), rng.normal(size=N) if truncated[t].any() else None)
        buf.add_stream_rewards(rng.normal(size=(N, 2)), rng.normal(size=(N, 2)))
    values = rng.normal(size=(T, N, 2)).astype(np.float32)
    last = rng.normal(size=(N, 2)).astype(np.float32)
    return buf, values, last


def test_two_stream_gae_matches_a_naive_loop_with_a_non_episodic_intrinsic_stream(filled_buffer):
    buf, values, last = filled_buffer
    assert buf.terminated.any() and buf.truncated.any()
    buf.compute_stream_returns(values, last, gammas=[0.99, 0.9], gae_lambda=0.95, episodic=[False, True])
    shifted = np.concatenate([values[1:], last[None]], axis=0)
    # intrinsic: the successor is always the next stored observation, episode ends included
    never = np.zeros((T, N), bool)
    want_int = naive_gae(buf.stream_rewards[..., 0], values[..., 0], shifted[..., 0], never, never, 0.99, 0.95)
    np.testing.assert_allclose(buf.stream_advantages[..., 0], want_int, rtol=1e-5, atol=1e-5)
    np.testing.assert_allclose(buf.stream_returns[..., 0], want_int + values[..., 0], rtol=1e-5, atol=1e-5)
    # cost: cut at episode ends, V_C(final obs) on truncation, nothing past termination
    next_cost = np.where(buf.truncated, buf.stream_truncation_values[..., 1], shifted[..., 1])
    want_cost = naive_gae(buf.stream_rewards[..., 1], values[..., 1], next_cost, buf.terminated,
                          buf.terminated | buf.truncated, 0.9, 0.95)
    np.testing.assert_allclose(buf.stream_advantages[..., 1], want_cost, rtol=1e-5, atol=1e-5)
    # the two treatments differ on this rollout: the intrinsic one really runs across ends
    episodic_int = naive_gae(buf.stream_rewards[..., 0], values[..., 0], shifted[..., 0], buf.terminated,
                             buf.terminated | buf.truncated, 0.99, 0.95)
    assert np.abs(episodic_int - want_int).max() > 0.1


# ---- PPO with the extra heads --------------------------------------------------------------
OBS = spaces.Box(0.0, 1.0, (4,), np.float32)


def ppo(**fields) -> PPO:
    cfg = validate(apply_overrides(PPOConfig(), {"n_steps": 4, "batch_size": 8, "n_epochs": 1, **fields}))
    return PPO(cfg, OBS, spaces.Discrete(2), n_envs=2, seed=0, total_steps=100)


def feed(agent, steps: int, with_int: bool = True, with_cost: bool = False, rng=None):
    rng = rng or np.random.default_rng(1)
    obs = rng.random((2, 4)).astype(np.float32)
    for t in range(steps):
        action = agent.act(obs)
        nxt = rng.random((2, 4)).astype(np.float32)
        done = np.array([t == 1, False])
        agent.observe(Transition(obs, action, rng.normal(size=2), nxt, done, np.zeros(2, bool), {},
                                 reward_int=rng.random(2) if with_int else None,
                                 cost=rng.random(2) if with_cost else None))
        obs = nxt


def test_int_value_head_combines_advantages_and_bypasses_the_fast_update():
    assert ppo().fast_update is not None  # the plain MLP policy takes the hand-derived path
    agent = ppo(int_value_head=True, ext_adv_coef=2.0, int_adv_coef=1.0)
    assert agent.fast_update is None and learned_streams(agent) == {"reward", "reward_int"}
    feed(agent, 4)
    buf = agent.buffer
    buf.compute_returns_and_advantages(agent.predict_values(agent._last_next_obs), 0.99, 0.95)
    ext = buf.advantages.copy()
    agent.combine_advantages()
    np.testing.assert_allclose(buf.advantages, 2.0 * ext + buf.stream_advantages[..., 0], rtol=1e-6)
    # V_int(s_t) computed after the rollout equals the head's value on the stored observations
    # float32: a batch of n_steps x n_envs and a batch of n_envs round differently in the last bit
    np.testing.assert_allclose(buf.stream_values[0, :, 0], agent.stream_values(buf.obs[0])[:, 0],
                               rtol=1e-5, atol=1e-6)
    before = agent.stream_heads.weight.detach().clone()
    metrics = agent.learn()
    assert "ppo/int_value_loss" in metrics
    assert not np.allclose(before, agent.stream_heads.weight.detach())  # the head is trained
    state = agent.state_dict()
    fresh = ppo(int_value_head=True)
    fresh.load_state_dict(state)
    np.testing.assert_array_equal(fresh.stream_heads.weight.detach(), agent.stream_heads.weight.detach())


def test_cost_critic_uses_the_bound_multiplier_in_the_advantage():
    agent = ppo(cost_critic=True)
    lam = LagrangeMultiplier(cost_limit=0.0, lr=1.0, init=3.0)
    agent.bind_cost_multiplier(lam)
    feed(agent, 4, with_int=False, with_cost=True)
    buf = agent.buffer
    buf.compute_returns_and_advantages(agent.predict_values(agent._last_next_obs), 0.99, 0.95)
    reward_adv = buf.advantages.copy()
    agent.combine_advantages()
    np.testing.assert_allclose(buf.advantages, (reward_adv - 3.0 * buf.stream_advantages[..., 0]) / 4.0,
                               rtol=1e-5, atol=1e-6)
    both = ppo(int_value_head=True, cost_critic=True)
    assert both.streams == ("int", "cost")


def test_transforms_pass_the_streams_apart_to_agents_that_learn_them():
    class Inner:
        reward_streams = frozenset({"reward", "reward_int", "cost"})
        config = SimpleNamespace(int_value_head=True, cost_critic=True)

        def __init__(self):
            self.seen = []

        def observe(self, t):
            self.seen.append(t)

    class Const:
        def reward(self, obs, action, next_obs):
            return np.full(len(obs), 2.0)

    cfg = validate(apply_overrides(run.resolve("ppo", "rlplaybook/DeepSea-v0").sections["bonus"],
                                   {"bonus": "count", "bonus_beta": 0.5}))
    inner = Inner()
    learns = learned_streams(inner)
    assert learns == {"reward", "reward_int", "cost"}
    lam = LagrangeMultiplier(1.0, 0.1, init=0.7)
    agent = TransitionPipeline(inner, [
        BonusTransform(Const(), cfg, 100, separate="reward_int" in learns),
        LagrangianTransform(lam, n_envs=2, episodes_per_update=5, separate="cost" in learns)])
    info = {"cost": np.array([1.0, 0.0])}
    agent.observe(Transition(np.zeros(2), np.zeros(2), np.array([1.0, -1.0]), np.zeros(2),
                             np.zeros(2, bool), np.zeros(2, bool), info))
    t = inner.seen[-1]
    np.testing.assert_allclose(t.reward, [1.0, -1.0])  # neither mixed nor penalised
    np.testing.assert_allclose(t.reward_int, [1.0, 1.0])  # beta * clip(2, 0, 5)
    np.testing.assert_allclose(t.cost, [1.0, 0.0])


def test_missing_streams_and_recurrent_heads_are_config_errors():
    with pytest.raises(ConfigError, match="int_value_head=true needs an intrinsic bonus"):
        feed(ppo(int_value_head=True), 1, with_int=False)
    with pytest.raises(ConfigError, match="cost_critic=true needs a cost limit"):
        feed(ppo(cost_critic=True), 1, with_int=False)
    with pytest.raises(ConfigError, match="recurrent=true"):
        run.resolve("ppo", "rlplaybook/DeepSea-v0", sets={"int_value_head": True, "recurrent": True})
    with pytest.raises(ConfigError, match="gamma_int"):
        run.resolve("ppo", "rlplaybook/DeepSea-v0", sets={"gamma_int": 1.5})
