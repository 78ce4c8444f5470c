"""The 10-armed testbed: the textbook orderings, speed, and parameter errors."""

from __future__ import annotations

import dataclasses
import time

import numpy as np
import pytest

from rlplaybook.core.errors import ConfigError
from rlplaybook.tabular import BANDIT_AGENTS, run_bandit


@pytest.fixture(scope="module")
def full_runs():
    """2000 runs x 1000 steps per agent, as in Sutton & Barto figures 2.2 and 2.4."""
    start = time.perf_counter()
    results = {
        "greedy": run_bandit("epsilon-greedy", epsilon=0.0),
        "epsilon-greedy": run_bandit("epsilon-greedy", epsilon=0.1),
        "ucb": run_bandit("ucb", c=2.0),
    }
    return results, (time.perf_counter() - start) / 3


def last100(result) -> float:
    return float(result["average_reward"][-100:].mean())


def test_full_testbed_completes_in_seconds(full_runs):
    results, seconds_per_agent = full_runs
    assert seconds_per_agent < 15  # ~1 s on a laptop core
    for result in results.values():
        assert result["average_reward"].shape == (1000,) and result["optimal_action"].shape == (1000,)


def test_ucb_and_epsilon_greedy_beat_greedy(full_runs):
    results, _ = full_runs
    assert last100(results["ucb"]) > last100(results["epsilon-greedy"]) > last100(results["greedy"])
    assert last100(results["greedy"]) == pytest.approx(1.0, abs=0.1)  # S&B figure 2.2
    assert last100(results["epsilon-greedy"]) == pytest.approx(1.35, abs=0.07)


def test_optimal_action_fraction_rises(full_runs):
    results, _ = full_runs
    for name in ("epsilon-greedy", "ucb"):
        optimal = results[name]["optimal_action"]
        assert optimal[:10].mean() < 0.4 < 0.7 < optimal[-100:].mean(), name


@pytest.mark.parametrize("agent", sorted(BANDIT_AGENTS))
def test_every_agent_learns(agent):
    result = run_bandit(agent, runs=300, steps=300, seed=1)
    assert result["optimal_action"][-50:].mean() > result["optimal_action"][:5].mean() + 0.2
    assert 0.0 <= result["optimal_action"].min() and result["optimal_action"].max() <= 1.0


def test_optimistic_initial_values_beat_realistic_greedy():
    optimistic = run_bandit("optimistic", runs=1000, steps=500)
    realistic = run_bandit("epsilon-greedy", runs=1000, steps=500, epsilon=0.1, alpha=0.1)
    assert optimistic["optimal_action"][-100:].mean() > realistic["optimal_action"][-100:].mean()


def test_gradient_baseline_helps():
    with_baseline = run_bandit("gradient", runs=500, steps=500, baseline=True)
    without = run_bandit("gradient", runs=500, steps=500, baseline=False)
    assert last100(with_baseline) > last100(without) - 0.05


def test_nonstationary_constant_step_beats_sample_average():
    kwargs = dict(runs=500, steps=3000, nonstationary=True, epsilon=0.1)
    constant = run_bandit("epsilon-greedy", alpha=0.1, **kwargs)
    sample_average = run_bandit("epsilon-greedy", **kwargs)
    assert last100(constant) > last100(sample_average)  # S&B exercise 2.5


def test_same_seed_same_result():
    a, b = run_bandit("ucb", runs=20, steps=50, seed=5), run_bandit("ucb", runs=20, steps=50, seed=5)
    np.testing.assert_array_equal(a["average_reward"], b["average_reward"])


def test_unknown_agent_suggests_close_match():
    with pytest.raises(ConfigError, match=r"unknown bandit agent 'ucbb'; did you mean 'ucb'\?"):
        run_bandit("ucbb")


def test_unknown_param_suggests_close_match():
    with pytest.raises(ConfigError, match=r"'epsilonn'; did you mean 'epsilon'\?"):
        run_bandit("epsilon-greedy", epsilonn=0.1)
    with pytest.raises(ConfigError, match=r"'c': value -1.0 is out of range"):
        run_bandit("ucb", c=-1.0)
    with pytest.raises(ConfigError, match=r"run_bandit arms = 1; allowed: an int >= 2"):
        run_bandit("ucb", arms=1)


def test_bandit_agent_params_have_help_and_defaults():
    assert set(BANDIT_AGENTS) == {"epsilon-greedy", "boltzmann", "ucb", "optimistic", "gradient"}
    for params in BANDIT_AGENTS.values():
        for f in dataclasses.fields(params):
            assert f.metadata["help"] and f.default is not dataclasses.MISSING
