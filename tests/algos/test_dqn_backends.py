"""DQN's two backends (algos/dqn.py: autograd; algos/dqn_fast.py: the TD step in numpy): where
the choice is made, and that every DQNConfig field is either implemented by the fast backend
(same weights, Adam state and metrics as autograd after real training rounds), disables it,
or never reaches the TD step.

The field-coverage test is the guard against an option only one backend knows: a new DQNConfig
field fails it until it is classified below.
"""

import dataclasses

import backend_parity
import gymnasium as gym
import numpy as np
import pytest
import torch
from gymnasium import spaces

from rlplaybook.algos.dqn import DQN, DQNConfig
from rlplaybook.algos.dqn_fast import FAST_UNSUPPORTED, fast_backend_unsupported
from rlplaybook.core.agent import Transition
from rlplaybook.core.errors import ConfigError
from rlplaybook.envs.bitflip import BitFlipEnv
from rlplaybook.offline.cql_discrete import DiscreteCQL

N_ENVS, ENV_STEPS = 2, 400
# small and quick: 19 training rounds of 2 gradient steps, a target copy every 8 steps, epsilon
# still annealing at the end, a learning rate high enough that every field's effect shows
BASE = {"hidden_sizes": (16, 16), "batch_size": 32, "buffer_size": 1_000, "learning_starts": 64,
        "train_freq": 5, "gradient_steps": 2, "lr": 3e-3, "target_update_interval": 8,
        "exploration_fraction": 0.8, "epsilon_start": 1.0, "log_every": 100}

# A non-default value for every field the fast backend implements; extra keys are what the
# field needs to have an effect. Each must change the result, and both backends must agree.
FIELD_VALUES = {
    **backend_parity.OFF_POLICY_FIELD_VALUES,
    "lr_schedule": {"lr_schedule": "linear"},
    "double_q": {"double_q": False},
    "exploration": {"exploration": "boltzmann"},
    "exploration_fraction": {"exploration_fraction": 0.2},
    "epsilon_start": {"epsilon_start": 0.5},
    "epsilon_end": {"epsilon_end": 0.5, "exploration_fraction": 0.2},
    "temperature_start": {"exploration": "boltzmann", "temperature_start": 5.0},
    "temperature_end": {"exploration": "boltzmann", "temperature_end": 3.0},
}
# a non-default value for each field the fast backend leaves to autograd
UNSUPPORTED_VALUES = {"dueling": True, "noisy": True, "noisy_sigma0": 0.2, "bootstrap_heads": 3,
                      "bootstrap_mask_p": 0.5}
SELECTOR = "dqn_backend"
TOLERANCE = {"params": (1e-5, 1e-6), "moments": (1e-5, 1e-7), "priorities": (1e-4, 1e-5),
             "metrics": (1e-4, 1e-6), "effect": (1e-4, 1e-5)}
METRICS = ("dqn/loss", "dqn/q_mean", "dqn/q_max", "dqn/target_mean", "dqn/td_error_abs")


def train(settings: dict, backend: str) -> tuple[DQN, list[dict]]:
    config = DQNConfig(**{**BASE, **settings, SELECTOR: backend})
    return backend_parity.train(lambda obs_space, action_space: DQN(
        config, obs_space, action_space, N_ENVS, 0, total_steps=ENV_STEPS), "CartPole-v1", N_ENVS, ENV_STEPS)


def params_of(agent: DQN) -> torch.Tensor:
    return torch.cat([agent.optimizer.flat.data, agent.target_params.data])


def test_every_config_field_is_implemented_by_the_fast_backend_or_disables_it():
    backend_parity.check_every_field_is_classified(DQNConfig, set(FIELD_VALUES), set(FAST_UNSUPPORTED),
                                                   SELECTOR, "dqn_fast")
    assert set(UNSUPPORTED_VALUES) == set(FAST_UNSUPPORTED)


@pytest.mark.parametrize("field", list(FIELD_VALUES))
def test_field_gives_the_same_update_on_both_backends(field):
    backend_parity.assert_backends_agree(field, FIELD_VALUES[field], train, params_of, ("optimizer",),
                                         METRICS, "dqn/backend_fast", TOLERANCE)


def test_a_non_finite_gradient_is_skipped_and_counted_by_both_backends():
    counts = []
    for backend in ("fast", "autograd"):
        envs_obs = np.zeros((N_ENVS, 4), dtype=np.float32)
        agent = DQN(DQNConfig(**{**BASE, "learning_starts": 8, "batch_size": 8, SELECTOR: backend}),
                    spaces.Box(-np.inf, np.inf, (4,)), spaces.Discrete(2), N_ENVS, 0, total_steps=100)
        for _ in range(8):
            reward = np.full(N_ENVS, np.nan)  # NaN TD errors, so a NaN gradient in every batch
            agent.observe(Transition(envs_obs, np.zeros(N_ENVS, dtype=np.int64), reward, envs_obs,
                                     np.zeros(N_ENVS, bool), np.zeros(N_ENVS, bool), {}))
        before = agent.optimizer.flat.data.clone()
        agent.pending_rounds = agent.config.train_freq
        agent.update()
        assert torch.equal(agent.optimizer.flat.data, before), backend
        counts.append(agent.nan_count)
    assert counts == [2, 2]  # both gradient steps of the round skipped


