"""The standard Atari stack (Mnih et al. 2015, Machado et al. 2018), applied by `make_env`
to every ALE env while the trainer field `atari_wrappers` is `auto` (the default).

From the emulator outwards:

1. `AtariFrames`   - on reset 1..30 random no-op frames; each agent step repeats its action
                     for 4 frames, sums their rewards and max-pools the last two grey
                     screens (Atari sprites flicker), resized to 84x84 (area averaging).
2. `StepCap`       - an episode ends (truncated) after 27,000 agent steps = 108,000 frames,
                     the standard cap, whatever else asked for (ALE's own v5 cap is the same).
3. `EpisodicLife`  - training only: losing a life ends the learner's episode (terminated);
                     the next reset continues the same game with a no-op step.
4. `FireReset`     - games whose action set has FIRE and that wait for it (Breakout, ...):
                     FIRE after every reset, and after a life is lost in mid-game, so a
                     greedy policy that never presses FIRE cannot stall an evaluation.
5. `ClipReward`    - training only: rewards become their sign (-1, 0, +1).
6. `FrameStack(4)` - the last 4 frames, uint8 [4, 84, 84] (channels first, for the CNN).

Evaluation envs get 1, 2, 4 and 6: full games (all lives) and the true score. Sticky
actions are v5's own: the env is made with `frameskip=1` (the stack skips frames) and
ALE's `repeat_action_probability` (0.25 for v5 ids), which ALE applies per frame.

`AtariFrames` drives the ALE interface directly for the skipped frames (`ale.act`, screens
read into preallocated buffers): one Python call per frame instead of a trip through the
gymnasium wrapper chain and the env's own step, which builds an observation and an info
dict every frame. `tests/envs/test_atari.py` checks it against `env.step`. Resizing is
exact area averaging done with two small matrix products, so OpenCV is not needed; it
matches `cv2.resize(INTER_AREA)` up to rounding (at most 1 grey level).
"""

from __future__ import annotations

from math import gcd
from typing import Any

import gymnasium as gym
import numpy as np
from gymnasium import spaces

from rlplaybook.core.errors import EnvError

NOOP_MAX = 30
FRAME_SKIP = 4
SCREEN_SIZE = 84
STACK = 4
MAX_AGENT_STEPS = 27_000  # 108,000 frames at frame skip 4
ALE_ENTRY_POINT = "ale_py.env:AtariEnv"


def is_ale_id(gym_id: str) -> bool:
    """Whether the registered id `gym_id` is an ale_py Atari env."""
    try:
        entry = gym.spec(gym_id).entry_point
    except gym.error.Error:
        return False
    if isinstance(entry, str):
        return entry == ALE_ENTRY_POINT
    return f"{getattr(entry, '__module__', '')}:{getattr(entry, '__qualname__', '')}" == ALE_ENTRY_POINT


def wants_stack(gym_id: str, setting: str) -> bool:
    """`atari_wrappers`: auto -> on for ALE ids; off -> never."""
    if setting not in ("auto", "off"):
        raise EnvError(f"atari_wrappers={setting!r} is not allowed (allowed: auto, off)")
    return setting == "auto" and is_ale_id(gym_id)


def make_kwargs(env_id: str, env_kwargs: dict[str, Any] | None, frame_stack: int) -> dict[str, Any]:
    """gym.make keyword arguments for an ALE env under the stack (the user's env_kwargs
    kept, except the frame skipping and observation type the stack owns)."""
    kwargs = dict(env_kwargs or {})
    owned = {"frameskip": 1, "obs_type": "grayscale"}
    for key, value in owned.items():
        if key in kwargs and kwargs[key] != value:
            raise EnvError(f"env {env_id!r}: env_kwargs {key}={kwargs[key]!r} conflicts with the Atari "
                           f"stack (it skips {FRAME_SKIP} frames itself and observes 84x84 grey "
                           "frames); drop it, or set atari_wrappers=off for the raw env")
    if frame_stack > 1:
        raise EnvError(f"env {env_id!r}: frame_stack={frame_stack} on top of the Atari stack, which "
                       f"already stacks {STACK} frames; leave frame_stack=1, or set atari_wrappers=off")
    return {**kwargs, **owned}


