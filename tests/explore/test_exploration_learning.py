"""Learning tests (slow): with the same step budget and seeds, the bonus solves our deep sea
where the plain algorithm does not.

Deep sea N x N (rlplaybook/DeepSea-v0): the all-right path pays 0.99 and a uniformly random
policy finds it with probability 2^-(N-1) per episode; "always left" pays 0. PPO runs on
N = 12; DQN on N = 14, because on 12 plain DQN's random phase found the goal for one of two
seeds. "Solved" = the greedy evaluation return is above 0.9.

Judged as every learning test is (tests/learning.py): the *final* greedy evaluation at the end
of the budget, seeds 0, 1 and 2 fixed in advance. The bonus must solve the median seed and every
seed (median and floor 0.9); the plain algorithm at the same settings, seeds and budget must
stay below 0.1 on the median and on every seed, so the control fails the bonus's bar. The plain
PPO arm is one module fixture, run once per seed, shared by every PPO test. Per-seed numbers and
wall times in docs/exploration.md ("Measured"). ICM has no test here: it solved 1 of the 3 seeds.

SimHash is tested where it matters, on continuous observations: deep sea with `obs_noise`, the
one-hot plus N(0, 0.01^2) noise per entry, so no observation repeats and exact counts are useless.
Its test counts solved seeds over six instead (its docstring says why).
"""

from __future__ import annotations

import statistics

import pytest
from learning import assert_learns, final_evaluations, judged

DEEP_SEA = "rlplaybook/DeepSea-v0"
SEEDS = (0, 1, 2)
SOLVED = 0.9  # the bonus's median and floor
UNSOLVED = 0.1  # the plain control's median and ceiling
PPO_SETTINGS = {"env_kwargs": {"size": 12}, "n_envs": 8, "n_steps": 32, "batch_size": 128, "n_epochs": 4,
                "lr": 1e-3, "lr_schedule": "constant", "eval_episodes": 1}
PPO_STEPS = 30_000
DQN_SETTINGS = {"env_kwargs": {"size": 14}, "n_envs": 2, "learning_starts": 500, "exploration_fraction": 0.3,
                "lr": 1e-3, "target_update_interval": 250, "train_freq": 1, "log_every": 1000,
                "eval_episodes": 1}
DQN_STEPS = 12_000
NOISY_DQN = {**DQN_SETTINGS, "env_kwargs": {"size": 14, "obs_noise": 0.01}}
SIMHASH_STEPS = 20_000


def solves(algo: str, sets: dict, steps: int) -> list[float]:
    return assert_learns(algo, DEEP_SEA, seeds=SEEDS, steps=steps, median=SOLVED, floor=SOLVED, sets=sets)


def assert_unsolved(plain: list[float], what: str) -> None:
    failure = judged(plain, median=UNSOLVED, floor=UNSOLVED, higher_is_better=False)
    assert failure is None, f"{what}, seeds {SEEDS}: {failure}"


@pytest.fixture(scope="module")
def plain_ppo() -> list[float]:
    """Plain PPO's final greedy return per seed (0, 1, 2): 0.000, 0.000, 0.000."""
    return final_evaluations("ppo", DEEP_SEA, seeds=SEEDS, steps=PPO_STEPS,
                             sets={**PPO_SETTINGS, "bonus": "none"})


@pytest.mark.slow
def test_ppo_with_rnd_solves_deep_sea_where_plain_ppo_does_not(plain_ppo):
    """RND beta 0.1, 30k steps. Final greedy return, seeds 0, 1, 2: 0.991, 0.991, 0.991
    (training mean > 0.9 from step 16.4k, 5.6k, 4.9k); plain PPO 0.000 on all three."""
    solves("ppo", {**PPO_SETTINGS, "bonus": "rnd", "bonus_beta": 0.1}, PPO_STEPS)
    assert_unsolved(plain_ppo, "plain PPO on deep sea 12")


@pytest.mark.slow
def test_ppo_with_rnd_and_an_intrinsic_value_head_solves_deep_sea_where_plain_ppo_does_not(plain_ppo):
    """RND for PPO as Burda et al. build it: V_ext (episodic, gamma) and V_int (non-episodic,
    gamma_int) heads, A = 2 A_ext + 1 A_int. gamma_int = 0.9 and beta = 0.5 (chosen on seeds 0
    and 1 before this test had three seeds). Deep-sea episodes last 11 steps, so the paper's 0.99
    makes an intrinsic horizon of ~9 episodes; with it, beta 0.1 solved seed 1 only and beta 0.5
    seed 0 only (docs/exploration.md). Final greedy return, seeds 0, 1, 2: 0.991, 0.991, 0.991
    (training mean > 0.9 from step 15.6k, 7.9k, 5.6k); plain PPO 0.000 on all three."""
    solves("ppo", {**PPO_SETTINGS, "bonus": "rnd", "bonus_beta": 0.5, "int_value_head": True, "gamma_int": 0.9},
           PPO_STEPS)
    assert_unsolved(plain_ppo, "plain PPO on deep sea 12")


