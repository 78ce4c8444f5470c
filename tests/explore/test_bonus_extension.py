"""The `bonus` extension end to end: config fields and their errors, the deep-sea env, the
reward accounting in metrics.jsonl, the state-visit heatmap, checkpoints and resume."""

from __future__ import annotations

import json

import numpy as np
import pytest
from gymnasium import spaces

from rlplaybook.core.config import apply_overrides, validate
from rlplaybook.core.errors import ConfigError, EnvError
from rlplaybook.envs.deepsea import DeepSeaEnv
from rlplaybook.experiment import run
from rlplaybook.explore.bonuses import ICMBonus, _flat_obs
from rlplaybook.explore.extension import BonusConfig
from rlplaybook.explore.presets import EXPLORATION_PRESETS, preset_path

SEED_KEYS = {"reward/ext_mean", "reward/int_mean", "reward/total_mean", "reward/intrinsic_share"}


# ---- deep sea ------------------------------------------------------------------------------
def test_deep_sea_pays_only_the_all_right_path_and_its_mapping_is_fixed_by_the_seed():
    env = DeepSeaEnv(size=6, move_cost=0.01)
    env.reset(seed=0)
    total, steps, done = 0.0, 0, False
    while not done:
        right = env.right_action[env.row, env.col]
        obs, r, done, _, _ = env.step(right)
        total, steps = total + r, steps + 1
    assert steps == 5 and obs.argmax() == 5 * 6 + 5
    assert total == pytest.approx(1.0 - 5 * 0.01 / 6)
    env.reset(seed=0)
    for _ in range(5):  # always left: no cost, no reward
        _, r, done, _, _ = env.step(1 - env.right_action[env.row, env.col])
        assert r == 0.0
    assert done
    np.testing.assert_array_equal(DeepSeaEnv(6).right_action, env.right_action)
    assert not np.array_equal(DeepSeaEnv(6, mapping_seed=1).right_action, env.right_action)
    assert 0 < env.right_action.mean() < 1  # "right" is not one fixed action index
    with pytest.raises(ConfigError, match="size"):
        DeepSeaEnv(size=1)


# ---- config and errors ---------------------------------------------------------------------
def test_bonus_fields_resolve_from_set_and_the_extension_is_off_by_default():
    spec = run.resolve("dqn", "rlplaybook/DeepSea-v0", sets={"bonus": "simhash", "simhash_bits": "16",
                                                             "bonus_beta": "0.05"})
    section = spec.sections["bonus"]
    assert (section.bonus, section.simhash_bits, section.bonus_beta) == ("simhash", 16, 0.05)
    assert run.resolve("dqn", "rlplaybook/DeepSea-v0").sections["bonus"].bonus == "none"


@pytest.mark.parametrize("sets, match", [
    ({"bonus": "rdn"}, "rnd"),
    ({"bonus_beta": "-0.1"}, "bonus_beta"),
    ({"bonus_clip": "0"}, "bonus_clip"),
    ({"bonus_normalise": "std"}, "bonus_normalize"),
    ({"bonus_normalize": "z"}, "bonus_normalize"),
    ({"bonus_beta_final": "0", "bonus_schedule": "exponential"}, "exponential"),
])
def test_bad_bonus_settings_are_config_errors(sets, match):
    with pytest.raises(ConfigError, match=match):
        run.resolve("ppo", "rlplaybook/DeepSea-v0", sets=sets)


def test_unsupported_spaces_are_env_errors():
    with pytest.raises(EnvError, match="bonus=rnd"):
        _flat_obs(spaces.Box(0, 255, (32, 32, 3), np.uint8), "rnd")
    cfg = validate(apply_overrides(BonusConfig(), {"bonus": "icm"}))
    with pytest.raises(EnvError, match="action space"):
        ICMBonus(spaces.Discrete(3), spaces.MultiDiscrete([2, 2]), cfg, seed=0)


def test_heatmap_on_a_non_grid_env_is_refused_before_anything_is_written(tmp_path):
    spec = run.resolve("ppo", "CartPole-v1", sets={"visit_heatmap": True}, flags={"total_steps": 64})
    with pytest.raises(EnvError, match="visit_heatmap.*CartPole-v1"):
        run.train(spec, str(tmp_path / "r"), console=False)
    assert not (tmp_path / "r").exists()


