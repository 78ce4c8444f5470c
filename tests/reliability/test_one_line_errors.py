"""What used to be a traceback is one line naming the bad value (issue 18, items 3, 6, 7):
YAML alias bombs, zero or negative layer widths, checkpoints of other shapes, a full disk;
evaluation guards NaN rewards and summary.json is always strict JSON."""

import errno
import json
import os
import shutil
import time

import gymnasium as gym
import numpy as np
import pytest
import yaml
from gymnasium.envs.classic_control import CartPoleEnv

from rlplaybook.cli import main

TINY = ["--steps", "128", "--set", "progress=off", "--set", "tensorboard=false",
        "--set", "eval_episodes=1", "--set", "n_steps=64"]
BOMB = """lr: 0.001
env_kwargs:
  a: &a [x, x, x, x, x, x, x, x, x]
  b: &b [*a, *a, *a, *a, *a, *a, *a, *a, *a]
  c: &c [*b, *b, *b, *b, *b, *b, *b, *b, *b]
  d: &d [*c, *c, *c, *c, *c, *c, *c, *c, *c]
  e: &e [*d, *d, *d, *d, *d, *d, *d, *d, *d]
  f: &f [*e, *e, *e, *e, *e, *e, *e, *e, *e]
  g: &g [*f, *f, *f, *f, *f, *f, *f, *f, *f]
  h: &h [*g, *g, *g, *g, *g, *g, *g, *g, *g]
  i: &i [*h, *h, *h, *h, *h, *h, *h, *h, *h]
"""


def error_line(capsys) -> str:
    err = capsys.readouterr().err
    lines = [line for line in err.splitlines() if line.strip()]
    assert len(lines) == 1 and lines[0].startswith("rlplaybook: error: "), err
    return lines[0]


