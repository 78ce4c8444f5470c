"""Atari Breakout, rlplaybook against Stable-Baselines3: env steps/s of PPO and DQN with the
same settings, and the bytes a DQN replay of 100k Atari transitions takes.

Each library runs in its own interpreter, one after the other, never both at once:

- ours: the repo's .venv (`.venv/bin/python`), rlplaybook with its Breakout presets;
- SB3:  benchmarks/.venv-sb3 (a separate venv; peer libraries never go into .venv):

      python -m venv benchmarks/.venv-sb3
      benchmarks/.venv-sb3/bin/pip install torch==2.13.0 stable-baselines3==2.9.2 \
          ale-py==0.12.1 gymnasium==1.4.0 numpy==2.4.6 opencv-python-headless

The driver (any python) starts one worker subprocess per measurement:

    .venv/bin/python benchmarks/atari_vs_sb3.py [--ppo-steps 5120] [--dqn-steps 2000] [--repeats 3]

Settings, both sides (`ALE/Breakout-v5`, seed 0):

- Env: made with `frameskip=1` and v5's own sticky actions (`repeat_action_probability=0.25`,
  applied by ALE per frame); 1-30 random no-op frames on reset; frame skip 4 with the max of
  the last two frames; 84x84 grey (area interpolation); losing a life ends the learner's
  episode; FIRE on reset; reward clipped to its sign; 4 frames stacked. Ours: the automatic
  stack of envs/atari.py (`atari_wrappers=auto`). SB3: `make_atari_env(n_envs, seed=0,
  env_kwargs=dict(frameskip=1, repeat_action_probability=0.25))` (AtariWrapper with
  noop_max 30, frame_skip 4, screen_size 84, terminal_on_life_loss, clip_reward, and its own
  sticky-action wrapper off since v5 already sticks) + `VecFrameStack(4)`.
- PPO (RL-Zoo `atari`, our presets/ppo/ALE__Breakout-v5.yaml): 8 envs x 128 steps, 4 epochs,
  batch 256, lr 2.5e-4 and clip 0.1 both linear to 0, entropy 0.01, value 0.5, gamma 0.99,
  GAE 0.95, max grad norm 0.5, advantages normalised, Nature CNN shared by actor and critic
  (SB3 `CnnPolicy`). `--ppo-steps` env steps (5,120 = 5 rollouts and 5 updates).
- DQN (RL-Zoo `atari`, our presets/dqn/ALE__Breakout-v5.yaml) except buffer 10k and learning
  from step 100 (`--dqn-starts`; the preset's 100k random steps would time only the env):
  1 env, lr 1e-4, batch 32, train every 4 env steps (1 gradient step), target copied every
  1000 env steps (ours: 250 gradient steps), epsilon 1.0 -> 0.01 over 10% of the run, vanilla
  DQN (no double Q, no dueling), Huber loss, max grad norm 10, Nature CNN. SB3 with
  `optimize_memory_usage=False` and `replay_buffer_kwargs=dict(handle_timeout_termination=False)`
  (obs and next_obs stored, as ours).
- One thread: `torch.set_num_threads(1)` and OMP/OpenBLAS/MKL_NUM_THREADS=1 in both workers,
  `cv2.setNumThreads(1)` on SB3's side (its resize), so neither gets the second core.

The clock: `time.perf_counter()` from the start of training to the moment the last env
step's work (incl. the last update) is done: ours from the Trainer's `on_start` callbacks
(just before the Trainer resets and seeds its envs) to the `on_steps` due at `total_steps`;
SB3 from just before `model.learn()` (whose setup resets and seeds the envs) to
`_on_training_end`. Both cover the first seeded reset, acting, env steps, buffer writes and
every gradient update; neither covers importing, building the model and envs, evaluation
(ours runs one final evaluation episode after the clock stops; SB3 none), or saving.
env steps/s = env steps counted by the library (`trainer.steps`, `num_timesteps`) / seconds
on that clock. Also reported: env steps per CPU-second of the worker
(`time.process_time()` over the same span), which other work on a shared machine disturbs less.

Replay memory: bytes of the arrays of a 100k-transition replay of [4, 84, 84] uint8
observations and Discrete(4) actions: ours `buffers.replay.ReplayBuffer` (obs, next_obs,
actions, rewards, terminated, dones); SB3 `ReplayBuffer` with `optimize_memory_usage` False
and True (observations, next_observations (None when optimised), actions, rewards, dones,
timeouts). np.zeros maps pages lazily, so these are the sizes when full.

Writes benchmarks/results/atari_vs_sb3.json.
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import statistics
import subprocess
import sys
import time

HERE = os.path.dirname(os.path.abspath(__file__))
ROOT = os.path.dirname(HERE)
OURS_PY = os.path.join(ROOT, ".venv", "bin", "python")
SB3_PY = os.path.join(HERE, ".venv-sb3", "bin", "python")
ENV_ID = "ALE/Breakout-v5"
SEED = 0
ONE_THREAD = {"OMP_NUM_THREADS": "1", "OPENBLAS_NUM_THREADS": "1", "MKL_NUM_THREADS": "1"}

PPO = dict(n_envs=8, n_steps=128, n_epochs=4, batch_size=256, lr=2.5e-4, clip=0.1, ent_coef=0.01,
           vf_coef=0.5, gamma=0.99, gae_lambda=0.95, max_grad_norm=0.5)
DQN = dict(buffer_size=10_000, lr=1e-4, batch_size=32, train_freq=4, gradient_steps=1,
           target_update_env_steps=1000, exploration_fraction=0.1, epsilon_start=1.0,
           epsilon_end=0.01, gamma=0.99, max_grad_norm=10.0)
OBS_SHAPE = (4, 84, 84)
REPLAY_N = 100_000


def versions() -> dict[str, str]:
    import importlib.metadata as md

    out = {"python": platform.python_version()}
    for name in ("torch", "numpy", "gymnasium", "ale-py", "opencv-python-headless", "stable_baselines3"):
        try:
            out[name] = md.version(name)
        except md.PackageNotFoundError:
            pass
    return out


# ---- ours ---------------------------------------------------------------------------------

def ours(algo: str, steps: int, starts: int) -> dict:
    import tempfile

    import torch

    from rlplaybook.core.agent import innermost
    from rlplaybook.experiment import run
    from rlplaybook.experiment.callbacks import Callback

    torch.set_num_threads(1)

    class Clock(Callback):
        def __init__(self):
            self.t0 = self.t1 = None
            self.steps0 = self.steps1 = 0

        def on_start(self, trainer):
            self.t0, self.c0, self.steps0 = time.perf_counter(), time.process_time(), trainer.steps

        def next_due(self, trainer):
            return trainer.config.total_steps if self.t1 is None else None

        def on_steps(self, trainer):
            if self.t1 is None and trainer.steps >= trainer.config.total_steps:
                self.t1, self.c1, self.steps1 = time.perf_counter(), time.process_time(), trainer.steps
                agent = innermost(trainer.agent)
                self.updates = getattr(agent, "gradient_steps", None) if algo == "dqn" else \
                    getattr(agent, "updates", None)

    sets = {"tensorboard": False, "progress": "off", "torch_threads": 1, "eval_every": 0,
            "eval_episodes": 1}
    if algo == "dqn":
        sets.update(learning_starts=starts, buffer_size=DQN["buffer_size"])
    spec = run.resolve(algo, ENV_ID, sets=sets, flags={"seed": SEED, "total_steps": steps})
    clock = Clock()
    with tempfile.TemporaryDirectory() as tmp:
        run.train(spec, os.path.join(tmp, "run"), callbacks=[clock], console=False)
    cfg = spec.to_dict()
    keys = (["n_envs", "n_steps", "n_epochs", "batch_size", "lr", "lr_schedule", "clip_eps",
             "clip_schedule", "ent_coef", "vf_coef", "gamma", "gae_lambda", "max_grad_norm",
             "shared_network", "normalize_advantages", "clip_value", "ppo_backend"] if algo == "ppo" else
            ["n_envs", "buffer_size", "learning_starts", "lr", "batch_size", "train_freq",
             "gradient_steps", "target_update_interval", "exploration_fraction", "epsilon_start",
             "epsilon_end", "double_q", "dueling", "n_step", "max_grad_norm", "gamma", "tau"])
    seconds = clock.t1 - clock.t0
    env_steps = clock.steps1 - clock.steps0
    cpu = clock.c1 - clock.c0
    return {"env_steps": env_steps, "seconds": round(seconds, 2),
            "steps_per_s": round(env_steps / seconds, 2),
            "cpu_seconds": round(cpu, 2), "steps_per_cpu_s": round(env_steps / cpu, 2),
            "updates": clock.updates, "config": {k: cfg[k] for k in keys},
            "atari_wrappers": cfg["atari_wrappers"]}


def ours_replay() -> dict:
    import numpy as np
    from gymnasium import spaces

    from rlplaybook.buffers.replay import ReplayBuffer

    buf = ReplayBuffer(REPLAY_N, 1, spaces.Box(0, 255, OBS_SHAPE, np.uint8), spaces.Discrete(4))
    names = ["obs", "next_obs", "actions", "rewards", "terminated", "dones"]
    arrays = {n: int(getattr(buf, n).nbytes) for n in names}
    return {"arrays_bytes": arrays, "bytes_per_100k": sum(arrays.values())}


# ---- SB3 ----------------------------------------------------------------------------------

def sb3_envs(n_envs: int):
    import ale_py
    import gymnasium as gym
    from stable_baselines3.common.env_util import make_atari_env
    from stable_baselines3.common.vec_env import VecFrameStack

    gym.register_envs(ale_py)
    envs = make_atari_env(ENV_ID, n_envs=n_envs, seed=SEED,
                          env_kwargs=dict(frameskip=1, repeat_action_probability=0.25),
                          wrapper_kwargs=dict(noop_max=30, frame_skip=4, screen_size=84,
                                              terminal_on_life_loss=True, clip_reward=True,
                                              action_repeat_probability=0.0))
    return VecFrameStack(envs, n_stack=4)


def sb3(algo: str, steps: int, starts: int) -> dict:
    import cv2
    import torch
    from stable_baselines3 import DQN as SB3DQN
    from stable_baselines3 import PPO as SB3PPO
    from stable_baselines3.common.callbacks import BaseCallback
    from stable_baselines3.common.utils import LinearSchedule

    torch.set_num_threads(1)
    cv2.setNumThreads(1)

    class Clock(BaseCallback):
        def _on_step(self):
            return True

        def _on_training_end(self):
            self.t1, self.c1, self.steps1 = time.perf_counter(), time.process_time(), self.model.num_timesteps

    if algo == "ppo":
        p = PPO
        model = SB3PPO("CnnPolicy", sb3_envs(p["n_envs"]), n_steps=p["n_steps"], n_epochs=p["n_epochs"],
                       batch_size=p["batch_size"], learning_rate=LinearSchedule(p["lr"], 0.0, 1.0),
                       clip_range=LinearSchedule(p["clip"], 0.0, 1.0), ent_coef=p["ent_coef"],
                       vf_coef=p["vf_coef"], gamma=p["gamma"], gae_lambda=p["gae_lambda"],
                       max_grad_norm=p["max_grad_norm"], seed=SEED, device="cpu", verbose=0)
        config = {**p, "policy": "CnnPolicy", "normalize_advantage": model.normalize_advantage,
                  "clip_range_vf": model.clip_range_vf,
                  "share_features_extractor": model.policy.share_features_extractor}
    else:
        d = DQN
        model = SB3DQN("CnnPolicy", sb3_envs(1), buffer_size=d["buffer_size"], learning_rate=d["lr"],
                       batch_size=d["batch_size"], learning_starts=starts, train_freq=d["train_freq"],
                       gradient_steps=d["gradient_steps"],
                       target_update_interval=d["target_update_env_steps"],
                       exploration_fraction=d["exploration_fraction"],
                       exploration_initial_eps=d["epsilon_start"], exploration_final_eps=d["epsilon_end"],
                       gamma=d["gamma"], max_grad_norm=d["max_grad_norm"], optimize_memory_usage=False,
                       replay_buffer_kwargs=dict(handle_timeout_termination=False), seed=SEED,
                       device="cpu", verbose=0)
        config = {**d, "n_envs": 1, "learning_starts": starts, "policy": "CnnPolicy", "tau": model.tau,
                  "optimize_memory_usage": False, "handle_timeout_termination": False}
    clock = Clock()
    # the clock starts before learn(), whose setup resets (and seeds) the envs, as ours
    # starts before the Trainer resets its envs
    clock.t0, clock.c0, clock.steps0 = time.perf_counter(), time.process_time(), model.num_timesteps
    model.learn(total_timesteps=steps, callback=clock)
    seconds = clock.t1 - clock.t0
    env_steps = clock.steps1 - clock.steps0
    model.env.close()
    cpu = clock.c1 - clock.c0
    return {"env_steps": env_steps, "seconds": round(seconds, 2),
            "steps_per_s": round(env_steps / seconds, 2),
            "cpu_seconds": round(cpu, 2), "steps_per_cpu_s": round(env_steps / cpu, 2),
            # PPO: updates = rollouts trained on (SB3's _n_updates counts epochs); DQN: gradient steps
            "updates": int(model._n_updates) // (PPO["n_epochs"] if algo == "ppo" else 1), "config": config}


def sb3_replay() -> dict:
    import numpy as np
    from gymnasium import spaces
    from stable_baselines3.common.buffers import ReplayBuffer

    out = {}
    for optimize in (False, True):
        buf = ReplayBuffer(REPLAY_N, spaces.Box(0, 255, OBS_SHAPE, np.uint8), spaces.Discrete(4),
                           device="cpu", n_envs=1, optimize_memory_usage=optimize,
                           handle_timeout_termination=False)
        names = ["observations", "next_observations", "actions", "rewards", "dones", "timeouts"]
        arrays = {n: int(getattr(buf, n).nbytes) for n in names if getattr(buf, n, None) is not None}
        out[f"optimize_memory_usage={optimize}"] = {"arrays_bytes": arrays,
                                                    "bytes_per_100k": sum(arrays.values())}
        del buf
    return out


# ---- driver -------------------------------------------------------------------------------

def worker(args) -> None:
    if args.what == "versions":
        result = versions()
    elif args.what == "replay":
        result = ours_replay() if args.side == "ours" else sb3_replay()
    else:
        fn = ours if args.side == "ours" else sb3
        result = fn(args.what, args.steps, args.starts)
    print("RESULT " + json.dumps(result), flush=True)


def call(side: str, what: str, steps: int = 0, starts: int = 0, timeout: float = 900) -> dict:
    python = OURS_PY if side == "ours" else SB3_PY
    cmd = [python, os.path.abspath(__file__), "--worker", side, what, str(steps), str(starts)]
    env = {**os.environ, **ONE_THREAD}
    env.pop("PYTHONPATH", None)
    load = os.getloadavg()[0]
    proc = subprocess.run(cmd, capture_output=True, text=True, env=env, timeout=timeout, cwd=ROOT)
    lines = [ln for ln in proc.stdout.splitlines() if ln.startswith("RESULT ")]
    if proc.returncode != 0 or not lines:
        raise RuntimeError(f"{side} {what} failed (rc {proc.returncode}):\n{proc.stderr[-3000:]}")
    out = json.loads(lines[-1][len("RESULT "):])
    if what in ("ppo", "dqn"):
        out["load_avg_1min"] = [round(load, 2), round(os.getloadavg()[0], 2)]
    return out


def main() -> None:
    if len(sys.argv) > 1 and sys.argv[1] == "--worker":
        parser = argparse.ArgumentParser()
        parser.add_argument("--worker", dest="side", choices=["ours", "sb3"])
        parser.add_argument("what", choices=["ppo", "dqn", "replay", "versions"])
        parser.add_argument("steps", type=int)
        parser.add_argument("starts", type=int)
        worker(parser.parse_args())
        return
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--ppo-steps", type=int, default=5120)
    parser.add_argument("--dqn-steps", type=int, default=2000)
    parser.add_argument("--dqn-starts", type=int, default=100)
    parser.add_argument("--repeats", type=int, default=3, help="runs of each measurement per side")
    parser.add_argument("--algos", default="ppo,dqn")
    parser.add_argument("--out", default=os.path.join(HERE, "results", "atari_vs_sb3.json"))
    args = parser.parse_args()
    for py in (OURS_PY, SB3_PY):
        if not os.path.exists(py):
            sys.exit(f"missing {py}: see this file's docstring for the two venvs")

    result: dict = {"env": ENV_ID, "machine": platform.processor() or platform.machine(),
                    "cpus": os.cpu_count(), "threads": "1 (torch, OMP/OpenBLAS/MKL, cv2)",
                    "clock": "training loop only (see benchmarks/atari_vs_sb3.py docstring)",
                    "versions": {"ours": call("ours", "versions"), "sb3": call("sb3", "versions")}}
    commit = subprocess.run(["git", "rev-parse", "--short", "HEAD"], capture_output=True, text=True, cwd=ROOT)
    result["versions"]["ours"]["rlplaybook_commit"] = commit.stdout.strip()
    result["replay_100k_transitions"] = {"ours": call("ours", "replay"), "sb3": call("sb3", "replay")}
    print(json.dumps(result, indent=1), flush=True)
    steps = {"ppo": (args.ppo_steps, 0), "dqn": (args.dqn_steps, args.dqn_starts)}
    for algo in args.algos.split(","):
        runs = {"ours": [], "sb3": []}
        for rep in range(args.repeats):
            order = ["ours", "sb3"] if rep % 2 == 0 else ["sb3", "ours"]  # alternate against drift
            for side in order:
                r = call(side, algo, *steps[algo])
                runs[side].append(r)
                print(f"{algo} {side} run {rep + 1}: {r['steps_per_s']} env steps/s, "
                      f"{r['steps_per_cpu_s']} per CPU-s "
                      f"({r['env_steps']} steps in {r['seconds']} s, {r['updates']} updates, "
                      f"load {r['load_avg_1min']})", flush=True)
        row = {side: {"steps_per_s": [r["steps_per_s"] for r in rs],
                      "mean_steps_per_s": round(sum(r["steps_per_s"] for r in rs) / len(rs), 2),
                      "median_steps_per_s": round(statistics.median(r["steps_per_s"] for r in rs), 2),
                      "steps_per_cpu_s": [r["steps_per_cpu_s"] for r in rs],
                      "mean_steps_per_cpu_s": round(sum(r["steps_per_cpu_s"] for r in rs) / len(rs), 2),
                      "runs": rs} for side, rs in runs.items()}
        row["ratio_ours_over_sb3"] = round(row["ours"]["mean_steps_per_s"]
                                           / row["sb3"]["mean_steps_per_s"], 3)
        row["ratio_ours_over_sb3_median"] = round(row["ours"]["median_steps_per_s"]
                                                  / row["sb3"]["median_steps_per_s"], 3)
        row["ratio_ours_over_sb3_per_cpu_s"] = round(row["ours"]["mean_steps_per_cpu_s"]
                                                     / row["sb3"]["mean_steps_per_cpu_s"], 3)
        row["target_1_5x_met"] = row["ratio_ours_over_sb3"] >= 1.5
        result[algo] = row
        print(f"{algo}: ours {row['ours']['mean_steps_per_s']} vs SB3 {row['sb3']['mean_steps_per_s']} "
              f"env steps/s -> {row['ratio_ours_over_sb3']}x", flush=True)
    os.makedirs(os.path.dirname(args.out), exist_ok=True)
    with open(args.out, "w") as f:
        json.dump(result, f, indent=1)
    print(f"wrote {args.out}")


if __name__ == "__main__":
    main()
