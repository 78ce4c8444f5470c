"""Minari datasets: `collect` writes them, `train --dataset` reads them back, and every bad
input (a bad id, an unknown dataset, spaces that do not fit the env, NaN rows, empty episodes,
terminal flags that do not end an episode once at its end, an online/offline mismatch) is
exit status 2 with one line naming the bad value, with nothing written."""

from __future__ import annotations

import os
import re

import numpy as np
import pytest
from gymnasium import spaces
from offline_datasets import EXPERT, PENDULUM, write_raw

from rlplaybook.cli import main
from rlplaybook.core.errors import ConfigError
from rlplaybook.envs.make import make_env
from rlplaybook.offline.collect import record_episodes
from rlplaybook.offline.datasets import (
    Episode,
    dataset_env_id,
    load_transitions,
    local_dataset_ids,
    write_dataset,
)

OBS = spaces.Box(np.array([-1, -1, -8], dtype=np.float32), np.array([1, 1, 8], dtype=np.float32))
ACT = spaces.Box(-2.0, 2.0, (1,), np.float32)


def episode(steps: int = 10, **changes) -> Episode:
    rng = np.random.default_rng(steps)
    obs = rng.uniform(-1, 1, size=(steps + 1, 3)).astype(np.float32)
    ep = Episode(
        obs,
        rng.uniform(-2, 2, size=(steps, 1)).astype(np.float32),
        -rng.random(steps),
        np.zeros(steps, dtype=bool),
        np.eye(1, steps, steps - 1, dtype=bool)[0],
    )
    for name, value in changes.items():
        setattr(ep, name, value)
    return ep


def nan_obs() -> Episode:
    ep = episode()
    ep.observations[5, 2] = np.nan
    return ep


BAD_DATASETS = {  # id -> (episodes, the one-line error)
    "bad/nan-v0": (lambda: [episode(), nan_obs()], r"episode 1 step 5: non-finite observation"),
    "bad/early-end-v0": (
        lambda: [episode(terminations=np.eye(1, 10, 3, dtype=bool)[0])],
        r"episode 0: terminated/truncated at step 3 of 10",
    ),
    "bad/no-end-v0": (
        lambda: [episode(truncations=np.zeros(10, dtype=bool))],
        r"episode 0: last step 9 is neither terminated nor truncated",
    ),
    "bad/bounds-v0": (
        lambda: [episode(actions=np.full((10, 1), 3.0, dtype=np.float32))],
        r"episode 0 step 0: action \[3.0\] is outside the action space bounds",
    ),
}


@pytest.fixture(scope="module")
def bad_datasets(datasets):
    for dataset_id, (make, _) in BAD_DATASETS.items():
        write_raw(dataset_id, make(), OBS, ACT)
    write_raw(
        "bad/cartpole-v0",
        [
            Episode(
                np.zeros((3, 4), np.float32),
                np.zeros(2, np.int64),
                np.ones(2),
                np.array([False, True]),
                np.zeros(2, bool),
            )
        ],
        make_env("CartPole-v1").observation_space,
        spaces.Discrete(2),
        env_id="CartPole-v1",
    )
    return datasets


def cli(args, capsys) -> tuple[int, str]:
    code = main(args)
    err = capsys.readouterr().err
    return code, err


TRAIN_ERRORS = [
    (["bc", "--env", PENDULUM], r"bc learns offline from a dataset: pass --dataset"),
    (
        ["sac", "--env", PENDULUM, "--dataset", EXPERT],
        r"--dataset 'test/pendulum-expert-v0' needs an offline algorithm \(allowed: bc, cql, discrete-cql, iql, mopo, morel, td3bc\); sac",
    ),
    (
        ["iql", "--dataset", "test/pendulum-expret-v0"],
        r"unknown dataset 'test/pendulum-expret-v0'; did you mean 'test/pendulum-expert-v0'.*allowed: .*test/pendulum-expert-v0",
    ),
    (["iql", "--env", PENDULUM, "--dataset", "no version"], r"dataset id 'no version' is not of the form"),
    (
        ["td3bc", "--env", "MountainCarContinuous-v0", "--dataset", EXPERT],
        r"dataset 'test/pendulum-expert-v0' has observation space Box\(.*\) but env 'MountainCarContinuous-v0' has Box",
    ),
    (["bc", "--dataset", "bad/cartpole-v0"], r"bc needs a 1-D Box action space, got Discrete\(2\)"),
    (["cql", "--dataset", EXPERT, "--set", "cql_alpha=-1"], r"'cql_alpha': value -1.0 is out of range"),
    (["iql", "--dataset", EXPERT, "--set", "expectile=0.2"], r"'expectile': value 0.2 is out of range"),
    (
        ["td3bc", "--dataset", EXPERT, "--set", "alhpa=2"],
        r"unknown config key .*'alhpa'; did you mean 'alpha'",
    ),
    (
        ["bc", "--dataset", EXPERT, "--ray-workers", "1"],
        r"an offline run collects nothing \(allowed: ray_workers=0\)",
    ),
    (
        ["iql", "--dataset", EXPERT, "--set", "bonus=rnd"],
        r"--dataset 'test/pendulum-expert-v0': bonus change\(s\) what an online agent learns from",
    ),
    *[(["bc", "--dataset", dataset_id], pattern) for dataset_id, (_, pattern) in BAD_DATASETS.items()],
]


