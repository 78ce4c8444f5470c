"""Dreamer: RSSM shapes and resets, the balanced KL with free bits, imagination, the
lambda-return helper, the sequence replay, config and space errors, checkpoints, and
(slow) learning on PixelReach against the random policy."""

from __future__ import annotations

import numpy as np
import pytest
import torch
from gymnasium import spaces

from rlplaybook import cli
from rlplaybook.algos.random_policy import RandomConfig, RandomPolicy
from rlplaybook.core.agent import Transition
from rlplaybook.core.config import apply_overrides, validate
from rlplaybook.core.errors import ConfigError, EnvError
from rlplaybook.core.returns import lambda_returns
from rlplaybook.envs.make import make_env
from rlplaybook.experiment import run
from rlplaybook.experiment.evaluation import eval_seed, evaluate
from rlplaybook.experiment.plots import read_metrics
from rlplaybook.model_based.dreamer import Dreamer, DreamerConfig, SequenceReplay
from rlplaybook.model_based.rssm import (
    RSSM,
    CategoricalLatent,
    ConvDecoder,
    ConvEncoder,
    LatentState,
    TwoHot,
    balanced_kl,
    gaussian_kl,
    symexp,
    symlog,
)

IMAGES = spaces.Box(0, 255, (32, 32, 3), np.uint8)
ACTIONS = spaces.Box(np.array([-2.0, 0.0], np.float32), np.array([2.0, 1.0], np.float32))
SMALL = {"deter_size": 16, "stoch_size": 4, "hidden_size": 16, "cnn_depth": 4, "batch_size": 3,
         "sequence_length": 5, "imagination_horizon": 4, "learning_starts": 0, "buffer_size": 200,
         "train_every": 1, "log_every": 1, "pretrain_steps": 2}


def dreamer(n_envs=1, **sets):
    torch.manual_seed(0)
    config = validate(apply_overrides(DreamerConfig(), {**SMALL, **sets}))
    return Dreamer(config, IMAGES, ACTIONS, n_envs=n_envs, seed=0)


# ---- RSSM --------------------------------------------------------------------------------
@pytest.mark.parametrize(("side", "channels"), [(32, 3), (64, 1), (16, 6)])
def test_encoder_and_decoder_shapes(side, channels):
    encoder = ConvEncoder(channels, side, depth=4)
    images = torch.randint(0, 256, (7, channels, side, side), dtype=torch.uint8)
    embed = encoder(images)
    assert embed.shape == (7, encoder.out_dim) == (7, 4 * 2 ** (int(np.log2(side)) - 3) * 16)
    decoder = ConvDecoder(20, channels, side, depth=4)
    assert decoder(torch.randn(7, 20)).shape == (7, channels, side, side)


def test_rssm_observe_and_imagine_shapes():
    torch.manual_seed(0)
    rssm = RSSM(action_dim=2, embed_dim=12, deter=10, stoch=3, hidden=8)
    T, B, H = 6, 4, 5
    priors, posts = rssm.observe(torch.randn(T, B, 12), torch.randn(T, B, 2), torch.zeros(T, B, dtype=torch.bool))
    for state in (priors, posts):
        assert state.deter.shape == (T, B, 10) and state.stoch.shape == (T, B, 3)
        mean, std = state.stats.chunk(2, -1)
        assert mean.shape == std.shape == (T, B, 3) and (std >= 0.1).all()
    assert posts.features().shape == (T, B, 13)
    torch.testing.assert_close(priors.deter, posts.deter)  # both come from the same h_t
    start = LatentState(*(x.reshape(T * B, -1) for x in posts))
    states, actions = rssm.imagine(lambda f: torch.tanh(f[:, :2]), start, H)
    assert states.deter.shape == (H + 1, T * B, 10) and states.features().shape == (H + 1, T * B, 13)
    assert actions.shape == (H, T * B, 2)
    torch.testing.assert_close(states.deter[0], start.deter)
    # each imagined step is the prior step from the one before with the policy's action
    torch.manual_seed(1)
    states, actions = rssm.imagine(lambda f: torch.tanh(f[:, :2]), start, H)
    manual = rssm.imagine_step(LatentState(*(x[2] for x in states)), actions[2], sample=False)
    torch.testing.assert_close(manual.deter, states.deter[3])
    torch.testing.assert_close(manual.stats, states.stats[3])


