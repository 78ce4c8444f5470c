"""The `constraint` extension: a cost limit J_C <= d for any algorithm, by configuration.

    rlplaybook train ppo --env rlplaybook/Hazard-v0 --set cost_limit=0.5

Training rewards become r - lambda c with a learned multiplier (`safe.wrapper`, the
`constraint` stage of the transition pipeline), or c_t reaches an agent that learns the
`cost` stream (PPO / SAC cost_critic=true) as its own stream. Every
evaluation also reports the true constraint satisfaction of the greedy policy:
`eval/cost_return` (mean cost return) and `eval/cost_satisfied` (share of evaluation
episodes with cost return <= d), beside `eval/return_mean`, and in summary.json.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np

from rlplaybook.core.agent import innermost
from rlplaybook.core.config import param
from rlplaybook.core.errors import EnvError
from rlplaybook.core.streams import learned_streams
from rlplaybook.experiment.evaluation import EvalObserver
from rlplaybook.experiment.extensions import Extension
from rlplaybook.experiment.transitions import add_transform


@dataclass
class ConstraintConfig:
    cost_limit: float | None = param(None, "limit d on the episode cost return J_C (None: no constraint)",
                                     min=0.0)
    lagrangian: bool = param(True, "learn lambda and penalise r - lambda c (false: only measure costs)")
    lagrangian_lr: float = param(0.01, "multiplier step size eta_lambda (suggested: 1e-3 to 1e-2)", min=0.0,
                                 min_exclusive=True)
    lagrange_init: float = param(0.0, "initial lambda", min=0.0)
    lagrange_max: float | None = param(None, "cap on lambda (None: no cap)", min=0.0)
    lagrange_episodes: int = param(10, "finished episodes per multiplier step (their mean is J_C)", min=1)


class CostObserver(EvalObserver):
    """The greedy policy's cost return J_C over exactly the episodes `evaluate` counts, and
    the share of them within the limit."""

    info_key = "cost"

    def __init__(self, cost_limit: float) -> None:
        self.cost_limit = cost_limit

    def metrics(self, sums: np.ndarray, prefix: str) -> dict[str, float]:
        if not sums.size:
            return {}
        return {f"{prefix}/cost_return": float(sums.mean()),
                f"{prefix}/cost_satisfied": float((sums <= self.cost_limit + 1e-9).mean())}


class ConstraintExtension(Extension):
    key = "constraint"
    Config = ConstraintConfig

    @classmethod
    def enabled(cls, config: ConstraintConfig) -> bool:
        return config.cost_limit is not None

    @classmethod
    def produces(cls, config: ConstraintConfig) -> frozenset[str]:
        return frozenset({"cost"})

    def eval_observers(self) -> list[Any]:
        return [CostObserver(self.config.cost_limit)]

    def wrap_agent(self, agent: Any, obs_space: Any, action_space: Any) -> Any:
        from rlplaybook.envs.make import make_env
        from rlplaybook.envs.sources import env_options
        from rlplaybook.safe.lagrange import LagrangeMultiplier
        from rlplaybook.safe.wrapper import LagrangianTransform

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
        separate = "cost" in learned_streams(innermost(agent))
        if separate:  # the agent's cost critic weighs its own cost estimate by lambda
            innermost(agent).bind_cost_multiplier(multiplier)
        stage = LagrangianTransform(multiplier, trainer.n_envs, c.lagrange_episodes, self.spec.env, separate)
        return add_transform(agent, stage)