@pytest.mark.parametrize("args,pattern", TRAIN_ERRORS, ids=[" ".join(a[:3]) for a, _ in TRAIN_ERRORS])
def test_bad_offline_train_input_is_one_line_and_writes_nothing(
    args, pattern, bad_datasets, tmp_path, capsys
):
    run_dir = tmp_path / "run"
    code, err = cli(["train", *args, "--run-dir", str(run_dir)], capsys)
    assert code == 2, err
    lines = err.strip().splitlines()
    assert len(lines) == 1 and re.search(pattern, lines[0]), err
    assert not run_dir.exists()


COLLECT_ERRORS = [
    (
        ["random", "--env", PENDULUM, "--episodes", "2", "--out", EXPERT],
        r"dataset 'test/pendulum-expert-v0' already exists",
    ),
    (["random", "--episodes", "2", "--out", "test/new-v0"], r"collect random needs --env"),
    (["random", "--env", PENDULUM, "--episodes", "0", "--out", "test/new-v0"], r"--episodes 0: at least 1"),
    (
        ["random", "--env", "CartPole-v1", "--noise", "0.1", "--episodes", "1", "--out", "test/new-v0"],
        r"--noise needs Box actions, CartPole-v1 has Discrete\(2\); use --epsilon",
    ),
    (
        ["random", "--env", PENDULUM, "--epsilon", "2", "--episodes", "1", "--out", "test/new-v0"],
        r"--epsilon 2.0: allowed \[0, 1\]",
    ),
    (
        ["random", "--env", PENDULUM, "--episodes", "1", "--out", "test/new"],
        r"dataset id 'test/new' is not of the form",
    ),
    (  # minari refuses a one-letter namespace and '.': caught before any episode is collected
        ["random", "--env", PENDULUM, "--episodes", "1", "--out", "t/new-v0"],
        r"dataset id 't/new-v0' is not of the form .*a namespace of at least 2 characters",
    ),
    (
        ["random", "--env", PENDULUM, "--episodes", "1", "--out", "test/new.1-v0"],
        r"dataset id 'test/new.1-v0' is not of the form",
    ),
    (["/nonexistent/run", "--episodes", "1", "--out", "test/new-v0"], r"is not a run directory"),
]


@pytest.mark.parametrize("args,pattern", COLLECT_ERRORS, ids=[" ".join(a[-2:]) for a, _ in COLLECT_ERRORS])
def test_bad_collect_input_is_one_line_and_writes_nothing(args, pattern, datasets, capsys):
    before = local_dataset_ids()
    code, err = cli(["collect", *args], capsys)
    assert code == 2, err
    lines = err.strip().splitlines()
    assert len(lines) == 1 and re.search(pattern, lines[0]), err
    assert local_dataset_ids() == before


def test_an_empty_episode_is_refused_when_written(datasets):
    with pytest.raises(ConfigError, match=r"episode 1 is empty \(0 steps\)"):
        write_dataset("test/empty-v0", [episode(), episode(0)], PENDULUM, OBS, ACT, "x", "x")
    assert "test/empty-v0" not in local_dataset_ids()


def test_a_failed_write_leaves_no_dataset_and_no_temporary_root(datasets, monkeypatch):
    import minari

    def broken(*args, **kwargs):
        os.makedirs(os.path.join(os.environ["MINARI_DATASETS_PATH"], "test", "half-v0", "data"))
        raise OSError("disk full")

    monkeypatch.setattr(minari, "create_dataset_from_buffers", broken)
    with pytest.raises(OSError, match="disk full"):
        write_dataset("test/half-v0", [episode()], PENDULUM, OBS, ACT, "x", "x")
    assert not os.path.exists(datasets / "test" / "half-v0")
    assert not [name for name in os.listdir(datasets) if name.startswith(".")]
    assert os.environ["MINARI_DATASETS_PATH"] == str(datasets)