def test_is_first_forgets_the_previous_state_and_action():
    torch.manual_seed(0)
    rssm = RSSM(action_dim=2, embed_dim=5, deter=6, stoch=3, hidden=8)
    embed = torch.randn(2, 5)
    carried = LatentState(torch.randn(2, 6), torch.randn(2, 3), torch.cat([torch.zeros(2, 3), torch.ones(2, 3)], -1))
    _, reset = rssm.observe_step(carried, torch.randn(2, 2), embed, torch.ones(2), sample=False)
    _, fresh = rssm.observe_step(rssm.initial(2), torch.zeros(2, 2), embed, torch.zeros(2), sample=False)
    torch.testing.assert_close(reset.deter, fresh.deter)
    torch.testing.assert_close(reset.stats, fresh.stats)
    _, kept = rssm.observe_step(carried, torch.randn(2, 2), embed, torch.zeros(2), sample=False)
    assert not torch.allclose(kept.deter, fresh.deter)


def _states(seed=0, n=64, d=4, scale=1.0):
    g = torch.Generator().manual_seed(seed)
    post = [torch.randn(n, d, generator=g) * scale, torch.rand(n, d, generator=g) + 0.5]
    prior = [torch.randn(n, d, generator=g) * scale, torch.rand(n, d, generator=g) + 0.5]
    post = [x.requires_grad_() for x in post]
    prior = [x.requires_grad_() for x in prior]
    as_state = lambda m, s: LatentState(torch.zeros(n, 1), torch.zeros(n, d), torch.cat([m, s], -1))  # noqa: E731
    return post, prior, as_state(*post), as_state(*prior)


def test_gaussian_kl_matches_the_closed_form():
    post, prior, _, _ = _states()
    (mq, sq), (mp, sp) = post, prior
    closed = (torch.log(sp / sq) + (sq**2 + (mq - mp) ** 2) / (2 * sp**2) - 0.5).sum(-1)
    torch.testing.assert_close(gaussian_kl(mq, sq, mp, sp), closed)


def test_kl_balancing_splits_the_gradient_alpha_to_the_prior_and_one_minus_alpha_to_the_posterior():
    alpha = 0.8
    post, prior, q, p = _states(scale=3.0)  # KLs far above the free bits: no clamp
    loss, kl = balanced_kl(q, p, alpha, free_bits=0.0)
    plain = gaussian_kl(*post, *prior)
    torch.testing.assert_close(loss, plain.mean())  # the value is the plain KL
    torch.testing.assert_close(kl, plain.detach())
    grads = torch.autograd.grad(loss, [*post, *prior])
    plain_grads = torch.autograd.grad(plain.mean(), [*post, *prior])
    for g, g_plain in zip(grads[:2], plain_grads[:2]):
        torch.testing.assert_close(g, (1 - alpha) * g_plain)
    for g, g_plain in zip(grads[2:], plain_grads[2:]):
        torch.testing.assert_close(g, alpha * g_plain)


def test_free_bits_clamp_each_step_below_and_stop_its_gradient():
    post, prior, q, p = _states(scale=0.3)
    plain = gaussian_kl(*post, *prior).detach()
    free = float(plain.median())  # half the steps under the floor, half over
    loss, _ = balanced_kl(q, p, 0.8, free_bits=free)
    torch.testing.assert_close(loss, plain.clamp(min=free).mean())
    loss.backward()
    under = plain < free
    assert under.any() and (~under).any()
    assert (post[0].grad[under] == 0).all() and (prior[0].grad[under] == 0).all()
    assert (post[0].grad[~under].abs().sum(-1) > 0).all()
    huge, _ = balanced_kl(q, p, 0.8, free_bits=1e6)
    assert float(huge.detach()) == pytest.approx(1e6)


# ---- lambda-returns ----------------------------------------------------------------------
def naive_lambda_return(rewards, next_values, discounts, lam):
    """G_t^lambda = (1 - lam) sum_{n=1}^{H-t-1} lam^(n-1) G^(n) + lam^(H-t-1) G^(H-t), from
    the n-step returns G^(n) = sum_{k<n} (prod_{j<k} d_{t+j}) r_{t+k} + (prod_{j<n} d_{t+j}) V_{t+n}."""
    horizon = len(rewards)
    out = np.zeros(horizon)
    for t in range(horizon):
        n_step = []
        for n in range(1, horizon - t + 1):
            g, disc = 0.0, 1.0
            for k in range(n):
                g += disc * rewards[t + k]
                disc *= discounts[t + k]
            n_step.append(g + disc * next_values[t + n - 1])
        m = len(n_step)
        out[t] = sum((1 - lam) * lam ** (n - 1) * n_step[n - 1] for n in range(1, m)) + lam ** (m - 1) * n_step[-1]
    return out


