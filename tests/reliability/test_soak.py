"""Load: many short trainings in one process keep memory (RSS) and open file descriptors
flat: no leaked envs, loggers, TensorBoard writers or checkpoint files."""

import gc
import os

import psutil
import pytest

from rlplaybook.experiment import run

RUNS = 30
RSS_GROWTH_MB = 40
PER_ALGO = {"ppo": {"n_steps": 32}, "a2c": {"n_steps": 8},
            "dqn": {"buffer_size": 2_000, "learning_starts": 64, "log_every": 64}}  # over the last 20 runs, after 10 to warm caches and allocators


@pytest.mark.slow
def test_thirty_short_trainings_keep_memory_and_file_descriptors_flat(tmp_path):
    proc = psutil.Process(os.getpid())
    rss, fds = [], []
    for i in range(RUNS):
        algo = ("ppo", "dqn", "a2c")[i % 3]
        sets = {"tensorboard": True, "progress": "off", "eval_episodes": 1, "n_envs": 2,
                "checkpoint_every": 128, **PER_ALGO[algo]}
        spec = run.resolve(algo, "CartPole-v1", sets=sets, flags={"seed": i, "total_steps": 256})
        run.train(spec, str(tmp_path / f"r{i}"), console=False)
        gc.collect()
        rss.append(proc.memory_info().rss / 2**20)
        fds.append(proc.num_fds())
    print(f"soak: RSS MB run 10 {rss[9]:.1f} -> run {RUNS} {rss[-1]:.1f}; fds {fds[9]} -> {fds[-1]}")
    assert fds[-1] <= fds[9], f"open files grew: {fds}"
    assert rss[-1] - rss[9] < RSS_GROWTH_MB, f"RSS grew {rss[-1] - rss[9]:.1f} MB: {rss}"
