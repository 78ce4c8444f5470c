"""PPO on CartPole-v1, rlplaybook against Stable-Baselines3 2.9.2 over many seeds: env steps and
wall-clock (evaluation included) to an evaluation mean of 475.

    .venv/bin/python benchmarks/ppo_seeds.py [--seeds 80] [--json benchmarks/results/ppo_seeds.json]

Resumable: seeds already in the JSON are kept and skipped, so the same command finishes a
partial run. SB3 runs in its own venv (see benchmarks/ppo_parity.py for how to make it).

Protocol, both sides (one process per run, one after another, never two at once; one torch
thread and OMP/OpenBLAS/MKL_NUM_THREADS=1):

- RL-Zoo's CartPole-v1 PPO settings (our preset presets/ppo/CartPole-v1.yaml; SB3 given the
  same: 8 envs x 32 steps, one 256-sample minibatch x 20 epochs, gamma 0.98, lambda 0.8,
  lr 1e-3 and clip 0.2 linear to 0 over 100k steps, no entropy bonus, vf_coef 0.5, max grad
  norm 0.5), budget 100k env steps.
- Evaluation every 2,048 env steps (8 rollouts): 10 greedy episodes on 8 envs seeded
  seed + 1,000,000 + i at every evaluation (both seed gymnasium's CartPole the same way, so
  the first episode of each env starts from the same state in both libraries; the two
  envs that run a second episode are envs 0-1 in ours, 6-7 in SB3's `evaluate_policy`).
  The policy evaluated at step 2,048 k is the one after the update on the rollout that ends
  there, in both: ours is the Trainer's own
  EvalCallback (`eval_every=2048`, `stop_at_return=475`: a user's run), which fires after
  that step's update; SB3's is a callback's `_on_rollout_start`, i.e. after `train()`, with
  SB3's `evaluate_policy` on a `make_vec_env` of 8 envs. (SB3's stock EvalCallback fires in
  `_on_step`, before the rollout's `train()`, so at 2,048 k steps it would evaluate a policy
  one update behind ours: a protocol bias of 256 env steps in our favour, avoided here.)
- Clock: `time.perf_counter()` from the start of training (ours: the Trainer's `on_start`,
  before it resets the envs; SB3: `_on_training_start`, after `_setup_learn` reset them) to
  the end of the first evaluation whose mean is >= 475, evaluation time included (what a
  user waits for). `eval_seconds` is the evaluation share of it.

The difference of the median env steps (ours - SB3) and the ratio of median wall-clocks get
95% bootstrap confidence intervals (seeds resampled with replacement within each library,
10,000 resamples). A run that never reaches 475 counts as budget + 2,048 steps and its whole
training time (censored, said in the JSON).
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import subprocess
import time

HERE = os.path.dirname(os.path.abspath(__file__))
ROOT = os.path.dirname(HERE)
OURS_PY = os.path.join(ROOT, ".venv", "bin", "python")
SB3_PY = os.path.join(HERE, ".venv-sb3", "bin", "python")
THRESHOLD = 475.0
EVAL_EVERY = 2_048
EVAL_EPISODES = 10
EVAL_ENVS = 8
EVAL_SEED_OFFSET = 1_000_000
BUDGET = 100_000
ZOO = dict(n_envs=8, n_steps=32, batch_size=256, gae_lambda=0.8, gamma=0.98, n_epochs=20,
           ent_coef=0.0, lr=1e-3, clip=0.2)
ONE_THREAD = {"OMP_NUM_THREADS": "1", "OPENBLAS_NUM_THREADS": "1", "MKL_NUM_THREADS": "1"}


# ---- workers: one run each, one JSON line on stdout --------------------------------------
def worker_ours(seed: int) -> dict:
    import tempfile

    from rlplaybook.experiment import run
    from rlplaybook.experiment.callbacks import Callback

    class Clock(Callback):
        """Starts the clock with training and times each evaluation the Trainer runs."""

        def __init__(self):
            self.start, self.eval_seconds, self.evals, self.hit = None, 0.0, [], None

        def on_start(self, trainer):
            self.start, self.cpu_start = time.perf_counter(), time.process_time()
            evaluate = trainer.evaluate

            def timed(*args, **kwargs):
                t0 = time.perf_counter()
                result = evaluate(*args, **kwargs)
                now = time.perf_counter()
                self.eval_seconds += now - t0
                mean = result["eval/return_mean"]
                self.evals.append([trainer.steps, mean, now - self.start])
                if mean >= THRESHOLD and self.hit is None:
                    self.hit = (trainer.steps, now - self.start, self.eval_seconds,
                                time.process_time() - self.cpu_start)
                return result

            trainer.evaluate = timed

    sets = {"tensorboard": False, "progress": "off", "eval_every": EVAL_EVERY,
            "eval_episodes": EVAL_EPISODES, "stop_at_return": THRESHOLD}
    spec = run.resolve("ppo", "CartPole-v1", sets=sets, flags={"seed": seed, "total_steps": BUDGET})
    clock = Clock()
    with tempfile.TemporaryDirectory() as tmp:
        t0 = time.perf_counter()
        run.train(spec, os.path.join(tmp, "run"), callbacks=[clock], console=False)
        total = time.perf_counter() - t0
    return result_row(clock.hit, clock.evals, total, clock.eval_seconds)


def worker_sb3(seed: int) -> dict:
    import torch
    from stable_baselines3 import PPO
    from stable_baselines3.common.callbacks import BaseCallback
    from stable_baselines3.common.env_util import make_vec_env
    from stable_baselines3.common.evaluation import evaluate_policy

    torch.set_num_threads(1)

    def linear(start):
        return lambda progress_remaining: progress_remaining * start

    env = make_vec_env("CartPole-v1", n_envs=ZOO["n_envs"], seed=seed)
    eval_env = make_vec_env("CartPole-v1", n_envs=EVAL_ENVS, seed=seed + EVAL_SEED_OFFSET)
    model = PPO("MlpPolicy", env, n_steps=ZOO["n_steps"], batch_size=ZOO["batch_size"],
                gae_lambda=ZOO["gae_lambda"], gamma=ZOO["gamma"], n_epochs=ZOO["n_epochs"],
                ent_coef=ZOO["ent_coef"], learning_rate=linear(ZOO["lr"]),
                clip_range=linear(ZOO["clip"]), seed=seed, device="cpu", verbose=0)

    class Clock(BaseCallback):
        def __init__(self):
            super().__init__()
            self.start, self.eval_seconds, self.evals, self.hit = None, 0.0, [], None
            self.next, self.stop = EVAL_EVERY, False

        def _on_training_start(self):
            self.start, self.cpu_start = time.perf_counter(), time.process_time()

        def _on_rollout_start(self):  # after the previous rollout's train()
            if self.num_timesteps < self.next:
                return
            while self.next <= self.num_timesteps:
                self.next += EVAL_EVERY
            t0 = time.perf_counter()
            eval_env.seed(seed + EVAL_SEED_OFFSET)  # the same start states at every evaluation
            mean, _ = evaluate_policy(self.model, eval_env, n_eval_episodes=EVAL_EPISODES,
                                      deterministic=True)
            now = time.perf_counter()
            self.eval_seconds += now - t0
            self.evals.append([self.num_timesteps, float(mean), now - self.start])
            if mean >= THRESHOLD and self.hit is None:
                self.hit = (self.num_timesteps, now - self.start, self.eval_seconds,
                            time.process_time() - self.cpu_start)
                self.stop = True

        def _on_step(self) -> bool:
            return not self.stop

    clock = Clock()
    t0 = time.perf_counter()
    model.learn(BUDGET, callback=clock)
    total = time.perf_counter() - t0
    return result_row(clock.hit, clock.evals, total, clock.eval_seconds)


def result_row(hit, evals, total: float, eval_seconds: float) -> dict:
    if hit is None:
        return {"steps": None, "seconds": None, "eval_seconds": eval_seconds, "cpu_seconds": None,
                "run_seconds": total, "evals": evals}
    return {"steps": hit[0], "seconds": hit[1], "eval_seconds": hit[2], "cpu_seconds": hit[3],
            "run_seconds": total, "evals": evals}


# ---- driver -------------------------------------------------------------------------------
def run_worker(lib: str, seed: int) -> dict:
    python = OURS_PY if lib == "ours" else SB3_PY
    env = {**os.environ, **ONE_THREAD}
    proc = subprocess.run([python, os.path.abspath(__file__), "--worker", lib, "--seed", str(seed)],
                          capture_output=True, text=True, env=env, cwd=ROOT)
    if proc.returncode != 0:
        raise RuntimeError(f"{lib} seed {seed} failed:\n{proc.stderr[-3000:]}")
    return json.loads(proc.stdout.strip().splitlines()[-1])


def censored(rows: list[dict], key: str) -> list[float]:
    """Per-seed values; a run that never reached the threshold counts as budget + one
    evaluation interval (steps) or its whole training time (seconds)."""
    fallback = {"steps": BUDGET + EVAL_EVERY}
    return [r[key] if r[key] is not None else fallback.get(key, r["run_seconds"]) for r in rows]
    # (cpu_seconds of a censored run: its wall-clock, an upper bound; none censored so far)


def bootstrap(ours: list[float], sb3: list[float], stat, n: int = 10_000, seed: int = 0):
    import numpy as np

    rng = np.random.default_rng(seed)
    a, b = np.asarray(ours, dtype=float), np.asarray(sb3, dtype=float)
    draws = [stat(rng.choice(a, len(a)), rng.choice(b, len(b))) for _ in range(n)]
    lo, hi = np.percentile(draws, [2.5, 97.5])
    return float(lo), float(hi)


def mann_whitney_p(a: list[float], b: list[float]) -> float | None:
    """Two-sided Mann-Whitney U p-value (scipy), None where scipy is missing."""
    try:
        from scipy.stats import mannwhitneyu
    except ImportError:
        return None
    return float(mannwhitneyu(a, b, alternative="two-sided").pvalue)


def summarise(results: dict, first: int | None = None) -> dict:
    """Medians, means, CIs over every seed run (or over seeds 0 .. first - 1)."""
    import numpy as np

    def rows(lib):
        keys = sorted((k for k in results["runs"][lib] if first is None or int(k) < first), key=int)
        return keys, [results["runs"][lib][k] for k in keys]

    (keys_o, ours), (keys_s, sb3) = rows("ours"), rows("sb3")
    common = sorted(set(keys_o) & set(keys_s), key=int)
    out = {"seeds_ours": len(ours), "seeds_sb3": len(sb3), "seeds_both": len(common)}
    if not ours or not sb3:
        return out
    so, ss = censored(ours, "steps"), censored(sb3, "steps")
    to, ts = censored(ours, "seconds"), censored(sb3, "seconds")
    med = statistics.median
    out.update({
        "reached_ours": sum(r["steps"] is not None for r in ours),
        "reached_sb3": sum(r["steps"] is not None for r in sb3),
        "median_steps_ours": med(so), "median_steps_sb3": med(ss),
        "mean_steps_ours": statistics.fmean(so), "mean_steps_sb3": statistics.fmean(ss),
        "median_steps_difference": med(so) - med(ss),
        "median_steps_difference_ci95": bootstrap(so, ss, lambda a, b: np.median(a) - np.median(b)),
        "median_seconds_ours": med(to), "median_seconds_sb3": med(ts),
        "median_seconds_ratio": med(to) / med(ts),
        "median_seconds_ratio_ci95": bootstrap(to, ts, lambda a, b: np.median(a) / np.median(b)),
        "median_cpu_seconds_ours": med(censored(ours, "cpu_seconds")),
        "median_cpu_seconds_sb3": med(censored(sb3, "cpu_seconds")),
        "median_cpu_seconds_ratio": med(censored(ours, "cpu_seconds")) / med(censored(sb3, "cpu_seconds")),
        "mann_whitney_steps_p": mann_whitney_p(so, ss),
        "quartiles_steps_ours": [float(q) for q in np.percentile(so, [25, 50, 75])],
        "quartiles_steps_sb3": [float(q) for q in np.percentile(ss, [25, 50, 75])],
        "median_eval_share_ours": med([r["eval_seconds"] / r["seconds"] for r in ours if r["seconds"]]),
        "median_eval_share_sb3": med([r["eval_seconds"] / r["seconds"] for r in sb3 if r["seconds"]]),
    })
    return out


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--seeds", type=int, default=80)
    parser.add_argument("--json", default=os.path.join(HERE, "results", "ppo_seeds.json"))
    parser.add_argument("--until", help="stop starting new seeds after this local time (HH:MM)")
    parser.add_argument("--worker", choices=["ours", "sb3"], help=argparse.SUPPRESS)
    parser.add_argument("--seed", type=int, help=argparse.SUPPRESS)
    args = parser.parse_args()
    if args.worker:
        row = (worker_ours if args.worker == "ours" else worker_sb3)(args.seed)
        print(json.dumps(row))
        return
    results = {"protocol": __doc__.split("Protocol, both sides")[1].strip(), "command":
               f"python benchmarks/ppo_seeds.py --seeds {args.seeds}", "runs": {"ours": {}, "sb3": {}}}
    if os.path.exists(args.json):
        with open(args.json) as fh:
            results["runs"] = json.load(fh)["runs"]
    for seed in range(args.seeds):
        if args.until and time.strftime("%H:%M") >= args.until:
            print(f"stopping before seed {seed}: past {args.until}", flush=True)
            break
        for lib in ("ours", "sb3"):
            if str(seed) in results["runs"][lib]:
                continue
            row = run_worker(lib, seed)
            results["runs"][lib][str(seed)] = row
            print(f"{lib:4s} seed {seed:2d}: steps {row['steps']}, seconds "
                  f"{row['seconds'] if row['seconds'] is None else round(row['seconds'], 2)} "
                  f"(eval {row['eval_seconds']:.2f} s)", flush=True)
            results["summary"] = summarise(results)
            results["summary_seeds_0_19"] = summarise(results, 20)
            results["summary_seeds_0_39"] = summarise(results, 40)
            with open(args.json + ".tmp", "w") as fh:
                json.dump(results, fh, indent=2)
            os.replace(args.json + ".tmp", args.json)
    results["summary"] = summarise(results)
    results["summary_seeds_0_19"] = summarise(results, 20)
    results["summary_seeds_0_39"] = summarise(results, 40)
    with open(args.json, "w") as fh:
        json.dump(results, fh, indent=2)
    print(json.dumps(results["summary"], indent=2))


if __name__ == "__main__":
    main()
