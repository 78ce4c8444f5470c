"""vectorization=native: gymnasium's vectorised CartPole behind the sync backend's semantics
(SAME_STEP autoreset with final_obs, per-env seeding, exact snapshots), and the one-line
errors for a backend that cannot be built."""

import gymnasium as gym
import numpy as np
import pytest
import torch

from rlplaybook.core.errors import ConfigError, EnvError
from rlplaybook.envs.make import NativeCartPole, make_vec_env, native_ids, vector_backend
from rlplaybook.experiment import run


def balancing(obs):
    return (obs[:, 2] + 0.5 * obs[:, 3] > 0).astype(np.int64)


def assert_same_step(a, b):
    for x, y in zip(a[:4], b[:4]):
        assert x.dtype == y.dtype and x.shape == y.shape
        np.testing.assert_array_equal(x, y)
    info_a, info_b = a[4], b[4]
    assert sorted(info_a) == sorted(info_b)
    if "final_obs" in info_a:
        np.testing.assert_array_equal(info_a["_final_obs"], info_b["_final_obs"])
        for i in np.flatnonzero(info_a["_final_obs"]):
            np.testing.assert_array_equal(info_a["final_obs"][i], info_b["final_obs"][i])


def test_auto_picks_native_for_cartpole_and_sync_elsewhere():
    assert {"CartPole-v0", "CartPole-v1"} <= set(native_ids())
    assert isinstance(make_vec_env("CartPole-v1", 2), NativeCartPole)
    assert isinstance(make_vec_env("CartPole-v1", 1), gym.vector.SyncVectorEnv)  # cheaper for one
    assert isinstance(make_vec_env("CartPole-v1", 1, vectorization="native"), NativeCartPole)
    assert isinstance(make_vec_env("Pendulum-v1", 2), gym.vector.SyncVectorEnv)
    assert isinstance(make_vec_env("CartPole-v1", 2, frame_stack=2), gym.vector.SyncVectorEnv)
    envs = make_vec_env("CartPole-v1", 2)
    assert envs.metadata["autoreset_mode"] == gym.vector.AutoresetMode.SAME_STEP


