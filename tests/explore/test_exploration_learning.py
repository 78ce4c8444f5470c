"""Learning tests (slow): with the same step budget and seed, the bonus solves our deep sea
where the plain algorithm does not.

Deep sea N x N (rlplaybook/DeepSea-v0): the all-right path pays 0.99 and a uniformly random
policy finds it with probability 2^-(N-1) per episode; "always left" pays 0. PPO runs on
N = 12; DQN on N = 14, because on 12 plain DQN's random phase found the goal for one of two
seeds. "Solved" = the greedy evaluation return is above 0.9. Numbers in docs/exploration.md.

SimHash is tested where it matters, on continuous observations: deep sea with `obs_noise`, the
one-hot plus N(0, 0.01^2) noise per entry, so no observation repeats and exact counts are useless.
"""

from __future__ import annotations

import json

import pytest

from rlplaybook.experiment import run

DEEP_SEA = "rlplaybook/DeepSea-v0"
SOLVED = 0.9
PPO_SETTINGS = {"env_kwargs": {"size": 12}, "n_envs": 8, "n_steps": 32, "batch_size": 128, "n_epochs": 4,
                "lr": 1e-3, "lr_schedule": "constant", "eval_episodes": 1, "tensorboard": False}
PPO_STEPS = 30_000
DQN_SETTINGS = {"env_kwargs": {"size": 14}, "n_envs": 2, "learning_starts": 500, "exploration_fraction": 0.3,
                "lr": 1e-3, "target_update_interval": 250, "train_freq": 1, "log_every": 1000,
                "eval_episodes": 1, "tensorboard": False}
DQN_STEPS = 12_000
NOISY_DQN = {**DQN_SETTINGS, "env_kwargs": {"size": 14, "obs_noise": 0.01}}


def train(tmp_path_factory, algo: str, sets: dict, steps: int) -> dict:
    spec = run.resolve(algo, DEEP_SEA, sets=sets, flags={"total_steps": steps})
    summary, run_dir = run.train(spec, str(tmp_path_factory.mktemp(algo) / "run"), console=False)
    rows = [json.loads(line) for line in open(f"{run_dir}/metrics.jsonl")]
    solved_at = next((r["time/steps"] for r in rows if r.get("episode/return_mean", 0) > SOLVED), None)
    print(f"{algo} bonus={sets['bonus']}: eval/return_mean {summary['eval/return_mean']:.3f}, "
          f"training episodes' mean first > {SOLVED} at step {solved_at}")  # the docs' table (pytest -s)
    return summary


@pytest.fixture(scope="module")
def plain_ppo(tmp_path_factory):
    return train(tmp_path_factory, "ppo", {**PPO_SETTINGS, "bonus": "none"}, PPO_STEPS)


@pytest.mark.slow
def test_ppo_with_rnd_solves_deep_sea_where_plain_ppo_does_not(plain_ppo, tmp_path_factory):
    rnd = train(tmp_path_factory, "ppo", {**PPO_SETTINGS, "bonus": "rnd", "bonus_beta": 0.1}, PPO_STEPS)
    assert rnd["eval/return_mean"] > SOLVED
    assert plain_ppo["eval/return_mean"] < 0.1


@pytest.mark.slow
def test_ppo_with_icm_improves_over_plain_ppo_on_deep_sea(plain_ppo, tmp_path_factory):
    """ICM is the weaker bonus here: over seeds 0 and 1 it solves one (seed 1, from about
    20k steps) and plain PPO neither, so the claim tested is "improves", over two seeds."""
    icm_sets = {**PPO_SETTINGS, "bonus": "icm", "bonus_beta": 0.1, "bonus_beta_final": 0.0}
    icm = [train(tmp_path_factory, "ppo", {**icm_sets, "seed": seed}, PPO_STEPS)["eval/return_mean"]
           for seed in (0, 1)]
    plain = [plain_ppo["eval/return_mean"],
             train(tmp_path_factory, "ppo", {**PPO_SETTINGS, "bonus": "none", "seed": 1}, PPO_STEPS)[
                 "eval/return_mean"]]
    assert sum(r > SOLVED for r in icm) >= 1
    assert all(r < 0.1 for r in plain)
    assert sum(icm) / 2 > sum(plain) / 2 + 0.4


