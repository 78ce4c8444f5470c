"""MOPO and MOReL (offline/mopo.py, offline/morel.py) on the module's Pendulum-v1 datasets
(offline_datasets.py): bad inputs are one-line errors, the penalty and the HALT rule match a
hand computation on a stand-in model, a run resumes exactly, and the pessimism moves what it
should (a lower threshold halts more; the penalty lowers Q on out-of-distribution actions).

Learning to swing up from the datasets takes these learners minutes of CPU (a model fit and
thousands of SAC steps per seed), beyond the suite's budget: the per-seed returns are
measured by hand and stated in docs/offline.md, not asserted here."""

from __future__ import annotations

import json
import math
import os

import numpy as np
import pytest
import torch
from gymnasium import spaces
from offline_datasets import EXPERT, MIXED

from rlplaybook.core.errors import ConfigError
from rlplaybook.experiment import run
from rlplaybook.model_based.mpc import unit_to_env
from rlplaybook.offline.mopo import MOPO
from rlplaybook.offline.morel import MOReL

TINY = {
    "tensorboard": False,
    "progress": "off",
    "eval_episodes": 1,
    "eval_every": 0,
    "hidden_sizes": (16,),
    "batch_size": 32,
    "log_every": 10,
    "ensemble_size": 2,
    "model_hidden_sizes": (16,),
    "model_max_epochs": 2,
    "rollout_starts": 32,
    "model_refresh_every": 10,
}
WALL_CLOCK = {"time/wall_clock", "time/fps"}


@pytest.mark.parametrize(
    "algo, sets, named",
    [
        ("mopo", {"penalty_lambda": -1.0}, "'penalty_lambda': value -1.0 is out of range [0, inf)"),
        ("mopo", {"rollout_length": 0}, "'rollout_length': value 0 is out of range [1, inf)"),
        ("morel", {"rollout_length": 0}, "'rollout_length': value 0 is out of range [1, inf)"),
        ("morel", {"halt_penalty": -1.0}, "'halt_penalty': value -1.0 is out of range [0, inf)"),
        ("morel", {"halt_threshold": 0.0}, "'halt_threshold': value 0.0 is out of range (0, inf)"),
        ("morel", {"halt_threshold": -0.5}, "'halt_threshold': value -0.5 is out of range (0, inf)"),
        ("mopo", {"normalize_obs": True}, "normalize_obs=true is not supported"),
    ],
)
def test_bad_settings_are_one_line_errors_naming_the_value(algo, sets, named, datasets):
    with pytest.raises(ConfigError) as err:
        run.resolve(algo, None, sets={"dataset": EXPERT, **sets}, flags={})
    assert named in str(err.value) and "\n" not in str(err.value)


@pytest.mark.parametrize("algo", ["mopo", "morel"])
def test_without_a_dataset_is_a_one_line_error(algo):
    with pytest.raises(ConfigError, match=f"{algo} learns offline from a dataset: pass --dataset") as err:
        run.resolve(algo, "Pendulum-v1", sets={}, flags={})
    assert "\n" not in str(err.value)


@pytest.mark.parametrize("cls", [MOPO, MOReL])
def test_image_observations_are_refused(cls):
    image = spaces.Box(0, 255, (8, 8, 3), np.uint8)
    with pytest.raises(
        ConfigError, match=r"needs a 1-D Box observation space \(allowed: shape \(d,\)\), got Box"
    ):
        cls.check_spaces(image, spaces.Box(-1.0, 1.0, (1,)))


class StandIn:
    """A two-member 'model' with chosen means and stds of [s' - s, r]."""

    members = 2

    def __init__(self, mean_fn, std: tuple[float, float]) -> None:
        self.mean_fn, self.std = mean_fn, std

    def predict(self, s, a):
        mean = self.mean_fn(s)
        std = torch.stack([torch.full(s.shape[:1] + (s.shape[1] + 1,), v) for v in self.std])
        return mean, std


def agent_for(algo: str, **sets):
    spec = run.resolve(algo, None, sets={**TINY, "dataset": EXPERT, **sets}, flags={"seed": 0})
    return run.build_agent(spec)


def test_the_mopo_penalty_is_lambda_times_the_largest_member_std_norm(datasets):
    agent = agent_for("mopo", reward="env", penalty_lambda=2.5, rollout_length=1, rollout_starts=64)
    agent.model = StandIn(lambda s: torch.zeros(2, len(s), 4), std=(0.1, 0.2))
    agent.imagine()
    n = agent.imagined_size
    s, a = agent.imagined_obs[:n], agent.imagined_actions[:n]
    known = agent.known_reward(s, unit_to_env(agent.box, a))
    u = 0.2 * math.sqrt(3)  # the larger member's ||std|| over the 3 state dims (reward=env)
    assert n == 64
    torch.testing.assert_close(agent.imagined_rewards[:n], known - 2.5 * u)
    share = (2.5 * u * n) / float((known - 2.5 * u).abs().sum())
    assert agent.flush_metrics()["mopo/penalty_share"] == pytest.approx(share, rel=1e-5)


