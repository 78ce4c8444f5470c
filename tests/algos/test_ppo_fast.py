"""The hand-derived PPO gradient step (algos/ppo_fast.py) against autograd: the same gradient
on one minibatch, the same parameters, metrics and optimizer state after whole learn() calls,
interchangeable checkpoints, and the cases left to autograd. (tests/algos/test_ppo_backends.py:
the backend choice and every config field on both backends.)"""

import io

import numpy as np
import pytest
import torch
from gymnasium import spaces
from learning import assert_learns

from rlplaybook.algos.ppo import PPO, PPOConfig, ppo_loss
from rlplaybook.algos.ppo_fast import FastPPOUpdate, fast_backend_unsupported
from rlplaybook.core.errors import ConfigError
from rlplaybook.core.returns import normalize_advantages

N_ENVS, N_STEPS = 4, 24
OBS = spaces.Box(-np.inf, np.inf, (5,), np.float32)
ACTIONS = {"categorical": spaces.Discrete(3), "gaussian": spaces.Box(-1.0, 1.0, (2,), np.float32)}


def make_agent(head="categorical", seed=0, obs_space=OBS, masked=False, **settings) -> PPO:
    """A PPO agent with a full rollout buffer of random data whose old log-probs are the
    current policy's, perturbed so that ratios fall both inside and outside the clip range
    (`masked`: about a third of the actions masked at each step, never the one taken)."""
    settings = {"n_steps": N_STEPS, "batch_size": 32, "n_epochs": 3, "hidden_sizes": (16, 8),
                "ent_coef": 0.05, "vf_coef": 0.7, **settings}
    torch.manual_seed(seed)
    agent = PPO(PPOConfig(**settings), obs_space, ACTIONS[head], N_ENVS, seed, total_steps=10_000)
    agent.steps = 3_000  # mid-run: lr and clip schedules are not at their end points
    rng = np.random.default_rng(seed)
    for _ in range(N_STEPS):
        obs = rng.normal(size=(N_ENVS, *obs_space.shape)).astype(np.float32)
        mask = None
        if masked:
            mask = rng.random((N_ENVS, ACTIONS[head].n)) > 0.35
            mask[np.arange(N_ENVS), rng.integers(0, ACTIONS[head].n, N_ENVS)] = True
        result = agent.net.act(obs, mask)
        log_probs = result.log_probs + rng.normal(0.0, 0.3, N_ENVS).astype(np.float32)
        values = result.values + rng.normal(0.0, 0.5, N_ENVS).astype(np.float32)  # V moves off V_old
        agent.buffer.add(obs, result.actions, rng.normal(size=N_ENVS), rng.random(N_ENVS) < 0.1,
                         np.zeros(N_ENVS, bool), values, log_probs, None, mask)
    agent.buffer.compute_returns_and_advantages(rng.normal(size=N_ENVS), 0.99, 0.95)
    return agent


def fast_update_of(agent: PPO) -> FastPPOUpdate:
    """The agent's own fast update (PPO's hook), or a new one."""
    if getattr(agent, "fast_update", None) is None:
        agent.fast_update = FastPPOUpdate(agent)
    return agent.fast_update


def autograd_learn(agent: PPO) -> dict[str, float]:
    agent.fast_update = None  # PPO.learn's own autograd path
    return PPO.learn(agent)


def autograd_gradient(agent: PPO, mb, clip: float, ent_coef: float) -> torch.Tensor:
    """The flat gradient of PPO.learn's loss (ppo_loss) by autograd."""
    c = agent.config
    dist, value = agent.net.dist_and_value(mb.obs, mb.masks)
    adv = normalize_advantages(mb.advantages) if c.normalize_advantages else mb.advantages
    terms = ppo_loss(dist.log_prob(mb.actions) - mb.old_log_probs, adv, value, mb.old_values, mb.returns,
                     dist.entropy(), clip, c.clip_value, c.vf_coef, ent_coef)
    grads = torch.autograd.grad(terms.loss, list(agent.net.parameters()))
    return torch.cat([g.reshape(-1) for g in grads])


def params_of(agent: PPO) -> torch.Tensor:
    return torch.cat([p.detach().reshape(-1) for p in agent.net.parameters()])


