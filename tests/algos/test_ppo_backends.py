"""PPO's two backends (algos/ppo.py: autograd; algos/ppo_fast.py: the hand-derived backward):
where the choice is made, that every PPOConfig field is either implemented by the fast backend
(same weights as autograd after real updates) or disables it, and that the numpy acting
mirror (nets/fast_act.py) computes the torch distributions' log-probs.

The field-coverage test is the guard against a loss option that only one backend knows: a new
PPOConfig field fails it until it is added to FIELD_VALUES below (and then must give the same
update on both backends) or to ppo_fast.FAST_UNSUPPORTED (and then must disable the fast one).
"""

import dataclasses

import gymnasium as gym
import numpy as np
import pytest
import torch
from gymnasium import spaces

from rlplaybook.algos.ppo import PPO, PPOConfig
from rlplaybook.algos.ppo_fast import FAST_UNSUPPORTED, fast_backend_unsupported
from rlplaybook.core.agent import Transition
from rlplaybook.core.errors import ConfigError
from rlplaybook.nets.fast_act import FAST_ACTIVATIONS, NumpyActor, plain_mlp_unsupported
from rlplaybook.nets.policy import ActorCritic

N_ENVS, UPDATES = 4, 3
ENVS = {"categorical": "CartPole-v1", "gaussian": "Pendulum-v1"}
# small and quick, with lr and clip schedules mid-way and both minibatch sizes in use
BASE = {"n_steps": 16, "batch_size": 24, "n_epochs": 2, "hidden_sizes": (16, 16), "lr": 3e-3,
        "ent_coef": 0.01, "clip_eps": 0.03}  # a narrow clip range: clipping binds in a few updates
TOTAL_STEPS = 1_000

# A non-default value for every field the fast backend implements (on top of BASE; extra keys
# are what the field needs to have an effect). Each must change the update, and both backends
# must agree on it.
FIELD_VALUES = {
    "gamma": {"gamma": 0.8},
    "gae_lambda": {"gae_lambda": 0.5},
    "n_steps": {"n_steps": 12},
    "lr": {"lr": 1e-2},
    "lr_schedule": {"lr_schedule": "cosine"},
    "ent_coef": {"ent_coef": 0.2},
    "ent_coef_final": {"ent_coef_final": 0.5},
    "vf_coef": {"vf_coef": 2.0},
    "max_grad_norm": {"max_grad_norm": 0.0},
    "hidden_sizes": {"hidden_sizes": (8, 8, 8)},
    "activation": {"activation": "relu"},  # elu etc. disable it (test_unsupported_structure_...)
    "shared_network": {"shared_network": True},
    "log_std_init": {"log_std_init": -1.0},  # Gaussian policies only
    "normalize_obs": {"normalize_obs": True},
    "normalize_reward": {"normalize_reward": True},
    "clip_obs": {"clip_obs": 0.3, "normalize_obs": True},
    "n_epochs": {"n_epochs": 4},
    "batch_size": {"batch_size": N_ENVS * 16},  # the whole rollout as one minibatch
    "clip_eps": {"clip_eps": 0.01},
    "clip_schedule": {"clip_schedule": "linear"},
    "clip_value": {"clip_value": 0.05},
    "normalize_advantages": {"normalize_advantages": False},
    "target_kl": {"target_kl": 1e-7},
    "ortho_init": {"ortho_init": False},
}
# a non-default value for each field the fast backend leaves to autograd
UNSUPPORTED_VALUES = {"recurrent": True, "squash": True, "int_value_head": True, "gamma_int": 0.9,
                      "ext_adv_coef": 1.0, "int_adv_coef": 0.5, "cost_critic": True, "use_sde": True,
                      "sde_sample_freq": 4}
SELECTOR = "ppo_backend"
HEADS = {"log_std_init": ["gaussian"], "squash": ["gaussian"], "use_sde": ["gaussian"]}  # default: both heads


def train(head: str, settings: dict, backend: str) -> tuple[PPO, list[dict]]:
    """UPDATES real PPO updates (act, observe, update) on a seeded vector env."""
    envs = gym.make_vec(ENVS[head], num_envs=N_ENVS, vectorization_mode="sync")
    try:
        torch.manual_seed(0)
        config = PPOConfig(**{**BASE, **settings, SELECTOR: backend})
        agent = PPO(config, envs.single_observation_space, envs.single_action_space, N_ENVS, 0,
                    total_steps=TOTAL_STEPS)
        obs, _ = envs.reset(seed=0)
        metrics = []
        while len(metrics) < UPDATES:
            action = agent.act(obs)
            next_obs, reward, terminated, truncated, info = envs.step(action)
            agent.observe(Transition(obs, action, reward, next_obs, terminated, truncated, info))
            obs = next_obs
            m = agent.update()
            if m is not None:
                metrics.append(m)
        return agent, metrics
    finally:
        envs.close()


