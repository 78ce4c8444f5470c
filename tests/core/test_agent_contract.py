"""The agent contract (core/agent.py), for every registered algorithm on a tiny env: build it as
a run does, act / observe / update for a few steps, then everything the Trainer, the guards and
the extensions use: `optimizers()` lists every optimizer the agent holds, learning-rate
scaling reaches config fields and optimizers alike, the NaN counters are there, and the state
survives a `weights_only` checkpoint round trip into a fresh agent. Plus REINFORCE's episode
store and `normalize_reward`, and Dreamer skipping a non-finite gradient."""

from __future__ import annotations

import math

import numpy as np
import pytest
import torch

from rlplaybook.algos.registry import algorithm_names
from rlplaybook.core.agent import Agent, AgentBase, AgentWrapper, BehaviourPolicyAgent, Transition, innermost
from rlplaybook.core.errors import ConfigError
from rlplaybook.core.returns import normalize_advantages, reward_to_go
from rlplaybook.envs.make import make_vec_env
from rlplaybook.experiment import run
from rlplaybook.experiment.checkpoint import load_checkpoint, save_checkpoint
from rlplaybook.experiment.guards import scale_learning_rates
from rlplaybook.nets.flat import FlatAdam

GRID, CARTPOLE, PENDULUM, PIXELS = ("rlplaybook/GridWorld-v0", "CartPole-v1", "Pendulum-v1",
                                    "rlplaybook/PixelReach-v0")
NET = {"hidden_sizes": (8,)}
REPLAY = {**NET, "learning_starts": 16, "batch_size": 8, "buffer_size": 256, "log_every": 8, "train_freq": 1,
          "gradient_steps": 1}
MODEL = {"ensemble_size": 2, "model_hidden_sizes": (8,), "model_max_epochs": 1, "buffer_size": 256,
         "env_kwargs": {"max_episode_steps": 20}}
# offline learners are built on a dataset (the fixture below writes it) and driven online here
OFFLINE = {**REPLAY, "dataset": "contract/pendulum-random-v0"}
# algorithm -> (env, --set overrides): small enough that each reaches an update in ~100 steps
CASES = {
    "random": (CARTPOLE, {}),
    "td0": (GRID, {}),
    "q-learning": (GRID, {}),
    "sarsa": (GRID, {}),
    "expected-sarsa": (GRID, {}),
    "reinforce": (CARTPOLE, {**NET, "episodes_per_update": 1}),
    "a2c": (CARTPOLE, {**NET, "n_steps": 4}),
    "ppo": (CARTPOLE, {**NET, "n_steps": 8, "batch_size": 8, "n_epochs": 1}),
    "dqn": (CARTPOLE, REPLAY),
    "sac": (PENDULUM, REPLAY),
    "td3": (PENDULUM, REPLAY),
    "mpc": (PENDULUM, {**MODEL, "population": 8, "elites": 2, "horizon": 3, "iterations": 1,
                       "random_steps": 16, "refit_every": 16}),
    "mbpo": (PENDULUM, {**MODEL, **REPLAY, "model_refresh_every": 16, "rollout_starts": 16,
                        "rollout_length": 1, "gradient_steps": 1}),
    "sac-mve": (PENDULUM, {**MODEL, **REPLAY, "model_refresh_every": 16, "mve_horizon": 2}),
    "td3-mve": (PENDULUM, {**MODEL, **REPLAY, "model_refresh_every": 16, "mve_horizon": 2}),
    "dreamer": (PIXELS, {"deter_size": 8, "stoch_size": 4, "hidden_size": 8, "cnn_depth": 2,
                         "batch_size": 2, "sequence_length": 4, "imagination_horizon": 3,
                         "learning_starts": 16, "buffer_size": 256, "train_every": 8, "log_every": 8,
                         "pretrain_steps": 1}),
    "smdp-q-learning": ("rlplaybook/FourRooms-v0", {}),
    "intra-option-q-learning": ("rlplaybook/FourRooms-v0", {}),
    "option-critic": ("rlplaybook/FourRooms-v0", {}),
    "deep-option-critic": (CARTPOLE, {**NET, "n_steps": 4, "n_options": 2}),
    "bc": (PENDULUM, OFFLINE),
    "td3bc": (PENDULUM, OFFLINE),
    "iql": (PENDULUM, OFFLINE),
    "cql": (PENDULUM, {**OFFLINE, "n_actions": 2}),
    "discrete-cql": (CARTPOLE, {**OFFLINE, "dataset": "contract/cartpole-random-v0"}),
    "mopo": (PENDULUM, {**MODEL, **OFFLINE, "model_refresh_every": 16, "rollout_starts": 16, "rollout_length": 2}),
    "morel": (PENDULUM, {**MODEL, **OFFLINE, "model_refresh_every": 16, "rollout_starts": 16, "rollout_length": 2}),
}
NO_UPDATE = {"random"}  # learns nothing, so reports nothing
# its model fit (model_based/ensemble.fit_ensemble) steps without a finiteness check
NO_NAN_SKIP = {"mpc"}
N_ENVS = 2