@pytest.mark.slow
def test_ppo_with_a_pseudocount_bonus_solves_deep_sea_where_plain_ppo_does_not(plain_ppo):
    """The density model is the factorised Bernoulli over the one-hot bits, beta 0.1. Final
    greedy return, seeds 0, 1, 2: 0.991, 0.991, 0.991 (training mean > 0.9 from step 5.4k, 5.9k,
    4.9k); plain PPO 0.000 on all three."""
    solves("ppo", {**PPO_SETTINGS, "bonus": "pseudocount", "bonus_beta": 0.1}, PPO_STEPS)
    assert_unsolved(plain_ppo, "plain PPO on deep sea 12")


@pytest.mark.slow
def test_dqn_with_a_count_bonus_solves_deep_sea_where_plain_dqn_does_not():
    """Count bonus beta 0.2 -> 0, deep sea 14, 12k steps. Final greedy return, seeds 0, 1, 2:
    0.991, 0.991, 0.991; plain DQN 0.000, 0.000, 0.000."""
    solves("dqn", {**DQN_SETTINGS, "bonus": "count", "bonus_beta": 0.2, "bonus_beta_final": 0.0}, DQN_STEPS)
    plain = final_evaluations("dqn", DEEP_SEA, seeds=SEEDS, steps=DQN_STEPS, sets={**DQN_SETTINGS, "bonus": "none"})
    assert_unsolved(plain, "plain DQN on deep sea 14")


@pytest.mark.slow
def test_dqn_with_simhash_solves_noisy_deep_sea_where_plain_dqn_mostly_does_not():
    """16 bits, not the default 32: the noise moves A x by N(0, (0.01 ||A_k||)^2) ~ 0.14 per bit,
    which flips the bits whose projection of the cell is that small; with 32 bits a cell spread
    over more codes. 20k steps, seeds 0-5. Plain DQN's epsilon-greedy phase finds the treasure
    on some seeds by luck at this budget, so the claim is counted over six seeds rather than as
    a ceiling on three: SimHash solves >= 5 of 6 (median solved), plain DQN <= 3 of 6.

    Measured, seeds 0-9, final greedy return >= 0.9: SimHash 9 of 10 at 20k (4-5 of 10 at 12k,
    the budget this test had, whose three seeds happened to all solve); plain DQN 2 of 10; the
    exact count (every noisy observation new, so a constant bonus) 3 of 10 (docs/exploration.md)."""
    seeds = range(6)
    simhash = final_evaluations("dqn", DEEP_SEA, seeds=seeds, steps=SIMHASH_STEPS,
                                sets={**NOISY_DQN, "bonus": "simhash", "simhash_bits": 16, "bonus_beta": 0.2,
                                      "bonus_beta_final": 0.0})
    plain = final_evaluations("dqn", DEEP_SEA, seeds=seeds, steps=SIMHASH_STEPS, sets={**NOISY_DQN, "bonus": "none"})
    solved = [sum(value >= SOLVED for value in values) for values in (simhash, plain)]
    assert solved[0] >= 5 and statistics.median(simhash) >= SOLVED, f"SimHash on noisy deep sea 14: {simhash}"
    assert solved[1] <= 3, f"plain DQN on noisy deep sea 14 solved {solved[1]} of 6: {plain}"


# MountainCar-v0, RL-Zoo's PPO settings (benchmarks/exploration_mountaincar.py: the 300k
# comparison on seeds 0-4, plain PPO beside it). CI runs a fifth of that budget.
MOUNTAIN_CAR_PPO = {"n_envs": 16, "n_steps": 16, "batch_size": 64, "n_epochs": 4, "gamma": 0.99,
                    "gae_lambda": 0.98, "ent_coef": 0.0, "normalize_obs": True}
MOUNTAIN_CAR_RND = {"bonus": "rnd", "bonus_beta": 1.0, "bonus_beta_final": 0.0, "int_value_head": True,
                    "gamma_int": 0.99, "ext_adv_coef": 2.0, "int_adv_coef": 1.0, "bonus_lr": 1e-4,
                    "bonus_gradient_steps": 1}


@pytest.mark.slow
def test_ppo_with_rnd_reaches_the_flag_on_mountain_car():
    """-1 a step until the flag, 200-step limit: -200 is a greedy policy that never gets there.
    60k steps, final greedy return (10 episodes), seeds 0, 1, 2: -130.4, -133.5, -174.0. No
    control arm here: with these settings plain PPO also reaches the flag at 60k on two seeds
    (-170.2, -151.0, -200.0), so the contrast is the benchmark's (at 300k, median -110.5 with
    RND against -144.4 without, and the bonus arm there first)."""
    assert_learns("ppo", "MountainCar-v0", seeds=SEEDS, steps=60_000, median=-190.0, floor=-199.5,
                  sets={**MOUNTAIN_CAR_PPO, **MOUNTAIN_CAR_RND})
