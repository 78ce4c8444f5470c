"""Learning curves from run directories: per-run thin lines, mean and a 95% bootstrap band."""

from __future__ import annotations

import os
from collections.abc import Sequence

import numpy as np

from rlplaybook.core.errors import ConfigError
from rlplaybook.experiment.stats import bootstrap_ci
from rlplaybook.track.logger import read_jsonl


def read_metrics(run_dir: str) -> list[dict]:
    path = os.path.join(run_dir, "metrics.jsonl")
    if not os.path.isfile(path):
        raise ConfigError(f"{run_dir!r} has no metrics.jsonl: is it a run directory?")
    return read_jsonl(path)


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


def plot_playbook_curves(run_dir: str, out: str, bins: int = 10) -> str:
    """The seed's three curves for shaping / curriculum / randomization from one run:
    (i) success rate against difficulty (curriculum windows, binned mean over scatter),
    (ii) greedy return under the training vs held-out randomizations against steps,
    (iii) the share of the reward that is shaping (and alpha) against steps.
    A panel without its metrics says so; a run with none of them but options/* metrics (an
    option learner) gets `plot_option_usage` instead; a run with neither is a ConfigError."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    rows = read_metrics(run_dir)
    pairs = np.array([(r["curriculum/difficulty"], r["curriculum/success_rate"]) for r in rows
                      if "curriculum/difficulty" in r and "curriculum/success_rate" in r])
    panels = {
        "curriculum": pairs.size > 0,
        "randomization": any("eval_heldout/return_mean" in r for r in rows),
        "shaping": any("shaping/shaped_share" in r for r in rows),
    }
    if not any(panels.values()):
        if any(k.startswith("options/usage/") for r in rows for k in r):
            return plot_option_usage(run_dir, out)
        raise ConfigError(f"{run_dir!r} has no curriculum/, eval_heldout/ or shaping/ metrics (nor "
                          "options/): run with curriculum=..., randomize_heldout=... or shaping=..., or "
                          "an option learner (option-critic, deep-option-critic), to draw these curves")
    fig, axes = plt.subplots(1, 3, figsize=(15, 4.2))
    ax = axes[0]
    if panels["curriculum"]:
        order = np.linspace(0, 1, len(pairs))
        ax.scatter(pairs[:, 0], pairs[:, 1], c=order, cmap="viridis", s=12, alpha=0.7,
                   label="windows (dark = early)")
        edges = np.linspace(0.0, 1.0, bins + 1)
        which = np.clip(np.digitize(pairs[:, 0], edges) - 1, 0, bins - 1)
        centers = [(edges[b] + edges[b + 1]) / 2 for b in range(bins) if (which == b).any()]
        means = [pairs[which == b, 1].mean() for b in range(bins) if (which == b).any()]
        ax.plot(centers, means, color="tab:red", marker="o", linewidth=1.6, label="binned mean")
        ax.set_xlim(-0.02, 1.02)
        ax.set_ylim(-0.02, 1.02)
        ax.legend(loc="best", fontsize=8)
    ax.set_xlabel("difficulty d")
    ax.set_ylabel("success rate")
    ax.set_title("(i) success vs difficulty" + ("" if panels["curriculum"] else ": no curriculum metrics"))
    ax = axes[1]
    for key, label, color in (("eval/return_mean", "train randomizations", "tab:blue"),
                              ("eval_heldout/return_mean", "held-out randomizations", "tab:orange")):
        xs, ys = curve(rows, key, "steps")
        if xs.size:
            ax.plot(xs, ys, marker="o", markersize=3, color=color, label=label)
    ax.set_xlabel("env steps")
    ax.set_ylabel("greedy return")
    ax.set_title("(ii) train vs held-out return"
                 + ("" if panels["randomization"] else ": no held-out metrics"))
    if panels["randomization"]:
        ax.legend(loc="best", fontsize=8)
    ax = axes[2]
    xs, ys = curve(rows, "shaping/shaped_share", "steps")
    if xs.size:
        ax.plot(xs, ys, color="tab:green", label="shaped share |F| / (|F| + |r|)")
        ax.plot(xs, 1 - ys, color="tab:gray", label="true share")
        ax_x, alpha = curve(rows, "shaping/alpha", "steps")
        ax.plot(ax_x, alpha / max(alpha.max(), 1e-12), color="tab:green", linestyle="--",
                label="alpha / alpha_0")
        ax.set_ylim(-0.02, 1.02)
        ax.legend(loc="best", fontsize=8)
    ax.set_xlabel("env steps")
    ax.set_ylabel("share of the reward")
    ax.set_title("(iii) shaped vs true reward" + ("" if panels["shaping"] else ": no shaping metrics"))
    for a in axes:
        a.grid(alpha=0.3)
    fig.suptitle(os.path.basename(os.path.normpath(run_dir)))
    fig.tight_layout()
    os.makedirs(os.path.dirname(os.path.abspath(out)), exist_ok=True)
    fig.savefig(out, dpi=110)
    plt.close(fig)
    return out


def plot_option_usage(run_dir: str, out: str, points: int = 200) -> str:
    """An option learner's run (options/* metrics): (i) each option's share of the steps
    against env steps, stacked, so a collapse onto one option or a hand-over between options
    shows; (ii) mean option duration and termination rate against env steps."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    rows = [r for r in read_metrics(run_dir) if "time/steps" in r]
    keys = sorted({k for r in rows for k in r if k.startswith("options/usage/")},
                  key=lambda k: int(k.rsplit("/", 1)[1]))
    rows = [r for r in rows if keys[0] in r] if keys else []
    if not rows:
        raise ConfigError(f"{run_dir!r} has no options/usage/* metrics: run an option learner "
                          "(option-critic, deep-option-critic) to draw option usage")
    xs = np.array([r["time/steps"] for r in rows], dtype=np.float64)
    usage = np.array([[r.get(k, 0.0) for k in keys] for r in rows], dtype=np.float64)
    # per-episode rows are noisy: a running mean over about len/points rows keeps the shape
    window = max(1, len(rows) // points)
    if window > 1:
        kernel = np.ones(window) / window
        usage = np.stack([np.convolve(usage[:, j], kernel, mode="valid") for j in range(len(keys))], axis=1)
        xs = xs[window - 1:]
    fig, axes = plt.subplots(1, 2, figsize=(12, 4.2))
    ax = axes[0]
    ax.stackplot(xs, usage.T, labels=[f"option {k.rsplit('/', 1)[1]}" for k in keys], alpha=0.85)
    ax.set_xlabel("env steps")
    ax.set_ylabel("share of steps")
    ax.set_ylim(0, 1.02)
    ax.set_title("(i) option usage")
    ax.legend(loc="upper left", fontsize=7, ncol=2)
    ax = axes[1]
    for key, color in (("options/duration_mean", "tab:blue"), ("options/termination_rate", "tab:red")):
        kx, ky = curve(rows, key, "steps")
        if kx.size:
            target = ax if key.endswith("duration_mean") else ax.twinx()
            target.plot(kx, ky, color=color, linewidth=1.0, label=key)
            target.set_ylabel(key, color=color)
    ax.set_xlabel("env steps")
    ax.set_title("(ii) option duration and termination rate")
    for a in axes:
        a.grid(alpha=0.3)
    fig.suptitle(os.path.basename(os.path.normpath(run_dir)))
    fig.tight_layout()
    os.makedirs(os.path.dirname(os.path.abspath(out)), exist_ok=True)
    fig.savefig(out, dpi=110)
    plt.close(fig)
    return out
