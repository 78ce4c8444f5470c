"""NaN/inf from the env or from a loss: the step is skipped and counted (optim/nan_count);
`nan_patience` in a row rolls back to the last checkpoint with learning rates x
`nan_lr_factor`; a relapse after `nan_rollbacks` rollbacks stops with NonFiniteError."""

import os

import gymnasium as gym
import numpy as np
import pytest
import torch
from gymnasium.envs.classic_control import CartPoleEnv
from helpers import metric_rows

from rlplaybook.experiment import run
from rlplaybook.experiment.callbacks import Callback
from rlplaybook.experiment.guards import NonFiniteError

POISON = {"count": 0}  # process-wide, so a rollback does not replay a one-off fault


class NaNWindow(gym.Wrapper):
    """CartPole whose reward (or observation) is NaN on steps [start, start + length) of the
    env's life; `once`: at most `length` poisoned steps in the whole process."""

    def __init__(self, start=100, length=3, target="reward", once=False):
        super().__init__(CartPoleEnv())
        self.start, self.length, self.target, self.once = start, length, target, once
        self.t = 0

    def step(self, action):
        obs, reward, terminated, truncated, info = self.env.step(action)
        self.t += 1
        if self.start <= self.t < self.start + self.length and not (
                self.once and POISON["count"] >= self.length):
            POISON["count"] += 1
            if self.target == "reward":
                reward = float("nan")
            else:
                obs = np.full_like(obs, np.inf)
        return obs, reward, terminated, truncated, info


gym.register("reliability/NaNCartPole-v0", entry_point=NaNWindow, max_episode_steps=500)


class Grab(Callback):
    def on_start(self, trainer):
        self.trainer = trainer


def train(tmp_path, algo="a2c", env="reliability/NaNCartPole-v0", steps=1_500, callbacks=(), **sets):
    POISON["count"] = 0
    spec = run.resolve(algo, env, sets={"tensorboard": False, "progress": "off", "n_envs": 1,
                                        "eval_episodes": 1, **sets},
                       flags={"seed": 0, "total_steps": steps})
    return run.train(spec, str(tmp_path / "run"), callbacks=callbacks, console=False)


@pytest.mark.slow
@pytest.mark.parametrize("target", ["reward", "obs"])
def test_non_finite_env_steps_are_skipped_and_counted(target, tmp_path):
    grab = Grab()
    summary, run_dir = train(tmp_path, env_kwargs={"start": 100, "length": 3, "target": target},
                             callbacks=[grab])
    assert summary["time/steps"] == 1_500  # a short fault does not stop the run
    rows = [r for r in metric_rows(run_dir) if "optim/nan_count" in r]
    assert rows[0]["time/steps"] < 100 and rows[0]["optim/nan_count"] == 0
    assert rows[-1]["optim/nan_count"] == 3
    assert all(np.isfinite(r["episode/return_mean"]) for r in rows if "episode/return_mean" in r)
    params = torch.cat([p.detach().flatten() for p in grab.trainer.agent.net.parameters()])
    assert torch.isfinite(params).all()


def poison_loss(agent, updates):
    """A backward hook on every parameter turns its gradient NaN, as a NaN loss would
    (`updates` < 0: for good)."""
    net = agent.net if hasattr(agent, "net") else agent.q_net
    left = {"n": updates}

    def hook(grad):
        if left["n"] == 0:
            return grad
        left["n"] -= 1  # counts parameter gradients: len(params) per update
        return grad * float("nan")

    for p in net.parameters():
        p.register_hook(hook)
    return left


class PoisonAfter(Callback):
    def __init__(self, step, updates):
        self.step, self.updates, self.left = step, updates, None

    def next_due(self, trainer):
        return self.step if self.left is None else None

    def on_steps(self, trainer):
        if self.left is None and trainer.steps >= self.step:
            self.trainer = trainer
            self.before = [p.detach().clone() for p in trainer.agent.net.parameters()]
            n_params = len(list(trainer.agent.net.parameters()))
            self.left = poison_loss(trainer.agent, self.updates * n_params)


