"""TD learners: Agent protocol, update rules, SARSA's cached action, and learning runs."""

from __future__ import annotations

import dataclasses
import typing

import gymnasium as gym
import numpy as np
import pytest
from gymnasium import spaces

from rlplaybook.core.agent import Transition
from rlplaybook.core.config import field_types
from rlplaybook.core.errors import CheckpointError, ConfigError, EnvError
from rlplaybook.envs.chain import ChainEnv
from rlplaybook.envs.gridworld import GridWorldEnv
from rlplaybook.tabular import (
    LEARNERS,
    MDP,
    TD0,
    ExpectedSarsa,
    QLearning,
    Sarsa,
    TabularConfig,
    TD0Config,
    policy_evaluation,
    value_iteration,
)

OBS, ACT = spaces.Discrete(3), spaces.Discrete(2)


def make(cls, n_envs=1, seed=0, **cfg):
    return cls(cls.Config(**cfg), OBS, ACT, n_envs, seed)


def step(s, a, r, s2, terminated=False, truncated=False) -> Transition:
    return Transition(
        np.array([s]),
        np.array([a]),
        np.array([r], dtype=float),
        np.array([s2]),
        np.array([terminated]),
        np.array([truncated]),
    )


def run_episodes(agent, env, episodes: int, seed: int = 0, max_steps: int = 500) -> None:
    """The Trainer's loop, inline: act -> env.step -> observe -> update."""
    env.reset(seed=seed)
    for _ in range(episodes):
        obs, _ = env.reset()
        for t in range(max_steps):
            action = agent.act(np.array([obs]))
            next_obs, reward, terminated, truncated, _ = env.step(int(action[0]))
            truncated = truncated or t == max_steps - 1
            agent.observe(step(obs, action[0], reward, next_obs, terminated, truncated))
            agent.update()
            obs = next_obs
            if terminated or truncated:
                break


def greedy_path_length(agent, env, max_steps: int = 100) -> int | None:
    obs, _ = env.reset(seed=1)
    for t in range(max_steps):
        obs, _, terminated, _, _ = env.step(int(agent.act(np.array([obs]), deterministic=True)[0]))
        if terminated:
            return t + 1
    return None


# -- protocol ---------------------------------------------------------------------------------


@pytest.mark.parametrize("name", ["td0", "q-learning", "sarsa", "expected-sarsa"])
def test_agent_protocol_surface(name):
    cls = LEARNERS[name]
    assert cls.name == name
    assert cls.trainer_defaults["n_envs"] == 1 and cls.trainer_defaults["total_steps"] > 0
    assert cls.per_episode_logging is True
    types = field_types(cls.Config)
    for f in dataclasses.fields(cls.Config):
        assert f.metadata["help"], f.name
        has_range = f.metadata["min"] is not None or f.metadata["max"] is not None
        assert has_range or typing.get_origin(types[f.name]) is typing.Literal, f.name
    agent = cls(cls.Config(), OBS, ACT, 4, 0, total_steps=1000)  # the Trainer passes its budget
    actions = agent.act(np.array([0, 1, 2, 0]))
    assert actions.shape == (4,) and actions.dtype.kind == "i"
    agent.observe(
        Transition(
            np.array([0, 1, 2, 0]),
            actions,
            np.ones(4),
            np.array([1, 2, 0, 1]),
            np.array([False, True, False, False]),
            np.array([False, False, True, False]),
        )
    )
    metrics = agent.update()
    assert metrics is None or all(isinstance(v, float) for v in metrics.values())


@pytest.mark.parametrize(
    "obs_space,act_space,bad",
    [
        (spaces.Box(0, 1, (2,)), spaces.Discrete(2), "observation space Box"),
        (spaces.Discrete(3), spaces.Box(-1, 1, (1,)), "action space Box"),
    ],
)
def test_non_discrete_spaces_raise_env_error(obs_space, act_space, bad):
    with pytest.raises(EnvError, match=rf"q-learning cannot use {bad}.*need.*Discrete/Discrete"):
        QLearning.check_spaces(obs_space, act_space)
    with pytest.raises(EnvError, match=bad):
        Sarsa(TabularConfig(), obs_space, act_space, 1, 0)


