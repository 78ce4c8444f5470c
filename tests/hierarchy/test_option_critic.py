"""Option-critic (hierarchy/option_critic.py): config ranges and spaces are one-line errors,
the CLI trains it on Four Rooms with a preset and logs options/*, and it learns."""

import json

import numpy as np
import pytest
from gymnasium.spaces import Box, Discrete

from rlplaybook.cli import main
from rlplaybook.core.config import apply_overrides, validate
from rlplaybook.core.errors import ConfigError, EnvError
from rlplaybook.envs.fourrooms import FourRoomsEnv
from rlplaybook.experiment import run
from rlplaybook.hierarchy.evaluation import run_episodes
from rlplaybook.hierarchy.option_critic import OptionCritic, OptionCriticConfig

QUIET = {"tensorboard": False, "progress": "off", "alerts": False}


@pytest.mark.parametrize("key, value, allowed", [("xi", 2.0, r"\[-1, 1\]"), ("temperature", 0.0, r"\[1e-06, 1e\+06\]"),
                                                 ("n_options", 0, r"\[1, 1024\]"),
                                                 ("alpha_critic", 0.0, r"\(0, 1\]")])
def test_out_of_range_settings_name_the_value_and_the_range(key, value, allowed):
    with pytest.raises(ConfigError, match=rf"'{key}': value {value} is out of range {allowed}") as info:
        validate(apply_overrides(OptionCriticConfig(), {key: value}))
    assert "\n" not in str(info.value)


def test_a_non_discrete_env_is_refused_in_one_line():
    with pytest.raises(EnvError, match=r"option-critic cannot use action space Box.*needs a Discrete\(n\) action"):
        OptionCritic(OptionCriticConfig(), Discrete(4), Box(-1, 1, (1,)), 1, 0)
    with pytest.raises(EnvError, match="option-critic cannot use observation space Box") as info:
        run.build_agent(run.resolve("option-critic", "CartPole-v1", sets=QUIET))
    assert "\n" not in str(info.value)


def test_cli_trains_option_critic_on_four_rooms_and_logs_option_metrics(tmp_path, capsys):
    with pytest.raises(SystemExit) as exc:
        main(["train", "option-critic", "--help"])
    out = capsys.readouterr().out
    assert exc.value.code == 0 and "xi" in out and "alpha_termination" in out
    run_dir = str(tmp_path / "oc")
    assert main(["train", "option-critic", "--env", "rlplaybook/FourRooms-v0", "--steps", "3000", "--run-dir",
                 run_dir, "--set", "tensorboard=false", "--set", "eval_episodes=2", "--json"]) == 0
    summary = json.loads(capsys.readouterr().out)
    assert summary["time/steps"] >= 3000
    rows = [json.loads(line) for line in open(f"{run_dir}/metrics.jsonl")]
    episodes = [r for r in rows if "episode/return" in r and "options/duration_mean" in r]
    assert episodes and all(f"options/usage/{i}" in episodes[-1] for i in range(4))
    assert 0 < episodes[-1]["options/termination_rate"] <= 1
    again = run.resolve(config_file=f"{run_dir}/config.yaml")
    assert again.agent.n_options == 4 and again.agent.xi == 0.0


def test_the_same_seed_gives_the_same_learning():
    def train(seed):
        agent = OptionCritic(OptionCriticConfig(), Discrete(104), Discrete(4), 1, seed)
        return run_episodes(agent, FourRoomsEnv(), 3, seed, max_steps=300), agent.Q_Omega.copy()
    (a, qa), (b, qb) = train(3), train(3)
    assert a == b and np.array_equal(qa, qb)


@pytest.mark.slow
def test_option_critic_learns_four_rooms():
    # 60 episodes from the uniform start, seeds 0-2: the mean steps to the goal of episodes
    # 40-60 against episodes 1-20 (the 5-seed transfer comparison: benchmarks/hierarchical.py)
    early, late = [], []
    for seed in (0, 1, 2):
        lengths = run_episodes(OptionCritic(OptionCriticConfig(), Discrete(104), Discrete(4), 1, seed),
                               FourRoomsEnv(), 60, seed, max_steps=1000)
        early.append(float(np.mean(lengths[:20])))
        late.append(float(np.mean(lengths[-20:])))
    print("option-critic mean steps, episodes 1-20:", early, "episodes 41-60:", late)
    assert all(b < 0.5 * a for a, b in zip(early, late)), (early, late)
