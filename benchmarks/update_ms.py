"""Milliseconds per gradient step of SAC, TD3 and DQN: our two backends (numpy `fast`, `autograd`)
against Stable-Baselines3 2.9.2 (issue 17 item 4; docs/off_policy.md, docs/performance.md).

SAC: Pendulum-v1 spaces, a replay of 10,000 random transitions, batch 256, twin critics,
learned temperature, a target update every step. TD3: the same replay, batch 256, policy
delay 2 (so an actor step every other step). DQN: CartPole-v1 spaces, 10,000 random
transitions, batch 64, RL-Zoo's settings otherwise (double_q off and 1-step targets on our
side, as SB3's DQN is plain). Networks 64x64 and 256x256 (RL-Zoo's size for both). One thread
for torch and numpy's BLAS on every side. The timed part is `updates` gradient steps, replay
sampling included, after 50 untimed warm-up steps; each side runs in its own process,
`--repeats` times alternately, and the fastest repeat counts (on a shared machine the minimum is
the least disturbed figure). SB3's steps are one `train(gradient_steps=updates)` call, so its
per-call bookkeeping is left out. SB3 runs in its own venv (benchmarks/.venv-sb3: `python3 -m venv
benchmarks/.venv-sb3 && benchmarks/.venv-sb3/bin/pip install torch==2.13.0 stable-baselines3==2.9.2`).

    .venv/bin/python benchmarks/update_ms.py [--updates 500] [--repeats 3] [--algos sac dqn]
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
RESULTS = os.path.join(HERE, "results", "update_ms.json")
FILL, WARMUP = 10_000, 50
BATCH = {"sac": 256, "td3": 256, "dqn": 64}
ENV = {"sac": "Pendulum-v1", "td3": "Pendulum-v1", "dqn": "CartPole-v1"}
SIDES = ("fast", "autograd", "sb3")
ONE_THREAD = {"OMP_NUM_THREADS": "1", "OPENBLAS_NUM_THREADS": "1", "MKL_NUM_THREADS": "1"}


def random_transitions(algo: str, n: int):
    """(obs, action, reward, next_obs) rows, actions in the env's own units."""
    import numpy as np

    rng = np.random.default_rng(0)
    continuous = algo != "dqn"
    dim = 3 if continuous else 4
    for _ in range(n):
        obs = rng.uniform(-1, 1, (1, dim)).astype(np.float32)
        action = rng.uniform(-2, 2, (1, 1)).astype(np.float32) if continuous else rng.integers(0, 2, size=1)
        yield obs, action, rng.normal(size=1), rng.uniform(-1, 1, (1, dim)).astype(np.float32)


def timed(step, updates: int) -> float:
    for _ in range(WARMUP):
        step()
    start = time.perf_counter()
    for _ in range(updates):
        step()
    return (time.perf_counter() - start) / updates * 1e3


def ours(algo: str, hidden: int, updates: int, backend: str) -> float:
    import gymnasium as gym
    import numpy as np

    from rlplaybook.core.agent import Transition
    from rlplaybook.core.threads import set_threads

    set_threads(1)
    env = gym.make(ENV[algo])
    if algo == "sac":
        from rlplaybook.algos.sac import SAC, SACConfig

        config = SACConfig(hidden_sizes=(hidden, hidden), batch_size=BATCH[algo], learning_starts=0,
                           buffer_size=FILL, sac_backend=backend)
        agent = SAC(config, env.observation_space, env.action_space, 1, 0)
    elif algo == "td3":
        from rlplaybook.algos.td3 import TD3, TD3Config

        config = TD3Config(hidden_sizes=(hidden, hidden), batch_size=BATCH[algo], learning_starts=0,
                           buffer_size=FILL, td3_backend=backend)
        agent = TD3(config, env.observation_space, env.action_space, 1, 0)
    else:
        from rlplaybook.algos.dqn import DQN, DQNConfig

        agent = DQN(DQNConfig(hidden_sizes=(hidden, hidden), batch_size=BATCH[algo], learning_starts=0,
                              buffer_size=FILL, lr=2.3e-3, double_q=False, target_update_interval=128,
                              dqn_backend=backend), env.observation_space, env.action_space, 1, 0)
    for obs, action, reward, next_obs in random_transitions(algo, FILL):
        agent.observe(Transition(obs, action, reward, next_obs, np.zeros(1, bool), np.zeros(1, bool)))

    def step():
        agent.gradient_steps += 1
        agent.learn(agent.buffer.sample(BATCH[algo]), record=False)

    return timed(step, updates)


