"""Collection loop against the raw vector env, evaluation time, and where each step's time goes.

Three measurements, one command (`--json` writes benchmarks/results/collection_loop.json):

1. **raw vs loop** steps/s per env and vector backend: the vector env stepping pre-sampled
   actions (nothing else), against our Trainer loop (collector, acting, storage, episode
   bookkeeping, NaN checks) with learning switched off: PPO whose update only empties the
   full rollout buffer, and an off-policy agent (DQN / SAC) before `learning_starts`. The
   ratio loop/raw is the issue's target (>= 0.70). Raw and loop runs are interleaved and
   the best of `--repeats` kept, because the machine is shared and the best run is the one
   least disturbed by other processes. Single-process backends (sync, native) are timed in
   process CPU time, which other processes on a busy machine do not inflate; async, whose
   work happens in its workers, in wall-clock time (so its figures are the noisiest).
2. **evaluation**: seconds for one `Trainer.evaluate()` of 10 CartPole episodes that last
   the full 500 steps (a balancing controller picks the actions, the PPO net still runs its
   greedy forward on every step, so the cost is that of a trained policy), first and later
   calls (the env set is built once per Trainer).
3. **profile**: short real training runs (PPO CartPole, DQN CartPole, SAC Pendulum, with
   their presets) with every category's entry point timed: env step, acting, storage
   (`observe`), update, logging, evaluation; the rest is the loop itself. Per env step, us:
   each category's share of the run's wall-clock time times the run's process CPU time (being
   preempted by another process inflates every category in proportion to its length, so the
   shares stay fair while the wall-clock total does not).

    .venv/bin/python benchmarks/collection_loop.py [--json benchmarks/results/collection_loop.json]
    .venv/bin/python benchmarks/collection_loop.py --only loop --envs CartPole-v1 --backends sync

Run it from a checkout of an older commit (PYTHONPATH=OLD/src) to get the "before" figures.
"""

from __future__ import annotations

import argparse
import json
import platform
import tempfile
import time
from typing import Any

import numpy as np
import torch

N_ENVS = 8
OFF_POLICY = {"CartPole-v1": "dqn", "MountainCar-v0": "dqn", "Pendulum-v1": "sac"}
QUIET = {"tensorboard": False, "progress": "off"}


def backends_of(env_id: str, wanted: list[str]) -> list[str]:
    from rlplaybook.envs import make

    native = make.native_ids() if hasattr(make, "native_ids") else []  # older checkouts: none
    return [b for b in wanted if b != "native" or env_id in native]


def clock(backend: str):
    """Process CPU time where all the work is in this process, else wall-clock time."""
    return time.perf_counter if backend == "async" else time.process_time


