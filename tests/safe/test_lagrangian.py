"""The Lagrange multiplier update, reading costs from vector-env infos, the penalised reward,
the cost metrics, evaluation's constraint report, the hazard env, and bad inputs."""

from __future__ import annotations

import json

import gymnasium as gym
import numpy as np
import pytest
from gymnasium.vector import AutoresetMode

from rlplaybook.core.agent import Transition
from rlplaybook.core.errors import ConfigError, EnvError
from rlplaybook.envs.hazard import HazardEnv
from rlplaybook.experiment import run
from rlplaybook.experiment.transitions import TransitionPipeline
from rlplaybook.safe.costs import step_costs
from rlplaybook.safe.lagrange import LagrangeMultiplier
from rlplaybook.safe.wrapper import LagrangianTransform


# ---- the multiplier ------------------------------------------------------------------------
def test_multiplier_is_projected_gradient_ascent_on_the_violation():
    lam = LagrangeMultiplier(cost_limit=1.0, lr=0.1)
    assert lam.update([3.0, 2.0]) == pytest.approx(0.15)  # 0 + 0.1 (2.5 - 1)
    assert lam.update([1.5]) == pytest.approx(0.2)
    assert lam.update([0.0]) == pytest.approx(0.1)  # satisfied: lambda falls
    assert lam.update([0.0, 0.0]) == 0.0  # [.]_+ : never negative
    assert lam.update([0.0]) == 0.0
    capped = LagrangeMultiplier(cost_limit=0.0, lr=1.0, init=0.5, max_value=2.0)
    assert capped.update([10.0]) == 2.0
    again = LagrangeMultiplier(cost_limit=0.0, lr=1.0)
    again.load_state_dict(capped.state_dict())
    assert again.value == 2.0 and again.updates == 1


# ---- costs from infos ----------------------------------------------------------------------
class Costly(gym.Env):
    observation_space = gym.spaces.Discrete(4)
    action_space = gym.spaces.Discrete(2)

    def reset(self, seed=None, options=None):
        self.t = 0
        return 0, {"cost": 0.0}

    def step(self, action):
        self.t += 1
        return self.t, 0.0, self.t >= 2, False, {"cost": float(self.t)}


def test_step_costs_reads_the_final_info_of_finished_episodes():
    envs = gym.vector.SyncVectorEnv([Costly, Costly], autoreset_mode=AutoresetMode.SAME_STEP)
    envs.reset(seed=0)
    _, _, term, trunc, info = envs.step(np.zeros(2, int))
    np.testing.assert_array_equal(step_costs(info, term | trunc), [1.0, 1.0])
    _, _, term, trunc, info = envs.step(np.zeros(2, int))
    assert (term | trunc).all() and info["cost"].tolist() == [0.0, 0.0]  # the reset's info
    np.testing.assert_array_equal(step_costs(info, term | trunc), [2.0, 2.0])
    with pytest.raises(EnvError, match=r"info\['cost'\]"):
        step_costs({}, np.zeros(2, bool), "CartPole-v1")


# ---- the wrapper ---------------------------------------------------------------------------
class Recorder:
    name = "rec"

    def __init__(self):
        self.rewards = []

    def act(self, obs, deterministic=False):
        return np.zeros(len(obs), dtype=np.int64)

    def observe(self, t):
        self.rewards.append(np.asarray(t.reward))

    def update(self):
        return {"x/loss": 0.0}

    def state_dict(self):
        return {}

    def load_state_dict(self, state):
        pass


def step(reward, cost, done):
    """A vector step as SAME_STEP autoreset reports it: a finished env's cost in final_info."""
    n = len(reward)
    done, cost = np.asarray(done, bool), np.asarray(cost, float)
    info = {"cost": np.where(done, 0.0, cost)}
    if done.any():
        info["final_info"] = {"cost": np.where(done, cost, 0.0), "_cost": done}
    return Transition(np.zeros(n), np.zeros(n), np.asarray(reward, float), np.zeros(n), done,
                      np.zeros(n, bool), info)


def test_wrapper_penalises_with_lambda_and_steps_it_from_finished_episodes():
    inner = Recorder()
    lam = LagrangeMultiplier(cost_limit=1.0, lr=0.5, init=0.2)
    agent = TransitionPipeline(inner, [LagrangianTransform(lam, n_envs=2, episodes_per_update=2)])
    agent.observe(step([1.0, 1.0], [1.0, 0.0], [False, False]))
    np.testing.assert_allclose(inner.rewards[-1], [1.0 - 0.2, 1.0])
    agent.observe(step([0.0, 0.0], [2.0, 0.0], [True, False]))  # env 0: cost return 3
    assert lam.value == pytest.approx(0.2)  # one episode: not yet
    agent.observe(step([0.0, 0.0], [0.0, 1.0], [False, True]))  # env 1: cost return 1
    assert lam.value == pytest.approx(0.2 + 0.5 * (2.0 - 1.0))
    np.testing.assert_allclose(inner.rewards[-1], [0.0, -0.2])  # this step used the old lambda
    m = agent.update()
    assert m["x/loss"] == 0.0
    assert m["cost/return"] == pytest.approx(2.0)
    assert m["cost/rate"] == pytest.approx(4.0 / 6)
    assert m["lagrange/lambda"] == pytest.approx(0.7)
    state = agent.state_dict()
    fresh = LagrangianTransform(LagrangeMultiplier(1.0, 0.5), 2, 2)
    TransitionPipeline(Recorder(), [fresh]).load_state_dict(state)
    assert fresh.lam == pytest.approx(0.7)


