"""PPO on CartPole-v1: rlplaybook against Stable-Baselines3, same hyper-parameters, same machine.

Both use RL-Baselines3-Zoo's CartPole-v1 PPO settings (8 envs, n_steps 32, batch 256,
20 epochs, gamma 0.98, GAE lambda 0.8, lr 1e-3 and clip 0.2 both decayed linearly, no
entropy bonus), one torch thread, and the same evaluation protocol: 10 greedy episodes
every 5,000 env steps. The clock counts training only (evaluation time is subtracted for
both), and stops at the first evaluation whose mean reaches 475. Both policies are evaluated
by the same function (rlplaybook's `evaluate`, fixed evaluation seeds), so neither gets
luckier start states.

Also measures collection-only throughput: our Trainer loop with PPO acting and filling
its rollout buffer (no gradient steps) against the raw gymnasium vector env stepping
pre-sampled actions.

    .venv/bin/pip install stable-baselines3        # the `bench` extra
    .venv/bin/python benchmarks/vs_sb3.py --seeds 5 [--budget 100000] [--json out.json]
"""

from __future__ import annotations

import argparse
import json
import statistics
import tempfile
import time

import numpy as np
import torch

THRESHOLD = 475.0
EVAL_EVERY = 5_000
EVAL_EPISODES = 10
ZOO = dict(n_envs=8, n_steps=32, batch_size=256, gae_lambda=0.8, gamma=0.98, n_epochs=20,
           ent_coef=0.0, lr=1e-3, clip=0.2)


def time_to_threshold_ours(seed: int, budget: int) -> dict:
    from rlplaybook.experiment import run
    from rlplaybook.experiment.callbacks import Periodic
    from rlplaybook.experiment.evaluation import eval_seed, evaluate

    class TimedEval(Periodic):
        def __init__(self):
            super().__init__(EVAL_EVERY)
            self.eval_time, self.hit = 0.0, None

        def fire(self, trainer):
            t0 = time.perf_counter()
            result = evaluate(trainer.agent, "CartPole-v1", EVAL_EPISODES, eval_seed(seed))
            self.eval_time += time.perf_counter() - t0
            if result["eval/return_mean"] >= THRESHOLD and self.hit is None:
                self.hit = (trainer.steps, trainer.wall_clock() - self.eval_time)
                trainer.stop_reason = "threshold"

    spec = run.resolve("ppo", "CartPole-v1", sets={"tensorboard": False, "progress": "off"},
                       flags={"seed": seed, "total_steps": budget})
    timed = TimedEval()
    with tempfile.TemporaryDirectory() as tmp:
        run.train(spec, tmp + "/run", callbacks=[timed], console=False)
    return {"steps": timed.hit[0] if timed.hit else None, "seconds": timed.hit[1] if timed.hit else None}


def time_to_threshold_sb3(seed: int, budget: int) -> dict:
    from stable_baselines3 import PPO
    from stable_baselines3.common.callbacks import BaseCallback
    from stable_baselines3.common.env_util import make_vec_env

    from rlplaybook.experiment.evaluation import eval_seed, evaluate

    class Greedy:  # SB3's policy behind our evaluation: same envs, seeds and episodes for both
        def __init__(self, model):
            self.model = model

        def act(self, obs, deterministic=True):
            return self.model.predict(obs, deterministic=True)[0]

    class TimedEval(BaseCallback):
        def __init__(self):
            super().__init__()
            self.eval_time, self.hit, self.start, self.next = 0.0, None, None, EVAL_EVERY

        def _on_training_start(self):
            self.start = time.perf_counter()

        def _on_step(self) -> bool:
            if self.num_timesteps < self.next:
                return True
            self.next += EVAL_EVERY
            t0 = time.perf_counter()
            result = evaluate(Greedy(self.model), "CartPole-v1", EVAL_EPISODES, eval_seed(seed))
            mean = result["eval/return_mean"]
            self.eval_time += time.perf_counter() - t0
            if mean >= THRESHOLD:
                self.hit = (self.num_timesteps, time.perf_counter() - self.start - self.eval_time)
                return False
            return True

    def linear(start):
        return lambda progress_remaining: progress_remaining * start

    env = make_vec_env("CartPole-v1", n_envs=ZOO["n_envs"], seed=seed)
    model = PPO("MlpPolicy", env, n_steps=ZOO["n_steps"], batch_size=ZOO["batch_size"],
                gae_lambda=ZOO["gae_lambda"], gamma=ZOO["gamma"], n_epochs=ZOO["n_epochs"],
                ent_coef=ZOO["ent_coef"], learning_rate=linear(ZOO["lr"]), clip_range=linear(ZOO["clip"]),
                seed=seed, device="cpu", verbose=0)
    timed = TimedEval()
    model.learn(budget, callback=timed)
    return {"steps": timed.hit[0] if timed.hit else None, "seconds": timed.hit[1] if timed.hit else None}


