"""Dreamer's DreamerV2/V3 options against its Gaussian default on rlplaybook/PixelReach-v0
(issue 15, item 3): the shipped preset, and the preset with discrete latents (16
categoricals of 16 classes for the preset's 16 Gaussian dimensions; DreamerV2's 32 x 32 is
sized for 200-unit RSSMs and 10^6 updates), and with discrete latents plus symlog two-hot
reward and critic heads and percentile return normalisation (DreamerV3's trio).

    .venv/bin/python benchmarks/dreamer_variants.py                   # every variant, seeds 0-2
    .venv/bin/python benchmarks/dreamer_variants.py --only discrete --seeds 0
    .venv/bin/python benchmarks/dreamer_variants.py --table

Each run: 3,000 env steps, greedy evaluation of 20 episodes every 500 steps on the
evaluator's fixed seeds (evaluation never moves training: the final figure is the preset's),
one torch thread. Results go to benchmarks/results/dreamer_variants.json.
"""

from __future__ import annotations

import argparse
import statistics
import sys
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))
from results_store import ResultsFile, eval_curve, train_to_end  # noqa: E402

ENV = "rlplaybook/PixelReach-v0"
RESULTS = Path(__file__).resolve().parent / "results" / "dreamer_variants.json"
DISCRETE = {"latent": "discrete", "stoch_size": 16, "latent_classes": 16}
VARIANTS = {
    "gaussian": {},
    "discrete": DISCRETE,
    "discrete+two-hot+return-norm": {**DISCRETE, "two_hot": True, "return_norm": True},
}
GOAL = -10.0  # a mean return above this: nearly every episode on the goal (random: about -35)


def run_one(variant: str, seed: int) -> dict:
    sets = {"tensorboard": False, "progress": "off", "eval_every": 500, **VARIANTS[variant]}
    start = time.perf_counter()
    done = train_to_end("dreamer", ENV, sets, {"seed": seed})
    return {"variant": variant, "seed": seed, "final": round(done.summary["eval/return_mean"], 2),
            "success": done.summary.get("eval/success_rate"), "curve": eval_curve(done.rows),
            "wall_s": round(time.perf_counter() - start, 1)}


STORE = ResultsFile(RESULTS, lambda r: (r["variant"], r["seed"]), sort=False)


def table(results: list[dict]) -> str:
    lines = ["| variant | final return, seeds 0 / 1 / 2 | median | success rate | first evaluation >= -10 | "
             "wall s (median) |", "| --- | --- | --- | --- | --- | --- |"]
    for variant in VARIANTS:
        rows = sorted((r for r in results if r["variant"] == variant), key=lambda r: r["seed"])
        if not rows:
            continue
        first = " / ".join(next((f"{s:,}" for s, v in r["curve"] if v >= GOAL), "never") for r in rows)
        finals = " / ".join(f"{r['final']:g}" for r in rows)
        success = " / ".join(f"{r['success']:.2f}" for r in rows)
        median = statistics.median(r["final"] for r in rows)
        lines.append(f"| {variant} | {finals} | {median:g} | {success} | {first} | "
                     f"{statistics.median(r['wall_s'] for r in rows):g} |")
    return "\n".join(lines)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--only", nargs="*", choices=list(VARIANTS), default=list(VARIANTS))
    parser.add_argument("--seeds", nargs="*", type=int, default=[0, 1, 2])
    parser.add_argument("--table", action="store_true")
    args = parser.parse_args()
    results = STORE.load()
    if not args.table:
        for variant in args.only:
            for seed in args.seeds:
                r = run_one(variant, seed)
                results = STORE.upsert([r])
                print(f"{variant} seed {seed}: final {r['final']}, {r['wall_s']} s", file=sys.stderr,
                      flush=True)
    print(table(results))


if __name__ == "__main__":
    main()
