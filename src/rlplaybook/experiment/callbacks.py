"""Callbacks fire on env-step boundaries: the Trainer asks each for its next due step, so
the hot loop does one integer comparison per step, not one call per callback."""

from __future__ import annotations

from typing import TYPE_CHECKING

import numpy as np

if TYPE_CHECKING:
    from rlplaybook.experiment.trainer import Trainer


class Callback:
    # Callbacks with state that must survive a resume (schedulers) name it here; the
    # Trainer stores `state_dict()` under this key in every checkpoint.
    state_key: str | None = None

    def state_dict(self) -> dict:
        return {}

    def load_state_dict(self, state: dict) -> None:
        pass

    def on_start(self, trainer: Trainer) -> None:
        pass

    def next_due(self, trainer: Trainer) -> int | None:
        """Env step at which `on_steps` must next run (None: never)."""
        return None

    def on_steps(self, trainer: Trainer) -> None:
        pass

    def on_episodes(self, trainer: Trainer, done: np.ndarray, info: dict,
                    returns: np.ndarray, lengths: np.ndarray) -> None:
        """Some episodes just ended: `done` masks the envs, `info` is the vector step's info
        (SAME_STEP: final infos under `info["final_info"]`), `returns`/`lengths` are those
        episodes' (in env order). Called only for callbacks that override it."""

    def on_end(self, trainer: Trainer) -> None:
        pass


class Periodic(Callback):
    """Runs `fire` every `every` env steps (0 disables the periodic part)."""

    def __init__(self, every: int) -> None:
        self.every = every
        self._due: int | None = None

    def on_start(self, trainer: Trainer) -> None:
        self._due = (trainer.steps // self.every + 1) * self.every if self.every > 0 else None

    def next_due(self, trainer: Trainer) -> int | None:
        return self._due

    def on_steps(self, trainer: Trainer) -> None:
        if self._due is not None and trainer.steps >= self._due:
            self.fire(trainer)
            self._due = (trainer.steps // self.every + 1) * self.every

    def fire(self, trainer: Trainer) -> None:
        raise NotImplementedError


class EvalCallback(Periodic):
    """Evaluation every `every` steps and once at the end; optionally stops the run
    when the evaluation mean reaches `stop_at_return`."""

    state_key = "eval"  # a run resumed at the step it last evaluated must not evaluate again

    def __init__(self, every: int, stop_at_return: float | None = None) -> None:
        super().__init__(every)
        self.stop_at_return = stop_at_return
        self._evaluated_at = -1

    def state_dict(self) -> dict:
        return {"evaluated_at": self._evaluated_at}

    def load_state_dict(self, state: dict) -> None:
        self._evaluated_at = int(state["evaluated_at"])

    def fire(self, trainer: Trainer) -> None:
        result = trainer.evaluate()
        self._evaluated_at = trainer.steps
        if self.stop_at_return is not None and result["eval/return_mean"] >= self.stop_at_return:
            trainer.stop_reason = (
                f"eval/return_mean {result['eval/return_mean']:.4g} reached "
                f"stop_at_return {self.stop_at_return:g} at step {trainer.steps}"
            )

    def on_end(self, trainer: Trainer) -> None:
        if self._evaluated_at != trainer.steps:
            trainer.evaluate()


class CheckpointCallback(Periodic):
    """A step checkpoint every `every` steps (final.pt, which carries the summary, is written
    by the run once the summary is complete: `experiment/run.py`)."""

    def fire(self, trainer: Trainer) -> None:
        trainer.save_checkpoint()
