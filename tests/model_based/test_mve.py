"""Model value expansion (model_based/mve.py): the expanded target is the seed's V_MVE formula,
logging does not change learning, resume is exact, and bad inputs are refused by name."""

from __future__ import annotations

import json
import os

import numpy as np
import pytest
import torch
from gymnasium import spaces

from rlplaybook.core.errors import ConfigError, EnvError
from rlplaybook.experiment import run
from rlplaybook.model_based.mve import SACMVE, TD3MVE, TD3MVEConfig

TINY = {"ensemble_size": 3, "model_hidden_sizes": (16, 16), "model_max_epochs": 5, "hidden_sizes": (16, 16),
        "batch_size": 32, "learning_starts": 50, "model_refresh_every": 50, "buffer_size": 1_000,
        "mve_horizon": 2, "tensorboard": False, "progress": "off", "eval_episodes": 1,
        "env_kwargs": {"max_episode_steps": 50}}
BOX3, BOX1 = spaces.Box(-1, 1, (3,), np.float32), spaces.Box(-2, 2, (1,), np.float32)


def rows_of(run_dir):
    return [json.loads(line) for line in open(os.path.join(run_dir, "metrics.jsonl"))]


def test_td3_expanded_target_is_the_discounted_model_rewards_plus_the_discounted_tail_value():
    """With a known stand-in model (s' = s + 0.1, r = sum(s)) and no smoothing noise, V_MVE(s')
    = sum_k gamma^k r_k + gamma^H min_j Q_target_j(s_H, mu_target(s_H)), computed by hand."""
    cfg = TD3MVEConfig(mve_horizon=3, gamma=0.9, target_policy_noise=0.0, hidden_sizes=(8,))
    agent = TD3MVE(cfg, BOX3, BOX1, 1, 0)
    agent.fits = 1
    agent.model_step = lambda s, a, sample: (s + 0.1, s.sum(1))
    s0 = torch.randn(4, 3)
    value, first_action = agent.bootstrap(s0)
    expected, s = torch.zeros(4), s0
    for k in range(3):
        expected += 0.9 ** k * s.sum(1)
        s = s + 0.1
    with torch.no_grad():
        expected += 0.9 ** 3 * agent.critic_target(s, agent.actor_target(s)).min(0).values
        assert torch.allclose(first_action, agent.actor_target(s0))
    assert torch.allclose(value, expected, atol=1e-6)
    agent.config.mve_horizon = 0  # the algorithm's own one-step bootstrap
    with torch.no_grad():
        own = agent.critic_target(s0, agent.actor_target(s0)).min(0).values
    assert torch.allclose(agent.bootstrap(s0)[0], own)


def test_sac_expansion_subtracts_the_entropy_term_at_every_imagined_step():
    agent = SACMVE(SACMVE.Config(mve_horizon=2, gamma=0.5, hidden_sizes=(8,)), BOX3, BOX1, 1, 0)
    agent.fits = 1
    agent.model_step = lambda s, a, sample: (s, torch.zeros(len(s)))  # a model that stands still
    agent.policy_step = lambda s, alpha: (torch.zeros(len(s), 1), torch.full((len(s),), 1.0))
    s0 = torch.randn(5, 3)
    value, _ = agent.bootstrap(s0, torch.tensor(1.0))
    with torch.no_grad():
        tail = agent.critic_target(s0, torch.zeros(5, 1)).min(0).values - 1.0
    assert torch.allclose(value, -1.0 - 0.5 * 1.0 + 0.25 * tail, atol=1e-6)


@pytest.mark.parametrize("algo", ["sac-mve", "td3-mve"])
def test_runs_log_the_gap_and_resume_exactly(algo, tmp_path):
    """A run logs mve/horizon and mve/target_gap after the first fit; log_every does not change
    what is learned; a run stopped at 100 steps and resumed to 150 ends with the same weights."""
    sets = {**TINY, "log_every": 25, "eval_every": 0}
    spec = run.resolve(algo, "Pendulum-v1", sets=sets, flags={"seed": 1, "total_steps": 150})
    full, full_dir = run.train(spec, str(tmp_path / "full"), console=False)
    rows = rows_of(full_dir)
    gaps = [r["mve/target_gap"] for r in rows if "mve/target_gap" in r]
    assert gaps and all(np.isfinite(gaps)) and [r["mve/horizon"] for r in rows if "mve/horizon" in r][-1] == 2
    quiet = run.resolve(algo, "Pendulum-v1", sets={**sets, "log_every": 1000},
                        flags={"seed": 1, "total_steps": 150})
    other, _ = run.train(quiet, str(tmp_path / "quiet"), console=False)
    assert other["eval/return_mean"] == full["eval/return_mean"]
    half = run.resolve(algo, "Pendulum-v1", sets={**sets, "checkpoint_every": 100},
                       flags={"seed": 1, "total_steps": 100})
    _, half_dir = run.train(half, str(tmp_path / "half"), console=False)
    resumed, _ = run.resume(half_dir, total_steps=150, console=False)
    assert resumed["eval/return_mean"] == full["eval/return_mean"]


@pytest.mark.parametrize("algo, sets, match", [
    ("sac-mve", {"n_step": 3}, "n_step=1, prioritized=false, her=false"),
    ("td3-mve", {"prioritized": True}, "n_step=1, prioritized=false, her=false"),
    ("sac-mve", {"cost_critic": True}, "cost_critic=true is not supported"),
    ("td3-mve", {"mve_horizon": -1}, "'mve_horizon': value -1 is out of range"),
    ("sac-mve", {"mve_horizon": 101}, "'mve_horizon': value 101 is out of range"),
    ("td3-mve", {"model_activation": "gelu"}, "unknown value for 'model_activation'"),
])
def test_bad_mve_configs_are_refused_by_name(algo, sets, match):
    with pytest.raises(ConfigError, match=match):
        run.resolve(algo, "Pendulum-v1", sets=sets)


@pytest.mark.parametrize("cls", [SACMVE, TD3MVE])
def test_discrete_actions_and_image_observations_are_refused(cls):
    with pytest.raises(EnvError, match="Box action space"):
        cls.check_spaces(BOX3, spaces.Discrete(3))
    with pytest.raises(EnvError, match="vector observations|models flat vector states"):  # SAC takes images
        cls.check_spaces(spaces.Box(0, 255, (8, 8, 3), np.uint8), BOX1)
    with pytest.raises(EnvError, match="1-D Box observation space"):
        cls.check_spaces(spaces.Dict({"x": BOX3}), BOX1)


@pytest.mark.slow
def test_td3_mve_solves_pendulum_in_5000_real_steps_where_td3_has_not():
    """Both with their shipped presets (td3-mve = the TD3 preset + H=3 expansion through a 5 x
    64x64 ensemble refit every 250 steps), 5,000 real steps, seeds 0-2, final evaluation of 10
    greedy episodes. Measured finals: td3-mve -153 / -163 / -137, TD3 -480 / -809 / -248 (TD3
    gets there by 6,000-10,000 steps). td3-mve's median >= -200 and none below -300; TD3's median
    <= -400 at the same real steps."""
    from learning import assert_does_not_learn, assert_learns

    assert_learns("td3-mve", "Pendulum-v1", seeds=(0, 1, 2), steps=5_000, median=-200, floor=-300,
                  sets={"eval_every": 0})
    assert_does_not_learn("td3", "Pendulum-v1", seeds=(0, 1, 2), steps=5_000, median=-400, ceiling=-200,
                          sets={"eval_every": 0})
