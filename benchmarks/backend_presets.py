"""The off-policy presets' whole runs on both gradient backends: wall-clock, CPU time and the
final evaluation of `rlplaybook train ALGO --env ENV` with `ALGO_backend=fast` (the default)
against `ALGO_backend=autograd` (docs/off_policy.md, "Numpy backends").

Each run is the shipped preset at its full budget (DQN CartPole-v1 50k steps, SAC Pendulum-v1
20k, TD3 Pendulum-v1 20k), evaluation as the preset sets it, one process at a time, the
backends alternated per seed. The final evaluation is the same up to float rounding (the two
backends compute the same step; tests/algos/test_*_backends.py), so the comparison is time.

    .venv/bin/python benchmarks/backend_presets.py [--seeds 1] [--algos dqn sac td3]
"""

from __future__ import annotations

import argparse
import os
import time
from pathlib import Path

from results_store import ResultsFile, train_to_end

PRESETS = (("dqn", "CartPole-v1"), ("sac", "Pendulum-v1"), ("td3", "Pendulum-v1"))
QUIET = {"tensorboard": False, "progress": "off"}


def one_run(algo: str, env: str, seed: int, backend: str) -> dict:
    wall, cpu = time.perf_counter(), time.process_time()
    run = train_to_end(algo, env, {**QUIET, f"{algo}_backend": backend}, {"seed": seed})
    return {"algo": algo, "env": env, "seed": seed, "backend": backend,
            "wall_seconds": round(time.perf_counter() - wall, 2),
            "cpu_seconds": round(time.process_time() - cpu, 2), "steps": run.total_steps,
            "final_eval": round(run.summary["eval/return_mean"], 2),
            "load_average": [round(x, 2) for x in os.getloadavg()]}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--seeds", type=int, default=1)
    parser.add_argument("--algos", nargs="+", default=[a for a, _ in PRESETS])
    parser.add_argument("--json", default=str(Path(__file__).parent / "results" / "backend_presets.json"))
    args = parser.parse_args()
    results = ResultsFile(Path(args.json), key=lambda r: (r["algo"], r["env"], r["seed"], r["backend"]))
    for algo, env in PRESETS:
        if algo not in args.algos:
            continue
        for seed in range(args.seeds):
            for backend in ("fast", "autograd"):
                row = one_run(algo, env, seed, backend)
                results.upsert([row])
                print(f"{algo} {env} seed {seed} {backend:8s}: {row['wall_seconds']:7.1f} s wall, "
                      f"{row['cpu_seconds']:7.1f} s CPU, final {row['final_eval']}", flush=True)


if __name__ == "__main__":
    main()