@pytest.mark.parametrize("head", ["categorical", "gaussian"])
@pytest.mark.parametrize("activation", ["tanh", "relu"])
@pytest.mark.parametrize("normalize_advantages", [True, False])
@pytest.mark.parametrize("shared", [False, True])
@pytest.mark.parametrize("clip_value", [None, 0.3])
def test_gradient_matches_autograd(head, activation, normalize_advantages, shared, clip_value):
    agent = make_agent(head, activation=activation, normalize_advantages=normalize_advantages,
                       shared_network=shared, clip_value=clip_value)
    fast = FastPPOUpdate(agent)
    clip = 0.2
    for mb in agent.buffer.minibatches(40, agent.rng):  # the last minibatch is smaller (16)
        dist, value = agent.net.dist_and_value(mb.obs)
        ratio = (dist.log_prob(mb.actions) - mb.old_log_probs).exp()
        assert ((ratio - 1).abs() > clip).any() and ((ratio - 1).abs() < clip).any()
        if clip_value is not None:  # both branches of the value clipping are taken
            moved = (value - mb.old_values).abs()
            assert (moved > clip_value).any() and (moved < clip_value).any()
        for ent_coef in (0.0, 0.05):
            fast.gradient(fast.prepare(mb, masked=False), clip, ent_coef)
            expected = autograd_gradient(agent, mb, clip, ent_coef)
            got = torch.cat([p.grad.reshape(-1) for p in agent.net.parameters()])  # views of flat.grad
            torch.testing.assert_close(got, expected, rtol=1e-5, atol=1e-7)


@pytest.mark.parametrize("head", ["categorical", "gaussian"])
@pytest.mark.parametrize("settings", [
    {},
    {"batch_size": N_ENVS * N_STEPS},  # one minibatch: the whole rollout (RL-Zoo CartPole)
    {"activation": "relu", "hidden_sizes": (16, 8, 8), "batch_size": 40, "max_grad_norm": 0.0,
     "normalize_advantages": False},
    {"hidden_sizes": ()},  # linear policy and value
    {"shared_network": True, "batch_size": 1024, "clip_schedule": "linear", "ent_coef_final": 0.0},
    {"target_kl": 0.005, "n_epochs": 6},
    {"clip_value": 0.3, "batch_size": 40},
    {"ent_coef": 0.0, "batch_size": 40},  # H only a diagnostic: computed once, after the epochs
    {"ent_coef": 0.0, "batch_size": N_ENVS * N_STEPS},
], ids=["default", "whole-rollout", "relu-deep-uneven-noclip", "linear", "shared-schedules",
                         "target_kl", "clip_value", "no-entropy-bonus", "no-entropy-bonus-whole-rollout"])
def test_learn_matches_autograd(head, settings):
    fast_agent, slow_agent = make_agent(head, **settings), make_agent(head, **settings)
    fast = fast_update_of(fast_agent)
    assert fast_backend_unsupported(fast_agent.config, fast_agent.net, fast_agent.optimizer) is None
    assert fast.applies()
    for _ in range(2):  # the second call starts from Adam state the first left
        fast_metrics, slow_metrics = fast.learn(), autograd_learn(slow_agent)
        assert fast_metrics.keys() == slow_metrics.keys()
        assert (fast_metrics.pop("ppo/backend_fast"), slow_metrics.pop("ppo/backend_fast")) == (1.0, 0.0)
        for key, value in slow_metrics.items():
            assert fast_metrics[key] == pytest.approx(value, rel=1e-4, abs=1e-6), key
        torch.testing.assert_close(params_of(fast_agent), params_of(slow_agent), rtol=1e-5, atol=1e-6)
    fast_state, slow_state = fast_agent.optimizer.state_dict(), slow_agent.optimizer.state_dict()
    torch.testing.assert_close(fast_state, slow_state, rtol=1e-5, atol=1e-6)
    if "target_kl" in settings:
        assert fast_metrics["ppo/epochs"] < settings["n_epochs"]


def roundtrip(state):
    """Through torch.save / torch.load, as a checkpoint is."""
    buffer = io.BytesIO()
    torch.save(state, buffer)
    buffer.seek(0)
    return torch.load(buffer, weights_only=False)


@pytest.mark.parametrize("saved_by", ["fast", "autograd"])
def test_checkpoints_are_interchangeable(saved_by):
    """A checkpoint written by either path resumes identically on both."""
    source = make_agent()
    if saved_by == "fast":
        fast_update_of(source).learn()
    else:
        autograd_learn(source)
    state = roundtrip(source.state_dict())
    resumed_fast, resumed_slow = make_agent(seed=1), make_agent(seed=1)  # different weights
    fast = fast_update_of(resumed_fast)  # flattened before loading: the loads copy in place
    resumed_fast.load_state_dict(state)
    resumed_slow.load_state_dict(roundtrip(state))
    for agent in (resumed_fast, resumed_slow):  # the same rollout as the source's
        agent.buffer = source.buffer
    fast.learn()
    autograd_learn(resumed_slow)
    torch.testing.assert_close(params_of(resumed_fast), params_of(resumed_slow), rtol=1e-5, atol=1e-6)
    torch.testing.assert_close(resumed_fast.optimizer.state_dict(), resumed_slow.optimizer.state_dict(),
                               rtol=1e-5, atol=1e-6)


