"""Property-based tests (hypothesis): return math against naive loops, replay persistence,
the sum tree, FrameStack, snapshot encoding and `--set` parsing round-trips."""

import io

import numpy as np
import pytest
import torch
from gymnasium import spaces
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st
from hypothesis.extra import numpy as hnp

from rlplaybook.buffers.prioritized import PrioritizedReplayBuffer, SumTree
from rlplaybook.buffers.replay import ReplayBuffer
from rlplaybook.core.config import apply_overrides, parse_set_args, to_dict
from rlplaybook.core.returns import gae, n_step_return, reward_to_go
from rlplaybook.envs.snapshot import decode, encode
from rlplaybook.envs.wrappers import FrameStack
from rlplaybook.experiment.trainer import TrainerConfig

FAST = settings(max_examples=40, deadline=None, suppress_health_check=[HealthCheck.too_slow])
floats = st.floats(-10, 10, allow_nan=False, width=32)


@st.composite
def rollouts(draw):
    t, n = draw(st.integers(1, 12)), draw(st.integers(1, 3))
    arr = lambda: draw(hnp.arrays(np.float32, (t, n), elements=floats))  # noqa: E731
    term = draw(hnp.arrays(bool, (t, n)))
    trunc = draw(hnp.arrays(bool, (t, n))) & ~term
    return arr(), arr(), arr(), term, term | trunc


@FAST
@given(rollouts(), st.floats(0, 1), st.floats(0, 1))
def test_gae_matches_the_naive_per_env_loop(data, gamma, lam):
    rewards, values, next_values, term, dones = data
    adv, ret = gae(rewards, values, next_values, term, dones, gamma, lam)
    t_len, n = rewards.shape
    for e in range(n):
        for t in range(t_len):  # A_t = sum_k (gamma lam)^k delta_{t+k} inside the episode
            total, weight = 0.0, 1.0
            for k in range(t, t_len):
                delta = rewards[k, e] + gamma * (1 - term[k, e]) * next_values[k, e] - values[k, e]
                total += weight * delta
                if dones[k, e]:
                    break
                weight *= gamma * lam
            assert adv[t, e] == pytest.approx(total, rel=1e-4, abs=1e-3)
    np.testing.assert_allclose(ret, adv + values, rtol=1e-6)


@FAST
@given(st.lists(floats, min_size=1, max_size=30), st.floats(0, 1))
def test_reward_to_go_matches_the_definition(rewards, gamma):
    got = reward_to_go(rewards, gamma)
    for t in range(len(rewards)):
        want = sum(gamma ** (k - t) * rewards[k] for k in range(t, len(rewards)))
        assert got[t] == pytest.approx(want, rel=1e-9, abs=1e-9)


@FAST
@given(st.integers(1, 6), st.integers(1, 5), st.floats(0, 1), st.data())
def test_n_step_return_matches_the_naive_window(n, batch, gamma, data):
    rewards = data.draw(hnp.arrays(np.float64, (batch, n), elements=floats))
    term = data.draw(hnp.arrays(bool, (batch, n)))
    dones = term | data.draw(hnp.arrays(bool, (batch, n)))
    valid_len = data.draw(hnp.arrays(np.int64, (batch,), elements=st.integers(1, n)))
    valid = np.arange(n)[None, :] < valid_len[:, None]
    g, discount, last = n_step_return(rewards, term, dones, valid, gamma)
    for b in range(batch):
        total, m = 0.0, 0
        for i in range(valid_len[b]):
            total += gamma ** i * rewards[b, i]
            m = i + 1
            if dones[b, i]:
                break
        assert g[b] == pytest.approx(total, rel=1e-9, abs=1e-9) and last[b] == m - 1
        assert discount[b] == pytest.approx(gamma ** m * (1 - term[b, m - 1]))


@FAST
@given(st.integers(1, 20), st.integers(1, 3), st.integers(0, 50), st.booleans())
def test_replay_survives_a_checkpoint_round_trip(capacity, n_envs, steps, prioritized):
    obs_space = spaces.Box(-1, 1, (2,), np.float32)
    act_space = spaces.Discrete(3)
    cls = PrioritizedReplayBuffer if prioritized else ReplayBuffer
    a, b = (cls(capacity, n_envs, obs_space, act_space, seed=1) for _ in range(2))
    rng = np.random.default_rng(steps)
    for _ in range(steps):
        a.add(rng.random((n_envs, 2), dtype=np.float32), rng.integers(0, 3, n_envs), rng.random(n_envs),
              rng.random((n_envs, 2), dtype=np.float32), rng.random(n_envs) < 0.2, rng.random(n_envs) < 0.1)
    state = a.state_dict(include_contents=True)
    state = {**state, "contents": {k: torch.from_numpy(np.ascontiguousarray(v)) if isinstance(v, np.ndarray)
                                   else v for k, v in state["contents"].items()}}
    b.load_state_dict(state)
    assert b.size == a.size and b.rows_written == a.rows_written
    if a.size >= 1:
        for _ in range(3):  # identical sampling, identical batches
            x, y = a.sample(4), b.sample(4)
            np.testing.assert_array_equal(x.slots, y.slots)
            torch.testing.assert_close(x.obs, y.obs)
            torch.testing.assert_close(x.rewards, y.rewards)
            torch.testing.assert_close(x.weights, y.weights)