@pytest.mark.parametrize("n_envs", [1, 5])
@pytest.mark.parametrize("env_kwargs", [{}, {"sutton_barto_reward": True}])
def test_same_seed_gives_the_sync_backends_episodes(n_envs, env_kwargs):
    """Terminations (random actions) and truncations at 500 (a balancing controller), the
    final observations and the autoreset draws all match the sync backend bit for bit."""
    sync = make_vec_env("CartPole-v1", n_envs, env_kwargs, vectorization="sync")
    native = make_vec_env("CartPole-v1", n_envs, env_kwargs, vectorization="native")
    obs_s, _ = sync.reset(seed=11)
    obs_n, _ = native.reset(seed=11)
    np.testing.assert_array_equal(obs_s, obs_n)
    rng = np.random.default_rng(0)
    truncations = terminations = 0
    for t in range(3000):
        act = balancing(obs_s) if (t // 1000) % 2 else rng.integers(0, 2, n_envs)
        out_s, out_n = sync.step(act), native.step(act)
        assert_same_step(out_s, out_n)
        truncations += int(out_s[3].sum())
        terminations += int(out_s[2].sum())
        obs_s = out_s[0]
    assert truncations > 0 and terminations > 0


def test_same_dynamics_from_the_same_states():
    """States set by hand (near the failure thresholds too) step to the same next states."""
    n = 64
    rng = np.random.default_rng(1)
    states = rng.uniform([-2.5, -3, -0.22, -3], [2.5, 3, 0.22, 3], size=(n, 4))
    actions = rng.integers(0, 2, n)
    sync = make_vec_env("CartPole-v1", n, vectorization="sync")
    native = make_vec_env("CartPole-v1", n, vectorization="native")
    sync.reset(seed=0)
    native.reset(seed=0)
    for i, env in enumerate(sync.envs):
        env.unwrapped.state = states[i].copy()
    native.state = states.T.copy()
    out_s, out_n = sync.step(actions), native.step(actions)
    assert_same_step(out_s, out_n)
    assert out_s[2].any() and not out_s[2].all()  # some of them fell


def test_seeding_is_per_env_and_reproducible():
    a = make_vec_env("CartPole-v1", 3, vectorization="native")
    b = make_vec_env("CartPole-v1", 3, vectorization="native")
    np.testing.assert_array_equal(a.reset(seed=5)[0], b.reset(seed=5)[0])
    first = a.reset(seed=[5, 6, 7])[0]
    np.testing.assert_array_equal(first, b.reset(seed=5)[0])  # env i gets seed + i
    assert not np.array_equal(first, a.reset(seed=6)[0])
    # seed=None goes on with each env's generator, as a sub-env's reset does
    sync = make_vec_env("CartPole-v1", 3, vectorization="sync")
    sync.reset(seed=9)
    a.reset(seed=9)
    np.testing.assert_array_equal(sync.reset()[0], a.reset()[0])


def test_a_snapshot_restores_the_envs_exactly_through_a_weights_only_checkpoint(tmp_path):
    envs = make_vec_env("CartPole-v1", 4, vectorization="native")
    envs.reset(seed=3)
    rng = np.random.default_rng(2)
    for _ in range(150):
        envs.step(rng.integers(0, 2, 4))
    snaps = [s["state"] for s in envs.call("snapshot")]
    path = tmp_path / "snap.pt"
    torch.save(snaps, path)
    snaps = torch.load(path, weights_only=True)
    actions = [rng.integers(0, 2, 4) for _ in range(300)]
    expected = [envs.step(a) for a in actions]
    other = make_vec_env("CartPole-v1", 4, vectorization="native")
    other.reset(seed=99)
    other.call("restore_snapshot", snaps)
    for a, out in zip(actions, expected):
        assert_same_step(out, other.step(a))


def test_a_sync_snapshot_is_refused_by_a_native_env():
    from rlplaybook.core.errors import CheckpointError

    sync = make_vec_env("CartPole-v1", 2, vectorization="sync")
    sync.reset(seed=0)
    snaps = [s["state"] for s in sync.call("snapshot")]
    native = make_vec_env("CartPole-v1", 2, vectorization="native")
    native.reset(seed=0)
    with pytest.raises(CheckpointError, match="not of a native vector env"):
        native.call("restore_snapshot", snaps)


def test_a_bad_action_is_a_one_line_env_error():
    envs = make_vec_env("CartPole-v1", 2, vectorization="native")
    envs.reset(seed=0)
    with pytest.raises(EnvError, match="vector step 1: actions .* are not 2 of 0 or 1") as err:
        envs.step(np.array([0, 2]))
    assert "\n" not in str(err.value)


@pytest.mark.parametrize("env_id,options,match", [
    ("Pendulum-v1", {}, r"'Pendulum-v1' has no native vector env \(ids with one: .*CartPole-v1"),
    ("CartPole-v1", {"frame_stack": 2}, "frame_stack=2 wrap each sub-env"),
    ("CartPole-v1", {"env_kwargs": {"render_mode": "human"}}, r"env_kwargs \['render_mode'\]"),
    ("CartPole-v1", {"env_wrappers": ("gymnasium.wrappers:ClipReward",)}, "env_wrappers wrap"),
    ("CartPole-v1", {"wrapped": True}, "the enabled extensions' env wrappers"),
])
def test_native_where_it_cannot_be_built_is_a_one_line_config_error(env_id, options, match):
    with pytest.raises(ConfigError, match=match) as err:
        vector_backend(env_id, "native", **options)
    assert "(allowed here: auto, sync, async)" in str(err.value) and "\n" not in str(err.value)
    assert vector_backend(env_id, "auto", 8, **options) == "sync"


def test_an_unknown_backend_is_a_one_line_config_error():
    with pytest.raises(ConfigError, match=r"unknown vectorization 'nativ'; did you mean 'native'\?"):
        make_vec_env("CartPole-v1", 2, vectorization="nativ")
    with pytest.raises(ConfigError, match="allowed: async, auto, native, sync"):
        run.resolve("ppo", "CartPole-v1", sets={"vectorization": "envpool"})


def test_resolve_refuses_native_before_anything_is_written(tmp_path):
    with pytest.raises(ConfigError, match="vectorization=native: 'Pendulum-v1' has no native"):
        run.resolve("ppo", "Pendulum-v1", sets={"vectorization": "native"})
    spec = run.resolve("ppo", "CartPole-v1", sets={"vectorization": "native", "frame_stack": 1})
    assert spec.trainer.vectorization == "native"


def test_a_native_run_resumes_exactly_from_its_checkpoint(tmp_path):
    """A run that ends at a checkpoint and is resumed to more steps logs what one run with
    the whole budget logs (constant schedules: a linear one depends on the budget)."""
    import json

    sets = {"tensorboard": False, "vectorization": "native", "n_envs": 4, "n_steps": 64,
            "n_epochs": 2, "checkpoint_every": 512, "eval_every": 512, "lr_schedule": "constant",
            "clip_schedule": "constant"}

    def metrics(run_dir):
        rows = [json.loads(line) for line in open(f"{run_dir}/metrics.jsonl")]
        return [{k: v for k, v in r.items() if not k.startswith("time/w") and k != "time/fps"}
                for r in rows if "event/extended" not in r]  # the resume's own note

    full = run.resolve("ppo", "CartPole-v1", sets=sets, flags={"seed": 3, "total_steps": 2048})
    _, whole = run.train(full, str(tmp_path / "whole"), console=False)
    half = run.resolve("ppo", "CartPole-v1", sets=sets, flags={"seed": 3, "total_steps": 1024})
    _, part = run.train(half, str(tmp_path / "part"), console=False)
    run.resume(part, total_steps=2048, console=False)
    assert metrics(part) == metrics(whole)
