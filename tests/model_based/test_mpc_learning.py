"""MPC's learning test on Pendulum-v1 with a learned reward (reward=learned, the default), seeds
0-2, judged on the *final* greedy evaluation of a fixed real-step budget (tests/learning.py).
MBPO's is in test_mbpo_learning.py, so that the two long tests run on different workers.
docs/model_based.md has the numbers (first real steps to -300 on seeds 0-3 from
benchmarks/model_based.py)."""

from __future__ import annotations

import pytest
from learning import assert_learns

MPC_STEPS = 1_800  # the benchmark reached -300 by 400-1,200 real steps on seeds 0-3


@pytest.mark.slow
def test_mpc_holds_minus_300_on_pendulum_after_1800_real_steps():
    """The shipped preset: CEM with H=15, N=100, M=10, L=3 on a 5-member ensemble of 64x64
    MLPs (learned dynamics and reward), 200 random steps, refit after every episode; 1,800
    real steps (9 episodes), then one evaluation of 5 greedy episodes: median >= -300, no
    seed below -400. Planning dominates: ~2-4 min per seed on 2 loaded cores."""
    assert_learns("mpc", "Pendulum-v1", seeds=(0, 1, 2), steps=MPC_STEPS, median=-300, floor=-400,
                  sets={"eval_every": 0})