@pytest.fixture(scope="module", autouse=True)
def offline_dataset(tmp_path_factory):
    """The datasets the offline learners are built on (one random episode each)."""
    from rlplaybook.offline.collect import collect

    with pytest.MonkeyPatch.context() as mp:
        mp.setenv("MINARI_DATASETS_PATH", str(tmp_path_factory.mktemp("minari")))
        collect("random", OFFLINE["dataset"], 1, PENDULUM)
        collect("random", CASES["discrete-cql"][1]["dataset"], 1, CARTPOLE)
        yield


def test_every_registered_algorithm_has_a_case():
    assert sorted(CASES) == algorithm_names()


def build(algo: str, **extra):
    env, sets = CASES[algo]
    spec = run.resolve(algo, env, sets={"n_envs": N_ENVS, "tensorboard": False, **sets, **extra},
                       flags={"seed": 3, "total_steps": 2_000})
    return spec, run.build_agent(spec)


def final_obs(next_obs, info, done):
    """The true successor where an episode ended (what the Trainer hands `observe`)."""
    if not done.any() or info.get("final_obs") is None:
        return next_obs
    out = next_obs.copy()
    for i in np.flatnonzero(done):
        out[i] = info["final_obs"][i]
    return out


def drive(agent, envs, obs, steps: int, other=None):
    """`steps` vector steps of act / observe / update; `other`, when given, acts on the same
    observations and gets the same transitions (its actions must match). Returns the last
    observation and every update's metrics."""
    reports = []
    for _ in range(steps):
        action = agent.act(obs)
        if other is not None:
            np.testing.assert_array_equal(other.act(obs), action)
        next_obs, reward, terminated, truncated, info = envs.step(action)
        done = terminated | truncated
        tr = Transition(obs, action, reward, final_obs(next_obs, info, done), terminated, truncated, info)
        agent.observe(tr)
        metrics = agent.update()
        if other is not None:
            other.observe(tr)
            assert other.update() == metrics
        if metrics is not None:
            reports.append(metrics)
        obs = next_obs
    return obs, reports


def same(a, b, where="state") -> None:
    """Recursive equality of checkpoint state (tensors and numpy arrays alike, NaN == NaN)."""
    if isinstance(a, dict):
        assert isinstance(b, dict) and set(a) == set(b), f"{where}: keys {sorted(a)} != {sorted(b)}"
        for k in a:
            same(a[k], b[k], f"{where}.{k}")
    elif isinstance(a, (list, tuple)):
        assert len(a) == len(b), f"{where}: length {len(a)} != {len(b)}"
        for i, (x, y) in enumerate(zip(a, b)):
            same(x, y, f"{where}[{i}]")
    elif isinstance(a, (torch.Tensor, np.ndarray)) or isinstance(b, (torch.Tensor, np.ndarray)):
        x, y = (np.asarray(v.detach() if isinstance(v, torch.Tensor) else v) for v in (a, b))
        assert x.shape == y.shape and np.array_equal(x, y, equal_nan=x.dtype.kind == "f"), where
    elif isinstance(a, float) and math.isnan(a):
        assert isinstance(b, float) and math.isnan(b), where
    else:
        assert a == b, f"{where}: {a!r} != {b!r}"


def optimizer_lrs(optimizer) -> list[float]:
    if isinstance(optimizer, FlatAdam):
        return [optimizer.lr]
    return [group["lr"] for group in optimizer.param_groups]


def held_optimizers(agent) -> dict[str, object]:
    """What a walk over the agent's attributes finds (the way the guards found them before
    `optimizers()` existed): the contract must name at least these."""
    return {name: value for name, value in vars(agent).items()
            if isinstance(value, (FlatAdam, torch.optim.Optimizer))}


