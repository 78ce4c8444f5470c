"""Compare methods over seeds: a table of robust statistics and the seed's plots.

Runs are grouped into methods: a sweep's trials by their grid values, loose run directories
by their config less the seed. Each run's score is its final `eval/return_mean` from
summary.json (or `--metric`), falling back to the metric's last logged value.

Per method (seed, "Reproducibility & ablations"; Agarwal et al. 2021 for IQM and profiles):

    mean and its 95% percentile-bootstrap CI     x_bar, [q_2.5, q_97.5] of resampled means
    median, interquartile mean                    IQM = mean of the middle 50% of scores
    performance profile                           P(score > tau) for tau across the scores

Plots: `curves.png`, per-seed thin lines, the median in bold and a 95% bootstrap band of the
median, x = env steps (or wall-clock); `profile.png`, the performance profiles. A method
keeps its color on every page (the color comes from a hash of its label).
"""

from __future__ import annotations

import hashlib
import json
import os
from collections.abc import Sequence
from typing import Any

import numpy as np

from rlplaybook.core.config import load_yaml
from rlplaybook.core.errors import ConfigError, unknown
from rlplaybook.experiment.plots import pick_key, read_metrics
from rlplaybook.experiment.stats import performance_profile, summarize

X_AXES = {"steps": ("time/steps", "env steps"), "wall": ("time/wall_clock", "wall-clock (s)")}
PER_RUN_KEYS = ("seed",)  # config keys that differ between seeds of one method


def collect(paths: Sequence[str]) -> dict[str, list[str]]:
    """method label -> run directories, in the order given."""
    groups: dict[str, list[str]] = {}
    loose: list[tuple[str, dict[str, Any]]] = []
    for path in paths:
        if os.path.isfile(os.path.join(path, "sweep.json")):
            with open(os.path.join(path, "sweep.json"), encoding="utf-8") as fh:
                manifest = json.load(fh)
            for t in manifest["trials"]:
                if t.get("status") not in ("done", "skipped"):
                    continue
                extra = " ".join(f"{k}={v}" for k, v in t["overrides"].items())
                label = f"{manifest['algo']} {extra}".strip()
                groups.setdefault(label, []).append(os.path.join(path, t["run_dir"]))
        elif os.path.isfile(os.path.join(path, "config.yaml")):
            loose.append((path, load_yaml(os.path.join(path, "config.yaml"))))
        else:
            raise ConfigError(f"{path!r} is neither a run directory (config.yaml) nor a sweep "
                              "directory (sweep.json)")
    if loose:
        keyed = [(p, {k: v for k, v in c.items() if k not in PER_RUN_KEYS}) for p, c in loose]
        varying = sorted({k for _, c in keyed for k in c
                          if any(c.get(k) != o.get(k) for _, o in keyed) and k not in ("algo",)})
        for path, cfg in keyed:
            extra = " ".join(f"{k}={cfg.get(k)}" for k in varying)
            groups.setdefault(f"{cfg.get('algo', '?')} {extra}".strip(), []).append(path)
    if not groups:
        raise ConfigError("no finished runs found in " + ", ".join(map(repr, paths)))
    return groups


def run_score(run_dir: str, metric: str | None = None) -> float:
    path = os.path.join(run_dir, "summary.json")
    summary = {}
    if os.path.isfile(path):
        with open(path, encoding="utf-8") as fh:
            summary = json.load(fh)
    key = metric or ("eval/return_mean" if "eval/return_mean" in summary else None)
    if key and isinstance(summary.get(key), (int, float)):
        return float(summary[key])
    rows = read_metrics(run_dir)
    key = pick_key(rows, metric)
    values = [r[key] for r in rows if key in r]
    if not values:
        raise ConfigError(f"run {run_dir!r} never logged {key!r}")
    return float(values[-1])


def method_color(label: str, taken: set[int] | None = None) -> Any:
    """A tab10 color fixed by the label's hash (next free one when two labels collide)."""
    import matplotlib

    palette = matplotlib.colormaps["tab10"].colors
    index = int(hashlib.md5(label.encode()).hexdigest(), 16) % len(palette)
    while taken is not None and index in taken and len(taken) < len(palette):
        index = (index + 1) % len(palette)
    if taken is not None:
        taken.add(index)
    return palette[index]


