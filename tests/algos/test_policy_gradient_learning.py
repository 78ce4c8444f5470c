"""Learning tests: each algorithm reaches a stated greedy-evaluation return (mean of 10
episodes) on a stated env within a stated env-step budget, seeded, on CPU.

`stop_at_return` ends a run at the first evaluation that reaches the threshold, so the
assertion is "reached it within the budget", and CI does not pay for the rest.
"""

import pytest

from rlplaybook.experiment import run

CASES = [
    # algo, env, threshold, budget (env steps), evaluation interval, seed
    ("ppo", "CartPole-v1", 475.0, 100_000, 10_000, 0),
    ("ppo", "Pendulum-v1", -250.0, 200_000, 10_000, 0),
    ("a2c", "CartPole-v1", 475.0, 500_000, 25_000, 0),
    ("reinforce", "CartPole-v1", 400.0, 300_000, 15_000, 0),
]


@pytest.mark.slow
@pytest.mark.parametrize("algo,env,threshold,budget,every,seed", CASES,
                         ids=[f"{c[0]}-{c[1]}" for c in CASES])
def test_reaches_threshold_within_budget(algo, env, threshold, budget, every, seed, tmp_path):
    spec = run.resolve(algo, env, sets={"eval_every": every, "stop_at_return": threshold,
                                        "tensorboard": False},
                       flags={"total_steps": budget, "seed": seed})
    summary, _ = run.train(spec, str(tmp_path / "run"), console=False)
    assert summary["eval/return_mean"] >= threshold, summary
    assert summary["time/steps"] <= budget
