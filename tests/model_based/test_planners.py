"""Planners on known objectives: CEM finds a quadratic's optimum, MPPI and random shooting
improve over the initial mean, the time budget falls back to the best-so-far, shapes are
batched over states and candidates, and bad settings are refused."""

from __future__ import annotations

import time

import pytest
import torch

from rlplaybook.core.errors import ConfigError
from rlplaybook.experiment import run
from rlplaybook.model_based.planners import Planner, PlannerConfig

TARGET = torch.tensor([[0.3, -0.5], [0.7, 0.1], [-0.2, 0.4], [0.0, -0.9], [0.5, 0.5]])  # [H=5, A=2]


def quadratic(cand: torch.Tensor) -> torch.Tensor:
    """-||a - target||^2 summed over the horizon, for candidates [B, N, H, A] -> [B, N]."""
    return -((cand - TARGET) ** 2).sum((-1, -2))


def planner(**kw) -> Planner:
    cfg = PlannerConfig(**{"horizon": 5, "population": 256, "elites": 32, "iterations": 6, **kw})
    return Planner(cfg, action_dim=2, generator=torch.Generator().manual_seed(0))


@pytest.mark.parametrize("update, extra", [("elites", {"iterations": 8}),
                                           ("weighted", {"iterations": 12, "cem_temperature": 3.0})])
def test_cem_finds_the_optimum_of_a_quadratic(update, extra):
    p = planner(cem_update=update, **extra)
    first, info = p.plan(quadratic, batch=3)
    plan = info["plan"]
    assert plan.shape == (3, 5, 2) and first.shape == (3, 2)
    assert torch.allclose(plan, TARGET.expand(3, -1, -1), atol=0.05), plan
    assert (info["plan_value"] > -0.05).all()


def test_smoothed_noise_keeps_unit_variance_and_correlates_in_time():
    p = planner(smoothing=0.9, horizon=5)
    z = p.noise(1, 20_000)[0]  # [N, H, A]
    assert torch.allclose(z.var(0), torch.ones(5, 2), atol=0.05)
    corr = torch.corrcoef(torch.stack([z[:, 0, 0], z[:, 1, 0]]))[0, 1]
    assert abs(corr - 0.9) < 0.02
    _, info = p.plan(quadratic, batch=1)  # smooth candidates still climb the objective
    assert quadratic(info["plan"][:, None])[0, 0] > quadratic(torch.zeros(1, 1, 5, 2))[0, 0] + 0.5


@pytest.mark.parametrize("kind", ["mppi", "random"])
def test_mppi_and_random_shooting_improve_over_the_initial_mean(kind):
    p = planner(planner=kind, iterations=3, population=512)
    start_value = quadratic(torch.zeros(1, 1, 5, 2))[0, 0]  # the initial mean (zeros)
    _, info = p.plan(quadratic, batch=2)
    achieved = quadratic(info["plan"][:, None])[:, 0]
    assert (achieved > start_value + 0.5).all(), (achieved, start_value)


def test_warm_start_shifts_the_plan_by_one_step():
    p = planner(iterations=8)
    _, info = p.plan(quadratic, batch=1)
    assert torch.equal(p.mean[0, :-1], info["plan"][0, 1:])
    assert torch.equal(p.mean[0, -1], torch.zeros(2))
    p.reset(torch.tensor([True]))
    assert torch.equal(p.mean, torch.zeros(1, 5, 2))


def test_time_budget_returns_the_best_sequence_so_far():
    calls = []

    def slow(cand):
        calls.append(cand.clone())
        time.sleep(0.02)
        return quadratic(cand)

    p = planner(iterations=10, time_budget_ms=1.0)
    first, info = p.plan(slow, batch=2)
    assert len(calls) == 1 and int(info["iterations"]) == 1 and bool(info["fallback"])
    scores = quadratic(calls[0])
    best = calls[0][torch.arange(2), scores.argmax(1)]  # the best candidate scored
    assert torch.equal(info["plan"], best) and torch.equal(first, best[:, 0])
    assert torch.allclose(info["plan_value"], scores.max(1).values)


def test_planning_is_batched_over_states_and_candidates():
    shapes = []

    def record(cand):
        shapes.append(tuple(cand.shape))
        return quadratic(cand)

    p = planner(iterations=3, population=64, elites=8)
    first, _ = p.plan(record, batch=7)
    assert shapes == [(7, 64, 5, 2)] * 3  # one score call per iteration, nothing per candidate
    assert first.shape == (7, 2) and (first.abs() <= 1).all()


def test_elites_above_population_is_refused():
    with pytest.raises(ConfigError, match="elites 100 exceeds population 50"):
        planner(population=50, elites=100)


@pytest.mark.parametrize("sets, match", [
    ({"population": 512, "elites": 600}, "elites 600 exceeds population 512"),
    ({"horizon": 0}, "'horizon': value 0 is out of range"),
    ({"population": 0}, "'population': value 0 is out of range"),
    ({"iterations": 0}, "'iterations': value 0 is out of range"),
    ({"planner": "cme"}, "did you mean 'cem'"),
    ({"cem_update": "softmax"}, "unknown value for 'cem_update'"),
    ({"smoothing": 1.5}, "'smoothing': value 1.5 is out of range"),
    ({"ensemble_size": 0}, "'ensemble_size': value 0 is out of range"),
    ({"model_activation": "swish"}, "unknown value for 'model_activation'"),
    ({"reward": "known"}, "unknown value for 'reward'"),
    ({"model_holdout": 0.0}, "'model_holdout': value 0.0 is out of range"),
])
def test_bad_mpc_configs_are_refused_by_name(sets, match):
    with pytest.raises(ConfigError, match=match):
        run.resolve("mpc", "Pendulum-v1", sets=sets)
