"""The `shaping` extension: config errors, terminal handling, logged shares, and a learning
test (Q-learning on a sparse 10x10 grid solves sooner with the distance potential)."""

from __future__ import annotations

import json

import numpy as np
import pytest

from rlplaybook.core.agent import Transition
from rlplaybook.core.errors import ConfigError, EnvError
from rlplaybook.envs.gridworld import GridWorldEnv
from rlplaybook.experiment import run
from rlplaybook.experiment.transitions import TransitionPipeline
from rlplaybook.shaping.extension import ShapingConfig, ShapingTransform
from rlplaybook.tabular.dp import value_iteration
from rlplaybook.tabular.mdp import MDP

QUIET = {"tensorboard": False, "progress": "off"}


def potential_times(k):
    return lambda obs: k * np.asarray(obs, dtype=np.float64)


class Recorder:
    name = "recorder"

    def __init__(self):
        self.rewards = []

    def observe(self, t):
        self.rewards.append(np.asarray(t.reward).copy())

    def update(self):
        return {"loss": 1.0}

    def state_dict(self):
        return {}

    def load_state_dict(self, state):
        pass


def step(obs, nxt, reward, terminated, truncated):
    n = len(obs)
    return Transition(np.asarray(obs), np.zeros(n, np.int64), np.asarray(reward, np.float64),
                      np.asarray(nxt), np.asarray(terminated), np.asarray(truncated), {})


def test_terminal_potential_is_zero_and_truncation_keeps_it():
    cfg = ShapingConfig(shaping="function", shaping_alpha=1.0, shaping_schedule="constant")
    inner = Recorder()
    agent = TransitionPipeline(inner, [ShapingTransform(potential_times(1.0), 0.9, cfg, total_steps=100)])
    # Phi(s) = s: envs 0/1/2 go 2 -> 5 (running), terminated, truncated
    agent.observe(step([2, 2, 2], [5, 5, 5], [1.0, 1.0, 1.0], [False, True, False], [False, False, True]))
    np.testing.assert_allclose(inner.rewards[-1], [1 + 0.9 * 5 - 2, 1 + 0 - 2, 1 + 0.9 * 5 - 2])
    metrics = agent.update()
    assert metrics["loss"] == 1.0 and metrics["shaping/alpha"] == 1.0
    shaped = np.array([2.5, -2.0, 2.5])
    assert metrics["shaping/shaped_share"] == pytest.approx(np.abs(shaped).sum() / (np.abs(shaped).sum() + 3))
    assert metrics["shaping/true_reward_mean"] == pytest.approx(1.0)
    assert metrics["shaping/shaped_reward_mean"] == pytest.approx(shaped.mean())


def test_alpha_anneals_to_zero_and_the_true_reward_comes_back():
    cfg = ShapingConfig(shaping="function", shaping_alpha=1.0, shaping_anneal_fraction=0.5)
    inner = Recorder()
    stage = ShapingTransform(potential_times(1.0), 1.0, cfg, total_steps=20)
    agent = TransitionPipeline(inner, [stage])
    for _ in range(10):
        agent.observe(step([1], [3], [0.5], [False], [False]))
    early = agent.update()["shaping/shaped_share"]
    assert early > 0.3  # steps 0-9: alpha 1 -> 0
    for _ in range(3000):
        agent.observe(step([1], [3], [0.5], [False], [False]))
    assert stage.alpha == 0.0
    assert inner.rewards[-1][0] == pytest.approx(0.5)  # shaping has gone
    assert inner.rewards[0][0] == pytest.approx(0.5 + 0.9 * 3 - 1.0)  # a_1 = 0.9 on s', a_0 = 1 on s
    late = agent.update()["shaping/shaped_share"]
    assert late < 0.1 * early  # the share decays with the ~1000-step window
    state = agent.state_dict()
    fresh = ShapingTransform(potential_times(1.0), 1.0, cfg, total_steps=20)
    TransitionPipeline(Recorder(), [fresh]).load_state_dict(state)
    assert fresh.steps == 3010 and fresh.alpha == 0.0  # a resumed run continues the schedule


@pytest.mark.parametrize("sets, message", [
    ({"shaping": "distanse"}, r"unknown value for 'shaping': 'distanse'; did you mean 'distance'"),
    ({"shaping": "distance", "shaping_alpha": -1}, r"'shaping_alpha': value -1.0 is out of range"),
    ({"shaping": "distance", "shaping_anneal_fraction": 0}, r"shaping_anneal_fraction"),
    ({"shaping": "function"}, r"shaping='function' needs shaping_function"),
    ({"shaping": "function", "shaping_function": "nomodule"}, r"is not 'module:function'"),
    ({"shaping": "function", "shaping_function": "numpy:no_such"}, r"cannot be imported"),
    ({"shaping": "distance", "shaping_function": "numpy:abs"}, r"shaping_function is set but"),
    ({"shaping": "distance", "shaping_schedule": "exponential"}, r"needs shaping_alpha > 0 and"),
])
def test_bad_shaping_settings_are_one_line_config_errors(sets, message, tmp_path):
    with pytest.raises(ConfigError, match=message):
        spec = run.resolve("q-learning", "rlplaybook/GridWorld-v0", sets={**sets, **QUIET})
        run.train(spec, str(tmp_path / "r"), console=False)
    assert not (tmp_path / "r").exists()


