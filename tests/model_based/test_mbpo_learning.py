"""MBPO's learning test on Pendulum-v1 against SAC at the same real steps, learned reward
(reward=learned, the default), seeds 0-2, judged on the *final* greedy evaluation of a fixed
real-step budget (tests/learning.py). docs/model_based.md has the numbers (first real steps
to -200 on seeds 0-3 from benchmarks/model_based.py)."""

from __future__ import annotations

import pytest
from learning import assert_does_not_learn, assert_learns

MBPO_STEPS = 2_500  # the benchmark reached -200 by 1,000-1,750 (MBPO) and 2,750-4,500 (SAC)


@pytest.mark.slow
def test_mbpo_solves_pendulum_in_2500_real_steps_where_sac_has_not():
    """Both with their shipped presets (MBPO = the SAC preset + K=1 rollouts, 5:1 imagined,
    refit every 100 steps, 10 gradient steps per env step), 2,500 real steps, seeds 0-2,
    final evaluation of 10 greedy episodes: MBPO's median >= -200 and none below -400, while
    SAC on the same real steps has a median <= -500 and no seed above -250 (it needs
    2,750-4,500 steps for -200): the model saves real experience.

    Measured (2026-12-25, numpy SAC backend): MBPO -144.8 / -155.2 / -134.9 on seeds 0-2 and
    -155.0 / -233.7 / -217.9 on seeds 3-5; SAC -317.0 / -816.2 / -1167.8. At the 2,000 steps
    this test had, MBPO sits at its knee: seeds 0-5 read -147 / -156 / -436 / -162 / -239 / -219
    (median -200.5), so a float-rounding change moved seed 2 across the floor."""
    assert_learns("mbpo", "Pendulum-v1", seeds=(0, 1, 2), steps=MBPO_STEPS, median=-200, floor=-400,
                  sets={"eval_every": 0})
    assert_does_not_learn("sac", "Pendulum-v1", seeds=(0, 1, 2), steps=MBPO_STEPS, median=-500,
                          ceiling=-250, sets={"eval_every": 0})
