"""MultiBinary actions: the policy-gradient family (PPO, A2C, REINFORCE) acts, stores, learns,
checkpoints, resumes, exports and predicts them through a Bernoulli head; the off-policy
algorithms refuse them by name, saying which algorithms accept them."""

from __future__ import annotations

import json
import os

import numpy as np
import pytest
import rlp_bit_envs
import torch
from gymnasium import spaces
from learning import assert_learns

import rlplaybook
from rlplaybook.algos.off_policy import MULTIBINARY_ALGOS
from rlplaybook.algos.registry import get_algorithm
from rlplaybook.core.agent import Transition
from rlplaybook.core.errors import EnvError
from rlplaybook.experiment import run
from rlplaybook.experiment.export import export_run

BITS = rlp_bit_envs.CopyBits
SMALL = {"eval_episodes": 4, "tensorboard": False, "progress": "off", "n_envs": 2, "n_steps": 16,
         "batch_size": 16, "n_epochs": 2, "episodes_per_update": 2}
PG = ("ppo", "a2c", "reinforce")


def sets_for(algo: str, **more):
    names = set(run.fields_of(get_algorithm(algo).Config)) | set(run.fields_of(run.TrainerConfig))
    return {k: v for k, v in {**SMALL, **more}.items() if k in names}


@pytest.mark.parametrize("algo", PG)
def test_policy_gradient_agents_act_store_and_learn_bits(algo):
    obs_space, act_space = spaces.MultiBinary(4), spaces.MultiBinary(4)
    cls = get_algorithm(algo)
    cls.check_spaces(obs_space, act_space)
    spec = run.resolve(algo, BITS, sets=sets_for(algo))
    agent = cls(spec.agent, obs_space, act_space, 2, 0, total_steps=256)
    rng = np.random.default_rng(0)
    obs = rng.integers(0, 2, (2, 4)).astype(np.int8)
    before = [p.detach().clone() for p in agent.net.parameters()]
    updates = 0
    for step in range(40):
        actions = agent.act(obs)
        assert actions.shape == (2, 4) and actions.dtype == np.int8
        assert all(act_space.contains(a) for a in actions)
        next_obs = rng.integers(0, 2, (2, 4)).astype(np.int8)
        done = np.array([step % 8 == 7] * 2)
        agent.observe(Transition(obs, actions, (actions == obs).mean(1).astype(np.float32), next_obs,
                                 np.zeros(2, bool), done, {}))
        metrics = agent.update()
        updates += metrics is not None
        if metrics is not None:
            assert all(np.isfinite(v) for v in metrics.values() if isinstance(v, float)), metrics
        obs = next_obs
    assert updates >= 1
    assert any(not torch.equal(a, b) for a, b in zip(before, agent.net.parameters()))
    if agent.buffer is not None:  # the rollout keeps the Bernoulli's 0./1. floats
        assert agent.buffer.actions.dtype == np.float32 and agent.buffer.actions.shape[-1] == 4
    greedy = agent.act(obs, deterministic=True)
    assert greedy.dtype == np.int8 and greedy.shape == (2, 4)


def test_a_multibinary_run_checkpoints_resumes_exports_and_predicts(tmp_path):
    sets = sets_for("ppo", checkpoint_every=64, lr_schedule="constant")  # a budget-free schedule
    full = rlplaybook.train("ppo", BITS, steps=128, run_dir=str(tmp_path / "full"), seed=3, console=False,
                            **sets)
    assert full["eval/episodes"] == 4 and 0.0 <= full["eval/return_mean"] <= 8.0
    # a 64-step run extended to 128 by --resume reproduces the 128-step run's parameters
    cut = str(tmp_path / "cut")
    rlplaybook.train("ppo", BITS, steps=64, run_dir=cut, seed=3, console=False, **sets)
    resumed = rlplaybook.resume(cut, steps=128, console=False)
    assert resumed["eval/return_mean"] == full["eval/return_mean"]
    a, b = rlplaybook.load(full["run_dir"]), rlplaybook.load(cut)
    for (name, x), (_, y) in zip(a.agent.net.state_dict().items(), b.agent.net.state_dict().items()):
        if isinstance(x, torch.Tensor):
            assert torch.equal(x, y), name
    # predict: one observation -> one action of the space's shape and dtype; a batch -> a batch
    env = a.make_env()
    obs = np.stack([env.reset(seed=s)[0] for s in range(6)])
    one = a.predict(obs[0])
    assert one.shape == (4,) and one.dtype == np.int8 and env.action_space.contains(one)
    batch = a.predict(obs)
    assert batch.shape == (6, 4)
    np.testing.assert_array_equal(batch[0], one)
    # an exported model predicts the same, and `eval` reproduces the run's final evaluation
    model = export_run(full["run_dir"], str(tmp_path / "model.pt"))
    np.testing.assert_array_equal(rlplaybook.load(model).predict(obs), batch)
    again = run.evaluate_run(full["run_dir"])
    assert again["eval/return_mean"] == full["eval/return_mean"]
    with open(os.path.join(full["run_dir"], "summary.json")) as fh:
        assert json.load(fh)["eval/return_mean"] == full["eval/return_mean"]


@pytest.mark.parametrize("algo", ["dqn", "sac", "td3"])
def test_off_policy_algorithms_refuse_multibinary_naming_who_accepts_it(algo):
    with pytest.raises(EnvError) as info:
        get_algorithm(algo).check_spaces(spaces.Box(-1, 1, (4,), np.float32), spaces.MultiBinary(4))
    message = str(info.value)
    assert "\n" not in message and "MultiBinary" in message and algo in message
    assert "ppo, a2c, reinforce" in message
    # the same refusal from a run, before any run directory exists
    spec = run.resolve(algo, BITS, sets={"tensorboard": False, "progress": "off"})
    with pytest.raises(EnvError, match="MultiBinary actions are supported by ppo, a2c, reinforce"):
        run.build_agent(spec)


def test_the_algorithms_named_in_the_refusal_accept_multibinary():
    assert set(MULTIBINARY_ALGOS) == set(PG)
    for algo in MULTIBINARY_ALGOS:
        get_algorithm(algo).check_spaces(spaces.MultiBinary(4), spaces.MultiBinary(4))


# CopyBits is a contextual bandit (each step's bits are new), so gamma 0; random or
# observation-blind policies earn 4 of 8, copying every bit 8. Finals seen on seeds 0-2 at
# 10k steps: ppo 8.0/8.0/8.0, a2c 8.0/8.0/7.825, reinforce 7.925/7.975/8.0 (~15 s a seed).
@pytest.mark.slow
@pytest.mark.parametrize("algo", PG)
def test_policy_gradients_learn_to_copy_bits_on_three_seeds(algo):
    assert_learns(algo, BITS, seeds=(0, 1, 2), steps=10_000, median=7.6, floor=7.2,
                  sets={"gamma": 0.0, "lr": 1e-3})
