"""A run directory is owned: --overwrite deletes only a run of ours, a live run is locked,
resume is idempotent and never shortens or silently changes a run (issue 18, items 1-4)."""

import json
import os
import signal
import time

import pytest
import yaml
from helpers import start

from rlplaybook.cli import main
from rlplaybook.experiment import run
from rlplaybook.experiment.rundir import RunLock

TINY = ["--set", "progress=off", "--set", "tensorboard=false", "--set", "eval_episodes=1",
        "--set", "n_steps=64"]


def train(capsys, *args):
    code = main(["train", "ppo", "--env", "CartPole-v1", "--steps", "256", *TINY, *args])
    return code, capsys.readouterr().err


def one_line_error(err, *fragments):
    lines = [line for line in err.splitlines() if line.strip()]
    assert len(lines) == 1 and lines[0].startswith("rlplaybook: error: "), err
    for fragment in fragments:
        assert fragment in lines[0], lines[0]


@pytest.fixture()
def in_tmp(tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    return tmp_path


@pytest.fixture()
def finished(in_tmp, capsys):
    code, err = train(capsys, "--run-dir", "r", "--set", "checkpoint_every=128", "--set", "eval_every=64")
    assert code == 0, err
    return in_tmp / "r"


# ---- --overwrite deletes only a run of ours ---------------------------------------------------
def test_overwrite_never_deletes_a_folder_of_user_files(in_tmp, capsys):
    (in_tmp / "d" / "sub").mkdir(parents=True)
    (in_tmp / "d" / "thesis.tex").write_text("x")
    (in_tmp / "d" / "sub" / "data.csv").write_text("y")
    code, err = train(capsys, "--run-dir", "d", "--overwrite")
    assert code == 2
    one_line_error(err, "'d' is not empty and holds no run", "sub", "thesis.tex")
    assert (in_tmp / "d" / "thesis.tex").read_text() == "x"
    assert (in_tmp / "d" / "sub" / "data.csv").read_text() == "y"
    assert sorted(os.listdir(in_tmp / "d")) == ["sub", "thesis.tex"]  # nothing added either


@pytest.mark.parametrize("target", [".", "~", "/"])
def test_overwrite_refuses_the_current_home_and_root_folders(in_tmp, capsys, target, monkeypatch):
    monkeypatch.setenv("HOME", str(in_tmp / "home"))
    (in_tmp / "home").mkdir()
    (in_tmp / "keep.txt").write_text("k")
    (in_tmp / "home" / "keep.txt").write_text("k")
    code, err = train(capsys, "--run-dir", os.path.expanduser(target), "--overwrite")
    assert code == 2
    one_line_error(err, "rlplaybook: error: ")
    assert (in_tmp / "keep.txt").exists() and (in_tmp / "home" / "keep.txt").exists()


def test_overwrite_refuses_a_run_we_wrote_into_the_current_folder(in_tmp, capsys):
    code, err = train(capsys, "--run-dir", "sub")
    assert code == 0, err
    os.chdir("sub")  # the run directory is now '.': replacing it would pull the floor away
    code, err = train(capsys, "--run-dir", ".", "--overwrite")
    assert code == 2
    one_line_error(err, "--overwrite refuses '.': it is the current folder")
    assert os.path.isfile("config.yaml")


def test_overwrite_does_not_follow_a_symbolic_link(in_tmp, capsys):
    code, err = train(capsys, "--run-dir", "real")
    assert code == 0, err
    os.symlink("real", "link")
    code, err = train(capsys, "--run-dir", "link", "--overwrite")
    assert code == 2
    one_line_error(err, "'link' is a symbolic link to", "never follows links")
    assert (in_tmp / "real" / "config.yaml").exists()


def test_overwrite_refuses_a_run_with_foreign_files_and_names_them(finished, capsys):
    (finished / "notes.txt").write_text("mine")
    (finished / "checkpoints" / "best-by-hand.pt").write_text("mine")
    code, err = train(capsys, "--run-dir", str(finished), "--overwrite")
    assert code == 2
    one_line_error(err, "notes.txt", "checkpoints/best-by-hand.pt", "which no run writes")
    assert (finished / "notes.txt").exists() and (finished / "checkpoints" / "final.pt").exists()


def test_overwrite_replaces_a_run_of_ours(finished, capsys):
    (finished / "curve.png").write_bytes(b"png")  # what `rlplaybook plot` writes beside a run
    old = (finished / "metrics.jsonl").read_text()
    code, err = train(capsys, "--run-dir", str(finished), "--overwrite", "--seed", "3")
    assert code == 0, err
    assert not (finished / "curve.png").exists()
    assert (finished / "metrics.jsonl").read_text() != old
    assert yaml.safe_load((finished / "config.yaml").read_text())["seed"] == 3


def test_a_run_into_a_file_or_a_non_run_folder_is_refused_without_writing(in_tmp, capsys):
    (in_tmp / "afile").write_text("x")
    code, err = train(capsys, "--run-dir", "afile")
    assert code == 2
    one_line_error(err, "'afile' exists and is not a folder")
    (in_tmp / "data").mkdir()
    (in_tmp / "data" / "a.csv").write_text("x")
    code, err = train(capsys, "--run-dir", "data")
    assert code == 2
    one_line_error(err, "is not empty and holds no run (a.csv)")
    assert os.listdir(in_tmp / "data") == ["a.csv"]


def test_bad_input_leaves_no_run_folder(in_tmp, capsys):
    code, err = train(capsys, "--run-dir", "new", "--set", "lr=-1")
    assert code == 2 and not (in_tmp / "new").exists()
    code, err = train(capsys, "--run-dir", "new2", "--set", "env_kwargs={bogus: 1}")
    assert code == 2 and not (in_tmp / "new2").exists()  # refused when the env is built


# ---- the lock -----------------------------------------------------------------------------
def test_a_live_run_is_locked_and_a_dead_runs_lock_is_stale(in_tmp, capsys):
    proc = start("train", "ppo", "--env", "CartPole-v1", "--steps", "10000000", "--run-dir", "live",
                 "--set", "progress=off", "--set", "tensorboard=false", "--set", "checkpoint_every=512",
                 cwd=str(in_tmp))
    lock = in_tmp / "live" / ".lock"
    deadline = time.monotonic() + 60
    while not (lock.exists() and lock.stat().st_size and (in_tmp / "live" / "checkpoints").is_dir()):
        assert proc.poll() is None, proc.stderr.read()
        assert time.monotonic() < deadline
        time.sleep(0.05)
    try:
        assert json.loads(lock.read_text())["pid"] == proc.pid
        code, err = train(capsys, "--run-dir", "live", "--overwrite")
        assert code == 2
        one_line_error(err, "is in use by pid", str(proc.pid), "would delete a live run")
        code = main(["train", "--resume", "live"])
        one_line_error(capsys.readouterr().err, "'live' is in use by pid", str(proc.pid))
        assert code == 2 and proc.poll() is None  # the live run goes on
    finally:
        proc.send_signal(signal.SIGKILL)
        proc.wait(timeout=30)
        proc.stdout.close()
        proc.stderr.close()
    assert json.loads(lock.read_text())["pid"] == proc.pid  # a dead holder's pid is left
    assert RunLock.holder(str(in_tmp / "live")) is None  # ... and recognised as stale
    with RunLock(str(in_tmp / "live")):
        assert json.loads(lock.read_text())["pid"] == os.getpid()
        assert f"pid {os.getpid()}" in RunLock.holder(str(in_tmp / "live"))
    assert lock.read_text() == ""


def test_a_lock_written_on_another_host_is_not_taken_over(finished, capsys):
    (finished / ".lock").write_text(json.dumps({"pid": 4242, "host": "elsewhere", "started": 0}))
    code = main(["train", "--resume", str(finished)])
    assert code == 2
    one_line_error(capsys.readouterr().err, "locked by pid 4242 on host 'elsewhere'", "delete")


# ---- resume: idempotent, only extends, refuses edits --------------------------------------
def test_resuming_a_finished_run_is_a_no_op_that_says_so(finished, capsys):
    before = {p: (finished / p).read_bytes() for p in ("metrics.jsonl", "summary.json", "config.yaml")}
    assert main(["train", "--resume", str(finished)]) == 0
    assert "already finished at step 256; nothing to do" in capsys.readouterr().err
    assert {p: (finished / p).read_bytes() for p in before} == before


def test_steps_on_resume_may_only_extend(finished, capsys):
    config = (finished / "config.yaml").read_text()
    assert main(["train", "--resume", str(finished), "--steps", "100"]) == 2
    one_line_error(capsys.readouterr().err, "--steps may only extend a run", "at step 256")
    assert (finished / "config.yaml").read_text() == config
    assert main(["train", "--resume", str(finished), "--steps", "512"]) == 0
    assert yaml.safe_load((finished / "config.yaml").read_text())["total_steps"] == 512
    rows = [json.loads(line) for line in (finished / "metrics.jsonl").read_text().splitlines()]
    assert {"time/steps": 256, "event/extended": "total_steps 256 -> 512"} in rows
    assert [r["time/steps"] for r in rows if "eval/return_mean" in r] == list(range(64, 513, 64))
    assert json.loads((finished / "summary.json").read_text())["time/steps"] == 512


def test_a_config_edited_since_the_checkpoint_is_refused_or_recorded(finished, capsys):
    os.rename(finished / "checkpoints" / "final.pt", finished / "checkpoints" / "step_000000000256.pt")
    config = yaml.safe_load((finished / "config.yaml").read_text())
    assert (config["lr"], config["gamma"]) == (0.001, 0.98)  # the CartPole preset's
    config["lr"], config["gamma"] = 0.01, 0.9
    (finished / "config.yaml").write_text(yaml.safe_dump(config, sort_keys=False))
    lines = (finished / "metrics.jsonl").read_text()
    assert main(["train", "--resume", str(finished)]) == 2
    one_line_error(capsys.readouterr().err, "config.yaml was edited since the checkpoint at step 256",
                   "gamma: 0.98 -> 0.9", "lr: 0.001 -> 0.01", "--allow-config-change")
    assert (finished / "metrics.jsonl").read_text() == lines
    assert main(["train", "--resume", str(finished), "--allow-config-change"]) == 0
    rows = [json.loads(line) for line in (finished / "metrics.jsonl").read_text().splitlines()]
    assert {"time/steps": 256, "event/config_changed": "gamma: 0.98 -> 0.9; lr: 0.001 -> 0.01"} in rows


def test_allow_config_change_needs_resume(capsys):
    assert main(["train", "ppo", "--env", "CartPole-v1", "--allow-config-change"]) == 2
    one_line_error(capsys.readouterr().err, "--allow-config-change goes with --resume")


def test_corrupt_metrics_lines_are_reported_by_number_and_kept(finished, capsys):
    os.rename(finished / "checkpoints" / "final.pt", finished / "checkpoints" / "step_000000000256.pt")
    lines = (finished / "metrics.jsonl").read_text().splitlines(keepends=True)
    lines[1] = "{not json\n"
    (finished / "metrics.jsonl").write_text("".join(lines) + '{"time/steps": 9')  # + a cut line
    assert main(["train", "--resume", str(finished)]) == 0
    err = capsys.readouterr().err
    assert "metrics.jsonl: line 2 is not valid JSON (kept as is)" in err
    text = (finished / "metrics.jsonl").read_text()
    assert text.splitlines()[1] == "{not json" and '{"time/steps": 9' not in text
    from rlplaybook.track.logger import read_jsonl

    read_jsonl(str(finished / "metrics.jsonl"))
    assert "skipped 1 line(s) that are not JSON objects: line 2" in capsys.readouterr().err


def test_orphan_temp_files_of_a_killed_write_are_removed_on_resume(finished, capsys):
    orphan = finished / "checkpoints" / ".tmp-abc123step_000000000384.pt"
    orphan.write_bytes(b"half a checkpoint")
    assert main(["train", "--resume", str(finished)]) == 0
    assert "removed 1 unfinished write(s) left by a crash" in capsys.readouterr().err
    assert not orphan.exists()


def test_python_api_resume_holds_the_same_promises(finished):
    summary, _ = run.resume(str(finished), console=False)
    assert summary == json.loads((finished / "summary.json").read_text())
