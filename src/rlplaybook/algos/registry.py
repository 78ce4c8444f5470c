"""Algorithm names -> classes, imported lazily so `rlplaybook list` stays fast and the
tabular learners never pull in torch."""

from __future__ import annotations

import importlib

from rlplaybook.core.errors import ConfigError, unknown

ALGORITHMS: dict[str, str] = {
    "random": "rlplaybook.algos.random_policy:RandomPolicy",
    "td0": "rlplaybook.tabular.learners:TD0",
    "q-learning": "rlplaybook.tabular.learners:QLearning",
    "sarsa": "rlplaybook.tabular.learners:Sarsa",
    "expected-sarsa": "rlplaybook.tabular.learners:ExpectedSarsa",
    "reinforce": "rlplaybook.algos.reinforce:REINFORCE",
    "a2c": "rlplaybook.algos.a2c:A2C",
    "ppo": "rlplaybook.algos.ppo:PPO",
    "dqn": "rlplaybook.algos.dqn:DQN",
    "sac": "rlplaybook.algos.sac:SAC",
    "td3": "rlplaybook.algos.td3:TD3",
    "mpc": "rlplaybook.model_based.mpc:MPC",
    "mbpo": "rlplaybook.model_based.mbpo:MBPO",
    "sac-mve": "rlplaybook.model_based.mve:SACMVE",
    "td3-mve": "rlplaybook.model_based.mve:TD3MVE",
    "dreamer": "rlplaybook.model_based.dreamer:Dreamer",
    "smdp-q-learning": "rlplaybook.hierarchy.learners:SMDPQLearning",
    "intra-option-q-learning": "rlplaybook.hierarchy.learners:IntraOptionQLearning",
    "option-critic": "rlplaybook.hierarchy.option_critic:OptionCritic",
    "deep-option-critic": "rlplaybook.hierarchy.deep_option_critic:DeepOptionCritic",
    "bc": "rlplaybook.offline.bc:BC",
    "td3bc": "rlplaybook.offline.td3bc:TD3BC",
    "iql": "rlplaybook.offline.iql:IQL",
    "cql": "rlplaybook.offline.cql:CQL",
    "discrete-cql": "rlplaybook.offline.cql_discrete:DiscreteCQL",
    "mopo": "rlplaybook.offline.mopo:MOPO",
    "morel": "rlplaybook.offline.morel:MOReL",
}


def algorithm_names() -> list[str]:
    return sorted(ALGORITHMS)


def get_algorithm(name: str) -> type:
    if name not in ALGORITHMS:
        raise ConfigError(unknown("algorithm", name, ALGORITHMS))
    module, _, attr = ALGORITHMS[name].partition(":")
    return getattr(importlib.import_module(module), attr)
