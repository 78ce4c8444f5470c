"""The dataset collector: the Trainer's collector (experiment/collector.py) for offline runs.

Where `VectorEnvCollector` steps envs, this one samples a uniform batch of dataset
transitions per `collect` and hands it over as one record covering one Trainer step, so an
offline run has the run directory, metric keys, evaluation (greedy, online, in the dataset's
env), checkpoints, NaN guards and exact resume of an online one, and `time/steps` counts
gradient steps. The batch travels as a `Transition` with a leading batch axis (the shape of
a vector step) in `Collected.rollout`, which the Trainer gives to the agent's
`observe_rollout` before its `update`: experience that was gathered elsewhere, as a Ray
runner's is.
"""

from __future__ import annotations

from typing import Any

import numpy as np

from rlplaybook.core.agent import Agent, Transition
from rlplaybook.experiment.collector import Collected
from rlplaybook.offline.datasets import TransitionSet


class DatasetCollector:
    n_envs = 1  # one gradient step per record
    envs = None  # no env in this process: callbacks that set_attr on envs do nothing

    def __init__(self, data: TransitionSet) -> None:
        self.data = data
        self.rng = np.random.default_rng(0)

    def start(self, seed: int, state: dict[str, Any] | None) -> str | None:
        self.rng = np.random.default_rng(seed)
        if state is not None and "rng" in state:  # resume: the sampling sequence goes on exactly
            self.rng.bit_generator.state = state["rng"]
        return None

    def collect(self, agent: Agent) -> tuple[Collected]:
        d = self.data
        index = self.rng.integers(0, len(d), size=agent.batch_size)
        batch = Transition(
            d.obs[index],
            d.actions[index],
            d.rewards[index],
            d.next_obs[index],
            d.terminated[index],
            d.truncated[index],
        )
        return (Collected(1, rollout=batch),)

    def state_dict(self) -> dict[str, Any]:
        return {"rng": self.rng.bit_generator.state}

    def summary(self) -> dict[str, Any]:
        return self.data.summary()

    def close(self) -> None:
        pass
