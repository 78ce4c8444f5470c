"""Deep option-critic (hierarchy/deep_option_critic.py): bad inputs are one-line errors, the
per-env option is held until its termination fires and dropped at an episode's end, the
n-step return bootstraps through U(s', w), the CLI logs options/* and `curves` draws them,
and it learns CartPole."""

import json
import os
import subprocess
import sys

import numpy as np
import pytest
import torch
from gymnasium.spaces import Box, Discrete, MultiDiscrete
from learning import assert_learns

from rlplaybook.cli import main
from rlplaybook.core.agent import Transition
from rlplaybook.core.config import apply_overrides, validate
from rlplaybook.core.errors import ConfigError, EnvError
from rlplaybook.hierarchy.deep_option_critic import DeepOptionCritic, DeepOptionCriticConfig

BOX = Box(-1.0, 1.0, (3,), np.float32)
SMALL = {"hidden_sizes": (8,), "n_options": 3, "n_steps": 4}


def agent(n_envs=2, seed=0, **sets):
    cfg = apply_overrides(DeepOptionCriticConfig(), {**SMALL, **sets})
    return DeepOptionCritic(cfg, BOX, Discrete(2), n_envs, seed)


def force_terminations(oc, logit: float) -> None:
    """beta_w(s) = sigmoid(logit) everywhere: the head's weights 0, its bias `logit`."""
    with torch.no_grad():
        oc.net.beta.weight.zero_()
        oc.net.beta.bias.fill_(logit)


def step(oc, obs, terminated=(False, False), truncated=(False, False), reward=1.0):
    actions = oc.act(obs)
    n = len(obs)
    oc.observe(Transition(obs, actions, np.full(n, reward, np.float32), obs, np.array(terminated),
                          np.array(truncated), {}))
    return actions


@pytest.mark.parametrize("space", [Box(-1, 1, (2,)), MultiDiscrete([2, 2])])
def test_a_non_discrete_action_space_is_refused_in_one_line(space):
    with pytest.raises(EnvError, match=rf"deep-option-critic cannot use action space {type(space).__name__}") as info:
        DeepOptionCritic(DeepOptionCriticConfig(), BOX, space, 1, 0)
    assert "\n" not in str(info.value)


@pytest.mark.parametrize("key, value, allowed", [("xi", 2.0, r"\[-1, 1\]"), ("n_options", 0, r"\[1, 1024\]"),
                                                 ("epsilon", 1.5, r"\[0, 1\]"), ("lr", 0.0, r"\(0")])
def test_out_of_range_settings_name_the_value_and_the_range(key, value, allowed):
    with pytest.raises(ConfigError, match=rf"'{key}': value {value} is out of range {allowed}") as info:
        validate(apply_overrides(DeepOptionCriticConfig(), {key: value}))
    assert "\n" not in str(info.value)


def test_the_tabular_learner_points_at_the_deep_one_for_other_observations():
    from rlplaybook.hierarchy.option_critic import OptionCritic, OptionCriticConfig

    with pytest.raises(EnvError, match="deep-option-critic takes any observation space"):
        OptionCritic(OptionCriticConfig(), BOX, Discrete(2), 1, 0)


def test_importing_the_tabular_learners_does_not_import_torch():
    code = ("import sys; import rlplaybook.hierarchy, rlplaybook.hierarchy.option_critic, "
            "rlplaybook.hierarchy.learners; print('torch' in sys.modules)")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True).stdout
    assert out.strip() == "False"


def test_an_option_persists_until_its_termination_fires():
    oc = agent(epsilon=1.0)  # uniform options: a fresh choice would often differ
    obs = np.zeros((2, 3), np.float32)
    force_terminations(oc, -30.0)  # beta ~ 0: nothing ends
    step(oc, obs)
    held = oc.current.copy()
    for _ in range(20):
        step(oc, obs)
        np.testing.assert_array_equal(oc.current, held)
    assert oc.terminations == 0 and oc.duration.tolist() == [21, 21]
    held_report = oc.update()
    assert "options/duration_mean" not in held_report  # no option ended: no duration, not 0
    assert held_report["options/termination_rate"] == 0.0
    force_terminations(oc, 30.0)  # beta ~ 1: each step ends the option
    step(oc, obs)
    assert oc.current.tolist() == [-1, -1] and oc.terminations == 2
    assert oc.previous.tolist() == held.tolist()  # the termination loss sees who ran into s'
    step(oc, obs)
    assert (oc.current == -1).all() and (oc.duration == 1).all()  # chosen afresh, then ended again


