"""Pixel SAC (DrQ-style, algos/sac.py): one encoder that only the critic loss trains, actor and
critics on its features, random-shift augmentation from the agent's own generator, the
one-line refusals, and (slow) learning PixelReach from frames."""

from __future__ import annotations

import copy

import numpy as np
import pytest
import torch
from gymnasium import spaces
from learning import assert_learns

from rlplaybook.algos.sac import SAC, SACConfig
from rlplaybook.core.config import apply_overrides, validate
from rlplaybook.core.errors import ConfigError, EnvError
from rlplaybook.experiment import run

FRAMES = spaces.Box(0, 255, (16, 16, 3), np.uint8)
ACTIONS = spaces.Box(-1.0, 1.0, (2,), np.float32)
SMALL = {"hidden_sizes": (16, 16), "batch_size": 8, "buffer_size": 200, "learning_starts": 8,
         "image_features": 8, "log_every": 1}


def pixel_agent(**sets) -> SAC:
    torch.manual_seed(0)
    config = validate(apply_overrides(SACConfig(), {**SMALL, **sets}))
    return SAC(config, FRAMES, ACTIONS, n_envs=1, seed=0, total_steps=1_000)


def fill(agent: SAC, steps: int = 40) -> None:
    rng = np.random.default_rng(0)
    for _ in range(steps):
        obs = rng.integers(0, 256, size=(1, *FRAMES.shape), dtype=np.uint8)
        agent.buffer.add(obs, agent.stored_action(agent.random_actions(1)), rng.normal(size=1),
                         np.roll(obs, 1, axis=2), np.zeros(1, bool), np.zeros(1, bool))
        agent.steps += 1


def train_round(agent: SAC) -> dict | None:
    """One training round as after an env step (log_every=1: it returns its metrics)."""
    agent.steps += 1
    agent.pending_rounds += 1
    return agent.update()


def test_actor_and_critics_read_the_encoders_features_and_act_inside_the_bounds():
    agent = pixel_agent()
    assert agent.encoder is not None and agent.fast_update is None
    assert agent.critic.layers[0].weight.shape[1] == 8 + 2  # features + action
    frames = np.random.default_rng(0).integers(0, 256, size=(3, *FRAMES.shape), dtype=np.uint8)
    actions = agent.act(frames, deterministic=True)
    assert actions.shape == (3, 2) and ACTIONS.contains(actions[0])
    assert agent.predict_values(frames).shape == (3,)


def test_only_the_critic_loss_reaches_the_encoder():
    """The encoder is stepped right after the critic's backward pass; the actor and temperature
    steps that follow must leave its gradient as it was (the actor reads detached features)."""
    agent = pixel_agent()
    fill(agent)
    seen = []
    step = agent.encoder_optimizer.step_grad_if_finite

    def recording_step(max_grad_norm: float = 0.0) -> bool:
        seen.append(agent.encoder_optimizer.flat.grad.clone())
        return step(max_grad_norm)

    agent.encoder_optimizer.step_grad_if_finite = recording_step
    before = agent.encoder_optimizer.flat.data.clone()
    for _ in range(3):
        assert train_round(agent) is not None
    assert len(seen) == 3 and seen[-1].abs().sum() > 0
    torch.testing.assert_close(agent.encoder_optimizer.flat.grad, seen[-1], rtol=0, atol=0)
    assert not torch.equal(agent.encoder_optimizer.flat.data, before)  # and the critic loss moved it


def test_augmentation_draws_from_the_agents_generator_so_a_restored_agent_repeats_the_step():
    agent = pixel_agent(augment_shift=2)
    fill(agent)
    train_round(agent)
    state = copy.deepcopy(agent.state_dict())  # module states are views of the live weights
    torch_state = torch.get_rng_state()
    first = train_round(agent)
    weights = agent.encoder_optimizer.flat.data.clone()
    twin = pixel_agent(augment_shift=2)
    twin.load_state_dict(state)
    torch.set_rng_state(torch_state)
    assert train_round(twin) == first
    torch.testing.assert_close(twin.encoder_optimizer.flat.data, weights, rtol=0, atol=0)
    unshifted = pixel_agent()
    unshifted.load_state_dict(state)
    torch.set_rng_state(torch_state)
    assert train_round(unshifted)["sac/critic1_loss"] != first["sac/critic1_loss"]  # the shift is applied


def test_refusals_name_the_value_and_what_is_allowed(tmp_path):
    with pytest.raises(ConfigError, match=r"augment_shift=2 shifts image observations, but the observation "
                                          r"space is Box.*\(allowed here: augment_shift=0\)"):
        config = validate(apply_overrides(SACConfig(), {"augment_shift": 2}))
        SAC(config, spaces.Box(-1.0, 1.0, (3,), np.float32), ACTIONS, n_envs=1, seed=0)
    with pytest.raises(ConfigError, match="sac_backend=fast cannot compute this update: image observations"):
        pixel_agent(sac_backend="fast")
    with pytest.raises(EnvError, match="td3 takes vector observations .* got Box"):
        run.train(run.resolve("td3", "rlplaybook/PixelReach-v0"), str(tmp_path / "td3"), console=False)
    assert not (tmp_path / "td3").exists()
    with pytest.raises(ConfigError, match=r"augment_shift.: value 65 is out of range \[0, 64\]"):
        validate(apply_overrides(SACConfig(), {"augment_shift": 65}))


def test_cli_trains_pixel_sac_on_frames_and_its_reloaded_policy_reads_them(tmp_path):
    spec = run.resolve("sac", "rlplaybook/PixelReach-v0", sets={
        **SMALL, "augment_shift": 1, "env_kwargs": {"size": 16}, "tensorboard": False, "progress": "off",
        "eval_episodes": 2, "alerts": False}, flags={"seed": 0, "total_steps": 60})
    summary, _ = run.train(spec, str(tmp_path / "run"), console=False)
    assert summary["time/steps"] == 60 and np.isfinite(summary["eval/return_mean"])
    import rlplaybook

    policy = rlplaybook.load(str(tmp_path / "run"))
    frames = np.random.default_rng(0).integers(0, 256, size=(2, 16, 16, 3), dtype=np.uint8)
    actions = policy.predict(frames)
    assert actions.shape == (2, 2) and ACTIONS.contains(actions[0].astype(np.float32))
    np.testing.assert_allclose(policy.predict(frames[1]), actions[1], rtol=1e-5, atol=1e-6)
    assert not np.allclose(actions[0], actions[1])  # the reloaded encoder reads the pixels


@pytest.mark.slow
def test_pixel_sac_reaches_the_goal_on_pixel_reach_from_frames_alone():
    """The preset on 32x32 frames cut to 1,000 env steps (500 random, then 500 updates): the
    uniform-random policy scores about -35 on these episodes and the scripted oracle -1.5
    (docs/dreamer.md). Measured: -3.61 / -3.27 / -2.77, about 22 s per seed."""
    assert_learns("sac", "rlplaybook/PixelReach-v0", seeds=(0, 1, 2), steps=1_000, median=-6.0, floor=-10.0)