@pytest.mark.slow
def test_dqn_with_a_count_bonus_solves_deep_sea_where_plain_dqn_does_not(tmp_path_factory):
    count = train(tmp_path_factory, "dqn", {**DQN_SETTINGS, "bonus": "count", "bonus_beta": 0.2,
                                            "bonus_beta_final": 0.0}, DQN_STEPS)
    plain = train(tmp_path_factory, "dqn", {**DQN_SETTINGS, "bonus": "none"}, DQN_STEPS)
    assert count["eval/return_mean"] > SOLVED
    assert plain["eval/return_mean"] < 0.1


@pytest.mark.slow
def test_ppo_with_rnd_and_an_intrinsic_value_head_solves_deep_sea_where_plain_ppo_does_not(
        plain_ppo, tmp_path_factory):
    """RND for PPO as Burda et al. build it: V_ext (episodic, gamma) and V_int (non-episodic,
    gamma_int) heads, A = 2 A_ext + 1 A_int. gamma_int = 0.9 and beta = 0.5 were the setting
    that solved deep sea 12 in 30k steps on both seeds we tried (0: ~16k, 1: ~8k). Deep-sea
    episodes last 11 steps, so the paper's 0.99 makes an intrinsic horizon of ~9 episodes.
    With it, beta 0.1 solved seed 1 only and beta 0.5 seed 0 only (docs/exploration.md)."""
    sets = {**PPO_SETTINGS, "bonus": "rnd", "bonus_beta": 0.5, "int_value_head": True, "gamma_int": 0.9}
    two_heads = train(tmp_path_factory, "ppo", sets, PPO_STEPS)
    assert two_heads["eval/return_mean"] > SOLVED
    assert plain_ppo["eval/return_mean"] < 0.1


@pytest.mark.slow
def test_dqn_with_simhash_solves_noisy_deep_sea_where_plain_dqn_and_exact_counts_do_not(tmp_path_factory):
    """16 bits, not the default 32: the noise moves A x by N(0, (0.01 ||A_k||)^2) ~ 0.14 per bit,
    which flips the bits whose projection of the cell is that small; with 32 bits a cell spread
    over more codes. The exact count is the control: the same bonus without the hash fails."""
    beta = {"bonus_beta": 0.2, "bonus_beta_final": 0.0}
    simhash = train(tmp_path_factory, "dqn", {**NOISY_DQN, "bonus": "simhash", "simhash_bits": 16, **beta},
                    DQN_STEPS)
    exact = train(tmp_path_factory, "dqn", {**NOISY_DQN, "bonus": "count", **beta}, DQN_STEPS)
    plain = train(tmp_path_factory, "dqn", {**NOISY_DQN, "bonus": "none"}, DQN_STEPS)
    assert simhash["eval/return_mean"] > SOLVED
    assert exact["eval/return_mean"] < 0.1
    assert plain["eval/return_mean"] < 0.1


@pytest.mark.slow
def test_ppo_with_a_pseudocount_bonus_solves_deep_sea_where_plain_ppo_does_not(plain_ppo, tmp_path_factory):
    """The density model is the factorised Bernoulli over the one-hot bits. Seeds 0 and 1 are
    solved (training mean > 0.9 from about 5.4k and 5.9k steps), plain PPO solves neither."""
    sets = {**PPO_SETTINGS, "bonus": "pseudocount", "bonus_beta": 0.1}
    pseudo = [train(tmp_path_factory, "ppo", {**sets, "seed": seed}, PPO_STEPS)["eval/return_mean"]
              for seed in (0, 1)]
    plain = [plain_ppo["eval/return_mean"],
             train(tmp_path_factory, "ppo", {**PPO_SETTINGS, "bonus": "none", "seed": 1}, PPO_STEPS)[
                 "eval/return_mean"]]
    assert all(r > SOLVED for r in pseudo)
    assert all(r < 0.1 for r in plain)
