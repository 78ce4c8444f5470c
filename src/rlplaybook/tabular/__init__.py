"""Tabular RL: finite MDPs, dynamic programming, TD learners, exploration and bandits.

numpy + scipy only; importing this package never imports torch.
"""

from rlplaybook.tabular.bandits import BANDIT_AGENTS, run_bandit
from rlplaybook.tabular.dp import (
    DPResult,
    bellman_expectation_backup,
    bellman_optimality_backup,
    policy_evaluation,
    policy_iteration,
    value_iteration,
)
from rlplaybook.tabular.learners import (
    LEARNERS,
    TD0,
    ExpectedSarsa,
    QLearning,
    Sarsa,
    TabularConfig,
    TabularLearner,
    TD0Config,
    q_learning_update,
    td_update,
)
from rlplaybook.tabular.mdp import MDP, random_mdp

__all__ = [
    "BANDIT_AGENTS",
    "LEARNERS",
    "MDP",
    "TD0",
    "DPResult",
    "ExpectedSarsa",
    "QLearning",
    "Sarsa",
    "TD0Config",
    "TabularConfig",
    "TabularLearner",
    "bellman_expectation_backup",
    "bellman_optimality_backup",
    "policy_evaluation",
    "policy_iteration",
    "q_learning_update",
    "random_mdp",
    "run_bandit",
    "td_update",
    "value_iteration",
]