@pytest.mark.parametrize("lam", [0.0, 0.5, 0.95, 1.0])
def test_lambda_returns_match_the_naive_weighted_n_step_sum(lam):
    rng = np.random.default_rng(0)
    rewards, values = rng.normal(size=7), rng.normal(size=7)
    discounts = 0.99 * (rng.random(7) > 0.2)  # some imagined episodes end
    np.testing.assert_allclose(lambda_returns(rewards, values, discounts, lam),
                               naive_lambda_return(rewards, values, discounts, lam), rtol=1e-12)
    if lam == 0.0:  # one-step TD targets
        np.testing.assert_allclose(lambda_returns(rewards, values, discounts, lam), rewards + discounts * values)


def test_lambda_returns_on_torch_keep_the_graph_and_batch_over_trailing_axes():
    rng = np.random.default_rng(1)
    r, v, d = (rng.normal(size=(5, 3)) for _ in range(3))
    rt = torch.tensor(r, requires_grad=True)
    out = lambda_returns(rt, torch.tensor(v), torch.tensor(d), 0.9)
    assert isinstance(out, torch.Tensor) and out.shape == (5, 3)
    np.testing.assert_allclose(out.detach().numpy(), lambda_returns(r, v, d, 0.9), rtol=1e-12)
    for col in range(3):
        np.testing.assert_allclose(out.detach().numpy()[:, col], naive_lambda_return(r[:, col], v[:, col], d[:, col], 0.9))
    out[0].sum().backward()
    # dG_0 / dr_k = prod_{j<k} lam d_j (the recursion's chain rule)
    expected = np.cumprod(np.vstack([np.ones((1, 3)), 0.9 * d[:-1]]), axis=0)
    np.testing.assert_allclose(rt.grad.numpy(), expected, rtol=1e-12)


# ---- sequence replay ---------------------------------------------------------------------
def test_sequence_replay_samples_consecutive_rows_of_one_env_and_wraps():
    replay = SequenceReplay(capacity=20, n_envs=2, obs_shape=(1,), action_dim=1, seed=0)
    for k in range(25):  # env 0 wraps around (10 rows each), env 1 gets 7 rows
        envs = np.array([0, 1]) if k < 7 else np.array([0])
        replay.add(envs, np.full((len(envs), 1), k), k, float(k), k % 6 == 0, False)
    assert list(replay.stored) == [10, 7]
    batch = replay.sample(200, 4)
    assert batch["obs"].shape == (4, 200, 1) and batch["action"].shape == (4, 200, 1)
    frames = batch["reward"]
    assert (np.diff(frames, axis=0) == 1).all()  # consecutive rows, never across the wrap seam
    assert frames.min() >= 0 and frames.max() <= 24
    assert frames[0].min() >= 0 and (frames[:, frames[0] >= 7] >= 15).all()  # env 0 keeps rows 15..24
    np.testing.assert_array_equal(batch["is_first"], frames % 6 == 0)
    assert not replay.can_sample(11)


def test_agent_stores_each_episodes_first_frame_and_the_true_final_frame():
    agent = dreamer(n_envs=2)
    frame = lambda a, b: np.stack([np.full((32, 32, 3), a, np.uint8), np.full((32, 32, 3), b, np.uint8)])  # noqa: E731
    # (obs, next_obs, terminated): env 1 ends at step 1 in frame 201 and resets to frame 77
    steps = [(frame(0, 0), frame(1, 1), [False, False]),
             (frame(1, 1), frame(2, 201), [False, True]),
             (frame(2, 77), frame(3, 78), [False, False])]
    for obs, nxt, terminated in steps:
        agent.act(obs)
        agent.observe(Transition(obs, np.zeros((2, 2), np.float32), np.array([1.0, 2.0]), nxt,
                                 np.array(terminated), np.zeros(2, bool)))
    replay = agent.replay
    assert list(replay.obs[0, :replay.written[0], 0, 0, 0]) == [0, 1, 2, 3]
    assert list(replay.obs[1, :replay.written[1], 0, 0, 0]) == [0, 1, 201, 77, 78]
    assert list(replay.is_first[1, :5]) == [True, False, False, True, False]
    assert list(replay.is_terminal[1, :5]) == [False, False, True, False, False]
    assert list(replay.reward[1, :5]) == [0.0, 2.0, 2.0, 0.0, 2.0]
    # actions are stored in the unit box: the env's [-2, 2] x [0, 1] point (0, 0) is (0, -1)
    np.testing.assert_allclose(replay.action[0, 1], [0.0, -1.0])


