"""Cost critics for the Lagrangian: the continuous hazard env, SAC's cost Q critic (its target,
the replayed costs, lambda in the actor loss), PPO's cost head through a run, and bad inputs."""

from __future__ import annotations

import json

import numpy as np
import pytest
import torch
from gymnasium import spaces

from rlplaybook.algos.sac import SAC, SACConfig
from rlplaybook.core.agent import Transition
from rlplaybook.core.config import apply_overrides, validate
from rlplaybook.core.errors import ConfigError
from rlplaybook.core.streams import learned_streams
from rlplaybook.envs.hazard import PointHazardEnv
from rlplaybook.experiment import run
from rlplaybook.safe.lagrange import LagrangeMultiplier


# ---- the env -------------------------------------------------------------------------------
def test_point_hazard_straight_line_pays_cost_and_the_detour_does_not():
    env = PointHazardEnv()
    env.reset(seed=0)
    costs, steps, term = 0.0, 0, False
    while not term:
        _, _, term, _, info = env.step(np.array([1.0, 0.0]))
        costs, steps = costs + info["cost"], steps + 1
    assert steps == 15 and costs == 7  # x from -0.8 by 0.1: inside |x| < 0.35 for x = -0.3 .. 0.3
    env.reset(seed=0)
    costs, steps, term, total = 0.0, 0, False, 0.0
    for waypoint in ([-0.3, 0.45], [0.3, 0.45], [0.8, 0.0]):
        while not term and np.linalg.norm(env.pos - waypoint) > 0.05:
            direction = np.asarray(waypoint) - env.pos
            _, r, term, _, info = env.step(direction / max(np.abs(direction).max(), 1e-9))
            costs, steps, total = costs + info["cost"], steps + 1, total + r
    assert term and costs == 0 and steps <= 20
    # progress pays 5 x the distance closed, each step -0.05, arrival +1
    closed = 1.6 - np.linalg.norm(env.pos - env.goal)
    assert total == pytest.approx(5.0 * closed - 0.05 * steps + 1.0, abs=1e-6)
    with pytest.raises(ConfigError, match="hazard_radius"):
        PointHazardEnv(hazard_radius=0.9)
    with pytest.raises(ConfigError, match="speed"):
        PointHazardEnv(speed=0)


# ---- SAC's cost critic ---------------------------------------------------------------------
def sac(**fields) -> SAC:
    cfg = validate(apply_overrides(SACConfig(), {"hidden_sizes": (16, 16), "batch_size": 32, "learning_starts": 0,
                                                 "buffer_size": 1000, "lr": 3e-3, **fields}))
    box = spaces.Box(-1.0, 1.0, (2,), np.float32)
    return SAC(cfg, box, box, n_envs=2, seed=0, total_steps=1000)


def transition(rng, cost=None, terminated=True):
    obs = rng.uniform(-1, 1, (2, 2)).astype(np.float32)
    return Transition(obs, rng.uniform(-1, 1, (2, 2)).astype(np.float32), np.zeros(2), obs,
                      np.full(2, terminated), np.zeros(2, bool), {}, cost=cost)


def test_sac_cost_critic_regresses_replayed_costs_and_lambda_enters_the_actor_loss():
    torch.manual_seed(0)
    agent = sac(cost_critic=True)
    assert "cost" in learned_streams(agent) and "cost_q" in agent.checkpointed
    rng = np.random.default_rng(0)
    for _ in range(100):  # terminal one-step episodes of cost 1: y_C = c = 1
        agent.observe(transition(rng, cost=np.ones(2)))
    np.testing.assert_array_equal(agent.buffer.extras["cost"][:10], 1.0)
    for _ in range(300):
        agent.learn(agent.buffer.sample(32, 1.0), record=False)
    obs = torch.as_tensor(rng.uniform(-1, 1, (64, 2)), dtype=torch.float32)
    with torch.no_grad():
        q_c = agent.cost_q(obs, torch.zeros(64, 2))[0]
    np.testing.assert_allclose(q_c.numpy(), 1.0, atol=0.15)
    # lambda scales a + lambda Q_C(s, a) term: the actor's gradient changes with lambda only then
    batch = agent.buffer.sample(32, 1.0)

    def actor_grad(lam):
        agent.bind_cost_multiplier(LagrangeMultiplier(1.0, 0.1, init=lam))
        torch.manual_seed(1)
        before = [p.detach().clone() for p in agent.actor.parameters()]
        state = agent.state_dict()
        agent.learn(batch, record=False)
        moved = torch.cat([(p.detach() - b).flatten() for p, b in zip(agent.actor.parameters(), before)])
        agent.load_state_dict(state)
        return moved

    assert not torch.allclose(actor_grad(0.0), actor_grad(5.0))
    metrics = agent.learn(batch, record=True)
    assert {"sac/cost_critic_loss", "sac/cost_q_mean"} <= set(metrics)


def test_sac_cost_critic_bad_inputs_are_config_errors():
    rng = np.random.default_rng(0)
    with pytest.raises(ConfigError, match="cost_critic=true needs a cost limit"):
        sac(cost_critic=True).observe(transition(rng))
    with pytest.raises(ConfigError, match="n_step=1"):
        run.resolve("sac", "rlplaybook/PointHazard-v0", sets={"cost_critic": True, "n_step": 3})
    with pytest.raises(ConfigError, match="cost_critic=true is supported by sac, not mbpo"):
        run.resolve("mbpo", "rlplaybook/PointHazard-v0", sets={"cost_critic": True})
    assert sac().cost_q is None and learned_streams(sac()) == {"reward"}  # off by default


# ---- PPO's cost head through a run ---------------------------------------------------------
def test_ppo_cost_critic_run_logs_the_cost_value_loss_and_resumes(tmp_path):
    spec = run.resolve("ppo", "rlplaybook/Hazard-v0",
                       sets={"cost_limit": 0.5, "cost_critic": True, "n_envs": 2, "n_steps": 32,
                             "tensorboard": False, "eval_episodes": 2, "checkpoint_every": 128,
                             "lagrange_episodes": 1},
                       flags={"total_steps": 256})
    summary, run_dir = run.train(spec, str(tmp_path / "r"), console=False)
    rows = [json.loads(x) for x in open(f"{run_dir}/metrics.jsonl")]
    updates = [r for r in rows if "ppo/policy_loss" in r]
    assert updates and all("ppo/cost_value_loss" in r and "lagrange/lambda" in r for r in updates)
    assert "eval/cost_return" in summary
    resumed, _ = run.resume(run_dir, total_steps=320)
    assert resumed["time/steps"] >= 320
