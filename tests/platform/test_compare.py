"""`rlplaybook compare`: the table's numbers against statistics computed here independently
(numpy, scipy's bootstrap), the CI plot and the performance profile drawn, stable colors."""

from __future__ import annotations

import json
import os

import numpy as np
import pytest
import yaml
from scipy import stats as sps

from rlplaybook import cli
from rlplaybook.core.errors import ConfigError
from rlplaybook.experiment.compare import collect, compare, median_band, method_color
from rlplaybook.experiment.stats import bootstrap_ci_of, performance_profile

SCORES = {"ppo": [480.0, 500.0, 410.0, 500.0, 120.0], "a2c": [200.0, 260.0, 150.0, 300.0, 240.0]}


def fake_run(root, algo, seed, score, lr):
    """A run directory as the Trainer writes it: config.yaml, metrics.jsonl, summary.json."""
    d = os.path.join(root, f"{algo}-s{seed}")
    os.makedirs(d)
    yaml.safe_dump({"algo": algo, "env": "CartPole-v1", "seed": seed, "lr": lr}, open(f"{d}/config.yaml", "w"))
    rng = np.random.default_rng(seed)
    with open(f"{d}/metrics.jsonl", "w") as fh:
        for i, step in enumerate(range(1000, 11000, 1000)):
            ret = score * (i + 1) / 10 + rng.normal(0, 5)
            fh.write(json.dumps({"time/steps": step, "episode/return_mean": ret, "time/wall_clock": 0.1 * (i + 1)}) + "\n")
    json.dump({"eval/return_mean": score, "time/steps": 10000}, open(f"{d}/summary.json", "w"))
    return d


@pytest.fixture
def runs(tmp_path):
    dirs = []
    for algo, scores in SCORES.items():
        for seed, score in enumerate(scores):
            dirs.append(fake_run(str(tmp_path), algo, seed, score, 3e-4 if algo == "ppo" else 7e-4))
    return dirs


def test_table_numbers_match_independent_statistics(runs, tmp_path, capsys):
    out_dir = str(tmp_path / "cmp")
    assert cli.main(["compare", *runs, "--out", out_dir]) == 0
    printed = capsys.readouterr().out
    result = json.load(open(f"{out_dir}/compare.json"))
    labels = {label.split()[0]: label for label in result["methods"]}
    assert set(labels) == {"ppo", "a2c"}
    for algo, scores in SCORES.items():
        m = result["methods"][labels[algo]]
        x = np.array(scores)
        assert m["n"] == 5
        assert m["mean"] == pytest.approx(x.mean())
        assert m["median"] == pytest.approx(np.median(x))
        # IQM: the middle 50% of the sorted scores (for n=5: indices 1..3)
        assert m["iqm"] == pytest.approx(np.sort(x)[1:4].mean())
        ref = sps.bootstrap((x,), np.mean, n_resamples=20000, method="percentile",
                            confidence_level=0.95, random_state=1).confidence_interval
        spread = x.max() - x.min()
        assert m["ci_low"] == pytest.approx(ref.low, abs=0.05 * spread)
        assert m["ci_high"] == pytest.approx(ref.high, abs=0.05 * spread)
        assert m["ci_low"] < m["mean"] < m["ci_high"]
        row = next(line for line in printed.splitlines() if line.startswith(labels[algo]))
        assert f"{x.mean():.4g}" in row and f"{np.median(x):.4g}" in row
        assert f"[{m['ci_low']:.4g}, {m['ci_high']:.4g}]" in row
        taus = np.array(result["taus"])
        assert m["profile"] == pytest.approx([(x > t).mean() for t in taus])
    for name in ("curves.png", "profile.png"):
        path = f"{out_dir}/{name}"
        assert open(path, "rb").read(8) == b"\x89PNG\r\n\x1a\n" and os.path.getsize(path) > 20_000


def test_curves_against_wall_clock_and_bad_axis(runs, tmp_path):
    result = compare(runs, str(tmp_path / "w"), x="wall")
    assert os.path.isfile(result["curves"])
    with pytest.raises(ConfigError, match="x axis 'time'"):
        compare(runs, str(tmp_path / "w"), x="time")


def test_groups_split_by_differing_config_and_sweeps(runs, tmp_path):
    groups = collect(runs)
    assert sorted(groups) == ["a2c lr=0.0007", "ppo lr=0.0003"]
    assert all(len(v) == 5 for v in groups.values())
    with pytest.raises(ConfigError, match="neither a run directory"):
        collect([str(tmp_path)])


def test_colors_are_stable_per_method():
    assert method_color("ppo lr=0.0003") == method_color("ppo lr=0.0003")
    a = method_color("ppo", set())
    taken = {99}
    assert method_color("ppo", taken) == a  # does not depend on the other methods on the page


def test_median_band_and_bootstrap_of_median():
    rng = np.random.default_rng(0)
    stacked = rng.normal(size=(7, 30))
    median, lo, hi = median_band(stacked)
    assert median == pytest.approx(np.median(stacked, axis=0))
    assert np.all(lo <= median + 1e-12) and np.all(median <= hi + 1e-12)
    lo0, hi0 = bootstrap_ci_of(stacked[:, 0], np.median)
    assert lo0 <= np.median(stacked[:, 0]) <= hi0
    assert performance_profile([1, 2, 3, 4], [0, 2.5, 4]).tolist() == [1.0, 0.5, 0.0]
