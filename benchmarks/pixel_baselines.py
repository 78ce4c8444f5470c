"""Dreamer against the model-free pixel baselines on our two pixel tasks (issue 15, item 4):
the same frames, each method's shipped preset, greedy evaluation on the evaluator's fixed
seeds throughout the run.

    .venv/bin/python benchmarks/pixel_baselines.py                          # everything, seeds 0-2
    .venv/bin/python benchmarks/pixel_baselines.py --tasks pendulum --methods sac --seeds 0
    .venv/bin/python benchmarks/pixel_baselines.py --table

Methods: `dreamer` (world model + imagined actor-critic), `sac` (DrQ-style pixel SAC: the
critic-trained encoder and random shifts), `ppo` (the shared Nature CNN, one trunk for actor
and critic). The model-free learners see 3 stacked frames on PixelPendulum (one frame shows
no speed); Dreamer sees one frame and filters. Each run trains to the end of its budget (no
early stop) with one torch thread, evaluated every 500 (PixelReach) or 1,000 (PixelPendulum)
env steps, PPO every 5,000 / 10,000; "first >= goal" is the first evaluation whose mean return
reaches the task's goal. Results go to benchmarks/results/pixel_baselines.json, one record
per (task, method, seed), written as each run ends; the curves to docs/img/pixel_baselines.png.
"""

from __future__ import annotations

import argparse
import statistics
import sys
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))
from results_store import ResultsFile, eval_curve, train_to_end  # noqa: E402

RESULTS = Path(__file__).resolve().parent / "results" / "pixel_baselines.json"
FIGURE = Path(__file__).resolve().parent.parent / "docs" / "img" / "pixel_baselines.png"
# env id, the return that counts as solved (three quarters of the way from the random policy
# to the oracle: PixelReach -35 -> -1.5, Pendulum about -1,200 -> -150), and per method its
# budget (None: the preset's) and evaluation cadence in env steps (PPO's runs are ~30x longer)
TASKS = {
    "reach": {"env": "rlplaybook/PixelReach-v0", "goal": -10.0,
              "steps": {"dreamer": None, "sac": None, "ppo": 100_000},
              "eval_every": {"dreamer": 500, "sac": 500, "ppo": 5_000}, "eval_episodes": 20},
    "pendulum": {"env": "rlplaybook/PixelPendulum-v0", "goal": -400.0,
                 "steps": {"dreamer": None, "sac": None, "ppo": None},
                 "eval_every": {"dreamer": 1_000, "sac": 1_000, "ppo": 10_000}, "eval_episodes": 10},
}
METHODS = ("dreamer", "sac", "ppo")


def run_one(task: str, method: str, seed: int) -> dict:
    spec = TASKS[task]
    flags = {"seed": seed}
    if spec["steps"][method] is not None:
        flags["total_steps"] = spec["steps"][method]
    sets = {"tensorboard": False, "progress": "off", "torch_threads": 1,
            "eval_every": spec["eval_every"][method], "eval_episodes": spec["eval_episodes"]}
    start = time.perf_counter()
    done = train_to_end(method, spec["env"], sets, flags)
    return {"task": task, "method": method, "seed": seed, "steps": done.total_steps,
            "final": round(done.summary["eval/return_mean"], 2), "curve": eval_curve(done.rows),
            "wall_s": round(time.perf_counter() - start, 1)}


STORE = ResultsFile(RESULTS, lambda r: (r["task"], METHODS.index(r["method"]), r["seed"]))


def first_at_goal(record: dict, goal: float) -> int | None:
    return next((int(step) for step, value in record["curve"] if value >= goal), None)


def table(results: list[dict]) -> str:
    lines = ["| task | method | budget | final return per seed | median | first evaluation >= goal, per "
             "seed (env steps) | median | wall s per run (median) |",
             "| --- | --- | --- | --- | --- | --- | --- | --- |"]
    for task, spec in TASKS.items():
        for method in METHODS:
            rows = sorted((r for r in results if r["task"] == task and r["method"] == method),
                          key=lambda r: r["seed"])
            if not rows:
                continue
            firsts = [first_at_goal(r, spec["goal"]) for r in rows]
            # a seed that never reaches the goal counts as beyond the budget
            median_first = statistics.median([f if f is not None else float("inf") for f in firsts])
            shown_median = f"{median_first:,.0f}" if median_first != float("inf") else "never"
            finals = " / ".join(f"{r['final']:g}" for r in rows)
            shown_firsts = " / ".join(f"{f:,}" if f is not None else "never" for f in firsts)
            lines.append(
                f"| {task} (goal {spec['goal']:g}) | {method} | {rows[0]['steps']:,} | {finals} | "
                f"{statistics.median(r['final'] for r in rows):g} | {shown_firsts} | {shown_median} | "
                f"{statistics.median(r['wall_s'] for r in rows):g} |")
    return "\n".join(lines)


def plot(results: list[dict]) -> None:
    """Each method's evaluation curves per task (thin: seeds, thick: their median), env steps on
    a log axis since PPO's budget is ~30x the others'."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(1, len(TASKS), figsize=(11, 4))
    colours = {"dreamer": "tab:purple", "sac": "tab:blue", "ppo": "tab:orange"}
    for ax, (task, spec) in zip(axes, TASKS.items()):
        for method in METHODS:
            rows = [r for r in results if r["task"] == task and r["method"] == method]
            for r in rows:
                steps, values = zip(*r["curve"])
                ax.plot(steps, values, color=colours[method], alpha=0.3, linewidth=0.8)
            if rows:
                shortest = min(len(r["curve"]) for r in rows)
                steps = [step for step, _ in rows[0]["curve"][:shortest]]
                median = [statistics.median(r["curve"][i][1] for r in rows) for i in range(shortest)]
                ax.plot(steps, median, color=colours[method], linewidth=2,
                        label=f"{method} ({len(rows)} seed{'s' if len(rows) > 1 else ''})")
        ax.axhline(spec["goal"], color="grey", linestyle="--", linewidth=0.8, label=f"goal {spec['goal']:g}")
        ax.set_xscale("log")
        ax.set_title(spec["env"])
        ax.set_xlabel("env steps")
        ax.set_ylabel("greedy evaluation return")
        ax.legend(fontsize=8)
    fig.tight_layout()
    FIGURE.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(FIGURE, dpi=110)
    plt.close(fig)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--tasks", nargs="*", choices=list(TASKS), default=list(TASKS))
    parser.add_argument("--methods", nargs="*", choices=METHODS, default=list(METHODS))
    parser.add_argument("--seeds", nargs="*", type=int, default=[0, 1, 2])
    parser.add_argument("--table", action="store_true", help="print the table (and draw the figure) only")
    args = parser.parse_args()
    results = STORE.load()
    if not args.table:
        for task in args.tasks:
            for method in args.methods:
                for seed in args.seeds:
                    r = run_one(task, method, seed)
                    results = STORE.upsert([r])
                    print(f"{task} {method} seed {seed}: final {r['final']}, first >= goal "
                          f"{first_at_goal(r, TASKS[task]['goal'])}, {r['wall_s']} s",
                          file=sys.stderr, flush=True)
    print(table(results))
    plot(results)


if __name__ == "__main__":
    main()