@pytest.mark.parametrize("algo", sorted(CASES))
def test_the_contract_holds_for_every_registered_algorithm(algo, tmp_path):
    torch.manual_seed(0)
    spec, agent = build(algo)
    assert isinstance(agent, Agent), f"{algo} lacks members of core.agent.Agent"
    assert isinstance(agent, AgentBase) and innermost(agent) is agent
    envs = make_vec_env(spec.env, N_ENVS, spec.trainer.env_kwargs)
    try:
        obs, _ = envs.reset(seed=3)
        obs, reports = drive(agent, envs, obs, 120)
        assert reports or algo in NO_UPDATE, f"{algo} never updated in 120 vector steps"
        assert all(isinstance(v, (int, float)) for r in reports for v in r.values())

        # the guards' members
        assert isinstance(agent.nan_count, int) and isinstance(agent.nan_streak, int)
        assert agent.nan_count == 0 and agent.nan_streak == 0  # nothing non-finite happened
        optimizers = dict(agent.optimizers())
        assert {k: id(v) for k, v in held_optimizers(agent).items()} == {k: id(v) for k, v in optimizers.items()}
        if optimizers and algo not in NO_NAN_SKIP:
            assert "nan_count" in agent.state_dict()  # skipped steps survive a resume
        fields = agent.learning_rate_fields()
        assert all(isinstance(getattr(agent.config, f), float) for f in fields)
        assert bool(fields) == bool(optimizers)  # a learner's rates are config fields

        # the round trip: weights_only checkpoint -> a fresh agent -> the same state
        path = str(tmp_path / "agent.pt")
        save_checkpoint(path, {"agent": agent.state_dict()})
        _, fresh = build(algo)
        fresh.load_state_dict(load_checkpoint(path)["agent"])
        same(agent.state_dict(), fresh.state_dict())
        np.testing.assert_array_equal(fresh.act(obs, deterministic=True), agent.act(obs, deterministic=True))

        # learning-rate scaling, through a wrapper as extensions add them
        before_fields = {f: getattr(agent.config, f) for f in fields}
        before_opts = {k: optimizer_lrs(v) for k, v in optimizers.items()}
        changed = scale_learning_rates(AgentWrapper(agent), 0.5)
        assert sorted(changed) == sorted([f"config.{f}" for f in fields] + list(optimizers))
        assert all(getattr(agent.config, f) == pytest.approx(v * 0.5) for f, v in before_fields.items())
        for name, optimizer in optimizers.items():
            assert optimizer_lrs(optimizer) == pytest.approx([lr * 0.5 for lr in before_opts[name]])
        scale_learning_rates(agent, 0.5, optimizers=False)  # a resume: the config fields only
        assert all(getattr(agent.config, f) == pytest.approx(v * 0.25) for f, v in before_fields.items())
        for name, optimizer in optimizers.items():
            assert optimizer_lrs(optimizer) == pytest.approx([lr * 0.5 for lr in before_opts[name]])
    finally:
        envs.close()


def test_only_an_algorithm_whose_loss_corrects_for_it_takes_a_behaviour_policy():
    _, ppo = build("ppo")
    assert isinstance(ppo, BehaviourPolicyAgent)
    copy = type(ppo.net)(ppo.obs_space, ppo.action_space, (8,))
    ppo.set_behaviour_policy(copy)
    assert ppo.behaviour_net is copy
    ppo.set_behaviour_policy(None)
    assert ppo.behaviour_net is None
    assert ppo.rollout_observations() is None  # no rollout collected yet
    for algo in ("a2c", "reinforce"):
        _, agent = build(algo)
        with pytest.raises(ConfigError, match=f"{algo} cannot learn from a behaviour policy.*ppo"):
            agent.set_behaviour_policy(copy)
    _, sac = build("sac")
    assert not isinstance(sac, BehaviourPolicyAgent)


def test_rollout_observations_are_the_full_rollout_flattened():
    spec, ppo = build("ppo")
    envs = make_vec_env(spec.env, N_ENVS, spec.trainer.env_kwargs)
    obs, _ = envs.reset(seed=0)
    seen = []
    for _ in range(spec.agent.n_steps):
        seen.append(obs)
        action = ppo.act(obs)
        next_obs, reward, terminated, truncated, info = envs.step(action)
        ppo.observe(Transition(obs, action, reward, next_obs, terminated, truncated, info))
        obs = next_obs
    envs.close()
    np.testing.assert_array_equal(ppo.rollout_observations(), np.concatenate(seen))
    assert ppo.update() is not None and ppo.rollout_observations() is None


