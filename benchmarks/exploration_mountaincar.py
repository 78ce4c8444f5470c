"""Exploration on the classic sparse task (issue 19, deliverable 3): MountainCar-v0, reward -1
a step, 200-step limit. PPO with and without RND, DQN with and without SimHash, each pair at
the same settings, seeds and budget; judged on the final greedy evaluation (>= -190 means the
greedy policy reaches the flag within the limit), seeds 0-4.

    .venv/bin/python benchmarks/exploration_mountaincar.py              # every arm, seeds 0-4
    .venv/bin/python benchmarks/exploration_mountaincar.py --only ppo+rnd --seeds 0 1 2
    .venv/bin/python benchmarks/exploration_mountaincar.py --table

PPO: RL-Zoo's MountainCar-v0 PPO settings (16 envs x 16 steps, 4 epochs of batch 64, GAE
0.98, no entropy bonus, normalised observations) at 300k of the zoo's 1M steps. RND as
Burda et al. run it with PPO: a second value head for the non-episodic intrinsic return
(gamma_int 0.99), A = 2 A_ext + A_int, the bonus normalised by its running std and beta
annealed 1 -> 0 over the run so the final policy serves the extrinsic task; the predictor
trains slowly (lr 1e-4, one step of 128 every 128 env steps): on a 2-D state a fast
predictor fits the whole box and the bonus vanishes. DQN: the shipped MountainCar preset
(RL-Zoo's settings, 120k steps) with the cookbook's SimHash row (32 bits over the
range-scaled box, beta 0.1 -> 0). The DQN pair are robustness-table runs
(benchmarks/presets.py: the preset, and the preset with `--set` the SimHash fields under the
label "+simhash, cookbook"); `--only dqn dqn+simhash` runs them through presets.py's
`run_one` and stores them there. PPO results go to benchmarks/results/exploration_mountaincar.json.
"""

from __future__ import annotations

import argparse
import statistics
import sys
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent))
from presets import load_results, run_one, save_results  # noqa: E402  (the same run and record)
from results_store import ResultsFile  # noqa: E402

RESULTS = Path(__file__).resolve().parent / "results" / "exploration_mountaincar.json"
STORE = ResultsFile(RESULTS, lambda r: (r["arm"], r["seed"]))  # the PPO arms' runs
ENV = "MountainCar-v0"
PPO = {"total_steps": 300_000, "n_envs": 16, "n_steps": 16, "batch_size": 64, "n_epochs": 4, "gamma": 0.99,
       "gae_lambda": 0.98, "ent_coef": 0.0, "normalize_obs": True, "eval_every": 30_000}
RND = {"bonus": "rnd", "bonus_beta": 1.0, "bonus_beta_final": 0.0, "int_value_head": True, "gamma_int": 0.99,
       "ext_adv_coef": 2.0, "int_adv_coef": 1.0, "bonus_lr": 1e-4, "bonus_gradient_steps": 1}
SIMHASH = {"bonus": "simhash", "simhash_bits": 32, "bonus_beta": 0.1, "bonus_beta_final": 0.0,
           "bonus_clip": 1.0}
ARMS = {  # name -> (algo, fields on top of the algorithm's preset for MountainCar-v0, if any)
    "ppo": ("ppo", PPO),
    "ppo+rnd": ("ppo", {**PPO, **RND}),
    "dqn": ("dqn", {}),
    "dqn+simhash": ("dqn", SIMHASH),
}
PRESET_LABEL = {"dqn": "", "dqn+simhash": "+simhash, cookbook"}  # the DQN arms' presets.json variant


def all_results() -> list[dict]:
    """This benchmark's PPO runs and the DQN arms' runs from the robustness table's JSON."""
    ours = STORE.load()
    label_arm = {label: arm for arm, label in PRESET_LABEL.items()}
    dqn = [{"arm": label_arm[r.get("variant", "")], **r} for r in load_results()
           if (r["algo"], r["env"]) == ("dqn", ENV) and r.get("variant", "") in label_arm]
    return ours + dqn
FLAG = -190.0


def table(results: list[dict]) -> str:
    lines = ["| arm | budget | final greedy return, seed by seed | median | min | seeds >= -190 | "
             "first evaluation >= -190, seed by seed |",
             "| --- | --- | --- | --- | --- | --- | --- |"]
    for arm in ARMS:
        rows = sorted((r for r in results if r["arm"] == arm), key=lambda r: r["seed"])
        if not rows:
            continue
        finals = [r["final"] for r in rows]
        seeds = ", ".join(f"{r['seed']}: {r['final']:g}" for r in rows)
        hits = sum(f >= FLAG for f in finals)
        first = ", ".join(next((f"{step // 1000}k" for step, v in r["curve"] if v >= FLAG), "never")
                          for r in rows)
        lines.append(f"| {arm} | {rows[0]['budget']:,} | {seeds} | {statistics.median(finals):g} | "
                     f"{min(finals):g} | {hits} of {len(rows)} | {first} |")
    lines += ["", "| arm | seed | evaluation curve |", "| --- | --- | --- |"]
    for arm in ARMS:
        for r in sorted((r for r in results if r["arm"] == arm), key=lambda r: r["seed"]):
            lines.append(f"| {arm} | {r['seed']} | every {r['eval_every']:,}: "
                         f"{' '.join(f'{v:g}' for _, v in r['curve'])} |")
    return "\n".join(lines)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--only", nargs="*", choices=list(ARMS), default=list(ARMS))
    parser.add_argument("--seeds", nargs="*", type=int, default=[0, 1, 2, 3, 4])
    parser.add_argument("--table", action="store_true", help="print the table of the saved results only")
    args = parser.parse_args()
    if not args.table:
        for arm in args.only:
            algo, fields = ARMS[arm]
            for seed in args.seeds:
                if arm in PRESET_LABEL:
                    r = run_one(algo, ENV, seed, fields, PRESET_LABEL[arm])
                    save_results([r])
                else:
                    r = {"arm": arm, **run_one(algo, ENV, seed, fields, arm)}
                    STORE.upsert([r])
                print(f"{arm} seed {seed}: final {r['final']}, {r['wall_s']} s", file=sys.stderr, flush=True)
    print(table(all_results()))


if __name__ == "__main__":
    main()
