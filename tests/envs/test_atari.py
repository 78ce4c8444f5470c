"""The Atari stack (envs/atari.py): shapes and dtypes, what is training-only, the step cap
and FIRE handling of evaluation, the direct-ALE frame skip against env.step, uint8 storage,
and a short PPO run on Breakout that writes summary.json."""

from __future__ import annotations

import json
import os

import gymnasium as gym
import numpy as np
import pytest

pytest.importorskip("ale_py", reason="ale-py is not installed (pip install 'rlplaybook[atari]')")

from rlplaybook.core.errors import EnvError  # noqa: E402
from rlplaybook.envs import atari  # noqa: E402
from rlplaybook.envs.make import make_env, make_vec_env  # noqa: E402
from rlplaybook.experiment.evaluation import evaluate  # noqa: E402

BREAKOUT, PONG = "ALE/Breakout-v5", "ALE/Pong-v5"
IMPORTS = ("ale_py",)


def chain(env) -> list[str]:
    names = []
    while isinstance(env, gym.Wrapper):
        names.append(type(env).__name__)
        env = env.env
    return names


class ConstantAgent:
    def __init__(self, action: int = 0):
        self.action = action

    def act(self, obs, deterministic=True):
        return np.full(len(obs), self.action, dtype=np.int64)


@pytest.mark.parametrize("training", [True, False])
def test_stack_observes_four_84x84_uint8_frames(training):
    env = make_env(BREAKOUT, env_imports=IMPORTS, training=training)
    assert env.observation_space == gym.spaces.Box(0, 255, (4, 84, 84), np.uint8)
    obs, _ = env.reset(seed=0)
    assert obs.shape == (4, 84, 84) and obs.dtype == np.uint8
    for _ in range(5):
        obs, *_ = env.step(env.action_space.sample())
    assert obs.shape == (4, 84, 84) and obs.dtype == np.uint8 and obs.max() > 0
    learning_only = {"EpisodicLife", "ClipReward"}
    names = chain(env)
    assert names[0] == "FrameStack" and "AtariFrames" in names and "FireReset" in names
    assert learning_only <= set(names) if training else not (learning_only & set(names))
    base = env.unwrapped
    assert base._frameskip == 1 and base._obs_type == "grayscale"
    assert base.ale.getFloat("repeat_action_probability") == pytest.approx(0.25)  # v5 sticky actions
    env.close()


def test_atari_wrappers_off_gives_the_raw_env_and_conflicts_are_one_line_errors():
    raw = make_env(BREAKOUT, env_imports=IMPORTS, atari_wrappers="off")
    assert raw.observation_space.shape == (210, 160, 3) and "AtariFrames" not in chain(raw)
    raw.close()
    with pytest.raises(EnvError, match="frameskip=4 conflicts with the Atari stack"):
        make_env(BREAKOUT, {"frameskip": 4}, env_imports=IMPORTS)
    with pytest.raises(EnvError, match="frame_stack=4 on top of the Atari stack"):
        make_env(BREAKOUT, frame_stack=4, env_imports=IMPORTS)
    assert not atari.wants_stack("CartPole-v1", "auto")


class RewardStub(gym.Env):
    observation_space = gym.spaces.Box(0, 1, (1,))
    action_space = gym.spaces.Discrete(2)

    def reset(self, *, seed=None, options=None):
        return np.zeros(1, np.float32), {}

    def step(self, action):
        return np.zeros(1, np.float32), 7.0 if action else -3.0, False, False, {}


def test_reward_clipping_is_the_sign_and_only_in_training():
    clipped = atari.ClipReward(RewardStub())
    clipped.reset()
    assert clipped.step(1)[1] == 1.0 and clipped.step(0)[1] == -1.0
    # the true score reaches evaluation: the eval stack has no ClipReward
    assert "ClipReward" not in chain(make_env(BREAKOUT, env_imports=IMPORTS, training=False))


def _play_until_done(env, action=0, limit=5_000):
    for t in range(1, limit + 1):
        _, _, terminated, truncated, info = env.step(action)
        if terminated or truncated:
            return t, terminated, info
    raise AssertionError("episode did not end")


def test_life_loss_ends_an_episode_only_in_training():
    train = make_env(BREAKOUT, env_imports=IMPORTS, training=True)
    _, info = train.reset(seed=1)
    assert info["lives"] == 5
    _, terminated, info = _play_until_done(train)  # NOOP: FIRE launched the ball, nobody catches it
    assert terminated and info["lives"] == 4  # one life lost: the learner's episode ends
    frame = info["episode_frame_number"]
    _, info = train.reset()  # the same game goes on (no new game, no no-op reset)
    assert info["lives"] == 4 and info["episode_frame_number"] > frame

    ev = make_env(BREAKOUT, env_imports=IMPORTS, training=False)
    ev.reset(seed=1)
    steps, terminated, info = _play_until_done(ev)
    assert terminated and info["lives"] == 0  # a full game: every life
    assert steps > 4 * 20


def test_evaluation_of_a_policy_that_never_fires_ends():
    """FIRE after each lost life: a greedy NOOP policy on Breakout plays out its five lives
    instead of waiting at a served-but-unlaunched ball until the step cap."""
    result = evaluate(ConstantAgent(0), BREAKOUT, episodes=2, seed=0, env_imports=IMPORTS)
    assert result["eval/episodes"] == 2
    assert result["eval/len_mean"] < 1_000 and result["eval/return_mean"] == 0.0


