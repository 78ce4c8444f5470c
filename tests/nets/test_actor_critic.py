"""ActorCritic: shapes per space, numpy fast path == torch path, recurrence, state dicts,
and two tiny learning checks on the probe envs (through RolloutBuffer)."""

from __future__ import annotations

import io

import numpy as np
import pytest
import torch
from gymnasium import spaces

from rlplaybook.buffers import RolloutBuffer
from rlplaybook.envs.probes import ProbeObsActionRewardEnv, ProbeTwoStepEnv
from rlplaybook.nets import ActorCritic

IMAGE = spaces.Box(0, 255, (36, 36, 3), np.uint8)
SPACE_PAIRS = [
    (spaces.Box(-1, 1, (4,)), spaces.Discrete(3)),
    (spaces.Box(-1, 1, (4,), dtype=np.float64), spaces.Box(-2, 2, (2,))),
    (spaces.Discrete(5), spaces.MultiDiscrete([2, 3])),
    (IMAGE, spaces.Discrete(4)),
    (spaces.Dict({"img": IMAGE, "vec": spaces.Box(-1, 1, (3,))}), spaces.Box(-1, 1, (1,))),
]


@pytest.fixture(autouse=True)
def _seed():
    torch.manual_seed(0)


def batch_of(space, n, seed=0):
    space.seed(seed)
    samples = [space.sample() for _ in range(n)]
    if isinstance(space, spaces.Dict):
        return {k: np.stack([s[k] for s in samples]) for k in space.spaces}
    return np.stack(samples)


@pytest.mark.parametrize("shared", [False, True])
@pytest.mark.parametrize("obs_space, action_space", SPACE_PAIRS)
def test_act_and_dist_and_value_agree_for_every_space(obs_space, action_space, shared):
    model = ActorCritic(obs_space, action_space, hidden_sizes=(16,), shared=shared)
    obs = batch_of(obs_space, 6)
    result = model.act(obs)
    assert result.log_probs.shape == result.values.shape == (6,)
    env_actions = model.env_action(result.actions)
    assert all(action_space.contains(a.astype(action_space.dtype)) for a in env_actions)
    dist, value = model.dist_and_value(obs)
    np.testing.assert_allclose(
        dist.log_prob(torch.as_tensor(result.actions)).detach().numpy(), result.log_probs,
        rtol=1e-4, atol=1e-4)
    np.testing.assert_allclose(value.detach().numpy(), result.values, rtol=1e-5, atol=1e-5)
    np.testing.assert_allclose(model.value(obs).detach().numpy(), result.values, atol=1e-5)
    greedy = model.act(obs, deterministic=True).actions
    np.testing.assert_allclose(greedy, dist.mode().detach().numpy(), atol=1e-5)


def test_shared_trunk_versus_separate_trunks():
    obs_space, action_space = spaces.Box(-1, 1, (4,)), spaces.Discrete(2)
    separate = ActorCritic(obs_space, action_space, shared=False)
    shared = ActorCritic(obs_space, action_space, shared=True)
    n_sep = sum(p.numel() for p in separate.parameters())
    n_shared = sum(p.numel() for p in shared.parameters())
    assert n_sep - n_shared == 4 * 64 + 64 + 64 * 64 + 64  # exactly one trunk fewer
    # separate: the policy loss leaves the critic trunk untouched
    dist, value = separate.dist_and_value(torch.randn(5, 4))
    dist.log_prob(torch.zeros(5)).sum().backward()
    assert all(p.grad is None for p in separate.critic_encoder.parameters())
    assert all(p.grad is not None for p in separate.actor_encoder.parameters())


def test_fast_path_is_used_for_flat_obs_and_matches_torch_sampling():
    model = ActorCritic(spaces.Box(-1, 1, (4,)), spaces.Discrete(3), seed=1)
    assert model.fast_actor is not None
    with torch.no_grad():  # make the policy far from uniform
        model.action_head.logits.weight.mul_(200.0)
    obs = np.repeat(batch_of(spaces.Box(-1, 1, (4,)), 1), 30_000, axis=0).astype(np.float32)
    probs = model.dist_and_value(obs[:1])[0].probs[0].detach()
    freq = np.bincount(model.act(obs).actions, minlength=3) / len(obs)
    np.testing.assert_allclose(freq, probs.numpy(), atol=0.012)