def wrap(env: gym.Env, training: bool) -> gym.Env:
    """The stack around a freshly made ALE env (frameskip=1); see the module docstring."""
    from rlplaybook.envs.wrappers import FrameStack

    env = AtariFrames(env)
    env = StepCap(env, MAX_AGENT_STEPS)
    if training:
        env = EpisodicLife(env)
    if needs_fire(env):
        env = FireReset(env)
    if training:
        env = ClipReward(env)
    return FrameStack(env, STACK)


def needs_fire(env: gym.Env) -> bool:
    meanings = env.unwrapped.get_action_meanings()
    return len(meanings) >= 3 and meanings[1] == "FIRE"


# ---- resizing ---------------------------------------------------------------------------

def area_weights(n_in: int, n_out: int) -> np.ndarray:
    """[n_out, n_in]: output pixel i averages input pixels by their overlap with
    [i * n_in / n_out, (i + 1) * n_in / n_out) (what cv2's INTER_AREA does when shrinking)."""
    out = np.zeros((n_out, n_in))
    scale = n_in / n_out
    for i in range(n_out):
        lo, hi = i * scale, (i + 1) * scale
        for j in range(int(np.floor(lo)), min(n_in, int(np.ceil(hi)))):
            out[i, j] = min(hi, j + 1) - max(lo, j)
    return out / scale


