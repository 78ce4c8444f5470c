"""Hindsight relabelling and the bit-flipping env: what is relabelled, with which goal and
reward, and (slow) that DQN + HER solves 15 bits where DQN alone does not."""

from __future__ import annotations

import json

import gymnasium as gym
import numpy as np
import pytest
from gymnasium import spaces
from learning import assert_does_not_learn, assert_learns

from rlplaybook.buffers.her import HerReplayBuffer, sparse_goal_reward
from rlplaybook.core.errors import ConfigError, EnvError
from rlplaybook.envs.bitflip import BitFlipEnv
from rlplaybook.envs.make import register_envs
from rlplaybook.experiment import run

GOAL = spaces.Box(-1000, 1000, shape=(1,), dtype=np.float32)
GOAL_SPACE = spaces.Dict({"observation": GOAL, "achieved_goal": GOAL, "desired_goal": GOAL})
UNSET = 999.0  # the desired goal every real transition carries, so relabelled ones stand out


def goal_reward(achieved, desired, info=None):
    return -(np.abs(achieved - desired)[..., 0] > 0.5).astype(np.float32)


def her_buffer(strategy="future", k=4, terminal_on_success=True, seed=0):
    return HerReplayBuffer(100, 1, GOAL_SPACE, spaces.Discrete(2), compute_reward=goal_reward,
                           strategy=strategy, k=k, terminal_on_success=terminal_on_success, seed=seed)


def add_episode(buffer, start, length, finish=True):
    """Steps start..start+length-1; the achieved goal after step t is t + 1."""
    for t in range(start, start + length):
        obs = {"observation": np.array([[t]], np.float32), "achieved_goal": np.array([[t]], np.float32),
               "desired_goal": np.array([[UNSET]], np.float32)}
        nxt = {key: value.copy() for key, value in obs.items()}
        nxt["achieved_goal"] += 1
        last = finish and t == start + length - 1
        buffer.add(obs, np.array([0]), np.array([-1.0]), nxt, np.array([False]), np.array([last]))


def relabelled(buffer, n=4000):
    data = buffer.gather(buffer.rng.integers(0, buffer.size, n))
    goal = data["obs"]["desired_goal"][:, 0]
    return data, goal != UNSET


@pytest.mark.parametrize("strategy", ["future", "final", "episode"])
def test_relabelled_goals_come_from_the_right_steps_of_the_same_episode(strategy):
    buffer = her_buffer(strategy)
    add_episode(buffer, 0, 5)  # achieved goals 1..5
    add_episode(buffer, 5, 4)  # achieved goals 6..9
    data, mask = relabelled(buffer)
    assert 0.75 < mask.mean() < 0.85  # k / (k + 1) with k = 4
    step = data["obs"]["observation"][mask, 0]
    goal = data["obs"]["desired_goal"][mask, 0]
    assert np.array_equal(goal, data["next_obs"]["desired_goal"][mask, 0])
    episode_first = np.where(step < 5, 0, 5)
    episode_last = np.where(step < 5, 4, 8)
    if strategy == "final":
        assert np.array_equal(goal, episode_last + 1)
    elif strategy == "future":
        assert np.all((goal >= step + 1) & (goal <= episode_last + 1))
    else:
        assert np.all((goal >= episode_first + 1) & (goal <= episode_last + 1))
        assert np.any(goal < step + 1)  # earlier goals of the episode do occur


def test_relabelled_rewards_and_terminals_are_recomputed():
    buffer = her_buffer("future")
    add_episode(buffer, 0, 6)
    data, mask = relabelled(buffer)
    achieved = data["next_obs"]["achieved_goal"][mask]
    goal = data["obs"]["desired_goal"][mask]
    np.testing.assert_array_equal(data["rewards"][mask], goal_reward(achieved, goal))
    reached = data["rewards"][mask] == 0.0
    assert reached.any() and (~reached).any()
    np.testing.assert_allclose(data["discounts"][mask], np.where(reached, 0.0, buffer.gamma))
    np.testing.assert_array_equal(data["rewards"][~mask], -1.0)  # real transitions untouched

    no_terminal = her_buffer("future", terminal_on_success=False)
    add_episode(no_terminal, 0, 6)
    data, mask = relabelled(no_terminal)
    np.testing.assert_allclose(data["discounts"], no_terminal.gamma)


