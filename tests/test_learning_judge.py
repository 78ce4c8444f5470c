"""The learning tests' judge (tests/learning.py) must be able to fail."""

import pytest
from learning import assert_does_not_learn, assert_learns, final_evaluations, judged


def test_the_median_and_the_floor_are_both_enforced():
    assert judged([500, 480, 476], median=475, floor=400) is None
    assert "median 400.000" in judged([500, 400, 300], median=475, floor=200)  # one good seed is not enough
    assert "worst 36.000" in judged([500, 500, 36], median=475, floor=400)  # nor is a good median
    assert judged([0.0, 0.05, 0.1], median=0.05, floor=0.1, higher_is_better=False) is None
    assert "worst 0.200" in judged([0.0, 0.0, 0.2], median=0.05, floor=0.1, higher_is_better=False)


def test_an_early_stop_is_refused():
    with pytest.raises(ValueError, match="stop_at_return"):
        final_evaluations("random", "CartPole-v1", seeds=(0,), steps=100, sets={"stop_at_return": 10})


def test_a_policy_that_does_not_learn_fails_the_judge_on_real_runs():
    with pytest.raises(AssertionError, match=r"random on CartPole-v1.*median"):
        assert_learns("random", "CartPole-v1", seeds=(0, 1, 2), steps=200, median=475, floor=400)
    values = assert_does_not_learn("random", "CartPole-v1", seeds=(0, 1, 2), steps=200, median=100,
                                   ceiling=150)
    assert len(values) == 3 and len(set(values)) > 1  # one full run per seed, seeded differently
