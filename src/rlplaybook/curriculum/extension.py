"""The `curriculum` config section: difficulty-parameterized training envs steered by a
scheduler that reads each finished episode's success (docs/shaping_curriculum.md).

wrap_env puts a `DifficultyWrapper` on every training env (and the evaluation env, held
at `curriculum_eval_difficulty`, the real task by default). The `CurriculumCallback` sees
finished episodes through `on_episodes`, reads `difficulty` / `is_success` from their
final infos, updates the scheduler and sets the next difficulties with
`envs.set_attr("curriculum_difficulty", [...])`, which works the same for sync and async
vector envs. Every `curriculum_window` episodes it logs `curriculum/difficulty` (mean d of
those episodes), `curriculum/success_rate` (their success rate) and
`curriculum/next_difficulty`: the seed's "success vs difficulty".
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any, Literal

import numpy as np

from rlplaybook.core.config import param
from rlplaybook.curriculum.schedulers import AdaptiveScheduler, BanditScheduler
from rlplaybook.curriculum.wrappers import DifficultyWrapper
from rlplaybook.experiment.callbacks import Callback
from rlplaybook.experiment.extensions import Extension


@dataclass
class CurriculumConfig:
    curriculum: Literal["off", "adaptive", "bandit"] = param(
        "off", "difficulty scheduler: adaptive d <- clip(d + eta (p_hat - p*)), or bandit over buckets")
    curriculum_mode: Literal["auto", "env", "start", "goal"] = param(
        "auto", "what d changes: env (its set_difficulty), start (start near the goal), goal "
        "(desired goal near the start); auto picks what the env supports")
    curriculum_start: float = param(0.2, "initial difficulty d_0 (suggested: easy, d ~ 0.2)",
                                    min=0.0, max=1.0)
    curriculum_eta: float = param(0.1, "adaptive: step size eta of the difficulty update", min=0.0, max=10.0,
                                  min_exclusive=True)
    curriculum_target: float = param(0.7, "target success rate p* (suggested: 0.6-0.8)", min=0.0, max=1.0)
    curriculum_window: int = param(20, "episodes per success estimate p_hat (and per log line)", min=1)
    curriculum_buckets: int = param(5, "bandit: number of difficulty buckets", min=2, max=100)
    curriculum_epsilon: float = param(0.1, "bandit: probability of a uniform random bucket", min=0.0, max=1.0)
    curriculum_eval_difficulty: float = param(1.0, "difficulty of the evaluation env (1: the real task)",
                                              min=0.0, max=1.0)


class CurriculumCallback(Callback):
    state_key = "curriculum"

    def __init__(self, scheduler: Any, window: int, seed: int) -> None:
        self.scheduler, self.window = scheduler, window
        self.rng = np.random.default_rng(seed)
        self._d: list[float] = []
        self._s: list[float] = []
        self.assigned: np.ndarray | None = None
        self.rows: list[dict[str, float]] = []  # what was logged, for tests and plots

    def state_dict(self) -> dict:
        return {"scheduler": self.scheduler.state_dict(), "rng": self.rng.bit_generator.state,
                "assigned": None if self.assigned is None else self.assigned.copy(),
                "window": [list(self._d), list(self._s)]}

    def load_state_dict(self, state: dict) -> None:
        self.scheduler.load_state_dict(state["scheduler"])
        self.rng.bit_generator.state = state["rng"]
        self.assigned = None if state["assigned"] is None else np.asarray(state["assigned"], dtype=np.float64)
        self._d, self._s = list(state["window"][0]), list(state["window"][1])

    def on_start(self, trainer: Any) -> None:
        if self.assigned is not None:  # resumed: the envs' difficulties are in their snapshots
            trainer.envs.set_attr("curriculum_difficulty", self.assigned.tolist())
            return
        self.assigned = self.scheduler.sample(trainer.n_envs, self.rng)
        trainer.envs.set_attr("curriculum_difficulty", self.assigned.tolist())
        # the first episodes were reset before this call: the next reset applies it

    def on_episodes(self, trainer: Any, done: np.ndarray, info: dict, returns: np.ndarray,
                    lengths: np.ndarray) -> None:
        final = info.get("final_info", {})
        difficulty = np.asarray(final["difficulty"], dtype=np.float64)[done]
        success = np.asarray(final["is_success"], dtype=np.float64)[done]
        self.scheduler.record(difficulty, success)
        self._d.extend(difficulty.tolist())
        self._s.extend(success.tolist())
        self.assigned[done] = self.scheduler.sample(int(done.sum()), self.rng)
        if isinstance(self.scheduler, AdaptiveScheduler):
            self.assigned[:] = self.scheduler.difficulty
        trainer.envs.set_attr("curriculum_difficulty", self.assigned.tolist())
        if len(self._d) >= self.window:
            row = {"curriculum/difficulty": float(np.mean(self._d)),
                   "curriculum/success_rate": float(np.mean(self._s)),
                   "curriculum/next_difficulty": float(self.scheduler.difficulty)}
            self.rows.append({**row, "time/steps": trainer.steps})
            trainer.logger.log(row, trainer.steps)
            self._d.clear()
            self._s.clear()


class CurriculumExtension(Extension):
    key = "curriculum"
    Config = CurriculumConfig

    @classmethod
    def enabled(cls, config: CurriculumConfig) -> bool:
        return config.curriculum != "off"

    def __init__(self, config: CurriculumConfig, spec: Any) -> None:
        super().__init__(config, spec)
        c = config
        if c.curriculum == "adaptive":
            self.scheduler: Any = AdaptiveScheduler(c.curriculum_start, c.curriculum_eta,
                                                    c.curriculum_target, c.curriculum_window)
        else:
            self.scheduler = BanditScheduler(c.curriculum_buckets, c.curriculum_target,
                                             c.curriculum_window, c.curriculum_epsilon)
        self.callback = CurriculumCallback(self.scheduler, c.curriculum_window, spec.trainer.seed)

    def wrap_env(self, env: Any, index: int, training: bool) -> Any:
        c = self.config
        start = c.curriculum_start if training else c.curriculum_eval_difficulty
        return DifficultyWrapper(env, start, c.curriculum_mode, self.spec.env)

    def callbacks(self) -> list[Callback]:
        return [self.callback]