def test_an_unfinished_episode_is_not_relabelled():
    buffer = her_buffer("final")
    add_episode(buffer, 0, 5, finish=False)
    _, mask = relabelled(buffer)
    assert not mask.any()


def test_her_rejects_non_goal_spaces_and_n_step():
    with pytest.raises(EnvError, match="desired_goal"):
        HerReplayBuffer(10, 1, GOAL, spaces.Discrete(2), compute_reward=goal_reward)
    with pytest.raises(ConfigError, match="n_step=1"):
        run.resolve("dqn", "rlplaybook/BitFlip-v0", sets={"her": True, "n_step": 3})
    with pytest.raises(ConfigError, match="choose one"):
        run.resolve("dqn", "rlplaybook/BitFlip-v0", sets={"her": True, "prioritized": True})


# ---- the bit-flipping env ----------------------------------------------------------------
def test_bit_flipping_env_dynamics_rewards_and_limits():
    env = BitFlipEnv(n_bits=4)
    obs, info = env.reset(seed=0)
    assert set(obs) == {"observation", "achieved_goal", "desired_goal"}
    assert env.observation_space.contains(obs) and not info["is_success"]
    assert not np.array_equal(obs["observation"], obs["desired_goal"])
    wrong = np.flatnonzero(obs["observation"] != obs["desired_goal"])
    reward = None
    for i, bit in enumerate(wrong):  # flip exactly the wrong bits: success on the last one
        obs, reward, terminated, truncated, info = env.step(int(bit))
        assert terminated == (i == len(wrong) - 1) and not truncated
    assert reward == 0.0 and info["is_success"]
    env.reset(seed=1)
    env.state, env.goal = np.zeros(4, np.int8), np.array([1, 1, 0, 0], np.int8)
    ends = [env.step(2)[2:4] for _ in range(4)]  # bit 2 back and forth: never the goal
    assert ends == [(False, False)] * 3 + [(False, True)]  # truncated after n = 4 steps


def test_compute_reward_is_vectorised_and_matches_the_sparse_rule():
    env = BitFlipEnv(n_bits=7)
    rng = np.random.default_rng(0)
    achieved = rng.integers(0, 2, (50, 7)).astype(np.int8)
    desired = achieved.copy()
    desired[::2, 3] ^= 1
    want = np.where(np.arange(50) % 2 == 0, -1.0, 0.0)
    np.testing.assert_array_equal(env.compute_reward(achieved, desired, {}), want)
    np.testing.assert_array_equal(sparse_goal_reward(0.05)(achieved, desired, {}), want)


def test_bitflip_is_registered_and_takes_n_bits():
    register_envs()
    env = gym.make("rlplaybook/BitFlip-v0", n_bits=6)
    assert env.action_space.n == 6
    assert env.observation_space["desired_goal"].n == 6


def test_bound_env_reward_is_used_for_relabelling():
    spec = run.resolve("dqn", "rlplaybook/BitFlip-v0",
                       sets={"her": True, "her_reward": "env", "env_kwargs": {"n_bits": 4}})
    agent = run.build_agent(spec)  # binds the env's compute_reward
    achieved, desired = np.zeros((2, 4), np.int8), np.array([[0, 0, 0, 0], [1, 0, 0, 0]], np.int8)
    np.testing.assert_array_equal(agent.buffer.compute_reward(achieved, desired, {}), [0.0, -1.0])
    agent.bind_env(BitFlipEnv(n_bits=4))
    np.testing.assert_array_equal(agent.buffer.compute_reward(achieved, desired, {}), [0.0, -1.0])


