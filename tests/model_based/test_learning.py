"""Learning tests on Pendulum-v1, learned reward (reward=learned, the default) for both
methods, seeds 0-2, each judged on the *final* greedy evaluation of a fixed real-step budget
(tests/learning.py). Budgets and settings are in each docstring; docs/model_based.md has the
numbers (first real steps to -300 / -200 on seeds 0-3 from benchmarks/model_based.py)."""

from __future__ import annotations

import pytest
from learning import assert_does_not_learn, assert_learns

MPC_STEPS = 1_800  # the benchmark reached -300 by 400-1,200 real steps on seeds 0-3
MBPO_STEPS = 2_000  # the benchmark reached -200 by 1,000-1,750 (MBPO) and 2,750-4,500 (SAC)


@pytest.mark.slow
def test_mpc_holds_minus_300_on_pendulum_after_1800_real_steps():
    """The shipped preset: CEM with H=15, N=100, M=10, L=3 on a 5-member ensemble of 64x64
    MLPs (learned dynamics and reward), 200 random steps, refit after every episode; 1,800
    real steps (9 episodes), then one evaluation of 5 greedy episodes: median >= -300, no
    seed below -400. Planning dominates: ~2-4 min per seed on 2 loaded cores."""
    assert_learns("mpc", "Pendulum-v1", seeds=(0, 1, 2), steps=MPC_STEPS, median=-300, floor=-400,
                  sets={"eval_every": 0})


@pytest.mark.slow
def test_mbpo_solves_pendulum_in_2000_real_steps_where_sac_has_not():
    """Both with their shipped presets (MBPO = the SAC preset + K=1 rollouts, 5:1 imagined,
    refit every 100 steps, 10 gradient steps per env step), 2,000 real steps, seeds 0-2,
    final evaluation of 10 greedy episodes: MBPO's median >= -200 and none below -400, while
    SAC on the same real steps has a median <= -500 and no seed above -300 (it needs
    2,750-4,500 steps for -200): the model saves at least half the real experience."""
    assert_learns("mbpo", "Pendulum-v1", seeds=(0, 1, 2), steps=MBPO_STEPS, median=-200, floor=-400,
                  sets={"eval_every": 0})
    assert_does_not_learn("sac", "Pendulum-v1", seeds=(0, 1, 2), steps=MBPO_STEPS, median=-500,
                          ceiling=-300, sets={"eval_every": 0})
