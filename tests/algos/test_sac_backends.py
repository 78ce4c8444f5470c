"""SAC's two backends (algos/sac.py: autograd; algos/sac_fast.py: the gradient step in numpy):
where the choice is made, and that every SACConfig field is either implemented by the fast
backend (same weights, Adam state and metrics as autograd after real training), disables it, or
never reaches the gradient step. A new SACConfig field fails the coverage test until it is
classified below.
"""

import dataclasses

import backend_parity
import gymnasium as gym
import numpy as np
import pytest
import torch
from gymnasium import spaces

from rlplaybook.algos.sac import SAC, SACConfig
from rlplaybook.algos.sac_fast import FAST_UNSUPPORTED, fast_backend_unsupported
from rlplaybook.core.agent import Transition
from rlplaybook.core.errors import ConfigError
from rlplaybook.envs.bitflip import BitFlipEnv
from rlplaybook.model_based.mve import SACMVE

N_ENVS, ENV_STEPS = 2, 200
# small and quick: 34 training rounds of 2 gradient steps, with a learning rate high enough
# that every field's effect shows
BASE = {"hidden_sizes": (16, 16), "batch_size": 32, "buffer_size": 1_000, "learning_starts": 64,
        "train_freq": 2, "gradient_steps": 2, "lr": 3e-3, "log_every": 100}

# A non-default value for every field the fast backend implements; extra keys are what the
# field needs to have an effect. Each must change the result, and both backends must agree.
FIELD_VALUES = {
    **backend_parity.OFF_POLICY_FIELD_VALUES,
    "alpha_init": {"alpha_init": 0.3},
    "learn_alpha": {"learn_alpha": False},
    "target_entropy": {"target_entropy": -3.0},
    "alpha_min": {"alpha_min": 0.95},  # alpha falls from 1: the floor binds
    "alpha_max": {"alpha_init": 0.5, "alpha_max": 0.51, "target_entropy": 2.0},  # alpha rises: binds
}
UNSUPPORTED_VALUES = {"cost_critic": True}  # a non-default value for each field left to autograd
SELECTOR = "sac_backend"
# float rounding compounds over ~70 steps (to ~2e-5 in the weights with prioritized replay's
# alpha = 1, where the priorities follow the TD errors' rounding)
TOLERANCE = {"params": (1e-4, 5e-5), "moments": (1e-3, 1e-5), "priorities": (1e-3, 5e-4),
             "metrics": (1e-3, 1e-5), "effect": (1e-3, 1e-4)}
METRICS = ("sac/actor_loss", "sac/critic1_loss", "sac/critic2_loss", "sac/alpha", "sac/policy_entropy",
           "sac/policy_std_mean", "sac/q_mean")


def train(settings: dict, backend: str) -> tuple[SAC, list[dict]]:
    config = SACConfig(**{**BASE, **settings, SELECTOR: backend})
    return backend_parity.train(lambda obs_space, action_space: SAC(
        config, obs_space, action_space, N_ENVS, 0, total_steps=ENV_STEPS), "Pendulum-v1", N_ENVS, ENV_STEPS)


def params_of(agent: SAC) -> torch.Tensor:
    return torch.cat([agent.actor_optimizer.flat.data, agent.critic_optimizer.flat.data,
                      agent.alpha_optimizer.flat.data, agent.critic_target_params.data])


def test_every_config_field_is_implemented_by_the_fast_backend_or_disables_it():
    backend_parity.check_every_field_is_classified(SACConfig, set(FIELD_VALUES), set(FAST_UNSUPPORTED),
                                                   SELECTOR, "sac_fast")
    assert set(UNSUPPORTED_VALUES) == set(FAST_UNSUPPORTED)


@pytest.mark.parametrize("field", list(FIELD_VALUES))
def test_field_gives_the_same_update_on_both_backends(field):
    backend_parity.assert_backends_agree(field, FIELD_VALUES[field], train, params_of,
                                         ("actor_optimizer", "critic_optimizer", "alpha_optimizer"),
                                         METRICS, "sac/backend_fast", TOLERANCE)


