"""`rlplaybook eval RUN --video`: greedy episodes to MP4 (gymnasium's RecordVideo, moviepy),
and the run report embedding the newest one."""

from __future__ import annotations

import base64
import json
import os

import pytest

from rlplaybook import cli
from rlplaybook.experiment import report, run, video

imageio_ffmpeg = pytest.importorskip("imageio_ffmpeg")


@pytest.fixture(scope="module")
def run_dir(tmp_path_factory):
    spec = run.resolve("ppo", "CartPole-v1", sets={"n_envs": 2, "n_steps": 64, "eval_episodes": 2,
                                                   "progress": "off", "tensorboard": False},
                       flags={"total_steps": 256})
    _, run_dir = run.train(spec, str(tmp_path_factory.mktemp("video") / "run"), console=False)
    return run_dir


def frames(path):
    return imageio_ffmpeg.count_frames_and_secs(path)[0]


def test_eval_video_writes_playable_mp4s_and_the_report_embeds_the_newest(run_dir, capsys):
    assert cli.main(["eval", run_dir, "--episodes", "2", "--video", "--video-episodes", "2", "--json"]) == 0
    out = json.loads(capsys.readouterr().out)
    names = [f"ppo-CartPole-v1-step256-episode-{i}.mp4" for i in range(2)]
    assert out["video/files"] == [os.path.join(run_dir, "videos", n) for n in names]
    assert out["eval/episodes"] == 2 and out["video/episodes"] == 2
    for path in out["video/files"]:
        with open(path, "rb") as fh:
            head = fh.read(12)
        assert os.path.getsize(path) > 1000 and head[4:8] == b"ftyp"  # an MP4 container
    # one frame per step plus the reset frame, per episode: the recorded episodes are whole
    total = sum(frames(p) for p in out["video/files"])
    assert total == round(2 * out["video/len_mean"]) + 2

    newest = out["video/files"][-1]
    os.utime(newest)  # the newest by modification time, whatever the names
    page = report.build_report(run_dir)
    text = open(page, encoding="utf-8").read()
    with open(newest, "rb") as fh:
        data = base64.b64encode(fh.read()).decode()
    assert f"<video controls muted playsinline style='max-width:600px' src='data:video/mp4;base64,{data}'>" in text
    assert f"videos/{names[-1]}" in text and "<script" not in text


def test_video_dir_and_a_linked_video_when_too_large(run_dir, tmp_path, monkeypatch):
    elsewhere = tmp_path / "clips"
    result = video.record_videos(run_dir, str(elsewhere))
    assert [os.path.basename(p) for p in result["video/files"]] == ["ppo-CartPole-v1-step256-episode-0.mp4"]
    assert frames(result["video/files"][0]) == round(result["video/len_mean"]) + 1
    # the first video is the first evaluation episode: same seed, same greedy actions
    first = run.evaluate_run(run_dir, episodes=1)
    assert first["eval/return_mean"] == result["video/return_mean"]
    # over the embedding limit the report links the file by its path relative to the page
    result = video.record_videos(run_dir)
    monkeypatch.setattr(report, "VIDEO_EMBED_MAX", 0)
    page = report.build_report(run_dir, str(tmp_path / "page.html"))
    text = open(page, encoding="utf-8").read()
    rel = os.path.relpath(result["video/files"][0], tmp_path).replace(os.sep, "/")
    assert f"src='{rel}'" in text and "linked, not embedded" in text and "data:video/mp4" not in text


def test_report_without_a_video_has_no_video_section(tmp_path):
    spec = run.resolve("random", "CartPole-v1", sets={"eval_episodes": 1, "progress": "off",
                                                      "tensorboard": False}, flags={"total_steps": 50})
    _, run_dir = run.train(spec, str(tmp_path / "r"), console=False)
    os.makedirs(os.path.join(run_dir, "videos"))
    open(os.path.join(run_dir, "videos", "empty.mp4"), "wb").close()  # a failed write: ignored
    assert video.latest_video(run_dir) is None
    text = open(report.build_report(run_dir), encoding="utf-8").read()
    assert "<video" not in text and "id='video'" not in text


def one_line_error(capsys, argv):
    assert cli.main(argv) == 2
    err = capsys.readouterr().err.strip()
    assert err.startswith("rlplaybook: error:") and "\n" not in err
    return err


def test_bad_video_requests_are_one_line_errors(run_dir, tmp_path, capsys, monkeypatch):
    spec = run.resolve("random", "rlplaybook/Chain-v0", sets={"eval_episodes": 1, "progress": "off",
                                                              "tensorboard": False},
                       flags={"total_steps": 50})
    _, chain = run.train(spec, str(tmp_path / "chain"), console=False)
    err = one_line_error(capsys, ["eval", chain, "--video"])
    assert "cannot render rgb_array frames (its render_modes: ansi)" in err
    assert not os.path.exists(os.path.join(chain, "videos"))
    assert "--video-episodes must be" in one_line_error(capsys, ["eval", run_dir, "--video", "--video-episodes", "0"])
    assert "--video-episodes needs --video" in one_line_error(capsys, ["eval", run_dir, "--video-episodes", "3"])
    real = video.importlib.util.find_spec
    monkeypatch.setattr(video.importlib.util, "find_spec",
                        lambda name, *a: None if name == "moviepy" else real(name, *a))
    assert "pip install 'rlplaybook[video]'" in one_line_error(capsys, ["eval", run_dir, "--video"])