def median_band(stacked: np.ndarray, resamples: int = 1000, seed: int = 0,
                confidence: float = 0.95) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Median over runs at every x and a percentile-bootstrap CI of it, all x at once."""
    n = stacked.shape[0]
    median = np.median(stacked, axis=0)
    if n == 1:
        return median, median, median
    idx = np.random.default_rng(seed).integers(0, n, size=(resamples, n))
    boot = np.median(stacked[idx], axis=1)  # (resamples, points)
    alpha = (1 - confidence) / 2
    return median, np.quantile(boot, alpha, axis=0), np.quantile(boot, 1 - alpha, axis=0)


def compare(paths: Sequence[str], out_dir: str | None = None, key: str | None = None,
            metric: str | None = None, x: str = "steps", points: int = 200) -> dict[str, Any]:
    """Table + plots for the methods found in `paths`; returns what was printed and drawn."""
    if x not in X_AXES:
        raise ConfigError(unknown("x axis", x, list(X_AXES)))
    groups = collect(paths)
    out_dir = out_dir or os.path.join(paths[0], "compare")
    methods: dict[str, Any] = {}
    for label, runs in groups.items():
        scores = [run_score(r, metric) for r in runs]
        methods[label] = {**summarize(scores), "scores": scores, "runs": runs}
    all_scores = np.concatenate([m["scores"] for m in methods.values()])
    taus = np.linspace(all_scores.min(), all_scores.max(), 50)
    for m in methods.values():
        m["profile"] = performance_profile(m["scores"], taus).tolist()
    os.makedirs(out_dir, exist_ok=True)
    curves = _plot_curves(groups, os.path.join(out_dir, "curves.png"), key, x, points)
    profile = _plot_profiles(methods, taus, os.path.join(out_dir, "profile.png"))
    result = {"methods": methods, "taus": taus.tolist(), "score": metric or "eval/return_mean",
              "curves": curves, "profile": profile}
    with open(os.path.join(out_dir, "compare.json"), "w", encoding="utf-8") as fh:
        json.dump(result, fh, indent=2)
    return result


def format_table(result: dict[str, Any]) -> str:
    rows = [("method", "n", "mean", "95% CI", "median", "IQM")]
    for label, m in result["methods"].items():
        rows.append((label, str(m["n"]), f"{m['mean']:.4g}", f"[{m['ci_low']:.4g}, {m['ci_high']:.4g}]",
                     f"{m['median']:.4g}", f"{m['iqm']:.4g}"))
    widths = [max(len(r[i]) for r in rows) for i in range(len(rows[0]))]
    lines = ["  ".join(c.ljust(w) for c, w in zip(r, widths)).rstrip() for r in rows]
    lines.insert(1, "  ".join("-" * w for w in widths))
    return "\n".join(lines) + f"\nscore: {result['score']} per run; plots: {result['curves']}, " \
                              f"{result['profile']}"


def _pyplot():
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


def _plot_curves(groups: dict[str, list[str]], out: str, key: str | None, x: str, points: int) -> str:
    plt = _pyplot()
    x_key, x_label = X_AXES[x]
    fig, ax = plt.subplots(figsize=(7.5, 4.5))
    taken: set[int] = set()
    drawn_key = None
    for label, runs in groups.items():
        color = method_color(label, taken)
        curves = []
        for run in runs:
            rows = read_metrics(run)
            k = pick_key(rows, key)
            drawn_key = drawn_key or k
            pts = [r for r in rows if k in r and x_key in r]
            if pts:
                curves.append((np.array([r[x_key] for r in pts], dtype=np.float64),
                               np.array([r[k] for r in pts], dtype=np.float64)))
        for xs, ys in curves:
            ax.plot(xs, ys, color=color, alpha=0.3, linewidth=0.8)
        if not curves:
            continue
        lo, hi = max(xs[0] for xs, _ in curves), min(xs[-1] for xs, _ in curves)
        if len(curves) > 1 and hi > lo:
            grid = np.linspace(lo, hi, points)
            stacked = np.stack([np.interp(grid, xs, ys) for xs, ys in curves])
            median, band_lo, band_hi = median_band(stacked)
            ax.plot(grid, median, color=color, linewidth=2.2, label=f"{label} (median, n={len(curves)})")
            ax.fill_between(grid, band_lo, band_hi, color=color, alpha=0.2)
        else:
            ax.plot(*curves[0], color=color, linewidth=2.2, label=f"{label} (n={len(curves)})")
    if drawn_key is None:
        raise ConfigError("no learning curve found in the runs given")
    ax.set_xlabel(x_label)
    ax.set_ylabel(drawn_key)
    ax.set_title(f"{drawn_key}: per-seed lines, median and 95% bootstrap CI")
    return _save(plt, fig, ax, out)


def _plot_profiles(methods: dict[str, Any], taus: np.ndarray, out: str) -> str:
    plt = _pyplot()
    fig, ax = plt.subplots(figsize=(6, 4))
    taken: set[int] = set()
    for label, m in methods.items():
        ax.step(taus, m["profile"], where="post", color=method_color(label, taken), linewidth=2,
                label=f"{label} (n={m['n']})")
    ax.set_xlabel("score threshold tau")
    ax.set_ylabel("fraction of runs with score > tau")
    ax.set_ylim(-0.02, 1.02)
    ax.set_title("performance profile")
    return _save(plt, fig, ax, out)


def _save(plt: Any, fig: Any, ax: Any, out: str) -> str:
    ax.grid(alpha=0.3)
    ax.legend(loc="best", fontsize=8)
    fig.tight_layout()
    fig.savefig(out, dpi=110)
    plt.close(fig)
    return out