def params_of(agent: PPO) -> torch.Tensor:
    return torch.cat([p.detach().reshape(-1) for p in agent.net.parameters()])


def test_every_config_field_is_implemented_by_the_fast_backend_or_disables_it():
    fields = {f.name for f in dataclasses.fields(PPOConfig)}  # the on-policy fields included
    assert {"gamma", "vf_coef", "clip_eps"} <= fields
    implemented, unsupported = set(FIELD_VALUES), set(FAST_UNSUPPORTED)
    assert not implemented & unsupported, "a field is either implemented or unsupported"
    missing = fields - implemented - unsupported - {SELECTOR}
    assert not missing, (f"PPOConfig fields {sorted(missing)} are neither given a value in FIELD_VALUES "
                         "(the fast backend must then reproduce autograd's update) nor listed in "
                         "ppo_fast.FAST_UNSUPPORTED (then they disable it)")
    assert implemented | unsupported | {SELECTOR} <= fields, "stale names"
    assert set(UNSUPPORTED_VALUES) == unsupported


@pytest.mark.parametrize("head,field", [(head, field) for field in FIELD_VALUES
                                        for head in HEADS.get(field, ENVS)])
def test_field_gives_the_same_update_on_both_backends(head, field):
    settings = FIELD_VALUES[field]
    fast, fast_metrics = train(head, settings, "fast")
    slow, slow_metrics = train(head, settings, "autograd")
    assert fast.fast_update is not None and slow.fast_update is None
    assert [m["ppo/backend_fast"] for m in fast_metrics + slow_metrics] == [1.0] * UPDATES + [0.0] * UPDATES
    torch.testing.assert_close(params_of(fast), params_of(slow), rtol=1e-5, atol=1e-6)
    torch.testing.assert_close(fast.optimizer.state_dict(), slow.optimizer.state_dict(), rtol=1e-5, atol=1e-6)
    for key in ("ppo/policy_loss", "ppo/value_loss", "ppo/entropy", "ppo/approx_kl", "ppo/epochs"):
        assert fast_metrics[-1][key] == pytest.approx(slow_metrics[-1][key], rel=1e-4, abs=1e-6), key
    # not vacuous: the field's value changes the update (the same settings, that field at BASE's
    # value or its default)
    baseline, _ = train(head, {k: v for k, v in settings.items() if k != field}, "autograd")
    same_shape = params_of(baseline).shape == params_of(slow).shape
    assert not same_shape or not torch.allclose(params_of(baseline), params_of(slow), rtol=1e-4, atol=1e-5)


@pytest.mark.parametrize("field", sorted(FAST_UNSUPPORTED))
def test_unsupported_field_makes_auto_pick_autograd_and_fast_refuse(field):
    head = HEADS.get(field, ["categorical"])[0]
    env = gym.make(ENVS[head])
    config = PPOConfig(**{**BASE, field: UNSUPPORTED_VALUES[field]})
    assert getattr(config, field) != getattr(PPOConfig(), field)
    agent = PPO(config, env.observation_space, env.action_space, 2, 0)
    assert agent.fast_update is None
    assert field in fast_backend_unsupported(config, agent.net, agent.optimizer)
    with pytest.raises(ConfigError, match=f"ppo_backend=fast cannot .*{field}=") as info:
        PPO(dataclasses.replace(config, ppo_backend="fast"), env.observation_space, env.action_space, 2, 0)
    assert "\n" not in str(info.value)


def test_auto_takes_the_fast_backend_where_it_applies_and_autograd_is_always_available():
    env = gym.make("CartPole-v1")
    auto = PPO(PPOConfig(**BASE), env.observation_space, env.action_space, 2, 0)
    assert fast_backend_unsupported(auto.config, auto.net, auto.optimizer) is None
    assert auto.fast_update is not None
    forced = PPO(PPOConfig(**BASE, ppo_backend="autograd"), env.observation_space, env.action_space, 2, 0)
    assert forced.fast_update is None


@pytest.mark.parametrize("obs_space,action_space,settings,reason", [
    (spaces.Box(-1, 1, (3,)), spaces.Discrete(2), {"activation": "elu"}, "activation=elu"),
    (spaces.Discrete(5), spaces.Discrete(2), {}, "featurizer"),
    (spaces.Box(-1, 1, (3,)), spaces.MultiDiscrete([2, 3]), {}, "MultiCategoricalHead"),
], ids=["elu", "discrete-obs", "multi-discrete"])
def test_unsupported_structure_names_its_reason(obs_space, action_space, settings, reason):
    agent = PPO(PPOConfig(**BASE, **settings), obs_space, action_space, 2, 0)
    assert agent.fast_update is None
    assert reason in fast_backend_unsupported(agent.config, agent.net, agent.optimizer)
    with pytest.raises(ConfigError, match=f"ppo_backend=fast cannot .*{reason}"):
        PPO(PPOConfig(**BASE, **settings, ppo_backend="fast"), obs_space, action_space, 2, 0)