def test_fast_path_honours_action_masks():
    model = ActorCritic(spaces.Box(-1, 1, (4,)), spaces.Discrete(4))
    mask = np.array([[False, True, False, True]] * 500)
    result = model.act(np.zeros((500, 4), np.float32), mask=mask)
    assert set(np.unique(result.actions)) <= {1, 3}
    dist, _ = model.dist_and_value(np.zeros((500, 4), np.float32), mask=mask)
    expected = dist.log_prob(torch.as_tensor(result.actions)).detach().numpy()
    np.testing.assert_allclose(result.log_probs, expected, atol=1e-5)


def test_fast_path_sees_optimizer_steps_loads_and_replaced_storage():
    model = ActorCritic(spaces.Box(-1, 1, (3,)), spaces.Box(-1, 1, (2,)))
    obs = np.ones((2, 3), np.float32)
    before = model.act(obs, deterministic=True).actions
    optimizer = torch.optim.Adam(model.parameters(), lr=0.1)
    dist, value = model.dist_and_value(obs)
    (-dist.mode().sum() - value.sum()).backward()
    optimizer.step()
    after = model.act(obs, deterministic=True)
    assert not np.allclose(after.actions, before)
    np.testing.assert_allclose(after.actions, model.dist_and_value(obs)[0].mode().detach(),
                               atol=1e-5)
    other = ActorCritic(spaces.Box(-1, 1, (3,)), spaces.Box(-1, 1, (2,)))
    other.act(obs)  # take views before loading
    other.load_state_dict(model.state_dict())
    np.testing.assert_allclose(other.act(obs, deterministic=True).actions, after.actions)
    model.value_head.bias.data = torch.tensor([5.0])  # new storage, not an in-place write
    assert model.act(obs).values == pytest.approx(model.value(obs).detach().numpy(), abs=1e-5)


def test_state_dict_saves_with_weights_only_and_resumes_sampling():
    model = ActorCritic(spaces.Box(-1, 1, (4,)), spaces.Discrete(5), seed=3)
    obs = np.zeros((8, 4), np.float32)
    model.act(obs)
    blob = io.BytesIO()
    torch.save(model.state_dict(), blob)
    blob.seek(0)
    restored = ActorCritic(spaces.Box(-1, 1, (4,)), spaces.Discrete(5), seed=99)
    restored.load_state_dict(torch.load(blob, weights_only=True))
    for _ in range(3):
        np.testing.assert_array_equal(restored.act(obs).actions, model.act(obs).actions)


def test_torch_seed_fixes_acting_when_no_seed_given():
    runs = []
    for _ in range(2):
        torch.manual_seed(7)
        model = ActorCritic(spaces.Box(-1, 1, (4,)), spaces.Discrete(5))
        runs.append(model.act(np.zeros((16, 4), np.float32)).actions)
    np.testing.assert_array_equal(*runs)


@pytest.mark.parametrize("shared", [False, True])
def test_recurrent_sequence_replay_equals_stepping(shared):
    model = ActorCritic(spaces.Box(-1, 1, (3,)), spaces.Discrete(2), recurrent=True,
                        shared=shared, gru_size=8)
    assert model.state_size == (8 if shared else 16)
    n_steps, batch = 5, 3
    obs = torch.randn(n_steps, batch, 3)
    starts = torch.zeros(n_steps, batch)
    starts[0] = 1
    starts[3, 1] = 1
    state0 = torch.randn(batch, model.state_size)
    dist, values = model.evaluate_sequence(obs, state0, starts)
    state, step_logits, step_values = state0, [], []
    for t in range(n_steps):
        d, v, state = model.step(obs[t], state, starts[t])
        step_logits.append(d.logits)
        step_values.append(v)
    torch.testing.assert_close(values, torch.cat(step_values))
    torch.testing.assert_close(dist.logits, torch.cat(step_logits))
    # an episode start forgets the past: same output as from a zero state
    _, v_start, _ = model.step(obs[3], torch.randn(batch, model.state_size), torch.ones(batch))
    _, v_zero, _ = model.step(obs[3], model.initial_state(batch), torch.zeros(batch))
    torch.testing.assert_close(v_start, v_zero)
    # act carries the state
    result = model.act(obs[0].numpy(), state=model.initial_state(batch),
                       episode_starts=np.ones(batch))
    assert result.state.shape == (batch, model.state_size)
    with pytest.raises(RuntimeError, match="step"):
        model.dist_and_value(obs[0])


