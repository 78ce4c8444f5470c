"""Scheduler state rides in checkpoints: a resumed curriculum run continues from the
difficulty it had reached, not from curriculum_start."""

from __future__ import annotations

import torch

from rlplaybook.experiment import run
from rlplaybook.experiment.checkpoint import latest_checkpoint


def test_curriculum_state_is_checkpointed_and_restored(tmp_path):
    sets = {"curriculum": "adaptive", "curriculum_start": 0.5, "curriculum_window": 5,
            "curriculum_eta": 0.2, "checkpoint_every": 2_000, "eval_episodes": 2}
    spec = run.resolve("random", "rlplaybook/GridWorld-v0", sets=sets, flags={"total_steps": 2_000})
    run.train(spec, str(tmp_path / "r"), console=False)
    saved = torch.load(latest_checkpoint(str(tmp_path / "r")), weights_only=True)
    state = saved["trainer"]["callbacks"]["curriculum"]
    reached = state["scheduler"]["difficulty"]
    assert reached != 0.5  # a random walker fails, so the scheduler moved
    # one more step: no window can close, so a restored scheduler still holds `reached`
    _, _ = run.resume(str(tmp_path / "r"), total_steps=2_001, console=False)
    again = torch.load(latest_checkpoint(str(tmp_path / "r")), weights_only=True)
    resumed = again["trainer"]["callbacks"]["curriculum"]["scheduler"]["difficulty"]
    assert resumed == reached