# ---- config and space errors -------------------------------------------------------------
@pytest.mark.parametrize(("sets", "match"), [
    ({"imagination_horizon": 0}, "'imagination_horizon': value 0 is out of range"),
    ({"sequence_length": 1}, "'sequence_length': value 1 is out of range"),
    ({"deter_size": 0}, "'deter_size': value 0 is out of range"),
    ({"kl_balance": 1.5}, "'kl_balance': value 1.5 is out of range"),
    ({"free_bits": -1}, "'free_bits': value -1.0 is out of range"),
    ({"return_lambda": 2}, "'return_lambda': value 2.0 is out of range"),
    ({"batch_size": "many"}, "'batch_size': value 'many' is not a int"),
    ({"sequence_length": 64, "buffer_size": 50}, "sequence_length 64 exceeds buffer_size 50"),
    ({"imagination_horizn": 5}, "did you mean 'imagination_horizon'"),
    ({"latent": "vq"}, r"unknown value for 'latent': 'vq' \(allowed: discrete, gaussian\)"),
    ({"latent_classes": 1}, "'latent_classes': value 1 is out of range"),
    ({"latent_unimix": 1.0}, "'latent_unimix': value 1.0 is out of range"),
])
def test_bad_config_values_are_config_errors_naming_them(sets, match):
    with pytest.raises(ConfigError, match=match):
        validate(apply_overrides(DreamerConfig(), sets))


@pytest.mark.parametrize(("obs", "act", "match"), [
    (spaces.Box(-1, 1, (4,), np.float32), ACTIONS, "uint8 image observations"),
    (spaces.Box(0, 255, (30, 30, 3), np.uint8), ACTIONS, "cannot encode 30x30 images"),
    (spaces.Box(0, 255, (32, 16, 3), np.uint8), ACTIONS, "cannot encode 32x16 images: images must be square"),
    (IMAGES, spaces.Discrete(3), "1-D Box action space"),
    (IMAGES, spaces.Box(-np.inf, np.inf, (2,), np.float32), "finite Box action bounds"),
])
def test_unsupported_spaces_are_env_errors(obs, act, match):
    with pytest.raises(EnvError, match=match):
        Dreamer.check_spaces(obs, act)


ENV = "rlplaybook/PixelReach-v0"


# ---- the agent ---------------------------------------------------------------------------
def feed(agent, steps, seed=0):
    rng = np.random.default_rng(seed)
    obs = rng.integers(0, 256, (agent.n_envs, 32, 32, 3), dtype=np.uint8)
    metrics = []
    for k in range(steps):
        action = agent.act(obs)
        nxt = rng.integers(0, 256, obs.shape, dtype=np.uint8)
        done = np.full(agent.n_envs, k % 7 == 6)
        agent.observe(Transition(obs, action, rng.normal(size=agent.n_envs), nxt, np.zeros_like(done), done))
        m = agent.update()
        if m is not None:
            metrics.append(m)
        obs = nxt
    return metrics


def test_update_logs_the_seed_keys_and_actions_respect_the_bounds():
    agent = dreamer()
    metrics = feed(agent, 8)
    assert metrics, "no update ran"
    m = metrics[-1]
    for key in ("dreamer/kl", "dreamer/free_bits", "dreamer/imagination_H", "model/reconstruction_loss",
                "model/reward_loss", "dreamer/actor_loss", "dreamer/critic_loss"):
        assert np.isfinite(m[key]), key
    assert m["dreamer/imagination_H"] == 4 and m["dreamer/free_bits"] == 1.0
    acts = np.concatenate([agent.act(np.zeros((1, 32, 32, 3), np.uint8)) for _ in range(200)])
    assert ACTIONS.contains(acts.min(0)) and ACTIONS.contains(acts.max(0))


