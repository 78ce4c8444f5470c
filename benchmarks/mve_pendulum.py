"""Model value expansion against its base algorithm on Pendulum-v1 (docs/model_based.md).

Each algorithm with its shipped preset, seeds 0-2, greedy evaluation of 10 episodes every
1,000 real steps to `--steps`; writes every curve to benchmarks/results/mve_pendulum.json.

    .venv/bin/python benchmarks/mve_pendulum.py [--steps 6000] [--algos td3-mve td3 sac-mve sac]
"""

from __future__ import annotations

import argparse
import json
import os
import tempfile
import time

import torch

from rlplaybook.experiment import run

RESULTS = os.path.join(os.path.dirname(__file__), "results", "mve_pendulum.json")


def curve(algo: str, seed: int, steps: int) -> dict:
    sets = {"tensorboard": False, "progress": "off", "alerts": False, "eval_every": 1000}
    spec = run.resolve(algo, "Pendulum-v1", sets=sets, flags={"seed": seed, "total_steps": steps})
    start = time.perf_counter()
    with tempfile.TemporaryDirectory() as root:
        _, run_dir = run.train(spec, os.path.join(root, "run"), console=False)
        with open(os.path.join(run_dir, "metrics.jsonl")) as fh:
            rows = [json.loads(line) for line in fh]
    evals = [(r["time/steps"], r["eval/return_mean"]) for r in rows if "eval/return_mean" in r]
    return {"seconds": time.perf_counter() - start, "evals": evals}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--steps", type=int, default=6000)
    parser.add_argument("--seeds", type=int, nargs="+", default=[0, 1, 2])
    parser.add_argument("--algos", nargs="+", default=["td3-mve", "td3", "sac-mve", "sac"])
    args = parser.parse_args()
    torch.set_num_threads(1)
    results = {"steps": args.steps, "runs": {}}
    for algo in args.algos:
        for seed in args.seeds:
            results["runs"].setdefault(algo, {})[str(seed)] = out = curve(algo, seed, args.steps)
            print(algo, seed, f"{out['seconds']:.0f} s", [round(v) for _, v in out["evals"]], flush=True)
    with open(RESULTS, "w") as fh:
        json.dump(results, fh, indent=1)


if __name__ == "__main__":
    main()
