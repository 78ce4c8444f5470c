"""Parameter-space noise for PPO: the adaptation rule, the distance, what is perturbed, that
evaluation acts unperturbed, that sigma tracks the target distance, and bad inputs."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from rlplaybook.core.errors import ConfigError
from rlplaybook.experiment import run
from rlplaybook.explore.param_noise import ParamNoiseAgent, adapt_sigma, policy_distance
from rlplaybook.nets.distributions import Categorical, DiagGaussian


def test_sigma_grows_below_the_target_distance_and_shrinks_above_it():
    assert adapt_sigma(0.1, distance=0.05, delta=0.1, alpha=1.01) == pytest.approx(0.101)
    assert adapt_sigma(0.1, distance=0.2, delta=0.1, alpha=1.01) == pytest.approx(0.1 / 1.01)
    assert adapt_sigma(0.1, distance=0.1, delta=0.1, alpha=1.01) == pytest.approx(0.1 / 1.01)  # not below


def test_distance_is_kl_for_categorical_and_rms_mean_gap_for_gaussian():
    p, q = torch.tensor([[0.7, 0.3], [0.5, 0.5]]), torch.tensor([[0.4, 0.6], [0.5, 0.5]])
    kl = ((p * (p / q).log()).sum(1)).mean()
    assert policy_distance(Categorical(p.log()), Categorical(q.log())) == pytest.approx(float(kl), rel=1e-5)
    a = DiagGaussian(torch.tensor([[0.0, 1.0]]), torch.zeros(2))
    b = DiagGaussian(torch.tensor([[0.3, 0.6]]), torch.zeros(2))
    assert policy_distance(a, b) == pytest.approx(np.sqrt((0.09 + 0.16) / 2), rel=1e-5)


def build(env="rlplaybook/DeepSea-v0", **sets):
    spec = run.resolve("ppo", env, sets={"param_noise": True, "n_envs": 4, "n_steps": 16, **sets},
                       flags={"total_steps": 10_000})
    return run.build_agent(spec)


@torch.no_grad()
def test_only_the_actor_is_perturbed_and_evaluation_acts_with_the_plain_policy():
    agent = build(param_noise_std=1.0)
    assert isinstance(agent, ParamNoiseAgent)
    base, noisy = agent.base, agent.perturbed
    assert base.behaviour_net is noisy
    moved = {n for (n, p), q in zip(base.net.named_parameters(), noisy.parameters()) if not torch.equal(p, q)}
    assert moved and all(n.startswith(("actor_encoder", "action_head")) for n in moved)
    obs = np.eye(100, dtype=np.float32)[:40]
    np.testing.assert_allclose(base.net.value(obs), noisy.value(obs))  # the critic is not perturbed
    greedy = base.net.act(obs, deterministic=True).actions
    np.testing.assert_array_equal(agent.act(obs, deterministic=True), greedy)
    # training acts follow theta~: with sigma 1 the rollout policy is far from the plain one
    assert agent.measure(obs) > 0.05
    train_actions = np.stack([agent.act(obs) for _ in range(50)])
    plain_probs = base.net.dist_and_value(obs)[0].probs[:, 1].numpy()
    noisy_probs = noisy.dist_and_value(obs)[0].probs[:, 1].numpy()
    np.testing.assert_allclose((train_actions == 1).mean(0), noisy_probs, atol=0.25)
    assert np.abs(noisy_probs - plain_probs).mean() > 0.1


@pytest.mark.parametrize("env, delta", [("rlplaybook/DeepSea-v0", 0.05), ("Pendulum-v1", 0.2)])
def test_adaptation_drives_the_measured_distance_to_the_target(env, delta):
    """Repeated measure -> adapt -> resample rounds (what each update does) settle sigma where
    the perturbed policy sits about delta from the plain one, starting 10x too small."""
    agent = build(env, param_noise_std=0.01, param_noise_delta=delta, param_noise_adapt=1.1)
    space = agent.base.obs_space
    obs = np.random.default_rng(0).uniform(np.maximum(space.low, -1), np.minimum(space.high, 1),
                                           size=(256, *space.shape)).astype(np.float32)
    distances = []
    for _ in range(150):
        d = agent.measure(obs)
        distances.append(d)
        agent.sigma = adapt_sigma(agent.sigma, d, agent.delta, agent.alpha)
        agent.resample()
    assert distances[0] < delta / 5  # sigma started far too small
    late = np.median(distances[-50:])
    assert delta / 2 < late < 2 * delta
    assert agent.sigma > 0.05  # it grew


def test_a_param_noise_run_logs_sigma_and_resumes(tmp_path):
    spec = run.resolve("ppo", "rlplaybook/DeepSea-v0",
                       sets={"param_noise": True, "n_envs": 2, "n_steps": 16, "tensorboard": False,
                             "checkpoint_every": 64, "eval_episodes": 1},
                       flags={"total_steps": 128})
    summary, run_dir = run.train(spec, str(tmp_path / "r"), console=False)
    import json

    rows = [json.loads(x) for x in open(f"{run_dir}/metrics.jsonl")]
    updates = [r for r in rows if "param_noise/sigma" in r]
    assert len(updates) == 4 and all(r["param_noise/distance"] >= 0 for r in updates)
    assert len({r["param_noise/sigma"] for r in updates}) > 1  # adapted every update
    resumed, _ = run.resume(run_dir, total_steps=192)
    assert resumed["time/steps"] >= 192


@pytest.mark.parametrize("algo, sets, match", [
    ("a2c", {}, "ppo"),
    ("ppo", {"recurrent": True}, "recurrent=false"),
    ("ppo", {"param_noise_adapt": 1.0}, "param_noise_adapt"),
    ("ppo", {"param_noise_delta": 0}, "param_noise_delta"),
])
def test_param_noise_bad_inputs_are_config_errors(algo, sets, match):
    with pytest.raises(ConfigError, match=match):
        spec = run.resolve(algo, "rlplaybook/DeepSea-v0", sets={"param_noise": True, **sets})
        run.build_agent(spec)


def test_adapted_weight_noise_explores_a_chain_further_than_action_noise():
    """On a 60-state chain (reward far right) an untrained policy dithers: per step left or right
    at ~50/50, so 200 steps reach about state 20. With sigma adapted to delta = 0.1 nats, each
    rollout's policy leans one way in every state (the head's bias moves them all at once), and
    some rollouts walk to the end. Furthest state of 4 envs x 200 steps, 8 rollouts, no learning."""
    from rlplaybook.envs.make import make_vec_env

    def furthest(agent, perturb: bool) -> list[int]:
        envs = make_vec_env("rlplaybook/Chain-v0", 4, {"n_states": 60})
        reached = []
        for rollout in range(8):
            obs, _ = envs.reset(seed=rollout)
            best = np.asarray(obs).copy()
            for _ in range(200):
                obs, *_ = envs.step(agent.act(obs))
                best = np.maximum(best, obs)
            reached.append(int(best.max()))
            if perturb:
                agent.resample()
        envs.close()
        return reached

    chain = {"env_kwargs": {"n_states": 60}}
    plain = build("rlplaybook/Chain-v0", **chain)
    noisy = build("rlplaybook/Chain-v0", **chain, param_noise_std=0.01, param_noise_delta=0.1, param_noise_adapt=1.1)
    states = np.arange(60)
    for _ in range(100):  # the adaptation the updates would do, on the chain's states
        noisy.sigma = adapt_sigma(noisy.sigma, noisy.measure(states), noisy.delta, noisy.alpha)
        noisy.resample()
    plain.base.set_behaviour_policy(None)  # the same PPO acting with its own (action-space) noise only
    without, with_noise = furthest(plain, False), furthest(noisy, True)
    print("furthest state per rollout: action noise", without, "param noise", with_noise)
    # measured: action noise 12-49 (mean 25.6), never the end; param noise 3 rollouts at 59 (mean 36.4)
    assert max(without) < 59 and sum(r == 59 for r in with_noise) >= 2
    assert np.mean(with_noise) > np.mean(without) + 5
