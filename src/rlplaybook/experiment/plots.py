"""Learning curves from run directories: per-run thin lines, mean and a 95% bootstrap band."""

from __future__ import annotations

import json
import os
from collections.abc import Sequence

import numpy as np

from rlplaybook.core.errors import ConfigError
from rlplaybook.experiment.stats import bootstrap_ci


def read_metrics(run_dir: str) -> list[dict]:
    path = os.path.join(run_dir, "metrics.jsonl")
    if not os.path.isfile(path):
        raise ConfigError(f"{run_dir!r} has no metrics.jsonl: is it a run directory?")
    rows = []
    with open(path, encoding="utf-8") as fh:
        for line in fh:
            try:
                rows.append(json.loads(line))
            except json.JSONDecodeError:
                continue  # a line cut short by a crash
    return rows


def curve(rows: list[dict], key: str, x: str) -> tuple[np.ndarray, np.ndarray]:
    pts = [r for r in rows if key in r]
    if x == "episodes":
        xs = np.arange(1, len(pts) + 1, dtype=np.float64)
    else:
        xs = np.array([r["time/steps"] for r in pts], dtype=np.float64)
    return xs, np.array([r[key] for r in pts], dtype=np.float64)


def pick_key(rows: list[dict], key: str | None) -> str:
    if key:
        return key
    for k in ("episode/return_mean", "episode/return", "eval/return_mean"):
        if any(k in r for r in rows):
            return k
    raise ConfigError("no return metric found in metrics.jsonl")


def plot_runs(
    run_dirs: Sequence[str],
    out: str,
    key: str | None = None,
    x: str = "steps",
    label: str | None = None,
    points: int = 200,
) -> str:
    """Draw `key` against env steps (or episodes) for several runs of one method."""
    if x not in ("steps", "episodes"):
        raise ConfigError(f"x axis {x!r} is not one of 'steps', 'episodes'")
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    all_rows = [read_metrics(d) for d in run_dirs]
    key = pick_key(all_rows[0], key)
    curves = [curve(rows, key, x) for rows in all_rows]
    curves = [(xs, ys) for xs, ys in curves if xs.size]
    if not curves:
        raise ConfigError(f"metric {key!r} does not appear in the runs given")
    fig, ax = plt.subplots(figsize=(7, 4.2))
    lo = max(xs[0] for xs, _ in curves)
    hi = min(xs[-1] for xs, _ in curves)
    single = len(curves) == 1  # one run: its own line is the curve, drawn solid
    for xs, ys in curves:
        ax.plot(xs, ys, color="tab:blue", alpha=1.0 if single else 0.25, linewidth=1.6 if single else 0.8)
    if len(curves) > 1 and hi > lo:
        grid = np.linspace(lo, hi, points)
        stacked = np.stack([np.interp(grid, xs, ys) for xs, ys in curves])
        mean = stacked.mean(axis=0)
        band = np.array([bootstrap_ci(stacked[:, j]) for j in range(points)])
        ax.plot(grid, mean, color="tab:blue", linewidth=2, label=f"{label or 'mean'} (n={len(curves)})")
        ax.fill_between(grid, band[:, 0], band[:, 1], color="tab:blue", alpha=0.2, label="95% CI")
        ax.legend(loc="lower right")
    ax.set_xlabel("env steps" if x == "steps" else "episodes")
    ax.set_ylabel(key)
    ax.set_title(label or os.path.basename(os.path.normpath(run_dirs[0])))
    ax.grid(alpha=0.3)
    fig.tight_layout()
    os.makedirs(os.path.dirname(os.path.abspath(out)), exist_ok=True)
    fig.savefig(out, dpi=120)
    plt.close(fig)
    return out
