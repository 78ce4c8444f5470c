"""What the numpy-backend parity tests of DQN and SAC share (test_dqn_backends.py,
test_sac_backends.py): real training through the Trainer's collector, and the check that every
config field is classified."""

import dataclasses

import numpy as np
import pytest
import torch

from rlplaybook.envs.make import make_vec_env
from rlplaybook.experiment.collector import VectorEnvCollector

# a non-default value for each OffPolicyConfig field (and tau, target_update_interval, which
# DQN and SAC both have) that the fast backends implement, on top of a test's small BASE (extra
# keys are what the field needs to have an effect)
OFF_POLICY_FIELD_VALUES = {
    "gamma": {"gamma": 0.8},
    "lr": {"lr": 1e-2},
    "buffer_size": {"buffer_size": 100},  # overwritten before the end
    "learning_starts": {"learning_starts": 150},
    "batch_size": {"batch_size": 16},
    "train_freq": {"train_freq": 3},
    "gradient_steps": {"gradient_steps": 3},
    "n_step": {"n_step": 3},
    "hidden_sizes": {"hidden_sizes": (8, 8, 8)},
    "activation": {"activation": "tanh"},
    "max_grad_norm": {"max_grad_norm": 0.05},  # binds
    "prioritized": {"prioritized": True},
    "per_alpha": {"prioritized": True, "per_alpha": 1.0},
    "per_beta": {"prioritized": True, "per_beta": 1.0},
    "per_eps": {"prioritized": True, "per_eps": 0.5},
    "tau": {"tau": 0.3},
    "target_update_interval": {"target_update_interval": 3},
}
# fields the gradient step never reads: logging, checkpoint contents, the recorded dataset
OUTSIDE_THE_STEP = {"log_every", "replay_in_checkpoint", "record_replay", "record_replay_id"}
# hindsight relabelling needs a goal env's Dict observations, which the numpy networks do not take
HER_FIELDS = {"her", "her_strategy", "her_k", "her_reward", "her_distance_threshold",
              "her_terminal_on_success"}
# fields for image observations, whose encoders only autograd trains (the fast backends refuse images)
IMAGE_FIELDS = {"augment_shift", "image_features"}


def train(make_agent, env_id: str, n_envs: int, env_steps: int):
    """`env_steps` env steps of real training (the collector, observe, update) on a seeded vector
    env; `make_agent(obs_space, action_space)` builds the agent under torch seed 0."""
    collector = VectorEnvCollector(make_vec_env(env_id, n_envs, vectorization="sync"))
    try:
        torch.manual_seed(0)
        agent = make_agent(collector.envs.single_observation_space, collector.envs.single_action_space)
        collector.start(0, None)
        metrics = []
        for _ in range(env_steps // n_envs):
            agent.observe(collector.step(agent).transition)
            m = agent.update()
            if m is not None:
                metrics.append(m)
        return agent, metrics
    finally:
        collector.close()


def check_every_field_is_classified(config_cls, implemented: set, unsupported: set, selector: str,
                                    module: str) -> None:
    fields = {f.name for f in dataclasses.fields(config_cls)}  # the shared off-policy fields included
    assert {"gamma", "n_step", "prioritized", selector} <= fields
    groups = [implemented, unsupported, OUTSIDE_THE_STEP, HER_FIELDS, IMAGE_FIELDS & fields, {selector}]
    assert sum(len(g) for g in groups) == len(set().union(*groups)), "each field is in one group"
    missing = fields - set().union(*groups)
    assert not missing, (f"{config_cls.__name__} fields {sorted(missing)} are not classified: give them "
                         "a value in FIELD_VALUES (the fast backend must then reproduce autograd's update) "
                         f"or list them in {module}.FAST_UNSUPPORTED (then they disable it)")
    assert set().union(*groups) <= fields, "stale names"


def assert_backends_agree(field: str, settings: dict, train, params_of, optimizers: tuple[str, ...],
                          metric_keys: tuple[str, ...], backend_key: str, tolerance: dict) -> None:
    """`train(settings, backend)` on both backends ends with the same parameters, Adam state,
    priorities and last metrics (to `tolerance`: (rtol, atol) per kind), and the field's value
    changes the result (the same settings with that field at its baseline)."""
    fast, fast_metrics = train(settings, "fast")
    slow, slow_metrics = train(settings, "autograd")
    assert fast.fast_update is not None and slow.fast_update is None
    assert fast.gradient_steps == slow.gradient_steps > 0
    rtol, atol = tolerance["params"]
    torch.testing.assert_close(params_of(fast), params_of(slow), rtol=rtol, atol=atol)
    rtol, atol = tolerance["moments"]
    for optimizer in optimizers:
        for name in ("exp_avg", "exp_avg_sq", "step_count"):
            torch.testing.assert_close(getattr(getattr(fast, optimizer), name),
                                       getattr(getattr(slow, optimizer), name), rtol=rtol, atol=atol)
    if fast.config.prioritized:
        rtol, atol = tolerance["priorities"]
        np.testing.assert_allclose(fast.buffer.tree.sums, slow.buffer.tree.sums, rtol=rtol, atol=atol)
    assert len(fast_metrics) == len(slow_metrics) > 0
    assert {m[backend_key] for m in fast_metrics} == {1.0}
    assert {m[backend_key] for m in slow_metrics} == {0.0}
    rtol, atol = tolerance["metrics"]
    for key in metric_keys:
        assert fast_metrics[-1][key] == pytest.approx(slow_metrics[-1][key], rel=rtol, abs=atol), key
    # not vacuous: the field's value changes the result
    baseline, _ = train({k: v for k, v in settings.items() if k != field}, "autograd")
    same_shape = params_of(baseline).shape == params_of(slow).shape
    rtol, atol = tolerance["effect"]
    assert not same_shape or not torch.allclose(params_of(baseline), params_of(slow), rtol=rtol, atol=atol)


def assert_acting_agrees(agent, obs: np.ndarray) -> None:
    """The fast backend's numpy acting (what `agent.policy` uses while `fast_update` is set)
    gives torch's actions: greedy, and exploring with the same torch and numpy draws."""
    fast = agent.fast_update
    assert fast is not None
    for deterministic in (True, False):
        actions = []
        for agent.fast_update in (fast, None):
            torch.manual_seed(5)
            agent.rng = np.random.default_rng(5)
            actions.append(agent.policy(obs, deterministic))
        agent.fast_update = fast
        np.testing.assert_allclose(actions[0], actions[1], rtol=1e-5, atol=1e-6)