def test_state_dict_round_trip_gives_the_same_greedy_actions():
    agent = dreamer(replay_in_checkpoint=True)
    feed(agent, 10)
    state = agent.state_dict()
    clone = dreamer(replay_in_checkpoint=True)
    clone.load_state_dict(state)
    obs = np.random.default_rng(5).integers(0, 256, (3, 32, 32, 3), dtype=np.uint8)
    starts = np.ones(3, dtype=bool)
    np.testing.assert_array_equal(agent.act(obs, True, starts), clone.act(obs, True, starts))
    np.testing.assert_array_equal(agent.replay.obs, clone.replay.obs)
    assert clone.steps == agent.steps and clone.gradient_steps == agent.gradient_steps


# ---- DreamerV2/V3 options ------------------------------------------------------------------
def test_categorical_latents_are_one_hot_with_straight_through_gradients_and_unimix():
    latent = CategoricalLatent(groups=3, classes=4, unimix=0.01)
    raw = torch.tensor([[20.0, -20.0, -20.0, -20.0] * 3], requires_grad=True)
    stats = latent.stats(raw)
    probs = stats.exp().view(3, 4)
    torch.testing.assert_close(probs.sum(-1), torch.ones(3))
    assert float(probs.detach().min()) == pytest.approx(0.01 / 4, rel=1e-3)  # no category at 0: the KL stays finite
    torch.manual_seed(0)
    z = latent.sample(stats, sample=True)
    assert set(z.detach().view(3, 4).sum(-1).tolist()) == {1.0} and set(z.detach().unique().tolist()) <= {0.0, 1.0}
    (z * torch.arange(12.0)).sum().backward()  # the straight-through gradient reaches the logits
    assert raw.grad.abs().sum() > 0
    mode = latent.sample(latent.stats(torch.tensor([[0.0, 3.0, 1.0, 2.0] * 3])), sample=False)
    assert mode.view(3, 4).argmax(-1).tolist() == [1, 1, 1]


def test_categorical_kl_is_the_sum_of_the_groups_kls():
    latent = CategoricalLatent(groups=5, classes=6, unimix=0.01)
    g = torch.Generator().manual_seed(0)
    q, p = (latent.stats(torch.randn(7, 30, generator=g)) for _ in range(2))
    expected = torch.distributions.kl_divergence(
        torch.distributions.Categorical(logits=q.view(7, 5, 6)),
        torch.distributions.Categorical(logits=p.view(7, 5, 6))).sum(-1)
    torch.testing.assert_close(latent.kl(q, p), expected)
    assert float(latent.kl(q, q).abs().max()) < 1e-6


def test_two_hot_codes_decode_to_their_target_and_train_a_head():
    head = TwoHot()
    targets = torch.tensor([-5000.0, -3.3, -0.01, 0.0, 0.5, 7.0, 1e5])
    code = head.encode(targets)
    torch.testing.assert_close(code.sum(-1), torch.ones(7))
    assert ((code > 0).sum(-1) <= 2).all()
    torch.testing.assert_close(symexp((code * head.points).sum(-1)), targets, rtol=1e-4, atol=1e-5)
    torch.testing.assert_close(symexp(symlog(targets)), targets, rtol=1e-5, atol=1e-6)
    logits = torch.zeros(7, 255, requires_grad=True)
    optimizer = torch.optim.Adam([logits], lr=0.5)
    for _ in range(300):
        optimizer.zero_grad()
        head.loss(logits, targets).mean().backward()
        optimizer.step()
    torch.testing.assert_close(head.predict(logits.detach()), targets, rtol=0.02, atol=0.02)


def test_return_scale_is_the_ema_of_the_percentile_range_at_least_one():
    agent = dreamer(return_norm=True)
    returns = torch.linspace(0.0, 200.0, 1001)  # 5th-95th percentile range 180
    assert agent.return_scale(returns) == pytest.approx(1.8, rel=1e-3)  # 0.01 x 180 after one step
    assert dreamer(return_norm=True).return_scale(torch.full((10,), 3.0)) == 1.0  # no spread: floored at 1
    for _ in range(500):
        scale = agent.return_scale(returns)
    assert scale == pytest.approx(180.0, rel=0.01)
    assert agent.return_scale(torch.zeros(10)) == pytest.approx(0.99 * scale, rel=0.01)


