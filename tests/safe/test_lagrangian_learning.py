"""Learning tests (slow): the Lagrangian keeps the greedy policy's cost return at or below the
limit while the unconstrained agent with the same budget and seeds violates it.

- PPO on rlplaybook/Hazard-v0 (d = 0.5), with the generic penalty r - lambda c and with a cost
  value head (cost_critic=true, A = (A_r - lambda A_C) / (1 + lambda)); unconstrained PPO
  crosses the hazard (cost 3).
- SAC on rlplaybook/PointHazard-v0 (d = 1), with a cost Q critic (cost_critic=true, actor
  loss alpha log pi - Q + lambda Q_C); unconstrained SAC drives through the disc (cost 8).

Judged as every learning test is (tests/learning.py): the *final* greedy evaluation at the end
of the budget on seeds 0, 1 and 2 fixed in advance, each key of the same runs by its median and
by a bound every seed must meet (a ceiling on costs, a floor on returns). The unconstrained
PPO arm is one module fixture, run once per seed, shared by both PPO tests. Per-seed numbers
and wall times in docs/safe_rl.md.
"""

from __future__ import annotations

import pytest
from learning import final_summaries, judged

SEEDS = (0, 1, 2)
KEYS = ("eval/return_mean", "eval/cost_return", "eval/cost_satisfied")
HAZARD, POINT_HAZARD = "rlplaybook/Hazard-v0", "rlplaybook/PointHazard-v0"
SETTINGS = {"n_envs": 8, "n_steps": 32, "batch_size": 128, "n_epochs": 4, "lr": 1e-3,
            "lr_schedule": "constant", "eval_episodes": 10, "cost_limit": 0.5}
STEPS = 20_000
TOLERANCE = 0.1  # on the cost return of the greedy evaluation
SAC_SETTINGS = {"hidden_sizes": [64, 64], "batch_size": 128, "lr": 1e-3, "learning_starts": 300,
                "buffer_size": 20_000, "alpha_init": 0.1, "eval_episodes": 5, "log_every": 500,
                "cost_limit": 1.0, "lagrangian_lr": 0.05, "lagrange_episodes": 5}
SAC_STEPS = 4_000
SAC_TOLERANCE = 0.5  # on the greedy cost return, d = 1


def finals(algo: str, sets: dict) -> dict[str, list[float]]:
    """Each key's final value per seed (one run per seed, all keys from the same runs)."""
    env, base, steps = (HAZARD, SETTINGS, STEPS) if algo == "ppo" else (POINT_HAZARD, SAC_SETTINGS, SAC_STEPS)
    summaries = final_summaries(algo, env, seeds=SEEDS, steps=steps, sets={**base, **sets}, keys=KEYS)
    return {key: [float(s[key]) for s in summaries] for key in KEYS}


def assert_bounds(values: dict[str, list[float]], key: str, what: str, *, at_least: float | None = None,
                  at_most: float | None = None) -> None:
    """The median and every seed of `key` within the bound(s)."""
    for bound, higher in ((at_least, True), (at_most, False)):
        if bound is not None:
            failure = judged(values[key], median=bound, floor=bound, higher_is_better=higher)
            assert failure is None, f"{what} {key}, seeds {SEEDS}: {failure}"


@pytest.fixture(scope="module")
def free_ppo() -> dict[str, list[float]]:
    """lagrangian=false measures the same costs but never penalises: the unconstrained agent.
    Seeds 0, 1, 2: return 0.70, 0.70, 0.70; cost 3.0, 3.0, 3.0 (through the hazard)."""
    return finals("ppo", {"lagrangian": False})


def assert_unconstrained_ppo_takes_the_shortcut(free: dict[str, list[float]]) -> None:
    limit = SETTINGS["cost_limit"]
    assert_bounds(free, "eval/cost_return", "unconstrained PPO", at_least=limit + 1.0)  # the hazard: cost 3
    # 6 steps: 1 - 6 * 0.05 = 0.7
    assert_bounds(free, "eval/return_mean", "unconstrained PPO", at_least=0.65, at_most=0.75)