def test_morel_halts_where_the_members_disagree_beyond_the_threshold(datasets):
    agent = agent_for("morel", halt_threshold=1.0, halt_penalty=50.0, rollout_length=2, rollout_starts=200)

    def means(s):  # member 1 moves the speed by |speed|: disagreement = |speed|, member 0 stays
        second = torch.zeros(len(s), 4)
        second[:, 2] = s[:, 2].abs()
        return torch.stack([torch.zeros(len(s), 4), second])

    agent.model = StandIn(means, std=(0.0, 0.0))
    agent.imagine()
    n, gamma = agent.imagined_size, agent.config.gamma
    obs, rewards = agent.imagined_obs[:n], agent.imagined_rewards[:n]
    discounts = agent.imagined_discounts(torch.arange(n))
    halted = obs[:, 2].abs() > 1.0
    assert 0 < int(halted[:200].sum()) < 200  # the dataset has both kinds of state
    assert torch.equal(rewards[halted], torch.full((int(halted.sum()),), -50.0))
    assert torch.equal(discounts, torch.where(halted, 0.0, gamma))
    assert not torch.equal(rewards[~halted], torch.full((int((~halted).sum()),), -50.0))
    # only the rollouts that did not halt take their second step
    assert n == 200 + int((~halted[:200]).sum())
    second_halted = int(halted[200:].sum())
    expected = (int(halted[:200].sum()) + second_halted) / 200
    assert agent.flush_metrics()["morel/halt_fraction"] == pytest.approx(expected)


def rows(run_dir):
    with open(os.path.join(run_dir, "metrics.jsonl")) as fh:
        return [json.loads(line) for line in fh]


@pytest.mark.parametrize("algo", ["mopo", "morel"])
def test_a_run_logs_its_pessimism_and_resumes_exactly(algo, datasets, tmp_path):
    sets = {
        **TINY,
        "dataset": MIXED,
        "checkpoint_every": 20,
        **({"halt_threshold": 0.02} if algo == "morel" else {}),
    }
    whole = run.resolve(algo, None, sets=sets, flags={"seed": 3, "total_steps": 40})
    _, whole_dir = run.train(whole, str(tmp_path / "whole"), console=False)
    half = run.resolve(algo, None, sets=sets, flags={"seed": 3, "total_steps": 20})
    _, half_dir = run.train(half, str(tmp_path / "half"), console=False)
    run.resume(half_dir, total_steps=40, console=False)

    def strip(lines):
        return [
            {k: v for k, v in r.items() if k not in WALL_CLOCK}
            for r in lines
            if not any(k.startswith("event/") for k in r)
            and not (r["time/steps"] == 20 and "eval/return_mean" in r)
        ]

    assert strip(rows(half_dir)) == strip(rows(whole_dir))
    last = [r for r in rows(whole_dir) if "optim/gradient_steps" in r][-1]
    watched = {
        "mopo": {"mopo/penalty_share", "mopo/lambda", "mopo/h"},
        "morel": {"morel/halt_fraction", "morel/threshold", "morel/kappa"},
    }[algo]
    assert watched | {"offline/q_data_mean", "offline/q_policy_mean", "model/one_step_loss"} <= set(last)
    assert last["time/steps"] == last["optim/gradient_steps"] == 40


def test_a_lower_threshold_halts_more_rollouts(datasets):
    agent = agent_for(
        "morel", dataset=MIXED, rollout_length=5, rollout_starts=500, model_max_epochs=20, halt_threshold=1.0
    )
    agent.observe_rollout(next(iter(agent_batch(agent))))
    agent.update()  # fits the model to the dataset and rolls out once
    data = agent.data_arrays
    d = agent.disagreement(torch.as_tensor(data["obs"][:, 0]), torch.as_tensor(data["actions"][:, 0]))
    fractions = []  # thresholds at the 90th, 50th and 10th percentiles of the dataset's disagreement
    for threshold in torch.quantile(d, torch.tensor([0.9, 0.5, 0.1])).tolist():
        agent.config.halt_threshold = threshold
        agent.imagine()
        fractions.append(agent.flush_metrics()["morel/halt_fraction"])
    assert fractions[0] < fractions[1] < fractions[2], fractions


def agent_batch(agent):
    from rlplaybook.offline.collector import DatasetCollector
    from rlplaybook.offline.datasets import load_transitions

    collector = DatasetCollector(load_transitions(MIXED))
    collector.start(0, None)
    return [collector.collect(agent)[0].rollout]


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_the_penalty_keeps_q_on_out_of_distribution_actions_further_below_the_datas(seed, datasets):
    """The learning check within the suite's budget (swinging up takes MOPO 3000 steps: about
    30 s a seed, docs/offline.md): 800 steps on the narrow expert data, 32x32 networks, the
    same seed with lambda 0 (MBPO on the dataset) and lambda 5. Q on uniform random actions
    minus Q on the dataset's, over the dataset's first 2000 states, measured: lambda 0 -0.21,
    -0.01, -0.13; lambda 5 -0.44, -0.30, -0.47. Seeds fixed before looking."""
    from rlplaybook.offline.collector import DatasetCollector
    from rlplaybook.offline.datasets import load_transitions

    data = load_transitions(EXPERT)
    gaps = {}
    for lam in (0.0, 5.0):
        sets = {
            "dataset": EXPERT,
            "tensorboard": False,
            "penalty_lambda": lam,
            "hidden_sizes": (32, 32),
            "model_hidden_sizes": (32, 32),
            "model_max_epochs": 10,
            "rollout_starts": 200,
            "model_refresh_every": 100,
        }
        agent = run.build_agent(
            run.resolve("mopo", None, sets=sets, flags={"seed": seed, "total_steps": 800})
        )
        collector = DatasetCollector(data)
        collector.start(seed, None)
        for _ in range(800):
            agent.observe_rollout(collector.collect(agent)[0].rollout)
            agent.update()
        s = torch.as_tensor(data.obs[:2000])
        random_actions = torch.rand(len(s), 1, generator=torch.Generator().manual_seed(0)) * 2 - 1
        with torch.no_grad():
            q_data = agent.q_value(s, torch.as_tensor(agent.box.to_unit(data.actions[:2000])))
            gaps[lam] = float((agent.q_value(s, random_actions) - q_data).mean())
    assert gaps[5.0] < gaps[0.0] - 0.05, gaps
