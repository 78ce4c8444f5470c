"""Extensions: config sections that plug into any run without the algorithm knowing.

Bonuses, shaping, constraints, curricula, domain randomization, trackers and alerts are
each an `Extension`: a config dataclass whose fields join the run's flat namespace
(`--set bonus=rnd`, YAML, `config.yaml`), plus hooks the run builder calls:

- `wrap_env(env, index, training)`  every training env (index = its slot in the vector
  env) and, with training=False, the evaluation env: wrappers that change the task
  (curriculum difficulty, randomized dynamics, cost signals);
- `wrap_agent(agent, obs_space, action_space)`  the agent the run trains: reward terms,
  intrinsic bonuses and Lagrangian penalties add a `core.streams.TransitionTransform` to the
  transition pipeline (`experiment.transitions.add_transform`, applied in its `ORDER` before
  `observe`); other changes wrap the agent (`core.agent.AgentWrapper`, e.g. parameter noise);
- `produces(config)`  the extra reward streams (`reward_int`, `cost`; core/streams.py) its
  transform hands an agent that learns them; `resolve` checks each stream an algorithm's
  config switches on against them (`experiment.transitions.check_streams`);
- `callbacks()`  Trainer callbacks (schedulers that react to finished episodes,
  held-out evaluations);
- `backends(run_dir)`  Logger backends (MLflow, W&B, alerts);
- `eval_observers()`  `evaluation.EvalObserver`s: per-episode sums of an info key over the
  episodes `evaluate` counts, reported in the evaluation's own result (costs).

An extension whose `enabled(config)` is False is never built, so a plain run pays
nothing. Extensions are listed here by import path, imported when a run is resolved.
"""

from __future__ import annotations

import importlib
from typing import TYPE_CHECKING, Any, ClassVar

if TYPE_CHECKING:
    from rlplaybook.experiment.callbacks import Callback

# section name -> "module:ExtensionClass"; order = order the hooks apply (first wraps first);
# the transition pipeline orders its stages itself (experiment.transitions.ORDER)
EXTENSIONS: dict[str, str] = {
    "shaping": "rlplaybook.shaping.extension:ShapingExtension",
    "curriculum": "rlplaybook.curriculum.extension:CurriculumExtension",
    "randomization": "rlplaybook.randomization.extension:RandomizationExtension",
    "bonus": "rlplaybook.explore.extension:BonusExtension",
    "constraint": "rlplaybook.safe.extension:ConstraintExtension",
    "tracking": "rlplaybook.experiment.platform:TrackingExtension",
    "alerts": "rlplaybook.experiment.platform:AlertsExtension",
}


class Extension:
    key: ClassVar[str]
    Config: ClassVar[type]

    def __init__(self, config: Any, spec: Any) -> None:
        self.config = config  # this section's Config instance
        self.spec = spec  # the whole RunSpec (algo, env, trainer, agent, sections)

    @classmethod
    def enabled(cls, config: Any) -> bool:
        return True

    @classmethod
    def produces(cls, config: Any) -> frozenset[str]:
        """Extra reward streams (core/streams.py) this enabled section produces."""
        return frozenset()

    def wrap_env(self, env: Any, index: int, training: bool) -> Any:
        return env

    def wrap_agent(self, agent: Any, obs_space: Any, action_space: Any) -> Any:
        return agent

    def callbacks(self) -> list[Callback]:
        return []

    def backends(self, run_dir: str) -> list[Any]:
        return []

    def eval_observers(self) -> list[Any]:
        return []

    def summary(self) -> dict[str, Any]:
        """Entries this extension adds to the run's summary.json (e.g. alert counts)."""
        return {}


def extension_classes() -> dict[str, type[Extension]]:
    out = {}
    for key, target in EXTENSIONS.items():
        module, _, attr = target.partition(":")
        out[key] = getattr(importlib.import_module(module), attr)
    return out


def build_extensions(spec: Any) -> list[Extension]:
    """The enabled extensions of a resolved spec, in EXTENSIONS order."""
    classes = extension_classes()
    return [classes[k](cfg, spec) for k, cfg in spec.sections.items() if classes[k].enabled(cfg)]