# ---- through a run -------------------------------------------------------------------------
@pytest.mark.parametrize("bonus", ["count", "simhash", "pseudocount", "icm", "rnd"])
def test_each_bonus_runs_logs_the_seed_keys_and_evaluates_without_it(bonus, tmp_path):
    spec = run.resolve("ppo", "rlplaybook/DeepSea-v0",
                       sets={"bonus": bonus, "n_envs": 2, "n_steps": 16, "batch_size": 16, "n_epochs": 1,
                             "env_kwargs": {"size": 5}, "eval_episodes": 2, "tensorboard": False,
                             "bonus_train_every": 8},
                       flags={"total_steps": 128})
    summary, run_dir = run.train(spec, str(tmp_path / "r"), console=False)
    rows = [json.loads(x) for x in open(f"{run_dir}/metrics.jsonl")]
    updates = [r for r in rows if "ppo/policy_loss" in r]
    assert updates and all(SEED_KEYS | {"bonus/beta"} <= set(r) for r in updates)
    assert all(r["reward/int_mean"] > 0 for r in updates)
    # deep sea pays at most 1 per episode: a mean above that would mean the bonus leaked into eval
    assert summary["eval/return_mean"] <= 1.0
    if bonus in ("icm", "rnd"):
        assert any(k.startswith(f"{bonus}/") for k in updates[-1])


def test_heatmap_png_counts_every_training_visit_and_resume_keeps_bonus_state(tmp_path):
    sets = {"bonus": "count", "visit_heatmap": True, "n_envs": 2, "n_steps": 8, "batch_size": 16,
            "env_kwargs": {"size": 4}, "eval_episodes": 1, "tensorboard": False, "checkpoint_every": 32}
    spec = run.resolve("ppo", "rlplaybook/DeepSea-v0", sets=sets, flags={"total_steps": 64})
    summary, run_dir = run.train(spec, str(tmp_path / "r"), console=False)
    png = tmp_path / "r" / "visits.png"
    assert png.is_file() and png.read_bytes()[:4] == b"\x89PNG"
    stage = run.load_run(run_dir)[1].stage("bonus")  # the bonus stage of the transition pipeline
    visits = stage.visits.reshape(4, 4)
    assert visits.sum() == 64  # one visit per training env step (the state arrived in)
    assert visits[0].sum() == 0  # the start row is never arrived in
    counts = stage.bonus.counts[stage.bonus.keys(np.eye(16, dtype=np.float32))]
    np.testing.assert_array_equal(counts, stage.visits)  # the count bonus saw the same visits
    summary, _ = run.resume(run_dir, total_steps=96, console=False)
    stage = run.load_run(run_dir)[1].stage("bonus")
    assert stage.visits.sum() == 96 and summary["time/steps"] == 96


# ---- cookbook presets ----------------------------------------------------------------------
@pytest.mark.parametrize("name", sorted(EXPLORATION_PRESETS))
def test_every_cookbook_preset_resolves_for_its_algorithms(name):
    import yaml

    path = preset_path(name)
    values = yaml.safe_load(open(path))
    for algo in EXPLORATION_PRESETS[name]:
        algo, env = {"any": ("ppo", "rlplaybook/Hazard-v0"), "sac": ("sac", "Pendulum-v1")}.get(
            algo, (algo, "rlplaybook/DeepSea-v0"))
        spec = run.resolve(algo, env, config_file=path)
        resolved = spec.to_dict()
        assert all(resolved[k] == (tuple(v) if isinstance(v, list) else v) for k, v in values.items())


def test_unknown_preset_names_the_nearest():
    with pytest.raises(ConfigError, match="count_bonus"):
        preset_path("count_bonuses")


def test_a_fifo_smaller_than_one_vector_step_is_refused(tmp_path):
    spec = run.resolve("ppo", "rlplaybook/DeepSea-v0", sets={"bonus": "rnd", "bonus_buffer_size": 2,
                                                             "n_envs": 4}, flags={"total_steps": 64})
    with pytest.raises(ConfigError, match="bonus_buffer_size 2"):
        run.train(spec, str(tmp_path / "r"), console=False)
    assert not (tmp_path / "r").exists()


def test_bonus_and_constraint_compose_in_one_run(tmp_path):
    spec = run.resolve("ppo", "rlplaybook/Hazard-v0",
                       sets={"bonus": "count", "cost_limit": 1.0, "n_envs": 2, "n_steps": 16, "batch_size": 16,
                             "eval_episodes": 2, "tensorboard": False},
                       flags={"total_steps": 64})
    summary, run_dir = run.train(spec, str(tmp_path / "r"), console=False)
    rows = [json.loads(x) for x in open(f"{run_dir}/metrics.jsonl")]
    update = [r for r in rows if "ppo/policy_loss" in r][-1]
    assert SEED_KEYS | {"cost/rate", "lagrange/lambda"} <= set(update)
    assert "eval/cost_return" in summary
