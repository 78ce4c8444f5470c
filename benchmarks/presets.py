"""Robustness of the shipped presets: every (algorithm, classic-control env) preset, seeds
0-4, the preset's own budget, judged on the *final* greedy evaluation, next to RL-Zoo's
published return for the same algorithm and env.

    .venv/bin/python benchmarks/presets.py                       # every preset below, 5 seeds
    .venv/bin/python benchmarks/presets.py --only dqn/CartPole-v1 --seeds 0 1 2 3 4 5 6 7
    .venv/bin/python benchmarks/presets.py --table               # the markdown table from the JSON
    .venv/bin/python benchmarks/presets.py --only sac/Pendulum-v1 --set hidden_sizes=256,256 \
        --label 256x256                                          # a variant, its own rows

Each run is `rlplaybook train ALGO --env ENV --seed S` with the preset and nothing else but
`eval_every` (the preset's, or a tenth of the budget) so that the curve is recorded; the
final evaluation is the run's `summary.json`. `--set KEY=VALUE` (parsed as the CLI's `--set`
parses it) runs a variant of the preset, kept under its `--label` beside the preset's rows.
Results go to benchmarks/results/presets.json (one entry per preset, variant and seed: final
return, the evaluation curve, the alerts raised, wall seconds; re-runs replace only their own
entries) and the table to stdout.

RL-Zoo's numbers are from rl-baselines3-zoo's benchmark.md ("Performance of trained agents"):
one trained agent per row, evaluated for ~150k deterministic steps, at the zoo's own budget
(given beside it, as it is not always the preset's).
"""

from __future__ import annotations

import argparse
import statistics
import sys
import time
from concurrent.futures import ProcessPoolExecutor
from importlib import resources
from pathlib import Path

from rlplaybook.core.config import parse_set_args

sys.path.insert(0, str(Path(__file__).resolve().parent))
from results_store import ResultsFile, eval_curve, train_to_end  # noqa: E402

RESULTS = Path(__file__).resolve().parent / "results" / "presets.json"
CLASSIC = ("CartPole-v1", "Acrobot-v1", "MountainCar-v0", "MountainCarContinuous-v0", "Pendulum-v1",
           "LunarLander-v3")
# rl-baselines3-zoo benchmark.md: (mean return, the zoo's budget); LunarLander is -v2 there
RL_ZOO = {
    ("dqn", "CartPole-v1"): (500.0, "50k"), ("dqn", "Acrobot-v1"): (-76.6, "100k"),
    ("dqn", "MountainCar-v0"): (-100.8, "120k"), ("dqn", "LunarLander-v3"): (154.4, "100k"),
    ("ppo", "CartPole-v1"): (500.0, "100k"), ("ppo", "Acrobot-v1"): (-73.5, "1M"),
    ("ppo", "MountainCar-v0"): (-110.4, "1M"), ("ppo", "MountainCarContinuous-v0"): (88.3, "20k"),
    ("ppo", "Pendulum-v1"): (-172.2, "100k"), ("ppo", "LunarLander-v3"): (242.1, "1M"),
    ("a2c", "CartPole-v1"): (500.0, "500k"), ("a2c", "Acrobot-v1"): (-83.4, "500k"),
    ("a2c", "MountainCar-v0"): (-111.3, "1M"), ("a2c", "MountainCarContinuous-v0"): (91.2, "100k"),
    ("a2c", "Pendulum-v1"): (-163.0, "1M"), ("a2c", "LunarLander-v3"): (155.8, "200k"),
    ("sac", "Pendulum-v1"): (-157.0, "20k"), ("sac", "MountainCarContinuous-v0"): (94.7, "50k"),
    ("td3", "Pendulum-v1"): (-151.9, "20k"), ("td3", "MountainCarContinuous-v0"): (93.5, "300k"),
}


def shipped_presets() -> list[tuple[str, str]]:
    """(algo, env id) for every preset file of a classic-control env."""
    root = resources.files("rlplaybook.presets")
    found = []
    for algo_dir in sorted(root.iterdir(), key=lambda p: p.name):
        if not algo_dir.is_dir():
            continue
        for file in sorted(algo_dir.iterdir(), key=lambda p: p.name):
            env = file.name.removesuffix(".yaml").replace("__", "/")
            if file.name.endswith(".yaml") and env in CLASSIC:
                found.append((algo_dir.name, env))
    return found


