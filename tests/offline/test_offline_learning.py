"""Offline learning tests on the module's Pendulum-v1 datasets (offline_datasets.py: a
hand-written controller, 20 episodes with Gaussian noise 0.2 x the half-range, "expert";
10 of those + 10 uniformly random episodes, "mixed", medium-expert style), judged by
tests/learning.py: the final greedy evaluation (10 episodes) after a stated number of
gradient steps, seeds 0, 1, 2 fixed before looking, median and floor.

Budgets are CI's (a few thousand gradient steps, 64x64 networks), far below the papers'
1M steps, so where a test departs from an algorithm's defaults it says so and why. The
dataset returns: expert -160, mixed -692 (mean over episodes). Per-seed finals measured here
are in each docstring and docs/offline.md.
"""

from __future__ import annotations

import pytest
from learning import assert_does_not_learn, assert_learns
from offline_datasets import EXPERT, MIXED, PENDULUM

SMALL = {"hidden_sizes": (64, 64), "eval_every": 0}


@pytest.mark.slow
def test_bc_clones_the_expert_data(datasets):
    """BC, defaults, 5000 steps on expert: measured -158, -156, -132 (data: -160)."""
    assert_learns("bc", PENDULUM, steps=5_000, median=-250, floor=-350, sets={**SMALL, "dataset": EXPERT})


@pytest.mark.slow
def test_bc_on_mixed_data_averages_the_expert_with_random_actions(datasets):
    """The control arm of the two tests below: BC, defaults, 2000 steps on mixed clones the
    average of the expert's and the random policy's actions and does not swing up.
    Measured -961, -1031, -1026, below the data's mean -692."""
    assert_does_not_learn(
        "bc", PENDULUM, steps=2_000, median=-800, ceiling=-700, sets={**SMALL, "dataset": MIXED}
    )


@pytest.mark.slow
def test_td3bc_beats_bc_and_the_data_on_mixed_data(datasets):
    """TD3+BC, 6000 steps on mixed, lr 1e-3 (the paper's 3e-4 is for 1M steps): measured
    -460, -555, -487: above the data's mean (-692) and BC's on the same data (about -1000)."""
    assert_learns(
        "td3bc", PENDULUM, steps=6_000, median=-600, floor=-650, sets={**SMALL, "dataset": MIXED, "lr": 1e-3}
    )


@pytest.mark.slow
def test_iql_beats_bc_on_mixed_data(datasets):
    """IQL, 4000 steps on mixed, lr 1e-3 (as TD3+BC above). Measured -820, -157, -294: two
    seeds near the expert, one (seed 0) still averaging, yet above BC's worst (-1031); the
    claim is the median above the data's mean and every seed above BC's median."""
    assert_learns(
        "iql", PENDULUM, steps=4_000, median=-600, floor=-900, sets={**SMALL, "dataset": MIXED, "lr": 1e-3}
    )


def q_gap_after_training(cql_alpha: float, seed: int, steps: int = 400) -> float:
    """mean over dataset states of Q(s, a_data) - Q(s, a_uniform) after `steps` CQL steps."""
    import torch

    from rlplaybook.experiment import run
    from rlplaybook.offline.collector import DatasetCollector
    from rlplaybook.offline.datasets import load_transitions

    spec = run.resolve(
        "cql",
        None,
        sets={
            "dataset": EXPERT,
            "hidden_sizes": (32, 32),
            "batch_size": 64,
            "n_actions": 4,
            "cql_alpha": cql_alpha,
            "lr": 1e-3,
        },
        flags={"seed": seed, "total_steps": steps},
    )
    agent = run.build_agent(spec)
    collector = DatasetCollector(load_transitions(EXPERT))
    collector.start(seed, None)
    for _ in range(steps):
        (item,) = collector.collect(agent)
        agent.observe_rollout(item.rollout)
        agent.update()
    data = collector.data
    with torch.no_grad():
        obs = torch.as_tensor(data.obs[:1000])
        actions = torch.as_tensor(agent.stored_action(data.actions[:1000]))
        uniform = torch.rand_like(actions) * 2 - 1
        return float((agent.q_value(obs, actions) - agent.q_value(obs, uniform)).mean())


@pytest.mark.slow
def test_cql_pushes_q_down_on_actions_the_data_does_not_take(datasets):
    """The conservative property itself (Kumar et al. 2020, theorem 3.2), cheaply: after 400
    steps on expert data, Q on the data's actions exceeds Q on uniform actions by more with
    cql_alpha=5 than with 0 (naive offline SAC), on every seed. Measured 1.189, 1.031, 1.144
    against 0.013, 0.041, 0.046. A return test of CQL costs more than CI's budget here
    (docs/offline.md)."""
    for seed in (0, 1, 2):
        conservative, naive = q_gap_after_training(5.0, seed), q_gap_after_training(0.0, seed)
        print(
            f"cql seed {seed}: Q(data) - Q(uniform) {conservative:.3f} with cql_alpha=5, {naive:.3f} with 0"
        )
        assert conservative > naive + 0.5, (seed, conservative, naive)


@pytest.mark.slow
def test_iql_fine_tuned_online_from_its_offline_run_ends_near_the_expert(datasets, tmp_path):
    """Offline-to-online: the IQL runs of the test above (4,000 steps on mixed, seeds 0-2),
    then `init_from` each for 5,000 online env steps with the same settings (no dataset: the
    same agent keeps the off-policy replay rhythm, its replay seeded with the dataset).
    Measured: -820.5 / -157.0 / -294.1 offline (the test above), -145.7 / -156.2 / -133.0 after
    fine-tuning (65-85 s for all six runs). The claim: after fine-tuning the median is at SAC's
    level (>= -250) and no seed is below -400, whatever the offline phase left (the test above
    asks only median >= -600 and floor -900 of it; a relative claim would fail on a machine
    whose rounding lets all three offline runs swing up)."""
    from learning import judged

    from rlplaybook.experiment import run

    sets = {**SMALL, "lr": 1e-3}
    offline_finals, finals = [], []
    for seed in (0, 1, 2):
        offline = run.resolve("iql", PENDULUM, sets={**sets, "dataset": MIXED},
                              flags={"seed": seed, "total_steps": 4_000})
        summary, _ = run.train(offline, str(tmp_path / f"offline{seed}"), console=False)
        offline_finals.append(float(summary["eval/return_mean"]))
        online = run.resolve("iql", PENDULUM, sets={**sets, "init_from": str(tmp_path / f"offline{seed}")},
                             flags={"seed": seed, "total_steps": 5_000})
        summary, _ = run.train(online, str(tmp_path / f"online{seed}"), console=False)
        assert summary["time/steps"] >= 5_000 and "stop_reason" not in summary, summary
        finals.append(float(summary["eval/return_mean"]))
        print(f"iql seed {seed}: offline {offline_finals[-1]:.1f}, fine-tuned online {finals[-1]:.1f}")
    failure = judged(finals, median=-250, floor=-400)
    assert failure is None, f"IQL fine-tuned online, seeds 0-2 (offline {offline_finals}): {failure}"
