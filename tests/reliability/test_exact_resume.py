"""Exact resume: a run SIGKILLed at a random moment after its first checkpoint and resumed
with `--resume` ends with the same parameters, optimizer moments, RNG states and the same
metrics.jsonl lines (wall-clock aside) as an uninterrupted run with the same seed."""

import os
import random
import signal
import time

import pytest
from helpers import assert_same_state, final_checkpoint, metric_rows, run_cli, start

# algo, env, steps, checkpoint_every, --set overrides: a few seconds of training each
CASES = {
    "ppo": ("CartPole-v1", 12_000, 1_000, ["n_steps=64", "n_epochs=2", "n_envs=4"]),
    "dqn": ("CartPole-v1", 2_500, 250, ["learning_starts=300", "log_every=250", "buffer_size=5000",
                                        "hidden_sizes=64,64"]),
    "sac": ("Pendulum-v1", 1_200, 150, ["learning_starts=150", "log_every=100", "batch_size=64",
                                        "buffer_size=5000", "hidden_sizes=64,64"]),
    # pixel SAC: the encoder and its optimizer, and the random shifts drawn from the agent's rng
    "sac-pixels": ("rlplaybook/PixelReach-v0", 400, 100, ["learning_starts=100", "log_every=50",
                                                          "batch_size=16", "buffer_size=1000",
                                                          "hidden_sizes=32,32", "image_features=16",
                                                          "augment_shift=2", "env_kwargs={size: 16}"]),
    # gSDE's exploration matrix lives in the policy's extra state, drawn every 8 steps
    "ppo-sde": ("Pendulum-v1", 3_000, 400, ["use_sde=true", "sde_sample_freq=8", "n_steps=32",
                                            "n_epochs=2", "n_envs=4", "batch_size=64"]),
}


def train_args(case, run_dir):
    env, steps, every, sets = CASES[case]
    args = ["train", case.split("-")[0], "--env", env, "--seed", "5", "--steps", str(steps), "--run-dir", str(run_dir),
            "--set", f"checkpoint_every={every}", "--set", "keep_checkpoints=2",
            "--set", "tensorboard=false", "--set", "progress=off", "--set", "eval_episodes=2"]
    for s in sets:
        args += ["--set", s]
    return args


@pytest.mark.slow
@pytest.mark.parametrize("algo", sorted(CASES))
def test_sigkill_then_resume_matches_an_uninterrupted_run(algo, tmp_path):
    reference = run_cli(*train_args(algo, tmp_path / "reference"), timeout=300)
    assert reference.returncode == 0, reference.stderr

    killed_dir = tmp_path / "killed"
    proc = start(*train_args(algo, killed_dir))
    folder = killed_dir / "checkpoints"
    deadline = time.monotonic() + 120
    while not (folder.is_dir() and any(n.startswith("step_") for n in os.listdir(folder))):
        assert proc.poll() is None, f"finished before its first checkpoint: {proc.stderr.read()}"
        assert time.monotonic() < deadline
        time.sleep(0.005)
    time.sleep(random.Random(algo).uniform(0.0, 0.5))  # a random moment after the first checkpoint
    proc.send_signal(signal.SIGKILL)
    proc.wait(timeout=30)
    proc.stdout.close()
    proc.stderr.close()
    assert proc.returncode == -signal.SIGKILL, "the run ended before it could be killed"
    assert not (folder / "final.pt").exists()

    resumed = run_cli("train", "--resume", str(killed_dir), timeout=300)
    assert resumed.returncode == 0, resumed.stderr
    assert "approximate resume" not in resumed.stderr

    expected, got = metric_rows(tmp_path / "reference"), metric_rows(killed_dir)
    assert len(got) == len(expected) and len(expected) >= 5
    assert got == expected  # no duplicated, lost or different lines
    a, b = final_checkpoint(tmp_path / "reference"), final_checkpoint(killed_dir)
    assert_same_state(a["agent"], b["agent"])  # networks, optimizers, rngs, replay, counters
    assert_same_state(a["trainer"], b["trainer"])  # env snapshots, global rngs, episode stats


class Opaque:
    """State the snapshot cannot capture (as a MuJoCo MjData or a Box2D world would be)."""


def test_an_env_with_uncapturable_state_resumes_approximately_and_says_so(tmp_path, capsys):
    import gymnasium as gym
    from gymnasium.envs.classic_control import CartPoleEnv

    from rlplaybook.experiment import run

    class OpaqueCartPole(CartPoleEnv):
        def __init__(self):
            super().__init__()
            self.world = Opaque()

    gym.register("reliability/OpaqueCartPole-v0", entry_point=OpaqueCartPole, max_episode_steps=200)
    spec = run.resolve("ppo", "reliability/OpaqueCartPole-v0",
                       sets={"tensorboard": False, "progress": "off", "n_envs": 2, "n_steps": 16,
                             "checkpoint_every": 64, "eval_episodes": 1}, flags={"seed": 0, "total_steps": 128})
    _, run_dir = run.train(spec, str(tmp_path / "run"), console=False)
    os.unlink(os.path.join(run_dir, "checkpoints", "final.pt"))
    summary, _ = run.resume(run_dir, console=False)
    assert summary["time/steps"] == 128
    err = capsys.readouterr().err
    assert "approximate resume, envs restarted with new seeds" in err
    assert "OpaqueCartPole(depth 4).world holds a test_exact_resume.Opaque" in err


def test_a_snapshot_of_another_wrapper_chain_is_refused():
    import gymnasium as gym

    from rlplaybook.core.errors import CheckpointError
    from rlplaybook.envs.snapshot import capture_env, restore_env

    a = gym.make("CartPole-v1")
    a.reset(seed=0)
    b = gym.make("CartPole-v1", disable_env_checker=True)
    with pytest.raises(CheckpointError, match="env snapshot is of wrapper chain"):
        restore_env(b, capture_env(a))
