"""MiniGrid from the CLI: the id imports minigrid by itself, the DoorKey-5x5 preset reduces
the observation to its 7x7x3 uint8 image, and a short PPO run trains and evaluates."""

from __future__ import annotations

import json
import os

import numpy as np
import pytest

pytest.importorskip("minigrid", reason="minigrid is not installed (pip install 'rlplaybook[minigrid]')")

from rlplaybook.envs.make import make_env  # noqa: E402
from rlplaybook.experiment import run  # noqa: E402

DOORKEY = "MiniGrid-DoorKey-5x5-v0"


def test_doorkey_preset_is_rl_starter_files_on_the_image():
    spec = run.resolve("ppo", DOORKEY)
    t, a = spec.trainer, spec.agent
    assert "minigrid" in t.env_imports  # recorded (even if imported here already): eval / --resume import it
    assert t.env_wrappers == ("minigrid.wrappers:ImgObsWrapper",)
    assert (t.n_envs, a.n_steps, a.n_epochs, a.batch_size) == (16, 128, 4, 256)
    assert (a.lr, a.lr_schedule, a.gamma, a.gae_lambda, a.clip_eps, a.ent_coef) == (
        1e-3, "constant", 0.99, 0.95, 0.2, 0.01)
    env = make_env(spec.env, env_imports=t.env_imports, env_wrappers=t.env_wrappers)
    assert env.observation_space.shape == (7, 7, 3) and env.observation_space.dtype == np.uint8
    obs, _ = env.reset(seed=0)
    assert obs.shape == (7, 7, 3) and obs.dtype == np.uint8
    agent = run.build_agent(spec)
    assert agent.buffer.obs.dtype == np.uint8  # the rollout keeps the image's dtype


def test_short_ppo_run_on_doorkey_from_the_cli(tmp_path, capsys):
    from rlplaybook.cli import main

    run_dir = str(tmp_path / "run")
    code = main(["train", "ppo", "--env", f"minigrid:{DOORKEY}", "--steps", "512", "--run-dir", run_dir,
                 "--set", "n_envs=4", "--set", "n_steps=64", "--set", "eval_episodes=2",
                 "--set", "tensorboard=false", "--set", "progress=off"])
    assert code == 0, capsys.readouterr().err
    with open(os.path.join(run_dir, "summary.json")) as f:
        summary = json.load(f)
    assert summary["time/steps"] == 512 and summary["eval/episodes"] == 2
    assert 0 < summary["eval/len_mean"] <= 250  # MiniGrid's own limit: 10 * 5 * 5 steps
    assert main(["eval", run_dir]) == 0