def test_an_optimizer_other_than_plain_adam_disables_the_fast_backend():
    agent = PPO(PPOConfig(**BASE), spaces.Box(-1, 1, (3,)), spaces.Discrete(2), 2, 0)
    sgd = torch.optim.SGD(agent.net.parameters(), lr=0.1)
    assert "optimizer" in fast_backend_unsupported(agent.config, agent.net, sgd)
    adam_with_decay = torch.optim.Adam(agent.net.parameters(), weight_decay=1e-4)
    assert "optimizer" in fast_backend_unsupported(agent.config, agent.net, adam_with_decay)


def test_ppo_backend_fast_is_refused_before_the_run_starts(tmp_path):
    from rlplaybook.experiment import run

    spec = run.resolve("ppo", "FrozenLake-v1", sets={"ppo_backend": "fast", "tensorboard": False},
                       flags={"total_steps": 64})
    with pytest.raises(ConfigError, match="ppo_backend=fast cannot .*featurizer"):
        run.train(spec, str(tmp_path / "run"), console=False)
    assert not (tmp_path / "run").exists()


# ---- numpy acting (nets/fast_act.py) against the torch distributions ------------------------
@pytest.mark.parametrize("action_space,masked", [(spaces.Discrete(4), False), (spaces.Discrete(4), True),
                                                 (spaces.Box(-1, 1, (3,)), False)],
                         ids=["categorical", "categorical-masked", "gaussian"])
@pytest.mark.parametrize("activation", FAST_ACTIVATIONS)
@pytest.mark.parametrize("shared", [False, True])
def test_numpy_acting_computes_the_torch_distributions_log_probs(action_space, masked, activation, shared):
    obs_space = spaces.Box(-2, 2, (5,))
    model = ActorCritic(obs_space, action_space, (16, 8), activation, shared=shared, log_std_init=-0.3, seed=3)
    assert isinstance(model.fast_actor, NumpyActor)
    with torch.no_grad():  # a far-from-uniform policy, so log-probs differ across actions
        for p in model.parameters():
            p.mul_(3.0)
    rng = np.random.default_rng(0)
    obs = rng.uniform(-2, 2, (64, 5)).astype(np.float32)
    mask = None
    if masked:
        mask = rng.random((64, 4)) > 0.4
        mask[:, 0] = True
    dist, value = model.dist_and_value(obs, mask)
    for deterministic in (False, True):
        result = model.act(obs, mask, deterministic)
        actions = torch.as_tensor(result.actions)
        np.testing.assert_allclose(result.log_probs, dist.log_prob(actions).detach().numpy(),
                                   rtol=1e-5, atol=1e-5)
        np.testing.assert_allclose(result.values, value.detach().numpy(), rtol=1e-5, atol=1e-5)
        if mask is not None:
            assert mask[np.arange(64), result.actions].all()
        if deterministic:
            np.testing.assert_allclose(result.actions, dist.mode().detach().numpy(), atol=1e-6)


@pytest.mark.parametrize("kwargs,obs_space,action_space", [
    ({}, spaces.Box(-1, 1, (3,)), spaces.Discrete(2)),
    ({"activation": "relu", "shared": True}, spaces.Box(-1, 1, (3,)), spaces.Box(-1, 1, (2,))),
    ({"activation": "elu"}, spaces.Box(-1, 1, (3,)), spaces.Discrete(2)),
    ({"layer_norm": True}, spaces.Box(-1, 1, (3,)), spaces.Discrete(2)),
    ({"recurrent": True}, spaces.Box(-1, 1, (3,)), spaces.Discrete(2)),
    ({"squash": True}, spaces.Box(-1, 1, (3,)), spaces.Box(-1, 1, (2,))),
    ({}, spaces.Discrete(5), spaces.Discrete(2)),
    ({}, spaces.Box(-1, 1, (3,)), spaces.MultiDiscrete([2, 3])),
], ids=["mlp", "relu-shared-gaussian", "elu", "layer-norm", "recurrent", "squash", "discrete-obs",
        "multi-discrete"])
def test_one_check_decides_numpy_acting(kwargs, obs_space, action_space):
    model = ActorCritic(obs_space, action_space, (8,), **kwargs)
    reason = plain_mlp_unsupported(model, FAST_ACTIVATIONS)
    assert (model.fast_actor is None) == (reason is not None)
    if model.fast_actor is not None:
        assert model.fast_actor.refresh()
        model.double()  # new storage: refresh() asks the same check again (float64 on the CPU is fine)
        assert model.fast_actor.refresh()
