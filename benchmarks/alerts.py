"""Alerts on healthy runs and on deliberately broken ones (issue 13, item 7).

    .venv/bin/python benchmarks/alerts.py                  # every run below, seed 0
    .venv/bin/python benchmarks/alerts.py --only broken    # the broken runs only
    .venv/bin/python benchmarks/alerts.py --table          # the table from the saved JSON

Healthy: the shipped presets at their own budget, which
learn their task on every seed in docs/robustness.md. An alert there is a false alarm.
Broken: one preset with one thing wrong, and the rule that describes that fault. Each run is
`run.train` with the preset and the listed fields on top, seed 0, one torch thread; what is
recorded is summary.json's `alerts/by_rule` and final greedy return. Results go to
benchmarks/results/alerts.json (re-runs replace only their own entries).
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from pathlib import Path

import gymnasium as gym

sys.path.insert(0, str(Path(__file__).resolve().parent))
from results_store import ResultsFile, train_to_end  # noqa: E402

RESULTS = Path(__file__).resolve().parent / "results" / "alerts.json"


class ScaleReward(gym.RewardWrapper):
    """r -> scale * r: the 'reward scale x 1000' fault (imported by `env_wrappers` as
    `alerts:ScaleReward`, this file's directory being on sys.path when it runs)."""

    def __init__(self, env: gym.Env, scale: float = 1000.0) -> None:
        super().__init__(env)
        self.scale = scale

    def reward(self, reward):
        return self.scale * reward


X1000 = {"env_wrappers": [{"name": "alerts:ScaleReward", "kwargs": {"scale": 1000.0}}]}

HEALTHY = [  # (algo, env, fields on top of the preset)
    ("ppo", "CartPole-v1", {}),
    ("ppo", "Acrobot-v1", {}),
    ("ppo", "Pendulum-v1", {}),
    ("a2c", "CartPole-v1", {}),
    ("reinforce", "CartPole-v1", {}),
    ("dqn", "CartPole-v1", {}),
    ("dqn", "Acrobot-v1", {}),
    ("dqn", "MountainCar-v0", {}),
    ("sac", "Pendulum-v1", {}),
    ("td3", "Pendulum-v1", {}),
]

BROKEN = [  # (algo, env, fields, the fault, the rule that should fire)
    ("ppo", "CartPole-v1", {"lr": 0.1, "total_steps": 30_000}, "lr x 100", "kl_spike"),
    ("ppo", "Pendulum-v1", {"ent_coef": 0.0, "log_std_init": -6.0, "total_steps": 30_000},
     "entropy coefficient 0, log_std_init -6", "entropy_collapse"),
    ("ppo", "CartPole-v1", {"vf_coef": 0.0, "total_steps": 30_000}, "vf_coef 0 (critic never trains)",
     "negative_ev"),
    ("a2c", "CartPole-v1", {"vf_coef": 0.0, "total_steps": 30_000}, "vf_coef 0 (critic never trains)",
     "negative_ev"),
    ("ppo", "CartPole-v1", {**X1000, "total_steps": 30_000}, "reward scale x 1000", "clip_fraction"),
    ("dqn", "CartPole-v1", {"lr": 0.23, "total_steps": 20_000}, "lr x 100", "critic_spike"),
    ("sac", "Pendulum-v1", {**X1000, "total_steps": 5_000}, "reward scale x 1000", "alpha_high"),
]


def run_one(algo: str, env: str, fields: dict, seed: int = 0) -> dict:
    start = time.perf_counter()
    done = train_to_end(algo, env, {"tensorboard": False, "progress": "off", "alert_print": False, **fields},
                        {"seed": seed})
    return {"algo": algo, "env": env, "fields": {k: v for k, v in fields.items() if k != "env_wrappers"},
            "reward_scale": 1000.0 if "env_wrappers" in fields else 1.0, "seed": seed,
            "budget": done.total_steps, "final": round(done.summary["eval/return_mean"], 2),
            "alerts": done.summary.get("alerts/by_rule", {}),
            "first_alerts": [{"step": a["time/steps"], "rule": a["rule"], "message": a["message"]}
                             for a in done.alerts[:3]],
            "wall_s": round(time.perf_counter() - start, 1)}


def _key(r: dict) -> tuple:
    return r["kind"], r["algo"], r["env"], json.dumps(r["fields"], sort_keys=True), r["reward_scale"]


STORE = ResultsFile(RESULTS, _key, sort=False)  # the table keeps the order runs were listed in


def table(results: list[dict]) -> str:
    lines = ["| kind | algo | env | change | budget | final | alerts | expected | verdict |",
             "| --- | --- | --- | --- | --- | --- | --- | --- | --- |"]
    for r in results:
        change = r.get("fault") or ", ".join(f"{k}={v}" for k, v in r["fields"].items()) or "preset"
        alerts = ", ".join(f"{k} {v}" for k, v in sorted(r["alerts"].items())) or "none"
        expected = r.get("expected") or "none"
        ok = (not r["alerts"]) if r["kind"] == "healthy" else (expected in r["alerts"])
        lines.append(f"| {r['kind']} | {r['algo']} | {r['env']} | {change} | {r['budget']:,} | "
                     f"{r['final']:g} | {alerts} | {expected} | {'ok' if ok else 'NOT MET'} |")
    return "\n".join(lines)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--only", choices=["healthy", "broken"], default=None)
    parser.add_argument("--table", action="store_true", help="print the table of the saved results only")
    args = parser.parse_args()
    if args.table:
        print(table(STORE.load()))
        return
    jobs = [("healthy", a, e, f, None, None) for a, e, f in HEALTHY] if args.only != "broken" else []
    if args.only != "healthy":
        jobs += [("broken", a, e, f, fault, rule) for a, e, f, fault, rule in BROKEN]
    merged = STORE.load()
    for kind, algo, env, fields, fault, rule in jobs:
        r = {"kind": kind, **run_one(algo, env, fields), "fault": fault, "expected": rule}
        merged = STORE.upsert([r])  # saved as each run ends
        print(f"{kind} {algo} {env} {fault or ''}: alerts {r['alerts']}, final {r['final']}, "
              f"{r['wall_s']} s", file=sys.stderr, flush=True)
    print(table(merged))


if __name__ == "__main__":
    main()
