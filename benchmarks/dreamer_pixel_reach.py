"""Dreamer on rlplaybook/PixelReach-v0 (32x32 RGB frames) against the uniform-random policy.

Trains `dreamer` with its shipped preset for each seed (greedy evaluations of 20 episodes
every EVAL_EVERY env steps, on the evaluator's fixed seeds), evaluates the random policy on
the same evaluation episodes, and writes the learning curve to docs/img/dreamer_pixel_reach.png
and the figures to benchmarks/results/dreamer_pixel_reach.json. One torch thread.

    .venv/bin/python benchmarks/dreamer_pixel_reach.py --seeds 0 1 [--steps 3000]
    .venv/bin/python benchmarks/dreamer_pixel_reach.py --plot-only RUN_DIR [RUN_DIR ...]
"""

from __future__ import annotations

import argparse
import json
import tempfile
from pathlib import Path

import numpy as np
import yaml

from rlplaybook.algos.random_policy import RandomConfig, RandomPolicy
from rlplaybook.envs.make import make_env
from rlplaybook.experiment import run
from rlplaybook.experiment.evaluation import eval_seed, evaluate
from rlplaybook.experiment.plots import read_metrics

ENV = "rlplaybook/PixelReach-v0"
ROOT = Path(__file__).resolve().parent.parent
RESULTS = ROOT / "benchmarks" / "results" / "dreamer_pixel_reach.json"
FIGURE = ROOT / "docs" / "img" / "dreamer_pixel_reach.png"
EVAL_EVERY = 500
EVAL_EPISODES = 20


def random_baseline(seed: int, env_kwargs: dict) -> float:
    env = make_env(ENV, env_kwargs)
    agent = RandomPolicy(RandomConfig(), env.observation_space, env.action_space, 1, seed)
    result = evaluate(agent, ENV, EVAL_EPISODES, seed=eval_seed(seed), env_kwargs=env_kwargs)
    return result["eval/return_mean"]


def train(seed: int, steps: int, root: str) -> str:
    spec = run.resolve("dreamer", ENV, sets={"eval_every": EVAL_EVERY, "eval_episodes": EVAL_EPISODES,
                                             "tensorboard": False, "progress": "off"},
                       flags={"seed": seed, "total_steps": steps})
    _, run_dir = run.train(spec, run_dir=f"{root}/dreamer-s{seed}", console=False)
    return run_dir


def curves(run_dirs: list[str]) -> list[dict]:
    out = []
    for d in run_dirs:
        rows = read_metrics(d)
        evals = [r for r in rows if "eval/return_mean" in r]
        recon = [r["model/reconstruction_loss"] for r in rows if "model/reconstruction_loss" in r]
        reward = [r["model/reward_loss"] for r in rows if "model/reward_loss" in r]
        seed = int(yaml.safe_load(Path(d, "config.yaml").read_text())["seed"])
        out.append({"run_dir": d, "seed": seed, "steps": [r["time/steps"] for r in evals],
                    "eval_return": [r["eval/return_mean"] for r in evals],
                    "success_rate": [r.get("eval/success_rate", float("nan")) for r in evals],
                    "reconstruction_loss": [recon[0], recon[-1]], "reward_loss": [reward[0], reward[-1]],
                    "wall_clock": evals[-1]["time/wall_clock"]})
    return out


def plot(results: list[dict], random_mean: float) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(7, 4.2))
    for i, res in enumerate(results):
        ax.plot(res["steps"], res["eval_return"], "o-", color="tab:blue", alpha=0.8,
                label="dreamer (greedy eval, 20 episodes)" if i == 0 else None)
    ax.axhline(random_mean, color="tab:gray", linestyle="--", label=f"random policy ({random_mean:.1f})")
    ax.set_xlabel("env steps")
    ax.set_ylabel("eval/return_mean")
    ax.set_title(f"Dreamer on {ENV} (32x32 RGB), {len(results)} seed(s)")
    ax.grid(alpha=0.3)
    ax.legend(loc="lower right")
    fig.tight_layout()
    FIGURE.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(FIGURE, dpi=120)
    plt.close(fig)


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--seeds", type=int, nargs="+", default=[0])
    p.add_argument("--steps", type=int, default=None, help="env steps (default: the preset's)")
    p.add_argument("--plot-only", nargs="+", metavar="RUN_DIR", help="plot finished runs")
    args = p.parse_args()
    env_kwargs = run.load_preset("dreamer", ENV).get("env_kwargs", {})
    if args.plot_only:
        run_dirs = args.plot_only
    else:
        root = tempfile.mkdtemp(prefix="dreamer-bench-")
        steps = args.steps or run.load_preset("dreamer", ENV)["total_steps"]
        run_dirs = [train(s, steps, root) for s in args.seeds]
    results = curves(run_dirs)
    # the random policy on the very evaluation episodes of each run (same evaluation seeds)
    random_mean = float(np.mean([random_baseline(res["seed"], env_kwargs) for res in results]))
    plot(results, random_mean)
    RESULTS.write_text(json.dumps({"env": ENV, "random_return_mean": random_mean, "runs": results},
                                  indent=1) + "\n")
    for res in results:
        print(f"{res['run_dir']}: final eval {res['eval_return'][-1]:.1f} (random {random_mean:.1f}), "
              f"recon {res['reconstruction_loss'][0]:.1f} -> {res['reconstruction_loss'][1]:.1f}, "
              f"reward {res['reward_loss'][0]:.3f} -> {res['reward_loss'][1]:.3f}, "
              f"{res['wall_clock']:.0f} s")


if __name__ == "__main__":
    main()