def run_one(algo: str, env: str, seed: int, sets: dict | None = None, label: str = "") -> dict:
    """One full-budget run of the preset (with `sets` on top); its final evaluation and curve."""
    from rlplaybook.experiment import run

    base = {"tensorboard": False, "progress": "off", **(sets or {})}
    spec = run.resolve(algo, env, sets=base, flags={"seed": seed})
    every = spec.trainer.eval_every or spec.trainer.total_steps // 10
    start = time.perf_counter()
    done = train_to_end(algo, env, {**base, "eval_every": every}, {"seed": seed})
    return {"algo": algo, "env": env, "variant": label, "sets": sets or {}, "seed": seed,
            "budget": done.total_steps, "eval_every": every,
            "final": round(done.summary["eval/return_mean"], 2), "curve": eval_curve(done.rows),
            "alerts": done.summary.get("alerts/by_rule", {}),
            "wall_s": round(time.perf_counter() - start, 1)}


def _key(r: dict) -> tuple:
    return r["algo"], r["env"], r.get("variant", ""), r["seed"]


STORE = ResultsFile(RESULTS, _key)
load_results, save_results = STORE.load, STORE.upsert


def markdown(results: list[dict]) -> str:
    by_preset: dict[tuple[str, str, str], list[dict]] = {}
    for r in results:
        by_preset.setdefault(_key(r)[:3], []).append(r)
    lines = ["| algo | env | budget | final return, seed by seed | median | min | RL-Zoo (its budget) |",
             "| --- | --- | --- | --- | --- | --- | --- |"]
    for (algo, env, variant), rows in sorted(by_preset.items()):
        rows.sort(key=lambda r: r["seed"])
        finals = [r["final"] for r in rows]
        zoo = RL_ZOO.get((algo, env))
        seeds = ", ".join(f"{r['seed']}: {r['final']:g}" for r in rows)
        name = f"{algo} ({variant})" if variant else algo
        lines.append(f"| {name} | {env} | {rows[0]['budget']:,} | {seeds} | {statistics.median(finals):g} | "
                     f"{min(finals):g} | {f'{zoo[0]:g} ({zoo[1]})' if zoo else '-'} |")
    lines += ["", "Evaluation curves (mean of the evaluation episodes at each `eval_every`):", "",
              "| algo | env | seed | curve |", "| --- | --- | --- | --- |"]
    for (algo, env, variant), rows in sorted(by_preset.items()):
        name = f"{algo} ({variant})" if variant else algo
        for r in rows:
            curve = " ".join(f"{v:g}" for _, v in r["curve"])
            lines.append(f"| {name} | {env} | {r['seed']} | every {r['eval_every']:,}: {curve} |")
    return "\n".join(lines)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--only", nargs="*", default=None, help="ALGO/ENV presets (default: all)")
    parser.add_argument("--seeds", nargs="*", type=int, default=[0, 1, 2, 3, 4])
    parser.add_argument("--jobs", type=int, default=2, help="runs in parallel (one torch thread each)")
    parser.add_argument("--set", dest="sets", action="append", default=[], metavar="KEY=VALUE",
                        help="override a preset field (repeatable), as `rlplaybook train --set`")
    parser.add_argument("--label", default=None,
                        help="the variant's name in the table (default: the --set's)")
    parser.add_argument("--table", action="store_true", help="print the table of the saved results only")
    args = parser.parse_args()
    sets = parse_set_args(args.sets)
    label = args.label if args.label is not None else " ".join(args.sets)
    if args.table:
        print(markdown(load_results()))
        return
    presets = shipped_presets()
    if args.only:
        wanted = {tuple(item.split("/", 1)) for item in args.only}
        unknown = wanted - set(presets)
        if unknown:
            raise SystemExit(f"no classic-control preset {sorted(unknown)}; shipped: {presets}")
        presets = [p for p in presets if p in wanted]
    jobs = [(algo, env, seed, sets, label) for algo, env in presets for seed in args.seeds]
    with ProcessPoolExecutor(max_workers=args.jobs) as pool:
        futures = [pool.submit(run_one, *job) for job in jobs]
        for job, future in zip(jobs, futures):
            result = future.result()
            save_results([result])  # each run as it ends: an interrupted sweep keeps what finished
            print(f"{job[:3]} {label}: final {result['final']}, {result['wall_s']} s", flush=True)
    print(markdown(load_results()))


if __name__ == "__main__":
    main()
