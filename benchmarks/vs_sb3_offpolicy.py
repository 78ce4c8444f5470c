"""DQN on CartPole-v1 and SAC on Pendulum-v1: rlplaybook against Stable-Baselines3.

Both libraries run RL-Baselines3-Zoo's hyper-parameters (below), one torch thread, on the
same machine, and are judged by one protocol: 10 greedy episodes of rlplaybook's evaluator
(same start states for both) every EVAL_EVERY env steps; the clock counts training only
(evaluation time is subtracted for both) and stops at the first evaluation whose mean
reaches the threshold (475; -200). Our DQN runs with double_q=false, as SB3's DQN is plain.

Also measured: gradient updates per second of SAC and DQN on a filled replay (the zoo's
256x256 networks and batch, and 64x64 ones), replay sampling throughput at batch 256 (ours uniform and
prioritized, SB3's uniform; SB3 has no prioritized replay), and one Adam step
(torch.optim.Adam foreach / fused against our FlatAdam).

    .venv/bin/pip install stable-baselines3        # the `bench` extra
    .venv/bin/python benchmarks/vs_sb3_offpolicy.py --seeds 2 [--algos dqn sac] [--json out.json]
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import tempfile
import time
from pathlib import Path

import numpy as np
import torch

RESULTS = Path(__file__).resolve().parent / "results" / "vs_sb3_offpolicy.json"
EVAL_EPISODES = 10

# rl-baselines3-zoo hyperparams/dqn.yml and sac.yml
TASKS = {
    "dqn": {
        "env": "CartPole-v1", "threshold": 475.0, "budget": 50_000, "eval_every": 2_500,
        "sb3": dict(learning_rate=2.3e-3, batch_size=64, buffer_size=100_000, learning_starts=1000,
                    gamma=0.99, target_update_interval=10, train_freq=256, gradient_steps=128,
                    exploration_fraction=0.16, exploration_final_eps=0.04,
                    policy_kwargs=dict(net_arch=[256, 256])),
        # SB3 copies the target every 10 env steps, i.e. once per round of 128 gradient steps
        "ours": dict(lr=2.3e-3, batch_size=64, buffer_size=100_000, learning_starts=1000, gamma=0.99,
                     target_update_interval=128, tau=1.0, train_freq=256, gradient_steps=128,
                     exploration_fraction=0.16, epsilon_start=1.0, epsilon_end=0.04,
                     hidden_sizes=(256, 256), double_q=False, n_step=1),
    },
    "sac": {
        "env": "Pendulum-v1", "threshold": -200.0, "budget": 20_000, "eval_every": 1_000,
        "sb3": dict(learning_rate=1e-3),  # zoo: everything else at SB3's defaults
        "ours": dict(lr=1e-3, batch_size=256, buffer_size=1_000_000, learning_starts=100, gamma=0.99,
                     tau=0.005, train_freq=1, gradient_steps=1, hidden_sizes=(256, 256),
                     alpha_init=1.0),
    },
}


class SB3Actor:
    """rlplaybook's evaluator calls act(obs, deterministic); SB3 models predict."""

    def __init__(self, model):
        self.model = model

    def act(self, obs, deterministic=True):
        return self.model.predict(obs, deterministic=deterministic)[0]


def time_to_threshold_ours(algo: str, seed: int) -> dict:
    from rlplaybook.experiment import run
    from rlplaybook.experiment.callbacks import Periodic
    from rlplaybook.experiment.evaluation import eval_seed, evaluate

    task = TASKS[algo]

    class TimedEval(Periodic):
        def __init__(self):
            super().__init__(task["eval_every"])
            self.eval_time, self.hit = 0.0, None

        def fire(self, trainer):
            t0 = time.perf_counter()
            result = evaluate(trainer.agent, task["env"], EVAL_EPISODES, eval_seed(seed))
            self.eval_time += time.perf_counter() - t0
            if result["eval/return_mean"] >= task["threshold"] and self.hit is None:
                self.hit = (trainer.steps, trainer.wall_clock() - self.eval_time)
                trainer.stop_reason = "threshold"

    sets = {"tensorboard": False, "progress": "off", "log_every": 10_000, **task["ours"]}
    spec = run.resolve(algo, task["env"], sets=sets, flags={"seed": seed, "total_steps": task["budget"]})
    timed = TimedEval()
    with tempfile.TemporaryDirectory() as tmp:
        run.train(spec, tmp + "/run", callbacks=[timed], console=False)
    return {"steps": timed.hit[0] if timed.hit else None, "seconds": timed.hit[1] if timed.hit else None}


