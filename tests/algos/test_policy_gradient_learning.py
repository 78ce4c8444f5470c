"""Learning tests: each algorithm's shipped preset, trained on seeds 0, 1 and 2 for the whole
stated budget, is judged on its *final* greedy evaluation (mean of 10 episodes): the median
over the seeds must clear a threshold and no seed may fall below a floor (tests/learning.py).

Budgets are the presets' where that is affordable in CI and shorter where the task is learned
well before the preset's end (measured on seeds 0-2: final values in each row's comment).
PPO on CartPole is tested in tests/algos/test_ppo_fast.py, together with its fast update.
"""

import pytest
from learning import assert_learns

CASES = [
    # algo, env, budget (env steps), median >= , floor >=       finals seen, seeds 0-2
    ("ppo", "Pendulum-v1", 100_000, -250.0, -400.0),          # -156, -168, -155 (preset: 200k)
    ("a2c", "CartPole-v1", 200_000, 475.0, 400.0),            # 500, 491, 497 (preset: 500k)
    ("reinforce", "CartPole-v1", 300_000, 400.0, 300.0),      # 442, 454, 460 (the preset's)
]


@pytest.mark.slow
@pytest.mark.parametrize("algo,env,budget,median,floor", CASES, ids=[f"{c[0]}-{c[1]}" for c in CASES])
def test_final_evaluation_holds_on_three_seeds(algo, env, budget, median, floor):
    assert_learns(algo, env, seeds=(0, 1, 2), steps=budget, median=median, floor=floor,
                  sets={"eval_every": 0})
