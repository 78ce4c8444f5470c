"""What every replay-based agent (DQN, SAC, TD3) must pass: checkpoint round trips, identical
metrics from identical runs, the seed's metric keys, and clear errors for bad input."""

from __future__ import annotations

import json
import os

import numpy as np
import pytest
import torch
from gymnasium import spaces

from rlplaybook.algos.registry import get_algorithm
from rlplaybook.core.errors import ConfigError, EnvError
from rlplaybook.experiment import run
from rlplaybook.experiment.callbacks import Callback
from rlplaybook.nets.flat import FlatParameters, make_adam, polyak_update

WALL_CLOCK = {"time/wall_clock", "time/fps"}
SMALL = {"hidden_sizes": (32, 32), "learning_starts": 200, "batch_size": 32, "log_every": 200,
         "tensorboard": False, "progress": "off"}
CASES = {
    "dqn": ("CartPole-v1", {"train_freq": 1, "gradient_steps": 1, "target_update_interval": 50}),
    "dqn-all-variants": ("CartPole-v1", {
        "train_freq": 1, "gradient_steps": 1, "double_q": True, "dueling": True, "prioritized": True,
        "noisy": True, "bootstrap_heads": 3, "n_step": 3, "exploration": "boltzmann", "tau": 0.1,
        "target_update_interval": 1}),
    "sac": ("Pendulum-v1", {}),
    "td3": ("Pendulum-v1", {}),
}


def algo_of(case: str) -> str:
    return case.split("-")[0]


class KeepAgent(Callback):
    def on_end(self, trainer) -> None:
        self.agent = trainer.agent


def train(case, tmp_path, name, steps=600, **sets):
    env, extra = CASES[case]
    spec = run.resolve(algo_of(case), env, sets={**SMALL, **extra, **sets},
                       flags={"seed": 3, "total_steps": steps})
    keep = KeepAgent()
    summary, run_dir = run.train(spec, str(tmp_path / name), callbacks=[keep], console=False)
    return summary, run_dir, keep.agent


def metric_rows(run_dir):
    rows = [json.loads(line) for line in open(os.path.join(run_dir, "metrics.jsonl"))]
    return [{k: v for k, v in r.items() if k not in WALL_CLOCK} for r in rows]


@pytest.mark.parametrize("case", sorted(CASES))
def test_two_runs_with_one_seed_log_identical_metrics(case, tmp_path):
    _, first, _ = train(case, tmp_path, "a")
    _, second, _ = train(case, tmp_path, "b")
    rows = metric_rows(first)
    assert sum("optim/gradient_steps" in r for r in rows) >= 2
    assert rows == metric_rows(second)


@pytest.mark.parametrize("case", sorted(CASES))
def test_checkpoint_round_trip_restores_the_agent_and_its_replay(case, tmp_path):
    _, run_dir, trained = train(case, tmp_path, "run", replay_in_checkpoint=True)
    _, restored, ckpt = run.load_run(run_dir)  # torch.load(weights_only=True) inside
    obs = trained.buffer.gather(np.arange(16))["obs"]  # no sampling: the rngs stay untouched
    np.testing.assert_array_equal(trained.act(obs, deterministic=True), restored.act(obs, deterministic=True))
    np.testing.assert_array_equal(trained.predict_values(obs), restored.predict_values(obs))
    assert restored.buffer.size == trained.buffer.size and restored.steps == trained.steps
    # learning continues identically: same replay, rng, optimizer moments and counters
    for agent in (trained, restored):
        torch.manual_seed(0)
        agent.pending_rounds = agent.config.train_freq
        agent.next_log = agent.steps  # make this update report its metrics
        agent.metrics_after = agent.update()
    assert trained.metrics_after == restored.metrics_after
    np.testing.assert_array_equal(trained.predict_values(obs), restored.predict_values(obs))


def test_checkpoint_without_replay_stays_small_and_restarts_learning_safely(tmp_path):
    _, run_dir, trained = train("sac", tmp_path, "run", replay_in_checkpoint=False)
    _, restored, _ = run.load_run(run_dir)
    assert restored.buffer.size == 0 and restored.steps == trained.steps
    assert restored.update() is None  # nothing to sample yet: no update, no crash
    size = os.path.getsize(os.path.join(run_dir, "checkpoints", "final.pt"))
    assert size < 2_000_000