def time_to_threshold_sb3(algo: str, seed: int) -> dict:
    from stable_baselines3 import DQN, SAC
    from stable_baselines3.common.callbacks import BaseCallback

    from rlplaybook.experiment.evaluation import eval_seed, evaluate

    task = TASKS[algo]

    class TimedEval(BaseCallback):
        def __init__(self):
            super().__init__()
            self.eval_time, self.hit, self.start, self.next = 0.0, None, None, task["eval_every"]

        def _on_training_start(self):
            self.start = time.perf_counter()

        def _on_step(self) -> bool:
            if self.num_timesteps < self.next:
                return True
            self.next += task["eval_every"]
            t0 = time.perf_counter()
            result = evaluate(SB3Actor(self.model), task["env"], EVAL_EPISODES, eval_seed(seed))
            self.eval_time += time.perf_counter() - t0
            if result["eval/return_mean"] >= task["threshold"]:
                self.hit = (self.num_timesteps, time.perf_counter() - self.start - self.eval_time)
                return False
            return True

    cls = DQN if algo == "dqn" else SAC
    model = cls("MlpPolicy", task["env"], seed=seed, device="cpu", verbose=0, **task["sb3"])
    timed = TimedEval()
    model.learn(task["budget"], callback=timed)
    return {"steps": timed.hit[0] if timed.hit else None, "seconds": timed.hit[1] if timed.hit else None}


# ---- micro-benchmarks --------------------------------------------------------------------
def pendulum_transitions(n: int, seed: int = 0):
    import gymnasium as gym

    env = gym.make("Pendulum-v1")
    obs, _ = env.reset(seed=seed)
    rng = np.random.default_rng(seed)
    rows = []
    for _ in range(n):
        action = rng.uniform(-2, 2, size=(1,)).astype(np.float32)
        nxt, reward, term, trunc, _ = env.step(action)
        rows.append((obs, action, reward, nxt, term, trunc))
        obs = env.reset()[0] if term or trunc else nxt
    return rows


def cartpole_transitions(n: int, seed: int = 0):
    import gymnasium as gym

    env = gym.make("CartPole-v1")
    obs, _ = env.reset(seed=seed)
    rng = np.random.default_rng(seed)
    rows = []
    for _ in range(n):
        action = int(rng.integers(2))
        nxt, reward, term, trunc, _ = env.step(action)
        rows.append((obs, np.array(action), reward, nxt, term, trunc))
        obs = env.reset()[0] if term or trunc else nxt
    return rows


def updates_per_second(algo: str, hidden: tuple[int, int], batch_size: int, n_updates: int = 300) -> dict:
    """Gradient steps per second on a filled replay (10k transitions), both libraries with the
    task's zoo settings except the network widths and batch size given."""
    from stable_baselines3 import DQN as SB3DQN
    from stable_baselines3 import SAC as SB3SAC

    from rlplaybook.experiment import run

    task = TASKS[algo]
    rows = pendulum_transitions(10_000) if algo == "sac" else cartpole_transitions(10_000)
    ours_sets = {**task["ours"], "hidden_sizes": hidden, "batch_size": batch_size, "tensorboard": False}
    spec = run.resolve(algo, task["env"], sets=ours_sets, flags={"seed": 0})
    agent = run.build_agent(spec)
    for obs, action, reward, nxt, term, trunc in rows:
        agent.buffer.add(obs[None], agent.stored_action(np.asarray(action)[None]), np.array([reward]),
                         nxt[None], np.array([term]), np.array([trunc]))

    def ours():
        for _ in range(n_updates):
            agent.gradient_steps += 1
            agent.learn(agent.buffer.sample(batch_size), record=False)

    sb3_kwargs = {**task["sb3"], "batch_size": batch_size, "policy_kwargs": dict(net_arch=list(hidden))}
    cls = SB3SAC if algo == "sac" else SB3DQN
    model = cls("MlpPolicy", task["env"], seed=0, device="cpu", verbose=0, **sb3_kwargs)
    for obs, action, reward, nxt, term, trunc in rows:
        # SB3 stores SAC actions in [-1, 1] (Pendulum's bound is 2), DQN's as [1, 1] ints
        stored = (np.asarray(action, np.float32) / 2.0)[None] if algo == "sac" else np.array([[action]])
        model.replay_buffer.add(obs[None], nxt[None], stored, np.array([reward]), np.array([term]),
                                [{"TimeLimit.truncated": trunc}])
    model._setup_learn(1, None)

    def sb3():
        model.train(gradient_steps=n_updates, batch_size=batch_size)

    out = {}
    for name, fn in (("ours", ours), ("sb3", sb3)):
        fn()  # warm-up
        start = time.perf_counter()
        fn()
        out[name] = n_updates / (time.perf_counter() - start)
    return out