def test_distance_needs_a_goal_env_and_value_needs_values(tmp_path):
    with pytest.raises(EnvError, match=r"shaping='distance' needs a goal env .*CartPole-v1"):
        run.train(run.resolve("random", "CartPole-v1", sets={"shaping": "distance", **QUIET}),
                  str(tmp_path / "a"), console=False)
    with pytest.raises(ConfigError, match=r"shaping='value' needs an agent with value estimates.*'random'"):
        run.train(run.resolve("random", "CartPole-v1", sets={"shaping": "value", **QUIET}),
                  str(tmp_path / "b"), console=False)
    assert not (tmp_path / "a").exists() and not (tmp_path / "b").exists()


def test_value_potential_runs_with_ppo_and_logs_the_share(tmp_path):
    spec = run.resolve("ppo", "CartPole-v1", sets={"shaping": "value", "n_steps": 64, "n_envs": 2,
                                                   "batch_size": 64, "n_epochs": 1, **QUIET},
                       flags={"total_steps": 512})
    run.train(spec, str(tmp_path / "r"), console=False)
    rows = [json.loads(x) for x in open(tmp_path / "r" / "metrics.jsonl")]
    shares = [r["shaping/shaped_share"] for r in rows if "shaping/shaped_share" in r]
    alphas = [r["shaping/alpha"] for r in rows if "shaping/alpha" in r]
    assert len(shares) >= 3 and all(0.0 <= s <= 1.0 for s in shares)
    assert alphas[0] > alphas[-1] == pytest.approx(0.0)  # annealed to 0 by half-way


BUDGET = 10_000
N = 10  # sparse 10x10 grid: reward 1 only in the far corner, 0 elsewhere
GRID = {"env_kwargs": {"size": [N, N], "goals": [[N - 1, N - 1, 1.0]]}, "alpha": 0.5, "epsilon": 0.1,
        "gamma": 0.99, "eval_every": 500, "eval_episodes": 1, **QUIET}


def solve_grid(tmp_path, seed, shaping):
    sets = {**GRID, "seed": seed}
    if shaping:
        sets.update({"shaping": "distance", "shaping_alpha": 1.0, "shaping_schedule": "constant"})
    spec = run.resolve("q-learning", "rlplaybook/GridWorld-v0", sets=sets, flags={"total_steps": BUDGET})
    _, run_dir = run.train(spec, str(tmp_path / f"{shaping}-{seed}"), console=False)
    rows = [json.loads(x) for x in open(f"{run_dir}/metrics.jsonl")]
    evals = [r for r in rows if "eval/return_mean" in r]
    # first evaluation where the greedy policy walks a shortest path (2 (N - 1) moves) to the goal
    solved_at = next((r["time/steps"] for r in evals
                      if r["eval/return_mean"] == 1.0 and r["eval/len_mean"] == 2 * (N - 1)), None)
    _, agent, _ = run.load_run(run_dir)
    return solved_at, evals[-1], agent


@pytest.mark.slow
@pytest.mark.parametrize("seed", [0, 1, 2])
def test_distance_shaping_solves_a_sparse_grid_sooner_with_the_same_optimal_policy(tmp_path, seed):
    plain_at, plain_final, plain_agent = solve_grid(tmp_path, seed, False)
    shaped_at, shaped_final, shaped_agent = solve_grid(tmp_path, seed, True)
    # measured (steps to the first optimal greedy evaluation, seeds 0 / 1 / 2): plain 7500 /
    # 6500 / not within the 10,000-step budget, shaped 3000 / 500 / 500. A plain run that never
    # solves counts as the budget; the final greedy policies that walk a shortest path (shaped:
    # every seed) must be optimal in the unshaped MDP, as potential-based shaping promises.
    print(f"seed {seed}: greedy shortest path first at {plain_at} steps plain, {shaped_at} shaped")
    assert shaped_at is not None
    assert shaped_at <= 0.5 * (plain_at if plain_at is not None else BUDGET)
    env = GridWorldEnv(size=(N, N), goals={(N - 1, N - 1): 1.0})
    optimal = value_iteration(MDP.from_gymnasium(env, gamma=0.99), tol=1e-10)
    finals = [(shaped_final, shaped_agent)] + ([(plain_final, plain_agent)] if plain_at is not None else [])
    for final, agent in finals:
        assert final["eval/return_mean"] == 1.0 and final["eval/len_mean"] == 2 * (N - 1)
        s = 0  # every greedy action along the final path is optimal in the unshaped MDP
        while s != N * N - 1:
            a = int(np.argmax(agent.Q[s]))
            assert optimal.Q[s, a] == pytest.approx(optimal.V[s], abs=1e-9)
            s = int(env.P[s][a][0][1])
