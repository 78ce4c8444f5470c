"""DQN on CartPole-v1 and SAC on Pendulum-v1 at RL-Zoo sizes, rlplaybook against
Stable-Baselines3 2.9.2 over seeds: env steps and wall-clock (evaluation included) to the
threshold, and the final evaluation after the whole budget (issue 17 item 4).

    PYTHONPATH=/path/to/frozen/src .venv/bin/python benchmarks/offpolicy_seeds.py \\
        --tasks dqn --seeds 5 [--until HH:MM] [--json benchmarks/results/offpolicy_seeds.json]

Resumable: runs already in the JSON are kept and skipped, so the same command finishes a
partial run. SB3 runs in its own venv, benchmarks/.venv-sb3 (see benchmarks/ppo_parity.py).
Our side imports rlplaybook from wherever the driver's PYTHONPATH points (a frozen worktree
while src/ is being edited); the JSON records that path and its git commit.

Protocol, every run (one process per run, one after another, never two at once; one torch
thread and OMP/OpenBLAS/MKL_NUM_THREADS=1; per seed the three variants run back to back, in
an order rotated by seed):

- Variants. `ours`: our shipped preset as a user gets it (`run.resolve(algo, env)`, only the
  evaluation interval, 10 evaluation episodes, no TensorBoard, no progress bar set).
  `ours_zoo`: RL-Zoo's settings in our names (ZOO[algo]["ours"]; DQN with the zoo's
  constant lr, which the preset's linear decay would otherwise leave in place). `sb3`: SB3
  with RL-Zoo's settings (ZOO[algo]["sb3"]).
- Tasks. dqn: CartPole-v1, threshold 475, budget 50,000 env steps, evaluation every 2,500.
  sac: Pendulum-v1, threshold -200, budget 20,000, evaluation every 1,000.
- The whole budget is trained (no early stop), so the final evaluation (at the budget) is
  part of the result: a run that reaches the threshold and then collapses shows it.
- Evaluation: 10 greedy episodes on 8 envs seeded seed + 1,000,000 + i, re-seeded at every
  evaluation (so every evaluation of a run starts from the same states; the first episode of
  each env starts from the same state in both libraries, the two envs that run a second
  episode are envs 0-1 in ours, 6-7 in SB3's `evaluate_policy`). It evaluates the policy
  after whatever training the evaluation's env step triggers: ours is the Trainer's own
  EvalCallback (`eval_every`), which fires after that step's update; SB3's is a callback
  that runs `evaluate_policy` on a `make_vec_env` eval set in `_on_step` when the step does
  not end a rollout (no training follows it), else at the next `_on_rollout_start` /
  `_on_training_end`, i.e. after `train()`. SB3 is stopped at the budget (its 256-step DQN
  rollouts would otherwise overshoot it to 50,176).
- Clock: `time.perf_counter()` from the start of training (ours: the Trainer's `on_start`,
  before it resets the envs; SB3: `_on_training_start`, after `_setup_learn` reset them) to
  the end of the first evaluation whose mean reaches the threshold, evaluation time included
  (`eval_seconds` is that share); CPU seconds likewise with `time.process_time()`.
  `train_seconds`: to the end of the final evaluation; `run_seconds`: the whole `train` /
  `learn` call (agent build and teardown included for ours).

Summaries per task and variant: seeds reaching the threshold, medians of env steps and
seconds to it (a run that never reaches it counts as budget + one evaluation interval and
its `train_seconds`: censored, flagged), the final evaluation per seed and whether it is >=
the threshold on every seed. Against SB3: the difference of median env steps and the ratio
of median seconds with 95% bootstrap confidence intervals (seeds resampled with replacement
within each variant, 10,000 resamples; benchmarks/ppo_seeds.py's `bootstrap`).
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import subprocess
import sys
import time

HERE = os.path.dirname(os.path.abspath(__file__))
ROOT = os.path.dirname(HERE)
sys.path.insert(0, HERE)
from ppo_seeds import ONE_THREAD, bootstrap, mann_whitney_p  # noqa: E402

OURS_PY = os.path.join(ROOT, ".venv", "bin", "python")
SB3_PY = os.path.join(HERE, ".venv-sb3", "bin", "python")
RESULTS = os.path.join(HERE, "results", "offpolicy_seeds.json")
EVAL_EPISODES = 10
EVAL_ENVS = 8
EVAL_SEED_OFFSET = 1_000_000
VARIANTS = ("ours", "ours_zoo", "sb3")
TASKS = {
    "dqn": {"algo": "dqn", "env": "CartPole-v1", "threshold": 475.0, "budget": 50_000,
            "eval_every": 2_500},
    "sac": {"algo": "sac", "env": "Pendulum-v1", "threshold": -200.0, "budget": 20_000,
            "eval_every": 1_000},
}
# RL-Zoo's settings (rl-baselines3-zoo hyperparams/dqn.yml, sac.yml): SB3's names, and ours for
# the same run. SB3 copies DQN's target every 10 env steps, i.e. once per round of 128 gradient
# steps; our DQN runs plain (double_q off, 1-step) with the zoo's constant lr, which the preset's
# linear decay would otherwise leave in place.
ZOO = {
    "dqn": {
        "sb3": dict(learning_rate=2.3e-3, batch_size=64, buffer_size=100_000, learning_starts=1000,
                    gamma=0.99, target_update_interval=10, train_freq=256, gradient_steps=128,
                    exploration_fraction=0.16, exploration_final_eps=0.04,
                    policy_kwargs=dict(net_arch=[256, 256])),
        "ours": dict(lr=2.3e-3, batch_size=64, buffer_size=100_000, learning_starts=1000, gamma=0.99,
                     target_update_interval=128, tau=1.0, train_freq=256, gradient_steps=128,
                     exploration_fraction=0.16, epsilon_start=1.0, epsilon_end=0.04,
                     hidden_sizes=(256, 256), double_q=False, n_step=1, lr_schedule="constant"),
    },
    "sac": {
        "sb3": dict(learning_rate=1e-3),  # the zoo: everything else at SB3's defaults
        "ours": dict(lr=1e-3, batch_size=256, buffer_size=1_000_000, learning_starts=100, gamma=0.99,
                     tau=0.005, train_freq=1, gradient_steps=1, hidden_sizes=(256, 256),
                     alpha_init=1.0),
    },
}


def zoo_settings(task: str) -> dict:
    algo = TASKS[task]["algo"]
    return {"ours": dict(ZOO[algo]["ours"]), "sb3": dict(ZOO[algo]["sb3"])}


def task_plan(task: str, scale: float) -> dict:
    """The task with its budget scaled (smoke tests only), kept a multiple of the interval."""
    plan = dict(TASKS[task])
    every = plan["eval_every"]
    plan["budget"] = max(every, round(plan["budget"] * scale / every) * every)
    return plan


def jsonable(value):
    if isinstance(value, dict):
        return {k: jsonable(v) for k, v in value.items()}
    if isinstance(value, (list, tuple)):
        return [jsonable(v) for v in value]
    return value


# ---- workers: one run each, one JSON line on stdout --------------------------------------
class Record:
    """Evaluation bookkeeping shared by both workers (clock started by `start`)."""

    def __init__(self, threshold: float):
        self.threshold = threshold
        self.start = self.cpu_start = None
        self.evals, self.eval_seconds, self.hit = [], 0.0, None

    def begin(self):
        self.start, self.cpu_start = time.perf_counter(), time.process_time()

    def add(self, steps: int, mean: float, seconds_in_eval: float):
        now = time.perf_counter()
        self.eval_seconds += seconds_in_eval
        self.evals.append([int(steps), float(mean), now - self.start])
        if mean >= self.threshold and self.hit is None:
            self.hit = {"steps": int(steps), "seconds": now - self.start,
                        "eval_seconds": self.eval_seconds,
                        "cpu_seconds": time.process_time() - self.cpu_start}

    def row(self, budget: int, run_seconds: float, extra: dict) -> dict:
        hit = self.hit or {"steps": None, "seconds": None, "eval_seconds": None, "cpu_seconds": None}
        last = self.evals[-1] if self.evals else [None, None, None]
        return {**hit, "eval_seconds_total": self.eval_seconds,
                "final_steps": last[0], "final": last[1], "train_seconds": last[2],
                "train_cpu_seconds": time.process_time() - self.cpu_start,
                "run_seconds": run_seconds, "budget": budget, "evals": self.evals, **extra}


def worker_ours(task: str, variant: str, seed: int, scale: float) -> dict:
    import subprocess as sp
    import tempfile

    import rlplaybook
    from rlplaybook.experiment import run
    from rlplaybook.experiment.callbacks import Callback

    plan = task_plan(task, scale)
    record = Record(plan["threshold"])

    class Clock(Callback):
        """Starts the clock with training and times every evaluation the Trainer runs."""

        wrapped = False

        def on_start(self, trainer):
            if self.wrapped:  # on_start runs again after a NaN rollback: keep the first clock
                return
            self.wrapped = True
            record.begin()
            evaluate = trainer.evaluate

            def timed(*args, **kwargs):
                t0 = time.perf_counter()
                result = evaluate(*args, **kwargs)
                record.add(trainer.steps, result["eval/return_mean"], time.perf_counter() - t0)
                return result

            trainer.evaluate = timed

    sets = {"tensorboard": False, "progress": "off", "eval_every": plan["eval_every"],
            "eval_episodes": EVAL_EPISODES}
    if variant == "ours_zoo":
        sets.update(zoo_settings(task)["ours"])
    spec = run.resolve(plan["algo"], plan["env"], sets=sets,
                       flags={"seed": seed, "total_steps": plan["budget"]})
    with tempfile.TemporaryDirectory() as tmp:
        t0 = time.perf_counter()
        run.train(spec, os.path.join(tmp, "run"), callbacks=[Clock()], console=False)
        total = time.perf_counter() - t0
    src = os.path.dirname(os.path.dirname(os.path.abspath(rlplaybook.__file__)))
    commit = sp.run(["git", "-C", src, "rev-parse", "HEAD"], capture_output=True, text=True).stdout.strip()
    agent = {k: jsonable(v) for k, v in vars(spec.agent).items()}
    return record.row(plan["budget"], total, {"rlplaybook_src": src, "commit": commit, "settings": agent})


def worker_sb3(task: str, variant: str, seed: int, scale: float) -> dict:
    import stable_baselines3
    import torch
    from stable_baselines3 import DQN, SAC
    from stable_baselines3.common.callbacks import BaseCallback
    from stable_baselines3.common.env_util import make_vec_env
    from stable_baselines3.common.evaluation import evaluate_policy

    torch.set_num_threads(1)
    plan = task_plan(task, scale)
    every, budget = plan["eval_every"], plan["budget"]
    record = Record(plan["threshold"])
    kwargs = zoo_settings(task)["sb3"]
    env = make_vec_env(plan["env"], n_envs=1, seed=seed)
    eval_env = make_vec_env(plan["env"], n_envs=EVAL_ENVS, seed=seed + EVAL_SEED_OFFSET)
    cls = DQN if plan["algo"] == "dqn" else SAC
    model = cls("MlpPolicy", env, seed=seed, device="cpu", verbose=0, **kwargs)

    class Clock(BaseCallback):
        def __init__(self):
            super().__init__()
            self.next, self.pending = every, False

        def _on_training_start(self):
            record.begin()

        def evaluate(self):
            self.pending = False
            t0 = time.perf_counter()
            eval_env.seed(seed + EVAL_SEED_OFFSET)  # the same start states at every evaluation
            mean, _ = evaluate_policy(self.model, eval_env, n_eval_episodes=EVAL_EPISODES,
                                      deterministic=True)
            record.add(self.num_timesteps, mean, time.perf_counter() - t0)

        def _on_step(self) -> bool:
            steps = self.num_timesteps
            if steps >= self.next or steps >= budget:
                while self.next <= steps:
                    self.next += every
                # does train() follow this step? (the rollout's last step; collect_rollouts' locals)
                ends_rollout = self.locals["num_collected_steps"] >= self.locals["train_freq"].frequency
                if ends_rollout:
                    self.pending = True  # evaluated after that train()
                else:
                    self.evaluate()
            return steps < budget or self.pending  # stop at the budget, after any pending train()

        def _on_rollout_start(self):
            if self.pending:
                self.evaluate()

        def _on_training_end(self):
            if self.pending:
                self.evaluate()

    t0 = time.perf_counter()
    model.learn(budget, callback=Clock())
    total = time.perf_counter() - t0
    return record.row(budget, total, {"sb3_version": stable_baselines3.__version__,
                                      "torch_version": torch.__version__,
                                      "steps_trained": int(model.num_timesteps),
                                      "settings": jsonable(kwargs)})


# ---- driver -------------------------------------------------------------------------------
def run_worker(task: str, variant: str, seed: int, scale: float) -> dict:
    env = {**os.environ, **ONE_THREAD}
    if variant == "sb3":
        python = SB3_PY
        env.pop("PYTHONPATH", None)  # our frozen src has no business in SB3's process
    else:
        python = OURS_PY
    cmd = [python, os.path.abspath(__file__), "--worker", variant, "--tasks", task,
           "--seed", str(seed), "--budget-scale", repr(scale)]
    proc = subprocess.run(cmd, capture_output=True, text=True, env=env, cwd=ROOT)
    if proc.returncode != 0:
        raise RuntimeError(f"{task} {variant} seed {seed} failed:\n{proc.stderr[-3000:]}")
    return json.loads(proc.stdout.strip().splitlines()[-1])


def censored(rows: list[dict], key: str, plan: dict) -> list[float]:
    """Per-seed values to the threshold; a run that never reached it counts as budget + one
    interval (steps) or its train_seconds / train_cpu_seconds (the whole run)."""
    fallback = {"steps": lambda r: r["budget"] + plan["eval_every"],
                "seconds": lambda r: r["train_seconds"], "cpu_seconds": lambda r: r["train_cpu_seconds"]}
    return [r[key] if r[key] is not None else fallback[key](r) for r in rows]


def summarise(task_results: dict, plan: dict) -> dict:
    import numpy as np

    med = statistics.median
    runs = task_results["runs"]
    out: dict = {}
    for variant in VARIANTS:
        rows_by_seed = {int(k): v for k, v in runs.get(variant, {}).items()}
        if not rows_by_seed:
            continue
        seeds = sorted(rows_by_seed)
        rows = [rows_by_seed[s] for s in seeds]
        steps, secs = censored(rows, "steps", plan), censored(rows, "seconds", plan)
        finals = [r["final"] for r in rows]
        ms_per_step = [(r["train_seconds"] - r["eval_seconds_total"]) / r["budget"] * 1e3 for r in rows]
        out[variant] = {
            "seeds": seeds, "seeds_run": len(rows),
            "seeds_reaching_threshold": sum(r["steps"] is not None for r in rows),
            "censored_seeds": [s for s, r in zip(seeds, rows) if r["steps"] is None],
            "steps_to_threshold": dict(zip(map(str, seeds), steps)),
            "seconds_to_threshold": dict(zip(map(str, seeds), secs)),
            "median_steps": med(steps), "median_seconds": med(secs),
            "median_cpu_seconds": med(censored(rows, "cpu_seconds", plan)),
            "final_eval": dict(zip(map(str, seeds), finals)),
            "final_min": min(finals),
            "final_ge_threshold_every_seed": all(f >= plan["threshold"] for f in finals),
            # reached the threshold at some evaluation but ended below it
            "late_collapse_seeds": [s for s, r in zip(seeds, rows)
                                    if r["steps"] is not None and r["final"] < plan["threshold"]],
            "median_train_seconds": med(r["train_seconds"] for r in rows),
            "median_ms_per_env_step_excluding_eval": med(ms_per_step),
            "median_eval_share_of_train": med(r["eval_seconds_total"] / r["train_seconds"] for r in rows),
        }
    if "sb3" in out:
        sb3 = [runs["sb3"][str(s)] for s in out["sb3"]["seeds"]]
        ss, ts = censored(sb3, "steps", plan), censored(sb3, "seconds", plan)
        for variant in ("ours", "ours_zoo"):
            if variant not in out:
                continue
            rows = [runs[variant][str(s)] for s in out[variant]["seeds"]]
            so, to = censored(rows, "steps", plan), censored(rows, "seconds", plan)
            out[f"{variant}_vs_sb3"] = {
                "median_seconds_ratio": med(to) / med(ts),
                "median_seconds_ratio_ci95": bootstrap(to, ts, lambda a, b: np.median(a) / np.median(b)),
                "median_steps_difference": med(so) - med(ss),
                "median_steps_difference_ci95": bootstrap(so, ss, lambda a, b: np.median(a) - np.median(b)),
                "median_cpu_seconds_ratio": med(censored(rows, "cpu_seconds", plan))
                / med(censored(sb3, "cpu_seconds", plan)),
                "mann_whitney_steps_p": mann_whitney_p(so, ss),
                "mann_whitney_seconds_p": mann_whitney_p(to, ts),
            }
    return out


def machine() -> dict:
    cpu = "unknown"
    try:
        with open("/proc/cpuinfo") as fh:
            cpu = next((line.split(":", 1)[1].strip() for line in fh if line.startswith("model name")), cpu)
    except OSError:
        pass
    return {"cpu_model": cpu, "cpu_count": os.cpu_count()}


def ours_source() -> dict:
    """Where the ours workers import rlplaybook from, and its commit."""
    code = "import os, rlplaybook; print(os.path.dirname(os.path.dirname(rlplaybook.__file__)))"
    src = subprocess.run([OURS_PY, "-c", code], capture_output=True, text=True, env={**os.environ},
                         cwd=ROOT).stdout.strip()
    git = lambda *a: subprocess.run(["git", "-C", src, *a], capture_output=True, text=True).stdout.strip()  # noqa: E731
    return {"rlplaybook_src": src, "commit": git("rev-parse", "HEAD"),
            "dirty": bool(git("status", "--porcelain", "--", "."))}


def write(results: dict, path: str) -> None:
    os.makedirs(os.path.dirname(os.path.abspath(path)), exist_ok=True)
    with open(path + ".tmp", "w") as fh:
        json.dump(results, fh, indent=2)
        fh.write("\n")
    os.replace(path + ".tmp", path)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--tasks", nargs="+", default=list(TASKS), choices=list(TASKS))
    parser.add_argument("--seeds", type=int, default=5)
    parser.add_argument("--json", default=RESULTS)
    parser.add_argument("--until", help="stop starting new seeds at or after this UTC time (HH:MM)")
    parser.add_argument("--budget-scale", type=float, default=1.0, help=argparse.SUPPRESS)  # smoke tests
    parser.add_argument("--worker", choices=VARIANTS, help=argparse.SUPPRESS)
    parser.add_argument("--seed", type=int, help=argparse.SUPPRESS)
    args = parser.parse_args()
    if args.worker:
        fn = worker_sb3 if args.worker == "sb3" else worker_ours
        print(json.dumps(fn(args.tasks[0], args.worker, args.seed, args.budget_scale)))
        return

    results: dict = {}
    if os.path.exists(args.json):
        with open(args.json) as fh:
            results = json.load(fh)
    results["protocol"] = __doc__.split("Protocol, every run")[1].strip()
    results.update(machine())
    results.setdefault("tasks", {})
    source = ours_source()
    for task in args.tasks:
        plan = task_plan(task, args.budget_scale)
        entry = results["tasks"].setdefault(task, {"runs": {v: {} for v in VARIANTS}})
        if entry.get("budget_scale", args.budget_scale) != args.budget_scale:
            raise SystemExit(f"{args.json} holds {task} runs at budget scale {entry['budget_scale']}, "
                             f"not {args.budget_scale}: use another --json")
        command = (f"PYTHONPATH={source['rlplaybook_src']} .venv/bin/python benchmarks/offpolicy_seeds.py "
                   f"--tasks {task} --seeds {args.seeds}"
                   + (f" --budget-scale {args.budget_scale}" if args.budget_scale != 1.0 else ""))
        entry.update({"plan": plan, "budget_scale": args.budget_scale, "command": command,
                      "settings_zoo": zoo_settings(task), **source})
        utc_start = time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime())
        start = {"start": os.getloadavg(), "end": None, "utc_start": utc_start}
        entry.setdefault("load_average", []).append(start)
        stopped = None
        for seed in range(args.seeds):
            if args.until and time.strftime("%H:%M", time.gmtime()) >= args.until:
                stopped = f"stopped before seed {seed}: past {args.until} UTC"
                print(f"{task}: {stopped}", flush=True)
                break
            order = VARIANTS[seed % 3:] + VARIANTS[:seed % 3]  # rotated, against drifts in load
            for variant in order:
                if str(seed) in entry["runs"][variant]:
                    continue
                row = run_worker(task, variant, seed, args.budget_scale)
                row["load_average_after"] = os.getloadavg()
                entry["runs"][variant][str(seed)] = row
                took = "never" if row["steps"] is None else f"{row['steps']} steps, {row['seconds']:.1f} s"
                print(f"{task} {variant:8s} seed {seed}: threshold {took}; final {row['final']:.1f}; "
                      f"train {row['train_seconds']:.1f} s (eval {row['eval_seconds_total']:.1f} s)",
                      flush=True)
                entry["summary"] = summarise(entry, plan)
                write(results, args.json)
        entry["summary"] = summarise(entry, plan)
        entry["load_average"][-1]["end"] = os.getloadavg()
        entry["load_average"][-1]["utc_end"] = time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime())
        entry["stopped"] = stopped
        write(results, args.json)
        print(json.dumps(entry["summary"], indent=2), flush=True)


if __name__ == "__main__":
    main()
