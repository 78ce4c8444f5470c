"""Collection speed of Ray env runners: PPO acting on CartPole-v1 with 1, 2 and N workers.

Each worker steps E envs for n_steps per iteration with the broadcast weights (what
`distributed.rollouts.DistributedPPO` does before each update); we time collection only
(weights put, runner rollouts with GAE, results back), after one warm-up iteration. The
baseline is the same acting loop in this process (no Ray). Results go to
benchmarks/results/ray_rollouts.json.

    .venv/bin/python benchmarks/ray_rollouts.py [--workers 1 2 4] [--envs 8] [--n-steps 256]
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import time

from rlplaybook.distributed.rollouts import EnvRunner
from rlplaybook.experiment.run import resolve
from rlplaybook.experiment.sweep import ray_init


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--workers", type=int, nargs="+", default=[1, 2, os.cpu_count() or 2])
    ap.add_argument("--envs", type=int, default=8, help="envs per worker")
    ap.add_argument("--n-steps", type=int, default=256)
    ap.add_argument("--iterations", type=int, default=3)
    ap.add_argument("--out", default=os.path.join(os.path.dirname(__file__), "results", "ray_rollouts.json"))
    args = ap.parse_args()

    spec = resolve("ppo", "CartPole-v1", sets={"n_steps": args.n_steps, "tensorboard": False})
    config = spec.to_dict()
    steps_per_worker = args.envs * args.n_steps

    local = EnvRunner(config, 0, args.envs)
    weights = {k: v for k, v in local.agent.net.state_dict().items() if hasattr(v, "detach")}
    local.collect(weights, 0)
    start = time.perf_counter()
    for _ in range(args.iterations):
        local.collect(weights, 0)
    local_fps = args.iterations * steps_per_worker / (time.perf_counter() - start)
    local.close()
    print(f"in-process, {args.envs} envs: {local_fps:.0f} env steps/s")

    ray = ray_init(None, num_cpus=max(args.workers))
    remote = ray.remote(num_cpus=1)(EnvRunner)
    rows = []
    for w in args.workers:
        runners = [remote.remote(config, i, args.envs) for i in range(w)]
        ref = ray.put(weights)
        ray.get([r.collect.remote(ref, 0) for r in runners])  # warm-up: actor start, first acts
        start = time.perf_counter()
        for _ in range(args.iterations):
            ref = ray.put(weights)
            ray.get([r.collect.remote(ref, 0) for r in runners])
        fps = args.iterations * w * steps_per_worker / (time.perf_counter() - start)
        rows.append({"workers": w, "envs_per_worker": args.envs, "env_steps_per_s": round(fps, 1)})
        print(f"ray, {w} worker(s) x {args.envs} envs: {fps:.0f} env steps/s")
        for r in runners:
            ray.kill(r)
    base = rows[0]["env_steps_per_s"]
    for row in rows:
        row["speedup_vs_1_worker"] = round(row["env_steps_per_s"] / base, 2)
    result = {"env": "CartPole-v1", "algo": "ppo", "n_steps": args.n_steps, "iterations": args.iterations,
              "in_process_env_steps_per_s": round(local_fps, 1), "ray": rows,
              "cpus": os.cpu_count(), "machine": platform.machine(), "python": platform.python_version(),
              "ray_version": ray.__version__}
    os.makedirs(os.path.dirname(args.out), exist_ok=True)
    with open(args.out, "w") as fh:
        json.dump(result, fh, indent=2)
    print(json.dumps(result, indent=2))
    ray.shutdown()


if __name__ == "__main__":
    main()
