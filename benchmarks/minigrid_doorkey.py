"""PPO on MiniGrid-DoorKey-5x5-v0 with the shipped preset (rl-starter-files' settings), and
why its greedy evaluation can read 0 while the training return is high.

Trains one seed per `--seeds` entry, keeping a checkpoint every `--every` steps, then
evaluates each checkpoint three ways on the run's evaluation seeds (`--episodes` each):

- greedy:   argmax of the policy (what `eval/return_mean` reports);
- sampled:  actions drawn from the policy, as in training;
- eps:      greedy, but a uniformly random action with probability `--eps`.

With the training return (`episode/return_mean`, last 20 episodes) at the same step.
An episode that reaches MiniGrid's limit (250 steps on 5x5) returns 0: a greedy policy
stuck in a loop shows as `len_mean` near 250.

    .venv/bin/python benchmarks/minigrid_doorkey.py [--steps 300000] [--seeds 0]

Writes benchmarks/results/minigrid_doorkey.json.
"""

from __future__ import annotations

import argparse
import json
import os
import time

import numpy as np

DOORKEY = "MiniGrid-DoorKey-5x5-v0"


class Sampled:
    """Evaluation acts drawn from the policy instead of its argmax."""

    def __init__(self, agent):
        self.agent = agent

    def act(self, obs, deterministic=True, **kwargs):
        return self.agent.act(obs, deterministic=False)


class EpsGreedy:
    def __init__(self, agent, eps: float, n_actions: int, seed: int = 0):
        self.agent, self.eps, self.n = agent, eps, n_actions
        self.rng = np.random.default_rng(seed)

    def act(self, obs, deterministic=True, **kwargs):
        greedy = self.agent.act(obs, deterministic=True)
        random = self.rng.integers(0, self.n, len(greedy))
        return np.where(self.rng.random(len(greedy)) < self.eps, random, greedy)


def training_return_at(run_dir: str, step: int) -> float | None:
    best = None
    with open(os.path.join(run_dir, "metrics.jsonl")) as f:
        for line in f:
            row = json.loads(line)
            if "episode/return_mean" in row and row["time/steps"] <= step:
                best = row["episode/return_mean"]
    return best


def evaluate_checkpoints(run_dir: str, episodes: int, eps: float) -> list[dict]:
    from rlplaybook.envs.sources import env_options
    from rlplaybook.experiment.checkpoint import checkpoint_files
    from rlplaybook.experiment.evaluation import eval_seed, evaluate
    from rlplaybook.experiment.run import load_run, make_single_env

    rows = []
    paths = checkpoint_files(os.path.join(run_dir, "checkpoints"))
    paths.append(os.path.join(run_dir, "checkpoints", "final.pt"))
    for path in paths:
        spec, agent, ckpt = load_run(run_dir, path)
        t = spec.trainer
        probe = make_single_env(spec)
        n_actions = int(probe.action_space.n)
        probe.close()
        row = {"step": int(ckpt["steps"]), "train_return": training_return_at(run_dir, int(ckpt["steps"]))}
        for name, policy in (("greedy", agent), ("sampled", Sampled(agent)),
                             (f"eps{eps}", EpsGreedy(agent, eps, n_actions))):
            result = evaluate(policy, spec.env, episodes, seed=eval_seed(t.seed), **env_options(t))
            row[name] = {"return_mean": round(result["eval/return_mean"], 3),
                         "len_mean": round(result["eval/len_mean"], 1)}
        print(json.dumps(row), flush=True)
        rows.append(row)
    return rows


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--steps", type=int, default=300_000)
    parser.add_argument("--seeds", type=int, nargs="+", default=[0])
    parser.add_argument("--every", type=int, default=50_000)
    parser.add_argument("--episodes", type=int, default=30)
    parser.add_argument("--eps", type=float, default=0.05)
    parser.add_argument("--runs", default="runs/minigrid_doorkey")
    parser.add_argument("--out", default=os.path.join(os.path.dirname(__file__), "results",
                                                      "minigrid_doorkey.json"))
    args = parser.parse_args()
    import rlplaybook

    out = {"env": DOORKEY, "steps": args.steps, "episodes_per_eval": args.episodes, "seeds": {}}
    if os.path.isfile(args.out):  # keep the seeds of earlier invocations with the same settings
        with open(args.out) as f:
            earlier = json.load(f)
        if (earlier.get("steps"), earlier.get("episodes_per_eval")) == (args.steps, args.episodes):
            out["seeds"] = earlier["seeds"]
    for seed in args.seeds:
        run_dir = os.path.join(args.runs, f"seed{seed}")
        start = time.perf_counter()
        summary = rlplaybook.train("ppo", DOORKEY, steps=args.steps, run_dir=run_dir, seed=seed,
                                   overwrite=True, console=False, torch_threads=1, progress="off",
                                   tensorboard=False, checkpoint_every=args.every, keep_checkpoints=100,
                                   eval_every=args.every,
                                   eval_deterministic=True)  # the preset samples; "final_greedy" is greedy
        wall = time.perf_counter() - start
        print(json.dumps({"seed": seed, "final_greedy": summary["eval/return_mean"],
                          "fps": summary["time/fps"], "wall_s": round(wall, 1)}), flush=True)
        out["seeds"][str(seed)] = {"final_greedy_return": summary["eval/return_mean"],
                              "final_greedy_len": summary["eval/len_mean"],
                              "fps": round(summary["time/fps"], 1), "wall_s": round(wall, 1),
                              "checkpoints": evaluate_checkpoints(run_dir, args.episodes, args.eps)}
    os.makedirs(os.path.dirname(args.out), exist_ok=True)
    with open(args.out, "w") as f:
        json.dump(out, f, indent=1)


if __name__ == "__main__":
    main()
