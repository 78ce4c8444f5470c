"""Milliseconds per SAC gradient step, ours against Stable-Baselines3 2.9.2 (issue 17 item 4;
docs/performance.md).

Both sides: Pendulum-v1 spaces, a replay of 10,000 random transitions, batch 256, twin critics,
learned temperature, one torch thread; networks 64x64 and 256x256 (RL-Zoo's SAC size). The
timed part is `updates` gradient steps (critic, actor and temperature each, target update
every step), after 50 untimed warm-up steps; each side runs `--repeats` times alternately and
the fastest repeat counts (the machine is shared: the minimum is the least disturbed figure).
SB3 runs in its own venv (benchmarks/.venv-sb3, see benchmarks/atari_vs_sb3.py) as a second
process.

    .venv/bin/python benchmarks/sac_update.py [--updates 500] [--repeats 3]
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import time

HERE = os.path.dirname(os.path.abspath(__file__))
SB3_PYTHON = os.path.join(HERE, ".venv-sb3", "bin", "python")
RESULTS = os.path.join(HERE, "results", "sac_update.json")
FILL, BATCH, WARMUP = 10_000, 256, 50


def ours(hidden: int, updates: int) -> float:
    import gymnasium as gym
    import numpy as np
    import torch

    from rlplaybook.algos.sac import SAC, SACConfig
    from rlplaybook.core.agent import Transition

    torch.set_num_threads(1)
    env = gym.make("Pendulum-v1")
    cfg = SACConfig(hidden_sizes=(hidden, hidden), batch_size=BATCH, learning_starts=0, buffer_size=FILL)
    agent = SAC(cfg, env.observation_space, env.action_space, 1, 0)
    rng = np.random.default_rng(0)
    for _ in range(FILL):
        obs = rng.uniform(-1, 1, (1, 3)).astype(np.float32)
        agent.observe(Transition(obs, rng.uniform(-2, 2, (1, 1)).astype(np.float32), rng.normal(size=1),
                                 obs, np.zeros(1, bool), np.zeros(1, bool)))
    for _ in range(WARMUP):
        agent.learn(agent.buffer.sample(BATCH), record=False)
    start = time.perf_counter()
    for _ in range(updates):
        agent.gradient_steps += 1
        agent.learn(agent.buffer.sample(BATCH), record=False)
    return (time.perf_counter() - start) / updates * 1e3


def sb3(hidden: int, updates: int) -> float:
    import gymnasium as gym
    import numpy as np
    import torch
    from stable_baselines3 import SAC as SB3SAC

    torch.set_num_threads(1)
    env = gym.make("Pendulum-v1")
    model = SB3SAC("MlpPolicy", env, batch_size=BATCH, buffer_size=FILL, learning_starts=0, seed=0,
                   policy_kwargs={"net_arch": [hidden, hidden]}, device="cpu")
    rng = np.random.default_rng(0)
    for _ in range(FILL):
        obs = rng.uniform(-1, 1, (1, 3)).astype(np.float32)
        model.replay_buffer.add(obs, obs, rng.uniform(-1, 1, (1, 1)).astype(np.float32), rng.normal(size=1),
                                np.zeros(1, bool), [{}])
    model._logger = __import__("stable_baselines3.common.logger", fromlist=["x"]).configure(None, [])
    model.train(gradient_steps=WARMUP, batch_size=BATCH)
    start = time.perf_counter()
    model.train(gradient_steps=updates, batch_size=BATCH)
    return (time.perf_counter() - start) / updates * 1e3


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--updates", type=int, default=500)
    parser.add_argument("--repeats", type=int, default=3)
    parser.add_argument("--side", choices=["ours", "sb3"], help=argparse.SUPPRESS)
    parser.add_argument("--hidden", type=int, help=argparse.SUPPRESS)
    args = parser.parse_args()
    if args.side:  # one measurement in this process
        print(json.dumps((ours if args.side == "ours" else sb3)(args.hidden, args.updates)))
        return
    results: dict = {"protocol": __doc__.split("\n\n")[1].replace("\n", " "), "updates": args.updates,
                     "ms_per_gradient_step": {}}
    for hidden in (64, 256):
        times: dict[str, list[float]] = {"ours": [], "sb3": []}
        for _ in range(args.repeats):
            for side, python in (("ours", sys.executable), ("sb3", SB3_PYTHON)):
                out = subprocess.run([python, __file__, "--side", side, "--hidden", str(hidden),
                                      "--updates", str(args.updates)], capture_output=True, text=True,
                                     check=True, env={**os.environ, "OMP_NUM_THREADS": "1"})
                times[side].append(json.loads(out.stdout.strip().splitlines()[-1]))
        best = {side: min(values) for side, values in times.items()}
        results["ms_per_gradient_step"][f"{hidden}x{hidden}"] = {**best, "all": times,
                                                                 "sb3_over_ours": best["sb3"] / best["ours"]}
        print(f"{hidden}x{hidden}: ours {best['ours']:.2f} ms, SB3 {best['sb3']:.2f} ms per gradient step "
              f"(SB3 / ours {best['sb3'] / best['ours']:.2f})", flush=True)
    with open(RESULTS, "w") as fh:
        json.dump(results, fh, indent=1)


if __name__ == "__main__":
    main()
