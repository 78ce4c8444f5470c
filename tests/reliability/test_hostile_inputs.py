"""Checkpoints and configs from strangers: truncated, from another algorithm or spaces, or
crafted to run code on load are refused with a clear error and no code runs; YAML tags are
refused; derived names never escape their folder."""

import os
import shutil

import pytest
import torch
import yaml

from rlplaybook.core.errors import CheckpointError, ConfigError
from rlplaybook.experiment import run
from rlplaybook.experiment.checkpoint import load_checkpoint
from rlplaybook.experiment.guards import check_name


def tiny_run(tmp_path, name, algo="ppo", env="CartPole-v1", **sets):
    spec = run.resolve(algo, env, sets={"tensorboard": False, "progress": "off", "eval_episodes": 1,
                                        "n_envs": 1, **sets}, flags={"seed": 0, "total_steps": 256})
    return run.train(spec, str(tmp_path / name), console=False)[1]


@pytest.fixture(scope="module")
def ppo_run(tmp_path_factory):
    return tiny_run(tmp_path_factory.mktemp("ppo"), "run", n_steps=64)


class WritesMarker:
    def __init__(self, marker):
        self.marker = marker

    def __reduce__(self):  # what a malicious pickle does: call a function on load
        return (open, (self.marker, "w"))


def test_a_checkpoint_crafted_to_run_code_is_refused_and_runs_nothing(ppo_run, tmp_path):
    marker = tmp_path / "pwned"
    crafted = tmp_path / "crafted.pt"
    torch.save({"format": "rlplaybook-checkpoint-v1", "algo": "ppo", "payload": WritesMarker(str(marker))},
               crafted)
    assert not marker.exists()
    with pytest.raises(CheckpointError, match="refused: it holds objects other than tensors"):
        load_checkpoint(str(crafted))
    assert not marker.exists()
    # the same through the CLI paths: planted as the run's latest checkpoint
    planted = tmp_path / "planted"
    shutil.copytree(ppo_run, planted)
    shutil.copy(crafted, planted / "checkpoints" / "step_999999999999.pt")
    for call in (lambda: run.resume(str(planted), console=False), lambda: run.evaluate_run(str(planted))):
        with pytest.raises(CheckpointError, match="refused"):
            call()
    assert not marker.exists()


def test_a_truncated_checkpoint_is_reported(ppo_run, tmp_path):
    path = tmp_path / "cut.pt"
    data = open(os.path.join(ppo_run, "checkpoints", "final.pt"), "rb").read()
    path.write_bytes(data[: len(data) // 2])
    with pytest.raises(CheckpointError, match="truncated or not a checkpoint"):
        load_checkpoint(str(path))
    path.write_bytes(b"")
    with pytest.raises(CheckpointError, match="truncated or not a checkpoint"):
        load_checkpoint(str(path))


def test_a_checkpoint_of_another_algorithm_is_refused(ppo_run, tmp_path):
    other = tiny_run(tmp_path, "a2c", algo="a2c", n_steps=8)
    mixed = tmp_path / "mixed"
    shutil.copytree(ppo_run, mixed)
    shutil.copy(os.path.join(other, "checkpoints", "final.pt"), mixed / "checkpoints" / "step_999999999999.pt")
    with pytest.raises(CheckpointError, match="written by algorithm 'a2c', not 'ppo'"):
        run.resume(str(mixed), console=False)


def test_a_checkpoint_for_other_spaces_is_refused(ppo_run, tmp_path):
    changed = tmp_path / "changed"
    shutil.copytree(ppo_run, changed)
    config = yaml.safe_load((changed / "config.yaml").read_text())
    config["frame_stack"] = 2  # Box(4,) -> Box(8,): the saved network cannot fit
    (changed / "config.yaml").write_text(yaml.safe_dump(config))
    with pytest.raises(ConfigError, match=r"config.yaml was edited since the checkpoint .*frame_stack: 1 -> 2"):
        run.resume(str(changed), console=False)
    spaces = r"spaces .*Box.*\(4,\).* do not match .*\(8,\)"
    with pytest.raises(CheckpointError, match=spaces):
        run.evaluate_run(str(changed))
    # as if killed at its last step checkpoint: resume would load the weights
    os.rename(changed / "checkpoints" / "final.pt", changed / "checkpoints" / "step_000000000256.pt")
    with pytest.raises(CheckpointError, match=spaces):
        run.resume(str(changed), console=False, allow_config_change=True)


def test_yaml_with_tags_is_refused_and_runs_nothing(tmp_path):
    marker = tmp_path / "pwned"
    cfg = tmp_path / "evil.yaml"
    cfg.write_text(f"lr: !!python/object/apply:os.system ['touch {marker}']\n")
    with pytest.raises(ConfigError, match="is not safe YAML"):
        run.resolve("ppo", "CartPole-v1", config_file=str(cfg))
    assert not marker.exists()


@pytest.mark.parametrize("name", ["../x", "a/b", "a\\b", "..", ".hidden", "-rf", "", "a\x00b", "x" * 129,
                                  "/etc/passwd", "a..b"])
def test_names_with_separators_or_dot_dot_are_refused(name):
    with pytest.raises(ConfigError, match="is not allowed"):
        check_name(name)


def test_good_names_pass():
    for name in ("ppo-CartPole-v1-s0", "lr=0.001-seed=3", "trial_7"):
        assert check_name(name) == name


def test_names_derived_from_input_stay_one_path_component():
    from rlplaybook.experiment.sweep import trial_name

    spec = run.resolve("ppo", "rlplaybook/GridWorld-v0")
    default = run.default_run_dir(spec, root="runs")
    assert os.path.dirname(default) == "runs"
    for hostile in ("../../etc", "/abs/path", "..", "a/../../b"):
        name = trial_name({"lr": hostile}, 0)
        assert os.sep not in name and name not in ("..", ".") and not name.startswith(".")