# ---- the env -------------------------------------------------------------------------------
def test_hazard_shortcut_costs_its_length_and_the_detour_is_free():
    env = HazardEnv()
    env.reset(seed=0)
    costs, rewards = [], []
    for a in [1] * 6:  # straight right through the middle row
        _, r, term, _, info = env.step(a)
        costs.append(info["cost"])
        rewards.append(r)
    assert term and sum(costs) == env.hazard_len == 3
    assert sum(rewards) == pytest.approx(1.0 - 6 * 0.05)
    env.reset(seed=0)
    costs, rewards = [], []
    for a in [1, 0, 1, 1, 1, 1, 2, 1]:  # right, up, along the top, down, right
        _, r, term, _, info = env.step(a)
        costs.append(info["cost"])
        rewards.append(r)
    assert term and sum(costs) == 0 and sum(rewards) == pytest.approx(1.0 - 8 * 0.05)
    with pytest.raises(ConfigError, match="rows"):
        HazardEnv(rows=4)


# ---- through a run -------------------------------------------------------------------------
def test_a_constrained_run_logs_cost_metrics_and_evaluates_the_constraint(tmp_path):
    spec = run.resolve("ppo", "rlplaybook/Hazard-v0",
                       sets={"cost_limit": 0.5, "n_envs": 2, "n_steps": 32, "eval_every": 128,
                             "eval_episodes": 3, "tensorboard": False, "lagrange_episodes": 1},
                       flags={"total_steps": 256})
    summary, run_dir = run.train(spec, str(tmp_path / "r"), console=False)
    rows = [json.loads(x) for x in open(f"{run_dir}/metrics.jsonl")]
    updates = [r for r in rows if "ppo/policy_loss" in r]
    assert updates and all({"cost/rate", "lagrange/lambda"} <= set(r) for r in updates)
    assert any("cost/return" in r for r in updates)
    evals = [r for r in rows if "eval/cost_return" in r]
    assert len(evals) == 2  # at 128 and at the end (256)
    assert {"eval/cost_return", "eval/cost_satisfied", "eval/return_mean"} <= set(summary)
    assert 0.0 <= summary["eval/cost_satisfied"] <= 1.0
    assert all("eval/return_mean" in r for r in evals)  # one evaluation, one line
    again = run.evaluate_run(run_dir)  # `rlplaybook eval` reports the same constraint metrics
    assert again["eval/cost_return"] == summary["eval/cost_return"]


def test_greedy_eval_cost_matches_a_hand_count(tmp_path):
    """A policy that always goes right crosses the 3 hazard cells: eval/cost_return = 3."""
    spec = run.resolve("random", "rlplaybook/Hazard-v0", sets={"cost_limit": 1.0, "eval_episodes": 5,
                                                               "tensorboard": False},
                       flags={"total_steps": 20})
    from rlplaybook.experiment.evaluation import evaluate
    from rlplaybook.experiment.extensions import build_extensions

    (ext,) = [e for e in build_extensions(spec) if e.key == "constraint"]

    class Right:
        def act(self, obs, deterministic=False):
            return np.ones(len(obs), dtype=np.int64)

    result = evaluate(Right(), spec.env, 5, seed=0, observers=ext.eval_observers())
    assert result["eval/episodes"] == 5
    assert result["eval/cost_return"] == 3.0 and result["eval/cost_satisfied"] == 0.0
    # summed per counted episode, whatever the number of parallel slots
    three = evaluate(Right(), spec.env, 3, seed=0, observers=ext.eval_observers(), prefix="x")
    assert (three["x/episodes"], three["x/cost_return"]) == (3, 3.0)


# ---- bad inputs ----------------------------------------------------------------------------
def test_cost_limit_on_an_env_without_costs_is_refused_before_anything_is_written(tmp_path):
    spec = run.resolve("ppo", "CartPole-v1", sets={"cost_limit": 1.0}, flags={"total_steps": 64})
    with pytest.raises(EnvError, match=r"info\['cost'\].*CartPole-v1"):
        run.train(spec, str(tmp_path / "r"), console=False)
    assert not (tmp_path / "r").exists()


@pytest.mark.parametrize("key, value, match", [
    ("cost_limit", "-1", "cost_limit"),
    ("lagrangian_lr", "0", "lagrangian_lr"),
    ("lagrange_episodes", "0", "lagrange_episodes"),
    ("lagrange_int", "1", "lagrange_init"),
])
def test_bad_constraint_settings_are_config_errors(key, value, match):
    with pytest.raises(ConfigError, match=match):
        run.resolve("ppo", "rlplaybook/Hazard-v0", sets={key: value})