def test_evaluation_caps_agent_steps(monkeypatch):
    monkeypatch.setattr(atari, "MAX_AGENT_STEPS", 40)
    result = evaluate(ConstantAgent(0), PONG, episodes=2, seed=0, env_imports=IMPORTS)
    # truncated by the cap (a Pong game is far longer); it counts every 4-frame step, so the
    # FIRE pressed at reset is one of the 40
    assert result["eval/len_mean"] == 39
    assert atari.MAX_AGENT_STEPS * atari.FRAME_SKIP != 108_000  # (patched)
    monkeypatch.undo()
    assert atari.MAX_AGENT_STEPS * atari.FRAME_SKIP == 108_000  # the standard 108k frames


def test_direct_ale_frame_skip_matches_env_step():
    """AtariFrames calls ale.act per frame; the same actions through the env's own step
    (frameskip=1) give the same rewards, ends and max-pooled 84x84 frames."""
    fast = atari.AtariFrames(gym.make(BREAKOUT, frameskip=1, obs_type="grayscale"), noop_max=0)
    slow = gym.make(BREAKOUT, frameskip=1, obs_type="grayscale")
    fast.reset(seed=3)
    slow.reset(seed=3)
    rows, cols = atari.area_resize_weights((210, 160), (84, 84))
    out = np.zeros((84, 84), np.uint8)
    rng = np.random.default_rng(0)
    for _ in range(300):
        action = int(rng.integers(4))
        obs, reward, terminated, truncated, info = fast.step(action)
        total, frames = 0.0, []
        for _ in range(4):
            frame, r, term, trunc, slow_info = slow.step(action)
            total += r
            frames.append(frame)
            if term or trunc:
                break
        pooled = np.maximum(frames[-2], frames[-1]) if len(frames) == 4 else frames[-1]
        assert reward == total and terminated == term and truncated == trunc
        assert info["lives"] == slow_info["lives"]
        np.testing.assert_array_equal(obs[0], atari.area_resize(pooled, rows, cols, out))
        if terminated or truncated:
            break


def test_area_resize_is_area_averaging():
    rng = np.random.default_rng(0)
    frame = rng.integers(0, 256, (210, 160), dtype=np.uint8)
    rows, cols = atari.area_resize_weights((210, 160), (84, 84))
    got = atari.area_resize(frame, rows, cols, np.zeros((84, 84), np.uint8))
    dense = atari.area_weights(210, 84) @ frame.astype(np.float64) @ atari.area_weights(160, 84).T
    assert np.abs(got.astype(float) - dense).max() <= 0.5 + 1e-3
    assert np.allclose(atari.area_weights(210, 84).sum(1), 1.0)
    try:
        import cv2
    except ImportError:
        return
    ref = cv2.resize(frame, (84, 84), interpolation=cv2.INTER_AREA)
    assert np.abs(got.astype(int) - ref).max() <= 1


def test_vector_envs_train_with_the_learning_stack_and_evaluate_without():
    envs = make_vec_env(BREAKOUT, 2, env_imports=IMPORTS)
    assert envs.single_observation_space.shape == (4, 84, 84)
    assert envs.single_observation_space.dtype == np.uint8
    assert all("EpisodicLife" in chain(e) for e in envs.envs)
    envs.close()
    envs = make_vec_env(BREAKOUT, 1, env_imports=IMPORTS, training=False)
    assert "EpisodicLife" not in chain(envs.envs[0])
    envs.close()


def test_rollout_and_replay_buffers_store_uint8_frames():
    from rlplaybook.experiment import run

    for algo, sets in (("ppo", {"n_envs": 2, "n_steps": 8}), ("dqn", {"buffer_size": 64})):
        spec = run.resolve(algo, BREAKOUT, sets=sets)
        agent = run.build_agent(spec)
        store = agent.buffer.obs
        assert store.dtype == np.uint8 and store.shape[-3:] == (4, 84, 84), (algo, store.dtype)
        if algo == "dqn":
            assert agent.buffer.next_obs.dtype == np.uint8
            assert store.nbytes == 64 * 4 * 84 * 84  # 28,224 bytes per observation


def test_presets_are_rl_zoos():
    from rlplaybook.experiment import run

    ppo = run.resolve("ppo", BREAKOUT)
    assert (ppo.trainer.n_envs, ppo.agent.n_steps, ppo.agent.n_epochs, ppo.agent.batch_size) == (8, 128, 4, 256)
    assert (ppo.agent.lr, ppo.agent.clip_eps, ppo.agent.lr_schedule, ppo.agent.clip_schedule) == (
        2.5e-4, 0.1, "linear", "linear")
    dqn = run.resolve("dqn", BREAKOUT)
    assert (dqn.agent.buffer_size, dqn.agent.learning_starts, dqn.agent.batch_size) == (100_000, 100_000, 32)
    assert (dqn.agent.epsilon_start, dqn.agent.epsilon_end, dqn.agent.exploration_fraction) == (1.0, 0.01, 0.1)
    assert run.resolve("ppo", PONG).agent.clip_eps == 0.1


@pytest.mark.slow
def test_short_ppo_run_on_breakout_writes_summary(tmp_path):
    import rlplaybook

    run_dir = str(tmp_path / "run")
    summary = rlplaybook.train("ppo", BREAKOUT, steps=256, run_dir=run_dir, console=False,
                               n_envs=2, n_steps=64, batch_size=64, n_epochs=1, eval_episodes=2,
                               tensorboard=False, progress="off")
    with open(os.path.join(run_dir, "summary.json")) as f:
        saved = json.load(f)
    assert saved["time/steps"] == 256 and saved["eval/episodes"] == 2
    assert np.isfinite(saved["eval/return_mean"]) and summary["eval/return_mean"] == saved["eval/return_mean"]
    assert os.path.isfile(os.path.join(run_dir, "checkpoints", "final.pt"))
    from rlplaybook.experiment.run import evaluate_run

    again = evaluate_run(run_dir)  # the CLI's `rlplaybook eval` rebuilds the same eval stack
    assert again["eval/return_mean"] == saved["eval/return_mean"]