def test_policy_gradient_learns_obs_conditioned_action_probe():
    """REINFORCE on ProbeObsActionReward: the policy must read the obs to earn +1."""
    env = ProbeObsActionRewardEnv()
    env.reset(seed=0)
    model = ActorCritic(env.observation_space, env.action_space, hidden_sizes=(16,), seed=0)
    optimizer = torch.optim.Adam(model.parameters(), lr=0.02)
    rng = np.random.default_rng(0)
    for _ in range(60):
        obs = rng.choice([-1.0, 1.0], size=(64, 1)).astype(np.float32)
        result = model.act(obs)
        rewards = np.where(result.actions == (obs[:, 0] > 0), 1.0, -1.0)
        dist, _ = model.dist_and_value(obs)
        loss = -(dist.log_prob(torch.as_tensor(result.actions)) * torch.as_tensor(rewards)).mean()
        optimizer.zero_grad()
        loss.backward()
        optimizer.step()
    greedy = model.act(np.array([[-1.0], [1.0]], np.float32), deterministic=True).actions
    assert greedy.tolist() == [0, 1]


def test_value_learns_discounted_two_step_probe_through_the_buffer():
    """Random policy on ProbeTwoStep, GAE(lambda=0) targets: bootstrapping must carry the
    step-2 reward back, giving V([c,0]) = gamma c."""
    gamma, n_envs, n_steps = 0.9, 8, 16
    envs = [ProbeTwoStepEnv() for _ in range(n_envs)]
    obs = np.stack([e.reset(seed=i)[0] for i, e in enumerate(envs)])
    model = ActorCritic(envs[0].observation_space, envs[0].action_space, hidden_sizes=(32,))
    optimizer = torch.optim.Adam(model.parameters(), lr=0.01)
    buffer = RolloutBuffer(n_steps, n_envs, envs[0].observation_space, envs[0].action_space)
    for _ in range(40):
        buffer.reset()
        for _ in range(n_steps):
            result = model.act(obs)
            steps = [e.step(a) for e, a in zip(envs, result.actions)]
            next_obs = np.stack([s[0] for s in steps])
            terminated = np.array([s[2] for s in steps])
            for i in np.flatnonzero(terminated):
                next_obs[i] = envs[i].reset()[0]
            buffer.add(obs, result.actions, np.array([s[1] for s in steps]), terminated,
                       np.zeros(n_envs, bool), result.values, result.log_probs)
            obs = next_obs
        buffer.compute_returns_and_advantages(model.act(obs).values, gamma, gae_lambda=0.0)
        for batch in buffer.minibatches(32, np.random.default_rng(0)):
            loss = (model.value(batch.obs) - batch.returns).pow(2).mean()
            optimizer.zero_grad()
            loss.backward()
            optimizer.step()
    probe = torch.tensor([[1.0, 1.0], [-1.0, 1.0], [1.0, 0.0], [-1.0, 0.0]])
    values = model.value(probe).detach().numpy()
    np.testing.assert_allclose(values, [1.0, -1.0, gamma, -gamma], atol=0.15)


def test_deepcopy_and_pickle_give_independent_fast_paths():
    import copy
    import pickle

    model = ActorCritic(spaces.Box(-1, 1, (3,)), spaces.Discrete(2))
    obs = np.zeros((2, 3), np.float32)
    model.act(obs)  # views taken on the original
    for clone in (copy.deepcopy(model), pickle.loads(pickle.dumps(model))):
        with torch.no_grad():
            clone.value_head.bias.fill_(10.0)
        np.testing.assert_allclose(clone.act(obs).values, 10.0, atol=1e-5)
        np.testing.assert_allclose(model.act(obs).values, 0.0, atol=1e-5)