def sampling_throughput(batch_size: int = 256, n_samples: int = 2_000) -> dict:
    from gymnasium import spaces
    from stable_baselines3.common.buffers import ReplayBuffer as SB3Buffer

    from rlplaybook.buffers.prioritized import PrioritizedReplayBuffer
    from rlplaybook.buffers.replay import ReplayBuffer

    rows = pendulum_transitions(100_000)
    obs_space = spaces.Box(-np.inf, np.inf, (3,), np.float32)
    act_space = spaces.Box(-2, 2, (1,), np.float32)
    uniform = ReplayBuffer(100_000, 1, obs_space, act_space)
    prioritized = PrioritizedReplayBuffer(100_000, 1, obs_space, act_space)
    sb3 = SB3Buffer(100_000, obs_space, act_space, device="cpu", handle_timeout_termination=True)
    for obs, action, reward, nxt, term, trunc in rows:
        args = (obs[None], action[None], np.array([reward]), nxt[None], np.array([term]), np.array([trunc]))
        uniform.add(*args)
        prioritized.add(*args)
        sb3.add(obs[None], nxt[None], action[None], np.array([reward]), np.array([term]),
                [{"TimeLimit.truncated": trunc}])
    prioritized.update_priorities(np.arange(100_000), np.random.default_rng(0).exponential(size=100_000))

    def ours_prioritized():
        for _ in range(n_samples):
            batch = prioritized.sample(batch_size, beta=0.4)
            prioritized.update_priorities(batch.slots, batch.rewards.numpy())

    cases = {
        "ours_uniform": lambda: [uniform.sample(batch_size) for _ in range(n_samples)],
        "ours_prioritized_with_update": ours_prioritized,
        "ours_prioritized_sample_only":
            lambda: [prioritized.sample(batch_size, 0.4) for _ in range(n_samples)],
        "sb3_uniform": lambda: [sb3.sample(batch_size) for _ in range(n_samples)],
    }
    out = {}
    for name, fn in cases.items():
        start = time.perf_counter()
        fn()
        out[name] = n_samples * batch_size / (time.perf_counter() - start)  # transitions/s
    return out


def optimizer_step_microseconds(n_steps: int = 500) -> dict:
    """One Adam step on an MLP's parameters: torch.optim.Adam (foreach, fused) vs FlatAdam."""
    from rlplaybook.algos.off_policy import make_adam
    from rlplaybook.nets.mlp import MLP

    out = {}
    for label, hidden in (("mlp_64x64", (64, 64)), ("mlp_256x256", (256, 256))):
        def net(hidden=hidden):
            torch.manual_seed(0)
            module = MLP(4, hidden, 2, "relu")
            for p in module.parameters():
                p.grad = torch.randn_like(p)
            return module

        variants = {
            "torch_adam_foreach": lambda: torch.optim.Adam(net().parameters(), lr=1e-3, foreach=True),
            "torch_adam_fused": lambda: torch.optim.Adam(net().parameters(), lr=1e-3, fused=True),
            "flat_adam": lambda: make_adam(net(), lr=1e-3),
        }
        for name, make in variants.items():
            optimizer = make()
            for _ in range(20):
                optimizer.step()
            start = time.perf_counter()
            for _ in range(n_steps):
                optimizer.step()
            out[f"{label}/{name}"] = (time.perf_counter() - start) / n_steps * 1e6
    return out


def summarize(runs: list[dict]) -> dict:
    hits = [r for r in runs if r["steps"] is not None]
    if not hits:
        return {"solved": f"0/{len(runs)}"}
    return {"solved": f"{len(hits)}/{len(runs)}",
            "steps_median": statistics.median(r["steps"] for r in hits),
            "seconds_median": statistics.median(r["seconds"] for r in hits)}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--seeds", type=int, default=2)
    parser.add_argument("--algos", nargs="*", default=["dqn", "sac"], choices=list(TASKS),
                        help="time-to-threshold runs (none: micro-benchmarks only)")
    parser.add_argument("--skip-micro", action="store_true")
    parser.add_argument("--json", default=str(RESULTS))
    args = parser.parse_args()
    torch.set_num_threads(1)  # both libraries, same threads
    os.environ.setdefault("OMP_NUM_THREADS", "1")
    report: dict = {"seeds": args.seeds, "torch_threads": 1, "cpu_count": os.cpu_count(),
                    "load_average_at_start": os.getloadavg()}
    for algo in args.algos:
        for lib, fn in (("ours", time_to_threshold_ours), ("sb3", time_to_threshold_sb3)):
            runs = []
            for seed in range(args.seeds):
                torch.manual_seed(seed)
                runs.append(fn(algo, seed))
                print(algo, lib, seed, runs[-1], flush=True)
            report[f"{algo}_{lib}"] = {"runs": runs, **summarize(runs)}
    if not args.skip_micro:
        for algo, hidden, batch in (("sac", (256, 256), 256), ("sac", (64, 64), 128),
                                    ("dqn", (256, 256), 64), ("dqn", (64, 64), 64)):
            key = f"{algo}_updates_per_second/{hidden[0]}x{hidden[1]}_batch{batch}"
            report[key] = updates_per_second(algo, hidden, batch)
            print(key, report[key], flush=True)
        report["sampling_transitions_per_second"] = sampling_throughput()
        print("sampling", report["sampling_transitions_per_second"], flush=True)
        report["adam_step_microseconds"] = optimizer_step_microseconds()
        print("adam step us", report["adam_step_microseconds"], flush=True)
    report["load_average_at_end"] = os.getloadavg()
    Path(args.json).parent.mkdir(parents=True, exist_ok=True)
    Path(args.json).write_text(json.dumps(report, indent=2) + "\n")
    print(json.dumps(report, indent=2))


if __name__ == "__main__":
    main()