@pytest.mark.parametrize("order", ["fast-autograd-fast", "autograd-then-fast"])
def test_paths_alternate_on_one_agent(order):
    """Autograd steps (a masked rollout's) between fast ones, or before the fast update is
    built, continue the same Adam state."""
    mixed, reference = make_agent(), make_agent()
    if order == "fast-autograd-fast":
        fast = fast_update_of(mixed)
        fast.learn()
        autograd_learn(mixed)
    else:
        autograd_learn(mixed)
        autograd_learn(mixed)
        fast = FastPPOUpdate(mixed)
    fast.learn()
    for _ in range(3):
        autograd_learn(reference)
    torch.testing.assert_close(params_of(mixed), params_of(reference), rtol=1e-5, atol=1e-6)
    torch.testing.assert_close(mixed.optimizer.state_dict(), reference.optimizer.state_dict(),
                               rtol=1e-5, atol=1e-6)


def test_storage_moved_is_reflattened():
    fast_agent, slow_agent = make_agent(), make_agent()
    fast = fast_update_of(fast_agent)
    fast.learn()
    autograd_learn(slow_agent)
    for p in fast_agent.net.parameters():  # e.g. `.to()` or `param.data = ...`
        p.data = p.data.clone()
    assert fast.applies()
    fast.learn()
    autograd_learn(slow_agent)
    torch.testing.assert_close(params_of(fast_agent), params_of(slow_agent), rtol=1e-5, atol=1e-6)


@pytest.mark.parametrize("batch_size", [40, N_ENVS * N_STEPS], ids=["minibatches", "whole-rollout"])
@pytest.mark.parametrize("ent_coef", [0.0, 0.05])
def test_masked_rollout_takes_the_fast_path_and_matches_autograd(batch_size, ent_coef):
    fast_agent, slow_agent = (make_agent(masked=True, batch_size=batch_size, ent_coef=ent_coef)
                              for _ in range(2))
    assert not fast_agent.buffer.action_masks.all()
    fast = fast_update_of(fast_agent)
    assert fast.applies()
    fast_metrics, slow_metrics = fast.learn(), autograd_learn(slow_agent)
    assert fast_metrics["ppo/entropy"] == pytest.approx(slow_metrics["ppo/entropy"], rel=1e-5)
    assert fast_metrics["ppo/policy_loss"] == pytest.approx(slow_metrics["ppo/policy_loss"], rel=1e-5)
    torch.testing.assert_close(params_of(fast_agent), params_of(slow_agent), rtol=1e-5, atol=1e-6)
    # without the masks the entropy (over the valid actions only) would be another number
    unmasked = make_agent(masked=True, batch_size=batch_size, ent_coef=ent_coef)
    unmasked.buffer.action_masks[:] = True
    assert fast_update_of(unmasked).learn()["ppo/entropy"] > fast_metrics["ppo/entropy"] + 0.05


def test_float64_parameters_fall_back_to_autograd_or_are_refused_by_fast():
    agent = make_agent()
    fast = fast_update_of(agent)
    assert fast.applies()
    agent.net.double()
    assert not fast.applies()
    agent.config.ppo_backend = "fast"
    with pytest.raises(ConfigError, match="ppo_backend=fast .*not float32"):
        fast.applies()


@pytest.mark.parametrize("head,obs_space,settings", [
    ("categorical", OBS, {"recurrent": True}),
    ("categorical", OBS, {"activation": "elu"}),
    ("gaussian", OBS, {"squash": True}),
    ("categorical", spaces.Discrete(7), {}),  # one-hot featurizer before the trunk
], ids=["recurrent", "elu", "squash", "discrete-obs"])
def test_unsupported_configurations_use_autograd(head, obs_space, settings):
    settings = {"hidden_sizes": (8,), **settings}
    torch.manual_seed(0)
    agent = PPO(PPOConfig(**settings), obs_space, ACTIONS[head], 2, 0)
    assert fast_backend_unsupported(agent.config, agent.net, agent.optimizer) is not None
    assert agent.fast_update is None


@pytest.mark.slow
def test_ppo_with_the_fast_update_holds_cartpole(monkeypatch):
    """PPO's CartPole learning test (tests/algos/test_policy_gradient_learning.py leaves it
    here): the shipped preset for 50,000 env steps (its 100,000 are for the benchmark),
    seeds 0-2, the final greedy evaluation judged; the fast update must do the learning.
    Seeds 0-2 ended at 500 here; ~20-40 s per seed."""
    calls = []
    learn = FastPPOUpdate.learn
    monkeypatch.setattr(FastPPOUpdate, "learn", lambda self: calls.append(1) or learn(self))
    assert_learns("ppo", "CartPole-v1", seeds=(0, 1, 2), steps=50_000, median=475, floor=400,
                  sets={"eval_every": 0})
    assert calls  # the fast path did the learning