@pytest.mark.parametrize("field", sorted(FAST_UNSUPPORTED))
def test_unsupported_field_makes_auto_pick_autograd_and_fast_refuse(field):
    env = gym.make("CartPole-v1")
    config = DQNConfig(**{**BASE, field: UNSUPPORTED_VALUES[field]})
    assert getattr(config, field) != getattr(DQNConfig(), field)
    agent = DQN(config, env.observation_space, env.action_space, 2, 0)
    assert agent.fast_update is None
    assert field in fast_backend_unsupported(agent)
    with pytest.raises(ConfigError, match=f"dqn_backend=fast cannot .*{field}=") as info:
        DQN(dataclasses.replace(config, dqn_backend="fast"), env.observation_space, env.action_space, 2, 0)
    assert "\n" not in str(info.value)


def test_auto_takes_the_fast_backend_where_it_applies_and_autograd_is_always_available():
    env = gym.make("CartPole-v1")
    auto = DQN(DQNConfig(**BASE), env.observation_space, env.action_space, 2, 0)
    assert fast_backend_unsupported(auto) is None and auto.fast_update is not None
    forced = DQN(DQNConfig(**BASE, dqn_backend="autograd"), env.observation_space, env.action_space, 2, 0)
    assert forced.fast_update is None


@pytest.mark.parametrize("obs_space,settings,reason", [
    (spaces.Box(-1, 1, (3,)), {"activation": "elu"}, "plain MLP"),
    (spaces.Discrete(5), {}, "plain MLP"),
    (spaces.Box(0, 255, (3, 12, 12), np.uint8), {}, "plain MLP"),
], ids=["elu", "discrete-obs", "image-obs"])
def test_unsupported_structure_names_its_reason(obs_space, settings, reason):
    agent = DQN(DQNConfig(**BASE, **settings), obs_space, spaces.Discrete(2), 2, 0)
    assert agent.fast_update is None
    assert reason in fast_backend_unsupported(agent)
    with pytest.raises(ConfigError, match=f"dqn_backend=fast cannot .*{reason}"):
        DQN(DQNConfig(**BASE, **settings, dqn_backend="fast"), obs_space, spaces.Discrete(2), 2, 0)


def test_her_goal_observations_are_left_to_autograd():
    env = BitFlipEnv(n_bits=4)
    agent = DQN(DQNConfig(**BASE, her=True), env.observation_space, env.action_space, 1, 0)
    assert agent.fast_update is None
    assert "flat float Box" in fast_backend_unsupported(agent)


def test_a_penalised_td_loss_is_left_to_autograd():
    """Discrete CQL adds its conservative penalty to DQN's loss through `q_penalty`."""
    env = gym.make("CartPole-v1")
    config = DiscreteCQL.Config(hidden_sizes=(16, 16))
    agent = DiscreteCQL(config, env.observation_space, env.action_space, 1, 0)
    assert agent.fast_update is None
    assert "penalty" in fast_backend_unsupported(agent)


def test_dqn_backend_fast_is_refused_before_the_run_starts(tmp_path):
    from rlplaybook.experiment import run

    spec = run.resolve("dqn", "CartPole-v1", sets={"dqn_backend": "fast", "dueling": True,
                                                   "tensorboard": False}, flags={"total_steps": 64})
    with pytest.raises(ConfigError, match="dqn_backend=fast cannot .*dueling=true"):
        run.train(spec, str(tmp_path / "run"), console=False)
    assert not (tmp_path / "run").exists()


def test_either_backend_takes_the_next_step_from_the_others_state():
    """The parameters, gradients and Adam moments are shared (views of the same flat tensors):
    a fast agent switched to autograd mid-run ends where an all-autograd run ends."""
    mixed, _ = train({}, "fast")
    assert mixed.fast_update is not None
    reference, _ = train({}, "autograd")
    torch.testing.assert_close(params_of(mixed), params_of(reference), rtol=1e-5, atol=1e-6)
    batch = reference.buffer.sample(16)
    mixed.fast_update = None  # the next step by autograd, from the fast backend's state
    for agent in (mixed, reference):
        agent.gradient_steps += 1
        agent.learn(batch, record=False)
    torch.testing.assert_close(params_of(mixed), params_of(reference), rtol=1e-5, atol=1e-6)
