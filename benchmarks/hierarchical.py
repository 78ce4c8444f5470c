"""Options on Four Rooms: the three measured claims of docs/hierarchical.md.

    python benchmarks/hierarchical.py [--part planning learning transfer] [--out FILE]

1. planning: SMDP value iteration sweeps (sup-norm change <= tol, from V = 0) with the
   primitive actions alone, the hallway options alone, and both (Sutton, Precup & Singh
   1999, Fig. 7), goal G1 (east hallway) and an interior goal; plus the sweeps until V is
   within 1% of V* in every state.
2. learning: episodes until the greedy (interruption) policy's exact expected return from
   the uniform start is within 10% of optimal, intra-option Q-learning with hallway options
   + primitives vs flat Q-learning (intra-option Q-learning on the primitives, which is
   one-step Q-learning), seeds 0-2, budget 1500 episodes; SMDP Q-learning alongside.
3. transfer: option-critic (4 options) vs flat actor-critic (option-critic with 1 option,
   same step sizes) on Four Rooms, goal in the east hallway for 500 episodes, then moved to
   a random cell of the south-east room (drawn from the seed); episodes after the move until
   the 50-episode moving average of steps-to-goal is within 10% of the optimal expected
   steps (exact, from the MDP), seeds 0-4, 500 episodes after the move.
Seeds are fixed here, before any result was seen. Results: benchmarks/results/hierarchical.json.
"""

from __future__ import annotations

import argparse
import json
import platform
import statistics
import time
import warnings
from pathlib import Path

import numpy as np
from gymnasium.spaces import Discrete

from rlplaybook.envs.fourrooms import FourRoomsEnv
from rlplaybook.hierarchy import option_set, smdp_value_iteration
from rlplaybook.hierarchy.evaluation import GapJudge, episodes_to_gap, run_episodes, start_distribution
from rlplaybook.hierarchy.learners import IntraOptionQLearning, OptionQConfig, SMDPQLearning
from rlplaybook.hierarchy.option_critic import OptionCritic, OptionCriticConfig
from rlplaybook.tabular import MDP, value_iteration

TOL = 1e-6
GAP = 0.10
LEARN_SEEDS, LEARN_EPISODES = (0, 1, 2), 1500
TRANSFER_SEEDS, PHASE_EPISODES, WINDOW, WITHIN = (0, 1, 2, 3, 4), 500, 50, 0.10
MAX_STEPS = 1000


def planning() -> dict:
    out = {}
    for label, goal in (("G1 east hallway (7, 9)", (7, 9)), ("interior (9, 9)", (9, 9))):
        env = FourRoomsEnv(goal=goal)
        mdp = MDP.from_gymnasium(env, gamma=0.9)
        V_star = value_iteration(mdp, tol=1e-12).V
        row = {}
        for name in ("primitives", "hallways", "hallways+primitives"):
            options = option_set(name, env, mdp.n_states, mdp.n_actions, mdp.terminal)
            result = smdp_value_iteration(mdp, options, tol=TOL)
            within = None
            if name != "hallways":
                warnings.simplefilter("ignore", RuntimeWarning)  # each short run stops before tol on purpose
                for sweeps in range(1, result.sweeps + 1):
                    V = smdp_value_iteration(mdp, options, tol=1e-300, max_sweeps=sweeps).V
                    if np.all(np.abs(V - V_star) <= 0.01 * np.abs(V_star) + 1e-12):
                        within = sweeps
                        break
            row[name] = {"sweeps": result.sweeps, "sweeps_within_1pct_of_V*": within,
                         "max_abs_error_vs_V*": float(np.abs(result.V - V_star).max())}
        out[label] = row
        print(label, json.dumps(row), flush=True)
    return out