@pytest.mark.parametrize("case,keys", [
    ("dqn", {"dqn/loss", "dqn/q_mean", "dqn/q_max", "dqn/target_mean", "dqn/epsilon",
             "dqn/q_start_mean", "dqn/return_discounted_mean", "dqn/overestimation",
             "replay/size", "replay/age_mean"}),
    ("dqn-all-variants", {"dqn/temperature", "dqn/head_q_std", "replay/prio_mean"}),
    ("sac", {"sac/actor_loss", "sac/critic1_loss", "sac/critic2_loss", "sac/alpha",
             "sac/policy_entropy", "sac/policy_std_mean", "replay/size", "replay/age_mean"}),
    ("td3", {"td3/actor_loss", "td3/critic1_loss", "td3/critic2_loss", "td3/q_mean"}),
])
def test_updates_log_the_seeds_keys_at_most_once_per_log_every(case, keys, tmp_path):
    _, run_dir, _ = train(case, tmp_path, "run", steps=1200)
    updates = [r for r in metric_rows(run_dir) if "optim/gradient_steps" in r]
    assert keys <= set(updates[-1])
    steps = [r["time/steps"] for r in updates]
    assert len(steps) == len({s // 200 for s in steps})  # one line per log_every interval
    assert all(np.isfinite(v) for r in updates for v in r.values() if isinstance(v, float))


@pytest.mark.parametrize("algo,env,space_name", [
    ("dqn", "Pendulum-v1", "Box"),
    ("sac", "CartPole-v1", "Discrete"),
    ("td3", "CartPole-v1", "Discrete"),
])
def test_unsupported_action_spaces_are_named(algo, env, space_name, tmp_path):
    spec = run.resolve(algo, env, sets={"tensorboard": False})
    with pytest.raises(EnvError, match=f"{algo} needs .*{space_name}"):
        run.train(spec, str(tmp_path / "run"), console=False)
    assert not os.path.exists(tmp_path / "run")  # nothing half-written


def test_image_observations_are_refused_by_td3_and_in_a_dict_by_sac():
    image = spaces.Box(0, 255, (3, 64, 64), np.uint8)
    actions = spaces.Box(-1, 1, (2,), np.float32)
    with pytest.raises(EnvError, match="vector observations.*Box\\(0, 255, \\(3, 64, 64\\)"):
        get_algorithm("td3").check_spaces(image, actions)
    get_algorithm("sac").check_spaces(image, actions)  # pixel SAC (tests/algos/test_sac_pixels.py)
    mixed = spaces.Dict({"camera": image, "joints": spaces.Box(-1, 1, (3,), np.float32)})
    with pytest.raises(EnvError, match="sac takes vector observations.*got Dict"):
        get_algorithm("sac").check_spaces(mixed, actions)


def test_unsupported_observation_space_is_named():
    tuple_space = spaces.Tuple([spaces.Discrete(2), spaces.Discrete(3)])
    with pytest.raises(EnvError, match="Tuple"):
        get_algorithm("dqn").check_spaces(tuple_space, spaces.Discrete(2))


@pytest.mark.parametrize("algo,sets,message", [
    ("dqn", {"epsilon_start": 1.5}, "epsilon_start.*out of range"),
    ("dqn", {"bootstrap_mask_p": 0.0}, "bootstrap_mask_p.*out of range"),
    ("dqn", {"exploration": "softmax"}, "did you mean"),
    ("dqn", {"batch_size": 64, "buffer_size": 10}, "exceeds buffer_size"),
    ("dqn", {"her_strategy": "past"}, "future"),
    ("sac", {"alpha_init": 20.0}, "outside"),
    ("sac", {"tau": 0.0}, "tau.*out of range"),
    ("td3", {"policy_delay": 0}, "policy_delay.*out of range"),
    ("td3", {"gamma": 1.5}, "gamma.*out of range"),
])
def test_bad_config_values_are_config_errors(algo, sets, message):
    env = "CartPole-v1" if algo == "dqn" else "Pendulum-v1"
    with pytest.raises(ConfigError, match=message):
        run.resolve(algo, env, sets=sets)


def test_flat_adam_matches_torch_adam_and_clips_like_torch():
    torch.manual_seed(0)
    ours = torch.nn.Sequential(torch.nn.Linear(3, 8), torch.nn.Tanh(), torch.nn.Linear(8, 1))
    reference = torch.nn.Sequential(torch.nn.Linear(3, 8), torch.nn.Tanh(), torch.nn.Linear(8, 1))
    reference.load_state_dict(ours.state_dict())
    flat_adam = make_adam(ours, lr=1e-2)
    torch_adam = torch.optim.Adam(reference.parameters(), lr=1e-2)
    x, y = torch.randn(32, 3), torch.randn(32, 1)
    for _ in range(30):
        flat_adam.zero_grad()
        (100 * (ours(x) - y) ** 2).mean().backward()  # large grads, so clipping bites
        flat_adam.clip_grad_norm(1.0)
        flat_adam.step()
        torch_adam.zero_grad()
        (100 * (reference(x) - y) ** 2).mean().backward()
        torch.nn.utils.clip_grad_norm_(reference.parameters(), 1.0)
        torch_adam.step()
    for a, b in zip(ours.parameters(), reference.parameters()):
        torch.testing.assert_close(a, b, rtol=1e-5, atol=1e-6)


def test_polyak_update_is_one_lerp_over_all_parameters():
    online, target = torch.nn.Linear(4, 3), torch.nn.Linear(4, 3)
    flat_online, flat_target = FlatParameters(online), FlatParameters(target)
    before = [p.detach().clone() for p in target.parameters()]
    polyak_update(flat_online, flat_target, 0.1)
    for new, old, src in zip(target.parameters(), before, online.parameters()):
        torch.testing.assert_close(new, 0.9 * old + 0.1 * src)
    polyak_update(flat_online, flat_target, 1.0)
    assert all(torch.equal(a, b) for a, b in zip(target.parameters(), online.parameters()))