def collection_throughput(steps: int = 100_000) -> dict:
    """Env steps/s: raw SyncVectorEnv with pre-sampled actions vs our loop with PPO acting."""
    from rlplaybook.envs.make import make_vec_env
    from rlplaybook.experiment import run
    from rlplaybook.experiment.trainer import Trainer

    envs = make_vec_env("CartPole-v1", ZOO["n_envs"])
    envs.reset(seed=0)
    actions = np.random.default_rng(0).integers(0, 2, size=(steps // ZOO["n_envs"], ZOO["n_envs"]))
    t0 = time.perf_counter()
    for a in actions:
        envs.step(a)
    raw = steps / (time.perf_counter() - t0)
    envs.close()

    spec = run.resolve("ppo", "CartPole-v1", sets={"tensorboard": False, "progress": "off"},
                       flags={"total_steps": steps})
    agent = run.build_agent(spec)

    def collect_only():  # fill the buffer, skip the gradient steps
        if agent.buffer.full:
            agent.buffer.reset()
        return None

    agent.update = collect_only
    envs = make_vec_env("CartPole-v1", ZOO["n_envs"])
    trainer = Trainer(agent, envs, spec.trainer, "CartPole-v1")
    t0 = time.perf_counter()
    trainer.train()
    ours = steps / (time.perf_counter() - t0)
    envs.close()
    return {"raw_vec_env_steps_per_s": raw, "our_collection_steps_per_s": ours, "ratio": ours / raw}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--seeds", type=int, default=5)
    parser.add_argument("--budget", type=int, default=100_000)
    parser.add_argument("--json", help="write the raw results here")
    parser.add_argument("--skip-sb3", action="store_true")
    args = parser.parse_args()
    torch.set_num_threads(1)

    results = {"ours": [], "sb3": []}
    for seed in range(args.seeds):
        results["ours"].append(time_to_threshold_ours(seed, args.budget))
        print("rlplaybook seed", seed, results["ours"][-1], flush=True)
        if not args.skip_sb3:
            results["sb3"].append(time_to_threshold_sb3(seed, args.budget))
            print("sb3        seed", seed, results["sb3"][-1], flush=True)
    results["collection"] = collection_throughput()

    def med(rows, key):
        vals = [r[key] for r in rows if r[key] is not None]
        return statistics.median(vals) if vals else None

    print("\n| library | seeds reaching 475 | median env steps | median seconds |")
    print("|---|---|---|---|")
    for name in ("ours", "sb3"):
        rows = results[name]
        if rows:
            hits = sum(r["steps"] is not None for r in rows)
            print(f"| {name} | {hits}/{len(rows)} | {med(rows, 'steps')} | {med(rows, 'seconds'):.1f} |")
    if results["sb3"] and med(results["sb3"], "seconds"):
        ratio = med(results["ours"], "seconds") / med(results["sb3"], "seconds")
        results["wall_clock_ratio"] = ratio
        print(f"\nwall-clock ratio ours/SB3: {ratio:.2f}")
    c = results["collection"]
    print(f"collection: raw {c['raw_vec_env_steps_per_s']:.0f} steps/s, ours "
          f"{c['our_collection_steps_per_s']:.0f} steps/s ({100 * c['ratio']:.0f}%)")
    if args.json:
        with open(args.json, "w") as fh:
            json.dump(results, fh, indent=2)


if __name__ == "__main__":
    main()