class PointGoalEnv(gym.Env):
    """A point on a line moved by a continuous action; sparse reward within 0.1 of the goal."""

    def __init__(self):
        box = spaces.Box(-1.0, 1.0, (1,), np.float32)
        self.observation_space = spaces.Dict({"observation": box, "achieved_goal": box, "desired_goal": box})
        self.action_space = spaces.Box(-0.2, 0.2, (1,), np.float32)
        self.pos = self.goal = np.zeros(1, np.float32)
        self.t = 0

    def _obs(self):
        return {"observation": self.pos.copy(), "achieved_goal": self.pos.copy(),
                "desired_goal": self.goal.copy()}

    def compute_reward(self, achieved_goal, desired_goal, info=None):
        return -(np.abs(np.asarray(achieved_goal) - desired_goal)[..., 0] > 0.1).astype(np.float32)

    def reset(self, *, seed=None, options=None):
        super().reset(seed=seed)
        self.pos = self.np_random.uniform(-1, 1, 1).astype(np.float32)
        self.goal = self.np_random.uniform(-1, 1, 1).astype(np.float32)
        self.t = 0
        return self._obs(), {}

    def step(self, action):
        self.pos = np.clip(self.pos + np.asarray(action, np.float32), -1, 1).astype(np.float32)
        self.t += 1
        reward = float(self.compute_reward(self.pos, self.goal))
        success = reward == 0.0
        return self._obs(), reward, success, self.t >= 20 and not success, {"is_success": success}


POINT_GOAL = "rlplaybook-test/PointGoal-v0"
if POINT_GOAL not in gym.registry:
    gym.register(POINT_GOAL, entry_point=PointGoalEnv)


@pytest.mark.parametrize("algo", ["sac", "td3"])
def test_actor_critics_train_with_hindsight_relabelling(algo, tmp_path):
    sets = {"her": True, "hidden_sizes": (32, 32), "learning_starts": 200, "batch_size": 64,
            "log_every": 500, "tensorboard": False, "progress": "off", "her_distance_threshold": 0.1}
    spec = run.resolve(algo, POINT_GOAL, sets=sets, flags={"seed": 0, "total_steps": 1_500})
    summary, run_dir = run.train(spec, str(tmp_path / "run"), console=False)
    rows = [json.loads(line) for line in open(f"{run_dir}/metrics.jsonl")]
    assert any(f"{algo}/critic1_loss" in r for r in rows)
    assert "eval/success_rate" in summary


def test_her_on_an_env_without_goals_names_the_space():
    spec = run.resolve("dqn", "CartPole-v1", sets={"her": True, "n_step": 1})  # the preset's is 5
    with pytest.raises(EnvError, match="desired_goal.*Box"):
        run.build_agent(spec)


# ---- learning -----------------------------------------------------------------------------
HER_STEPS = 10_000  # the preset's 15,000 are for the benchmark; 1.0 by ~10k on seeds 0-2


@pytest.mark.slow
def test_dqn_with_her_solves_15_bits():
    """The shipped preset (n_bits=15, HER future k=4) for 10,000 env steps, seeds 0-2: the
    final evaluation's success rate (20 episodes) has median >= 0.9, none below 0.8.
    ~1.5-3 min per seed on 2 cores."""
    assert_learns("dqn", "rlplaybook/BitFlip-v0", seeds=(0, 1, 2), steps=HER_STEPS, median=0.9,
                  floor=0.8, sets={"eval_every": 0}, key="eval/success_rate")


@pytest.mark.slow
def test_dqn_without_her_fails_15_bits_on_the_same_budget():
    """Same preset, budget and seeds with her=false: the sparse reward never shows the way
    (success <= 0.05 in the median, no seed above 0.1)."""
    assert_does_not_learn("dqn", "rlplaybook/BitFlip-v0", seeds=(0, 1, 2), steps=HER_STEPS, median=0.05,
                          ceiling=0.1, sets={"her": False, "eval_every": 0}, key="eval/success_rate")
