"""A GRU policy solves a task that needs memory; invalid-action masks are obeyed."""

import gymnasium as gym
import numpy as np
import pytest
from learning import assert_does_not_learn, assert_learns

from rlplaybook.experiment import run


class CueRecall(gym.Env):
    """Step 0 shows a cue +-1, step 1 shows 0; the action at step 1 must name the cue.
    Without memory the best expected return is 0; with it, 1."""

    observation_space = gym.spaces.Box(-1.0, 1.0, (1,), np.float32)
    action_space = gym.spaces.Discrete(2)

    def reset(self, *, seed=None, options=None):
        super().reset(seed=seed)
        self.cue, self.t = float(self.np_random.choice([-1.0, 1.0])), 0
        return np.array([self.cue], np.float32), {}

    def step(self, action):
        self.t += 1
        if self.t == 1:
            return np.zeros(1, np.float32), 0.0, False, False, {}
        right = int(action) == int(self.cue > 0)
        return np.zeros(1, np.float32), 1.0 if right else -1.0, True, False, {}


class MaskedChoice(gym.Env):
    """Four actions; only the masked-in ones are legal and action 3 pays most but is
    always masked out, so a masked agent must never take it."""

    observation_space = gym.spaces.Dict({
        "obs": gym.spaces.Box(-1.0, 1.0, (1,), np.float32),
        "action_mask": gym.spaces.MultiBinary(4),
    })
    action_space = gym.spaces.Discrete(4)

    def _obs(self):
        return {"obs": np.zeros(1, np.float32), "action_mask": np.array([1, 1, 1, 0], np.int8)}

    def reset(self, *, seed=None, options=None):
        super().reset(seed=seed)
        return self._obs(), {}

    def step(self, action):
        assert int(action) != 3, "masked action taken"
        return self._obs(), float(action == 2), True, False, {}


for env_id, cls in (("test/CueRecall-v0", CueRecall), ("test/MaskedChoice-v0", MaskedChoice)):
    if env_id not in gym.registry:
        gym.register(env_id, entry_point=cls)


def train(tmp_path, env, algo="ppo", **sets):
    base = {"tensorboard": False, "n_envs": 8, "n_steps": 16, "lr": 3e-3, "lr_schedule": "constant",
            "ent_coef": 0.0, **({"batch_size": 64} if algo == "ppo" else {})}
    spec = run.resolve(algo, env, sets={**base, **sets}, flags={"total_steps": 12_000, "seed": 0})
    return run.train(spec, str(tmp_path / "run"), console=False)[0]


@pytest.mark.slow
def test_recurrent_ppo_remembers_the_cue_and_feed_forward_cannot():
    """12,000 env steps, seeds 0-2, final greedy evaluation over 100 episodes (the 2-step
    episodes are cheap, and 100 keep a memoryless policy's chance score near its expected 0:
    it answers blind, right about half the time)."""
    sets = {"n_envs": 8, "n_steps": 16, "lr": 3e-3, "lr_schedule": "constant", "ent_coef": 0.0,
            "batch_size": 64, "eval_every": 0, "eval_episodes": 100}
    assert_learns("ppo", "test/CueRecall-v0", seeds=(0, 1, 2), steps=12_000, median=0.9, floor=0.9,
                  sets={**sets, "recurrent": True})
    assert_does_not_learn("ppo", "test/CueRecall-v0", seeds=(0, 1, 2), steps=12_000, median=0.3,
                          ceiling=0.4, sets={**sets, "recurrent": False})


@pytest.mark.parametrize("algo", ["ppo", "a2c"])
def test_masked_actions_are_never_taken_and_the_best_legal_one_is_learned(algo, tmp_path):
    summary = train(tmp_path, "test/MaskedChoice-v0", algo=algo)  # the env asserts on action 3
    assert summary["eval/return_mean"] == 1.0