# ---- REINFORCE ----------------------------------------------------------------------------
@pytest.mark.parametrize("keep_store", [True, False])
def test_reinforce_resumes_mid_episode_exactly(keep_store, tmp_path):
    """Checkpoint while episodes are running and finished ones wait for the update: the loaded
    agent acts, updates and ends like the one that went on. Without the episode store in the
    checkpoint (keep_store=False, as before it was saved) it would not."""
    spec, agent = build("reinforce", episodes_per_update=4)  # finished episodes wait in the store
    envs = make_vec_env(spec.env, N_ENVS, spec.trainer.env_kwargs)
    try:
        obs, _ = envs.reset(seed=1)
        for _ in range(300):  # until finished episodes wait for the update while others run
            obs, _ = drive(agent, envs, obs, 1)
            if agent._batch and all(len(ep) for ep in agent._episodes):
                break
        assert agent._batch and all(len(ep) for ep in agent._episodes) and agent.updates == 0
        path = str(tmp_path / "mid.pt")
        state = agent.state_dict()
        if not keep_store:
            del state["episodes"]
        save_checkpoint(path, {"agent": state})
        _, resumed = build("reinforce", episodes_per_update=4)
        resumed.load_state_dict(load_checkpoint(path)["agent"])
        if not keep_store:
            with pytest.raises(AssertionError):
                drive(agent, envs, obs, 150, other=resumed)
            return
        obs, reports = drive(agent, envs, obs, 150, other=resumed)
        assert reports  # updates happened after the checkpoint, on episodes begun before it
        same(agent.state_dict(), resumed.state_dict())
    finally:
        envs.close()


def test_reinforce_honours_normalize_reward():
    """Returns are computed from the rewards the return normaliser scaled, as in PPO and A2C."""
    # every finished episode stays in the batch
    spec, agent = build("reinforce", normalize_reward=True, episodes_per_update=1000)
    assert agent.reward_norm is not None
    envs = make_vec_env(spec.env, N_ENVS, spec.trainer.env_kwargs)
    obs, _ = envs.reset(seed=2)
    scaled: list[list[float]] = [[] for _ in range(N_ENVS)]
    expected = []
    mirror = type(agent.reward_norm)(N_ENVS, spec.agent.gamma)
    for _ in range(200):
        action = agent.act(obs)
        next_obs, reward, terminated, truncated, info = envs.step(action)
        done = terminated | truncated
        r = mirror(reward, done)
        for i in range(N_ENVS):
            scaled[i].append(float(r[i]))
        agent.observe(Transition(obs, action, reward, final_obs(next_obs, info, done), terminated,
                                 truncated, info))
        for i in np.flatnonzero(done):
            tail = float(agent.predict_values(final_obs(next_obs, info, done)[i:i + 1])[0]) if truncated[i] else 0.0
            expected.append(reward_to_go(np.asarray(scaled[i] + [tail]), spec.agent.gamma)[:-1])
            scaled[i] = []
        obs = next_obs
    envs.close()
    assert len(agent._batch) == len(expected) >= 2
    for (_, _, returns), want in zip(agent._batch, expected):
        np.testing.assert_allclose(returns, want, rtol=1e-5)
        assert not np.allclose(returns, reward_to_go(np.ones(len(returns)), spec.agent.gamma))


# ---- Dreamer skips a non-finite gradient ----------------------------------------------------
def test_dreamer_skips_and_counts_a_non_finite_gradient():
    spec, agent = build("dreamer")
    envs = make_vec_env(spec.env, N_ENVS, spec.trainer.env_kwargs)
    obs, _ = envs.reset(seed=0)
    obs, reports = drive(agent, envs, obs, 40)
    assert reports and agent.nan_count == 0
    before = {k: v.clone() for k, v in agent.world_model.state_dict().items()}
    head = agent.reward_head[-1] if isinstance(agent.reward_head, torch.nn.Sequential) else agent.reward_head
    weight = next(p for p in head.parameters() if p.dim() == 2)
    handle = weight.register_hook(lambda g: torch.full_like(g, float("nan")))
    try:
        agent.pending_steps = agent.config.train_every
        agent.update()
    finally:
        handle.remove()
    assert agent.nan_count == 1 and agent.nan_streak == 1  # the world-model step only
    for k, v in agent.world_model.state_dict().items():
        assert torch.equal(before[k], v), k  # nothing applied
    assert agent.state_dict()["nan_count"] == 1
    agent.pending_steps = agent.config.train_every
    agent.update()
    assert agent.nan_count == 1 and agent.nan_streak == 0
    envs.close()


# ---- shared pieces ------------------------------------------------------------------------
def test_advantage_normalisation_is_one_function_for_tensors_and_arrays():
    x = np.array([1.0, 2.0, 4.0, 9.0])
    want = (x - x.mean()) / (x.std(ddof=1) + 1e-8)
    np.testing.assert_allclose(normalize_advantages(x), want)
    np.testing.assert_allclose(normalize_advantages(torch.tensor(x)).numpy(), want)
    assert isinstance(normalize_advantages(torch.tensor(x)), torch.Tensor)


def test_innermost_unwraps_every_wrapper_and_only_wrappers():
    _, agent = build("a2c")
    wrapped = AgentWrapper(AgentWrapper(agent))
    assert innermost(wrapped) is agent and innermost(agent) is agent
    assert wrapped.optimizers() == agent.optimizers()
