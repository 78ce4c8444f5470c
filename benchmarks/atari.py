"""Atari on this machine: env steps/s of the Atari stack alone, of PPO and DQN with their
Breakout presets, and the bytes a DQN replay of Atari frames takes.

- `env`:    8 training envs of the stack (envs/atari.py) in one SyncVectorEnv, random
            actions: the ceiling any algorithm here can reach on one core.
- `ppo`:    the PPO preset (RL-Zoo: 8 envs x 128 steps, 4 epochs of 256) for `--ppo-steps`
            env steps; fps as the Trainer reports it (training only, final evaluation apart).
- `dqn`:    the DQN preset learning from step `--dqn-starts` (100; the preset's 100k random
            steps would only measure the env), buffer 10k: fps over the run.
- `memory`: a ReplayBuffer of Atari observations: bytes per transition and per 100k
            transitions from its arrays, and the RSS growth of writing `--fill` of them.

    .venv/bin/python benchmarks/atari.py [--ppo-steps 5120] [--dqn-steps 3000] [--threads 1]

Writes benchmarks/results/atari.json.
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import tempfile
import time

import numpy as np
import psutil
import torch

from rlplaybook.envs.make import make_vec_env

BREAKOUT = "ALE/Breakout-v5"


def env_steps_per_s(n_envs: int, steps: int) -> float:
    envs = make_vec_env(BREAKOUT, n_envs, env_imports=("ale_py",))
    envs.reset(seed=0)
    rng = np.random.default_rng(0)
    n = envs.single_action_space.n
    start = time.perf_counter()
    for _ in range(steps):
        envs.step(rng.integers(0, n, n_envs))
    elapsed = time.perf_counter() - start
    envs.close()
    return steps * n_envs / elapsed


def train_fps(algo: str, steps: int, threads: int, **fields) -> dict[str, float]:
    import rlplaybook

    with tempfile.TemporaryDirectory() as tmp:
        start = time.perf_counter()
        summary = rlplaybook.train(algo, BREAKOUT, steps=steps, run_dir=os.path.join(tmp, "run"),
                                   console=False, torch_threads=threads, eval_episodes=1,
                                   eval_every=0, tensorboard=False, progress="off", **fields)
        wall = time.perf_counter() - start
    return {"steps": steps, "fps": round(summary["time/fps"], 1), "wall_s_with_final_eval": round(wall, 1)}


def replay_memory(fill: int) -> dict[str, float]:
    from gymnasium import spaces

    from rlplaybook.buffers.replay import ReplayBuffer

    obs_space = spaces.Box(0, 255, (4, 84, 84), np.uint8)
    probe = ReplayBuffer(100_000, 1, obs_space, spaces.Discrete(4))
    arrays = [probe.obs, probe.next_obs, probe.actions, probe.rewards, probe.terminated, probe.dones]
    per_100k = sum(a.nbytes for a in arrays)
    del probe
    proc = psutil.Process()
    before = proc.memory_info().rss
    buf = ReplayBuffer(fill, 1, obs_space, spaces.Discrete(4))
    frame = np.random.default_rng(0).integers(0, 256, (1, 4, 84, 84), dtype=np.uint8)
    for _ in range(fill):
        buf.add(frame, np.zeros(1, np.int64), np.zeros(1), frame, np.zeros(1, bool), np.zeros(1, bool))
    grown = proc.memory_info().rss - before
    return {"bytes_per_transition": per_100k / 100_000, "bytes_per_100k_transitions": per_100k,
            "observation_bytes": int(np.prod(obs_space.shape)),
            f"rss_growth_bytes_filling_{fill}": grown,
            "rss_growth_per_100k_extrapolated": grown * 100_000 / fill}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--env-steps", type=int, default=500, help="vector steps of the env-only test")
    parser.add_argument("--ppo-steps", type=int, default=5120)
    parser.add_argument("--dqn-steps", type=int, default=3000)
    parser.add_argument("--dqn-starts", type=int, default=100)
    parser.add_argument("--fill", type=int, default=5000, help="replay transitions written")
    parser.add_argument("--threads", type=int, default=1)
    parser.add_argument("--out", default=os.path.join(os.path.dirname(__file__), "results", "atari.json"))
    args = parser.parse_args()
    torch.set_num_threads(args.threads)
    result = {"machine": platform.processor() or platform.machine(), "cpus": os.cpu_count(),
              "load_avg_1min_at_start": os.getloadavg()[0], "torch_threads": args.threads}
    result["env_only_8_envs_steps_per_s"] = round(env_steps_per_s(8, args.env_steps), 1)
    result["env_only_1_env_steps_per_s"] = round(env_steps_per_s(1, args.env_steps * 4), 1)
    print(json.dumps(result), flush=True)
    result["ppo_preset"] = train_fps("ppo", args.ppo_steps, args.threads)
    print(json.dumps(result["ppo_preset"]), flush=True)
    if args.dqn_steps:
        result["dqn_preset"] = train_fps("dqn", args.dqn_steps, args.threads,
                                         learning_starts=args.dqn_starts, buffer_size=10_000)
        result["dqn_preset"]["learning_starts"] = args.dqn_starts
        print(json.dumps(result["dqn_preset"]), flush=True)
    result["replay_memory"] = replay_memory(args.fill)
    result["load_avg_1min_at_end"] = os.getloadavg()[0]
    print(json.dumps(result, indent=1))
    os.makedirs(os.path.dirname(args.out), exist_ok=True)
    with open(args.out, "w") as f:
        json.dump(result, f, indent=1)


if __name__ == "__main__":
    main()