def test_config_validated_on_construction():
    with pytest.raises(ConfigError, match=r"'alpha': value 1.5 is out of range"):
        make(QLearning, alpha=1.5)
    with pytest.raises(ConfigError, match=r"'exponential' needs epsilon > 0 and epsilon_final > 0"):
        make(QLearning, epsilon_schedule="exponential", epsilon_final=0.0)


# -- update rules -------------------------------------------------------------------------------


def test_q_learning_bootstraps_on_truncation_not_termination():
    agent = make(QLearning, alpha=1.0, gamma=0.5)
    agent.Q[2] = [2.0, 4.0]
    agent.observe(step(0, 0, 1.0, 2, truncated=True))
    agent.observe(step(1, 1, 1.0, 2, terminated=True))
    assert agent.Q[0, 0] == pytest.approx(1.0 + 0.5 * 4.0)
    assert agent.Q[1, 1] == pytest.approx(1.0)


def test_expected_sarsa_target_uses_behaviour_expectation():
    agent = make(ExpectedSarsa, alpha=1.0, gamma=1.0, epsilon=0.2)
    agent.Q[2] = [0.0, 10.0]
    agent.observe(step(0, 0, 0.0, 2))
    assert agent.Q[0, 0] == pytest.approx(0.1 * 0.0 + 0.9 * 10.0)


def test_sarsa_uses_and_caches_next_action():
    agent = make(Sarsa, alpha=1.0, gamma=1.0, epsilon=1.0)
    agent.Q[2] = [3.0, 7.0]
    for _ in range(20):
        agent.observe(step(0, 0, 0.0, 2))
        cached = int(agent.pending_action[0])
        assert agent.Q[0, 0] == agent.Q[2, cached]  # target used Q(S', A')
        assert agent.act(np.array([2]))[0] == cached  # and the env then takes A'
        agent.Q[2] = [3.0, 7.0]
    agent.observe(step(0, 0, 0.0, 2, terminated=True))
    assert agent.pending_obs[0] == -1  # nothing cached across an episode end


def test_count_bonus_is_added_to_the_reward():
    agent = make(QLearning, alpha=1.0, gamma=0.0, count_bonus=0.5)
    agent.observe(step(0, 0, 1.0, 1))
    agent.observe(step(0, 1, 1.0, 1))
    assert agent.Q[0, 0] == pytest.approx(1.0 + 0.5 / np.sqrt(1))
    assert agent.Q[0, 1] == pytest.approx(1.0 + 0.5 / np.sqrt(2))


def test_duplicate_pairs_in_a_batch_both_count():
    agent = QLearning(TabularConfig(alpha=0.5, gamma=0.0), OBS, ACT, 2, 0)
    agent.observe(
        Transition(
            np.array([0, 0]),
            np.array([1, 1]),
            np.array([1.0, 1.0]),
            np.array([1, 1]),
            np.array([True, True]),
            np.array([False, False]),
        )
    )
    assert agent.Q[0, 1] == pytest.approx(1.0)  # 0.5 * 1 + 0.5 * 1, not a lost write


def test_ucb_exploration_tries_each_action_once_first():
    agent = make(QLearning, exploration="ucb", alpha=0.5)
    tried = set()
    for _ in range(2):
        a = int(agent.act(np.array([0]))[0])
        tried.add(a)
        agent.observe(step(0, a, 0.0, 0))
    assert tried == {0, 1}


def test_epsilon_follows_its_schedule():
    agent = make(
        QLearning, epsilon=1.0, epsilon_final=0.1, epsilon_schedule="linear", epsilon_decay_steps=100
    )
    for _ in range(50):
        agent.observe(step(0, 0, 0.0, 1))
    assert agent.epsilon == pytest.approx(0.55)
    assert agent.update()["explore/epsilon"] == pytest.approx(0.55)


def test_boltzmann_exploration_runs():
    agent = make(ExpectedSarsa, exploration="boltzmann", temperature=0.5)
    agent.observe(step(0, agent.act(np.array([0]))[0], 1.0, 1))
    assert "explore/temperature" in agent.update()


# -- checkpoints --------------------------------------------------------------------------------


