"""Model-based methods on this CPU: MPC planning latency, and real env steps to a threshold
for MPC and MBPO against our SAC on Pendulum-v1.

    .venv/bin/python benchmarks/model_based.py latency          # ms per real MPC step
    .venv/bin/python benchmarks/model_based.py steps --seeds 0 1 [--algos mpc mbpo sac]
    .venv/bin/python benchmarks/model_based.py plot             # docs/img/model_based_pendulum.png

Latency: one `act` of the MPC agent (CEM, 5-member ensemble, learned reward) for one state,
median of 20 after 2 warm-up calls, one torch thread, untrained weights (the cost does not
depend on them). Steps: each method's shipped preset, seed S, 10 greedy evaluation episodes
(5 for MPC, whose evaluation plans too) every EVAL_EVERY real steps (250; 400 for MPC), stopping at the first
mean >= THRESHOLD; the step count is that evaluation's. Results merge into
benchmarks/results/model_based.json (one entry per algo and seed).
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import tempfile
import time
from pathlib import Path

import numpy as np
import torch

ROOT = Path(__file__).resolve().parent
RESULTS = ROOT / "results" / "model_based.json"
FIGURE = ROOT.parent / "docs" / "img" / "model_based_pendulum.png"
THRESHOLD = -200.0
EVAL_EVERY = {"sac": 250, "mbpo": 250, "mpc": 400}  # MPC's evaluation plans: costlier
BUDGET = {"sac": 6_000, "mbpo": 5_000, "mpc": 3_000}


def load() -> dict:
    return json.loads(RESULTS.read_text()) if RESULTS.exists() else {}


def save(results: dict) -> None:
    RESULTS.parent.mkdir(parents=True, exist_ok=True)
    RESULTS.write_text(json.dumps(results, indent=2) + "\n")


def latency() -> dict:
    import gymnasium as gym

    from rlplaybook.model_based.mpc import MPC, MPCConfig

    torch.set_num_threads(1)
    env = gym.make("Pendulum-v1")
    rows = []
    for hidden, n, m in [((200, 200, 200), 512, 64), ((64, 64), 512, 64), ((64, 64), 100, 10)]:
        cfg = MPCConfig(model_hidden_sizes=hidden, population=n, elites=m, horizon=15, iterations=3)
        agent = MPC(cfg, env.observation_space, env.action_space, n_envs=1, seed=0)
        agent.fits = 1  # plan (instead of the random warm-up actions)
        obs = np.zeros((1, 3), np.float32)
        times = []
        for i in range(22):
            start = time.perf_counter()
            agent.act(obs)
            if i >= 2:
                times.append(time.perf_counter() - start)
        row = {"model_hidden_sizes": list(hidden), "ensemble_size": 5, "population": n, "elites": m,
               "horizon": 15, "iterations": 3, "ms_per_step_median": 1000 * statistics.median(times),
               "load_average": os.getloadavg()[0]}
        print(row)
        rows.append(row)
    return {"latency": rows}


def steps(algo: str, seed: int) -> dict:
    from rlplaybook.experiment import run

    sets = {"tensorboard": False, "progress": "off", "eval_every": EVAL_EVERY[algo],
            "stop_at_return": THRESHOLD,
            "eval_episodes": 5 if algo == "mpc" else 10}
    spec = run.resolve(algo, "Pendulum-v1", sets=sets, flags={"seed": seed, "total_steps": BUDGET[algo]})
    with tempfile.TemporaryDirectory() as tmp:
        start = time.perf_counter()
        summary, run_dir = run.train(spec, f"{tmp}/run", console=False)
        wall = time.perf_counter() - start
        rows = [json.loads(line) for line in open(f"{run_dir}/metrics.jsonl")]
    curve = [(r["time/steps"], r["eval/return_mean"]) for r in rows if "eval/return_mean" in r]
    reached = summary["eval/return_mean"] >= THRESHOLD
    out = {"algo": algo, "seed": seed, "steps_to_threshold": summary["time/steps"] if reached else None,
           "final_eval": summary["eval/return_mean"], "wall_s": wall, "curve": curve}
    print({k: v for k, v in out.items() if k != "curve"})
    return out


def plot() -> None:
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    runs = {}
    for path in sorted(RESULTS.parent.glob("model_based*.json")):  # partial files of parallel runs too
        runs.update(json.loads(path.read_text()).get("steps", {}))
    fig, ax = plt.subplots(figsize=(6.4, 4.0))
    colors = {"sac": "tab:blue", "mbpo": "tab:orange", "mpc": "tab:green"}
    for key, entry in sorted(runs.items()):
        x, y = zip(*entry["curve"])
        algo = entry["algo"]
        first = not any(k.startswith(algo + "-") for k in sorted(runs) if k < key)
        ax.plot(x, y, color=colors[algo], alpha=0.8, label=algo if first else None, marker=".")
    ax.axhline(THRESHOLD, color="grey", lw=0.8, ls="--")
    ax.set_xlabel("real env steps")
    ax.set_ylabel("eval/return_mean")
    ax.set_title("Pendulum-v1: MPC and MBPO against SAC (one line per seed)")
    ax.legend()
    fig.tight_layout()
    FIGURE.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(FIGURE, dpi=110)
    print(f"wrote {FIGURE}")


def main() -> None:
    parser = argparse.ArgumentParser()
    parser.add_argument("what", choices=["latency", "steps", "plot"])
    parser.add_argument("--seeds", type=int, nargs="+", default=[0])
    parser.add_argument("--algos", nargs="+", default=["mpc", "mbpo", "sac"])
    parser.add_argument("--json", type=Path, default=None, help="results file (merged into)")
    args = parser.parse_args()
    global RESULTS
    RESULTS = args.json or RESULTS
    if args.what == "plot":
        plot()
        return
    results = load()
    if args.what == "latency":
        results.update(latency())
    else:
        for seed in args.seeds:
            for algo in args.algos:
                results.setdefault("steps", {})[f"{algo}-{seed}"] = steps(algo, seed)
                save(results)  # after every run: a long benchmark keeps what it finished
    # the 1-minute load average: on a shared machine the timings scale with it
    results["machine"] = {"torch": torch.__version__, "threads": 1, "cores": os.cpu_count(),
                          "load_average_at_end": os.getloadavg()[0]}
    save(results)


if __name__ == "__main__":
    main()