def learning() -> dict:
    env = FourRoomsEnv()
    mdp = MDP.from_gymnasium(env, gamma=0.9)
    judge = GapJudge(mdp, start_distribution(env, mdp.n_states))
    out = {}
    for label, cls, options, interrupt in (
            ("intra-option Q-learning, hallways+primitives", IntraOptionQLearning, "hallways+primitives",
             True),
            ("flat Q-learning (primitives)", IntraOptionQLearning, "primitives", True),
            ("SMDP Q-learning, hallways+primitives (options run to termination)", SMDPQLearning,
             "hallways+primitives", False)):
        per_seed = {}
        for seed in LEARN_SEEDS:
            agent = cls(OptionQConfig(option_set=options), Discrete(env.n_states), Discrete(4), 1, seed)
            agent.bind_env(env)
            start = time.perf_counter()
            reached, gaps = episodes_to_gap(agent, env, judge, GAP, LEARN_EPISODES, seed, interrupt=interrupt)
            per_seed[seed] = {"episodes_to_gap": reached, "final_gap": gaps[-1], "min_gap": min(gaps),
                              "seconds": round(time.perf_counter() - start, 1)}
            print(label, seed, per_seed[seed], flush=True)
        reached = [v["episodes_to_gap"] if v["episodes_to_gap"] is not None else float("inf")
                   for v in per_seed.values()]
        out[label] = {"per_seed": per_seed, "median_episodes_to_gap": _finite(statistics.median(reached))}
    return out


def _finite(value: float) -> float | None:
    return None if value == float("inf") else value


def optimal_steps(env: FourRoomsEnv) -> float:
    """Expected steps to the goal from the uniform start under the steps-optimal policy."""
    steps_env = FourRoomsEnv(goal=env.goal, step_reward=-1.0, goal_reward=0.0)
    mdp = MDP.from_gymnasium(steps_env, gamma=1.0)
    V = value_iteration(mdp, tol=1e-10).V
    return float(-(start_distribution(steps_env, mdp.n_states) @ V))


def transfer(xi: float = 0.0) -> dict:
    out = {}
    arms = (("option-critic, 4 options", 4), ("flat actor-critic (1 option)", 1))
    for label, n_options in arms if xi == 0.0 else arms[:1]:  # xi never matters with one option
        per_seed = {}
        for seed in TRANSFER_SEEDS:
            env = FourRoomsEnv()
            agent = OptionCritic(OptionCriticConfig(n_options=n_options, xi=xi), Discrete(env.n_states),
                                 Discrete(4), 1, seed)
            start = time.perf_counter()
            before = run_episodes(agent, env, PHASE_EPISODES, seed, max_steps=MAX_STEPS)
            rng = np.random.default_rng(seed)
            cells = [env.cell_of(s) for s in env.room_states("south-east")]
            goal = cells[int(rng.integers(len(cells)))]
            env.set_goal(goal)
            best = optimal_steps(env)
            after = np.array(run_episodes(agent, env, PHASE_EPISODES, seed + 10_000, max_steps=MAX_STEPS))
            moving = np.convolve(after, np.ones(WINDOW) / WINDOW, mode="valid")
            ok = np.flatnonzero(moving <= (1 + WITHIN) * best)
            per_seed[seed] = {
                "new_goal": list(goal), "optimal_steps": round(best, 2),
                "episodes_to_within_10pct": int(ok[0] + WINDOW) if ok.size else None,
                "final_moving_average_steps": round(float(moving[-1]), 2),
                "best_moving_average_steps": round(float(moving.min()), 2),
                "before_move_final_moving_average": round(float(np.mean(before[-WINDOW:])), 2),
                "seconds": round(time.perf_counter() - start, 1),
            }
            print(label, seed, per_seed[seed], flush=True)
        reached = [float("inf") if v["episodes_to_within_10pct"] is None else v["episodes_to_within_10pct"]
                   for v in per_seed.values()]
        out[label] = {"per_seed": per_seed,
                      "median_episodes_to_within_10pct": _finite(statistics.median(reached))}
    return out


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--part", nargs="+", default=["planning", "learning", "transfer"],
                        choices=["planning", "learning", "transfer"])
    parser.add_argument("--out", default=str(Path(__file__).parent / "results" / "hierarchical.json"))
    parser.add_argument("--xi", type=float, default=0.0,
                        help="termination regulariser of the transfer part (not 0: option-critic only, "
                             "stored as transfer_xi=<value>)")
    args = parser.parse_args()
    path = Path(args.out)
    results = json.loads(path.read_text()) if path.exists() else {}
    parts = {"planning": planning, "learning": learning, "transfer": transfer}
    for part in args.part:
        if part == "transfer" and args.xi != 0.0:
            results[f"transfer_xi={args.xi:g}"] = transfer(args.xi)
        else:
            results[part] = parts[part]()
    results["machine"] = {"python": platform.python_version(),
                          "processor": platform.processor() or platform.machine()}
    path.write_text(json.dumps(results, indent=2) + "\n")
    print(f"wrote {path}")


if __name__ == "__main__":
    main()