def sb3(algo: str, hidden: int, updates: int, backend: str) -> float:
    import gymnasium as gym
    import numpy as np
    import torch
    from stable_baselines3 import DQN as SB3DQN
    from stable_baselines3 import SAC as SB3SAC
    from stable_baselines3 import TD3 as SB3TD3
    from stable_baselines3.common.logger import configure

    torch.set_num_threads(1)
    env = gym.make(ENV[algo])
    kwargs = dict(batch_size=BATCH[algo], buffer_size=FILL, learning_starts=0, seed=0, device="cpu",
                  policy_kwargs={"net_arch": [hidden, hidden]})
    if algo == "sac":
        model = SB3SAC("MlpPolicy", env, **kwargs)
    elif algo == "td3":
        model = SB3TD3("MlpPolicy", env, **kwargs)
    else:
        model = SB3DQN("MlpPolicy", env, learning_rate=2.3e-3, target_update_interval=10, **kwargs)
    for obs, action, reward, next_obs in random_transitions(algo, FILL):
        stored = action / 2.0 if algo != "dqn" else action[:, None]  # SB3 stores Box actions in [-1, 1]
        model.replay_buffer.add(obs, next_obs, stored, reward, np.zeros(1, bool), [{}])
    model._logger = configure(None, [])
    model._setup_learn(1, None)
    # one train() call for all the steps, so SB3's per-call bookkeeping is not counted
    model.train(gradient_steps=WARMUP, batch_size=BATCH[algo])
    start = time.perf_counter()
    model.train(gradient_steps=updates, batch_size=BATCH[algo])
    return (time.perf_counter() - start) / updates * 1e3


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--updates", type=int, default=500)
    parser.add_argument("--repeats", type=int, default=3)
    parser.add_argument("--algos", nargs="+", default=["sac", "td3", "dqn"], choices=["sac", "td3", "dqn"])
    parser.add_argument("--side", choices=SIDES, help=argparse.SUPPRESS)
    parser.add_argument("--algo", help=argparse.SUPPRESS)
    parser.add_argument("--hidden", type=int, help=argparse.SUPPRESS)
    args = parser.parse_args()
    if args.side:  # one measurement in this process
        fn = sb3 if args.side == "sb3" else ours
        print(json.dumps(fn(args.algo, args.hidden, args.updates, args.side)))
        return
    results: dict = {"protocol": " ".join(__doc__.split("\n\n")[1].split()), "updates": args.updates,
                     "cpu": _cpu(), "ms_per_gradient_step": {}}
    if os.path.exists(RESULTS):  # other algos' rows are kept
        with open(RESULTS) as fh:
            results["ms_per_gradient_step"] = json.load(fh).get("ms_per_gradient_step", {})
    for algo in args.algos:
        for hidden in (64, 256):
            times: dict[str, list[float]] = {side: [] for side in SIDES}
            for _ in range(args.repeats):
                for side in SIDES:
                    python = SB3_PYTHON if side == "sb3" else sys.executable
                    out = subprocess.run([python, __file__, "--side", side, "--algo", algo, "--hidden",
                                          str(hidden), "--updates", str(args.updates)], capture_output=True,
                                         text=True, check=True, env={**os.environ, **ONE_THREAD})
                    times[side].append(json.loads(out.stdout.strip().splitlines()[-1]))
            best = {side: min(values) for side, values in times.items()}
            row = {**best, "all": times, "sb3_over_fast": best["sb3"] / best["fast"],
                   "autograd_over_fast": best["autograd"] / best["fast"]}
            results["ms_per_gradient_step"][f"{algo} {hidden}x{hidden}"] = row
            print(f"{algo} {hidden}x{hidden}: fast {best['fast']:.2f} ms, "
                  f"autograd {best['autograd']:.2f} ms, "
                  f"SB3 {best['sb3']:.2f} ms (SB3 / fast {row['sb3_over_fast']:.2f}, autograd / fast "
                  f"{row['autograd_over_fast']:.2f})", flush=True)
            with open(RESULTS + ".tmp", "w") as fh:
                json.dump(results, fh, indent=1)
            os.replace(RESULTS + ".tmp", RESULTS)


def _cpu() -> str:
    try:
        with open("/proc/cpuinfo") as fh:
            return next(line.split(":", 1)[1].strip() for line in fh if line.startswith("model name"))
    except (OSError, StopIteration):
        import platform

        return platform.processor()


if __name__ == "__main__":
    main()
