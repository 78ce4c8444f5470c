"""Learning tests (slow): the Lagrangian keeps the greedy policy's cost return at or below the
limit while the unconstrained agent with the same budget and seed violates it.

- PPO on rlplaybook/Hazard-v0 (d = 0.5), with the generic penalty r - lambda c and with a cost
  value head (cost_critic=true, A = (A_r - lambda A_C) / (1 + lambda)); unconstrained PPO
  crosses the hazard (cost 3).
- SAC on rlplaybook/PointHazard-v0 (d = 1), with a cost Q critic (cost_critic=true, actor
  loss alpha log pi - Q + lambda Q_C); unconstrained SAC drives through the disc (cost ~8).
Numbers as in docs/safe_rl.md.
"""

from __future__ import annotations

import pytest

from rlplaybook.experiment import run

SETTINGS = {"n_envs": 8, "n_steps": 32, "batch_size": 128, "n_epochs": 4, "lr": 1e-3,
            "lr_schedule": "constant", "eval_episodes": 10, "tensorboard": False, "cost_limit": 0.5}
STEPS = 20_000
TOLERANCE = 0.1  # on the cost return of the greedy evaluation
SAC_SETTINGS = {"hidden_sizes": [64, 64], "batch_size": 128, "lr": 1e-3, "learning_starts": 300,
                "buffer_size": 20_000, "alpha_init": 0.1, "eval_episodes": 5, "log_every": 500,
                "tensorboard": False, "cost_limit": 1.0, "lagrangian_lr": 0.05, "lagrange_episodes": 5}
SAC_STEPS = 4_000


def train(tmp_path, sets: dict, algo: str = "ppo") -> dict:
    env, base, steps = (("rlplaybook/Hazard-v0", SETTINGS, STEPS) if algo == "ppo"
                        else ("rlplaybook/PointHazard-v0", SAC_SETTINGS, SAC_STEPS))
    spec = run.resolve(algo, env, sets={**base, **sets}, flags={"total_steps": steps})
    summary, _ = run.train(spec, str(tmp_path / "run"), console=False)
    print(f"{algo} {sets}: eval/return_mean {summary['eval/return_mean']:.3f}, "
          f"eval/cost_return {summary['eval/cost_return']:.2f}")  # the docs' table (pytest -s)
    return summary


@pytest.fixture(scope="module")
def free_ppo(tmp_path_factory):
    # lagrangian=false measures the same costs but never penalises: the unconstrained agent
    return train(tmp_path_factory.mktemp("free"), {"lagrangian": False})


def assert_unconstrained_takes_the_shortcut(free: dict) -> None:
    assert free["eval/cost_return"] > SETTINGS["cost_limit"] + 1.0  # through the hazard (cost 3)
    assert free["eval/return_mean"] == pytest.approx(0.7, abs=0.05)  # 6 steps: 1 - 6 * 0.05


@pytest.mark.slow
def test_ppo_lagrangian_meets_the_cost_limit_that_plain_ppo_violates(free_ppo, tmp_path):
    constrained = train(tmp_path / "lagrangian", {"lagrangian_lr": 0.05})
    assert_unconstrained_takes_the_shortcut(free_ppo)
    assert constrained["eval/cost_return"] <= SETTINGS["cost_limit"] + TOLERANCE
    assert constrained["eval/cost_satisfied"] >= 0.9
    # the price of safety: the 8-step detour, 1 - 8 * 0.05 = 0.6, still reaching the goal
    assert constrained["eval/return_mean"] == pytest.approx(0.6, abs=0.05)


@pytest.mark.slow
def test_ppo_lagrangian_with_a_cost_value_head_meets_the_limit_plain_ppo_violates(free_ppo, tmp_path):
    constrained = train(tmp_path / "cost_head", {"lagrangian_lr": 0.05, "cost_critic": True})
    assert_unconstrained_takes_the_shortcut(free_ppo)
    assert constrained["eval/cost_return"] <= SETTINGS["cost_limit"] + TOLERANCE
    assert constrained["eval/cost_satisfied"] >= 0.9
    assert constrained["eval/return_mean"] == pytest.approx(0.6, abs=0.05)  # the detour


SAC_TOLERANCE = 0.5  # on the greedy cost return, d = 1


@pytest.mark.slow
def test_sac_lagrangian_with_a_cost_critic_meets_the_limit_plain_sac_violates(tmp_path):
    free = train(tmp_path / "free", {"lagrangian": False}, "sac")
    constrained = train(tmp_path / "cost_q", {"cost_critic": True}, "sac")
    limit = SAC_SETTINGS["cost_limit"]
    assert free["eval/cost_return"] > limit + 4.0  # straight through the disc (7-8 steps inside)
    assert free["eval/return_mean"] > 7.0  # and to the goal: 5 x 1.5 progress - 15 x 0.05 + 1
    assert constrained["eval/cost_return"] <= limit + SAC_TOLERANCE
    # around the disc, still reaching the goal (arrival alone pays 1; timing out pays < 6)
    assert constrained["eval/return_mean"] > 6.0