@pytest.mark.parametrize("cls", [QLearning, Sarsa, TD0])
def test_state_dict_round_trip_restores_table_and_rng(cls):
    agent = make(cls, seed=3)
    for s in range(3):
        agent.observe(step(s, int(agent.act(np.array([s]))[0]), 1.0, (s + 1) % 3))
    state = agent.state_dict()
    assert all(isinstance(v, (np.ndarray, int, dict)) for v in state.values())
    clone = make(cls, seed=99)
    clone.load_state_dict(state)
    np.testing.assert_array_equal(clone.V, agent.V)
    assert clone.steps == agent.steps
    np.testing.assert_array_equal(agent.act(np.arange(3) % 3), clone.act(np.arange(3) % 3))


def test_load_state_dict_accepts_torch_tensors():
    torch = pytest.importorskip("torch")
    agent = make(QLearning)
    agent.Q[1, 1] = 2.5
    state = {k: torch.as_tensor(v) if isinstance(v, np.ndarray) else v for k, v in agent.state_dict().items()}
    state["steps"] = torch.tensor(7)
    clone = make(QLearning)
    clone.load_state_dict(state)
    assert clone.Q[1, 1] == 2.5 and clone.steps == 7


def test_load_state_dict_rejects_wrong_shapes():
    state = make(QLearning).state_dict()
    state["Q"] = np.zeros((5, 2))
    with pytest.raises(CheckpointError, match=r"'Q' has shape \(5, 2\), expected \(3, 2\)"):
        make(QLearning).load_state_dict(state)
    del state["Q"]
    with pytest.raises(CheckpointError, match="missing Q"):
        make(QLearning).load_state_dict(state)


# -- learning -------------------------------------------------------------------------------------


# Each learning claim holds on every one of seeds 0-2 (agent and env seeded alike), judged on
# the greedy policy after the whole episode budget.
SEEDS = (0, 1, 2)


def greedy_lengths_after(cls, env, episodes: int, cfg: TabularConfig) -> list[int | None]:
    lengths = []
    for seed in SEEDS:
        agent = cls(cfg, env.observation_space, env.action_space, 1, seed)
        run_episodes(agent, env, episodes, seed=seed)
        lengths.append(greedy_path_length(agent, env))
    return lengths


def test_q_learning_finds_the_13_step_cliff_path():
    env = gym.make("CliffWalking-v1").unwrapped
    cfg = TabularConfig(alpha=0.5, gamma=1.0, epsilon=0.1)
    assert greedy_lengths_after(QLearning, env, 300, cfg) == [13, 13, 13]


@pytest.mark.parametrize("cls", [Sarsa, ExpectedSarsa])
def test_sarsa_family_learns_shortest_path_on_gridworld(cls):
    env = GridWorldEnv(size=(5, 5), step_reward=-1.0, goals={(4, 4): 0.0}, walls=[(1, 1), (2, 2)])
    optimal = value_iteration(MDP.from_gymnasium(env, gamma=1.0))
    assert -optimal.V[0] == 8
    cfg = TabularConfig(alpha=0.5, gamma=1.0, epsilon=0.1)
    assert greedy_lengths_after(cls, env, 150, cfg) == [8, 8, 8]


@pytest.mark.slow
@pytest.mark.parametrize("cls", [Sarsa, ExpectedSarsa])
def test_on_policy_learners_take_the_safe_cliff_path(cls):
    env = gym.make("CliffWalking-v1").unwrapped
    lengths = greedy_lengths_after(cls, env, 500, TabularConfig(alpha=0.5, gamma=1.0, epsilon=0.1))
    assert all(n is not None and n > 13 for n in lengths), lengths  # Sutton & Barto Example 6.6


def test_td0_converges_to_random_policy_values():
    env = ChainEnv(n_states=7, start=3, small_reward=0.0, large_reward=1.0, terminal_ends=True)
    exact = policy_evaluation(MDP.from_gymnasium(env, gamma=1.0), np.full((8, 2), 0.5)).V
    np.testing.assert_allclose(exact[1:6], np.arange(1, 6) / 6)
    errors = []
    for seed in SEEDS:
        agent = TD0(TD0Config(alpha=0.02, gamma=1.0, q_init=0.5), env.observation_space, env.action_space, 1, seed)
        run_episodes(agent, env, 1000, seed=seed)
        errors.append(float(np.sqrt(np.mean((agent.V[1:6] - exact[1:6]) ** 2))))
    assert max(errors) < 0.05, errors
