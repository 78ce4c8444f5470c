"""The `constraint` extension: a cost limit J_C <= d for any algorithm, by configuration.

    rlplaybook train ppo --env rlplaybook/Hazard-v0 --set cost_limit=0.5

Training rewards become r - lambda c with a learned multiplier (`safe.wrapper`). Every
evaluation also reports the true constraint satisfaction of the greedy policy:
`eval/cost_return` (mean cost return) and `eval/cost_satisfied` (share of evaluation
episodes with cost return <= d), beside `eval/return_mean`, and in summary.json.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import gymnasium as gym
import numpy as np

from rlplaybook.core.config import param
from rlplaybook.core.errors import EnvError
from rlplaybook.experiment.callbacks import Periodic
from rlplaybook.experiment.extensions import Extension

EVAL_PARALLEL = 8  # experiment.evaluation.evaluate's max_parallel: its per-env episode quotas


@dataclass
class ConstraintConfig:
    cost_limit: float | None = param(None, "limit d on the episode cost return J_C (None: no constraint)",
                                     min=0.0)
    lagrangian: bool = param(True, "learn lambda and penalise r - lambda c (false: only measure costs)")
    lagrangian_lr: float = param(0.01, "multiplier step size eta_lambda (seed: 1e-3 to 1e-2)", min=0.0,
                                 min_exclusive=True)
    lagrange_init: float = param(0.0, "initial lambda", min=0.0)
    lagrange_max: float | None = param(None, "cap on lambda (None: no cap)", min=0.0)
    lagrange_episodes: int = param(10, "finished episodes per multiplier step (their mean is J_C)", min=1)


class CostRecorder(gym.Wrapper):
    """Evaluation env wrapper: each finished episode's cost return, appended to `sink`."""

    def __init__(self, env: gym.Env, sink: list[float]) -> None:
        super().__init__(env)
        self.sink, self.total = sink, 0.0

    def reset(self, **kwargs):
        self.total = 0.0
        return self.env.reset(**kwargs)

    def step(self, action):
        obs, reward, terminated, truncated, info = self.env.step(action)
        if "cost" not in info:
            raise EnvError(f"the constraint needs a per-step cost in info['cost']; {self.env} gave "
                           f"info keys {sorted(info)}")
        self.total += float(info["cost"])
        if terminated or truncated:
            self.sink.append(self.total)
        return obs, reward, terminated, truncated, info


class CostEvaluation(Periodic):
    """After each evaluation (it runs right after EvalCallback, on the same steps), report the
    greedy policy's cost return from the recorded evaluation episodes."""

    def __init__(self, extension: ConstraintExtension, every: int) -> None:
        super().__init__(every)
        self.extension = extension

    def fire(self, trainer: Any) -> None:
        result = self.extension.eval_costs(trainer.config.eval_episodes)
        if result:
            if trainer.last_eval is not None:
                trainer.last_eval.update(result)
            trainer.logger.log(result, trainer.steps)

    def on_end(self, trainer: Any) -> None:
        self.fire(trainer)


class ConstraintExtension(Extension):
    key = "constraint"
    Config = ConstraintConfig

    @classmethod
    def enabled(cls, config: ConstraintConfig) -> bool:
        return config.cost_limit is not None

    def __init__(self, config: ConstraintConfig, spec: Any) -> None:
        super().__init__(config, spec)
        self.eval_episodes: dict[int, list[float]] = {}

    def wrap_env(self, env: Any, index: int, training: bool) -> Any:
        if training:
            return env
        # a fresh evaluation vector env rebuilds its slots: start their records afresh
        self.eval_episodes[index] = []
        return CostRecorder(env, self.eval_episodes[index])

    def eval_costs(self, episodes: int) -> dict[str, float]:
        """Cost returns of the episodes `evaluate` counted (its first quota per env slot)."""
        k = min(episodes, EVAL_PARALLEL)
        costs = [c for i in range(k)
                 for c in self.eval_episodes.get(i, [])[: episodes // k + (i < episodes % k)]]
        self.eval_episodes = {}
        if not costs:
            return {}
        costs_arr = np.asarray(costs)
        return {"eval/cost_return": float(costs_arr.mean()),
                "eval/cost_satisfied": float((costs_arr <= self.config.cost_limit + 1e-9).mean())}

    def wrap_agent(self, agent: Any, obs_space: Any, action_space: Any) -> Any:
        from rlplaybook.envs.make import make_env
        from rlplaybook.envs.sources import env_options
        from rlplaybook.safe.lagrange import LagrangeMultiplier
        from rlplaybook.safe.wrapper import LagrangianAgent

        c, trainer = self.config, self.spec.trainer
        env = make_env(self.spec.env, **env_options(trainer))
        try:  # fail before the run directory exists, not at the first training step
            env.reset(seed=trainer.seed)
            env.action_space.seed(trainer.seed)
            info = env.step(env.action_space.sample())[4]
        finally:
            env.close()
        if "cost" not in info:
            raise EnvError(f"cost_limit={c.cost_limit} needs an env that reports a per-step cost in "
                           f"info['cost']; {self.spec.env!r} does not (e.g. rlplaybook/Hazard-v0 does)")
        multiplier = (LagrangeMultiplier(c.cost_limit, c.lagrangian_lr, c.lagrange_init, c.lagrange_max)
                      if c.lagrangian else None)
        return LagrangianAgent(agent, multiplier, trainer.n_envs, c.lagrange_episodes, self.spec.env)

    def callbacks(self) -> list[Any]:
        return [CostEvaluation(self, self.spec.trainer.eval_every)]