def area_resize_weights(in_shape: tuple[int, int],
                        out_shape: tuple[int, int]) -> tuple[np.ndarray, np.ndarray]:
    """(rows [h/gr, H/gr], cols [W/gc, w/gc]) float32 for `area_resize`: the area weights
    repeat every H/gcd(H, h) input rows (210 -> 84: every 5 rows give 2), so each axis is
    one small matrix product over blocks rather than a dense [h, H] product."""
    (H, W), (h, w) = in_shape, out_shape
    gr, gc = gcd(H, h), gcd(W, w)
    rows = area_weights(H, h)[: h // gr, : H // gr].astype(np.float32)
    cols = np.ascontiguousarray(area_weights(W, w)[: w // gc, : W // gc].T.astype(np.float32))
    return rows, cols


def area_resize(frame: np.ndarray, rows: np.ndarray, cols: np.ndarray, out: np.ndarray) -> np.ndarray:
    """[H, W] uint8 -> `out` [h, w] uint8, area-averaged (weights from area_resize_weights)."""
    (H, W), (h, w) = frame.shape, out.shape
    x = frame.reshape(H // rows.shape[1], rows.shape[1], W).astype(np.float32)
    small = np.matmul(np.matmul(rows, x).reshape(h, W // cols.shape[0], cols.shape[0]), cols)
    small = small.reshape(h, w)
    np.rint(small, out=small)
    out[...] = small  # the weights of each output pixel sum to 1: values stay in [0, 255]
    return out


# ---- the wrappers -----------------------------------------------------------------------

class AtariFrames(gym.Wrapper):
    """No-op reset, frame skip with max-pooling over the last two frames, grey 84x84
    ([1, 84, 84] uint8). Wraps an ale_py AtariEnv made with frameskip=1."""

    def __init__(self, env: gym.Env, noop_max: int = NOOP_MAX, frame_skip: int = FRAME_SKIP,
                 screen_size: int = SCREEN_SIZE):
        super().__init__(env)
        base = env.unwrapped
        if not hasattr(base, "ale") or getattr(base, "_frameskip", 1) != 1:
            raise EnvError(f"AtariFrames needs an ale_py AtariEnv made with frameskip=1, got {base!r}")
        if getattr(base, "continuous", False):
            raise EnvError("the Atari stack supports discrete ALE actions (continuous=False)")
        self.noop_max, self.frame_skip = int(noop_max), int(frame_skip)
        height, width = base.ale.getScreenDims()
        self.resize_rows, self.resize_cols = area_resize_weights((height, width), (screen_size, screen_size))
        self.screens = np.zeros((2, height, width), dtype=np.uint8)  # the last two frames
        self.frame = np.zeros((1, screen_size, screen_size), dtype=np.uint8)
        self.observation_space = spaces.Box(0, 255, self.frame.shape, dtype=np.uint8)

    def _observe(self) -> np.ndarray:
        pooled = np.maximum(self.screens[0], self.screens[1], out=self.screens[0])
        area_resize(pooled, self.resize_rows, self.resize_cols, self.frame[0])
        return self.frame.copy()

    def _info(self, ale) -> dict[str, Any]:
        return {"lives": ale.lives(), "episode_frame_number": ale.getEpisodeFrameNumber(),
                "frame_number": ale.getFrameNumber()}

    def reset(self, **kwargs):
        _, info = self.env.reset(**kwargs)
        base = self.env.unwrapped
        ale = base.ale
        noop = base._action_set[0]
        for _ in range(int(base.np_random.integers(1, self.noop_max + 1)) if self.noop_max else 0):
            ale.act(noop, 1.0)
            if ale.game_over():
                _, info = self.env.reset()
        ale.getScreenGrayscale(self.screens[0])
        self.screens[1] = self.screens[0]
        return self._observe(), {**info, **self._info(ale)}

    def step(self, action):
        base = self.env.unwrapped
        ale = base.ale
        code = base._action_set[int(action)]
        reward = 0.0
        last = self.frame_skip - 1
        for i in range(self.frame_skip):
            reward += ale.act(code, 1.0)
            over = ale.game_over()  # terminated or ALE's frame cap
            if i == last - 1 and not over:
                ale.getScreenGrayscale(self.screens[0])
            if i == last or over:
                ale.getScreenGrayscale(self.screens[1])
                if i < last or last == 0:  # no earlier frame of this step: pool with itself
                    self.screens[0] = self.screens[1]
                break
        terminated = ale.game_over(with_truncation=False)
        truncated = ale.game_truncated()
        return self._observe(), reward, terminated, truncated, self._info(ale)


class StepCap(gym.Wrapper):
    """Truncate an episode after `max_steps` agent steps (gymnasium's TimeLimit, under a
    name that says which cap it is; counted from the last real reset)."""

    def __init__(self, env: gym.Env, max_steps: int):
        super().__init__(env)
        self.max_steps, self.elapsed = int(max_steps), 0

    def reset(self, **kwargs):
        self.elapsed = 0
        return self.env.reset(**kwargs)

    def step(self, action):
        obs, reward, terminated, truncated, info = self.env.step(action)
        self.elapsed += 1
        return obs, reward, terminated, truncated or self.elapsed >= self.max_steps, info


class EpisodicLife(gym.Wrapper):
    """Losing a life ends the episode for the learner; the reset that follows continues the
    same game (one no-op step) unless the game itself is over."""

    def __init__(self, env: gym.Env):
        super().__init__(env)
        self.lives = 0
        self.game_over = True

    def step(self, action):
        obs, reward, terminated, truncated, info = self.env.step(action)
        self.game_over = bool(terminated or truncated)
        lives = int(info["lives"])
        if 0 < lives < self.lives:
            terminated = True
        self.lives = lives
        return obs, reward, terminated, truncated, info

    def reset(self, **kwargs):
        if self.game_over:
            obs, info = self.env.reset(**kwargs)
        else:
            obs, _, terminated, truncated, info = self.env.step(0)
            if terminated or truncated:
                obs, info = self.env.reset(**kwargs)
        self.game_over = False
        self.lives = int(info["lives"])
        return obs, info


class FireReset(gym.Wrapper):
    """Press FIRE after each reset, and after a life is lost while the game goes on (its
    reward counts). Without EpisodicLife underneath (evaluation) the second rule is what
    restarts play; in training EpisodicLife ends the episode there and the reset fires."""

    def __init__(self, env: gym.Env):
        super().__init__(env)
        self.lives = 0

    def reset(self, **kwargs):
        self.env.reset(**kwargs)
        obs, _, terminated, truncated, info = self.env.step(1)
        if terminated or truncated:
            obs, info = self.env.reset(**kwargs)
        self.lives = int(info["lives"])
        return obs, info

    def step(self, action):
        obs, reward, terminated, truncated, info = self.env.step(action)
        lives = int(info["lives"])
        if lives < self.lives and not (terminated or truncated):
            obs, more, terminated, truncated, info = self.env.step(1)
            reward += more
            lives = int(info["lives"])
        self.lives = lives
        return obs, reward, terminated, truncated, info


class ClipReward(gym.RewardWrapper):
    """Rewards as their sign (training only: evaluation reports the true score)."""

    def reward(self, reward):
        return float(np.sign(reward))