def test_the_per_env_option_resets_at_an_episode_end_only_there():
    oc = agent()
    obs = np.zeros((2, 3), np.float32)
    force_terminations(oc, -30.0)
    step(oc, obs)
    step(oc, obs, terminated=(True, False))
    assert oc.current[0] == -1 and oc.current[1] >= 0
    assert oc.previous[0] == -1 and oc.previous[1] == oc.current[1]  # no termination loss at a first state
    step(oc, obs, truncated=(False, True))
    assert oc.current[0] >= 0 and oc.current[1] == -1
    assert oc.terminations == 0  # episode ends are not counted as terminations
    assert sorted(oc.ended_durations) == [2, 3]


def test_the_n_step_return_bootstraps_through_u_and_stops_at_terminal_states():
    oc = agent(n_envs=2, gamma=0.5, n_steps=3)
    obs = np.zeros((2, 3), np.float32)
    step(oc, obs)
    step(oc, obs, terminated=(True, False))
    step(oc, obs)
    boot = np.stack(oc.roll["bootstrap"])
    assert boot[1, 0] == 0.0  # terminal: nothing follows
    returns = oc._returns()
    # env 0: the episode ended at step 1, so step 0's return stops there; step 2 bootstraps
    np.testing.assert_allclose(returns[:, 0], [1 + 0.5 * 1, 1, 1 + 0.5 * boot[2, 0]], rtol=1e-6)
    # env 1: one 3-step return bootstrapped by U(s_3, w_2)
    np.testing.assert_allclose(returns[:, 1], [1 + 0.5 + 0.25 + 0.125 * boot[2, 1],
                                               1 + 0.5 + 0.25 * boot[2, 1], 1 + 0.5 * boot[2, 1]], rtol=1e-6)
    metrics = oc.update()
    assert metrics is not None and not oc.roll["obs"]
    assert {"options/duration_mean", "options/termination_rate", "options/usage/0"} <= set(metrics)
    assert sum(metrics[f"options/usage/{i}"] for i in range(3)) == pytest.approx(1.0)


def test_cli_trains_it_logs_option_metrics_and_curves_draws_them(tmp_path, capsys):
    with pytest.raises(SystemExit) as exc:
        main(["train", "deep-option-critic", "--help"])
    assert exc.value.code == 0 and "xi" in capsys.readouterr().out
    run_dir = str(tmp_path / "doc")
    assert main(["train", "deep-option-critic", "--env", "CartPole-v1", "--steps", "2000", "--run-dir", run_dir,
                 "--set", "tensorboard=false", "--set", "progress=off", "--set", "eval_episodes=2",
                 "--set", "n_options=3", "--json"]) == 0
    summary = json.loads(capsys.readouterr().out)
    assert summary["time/steps"] >= 2000
    rows = [json.loads(line) for line in open(f"{run_dir}/metrics.jsonl")]
    updates = [r for r in rows if "options/usage/0" in r]
    assert updates and all(f"options/usage/{i}" in updates[-1] for i in range(3))
    assert 0 <= updates[-1]["options/termination_rate"] <= 1
    out = str(tmp_path / "usage.png")
    assert main(["curves", run_dir, "--out", out]) == 0
    assert os.path.getsize(out) > 0


@pytest.mark.slow
def test_deep_option_critic_learns_cartpole():
    # the CartPole preset (lr 2e-3, 8 envs) for 75k steps, seeds fixed before any run; measured
    # finals 500, 500, 500 (docs/hierarchical.md); floor and median leave room for other BLAS
    assert_learns("deep-option-critic", "CartPole-v1", seeds=(0, 1, 2), steps=75_000, median=450, floor=300)