@pytest.mark.parametrize("sets", [{"latent": "discrete", "latent_classes": 4},
                                  {"two_hot": True, "return_norm": True},
                                  {"latent": "discrete", "latent_classes": 4, "two_hot": True,
                                   "return_norm": True}])
def test_the_v2_v3_options_train_log_and_round_trip(sets):
    agent = dreamer(replay_in_checkpoint=True, **sets)
    metrics = feed(agent, 10)
    assert metrics and all(np.isfinite(v) for v in metrics[-1].values())
    if sets.get("return_norm"):
        assert metrics[-1]["dreamer/return_scale"] >= 1.0
    if sets.get("latent") == "discrete":
        assert agent.rssm.stoch_dim == 4 * 4  # stoch_size categoricals of latent_classes
    clone = dreamer(replay_in_checkpoint=True, **sets)
    clone.load_state_dict(agent.state_dict())
    torch.testing.assert_close(clone.return_range, agent.return_range)
    obs = np.random.default_rng(5).integers(0, 256, (2, 32, 32, 3), dtype=np.uint8)
    starts = np.ones(2, dtype=bool)
    np.testing.assert_array_equal(agent.act(obs, True, starts), clone.act(obs, True, starts))


def test_cli_trains_resumes_and_refuses_vector_observations(tmp_path, capsys):
    run_dir = str(tmp_path / "run")
    tiny = [f"{k}={v}" for k, v in {**SMALL, "learning_starts": 40, "eval_episodes": 2,
                                    "checkpoint_every": 50, "tensorboard": False}.items()]
    args = ["train", "dreamer", "--env", ENV, "--steps", "60", "--run-dir", run_dir]
    assert cli.main([*args, *[x for kv in tiny for x in ("--set", kv)]]) == 0
    rows = read_metrics(run_dir)
    assert any("dreamer/kl" in r for r in rows) and any("eval/return_mean" in r for r in rows)
    assert cli.main(["train", "--resume", run_dir, "--steps", "80"]) == 0
    assert read_metrics(run_dir)[-1]["time/steps"] == 80
    assert cli.main(["train", "dreamer", "--env", "Pendulum-v1", "--run-dir", str(tmp_path / "p")]) == 2
    assert "dreamer needs uint8 image observations" in capsys.readouterr().err
    assert not (tmp_path / "p").exists()


# ---- learning (slow) ---------------------------------------------------------------------
# measured (docs/dreamer.md), seeds 0 / 1 / 2: dreamer -3.3 / -3.9 / -4.8 (20/20 on the goal
# each), random -33.7 / -35.1 / -39.6 on the same evaluation episodes; reconstruction loss
# last/first 0.13 / 0.09 / 0.12, reward loss 0.07 / 0.05 / 0.03
MARGIN = 20.0
RECON_RATIO = 0.25
REWARD_RATIO = 0.25


@pytest.mark.slow
@pytest.mark.parametrize("seed", [0, 1, 2])
def test_dreamer_beats_the_random_policy_on_pixel_reach_and_its_model_losses_fall(tmp_path, seed):
    """The shipped preset (3,000 env steps, 550 gradient steps): the greedy return over 20
    evaluation episodes beats the random policy's on the same episodes by MARGIN, and the
    reconstruction and reward losses of the last metrics line are below RATIO times those of
    the first (the mean over the 300 pretraining updates)."""
    spec = run.resolve("dreamer", ENV, sets={"tensorboard": False, "progress": "off", "eval_every": 0},
                       flags={"seed": seed})
    summary, run_dir = run.train(spec, run_dir=str(tmp_path / "run"), console=False)
    env = make_env(ENV, spec.trainer.env_kwargs)
    baseline = evaluate(RandomPolicy(RandomConfig(), env.observation_space, env.action_space, 1, 0), ENV,
                        spec.trainer.eval_episodes, seed=eval_seed(seed), env_kwargs=spec.trainer.env_kwargs)
    dreamer_mean, random_mean = summary["eval/return_mean"], baseline["eval/return_mean"]
    assert dreamer_mean >= random_mean + MARGIN, (dreamer_mean, random_mean)
    assert summary["eval/success_rate"] >= 0.8, summary
    rows = read_metrics(run_dir)
    for key, ratio in (("model/reconstruction_loss", RECON_RATIO), ("model/reward_loss", REWARD_RATIO)):
        values = [r[key] for r in rows if key in r]
        assert values[-1] <= ratio * values[0], (key, values[0], values[-1])
