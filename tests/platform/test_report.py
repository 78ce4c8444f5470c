"""`rlplaybook report RUN_DIR`: one self-contained HTML page, rendered in headless Chromium."""

from __future__ import annotations

import json
import os
import re
import shutil
import subprocess

import numpy as np
import pytest

from rlplaybook import cli
from rlplaybook.core.errors import ConfigError
from rlplaybook.experiment import run

CHROMIUM = shutil.which("chromium") or shutil.which("chromium-browser")


def chromium(args, tmp_path, timeout=90):
    cmd = [CHROMIUM, "--headless", "--no-sandbox", "--disable-gpu", "--disable-background-networking",
           "--disable-component-update", "--disable-sync", "--no-first-run",
           f"--user-data-dir={tmp_path / 'chrome-profile'}", *args]
    return subprocess.run(cmd, capture_output=True, text=True, timeout=timeout)


@pytest.fixture
def browser():
    if CHROMIUM is None:
        if os.environ.get("CI"):
            pytest.fail("chromium is missing in CI: .ci/run installs the Debian package")
        pytest.skip("chromium not installed (apt-get install chromium); CI runs this test")
    return CHROMIUM


@pytest.fixture
def run_dir(tmp_path):
    spec = run.resolve("ppo", "CartPole-v1", sets={"n_envs": 2, "n_steps": 64, "eval_episodes": 2,
                                                   "progress": "off", "tensorboard": False,
                                                   "alert_entropy_min": 5.0},
                       flags={"total_steps": 512})
    _, run_dir = run.train(spec, str(tmp_path / "run"), console=False)
    # a grid env's visit heatmap, as an exploration module would leave it
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(2, 2))
    ax.imshow(np.arange(25).reshape(5, 5))
    fig.savefig(os.path.join(run_dir, "visit_heatmap.png"))
    plt.close(fig)
    return run_dir


@pytest.mark.slow
def test_report_renders_in_headless_chromium(run_dir, tmp_path, capsys, browser):
    assert cli.main(["report", run_dir]) == 0
    page = capsys.readouterr().out.strip()
    assert page == os.path.join(run_dir, "report.html")
    html = open(page, encoding="utf-8").read()
    # self-contained: no scripts, no fetched resources
    assert "<script" not in html and not re.search(r"(src|href)=['\"]https?:", html)
    dom = chromium(["--dump-dom", f"file://{os.path.abspath(page)}"], tmp_path)
    assert dom.returncode == 0, dom.stderr[-2000:]
    text = dom.stdout
    summary = json.load(open(os.path.join(run_dir, "summary.json")))
    alerts = [json.loads(x) for x in open(os.path.join(run_dir, "alerts.jsonl"))]
    assert "Run report: run" in text
    assert f"{summary['eval/return_mean']:.6g}" in text and "memory/peak_rss_mb" in text
    assert f"Alerts ({len(alerts)})" in text and alerts
    for a in alerts:
        assert a["rule"] in text
    assert "Dashboard: PPO / Actor-Critic" in text
    for panel in ("Entropy", "KL to Old Policy", "Clip Fraction", "Explained Variance"):
        assert panel in text  # SVG <title>/<text> of the panel
    assert text.count("<svg") >= 8  # curves + the dashboard panels the run logged
    assert "State-visit heatmap" in text and "data:image/png;base64," in text
    import yaml

    config = yaml.safe_load(open(os.path.join(run_dir, "config.yaml")))
    assert f"<th>n_steps</th><td>{config['n_steps']}</td>" in text
    assert f"<th>lr</th><td>{config['lr']:.6g}</td>" in text
    shot = tmp_path / "page.png"
    res = chromium(["--window-size=1200,1800", f"--screenshot={shot}", f"file://{os.path.abspath(page)}"],
                   tmp_path)
    assert res.returncode == 0 and shot.stat().st_size > 50_000


def test_report_of_a_non_run_is_a_config_error(tmp_path):
    with pytest.raises(ConfigError, match="not a run directory"):
        from rlplaybook.experiment.report import build_report

        build_report(str(tmp_path))
