"""The learning claim of docs/hierarchical.md, judged exactly with the MDP: intra-option
Q-learning with the hallway options beside the primitives gets its greedy policy within 10%
of the optimal expected return (uniform start, exact policy evaluation after every episode)
in fewer episodes than flat Q-learning. Seeds 0, 1, 2, fixed before any result was seen;
paper settings (alpha 1/8, epsilon 0.1, gamma 0.9, reward 1 at the goal)."""

import statistics

import pytest
from gymnasium.spaces import Discrete

from rlplaybook.envs.fourrooms import FourRoomsEnv
from rlplaybook.hierarchy.evaluation import GapJudge, episodes_to_gap, start_distribution
from rlplaybook.hierarchy.learners import IntraOptionQLearning, OptionQConfig
from rlplaybook.tabular import MDP

GAP, BUDGET = 0.10, 300


def learner(option_set: str, seed: int, env) -> IntraOptionQLearning:
    agent = IntraOptionQLearning(OptionQConfig(option_set=option_set), Discrete(104), Discrete(4), 1, seed)
    agent.bind_env(env)
    return agent


@pytest.mark.slow
def test_intra_option_q_learning_gets_near_optimal_in_fewer_episodes_than_flat_q_learning():
    env = FourRoomsEnv()
    mdp = MDP.from_gymnasium(env, gamma=0.9)
    judge = GapJudge(mdp, start_distribution(env, mdp.n_states))
    with_options, flat_gap_then = [], []
    for seed in (0, 1, 2):
        reached, _ = episodes_to_gap(learner("hallways+primitives", seed, env), env, judge, GAP, BUDGET, seed)
        assert reached is not None, f"seed {seed}: intra-option Q-learning not within {GAP} in {BUDGET} episodes"
        with_options.append(reached)
        # flat Q-learning for the same number of episodes (measured to 1500 in the benchmark)
        flat_reached, flat_gaps = episodes_to_gap(learner("primitives", seed, env), env, judge, GAP, reached, seed)
        flat_gap_then.append(round(flat_gaps[-1], 3))
        assert flat_reached is None, f"seed {seed}: flat Q-learning within {GAP} after {flat_reached} episodes"
    print("intra-option episodes to a 10% gap:", with_options, "flat gap then:", flat_gap_then)
    # measured: 160, 60, 98 episodes (flat: not within 10% in 1500 episodes on any seed)
    assert statistics.median(with_options) <= 150 and max(with_options) <= BUDGET