def test_a_poisoned_loss_skips_the_optimizer_step(tmp_path):
    poison = PoisonAfter(step=500, updates=-1)
    # a2c updates every 5 steps; patience 1000 so no rollback: every update is skipped
    summary, run_dir = train(tmp_path, env="CartPole-v1", steps=600, callbacks=[poison],
                             nan_patience=1000)
    agent = poison.trainer.agent
    assert agent.nan_count == 100 // 5 and agent.nan_streak == 20
    for before, after in zip(poison.before, agent.net.parameters()):
        assert torch.equal(before, after.detach())  # no step was applied
    assert [r for r in metric_rows(run_dir) if "optim/nan_count" in r][-1]["optim/nan_count"] == 20


def test_off_policy_poisoned_loss_is_skipped_too(tmp_path):
    """(The poison is an autograd hook, so the autograd backend; the numpy backend's skip of a
    NaN gradient: tests/algos/test_dqn_backends.py.)"""
    grab = Grab()
    summary, run_dir = train(tmp_path, algo="dqn", env="CartPole-v1", steps=700, callbacks=[grab],
                             nan_patience=10_000, learning_starts=100, log_every=100, buffer_size=1000,
                             batch_size=32, hidden_sizes=(32,), env_kwargs={}, dqn_backend="autograd")
    agent = grab.trainer.agent
    assert agent.nan_count == 0
    poison_loss(agent, updates=-1)
    before = agent.q_net.state_dict()
    before = {k: v.clone() for k, v in before.items()}
    agent.pending_rounds = agent.config.train_freq
    agent.update()
    assert agent.nan_count == agent.config.gradient_steps and agent.nan_streak == 1
    for k, v in agent.q_net.state_dict().items():
        assert torch.equal(before[k], v)


@pytest.mark.slow
def test_a_streak_rolls_back_with_a_lower_learning_rate(tmp_path, capsys):
    grab = Grab()
    summary, run_dir = train(tmp_path, checkpoint_every=200, nan_patience=4, nan_lr_factor=0.25,
                             env_kwargs={"start": 450, "length": 4, "target": "obs", "once": True},
                             callbacks=[grab])
    assert summary["time/steps"] == 1_500
    trainer = grab.trainer
    assert trainer.rollbacks == 1
    assert trainer.agent.config.lr == pytest.approx(7e-4 * 0.25)  # a2c's lr
    rows = metric_rows(run_dir)
    rollback = [r for r in rows if "optim/rollbacks" in r]
    assert len(rollback) == 1 and rollback[0]["time/steps"] == 400  # back to step_400
    assert rollback[0]["optim/nan_count"] == 4 and rollback[0]["optim/lr_factor"] == 0.25
    assert "rolled back to step_000000000400.pt" in capsys.readouterr().err
    # the rollback survives a resume: its count and the lowered learning rate
    os.unlink(os.path.join(run_dir, "checkpoints", "final.pt"))
    again = Grab()
    run.resume(run_dir, console=False, callbacks=[again])
    assert again.trainer.rollbacks == 1
    assert again.trainer.agent.config.lr == pytest.approx(7e-4 * 0.25)


def test_a_relapse_after_the_rollback_stops_with_a_clear_error(tmp_path):
    with pytest.raises(NonFiniteError, match=r"4 env steps in a row with NaN/inf .* after 1 rollback"):
        train(tmp_path, checkpoint_every=200, nan_patience=4,
              env_kwargs={"start": 450, "length": 10, "target": "reward", "once": False})


def test_no_checkpoint_to_roll_back_to_is_a_clear_error(tmp_path):
    with pytest.raises(NonFiniteError, match="no step checkpoint to roll back to"):
        train(tmp_path, nan_patience=2, env_kwargs={"start": 50, "length": 10})


@pytest.mark.slow
def test_a_gradient_streak_rolls_back_and_recovers(tmp_path, capsys):
    poison = PoisonAfter(step=450, updates=4)  # a2c: one update per 5 steps here
    summary, run_dir = train(tmp_path, env="CartPole-v1", steps=800, callbacks=[poison],
                             checkpoint_every=200, nan_patience=4)
    trainer = poison.trainer
    assert summary["time/steps"] == 800 and trainer.rollbacks == 1
    assert trainer.agent.nan_count == 0  # restored from step_400; the 4 skips are in the trainer's total
    assert trainer.nan_count() == 4
    assert trainer.agent.config.lr == pytest.approx(7e-4 * 0.5)
    assert "4 updates in a row with NaN/inf gradients; rolled back to step_000000000400.pt" in capsys.readouterr().err
