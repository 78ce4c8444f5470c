"""Every registered algorithm, every gymnasium space kind: the agent either builds, acts,
observes and updates, or `check_spaces` raises an EnvError naming the unsupported space."""

import numpy as np
import pytest
import torch
from gymnasium import spaces

from rlplaybook.algos.registry import algorithm_names, get_algorithm
from rlplaybook.core.agent import Transition
from rlplaybook.core.config import apply_overrides
from rlplaybook.core.errors import ConfigError, EnvError

BOX = spaces.Box(-1.0, 1.0, (3,), np.float32)
OBS = {
    "Box": BOX,
    "Discrete": spaces.Discrete(5),
    "MultiDiscrete": spaces.MultiDiscrete([3, 4]),
    "MultiBinary": spaces.MultiBinary(4),
    "Dict": spaces.Dict({"a": BOX, "b": spaces.Discrete(3)}),
    "Tuple": spaces.Tuple((BOX, spaces.Discrete(3))),
}
ACTIONS = {
    "Box": spaces.Box(-2.0, 2.0, (2,), np.float32),
    "Discrete": spaces.Discrete(3),
    "MultiDiscrete": spaces.MultiDiscrete([2, 3]),
    "MultiBinary": spaces.MultiBinary(2),
    "Dict": spaces.Dict({"x": spaces.Discrete(2)}),
    "Tuple": spaces.Tuple((spaces.Discrete(2), spaces.Discrete(2))),
}
SMALL = {"hidden_sizes": (8,), "buffer_size": 64, "batch_size": 8, "learning_starts": 0, "n_steps": 4,
         "log_every": 1}


def small_config(cls):
    cfg = cls.Config()
    names = set(vars(cfg))
    return apply_overrides(cfg, {k: v for k, v in SMALL.items() if k in names})


def batch(space, n, seed):
    space.seed(seed)
    samples = [space.sample() for _ in range(n)]
    if isinstance(space, spaces.Dict):
        return {k: np.stack([s[k] for s in samples]) for k in space.spaces}
    if isinstance(space, spaces.Tuple):
        return tuple(np.stack([s[i] for s in samples]) for i in range(len(space.spaces)))
    return np.stack(samples)


def valid(space, action):
    if isinstance(space, (spaces.Dict, spaces.Tuple)):
        return space.contains(action)
    return space.contains(np.asarray(action, dtype=space.dtype))


@pytest.mark.parametrize("algo", algorithm_names())
@pytest.mark.parametrize("obs_kind", sorted(OBS))
@pytest.mark.parametrize("act_kind", sorted(ACTIONS))
def test_every_space_kind_works_or_is_refused_by_name(algo, obs_kind, act_kind):
    cls = get_algorithm(algo)
    obs_space, act_space = OBS[obs_kind], ACTIONS[act_kind]
    try:
        cls.check_spaces(obs_space, act_space)
        agent = cls(small_config(cls), obs_space, act_space, 2, 0, total_steps=64)
    except EnvError as exc:
        message = str(exc)
        assert "\n" not in message
        named = [k for k in (obs_kind, act_kind) if k in message]
        assert named, f"{algo}: {message!r} names neither {obs_kind} nor {act_kind}"
        return
    except ConfigError as exc:  # a config that cannot apply to these spaces, by name
        assert "\n" not in str(exc)
        return
    torch.manual_seed(0)
    obs = batch(obs_space, 2, 0)
    for step in range(6):
        actions = agent.act(obs)
        assert all(valid(act_space, a) for a in actions), actions
        next_obs = batch(obs_space, 2, step + 1)
        done = np.array([step == 4, False])
        agent.observe(Transition(obs, actions, np.ones(2, np.float32), next_obs, done, np.zeros(2, bool), {}))
        agent.update()
        obs = next_obs
    greedy = agent.act(obs, deterministic=True)
    assert len(greedy) == 2
