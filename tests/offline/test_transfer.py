"""--init-from RUN_DIR[:part]: weights copied by part after a spaces check, one-line errors
for a bad source, and offline-to-online (an offline learner fine-tuning in the env with its
replay seeded from the source run's dataset)."""

from __future__ import annotations

import re

import pytest
import torch
from offline_datasets import EXPERT, PENDULUM

from rlplaybook.cli import main
from rlplaybook.experiment import run
from rlplaybook.experiment.checkpoint import latest_checkpoint, load_checkpoint

QUIET = ["--set", "tensorboard=false", "--set", "eval_episodes=1", "--set", "hidden_sizes=8"]


@pytest.fixture(scope="module")
def source(datasets, tmp_path_factory):
    """A short TD3+BC run on the expert dataset (normalised states: its statistics travel too)."""
    run_dir = str(tmp_path_factory.mktemp("runs") / "td3bc")
    assert main(["train", "td3bc", "--dataset", EXPERT, "--steps", "40", "--run-dir", run_dir, *QUIET]) == 0
    return run_dir


def agent_state(run_dir):
    return load_checkpoint(latest_checkpoint(run_dir))["agent"]


def test_policy_part_copies_the_actor_and_leaves_the_critic(source, tmp_path):
    spec = run.resolve(
        "td3bc",
        PENDULUM,
        sets={"tensorboard": False, "hidden_sizes": (8,), "init_from": f"{source}:policy"},
        flags={"total_steps": 1, "seed": 9},
    )
    agent = run.build_agent(spec)
    fresh_critic = {k: v.clone() for k, v in agent.critic.state_dict().items()}
    info = run.warm_start_agent(agent, spec)
    want = agent_state(source)
    assert info["part"] == "policy" and info["tensors"] > 0
    for key, value in agent.actor.state_dict().items():
        assert torch.equal(value, want["actor"][key]), key
    assert torch.equal(agent.obs_mean, want["obs_mean"]) and torch.equal(agent.obs_std, want["obs_std"])
    for key, value in agent.critic.state_dict().items():
        assert torch.equal(value, fresh_critic[key]), key


def test_offline_to_online_fine_tunes_in_the_env_with_the_dataset_in_replay(source, tmp_path, capsys):
    run_dir = tmp_path / "online"
    code = main(
        [
            "train",
            "td3bc",
            "--env",
            PENDULUM,
            "--init-from",
            source,
            "--steps",
            "60",
            "--run-dir",
            str(run_dir),
            *QUIET,
            "--set",
            "log_every=30",
            "--set",
            "batch_size=16",
        ]
    )
    assert code == 0, capsys.readouterr().err
    lines = (run_dir / "metrics.jsonl").read_text().splitlines()
    first = next(line for line in lines if "replay/size" in line)
    assert '"replay/size": 4030' in first  # 4000 dataset transitions + 30 env steps


def bad_cases(source):
    return [
        (
            ["td3bc", "--env", "MountainCarContinuous-v0", "--init-from", source],
            r"--init-from .*: its spaces Box\(.*\) differ from this run's Box",
        ),
        (
            ["td3bc", "--env", PENDULUM, "--init-from", f"{source}:brain"],
            r"unknown --init-from part 'brain' \(allowed: all, critic, encoder, policy\)",
        ),
        (
            ["td3bc", "--env", PENDULUM, "--init-from", "/nonexistent/run"],
            r"'/nonexistent/run' is not a run directory",
        ),
        (
            ["td3bc", "--env", PENDULUM, "--init-from", f"{source}:encoder"],
            r"the td3bc run has no encoder weights this td3bc agent shares \(allowed here: policy, critic, all\)",
        ),
        (
            ["td3bc", "--env", PENDULUM, "--init-from", source, "--set", "hidden_sizes=16"],
            r"actor.net.0.weight has shape \(8, 3\) there and \(16, 3\) here",
        ),
    ]


@pytest.mark.parametrize("case", range(5))
def test_a_bad_init_from_is_one_line_and_writes_nothing(case, source, tmp_path, capsys):
    args, pattern = bad_cases(source)[case]
    run_dir = tmp_path / "run"
    code = main(["train", *args, "--run-dir", str(run_dir), *QUIET[:4]])
    err = capsys.readouterr().err
    assert code == 2, err
    lines = err.strip().splitlines()
    assert len(lines) == 1 and re.search(pattern, lines[0]), err
    assert not run_dir.exists()


@pytest.mark.slow
def test_ppo_warm_started_from_a_nominal_pole_masters_a_longer_one_sooner(tmp_path):
    """Issue 14's transfer claim. PPO (CartPole preset settings) trained 40k steps on
    rlplaybook/CartPoleParam-v0 at the nominal half-length 0.5, then 20k steps on half-length
    1.0, either `--init-from SOURCE:all` or from scratch, seeds 0-4 fixed before looking, final
    greedy evaluation. The warm start's finals are bimodal (about 500, or a fine-tune that
    wandered off to 130-250: CI's machine read 500 / 196 / 131 on seeds 0-2 where this one
    reads 490 / 249 / 500), so the claim is paired, seed by seed, and on the mean, not on a
    per-seed floor a single wander breaks. Measured here: warm-started 490 / 249 / 500 / 500 /
    469, scratch 122 / 142 / 111 / 132 / 271 (scratch needs far more than 20k steps)."""
    from learning import QUIET as QUIET_SETS

    env, long_pole = "rlplaybook/CartPoleParam-v0", {"env_kwargs": {"length": 1.0}}
    finals: dict[str, list[float]] = {"init": [], "scratch": []}
    for seed in range(5):
        spec = run.resolve("ppo", env, sets={**QUIET_SETS, "seed": seed, "eval_every": 0},
                           flags={"total_steps": 40_000})
        _, source_dir = run.train(spec, str(tmp_path / f"source{seed}"), console=False)
        for name, extra in (("init", {"init_from": f"{source_dir}:all"}), ("scratch", {})):
            spec = run.resolve("ppo", env, sets={**QUIET_SETS, **long_pole, **extra, "seed": seed, "eval_every": 0},
                               flags={"total_steps": 20_000})
            summary, _ = run.train(spec, str(tmp_path / f"{name}{seed}"), console=False)
            finals[name].append(float(summary["eval/return_mean"]))
    print("final greedy returns on the longer pole:", finals)
    gains = [init - scratch for init, scratch in zip(finals["init"], finals["scratch"])]
    assert sum(gain > 0 for gain in gains) >= 4, finals  # the warm start ends higher on 4 of 5 seeds
    assert sum(gains) / len(gains) >= 100, finals  # and by 100 or more on average (CI's 3 seeds: 131)
    assert sorted(finals["scratch"])[2] <= 250, finals  # scratch has not solved it (median)