def raw_steps_per_s(env_id: str, backend: str, steps: int) -> float:
    from rlplaybook.envs.make import make_vec_env

    envs = make_vec_env(env_id, N_ENVS, vectorization=backend)
    try:
        envs.reset(seed=0)
        envs.action_space.seed(0)
        actions = [envs.action_space.sample() for _ in range(steps // N_ENVS)]
        now = clock(backend)
        t0 = now()
        for a in actions:
            envs.step(a)
        return len(actions) * N_ENVS / (now() - t0)
    finally:
        envs.close()


def loop_steps_per_s(algo: str, env_id: str, backend: str, steps: int) -> float:
    """Trainer.train() over `steps` env steps with the learning taken out."""
    from rlplaybook.experiment import run
    from rlplaybook.experiment.trainer import Trainer

    sets: dict[str, Any] = {**QUIET, "n_envs": N_ENVS, "vectorization": backend, "eval_every": 0}
    if algo != "ppo":
        sets["learning_starts"] = 10 * steps  # acting and storing only: random actions, no updates
        sets["buffer_size"] = max(steps, 1000)
    spec = run.resolve(algo, env_id, sets=sets, flags={"total_steps": steps})
    agent = run.build_agent(spec)
    if algo == "ppo":
        def collect_only():  # the rollout is filled as in training, the gradient steps skipped
            if agent.buffer.full:
                agent.buffer.reset()
            return None

        agent.update = collect_only
    collector = run.make_collector(spec)
    try:
        trainer = Trainer(agent, collector, spec.trainer, env_id)
        now = clock(backend)
        t0 = now()
        trainer.train()
        return steps / (now() - t0)
    finally:
        collector.close()


def raw_vs_loop(envs: list[str], backends: list[str], steps: int, repeats: int) -> list[dict]:
    rows = []
    for env_id in envs:
        for backend in backends_of(env_id, backends):
            n = steps if backend != "async" else steps // 4  # 8 processes on a 2-core machine
            for algo in ("ppo", OFF_POLICY[env_id]):
                raw, loop = [], []
                for _ in range(repeats):
                    raw.append(raw_steps_per_s(env_id, backend, n))
                    loop.append(loop_steps_per_s(algo, env_id, backend, n))
                row = {"env": env_id, "backend": backend, "algo": algo, "n_envs": N_ENVS,
                       "steps": n, "raw_steps_per_s": max(raw), "loop_steps_per_s": max(loop),
                       "ratio": max(loop) / max(raw)}
                rows.append(row)
                print(f"{env_id:15s} {backend:7s} {algo:4s} raw {row['raw_steps_per_s']:9.0f}  "
                      f"loop {row['loop_steps_per_s']:9.0f}  ratio {row['ratio']:.2f}", flush=True)
    return rows


class Balancing:
    """A PPO agent's greedy forward on every step (the cost of a trained policy), with the
    actions of a controller that keeps the pole up for all 500 steps."""

    def __init__(self, agent: Any) -> None:
        self.agent = agent

    def act(self, obs, deterministic: bool = True, **_):
        self.agent.act(obs, deterministic=True)
        return (obs[:, 2] + 0.5 * obs[:, 3] > 0).astype(np.int64)


def evaluation_seconds(calls: int = 3, backend: str | None = None) -> dict:
    from rlplaybook.experiment import run
    from rlplaybook.experiment.trainer import Trainer

    sets = dict(QUIET)
    if backend is not None:
        sets["vectorization"] = backend
    spec = run.resolve("ppo", "CartPole-v1", sets=sets, flags={"total_steps": 1000})
    agent = run.build_agent(spec)
    collector = run.make_collector(spec)
    trainer = Trainer(Balancing(agent), collector, spec.trainer, "CartPole-v1")
    times, result = [], None
    try:
        for _ in range(calls):
            t0 = time.process_time()
            result = trainer.evaluate()
            times.append(time.process_time() - t0)
    finally:
        closer = getattr(trainer, "close_eval_envs", None)  # older checkouts keep none
        if closer is not None:
            closer()
        collector.close()
    return {"episodes": result["eval/episodes"], "return_mean": result["eval/return_mean"],
            "first_call_s": times[0], "later_call_s": min(times[1:]) if calls > 1 else None}


CATEGORIES = ("env", "acting", "storage", "update", "logging", "evaluation")
PROFILE_RUNS = {"ppo CartPole-v1": ("ppo", "CartPole-v1", 20_000),
                "dqn CartPole-v1": ("dqn", "CartPole-v1", 10_000),
                "sac Pendulum-v1": ("sac", "Pendulum-v1", 2_000)}


class Timed:
    """Wraps a callable and adds its wall time to `totals[category]`."""

    def __init__(self, fn, totals: dict[str, float], category: str) -> None:
        self.fn, self.totals, self.category = fn, totals, category

    def __call__(self, *args, **kwargs):
        t0 = time.perf_counter()
        try:
            return self.fn(*args, **kwargs)
        finally:
            self.totals[self.category] += time.perf_counter() - t0


def profile_run(algo: str, env_id: str, steps: int) -> dict:
    """One short training run with its preset (evaluations every `steps // 4` steps), the
    time of each category's entry point, us per env step."""
    from rlplaybook.experiment import run
    from rlplaybook.experiment.callbacks import Periodic

    totals = dict.fromkeys(CATEGORIES, 0.0)
    spec = run.resolve(algo, env_id, sets={**QUIET, "eval_every": 0}, flags={"total_steps": steps})
    holder: dict[str, Any] = {}

    class Instrument(Periodic):  # wraps the live objects once the Trainer has built them
        def on_start(self, trainer):
            super().on_start(trainer)
            if holder:
                return
            envs = trainer.collector.envs
            holder["backend"] = type(envs).__name__
            envs.step = Timed(envs.step, totals, "env")
            agent = trainer.agent
            agent.act = Timed(agent.act, totals, "acting")
            agent.observe = Timed(agent.observe, totals, "storage")
            agent.update = Timed(agent.update, totals, "update")
            trainer.logger.log = Timed(trainer.logger.log, totals, "logging")
            evaluate = trainer.evaluate
            holder["evaluate"] = evaluate

            def timed_evaluate(*a, **k):
                # an evaluation's own acting and env steps are evaluation time, not training's
                saved = dict(totals)
                t0 = time.perf_counter()
                try:
                    return evaluate(*a, **k)
                finally:
                    totals.update(saved)
                    totals["evaluation"] += time.perf_counter() - t0

            trainer.evaluate = timed_evaluate
            holder["t0"], holder["cpu0"] = time.perf_counter(), time.process_time()

        def fire(self, trainer):
            trainer.evaluate()

    with tempfile.TemporaryDirectory() as tmp:
        summary, _ = run.train(spec, tmp + "/run", callbacks=[Instrument(steps // 4)], console=False)
    wall = time.perf_counter() - holder["t0"]
    cpu = time.process_time() - holder["cpu0"]
    # the final evaluation runs after the loop, through the same method
    per_step = {k: 1e6 * cpu * v / wall / steps for k, v in totals.items()}
    per_step["loop"] = 1e6 * cpu / steps - sum(per_step.values())
    per_step["total"] = 1e6 * cpu / steps
    return {"algo": algo, "env": env_id, "steps": steps, "us_per_env_step": per_step,
            "n_envs": spec.trainer.n_envs, "vectorization": holder["backend"],
            "final_eval": summary.get("eval/return_mean")}


def profiles() -> list[dict]:
    rows = []
    for name, (algo, env_id, steps) in PROFILE_RUNS.items():
        row = profile_run(algo, env_id, steps)
        rows.append(row)
        cells = "  ".join(f"{k} {v:7.1f}" for k, v in row["us_per_env_step"].items())
        print(f"{name:16s} us/step: {cells}", flush=True)
    return rows


def markdown(out: dict) -> str:
    """The tables of docs/performance.md from one result file."""
    lines = []
    if "raw_vs_loop" in out:
        lines += ["| env | backend | agent | raw steps/s | loop steps/s | loop / raw |",
                  "|---|---|---|---|---|---|"]
        lines += [f"| {r['env']} | {r['backend']} | {r['algo']} | {r['raw_steps_per_s']:,.0f} | "
                  f"{r['loop_steps_per_s']:,.0f} | {r['ratio']:.2f} |" for r in out["raw_vs_loop"]]
    if "evaluation" in out:
        e = out["evaluation"]
        lines += ["", f"evaluation of {e['episodes']} episodes (return {e['return_mean']:g}): first "
                  f"{e['first_call_s']:.3f} s, later {e['later_call_s']:.3f} s"]
    if "profile" in out:
        cols = (*CATEGORIES, "loop", "total")
        lines += ["", "| run (us per env step) | " + " | ".join(cols) + " |", "|---" * (len(cols) + 1) + "|"]
        lines += [f"| {r['algo']} {r['env']} ({r['vectorization']}, {r['n_envs']} envs) | "
                  + " | ".join(f"{r['us_per_env_step'][c]:.1f}" for c in cols) + " |" for r in out["profile"]]
    return "\n".join(lines)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--envs", nargs="+", default=["CartPole-v1", "Pendulum-v1", "MountainCar-v0"])
    parser.add_argument("--backends", nargs="+", default=["sync", "async", "native"])
    parser.add_argument("--steps", type=int, default=16_000, help="env steps per measurement")
    parser.add_argument("--repeats", type=int, default=3)
    parser.add_argument("--only", choices=["loop", "eval", "profile"], action="append")
    parser.add_argument("--json", help="write the results here")
    args = parser.parse_args()
    torch.set_num_threads(1)
    only = set(args.only or ["loop", "eval", "profile"])
    out: dict[str, Any] = {"machine": f"{platform.processor() or platform.machine()}, "
                                      f"python {platform.python_version()}, torch {torch.__version__}",
                           "n_envs": N_ENVS}
    if "loop" in only:
        out["raw_vs_loop"] = raw_vs_loop(args.envs, args.backends, args.steps, args.repeats)
    if "eval" in only:
        out["evaluation"] = evaluation_seconds()
        print("evaluation:", out["evaluation"], flush=True)
    if "profile" in only:
        out["profile"] = profiles()
    print(markdown(out))
    if args.json:
        with open(args.json, "w") as fh:
            json.dump(out, fh, indent=2)


if __name__ == "__main__":
    main()
