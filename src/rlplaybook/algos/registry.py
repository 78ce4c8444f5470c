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
    "dreamer": "rlplaybook.model_based.dreamer:Dreamer",
}


def algorithm_names() -> list[str]:
    return sorted(ALGORITHMS)


def get_algorithm(name: str) -> type:
    if name not in ALGORITHMS:
        raise ConfigError(unknown("algorithm", name, ALGORITHMS))
    module, _, attr = ALGORITHMS[name].partition(":")
    return getattr(importlib.import_module(module), attr)