def test_a_non_finite_critic_gradient_is_skipped_and_counted_by_both_backends():
    counts = []
    for backend in ("fast", "autograd"):
        obs = np.zeros((N_ENVS, 3), dtype=np.float32)
        agent = SAC(SACConfig(**{**BASE, "learning_starts": 8, "batch_size": 8, SELECTOR: backend}),
                    spaces.Box(-np.inf, np.inf, (3,)), spaces.Box(-2.0, 2.0, (1,)), N_ENVS, 0,
                    total_steps=100)
        for _ in range(8):  # NaN rewards: NaN TD targets, so a NaN critic gradient in every batch
            agent.observe(Transition(obs, np.zeros((N_ENVS, 1), np.float32), np.full(N_ENVS, np.nan), obs,
                                     np.zeros(N_ENVS, bool), np.zeros(N_ENVS, bool), {}))
        critic_before = agent.critic_optimizer.flat.data.clone()
        agent.pending_rounds = agent.config.train_freq
        agent.update()
        assert torch.equal(agent.critic_optimizer.flat.data, critic_before), backend
        counts.append(agent.nan_count)
    assert counts == [2, 2]  # the critic step of both gradient steps skipped; the actor's taken


def test_unsupported_field_makes_auto_pick_autograd_and_fast_refuse():
    env = gym.make("Pendulum-v1")
    config = SACConfig(**BASE, cost_critic=True)
    agent = SAC(config, env.observation_space, env.action_space, 1, 0)
    assert agent.fast_update is None and "cost_critic=true" in fast_backend_unsupported(agent)
    with pytest.raises(ConfigError, match="sac_backend=fast cannot .*cost_critic=true") as info:
        SAC(dataclasses.replace(config, sac_backend="fast"), env.observation_space, env.action_space, 1, 0)
    assert "\n" not in str(info.value)


def test_auto_takes_the_fast_backend_where_it_applies_and_autograd_is_always_available():
    env = gym.make("Pendulum-v1")
    auto = SAC(SACConfig(**BASE), env.observation_space, env.action_space, 1, 0)
    assert fast_backend_unsupported(auto) is None and auto.fast_update is not None
    forced = SAC(SACConfig(**BASE, sac_backend="autograd"), env.observation_space, env.action_space, 1, 0)
    assert forced.fast_update is None


def test_unsupported_structure_names_its_reason():
    env = gym.make("Pendulum-v1")
    elu = SAC(SACConfig(**BASE, activation="elu"), env.observation_space, env.action_space, 1, 0)
    assert elu.fast_update is None and "plain MLP" in fast_backend_unsupported(elu)
    goal = BitFlipEnv(n_bits=4)  # a Dict observation (HER's goal envs), with a Box action space
    dict_obs = SAC(SACConfig(**BASE), goal.observation_space, spaces.Box(-1, 1, (2,)), 1, 0)
    assert dict_obs.fast_update is None and "flat float Box" in fast_backend_unsupported(dict_obs)
    with pytest.raises(ConfigError, match="sac_backend=fast cannot .*flat float Box"):
        SAC(SACConfig(**BASE, sac_backend="fast"), goal.observation_space, spaces.Box(-1, 1, (2,)), 1, 0)


def test_model_value_expansion_is_left_to_autograd():
    """SAC-MVE replaces the soft target (`bootstrap`) with the model's expansion."""
    env = gym.make("Pendulum-v1")
    agent = SACMVE(SACMVE.Config(hidden_sizes=(16, 16)), env.observation_space, env.action_space, 1, 0)
    assert agent.fast_update is None and "changes the target" in fast_backend_unsupported(agent)


def test_either_backend_takes_the_next_step_from_the_others_state():
    """Parameters, gradients and Adam moments are shared (views of the same flat tensors): a fast
    agent switched to autograd mid-run takes the all-autograd run's next step."""
    mixed, _ = train({}, "fast")
    reference, _ = train({}, "autograd")
    batch = reference.buffer.sample(16)
    mixed.fast_update = None  # the next step by autograd, from the fast backend's state
    for agent in (mixed, reference):
        torch.manual_seed(3)
        agent.gradient_steps += 1
        agent.learn(batch, record=False)
    torch.testing.assert_close(params_of(mixed), params_of(reference), rtol=1e-4, atol=1e-5)


def test_numpy_acting_gives_torchs_actions():
    env = gym.make("Pendulum-v1")
    agent = SAC(SACConfig(**BASE), env.observation_space, env.action_space, 2, 0)
    backend_parity.assert_acting_agrees(agent, np.stack([env.observation_space.sample() for _ in range(8)]))
