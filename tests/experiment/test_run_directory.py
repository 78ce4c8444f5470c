import json
import os

import pytest
import torch
import yaml

from rlplaybook.core.errors import CheckpointError
from rlplaybook.experiment import run
from rlplaybook.experiment.checkpoint import load_checkpoint, save_checkpoint


def train_random(tmp_path, **sets):
    spec = run.resolve("random", "CartPole-v1", sets={"tensorboard": False, **sets},
                       flags={"total_steps": 1000})
    summary, run_dir = run.train(spec, str(tmp_path / "run"), console=False)
    return summary, run_dir


def test_run_directory_layout_and_contracts(tmp_path):
    summary, run_dir = train_random(tmp_path, eval_every=500, checkpoint_every=500, tensorboard=True)
    # .lock: the run directory lock (empty once the run has ended)
    assert sorted(os.listdir(run_dir)) == [".lock", "checkpoints", "config.yaml", "metrics.jsonl", "summary.json", "tb"]
    assert os.path.getsize(os.path.join(run_dir, ".lock")) == 0
    cfg = yaml.safe_load(open(os.path.join(run_dir, "config.yaml")))
    assert cfg["algo"] == "random" and cfg["env"] == "CartPole-v1" and cfg["total_steps"] == 1000
    rows = [json.loads(line) for line in open(os.path.join(run_dir, "metrics.jsonl"))]
    assert all("time/steps" in r for r in rows)
    evals = [r for r in rows if "eval/return_mean" in r]
    assert [r["time/steps"] for r in evals] == [500, 1000]
    assert all({"eval/return_std", "time/wall_clock"} <= set(r) for r in evals)
    on_disk = json.load(open(os.path.join(run_dir, "summary.json")))
    for key in ("eval/return_mean", "eval/return_std", "eval/episodes", "time/steps", "time/wall_clock",
                "time/fps"):
        assert key in on_disk
    assert on_disk["time/steps"] == 1000 and on_disk["eval/episodes"] == 10
    assert sorted(os.listdir(os.path.join(run_dir, "checkpoints"))) == [
        "final.pt", "step_000000000500.pt", "step_000000001000.pt"]
    assert os.listdir(os.path.join(run_dir, "tb"))


def test_config_yaml_reproduces_the_run(tmp_path):
    _, run_dir = train_random(tmp_path, seed=3)
    spec = run.resolve(config_file=os.path.join(run_dir, "config.yaml"))
    assert spec.to_dict() == yaml.safe_load(open(os.path.join(run_dir, "config.yaml")))


def test_stop_at_return_ends_the_run_early(tmp_path):
    summary, _ = train_random(tmp_path, eval_every=200, stop_at_return=1.0)
    assert summary["time/steps"] == 200 and "stop_at_return" in summary["stop_reason"]


def test_checkpoint_is_refused_when_truncated_or_crafted(tmp_path):
    good = tmp_path / "good.pt"
    save_checkpoint(str(good), {"algo": "ppo", "steps": 1, "agent": {"w": torch.zeros(3)}})
    assert load_checkpoint(str(good), algo="ppo")["steps"] == 1
    with pytest.raises(CheckpointError, match="written by algorithm 'ppo', not 'dqn'"):
        load_checkpoint(str(good), algo="dqn")
    cut = tmp_path / "cut.pt"
    cut.write_bytes(good.read_bytes()[:100])
    with pytest.raises(CheckpointError, match="truncated"):
        load_checkpoint(str(cut))

    class Evil:
        def __reduce__(self):
            return (os.system, (f"touch {tmp_path / 'pwned'}",))

    evil = tmp_path / "evil.pt"
    torch.save({"format": "rlplaybook-checkpoint-v1", "x": Evil()}, str(evil))
    with pytest.raises(CheckpointError, match="refused"):
        load_checkpoint(str(evil))
    assert not (tmp_path / "pwned").exists()


def test_atomic_save_leaves_no_temp_files_on_failure(tmp_path):
    class Boom:
        def __reduce__(self):
            raise RuntimeError("boom")

    with pytest.raises(RuntimeError):
        save_checkpoint(str(tmp_path / "c.pt"), {"x": Boom()})
    assert os.listdir(tmp_path) == []


def test_checkpoint_for_other_spaces_is_refused_by_name(tmp_path):
    spec = run.resolve("q-learning", "rlplaybook/GridWorld-v0",
                       sets={"tensorboard": False, "env_kwargs": {"size": [3, 3]}},
                       flags={"total_steps": 300})
    _, run_dir = run.train(spec, str(tmp_path / "run"), console=False)
    config_path = os.path.join(run_dir, "config.yaml")
    cfg = yaml.safe_load(open(config_path))
    cfg["env_kwargs"] = {"size": [4, 4]}  # a different state space than the checkpoint's
    with open(config_path, "w") as fh:
        yaml.safe_dump(cfg, fh)
    with pytest.raises(CheckpointError, match=r"Discrete\(9\).*do not match the env's Discrete\(16\)"):
        run.evaluate_run(run_dir)


def test_interquartile_mean_ignores_the_outer_quartiles():
    from rlplaybook.experiment.stats import bootstrap_ci, interquartile_mean

    assert interquartile_mean([1, 2, 3, 4, 5, 6, 7, 1000]) == pytest.approx(4.5)  # mean of 3..6
    lo, hi = bootstrap_ci([1.0, 2.0, 3.0, 4.0])
    assert 1.0 <= lo < 2.5 < hi <= 4.0
