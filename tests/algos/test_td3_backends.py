"""TD3's two backends (algos/td3.py: autograd; algos/td3_fast.py: the gradient step in numpy):
where the choice is made, and that every TD3Config field gives the same training on both (or
never reaches the gradient step). A new TD3Config field fails the coverage test until it is
classified below.
"""

import dataclasses

import backend_parity
import gymnasium as gym
import numpy as np
import pytest
import torch

from rlplaybook.algos.td3 import TD3, TD3Config
from rlplaybook.algos.td3_fast import FAST_UNSUPPORTED, fast_backend_unsupported
from rlplaybook.core.errors import ConfigError
from rlplaybook.model_based.mve import TD3MVE

N_ENVS, ENV_STEPS = 2, 200
BASE = {"hidden_sizes": (16, 16), "batch_size": 32, "buffer_size": 1_000, "learning_starts": 64,
        "train_freq": 2, "gradient_steps": 2, "lr": 3e-3, "log_every": 100}
TD3_FIELDS = {f.name for f in dataclasses.fields(TD3Config)}
# A non-default value for every field; extra keys are what the field needs to have an effect
FIELD_VALUES = {
    **{k: v for k, v in backend_parity.OFF_POLICY_FIELD_VALUES.items() if k in TD3_FIELDS},
    "policy_delay": {"policy_delay": 3},
    "action_noise": {"action_noise": 0.5},
    "target_policy_noise": {"target_policy_noise": 0.6},
    "target_noise_clip": {"target_noise_clip": 0.1},  # binds
}
SELECTOR = "td3_backend"
TOLERANCE = {"params": (1e-4, 5e-5), "moments": (1e-3, 1e-5), "priorities": (1e-3, 5e-4),
             "metrics": (1e-3, 1e-5), "effect": (1e-3, 1e-4)}  # as SAC's (test_sac_backends.py)
METRICS = ("td3/actor_loss", "td3/critic1_loss", "td3/critic2_loss", "td3/q_mean", "td3/target_mean")


def train(settings: dict, backend: str) -> tuple[TD3, list[dict]]:
    config = TD3Config(**{**BASE, **settings, SELECTOR: backend})
    return backend_parity.train(lambda obs_space, action_space: TD3(
        config, obs_space, action_space, N_ENVS, 0, total_steps=ENV_STEPS), "Pendulum-v1", N_ENVS, ENV_STEPS)


def params_of(agent: TD3) -> torch.Tensor:
    return torch.cat([agent.actor_optimizer.flat.data, agent.critic_optimizer.flat.data,
                      agent.actor_target_params.data, agent.critic_target_params.data])


def test_every_config_field_is_implemented_by_the_fast_backend():
    backend_parity.check_every_field_is_classified(TD3Config, set(FIELD_VALUES), set(FAST_UNSUPPORTED),
                                                   SELECTOR, "td3_fast")


@pytest.mark.parametrize("field", list(FIELD_VALUES))
def test_field_gives_the_same_update_on_both_backends(field):
    backend_parity.assert_backends_agree(field, FIELD_VALUES[field], train, params_of,
                                         ("actor_optimizer", "critic_optimizer"), METRICS,
                                         "td3/backend_fast", TOLERANCE)


def test_auto_takes_the_fast_backend_where_it_applies_and_refuses_fast_where_it_cannot():
    env = gym.make("Pendulum-v1")
    auto = TD3(TD3Config(**BASE), env.observation_space, env.action_space, 1, 0)
    assert fast_backend_unsupported(auto) is None and auto.fast_update is not None
    forced = TD3(TD3Config(**BASE, td3_backend="autograd"), env.observation_space, env.action_space, 1, 0)
    assert forced.fast_update is None
    elu = TD3(TD3Config(**BASE, activation="elu"), env.observation_space, env.action_space, 1, 0)
    assert elu.fast_update is None and "plain MLP" in fast_backend_unsupported(elu)
    with pytest.raises(ConfigError, match="td3_backend=fast cannot .*plain MLP") as info:
        TD3(TD3Config(**BASE, activation="elu", td3_backend="fast"), env.observation_space,
            env.action_space, 1, 0)
    assert "\n" not in str(info.value)


def test_model_value_expansion_is_left_to_autograd():
    env = gym.make("Pendulum-v1")
    agent = TD3MVE(TD3MVE.Config(hidden_sizes=(16, 16)), env.observation_space, env.action_space, 1, 0)
    assert agent.fast_update is None and "changes the target" in fast_backend_unsupported(agent)


def test_numpy_acting_gives_torchs_actions():
    env = gym.make("Pendulum-v1")
    agent = TD3(TD3Config(**BASE), env.observation_space, env.action_space, N_ENVS, 0)
    backend_parity.assert_acting_agrees(agent, np.stack([env.observation_space.sample() for _ in range(8)]))
