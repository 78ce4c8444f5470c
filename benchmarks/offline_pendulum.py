"""The standard offline family for Pendulum-v1, built from SAC (the D4RL recipe, scaled to
Pendulum), then BC / TD3+BC / IQL / CQL / naive offline SAC (CQL with cql_alpha=0) on it.

    .venv/bin/python benchmarks/offline_pendulum.py datasets   # pendulum/*-v0 under MINARI_DATASETS_PATH
    .venv/bin/python benchmarks/offline_pendulum.py train --datasets medium medium-replay --seeds 0 1 2

datasets, each EPISODES episodes:
- random:        uniformly random actions;
- expert:        SAC's Pendulum-v1 preset trained to the end (20k env steps), greedy;
- medium:        the same run's checkpoint at MEDIUM_STEP env steps (partially trained), greedy;
- medium-replay: what that run's policy did while learning up to MEDIUM_STEP: each step
                 checkpoint before it, with the training noise stood in for by Gaussian noise
                 0.2 (an approximation until `record_replay` saves the replay itself);
- medium-expert: medium + expert.
The same steps from the shell (random, medium, expert):
    rlplaybook train sac --env Pendulum-v1 --run-dir runs/pendulum-sac \
        --set checkpoint_every=1000 --set keep_checkpoints=20
    rlplaybook collect random --env Pendulum-v1 --episodes 50 --out pendulum/random-v0
    rlplaybook collect runs/pendulum-sac --episodes 50 --out pendulum/medium-v0 \
        --checkpoint runs/pendulum-sac/checkpoints/step_000000002000.pt
    rlplaybook collect runs/pendulum-sac --episodes 50 --out pendulum/expert-v0
train: each algorithm's defaults (the papers') with the 64x64 networks of our SAC preset,
STEPS gradient steps, final greedy evaluation over 10 episodes; results merge into
benchmarks/results/offline_pendulum.json.
"""

from __future__ import annotations

import argparse
import json
import os
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parent
RESULTS = ROOT / "results" / "offline_pendulum.json"
RUN = ROOT.parent / "runs" / "offline-pendulum-sac"
EPISODES, MEDIUM_STEP, STEPS = 50, 2_000, 20_000
ALGOS = {"bc": {}, "td3bc": {}, "iql": {}, "cql": {}, "sac-offline": {"cql_alpha": 0.0}}


def build_datasets() -> None:
    from rlplaybook.experiment import run
    from rlplaybook.experiment.checkpoint import checkpoint_files
    from rlplaybook.offline.collect import collect, merge_datasets
    from rlplaybook.offline.datasets import local_dataset_ids

    if not (RUN / "summary.json").exists():
        spec = run.resolve(
            "sac",
            "Pendulum-v1",
            sets={"checkpoint_every": 1000, "keep_checkpoints": 20, "tensorboard": False},
            flags={"seed": 0},
        )
        run.train(spec, str(RUN), overwrite=True, console=False)
    steps = {int(Path(p).stem.split("_")[1]): p for p in checkpoint_files(str(RUN / "checkpoints"))}
    have = set(local_dataset_ids())

    def make(name, **kwargs):
        if f"pendulum/{name}-v0" not in have:
            print(collect(out=f"pendulum/{name}-v0", **kwargs))

    make("random", source="random", env_id="Pendulum-v1", episodes=EPISODES)
    make("expert", source=str(RUN), episodes=EPISODES, seed=10_000)
    make("medium", source=str(RUN), checkpoint=steps[MEDIUM_STEP], episodes=EPISODES, seed=20_000)
    early = [s for s in sorted(steps) if s <= MEDIUM_STEP]
    parts = []
    for i, step in enumerate(early):
        name = f"medium-replay-part{step}"
        make(
            name,
            source=str(RUN),
            checkpoint=steps[step],
            episodes=EPISODES // len(early),
            noise=0.2,
            seed=30_000 + 1000 * i,
        )
        parts.append(f"pendulum/{name}-v0")
    if "pendulum/medium-replay-v0" not in have:
        print(merge_datasets(parts, "pendulum/medium-replay-v0"))
    if "pendulum/medium-expert-v0" not in have:
        print(merge_datasets(["pendulum/medium-v0", "pendulum/expert-v0"], "pendulum/medium-expert-v0"))


def train(datasets: list[str], seeds: list[int], algos: list[str], steps: int = STEPS) -> None:
    from rlplaybook.experiment import run

    results = json.loads(RESULTS.read_text()) if RESULTS.exists() else {}
    for name in datasets:
        for label in algos:
            algo = "cql" if label == "sac-offline" else label
            for seed in seeds:
                sets = {
                    "dataset": f"pendulum/{name}-v0",
                    "hidden_sizes": (64, 64),
                    "tensorboard": False,
                    "progress": "off",
                    "eval_every": 0,
                    **ALGOS[label],
                }
                spec = run.resolve(algo, None, sets=sets, flags={"seed": seed, "total_steps": steps})
                start = time.perf_counter()
                with tempfile.TemporaryDirectory() as root:
                    summary, _ = run.train(spec, os.path.join(root, "run"), console=False)
                entry = {
                    "return": summary["eval/return_mean"],
                    "dataset_return": summary["offline/dataset_return_mean"],
                    "steps": steps, "seconds_per_10k": (time.perf_counter() - start) / steps * 10_000,
                }
                results.setdefault(name, {}).setdefault(label, {})[str(seed)] = entry
                print(name, label, seed, entry, flush=True)
                RESULTS.parent.mkdir(exist_ok=True)
                RESULTS.write_text(json.dumps(results, indent=2) + "\n")


def main() -> None:
    parser = argparse.ArgumentParser(
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    parser.add_argument("what", choices=["datasets", "train"])
    parser.add_argument("--datasets", nargs="+", default=["medium", "medium-replay"])
    parser.add_argument("--seeds", nargs="+", type=int, default=[0, 1, 2])
    parser.add_argument("--algos", nargs="+", default=list(ALGOS))
    parser.add_argument("--steps", type=int, default=STEPS, help=f"gradient steps per run (default {STEPS})")
    args = parser.parse_args()
    if args.what == "datasets":
        build_datasets()
    else:
        train(args.datasets, args.seeds, args.algos, args.steps)


if __name__ == "__main__":
    main()
