"""PPO's learn() on CartPole-v1 with RL-Baselines3-Zoo's settings (8 envs x 32 steps, 20
epochs of one 256-sample minibatch): autograd (`PPO.learn`) against the hand-derived step
(`algos/ppo_fast.py`).

Two identically seeded agents learn from the same real rollout; their calls alternate (and
alternate which goes first) in one process, so machine noise hits both alike. Reports the
median ms per learn() and per gradient step, and the median of the per-pair speed-ups.

    .venv/bin/python benchmarks/ppo_update.py [--calls 40] [--threads 1]
"""

from __future__ import annotations

import argparse
import copy
import statistics
import time

import gymnasium as gym
import numpy as np
import torch

from rlplaybook.algos.ppo import PPO
from rlplaybook.algos.ppo_fast import FastPPOUpdate, fast_backend_unsupported
from rlplaybook.core.agent import Transition
from rlplaybook.experiment import run


def filled_agents(seed: int) -> tuple[PPO, PPO]:
    """(fast, autograd) agents with the same weights, RNG state and a full rollout buffer."""
    spec = run.resolve("ppo", "CartPole-v1", flags={"seed": seed})
    agents = run.build_agent(spec), run.build_agent(spec)
    fast, slow = agents
    envs = gym.make_vec("CartPole-v1", num_envs=spec.trainer.n_envs, vectorization_mode="sync")
    obs, _ = envs.reset(seed=seed)
    while not fast.buffer.full:
        action = fast.act(obs)
        next_obs, reward, terminated, truncated, info = envs.step(action)
        fast.observe(Transition(obs, action, reward, next_obs, terminated, truncated, info))
        obs = next_obs
    envs.close()
    fast.buffer.compute_returns_and_advantages(fast.predict_values(obs), fast.config.gamma,
                                               fast.config.gae_lambda)
    slow.buffer = copy.deepcopy(fast.buffer)
    slow.steps = fast.steps
    assert fast_backend_unsupported(fast.config, fast.net, fast.optimizer) is None
    if getattr(fast, "fast_update", None) is None:  # without PPO's hook
        fast.fast_update = FastPPOUpdate(fast)
    slow.fast_update = None  # PPO.learn's autograd path
    return fast, slow


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--calls", type=int, default=40, help="learn() calls per path (>= 20)")
    parser.add_argument("--threads", type=int, default=1, help="torch threads (the Trainer's default: 1)")
    parser.add_argument("--seed", type=int, default=0)
    args = parser.parse_args()
    torch.set_num_threads(args.threads)
    fast, slow = filled_agents(args.seed)
    c = fast.config
    steps_per_learn = c.n_epochs * -(-c.n_steps * fast.n_envs // c.batch_size)

    paths = {"autograd": lambda: PPO.learn(slow), "fast": fast.fast_update.learn}
    for learn in paths.values():  # warm-up
        learn()
    times: dict[str, list[float]] = {name: [] for name in paths}
    for i in range(args.calls):
        order = list(paths) if i % 2 == 0 else list(paths)[::-1]
        for name in order:
            t0 = time.perf_counter()
            paths[name]()
            times[name].append(time.perf_counter() - t0)

    print(f"PPO learn() on CartPole-v1, RL-Zoo settings: {fast.n_envs} envs x {c.n_steps} steps, "
          f"{c.n_epochs} epochs, batch {c.batch_size} ({steps_per_learn} gradient steps per learn), "
          f"{args.calls} calls per path, {torch.get_num_threads()} torch thread(s)")
    for name, ts in times.items():
        ms = 1e3 * statistics.median(ts)
        print(f"  {name:9s} {ms:8.2f} ms per learn   {ms / steps_per_learn:7.3f} ms per gradient step")
    ratios = np.array(times["autograd"]) / np.array(times["fast"])
    speedup = statistics.median(times["autograd"]) / statistics.median(times["fast"])
    print(f"  speed-up: {speedup:.2f}x (ratio of medians), {np.median(ratios):.2f}x (median of "
          f"per-pair ratios, IQR {np.percentile(ratios, 25):.2f}-{np.percentile(ratios, 75):.2f})")


if __name__ == "__main__":
    main()
