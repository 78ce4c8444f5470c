"""Learning tests on Pendulum-v1, seed 0, learned reward (reward=learned, the default) for
both methods. Budgets and settings are in each docstring; docs/model_based.md has the numbers."""

from __future__ import annotations

import time

import pytest

from rlplaybook.experiment import run

QUIET = {"tensorboard": False, "progress": "off"}


def train(algo, tmp_path, steps, **sets):
    spec = run.resolve(algo, "Pendulum-v1", sets={**QUIET, **sets}, flags={"seed": 0, "total_steps": steps})
    start = time.perf_counter()
    summary, _ = run.train(spec, str(tmp_path / algo), console=False)
    wall = time.perf_counter() - start
    print(f"{algo} Pendulum-v1: eval {summary['eval/return_mean']:.1f} at {summary['time/steps']} steps, "
          f"{wall:.0f}s")
    return summary


@pytest.mark.slow
def test_mpc_reaches_minus_300_on_pendulum_within_5000_real_steps(tmp_path):
    """The shipped preset: CEM with H=15, N=100, M=10, L=3 on a 5-member ensemble of 64x64
    MLPs (learned dynamics and reward), 200 random steps, refit after every episode.
    Evaluates (5 greedy episodes) every 600 real steps and stops at the first mean >= -300."""
    summary = train("mpc", tmp_path, 5_000, stop_at_return=-300)
    assert summary["eval/return_mean"] >= -300, summary
    assert summary["time/steps"] <= 5_000


@pytest.mark.slow
def test_mbpo_needs_at_most_half_the_real_steps_of_sac_to_reach_minus_200(tmp_path):
    """Both with their shipped presets (MBPO = the SAC preset + K=1 rollouts, 5:1 imagined,
    refit every 250 steps, 10 gradient steps per env step), evaluating every 250 real steps
    (10 greedy episodes) and stopping at the first mean >= -200."""
    every = {"eval_every": 250, "stop_at_return": -200}
    sac = train("sac", tmp_path, 6_000, **every)
    assert sac["eval/return_mean"] >= -200, sac  # the baseline itself must get there
    mbpo = train("mbpo", tmp_path, sac["time/steps"] // 2, **every)
    assert mbpo["eval/return_mean"] >= -200, (mbpo, sac["time/steps"])
    assert mbpo["time/steps"] <= sac["time/steps"] / 2