@pytest.fixture()
def in_tmp(tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    return tmp_path


def test_a_yaml_alias_bomb_is_refused_at_once_everywhere_yaml_is_read(in_tmp, capsys):
    (in_tmp / "bomb.yaml").write_text(BOMB)
    started = time.perf_counter()
    assert main(["train", "ppo", "--env", "CartPole-v1", "--config", "bomb.yaml", *TINY]) == 2
    assert "uses more than 32 YAML aliases" in error_line(capsys)
    flow = "[" + ", ".join(["&a [x, x]"] + ["*a"] * 40) + "]"
    assert main(["train", "ppo", "--env", "CartPole-v1", "--set", f"env_kwargs={{k: {flow}}}", *TINY]) == 2
    assert "uses more than 32 YAML aliases" in error_line(capsys)
    # config.yaml of a run, on resume
    assert main(["train", "ppo", "--env", "CartPole-v1", "--run-dir", "r", *TINY]) == 0
    capsys.readouterr()
    (in_tmp / "r" / "config.yaml").write_text((in_tmp / "r" / "config.yaml").read_text() + BOMB[10:])
    assert main(["train", "--resume", "r"]) == 2
    assert "config.yaml' uses more than 32 YAML aliases" in error_line(capsys)
    assert time.perf_counter() - started < 60  # seconds, where the bomb took minutes


def test_a_huge_yaml_file_is_refused(in_tmp, capsys):
    (in_tmp / "big.yaml").write_text("lr: 0.001\n" + "# padding\n" * 200_000)
    assert main(["train", "ppo", "--env", "CartPole-v1", "--config", "big.yaml", *TINY]) == 2
    assert "characters of YAML; at most 1,048,576 are read" in error_line(capsys)


@pytest.mark.parametrize("value, shown", [("[-3]", "-3"), ("[0]", "0"), ("64,0", "0"),
                                          ("[100000]", "100000")])
def test_layer_widths_must_be_positive_and_sane(in_tmp, capsys, value, shown):
    assert main(["train", "ppo", "--env", "CartPole-v1", "--set", f"hidden_sizes={value}", *TINY]) == 2
    line = error_line(capsys)
    assert f"'hidden_sizes': value {shown} is out of range [1, 16384]" in line
    assert not os.listdir(in_tmp)


def test_help_shows_an_infinite_end_as_open(capsys):
    with pytest.raises(SystemExit):
        main(["train", "ppo", "--help"])
    out = capsys.readouterr().out
    lr = next(line for line in out.splitlines() if line.strip().startswith("lr "))
    assert lr.rstrip().endswith("(0, inf)"), lr


def test_a_checkpoint_of_other_shapes_is_one_line_on_eval_and_resume(in_tmp, capsys):
    for name, widths in (("small", "16"), ("big", "32")):
        assert main(["train", "ppo", "--env", "CartPole-v1", "--run-dir", name,
                     "--set", f"hidden_sizes={widths}", "--set", "checkpoint_every=64", *TINY]) == 0
    capsys.readouterr()
    planted = in_tmp / "small" / "checkpoints" / "step_000000999999.pt"
    shutil.copy(in_tmp / "big" / "checkpoints" / "final.pt", planted)
    assert main(["eval", "small", "--checkpoint", str(planted)]) == 2
    line = error_line(capsys)
    assert "does not fit this agent" in line and "torch.Size([16, 4])" in line
    os.unlink(in_tmp / "small" / "checkpoints" / "final.pt")
    assert main(["train", "--resume", "small"]) == 2  # the checkpoint's config names the edit
    assert "config.yaml was edited since the checkpoint" in error_line(capsys)
    assert main(["train", "--resume", "small", "--allow-config-change"]) == 2
    assert "step_000000999999.pt' does not fit this agent" in error_line(capsys)


def test_a_full_disk_during_a_checkpoint_is_one_line_and_leaves_no_temp_file(in_tmp, capsys,
                                                                              monkeypatch):
    import torch

    real_save = torch.save

    def full_disk(obj, f, *args, **kwargs):  # checkpoints are saved into an open temp file
        if isinstance(f, (str, os.PathLike)):
            return real_save(obj, f, *args, **kwargs)
        f.write(b"partial")
        raise OSError(errno.ENOSPC, "No space left on device")

    monkeypatch.setattr(torch, "save", full_disk)
    assert main(["train", "ppo", "--env", "CartPole-v1", "--run-dir", "r",
                 "--set", "checkpoint_every=64", *TINY]) == 2
    line = error_line(capsys)
    assert "could not write" in line and "step_000000000064.pt" in line
    assert "No space left on device (errno 28)" in line
    assert not [n for n in os.listdir(in_tmp / "r" / "checkpoints") if n.startswith(".tmp-")]


class NaNRewardCartPole(CartPoleEnv):
    """NaN rewards in evaluation only (the run's eval env has seed >= 1,000,000)."""

    def reset(self, *, seed=None, options=None):
        if seed is not None:
            self.eval_copy = seed >= 1_000_000
        return super().reset(seed=seed, options=options)

    def step(self, action):
        obs, reward, terminated, truncated, info = super().step(action)
        return obs, float("nan") if getattr(self, "eval_copy", False) else reward, terminated, truncated, info


def test_evaluation_guards_nan_rewards_and_summary_json_is_strict(in_tmp, capsys):
    gym.register("reliability/NaNEvalCartPole-v0", entry_point=NaNRewardCartPole, max_episode_steps=50)
    from rlplaybook.experiment import run

    spec = run.resolve("ppo", "reliability/NaNEvalCartPole-v0",
                       sets={"progress": "off", "tensorboard": False, "eval_episodes": 2, "n_steps": 64},
                       flags={"total_steps": 128})
    summary, run_dir = run.train(spec, "r", console=False)
    assert summary["eval/nan_count"] > 0 and summary["eval/return_mean"] == 0.0  # zeroed, counted
    summary["eval/return_std"] = float("nan")  # what a NaN would have done: now written as null
    run._write_summary(run_dir, summary)
    text = open(os.path.join(run_dir, "summary.json")).read()
    assert "NaN" not in text and json.loads(text)["eval/return_std"] is None
    json.loads(text, parse_constant=lambda c: pytest.fail(f"non-strict JSON constant {c}"))


def test_config_file_that_is_a_folder_or_not_utf8(in_tmp, capsys):
    (in_tmp / "folder.yaml").mkdir()
    assert main(["train", "ppo", "--env", "CartPole-v1", "--config", "folder.yaml"]) == 2
    assert "is a folder, not a YAML file" in error_line(capsys)
    (in_tmp / "latin1.yaml").write_bytes("lr: 0.001 # caf\xe9\n".encode("latin-1"))
    assert main(["train", "ppo", "--env", "CartPole-v1", "--config", "latin1.yaml"]) == 2
    assert "is not UTF-8 text" in error_line(capsys)


def test_config_yaml_round_trips_every_numpy_free_value():
    # what resume compares: config.yaml as written must resolve back to itself
    from rlplaybook.experiment import run

    spec = run.resolve("sac", "Pendulum-v1", sets={"hidden_sizes": "32,32", "lr": "3e-4"})
    text = yaml.safe_dump(spec.to_dict(), sort_keys=False)
    assert yaml.safe_load(text) == spec.to_dict()
    assert np.isfinite(spec.agent.lr)