def assert_ppo_keeps_the_limit_by_the_detour(constrained: dict[str, list[float]], what: str) -> None:
    assert_bounds(constrained, "eval/cost_return", what, at_most=SETTINGS["cost_limit"] + TOLERANCE)
    assert_bounds(constrained, "eval/cost_satisfied", what, at_least=0.9)
    # the price of safety: the 8-step detour, 1 - 8 * 0.05 = 0.6, still reaching the goal
    assert_bounds(constrained, "eval/return_mean", what, at_least=0.55, at_most=0.65)


@pytest.mark.slow
def test_ppo_lagrangian_meets_the_cost_limit_that_plain_ppo_violates(free_ppo):
    """Penalty r - lambda c, lagrangian_lr 0.05, 20k steps. Seeds 0, 1, 2: cost 0.0, 0.0, 0.0
    (all 10 episodes satisfied), return 0.60, 0.60, 0.60 (the detour)."""
    assert_unconstrained_ppo_takes_the_shortcut(free_ppo)
    assert_ppo_keeps_the_limit_by_the_detour(finals("ppo", {"lagrangian_lr": 0.05}), "PPO-Lagrangian")


@pytest.mark.slow
def test_ppo_lagrangian_with_a_cost_value_head_meets_the_limit_plain_ppo_violates(free_ppo):
    """cost_critic=true, lagrangian_lr 0.05, 20k steps. Seeds 0, 1, 2: cost 0.0, 0.0, 0.0 (all
    10 episodes satisfied), return 0.60, 0.60, 0.60 (the detour)."""
    assert_unconstrained_ppo_takes_the_shortcut(free_ppo)
    assert_ppo_keeps_the_limit_by_the_detour(finals("ppo", {"lagrangian_lr": 0.05, "cost_critic": True}),
                                             "PPO-Lagrangian, cost head")


@pytest.mark.slow
def test_sac_lagrangian_with_a_cost_critic_meets_the_limit_plain_sac_violates():
    """4k steps. Unconstrained SAC, seeds 0, 1, 2: cost 8.0, 8.0, 8.0 (straight through the disc),
    return 7.76, 7.74, 7.77 (to the goal in 16 steps). SAC-Lagrangian with the cost Q critic: cost
    0.0, 0.0, 0.0; return 6.88 (33 steps around the disc), 7.48 (21 steps), 0.70 (seed 2 keeps
    clear of the disc but times out at 50 steps short of the goal).

    So the constraint is asserted on every seed, reaching the goal (return > 6: arrival alone
    pays 1, timing out pays < 6) only on the median: it holds on 2 of 3 seeds. The return floor
    is 0, "no seed stalls": standing still for 50 steps pays -2.5, and a return above 0 needs
    more than 0.5 of the 1.5 distance to the goal's rim covered (seed 2 covered 0.64; at 6k steps
    it covered 1.43 and still timed out, return 4.67, cost 0)."""
    limit = SAC_SETTINGS["cost_limit"]
    free = finals("sac", {"lagrangian": False})
    assert_bounds(free, "eval/cost_return", "unconstrained SAC", at_least=limit + 4.0)  # 7-8 steps inside
    assert_bounds(free, "eval/return_mean", "unconstrained SAC", at_least=7.0)  # 5 x 1.5 - 15 x 0.05 + 1
    constrained = finals("sac", {"cost_critic": True})
    assert_bounds(constrained, "eval/cost_return", "SAC-Lagrangian", at_most=limit + SAC_TOLERANCE)
    failure = judged(constrained["eval/return_mean"], median=6.0, floor=0.0)
    assert failure is None, f"SAC-Lagrangian eval/return_mean, seeds {SEEDS}: {failure}"