@FAST
@given(st.lists(st.floats(0, 100, allow_nan=False), min_size=1, max_size=40), st.data())
def test_sum_tree_sums_minima_and_search(priorities, data):
    tree = SumTree(len(priorities))
    tree.update(np.arange(len(priorities)), np.asarray(priorities))
    assert tree.total == pytest.approx(sum(priorities), rel=1e-12, abs=1e-12)
    assert tree.min == min(priorities)
    if tree.total > 0:
        mass = data.draw(st.floats(0, tree.total, exclude_max=True))
        leaf = int(tree.find(np.array([mass]))[0])
        prefix = np.concatenate([[0.0], np.cumsum(priorities)])
        assert prefix[leaf] - 1e-9 <= mass < prefix[leaf + 1] + 1e-9 and priorities[leaf] > 0


@FAST
@given(st.integers(1, 5), st.integers(1, 3), st.integers(1, 8), st.data())
def test_frame_stack_is_the_last_n_observations_padded_with_the_first(n, width, steps, data):
    import gymnasium as gym

    frames = data.draw(hnp.arrays(np.float32, (steps + 1, width), elements=floats))

    class Seq(gym.Env):
        observation_space = spaces.Box(-1e3, 1e3, (width,), np.float32)
        action_space = spaces.Discrete(1)

        def reset(self, seed=None, options=None):
            self.t = 0
            return frames[0], {}

        def step(self, action):
            self.t += 1
            return frames[self.t], 0.0, False, False, {}

    env = FrameStack(Seq(), n)
    out, _ = env.reset()
    seen = [frames[0]]
    for t in range(steps + 1):
        history = ([seen[0]] * n + seen)[-n:]
        np.testing.assert_array_equal(out, np.concatenate(history))
        if t < steps:
            out = env.step(0)[0]
            seen.append(frames[t + 1])


plain = st.recursive(
    st.none() | st.booleans() | st.integers(-2**70, 2**70) | st.floats(allow_nan=False) | st.text(max_size=5)
    | hnp.arrays(st.sampled_from([np.float32, np.float64, np.int64, np.uint8, np.bool_]), hnp.array_shapes(max_dims=2)),
    lambda inner: st.lists(inner, max_size=3) | st.tuples(inner, inner)
    | st.dictionaries(st.text(max_size=3) | st.integers(), inner, max_size=3),
    max_leaves=8,
)


def same(a, b):
    if isinstance(a, np.ndarray):
        return isinstance(b, np.ndarray) and a.dtype == b.dtype and np.array_equal(a, b, equal_nan=True)
    if isinstance(a, (list, tuple)):
        return type(a) is type(b) and len(a) == len(b) and all(same(x, y) for x, y in zip(a, b))
    if isinstance(a, dict):
        return a.keys() == b.keys() and all(same(a[k], b[k]) for k in a)
    return type(a) is type(b) and a == b


@settings(max_examples=15, deadline=None)
@given(value=plain)
def test_snapshot_encoding_round_trips_through_a_weights_only_load(value):
    buffer = io.BytesIO()
    torch.save({"v": encode(value, "x")}, buffer)
    buffer.seek(0)
    back = decode(torch.load(buffer, weights_only=True)["v"])
    assert same(value, back)


def test_snapshot_encoding_keeps_generators_exact():
    gen = np.random.default_rng(3)
    gen.random(5)
    back = decode(encode(gen, "rng"))
    assert np.array_equal(back.random(4), gen.random(4))


@FAST
@given(seed=st.integers(0, 2**31), steps=st.integers(1, 10**9), n_envs=st.integers(1, 4096),
       vec=st.sampled_from(["sync", "async"]), stop=st.none() | st.floats(-1e6, 1e6),
       tb=st.booleans(), factor=st.floats(1e-6, 1.0), kwargs=st.dictionaries(
           st.sampled_from(["a", "b_c"]), st.integers(-5, 5) | st.booleans(), max_size=2))
def test_set_arguments_round_trip_through_their_text(seed, steps, n_envs, vec, stop, tb, factor, kwargs):
    import yaml

    values = {"seed": seed, "total_steps": steps, "n_envs": n_envs, "vectorization": vec,
              "stop_at_return": stop, "tensorboard": tb, "nan_lr_factor": factor, "env_kwargs": kwargs}
    def text(v):
        if isinstance(v, dict):
            return yaml.safe_dump(v, default_flow_style=True).strip()
        return "null" if v is None else repr(v) if isinstance(v, float) else str(v).lower() if isinstance(v, bool) else str(v)
    sets = parse_set_args([f"{k}={text(v)}" for k, v in values.items()])
    cfg = apply_overrides(TrainerConfig(), sets)
    for key, value in values.items():
        assert getattr(cfg, key) == value, key
    # and config.yaml's form reads back to the same config
    again = apply_overrides(TrainerConfig(), yaml.safe_load(yaml.safe_dump(to_dict(cfg))))
    assert again == cfg