def test_collect_random_round_trips_through_minari(datasets, capsys):
    code, err = cli(
        [
            "collect",
            "random",
            "--env",
            PENDULUM,
            "--episodes",
            "3",
            "--out",
            "test/rt-random-v0",
            "--seed",
            "5",
        ],
        capsys,
    )
    assert code == 0, err
    data = load_transitions("test/rt-random-v0")
    assert len(data) == 600 and data.env_id == PENDULUM and len(data.episode_returns) == 3
    assert data.truncated.sum() == 3 and not data.terminated.any()
    # next_obs is the successor: row t's next_obs is row t+1's obs inside an episode
    np.testing.assert_array_equal(data.next_obs[:199], data.obs[1:200])
    import minari

    assert minari.load_dataset("test/rt-random-v0").total_episodes == 3  # a plain Minari dataset


def test_record_episodes_perturbs_box_actions_with_scaled_noise(datasets):
    env = make_env(PENDULUM)
    zero = lambda _obs: np.zeros(1, dtype=np.float32)  # noqa: E731
    quiet = record_episodes(env, zero, 1, seed=0)
    noisy = record_episodes(env, zero, 1, seed=0, noise=0.5)
    env.close()
    assert not quiet[0].actions.any()
    assert 0.7 < noisy[0].actions.std() < 1.3  # 0.5 x half-range 2


def test_collect_records_a_trained_run_in_its_env(datasets, tmp_path, capsys):
    run_dir = str(tmp_path / "bc")
    code, err = cli(
        [
            "train",
            "bc",
            "--dataset",
            EXPERT,
            "--steps",
            "50",
            "--run-dir",
            run_dir,
            "--set",
            "tensorboard=false",
            "--set",
            "eval_episodes=1",
            "--set",
            "hidden_sizes=8",
        ],
        capsys,
    )
    assert code == 0, err
    code, err = cli(
        ["collect", run_dir, "--episodes", "2", "--noise", "0.1", "--out", "test/from-run-v0"], capsys
    )
    assert code == 0, err
    data = load_transitions("test/from-run-v0")
    assert data.env_id == PENDULUM and len(data) == 400
    assert dataset_env_id("test/from-run-v0") == PENDULUM


def test_record_replay_saves_an_off_policy_runs_replay_as_a_dataset(datasets, tmp_path, capsys):
    """Two envs, a ring that wrapped (buffer 300 < 400 transitions): every stored transition
    comes back once, episodes split at their ends, and the dataset trains offline."""
    sets = [
        "--set",
        "tensorboard=false",
        "--set",
        "eval_episodes=1",
        "--set",
        "hidden_sizes=8",
        "--set",
        "n_envs=2",
        "--set",
        "buffer_size=300",
        "--set",
        "learning_starts=50",
        "--set",
        "batch_size=16",
        "--set",
        "record_replay=true",
    ]
    code, err = cli(
        ["train", "sac", "--env", PENDULUM, "--steps", "400", "--run-dir", str(tmp_path / "sac"), *sets],
        capsys,
    )
    assert code == 0, err
    with open(tmp_path / "sac" / "summary.json") as fh:
        summary = __import__("json").load(fh)
    dataset_id = "rlplaybook-replay/sac-Pendulum-v1-s0-v0"
    assert summary["offline/replay_dataset"] == dataset_id
    data = load_transitions(dataset_id)
    assert len(data) == 300 and (data.truncated | data.terminated).sum() == summary["offline/replay_episodes"]
    assert -2.0 <= data.actions.min() and data.actions.max() <= 2.0 and data.actions.std() > 0.5  # env units
    # a second run may not overwrite it: refused before anything is written
    code, err = cli(
        ["train", "sac", "--env", PENDULUM, "--steps", "400", "--run-dir", str(tmp_path / "again"), *sets],
        capsys,
    )
    assert (
        code == 2 and "record_replay: dataset 'rlplaybook-replay/sac-Pendulum-v1-s0-v0' already exists" in err
    )
    assert not (tmp_path / "again").exists()
    code, err = cli(
        [
            "train",
            "bc",
            "--dataset",
            dataset_id,
            "--steps",
            "20",
            "--run-dir",
            str(tmp_path / "bc"),
            "--set",
            "tensorboard=false",
            "--set",
            "eval_episodes=1",
        ],
        capsys,
    )
    assert code == 0, err
